"""Run configuration: presets, config files, and their validation."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

try:
    import tomllib  # Python >= 3.11
except ImportError:  # pragma: no cover - Python 3.10: the same parser as a package
    import tomli as tomllib

from eal.agents import check_settings as check_agent
from eal.backends.registry import check_settings as check_env
from eal.checks import check_count
from eal.detector import DetectorConfig
from eal.errors import InputError
from eal.oracle import ORACLES
from eal.oracle import check_settings as check_oracle
from eal.selection import check_settings as check_selection

__all__ = ["ADDED_SETTINGS", "ORACLES", "PRESETS", "QUICK_DETECTOR", "SECTIONS", "RunConfig",
           "apply_settings", "from_sections", "load_config", "read_settings",
           "without_added_defaults"]

RUN_RECORD_KEYS = ("suite", "initial_detector")
"""What a run's ``config.json`` records beside its settings (not settings themselves)."""

SECTIONS: dict[str, dict[str, str]] = {
    "budget": {"rounds": "rounds", "steps": "steps", "annotations": "annotations",
               "eval_frames": "eval_frames", "trajectories": "trajectories"},
    "selection": {"score": "score", "pool_factor": "pool_factor",
                  "resnet_weights": "resnet_weights"},
    "agent": {"name": "agent", "candidates": "candidates", "kappa": "kappa",
              "forest_trees": "forest_trees", "surrogate": "surrogate"},
    "env": {"name": "env", "data": "data", "house": "house", "any_house": "any_house"},
    "oracle": {"name": "oracle", "owl_weights": "owl_weights", "review": "review"},
}
"""A configuration's tables (``[budget]``, ``[selection]``, ``[agent]``, ``[env]``,
``[oracle]``, beside ``[detector]`` and the top-level ``seed``): section key -> the setting
it is. The flat keys (``rounds = 3``, ``agent = "frontier"``, as ``config.json`` holds them)
still work; a section given as a table is read into them."""

SECTION_CHECKS = {"selection": check_selection, "agent": check_agent, "env": check_env,
                  "oracle": check_oracle}
"""Each section's check, by the module that owns the section (the detector's is
:class:`eal.detector.DetectorConfig`'s own); each takes the section's settings by their flat
names and raises :class:`eal.InputError`."""


