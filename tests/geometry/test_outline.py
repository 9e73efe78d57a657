"""Outline refinement and labelling against exact truth: an anti-aliased sphere, its circle known exactly."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import applefit.geometry.outline as outline_module
from applefit.camera import D435_640x480 as K
from applefit.geometry.circle2d import CircleModel, circle_from_3_points, fit_circle
from applefit.geometry.outline import blob_runs, edge_scatter, mask_boundary, refine_outline, smooth_outline
from applefit.geometry.ransac import ransac
from applefit.synth.analytic import hand_drawn_mask, sphere_photo

CENTER = np.array([0.031, -0.017, 0.6])
RADIUS = 0.04
KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


def _true_circle_px() -> tuple[np.ndarray, float]:
    """The sphere's silhouette in the image: centre and radius in pixels (near the axis it is a circle)."""
    d = float(np.linalg.norm(CENTER))
    u, v = K.project(CENTER)
    # Cone half-angle asin(R / D), imaged at the focal length (off-axis the ellipse differs by < 0.05 px here).
    return np.array([u, v]), K.fx * math.tan(math.asin(RADIUS / d))


def _distance_to_truth(points: np.ndarray) -> np.ndarray:
    c, r = _true_circle_px()
    dist: np.ndarray = np.abs(np.linalg.norm(points - c, axis=1) - r)
    return dist


@pytest.fixture(scope="module")
def photo() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return sphere_photo(K, CENTER, RADIUS)


def _crop(mask: np.ndarray, pad: int = 14) -> tuple[slice, slice, tuple[int, int]]:
    ys, xs = np.nonzero(mask)
    y0, x0 = ys.min() - pad, xs.min() - pad
    return slice(y0, ys.max() + pad + 1), slice(x0, xs.max() + pad + 1), (int(x0), int(y0))


@pytest.mark.parametrize(("change", "pixels"), [("dilate", 2), ("erode", 2), ("dilate", 3), ("erode", 1)])
def test_refinement_recovers_the_outline_of_a_dilated_or_eroded_mask(photo, change: str, pixels: int) -> None:
    rgb, depth, visible, _ = photo
    op = cv2.dilate if change == "dilate" else cv2.erode
    mask = op(visible.astype(np.uint8), KERNEL, iterations=pixels) > 0
    rows, cols, origin = _crop(mask)
    before, _, _ = mask_boundary(mask[rows, cols])
    before_px = _distance_to_truth(before + np.array(origin)).mean()
    out = refine_outline(mask[rows, cols], rgb=rgb[rows, cols], depth_m=depth[rows, cols], origin_px=origin,
                         mask_sigma_px=3.0)
    after_px = _distance_to_truth(out.points_px).mean()
    assert before_px > 0.6 * pixels  # the perturbed outline really is off
    assert after_px < 0.5, f"{change} {pixels}: {before_px:.2f} px -> {after_px:.2f} px"
    assert out.edge_support > 0.9
    assert np.sign(out.mean_shift_px) == (-1 if change == "dilate" else 1)


@pytest.mark.parametrize("change", ["dilate", "erode"])
def test_a_low_contrast_apple_is_refined_too(change: str) -> None:
    """A yellow-green apple on a green background in a noisy image: Fisher's d' between 1 and 2."""
    rgb, _, visible, _ = sphere_photo(K, CENTER, RADIUS, apple_rgb=(120, 105, 60), background_rgb=(95, 110, 70))
    rgb = np.clip(rgb + np.random.default_rng(0).normal(0.0, 16.0, rgb.shape), 0, 255).astype(np.uint8)
    op = cv2.dilate if change == "dilate" else cv2.erode
    mask = op(visible.astype(np.uint8), KERNEL, iterations=2) > 0
    rows, cols, origin = _crop(mask)
    out = refine_outline(mask[rows, cols], rgb=rgb[rows, cols], origin_px=origin, mask_sigma_px=3.0)
    assert out.refined
    assert _distance_to_truth(out.points_px).mean() < 0.5
    # The colour models overlap: a stricter separation leaves the 2 px error in place.
    strict = refine_outline(mask[rows, cols], rgb=rgb[rows, cols], origin_px=origin, mask_sigma_px=3.0,
                            min_separation=2.0)
    assert not strict.refined
    assert _distance_to_truth(strict.points_px).mean() > 1.5


