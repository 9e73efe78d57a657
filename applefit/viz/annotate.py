"""Annotated output images, as the thesis figures 7.9/7.10: ID beside each apple, circle, arrow.

Drawn per apple: the mask outline, the thesis enclosing circle (white), the projected
3D sphere fit (magenta), an arrow along the apple axis coloured by what the pose
model saw (thesis 7.3.4: green = stem and base, blue = stem only, yellow = base only)
and a label "ID n  d cm" beside the fruit, clear of the other labels where it can be
(:func:`place_label`). Shared by ``applefit run`` and the node's ``~/debug_image``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.results import AppleEstimate
from applefit.results.status import AxisStatus

#: Arrow colours (RGB) per axis status, as the thesis; no arrow for AxisStatus.NONE.
ARROW_RGB: dict[str, tuple[int, int, int]] = {
    AxisStatus.STEM_AND_BASE: (0, 255, 0),  # green
    AxisStatus.STEM_ONLY: (0, 0, 255),      # blue
    AxisStatus.BASE_ONLY: (255, 255, 0),    # yellow
}
CIRCLE_RGB = (255, 255, 255)
SPHERE_RGB = (255, 0, 255)
MASK_RGB = (255, 128, 0)
TEXT_RGB = (255, 255, 255)


def _finite(*values: float) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


def _sphere_outline(center: np.ndarray, radius_m: float, k: CameraIntrinsics) -> tuple[tuple[int, int], int] | None:
    """Image circle of a sphere: center projected, radius f*R/sqrt(Z^2-R^2) (the silhouette's half-angle)."""
    if not _finite(*center, radius_m) or center[2] <= radius_m:
        return None
    u, v = k.project(center)
    r_px = k.fx * radius_m / np.sqrt(center[2] ** 2 - radius_m ** 2)
    return (int(round(u)), int(round(v))), max(1, int(round(r_px)))


def _arrow(apple: AppleEstimate, k: CameraIntrinsics, center_px: tuple[float, float], r_px: float
           ) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Arrow from the apple center along its axis: the projected 3D axis if known, else the thesis theta."""
    if apple.axis_status not in ARROW_RGB:
        return None
    u0, v0 = center_px
    length = max(12.0, 1.3 * r_px)
    axis = apple.axis
    c = np.asarray(apple.center, float)
    if axis is not None and _finite(*axis) and _finite(*c) and c[2] > 0:
        tip3 = c + np.asarray(axis, float) * (length * c[2] / k.fx)
        if tip3[2] > 0:
            du, dv = k.project(tip3) - k.project(c)
            n = float(np.hypot(du, dv))
            if n > 1e-6:
                # Keep a visible length even when the axis points at the camera.
                scale = max(1.0, 0.35 * length / n)
                return (int(round(u0)), int(round(v0))), (int(round(u0 + du * scale)), int(round(v0 + dv * scale)))
    # theta = atan2(dx, dy) with dy = -(v_stem - v_base): image direction (sin, -cos).
    th = float(apple.theta)
    tip = (int(round(u0 + length * np.sin(th))), int(round(v0 - length * np.cos(th))))
    return (int(round(u0)), int(round(v0))), tip


Box = tuple[int, int, int, int]


def _overlap_px(box: Box, boxes: np.ndarray) -> np.ndarray:
    """Pixels of ``box`` that each of ``boxes`` (M, 4) covers."""
    if not len(boxes):
        return np.zeros(0)
    dx = np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0])
    dy = np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1])
    return np.asarray(np.clip(dx, 0, None) * np.clip(dy, 0, None))


def place_label(size: tuple[int, int], center_px: tuple[float, float], r_px: float, image_shape: tuple[int, int],
                taken: Sequence[Box] = (), avoid: Sequence[Box] = ()) -> Box:
    """Where an apple's label goes: its box (x0, y0, x1, y1) in pixels, inside the image.

    ``size`` is the text's (width, height). The label sits beside the fruit, at one of six
    places (upper right, upper left, above, below, lower right, lower left), weighing: no
    overlap with a box in ``taken`` (labels already drawn, so a cluster of apples stays
    readable) first, then the least cover of the boxes in ``avoid`` (the fruits, the header),
    then the least shifting to stay inside the image, then the order of the list.
    """
    tw, th = size
    h, w = image_shape
    u, v = center_px
    d = 0.75 * r_px
    corners = [(u + d, v - d - th), (u - d - tw, v - d - th), (u - tw / 2, v - r_px - th - 3),
               (u - tw / 2, v + r_px + 3), (u + d, v + d), (u - d - tw, v + d)]
    taken_a, avoid_a = np.asarray(taken, float).reshape(-1, 4), np.asarray(avoid, float).reshape(-1, 4)
    options: list[tuple[float, Box]] = []
    for order, (x, y) in enumerate(corners):
        x0 = int(round(min(max(x, 0.0), max(w - tw, 0))))
        y0 = int(round(min(max(y, 0.0), max(h - th - 2, 0))))
        box = (x0, y0, x0 + tw, y0 + th + 2)
        area = float(tw * (th + 2))
        # Overlapping a label outweighs everything else; covering a fruit's box as large as the label
        # costs as much as shifting the label 100 px; the order breaks ties.
        cost = (1000.0 * bool((_overlap_px(box, taken_a) > 0).any())
                + 10.0 * float(_overlap_px(box, avoid_a).sum()) / area
                + 0.1 * (abs(x0 - x) + abs(y0 - y)) + 0.01 * order)
        options.append((cost, box))
    return min(options)[1]


def annotate(rgb: np.ndarray, apples: Sequence[AppleEstimate], intrinsics: CameraIntrinsics, *,
             ids: Sequence[int] | None = None, masks: np.ndarray | None = None,
             header: str | None = None) -> np.ndarray:
    """A copy of ``rgb`` (H, W, 3 uint8 RGB) with the apples drawn on it (RGB out)."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    h, w = img.shape[:2]
    thick = max(1, round(min(h, w) / 320))
    font = 0.4 * max(1.0, min(h, w) / 480)
    if masks is not None and len(masks):
        for m in np.asarray(masks, dtype=bool):
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, MASK_RGB, 1)
    taken: list[Box] = []
    # Labels keep off every fruit and the header where they can.
    avoid: list[Box] = [(0, 0, 320, 22)] if header else []
    for a in apples:
        u, v, r_px = (float(x) for x in a.circle_px)
        if _finite(u, v, r_px):
            avoid.append((int(u - r_px), int(v - r_px), int(u + r_px) + 1, int(v + r_px) + 1))
    for i, a in enumerate(apples):
        u, v, r_px = (float(x) for x in a.circle_px)
        if _finite(u, v, r_px) and r_px > 0:
            cv2.circle(img, (int(round(u)), int(round(v))), int(round(r_px)), CIRCLE_RGB, thick, cv2.LINE_AA)
        sphere = _sphere_outline(np.asarray(a.sphere_center, float), float(a.sphere_radius), intrinsics)
        if sphere is not None:
            cv2.circle(img, sphere[0], sphere[1], SPHERE_RGB, thick, cv2.LINE_AA)
        if not _finite(u, v, r_px):
            c = np.asarray(a.center, float)
            if not (_finite(*c) and c[2] > 0):
                continue
            u, v = (float(x) for x in intrinsics.project(c))
            r_px = intrinsics.fx * float(a.radius) / c[2] if _finite(a.radius) else 10.0
        arrow = _arrow(a, intrinsics, (u, v), r_px)
        if arrow is not None:
            cv2.arrowedLine(img, arrow[0], arrow[1], ARROW_RGB[a.axis_status], thick + 1, cv2.LINE_AA, tipLength=0.25)
        label = f"ID {ids[i]}" if ids is not None else f"#{i}"
        if _finite(a.radius):
            label += f" d={200.0 * a.radius:.1f}cm"
        if not a.ok:
            label += f" ({a.status})"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, font, thick)
        box = place_label((tw, th), (u, v), r_px, (h, w), taken, avoid)
        taken.append(box)
        org = (box[0], box[1] + th)  # putText's origin is the text's lower left
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, font, TEXT_RGB, thick, cv2.LINE_AA)
    if header:
        cv2.putText(img, header, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(img, header, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, font, TEXT_RGB, thick, cv2.LINE_AA)
    return img


def save_image(path: str, rgb: np.ndarray, *, quality: int = 90) -> None:
    """Write an RGB image (jpg/png by extension)."""
    from applefit.errors import InputError

    ok = cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"cannot write image {path}")
