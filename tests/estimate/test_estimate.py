"""estimate_apples against analytic spheres with exact truth; input validation; per-apple statuses."""

from __future__ import annotations

import math
import re

import cv2
import numpy as np
import pytest

from applefit import CameraIntrinsics, InputError, estimate_apples
from applefit.camera import D435_640x480 as K
from applefit.errors import AppleFitError, ConfigError
from applefit.geometry import stem_axis
from applefit.synth.analytic import add_depth_noise, point_visible, sphere_depth, sphere_keypoints


def scene(center, radius, *, noise=0.0, seed=0, correlation_px=5.0):
    z = sphere_depth(K, np.asarray(center, float), radius)
    mask = np.isfinite(z)
    if noise:
        z = add_depth_noise(z, rng=np.random.default_rng(seed), scale=noise, correlation_px=correlation_px)
    depth = np.where(mask, np.round(np.nan_to_num(z) * 1000.0), 0).astype(np.uint16)
    return depth, mask


def test_thesis_circle_is_exactly_the_thesis_formulas():
    depth, mask = scene([0.12, -0.05, 0.7], 0.04)
    depth[mask & (np.arange(640)[None, :] % 7 == 0)] = 0  # invalid pixels must be left out of the median
    (est,) = estimate_apples(depth, K, mask[None])
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    (u, v), rad = cv2.minEnclosingCircle(np.concatenate(contours))
    vals = depth[mask].astype(float) * 0.001
    z = float(np.median(vals[vals > 0]))
    # OpenCV works in float32: the circle found on the mask's bounding box matches to 1e-4 px
    assert est.circle_px == pytest.approx((u, v, rad), abs=1e-4)
    u, v, rad = est.circle_px
    assert est.circle_center == pytest.approx([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z], abs=1e-12)
    assert est.circle_radius == pytest.approx(rad * z / K.fx, abs=1e-12)


@pytest.mark.parametrize("z", [0.4, 1.0, 1.8])
def test_noise_free_sphere_is_recovered(z):
    center, radius = np.array([0.1 * z, 0.05 * z, z]), 0.037
    depth, mask = scene(center, radius)
    (est,) = estimate_apples(depth, K, [mask])
    assert est.status == "ok"
    assert est.sphere_status == "ok"
    # mm quantisation of the depth image is the only error left
    assert est.sphere_radius == pytest.approx(radius, abs=2e-4)
    assert np.linalg.norm(est.sphere_center - center) < 5e-4
    # the perspective-correct circle removes the thesis's front-surface bias
    assert abs(est.circle_pc_radius - radius) < 0.5 * z / K.fx
    assert abs(est.circle_pc_radius - radius) < abs(est.circle_radius - radius)
    assert est.radius == pytest.approx(radius, abs=5e-4)
    assert 0.8 < est.inlier_ratio <= 1.0
    assert est.n_points > 100
    assert est.method == "weighted"
    assert "sphere" in est.method_reason
    assert est.radius_sigma > 0
    assert math.isfinite(est.radius_sigma)


def test_thesis_circle_underestimates_near_spheres_as_predicted():
    # On the optical axis: silhouette half-angle asin(R/D), median depth on the front surface.
    depth, mask = scene([0.0, 0.0, 0.35], 0.04)
    (est,) = estimate_apples(depth, K, [mask])
    assert est.circle_radius < 0.04 * 0.93
    assert est.circle_pc_radius == pytest.approx(0.04, abs=4e-4)


def test_noisy_sphere_and_uncertainty():
    center, radius = np.array([0.05, 0.02, 0.8]), 0.04
    errs, sig = [], []
    for seed in range(8):
        depth, mask = scene(center, radius, noise=1.0, seed=seed)
        (est,) = estimate_apples(depth, K, [mask])
        assert est.ok
        errs.append(est.radius - radius)
        sig.append(est.radius_sigma)
    assert np.mean(np.abs(errs)) < 1e-3  # < 2 mm diameter MAE at 0.8 m
    # sigma includes the shape term of real fruit, so a perfect sphere sits well inside it
    assert np.all(np.abs(errs) < 2 * np.array(sig))
    assert 0 < np.mean(sig) < 3e-3


