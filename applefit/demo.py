"""``applefit demo``: the whole chain on built-in synthetic data, offline.

1. Render a few single frames with exact ground truth and measure them with the
   ground-truth masks and keypoints (geometry alone), then with the bundled
   detection models (detection + geometry), printing both against the truth.
2. Write a synthetic ROS 2 bag (camera moving along a tree row), process it with
   ``applefit run`` (bundled models), and build the comparison report.
3. Print where every output is and the report's headline numbers.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from applefit.errors import AppleFitError
from applefit.estimate import estimate_apples
from applefit.pipeline import Pipeline, match_truth
from applefit.results import RADIUS_ATTRIBUTES, AppleEstimate
from applefit.synth import AppleTruth, render_frame, save_frame


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output directory (default: out/demo)")
    parser.add_argument("--frames", type=int, default=4, help="single synthetic frames to measure (default: 4)")
    parser.add_argument("--bag-frames", type=int, default=60, help="frames in the synthetic bag (default: 60)")
    parser.add_argument("--seed", type=int, default=2026, help="seed of all synthetic data (default: 2026)")
    parser.add_argument("--no-models", action="store_true",
                        help="use ground-truth masks everywhere (skips the detection models)")


def _errors_mm(apples: list[AppleEstimate], truths: list[AppleTruth], attr: str) -> np.ndarray:
    est = np.array([getattr(a, attr) for a in apples], dtype=float)
    true = np.array([t.radius for t in truths], dtype=float)
    err_mm: np.ndarray = 2000.0 * (est - true)  # diameter error
    return err_mm


def _print_table(title: str, rows: list[tuple[str, np.ndarray]]) -> None:
    print(f"\n{title}")
    print(f"  {'method':<12} {'n':>4} {'MAE mm':>8} {'bias mm':>8} {'RMSE mm':>8}")
    for name, err in rows:
        e = err[np.isfinite(err)]
        if e.size == 0:
            print(f"  {name:<12} {0:>4} {'-':>8} {'-':>8} {'-':>8}")
            continue
        print(f"  {name:<12} {e.size:>4} {np.mean(np.abs(e)):8.2f} {np.mean(e):8.2f} {np.sqrt(np.mean(e * e)):8.2f}")


def _single_frames(args: argparse.Namespace, out: Path, pipeline: Pipeline | None) -> None:
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    gt_apples, gt_truths, det_apples, det_truths = [], [], [], []
    n_true = n_found = 0
    print(f"\n== single frames ({args.frames}, seed {args.seed}) ==")
    print(f"  {'frame':>5} {'id':>3} {'dist m':>6} {'vis %':>5} {'true mm':>7} {'circle':>7} {'circ_pc':>7} "
          f"{'sphere':>7} {'recom':>7} {'model':>7}  status")
    for i in range(args.frames):
        frame = render_frame(args.seed + i)
        save_frame(frames_dir / f"frame_{i:03d}.npz", frame)
        apples = estimate_apples(frame.depth, frame.intrinsics, frame.masks, frame.keypoints, depth_scale=0.001)
        model_d = [float("nan")] * len(frame.apples)
        if pipeline is not None:
            result = pipeline.process(frame.rgb, frame.depth, frame.intrinsics, depth_scale=0.001)
            found = match_truth(frame.masks, result.masks, min_iou=0.5)  # per true apple
            for t, (truth, j) in enumerate(zip(frame.apples, found, strict=True)):
                if truth.whole_visible_fraction >= 0.3:
                    n_true += 1
                    n_found += j is not None
                if j is not None:
                    det_apples.append(result.apples[j])
                    det_truths.append(truth)
                    model_d[t] = 2000.0 * result.apples[j].radius
        for t, (a, truth) in enumerate(zip(apples, frame.apples, strict=True)):
            if truth.whole_visible_fraction < 0.3:
                continue  # the thesis's and applefit's targets are for apples at least 30 % visible
            gt_apples.append(a)
            gt_truths.append(truth)
            print(f"  {i:>5} {truth.apple_id:>3} {np.linalg.norm(truth.center):6.2f} "
                  f"{100 * truth.whole_visible_fraction:5.0f} {2000 * truth.radius:7.1f} {2000 * a.circle_radius:7.1f} "
                  f"{2000 * a.circle_pc_radius:7.1f} {2000 * a.sphere_radius:7.1f} {2000 * a.radius:7.1f} "
                  f"{model_d[t]:7.1f}  {a.status}")
    _print_table("diameter error, ground-truth masks and keypoints (apples >= 30 % visible)",
                 [(name, _errors_mm(gt_apples, gt_truths, attr)) for name, attr in RADIUS_ATTRIBUTES])
    if pipeline is not None:
        recall = n_found / n_true if n_true else float("nan")
        print(f"\ndetection recall (apples >= 30 % visible, mask IoU >= 0.5): {n_found}/{n_true} = {recall:.1%}")
        _print_table("diameter error, masks and keypoints from the bundled models (detected apples)",
                     [(name, _errors_mm(det_apples, det_truths, attr)) for name, attr in RADIUS_ATTRIBUTES])
    print(f"\nframes (npz + png + truth json): {frames_dir}")


def _load_pipeline(args: argparse.Namespace) -> Pipeline | None:
    if args.no_models:
        return None
    try:
        return Pipeline.from_config()  # the measure of `applefit run` and the node
    except AppleFitError as exc:  # the demo goes on without models and says why
        print(f"(detection models unavailable: {exc}; using ground-truth masks)")
        return None


def run(args: argparse.Namespace) -> int:
    from applefit.pipeline import run_bag
    from applefit.report import build_report
    from applefit.synth import write_synthetic_bag

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    pipeline = _load_pipeline(args)
    _single_frames(args, out, pipeline)

    bag = out / "tree_row.mcap"
    print(f"\n== synthetic bag: {args.bag_frames} frames along a tree row ==")
    # The tree-row renderer has the full D435 noise model, so the report's precision limit applies.
    info = write_synthetic_bag(bag, frames=args.bag_frames, seed=args.seed, renderer="treerow", overwrite=True)
    print(f"bag: {bag} ({len(info.apple_ids)} apples come into view, {info.duration_s:.1f} s)")
    mode = "model" if pipeline is not None else "gt"
    summary = run_bag(bag, out / "run", mode=mode)
    print(summary.text())

    report = build_report(out / "run" / "apples.csv", out_dir=out / "report", ground_truth=bag,
                          title="applefit demo: thesis circle method vs sphere fit on a synthetic tree row")
    print("\n== report ==")
    print(report.headline_text())
    print(f"\noutputs in {out.resolve()}:")
    print(f"  frames      {out / 'frames'}")
    print(f"  bag         {bag}")
    print(f"  run         {out / 'run'} (apples.csv, images/, results.mcap, summary.json)")
    print(f"  report      {report.html_path}")
    print(f"  summary     {report.json_path}")
    print(f"demo finished in {time.monotonic() - t0:.0f} s")
    return 0
