"""Detection quality against synthetic ground truth (no training framework needed).

Recall counts a ground-truth apple as found when a detection's box (or mask) overlaps
its visible mask's box (or the mask) with IoU >= 0.5, each detection used once
(greedy by IoU). Only apples with at least ``min_visible`` of their silhouette visible
count, the set the targets of issue 5 are stated for.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from applefit.detect.decode import Detections, box_iou
from applefit.detect.labels import mask_boxes


def mask_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of boolean masks (N, H, W) and (M, H, W)."""
    a2 = np.asarray(a, bool).reshape(len(a), -1).astype(np.float32)
    b2 = np.asarray(b, bool).reshape(len(b), -1).astype(np.float32)
    inter = a2 @ b2.T
    union = a2.sum(1)[:, None] + b2.sum(1)[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def greedy_match(iou: np.ndarray, threshold: float) -> np.ndarray:
    """For each row (truth) the matched column (detection) or -1: highest IoU pairs first, one-to-one."""
    n, m = iou.shape
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or m == 0:
        return out
    order = np.argsort(-iou, axis=None, kind="stable")
    used_r, used_c = np.zeros(n, bool), np.zeros(m, bool)
    for flat in order:
        r, c = divmod(int(flat), m)
        if iou[r, c] < threshold:
            break
        if not used_r[r] and not used_c[c]:
            out[r] = c
            used_r[r] = used_c[c] = True
    return out


@dataclass(slots=True)
class RecallStats:
    """Counts over frames; ``*_recall`` properties are fractions."""

    n_truth: int = 0
    box_found: int = 0
    mask_found: int = 0
    n_detections: int = 0
    false_positives: int = 0  # detections matching no apple at all (any visibility)
    mask_ious: list[float] = field(default_factory=list)

    @property
    def box_recall(self) -> float:
        return self.box_found / self.n_truth if self.n_truth else float("nan")

    @property
    def mask_recall(self) -> float:
        return self.mask_found / self.n_truth if self.n_truth else float("nan")

    @property
    def precision(self) -> float:
        return 1 - self.false_positives / self.n_detections if self.n_detections else float("nan")

    def add(self, det: Detections, truth_masks: np.ndarray, visible_fraction: np.ndarray, *,
            min_visible: float = 0.3, iou_threshold: float = 0.5) -> None:
        """Add one frame: ``truth_masks`` (N, H, W) visible masks, ``visible_fraction`` (N,)."""
        truth_masks = np.asarray(truth_masks, bool)
        counted = (np.asarray(visible_fraction) >= min_visible) & truth_masks.any(axis=(1, 2))
        tb = mask_boxes(truth_masks)
        biou = box_iou(tb, det.boxes) if len(det) else np.zeros((len(tb), 0))
        bm = greedy_match(biou, iou_threshold)
        self.n_truth += int(counted.sum())
        self.box_found += int((bm[counted] >= 0).sum())
        if det.masks is not None:
            miou = mask_iou(truth_masks, det.masks) if len(det) else np.zeros((len(tb), 0))
            mm = greedy_match(miou, iou_threshold)
            self.mask_found += int((mm[counted] >= 0).sum())
            self.mask_ious += [float(miou[i, mm[i]]) for i in np.nonzero(counted & (mm >= 0))[0]]
        self.n_detections += len(det)
        # A detection is a false positive if it overlaps no apple's box at IoU >= 0.5 (hidden ones included).
        loose = greedy_match(biou.T, iou_threshold) if len(det) else np.zeros(0, np.int64)
        self.false_positives += int((loose < 0).sum())


def evaluate_frames(model: object, frames: Iterable[object], *, min_visible: float = 0.3, conf: float = 0.25,
                    iou: float = 0.7) -> RecallStats:
    """Recall of ``model`` (a :class:`~applefit.detect.YoloModel`) on applefit.synth frames."""
    stats = RecallStats()
    for frame in frames:
        det = model.predict(frame.rgb, channels="rgb", conf=conf, iou=iou)  # type: ignore[attr-defined]
        vis = np.array([a.visible_fraction for a in frame.apples], float)  # type: ignore[attr-defined]
        stats.add(det, frame.masks, vis, min_visible=min_visible)  # type: ignore[attr-defined]
    return stats
