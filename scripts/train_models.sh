#!/usr/bin/env bash
# Train the two bundled demo models on the CPU and export them to ONNX (applefit/models/).
# Needs .venv-train (see applefit/models/MODEL_CARD.md). Each training step's wall-time budget
# (hours) is an argument; the defaults are below.
#
#   1. segmentation from scratch (yolov8n-seg.yaml, 320 px) on set A
#   2. pose (yolov8n-pose.yaml, 320 px) on set B, initialised from the segmentation model's
#      backbone, neck and box head (same layers; only the mask/keypoint branch differs)
#   3. segmentation fine-tuned at 416 px on sets B + C (lower lr, no warm-up): more pixels per
#      distant apple, and scenes rendered independently of step 1
#   4. sets D and E: more scenes for the pose model
#   5. segmentation fine-tuned again at 480 px on A + B + C
#   6. pose fine-tuned at 416 px on C + D + E (current keypoint-visibility labels), exported at 320 px
#   7. segmentation fine-tuned a third time at 416 px on A-E, exported dynamic at 576 px (24 Dec 2026; 416 px
#      before: MODEL_CARD.md, "Input size")
#   8. held-out evaluation on set T (ultralytics val + applefit's COCO-style AP and recall, ONNX)
#   9. the top-down keypoint model on apple crops (applefit train keypoint-data / keypoints; the next run resumes
#      from applefit/training/checkpoints/apple_keypoints.pt with --resume)
#  10. the apple verifier on the crops of the segmentation model's own detections (applefit train verify-data /
#      verify; the next run resumes from applefit/training/checkpoints/apple_verify.pt with --resume). Retrain it
#      whenever the segmentation model changes: it learns that model's mistakes.
#
# The shipped ONNX files are segmentation stage 4 (apple_seg_ft3, step 7) and pose stage 2 (apple_pose_ft,
# step 6). Their .pt weights were lost (runs/ is not kept); scripts/recover_checkpoints.py rebuilt them from the
# ONNX files (same detections, see MODEL_CARD.md) as applefit/training/checkpoints/apple_seg.pt and apple_pose.pt,
# which are committed. The NEXT training stage resumes from those two files, not from scratch:
#
#   nice -n 5 .venv-train/bin/python -m applefit train fit --task segment --data DATA.yaml --imgsz 416 --hours H \
#       --model applefit/training/checkpoints/apple_seg.pt --name apple_seg_ft4 --lr0 0.0007 --warmup-epochs 0
#   nice -n 5 .venv-train/bin/python -m applefit train fit --task pose --data DATA.yaml --imgsz 416 --hours H \
#       --model applefit/training/checkpoints/apple_pose.pt --name apple_pose_ft2 --lr0 0.001 --warmup-epochs 0
#
# and commits its own best.pt there when it ships. Running this whole script instead repeats stages 1-8 from scratch.
#
# Usage: scripts/train_models.sh [SEG_HOURS] [POSE_HOURS] [SEG_FT_HOURS] [SEG_FT2_HOURS] [POSE_FT_HOURS] [SEG_FT3_HOURS]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv-train/bin/python}
SEG_HOURS=${1:-0.58}
POSE_HOURS=${2:-0.33}
FT_HOURS=${3:-0.42}
FT2_HOURS=${4:-1.75}
POSE_FT_HOURS=${5:-1.65}
FT3_HOURS=${6:-2.0}
A=datasets/apples
B=datasets/apples2
C=datasets/apples3
D=datasets/apples4
E=datasets/apples5
T=datasets/test
data() { [ -f "$1/segment.yaml" ] || nice -n 5 "$PY" -m applefit train data --root "$@" --jobs 2; }
data "$A" --train 1200 --val 100 --test 200
data "$B" --train 1200 --val 100 --seed-offset 2000
data "$C" --train 600 --val 0 --seed-offset 4000
data "$D" --train 600 --val 60 --seed-offset 6000
data "$E" --train 1200 --val 0 --seed-offset 7000
data "$T" --train 0 --val 0 --test 200
mkdir -p "$T/segment/images/val" "$T/pose/images/val"  # ultralytics wants a val entry; eval uses split=test
cat > datasets/seg_abc.yaml <<YAML
path: $(pwd)/datasets
train: [apples/segment/images/train, apples2/segment/images/train, apples3/segment/images/train]
val: apples2/segment/images/val
names:
  0: apple
YAML
cat > datasets/pose_new.yaml <<YAML
path: $(pwd)/datasets
train: [apples3/pose/images/train, apples4/pose/images/train, apples5/pose/images/train]
val: apples4/pose/images/val
kpt_shape: [3, 3]
flip_idx: [0, 2, 1]
kpt_names:
  0: [stem, base_left, base_right]
names:
  0: apple
YAML
cat > datasets/seg_abcde.yaml <<YAML
path: $(pwd)/datasets
train: [apples/segment/images/train, apples2/segment/images/train, apples3/segment/images/train,
        apples4/segment/images/train, apples5/segment/images/train]
val: apples4/segment/images/val
names:
  0: apple
YAML
cat > datasets/seg_new.yaml <<YAML
path: $(pwd)/datasets
train: [apples2/segment/images/train, apples3/segment/images/train]
val: apples2/segment/images/val
names:
  0: apple
