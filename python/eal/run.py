"""The main job: one run of Algorithm 1, end to end, on the backend its configuration names
(``env``: :mod:`eal.backends`)."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from eal.backends import get_backend
from eal.config import RunConfig, apply_settings, load_config, without_added_defaults
from eal.errors import InputError
from eal.files import read_json, write_json
from eal.run_dir import RunDir

__all__ = ["RunResult", "check_same_config", "make_oracle", "record_initial_detector", "resume",
           "run", "run_experiment", "run_rounds"]


def record_initial_detector(out: Path, detector) -> None:
    """Adds where the run's initial detector came from (``detector.provenance``: cache,
    shipped, pretrained, given or untrained, and why) to the run's ``config.json``."""
    path = Path(out) / "config.json"
    try:
        saved = read_json(path) if path.exists() else {}
    except (OSError, ValueError) as err:
        raise InputError(f"run: {str(path)!r} is unreadable ({err})") from err
    if not isinstance(saved, dict):
        raise InputError(f"run: {str(path)!r} does not hold a configuration")
    saved["initial_detector"] = detector.provenance
    write_json(path, saved)


def make_oracle(config: RunConfig, class_names: list[str], run_dir: RunDir):
    """The configured oracle as :class:`eal.loop.ActiveLearningRounds` takes it (a function
    of the run's buffer), or None for the collector's ground truth: ``oracle = "owl"`` gives
    OWLv2 proposals, corrected by a person when ``review`` is set."""
    if config.oracle != "owl":
        return None
    from eal.oracle import OwlOracle
    from eal.review import ReviewOracle

    owl = OwlOracle(config.owl_weights, class_names, device=config.detector.device)
    return lambda buffer: ReviewOracle(owl, lambda f: buffer.frames[f], class_names,
                                       run_dir.review, review=config.review)


def run_rounds(rounds, progress: Callable[[str], None], resume: bool) -> list[dict]:
    """Runs the rounds, then draws the plots and removes the frames a resume no longer
    needs."""
    metrics = rounds.run(resume=resume)
    try:
        from eal.plots import plot_run

        plot_run(rounds, rounds.run_dir.plots)
    except ImportError:  # matplotlib is optional
        progress("matplotlib is not installed: no plots")
    frames = rounds.buffer.frames
    if frames.folder is not None:  # kept while a resume could read them; re-renderable after
        frames.clear()
        shutil.rmtree(frames.folder, ignore_errors=True)
    return metrics


