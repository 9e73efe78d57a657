"""Pixels that two detections' masks both claim, each given to one of them.

A visible pixel shows one surface, so the visible masks of two apples never share one. A
detector's masks do: drawn at a coarse prototype grid and cropped to boxes, a mask runs over
the neighbour beside or behind its apple (its size then covers both). Each contested pixel goes
to the mask whose apple it belongs to by the first evidence that decides:

1. depth, where the two masks' own (uncontested) parts lie more than ``max_depth_step_m`` apart:
   the pixel joins the one nearer its own depth;
2. colour, where the two parts' colours are separated (Fisher's d' of their pixels at least
   ``min_separation``, as the outline refinement asks): the side of the discriminant it falls on;
3. where depth tells two objects apart but the pixel has no depth (and colour does not
   separate them), the mask it lies deeper inside (distance to that mask's edge).

Where neither depth nor colour tells two objects apart, the pair is left as it is: that is as
often two detections of one apple (the tracker joins such pieces) as two alike apples side by side.

A detection kept only to extend a track (below ``detect.conf``) takes no pixel from one above it,
so the strong detections are measured alike with and without the weak ones.
"""

from __future__ import annotations

import cv2
import numpy as np

from applefit.detect import mask_boxes
from applefit.geometry.outline import fisher_projection

#: Fewest pixels of a mask's own part from which its depth or colour is read.
MIN_OWN_PIXELS = 20


def split_overlaps(masks: np.ndarray, scores: np.ndarray, *, depth_m: np.ndarray | None = None,
                   image: np.ndarray | None = None, strong: np.ndarray | None = None,
                   max_depth_step_m: float = 0.06, min_separation: float = 1.0) -> np.ndarray:
    """(N, H, W) masks, each contested pixel given to one where the evidence decides (module docstring).

    A new array; ``masks`` is not changed.

    ``depth_m``: (H, W) metres, NaN or 0 where invalid; ``image``: (H, W, 3) uint8 colour in
    either channel order (the discriminant does not care). Either may be None. ``strong``: (N,)
    bool, the masks a weak one (False) gives every contested pixel to (None: all strong).
    """
    out = np.array(masks, dtype=bool, copy=True)
    if len(out) < 2:
        return out
    scores = np.asarray(scores, float)
    strong = np.ones(len(out), bool) if strong is None else np.asarray(strong, bool)
    # (N, 4) first and one-past-last row and column of each mask (all 0 for an empty one).
    boxes = mask_boxes(out)[:, [1, 0, 3, 2]].astype(int)
    lo, hi = boxes[:, None, :2], boxes[None, :, 2:]
    meet = np.all(np.maximum(lo, boxes[None, :, :2]) < np.minimum(hi, boxes[:, None, 2:]), axis=2)
    for i, j in np.argwhere(np.triu(meet, 1)).tolist():  # over pairs whose boxes meet (a handful per frame)
        r0, c0 = np.maximum(boxes[i, :2], boxes[j, :2])
        r1, c1 = np.minimum(boxes[i, 2:], boxes[j, 2:])
        if not (out[i, r0:r1, c0:c1] & out[j, r0:r1, c0:c1]).any():
            continue
        if strong[i] != strong[j]:
            weak, other = (j, i) if strong[i] else (i, j)
            out[weak] &= ~out[other]
            continue
        (r0, c0), (r1, c1) = np.minimum(boxes[i, :2], boxes[j, :2]), np.maximum(boxes[i, 2:], boxes[j, 2:])
        _split_pair(out, i, j, np.s_[r0:r1, c0:c1], scores, depth_m, image, max_depth_step_m, min_separation)
    return out


def _split_pair(out: np.ndarray, i: int, j: int, win: tuple[slice, slice], scores: np.ndarray,
                depth_m: np.ndarray | None, image: np.ndarray | None, max_step_m: float,
                min_separation: float) -> None:
    mi, mj = out[i][win], out[j][win]
    contested = mi & mj
    if not contested.any():
        return
    own_i, own_j = mi & ~mj, mj & ~mi
    # 2. Colour.
    by_colour = None
    if image is not None and own_i.sum() >= MIN_OWN_PIXELS and own_j.sum() >= MIN_OWN_PIXELS:
        fisher = fisher_projection(np.ascontiguousarray(image[win]), own_i, own_j)
        if fisher is not None and fisher[1] >= min_separation:
            by_colour = fisher[0] > 0.5
    # 1. Depth.
    by_depth = None
    if depth_m is not None:
        z = np.nan_to_num(np.asarray(depth_m[win], np.float64), nan=0.0)
        zi, zj = _own_depth(z, own_i, mi), _own_depth(z, own_j, mj)
        if np.isfinite(zi) and np.isfinite(zj) and abs(zi - zj) > max_step_m:
            by_depth = (z > 0, np.abs(z - zi) < np.abs(z - zj))
    if by_colour is None and by_depth is None:
        # Nothing says these are two objects: two detections of one apple stay whole (the tracker
        # joins such pieces), two alike apples side by side keep their shared rim.
        return
    if by_colour is not None:
        to_i = by_colour
    else:
        # 3. Deeper inside (a one-pixel frame so that the crop's edge is not the mask's edge).
        di = cv2.distanceTransform(np.pad(mi, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
        dj = cv2.distanceTransform(np.pad(mj, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
        to_i = (di > dj) | ((di == dj) & (scores[i] >= scores[j]))
    if by_depth is not None:
        to_i = np.where(by_depth[0], by_depth[1], to_i)
    out[j][win] &= ~(contested & to_i)
    out[i][win] &= ~(contested & ~to_i)


def _own_depth(z: np.ndarray, own: np.ndarray, whole: np.ndarray) -> float:
    """Median valid depth of a mask's uncontested part, or of the whole mask where that part is small."""
    for region in (own, whole):
        values = z[region & (z > 0)]
        if len(values) >= MIN_OWN_PIXELS:
            return float(np.median(values))
    return float("nan")
