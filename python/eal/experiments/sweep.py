"""``eal sweep``: scores x agents x houses x seeds x models from one config, resumable, on a
local process pool (default) or a Ray cluster.

A run's directory is named by its settings and a hash of its whole configuration; a run
whose directory already holds the metrics of every round under the same configuration is
skipped, and a run cut off mid-way resumes from its last finished round, so rerunning a sweep
after an interruption only does what is missing.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from eal.config import (
    RUN_RECORD_KEYS,
    RunConfig,
    apply_settings,
    load_config,
    read_settings,
    without_added_defaults,
)
from eal.errors import InputError
from eal.files import read_json
from eal.run_dir import RunDir

if TYPE_CHECKING:
    from multiprocessing.process import BaseProcess

__all__ = ["SweepSpec", "expand", "load_sweep", "run_sweep", "sweep_part"]

_AXES = ("scores", "agents", "houses", "seeds", "models")


@dataclass(frozen=True)
class SweepSpec:
    """The base configuration and the values of each axis."""

    base: RunConfig
    scores: tuple[str, ...]
    agents: tuple[str, ...]
    houses: tuple[int, ...]
    seeds: tuple[int, ...]
    models: tuple[str, ...]


def load_sweep(path: str | Path, preset: str = "quick") -> SweepSpec:
    """A sweep file (``.toml`` or ``.json``): the axes ``scores``, ``agents``, ``houses``,
    ``seeds``, ``models`` (lists; each defaults to the base's single value) and any run
    setting, which applies to every run."""
    data = read_settings(path)
    axes = {k: data.pop(k) for k in _AXES if k in data}
    for name, values in axes.items():
        if not isinstance(values, list) or not values:
            raise InputError(f"sweep: {name} must be a non-empty list, got {values!r}")
        if name in ("houses", "seeds"):
            bad = [v for v in values if isinstance(v, bool) or not isinstance(v, int) or v < 0]
            kind = "ints >= 0"
        else:
            bad = [v for v in values if not isinstance(v, str) or not v]
            kind = "names"
        if bad:
            raise InputError(f"sweep: {name} must be {kind}, got {bad[0]!r}")
        twice = sorted({str(v) for v in values if values.count(v) > 1})
        if twice:
            # Two runs of one configuration would share one folder (and two workers race).
            raise InputError(f"sweep: {name} lists {', '.join(twice)} more than once")
    base = apply_settings(load_config(preset), data, str(path))
    return SweepSpec(
        base=base,
        scores=tuple(axes.get("scores", [base.score])),
        agents=tuple(axes.get("agents", [base.agent])),
        houses=tuple(int(h) for h in axes.get("houses", [base.house])),
        seeds=tuple(int(s) for s in axes.get("seeds", [base.seed])),
        models=tuple(axes.get("models", [base.detector.model])),
    )


def sweep_part(spec: SweepSpec, *, seeds: list[int] | tuple[int, ...] | None = None,
               houses: list[int] | tuple[int, ...] | None = None) -> SweepSpec:
    """``spec`` cut to some of its seeds and/or houses (each kept in the file's order), the
    other axes whole: a sweep too long for one sitting runs a seed, or a house, at a time,
    each part's runs named as in the whole sweep (a run's folder name depends on its own
    configuration only), kept by its report's ``runs.csv`` and pooled later (``eal report
    A/runs.csv B``). ``None`` keeps an axis whole; a value the file does not list, or an
    empty list, is an error: the part would not be a part of this sweep."""
    for axis, option, values in (("seeds", "--seeds", seeds),
                                 ("houses", "--only-houses", houses)):
        if values is None:
            continue
        listed = getattr(spec, axis)
        if not values or any(v not in listed for v in values):
            raise InputError(f"sweep: {option} must be some of the file's {axis} "
                             f"{list(listed)}, got {list(values)}")
        spec = replace(spec, **{axis: tuple(v for v in listed if v in values)})
    return spec


def config_hash(config: RunConfig) -> str:
    return hashlib.sha256(json.dumps(config.identity(), sort_keys=True).encode()).hexdigest()[:10]


def expand(spec: SweepSpec) -> list[tuple[str, RunConfig]]:
    """Every run of the sweep as ``(directory name, configuration)``, validated up front.

    Ordered seed by seed, house by house, with every method of a (house, seed) together, so
    that a sweep stopped part-way leaves whole blocks of paired runs, each method measured on
    the same houses and seeds, rather than every run of the first method and none of the
    last."""
    runs = []
    for model in spec.models:
        for seed in spec.seeds:
            for house in spec.houses:
                for score in spec.scores:
                    for agent in spec.agents:
                        cfg = replace(spec.base, score=score, agent=agent, house=house,
                                      seed=seed, detector=replace(spec.base.detector,
                                                                  model=model))
                        name = (f"{Path(model).stem}-{score}-{agent}-h{house}-s{seed}-"
                                f"{config_hash(cfg)}")
                        runs.append((name, cfg))
    return runs


def _holds(out: Path, config: RunConfig) -> bool:
    """Whether the run directory ``out`` was started with exactly ``config``."""
    try:
        saved = read_json(RunDir(out).config_file)
    except (OSError, ValueError):
        return False
    for key in RUN_RECORD_KEYS:
        saved.pop(key, None)
    return isinstance(saved, dict) and without_added_defaults(saved) == config.identity()


def is_finished(out: Path, config: RunConfig) -> bool:
    """Whether ``out`` holds ``config``'s run, finished (:meth:`eal.RunDir.finished`)."""
    return _holds(out, config) and RunDir(out).finished(config.rounds)


