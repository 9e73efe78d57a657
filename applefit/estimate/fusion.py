"""The recommended estimate: the sphere fit and a silhouette estimate weighted by their expected variances."""

from __future__ import annotations

import math

import numpy as np

from applefit.geometry.circle import CircleEstimate
from applefit.geometry.config import GeometryConfig
from applefit.geometry.sphere import SphereFit
from applefit.geometry.uncertainty import sphere_sigma
from applefit.results import AppleEstimate, Method, SphereStatus


def recommend(out: AppleEstimate, sphere: SphereFit | None, sil: CircleEstimate, sil_name: Method,
              sil_sigma: float, cfg: GeometryConfig, expected: float) -> None:
    """:func:`weigh` the two, then keep the result inside the radius prior (:func:`within_prior`)."""
    weigh(out, sphere, sil, sil_name, sil_sigma, cfg, expected)
    within_prior(out, cfg)


def within_prior(out: AppleEstimate, cfg: GeometryConfig) -> None:
    """Move a recommended radius outside [radius_min_m, radius_max_m] onto the nearer bound.

    The sphere fit never leaves the prior, but a silhouette estimate can: the visible patch of an
    apple that is mostly hidden is smaller than any apple, a mask drawn over two is wider. The
    center moves along its ray by the same amount (the surface the camera saw stays where it was),
    and the 1-sigma grows by the move: such a frame says little about the apple's size.
    """
    r = out.radius
    if not np.isfinite(r):
        return
    bounded = min(max(r, cfg.radius_min_m), cfg.radius_max_m)
    if bounded == r:
        return
    norm = float(np.linalg.norm(out.center))
    if norm > 0:
        out.center = out.center * (1.0 + (bounded - r) / norm)
    out.radius = bounded
    out.radius_sigma = math.hypot(out.radius_sigma, bounded - r) if np.isfinite(out.radius_sigma) else abs(bounded - r)
    out.method_reason += (f"; {r * 1e3:.1f} mm is outside the radius prior "
                          f"{cfg.radius_min_m * 1e3:.0f}-{cfg.radius_max_m * 1e3:.0f} mm: held at its bound")


def weigh(out: AppleEstimate, sphere: SphereFit | None, sil: CircleEstimate, sil_name: Method,
          sil_sigma: float, cfg: GeometryConfig, expected: float) -> None:
    """Inverse-variance weighting of the sphere fit and the silhouette estimate (caliper or circle).

    Sets ``out``'s recommended center, radius, radius_sigma, method and method_reason (and
    sphere_radius_sigma). ``sil_sigma`` is the silhouette's expected 1-sigma radius error (m),
    ``expected`` the spread a sphere fit would have at the silhouette's sphere (m, NaN if unknown).
    """
    # The sphere takes part only as a finished fit with a finite covariance.
    fit = sphere if sphere is not None and sphere.ok and np.isfinite(sphere.radius_sigma_m) else None
    c_ok = np.isfinite(sil.radius_m) and np.isfinite(sil_sigma)
    s_sig = math.nan
    if fit is not None:
        s_sig = sphere_sigma(fit, cfg, out.cap_angle_deg, expected, out.mask_fill)
        out.sphere_radius_sigma = s_sig
    if fit is not None and c_ok:
        if fit.status != SphereStatus.OK:
            # A sphere held at the prior's bound is a constraint, not a measurement: the silhouette decides.
            out.center, out.radius, out.radius_sigma = sil.center.copy(), sil.radius_m, sil_sigma
            out.method = sil_name
            out.method_reason = (f"sphere fit wanted {fit.unconstrained_radius_m * 1e3:.1f} mm, outside the prior "
                                 f"({fit.status}); {sil_name} {sil.radius_m * 1e3:.1f}+-{sil_sigma * 1e3:.1f} mm")
            return
        if abs(fit.radius - sil.radius_m) > cfg.max_disagreement_sigma * math.hypot(s_sig, sil_sigma):
            out.center, out.radius, out.radius_sigma = sil.center.copy(), sil.radius_m, sil_sigma
            out.method = sil_name
            out.method_reason = (f"sphere {fit.radius * 1e3:.1f}+-{s_sig * 1e3:.1f} mm disagrees with {sil_name} "
                                 f"{sil.radius_m * 1e3:.1f}+-{sil_sigma * 1e3:.1f} mm by more than "
                                 f"{cfg.max_disagreement_sigma:g} sigma: sphere dropped (occlusion or stray depth)")
            return
        ws, wc = 1.0 / max(s_sig, 1e-5) ** 2, 1.0 / max(sil_sigma, 1e-5) ** 2
        w = ws / (ws + wc)
        out.center = w * fit.center + (1 - w) * sil.center
        out.radius = float(w * fit.radius + (1 - w) * sil.radius_m)
        # The two share the fruit's shape error: do not claim the independent-errors gain for that part.
        shape = min(cfg.shape_sigma_silhouette, cfg.shape_sigma_sphere) * out.radius
        out.radius_sigma = float(math.sqrt(1.0 / (ws + wc) + shape * shape * 0.5))
        out.method = Method.WEIGHTED
        gap = abs(fit.radius - sil.radius_m) / math.sqrt(s_sig**2 + sil_sigma**2)
        out.method_reason = (f"inverse variance: sphere {fit.radius * 1e3:.1f}+-{s_sig * 1e3:.1f} mm "
                             f"(cap {out.cap_angle_deg:.0f} deg, inliers {fit.inlier_ratio:.2f}), "
                             f"{sil_name} {sil.radius_m * 1e3:.1f}+-{sil_sigma * 1e3:.1f} mm; "
                             f"sphere weight {w:.2f}; they differ by {gap:.1f} sigma")
    elif fit is not None:
        out.center, out.radius, out.radius_sigma = fit.center.copy(), fit.radius, s_sig
        out.method = Method.SPHERE
        out.method_reason = "no silhouette estimate"
    elif c_ok:
        out.center, out.radius, out.radius_sigma = sil.center.copy(), sil.radius_m, sil_sigma
        out.method = sil_name
        out.method_reason = "no sphere fit: " + (sphere.status if sphere is not None else "too few depth points")
