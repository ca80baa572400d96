"""How much of a run's outcome is the retraining's own noise: retrains the shipped initial
detector on one fixed set of annotations (a finished run's ``annotations/``) with several
training seeds and frozen-layer counts, and scores each on the house's static held-out set.

    [OMP_NUM_THREADS=1] python benches/retrain_noise.py RUN_DIR [--seeds 0 1 2]
                                    [--freeze 10] [--epochs 20] [--out FILE.json]

torch's thread count (``OMP_NUM_THREADS``; default: every core) changes the order of float
sums, so it is a third source of difference: run the script once per thread count.

The annotations are the same frames and labels in every retrain, so the spread of mAP50 is
what Algorithm 1's RETRAIN adds by itself, before any difference in what a method selected.
The figures of docs/results-cpu.md ("Where the variance comes from") come from this script.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--freeze", type=int, nargs="+", default=[10])
    parser.add_argument("--epochs", type=int, default=None,
                        help="retrain epochs (default: the run's own)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    import torch

    from _retrain import retrain_and_score, run_config

    run = run_config(args.run_dir)
    data_yaml = args.run_dir / "annotations" / "data.yaml"
    if not data_yaml.exists():
        raise SystemExit(f"retrain_noise: {data_yaml} not found (a finished run's folder?)")
    frames = len(list((args.run_dir / "annotations" / "images").iterdir()))
    epochs = args.epochs or run.detector.retrain_epochs
    rows = []
    for freeze in args.freeze:
        for seed in args.seeds:
            map50, _, seconds = retrain_and_score(run, data_yaml, seed=seed, freeze=freeze,
                                                  epochs=epochs)
            rows.append({"freeze": freeze, "threads": torch.get_num_threads(), "seed": seed,
                         "map50": map50, "retrain_s": round(seconds, 1)})
            print(f"freeze {freeze}, {torch.get_num_threads()} threads, seed {seed}: "
                  f"mAP50 {map50:.3f} ({seconds:.0f} s)", flush=True)
    maps = np.array([r["map50"] for r in rows])
    result = {"run": str(args.run_dir), "house": run.house, "frames": frames,
              "epochs": epochs, "eval_frames": run.eval_frames, "rows": rows,
              "mean": float(maps.mean()), "sd": float(maps.std(ddof=1)) if len(maps) > 1
              else 0.0}
    print(f"{len(rows)} retrains on {frames} frames: mAP50 mean {result['mean']:.3f}, "
          f"sd {result['sd']:.3f}")
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
