"""CCMS, k-medoids with fixed medoids, and the two-stage selection (docs/design.md §4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.selection import FrameObjects, select

import reference


@st.composite
def image_sets(draw):
    m = draw(st.integers(1, 7))
    dim = draw(st.integers(1, 5))
    counts = draw(st.lists(st.integers(0, 4), min_size=m, max_size=m))
    n = sum(counts)
    classes = np.array(draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)), np.int64)
    scores = np.array(draw(st.lists(st.sampled_from([0.01, 0.3, 0.6, 1.0]), min_size=n,
                                    max_size=n)), np.float32)
    feats = draw(st.lists(st.integers(-3, 3), min_size=n * dim, max_size=n * dim))
    features = np.array(feats, np.float32).reshape(n, dim)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return classes, scores, features, offsets


@settings(max_examples=200, deadline=None)
@given(image_sets())
def test_ccms_matches_numpy_reference(data):
    got = eal.ccms(*data)
    want = reference.ccms(*data)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_array_equal(got, got.T)


def test_ccms_rules():
    # 0: apple; 1: apple (same feature); 2: mug; 3: nothing valid; 4: nothing.
    classes = np.array([0, 0, 1, 0], np.int64)
    scores = np.array([0.9, 0.8, 0.7, 0.01], np.float32)
    features = np.array([[1, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    offsets = np.array([0, 1, 2, 3, 4, 4])
    s = eal.ccms(classes, scores, features, offsets)
    assert s[0, 1] == pytest.approx(1.0)
    assert s[0, 2] == -1.0  # class mismatch: every object scores -1
    assert s[3, 4] == 1.0 and s[3, 3] == 1.0  # both empty
    assert s[0, 3] == -1.0  # exactly one empty
    np.testing.assert_allclose(np.diag(s), 1.0)
    # A zero feature row has cosine 0 with everything.
    z = eal.ccms(np.zeros(2, np.int64), np.ones(2, np.float32), np.zeros((2, 3), np.float32),
                 [0, 1, 2])
    assert z[0, 1] == 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scores": np.ones(2, np.float32)}, r"scores: expected shape \(1\)"),
        ({"offsets": [0, 2]}, "offsets"),
        ({"features": np.full((1, 2), np.nan, np.float32)}, "not finite"),
        ({"min_score": -1.0}, "min_score"),
    ],
)
def test_ccms_bad_input(kwargs, message):
    args = {"classes": np.zeros(1, np.int64), "scores": np.ones(1, np.float32),
            "features": np.ones((1, 2), np.float32), "offsets": [0, 1]}
    args.update(kwargs)
    with pytest.raises(eal.InputError, match=message):
        eal.ccms(**args)


def _points(n, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return (x @ x.T).astype(np.float32)


@settings(max_examples=80, deadline=None)
@given(st.integers(2, 30), st.data())
def test_kmedoids_invariants(n, data):
    sim = _points(n, data.draw(st.integers(0, 1000)))
    n_fixed = data.draw(st.integers(0, n - 1))
    k = data.draw(st.integers(1 if n_fixed == 0 else 0, n - n_fixed))
    fixed = data.draw(st.permutations(range(n)))[:n_fixed]
    seed = data.draw(st.integers(0, 2**63))
    medoids, labels = eal.kmedoids(sim, k, fixed=fixed, seed=seed)
    again = eal.kmedoids(sim, k, fixed=fixed, seed=seed)
    np.testing.assert_array_equal(medoids, again[0])
    np.testing.assert_array_equal(labels, again[1])
    assert medoids.dtype == np.int64 and labels.shape == (n,)
    assert len(medoids) == k and len(set(medoids.tolist())) == k
    assert not set(medoids.tolist()) & set(fixed)
    all_medoids = [*fixed, *medoids.tolist()]
    dist = 1.0 - sim.astype(np.float64)
    for p in range(n):
        nearest = min(all_medoids, key=lambda q: (dist[p, q], all_medoids.index(q)))
        assert labels[p] == nearest
    # Fixed medoids never move: each is its own cluster's medoid.
    for f in fixed:
        assert labels[f] == f


def test_kmedoids_bad_input():
    sim = _points(4, 0)
    with pytest.raises(eal.InputError, match="exceed"):
        eal.kmedoids(sim, 4, fixed=[0])
    with pytest.raises(eal.InputError, match="twice"):
        eal.kmedoids(sim, 1, fixed=[0, 0])
    with pytest.raises(eal.InputError, match="square"):
        eal.kmedoids(np.zeros((3, 4), np.float32), 1)
    with pytest.raises(eal.InputError, match="k: expected a non-negative int"):
        eal.kmedoids(sim, -1)
    with pytest.raises(eal.InputError, match="negative"):
        eal.kmedoids(sim, 1, fixed=[-1])


def _objects(n_frames, seed):
    rng = np.random.default_rng(seed)
    out = {}
    for f in range(n_frames):
        n = int(rng.integers(0, 5))
        out[f] = FrameObjects(rng.integers(0, 4, n), rng.uniform(0.2, 1, n).astype(np.float32),
                              rng.normal(size=(n, 8)).astype(np.float32))
    return out


def test_selection_sizes_and_exclusions():
    objects = _objects(60, 1)
    candidates = list(range(60))
    scores = np.random.default_rng(2).random(60)
    annotated = [3, 10, 42]
    sel = select(candidates, scores, annotated, objects, budget=5, seed=0)
    assert len(sel.selected) == 5 and len(set(sel.selected.tolist())) == 5
    assert not set(sel.selected.tolist()) & set(annotated)
    assert len(sel.pool) == 15
    # The pool is the 15 best unannotated scores, best first.
    unannotated = [c for c in candidates if c not in annotated]
    best = sorted(unannotated, key=lambda c: -scores[c])[:15]
    assert sel.pool.tolist() == best
    assert set(sel.selected.tolist()) <= set(sel.pool.tolist())
    assert set(sel.clusters.tolist()) <= set(sel.selected.tolist()) | set(annotated)
    again = select(candidates, scores, annotated, objects, budget=5, seed=0)
    np.testing.assert_array_equal(sel.selected, again.selected)


def test_selection_with_few_candidates_takes_them_all():
    objects = _objects(4, 3)
    sel = select([0, 1, 2, 3], [0.1, 0.5, 0.5, 0.9], [1], objects, budget=5)
    assert sel.selected.tolist() == [3, 2, 0]  # without a seed, ties keep the given order


def test_stage_one_breaks_ties_by_the_seed_not_by_collection_order():
    from eal.selection import stage_one

    candidates = list(range(200))
    scores = np.zeros(200)
    scores[[150, 190]] = 1.0  # two frames score; the other 198 tie at zero
    pools = [stage_one(candidates, scores, [], budget=10, pool_factor=3, seed=s)[0]
             for s in (0, 0, 1)]
    np.testing.assert_array_equal(pools[0], pools[1])  # the same seed, the same pool
    assert not np.array_equal(pools[0], pools[2])
    for pool in pools:
        assert pool[:2].tolist() == [150, 190] and len(pool) == 30
        # Not the earliest frames: the tied part is spread over the whole run.
        assert pool[2:].tolist() != list(range(28)) and pool[2:].max() > 100
    ordered, _ = stage_one(candidates, scores, [], budget=10, pool_factor=3)
    assert ordered[2:].tolist() == list(range(28))


def test_select_computes_objects_only_for_the_clustered_frames():
    asked = []
    objects = _objects(30, 3)

    def compute(frames):
        asked.append(list(frames))
        return {f: objects[f] for f in frames}

    sel = select(list(range(30)), np.arange(30.0), [], compute, budget=2, pool_factor=3,
                 seed=0)
    assert len(asked) == 1 and sorted(asked[0]) == sorted(sel.pool.tolist())


def test_selection_avoids_frames_like_the_annotated_ones():
    # Frames 0-4 copy annotated frame 100; 5-9 are all different: with A = 1 and scores
    # favouring the copies, the free medoid must still come from the new frames.
    base = FrameObjects(np.array([0]), np.array([0.9], np.float32), np.array([[1.0, 0, 0]]))
    objects = {100: base}
    for f in range(5):
        objects[f] = base
    for f in range(5, 10):
        objects[f] = FrameObjects(np.array([1]), np.array([0.9], np.float32),
                                  np.array([[0, 1.0, 0]]))
    scores = [1.0] * 5 + [0.5] * 5
    sel = select(list(range(10)), scores, [100], objects, budget=1, pool_factor=10)
    assert sel.selected[0] >= 5


def test_selection_bad_input():
    with pytest.raises(eal.InputError, match="budget"):
        select([0], [1.0], [], _objects(1, 0), budget=0)
    with pytest.raises(eal.InputError, match="2 scores for 1"):
        select([0], [1.0, 2.0], [], _objects(1, 0), budget=1)
    with pytest.raises(eal.InputError, match="no objects"):
        select(list(range(5)), np.ones(5), [], {}, budget=1)
