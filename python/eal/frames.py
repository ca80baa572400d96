"""A collection buffer's frames, in memory or on disk.

At the paper's budget a simulator run collects about 4,000 frames of 640 px (~4.9 GB as
uint8 arrays); held in a list they decide the run's memory. :class:`FrameStore` on a folder
writes each frame once, atomically, as its own ``.npy`` file named by its id and its key
(the lattice state in a simulator), and reads frames back on demand, keeping only the most
recent few in memory; whatever asks for frames (selection, the encoder, the annotation
dataset, the refresh after retraining) reads them one batch at a time. Without a folder it
is a plain in-memory list, for tests and small runs. With a ``reader`` it holds references
(a replay dataset's frame paths) and reads each frame from its file when asked: recorded
frames are never copied.
"""

from __future__ import annotations

import os
import re
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eal.errors import InputError

__all__ = ["FrameStore", "FrameSubset"]


def frame_file_ok(path: Path) -> bool:
    """Whether ``path`` is a regular ``.npy`` file holding a whole uint8 ``(H, W, 3)`` array
    (its header read, its length checked; no pickle)."""
    import stat

    try:
        st = path.lstat()
        if not stat.S_ISREG(st.st_mode):
            return False
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                return False
            offset = fh.tell()
    except (OSError, ValueError, SyntaxError):
        return False
    return (dtype == np.uint8 and len(shape) == 3 and shape[2] == 3 and not fortran
            and st.st_size == offset + int(np.prod(shape)))


class FrameStore(Sequence[np.ndarray]):
    """Frames by id ``0..len-1``, uint8 ``(H, W, 3)`` each.

    Args:
        folder: where frames go (created; frames an earlier attempt left there are reused
            by :meth:`adopt`, or removed by :meth:`clear`); ``None`` keeps them in memory.
        cache: how many recently used frames stay in memory (on disk or by reference).
        reader: reads a frame from the reference :meth:`append` was given (then nothing is
            written); exclusive with ``folder``.
    """

    def __init__(self, folder: str | os.PathLike | None = None, cache: int = 64,
                 reader: Callable[[Any], np.ndarray] | None = None) -> None:
        if cache < 0:
            raise InputError(f"frames: cache must be >= 0, got {cache}")
        if folder is not None and reader is not None:
            raise InputError("frames: a store keeps frames in a folder or by reference, "
                             "not both")
        self.folder = Path(folder) if folder is not None else None
        self.cache = cache
        self.reader = reader
        self._refs: list[Any] = []
        self._memory: list[np.ndarray] = []
        self._keys: list[str] = []
        self._recent: OrderedDict[int, np.ndarray] = OrderedDict()
        if self.folder is not None:
            if self.folder.is_symlink():
                # The store deletes frames in its folder: never through a link it did not make.
                raise InputError(f"frames: {str(self.folder)!r} is a symbolic link; eal does "
                                 f"not follow links inside a run folder (remove it)")
            self.folder.mkdir(parents=True, exist_ok=True)

    # ----------------------------------------------------------------- writing

    def _path(self, index: int, key: str) -> Path:
        assert self.folder is not None
        return self.folder / f"frame_{index:06d}_{key}.npy"

    @staticmethod
    def _name(key: object) -> str:
        """A key as a file-name part: ``(3, 17)`` -> ``3-17``."""
        return re.sub(r"[^0-9A-Za-z]+", "-", str(key)).strip("-")

    def _write(self, index: int, key: str, rgb: np.ndarray) -> None:
        path = self._path(index, key)
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            np.save(fh, rgb, allow_pickle=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    def append(self, rgb: np.ndarray, key: object = "", ref: Any = None) -> int:
        """Adds a frame (``key`` names it on disk, e.g. its state; ``ref`` is where the
        reader finds it); returns its id."""
        rgb = np.ascontiguousarray(rgb, np.uint8)
        index = len(self)
        if self.reader is not None:
            if ref is None:
                raise InputError("frames: a store by reference needs each frame's ref")
            self._refs.append(ref)
            self._remember(index, rgb)
        elif self.folder is None:
            self._memory.append(rgb)
        else:
            name = self._name(key)
            self._keys.append(name)
            self._write(index, name, rgb)
            self._remember(index, rgb)
        return index

    def adopt(self, keys: Sequence[object]) -> bool:
        """Takes over the frames an interrupted attempt wrote, when the folder holds one for
        each of ``keys`` in order (frame ``k`` under key ``keys[k]``); otherwise leaves the
        store as it was and returns False, so that the caller renders them again."""
        if self.folder is None or len(self):
            return False
        names = [self._name(k) for k in keys]
        if not all(frame_file_ok(self._path(k, key)) for k, key in enumerate(names)):
            return False
        self._keys = names
        for path in self.folder.glob("frame_*"):  # what the attempt wrote after its checkpoint
            index = path.name.split("_")[1].split(".")[0]
            if not index.isdigit() or int(index) >= len(names):
                path.unlink(missing_ok=True)
        return True

    def clear(self) -> None:
        """Empties the store (and its folder's frames)."""
        self._memory.clear()
        self._keys.clear()
        self._refs.clear()
        self._recent.clear()
        if self.folder is not None and self.folder.is_dir():
            for path in self.folder.glob("frame_*"):
                path.unlink(missing_ok=True)

    # ----------------------------------------------------------------- reading

    def __len__(self) -> int:
        if self.reader is not None:
            return len(self._refs)
        return len(self._memory) if self.folder is None else len(self._keys)

    def _check(self, index: int) -> int:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame {index} of {n}")
        return index % n

    def _remember(self, index: int, rgb: np.ndarray) -> None:
        if self.cache == 0:
            return
        self._recent[index] = rgb
        self._recent.move_to_end(index)
        while len(self._recent) > self.cache:
            self._recent.popitem(last=False)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self[k] for k in range(*index.indices(len(self)))]
        index = self._check(int(index))
        if self.folder is None and self.reader is None:
            return self._memory[index]
        hit = self._recent.get(index)
        if hit is not None:
            self._recent.move_to_end(index)
            return hit
        if self.reader is not None:
            rgb = np.asarray(self.reader(self._refs[index]), np.uint8)
        else:
            path = self._path(index, self._keys[index])
            try:
                rgb = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise InputError(f"frames: {str(path)!r} is not readable ({err})") from err
            if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
                raise InputError(f"frames: {str(path)!r} holds a {rgb.dtype} array of shape "
                                 f"{rgb.shape}, not a uint8 (H, W, 3) frame")
        self._remember(index, rgb)
        return rgb

    def __iter__(self) -> Iterator[np.ndarray]:
        for k in range(len(self)):
            yield self[k]

    def nbytes_in_memory(self) -> int:
        """Bytes of frames held in memory now (all of them without a folder)."""
        frames = self._memory if self.folder is None and self.reader is None \
            else self._recent.values()
        return int(sum(f.nbytes for f in frames))


class FrameSubset(Sequence[np.ndarray]):
    """Some frames of a store (``ids``, in that order) as a sequence of their own, read from
    the store only when indexed: a buffer's unannotated frames, say, without holding them
    all in memory at once. Indexing takes an int or a slice (a list of frames)."""

    def __init__(self, store: Sequence[np.ndarray], ids: Sequence[int]) -> None:
        self.store = store
        self.ids = [int(i) for i in ids]

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self.store[i] for i in self.ids[index]]
        return self.store[self.ids[index]]
