"""Measures: from one RGB-D frame to its apples, masks and keypoints.

A measure has two halves, so ``applefit run`` can detect the next frame while it
measures this one, and one call that runs both:

- ``detect(frame) -> Measurement``: masks, keypoints, scores and boxes (no geometry yet);
- ``estimate(frame, found) -> Measurement``: the geometry of each found apple;
- ``measure(frame)``: both, in that order.

:class:`Pipeline` detects with the YOLO models (:class:`applefit.detect.Detector`), drops
duplicate masks and measures with :func:`applefit.estimate_apples`. :class:`GroundTruthMeasure`
takes the masks and keypoints from a synthetic bag's ground-truth topic instead: a
testing and evaluation mode that measures the geometry alone, with no detection errors.
The demo, the benchmarks, ``applefit run`` and the ROS node all measure through these.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from applefit.bag.groundtruth import TruthApple
from applefit.camera import CameraIntrinsics
from applefit.config import load_section
from applefit.detect import Detector, mask_boxes
from applefit.detect.detector import load_detect_config
from applefit.detect.preprocess import check_image
from applefit.errors import InputError
from applefit.estimate import estimate_apples
from applefit.geometry.cloud import depth_to_metres
from applefit.geometry.config import GeometryConfig
from applefit.pipeline.duplicates import duplicate_masks
from applefit.pipeline.frame import FrameLike, RGBDFrame
from applefit.pipeline.overlaps import split_overlaps
from applefit.pipeline.pieces import join_pieces, piece_groups
from applefit.pipeline.truth import TRUTH_MIN_MASK_PX, TRUTH_MIN_VISIBLE, match_truth
from applefit.results import AppleEstimate


class MeasureMode(StrEnum):
    """Where the masks come from (``applefit run --masks``, the node's ``masks`` parameter)."""

    #: The detection models.
    MODEL = "model"
    #: The ground-truth masks of a synthetic bag (testing and evaluation of the geometry alone).
    GT = "gt"


MODES: tuple[str, ...] = tuple(MeasureMode)


@dataclass(slots=True)
class Measurement:
    """What one frame gave, one entry per apple in the same order everywhere.

    ``apples`` the geometry of each apple (empty until :meth:`Measure.estimate`); ``masks``
    (N, H, W) bool; ``keypoints`` (N, 3, 3) u, v, confidence (rows stem, base_left,
    base_right; confidence 0 = not visible); ``scores`` (N,) detection scores (1 for
    ground truth); ``boxes`` (N, 4) xyxy pixels; ``truth`` per apple the matched
    ground-truth apple of a synthetic frame, or None.
    """

    apples: list[AppleEstimate]
    masks: np.ndarray
    keypoints: np.ndarray
    scores: np.ndarray
    boxes: np.ndarray
    truth: list[TruthApple | None] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.masks)

    def select(self, keep: np.ndarray) -> Measurement:
        """The entries where ``keep`` ((N,) bool), in order; the apples renumbered to their new places."""
        kept = np.flatnonzero(keep)
        apples = [self.apples[int(j)] for j in kept] if len(self.apples) == len(self.masks) else list(self.apples)
        for index, apple in enumerate(apples):
            apple.index = index
        truth = [self.truth[int(j)] for j in kept] if len(self.truth) == len(self.masks) else list(self.truth)
        return Measurement(apples, self.masks[keep], self.keypoints[keep], self.scores[keep], self.boxes[keep], truth)


class Measure(Protocol):
    """From a frame to its measured apples, in two halves (see the module docstring).

    ``detect(frame, min_score=...)`` also returns detections scoring from ``min_score`` up to
    ``score_threshold`` (a tracker uses them to extend its tracks); ``score_threshold`` is the
    score from which a detection counts by itself (0 where every detection does).
    ``estimate(frame, found)`` returns ``found`` with its apples measured, as a new
    Measurement (``found`` itself is left as it is).
    """

    @property
    def score_threshold(self) -> float: ...

    def detect(self, frame: FrameLike, *, min_score: float | None = None) -> Measurement: ...

    def estimate(self, frame: FrameLike, found: Measurement) -> Measurement: ...

    def measure(self, frame: FrameLike) -> Measurement: ...