def test_outliers_in_front_and_behind_are_rejected():
    center, radius = np.array([0.0, 0.0, 0.6]), 0.04
    depth, mask = scene(center, radius, noise=1.0)
    rng = np.random.default_rng(3)
    idx = np.flatnonzero(mask.ravel())
    bad = rng.choice(idx, size=len(idx) // 5, replace=False)
    flat = depth.reshape(-1)
    flat[bad[: len(bad) // 2]] = 545  # a leaf 1.5 cm in front: inside the depth gate, RANSAC's job
    flat[bad[len(bad) // 2:]] = 1500  # background through gaps: the depth gate's job
    (est,) = estimate_apples(depth, K, [mask])
    assert est.ok
    assert est.sphere_radius == pytest.approx(radius, abs=1.5e-3)
    assert 0.85 < est.inlier_ratio < 0.95


def _random_axis(rng: np.random.Generator, center: np.ndarray, towards_camera_deg: float) -> np.ndarray:
    """A unit axis at ``towards_camera_deg`` out of the image plane, tipped towards the camera."""
    view = center / np.linalg.norm(center)
    a = rng.standard_normal(3)
    a -= (a @ view) * view
    a /= np.linalg.norm(a)
    tilt = np.radians(towards_camera_deg)
    axis: np.ndarray = math.cos(tilt) * a - math.sin(tilt) * view
    return axis


def _angle_deg(a: np.ndarray | None, b: np.ndarray) -> float:
    assert a is not None
    return float(np.degrees(np.arccos(np.clip(a @ b, -1, 1))))


@pytest.mark.parametrize("share", [1.0, 0.72])
def test_a_stem_keypoint_is_lifted_onto_its_own_depth(share):
    """Stem only: exact keypoints give the axis whether the stem lies on the sphere or deeper, in a stem cavity."""
    rng = np.random.default_rng(1)
    for _ in range(6):
        # Stem towards the camera (its keypoint faces the camera), base points behind: stem only.
        center = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 0.9)])
        a = _random_axis(rng, center, rng.uniform(20.0, 60.0))
        assert point_visible(center, center + 0.04 * a)
        kp = sphere_keypoints(K, center, 0.04, a, visibility=(1.0, 0.0, 0.0), stem_radius_share=share)
        depth, mask = scene(center, 0.04)
        (est,) = estimate_apples(depth, K, [mask], keypoints=kp[None], stem_radius_share=share)
        assert est.axis_status == "stem_only"
        assert _angle_deg(est.axis, a) < 0.5
        assert est.stem_point == pytest.approx(est.center + share * est.radius * a, abs=1e-3)
        assert est.theta == 0.0  # the thesis angle needs the stem and the base


def test_a_stem_in_its_cavity_lifted_onto_the_sphere_tilts_towards_the_camera():
    """The default share is an apple's (its stalk sits in a cavity): the sphere's own would misread such a stem."""
    rng = np.random.default_rng(2)
    center = np.array([0.02, -0.03, 0.6])
    view = center / np.linalg.norm(center)
    depth, mask = scene(center, 0.04)
    for _ in range(4):
        a = _random_axis(rng, center, rng.uniform(5.0, 30.0))
        kp = sphere_keypoints(K, center, 0.04, a, visibility=(1.0, 0.0, 0.0), stem_radius_share=0.72)
        (cavity,) = estimate_apples(depth, K, [mask], keypoints=kp[None])  # the default share
        (surface,) = estimate_apples(depth, K, [mask], keypoints=kp[None], stem_radius_share=1.0)
        assert _angle_deg(cavity.axis, a) < 0.5
        assert _angle_deg(surface.axis, a) > 10.0
        assert surface.axis is not None
        assert -surface.axis @ view > -a @ view  # lifted too far towards the camera


def test_a_stem_radius_share_outside_its_range_is_refused():
    depth, mask = scene([0.0, 0.0, 0.6], 0.04)
    for share in (0.0, -0.5, 2.0):
        with pytest.raises(ConfigError, match="stem_radius_share"):
            estimate_apples(depth, K, [mask], stem_radius_share=share)
    kp = sphere_keypoints(K, np.array([0.0, 0.0, 0.6]), 0.04, np.array([0.0, -1.0, 0.0]))
    with pytest.raises(InputError, match="stem_radius_share"):
        stem_axis(kp, K, np.array([0.0, 0.0, 0.6]), 0.04, stem_radius_share=0.0)


def test_axis_and_theta_from_keypoints():
    """Keypoints of a sphere (the stem on it, stem_radius_share 1): the axis, theta and the visibility cases."""
    rng = np.random.default_rng(1)
    for _ in range(6):
        # Axis in the image plane: all three keypoints on the limb, seen as an annotator marks them.
        center = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 0.9)])
        a = _random_axis(rng, center, 0.0)
        kp = sphere_keypoints(K, center, 0.04, a)
        depth, mask = scene(center, 0.04)
        (est,) = estimate_apples(depth, K, [mask], keypoints=kp[None], stem_radius_share=1.0)
        assert est.axis_status == "stem_and_base"
        assert est.axis is not None
        assert np.degrees(np.arccos(np.clip(est.axis @ a, -1, 1))) < 3.0
        mid = 0.5 * (kp[1, :2] + kp[2, :2])
        assert est.theta == pytest.approx(math.atan2(kp[0, 0] - mid[0], -(kp[0, 1] - mid[1])))
    # visibility cases
    kp = sphere_keypoints(K, np.array([0.0, 0.0, 0.6]), 0.04, np.array([0.0, -1.0, 0.0]))
    depth, mask = scene([0, 0, 0.6], 0.04)
    for vis, status in [((1, 1, 1), "stem_and_base"), ((1, 0, 1), "stem_only"), ((0, 1, 1), "base_only"),
                        ((0, 0, 1), "none"), ((0, 0, 0), "none")]:
        kp[:, 2] = vis
        (est,) = estimate_apples(depth, K, [mask], keypoints=kp[None], stem_radius_share=1.0)
        assert est.axis_status == status
        assert (est.axis is None) == (status == "none")
        if status != "stem_and_base":
            assert est.theta == 0.0  # the thesis sets theta to 0 when the stem or the base is hidden
        else:
            assert est.theta == pytest.approx(0.0, abs=1e-6)  # upright apple
            assert est.axis == pytest.approx([0, -1, 0], abs=0.05)  # stem on the limb: ill-conditioned lift


