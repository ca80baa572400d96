"""Detection metrics against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

import eal
from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.evaluation import average_precision, class_entropy, evaluate, f1_score, iou_matrix, match


def test_iou():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]])
    np.testing.assert_allclose(iou_matrix(a, b), [[50 / 150, 0.0, 1.0]])


def test_average_precision_by_hand():
    # Scores 0.9 (TP), 0.8 (FP), 0.7 (TP); 3 objects. Precision 1, 1/2, 2/3; recall 1/3, 1/3, 2/3.
    # Envelope: 1, 2/3, 2/3 -> AP = 1/3 * 1 + 0 + 1/3 * 2/3 = 5/9.
    assert average_precision(np.array([0.9, 0.8, 0.7]), np.array([1, 0, 1], bool), 3) == \
        pytest.approx(5 / 9)
    assert average_precision(np.zeros(0), np.zeros(0, bool), 2) == 0.0
    assert math.isnan(average_precision(np.array([0.5]), np.array([False]), 0))


def test_match_is_greedy_by_score_within_class():
    truth = GroundTruth(np.array([[0, 0, 10, 10]], np.float32), np.array([0]))
    pred = Detections([[0, 0, 10, 10], [1, 1, 10, 10], [0, 0, 10, 10]], [0, 0, 1],
                      [0.5, 0.9, 0.99])
    # The 0.9 box claims the object first; the 0.5 duplicate and the wrong class miss.
    assert match(pred, truth).tolist() == [False, True, False]


def test_evaluate_and_f1():
    truths = [GroundTruth(np.array([[0, 0, 10, 10], [20, 20, 40, 40]], np.float32),
                          np.array([0, 1])),
              GroundTruth(np.zeros((0, 4), np.float32), np.zeros(0, np.int64))]
    preds = [Detections([[0, 0, 10, 10]], [0], [0.9]), Detections([[0, 0, 5, 5]], [1], [0.8])]
    m = evaluate(preds, truths, n_classes=3)
    assert m.ap50[0] == 1.0 and m.ap50[1] == 0.0 and math.isnan(m.ap50[2])
    assert m.map50 == 0.5 and m.n_truth.tolist() == [1, 1, 0]
    # 1 TP, 1 FP, 2 objects: P = R = 1/2.
    assert f1_score(preds, truths) == pytest.approx(0.5)
    empty = [Detections.empty()]
    assert f1_score(empty, [truths[1]]) == 1.0
    with pytest.raises(eal.InputError):
        evaluate(preds, truths[:1], 3)


def test_class_entropy_in_bits():
    assert class_entropy(np.array([0, 1, 2, 3])) == pytest.approx(2.0)
    assert class_entropy(np.array([5, 5, 5])) == 0.0
    assert class_entropy(np.array([], np.int64)) == 0.0
