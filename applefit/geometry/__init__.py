"""Geometry: back-projection, robust sphere fit, circle methods, caliper width, stem axis.

Per apple (:func:`applefit.estimate_apples` drives it, parameters in :class:`GeometryConfig`):

1. Thesis circle (:func:`thesis_circle`): OpenCV minimum enclosing circle of the mask,
   Z = median valid mask depth, X = (u - cx) Z / fx, Y = (v - cy) Z / fy, radius = rad_px Z / fx.
2. Points: the mask (eroded by one pixel, flying pixels sit on its edge) back-projected with
   its valid depth, gated around the median depth (background through gaps).
3. Sphere (:func:`fit_sphere`): generic RANSAC (:func:`ransac`, vectorised over hypotheses,
   MSAC scoring, adaptive trial count; :class:`SphereModel`, :class:`PlaneModel`) with a radius
   prior and a threshold following the depth noise at that range (:class:`DepthNoiseModel`);
   Taubin's algebraic fit on the consensus seeds Levenberg-Marquardt least squares whose
   residuals run along the viewing rays (stereo depth errors do; orthogonal distances shrink
   small caps); the radius prior holds after refinement too (refit at the bound).
   A detector's mask drawn over a neighbour too: the part whose points lie well off the fitted
   sphere (:func:`beyond_sphere`) is left out of the outline the circles read.
4. Perspective-correct circle (:func:`perspective_circle`): the silhouette is the cone tangent
   to the sphere; its half-angle is measured in a virtual camera looking along the cone axis and
   the center distance is solved so that the sphere's front surface meets the measured depths.
5. Caliper circle (:func:`caliper_circle`): the silhouette's width across the stem axis (from
   keypoints, else image-up), what a caliper reads on a fruit that is not a sphere.
6. Stem axis (:func:`stem_axis`): keypoints lifted to the fitted sphere by ray intersection, or a
   model's noisy keypoints by their posterior over the visible surface (:func:`lift_noisy`);
   thesis theta (:func:`thesis_theta`) and its visibility cases.
7. Uncertainty (:mod:`~applefit.geometry.uncertainty`): the expected 1-sigma radius error of the
   silhouette and sphere estimates, which weights the recommended estimate; the physical limit
   of the radius precision for a depth camera's noise (:func:`radius_crb_m`, Cramer-Rao bound,
   :mod:`~applefit.geometry.bounds`).

Helpers used by these steps (outline extraction, Taubin's fit, trial counts, ...) stay in
their modules.
"""

from applefit.geometry.axis import lift_noisy, lift_to_sphere, stem_axis, thesis_theta
from applefit.geometry.bounds import radius_crb_m
from applefit.geometry.circle import CircleEstimate, caliper_circle, perspective_circle, thesis_circle
from applefit.geometry.cloud import backproject, depth_to_metres, save_ply, statistical_outliers
from applefit.geometry.config import GeometryConfig
from applefit.geometry.grabcut import grabcut_mask
from applefit.geometry.leak import beyond_sphere
from applefit.geometry.noise import D435_DEPTH_NOISE, DepthNoiseModel
from applefit.geometry.plane import PlaneModel
from applefit.geometry.ransac import BatchModel, RansacResult, ransac
from applefit.geometry.sphere import SphereFit, SphereModel, fit_sphere

__all__ = [
    "D435_DEPTH_NOISE",
    "BatchModel",
    "CircleEstimate",
    "DepthNoiseModel",
    "GeometryConfig",
    "PlaneModel",
    "RansacResult",
    "SphereFit",
    "SphereModel",
    "backproject",
    "beyond_sphere",
    "caliper_circle",
    "depth_to_metres",
    "fit_sphere",
    "grabcut_mask",
    "lift_noisy",
    "lift_to_sphere",
    "perspective_circle",
    "radius_crb_m",
    "ransac",
    "save_ply",
    "statistical_outliers",
    "stem_axis",
    "thesis_circle",
    "thesis_theta",
]
