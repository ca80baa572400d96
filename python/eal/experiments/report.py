"""``eal report DIR``: aggregate every run under a folder the way the paper does.

Per round, the IQM of mAP50 over all runs of a method pooled across houses and seeds, with a
stratified bootstrap 95 % interval (Figures 3 and 5); the annotated-data characteristics of
Table I; and the probability of improvement of each method over each other at the last
round. Outputs: PNG figures, CSV files and a Markdown report that embeds them.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.errors import InputError
from eal.experiments.aggregate import (
    probability_of_improvement,
    runs_to_separate,
    stratified_bootstrap_ci,
)
from eal.experiments.runs import (
    RUNS_TABLE,
    RunRecord,
    check_same_settings,
    distinct_runs,
    find_runs,
    runs_left_out,
    source_folder,
    strata,
    write_runs_table,
)
from eal.files import atomic_write_bytes, markdown_text, write_csv
from eal.method_names import comparisons, method_labels, method_name, paper_names

__all__ = ["make_report"]


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _fmt(point: float, low: float, high: float, *, resampled: bool = True) -> str:
    """``point [low, high]``; without ``resampled`` (one run of a house: the stratified
    bootstrap has nothing to resample, so low = high = point) the point alone, said so."""
    if not resampled:
        return f"{point:.3f} (no interval)"
    return f"{point:.3f} [{low:.3f}, {high:.3f}]"


def make_report(root: Path | Sequence[Path], out: Path | None = None, *,
                repetitions: int = 50_000, seed: int = 0, align_rounds: bool = False) -> Path:
    """Writes the report of every finished run of ``root`` (a folder of runs or a
    ``runs.csv``, or several of them pooled: e.g. two executions of one sweep); returns
    ``report.md``'s path. Default ``out``: the first source's folder + ``/report``.

    Runs of one method must share their settings (:func:`check_same_settings`) and every run
    the same number of rounds; ``align_rounds`` cuts them to the shortest instead (said in
    the report)."""
    sources = [Path(root)] if isinstance(root, str | Path) else [Path(s) for s in root]
    if not sources:
        raise InputError("report: no folder of runs given")
    runs, read_twice = distinct_runs([r for source in sources for r in find_runs(source)])
    where = ", ".join(markdown_text(s) for s in sources)
    if not runs:
        raise InputError(f"report: no finished run under {where}")
    check_same_settings(runs)
    lengths = Counter(len(r.rounds) for r in runs)
    if len(lengths) > 1 and not align_rounds:
        example = {n: next(r for r in runs if len(r.rounds) == n) for n in lengths}
        detail = ", ".join(f"{n - 1} rounds ({c} runs, e.g. {str(example[n].path)!r})"
                           for n, c in sorted(lengths.items()))
        raise InputError(f"report: the runs have different round counts: {detail}; report "
                         f"them apart, or cut them to the shortest with --align-rounds")
    out = Path(out) if out is not None else source_folder(sources[0]) / "report"
    out.mkdir(parents=True, exist_ok=True)
    write_runs_table(runs, out / RUNS_TABLE)
    repeats = Counter(r.key for r in runs)
    groups: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for r in runs:
        groups[(r.model, r.method)].append(r)
    n_rounds = min(len(r.rounds) for r in runs)
    # Runs of each house a method's bootstrap resamples (houses cut to the fewest): with one,
    # its intervals have no width.
    runs_a_house = {key: min(Counter(r.house for r in members).values())
                    for key, members in groups.items()}
    left_out = {key: runs_left_out(members) for key, members in sorted(groups.items())}

    curve_rows, curves = [], {}
    for (model, method), members in sorted(groups.items()):
        points = []
        for k in range(n_rounds):
            s = strata(members, lambda r, k=k: r.metric(k, "map50"))
            p, lo, hi = stratified_bootstrap_ci(s, repetitions=repetitions, seed=seed)
            points.append((p, lo, hi))
            curve_rows.append({"model": model, "method": method, "round": k, "iqm_map50": p,
                               "ci_low": lo, "ci_high": hi, "runs": s.size})
        curves[(model, method)] = np.array(points)
    write_csv(out / "map50_by_round.csv", curve_rows)

    table_rows = []
    for (model, method), members in sorted(groups.items()):
        def per_round_objects(r):
            return float(np.mean([r.metric(k, "object_annotations")
                                  for k in range(1, len(r.rounds))] or [0.0]))

        def final_entropy(r):
            return r.metric(-1, "class_entropy_bits")

        def early_f1(r):
            values = [m["f1_annot"] for m in r.rounds[1:4] if m.get("f1_annot") is not None]
            return 100.0 * float(np.mean(values)) if values else 0.0

        row = {"model": model, "method": method, "runs": len(members)}
        for name, fn in (("object_annotations", per_round_objects),
                         ("class_entropy_bits", final_entropy), ("f1_annot_pct", early_f1)):
            p, lo, hi = stratified_bootstrap_ci(strata(members, fn), repetitions=repetitions,
                                                seed=seed)
            row |= {name: p, f"{name}_low": lo, f"{name}_high": hi}
        table_rows.append(row)
    write_csv(out / "table1.csv", table_rows)

    poi_rows, not_compared = [], []
    keys = sorted(groups)

    def final_map50(r: RunRecord) -> float:
        return r.metric(n_rounds - 1, "map50")

    for a in keys:
        for b in keys:
            if a == b or a[0] != b[0]:
                continue
            xa, xb = strata(groups[a], final_map50), strata(groups[b], final_map50)
            houses_a, houses_b = ({r.house for r in groups[k]} for k in (a, b))
            if houses_a != houses_b:
                if a < b:
                    not_compared.append(f"{method_name(a[1])} and {method_name(b[1])} "
                                        f"({a[0]}): houses "
                                        f"{sorted(houses_a ^ houses_b)} have runs of only one")
                continue
            p, lo, hi = probability_of_improvement(xa, xb, seed=seed)
            poi_rows.append({"model": a[0], "x": a[1], "y": b[1], "p_x_beats_y": p,
                             "ci_low": lo, "ci_high": hi, "runs": xa.size,
                             "runs_to_separate": runs_to_separate(p)})
    write_csv(out / "probability_of_improvement.csv", poi_rows)

    fewest = min(runs_a_house.values())
    figure = _figure(curves, out / "map50_by_round.png")
    panels = []
    groups_of = comparisons(sorted({method for _, method in curves}))
    if len(groups_of) > 1:  # e.g. Figures 3 and 5 in one folder: one figure each as well
        for k, (title, compared) in enumerate(groups_of.items(), 1):
            mine = {key: pts for key, pts in curves.items() if key[1] in compared}
            panels.append((title, _figure(mine, out / f"map50_comparison_{k}.png")))
    lines = [
        "# eal report", "",
        f"{len(runs)} finished runs under {where}: "
        f"{_count(len({r.house for r in runs}), 'house')}, "
        f"{_count(len({r.seed for r in runs}), 'seed')}, {_count(len(groups), 'method')}. "
        "IQM over runs pooled across houses and seeds, with stratified "
        f"bootstrap 95 % intervals ({repetitions} repetitions, seed {seed}). "
        f"Every run's metrics per round: `{RUNS_TABLE}`.", "",
        *([f"**Read twice:** {_count(read_twice, 'run')} given more than once (a folder "
           "and a runs.csv written from it, or one folder twice) counted once.", ""]
          if read_twice else []),
        *([f"**Executions pooled:** {sum(n > 1 for n in repeats.values())} of "
           f"{len(repeats)} configurations (model, method, house, seed) were run more than "
           f"once (up to {max(repeats.values())} times) and each execution counts as a run. "
           "Two executions of one seed share their start and are not independent draws, so "
           "the intervals below are narrower than independent runs would give: read them as "
           "a bound.", ""]
          if max(repeats.values()) > 1 else []),
        *([f"**Rounds aligned:** the runs have {', '.join(str(n - 1) for n in sorted(lengths))}"
           f" rounds; every curve and comparison is cut to the shortest, {n_rounds - 1}.", ""]
          if len(lengths) > 1 else []),
        *([f"**Houses not compared:** {markdown_text('; '.join(not_compared))}. A probability "
           "of improvement needs both methods on the same houses.", ""]
          if not_compared else []),
        *(["**Runs left out:** the bootstrap resamples each house's runs and needs as many "
           "of every house, so a house with more runs than a method's fewest is cut to that "
           "many (its highest seeds) in the curves, Table I and the comparisons: "
           + markdown_text("; ".join(f"{method} ({model}) {n} of {len(groups[model, method])}"
                                     for (model, method), n in left_out.items() if n))
           + ".", ""]
          if any(left_out.values()) else []),
        *([f"**Too few runs for intervals:** some method has {fewest} run(s) of a house; the "
           "bootstrap resamples seeds within each house, so its numbers below have no "
           "interval (the CSV files give low = high), and probabilities of improvement of 0 "
           "or 1 from so few runs overstate the power.", ""]
          if fewest < 2 else []),
        f"![mAP50 per round]({figure.name})", "",
        *[line for title, path in panels for line in (f"### {title}", "",
                                                       f"![{title}]({path.name})", "")],
        "## Annotated data characteristics (Table I)", "",
        "| model | method | runs | object annotations per round | class entropy (bits) "
        "| F1 on annotated frames, rounds 1-3 (%) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in table_rows:
        cells = [_fmt(row[n], row[f"{n}_low"], row[f"{n}_high"],
                      resampled=runs_a_house[(row["model"], row["method"])] > 1)
                 for n in ("object_annotations", "class_entropy_bits", "f1_annot_pct")]
        lines.append(f"| {markdown_text(row['model'])} | {markdown_text(row['method'])} | "
                     f"{row['runs']} | "
                     + " | ".join(cells) + " |")
    if poi_rows:
        lines += ["", "## Probability of improvement (final round mAP50)", "",
                  "The last column is the statistical power check: how many runs of each "
                  "method the measured P(X > Y) would need for its 95 % interval to leave 0.5 "
                  "(Hanley-McNeil standard error; - : a tie, no number of runs separates it).",
                  "", "| model | X | Y | P(X > Y) | runs each | runs each to separate |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for r in poi_rows:
            both = min(runs_a_house[(r["model"], r["x"])],
                       runs_a_house[(r["model"], r["y"])]) > 1
            lines.append(f"| {markdown_text(r['model'])} | {markdown_text(r['x'])} | "
                         f"{markdown_text(r['y'])} | "
                         f"{_fmt(r['p_x_beats_y'], r['ci_low'], r['ci_high'], resampled=both)}"
                         f" | {r['runs']} | "
                         f"{'-' if r['runs_to_separate'] is None else r['runs_to_separate']} |")
    report = out / "report.md"
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return report


def _figure(curves: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = sorted({m for m, _ in curves})
    fig, axes = plt.subplots(1, len(models), figsize=(5 * len(models), 3.6), squeeze=False)
    for ax, model in zip(axes[0], models, strict=True):
        mine = sorted((method, pts) for (m, method), pts in curves.items() if m == model)
        labels = method_labels([method for method, _ in mine])
        shared = {method.split(" / ", 1)[-1] for method, _ in mine}
        for method, pts in mine:
            rounds = np.arange(len(pts))
            line, = ax.plot(rounds, pts[:, 0], marker="o", label=labels[method])
            ax.fill_between(rounds, pts[:, 1], pts[:, 2], alpha=0.2, color=line.get_color())
            ax.set_xticks(rounds)  # whole rounds only
        agent = paper_names(f"_ / {next(iter(shared))}")[1] if len(shared) == 1 else ""
        ax.set_title(f"{model}" + (f", {agent} agent" if agent else ""))
        ax.set_xlabel("round (annotation batches)")
        ax.set_ylabel("IQM mAP50 (95 % bootstrap CI)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
