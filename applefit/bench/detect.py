"""``applefit bench detect``: detection speed on this CPU with onnxruntime (and recall on synthetic frames).

Times, in ms per 640x480 frame (median over ``--repeat`` runs after a warm-up):

* each model's network alone (``session.run``) for every model file given (the bundled
  models by default; a dynamic-shape export at its own size, or at each ``--imgsz``), with the
  input the frame really gets (a dynamic export's rectangle: 576x448 for the bundled segmentation
  model on 640x480);
* preprocessing (letterbox + tensor) and post-processing alone (NMS, masks, keypoints,
  matching), on typical frames and on a frame with >= 20 apples in view;
* the keypoint model and the apple verifier on one frame's apples (crops, then one batched
  ``session.run``);
* the full detection (``Detector.detect``: segmentation, decoding, keypoints; also with the
  pose model instead of the keypoint model, in its own thread and after the segmentation) and the whole
  per-frame chain with the geometry (``Pipeline.process``: what the demo, ``applefit run``
  and the node run per frame).

``--vs-ultralytics`` instead compares the whole chain with ultralytics ``predict`` plus the
thesis's per-apple step on the same frames (:mod:`applefit.bench.vs_ultralytics`).

``--recall N`` also reports box/mask recall and precision on N held-out synthetic frames
(apples >= 30 % visible): of the segmentation model alone, and of the full detection with
the verifier.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import platform
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from applefit.detect import (
    BUNDLED_KEYPOINTS,
    BUNDLED_POSE,
    BUNDLED_SEG,
    BUNDLED_VERIFY,
    DetectConfig,
    Detector,
    KeypointModel,
    Letterbox,
    VerifyModel,
    YoloModel,
)
from applefit.detect.match import match_pose_to_masks
from applefit.detect.model import MIRROR_MODES
from applefit.detect.preprocess import to_input_tensor
from applefit.pipeline import DETECT_WORKERS, Pipeline

#: Seeds of the benchmark frames (held out: training uses 0-99999, validation 100000+, test 200000+).
BENCH_SEED = 400_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seg", type=Path, action="append", default=None,
                        help="segmentation ONNX model(s) to time (repeatable; default: bundled)")
    parser.add_argument("--pose", type=Path, action="append", default=None,
                        help="pose ONNX model(s) to time (repeatable; default: bundled; with --vs-ultralytics, "
                             "applefit's chain then takes its keypoints from it)")
    parser.add_argument("--keypoint-model", type=Path, default=None,
                        help="top-down keypoint ONNX model (default: bundled)")
    parser.add_argument("--verify-model", type=Path, default=None,
                        help="apple verifier ONNX model (default: bundled with the bundled segmentation model)")
    parser.add_argument("--no-verify", action="store_true", help="time the chain without the apple verifier")
    parser.add_argument("--mirrored", choices=MIRROR_MODES, default=DetectConfig().mirrored,
                        help="detect.mirrored of the timed chain: the segmentation model also on the mirror image "
                             f"(mean, union, masks) or on the image alone (off); default {DetectConfig().mirrored}; "
                             "the other one of off and mean is timed too")
    parser.add_argument("--imgsz", type=int, action="append", default=None,
                        help="input size(s) for dynamic-shape models (default: each model's own, from its metadata)")
    parser.add_argument("--frames", type=int, default=4, help="synthetic frames to cycle through (default 4)")
    parser.add_argument("--repeat", type=int, default=20, help="timed runs per measurement (default 20)")
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads (0 = all cores)")
    parser.add_argument("--recall", type=int, default=0, help="also measure recall on N synthetic frames")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    parser.add_argument("--vs-ultralytics", action="store_true",
                        help="only compare the whole chain with ultralytics predict + the thesis step, "
                             "interleaved on --frames frames x --repeat runs (needs ultralytics: the train venv)")
    parser.add_argument("--detect-workers", type=int, default=DETECT_WORKERS,
                        help="with --vs-ultralytics: frames detected at once in the whole passes, as "
                             "`applefit run --detect-workers` (default %(default)s)")


def _median_ms(fn: Callable[[], object], repeat: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def _frames(n: int) -> list[Any]:
    from applefit.synth import render_frame

    return [render_frame(BENCH_SEED + i) for i in range(n)]


def _crowded_frame(seg: YoloModel, min_apples: int = 20) -> tuple[Any, int]:
    """A synthetic 640x480 frame in which the model finds the most apples (first with >= min_apples)."""
    from applefit.synth import render_frame

    best, best_n = None, -1
    for i in range(12):
        f = render_frame(BENCH_SEED + 1000 + i, n_clusters=7, distance_range_m=(0.8, 1.6), leaf_density=0.4)
        n = len(seg.predict(f.rgb))
        if n > best_n:
            best, best_n = f, n
        if n >= min_apples:
            break
    return best, best_n


def _postprocess(seg: YoloModel, pose: YoloModel, cfg: DetectConfig, seg_raw: tuple[list[np.ndarray], Letterbox],
                 pose_raw: tuple[list[np.ndarray], Letterbox]) -> int:
    """Decode both models' raw outputs and match keypoints to masks, as Detector.detect does; returns the apples."""
    (rs, lbs), (rp, lbp) = seg_raw, pose_raw
    ds = seg.decode(rs, lbs, conf=cfg.conf, iou=cfg.iou, max_det=cfg.max_det)
    dp = pose.decode(rp, lbp, conf=cfg.pose_conf, iou=cfg.iou, max_det=cfg.max_det)
    assert ds.masks is not None  # a segmentation model always decodes masks
    assert dp.keypoints is not None  # a pose model always decodes keypoints
    match_pose_to_masks(ds.boxes, ds.masks, dp.boxes, dp.keypoints, min_iou=cfg.match_min_iou,
                        kpt_conf=cfg.kpt_conf, near_px=cfg.match_near_px)
    return len(ds)


