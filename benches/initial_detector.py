"""Measures an initial detector on the static held-out sets of the adaptation houses: mAP50
per house, the fraction of frames showing an object on which it predicts a box at the run's
confidence, and what the NMS IoU threshold changes (YOLOv5's 0.45 against ultralytics' 0.7).

    python benches/initial_detector.py [--weights W.pt] [--frames 200] [--out FILE.json]

Without ``--weights`` it measures the quick preset's shipped detector. The figures of
docs/benchmarks.md ("The initial detector") come from this script.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default=None)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from eal.config import QUICK_DETECTOR
    from eal.detector import Detector
    from eal.envs.suite import ADAPTATION_HOUSES, static_eval_set, suite_class_names
    from eal.evaluation import evaluate
    from eal.pretraining import SHIPPED_DIR

    weights = Path(args.weights) if args.weights else next(SHIPPED_DIR.glob("*.safetensors"))
    result: dict = {"weights": str(weights), "frames_per_house": args.frames, "nms": {}}
    for nms in (0.45, 0.7):
        config = replace(QUICK_DETECTOR, nms_iou=nms)
        det = Detector(config, suite_class_names(), Path("runs") / "initial-detector")
        det.load(weights)
        houses, boxes, with_box, showing, seconds = {}, [], 0, 0, 0.0
        for house in ADAPTATION_HOUSES:
            evals = static_eval_set(house, args.frames, config.image_size)
            started = time.perf_counter()
            low = det.predict(list(evals.frames), conf=0.001)
            seconds += time.perf_counter() - started
            houses[str(house)] = float(evaluate(low, evals.labels, len(det.class_names)).map50)
            at_conf = det.predict(list(evals.frames))
            boxes += [len(p) for p in at_conf]
            shown = [k for k, gt in enumerate(evals.labels) if len(gt)]
            with_box += sum(len(at_conf[k]) > 0 for k in shown)
            showing += len(shown)
        result["nms"][str(nms)] = {
            "map50": houses, "mean_map50": float(np.mean(list(houses.values()))),
            "boxes_per_frame_at_conf": float(np.mean(boxes)),
            "fraction_with_box": with_box / max(showing, 1),
            "predict_ms_per_frame": 1000 * seconds / (len(ADAPTATION_HOUSES) * args.frames),
        }
        print(f"NMS IoU {nms}: mean mAP50 {result['nms'][str(nms)]['mean_map50']:.3f}, "
              f"{np.mean(boxes):.2f} boxes a frame at conf {config.conf}, a box on "
              f"{with_box / max(showing, 1):.0%} of frames showing an object; per house "
              + ", ".join(f"{h} {v:.3f}" for h, v in houses.items()))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
