"""Bounded fuzzing of the Rust kernels through the Python API: whatever arrays arrive, the
answer is a result or an ``eal.EalError``, never a panic, a crash or another exception."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import eal

DTYPES = st.sampled_from([np.float64, np.float32, np.int64, np.int32, np.uint8, np.bool_])
ELEMENTS = {
    np.float64: st.floats(allow_nan=True, allow_infinity=True, width=64),
    np.float32: st.floats(allow_nan=True, allow_infinity=True, width=32),
}


@st.composite
def arrays(draw, max_dims=3, max_side=5):
    dtype = draw(DTYPES)
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=max_dims, min_side=0, max_side=max_side))
    elements = ELEMENTS.get(dtype)
    if elements is None and np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        elements = st.integers(max(info.min, -(2**40)), min(info.max, 2**40))
    return draw(hnp.arrays(dtype, shape, elements=elements))


def _outcome(fn, *args, **kwargs):
    try:
        fn(*args, **kwargs)
    except eal.EalError:
        return
    except BaseException as err:  # a pyo3 PanicException is a BaseException
        raise AssertionError(f"{type(err).__name__}: {err}") from err


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))


@FUZZ
@given(arrays(), arrays(max_dims=4), arrays(), st.integers(-3, 300), st.sampled_from([4, 8, 5]),
       st.integers(-1, 4), st.one_of(st.none(), st.integers(-5, 60), st.just("all")))
def test_fuzz_lattice_and_plan(reachable, ucb, visited, start, n_yaw, n_pitch, candidates):
    try:
        lattice = eal.Lattice(reachable, n_yaw, n_pitch)
    except eal.EalError:
        return
    _outcome(eal.plan, lattice, ucb, visited, start, candidates=candidates, seed=1)
    _outcome(lattice.step, start, n_pitch)
    _outcome(lattice.shortest_path, start, abs(start) // 2)
    _outcome(lattice.states_of, ucb)


@FUZZ
@given(arrays(), arrays(), arrays(), arrays(), arrays(), arrays(),
       st.floats(-5, 50), st.floats(-5, 50))
def test_fuzz_discrepancy(ba, ca, bb, cb, ra, rb, min_size, border):
    _outcome(eal.discrepancy, ba, ca, bb, cb, ra, rb, min_size=min_size, border=border)
    _outcome(eal.discrepancy_batch, ba, ca, cb, bb, ra, rb, min_size=min_size, border=border)


@FUZZ
@given(arrays(), arrays(), arrays(), arrays(), st.floats(-1, 2), arrays(),
       st.integers(-2, 8), st.one_of(st.none(), st.integers(-3, 2**64 + 3)))
def test_fuzz_ccms_and_kmedoids(classes, scores, features, offsets, min_score, sim, k, seed):
    _outcome(eal.ccms, classes, scores, features, offsets, min_score=min_score)
    _outcome(eal.kmedoids, sim, k, fixed=offsets, seed=seed)
