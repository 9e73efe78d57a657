"""``applefit bench NAME``: the benchmark table (each entry a module with add_arguments/run)."""

from __future__ import annotations

import argparse
import importlib

#: name -> (module, one-line help)
BENCHES: dict[str, tuple[str, str]] = {
    "geometry": ("applefit.bench.geometry", "sphere-fit time and radius error vs pyransac3d and scikit-spatial"),
    "accuracy": ("applefit.bench.accuracy", "diameter and axis errors of every method on synthetic apples"),
    "detect": ("applefit.bench.detect", "detection models: accuracy and inference time"),
    "ros": ("applefit.bench.ros", "ROS node latency and throughput"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name, (module, help_text) in BENCHES.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_bench_module=module)
        try:
            importlib.import_module(module).add_arguments(p)
        except ImportError as exc:  # not written yet or an extra is missing: say so when used
            p.set_defaults(_bench_import_error=exc)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "_bench_import_error", None) is not None:
        print(f"applefit bench {args.bench}: unavailable ({args._bench_import_error})")
        return 2
    return int(importlib.import_module(args._bench_module).run(args) or 0)
