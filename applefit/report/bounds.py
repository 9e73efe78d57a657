"""Cramer-Rao bound of a sphere's radius measured by a depth camera.

The best 1-sigma precision any unbiased estimator can reach for the radius of an
apple seen as a cap of depth pixels. Model: each pixel of the visible cap looks
along its viewing ray and measures the depth Z of the first intersection with the
sphere (centre c, radius R), with Gaussian noise sigma_z(Z) along that ray
(:class:`applefit.geometry.noise.DepthNoiseModel`). With the unnormalised ray
d = ((u - cx)/fx, (v - cy)/fy, 1), the point is p = Z d, and differentiating
|Z d - c|^2 = R^2 gives, with the outward normal n = (p - c)/R,

    dZ/dc = n / (n . d),    dZ/dR = 1 / (n . d).

The Fisher information of (cx, cy, cz, R) is J^T Sigma^-1 J summed over the
pixels, and the bound on R is sqrt of the (R, R) element of its inverse.

Spatially correlated depth noise (stereo matching windows, the D435's spatial
filter) carries less information than independent pixels: the effective number
of points is about N / k, with k pixels per independent sample. For a Gaussian
autocorrelation exp(-r^2 / (2 L^2)) of length L pixels, averaging over an area A
much larger than L^2 gives variance sigma^2 2 pi L^2 / A, so k = max(1, 2 pi L^2)
(exact for the mean depth, an approximation for the other directions). Noise
correlated over the whole apple is mostly a common offset, which moves cz rather
than R, so this k is conservative for the radius.

Pixels seen at grazing incidence carry, in this model, huge information (dZ/dR
grows as 1/cos(incidence)); real stereo depth there is invalid or flying, so they
are excluded beyond ``max_incidence_deg``.
"""

from __future__ import annotations

import math

import numpy as np

from applefit.camera import D435_640x480, CameraIntrinsics
from applefit.errors import InputError
from applefit.geometry.noise import D435_DEPTH_NOISE, DepthNoiseModel


def depth_jacobian(points_m: np.ndarray, center_m: np.ndarray, radius_m: float) -> np.ndarray:
    """(N, 4) derivatives of each point's measured depth Z along its ray w.r.t. (cx, cy, cz, R).

    ``points_m`` are points on the sphere surface, seen from the camera origin.
    """
    p = np.asarray(points_m, dtype=float).reshape(-1, 3)
    c = np.asarray(center_m, dtype=float).reshape(3)
    d = p / p[:, 2:3]  # unnormalised rays with d_z = 1, so that p = Z d
    n = (p - c) / radius_m
    nd = np.einsum("ij,ij->i", n, d)  # < 0 on the front surface
    return np.column_stack((n / nd[:, None], 1.0 / nd))


def fisher_information(
    points_m: np.ndarray,
    center_m: np.ndarray,
    radius_m: float,
    sigma_z_m: np.ndarray | float,
    *,
    pixels_per_independent_sample: float = 1.0,
) -> np.ndarray:
    """(4, 4) Fisher information of (cx, cy, cz, R) from depth measurements of ``points_m``.

    ``sigma_z_m`` is the 1-sigma depth noise per point (scalar or (N,)), metres.
    ``pixels_per_independent_sample`` (>= 1) divides the information to account
    for spatially correlated noise (see the module docstring).
    """
    jac = depth_jacobian(points_m, center_m, radius_m)
    w = 1.0 / np.broadcast_to(np.asarray(sigma_z_m, dtype=float), (len(jac),)) ** 2
    info = (jac * w[:, None]).T @ jac
    return info / max(1.0, float(pixels_per_independent_sample))


def radius_crb_from_points(
    points_m: np.ndarray,
    center_m: np.ndarray,
    radius_m: float,
    sigma_z_m: np.ndarray | float,
    *,
    pixels_per_independent_sample: float = 1.0,
) -> float:
    """Cramer-Rao bound (1-sigma, metres) of the radius from depth at ``points_m``; inf if not identifiable."""
    if len(np.asarray(points_m).reshape(-1, 3)) < 4:
        return math.inf
    info = fisher_information(points_m, center_m, radius_m, sigma_z_m,
                              pixels_per_independent_sample=pixels_per_independent_sample)
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return math.inf
    var = cov[3, 3]
    if not np.isfinite(var) or var <= 0 or np.linalg.cond(info) > 1e14:
        return math.inf
    return float(math.sqrt(var))


