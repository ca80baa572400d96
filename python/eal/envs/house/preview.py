"""Pictures of the embedded houses: frames with their ground-truth boxes drawn.

``python -m eal.envs.house.preview --out docs/frames`` writes the pictures shown in the README.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from eal.drawing import draw_boxes

__all__ = ["preview"]


def preview(out_dir: Path, houses: list[int], per_house: int = 2, image_size: int = 640,
            seed: int = 0) -> list[Path]:
    """Writes, per house, the ``per_house`` frames with the most labelled objects among 80
    random ones (seeded), as PNG files; returns their paths."""
    import cv2

    from eal.envs.suite import suite_env

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for house in houses:
        with suite_env(house, image_size=image_size) as env:
            rng = np.random.default_rng([seed, house])
            states = env.lattice.reachable_states()
            scored = []
            for _ in range(80):
                s = int(states[rng.integers(len(states))])
                env.teleport(s)
                scored.append((len(env.ground_truth()), s))
            for rank, (_, s) in enumerate(sorted(scored, reverse=True)[:per_house]):
                obs = env.teleport(s)
                pic = draw_boxes(obs.rgb, env.ground_truth(), env.class_names)
                path = out_dir / f"house{house}-{rank}.png"
                cv2.imwrite(str(path), cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
                written.append(path)
    return written


def main() -> None:
    from eal.envs.suite import ADAPTATION_HOUSES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/frames"))
    parser.add_argument("--houses", type=int, nargs="*", default=list(ADAPTATION_HOUSES[:3]))
    parser.add_argument("--per-house", type=int, default=2)
    parser.add_argument("--size", type=int, default=640)
    args = parser.parse_args()
    for path in preview(args.out, args.houses, args.per_house, args.size):
        print(path)


if __name__ == "__main__":
    main()
