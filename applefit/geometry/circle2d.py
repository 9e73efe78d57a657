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


def circle_from_3_points(samples: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Circles through each triple: (H, 3, 2) -> params (H, 3) and valid (H,) (not collinear)."""
    a, b, c = samples[:, 0], samples[:, 1], samples[:, 2]
    ab, ac = b - a, c - a
    det = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    b2, c2 = np.einsum("ij,ij->i", ab, ab), np.einsum("ij,ij->i", ac, ac)
    valid = np.abs(det) > 1e-9 * np.sqrt(np.maximum(b2 * c2, 1e-300))
    d = np.where(valid, det, 1.0)
    ux = (ac[:, 1] * b2 - ab[:, 1] * c2) / d
    uy = (ab[:, 0] * c2 - ac[:, 0] * b2) / d
    center = a + np.column_stack([ux, uy])
    r = np.hypot(ux, uy)
    return np.column_stack([center, r]), valid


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
        d2 = (np.einsum("ij,ij->i", data, data)[None, :] - 2.0 * (params[:, :2] @ data.T)
              + np.einsum("ij,ij->i", params[:, :2], params[:, :2])[:, None])
        dist: FloatArray = np.abs(np.sqrt(np.maximum(d2, 0.0)) - params[:, 2:3])
        return dist

    def estimate(self, data: FloatArray) -> FloatArray | None:
        params = fit_circle(data)
        if params is None or not self.radius_min <= params[2] <= self.radius_max:
            return None
        return params

    def residuals(self, params: FloatArray, data: FloatArray) -> FloatArray:
        dist: FloatArray = np.abs(np.linalg.norm(data - params[:2], axis=1) - params[2])
        return dist
