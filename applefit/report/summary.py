"""The report's numbers as one JSON-ready dict (the HTML page renders exactly these)."""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from applefit.camera import CameraIntrinsics, D435_640x480
from applefit.geometry.bounds import D435_CORRELATION_LENGTH_PX, radius_crb_m
from applefit.geometry.noise import D435_DEPTH_NOISE, DepthNoiseModel
from applefit.report.metrics import (
    METHOD_BY_KEY,
    METHODS,
    THESIS_REFERENCE,
    angle_stats,
    axis_angle_deg,
    binned_accuracy,
    bland_altman,
    diameter_errors_m,
    diameter_summary,
    distance_bin_masks,
    error_stats,
    ids_with_changing_truth,
    per_apple_spread,
    truth_distance_m,
    visibility_bin_masks,
)
from applefit.results import COUNT_DEFINITION, ApplesTable, counted_ids, fuse_apples, fusion_errors

#: Method pairs compared by Bland-Altman without ground truth (a, b): a - b.
AGREEMENT_PAIRS: tuple[tuple[str, str], ...] = (("circle", "sphere"), ("circle_pc", "sphere"), ("circle", "circle_pc"))
#: Ranges of the Cramer-Rao curve (metres).
CRB_RANGES_M = np.round(np.arange(0.3, 2.0001, 0.05), 3)


class CrbModel:
    """Cramer-Rao bound settings (camera, depth noise, noise correlation), with a cache per apple."""

    def __init__(self, *, intrinsics: CameraIntrinsics = D435_640x480, noise: DepthNoiseModel = D435_DEPTH_NOISE,
                 correlation_length_px: float = D435_CORRELATION_LENGTH_PX, max_incidence_deg: float = 80.0) -> None:
        self.intrinsics = intrinsics
        self.noise = noise
        self.correlation_length_px = float(correlation_length_px)
        self.max_incidence_deg = float(max_incidence_deg)
        self._cache: dict[tuple[float, float, float, int, float], float] = {}

    def diameter_sigma_mm(self, radius_m: float, range_m: float, visible_fraction: float = 1.0, *,
                          subpixel_samples: int = 1, correlated: bool = True) -> float:
        """1-sigma bound of the diameter in mm (2 x the radius bound); NaN if inputs unknown."""
        if not (math.isfinite(radius_m) and math.isfinite(range_m) and radius_m > 0 and range_m > radius_m * 1.05):
            return float("nan")
        vis = 1.0 if not math.isfinite(visible_fraction) else min(max(visible_fraction, 0.05), 1.0)
        # Round so that thousands of rows need only a few hundred evaluations.
        length = self.correlation_length_px if correlated else 0.0
        key = (round(radius_m * 2000) / 2000, round(range_m * 100) / 100, round(vis * 20) / 20, subpixel_samples,
               length)
        if key not in self._cache:
            self._cache[key] = 2000.0 * radius_crb_m(
                key[0], key[1], intrinsics=self.intrinsics, noise=self.noise, visible_fraction=key[2],
                correlation_length_px=length, max_incidence_deg=self.max_incidence_deg,
                subpixel_samples=subpixel_samples)
        return self._cache[key]

    def describe(self) -> dict[str, Any]:
        K = self.intrinsics
        return {
            "camera": {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height},
            "depth_noise": {"sigma_disparity_px": self.noise.sigma_disparity_px, "baseline_m": self.noise.baseline_m,
                            "focal_px": self.noise.focal_px},
            "correlation_length_px": self.correlation_length_px,
            "max_incidence_deg": self.max_incidence_deg,
        }


def _rms(values: list[float]) -> float:
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    return float(math.sqrt(np.mean(v * v))) if v.size else float("nan")


