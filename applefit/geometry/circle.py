"""Circle methods: the thesis's minimum enclosing circle, and its perspective-correct variant.

Thesis (ch. 5.1 and 7.3.2): OpenCV's minimum enclosing circle of the mask gives the center
(u, v) and rad_px; Z is the median valid depth in the mask; X = (u - cx) Z / fx,
Y = (v - cy) Z / fy and radius = rad_px Z / fx.

That is exact only for a sphere on the optical axis whose depth is its center's. In truth
the silhouette is the cone from the camera tangent to the sphere (half-angle alpha,
sin alpha = R / D, D the center's distance), which is an ellipse off-axis, and the median
depth lies on the front surface, about 0.7 R nearer than the center. The perspective-correct
variant measures alpha in a virtual camera turned to look along the cone axis (there the
silhouette is a circle), then solves for the D at which a sphere tangent to that cone puts
its front surface at each measured depth (median over the pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.errors import InputError
from applefit.geometry.circle2d import fit_circle_cov
from applefit.geometry.config import SILHOUETTE_FITS


def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


@dataclass(slots=True)
class CircleEstimate:
    """A circle-method result; NaN where it could not be computed."""

    center: np.ndarray = field(default_factory=_nan3)
    radius_m: float = float("nan")
    u_px: float = float("nan")
    v_px: float = float("nan")
    radius_px: float = float("nan")
    depth_m: float = float("nan")
    #: 1-sigma of radius_px per pixel of outline error when the circle was fitted to part of the
    #: silhouette (an occluded apple); NaN when it encloses the whole outline.
    arc_sigma_per_px: float = float("nan")


def mask_outline(mask: np.ndarray) -> np.ndarray:
    """(K, 2) float32 (u, v) pixel centers on the outer outline of every blob of ``mask``."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2), np.float32)
    return np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float32)


def enclosing_circle_px(mask: np.ndarray) -> tuple[float, float, float]:
    """OpenCV minimum enclosing circle of the mask: (u, v, radius) in pixels (NaN if empty)."""
    outline = mask_outline(mask)
    if len(outline) == 0:
        return (math.nan, math.nan, math.nan)
    (u, v), rad = cv2.minEnclosingCircle(outline)
    return (float(u), float(v), float(rad))


def thesis_circle(mask: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, *,
                  circle_px: tuple[float, float, float] | None = None) -> CircleEstimate:
    """The thesis method, exactly its formulas. ``depth_m`` is metres with NaN where invalid."""
    u, v, rad = circle_px if circle_px is not None else enclosing_circle_px(mask)
    vals = depth_m[mask]
    vals = vals[np.isfinite(vals)]
    if not np.isfinite(rad) or vals.size == 0:
        return CircleEstimate(u_px=u, v_px=v, radius_px=rad)
    z = float(np.median(vals))
    k = intrinsics
    center = np.array([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z])
    return CircleEstimate(center=center, radius_m=rad * z / k.fx, u_px=u, v_px=v, radius_px=rad, depth_m=z)


def _basis(axis: np.ndarray) -> np.ndarray:
    """Rotation whose third row is ``axis`` (unit): camera -> virtual camera looking along it."""
    x, y, z = (float(c) for c in axis)
    # e1 = helper x axis, with helper = x (or y when the axis is near x): written out, as np.cross
    # on 3-vectors costs more than the rest of a circle fit.
    e1 = (0.0, -z, y) if abs(x) < 0.9 else (z, 0.0, -x)
    n = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    a1, b1, c1 = e1[0] / n, e1[1] / n, e1[2] / n
    e2 = (y * c1 - z * b1, z * a1 - x * c1, x * b1 - y * a1)
    return np.array([[a1, b1, c1], e2, [x, y, z]])


