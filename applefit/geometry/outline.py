"""The outline of an apple's mask, refined on the full-resolution images and labelled by what lies beyond it.

A detector's mask is built on a coarse grid and upsampled, so its outline is off by a few
pixels; the colour image has the sharp edge. :func:`refine_outline` samples the image along
each outline normal within ``search_px`` of the mask's edge and moves the point to where the
colour turns from the apple's own to its surroundings' (the midpoint of the step, found to
sub-pixel precision on a Fisher discriminant of the two colour models). Where the image shows
no clear step (similar colours, texture, blur) the point stays where the mask put it and is
counted as unsupported.

Each outline point is also labelled by what lies beyond it: the apple's own silhouette (beyond
it the scene is farther, or there is no depth: the apple ends there) or an occlusion boundary
(something nearer covers the apple: a leaf, a branch, another apple), or the image border.
Only silhouette points bound the apple's true outline; the others bound its visible patch.

All positions are continuous pixel coordinates (u, v) with pixel centres at integers.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from applefit.geometry import linalg
from applefit.geometry.circle2d import CircleModel, as_complex
from applefit.geometry.ransac import ransac

#: 1-sigma of an outline point placed on a clear colour edge, pixels: a mask at least this
#: precise is exact (never refined).
EDGE_SIGMA_PX = 0.5
#: A detector's mask keeps its blobs of at least this share of the largest one's size: smaller ones
#: are mostly islands on a neighbouring apple, larger ones mostly the apple seen through a gap.
DETECTOR_BLOB_SHARE = 0.1
#: The refinement trusts the colour image's verdict on a whole outline (its typical shift, the check
#: of a mask declared exact) only where at least this share of the outline shows a clear edge.
MIN_EDGE_SUPPORT = 0.3
#: :func:`edge_scatter` reads the colour edges' offsets averaged over this many outline points (about a pixel apart).
SCATTER_WINDOW = 5

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]




def _empty2() -> FloatArray:
    return np.zeros((0, 2))


def _empty1() -> FloatArray:
    return np.zeros(0)


def _empty_bool() -> BoolArray:
    return np.zeros(0, dtype=bool)


@dataclass(frozen=True, slots=True)
class EdgeScatter:
    """Where the colour image's edges lie about a mask's outline (:func:`edge_scatter`), pixels along its normals."""

    #: Median offset of the edges from the outline (positive: outside it, the mask too small).
    median_px: float
    #: Robust 1-sigma of the offsets about their median (1.4826 times their median absolute deviation),
    #: each offset averaged over :data:`SCATTER_WINDOW` neighbours along the outline first.
    spread_px: float
    #: Share of the outline where the image shows a clear edge (the offsets' points).
    support: float


@dataclass(slots=True)
class Outline:
    """An apple's outline: boundary points, their normals, the refinement's evidence and labels.

    ``points_px`` (K, 2) lie on the boundary between apple and surroundings (not on pixel
    centres); ``normals`` (K, 2) point outwards; ``shift_px`` (K,) is how far the refinement
    moved each point along its normal from the mask's own boundary (positive = outwards);
    ``supported`` (K,) marks points with a clear colour edge; ``silhouette`` (K,) marks points
    on the apple's own silhouette (not an occlusion boundary, not the image border).
    """

    points_px: FloatArray = field(default_factory=_empty2)
    normals: FloatArray = field(default_factory=_empty2)
    #: Which blob of the mask each point bounds (its closed curves, in order along each; each
    #: blob's points follow one another, in blob order).
    blob: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    shift_px: FloatArray = field(default_factory=_empty1)
    supported: BoolArray = field(default_factory=_empty_bool)
    silhouette: BoolArray = field(default_factory=_empty_bool)
    refined: bool = False
    #: The circle (u, v, r) pixels through the silhouette points, when one was found.
    circle_px: FloatArray | None = None
    #: The mask's outline sigma the refinement used, pixels: the declared one, or the contradicted
    #: one where the colour edges refuted a declared exact mask (``scatter`` then says by how much).
    mask_sigma_px: float = EDGE_SIGMA_PX
    #: The colour edges' scatter about a mask declared exact, where it was checked (None: not checked, or no verdict).
    scatter: EdgeScatter | None = None

    def __len__(self) -> int:
        return len(self.points_px)

    @property
    def edge_support(self) -> float:
        """Share of the outline where the colour image shows a clear edge (0 without colour)."""
        return np.count_nonzero(self.supported) / len(self) if len(self) else 0.0

    @property
    def silhouette_share(self) -> float:
        """Share of the outline that is the apple's own silhouette."""
        return np.count_nonzero(self.silhouette) / len(self) if len(self) else 0.0

    @property
    def mean_shift_px(self) -> float:
        """Mean signed shift of the supported points (positive: the mask was too small)."""
        n = np.count_nonzero(self.supported)
        return float(self.shift_px[self.supported].sum()) / n if n else 0.0

    def silhouette_points(self) -> FloatArray:
        return self.points_px[self.silhouette]

    def to_mask(self, shape: tuple[int, int], *, origin_px: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.bool_]:
        """The pixels whose centres lie inside the outline, in a window of ``shape`` at ``origin_px``."""
        out = np.zeros(shape, np.uint8)
        if not len(self):
            return out.astype(bool)
        frac = 16.0  # cv2.fillPoly's 4 fractional bits
        local = (self.points_px - np.asarray(origin_px, float)) * frac
        polys = [np.round(local[run]).astype(np.int32) for run in blob_runs(self.blob)]
        cv2.fillPoly(out, polys, 1, lineType=cv2.LINE_8, shift=4)
        return out.astype(bool)


