"""``applefit bench real``: the geometry and the whole chain on real Azure Kinect frames (AKFruitData).

Two frames of one orchard scene (:mod:`applefit.bench.akfruit`): 26 caliper-measured apples per
frame (52 apple views) and two reference spheres (60 and 120 mm). Two mask sources:

- ``hand``: :func:`applefit.estimate_apples` on the hand-drawn visible masks (mask AND box), with
  the colour image; the geometry alone, on real depth.
- ``model``: the whole chain with the bundled models (:class:`applefit.pipeline.Pipeline`); each
  hand mask is paired with a detection by mask IoU (:func:`applefit.pipeline.match_truth`,
  ``--min-iou``). Recall on the labelled apples (precision cannot be scored: many apples in the
  images are not labelled), the median IoU of the pairs, and the sizes of the matched apples.

Errors are estimate minus caliper diameter, in mm, for the thesis circle, the perspective-correct
circle, the caliper width, the sphere fit and the recommended estimate, over the apple views (all,
not occluded, occluded: the data set's own flag); the spheres are listed apart with each method's
diameter and % error. The two frames show the same 26 apples, so the 52 views are not independent.
Distance is the median valid depth inside the hand mask.

Depth noise: the Azure Kinect is a time-of-flight camera, not a stereo one. By default the
geometry gets :data:`AZURE_KINECT_NOISE` (``--noise azure-kinect``), derived from the camera's
published specification, not from these frames, and the mask erosion before back-projection
(``geometry.edge_erode_px``) counts the camera's native depth pixels (:data:`AZURE_KINECT_DEPTH_FX_PX`:
one is 2.2 of these colour pixels, so 1 becomes 2), since its mixed pixels along a fruit's edge are
that wide; ``--noise config`` keeps the noise of the parameter file (the D435's by default) and its
erosion in colour pixels. ``--csv`` writes the apple views in the results-CSV schema
(``applefit report`` reads it), ``--json`` every number.

Random draws: the sphere fit draws its RANSAC samples and its point subsets from ``geometry.seed``.
On these time-of-flight caps the draw moves the fit by millimetres, and with it the fused estimate,
so one draw's MAE is partly luck. ``--draws N`` measures the hand masks with the seeds
``geometry.seed`` to ``geometry.seed + N - 1`` and prints each method's MAE per draw, their mean and
range, and how far each view's sphere fit moves between the draws (:func:`measure_draws`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from applefit.bench.akfruit import CREDIT, AkFruitFrame, AkFruitObject, data_dir, load_frames
from applefit.bench.stats import error_stats, format_table, paired_mask_ious
from applefit.errors import InputError
from applefit.geometry.config import GeometryConfig
from applefit.geometry.noise import DepthNoiseModel
from applefit.geometry.outline import EDGE_SIGMA_PX
from applefit.results import RADIUS_ATTRIBUTES, AppleEstimate

SOURCES: tuple[str, ...] = ("hand", "model")

#: Far end (m) of the Azure Kinect's NFOV unbinned depth mode's operating range (Microsoft, "Azure
#: Kinect DK hardware specifications", depth camera operating modes). The frames' depth covers only
#: part of the colour image, as the narrow field of view does; binned or unbinned is not recorded, and
#: unbinned, with the shorter range, is the noisier reading.
AZURE_KINECT_RANGE_M = 3.86
#: Random depth error (1 sigma, m) that the same specification guarantees throughout the operating
#: range, for 15-95 % reflectivity at 850 nm under 2.2 W/m^2/nm ambient light; Tölgyessy et al.,
#: "Evaluation of the Azure Kinect and Its Comparison to Kinect V1 and Kinect V2", Sensors 21(2):413
#: (2021), confirm it in all four modes.
AZURE_KINECT_SIGMA_M = 0.017

#: Depth noise of the Azure Kinect DK for applefit's geometry. The geometry's noise law is
#: sigma_z = k z^2 (:class:`~applefit.geometry.noise.DepthNoiseModel`, written for stereo as
#: sigma_d / (f B)). Time-of-flight has no baseline, but its noise follows the same square law when
#: ambient light dominates (outdoors): the returned signal falls as 1 / z^2 while the ambient shot
#: noise stays, so the phase error grows as z^2. Pinning the law to the specification's bound at the
#: far end of the range gives k = 0.017 / 3.86^2 per metre; nearer, the bound is an upper limit and
#: the law lies under it. Only k matters, so baseline and focal length are 1 and sigma_disparity_px
#: carries k.
AZURE_KINECT_NOISE = DepthNoiseModel(sigma_disparity_px=AZURE_KINECT_SIGMA_M / AZURE_KINECT_RANGE_M ** 2,
                                     baseline_m=1.0, focal_px=1.0)
#: Focal length (px) of the Azure Kinect's NFOV unbinned depth image: 640 px across its 75 degree field of
#: view (the same specification). The depth the frames carry is that image mapped onto the 1920x1080
#: colour image, so one depth pixel spans colour fx / this many colour pixels; a time-of-flight pixel
#: on an edge mixes both surfaces, so the mixed pixels along a fruit's outline are that wide.
AZURE_KINECT_DEPTH_FX_PX = 320.0 / math.tan(math.radians(37.5))
NOISE_CHOICES: tuple[str, ...] = ("azure-kinect", "config")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, default=None,
                        help="AKFruitData folder (default: $APPLEFIT_AKFRUIT_DATA, else ../shared/data/"
                             "grap_akfruitdata beside the repository, else the checkout's copy in "
                             "tests/fixtures/grap_akfruitdata)")
    parser.add_argument("--config", type=Path, default=None,
                        help="YAML parameter file (geometry and detect sections; default: the shipped defaults)")
    parser.add_argument("--noise", choices=NOISE_CHOICES, default="azure-kinect",
                        help="depth model of the geometry: azure-kinect (default; the camera's published "
                             "random error and native depth resolution, see the module docstring) or config (the "
                             "parameter file's noise, masks eroded in colour pixels)")
    parser.add_argument("--source", choices=(*SOURCES, "both"), default="both",
                        help="mask source: hand (hand-drawn masks), model (bundled models) or both (default)")
    parser.add_argument("--min-iou", type=float, default=0.5,
                        help="mask IoU for a detection to count as a labelled apple found (default 0.5)")
    parser.add_argument("--colour", default=None, metavar="NAME",
                        help="degrade the colour images first: jpegQ (a JPEG round trip at quality Q) or blurN "
                             "(horizontal motion blur over N px); depth and hand masks stay as recorded")
    parser.add_argument("--verbose", action="store_true", help="also print the per-view table")
    parser.add_argument("--csv", type=Path, default=None,
                        help="write the apple views in the results-CSV schema (gt_* = caliper): hand masks to "
                             "CSV, the model's matched apples to CSV with _model before the suffix")
    parser.add_argument("--json", type=Path, default=None, help="write every number as JSON here")
    parser.add_argument("--draws", type=int, default=1, metavar="N",
                        help="hand masks: measure them with N random draws of the sphere fit (geometry.seed, "
                             "seed + 1, ...) and print each method's MAE per draw, their mean and range (default 1: "
                             "the configured draw only)")


def noise_setting(cfg: GeometryConfig, choice: str, *,
                  colour_fx_px: float | None = None) -> tuple[GeometryConfig, str]:
    """The geometry parameters with the depth model of ``choice``, and a line saying which it is.

    ``azure-kinect``: the camera's depth noise and, given the colour image's focal length
    ``colour_fx_px``, its native depth resolution: the mask erosion (``edge_erode_px``, which keeps
    the mixed depth pixels at the fruit's edge out of the cloud) counts depth pixels, not colour pixels.
    """
    if choice == "azure-kinect":
        noise = AZURE_KINECT_NOISE
        cfg = dataclasses.replace(cfg, sigma_disparity_px=noise.sigma_disparity_px, baseline_m=noise.baseline_m,
                                  depth_focal_px=noise.focal_px)
        text = (f"Azure Kinect DK time-of-flight: sigma_z = {noise.sigma_disparity_px:.3g} z^2 "
                f"({1e3 * AZURE_KINECT_SIGMA_M:.0f} mm at {AZURE_KINECT_RANGE_M} m, the specification's random "
                f"error at the end of the NFOV unbinned range)")
        if colour_fx_px is not None:
            scale = float(colour_fx_px) / AZURE_KINECT_DEPTH_FX_PX
            erode = int(round(cfg.edge_erode_px * scale))
            text += (f"; one depth pixel is {scale:.1f} colour pixels, so masks are eroded by {erode} px "
                     f"({cfg.edge_erode_px} depth px) before back-projection")
            cfg = dataclasses.replace(cfg, edge_erode_px=erode)
    elif choice == "config":
        noise = cfg.noise
        text = (f"parameter file's stereo model: sigma_z = z^2 {noise.sigma_disparity_px} px / "
                f"({noise.focal_px} px x {noise.baseline_m} m)")
    else:
        raise ValueError(f"unknown noise choice {choice!r}; choose one of {NOISE_CHOICES}")
    sigmas = ", ".join(f"{1e3 * cfg.noise.sigma_z_m(z):.1f}" for z in (1.0, 1.5, 2.0))
    return cfg, f"{text}; {sigmas} mm at 1.0 / 1.5 / 2.0 m"


@dataclass(slots=True)
class View:
    """One labelled object in one frame, measured by one mask source."""

    frame: int
    frame_name: str
    obj: AkFruitObject
    distance_m: float
    est: AppleEstimate | None = None
    iou: float = math.nan
    score: float = math.nan

    def diameter_mm(self, attr: str) -> float:
        return math.nan if self.est is None else 2e3 * float(getattr(self.est, attr))

    def error_mm(self, attr: str) -> float:
        return self.diameter_mm(attr) - self.obj.diameter_mm

    def record(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "frame": self.frame_name, "fruit_id": self.obj.fruit_id, "is_sphere": self.obj.is_sphere,
            "occluded": self.obj.occluded, "distance_m": self.distance_m, "true_diameter_mm": self.obj.diameter_mm,
            "found": self.est is not None, "iou": self.iou, "score": self.score,
            "status": None if self.est is None else str(self.est.status),
            "method": None if self.est is None else str(self.est.method),
        }
        out.update({f"{name}_diameter_mm": self.diameter_mm(attr) for name, attr in RADIUS_ATTRIBUTES})
        return out


@dataclass(slots=True)
class SourceResult:
    """Every view of one mask source (for ``model``, unmatched views have ``est`` None)."""

    name: str
    views: list[View] = field(default_factory=list)
    detections: int = 0
    time_s: float = 0.0
    #: Mask IoU a detection needs to count as a labelled object found (model only).
    min_iou: float = math.nan

    @property
    def apples(self) -> list[View]:
        return [v for v in self.views if not v.obj.is_sphere]

    @property
    def spheres(self) -> list[View]:
        return [v for v in self.views if v.obj.is_sphere]


#: The reference spheres are measured with the radius prior (``radius_max_m``) widened to this many times
#: the largest sphere's radius where the apples' prior is narrower: the recommended estimate is held inside
#: the prior, and a 120 mm sphere, at the bound of the default 60 mm, would read the bound, not a measurement.
SPHERE_PRIOR_MARGIN = 1.25


def sphere_config(cfg: GeometryConfig, frames: Sequence[AkFruitFrame]) -> GeometryConfig:
    """``cfg`` with a radius prior wide enough for the frames' reference spheres (:data:`SPHERE_PRIOR_MARGIN`)."""
    radius_m = max((o.diameter_mm for f in frames for o in f.spheres), default=0.0) * 0.5e-3 * SPHERE_PRIOR_MARGIN
    return cfg if radius_m <= cfg.radius_max_m else dataclasses.replace(cfg, radius_max_m=radius_m)


def _median_depth_m(frame: AkFruitFrame, mask: np.ndarray) -> float:
    z = frame.depth_mm[mask]
    z = z[z > 0]
    return float(np.median(z)) * 1e-3 if z.size else math.nan


def _views(frame_index: int, frame: AkFruitFrame) -> list[View]:
    return [View(frame_index, frame.name, o, _median_depth_m(frame, o.mask)) for o in frame.objects]


def measure_hand(frames: Sequence[AkFruitFrame], cfg: GeometryConfig) -> SourceResult:
    """The geometry on the hand-drawn masks (the spheres' with :func:`sphere_config`)."""
    from applefit.estimate import estimate_apples

    result = SourceResult("hand")
    wide = sphere_config(cfg, frames)
    for index, frame in enumerate(frames):
        masks = frame.masks()
        t0 = time.perf_counter()
        est = estimate_apples(frame.depth_mm, frame.intrinsics, masks, keypoints=None, depth_scale=0.001,
                              rgb=frame.rgb, config=cfg)
        result.time_s += time.perf_counter() - t0
        views = _views(index, frame)
        spheres = [i for i, view in enumerate(views) if view.obj.is_sphere]
        if wide is not cfg and spheres:
            # Each estimate depends on its own mask only, so the spheres alone are measured again.
            wide_est = estimate_apples(frame.depth_mm, frame.intrinsics, masks[spheres], keypoints=None,
                                       depth_scale=0.001, rgb=frame.rgb, config=wide)
            for i, e in zip(spheres, wide_est, strict=True):
                e.index = i  # its mask's index in the frame, not in the spheres' sub-stack
                est[i] = e
        for view, e in zip(views, est, strict=True):
            view.est, view.iou, view.score = e, 1.0, 1.0
        result.views.extend(views)
        result.detections += len(est)
    return result


def measure_model(frames: Sequence[AkFruitFrame], config: Path | None, noise: str, *,
                  min_iou: float) -> SourceResult:
    """The whole chain with the bundled models; each hand mask paired with a detection or none.

    A detection paired with a reference sphere is measured again with :func:`sphere_config`.
    """
    from applefit.estimate import estimate_apples
    from applefit.pipeline import Pipeline, RGBDFrame, match_truth

    pipeline = Pipeline.from_config(config)
    # The pipeline keeps its detector's mask outline error; only the depth noise changes.
    pipeline.geometry, _ = noise_setting(pipeline.geometry, noise,
                                         colour_fx_px=frames[0].intrinsics.fx if frames else None)
    wide = sphere_config(pipeline.geometry, frames)
    result = SourceResult("model", min_iou=float(min_iou))
    for index, frame in enumerate(frames):
        t0 = time.perf_counter()
        found = pipeline.measure(RGBDFrame(rgb=frame.rgb, depth=frame.depth_mm, intrinsics=frame.intrinsics,
                                           depth_scale=0.001, stamp_ns=int(frame.stamp_s * 1e9), frame_id=frame.name))
        result.time_s += time.perf_counter() - t0
        result.detections += len(found)
        hand = frame.masks()
        pairs = match_truth(hand, found.masks, min_iou=min_iou)
        hit = [(i, j) for i, j in enumerate(pairs) if j is not None]
        ious = paired_mask_ious(hand[[i for i, _ in hit]], found.masks[[j for _, j in hit]]) if hit else np.zeros(0)
        views = _views(index, frame)
        for (i, j), iou in zip(hit, ious, strict=True):
            views[i].est, views[i].iou, views[i].score = found.apples[j], float(iou), float(found.scores[j])
            if views[i].obj.is_sphere and wide is not pipeline.geometry:
                (views[i].est,) = estimate_apples(frame.depth_mm, frame.intrinsics, found.masks[j:j + 1],
                                                  keypoints=found.keypoints[j:j + 1], depth_scale=0.001,
                                                  rgb=frame.rgb, config=wide)
        result.views.extend(views)
    return result


@dataclass(frozen=True, slots=True)
class DrawSpread:
    """The hand masks measured with several random draws of the sphere fit (:func:`measure_draws`)."""

    #: ``geometry.seed`` of each draw.
    seeds: list[int]
    #: Per method, its diameter MAE over the apple views (mm), one per draw.
    mae_mm: dict[str, list[float]]
    #: Per apple view, how far its sphere fit's diameter moves over the draws (largest minus smallest, mm;
    #: NaN where no draw fitted a sphere).
    sphere_range_mm: list[float]

    def summary(self) -> dict[str, Any]:
        spread = np.array(self.sphere_range_mm, dtype=float)
        found = spread[np.isfinite(spread)]
        return {"seeds": self.seeds, "mae_mm": self.mae_mm,
                "mae_mean_mm": {k: float(np.mean(v)) for k, v in self.mae_mm.items()},
                "sphere_range_mm": {"mean": float(found.mean()) if found.size else math.nan,
                                    "median": float(np.median(found)) if found.size else math.nan,
                                    "max": float(found.max()) if found.size else math.nan, "views": int(found.size)}}


def measure_draws(frames: Sequence[AkFruitFrame], cfg: GeometryConfig, *, draws: int,
                  first: SourceResult | None = None) -> DrawSpread:
    """:func:`measure_hand` with ``draws`` seeds from ``cfg.seed`` on (``first``: that seed's result, reused)."""
    if draws < 1:
        raise InputError(f"--draws must be at least 1, got {draws}")
    results = [first if i == 0 and first is not None
               else measure_hand(frames, dataclasses.replace(cfg, seed=cfg.seed + i)) for i in range(draws)]
    mae = {name: [method_stats(r.apples)[name]["mae"] for r in results] for name, _ in RADIUS_ATTRIBUTES}
    sphere = np.array([[v.diameter_mm("sphere_radius") for v in r.apples] for r in results])
    seen = np.isfinite(sphere).any(axis=0)
    spread = np.full(sphere.shape[1], math.nan)
    spread[seen] = np.nanmax(sphere[:, seen], axis=0) - np.nanmin(sphere[:, seen], axis=0)
    return DrawSpread(seeds=[cfg.seed + i for i in range(draws)], mae_mm=mae, sphere_range_mm=spread.tolist())


def print_draws(spread: DrawSpread) -> None:
    names = [name for name, _ in RADIUS_ATTRIBUTES]
    rows: list[list[Any]] = [[seed, *(spread.mae_mm[n][i] for n in names)] for i, seed in enumerate(spread.seeds)]
    rows.append(["mean", *(float(np.mean(spread.mae_mm[n])) for n in names)])
    rows.append(["range", *(f"{min(spread.mae_mm[n]):.2f}-{max(spread.mae_mm[n]):.2f}" for n in names)])
    s = spread.summary()["sphere_range_mm"]
    print(f"\n## hand masks over {len(spread.seeds)} random draws of the sphere fit (geometry.seed "
          f"{spread.seeds[0]}-{spread.seeds[-1]}): diameter MAE of the apple views, mm")
    print(format_table(["geometry.seed", *(f"{n} MAE" for n in names)], rows))
    print(f"how far one view's sphere fit moves between the draws (largest minus smallest diameter), over "
          f"{s['views']} apple views: mean {s['mean']:.1f} mm, median {s['median']:.1f} mm, largest {s['max']:.1f} mm")


def method_stats(views: Sequence[View]) -> dict[str, dict[str, float]]:
    """Per method: n, MAE, bias, RMSE of the diameter error (mm) over ``views`` that have a value."""
    return {name: error_stats(np.array([v.error_mm(attr) for v in views])) for name, attr in RADIUS_ATTRIBUTES}


def _groups(result: SourceResult) -> list[tuple[str, list[View]]]:
    found = [v for v in result.apples if v.est is not None]
    return [("all", found), ("not occluded", [v for v in found if not v.obj.occluded]),
            ("occluded", [v for v in found if v.obj.occluded])]


def summarise(result: SourceResult) -> dict[str, Any]:
    """Every number of one source (JSON-ready apart from NaN)."""
    apples = result.apples
    found = [v for v in apples if v.est is not None]
    ious = np.array([v.iou for v in found])
    statuses = Counter(str(v.est.status) for v in result.views if v.est is not None)
    chosen = Counter(str(v.est.method) for v in found if v.est is not None)
    # Masks declared exact that their colour edges refuted (measured as approximate).
    refuted = sum(v.est is not None and v.est.mask_edge_sigma_px > EDGE_SIGMA_PX and np.isfinite(v.est.edge_scatter_px)
                  for v in result.views)
    return {
        "apple_views": len(apples), "found": len(found), "recall": len(found) / len(apples) if apples else math.nan,
        "median_iou": float(np.median(ious)) if ious.size else math.nan,
        "detections": result.detections, "time_s": result.time_s, "min_iou": result.min_iou,
        "statuses": dict(sorted(statuses.items())), "recommended_methods": dict(sorted(chosen.items())),
        "refuted_exact_masks": int(refuted),
        "errors_mm": {label: method_stats(views) | {"views": len(views)} for label, views in _groups(result)},
        "spheres": [{"frame": v.frame_name, "fruit_id": v.obj.fruit_id, "true_diameter_mm": v.obj.diameter_mm,
                     "found": v.est is not None, "iou": v.iou,
                     **{f"{name}_diameter_mm": v.diameter_mm(attr) for name, attr in RADIUS_ATTRIBUTES},
                     **{f"{name}_error_pct": 100.0 * v.error_mm(attr) / v.obj.diameter_mm
                        for name, attr in RADIUS_ATTRIBUTES}}
                    for v in result.spheres],
        "views": [v.record() for v in result.views],
    }


def _error_table(result: SourceResult) -> str:
    head = ["views", "n"]
    for name, _ in RADIUS_ATTRIBUTES:
        head += [f"{name} MAE", "bias", "RMSE"]
    rows = []
    for label, views in _groups(result):
        stats = method_stats(views)
        line: list[Any] = [label, len(views)]
        for name, _ in RADIUS_ATTRIBUTES:
            line += [stats[name]["mae"], stats[name]["bias"], stats[name]["rmse"]]
        rows.append(line)
    return format_table(head, rows)


def _sphere_table(result: SourceResult) -> str:
    rows = []
    for v in result.spheres:
        line: list[Any] = [v.frame_name[:15], v.obj.fruit_id, v.obj.diameter_mm]
        for _, attr in RADIUS_ATTRIBUTES:
            d = v.diameter_mm(attr)
            if v.est is None:
                line.append("not found")
            else:
                line.append("n/a" if not math.isfinite(d) else f"{d:.1f} ({100 * (d / v.obj.diameter_mm - 1):+.1f} %)")
        rows.append(line)
    return format_table(["frame", "sphere", "true mm", *(f"{n} mm (error)" for n, _ in RADIUS_ATTRIBUTES)], rows,
                        floatfmt="{:.1f}")


def _view_table(result: SourceResult) -> str:
    rows = []
    for v in result.views:
        line: list[Any] = [v.obj.fruit_id, v.frame_name[:15], v.distance_m, "yes" if v.obj.occluded else "no",
                           v.obj.diameter_mm]
        line += [v.diameter_mm(attr) for _, attr in RADIUS_ATTRIBUTES]
        line += [v.iou, "not found" if v.est is None else str(v.est.status)]
        rows.append(line)
    return format_table(["fruit_id", "frame", "distance m", "occluded", "true mm",
                         *(f"{n} mm" for n, _ in RADIUS_ATTRIBUTES), "IoU", "status"], rows, floatfmt="{:.2f}")


def print_source(result: SourceResult, *, verbose: bool) -> None:
    s = summarise(result)
    if result.name == "hand":
        print(f"\n## hand masks: estimate_apples on the hand-drawn masks ({s['apple_views']} apple views, "
              f"{len(result.spheres)} sphere views, {result.time_s:.1f} s)")
    else:
        print(f"\n## model: the bundled models, Pipeline.measure ({s['detections']} detections in "
              f"{len({v.frame for v in result.views})} frames, {result.time_s:.1f} s)")
        print(f"labelled apples found (mask IoU >= {result.min_iou:g}): {s['found']} of {s['apple_views']} "
              f"(recall {s['recall']:.2f}); median mask IoU of those {s['median_iou']:.2f}; "
              f"spheres found: {sum(v.est is not None for v in result.spheres)} of {len(result.spheres)}")
    print(f"statuses: {', '.join(f'{k} {n}' for k, n in s['statuses'].items()) or 'none'}; recommended by: "
          f"{', '.join(f'{k} {n}' for k, n in s['recommended_methods'].items()) or 'none'}")
    if result.name == "hand":
        print(f"masks declared exact that their colour edges refute (geometry.exact_mask_max_scatter_px), measured "
              f"as approximate: {s['refuted_exact_masks']} of {len(result.views)} views")
    print("\ndiameter error of the apple views, mm (estimate - caliper)" +
          (" (matched apples only)" if result.name == "model" else ""))
    print(_error_table(result))
    print("\nreference spheres: measured diameter, mm (% error)")
    print(_sphere_table(result))
    if verbose:
        print("\nper view")
        print(_view_table(result))


def _truth(view: View) -> dict[str, Any]:
    """The results-CSV ground truth of an apple view: the caliper; nothing else is known."""
    return {"apple_id": view.obj.apple_id, "radius": 0.5e-3 * view.obj.diameter_mm, "visible_fraction": math.nan,
            "center": np.full(3, np.nan), "axis": np.full(3, np.nan)}


def write_csv(path: Path, result: SourceResult, frames: Sequence[AkFruitFrame]) -> int:
    """Write the measured apple views of ``result`` (the spheres left out); the number of rows."""
    from applefit.results import ResultsCsvWriter, estimate_row

    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with ResultsCsvWriter(path) as writer:
        for index, frame in enumerate(frames):
            views = [v for v in result.apples if v.frame == index and v.est is not None]
            writer.write_frame(estimate_row(v.est, apple_id=v.obj.apple_id, timestamp_s=frame.stamp_s, frame=index,
                                            score=v.score, gt=_truth(v)) for v in views if v.est is not None)
            n += len(views)
    return n


def model_csv_path(path: Path) -> Path:
    """Where ``--csv PATH`` puts the model's rows: PATH with ``_model`` before the suffix."""
    return path.with_name(f"{path.stem}_model{path.suffix}")


def _json_ready(value: Any) -> Any:
    """NaN -> None, numpy scalars -> Python numbers (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(float(value)) else None
    return value


def run(args: argparse.Namespace) -> int:
    from applefit.config import load_section
    from applefit.synth.perturb import check_colour_degradation, degrade_colour

    t0 = time.perf_counter()
    if args.colour is not None:
        check_colour_degradation(args.colour)
    if args.draws < 1:
        raise InputError(f"--draws must be at least 1, got {args.draws}")
    if args.draws > 1 and args.source == "model":
        raise InputError("--draws measures the hand masks: use it with --source hand or both")
    root = data_dir(args.data)
    frames = load_frames(root)
    if args.colour is not None:
        frames = [dataclasses.replace(f, rgb=degrade_colour(f.rgb, args.colour)) for f in frames]
    cfg, noise_text = noise_setting(load_section(GeometryConfig, "geometry", args.config), args.noise,
                                    colour_fx_px=frames[0].intrinsics.fx if frames else None)
    sources = SOURCES if args.source == "both" else (args.source,)
    n_apples = sum(len(f.apples) for f in frames)
    n_spheres = sum(len(f.spheres) for f in frames)
    print(f"# applefit bench real: {len(frames)} Azure Kinect frames from {root}, {n_apples} apple views, "
          f"{n_spheres} sphere views; data: {CREDIT}")
    print(f"# depth noise: {noise_text}")
    print("# error = estimate - caliper diameter; distance = median valid depth in the hand mask; the two frames "
          "show the same apples, so the views are not independent")
    if args.colour is not None:
        print(f"# colour images degraded: {args.colour}")

    results: list[SourceResult] = []
    draws: DrawSpread | None = None
    for name in sources:
        if name == "hand":
            result = measure_hand(frames, cfg)
        else:
            result = measure_model(frames, args.config, args.noise, min_iou=args.min_iou)
        results.append(result)
        print_source(result, verbose=args.verbose)
        if name == "hand" and args.draws > 1:
            draws = measure_draws(frames, cfg, draws=args.draws, first=result)
            print_draws(draws)

    if args.csv is not None:
        for result in results:
            path = args.csv if result.name == "hand" else model_csv_path(args.csv)
            rows = write_csv(path, result, frames)
            print(f"\n{result.name}: {rows} apple views written to {path}")
    if args.json is not None:
        out = {"bench": "real", "data": str(root), "credit": CREDIT, "frames": [f.name for f in frames],
               "intrinsics": dataclasses.asdict(frames[0].intrinsics) if frames else None,
               "noise": {"choice": args.noise, "description": noise_text, "sigma_disparity_px": cfg.sigma_disparity_px,
                         "baseline_m": cfg.baseline_m, "depth_focal_px": cfg.depth_focal_px,
                         "noise_correlation_px": cfg.noise_correlation_px},
               "min_iou": args.min_iou, "colour": args.colour, "wall_s": time.perf_counter() - t0,
               "sources": {r.name: summarise(r) for r in results}}
        if draws is not None:
            out["sources"]["hand"]["draws"] = draws.summary()
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_ready(out), indent=1))
        print(f"\nnumbers written to {args.json}")
    print(f"\n# {time.perf_counter() - t0:.1f} s")
    return 0
