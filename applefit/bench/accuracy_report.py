"""The tables of ``applefit bench accuracy``: numbers first (a JSON-ready dict), then text.

:func:`report` turns one mask source's samples into every table's numbers (per bin and
method: n, MAE, bias, RMSE in mm); :func:`print_full`, :func:`print_compact` and
:func:`print_summary` print them. Keeping the numbers apart from the text lets ``--json``
write exactly what the tables show, to compare runs.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from applefit.bench.stats import error_stats, format_table
from applefit.results import RADIUS_ATTRIBUTES, AppleEstimate
from applefit.results.status import AppleStatus, AxisStatus

if TYPE_CHECKING:
    from applefit.synth import AppleTruth

DIST_BINS = ((0.3, 0.6), (0.6, 1.0), (1.0, 1.5), (1.5, 2.0))
#: The near and far ranges of the targets (and of the summary).
RANGES = ((0.3, 1.0), (1.0, 2.0))
VIS_BINS = ((0.8, 1.01, ">80 %"), (0.5, 0.8, "50-80 %"), (0.3, 0.5, "30-50 %"), (0.0, 0.3, "<30 %"))
#: The tables of diameter errors by method, in print order.
ERROR_TABLES = ("distance", "shape", "visible", "border")


@dataclass(slots=True)
class Sample:
    """One true apple and what a mask source measured of it."""

    gt: AppleTruth
    #: None: the detection models found no mask for this apple.
    est: AppleEstimate | None
    seed: int
    #: estimate_apples time per apple in this apple's frame, seconds.
    time_s: float
    #: IoU of the measured mask with the true visible mask (NaN if missed).
    iou: float


def _range_label(lo: float, hi: float) -> str:
    return f"{lo}-{hi} m"


def _err_mm(samples: Sequence[Sample], attr: str) -> np.ndarray:
    return np.array([2e3 * (getattr(s.est, attr) - s.gt.radius) for s in samples], dtype=float)


def _median(x: Sequence[float] | np.ndarray) -> float:
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else math.nan


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else math.nan


def _bin(samples: Sequence[Sample]) -> dict[str, Any]:
    return {"n": len(samples), "median_iou": _median([s.iou for s in samples]),
            "methods": {name: error_stats(_err_mm(samples, attr)) for name, attr in RADIUS_ATTRIBUTES}}


def _est(s: Sample) -> AppleEstimate:
    assert s.est is not None  # only measured samples reach the error tables
    return s.est


def _groups(samples: Sequence[Sample], min_visible: float) -> dict[str, list[tuple[str, list[Sample]]]]:
    """The samples of each error table's bins."""
    measured = [s for s in samples if s.est is not None]
    inside = [s for s in measured
              if s.gt.in_image_fraction >= 0.999 and _est(s).status != AppleStatus.TOUCHES_BORDER]
    population = [s for s in inside if s.gt.visible_fraction >= min_visible]

    def within(rows: Sequence[Sample], lo: float, hi: float) -> list[Sample]:
        return [s for s in rows if lo <= s.gt.center[2] < hi]

    distance = [(_range_label(lo, hi), within(population, lo, hi)) for lo, hi in DIST_BINS]
    distance.insert(2, (_range_label(*RANGES[0]), distance[0][1] + distance[1][1]))
    distance.append((_range_label(*RANGES[1]), distance[3][1] + distance[4][1]))
    shape = [(f"{shape} {_range_label(lo, hi)}", within([s for s in population if s.gt.shape == shape], lo, hi))
             for shape in sorted({s.gt.shape for s in inside}) for lo, hi in RANGES]
    visible = [(label, [s for s in inside if lo <= s.gt.visible_fraction < hi]) for lo, hi, label in VIS_BINS]
    border = [s for s in measured if _est(s).status == AppleStatus.TOUCHES_BORDER]
    return {"distance": distance, "shape": shape, "visible": visible,
            "border": [("all distances", border)] + [(_range_label(lo, hi), within(border, lo, hi))
                                                       for lo, hi in RANGES]}


