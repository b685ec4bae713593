"""Confusion matrices and the three IoU protocols."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stfbench.errors import StfbenchError
from stfbench.metrics import ALL, ConfusionMatrix, WeatherConfusion
from stfbench.taxonomy import IGNORE

C = 19

labels = st.integers(1, 400).flatmap(
    lambda n: st.tuples(
        arrays(np.uint8, n, elements=st.integers(0, C - 1)),  # predictions
        arrays(np.uint8, n, elements=st.sampled_from([*range(C), IGNORE])),  # ground truth
    )
)


def loop_iou(pred, target):
    """The definition, point by point, in plain Python: per-class (tp, fp, fn)."""
    tp, fp, fn = [0] * C, [0] * C, [0] * C
    for p, t in zip(pred.tolist(), target.tolist(), strict=True):
        if t == IGNORE:
            continue
        if p == t:
            tp[t] += 1
        else:
            fp[p] += 1
            fn[t] += 1
    return tp, fp, fn


@settings(max_examples=60, deadline=None)
@given(labels)
def test_matches_a_per_point_loop(data):
    pred, target = data
    cm = ConfusionMatrix().update(pred, target)
    tp, fp, fn = loop_iou(pred, target)
    assert cm.tp.tolist() == tp
    assert (cm.pred_count - cm.tp).tolist() == fp
    assert (cm.gt_count - cm.tp).tolist() == fn
    assert cm.total == int((target != IGNORE).sum())
    report = cm.score("semantickitti")
    expected = [tp[c] / (tp[c] + fp[c] + fn[c]) if tp[c] + fp[c] + fn[c] else 0.0 for c in range(C)]
    assert report.iou.tolist() == pytest.approx(expected)
    assert report.miou == pytest.approx(sum(expected) / C)
    if cm.total:
        assert report.accuracy == pytest.approx(sum(tp) / cm.total)
    else:
        assert np.isnan(report.accuracy)


@settings(max_examples=40, deadline=None)
@given(labels, st.integers(0, 400))
def test_merge_of_two_halves_equals_the_whole(data, cut):
    pred, target = data
    cut = min(cut, len(pred))
    whole = ConfusionMatrix().update(pred, target)
    halves = ConfusionMatrix().update(pred[:cut], target[:cut]) + ConfusionMatrix().update(pred[cut:], target[cut:])
    assert halves == whole
    assert ConfusionMatrix.from_list(whole.to_list()) == whole


def hand_built() -> ConfusionMatrix:
    """car: 3 of 4 right; bicycle: never in GT but predicted once; motorcycle: in neither; the rest perfect."""
    target = [0, 0, 0, 0] + [c for c in range(3, C) for _ in range(2)]
    pred = [0, 0, 0, 1] + [c for c in range(3, C) for _ in range(2)]
    return ConfusionMatrix().update(np.array(pred), np.array(target))


def test_the_three_protocols_differ_on_absent_classes():
    cm = hand_built()
    kitti, mmdet, pointdr = (cm.score(p) for p in ("semantickitti", "mmdet3d", "pointdr"))
    assert kitti.iou[:3].tolist() == [0.75, 0.0, 0.0] and kitti.averaged.all()
    assert kitti.miou == pytest.approx((0.75 + 16) / 19)
    # mmdet3d: motorcycle is 0/0 and left out; bicycle (absent, falsely predicted) scores 0 and stays in
    assert mmdet.iou[0] == 0.75 and mmdet.iou[1] == 0.0 and np.isnan(mmdet.iou[2])
    assert "motorcycle" not in mmdet.averaged_classes and "bicycle" in mmdet.averaged_classes
    assert mmdet.miou == pytest.approx((0.75 + 16) / 18)
    # PointDR overall: both absent classes score 1, even the falsely predicted bicycle
    assert pointdr.iou[:3].tolist() == [0.75, 1.0, 1.0]
    assert pointdr.miou == pytest.approx((0.75 + 18) / 19)
    # PointDR per weather: absent classes are dropped
    sub = cm.score("pointdr", subset=True)
    assert "bicycle" not in sub.averaged_classes and "motorcycle" not in sub.averaged_classes
    assert len(sub.averaged_classes) == 17 and sub.miou == pytest.approx((0.75 + 16) / 17)
    assert len({kitti.miou, mmdet.miou, pointdr.miou, sub.miou}) == 4
    assert kitti.accuracy == pytest.approx((3 + 32) / 36)


def test_report_is_json_ready():
    d = hand_built().score("mmdet3d").as_dict()
    assert d["iou"]["motorcycle"] is None and d["iou"]["car"] == 0.75
    assert d["protocol"] == "mmdet3d" and len(d["averaged_classes"]) == 18


def test_per_weather_breakdown_and_the_sum():
    wc = WeatherConfusion()
    wc.update(np.array([0, 0]), np.array([0, 0]), "snow")
    wc.update(np.array([8, 9, 9]), np.array([8, 8, 9]), "dense_fog")
    wc.update(np.array([8]), np.array([IGNORE]), "rain")
    wc.update(np.array([12]), np.array([12]), None)
    assert wc.tags == ("dense_fog", "rain", "snow", "clear")
    scores = wc.scores("pointdr")
    assert list(scores) == ["dense_fog", "rain", "snow", "clear", ALL]
    assert scores["snow"].averaged_classes == ("car",) and scores["snow"].miou == 1.0
    assert scores["dense_fog"].miou == pytest.approx((0.5 + 0.5) / 2)
    assert np.isnan(scores["rain"].miou)  # only ignored points: nothing to average
    assert wc.all == ConfusionMatrix.sum(wc.by_weather.values())
    assert wc.all.total == 6
    split = wc + wc
    assert split.all.total == 12 and WeatherConfusion.from_dict(split.to_dict()).all == split.all


def test_bad_input_is_a_clear_error():
    with pytest.raises(StfbenchError, match="3 predictions for 2 labels"):
        ConfusionMatrix().update(np.zeros(3, int), np.zeros(2, int))
    with pytest.raises(StfbenchError, match="predictions must be class ids 0..18"):
        ConfusionMatrix().update(np.array([19]), np.array([0]))
    with pytest.raises(StfbenchError, match="unknown IoU protocol 'miou'"):
        ConfusionMatrix().score("miou")
    with pytest.raises(StfbenchError, match="reserved"):
        WeatherConfusion().update(np.array([0]), np.array([0]), ALL)


def test_ignored_points_may_carry_any_prediction():
    cm = ConfusionMatrix().update(np.array([0, 200]), np.array([0, IGNORE]))
    assert cm.total == 1


def test_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    cm = ConfusionMatrix().update(torch.tensor([1, 2]), torch.tensor([1, 1]))
    assert cm.matrix[1, 1] == 1 and cm.matrix[1, 2] == 1


def test_iou_counts_are_true_positives_ground_truth_and_predictions_and_add_up_over_scans():
    """The bootstrap sums per-scan (tp, gt, pred) counts instead of whole matrices: the same IoU, exactly."""
    from stfbench.metrics import class_iou, iou_counts, mean_iou, mean_iou_of_counts

    m = np.zeros((19, 19), np.int64)
    m[0, 0], m[0, 1], m[1, 1], m[2, 0] = 5, 3, 4, 2  # matrix[ground truth, prediction]
    counts = iou_counts(m)
    assert counts[:, :3].tolist() == [[5, 4, 0], [8, 4, 2], [7, 7, 0]]  # tp; gt (row sums); pred (column sums)
    assert class_iou(m)[:3].tolist() == [5 / (8 + 7 - 5), 4 / (4 + 7 - 4), 0.0]
    rng = np.random.default_rng(0)
    scans = rng.integers(0, 50, (6, 19, 19)) * (rng.random((6, 19, 19)) < 0.2)
    assert np.array_equal(iou_counts(scans).sum(0), iou_counts(scans.sum(0)))
    assert mean_iou_of_counts(iou_counts(scans).sum(0), "pointdr", True) == mean_iou(scans.sum(0), "pointdr", True)


def test_the_mean_iou_the_tables_and_the_bootstrap_average_is_each_protocols_by_hand():
    """mean_iou (every table cell, every bootstrap draw) against numbers worked out by hand: class 0 IoU
    1/2, class 1 4/7, class 2 missed (gt 2, pred 0), class 3 only predicted, class 4 only in the ground
    truth, classes 5-18 absent from both."""
    from stfbench.metrics import mean_iou

    m = np.zeros((19, 19), np.int64)
    m[0, 0], m[0, 1], m[1, 1], m[2, 0], m[4, 3] = 5, 3, 4, 2, 1
    hits = 0.5 + 4 / 7
    expected = {
        ("semantickitti", False): hits / 19,  # every class, absent ones 0
        ("semantickitti", True): hits / 19,
        ("mmdet3d", False): hits / 5,  # classes with a union: 0-4
        ("mmdet3d", True): hits / 5,
        ("pointdr", False): (hits + 15) / 19,  # a class with no ground truth scores 1 (3 and 5-18)
        ("pointdr", True): hits / 4,  # ... or, in a weather's subset, is left out
    }
    for (protocol, subset), value in expected.items():
        assert float(mean_iou(m, protocol, subset)) == pytest.approx(value), (protocol, subset)
        assert ConfusionMatrix(19, m).score(protocol, subset).miou == pytest.approx(value)


def test_precision_is_over_the_points_predicted_a_class_and_recall_over_the_points_that_are_it():
    from stfbench.metrics import precision_recall

    m = np.zeros((19, 19), np.int64)
    m[0, 0], m[8, 0], m[0, 8], m[8, 8] = 6, 18, 2, 30  # car: 6 of 24 labelled car are car; 6 of 8 cars found
    precision, recall = precision_recall(np.stack([m, m]))  # a stack: per matrix
    assert precision[1, 0] == pytest.approx(6 / 24) and recall[1, 0] == pytest.approx(6 / 8)
    assert precision[0, 8] == pytest.approx(30 / 32) and recall[0, 8] == pytest.approx(30 / 48)
    assert np.isnan(precision[0, 1]) and np.isnan(recall[0, 1])  # bicycle: none there, none predicted
    m[1, 0] = 4  # four bicycles labelled car: bicycle's recall 0, its precision still undefined
    precision, recall = precision_recall(m)
    assert recall[1] == 0 and np.isnan(precision[1]) and precision[0] == pytest.approx(6 / 28)
