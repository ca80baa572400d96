"""``eal repeat A B``: the same runs executed twice, at another commit, thread count or
machine, and how far each configuration's result moves between the two executions against
how far it moves between seeds.

A run is deterministic for one seed on one machine and one build, but a detector's training
sums floats in an order that the thread count, the memory layout and the library versions
decide. A different order changes the weights in the last digits, the next round's scores
change order, the agent takes another path, and from there the run is a new sample of the
same configuration. How wide that spread is decides what a sweep can separate: when a rerun
moves a result as far as another seed does, the outcome of a configuration is a random
draw, and more seeds, houses or executions are the way to a tighter interval, not more
care over one run.

Either side may be a folder of runs or the ``runs.csv`` a report wrote of one (``eal
report`` keeps every run's metrics there), so an execution whose run folders are gone can
still be compared with a new one.

Outputs: ``repeat.csv`` (one row per configuration found in both, with its mAP50 per round
in each) and ``repeat.md`` (per round: the mean shift B - A with a bootstrap 95 % interval,
the execution noise, the seed-to-seed spread, and per method the mean final mAP50 of each
execution).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.errors import InputError
from eal.experiments.aggregate import stratified_bootstrap_ci
from eal.experiments.runs import Key, RunRecord, find_runs, source_folder
from eal.files import atomic_write_bytes, markdown_text, write_csv
from eal.method_names import method_name

__all__ = ["RoundNoise", "execution_noise", "make_repeat_report", "pair_runs"]

def pair_runs(runs_a: list[RunRecord], runs_b: list[RunRecord]
              ) -> list[tuple[RunRecord, RunRecord]]:
    """The runs of one configuration (model, method, house, seed) found in both lists, sorted
    by configuration. A configuration that one list holds twice is an error: which of its
    runs to pair would be a guess."""
    def index(runs: list[RunRecord], name: str) -> dict[Key, RunRecord]:
        by_key: dict[Key, RunRecord] = {}
        for r in runs:
            if r.key in by_key:
                raise InputError(f"repeat: {name} holds {r.key} twice "
                                 f"({by_key[r.key].path} and {r.path})")
            by_key[r.key] = r
        return by_key

    a, b = index(runs_a, "A"), index(runs_b, "B")
    pairs = [(a[k], b[k]) for k in sorted(a.keys() & b.keys())]
    for ra, rb in pairs:
        if ra.settings and rb.settings and ra.settings != rb.settings:
            # Another adaptation or budget is not another execution of the same run.
            raise InputError(f"repeat: {str(ra.path)!r} and {str(rb.path)!r} are the same "
                             f"configuration with different settings (compare their "
                             f"config.json): not two executions of one run")
    return pairs


@dataclass(frozen=True)
class RoundNoise:
    """How one round's mAP50 moves between two executions of the same configurations.

    Attributes:
        round: the round (0 is the initial detector).
        pairs: configurations found in both executions.
        identical: how many of them gave the same mAP50 in both (to 1e-9).
        mean_shift, shift_low, shift_high: mean of B - A over the pairs and its percentile
            bootstrap 95 % interval (a systematic change between the executions when the
            interval leaves 0).
        mean_abs_difference: mean of |B - A|.
        execution_sd: the spread of one configuration between executions,
            ``std(B - A, ddof=1) / sqrt(2)`` (each execution a draw around the
            configuration's mean; NaN with fewer than 2 pairs).
        seed_sd: the spread between seeds within a (model, method, house), pooled over
            groups and both executions (the root of the mean within-group variance,
            ``ddof=1``; NaN when no group has 2 seeds).
    """

    round: int
    pairs: int
    identical: int
    mean_shift: float
    shift_low: float
    shift_high: float
    mean_abs_difference: float
    execution_sd: float
    seed_sd: float


def _seed_sd(values_by_group: dict[tuple, list[float]]) -> float:
    variances = [np.var(v, ddof=1) for v in values_by_group.values() if len(v) >= 2]
    return float(np.sqrt(np.mean(variances))) if variances else float("nan")


def execution_noise(pairs: list[tuple[RunRecord, RunRecord]], round_index: int, *,
                    repetitions: int = 10_000, seed: int = 0) -> RoundNoise:
    """The :class:`RoundNoise` of round ``round_index`` (negative counts from the last
    round every pair has) over ``pairs`` (from :func:`pair_runs`). The bootstrap resamples
    pairs with ``numpy.random.default_rng(seed)``: the same seed, the same interval."""
    if not pairs:
        raise InputError("repeat: no configuration is in both executions")
    n_rounds = min(min(len(a.rounds), len(b.rounds)) for a, b in pairs)
    k = round_index + n_rounds if round_index < 0 else round_index
    if not 0 <= k < n_rounds:
        raise InputError(f"repeat: round {round_index} is not in runs of {n_rounds} rounds")
    a = np.array([ra.metric(k, "map50") for ra, _ in pairs])
    b = np.array([rb.metric(k, "map50") for _, rb in pairs])
    d = b - a
    shift, low, high = stratified_bootstrap_ci(
        d[None, :], lambda x: x.mean(axis=-1), repetitions=repetitions, seed=seed)
    groups: dict[tuple, list[float]] = defaultdict(list)
    for (ra, rb), va, vb in zip(pairs, a, b, strict=True):
        groups[("A", *ra.key[:3])].append(va)
        groups[("B", *rb.key[:3])].append(vb)
    execution_sd = float(np.std(d, ddof=1) / np.sqrt(2)) if d.size >= 2 else float("nan")
    return RoundNoise(k, int(d.size), int(np.sum(np.abs(d) < 1e-9)), shift, low, high,
                      float(np.mean(np.abs(d))), execution_sd, _seed_sd(groups))


def make_repeat_report(dir_a: Path, dir_b: Path, out: Path | None = None, *,
                       repetitions: int = 10_000, seed: int = 0) -> Path:
    """Writes ``repeat.csv`` and ``repeat.md`` for the finished runs of ``dir_a`` and
    ``dir_b`` (each a folder of runs or a report's ``runs.csv``; default folder:
    ``dir_b/repeat``, or beside ``dir_b`` when it is a file); returns the Markdown file's
    path."""
    runs_a, runs_b = find_runs(Path(dir_a)), find_runs(Path(dir_b))
    shared = {Path(r.path).resolve() for r in runs_a} & {Path(r.path).resolve() for r in runs_b}
    if shared:
        # The same run folders on both sides would report exactly zero noise.
        raise InputError(f"repeat: {len(shared)} run(s) are in both {str(dir_a)!r} and "
                         f"{str(dir_b)!r} (e.g. {str(sorted(shared)[0])!r}): give two "
                         f"executions, not one twice")
    pairs = pair_runs(runs_a, runs_b)
    if not pairs:
        raise InputError(f"repeat: no finished configuration is in both {str(dir_a)!r} "
                         f"and {str(dir_b)!r}")
    out = Path(out) if out is not None else source_folder(dir_b) / "repeat"
    out.mkdir(parents=True, exist_ok=True)
    n_rounds = min(min(len(a.rounds), len(b.rounds)) for a, b in pairs)

    rows = []
    for ra, rb in pairs:
        row: dict = dict(zip(("model", "method", "house", "seed"), ra.key, strict=True))
        for k in range(n_rounds):
            row[f"map50_round{k}_a"] = ra.metric(k, "map50")
            row[f"map50_round{k}_b"] = rb.metric(k, "map50")
        row["final_difference"] = row[f"map50_round{n_rounds - 1}_b"] \
            - row[f"map50_round{n_rounds - 1}_a"]
        rows.append(row)
    write_csv(out / "repeat.csv", rows)

    noise = [execution_noise(pairs, k, repetitions=repetitions, seed=seed)
             for k in range(n_rounds)]
    last = noise[-1]
    lines = [
        "# eal repeat", "",
        f"{len(pairs)} configurations (model, method, house, seed) finished in both "
        f"A = `{dir_a}` and B = `{dir_b}`. Execution noise: the spread of one "
        "configuration between the two executions, std(B - A) / sqrt(2); seed spread: "
        "between the seeds of one method and house, pooled. The ratio squared is the share "
        "of the seed-to-seed variance that rerunning the same seed shows as well: near 1, a "
        "rerun moves a result as far as another seed does, and what a seed gives is a random "
        "draw.", "",
        "| round | pairs | identical | mean shift B - A [95 %] | mean abs difference "
        "| execution noise (sd) | seed spread (sd) | ratio |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in noise:
        ratio = r.execution_sd / r.seed_sd if r.seed_sd > 0 else float("nan")
        lines.append(f"| {r.round} | {r.pairs} | {r.identical} | {r.mean_shift:+.3f} "
                     f"[{r.shift_low:+.3f}, {r.shift_high:+.3f}] | {r.mean_abs_difference:.3f} "
                     f"| {r.execution_sd:.3f} | {r.seed_sd:.3f} | {ratio:.2f} |")
    by_method: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for row in rows:
        by_method[(row["model"], row["method"])].append(
            (row[f"map50_round{n_rounds - 1}_a"], row[f"map50_round{n_rounds - 1}_b"]))
    lines += ["", f"## Final round ({last.round}) by method", "",
              "| model | method | pairs | mean A | mean B | mean B - A |",
              "| --- | --- | --- | --- | --- | --- |"]
    for (model, method), values in sorted(by_method.items()):
        va, vb = np.array(values).T
        lines.append(f"| {markdown_text(model)} | {markdown_text(method_name(method))} | "
                     f"{len(values)} | {va.mean():.3f} "
                     f"| {vb.mean():.3f} | {np.mean(vb - va):+.3f} |")
    report = out / "repeat.md"
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return report
