#!/usr/bin/env python3
"""Threshold sweeps of the detection models on held-out synthetic frames (seeds 200000+), for the model card.

1. segmentation recall / precision of apples >= 30 % visible against the score threshold (200 frames), and of
   the pipeline's detections at the defaults (verifier, duplicates dropped, pieces of one apple joined: what
   Pipeline.measure gives);
2. keypoint confidence as a visibility test: medians, precision / recall per threshold, AUC (100 frames);
3. the 3D axis from the model's keypoints against ``detect.kpt_conf`` (80 frames, apples 0.3-1.0 m,
   at least 50 % visible, found with mask IoU >= 0.5).

    .venv/bin/python scripts/detect_sweeps.py [--seg SEG.onnx] [--pose POSE.onnx | --keypoint-model KP.onnx]
        [--conf C] [--first-seed S --frames N]
    (default: the bundled segmentation and keypoint models; --pose: keypoints from that pose model; --conf: the
    pipeline's detect.conf; --first-seed 120000 --frames 400: the validation frames, where settings are chosen)
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import mannwhitneyu

from applefit.detect import BUNDLED_KEYPOINTS, BUNDLED_SEG, Detections, mask_boxes
from applefit.detect.decode import greedy_match
from applefit.detect.model import MIRROR_MODES
from applefit.pipeline import Pipeline, RGBDFrame
from applefit.synth import Frame, render_frame
from applefit.synth.perturb import check_colour_degradation, degrade_colour
from applefit.training.evaluate import RecallStats, mask_iou, matched_keypoints, whole_visible
from applefit.training.labels import keep_instances, visible_in_image

TEST_SEED = 200_000
SCORE_THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.25)
KPT_THRESHOLDS = (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
AXIS_KPT_THRESHOLDS = (0.3, 0.4, 0.45, 0.5, 0.6)


def held_out_frame(seed: int, colour: str | None = None) -> Frame:
    """The rendered frame of ``seed``, its colour image degraded by ``colour`` (applefit.synth.perturb) if given."""
    f = render_frame(seed)
    if colour is not None:
        f.rgb = degrade_colour(f.rgb, colour)
    return f


def recall_and_keypoints(pipe: Pipeline, n_frames: int = 200, n_pose_frames: int = 100, *,
                         first_seed: int = TEST_SEED, colour: str | None = None) -> None:
    stats = {c: RecallStats() for c in SCORE_THRESHOLDS}
    full = RecallStats()
    rows = []
    for i in range(n_frames):
        f = held_out_frame(first_seed + i, colour)
        # Pipeline.measure, not detect: the pieces of one apple are joined on their fitted spheres.
        found = pipe.measure(RGBDFrame(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics, depth_scale=f.depth_scale))
        full.add(Detections(boxes=found.boxes, scores=found.scores, classes=np.zeros(len(found), np.int64),
                            masks=found.masks), f.masks, whole_visible(f))
        vis = np.array([a.visible_fraction for a in f.apples])
        det = pipe.detector.seg_model.predict(f.rgb, conf=min(SCORE_THRESHOLDS))
        if det.masks is None:
            raise SystemExit(f"{pipe.detector.seg_model} is not a segmentation model (no masks)")
        for c, st in stats.items():
            k = det.scores >= c
            st.add(Detections(boxes=det.boxes[k], scores=det.scores[k], classes=det.classes[k], masks=det.masks[k]),
                   f.masks, whole_visible(f))
        if i < n_pose_frames and pipe.detector.keypoint_model is not None:
            rows.append(crop_keypoints(pipe, f, vis))
        elif i < n_pose_frames and pipe.detector.pose_model is not None:
            kp = np.asarray(f.keypoints, float).copy()
            h, w = f.masks.shape[1:]
            kp[..., 2] = visible_in_image(kp, w, h).astype(float)
            pose = pipe.detector.pose_model.predict(f.rgb, conf=0.25)
            rows.append(matched_keypoints(pose, kp, mask_boxes(f.masks), keep_instances(f.masks, vis), min_score=0.0))
    for c, st in stats.items():
        print(f"conf {c}: box recall {st.box_recall:.3f} mask recall {st.mask_recall:.3f} "
              f"precision {st.precision:.3f} n {st.n_truth}")
    print(f"pipeline detections (Pipeline.measure: conf {pipe.detector.config.conf}, verifier "
          f"{'on' if pipe.detector.verify_model is not None else 'off'}, duplicates dropped, pieces joined): "
          f"box recall "
          f"{full.box_recall:.3f} mask recall {full.mask_recall:.3f} precision {full.precision:.3f} "
          f"({full.false_positives} of {full.n_detections} on no apple's box) n {full.n_truth}, "
          f"median mask IoU {np.median(full.mask_ious):.3f}")
    a = np.concatenate(rows)
    visible, conf = a[:, 1] > 0, a[:, 2]
    print(f"keypoints {len(a)}, visible fraction {visible.mean():.3f}")
    for j, name in enumerate(("stem", "base_left", "base_right")):
        sel = a[:, 0] == j
        print(f"{name}: median confidence visible {np.median(conf[sel & visible]):.3f}, "
              f"hidden {np.median(conf[sel & ~visible]):.3f}")
    for th in KPT_THRESHOLDS:
        pred = conf >= th
        print(f"kpt_conf {th}: precision {(visible & pred).sum() / max(pred.sum(), 1):.3f} "
              f"recall {(visible & pred).sum() / visible.sum():.3f}")
    auc = mannwhitneyu(conf[visible], conf[~visible]).statistic / (visible.sum() * (~visible).sum())
    print(f"AUC {auc:.3f}")


def crop_keypoints(pipe: Pipeline, f: Frame, vis: np.ndarray) -> np.ndarray:
    """(n, 3) keypoint index, visible 1/0, confidence of the keypoint model on the detections matched to the
    labelled apples (mask IoU >= 0.5), with kpt_conf 0 so every confidence is seen."""
    detector = pipe.detector
    base = detector.config
    detector.config = dataclasses.replace(base, kpt_conf=0.0)
    try:
        found = detector.detect(f.rgb)
    finally:
        detector.config = base
    h, w = f.masks.shape[1:]
    truth = np.asarray(f.keypoints, float).copy()
    truth[..., 2] = visible_in_image(truth, w, h).astype(float)
    keep = keep_instances(f.masks, vis)
    out = []
    for t, d in enumerate(greedy_match(mask_iou(f.masks, found.masks), 0.5)):
        if d >= 0 and keep[t]:
            out += [(j, truth[t, j, 2], found.keypoints[d, j, 2]) for j in range(3)]
    return np.array(out, dtype=float).reshape(-1, 3)


def axis_against_kpt_conf(pipe: Pipeline, n_frames: int = 80, *, first_seed: int = TEST_SEED,
                          colour: str | None = None) -> None:
    frames = [held_out_frame(first_seed + i, colour) for i in range(n_frames)]
    detector = pipe.detector
    base = detector.config
    for th in AXIS_KPT_THRESHOLDS:
        detector.config = dataclasses.replace(base, kpt_conf=th)  # same loaded models, another threshold
        errors, n_near = [], 0
        status: dict[str, int] = {}
        for f in frames:
            r = pipe.process(f.rgb, f.depth, f.intrinsics)
            if not len(r.apples):
                continue
            for g, d in enumerate(greedy_match(mask_iou(f.masks, r.masks), 0.5)):
                truth = f.apples[g]
                if d < 0 or not 0.3 <= np.linalg.norm(truth.center) <= 1.0 or truth.whole_visible_fraction < 0.5:
                    continue
                n_near += 1
                est = r.apples[d]
                status[str(est.axis_status)] = status.get(str(est.axis_status), 0) + 1
                if est.axis is not None and np.all(np.isfinite(est.axis)):
                    errors.append(np.degrees(np.arccos(np.clip(np.dot(est.axis, truth.axis), -1, 1))))
        e = np.array(errors) if errors else np.full(1, np.nan)
        print(f"kpt_conf {th}: apples {n_near}, with axis {len(errors)}, median axis error {np.median(e):.1f} deg, "
              f"p75 {np.percentile(e, 75):.1f}, status {status}")
    detector.config = base


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seg", type=Path, default=BUNDLED_SEG)
    ap.add_argument("--pose", type=Path, default=None, help="an ultralytics pose model (default: the keypoint model)")
    ap.add_argument("--keypoint-model", type=Path, default=BUNDLED_KEYPOINTS)
    ap.add_argument("--verify", choices=("on", "off"), default="on", help="the apple verifier (default on)")
    ap.add_argument("--no-axis", action="store_true", help="skip the 3D axis sweep (3.)")
    ap.add_argument("--conf", type=float, default=None, help="the pipeline's detect.conf (default: its default)")
    ap.add_argument("--first-seed", type=int, default=TEST_SEED,
                    help=f"first frame seed (default {TEST_SEED}, the test frames; 120000: the validation frames)")
    ap.add_argument("--frames", type=int, default=200, help="frames for 1. (default 200)")
    ap.add_argument("--retina-masks", choices=("on", "off"), default=None,
                    help="detect.retina_masks (default: its default)")
    ap.add_argument("--mirrored", choices=MIRROR_MODES, default=None,
                    help="detect.mirrored (default: its default)")
    ap.add_argument("--colour", default=None, metavar="NAME",
                    help="degrade the frames' colour images: jpegQ (JPEG round trip at quality Q) or blurN (motion "
                         "blur over N px); applefit.synth.perturb")
    args = ap.parse_args()
    if args.colour is not None:
        check_colour_degradation(args.colour)
    overrides: dict[str, Any] = {} if args.conf is None else {"conf": args.conf}
    if args.retina_masks is not None:
        overrides["retina_masks"] = args.retina_masks == "on"
    if args.mirrored is not None:
        overrides["mirrored"] = args.mirrored
    if args.pose is not None:
        pipe = Pipeline.from_config(seg_model=str(args.seg.resolve()), pose_model=str(args.pose.resolve()),
                                    verify=args.verify, **overrides)
    else:
        pipe = Pipeline.from_config(seg_model=str(args.seg.resolve()), verify=args.verify,
                                    keypoint_model=str(args.keypoint_model.resolve()), **overrides)
    recall_and_keypoints(pipe, args.frames, first_seed=args.first_seed, colour=args.colour)
    if not args.no_axis:
        axis_against_kpt_conf(pipe, first_seed=args.first_seed, colour=args.colour)


if __name__ == "__main__":
    main()
