"""Type stubs of the private Rust extension ``eal._eal`` (re-exported by ``eal``)."""

from collections.abc import Sequence
from typing import Literal, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "Forest",
    "Lattice",
    "Plan",
    "__version__",
    "ccms",
    "discrepancy",
    "discrepancy_batch",
    "kmedoids",
    "plan",
]

__version__: str

_StateLike = int | tuple[int, int, int, int] | Sequence[int]

@final
class Forest:
    """A fitted histogram random-forest regressor (the Rust surrogate of the Adaptive agent).

    Hyper-parameters mean what scikit-learn's ``RandomForestRegressor`` means by them, with its
    defaults: fully grown trees on squared error, every feature tried at every split,
    ``min_samples_split=2``, ``min_samples_leaf=1``, a bootstrap of ``n`` draws per tree.
    Thresholds are searched over at most ``max_bins`` bins per feature; a feature with at most
    ``max_bins`` distinct training values (every lattice feature) is searched exactly, with
    thresholds halfway between consecutive values. Each tree draws from its own stream of the
    seed, so the same seed gives the same forest on any number of threads.
    """

    @staticmethod
    def fit(
        x: npt.ArrayLike,
        y: npt.ArrayLike,
        *,
        n_trees: int | None = None,
        max_features: int | None = None,
        min_samples_split: int | None = None,
        min_samples_leaf: int | None = None,
        max_depth: int | None = None,
        bootstrap: bool = True,
        max_bins: int | None = None,
        seed: int | None = None,
        threads: int | None = None,
    ) -> Forest:
        """Fits on float64 ``x`` ``(N, D)`` and ``y`` ``(N,)``, both finite.

        ``None`` takes the default: 100 trees, all features, 2, 1, unlimited depth, 256 bins,
        a drawn seed, 1 thread (0: all cores). Bad values raise :class:`eal.InputError`."""
    @property
    def n_trees(self) -> int: ...
    @property
    def n_features(self) -> int: ...
    @property
    def n_leaves(self) -> int:
        """Leaves of all trees together."""
    @property
    def depth(self) -> int:
        """The deepest leaf of any tree (a lone root: 0)."""
    def predict(self, x: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """float64 ``(M,)`` mean and population standard deviation across trees of each row of
        ``x`` ``(M, D)``."""
    def predict_trees(self, x: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """float64 ``(n_trees, M)``: every tree's prediction of every row."""
    def predict_grid(
        self, shape: Sequence[int], axes: Sequence[int], values: Sequence[npt.ArrayLike]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Mean and standard deviation, float64 arrays of ``shape``, at every point of a product
        grid whose feature ``f`` at coordinates ``c`` is ``values[f][c[axes[f]]]``.

        Equal to :meth:`predict` on the grid's rows, without visiting points one by one: the
        largest axes whose features are monotone (rows, columns) keep rectangles, the others
        (yaw, pitch) go as bit masks, and each leaf adds its value to its boxes."""

@final
class Lattice:
    """The state lattice of a house: grid row ``i``, column ``j``, ``yaw``, ``pitch``.

    States are numbered in C order over ``(H, W, n_yaw, n_pitch)``. Yaw ``k`` faces
    ``k * 360 / n_yaw`` degrees clockwise seen from above, yaw 0 facing +i; pitch 0 is the
    most upward view. Action ids: 0 MoveAhead, 1 MoveBack, 2 MoveLeft, 3 MoveRight,
    4 RotateLeft, 5 RotateRight, 6 LookUp, 7 LookDown.

    Args:
        reachable: bool ``(H, W)``, the cells the agent may stand on.
        n_yaw: 4 or 8 headings.
        n_pitch: at least 1 pitch steps.
    """

    def __new__(cls, reachable: npt.ArrayLike, n_yaw: int = 8, n_pitch: int = 4) -> Lattice: ...
    @property
    def shape(self) -> tuple[int, int, int, int]: ...
    @property
    def height(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def n_yaw(self) -> int: ...
    @property
    def n_pitch(self) -> int: ...
    @property
    def n_states(self) -> int: ...
    @property
    def reachable(self) -> npt.NDArray[np.bool_]: ...
    def index(self, state: _StateLike) -> int:
        """Flat index of a state (a 4-tuple or a flat index)."""
    def state(self, index: _StateLike) -> tuple[int, int, int, int]:
        """The 4-tuple ``(i, j, yaw, pitch)`` of a state."""
    def is_reachable(self, state: _StateLike) -> bool: ...
    def transitions(self, state: _StateLike) -> list[tuple[int, int]]:
        """The legal ``(action, next_flat_index)`` pairs of a state, in action-id order."""
    def step(self, state: _StateLike, action: int) -> int:
        """The flat index reached by ``action``; the same state when the action is illegal."""
    def distances(self, start: _StateLike) -> npt.NDArray[np.int64]:
        """int64 ``(n_states,)``: fewest actions from ``start`` to each state (-1: unreachable)."""
    def shortest_path(self, start: _StateLike, goal: _StateLike) -> list[int]:
        """Action ids of a shortest path (fewest actions); PlanningError when unreachable."""
    def reachable_states(self) -> npt.NDArray[np.int64]:
        """int64 ``(S,)``: flat indices of every state on a reachable cell, ascending."""
    def states_of(self, indices: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """int64 ``(K, 4)`` states of int ``(K,)`` flat indices."""
    def indices_of(self, states: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """int64 ``(K,)`` flat indices of int ``(K, 4)`` states."""

@final
class Plan:
    """The planner's decision (see :func:`plan`)."""

    @property
    def destination(self) -> tuple[int, int, int, int]: ...
    @property
    def destination_index(self) -> int: ...
    @property
    def path(self) -> list[tuple[int, int, int, int]]:
        """States entered along the path, start excluded, destination included."""
    @property
    def path_indices(self) -> list[int]: ...
    @property
    def actions(self) -> list[int]:
        """The action id that enters each path state."""
    @property
    def alpha(self) -> npt.NDArray[np.float64]:
        """float64 ``(K,)`` acquisition value of each candidate (-inf: unreachable or start)."""
    @property
    def candidates(self) -> npt.NDArray[np.int64]:
        """int64 ``(K, 4)`` the candidates compared."""
    @property
    def cost(self) -> float: ...
    def __len__(self) -> int: ...

def plan(
    lattice: Lattice,
    ucb: npt.ArrayLike,
    visited: npt.ArrayLike,
    start: _StateLike,
    candidates: int | npt.ArrayLike | Literal["all"] | None = None,
    seed: int | None = None,
) -> Plan:
    """One decision of the Adaptive agent: path-aware acquisition on the lattice.

    Args:
        lattice: the house's lattice.
        ucb: float64 ``(H, W, n_yaw, n_pitch)``, mu + 3 sigma per state (ignored on walls;
            NaN or inf on a reachable state is an error).
        visited: bool ``(H, W)``, cells already visited (entering one costs 1).
        start: a reachable state.
        candidates: ``n`` random reachable states other than the start (default 50, drawn
            with ``seed``), an int ``(K, 4)`` array of states, or ``"all"``.
        seed: seeds the candidate draw; the same seed gives the same plan.

    Returns:
        The path to the candidate of highest mean UCB along its cheapest path, where entering
        an unvisited state costs ``(1 - u) / 2`` (``u``: UCB min-max normalised).

    Raises:
        InputError: bad shapes, dtypes, values or states.
        PlanningError: no candidate is reachable.

    The search runs without the GIL in scratch memory kept per thread between calls (about
    36 bytes per lattice state, for the largest lattice planned on in that thread).
    """

def discrepancy(
    boxes_a: npt.ArrayLike,
    classes_a: npt.ArrayLike,
    boxes_b: npt.ArrayLike,
    classes_b: npt.ArrayLike,
    region_a: npt.ArrayLike,
    region_b: npt.ArrayLike,
    min_size: float = 24.0,
    border: float = 16.0,
) -> int:
    """Prediction Discrepancy of two overlapping frames.

    Args:
        boxes_a, boxes_b: float ``(N, 4)`` pixel boxes ``x0, y0, x1, y1``.
        classes_a, classes_b: int ``(N,)`` class ids.
        region_a, region_b: the overlap rectangle in each frame's own pixels.
        min_size: boxes with a side below this are ignorable.
        border: boxes closer than this to the region's edge are ignorable.

    Returns:
        The per-class multiset difference of the boxes whose centres lie in the region,
        unmatched boxes taken from the ignorable ones first.
    """

def discrepancy_batch(
    boxes: npt.ArrayLike,
    classes: npt.ArrayLike,
    offsets: npt.ArrayLike,
    pairs: npt.ArrayLike,
    regions_a: npt.ArrayLike,
    regions_b: npt.ArrayLike,
    min_size: float = 24.0,
    border: float = 16.0,
    frame_size: tuple[float, float] | None = None,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Discrepancy of many frame pairs of a buffer, in parallel without the GIL.

    Args:
        boxes: float ``(N, 4)``, classes: int ``(N,)``: every frame's predictions; frame ``m``
            owns rows ``offsets[m]:offsets[m + 1]`` (``offsets`` int ``(M + 1,)``).
        pairs: int ``(P, 2)`` frame indices; each unordered pair once.
        regions_a, regions_b: float ``(P, 4)`` the overlap in the first and second frame.
        frame_size: ``(width, height)``; when given, regions must lie inside the frame.

    Returns:
        int64 ``(P,)`` per-pair discrepancy and float64 ``(M,)`` per-frame mean over the
        pairs it takes part in (0 for a frame in none).
    """

def ccms(
    classes: npt.ArrayLike,
    scores: npt.ArrayLike,
    features: npt.ArrayLike,
    offsets: npt.ArrayLike,
    min_score: float = 0.05,
) -> npt.NDArray[np.float32]:
    """Class-Conditioned Matching Similarity of M images (PPAL), in parallel.

    Args:
        classes: int ``(N,)``, scores: float ``(N,)``, features: float ``(N, D)`` of all
            objects; image ``m`` owns rows ``offsets[m]:offsets[m + 1]``.
        min_score: objects scoring at most this are ignored.

    Returns:
        float32 ``(M, M)``, symmetric: 1 for two images without valid objects, -1 when
        exactly one has none, else the mean of the two score-weighted best same-class cosine
        matchings (-1 for an object without a same-class partner).
    """

def kmedoids(
    similarity: npt.ArrayLike,
    k: int,
    fixed: npt.ArrayLike | None = None,
    seed: int | None = None,
    max_iter: int = 100,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """k-medoids on ``1 - similarity`` with fixed medoids that never move.

    Args:
        similarity: float32 ``(M, M)``.
        k: free medoids, seeded farthest-first (the first one random with ``seed`` when
            nothing is fixed).
        fixed: int point indices that are medoids throughout (the annotated frames).

    Returns:
        int64 ``(k,)`` free medoids (never a fixed point) and int64 ``(M,)`` the point index
        of each point's medoid.
    """
