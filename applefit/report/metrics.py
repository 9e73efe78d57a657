"""Numbers of the report: error statistics per bin, Bland-Altman agreement, band share, per-apple consistency.

Everything works on :class:`applefit.results.ApplesTable` columns (numpy) and
returns plain dicts of floats (NaN where a number cannot be computed), so the
same values go into the HTML tables and the JSON summary.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from applefit.results import ApplesTable


@dataclass(frozen=True, slots=True)
class Method:
    """One sizing method: its key, the CSV column with its radius, and its label."""

    key: str
    column: str
    label: str
    color: str


#: The methods compared, in display order.
METHODS: tuple[Method, ...] = (
    Method("circle", "circle_radius_m", "Thesis circle", "#d95f02"),
    Method("circle_pc", "circle_pc_radius_m", "Perspective-correct circle", "#7570b3"),
    Method("caliper", "caliper_radius_m", "Caliper across the stem axis", "#e7298a"),
    Method("sphere", "sphere_radius_m", "Sphere fit", "#1b6ac9"),
    Method("recommended", "radius_m", "Recommended", "#1b9e77"),
)
METHOD_BY_KEY = {m.key: m for m in METHODS}

#: Distance bins (metres, lo <= d < hi; d = depth Z of the apple centre), as in ``applefit bench accuracy``.
DISTANCE_BINS_M: tuple[tuple[float, float], ...] = ((0.3, 0.6), (0.6, 1.0), (1.0, 1.5), (1.5, 2.0))
#: Visible-fraction bins (lo < v <= hi) with their labels.
VISIBILITY_BINS: tuple[tuple[float, float, str], ...] = (
    (0.8, 1.0, ">80 %"), (0.5, 0.8, "50-80 %"), (0.3, 0.5, "30-50 %"))

#: The thesis's published figures (section 6.4, circle method on ROS bags of apple trees; the
#: band comes from a 7.5 x 7.5 x 6.5 cm plastic reference apple, table 6.5). Reference only.
THESIS_REFERENCE: dict[str, Any] = {
    "source": "thesis section 6.4 (circle method, ROS bags of apple trees; not measured by applefit)",
    "reference_diameter_cm": 7.5,
    "band_cm": [6.5, 8.5],
    "share_in_band": 0.8305,
    "n_apples": 118,
    "mean_diameter_cm": 7.86,
    "mean_distance_m": 1.62,
}


def _finite(*arrays: np.ndarray) -> np.ndarray:
    keep = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        keep &= np.isfinite(a)
    return keep


def error_stats(err_m: np.ndarray) -> dict[str, float]:
    """MAE, bias, RMSE (mm) and the shares within +/-5 mm and +/-10 mm of errors ``err_m`` (metres, NaN ignored)."""
    e = np.asarray(err_m, dtype=float)
    e = e[np.isfinite(e)] * 1000.0
    n = int(e.size)
    if n == 0:
        nan = float("nan")
        return {"n": 0, "mae_mm": nan, "bias_mm": nan, "rmse_mm": nan, "median_abs_mm": nan,
                "p95_abs_mm": nan, "within_5mm": nan, "within_10mm": nan}
    a = np.abs(e)
    return {
        "n": n,
        "mae_mm": float(a.mean()),
        "bias_mm": float(e.mean()),
        "rmse_mm": float(math.sqrt(float(np.mean(e * e)))),
        "median_abs_mm": float(np.median(a)),
        "p95_abs_mm": float(np.percentile(a, 95)),
        "within_5mm": float(np.mean(a <= 5.0)),
        "within_10mm": float(np.mean(a <= 10.0)),
    }


def bland_altman(a_m: np.ndarray, b_m: np.ndarray) -> dict[str, float]:
    """Agreement of two measurements (metres in, mm out): bias = mean(a - b), limits bias +/- 1.96 SD."""
    a, b = np.asarray(a_m, float), np.asarray(b_m, float)
    keep = _finite(a, b)
    d = (a[keep] - b[keep]) * 1000.0
    n = int(d.size)
    nan = float("nan")
    if n == 0:
        return {"n": 0, "bias_mm": nan, "sd_mm": nan, "loa_low_mm": nan, "loa_high_mm": nan}
    sd = float(d.std(ddof=1)) if n > 1 else nan
    bias = float(d.mean())
    return {"n": n, "bias_mm": bias, "sd_mm": sd, "loa_low_mm": bias - 1.96 * sd, "loa_high_mm": bias + 1.96 * sd}


def distance_bin_masks(distance_m: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(label, mask) per distance bin."""
    d = np.asarray(distance_m, float)
    return [(f"{lo:.1f}-{hi:.1f} m", (d >= lo) & (d < hi)) for lo, hi in DISTANCE_BINS_M]


