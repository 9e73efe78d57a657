"""Results: the per-apple result type, its statuses, and the results CSV.

- :class:`AppleEstimate` (:mod:`~applefit.results.apple`): one apple's measurement, as
  :func:`applefit.estimate_apples` returns it.
- :mod:`~applefit.results.status`: every status and method value (``StrEnum``\\ s).
- The results CSV ``apples.csv``: its schema and one row per apple (:data:`COLUMNS`,
  :func:`estimate_row`; :mod:`~applefit.results.schema`), the streaming
  :class:`ResultsCsvWriter` (:mod:`~applefit.results.writer`), and the table it reads back
  into, :class:`ApplesTable` via :func:`read_apples_csv` (:mod:`~applefit.results.table`).
- What counts as an apple and the per-apple CSV ``apples_unique.csv`` (one fused row per
  counted apple): :func:`counted_ids`, :func:`fuse_apples` (:mod:`~applefit.results.unique`).
"""

from applefit.results.apple import RADIUS_ATTRIBUTES, AppleEstimate
from applefit.results.schema import COLUMNS, GT_COLUMNS, REQUIRED_COLUMNS, THESIS_COLUMNS, estimate_row
from applefit.results.status import AXIS_STATUSES, AppleStatus, AxisStatus, CaliperAxisSource, Method, SphereStatus
from applefit.results.table import ApplesTable, read_apples_csv
from applefit.results.unique import (
                                     COUNT_DEFINITION,
                                     FRAME_CORRELATION,
                                     UNIQUE_COLUMNS,
                                     counted_ids,
                                     frame_correlation,
                                     fuse_apples,
                                     fuse_radius,
                                     fusion_errors,
                                     read_unique_csv,
                                     write_unique_csv,
)
from applefit.results.writer import ResultsCsvWriter

__all__ = [
    "AXIS_STATUSES",
    "COLUMNS",
    "COUNT_DEFINITION",
    "FRAME_CORRELATION",
    "GT_COLUMNS",
    "RADIUS_ATTRIBUTES",
    "REQUIRED_COLUMNS",
    "THESIS_COLUMNS",
    "UNIQUE_COLUMNS",
    "AppleEstimate",
    "AppleStatus",
    "ApplesTable",
    "AxisStatus",
    "CaliperAxisSource",
    "Method",
    "ResultsCsvWriter",
    "SphereStatus",
    "counted_ids",
    "estimate_row",
    "frame_correlation",
    "fuse_apples",
    "fuse_radius",
    "fusion_errors",
    "read_apples_csv",
    "read_unique_csv",
    "write_unique_csv",
]
