"""Records Prediction Discrepancy scores along a walk, for the surrogate's quality check.

Run: ``python benches/record_scores.py [--steps 5000] [--out benches/data/discrepancy-h1000.npz]``.

The quick preset's pretrained detector (cached, or pretrained first) walks house 1000 of the
embedded suite with random legal actions (seeded), and every frame's discrepancy over its
visited neighbours is computed as the round loop computes it. Frames are predicted at
confidence 0.05 and scored twice: at the paper's 0.2 and at 0.05, because the CPU-sized
detector predicts too little at 0.2 for the scores to vary. The file holds the lattice's
reachable mask, the states (int64 ``(N,)``) and both score vectors (float64 ``(N,)``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benches/data/discrepancy-h1000.npz")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tqdm.auto import tqdm

    from eal.config import PRESETS
    from eal.detections import Detections
    from eal.envs.suite import suite_env
    from eal.prediction_discrepancy import frame_discrepancy
    from eal.pretraining import suite_detector

    config = PRESETS["quick"]
    d = config.detector
    detector = suite_detector(d, Path("runs") / "record-scores")
    rng = np.random.default_rng(args.seed)
    states, low = [], []
    with suite_env(config.house, image_size=d.image_size) as env:
        obs = env.reset(seed=args.seed)
        for _ in tqdm(range(args.steps), desc="walk"):
            states.append(env.state)
            low.extend(detector.predict([obs.rgb], conf=0.05))
            legal = [a for a, _ in env.lattice.transitions(env.state)]
            obs = env.step(legal[rng.integers(len(legal))]).observation
        scale = env.camera.width / 640
        kwargs = {"min_size": 24.0 * scale, "border": 16.0 * scale}

        def above(p: Detections, conf: float) -> Detections:
            keep = p.scores >= conf
            return Detections(p.boxes[keep], p.classes[keep], p.scores[keep], p.probs[keep])

        scores = {f"scores_conf{c}": frame_discrepancy(env.lattice, states,
                                                       [above(p, c) for p in low],
                                                       env.camera, **kwargs).frames
                  for c in (0.2, 0.05)}
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out, reachable=env.lattice.reachable, shape=env.lattice.shape,
                            states=np.asarray(states, np.int64), **scores)
    for name, v in scores.items():
        print(f"{name}: {np.count_nonzero(v)} of {len(v)} frames nonzero, mean {v.mean():.3f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