def test_a_mask_as_precise_as_the_colour_edge_is_left_as_it_is(photo) -> None:
    rgb, depth, visible, _ = photo
    rows, cols, origin = _crop(visible)
    out = refine_outline(visible[rows, cols], rgb=rgb[rows, cols], depth_m=depth[rows, cols], origin_px=origin,
                         mask_sigma_px=0.5)
    points, _, _ = mask_boundary(visible[rows, cols])
    assert not out.refined
    assert np.array_equal(out.points_px, points + np.array(origin))
    assert _distance_to_truth(out.points_px).mean() < 0.5  # the exact mask's own boundary is right


def test_a_detectors_mask_keeps_the_apple_seen_through_a_gap_but_not_its_specks() -> None:
    """A branch across an apple leaves a small cap (about 13 % of the rest) below it; a speck sits beside it."""
    v, u = np.mgrid[0:120, 0:140].astype(float)
    disc = np.hypot(u - 60.0, v - 60.0) <= 40.0
    mask = disc & ~((v >= 78.0) & (v < 88.0))  # the branch: rows 78-87; the cap below is 12 rows high
    mask[55:59, 120:124] = True  # a speck of 16 pixels, 2 % of the largest blob
    labels = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)[2][1:, cv2.CC_STAT_AREA]
    assert 0.1 < np.sort(labels)[1] / labels.max() < 0.2  # the old rule (20 % of the largest) dropped the cap
    out = refine_outline(mask, mask_sigma_px=3.0)
    assert len(np.unique(out.blob)) == 2
    assert out.points_px[:, 1].max() > 99.0  # the cap's bottom edge is part of the outline
    assert out.points_px[:, 0].max() < 101.0  # the speck is not
    exact = refine_outline(mask, mask_sigma_px=0.5)  # an exact mask keeps every piece
    assert len(np.unique(exact.blob)) == 3


def _bumpy_disc(center: np.ndarray, radius_px: float, *, amplitude_px: float, period_px: float,
                size: int = 120) -> np.ndarray:
    """A disc whose edge wobbles by +-amplitude_px with period_px along it, as a prototype grid leaves it."""
    v, u = np.mgrid[0:size, 0:size].astype(float)
    theta = np.arctan2(v - center[1], u - center[0])
    waves = round(2.0 * math.pi * radius_px / period_px)
    edge = radius_px + amplitude_px * np.sin(waves * theta)
    out: np.ndarray = np.hypot(u - center[0], v - center[1]) <= edge
    return out


def test_smoothing_takes_the_bumps_out_of_the_extremes_the_sizing_reads() -> None:
    c, r = np.array([60.3, 59.6]), 30.0
    mask = _bumpy_disc(c, r, amplitude_px=1.2, period_px=6.0)
    # No colour image: the bumps are all the outline has (the colour refinement would remove them itself).
    rough = refine_outline(mask, mask_sigma_px=3.0, smooth_px=0)
    smooth = refine_outline(mask, mask_sigma_px=3.0, smooth_px=13)
    (_, _), r_rough = cv2.minEnclosingCircle(rough.points_px.astype(np.float32))
    (_, _), r_smooth = cv2.minEnclosingCircle(smooth.points_px.astype(np.float32))
    assert r_rough - r > 1.0  # the bumps' crests set the enclosing circle
    # Within the half pixel that a pixel mask's own boundary points carry (a disc without bumps: 0.5 px).
    assert abs(r_smooth - r) < 0.5
    # On average the outline stays where it was: smoothing moves the crests and troughs, not the outline.
    mean_rough = np.linalg.norm(rough.points_px - c, axis=1).mean()
    assert np.linalg.norm(smooth.points_px - c, axis=1).mean() == pytest.approx(mean_rough, abs=0.1)


