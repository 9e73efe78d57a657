"""Top-down keypoints: a small network on each detected apple's crop, at full resolution.

The bottom-up pose model sees the whole frame at 320 px, where an apple 60 px across in a
640x480 frame is 30 px: its keypoints land on the right apple but not precisely enough for a
3D axis, and its confidence does not say whether a keypoint is seen. The keypoint model
instead sees one apple at a time: a square crop around the apple's mask box (``margin``
times its longer side, so keypoints on a hidden part of the outline are still inside),
resized to ``crop_px``, with the detection's mask as a fourth channel (it says which apple
of a cluster is meant). It returns, per keypoint, the position in the crop and the
probability that the keypoint is visible, trained on ``applefit.synth``'s visibility
(MODEL_CARD.md), so that ``detect.kpt_conf`` is a visibility threshold.

The crop is defined once here (:func:`crop_windows`, :func:`crop_inputs`,
:func:`to_crop`, :func:`to_image`) and used by the training code too, so training and
inference cut apples the same way.

ONNX interface (``apple_keypoints.onnx``): input ``crops`` (N, 4, S, S) float32 (RGB in
[0, 1], mask 0/1); output ``keypoints`` (N, 3, 3): x, y in crop units (0 = the crop's left
/ top edge, 1 = its right / bottom edge) and the visibility probability, rows stem,
base_left, base_right. Metadata: ``task`` = "keypoints", ``crop_px``, ``margin``.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from applefit.detect.decode import mask_boxes
from applefit.detect.model import _open_session
from applefit.detect.preprocess import check_image
from applefit.errors import InputError, ModelError

#: Defaults of the crop (the bundled model's metadata states its own).
CROP_PX = 64
CROP_MARGIN = 1.5
#: The smallest crop side in image pixels (a sliver of a mask still gets some context).
MIN_SIDE_PX = 12.0


def crop_windows(masks: np.ndarray, *, margin: float = CROP_MARGIN) -> np.ndarray:
    """(N, 3) square crop windows u0, v0, side (pixel-edge coordinates) around each mask's box."""
    boxes = mask_boxes(masks)
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2.0
    side = np.maximum(margin * np.max(boxes[:, 2:] - boxes[:, :2], axis=1), MIN_SIDE_PX)
    return np.column_stack([centre - side[:, None] / 2.0, side])


