"""Scores on hand-made predictions; agents' budgets and legality; the surrogate."""

from __future__ import annotations

import numpy as np
import pytest

import eal
from eal.agents import AGENTS, AgentContext
from eal.agents.baselines import sweep_actions
from eal.camera import Camera
from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.scoring import ScoringContext, score
from eal.surrogate import ForestSurrogate


def _ctx(predictions, **kw):
    lattice = eal.Lattice(np.ones((1, 3), bool), 4, 1)
    states = [lattice.index((0, j, 1, 0)) for j in range(len(predictions))]
    return ScoringContext(lattice=lattice, camera=Camera(), states=states,
                          predictions=predictions, rng=np.random.default_rng(0), **kw)


APPLE = [[300, 300, 360, 360]]


def test_count_entropy_random_oracle_discrepancy():
    uniform = np.full((1, 4), 0.25)
    sure = np.array([[1.0, 0, 0, 0]])
    preds = [Detections(APPLE, [0], [0.9], uniform), Detections(APPLE, [0], [0.9], sure),
             Detections(np.zeros((0, 4)), [], [], np.zeros((0, 4)))]
    ctx = _ctx(preds)
    np.testing.assert_array_equal(score("count", ctx), [1, 1, 0])
    np.testing.assert_allclose(score("entropy", ctx), [np.log(4), 0.0, 0.0])
    np.testing.assert_allclose(score("discrepancy", ctx), [0.0, 0.5, 1.0])
    r1 = score("random", _ctx(preds))
    r2 = score("random", _ctx(preds))
    np.testing.assert_array_equal(r1, r2)
    truths = [GroundTruth(np.zeros((2, 4), np.float32), np.array([0, 1])),
              GroundTruth(np.zeros((1, 4), np.float32), np.array([1])),
              GroundTruth(np.zeros((0, 4), np.float32), np.zeros(0, np.int64))]
    octx = _ctx(preds, truths=truths, class_ap=np.array([0.75, 0.5, np.nan, 0.0]))
    np.testing.assert_allclose(score("oracle", octx), [0.25 + 0.5, 0.5, 0.0])
    with pytest.raises(eal.InputError, match="unknown method"):
        score("magic", ctx)
    with pytest.raises(eal.InputError, match="ground truth"):
        score("oracle", ctx)


@pytest.mark.parametrize("backend", ["sklearn", "rust"])
def test_surrogate_ucb_is_high_where_values_are(backend):
    lattice = eal.Lattice(np.ones((6, 6), bool), 8, 2)
    states = lattice.reachable_states()[::3]
    coords = lattice.states_of(states)
    values = (coords[:, 1] >= 3).astype(float)  # high on the right half
    sur = ForestSurrogate(lattice, seed=0, n_estimators=30, backend=backend)
    sur.fit(states, values)
    ucb = sur.ucb()
    assert ucb.shape == lattice.shape
    assert ucb[:, 4:].mean() > ucb[:, :2].mean()
    again = ForestSurrogate(lattice, seed=0, n_estimators=30, backend=backend)
    again.fit(states, values)
    np.testing.assert_array_equal(ucb, again.ucb())
    with pytest.raises(eal.InputError):
        sur.fit(states, values[:-1])


def _house_lattice():
    reach = np.ones((10, 12), bool)
    reach[5, :9] = False  # a wall with a door at the right
    reach[2:4, 3:5] = False
    return eal.Lattice(reach, 8, 4)


@pytest.mark.parametrize("name", [*sorted(AGENTS), "adaptive-rust"])
def test_agents_take_legal_actions_for_their_budget(name):
    lattice = _house_lattice()
    visited = np.zeros((10, 12), bool)
    seen_states: list[int] = []
    rng = np.random.default_rng(1)
    ctx = AgentContext(lattice=lattice, camera=Camera(), visited=visited,
                       buffer_states=lambda: np.asarray(seen_states, np.int64),
                       feedback=lambda: rng.random(len(seen_states)),
                       rng=np.random.default_rng(0))
    kwargs = {"n_estimators": 10} if name.startswith("adaptive") else {}
    if name == "adaptive-rust":
        name, kwargs["surrogate"] = "adaptive", "rust"
    agent = AGENTS[name](ctx, **kwargs)
    state = lattice.index((0, 0, 0, 1))
    for _ in range(150):
        action = agent.next_action(state)
        legal = dict(lattice.transitions(state))
        assert action in legal, f"{name} took illegal action {action} at {lattice.state(state)}"
        state = legal[action]
        i, j, _, _ = lattice.state(state)
        visited[i, j] = True
        seen_states.append(state)
    cells = {lattice.state(s)[:2] for s in seen_states}
    if name != "random":
        assert len(cells) > 10, f"{name} explored only {len(cells)} cells"
    if name == "adaptive":
        assert agent.destinations and agent.last_ucb is not None


def test_sweep_visits_every_yaw_and_pitch():
    lattice = eal.Lattice(np.ones((1, 1), bool), 8, 4)
    state = lattice.index((0, 0, 3, 2))
    seen = {state}
    for a in sweep_actions(2, 8, 4):
        state = lattice.step(state, a)
        seen.add(state)
    assert len(seen) == 32


def _frontier_agent(reach):
    from eal.agents.baselines import FrontierAgent

    lattice = eal.Lattice(reach, 8, 4)
    ctx = AgentContext(lattice=lattice, camera=Camera(), visited=np.zeros(reach.shape, bool),
                       buffer_states=lambda: np.zeros(0, np.int64),
                       feedback=lambda: np.zeros(0), rng=np.random.default_rng(0))
    return lattice, FrontierAgent(ctx, depth_m=1.5)