def test_smoothing_keeps_a_circle_and_leaves_short_curves() -> None:
    t = np.linspace(0.0, 2.0 * math.pi, 150, endpoint=False)
    circle = np.column_stack([40 + 24 * np.cos(t), 30 + 24 * np.sin(t)])
    speck = np.array([[5.0, 5.0], [6.0, 5.0], [6.0, 6.0], [5.0, 6.0]])
    points = np.concatenate([circle, speck])
    blob = np.concatenate([np.zeros(150, np.int64), np.ones(4, np.int64)])
    out = smooth_outline(points, blob, window=13)
    assert np.linalg.norm(out[:150] - [40, 30], axis=1) == pytest.approx(24.0, abs=0.01)
    assert np.array_equal(out[150:], speck)


def test_an_occluding_leaf_edge_is_not_the_silhouette() -> None:
    _, v0 = K.project(CENTER)
    rgb, depth, visible, _ = sphere_photo(K, CENTER, RADIUS, occluder_below_v=float(v0) + 3.3)
    rows, cols, origin = _crop(visible)
    out = refine_outline(visible[rows, cols], rgb=rgb[rows, cols], depth_m=depth[rows, cols], origin_px=origin,
                         image_shape=visible.shape, mask_sigma_px=3.0)
    c, r = _true_circle_px()
    on_arc = np.abs(np.linalg.norm(out.points_px - c, axis=1) - r) < 1.5
    # The leaf's straight edge runs through the disc, well inside the circle.
    on_leaf = out.points_px[:, 1] > v0 + 1.0
    on_leaf &= np.linalg.norm(out.points_px - c, axis=1) < r - 3.0
    assert on_arc.sum() > 50
    assert on_leaf.sum() > 20
    assert out.silhouette[on_arc].mean() > 0.95
    assert not out.silhouette[on_leaf].any()
    assert out.silhouette_share < 0.75


def test_circle_model_finds_the_arc_among_occlusion_points() -> None:
    rng = np.random.default_rng(3)
    t = rng.uniform(0.0, 1.2 * math.pi, 120)
    arc = np.column_stack([40 + 25 * np.cos(t), 30 + 25 * np.sin(t)]) + rng.normal(0, 0.2, (120, 2))
    chord = np.column_stack([np.linspace(15, 65, 60), np.full(60, 30.0)])  # an occluder's edge
    fit = fit_circle(arc)
    assert fit is not None
    assert fit == pytest.approx([40, 30, 25], abs=0.15)
    found = ransac(np.concatenate([arc, chord]), CircleModel(radius_min=10, radius_max=60), residual_threshold=1.0,
                   score_points=None, rng=0)
    assert found.params is not None
    assert found.params == pytest.approx([40, 30, 25], abs=0.2)
    assert found.inliers[:120].mean() > 0.95
    assert found.inliers[120:].mean() < 0.1
    params, valid = circle_from_3_points(np.array([[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]]))
    assert not valid[0]  # collinear: no circle
    assert params.shape == (1, 3)


def test_three_point_circles_are_exact_and_repeated_points_give_none() -> None:
    rng = np.random.default_rng(5)
    centre, radius = np.array([31.5, -12.25]), 17.0
    angles = rng.uniform(0.0, 2.0 * math.pi, (50, 3))
    triples = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    params, valid = circle_from_3_points(triples)
    assert valid.all()
    np.testing.assert_allclose(params, np.tile([31.5, -12.25, 17.0], (50, 1)), atol=1e-9)
    repeated = np.array([[[1.0, 2.0], [1.0, 2.0], [5.0, 0.0]], [[1.0, 2.0], [5.0, 0.0], [1.0, 2.0]]])
    assert not circle_from_3_points(repeated)[1].any()
    # Residuals: the distance from the circle, for one model and for a batch alike.
    model = CircleModel()
    points = np.array([[31.5, -12.25], [48.5, -12.25], [31.5, 10.0]])
    np.testing.assert_allclose(model.residuals(params[0], points), [17.0, 0.0, 5.25], atol=1e-9)
    np.testing.assert_allclose(model.residuals_batch(params[:2], points), [[17.0, 0.0, 5.25]] * 2, atol=1e-9)


def test_blob_runs_and_the_median_helper() -> None:
    assert blob_runs(np.array([0, 0, 0, 1, 1, 2], dtype=np.int64)) == [slice(0, 3), slice(3, 5), slice(5, 6)]
    assert blob_runs(np.zeros(0, dtype=np.int64)) == []
    rng = np.random.default_rng(2)
    for n in (1, 2, 7, 150):
        x = rng.normal(size=n)
        assert outline_module._median(x) == float(np.median(x))  # the same value, to the bit


