"""Detection quality against synthetic ground truth (no training framework needed).

Recall counts a ground-truth apple as found when a detection's box (or mask) overlaps
its visible mask's box (or the mask) with IoU >= 0.5, each detection used once
(greedy by IoU). Only apples with at least ``min_visible`` of their silhouette visible
count, the set the detection targets are stated for.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from applefit.detect.decode import Detections, box_iou, greedy_match, mask_boxes
from applefit.detect.detector import Detector as AppleDetector
from applefit.errors import InputError
from applefit.training.labels import keep_instances, visible_in_image

if TYPE_CHECKING:
    from applefit.synth.frame import Frame


class Detector(Protocol):
    """What the metrics need of a model: :meth:`applefit.detect.YoloModel.predict`."""

    def predict(self, image: np.ndarray, /, *, channels: str = ..., conf: float = ..., iou: float = ...,
                max_det: int = ...) -> Detections: ...


def mask_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of boolean masks (N, H, W) and (M, H, W)."""
    a2 = np.asarray(a, bool).reshape(len(a), -1).astype(np.float32)
    b2 = np.asarray(b, bool).reshape(len(b), -1).astype(np.float32)
    inter = a2 @ b2.T
    union = a2.sum(1)[:, None] + b2.sum(1)[None, :] - inter
    iou: np.ndarray = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    return iou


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
        """Add one frame: ``truth_masks`` (N, H, W) visible masks, ``visible_fraction`` (N,) of each whole apple."""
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


def evaluate_frames(model: Detector | AppleDetector, frames: Iterable[Frame], *, min_visible: float = 0.3,
                    conf: float = 0.25, iou: float = 0.7) -> RecallStats:
    """Recall of ``model`` on applefit.synth frames: a :class:`~applefit.detect.YoloModel` at ``conf`` and
    ``iou``, or a whole :class:`applefit.detect.Detector` (its own thresholds, tiles, verifier)."""
    stats = RecallStats()
    for frame in frames:
        if isinstance(model, AppleDetector):
            found = model.detect(frame.rgb)
            det = Detections(boxes=found.boxes, scores=found.scores, classes=np.zeros(len(found), np.int64),
                             masks=found.masks)
        else:
            det = model.predict(frame.rgb, channels="rgb", conf=conf, iou=iou)
        stats.add(det, frame.masks, whole_visible(frame), min_visible=min_visible)
    return stats


def whole_visible(frame: Frame) -> np.ndarray:
    """(N,) share of each whole apple that is visible, the part outside the image counting as hidden.

    "Apples at least 30 % visible" uses this: an apple cut by the image border with a
    sliver inside is mostly not visible, though none of that sliver is occluded.
    """
    return np.array([a.whole_visible_fraction for a in frame.apples], float)


# ------------------------------------------------------------------------------ COCO-style AP at 0.5

def oks(pred_kpts: np.ndarray, gt_kpts: np.ndarray, gt_area: np.ndarray, *, gt_boxes: np.ndarray | None = None,
        sigma: float | None = None) -> np.ndarray:
    """(P, G) object keypoint similarity; ``gt_kpts`` (G, K, 3) with visibility > 0 for labelled points.

    OKS = mean over labelled keypoints of exp(-d^2 / (2 (2 sigma)^2 (0.53 area))), area = box area
    (ultralytics ``kpt_iou``). The default sigma is ultralytics' for non-COCO skeletons,
    1 / number of keypoints, so the values equal those of its PoseValidator. Ground truth
    without labelled keypoints: with ``gt_boxes`` (G, 4) xyxy, COCO's rule (d = how far each
    predicted keypoint lies outside the box grown by its own size on every side, averaged over
    all keypoints), so a detection of such an apple can be matched to it and ignored, as in
    pycocotools; without boxes, OKS 0 (ultralytics' validator).
    """
    k = gt_kpts.shape[1]
    s = (1.0 / k) if sigma is None else sigma
    scale = (2 * s) ** 2 * (0.53 * gt_area[None, :, None] + 1e-9) * 2
    d2 = ((pred_kpts[:, None, :, :2] - gt_kpts[None, :, :, :2]) ** 2).sum(-1)  # (P, G, K)
    vis = gt_kpts[None, :, :, 2] > 0
    n = vis.sum(-1)
    labelled = (np.exp(-d2 / scale) * vis).sum(-1) / np.maximum(n, 1)
    if gt_boxes is None:
        return np.where(n > 0, labelled, 0.0)
    b = np.asarray(gt_boxes, float)
    wh = b[:, 2:] - b[:, :2]
    lo, hi = (b[:, :2] - wh)[None, :, None, :], (b[:, 2:] + wh)[None, :, None, :]
    p = pred_kpts[:, None, :, :2]
    outside = np.maximum(lo - p, 0) + np.maximum(p - hi, 0)  # (P, G, K, 2)
    unlabelled = np.exp(-(outside**2).sum(-1) / scale).mean(-1)
    similarity: np.ndarray = np.where(n > 0, labelled, unlabelled)
    return similarity


