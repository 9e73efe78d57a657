"""Decoding of ultralytics YOLO detect/segment/pose outputs in numpy: thresholds, NMS, masks, keypoints.

Output layout of an ultralytics ONNX export (YOLOv8 and YOLO11 heads; checked against
ultralytics 8.4 ``nn/modules/head.py``): ``output0`` is (1, 4 + nc + extra, A) with one
column per anchor: box centre x, y, width, height in input pixels, ``nc`` class scores
(already sigmoid), then ``extra`` values: 32 mask coefficients (segment) or K*3 keypoint
values u, v (input pixels), visibility (already sigmoid) (pose). Segment models have a
second output, the prototypes (1, 32, H/4, W/4). End-to-end exports (YOLO26, ``nms=True``)
give (1, max_det, 6 + extra) rows x1, y1, x2, y2, score, class, extra.

The post-processing mirrors ultralytics' predictors (``utils/nms.py``, ``utils/ops.py``):
best class per anchor, score > conf, class-offset greedy NMS (IoU > iou suppresses),
``max_det`` kept; masks = (coefficients @ prototypes) upsampled bilinearly to the input
size, > 0 (sigmoid > 0.5), cropped to the box, then the letterbox content is resized to
the image and thresholded at 0.5 (ultralytics' default, non-"retina" path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from applefit.detect.preprocess import Letterbox
from applefit.errors import InputError

#: ultralytics offsets boxes by class * MAX_WH so that NMS never suppresses across classes.
MAX_WH = 7680
#: Candidates kept before NMS (ultralytics ``max_nms``).
MAX_NMS = 30000


def _empty_f(*shape: int) -> np.ndarray:
    return np.zeros(shape, dtype=np.float32)


@dataclass(slots=True)
class Detections:
    """Detections of one image, in original image pixels.

    ``boxes`` (N, 4) xyxy; ``scores`` (N,); ``classes`` (N,) int; ``masks`` (N, H, W) bool
    (segment models, else None); ``keypoints`` (N, K, 3) u, v, confidence (pose models,
    else None). Sorted by score, highest first.
    """

    boxes: np.ndarray = field(default_factory=lambda: _empty_f(0, 4))
    scores: np.ndarray = field(default_factory=lambda: _empty_f(0))
    classes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    masks: np.ndarray | None = None
    keypoints: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


def xywh_to_xyxy(b: np.ndarray) -> np.ndarray:
    half = b[:, 2:4] / 2
    return np.concatenate([b[:, :2] - half, b[:, :2] + half], axis=1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of xyxy boxes."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    iou: NDArray[np.float64] = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)  # 0 if both empty
    return iou


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS as torchvision.ops.nms: indices kept, by decreasing score; IoU > threshold suppresses."""
    order = np.argsort(-scores, kind="stable")
    boxes = boxes[order].astype(np.float32)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    alive = np.ones(len(order), dtype=bool)
    keep = []
    for i in range(len(order)):  # loop over kept boxes only; each step is vectorised over the rest
        if not alive[i]:
            continue
        keep.append(i)
        rest = np.nonzero(alive[i + 1 :])[0] + i + 1
        if rest.size == 0:
            break
        lt = np.maximum(boxes[i, :2], boxes[rest, :2])
        rb = np.minimum(boxes[i, 2:], boxes[rest, 2:])
        inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
        iou = inter / (area[i] + area[rest] - inter)
        alive[rest[iou > iou_threshold]] = False
    return order[np.asarray(keep, dtype=np.int64)]


def greedy_match(iou: np.ndarray, threshold: float) -> np.ndarray:
    """For each row the matched column or -1: highest IoU pairs first, one-to-one, IoU >= ``threshold``."""
    n, m = iou.shape
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or m == 0:
        return out
    order = np.argsort(-iou, axis=None, kind="stable")
    used_r, used_c = np.zeros(n, bool), np.zeros(m, bool)
    for flat in order:  # loop over pairs of detections, a few hundred at most
        r, c = divmod(int(flat), m)
        if iou[r, c] < threshold:
            break
        if not used_r[r] and not used_c[c]:
            out[r] = c
            used_r[r] = used_c[c] = True
    return out


