"""The detector: segmentation and pose models on ONNX Runtime, pose-to-mask matching, keypoints per mask.

:class:`Detector` turns an RGB image into :class:`AppleDetections` (one entry per
segmented apple: mask, box, score, keypoints). It measures nothing: the geometry is
:func:`applefit.estimate_apples`, and :class:`applefit.pipeline.Pipeline` chains the two.
"""

from __future__ import annotations

import dataclasses
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from applefit.config import load_section
from applefit.detect.decode import Detections
from applefit.detect.keypoints import KeypointModel
from applefit.detect.match import match_pose_to_masks
from applefit.detect.model import MIRROR_MODES, YoloModel
from applefit.detect.preprocess import CHANNEL_ORDERS, LETTERBOX_MODES, check_image
from applefit.detect.tiles import Window, auto_grid, merge_window_masks, parse_tiles, paste, tile_windows, window_masks
from applefit.detect.verify import VerifyModel
from applefit.errors import ConfigError, InputError

#: The bundled demo models (trained on applefit.synth scenes; see MODEL_CARD.md there).
MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
BUNDLED_SEG = MODELS_DIR / "apple_seg.onnx"
BUNDLED_POSE = MODELS_DIR / "apple_pose.onnx"
BUNDLED_KEYPOINTS = MODELS_DIR / "apple_keypoints.onnx"
BUNDLED_VERIFY = MODELS_DIR / "apple_verify.onnx"
#: Where the keypoints come from (``detect.keypoints``).
KEYPOINT_SOURCES = ("auto", "crop", "pose")
#: Whether the apple verifier runs (``detect.verify``).
VERIFY_MODES = ("auto", "on", "off")


