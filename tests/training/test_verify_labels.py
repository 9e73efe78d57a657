"""The verifier's training labels: which detections count as one apple, as not one, or are left out."""

from __future__ import annotations

import numpy as np

from applefit.detect import mask_boxes
from applefit.training.verify import detection_labels, detection_overlaps

H, W = 200, 300


def _disc(u: float, v: float, r: float) -> np.ndarray:
    vv, uu = np.mgrid[:H, :W]
    return np.asarray((uu - u) ** 2 + (vv - v) ** 2 <= r * r)


def test_labels_follow_how_much_of_a_mask_lies_on_which_apple() -> None:
    left, right = _disc(100, 100, 30), _disc(160, 100, 30)  # two touching apples
    truth = np.stack([left, right])
    masks = np.stack([
        _disc(100, 100, 28),                        # inside the left apple: one apple
        left | right,                               # over both: not one apple (a cluster mask)
        _disc(250, 40, 20),                         # on neither: not an apple (a leaf)
        _disc(100, 100, 30) | _disc(100, 166, 34),  # under half on the left apple, the rest on nothing: left out
    ])
    np.testing.assert_array_equal(detection_labels(truth, masks, mask_boxes(masks)), [1, 0, 0, -1])
    o = detection_overlaps(truth, masks, mask_boxes(masks))
    np.testing.assert_allclose(o["first"][0], 1.0)
    np.testing.assert_allclose(o["second"][1], 0.5, atol=0.02)
    assert o["any"][2] == 0.0
    assert o["box_iou"][0] > 0.8


def test_a_frame_without_apples_labels_every_detection_not_an_apple() -> None:
    masks = np.stack([_disc(50, 50, 10), _disc(200, 100, 25)])
    labels = detection_labels(np.zeros((0, H, W), bool), masks, mask_boxes(masks))
    np.testing.assert_array_equal(labels, [0, 0])
    assert detection_labels(np.zeros((0, H, W), bool), np.zeros((0, H, W), bool), np.zeros((0, 4))).shape == (0,)
