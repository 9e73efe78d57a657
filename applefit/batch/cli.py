"""``applefit run BAG [BAG ...]``: one bag in this process, or many as a batch.

One bag (and neither ``--workers`` nor ``--dask``): exactly ``applefit run BAG`` as ever
(:mod:`applefit.pipeline.cli`). Several bags, a folder of bags or a glob: a batch
(:func:`applefit.batch.run_bags`) into ``--out`` (default ``out/season``): one folder per bag,
``season_apples.csv``, ``season_unique.csv``, ``season_report.md`` / ``.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from applefit.batch.bags import find_bags, is_bag
from applefit.batch.runner import BatchOptions, outcome_rows, run_bags
from applefit.pipeline import cli as single


def add_arguments(parser: argparse.ArgumentParser) -> None:
    single.add_arguments(parser)
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes of a batch (default: one per core, at most one per bag)")
    parser.add_argument("--dask", default=None, metavar="ADDRESS",
                        help="run the bags on the Dask scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786; "
                             "the batch extra); outputs must be on a file system the workers share")
    parser.add_argument("--force", action="store_true", help="measure bags whose outputs are complete again")


def run(args: argparse.Namespace) -> int:
    specs = [str(b) for b in args.bag]
    if len(specs) == 1 and args.workers is None and args.dask is None and is_bag(Path(specs[0])):
        return single.run_one(args, specs[0])
    bags = find_bags(specs)
    options = BatchOptions(mode=args.masks, config_path=args.config, topics=single.topics_of(args),
                           sync=single.sync_of(args), images=not args.no_images, image_every=args.image_every,
                           max_frames=args.max_frames,
                           detect_workers=1 if args.detect_workers is None else args.detect_workers)
    out = Path(args.out) if args.out else Path("out") / "season"
    summary = run_bags(bags, out, options=options, workers=args.workers or 0, dask_address=args.dask,
                       force=args.force, progress=not args.quiet)
    (out / "batch.json").write_text(json.dumps({"workers": summary.workers, "scheduler": summary.scheduler,
                                                "seconds": summary.seconds, "bags": outcome_rows(summary)},
                                               indent=1) + "\n")
    print(summary.text())
    if summary.interrupted:
        return 130
    return 1 if summary.failed else 0
