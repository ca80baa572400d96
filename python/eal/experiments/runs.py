r"""The runs an experiment's reports read: every finished run below a folder (finished as
:func:`eal.run_dir.holds_rounds` defines it) or in a report's ``runs.csv``, as
:class:`RunRecord`\ s; the metrics' ranges, each run's settings fingerprint, and the checks
that runs compared are comparable."""

from __future__ import annotations

import csv
import json
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.errors import InputError
from eal.files import csv_value, read_json, write_csv
from eal.run_dir import holds_rounds, method_of

__all__ = [
    "METRIC_RANGES",
    "ROUND_METRICS",
    "RUNS_TABLE",
    "Key",
    "RunRecord",
    "check_metric",
    "check_same_settings",
    "distinct_runs",
    "find_runs",
    "runs_left_out",
    "settings_fingerprint",
    "source_folder",
    "strata",
    "write_runs_table",
]

Key = tuple[str, str, int, int]
"""A run's configuration: (model, method, house, seed)."""


def _round_metrics(run: RunRecord) -> list[tuple]:
    """What a ``runs.csv`` keeps of ``run``, with an empty metric (absent, null, NaN) as None."""
    def kept(value):
        return None if value is None or value != value else float(value)  # NaN != NaN
    return [tuple(kept(m.get(name)) for name in ROUND_METRICS) for m in run.rounds]


RUNS_TABLE = "runs.csv"
"""The file name of a report's table of runs (:func:`write_runs_table`)."""


ROUND_METRICS = ("map50", "object_annotations", "class_entropy_bits", "f1_annot")
"""The per-round metrics a report reads, and so what ``runs.csv`` keeps of each round."""


METRIC_RANGES = {"map50": (0.0, 1.0), "f1_annot": (0.0, 1.0), "class_entropy_bits": (0.0, 64.0),
                 "object_annotations": (0.0, 1e9)}
"""What each metric a report reads can be; anything else (``inf``, ``1e308``, a negative
count) is a damaged or edited file, refused rather than averaged."""


def check_metric(name: str, value, where: str) -> float | None:
    """``value`` of metric ``name`` as a float (None for an empty one: null, NaN), or an
    :class:`InputError` naming ``where`` when it is not a number in its range."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise InputError(f"report: {where}: {name} is {value!r}, not a number")
    try:
        number = float(value)
    except ValueError as err:
        raise InputError(f"report: {where}: {name} is {value!r}, not a number") from err
    if number != number:  # NaN: an empty value, as write_json writes one
        return None
    low, high = METRIC_RANGES.get(name, (-np.inf, np.inf))
    if not (np.isfinite(number) and low <= number <= high):
        raise InputError(f"report: {where}: {name} = {value!r} is outside [{low:g}, {high:g}]")
    return number


@dataclass(frozen=True)
class RunRecord:
    """One finished run: its method, house, seed and per-round metrics.

    ``path`` is the run's folder (for a run read from a ``runs.csv``, the folder it was
    written from, which may be gone)."""

    path: Path
    method: str
    model: str
    house: int
    seed: int
    rounds: list[dict]
    settings: str = ""
    """A hash of the run's settings other than its score, agent, house and seed
    (:func:`settings_fingerprint`); empty when unknown (a table written before eal kept it).
    Runs of one method must share it to be pooled."""

    @property
    def key(self) -> Key:
        """The run's configuration: (model, method, house, seed)."""
        return self.model, self.method, self.house, self.seed

    def metric(self, round_index: int, name: str) -> float:
        """Metric ``name`` of round ``round_index`` as a float; an empty one (JSON null, or
        NaN) counts as 0."""
        value = self.rounds[round_index][name]
        return 0.0 if value is None else float(np.nan_to_num(float(value)))


