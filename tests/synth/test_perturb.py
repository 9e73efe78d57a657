"""applefit.synth.perturb: each mask perturbation moves an exact outline by what it says; colour degradations."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from applefit.errors import InputError
from applefit.synth import render_frame
from applefit.synth.perturb import (
    PERTURBATIONS,
    check_perturbation,
    degrade_colour,
    dilate,
    erode,
    jitter,
    jpeg,
    motion_blur,
    perturb_masks,
    proto_round_trip,
)

H, W = 480, 640
CENTER = (300.4, 200.7)


def _disc(radius_px: float, center: tuple[float, float] = CENTER) -> np.ndarray:
    """Pixels whose centre lies within radius_px of center (u, v)."""
    v, u = np.mgrid[0:H, 0:W]
    disc: np.ndarray = (u - center[0]) ** 2 + (v - center[1]) ** 2 <= radius_px**2
    return disc


def _enclosing_radius_px(mask: np.ndarray) -> float:
    pts = np.argwhere(mask)[:, ::-1].astype(np.float32)
    return float(cv2.minEnclosingCircle(pts)[1])


def _extent_px(mask: np.ndarray) -> np.ndarray:
    """How far the mask reaches left, up, right and down of CENTER, in whole pixels."""
    v, u = np.nonzero(mask)
    return np.array([CENTER[0] - u.min(), CENTER[1] - v.min(), u.max() - CENTER[0], v.max() - CENTER[1]])


def _sector_radii_px(mask: np.ndarray, sectors: int = 64) -> np.ndarray:
    """Outline radius of a star-shaped mask around CENTER per angular sector, from the sector's area."""
    v, u = np.mgrid[0:H, 0:W]
    angle = np.arctan2(v - CENTER[1], u - CENTER[0])
    sector = ((angle + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    area = np.bincount(sector[mask], minlength=sectors)
    radii: np.ndarray = np.sqrt(2.0 * area / (2 * np.pi / sectors))
    return radii


def _outline_distance_px(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from an outline pixel of either mask to the other mask (Hausdorff of the outlines)."""
    def outline(m: np.ndarray) -> np.ndarray:
        inner = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        edge: np.ndarray = m & ~inner
        return edge

    to_a = cv2.distanceTransform((~a).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    to_b = cv2.distanceTransform((~b).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return max(float(to_b[outline(a)].max()), float(to_a[outline(b)].max()))


@pytest.mark.parametrize("radius_px", [12.3, 25.7, 60.2])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_dilate_grows_the_enclosing_circle_by_n_pixels(radius_px, n):
    m = _disc(radius_px)
    grown = dilate(m, n)
    assert grown.dtype == bool
    assert grown.shape == m.shape
    assert (grown | m).sum() == grown.sum()  # a superset
    assert _enclosing_radius_px(grown) - _enclosing_radius_px(m) == pytest.approx(n, abs=0.3)
    assert _extent_px(grown) - _extent_px(m) == pytest.approx(np.full(4, n))


@pytest.mark.parametrize("radius_px", [12.3, 25.7, 60.2])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_erode_moves_the_outline_in_by_about_n_pixels(radius_px, n):
    m = _disc(radius_px)
    shrunk = erode(m, n)
    assert (shrunk & m).sum() == shrunk.sum()  # a subset
    # The 3x3 elliptic kernel is a cross: n iterations are a diamond of radius n, which moves
    # the outline exactly n px along rows and columns and about n / sqrt(2) along the
    # diagonals; the enclosing circle follows the diagonals (they stay farthest out), the
    # area the average (0.90 n: the diamond's mean width).
    assert _extent_px(m) - _extent_px(shrunk) == pytest.approx(np.full(4, n))
    shrink = _enclosing_radius_px(m) - _enclosing_radius_px(shrunk)
    assert n / np.sqrt(2) - 0.3 <= shrink <= n + 0.3
    mean_shift = (m.sum() - shrunk.sum()) / (2 * np.pi * radius_px)
    assert mean_shift == pytest.approx(0.9 * n, rel=0.1)


def test_dilate_and_erode_by_zero_and_of_an_empty_mask():
    m = _disc(20.0)
    assert np.array_equal(dilate(m, 0), m)
    assert np.array_equal(erode(m, 0), m)
    empty = np.zeros((H, W), bool)
    for out in (dilate(empty, 2), erode(empty, 2), jitter(empty, seed=1), proto_round_trip(empty)):
        assert out.shape == (H, W)
        assert not out.any()
    # A mask thinner than the erosion disappears, and stays empty.
    assert not erode(_disc(1.2), 3).any()
    with pytest.raises(InputError):
        dilate(m, -1)


def test_erode_keeps_a_mask_cut_by_the_image_border_on_the_border():
    m = _disc(30.0, center=(5.0, 200.0))
    assert m[:, 0].any()
    shrunk = erode(m, 2)
    # The image edge is no outline: the mask still reaches it, over nearly the same rows.
    assert shrunk[:, 0].sum() >= m[:, 0].sum() - 2 * 2 - 4


@pytest.mark.parametrize("radius_px", [20.4, 45.6])
def test_proto_round_trip_keeps_area_and_outline(radius_px):
    m = _disc(radius_px)
    p = proto_round_trip(m)
    assert p.sum() / m.sum() == pytest.approx(1.0, abs=0.04)
    assert _outline_distance_px(m, p) <= 2.0
    # A coarser grid loses more of the outline.
    coarse = proto_round_trip(m, stride_px=16.0)
    assert _outline_distance_px(m, coarse) > _outline_distance_px(m, p)


def test_jitter_is_deterministic_and_about_the_requested_rms():
    m = _disc(60.2)
    a, b = jitter(m, seed=7), jitter(m, seed=7)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, jitter(m, seed=8))
    base = _sector_radii_px(m)
    for rms in (1.0, 2.0):
        shifts = np.stack([_sector_radii_px(jitter(m, rms_px=rms, seed=s)) - base for s in range(12)])
        assert np.sqrt(np.mean(shifts**2)) == pytest.approx(rms, rel=0.25)
        assert abs(np.mean(shifts)) < 0.25 * rms  # no systematic growth or shrinkage
        # Smooth: neighbouring sectors (about 6 px of outline apart) move together, far ones do not.
        near = np.corrcoef(shifts[:, :-1].ravel(), shifts[:, 1:].ravel())[0, 1]
        far = np.corrcoef(shifts.ravel(), np.roll(shifts, 16, axis=1).ravel())[0, 1]
        assert near > 0.6
        assert abs(far) < 0.3
    assert np.array_equal(jitter(m, rms_px=0.0, seed=3), m)


def test_perturb_masks_on_a_rendered_frame():
    frame = render_frame(3)
    masks = frame.masks
    assert len(masks) > 0
    for name in PERTURBATIONS:
        out = perturb_masks(masks, name, seed=3)
        assert out.shape == masks.shape
        assert out.dtype == bool
        for m, o in zip(masks, out, strict=True):
            if not m.any():
                assert not o.any()
    grown, shrunk = perturb_masks(masks, "dilate2"), perturb_masks(masks, "erode1")
    assert np.all(grown.sum(axis=(1, 2)) >= masks.sum(axis=(1, 2)))
    assert np.all(shrunk.sum(axis=(1, 2)) <= masks.sum(axis=(1, 2)))
    # Each mask gets its own jitter, seeded by (seed, index): the same call, the same masks.
    assert np.array_equal(perturb_masks(masks, "jitter", seed=5), perturb_masks(masks, "jitter", seed=5))
    for bad in ("dilate", "blur1", "erode-1", "proto2"):
        with pytest.raises(InputError):
            check_perturbation(bad)


def _edges_image() -> np.ndarray:
    """A grey image with one vertical and one horizontal dark-to-bright edge."""
    img = np.full((64, 96, 3), 40, np.uint8)
    img[:, 48:] = 200  # vertical edge at column 48
    img[32:, :20] = 200  # horizontal edge at row 32, left of column 20
    return img


def test_motion_blur_smears_along_rows_only():
    img = _edges_image()
    out = motion_blur(img, 7)
    assert out.shape == img.shape
    assert out.dtype == np.uint8
    row = out[10, :, 0].astype(int)
    ramp = np.flatnonzero((row > 40) & (row < 200))
    # A 7-pixel box across a step leaves 6 pixels between the two levels, centred on the edge.
    assert len(ramp) == 6
    assert ramp.min() == 45
    assert ramp.max() == 50
    # Along a column nothing moves: the horizontal edge stays a step where the rows are uniform.
    col = out[:, 5, 0].astype(int)
    assert np.all(col[:32] == 40)
    assert np.all(col[32:] == 200)
    assert np.array_equal(motion_blur(img, 1), img)


def test_jpeg_round_trip_loses_more_at_lower_quality():
    rgb = render_frame(3).rgb
    err = {q: np.abs(jpeg(rgb, q).astype(int) - rgb.astype(int)).mean() for q in (95, 80, 50)}
    assert 0 < err[95] < err[80] < err[50] < 10
    assert jpeg(rgb, 80).shape == rgb.shape
    # Colour order is kept: a red patch stays red.
    red = np.zeros((32, 32, 3), np.uint8)
    red[..., 0] = 220
    r = jpeg(red, 90)
    assert r[..., 0].mean() > 200
    assert r[..., 2].mean() < 20


def test_degrade_colour_by_name():
    img = _edges_image()
    assert np.array_equal(degrade_colour(img, "blur5"), motion_blur(img, 5))
    assert np.array_equal(degrade_colour(img, "jpeg70"), jpeg(img, 70))
    for bad in ("blur", "jpeg", "jpeg0", "jpeg101", "blur0", "dilate1", "noise3"):
        with pytest.raises(InputError):
            degrade_colour(img, bad)
    with pytest.raises(InputError):
        motion_blur(img[..., 0], 3)
