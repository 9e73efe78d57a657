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
    "estimate": ("applefit.estimate.cli", "measure the apples of one saved frame (.npz) and print JSON"),
    "synth": ("applefit.synth.cli", "render synthetic RGB-D frames or a bag with exact ground truth"),
    "run": ("applefit.batch.cli", "process ROS 2 bags: CSV, annotated images and a results bag; many in parallel"),
    "report": ("applefit.report.cli", "HTML comparison report of the circle and sphere-fit methods"),
    "train": ("applefit.training.train", "train the demo YOLO models on synthetic data (train extra)"),
    "config": ("applefit.config", "print the default parameters (or write them to a file to edit)"),
    "demo": ("applefit.demo", "synthesise demo data, run the pipeline and print where the outputs are"),
    "bench": ("applefit.bench.cli", "benchmarks: geometry, accuracy, detect, ros, synth, real, batch, track"),
}


class _LazyParser(argparse.ArgumentParser):
    """A subcommand parser whose module is imported, and its arguments added, only when it is used.

    ``applefit --help`` and ``applefit estimate`` then never import matplotlib, scipy.optimize or
    the ROS extras of the other subcommands.
    """

    _module: str | None = None
    _dest_key: str = ""

    def parse_known_args(  # type: ignore[override]  # argparse's overloads; same behaviour
            self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None,
    ) -> tuple[argparse.Namespace, list[str]]:
        if self._module is not None:
            module, self._module = self._module, None
            try:
                importlib.import_module(module).add_arguments(self)
            except ImportError as exc:  # an optional extra is missing: say so, instead of "unrecognized arguments"
                self.exit(2, f"{self.prog}: unavailable ({exc})\n")
            self.set_defaults(**{self._dest_key: module})
        return super().parse_known_args(args, namespace)


def add_subcommands(parser: argparse.ArgumentParser, table: dict[str, tuple[str, str]], *, dest: str,
                    metavar: str) -> None:
    """Add one subparser per ``table`` entry; the chosen entry's module fills in its own arguments.

    The chosen module's name lands in ``args._<dest>_module`` (one key per level, so nested
    tables do not overwrite each other). Modules are imported only when their subcommand is
    parsed, so one whose optional extra is missing fails only when it is used, with exit code 2.
    """
    sub = parser.add_subparsers(dest=dest, metavar=metavar, required=True, parser_class=_LazyParser)
    for name, (module, help_text) in table.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p._module, p._dest_key = module, f"_{dest}_module"


def run_subcommand(args: argparse.Namespace, dest: str) -> int:
    """Run the module chosen at level ``dest`` by :func:`add_subcommands`."""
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