def _estimate(frame: FrameLike, found: Measurement, config: GeometryConfig, *, channels: str = "rgb") -> Measurement:
    apples: list[AppleEstimate] = []
    if len(found.masks):
        rgb = frame.rgb if channels == "rgb" else frame.rgb[..., ::-1]
        apples = estimate_apples(frame.depth, frame.intrinsics, found.masks, keypoints=found.keypoints,
                                 depth_scale=frame.depth_scale, rgb=rgb, config=config)
    # A new Measurement: the detections given stay as they were (they may be measured again).
    return dataclasses.replace(found, apples=apples)


class Pipeline:
    """RGB-D frame -> apples with the detection models: detection, duplicate removal, geometry.

    Of two masks where the smaller lies mostly (``max_covered``) inside the other, the
    lower-scoring one is dropped as a duplicate detection, so one apple is not measured
    (and tracked) twice, unless the depth shows two objects (:func:`duplicate_masks`). A pixel
    that two kept masks claim goes to one of them (:func:`~applefit.pipeline.overlaps.split_overlaps`).
    Detections whose fitted centers lie within ``join_radius_factor`` times the larger radius of
    each other are pieces of one apple (a leaf across it) and are measured once, on their joined
    mask (:mod:`applefit.pipeline.pieces`; ``detect.join_pieces: false`` or 0 = off).
    Build it with :meth:`from_config`; call :meth:`process` on arrays or :meth:`measure`
    on a frame.
    """

    def __init__(self, detector: Detector, *, geometry: GeometryConfig | None = None,
                 max_covered: float = 0.7, join_radius_factor: float = 1.0) -> None:
        self.detector = detector
        base = geometry if geometry is not None else GeometryConfig()
        # The detector's masks and keypoints have their own errors, not the exact ones' defaults.
        self.geometry = dataclasses.replace(base, mask_edge_sigma_px=float(detector.config.mask_edge_sigma_px),
                                            keypoint_sigma_r=float(detector.config.keypoint_sigma_r))
        self.max_covered = float(max_covered)
        if not join_radius_factor >= 0:
            raise InputError(f"join_radius_factor must be >= 0, got {join_radius_factor}")
        self.join_radius_factor = float(join_radius_factor)

    @classmethod
    def from_config(cls, path: str | Path | None = None, *, threads: int | None = 1,
                    **detect_overrides: Any) -> Pipeline:
        """Pipeline from the ``detect:`` and ``geometry:`` sections of a YAML file (None: the defaults).

        ``threads`` sets onnxruntime's threads per model unless the file sets ``detect.threads``
        (None keeps the file's value, 0 = onnxruntime's default). One thread per model is the
        default because onnxruntime's own (one spinning thread per core) fights the geometry,
        reading and ROS threads for the cores. ``detect_overrides`` replace single ``detect``
        parameters (e.g. ``conf=0.4``). Missing or broken models raise
        :class:`~applefit.errors.ModelError`.
        """
        if threads is not None and load_detect_config(path).threads == 0:
            detect_overrides = {"threads": int(threads), **detect_overrides}
        detector = Detector.from_config(path, **detect_overrides)
        return cls(detector, geometry=load_section(GeometryConfig, "geometry", path))

    @property
    def score_threshold(self) -> float:
        """``detect.conf``: the score from which a detection counts by itself."""
        return float(self.detector.config.conf)

    def detect(self, frame: FrameLike, *, min_score: float | None = None) -> Measurement:
        """Detection (both models), keypoint matching, duplicate removal, overlaps split, truth matching; no geometry.

        ``min_score``: keep detections from this score instead of ``detect.conf`` (lower only).
        """
        conf = None if min_score is None else min(float(min_score), self.score_threshold)
        found = self.detector.detect(frame.rgb, conf=conf)
        depth_m = depth_to_metres(frame.depth, frame.depth_scale) if len(found.masks) > 1 else None
        keep = duplicate_masks(found.masks, found.scores, max_covered=self.max_covered, depth_m=depth_m)
        masks = found.masks[keep]
        if self.detector.config.split_overlaps:
            masks = split_overlaps(masks, found.scores[keep], depth_m=depth_m, image=frame.rgb,
                                   strong=found.scores[keep] >= self.score_threshold)
        truth: list[TruthApple | None] = [None] * len(masks)
        gt = frame.ground_truth
        if gt is not None and len(masks):
            truth = [None if j is None else gt.apples[j] for j in match_truth(masks, gt.masks())]
        return Measurement([], masks, found.keypoints[keep], found.scores[keep], found.boxes[keep], truth)

    def estimate(self, frame: FrameLike, found: Measurement) -> Measurement:
        """The geometry of each detected apple; pieces of one apple joined (``join_radius_factor``)."""
        measured = self._geometry(frame, found)
        if self.detector.config.join_pieces and self.join_radius_factor > 0 and len(measured.apples) > 1:
            measured, _ = join_pieces(frame, measured, piece_groups(measured, factor=self.join_radius_factor),
                                      self._geometry)
        return measured

    def _geometry(self, frame: FrameLike, found: Measurement) -> Measurement:
        return _estimate(frame, found, self.geometry, channels=self.detector.config.channels)

    def measure(self, frame: FrameLike) -> Measurement:
        """Detect and measure the apples of one frame."""
        return self.estimate(frame, self.detect(frame))

    def process(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, *,
                depth_scale: float = 0.001) -> Measurement:
        """Detect and measure the apples of one aligned RGB-D frame given as arrays.

        ``rgb`` (H, W, 3) uint8 in ``detect.channels`` order; ``depth`` (H, W) aligned to it,
        uint16 in units of ``depth_scale`` metres or float metres; ``intrinsics`` of the
        colour camera at (W, H). The same chain as :meth:`measure` (it calls it).
        """
        check_image(rgb, name="rgb")
        depth = np.asarray(depth)
        if depth.shape != rgb.shape[:2]:
            raise InputError(f"depth shape {depth.shape} must match the rgb image {rgb.shape[:2]} (aligned depth)")
        if intrinsics.shape != rgb.shape[:2]:
            raise InputError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, the image is "
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
        return self.measure(RGBDFrame(rgb=rgb, depth=depth, intrinsics=intrinsics, depth_scale=depth_scale))