def summarize(
    table: ApplesTable,
    *,
    title: str = "applefit report",
    source: str = "",
    band_cm: tuple[float, float] | None = (6.5, 8.5),
    crb: CrbModel | None = None,
    truth_info: dict[str, Any] | None = None,
    notes: list[str] | None = None,
) -> dict[str, Any]:
    """All numbers of one run's report; NaN where a number cannot be computed, ``notes`` says why."""
    crb = crb or CrbModel()
    notes = list(notes or [])
    n = len(table)
    ids = table["ID"]
    status_counts = dict(Counter(table["status"].tolist()).most_common())
    method_counts = dict(Counter(table["method"].tolist()).most_common())
    counted, count_definition = counted_ids(table)
    per_apple = fuse_apples(table, ids=counted)
    summary: dict[str, Any] = {
        "title": title,
        "input": {
            "source": source,
            "rows": n,
            "frames": int(np.unique(table["frame"]).size),
            "unique_ids": int(np.unique(ids).size),
            "apples_counted": int(counted.size),
            "count_definition": count_definition,
            "missing_columns": list(table.missing_columns),
            "reader_warnings": list(table.warnings),
        },
        "status_counts": status_counts,
        "recommended_method_counts": method_counts,
        "reference_band_cm": list(band_cm) if band_cm is not None else None,
        "thesis_reference": THESIS_REFERENCE,
        "crb_model": crb.describe(),
    }
    if n == 0:
        notes.append("The run has no apples (0 rows): nothing to measure. Check the detector and the input bag.")
    for w in table.warnings:
        notes.append(f"Input: {w}.")
    absent = [m.label for m in METHODS if not np.isfinite(table[m.column]).any()]
    if n and absent:
        notes.append(f"No values for: {', '.join(absent)} (column empty or missing in the input).")

    # Distribution of each method's diameters, band share, mean distance.
    dist = table["Z_m"]  # distance = depth of the centre, as the bins and the bench
    overview = {}
    for m in METHODS:
        d = 2.0 * table[m.column]
        s = diameter_summary(d, ids, band_cm)
        finite = np.isfinite(d) & np.isfinite(dist)
        s["mean_distance_m"] = float(dist[finite].mean()) if finite.any() else float("nan")
        overview[m.key] = s
    summary["overview"] = overview

    # Agreement between methods (no truth needed).
    summary["agreement"] = {f"{a}_vs_{b}": {"a": a, "b": b, **agreement_mm(table, a, b)}
                            for a, b in AGREEMENT_PAIRS}

    # Per-apple consistency across frames (only where IDs follow apples).
    n_multi, n_changing = ids_with_changing_truth(table)
    untracked = n_multi > 0 and n_changing > n_multi / 2
    summary["ids_following_apples"] = not untracked
    if untracked:
        notes.append(f"{n_changing} of {n_multi} apple IDs seen in several frames refer to different true apples "
                     "(independent frames, e.g. bench data, whose IDs restart per frame): per-apple consistency "
                     "is not computed.")
        consistency = {m.key: per_apple_spread(ids[:0], table[m.column][:0]) for m in METHODS}
    else:
        if n_changing:
            notes.append(f"{n_changing} of {n_multi} tracked apple IDs changed their true apple (tracker ID "
                         "switches): their spread includes the switch.")
        consistency = {m.key: per_apple_spread(ids, 2.0 * table[m.column]) for m in METHODS}
    summary["consistency"] = {k: {kk: vv for kk, vv in v.items() if kk not in ("ids", "sd_mm", "n_frames", "mean_mm")}
                              for k, v in consistency.items()}
    if n and not untracked and consistency["recommended"]["n_apples"] == 0 and consistency["circle"]["n_apples"] == 0:
        notes.append("No apple ID was seen in two or more frames: per-apple consistency needs tracked IDs.")
    # Precision bound at the median apple size, for the consistency plot and the accuracy plot.
    gt_r = table["gt_radius_m"]
    if np.isfinite(gt_r).any():
        r_ref, r_src = float(np.nanmedian(gt_r)), "median ground-truth radius"
    elif np.isfinite(table["radius_m"]).any():
        r_ref, r_src = float(np.nanmedian(table["radius_m"])), "median recommended radius"
    else:
        r_ref, r_src = 0.0375, "7.5 cm reference apple"
    summary["crb_curve"] = {
        "radius_m": r_ref, "radius_source": r_src, "range_m": CRB_RANGES_M.tolist(),
        "diameter_sigma_mm": [crb.diameter_sigma_mm(r_ref, r, subpixel_samples=4) for r in CRB_RANGES_M],
        "diameter_sigma_mm_half_visible": [crb.diameter_sigma_mm(r_ref, r, 0.5, subpixel_samples=4)
                                           for r in CRB_RANGES_M],
        "diameter_sigma_mm_independent": [crb.diameter_sigma_mm(r_ref, r, subpixel_samples=4, correlated=False)
                                          for r in CRB_RANGES_M],
    }

    # Accuracy against ground truth.
    has_gt = table.has_ground_truth
    summary["has_ground_truth"] = has_gt
    summary["ground_truth"] = truth_info or ({"source": "gt_* columns of the input"} if has_gt else None)
    if truth_info is not None and truth_info.get("n_matched_rows", 0) == 0 and truth_info.get("no_match_note"):
        notes.append(truth_info["no_match_note"])
    elif truth_info is not None and truth_info.get("n_matched_rows", 0) == 0:
        notes.append(
            f"Ground truth {truth_info.get('source')} matched no apple: its IDs ({truth_info.get('truth_ids')}) "
            f"do not occur in the run's {truth_info.get('key')} column ({truth_info.get('run_ids') or 'none'}). "
            "The report is shown without ground truth.")
    if has_gt:
        summary["accuracy"] = _accuracy(table, crb, notes)
    else:
        summary["accuracy"] = None
        if n and truth_info is None:
            notes.append("No ground truth (gt_* columns empty, no --ground-truth given): accuracy tables, "
                         "error plots and the axis error are not shown; agreement and consistency are.")

    # One fused row per counted apple (what apples_unique.csv of the run holds).
    summary["per_apple"] = {"rows": per_apple, "fusion_errors": fusion_errors(table, per_apple),
                            "definition": "fused over each apple's frames with status ok: inverse-variance weighted "
                                          "diameter (its 1-sigma keeps the error its frames share: "
                                          "applefit.results.fuse_radius); center of its last frame in that "
                                          "frame's camera frame; mean axis in the camera frame"}
    if len(table) and count_definition != COUNT_DEFINITION:
        notes.append(f"Apples counted: {count_definition}.")
    summary["notes"] = notes
    summary["headline"] = _headline(summary)
    return summary


