"""Prediction Discrepancy: the pair kernel, the batch kernel, overlap regions
(docs/design.md §3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.camera import Camera
from eal.detections import Detections
from eal.overlap import action_regions, homography_overlap, homography_regions
from eal.prediction_discrepancy import frame_discrepancy, neighbour_pairs

import reference

FULL = (0.0, 0.0, 640.0, 640.0)


def test_figure_2_left_apple_matched_pot_unmatched():
    apple, pot = 0, 1
    a = np.array([[100, 100, 200, 200], [300, 300, 400, 400]], float)
    b = np.array([[130, 100, 230, 200]], float)
    assert eal.discrepancy(a, [apple, pot], b, [apple], FULL, FULL) == 1


def test_figure_2_right_mug_and_book_unmatched():
    mug, book = 2, 3
    a = np.array([[100, 100, 200, 200]], float)
    b = np.array([[110, 120, 210, 220]], float)
    assert eal.discrepancy(a, [mug], b, [book], FULL, FULL) == 2


def test_duplicates_ignorable_and_outside_boxes():
    big = [100, 100, 200, 200]
    small = [300, 300, 310, 315]
    # Three apples in A (one too small), one in B: two unmatched, one of them ignorable.
    assert eal.discrepancy([big, big, small], [0, 0, 0], [big], [0], FULL, FULL) == 1
    # min_size 0 makes the small one count.
    assert eal.discrepancy([big, big, small], [0, 0, 0], [big], [0], FULL, FULL,
                           min_size=0) == 2
    # Centre outside the region: not counted.
    left = (0.0, 0.0, 320.0, 640.0)
    assert eal.discrepancy([[400, 100, 500, 200]], [5], np.zeros((0, 4)), [], left, FULL) == 0
    # Closer than `border` to the region's edge: ignorable.
    assert eal.discrepancy([[250, 100, 315, 200]], [5], np.zeros((0, 4)), [], left, FULL) == 0
    assert eal.discrepancy([[250, 100, 300, 200]], [5], np.zeros((0, 4)), [], left, FULL) == 1
    # Empty predictions on both sides.
    assert eal.discrepancy(np.zeros((0, 4)), [], np.zeros((0, 4)), [], FULL, FULL) == 0


boxes_st = st.lists(
    st.tuples(
        st.floats(0, 600), st.floats(0, 600), st.floats(0, 120), st.floats(0, 120),
        st.integers(0, 3),
    ),
    max_size=12,
)
region_st = st.tuples(st.floats(0, 300), st.floats(0, 300), st.floats(0, 340), st.floats(0, 340))


def _as_arrays(items):
    boxes = np.array([[x, y, x + w, y + h] for x, y, w, h, _ in items], float).reshape(-1, 4)
    classes = np.array([c for *_, c in items], np.int64)
    return boxes, classes


def _region(r):
    return (r[0], r[1], r[0] + r[2], r[1] + r[3])


@settings(max_examples=300, deadline=None)
@given(boxes_st, boxes_st, region_st, region_st, st.sampled_from([0.0, 24.0]),
       st.sampled_from([0.0, 16.0]))
def test_pair_matches_reference(a, b, ra, rb, min_size, border):
    ba, ca = _as_arrays(a)
    bb, cb = _as_arrays(b)
    ra, rb = _region(ra), _region(rb)
    got = eal.discrepancy(ba, ca, bb, cb, ra, rb, min_size=min_size, border=border)
    want = reference.discrepancy(ba, ca, bb, cb, ra, rb, min_size, border)
    assert got == want


@settings(max_examples=50, deadline=None)
@given(st.lists(boxes_st, min_size=1, max_size=8), st.data())
def test_batch_matches_reference(frames, data):
    arrays = [_as_arrays(f) for f in frames]
    m = len(frames)
    pairs = data.draw(st.lists(st.tuples(st.integers(0, m - 1), st.integers(0, m - 1)),
                               max_size=20))
    regions = data.draw(st.lists(st.tuples(region_st, region_st), min_size=len(pairs),
                                 max_size=len(pairs)))
    ra = np.array([_region(r[0]) for r in regions], float).reshape(-1, 4)
    rb = np.array([_region(r[1]) for r in regions], float).reshape(-1, 4)
    boxes = np.concatenate([b for b, _ in arrays]).reshape(-1, 4)
    classes = np.concatenate([c for _, c in arrays])
    offsets = np.concatenate([[0], np.cumsum([len(c) for _, c in arrays])])
    values, per_frame = eal.discrepancy_batch(boxes, classes, offsets,
                                              np.array(pairs, np.int64).reshape(-1, 2), ra, rb)
    sums, counts = np.zeros(m), np.zeros(m)
    for k, (i, j) in enumerate(pairs):
        want = reference.discrepancy(*arrays[i], *arrays[j], ra[k], rb[k], 24.0, 16.0)
        assert values[k] == want
        for f in (i, j):
            sums[f] += want
            counts[f] += 1
    np.testing.assert_allclose(per_frame, np.divide(sums, counts, out=np.zeros(m),
                                                    where=counts > 0))


BAD = [
    ({"boxes_a": [[10, 0, 5, 5]], "classes_a": [0]}, "x1 < x0"),
    ({"boxes_a": [[np.nan, 0, 5, 5]], "classes_a": [0]}, "not finite"),
    ({"boxes_a": [[0, 0, 5, 5]], "classes_a": [0, 1]}, "1 boxes but 2 classes"),
    ({"boxes_a": [[0, 0, 5]], "classes_a": [0]}, r"boxes_a: expected shape \(N, 4\)"),
    ({"classes_a": [0.5]}, "classes_a: expected dtype int64"),
    ({"boxes_a": [[True, False, True, True]], "classes_a": [0]}, "boxes_a: expected dtype"),
    ({"region_a": (-5, 0, 10, 10)}, "outside the frame"),
    ({"region_b": (0, 0, 10)}, r"region_b: expected shape \(4\)"),
    ({"min_size": -1.0}, "min_size"),
]


@pytest.mark.parametrize(("override", "message"), BAD)
def test_bad_pair_input(override, message):
    args = {
        "boxes_a": np.zeros((0, 4)), "classes_a": np.zeros(0, np.int64),
        "boxes_b": np.zeros((0, 4)), "classes_b": np.zeros(0, np.int64),
        "region_a": FULL, "region_b": FULL,
    }
    args.update(override)
    with pytest.raises(eal.InputError, match=message):
        eal.discrepancy(**args)


def test_bad_batch_input():
    boxes, classes = np.zeros((1, 4)), np.zeros(1, np.int64)
    full = np.array([FULL])
    with pytest.raises(eal.InputError, match="offsets"):
        eal.discrepancy_batch(boxes, classes, [0, 2], [[0, 0]], full, full)
    with pytest.raises(eal.InputError, match=r"outside 0\.\.1"):
        eal.discrepancy_batch(boxes, classes, [0, 1], [[0, 1]], full, full)
    with pytest.raises(eal.InputError, match="leaves the 320 x 320 frame"):
        eal.discrepancy_batch(boxes, classes, [0, 1], [[0, 0]], full, full,
                              frame_size=(320.0, 320.0))
    with pytest.raises(eal.InputError, match=r"regions_a: expected shape \(1, 4\)"):
        eal.discrepancy_batch(boxes, classes, [0, 1], [[0, 0]], np.zeros((2, 4)), full)


def test_rotation_of_45_degrees_with_90_fov_keeps_exactly_half():
    cam = Camera(640, 480, 90.0, 90.0)
    np.testing.assert_allclose(action_regions(eal.Action.ROTATE_LEFT, cam),
                               [(0, 0, 320, 480), (320, 0, 640, 480)], atol=1e-9)
    np.testing.assert_allclose(action_regions(eal.Action.ROTATE_RIGHT, cam),
                               [(320, 0, 640, 480), (0, 0, 320, 480)], atol=1e-9)


def test_every_action_has_a_region_and_inverse_mirrors_it():
    cam = Camera()
    for action in eal.Action:
        regions = action_regions(action, cam)
        assert regions is not None
        ra, rb = regions
        for r in (ra, rb):
            assert 0 <= r[0] < r[2] <= 640 and 0 <= r[1] < r[3] <= 640
        np.testing.assert_allclose(action_regions(action.inverse, cam), (rb, ra))
    up_a, _ = action_regions(eal.Action.LOOK_UP, cam)
    assert up_a[3] == pytest.approx(320 + 320 * np.tan(np.radians(15)))
    ahead_a, ahead_b = action_regions(eal.Action.MOVE_AHEAD, cam, depth_m=1.5, step_m=0.25)
    assert ahead_b == cam.full and ahead_a[2] - ahead_a[0] == pytest.approx(640 * 1.25 / 1.5)
    _, left_b = action_regions(eal.Action.MOVE_LEFT, cam)
    assert left_b[0] == pytest.approx(320 * 0.25 / 1.5)
    assert action_regions(eal.Action.ROTATE_LEFT, Camera(hfov_deg=40.0)) is None
    with pytest.raises(eal.InputError):
        action_regions(9, cam)
    with pytest.raises(eal.InputError):
        Camera(hfov_deg=180.0)


def _texture(h, w, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (h // 8, w // 8, 3), dtype=np.uint8)
    img = cv2.resize(noise, (w, h), interpolation=cv2.INTER_NEAREST)
    return cv2.GaussianBlur(img, (3, 3), 0)


def test_homography_region_of_a_known_shift():
    tex = _texture(560, 560)
    dx, dy = 60, 30
    a = tex[0:480, 0:480]
    b = tex[dy:dy + 480, dx:dx + 480]
    ov = homography_overlap(a, b)
    assert ov is not None
    np.testing.assert_allclose(ov.region_a, (dx, dy, 480, 480), atol=3)
    np.testing.assert_allclose(ov.region_b, (0, 0, 480 - dx, 480 - dy), atol=3)


def test_homography_region_of_a_known_rotation():
    import cv2

    a = _texture(480, 480, seed=1)
    rot = cv2.getRotationMatrix2D((240, 240), 10.0, 1.0)
    b = cv2.warpAffine(a, rot, (480, 480))
    ov = homography_overlap(a, b)
    assert ov is not None
    # A's corners rotated by 10 degrees about the centre, clipped to the frame.
    corners = np.array([[0, 0, 1], [480, 0, 1], [480, 480, 1], [0, 480, 1]], float)
    found = ov.homography[:2] / ov.homography[2, 2]
    np.testing.assert_allclose(found[:, :2], rot[:, :2], atol=0.01)  # rotation part
    np.testing.assert_allclose(found[:, 2], rot[:, 2], atol=1.0)  # pixels
    warped = corners @ rot.T
    expected = np.clip([*warped.min(0), *warped.max(0)], 0, 480)
    np.testing.assert_allclose(ov.region_b, expected, atol=4)


def test_homography_fails_softly():
    flat = np.full((200, 200, 3), 127, np.uint8)
    assert homography_overlap(flat, flat) is None
    a = _texture(240, 240, 2)
    b = _texture(240, 240, 3)
    assert homography_overlap(a, b) is None
    with pytest.raises(eal.InputError, match="uint8"):
        homography_overlap(np.zeros((10, 10), np.float32), a)


def test_homography_regions_skip_and_count_failed_pairs():
    tex = _texture(560, 560)
    frames = [tex[0:480, 0:480], tex[30:510, 60:540], np.full((480, 480, 3), 90, np.uint8)]
    kept_pairs, ra, rb, kept, skipped = homography_regions(frames, [[0, 1], [1, 2], [0, 2]])
    assert kept.tolist() == [True, False, False] and skipped == 2
    assert kept_pairs.tolist() == [[0, 1]] and ra.shape == (1, 4) and rb.shape == (1, 4)
    boxes = np.zeros((0, 4))
    values, _ = eal.discrepancy_batch(boxes, np.zeros(0, np.int64), [0, 0, 0, 0], kept_pairs,
                                      ra, rb, frame_size=(480.0, 480.0))
    assert values.tolist() == [0]


def test_frame_discrepancy_on_a_corridor():
    lattice = eal.Lattice(np.ones((1, 3), bool), 4, 1)
    # Three frames facing +j along a corridor: states (0,0,1,0), (0,1,1,0), (0,2,1,0).
    states = [lattice.index((0, j, 1, 0)) for j in range(3)]
    apple = [[300, 300, 360, 360]]
    preds = [
        Detections(apple, [0], [0.9]),
        Detections(apple, [0], [0.9]),
        Detections(np.zeros((0, 4)), [], []),
    ]
    pairs, actions = neighbour_pairs(lattice, states)
    assert pairs.tolist() == [[0, 1], [1, 2]]
    assert actions.tolist() == [eal.Action.MOVE_AHEAD] * 2
    out = frame_discrepancy(lattice, states, preds, Camera())
    assert out.values.tolist() == [0, 1]
    np.testing.assert_allclose(out.frames, [0.0, 0.5, 1.0])
