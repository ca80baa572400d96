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

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eal.detector.architecture import build_network, check_architecture, package_architecture
from eal.errors import InputError

__all__ = ["FORMAT", "SUFFIX", "DetectorWeights", "convert_checkpoint", "load_network",
           "network_state", "read_safetensors", "read_weights", "write_weights"]

FORMAT = "eal-detector-weights/1"
SUFFIX = ".safetensors"


@dataclass(frozen=True)
class DetectorWeights:
    """A detector's weights as read from a file: ``state`` maps tensor names to float32 or
    integer ``torch.Tensor`` on the CPU; ``architecture`` is the checked model yaml (a dict);
    ``class_names`` the detector's classes in label-id order."""

    state: dict
    architecture: dict
    class_names: list[str]
    path: Path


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
