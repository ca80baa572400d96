"""The adaptation recipe, measured: retrains the shipped initial detector on fixed annotation
sets of adaptation houses that no reported comparison uses, over a grid of adaptation options,
and scores every result on the house's static held-out set.

    python benches/adaptation.py [--houses 1003 1009] [--sizes 40 80 120]
                                 [--alphas 1 0.75 0.5 0.35 0.25] [--out FILE.json]
    python benches/adaptation.py --selections RUN [RUN ...] [--alphas ...] [--out FILE.json]
    python benches/adaptation.py --summary GRID.json [MORE.json ...] [--options ...]
                                 [--out CHOICE.json]

For each house, ``max(--sizes)`` random reachable views showing at least one labelled object
(seeded by ``--seed`` and the house; the simulator labels them as the oracle does) make the
annotation sets: the first 40, 80, 120 of them, so that a larger set holds the smaller. With
``--selections``, the annotation sets are instead what finished runs on adaptation houses
selected: round 1's frames, then rounds 1-2's, and so on (each selected state rendered again
and labelled by the simulator, as the run's oracle labelled it). Each
option of the grid (the retrain's learning rate, epochs and frozen layers) retrains once per
set; every weight-space interpolation ``alpha`` of the retrained weights with the initial
ones (``eal.detector.adaptation.interpolate``) is then scored without further training.
Each retrain is also offered unannotated views, four per annotated frame (another seeded
sequence of random views, with or without objects, as a run's buffer holds about four
unannotated views per annotated one), which the pseudo-label option draws from.
Rows: mAP50, the mean AP50 of the held-out classes the annotations show and of those they
miss, and the retrain's seconds. Houses 1000-1002 (the sweeps') are refused: a recipe chosen
on them would be chosen on the comparison it is reported with.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

SWEEP_HOUSES = (1000, 1001, 1002)
OPTIONS = {
    # The quick preset's retrain as it stands: lr 0.01, 20 epochs, the backbone frozen.
    "lr0.01-e20-freeze10": {},
    "lr0.005-e20-freeze10": {"retrain_lr": 0.005},
    "lr0.01-e10-freeze10": {"retrain_epochs": 10},
    # Rehearsal of the pretraining set (the shipped detector's: 64 houses x 30 frames).
    "rehearsal0.5": {"retrain_rehearsal": 0.5},
    "rehearsal1": {"retrain_rehearsal": 1.0},
    # The classification loss leaves out the classes the annotations miss.
    "ignore-absent": {"retrain_ignore_absent_classes": True},
    # The head's rows of the classes the annotations miss get back their initial values.
    "restore-absent": {"retrain_restore_absent_classes": True},
    # Their targets are the initial detector's probabilities on each batch instead of 0.
    "distill-absent": {"retrain_distill_absent_classes": True},
    # Distilled only where the initial detector finds the class on some unannotated views
    # of the house (at the loop's confidence): one view, or three.
    "distill-found1": {"retrain_distill_absent_classes": True, "retrain_distill_min_frames": 1},
    "distill-found3": {"retrain_distill_absent_classes": True, "retrain_distill_min_frames": 3},
    # Distilled away from the annotated objects only (their anchors keep the label's 0).
    "distill-background": {"retrain_distill_absent_classes": True,
                           "retrain_distill_background_only": True},
    # Both: the found classes only, away from the annotated objects.
    "distill-found3-background": {"retrain_distill_absent_classes": True,
                                  "retrain_distill_min_frames": 3,
                                  "retrain_distill_background_only": True},
    # The initial detector's pseudo-labels on unannotated views (one per annotated frame, at
    # most; boxes at 0.5 or more), among those where it sees a class the annotations miss.
    "pseudo1": {"retrain_pseudo_labels": 1.0},
    # Both remedies at once: the pseudo-labels put the missed classes' objects the initial
    # detector finds into the training set, with their class; the classes still absent are
    # distilled away from the labelled objects (pseudo-labelled ones included).
    "distill-background-pseudo1": {"retrain_distill_absent_classes": True,
                                   "retrain_distill_background_only": True,
                                   "retrain_pseudo_labels": 1.0},
    # The same frames, without the initial detector's boxes of the missed classes (many of
    # them its mistakes of classes the house lacks): those classes are distilled there.
    "distill-background-pseudo1-missed-distilled": {
        "retrain_distill_absent_classes": True, "retrain_distill_background_only": True,
        "retrain_pseudo_labels": 1.0, "retrain_pseudo_label_missed": "distill"},
}
UNLABELLED_PER_ANNOTATED = 4
"""How many unannotated views each retrain is offered per annotated frame: a run's buffer
holds about that many (200 views a round, 40 of them annotated)."""
DEFAULT_OPTIONS = ["lr0.01-e20-freeze10", "lr0.005-e20-freeze10", "lr0.01-e10-freeze10"]


def _views(house: int, count: int, image_size: int, seed: int, min_objects: int = 1,
           stream: int | None = None):
    """``count`` random reachable views of ``house`` with at least ``min_objects`` labelled
    objects, and their labels; ``stream`` draws another sequence of views from the same
    seed (the unannotated views, apart from the annotated ones)."""
    from eal.envs.suite import suite_env

    rng = np.random.default_rng([seed, house] + ([] if stream is None else [stream]))
    frames, truths = [], []
    env = suite_env(house, image_size=image_size)
    try:
        states = env.lattice.reachable_states()
        while len(frames) < count:
            obs = env.teleport(int(states[rng.integers(len(states))]))
            truth = env.ground_truth()
            if len(truth) >= min_objects:
                frames.append(obs.rgb)
                truths.append(truth)
    finally:
        env.close()
    return frames, truths


def _selected_views(run: Path, image_size: int):
    """A finished run's annotation sets: ``(house, frames, truths, sizes)``, the frames in the
    order the rounds selected them, ``sizes`` the cumulative count after each round.

    Raises:
        SystemExit: the folder holds no finished simulator run of an adaptation house.
    """
    from eal.envs.suite import suite_env
    from eal.files import read_json_table
    from eal.run_dir import RunDir

    folder = RunDir(run)
    config = folder.read_config()
    if config.get("env", "house") != "house" or not folder.finished():
        raise SystemExit(f"adaptation: {str(run)!r} is not a finished run of the embedded "
                         f"houses")
    house = int(config["house"])
    if house in SWEEP_HOUSES:
        raise SystemExit(f"adaptation: {str(run)!r} ran on house {house}, one of the sweeps' "
                         f"{SWEEP_HOUSES}; choose the recipe on others")
    states, sizes = [], []
    for r in range(1, int(config["rounds"]) + 1):
        picked = read_json_table(folder.selection(r), "selection")["selected"]
        states += [tuple(int(v) for v in entry["state"]) for entry in picked]
        sizes.append(len(states))
    frames, truths = [], []
    env = suite_env(house, image_size=image_size)
    try:
        for state in states:
            frames.append(env.teleport(state).rgb)
            truths.append(env.ground_truth())
    finally:
        env.close()
    return house, frames, truths, sizes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--houses", type=int, nargs="+", default=[1003, 1009])
    parser.add_argument("--sizes", type=int, nargs="+", default=[40, 80, 120])
    parser.add_argument("--alphas", type=float, nargs="+", default=[1.0, 0.75, 0.5, 0.35, 0.25])
    parser.add_argument("--options", nargs="+", default=None, choices=list(OPTIONS),
                        help=f"the grid's retrains (default: {' '.join(DEFAULT_OPTIONS)}); "
                             f"with --summary, only these rows count")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--selections", type=Path, nargs="+", default=None, metavar="RUN",
                        help="retrain on these finished runs' selections (adaptation houses "
                             "only) instead of random views of --houses")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--summary", type=Path, nargs="+", default=None, metavar="FILE.json",
                        help="print the recipe table of earlier --out files (their rows "
                             "together, e.g. two grids on the same views) and stop; with "
                             "--out, also write the choice there")
    args = parser.parse_args()
    if args.summary is not None:
        rows = [r for path in args.summary for r in json.loads(path.read_text())["rows"]
                if args.options is None or r["option"] in ("initial", *args.options)]
        check_same_frames(rows)
        _print_summary(rows)
        if args.out is not None:
            about = ("benches/adaptation.py's recipe rule over the rows of "
                     + ", ".join(str(path) for path in args.summary))
            if args.options is not None:
                about += " (options " + ", ".join(args.options) + ")"
            args.out.write_text(json.dumps({"about": about, "recipe": choose(rows)},
                                           indent=1) + "\n")
        return
    args.options = args.options or DEFAULT_OPTIONS
    if set(args.houses) & set(SWEEP_HOUSES):
        raise SystemExit(f"adaptation: houses {SWEEP_HOUSES} are the sweeps'; choose the "
                         f"recipe on others")
    os.environ.setdefault("MUJOCO_GL", "egl")

    from _retrain import shipped_detector
    from eal.config import PRESETS
    from eal.detector import write_yolo_dataset
    from eal.detector.adaptation import interpolate
    from eal.envs.suite import static_eval_set, suite_class_names
    from eal.evaluation import annotated_split

    quick = PRESETS["quick"]
    names = suite_class_names()
    rows: list[dict] = []
    started_all = time.perf_counter()
    for source in args.selections or args.houses:
        if args.selections:
            house, frames, truths, sizes = _selected_views(source, quick.detector.image_size)
            views = f"selections of {Path(source).name}"
        else:
            house, sizes, views = source, args.sizes, "random"
            frames, truths = _views(house, max(sizes), quick.detector.image_size, args.seed)
        # The views a retrain may pseudo-label: random views of the house (any, as a buffer
        # holds them), apart from the annotated ones.
        pool, _ = _views(house, UNLABELLED_PER_ANNOTATED * max(sizes),
                         quick.detector.image_size, args.seed, min_objects=0, stream=1)
        evals = static_eval_set(house, quick.eval_frames, quick.detector.image_size)
        with tempfile.TemporaryDirectory(prefix="eal-adaptation-bench-") as work:
            initial = shipped_detector(quick.detector, Path(work) / "initial")
            initial_state = {k: v.clone() for k, v in
                             initial.detection_model.state_dict().items()}
            m0 = initial.evaluate(list(evals.frames), evals.labels)
            rows.append({"house": house, "views": views, "frames": 0, "option": "initial",
                         "alpha": 0.0, "map50": float(m0.map50)})
            print(f"house {house}: initial mAP50 {m0.map50:.3f}", flush=True)
            for size in sizes:
                data = write_yolo_dataset(Path(work) / f"set{size}", frames[:size],
                                          truths[:size], names,
                                          names=[f"view{k:04d}" for k in range(size)])
                shown = np.concatenate([t.classes for t in truths[:size]])
                digest = frames_digest(frames[:size])
                for option in args.options:
                    config = replace(quick.detector, **OPTIONS[option])
                    det = shipped_detector(config, Path(work) / f"{option}-{size}")
                    t = time.perf_counter()
                    det.retrain(data, "bench",
                                unlabelled=pool[:UNLABELLED_PER_ANNOTATED * size])
                    seconds = time.perf_counter() - t
                    retrained = {k: v.clone() for k, v in
                                 det.detection_model.state_dict().items()}
                    for alpha in args.alphas:
                        det.set_state(interpolate(initial_state, retrained, alpha))
                        m = det.evaluate(list(evals.frames), evals.labels)
                        ap = np.asarray(m.ap50, np.float64)
                        seen, missed = annotated_split(ap, shown.tolist())
                        rows.append({
                            "house": house, "views": views, "frames": size, "option": option,
                            "alpha": alpha, "frames_sha256": digest,
                            "map50": float(m.map50),
                            "map50_shown": float(np.nanmean(ap[seen])) if seen else None,
                            "map50_missed": float(np.nanmean(ap[missed])) if missed else None,
                            "missed_classes": len(missed),
                            "initial_map50_missed": (float(np.nanmean(np.nan_to_num(
                                np.asarray(m0.ap50, np.float64)[missed]))) if missed
                                else None),
                            # Which classes the retrain distilled, when it did: how many,
                            # and how many of them are held-out classes it missed.
                            "distilled_classes": (None if det.distilled_classes is None
                                                  else len(det.distilled_classes)),
                            "distilled_missed": (None if det.distilled_classes is None else
                                                 sum(names[c] in det.distilled_classes
                                                     for c in missed)),
                            "retrain_s": round(seconds, 1)})
                        r = rows[-1]
                        print(f"house {house} frames {size} {option} alpha {alpha}: mAP50 "
                              f"{r['map50']:.3f} (missed {len(missed)}: "
                              f"{r['map50_missed'] if missed else '-'}), retrain {seconds:.0f} s",
                              flush=True)
                    if args.out:
                        _write(args.out, args, rows, time.perf_counter() - started_all)
    if args.out:
        _write(args.out, args, rows, time.perf_counter() - started_all)
    _print_summary(rows)


def frames_digest(frames) -> str:
    """SHA-256 of an annotation set's pixels (uint8 frames, in order): rows of two outputs
    compare retrains only where their digests agree."""
    import hashlib

    h = hashlib.sha256()
    for frame in frames:
        h.update(np.ascontiguousarray(frame, np.uint8).tobytes())
    return h.hexdigest()


def check_same_frames(rows: list[dict]) -> None:
    """Raises SystemExit when rows of one house, kind of views and size were retrained on
    different frames (their ``frames_sha256`` differ: e.g. a run's selections made again);
    rows written before the digest existed are not checked."""
    seen: dict[tuple, str] = {}
    for r in rows:
        if r.get("frames_sha256") is None:
            continue
        key = (r["house"], r["views"], r["frames"])
        if seen.setdefault(key, r["frames_sha256"]) != r["frames_sha256"]:
            raise SystemExit(f"adaptation: rows of house {key[0]}, {key[1]}, {key[2]} frames "
                             f"were retrained on different frames; compare only outputs "
                             f"made on the same sets")


def choose(rows: list[dict]) -> dict:
    """The recipe the rows support, by a rule fixed before they were measured: among the
    (option, alpha) pairs whose mAP50 at the smallest set is at least the initial detector's on
    every house (no dip at round 1), the one of highest mean mAP50 over houses and set sizes.
    Returns it with every pair's mean and worst gain over the initial detector."""
    initial = {r["house"]: r["map50"] for r in rows if r["option"] == "initial"}
    smallest = min(r["frames"] for r in rows if r["frames"] > 0)
    table: dict[tuple[str, float], list[dict]] = {}
    for r in rows:
        if r["option"] != "initial":
            table.setdefault((r["option"], r["alpha"]), []).append(r)
    summary = []
    for (option, alpha), group in sorted(table.items()):
        gains = [r["map50"] - initial[r["house"]] for r in group]
        summary.append({
            "option": option, "alpha": alpha, "mean_map50": float(np.mean([r["map50"]
                                                                          for r in group])),
            "mean_gain": float(np.mean(gains)), "worst_gain": float(min(gains)),
            "no_dip": all(r["map50"] >= initial[r["house"]] for r in group
                          if r["frames"] == smallest),
            "mean_missed": float(np.mean([r["map50_missed"] - r["initial_map50_missed"]
                                          for r in group if r.get("map50_missed") is not None]
                                         or [np.nan]))})
    eligible = [s for s in summary if s["no_dip"]] or summary
    return {"chosen": max(eligible, key=lambda s: s["mean_map50"]), "pairs": summary}


def _print_summary(rows: list[dict]) -> None:
    result = choose(rows)
    for s in result["pairs"]:
        print(f"{s['option']:>22} alpha {s['alpha']:<5}: mean mAP50 {s['mean_map50']:.3f} "
              f"(gain {s['mean_gain']:+.3f}, worst {s['worst_gain']:+.3f}; missed classes "
              f"{s['mean_missed']:+.3f}){'' if s['no_dip'] else ' dips at the smallest set'}")
    c = result["chosen"]
    print(f"chosen: {c['option']} alpha {c['alpha']}")


def _write(out: Path, args, rows: list[dict], seconds: float) -> None:
    import platform

    import torch

    out.write_text(json.dumps({
        "houses": sorted({r["house"] for r in rows}), "sizes": args.sizes, "alphas": args.alphas,
        "seed": args.seed,
        "selections": [str(run) for run in args.selections or []],
        "options": {k: OPTIONS[k] for k in args.options}, "torch_threads": torch.get_num_threads(),
        "unlabelled_per_annotated": UNLABELLED_PER_ANNOTATED,
        "machine": platform.machine(), "processor": platform.processor(),
        "wall_s": round(seconds, 1), "rows": rows,
        "recipe": choose(rows) if any(r["frames"] for r in rows) else None}, indent=1) + "\n")


if __name__ == "__main__":
    main()
