"""The top-down keypoint model's crops: exact geometry on drawn images, and the model's interface."""

from __future__ import annotations

import numpy as np
import pytest

from applefit.detect import BUNDLED_KEYPOINTS, KeypointModel
from applefit.detect.keypoints import crop_inputs, crop_windows, to_crop, to_image
from applefit.errors import InputError
from tests.support import BUNDLED_MODELS

H, W = 480, 640


def _disc(u: float, v: float, r: float) -> np.ndarray:
    vv, uu = np.mgrid[:H, :W]
    return np.asarray((uu - u) ** 2 + (vv - v) ** 2 <= r * r)


@pytest.mark.parametrize(("u", "v", "r"), [(300.0, 200.0, 20.0), (300.0, 240.0, 90.0), (100.0, 400.0, 90.0),
                                          (630.0, 10.0, 30.0)])
def test_a_dot_lands_where_to_crop_says(u: float, v: float, r: float) -> None:
    """A 3x3 white dot at (u, v): its brightness centroid in the crop is to_crop's position (small and large
    apples, the larger shrunk more than 1.5 times per crop pixel; cut by the image border or corner)."""
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2] = 255
    mask = _disc(u, v, r)[None]
    windows = crop_windows(mask)
    whole = r <= u < W - r and r <= v < H - r  # not cut by the image border
    if whole:
        np.testing.assert_allclose(windows[0, 2], 1.5 * (2 * r + 1))  # margin x the mask box side
    crop = crop_inputs(rgb, mask, windows)
    assert crop.shape == (1, 4, 64, 64)
    assert crop.dtype == np.float32
    img = crop[0, 0]
    yy, xx = np.nonzero(img > 0)
    w = img[img > 0]
    expected = to_crop(np.array([[[u, v]]]), windows)[0, 0] * 64 - 0.5  # crop pixel-centre coordinates
    np.testing.assert_allclose([(xx * w).sum() / w.sum(), (yy * w).sum() / w.sum()], expected, atol=0.15)
    # The mask channel is the apple's disc: its centre is the crop's centre.
    m = crop[0, 3]
    yy, xx = np.nonzero(m > 0)
    centre = to_crop(np.array([[[u, v]]]), windows)[0, 0] * 64 - 0.5
    inside = m > 0.5
    assert inside.any()
    if whole:
        np.testing.assert_allclose([(xx * m[m > 0]).sum() / m.sum(), (yy * m[m > 0]).sum() / m.sum()], centre,
                                   atol=0.3)


def test_to_image_inverts_to_crop() -> None:
    rng = np.random.default_rng(0)
    windows = np.column_stack([rng.uniform(-50, 600, 5), rng.uniform(-50, 400, 5), rng.uniform(12, 300, 5)])
    uv = rng.uniform(0, 640, (5, 3, 2))
    np.testing.assert_allclose(to_image(to_crop(uv, windows), windows), uv)


@pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")
def test_the_keypoint_model_checks_its_input() -> None:
    model = KeypointModel(BUNDLED_KEYPOINTS, threads=1)
    assert (model.crop_px, model.margin) == (64, 1.5)
    rgb = np.zeros((H, W, 3), np.uint8)
    assert model.predict(rgb, np.zeros((0, H, W), bool)).shape == (0, 3, 3)
    with pytest.raises(InputError, match="masks must be"):
        model.predict(rgb, np.zeros((1, H, W - 1), bool))
    out = model.predict(rgb, _disc(320, 240, 40)[None])
    assert out.shape == (1, 3, 3)
    assert np.all((out[..., 2] >= 0) & (out[..., 2] <= 1))  # visibility probabilities


@pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")
def test_the_flip_test_averages_the_crop_and_its_mirror_image() -> None:
    """With ``flip`` the keypoints are the mean of the crop's and its mirror's readings (base points swapped), so a
    mirrored apple gets exactly the mirrored keypoints."""
    from applefit.synth import render_frame

    frame = render_frame(200_000)
    flip, plain = KeypointModel(BUNDLED_KEYPOINTS, threads=1, flip=True), KeypointModel(BUNDLED_KEYPOINTS, threads=1)
    assert flip.flip
    assert not plain.flip
    crops, windows = flip.cut(frame.rgb, frame.masks)
    assert len(crops) >= 2
    mirrored = np.ascontiguousarray(crops[..., ::-1])
    once, twice = plain.keypoints(crops, windows), plain.keypoints(mirrored, windows)
    # The mirror's reading mapped back: x about the window's centre, base_left <-> base_right.
    back = twice[:, [0, 2, 1]].copy()
    back[..., 0] = 2 * windows[:, None, 0] + windows[:, None, 2] - 1.0 - back[..., 0]
    both = flip.keypoints(crops, windows)
    np.testing.assert_allclose(both, 0.5 * (once + back), atol=1e-4)
    assert np.abs(once[..., :2] - back[..., :2]).max() > 0.05  # the two readings differ: the average is not trivial
    mirrored_both = flip.keypoints(mirrored, windows)[:, [0, 2, 1]]
    mirrored_both[..., 0] = 2 * windows[:, None, 0] + windows[:, None, 2] - 1.0 - mirrored_both[..., 0]
    np.testing.assert_allclose(mirrored_both, both, atol=1e-4)
