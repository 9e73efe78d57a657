"""Comparison reports of the sizing methods: thesis circle, perspective-correct circle, sphere fit, recommended.

``build_report(run_csv, out_dir=...)`` writes a self-contained HTML page and a JSON
summary with the same numbers; ``build_comparison([run_a, run_b], out_dir=...)``
puts the tables of several runs side by side. ``radius_crb_m`` is the physical
limit (Cramer-Rao bound) of the radius precision for a camera's depth noise.
"""

from applefit.report.bounds import radius_crb_from_points, radius_crb_m, visible_cap_points
from applefit.report.build import ReportResult, build_comparison, build_report, load_run
from applefit.report.summary import summarize
from applefit.report.truth import GroundTruth, apply_ground_truth, read_ground_truth_csv

__all__ = [
    "GroundTruth",
    "ReportResult",
    "apply_ground_truth",
    "build_comparison",
    "build_report",
    "load_run",
    "radius_crb_from_points",
    "radius_crb_m",
    "read_ground_truth_csv",
    "summarize",
    "visible_cap_points",
]
