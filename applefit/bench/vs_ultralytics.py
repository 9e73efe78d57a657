"""``applefit bench detect --vs-ultralytics``: applefit's chain against ultralytics ``predict`` + the thesis step.

Both sides get the same 640x480 synthetic frames (RGB + aligned depth), interleaved frame by
frame so that the machine's state affects both alike, and the same ONNX files:

* **ultralytics + thesis** (what a user of the thesis's code runs): ``YOLO(onnx).predict``
  for the segmentation and the pose model (their defaults at the export's input size), then
  the thesis's per-apple step (ch. 5 and 7.3): each mask polygon rasterised at full
  resolution, OpenCV's minimum enclosing circle, median mask depth,
  ``rad = rad_px * Z / fx``, keypoints assigned to masks by box IoU, ``theta = atan2(dx, dy)``
  with y negated;
* **applefit** (``Pipeline.process``, its defaults): detection (the segmentation network,
  decoding, the apple verifier and the keypoint model on each apple's crop; with
  ``keypoint_path=None`` the pose model matched to the masks instead), duplicate masks
  dropped, and the whole geometry of every apple (outline refinement, sphere fit, circles,
  fusion, 3D axis).

Reported: the median ms per frame of each side and applefit's throughput relative to it
(ultralytics ms / applefit ms), first one step after the other, then over whole passes
through the frames as ``applefit run`` processes a bag (:func:`applefit.pipeline.detect_ahead`:
the next ``workers`` frames' detections in threads while this frame's geometry runs, numpy's
BLAS on one thread, one onnxruntime thread per model as ``applefit run`` opens them unless
``threads`` is set; the ultralytics side one frame after the other, as the thesis's node
does). The ROS node does not overlap them: it measures each frame as it arrives, for the
lowest latency, so the first figure is the node's. Needs
``ultralytics`` (the train venv, ``.venv-train``); applefit itself never imports it.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from applefit.detect import (
    BUNDLED_KEYPOINTS,
    BUNDLED_POSE,
    BUNDLED_SEG,
    BUNDLED_VERIFY,
    DetectConfig,
    YoloModel,
    box_iou,
)
from applefit.errors import AppleFitError
from applefit.geometry.circle import thesis_circle
from applefit.pipeline import DETECT_WORKERS, FrameProcessor, Pipeline, RGBDFrame, detect_ahead, one_blas_thread
from applefit.track import AppleTracker

#: Stamps of the bench frames for the tracker of the whole passes: a 15 fps camera.
FRAME_NS = 66_666_667


class ThesisChain:
    """ultralytics ``predict`` on both models, then the thesis's per-apple step."""

    def __init__(self, seg_path: Path, pose_path: Path, *, conf: float = 0.25) -> None:
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise AppleFitError("--vs-ultralytics needs ultralytics: run it in the train venv "
                                "(.venv-train/bin/applefit bench detect --vs-ultralytics)") from exc
        self.seg = YOLO(str(seg_path), task="segment")
        self.pose = YOLO(str(pose_path), task="pose")
        self.conf = conf
        # The export's input size, as applefit reads it from the metadata: predict's own default for
        # a dynamic-shape export is 640, which would give this side a larger input than applefit's.
        self.imgsz = {name: max(YoloModel(path, task=task, threads=1).info.imgsz)
                      for name, path, task in (("seg", seg_path, "segment"), ("pose", pose_path, "pose"))}

    def predict(self, bgr: np.ndarray) -> tuple[Any, Any]:
        """Both models' ultralytics results for one BGR image."""
        return (self.seg.predict(bgr, conf=self.conf, imgsz=self.imgsz["seg"], verbose=False)[0],
                self.pose.predict(bgr, conf=self.conf, imgsz=self.imgsz["pose"], verbose=False)[0])

    def measure(self, seg: Any, pose: Any, depth_m: np.ndarray, intrinsics: Any) -> list[dict[str, float]]:
        """The thesis's per-apple step on ultralytics' results; ``depth_m`` metres, NaN where invalid."""
        apples: list[dict[str, float]] = []
        if seg.masks is None or not len(seg.boxes):
            return apples
        seg_boxes = seg.boxes.xyxy.cpu().numpy()
        pose_boxes = pose.boxes.xyxy.cpu().numpy() if len(pose.boxes) else np.zeros((0, 4))
        kpts = pose.keypoints.data.cpu().numpy() if pose.keypoints is not None else np.zeros((0, 3, 3))
        owner = np.full(len(seg_boxes), -1)
        if len(pose_boxes):
            iou = box_iou(seg_boxes, pose_boxes)
            owner = np.where(iou.max(axis=1) > 0.3, iou.argmax(axis=1), -1)
        h, w = depth_m.shape
        for i, poly in enumerate(seg.masks.xy):
            if len(poly) < 3:
                continue
            mask = np.zeros((h, w), np.uint8)
            cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
            circle = thesis_circle(mask.astype(bool), depth_m, intrinsics)
            theta = math.nan
            if owner[i] >= 0:
                stem, left, right = kpts[owner[i]][:3, :2]
                base = (left + right) / 2.0
                theta = math.atan2(stem[0] - base[0], -(stem[1] - base[1]))
            apples.append({"radius_m": circle.radius_m, "theta_rad": theta})
        return apples