def test_frontier_does_not_see_through_a_wall():
    reach = np.ones((9, 9), bool)
    reach[4, :] = False  # a wall across the whole house at i = 4
    lattice, agent = _frontier_agent(reach)
    agent.observe(lattice.index((2, 4, 0, 1)))  # yaw 0 faces +i: the wall
    assert agent.seen[3, 4] and agent.seen[4, 4]  # up to the wall, and the wall itself
    assert not agent.seen[5:].any()  # nothing behind it, though within 1.5 m of the cone
    open_lattice, open_agent = _frontier_agent(np.ones((9, 9), bool))
    open_agent.observe(open_lattice.index((2, 4, 0, 1)))
    assert open_agent.seen[5, 4] and open_agent.seen[6, 4]  # without the wall: seen


def test_frontier_arrives_facing_the_unseen_space():
    reach = np.ones((7, 7), bool)
    lattice, agent = _frontier_agent(reach)
    agent.seen[:, :4] = True  # the left part is known; the frontier is column 4
    start = lattice.index((3, 1, 4, 1))  # facing -i
    actions = agent.plan(start)
    state = start
    for a in actions:
        state = lattice.step(state, a)
    i, j, yaw, _ = lattice.state(state)
    assert j == 4 and not agent.seen[i, j]  # a frontier cell ...
    assert yaw in (1, 2, 3)  # ... reached turned towards +j, the unseen side (yaw 2 is +j)


# -- One test a score, against tests/reference.py ----------------------------------------------

from hypothesis import example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import reference  # noqa: E402


@st.composite
def _frames(draw, n_classes=4):
    """Up to 3 frames (the test lattice's cells) of up to 5 boxes, each with a
    class-probability row (some all zero)."""
    frames = []
    for _ in range(draw(st.integers(1, 3))):
        n = draw(st.integers(0, 5))
        probs = [draw(st.lists(st.floats(0, 1), min_size=n_classes, max_size=n_classes))
                 for _ in range(n)]
        frames.append((APPLE * n, probs))
    return frames


def _detections(frames, n_classes=4):
    return [Detections(np.asarray(b, float).reshape(-1, 4), np.zeros(len(b), np.int64),
                       np.full(len(b), 0.9), np.asarray(p, float).reshape(-1, n_classes))
            for b, p in frames]


@settings(max_examples=60, deadline=None)
@given(_frames())
def test_count_is_the_number_of_boxes(frames):
    np.testing.assert_array_equal(score("count", _ctx(_detections(frames))),
                                  reference.count_score(frames))


@settings(max_examples=60, deadline=None)
@given(_frames())
@example([(APPLE, [[0.0, 1.0, 1.0, 5e-324]])])  # a subnormal probability
def test_entropy_sums_each_boxs_class_entropy(frames):
    np.testing.assert_allclose(score("entropy", _ctx(_detections(frames))),
                               reference.entropy_score(frames), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.integers(0, 3), max_size=5), min_size=1, max_size=3),
       st.lists(st.one_of(st.floats(0, 1), st.just(float("nan"))), min_size=4, max_size=4))
def test_oracle_sums_one_minus_ap_over_the_true_objects(truth_classes, class_ap):
    truths = [GroundTruth(np.zeros((len(c), 4), np.float32), np.asarray(c, np.int64))
              for c in truth_classes]
    preds = [Detections.empty() for _ in truth_classes]
    values = score("oracle", _ctx(preds, truths=truths, class_ap=np.asarray(class_ap)))
    np.testing.assert_allclose(values, reference.oracle_score(truth_classes, class_ap))


def test_random_is_the_runs_generator_in_buffer_order():
    preds = [Detections.empty() for _ in range(3)]
    np.testing.assert_array_equal(score("random", _ctx(preds)),
                                  np.random.default_rng(0).random(3))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.tuples(st.integers(0, 600), st.integers(0, 600),
                                   st.integers(8, 80), st.integers(0, 2)), max_size=4),
                min_size=2, max_size=3))
def test_discrepancy_of_consecutive_frames_matches_the_reference(frames):
    """Frames one lattice step apart: each pair's value is the reference's discrepancy in the
    pair's overlap regions (at the scores' thresholds), each frame's the mean of its pairs."""
    from eal.overlap import action_regions
    from eal.prediction_discrepancy import neighbour_pairs

    preds = [Detections(np.asarray([[x, y, x + s, y + s] for x, y, s, _ in f], float)
                        .reshape(-1, 4), np.asarray([c for *_, c in f], np.int64),
                        np.full(len(f), 0.9), np.full((len(f), 4), 0.25)) for f in frames]
    ctx = _ctx(preds)
    values = score("discrepancy", ctx)
    pairs, actions = neighbour_pairs(ctx.lattice, ctx.states)
    per_frame: list[list[int]] = [[] for _ in frames]
    for (a, b), action in zip(pairs.tolist(), actions.tolist(), strict=True):
        regions = action_regions(int(action), ctx.camera)
        if regions is None:
            continue
        value = reference.discrepancy(preds[a].boxes.tolist(), preds[a].classes.tolist(),
                                      preds[b].boxes.tolist(), preds[b].classes.tolist(),
                                      regions[0], regions[1], 24.0, 16.0)
        per_frame[a].append(value)
        per_frame[b].append(value)
    expected = [float(np.mean(v)) if v else 0.0 for v in per_frame]
    np.testing.assert_allclose(values, expected)
