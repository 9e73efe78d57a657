"""Figures of the report, rendered off-screen (Agg) to PNG and embedded as base64.

No pyplot: each figure is a standalone ``matplotlib.figure.Figure``, so nothing
global (backend, state) is touched and no display is needed. Every function
returns a ``data:image/png;base64,...`` URI, or None when there is nothing to draw.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from applefit.report.metrics import (
    DISTANCE_BINS_M,
    METHOD_BY_KEY,
    METHODS,
    VISIBILITY_BINS,
    axis_angle_deg,
    diameter_errors_m,
    per_apple_spread,
    truth_distance_m,
)
from applefit.results import ApplesTable

DPI = 100
TRUTH_COLOR = "#444444"
CRB_COLOR = "#000000"


def _figure(width_in: float, height_in: float, ncols: int = 1, nrows: int = 1) -> tuple[Figure, np.ndarray]:
    """A figure with an Agg canvas and its axes as an (nrows, ncols) array, grid on."""
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes: np.ndarray = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _bin_centers(bins: Sequence[tuple[float, float]]) -> np.ndarray:
    return np.array([(lo + hi) / 2 for lo, hi in bins])


def error_vs_distance(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """Signed diameter error vs distance (scatter) and RMSE per bin against the Cramer-Rao bound."""
    acc = summary.get("accuracy")
    if not acc:
        return None
    errors = diameter_errors_m(table)
    dist = truth_distance_m(table)
    fig, axes = _figure(11.0, 4.6, ncols=2)
    ax = axes[0, 0]
    rng = np.random.default_rng(0)
    for m in METHODS:
        e = errors[m.key] * 1000.0
        keep = np.isfinite(e) & np.isfinite(dist)
        if not keep.any():
            continue
        jitter = rng.uniform(-0.01, 0.01, keep.sum())  # separate the methods' dots a little
        ax.scatter(dist[keep] + jitter, e[keep], s=7, alpha=0.45, color=m.color, label=m.label, linewidths=0)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("distance: true depth Z of the apple centre (m)")
    ax.set_ylabel("diameter error, estimate - truth (mm)")
    ax.set_title("Diameter error vs distance")
    ax.legend(loc="best", fontsize=8, markerscale=2)
    _clip_y(ax, np.concatenate([errors[m.key] * 1000.0 for m in METHODS]))

    ax = axes[0, 1]
    centers = _bin_centers(DISTANCE_BINS_M)
    for m in METHODS:
        rmse = np.array([b["methods"][m.key]["rmse_mm"] for b in acc["distance_bins"]], float)
        if np.isfinite(rmse).any():
            # The recommended estimate often equals one of the others: draw it dashed and open so both show.
            style: dict[str, Any] = ({"ls": "--", "marker": "D", "mfc": "none", "ms": 8} if m.key == "recommended"
                                     else {"ls": "-", "marker": "o"})
            ax.plot(centers, rmse, color=m.color, label=f"{m.label} RMSE", **style)
    curve = summary["crb_curve"]
    r_cm = 200.0 * curve["radius_m"]
    length = summary["crb_model"]["correlation_length_px"]
    ax.plot(curve["range_m"], curve["diameter_sigma_mm"], "--", color=CRB_COLOR,
            label=f"depth-only precision limit, fully visible {r_cm:.1f} cm apple, noise corr. {length:.1f} px")
    ax.plot(curve["range_m"], curve["diameter_sigma_mm_half_visible"], ":", color=CRB_COLOR,
            label="precision limit, 50 % visible")
    if length > 0 and "diameter_sigma_mm_independent" in curve:
        ax.plot(curve["range_m"], curve["diameter_sigma_mm_independent"], "-", color="#999999", lw=0.9,
                label="Cramer-Rao bound if pixel noise were independent")
    crb_bins = np.array([b.get("crb_rms_mm", np.nan) for b in acc["distance_bins"]], float)
    if np.isfinite(crb_bins).any():
        ax.plot(centers, crb_bins, "s", color=CRB_COLOR, mfc="none", ms=8,
                label="precision limit of the apples in the bin (RMS)")
    ax.set_yscale("log")
    ax.set_xlabel("depth Z (m), bins " + ", ".join(f"{lo}-{hi}" for lo, hi in DISTANCE_BINS_M))
    ax.set_ylabel("diameter RMSE / 1-sigma bound (mm, log)")
    ax.set_title("Accuracy per distance bin vs the physical limit")
    ax.legend(loc="best", fontsize=7.5)
    return _png(fig)


def _clip_y(ax: Any, values: np.ndarray) -> None:
    """Limit the y axis to the 1st-99th percentile (+margin) so a few failures do not flatten the plot."""
    v = values[np.isfinite(values)]
    if v.size > 20:
        lo, hi = np.percentile(v, [1, 99])
        pad = 0.15 * (hi - lo + 1e-9)
        ax.set_ylim(min(lo - pad, -1.0), max(hi + pad, 1.0))


def error_vs_visibility(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """Signed diameter error vs visible fraction, with the MAE per visibility bin."""
    acc = summary.get("accuracy")
    if not acc or not acc.get("visibility_bins"):
        return None
    errors = diameter_errors_m(table)
    vis = table["gt_visible_fraction"] * 100.0
    fig, axes = _figure(11.0, 4.4, ncols=2)
    ax = axes[0, 0]
    for m in METHODS:
        e = errors[m.key] * 1000.0
        keep = np.isfinite(e) & np.isfinite(vis)
        if not keep.any():
            continue
        ax.scatter(vis[keep], e[keep], s=7, alpha=0.45, color=m.color, label=m.label, linewidths=0)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("visible fraction of the apple's silhouette (%)")
    ax.set_ylabel("diameter error, estimate - truth (mm)")
    ax.set_title("Diameter error vs visible fraction")
    ax.legend(loc="best", fontsize=8, markerscale=2)
    _clip_y(ax, np.concatenate([errors[m.key] * 1000.0 for m in METHODS]))
    ax = axes[0, 1]
    labels = [label for _, _, label in VISIBILITY_BINS]
    x = np.arange(len(labels))
    width = 0.8 / len(METHODS)
    for i, m in enumerate(METHODS):
        mae = [b["methods"][m.key]["mae_mm"] for b in acc["visibility_bins"]]
        ax.bar(x + (i - (len(METHODS) - 1) / 2) * width, np.asarray(mae, float), width, color=m.color, label=m.label)
    ax.set_xticks(x, labels)
    ax.set_xlabel("visible fraction bin")
    ax.set_ylabel("diameter MAE (mm)")
    ax.set_title("Mean absolute error per visibility bin")
    ax.legend(fontsize=8)
    return _png(fig)


def _ba_panel(ax: Any, a_mm: np.ndarray, b_mm: np.ndarray, color: str, title: str, xlabel: str, ylabel: str) -> None:
    keep = np.isfinite(a_mm) & np.isfinite(b_mm)
    mean, diff = (a_mm[keep] + b_mm[keep]) / 2.0, a_mm[keep] - b_mm[keep]
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if diff.size == 0:
        ax.text(0.5, 0.5, "no pairs", ha="center", va="center", transform=ax.transAxes)
        return
    ax.scatter(mean, diff, s=8, alpha=0.5, color=color, linewidths=0)
    bias = diff.mean()
    sd = diff.std(ddof=1) if diff.size > 1 else 0.0
    ax.axhline(bias, color="k", lw=1.2, label=f"bias {bias:+.2f} mm")
    for s in (-1.96, 1.96):
        ax.axhline(bias + s * sd, color="k", lw=0.9, ls="--")
    ax.axhline(0.0, color="grey", lw=0.6)
    ax.plot([], [], "k--", lw=0.9, label=f"limits of agreement {bias - 1.96 * sd:+.2f} / {bias + 1.96 * sd:+.2f} mm")
    ax.legend(fontsize=7.5, loc="best")


def bland_altman_truth(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """Bland-Altman of each method against the ground-truth diameter."""
    if not summary.get("accuracy"):
        return None
    ncols = 2
    nrows = -(-len(METHODS) // ncols)
    fig, axes = _figure(11.0, 3.8 * nrows, ncols=ncols, nrows=nrows)
    gt = 2000.0 * table["gt_radius_m"]
    for ax, m in zip(axes.flat, METHODS, strict=False):  # one panel per method
        _ba_panel(ax, 2000.0 * table[m.column], gt, m.color, f"{m.label} vs ground truth",
                  "mean of estimate and truth diameter (mm)", "estimate - truth (mm)")
    for ax in axes.flat[len(METHODS):]:
        ax.set_visible(False)
    fig.suptitle("Bland-Altman: each method against the ground truth")
    return _png(fig)


def bland_altman_methods(table: ApplesTable, pairs: Sequence[tuple[str, str]]) -> str | None:
    """Bland-Altman agreement between methods (no truth needed)."""
    if len(table) == 0:
        return None
    fig, axes = _figure(11.0, 3.9, ncols=len(pairs))
    for ax, (a, b) in zip(axes.flat, pairs, strict=True):
        ma, mb = METHOD_BY_KEY[a], METHOD_BY_KEY[b]
        _ba_panel(ax, 2000.0 * table[ma.column], 2000.0 * table[mb.column], ma.color, f"{ma.label} vs {mb.label}",
                  "mean diameter of the two (mm)", f"{ma.label} - {mb.label} (mm)")
    fig.suptitle("Bland-Altman: agreement between methods (no ground truth needed)")
    return _png(fig)


def abs_error_cdf(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """Cumulative distribution of the absolute diameter error per method."""
    if not summary.get("accuracy"):
        return None
    errors = diameter_errors_m(table)
    fig, axes = _figure(7.5, 4.4)
    ax = axes[0, 0]
    top = 0.0
    for m in METHODS:
        a = np.sort(np.abs(errors[m.key][np.isfinite(errors[m.key])]) * 1000.0)
        if a.size:
            ax.step(a, np.arange(1, a.size + 1) / a.size * 100.0, where="post", color=m.color, label=m.label)
            top = max(top, float(np.percentile(a, 98)))
    for x in (5.0, 10.0):
        ax.axvline(x, color="grey", ls=":", lw=1)
        ax.text(x, 2, f" {x:.0f} mm", color="grey", fontsize=8)
    ax.set_xlim(0, max(top, 11.0))
    ax.set_ylim(0, 100)
    ax.set_xlabel("absolute diameter error (mm)")
    ax.set_ylabel("share of apples with at most that error (%)")
    ax.set_title("Cumulative distribution of the absolute diameter error")
    ax.legend(fontsize=8, loc="lower right")
    return _png(fig)


def axis_error(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """CDF of the 3D axis angular error per visibility case, and the error vs distance."""
    acc = summary.get("accuracy")
    if not acc or not acc.get("axis"):
        return None
    axis = np.column_stack((table["axis_x"], table["axis_y"], table["axis_z"]))
    gt = np.column_stack((table["gt_axis_x"], table["gt_axis_y"], table["gt_axis_z"]))
    angle = axis_angle_deg(axis, gt)
    status = table["axis_status"]
    dist = truth_distance_m(table)
    fig, axes = _figure(11.0, 4.2, ncols=2)
    colors = {"stem_and_base": "#2ca02c", "stem_only": "#1f77b4", "base_only": "#bcbd22", "none": "#7f7f7f"}
    ax = axes[0, 0]
    for s in acc["axis"]["by_status"]:
        a = np.sort(angle[(status == s) & np.isfinite(angle)])
        if a.size:
            ax.step(a, np.arange(1, a.size + 1) / a.size * 100, where="post", color=colors.get(s, "#d62728"),
                    label=f"{s} (n={a.size})")
    ax.axvline(10.0, color="grey", ls=":", lw=1)
    ax.set_xlim(0, 90)
    ax.set_ylim(0, 100)
    ax.set_xlabel("angle between estimated and true axis (degrees)")
    ax.set_ylabel("share of apples (%)")
    ax.set_title("3D axis error by keypoints seen")
    ax.legend(fontsize=8, loc="lower right")
    ax = axes[0, 1]
    for s in acc["axis"]["by_status"]:
        keep = (status == s) & np.isfinite(angle)
        ax.scatter(dist[keep], angle[keep], s=8, alpha=0.5, color=colors.get(s, "#d62728"), label=s, linewidths=0)
    ax.set_xlabel("true depth Z of the apple centre (m)")
    ax.set_ylabel("axis error (degrees)")
    ax.set_title("3D axis error vs distance")
    ax.legend(fontsize=8)
    return _png(fig)


def diameter_distributions(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """Histograms of each method's diameters, with the reference band; and diameter vs distance."""
    if len(table) == 0:
        return None
    diam = {m.key: 2000.0 * table[m.column] for m in METHODS}
    allv = np.concatenate([v[np.isfinite(v)] for v in diam.values()])
    if allv.size == 0:
        return None
    lo, hi = np.percentile(allv, [0.5, 99.5])
    band = summary.get("reference_band_cm")
    if band:
        lo, hi = min(lo, band[0] * 10 - 5), max(hi, band[1] * 10 + 5)
    edges = np.linspace(lo, hi, 40)
    fig, axes = _figure(11.0, 4.4, ncols=2)
    ax = axes[0, 0]
    for m in METHODS:
        v = diam[m.key][np.isfinite(diam[m.key])]
        if v.size:
            ax.hist(v, bins=edges, histtype="step", lw=1.6, color=m.color, label=f"{m.label} (n={v.size})")
    gt = 2000.0 * table["gt_radius_m"]
    if np.isfinite(gt).any():
        ax.hist(gt[np.isfinite(gt)], bins=edges, histtype="stepfilled", alpha=0.2, color=TRUTH_COLOR,
                label="ground truth")
    if band:
        ax.axvspan(band[0] * 10, band[1] * 10, color="#f2d22e", alpha=0.18,
                   label=f"reference band {band[0]}-{band[1]} cm")
    ax.set_xlabel("diameter (mm)")
    ax.set_ylabel("detections (apple x frame)")
    ax.set_title("Diameter distribution per method")
    ax.legend(fontsize=7.5)
    ax = axes[0, 1]
    dist = table["Z_m"]
    for m in METHODS:
        keep = np.isfinite(diam[m.key]) & np.isfinite(dist)
        if not keep.any():
            continue
        ax.scatter(dist[keep], diam[m.key][keep], s=7, alpha=0.45, color=m.color, label=m.label, linewidths=0)
    if band:
        ax.axhspan(band[0] * 10, band[1] * 10, color="#f2d22e", alpha=0.18)
    ax.set_ylim(lo, hi)
    finite_d = dist[np.isfinite(dist)]
    if finite_d.size > 20:  # a few wild distances must not squash the plot
        d_lo, d_hi = np.percentile(finite_d, [1, 99])
        pad = 0.1 * (d_hi - d_lo) + 0.05
        ax.set_xlim(max(d_lo - pad, 0.0), d_hi + pad)
    ax.set_xlabel("estimated depth Z of the apple centre (m)")
    ax.set_ylabel("diameter (mm)")
    ax.set_title("Diameter vs distance")
    ax.legend(fontsize=7.5, markerscale=2)
    return _png(fig)


