"""Detector weights that cannot run code when read.

A pickled ``.pt`` (ultralytics' format) can name any Python callable, and unpickling it runs
that callable with arguments of the file's choosing; even a file that only rebuilds network
layers hands ultralytics an architecture dict whose ``activation`` string it evaluates. So
eal never unpickles a detector. Its own weights (shipped, pretrained, retrained, adapted) are
**safetensors** files: tensors only, plus three text fields in the header,

- ``format``: ``eal-detector-weights/1``;
- ``architecture``: the model yaml as JSON (what ultralytics' ``DetectionModel`` is built
  from), checked by :func:`check_architecture` before anything is built: every layer must
  name a network layer class of ultralytics or torch, the activation a torch activation;
- ``class_names``: a JSON list of strings.

Loading builds the network from that checked architecture with eal's own code and copies the
tensors in (names and shapes must match exactly). A ``.pt`` from elsewhere is read with
torch's weights-only unpickler and no extra allowed globals (tensors and plain containers:
no class is constructed, no callable of the file's choosing is called); an ultralytics
checkpoint, which pickles its network, cannot be read that way and is refused with the
command that converts it (:func:`convert_checkpoint`, behind an explicit ``--trust``).
"""

from __future__ import annotations

import ast
import copy
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eal.errors import InputError

__all__ = [
    "FORMAT",
    "SUFFIX",
    "DetectorWeights",
    "architecture_of",
    "build_network",
    "check_architecture",
    "convert_checkpoint",
    "load_network",
    "local_architecture",
    "network_state",
    "package_architecture",
    "read_safetensors",
    "read_weights",
    "write_weights",
]

FORMAT = "eal-detector-weights/1"
SUFFIX = ".safetensors"

_ACTIVATION = re.compile(r"nn\.([A-Za-z][A-Za-z0-9_]*)\(\s*([0-9eE.+\-]*)\s*\)")
_MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*\.ya?ml")
_MAX_LAYERS = 1000


@dataclass(frozen=True)
class DetectorWeights:
    """A detector's weights as read from a file: ``state`` maps tensor names to float32 or
    integer ``torch.Tensor`` on the CPU; ``architecture`` is the checked model yaml (a dict);
    ``class_names`` the detector's classes in label-id order."""

    state: dict
    architecture: dict
    class_names: list[str]
    path: Path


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


def network_state(net) -> dict:
    """The tensors of a network as eal saves them: float tensors as float32, contiguous, on
    the CPU; others as they are."""
    state = {}
    for name, value in net.state_dict().items():
        value = value.detach().to("cpu")
        if value.is_floating_point():
            value = value.float()
        state[name] = value.contiguous().clone()
    return state


def _compact(tensor):
    """float16 where that loses nothing (ultralytics' checkpoints round the EMA through
    float16: a retrain's weights are exactly half-precision values), else as it is. Read
    back into a float32 network, the values are the same."""
    import torch

    if tensor.dtype == torch.float32:
        half = tensor.half()
        if torch.equal(half.float(), tensor):
            return half
    return tensor


def write_weights(path: str | os.PathLike, state: Mapping, architecture: Mapping,
                  class_names: Sequence[str]) -> Path:
    """Writes ``state`` (tensor name -> tensor) as an eal weights file, atomically (a
    temporary file renamed; a link at ``path`` is replaced, never followed).

    Returns:
        The path written.
    """
    from safetensors.torch import save

    path = Path(path)
    arch = check_architecture(dict(architecture))
    tensors = {k: _compact(v.detach().to("cpu").contiguous()) for k, v in state.items()}
    header = {"format": FORMAT, "architecture": json.dumps(arch, sort_keys=True),
              "class_names": json.dumps([str(c) for c in class_names])}
    from eal.files import atomic_write_bytes

    atomic_write_bytes(path, save(tensors, metadata=header))
    return path


