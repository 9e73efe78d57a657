"""``applefit bench accuracy``: diameter and axis errors of every method on synthetic apples.

Frames come from :func:`applefit.synth.render_frame` (seeds ``--seed``, +1, +2, ...; spheres,
ellipsoids and the YCB scan at 0.3-2.0 m, leaves hiding 0-70 %, D435-like depth) until
frames holding ``--apples`` true apples are collected, so every mask source measures the
same apples. ``--masks`` says where the masks come from:

- ``gt`` (default): the ground-truth visible masks and keypoints (the geometry alone);
- ``model``: the per-frame chain with the bundled (or ``--config``'s) detection models
  (:class:`applefit.pipeline.Pipeline`); its apples are paired with the truth by mask IoU
  (:func:`applefit.pipeline.match_truth`, IoU >= 0.5); the tables hold the matched pairs and a
  detection table counts the apples the model missed and the matched masks' IoU;
- ``perturbed``: the ground-truth masks changed by each of ``--perturb``
  (:mod:`applefit.synth.perturb`: dilated or eroded by whole pixels, a jittered outline, a
  round trip through a YOLO-like prototype grid), ground-truth keypoints; one set of tables each.
  They stand for a detector's masks, so they are measured as the pipeline measures its masks
  (``mask_edge_sigma_px`` the detector's, ``detect.mask_edge_sigma_px``; ``--mask-edge-sigma-px``
  sets another).

:func:`applefit.estimate_apples` gets the colour image too. Errors are estimate minus truth
(caliper diameter), in mm, for the thesis circle, the perspective-correct circle, the caliper
circle (silhouette width across the stem axis), the sphere fit and the recommended estimate;
distance = ground-truth center depth Z. Apples cut by the image border are counted in the
status table but left out of the error tables (their circle is truncated by construction).
A check line names the bins where the recommended MAE is worse than the thesis circle's on
the same masks. ``--json`` writes every table's numbers; ``--csv`` every apple in the
results-CSV schema with gt_* filled (one file per perturbation, the name suffixed).

The outline work's cost is timed on the same frames and masks: each frame's estimate with the
defaults and without the outline work (``geometry: {refine_outline: false, leak_cut: false,
grabcut_band_px: 0}``, the geometry as it was before the refinement existed), alternately,
the fastest of ``--cost-repeats`` each (a shared machine's other processes inflate single
timings). Pin the process to one core (``taskset -c 1``, ``OMP_NUM_THREADS=1``) to measure
it as the target is stated.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from applefit.bench.accuracy_report import Sample, print_compact, print_full, print_summary, report
from applefit.bench.stats import paired_mask_ious
from applefit.detect import DetectConfig
from applefit.errors import InputError
from applefit.geometry.config import GeometryConfig

if TYPE_CHECKING:
    from applefit.pipeline import Pipeline
    from applefit.results import ResultsCsvWriter
    from applefit.synth import Frame

SOURCES = ("gt", "model", "perturbed")
#: Minimum mask IoU for a detection to count as the true apple's (the issue's pairing).
MATCH_MIN_IOU = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from applefit.synth.perturb import PERTURBATIONS

    parser.add_argument("--masks", choices=SOURCES, default="gt",
                        help="mask source: ground truth (default), the detection models, or perturbed ground truth")
    parser.add_argument("--perturb", default=None,
                        help="comma-separated perturbations for --masks perturbed: dilateN, erodeN (N whole "
                             f"pixels), jitter, proto (default {','.join(PERTURBATIONS)})")
    parser.add_argument("--colour", default=None, metavar="NAME",
                        help="degrade each frame's colour image first: jpegQ (a JPEG round trip at quality Q) or "
                             "blurN (horizontal motion blur over N px); the masks and depth stay as rendered")
    parser.add_argument("--apples", type=int, default=500, help="true apples to collect (default 500)")
    parser.add_argument("--seed", type=int, default=0, help="first frame seed (default 0)")
    parser.add_argument("--cache", type=Path, default=None,
                        help="folder of rendered frames (npz): reused if present, written if not")
    parser.add_argument("--csv", type=Path, default=None, help="write per-apple rows (results CSV schema, gt_* filled)")
    parser.add_argument("--json", type=Path, default=None, help="write every table's numbers as JSON here")
    parser.add_argument("--config", type=Path, default=None,
                        help="YAML parameter file (geometry section; detect section for --masks model)")
    parser.add_argument("--mask-edge-sigma-px", type=float, default=None,
                        help="replace the masks' outline sigma (default: geometry.mask_edge_sigma_px for gt "
                             "masks; detect.mask_edge_sigma_px, the detector's, for model and perturbed masks)")
    parser.add_argument("--min-visible", type=float, default=0.5,
                        help="visible fraction for the distance table (default 0.5, the target's population)")
    parser.add_argument("--cost-repeats", type=int, default=3,
                        help="time each frame's estimate with and without the outline work this many times each, "
                             "alternately, and keep the fastest (default 3; 0: do not time the outline work)")


@dataclasses.dataclass(slots=True)
class SourceRun:
    """What one mask source (or one perturbation) gave over the frames."""

    label: str
    samples: list[Sample] = dataclasses.field(default_factory=list)
    #: Detection time per frame, ms (model only).
    detect_ms: list[float] = dataclasses.field(default_factory=list)
    #: Detections paired with no true apple (model only).
    unmatched: int = 0
    #: Per frame: the fastest estimate with the outline work, the fastest without it (s), and its apples.
    outline_cost: list[tuple[float, float, int]] = dataclasses.field(default_factory=list)


def without_outline_work(cfg: GeometryConfig) -> GeometryConfig:
    """``cfg`` without the outline work (refinement and its labels and smoothing, GrabCut, the cut of
    masks drawn over a neighbour): the geometry as it was before, the outline cost's baseline."""
    return dataclasses.replace(cfg, refine_outline=False, leak_cut=False, grabcut_band_px=0)