def mask_boundary(mask: NDArray[np.bool_], *, smooth_px: float = 1.5,
                  min_blob_share: float = 0.2) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """Boundary points of ``mask``'s outer outline, their outward unit normals ((K, 2) each) and blob index (K,).

    One point per outline pixel of every blob at least ``min_blob_share`` of the largest one's
    size, on the boundary itself: half a pixel
    outwards from the pixel centre, along the normal of the mask smoothed by ``smooth_px``.
    """
    m8 = mask.astype(np.uint8)
    contours, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return _empty2(), _empty2(), np.zeros(0, dtype=np.int64)
    # Every blob of the apple (a branch may cut it in two), not the specks a detector leaves around it.
    areas = [cv2.contourArea(c) + len(c) for c in contours]
    floor = min_blob_share * max(areas)
    keep = [c for c, a in zip(contours, areas, strict=True) if a >= floor]
    contour = np.concatenate([c.reshape(-1, 2) for c in keep]).astype(np.float64)
    blob = np.repeat(np.arange(len(keep)), [len(c) for c in keep])
    blurred = cv2.GaussianBlur(m8.astype(np.float32), (0, 0), smooth_px, borderType=cv2.BORDER_CONSTANT)
    gu = cv2.Sobel(blurred, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_CONSTANT)
    gv = cv2.Sobel(blurred, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_CONSTANT)
    at = contour[:, 1].astype(np.intp) * m8.shape[1] + contour[:, 0].astype(np.intp)
    g = np.empty((len(at), 2))
    g[:, 0], g[:, 1] = gu.take(at), gv.take(at)
    g *= -1.0
    norm = np.abs(as_complex(g))
    ok = norm > 1e-6
    if not ok.all():  # a one-pixel-wide spur: the blurred mask has no slope there
        contour, g, norm, blob = contour[ok], g[ok], norm[ok], blob[ok]
    normals = g / norm[:, None]
    return contour + 0.5 * normals, normals, blob


def _sample(image: NDArray[np.float32], points: FloatArray, normals: FloatArray, offsets: FloatArray, *,
            nearest: bool = False) -> NDArray[np.float32]:
    """Samples of ``image`` (H, W[, C]) at points + offsets * normals: (K, S[, C]); bilinear unless ``nearest``."""
    pu = (points[:, None, 0] + offsets[None, :] * normals[:, None, 0]).astype(np.float32)
    pv = (points[:, None, 1] + offsets[None, :] * normals[:, None, 1]).astype(np.float32)
    sampled = cv2.remap(image, pu, pv, borderMode=cv2.BORDER_REPLICATE,
                        interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)
    return np.asarray(sampled, dtype=np.float32)


def _moments(samples: NDArray[np.uint8]) -> tuple[FloatArray, FloatArray]:
    """Mean (3,) and covariance (3, 3) of (N, 3) colour samples, in units of full scale (0-1)."""
    # Channels as rows, and OpenCV's centred product: cheaper than numpy's products on (N, 3).
    x = np.ascontiguousarray(samples.T, dtype=np.float64)
    n = x.shape[1]
    mean: FloatArray = x.sum(axis=1) / n
    cov = np.asarray(cv2.mulTransposed(x, False, delta=mean[:, None], scale=1.0 / n), dtype=np.float64)
    return mean / 255.0, cov / (255.0 * 255.0)


