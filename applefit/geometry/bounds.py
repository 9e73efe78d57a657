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
filter) carries less information than independent pixels: neighbouring pixels
share their error, so the effective number of points is smaller than N. Two ways
are offered. :func:`fisher_information` divides the information by k pixels per
independent sample; for a Gaussian autocorrelation exp(-r^2 / (2 L^2)) of length
L pixels, averaging over an area much larger than L^2 gives k = 2 pi L^2
(:func:`correlation_pixels`; exact for the mean depth). For the radius that is
too pessimistic (its information sits in the thin annulus near the limb, where
fewer pixels share an error than in a 2D cell), so :func:`radius_crb_m` with
``correlation_length_px > 0`` computes the exact covariance of the least-squares
fit under that correlation, (J^T W J)^-1 J^T W S W J (J^T W J)^-1 with W the
independent-pixel weights and S the correlated covariance, by Gaussian filtering
on the pixel grid (no N x N matrix). That is the precision limit of fits that
treat pixels as independent (applefit's and the common ones); the strict
Cramer-Rao bound of perfectly smooth correlated noise is not physical (such noise
could be predicted and removed). :func:`effective_points` reports N_eff. Noise
correlated over the whole apple is mostly a common offset, which moves cz
rather than R.

Pixels seen at grazing incidence carry, in this model, huge information (dZ/dR
grows as 1/cos(incidence)); real stereo depth there is invalid or flying, so they
are excluded beyond ``max_incidence_deg``.
"""

from __future__ import annotations

import math
from typing import TypedDict, Unpack

import cv2
import numpy as np

from applefit.camera import CameraIntrinsics, D435_640x480
from applefit.errors import InputError
from applefit.geometry import linalg
from applefit.geometry.noise import D435_DEPTH_NOISE, DepthNoiseModel

#: Depth-noise correlation length (pixels) of applefit.synth's D435 model: white noise filtered with a
#: Gaussian of sigma 2 px has a Gaussian autocorrelation of length 2 sqrt(2) px.
D435_CORRELATION_LENGTH_PX = 2.0 * math.sqrt(2.0)


class CapOptions(TypedDict, total=False):
    """Keyword options of :func:`radius_crb_m` other than the noise correlation (same meaning and defaults)."""

    intrinsics: CameraIntrinsics
    noise: DepthNoiseModel
    visible_fraction: float
    max_incidence_deg: float
    subpixel_samples: int


class CrbOptions(CapOptions, total=False):
    """Every keyword option of :func:`radius_crb_m`."""

    correlation_length_px: float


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
    info: np.ndarray = (jac * w[:, None]).T @ jac / max(1.0, float(pixels_per_independent_sample))
    return info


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
        cov = linalg.inv(info)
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
    """(N, 3) surface points of the sphere seen at the pixel centres of ``intrinsics`` (see :func:`cap_pixels`)."""
    return cap_pixels(center_m, radius_m, intrinsics, visible_fraction=visible_fraction,
                      max_incidence_deg=max_incidence_deg, occluded_side=occluded_side)[0]


def cap_pixels(
    center_m: np.ndarray,
    radius_m: float,
    intrinsics: CameraIntrinsics = D435_640x480,
    *,
    visible_fraction: float = 1.0,
    max_incidence_deg: float = 80.0,
    occluded_side: tuple[float, float] = (1.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) surface points and (N, 2) integer pixel (u, v) of the sphere's visible cap.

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
        p, d, uv = p[keep], d[keep], uv[keep]
    n = (p - c) / radius_m
    cos_inc = -np.einsum("ij,ij->i", n, d) / np.linalg.norm(d, axis=1)
    seen = cos_inc >= math.cos(math.radians(max_incidence_deg))
    return p[seen], uv[seen].astype(np.int64)


def radius_sigma_correlated_m(
    points_m: np.ndarray,
    pixels: np.ndarray,
    center_m: np.ndarray,
    radius_m: float,
    sigma_z_m: np.ndarray | float,
    *,
    correlation_length_px: float,
) -> float:
    """1-sigma radius (m) of the least-squares fit when the depth noise is correlated on the pixel grid.

    Noise model: sigma_z per pixel times a unit-variance field with Gaussian
    autocorrelation exp(-r^2 / (2 L^2)), r in pixels (white noise filtered with a
    Gaussian of sigma L / sqrt(2), as ``applefit.synth`` renders it). With
    ``correlation_length_px`` = 0 this is the independent-pixel Cramer-Rao bound.
    """
    pts = np.asarray(points_m, float).reshape(-1, 3)
    if len(pts) < 4:
        return math.inf
    jac = depth_jacobian(pts, center_m, radius_m)
    sig = np.broadcast_to(np.asarray(sigma_z_m, dtype=float), (len(jac),))
    w = 1.0 / sig**2
    try:
        a_inv = linalg.inv((jac * w[:, None]).T @ jac)
    except np.linalg.LinAlgError:
        return math.inf
    if correlation_length_px <= 0:
        var = a_inv[3, 3]
    else:
        # B = G^T S G, S_ij = s_i s_j rho_ij, G = W J. With rho = (h * h) / sum(h^2) for a Gaussian
        # kernel h of sigma L / sqrt(2): B_ab = sum_k (h * I_a)(k) (h * I_b)(k) / sum(h^2), where
        # I_a is the image holding G_ia s_i at pixel i.
        ks = correlation_length_px / math.sqrt(2.0)
        half = int(math.ceil(4.0 * ks))
        h = cv2.getGaussianKernel(2 * half + 1, ks).ravel()
        uv = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
        u0, v0 = uv.min(axis=0) - half
        width, height = uv.max(axis=0) - uv.min(axis=0) + 2 * half + 1
        g = jac * (w * sig)[:, None]
        filtered = np.zeros((4, int(height), int(width)))
        for k in range(4):
            img = np.zeros((int(height), int(width)))
            np.add.at(img, (uv[:, 1] - v0, uv[:, 0] - u0), g[:, k])
            filtered[k] = cv2.sepFilter2D(img, cv2.CV_64F, h, h, borderType=cv2.BORDER_CONSTANT)
        flat = filtered.reshape(4, -1)
        b = flat @ flat.T / float(np.sum(h * h)) ** 2
        var = (a_inv @ b @ a_inv)[3, 3]
    if not math.isfinite(var) or var <= 0:
        return math.inf
    return math.sqrt(var)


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
    ``noise.sigma_z_m(Z)`` along its ray. With ``correlation_length_px`` L > 0
    the noise is correlated (Gaussian autocorrelation of length L pixels), which
    lowers the effective number of points (:func:`effective_points`), and the
    result is the exact precision of the least-squares fit under that noise
    (:func:`radius_sigma_correlated_m`). ``subpixel_samples``
    (1, 4, 9, ...) averages the variance over sub-pixel positions of the apple,
    which smooths the pixel-grid steps of far, small caps. Returns inf when the cap
    has too few pixels to determine a sphere. Double it for the diameter.
    """
    if correlation_length_px < 0:
        raise InputError(f"correlation_length_px must be >= 0, got {correlation_length_px}")
    per_side = max(1, int(round(math.sqrt(subpixel_samples))))
    offsets = (np.arange(per_side) / per_side) if per_side > 1 else np.zeros(1)
    variances = []
    for du in offsets:
        for dv in offsets:
            # Shift the centre by (du, dv) pixels at its range.
            center = np.array([du * range_m / intrinsics.fx, dv * range_m / intrinsics.fy, float(range_m)])
            pts, uv = cap_pixels(center, float(radius_m), intrinsics, visible_fraction=visible_fraction,
                                 max_incidence_deg=max_incidence_deg)
            sigma = math.inf
            if len(pts) >= 4:
                sigma = radius_sigma_correlated_m(pts, uv, center, float(radius_m), noise.sigma_z_m(pts[:, 2]),
                                                  correlation_length_px=correlation_length_px)
            if not math.isfinite(sigma):
                return math.inf
            variances.append(sigma * sigma)
    return math.sqrt(float(np.mean(variances)))


def effective_points(radius_m: float, range_m: float, *, correlation_length_px: float,
                     **options: Unpack[CapOptions]) -> float:
    """Effective number of independent points of the cap: N var_independent / var_correlated."""
    center = np.array([0.0, 0.0, float(range_m)])
    intrinsics = options.get("intrinsics", D435_640x480)
    pts, _ = cap_pixels(center, float(radius_m), intrinsics,
                        visible_fraction=float(options.get("visible_fraction", 1.0)),
                        max_incidence_deg=float(options.get("max_incidence_deg", 80.0)))
    indep = radius_crb_m(radius_m, range_m, **options)
    corr = radius_crb_m(radius_m, range_m, correlation_length_px=correlation_length_px, **options)
    return float(len(pts) * (indep / corr) ** 2)


def radius_crb_curve_m(
    radius_m: float,
    ranges_m: np.ndarray,
    **options: Unpack[CrbOptions],
) -> np.ndarray:
    """:func:`radius_crb_m` at each of ``ranges_m`` (same options)."""
    return np.array([radius_crb_m(radius_m, float(r), **options) for r in np.asarray(ranges_m, float)])
