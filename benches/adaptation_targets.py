"""The adaptation's targets on a sweep's finished runs: per score (or agent), the IQM of mAP50
at round 0, round 1 and the last round; the AP50 the held-out classes that no annotation
shows lose by the last round; the rank correlation of the number of such classes with a
run's gain; and P(Oracle > Random) with its interval.

    python benches/adaptation_targets.py RUNS [RUNS ...] [--earlier TARGETS.json ...]
        [--out FILE.json]

Each RUNS is a folder of run folders (``eal sweep --out``) or a report's ``runs.csv``,
pooled: the classes a run's annotations show are read from its ``annotations/labels``;
everything else from ``metrics.json``. The JSON keeps each run's row (``per_run``: missed
held-out classes and which they are, classes no annotation shows among all, gain, what the
missed classes lose), so that later runs can be pooled with these without their folders: a
run read from a ``runs.csv`` (its mAP50 by round) takes its per-class row from the
``--earlier`` result that holds it, by run name.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path
from typing import NamedTuple

import numpy as np


def ap50_of(round_metrics: dict) -> np.ndarray:
    """A round's per-class AP50 (its ``metrics.json`` row) as float64 ``(C,)``, NaN for a
    class the held-out set does not have."""
    return np.array([np.nan if v is None else v for v in round_metrics["ap50"]], np.float64)


class ClassSplit(NamedTuple):
    """A finished run's held-out classes split by whether its annotations show them."""

    ap0: np.ndarray
    """AP50 per class at round 0, float64 ``(C,)`` (NaN: not in the held-out set)."""
    ap_last: np.ndarray
    """The same at the last round."""
    shown: np.ndarray
    """Boxes of each class in the run's annotations, int ``(C,)``."""
    shown_classes: list[int]
    """Held-out classes the annotations show."""
    missed: list[int]
    """Held-out classes they do not."""
    class_names: list[str] | None
    """The detector's class names, from ``metrics.json`` (None where it has none)."""