def compare(frames: list[Any], *, repeat: int, threads: int = 0, workers: int = DETECT_WORKERS,
            seg_path: Path = BUNDLED_SEG,
            pose_path: Path = BUNDLED_POSE, keypoint_path: Path | None = BUNDLED_KEYPOINTS,
            verify_path: Path | None = BUNDLED_VERIFY, mirrored: str = DetectConfig().mirrored) -> dict[str, Any]:
    """Time both chains on ``frames`` (synthetic frames: rgb, depth, intrinsics), interleaved; ms per frame.

    applefit's chain is its default: the keypoint model (``keypoint_path``; None: the pose
    model), the apple verifier (``verify_path``; None: none) and the mirrored view
    (``mirrored``: ``detect.mirrored``; "off" runs the segmentation network once, as ultralytics does).

    Each side is timed as a whole and in its two parts: detection (networks and decoding)
    and the per-apple step (the thesis's circle; applefit's geometry).
    """
    thesis = ThesisChain(seg_path, pose_path)
    pipe = _pipeline(threads, seg_path=seg_path, pose_path=pose_path, keypoint_path=keypoint_path,
                     verify_path=verify_path, mirrored=mirrored)
    # `applefit run` opens one onnxruntime thread per model (Pipeline.from_config): its two threads then
    # share the cores with the geometry instead of fighting it, so the whole passes use that setting.
    run_pipe = pipe if threads else _pipeline(1, seg_path=seg_path, pose_path=pose_path, keypoint_path=keypoint_path,
                                              verify_path=verify_path, mirrored=mirrored)
    inputs = [(np.ascontiguousarray(f.rgb[..., ::-1]), f.depth.astype(np.float64) * 0.001,
               RGBDFrame(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics, stamp_ns=k * FRAME_NS))
              for k, f in enumerate(frames)]
    times: dict[str, list[float]] = {k: [] for k in ("ultralytics_thesis", "ultralytics_predict", "thesis_step",
                                                     "applefit", "applefit_detect", "applefit_geometry")}
    counts = {"ultralytics_thesis": 0, "applefit": 0}
    for run in range(repeat + 1):  # run 0 warms up: first calls build sessions and caches
        for bgr, depth_m, frame in inputs:
            t0 = time.perf_counter()
            seg, pose = thesis.predict(bgr)
            t1 = time.perf_counter()
            # The thesis's node converts depth to metres with invalid pixels masked, per frame.
            n_thesis = len(thesis.measure(seg, pose, np.where(depth_m > 0, depth_m, np.nan), frame.intrinsics))
            t2 = time.perf_counter()
            found = pipe.detect(frame)
            t3 = time.perf_counter()
            n_ours = len(pipe.estimate(frame, found).apples)
            t4 = time.perf_counter()
            if run == 0:
                continue
            for key, dt in (("ultralytics_thesis", t2 - t0), ("ultralytics_predict", t1 - t0), ("thesis_step", t2 - t1),
                            ("applefit", t4 - t2), ("applefit_detect", t3 - t2), ("applefit_geometry", t4 - t3)):
                times[key].append(dt)
            counts["ultralytics_thesis"] += n_thesis
            counts["applefit"] += n_ours
    ms = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    runs = repeat * len(inputs)
    # Throughput as `applefit run` processes a bag: the next frame's detection overlaps this frame's
    # geometry (two threads); ultralytics + the thesis step one frame after the other, as its node does.
    passes: dict[str, list[float]] = {"ultralytics_thesis": [], "applefit_overlapped": []}
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        for bgr, depth_m, frame in inputs:
            seg, pose = thesis.predict(bgr)
            thesis.measure(seg, pose, np.where(depth_m > 0, depth_m, np.nan), frame.intrinsics)
        passes["ultralytics_thesis"].append((time.perf_counter() - t0) / len(inputs))
        passes["applefit_overlapped"].append(_overlapped(run_pipe, [f for _, _, f in inputs], workers=workers)
                                             / len(inputs))
    overlapped = {k: 1e3 * float(np.median(v)) for k, v in passes.items()}
    return {"frames": len(inputs), "repeat": repeat, "threads": threads, "run_threads": threads or 1,
            "mirrored": mirrored, "workers": workers, "median_ms": ms,
            "apples_per_frame": {k: v / runs for k, v in counts.items()},
            "throughput_ratio": ms["ultralytics_thesis"] / ms["applefit"],
            "overlapped_ms_per_frame": overlapped,
            "overlapped_throughput_ratio": overlapped["ultralytics_thesis"] / overlapped["applefit_overlapped"]}


