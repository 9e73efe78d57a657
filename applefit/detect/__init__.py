"""Detection: ultralytics YOLO segmentation and pose models on ONNX Runtime, matched per apple.

Quick use::

    from applefit.detect import Detector
    detector = Detector.from_config()        # bundled demo models, default thresholds
    found = detector.detect(rgb)             # masks, boxes, scores, keypoints per apple

Keypoints come from the top-down keypoint model on each apple's crop
(:mod:`applefit.detect.keypoints`), or from an ultralytics pose model of one's own
(``detect.pose_model``); images much larger than the model input are also cut into
overlapping windows (:mod:`applefit.detect.tiles`); with the bundled segmentation model an
apple verifier takes a second look at each mask's crop and drops leaves and background
(:mod:`applefit.detect.verify`).

Detection only: measuring the detected apples is :func:`applefit.estimate_apples`, and
:class:`applefit.pipeline.Pipeline` runs both on a frame (it used to be
``applefit.detect.Pipeline``). torch and ultralytics are not needed here; they are only
used to train (``applefit train``, :mod:`applefit.training`).
"""

from typing import NoReturn

from applefit.detect.decode import Detections, box_iou, mask_boxes, nms
from applefit.detect.detector import (
    BUNDLED_KEYPOINTS,
    BUNDLED_POSE,
    BUNDLED_SEG,
    BUNDLED_VERIFY,
    AppleDetections,
    DetectConfig,
    Detector,
    load_detect_config,
)
from applefit.detect.keypoints import KeypointModel
from applefit.detect.match import match_pose_to_masks
from applefit.detect.model import ModelInfo, YoloModel
from applefit.detect.preprocess import Letterbox
from applefit.detect.verify import VerifyModel

__all__ = [
    "BUNDLED_KEYPOINTS",
    "BUNDLED_POSE",
    "BUNDLED_SEG",
    "BUNDLED_VERIFY",
    "AppleDetections",
    "DetectConfig",
    "Detections",
    "Detector",
    "KeypointModel",
    "Letterbox",
    "ModelInfo",
    "VerifyModel",
    "YoloModel",
    "box_iou",
    "load_detect_config",
    "mask_boxes",
    "match_pose_to_masks",
    "nms",
]

_MOVED = {"Pipeline": "applefit.pipeline", "PipelineResult": "applefit.pipeline (now Measurement)"}


def __getattr__(name: str) -> NoReturn:
    # Without importing applefit.pipeline (it imports this package): just say where the name went.
    if name in _MOVED:
        raise AttributeError(f"applefit.detect.{name} has moved to {_MOVED[name]}: "
                             f"use `from applefit.pipeline import Pipeline`")
    raise AttributeError(f"module 'applefit.detect' has no attribute {name!r}")