def run(config: RunConfig, out: Path, progress: Callable[[str], None] = print,
        resume: bool = False, overwrite: bool = False) -> list[dict]:
    """Runs ``config`` into the run directory ``out`` and returns the per-round metrics.

    ``config.env`` names the backend (:func:`eal.backends.get_backend`): ``house`` (a house of
    the embedded suite), ``thor`` (AI2-THOR on a ProcTHOR file) or ``replay`` (recorded
    trajectories). With ``resume``, continues the
    interrupted run in ``out`` from its last finished round; the result is the same as an
    uninterrupted run's, and ``config`` must be the configuration the run started with.

    The run holds ``out`` locked while it writes (a second run on it is refused). A fresh run
    needs an empty (or new) folder; ``overwrite`` empties a used one first.
    """
    run_dir = RunDir(out)
    backend = get_backend(config.env)
    config.detector.check_model()  # an unknown model is said before anything is written
    backend.check(config)
    with run_dir.lock() as folder:
        if resume:
            check_same_config(run_dir, config)
        else:
            if folder.leftovers():
                if not overwrite:
                    raise InputError(
                        f"run: {str(out)!r} already holds files (a run?); continue it with "
                        f"--resume {out}, or start afresh with --overwrite")
                progress(f"run: emptying {out} (--overwrite)")
                folder.clear()
            write_json(run_dir.config_file, {"suite": backend.suite, **config.to_dict()})
            write_json(run_dir.started_config_file, config.to_dict())
        return _run_locked(config, run_dir, progress, resume)


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_experiment` made: the run folder, the configuration it ran and its
    per-round metrics (``metrics[k]`` is round ``k``'s row of ``metrics.json``: ``map50``,
    per-class ``ap50``, annotations, wall times, ...)."""

    out: Path
    config: RunConfig
    metrics: list[dict]

    @property
    def map50(self) -> list[float]:
        """mAP50 per round, round 0 (the initial detector) first."""
        return [float(m["map50"]) for m in self.metrics]


def run_experiment(config: RunConfig | str = "quick", out: str | Path | None = None, *,
                   settings: dict | None = None, resume: bool = False,
                   overwrite: bool = False,
                   progress: Callable[[str], None] = print) -> RunResult:
    """One whole run of Algorithm 1 from Python, what ``eal run`` does.

    Args:
        config: a :class:`eal.config.RunConfig`, or a preset's name.
        out: the run folder (default ``runs/<preset or "run">-<score>-<where>-s<seed>``).
        settings: settings applied on top, as a config file's table (``{"rounds": 5,
            "detector": {"retrain_interpolation": 0.25}}``).
        resume, overwrite, progress: as :func:`run`.

    Returns:
        :class:`RunResult`.

    Example:
        >>> result = eal.run_experiment("quick", "runs/quick")  # doctest: +SKIP
        >>> result.map50  # doctest: +SKIP
    """
    name = config if isinstance(config, str) else "run"
    config = load_config(config) if isinstance(config, str) else config
    if settings:
        config = apply_settings(config, settings, "settings")
    if out is None:
        where = get_backend(config.env).run_name(config)
        out = Path("runs") / f"{name}-{config.score}-{where}-s{config.seed}"
    metrics = run(config, Path(out), progress=progress, resume=resume, overwrite=overwrite)
    return RunResult(Path(out), config, metrics)


def _flatten(value: object, prefix: str = "") -> dict[str, object]:
    if isinstance(value, dict):
        out: dict[str, object] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): value}


def check_same_config(out: Path | RunDir, config: RunConfig) -> None:
    """Raises :class:`eal.InputError` naming every setting in which ``config`` differs from
    the configuration that started the run in ``out`` (its ``state/started_config.json``:
    ``--resume`` refuses a ``config.json`` edited since)."""
    path = (out if isinstance(out, RunDir) else RunDir(out)).started_config_file
    if not path.exists():
        return  # a run made before eal recorded it: nothing to compare with
    try:
        recorded = read_json(path)
    except (OSError, ValueError) as err:
        raise InputError(f"resume: {str(path)!r}, the settings the run started with, is "
                         f"unreadable ({err}); start a new run") from err
    if not isinstance(recorded, dict):
        raise InputError(f"resume: {str(path)!r} does not hold the settings the run started "
                         f"with; start a new run")
    started = _flatten(without_added_defaults(recorded))
    now = _flatten(config.identity())
    changed = sorted(k for k in started.keys() | now.keys() if started.get(k) != now.get(k))
    if changed:
        detail = ", ".join(f"{k} {started.get(k)!r} -> {now.get(k)!r}" for k in changed[:5])
        raise InputError(f"resume: the run in {str(out)!r} started with other settings "
                         f"({detail}); resume it unchanged, or start a new run")


def _run_locked(config: RunConfig, run_dir: RunDir, progress: Callable[[str], None],
                resume: bool) -> list[dict]:
    from eal.loop.rounds import ActiveLearningRounds

    started = time.perf_counter()
    with get_backend(config.env).open(config, progress) as scene:
        detector = scene.initial_detector(run_dir.detector_workdir)
        record_initial_detector(run_dir.path, detector)
        progress(f"initial detector ready ({time.perf_counter() - started:.0f} s; "
                 f"{detector.provenance.get('source', 'given')})")
        eval_set = scene.eval_set()
        rounds = ActiveLearningRounds(config, detector, eval_set, scene.collector(), run_dir,
                                      oracle=make_oracle(config, scene.class_names, run_dir),
                                      progress=progress)
        metrics = run_rounds(rounds, progress, resume)
    progress(f"done in {time.perf_counter() - started:.0f} s: {run_dir.path}")
    return metrics


def resume(out: Path, progress: Callable[[str], None] = print) -> list[dict]:
    """Continues the interrupted run in ``out`` with its saved configuration."""
    try:
        saved = RunDir(out).read_config()
    except InputError as err:
        raise InputError(f"resume: {err}") from err
    return run(RunConfig.from_dict(saved), Path(out), progress, resume=True)
