"""What an adaptation recipe costs a whole run: the quick preset (house 1000, seed 0) with a
baseline's detector settings (by default none: the paper's protocol) and with the recipe's,
one after the other in one process on one machine; wall time, the process's CPU time and
each phase's time from the runs' metrics.

    OMP_NUM_THREADS=1 python benches/adaptation_cost.py [--out FILE.json] [--work DIR]
        [--recipe retrain_interpolation=0.35 ...] [--baseline KEY=VALUE ...]

``--recipe`` takes the recipe's detector settings (default: ``retrain_interpolation=0.35``),
``--baseline`` the baseline's (e.g. ``retrain_interpolation=0.25`` against a recipe that adds
``retrain_distill_absent_classes=true``). Wall time compares the two runs on an idle machine
only; the CPU time of a one-thread run (``OMP_NUM_THREADS=1``) is the work done, and stays
comparable when other processes share the cores (both are written, with their ratios).
Before either run is timed, the caches both share are filled (the initial detector, the
house's rendered held-out set), so that the first run does not pay what the second reuses;
each row also says the time outside the run's phases (``outside_phases_s``: start-up, plots).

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
    parser.add_argument("--recipe", nargs="+", default=["retrain_interpolation=0.35"],
                        metavar="KEY=VALUE", help="the recipe's detector settings")
    parser.add_argument("--baseline", nargs="+", default=[], metavar="KEY=VALUE",
                        help="the baseline's detector settings (default: the paper's protocol)")
    args = parser.parse_args()
    from eal.config import settings_from_assignments

    def detector_settings(items: list[str]) -> dict:
        return settings_from_assignments([f"detector.{item}" for item in items])

    os.environ.setdefault("MUJOCO_GL", "egl")
    warm_caches()
    rows = []
    for name, settings in (("baseline", detector_settings(args.baseline)),
                           ("recipe", detector_settings(args.recipe))):
        out = args.work / name
        shutil.rmtree(out, ignore_errors=True)
        start, cpu_start = time.perf_counter(), time.process_time()
        result = eal.run_experiment("quick", out, settings=settings, progress=lambda _: None)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        phases: dict[str, float] = {}
        for m in result.metrics:
            for k, v in m.items():
                if k.startswith("time_") and isinstance(v, int | float):
                    phases[k] = phases.get(k, 0.0) + float(v)
        rows.append({"run": name, "settings": settings, "wall_s": wall, "cpu_s": cpu,
                     "phases_s": phases, "outside_phases_s": wall - sum(phases.values()),
                     "map50": result.map50})
        print(json.dumps(rows[-1]), flush=True)
    record = {"machine": {"processor": cpu_model() or platform.machine(),
                          "cpus": os.cpu_count(),
                          "omp_num_threads": os.environ.get("OMP_NUM_THREADS")},
              "load_average_at_end": os.getloadavg(),
              "runs": rows, "ratio_recipe_over_baseline": rows[1]["wall_s"] / rows[0]["wall_s"],
              "cpu_ratio_recipe_over_baseline": rows[1]["cpu_s"] / rows[0]["cpu_s"]}
    print(f"recipe / baseline: {record['ratio_recipe_over_baseline']:.3f}x wall, "
          f"{record['cpu_ratio_recipe_over_baseline']:.3f}x CPU time")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")


def warm_caches() -> None:
    """Fills what both timed runs read from eal's cache: the quick preset's initial detector
    and its house's held-out set, rendered once and kept."""
    from eal.backends import get_backend
    from eal.config import load_config

    config = load_config("quick")
    backend = get_backend(config.env)
    backend.prepare(config, lambda _: None)
    with backend.open(config, lambda _: None) as scene:
        scene.eval_set()


if __name__ == "__main__":
    main()
