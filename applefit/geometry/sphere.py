"""Sphere fitting: minimal 4-point solves (batched), Taubin algebraic fit, geometric least squares.

Parameters of a sphere are ``(cx, cy, cz, r)`` in metres. :class:`SphereModel` is the
RANSAC model (see :mod:`applefit.geometry.ransac`); :func:`fit_sphere` is the whole robust
pipeline: RANSAC with a radius prior -> Taubin fit on the inliers -> orthogonal-distance
Gauss-Newton/Levenberg-Marquardt -> refit at the prior's bound if the radius left it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np

from applefit.geometry import linalg
from applefit.geometry.ransac import ransac
from applefit.results.status import SphereStatus

#: ``fun(x) -> (residuals (N,), jacobian (N, k))`` of a least-squares problem in k parameters.
_ResidualFunction: TypeAlias = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _nan4() -> np.ndarray:
    return np.full(4, np.nan)


def sphere_from_4_points(samples: np.ndarray, *, rel_eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Spheres through 4 points each: (H, 4, 3) -> params (H, 4), valid (H,).

    Subtracting the first point leaves the linear system 2 d_i . x = |d_i|^2 (i = 1..3), solved
    for the whole batch at once; degenerate samples (coplanar, repeated points) are flagged by
    their determinant and solved against the identity so that none raises.
    """
    p0 = samples[:, 0, :]
    d = samples[:, 1:, :] - p0[:, None, :]  # (H, 3, 3) rows d1, d2, d3
    b = 0.5 * np.einsum("hij,hij->hi", d, d)  # |d_i|^2 / 2
    det = np.linalg.det(d)
    valid = np.abs(det) > rel_eps * np.sqrt(8.0 * b.prod(axis=1))  # relative to |d1| |d2| |d3|
    d[~valid] = np.eye(3)
    x = np.linalg.solve(d, b[..., None])[..., 0]
    params = np.empty((len(samples), 4))
    params[:, :3] = p0 + x
    params[:, 3] = np.sqrt(np.einsum("ij,ij->i", x, x))
    return params, valid