def fastest_pair(with_work: Callable[[], object], without_work: Callable[[], object], *,
                 repeats: int) -> tuple[float, float]:
    """The fastest of ``repeats`` calls of each (seconds), called alternately so that both see the same machine."""
    best = [math.inf, math.inf]
    for _ in range(repeats):
        for i, fn in enumerate((with_work, without_work)):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0], best[1]


def _frames(args: argparse.Namespace) -> Iterator[tuple[int, Frame]]:
    from applefit.synth import load_frame, render_frame, save_frame
    from applefit.synth.perturb import degrade_colour

    seed = args.seed
    while True:
        path = None if args.cache is None else args.cache / f"frame_{seed:05d}.npz"
        if path is not None and path.is_file():
            frame = load_frame(path)
        else:
            frame = render_frame(seed)
            if path is not None:
                save_frame(path, frame, png=False, truth_json=False)
        if args.colour is not None:  # after the cache, which keeps the frames as rendered
            frame.rgb = degrade_colour(frame.rgb, args.colour)
        yield seed, frame
        seed += 1


def _labels(args: argparse.Namespace) -> list[str]:
    from applefit.synth.perturb import PERTURBATIONS, check_perturbation

    if args.masks != "perturbed":
        if args.perturb is not None:
            raise InputError("--perturb applies to --masks perturbed only")
        return [args.masks]
    names = list(PERTURBATIONS) if args.perturb is None else [p.strip() for p in args.perturb.split(",") if p.strip()]
    if not names:
        raise InputError("--perturb needs at least one perturbation")
    return list(dict.fromkeys(check_perturbation(p) for p in names))


class _Csv:
    """Per-label results CSV writers (``--csv PATH``; PATH_<label>.csv per perturbation); a context manager."""

    def __init__(self, path: Path | None, labels: list[str], *, suffixed: bool) -> None:
        self.path, self.labels, self.suffixed = path, labels, suffixed
        self.writers: dict[str, ResultsCsvWriter] = {}

    def __enter__(self) -> _Csv:
        if self.path is not None:
            from applefit.results import ResultsCsvWriter

            path = self.path
            try:
                for label in self.labels:
                    p = path.with_name(f"{path.stem}_{label}{path.suffix}") if self.suffixed else path
                    self.writers[label] = ResultsCsvWriter(p).open()
            except BaseException:
                self.close()
                raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, label: str, frame: Frame, index: int, samples: list[Sample]) -> None:
        writer = self.writers.get(label)
        if writer is None:
            return
        from applefit.results import estimate_row

        writer.write_frame(estimate_row(s.est, apple_id=s.gt.apple_id, timestamp_s=frame.stamp_ns * 1e-9,
                                        frame=index, gt=s.gt) for s in samples if s.est is not None)

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