def test_several_masks_keep_their_order_and_count():
    d1, m1 = scene([-0.1, 0, 0.6], 0.035)
    d2, m2 = scene([0.1, 0, 0.9], 0.045)
    depth = np.where(m1, d1, d2)
    empty = np.zeros_like(m1)
    out = estimate_apples(depth, K, np.stack([m2, empty, m1]))
    assert [e.index for e in out] == [0, 1, 2]
    assert out[0].sphere_radius == pytest.approx(0.045, abs=5e-4)
    assert out[1].status == "empty_mask"
    assert math.isnan(out[1].radius)
    assert out[2].sphere_radius == pytest.approx(0.035, abs=5e-4)
    assert estimate_apples(depth, K, np.zeros((0, 480, 640), bool)) == []


def test_an_apples_estimate_does_not_depend_on_the_other_masks_or_their_order():
    d1, m1 = scene([-0.1, 0, 0.6], 0.035, noise=1.0, seed=3)
    d2, m2 = scene([0.1, 0, 0.9], 0.045, noise=1.0, seed=4)
    depth = np.where(m1, d1, d2)
    forward = estimate_apples(depth, K, np.stack([m1, m2]))
    backward = estimate_apples(depth, K, np.stack([m2, m1]))
    (alone,) = estimate_apples(depth, K, m2[None])
    for a, b in ((forward[0], backward[1]), (forward[1], backward[0]), (forward[1], alone)):
        assert a.sphere_status == b.sphere_status == "ok"
        # Noisy depth makes every RANSAC sample count: the same apple must draw the same samples.
        assert a.sphere_radius == b.sphere_radius
        assert a.radius == b.radius
        assert np.array_equal(a.sphere_center, b.sphere_center)


def test_float_depth_in_metres_with_nan_and_inf():
    z = sphere_depth(K, np.array([0, 0, 0.7]), 0.04)
    mask = np.isfinite(z)
    z = z.astype(np.float32)
    z[mask & (np.arange(640)[None, :] % 5 == 0)] = np.inf
    z[mask & (np.arange(480)[:, None] % 6 == 0)] = 0.0
    (est,) = estimate_apples(z, K, [mask])
    assert est.ok
    assert est.sphere_radius == pytest.approx(0.04, abs=5e-4)


def test_bad_apples_get_statuses_not_exceptions():
    depth, mask = scene([0, 0, 0.7], 0.04)
    # all-invalid depth
    (e,) = estimate_apples(np.zeros_like(depth), K, [mask])
    assert e.status == "no_valid_depth"
    assert math.isnan(e.radius)
    assert math.isnan(e.sphere_radius)
    # NaN float depth
    (e,) = estimate_apples(np.full(depth.shape, np.nan), K, [mask])
    assert e.status == "no_valid_depth"
    # tiny mask
    tiny = np.zeros_like(mask)
    tiny[240:243, 320:323] = True
    (e,) = estimate_apples(depth, K, [tiny])
    assert e.status == "tiny_mask"
    assert math.isnan(e.radius)
    # too few valid depth pixels
    sparse = depth.copy()
    keep = np.flatnonzero(mask.ravel())[::400]
    flat = np.zeros(depth.size, np.uint16)
    flat[keep] = sparse.ravel()[keep]
    (e,) = estimate_apples(flat.reshape(depth.shape), K, [mask])
    assert e.status == "too_few_points"
    assert math.isnan(e.sphere_radius)
    assert np.isfinite(e.circle_radius)  # the thesis method still has its median depth
    # a mask touching the border: the sphere stands, the truncated circle is not trusted
    d2, m2 = scene([0.3, 0.0, 0.6], 0.04)
    assert m2[:, -1].any()
    (e,) = estimate_apples(d2, K, [m2])
    assert e.status == "touches_border"
    assert e.touches_border
    assert e.method == "weighted"
    # the cut silhouette is distrusted by the depth of the cut: the sphere carries the estimate
    found = re.search(r"sphere weight ([0-9.]+)", e.method_reason)
    assert found is not None
    weight = float(found.group(1))
    assert "circle_pc" in e.method_reason
    assert weight > 0.9
    assert e.radius == pytest.approx(0.04, abs=1e-3)
    # every NaN comes with a non-ok status
    for e in estimate_apples(depth, K, [mask, tiny, np.zeros_like(mask)]):
        assert e.ok == np.isfinite(e.radius)