def select(pred: np.ndarray, *, nc: int, conf: float, iou: float, max_det: int,
           end2end: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Threshold + NMS on one image's raw output; returns input-pixel xyxy boxes, scores, classes, extra."""
    if end2end:  # (max_det, 6 + extra): already xyxy and NMS-free
        rows = pred[pred[:, 4] > conf][:max_det]
        return rows[:, :4], rows[:, 4], rows[:, 5].astype(np.int64), rows[:, 6:]
    p = pred.T  # (A, 4 + nc + extra)
    cls_scores = p[:, 4 : 4 + nc]
    best = cls_scores.argmax(axis=1)
    score = cls_scores[np.arange(len(p)), best]
    cand = np.nonzero(score > conf)[0]
    if cand.size > MAX_NMS:
        cand = cand[np.argsort(-score[cand], kind="stable")[:MAX_NMS]]
    boxes = xywh_to_xyxy(p[cand, :4])
    score, best, extra = score[cand], best[cand], p[cand, 4 + nc :]
    if cand.size == 0:
        return boxes, score, best, extra
    keep = nms(boxes + (best[:, None] * MAX_WH).astype(np.float32), score, iou)[:max_det]
    return boxes[keep], score[keep], best[keep], extra[keep]


@dataclass(frozen=True, slots=True)
class _Linear1D:
    """Bilinear resampling weights along one axis, torch ``interpolate(align_corners=False)`` semantics.

    Output index o samples input coordinate (o + offset + 0.5) * in / out - 0.5 (clamped to >= 0)
    between input indices i0 and i1 = min(i0 + 1, n_in - 1) with weights w0, w1.
    """

    i0: np.ndarray
    i1: np.ndarray
    w0: np.ndarray
    w1: np.ndarray

    @classmethod
    def make(cls, n_out: int, n_in: int, *, out_offset: int = 0, in_offset: int = 0) -> _Linear1D:
        o = np.arange(n_out, dtype=np.float64)
        src = np.maximum((o + 0.5) * (n_in / n_out) - 0.5, 0.0)
        i0 = np.floor(src).astype(np.int64)
        w1 = src - i0
        i1 = np.minimum(i0 + 1, n_in - 1)
        i0 = np.minimum(i0, n_in - 1)
        return cls(i0 + in_offset, i1 + in_offset, 1.0 - w1, w1)

    def matrix(self, rows: slice, lo: int, hi: int) -> np.ndarray:
        """Dense (len(rows), hi - lo) weights of outputs ``rows`` on inputs [lo, hi); others dropped."""
        i0, i1, w0, w1 = self.i0[rows], self.i1[rows], self.w0[rows], self.w1[rows]
        m = np.zeros((len(i0), hi - lo))
        r = np.arange(len(i0))
        ok0 = (i0 >= lo) & (i0 < hi)
        ok1 = (i1 >= lo) & (i1 < hi)
        np.add.at(m, (r[ok0], i0[ok0] - lo), w0[ok0])
        np.add.at(m, (r[ok1], i1[ok1] - lo), w1[ok1])
        return m


def _box_range(lo: float, hi: float, n: int) -> tuple[int, int]:
    """Pixel indices i with lo <= i < hi, clipped to [0, n): the crop of ultralytics ``crop_mask``."""
    a = min(max(int(np.ceil(lo)), 0), n)
    b = min(max(int(np.ceil(hi)), 0), n)
    return a, max(a, b)


def decode_masks(protos: np.ndarray, coeffs: np.ndarray, boxes_in: np.ndarray, lb: Letterbox, *,
                 native: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(N, h, w) bool masks in original pixels and an (N,) "mask not empty at input size" flag.

    Same result as ultralytics' default path: logits = coefficients @ prototypes, bilinearly
    upsampled to the input size, > 0 (sigmoid > 0.5), cropped to the box; then the letterbox
    content is bilinearly resized to the image and thresholded at 0.5 (``scale_masks``).
    Computed per detection on its box only, with exact separable bilinear weights, so the
    cost grows with the apples' area instead of N full frames.

    ``native``: the logits are resampled straight to the original pixels and thresholded
    once, as ultralytics' ``retina_masks=True`` does, instead of being made binary at the
    network's input size first. The outline then follows the prototypes' smooth logit field
    at the image's own resolution, with no staircase of input pixels scaled up on it.
    """
    if native:
        return _decode_masks_native(protos, coeffs, lb.boxes_to_orig(boxes_in), lb)
    n = coeffs.shape[0]
    h, w = lb.orig_shape
    out = np.zeros((n, h, w), dtype=bool)
    nonempty = np.zeros(n, dtype=bool)
    if n == 0:
        return out, nonempty
    c, mh, mw = protos.shape
    ih, iw = lb.input_shape
    nh, nw = lb.resized_shape
    # Step 1 (prototypes -> input) and step 2 (input content -> image) weights, once per frame.
    up_y, up_x = _Linear1D.make(ih, mh), _Linear1D.make(iw, mw)
    dn_y = _Linear1D.make(h, nh, in_offset=lb.top)
    dn_x = _Linear1D.make(w, nw, in_offset=lb.left)
    for k in range(n):  # loop over detections; each step is a few small matrix products
        r0, r1 = _box_range(boxes_in[k, 1], boxes_in[k, 3], ih)
        c0, c1 = _box_range(boxes_in[k, 0], boxes_in[k, 2], iw)
        if r1 <= r0 or c1 <= c0:
            continue
        pr0, pr1 = int(up_y.i0[r0]), int(up_y.i1[r1 - 1]) + 1
        pc0, pc1 = int(up_x.i0[c0]), int(up_x.i1[c1 - 1]) + 1
        logits = coeffs[k].astype(np.float32) @ protos[:, pr0:pr1, pc0:pc1].reshape(c, -1).astype(np.float32)
        logits = logits.reshape(pr1 - pr0, pc1 - pc0).astype(np.float64)
        box = (up_y.matrix(slice(r0, r1), pr0, pr1) @ logits @ up_x.matrix(slice(c0, c1), pc0, pc1).T) > 0.0
        if not box.any():
            continue
        nonempty[k] = True
        # Image rows/columns whose bilinear footprint touches the box (indices are monotonic).
        ys = np.nonzero(((dn_y.i0 >= r0) & (dn_y.i0 < r1)) | ((dn_y.i1 >= r0) & (dn_y.i1 < r1)))[0]
        xs = np.nonzero(((dn_x.i0 >= c0) & (dn_x.i0 < c1)) | ((dn_x.i1 >= c0) & (dn_x.i1 < c1)))[0]
        if ys.size == 0 or xs.size == 0:
            continue
        sy, sx = slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1)
        val = dn_y.matrix(sy, r0, r1) @ box.astype(np.float64) @ dn_x.matrix(sx, c0, c1).T
        out[k, sy, sx] = val > 0.5
    return out, nonempty


def _decode_masks_native(protos: np.ndarray, coeffs: np.ndarray, boxes: np.ndarray, lb: Letterbox
                         ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`decode_masks` with ``native``: ``boxes`` (N, 4) in original pixels.

    As ultralytics' ``process_mask_native``: the prototypes' logits are upsampled by the
    smallest factor (1, 2 or 4) at which the letterbox padding falls on whole cells, the
    content is cropped out there and resized to the image, > 0, cropped to the box.
    """
    n = coeffs.shape[0]
    h, w = lb.orig_shape
    out = np.zeros((n, h, w), dtype=bool)
    if n == 0:
        return out, np.zeros(0, dtype=bool)
    c, mh, mw = protos.shape
    gain = min(4 * mh / h, 4 * mw / w)  # the prototypes' stride is 4 input pixels
    pad = (4 * mh - max(round(h * gain), 1)) | (4 * mw - max(round(w * gain), 1))
    f = 4 // math.gcd(4, pad | pad // 2)
    uh, uw = f * mh, f * mw
    g = min(uh / h, uw / w)
    ch, cw = max(round(h * g), 1), max(round(w * g), 1)
    up_y, up_x = _Linear1D.make(uh, mh), _Linear1D.make(uw, mw)
    rs_y = _Linear1D.make(h, ch, in_offset=round((uh - ch) / 2 - 0.1))
    rs_x = _Linear1D.make(w, cw, in_offset=round((uw - cw) / 2 - 0.1))

    def weights(rs: _Linear1D, up: _Linear1D, lo: int, hi: int) -> tuple[np.ndarray, int]:
        """(hi - lo, cells) weights of image pixels [lo, hi) on the prototype cells from the returned first one."""
        u0, u1 = int(rs.i0[lo]), int(rs.i1[hi - 1]) + 1
        p0, p1 = int(up.i0[u0]), int(up.i1[u1 - 1]) + 1
        return rs.matrix(slice(lo, hi), u0, u1) @ up.matrix(slice(u0, u1), p0, p1), p0

    for k in range(n):  # loop over detections; each step is a few small matrix products
        r0, r1 = _box_range(boxes[k, 1], boxes[k, 3], h)
        c0, c1 = _box_range(boxes[k, 0], boxes[k, 2], w)
        if r1 <= r0 or c1 <= c0:
            continue
        wy, py = weights(rs_y, up_y, r0, r1)
        wx, px = weights(rs_x, up_x, c0, c1)
        cells = protos[:, py:py + wy.shape[1], px:px + wx.shape[1]]
        logits = (coeffs[k].astype(np.float32) @ cells.reshape(c, -1).astype(np.float32)).reshape(cells.shape[1:])
        out[k, r0:r1, c0:c1] = (wy @ logits.astype(np.float64) @ wx.T) > 0.0
    nonempty = np.asarray(out.reshape(n, -1).any(axis=1), dtype=bool)
    return out, nonempty


def decode_segment(outputs: list[np.ndarray], lb: Letterbox, *, nc: int, conf: float, iou: float,
                   max_det: int, end2end: bool = False, retina_masks: bool = False) -> Detections:
    """Detections with masks from a segment model's (output0, protos); ``retina_masks``: see :func:`decode_masks`."""
    pred, protos = _split_segment_outputs(outputs)
    boxes, scores, classes, coeffs = select(pred[0], nc=nc, conf=conf, iou=iou, max_det=max_det, end2end=end2end)
    masks, keep = decode_masks(protos[0], coeffs, boxes, lb, native=retina_masks)
    # ultralytics drops detections whose cropped mask is empty at input size
    return Detections(boxes=lb.boxes_to_orig(boxes[keep]), scores=scores[keep].astype(np.float32),
                      classes=classes[keep], masks=masks[keep])


#: Which detections :func:`decode_segment_mirrored` keeps: those whose two views' mean score passes
#: ``conf`` (a view that does not see one counts 0 there), those that either view alone finds, or
#: those of the image alone (the mirror image only improves their masks).
MIRROR_MERGES = ("mean", "union", "masks")
#: A view's score under this share of ``conf`` counts as 0 (the view is taken not to see the object).
MEAN_FLOOR = 0.25


def decode_segment_mirrored(outputs: list[np.ndarray], mirrored: list[np.ndarray], lb: Letterbox, *, nc: int,
                            conf: float, iou: float, max_det: int, end2end: bool = False, retina_masks: bool = False,
                            merge: str = "mean", pair_iou: float = 0.5) -> Detections:
    """Detections merged from a segment model's outputs on the input and on its mirror image (left-right).

    The mirrored view is flipped back, then each view is thresholded (at ``MEAN_FLOOR * conf``)
    and NMS'd on its own. Detections of the two views whose boxes overlap by at least
    ``pair_iou`` (same class, one to one, best first) are one object: its box is the two views'
    mean, and its mask is made from the mean of the two views' logits (the prototype cells fall
    on the outline differently in each view, so either's grid error is halved where they
    differ). A detection one view alone finds keeps that view's box and logits. Every score is
    the two views' mean, a view that does not see the object counting 0, so an object one view
    alone finds scores half its score there. ``merge="mean"`` keeps the detections whose score
    passes ``conf``; ``merge="union"`` those that either view alone scores above ``conf``, so
    scores under ``conf`` come out too (a caller that treats those as less sure, as the
    tracker does, then gets the union's recall and the mean's caution). The kept detections
    go through NMS once more (``iou``) and masks are decoded as :func:`decode_segment`.
    ``merge="masks"`` keeps exactly the detections of the image alone, with their own boxes and
    scores; only the masks of those the mirror image also finds are made from both views' logits.
    """
    if merge not in MIRROR_MERGES:
        raise InputError(f"merge must be one of {MIRROR_MERGES}, got {merge!r}")
    pred, protos = _split_segment_outputs(outputs)
    pred_m, protos_m = _split_segment_outputs(mirrored)
    width = lb.input_shape[1]
    pred_m = pred_m.copy()
    if end2end:  # rows x1, y1, x2, y2, ...
        x1 = pred_m[..., 0].copy()
        pred_m[..., 0], pred_m[..., 2] = width - pred_m[..., 2], width - x1
    else:  # rows cx, cy, w, h, ... per anchor column
        pred_m[:, 0, :] = width - pred_m[:, 0, :]
    protos_m = protos_m[..., ::-1]
    floor = conf * MEAN_FLOOR
    a = select(pred[0], nc=nc, conf=floor, iou=iou, max_det=max_det, end2end=end2end)
    b = select(pred_m[0], nc=nc, conf=floor, iou=iou, max_det=max_det, end2end=end2end)
    offset_a = (a[2][:, None] * MAX_WH).astype(np.float32)
    offset_b = (b[2][:, None] * MAX_WH).astype(np.float32)
    partner = greedy_match(box_iou(a[0] + offset_a, b[0] + offset_b), pair_iou)
    paired = partner >= 0
    alone_b = np.ones(len(b[0]), dtype=bool)
    alone_b[partner[paired]] = False
    # Rows: the pairs, then the image's view alone, then the mirror image's alone. Coefficients over
    # the two views' prototypes stacked, (own, mirrored) halves.
    rows_a = np.concatenate([np.flatnonzero(paired), np.flatnonzero(~paired)])
    c = a[3].shape[1]
    coeffs = np.concatenate([
        np.concatenate([a[3][paired] / 2, b[3][partner[paired]] / 2], axis=1),
        np.concatenate([a[3][~paired], np.zeros((int((~paired).sum()), c), np.float32)], axis=1),
        np.concatenate([np.zeros((int(alone_b.sum()), c), np.float32), b[3][alone_b]], axis=1),
    ]).astype(np.float32)
    pa, pb = a[1][paired], b[1][partner[paired]]
    boxes = np.concatenate([(a[0][paired] + b[0][partner[paired]]) / 2, a[0][~paired], b[0][alone_b]])
    scores = np.concatenate([(pa + pb) / 2, a[1][~paired] / 2, b[1][alone_b] / 2])
    best = np.concatenate([np.maximum(pa, pb), a[1][~paired], b[1][alone_b]])
    classes = np.concatenate([a[2][paired], a[2][~paired], b[2][alone_b]])
    if merge == "masks":
        # The image's own detections above conf: its NMS from the floor up keeps the same ones there
        # (a lower-scoring candidate never suppresses a higher one). They are the first rows.
        n = len(rows_a)
        boxes[:n], scores[:n] = a[0][rows_a], a[1][rows_a]
        first = np.nonzero(scores[:n] > conf)[0]
        keep = first[np.argsort(-scores[first], kind="stable")][:max_det]
    else:
        sure = np.nonzero((scores if merge == "mean" else best) > conf)[0]
        keep = sure[nms(boxes[sure] + (classes[sure, None] * MAX_WH).astype(np.float32), scores[sure], iou)[:max_det]]
    stacked = np.concatenate([protos[0], protos_m[0]], axis=0)
    masks, nonempty = decode_masks(stacked, coeffs[keep], boxes[keep], lb, native=retina_masks)
    keep = keep[nonempty]
    return Detections(boxes=lb.boxes_to_orig(boxes[keep]), scores=scores[keep].astype(np.float32),
                      classes=classes[keep], masks=masks[nonempty])


def decode_pose(outputs: list[np.ndarray], lb: Letterbox, *, nc: int, kpt_shape: tuple[int, int], conf: float,
                iou: float, max_det: int, end2end: bool = False) -> Detections:
    """Detections with keypoints (N, K, 3) from a pose model's output0."""
    boxes, scores, classes, extra = select(outputs[0][0], nc=nc, conf=conf, iou=iou, max_det=max_det,
                                           end2end=end2end)
    k, d = kpt_shape
    kp = extra.reshape(-1, k, d).astype(np.float32)
    if d == 2:  # models without visibility: every keypoint counts as seen
        kp = np.concatenate([kp, np.ones((*kp.shape[:2], 1), np.float32)], axis=2)
    return Detections(boxes=lb.boxes_to_orig(boxes), scores=scores.astype(np.float32), classes=classes,
                      keypoints=lb.points_to_orig(kp))


def _split_segment_outputs(outputs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    four = [o for o in outputs if o.ndim == 4]
    three = [o for o in outputs if o.ndim == 3]
    return three[0], four[0]


def mask_boxes(masks: np.ndarray) -> np.ndarray:
    """Tight (N, 4) xyxy boxes of boolean masks, pixel-edge coordinates (x2 = last column + 1)."""
    masks = np.asarray(masks, dtype=bool)
    n = masks.shape[0]
    boxes = np.zeros((n, 4))
    cols: NDArray[np.bool_] = np.any(masks, axis=1)  # (N, W): column holds a mask pixel
    rows: NDArray[np.bool_] = np.any(masks, axis=2)  # (N, H)
    has = cols.any(axis=1)
    w, h = masks.shape[2], masks.shape[1]
    boxes[has, 0] = np.argmax(cols[has], axis=1)
    boxes[has, 2] = w - np.argmax(cols[has][:, ::-1], axis=1)
    boxes[has, 1] = np.argmax(rows[has], axis=1)
    boxes[has, 3] = h - np.argmax(rows[has][:, ::-1], axis=1)
    return boxes