def visibility_bin_masks(visible_fraction: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(label, mask) per visible-fraction bin."""
    v = np.asarray(visible_fraction, float)
    return [(label, (v > lo) & (v <= hi)) for lo, hi, label in VISIBILITY_BINS]


def diameter_summary(diameter_m: np.ndarray, ids: np.ndarray, band_cm: tuple[float, float] | None) -> dict[str, Any]:
    """Distribution of one method's diameters: count, mean/median/SD (cm), share in the band.

    The band share is given per detection (row) and per tracked apple (its mean
    diameter over its frames).
    """
    d = np.asarray(diameter_m, float)
    keep = np.isfinite(d)
    dc = d[keep] * 100.0
    nan = float("nan")
    out: dict[str, Any] = {"n": int(dc.size), "mean_cm": nan, "median_cm": nan, "sd_cm": nan,
                           "min_cm": nan, "max_cm": nan, "band_share": nan, "n_apples": 0,
                           "band_share_per_apple": nan}
    if dc.size == 0:
        return out
    out.update(mean_cm=float(dc.mean()), median_cm=float(np.median(dc)),
               sd_cm=float(dc.std(ddof=1)) if dc.size > 1 else nan, min_cm=float(dc.min()), max_cm=float(dc.max()))
    per_apple = _group_means(np.asarray(ids)[keep], dc)
    out["n_apples"] = int(per_apple.size)
    if band_cm is not None:
        lo, hi = band_cm
        out["band_share"] = float(np.mean((dc >= lo) & (dc <= hi)))
        out["band_share_per_apple"] = float(np.mean((per_apple >= lo) & (per_apple <= hi)))
    return out


def _group_means(ids: np.ndarray, values: np.ndarray) -> np.ndarray:
    if values.size == 0:
        return values
    uniq, inv = np.unique(ids, return_inverse=True)
    return np.bincount(inv, weights=values, minlength=len(uniq)) / np.bincount(inv, minlength=len(uniq))


def per_apple_spread(ids: np.ndarray, diameter_m: np.ndarray, *, min_frames: int = 2) -> dict[str, Any]:
    """Spread of each tracked apple's diameter over its frames (a precision measure needing no truth).

    Returns per-apple SDs (mm) for apples seen in at least ``min_frames`` frames
    with a finite value, their median and p90, and the pooled within-apple SD
    sqrt(sum (n_i - 1) s_i^2 / sum (n_i - 1)).
    """
    ids = np.asarray(ids)
    d = np.asarray(diameter_m, float) * 1000.0
    keep = np.isfinite(d)
    ids, d = ids[keep], d[keep]
    nan = float("nan")
    empty = {"n_apples": 0, "min_frames": min_frames, "median_sd_mm": nan, "p90_sd_mm": nan,
             "pooled_sd_mm": nan, "ids": [], "sd_mm": [], "n_frames": [], "mean_mm": []}
    if d.size == 0:
        return empty
    uniq, inv = np.unique(ids, return_inverse=True)
    count = np.bincount(inv, minlength=len(uniq))
    mean = np.bincount(inv, weights=d, minlength=len(uniq)) / count
    ss = np.bincount(inv, weights=(d - mean[inv]) ** 2, minlength=len(uniq))
    sel = count >= min_frames
    if not sel.any():
        return empty
    sd = np.sqrt(ss[sel] / (count[sel] - 1))
    return {
        "n_apples": int(sel.sum()),
        "min_frames": min_frames,
        "median_sd_mm": float(np.median(sd)),
        "p90_sd_mm": float(np.percentile(sd, 90)),
        "pooled_sd_mm": float(math.sqrt(ss[sel].sum() / (count[sel] - 1).sum())),
        "ids": uniq[sel].tolist(),
        "sd_mm": sd.tolist(),
        "n_frames": count[sel].tolist(),
        "mean_mm": mean[sel].tolist(),
    }


def ids_with_changing_truth(table: ApplesTable) -> tuple[int, int]:
    """(IDs seen in >= 2 rows, of those the IDs whose ground truth changes between rows).

    An ID whose true apple (``gt_id``, else ``gt_radius_m``) changes is either a
    tracker ID switch or, when most IDs do, data of independent frames whose IDs
    restart per frame (``applefit bench accuracy``): then the IDs do not follow apples.
    """
    ids = table["ID"]
    if len(ids) == 0:
        return 0, 0
    key = np.where(np.isfinite(table["gt_id"]), table["gt_id"], table["gt_radius_m"] * 1e6)
    uniq, inv, count = np.unique(ids, return_inverse=True, return_counts=True)
    known = np.isfinite(key)
    lo = np.full(len(uniq), np.inf)
    hi = np.full(len(uniq), -np.inf)
    np.minimum.at(lo, inv[known], key[known])
    np.maximum.at(hi, inv[known], key[known])
    multi = count >= 2
    changing = multi & np.isfinite(lo) & (hi - lo > 1e-3)
    return int(multi.sum()), int(changing.sum())


def axis_angle_deg(axis: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Angle in degrees between estimated and true axes, (N, 3) each (directed: base -> stem); NaN if unknown."""
    a, t = np.asarray(axis, float), np.asarray(truth, float)
    na, nt = np.linalg.norm(a, axis=1), np.linalg.norm(t, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", a, t) / (na * nt)
    angle: np.ndarray = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return angle


def angle_stats(angle_deg: np.ndarray) -> dict[str, float]:
    a = np.asarray(angle_deg, float)
    a = a[np.isfinite(a)]
    nan = float("nan")
    if a.size == 0:
        return {"n": 0, "median_deg": nan, "mean_deg": nan, "p90_deg": nan, "within_10deg": nan}
    return {"n": int(a.size), "median_deg": float(np.median(a)), "mean_deg": float(a.mean()),
            "p90_deg": float(np.percentile(a, 90)), "within_10deg": float(np.mean(a <= 10.0))}


def truth_distance_m(table: ApplesTable) -> np.ndarray:
    """Distance used for the bins: depth Z of the true centre where known, else of the estimated centre.

    Depth Z (along the optical axis), as ``applefit bench accuracy`` bins, so both
    give the same tables for the same apples.
    """
    return np.where(np.isfinite(table["gt_z_m"]), table["gt_z_m"], table["Z_m"])


def diameter_errors_m(table: ApplesTable) -> dict[str, np.ndarray]:
    """Per method: diameter error 2 (r - r_gt) in metres per row (NaN where either is unknown)."""
    gt = table["gt_radius_m"]
    return {m.key: 2.0 * (table[m.column] - gt) for m in METHODS}


def binned_accuracy(errors: dict[str, np.ndarray], bins: Sequence[tuple[str, np.ndarray]]) -> list[dict[str, Any]]:
    """Per bin: label, rows in the bin, and :func:`error_stats` per method."""
    out = []
    for label, mask in bins:
        out.append({"bin": label, "n_rows": int(mask.sum()),
                    "methods": {k: error_stats(e[mask]) for k, e in errors.items()}})
    return out


__all__ = [
    "DISTANCE_BINS_M",
    "METHODS",
    "METHOD_BY_KEY",
    "THESIS_REFERENCE",
    "VISIBILITY_BINS",
    "Method",
    "angle_stats",
    "axis_angle_deg",
    "binned_accuracy",
    "bland_altman",
    "diameter_errors_m",
    "diameter_summary",
    "distance_bin_masks",
    "error_stats",
    "ids_with_changing_truth",
    "per_apple_spread",
    "truth_distance_m",
    "visibility_bin_masks",
]
