"""The modules of python/eal whose functions one ``eal run`` executes, in the order each is
first entered, traced on a tiny quick-preset run (one round of 4 steps, 64 px detector) with
an empty cache.

    python scripts/run_path.py [--json]

docs/design.md (*The path of one eal run*) names the modules a reader follows; the test suite
checks that each of them runs and says how many helpers the path calls besides.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

TINY_RUN = {"rounds": 1, "steps": 4, "annotations": 2, "eval_frames": 4, "forest_trees": 3,
            "detector": {"image_size": 64, "pretrain_epochs": 0, "retrain_epochs": 1,
                         "batch": 4}}
_OPTIMIZED = 0x1  # CO_OPTIMIZED: a function's frame, not a module's or a class body's


def executed_modules(out: Path) -> list[str]:
    """The eal modules whose functions a tiny run into ``out`` executes, first entry first."""
    import eal

    order: dict[str, None] = {}

    def trace(frame, event, _arg):
        if event == "call" and frame.f_code.co_flags & _OPTIMIZED:
            name = frame.f_globals.get("__name__", "")
            if name.startswith("eal.") and name not in order:
                order[name] = None

    sys.setprofile(trace)
    try:
        eal.run_experiment("quick", out, settings=TINY_RUN, progress=lambda _line: None)
    finally:
        sys.setprofile(None)
    return list(order)


def main(argv: list[str]) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory() as work:
        # An empty cache, as on a fresh machine: a cached initial detector skips modules.
        os.environ["EAL_CACHE"] = str(Path(work) / "cache")
        modules = executed_modules(Path(work) / "run")
    if "--json" in argv:
        print(json.dumps(modules))
    else:
        print(f"{len(modules)} modules:")
        print("\n".join(modules))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
