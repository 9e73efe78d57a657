"""The detection pipeline: segmentation + pose on ONNX Runtime, matching, then geometry per apple."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from applefit.camera import CameraIntrinsics
from applefit.config import load_section
from applefit.detect.decode import Detections
from applefit.detect.match import match_pose_to_masks
from applefit.detect.model import YoloModel
from applefit.detect.preprocess import CHANNEL_ORDERS, check_image
from applefit.errors import ConfigError, InputError
from applefit.result import AppleEstimate

#: The bundled demo models (trained on applefit.synth scenes; see MODEL_CARD.md there).
MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
BUNDLED_SEG = MODELS_DIR / "apple_seg.onnx"
BUNDLED_POSE = MODELS_DIR / "apple_pose.onnx"


@dataclass(frozen=True, slots=True)
class DetectConfig:
    """Parameters of the detection (the ``detect:`` section of config/applefit.yaml)."""

    # ONNX files; "" = the bundled demo models. Relative paths are relative to the YAML file.
    seg_model: str = ""
    pose_model: str = ""
    # Run the pose model (keypoints for the stem axis); false = masks only.
    use_pose: bool = True
    # Input size for models exported with dynamic=True (0 = the size in the model's metadata);
    # fixed-size exports always run at their own size.
    imgsz: int = 0
    # Channel order of the images given to process(): RealSense publishes rgb8.
    channels: str = "rgb"
    # Score and NMS IoU thresholds (ultralytics predict defaults: 0.25, 0.7).
    conf: float = 0.25
    iou: float = 0.7
    pose_conf: float = 0.25
    max_det: int = 100
    # A keypoint with a lower confidence is reported as not visible (confidence 0). 0.3, not
    # ultralytics' drawing threshold 0.5: the bundled pose model's confidence hardly separates
    # visible from hidden keypoints (AUC 0.59), and on 80 held-out frames (apples 0.3-1.0 m, at
    # least 50 % visible; scripts/detect_sweeps.py) 0.3 gives an axis to 143 of 150 apples with
    # median error 41.7 degrees, 0.5 to 64 with 53.2 (MODEL_CARD.md). Raise it for a model that
    # learned visibility.
    kpt_conf: float = 0.3
    # Pose-to-mask matching: minimum box IoU, keypoint-on-mask tolerance in pixels.
    match_min_iou: float = 0.3
    match_near_px: int = 3
    # onnxruntime intra-op threads per model (0 = onnxruntime's default: all cores).
    threads: int = 0
    # 1-sigma error of a model mask's outline in image pixels; replaces geometry.mask_edge_sigma_px
    # (0.5, right for exact masks) for masks from the segmentation model, whose prototypes have a
    # stride of 4 model pixels (about 6 image pixels at 416 px input on 640x480). Measured with the
    # demo bag (`applefit run --config`, 60 frames, seed 2026): recommended diameter MAE 6.0 mm at
    # 0.5 px, 5.1 at 2 px, 4.5 at 3 px, 4.1 at 4 px; 3 px is half a prototype cell, not a fit to one bag.
    mask_edge_sigma_px: float = 3.0

    def __post_init__(self) -> None:
        if self.channels not in CHANNEL_ORDERS:
            raise ConfigError(f"detect.channels must be one of {CHANNEL_ORDERS}, got {self.channels!r}")
        for name in ("conf", "iou", "pose_conf", "kpt_conf", "match_min_iou"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ConfigError(f"detect.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.imgsz < 0 or self.max_det < 1 or self.threads < 0 or self.match_near_px < 0:
            raise ConfigError("detect.imgsz, threads, match_near_px must be >= 0 and max_det >= 1")


@dataclass(slots=True)
class PipelineResult:
    """Per-frame output: one entry per segmented apple, in the same order everywhere.

    ``masks`` (N, H, W) bool; ``keypoints`` (N, 3, 3) u, v, confidence (rows stem,
    base_left, base_right; all zero where no pose detection matched, confidence 0 where a
    keypoint is not visible); ``scores`` (N,) segmentation scores; ``boxes`` (N, 4) xyxy
    pixels; ``apples`` the geometry of each mask (:func:`applefit.estimate_apples`).
    """

    apples: list[AppleEstimate]
    masks: np.ndarray
    keypoints: np.ndarray
    scores: np.ndarray
    boxes: np.ndarray
    #: Index of the matched pose detection per mask (-1: none), and the raw detections.
    pose_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    segmentation: Detections | None = None
    pose: Detections | None = None

    def __len__(self) -> int:
        return len(self.apples)


class Pipeline:
    """RGB-D frame -> apples: segmentation and pose models (loaded once), matching, geometry.

    Build it with :meth:`from_config`, then call :meth:`process` per frame.
    """

    def __init__(self, seg_model: YoloModel, pose_model: YoloModel | None = None, *,
                 config: DetectConfig = DetectConfig(), geometry_options: dict[str, Any] | None = None):
        if seg_model.task != "segment":
            raise InputError(f"seg_model must be a segment model, got {seg_model.task!r}")
        if pose_model is not None and pose_model.task != "pose":
            raise InputError(f"pose_model must be a pose model, got {pose_model.task!r}")
        self.seg_model = seg_model
        self.pose_model = pose_model
        self.config = config
        self.geometry_options = dict(geometry_options or {})

    @classmethod
    def from_config(cls, path: str | Path | None = None, **overrides: Any) -> Pipeline:
        """Pipeline from the ``detect:`` (and ``geometry:``) sections of a YAML file.

        ``path=None`` uses the package defaults and the bundled models; ``overrides`` replace
        single ``detect`` parameters (e.g. ``conf=0.4``).
        """
        cfg = load_section(DetectConfig, "detect", path)
        if overrides:
            try:
                cfg = dataclasses.replace(cfg, **overrides)
            except TypeError as exc:
                raise ConfigError(f"unknown detect parameter: {exc}") from None
        base = Path(path).resolve().parent if path is not None else Path.cwd()
        geometry = _geometry_options(path, mask_edge_sigma_px=cfg.mask_edge_sigma_px)
        seg = YoloModel(_model_path(cfg.seg_model, BUNDLED_SEG, base), task="segment", imgsz=cfg.imgsz or None,
                        threads=cfg.threads)
        pose = None
        if cfg.use_pose:
            pose = YoloModel(_model_path(cfg.pose_model, BUNDLED_POSE, base), task="pose", imgsz=cfg.imgsz or None,
                             threads=cfg.threads)
        return cls(seg, pose, config=cfg, geometry_options=geometry)

    def detect(self, rgb: np.ndarray) -> tuple[Detections, Detections | None, np.ndarray]:
        """Run both models and the matching; returns (segmentation, pose, pose index per mask)."""
        c = self.config
        check_image(rgb, name="rgb")
        seg = self.seg_model.predict(rgb, channels=c.channels, conf=c.conf, iou=c.iou, max_det=c.max_det)
        if self.pose_model is None:
            return seg, None, np.full(len(seg), -1, dtype=np.int64)
        pose = self.pose_model.predict(rgb, channels=c.channels, conf=c.pose_conf, iou=c.iou, max_det=c.max_det)
        assert seg.masks is not None and pose.keypoints is not None
        index = match_pose_to_masks(seg.boxes, seg.masks, pose.boxes, pose.keypoints, min_iou=c.match_min_iou,
                                    kpt_conf=c.kpt_conf, near_px=c.match_near_px)
        return seg, pose, index

    def keypoints_for(self, n_masks: int, pose: Detections | None, index: np.ndarray) -> np.ndarray:
        """(N, 3, 3) keypoints per mask in the pinned layout (confidence 0 = not visible / unmatched)."""
        out = np.zeros((n_masks, 3, 3))
        if pose is None or pose.keypoints is None or n_masks == 0:
            return out
        matched = index >= 0
        kp = pose.keypoints[index[matched]].astype(float)
        if kp.shape[1] != 3:
            raise InputError(f"the pose model has {kp.shape[1]} keypoints; applefit needs 3 (stem, base_left, "
                             "base_right)")
        kp[..., 2] = np.where(kp[..., 2] >= self.config.kpt_conf, kp[..., 2], 0.0)
        out[matched] = kp
        return out

    def process(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, *,
                depth_scale: float = 0.001) -> PipelineResult:
        """Detect and measure the apples of one aligned RGB-D frame.

        ``rgb`` (H, W, 3) uint8 in ``config.channels`` order; ``depth`` (H, W) aligned to it,
        uint16 in units of ``depth_scale`` metres or float metres; ``intrinsics`` of the colour
        camera at (W, H).
        """
        check_image(rgb, name="rgb")
        depth = np.asarray(depth)
        if depth.shape != rgb.shape[:2]:
            raise InputError(f"depth shape {depth.shape} must match the rgb image {rgb.shape[:2]} (aligned depth)")
        if intrinsics.shape != rgb.shape[:2]:
            raise InputError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, the image is "
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
        seg, pose, index = self.detect(rgb)
        assert seg.masks is not None
        keypoints = self.keypoints_for(len(seg), pose, index)
        if len(seg):
            from applefit.estimate import estimate_apples

            apples = estimate_apples(depth, intrinsics, seg.masks, keypoints=keypoints, depth_scale=depth_scale,
                                     **self.geometry_options)
        else:
            apples = []
        return PipelineResult(apples=apples, masks=seg.masks, keypoints=keypoints, scores=seg.scores,
                              boxes=seg.boxes, pose_index=index, segmentation=seg, pose=pose)


def _model_path(value: str, default: Path, base: Path) -> Path:
    if not value:
        return default
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _geometry_options(path: str | Path | None, *, mask_edge_sigma_px: float) -> dict[str, Any]:
    """The ``geometry:`` section of the YAML file (defaults if none) as estimate_apples options,
    with the outline uncertainty of model masks."""
    from applefit.geometry.config import GeometryConfig

    geometry = load_section(GeometryConfig, "geometry", path)
    return {"config": dataclasses.replace(geometry, mask_edge_sigma_px=float(mask_edge_sigma_px))}


__all__ = ["BUNDLED_POSE", "BUNDLED_SEG", "DetectConfig", "Pipeline", "PipelineResult"]