def read_safetensors(path: Path) -> tuple[dict, dict[str, str]]:
    """The tensors and the header's text fields of a safetensors file (a regular file of at
    most 2 GiB), read without running anything the file could name.

    Raises:
        eal.InputError: not a regular file, or not a readable safetensors file.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    data = _read_regular(path)
    try:
        size = int.from_bytes(data[:8], "little")
        if len(data) < 8 or size > len(data) - 8:
            raise ValueError("the header's length runs past the end of the file")
        header = json.loads(data[8:8 + size])
        meta = header.get("__metadata__") or {} if isinstance(header, dict) else None
        if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
            raise ValueError("the header's metadata is not a map of strings")
        tensors = load(data)
    except (SafetensorError, ValueError, UnicodeDecodeError) as err:
        raise InputError(f"detector: {str(path)!r} is not a readable safetensors file: "
                         f"{err}") from err
    return tensors, meta


def _from_safetensors(path: Path) -> DetectorWeights:
    state, meta = read_safetensors(path)
    if meta.get("format") != FORMAT:
        raise InputError(f"detector: {str(path)!r} is not an eal weights file (format "
                         f"{meta.get('format')!r}, expected {FORMAT!r})")
    try:
        arch = json.loads(meta["architecture"])
        names = json.loads(meta["class_names"])
    except (KeyError, ValueError) as err:
        raise InputError(f"detector: {str(path)!r}: its header lacks a readable architecture "
                         f"or class names") from err
    # float16 on disk where that was lossless (_compact): float32 in memory.
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    return DetectorWeights(state, check_architecture(arch, f"{str(path)!r}'s architecture"),
                           _check_names(names, path), path)


def _check_names(names: Any, path: Path) -> list[str]:
    if isinstance(names, dict):  # ultralytics' {id: name}
        try:
            names = [names[k] for k in sorted(names, key=int)]
        except (TypeError, ValueError) as err:
            raise InputError(f"detector: {str(path)!r}: class names keyed by non-integers") \
                from err
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        raise InputError(f"detector: {str(path)!r}: class names must be a non-empty list of "
                         f"strings")
    return list(names)


_MAX_BYTES = 2 << 30


def _read_regular(path: Path) -> bytes:
    """The bytes of a regular file (no FIFO, device or directory; at most 2 GiB)."""
    import stat

    st = path.stat()
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"detector: {str(path)!r} is not a regular file")
    if st.st_size > _MAX_BYTES:
        raise InputError(f"detector: {str(path)!r} is larger than 2 GiB")
    return path.read_bytes()


def _from_plain_pt(path: Path) -> DetectorWeights:
    """A ``.pt`` read with torch's weights-only unpickler and no extra allowed globals: a
    dict ``{"state_dict": {name: tensor}, "architecture": yaml dict or ultralytics yaml name,
    "class_names": [str]}``."""
    import pickle

    import torch

    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, AttributeError, TypeError, ValueError,
            EOFError) as err:
        raise InputError(
            f"detector: refusing {str(path)!r}: it is a pickled checkpoint that torch's "
            f"weights-only reader cannot read without constructing classes the file names "
            f"(an ultralytics .pt pickles its network, and unpickling can run code). If you "
            f"trust where it comes from, convert it once: eal convert-weights "
            f"{str(path)!r} --trust (writes a .safetensors beside it). Reader: "
            f"{str(err).splitlines()[0] if str(err) else type(err).__name__}") from err
    if not (isinstance(ckpt, dict) and isinstance(ckpt.get("state_dict"), dict)
            and "architecture" in ckpt and "class_names" in ckpt):
        raise InputError(f"detector: {str(path)!r} holds tensors but not a detector: expected "
                         f"a dict with 'state_dict', 'architecture' and 'class_names'")
    arch = ckpt["architecture"]
    arch = package_architecture(arch) if isinstance(arch, str) else check_architecture(
        arch, f"{str(path)!r}'s architecture")
    state = ckpt["state_dict"]
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise InputError(f"detector: {str(path)!r}: state_dict must map names to tensors")
    return DetectorWeights(dict(state), arch, _check_names(ckpt["class_names"], path), path)


def read_weights(path: str | os.PathLike) -> DetectorWeights:
    """Reads detector weights without running any code the file could name: an eal
    ``.safetensors`` file, or a tensors-only ``.pt`` (:func:`_from_plain_pt`).

    Raises:
        eal.InputError: the file is missing, not a regular file, unreadable, an unpickling
            that would construct objects (with the command that converts a trusted file),
            or an architecture :func:`check_architecture` refuses.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"detector: weights file {str(path)!r} does not exist")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if path.suffix == SUFFIX:
        return _from_safetensors(path)
    if magic[:2] == b"PK" or magic[:1] == b"\x80":
        return _from_plain_pt(path)
    raise InputError(f"detector: {str(path)!r} is neither a .safetensors file nor a torch "
                     f"checkpoint")


def load_network(weights: DetectorWeights, class_names: Sequence[str] | None = None):
    """The ``DetectionModel`` of read weights: built from their checked architecture, every
    tensor copied in (names and shapes must match exactly), in eval mode on the CPU."""
    names = weights.class_names if class_names is None else list(class_names)
    if len(names) != len(weights.class_names):
        raise InputError(f"detector: {str(weights.path)!r} has {len(weights.class_names)} "
                         f"classes, the run has {len(names)}")
    net = build_network(weights.architecture, len(names), names)
    try:
        net.load_state_dict(weights.state, strict=True)
    except RuntimeError as err:
        raise InputError(f"detector: {str(weights.path)!r}: its tensors do not fit its "
                         f"architecture: {str(err).splitlines()[0]}") from err
    return net.float().eval()


def convert_checkpoint(source: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Converts an ultralytics ``.pt`` that **you trust** into an eal weights file.

    Reads the pickle with ultralytics' restricted loader (torch's weights-only unpickler
    with ultralytics' allow-list of its own layer classes); that loader still constructs the
    classes the file names, which is why eal never does this on its own and the CLI asks for
    ``--trust``. The network's architecture is checked (:func:`check_architecture`) and its
    tensors (the EMA weights where the checkpoint has them) written as float32.

    Returns:
        The ``.safetensors`` written (default: beside ``source``).
    """
    from eal.detector.ultralytics_glue import prepare_ultralytics

    prepare_ultralytics()
    from ultralytics.nn.tasks import torch_safe_load

    source = Path(source)
    if not source.is_file():
        raise InputError(f"convert-weights: {str(source)!r} does not exist")
    out = Path(out) if out is not None else source.with_suffix(SUFFIX)
    try:
        ckpt, _ = torch_safe_load(str(source), safe_only=True)
    except Exception as err:
        raise InputError(f"convert-weights: cannot read {str(source)!r}: {err}") from err
    net = ckpt.get("ema") or ckpt.get("model") if isinstance(ckpt, dict) else None
    if net is None or not hasattr(net, "state_dict") or not isinstance(
            getattr(net, "yaml", None), dict):
        raise InputError(f"convert-weights: {str(source)!r} is not an ultralytics detection "
                         f"checkpoint")
    names = getattr(net, "names", None)
    return write_weights(out, network_state(net.float()), net.yaml,
                         _check_names(names, source))
