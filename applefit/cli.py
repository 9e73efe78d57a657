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


def add_subcommands(parser: argparse.ArgumentParser, table: dict[str, tuple[str, str]], *, dest: str,
                    metavar: str) -> None:
    """Add one subparser per ``table`` entry; each entry's module fills in its own arguments.

    The chosen module's name lands in ``args._<dest>_module`` (one key per level, so nested
    tables do not overwrite each other); a module whose import fails (an optional extra is
    missing) is reported when it is used, not when the parser is built.
    """
    sub = parser.add_subparsers(dest=dest, metavar=metavar, required=True)
    for name, (module, help_text) in table.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(**{f"_{dest}_module": module, f"_{dest}_import_error": None})
        try:
            importlib.import_module(module).add_arguments(p)
        except ImportError as exc:
            p.set_defaults(**{f"_{dest}_import_error": exc})


def run_subcommand(args: argparse.Namespace, dest: str) -> int:
    """Run the module chosen at level ``dest`` by :func:`add_subcommands` (exit code 2 if it failed to import)."""
    error = getattr(args, f"_{dest}_import_error")
    if error is not None:
        print(f"applefit {getattr(args, dest)}: unavailable ({error})", file=sys.stderr)
        return 2
    return int(importlib.import_module(getattr(args, f"_{dest}_module")).run(args) or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="applefit", description="Measure apples from RGB-D for a harvesting robot.")
    add_subcommands(parser, COMMANDS, dest="command", metavar="COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return run_subcommand(args, "command")
    except AppleFitError as exc:
        print(f"applefit {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"applefit {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