def test_input_errors_name_the_problem():
    depth, mask = scene([0, 0, 0.7], 0.04)
    with pytest.raises(InputError, match="depth shape"):
        estimate_apples(depth[:100], K, [mask])
    with pytest.raises(InputError, match="2-D"):
        estimate_apples(depth[None], K, [mask])
    with pytest.raises(InputError, match="dtype"):
        estimate_apples(depth.astype(bool), K, [mask])
    with pytest.raises(InputError, match=r"masks\[0\]"):
        estimate_apples(depth, K, [mask[:10]])
    with pytest.raises(InputError, match="masks must be"):
        estimate_apples(depth, K, mask)
    with pytest.raises(InputError, match="masks must be bool"):
        estimate_apples(depth, K, mask[None].astype(np.float32))
    with pytest.raises(InputError, match="keypoints"):
        estimate_apples(depth, K, [mask], keypoints=np.zeros((2, 3, 3)))
    with pytest.raises(InputError, match="intrinsics"):
        estimate_apples(depth, K.matrix, [mask])  # type: ignore[arg-type]  # a wrong type on purpose: the check under test
    with pytest.raises(InputError, match="depth_scale"):
        estimate_apples(depth, K, [mask], depth_scale=0.0)
    with pytest.raises(InputError, match="fx"):
        CameraIntrinsics(fx=0.0, fy=615.0, cx=320.0, cy=240.0, width=640, height=480)
    with pytest.raises(AppleFitError, match="unknown parameter"):
        estimate_apples(depth, K, [mask], radius_maximum=0.1)
    with pytest.raises(AppleFitError, match="radius prior"):
        estimate_apples(depth, K, [mask], radius_min_m=0.07)


def test_options_reach_the_fit():
    depth, mask = scene([0, 0, 0.7], 0.04)
    (e,) = estimate_apples(depth, K, [mask], radius_max_m=0.035)
    assert e.sphere_status == "radius_at_max"
    assert e.sphere_radius == pytest.approx(0.035)
    # a sphere held at the bound is a constraint, not a measurement: the silhouette decides ...
    assert e.method == "circle_pc"
    assert "outside the prior" in e.method_reason
    assert e.circle_pc_radius == pytest.approx(0.04, abs=5e-4)
    # ... and the recommendation, like every estimate but the thesis circle, stays inside the prior
    assert e.radius == pytest.approx(0.035)
    assert "outside the radius prior 20-35 mm: held at its bound" in e.method_reason


def test_an_estimate_smaller_than_the_radius_prior_is_held_at_its_bound_with_a_wider_sigma():
    """A 30 mm fruitlet at 0.5 m under the default prior (20-60 mm radius): the silhouette reads 15 mm, the
    recommendation is held at 20 mm, its center moved 5 mm back along the ray and its 1-sigma grown by the
    5 mm; a user who measures fruitlets lowers radius_min_m and gets the fruitlet."""
    center = np.array([0.02, -0.01, 0.5])
    depth, mask = scene(center, 0.015)
    (held,) = estimate_apples(depth, K, [mask])
    (free,) = estimate_apples(depth, K, [mask], radius_min_m=0.01)
    assert free.radius == pytest.approx(0.015, abs=3e-4)
    assert held.radius == pytest.approx(0.020)
    assert held.circle_pc_radius == pytest.approx(0.015, abs=3e-4)
    assert held.radius_sigma >= 0.005 > free.radius_sigma
    assert "held at its bound" in held.method_reason
    ray = center / np.linalg.norm(center)
    assert np.linalg.norm(held.center - center) == pytest.approx(0.005, abs=5e-4)
    assert (held.center - center) @ ray == pytest.approx(0.005, abs=5e-4)


