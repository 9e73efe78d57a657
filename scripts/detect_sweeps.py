#!/usr/bin/env python3
"""Threshold sweeps of the bundled models on held-out synthetic frames (seeds 200000+), for the model card.

1. segmentation recall / precision of apples >= 30 % visible against the score threshold (200 frames);
2. keypoint confidence as a visibility test: medians, precision / recall per threshold, AUC (100 frames);
3. the 3D axis from the model's keypoints against ``detect.kpt_conf`` (80 frames, apples 0.3-1.0 m,
   at least 50 % visible, found with mask IoU >= 0.5).

    .venv/bin/python scripts/detect_sweeps.py [--seg SEG.onnx] [--pose POSE.onnx]   (default: the bundled models)
"""
import argparse
import os

import numpy as np

from applefit.detect.model import YoloModel
from applefit.detect.evaluate import RecallStats, greedy_match
from applefit.detect.decode import Detections, box_iou
from applefit.detect.labels import mask_boxes, keep_instances
from applefit.synth import render_frame
from applefit.detect.pipeline import BUNDLED_POSE, BUNDLED_SEG
ap = argparse.ArgumentParser()
ap.add_argument("--seg", default=str(BUNDLED_SEG))
ap.add_argument("--pose", default=str(BUNDLED_POSE))
args = ap.parse_args()
seg = YoloModel(args.seg, task="segment")
pose = YoloModel(args.pose, task="pose")
confs = [0.05, 0.1, 0.15, 0.2, 0.25]
stats = {c: RecallStats() for c in confs}
vis_rows = []
miss = []
for i in range(200):
    f = render_frame(200000 + i)
    vis = np.array([a.visible_fraction for a in f.apples])
    d = seg.predict(f.rgb, conf=0.05)
    for c in confs:
        k = d.scores >= c
        stats[c].add(Detections(boxes=d.boxes[k], scores=d.scores[k], classes=d.classes[k], masks=d.masks[k]), f.masks, vis)
    if i < 100:
        p = pose.predict(f.rgb, conf=0.25)
        lab = keep_instances(f.masks, vis)
        gb = mask_boxes(f.masks)
        gi = np.nonzero(lab)[0]
        if len(p) and len(gi):
            m = greedy_match(box_iou(gb[gi], p.boxes), 0.5)
            for g, dd in zip(gi[m >= 0], m[m >= 0]):
                kp = f.keypoints[g]
                inside = (kp[:, 0] >= 0) & (kp[:, 0] < 640) & (kp[:, 1] >= 0) & (kp[:, 1] < 480)
                for j in range(3):
                    vis_rows.append((j, float((kp[j, 2] > 0) and inside[j]), float(p.keypoints[dd, j, 2]), float(np.linalg.norm(p.keypoints[dd, j, :2] - kp[j, :2]))))
for c in confs:
    s = stats[c]; print(f"conf {c}: box recall {s.box_recall:.3f} mask recall {s.mask_recall:.3f} precision {s.precision:.3f} n {s.n_truth}")
a = np.array(vis_rows)
t, pc = a[:, 1] > 0, a[:, 2]
print("visible frac", t.mean(), "n", len(a))
for j, name in enumerate(["stem", "base_l", "base_r"]):
    sel = a[:, 0] == j
    print(name, "conf visible median", np.median(pc[sel & t]), "hidden median", np.median(pc[sel & ~t]))
for th in [0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]:
    pr = pc >= th
    print(f"kpt_conf {th}: precision {(t & pr).sum() / max(pr.sum(), 1):.3f} recall {(t & pr).sum() / t.sum():.3f}")
# AUC
from scipy.stats import mannwhitneyu
u = mannwhitneyu(pc[t], pc[~t]).statistic / (t.sum() * (~t).sum()); print("AUC", u)

# --- 3D axis against kpt_conf
from applefit.detect import Pipeline
from applefit.detect.evaluate import mask_iou, greedy_match
frames = [render_frame(200000 + i) for i in range(80)]
for th in [0.3, 0.4, 0.45, 0.5]:
    p = Pipeline.from_config(seg_model=os.path.abspath(args.seg), pose_model=os.path.abspath(args.pose), kpt_conf=th)
    errs, n_near, n_axis, status = [], 0, 0, {}
    for f in frames:
        r = p.process(f.rgb, f.depth, f.intrinsics)
        if not len(r.apples): continue
        m = greedy_match(mask_iou(f.masks, r.masks), 0.5)
        for g, d in enumerate(m):
            t = f.apples[g]
            if d < 0 or not (0.3 <= np.linalg.norm(t.center) <= 1.0) or t.visible_fraction < 0.5: continue
            n_near += 1
            a = r.apples[d]
            status[a.axis_status] = status.get(a.axis_status, 0) + 1
            if a.axis is not None and np.all(np.isfinite(a.axis)):
                n_axis += 1
                errs.append(np.degrees(np.arccos(np.clip(np.dot(a.axis, t.axis), -1, 1))))
    e = np.array(errs)
    print(f"kpt_conf {th}: apples {n_near}, with axis {n_axis}, median axis err {np.median(e) if len(e) else float('nan'):.1f} deg, p75 {np.percentile(e,75) if len(e) else float('nan'):.1f}, status {status}")
