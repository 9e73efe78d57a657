"""The apple verifier: a second look at each detected mask, on its full-resolution crop.

The segmentation model sees the whole frame (at 576 px) and scores a few bright leaves and
patches of background as apples; static, they then track cleanly and are counted. The
verifier sees one detection at a time, cut as the keypoint model cuts it (a square of
``margin`` times the mask box's longer side, resized to ``crop_px``, the mask as a fourth
channel; :func:`applefit.detect.keypoints.crop_inputs`), and returns the probability that
the mask is an apple. It was trained on the bundled segmentation weights' own detections
(run at 416 px, their input until 24 Dec 2026) on synthetic frames, apples against leaves and
background (MODEL_CARD.md);
:class:`~applefit.detect.Detector` drops detections under ``detect.verify_min``.

ONNX interface (``apple_verify.onnx``): input ``crops`` (N, 4, S, S) float32 (RGB in
[0, 1], mask 0/1); output ``apple`` (N, 1): the probability. Metadata: ``task`` =
"apple_verify", ``crop_px``, ``margin``.
"""

from __future__ import annotations

import numpy as np

from applefit.detect.keypoints import CropModel


class VerifyModel(CropModel):
    """The apple verifier (ONNX): masks of one image -> (N,) probability that each is an apple."""

    task = "apple_verify"

    def predict(self, rgb: np.ndarray, masks: np.ndarray, *, channels: str = "rgb") -> np.ndarray:
        """(N,) probability in [0, 1] that each of ``masks`` (N, H, W) in ``rgb`` is one apple."""
        crops, _ = self.cut(rgb, masks, channels=channels)
        return self.probabilities(crops)

    def probabilities(self, crops: np.ndarray) -> np.ndarray:
        """(N,) probabilities from the crops of :meth:`cut`."""
        return self.run(crops).reshape(len(crops))


__all__ = ["VerifyModel"]
