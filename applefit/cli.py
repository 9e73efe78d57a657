"""The ``applefit`` command line: one subcommand per job.

Each subcommand lives in the subpackage of its concern, as a module with
``add_arguments(parser)`` and ``run(args) -> int``; it is imported only when used,
so ``applefit --help`` stays fast and one broken extra does not break the rest.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from applefit.errors import AppleFitError

#: name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "estimate": ("applefit.estimate_cli", "measure the apples of one saved frame (.npz) and print JSON"),
    "synth": ("applefit.synth.cli", "render synthetic RGB-D frames or a bag with exact ground truth"),
    "run": ("applefit.bag.cli", "process a ROS 2 bag: CSV, annotated images and a results bag"),
    "report": ("applefit.report.cli", "HTML comparison report of the circle and sphere-fit methods"),
    "train": ("applefit.detect.train", "train the demo YOLO models on synthetic data (train extra)"),
    "demo": ("applefit.demo", "synthesise demo data, run the pipeline and print where the outputs are"),
    "bench": ("applefit.bench.cli", "benchmarks: geometry, accuracy, detect, ros"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="applefit", description="Measure apples from RGB-D for a harvesting robot.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        try:
            importlib.import_module(module).add_arguments(p)
        except ImportError as exc:  # an optional extra is missing: say so when it is used
            p.set_defaults(_import_error=exc)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_import_error", None) is not None:
        print(f"applefit {args.command}: unavailable ({args._import_error})", file=sys.stderr)
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except AppleFitError as exc:
        print(f"applefit {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"applefit {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