def visible_cap_points(
    center_m: np.ndarray,
    radius_m: float,
    intrinsics: CameraIntrinsics = D435_640x480,
    *,
    visible_fraction: float = 1.0,
    max_incidence_deg: float = 80.0,
    occluded_side: tuple[float, float] = (1.0, 0.0),
) -> np.ndarray:
    """(N, 3) surface points of the sphere seen at the pixel centres of ``intrinsics``.

    Pixels are sampled on the full pixel grid (no image border: the apple may
    extend outside the image). ``visible_fraction`` keeps that share of the
    silhouette's pixels, hiding the rest behind a straight occluder edge coming
    from the ``occluded_side`` image direction (a leaf over one side: the hardest
    case for a fit, since it narrows the cap). Pixels whose ray meets the surface
    at more than ``max_incidence_deg`` from the normal are dropped.
    """
    c = np.asarray(center_m, dtype=float).reshape(3)
    if not (radius_m > 0 and c[2] > radius_m):
        raise InputError(f"sphere must be in front of the camera: center z {c[2]} m, radius {radius_m} m")
    if not 0.0 < visible_fraction <= 1.0:
        raise InputError(f"visible_fraction must be in (0, 1], got {visible_fraction}")
    K = intrinsics
    # Bounding radius of the silhouette around the centre's image: for |p - c| <= R,
    # |p_x/p_z - c_x/c_z| <= R (c_z + |c_x|) / ((c_z - R) c_z), likewise for y.
    uc, vc = K.fx * c[0] / c[2] + K.cx, K.fy * c[1] / c[2] + K.cy
    r_px = max(K.fx, K.fy) * radius_m * (c[2] + abs(c[0]) + abs(c[1])) / ((c[2] - radius_m) * c[2]) + 2.0
    u = np.arange(math.floor(uc - r_px), math.ceil(uc + r_px) + 1, dtype=float)
    v = np.arange(math.floor(vc - r_px), math.ceil(vc + r_px) + 1, dtype=float)
    uu, vv = np.meshgrid(u, v)
    d = np.stack(((uu.ravel() - K.cx) / K.fx, (vv.ravel() - K.cy) / K.fy, np.ones(uu.size)), axis=1)
    # Nearest root of |Z d - c|^2 = R^2.
    a = np.einsum("ij,ij->i", d, d)
    b = d @ c
    disc = b * b - a * (c @ c - radius_m * radius_m)
    hit = disc >= 0
    d, a, b, disc = d[hit], a[hit], b[hit], disc[hit]
    uv = np.column_stack((uu.ravel()[hit], vv.ravel()[hit]))
    z = (b - np.sqrt(disc)) / a
    p = z[:, None] * d
    if visible_fraction < 1.0 and len(p):
        side = np.asarray(occluded_side, dtype=float)
        side = side / np.linalg.norm(side)
        s = uv @ side
        keep = np.argsort(s, kind="stable")[: int(round(visible_fraction * len(s)))]
        p, d = p[keep], d[keep]
    n = (p - c) / radius_m
    cos_inc = -np.einsum("ij,ij->i", n, d) / np.linalg.norm(d, axis=1)
    return p[cos_inc >= math.cos(math.radians(max_incidence_deg))]


def correlation_pixels(correlation_length_px: float) -> float:
    """Pixels per independent sample for a Gaussian noise autocorrelation of length L px: max(1, 2 pi L^2)."""
    if correlation_length_px < 0:
        raise InputError(f"correlation_length_px must be >= 0, got {correlation_length_px}")
    return max(1.0, 2.0 * math.pi * correlation_length_px ** 2)


def radius_crb_m(
    radius_m: float,
    range_m: float,
    *,
    intrinsics: CameraIntrinsics = D435_640x480,
    noise: DepthNoiseModel = D435_DEPTH_NOISE,
    visible_fraction: float = 1.0,
    correlation_length_px: float = 0.0,
    max_incidence_deg: float = 80.0,
    subpixel_samples: int = 1,
) -> float:
    """Best possible 1-sigma radius precision (metres) for an apple of ``radius_m`` at ``range_m``.

    The apple's centre is on the optical axis at ``range_m`` (distance camera to
    centre); its visible cap is sampled on the pixel grid of ``intrinsics`` (depth
    aligned to color, so the color resolution); each pixel has depth noise
    ``noise.sigma_z_m(Z)`` along its ray; ``correlation_length_px`` scales the
    effective number of points (:func:`correlation_pixels`). ``subpixel_samples``
    (1, 4, 9, ...) averages the information over sub-pixel positions of the apple,
    which smooths the pixel-grid steps of far, small caps. Returns inf when the cap
    has too few pixels to determine a sphere. Double it for the diameter.
    """
    per_side = max(1, int(round(math.sqrt(subpixel_samples))))
    offsets = (np.arange(per_side) / per_side) if per_side > 1 else np.zeros(1)
    k = correlation_pixels(correlation_length_px)
    info = np.zeros((4, 4))
    for du in offsets:
        for dv in offsets:
            # Shift the centre by (du, dv) pixels at its range.
            center = np.array([du * range_m / intrinsics.fx, dv * range_m / intrinsics.fy, float(range_m)])
            pts = visible_cap_points(center, float(radius_m), intrinsics, visible_fraction=visible_fraction,
                                     max_incidence_deg=max_incidence_deg)
            if len(pts) < 4:
                return math.inf
            info += fisher_information(pts, center, float(radius_m), noise.sigma_z_m(pts[:, 2]),
                                       pixels_per_independent_sample=k)
    info /= per_side * per_side
    try:
        var = float(np.linalg.inv(info)[3, 3])
    except np.linalg.LinAlgError:
        return math.inf
    if not math.isfinite(var) or var <= 0 or np.linalg.cond(info) > 1e14:
        return math.inf
    return math.sqrt(var)


def radius_crb_curve_m(
    radius_m: float,
    ranges_m: np.ndarray,
    **options: object,
) -> np.ndarray:
    """:func:`radius_crb_m` at each of ``ranges_m`` (same options)."""
    return np.array([radius_crb_m(radius_m, float(r), **options) for r in np.asarray(ranges_m, float)])  # type: ignore[arg-type]