def _verify_path(args: argparse.Namespace, seg_path: Path) -> Path | None:
    """The verifier to time: ``--verify-model``, else the bundled one with the bundled segmentation model."""
    if args.no_verify:
        return None
    if args.verify_model is not None:
        return Path(args.verify_model)
    return BUNDLED_VERIFY if Path(seg_path).resolve() == BUNDLED_SEG.resolve() else None


def run(args: argparse.Namespace) -> int:
    seg_paths = args.seg or [BUNDLED_SEG]
    pose_paths = args.pose or [BUNDLED_POSE]
    if args.vs_ultralytics:
        from applefit.bench.vs_ultralytics import compare, print_comparison

        result = compare(_frames(max(1, args.frames)), repeat=args.repeat, threads=args.threads,
                         workers=args.detect_workers,
                         seg_path=seg_paths[0], pose_path=pose_paths[0],
                         keypoint_path=None if args.pose else (args.keypoint_model or BUNDLED_KEYPOINTS),
                         verify_path=_verify_path(args, seg_paths[0]), mirrored=args.mirrored)
        print_comparison(result)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(result, indent=1))
        return 0
    sizes = args.imgsz  # None: each dynamic model at its own size
    frames = _frames(max(1, args.frames))
    out: dict[str, Any] = {"cpu": platform.processor() or platform.machine(), "threads": args.threads,
                           "repeat": args.repeat, "models": [], "postprocess": {}, "pipeline": {}}
    print(f"applefit bench detect: onnxruntime on {out['cpu']}, threads={args.threads or 'all'}, "
          f"median of {args.repeat} runs, 640x480 frames\n")

    print(f"{'model':42s} {'task':8s} {'input':>9s} {'network ms':>11s} {'preproc ms':>11s} {'decode ms':>10s}")
    for task, paths in (("segment", seg_paths), ("pose", pose_paths)):
        for path in paths:
            probe = YoloModel(path, task=task, threads=args.threads)
            for size in (sizes if probe.info.dynamic and sizes else [None]):
                m = probe if size is None else YoloModel(path, task=task, imgsz=size, threads=args.threads)
                rgb = frames[0].rgb
                lb = m.letterbox(rgb.shape[:2])
                x = to_input_tensor(rgb, lb)
                feed: dict[str, np.ndarray] = {m.session.get_inputs()[0].name: x.astype(m.info.input_dtype)}
                # The timed calls with their arguments bound (partial: no closure over the loop variables).
                net = _median_ms(partial(m.session.run, None, feed), args.repeat)
                pre = _median_ms(partial(to_input_tensor, rgb, lb), args.repeat)
                raw, _ = m.raw(rgb)
                dec = _median_ms(partial(m.decode, raw, lb), args.repeat)
                ih, iw = lb.input_shape
                print(f"{str(path)[-42:]:42s} {task:8s} {iw:4d}x{ih:<4d} {net:11.1f} {pre:11.2f} {dec:10.2f}")
                out["models"].append({"path": str(path), "task": task, "input": [ih, iw], "network_ms": net,
                                      "preprocess_ms": pre, "decode_ms": dec})

    cfg = DetectConfig(threads=args.threads, mirrored=args.mirrored)
    seg = YoloModel(seg_paths[0], task="segment", threads=args.threads)
    pose = YoloModel(pose_paths[0], task="pose", threads=args.threads)
    keypoints = KeypointModel(args.keypoint_model or BUNDLED_KEYPOINTS, threads=args.threads, flip=cfg.keypoint_flip)
    verify_path = _verify_path(args, seg_paths[0])
    verify = VerifyModel(verify_path, threads=args.threads) if verify_path is not None else None
    detector = Detector(seg, keypoint_model=keypoints, verify_model=verify, config=cfg)
    pose_detector = Detector(seg, pose, verify_model=verify, config=cfg)
    pipe = Pipeline(detector)

    masks = detector.detect(frames[0].rgb).masks
    print()
    for name, crop_model in (("keypoints", keypoints), ("verify", verify)):
        if crop_model is None:
            continue
        crops, _ = crop_model.cut(frames[0].rgb, masks)
        crop_ms = _median_ms(partial(crop_model.cut, frames[0].rgb, masks), args.repeat)
        net_ms = _median_ms(partial(crop_model.run, crops), args.repeat)
        print(f"{type(crop_model).__name__} {str(crop_model.path)[-42:]}, {len(masks)} apples of a typical frame: "
              f"crops {crop_ms:.2f} ms, network {net_ms:.2f} ms")
        out[name] = {"path": str(crop_model.path), "apples": len(masks), "crop_ms": crop_ms, "network_ms": net_ms}

    crowded, _ = _crowded_frame(seg)
    print(f"\npost-processing alone (decode both models + matching), {seg.info.imgsz[1]} px models:")
    for label, frame in (("typical frame", frames[0]), ("crowded frame", crowded)):
        post = partial(_postprocess, seg, pose, cfg, seg.raw(frame.rgb), pose.raw(frame.rgb))
        n = post()
        ms = _median_ms(post, args.repeat)
        print(f"  {label:16s} {n:3d} apples detected: {ms:6.2f} ms")
        out["postprocess"][label] = {"apples": n, "ms": ms}

    print("\nfull detection per 640x480 frame (Detector.detect: preprocessing, networks, decoding, keypoints):")
    detect_frames = itertools.cycle(frames)
    det_ms = _median_ms(lambda: detector.detect(next(detect_frames).rgb), args.repeat)
    print(f"  {det_ms:.1f} ms with the keypoint model{' and the verifier' if verify else ''} "
          f"(detect.mirrored: {args.mirrored}; target <= 150 ms)")
    other = Detector(seg, keypoint_model=keypoints, verify_model=verify,
                     config=dataclasses.replace(cfg, mirrored="off" if cfg.mirrored != "off" else "mean"))
    other_ms = _median_ms(lambda: other.detect(next(detect_frames).rgb), args.repeat)
    print(f"  {other_ms:.1f} ms with detect.mirrored: {other.config.mirrored}")
    out["pipeline_other_mirrored_detect_ms"] = other_ms
    pose_ms = _median_ms(lambda: pose_detector.detect(next(detect_frames).rgb), args.repeat)
    print(f"  {pose_ms:.1f} ms with the pose model instead (detect.keypoints: pose), in its own thread")
    # The pose model's own thread (detect.parallel_models) against one model after the other.
    one_after = Detector(seg, pose, config=dataclasses.replace(cfg, parallel_models=False))
    seq_ms = _median_ms(lambda: one_after.detect(next(detect_frames).rgb), args.repeat)
    print(f"  {seq_ms:.1f} ms with the pose model after the segmentation model (detect.parallel_models: false)")
    out["pipeline_pose_detect_ms"] = pose_ms
    out["pipeline_sequential_detect_ms"] = seq_ms
    process_frames = itertools.cycle(frames)

    def full() -> None:
        f = next(process_frames)
        pipe.process(f.rgb, f.depth, f.intrinsics)

    try:
        proc_ms = _median_ms(full, max(3, args.repeat // 4), warmup=1)
        print(f"  with geometry (Pipeline.process): {proc_ms:.1f} ms")
    except NotImplementedError:
        proc_ms = float("nan")
    out["pipeline"] = {"detect_ms": det_ms, "process_ms": proc_ms}

    if args.recall:
        from applefit.synth import render_frame
        from applefit.training.evaluate import evaluate_frames

        held_out = [render_frame(200_000 + k) for k in range(args.recall)]
        print(f"\nrecall and precision on {args.recall} held-out frames (seeds 200000+), apples >= 30 % visible:")
        out["recall"] = {}
        for name, model in (("segmentation model", seg), ("full detection", detector)):
            stats = evaluate_frames(model, held_out)
            print(f"  {name:18s} box recall {stats.box_recall:.3f}, mask recall {stats.mask_recall:.3f} of "
                  f"{stats.n_truth}; precision {stats.precision:.3f} ({stats.false_positives} of "
                  f"{stats.n_detections} detections on no apple)")
            out["recall"][name] = {"frames": args.recall, "n_truth": stats.n_truth, "box": stats.box_recall,
                                   "mask": stats.mask_recall, "precision": stats.precision}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
    return 0
