"""One row per counted apple: the count definition and the per-apple CSV (``apples_unique.csv``).

**What counts as an apple.** An apple ID of ``apples.csv`` counts when its track was
confirmed (``confirmed`` is 1 in at least one of its rows: the tracker counted it on
evidence, :mod:`applefit.track`). Rows of IDs that never got there are tentative
tracks (false detections, apples seen too briefly). ``applefit run``'s summary, the
``apples_unique.csv`` rows, ``applefit report`` and the ROS node's "unique apples" all
use this definition. A CSV written before the ``confirmed`` column existed cannot tell:
there every ID counts, and :func:`counted_ids` says so.

**The fused estimate** of each counted apple over its frames (:func:`fuse_apples`):

- diameter: the inverse-variance weighted mean of the per-frame recommended radii over the
  frames measured (any status, border-cut frames with their larger sigma; weights
  1 / sigma**2, sigma the frame's relative ``radius_sigma_m`` at the median radius, so a
  frame that measured the apple small is not favoured for its smaller sigma), after
  dropping frames more than ``outlier_sigma`` of their own sigma from the weighted
  median (a merged neighbour, a glitch), or, with at least :data:`MIN_FRAMES_FOR_SPREAD`
  frames, more than ``outlier_sigma`` times the frames' own spread (the median absolute
  deviation scaled to a sigma): the per-frame sigmas are cautious, so an outlier can hide
  inside them. Its 1-sigma does not shrink as 1 / sqrt(frames):
  frames of one apple share part of their error (its shape, a mask that misses the same
  hidden part in every frame). With ``frame_correlation`` rho, the share of a frame's error
  variance that all its frames share, the variance is rho times the frames' typical
  (harmonic-mean) variance plus (1 - rho) over the sum of the weights, the latter scaled up by
  the Birge ratio (chi-square per degree of freedom over 1 - rho) when the frames scatter more
  than their sigmas say. One frame keeps its own sigma; many tend to sqrt(rho) of it.
- center: the last frame's recommended center, in that frame's camera frame
  (``center_frame``): the camera moves, and applefit has no odometry to bring earlier
  frames' centers into one frame.
- axis: the sign-aligned mean of the per-frame unit axes, in the camera frame: valid while
  the camera turns little between the apple's frames (it moves along a row).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from applefit.errors import InputError
from applefit.results.schema import format_cell
from applefit.results.table import ApplesTable

#: The columns of ``apples_unique.csv``, in order.
UNIQUE_COLUMNS: tuple[str, ...] = (
    "ID", "n_frames", "n_fused", "first_frame", "last_frame",
    "diameter_m", "diameter_sigma_m", "frame_diameter_sd_m",
    "X_m", "Y_m", "Z_m", "center_frame", "axis_x", "axis_y", "axis_z", "n_axis", "score_mean",
    "gt_id", "gt_diameter_m",
)

#: Share of a frame's diameter error variance that every frame of the same apple shares
#: (:func:`fuse_radius`); estimated on synthetic tree-row bags with ``applefit bench track``
#: (docs/performance.md, "Tracking and counting").
FRAME_CORRELATION = 0.5

#: Frames an apple needs before their own spread (median absolute deviation) bounds its outliers.
MIN_FRAMES_FOR_SPREAD = 5
#: The median absolute deviation of normally distributed values times this is their sigma.
MAD_TO_SIGMA = 1.4826
#: The smallest frame-to-frame spread (m) the outlier bound assumes: a tenth of a millimetre.
MIN_SPREAD_M = 1e-4

#: How a counted apple is defined (printed by ``applefit run`` and the report).
COUNT_DEFINITION = "apple IDs whose track was confirmed on evidence (tentative tracks left out)"
LEGACY_COUNT_DEFINITION = ("every apple ID (this CSV has no 'confirmed' column, so tentative tracks cannot be told "
                           "apart and are counted too)")


def counted_ids(table: ApplesTable) -> tuple[np.ndarray, str]:
    """The apple IDs that count (sorted) and the definition used (:data:`COUNT_DEFINITION`)."""
    ids = table["ID"]
    confirmed = table["confirmed"]
    if len(table) and not np.isfinite(confirmed).any():
        return np.unique(ids), LEGACY_COUNT_DEFINITION
    return np.unique(ids[np.nan_to_num(confirmed, nan=0.0) > 0.5]), COUNT_DEFINITION


def fuse_radius(radius_m: np.ndarray, sigma_m: np.ndarray, *, outlier_sigma: float = 3.0,
                frame_correlation: float = FRAME_CORRELATION) -> tuple[float, float, int]:
    """Fused radius, its 1-sigma (m) and the number of frames used (module docstring).

    Frames with a non-finite radius or a sigma that is not positive are left out; none
    left gives NaN. ``frame_correlation`` in [0, 1): 0 treats the frames as independent.
    """
    if not 0.0 <= frame_correlation < 1.0:
        raise InputError(f"frame_correlation must be in [0, 1), got {frame_correlation}")
    r = np.asarray(radius_m, dtype=float)
    s = np.asarray(sigma_m, dtype=float)
    good = np.isfinite(r) & np.isfinite(s) & (s > 0)
    r, s = r[good], s[good]
    if not r.size:
        return float("nan"), float("nan"), 0
    # The per-frame sigma grows with the radius measured (its terms are shares of it), so
    # 1 / sigma^2 would favour the frames that measured the apple small: weigh by the
    # relative sigma at the median radius instead.
    if np.all(r > 0):
        s = s / r * float(np.median(r))
    w = 1.0 / (s * s)
    order = np.argsort(r)
    cum = np.cumsum(w[order])
    median = float(r[order][np.searchsorted(cum, 0.5 * cum[-1])])
    bound = outlier_sigma * s
    if r.size >= MIN_FRAMES_FOR_SPREAD:
        spread = MAD_TO_SIGMA * float(np.median(np.abs(r - median)))  # about the same (weighted) median
        # A floor so that frames agreeing to the last digit do not reject every other one.
        bound = np.minimum(bound, outlier_sigma * max(spread, MIN_SPREAD_M))
    keep = np.abs(r - median) <= bound
    if not keep.any():
        keep = np.abs(r - median) == np.abs(r - median).min()
    r, w = r[keep], w[keep]
    total = float(np.sum(w))
    mean = float(np.sum(w * r) / total)
    rho = float(frame_correlation)
    independent = (1.0 - rho) / total
    if r.size > 1:
        # The scatter about the mean shows only the part of the error that differs frame to frame.
        chi2 = float(np.sum(w * (r - mean) ** 2)) / (r.size - 1)
        independent *= max(1.0, chi2 / (1.0 - rho))
    shared = rho * r.size / total
    return mean, math.sqrt(independent + shared), int(r.size)


def frame_correlation(tables: Sequence[ApplesTable]) -> tuple[float, int]:
    """Estimate :data:`FRAME_CORRELATION` from runs with truth: (rho, apples used).

    For every counted apple of each table with at least two ``ok`` frames matched to its true
    apple (``gt_id``, the apple's most frequent one), the frames' radius errors in units of
    their own ``radius_sigma_m``. Their variance about each apple's mean is the part that
    differs frame to frame (pooled over the apples); the apples' mean errors vary by the shared
    part plus that part over the frames. rho = shared / (shared + frame to frame); NaN without
    apples.
    """
    means, counts, within_ss = [], [], 0.0
    for table in tables:
        ids, _ = counted_ids(table)
        for apple_id in ids:
            t = table.select((table["ID"] == apple_id) & (table["status"] == "ok") & np.isfinite(table["radius_m"])
                             & np.isfinite(table["gt_radius_m"]) & (table["radius_sigma_m"] > 0))
            if len(t) < 2:
                continue
            values, n = np.unique(t["gt_id"], return_counts=True)
            t = t.select(t["gt_id"] == values[np.argmax(n)])
            if len(t) < 2:
                continue
            z = (t["radius_m"] - t["gt_radius_m"]) / t["radius_sigma_m"]
            means.append(float(z.mean()))
            counts.append(len(z))
            within_ss += float(np.sum((z - z.mean()) ** 2))
    if not means:
        return float("nan"), 0
    m, n_frames = np.array(means), np.array(counts, float)
    within = within_ss / float(np.sum(n_frames - 1))
    shared = max(float(np.mean(m * m - within / n_frames)), 0.0)
    return shared / (shared + within), len(means)


def fuse_apples(table: ApplesTable, *, ids: np.ndarray | None = None, outlier_sigma: float = 3.0,
                frame_correlation: float = FRAME_CORRELATION) -> list[dict[str, Any]]:
    """One row (:data:`UNIQUE_COLUMNS`) per apple ID of ``table``: the counted IDs unless ``ids`` is given."""
    if ids is None:
        ids, _ = counted_ids(table)
    rows: list[dict[str, Any]] = []
    all_ids = table["ID"]
    for apple_id in np.asarray(ids, dtype=np.int64):
        t = table.select(all_ids == apple_id)
        if not len(t):
            continue
        # Every measured frame, border-cut ones too: their 1-sigma carries the cut, and an apple that
        # is at the image's edge in most frames would otherwise rest on the few where it is whole.
        use = np.isfinite(t["radius_m"])
        radius, sigma, n_fused = fuse_radius(t["radius_m"][use], t["radius_sigma_m"][use], outlier_sigma=outlier_sigma,
                                             frame_correlation=frame_correlation)
        frames = t["frame"]
        centers = np.stack([t["X_m"], t["Y_m"], t["Z_m"]], axis=1)
        has_center = np.all(np.isfinite(centers), axis=1)
        last = int(np.flatnonzero(has_center)[np.argmax(frames[has_center])]) if has_center.any() else -1
        axes = np.stack([t["axis_x"], t["axis_y"], t["axis_z"]], axis=1)
        axes = axes[np.all(np.isfinite(axes), axis=1)]
        axis = np.full(3, np.nan)
        if len(axes):
            # Align signs with the first axis (they are unit vectors base -> stem, but be safe), then average.
            axes = axes * np.where(axes @ axes[0] < 0, -1.0, 1.0)[:, None]
            mean_axis = axes.mean(axis=0)
            norm = float(np.linalg.norm(mean_axis))
            if norm > 0:
                axis = mean_axis / norm
        gt_ids = t["gt_id"][np.isfinite(t["gt_id"])]
        gt_id: int | None = None
        gt_diameter = float("nan")
        if gt_ids.size:
            values, counts = np.unique(gt_ids, return_counts=True)
            gt_id = int(values[np.argmax(counts)])
            gt_diameter = 2.0 * float(np.nanmean(t["gt_radius_m"][t["gt_id"] == gt_id]))
        frame_d = 2.0 * t["radius_m"][use]
        rows.append({
            "ID": int(apple_id), "n_frames": len(t), "n_fused": n_fused,
            "first_frame": int(frames.min()), "last_frame": int(frames.max()),
            "diameter_m": 2.0 * radius, "diameter_sigma_m": 2.0 * sigma,
            "frame_diameter_sd_m": float(np.std(frame_d, ddof=1)) if np.isfinite(frame_d).sum() > 1 else float("nan"),
            "X_m": centers[last, 0] if last >= 0 else float("nan"),
            "Y_m": centers[last, 1] if last >= 0 else float("nan"),
            "Z_m": centers[last, 2] if last >= 0 else float("nan"),
            "center_frame": int(frames[last]) if last >= 0 else None,
            "axis_x": axis[0], "axis_y": axis[1], "axis_z": axis[2], "n_axis": len(axes),
            "score_mean": float(np.nanmean(t["score"])) if np.isfinite(t["score"]).any() else float("nan"),
            "gt_id": gt_id, "gt_diameter_m": gt_diameter,
        })
    return rows


def write_unique_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write ``apples_unique.csv`` (:data:`UNIQUE_COLUMNS`); unknown columns are an :class:`InputError`."""
    path = Path(path)
    for r in rows:
        unknown = set(r) - set(UNIQUE_COLUMNS)
        if unknown:
            raise InputError(f"unknown apples_unique.csv column(s) {sorted(unknown)}")
    try:
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(UNIQUE_COLUMNS)
            w.writerows([format_cell(r.get(c), c) for c in UNIQUE_COLUMNS] for r in rows)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror}") from None
    return path


