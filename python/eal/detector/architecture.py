"""A detector's architecture as data, checked before anything is built from it: the model
yaml as a plain table (from ultralytics' package folder, or a local file) and
:func:`check_architecture`, which allows only network layer classes of ultralytics or torch,
a torch activation and literal arguments (ultralytics evaluates these strings when it builds
a network: an unchecked one could run code); then :func:`build_network` builds it with
eal's own code."""

from __future__ import annotations

import ast
import copy
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from eal.errors import InputError

__all__ = ["architecture_of", "build_network", "check_architecture", "local_architecture",
           "package_architecture"]


_ACTIVATION = re.compile(r"nn\.([A-Za-z][A-Za-z0-9_]*)\(\s*([0-9eE.+\-]*)\s*\)")


_MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*\.ya?ml")


_MAX_LAYERS = 1000


def _layer_class(name: Any, where: str):
    """The network layer class a model yaml's module name resolves to in ultralytics'
    ``parse_model`` (``nn.X``: ``torch.nn.X``; otherwise a name in ``ultralytics.nn.tasks``),
    or :class:`eal.InputError` when it is not a ``torch.nn.Module`` subclass."""
    import torch
    from ultralytics.nn import tasks

    if not isinstance(name, str) or not name:
        raise InputError(f"{where}: a layer's module must be a class name, got {name!r}")
    if name.startswith("nn."):
        found = getattr(torch.nn, name[3:], None)
    elif name.startswith("torchvision."):
        found = None  # parse_model imports torchvision.ops lazily: not a layer eal builds
    else:
        found = vars(tasks).get(name)
    if not (isinstance(found, type) and issubclass(found, torch.nn.Module)):
        raise InputError(f"{where}: module {name!r} is not a network layer of ultralytics or "
                         f"torch (refused: building it could run code)")
    return found


def _check_value(value: Any, where: str, depth: int = 0) -> None:
    """A layer argument: numbers, booleans, None, strings that are names or Python literals
    (``parse_model`` reads them with ``ast.literal_eval``), or lists of those."""
    if depth > 4:
        raise InputError(f"{where}: arguments nested too deeply")
    if value is None or isinstance(value, bool | int | float):
        return
    if isinstance(value, str):
        if len(value) > 64:
            raise InputError(f"{where}: argument {value[:20]!r}... is too long")
        if value.isidentifier():
            return
        try:
            ast.literal_eval(value)
        except (ValueError, SyntaxError) as err:
            raise InputError(f"{where}: argument {value!r} is neither a name nor a "
                             f"literal") from err
        return
    if isinstance(value, list):
        for item in value:
            _check_value(item, where, depth + 1)
        return
    raise InputError(f"{where}: argument {value!r} of type {type(value).__name__} is not "
                     f"allowed")


def check_architecture(arch: Any, where: str = "architecture") -> dict:
    """Checks a model yaml (a dict, as ``yaml.safe_load`` or JSON gives it) before
    ultralytics builds it, and returns a deep copy.

    ultralytics' ``parse_model`` evaluates the ``activation`` string and calls every layer's
    module by name; a crafted yaml could name any function of its module. Accepted: an
    activation of the form ``nn.Name()`` or ``nn.Name(number)`` naming a ``torch.nn``
    module; layers ``[from, repeats, module, args]`` whose module is a network layer class
    (:func:`_layer_class`); arguments that are numbers, names or literals.

    Raises:
        eal.InputError: naming the first thing refused.
    """
    if not isinstance(arch, dict):
        raise InputError(f"{where}: must be a mapping (a model yaml), got "
                         f"{type(arch).__name__}")
    act = arch.get("activation")
    if act is not None:
        match = _ACTIVATION.fullmatch(act) if isinstance(act, str) else None
        if match is None:
            raise InputError(f"{where}: activation {act!r} is not of the form nn.Name() "
                             f"(refused: ultralytics evaluates it as code)")
        _layer_class(f"nn.{match.group(1)}", where)
        if match.group(2):
            try:
                float(match.group(2))
            except ValueError as err:
                raise InputError(f"{where}: activation {act!r}: bad argument") from err
    layers = []
    for part in ("backbone", "head"):
        value = arch.get(part)
        if not isinstance(value, list):
            raise InputError(f"{where}: {part!r} must be a list of layers")
        layers.extend(value)
    if not layers or len(layers) > _MAX_LAYERS:
        raise InputError(f"{where}: {len(layers)} layers (1 to {_MAX_LAYERS} allowed)")
    for i, layer in enumerate(layers):
        here = f"{where}: layer {i}"
        if not (isinstance(layer, list) and len(layer) == 4):
            raise InputError(f"{here}: must be [from, repeats, module, args]")
        source, repeats, module, args = layer
        sources = source if isinstance(source, list) else [source]
        if not sources or not all(isinstance(s, int) and not isinstance(s, bool)
                                  for s in sources):
            raise InputError(f"{here}: 'from' must be an integer or a list of integers")
        if not (isinstance(repeats, int) and not isinstance(repeats, bool) and
                1 <= repeats <= 64):
            raise InputError(f"{here}: repeats must be an integer in [1, 64]")
        _layer_class(module, here)
        if not isinstance(args, list):
            raise InputError(f"{here}: args must be a list")
        _check_value(args, here)
    for key in ("nc", "reg_max", "channels"):
        value = arch.get(key)
        if value is not None and not (isinstance(value, int) and not isinstance(value, bool)
                                      and 0 < value <= 100_000):
            raise InputError(f"{where}: {key} must be a positive integer, got {value!r}")
    scales = arch.get("scales")
    if scales is not None:
        if not (isinstance(scales, dict) and all(
                isinstance(v, list) and all(isinstance(x, int | float) and
                                            not isinstance(x, bool) for x in v)
                for v in scales.values())):
            raise InputError(f"{where}: scales must map names to lists of numbers")
    return copy.deepcopy(arch)


