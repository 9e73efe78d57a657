"""The per-apple result type (:class:`AppleEstimate`) returned by :func:`applefit.estimate_apples`."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

import numpy as np

from applefit.results.status import AppleStatus, AxisStatus, CaliperAxisSource, Method, SphereStatus

_NAN3 = np.full(3, np.nan)


def _nan3() -> np.ndarray:
    return _NAN3.copy()


@dataclass(slots=True)
class AppleEstimate:
    """One apple's measurement, in the camera optical frame (x right, y down, z forward), metres.

    ``center``/``radius`` are the recommended estimate; the raw estimates of each
    method are kept beside it so users can compare them. Values that could not be
    computed are NaN and ``status`` says why (:mod:`applefit.results.status` lists every value).
    """

    index: int
    status: AppleStatus = AppleStatus.OK
    # Recommended estimate and its 1-sigma radius uncertainty.
    center: np.ndarray = field(default_factory=_nan3)
    radius: float = float("nan")
    radius_sigma: float = float("nan")
    method: Method = Method.NONE
    method_reason: str = ""
    # 3D sphere fit (RANSAC + geometric least squares) on the back-projected mask.
    sphere_center: np.ndarray = field(default_factory=_nan3)
    sphere_radius: float = float("nan")
    sphere_radius_sigma: float = float("nan")
    sphere_rms_m: float = float("nan")
    sphere_status: SphereStatus = SphereStatus.NONE
    # Thesis method: minimum enclosing circle scaled by the median mask depth.
    circle_center: np.ndarray = field(default_factory=_nan3)
    circle_radius: float = float("nan")
    # Perspective-correct circle: silhouette cone tangent to the sphere.
    circle_pc_center: np.ndarray = field(default_factory=_nan3)
    circle_pc_radius: float = float("nan")
    circle_px: tuple[float, float, float] = (float("nan"),) * 3  # u, v, radius in pixels
    # Caliper circle: the silhouette's width across the stem axis (perspective-correct);
    # caliper_axis_source says where that axis came from.
    caliper_center: np.ndarray = field(default_factory=_nan3)
    caliper_radius: float = float("nan")
    caliper_axis_source: CaliperAxisSource = CaliperAxisSource.NONE
    # Mask area / area of its minimum enclosing circle (about 0.9-1.0 for a whole apple; low when occluded).
    mask_fill: float = float("nan")
    # Outline refinement: mean shift of the outline onto the colour edge (pixels, + = the mask was
    # too small), the share of the outline with a clear colour edge, and the share that is the
    # apple's own silhouette (not hidden by something nearer, not the image border).
    outline_shift_px: float = float("nan")
    edge_support: float = float("nan")
    silhouette_share: float = float("nan")
    # The mask's outline sigma the estimate used (pixels): the declared mask_edge_sigma_px, or
    # contradicted_mask_sigma_px where the colour edges refuted a mask declared exact; and the
    # spread of those edges about a mask declared exact (pixels; NaN where not checked or no verdict).
    mask_edge_sigma_px: float = float("nan")
    edge_scatter_px: float = float("nan")
    # sphere_radius - circle_radius, metres.
    disagreement_m: float = float("nan")
    # 3D stem axis (unit vector base -> stem) and the thesis 2D angle.
    axis: np.ndarray | None = None
    axis_status: AxisStatus = AxisStatus.NONE
    theta: float = 0.0
    stem_point: np.ndarray = field(default_factory=_nan3)
    base_point: np.ndarray = field(default_factory=_nan3)
    n_points: int = 0
    inlier_ratio: float = float("nan")
    cap_angle_deg: float = float("nan")
    touches_border: bool = False

    @property
    def diameter(self) -> float:
        """Recommended diameter in metres."""
        return 2.0 * self.radius

    @property
    def ok(self) -> bool:
        return self.status == AppleStatus.OK

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (arrays as lists, NaN kept as float NaN)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (np.ndarray, tuple)):
                value = [float(x) for x in value]
            elif isinstance(value, (np.floating, np.integer)):
                value = value.item()
            elif isinstance(value, StrEnum):
                value = str(value)
            out[f.name] = value
        return out


#: Each method's name and the :class:`AppleEstimate` attribute holding its radius (m), in display order.
RADIUS_ATTRIBUTES: tuple[tuple[str, str], ...] = (
    ("circle", "circle_radius"), ("circle_pc", "circle_pc_radius"), ("caliper", "caliper_radius"),
    ("sphere", "sphere_radius"), ("recommended", "radius"))