def _checkpoint_rounds(out: Path, config: RunConfig) -> list[int]:
    """The round checkpoints under ``out`` when it holds ``config``'s run; none otherwise (a
    folder of another configuration is started afresh, not resumed)."""
    return RunDir(out).checkpoint_rounds() if _holds(out, config) else []


def _run_one(out: str, config: RunConfig) -> str:
    from eal.run import run

    path = Path(out)
    started = bool(_checkpoint_rounds(path, config))
    # A folder the sweep names by the run's settings belongs to that run: a start afresh
    # (nothing finished, or another configuration) replaces what a cut-off attempt left.
    run(config, path, progress=lambda line: None, resume=started, overwrite=not started)
    return out


def run_sweep(spec: SweepSpec, out: Path, *, executor: str = "local", workers: int | None = None,
              address: str | None = None, progress: Callable[[str], None] = print
              ) -> list[Path]:
    """Runs every unfinished run of ``spec`` under ``out``; returns every run's directory."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise InputError(f"sweep: workers must be an int >= 1, got {workers!r}")
    if executor not in ("local", "ray"):  # before any pretraining, not after it
        raise InputError(f"sweep: executor must be local or ray, got {executor!r}")
    from eal.backends import get_backend

    runs = expand(spec)
    for model in {cfg.detector for _, cfg in runs}:
        model.check_model()  # every model known before the first run starts
    for cfg in {(cfg.env, cfg.data): cfg for _, cfg in runs}.values():
        get_backend(cfg.env).check(cfg)  # and every backend's data
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [(out / name, cfg) for name, cfg in runs if not is_finished(out / name, cfg)]
    progress(f"sweep: {len(runs)} runs, {len(runs) - len(todo)} already finished, "
             f"{len(todo)} to run ({executor})")
    if todo:
        _pretrain_once([cfg for _, cfg in todo], progress)
        clock = _Clock(len(todo), progress,
                       {path.name: _work_left(path, cfg) for path, cfg in todo})
        try:
            if executor == "local":
                _local(todo, workers or max(1, (os.cpu_count() or 2) // 2), clock)
            else:
                _ray(todo, address, clock)
        except KeyboardInterrupt:
            progress(f"sweep: interrupted with {clock.done} of {len(todo)} runs done; the "
                     "same command goes on, each run from its last finished round")
            raise
        progress(f"sweep: {len(todo)} runs done in {_hms(clock.elapsed())}")
    return [out / name for name, _ in runs]


def _hms(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


class _Clock:
    """Says each finished run with the time since the sweep's runs started and an estimate
    of what is left: the time per unit of work finished so far, times the work to go (runs
    finish in parallel, so it is the sweep's throughput, not one run's time). A run's work is
    the share of its retrain rounds still to do when the sweep started (``work``, by run
    name; 1 when not given): a run resumed in its last round counts little, so an
    interrupted sweep's first finishes do not make the estimate short."""

    def __init__(self, total: int, progress: Callable[[str], None],
                 work: dict[str, float] | None = None) -> None:
        self.total, self.progress, self.done = total, progress, 0
        self.work = work or {}
        self.work_total = sum(self.work.values()) + (total - len(self.work))
        self.work_done = 0.0
        self.started = time.monotonic()

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def finished(self, name: str) -> None:
        self.done += 1
        self.work_done += self.work.get(name, 1.0)
        elapsed = self.elapsed()
        left = elapsed / max(self.work_done, 1e-9) * max(self.work_total - self.work_done, 0.0)
        self.progress(f"sweep: {self.done}/{self.total} done ({name}), {_hms(elapsed)} "
                      f"elapsed, about {_hms(left)} left")

    def failed(self, name: str, error: BaseException) -> None:
        """Says a run that raised, at once (the sweep goes on with the others); its work no
        longer counts towards the time left."""
        self.work_total -= self.work.get(name, 1.0)
        self.progress(f"sweep: {name} failed: {type(error).__name__}: {error}")