def fisher_projection(rgb: NDArray[np.uint8], inner: NDArray[np.bool_],
                       outer: NDArray[np.bool_]) -> tuple[NDArray[np.float32], float] | None:
    """Colour image projected on the Fisher discriminant of apple (1) vs surroundings (0), and d'.

    None when either side has too few pixels.
    """
    flat = rgb.reshape(-1, 3)
    # take() along rows: numpy's cheaper way to gather rows than indexing with an index array.
    a, b = flat.take(np.flatnonzero(inner), axis=0), flat.take(np.flatnonzero(outer), axis=0)
    if len(a) < 8 or len(b) < 8:
        return None
    (mu_a, cov_a), (mu_b, cov_b) = _moments(a), _moments(b)
    within = cov_a + cov_b
    regularised = within.copy()
    regularised.flat[::4] += 1e-6 * (within[0, 0] + within[1, 1] + within[2, 2]) + 1e-9  # the diagonal
    w = linalg.solve(regularised, mu_a - mu_b)
    pa, pb = float(mu_a @ w), float(mu_b @ w)
    if pa - pb <= 1e-12:
        return None
    spread = math.sqrt(max(float(w @ within @ w) / 2.0, 1e-18))
    # (rgb / 255) . w, rescaled so that the apple's mean maps to 1 and the surroundings' to 0.
    affine = np.append(w / (255.0 * (pa - pb)), -pb / (pa - pb)).astype(np.float32)[None, :]
    proj = np.asarray(cv2.transform(rgb.astype(np.float32), affine), dtype=np.float32)
    return proj, (pa - pb) / spread


def refine_outline(mask: NDArray[np.bool_], *, rgb: NDArray[np.uint8] | None = None,
                   depth_m: FloatArray | None = None, search_px: float = 4.0, step_px: float = 0.25,
                   min_separation: float = 1.0, min_step: float = 0.5, occlusion_margin_m: float = 0.02,
                   mask_sigma_px: float = 3.0, edge_sigma_px: float = EDGE_SIGMA_PX,
                   exact_max_scatter_px: float = 0.0, contradicted_sigma_px: float = 3.0,
                   border_px: float = 1.0, smooth_points: int = 13, inside_share: float = 0.15,
                   smooth_px: int = 13, image_shape: tuple[int, int] | None = None,
                   origin_px: tuple[float, float] = (0.0, 0.0)) -> Outline:
    """The mask's outline moved onto the colour edge and labelled silhouette / occlusion (see the module).

    ``mask``, ``rgb`` and ``depth_m`` (metres, NaN invalid) are crops of the same window; the
    crop should reach ``search_px`` + 6 pixels beyond the mask. ``origin_px`` is the crop's
    top-left pixel in the image and ``image_shape`` the image's (H, W), so points near the
    image border are labelled. Returned points are in image coordinates.

    A point moves only when the colour profile along its normal steps by at least ``min_step``
    of the apple-to-surroundings contrast within ``search_px``, and the two colour models are
    separated by at least ``min_separation`` (Fisher's d'); otherwise it stays on the mask.
    An approximate mask's outline is then smoothed along it over ``smooth_px`` points (about a
    pixel apart; :func:`smooth_outline`; 0 leaves it as it is).

    With ``exact_max_scatter_px`` > 0, a mask declared exact (``mask_sigma_px`` <= ``edge_sigma_px``)
    whose colour edges scatter about it by more (:func:`edge_scatter`) is refined as an approximate
    mask of ``contradicted_sigma_px``; the returned ``mask_sigma_px`` and ``scatter`` say so.
    """
    approximate = mask_sigma_px > edge_sigma_px
    # Specks around an approximate mask are the detector's noise; an exact mask's pieces are the apple.
    points, normals, blob = mask_boundary(mask, min_blob_share=DETECTOR_BLOB_SHARE if approximate else 0.0)
    edges: tuple[FloatArray, BoolArray] | None = None
    scatter: EdgeScatter | None = None
    if len(points) and rgb is not None and not approximate and exact_max_scatter_px > 0:
        edges = _colour_edges(points, normals, mask, rgb, search_px=search_px, step_px=step_px,
                              min_separation=min_separation, min_step=min_step)
        scatter = None if edges is None else _scatter(*edges, blob)
        if scatter is not None and scatter.spread_px > exact_max_scatter_px:
            approximate, mask_sigma_px = True, contradicted_sigma_px
            if blob[-1] > 0:  # pieces: the specks among them are left out now, as from any approximate mask
                points, normals, blob = mask_boundary(mask, min_blob_share=DETECTOR_BLOB_SHARE)
                edges = None
    out = Outline(points_px=points, normals=normals, blob=blob, shift_px=np.zeros(len(points)),
                  supported=np.zeros(len(points), dtype=bool), silhouette=np.ones(len(points), dtype=bool),
                  mask_sigma_px=mask_sigma_px, scatter=scatter)
    if len(points) == 0:
        return out
    if rgb is not None and approximate:
        # The mask's own outline is a measurement too: refine only a mask less precise than the
        # colour edge, search within three of its sigmas, weight the two by their variances.
        reach = min(search_px, 3.0 * mask_sigma_px + 1.0)
        if edges is None or reach != search_px:
            edges = _colour_edges(out.points_px, out.normals, mask, rgb, search_px=reach, step_px=step_px,
                                  min_separation=min_separation, min_step=min_step)
        if edges is not None:
            weight = mask_sigma_px**2 / (mask_sigma_px**2 + edge_sigma_px**2)
            _refine_on_colour(out, *edges, smooth_points=smooth_points, weight=weight)
    if depth_m is not None:
        _label_by_depth(out, depth_m, margin_m=occlusion_margin_m)
    _label_by_circle(out, inside_share=inside_share)
    ou, ov = origin_px
    out.points_px = out.points_px + np.array([ou, ov])
    if image_shape is not None:
        h, w = image_shape
        u, v = out.points_px[:, 0], out.points_px[:, 1]
        near_border = (u < border_px) | (v < border_px) | (u > w - 1 - border_px) | (v > h - 1 - border_px)
        out.silhouette &= ~near_border
    if approximate and smooth_px > 0:
        # After the labels: they come from the evidence at each point.
        out.points_px = smooth_outline(out.points_px, out.blob, window=smooth_px)
    return out