@dataclass(slots=True)
class AP50:
    """Average precision at similarity 0.5, COCO rules: 101-point interpolation, ignored truth.

    Detections matched to an ignored ground truth (unlabelled: too hidden, too small, or, for
    keypoints, without any visible keypoint, as COCO's ``num_keypoints == 0``) count neither way.
    """

    scores: list[float] = field(default_factory=list)
    tp: list[bool] = field(default_factory=list)
    n_gt: int = 0

    def add(self, sim: np.ndarray, scores: np.ndarray, ignore: np.ndarray, *, threshold: float = 0.5,
            prefer_labelled: bool = True) -> None:
        """``sim`` (D, G) similarity of detections to truth, ``scores`` (D,), ``ignore`` (G,) bool.

        ``prefer_labelled`` (COCO's rule) matches a detection to a labelled apple before an ignored
        one; without it the most similar apple wins, which keypoint AP needs: a detection of an apple
        without visible keypoints can be as OKS-similar to a neighbour as to its own apple.
        """
        ignore = np.asarray(ignore, bool)
        self.n_gt += int((~ignore).sum())
        taken = np.zeros(len(ignore), bool)
        for d in np.argsort(-np.asarray(scores), kind="stable"):  # COCO: best detections first
            cand = np.nonzero((sim[d] >= threshold) & ~taken)[0] if sim.shape[1] else np.zeros(0, int)
            if not prefer_labelled and cand.size:
                best = cand[np.argmax(sim[d, cand])]
                taken[best] = True
                if not ignore[best]:
                    self.scores.append(float(scores[d]))
                    self.tp.append(True)
                continue
            real = cand[~ignore[cand]]
            if real.size:
                g = real[np.argmax(sim[d, real])]
                taken[g] = True
                self.scores.append(float(scores[d]))
                self.tp.append(True)
            elif cand.size:
                taken[cand[np.argmax(sim[d, cand])]] = True  # matched an ignored apple: not counted
            else:
                self.scores.append(float(scores[d]))
                self.tp.append(False)

    @property
    def value(self) -> float:
        if self.n_gt == 0:
            return float("nan")
        order = np.argsort(-np.asarray(self.scores), kind="stable")
        tp = np.asarray(self.tp, float)[order]
        ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
        recall = ctp / self.n_gt
        precision = ctp / np.maximum(ctp + cfp, 1e-9)
        precision = np.maximum.accumulate(precision[::-1])[::-1] if precision.size else precision
        grid = np.linspace(0, 1, 101)
        idx = np.searchsorted(recall, grid, side="left")
        return float(np.mean([precision[i] if i < precision.size else 0.0 for i in idx]))


