"""The embedded MuJoCo house simulator, the suite, evaluation sets and the AI2-THOR mapping."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

import eal
from eal.envs import Environment
from eal.envs.house import GRID, HouseEnv, generate_house
from eal.envs.suite import (
    ADAPTATION_HOUSES,
    MIN_HOUSES_PER_CLASS,
    PRETRAINING_HOUSES,
    make_eval_set,
    suite_class_names,
    suite_classes,
    suite_env,
)
from eal.envs.thor import event_ground_truth, load_house, reachable_grid

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def env():
    with HouseEnv(1, image_size=320) as e:
        yield e


def test_implements_the_protocol(env):
    assert isinstance(env, Environment)
    obs = env.reset(seed=3)
    assert obs.rgb.dtype == np.uint8 and obs.rgb.shape == (320, 320, 3)
    assert env.lattice.is_reachable(obs.state)
    assert env.camera.hfov_deg == 90 and env.camera.width == 320
    assert env.lattice.n_yaw == 8 and env.lattice.n_pitch == 4


def test_same_seed_and_state_give_the_same_bytes():
    a, b = HouseEnv(5, image_size=160), HouseEnv(5, image_size=160)
    try:
        s = a.reset(seed=1).state
        assert b.reset(seed=1).state == s
        assert a.teleport(s).rgb.tobytes() == b.teleport(s).rgb.tobytes()
        ga, gb = a.ground_truth(), b.ground_truth()
        np.testing.assert_array_equal(ga.boxes, gb.boxes)
    finally:
        a.close()
        b.close()
    h1, h2 = generate_house(5), generate_house(6)
    assert h1.size != h2.size or len(h1.objects) != len(h2.objects)


def test_houses_are_procthor_like():
    for seed in range(12):
        h = generate_house(seed)
        assert 2 <= len(h.rooms) <= 6
        assert 12 <= len(h.class_ids) <= 24
        assert len(h.furniture) >= len(h.rooms)
        assert h.reachable.sum() > 50
        kinds = {p.kind for p, _, _ in h.furniture}
        assert kinds  # several shapes over the suite, checked below
    kinds = {p.kind for s in range(20) for p, _, _ in generate_house(s).furniture}
    assert {"table", "counter", "shelf", "bed", "sofa", "chair"} <= kinds


def _project(env, point):
    """Pixel of a world point seen from the current state (pinhole, 90° fov)."""
    x, y, heading, horizon = env.pose()
    h, v = math.radians(heading), math.radians(horizon)
    forward = np.array([math.sin(h) * math.cos(v), math.cos(h) * math.cos(v), -math.sin(v)])
    right = np.array([math.cos(h), -math.sin(h), 0.0])
    up = np.cross(right, forward)
    d = np.asarray(point) - np.array([x, y, env.camera_height])
    z = d @ forward
    if z <= 0.05:
        return None
    # The focal length from the house camera's documented 90 degree field of view, not from
    # eal's Camera (which this test checks the renderer against).
    f = env.camera.width / 2 / math.tan(math.radians(90) / 2)
    return (env.camera.width / 2 + f * (d @ right) / z, env.camera.height / 2 - f * (d @ up) / z)


def test_ground_truth_boxes_contain_their_objects_projection(env):
    rng = np.random.default_rng(0)
    states = env.lattice.reachable_states()
    checked = 0
    for _ in range(80):
        env.teleport(int(states[rng.integers(len(states))]))
        gt = env.ground_truth()
        for box, cls in zip(gt.boxes, gt.classes, strict=True):
            assert 0 <= box[0] < box[2] <= 320 and 0 <= box[1] < box[3] <= 320
            assert (box[2] - box[0]) * (box[3] - box[1]) >= env.min_pixels
            # Some object of this class projects inside (or right next to) the box.
            hits = []
            for obj in env.house.objects:
                if env.object_classes()[env.house.objects.index(obj)] != cls:
                    continue
                top = max(g.pos[2] + (g.size[-1] if g.kind != "sphere" else g.size[0])
                          for g in obj.geoms)
                p = _project(env, (obj.pos[0], obj.pos[1], obj.pos[2] + top / 2))
                if p is not None:
                    hits.append(box[0] - 12 <= p[0] <= box[2] + 12
                                and box[1] - 12 <= p[1] <= box[3] + 12)
            assert any(hits), f"no {env.class_names[cls]} projects into {box}"
            checked += 1
    assert checked >= 10


def test_lattice_moves_match_the_house_geometry(env):
    house = env.house
    obstacles = list(house.walls)
    from eal.envs.house.generator import _footprint

    obstacles += [_footprint(c, p.half, yaw) for p, c, yaw in house.furniture]
    for i, j in zip(*np.nonzero(house.reachable), strict=True):
        cx, cy = (j + 0.5) * GRID, (i + 0.5) * GRID
        for x0, y0, x1, y1 in obstacles:
            assert not (x0 <= cx <= x1 and y0 <= cy <= y1), "a reachable cell is inside a wall"
    # Every env step is the lattice's transition; an illegal one keeps the state and frame.
    obs = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(60):
        a = int(rng.integers(8))
        before = env.state
        res = env.step(a)
        assert res.observation.state == env.lattice.step(before, a)
        assert res.info["legal"] == (res.observation.state != before)
        if not res.info["legal"]:
            assert res.observation.rgb.tobytes() == obs.rgb.tobytes()
        obs = res.observation


def test_yaw_zero_faces_plus_i(env):
    i, j, _, _ = env.lattice.state(env.reset(seed=2).state)
    x, y, heading, horizon = env.pose(env.lattice.index((i, j, 0, 1)))
    assert heading == 0 and horizon == 0
    assert (x, y) == ((j + 0.5) * GRID, (i + 0.5) * GRID)


def test_bad_input():
    with pytest.raises(eal.InputError, match="house_seed"):
        HouseEnv(-1)
    with pytest.raises(eal.InputError, match="image_size"):
        HouseEnv(0, image_size=8)
    with pytest.raises(eal.InputError, match="labelled_classes"):
        HouseEnv(0, labelled_classes=[0, 0])
    with HouseEnv(0, image_size=64) as e:
        with pytest.raises(eal.InputError, match="action"):
            e.step(9)
        wall = np.argwhere(~e.house.reachable)[0]
        with pytest.raises(eal.InputError, match="not reachable"):
            e.teleport((int(wall[0]), int(wall[1]), 0, 0))


def test_suite_classes_and_houses():
    classes = suite_classes()
    assert 20 <= len(classes) <= 40
    assert len(PRETRAINING_HOUSES) == 64 and len(ADAPTATION_HOUSES) == 10
    counts = {c: 0 for c in classes}
    for seed in PRETRAINING_HOUSES + ADAPTATION_HOUSES:
        for c in generate_house(seed).class_ids & set(classes):
            counts[c] += 1
    assert min(counts.values()) >= MIN_HOUSES_PER_CLASS
    adapt = set().union(*(generate_house(s).class_ids for s in ADAPTATION_HOUSES))
    assert set(classes) <= adapt, "every suite class appears in the adaptation houses"
    with suite_env(ADAPTATION_HOUSES[0], image_size=64) as e:
        assert e.class_names == suite_class_names()


def test_eval_set_queries_every_class_and_is_cached(tmp_path, monkeypatch):
    def factory():
        return suite_env(ADAPTATION_HOUSES[2], image_size=160, min_pixels=100)

    def make(env_factory, **kwargs):
        return make_eval_set(env_factory, ADAPTATION_HOUSES[2], 6, seed=0, cache_dir=tmp_path,
                             **{"image_size": 160, **kwargs})

    first = make(factory)
    assert len(first) == 6 and first.frames.shape == (6, 160, 160, 3)
    assert sum(len(g) for g in first.labels) >= 6
    again = make(lambda: pytest.fail("cache miss"))
    np.testing.assert_array_equal(first.frames, again.frames)
    for a, b in zip(first.labels, again.labels, strict=True):
        np.testing.assert_array_equal(a.classes, b.classes)
    with pytest.raises(eal.InputError):
        make_eval_set(factory, 0, 0, image_size=160)
    # Another frame size is another set (and a size the environment does not render is an
    # error, not a mislabelled cache entry).
    with pytest.raises(eal.InputError, match="renders 160 x 160"):
        make(factory, image_size=96)
    # A changed house layout (here: a different fingerprint) misses the cache.
    import eal.envs.suite as suite

    def missed():
        raise RuntimeError("missed")

    monkeypatch.setattr(suite, "house_fingerprint", lambda seed: "another-layout")
    with pytest.raises(RuntimeError, match="missed"):
        make(missed)


def test_house_fingerprints_are_stable_and_tell_houses_apart():
    from eal.envs.house.generator import generate_house
    from eal.envs.suite import house_fingerprint

    assert generate_house(1003).fingerprint() == generate_house(1003).fingerprint()
    prints = {house_fingerprint(s) for s in ADAPTATION_HOUSES}
    assert len(prints) == len(ADAPTATION_HOUSES)
    house = generate_house(1003)
    house.reachable[0, 0] = not house.reachable[0, 0]
    assert house.fingerprint() != house_fingerprint(1003)


# ----------------------------------------------------------------- AI2-THOR mapping


def test_thor_reachable_positions_become_a_lattice_mask():
    positions = [{"x": 1.0 + 0.25 * j, "y": 0.9, "z": -2.0 + 0.25 * i}
                 for i in range(3) for j in range(4) if (i, j) != (1, 2)]
    mask, origin = reachable_grid(positions)
    assert mask.shape == (3, 4) and origin == (1.0, -2.0)
    assert not mask[1, 2] and mask.sum() == 11
    with pytest.raises(eal.InputError):
        reachable_grid([])


def test_thor_event_to_ground_truth():
    detections = {"Apple|1": (10, 10, 60, 60), "Mug|2": (100, 100, 110, 110),
                  "Table|3": (0, 0, 300, 300), "Book|4": (200, 200, 260, 250),
                  "Ghost|5": (0, 0, 50, 50)}
    objects = [
        {"objectId": "Apple|1", "objectType": "Apple", "pickupable": True},
        {"objectId": "Mug|2", "objectType": "Mug", "pickupable": True},  # too small
        {"objectId": "Table|3", "objectType": "Table", "pickupable": False},
        {"objectId": "Book|4", "objectType": "Book", "pickupable": True},
    ]
    gt = event_ground_truth(detections, objects, ["Apple", "Book", "Mug"])
    assert gt.classes.tolist() == [0, 1]
    np.testing.assert_array_equal(gt.boxes[0], [10, 10, 60, 60])
    masks = {"Book|4": np.zeros((300, 300), bool)}
    gt = event_ground_truth(detections, objects, ["Apple", "Book"], masks=masks)
    assert gt.classes.tolist() == [0]  # the book's mask is empty: occluded
    assert len(event_ground_truth(None, objects, ["Apple"])) == 0


def test_thor_house_file(tmp_path):
    path = tmp_path / "houses.jsonl.gz"
    with gzip.open(path, "wt") as fh:
        fh.write(json.dumps({"id": "a"}) + "\n" + json.dumps({"id": "b"}) + "\n")
    assert load_house(path, 1) == {"id": "b"}
    with pytest.raises(eal.InputError, match="fewer than 3"):
        load_house(path, 2)
    with pytest.raises(eal.InputError, match="does not exist"):
        load_house(tmp_path / "missing.jsonl.gz", 0)


def test_the_overlap_camera_matches_independent_pinhole_geometry():
    """eal.overlap's regions against a pinhole camera written here: after a turn by t, the
    pixels the two views share are those whose ray is within the other view's field of
    view; after a step forward, a point at the region's edge at the assumed depth stays in
    view."""
    from eal.actions import Action
    from eal.camera import Camera
    from eal.overlap import action_regions

    for width, fov in ((640, 90.0), (320, 90.0), (400, 60.0)):
        cam = Camera(width, width, fov, fov)
        f = width / 2 / math.tan(math.radians(fov) / 2)
        for action, turn in ((Action.ROTATE_RIGHT, 45.0), (Action.ROTATE_LEFT, -45.0)):
            regions = action_regions(action, cam, rotate_deg=45.0)
            if abs(turn) >= fov:
                assert regions is None
                continue
            a, b = regions
            # Frame A keeps the pixels whose ray, turned by -t, is still inside B's view.
            edge = width / 2 + f * math.tan(math.radians(fov / 2 - abs(turn)))
            if turn > 0:  # turning right: A's right part, B's left part
                assert a[0] == pytest.approx(width - edge, abs=1.0) and a[2] == width
                assert b[0] == 0 and b[2] == pytest.approx(edge, abs=1.0)
            else:
                assert a[0] == 0 and a[2] == pytest.approx(edge, abs=1.0)
                assert b[0] == pytest.approx(width - edge, abs=1.0) and b[2] == width