def _spheroid_depth(center, axis, across_m, along_m):
    """Depth Z of a spheroid (body of revolution about ``axis``), NaN where rays miss."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(float)
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    m = np.eye(3) / across_m**2 + np.outer(a, a) * (1 / along_m**2 - 1 / across_m**2)
    c = np.asarray(center, float)
    qa = np.einsum("...i,ij,...j->...", d, m, d)
    qb = d @ (m @ c)
    disc = qb * qb - qa * (c @ m @ c - 1)
    z = (qb - np.sqrt(np.maximum(disc, 0))) / qa
    z[disc < 0] = np.nan
    return z


def test_caliper_reads_the_width_across_the_stem_axis():
    """A tall fruit (height 1.15 x width): the enclosing circle takes the height, the caliper the width."""
    center, width = np.array([0.03, 0.02, 0.6]), 0.038
    for direction in ([0.0, -1.0, 0.0], [0.5, -0.8, -0.3]):
        axis = np.asarray(direction) / np.linalg.norm(direction)
        z = _spheroid_depth(center, axis, width, 1.15 * width)
        mask = np.isfinite(z)
        depth = np.where(mask, np.round(np.nan_to_num(z) * 1000), 0).astype(np.uint16)
        kp = sphere_keypoints(K, center, width, axis)
        kp[:, 2] = [1.0, 0.0, 0.0]  # stem only: enough for the axis
        (est,) = estimate_apples(depth, K, [mask], keypoints=kp[None])
        assert est.caliper_axis_source == "keypoints"
        assert est.circle_pc_radius > 1.08 * width  # the silhouette's largest extent is the height
        assert est.caliper_radius == pytest.approx(width, rel=0.02)
        assert est.radius == pytest.approx(width, rel=0.03)
    # without keypoints an upright fruit is assumed
    z = _spheroid_depth(center, [0, -1, 0], width, 1.15 * width)
    mask = np.isfinite(z)
    depth = np.where(mask, np.round(np.nan_to_num(z) * 1000), 0).astype(np.uint16)
    (est,) = estimate_apples(depth, K, [mask])
    assert est.caliper_axis_source == "assumed_up"
    assert est.caliper_radius == pytest.approx(width, rel=0.02)
    (est,) = estimate_apples(depth, K, [mask], assume_stem_up=False)
    assert est.caliper_axis_source == "none"
    assert math.isnan(est.caliper_radius)


def test_an_apple_between_two_nearer_stems_is_not_sized_by_the_band_between_them() -> None:
    """Both sides of an 80 mm apple at 0.6 m hidden: the caliper reads the visible band, 0.6 of the width.

    No apple is that much longer than wide, so the arc of its silhouette above and below sizes it.
    """
    center, radius = np.array([0.02, 0.01, 0.6]), 0.04
    z = sphere_depth(K, center, radius)
    silhouette = np.isfinite(z)
    z = add_depth_noise(z, rng=np.random.default_rng(3), scale=1.0, correlation_px=5.0)
    u0, _ = K.project(center)
    hidden = np.abs(np.arange(K.width)[None, :] - u0) > 0.6 * radius * K.fx / center[2]
    hidden = np.broadcast_to(hidden, silhouette.shape)
    visible = silhouette & ~hidden
    depth = np.where(visible, np.round(np.nan_to_num(z) * 1000), 0).astype(np.uint16)
    depth[hidden] = 450  # the stems, 15 cm in front
    (est,) = estimate_apples(depth, K, [visible])
    assert 2000 * (est.caliper_radius - radius) < -25.0  # the band's width, not the apple's
    assert est.method != "caliper"
    assert 2000 * abs(est.radius - radius) <= 1.0, est.method_reason
    assert "more than an apple's shape allows: circle_pc kept (nearer the sphere)" in est.method_reason
    (trusting,) = estimate_apples(depth, K, [visible], caliper_max_gain=1.0)
    assert trusting.method == "caliper"


def test_a_mask_cut_by_a_box_narrower_than_the_apple_is_sized_by_its_arcs() -> None:
    """A detector's mask of an 80 mm apple at 0.6 m cropped to a box 17 % narrower than the apple.

    Across the stem axis the caliper reads the box, not the apple; no apple is that much longer
    than wide, so the silhouette's arcs above and below (the circle) size it, and the sphere fit
    says which of the two is right.
    """
    center, radius = np.array([0.02, 0.01, 0.6]), 0.04
    z = sphere_depth(K, center, radius)
    z = add_depth_noise(z, rng=np.random.default_rng(3), scale=1.0, correlation_px=5.0)
    u0, _ = K.project(center)
    inside_box = np.abs(np.arange(K.width)[None, :] - u0) <= 0.83 * radius * K.fx / center[2]
    mask = np.isfinite(z) & np.broadcast_to(inside_box, z.shape)
    depth = np.where(mask, np.round(np.nan_to_num(z) * 1000), 0).astype(np.uint16)
    (est,) = estimate_apples(depth, K, [mask], mask_edge_sigma_px=3.0)
    assert 2000 * (est.caliper_radius - radius) < -10.0  # the box's width
    assert est.method != "caliper"
    assert 2000 * abs(est.radius - radius) <= 2.0, est.method_reason
    assert "more than an apple's shape allows" in est.method_reason
    (old,) = estimate_apples(depth, K, [mask], mask_edge_sigma_px=3.0, caliper_max_gain=0.2)
    assert 2000 * (old.radius - radius) < -8.0  # the caliper across the cut leads


def test_a_mask_leaking_onto_a_neighbour_below_is_sized_by_the_caliper() -> None:
    """The mask takes in a 50 mm apple touching an 80 mm one from below: the circle spans both, the caliper not."""
    ca, ra = np.array([0.02, -0.01, 0.6]), 0.04
    cb, rb = ca + np.array([0.0, ra + 0.025, 0.01]), 0.025
    z = np.fmin(sphere_depth(K, ca, ra), sphere_depth(K, cb, rb))
    z = add_depth_noise(z, rng=np.random.default_rng(3), scale=1.0, correlation_px=5.0)
    mask = np.isfinite(z)
    depth = np.where(mask, np.round(np.nan_to_num(z) * 1000), 0).astype(np.uint16)
    (est,) = estimate_apples(depth, K, [mask])
    assert 2000 * (est.circle_pc_radius - ra) > 40.0
    assert "caliper kept (nearer the sphere)" in est.method_reason
    assert 2000 * abs(est.radius - ra) <= 1.0, est.method_reason


def _two_apples(offset_m: np.ndarray, *, rb: float = 0.03) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Depth of an 80 mm apple at 0.6 m and a neighbour at ``offset_m`` from it; their joint mask; truth."""
    ca, ra = np.array([0.0, 0.0, 0.6]), 0.04
    za, zb = sphere_depth(K, ca, ra), sphere_depth(K, ca + offset_m, rb)
    z = add_depth_noise(np.fmin(za, zb), rng=np.random.default_rng(5), scale=1.0, correlation_px=5.0)
    depth = np.where(np.isfinite(z), np.round(np.nan_to_num(z) * 1000), 0).astype(np.uint16)
    return depth, np.isfinite(za), np.isfinite(zb), ra