def _perspective(groups: list[tuple[str, list[Sample]]]) -> dict[str, dict[str, float]]:
    """circle_pc - thesis circle diameter per bin, mm (what the perspective correction changes)."""
    out = {}
    for label, rows in groups:
        pc = np.array([2e3 * _est(s).circle_pc_radius for s in rows], dtype=float)
        circle = np.array([2e3 * _est(s).circle_radius for s in rows], dtype=float)
        z = np.array([s.gt.center[2] for s in rows], dtype=float)
        ok = np.isfinite(pc) & np.isfinite(circle) & (circle > 0)
        d = (pc - circle)[ok]
        out[label] = {"n": int(ok.sum()), "mean_change_mm": float(np.mean(d)) if d.size else math.nan,
                      "mean_abs_change_mm": float(np.mean(np.abs(d))) if d.size else math.nan,
                      "mean_change_pct": float(100 * np.mean(d / circle[ok])) if d.size else math.nan,
                      "mean_z_m": float(np.mean(z)) if z.size else math.nan}
    return out


def _angle_deg(a: np.ndarray | None, b: np.ndarray) -> float:
    if a is None or not np.all(np.isfinite(a)):
        return math.nan
    return float(np.degrees(np.arccos(np.clip(float(np.dot(a, b)), -1.0, 1.0))))


def _axis(inside: Sequence[Sample], min_visible: float) -> dict[str, dict[str, dict[str, float]]]:
    """3D axis angular error by range and keypoint visibility, degrees.

    Every row counts apples of any visible fraction except "stem visible (truth), visible >= X %":
    the apples of the sizing tables (at least ``min_visible`` visible), which is how issue 12
    states the axis target; the rows after it split those by shape.
    """
    kinds: tuple[tuple[str, tuple[AxisStatus, ...]], ...] = (
        (AxisStatus.STEM_AND_BASE, (AxisStatus.STEM_AND_BASE,)), (AxisStatus.STEM_ONLY, (AxisStatus.STEM_ONLY,)),
        (AxisStatus.BASE_ONLY, (AxisStatus.BASE_ONLY,)),
        ("stem visible (all)", (AxisStatus.STEM_AND_BASE, AxisStatus.STEM_ONLY)))
    out: dict[str, dict[str, dict[str, float]]] = {}
    for lo, hi in RANGES:
        cell = out.setdefault(_range_label(lo, hi), {})
        for name, statuses in kinds:
            ang = np.array([_angle_deg(_est(s).axis, s.gt.axis) for s in inside
                            if lo <= s.gt.center[2] < hi and _est(s).axis_status in statuses], dtype=float)
            ang = ang[np.isfinite(ang)]
            cell[str(name)] = {"n": int(ang.size), "median_deg": _pct(ang, 50), "p90_deg": _pct(ang, 90)}
        # By the truth instead of the estimate: apples whose stem is visible, whatever keypoints were
        # reported (an apple without an axis counts in n_truth, not in the angles).
        truly = [s for s in inside if lo <= s.gt.center[2] < hi and s.gt.keypoints[0, 2] > 0]
        cell["stem visible (truth)"] = _truth_axis_cell(truly)
        target = [s for s in truly if s.gt.visible_fraction >= min_visible]
        cell[f"stem visible (truth), visible >= {100 * min_visible:.0f} %"] = _truth_axis_cell(target)
        # The shapes apart: a sphere's stem keypoint lies on it, an apple's in its stem cavity.
        for shape in sorted({s.gt.shape for s in inside}):
            cell[f"  of them {shape}"] = _truth_axis_cell([s for s in target if s.gt.shape == shape])
    return out


def _truth_axis_cell(truly: Sequence[Sample]) -> dict[str, float]:
    """Axis errors of apples whose stem is truly visible; ``n_truth`` also counts those without an axis."""
    ang = np.array([_angle_deg(_est(s).axis, s.gt.axis) for s in truly], dtype=float)
    ang = ang[np.isfinite(ang)]
    return {"n": int(ang.size), "n_truth": len(truly), "median_deg": _pct(ang, 50), "p90_deg": _pct(ang, 90)}


