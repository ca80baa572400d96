"""Where the held-out objects of the classes a run's annotations miss go: for each
ground-truth box of such a class on the house's static held-out set, whether the detector of
round 0 and of the last round finds it as its own class, gives it another class, or misses it.

    python benches/missed_class_confusion.py RUNS [RUNS ...] [--out FILE.json]

Each RUNS is a finished run folder or a folder of them (``eal sweep --out``) that still holds
its weights (``weights/round_NN.safetensors``, the detector each round evaluated). The
predictions are the detector's at its operating confidence (``detector.conf``, 0.2: what the
agent, the scores and a user see; mAP50 ranks predictions down to 0.001). A box is
*kept* when a prediction of its class overlaps it at IoU >= 0.5 (as AP50 counts it found),
*relabelled* when none does but a prediction of another class does (the class of the
best-overlapping one is recorded, and whether the annotations show it), and *lost* otherwise.
The figures of docs/results-adaptations.md ("Where the missed classes go") come from this script.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

OUTCOMES = ("kept", "relabelled", "lost")


def box_outcomes(predictions: Sequence, truths: Sequence, classes: Sequence[int],
                 iou_threshold: float = 0.5) -> dict[int, list[tuple[str, int | None]]]:
    """The outcome of every ground-truth box of ``classes``.

    Args:
        predictions: one :class:`eal.detections.Detections` a frame.
        truths: one :class:`eal.envs.protocol.GroundTruth` a frame, as many as predictions.
        classes: the class ids whose boxes are looked at.

    Returns:
        For each class of ``classes``, one ``(outcome, other)`` per box, frames in order:
        ``outcome`` one of :data:`OUTCOMES`; ``other`` the class id of the best-overlapping
        prediction of another class for ``"relabelled"``, else None.
    """
    from eal.evaluation import iou_matrix

    if len(predictions) != len(truths):
        raise ValueError(f"{len(predictions)} predictions for {len(truths)} frames")
    result: dict[int, list[tuple[str, int | None]]] = {int(c): [] for c in classes}
    for pred, truth in zip(predictions, truths, strict=True):
        for c in result:
            boxes = truth.boxes[truth.classes == c]
            if not len(boxes):
                continue
            iou = (iou_matrix(boxes, pred.boxes) if len(pred.boxes)
                   else np.zeros((len(boxes), 0)))
            same = pred.classes == c
            for row in iou:
                if same.any() and row[same].max() >= iou_threshold:
                    result[c].append(("kept", None))
                    continue
                other = np.where(~same & (row >= iou_threshold), row, -1.0)
                if other.size and other.max() >= 0:
                    result[c].append(("relabelled", int(pred.classes[int(other.argmax())])))
                else:
                    result[c].append(("lost", None))
    return result


def _run_rows(run) -> list[dict]:
    """One row per missed class of ``run`` (a :class:`eal.experiments.runs.RunRecord` with
    its folder): its AP50 and box outcomes at round 0 and the last round."""
    from _retrain import run_config, shipped_detector
    from adaptation_targets import class_split
    from eal.envs.suite import static_eval_set

    split = class_split(run)
    shown, missed, class_names = split.shown, split.missed, split.class_names
    if not missed:
        return []
    if class_names is None:
        raise SystemExit(f"confusion: {run.path / 'metrics.json'} names no classes")
    last = len(run.rounds) - 1
    weights = [run.path / "weights" / f"round_{r:02d}.safetensors" for r in (0, last)]
    absent = [str(w) for w in weights if not w.is_file()]
    if absent:
        raise SystemExit(f"confusion: {', '.join(absent)} missing; the run's weights are "
                         f"needed")
    config = run_config(run.path)
    evals = static_eval_set(config.house, config.eval_frames, config.detector.image_size)
    outcomes = []
    with tempfile.TemporaryDirectory(prefix="eal-confusion-") as work:
        det = shipped_detector(config.detector, Path(work))
        for w in weights:
            det.load(w)
            outcomes.append(box_outcomes(det.predict(list(evals.frames)), evals.labels,
                                         missed))
    rows = []
    for c in missed:
        row = {"run": run.path.name, "method": run.method, "house": run.house,
               "seed": run.seed, "class": class_names[c], "boxes": len(outcomes[0][c])}
        for name, ap_r, out in zip(("round0", "last"), (split.ap0, split.ap_last), outcomes,
                                   strict=True):
            counts = Counter(o for o, _ in out[c])
            given = [k for o, k in out[c] if o == "relabelled"]
            row[name] = {"ap50": float(ap_r[c]), **{o: counts[o] for o in OUTCOMES},
                         "relabelled_as": dict(Counter(class_names[k] for k in given)),
                         # given a class the run's annotations show
                         "relabelled_as_shown": sum(1 for k in given if shown[k] > 0)}
        # The same box at both rounds (the held-out set and its order are fixed).
        row["transitions"] = dict(Counter(
            f"{a} -> {b}" for (a, _), (b, _) in zip(outcomes[0][c], outcomes[1][c],
                                                     strict=True)))
        rows.append(row)
    return rows


def _class_total(rows: list[dict]) -> dict:
    """One class's rows summed: runs, boxes, kept at both rounds, the outcomes of the last
    round, the mean AP50 change, and the class its boxes were most often given instead."""
    given = Counter()
    for r in rows:
        given.update(r["last"]["relabelled_as"])
    return {"runs": len(rows), "boxes": sum(r["boxes"] for r in rows),
            "kept_round0": sum(r["round0"]["kept"] for r in rows),
            **{f"{o}_last": sum(r["last"][o] for r in rows) for o in OUTCOMES},
            "ap50_change": float(np.mean([r["last"]["ap50"] - r["round0"]["ap50"]
                                          for r in rows])),
            "most_given_last": given.most_common(1)[0][0] if given else None}


def summary(rows: list[dict]) -> dict:
    """Totals over ``rows`` (:func:`_run_rows`'s): boxes by outcome at round 0 and the last
    round (and how many of those given another class were given one the run's annotations
    show), how the same boxes moved between the two, each class's totals, and the most
    frequent (missed class, class given) pairs at the last round."""
    total = {name: {o: sum(r[name][o] for r in rows) for o in OUTCOMES}
             for name in ("round0", "last")}
    pairs, transitions = Counter(), Counter()
    by_class: dict[str, list[dict]] = {}
    for r in rows:
        for given, n in r["last"]["relabelled_as"].items():
            pairs[f"{r['class']} -> {given}"] += n
        transitions.update(r["transitions"])
        by_class.setdefault(r["class"], []).append(r)
    class_totals = {c: _class_total(v) for c, v in by_class.items()}
    return {"runs": len({r["run"] for r in rows}), "missed_class_rows": len(rows),
            "boxes": sum(r["boxes"] for r in rows), "outcomes": total,
            "transitions": dict(transitions.most_common()),
            "relabelled_as_shown": {name: sum(r[name]["relabelled_as_shown"] for r in rows)
                                    for name in ("round0", "last")},
            "by_class": dict(sorted(class_totals.items(),
                                    key=lambda kv: kv[1]["ap50_change"])),
            "top_relabellings_last": dict(pairs.most_common(10))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from eal.experiments.runs import find_runs

    runs = {r.path.name: r for folder in args.runs for r in find_runs(folder)}
    if not runs:
        raise SystemExit(f"confusion: no finished run under {', '.join(map(str, args.runs))}")
    rows = []
    for k, (name, run) in enumerate(sorted(runs.items()), start=1):
        rows.extend(_run_rows(run))
        print(f"confusion: {k}/{len(runs)} runs ({name})", flush=True)
    result = {**summary(rows), "per_class": rows}
    print(json.dumps({k: v for k, v in result.items() if k != "per_class"}, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
