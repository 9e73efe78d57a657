"""``applefit run`` over many bags: a season of rows and days, in parallel, resumable.

- :func:`find_bags`: bag paths, folders of bags and globs -> one path per bag.
- :func:`run_bags`: every bag measured by :func:`applefit.pipeline.run_bag` into
  ``OUT/<bag name>``, on local worker processes (``workers``) or on a Dask cluster
  (``dask_address``; the ``batch`` extra), then the season table and report
  (:mod:`applefit.batch.season`). Complete bags are skipped on a rerun; a failing bag is
  reported and does not stop the others.

Quick use::

    from applefit.batch import find_bags, run_bags
    summary = run_bags(find_bags(["bags/2026-09-*"]), "out/season", workers=2)
    print(summary.text())
"""

from applefit.batch.bags import find_bags, is_bag, output_names
from applefit.batch.runner import (
    DASK_WORKER_CONFIG,
    BagOutcome,
    BatchOptions,
    BatchSummary,
    dask_worker_environment,
    is_complete,
    process_bag,
    run_bags,
)
from applefit.batch.season import SeasonFiles, season_report, write_season

__all__ = [
    "DASK_WORKER_CONFIG",
    "BagOutcome",
    "BatchOptions",
    "BatchSummary",
    "SeasonFiles",
    "dask_worker_environment",
    "find_bags",
    "is_bag",
    "is_complete",
    "output_names",
    "process_bag",
    "run_bags",
    "season_report",
    "write_season",
]
