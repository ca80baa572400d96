"""eal: embodied active learning for object detection.

A robot adapts its object detector to a new environment under two budgets at once:
navigation steps and annotations. The hot kernels (the path-aware planner on the state
lattice, Prediction Discrepancy, CCMS, k-medoids, the surrogate's random forest) are Rust,
re-exported here from the private extension ``eal._eal``; the orchestration (overlap regions,
selection, features) is Python.
"""

from __future__ import annotations

from eal._eal import (
    Forest,
    Lattice,
    Plan,
    ccms,
    discrepancy,
    discrepancy_batch,
    kmedoids,
    plan,
)
from eal._eal import __version__ as __version__
from eal.actions import Action
from eal.errors import EalError, InputError, PlanningError
from eal.run_dir import RunDir, method_of

__all__ = [
    "Action",
    "EalError",
    "Forest",
    "InputError",
    "Lattice",
    "Plan",
    "PlanningError",
    "RunDir",
    "__version__",
    "ccms",
    "discrepancy",
    "discrepancy_batch",
    "kmedoids",
    "method_of",
    "plan",
    "pretrain",
    "run_experiment",
]


def __getattr__(name: str):
    # eal.pretrain and eal.run_experiment need torch and ultralytics: imported on first use,
    # so `import eal` stays light.
    if name == "pretrain":
        from eal.pretraining import pretrain

        return pretrain
    if name == "run_experiment":
        from eal.run import run_experiment

        return run_experiment
    raise AttributeError(f"module 'eal' has no attribute {name!r}")
