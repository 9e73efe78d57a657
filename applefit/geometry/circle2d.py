"""A circle in the plane (an apple's silhouette, or part of it): params (u, v, r), for the generic RANSAC.

:func:`fit_circle` is the least-squares circle through points on an arc (an algebraic
start refined on the geometric distances, which stay unbiased on short arcs);
:class:`CircleModel` gives :func:`applefit.geometry.ransac` three-point circles within a
radius range, so the circle of a silhouette is found among outline points that also
contain occlusion boundaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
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
    z = as_complex(points)
    n = len(z)
    if n < 3:
        return None
    mean = z.sum() / n
    q = z - mean
    # Kasa: |q|^2 = 2 c.q + (r^2 - |c|^2), linear in (c, r^2 - |c|^2); normal equations (3 x 3).
    a = np.empty((n, 3))
    a[:, 0], a[:, 1], a[:, 2] = 2.0 * q.real, 2.0 * q.imag, 1.0
    sq = q.real * q.real + q.imag * q.imag
    try:
        sol = linalg.solve(_gram(a), sq @ a)
    except np.linalg.LinAlgError:
        return None
    r2 = sol[2] + sol[0] * sol[0] + sol[1] * sol[1]
    if not np.isfinite(r2) or r2 <= 0:
        return None
    params = np.array([sol[0], sol[1], math.sqrt(r2)])
    jtj = np.eye(3)
    jac = np.empty((n, 3))
    jac[:, 2] = -1.0
    for step_index in range(iterations + 1):
        d = q - complex(params[0], params[1])
        dist = np.maximum(np.abs(d), 1e-12)
        unit = d / dist
        jac[:, 0], jac[:, 1] = -unit.real, -unit.imag
        jtj = _gram(jac)
        if step_index == iterations:
            break  # the Jacobian at the solution, for the covariance
        try:
            step = linalg.solve(jtj, -((dist - params[2]) @ jac))
        except np.linalg.LinAlgError:
            break
        params = params + step
        if math.sqrt(float(step @ step)) < 1e-9 * max(params[2], 1.0):
            break
    if not np.all(np.isfinite(params)) or params[2] <= 0:
        return None
    try:
        cov: FloatArray = linalg.inv(jtj)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return np.array([params[0] + mean.real, params[1] + mean.imag, params[2]], dtype=np.float64), cov


def _gram(a: FloatArray) -> FloatArray:
    """A^T A of a tall (N, 3) matrix (OpenCV's product: cheaper than numpy's for so few columns)."""
    gram: FloatArray = np.asarray(cv2.mulTransposed(a, True), dtype=np.float64)
    return gram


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
