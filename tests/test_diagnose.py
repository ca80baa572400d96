"""``eal diagnose``: the per-round selection diagnostics on a hand-built run folder (values
checked by hand), the frame errors and rank correlation against plain references. The real
thing (a tiny real run, re-rendered and studied) is in test_loop's end-to-end test."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.experiments.diagnose import selection_diagnostics
from eal.experiments.score_study import frame_errors, spearman


def _write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


@pytest.fixture
def run_folder(tmp_path):
    """Two rounds on a 4 x 4 open lattice; AP50 at round 0 makes class 2 the weakest."""
    lattice = eal.Lattice(np.ones((4, 4), bool), 8, 4)
    cells = [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (3, 2), (3, 3), (3, 3)]
    trajectory = [lattice.index((x, y, 0, 1)) for x, y in cells]
    out = tmp_path / "run"
    _write(out / "config.json", {"env": "house", "house": 1000, "rounds": 2})
    _write(out / "trajectory.json", {"states": trajectory})
    _write(out / "metrics.json", {"rounds": [
        {"round": 0, "ap50": [0.9, 0.5, 0.1, None]},
        {"round": 1, "steps": 4, "buffer_frames": 4, "score_nonzero_fraction": 0.5,
         "ap50": [0.8, 0.2, 0.5, None]},
        {"round": 2, "steps": 8, "buffer_frames": 7, "score_nonzero_fraction": 0.25},
    ]})
    # Round 1 takes frames 1 (cell (0, 1)) and 3 (cell (1, 2)); round 2 takes frame 2 (cell
    # (0, 2), collected in round 1) and frame 6 (cell (3, 3), collected in round 2).
    picks = {1: [(1, (0, 1), [2, 0]), (3, (1, 2), [])],
             2: [(2, (0, 2), [1]), (6, (3, 3), [2, 2, 0])]}
    for r, chosen in picks.items():
        _write(out / "selections" / f"round_{r:02d}.json", {
            "round": r, "candidates": 4 if r == 1 else 5,
            "selected": [{"frame": f, "state": [*cell, 0, 1], "objects": len(c)}
                         for f, cell, c in chosen],
            "pool": [{"frame": 0, "score": 0.0, "cluster": 0},
                     {"frame": 1, "score": 2.0, "cluster": 0}],
        })
        for f, cell, classes in chosen:
            _write(out / "oracle" / f"frame_{f:06d}.json",
                   {"frame": f, "state": [*cell, 0, 1], "boxes": [[0, 0, 1, 1]] * len(classes),
                    "classes": classes})
    return out, lattice


def test_selection_diagnostics_by_hand(run_folder):
    out, lattice = run_folder
    one, two = selection_diagnostics(out, lattice=lattice)
    assert one["round"] == 1 and one["candidates"] == 4
    assert one["score_nonzero_fraction"] == 0.5 and one["pool_zero_fraction"] == 0.5
    assert one["from_this_round"] == 1.0 and one["age_rounds"] == 0.0
    assert one["empty_fraction"] == 0.5 and one["objects_mean"] == 1.0
    assert one["weak_class_share"] == 0.5  # classes 2 and 0; class 2 is the weak third
    assert np.isnan(one["distance_to_annotated_m"])
    assert one["coverage"] == 4 / 16  # cells (0,0), (0,1), (0,2), (1,2)
    # Round 1 annotated classes 2 and 0 (class 3 is not in the held-out set): class 0 went
    # 0.9 -> 0.8 and class 2 0.1 -> 0.5, class 1, never shown, 0.5 -> 0.2.
    assert one["unannotated_classes"] == 1
    assert one["ap50_change_annotated"] == pytest.approx((-0.1 + 0.4) / 2)
    assert one["ap50_change_unannotated"] == pytest.approx(-0.3)
    # Round 2: frame 2 is one cell from frame 1 (0.25 m); frame 6, cell (3, 3), is nearest
    # to (1, 2): sqrt(5) cells.
    assert two["from_this_round"] == 0.5 and two["age_rounds"] == 0.5
    assert two["distance_to_annotated_m"] == pytest.approx((0.25 + 0.25 * np.sqrt(5)) / 2)
    assert two["weak_class_share"] == pytest.approx(2 / 4)
    assert two["coverage"] == 7 / 16
    assert two["unannotated_classes"] == 0  # frame 2 showed class 1
    assert np.isnan(two["ap50_change_annotated"])  # round 2 has no AP50 recorded
    assert np.isnan(two["ap50_change_unannotated"])  # and no class is left unshown


def test_selection_diagnostics_refuses_what_it_cannot_read(tmp_path, run_folder):
    out, lattice = run_folder
    (out / "selections" / "round_02.json").write_text("{broken")
    with pytest.raises(eal.InputError, match="cannot read"):
        selection_diagnostics(out, lattice=lattice)
    _write(tmp_path / "replay" / "config.json", {"env": "replay"})
    with pytest.raises(eal.InputError, match="suite"):
        selection_diagnostics(tmp_path / "replay", lattice=lattice)


def test_frame_errors_count_misses_and_false_boxes():
    truth = GroundTruth(np.array([[0, 0, 10, 10], [20, 20, 30, 30]], np.float32),
                        np.array([0, 1]))
    hit_and_false = Detections(np.array([[0, 0, 10, 10], [50, 50, 60, 60]], np.float32),
                               np.array([0, 0]), np.array([0.9, 0.8]))
    wrong_class = Detections(np.array([[0, 0, 10, 10]], np.float32), np.array([1]),
                             np.array([0.9]))
    empty = Detections.empty()
    errors = frame_errors([hit_and_false, wrong_class, empty],
                          [truth, truth, GroundTruth(np.zeros((0, 4)), np.zeros(0))])
    assert errors.tolist() == [2, 3, 0]  # 1 miss + 1 false; 2 misses + 1 false; nothing


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.floats(-3, 3)), min_size=2, max_size=30))
def test_spearman_matches_scipy(pairs):
    from scipy.stats import spearmanr

    x = np.array([p[0] for p in pairs], np.float64)
    y = np.array([p[1] for p in pairs], np.float64)
    mine = spearman(x, y)
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        assert np.isnan(mine)
    else:
        assert mine == pytest.approx(spearmanr(x, y).statistic, abs=1e-9)


def test_collection_figure_draws_each_rounds_first_pick(run_folder, tmp_path):
    import cv2

    from eal.experiments.diagnose import collection_figure

    out, _ = run_folder
    (out / "annotations" / "images").mkdir(parents=True)
    for frame in (1, 2):
        cv2.imwrite(str(out / "annotations" / "images" / f"frame{frame:06d}.png"),
                    np.full((32, 32, 3), 90 * frame, np.uint8))
    path = collection_figure([out, out], tmp_path / "fig.png", labels=["a", "b"])
    assert path.stat().st_size > 2000
    with pytest.raises(eal.InputError):
        collection_figure([], tmp_path / "none.png")
