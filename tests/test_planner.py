"""eal.Lattice and eal.plan against the plain-Python reference (docs/design.md §2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import eal

import reference


@st.composite
def problems(draw):
    h = draw(st.integers(1, 5))
    w = draw(st.integers(1, 5))
    n_yaw = draw(st.sampled_from([4, 8]))
    n_pitch = draw(st.integers(1, 3))
    cells = draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))
    reachable = np.array(cells, bool).reshape(h, w)
    free = np.argwhere(reachable)
    if len(free) == 0:
        reachable[0, 0] = True
        free = np.argwhere(reachable)
    # Dyadic UCB values with 0 and 1 present keep every normalised cost exact, so the
    # reference and the core agree bit for bit, and equal-cost ties are frequent.
    shape = (h, w, n_yaw, n_pitch)
    levels = draw(
        st.lists(st.sampled_from([0.0, 0.25, 0.5, 0.75, 1.0]), min_size=math.prod(shape),
                 max_size=math.prod(shape))
    )
    ucb = np.array(levels).reshape(shape)
    reach_idx = [s for s in np.ndindex(*shape) if reachable[s[0], s[1]]]
    if len(reach_idx) >= 2:
        ucb[reach_idx[0]], ucb[reach_idx[1]] = 0.0, 1.0
    visited = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w)))
    visited = visited.reshape(h, w)
    start = draw(st.sampled_from(reach_idx))
    return reachable, n_yaw, n_pitch, ucb, visited, start


def path_key(lattice, ucb, visited, reachable, start, p):
    """Re-derives (cost, steps, -sum ucb) of a returned path and checks its legality."""
    vals = ucb[reachable[:, :, None, None].repeat(ucb.shape[2], 2).repeat(ucb.shape[3], 3)]
    lo, hi = vals.min(), vals.max()
    scale = 1.0 / (hi - lo) if hi > lo else 0.0
    s = start
    cost, neg = 0.0, 0.0
    for a, nxt in zip(p.actions, p.path, strict=True):
        expected = reference.step(reachable, lattice.n_yaw, lattice.n_pitch, s, a)
        assert expected == nxt, f"action {a} from {s} does not reach {nxt}"
        cost += 1.0 if visited[nxt[0], nxt[1]] else (1.0 - (ucb[nxt] - lo) * scale) / 2.0
        neg -= ucb[nxt]
        s = nxt
    assert s == p.destination
    return cost, len(p.path), neg


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(), st.sampled_from(["all", 3, "given"]), st.integers(0, 2**32))
def test_plan_matches_reference(problem, mode, seed):
    reachable, n_yaw, n_pitch, ucb, visited, start = problem
    lattice = eal.Lattice(reachable, n_yaw, n_pitch)
    shape = lattice.shape
    if mode == "given":
        rng = np.random.default_rng(seed)
        cands = np.array([reference.unflat(shape, k) for k in
                          rng.integers(0, lattice.n_states, 6)])
        kwargs = {"candidates": cands}
    else:
        kwargs = {"candidates": mode, "seed": seed}
    reach_count = int(reachable.sum()) * n_yaw * n_pitch
    try:
        p = eal.plan(lattice, ucb, visited, start, **kwargs)
    except eal.PlanningError:
        cands = kwargs["candidates"]
        if isinstance(cands, np.ndarray):
            cand_list = [tuple(c) for c in cands]
            alpha, _ = reference.plan(reachable, n_yaw, n_pitch, ucb, visited, start, cand_list)
            assert all(a == -math.inf for a in alpha)
        else:
            # Random candidates, none reachable: the start's component must be incomplete.
            _, keys = reference.plan(reachable, n_yaw, n_pitch, ucb, visited, start, [])
            assert mode != "all" and len(keys) < reach_count
        return
    cand_list = [tuple(int(v) for v in c) for c in p.candidates]
    if mode == "all":
        assert len(cand_list) == reach_count
    alpha, keys = reference.plan(reachable, n_yaw, n_pitch, ucb, visited, start, cand_list)
    np.testing.assert_array_equal(p.alpha, np.array(alpha))
    best = int(np.argmax(np.array(alpha)))
    assert p.destination == cand_list[best]
    assert path_key(lattice, ucb, visited, reachable, start, p) == keys[p.destination]
    assert p.cost == keys[p.destination][0]
    assert p.path_indices == [lattice.index(s) for s in p.path]


@settings(max_examples=60, deadline=None)
@given(problems())
def test_lattice_transitions_match_reference(problem):
    reachable, n_yaw, n_pitch, *_ = problem
    lattice = eal.Lattice(reachable, n_yaw, n_pitch)
    for k in range(lattice.n_states):
        s = lattice.state(k)
        assert lattice.index(s) == k == reference.flat(lattice.shape, s)
        expected = []
        for a in range(8):
            n = reference.step(reachable, n_yaw, n_pitch, s, a)
            if reachable[s[0], s[1]] and n is not None:
                expected.append((a, reference.flat(lattice.shape, n)))
            assert lattice.step(k, a) == (reference.flat(lattice.shape, n) if n else k)
        if reachable[s[0], s[1]]:
            assert lattice.transitions(k) == expected
    reach = [k for k in range(lattice.n_states) if lattice.is_reachable(k)]
    np.testing.assert_array_equal(lattice.reachable_states(), reach)


def test_rotating_in_place_on_a_visited_cell_costs_one_per_step():
    lattice = eal.Lattice(np.ones((1, 1), bool), 8, 1)
    ucb = np.linspace(0, 1, 8).reshape(1, 1, 8, 1)
    p = eal.plan(lattice, ucb, np.ones((1, 1), bool), (0, 0, 0, 0), candidates=[(0, 0, 4, 0)])
    assert len(p.path) == 4
    assert p.cost == 4.0


def test_seed_determinism_and_candidate_count():
    rng = np.random.default_rng(0)
    reachable = rng.random((12, 12)) > 0.2
    reachable[0, 0] = True
    lattice = eal.Lattice(reachable, 8, 4)
    ucb = rng.random(lattice.shape)
    visited = rng.random((12, 12)) > 0.7
    a = eal.plan(lattice, ucb, visited, (0, 0, 0, 0), candidates=50, seed=7)
    b = eal.plan(lattice, ucb, visited, (0, 0, 0, 0), candidates=50, seed=7)
    assert a.path == b.path and a.actions == b.actions
    np.testing.assert_array_equal(a.candidates, b.candidates)
    assert len({tuple(c) for c in a.candidates}) == 50
    assert (0, 0, 0, 0) not in {tuple(c) for c in a.candidates}
    c = eal.plan(lattice, ucb, visited, (0, 0, 0, 0), candidates=50, seed=8)
    assert not np.array_equal(a.candidates, c.candidates)


def _lattice():
    reachable = np.ones((3, 3), bool)
    reachable[1, 1] = False
    return eal.Lattice(reachable, 8, 2)


BAD_PLANS = [
    ({"ucb": np.zeros((3, 3, 8, 1))}, "ucb: expected shape"),
    ({"ucb": np.zeros((3, 3, 8, 2), dtype=complex)}, "ucb: expected dtype float64"),
    ({"ucb": np.full((3, 3, 8, 2), np.nan)}, "not finite"),
    ({"visited": np.zeros((3, 3), dtype=np.uint8)}, "visited: expected dtype bool"),
    ({"visited": np.zeros((3, 4), bool)}, "visited: expected shape"),
    ({"start": (1, 1, 0, 0)}, "unreachable cell"),
    ({"start": (0, 0, 9, 0)}, "yaw = 9"),
    ({"start": 10_000}, "outside 0..144"),
    ({"start": "corner"}, "start: expected a flat index"),
    ({"candidates": np.array([[0, 0, 0, 5]])}, "pitch = 5"),
    ({"candidates": 0}, "at least 1"),
    ({"candidates": "some"}, 'got "some"'),
    ({"seed": -1}, "seed"),
]


@pytest.mark.parametrize(("override", "message"), BAD_PLANS)
def test_bad_plan_input_raises_input_error(override, message):
    args = {
        "lattice": _lattice(),
        "ucb": np.zeros((3, 3, 8, 2)),
        "visited": np.zeros((3, 3), bool),
        "start": (0, 0, 0, 0),
    }
    args.update(override)
    with pytest.raises(eal.InputError, match=message) as info:
        eal.plan(**args)
    assert isinstance(info.value, ValueError) and isinstance(info.value, eal.EalError)


def test_nan_on_a_wall_is_ignored():
    """The wall cell (1, 1) is never a destination, so NaN there changes nothing: the plan is
    the one with any other value there, and its acquisition is finite."""
    ucb = np.random.default_rng(3).random((3, 3, 8, 2))
    with_nan = ucb.copy()
    with_nan[1, 1] = np.nan
    args = (_lattice(), np.zeros((3, 3), bool), (0, 0, 0, 0))
    a = eal.plan(args[0], with_nan, *args[1:], seed=0)
    b = eal.plan(args[0], ucb, *args[1:], seed=0)
    assert a.destination == b.destination and a.actions == b.actions
    assert np.isfinite(a.alpha).all()
    np.testing.assert_array_equal(a.alpha, b.alpha)


def test_no_reachable_candidate_is_a_planning_error():
    reachable = np.array([[True, False, True]])
    lattice = eal.Lattice(reachable, 4, 1)
    with pytest.raises(eal.PlanningError):
        eal.plan(lattice, np.zeros(lattice.shape), np.zeros((1, 3), bool), (0, 0, 0, 0),
                 candidates=[(0, 2, 0, 0)])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((np.ones((2, 2), bool), 6, 1), "n_yaw"),
        ((np.ones((2, 2), bool), 8, 0), "n_pitch"),
        ((np.ones((2, 2, 2), bool), 8, 1), "reachable: expected shape"),
        ((np.ones((2, 2)), 8, 1), "reachable: expected dtype bool"),
        ((np.ones((0, 2), bool), 8, 1), "empty"),
    ],
)
def test_bad_lattice_raises(args, message):
    with pytest.raises(eal.InputError, match=message):
        eal.Lattice(*args)


def test_step_of_an_illegal_action_stays_and_bad_action_raises():
    lattice = _lattice()
    s = lattice.index((0, 0, 4, 0))  # facing -i, off the grid
    assert lattice.step(s, eal.Action.MOVE_AHEAD) == s
    with pytest.raises(eal.InputError, match="action"):
        lattice.step(s, 8)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32))
def test_plan_with_arbitrary_floats_matches_reference_costs(seed):
    """Non-dyadic UCB values: the search settles states in the reference's order and adds in
    the same order, so costs and acquisition values agree to the bit even with rounding."""
    rng = np.random.default_rng(seed)
    h, w = rng.integers(2, 7, size=2)
    reachable = rng.random((h, w)) > 0.25
    reachable[0, 0] = True
    lattice = eal.Lattice(reachable, 8, 2)
    ucb = rng.normal(size=lattice.shape) * 10 ** rng.uniform(-3, 3)
    visited = rng.random((h, w)) > 0.6
    try:
        p = eal.plan(lattice, ucb, visited, (0, 0, 0, 0), candidates="all")
    except eal.PlanningError:
        return
    cand = [tuple(int(v) for v in c) for c in p.candidates]
    alpha, keys = reference.plan(reachable, 8, 2, ucb, visited, (0, 0, 0, 0), cand)
    np.testing.assert_array_equal(p.alpha, alpha)
    assert path_key(lattice, ucb, visited, reachable, (0, 0, 0, 0), p) == keys[p.destination]
    assert p.cost == keys[p.destination][0]


def test_plans_on_several_threads_and_lattice_sizes_match_the_reference():
    """The search's scratch memory is kept per thread and reused between calls: plans made
    concurrently, alternating between lattices of different sizes, still match the reference."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(4)
    problems = []
    for size in (3, 12, 7, 16):
        reachable = rng.random((size, size)) > 0.2
        reachable[0, 0] = True
        lattice = eal.Lattice(reachable, 8, 2)
        ucb = rng.random(lattice.shape)
        visited = rng.random((size, size)) > 0.7
        problems.append((reachable, lattice, ucb, visited))

    def solve(k):
        _, lattice, ucb, visited = problems[k % len(problems)]
        try:
            p = eal.plan(lattice, ucb, visited, (0, 0, 0, 0), candidates=5, seed=k)
        except eal.PlanningError:
            return None
        return [tuple(int(v) for v in c) for c in p.candidates], list(p.alpha)

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(solve, range(16)))
    assert sum(r is not None for r in results) >= 8
    for k, result in enumerate(results):
        if result is None:
            continue
        reachable, lattice, ucb, visited = problems[k % len(problems)]
        cands, alpha = result
        expected, _ = reference.plan(reachable, 8, 2, ucb, visited, (0, 0, 0, 0), cands)
        assert alpha == expected, k