def _refine_on_colour(out: Outline, edge: FloatArray, supported: BoolArray, *, smooth_points: int,
                      weight: float) -> None:
    """Move ``out``'s points onto their colour edges (:func:`_colour_edges`), weighted against the mask."""
    # Where the image shows no edge, a point takes the typical shift of those where it does (a
    # mask's error is largely common to its whole outline: coarse prototypes, a wide decoder).
    fallback = (_median(edge[supported]) if np.count_nonzero(supported) / len(supported) >= MIN_EDGE_SUPPORT
                else 0.0)
    # The outline is smooth at the scale of a few pixels while each point's edge is noisy, and the
    # sizing reads extremes of the outline, which noise would push outwards: smooth along it.
    raw = np.where(supported, edge, fallback)
    shifts = [_smooth_closed(raw[run], window=smooth_points) for run in blob_runs(out.blob)]
    out.shift_px = weight * np.concatenate(shifts)
    out.supported = supported
    out.points_px = out.points_px + out.shift_px[:, None] * out.normals
    out.refined = True


def _colour_edges(points: FloatArray, normals: FloatArray, mask: NDArray[np.bool_], rgb: NDArray[np.uint8], *,
                  search_px: float, step_px: float, min_separation: float,
                  min_step: float) -> tuple[FloatArray, BoolArray] | None:
    """The colour edge along each outline normal: its offset from the point (px, positive outwards) and
    whether the image shows a clear step there; None when the apple's and the surroundings' colours
    are not separated by ``min_separation`` (Fisher's d')."""
    reach = int(math.ceil(search_px))
    # Distances to the other side (L2, 5x5 mask): thresholds give discs of any radius for the price
    # of two transforms, where dilating by a large disc costs its area.
    m8 = mask.astype(np.uint8)
    depth_in = cv2.distanceTransform(m8, cv2.DIST_L2, 5)
    inner = depth_in > reach
    if np.count_nonzero(inner) < 8:
        inner = depth_in > 1.5  # no background among the 8 neighbours
    gap = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5)
    # The surroundings' colour: a ring beyond the search, so the mask's error does not mix the two.
    outer = (gap > reach + 1) & (gap <= reach + 5)
    fisher = fisher_projection(rgb, inner, outer)
    if fisher is None or fisher[1] < min_separation:
        return None
    proj = fisher[0]
    offsets = np.arange(-search_px - 2.0, search_px + 2.0 + 1e-9, step_px)
    prof = _sample(proj, points, normals, offsets).astype(np.float64)  # (K, S): ~1 inside, ~0 outside
    # The edge: the steepest descent of the profile (the midpoint of a blurred step), within the search.
    window = np.flatnonzero(np.abs(offsets) <= search_px)  # never the first or last sample
    lo, hi = int(window[0]), int(window[-1])
    grad = np.zeros_like(prof)
    grad[:, 1:-1] = (prof[:, :-2] - prof[:, 2:]) / (2.0 * step_px)  # central differences, descending
    j = lo + np.argmax(grad[:, lo:hi + 1], axis=1)
    # Samples by flat index (take): cheaper than indexing grad[rows, j].
    at = np.arange(0, prof.size, prof.shape[1]) + j
    flat_grad = grad.ravel()
    # Parabola through the peak and its neighbours: sub-sample position of the steepest point.
    g0, g1, g2 = flat_grad.take(at - 1), flat_grad.take(at), flat_grad.take(at + 1)
    denom = g0 - 2.0 * g1 + g2
    frac = np.divide(0.5 * (g0 - g2), denom, out=np.zeros(len(prof)), where=np.abs(denom) > 1e-12)
    edge = offsets[j] + np.minimum(np.maximum(frac, -0.5), 0.5) * step_px
    # A clear step: apple-like inside, surroundings-like outside, by min_step of the contrast.
    two = int(round(2.0 / step_px))
    flat_prof = prof.ravel()
    inside = flat_prof.take(at - np.minimum(j, two))  # 2 px inwards, or the first sample
    outside = flat_prof.take(at + np.minimum(len(offsets) - 1 - j, two))
    supported = (inside - outside >= min_step) & (inside > 0.5) & (outside < 0.5)
    return edge, supported


