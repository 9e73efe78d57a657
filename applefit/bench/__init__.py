"""Benchmarks (``applefit bench ...``): speed and accuracy measured on synthetic data with exact truth.

Speed goals live here, not in timed tests. Each benchmark is a module with
``add_arguments(parser)`` and ``run(args) -> int``; :mod:`applefit.bench.cli` lists them.
"""

from applefit.bench.stats import error_stats, format_table

__all__ = ["error_stats", "format_table"]
