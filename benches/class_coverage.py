"""Whether the classes a run's annotations miss are what it loses by: retrains the shipped
initial detector on a finished run's annotations as they are, and on the same number of
frames with some of them swapped for frames that show the held-out classes the annotations
miss, and scores both on the house's static held-out set.

    python benches/class_coverage.py RUN_DIR [--per-class 2] [--seed 1] [--out FILE.json]

For each held-out class that no annotation shows, ``--per-class`` frames of the house that
show it (random reachable views, seeded, labelled by the simulator as the oracle labels) take
the place of as many of the run's annotated frames (drawn with the same seed): the budget
stays the run's. The figures of docs/results-cpu.md ("What orders every method") come from
this script.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


def _label_classes(label_file: Path) -> list[int]:
    return [int(line.split()[0]) for line in label_file.read_text().splitlines() if line.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--per-class", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--max-tries", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from _retrain import retrain_and_score, run_config
    from adaptation_targets import ap50_of
    from eal.detector import write_yolo_dataset
    from eal.envs.suite import suite_class_names, suite_env
    from eal.evaluation import annotated_split

    run = run_config(args.run_dir)
    annotations = args.run_dir / "annotations"
    labels = sorted((annotations / "labels").glob("*.txt"))
    if not labels:
        raise SystemExit(f"class_coverage: no annotations under {annotations}")
    shown = {c for f in labels for c in _label_classes(f)}
    # Round 0's AP50 is finite exactly for the classes of the house's held-out set.
    rounds = json.loads((args.run_dir / "metrics.json").read_text())["rounds"]
    ap0 = ap50_of(rounds[0])
    _, missing = annotated_split(ap0, shown)
    rng = np.random.default_rng(args.seed)

    frames, truths = [], []
    env = suite_env(run.house, image_size=run.detector.image_size)
    try:
        states = env.lattice.reachable_states()
        for cls in missing:
            found = 0
            for _ in range(args.max_tries):
                obs = env.teleport(int(states[rng.integers(len(states))]))
                truth = env.ground_truth()
                if cls in truth.classes:
                    frames.append(obs.rgb)
                    truths.append(truth)
                    found += 1
                    if found == args.per_class:
                        break
    finally:
        env.close()

    conditions = {"as selected": annotations / "data.yaml"}
    rows = []
    with tempfile.TemporaryDirectory(prefix="eal-class-coverage-") as work:
        swapped = Path(work) / "swapped"
        shutil.copytree(annotations, swapped)
        (swapped / "labels.cache").unlink(missing_ok=True)
        for k in rng.choice(len(labels), size=min(len(frames), len(labels)), replace=False):
            (swapped / "labels" / labels[k].name).unlink()
            for image in (swapped / "images").glob(labels[k].stem + ".*"):
                image.unlink()
        conditions["missing classes swapped in"] = write_yolo_dataset(
            swapped, frames, truths, suite_class_names(),
            names=[f"cover{k:04d}" for k in range(len(frames))])
        for name, data_yaml in conditions.items():
            map50, ap50, seconds = retrain_and_score(run, data_yaml)
            rows.append({
                "condition": name, "map50": map50,
                "map50_missing_classes": float(np.nanmean(ap50[missing])) if missing else None,
                "map50_other_classes": float(np.nanmean(np.delete(ap50, missing))),
                "retrain_s": round(seconds, 1)})
            on_missing = rows[-1]["map50_missing_classes"]
            print(f"{name}: mAP50 {map50:.3f}, on the {len(missing)} classes the run missed "
                  f"{'-' if on_missing is None else f'{on_missing:.3f}'}, on the others "
                  f"{rows[-1]['map50_other_classes']:.3f} ({seconds:.0f} s)", flush=True)
    result = {"run": str(args.run_dir), "house": run.house, "annotated_frames": len(labels),
              "missing_classes": [suite_class_names()[c] for c in missing],
              "swapped_frames": len(frames), "per_class": args.per_class, "seed": args.seed,
              "rows": rows}
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