def evaluate_ap(seg_model: Detector, pose_model: Detector, frames: Iterable[Frame], *, min_visible: float = 0.3,
                max_det: int = 100, kpt_conf: float = 0.5) -> dict[str, float]:
    """Box and mask AP50 of ``seg_model``, box and keypoint-OKS AP50 of ``pose_model`` (COCO rules).

    Ground truth = the apples of :class:`~applefit.training.labels.LabelPolicy` (the training
    labels); the others are ignored regions. Keypoint AP ignores apples without a visible keypoint.
    The ``*_ge<N>`` variants also ignore apples less than ``min_visible`` visible (of the whole
    apple, :func:`whole_visible`). Also returns recall and precision at conf 0.25 for apples
    >= ``min_visible`` visible (``box_recall_in_image``: the same with the visible share of the
    part inside the image, so border-cut slivers count as visible), and for pose
    detections matched to an apple (box IoU >= 0.5) how well keypoint confidence >= ``kpt_conf``
    tells visible keypoints from hidden ones, and the pixel error of the visible ones.
    """
    box_ap, mask_ap, pbox_ap, kpt_ap = AP50(), AP50(), AP50(), AP50()
    mask_ap_ge, kpt_ap_ge = AP50(), AP50()
    recall, recall_in_image = RecallStats(), RecallStats()
    kpt_vis: list[np.ndarray] = []   # per frame, rows of matched_keypoints
    n_frames = 0
    for f in frames:
        n_frames += 1
        vis_in_image = np.array([a.visible_fraction for a in f.apples], float)
        vis = whole_visible(f)
        masks = np.asarray(f.masks, bool)
        labelled = keep_instances(masks, vis_in_image) if len(vis) else np.zeros(0, bool)  # the training labels
        gt_boxes = mask_boxes(masks)
        seg = seg_model.predict(f.rgb, conf=0.001, max_det=max_det)
        if seg.masks is None:
            raise InputError("seg_model returned no masks: it is not a segmentation model")
        box_ap.add(box_iou(seg.boxes, gt_boxes) if len(seg) else np.zeros((0, len(vis))), seg.scores, ~labelled)
        seg_miou = mask_iou(seg.masks, masks) if len(seg) else np.zeros((0, len(vis)))
        mask_ap.add(seg_miou, seg.scores, ~labelled)
        mask_ap_ge.add(seg_miou, seg.scores, ~labelled | (vis < min_visible))
        keep = seg.scores > 0.25
        sure = Detections(boxes=seg.boxes[keep], scores=seg.scores[keep], classes=seg.classes[keep],
                          masks=seg.masks[keep])
        recall.add(sure, masks, vis, min_visible=min_visible)
        recall_in_image.add(sure, masks, vis_in_image, min_visible=min_visible)
        pose = pose_model.predict(f.rgb, conf=0.001, max_det=max_det)
        kp = np.asarray(f.keypoints, float).copy()
        h, w = masks.shape[1:] if masks.ndim == 3 else (0, 0)
        kp[..., 2] = visible_in_image(kp, w, h).astype(float)
        area = np.prod(gt_boxes[:, 2:] - gt_boxes[:, :2], axis=1)
        pbox_ap.add(box_iou(pose.boxes, gt_boxes) if len(pose) else np.zeros((0, len(vis))), pose.scores, ~labelled)
        if len(pose) and len(vis):
            if pose.keypoints is None:
                raise InputError("pose_model returned no keypoints: it is not a pose model")
            sim = oks(pose.keypoints, kp, area, gt_boxes=gt_boxes)
            # Apples without a visible keypoint are ignored regions: a detection of one is found by
            # its box (where its hidden keypoints fall says nothing).
            no_kp = kp[..., 2].sum(-1) == 0
            if no_kp.any():
                sim[:, no_kp] = box_iou(pose.boxes, gt_boxes[no_kp])
        else:
            sim = np.zeros((len(pose), len(vis)))
        kpt_ap.add(sim, pose.scores, ~labelled | (kp[..., 2].sum(-1) == 0), prefer_labelled=False)
        kpt_ap_ge.add(sim, pose.scores, ~labelled | (kp[..., 2].sum(-1) == 0) | (vis < min_visible),
                      prefer_labelled=False)
        kpt_vis.append(matched_keypoints(pose, kp, gt_boxes, labelled))
    return {"frames": n_frames, "seg_box_ap50": box_ap.value, "seg_mask_ap50": mask_ap.value,
            "pose_box_ap50": pbox_ap.value, "kpt_oks_ap50": kpt_ap.value, "kpt_instances": kpt_ap.n_gt,
            "apples_labelled": mask_ap.n_gt, f"apples_ge_{int(min_visible * 100)}pct_visible": recall.n_truth,
            "box_recall": recall.box_recall, "mask_recall": recall.mask_recall, "precision": recall.precision,
            "box_recall_in_image": recall_in_image.box_recall,
            "median_mask_iou": float(np.median(recall.mask_ious)) if recall.mask_ious else float("nan"),
            f"seg_mask_ap50_ge{int(min_visible * 100)}": mask_ap_ge.value,
            f"kpt_oks_ap50_ge{int(min_visible * 100)}": kpt_ap_ge.value, **_keypoint_visibility(kpt_vis, kpt_conf)}


def matched_keypoints(pose: Detections, truth_kpts: np.ndarray, truth_boxes: np.ndarray, labelled: np.ndarray, *,
                      min_score: float = 0.25) -> np.ndarray:
    """Keypoints of pose detections (score > ``min_score``) matched to labelled apples by box IoU >= 0.5.

    ``truth_kpts`` (N, K, 3) with visibility > 0 where visible (in the image), ``truth_boxes``
    (N, 4), ``labelled`` (N,) bool. Returns (M * K, 4) rows: keypoint index, truth visible (0/1),
    predicted confidence, pixel error.
    """
    sure = np.nonzero(pose.scores > min_score)[0]
    gi = np.nonzero(labelled)[0]
    k = truth_kpts.shape[1] if truth_kpts.ndim == 3 else 0
    if not len(sure) or not len(gi) or pose.keypoints is None:
        return np.zeros((0, 4))
    m = greedy_match(box_iou(truth_boxes[gi], pose.boxes[sure]), 0.5)
    g, d = gi[m >= 0], sure[m[m >= 0]]
    err = np.linalg.norm(pose.keypoints[d, :, :2] - truth_kpts[g, :, :2], axis=2)
    cols = [np.broadcast_to(np.arange(k), err.shape), truth_kpts[g, :, 2] > 0, pose.keypoints[d, :, 2], err]
    return np.stack(cols, axis=2).reshape(-1, 4).astype(float)


def _keypoint_visibility(rows: list[np.ndarray], kpt_conf: float) -> dict[str, float]:
    """Precision/recall of "confidence >= kpt_conf" as a visibility test, and visible-keypoint error (px)."""
    a = np.concatenate(rows) if rows else np.zeros((0, 4))
    if not len(a):
        return {}
    truth, pred, err = a[:, 1] > 0, a[:, 2] >= kpt_conf, a[:, 3]
    return {"kpt_conf": kpt_conf, "kpt_matched_points": len(a), "kpt_visible_points": int(truth.sum()),
            "kpt_visibility_precision": float((truth & pred).sum() / pred.sum()) if pred.any() else float("nan"),
            "kpt_visibility_recall": float((truth & pred).sum() / max(truth.sum(), 1)),
            "kpt_visible_median_error_px": float(np.median(err[truth])) if truth.any() else float("nan")}