def tangent_cone(outline_px: np.ndarray, intrinsics: CameraIntrinsics, *, start_px: tuple[float, float],
                 edge_px: float = 0.0, iterations: int = 3) -> tuple[np.ndarray, float]:
    """Smallest cone from the camera center holding the outline's rays: (unit axis (3,), half-angle rad).

    In a virtual camera looking along the axis the cone's image is a circle, so OpenCV's
    enclosing circle of the gnomonic projection is exact there; two or three re-centrings
    converge (the off-axis error is second order). ``edge_px`` widens the cone by that many
    pixels of the real camera (outline pixel centers lie inside the true silhouette).
    """
    k = intrinsics
    rays = np.column_stack([(outline_px[:, 0] - k.cx) / k.fx, (outline_px[:, 1] - k.cy) / k.fy,
                            np.ones(len(outline_px))])
    axis = np.array([(start_px[0] - k.cx) / k.fx, (start_px[1] - k.cy) / k.fy, 1.0])
    axis /= np.linalg.norm(axis)
    scale = float(k.fx)  # keep float32 coordinates near pixel magnitudes for OpenCV
    tan_a = math.nan
    for _ in range(iterations):
        rot = _basis(axis)
        q = rays @ rot.T
        g = (q[:, :2] / q[:, 2:3] * scale).astype(np.float32)
        (gx, gy), rho = cv2.minEnclosingCircle(g)
        axis = rot.T @ np.array([gx / scale, gy / scale, 1.0])
        axis /= np.linalg.norm(axis)
        tan_a = rho / scale
    return axis, math.atan(_widened_tan(tan_a, axis, edge_px, k))


