"""Stem axis: keypoints lifted to 3D on the fitted sphere, and the thesis's 2D angle theta.

Keypoint rows are stem, base_left, base_right; columns u, v (pixels), confidence (<= 0 or NaN:
not visible). A stem is thin and base points often lie where the depth is missing or belongs to
something else, so each keypoint's 3D point is where its viewing ray meets the fitted sphere
(front intersection), or, if the ray misses, the sphere point closest to the ray. The stem
keypoint sits at the bottom of the stem cavity, inside the sphere, and is lifted onto a
concentric sphere that much smaller (``stem_radius_share``).
"""

from __future__ import annotations

import math

import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.errors import InputError
from applefit.results.status import AxisStatus

STEM, BASE_LEFT, BASE_RIGHT = 0, 1, 2
_COS45 = math.sqrt(0.5)


def visible(keypoints: np.ndarray) -> np.ndarray:
    """(3,) bool: which of stem, base_left, base_right are usable."""
    kp = np.asarray(keypoints, np.float64)
    return np.isfinite(kp).all(axis=1) & (kp[:, 2] > 0)


def axis_status(keypoints: np.ndarray | None) -> AxisStatus:
    """Thesis visibility case of the keypoints (base = both base points seen)."""
    if keypoints is None:
        return AxisStatus.NONE
    vis = visible(keypoints)
    stem, base = bool(vis[STEM]), bool(vis[BASE_LEFT] and vis[BASE_RIGHT])
    cases = {(True, True): AxisStatus.STEM_AND_BASE, (True, False): AxisStatus.STEM_ONLY,
             (False, True): AxisStatus.BASE_ONLY}
    return cases.get((stem, base), AxisStatus.NONE)


def thesis_theta(keypoints: np.ndarray | None) -> float:
    """theta = atan2(dx, dy), dx = u_stem - u_mid, dy = -(v_stem - v_mid); 0.0 unless stem and base are seen."""
    if axis_status(keypoints) != AxisStatus.STEM_AND_BASE:
        return 0.0
    kp = np.asarray(keypoints, float)
    mid_u = 0.5 * (kp[BASE_LEFT, 0] + kp[BASE_RIGHT, 0])
    mid_v = 0.5 * (kp[BASE_LEFT, 1] + kp[BASE_RIGHT, 1])
    dx = kp[STEM, 0] - mid_u
    dy = -(kp[STEM, 1] - mid_v)
    return float(math.atan2(dx, dy))