def to_crop(uv: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Image pixels (..., K, 2) -> crop units of each window (N, 3); pixel j's centre is j."""
    w = np.asarray(windows, dtype=float)[:, None, :]
    out: np.ndarray = (np.asarray(uv, dtype=float) + 0.5 - w[..., :2]) / w[..., 2:3]
    return out


def to_image(xy: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Crop units (N, K, 2) -> image pixels (the inverse of :func:`to_crop`)."""
    w = np.asarray(windows, dtype=float)[:, None, :]
    out: np.ndarray = np.asarray(xy, dtype=float) * w[..., 2:3] + w[..., :2] - 0.5
    return out


def crop_inputs(rgb: np.ndarray, masks: np.ndarray, windows: np.ndarray, *, size: int = CROP_PX,
                channels: str = "rgb") -> np.ndarray:
    """(N, 4, size, size) float32 network input: each window of ``rgb`` and of its own mask.

    Outside the image the crop is black with no mask. ``channels``: the order of ``rgb``.
    """
    h, w = rgb.shape[:2]
    out = np.zeros((len(windows), 4, size, size), dtype=np.float32)
    image = np.ascontiguousarray(rgb if channels == "rgb" else rgb[..., ::-1])
    for n, (u0, v0, side) in enumerate(windows):  # over apples: each crop has its own window
        # Crop pixel i samples image x = a i + b (pixel centres): a = side / size image pixels per
        # crop pixel, b = u0 + a / 2 - 1/2; likewise for y.
        a = side / size
        bx, by = u0 + 0.5 * a - 0.5, v0 + 0.5 * a - 0.5
        x0, y0 = max(0, int(math.floor(u0))), max(0, int(math.floor(v0)))
        x1, y1 = min(w, int(math.ceil(u0 + side))), min(h, int(math.ceil(v0 + side)))
        if x1 <= x0 or y1 <= y0:
            continue
        part: np.ndarray = image[y0:y1, x0:x1]
        mpart: np.ndarray = masks[n, y0:y1, x0:x1].astype(np.float32)
        sx = sy = 1.0
        shrink = int(a // 1.5)
        if shrink > 1:
            # Area-average first when shrinking a lot, so thin stems do not alias away.
            dsize = (max(1, part.shape[1] // shrink), max(1, part.shape[0] // shrink))
            sx, sy = part.shape[1] / dsize[0], part.shape[0] / dsize[1]
            part = cv2.resize(part, dsize, interpolation=cv2.INTER_AREA)
            mpart = cv2.resize(mpart, dsize, interpolation=cv2.INTER_AREA)
        # Part pixel p (after shrinking by sx) holds image x = (p + 1/2) sx - 1/2 + x0.
        affine = np.array([[a / sx, 0.0, (bx - x0 + 0.5) / sx - 0.5],
                           [0.0, a / sy, (by - y0 + 0.5) / sy - 0.5]])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        colour = cv2.warpAffine(part, affine, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT)
        out[n, :3] = colour.transpose(2, 0, 1) * np.float32(1.0 / 255.0)
        out[n, 3] = cv2.warpAffine(mpart, affine, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT)
    return out


class CropModel:
    """A network on each mask's crop (ONNX, :func:`crop_inputs`), opened once; the metadata ``task`` is checked.

    The keypoint model and the apple verifier (:mod:`applefit.detect.verify`) are both one.
    """

    #: The metadata ``task`` a file must state, and what to say when it does not.
    task = ""
    wrong_task_hint = ""

    def __init__(self, path: str | Path, *, threads: int = 0, providers: list[str] | None = None) -> None:
        self.path = Path(path)
        self.session = _open_session(self.path, threads=threads, providers=providers)
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        if meta.get("task") != self.task:
            raise ModelError(f"{path} is not an applefit {self.task} model (metadata task {meta.get('task')!r}, "
                             f"want {self.task!r}){self.wrong_task_hint}")
        self.crop_px = int(meta.get("crop_px", CROP_PX))
        self.margin = float(meta.get("margin", CROP_MARGIN))
        self._input = self.session.get_inputs()[0].name

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, crop_px={self.crop_px}, margin={self.margin})"

    def cut(self, rgb: np.ndarray, masks: np.ndarray, *, channels: str = "rgb") -> tuple[np.ndarray, np.ndarray]:
        """The network input for ``masks`` (N, H, W) in ``rgb``: (N, 4, S, S) crops and their (N, 3) windows."""
        check_image(rgb, name="rgb")
        masks = np.asarray(masks, dtype=bool)
        if masks.ndim != 3 or masks.shape[1:] != rgb.shape[:2]:
            raise InputError(f"masks must be (N, {rgb.shape[0]}, {rgb.shape[1]}), got {masks.shape}")
        if not len(masks):
            return np.zeros((0, 4, self.crop_px, self.crop_px), np.float32), np.zeros((0, 3))
        windows = crop_windows(masks, margin=self.margin)
        return crop_inputs(rgb, masks, windows, size=self.crop_px, channels=channels), windows

    def cuts_like(self, other: CropModel) -> bool:
        """Whether ``other``'s crops (:meth:`cut`) are this model's input too (same size and margin)."""
        return (self.crop_px, self.margin) == (other.crop_px, other.margin)

    def run(self, crops: np.ndarray) -> np.ndarray:
        """The network's first output on ``crops`` (from :meth:`cut`)."""
        if not len(crops):
            return np.zeros(0)
        return np.asarray(self.session.run(None, {self._input: crops})[0], dtype=float)


class KeypointModel(CropModel):
    """The top-down keypoint network (ONNX): masks of one image -> (N, 3, 3) keypoints u, v, visibility.

    ``flip``: each crop also runs mirrored left-right (base_left and base_right swap there), in
    the same batch, and the two readings are averaged: the flip test of top-down pose estimation
    (Xiao et al., "Simple Baselines for Human Pose Estimation and Tracking", ECCV 2018). The
    network was trained on flipped crops too; the second reading averages out the part of its
    error that does not repeat under the mirror, for one more crop per apple.
    """

    task = "keypoints"
    wrong_task_hint = "; an ultralytics pose model goes in detect.pose_model"

    def __init__(self, path: str | Path, *, threads: int = 0, providers: list[str] | None = None,
                 flip: bool = False) -> None:
        super().__init__(path, threads=threads, providers=providers)
        self.flip = bool(flip)

    def predict(self, rgb: np.ndarray, masks: np.ndarray, *, channels: str = "rgb") -> np.ndarray:
        """(N, 3, 3) keypoints of the apples ``masks`` (N, H, W) in ``rgb``: u, v (pixels), visibility in [0, 1]."""
        return self.keypoints(*self.cut(rgb, masks, channels=channels))

    def keypoints(self, crops: np.ndarray, windows: np.ndarray) -> np.ndarray:
        """(N, 3, 3) keypoints in image pixels from the crops and windows of :meth:`cut`."""
        out = np.zeros((len(windows), 3, 3))
        if not len(windows):
            return out
        n = len(windows)
        if self.flip:
            both = self.run(np.concatenate([crops, crops[..., ::-1]])).reshape(2 * n, 3, 3)
            mirrored = both[n:, [0, 2, 1]]  # rows stem, base_left, base_right of the unmirrored crop
            mirrored[..., 0] = 1.0 - mirrored[..., 0]
            raw = 0.5 * (both[:n] + mirrored)
        else:
            raw = self.run(crops).reshape(n, 3, 3)
        out[..., :2] = to_image(raw[..., :2], windows)
        out[..., 2] = raw[..., 2]
        return out


__all__ = ["CROP_MARGIN", "CROP_PX", "CropModel", "KeypointModel", "crop_inputs", "crop_windows", "to_crop", "to_image"]