def sphere_residuals(params: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Absolute orthogonal distances of ``points`` (N, 3) to one sphere (4,)."""
    dist: np.ndarray = np.abs(np.linalg.norm(points - params[:3], axis=1) - params[3])
    return dist


def taubin_sphere(points: np.ndarray) -> np.ndarray | None:
    """Taubin's algebraic sphere fit (nearly unbiased on small caps, unlike Kasa's), (N, 3) -> (4,).

    Minimises sum(F^2) / sum(|grad F|^2) for F = A|q|^2 + B.q + E over centred points q;
    with centred data the constraint is diagonal, so the generalised eigenproblem reduces
    to a 4x4 symmetric one. Returns None for degenerate (planar or too few) points.
    """
    if len(points) < 4:
        return None
    mean = points.mean(axis=0)
    q = points - mean
    z = (q * q).sum(axis=1)
    zbar = float(z.mean())
    if not zbar > 0:
        return None
    x = np.empty((len(points), 4))  # columns: A, B (3); E eliminated by centring
    x[:, 0] = z - zbar
    x[:, 1:] = q
    m = x.T @ x / len(points)
    nd = np.array([4.0 * zbar, 1.0, 1.0, 1.0])
    s = 1.0 / np.sqrt(nd)
    _, v = np.linalg.eigh(m * s[:, None] * s[None, :])
    a = v[:, 0] * s  # smallest eigenvalue
    if abs(a[0]) < 1e-12 * np.linalg.norm(a):
        return None  # a plane: infinite radius
    center = mean - a[1:] / (2.0 * a[0])
    r2 = float(a[1:] @ a[1:]) / (4.0 * a[0] ** 2) + zbar
    if not r2 > 0:
        return None
    return np.concatenate([center, [math.sqrt(r2)]])


def _lm(fun: _ResidualFunction, x0: np.ndarray, *, iterations: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Levenberg-Marquardt for small parameter vectors; ``fun(x) -> (residuals (N,), jacobian (N, k))``.

    Returns the solution, (J^T J)^-1 at it (None if singular) and its residuals.
    """
    x = np.array(x0, dtype=float)
    res, jac = fun(x)
    cost = float(res @ res)
    lam = 1e-4
    for _ in range(iterations):
        jtj = jac.T @ jac
        g = jac.T @ res
        diag = np.diag(np.diag(jtj) + 1e-18)
        # Damping grows until a trial step lowers the cost; ``step`` stays None when none does
        # within 8 tries, when the system is singular or when the step is too small to matter.
        step: np.ndarray | None = None
        for _ in range(8):
            try:
                trial = linalg.solve(jtj + lam * diag, -g)
            except np.linalg.LinAlgError:
                break
            if float(np.abs(trial).max()) < 1e-6:  # converged: nothing left worth evaluating
                break
            res_new, jac_new = fun(x + trial)
            cost_new = float(res_new @ res_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                step = trial
                break
            lam *= 10.0
        if step is None:
            break
        x, res, jac = x + step, res_new, jac_new
        lam = max(lam * 0.1, 1e-9)
        done = cost - cost_new <= 1e-4 * cost or float(np.abs(step).max()) < 1e-5  # 10 micrometres
        cost = cost_new
        if done:
            break
    try:
        inv = linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        inv = None
    return x, inv, res


class _Residuals:
    """Least-squares residuals of a fixed cloud, with per-point quantities computed once.

    ``kind="ray"``: measured range minus the range where the point's viewing ray (from
    ``camera``) meets the sphere; rays that graze or miss it are clamped at a grazing angle of
    about 84 degrees (their depth is unreliable anyway, and the clamp keeps derivatives finite).
    ``kind="orthogonal"``: |p - c| - r.
    """

    def __init__(self, points: np.ndarray, kind: str, camera: np.ndarray | None = None) -> None:
        if kind not in ("ray", "orthogonal"):
            raise ValueError(f"residual must be 'ray' or 'orthogonal', got {kind!r}")
        self.kind = kind
        self.points = points
        self.camera = np.zeros(3) if camera is None else np.asarray(camera, float)
        if kind == "ray":
            rel = points - self.camera
            self.t = np.sqrt(np.einsum("ij,ij->i", rel, rel))
            self.u = [np.ascontiguousarray(rel[:, i] / self.t) for i in range(3)]

    def abs(self, params: np.ndarray) -> np.ndarray:
        """Absolute residuals of every point for one sphere."""
        if self.kind == "orthogonal":
            return sphere_residuals(params, self.points)
        cx, cy, cz = (params[i] - self.camera[i] for i in range(3))
        r = params[3]
        ux, uy, uz = self.u
        b = ux * cx + uy * cy + uz * cz
        s = np.sqrt(np.maximum(b * b - (cx * cx + cy * cy + cz * cz - r * r), (0.1 * r) ** 2))
        dist: np.ndarray = np.abs(self.t - b + s)
        return dist

    def function(self, select: np.ndarray | None, fixed_radius: float | None) -> _ResidualFunction:
        """``fun(x) -> (residuals, jacobian)`` on the selected points, for :func:`_lm`."""
        k = 4 if fixed_radius is None else 3
        if self.kind == "orthogonal":
            pts = self.points if select is None else self.points[select]

            def ortho(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                d = pts - x[:3]
                n = np.maximum(np.sqrt(np.einsum("ij,ij->i", d, d)), 1e-12)
                jac = np.empty((len(pts), k))
                jac[:, :3] = -d / n[:, None]
                if k == 4:
                    jac[:, 3] = -1.0
                return n - (x[3] if fixed_radius is None else fixed_radius), jac
            return ortho
        t = self.t if select is None else self.t[select]
        ux, uy, uz = self.u if select is None else (a[select] for a in self.u)
        cam = self.camera

        def ray(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            cx, cy, cz = x[0] - cam[0], x[1] - cam[1], x[2] - cam[2]
            r = x[3] if fixed_radius is None else fixed_radius
            b = ux * cx + uy * cy + uz * cz
            s = np.sqrt(np.maximum(b * b - (cx * cx + cy * cy + cz * cz - r * r), (0.1 * r) ** 2))
            inv_s = 1.0 / s
            g = b * inv_s - 1.0
            # residual = t - (b - s): d/dc = u (b/s - 1) - c/s, d/dr = r/s
            jac = np.empty((len(t), k))
            jac[:, 0] = ux * g - cx * inv_s
            jac[:, 1] = uy * g - cy * inv_s
            jac[:, 2] = uz * g - cz * inv_s
            if k == 4:
                jac[:, 3] = r * inv_s
            return t - b + s, jac
        return ray

    def refine(self, params: np.ndarray, select: np.ndarray | None = None, *, iterations: int = 15,
               fixed_radius: float | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        x0 = np.asarray(params[:3] if fixed_radius is not None else params[:4], dtype=float)
        x, inv, res = _lm(self.function(select, fixed_radius), x0, iterations=iterations)
        if fixed_radius is not None:
            x = np.concatenate([x, [fixed_radius]])
            if inv is not None:
                full = np.zeros((4, 4))
                full[:3, :3] = inv
                inv = full
        return x, inv, res


def expected_radius_sigma(points: np.ndarray, params: np.ndarray, *, noise_sigma_m: float,
                          covariance_inflation: float = 1.0, camera: np.ndarray | None = None) -> float:
    """1-sigma radius error a ray least-squares fit would have on these rays if the sphere were ``params``.

    The Cramer-Rao-like spread sqrt([(J^T J)^-1]_rr) * sigma_z at the given geometry (range and
    visible cap), independent of what a fit on noisy data returned.
    """
    pts = np.asarray(points, float)
    if len(pts) < 4 or not np.all(np.isfinite(params)):
        return math.nan
    origin = pts.mean(axis=0)
    cam = (np.zeros(3) if camera is None else np.asarray(camera, float)) - origin
    local = np.concatenate([params[:3] - origin, params[3:4]])
    _, jac = _Residuals(pts - origin, "ray", cam).function(None, None)(local)
    try:
        inv = linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return math.nan
    return float(math.sqrt(max(inv[3, 3], 0.0) * covariance_inflation) * noise_sigma_m)


def refine_sphere(points: np.ndarray, params: np.ndarray, *, iterations: int = 15,
                  fixed_radius: float | None = None, residual: str = "ray",
                  camera: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Geometric least squares (Levenberg-Marquardt) of a sphere from ``params`` (4,).

    ``residual="orthogonal"``: orthogonal distance |p - c| - r. ``residual="ray"``: distance
    along the viewing ray from ``camera`` (default the origin), the maximum-likelihood residual
    for stereo depth, whose error is along the ray; orthogonal distances with that noise
    shrink the radius on small caps, by millimetres at D435 noise (``applefit bench geometry``
    compares both residuals).
    With ``fixed_radius`` only the center moves (a constrained refit at a prior bound).
    Returns the parameters (4,), (J^T J)^-1 and the residuals.
    """
    return _Residuals(np.asarray(points, float), residual, camera).refine(
        params, iterations=iterations, fixed_radius=fixed_radius)


@dataclass(slots=True)
class SphereModel:
    """RANSAC model of a sphere with a radius prior (metres); see :mod:`applefit.geometry.ransac`."""

    radius_min_m: float = 0.0
    radius_max_m: float = math.inf
    min_samples: int = 4

    def _in_prior(self, r: np.ndarray) -> np.ndarray:
        return (r >= self.radius_min_m) & (r <= self.radius_max_m)

    def estimate_batch(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        params, valid = sphere_from_4_points(samples)
        return params, valid & self._in_prior(params[:, 3])

    def residuals_batch(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        # |p - c|^2 through one matrix product: the (H, N) matrix without an (H, N, 3) temporary.
        p2 = np.einsum("ij,ij->i", data, data)
        c = params[:, :3]
        d2 = p2[None, :] - 2.0 * (c @ data.T) + np.einsum("ij,ij->i", c, c)[:, None]
        dist: np.ndarray = np.abs(np.sqrt(np.maximum(d2, 0.0)) - params[:, 3:4])
        return dist

    def estimate(self, data: np.ndarray) -> np.ndarray | None:
        params = taubin_sphere(data)
        if params is None or not self._in_prior(np.array([params[3]]))[0]:
            return None
        return params

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        return sphere_residuals(params, data)


@dataclass(slots=True)
class SphereFit:
    """Result of :func:`fit_sphere`; ``status`` says how it ended (:class:`~applefit.results.SphereStatus`)."""

    params: np.ndarray = field(default_factory=_nan4)
    status: SphereStatus = SphereStatus.FAILED
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    radius_sigma_m: float = float("nan")
    rms_m: float = float("nan")
    n_trials: int = 0
    unconstrained_radius_m: float = float("nan")

    @property
    def center(self) -> np.ndarray:
        return self.params[:3]

    @property
    def radius(self) -> float:
        return float(self.params[3])

    @property
    def inlier_ratio(self) -> float:
        return float(self.inliers.mean()) if self.inliers.size else float("nan")

    @property
    def ok(self) -> bool:
        return self.status in (SphereStatus.OK, SphereStatus.RADIUS_AT_MIN, SphereStatus.RADIUS_AT_MAX)


def fit_sphere(points: np.ndarray, *, radius_min_m: float = 0.02, radius_max_m: float = 0.06,
               inlier_threshold_m: float = 0.003, max_trials: int = 1000, stop_probability: float = 0.999,
               batch_size: int = 32, refine_iterations: int = 10, max_ransac_points: int = 256,
               residual: str = "ray", camera: np.ndarray | None = None, covariance_inflation: float = 1.0,
               noise_sigma_m: float = 0.0, rng: np.random.Generator | int | None = 0) -> SphereFit:
    """Robust sphere fit of ``points`` (N, 3), metres, camera frame, with a radius prior.

    RANSAC (4-point spheres within the prior) on at most ``max_ransac_points`` random points finds
    the consensus; Taubin's fit on them seeds the least squares (``residual``, see
    :func:`refine_sphere`); if the radius then leaves the prior, the center is refit with the
    radius at the violated bound (status "radius_at_min"/"radius_at_max").
    ``covariance_inflation`` multiplies the least-squares variance: spatially correlated depth
    noise makes neighbouring points far from independent. ``noise_sigma_m``, the expected
    per-point error, floors the residual spread in the covariance: a fit that absorbed the noise
    (small residuals, wrong sphere) must not look precise.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
        return SphereFit(status=SphereStatus.TOO_FEW_POINTS, inliers=np.zeros(len(pts), dtype=bool))
    rng = np.random.default_rng(rng)
    # Work near the data (any data point will do): the residual matrix's expansion cancels less.
    origin = pts[len(pts) // 2].copy()
    local = pts - origin
    cam = (np.zeros(3) if camera is None else np.asarray(camera, float)) - origin
    model = SphereModel(radius_min_m=radius_min_m, radius_max_m=radius_max_m)
    # RANSAC only has to find the consensus, which a few hundred random points show as well as
    # thousands; every point comes back for the inlier selection and the least squares.
    sub = local
    if len(local) > max_ransac_points:
        sub = local[rng.choice(len(local), size=max_ransac_points, replace=False)]
    found = ransac(sub, model, residual_threshold=inlier_threshold_m, max_trials=max_trials,
                   stop_probability=stop_probability, batch_size=batch_size, local_steps=0, score_points=None,
                   rng=rng)
    if found.params is None or found.inliers.sum() < 4:
        return SphereFit(status=SphereStatus.RANSAC_FAILED, inliers=np.zeros(len(pts), dtype=bool),
                         n_trials=found.n_trials)
    seed = taubin_sphere(sub[found.inliers])
    if seed is None or not np.all(np.isfinite(seed)) or not 0.5 * radius_min_m < seed[3] < 2.0 * radius_max_m:
        seed = found.params
    cloud = _Residuals(local, residual, cam)
    # Local optimisation: select the inliers with the better sphere, by the residual the least
    # squares minimises (along the rays, a point near the limb a few mm off the surface is far
    # off along its ray and must go), fit, and refit once more if the set still moved.
    inliers = cloud.abs(seed) < inlier_threshold_m
    if inliers.sum() < 4:
        inliers = sphere_residuals(found.params, local) < inlier_threshold_m
        if inliers.sum() < 4:
            return SphereFit(status=SphereStatus.RANSAC_FAILED, inliers=inliers, n_trials=found.n_trials)
    params, inv, res = cloud.refine(seed, inliers, iterations=refine_iterations)
    if np.all(np.isfinite(params)):
        again = cloud.abs(params) < inlier_threshold_m
        if again.sum() >= 4 and np.count_nonzero(again != inliers) > 0.002 * len(local):
            inliers = again
            params, inv, res = cloud.refine(params, inliers, iterations=refine_iterations)
    status = SphereStatus.OK
    unconstrained = float(params[3])
    sigma_r = float("nan")
    if inv is not None and np.all(np.isfinite(params)):
        dof = max(len(res) - 4, 1)
        spread = max(float(res @ res) / dof, noise_sigma_m * noise_sigma_m)
        sigma_r = float(np.sqrt(max(inv[3, 3], 0.0) * spread * covariance_inflation))
    if not np.all(np.isfinite(params)) or not radius_min_m <= params[3] <= radius_max_m:
        # The prior holds after refinement too: refit the center with the radius at the violated bound.
        bound = radius_max_m if params[3] > radius_max_m else radius_min_m
        status = SphereStatus.RADIUS_AT_MIN if bound == radius_min_m else SphereStatus.RADIUS_AT_MAX
        start = params if np.all(np.isfinite(params)) else found.params
        params, inv, res = cloud.refine(np.concatenate([start[:3], [bound]]), inliers, iterations=refine_iterations,
                                        fixed_radius=bound)
        # At a bound the data wanted a radius outside the prior: the fit is weak evidence of the size.
        gap = abs(unconstrained - bound) if np.isfinite(unconstrained) else 0.0
        sigma_r = float(max(np.nan_to_num(sigma_r), gap, 0.25 * (radius_max_m - radius_min_m)))
    rms = float(np.sqrt(res @ res / len(res)))
    params = np.concatenate([params[:3] + origin, params[3:]])
    return SphereFit(params=params, status=status, inliers=inliers, radius_sigma_m=float(sigma_r), rms_m=rms,
                     n_trials=found.n_trials, unconstrained_radius_m=unconstrained)