def read_unique_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``apples_unique.csv`` into float columns (``ID`` int64; empty cells NaN)."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"cannot read per-apple CSV {path}: {exc.strerror}") from None
    if not rows or "ID" not in rows[0]:
        raise InputError(f"per-apple CSV {path} has no header with an ID column")
    header = rows[0]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        try:
            values = [float(r[j]) if r[j].strip() else float("nan") for r in body]
        except (ValueError, IndexError):
            raise InputError(f"per-apple CSV {path}: column {name} has a value that is not a number") from None
        out[name] = np.array(values, dtype=float)
    out["ID"] = out["ID"].astype(np.int64)
    return out


def fusion_errors(table: ApplesTable, unique_rows: Sequence[Mapping[str, Any]]) -> dict[str, float | int]:
    """Diameter MAE (mm) of the fused estimate against the per-frame estimates, on the same apples.

    Over the apples with a ground-truth diameter and a fused value: ``fused_mae_mm`` is the
    mean |fused - truth|; ``frame_mae_mm`` the mean over the same apples of each apple's
    mean |per-frame - truth| over its frames with status ``ok`` (not cut by the border, with
    depth: the per-frame estimates to compare with; apples with none are left out), so every apple weighs
    the same in both; ``ratio`` = fused / frame; ``within_1sigma`` the share of those apples
    whose fused diameter is within its 1-sigma of the truth (0.68 if the sigmas are honest).
    """
    fused, frame, within = [], [], []
    for r in unique_rows:
        gt_d, d = float(r.get("gt_diameter_m", np.nan)), float(r.get("diameter_m", np.nan))
        if not (math.isfinite(gt_d) and math.isfinite(d)):
            continue
        t = table.select((table["ID"] == int(r["ID"])) & (table["status"] == "ok") & np.isfinite(table["radius_m"]))
        if not len(t):
            continue
        # Frames where the truth matched no apple (a merged neighbour) have no per-frame error.
        frame_err = np.abs(2.0 * t["radius_m"] - 2.0 * t["gt_radius_m"])
        if not np.isfinite(frame_err).any():
            continue
        fused.append(abs(d - gt_d))
        frame.append(float(np.nanmean(frame_err)))
        within.append(abs(d - gt_d) <= float(r.get("diameter_sigma_m", np.nan)))
    if not fused:
        return {"n_apples": 0, "fused_mae_mm": float("nan"), "frame_mae_mm": float("nan"), "ratio": float("nan"),
                "within_1sigma": float("nan")}
    f_mae, p_mae = 1000.0 * float(np.mean(fused)), 1000.0 * float(np.mean(frame))
    return {"n_apples": len(fused), "fused_mae_mm": f_mae, "frame_mae_mm": p_mae,
            "ratio": f_mae / p_mae if p_mae > 0 else float("nan"), "within_1sigma": float(np.mean(within))}
