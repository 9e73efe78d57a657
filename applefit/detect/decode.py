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

from dataclasses import dataclass, field

import cv2
import numpy as np

from applefit.detect.preprocess import Letterbox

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
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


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


def masks_at_input(protos: np.ndarray, coeffs: np.ndarray, boxes_in: np.ndarray,
                   input_shape: tuple[int, int]) -> np.ndarray:
    """(N, H_in, W_in) bool masks at network input size: bilinear-upsampled logits > 0, cropped to the box.

    The crop keeps columns x with x1 <= x < x2 and rows y1 <= y < y2 (pixel indices), as ultralytics.
    """
    n = coeffs.shape[0]
    ih, iw = input_shape
    if n == 0:
        return np.zeros((0, ih, iw), dtype=bool)
    c, mh, mw = protos.shape
    logits = (coeffs.astype(np.float32) @ protos.reshape(c, -1).astype(np.float32)).reshape(n, mh, mw)
    # cv2.resize of an (h, w, n) stack resamples all masks at once; its bilinear kernel with
    # half-pixel centres and edge clamping is the one of torch's interpolate(align_corners=False).
    up = _resize_stack(logits, (ih, iw)) > 0.0
    cols = np.arange(iw, dtype=np.float32)
    rows = np.arange(ih, dtype=np.float32)
    in_x = (cols[None, :] >= boxes_in[:, 0:1]) & (cols[None, :] < boxes_in[:, 2:3])
    in_y = (rows[None, :] >= boxes_in[:, 1:2]) & (rows[None, :] < boxes_in[:, 3:4])
    return up & in_y[:, :, None] & in_x[:, None, :]


def _resize_stack(stack: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of (N, h, w) to (N, H, W); OpenCV handles at most 512 channels per call."""
    n = stack.shape[0]
    out = np.empty((n, *shape), dtype=stack.dtype)
    for s in range(0, n, 512):
        chunk = np.ascontiguousarray(stack[s : s + 512].transpose(1, 2, 0))
        r = cv2.resize(chunk, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
        out[s : s + 512] = r.reshape(shape[0], shape[1], -1).transpose(2, 0, 1)
    return out


def masks_to_orig(masks_in: np.ndarray, lb: Letterbox) -> np.ndarray:
    """(N, h, w) bool masks in original pixels from input-size masks (ultralytics ``scale_masks`` then > 0.5).

    The binary masks are resampled as uint8 0/255 (fast SIMD path) and kept where > 128: for the
    usual 2x or 1x scale this equals float resampling with > 0.5 exactly (a tie of 0.5 gives 127.5,
    rounded to 128, and stays off), elsewhere it differs only for values within 1/510 of 0.5.
    """
    n = masks_in.shape[0]
    h, w = lb.orig_shape
    if n == 0:
        return np.zeros((0, h, w), dtype=bool)
    nh, nw = lb.resized_shape
    content = masks_in[:, lb.top : lb.top + nh, lb.left : lb.left + nw]
    if content.shape[1:] == (h, w):
        return content.copy()
    return _resize_stack(content.astype(np.uint8) * np.uint8(255), (h, w)) > 128


def decode_segment(outputs: list[np.ndarray], lb: Letterbox, *, nc: int, conf: float, iou: float,
                   max_det: int, end2end: bool = False) -> Detections:
    """Detections with masks from a segment model's (output0, protos)."""
    pred, protos = _split_segment_outputs(outputs)
    boxes, scores, classes, coeffs = select(pred[0], nc=nc, conf=conf, iou=iou, max_det=max_det, end2end=end2end)
    m_in = masks_at_input(protos[0], coeffs, boxes, lb.input_shape)
    keep = m_in.any(axis=(1, 2))  # ultralytics drops detections whose cropped mask is empty
    m_in, boxes, scores, classes = m_in[keep], boxes[keep], scores[keep], classes[keep]
    return Detections(boxes=lb.boxes_to_orig(boxes), scores=scores.astype(np.float32), classes=classes,
                      masks=masks_to_orig(m_in, lb))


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
