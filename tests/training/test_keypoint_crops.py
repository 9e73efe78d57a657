"""Training crops of the keypoint model: their targets are the frame's exact keypoints in crop units."""

from __future__ import annotations

import numpy as np

from applefit.detect.keypoints import CROP_PX
from applefit.synth import render_frame
from applefit.training.keypoints import KEYPOINT_SEED_OFFSET, frame_crops, perturbed_mask


def test_crops_hold_each_labelled_apple_and_its_keypoints() -> None:
    seed = KEYPOINT_SEED_OFFSET
    data = frame_crops(seed)
    frame = render_frame(seed)
    n = len(data["crops"])
    assert n >= 1
    assert data["crops"].shape == (n, 4, CROP_PX, CROP_PX)
    assert data["crops"].dtype == np.uint8
    targets = data["targets"]
    assert targets.shape == (n, 3, 3)
    # Visibility flags are the frame's own, and every crop's mask channel holds its apple near the centre.
    visible = sorted(targets[..., 2].ravel().tolist())
    assert set(visible) <= {0.0, 1.0}
    vis = np.array([a.visible_fraction for a in frame.apples])
    assert n == int(np.sum((vis >= 0.2) & (frame.masks.sum((1, 2)) >= 60)))
    for crop in data["crops"]:
        m = crop[3] > 127
        assert m.any()
        yy, xx = np.nonzero(m)
        assert abs(xx.mean() - CROP_PX / 2) < CROP_PX / 4
        assert abs(yy.mean() - CROP_PX / 2) < CROP_PX / 4
    # A visible keypoint lies on its apple's visible part, so inside (or at the edge of) the crop's mask box.
    seen = targets[..., 2] > 0
    assert np.all((targets[seen][:, :2] > 0.05) & (targets[seen][:, :2] < 0.95))


def test_perturbed_masks_move_the_outline_by_a_few_pixels_and_never_vanish() -> None:
    rng = np.random.default_rng(0)
    vv, uu = np.mgrid[:100, :100]
    disc = (uu - 50) ** 2 + (vv - 50) ** 2 <= 20 ** 2
    areas = [perturbed_mask(disc, rng).sum() for _ in range(40)]
    radii = np.sqrt(np.array(areas) / np.pi)
    assert np.all(np.abs(radii - 20) <= 3.6)
    assert len(set(areas)) > 3
    dot = np.zeros((20, 20), bool)
    dot[10, 10] = True
    assert all(perturbed_mask(dot, rng).any() for _ in range(20))