class GroundTruthMeasure:
    """Measure with the ground-truth visible masks and keypoints of a synthetic bag.

    Apples with fewer than ``min_mask_px`` visible pixels or a visible fraction under
    ``min_visible_fraction`` are left out, as a detector would miss them.
    """

    def __init__(self, *, min_mask_px: int = TRUTH_MIN_MASK_PX, min_visible_fraction: float = TRUTH_MIN_VISIBLE,
                 geometry: GeometryConfig | None = None) -> None:
        self.min_mask_px = int(min_mask_px)
        self.min_visible_fraction = float(min_visible_fraction)
        self.geometry = geometry if geometry is not None else GeometryConfig()

    #: Ground truth has no scores (all 1): every apple counts by itself.
    score_threshold = 0.0

    def detect(self, frame: FrameLike, *, min_score: float | None = None) -> Measurement:
        """The masks, keypoints and truth of the apples to measure (no geometry yet); ``min_score`` is unused."""
        gt = frame.ground_truth
        if gt is None:
            raise InputError("ground-truth masks requested but this frame has no ground truth "
                             "(use a bag written by `applefit synth --bag`, or --masks model)")
        masks = gt.masks()
        visible = np.array([a.visible_fraction for a in gt.apples], dtype=float).reshape(-1)
        keep = (masks.sum(axis=(1, 2)) >= self.min_mask_px) & (visible >= self.min_visible_fraction)
        kept = masks[keep]
        return Measurement([], kept, gt.keypoints()[keep], np.ones(len(kept)), mask_boxes(kept),
                           [a for a, k in zip(gt.apples, keep, strict=True) if k])

    def estimate(self, frame: FrameLike, found: Measurement) -> Measurement:
        """The geometry of each prepared apple."""
        return _estimate(frame, found, self.geometry)

    def measure(self, frame: FrameLike) -> Measurement:
        return self.estimate(frame, self.detect(frame))


def make_measure(mode: str = MeasureMode.MODEL, *, config_path: str | Path | None = None,
                 threads: int | None = 1) -> Measure:
    """The measure of ``applefit run`` and the node: the detection pipeline or a synthetic bag's truth.

    Both read the ``geometry:`` section of ``config_path`` (None: the defaults); ``threads``:
    onnxruntime's threads per model, as :meth:`Pipeline.from_config` takes them.
    """
    if mode == MeasureMode.MODEL:
        return Pipeline.from_config(config_path, threads=threads)
    if mode == MeasureMode.GT:
        return GroundTruthMeasure(geometry=load_section(GeometryConfig, "geometry", config_path))
    raise InputError(f"unknown measure mode {mode!r}; choose one of {MODES}")