def lift_to_sphere(rays: np.ndarray, center: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays (K, 3) from the camera center -> (points (K, 3), hit (K,) bool) on the sphere.

    A hit is the front (nearest) intersection; a miss gives the sphere point closest to the ray.
    """
    c = np.asarray(center, float)
    b = rays @ c
    disc = b * b - (c @ c - radius_m * radius_m)
    hit = (disc >= 0) & (b > 0)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    front = rays * t[:, None]
    nearest = rays * np.maximum(b, 0.0)[:, None]  # point of the ray closest to the center
    off = nearest - c
    norm = np.linalg.norm(off, axis=1, keepdims=True)
    closest = c + radius_m * off / np.maximum(norm, 1e-12)
    return np.where(hit[:, None], front, closest), hit


#: Grid over the angle at the sphere's centre between a surface point and the camera's direction.
_GRID = (np.arange(256) + 0.5) / 256


def lift_noisy(rays: np.ndarray, center: np.ndarray, radius_m: float, sigma_r: float) -> np.ndarray:
    """Unit rays (K, 3) -> (K, 3) points on the visible sphere, for keypoints with a 1-sigma error of ``sigma_r``.

    ``sigma_r`` is the keypoints' image error as a share of the sphere's image radius. Near the
    limb the depth of a ray's front intersection changes fast with the pixel, so an error of a
    few pixels tilts the lifted point far towards the camera. Each point is instead the posterior
    mean direction of its surface point, with keypoints spread evenly over the visible surface
    (a point at angle theta from the camera's direction, seen from the centre, has area density
    sin theta) and a Gaussian error of the ray's angle from the centre's direction (exact
    perspective, so the visible cap ends where the rays graze the sphere).
    """
    c = np.asarray(center, float)
    dist = float(np.linalg.norm(c))
    view = c / dist
    unit_rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    along = unit_rays @ view
    lateral = unit_rays - along[:, None] * view  # the rays' offsets from the centre's direction
    lateral_n = np.linalg.norm(lateral, axis=1)
    beta_obs = np.arctan2(lateral_n, along)
    alpha = math.asin(min(radius_m / dist, 1.0))
    theta = _GRID * (0.5 * math.pi - alpha)  # visible: up to the grazing rays
    beta = np.arctan2(radius_m * np.sin(theta), dist - radius_m * np.cos(theta))
    sigma_beta = sigma_r * math.tan(alpha)
    weights = np.sin(theta) * np.exp(-0.5 * ((beta_obs[:, None] - beta) / sigma_beta) ** 2)
    out_dir = lateral / np.maximum(lateral_n, 1e-12)[:, None]
    # Mean of the unit directions (sin theta outwards, cos theta towards the camera), renormalised.
    unit = (weights @ np.sin(theta))[:, None] * out_dir - (weights @ np.cos(theta))[:, None] * view
    norm = np.linalg.norm(unit, axis=1, keepdims=True)
    unit = np.where(norm > 1e-300, unit / np.maximum(norm, 1e-300), out_dir)  # far off the disc: the limb
    points: np.ndarray = c + radius_m * unit
    return points


def _lift(rays: np.ndarray, center: np.ndarray, radius_m: float, sigma_r: float) -> np.ndarray:
    """Rays onto the sphere: by intersection for exact keypoints (``sigma_r`` 0), else :func:`lift_noisy`."""
    return lift_noisy(rays, center, radius_m, sigma_r) if sigma_r > 0 else lift_to_sphere(rays, center, radius_m)[0]


def stem_axis(keypoints: np.ndarray | None, intrinsics: CameraIntrinsics, center: np.ndarray,
              radius_m: float, *, sigma_r: float = 0.0,
              stem_radius_share: float = 1.0) -> tuple[np.ndarray | None, AxisStatus, np.ndarray, np.ndarray]:
    """3D axis (unit, base -> stem, through ``center``), status, stem point and base point (NaN if unseen).

    The stem gives a = (S - C)/|S - C|; the base midpoint M = C - R cos45 a gives a = (C - M)/|C - M|;
    with both, the two unit vectors are averaged. The base point returned is C - R a. ``sigma_r``:
    the keypoints' 1-sigma image error as a share of the apple's image radius (0: exact keypoints,
    lifted by ray intersection; else :func:`lift_noisy`). ``stem_radius_share``: the stem point S
    lies that share of R from C (an apple's stem cavity; 1 = on the sphere), so the stem keypoint
    is lifted onto that smaller sphere: lifted onto the whole sphere, a stem seen near the limb
    would be tilted towards the camera.
    """
    if not stem_radius_share > 0:
        raise InputError(f"stem_radius_share must be > 0, got {stem_radius_share}")
    nan3 = np.full(3, np.nan)
    status = axis_status(keypoints)
    if status == AxisStatus.NONE or not (np.all(np.isfinite(center)) and np.isfinite(radius_m)):
        return None, status, nan3, nan3
    kp = np.asarray(keypoints, float)
    rays = intrinsics.rays(kp[:, 0], kp[:, 1])
    # Row STEM onto the stem's sphere, the base rows onto the apple's.
    pts = np.concatenate([_lift(rays[:1], center, stem_radius_share * radius_m, sigma_r / stem_radius_share),
                          _lift(rays[1:], center, radius_m, sigma_r)])
    votes = []
    stem_pt = nan3
    if status in (AxisStatus.STEM_AND_BASE, AxisStatus.STEM_ONLY):
        stem_pt = pts[STEM]
        votes.append(stem_pt - center)
    if status in (AxisStatus.STEM_AND_BASE, AxisStatus.BASE_ONLY):
        mid = 0.5 * (pts[BASE_LEFT] + pts[BASE_RIGHT])
        votes.append(center - mid)
    units = [v / n for v in votes if (n := np.linalg.norm(v)) > 1e-12]
    if not units:
        return None, status, nan3, nan3
    axis = np.sum(units, axis=0)
    norm = np.linalg.norm(axis)
    if norm < 1e-9:
        return None, status, nan3, nan3
    axis = axis / norm
    if not np.all(np.isfinite(stem_pt)):
        stem_pt = center + stem_radius_share * radius_m * axis
    return axis, status, stem_pt, center - radius_m * axis