def edge_scatter(mask: NDArray[np.bool_], rgb: NDArray[np.uint8], *, search_px: float = 4.0,
                 step_px: float = 0.25, min_separation: float = 1.0, min_step: float = 0.5) -> EdgeScatter | None:
    """How far the colour edges within ``search_px`` of ``mask``'s outline lie from it (crops of one window).

    The check of a mask declared exact (:func:`refine_outline` runs it with
    ``exact_max_scatter_px``): an exact mask's outline lies on its colour edges, a hand-drawn or a
    detector's outline wanders about them. None where the image cannot tell (the colours are not
    separated, or less than :data:`MIN_EDGE_SUPPORT` of the outline shows a clear edge). Options
    as for :func:`refine_outline`.
    """
    points, normals, blob = mask_boundary(mask, min_blob_share=0.0)
    if len(points) == 0:
        return None
    edges = _colour_edges(points, normals, mask, rgb, search_px=search_px, step_px=step_px,
                          min_separation=min_separation, min_step=min_step)
    return None if edges is None else _scatter(*edges, blob)


def _scatter(edge: FloatArray, supported: BoolArray, blob: NDArray[np.int64]) -> EdgeScatter | None:
    from scipy.ndimage import uniform_filter1d  # imported here: see _savgol_weights

    support = np.count_nonzero(supported) / len(supported)
    if support < MIN_EDGE_SUPPORT:
        return None
    median = _median(edge[supported])
    # An outline's error runs smoothly along it (a hand's stroke, a detector's prototype cells), the
    # edge's own localisation noise does not: the spread is read after a running mean along the outline.
    along = np.where(supported, edge, median)
    for run in blob_runs(blob):
        if run.stop - run.start >= 2 * SCATTER_WINDOW:
            along[run] = uniform_filter1d(along[run], SCATTER_WINDOW, mode="wrap")
    offsets = along[supported]
    centre = _median(offsets)
    return EdgeScatter(median_px=median, spread_px=1.4826 * _median(np.abs(offsets - centre)), support=float(support))