def collect(args: argparse.Namespace) -> tuple[list[SourceRun], list[int]]:
    """Measure the frames with the chosen mask source(s); the runs and the frame seeds used."""
    from applefit.config import load_section
    from applefit.estimate import estimate_apples
    from applefit.synth.perturb import perturb_masks

    labels = _labels(args)
    if args.colour is not None:
        from applefit.synth.perturb import check_colour_degradation

        check_colour_degradation(args.colour)  # before any frame is rendered
    if args.cost_repeats < 0:
        raise InputError(f"--cost-repeats must be >= 0 (0: do not time the outline work), got {args.cost_repeats}")
    cfg = load_section(GeometryConfig, "geometry", args.config)
    if args.mask_edge_sigma_px is not None:
        cfg = dataclasses.replace(cfg, mask_edge_sigma_px=float(args.mask_edge_sigma_px))
    elif args.masks == "perturbed":
        # Perturbed masks stand for a detector's: measured as the pipeline measures its masks.
        cfg = dataclasses.replace(cfg, mask_edge_sigma_px=float(load_section(DetectConfig, "detect",
                                                                             args.config).mask_edge_sigma_px))
    pipeline = None
    if args.masks == "model":
        from applefit.pipeline import Pipeline

        pipeline = Pipeline.from_config(args.config)
        if args.mask_edge_sigma_px is not None:
            pipeline.geometry = dataclasses.replace(pipeline.geometry,
                                                    mask_edge_sigma_px=float(args.mask_edge_sigma_px))
    off = without_outline_work(cfg)
    plain = None  # the models' pipeline without the outline work (the same networks), to time it
    if pipeline is not None and args.cost_repeats > 0:
        plain = copy.copy(pipeline)
        plain.geometry = without_outline_work(pipeline.geometry)
    runs = {label: SourceRun(label) for label in labels}
    seeds: list[int] = []
    n_true = 0
    with _Csv(args.csv, labels, suffixed=args.masks == "perturbed") as csv:
        for index, (seed, frame) in enumerate(_frames(args)):
            if n_true >= args.apples:
                break
            if not frame.apples:
                continue
            seeds.append(seed)
            n_true += len(frame.apples)
            if pipeline is not None:
                samples = _measure_model(pipeline, frame, seed, runs["model"], plain=plain,
                                         cost_repeats=args.cost_repeats)
                csv.write("model", frame, index, samples)
                continue
            for label in labels:
                # Jitter seeded by the frame: the same perturbed masks run to run.
                masks = frame.masks if label == "gt" else perturb_masks(frame.masks, label, seed=seed)
                t0 = time.perf_counter()
                est = estimate_apples(frame.depth, frame.intrinsics, masks, frame.keypoints, frame.depth_scale,
                                      rgb=frame.rgb, config=cfg)
                dt = (time.perf_counter() - t0) / len(est)
                if args.cost_repeats > 0:
                    measure = functools.partial(estimate_apples, frame.depth, frame.intrinsics, masks,
                                                frame.keypoints, frame.depth_scale, rgb=frame.rgb)
                    with_s, without_s = fastest_pair(functools.partial(measure, config=cfg),
                                                     functools.partial(measure, config=off),
                                                     repeats=args.cost_repeats)
                    runs[label].outline_cost.append((with_s, without_s, len(est)))
                ious = [float(x) for x in paired_mask_ious(frame.masks, masks)]
                # One estimate per mask, one mask per true apple.
                samples = [Sample(gt=gt, est=e, seed=seed, time_s=dt, iou=iou)
                           for e, gt, iou in zip(est, frame.apples, ious, strict=True)]
                runs[label].samples.extend(samples)
                csv.write(label, frame, index, samples)
    return list(runs.values()), seeds


def _paired(masks: np.ndarray, pairs: list[int | None], shape: tuple[int, int]) -> np.ndarray:
    """Per true apple its paired detection's (H, W) mask, or an empty one."""
    out = np.zeros((len(pairs), *shape), bool)
    for i, j in enumerate(pairs):
        if j is not None:
            out[i] = masks[j]
    return out