def _detection(samples: Sequence[Sample], min_visible: float, unmatched: int) -> dict[str, Any]:
    """Recall and matched-mask IoU of the true apples the tables count (not cut by the border)."""
    whole = [s for s in samples if s.gt.in_image_fraction >= 0.999]

    def cell(rows: Sequence[Sample]) -> dict[str, float]:
        found = [s for s in rows if s.est is not None]
        return {"n_true": len(rows), "matched": len(found), "missed": len(rows) - len(found),
                "recall": len(found) / len(rows) if rows else math.nan,
                "median_iou": _median([s.iou for s in found])}

    population = [s for s in whole if s.gt.visible_fraction >= min_visible]
    distance = {_range_label(lo, hi): cell([s for s in population if lo <= s.gt.center[2] < hi])
                for lo, hi in DIST_BINS + RANGES}
    visible = {label: cell([s for s in whole if lo <= s.gt.visible_fraction < hi]) for lo, hi, label in VIS_BINS}
    return {"distance": {k: distance[k] for k in _ordered(distance)}, "visible": visible,
            "unmatched_detections": unmatched}


def _ordered(by_range: dict[str, Any]) -> list[str]:
    """Distance labels in table order: the two near bins, near range, the two far bins, far range."""
    order = [_range_label(*DIST_BINS[0]), _range_label(*DIST_BINS[1]), _range_label(*RANGES[0]),
             _range_label(*DIST_BINS[2]), _range_label(*DIST_BINS[3]), _range_label(*RANGES[1])]
    return [k for k in order if k in by_range]