def package_architecture(name: str) -> dict:
    """The model yaml that ultralytics ships under ``name`` (``yolov5nu.yaml``: the v5u
    yaml at scale n), read from ultralytics' own package folder only, never from the
    working directory, and checked."""
    import yaml
    from ultralytics import __file__ as ultralytics_init

    if not isinstance(name, str) or not _MODEL_NAME.fullmatch(name):
        raise InputError(f"detector: {name!r} is not a model yaml name")
    path = Path(name)
    # ultralytics' naming: a scale letter after the version (yolov5nu -> yolov5u at scale n).
    unified = re.sub(r"(\d+)([nslmx])(.+)?$", r"\1\3", path.stem)
    scale_match = re.search(r"\d+([nslmx])", path.stem)
    models = Path(ultralytics_init).parent / "cfg" / "models"
    found = None
    # The v5u yamls are yolov5.yaml (ultralytics' anchor-free v5), named yolov5nu etc.
    for stem in (path.stem, unified, re.sub(r"(\d)u$", r"\1", unified)):
        hits = sorted(models.rglob(f"{stem}{path.suffix}"))
        if hits:
            found = hits[0]
            break
    if found is None:
        raise InputError(f"detector: unknown model {name!r}: ultralytics has no such yaml "
                         f"(e.g. yolov5nu.yaml, yolov5su.yaml, yolov8n.yaml)")
    arch = yaml.safe_load(found.read_text())
    if scale_match and isinstance(arch, dict):
        arch["scale"] = scale_match.group(1)
    if isinstance(arch, dict):
        arch["yaml_file"] = name
    return check_architecture(arch, f"ultralytics' {found.name}")


def local_architecture(path: str | os.PathLike) -> dict:
    """A model yaml file of the user's, parsed safely and checked
    (:func:`check_architecture`)."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
        arch = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise InputError(f"detector: cannot read the model yaml {str(path)!r}: {err}") from err
    if isinstance(arch, dict):
        arch.setdefault("yaml_file", path.name)
        scale = re.search(r"\d+([nslmx])", path.stem)
        if scale and "scale" not in arch and isinstance(arch.get("scales"), dict) \
                and scale.group(1) in arch["scales"]:
            arch["scale"] = scale.group(1)
    return check_architecture(arch, f"model yaml {str(path)!r}")


def architecture_of(model: str) -> dict:
    """The checked architecture a :class:`~eal.detector.DetectorConfig` ``model`` names: a
    local yaml file, else one that ultralytics ships."""
    if Path(model).is_file():
        return local_architecture(model)
    return package_architecture(model)


def build_network(architecture: Mapping, n_classes: int,
                  class_names: Sequence[str] | None = None, verbose: bool = False,
                  channels: int = 3):
    """An ultralytics ``DetectionModel`` of ``architecture`` (checked again here) with
    ``n_classes`` outputs, randomly initialised by torch's generator; its ``names`` are
    ``class_names`` when given."""
    from ultralytics.nn.tasks import DetectionModel

    arch = check_architecture(dict(architecture))
    net = DetectionModel(arch, ch=int(channels), nc=int(n_classes), verbose=verbose)
    if class_names is not None:
        net.names = dict(enumerate(class_names))
    return net