def test_a_detectors_mask_drawn_over_a_neighbour_is_outlined_without_it() -> None:
    """A detector's mask takes in the visible half of a 60 mm apple behind an 80 mm one at 0.6 m.

    The neighbour's pixels lie well off the sphere fitted to the apple: the outline leaves them out.
    """
    depth, a, b, ra = _two_apples(np.array([0.06, 0.0, 0.08]))
    u_b, _ = K.project(np.array([0.06, 0.0, 0.68]))
    mask = a | (b & (np.arange(K.width)[None, :] < u_b))
    cfg = {"mask_edge_sigma_px": 3.0}  # as the pipeline measures a detector's masks
    (est,) = estimate_apples(depth, K, [mask], **cfg)
    assert "lies off the apple's sphere" in est.method_reason
    assert 2000 * abs(est.radius - ra) <= 2.0, est.method_reason
    (uncut,) = estimate_apples(depth, K, [mask], leak_cut=False, **cfg)
    assert 2000 * abs(uncut.circle_pc_radius - ra) > 10.0
    # An exact mask is the user's word: it is never cut.
    (exact,) = estimate_apples(depth, K, [mask])
    assert "off the apple's sphere" not in exact.method_reason


def test_a_detectors_wide_mask_over_the_background_is_not_taken_for_a_neighbour() -> None:
    """A mask 3 px wider than the apple all round, over the background: a rim, not a neighbour's region."""
    depth, a, _, _ = _two_apples(np.array([0.0, 0.0, 1.0]), rb=0.6)  # a big ball 40 cm behind
    wide = cv2.dilate(a.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))).astype(bool)
    (est,) = estimate_apples(depth, K, [wide], mask_edge_sigma_px=3.0)
    assert "off the apple's sphere" not in est.method_reason
    (uncut,) = estimate_apples(depth, K, [wide], mask_edge_sigma_px=3.0, leak_cut=False)
    assert est.radius == uncut.radius


@pytest.mark.parametrize("leaf_below_px", [0.0, -10.0])
def test_an_apple_half_hidden_by_a_nearer_leaf_is_sized_by_its_own_silhouette(leaf_below_px: float) -> None:
    """A leaf 20 cm in front hides the lower half (or two thirds) of an 80 mm apple at 0.6 m."""
    from applefit.synth.analytic import sphere_photo

    center, radius = np.array([0.031, -0.017, 0.6]), 0.04
    _, v0 = K.project(center)
    rgb, depth, visible, silhouette = sphere_photo(K, center, radius, occluder_below_v=float(v0) + leaf_below_px)
    assert visible.sum() < 0.55 * silhouette.sum()
    (est,) = estimate_apples(depth, K, [visible], rgb=rgb)
    assert 2000 * abs(est.radius - radius) <= 2.0, est.method_reason
    assert 2000 * abs(est.circle_pc_radius - radius) <= 2.0
    assert est.silhouette_share < 0.7  # the leaf's edge is labelled an occlusion
    assert 2000 * abs(est.circle_radius - radius) > 3.0  # the thesis circle measures the visible patch
    if leaf_below_px < 0:
        # Less than half the silhouette left: the enclosing circle alone is the patch's, not the apple's.
        (patch,) = estimate_apples(depth, K, [visible], rgb=rgb, occlusion_aware=False)
        assert 2000 * abs(patch.circle_pc_radius - radius) > 2.5


