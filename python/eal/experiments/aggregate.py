"""Aggregate metrics the way the paper does (after Agarwal et al., 2021, "Deep RL at the edge
of the statistical precipice"), without depending on rliable.

Scores come as float arrays of shape ``(n_houses, n_seeds)``: one value per run of a method.
Houses are the strata: the bootstrap resamples seeds *within* each house, with replacement,
so every replicate keeps every house.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from eal.errors import InputError

__all__ = ["interquartile_mean", "probability_of_improvement", "runs_to_separate",
           "stratified_bootstrap_ci"]


def interquartile_mean(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """The mean of the middle 50 %: ``floor(n / 4)`` values trimmed from each end along ``axis``
    (as ``scipy.stats.trim_mean(values, 0.25)``). NaNs are not allowed."""
    x = np.sort(np.asarray(values, np.float64), axis=axis)
    n = x.shape[axis]
    if n == 0:
        raise InputError("iqm: no values")
    cut = int(np.floor(0.25 * n))
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def _as_strata(scores: np.ndarray, name: str) -> np.ndarray:
    s = np.asarray(scores, np.float64)
    if s.ndim == 1:
        s = s[None, :]
    if s.ndim != 2 or s.size == 0:
        raise InputError(f"{name}: expected (n_houses, n_seeds) scores, got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise InputError(f"{name}: scores must be finite")
    return s


def stratified_bootstrap_ci(
    scores: np.ndarray,
    statistic: Callable[[np.ndarray], np.ndarray] = interquartile_mean,
    *,
    repetitions: int = 50_000,
    confidence: float = 0.95,
    seed: int = 0,
    chunk: int = 5_000,
) -> tuple[float, float, float]:
    """A statistic of pooled runs and its percentile bootstrap confidence interval.

    Args:
        scores: float ``(n_houses, n_seeds)`` (or ``(n_seeds,)`` for one house).
        statistic: maps ``(R, n_runs)`` replicates to ``(R,)`` values (default: IQM).
        repetitions: bootstrap replicates (paper's practice: 50,000).
        confidence: the interval's coverage.
        seed: seeds the resampling (the same seed gives the same interval).

    Returns:
        ``(point, low, high)``.
    """
    s = _as_strata(scores, "bootstrap")
    if repetitions < 1 or not 0 < confidence < 1:
        raise InputError("bootstrap: repetitions >= 1 and 0 < confidence < 1 are required")
    rng = np.random.default_rng(seed)
    houses, seeds = s.shape
    point = float(statistic(s.reshape(1, -1))[0])
    values = []
    for start in range(0, repetitions, chunk):
        r = min(chunk, repetitions - start)
        idx = rng.integers(0, seeds, size=(r, houses, seeds))
        sample = np.take_along_axis(np.broadcast_to(s, (r, houses, seeds)), idx, axis=2)
        values.append(statistic(sample.reshape(r, houses * seeds)))
    stats = np.concatenate(values)
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(stats, [tail, 100 - tail])
    return point, float(low), float(high)


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per house, averaged over houses; x, y: (..., H, S)."""
    greater = (x[..., :, :, None] > y[..., :, None, :]).mean(axis=(-1, -2))
    equal = (x[..., :, :, None] == y[..., :, None, :]).mean(axis=(-1, -2))
    return (greater + 0.5 * equal).mean(axis=-1)


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, *, repetitions: int = 2_000, confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """P(a run of method X beats a run of method Y on the same house), with a stratified
    bootstrap interval.

    Args:
        x, y: float ``(n_houses, n_seeds_x)`` and ``(n_houses, n_seeds_y)``.

    Returns:
        ``(point, low, high)``.
    """
    x, y = _as_strata(x, "poi x"), _as_strata(y, "poi y")
    if x.shape[0] != y.shape[0]:
        raise InputError(f"poi: {x.shape[0]} houses against {y.shape[0]}")
    point = float(_poi(x, y))
    rng = np.random.default_rng(seed)
    h = x.shape[0]
    ix = rng.integers(0, x.shape[1], size=(repetitions, h, x.shape[1]))
    iy = rng.integers(0, y.shape[1], size=(repetitions, h, y.shape[1]))
    bx = np.take_along_axis(np.broadcast_to(x, ix.shape), ix, axis=2)
    by = np.take_along_axis(np.broadcast_to(y, iy.shape), iy, axis=2)
    stats = _poi(bx, by)
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(stats, [tail, 100 - tail])
    return point, float(low), float(high)


def runs_to_separate(p: float, *, z: float = 1.96, most: int = 100_000) -> int | None:
    """How many runs per method an observed probability of improvement ``p`` needs for its
    95 % interval to leave 0.5, i.e. for the benchmark to tell the two methods apart.

    The standard error of ``p`` (a Mann-Whitney statistic) is Hanley and McNeil's (1982)
    with ``n`` runs of each method; the answer is the least ``n`` with
    ``|p - 0.5| > z * SE(p, n)``. ``None`` when ``p`` is 0.5 (no number of runs separates
    methods that tie) or more than ``most`` runs would be needed. An estimate for sizing a
    sweep from a pilot, not a guarantee: ``p`` itself is measured with noise.
    """
    p = float(p)
    if not 0.0 <= p <= 1.0 or not np.isfinite(p):
        raise InputError(f"runs_to_separate: p must be in [0, 1], got {p!r}")
    if p == 0.5:
        return None
    a = max(p, 1.0 - p)  # symmetric: how far from a tie either way
    q1, q2 = a / (2.0 - a), 2.0 * a * a / (1.0 + a)
    for n in range(2, most + 1):
        se = np.sqrt((a * (1 - a) + (n - 1) * (q1 - a * a) + (n - 1) * (q2 - a * a)) / (n * n))
        if a - 0.5 > z * se:
            return n
    return None