YAML
nice -n 5 "$PY" -m applefit train fit --task segment --root "$A" --imgsz 320 --hours "$SEG_HOURS"
nice -n 5 "$PY" -m applefit train fit --task pose --root "$B" --imgsz 320 --hours "$POSE_HOURS" \
    --init runs/train/apple_seg/weights/best.pt
nice -n 5 "$PY" -m applefit train fit --task segment --data datasets/seg_new.yaml --imgsz 416 --hours "$FT_HOURS" \
    --model runs/train/apple_seg/weights/best.pt --name apple_seg_ft --lr0 0.001 --warmup-epochs 0
nice -n 5 "$PY" -m applefit train fit --task segment --data datasets/seg_abc.yaml --imgsz 480 --hours "$FT2_HOURS" \
    --model runs/train/apple_seg_ft/weights/best.pt --name apple_seg_ft2 --lr0 0.001 --warmup-epochs 0
nice -n 5 "$PY" -m applefit train fit --task pose --data datasets/pose_new.yaml --imgsz 416 --hours "$POSE_FT_HOURS" \
    --model runs/train/apple_pose/weights/best.pt --name apple_pose_ft --lr0 0.001 --warmup-epochs 0
nice -n 5 "$PY" -m applefit train fit --task segment --data datasets/seg_abcde.yaml --imgsz 416 --hours "$FT3_HOURS" \
    --model runs/train/apple_seg_ft2/weights/best.pt --name apple_seg_ft3 --lr0 0.0007 --warmup-epochs 0
"$PY" -m applefit train export runs/train/apple_seg_ft3/weights/best.pt --imgsz 576 --dynamic --to applefit/models/apple_seg.onnx
"$PY" -m applefit train export runs/train/apple_pose_ft/weights/best.pt --imgsz 320 --to applefit/models/apple_pose.onnx
"$PY" -m applefit train eval --root "$T" --seg runs/train/apple_seg_ft3/weights/best.pt \
    --pose runs/train/apple_pose_ft/weights/best.pt --seg-imgsz 576 --pose-imgsz 320
# 9. the top-down keypoint model (plain torch, no ultralytics): crops of 8,000 + 300 frames, 24 epochs from scratch,
#    then 36 more on both crop sets from that checkpoint; the shipped applefit/models/apple_keypoints.onnx is the
#    second run's, its state dict applefit/training/checkpoints/apple_keypoints.pt (the next run's --resume).
K=datasets/keypoints
[ -f "$K/val.npz" ] || nice -n 5 "$PY" -m applefit train keypoint-data --out "$K/val.npz" --split val --frames 300 --jobs 2
[ -f "$K/train.npz" ] || nice -n 5 "$PY" -m applefit train keypoint-data --out "$K/train.npz" --frames 4000 --jobs 2
[ -f "$K/train2.npz" ] || nice -n 5 "$PY" -m applefit train keypoint-data --out "$K/train2.npz" --frames 4000 \
    --seed-offset 14000 --jobs 2
nice -n 5 "$PY" -m applefit train keypoints --data "$K/train.npz" --val "$K/val.npz" \
    --out runs/keypoints/stage1/apple_keypoints.onnx --epochs 24 --batch 256 --lr 3e-3
nice -n 5 "$PY" -m applefit train keypoints --data "$K/train.npz" "$K/train2.npz" --val "$K/val.npz" \
    --out runs/keypoints/stage2/apple_keypoints.onnx --epochs 36 --batch 256 --lr 2e-3 \
    --resume runs/keypoints/stage1/apple_keypoints.pt
cp runs/keypoints/stage2/apple_keypoints.onnx applefit/models/apple_keypoints.onnx
cp runs/keypoints/stage2/apple_keypoints.pt applefit/training/checkpoints/apple_keypoints.pt
# 10. the apple verifier (plain torch): the bundled segmentation model's detections (score >= 0.05) on 5,000 + 400
#     fresh frames, labelled one apple / not one apple against the truth; 12 epochs from scratch. The shipped
#     applefit/models/apple_verify.onnx is this run's, its state dict applefit/training/checkpoints/apple_verify.pt.
V=datasets/verify/v2
[ -f "$V/val.npz" ] || nice -n 5 "$PY" -m applefit train verify-data --out "$V/val.npz" --split val --frames 400 --jobs 2
[ -f "$V/train.npz" ] || nice -n 5 "$PY" -m applefit train verify-data --out "$V/train.npz" --frames 5000 --jobs 2
nice -n 5 "$PY" -m applefit train verify --data "$V/train.npz" --val "$V/val.npz" \
    --out runs/verify/v2/apple_verify.onnx --epochs 12
cp runs/verify/v2/apple_verify.onnx applefit/models/apple_verify.onnx
cp runs/verify/v2/apple_verify.pt applefit/training/checkpoints/apple_verify.pt
# 11. (experiment, not run by this script, not shipped) segmentation fine-tuned on tree-row views:
#     applefit train data --scenes treerow; the commands, the mix and its figures are in MODEL_CARD.md ("A tree-row
#     fine-tune"); its best.pt is applefit/training/checkpoints/apple_seg_treerow.pt, where a next stage starts.