@dataclass(frozen=True, slots=True)
class DetectConfig:
    """Parameters of the detection (the ``detect:`` section of config/applefit.yaml)."""

    # ONNX files; "" = the bundled demo models. Relative paths are relative to the YAML file.
    seg_model: str = ""
    pose_model: str = ""
    # The top-down keypoint model (applefit.detect.keypoints); "" = the bundled one.
    keypoint_model: str = ""
    # Keypoints (stem axis) at all; false = masks only.
    use_pose: bool = True
    # Where keypoints come from: "crop" = the keypoint model on each detected apple's crop, "pose" =
    # the pose model's detections matched to the masks; "auto" = "pose" when pose_model names a model
    # of one's own (an ultralytics pose export), else "crop" (the bundled keypoint model).
    keypoints: str = "auto"
    # Run the keypoint model on each crop and on its mirror image and average the two (the flip test;
    # applefit.detect.keypoints.KeypointModel): one more crop per apple through the small network.
    # Off by default: it helps on synthetic frames but not on the real frames of `applefit bench real`
    # (docs/performance.md, "The stem in its cavity"); with it, keypoint_sigma_r 0.06 is its error.
    keypoint_flip: bool = False
    # Run the pose model in a second thread while the segmentation model runs (onnxruntime releases
    # the GIL): with a free core a frame costs the slower model, not both; where every core already
    # has work it gains nothing. False: one model after the other.
    parallel_models: bool = True
    # Input size for models exported with dynamic=True (0 = the size in the model's metadata);
    # fixed-size exports always run at their own size.
    imgsz: int = 0
    # Input shape of dynamic-shape exports: "auto" = the smallest stride-aligned rectangle around the
    # image scaled to imgsz, as ultralytics' predict does (rect=True: 640x480 at 640 stays 640x480);
    # "square" = pad to imgsz x imgsz. Fixed-size exports always take their own square.
    letterbox: str = "auto"
    # Masks resampled from the segmentation model's prototypes straight to the image's pixels
    # (ultralytics' retina_masks=True) instead of being made binary at the input size and scaled
    # up (ultralytics predict's default; false gives the same masks as it).
    retina_masks: bool = False
    # Also run the segmentation model on the image's left-right mirror image and merge the two
    # views (test-time augmentation, applefit.detect.decode.decode_segment_mirrored): a mask both
    # views find is made from both views' logits, and every score is the two views' mean (a view
    # that does not see the apple counting 0). "mean" keeps the detections whose score passes
    # conf; "union" also those one view alone scores above conf (more apples found per frame; the
    # tracker takes such a detection, scored under conf, as one that only extends a track);
    # "masks" keeps the image's own detections, boxes and scores and improves only their masks;
    # "off": one view, as ultralytics predict. Each merge costs a second segmentation pass.
    mirrored: str = "off"
    # Channel order of the images given to Detector.detect(): RealSense publishes rgb8.
    channels: str = "rgb"
    # Score and NMS IoU thresholds (ultralytics predict defaults: 0.25, 0.7).
    conf: float = 0.25
    iou: float = 0.7
    pose_conf: float = 0.25
    # Most detections kept per image after NMS (ultralytics predict default: 300).
    max_det: int = 300
    # A keypoint with a lower confidence is reported as not visible (confidence 0). The bundled
    # keypoint model's confidence is its probability that the keypoint is visible; ultralytics
    # draws pose keypoints from 0.5 too.
    kpt_conf: float = 0.5
    # Pose-to-mask matching: minimum box IoU, keypoint-on-mask tolerance in pixels.
    match_min_iou: float = 0.3
    match_near_px: int = 3
    # onnxruntime intra-op threads per model (0 = onnxruntime's default: all cores).
    threads: int = 0
    # 1-sigma error of a model mask's outline in image pixels; replaces geometry.mask_edge_sigma_px
    # (0.5, right for exact masks) for masks from the segmentation model, whose prototypes have a
    # stride of 4 model pixels (about 6 image pixels at 416 px input on 640x480, 4.4 at the bundled
    # model's 576): 3 px is half a 416 px model's prototype cell, not a value fitted to data.
    mask_edge_sigma_px: float = 3.0
    # 1-sigma image error of the keypoints as a share of the apple's image radius; replaces
    # geometry.keypoint_sigma_r (0, exact keypoints). The default is the bundled keypoint model's
    # validation error along one direction (0.06 with keypoint_flip; its crop spans 1.5 times the
    # mask's box; model card), not a value fitted to a bench.
    keypoint_sigma_r: float = 0.07
    # Images much larger than the model input (applefit.detect.tiles): "auto" cuts an image whose
    # side is over tile_max_scale x the segmentation model's input into the fewest overlapping
    # windows that each are not (a 640x480 or 848x480 frame is never cut: no extra cost), runs the
    # models on every window and on the whole image and merges the masks; "off" = the whole image
    # only; "COLSxROWS" (e.g. "3x2") a fixed grid. Neighbouring windows share tile_overlap of a window.
    tiles: str = "auto"
    tile_max_scale: float = 2.5
    tile_overlap: float = 0.2
    # The apple verifier (applefit.detect.verify): a second network looks at each mask's full-resolution
    # crop, and detections it gives a probability under verify_min of being one apple are dropped.
    # "auto" = on with the bundled segmentation model (the verifier was trained on that model's
    # mistakes), off with one's own; "on" / "off". verify_model "" = the bundled verifier.
    verify: str = "auto"
    verify_model: str = ""
    verify_min: float = 0.05
    # Pixels that two kept masks both claim go to one of them where depth or colour tells the two
    # objects apart (applefit.pipeline.split_overlaps, run by the Pipeline after the duplicates).
    split_overlaps: bool = True
    # Detections whose fitted sphere centers lie within the larger radius of each other are pieces of
    # one apple (a leaf across it): the Pipeline measures them once, on their joined mask
    # (applefit.pipeline.pieces, after the geometry).
    join_pieces: bool = True

    def __post_init__(self) -> None:
        parse_tiles(self.tiles)
        if self.keypoints not in KEYPOINT_SOURCES:
            raise ConfigError(f"detect.keypoints must be one of {KEYPOINT_SOURCES}, got {self.keypoints!r}")
        if not 0.0 <= self.tile_overlap <= 0.5 or self.tile_max_scale < 1.0:
            raise ConfigError("detect.tile_overlap must be in [0, 0.5] and detect.tile_max_scale >= 1, got "
                              f"{self.tile_overlap} and {self.tile_max_scale}")
        if self.channels not in CHANNEL_ORDERS:
            raise ConfigError(f"detect.channels must be one of {CHANNEL_ORDERS}, got {self.channels!r}")
        if self.letterbox not in LETTERBOX_MODES:
            raise ConfigError(f"detect.letterbox must be one of {LETTERBOX_MODES}, got {self.letterbox!r}")
        if self.mirrored not in MIRROR_MODES:
            raise ConfigError(f"detect.mirrored must be one of {MIRROR_MODES}, got {self.mirrored!r}")
        if self.verify not in VERIFY_MODES:
            raise ConfigError(f"detect.verify must be one of {VERIFY_MODES}, got {self.verify!r}")
        for name in ("conf", "iou", "pose_conf", "kpt_conf", "match_min_iou", "verify_min"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ConfigError(f"detect.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.imgsz < 0 or self.max_det < 1 or self.threads < 0 or self.match_near_px < 0:
            raise ConfigError("detect.imgsz, threads, match_near_px must be >= 0 and max_det >= 1")


@dataclass(slots=True)
class AppleDetections:
    """One frame's detections, one entry per segmented apple, in the same order everywhere.

    ``masks`` (N, H, W) bool; ``boxes`` (N, 4) xyxy pixels; ``scores`` (N,) segmentation
    scores; ``keypoints`` (N, 3, 3) u, v, confidence (rows stem, base_left, base_right; all
    zero where no pose detection matched, confidence 0 where a keypoint is below
    ``kpt_conf``); ``pose_index`` (N,) the matched pose detection (-1: none); ``apple_prob``
    (N,) the verifier's probability that each is one apple (None without a verifier).
    ``segmentation`` and ``pose`` are the raw decoded outputs of the two models (detections the
    verifier dropped included).
    """

    masks: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    keypoints: np.ndarray
    pose_index: np.ndarray
    apple_prob: np.ndarray | None = None
    segmentation: Detections | None = None
    pose: Detections | None = None

    def __len__(self) -> int:
        return len(self.scores)


class Detector:
    """RGB image -> apple masks and keypoints: segmentation and pose models (loaded once), matching.

    Build it with :meth:`from_config`, then call :meth:`detect` per image.
    """

    def __init__(self, seg_model: YoloModel, pose_model: YoloModel | None = None, *,
                 keypoint_model: KeypointModel | None = None, verify_model: VerifyModel | None = None,
                 config: DetectConfig | None = None) -> None:
        if seg_model.task != "segment":
            raise InputError(f"seg_model must be a segment model, got {seg_model.task!r}")
        if pose_model is not None and pose_model.task != "pose":
            raise InputError(f"pose_model must be a pose model, got {pose_model.task!r}")
        if pose_model is not None and keypoint_model is not None:
            raise InputError("give a pose_model or a keypoint_model, not both: keypoints come from one of them")
        self.seg_model = seg_model
        self.pose_model = pose_model
        self.keypoint_model = keypoint_model
        self.verify_model = verify_model
        self.config = config if config is not None else DetectConfig()
        self._pose_thread: ThreadPoolExecutor | None = None
        self._pose_lock = threading.Lock()  # detect() may run in several threads (applefit run)

    @classmethod
    def from_config(cls, path: str | Path | None = None, **overrides: Any) -> Detector:
        """Detector from the ``detect:`` section of a YAML file.

        ``path=None`` uses the package defaults and the bundled models; ``overrides`` replace
        single ``detect`` parameters (e.g. ``conf=0.4``). Relative model paths are relative to
        the YAML file.
        """
        cfg = load_detect_config(path, **overrides)
        base = Path(path).resolve().parent if path is not None else Path.cwd()
        seg = YoloModel(_model_path(cfg.seg_model, BUNDLED_SEG, base), task="segment", imgsz=cfg.imgsz or None,
                        threads=cfg.threads, letterbox=cfg.letterbox)
        pose = keypoints = None
        if cfg.use_pose and keypoint_source(cfg) == "pose":
            pose = YoloModel(_model_path(cfg.pose_model, BUNDLED_POSE, base), task="pose", imgsz=cfg.imgsz or None,
                             threads=cfg.threads, letterbox=cfg.letterbox)
        elif cfg.use_pose:
            keypoints = KeypointModel(_model_path(cfg.keypoint_model, BUNDLED_KEYPOINTS, base), threads=cfg.threads,
                                      flip=cfg.keypoint_flip)
        verify = None
        if cfg.verify == "on" or (cfg.verify == "auto" and not cfg.seg_model):
            verify = VerifyModel(_model_path(cfg.verify_model, BUNDLED_VERIFY, base), threads=cfg.threads)
        return cls(seg, pose, keypoint_model=keypoints, verify_model=verify, config=cfg)

    def detect(self, rgb: np.ndarray, *, conf: float | None = None) -> AppleDetections:
        """Masks and keypoints of the apples in ``rgb`` ((H, W, 3) uint8 in ``config.channels`` order).

        ``conf``: the segmentation score threshold for this call (default ``config.conf``).
        An image much larger than the model input is also cut into windows (``config.tiles``);
        then ``pose`` holds every window's pose detections in image pixels, and ``pose_index``
        points into it. With a keypoint model the keypoints come from each mask's crop of the
        whole image (``pose`` None, ``pose_index`` -1).
        """
        check_image(rgb, name="rgb")
        windows = self.windows(rgb.shape[1], rgb.shape[0])
        conf = self.config.conf if conf is None else float(conf)
        if len(windows) == 1:
            found = self._detect_window(rgb, conf)
        else:
            parts = [self._detect_window(np.ascontiguousarray(rgb[y0:y1, x0:x1]), conf) for x0, y0, x1, y1 in windows]
            found = _merge_windows(parts, windows, rgb.shape[:2])
        cut = None
        if self.verify_model is not None:
            found, cut = self._verified(rgb, found)
        if self.keypoint_model is not None:
            if cut is None or self.verify_model is None or not self.keypoint_model.cuts_like(self.verify_model):
                cut = self.keypoint_model.cut(rgb, found.masks, channels=self.config.channels)
            found.keypoints = self._visible_only(self.keypoint_model.keypoints(*cut))
        return found

    def _verified(self, rgb: np.ndarray, found: AppleDetections) -> tuple[AppleDetections, tuple[np.ndarray, ...]]:
        """``found`` without the detections the verifier does not believe are apples, and the kept ones' crops
        and windows (the keypoint model's input too when it cuts alike: each crop is cut once)."""
        assert self.verify_model is not None
        crops, windows = self.verify_model.cut(rgb, found.masks, channels=self.config.channels)
        prob = self.verify_model.probabilities(crops)
        keep = prob >= self.config.verify_min
        kept = dataclasses.replace(found, masks=found.masks[keep], boxes=found.boxes[keep], scores=found.scores[keep],
                                   keypoints=found.keypoints[keep], pose_index=found.pose_index[keep],
                                   apple_prob=prob[keep])
        return kept, (crops[keep], windows[keep])

    def windows(self, width: int, height: int) -> list[Window]:
        """The windows :meth:`detect` runs the models on: the whole image first, then the tiles if any."""
        c = self.config
        whole: Window = (0, 0, width, height)
        grid = parse_tiles(c.tiles)
        if grid == "off":
            return [whole]
        if grid == "auto":
            grid = auto_grid(width, height, model_px=max(self.seg_model.info.imgsz), max_scale=c.tile_max_scale,
                             overlap=c.tile_overlap)
        if grid == (1, 1):
            return [whole]
        assert not isinstance(grid, str)
        return [whole, *tile_windows(width, height, grid, overlap=c.tile_overlap)]

    def _detect_window(self, rgb: np.ndarray, conf: float) -> AppleDetections:
        """The segmentation model (and the pose model, matched per mask) on one image or window."""
        c = self.config
        rect = c.letterbox == "auto"  # the config decides, also for models built outside from_config
        pose_model = self.pose_model
        pending: Future[Detections] | None = None
        if pose_model is not None and c.parallel_models:
            with self._pose_lock:
                if self._pose_thread is None:
                    self._pose_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="applefit-pose")
            pending = self._pose_thread.submit(pose_model.predict, rgb, channels=c.channels, conf=c.pose_conf,
                                               iou=c.iou, max_det=c.max_det, rect=rect)
        seg = self.seg_model.predict(rgb, channels=c.channels, conf=conf, iou=c.iou, max_det=c.max_det, rect=rect,
                                     retina_masks=c.retina_masks, mirrored=c.mirrored)
        assert seg.masks is not None  # a segment model always decodes masks
        n = len(seg)
        pose = None
        index = np.full(n, -1, dtype=np.int64)
        if pose_model is not None:
            pose = pending.result() if pending is not None else pose_model.predict(
                rgb, channels=c.channels, conf=c.pose_conf, iou=c.iou, max_det=c.max_det, rect=rect)
            assert pose.keypoints is not None  # a pose model always decodes keypoints
            index = match_pose_to_masks(seg.boxes, seg.masks, pose.boxes, pose.keypoints, min_iou=c.match_min_iou,
                                        kpt_conf=c.kpt_conf, near_px=c.match_near_px)
        return AppleDetections(masks=np.asarray(seg.masks, dtype=bool).reshape(n, *rgb.shape[:2]),
                               boxes=np.asarray(seg.boxes, dtype=float).reshape(n, 4),
                               scores=np.asarray(seg.scores, dtype=float).reshape(n),
                               keypoints=self._keypoints_per_mask(n, pose, index), pose_index=index,
                               segmentation=seg, pose=pose)

    def _keypoints_per_mask(self, n_masks: int, pose: Detections | None, index: np.ndarray) -> np.ndarray:
        """(N, 3, 3) keypoints per mask in the pinned layout (confidence 0 = not visible / unmatched)."""
        out = np.zeros((n_masks, 3, 3))
        if pose is None or pose.keypoints is None or n_masks == 0:
            return out
        matched = index >= 0
        kp = pose.keypoints[index[matched]].astype(float)
        if kp.shape[1] != 3:
            raise InputError(f"the pose model has {kp.shape[1]} keypoints; applefit needs 3 (stem, base_left, "
                             "base_right)")
        out[matched] = self._visible_only(kp)
        return out

    def _visible_only(self, keypoints: np.ndarray) -> np.ndarray:
        """``keypoints`` (N, K, 3) with confidences under ``kpt_conf`` set to 0 (not visible)."""
        keypoints[..., 2] = np.where(keypoints[..., 2] >= self.config.kpt_conf, keypoints[..., 2], 0.0)
        return keypoints


def _merge_windows(parts: list[AppleDetections], windows: list[Window], shape: tuple[int, int]) -> AppleDetections:
    """One image's detections from its windows' (``windows[0]`` the whole image): cut masks and duplicates dropped."""
    height, width = shape
    candidates = []
    for w, (part, (x0, y0, x1, y1)) in enumerate(zip(parts, windows, strict=True)):
        inner = (x0 > 0, y0 > 0, x1 < width, y1 < height) if w else (False, False, False, False)
        candidates += window_masks(w, (x0, y0), part.masks, part.scores, inner=inner)
    kept = merge_window_masks(candidates)
    n = len(kept)
    origins = np.array([w[:2] for w in windows], dtype=float)  # (windows, 2): u, v of each window's corner
    win = np.array([k.window for k in kept], dtype=np.int64)
    picked = [(parts[k.window], k.index) for k in kept]
    boxes = np.array([p.boxes[i] for p, i in picked]).reshape(n, 4) + np.tile(origins[win], 2)
    scores = np.array([k.score for k in kept], dtype=float)
    classes = np.array([p.segmentation.classes[i] if p.segmentation is not None else 0 for p, i in picked],
                       dtype=np.int64)
    keypoints = np.array([p.keypoints[i] for p, i in picked]).reshape(n, 3, 3)
    pose_index = np.array([p.pose_index[i] for p, i in picked], dtype=np.int64)
    matched = pose_index >= 0
    keypoints[matched, :, :2] += origins[win[matched], None, :]
    pose = None
    if all(p.pose is not None for p in parts):
        shifted = [_shifted(p.pose, o) for p, o in zip(parts, origins, strict=True) if p.pose is not None]
        first = np.cumsum([0] + [len(d) for d in shifted])[:-1]
        pose_index = np.where(matched, pose_index + first[win], -1)
        pose = Detections(boxes=np.concatenate([d.boxes for d in shifted]),
                          scores=np.concatenate([d.scores for d in shifted]),
                          classes=np.concatenate([d.classes for d in shifted]),
                          keypoints=np.concatenate([d.keypoints for d in shifted if d.keypoints is not None]))
    masks = paste(kept, shape)
    return AppleDetections(masks=masks, boxes=boxes, scores=scores, keypoints=keypoints, pose_index=pose_index,
                           segmentation=Detections(boxes=boxes, scores=scores, classes=classes, masks=masks),
                           pose=pose)


def _shifted(found: Detections, origin: np.ndarray) -> Detections:
    """A window's box and keypoint detections in image pixels (``origin``: the window's corner u, v)."""
    keypoints = None if found.keypoints is None else found.keypoints + np.r_[origin, 0.0]
    return Detections(boxes=found.boxes + np.tile(origin, 2), scores=found.scores, classes=found.classes,
                      keypoints=keypoints)


def keypoint_source(cfg: DetectConfig) -> str:
    """``detect.keypoints`` resolved: "pose" or "crop" (see :class:`DetectConfig`)."""
    if cfg.keypoints != "auto":
        return cfg.keypoints
    return "pose" if cfg.pose_model else "crop"


def load_detect_config(path: str | Path | None = None, **overrides: Any) -> DetectConfig:
    """The ``detect:`` section of a YAML file (defaults if ``path`` is None) with single parameters replaced."""
    cfg = load_section(DetectConfig, "detect", path)
    if overrides:
        try:
            cfg = dataclasses.replace(cfg, **overrides)
        except TypeError as exc:
            raise ConfigError(f"unknown detect parameter: {exc}") from None
    return cfg


def _model_path(value: str, default: Path, base: Path) -> Path:
    if not value:
        return default
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


__all__ = ["BUNDLED_KEYPOINTS", "BUNDLED_POSE", "BUNDLED_SEG", "BUNDLED_VERIFY", "KEYPOINT_SOURCES", "VERIFY_MODES",
           "AppleDetections", "DetectConfig", "Detector", "keypoint_source", "load_detect_config"]
