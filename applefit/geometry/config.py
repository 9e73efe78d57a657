"""Parameters of the geometry (the ``geometry:`` section of config/applefit.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from applefit.errors import ConfigError
from applefit.geometry.noise import DepthNoiseModel

#: How the perspective-correct circle fits the silhouette's cone (``silhouette_fit``;
#: :func:`applefit.geometry.circle.perspective_circle`).
SILHOUETTE_FITS = ("enclosing", "least_squares")


@dataclass(frozen=True, slots=True)
class GeometryConfig:
    """Defaults of :func:`applefit.estimate_apples`; every field can be passed as a keyword option."""

    # Radius prior of an apple (metres): the sphere fit and the recommended estimate never leave it
    # (the thesis circle and the other silhouette estimates are reported as measured).
    radius_min_m: float = 0.020
    radius_max_m: float = 0.060
    # Mask / point count limits below which an apple gets a status instead of a value.
    min_mask_px: int = 20
    min_points: int = 30
    min_circle_points: int = 5
    # An apple whose mask has valid depth on less than this share of its pixels has no depth of its own.
    min_valid_depth_share: float = 0.1
    # Pixels within this distance of the image edge make the mask "touch the border".
    border_margin_px: int = 1
    # Erode the mask this many pixels before back-projecting (drops flying pixels at the edge)
    # when at least min_points survive.
    edge_erode_px: int = 1
    # Depth gate around the median mask depth: radius_max_m + depth_gate_sigma * sigma_z.
    depth_gate_sigma: float = 4.0
    # RANSAC on at most this many random points (it only has to find the consensus); inlier
    # selection and the final least squares on at most max_refine_points.
    max_points: int = 256
    max_refine_points: int = 10000
    ransac_max_trials: int = 1000
    ransac_batch: int = 32
    ransac_stop_probability: float = 0.999
    # Inlier threshold = max(inlier_min_m, inlier_sigma * sigma_z(median depth)).
    inlier_sigma: float = 3.0
    inlier_min_m: float = 0.0015
    refine_iterations: int = 10
    # Least-squares residual: "ray" (along the viewing ray: the maximum-likelihood choice for
    # stereo depth, unbiased on small caps) or "orthogonal" (|p - c| - r).
    residual: str = "ray"
    # Optional open3d statistical outlier removal before the fit (slower; RANSAC is robust anyway).
    statistical_outlier_removal: bool = False
    sor_neighbors: int = 16
    sor_std_ratio: float = 2.5
    # Depth noise model (D435 defaults; see applefit.geometry.noise).
    sigma_disparity_px: float = 0.08
    baseline_m: float = 0.050
    depth_focal_px: float = 424.0
    # Depth noise is spatially correlated: about one independent sample per this many pixels
    # (used only to turn least-squares covariances into honest 1-sigma values).
    noise_correlation_px: float = 50.0
    # 1-sigma error of a mask's boundary in pixels (segmentation + rasterisation).
    mask_edge_sigma_px: float = 0.5
    # A mask declared exact (mask_edge_sigma_px <= 0.5) is checked against the colour image: where
    # its colour edges scatter about its outline by more than this many pixels (robust 1-sigma, on
    # at least 30 % of the outline with a clear edge; applefit.geometry.outline.edge_scatter), it is
    # measured as an approximate mask whose outline sigma is contradicted_mask_sigma_px (a
    # hand-drawn mask, or a detector's, declared exact). 0 = take the declaration as it is.
    exact_mask_max_scatter_px: float = 0.35
    contradicted_mask_sigma_px: float = 3.0
    # Move the mask's outline onto the colour edge of the full-resolution image (when the colour
    # image is given) and label occlusion boundaries by depth (applefit.geometry.outline); search
    # this far along each outline normal.
    refine_outline: bool = True
    refine_search_px: float = 4.0
    # When the refinement finds an approximate (detector's) mask too wide, re-segment it by GrabCut
    # on the colour image within this many pixels of its outline and refine again
    # (applefit.geometry.grabcut; 0 = off, the default: docs/performance.md "Outline refiners compared" says
    # where it helps and what it costs).
    grabcut_band_px: int = 0
    # An approximate (detector's) mask's outline is smoothed along it over this many points
    # (about a pixel apart; odd): its bumps are the prototype grid's, and they widen the
    # extremes the sizing reads (geometry.outline.smooth_outline; 0 = off).
    outline_smooth_px: int = 13
    # Size a partly hidden apple by its own silhouette points only (outline points on an
    # occluder's edge left out; a circle fitted to the silhouette arc).
    occlusion_aware: bool = True
    # Outline an approximate (detector's) mask without the part whose depth lies off the apple's
    # fitted sphere: a neighbour the mask was drawn over (applefit.geometry.leak).
    leak_cut: bool = True
    # The perspective-correct circle's cone: "enclosing" (the smallest cone holding the outline,
    # read off its extremes) or "least_squares" (fitted through every silhouette point: for
    # masks drawn generously, by hand; docs/performance.md "The silhouette's circle" says what each measures).
    silhouette_fit: str = "enclosing"
    # ... and for an approximate (detector's) mask with "enclosing": the cone's radius is this
    # quantile of the silhouette points' distances from their least-squares axis (1 = the
    # enclosing cone itself): a detector's outline bumps out here and there, and the enclosing
    # cone reads its largest bump.
    detector_radius_quantile: float = 0.9
    # The perspective-correct circle widens the cone by this many pixels: outline pixel
    # centers lie inside the true silhouette.
    circle_edge_px: float = 0.0
    # 1-sigma image error of the keypoints as a share of the apple's image radius: 0 for exact
    # keypoints (lifted onto the sphere by ray intersection); a model's keypoints replace it with
    # detect.keypoint_sigma_r (applefit.geometry.axis.lift_noisy).
    keypoint_sigma_r: float = 0.0
    # Distance of the stem keypoint from the apple's centre, as a share of its radius: the stalk
    # is attached at the bottom of the stem cavity, 0.72 R from the centre on the YCB 013 scan of a
    # real apple (Calli et al. 2015; ycb_013_apple). 1.0 is a sphere's (a surface point). The stem
    # keypoint is lifted onto that sphere (applefit.geometry.axis.stem_axis).
    stem_radius_share: float = 0.72
    # Without visible keypoints, take the stem axis as image-up for the caliper circle (apples
    # hang stem-up; the thesis's theta is measured from that vertical too).
    assume_stem_up: bool = True
    # The caliper circle widens the half-width by this many pixels (the extreme pixel center
    # along one direction lies inside the silhouette).
    caliper_edge_px: float = 0.33
    # Use the caliper only on masks filling at least this much of their enclosing circle.
    caliper_min_fill: float = 0.5
    # ... and only when it is at least this fraction narrower than the circle (else the fruit is round
    # and the circle, using every direction, is the more precise).
    caliper_min_gain: float = 0.03
    # Up to this fraction narrower, the caliper is the silhouette estimate. Seen from the side, a fruit
    # L times as long as wide has a circle 1 - 1/L wider than its caliper: 0.15 lets an apple 1.18x
    # as long as wide through. Beyond it one of the two read a wrong outline (a wrong axis, a band
    # between occluders, a mask cut by a detection box tighter than the apple, a mask leaking onto a
    # neighbour): the one nearer the sphere fit's radius is kept where the sphere can tell them apart
    # (its 1-sigma under half their difference), else the circle.
    caliper_max_gain: float = 0.15
    # Drop the sphere from the recommendation when it disagrees with the silhouette by more than this.
    max_disagreement_sigma: float = 3.0
    # Shape term of the expected radius error, as a fraction of the radius: fruit are not
    # spheres. Measured on the synthetic mix (spheres, ellipsoids, YCB scan) with
    # `applefit bench accuracy`: the silhouette (caliper) and the sphere fit.
    shape_sigma_silhouette: float = 0.035
    shape_sigma_sphere: float = 0.09
    # Random seed of the RANSAC sampling (results are deterministic).
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.radius_min_m < self.radius_max_m:
            raise ConfigError(f"geometry radius prior needs 0 < radius_min_m < radius_max_m, "
                              f"got {self.radius_min_m}, {self.radius_max_m}")
        for name in ("min_points", "max_points", "max_refine_points", "ransac_max_trials", "ransac_batch"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"geometry {name} must be >= 1, got {getattr(self, name)}")
        if self.min_points < 4:
            raise ConfigError(f"geometry min_points must be >= 4 (a sphere has 4 parameters), got {self.min_points}")
        if not 0 < self.ransac_stop_probability < 1:
            raise ConfigError(f"geometry ransac_stop_probability must be in (0, 1), got {self.ransac_stop_probability}")
        for name in ("inlier_sigma", "inlier_min_m", "sigma_disparity_px", "baseline_m", "depth_focal_px",
                     "noise_correlation_px", "depth_gate_sigma"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"geometry {name} must be > 0, got {getattr(self, name)}")
        if self.residual not in ("ray", "orthogonal"):
            raise ConfigError(f"geometry residual must be 'ray' or 'orthogonal', got {self.residual!r}")
        if self.keypoint_sigma_r < 0:
            raise ConfigError(f"geometry keypoint_sigma_r must be >= 0, got {self.keypoint_sigma_r}")
        if not 0 < self.stem_radius_share <= 1.5:
            raise ConfigError(f"geometry stem_radius_share must be in (0, 1.5], got {self.stem_radius_share}")
        if self.edge_erode_px < 0 or self.border_margin_px < 0 or self.mask_edge_sigma_px < 0:
            raise ConfigError("geometry edge_erode_px, border_margin_px and mask_edge_sigma_px must be >= 0")
        if self.exact_mask_max_scatter_px < 0:
            raise ConfigError(f"geometry exact_mask_max_scatter_px must be >= 0 (0 = off), "
                              f"got {self.exact_mask_max_scatter_px}")
        if not self.contradicted_mask_sigma_px > 0.5:
            raise ConfigError(f"geometry contradicted_mask_sigma_px must be > 0.5 (an exact mask's), "
                              f"got {self.contradicted_mask_sigma_px}")
        if not 0 <= self.caliper_min_gain <= self.caliper_max_gain:
            raise ConfigError(f"geometry caliper gains need 0 <= caliper_min_gain <= caliper_max_gain, "
                              f"got {self.caliper_min_gain}, {self.caliper_max_gain}")
        if not 0.5 <= self.detector_radius_quantile <= 1.0:
            raise ConfigError(f"geometry detector_radius_quantile must be in [0.5, 1], "
                              f"got {self.detector_radius_quantile}")
        if self.silhouette_fit not in SILHOUETTE_FITS:
            raise ConfigError(f"geometry silhouette_fit must be one of {SILHOUETTE_FITS}, got {self.silhouette_fit!r}")
        if self.grabcut_band_px < 0:
            raise ConfigError(f"geometry grabcut_band_px must be >= 0 (0 = off), got {self.grabcut_band_px}")
        if self.outline_smooth_px != 0 and (self.outline_smooth_px < 5 or self.outline_smooth_px % 2 != 1):
            raise ConfigError(f"geometry outline_smooth_px must be 0 (off) or an odd number >= 5, "
                              f"got {self.outline_smooth_px}")

    @property
    def noise(self) -> DepthNoiseModel:
        """The depth noise model these parameters describe."""
        return DepthNoiseModel(sigma_disparity_px=self.sigma_disparity_px, baseline_m=self.baseline_m,
                               focal_px=self.depth_focal_px)
