"""What the adaptation recipe costs a whole run: the quick preset (house 1000, seed 0) with
the paper's protocol and with the recipe (retrain_interpolation 0.35), one after the other
in one process on one machine; wall time and each phase's time from the runs' metrics.

    OMP_NUM_THREADS=1 python benches/adaptation_cost.py [--out FILE.json] [--work DIR]

Target (issue-level): the recipe's run takes at most 1.3x the protocol's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path


def main() -> None:
    import eal
    from eal.machine import cpu_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--work", type=Path, default=Path("runs/adaptation-cost"))
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    rows = []
    for name, settings in (("protocol", {}),
                           ("recipe", {"detector": {"retrain_interpolation": 0.35}})):
        out = args.work / name
        shutil.rmtree(out, ignore_errors=True)
        start = time.perf_counter()
        result = eal.run_experiment("quick", out, settings=settings, progress=lambda _: None)
        wall = time.perf_counter() - start
        phases: dict[str, float] = {}
        for m in result.metrics:
            for k, v in m.items():
                if k.startswith("time_") and isinstance(v, int | float):
                    phases[k] = phases.get(k, 0.0) + float(v)
        rows.append({"run": name, "wall_s": wall, "phases_s": phases,
                     "map50": result.map50})
        print(json.dumps(rows[-1]), flush=True)
    record = {"machine": {"processor": cpu_model() or platform.machine(),
                          "cpus": os.cpu_count(),
                          "omp_num_threads": os.environ.get("OMP_NUM_THREADS")},
              "runs": rows, "ratio_recipe_over_protocol": rows[1]["wall_s"] / rows[0]["wall_s"]}
    print(f"recipe / protocol: {record['ratio_recipe_over_protocol']:.3f}x")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
