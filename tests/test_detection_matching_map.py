"""Matching, sampling and mAP of course_lib.detection on hand-built cases with known answers."""

import numpy as np
import pytest
import torch

from course_lib.detection import (Matcher, average_precision, balanced_sample,
                                  mean_average_precision)


def test_matcher_thresholds_and_low_quality_matches():
    iou = torch.tensor([[0.9, 0.5, 0.1, 0.0],    # ground truth 0
                        [0.0, 0.65, 0.2, 0.25]])  # ground truth 1: best reference is 1
    plain = Matcher(0.7, 0.3)(iou)
    assert plain.tolist() == [0, Matcher.BETWEEN_THRESHOLDS, Matcher.BELOW_LOW_THRESHOLD,
                              Matcher.BELOW_LOW_THRESHOLD]
    low_quality = Matcher(0.7, 0.3, allow_low_quality_matches=True)(iou)
    assert low_quality.tolist() == [0, 1, -1, -1]  # reference 1 is ground truth 1's best


def test_matcher_low_quality_keeps_every_tied_best_reference():
    iou = torch.tensor([[0.4, 0.4, 0.1]])
    assert Matcher(0.7, 0.3, True)(iou).tolist() == [0, 0, -1]


def test_matcher_without_objects_marks_everything_background():
    assert Matcher(0.5, 0.5)(torch.zeros(0, 3)).tolist() == [-1, -1, -1]


def test_balanced_sample_respects_the_quota_and_ignores_minus_one():
    labels = torch.tensor([1] * 10 + [0] * 100 + [-1] * 50)
    generator = torch.Generator().manual_seed(0)
    positive, negative = balanced_sample(labels, 32, 0.25, generator)
    assert positive.sum() == 8 and negative.sum() == 24
    assert (labels[positive] >= 1).all() and (labels[negative] == 0).all()
    few = torch.tensor([1, 1, 0, 0, 0, -1])
    positive, negative = balanced_sample(few, 64, 0.5)
    assert positive.sum() == 2 and negative.sum() == 3  # fewer than asked: take all


def _image(boxes, labels, scores=None):
    item = {"boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            "labels": torch.tensor(labels, dtype=torch.int64)}
    if scores is not None:
        item["scores"] = torch.tensor(scores, dtype=torch.float32)
    return item


A, B, C = [0, 0, 10, 10], [20, 20, 40, 30], [50, 0, 60, 30]


def test_perfect_detections_give_map_one():
    targets = [_image([A, B], [1, 2]), _image([C], [1])]
    detections = [_image([A, B], [1, 2], [0.9, 0.8]), _image([C], [1], [0.7])]
    for method in ("all_points", "11_point"):
        result = mean_average_precision(detections, targets, method=method)
        assert result["map"] == pytest.approx(1.0) and result["ap"] == {1: 1.0, 2: 1.0}


def test_a_missed_object_halves_the_class_ap():
    targets = [_image([A, C], [1, 1])]
    detections = [_image([A], [1], [0.9])]
    result = mean_average_precision(detections, targets)
    assert result["ap"][1] == pytest.approx(0.5)  # precision 1 up to recall 1/2, then nothing
    eleven = mean_average_precision(detections, targets, method="11_point")
    assert eleven["ap"][1] == pytest.approx(6 / 11)  # thresholds 0, 0.1, ..., 0.5


def test_a_duplicate_detection_counts_as_false_positive():
    targets = [_image([A, B], [1, 1])]
    shifted = [0.5, 0, 10.5, 10]  # IoU 0.9 with A
    detections = [_image([A, shifted, B], [1, 1, 1], [0.9, 0.8, 0.7])]
    result = mean_average_precision(detections, targets)
    recall, precision = result["curves"][1]
    np.testing.assert_allclose(recall, [0.5, 0.5, 1.0])
    np.testing.assert_allclose(precision, [1.0, 0.5, 2 / 3])
    assert result["ap"][1] == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)
    eleven = mean_average_precision(detections, targets, method="11_point")
    assert eleven["ap"][1] == pytest.approx((6 * 1.0 + 5 * 2 / 3) / 11)


