"""Peak memory of whole round loops at the paper's scale: the buffer's frames live on disk,
so the resident set must stay far below the frames' size.

Run: ``python benches/loop_memory.py sim [--rounds 10 --steps 400 --size 640]`` (the paper's
simulator budget: R = 10 rounds of T = 400 steps at 640 px, about 4,000 frames) or
``python benches/loop_memory.py replay [--trajectories 50 --steps 200]`` (a replay of 10,000
recorded frames), each with ``--out FILE.json``.

The loops are the real ones (:class:`eal.loop.ActiveLearningRounds` with a
:class:`eal.loop.LatticeWalk` on a MuJoCo house, or a :class:`eal.loop.TrajectoryReplay` of a
dataset written here), with the Adaptive agent,
Prediction Discrepancy and the two-stage selection; only the detector's work is shrunk, as
the benchmark is about the loop's memory: it sees the frames at 64 px and retrains one epoch.
A thread samples the resident set (``VmRSS``) every 50 ms; the baseline is taken once the
detector, the encoder and the environment are loaded, so the figure is the loop's and its
buffer's, detector excluded. The frames' size (what a list of arrays held) is reported beside
it.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class PeakSampler:
    """The largest resident set seen while it runs, sampled every ``period`` seconds."""

    def __init__(self, period: float = 0.05) -> None:
        self.period, self.peak, self._stop = period, rss_mb(), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.peak = max(self.peak, rss_mb())

    def __enter__(self) -> PeakSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_mb())


def measure(loop, width: int, height: int) -> dict:
    """Runs ``loop`` with the sampler on; the resident set above the loaded baseline, the
    frames kept and their size as arrays."""
    base = rss_mb()
    t0 = time.perf_counter()
    with PeakSampler() as peak:
        loop.run()
    frames = len(loop.buffer)
    return {"frames": frames, "frames_mb": frames * width * height * 3 / 2**20,
            "baseline_rss_mb": base, "peak_rss_mb": peak.peak, "loop_peak_mb": peak.peak - base,
            "wall_s": time.perf_counter() - t0}


def small_detector_config(base):
    """The detector shrunk: 64 px input, one retrain epoch, on the CPU."""
    return replace(base, model="yolov5nu.yaml", image_size=64, pretrain_epochs=0,
                   retrain_epochs=1, batch=16, device="cpu")


def sim(args: argparse.Namespace, work: Path) -> dict:
    from eal.config import PRESETS
    from eal.detector import Detector
    from eal.envs.suite import ADAPTATION_HOUSES, suite_class_names, suite_env
    from eal.loop import ActiveLearningRounds, LatticeWalk

    config = replace(PRESETS["paper"], rounds=args.rounds, steps=args.steps, annotations=20,
                     eval_frames=10, detector=small_detector_config(PRESETS["paper"].detector))
    names = suite_class_names()
    detector = Detector(config.detector, names, work / "detector")
    detector.pretrain(lambda root: None)  # untrained: pretrain_epochs = 0
    with suite_env(ADAPTATION_HOUSES[0], image_size=args.size) as env:
        evals, truths = [], []
        for s in env.lattice.reachable_states()[:10]:  # each frame with its own labels
            evals.append(env.teleport(int(s)).rgb)
            truths.append(env.ground_truth())
        loop = ActiveLearningRounds(config, detector, (np.stack(evals), truths),
                                    LatticeWalk(config, env), work / "run",
                                    progress=lambda line: None)
        measured = measure(loop, args.size, args.size)
    return {"loop": "simulator (a lattice walk, house 1000)", "rounds": args.rounds,
            "steps": args.steps, "frame_px": args.size, **measured}


def write_replay_dataset(root: Path, trajectories: int, steps: int, width: int,
                         height: int, seed: int = 0) -> None:
    """A replay dataset of ``trajectories x steps`` frames: crops of a large textured image
    along a walk, so that consecutive frames overlap by a homography as a robot's do."""
    import cv2

    rng = np.random.default_rng(seed)
    world = cv2.GaussianBlur(rng.integers(0, 256, (2400, 2400, 3), dtype=np.uint8), (0, 0), 3)
    names = ["thing"]
    files = []
    for t in range(trajectories):
        x, y = rng.uniform(0, 2400 - width), rng.uniform(0, 2400 - height)
        record: dict[str, list] = {"frames": [], "poses": [], "actions": [], "labels": []}
        for k in range(steps):
            if k:
                x = float(np.clip(x + rng.normal(0, 8), 0, 2400 - width))
                y = float(np.clip(y + rng.normal(0, 8), 0, 2400 - height))
            rel = f"images/t{t:03d}/{k:04d}.jpg"
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            crop = world[int(y):int(y) + height, int(x):int(x) + width]
            cv2.imwrite(str(root / rel), crop)
            record["frames"].append(rel)
            record["poses"].append({"x": round(x / 400, 4), "y": round(y / 400, 4),
                                    "yaw_deg": 0.0, "height": "stand"})
            record["actions"].append(None if k == 0 else "forward")
            record["labels"].append([{"class": "thing", "box": [10, 10, 60, 60]}])
        rel = f"trajectories/{t:03d}.json"
        (root / "trajectories").mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(json.dumps(record))
        files.append(rel)
    held = {"frames": [], "labels": []}
    for k in range(10):
        rel = f"images/heldout/{k:04d}.jpg"
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / rel), world[k * 50:k * 50 + height, :width])
        held["frames"].append(rel)
        held["labels"].append([{"class": "thing", "box": [10, 10, 60, 60]}])
    (root / "heldout.json").write_text(json.dumps(held))
    from eal.envs.replay import REPLAY_FORMAT

    (root / "dataset.json").write_text(json.dumps({
        "format": REPLAY_FORMAT, "class_names": names,
        "lattice": {"cell_m": 0.15, "yaw_deg": 10.0, "heights": ["sit", "crouch", "stand"]},
        "camera": {"width": width, "height": height, "hfov_deg": 90.0},
        "trajectories": files, "heldout": "heldout.json", "pretrain": None}))


