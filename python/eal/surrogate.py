"""The Adaptive agent's surrogate: a random forest of the score over lattice states (§III-C).

The forest (scikit-learn's ``RandomForestRegressor``, its default hyper-parameters) is fit on
the visited states and their current scores; ``mu`` and ``sigma`` are the mean and standard
deviation of the trees' predictions, and ``UCB = mu + kappa * sigma`` (paper: kappa = 3).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from eal._eal import Lattice
from eal.errors import InputError

__all__ = ["ForestSurrogate", "state_features"]


def state_features(lattice: Lattice, states: np.ndarray) -> np.ndarray:
    """float64 ``(K, 5)`` features of flat states: row and column scaled to [0, 1], the
    heading as (sin, cos), and the pitch scaled to [0, 1]."""
    coords = lattice.states_of(np.asarray(states, np.int64)).astype(np.float64)
    h, w, n_yaw, n_pitch = lattice.shape
    angle = 2 * np.pi * coords[:, 2] / n_yaw
    return np.column_stack([
        coords[:, 0] / max(h - 1, 1), coords[:, 1] / max(w - 1, 1), np.sin(angle),
        np.cos(angle), coords[:, 3] / max(n_pitch - 1, 1),
    ])


class ForestSurrogate:
    """Random-forest surrogate of a score over the states of one lattice.

    Args:
        lattice: the house's lattice.
        kappa: the UCB exploration weight.
        seed: seeds the forest's bootstrap and feature draws.
        n_estimators: trees (scikit-learn's default: 100).
    """

    def __init__(self, lattice: Lattice, *, kappa: float = 3.0, seed: int | None = None,
                 n_estimators: int = 100) -> None:
        if not np.isfinite(kappa) or kappa < 0:
            raise InputError(f"surrogate: kappa must be >= 0, got {kappa}")
        self.lattice = lattice
        self.kappa = float(kappa)
        self.seed = seed
        self.n_estimators = int(n_estimators)
        self._forest = None
        self._reachable = lattice.reachable_states()
        self._features = state_features(lattice, self._reachable)

    def fit(self, states: Sequence[int], values: Sequence[float]) -> None:
        """Fits on the visited ``states`` (flat) and their scores (float, same length)."""
        from sklearn.ensemble import RandomForestRegressor

        states = np.asarray(states, np.int64).reshape(-1)
        values = np.asarray(values, np.float64).reshape(-1)
        if len(states) != len(values):
            raise InputError(f"surrogate: {len(states)} states for {len(values)} values")
        if not np.all(np.isfinite(values)):
            raise InputError("surrogate: values must be finite")
        if len(states) < 2:
            self._forest = None
            return
        forest = RandomForestRegressor(n_estimators=self.n_estimators, random_state=self.seed,
                                       n_jobs=1)
        forest.fit(state_features(self.lattice, states), values)
        self._forest = forest

    def mean_std(self) -> tuple[np.ndarray, np.ndarray]:
        """float64 ``(S,)`` mean and standard deviation across trees at every reachable state
        (zeros before any fit)."""
        if self._forest is None:
            zeros = np.zeros(len(self._reachable))
            return zeros, zeros.copy()
        per_tree = np.stack([t.predict(self._features) for t in self._forest.estimators_])
        return per_tree.mean(axis=0), per_tree.std(axis=0)

    def ucb(self) -> np.ndarray:
        """float64 ``(H, W, n_yaw, n_pitch)``: mu + kappa sigma on reachable states, 0 elsewhere."""
        mu, sigma = self.mean_std()
        out = np.zeros(self.lattice.n_states)
        out[self._reachable] = mu + self.kappa * sigma
        return out.reshape(self.lattice.shape)
