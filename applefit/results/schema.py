"""The schema of the results CSV (``apples.csv``): its columns, their types, and one row per apple.

The thesis columns come first, exactly as the thesis debug CSV (ID, Timestamp,
X_m, Y_m, Z_m, Radius_cm, Theta_rad), then both methods' raw estimates, the 3D
axis, quality figures and, when known, the ground truth (``gt_*``; empty when
unknown). :class:`~applefit.results.ResultsCsvWriter` writes it, ``applefit run`` and
``applefit bench accuracy --csv`` produce it, :func:`~applefit.results.read_apples_csv`
reads it back into an :class:`~applefit.results.ApplesTable`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from applefit.results.apple import AppleEstimate

#: The thesis debug CSV columns (Radius in cm as the thesis).
THESIS_COLUMNS: tuple[str, ...] = ("ID", "Timestamp", "X_m", "Y_m", "Z_m", "Radius_cm", "Theta_rad")

#: Every column of ``apples.csv``, in order: the file format (readers of the CSV rely on these names).
COLUMNS: tuple[str, ...] = (
    *THESIS_COLUMNS,
    "frame", "confirmed", "radius_m", "radius_sigma_m", "method", "circle_radius_m", "circle_pc_radius_m",
    "caliper_radius_m", "sphere_radius_m", "sphere_x_m", "sphere_y_m", "sphere_z_m",
    "axis_x", "axis_y", "axis_z", "axis_status", "status",
    "score", "n_points", "inlier_ratio", "cap_angle_deg", "distance_m",
    "gt_id", "gt_radius_m", "gt_visible_fraction", "gt_x_m", "gt_y_m", "gt_z_m", "gt_axis_x", "gt_axis_y", "gt_axis_z",
)

#: Columns a file must have to be read (a thesis-style CSV with only these works too).
REQUIRED_COLUMNS: tuple[str, ...] = ("ID", "Timestamp", "X_m", "Y_m", "Z_m", "Radius_cm")

#: Integer columns (never empty in a valid file; ``n_points`` empty reads as 0).
INT_COLUMNS: frozenset[str] = frozenset({"ID", "frame", "n_points"})
#: Text columns.
STR_COLUMNS: frozenset[str] = frozenset({"method", "axis_status", "status"})
#: Everything else is float; empty cells read as NaN. ``gt_id`` is float so that
#: "unknown" can be NaN (IDs are exact in float64 up to 2**53); ``confirmed`` (1: the
#: apple's track counted as an apple by this frame, 0: still tentative) is float so that a
#: CSV written before the column existed reads as NaN, "not known".
FLOAT_COLUMNS: frozenset[str] = frozenset(COLUMNS) - INT_COLUMNS - STR_COLUMNS

GT_COLUMNS: tuple[str, ...] = tuple(c for c in COLUMNS if c.startswith("gt_"))


def format_cell(value: Any, column: str) -> str:
    """One CSV cell: NaN/None -> empty, floats with enough digits for micrometres."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if not math.isfinite(x):
            return ""
        # Stamps are ~1.7e9 s: keep nanoseconds; other values: 10 significant digits.
        return f"{x:.9f}" if column == "Timestamp" else f"{x:.10g}"
    return str(value)


def _truth_get(gt: Any, name: str) -> Any:
    if isinstance(gt, Mapping):
        return gt.get(name)
    return getattr(gt, name, None)


def estimate_row(
    apple: AppleEstimate,
    *,
    apple_id: int,
    timestamp_s: float,
    frame: int,
    score: float = float("nan"),
    confirmed: bool | None = None,
    gt: Any = None,
) -> dict[str, Any]:
    """One CSV row (column -> value) from an :class:`AppleEstimate`.

    ``gt`` is optional ground truth: an ``applefit.synth.AppleTruth`` or any object
    or mapping with ``apple_id``, ``radius`` (m), ``visible_fraction``, ``center``
    (3,) m and ``axis`` (3,). ``distance_m`` is the range from the camera origin to
    the recommended center. ``confirmed``: whether the apple's track counts as an apple
    by this frame (None: not known, the cell stays empty).
    """
    center = np.asarray(apple.center, dtype=float).reshape(3)
    sphere = np.asarray(apple.sphere_center, dtype=float).reshape(3)
    axis = np.full(3, np.nan) if apple.axis is None else np.asarray(apple.axis, dtype=float).reshape(3)
    row: dict[str, Any] = {
        "ID": int(apple_id),
        "Timestamp": float(timestamp_s),
        "X_m": center[0], "Y_m": center[1], "Z_m": center[2],
        "Radius_cm": float(apple.radius) * 100.0,
        "Theta_rad": float(apple.theta),
        "frame": int(frame),
        "confirmed": None if confirmed is None else int(bool(confirmed)),
        "radius_m": float(apple.radius),
        "radius_sigma_m": float(apple.radius_sigma),
        "method": apple.method,
        "circle_radius_m": float(apple.circle_radius),
        "circle_pc_radius_m": float(apple.circle_pc_radius),
        "caliper_radius_m": float(apple.caliper_radius),
        "sphere_radius_m": float(apple.sphere_radius),
        "sphere_x_m": sphere[0], "sphere_y_m": sphere[1], "sphere_z_m": sphere[2],
        "axis_x": axis[0], "axis_y": axis[1], "axis_z": axis[2],
        "axis_status": apple.axis_status,
        "status": apple.status,
        "score": float(score),
        "n_points": int(apple.n_points),
        "inlier_ratio": float(apple.inlier_ratio),
        "cap_angle_deg": float(apple.cap_angle_deg),
        "distance_m": float(np.linalg.norm(center)),
    }
    if gt is not None:
        gid = _truth_get(gt, "apple_id")
        gc = _truth_get(gt, "center")
        ga = _truth_get(gt, "axis")
        gc = np.full(3, np.nan) if gc is None else np.asarray(gc, dtype=float).reshape(3)
        ga = np.full(3, np.nan) if ga is None else np.asarray(ga, dtype=float).reshape(3)
        radius = _truth_get(gt, "radius")
        vis = _truth_get(gt, "visible_fraction")
        row.update({
            "gt_id": None if gid is None else int(gid),
            "gt_radius_m": None if radius is None else float(radius),
            "gt_visible_fraction": None if vis is None else float(vis),
            "gt_x_m": gc[0], "gt_y_m": gc[1], "gt_z_m": gc[2],
            "gt_axis_x": ga[0], "gt_axis_y": ga[1], "gt_axis_z": ga[2],
        })
    return row
