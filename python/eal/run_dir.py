"""The run folder (:class:`RunDir`): the only code that knows its layout. A run writes it
through this class, and ``eal report``, ``eal diagnose``, ``eal sweep``, ``eal export`` and
``--resume`` read it through this class::

    config.json                 the resolved configuration, the suite, the initial detector
    state/started_config.json   the configuration as the run started (``--resume`` checks it)
    metrics.json, metrics.csv   per round
    selections/round_NN.json    what each round selected
    oracle/frame_NNNNNN.json    every oracle answer, saved before it is used
    trajectory.json             a simulator run's states; trajectories.json: a replay run's picks
    weights/round_NN.safetensors (+ -retrained, + .json card)
    state/round_NN.json, state/predictions_NN.npz   the checkpoint of each finished round
    frames/, annotations/, detector/, plots/, review/, .lock

A run folder is a jail: the folder, its ``frames/`` and its ``.lock`` are never symbolic
links (refused), and the lock is taken without following links.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from eal.errors import InputError
from eal.files import read_json, read_json_table

__all__ = ["LOCK_NAME", "RunDir", "RunLock", "holds_rounds", "method_of"]

LOCK_NAME = ".lock"
"""The file a run holds locked while it writes its folder."""


def holds_rounds(metrics: list, rounds: int) -> bool:
    """Whether a run's metrics rows hold rounds 0 to ``rounds``: what "finished" means
    (for reports and sweeps alike)."""
    return len(metrics) >= rounds + 1


def method_of(config: dict[str, Any]) -> str:
    """A run's method, ``score / agent``, from its configuration (``config.json``'s table): a
    replay run's agent is its trajectory choice, ``replay`` (or ``replay-random``)."""
    agent = config["agent"]
    if config.get("env") == "replay":
        agent = "replay" if agent == "adaptive" else f"replay-{agent}"
    return f"{config['score']} / {agent}"


class RunDir:
    """A run folder's layout, its lock and what it says about the run (finished or not)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    # ------------------------------------------------------------------ files

    @property
    def config_file(self) -> Path:
        return self.path / "config.json"

    @property
    def started_config_file(self) -> Path:
        return self.path / "state" / "started_config.json"

    @property
    def metrics_json(self) -> Path:
        return self.path / "metrics.json"

    @property
    def metrics_csv(self) -> Path:
        return self.path / "metrics.csv"

    @property
    def trajectory_file(self) -> Path:
        """A simulator run's walked states."""
        return self.path / "trajectory.json"

    @property
    def trajectories_file(self) -> Path:
        """A replay run's picked trajectories."""
        return self.path / "trajectories.json"

    @property
    def frames(self) -> Path:
        return self.path / "frames"

    @property
    def annotations(self) -> Path:
        return self.path / "annotations"

    def annotation_image(self, frame: int) -> Path:
        """An annotated frame in the annotation buffer's YOLO dataset."""
        return self.annotations / "images" / f"frame{frame:06d}.png"

    @property
    def detector_workdir(self) -> Path:
        return self.path / "detector"

    @property
    def plots(self) -> Path:
        return self.path / "plots"

    @property
    def export(self) -> Path:
        """Where ``eal export`` writes by default."""
        return self.path / "export"

    @property
    def review(self) -> Path:
        return self.path / "review"

    @property
    def oracle(self) -> Path:
        return self.path / "oracle"

    def oracle_answer(self, frame: int) -> Path:
        return self.oracle / f"frame_{frame:06d}.json"

    def selection(self, r: int) -> Path:
        return self.path / "selections" / f"round_{r:02d}.json"

    def checkpoint(self, r: int) -> Path:
        return self.path / "state" / f"round_{r:02d}.json"

    def predictions(self, r: int) -> Path:
        return self.path / "state" / f"predictions_{r:02d}.npz"

    def checkpoint_rounds(self) -> list[int]:
        """The rounds with a checkpoint file, newest first (numerically: round 100 after
        99)."""
        found = []
        for path in (self.path / "state").glob("round_*.json"):
            number = path.stem.removeprefix("round_")
            if number.isdigit():
                found.append(int(number))
        return sorted(found, reverse=True)

    def weights(self, r: int, retrained: bool = False) -> Path:
        """Round ``r``'s weights (an eal ``.safetensors``): the detector the loop used after
        the round (adapted), or with ``retrained`` the retrain's own output (written only
        when adaptation changed it)."""
        suffix = "-retrained" if retrained else ""
        return self.path / "weights" / f"round_{r:02d}{suffix}.safetensors"

    def weight_rounds(self) -> list[int]:
        """The rounds with saved (adapted) weights, in order."""
        return sorted(int(p.stem.removeprefix("round_")) for p in
                      (self.path / "weights").glob("round_*.safetensors")
                      if p.stem.removeprefix("round_").isdigit())

    def weights_card(self, r: int) -> Path:
        return self.weights(r).with_suffix(".json")

    # ------------------------------------------------------------------ what it says

    def read_config(self) -> dict:
        """``config.json``'s table.

        Raises:
            InputError: missing, unreadable, or not a table.
        """
        if not self.config_file.exists():
            raise InputError(f"{str(self.path)!r} holds no run (no config.json)")
        return read_json_table(self.config_file, "run folder")

    def read_metrics(self) -> list[dict] | None:
        """``metrics.json``'s rounds; None when it is missing, unreadable or not rounds."""
        try:
            metrics = read_json(self.metrics_json)
        except (OSError, ValueError):
            return None
        if not isinstance(metrics, dict) or not isinstance(metrics.get("rounds", []), list):
            return None
        rounds = metrics.get("rounds", [])
        return rounds if all(isinstance(m, dict) for m in rounds) else None

    def finished(self, rounds: int | None = None) -> bool:
        """Whether the run is finished: its metrics hold rounds 0 to R, R being ``rounds``
        or its configuration's (the one definition eal uses, for reports and sweeps)."""
        metrics = self.read_metrics()
        if metrics is None:
            return False
        if rounds is None:
            try:
                rounds = int(self.read_config()["rounds"])
            except (InputError, KeyError, TypeError, ValueError):
                return False
        return holds_rounds(metrics, rounds)

    def lock(self) -> RunLock:
        """Exclusive ownership while a run writes (a context manager)."""
        return RunLock(self.path)


