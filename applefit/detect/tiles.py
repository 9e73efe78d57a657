"""Tiled detection: images much larger than the model input, cut into overlapping windows.

A YOLO model sees the whole image shrunk to its input size: a 1920x1080 frame letterboxed
to 416 px shrinks every apple 4.6 times, so a far apple 40 px across reaches the network 9 px
across, smaller than anything the bundled models were trained on (640x480 frames at 416 px:
1.5 times). Cutting such an image into overlapping windows, each shrunk no more than
``max_scale`` times, and running the models on every window and on the whole image, gives
small apples more pixels; the detections are then merged. This is slicing-aided inference
(F. C. Akyon et al., "Slicing Aided Hyper Inference and Fine-tuning for Small Object
Detection", ICIP 2022), done here on the masks:

* a window's detection that touches one of its inner edges (an edge inside the image) is
  cut by the window: dropped, because the overlap puts every apple smaller than it wholly
  inside another window, and the whole-image pass sees apples larger than it;
* of two masks where the smaller lies mostly (``max_covered``) inside the other, the
  lower-scoring one is the same apple seen twice (the rule of
  :func:`applefit.pipeline.duplicate_masks`), dropped.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from applefit.detect.decode import mask_boxes
from applefit.errors import ConfigError

#: A detection whose mask comes this close (px) to an inner window edge is cut by the window.
EDGE_PX = 2
#: Two masks where the smaller lies this much inside the other are one apple (pipeline rule).
MAX_COVERED = 0.7

Window = tuple[int, int, int, int]  # x0, y0, x1, y1 in image pixels (x1, y1 exclusive)


def parse_tiles(value: str) -> str | tuple[int, int]:
    """``detect.tiles``: "off", "auto" or "COLSxROWS" (e.g. "3x2") -> "off", "auto" or (cols, rows)."""
    text = str(value).strip().lower()
    if text in ("off", "auto"):
        return text
    found = re.fullmatch(r"(\d+)x(\d+)", text)
    if found is None or int(found[1]) < 1 or int(found[2]) < 1:
        raise ConfigError(f'detect.tiles must be "off", "auto" or COLSxROWS such as "3x2", got {value!r}')
    return int(found[1]), int(found[2])


def auto_grid(width: int, height: int, *, model_px: int, max_scale: float, overlap: float) -> tuple[int, int]:
    """The fewest (cols, rows) whose windows are each shrunk at most ``max_scale`` times to ``model_px``.

    (1, 1) when the whole image already is: a 640x480 or 848x480 frame at a 416 px model is
    never tiled with ``max_scale`` 2.5.
    """
    limit = max_scale * model_px

    def count(side: int) -> int:
        if side <= limit:
            return 1
        # n windows of size s with overlap o cover side = s * (n - (n - 1) * o); s <= limit.
        return max(2, math.ceil((side / limit - overlap) / (1.0 - overlap)))

    return count(width), count(height)


def tile_windows(width: int, height: int, grid: tuple[int, int], *, overlap: float) -> list[Window]:
    """Windows of a (cols, rows) grid over the image, neighbours sharing ``overlap`` of a window."""
    cols, rows = grid

    def spans(side: int, n: int) -> list[tuple[int, int]]:
        if n == 1:
            return [(0, side)]
        size = min(side, math.ceil(side / (n - (n - 1) * overlap)))
        starts = np.linspace(0, side - size, n).round().astype(int)
        return [(int(s), int(s) + size) for s in starts]

    return [(x0, y0, x1, y1) for y0, y1 in spans(height, rows) for x0, x1 in spans(width, cols)]


@dataclass(frozen=True, slots=True)
class WindowMask:
    """One detection of one window, in image pixels: its mask cropped to the mask's own box."""

    window: int  # index into the windows (0 = the whole image)
    index: int  # the detection's index within its window
    score: float
    x0: int
    y0: int
    crop: np.ndarray  # (h, w) bool, the mask inside [y0, y0 + h) x [x0, x0 + w)

    @property
    def area(self) -> int:
        return int(self.crop.sum())


def window_masks(window: int, origin: tuple[int, int], masks: np.ndarray, scores: np.ndarray,
                 *, inner: tuple[bool, bool, bool, bool]) -> list[WindowMask]:
    """A window's masks as :class:`WindowMask`, without those cut by an inner edge of the window.

    ``inner``: whether the window's left, top, right and bottom edges lie inside the image
    (a mask touching the image's own border is kept: no other window sees more of it).
    """
    h, w = masks.shape[1:]
    boxes = mask_boxes(masks).astype(int)  # each mask's pixels: x0, y0, x1, y1 (x1, y1 exclusive)
    left, top, right, bottom = boxes.T
    cut = right <= left  # an empty mask
    if inner[0]:
        cut |= left < EDGE_PX
    if inner[1]:
        cut |= top < EDGE_PX
    if inner[2]:
        cut |= right > w - EDGE_PX
    if inner[3]:
        cut |= bottom > h - EDGE_PX
    return [WindowMask(window, int(i), float(scores[i]), origin[0] + x0, origin[1] + y0,
                       np.ascontiguousarray(masks[i, y0:y1, x0:x1]))
            for i, (x0, y0, x1, y1) in zip(np.flatnonzero(~cut), boxes[~cut], strict=True)]


def _overlap_share(a: WindowMask, b: WindowMask) -> float:
    """Share of the smaller mask that lies inside the other (0 when their boxes do not meet)."""
    x0, y0 = max(a.x0, b.x0), max(a.y0, b.y0)
    x1 = min(a.x0 + a.crop.shape[1], b.x0 + b.crop.shape[1])
    y1 = min(a.y0 + a.crop.shape[0], b.y0 + b.crop.shape[0])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    inter = np.count_nonzero(a.crop[y0 - a.y0:y1 - a.y0, x0 - a.x0:x1 - a.x0]
                             & b.crop[y0 - b.y0:y1 - b.y0, x0 - b.x0:x1 - b.x0])
    return inter / max(min(a.area, b.area), 1)


def merge_window_masks(candidates: list[WindowMask], *, max_covered: float = MAX_COVERED) -> list[WindowMask]:
    """Greedy by score: a candidate mostly inside (or around) a kept higher-scoring one is dropped."""
    kept: list[WindowMask] = []
    # Over detections (a few hundred at most on a large image), highest score first.
    for cand in sorted(candidates, key=lambda c: -c.score):
        if all(_overlap_share(cand, k) < max_covered for k in kept):
            kept.append(cand)
    return kept


def paste(kept: list[WindowMask], shape: tuple[int, int]) -> np.ndarray:
    """(N, H, W) bool image masks of the kept detections."""
    out = np.zeros((len(kept), *shape), dtype=bool)
    for n, k in enumerate(kept):
        out[n, k.y0:k.y0 + k.crop.shape[0], k.x0:k.x0 + k.crop.shape[1]] = k.crop
    return out


__all__ = ["EDGE_PX", "MAX_COVERED", "Window", "WindowMask", "auto_grid", "merge_window_masks", "parse_tiles",
           "paste", "tile_windows", "window_masks"]