def agreement_mm(table: ApplesTable, a: str, b: str) -> dict[str, float]:
    """Bland-Altman of the diameters of methods ``a`` and ``b`` (mm)."""
    return bland_altman(2.0 * table[METHOD_BY_KEY[a].column], 2.0 * table[METHOD_BY_KEY[b].column])


def _accuracy(table: ApplesTable, crb: CrbModel, notes: list[str]) -> dict[str, Any]:
    errors = diameter_errors_m(table)
    gt_rows = np.isfinite(table["gt_radius_m"])
    dist = truth_distance_m(table)
    vis = table["gt_visible_fraction"]
    crb_row = np.array([crb.diameter_sigma_mm(r, d, v) if g else np.nan
                        for r, d, v, g in zip(table["gt_radius_m"], dist, vis, gt_rows, strict=True)])
    out: dict[str, Any] = {
        "n_rows_with_truth": int(gt_rows.sum()),
        "all": {k: error_stats(e) for k, e in errors.items()},
        "crb_all_rms_mm": _rms(crb_row[gt_rows].tolist()),
    }
    out["all_vs_truth_bland_altman"] = {m.key: bland_altman(2.0 * table[m.column], 2.0 * table["gt_radius_m"])
                                        for m in METHODS}
    dbins = distance_bin_masks(dist)
    out["distance_bins"] = binned_accuracy(errors, dbins)
    for row, (_, mask) in zip(out["distance_bins"], dbins, strict=True):
        row["crb_rms_mm"] = _rms(crb_row[mask & gt_rows].tolist())
    below = [row["bin"] for row in out["distance_bins"]
             if row["methods"]["sphere"]["n"] >= 10 and np.isfinite(row["crb_rms_mm"])
             and row["methods"]["sphere"]["rmse_mm"] < 0.8 * row["crb_rms_mm"]]
    if below:
        notes.append(
            f"The sphere fit's RMSE is below the depth-only precision limit in {', '.join(below)}: the data's depth "
            "noise is lower or less correlated than the model the limit assumes "
            f"(sigma_disparity {crb.noise.sigma_disparity_px} px, correlation {crb.correlation_length_px:.2f} px). "
            "Set --depth-noise-px / --correlation-length-px to the camera that recorded it.")
    outside = gt_rows & ~np.any([m for _, m in dbins], axis=0)
    if outside.any():
        notes.append(f"{int(outside.sum())} row(s) with ground truth lie outside the distance bins "
                     "(0.3-2.0 m); they count in 'all' only.")
    if np.isfinite(vis[gt_rows]).any():
        vbins = visibility_bin_masks(vis)
        out["visibility_bins"] = binned_accuracy(errors, vbins)
        for row, (_, mask) in zip(out["visibility_bins"], vbins, strict=True):
            row["crb_rms_mm"] = _rms(crb_row[mask & gt_rows].tolist())
    else:
        out["visibility_bins"] = None
        notes.append("Ground truth has no visible fraction: the visibility bins are not shown.")
    # 3D axis error, where both axes are known.
    axis = np.column_stack((table["axis_x"], table["axis_y"], table["axis_z"]))
    gt_axis = np.column_stack((table["gt_axis_x"], table["gt_axis_y"], table["gt_axis_z"]))
    angle = axis_angle_deg(axis, gt_axis)
    if np.isfinite(angle).any():
        status = table["axis_status"]
        out["axis"] = {
            "all": angle_stats(angle),
            "by_status": {s: angle_stats(angle[status == s]) for s in sorted(set(status[np.isfinite(angle)].tolist()))},
            "distance_bins": [{"bin": label, **angle_stats(angle[mask])} for label, mask in dbins],
            "n_rows_with_true_axis": int(np.isfinite(gt_axis).all(axis=1).sum()),
        }
    else:
        out["axis"] = None
        if not np.isfinite(gt_axis).all(axis=1).any():
            notes.append("Ground truth has no axis: the 3D axis error is not shown.")
        else:
            notes.append("No apple has an estimated 3D axis (no stem/base keypoints seen): the axis error is not "
                         "shown.")
    return out