def test_wrong_class_or_poor_overlap_is_a_false_positive():
    targets = [_image([A], [1])]
    wrong_class = mean_average_precision([_image([A], [2], [0.9])], targets, num_classes=2)
    assert wrong_class["ap"][1] == 0.0 and np.isnan(wrong_class["ap"][2])
    assert wrong_class["map"] == 0.0  # class 2 has no ground truth: left out of the mean
    poor = mean_average_precision([_image([[5, 0, 15, 10]], [1], [0.9])], targets)  # IoU 1/3
    assert poor["ap"][1] == 0.0
    at_threshold = mean_average_precision([_image([[0, 0, 10, 20]], [1], [0.9])], targets)
    assert at_threshold["ap"][1] == 1.0  # IoU exactly 0.5 counts (VOC: IoU >= threshold)


def test_all_point_ap_is_the_area_under_the_monotone_envelope():
    recall = np.array([0.2, 0.4, 0.4, 0.6, 0.8])
    precision = np.array([1.0, 0.5, 0.67, 0.75, 0.4])
    # envelope: 1.0 on (0, 0.2], 0.75 on (0.2, 0.6], 0.4 on (0.6, 0.8], 0 beyond
    assert average_precision(recall, precision) == pytest.approx(0.2 + 0.75 * 0.4 + 0.4 * 0.2)


def test_map_rejects_mismatched_lists():
    with pytest.raises(ValueError, match="one of each per image"):
        mean_average_precision([], [_image([A], [1])])


def test_object_outcomes_mark_found_and_missed_objects():
    from course_lib.detection import object_outcomes

    targets = [_image([A, [8, 0, 18, 10]], [1, 2]), _image([B], [1])]
    detections = [_image([A, [8, 0, 18, 10]], [1, 1], [0.9, 0.8]),  # second: wrong class
                  _image([B], [1], [0.3])]                           # below the score threshold
    outcome = object_outcomes(detections, targets, score_threshold=0.5)
    assert outcome["found"].tolist() == [True, False, False]
    assert outcome["image"].tolist() == [0, 0, 1]
    np.testing.assert_allclose(outcome["size"], [10, 10, np.sqrt(200)])
    np.testing.assert_allclose(outcome["neighbour_iou"], [20 / 180, 20 / 180, 0])


def test_coco_matching_takes_the_best_free_object_where_voc_counts_a_false_positive():
    """Two overlapping objects (IoU 6/14). Where a second detection overlaps the second object
    most, both rules count it true; where it overlaps the first object (taken already) most and
    the second one enough, VOC counts it false and COCO true."""
    from course_lib.detection import coco_average_precision
    from course_lib.detection.evaluation import precision_recall
    first, second = [0, 0, 10, 10], [4, 0, 14, 10]           # IoU of the objects: 6/14
    targets = [_image([first, second], [1, 1])]
    detections = [_image([first, [3, 0, 13, 10]], [1, 1], [0.9, 0.8])]  # IoU 7/13 and 9/11
    voc, _, _ = precision_recall(detections, targets, 1, 0.5, matching="voc")
    coco, _, _ = precision_recall(detections, targets, 1, 0.5, matching="coco")
    # its best overlap is the second object (9/11) in both rules here: both count it true
    assert voc.tolist() == coco.tolist() == [1.0, 1.0]
    detections = [_image([first, [1, 0, 11, 10]], [1, 1], [0.9, 0.8])]  # 9/11 first (taken), 7/13 second
    voc, _, _ = precision_recall(detections, targets, 1, 0.5, matching="voc")
    coco, _, _ = precision_recall(detections, targets, 1, 0.5, matching="coco")
    assert voc.tolist() == [1.0, 0.5]      # VOC: the best object is taken -> false positive
    assert coco.tolist() == [1.0, 1.0]     # COCO: the second object (IoU 7/13 >= 0.5) is free
    with pytest.raises(ValueError, match="matching"):
        precision_recall(detections, targets, 1, matching="lvis")
    # AP@[.5:.95] of a perfect detector is 1; of boxes off by a known IoU it counts the
    # thresholds they pass: IoU 0.8 passes 0.50 ... 0.80, 7 of the 10 thresholds
    assert coco_average_precision([_image([A], [1], [0.9])], [_image([A], [1])]) == pytest.approx(1.0)
    off = [0, 0, 10, 8]                                        # IoU with A: 80 / 100
    assert coco_average_precision([_image([off], [1], [0.9])], [_image([A], [1])]) == pytest.approx(0.7)


def test_101_point_ap_is_the_mean_of_the_monotone_precision_at_each_recall():
    recall, precision = np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3])
    # p(r) = 1 for r <= 0.5 (51 of the 101 recalls), 2/3 above (50 recalls)
    expected = (51 * 1.0 + 50 * 2 / 3) / 101
    assert average_precision(recall, precision, "101_point") == pytest.approx(expected)