def settings_fingerprint(config: dict) -> str:
    """What a run's ``config.json`` says beyond its configuration key: every setting but the
    score, agent, house and seed (and the run's records), hashed. Runs of one method that
    differ here (another adaptation, budget or detector) are not repeats of each other."""
    import hashlib

    from eal.config import RUN_RECORD_KEYS, without_added_defaults

    kept = {k: v for k, v in config.items()
            if k not in (*RUN_RECORD_KEYS, "score", "agent", "house", "seed")}
    blob = json.dumps(without_added_defaults(kept), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def find_runs(root: Path) -> list[RunRecord]:
    """Every finished run of ``root``: the run folders below it (a folder with
    ``config.json`` and ``metrics.json``; unfinished ones left out), or, when ``root`` is a
    file, the runs of a ``runs.csv`` a report wrote (:func:`write_runs_table`). A folder's
    own reports are not read: their runs are the folder's runs again."""
    root = Path(root)
    if root.is_file():
        return _read_runs_table(root)
    if not root.is_dir():
        raise InputError(f"report: {str(root)!r} is neither a folder of runs nor a "
                         f"{RUNS_TABLE}")
    runs = []
    for metrics_path in sorted(root.rglob("metrics.json")):
        config_path = metrics_path.with_name("config.json")
        if not config_path.exists():
            continue
        try:
            config = read_json(config_path)
            metrics = read_json(metrics_path)
        except (OSError, ValueError) as err:
            raise InputError(f"report: {str(metrics_path.parent)!r} has a broken file: {err}") \
                from err
        try:
            if not (isinstance(config, dict) and isinstance(metrics, dict)
                    and isinstance(metrics.get("rounds", []), list)
                    and all(isinstance(m, dict) for m in metrics.get("rounds", []))):
                raise TypeError("a JSON object of rounds")
            if not holds_rounds(metrics.get("rounds", []), int(config.get("rounds", 0))):
                continue  # unfinished: left out
            rounds = metrics["rounds"]
            for k, row in enumerate(rounds):
                for name in ROUND_METRICS:
                    check_metric(name, row.get(name), f"{str(metrics_path)!r} round {k}")
            runs.append(RunRecord(metrics_path.parent, method_of(config),
                                  config["detector"]["model"], int(config["house"]),
                                  int(config["seed"]), rounds, settings_fingerprint(config)))
        except (AttributeError, KeyError, TypeError, ValueError) as err:
            raise InputError(f"report: {str(metrics_path.parent)!r} is not an eal run "
                             f"(config.json or metrics.json lacks {err})") from err
    return runs


def source_folder(source: Path) -> Path:
    """The folder of a source of runs: the folder itself, or the one holding a
    ``runs.csv`` (where a report or a comparison of it goes by default)."""
    source = Path(source)
    return source if source.is_dir() else source.parent


def write_runs_table(runs: Sequence[RunRecord], path: Path) -> None:
    """Writes ``runs`` as a CSV table, one row per run and round: ``run`` (its folder),
    ``model``, ``method``, ``house``, ``seed``, ``round`` and the metrics of
    :data:`ROUND_METRICS` (empty where the run recorded none). Floats are written to full
    precision, so :func:`find_runs` reads back the same values."""
    rows = [{"run": str(r.path), "model": r.model, "method": r.method, "house": r.house,
             "seed": r.seed, "settings": r.settings, "round": k}
            | {m: metrics.get(m) for m in ROUND_METRICS}
            for r in runs for k, metrics in enumerate(r.rounds)]
    write_csv(Path(path), rows)


def _read_runs_table(path: Path) -> list[RunRecord]:
    """The runs of a table :func:`write_runs_table` wrote; a malformed table is an
    :class:`InputError` naming its line."""
    try:
        return _parse_runs_table(path)
    except (UnicodeDecodeError, csv.Error) as err:  # not text, or not CSV
        raise InputError(f"report: {str(path)!r} is not a {RUNS_TABLE} of eal report "
                         f"({err})") from err


def _parse_runs_table(path: Path) -> list[RunRecord]:
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        needed = {"run", "model", "method", "house", "seed", "round", *ROUND_METRICS}
        if reader.fieldnames is None or not needed <= set(reader.fieldnames):
            raise InputError(f"report: {str(path)!r} is not a {RUNS_TABLE} of eal report "
                             f"(its columns must include {sorted(needed)})")
        by_run: dict[tuple[str, tuple, str], list[dict]] = defaultdict(list)
        for line, row in enumerate(reader, start=2):
            try:
                key = (csv_value(row["model"]), csv_value(row["method"]), int(row["house"]),
                       int(row["seed"]))
                metrics = {"round": int(row["round"])} | {
                    m: None if row[m] in ("", None) else
                    check_metric(m, row[m], f"{str(path)!r} line {line}")
                    for m in ROUND_METRICS}
            except (TypeError, ValueError) as err:
                raise InputError(f"report: {str(path)!r} line {line}: {err}") from err
            by_run[(csv_value(row["run"]), key, row.get("settings") or "")].append(metrics)
    runs = []
    for (run, (model, method, house, seed), settings), rounds in by_run.items():
        rounds.sort(key=lambda m: m["round"])
        if [m["round"] for m in rounds] != list(range(len(rounds))):
            raise InputError(f"report: {str(path)!r}: run {run!r} does not list its rounds "
                             f"0, 1, 2, ... once each")
        runs.append(RunRecord(Path(run), method, model, house, seed, rounds, settings))
    if not runs:
        raise InputError(f"report: {str(path)!r} lists no run")
    return runs


def distinct_runs(runs: Sequence[RunRecord]) -> tuple[list[RunRecord], int]:
    """``runs`` with each run folder kept once, and how many were dropped: the same folder
    and configuration read twice (e.g. a folder and its report's ``runs.csv``) is one run, not
    two executions. Read twice with other metrics (a table written before the folder's run
    was executed again), it is an :class:`InputError`: which one is meant cannot be told."""
    kept: dict[tuple[Path, Key], RunRecord] = {}
    for r in runs:
        seen = kept.setdefault((Path(r.path).resolve(), r.key), r)
        if seen is not r and _round_metrics(seen) != _round_metrics(r):
            raise InputError(f"report: run {str(r.path)!r} is given twice with different "
                             "metrics (a runs.csv written before it was executed again?); "
                             "give one of them")
    return list(kept.values()), len(runs) - len(kept)


def strata(runs: Sequence[RunRecord], value: Callable[[RunRecord], float]) -> np.ndarray:
    """``value(run)`` of one method's ``runs`` as the stratified bootstrap reads them: a
    float64 array of shape (n_houses, n_runs_a_house), one row per house in increasing order,
    each row in seed order. The bootstrap resamples within a house and needs as many runs of
    every house, so a house with more runs than the fewest is cut to that many, its highest
    seeds dropped (:func:`runs_left_out` counts them)."""
    if not runs:
        raise InputError("strata: no runs")
    by_house: dict[int, list[float]] = defaultdict(list)
    for r in sorted(runs, key=lambda r: (r.house, r.seed)):
        by_house[r.house].append(value(r))
    n = min(len(v) for v in by_house.values())
    return np.array([v[:n] for _, v in sorted(by_house.items())], np.float64)


def runs_left_out(runs: Sequence[RunRecord]) -> int:
    """How many of one method's ``runs`` :func:`strata` drops: the runs of each house beyond
    the fewest any house has."""
    per_house = Counter(r.house for r in runs)
    fewest = min(per_house.values(), default=0)
    return sum(n - fewest for n in per_house.values())


def check_same_settings(runs: Sequence[RunRecord], what: str = "report") -> None:
    """Refuses runs of one (model, method) made with different settings
    (:attr:`RunRecord.settings`): pooled, they would read as repeats of one method."""
    seen: dict[tuple[str, str], RunRecord] = {}
    for r in runs:
        if not r.settings:
            continue
        first = seen.setdefault((r.model, r.method), r)
        if first.settings != r.settings:
            raise InputError(f"{what}: runs of {r.method} ({r.model}) were made with different "
                             f"settings, e.g. {str(first.path)!r} and {str(r.path)!r} (compare "
                             f"their config.json); report them apart")
