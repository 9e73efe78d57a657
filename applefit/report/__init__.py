"""Comparison reports of the sizing methods (thesis circle, perspective-correct circle, sphere fit)."""

from applefit.report.bounds import radius_crb_from_points, radius_crb_m, visible_cap_points

__all__ = ["radius_crb_from_points", "radius_crb_m", "visible_cap_points"]