def _headline(s: dict[str, Any]) -> dict[str, Any]:
    ov = s["overview"]
    head: dict[str, Any] = {
        "rows": s["input"]["rows"],
        "unique_ids": s["input"]["unique_ids"],
        "apples_counted": s["input"]["apples_counted"],
        "frames": s["input"]["frames"],
        "has_ground_truth": s["has_ground_truth"],
        "mean_diameter_cm": {k: v["mean_cm"] for k, v in ov.items()},
        "band_share": {k: v["band_share"] for k, v in ov.items()},
        "mean_distance_m": ov["recommended"]["mean_distance_m"],
        "circle_minus_sphere_bias_mm": s["agreement"]["circle_vs_sphere"]["bias_mm"],
        "pooled_frame_sd_mm": {k: v["pooled_sd_mm"] for k, v in s["consistency"].items()},
    }
    if s["accuracy"]:
        head["mae_mm"] = {k: v["mae_mm"] for k, v in s["accuracy"]["all"].items()}
        head["rmse_mm"] = {k: v["rmse_mm"] for k, v in s["accuracy"]["all"].items()}
        head["bias_mm"] = {k: v["bias_mm"] for k, v in s["accuracy"]["all"].items()}
        head["crb_rms_mm"] = s["accuracy"]["crb_all_rms_mm"]
        axis = s["accuracy"]["axis"]
        head["axis_median_deg"] = axis["all"]["median_deg"] if axis else float("nan")
    return head


def jsonable(value: Any) -> Any:
    """The summary with NaN/inf as None and numpy scalars as Python numbers (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        x = float(value)
        return x if math.isfinite(x) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    return value


__all__ = ["AGREEMENT_PAIRS", "CrbModel", "jsonable", "summarize"]
