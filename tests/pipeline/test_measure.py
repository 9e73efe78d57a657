"""Measure helpers: truth matching by mask IoU, duplicate-detection suppression, ground-truth mode."""

from __future__ import annotations

import numpy as np
import pytest

from applefit.camera import D435_640x480
from applefit.errors import InputError
from applefit.pipeline import GroundTruthMeasure, RGBDFrame, duplicate_masks, match_truth


def disc(u, v, r, shape=(100, 120)):
    vv, uu = np.mgrid[0:shape[0], 0:shape[1]]
    return (uu - u) ** 2 + (vv - v) ** 2 <= r * r


def test_duplicates_are_dropped_but_neighbours_kept():
    a, b = disc(30, 50, 12), disc(80, 50, 12)
    dup = disc(31, 50, 10)  # inside a: the same apple detected twice
    keep = duplicate_masks(np.stack([a, dup, b]), np.array([0.9, 0.8, 0.7]))
    assert keep.tolist() == [True, False, True]
    # The higher score wins whichever order the masks come in.
    keep = duplicate_masks(np.stack([dup, a]), np.array([0.95, 0.6]))
    assert keep.tolist() == [True, False]
    # Touching apples (a few shared edge pixels) are both kept.
    c = disc(53, 50, 12)
    assert duplicate_masks(np.stack([a, c]), np.array([0.9, 0.8])).all()


def test_a_mask_drawn_over_an_apple_and_the_one_behind_it_does_not_swallow_the_hidden_apple():
    # Apple B at 0.5 m hides part of apple A at 0.75 m; the detector's mask of B runs over A's visible part.
    hidden = disc(70, 50, 10)
    front = disc(40, 50, 25) | hidden
    depth = np.zeros(front.shape, np.float32)
    depth[front] = 0.5
    depth[hidden] = 0.75
    masks, scores = np.stack([front, hidden]), np.array([0.9, 0.6])
    assert duplicate_masks(masks, scores).tolist() == [True, False]  # without depth: one apple
    assert duplicate_masks(masks, scores, depth_m=depth).tolist() == [True, True]
    # Depth that agrees (one apple's surface within an apple's radius): a duplicate still.
    depth[hidden] = 0.53
    assert duplicate_masks(masks, scores, depth_m=depth).tolist() == [True, False]
    # A rest that lies behind is background leaked into the larger mask; a small rest in front, a leaf's edge.
    apple = disc(50, 50, 15)
    for z_rest, rest in ((1.5, disc(50, 50, 30)), (0.3, disc(50, 50, 17))):
        depth = np.where(rest, z_rest, 0.0).astype(np.float32)
        depth[apple] = 0.7
        assert duplicate_masks(np.stack([rest, apple]), scores, depth_m=depth).tolist() == [True, False], z_rest


def test_match_truth_pairs_by_overlap():
    truth = np.stack([disc(30, 50, 12), disc(80, 50, 12)])
    found = np.stack([disc(81, 51, 11), disc(10, 10, 4), disc(29, 50, 12)])
    assert match_truth(found, truth) == [1, None, 0]


def test_ground_truth_mode_needs_ground_truth():
    frame = RGBDFrame(rgb=np.zeros((48, 64, 3), np.uint8), depth=np.zeros((48, 64), np.uint16),
                      intrinsics=D435_640x480.scaled(64, 48))
    with pytest.raises(InputError, match="ground truth"):
        GroundTruthMeasure().measure(frame)


def test_ground_truth_mode_on_a_frame_without_apples_measures_nothing():
    # A tree-row bag passes stretches of bare trunk: the truth of such a frame holds no apple.
    from applefit.bag.groundtruth import GroundTruthFrame

    frame = RGBDFrame(rgb=np.zeros((48, 64, 3), np.uint8), depth=np.full((48, 64), 900, np.uint16),
                      intrinsics=D435_640x480.scaled(64, 48),
                      ground_truth=GroundTruthFrame(stamp_ns=0, width=64, height=48, apples=[]))
    m = GroundTruthMeasure().measure(frame)
    assert len(m.masks) == 0
    assert m.apples == []
    assert m.truth == []
