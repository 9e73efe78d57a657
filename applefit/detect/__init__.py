"""Detection: ultralytics YOLO segmentation and pose models on ONNX Runtime, matched per apple.

Quick use::

    from applefit.detect import Pipeline
    pipe = Pipeline.from_config()            # bundled demo models, default thresholds
    result = pipe.process(rgb, depth, intrinsics, depth_scale=0.001)
    for apple in result.apples:
        print(apple.center, apple.diameter)

torch and ultralytics are not needed here; they are only used to train (``applefit train``).
"""

from applefit.detect.decode import Detections, box_iou, nms
from applefit.detect.labels import FLIP_IDX, KPT_SHAPE
from applefit.detect.match import match_pose_to_masks
from applefit.detect.model import ModelInfo, YoloModel
from applefit.detect.pipeline import BUNDLED_POSE, BUNDLED_SEG, DetectConfig, Pipeline, PipelineResult
from applefit.detect.preprocess import Letterbox

__all__ = [
    "BUNDLED_POSE", "BUNDLED_SEG", "FLIP_IDX", "KPT_SHAPE", "DetectConfig", "Detections", "Letterbox",
    "ModelInfo", "Pipeline", "PipelineResult", "YoloModel", "box_iou", "match_pose_to_masks", "nms",
]
