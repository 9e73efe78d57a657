"""Expected 1-sigma radius errors of the silhouette and sphere-fit estimates: the weights of the fusion.

Each term is a physical error source in metres: outline error, depth noise of the median,
fruit shape (apples are not spheres), occlusion, a poor consensus and an implausibly wide cap.
``applefit bench accuracy`` reports how well these sigmas cover the real errors.
"""

from __future__ import annotations

import math

import numpy as np

from applefit.geometry.circle import CircleEstimate
from applefit.geometry.config import GeometryConfig
from applefit.geometry.outline import EDGE_SIGMA_PX
from applefit.geometry.sphere import SphereFit

#: Share of its enclosing circle that a whole apple's silhouette fills; less means parts are hidden.
FULL_FILL = 0.85
#: Outline points whose errors move together (a mask's error varies slowly along its outline).
OUTLINE_CORRELATION_POINTS = 10.0


def outline_sigma_px(mask_sigma_px: float, *, edge_support: float = 0.0,
                     edge_sigma_px: float = EDGE_SIGMA_PX) -> float:
    """1-sigma error of a refined outline point, pixels, averaged over the outline.

    Where the colour edge supports a point, the refinement combines the mask (``mask_sigma_px``)
    and the edge (``edge_sigma_px``) by their variances; elsewhere the mask's error stands.
    ``edge_support`` 0 (no refinement) gives the mask's own sigma.
    """
    s = min(max(float(edge_support), 0.0), 1.0)
    m2, e2 = mask_sigma_px**2, edge_sigma_px**2
    combined = m2 * e2 / (m2 + e2) if m2 + e2 > 0 else 0.0
    return math.sqrt(s * combined + (1.0 - s) * m2)


def silhouette_sigma(circle: CircleEstimate, *, fill: float, n_eff: float, cfg: GeometryConfig,
                      focal_px: float, edge_support: float = 0.0) -> float:
    """Expected 1-sigma radius error of a silhouette estimate (circle or caliper), metres.

    Edge: R = D sin(alpha) with alpha from a few extreme outline pixels, each off by
    :func:`outline_sigma_px` (the mask's mask_edge_sigma_px, less where the refinement found the
    colour edge: ``edge_support``). Depth: D is a median of n_eff independent depth samples.
    A circle fitted to part of the silhouette (an occluded apple) adds its fit's radius error.
    Shape: real fruit are not spheres (shape_sigma_silhouette of R). Occlusion: a mask that fills
    less of its enclosing circle than a whole apple (about 0.85) may have lost its extremes
    (mildly: leaves rarely hide all of them; measured with `applefit bench accuracy`).
    """
    d = float(np.linalg.norm(circle.center))
    r = circle.radius_m
    point_px = outline_sigma_px(cfg.mask_edge_sigma_px, edge_support=edge_support)
    edge = d * point_px / focal_px
    if np.isfinite(circle.arc_sigma_per_px):
        # A circle fitted to the visible arc of the silhouette: its radius is only as good as the
        # arc is long (the fit's own covariance, with the outline's point error; neighbouring
        # outline points' errors are alike over about OUTLINE_CORRELATION_POINTS of them).
        arc = d * point_px * circle.arc_sigma_per_px * math.sqrt(OUTLINE_CORRELATION_POINTS) / focal_px
        edge = math.hypot(edge, arc)
    depth = r * cfg.noise.sigma_z_m(d) / d / math.sqrt(max(n_eff, 1.0)) * 1.25
    shape = cfg.shape_sigma_silhouette * r
    occl = r * max(0.0, FULL_FILL - fill) * 0.15
    return math.sqrt(edge * edge + depth * depth + shape * shape + occl * occl)


def sphere_sigma(sphere: SphereFit, cfg: GeometryConfig, cap_angle_deg: float, expected: float,
                  fill: float) -> float:
    """Expected 1-sigma radius error of the sphere fit (metres).

    The larger of the fit's own covariance and ``expected`` (the spread a fit would have at the
    silhouette's sphere: range, cap and noise, not the fit's own possibly shrunken solution),
    plus shape, weak consensus and implausible cap terms.
    """
    ls = max(sphere.radius_sigma_m, expected) if np.isfinite(expected) else sphere.radius_sigma_m
    shape = cfg.shape_sigma_sphere * sphere.radius
    low_inliers = max(0.0, 0.7 - sphere.inlier_ratio) * sphere.radius  # a poor consensus is distrusted
    # A camera sees less than a hemisphere: a fitted cap wider than 90 degrees means the sphere
    # shrank into the noise.
    too_wide = max(0.0, (cap_angle_deg - 90.0) / 30.0) * sphere.radius if np.isfinite(cap_angle_deg) else 0.0
    # Occluders leave mixed (flying) depth pixels along their edges inside the mask.
    occl = sphere.radius * max(0.0, FULL_FILL - fill) * 0.5 if np.isfinite(fill) else 0.0
    return math.sqrt(ls * ls + shape * shape + low_inliers**2 + too_wide**2 + occl * occl)
