"""Work-arounds for third-party packages, kept in one place."""

from __future__ import annotations

import os
import sys

__all__ = ["hide_triton_without_gpu"]


def hide_triton_without_gpu() -> None:
    """On machines without an NVIDIA GPU, makes ``import triton`` fail cleanly.

    torch imports triton lazily (deterministic mode, torchvision ops, dynamo), and triton's
    bundled LLVM crashes the process (SIGSEGV) once Mesa's software OpenGL, which bundles its
    own LLVM, is loaded, as it is for MuJoCo's renderer on a CPU machine. Triton only serves
    GPU kernels, so hiding it there loses nothing; with a GPU, nothing changes.
    """
    if "triton" in sys.modules:
        return
    if any(os.path.exists(p) for p in ("/dev/nvidia0", "/dev/nvidiactl", "/dev/dxg")):
        return
    sys.modules["triton"] = None  # type: ignore[assignment]
