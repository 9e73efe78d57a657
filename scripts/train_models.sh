#!/usr/bin/env bash
# Train the two bundled demo models one after the other on the CPU and export them to ONNX.
# Usage: scripts/train_models.sh [SEG_HOURS] [POSE_HOURS]   (needs .venv-train, see applefit/models/MODEL_CARD.md)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv-train/bin/python}
SEG_HOURS=${1:-0.58}
POSE_HOURS=${2:-0.5}
ROOT=${ROOT:-datasets/apples}
[ -f "$ROOT/segment.yaml" ] || nice -n 5 "$PY" -m applefit train data --root "$ROOT" --train 1200 --val 100 --jobs 2
nice -n 5 "$PY" -m applefit train fit --task segment --root "$ROOT" --imgsz 320 --hours "$SEG_HOURS" \
    --export-to applefit/models/apple_seg.onnx
nice -n 5 "$PY" -m applefit train fit --task pose --root "$ROOT" --imgsz 320 --hours "$POSE_HOURS" \
    --export-to applefit/models/apple_pose.onnx
