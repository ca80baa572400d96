"""eal.Forest, the Rust surrogate forest: against plain-Python references, against its own
pointwise predictions, and beside scikit-learn."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.surrogate import ForestSurrogate, state_features

PROPS = settings(max_examples=60, deadline=None)


@st.composite
def datasets(draw):
    """Small data with many ties: features on a coarse grid, targets small integers."""
    n = draw(st.integers(1, 40))
    d = draw(st.integers(1, 3))
    x = draw(st.lists(st.lists(st.integers(0, 4), min_size=d, max_size=d), min_size=n,
                      max_size=n))
    y = draw(st.lists(st.integers(-3, 3), min_size=n, max_size=n))
    return np.asarray(x, np.float64) / 2.0, np.asarray(y, np.float64)


def _groups_mean(x, y):
    """Mean target of the samples sharing each row's features (the plain-Python reference
    of a fully grown tree's in-sample prediction)."""
    sums: dict[tuple, list[float]] = {}
    for row, v in zip(map(tuple, x), y, strict=True):
        sums.setdefault(row, []).append(v)
    return np.array([np.mean(sums[tuple(row)]) for row in x])


@PROPS
@given(datasets(), st.integers(0, 2**32))
def test_full_trees_without_bootstrap_predict_the_group_mean(data, seed):
    x, y = data
    forest = eal.Forest.fit(x, y, n_trees=3, bootstrap=False, seed=seed)
    mean, std = forest.predict(x)
    np.testing.assert_allclose(mean, _groups_mean(x, y), atol=1e-12)
    np.testing.assert_allclose(std, 0.0, atol=1e-9)


def _best_stump_sse(x, y, min_leaf):
    """Plain Python: the least squared error of any one split (or none) of (x, y)."""
    best = float(((y - y.mean()) ** 2).sum())
    for f in range(x.shape[1]):
        for t in np.unique(x[:, f])[:-1]:
            left, right = y[x[:, f] <= t], y[x[:, f] > t]
            if len(left) < min_leaf or len(right) < min_leaf:
                continue
            sse = ((left - left.mean()) ** 2).sum() + ((right - right.mean()) ** 2).sum()
            best = min(best, float(sse))
    return best


@PROPS
@given(datasets(), st.integers(1, 4), st.integers(0, 2**32))
def test_a_stump_finds_the_best_split(data, min_leaf, seed):
    x, y = data
    if len(y) < 2 * min_leaf or np.all(y == y[0]):
        return
    forest = eal.Forest.fit(x, y, n_trees=1, max_depth=1, bootstrap=False,
                            min_samples_leaf=min_leaf, seed=seed)
    mean, _ = forest.predict(x)
    sse = float(((y - mean) ** 2).sum())
    assert sse == pytest.approx(_best_stump_sse(x, y, min_leaf), abs=1e-9)


@PROPS
@given(datasets(), st.integers(0, 2**32), st.booleans())
def test_mean_and_std_are_those_of_the_trees(data, seed, bootstrap):
    x, y = data
    forest = eal.Forest.fit(x, y, n_trees=7, bootstrap=bootstrap, seed=seed)
    trees = forest.predict_trees(x)
    assert trees.shape == (7, len(y))
    mean, std = forest.predict(x)
    np.testing.assert_allclose(mean, trees.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(std, trees.std(axis=0), atol=1e-6)


@st.composite
def grids(draw):
    """A product grid of up to 4 axes and features on them, monotone or not."""
    shape = draw(st.lists(st.integers(1, 5), min_size=1, max_size=4))
    d = draw(st.integers(1, 4))
    axes = [draw(st.integers(0, len(shape) - 1)) for _ in range(d)]
    values = []
    for a in axes:
        kind = draw(st.sampled_from(["increasing", "decreasing", "any"]))
        v = np.asarray(draw(st.lists(st.integers(0, 6), min_size=shape[a], max_size=shape[a])),
                       np.float64)
        values.append(np.sort(v) if kind == "increasing"
                      else -np.sort(v) if kind == "decreasing" else v)
    return shape, axes, values


@PROPS
@given(grids(), st.integers(0, 2**32), st.integers(2, 40))
def test_grid_evaluation_equals_pointwise_prediction(grid, seed, n):
    shape, axes, values = grid
    coords = np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), axis=1)
    points = np.column_stack([values[f][coords[:, a]] for f, a in enumerate(axes)])
    rng = np.random.default_rng(seed)
    train = points[rng.integers(len(points), size=n)]
    y = rng.integers(-2, 3, size=n).astype(np.float64)
    forest = eal.Forest.fit(train, y, n_trees=5, seed=seed)
    mean, std = forest.predict_grid(shape, axes, values)
    assert mean.shape == tuple(shape)
    point_mean, point_std = forest.predict(points)
    np.testing.assert_array_equal(mean.reshape(-1), point_mean)
    np.testing.assert_array_equal(std.reshape(-1), point_std)


