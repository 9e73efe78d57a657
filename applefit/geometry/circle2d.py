"""A circle in the plane (an apple's silhouette, or part of it): params (u, v, r), for the generic RANSAC.

:func:`fit_circle` is the least-squares circle through points on an arc (an algebraic
start refined on the geometric distances, which stay unbiased on short arcs);
:class:`CircleModel` gives :func:`applefit.geometry.ransac` three-point circles within a
radius range, so the circle of a silhouette is found among outline points that also
contain occlusion boundaries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from applefit.geometry import linalg

FloatArray = NDArray[np.float64]


def as_complex(points: FloatArray) -> NDArray[np.complex128]:
    """(..., 2) points as complex numbers u + iv (...,): one array operation where x and y would need two."""
    z: NDArray[np.complex128] = np.ascontiguousarray(points, dtype=np.float64).view(np.complex128)[..., 0]
    return z


def circle_from_3_points(samples: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Circles through each triple: (H, 3, 2) -> params (H, 3) and valid (H,) (not collinear)."""
    z = as_complex(samples)
    a = z[:, 0]
    ab, ac = z[:, 1] - a, z[:, 2] - a
    # In complex numbers, with w = ac / ab: centre - a = ab (w - |w|^2) / (w - conj(w)); the
    # three are collinear when w is real.
    with np.errstate(divide="ignore", invalid="ignore"):  # a repeated point: w infinite or NaN, not valid
        w = ac / ab
        im = w.imag
        valid = np.abs(im) > 1e-9 * np.abs(w)
        offset = ab * (w - (w.real * w.real + im * im)) / (2j * np.where(valid, im, 1.0))
    params = np.empty((len(z), 3))
    params[:, 0] = a.real + offset.real
    params[:, 1] = a.imag + offset.imag
    params[:, 2] = np.abs(offset)
    return params, valid


def fit_circle(points: FloatArray, *, iterations: int = 3) -> FloatArray | None:
    """Least-squares circle (u, v, r) of (N, 2) points: Kasa's algebraic fit, then Gauss-Newton on distances."""
    fit = fit_circle_cov(points, iterations=iterations)
    return None if fit is None else fit[0]


def fit_circle_cov(points: FloatArray, *, iterations: int = 3) -> tuple[FloatArray, FloatArray] | None:
    """:func:`fit_circle` and its unit covariance (J^T J)^-1 (3, 3): times the points' variance, the
    covariance of (u, v, r); it grows as the points cover less of the circle."""
    p = np.asarray(points, float)
    if len(p) < 3:
        return None
    mean = p.mean(axis=0)
    q = p - mean
    # Kasa: |q|^2 = 2 c.q + (r^2 - |c|^2), linear in (c, r^2 - |c|^2); normal equations (3 x 3).
    a = np.column_stack([2.0 * q, np.ones(len(q))])
    try:
        sol = linalg.solve(a.T @ a, a.T @ np.einsum("ij,ij->i", q, q))
    except np.linalg.LinAlgError:
        return None
    center = sol[:2]
    r2 = sol[2] + center @ center
    if not np.isfinite(r2) or r2 <= 0:
        return None
    params = np.array([center[0], center[1], np.sqrt(r2)])
    jtj = np.eye(3)
    for step_index in range(iterations + 1):
        d = q - params[:2]
        dist = np.maximum(np.sqrt(np.einsum("ij,ij->i", d, d)), 1e-12)
        jac = np.column_stack([-d / dist[:, None], -np.ones(len(q))])
        jtj = jac.T @ jac
        if step_index == iterations:
            break  # the Jacobian at the solution, for the covariance
        try:
            step = linalg.solve(jtj, -(jac.T @ (dist - params[2])))
        except np.linalg.LinAlgError:
            break
        params = params + step
        if np.linalg.norm(step) < 1e-9 * max(params[2], 1.0):
            break
    if not np.all(np.isfinite(params)) or params[2] <= 0:
        return None
    try:
        cov: FloatArray = linalg.inv(jtj)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return np.array([params[0] + mean[0], params[1] + mean[1], params[2]], dtype=np.float64), cov


@dataclass(slots=True)
class CircleModel:
    """RANSAC model of a circle in the plane with a radius range; see :mod:`applefit.geometry.ransac`."""

    radius_min: float = 0.0
    radius_max: float = np.inf
    min_samples: int = 3

    def estimate_batch(self, samples: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        params, valid = circle_from_3_points(samples)
        return params, valid & (params[:, 2] >= self.radius_min) & (params[:, 2] <= self.radius_max)

    def residuals_batch(self, params: FloatArray, data: FloatArray) -> FloatArray:
        dist: FloatArray = np.abs(np.abs(as_complex(data)[None, :] - as_complex(params[:, :2])[:, None])
                                  - params[:, 2:3])
        return dist

    def estimate(self, data: FloatArray) -> FloatArray | None:
        params = fit_circle(data)
        if params is None or not self.radius_min <= params[2] <= self.radius_max:
            return None
        return params

    def residuals(self, params: FloatArray, data: FloatArray) -> FloatArray:
        dist: FloatArray = np.abs(np.abs(as_complex(data) - complex(params[0], params[1])) - params[2])
        return dist