def _worse_than_circle(tables: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Bins of every table whose recommended MAE exceeds the thesis circle's (same apples, same masks)."""
    out = []
    for table in ERROR_TABLES:
        for label, cell in tables[table].items():
            rec, circle = cell["methods"]["recommended"]["mae"], cell["methods"]["circle"]["mae"]
            if np.isfinite(rec) and np.isfinite(circle) and rec > circle:
                out.append({"table": table, "bin": label, "recommended_mae": rec, "circle_mae": circle})
    return out


def report(samples: Sequence[Sample], *, min_visible: float, detect_ms: Sequence[float] = (),
           outline_cost: Sequence[tuple[float, float, int]] = (), unmatched: int | None = None) -> dict[str, Any]:
    """Every table's numbers for one mask source (JSON-ready; NaN where a bin is empty).

    ``outline_cost``: per frame the fastest estimate with and without the outline work (s) and
    its apples (``applefit.bench.accuracy``). ``unmatched`` (detections paired with no true
    apple) given: the source is the detection models, and a detection table is added.
    """
    groups = _groups(samples, min_visible)
    tables = {name: {label: _bin(rows) for label, rows in groups[name]} for name in ERROR_TABLES}
    measured = [s for s in samples if s.est is not None]
    inside = [s for s in measured
              if s.gt.in_image_fraction >= 0.999 and _est(s).status != AppleStatus.TOUCHES_BORDER]

    ok = [s for s in inside if _est(s).ok]
    err = np.array([_est(s).radius - s.gt.radius for s in ok], dtype=float)
    sig = np.array([_est(s).radius_sigma for s in ok], dtype=float)
    good = np.isfinite(err) & np.isfinite(sig) & (sig > 0)
    sigma = {"n": int(good.sum()),
             "within_1sigma": float(np.mean(np.abs(err[good]) <= sig[good])) if good.any() else math.nan,
             "rms_z": float(np.sqrt(np.mean((err[good] / sig[good]) ** 2))) if good.any() else math.nan}
    times = np.array([s.time_s for s in measured], dtype=float) * 1e3
    det = np.asarray(detect_ms, dtype=float)
    out: dict[str, Any] = {
        "n_true": len(samples), "n_measured": len(measured),
        "tables": tables,
        "perspective": _perspective(groups["distance"]),
        "axis": _axis(inside, min_visible),
        "sigma": sigma,
        "statuses": dict(Counter(str(_est(s).status) for s in measured).most_common()),
        "methods": dict(Counter(str(_est(s).method) for s in measured).most_common()),
        "time_ms": {"estimate_per_apple": {"median": _pct(times, 50), "p95": _pct(times, 95)}},
        "worse_than_circle": _worse_than_circle(tables),
    }
    if det.size:
        out["time_ms"]["detect_per_frame"] = {"median": _pct(det, 50), "p95": _pct(det, 95)}
    n_cost = sum(n for _, _, n in outline_cost)
    if n_cost:
        with_ms = 1e3 * sum(t for t, _, _ in outline_cost) / n_cost
        without_ms = 1e3 * sum(t for _, t, _ in outline_cost) / n_cost
        # The share of the rest of the estimate: a machine's speed moves both alike, so it compares across days.
        out["time_ms"]["outline_work_per_apple"] = {"with": with_ms, "without": without_ms,
                                                    "cost": with_ms - without_ms, "apples": n_cost,
                                                    "share_of_rest": (with_ms - without_ms) / without_ms}
    if unmatched is not None:
        out["detection"] = _detection(samples, min_visible, unmatched)
    return out


# ---- text ----------------------------------------------------------------------------------

def _outline_cost_line(c: dict[str, Any]) -> str:
    return (f"## outline work (refinement, occlusion labels, smoothing, the cut of masks drawn over a neighbour): "
            f"{c['cost']:+.2f} ms per apple ({c['with']:.2f} ms with it, {c['without']:.2f} without, "
            f"{c['share_of_rest']:.2f}x the rest of the estimate; the fastest "
            f"of --cost-repeats per frame, {c['apples']} apples; target <= 2 ms on one core)")


def _full_table(cells: dict[str, Any], *, iou: bool = False) -> str:
    head = ["bin", "n"] + (["IoU"] if iou else [])
    for name, _ in RADIUS_ATTRIBUTES:
        head += [f"{name} MAE", "bias", "RMSE"]
    rows = []
    for label, cell in cells.items():
        line: list[Any] = [label, cell["n"]] + ([cell["median_iou"]] if iou else [])
        for name, _ in RADIUS_ATTRIBUTES:
            s = cell["methods"][name]
            line += [s["mae"], s["bias"], s["rmse"]]
        rows.append(line)
    return format_table(head, rows)


def _mae_bias(s: dict[str, float]) -> str:
    return "n/a" if not np.isfinite(s["mae"]) else f"{s['mae']:.2f} ({s['bias']:+.2f})"


def _compact_table(cells: dict[str, Any]) -> str:
    head = ["bin", "n", "mask IoU"] + [name for name, _ in RADIUS_ATTRIBUTES]
    rows = [[label, cell["n"], cell["median_iou"]] + [_mae_bias(cell["methods"][name]) for name, _ in RADIUS_ATTRIBUTES]
            for label, cell in cells.items()]
    return format_table(head, rows)


def _check_line(rep: dict[str, Any]) -> str:
    worse = rep["worse_than_circle"]
    if not worse:
        return "## check: recommended MAE never worse than the thesis circle's in any bin of the tables above"
    items = ", ".join(f"{w['table']} {w['bin']} ({w['recommended_mae']:.2f} > {w['circle_mae']:.2f})" for w in worse)
    return f"## check: recommended MAE worse than the thesis circle's in {len(worse)} bin(s): {items}"


def _detection_table(det: dict[str, Any], title: str) -> str:
    rows = [[label, c["n_true"], c["matched"], c["missed"], c["recall"], c["median_iou"]] for label, c in det.items()]
    return format_table([title, "true", "matched", "missed", "recall", "median mask IoU"], rows)


def print_full(rep: dict[str, Any], *, min_visible: float) -> None:
    """Every table of one mask source (ground truth or the models)."""
    tables = rep["tables"]
    model = "detection" in rep
    if model:
        det = rep["detection"]
        print(f"\n## detection: true apples not cut by the border, paired at mask IoU >= 0.5; "
              f"{det['unmatched_detections']} detections paired with no true apple")
        print(f"apples >= {min_visible:.0%} visible, by distance:")
        print(_detection_table(det["distance"], "distance"))
        print("all visible fractions:")
        print(_detection_table(det["visible"], "visible"))
    print(f"\n## by distance, apples >= {min_visible:.0%} visible, not cut by the image border"
          + (" (matched detections; IoU = median mask IoU)" if model else ""))
    print(_full_table(tables["distance"], iou=model))
    print(f"\n## by shape, 0.3-1.0 m and 1.0-2.0 m, apples >= {min_visible:.0%} visible, not cut by the border")
    print(_full_table(tables["shape"]))
    print("\n## by visible fraction, all distances, not cut by the image border")
    print(_full_table(tables["visible"], iou=model))
    print("\n## apples cut by the image border (status touches_border; circle_pc sigma includes the cut): "
          f"{tables['border']['all distances']['n']}")
    print(_full_table(tables["border"]))
    print("\n## perspective correction: circle_pc - thesis circle diameter, mm (same apples as the first table)")
    print(format_table(["bin", "n", "mean change mm", "mean |change| mm", "mean change %", "mean Z m"],
                       [[label, c["n"], c["mean_change_mm"], c["mean_abs_change_mm"], c["mean_change_pct"],
                         c["mean_z_m"]] for label, c in rep["perspective"].items()]))
    print("\n## 3D axis angular error, degrees, by keypoint visibility (target: stem visible, 0.3-1.0 m, visible >= "
          f"{100 * min_visible:.0f} %)")
    print(format_table(["distance", "keypoints", "n", "of", "median deg", "p90 deg"],
                       [[rng, kind, c["n"], c.get("n_truth", ""), c["median_deg"], c["p90_deg"]]
                        for rng, kinds in rep["axis"].items() for kind, c in kinds.items()]))
    print('("keypoints": what the estimate reports; "stem visible (truth)": the apples whose stem is truly visible, '
          '"of" their number, n those with an axis; the other rows count apples of any visible fraction, '
          'except the shapes, which split the target row)')
    _print_tail(rep)


def _print_tail(rep: dict[str, Any]) -> None:
    s = rep["sigma"]
    print(f"\n## recommended radius 1-sigma: |error| <= sigma for {s['within_1sigma']:.0%} of {s['n']} apples "
          f"(68 % if honest); RMS(error / sigma) = {s['rms_z']:.2f} (1.0 if honest)")
    print("## statuses: " + ", ".join(f"{k} {v}" for k, v in rep["statuses"].items()))
    print("## methods: " + ", ".join(f"{k} {v}" for k, v in rep["methods"].items()))
    t = rep["time_ms"]["estimate_per_apple"]
    print(f"## estimate_apples time per apple (whole pipeline): median {t['median']:.2f} ms, p95 {t['p95']:.2f} ms")
    if "detect_per_frame" in rep["time_ms"]:
        d = rep["time_ms"]["detect_per_frame"]
        print(f"## detection time per frame (both models, matching, duplicates): median {d['median']:.1f} ms, "
              f"p95 {d['p95']:.1f} ms")
    if "outline_work_per_apple" in rep["time_ms"]:
        print(_outline_cost_line(rep["time_ms"]["outline_work_per_apple"]))
    print(_check_line(rep))


def print_compact(label: str, rep: dict[str, Any], *, min_visible: float) -> None:
    """One perturbation: distance and visible-fraction tables as MAE (bias), then the one-line results."""
    tables = rep["tables"]
    print(f"\n## perturbation {label}: MAE (bias) mm; mask IoU = median IoU of the perturbed mask with the truth")
    print(f"by distance, apples >= {min_visible:.0%} visible, not cut by the image border:")
    print(_compact_table(tables["distance"]))
    print("by visible fraction, all distances, not cut by the image border:")
    print(_compact_table(tables["visible"]))
    _print_tail(rep)


def print_summary(reports: dict[str, dict[str, Any]]) -> None:
    """Per source or perturbation: recommended and thesis-circle MAE (bias) near and far."""
    near, far = (_range_label(*r) for r in RANGES)
    head = ["masks", f"recommended {near}", f"circle {near}", f"recommended {far}", f"circle {far}",
            "worse bins"]
    rows = []
    for label, rep in reports.items():
        d = rep["tables"]["distance"]
        rows.append([label, _mae_bias(d[near]["methods"]["recommended"]), _mae_bias(d[near]["methods"]["circle"]),
                     _mae_bias(d[far]["methods"]["recommended"]), _mae_bias(d[far]["methods"]["circle"]),
                     len(rep["worse_than_circle"])])
    if any("detection" in rep for rep in reports.values()):
        head.append("recall near / far")
        for row, rep in zip(rows, reports.values(), strict=True):
            det = rep["detection"]["distance"]
            row.append(f"{det[near]['recall']:.3f} / {det[far]['recall']:.3f}")
    print("\n## summary: diameter MAE (bias) mm, apples >= the --min-visible fraction visible, not cut by the border")
    print(format_table(head, rows))
