#!/usr/bin/env bash
# Train the two bundled demo models on the CPU and export them to ONNX (applefit/models/).
# Needs .venv-train (see applefit/models/MODEL_CARD.md). About 100 minutes on 2 shared cores.
#
#   1. segmentation from scratch (yolov8n-seg.yaml, 320 px) on set A
#   2. pose (yolov8n-pose.yaml, 320 px) on set B, initialised from the segmentation model's
#      backbone, neck and box head (same layers; only the mask/keypoint branch differs)
#   3. segmentation fine-tuned at 416 px on sets B + C (lower lr, no warm-up): more pixels per
#      distant apple, and scenes rendered independently of step 1
#   4. held-out evaluation (ultralytics val + applefit recall on the ONNX export)
#
# Usage: scripts/train_models.sh [SEG_HOURS] [POSE_HOURS] [SEG_FT_HOURS]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv-train/bin/python}
SEG_HOURS=${1:-0.58}
POSE_HOURS=${2:-0.33}
FT_HOURS=${3:-0.42}
A=datasets/apples
B=datasets/apples2
C=datasets/apples3
data() { [ -f "$1/segment.yaml" ] || nice -n 5 "$PY" -m applefit train data --root "$@" --jobs 2; }
data "$A" --train 1200 --val 100 --test 200
data "$B" --train 1200 --val 100 --seed-offset 2000
data "$C" --train 600 --val 0 --seed-offset 4000
cat > datasets/seg_new.yaml <<YAML
path: $(pwd)/datasets
train: [apples2/segment/images/train, apples3/segment/images/train]
val: apples2/segment/images/val
names:
  0: apple
YAML
nice -n 5 "$PY" -m applefit train fit --task segment --root "$A" --imgsz 320 --hours "$SEG_HOURS"
nice -n 5 "$PY" -m applefit train fit --task pose --root "$B" --imgsz 320 --hours "$POSE_HOURS" \
    --init runs/train/apple_seg/weights/best.pt --export-to applefit/models/apple_pose.onnx
nice -n 5 "$PY" -m applefit train fit --task segment --data datasets/seg_new.yaml --imgsz 416 --hours "$FT_HOURS" \
    --model runs/train/apple_seg/weights/best.pt --name apple_seg_ft --lr0 0.001 --warmup-epochs 0 \
    --export-to applefit/models/apple_seg.onnx
"$PY" -m applefit train eval --root "$A" --seg runs/train/apple_seg_ft/weights/best.pt \
    --pose runs/train/apple_pose/weights/best.pt --seg-imgsz 416 --pose-imgsz 320
