"""What the CPU layouts of eal's detector buy: the shipped initial detector retrained and
evaluated as eal does it (channels-last training, predictions from a fused channels-last
copy) against the same work in ultralytics' default layout without fusion, in one process,
after an untimed warm-up training, alternating the two so that both see the same machine.

    [OMP_NUM_THREADS=1] python benches/cpu_layout.py [--frames 40] [--epochs 5]
                                                     [--repeats 2] [--out FILE.json]

The retrain is Algorithm 1's RETRAIN with the quick preset's settings (backbone frozen, lr
0.01) on ``--frames`` labelled frames of adaptation house 1000 (its static held-out set's
first frames, as a stand-in for annotations); the evaluation scores each retrained detector
on the house's 200 held-out frames, three times. A sweep's workers run torch on one thread
(``OMP_NUM_THREADS=1``), ``eal run`` on every core.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    import torch

    import eal.detector.model as model_module
    from _retrain import shipped_detector
    from eal.config import QUICK_DETECTOR
    from eal.detector import write_yolo_dataset
    from eal.envs.suite import static_eval_set, suite_class_names

    names = suite_class_names()
    evals = static_eval_set(1000, 200, QUICK_DETECTOR.image_size)
    frames = list(evals.frames)
    eal_layouts = (model_module.channels_last_on_cpu, model_module.inference_network)
    default_layouts = (lambda trainer: None, lambda net: net)
    timings: dict[str, dict[str, list[float]]] = {"eal": {}, "default": {}}
    map50: dict[str, list[float]] = {"eal": [], "default": []}
    with tempfile.TemporaryDirectory(prefix="eal-cpu-layout-") as work:
        data = write_yolo_dataset(Path(work) / "ds", frames[:args.frames],
                                  evals.labels[:args.frames], names)
        config = replace(QUICK_DETECTOR, retrain_epochs=args.epochs)
        # The first training of a process pays one-off costs (imports, torch's deterministic
        # set-up: about 1.5 s here); an untimed one keeps them out of the first layout timed.
        shipped_detector(replace(config, retrain_epochs=1), Path(work) / "warm-up").retrain(
            data, "warm-up")
        for repeat in range(args.repeats):
            for name, (training, inference) in (("default", default_layouts),
                                                ("eal", eal_layouts)):
                model_module.channels_last_on_cpu = training
                model_module.inference_network = inference
                det = shipped_detector(config, Path(work) / f"{name}{repeat}")
                started = time.perf_counter()
                det.retrain(data, "bench")
                timings[name].setdefault("retrain_s", []).append(time.perf_counter() - started)
                for _ in range(3):
                    started = time.perf_counter()
                    metrics = det.evaluate(frames, evals.labels)
                    timings[name].setdefault("evaluate_s", []).append(
                        time.perf_counter() - started)
                map50[name].append(float(metrics.map50))
        model_module.channels_last_on_cpu, model_module.inference_network = eal_layouts
    medians = {name: {k: statistics.median(v) for k, v in t.items()}
               for name, t in timings.items()}
    result = {
        "threads": torch.get_num_threads(), "frames": args.frames, "epochs": args.epochs,
        "repeats": args.repeats, "timings_s": timings, "median_s": medians,
        "speedup": {k: medians["default"][k] / medians["eal"][k] for k in medians["eal"]},
        "map50": map50,
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
