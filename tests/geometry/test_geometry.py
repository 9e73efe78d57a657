"""Geometry building blocks against exact truth: minimal solves, Taubin, least squares, RANSAC, cones, axis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from applefit.camera import D435_640x480 as K
from applefit.errors import ConfigError, InputError
from applefit.geometry import (
    GeometryConfig,
    PlaneModel,
    SphereModel,
    fit_sphere,
    lift_noisy,
    lift_to_sphere,
    ransac,
    thesis_theta,
)
from applefit.geometry.circle import mask_outline, perspective_circle, tangent_cone
from applefit.geometry.cloud import save_ply, statistical_outliers
from applefit.geometry.noise import DepthNoiseModel
from applefit.geometry.ransac import required_trials
from applefit.geometry.sphere import refine_sphere, sphere_from_4_points, taubin_sphere
from applefit.synth.analytic import sphere_depth

CENTER = np.array([0.05, -0.03, 0.8])
RADIUS = 0.04


def cap(rng, n, half_angle_deg, *, center=CENTER, radius=RADIUS, sigma=0.0):
    """Points of the cap of half-angle ``half_angle_deg`` facing the camera; noise along the viewing rays."""
    view = -center / np.linalg.norm(center)
    cos_t = rng.uniform(math.cos(math.radians(half_angle_deg)), 1.0, n)
    sin_t = np.sqrt(1 - cos_t**2)
    phi = rng.uniform(0, 2 * math.pi, n)
    e1 = np.cross(view, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(view, e1)
    d = cos_t[:, None] * view + sin_t[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    p = center + radius * d
    if sigma:
        p += (sigma * rng.standard_normal(n))[:, None] * p / np.linalg.norm(p, axis=1, keepdims=True)
    return p


def test_minimal_solve_is_exact_and_flags_degenerate_samples():
    rng = np.random.default_rng(0)
    centers = rng.uniform(-1, 1, (50, 3))
    radii = rng.uniform(0.02, 0.5, 50)
    dirs = rng.standard_normal((50, 4, 3))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    samples = centers[:, None] + radii[:, None, None] * dirs
    params, valid = sphere_from_4_points(samples)
    assert valid.all()
    assert params[:, :3] == pytest.approx(centers, abs=1e-9)
    assert params[:, 3] == pytest.approx(radii, abs=1e-9)
    flat = samples.copy()
    flat[:, :, 2] = 0.3  # coplanar: no unique sphere
    flat[:, 3] = flat[:, 0]  # and a repeated point
    assert not sphere_from_4_points(flat)[1].any()


@pytest.mark.parametrize("half", [30.0, 45.0, 60.0])
def test_taubin_is_exact_on_noise_free_caps(half):
    p = cap(np.random.default_rng(1), 500, half)
    assert taubin_sphere(p) == pytest.approx([*CENTER, RADIUS], abs=1e-9)


def test_taubin_rejects_a_plane():
    p = np.random.default_rng(2).uniform(-1, 1, (100, 3))
    p[:, 2] = 1.0
    assert taubin_sphere(p) is None


@pytest.mark.parametrize("half", [30.0, 60.0])
def test_the_30_and_60_degree_caps_with_depth_noise(half):
    """The camera sees at most a hemisphere, often a 30-60 degree cap: unbiased within noise."""
    noise = DepthNoiseModel()
    sigma = noise.sigma_z_m(CENTER[2] - RADIUS)  # 2.2 mm at 0.76 m
    thr = 3 * sigma
    ray, ortho = [], []
    for seed in range(12):
        p = cap(np.random.default_rng(seed), 2000, half, sigma=sigma)
        fit = fit_sphere(p, inlier_threshold_m=thr, rng=seed)
        assert fit.status == "ok"
        assert fit.inlier_ratio > 0.95
        ray.append(fit.radius - RADIUS)
        ortho.append(fit_sphere(p, inlier_threshold_m=thr, residual="orthogonal", rng=seed).radius - RADIUS)
    ray_err, ortho_err = np.array(ray), np.array(ortho)
    limit = 1.0e-3 if half == 30 else 0.25e-3
    assert abs(ray_err.mean()) < limit / 2
    assert np.sqrt(np.mean(ray_err**2)) < limit
    # Orthogonal distances with noise along the rays shrink small caps (why "ray" is the default).
    assert ortho_err.mean() < -limit
    assert ortho_err.mean() < ray_err.mean()


def test_refine_converges_from_a_poor_start_both_residuals():
    p = cap(np.random.default_rng(3), 1000, 70)
    start = np.array([*(CENTER + 0.01), RADIUS * 1.3])
    for residual in ("ray", "orthogonal"):
        x, inv, res = refine_sphere(p, start, residual=residual, iterations=30)
        assert x == pytest.approx([*CENTER, RADIUS], abs=2e-6)  # stops at 10 um steps / 1e-4 cost change
        assert inv is not None
        assert np.abs(res).max() < 2e-6


def test_radius_prior_is_enforced_after_refinement():
    # A 70 mm ball, noisy: many 4-point spheres fall inside a 20-60 mm prior, the least squares leaves it.
    c = np.array([0.0, 0.0, 1.0])
    p = cap(np.random.default_rng(4), 2000, 45, radius=0.07, center=c, sigma=0.002)
    fit = fit_sphere(p, radius_min_m=0.02, radius_max_m=0.06, inlier_threshold_m=0.006)
    assert fit.status == "radius_at_max"
    assert fit.radius == pytest.approx(0.06)
    assert fit.unconstrained_radius_m > 0.065
    assert fit.radius_sigma_m >= 0.0099
    small = cap(np.random.default_rng(5), 2000, 45, radius=0.017, center=np.array([0.0, 0.0, 0.5]), sigma=0.001)
    fit = fit_sphere(small, radius_min_m=0.02, radius_max_m=0.06, inlier_threshold_m=0.003)
    assert fit.status == "radius_at_min"
    assert fit.radius == pytest.approx(0.02)
    assert fit.unconstrained_radius_m < 0.02


def test_ransac_stops_early_and_reuses_for_planes():
    rng = np.random.default_rng(6)
    p = cap(rng, 2000, 60)
    res = ransac(p, SphereModel(0.02, 0.06), residual_threshold=1e-4, batch_size=16, rng=1)
    assert res.n_trials == 16
    assert res.inlier_ratio == 1.0
    # Same RANSAC, another primitive: a plane with 40 % outliers.
    xy = rng.uniform(-1, 1, (1000, 2))
    plane = np.column_stack([xy, 0.2 * xy[:, 0] - 0.1 * xy[:, 1] + 2.0 + 1e-3 * rng.standard_normal(1000)])
    plane[:400] += rng.uniform(-0.5, 0.5, (400, 3))
    res = ransac(plane, PlaneModel(), residual_threshold=5e-3, rng=2)
    assert res.params is not None
    n = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])
    assert abs(abs(res.params[:3] @ n) - 1) < 1e-4
    assert res.inliers[400:].mean() > 0.97
    assert res.inliers[:400].mean() < 0.05
    assert 16 < res.n_trials < 1000
    assert required_trials(0.5, 4, 0.99) == pytest.approx(math.log(0.01) / math.log(1 - 0.5**4))
    assert required_trials(0.0, 4, 0.99) == math.inf


def test_tangent_cone_of_an_off_axis_sphere():
    for center in ([0.0, 0.0, 0.5], [0.15, -0.1, 0.6], [0.6, 0.3, 1.5]):
        c = np.array(center)
        mask = np.isfinite(sphere_depth(K, c, 0.04))
        axis, alpha = tangent_cone(mask_outline(mask), K, start_px=tuple(K.project(c)))
        assert axis == pytest.approx(c / np.linalg.norm(c), abs=2e-3)
        # outline pixel centers sit within a pixel inside the true silhouette
        true_alpha = math.asin(0.04 / np.linalg.norm(c))
        assert -1.2 / K.fx < alpha - true_alpha < 0.3 / K.fx


def _sphere_mask_and_points(center: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    z = sphere_depth(K, center, radius)
    v, u = np.nonzero(np.isfinite(z))
    return np.isfinite(z), K.backproject(u.astype(float), v.astype(float), z[v, u])


def test_the_least_squares_silhouette_fit_is_not_moved_by_a_generously_drawn_stretch():
    # A mask drawn 3 px beyond the apple along a fifth of its outline (as a hand or a coarse
    # detector draws it): the enclosing cone reads that stretch, the least-squares cone averages it.
    c, r = np.array([0.03, 0.02, 0.6]), 0.04
    mask, pts = _sphere_mask_and_points(c, r)
    u0, v0 = K.project(c)
    vv, uu = np.mgrid[0:K.height, 0:K.width]
    angle = np.arctan2(vv - v0, uu - u0)
    grown = np.hypot(uu - u0, vv - v0) <= K.fx * r / math.sqrt(c @ c - r * r) + 3.0
    drawn = mask | (grown & (np.abs(angle) < math.pi / 5))
    outline = mask_outline(drawn)
    start = (float(u0), float(v0))
    enclosing = perspective_circle(outline, pts, K, start_px=start)
    fitted = perspective_circle(outline, pts, K, start_px=start, fit="least_squares")
    exact = perspective_circle(mask_outline(mask), pts, K, start_px=start, fit="least_squares")
    px_m = np.linalg.norm(c) / K.fx
    assert abs(exact.radius_m - r) < 0.6 * px_m  # a whole sphere's outline: both fits agree with the truth
    assert enclosing.radius_m - r > 1.0 * px_m  # the drawn stretch widens the enclosing cone
    assert abs(fitted.radius_m - r) < 0.5 * (enclosing.radius_m - r)
    with pytest.raises(InputError, match="fit must be one of"):
        perspective_circle(outline, pts, K, start_px=start, fit="median")
    with pytest.raises(ConfigError, match="silhouette_fit"):
        GeometryConfig(silhouette_fit="median")


def test_a_quantile_cone_is_not_set_by_a_noisy_outlines_largest_bumps():
    # A detector's outline bumps out here and there (two spikes of 3 px on a sphere's outline):
    # the enclosing cone reads the larger, the cone at the 0.9 quantile of the points' distances
    # from the least-squares axis the outline itself.
    c, r = np.array([-0.05, 0.03, 0.9]), 0.04
    mask, pts = _sphere_mask_and_points(c, r)
    u0, v0 = K.project(c)
    rpx = K.fx * r / math.sqrt(c @ c - r * r)
    vv, uu = np.mgrid[0:K.height, 0:K.width]
    bumpy = mask.copy()
    for angle in (0.3, 3.0):
        bu, bv = u0 + (rpx + 1.0) * math.cos(angle), v0 + (rpx + 1.0) * math.sin(angle)
        bumpy |= np.hypot(uu - bu, vv - bv) <= 2.0
    start = (float(u0), float(v0))
    px_m = np.linalg.norm(c) / K.fx
    enclosing = perspective_circle(mask_outline(bumpy), pts, K, start_px=start)
    quantile = perspective_circle(mask_outline(bumpy), pts, K, start_px=start, radius_quantile=0.9)
    clean = perspective_circle(mask_outline(mask), pts, K, start_px=start, radius_quantile=0.9)
    assert enclosing.radius_m - r > 1.5 * px_m
    assert abs(quantile.radius_m - r) < 0.3 * px_m
    assert abs(clean.radius_m - r) < 0.3 * px_m
    with pytest.raises(ConfigError, match="detector_radius_quantile"):
        GeometryConfig(detector_radius_quantile=0.3)


def test_a_quantile_cone_leaves_out_the_image_border_that_cuts_an_apple():
    # An apple whose centre lies 10 px inside the image's left edge: the outline runs along that
    # edge, which is the image's cut, not the apple's outline.
    r, z0 = 0.04, 0.9
    c = np.array([(10.0 - K.cx) * z0 / K.fx, 0.01, z0])
    mask, pts = _sphere_mask_and_points(c, r)
    u0, v0 = K.project(c)
    cone = perspective_circle(mask_outline(mask), pts, K, start_px=(float(u0), float(v0)), radius_quantile=0.9)
    assert abs(cone.radius_m - r) < 0.3 * np.linalg.norm(c) / K.fx


@pytest.mark.parametrize("center", [(0.03, 0.02, 0.6), (-0.1, 0.05, 1.2)])
@pytest.mark.parametrize("cut", [0.0, -0.3])
def test_an_arc_fit_through_pixel_centres_is_widened_onto_the_outline(center, cut):
    # A leaf's straight edge hides the right half of a sphere (or more): the arc fit through the
    # visible silhouette's pixel centres lies half a pixel inside the outline unless widened.
    c, r = np.array(center), 0.04
    full = np.isfinite(sphere_depth(K, c, r))
    u0, v0 = K.project(c)
    _, uu = np.mgrid[0:K.height, 0:K.width]
    edge_u = u0 + cut * K.fx * r / math.sqrt(c @ c - r * r)
    mask = full & (uu < edge_u)
    z = sphere_depth(K, c, r)
    v, u = np.nonzero(mask)
    pts = K.backproject(u.astype(float), v.astype(float), z[v, u])
    outline = mask_outline(mask)
    own = outline[:, 0] < edge_u - 1.0  # the occluder's edge is no silhouette
    px_m = np.linalg.norm(c) / K.fx
    plain = perspective_circle(outline, pts, K, start_px=(float(u0), float(v0)), silhouette=own)
    widened = perspective_circle(outline, pts, K, start_px=(float(u0), float(v0)), silhouette=own,
                                 fit_edge_px=0.5)
    assert np.isfinite(widened.arc_sigma_per_px)  # sized by the arc, not by the visible patch
    assert abs(widened.radius_m - r) < 0.25 * px_m
    assert plain.radius_m - r < -0.25 * px_m


def test_lift_to_sphere_hits_and_misses():
    c, r = np.array([0.0, 0.0, 1.0]), 0.1
    rays = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0]])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    pts, hit = lift_to_sphere(rays, c, r)
    assert hit.tolist() == [True, False]
    assert pts[0] == pytest.approx([0, 0, 0.9])
    assert np.linalg.norm(pts[1] - c) == pytest.approx(r)  # closest sphere point to the missing ray
    assert pts[1][0] > 0
    assert pts[1][2] < 1.0


def test_noisy_keypoints_are_lifted_nearer_their_true_points_than_by_ray_intersection():
    """Keypoints spread evenly over an apple's visible surface at 0.6 m, off by 7 % of its image radius."""
    rng = np.random.default_rng(3)
    c, r, sigma_r = np.array([0.05, -0.03, 0.6]), 0.04, 0.07
    d = rng.normal(size=(6000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    truth = c + r * d
    truth = truth[np.einsum("ij,ij->i", d, truth) < 0]  # the surface that faces the camera
    seen = K.project(truth)
    r_px = K.fx * r / np.linalg.norm(c)
    noisy = seen + rng.normal(scale=sigma_r * r_px, size=seen.shape)
    rays = K.rays(noisy[:, 0], noisy[:, 1])

    def angle_deg(points: np.ndarray) -> np.ndarray:
        a, b = points - c, truth - c
        cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        deg: np.ndarray = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        return deg

    ray_err = angle_deg(lift_to_sphere(rays, c, r)[0])
    noisy_err = angle_deg(lift_noisy(rays, c, r, sigma_r))
    assert noisy_err.mean() < 0.95 * ray_err.mean()
    assert np.sqrt(np.mean(noisy_err**2)) < 0.95 * np.sqrt(np.mean(ray_err**2))
    # The gain is at the limb, where a pixel moves the ray's front intersection far in depth.
    from_camera = np.degrees(np.arccos(np.clip((c - truth) @ (c / np.linalg.norm(c)) / r, -1.0, 1.0)))
    limb = from_camera > 70.0
    assert noisy_err[limb].mean() < 0.85 * ray_err[limb].mean()
    # Nearly exact keypoints away from the limb are lifted where their rays meet the sphere.
    exact = K.rays(seen[:, 0], seen[:, 1])
    central = from_camera < 45.0
    assert np.abs(lift_noisy(exact[central], c, r, 0.005) - truth[central]).max() < 3e-4
    with pytest.raises(ConfigError, match="keypoint_sigma_r"):
        GeometryConfig(keypoint_sigma_r=-0.1)
    # A keypoint far off the apple's disc lands on its limb, on the keypoint's side.
    u0, v0 = K.project(c)
    (off,) = lift_noisy(K.rays(np.array([u0 + 300.0]), np.array([v0])), c, r, sigma_r)
    assert np.linalg.norm(off - c) == pytest.approx(r)
    assert (off - c) @ (c / np.linalg.norm(c)) == pytest.approx(0.0, abs=1e-3 * r)
    assert off[0] > c[0]


def test_thesis_theta_convention():
    def kp(stem, left, right):
        return np.array([[*stem, 1.0], [*left, 1.0], [*right, 1.0]])
    assert thesis_theta(kp((100, 50), (90, 150), (110, 150))) == pytest.approx(0.0)  # upright
    assert thesis_theta(kp((150, 100), (90, 90), (90, 110))) == pytest.approx(math.pi / 2)  # stem to the right
    assert thesis_theta(kp((100, 150), (90, 50), (110, 50))) == pytest.approx(math.pi)  # upside down
    hidden = kp((150, 100), (90, 90), (90, 110))
    hidden[0, 2] = 0.0
    assert thesis_theta(hidden) == 0.0
    assert thesis_theta(None) == 0.0


def test_statistical_outliers_and_ply(tmp_path):
    import open3d as o3d

    p = cap(np.random.default_rng(7), 1000, 60)
    far = np.array([[0.5, 0.5, 2.0], [-0.4, 0.2, 0.3]])
    keep = statistical_outliers(np.concatenate([p, far]))
    assert not keep[-2:].any()
    assert keep[:-2].mean() > 0.9
    path = save_ply(tmp_path / "cloud.ply", p)
    back = np.asarray(o3d.io.read_point_cloud(path).points)
    assert back == pytest.approx(p)


def test_estimate_points_uses_the_configured_prior_and_noise():
    from applefit.estimate import estimate_points

    p = cap(np.random.default_rng(8), 1500, 50, sigma=0.001)
    p[:100] = np.nan  # invalid points are dropped, not fatal
    fit = estimate_points(p)
    assert fit.status == "ok"
    assert fit.radius == pytest.approx(RADIUS, abs=1e-3)
    assert estimate_points(p, radius_max_m=0.03).status == "radius_at_max"
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        estimate_points(np.zeros((10, 2)))