def replay(args: argparse.Namespace, work: Path) -> dict:
    from eal.config import PRESETS
    from eal.detector import Detector
    from eal.envs.replay import load_replay
    from eal.loop import ActiveLearningRounds, TrajectoryReplay

    root = work / "dataset"
    t0 = time.perf_counter()
    write_replay_dataset(root, args.trajectories, args.steps, args.size, args.size * 3 // 4)
    written = time.perf_counter() - t0
    dataset = load_replay(root)
    per_round = max(1, args.trajectories // args.rounds)
    config = replace(PRESETS["robot"], data=str(root), rounds=args.rounds,
                     trajectories=per_round, steps=args.steps, annotations=20,
                     detector=small_detector_config(PRESETS["robot"].detector))
    detector = Detector(config.detector, dataset.class_names, work / "detector")
    detector.pretrain(lambda root: None)
    eval_frames = dataset.read_frames(dataset.heldout.frames)
    loop = ActiveLearningRounds(config, detector, (eval_frames, list(dataset.heldout.labels)),
                                TrajectoryReplay(config, dataset), work / "run",
                                progress=lambda line: None)
    h, w = args.size * 3 // 4, args.size
    return {"loop": "replay (trajectories replayed, synthetic recorded dataset)",
            "rounds": args.rounds,
            "trajectories_per_round": per_round, "steps": args.steps, "frame_px": [w, h],
            **measure(loop, w, h), "dataset_write_s": written}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=["sim", "replay"])
    parser.add_argument("--rounds", type=int, default=None)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--trajectories", type=int, default=50)
    parser.add_argument("--size", type=int, default=640)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    if args.mode == "sim":
        args.rounds, args.steps = args.rounds or 10, args.steps or 400
    else:
        args.rounds, args.steps = args.rounds or 5, args.steps or 200
    with tempfile.TemporaryDirectory(prefix="eal-loop-memory-") as tmp:
        result = (sim if args.mode == "sim" else replay)(args, Path(tmp))
    result["machine"] = {"platform": platform.platform(), "python": platform.python_version()}
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
