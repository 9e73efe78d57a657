#!/usr/bin/env python3
"""Why the apples a bag's truth counts are missed, frame by frame (docs/performance.md, "Tracking and counting").

For every frame of each bag (written by ``applefit synth --bag`` or kept by ``applefit bench track --keep``) and
every apple its truth counts there (:func:`applefit.pipeline.truth.countable_truth`), the bundled segmentation
model runs at score 0.05 without the verifier, and the apple falls in the first of these that holds:

- ``found``: a detection the pipeline keeps (score >= ``detect.conf``, the verifier believes it, not dropped as a
  duplicate) covers it at mask IoU >= 0.5;
- ``no mask``: no detection overlaps it at mask IoU >= 0.3, even at score 0.05;
- ``score under conf``: the best-scoring detection overlapping it (IoU >= 0.3) scores under ``detect.conf``;
- ``verifier``: that detection is one the verifier rejects;
- ``duplicate``: it is dropped by the duplicate rule;
- ``weak overlap``: it is kept but overlaps the apple only at IoU 0.3-0.5.

    .venv/bin/python scripts/track_misses.py BAG.mcap [BAG.mcap ...]
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from applefit.bag import BagReader
from applefit.detect import BUNDLED_VERIFY, Detector, VerifyModel, load_detect_config
from applefit.pipeline import duplicate_masks
from applefit.pipeline.truth import countable_truth
from applefit.training.evaluate import mask_iou

CATEGORIES = ("found", "no mask", "score under conf", "verifier", "duplicate", "weak overlap")


def categorise(bag: Path, raw: Detector, verifier: VerifyModel, *, conf: float, verify_min: float) -> Counter[str]:
    counts: Counter[str] = Counter(dict.fromkeys(CATEGORIES, 0))
    for frame in BagReader(bag).frames():
        truth = frame.ground_truth
        if truth is None:
            raise SystemExit(f"{bag} has no ground truth")
        countable = set(countable_truth(truth))
        ids = [int(a.apple_id) for a in truth.apples]
        found = raw.detect(frame.rgb)
        n = len(found)
        if n:
            prob = verifier.predict(frame.rgb, found.masks)
            iou = mask_iou(found.masks, truth.masks())
            candidate = np.flatnonzero((found.scores >= conf) & (prob >= verify_min))
            kept = np.zeros(n, dtype=bool)
            if len(candidate):
                kept[candidate[duplicate_masks(found.masks[candidate], found.scores[candidate])]] = True
        for j, apple_id in enumerate(ids):
            if apple_id not in countable:
                continue
            if not n or iou[:, j].max() < 0.3:
                counts["no mask"] += 1
                continue
            if (kept & (iou[:, j] >= 0.5)).any():
                counts["found"] += 1
                continue
            best = int(np.argmax(np.where(iou[:, j] >= 0.3, found.scores, -1.0)))
            if found.scores[best] < conf:
                counts["score under conf"] += 1
            elif prob[best] < verify_min:
                counts["verifier"] += 1
            elif not kept[best]:
                counts["duplicate"] += 1
            else:
                counts["weak overlap"] += 1
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", type=Path, nargs="+")
    args = ap.parse_args()
    defaults = load_detect_config(None)
    raw = Detector.from_config(threads=1, verify="off", conf=0.05, use_pose=False)
    verifier = VerifyModel(BUNDLED_VERIFY, threads=1)
    for bag in args.bags:
        counts = categorise(bag, raw, verifier, conf=defaults.conf, verify_min=defaults.verify_min)
        total = sum(counts.values())
        print(f"{bag}: {total} apple-frames the truth counts; " + ", ".join(f"{c} {counts[c]}" for c in CATEGORIES))


if __name__ == "__main__":
    main()