class RunLock:
    """Exclusive ownership of a run folder while a run writes it (a context manager).

    The lock is an OS file lock on ``FOLDER/.lock`` (``flock``; ``msvcrt`` on Windows), so it
    is released when the process ends, however it ends: a killed run never leaves a stale
    lock, and a second run on the same folder is refused instead of mixing the two runs'
    files.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._fh = None

    def __enter__(self) -> RunLock:
        if self.folder.is_symlink():
            # A run empties and rewrites its folder: never another folder a link points to.
            raise InputError(f"run folder {str(self.folder)!r} is a symbolic link; eal does "
                             f"not follow links into the folders it owns (give the real path)")
        if self.folder.exists() and not self.folder.is_dir():
            raise InputError(f"run folder {str(self.folder)!r} is a file, not a folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        lock = self.folder / LOCK_NAME
        try:
            # Never through a link (O_NOFOLLOW), never truncated before it is ours.
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as err:
            raise InputError(f"run folder {str(self.folder)!r}: its {LOCK_NAME} cannot be "
                             f"opened as a plain file ({err.strerror}; a link is refused)") \
                from None
        fh = os.fdopen(fd, "r+")  # held open (locked) until __exit__
        try:
            _lock(fh)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise InputError(f"run folder {str(self.folder)!r} is in use by another run "
                             f"({holder}); wait for it to finish or use another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}\n")
        fh.flush()
        self._fh = fh
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            self._fh.close()  # closing releases the lock
            self._fh = None

    def leftovers(self) -> list[Path]:
        """What the folder holds besides the lock."""
        return sorted(p for p in self.folder.iterdir() if p.name != LOCK_NAME)

    def clear(self) -> None:
        """Removes everything but the lock (a fresh run with ``overwrite``)."""
        for path in self.leftovers():
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()


def _lock(fh) -> None:
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        import msvcrt

        fh.seek(0)
        msvcrt.locking(fh.fileno(), msvcrt.LK_NBLCK, 1)
        return
    fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