def smooth_outline(points_px: FloatArray, blob: NDArray[np.int64], *, window: int) -> FloatArray:
    """Each closed curve's points smoothed along it: a quadratic fitted over ``window`` neighbours (Savitzky-Golay).

    The sizing reads the outline's extremes (the enclosing cone, the caliper's widths), and an
    approximate mask's outline is bumpy at the scale of the detector's prototype grid (a few
    pixels): the bumps push the extremes outwards even where the outline is right on average.
    A local quadratic keeps an apple's curvature (a circle stays a circle) and its corners
    beyond the window, where an occluder cuts it. A curve of fewer than two windows is left as
    it is; an even ``window`` counts as the next odd one.
    """
    from scipy.ndimage import correlate1d  # imported here: see _savgol_weights

    w = _savgol_weights(2 * (window // 2) + 1)
    out = points_px.copy()
    for run in blob_runs(blob):  # over the mask's blobs: one or a few
        if run.stop - run.start >= 2 * window:
            out[run] = correlate1d(points_px[run], w, axis=0, mode="wrap")
    return out


def blob_runs(blob: NDArray[np.int64]) -> list[slice]:
    """The slice of each blob's points in an outline's ``blob`` index (each blob's points follow one another)."""
    if len(blob) == 0 or blob[0] == blob[-1]:  # one blob (the common case), or none
        return [slice(0, len(blob))] if len(blob) else []
    starts = [0, *(np.flatnonzero(blob[1:] != blob[:-1]) + 1).tolist(), len(blob)]
    return [slice(a, b) for a, b in itertools.pairwise(starts)]


def _median(x: FloatArray) -> float:
    """``np.median`` of a non-empty 1-D array, the same value for one partial sort (np.median's checks cost more)."""
    half = len(x) // 2
    if len(x) % 2:
        return float(np.partition(x, half)[half])
    part = np.partition(x, (half - 1, half))
    return 0.5 * float(part[half - 1] + part[half])


@functools.lru_cache(maxsize=8)
def _savgol_weights(window: int) -> FloatArray:
    """The Savitzky-Golay smoothing weights of a quadratic over ``window`` points (symmetric)."""
    # Imported here: scipy.signal loads scipy.optimize, which `applefit --help` should not wait for.
    from scipy.signal import savgol_coeffs

    weights: FloatArray = savgol_coeffs(window, 2)
    return weights


def _smooth_closed(values: FloatArray, *, window: int) -> FloatArray:
    """Running median then running mean over ``window`` neighbours (the next odd number) of a closed curve's samples."""
    if window < 2 or len(values) < 2 * window:
        return values
    from scipy.ndimage import median_filter, uniform_filter1d  # imported here: see _savgol_weights

    size = 2 * (window // 2) + 1
    smooth: FloatArray = uniform_filter1d(median_filter(values, size=size, mode="wrap"), size, mode="wrap")
    return smooth


def _label_by_circle(out: Outline, *, inside_share: float, min_points: int = 8) -> None:
    """Occlusion boundary where the outline runs well inside the circle of the rest (amodal by geometry).

    A leaf edge with no depth step of its own (the leaf touches the apple, or has no valid
    depth) cuts a chord or a notch into the apple's round silhouette: the circle through the
    silhouette points found so far (RANSAC) tells it from the silhouette, by more than
    ``inside_share`` of the radius (real fruit are not circles; points outside are kept).
    """
    cand = out.silhouette
    if cand.sum() < min_points:
        return
    (_, _), r_enc = cv2.minEnclosingCircle(out.points_px.astype(np.float32))
    model = CircleModel(radius_min=0.5 * r_enc, radius_max=2.0 * r_enc)
    found = ransac(out.points_px[cand], model, residual_threshold=max(1.0, 0.05 * r_enc), max_trials=200,
                   local_steps=0, score_points=128, rng=0)
    if found.params is None:
        return
    center, radius = found.params[:2], float(found.params[2])
    radial = np.abs(as_complex(out.points_px) - complex(center[0], center[1])) - radius
    out.silhouette &= radial >= -max(1.5, inside_share * radius)
    out.circle_px = found.params


def _label_by_depth(out: Outline, depth_m: FloatArray, *, margin_m: float) -> None:
    """Occlusion boundary where the scene just beyond the outline is nearer than the apple just inside."""
    # A contiguous copy: OpenCV replaces the NaNs in place (a crop of a larger image is a strided view).
    d = np.asarray(cv2.patchNaNs(np.array(depth_m, dtype=np.float32, order="C"), 0.0), dtype=np.float32)  # 0 = no depth
    # Nearest-pixel samples: interpolating across a depth edge would invent surfaces in between.
    sampled = _sample(d, out.points_px, out.normals, np.array([-4.0, -3.0, -2.0, 2.0, 3.0, 4.0, 5.0]), nearest=True)
    inside, beyond = sampled[:, :3], sampled[:, 3:]
    # The apple just inside: its farthest valid sample (the surface recedes towards the limb).
    z_in = inside.max(axis=1)
    # The nearest thing just beyond (0 = no depth, which is never an occluder).
    z_out = np.where(beyond > 0, beyond, np.inf).min(axis=1)
    nearer = (z_in > 0) & (z_out < z_in - margin_m)
    out.silhouette &= ~nearer