def consistency(table: ApplesTable, summary: dict[str, Any]) -> str | None:
    """Spread of each tracked apple's diameter over its frames vs its distance, with the precision bound."""
    ids = table["ID"]
    if not summary.get("ids_following_apples", True):
        return None
    fig, axes = _figure(8.0, 4.4)
    ax = axes[0, 0]
    drawn = False
    dist = table["Z_m"]
    for m in METHODS:
        spread = per_apple_spread(ids, 2.0 * table[m.column])
        if not spread["n_apples"]:
            continue
        # Mean distance of each apple over its frames.
        order = {i: k for k, i in enumerate(spread["ids"])}
        sel = np.array([i in order for i in ids.tolist()]) & np.isfinite(dist)
        idx = np.array([order[i] for i in ids[sel].tolist()], dtype=int)
        mean_d = np.bincount(idx, weights=dist[sel], minlength=len(order)) / np.maximum(
            np.bincount(idx, minlength=len(order)), 1)
        ax.scatter(mean_d, spread["sd_mm"], s=16, alpha=0.6, color=m.color, linewidths=0,
                   label=f"{m.label} (median {spread['median_sd_mm']:.2f} mm)")
        drawn = True
    if not drawn:
        return None
    curve = summary["crb_curve"]
    ax.plot(curve["range_m"], curve["diameter_sigma_mm"], "--", color=CRB_COLOR,
            label=f"precision limit (1 sigma), fully visible {200 * curve['radius_m']:.1f} cm apple")
    ax.set_yscale("log")
    ax.set_xlabel("apple's mean depth Z over its frames (m)")
    ax.set_ylabel("SD of the apple's diameter over frames (mm, log)")
    ax.set_title("Per-apple consistency across frames (precision without ground truth)")
    ax.legend(fontsize=7.5)
    return _png(fig)