def _measure_model(pipeline: Pipeline, frame: Frame, seed: int, run: SourceRun, *, plain: Pipeline | None,
                   cost_repeats: int) -> list[Sample]:
    """Detect and measure one frame with the models; one sample per true apple (est None if missed).

    ``plain`` (the pipeline without the outline work) given: the outline work is timed too.
    """
    from applefit.pipeline import RGBDFrame, match_truth

    rgbd = RGBDFrame(rgb=frame.rgb, depth=frame.depth, intrinsics=frame.intrinsics, depth_scale=frame.depth_scale)
    # Pipeline.measure is detect then estimate; called in halves to time the detection apart.
    t0 = time.perf_counter()
    detected = pipeline.detect(rgbd)
    t1 = time.perf_counter()
    found = pipeline.estimate(rgbd, detected)
    t2 = time.perf_counter()
    run.detect_ms.append(1e3 * (t1 - t0))
    dt = (t2 - t1) / max(len(found), 1)
    if plain is not None and len(found):
        with_s, without_s = fastest_pair(lambda: pipeline.estimate(rgbd, detected),
                                         lambda: plain.estimate(rgbd, detected), repeats=cost_repeats)
        run.outline_cost.append((with_s, without_s, len(found)))
    pairs: list[int | None] = match_truth(frame.masks, found.masks, min_iou=MATCH_MIN_IOU)
    run.unmatched += len(found) - sum(j is not None for j in pairs)
    ious = [float(x) for x in paired_mask_ious(frame.masks, _paired(found.masks, pairs, frame.intrinsics.shape))]
    samples = [Sample(gt=gt, est=None if j is None else found.apples[j], seed=seed, time_s=dt,
                      iou=float("nan") if j is None else iou)
               for gt, j, iou in zip(frame.apples, pairs, ious, strict=True)]
    run.samples.extend(samples)
    return samples


def _describe(args: argparse.Namespace, labels: list[str]) -> str:
    colour = "" if args.colour is None else f"; colour image degraded: {args.colour}"
    if args.masks == "gt":
        return "ground-truth masks and keypoints" + colour
    if args.masks == "model":
        return f"detection models (masks paired with the truth at IoU >= {MATCH_MIN_IOU})" + colour
    return f"ground-truth masks perturbed ({', '.join(labels)}), ground-truth keypoints" + colour


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    runs, seeds = collect(args)
    wall = time.perf_counter() - t0
    labels = [r.label for r in runs]
    n_true = len(runs[0].samples) if runs else 0
    frames = f"{seeds[0]}..{seeds[-1]}" if seeds else "none"
    print(f"# applefit bench accuracy: {n_true} true apples from frames {frames} "
          f"({_describe(args, labels)}), {wall:.0f} s")
    print("# diameter error, mm (estimate - caliper truth); distance = true center depth Z")
    reports = {r.label: report(r.samples, min_visible=args.min_visible, detect_ms=r.detect_ms,
                               outline_cost=r.outline_cost,
                               unmatched=r.unmatched if args.masks == "model" else None) for r in runs}
    for label, rep in reports.items():
        if args.masks == "perturbed":
            print_compact(label, rep, min_visible=args.min_visible)
        else:
            print_full(rep, min_visible=args.min_visible)
    print_summary(reports)
    if args.csv is not None:
        print(f"## per-apple rows: {args.csv}" + (" (suffixed per perturbation)" if args.masks == "perturbed" else ""))
    if args.json is not None:
        doc = {"bench": "accuracy", "masks": args.masks, "seed": args.seed, "apples": args.apples,
               "true_apples": n_true, "frames": seeds, "min_visible": args.min_visible,
               "config": None if args.config is None else str(args.config),
               "mask_edge_sigma_px": args.mask_edge_sigma_px, "colour": args.colour, "wall_s": wall, "runs": reports}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        # NaN is not JSON: missing numbers are null.
        args.json.write_text(json.dumps(_finite(doc), indent=1, allow_nan=False))
        print(f"## tables as JSON: {args.json}")
    return 0


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x