def _off_the_image_border(points_px: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """The outline points not on the image's edge pixels: where the image cuts an apple, its outline is the cut."""
    u, v = points_px[:, 0], points_px[:, 1]
    inside = (u > 0.5) & (u < intrinsics.width - 1.5) & (v > 0.5) & (v < intrinsics.height - 1.5)
    kept: np.ndarray = points_px[inside]
    return kept


def _widened(alpha: float, axis: np.ndarray, edge_px: float, intrinsics: CameraIntrinsics) -> float:
    """Cone half-angle ``alpha`` widened by ``edge_px`` pixels of the real camera."""
    if not edge_px:
        return alpha
    return math.atan(_widened_tan(math.tan(alpha), axis, edge_px, intrinsics))


def _widened_tan(tan_a: float, axis: np.ndarray, edge_px: float, intrinsics: CameraIntrinsics) -> float:
    """:func:`_widened` for tan(half-angle), the unit of the virtual camera looking along ``axis``."""
    # A pixel at the cone axis subtends 1/f; farther off-axis it subtends less of the cone (cos^2).
    cos_off = float(axis[2])
    return tan_a + edge_px / intrinsics.fx * cos_off * cos_off


def fitted_cone(silhouette_px: np.ndarray, intrinsics: CameraIntrinsics, *, start_px: tuple[float, float],
                iterations: int = 2) -> tuple[np.ndarray, float, float, float]:
    """The cone from the camera center whose image best fits silhouette points on part of the outline.

    Like :func:`tangent_cone`, but a least-squares circle (:func:`~applefit.geometry.circle2d.fit_circle`)
    in the virtual camera instead of the enclosing one: when the points cover only an arc of the
    silhouette (the rest hidden), the enclosing circle would be the arc's chord. Returns
    (unit axis, half-angle rad, the arc's angular coverage in degrees, the radius's 1-sigma in
    image pixels per pixel of point error); NaN half-angle if no circle fits.
    """
    k = intrinsics
    rays = np.column_stack([(silhouette_px[:, 0] - k.cx) / k.fx, (silhouette_px[:, 1] - k.cy) / k.fy,
                            np.ones(len(silhouette_px))])
    axis = np.array([(start_px[0] - k.cx) / k.fx, (start_px[1] - k.cy) / k.fy, 1.0])
    axis /= np.linalg.norm(axis)
    circle: np.ndarray | None = None
    cov = np.zeros((3, 3))
    g = np.zeros((0, 2))
    for _ in range(max(iterations, 1)):
        rot = _basis(axis)
        q = rays @ rot.T
        g = q[:, :2] / q[:, 2:3]
        fit = fit_circle_cov(g)
        if fit is None:
            return axis, math.nan, 0.0, math.nan
        circle, cov = fit
        axis = rot.T @ np.array([circle[0], circle[1], 1.0])
        axis /= np.linalg.norm(axis)
    assert circle is not None  # the loop ran at least once and returned on failure
    tan_a = float(circle[2])
    coverage_deg = _arc_coverage_deg(g, (float(circle[0]), float(circle[1])))
    # Fitted in units of tan(angle): a pixel of outline error is 1/f there.
    return axis, math.atan(tan_a), coverage_deg, math.sqrt(max(float(cov[2, 2]), 0.0))


#: The shortest arc (degrees around its centre) a least-squares or quantile cone is fitted to: a shorter
#: one (a sliver at the image's edge) does not pin a circle down, and the enclosing cone is taken.
MIN_FIT_ARC_DEG = 60.0


def perspective_circle(outline_px: np.ndarray, points_m: np.ndarray, intrinsics: CameraIntrinsics, *,
                       start_px: tuple[float, float], edge_px: float = 0.0,
                       silhouette: np.ndarray | None = None, min_silhouette_share: float = 0.9,
                       min_silhouette_points: int = 12, min_arc_deg: float = 120.0,
                       full_arc_deg: float = 270.0, fit: str = "enclosing",
                       fit_edge_px: float = 0.0, radius_quantile: float = 1.0) -> CircleEstimate:
    """Sphere tangent to the mask's silhouette cone whose front surface meets the measured depths.

    ``points_m`` (N, 3) are the mask's back-projected (outlier-free) points. For a ray at angle
    beta from the cone axis, a sphere of center distance D and cone half-angle alpha has its
    front surface at range D (cos beta - sqrt(sin^2 alpha - sin^2 beta)); each point gives a D,
    the median is kept.

    ``fit``: "enclosing", the smallest cone holding the outline (exact on a sphere's
    silhouette, and the widest width of an ellipsoid's, but read off a few extreme outline
    points); or "least_squares", the cone through the silhouette points in the least-squares
    sense (every point counts, so a bump or a generously drawn stretch of outline moves it
    less, but it reads the mean radius of an elongated silhouette, not its largest).
    ``fit_edge_px`` widens a least-squares cone (the arc fit of a partly hidden apple, or
    "least_squares") by that many pixels, as ``edge_px`` the enclosing one.
    ``radius_quantile`` < 1 with "enclosing": the cone around the least-squares axis whose radius
    is that quantile of the silhouette points' distances from it, a maximum that a few outlying
    points (a noisy outline's bumps) do not set.
    """
    if fit not in SILHOUETTE_FITS:
        raise InputError(f"fit must be one of {SILHOUETTE_FITS}, got {fit!r}")
    if len(outline_px) == 0 or len(points_m) == 0:
        return CircleEstimate()
    axis, alpha = tangent_cone(outline_px, intrinsics, start_px=start_px, edge_px=edge_px)
    if (silhouette is not None and np.count_nonzero(silhouette) / len(silhouette) < min_silhouette_share
            and silhouette.sum() >= min_silhouette_points
            and _arc_coverage_deg(outline_px[silhouette], start_px) < full_arc_deg):
        # Part of the outline is an occluder's edge: the apple's circle is the one through its own
        # silhouette points; the visible patch (the enclosing cone) lies inside it.
        fit_axis, fit_alpha, coverage_deg, sigma = fitted_cone(outline_px[silhouette], intrinsics, start_px=start_px)
        fit_alpha = _widened(fit_alpha, fit_axis, fit_edge_px, intrinsics)
        if np.isfinite(fit_alpha) and fit_alpha >= alpha and coverage_deg >= min_arc_deg:
            return _sphere_in_fitted_cone(points_m, fit_axis, fit_alpha, sigma, intrinsics)
    if fit == "least_squares" or radius_quantile < 1.0:
        # The silhouette points a fitted cone goes through (a partly hidden apple's own, none on the image's edge).
        labelled = silhouette is not None and bool(silhouette.any())
        own = _off_the_image_border(outline_px[silhouette] if labelled else outline_px, intrinsics)
        fit_axis, fit_alpha, coverage_deg, sigma = fitted_cone(own, intrinsics, start_px=start_px)
        if len(own) >= min_silhouette_points and np.isfinite(fit_alpha) and coverage_deg >= MIN_FIT_ARC_DEG:
            if fit == "least_squares":
                fit_alpha = _widened(fit_alpha, fit_axis, fit_edge_px, intrinsics)
            else:
                # The cone's radius: a high quantile of the points' angles from the fitted axis, not
                # their largest. Like the extremes (and unlike the mean), it lies on the outline of
                # boundary pixel centres too: no widening.
                rays = np.column_stack([(own[:, 0] - intrinsics.cx) / intrinsics.fx,
                                        (own[:, 1] - intrinsics.cy) / intrinsics.fy, np.ones(len(own))])
                q = rays @ _basis(fit_axis).T
                fit_alpha = math.atan(float(np.quantile(np.hypot(q[:, 0], q[:, 1]) / q[:, 2], radius_quantile)))
            return _sphere_in_fitted_cone(points_m, fit_axis, fit_alpha, sigma, intrinsics)
    return _sphere_in_cone(points_m, axis, math.sin(alpha), intrinsics, radius_px=math.tan(alpha) * intrinsics.fx)


def _sphere_in_fitted_cone(points_m: np.ndarray, axis: np.ndarray, alpha: float, arc_sigma_per_px: float,
                           intrinsics: CameraIntrinsics) -> CircleEstimate:
    """:func:`_sphere_in_cone` for a cone fitted to silhouette points, with the fit's radius 1-sigma per pixel."""
    fitted = _sphere_in_cone(points_m, axis, math.sin(alpha), intrinsics, radius_px=math.tan(alpha) * intrinsics.fx)
    fitted.arc_sigma_per_px = arc_sigma_per_px
    return fitted


def _arc_coverage_deg(points_px: np.ndarray, center_px: tuple[float, float]) -> float:
    """Angle around ``center_px`` that ``points_px`` cover (360 minus the largest gap between them), degrees."""
    angles = np.sort(np.arctan2(points_px[:, 1] - center_px[1], points_px[:, 0] - center_px[0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
    return math.degrees(2.0 * math.pi - float(gaps.max()))


def _sphere_in_cone(points_m: np.ndarray, axis: np.ndarray, sin_a: float, intrinsics: CameraIntrinsics, *,
                    radius_px: float) -> CircleEstimate:
    """The sphere inscribed in the cone (unit ``axis``, half-angle asin(sin_a)) whose front the depths see."""
    dist = _distance_from_depths(points_m, axis, sin_a)
    if not np.isfinite(dist):
        return CircleEstimate()
    center = dist * axis
    u, v = intrinsics.project(center)
    return CircleEstimate(center=center, radius_m=dist * sin_a, u_px=float(u), v_px=float(v),
                          radius_px=float(radius_px), depth_m=float(center[2]))


def _distance_from_depths(points_m: np.ndarray, axis: np.ndarray, sin_a: float) -> float:
    """Center distance D at which a sphere tangent to the cone (axis, half-angle asin(sin_a)) meets the depths."""
    t = np.linalg.norm(points_m, axis=1)
    cos_b = np.clip(points_m @ axis / t, -1.0, 1.0)
    g = cos_b - np.sqrt(np.maximum(sin_a * sin_a - (1.0 - cos_b * cos_b), 0.0))
    ok = g > 1e-6
    return float(np.median(t[ok] / g[ok])) if ok.any() else math.nan


def caliper_circle(outline_px: np.ndarray, points_m: np.ndarray, intrinsics: CameraIntrinsics, *,
                   cone_axis: np.ndarray, stem_axis: np.ndarray, min_tilt_deg: float = 20.0,
                   edge_px: float = 0.5) -> CircleEstimate:
    """Radius as a caliper reads it: the silhouette's width across the stem axis, perspective-correct.

    For a fruit that is (nearly) a body of revolution, the silhouette's extent along
    u = axis x view ray is exactly the equatorial diameter, whatever the tilt, while the
    minimum enclosing circle also takes in shoulders and height. Measured in the virtual
    camera looking along ``cone_axis`` (the cone of :func:`tangent_cone`), so perspective
    does not stretch it. Returns an empty estimate when the stem axis is within
    ``min_tilt_deg`` of the viewing ray (then the silhouette is the equator itself and the
    enclosing circle is the caliper).
    """
    a = np.asarray(stem_axis, float)
    u = np.cross(a / np.linalg.norm(a), cone_axis)
    if len(outline_px) == 0 or len(points_m) == 0 or np.linalg.norm(u) < math.sin(math.radians(min_tilt_deg)):
        return CircleEstimate()
    u /= np.linalg.norm(u)
    k = intrinsics
    rays = np.column_stack([(outline_px[:, 0] - k.cx) / k.fx, (outline_px[:, 1] - k.cy) / k.fy,
                            np.ones(len(outline_px))])
    rot = _basis(cone_axis)
    q = rays @ rot.T
    g = q[:, :2] / q[:, 2:3]
    ug = (rot @ u)[:2]
    ug /= np.linalg.norm(ug)
    # Half-widths on either side of the cone axis (the fruit's middle); the larger one survives
    # a leaf hiding the other side.
    proj = g @ ug
    half = max(float(proj.max()), float(-proj.min()), 0.0)
    # The extreme pixel center along a fixed direction lies on average half a pixel inside the
    # silhouette (the enclosing circle, a maximum over all directions, does not lose that).
    half = _widened_tan(half, cone_axis, edge_px, k)
    axis = np.asarray(cone_axis, float)
    return _sphere_in_cone(points_m, axis, half / math.sqrt(1.0 + half * half), intrinsics, radius_px=half * k.fx)