def compare_bars(summaries: Sequence[tuple[str, dict[str, Any]]]) -> str | None:
    """Side-by-side bars of the headline numbers of several runs (MAE with truth, band share, frame SD)."""
    if not summaries:
        return None
    with_truth = all(s.get("accuracy") for _, s in summaries)
    # (name, y label, value of a run summary for a method key)
    panels: list[tuple[str, str, Callable[[dict[str, Any], str], float]]] = [
        ("band_share", "share in the reference band (%)", lambda s, k: 100 * s["overview"][k]["band_share"]),
        ("pooled_sd", "pooled per-apple SD over frames (mm)", lambda s, k: s["consistency"][k]["pooled_sd_mm"])]
    if with_truth:
        panels.insert(0, ("mae", "diameter MAE vs truth (mm)", lambda s, k: s["accuracy"]["all"][k]["mae_mm"]))
    fig, axes = _figure(4.0 * len(panels), 4.0, ncols=len(panels))
    x = np.arange(len(METHODS))
    width = 0.8 / len(summaries)
    hatches = ["", "//", "..", "xx"]
    for ax, (_, ylabel, get) in zip(axes.flat, panels, strict=True):
        for j, (label, s) in enumerate(summaries):
            vals = [get(s, m.key) for m in METHODS]
            ax.bar(x + (j - (len(summaries) - 1) / 2) * width, np.asarray(vals, float), width,
                   color=[m.color for m in METHODS], hatch=hatches[j % len(hatches)], edgecolor="k", lw=0.5,
                   label=label)
        ax.set_xticks(x, [m.label.replace(" ", "\n", 1) for m in METHODS], fontsize=8)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    fig.suptitle("Runs side by side (bars: " + " | ".join(
        f"{hatches[j % len(hatches)] or 'plain'} = {label}" for j, (label, _) in enumerate(summaries)) + ")")
    return _png(fig)


