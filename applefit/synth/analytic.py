"""Analytic sphere scenes with exact truth, for tests and the geometry bench.

Depth is the exact ray-sphere intersection per pixel center; optional noise follows the
depth noise model along the optical axis. Keypoints follow the synth definition: stem =
image of C + R a; base_left/right = images of C - R cos45 a -/+ R sin45 u, u the unit vector
perpendicular to the axis and the viewing ray (left = smaller image u).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.geometry.noise import DepthNoiseModel


def sphere_depth(intrinsics: CameraIntrinsics, center: np.ndarray, radius_m: float) -> np.ndarray:
    """(H, W) float depth Z (metres) of a sphere, NaN where its rays miss it."""
    k = intrinsics
    v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float64)
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)  # z-component 1: t = Z
    c = np.asarray(center, float)
    a = (d * d).sum(-1)
    b = d @ c
    disc = b * b - a * (c @ c - radius_m * radius_m)
    z: np.ndarray = (b - np.sqrt(np.maximum(disc, 0.0))) / a
    z[(disc < 0) | (z <= 0)] = np.nan
    return z


def add_depth_noise(depth_m: np.ndarray, *, rng: np.random.Generator, noise: DepthNoiseModel | None = None,
                    scale: float = 1.0, correlation_px: float = 0.0) -> np.ndarray:
    """Depth plus Gaussian error sigma_z(z) * scale; optionally spatially correlated (box-blurred field)."""
    noise = noise or DepthNoiseModel()
    field: np.ndarray = rng.standard_normal(depth_m.shape)
    if correlation_px > 1:
        import cv2

        w = int(round(correlation_px))
        field = cv2.blur(field, (w, w)) * w  # unit variance again after averaging w*w samples
    noisy: np.ndarray = depth_m + field * noise.sigma_z_m(np.nan_to_num(depth_m, nan=1.0)) * scale
    return noisy


def perpendicular_in_view(center: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Unit vector perpendicular to the axis and the viewing ray of the center."""
    u = np.cross(np.asarray(axis, float), np.asarray(center, float))
    n = np.linalg.norm(u)
    if n < 1e-12:
        return np.array([1.0, 0.0, 0.0])
    unit: np.ndarray = u / n
    return unit


def sphere_keypoints(intrinsics: CameraIntrinsics, center: np.ndarray, radius_m: float, axis: np.ndarray,
                     *, visibility: tuple[float, float, float] = (1.0, 1.0, 1.0),
                     stem_radius_share: float = 1.0) -> np.ndarray:
    """(3, 3) keypoints [u, v, confidence] (stem, base_left, base_right) by the synth definition.

    ``stem_radius_share``: the stem point lies that share of the radius from the centre (1: on
    the sphere; an apple's stem cavity puts it deeper).
    """
    c = np.asarray(center, float)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    uvec = perpendicular_in_view(c, a)
    s45 = math.sqrt(0.5)
    pts = np.stack([c + stem_radius_share * radius_m * a, c - radius_m * s45 * a + radius_m * s45 * uvec,
                    c - radius_m * s45 * a - radius_m * s45 * uvec])
    uv = intrinsics.project(pts)
    if uv[1, 0] > uv[2, 0]:  # left = smaller u
        uv[[1, 2]] = uv[[2, 1]]
    return np.column_stack([uv, np.asarray(visibility, float)])


def point_visible(center: np.ndarray, point: np.ndarray) -> bool:
    """True if a point on the sphere faces the camera (its outward normal points at the camera)."""
    c = np.asarray(center, float)
    p = np.asarray(point, float)
    return bool((p - c) @ (-p) > 0)


def sphere_photo(intrinsics: CameraIntrinsics, center: np.ndarray, radius_m: float, *,
                 occluder_below_v: float | None = None, occluder_depth_m: float = 0.4,
                 background_depth_m: float = 1.5, apple_rgb: tuple[int, int, int] = (190, 30, 35),
                 occluder_rgb: tuple[int, int, int] = (60, 140, 50),
                 background_rgb: tuple[int, int, int] = (90, 110, 70),
                 supersample: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A colour image, depth and masks of a sphere, optionally half hidden by a nearer flat occluder.

    Colour is area-weighted over ``supersample`` x ``supersample`` rays per pixel (the edges are
    anti-aliased as a lens and sensor blend them); depth and masks take the pixel centre's ray.
    The occluder covers image rows below ``occluder_below_v`` (a leaf edge across the apple) at
    ``occluder_depth_m``. Returns rgb (H, W, 3) uint8, depth (H, W) float metres (the nearest
    surface; the background wall everywhere else), the visible mask and the full silhouette.
    """
    k = intrinsics
    s = int(supersample)
    sub = (np.arange(s) + 0.5) / s - 0.5
    v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float64)
    c = np.asarray(center, float)

    def hits(du: float, dv: float) -> tuple[np.ndarray, np.ndarray]:
        d = np.stack([(u + du - k.cx) / k.fx, (v + dv - k.cy) / k.fy, np.ones_like(u)], axis=-1)
        a = (d * d).sum(-1)
        b = d @ c
        disc = b * b - a * (c @ c - radius_m * radius_m)
        sphere = (disc >= 0) & ((b - np.sqrt(np.maximum(disc, 0.0))) > 0)
        leaf = (v + dv >= occluder_below_v) if occluder_below_v is not None else np.zeros_like(sphere)
        return sphere, leaf

    cover_apple = np.zeros(u.shape)
    cover_leaf = np.zeros(u.shape)
    for du in sub:
        for dv in sub:
            sphere, leaf = hits(du, dv)
            cover_leaf += leaf
            cover_apple += sphere & ~leaf
    cover_apple /= s * s
    cover_leaf /= s * s
    cover_back = 1.0 - cover_apple - cover_leaf
    rgb = (cover_apple[..., None] * np.array(apple_rgb) + cover_leaf[..., None] * np.array(occluder_rgb)
           + cover_back[..., None] * np.array(background_rgb))
    sphere, leaf = hits(0.0, 0.0)
    silhouette = sphere
    visible = sphere & ~leaf
    depth = np.full(u.shape, background_depth_m)
    depth[sphere] = sphere_depth(k, c, radius_m)[sphere]
    depth[leaf] = occluder_depth_m
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8), depth, visible, silhouette


def hand_drawn_mask(intrinsics: CameraIntrinsics, center: np.ndarray, radius_m: float, *,
                    rng: np.random.Generator, vertices: int = 24, jitter_px: float = 1.0) -> np.ndarray:
    """The sphere's silhouette as a person outlines it: a polygon through ``vertices`` clicks at random
    angles on the silhouette's edge, each off along the radius by ``jitter_px`` (1-sigma). (H, W) bool.

    Near the optical axis the silhouette is a circle of radius f R / sqrt(|c|^2 - R^2) pixels.
    """
    c = np.asarray(center, float)
    u0, v0 = intrinsics.project(c)
    r_px = intrinsics.fx * radius_m / math.sqrt(float(c @ c) - radius_m**2)
    angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, vertices))
    # The clicks lie on the edge, half a pixel beyond the outermost pixel centres.
    r = r_px + 0.5 + rng.normal(0.0, jitter_px, vertices)
    polygon = np.stack([u0 + r * np.cos(angles), v0 + r * np.sin(angles)], axis=1)
    mask = np.zeros((intrinsics.height, intrinsics.width), np.uint8)
    cv2.fillPoly(mask, [np.round(polygon * 16.0).astype(np.int32)], 1, shift=4)  # 4 fractional bits
    return mask > 0