def test_colour_moments_match_numpys_mean_and_covariance() -> None:
    samples = np.random.default_rng(4).integers(0, 256, (500, 3), dtype=np.uint8)
    mean, cov = outline_module._moments(samples)
    x = samples / 255.0
    np.testing.assert_allclose(mean, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(cov, np.cov(x, rowvar=False, bias=True), rtol=1e-10, atol=1e-15)


def test_refinement_takes_images_in_any_memory_layout(photo) -> None:
    # A frame read column-major (a Fortran-ordered array, as some readers return) refines the same.
    rgb, depth, visible, _ = photo
    mask = cv2.dilate(visible.astype(np.uint8), KERNEL, iterations=2) > 0
    rows, cols, origin = _crop(mask)
    c_order = refine_outline(mask[rows, cols], rgb=rgb[rows, cols], depth_m=depth[rows, cols], origin_px=origin,
                             mask_sigma_px=3.0)
    f_order = refine_outline(np.asfortranarray(mask[rows, cols]), rgb=np.asfortranarray(rgb[rows, cols]),
                             depth_m=np.asfortranarray(depth[rows, cols]), origin_px=origin, mask_sigma_px=3.0)
    np.testing.assert_array_equal(f_order.points_px, c_order.points_px)
    np.testing.assert_array_equal(f_order.silhouette, c_order.silhouette)


def test_an_exact_masks_colour_edges_lie_on_its_outline_and_a_hand_drawn_ones_scatter(photo) -> None:
    """The check of a mask declared exact: the anti-aliased sphere's own mask against polygons clicked
    around it (24 vertices, 1 px off each), as a person outlines an apple."""
    rgb, _, visible, _ = photo
    rows, cols, _ = _crop(visible)
    exact = edge_scatter(visible[rows, cols], rgb[rows, cols])
    assert exact is not None
    assert exact.support > 0.9
    assert exact.spread_px < 0.2
    assert abs(exact.median_px) < 0.3
    for seed in range(3):
        drawn = hand_drawn_mask(K, CENTER, RADIUS, rng=np.random.default_rng(seed))
        scatter = edge_scatter(drawn[rows, cols], rgb[rows, cols])
        assert scatter is not None
        assert scatter.spread_px > 0.6, seed
    # No colour contrast, no verdict.
    flat = np.full_like(rgb, 128)
    assert edge_scatter(visible[rows, cols], flat[rows, cols]) is None


def test_a_mask_declared_exact_is_refined_only_where_its_colour_edges_refute_it(photo) -> None:
    rgb, _, visible, _ = photo
    rows, cols, origin = _crop(visible)
    kept = refine_outline(visible[rows, cols], rgb=rgb[rows, cols], origin_px=origin, mask_sigma_px=0.5,
                          exact_max_scatter_px=0.35)
    assert kept.scatter is not None
    assert kept.scatter.spread_px < 0.35
    assert not kept.refined
    assert kept.mask_sigma_px == 0.5
    drawn = hand_drawn_mask(K, CENTER, RADIUS, rng=np.random.default_rng(0))
    before, _, _ = mask_boundary(drawn[rows, cols])
    refuted = refine_outline(drawn[rows, cols], rgb=rgb[rows, cols], origin_px=origin, mask_sigma_px=0.5,
                             exact_max_scatter_px=0.35, contradicted_sigma_px=3.0)
    assert refuted.scatter is not None
    assert refuted.scatter.spread_px > 0.35
    assert refuted.refined
    assert refuted.mask_sigma_px == 3.0
    # Moved onto the edge: nearer the true outline than the hand's polygon.
    assert _distance_to_truth(refuted.points_px).mean() < 0.5 * _distance_to_truth(before + np.array(origin)).mean()
    trusted = refine_outline(drawn[rows, cols], rgb=rgb[rows, cols], origin_px=origin, mask_sigma_px=0.5)
    assert trusted.scatter is None
    assert not trusted.refined