def compare_distance_rmse(summaries: Sequence[tuple[str, dict[str, Any]]]) -> str | None:
    """RMSE per distance bin of each run (thesis circle and recommended), with each run's Cramer-Rao curve."""
    with_truth = [(label, s) for label, s in summaries if s.get("accuracy")]
    if not with_truth:
        return None
    fig, axes = _figure(8.0, 4.6)
    ax = axes[0, 0]
    centers = _bin_centers(DISTANCE_BINS_M)
    styles = ["-", "--", ":", "-."]
    for j, (label, s) in enumerate(with_truth):
        ls = styles[j % len(styles)]
        for key in ("circle", "sphere", "recommended"):
            m = METHOD_BY_KEY[key]
            rmse = np.array([b["methods"][key]["rmse_mm"] for b in s["accuracy"]["distance_bins"]], float)
            ax.plot(centers, rmse, ls, marker="o", color=m.color, label=f"{label}: {m.label}")
        curve = s["crb_curve"]
        ax.plot(curve["range_m"], curve["diameter_sigma_mm"], ls, color=CRB_COLOR, lw=0.9,
                label=f"{label}: precision limit")
    ax.set_yscale("log")
    ax.set_xlabel("depth Z of the apple centre (m)")
    ax.set_ylabel("diameter RMSE / 1-sigma bound (mm, log)")
    ax.set_title("Accuracy per distance bin, runs side by side")
    ax.legend(fontsize=7, ncol=2)
    return _png(fig)