def class_split(run) -> ClassSplit:
    """:class:`ClassSplit` of ``run``, a :class:`eal.experiments.runs.RunRecord` read from
    its folder."""
    from eal.detector.dataset import dataset_class_counts
    from eal.evaluation import annotated_split

    ap0, ap_last = ap50_of(run.rounds[0]), ap50_of(run.rounds[-1])
    shown = dataset_class_counts(run.path / "annotations" / "data.yaml", len(ap0))
    shown_classes, missed = annotated_split(ap0, np.flatnonzero(shown).tolist())
    names = json.loads((run.path / "metrics.json").read_text()).get("class_names")
    return ClassSplit(ap0, ap_last, shown, shown_classes, missed, names)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--earlier", type=Path, nargs="+", default=[],
                        help="targets JSON files whose per_run rows the runs of a runs.csv take")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from scipy.stats import spearmanr

    from eal.experiments.aggregate import interquartile_mean, probability_of_improvement
    from eal.experiments.runs import find_runs, runs_left_out, strata
    from eal.method_names import method_name

    runs = [r for folder in args.runs for r in find_runs(folder)]
    if not runs:
        raise SystemExit(f"targets: no finished run under {', '.join(map(str, args.runs))}")
    earlier = {row["run"]: row for path in args.earlier
               for row in json.loads(path.read_text())["per_run"]}
    twice = sorted(name for name, n in Counter(r.path.name for r in runs).items() if n > 1)
    if twice:
        raise SystemExit(f"targets: runs {', '.join(twice)} are given more than once")
    by_method = defaultdict(list)
    per_run = []
    for r in runs:
        by_method[r.method].append(r)
        if "ap50" not in r.rounds[0]:  # a run of a runs.csv: its row from an earlier result
            per_run.append(_earlier_row(r, earlier))
            continue
        ap0, ap_last, shown, shown_classes, missed, names = class_split(r)
        change = np.nan_to_num(ap_last) - np.nan_to_num(ap0)
        loss = float(np.mean(change[missed])) if missed else None
        evaluated = len(shown_classes) + len(missed)
        per_run.append({"run": r.path.name, "method": r.method, "house": r.house,
                        "seed": r.seed, "held_out_classes": evaluated,
                        "missed_classes": len(missed),
                        # Which they are, and their AP50 at round 0 and the last round, so
                        # that a split by class outlives the run's folder.
                        "missed": [{"class": names[c] if names else c,
                                    "ap50_round0": float(ap0[c]),
                                    "ap50_last": float(np.nan_to_num(ap_last[c]))}
                                   for c in missed],
                        # Of all the detector's classes, held out or not, those no annotation
                        # shows: what the absent-class options act on.
                        "absent_classes": int(np.sum(shown == 0)),
                        "gain": r.metric(-1, "map50") - r.metric(0, "map50"),
                        "missed_class_loss": loss,
                        "shown_class_gain": (float(np.mean(change[shown_classes]))
                                             if shown_classes else None),
                        "gain_if_missed_kept": float(np.sum(change[shown_classes]) / evaluated)})
    missed_counts = [row["missed_classes"] for row in per_run]
    gains = [row["gain"] for row in per_run]
    losses = [row["missed_class_loss"] for row in per_run if row["missed_class_loss"] is not None]

    def rank_correlation(values):
        return (float(spearmanr(missed_counts, values, nan_policy="omit").statistic)
                if len(set(missed_counts)) > 1 else None)

    rows = []
    for method, members in sorted(by_method.items()):
        def iqm(k, members=members):
            return float(interquartile_mean(np.array([m.metric(k, "map50") for m in members])))

        rows.append({"method": method_name(method), "runs": len(members), "round0": iqm(0),
                     "round1": iqm(1), "final": iqm(-1), "gain": iqm(-1) - iqm(0),
                     "dip_at_round1": iqm(1) < iqm(0)})
    result = {"runs": len(runs), "methods": rows,
              "missed_class_loss": {"runs_with_missed": len(losses),
                                    "mean": float(np.mean(losses)) if losses else None},
              "missed_classes_vs_gain_spearman": rank_correlation(gains),
              "missed_classes_vs_gain_if_missed_kept_spearman": rank_correlation(
                  [row["gain_if_missed_kept"] for row in per_run]),
              "missed_classes_vs_shown_class_gain_spearman": rank_correlation(
                  [np.nan if row["shown_class_gain"] is None else row["shown_class_gain"]
                   for row in per_run])}
    oracle = [r for r in runs if r.method.startswith("oracle /")]
    random = [r for r in runs if r.method.startswith("random /")]
    if oracle and random:
        def final(r):
            return r.metric(-1, "map50")

        p, lo, hi = probability_of_improvement(strata(oracle, final), strata(random, final),
                                               seed=0)
        result["p_oracle_beats_random"] = {"p": p, "low": lo, "high": hi,
                                           "runs_left_out": runs_left_out(oracle)
                                           + runs_left_out(random)}
    result["per_run"] = per_run
    for row in rows:
        print(f"{row['method']:>40}: {row['runs']} runs, IQM {row['round0']:.3f} -> "
              f"{row['round1']:.3f} -> {row['final']:.3f} (gain {row['gain']:+.3f})"
              f"{' DIP' if row['dip_at_round1'] else ''}")
    print(json.dumps({k: v for k, v in result.items() if k not in ("methods", "per_run")},
                     indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


def _earlier_row(run, earlier: dict[str, dict]) -> dict:
    """``run``'s per-class row from an earlier result, checked against what the runs.csv
    says of it (method, house, seed and gain), so that a row is never paired with another
    run of the same name."""
    row = earlier.get(run.path.name)
    if row is None:
        raise SystemExit(f"targets: {run.path} comes from a runs.csv, which has no per-class "
                         f"AP50; give the targets JSON that holds its row with --earlier")
    gain = run.metric(-1, "map50") - run.metric(0, "map50")
    if ((row["method"], row["house"], row["seed"]) != (run.method, run.house, run.seed)
            or not np.isclose(row["gain"], gain, rtol=0, atol=1e-9)):
        raise SystemExit(f"targets: the earlier row of {run.path.name} (method "
                         f"{row['method']!r}, house {row['house']}, seed {row['seed']}, gain "
                         f"{row['gain']:+.6f}) does not match its runs.csv ({run.method!r}, "
                         f"house {run.house}, seed {run.seed}, gain {gain:+.6f})")
    return row


if __name__ == "__main__":
    main()