@dataclass(frozen=True)
class RunConfig:
    """One run of Algorithm 1.

    Attributes:
        rounds, steps, annotations: R, T and A (paper: 10, 400, 20).
        score: a scoring method (``discrepancy``, ``count``, ``entropy``, ``random``, ``oracle``).
        agent: ``adaptive``, ``frontier``, ``sweep`` or ``random``.
        house: the adaptation house: a seed of the embedded suite (``house``), or the index
            of one of the ProcTHOR file's adaptation houses (``thor``: 0 to 9).
        any_house: let ``house`` name a suite house that is not an adaptation house (one
            of the pretraining houses the initial detector learnt from, or any other seed);
            off, such a house is refused (``house`` backend).
        seed: seeds the start state, the agent, the selection and ``random``.
        eval_frames: the held-out set's size (paper: 1000).
        pool_factor: stage 1 keeps ``pool_factor * A`` candidates (paper: 3).
        candidates: destinations the Adaptive agent compares (paper: 50).
        kappa: UCB exploration weight (paper: 3).
        forest_trees: trees of the surrogate forest (scikit-learn's default: 100).
        surrogate: the forest's backend, ``sklearn`` (the default) or ``rust``
            (:class:`eal.Forest`, faster; see docs/benchmarks.md).
        resnet_weights: a local ResNet state dict for the CCMS features, or None for the frozen
            initial detector's backbone.
        env: the backend (:mod:`eal.backends`): ``house`` (the embedded MuJoCo suite),
            ``thor`` (AI2-THOR on ProcTHOR houses) or ``replay`` (recorded trajectories).
        data: the backend's data on disk: the replay dataset's folder (``replay``), the
            ProcTHOR houses file, ``.jsonl`` or ``.jsonl.gz`` (``thor``).
        trajectories: recorded trajectories replayed per round (paper: 10).
        oracle: ``ground-truth`` (the simulator's, or the replay dataset's labels) or ``owl``
            (OWLv2 proposals, see :mod:`eal.oracle`).
        owl_weights: the local OWLv2 folder (``oracle = "owl"``).
        review: with ``owl``, a person corrects each batch (the run pauses for it).
        detector: the detector's configuration.
    """

    rounds: int = 10
    steps: int = 400
    annotations: int = 20
    score: str = "discrepancy"
    agent: str = "adaptive"
    house: int = 1000
    any_house: bool = False
    seed: int = 0
    eval_frames: int = 1000
    pool_factor: int = 3
    candidates: int = 50
    kappa: float = 3.0
    forest_trees: int = 100
    surrogate: str = "sklearn"
    resnet_weights: str | None = None
    env: str = "house"
    data: str | None = None
    trajectories: int = 10
    oracle: str = "ground-truth"
    owl_weights: str | None = None
    review: bool = False
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        # The budget and the seed are the run's own; every other section is checked by the
        # module that owns it (SECTION_CHECKS), by the settings' flat names.
        for name in ("rounds", "steps", "annotations", "eval_frames", "trajectories"):
            check_count(name, getattr(self, name), 1, BUDGET_CAPS.get(name))
        check_count("seed", self.seed, 0)
        if self.annotations > self.steps:
            raise InputError(f"config: annotations ({self.annotations}) must not exceed steps "
                             f"({self.steps}) (A < T)")
        for section, check in SECTION_CHECKS.items():
            check(**{name: getattr(self, name) for name in SECTIONS[section].values()})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def identity(self) -> dict[str, Any]:
        """What names this configuration's run (sweep folder names, the same-settings checks
        of a resume): :meth:`to_dict` less the settings added after runs were recorded, where
        they hold their default (:data:`ADDED_SETTINGS`), so runs recorded before keep their
        names and resume."""
        return without_added_defaults(json.loads(json.dumps(self.to_dict())))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """The configuration a run directory's ``config.json`` holds (checked as a file is)."""
        data = {k: v for k, v in data.items() if k not in RUN_RECORD_KEYS}
        return _merge(PRESETS["quick"], data, "config.json")


ADDED_SETTINGS: dict[tuple[str, ...], Any] = {("detector", "retrain_interpolation"): 1.0,
                                              ("detector", "retrain_rehearsal"): 0.0,
                                              ("detector",
                                               "retrain_ignore_absent_classes"): False,
                                              ("detector",
                                               "retrain_restore_absent_classes"): False,
                                              ("detector",
                                               "retrain_distill_absent_classes"): False,
                                              ("detector", "retrain_distill_min_frames"): 0,
                                              ("detector",
                                               "retrain_distill_background_only"): False,
                                              ("detector", "retrain_pseudo_labels"): 0.0,
                                              ("detector",
                                               "retrain_pseudo_label_conf"): 0.5,
                                              ("detector",
                                               "retrain_pseudo_label_missed"): "boxes",
                                              ("any_house",): False}
"""Settings added after runs were recorded, by path in :meth:`RunConfig.to_dict`, with the
default that reproduces what those runs did."""


def without_added_defaults(data: dict[str, Any]) -> dict[str, Any]:
    """A configuration dict (as ``config.json`` holds one) less every added setting that holds
    its default (:data:`ADDED_SETTINGS`)."""
    import copy

    data = copy.deepcopy(data)
    for path, default in ADDED_SETTINGS.items():
        parent = data
        for key in path[:-1]:
            parent = parent.get(key) if isinstance(parent, dict) else None
        if isinstance(parent, dict) and path[-1] in parent and parent[path[-1]] == default:
            del parent[path[-1]]
    return data


BUDGET_CAPS = {"rounds": 10_000, "steps": 1_000_000, "annotations": 1_000_000,
               "eval_frames": 1_000_000, "trajectories": 1_000_000}
"""Upper bounds of the budget's counts (:func:`eal.checks.check_count`)."""