def compare_diameters(tables: Sequence[tuple[str, ApplesTable]], band_cm: Sequence[float] | None) -> str | None:
    """Recommended-diameter histograms of several runs on one axis."""
    vals = [(label, 2000.0 * t["radius_m"][np.isfinite(t["radius_m"])]) for label, t in tables]
    vals = [(label, v) for label, v in vals if v.size]
    if not vals:
        return None
    allv = np.concatenate([v for _, v in vals])
    lo, hi = np.percentile(allv, [0.5, 99.5])
    edges = np.linspace(lo, hi, 36)
    fig, axes = _figure(8.0, 4.2)
    ax = axes[0, 0]
    colors = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a"]
    for j, (label, v) in enumerate(vals):
        ax.hist(v, bins=edges, histtype="step", lw=1.8, color=colors[j % len(colors)], label=f"{label} (n={v.size})")
    if band_cm:
        ax.axvspan(band_cm[0] * 10, band_cm[1] * 10, color="#f2d22e", alpha=0.18,
                   label=f"reference band {band_cm[0]}-{band_cm[1]} cm")
    ax.set_xlabel("recommended diameter (mm)")
    ax.set_ylabel("detections (apple x frame)")
    ax.set_title("Recommended diameter distribution per run")
    ax.legend(fontsize=8)
    return _png(fig)


__all__ = [
    "abs_error_cdf",
    "axis_error",
    "bland_altman_methods",
    "bland_altman_truth",
    "compare_bars",
    "compare_diameters",
    "compare_distance_rmse",
    "consistency",
    "diameter_distributions",
    "error_vs_distance",
    "error_vs_visibility",
]
