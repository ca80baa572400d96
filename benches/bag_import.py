"""``eal import-bag`` on a 2-minute synthetic recording: 30 Hz 640x480 frames, odometry at
50 Hz, written by rosbags' own writers; the import's wall time and peak memory (RSS), each
import in a fresh process, per storage and image encoding.

    python benches/bag_import.py [--seconds 120] [--out FILE.json] [--work DIR]

Target (issue-level, not a timed test): <= 60 s and <= 500 MB peak RSS on a 2-core machine.
The bags are large (raw rgb8: 921,600 bytes a frame, 3.3 GB for 2 minutes): ``--work``
should be a disk with room; each bag is deleted after its import.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

IMPORT = """
import json, resource, sys, time
from eal.bags import BagImportOptions, import_bag
start = time.perf_counter()
summary = import_bag(sys.argv[1], sys.argv[2], BagImportOptions(class_names=("cup",)),
                     progress=False)
wall = time.perf_counter() - start
print(json.dumps({"wall_s": wall, "peak_rss_mb": resource.getrusage(
    resource.RUSAGE_SELF).ru_maxrss / 1024, "frames_read": summary.frames_read,
    "frames_kept": summary.frames_kept, "trajectories": len(summary.trajectory_steps)}))
"""


def _frames(seconds: float, rate: float = 30.0, size=(480, 640)):
    """Frames that change every step (a moving gradient with noise): real encoder work."""
    rng = np.random.default_rng(0)
    h, w = size
    yy, xx = np.mgrid[0:h, 0:w]
    base = ((xx + yy) % 256).astype(np.uint8)
    noise = rng.integers(0, 32, (h, w), np.uint8)
    for k in range(int(seconds * rate)):
        shifted = np.roll(base, 4 * k, axis=1) + noise
        yield 1_000_000_000 + int(k * 1e9 / rate), np.dstack([shifted, base, noise * 4])


def main() -> None:
    from eal.bags.writer import BagPose, write_bag

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--work", type=Path, default=Path("runs/bag-bench"))
    parser.add_argument("--cases", nargs="+",
                        default=["sqlite3:rgb8", "mcap:rgb8", "ros1:rgb8", "sqlite3:jpeg"])
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    # A walk around a 4 m square at 0.5 m/s, odometry at 50 Hz.
    poses = []
    for k in range(int(args.seconds * 50) + 50):
        t = k / 50
        side, u = divmod(0.5 * t, 4.0)
        heading = 90.0 * (int(side) % 4)
        x, y = [(u, 0.0), (4.0, u), (4.0 - u, 4.0), (0.0, 4.0 - u)][int(side) % 4]
        poses.append(BagPose(1_000_000_000 + int(t * 1e9), x, y, 0.9, (heading + 90) % 360))
    results = []
    for case in args.cases:
        storage, encoding = case.split(":")
        bag = args.work / (f"bag-{storage}-{encoding}" + (".bag" if storage == "ros1" else ""))
        out = args.work / f"data-{storage}-{encoding}"
        for p in (bag, out):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        start = time.perf_counter()
        write_bag(bag, _frames(args.seconds), poses, storage=storage, encoding=encoding)
        written = time.perf_counter() - start
        size = sum(f.stat().st_size for f in (bag.rglob("*") if bag.is_dir() else [bag]))
        proc = subprocess.run([sys.executable, "-c", IMPORT, str(bag), str(out)],
                              capture_output=True, text=True, check=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        row = {"storage": storage, "encoding": encoding, "bag_mb": size / 1e6,
               "write_s": written, **json.loads(proc.stdout.strip().splitlines()[-1])}
        print(json.dumps(row), flush=True)
        results.append(row)
        shutil.rmtree(out, ignore_errors=True)
        shutil.rmtree(bag, ignore_errors=True) if bag.is_dir() else bag.unlink()
    record = {"seconds": args.seconds, "rate_hz": 30, "size": [640, 480],
              "machine": {"cpus": os.cpu_count(), "processor": platform.processor()
                          or platform.machine(), "python": platform.python_version()},
              "results": results}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
