"""estimate_apples: from depth, intrinsics and masks to one result per apple; estimate_points for a bare cloud.

Per apple (:func:`_estimate_one`): the thesis circle (exact formulas), a robust sphere fit on the
mask's back-projected depth, the perspective-correct circle and the caliper width across the stem
axis (on the outline without any part of a detector's mask that lies off the sphere: a
neighbour), the recommended estimate that weights the sphere and a silhouette estimate (caliper or
circle) by their expected variances (:func:`~applefit.estimate.fusion.recommend`), and the stem axis.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.errors import InputError
from applefit.estimate.checks import check_depth, check_keypoints, check_masks, check_rgb, geometry_config
from applefit.estimate.fusion import recommend
from applefit.geometry.axis import axis_status, stem_axis, thesis_theta
from applefit.geometry.circle import (
    CircleEstimate,
    caliper_circle,
    enclosing_circle_px,
    mask_outline,
    perspective_circle,
    thesis_circle,
)
from applefit.geometry.cloud import backproject, depth_gate, depth_to_metres, erode, mask_pixels, statistical_outliers
from applefit.geometry.config import GeometryConfig
from applefit.geometry.grabcut import grabcut_mask
from applefit.geometry.leak import beyond_sphere, without_leak
from applefit.geometry.outline import EDGE_SIGMA_PX, refine_outline
from applefit.geometry.sphere import SphereFit, expected_radius_sigma, fit_sphere
from applefit.geometry.uncertainty import silhouette_sigma, sphere_sigma
from applefit.results import AppleEstimate, AppleStatus, CaliperAxisSource, Method, SphereStatus

#: A mask's pixels count as a neighbour's when they lie farther outside the apple's sphere than this
#: share of its radius and this many depth-noise sigmas (applefit.geometry.leak).
LEAK_RADIUS_SHARE = 0.3
LEAK_NOISE_SIGMA = 3.0
#: ... and only when the rest keeps at least this share of the mask (else the sphere is in doubt).
LEAK_MIN_KEPT = 0.5
#: How far (px) a circle fitted through a mask's boundary pixel centres lies inside the mask's
#: outline on average: half a pixel (the extremes, which the enclosing circle reads, reach it).
PIXEL_CENTRE_INSET_PX = 0.5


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


def _nearer_the_sphere(caliper: CircleEstimate, circle: CircleEstimate, sphere: SphereFit | None,
                       sphere_sigma_m: float) -> tuple[CircleEstimate, Method, bool]:
    """Of two silhouette estimates that cannot both be right, the one nearer the sphere fit, and whether it decided.

    The sphere decides only when it can tell them apart (its 1-sigma ``sphere_sigma_m`` under
    half their difference; NaN never does); otherwise the circle, which uses every direction, is kept.
    """
    if sphere is None or not sphere.ok or not sphere_sigma_m < 0.5 * abs(caliper.radius_m - circle.radius_m):
        return circle, Method.CIRCLE_PC, False
    if abs(caliper.radius_m - sphere.radius) < abs(circle.radius_m - sphere.radius):
        return caliper, Method.CALIPER, True
    return circle, Method.CIRCLE_PC, True


def _estimate_one(index: int, mask: np.ndarray, depth: np.ndarray, depth_scale: float, k: CameraIntrinsics,
                  kp: np.ndarray | None, cfg: GeometryConfig, *, rgb: np.ndarray | None = None) -> AppleEstimate:
    out = AppleEstimate(index=index)
    n_px = int(mask.sum())
    if n_px == 0:
        out.status = AppleStatus.EMPTY_MASK
        return out
    out.touches_border = _touches_border(mask, cfg.border_margin_px)
    # Work on the mask's bounding box (plus the erosion margin): whole-image passes per apple cost
    # more than the fit itself.
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    # The refinement looks refine_search_px beyond the mask, and its colour model a few pixels more.
    pad = max(cfg.edge_erode_px + 1, int(math.ceil(cfg.refine_search_px)) + 8 if cfg.refine_outline else 0)
    y0, x0 = max(int(rows[0]) - pad, 0), max(int(cols[0]) - pad, 0)
    y1, x1 = int(rows[-1]) + pad + 1, int(cols[-1]) + pad + 1
    # Metres (NaN invalid) for the window only: converting the whole image costs more than the windows.
    crop, depth_c = mask[y0:y1, x0:x1], depth_to_metres(depth[y0:y1, x0:x1], depth_scale)
    cu, cv_, crad = enclosing_circle_px(crop)
    out.circle_px = (cu + x0, cv_ + y0, crad)
    if n_px < cfg.min_mask_px:
        out.status = AppleStatus.TINY_MASK
        return out
    thesis = thesis_circle(crop, depth_c, k, circle_px=out.circle_px)
    if not np.isfinite(thesis.radius_m):
        out.status = AppleStatus.NO_VALID_DEPTH
        return out
    out.circle_center, out.circle_radius = thesis.center, thesis.radius_m

    rgb_c = None if rgb is None else rgb[y0:y1, x0:x1]
    notes: list[str] = []

    def outline_of(apple: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray,
                                               tuple[float, float, float]]:
        """Outline points (image px), silhouette labels, the apple's own pixels, (circle, caliper, fit) edge px."""
        nonlocal cfg
        # Boundary pixel centres: the extremes reach the true outline, a fit through all of them
        # lies half a pixel inside it.
        pixel_centres = (cfg.circle_edge_px, cfg.caliper_edge_px, PIXEL_CENTRE_INSET_PX)
        if not cfg.refine_outline:
            return mask_outline(apple) + np.array([x0, y0], np.float32), None, apple, pixel_centres
        # A mask declared exact is checked against its colour edges: a hand-drawn one, or a
        # detector's passed without its sigma, would otherwise be read to its last bump.
        refined = refine_outline(apple, rgb=rgb_c, depth_m=depth_c, search_px=cfg.refine_search_px,
                                 mask_sigma_px=cfg.mask_edge_sigma_px, smooth_px=cfg.outline_smooth_px,
                                 exact_max_scatter_px=cfg.exact_mask_max_scatter_px,
                                 contradicted_sigma_px=cfg.contradicted_mask_sigma_px,
                                 origin_px=(x0, y0), image_shape=k.shape)
        if refined.scatter is not None:
            out.edge_scatter_px = refined.scatter.spread_px
        if refined.mask_sigma_px != cfg.mask_edge_sigma_px and refined.scatter is not None:
            # Measured from here on (the fusion's sigmas, the cuts) as the approximate mask it is.
            cfg = dataclasses.replace(cfg, mask_edge_sigma_px=refined.mask_sigma_px)
            notes.append(f"mask declared exact, but its colour edges scatter {refined.scatter.spread_px:.1f} px "
                         f"about its outline: measured as an approximate mask ({cfg.mask_edge_sigma_px:g} px)")
        out.silhouette_share = refined.silhouette_share
        labels = refined.silhouette if cfg.occlusion_aware else None
        if refined.refined:
            out.outline_shift_px, out.edge_support = refined.mean_shift_px, refined.edge_support
            # The apple's own pixels: inside the refined outline (a wide mask's rim is background).
            # Its points lie on the boundary, not on pixel centres: no edge widening.
            return (refined.points_px.astype(np.float32), labels, refined.to_mask(apple.shape, origin_px=(x0, y0)),
                    (0.0, 0.0, 0.0))
        # An outline as precise as the colour edge stays as it is: its pixel centres, as the
        # circle methods take them without refinement.
        return (refined.points_px - 0.5 * refined.normals).astype(np.float32), labels, apple, pixel_centres

    outline, silhouette, region, (circle_edge_px, caliper_edge_px, fit_edge_px) = outline_of(crop)
    out.mask_edge_sigma_px = cfg.mask_edge_sigma_px
    # A detector's mask (less precise than a colour edge), not an exact one: only such a mask is
    # re-cut or cut free of a neighbour.
    approximate = cfg.mask_edge_sigma_px > EDGE_SIGMA_PX
    if rgb_c is not None and cfg.grabcut_band_px > 0 and approximate and out.outline_shift_px < 0.0:
        # The colour edges say the detector's mask is too wide: cut it anew on the colour image and
        # refine the cut. A mask found too narrow is left to the refinement, which grows it (GrabCut
        # makes small far masks smaller still). The thesis circle above keeps the detector's mask,
        # as the thesis measures it.
        cut = grabcut_mask(crop, rgb_c, band_px=cfg.grabcut_band_px)
        if cut is not crop:  # the same mask back (no cut possible): its refinement above stands
            crop = cut
            outline, silhouette, region, (circle_edge_px, caliper_edge_px, fit_edge_px) = outline_of(crop)

    # Points: eroded mask (flying pixels sit on the edge) when enough survive, then a depth gate.
    u, v, z = mask_pixels(region, depth_c)
    if cfg.edge_erode_px > 0:
        inner = erode(region, cfg.edge_erode_px)
        ui, vi, zi = mask_pixels(inner, depth_c)
        if len(zi) >= cfg.min_points:
            u, v, z = ui, vi, zi
    if len(z) < cfg.min_circle_points:
        out.status = AppleStatus.TOO_FEW_POINTS
        return out
    if len(z) < cfg.min_valid_depth_share * max(int(region.sum()), 1):
        # A few valid pixels on a mask that is otherwise without depth are as likely a neighbour's
        # edge (stereo fattening, flying pixels) as this apple: no metric estimate beyond the thesis's.
        out.status = AppleStatus.TOO_FEW_POINTS
        return out
    u, v = u + x0, v + y0
    noise = cfg.noise
    z_med = float(np.median(z))
    keep = depth_gate(z, half_width_m=cfg.radius_max_m + cfg.depth_gate_sigma * noise.sigma_z_m(z_med))
    pts = backproject(u[keep], v[keep], z[keep], k)
    if cfg.statistical_outlier_removal and len(pts) > cfg.min_points:
        pts = pts[statistical_outliers(pts, neighbors=cfg.sor_neighbors, std_ratio=cfg.sor_std_ratio)]
    out.n_points = len(pts)

    fill = n_px / max(math.pi * out.circle_px[2] ** 2, 1.0)
    out.mask_fill = float(fill)
    n_eff = max(len(pts) / cfg.noise_correlation_px, 1.0)

    def expected_at(circle: CircleEstimate) -> float:
        """How precise a sphere fit can be here, judged at ``circle``'s sphere (not the fit's own)."""
        return expected_radius_sigma(fit_pts, np.concatenate([circle.center, [circle.radius_m]]),
                                     noise_sigma_m=noise.sigma_z_m(z_med), covariance_inflation=len(fit_pts) / n_eff)

    sphere: SphereFit | None = None
    if len(pts) >= cfg.min_points:
        fit_pts = pts
        # Seeded by the configuration alone, so an apple's fit does not depend on the other masks or their order.
        rng = np.random.default_rng(cfg.seed)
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

    if cfg.leak_cut and approximate and sphere is not None and sphere.status == SphereStatus.OK:
        # A detector's mask drawn over a neighbour too: outline only the part on this apple's sphere
        # (the fit's consensus). Beyond a share of the radius or the depth noise, whichever is larger.
        threshold = max(LEAK_RADIUS_SHARE * sphere.radius, LEAK_NOISE_SIGMA * noise.sigma_z_m(z_med))
        leak = beyond_sphere(crop, depth_c, k, center_m=sphere.center, radius_m=sphere.radius,
                             threshold_m=threshold, origin_px=(x0, y0))
        if leak.any():
            kept = without_leak(crop, leak)
            if kept.sum() >= LEAK_MIN_KEPT * n_px:
                # The sphere keeps its fit: its consensus already left the neighbour out.
                outline, silhouette, region, (circle_edge_px, caliper_edge_px, fit_edge_px) = outline_of(kept)
                fill = float(kept.sum()) / max(math.pi * enclosing_circle_px(kept)[2] ** 2, 1.0)
                out.mask_fill = fill
                notes.append(f"{100 * leak.sum() / n_px:.0f} % of the mask lies off the apple's sphere "
                             f"(a neighbour): outlined without it")

    pc = perspective_circle(outline, pts, k, start_px=out.circle_px[:2], edge_px=circle_edge_px,
                            silhouette=silhouette, fit=cfg.silhouette_fit, fit_edge_px=fit_edge_px,
                            radius_quantile=cfg.detector_radius_quantile if approximate else 1.0)
    if pc.radius_m > cfg.radius_max_m and np.isfinite(pc.arc_sigma_per_px):
        # A cone fitted through the silhouette points, wider than the radius prior allows any apple:
        # it extrapolated a short or misread arc. The enclosing cone of the outline, what the mask
        # itself shows, is kept when it is narrower.
        patch = perspective_circle(outline, pts, k, start_px=out.circle_px[:2], edge_px=circle_edge_px)
        if patch.radius_m < pc.radius_m:
            notes.append(f"circle fitted through the silhouette {2e3 * pc.radius_m:.0f} mm, wider than the "
                         f"prior's {2e3 * cfg.radius_max_m:.0f} mm: the outline's enclosing circle kept")
            pc = patch
    out.circle_pc_center, out.circle_pc_radius = pc.center, pc.radius_m
    sil, sil_name = pc, Method.CIRCLE_PC
    if np.isfinite(pc.radius_m):
        cone = pc.center / np.linalg.norm(pc.center)
        stem = None
        if kp is not None:
            stem, _, _, _ = stem_axis(kp, k, pc.center, pc.radius_m, sigma_r=cfg.keypoint_sigma_r,
                                      stem_radius_share=cfg.stem_radius_share)
            out.caliper_axis_source = CaliperAxisSource.KEYPOINTS if stem is not None else CaliperAxisSource.NONE
        if stem is None and cfg.assume_stem_up:
            stem, out.caliper_axis_source = np.array([0.0, -1.0, 0.0]), CaliperAxisSource.ASSUMED_UP
        if stem is not None:
            cal = caliper_circle(outline, pts, k, cone_axis=cone, stem_axis=stem, edge_px=caliper_edge_px)
            out.caliper_center, out.caliper_radius = cal.center, cal.radius_m
            if not np.isfinite(cal.radius_m):
                out.caliper_axis_source = CaliperAxisSource.NONE
            # The caliper needs both sides of the fruit across the axis: on an occluded mask (low fill)
            # the enclosing circle, which keeps any surviving extremes, is the safer silhouette. A
            # round silhouette (caliper within caliper_min_gain of the circle) is measured better
            # by the circle, which uses every direction.
            gain = (pc.radius_m - cal.radius_m) / pc.radius_m
            if np.isfinite(cal.radius_m) and fill >= cfg.caliper_min_fill and gain >= cfg.caliper_min_gain:
                if gain <= cfg.caliper_max_gain:
                    sil, sil_name = cal, Method.CALIPER
                else:
                    # Narrower than any apple's shape allows: one of the two read a wrong outline (a
                    # wrong axis, a band between two occluders; or a mask leaking onto a neighbour,
                    # which widens the circle). The sphere, which does not use the outline, decides.
                    judge = (sphere_sigma(sphere, cfg, out.cap_angle_deg, expected_at(pc), fill)
                             if sphere is not None and sphere.ok else math.nan)
                    sil, sil_name, decided = _nearer_the_sphere(cal, pc, sphere, judge)
                    notes.append(f"caliper {100 * gain:.0f} % narrower than circle_pc, more than an apple's shape "
                                 f"allows: {sil_name} kept "
                                 f"({'nearer the sphere' if decided else 'the sphere cannot tell them apart'})")
    support = out.edge_support if np.isfinite(out.edge_support) else 0.0
    sil_sigma = (silhouette_sigma(sil, fill=fill, n_eff=n_eff, cfg=cfg, focal_px=k.fx, edge_support=support)
                 if np.isfinite(sil.radius_m) else math.nan)

    expected = expected_at(sil) if sphere is not None and sphere.ok and np.isfinite(sil.radius_m) else math.nan
    if out.touches_border and np.isfinite(pc.radius_m):
        # A mask cut by the image border has a truncated silhouette: the caliper is meaningless and
        # the enclosing circle may have lost up to the depth of the cut (how far its circle leaves the
        # image). A cone fitted through the silhouette points off the image's edge is not bounded by
        # the cut: its own arc sigma says how well the visible arc pins it down.
        cu, cv_, crad = out.circle_px
        inside = min(cu + 0.5, k.width - 0.5 - cu, cv_ + 0.5, k.height - 0.5 - cv_)
        fitted = np.isfinite(pc.arc_sigma_per_px)
        cut_m = 0.0 if fitted else max(crad - inside, 0.0) * float(np.linalg.norm(pc.center)) / k.fx
        sil, sil_name = pc, Method.CIRCLE_PC
        sil_sigma = math.hypot(silhouette_sigma(pc, fill=1.0, n_eff=n_eff, cfg=cfg, focal_px=k.fx,
                                                edge_support=support), cut_m)
    recommend(out, sphere, sil, sil_name, sil_sigma, cfg, expected)
    if notes:
        out.method_reason = "; ".join([out.method_reason, *notes])
    if sphere is None:
        out.status = AppleStatus.TOO_FEW_POINTS
    elif not sphere.ok:
        out.status = AppleStatus.SPHERE_FAILED
    elif out.touches_border:
        out.status = AppleStatus.TOUCHES_BORDER
    if not np.isfinite(out.radius) and out.status == AppleStatus.OK:
        out.status = AppleStatus.NO_ESTIMATE

    out.theta = thesis_theta(kp)
    if kp is not None and np.isfinite(out.radius):
        out.axis, out.axis_status, out.stem_point, out.base_point = stem_axis(
            kp, k, out.center, out.radius, sigma_r=cfg.keypoint_sigma_r, stem_radius_share=cfg.stem_radius_share)
    elif kp is not None:
        out.axis_status = axis_status(kp)
    return out