def test_grabcut_option_cuts_a_detectors_wide_mask_back_onto_the_apple() -> None:
    """An 80 mm apple at 0.6 m whose detector mask is 3 px too wide: the refinement finds it too wide,
    GrabCut re-cuts it and the refinement of the cut sizes it."""
    from applefit.synth.analytic import sphere_photo

    center, radius = np.array([0.031, -0.017, 0.6]), 0.04
    rgb, depth, visible, _ = sphere_photo(K, center, radius)
    wide = cv2.dilate(visible.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))) > 0
    (cut,) = estimate_apples(depth, K, [wide], rgb=rgb, mask_edge_sigma_px=3.0, grabcut_band_px=3)
    assert 2000 * abs(cut.radius - radius) <= 1.5, cut.method_reason
    (plain,) = estimate_apples(depth, K, [wide], rgb=rgb, mask_edge_sigma_px=3.0)
    assert plain.outline_shift_px < -1.0  # the refinement finds the mask too wide ...
    assert abs(cut.outline_shift_px) < 1.0  # ... and then refines GrabCut's cut, which is nearly right
    assert 2000 * abs(cut.circle_pc_radius - radius) <= 1.5
    # The mask itself is wrong: read as it is, the perspective-correct circle is too wide.
    (raw,) = estimate_apples(depth, K, [wide], rgb=rgb, mask_edge_sigma_px=3.0, refine_outline=False)
    assert 2000 * (raw.circle_pc_radius - radius) > 4.0
    with pytest.raises(ConfigError, match="grabcut_band_px"):
        estimate_apples(depth, K, [wide], rgb=rgb, grabcut_band_px=-1)


