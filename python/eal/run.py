"""The main job: one run of Algorithm 1 on a house of the embedded suite, end to end."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.config import RunConfig
from eal.detector import Detector, cache_dir, write_yolo_dataset
from eal.envs.suite import (
    PRETRAINING_HOUSES,
    SUITE_VERSION,
    house_fingerprint,
    make_eval_set,
    suite_class_names,
    suite_env,
)
from eal.errors import InputError
from eal.loop import RoundLoop
from eal.store import write_json

__all__ = ["pretraining_dataset", "resume", "run", "run_rounds"]


def pretraining_dataset(houses: int, frames_per_house: int, image_size: int, seed: int = 0,
                        min_objects: int = 0) -> Callable[[Path], Path]:
    """A function writing the pretraining set: random frames of the first ``houses``
    pretraining houses with their labels (paper: 100 frames in each of 64 houses); a frame
    with fewer than ``min_objects`` labelled objects is redrawn, up to 20 times."""
    if houses > len(PRETRAINING_HOUSES):
        raise InputError(f"pretraining: at most {len(PRETRAINING_HOUSES)} houses, got {houses}")

    def make(root: Path) -> Path:
        from tqdm.auto import tqdm

        frames, truths = [], []
        for house in tqdm(PRETRAINING_HOUSES[:houses], desc="pretraining frames", leave=False):
            with suite_env(house, image_size=image_size) as env:
                rng = np.random.default_rng([seed, house])
                states = env.lattice.reachable_states()
                for _ in range(frames_per_house):
                    for _try in range(20):
                        obs = env.teleport(int(states[rng.integers(len(states))]))
                        truth = env.ground_truth()
                        if len(truth) >= min_objects:
                            break
                    frames.append(obs.rgb)
                    truths.append(truth)
        return write_yolo_dataset(root, frames, truths, suite_class_names())

    # The houses' fingerprints: a generator change is a cache miss, never stale weights.
    layouts = ",".join(house_fingerprint(h) for h in PRETRAINING_HOUSES[:houses])
    key = f"{SUITE_VERSION}:{houses}:{frames_per_house}:{seed}:{min_objects}:{layouts}"
    make.cache_key = key  # type: ignore[attr-defined]
    return make


def run_rounds(loop, out: Path, progress: Callable[[str], None], resume: bool) -> list[dict]:
    """Runs a round loop (either path) with the configured oracle, then draws its plots.

    ``oracle = "owl"`` replaces the loop's own ground truth by OWLv2 proposals, corrected by
    a person when ``review`` is set."""
    config = loop.config
    if config.oracle == "owl":
        from eal.oracle import OwlOracle, ReviewOracle

        names = loop.detector.class_names
        owl = OwlOracle(config.owl_weights, names, device=config.detector.device)
        loop.oracle = ReviewOracle(owl, lambda f: loop.buffer.frames[f], names,
                                   Path(out) / "review", review=config.review)
    metrics = loop.run(resume=resume)
    try:
        from eal.plots import plot_run

        plot_run(loop, Path(out) / "plots")
    except ImportError:  # matplotlib is optional
        progress("matplotlib is not installed: no plots")
    return metrics


def run(config: RunConfig, out: Path, progress: Callable[[str], None] = print,
        resume: bool = False) -> list[dict]:
    """Runs ``config`` into the run directory ``out`` and returns the per-round metrics.

    ``config.env`` picks the path: ``house`` (a house of the embedded suite) or ``replay``
    (recorded trajectories, :func:`eal.robot.run_replay`). With ``resume``, continues the
    interrupted run in ``out`` (same configuration) from its last finished round; the result
    is the same as an uninterrupted run's.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not resume:
        write_json(out / "config.json", {"suite": SUITE_VERSION, **config.to_dict()})
    if config.env == "replay":
        from eal.robot import run_replay

        return run_replay(config, out, progress, resume=resume)
    det_cfg = config.detector
    started = time.perf_counter()
    detector = Detector(det_cfg, suite_class_names(), out / "detector", progress=progress)
    detector.pretrain(pretraining_dataset(det_cfg.pretrain_houses, det_cfg.pretrain_frames,
                                          det_cfg.image_size, det_cfg.seed,
                                          det_cfg.pretrain_min_objects), progress)
    progress(f"initial detector ready ({time.perf_counter() - started:.0f} s)")
    eval_set = make_eval_set(lambda: suite_env(config.house, image_size=det_cfg.image_size),
                             config.house, config.eval_frames, image_size=det_cfg.image_size,
                             seed=config.seed, cache_dir=cache_dir() / "evalsets")
    with suite_env(config.house, image_size=det_cfg.image_size) as env:
        loop = RoundLoop(config, env, detector, eval_set.frames, eval_set.labels, out,
                         progress=progress)
        metrics = run_rounds(loop, out, progress, resume)
    progress(f"done in {time.perf_counter() - started:.0f} s: {out}")
    return metrics


def resume(out: Path, progress: Callable[[str], None] = print) -> list[dict]:
    """Continues the interrupted run in ``out`` with its saved configuration."""
    from eal.store import read_json

    path = Path(out) / "config.json"
    if not path.exists():
        raise InputError(f"resume: {str(out)!r} holds no run (no config.json)")
    return run(RunConfig.from_dict(read_json(path)), Path(out), progress, resume=True)
