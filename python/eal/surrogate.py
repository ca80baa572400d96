"""The Adaptive agent's surrogate: a random forest of the score over lattice states (§III-C).

The forest is fit on the visited states and their current scores; ``mu`` and ``sigma`` are
the mean and standard deviation of the trees' predictions, and ``UCB = mu + kappa * sigma``
(paper: kappa = 3). Two backends, with scikit-learn's default hyper-parameters (100 fully
grown trees, every feature at every split, bootstrap):

- ``"sklearn"`` (the default): ``sklearn.ensemble.RandomForestRegressor``, each tree predicting
  every reachable state.
- ``"rust"``: :class:`eal.Forest`, a histogram forest whose split search is exact on lattice
  features; its UCB descends each tree once over the whole lattice
  (:meth:`eal.Forest.predict_grid`) instead of state by state. docs/benchmarks.md gives its
  speed and its held-out R^2 beside scikit-learn's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from eal._eal import Forest, Lattice
from eal.errors import InputError

__all__ = ["SURROGATES", "FeatureForest", "ForestSurrogate", "axis_features", "state_features"]

SURROGATES = ("sklearn", "rust")

# Which lattice axis (row, column, yaw, pitch) each feature is a function of.
_FEATURE_AXES = (0, 1, 2, 2, 3)


def axis_features(lattice: Lattice) -> list[np.ndarray]:
    """Per feature, float64 values over its axis: row and column scaled to [0, 1], the
    heading as sin and cos, the pitch scaled to [0, 1]. Feature ``f`` of a state is
    ``axis_features(lattice)[f][coordinate of the state on axis _FEATURE_AXES[f]]``."""
    h, w, n_yaw, n_pitch = lattice.shape
    angle = 2 * np.pi * np.arange(n_yaw) / n_yaw
    return [np.arange(h) / max(h - 1, 1), np.arange(w) / max(w - 1, 1), np.sin(angle),
            np.cos(angle), np.arange(n_pitch) / max(n_pitch - 1, 1)]


def state_features(lattice: Lattice, states: np.ndarray) -> np.ndarray:
    """float64 ``(K, 5)`` features of flat states (see :func:`axis_features`)."""
    coords = lattice.states_of(np.asarray(states, np.int64))
    tables = axis_features(lattice)
    return np.column_stack([table[coords[:, axis]]
                            for table, axis in zip(tables, _FEATURE_AXES, strict=True)])


class FeatureForest:
    """The forest on plain feature rows, with either backend (the robot path's surrogate,
    whose states are not on an :class:`eal.Lattice`).

    Args:
        backend: ``"sklearn"`` or ``"rust"``.
        seed: seeds the bootstrap and feature draws.
        n_estimators: trees.
    """

    def __init__(self, backend: str = "sklearn", seed: int | None = None,
                 n_estimators: int = 100) -> None:
        if backend not in SURROGATES:
            raise InputError(f"surrogate: backend must be one of {list(SURROGATES)}, got "
                             f"{backend!r}")
        self.backend, self.seed, self.n_estimators = backend, seed, int(n_estimators)
        self.model = None

    def fit(self, x: np.ndarray, values: np.ndarray) -> None:
        """Fits on float64 ``x`` ``(N, D)`` and finite ``values`` ``(N,)``; fewer than two
        samples leave it unfitted (mean and std 0 everywhere)."""
        x = np.asarray(x, np.float64)
        values = np.asarray(values, np.float64).reshape(-1)
        if len(x) != len(values):
            raise InputError(f"surrogate: {len(x)} states for {len(values)} values")
        if not np.all(np.isfinite(values)):
            raise InputError("surrogate: values must be finite")
        if len(values) < 2:
            self.model = None
        elif self.backend == "rust":
            self.model = Forest.fit(x, values, n_trees=self.n_estimators, seed=self.seed)
        else:
            from sklearn.ensemble import RandomForestRegressor

            self.model = RandomForestRegressor(n_estimators=self.n_estimators,
                                               random_state=self.seed, n_jobs=1).fit(x, values)

    def mean_std(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """float64 ``(M,)`` mean and standard deviation across trees at rows ``x``."""
        x = np.asarray(x, np.float64)
        if self.model is None:
            return np.zeros(len(x)), np.zeros(len(x))
        if isinstance(self.model, Forest):
            return self.model.predict(x)
        per_tree = np.stack([t.predict(x) for t in self.model.estimators_])
        return per_tree.mean(axis=0), per_tree.std(axis=0)


class ForestSurrogate:
    """Random-forest surrogate of a score over the states of one lattice.

    Args:
        lattice: the house's lattice.
        kappa: the UCB exploration weight.
        seed: seeds the forest's bootstrap and feature draws.
        n_estimators: trees (scikit-learn's default: 100).
        backend: ``"sklearn"`` or ``"rust"`` (see the module's documentation).
    """

    def __init__(self, lattice: Lattice, *, kappa: float = 3.0, seed: int | None = None,
                 n_estimators: int = 100, backend: str = "sklearn") -> None:
        if not np.isfinite(kappa) or kappa < 0:
            raise InputError(f"surrogate: kappa must be >= 0, got {kappa}")
        self._fitted = FeatureForest(backend, seed, n_estimators)
        self.lattice = lattice
        self.kappa = float(kappa)
        self.seed = seed
        self.n_estimators = int(n_estimators)
        self.backend = backend
        self._reachable = lattice.reachable_states()
        self._features: np.ndarray | None = None  # sklearn's, built on first use

    def fit(self, states: Sequence[int], values: Sequence[float]) -> None:
        """Fits on the visited ``states`` (flat) and their scores (float, same length)."""
        states = np.asarray(states, np.int64).reshape(-1)
        self._fitted.fit(state_features(self.lattice, states), values)

    @property
    def _forest(self):
        return self._fitted.model

    def mean_std(self) -> tuple[np.ndarray, np.ndarray]:
        """float64 ``(S,)`` mean and standard deviation across trees at every reachable state
        (zeros before any fit)."""
        if isinstance(self._forest, Forest):
            mu, sigma = self._grid()
            return mu.reshape(-1)[self._reachable], sigma.reshape(-1)[self._reachable]
        if self._features is None:
            self._features = state_features(self.lattice, self._reachable)
        return self._fitted.mean_std(self._features)

    def _grid(self) -> tuple[np.ndarray, np.ndarray]:
        return self._forest.predict_grid(list(self.lattice.shape), list(_FEATURE_AXES),
                                         axis_features(self.lattice))

    def ucb(self) -> np.ndarray:
        """float64 ``(H, W, n_yaw, n_pitch)``: mu + kappa sigma on reachable states, 0 elsewhere."""
        mu, sigma = self.mean_std()
        out = np.zeros(self.lattice.n_states)
        out[self._reachable] = mu + self.kappa * sigma
        return out.reshape(self.lattice.shape)
