"""Peak memory of a collection buffer's frames: a list of arrays (how both loops kept them
before) against :class:`eal.frames.FrameStore` on disk and by reference.

Run: ``python benches/frames_memory.py [--frames 4000] [--size 640] [--out results.json]``.
Each variant runs in its own process (peak RSS, ``ru_maxrss``, is per process) and does
what a round loop does with its frames: appends them one by one, refreshes predictions
over all of them in batches of 16, reads a stage-1 pool of 60 at random, then reads them
all again; the frames are synthetic (random uint8), so the figure is the buffer's alone,
without a simulator or a detector. The paper's budget is 4,000 frames of 640 px.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile

CHILD = r"""
import resource, sys, time, tempfile
from pathlib import Path
import numpy as np
from eal.frames import FrameStore

variant, n, size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rng = np.random.default_rng(0)
frame = lambda k: rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp:
    if variant == "list":
        frames = []
        add = lambda rgb, k: frames.append(rgb)
    elif variant == "disk":
        frames = FrameStore(Path(tmp) / "frames")
        add = lambda rgb, k: frames.append(rgb, key=k)
    else:  # by reference: the frames are files already (a replay dataset)
        folder = Path(tmp) / "dataset"
        folder.mkdir()
        frames = FrameStore(reader=lambda p: np.load(p))
        def add(rgb, k):
            path = folder / f"{k}.npy"
            np.save(path, rgb)
            frames.append(rgb, ref=path)
    for k in range(n):
        add(frame(k), k)
    total = 0
    for start in range(0, n, 16):  # the refresh after a retrain, batch by batch
        total += sum(int(f[0, 0, 0]) for f in frames[start:start + 16])
    for k in rng.choice(n, size=min(60, n), replace=False):  # the stage-1 pool
        total += int(frames[int(k)][0, 0, 0])
    total += sum(int(f[0, 0, 0]) for f in frames)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(f"{(peak - base) / 1024:.1f} {peak / 1024:.1f} {time.perf_counter() - t0:.2f}")
"""


def measure(variant: str, n: int, size: int) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, variant, str(n), str(size)],
                         capture_output=True, text=True, check=True).stdout.split()
    return {"variant": variant, "frames": n, "size": size, "added_rss_mb": float(out[0]),
            "peak_rss_mb": float(out[1]), "seconds": float(out[2])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4000)
    parser.add_argument("--size", type=int, default=640)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    frame_mb = args.size * args.size * 3 / 2**20
    print(f"{args.frames} frames of {args.size} px: {args.frames * frame_mb:.0f} MB of pixels "
          f"({tempfile.gettempdir()}, {platform.processor() or platform.machine()})")
    rows = [measure(v, args.frames, args.size) for v in ("list", "disk", "reference")]
    for row in rows:
        print(f"  {row['variant']:<9} peak RSS {row['peak_rss_mb']:8.0f} MB "
              f"(+{row['added_rss_mb']:.0f} MB over the start)  {row['seconds']:6.1f} s")
    print(f"  disk / list peak RSS: {rows[1]['peak_rss_mb'] / rows[0]['peak_rss_mb']:.3f}; "
          f"time {rows[1]['seconds'] / rows[0]['seconds']:.2f}x")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"rows": rows, "self_rss_mb":
                       resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}, fh, indent=2)


if __name__ == "__main__":
    main()