def test_same_seed_same_forest_and_threads_do_not_matter():
    rng = np.random.default_rng(0)
    x = rng.random((300, 4))
    y = np.sin(5 * x[:, 0]) + rng.normal(0, 0.1, 300)
    a = eal.Forest.fit(x, y, seed=3).predict(x)
    b = eal.Forest.fit(x, y, seed=3, threads=2).predict(x)
    c = eal.Forest.fit(x, y, seed=4).predict(x)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])


def test_quality_beside_scikit_learn():
    from sklearn.ensemble import RandomForestRegressor
    from sklearn.metrics import r2_score

    rng = np.random.default_rng(1)
    x = np.column_stack([rng.integers(0, 40, 1500) / 39, rng.integers(0, 40, 1500) / 39,
                         rng.integers(0, 4, 1500) / 3])
    y = np.sin(6 * x[:, 0]) * np.cos(4 * x[:, 1]) + x[:, 2] + rng.normal(0, 0.3, 1500)
    ours = eal.Forest.fit(x[:1000], y[:1000], seed=0)
    theirs = RandomForestRegressor(random_state=0, n_jobs=1).fit(x[:1000], y[:1000])
    r2_ours = r2_score(y[1000:], ours.predict(x[1000:])[0])
    r2_theirs = r2_score(y[1000:], theirs.predict(x[1000:]))
    assert r2_ours > 0.5
    assert abs(r2_ours - r2_theirs) < 0.03


def test_many_distinct_values_are_binned():
    x = np.linspace(0, 1, 1000).reshape(-1, 1)
    forest = eal.Forest.fit(x, x[:, 0] ** 2, n_trees=2, max_bins=8, bootstrap=False, seed=0)
    assert forest.n_leaves <= 2 * 8
    assert forest.depth >= 3


@pytest.mark.parametrize("kwargs, fragment", [
    ({"n_trees": 0}, "n_trees"),
    ({"max_features": 4}, "max_features"),
    ({"min_samples_split": 1}, "min_samples_split"),
    ({"min_samples_leaf": 0}, "min_samples_leaf"),
    ({"max_bins": 1}, "max_bins"),
    ({"n_trees": -1}, "n_trees"),
    ({"seed": -1}, "seed"),
])
def test_bad_hyper_parameters(kwargs, fragment):
    x, y = np.zeros((5, 3)), np.arange(5.0)
    with pytest.raises(eal.InputError, match=fragment):
        eal.Forest.fit(x, y, **kwargs)


def test_bad_data():
    x, y = np.zeros((5, 3)), np.arange(5.0)
    with pytest.raises(eal.InputError, match="y"):
        eal.Forest.fit(x, y[:4])
    with pytest.raises(eal.InputError, match="sample"):
        eal.Forest.fit(np.zeros((0, 3)), np.zeros(0))
    bad = x.copy()
    bad[2, 1] = np.nan
    with pytest.raises(eal.InputError, match="row 2, feature 1"):
        eal.Forest.fit(bad, y)
    with pytest.raises(eal.InputError, match="finite"):
        eal.Forest.fit(x, np.array([0, 1, np.inf, 3, 4.0]))
    forest = eal.Forest.fit(x, y, seed=0)
    with pytest.raises(eal.InputError, match="x"):
        forest.predict(np.zeros((2, 2)))
    with pytest.raises(eal.InputError, match="features"):
        forest.predict_grid([2, 2], [0, 1], [np.zeros(2), np.zeros(2)])
    with pytest.raises(eal.InputError, match="axis"):
        forest.predict_grid([2], [0, 0, 3], [np.zeros(2)] * 3)
    with pytest.raises(eal.InputError, match="values"):
        forest.predict_grid([2, 3], [0, 1, 1], [np.zeros(2), np.zeros(2), np.zeros(3)])


def test_rust_surrogate_ucb_matches_its_pointwise_forest():
    reach = np.ones((9, 7), bool)
    reach[4, :5] = False
    lattice = eal.Lattice(reach, 8, 4)
    rng = np.random.default_rng(2)
    states = rng.choice(lattice.reachable_states(), 120, replace=False)
    values = rng.poisson(1.0, 120).astype(float)
    sur = ForestSurrogate(lattice, seed=1, n_estimators=20, backend="rust", kappa=3.0)
    sur.fit(states, values)
    ucb = sur.ucb().reshape(-1)
    reachable = lattice.reachable_states()
    mean, std = sur._forest.predict(state_features(lattice, reachable))
    np.testing.assert_array_equal(ucb[reachable], mean + 3.0 * std)
    unreachable = np.setdiff1d(np.arange(lattice.n_states), reachable)
    assert np.all(ucb[unreachable] == 0)
    with pytest.raises(eal.InputError, match="backend"):
        ForestSurrogate(lattice, backend="xgboost")