def _pipeline(threads: int, *, seg_path: Path, pose_path: Path, keypoint_path: Path | None,
              verify_path: Path | None, mirrored: str = DetectConfig().mirrored) -> Pipeline:
    """applefit's chain as ``Pipeline.from_config`` builds it (as ``applefit run`` does) on these ONNX files,
    with ``threads`` onnxruntime threads per model (0: all cores)."""
    models: dict[str, str] = {"seg_model": str(seg_path)}
    if keypoint_path is not None:
        models |= {"keypoints": "crop", "keypoint_model": str(keypoint_path)}
    else:
        models |= {"keypoints": "pose", "pose_model": str(pose_path)}
    models |= {"verify": "on", "verify_model": str(verify_path)} if verify_path is not None else {"verify": "off"}
    return Pipeline.from_config(threads=threads, mirrored=mirrored, **models)


def _overlapped(pipe: Pipeline, frames: list[RGBDFrame], *, workers: int) -> float:
    """Seconds for ``frames`` as ``applefit run`` processes a bag: ``workers`` detections ahead of the
    geometry and the tracker (its :class:`~applefit.pipeline.FrameProcessor`, a fresh tracker each pass)."""
    processor = FrameProcessor(pipe, AppleTracker())
    with one_blas_thread():
        t0 = time.perf_counter()
        for frame, found in detect_ahead(processor.detect, frames, workers=workers):
            processor(frame, found)
        return time.perf_counter() - t0


def print_comparison(result: dict[str, Any]) -> None:
    ms, n = result["median_ms"], result["apples_per_frame"]
    print(f"applefit against ultralytics predict + the thesis step, {result['frames']} frames x {result['repeat']} "
          f"runs, interleaved (median ms per 640x480 frame):")
    print(f"  ultralytics predict (seg + pose) + thesis circle: {ms['ultralytics_thesis']:7.1f} ms "
          f"(predict {ms['ultralytics_predict']:.1f} + circle {ms['thesis_step']:.1f}), "
          f"{n['ultralytics_thesis']:.1f} apples a frame")
    print(f"  applefit Pipeline.process (detection + geometry; detect.mirrored: {result['mirrored']}): "
          f"{ms['applefit']:7.1f} ms "
          f"(detection {ms['applefit_detect']:.1f} + geometry {ms['applefit_geometry']:.1f}), "
          f"{n['applefit']:.1f} apples a frame")
    print(f"  applefit throughput: {result['throughput_ratio']:.2f}x, one step after the other")
    over = result["overlapped_ms_per_frame"]
    print(f"  whole passes over the frames, as `applefit run` processes a bag (detection, geometry and tracking; "
          f"{result['workers']} detection thread(s) ahead of this frame's geometry, {result['run_threads']} "
          f"onnxruntime thread(s) per model, BLAS on one thread): "
          f"ultralytics + thesis {over['ultralytics_thesis']:.1f} ms "
          f"a frame, applefit {over['applefit_overlapped']:.1f} ms a frame: "
          f"{result['overlapped_throughput_ratio']:.2f}x (target >= 1.2x)")
