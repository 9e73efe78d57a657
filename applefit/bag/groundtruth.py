"""Ground truth carried in synthetic bags: one std_msgs/String JSON document per frame.

Each document holds the frame stamp and, per apple, its stable ``id``, center (m,
camera frame), radius (m), axis (unit, base -> stem), visible fraction, keypoints
and the visible mask, stored as its bounding box plus base64 of the packed bits
(a few hundred bytes per apple instead of a full label image).
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from applefit.errors import InputError

#: Default topic of the ground truth in synthetic bags.
GROUND_TRUTH_TOPIC = "/applefit/ground_truth"
FORMAT = "applefit.ground_truth/1"


@dataclass(slots=True)
class TruthApple:
    """One apple's truth in one frame (fields named as ``applefit.synth.AppleTruth``)."""

    apple_id: int
    center: np.ndarray
    radius: float
    axis: np.ndarray
    visible_fraction: float
    keypoints: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    shape: str = ""
    #: Visible mask kept compact (a frame's full masks would cost ~0.3 MB per apple): its
    #: bounding box [x0, y0, x1, y1) and the crop inside it; ``mask`` expands it.
    mask_box: tuple[int, int, int, int] | None = None
    mask_crop: np.ndarray | None = None
    image_shape: tuple[int, int] = (0, 0)

    @property
    def mask(self) -> np.ndarray | None:
        """(H, W) bool visible mask, or None if the document had none."""
        if self.mask_box is None or self.mask_crop is None:
            return None
        out = np.zeros(self.image_shape, dtype=bool)
        x0, y0, x1, y1 = self.mask_box
        out[y0:y1, x0:x1] = self.mask_crop
        return out


@dataclass(slots=True)
class GroundTruthFrame:
    stamp_ns: int
    width: int
    height: int
    apples: list[TruthApple]

    def masks(self) -> np.ndarray:
        """(N, H, W) bool visible masks (empty masks where none was stored)."""
        out = np.zeros((len(self.apples), self.height, self.width), dtype=bool)
        for i, a in enumerate(self.apples):
            if a.mask_box is not None and a.mask_crop is not None:
                x0, y0, x1, y1 = a.mask_box
                out[i, y0:y1, x0:x1] = a.mask_crop
        return out

    def keypoints(self) -> np.ndarray:
        """(N, 3, 3) keypoints: rows stem, base_left, base_right; cols u, v, visibility."""
        if not self.apples:
            return np.zeros((0, 3, 3))
        return np.stack([np.asarray(a.keypoints, dtype=float).reshape(3, 3) for a in self.apples])


def encode_mask(mask: np.ndarray) -> dict[str, Any]:
    """Bounding box [x0, y0, x1, y1) and base64 of the packed crop."""
    mask = np.asarray(mask, dtype=bool)
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return {"box": [0, 0, 0, 0], "bits": ""}
    x0, x1, y0, y1 = int(xs.min()), int(xs.max()) + 1, int(ys.min()), int(ys.max()) + 1
    bits = np.packbits(mask[y0:y1, x0:x1], axis=None)
    return {"box": [x0, y0, x1, y1], "bits": base64.b64encode(bits.tobytes()).decode("ascii")}


def decode_mask_crop(data: dict[str, Any], height: int, width: int) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """(box, crop) of an encoded mask."""
    x0, y0, x1, y1 = (int(v) for v in data["box"])
    if x1 <= x0 or y1 <= y0:
        return (0, 0, 0, 0), np.zeros((0, 0), dtype=bool)
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise InputError(f"ground-truth mask box {data['box']} outside the {width}x{height} image")
    n = (x1 - x0) * (y1 - y0)
    bits = np.unpackbits(np.frombuffer(base64.b64decode(data["bits"]), dtype=np.uint8), count=n)
    return (x0, y0, x1, y1), bits.reshape(y1 - y0, x1 - x0).astype(bool)


def decode_mask(data: dict[str, Any], height: int, width: int) -> np.ndarray:
    """(H, W) bool mask of an encoded mask."""
    (x0, y0, x1, y1), crop = decode_mask_crop(data, height, width)
    out = np.zeros((height, width), dtype=bool)
    out[y0:y1, x0:x1] = crop
    return out


def encode_ground_truth(frame: Any, stamp_ns: int) -> str:
    """JSON for one ``applefit.synth.Frame`` (its ``apples`` truth and visible ``masks``)."""
    h, w = frame.depth.shape[:2]
    apples = []
    for i, a in enumerate(frame.apples):
        apples.append({
            "id": int(a.apple_id),
            "center": [float(x) for x in np.asarray(a.center, float).reshape(3)],
            "radius": float(a.radius),
            "axis": [float(x) for x in np.asarray(a.axis, float).reshape(3)],
            "visible_fraction": float(a.visible_fraction),
            "keypoints": np.asarray(a.keypoints, float).reshape(3, 3).round(2).tolist(),
            "shape": str(getattr(a, "shape", "")),
            "mask": encode_mask(frame.masks[i]),
        })
    return json.dumps({"format": FORMAT, "stamp_ns": int(stamp_ns), "width": int(w), "height": int(h),
                       "apples": apples}, separators=(",", ":"))


def decode_ground_truth(text: str) -> GroundTruthFrame:
    """Parse one ground-truth document; :class:`InputError` if it is not one."""
    try:
        doc = json.loads(text)
        if doc.get("format") != FORMAT:
            raise InputError(f"not an applefit ground-truth document (format {doc.get('format')!r})")
        h, w = int(doc["height"]), int(doc["width"])
        apples = []
        for a in doc["apples"]:
            box, crop = decode_mask_crop(a["mask"], h, w) if a.get("mask") else (None, None)
            apples.append(TruthApple(
                apple_id=int(a["id"]), center=np.asarray(a["center"], float), radius=float(a["radius"]),
                axis=np.asarray(a["axis"], float), visible_fraction=float(a["visible_fraction"]),
                keypoints=np.asarray(a["keypoints"], float).reshape(3, 3), shape=str(a.get("shape", "")),
                mask_box=box, mask_crop=crop, image_shape=(h, w)))
        return GroundTruthFrame(int(doc["stamp_ns"]), w, h, apples)
    except InputError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"malformed ground-truth document: {exc!r}") from None
