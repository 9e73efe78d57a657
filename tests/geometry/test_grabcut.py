"""GrabCut re-segmentation of a detector's mask against exact truth: an anti-aliased sphere photo."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from applefit.camera import D435_640x480 as K
from applefit.geometry.grabcut import grabcut_mask
from applefit.geometry.outline import mask_boundary
from applefit.synth.analytic import sphere_photo

CENTER = np.array([0.031, -0.017, 0.6])
RADIUS = 0.04


def _true_circle_px() -> tuple[np.ndarray, float]:
    d = float(np.linalg.norm(CENTER))
    u, v = K.project(CENTER)
    return np.array([u, v]), K.fx * math.tan(math.asin(RADIUS / d))


@pytest.mark.parametrize(("change", "pixels"), [("dilate", 2), ("erode", 2), ("dilate", 3)])
def test_grabcut_recovers_the_outline_of_a_dilated_or_eroded_mask(change: str, pixels: int) -> None:
    rgb, _, visible, _ = sphere_photo(K, CENTER, RADIUS)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    op = cv2.dilate if change == "dilate" else cv2.erode
    wrong = op(visible.astype(np.uint8), kernel) > 0
    cut = grabcut_mask(wrong, rgb, band_px=3)
    c, r = _true_circle_px()

    def outline_error(m: np.ndarray) -> float:
        points, _, _ = mask_boundary(m)
        return float(np.abs(np.linalg.norm(points - c, axis=1) - r).mean())

    # The detector-like mask is off by about its change; the cut lies on the colour edge (the
    # exact pixel mask itself is 0.27 px off the circle).
    assert outline_error(wrong) > pixels - 0.6
    assert outline_error(cut) < 0.75
    assert outline_error(cut) < 0.5 * outline_error(wrong)
    assert abs(int(cut.sum()) - int(visible.sum())) < 0.04 * visible.sum()


def test_grabcut_cuts_the_same_mask_the_same_way_every_time() -> None:
    """Its colour models start from a random generator: the same input must still give the same cut."""
    rgb, _, visible, _ = sphere_photo(K, CENTER, RADIUS)
    # Sensor-like noise, so the k-means start of the colour models matters.
    noisy = np.clip(rgb + np.random.default_rng(1).normal(0.0, 25.0, rgb.shape), 0, 255).astype(np.uint8)
    wide = cv2.dilate(visible.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    first = grabcut_mask(wide, noisy, band_px=3)
    for _ in range(5):
        assert np.array_equal(grabcut_mask(wide, noisy, band_px=3), first)


def test_grabcut_leaves_a_mask_it_cannot_cut() -> None:
    rgb = np.full((40, 40, 3), 128, np.uint8)
    whole = np.ones((40, 40), bool)  # no surroundings in the window
    assert grabcut_mask(whole, rgb) is whole
    empty = np.zeros((40, 40), bool)
    assert grabcut_mask(empty, rgb) is empty
    mask = np.zeros((40, 40), bool)
    mask[10:30, 10:30] = True
    assert grabcut_mask(mask, rgb, band_px=0) is mask
