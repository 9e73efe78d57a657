"""estimate_apples: from depth, intrinsics and masks to one result per apple.

Per apple: the thesis circle (exact formulas), the perspective-correct circle, a robust
sphere fit on the mask's back-projected depth, a recommended estimate that weights the
sphere and the perspective-correct circle by their expected variances, and the stem axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.config import from_mapping
from applefit.errors import InputError
from applefit.geometry.axis import axis_status, stem_axis, thesis_theta
from applefit.geometry.circle import (CircleEstimate, caliper_circle, enclosing_circle_px, mask_outline, perspective_circle,
                                      thesis_circle)
from applefit.geometry.cloud import (backproject, depth_gate, depth_to_metres, erode, mask_pixels,
                                     statistical_outliers)
from applefit.geometry.config import GeometryConfig
from applefit.geometry.sphere import SphereFit, expected_radius_sigma, fit_sphere
from applefit.result import AppleEstimate

#: Occlusion-aware inflation of the circle's expected error (see _circle_sigma).
_FULL_FILL = 0.85


def _config(options: dict[str, Any]) -> GeometryConfig:
    cfg = options.pop("config", None)
    if cfg is None:
        cfg = GeometryConfig()
    elif not isinstance(cfg, GeometryConfig):
        raise InputError(f"config must be a GeometryConfig, got {type(cfg).__name__}")
    if not options:
        return cfg
    from dataclasses import asdict

    return from_mapping(GeometryConfig, {**asdict(cfg), **options}, where="estimate_apples options")


def _check_depth(depth: Any, intrinsics: Any, depth_scale: float) -> np.ndarray:
    if not isinstance(intrinsics, CameraIntrinsics):
        raise InputError(f"intrinsics must be an applefit.CameraIntrinsics, got {type(intrinsics).__name__}")
    if not isinstance(depth, np.ndarray):
        depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth must be a 2-D (H, W) image, got shape {depth.shape}")
    if depth.dtype == bool or not (np.issubdtype(depth.dtype, np.integer) or np.issubdtype(depth.dtype, np.floating)):
        raise InputError(f"depth must be uint16 (units of depth_scale) or float (metres), got dtype {depth.dtype}")
    if depth.shape != intrinsics.shape:
        raise InputError(f"depth shape {depth.shape} does not match the intrinsics' image size "
                         f"(height, width) = {intrinsics.shape}")
    if not (isinstance(depth_scale, (int, float, np.floating)) and math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth_scale must be a finite number > 0, got {depth_scale!r}")
    return depth


def _check_masks(masks: Any, shape: tuple[int, int]) -> np.ndarray:
    if isinstance(masks, (list, tuple)):
        arrays = [np.asarray(m) for m in masks]
        for i, m in enumerate(arrays):
            if m.shape != shape:
                raise InputError(f"masks[{i}] has shape {m.shape}, expected the depth's {shape}")
        stack = np.stack(arrays) if arrays else np.zeros((0, *shape), bool)
    else:
        stack = np.asarray(masks)
        if stack.ndim == 2:
            raise InputError(f"masks must be (N, H, W) or a list of (H, W) arrays, got one 2-D array {stack.shape}; "
                             "use masks[None] for a single mask")
        if stack.ndim != 3 or stack.shape[1:] != shape:
            raise InputError(f"masks must be (N, H, W) with (H, W) = depth shape {shape}, got {stack.shape}")
    if stack.dtype != bool:
        if not np.issubdtype(stack.dtype, np.integer):
            raise InputError(f"masks must be bool (or integer 0/1), got dtype {stack.dtype}")
        stack = stack != 0
    return stack


def _check_keypoints(keypoints: Any, n: int) -> np.ndarray | None:
    if keypoints is None:
        return None
    kp = np.asarray(keypoints)
    if not (np.issubdtype(kp.dtype, np.floating) or np.issubdtype(kp.dtype, np.integer)):
        raise InputError(f"keypoints must be numeric (N, 3, 3), got dtype {kp.dtype}")
    if kp.shape != (n, 3, 3):
        raise InputError(f"keypoints must have shape (N, 3, 3) = ({n}, 3, 3) (rows stem, base_left, base_right; "
                         f"columns u, v, confidence), got {kp.shape}")
    return kp.astype(float)


def _touches_border(mask: np.ndarray, margin: int) -> bool:
    m = max(int(margin), 1)
    return bool(mask[:m].any() or mask[-m:].any() or mask[:, :m].any() or mask[:, -m:].any())


def _cap_angle_deg(points: np.ndarray, center: np.ndarray) -> float:
    """Half-angle of the visible cap seen from the center (98th percentile, robust to stray points)."""
    d = points - center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    view = -center / np.linalg.norm(center)
    ang = np.degrees(np.arccos(np.clip(d @ view, -1.0, 1.0)))
    return float(np.percentile(ang, 98))


def _silhouette_sigma(circle: CircleEstimate, *, fill: float, n_eff: float, cfg: GeometryConfig,
                      focal_px: float) -> float:
    """Expected 1-sigma radius error of a silhouette estimate (circle or caliper), metres.

    Edge: R = D sin(alpha) with alpha from a few extreme outline pixels, each off by about
    mask_edge_sigma_px. Depth: D is a median of n_eff independent depth samples. Shape: real
    fruit are not spheres (shape_sigma_silhouette of R). Occlusion: a mask that fills less of
    its enclosing circle than a whole apple (about 0.85) may have lost its extremes (mildly:
    leaves rarely hide all of them; measured with `applefit bench accuracy`).
    """
    d = float(np.linalg.norm(circle.center))
    r = circle.radius_m
    edge = d * cfg.mask_edge_sigma_px / focal_px
    depth = r * cfg.noise.sigma_z_m(d) / d / math.sqrt(max(n_eff, 1.0)) * 1.25
    shape = cfg.shape_sigma_silhouette * r
    occl = r * max(0.0, _FULL_FILL - fill) * 0.15
    return math.sqrt(edge * edge + depth * depth + shape * shape + occl * occl)


def _sphere_sigma(sphere: SphereFit, cfg: GeometryConfig, cap_angle_deg: float, expected: float,
                  fill: float) -> float:
    """Expected 1-sigma radius error of the sphere fit (metres).

    The larger of the fit's own covariance and ``expected`` (the spread a fit would have at the
    silhouette's sphere: range, cap and noise, not the fit's own possibly shrunken solution),
    plus shape, weak consensus and implausible cap terms.
    """
    ls = max(sphere.radius_sigma_m, expected) if np.isfinite(expected) else sphere.radius_sigma_m
    shape = cfg.shape_sigma_sphere * sphere.radius
    low_inliers = max(0.0, 0.7 - sphere.inlier_ratio) * sphere.radius  # a poor consensus is distrusted
    # A camera sees less than a hemisphere: a fitted cap wider than 90 degrees means the sphere
    # shrank into the noise.
    too_wide = max(0.0, (cap_angle_deg - 90.0) / 30.0) * sphere.radius if np.isfinite(cap_angle_deg) else 0.0
    # Occluders leave mixed (flying) depth pixels along their edges inside the mask.
    occl = sphere.radius * max(0.0, _FULL_FILL - fill) * 0.5 if np.isfinite(fill) else 0.0
    return math.sqrt(ls * ls + shape * shape + low_inliers**2 + too_wide**2 + occl * occl)


def _recommend(out: AppleEstimate, sphere: SphereFit | None, sil: CircleEstimate, sil_name: str,
               sil_sigma: float, border: bool, cfg: GeometryConfig, expected: float) -> None:
    """Inverse-variance weighting of the sphere fit and the silhouette estimate (caliper or circle)."""
    s_ok = sphere is not None and sphere.ok and np.isfinite(sphere.radius_sigma_m)
    c_ok = np.isfinite(sil.radius_m) and np.isfinite(sil_sigma)
    s_sig = _sphere_sigma(sphere, cfg, out.cap_angle_deg, expected, out.mask_fill) if s_ok else math.nan
    if s_ok:
        out.sphere_radius_sigma = s_sig
    if s_ok and c_ok and sphere.status != "ok":
        # A sphere held at the prior's bound is a constraint, not a measurement: the silhouette decides.
        out.center, out.radius, out.radius_sigma = sil.center.copy(), sil.radius_m, sil_sigma
        out.method = sil_name
        out.method_reason = (f"sphere fit wanted {sphere.unconstrained_radius_m * 1e3:.1f} mm, outside the prior "
                             f"({sphere.status}); {sil_name} {sil.radius_m * 1e3:.1f}+-{sil_sigma * 1e3:.1f} mm")
        return
    if s_ok and c_ok and abs(sphere.radius - sil.radius_m) > cfg.max_disagreement_sigma * math.hypot(s_sig, sil_sigma):
        out.center, out.radius, out.radius_sigma = sil.center.copy(), sil.radius_m, sil_sigma
        out.method = sil_name
        out.method_reason = (f"sphere {sphere.radius * 1e3:.1f}+-{s_sig * 1e3:.1f} mm disagrees with {sil_name} "
                             f"{sil.radius_m * 1e3:.1f}+-{sil_sigma * 1e3:.1f} mm by more than "
                             f"{cfg.max_disagreement_sigma:g} sigma: sphere dropped (occlusion or stray depth)")
        return
    if s_ok and c_ok:
        ws, wc = 1.0 / max(s_sig, 1e-5) ** 2, 1.0 / max(sil_sigma, 1e-5) ** 2
        w = ws / (ws + wc)
        out.center = w * sphere.center + (1 - w) * sil.center
        out.radius = float(w * sphere.radius + (1 - w) * sil.radius_m)
        # The two share the fruit's shape error: do not claim the independent-errors gain for that part.
        shape = min(cfg.shape_sigma_silhouette, cfg.shape_sigma_sphere) * out.radius
        out.radius_sigma = float(math.sqrt(1.0 / (ws + wc) + shape * shape * 0.5))
        out.method = "weighted"
        gap = abs(sphere.radius - sil.radius_m) / math.sqrt(s_sig**2 + sil_sigma**2)
        out.method_reason = (f"inverse variance: sphere {sphere.radius * 1e3:.1f}+-{s_sig * 1e3:.1f} mm "
                             f"(cap {out.cap_angle_deg:.0f} deg, inliers {sphere.inlier_ratio:.2f}), "
                             f"{sil_name} {sil.radius_m * 1e3:.1f}+-{sil_sigma * 1e3:.1f} mm; "
                             f"sphere weight {w:.2f}; they differ by {gap:.1f} sigma")
    elif s_ok:
        out.center, out.radius, out.radius_sigma = sphere.center.copy(), sphere.radius, s_sig
        out.method = "sphere"
        out.method_reason = "no silhouette estimate"
    elif c_ok:
        out.center, out.radius, out.radius_sigma = sil.center.copy(), sil.radius_m, sil_sigma
        out.method = sil_name
        out.method_reason = "no sphere fit: " + (sphere.status if sphere is not None else "too few depth points")


def _estimate_one(index: int, mask: np.ndarray, depth_m: np.ndarray, k: CameraIntrinsics,
                  kp: np.ndarray | None, cfg: GeometryConfig) -> AppleEstimate:
    out = AppleEstimate(index=index)
    n_px = int(mask.sum())
    if n_px == 0:
        out.status = "empty_mask"
        return out
    out.touches_border = _touches_border(mask, cfg.border_margin_px)
    # Work on the mask's bounding box (plus the erosion margin): whole-image passes per apple cost
    # more than the fit itself.
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    pad = cfg.edge_erode_px + 1
    y0, x0 = max(int(rows[0]) - pad, 0), max(int(cols[0]) - pad, 0)
    y1, x1 = int(rows[-1]) + pad + 1, int(cols[-1]) + pad + 1
    crop, depth_c = mask[y0:y1, x0:x1], depth_m[y0:y1, x0:x1]
    cu, cv_, crad = enclosing_circle_px(crop)
    out.circle_px = (cu + x0, cv_ + y0, crad)
    if n_px < cfg.min_mask_px:
        out.status = "tiny_mask"
        return out
    thesis = thesis_circle(crop, depth_c, k, circle_px=out.circle_px)
    if not np.isfinite(thesis.radius_m):
        out.status = "no_valid_depth"
        return out
    out.circle_center, out.circle_radius = thesis.center, thesis.radius_m

    # Points: eroded mask (flying pixels sit on the edge) when enough survive, then a depth gate.
    u, v, z = mask_pixels(crop, depth_c)
    if cfg.edge_erode_px > 0:
        inner = erode(crop, cfg.edge_erode_px)
        ui, vi, zi = mask_pixels(inner, depth_c)
        if len(zi) >= cfg.min_points:
            u, v, z = ui, vi, zi
    if len(z) < cfg.min_circle_points:
        out.status = "too_few_points"
        return out
    u, v = u + x0, v + y0
    noise = cfg.noise
    z_med = float(np.median(z))
    keep = depth_gate(z, half_width_m=cfg.radius_max_m + cfg.depth_gate_sigma * noise.sigma_z_m(z_med))
    pts = backproject(u[keep], v[keep], z[keep], k)
    if cfg.statistical_outlier_removal and len(pts) > cfg.min_points:
        pts = pts[statistical_outliers(pts, neighbors=cfg.sor_neighbors, std_ratio=cfg.sor_std_ratio)]
    out.n_points = len(pts)

    outline = mask_outline(crop) + np.array([x0, y0], np.float32)
    fill = n_px / max(math.pi * out.circle_px[2] ** 2, 1.0)
    out.mask_fill = float(fill)
    n_eff = max(len(pts) / cfg.noise_correlation_px, 1.0)
    pc = perspective_circle(outline, pts, k, start_px=out.circle_px[:2], edge_px=cfg.circle_edge_px)
    out.circle_pc_center, out.circle_pc_radius = pc.center, pc.radius_m
    sil, sil_name = pc, "circle_pc"
    if np.isfinite(pc.radius_m):
        cone = pc.center / np.linalg.norm(pc.center)
        stem = None
        if kp is not None:
            stem, _, _, _ = stem_axis(kp, k, pc.center, pc.radius_m)
            out.caliper_axis_source = "keypoints" if stem is not None else "none"
        if stem is None and cfg.assume_stem_up:
            stem, out.caliper_axis_source = np.array([0.0, -1.0, 0.0]), "assumed_up"
        if stem is not None:
            cal = caliper_circle(outline, pts, k, cone_axis=cone, stem_axis=stem, edge_px=cfg.caliper_edge_px)
            out.caliper_center, out.caliper_radius = cal.center, cal.radius_m
            if not np.isfinite(cal.radius_m):
                out.caliper_axis_source = "none"
            # The caliper needs both sides of the fruit across the axis: on an occluded mask (low fill)
            # the enclosing circle, which keeps any surviving extremes, is the safer silhouette. A
            # round silhouette (caliper within caliper_min_gain of the circle) is measured better
            # by the circle, which uses every direction.
            gain = (pc.radius_m - cal.radius_m) / pc.radius_m
            if np.isfinite(cal.radius_m) and fill >= cfg.caliper_min_fill and gain >= cfg.caliper_min_gain:
                sil, sil_name = cal, "caliper"
    sil_sigma = (_silhouette_sigma(sil, fill=fill, n_eff=n_eff, cfg=cfg, focal_px=k.fx)
                 if np.isfinite(sil.radius_m) else math.nan)

    sphere: SphereFit | None = None
    if len(pts) >= cfg.min_points:
        fit_pts = pts
        rng = np.random.default_rng(cfg.seed + index)
        if len(pts) > cfg.max_refine_points:
            fit_pts = pts[rng.choice(len(pts), cfg.max_refine_points, replace=False)]
        threshold = max(cfg.inlier_min_m, cfg.inlier_sigma * noise.sigma_z_m(z_med))
        sphere = fit_sphere(fit_pts, radius_min_m=cfg.radius_min_m, radius_max_m=cfg.radius_max_m,
                            inlier_threshold_m=threshold, max_trials=cfg.ransac_max_trials,
                            stop_probability=cfg.ransac_stop_probability, batch_size=cfg.ransac_batch,
                            refine_iterations=cfg.refine_iterations, max_ransac_points=cfg.max_points,
                            residual=cfg.residual, covariance_inflation=len(fit_pts) / n_eff,
                            noise_sigma_m=noise.sigma_z_m(z_med), rng=rng)
        if sphere.ok:
            out.sphere_center, out.sphere_radius = sphere.center.copy(), sphere.radius
            out.sphere_rms_m = sphere.rms_m
            out.inlier_ratio = sphere.inlier_ratio
            out.cap_angle_deg = _cap_angle_deg(fit_pts[sphere.inliers], sphere.center)
            out.disagreement_m = sphere.radius - thesis.radius_m
        out.sphere_status = sphere.status

    expected = math.nan
    if sphere is not None and sphere.ok and np.isfinite(sil.radius_m):
        # How precise a sphere fit can be here, judged at the silhouette's sphere (not the fit's own).
        expected = expected_radius_sigma(fit_pts, np.concatenate([sil.center, [sil.radius_m]]),
                                         noise_sigma_m=noise.sigma_z_m(z_med),
                                         covariance_inflation=len(fit_pts) / n_eff)
    if out.touches_border and np.isfinite(pc.radius_m):
        # A mask cut by the image border has a truncated silhouette: the caliper is meaningless and
        # the circle may have lost up to the depth of the cut (how far its circle leaves the image).
        cu, cv_, crad = out.circle_px
        inside = min(cu + 0.5, k.width - 0.5 - cu, cv_ + 0.5, k.height - 0.5 - cv_)
        cut_m = max(crad - inside, 0.0) * float(np.linalg.norm(pc.center)) / k.fx
        sil, sil_name = pc, "circle_pc"
        sil_sigma = math.hypot(_silhouette_sigma(pc, fill=1.0, n_eff=n_eff, cfg=cfg, focal_px=k.fx), cut_m)
    _recommend(out, sphere, sil, sil_name, sil_sigma, out.touches_border, cfg, expected)
    if sphere is None:
        out.status = "too_few_points"
    elif not sphere.ok:
        out.status = "sphere_failed"
    elif out.touches_border:
        out.status = "touches_border"
    if not np.isfinite(out.radius) and out.status == "ok":
        out.status = "no_estimate"

    out.theta = thesis_theta(kp)
    if kp is not None and np.isfinite(out.radius):
        out.axis, out.axis_status, out.stem_point, out.base_point = stem_axis(kp, k, out.center, out.radius)
    elif kp is not None:
        out.axis_status = axis_status(kp)
    return out


def estimate_apples(depth: Any, intrinsics: CameraIntrinsics, masks: Any, keypoints: Any = None,
                    depth_scale: float = 0.001, **options: Any) -> list[AppleEstimate]:
    """Measure every masked apple; one :class:`AppleEstimate` per mask, in mask order.

    ``depth``: (H, W) uint16 in units of ``depth_scale`` metres, or float metres; 0/NaN/inf are
    invalid. ``masks``: (N, H, W) bool or a list of (H, W) bool. ``keypoints``: None or (N, 3, 3)
    rows stem, base_left, base_right, columns u, v, confidence (<= 0: not visible).
    ``options``: any :class:`~applefit.geometry.config.GeometryConfig` field, or ``config=``.
    Bad arguments raise :class:`~applefit.errors.InputError`; a bad apple gets a ``status``.
    """
    cfg = _config(dict(options))
    depth = _check_depth(depth, intrinsics, depth_scale)
    stack = _check_masks(masks, intrinsics.shape)
    kps = _check_keypoints(keypoints, len(stack))
    depth_m = depth_to_metres(depth, depth_scale)
    return [_estimate_one(i, stack[i], depth_m, intrinsics, None if kps is None else kps[i], cfg)
            for i in range(len(stack))]


def estimate_points(points_m: Sequence[float] | np.ndarray, **options: Any) -> SphereFit:
    """Robust sphere fit of an (N, 3) cloud with the configured prior and a noise-following threshold."""
    cfg = _config(dict(options))
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must be (N, 3), got {pts.shape}")
    pts = pts[np.isfinite(pts).all(axis=1)]
    z = float(np.median(pts[:, 2])) if len(pts) else 1.0
    threshold = max(cfg.inlier_min_m, cfg.inlier_sigma * cfg.noise.sigma_z_m(z))
    return fit_sphere(pts, radius_min_m=cfg.radius_min_m, radius_max_m=cfg.radius_max_m, inlier_threshold_m=threshold,
                      max_trials=cfg.ransac_max_trials, stop_probability=cfg.ransac_stop_probability,
                      batch_size=cfg.ransac_batch, refine_iterations=cfg.refine_iterations,
                      max_ransac_points=cfg.max_points, residual=cfg.residual, rng=cfg.seed)
