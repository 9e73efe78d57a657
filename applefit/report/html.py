"""One self-contained HTML page from report summaries (inline CSS, embedded PNGs, no external URLs).

The same renderer serves a single run and a side-by-side comparison: every table
takes a list of (run label, summary) and, with more than one run, shows each
metric once per run.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from typing import Any

from applefit.report.metrics import METHOD_BY_KEY, METHODS

Runs = Sequence[tuple[str, dict[str, Any]]]
#: Reads one table row's metrics from a run summary (None: that run has none).
Getter = Callable[[dict[str, Any]], dict[str, Any] | None]
#: One table row: (group label, method key or row label, getter).
Row = tuple[str, str, Getter]

#: Shown for a number that is missing or not finite.
MISSING = "–"

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,Arial,sans-serif;margin:0 auto;max-width:1160px;
padding:16px 24px 48px;color:#1d2329;line-height:1.45}
h1{font-size:1.7em;margin:.2em 0}h2{border-bottom:2px solid #dde3ea;padding-bottom:4px;margin-top:1.8em}
h3{margin-bottom:.3em}.meta{color:#5b6670;font-size:.92em}
table{border-collapse:collapse;margin:.6em 0 1em;font-size:.88em}
th,td{border:1px solid #d5dbe1;padding:3px 8px;text-align:right}th{background:#eef2f6}
td.l,th.l{text-align:left}tr.sep td{border-top:2px solid #9aa7b3}
.notes{background:#fff6e0;border-left:5px solid #f0a500;padding:8px 14px;margin:12px 0}
.notes li{margin:2px 0}.thesis{background:#eef4fb;border-left:5px solid #5b8fd1;padding:8px 14px}
.cards{display:flex;flex-wrap:wrap;gap:10px;margin:10px 0}
.card{border:1px solid #d5dbe1;border-radius:6px;padding:8px 14px;min-width:150px;background:#fafbfc}
.card b{display:block;font-size:1.35em}.card span{color:#5b6670;font-size:.85em}
img{max-width:100%;height:auto;border:1px solid #e3e7eb;margin:6px 0}
.swatch{display:inline-block;width:10px;height:10px;border-radius:2px;margin-right:5px}
.muted{color:#7a858f}.scroll{overflow-x:auto}td.l{white-space:nowrap}\
code{background:#f1f3f5;padding:0 3px;border-radius:3px}
"""


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def fmt(value: Any, kind: str = "mm") -> str:
    """Number formatting per kind: mm (2 dp), pct (share 0..1 -> %), cm (2 dp), m (2 dp), deg (1 dp), int."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int,)) and kind in ("int", "n"):
        return str(value)
    try:
        x = float(value)
    except (TypeError, ValueError):
        return esc(value)
    if not math.isfinite(x):
        return MISSING
    if kind == "pct":
        return f"{100.0 * x:.1f} %"
    if kind in ("int", "n"):
        return str(int(round(x)))
    if kind == "deg":
        return f"{x:.1f}°"
    if kind == "mm3":
        return f"{x:.3f}"
    return f"{x:.2f}"


def _method_cell(key: str) -> str:
    m = METHOD_BY_KEY[key]
    return f'<td class="l"><span class="swatch" style="background:{m.color}"></span>{esc(m.label)}</td>'


def metric_table(runs: Runs, rows: Sequence[Row], metrics: Sequence[tuple[str, str, str]], *, first_header: str = "",
                 method_header: str = "Method") -> str:
    """A table: one row per (group, method key, getter(summary) -> dict of metrics), one column per metric (x runs).

    ``rows`` items: (group label shown in the first column, method key or "", getter);
    ``metrics`` items: (dict key, column title, format kind).
    """
    multi = len(runs) > 1
    out = ['<div class="scroll"><table>', "<tr>"]
    span = ' rowspan="2"' if multi else ""
    if first_header:
        out.append(f'<th class="l"{span}>{esc(first_header)}</th>')
    if method_header:
        out.append(f'<th class="l"{span}>{esc(method_header)}</th>')
    out.extend(f'<th colspan="{len(runs)}">{esc(title)}</th>' if multi else f"<th>{esc(title)}</th>"
               for _, title, _ in metrics)
    out.append("</tr>")
    if multi:
        out.append("<tr>" + "".join(f"<th>{esc(label)}</th>" for _ in metrics for label, _ in runs) + "</tr>")
    previous_group = None
    for group, key, getter in rows:
        sep = ' class="sep"' if first_header and previous_group is not None and group != previous_group else ""
        out.append(f"<tr{sep}>")
        if first_header:
            out.append(f'<td class="l">{esc(group) if group != previous_group else ""}</td>')
        if method_header:
            out.append(_method_cell(key) if key in METHOD_BY_KEY else f'<td class="l">{esc(key)}</td>')
        values = [getter(s) for _, s in runs]
        out.extend(f"<td>{fmt(None if v is None else v.get(mkey), kind)}</td>" for mkey, _, kind in metrics
                   for v in values)
        out.append("</tr>")
        previous_group = group
    out.append("</table></div>")
    return "".join(out)


ERROR_METRICS = (("n", "n", "n"), ("mae_mm", "MAE (mm)", "mm"), ("bias_mm", "bias (mm)", "mm"),
                 ("rmse_mm", "RMSE (mm)", "mm"), ("within_5mm", "within ±5 mm", "pct"),
                 ("within_10mm", "within ±1 cm", "pct"))


def _bin_rows(runs: Runs, family: str) -> list[Row]:
    ref = next((s for _, s in runs if s.get("accuracy") and s["accuracy"].get(family)), None)
    if ref is None:
        return []
    rows: list[Row] = []
    for i, b in enumerate(ref["accuracy"][family]):
        # A bin with no apple in any run is listed once below the table instead of as rows of dashes.
        if all(not s.get("accuracy") or not s["accuracy"].get(family) or s["accuracy"][family][i]["n_rows"] == 0
               for _, s in runs):
            continue
        for m in METHODS:
            def get(s: dict[str, Any], i: int = i, k: str = m.key) -> Any:
                acc = s.get("accuracy")
                if not acc or not acc.get(family):
                    return None
                return {**acc[family][i]["methods"][k], "crb": acc[family][i].get("crb_rms_mm")}
            rows.append((b["bin"], m.key, get))
    return rows


def _empty_bins(runs: Runs, family: str) -> str:
    ref = next((s for _, s in runs if s.get("accuracy") and s["accuracy"].get(family)), None)
    if ref is None:
        return ""
    empty = [b["bin"] for i, b in enumerate(ref["accuracy"][family])
             if all(not s.get("accuracy") or not s["accuracy"].get(family) or s["accuracy"][family][i]["n_rows"] == 0
                    for _, s in runs)]
    return f"<p class='muted'>No apples with ground truth in: {esc(', '.join(empty))}.</p>" if empty else ""


def _img(uri: str | None, alt: str, missing: str) -> str:
    if uri is None and not missing:
        return ""
    if uri is None:
        return f'<p class="muted">{esc(missing)}</p>'
    return f'<img src="{uri}" alt="{esc(alt)}">'


def _cards(runs: Runs) -> str:
    s = runs[0][1]
    h = s["headline"]
    cards = [
        (fmt(h["rows"], "int"), "detections (apple x frame)"),
        (fmt(h["apples_counted"], "int"), "apples counted (confirmed tracks)"),
        (fmt(h["frames"], "int"), "frames"),
        (f"{fmt(h['mean_diameter_cm']['recommended'], 'cm')} cm", "mean diameter, recommended"),
        (f"{fmt(h['mean_distance_m'], 'm')} m", "mean depth Z of the apples"),
    ]
    band = s.get("reference_band_cm")
    if band:
        cards.append((fmt(h["band_share"]["recommended"], "pct"), f"in {band[0]}-{band[1]} cm, recommended"))
    if h.get("mae_mm"):
        cards.append((f"{fmt(h['mae_mm']['recommended'])} mm", "diameter MAE, recommended"))
        cards.append((f"{fmt(h['mae_mm']['circle'])} mm", "diameter MAE, thesis circle"))
        cards.append((f"{fmt(h['crb_rms_mm'], 'mm3')} mm", "precision limit (RMS, 1 sigma)"))
    else:
        cards.append((f"{fmt(h['circle_minus_sphere_bias_mm'])} mm", "circle - sphere, mean diameter"))
    return '<div class="cards">' + "".join(f"<div class='card'><b>{v}</b><span>{esc(t)}</span></div>"
                                           for v, t in cards) + "</div>"


def _thesis_box(s: dict[str, Any]) -> str:
    t = s["thesis_reference"]
    return (
        '<div class="thesis"><b>Published reference (the thesis\'s figures, not measured by applefit):</b> '
        f"with the circle method on ROS bags of apple trees, {100 * t['share_in_band']:.2f} % of "
        f"{t['n_apples']} detected apples had an estimated diameter within {t['band_cm'][0]}-{t['band_cm'][1]} cm "
        f"(reference apple {t['reference_diameter_cm']} cm); mean estimated diameter {t['mean_diameter_cm']} cm "
        f"at a mean distance of {t['mean_distance_m']} m. Source: {esc(t['source'])}. "
        "The thesis had no per-apple ground truth, so only the band share can be compared with this report.</div>")


def _notes(runs: Runs) -> str:
    items = []
    for label, s in runs:
        prefix = f"<b>{esc(label)}:</b> " if len(runs) > 1 else ""
        items += [f"<li>{prefix}{esc(n)}</li>" for n in s["notes"]]
    if not items:
        return ""
    return '<div class="notes"><b>What is missing or was left out</b><ul>' + "".join(items) + "</ul></div>"


# Row getters. Each factory binds its key when it is called, so rows built in a loop each read
# their own key (a lambda written in the loop body would see only the loop's last value).


def _entry(section: str, key: str) -> Getter:
    """``summary[section][key]``, for the sections every summary has (overview, consistency)."""
    return lambda s: s[section][key]


def _accuracy_entry(section: str, key: str) -> Getter:
    """``summary["accuracy"][section][key]``; None for a run without ground truth."""
    return lambda s: (s.get("accuracy") or {}).get(section, {}).get(key)


def _axis_errors(s: dict[str, Any]) -> dict[str, Any]:
    """The 3D axis error section of a summary, {} if the run has none."""
    axis: dict[str, Any] = (s.get("accuracy") or {}).get("axis") or {}
    return axis


def _axis_by_status(status: str) -> Getter:
    return lambda s: _axis_errors(s).get("by_status", {}).get(status)


def _axis_distance_bin(i: int) -> Getter:
    return lambda s: (_axis_errors(s).get("distance_bins") or [None] * 9)[i]


def _agreement(pair: str) -> Getter:
    return lambda s: s["agreement"].get(pair)


def _status_share(status: str) -> Getter:
    return lambda s: {"n": s["status_counts"].get(status, 0),
                      "share": s["status_counts"].get(status, 0) / max(s["input"]["rows"], 1)}


def _method_count(method: str) -> Getter:
    return lambda s: {"n": s["recommended_method_counts"].get(method, 0)}


#: Rows of the per-apple table shown on the page (every row is in the JSON and apples_unique.csv).
PER_APPLE_ROWS_SHOWN = 200


def _per_apple(s: dict[str, Any]) -> str:
    pa = s.get("per_apple") or {}
    rows = pa.get("rows") or []
    parts = ["<h2>Per apple (fused over its frames)</h2>",
             f"<p>One row per counted apple ({esc(s['input']['count_definition'])}), as the run's "
             f"<code>apples_unique.csv</code>: {esc(pa.get('definition', ''))}.</p>"]
    if not rows:
        parts.append('<p class="muted">No apple counted.</p>')
        return "".join(parts)
    err = pa.get("fusion_errors") or {}
    if err.get("n_apples"):
        parts.append(f"<p>Against the ground truth ({err['n_apples']} apples): fused diameter MAE "
                     f"{fmt(err['fused_mae_mm'])} mm, per-frame MAE on the same apples {fmt(err['frame_mae_mm'])} mm "
                     f"(ratio {fmt(err['ratio'], 'mm3')}); the fused 1-sigma holds the truth for "
                     f"{fmt(err.get('within_1sigma'), 'pct')} of them (68 % if honest).</p>")
    head = ("ID", "frames", "fused", "diameter (mm)", "1-sigma (mm)", "frame SD (mm)", "center X, Y, Z (m)",
            "in frame", "truth (mm)")
    body = []
    for r in rows[:PER_APPLE_ROWS_SHOWN]:
        center = ", ".join(fmt(r[k], "mm3") for k in ("X_m", "Y_m", "Z_m"))
        cells = (str(r["ID"]), str(r["n_frames"]), str(r["n_fused"]), fmt(1000 * r["diameter_m"]),
                 fmt(1000 * r["diameter_sigma_m"]), fmt(1000 * r["frame_diameter_sd_m"]), center,
                 "" if r["center_frame"] is None else str(r["center_frame"]), fmt(1000 * r["gt_diameter_m"]))
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")  # fmt output is escaped
    parts.append("<table><tr>" + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr>" + "".join(body) + "</table>")
    if len(rows) > PER_APPLE_ROWS_SHOWN:
        parts.append(f'<p class="muted">First {PER_APPLE_ROWS_SHOWN} of {len(rows)} apples shown; all are in '
                     "the JSON summary.</p>")
    return "".join(parts)


def render(runs: Runs, figures: dict[str, str | None] | None, *, title: str, generated: str) -> str:
    """The HTML page for one run (``len(runs) == 1``) or a comparison.

    Figures missing from ``figures`` are left out; those present but None show why;
    ``figures=None``: a page of tables only.
    """
    multi = len(runs) > 1
    no_plots = figures is None
    figures = figures or {}
    # A comparison has no per-run figures: leave their places empty.
    img: Callable[[str | None, str, str], str] = (lambda uri, alt, missing: "") if multi or no_plots else _img
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>"
             f"<style>{CSS}</style></head><body>", f"<h1>{esc(title)}</h1>"]
    for label, s in runs:
        inp = s["input"]
        gt = "yes" if s["has_ground_truth"] else "no"
        parts.append(f"<p class='meta'>{esc(label) + ': ' if multi else ''}input <code>{esc(inp['source'])}</code> · "
                     f"{inp['rows']} rows, {inp['frames']} frames, {inp['apples_counted']} apples counted "
                     f"({esc(inp['count_definition'])}), {inp['unique_ids']} apple IDs in all · "
                     f"ground truth: {gt}</p>")
    parts.append(f"<p class='meta'>Generated {esc(generated)} by <code>applefit report</code>; every number below is "
                 "also in the JSON summary beside this file.</p>")
    parts.append(_notes(runs))
    if not multi:
        parts.append(_cards(runs))
    parts.append(_thesis_box(runs[0][1]))

    any_gt = any(s.get("accuracy") for _, s in runs)
    band = runs[0][1].get("reference_band_cm")
    # Overview.
    parts.append("<h2>Diameters per method</h2>")
    parts.append("<p>Every detection (one apple in one frame) counts once; per apple = the mean over an apple ID's "
                 "frames. Thesis circle: minimum enclosing circle of the mask scaled by the median mask depth; "
                 "perspective-correct circle: the same silhouette as the cone tangent to a sphere; sphere fit: "
                 "RANSAC + geometric least squares on the mask's 3D points; recommended: the estimate applefit "
                 "picks or weights per apple.</p>")
    ov_metrics = [("n", "n", "n"), ("mean_cm", "mean (cm)", "cm"), ("median_cm", "median (cm)", "cm"),
                  ("sd_cm", "SD (cm)", "cm"), ("mean_distance_m", "mean depth Z (m)", "m")]
    if band:
        ov_metrics += [("band_share", f"in {band[0]}-{band[1]} cm", "pct"),
                       ("band_share_per_apple", "in band, per apple", "pct")]
    parts.append(metric_table(runs, [("", m.key, _entry("overview", m.key)) for m in METHODS], ov_metrics))
    parts.append(img(figures.get("diameters"), "diameter distributions", "No diameters to plot."))

    if any_gt:
        parts.append("<h2>Accuracy against the ground truth</h2>")
        parts.append("<p>Diameter error = estimated diameter - true diameter (caliper: the largest diameter "
                     "perpendicular to the axis). The 'limit' column is the RMS over the bin's apples of the best "
                     "1-sigma diameter precision a fit can reach with this camera's depth noise and the cap of the "
                     "apple that is visible (Cramer-Rao bound; see the end of the page). It bounds estimates made from "
                     "the depth points alone (the sphere fit): an RMSE near it means the fit is as good as the depth "
                     "data allow. The circle methods measure the mask outline in the color image, another source of "
                     "information, so they can beat it (and a biased estimate is not bound by it either).</p>")
        parts.append("<h3>All apples with ground truth</h3>")
        parts.append(metric_table(runs, [("", m.key, _accuracy_entry("all", m.key)) for m in METHODS], ERROR_METRICS))
        parts.append("<h3>Per distance bin</h3>")
        parts.append(metric_table(runs, _bin_rows(runs, "distance_bins"),
                                  (*ERROR_METRICS, ("crb", "limit (mm)", "mm3")), first_header="distance"))
        parts.append(_empty_bins(runs, "distance_bins"))
        parts.append(img(figures.get("error_distance"), "error vs distance", ""))
        vrows = _bin_rows(runs, "visibility_bins")
        parts.append("<h3>Per visibility bin</h3>")
        if vrows:
            parts.append(metric_table(runs, vrows, (*ERROR_METRICS, ("crb", "limit (mm)", "mm3")),
                                      first_header="visible"))
            parts.append(_empty_bins(runs, "visibility_bins"))
            parts.append(img(figures.get("error_visibility"), "error vs visibility", ""))
        else:
            parts.append("<p class='muted'>The ground truth has no visible fraction.</p>")
        parts.append("<h3>Bland-Altman against the truth</h3>")
        parts.append(metric_table(
            runs, [("", m.key, _accuracy_entry("all_vs_truth_bland_altman", m.key)) for m in METHODS],
            (("n", "n", "n"), ("bias_mm", "bias (mm)", "mm"), ("sd_mm", "SD (mm)", "mm"),
             ("loa_low_mm", "lower limit (mm)", "mm"), ("loa_high_mm", "upper limit (mm)", "mm"))))
        parts.append(img(figures.get("ba_truth"), "Bland-Altman vs truth", ""))
        parts.append("<h3>Cumulative distribution of the absolute error</h3>")
        parts.append(img(figures.get("cdf"), "CDF of absolute error", ""))
        parts.append("<h3>3D axis error</h3>")
        if any((s.get("accuracy") or {}).get("axis") for _, s in runs):
            amet = (("n", "n", "n"), ("median_deg", "median", "deg"), ("mean_deg", "mean", "deg"),
                    ("p90_deg", "90th percentile", "deg"), ("within_10deg", "within 10°", "pct"))
            statuses = sorted({k for _, s in runs if (s.get("accuracy") or {}).get("axis")
                               for k in s["accuracy"]["axis"]["by_status"]})
            arows: list[Row] = [("all", "all apples with both axes", lambda s: _axis_errors(s).get("all"))]
            arows += [("keypoints seen", st, _axis_by_status(st)) for st in statuses]
            ref = next(s for _, s in runs if (s.get("accuracy") or {}).get("axis"))
            arows += [("distance", b["bin"], _axis_distance_bin(i))
                      for i, b in enumerate(ref["accuracy"]["axis"]["distance_bins"])]
            parts.append(metric_table(runs, arows, amet, first_header="group", method_header="case"))
            parts.append(img(figures.get("axis"), "axis error", ""))
        else:
            parts.append("<p class='muted'>No apple has both an estimated and a true axis.</p>")

    parts.append("<h2>Agreement between methods</h2>")
    parts.append("<p>Bland-Altman of the diameters: bias = mean difference, limits of agreement = bias ± 1.96 SD. "
                 "Needs no ground truth: it shows how much the choice of method alone changes a measurement.</p>")
    pair_rows = [("", f"{METHOD_BY_KEY[s0['a']].label} - {METHOD_BY_KEY[s0['b']].label}", _agreement(k))
                 for k, s0 in runs[0][1]["agreement"].items()]
    parts.append(metric_table(runs, pair_rows, (("n", "n", "n"), ("bias_mm", "bias (mm)", "mm"),
                                                ("sd_mm", "SD (mm)", "mm"), ("loa_low_mm", "lower limit (mm)", "mm"),
                                                ("loa_high_mm", "upper limit (mm)", "mm")), method_header="pair"))
    parts.append(img(figures.get("ba_methods"), "Bland-Altman between methods", "No detections to compare."))

    parts.append("<h2>Per-apple consistency across frames</h2>")
    parts.append("<p>For each apple ID seen in at least two frames: the standard deviation of its diameter over "
                 "those frames. A precision measure on real data that needs no ground truth (it does not show a "
                 "bias that is the same in every frame). Pooled SD = sqrt(Σ(n<sub>i</sub>-1)s<sub>i</sub>² / "
                 "Σ(n<sub>i</sub>-1)).</p>")
    parts.append(metric_table(runs, [("", m.key, _entry("consistency", m.key)) for m in METHODS],
                              (("n_apples", "apples (≥2 frames)", "n"), ("median_sd_mm", "median SD (mm)", "mm"),
                               ("p90_sd_mm", "90th pct SD (mm)", "mm"), ("pooled_sd_mm", "pooled SD (mm)", "mm"))))
    parts.append(img(figures.get("consistency"), "per-apple consistency",
                      "No apple ID was seen in two or more frames."))
    if not multi:
        parts.append(_per_apple(runs[0][1]))
    if multi and any(figures.get(k) for k in ("compare", "compare_rmse", "compare_diameters")):
        parts.append("<h2>Runs side by side</h2>")
        parts.extend(f'<img src="{figures[key]}" alt="{key}">'
                     for key in ("compare", "compare_rmse", "compare_diameters") if figures.get(key))

    parts.append("<h2>Status of the estimates</h2>")
    statuses = sorted({k for _, s in runs for k in s["status_counts"]})
    srows = [("", st, _status_share(st)) for st in statuses]
    parts.append(metric_table(runs, srows, (("n", "rows", "n"), ("share", "share", "pct")), method_header="status")
                 if srows else "<p class='muted'>No rows.</p>")
    methods = sorted({k for _, s in runs for k in s["recommended_method_counts"]})
    mrows = [("", mm, _method_count(mm)) for mm in methods]
    if mrows:
        parts.append("<p>Method chosen for the recommended estimate:</p>")
        parts.append(metric_table(runs, mrows, (("n", "rows", "n"),), method_header="method"))

    c = runs[0][1]["crb_model"]
    curve = runs[0][1]["crb_curve"]
    parts.append("<h2>How the physical limit is computed</h2>")
    parts.append(
        "<p>The Cramer-Rao bound is the smallest standard deviation an unbiased estimator of the radius can have. "
        "Each pixel of the apple's visible cap (sampled on the camera's pixel grid at that range) measures the depth "
        "along its viewing ray with the stereo noise σ<sub>z</sub> = z²·σ<sub>d</sub>/(f·B) "
        f"(σ<sub>d</sub> = {c['depth_noise']['sigma_disparity_px']} px, "
        f"B = {1000 * c['depth_noise']['baseline_m']:.0f} mm, "
        f"f = {c['depth_noise']['focal_px']:.0f} px); for independent pixels the bound is the (R, R) element of the "
        "inverse of the Fisher information JᵀΣ⁻¹J of (c<sub>x</sub>, c<sub>y</sub>, c<sub>z</sub>, R). Camera "
        f"{c['camera']['width']}x{c['camera']['height']}, f<sub>x</sub> = {c['camera']['fx']:.0f} px. "
        f"Pixels seen at more than {c['max_incidence_deg']:.0f}° incidence are left out (stereo depth there is "
        "invalid or flying).</p><p>Stereo depth noise is spatially correlated (matching windows), so neighbouring "
        "pixels share their error and the effective number of points is smaller than the pixel count. With a "
        f"correlation length of {c['correlation_length_px']:.2f} px (Gaussian autocorrelation; the default is "
        "applefit.synth's D435 model), the limit shown is the exact standard deviation of the least-squares sphere "
        "fit under that correlated noise, (JᵀWJ)⁻¹JᵀWSWJ(JᵀWJ)⁻¹, the best that fits treating pixels as "
        "independent can do. The grey curve is the bound if the pixel noise were independent. The curves use a "
        f"{200 * curve['radius_m']:.1f} cm apple ({esc(curve['radius_source'])}) on the optical axis, fully and 50 % "
        "visible (the occluder covers one side); the per-bin values use each apple's true size, range and visible "
        "fraction. Set the camera, its depth noise and the correlation length with <code>--camera</code>, "
        "<code>--depth-noise-px</code> and <code>--correlation-length-px</code>.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


__all__ = ["render"]
