#!/usr/bin/env python3
"""The README's pictures, measured: an annotated demo frame, a real frame measured by the bundled models, and the
diameter error of the thesis circle against applefit's recommended estimate per mask source.

    .venv/bin/python scripts/readme_figures.py [--out docs/images] [--seed 880000] [--cache DIR]

Writes ``demo_frame.jpg`` (``applefit demo``'s annotated frame 30), ``real_frame.jpg`` (when
../shared/data/grap_akfruitdata or $APPLEFIT_AKFRUIT_DATA is there: the first AKFruitData frame through the whole
chain, the detections matched to a caliper-measured apple drawn) and ``accuracy.png`` (``applefit bench accuracy
--seed S`` with ground-truth, the bundled models' and perturbed masks), and prints the numbers drawn.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from applefit.viz import annotate, save_image

ROOT = Path(__file__).resolve().parent.parent
APPLEFIT = [sys.executable, "-m", "applefit"]
#: (bench accuracy --masks, --perturb, bar label)
SOURCES = [("gt", None, "ground-truth\nmasks"), ("model", None, "the bundled\nmodels' masks"),
           ("perturbed", "dilate2", "ground truth\ndilated 2 px"), ("perturbed", "erode2", "ground truth\neroded 2 px")]
BINS = ["0.3-1.0 m", "1.0-2.0 m"]
METHODS = [("circle", "thesis circle", "#999999"), ("recommended", "applefit recommended", "#d62728")]


def demo_frame(out: Path, work: Path) -> None:
    subprocess.run([*APPLEFIT, "demo", "--out", str(work / "demo")], check=True, stdout=subprocess.DEVNULL)
    shutil.copyfile(work / "demo" / "run" / "images" / "frame_000030.jpg", out / "demo_frame.jpg")
    print(f"demo_frame.jpg: applefit demo, frame 30 of {work / 'demo' / 'tree_row.mcap'}")


def real_frame(out: Path) -> None:
    from applefit.bench.akfruit import available, load_frames
    from applefit.pipeline import Pipeline, RGBDFrame, match_truth

    if not available():
        print("real_frame.jpg: skipped (no AKFruitData: ../shared/data/grap_akfruitdata or $APPLEFIT_AKFRUIT_DATA)")
        return
    frame = load_frames()[0]
    found = Pipeline.from_config(None).measure(RGBDFrame(rgb=frame.rgb, depth=frame.depth_mm,
                                                         intrinsics=frame.intrinsics, depth_scale=0.001))
    apples = frame.apples
    pairs = match_truth(frame.masks(apples), found.masks, min_iou=0.5)
    hit = [(o, j) for o, j in zip(apples, pairs, strict=True) if j is not None]
    img = annotate(frame.rgb, [found.apples[j] for _, j in hit], frame.intrinsics,
                   ids=[int(o.fruit_id) for o, _ in hit], masks=found.masks[[j for _, j in hit]])
    # The labelled trees fill the middle of the frame; crop to them at full resolution.
    boxes = np.array([found.boxes[j] for _, j in hit])
    # Wide enough in x for the labels beside the outermost apples.
    h, w = img.shape[:2]
    x0, y0 = (boxes[:, :2].min(axis=0) - (170, 50)).clip(0).astype(int)
    x1, y1 = np.minimum(boxes[:, 2:].max(axis=0) + (170, 50), (w, h)).astype(int)
    crop = img[y0:y1, x0:x1]
    scale = min(1.0, 900.0 / crop.shape[1])  # a README-sized picture
    save_image(str(out / "real_frame.jpg"), cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA),
               quality=80)
    errors = [2e3 * found.apples[j].radius - o.diameter_mm for o, j in hit]
    print(f"real_frame.jpg: {frame.name}, {len(found)} detections, {len(hit)} of {len(apples)} labelled apples "
          f"matched (mask IoU >= 0.5), recommended diameter MAE {np.nanmean(np.abs(errors)):.2f} mm on them")


def accuracy(out: Path, work: Path, *, seed: int, cache: Path | None) -> None:
    results: dict[str, dict[str, Any]] = {}
    for masks, perturb, label in SOURCES:
        path = work / f"acc_{masks}_{perturb}.json"
        cmd = [*APPLEFIT, "bench", "accuracy", "--masks", masks, "--seed", str(seed), "--json", str(path)]
        cmd += ["--perturb", perturb] if perturb else []
        cmd += ["--cache", str(cache)] if cache else []
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        results[label] = json.loads(path.read_text())["runs"][perturb or masks]["tables"]["distance"]
    fig = Figure(figsize=(10.0, 3.9), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharey=True)
    x = np.arange(len(SOURCES))
    width = 0.38
    for ax, bin_name in zip(axes, BINS, strict=True):
        for k, (key, name, color) in enumerate(METHODS):
            mae = [results[label][bin_name]["methods"][key]["mae"] for *_, label in SOURCES]
            bars = ax.bar(x + (k - 0.5) * width, mae, width, label=name, color=color)
            ax.bar_label(bars, fmt="%.1f", fontsize=8)
            drawn = ", ".join(f"{label.replace(chr(10), ' ')} {m:.2f}"
                              for (*_, label), m in zip(SOURCES, mae, strict=True))
            print(f"accuracy.png {bin_name} {name}: {drawn} mm")
        ax.set_xticks(x, [label for *_, label in SOURCES], fontsize=8)
        ax.set_title(f"apples {bin_name} away, at least 50 % visible", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("diameter MAE (mm)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"applefit bench accuracy --seed {seed}: synthetic frames, D435 depth noise", fontsize=10)
    fig.savefig(out / "accuracy.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--seed", type=int, default=880_000, help="first frame seed of bench accuracy (default 880000)")
    ap.add_argument("--cache", type=Path, default=None, help="bench accuracy's rendered-frame cache")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="applefit_figures_") as tmp:
        work = Path(tmp)
        demo_frame(args.out, work)
        real_frame(args.out)
        accuracy(args.out, work, seed=args.seed, cache=args.cache)
    print(f"figures in {args.out}")


if __name__ == "__main__":
    main()