QUICK_DETECTOR = DetectorConfig(
    model="yolov5nu.yaml", image_size=320, pretrain_houses=64, pretrain_frames=30,
    pretrain_min_objects=1, pretrain_epochs=24, pretrain_lr=0.01, pretrain_nominal_batch=16,
    retrain_epochs=20, retrain_lr=0.01, retrain_warmup_epochs=0.0, retrain_nominal_batch=16,
    retrain_freeze=10, batch=16)
"""The quick preset's detector: the recipe of the weights shipped with the package
(``eal/weights/``), so that a fresh install needs no pretraining (docs/benchmarks.md)."""

PRESETS: dict[str, RunConfig] = {
    # Sized for a 2-core CPU: a small detector pretrained from scratch at 320 px on all 64
    # pretraining houses (shipped with the package), a short budget, and an adaptation that
    # keeps the backbone frozen (docs/benchmarks.md: what was measured).
    # 40 annotations a round (the paper: 20 over 10 rounds): retrained from the initial
    # weights, this detector needs about 100 annotated frames before it gains on its house
    # (60: -0.18 mAP50, 120: +0.10; docs/benchmarks.md), and 3 rounds keep a run in minutes.
    # The retrain is 20 epochs, the setting of the CPU sweeps (docs/results-cpu.md): 120
    # random frames gave 0.693 against 0.711 at 30 epochs, in two thirds of the time.
    "quick": RunConfig(rounds=3, steps=200, annotations=40, eval_frames=200, house=1000,
                       detector=QUICK_DETECTOR),
    # The paper's real-robot budget (R = 5 rounds of 10 recorded trajectories, A = 20, 640 px,
    # YOLOv5m pretrained 100 epochs at lr 0.05): a GPU machine and a replay dataset.
    "robot": RunConfig(
        env="replay", rounds=5, steps=200, annotations=20, trajectories=10,
        detector=DetectorConfig(model="yolov5mu.yaml", image_size=640, pretrain_epochs=100,
                                pretrain_lr=0.05, retrain_epochs=50, retrain_lr=0.02, batch=16,
                                device="0"),
    ),
    # The paper's budget (R = 10, T = 400, A = 20, 640 px; adaptation 50 epochs at lr 0.02)
    # on a GPU machine. The paper fine-tunes COCO weights for 50 epochs at lr 0.002; from
    # scratch that rate does not learn, so the preset pretrains 100 epochs at the from-scratch
    # rate of the quick recipe (lr 0.01, every batch an optimiser step): yolov5su at 320 px,
    # 960 frames, 10 epochs reached mAP50 0.305 so, 0.008 at lr 0.002 (docs/benchmarks.md).
    "paper": RunConfig(
        rounds=10, steps=400, annotations=20, eval_frames=1000, house=1000,
        detector=DetectorConfig(model="yolov5su.yaml", image_size=640, pretrain_houses=64,
                                pretrain_frames=100, pretrain_epochs=100, pretrain_lr=0.01,
                                pretrain_nominal_batch=16, retrain_epochs=50, retrain_lr=0.02,
                                batch=16, device="0"),
    ),
}


# The paper's budget in the paper's simulator: AI2-THOR on a local ProcTHOR file (``data``,
# ``eal run --env thor --procthor-houses FILE``), adaptation house 0 of its last 10 (docs/thor.md).
PRESETS["thor"] = replace(PRESETS["paper"], env="thor", house=0)



def from_sections(settings: dict[str, Any], where: str) -> dict[str, Any]:
    """``settings`` with every section table (:data:`SECTIONS`) read into flat keys.

    Raises:
        InputError: a key a section does not have (naming the section's keys), or a setting
            given twice (in its section and flat).
    """
    flat = {k: v for k, v in settings.items() if not (k in SECTIONS and isinstance(v, dict))}
    for section, keys in SECTIONS.items():
        table = settings.get(section)
        if not isinstance(table, dict):
            continue
        unknown = sorted(set(table) - set(keys))
        if unknown:
            raise InputError(f"config: unknown key(s) {unknown} in {where}'s [{section}]; "
                             f"known: {sorted(keys)}")
        for key, value in table.items():
            name = keys[key]
            if name in flat:
                raise InputError(f"config: {name!r} is set twice in {where} (in [{section}] "
                                 f"and outside it)")
            flat[name] = value
    return flat


