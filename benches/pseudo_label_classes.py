"""What the initial detector's pseudo-labels put in a run's retrains: for each retrain of a
finished run with ``retrain_pseudo_labels``, how many unannotated frames it labelled and
how many of their boxes are of a class the run's annotations show, of a held-out class they
miss (the classes the option is for), or of a class the house's held-out set does not have.

    python benches/pseudo_label_classes.py RUNS [RUNS ...] [--out FILE.json]

Each RUNS is a finished run folder or a folder of them (``eal sweep --out``) that still holds
its detector's work folder (``detector/pseudo-labels/roundNN/frames``: the YOLO dataset of
the pseudo-labelled frames each retrain added). A frame is pseudo-labelled when the initial
detector sees, at ``retrain_pseudo_label_conf``, a class no annotation shows; that class
may be one the house's held-out set has (a missed held-out class) or one it does not (an
object the held-out views never show, or the initial detector's confident mistake), and
every confident box of the frame is kept, the annotated classes' too. For a house of the
embedded MuJoCo suite, whose generator says which classes it places, ``house_lacks``
counts the boxes of classes the house has no object of at all: confident mistakes for
certain (``None`` for other environments). ``unshown_class_frames`` then says, for every
retrain and class no annotation shows, on how many of the retrain's pseudo-labelled frames
the class has a box, split by whether the house has objects of it: whether a rule that
pseudo-labels only the classes found on at least k frames would keep the house's own
missed objects and drop the mistakes. ``missed_held_out_classes`` takes each run's held-out
classes its annotations miss, with their AP50 change from round 0 to the last round, split
by whether any of the run's retrains pseudo-labelled a frame with a box of the class:
whether the classes are kept by their own pseudo-labels.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

KINDS = ("shown", "missed_held_out", "not_held_out")


def box_kinds(counts: np.ndarray, shown: set[int], held_out: set[int]) -> dict[str, int]:
    """``counts`` (boxes per class, int ``(C,)``) counted as :data:`KINDS`: of a class in
    ``shown`` (the annotations show it), else of one in ``held_out`` (a held-out class they
    miss), else of a class the held-out set does not have."""
    out = dict.fromkeys(KINDS, 0)
    for c in np.flatnonzero(counts).tolist():
        kind = "shown" if c in shown else "missed_held_out" if c in held_out else "not_held_out"
        out[kind] += int(counts[c])
    return out


def house_classes(run) -> set[int] | None:
    """The classes ``run``'s house places objects of, when it is a house of the embedded
    MuJoCo suite (its generator is deterministic from the house seed); ``None`` otherwise."""
    from eal.envs.house.generator import generate_house
    from eal.files import read_json

    config = read_json(run.path / "config.json")
    if not isinstance(config, dict) or config.get("env") != "house":
        return None
    return set(generate_house(run.house).class_ids)


def boxes_house_lacks(counts: np.ndarray, placed: set[int] | None) -> int | None:
    """How many of ``counts``' boxes (int ``(C,)``) are of a class not in ``placed`` (the
    classes the house has objects of); ``None`` when ``placed`` is unknown."""
    if placed is None:
        return None
    return int(sum(int(counts[c]) for c in np.flatnonzero(counts).tolist() if c not in placed))


def run_rows(run) -> tuple[list[dict], list[dict]]:
    """What ``run`` (a :class:`eal.experiments.runs.RunRecord`) pseudo-labelled, read once:

    - one row per retrain: the retrain's folder name, the frames pseudo-labelled and their
      boxes by kind, the kinds judged against the annotations of the run's last round (a
      class shown by then was shown when, or after, the frame was labelled), the boxes of
      classes the house lacks and the frame counts of the classes no annotation shows;
    - one row per held-out class the annotations miss: its name, its AP50 at round 0 and at
      the last round, and on how many frames the retrains pseudo-labelled it (summed).
    """
    from adaptation_targets import class_split
    from eal.detector.dataset import dataset_class_tally, dataset_images

    split = class_split(run)
    placed = house_classes(run)
    shown = set(np.flatnonzero(split.shown).tolist())
    held_out = set(split.shown_classes) | set(split.missed)
    rows = []
    labelled = np.zeros(len(split.ap0), np.int64)  # frames per class over every retrain
    for folder in sorted((run.path / "detector" / "pseudo-labels").glob("round*")):
        data = folder / "frames" / "data.yaml"
        if not data.is_file():  # the retrain found no frame to label (it wrote no dataset)
            continue
        counts, frames = dataset_class_tally(data, len(split.ap0))
        labelled += frames
        unshown = [c for c in np.flatnonzero(frames).tolist() if c not in shown]
        rows.append({"run": run.path.name, "method": run.method, "house": run.house,
                     "seed": run.seed, "retrain": folder.name,
                     "frames": len(dataset_images(data)),
                     "boxes": box_kinds(counts, shown, held_out),
                     "house_lacks": boxes_house_lacks(counts, placed),
                     "unshown_class_frames": None if placed is None else {
                         "house_has": [int(frames[c]) for c in unshown if c in placed],
                         "house_lacks": [int(frames[c]) for c in unshown if c not in placed]}})
    names = split.class_names or [str(c) for c in range(len(split.ap0))]
    missed = [{"run": run.path.name, "class": names[c], "ap50_round0": float(split.ap0[c]),
               "ap50_last": float(split.ap_last[c]), "pseudo_labelled_frames": int(labelled[c])}
              for c in split.missed]
    return rows, missed


def last_retrain(run) -> str:
    """The work-folder name of ``run``'s last retrain (the loop tags round ``r``'s retrain
    ``roundNN``; ``run.rounds`` counts round 0, the initial detector, which has none)."""
    return f"round{len(run.rounds) - 1:02d}"


def missed_class_summary(rows: list[dict]) -> dict:
    """``rows`` (the missed-class rows of :func:`run_rows`) split by whether the class was
    pseudo-labelled on any frame: how many (run, class) pairs each side has and their mean
    AP50 change (``None`` for an empty side)."""
    out = {}
    for side, keep in (("pseudo_labelled", True), ("never_pseudo_labelled", False)):
        changes = [r["ap50_last"] - r["ap50_round0"] for r in rows
                   if (r["pseudo_labelled_frames"] > 0) == keep]
        out[side] = {"pairs": len(changes),
                     "mean_ap50_change": float(np.mean(changes)) if changes else None}
    return out


def unshown_class_frames(rows: list[dict]) -> dict | None:
    """Over every retrain of ``rows``, the frame counts of the classes no annotation shows
    (one per retrain and class), for the classes the house has and those it lacks: how many
    there are, how many reach 1 to 5 frames, and their median; ``None`` when a row's house
    is unknown."""
    if any(row["unshown_class_frames"] is None for row in rows):
        return None
    out = {}
    for kind in ("house_has", "house_lacks"):
        counts = [n for row in rows for n in row["unshown_class_frames"][kind]]
        out[kind] = {"classes": len(counts),
                     "median_frames": float(np.median(counts)) if counts else None,
                     "with_at_least": {str(k): sum(n >= k for n in counts) for k in range(1, 6)}}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from eal.experiments.runs import find_runs

    runs = [r for folder in args.runs for r in find_runs(folder)]
    if not runs:
        raise SystemExit(f"pseudo-labels: no finished run under {', '.join(map(str, args.runs))}")
    by_run = [(r, *run_rows(r)) for r in runs]
    rows = [row for _, retrains, _ in by_run for row in retrains]
    if not rows:
        raise SystemExit("pseudo-labels: no run here has pseudo-labelled frames "
                         "(detector/pseudo-labels/roundNN/frames/data.yaml)")
    # The runs' last retrains, the ones their final mAP50 comes from; one that found no
    # frame to label adds no box (an earlier retrain's boxes are not its).
    last = [row for r, retrains, _ in by_run for row in retrains
            if row["retrain"] == last_retrain(r)]
    total = {kind: sum(row["boxes"][kind] for row in last) for kind in KINDS}
    lacks = [row["house_lacks"] for row in last]
    # Known only when every last retrain's house is known (the embedded suite's).
    total["house_lacks"] = None if None in lacks else sum(lacks)
    frames = [row["frames"] for row in rows]
    result = {"runs": len(runs), "retrains": len(rows),
              "frames_per_retrain": {"min": min(frames), "max": max(frames),
                                     "mean": sum(frames) / len(frames)},
              "last_retrain_boxes": total,
              "unshown_class_frames": unshown_class_frames(rows)}
    missed = [row for _, _, classes in by_run for row in classes]
    summary = missed_class_summary(missed)
    print(json.dumps(result | {"missed_held_out_classes": summary}, indent=1))
    result["missed_held_out_classes"] = {**summary, "per_class": missed}
    result["per_retrain"] = rows
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