def _work_left(out: Path, config: RunConfig) -> float:
    """The share of a run's retrain rounds (1..R) without a checkpoint under ``out``: 1 for a
    run that starts afresh, about 1/R for one resumed in its last round. At least a small
    share: a run with every round checkpointed still writes its metrics."""
    if config.rounds < 1:
        return 1.0
    done = sum(1 for r in _checkpoint_rounds(out, config) if r != 0)
    return max(config.rounds - done, 0.1) / config.rounds


def _pretrain_once(configs: list[RunConfig], progress: Callable[[str], None]) -> None:
    """Makes each distinct initial detector ready (cached, shipped or pretrained) before the
    runs start, so that parallel runs share one cached model instead of racing to train it."""
    from eal.backends import get_backend

    seen: set = set()
    for cfg in configs:
        shared = (cfg.env, cfg.data, cfg.detector)
        if shared in seen:
            continue
        seen.add(shared)
        get_backend(cfg.env).prepare(cfg, progress)


def _local(todo: list[tuple[Path, RunConfig]], workers: int, clock: _Clock) -> None:
    in_processes(_run_one, [(path.name, (str(path), cfg)) for path, cfg in todo], workers,
                 clock.finished, clock.failed)


def in_processes(work: Callable[..., object], jobs: list[tuple[str, tuple]], workers: int,
                 finished: Callable[[str], None],
                 failed: Callable[[str, BaseException], None]) -> None:
    """Calls ``work(*args)`` for each ``(name, args)`` of ``jobs`` in ``workers`` spawned
    processes, and in this one ``finished(name)`` as each returns or ``failed(name, error)``
    as each raises. A failed job does not stop the others (one run's error does not cost a
    sweep its other runs); once all have ended, the first failure's exception is raised.

    Interrupted (Ctrl-C, or SIGINT sent to this process alone), it cancels the jobs not yet
    started, stops the running ones at once and raises :class:`KeyboardInterrupt`. A process
    pool left to itself would first run every queued job (a whole sweep), since its workers
    catch the interrupt of their current job and go on to the next. A run stopped so resumes
    from its last finished round, as after any cut-off."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    errors: list[BaseException] = []
    others = set(mp.active_children())  # a caller's own processes, left alone
    # spawn: neither torch's threads nor an OpenGL context survive a fork.
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        try:
            futures = {pool.submit(work, *args): name for name, args in jobs}
            for future in as_completed(futures):
                error = future.exception()
                if isinstance(error, KeyboardInterrupt):  # Ctrl-C reached a worker first
                    raise error
                if error is None:
                    finished(futures[future])
                else:
                    errors.append(error)
                    failed(futures[future], error)
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)  # the queued ones
            _stop([p for p in mp.active_children() if p not in others])  # the pool's workers
            raise
    if errors:
        raise errors[0]


def _stop(processes: list[BaseProcess], grace_s: float = 10.0) -> None:
    """Terminates ``processes`` and returns once each has ended, killing any that outlast
    ``grace_s`` (a run that holds off SIGTERM). It waits on each one's exit code rather than
    joining it, since the pool's own thread joins them too: a process reaped by that thread
    reads as still running here until that thread has noted its exit."""
    for process in processes:
        process.terminate()
    deadline, killed = time.monotonic() + grace_s, False
    while running := [p for p in processes if p.exitcode is None]:
        if not killed and time.monotonic() > deadline:
            for process in running:  # once: a killed process only has its exit left to note
                process.kill()
            killed = True
        time.sleep(0.02)


def _ray(todo: list[tuple[Path, RunConfig]], address: str | None, clock: _Clock) -> None:
    try:
        import ray
    except ImportError as err:
        raise InputError("sweep: the Ray executor needs ray: pip install 'eal[ray]'") from err
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
        remote = ray.remote(num_gpus=gpus, num_cpus=1)(_run_one)
        pending = [remote.remote(str(path), cfg) for path, cfg in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                clock.finished(Path(ray.get(ref)).name)
    finally:
        if started:
            ray.shutdown()