def _merge(base: Any, overrides: dict[str, Any], where: str) -> Any:
    if isinstance(base, RunConfig):
        overrides = from_sections(overrides, where)
    known = {f.name: f for f in fields(base)}
    unknown = sorted(set(overrides) - set(known))
    if unknown:
        raise InputError(f"config: unknown key(s) {unknown} in {where}; known: {sorted(known)}")
    changes = {}
    for name, value in overrides.items():
        current = getattr(base, name)
        if isinstance(current, DetectorConfig):
            if not isinstance(value, dict):
                raise InputError(f"config: {where}.{name} must be a table, got {value!r}")
            changes[name] = _merge(current, value, f"{where}.{name}")
            continue
        expected = type(current) if current is not None else (str, type(None))
        if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, expected) or (isinstance(value, bool)
                                               and not isinstance(current, bool)):
            raise InputError(f"config: {where}.{name} must be {type(current).__name__}, got "
                             f"{value!r}")
        changes[name] = value
    return replace(base, **changes)


def read_settings(path: str | Path) -> dict[str, Any]:
    """The table of settings in a ``.toml`` or ``.json`` file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"config: file {str(path)!r} does not exist")
    try:
        text = path.read_text()
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except (ValueError, ImportError) as err:
        raise InputError(f"config: cannot parse {str(path)!r}: {err}") from err
    except RecursionError as err:
        raise InputError(f"config: {str(path)!r} is nested too deeply to be settings") from err
    if not isinstance(data, dict):
        raise InputError(f"config: {str(path)!r} must hold a table of settings")
    return data


def settings_from_assignments(assignments: list[str]) -> dict[str, Any]:
    """A table of settings from ``KEY=VALUE`` strings (``eal run --set``, ultralytics'
    convention): ``detector.KEY`` (or a bare key that only the detector has) sets the
    detector's, ``SECTION.KEY`` a section's (``agent.kappa=2``, :data:`SECTIONS`); values
    read as TOML literals (``3``, ``0.35``, ``true``, ``"text"``) and anything else as text
    (``detector.model=yolov5su.yaml``). Unknown keys are refused when
    the table is applied (:func:`apply_settings`), naming the known ones."""
    detector_keys = {f.name for f in fields(DetectorConfig)}
    run_keys = {f.name for f in fields(RunConfig)}
    table: dict[str, Any] = {}
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"config: --set takes KEY=VALUE, got {item!r}")
        try:
            value = tomllib.loads(f"value = {text}")["value"]
        except tomllib.TOMLDecodeError:
            value = text
        parts = key.split(".")
        if len(parts) == 1 and key not in run_keys and key in detector_keys:
            parts = ["detector", key]
        if len(parts) > 2 or (len(parts) == 2 and parts[0] not in ("detector", *SECTIONS)):
            raise InputError(f"config: --set {key!r}: the sections are "
                             f"{['detector', *SECTIONS]}")
        target = table.setdefault(parts[0], {}) if len(parts) == 2 else table
        target[parts[-1]] = value
    return table


def apply_settings(config: RunConfig, settings: dict[str, Any], where: str) -> RunConfig:
    """``config`` updated by a table of settings; unknown keys and wrong types raise
    :class:`eal.InputError` naming ``where`` and the key."""
    return _merge(config, settings, where)


def load_config(preset: str = "quick", path: str | Path | None = None,
                overrides: dict[str, Any] | None = None) -> RunConfig:
    """A preset, updated by a config file (``.json`` or ``.toml``), then by ``overrides``
    (the command line). Unknown keys and wrong types raise :class:`eal.InputError`."""
    if preset not in PRESETS:
        raise InputError(f"config: unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    config = PRESETS[preset]
    if path is not None:
        config = _merge(config, read_settings(path), str(path))
    if overrides:
        config = _merge(config, {k: v for k, v in overrides.items() if v is not None},
                        "the command line")
    return config