def test_grabcut_option_leaves_a_mask_that_is_too_narrow_to_the_refinement() -> None:
    """A detector mask 2 px too narrow: the refinement moves it outwards, and GrabCut (which would
    shrink such a mask further far away) is not run: the same estimate as without the option."""
    from applefit.synth.analytic import sphere_photo

    center, radius = np.array([0.031, -0.017, 0.6]), 0.04
    rgb, depth, visible, _ = sphere_photo(K, center, radius)
    narrow = cv2.erode(visible.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    (plain,) = estimate_apples(depth, K, [narrow], rgb=rgb, mask_edge_sigma_px=3.0)
    (option,) = estimate_apples(depth, K, [narrow], rgb=rgb, mask_edge_sigma_px=3.0, grabcut_band_px=3)
    assert plain.outline_shift_px > 0.5  # found too narrow
    assert option.radius == plain.radius
    assert option.outline_shift_px == plain.outline_shift_px
    assert 2000 * abs(option.radius - radius) <= 1.5, option.method_reason


def test_a_detectors_mask_is_sized_without_its_largest_bumps_and_an_exact_one_by_its_extremes() -> None:
    """An 80 mm apple at 0.9 m whose detector mask bulges 4 px out in two places (a stretch drawn over the
    background): the enclosing cone reads the bulges, the default 0.9 quantile cone the apple. A mask
    declared exact keeps the enclosing cone, whatever the quantile."""
    from applefit.synth.analytic import sphere_photo

    center, radius = np.array([0.031, -0.017, 0.9]), 0.04
    rgb, depth, visible, _ = sphere_photo(K, center, radius)
    u0, v0 = K.project(center)
    rpx = K.fx * radius / math.sqrt(center @ center - radius**2)
    vv, uu = np.mgrid[0:K.height, 0:K.width]
    bumpy = visible.copy()
    for angle in (0.3, 3.0):
        bumpy |= np.hypot(uu - u0 - (rpx + 1.0) * math.cos(angle), vv - v0 - (rpx + 1.0) * math.sin(angle)) <= 3.0
    (default,) = estimate_apples(depth, K, [bumpy], rgb=rgb, mask_edge_sigma_px=3.0)
    (enclosing,) = estimate_apples(depth, K, [bumpy], rgb=rgb, mask_edge_sigma_px=3.0, detector_radius_quantile=1.0)
    assert 2000 * (enclosing.circle_pc_radius - radius) > 3.0
    assert 2000 * abs(default.circle_pc_radius - radius) < 1.5
    (exact,) = estimate_apples(depth, K, [bumpy], rgb=rgb)
    (exact_q1,) = estimate_apples(depth, K, [bumpy], rgb=rgb, detector_radius_quantile=1.0)
    assert exact.circle_pc_radius == exact_q1.circle_pc_radius


def test_a_silhouette_circle_wider_than_the_radius_prior_falls_back_to_the_outlines_enclosing_circle() -> None:
    """An 80 mm apple at 0.6 m, more than half hidden by a leaf, with a radius prior that ends below it
    (35 mm): the arc fit through its silhouette is wider than any apple the prior allows, so the visible
    outline's enclosing circle is kept (the same as without occlusion labels) and the reason says so."""
    from applefit.synth.analytic import sphere_photo

    center, radius = np.array([0.031, -0.017, 0.6]), 0.04
    _, v0 = K.project(center)
    rgb, depth, visible, _ = sphere_photo(K, center, radius, occluder_below_v=float(v0) - 10.0)
    (arc,) = estimate_apples(depth, K, [visible], rgb=rgb)
    assert 2000 * abs(arc.circle_pc_radius - radius) <= 2.0
    assert "wider than the prior" not in arc.method_reason
    (bounded,) = estimate_apples(depth, K, [visible], rgb=rgb, radius_max_m=0.035)
    (patch,) = estimate_apples(depth, K, [visible], rgb=rgb, radius_max_m=0.035, occlusion_aware=False)
    assert "wider than the prior's 70 mm" in bounded.method_reason
    assert bounded.circle_pc_radius == patch.circle_pc_radius < arc.circle_pc_radius - 0.002


def test_an_apple_cut_beyond_its_middle_by_the_image_border_is_sized_by_its_arc_with_the_arcs_sigma() -> None:
    """An 80 mm apple at 0.6 m whose center lies 18 px left of the image: the enclosing circle of what is left
    is short by more than 5 mm, the circle fitted through the silhouette off the image's edge is right, and its
    1-sigma is the arc fit's (a few mm), not the depth of the cut (which the enclosing circle may have lost)."""
    from applefit.synth.analytic import sphere_photo

    center, radius = np.array([-0.33, 0.02, 0.6]), 0.04
    assert K.project(center)[0] < -10.0
    rgb, depth, visible, _ = sphere_photo(K, center, radius)
    (arc,) = estimate_apples(depth, K, [visible], rgb=rgb)
    (patch,) = estimate_apples(depth, K, [visible], rgb=rgb, occlusion_aware=False)
    assert arc.touches_border
    assert arc.status == "touches_border"
    assert 2000 * abs(arc.circle_pc_radius - radius) <= 0.5
    assert 2000 * (patch.circle_pc_radius - radius) < -5.0
    assert 1000 * arc.radius_sigma < 3.0 < 1000 * patch.radius_sigma
    assert 2000 * abs(arc.radius - radius) <= 0.5


def test_a_hand_drawn_mask_declared_exact_is_measured_as_the_approximate_mask_it_is() -> None:
    """An 80 mm apple at 0.6 m outlined by hand (polygons of 24 clicks, each 1 px off) and passed as exact,
    the default: its colour edges contradict the declaration, so the outline is refined and read without
    its extremes, and the circle comes out nearer the truth than when the declaration is trusted. The
    sphere's own mask passes the check and measures exactly as without it."""
    from applefit.synth.analytic import hand_drawn_mask, sphere_photo

    center, radius = np.array([0.031, -0.017, 0.6]), 0.04
    rgb, depth, visible, _ = sphere_photo(K, center, radius)
    checked, trusted = [], []
    for seed in range(4):
        drawn = hand_drawn_mask(K, center, radius, rng=np.random.default_rng(seed))
        (est,) = estimate_apples(depth, K, [drawn], rgb=rgb)
        (raw,) = estimate_apples(depth, K, [drawn], rgb=rgb, exact_mask_max_scatter_px=0.0)
        assert "mask declared exact, but its colour edges scatter" in est.method_reason
        assert est.mask_edge_sigma_px == 3.0
        assert est.edge_scatter_px > 0.35
        assert "declared exact" not in raw.method_reason
        assert raw.mask_edge_sigma_px == 0.5
        assert math.isnan(raw.edge_scatter_px)
        checked.append(2000 * abs(est.circle_pc_radius - radius))
        trusted.append(2000 * abs(raw.circle_pc_radius - radius))
    assert max(checked) < 2.0
    assert np.mean(checked) < 0.6 * np.mean(trusted)
    (exact,) = estimate_apples(depth, K, [visible], rgb=rgb)
    (unchecked,) = estimate_apples(depth, K, [visible], rgb=rgb, exact_mask_max_scatter_px=0.0)
    assert "declared exact" not in exact.method_reason
    assert exact.mask_edge_sigma_px == 0.5
    assert exact.edge_scatter_px < 0.35
    assert exact.radius == unchecked.radius
    assert exact.circle_pc_radius == unchecked.circle_pc_radius
    with pytest.raises(ConfigError, match="contradicted_mask_sigma_px"):
        estimate_apples(depth, K, [visible], rgb=rgb, contradicted_mask_sigma_px=0.5)
