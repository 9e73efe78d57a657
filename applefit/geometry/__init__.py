"""Geometry: back-projection, robust sphere fit, circle methods (thesis and perspective-correct), stem axis."""

from applefit.geometry.axis import axis_status, lift_to_sphere, stem_axis, thesis_theta
from applefit.geometry.circle import (CircleEstimate, enclosing_circle_px, perspective_circle, tangent_cone,
                                      thesis_circle)
from applefit.geometry.cloud import backproject, depth_to_metres, save_ply, sphere_points, statistical_outliers
from applefit.geometry.config import GeometryConfig
from applefit.geometry.noise import D435_DEPTH_NOISE, DepthNoiseModel
from applefit.geometry.plane import PlaneModel
from applefit.geometry.ransac import BatchModel, RansacResult, ransac, required_trials
from applefit.geometry.sphere import (SphereFit, SphereModel, fit_sphere, refine_sphere, sphere_from_4_points,
                                      taubin_sphere)

__all__ = [
    "D435_DEPTH_NOISE", "BatchModel", "CircleEstimate", "DepthNoiseModel", "GeometryConfig", "PlaneModel", "RansacResult",
    "SphereFit", "SphereModel", "axis_status", "backproject", "depth_to_metres", "enclosing_circle_px",
    "fit_sphere", "lift_to_sphere", "perspective_circle", "ransac", "refine_sphere", "required_trials",
    "save_ply", "sphere_from_4_points", "sphere_points", "statistical_outliers", "stem_axis", "tangent_cone",
    "taubin_sphere", "thesis_circle", "thesis_theta",
]
