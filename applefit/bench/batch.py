"""``applefit bench batch``: throughput of ``applefit run`` over many bags on this machine.

Renders ``--bags`` synthetic tree-row bags, then measures the same bags:

1. **sequential**: one ``applefit run BAG`` process per bag, one after another (what a user
   does today without the batch mode);
2. **local workers**: ``applefit run`` on all bags with ``--workers N`` for each N of ``--workers``;
3. **Dask**: the same bags on a ``LocalCluster`` of the best N worker processes (one thread
   each, :data:`applefit.batch.DASK_WORKER_CONFIG` unless ``--dask-defaults``), listening on
   127.0.0.1 only, with no dashboard (``--no-dask`` skips it).

Each bag's ``apples.csv`` must be identical in every run (checked; a difference is reported).
Reported: total frames / wall-clock second of each, and the ratios the targets are about.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from applefit.batch import DASK_WORKER_CONFIG, BatchOptions, run_bags


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bags", type=int, default=6, help="synthetic tree-row bags (default 6)")
    parser.add_argument("--frames", type=int, default=30, help="frames per bag (default 30, 2 s at 15 fps)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 3], help="worker counts to time")
    parser.add_argument("--masks", choices=("model", "gt"), default="model",
                        help="model: the bundled detection models (default); gt: ground-truth masks")
    parser.add_argument("--no-dask", action="store_true", help="skip the Dask run")
    parser.add_argument("--dask-defaults", action="store_true",
                        help="Dask's default worker settings (profiler on, 20 ms event-loop tick) instead of "
                             "applefit.batch.DASK_WORKER_CONFIG, the recommended ones")
    parser.add_argument("--seed", type=int, default=5000, help="seed of the first bag")
    parser.add_argument("--keep", type=Path, default=None, help="keep bags and outputs in this directory")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")


def _csvs(out: Path, names: list[str]) -> dict[str, str]:
    return {n: (out / n / "apples.csv").read_text() for n in names}


def run(args: argparse.Namespace) -> int:
    from applefit.synth import write_synthetic_bag

    root = args.keep or Path(tempfile.mkdtemp(prefix="applefit_bench_batch_"))
    bag_dir = root / "bags"
    bag_dir.mkdir(parents=True, exist_ok=True)
    bags = []
    for k in range(args.bags):
        bag = bag_dir / f"row_{args.seed + k}.mcap"
        if not bag.exists():
            print(f"bench batch: rendering bag {k + 1}/{args.bags} ({args.frames} frames)", file=sys.stderr)
            write_synthetic_bag(bag, frames=args.frames, fps=15, speed_mps=0.2, renderer="treerow", seed=args.seed + k)
        bags.append(bag)
    names = [b.stem for b in bags]
    frames = args.bags * args.frames
    results: dict[str, Any] = {"bags": args.bags, "frames_per_bag": args.frames, "masks": args.masks, "runs": {}}
    mismatches: list[str] = []

    def record(label: str, seconds: float, out: Path, reference: dict[str, str] | None) -> dict[str, str]:
        csvs = _csvs(out, names)
        if reference is not None:
            mismatches.extend(f"{label}: {n}" for n in names if csvs[n] != reference[n])
        results["runs"][label] = {"seconds": seconds, "frames_per_s": frames / seconds}
        print(f"  {label:28s} {seconds:7.1f} s  {frames / seconds:6.2f} frames/s", flush=True)
        return csvs

    print(f"bench batch: {args.bags} bags x {args.frames} frames ({frames} frames), masks {args.masks}")
    out = root / "sequential"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.monotonic()
    for bag, name in zip(bags, names, strict=True):
        subprocess.run([sys.executable, "-m", "applefit", "run", str(bag), "--out", str(out / name), "--masks",
                        args.masks, "--quiet", "--no-images"], check=True, stdout=subprocess.DEVNULL)
    reference = record("sequential processes", time.monotonic() - t0, out, None)

    options = BatchOptions(mode=args.masks, images=False)
    best = (0.0, 1)
    for n in args.workers:
        out = root / f"workers_{n}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.monotonic()
        summary = run_bags(bags, out, options=options, workers=n, progress=False)
        seconds = time.monotonic() - t0
        if summary.failed:
            raise RuntimeError(summary.text())
        record(f"--workers {n}", seconds, out, reference)
        best = max(best, (frames / seconds, n))
    results["best_workers"] = best[1]
    results["speedup_vs_sequential"] = best[0] / results["runs"]["sequential processes"]["frames_per_s"]

    if not args.no_dask:
        import dask
        from distributed import LocalCluster

        out = root / "dask"
        shutil.rmtree(out, ignore_errors=True)
        with dask.config.set({} if args.dask_defaults else DASK_WORKER_CONFIG), \
                LocalCluster(n_workers=best[1], processes=True, threads_per_worker=1, host="127.0.0.1",
                             dashboard_address=None) as cluster:  # type: ignore[no-untyped-call]  # not annotated
            t0 = time.monotonic()
            summary = run_bags(bags, out, options=options, dask_address=cluster.scheduler_address, progress=False)
            seconds = time.monotonic() - t0
        if summary.failed:
            raise RuntimeError(summary.text())
        record(f"dask, {best[1]} workers (loopback)", seconds, out, reference)
        results["dask_vs_local"] = (frames / seconds) / best[0]

    print(f"best --workers {best[1]}: {results['speedup_vs_sequential']:.2f}x sequential processes (target >= 1.3x)")
    if "dask_vs_local" in results:
        print(f"dask: {results['dask_vs_local']:.2f}x the local workers' throughput (target >= 0.90x)")
    print("results identical to the sequential runs: " + ("yes" if not mismatches else "NO: " + ", ".join(mismatches)))
    results["identical"] = not mismatches
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if not mismatches else 1
