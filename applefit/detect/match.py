"""Match pose detections (box + keypoints) to segmentation masks, one-to-one.

The two models run independently, so their detections must be paired. A pair scores
its box IoU times a keypoint term: the share of confident keypoints that fall on the
mask (within ``near_px``: the stem often sits just outside the silhouette). The pairing
that maximises the total score is solved as an assignment problem
(``scipy.optimize.linear_sum_assignment``); pairs below ``min_iou`` stay unmatched, and
so does a pair whose confident keypoints all miss the mask.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from applefit.detect.decode import box_iou
from applefit.errors import InputError


def keypoints_on_masks(keypoints: np.ndarray, masks: np.ndarray, pairs: np.ndarray, *, kpt_conf: float,
                       near_px: int) -> np.ndarray:
    """For each (pose i, mask j) pair: share of confident keypoints of i within ``near_px`` of mask j.

    NaN where pose i has no confident keypoint.
    """
    n_pairs = len(pairs)
    out = np.full(n_pairs, np.nan)
    if n_pairs == 0:
        return out
    h, w = masks.shape[1:]
    kp = keypoints[pairs[:, 0]]  # (P, K, 3)
    conf_ok = kp[..., 2] >= kpt_conf
    u = np.clip(np.round(kp[..., 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.round(kp[..., 1]).astype(np.int64), 0, h - 1)
    hit = np.zeros(conf_ok.shape, dtype=bool)
    # Check a (2r+1)^2 window around each keypoint on its paired mask; offsets are vectorised.
    offs = np.arange(-near_px, near_px + 1)
    for dy in offs:
        vv = np.clip(v + dy, 0, h - 1)
        for dx in offs:
            uu = np.clip(u + dx, 0, w - 1)
            hit |= masks[pairs[:, 1][:, None], vv, uu]
    n_conf = conf_ok.sum(axis=1)
    has = n_conf > 0
    out[has] = (hit & conf_ok).sum(axis=1)[has] / n_conf[has]
    return out


def match_pose_to_masks(mask_boxes: np.ndarray, masks: np.ndarray, pose_boxes: np.ndarray,
                        pose_keypoints: np.ndarray, *, min_iou: float = 0.3, kpt_conf: float = 0.5,
                        near_px: int = 3) -> np.ndarray:
    """Index of the pose detection matched to each mask, or -1: an (N_masks,) int array.

    ``mask_boxes`` (N, 4) and ``pose_boxes`` (M, 4) are xyxy pixels, ``masks`` (N, H, W)
    bool, ``pose_keypoints`` (M, K, 3) u, v, confidence.
    """
    mask_boxes = np.asarray(mask_boxes, float).reshape(-1, 4)
    pose_boxes = np.asarray(pose_boxes, float).reshape(-1, 4)
    masks = np.asarray(masks, dtype=bool)
    kps = np.asarray(pose_keypoints, float)
    n, m = len(mask_boxes), len(pose_boxes)
    if masks.shape[0] != n:
        raise InputError(f"{masks.shape[0]} masks but {n} mask boxes")
    if kps.ndim != 3 or kps.shape[0] != m or kps.shape[2] != 3:
        raise InputError(f"pose_keypoints must be ({m}, K, 3), got {kps.shape}")
    result = np.full(n, -1, dtype=np.int64)
    if n == 0 or m == 0:
        return result
    iou = box_iou(pose_boxes, mask_boxes)  # (M, N)
    pairs = np.argwhere(iou >= min_iou)
    score = np.zeros((m, n))
    if len(pairs):
        frac = keypoints_on_masks(kps, masks, pairs, kpt_conf=kpt_conf, near_px=near_px)
        # No confident keypoint: the box alone decides (weight 0.5); otherwise the keypoints must agree.
        factor = np.where(np.isnan(frac), 0.5, frac)
        score[pairs[:, 0], pairs[:, 1]] = iou[pairs[:, 0], pairs[:, 1]] * factor
    rows, cols = linear_sum_assignment(score, maximize=True)
    ok = score[rows, cols] > 0
    result[cols[ok]] = rows[ok]
    return result