def estimate_apples(depth: Any, intrinsics: CameraIntrinsics, masks: Any, keypoints: Any = None,
                    depth_scale: float = 0.001, *, rgb: Any = None, **options: Any) -> list[AppleEstimate]:
    """Measure every masked apple; one :class:`AppleEstimate` per mask, in mask order.

    ``depth``: (H, W) uint16 in units of ``depth_scale`` metres, or float metres; 0/NaN/inf are
    invalid. ``masks``: (N, H, W) bool or a list of (H, W) bool. ``keypoints``: None or (N, 3, 3)
    rows stem, base_left, base_right, columns u, v, confidence (<= 0: not visible). ``rgb``:
    None or the (H, W, 3) uint8 colour image in RGB order, aligned to depth: with it the mask
    outlines are refined on colour and depth, without it on depth alone.
    The masks are taken as exact unless ``mask_edge_sigma_px`` says how far off their outlines are
    (a detector's: about 3 px); with ``rgb``, a mask taken as exact whose colour edges scatter
    about its outline (``exact_mask_max_scatter_px``) is measured as approximate, and its
    ``method_reason`` says so.
    ``options``: any :class:`~applefit.geometry.config.GeometryConfig` field, or ``config=``.
    Bad arguments raise :class:`~applefit.errors.InputError`; a bad apple gets a ``status``.
    """
    cfg = geometry_config(dict(options))
    depth = check_depth(depth, intrinsics, depth_scale)
    stack = check_masks(masks, intrinsics.shape)
    kps = check_keypoints(keypoints, len(stack))
    image = check_rgb(rgb, intrinsics.shape)
    return [_estimate_one(i, stack[i], depth, depth_scale, intrinsics, None if kps is None else kps[i], cfg, rgb=image)
            for i in range(len(stack))]


def estimate_points(points_m: Sequence[float] | np.ndarray, **options: Any) -> SphereFit:
    """Robust sphere fit of an (N, 3) cloud with the configured prior and a noise-following threshold."""
    cfg = geometry_config(dict(options))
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
