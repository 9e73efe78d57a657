"""Per-frame "measure" callables: from one RGB-D frame to apples, masks and keypoints.

``applefit run`` and the ROS node call ``measure(frame) -> Measurement``. The default
is the detection pipeline (bundled YOLO models, :class:`applefit.detect.Pipeline`).
``ground_truth`` mode takes the masks and keypoints from a synthetic bag's ground-truth
topic instead: a testing/evaluation mode that measures the geometry alone, with no
detection errors (and runs before the models exist).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment

from applefit.errors import InputError
from applefit.result import AppleEstimate

MODES = ("model", "gt")


class FrameLike(Protocol):
    rgb: np.ndarray
    depth: np.ndarray
    depth_scale: float
    intrinsics: Any
    ground_truth: Any


@dataclass(slots=True)
class Measurement:
    """What one frame gave: per apple (same order) estimate, mask, keypoints, score and matched truth."""

    apples: list[AppleEstimate]
    masks: np.ndarray                  # (N, H, W) bool
    keypoints: np.ndarray              # (N, 3, 3)
    scores: np.ndarray                 # (N,)
    truth: list[Any] = field(default_factory=list)  # per apple: TruthApple or None

    def __len__(self) -> int:
        return len(self.apples)


#: ``measure(frame) -> Measurement``. The built-in measures also split it in two,
#: ``prepare(frame)`` (detection: masks, keypoints, scores) and ``finish(frame, prepared)``
#: (geometry), so ``applefit run`` can detect the next frame while measuring this one.
Measure = Callable[[FrameLike], Measurement]


def match_truth(masks: np.ndarray, truth_masks: np.ndarray, *, min_iou: float = 0.3) -> list[int | None]:
    """For each mask, the index of the ground-truth mask it overlaps best (Hungarian on IoU), or None."""
    n, m = len(masks), len(truth_masks)
    out: list[int | None] = [None] * n
    if not n or not m:
        return out
    # Every other pixel: IoU to within a few percent at a twentieth of the cost.
    a = np.asarray(masks, bool)[:, ::2, ::2].reshape(n, -1).astype(np.float32)
    b = np.asarray(truth_masks, bool)[:, ::2, ::2].reshape(m, -1).astype(np.float32)
    inter = a @ b.T
    union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    rows, cols = linear_sum_assignment(-iou)
    for i, j in zip(rows, cols):
        if iou[i, j] >= min_iou:
            out[i] = int(j)
    return out


class GroundTruthMeasure:
    """Measure with the ground-truth visible masks and keypoints of a synthetic bag.

    Apples with fewer than ``min_mask_px`` visible pixels or a visible fraction
    under ``min_visible_fraction`` are left out, as a detector would miss them.
    """

    def __init__(self, *, min_mask_px: int = 150, min_visible_fraction: float = 0.25,
                 estimate_options: dict[str, Any] | None = None) -> None:
        self.min_mask_px = int(min_mask_px)
        self.min_visible_fraction = float(min_visible_fraction)
        self.options = dict(estimate_options or {})

    def prepare(self, frame: FrameLike) -> Measurement:
        """The masks, keypoints and truth of the apples to measure (no geometry yet)."""
        gt = frame.ground_truth
        if gt is None:
            raise InputError("ground-truth masks requested but this frame has no ground truth "
                             "(use a bag written by `applefit synth --bag`, or --masks model)")
        masks = gt.masks()
        keep = [i for i, a in enumerate(gt.apples)
                if masks[i].sum() >= self.min_mask_px and a.visible_fraction >= self.min_visible_fraction]
        keypoints = gt.keypoints()[keep] if keep else np.zeros((0, 3, 3))
        return Measurement([], masks[keep], keypoints, np.ones(len(keep)), [gt.apples[i] for i in keep])

    def finish(self, frame: FrameLike, found: Measurement) -> Measurement:
        """The geometry of each prepared apple."""
        found.apples = _estimate(frame, found, self.options)
        return found

    def __call__(self, frame: FrameLike) -> Measurement:
        return self.finish(frame, self.prepare(frame))


def _estimate(frame: FrameLike, found: Measurement, options: dict[str, Any]) -> list[AppleEstimate]:
    from applefit.estimate import estimate_apples

    if not len(found.masks):
        return []
    return list(estimate_apples(frame.depth, frame.intrinsics, found.masks, keypoints=found.keypoints,
                                depth_scale=frame.depth_scale, **options))


def duplicate_masks(masks: np.ndarray, scores: np.ndarray, *, max_covered: float = 0.7) -> np.ndarray:
    """Boolean keep-mask: of two masks where the smaller lies mostly inside the other, keep the higher-scoring.

    Visible masks of different apples never overlap (the nearer one hides the other),
    so a mask that lies mostly inside another is the same apple detected twice.
    """
    n = len(masks)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    flat = np.asarray(masks, bool)[:, ::2, ::2].reshape(n, -1).astype(np.float32)  # subsampled: cheap, ample
    inter = flat @ flat.T
    area = np.maximum(np.diag(inter), 1.0)
    for i in np.argsort(-np.asarray(scores, float)):
        if not keep[i]:
            continue
        covered = inter[i] / np.minimum(area, area[i])  # share of the smaller mask inside the other
        dup = (covered >= max_covered) & keep
        dup[i] = False
        dup &= np.asarray(scores) <= scores[i]
        keep &= ~dup
    return keep


class PipelineMeasure:
    """Measure with the detection pipeline (bundled ONNX models by default).

    Of two masks where the smaller lies mostly (``max_covered``) inside the other, the
    lower-scoring one is dropped as a duplicate detection, so one apple does not get two IDs.
    """

    def __init__(self, config_path: str | Path | None = None, *, max_covered: float = 0.7,
                 threads: int | None = 1) -> None:
        from applefit.config import load_section
        from applefit.detect import Pipeline  # loads the models; ModelError if missing
        from applefit.detect.pipeline import DetectConfig

        # onnxruntime's default (one spinning thread per core) fights the geometry and ROS
        # threads for the cores: on the 2-core project machine under load one thread per model
        # runs the segmentation model in 41-49 ms instead of 97 ms. ``detect.threads`` set in the
        # YAML file wins; ``threads=None`` keeps onnxruntime's default.
        overrides = {}
        if threads is not None and load_section(DetectConfig, "detect", config_path).threads == 0:
            overrides["threads"] = int(threads)
        self.pipeline = Pipeline.from_config(config_path, **overrides)
        self.max_covered = float(max_covered)

    def prepare(self, frame: FrameLike) -> Measurement:
        """Detection (both models), keypoint matching, duplicate removal, truth matching; no geometry."""
        p = self.pipeline
        seg, pose, index = p.detect(frame.rgb)
        masks = np.asarray(seg.masks, dtype=bool)
        n = len(seg)
        kp = p.keypoints_for(n, pose, index) if n else np.zeros((0, 3, 3))
        scores = np.asarray(seg.scores, dtype=float).reshape(-1) if n else np.zeros(0)
        if n > 1:
            keep = duplicate_masks(masks, scores, max_covered=self.max_covered)
            masks, kp, scores = masks[keep], kp[keep], scores[keep]
            n = len(masks)
        truth: list[Any] = [None] * n
        gt = getattr(frame, "ground_truth", None)
        if gt is not None and n:
            idx = match_truth(masks, gt.masks())
            truth = [None if j is None else gt.apples[j] for j in idx]
        return Measurement([], masks.reshape(n, *frame.depth.shape[:2]), kp, scores, truth)

    def finish(self, frame: FrameLike, found: Measurement) -> Measurement:
        """The geometry of each detected apple."""
        found.apples = _estimate(frame, found, self.pipeline.geometry_options)
        return found

    def __call__(self, frame: FrameLike) -> Measurement:
        return self.finish(frame, self.prepare(frame))


def make_measure(mode: str = "model", *, config_path: str | Path | None = None) -> Measure:
    """``"model"``: the detection pipeline; ``"gt"``: ground-truth masks of a synthetic bag."""
    if mode == "model":
        return PipelineMeasure(config_path)
    if mode == "gt":
        return GroundTruthMeasure()
    raise InputError(f"unknown measure mode {mode!r}; choose one of {MODES}")
