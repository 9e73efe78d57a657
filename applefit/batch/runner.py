"""Run ``applefit run`` over many bags: local worker processes or a Dask cluster, resumable.

Each bag is one task, measured by :func:`applefit.pipeline.run_bag` into a staging folder
(``OUT/.partial/<name>``) that is renamed to ``OUT/<name>`` only when the bag finished: a
folder ``OUT/<name>`` with a ``summary.json`` is a complete bag, and a rerun skips it
(``force`` measures it again). A bag that fails (corrupt, truncated, no camera topics)
is reported with its reason and does not stop the others.

The models are loaded once per worker process, not once per bag (:func:`process_bag` keeps
them in a per-process cache), on local workers and on Dask workers alike.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from applefit.bag import BagTopics, SyncConfig
from applefit.batch.bags import output_names
from applefit.batch.season import SeasonFiles, write_season
from applefit.errors import AppleFitError, InputError
from applefit.pipeline import Measure, MeasureMode, make_measure, run_bag

#: Where a bag's folder is written before it is complete (renamed into place when it is).
STAGING = ".partial"
#: The reason given for a bag that an interrupted batch did not finish.
INTERRUPTED = "interrupted before it finished"


@dataclass(frozen=True, kw_only=True)
class BatchOptions:
    """What every bag of a batch is measured with (the options of ``applefit run``)."""

    mode: str = MeasureMode.MODEL
    config_path: str | None = None
    topics: BagTopics = field(default_factory=BagTopics)
    sync: SyncConfig = field(default_factory=SyncConfig)
    images: bool = True
    image_every: int = 1
    max_frames: int | None = None
    #: Frames each bag detects at once (``run_bag``): one, as the worker processes already fill the cores.
    detect_workers: int = 1


@dataclass
class BagOutcome:
    """One bag of a batch: ``status`` is ``done``, ``skipped`` (complete before) or ``failed`` (``error`` says why)."""

    bag: str
    name: str
    out: str
    status: str
    frames: int = 0
    unique_apples: int = 0
    seconds: float = 0.0
    error: str | None = None


@dataclass
class BatchSummary:
    """The closing summary of a batch run."""

    out: str
    outcomes: list[BagOutcome]
    workers: int
    scheduler: str
    seconds: float
    season: SeasonFiles | None = None
    interrupted: bool = False

    @property
    def failed(self) -> list[BagOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]

    @property
    def frames(self) -> int:
        """Frames measured by this run (skipped bags not included)."""
        return sum(o.frames for o in self.outcomes if o.status == "done")

    def text(self) -> str:
        n = {s: sum(o.status == s for o in self.outcomes) for s in ("done", "skipped", "failed")}
        rate = self.frames / self.seconds if self.seconds > 0 else 0.0
        lines = [f"bags: {len(self.outcomes)} ({n['done']} measured, {n['skipped']} complete before and skipped, "
                 f"{n['failed']} failed){'; interrupted' if self.interrupted else ''}",
                 f"scheduler: {self.scheduler}, {self.workers} worker(s)",
                 f"frames: {self.frames} measured in {self.seconds:.1f} s ({rate:.2f} frames/s)"]
        lines += [f"  failed: {o.bag}: {o.error}" for o in self.failed]
        if self.season is not None:
            lines.append(f"season: {self.season.apples}, {self.season.unique}, {self.season.report_md}")
        lines.append(f"outputs: {self.out}")
        return "\n".join(lines)


# -- per worker process --------------------------------------------------------------------------------

_MEASURES: dict[tuple[str, str | None], Measure] = {}
_MEASURES_LOCK = threading.Lock()
#: "frames": the frames measured by this process's bags (a shared counter in local workers; None elsewhere);
#: "stop": set by the batch process when it is interrupted (local workers; None elsewhere).
_SHARED: dict[str, Any] = {"frames": None, "stop": None}


class _Stopped(Exception):
    """The batch was interrupted: this worker's bag stops at its next frame."""


def _measure(options: BatchOptions) -> Measure:
    """This process's measure for ``options``: built (models loaded) on the first bag only."""
    key = (str(options.mode), options.config_path)
    with _MEASURES_LOCK:  # a Dask worker may run several bags in threads
        if key not in _MEASURES:
            _MEASURES[key] = make_measure(options.mode, config_path=options.config_path)
        return _MEASURES[key]


def _stop_requested() -> bool:
    stop = _SHARED["stop"]
    return stop is not None and bool(stop.is_set())


def _on_frame() -> None:
    """After each measured frame of a worker's bag: count it, and stop the bag if the batch was interrupted."""
    counter = _SHARED["frames"]
    if counter is not None:
        with counter.get_lock():
            counter.value += 1
    if _stop_requested():
        raise _Stopped


def process_bag(bag: str, out: str, options: BatchOptions) -> BagOutcome:
    """Measure one bag into ``out`` (through its staging folder); never raises for a bad bag."""
    final = Path(out)
    staging = final.parent / STAGING / final.name
    t0 = time.monotonic()
    if _stop_requested():
        return BagOutcome(bag, final.name, str(final), "failed", error=INTERRUPTED)
    if staging.exists():
        shutil.rmtree(staging)  # what an interrupted or failed attempt left
    staging.parent.mkdir(parents=True, exist_ok=True)
    try:
        summary = run_bag(bag, staging, mode=options.mode, topics=options.topics, sync=options.sync,
                          config_path=options.config_path, images=options.images, image_every=options.image_every,
                          max_frames=options.max_frames, progress=False, measure=_measure(options),
                          on_frame=_on_frame, detect_workers=options.detect_workers)
    except _Stopped:
        return BagOutcome(bag, final.name, str(final), "failed", seconds=time.monotonic() - t0, error=INTERRUPTED)
    except Exception as exc:  # noqa: BLE001 - one bad bag is reported with its reason; the batch goes on
        return BagOutcome(bag, final.name, str(final), "failed", seconds=time.monotonic() - t0,
                          error=f"{type(exc).__name__}: {exc}")
    if final.exists():
        shutil.rmtree(final)  # forced rerun of a complete bag
    os.replace(staging, final)
    return BagOutcome(bag, final.name, str(final), "done", frames=summary.frames,
                      unique_apples=summary.unique_apples, seconds=time.monotonic() - t0)


def _opencv_threads(n: int) -> None:
    import cv2

    cv2.setNumThreads(n)


def _init_worker(counter: Any, stop: Any, cv_threads: int) -> None:
    # Ctrl-C is the batch process's to handle: it reaches the whole process group, and a
    # worker that took it itself could lose it (between two bags it would only fail the
    # result it was sending) and measure the next bag to its end. The batch process sets
    # ``stop`` instead, which every worker reads at each frame.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _SHARED["frames"] = counter
    _SHARED["stop"] = stop
    _opencv_threads(cv_threads)


#: Dask worker settings for applefit (``dask.config`` keys): each bag's work holds the GIL for long
#: stretches, and every wake-up of another thread in the worker process takes it away (the profiler
#: samples every 10 ms, the event-loop health check runs every 20 ms, the memory monitor every 100 ms).
#: Set them where the workers start: ``dask.config.set(DASK_WORKER_CONFIG)`` before a ``LocalCluster``,
#: or as environment variables (:func:`dask_worker_environment`) for ``dask worker`` and dask-jobqueue.
DASK_WORKER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "1s",
}


def dask_worker_environment() -> dict[str, str]:
    """:data:`DASK_WORKER_CONFIG` as ``DASK_...`` environment variables (Dask's own naming)."""
    def env(key: str) -> str:
        return "DASK_" + "__".join(part.replace("-", "_").upper() for part in key.split("."))
    return {env(k): str(v) for k, v in DASK_WORKER_CONFIG.items()}


# -- the batch -------------------------------------------------------------------------------------------

def is_complete(out: Path) -> bool:
    """A bag's folder is complete when it exists with its summary (it is renamed into place only then)."""
    return (out / "summary.json").is_file()


def _skipped(bag: Path, out: Path) -> BagOutcome:
    summary = json.loads((out / "summary.json").read_text())
    return BagOutcome(str(bag), out.name, str(out), "skipped", frames=int(summary.get("frames", 0)),
                      unique_apples=int(summary.get("unique_apples", 0)))


def default_workers(n_bags: int) -> int:
    """As many worker processes as cores, at most one per bag."""
    return max(1, min(n_bags, os.cpu_count() or 1))


def run_bags(bags: Sequence[str | Path], out: str | Path, *, options: BatchOptions | None = None,
             workers: int = 0, dask_address: str | None = None, force: bool = False, progress: bool = True,
             stream: TextIO | None = None) -> BatchSummary:
    """Measure every bag into ``out/<bag name>``, then write the season table and report into ``out``.

    ``workers``: local worker processes (0: :func:`default_workers`); ``dask_address``: run
    the bags as tasks on the Dask scheduler there instead (``dask.distributed``, the
    ``batch`` extra); ``force``: measure complete bags again. Ctrl-C stops the batch,
    keeps the bags already finished and writes the season files from them.
    """
    options = options or BatchOptions()
    paths = [Path(b) for b in bags]
    if not paths:
        raise InputError("no bags to run")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    names = output_names(paths)
    outcomes: list[BagOutcome | None] = [None] * len(paths)
    todo: list[int] = []
    for i, name in enumerate(names):
        if not force and is_complete(root / name):
            outcomes[i] = _skipped(paths[i], root / name)
        else:
            todo.append(i)
    stream = sys.stderr if stream is None else stream
    t0 = time.monotonic()
    interrupted = False
    n_workers = 0
    scheduler = "none (every bag complete)"
    jobs = [(i, str(paths[i]), str(root / names[i])) for i in todo]

    def finish(i: int, outcome: BagOutcome) -> None:
        outcomes[i] = outcome
        if progress:
            done = sum(o is not None and o.status != "skipped" for o in outcomes)
            what = f"{outcome.frames} frames, {outcome.unique_apples} apples" if outcome.status == "done" \
                else f"FAILED: {outcome.error}"
            stream.write(f"applefit run: bag {done}/{len(todo)} {outcome.name}: {what} ({outcome.seconds:.1f} s)\n")
            stream.flush()

    try:
        if jobs and dask_address:
            scheduler = f"dask at {dask_address}"
            n_workers = _run_dask(jobs, options, dask_address, finish)
        elif jobs:
            n_workers = workers or default_workers(len(jobs))
            scheduler = "local processes"
            _run_local(jobs, options, n_workers, finish, stream if progress else None)
    except KeyboardInterrupt:
        interrupted = True
    for i in range(len(paths)):
        if outcomes[i] is None:
            outcomes[i] = BagOutcome(str(paths[i]), names[i], str(root / names[i]), "failed", error=INTERRUPTED)
    final = [o for o in outcomes if o is not None]
    season = write_season(root, [(o.name, Path(o.out)) for o in final if o.status in ("done", "skipped")])
    return BatchSummary(str(root), final, n_workers, scheduler, time.monotonic() - t0, season, interrupted)


def _run_local(jobs: list[tuple[int, str, str]], options: BatchOptions, workers: int,
               finish: Callable[[int, BagOutcome], None], stream: TextIO | None) -> None:
    # spawn: fresh interpreters. A forked child inherits the parent's thread pools (OpenMP,
    # onnxruntime, open3d) in whatever state they were, and can hang in them.
    context = multiprocessing.get_context("spawn")
    counter = context.Value("q", 0)
    stop = context.Event()
    cv_threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                             initargs=(counter, stop, cv_threads)) as pool:
        pending: dict[Future[BagOutcome], tuple[int, str, str]] = {
            pool.submit(process_bag, bag, out, options): (i, bag, out) for i, bag, out in jobs}
        t0, last = time.monotonic(), 0.0
        try:
            while pending:
                done, _ = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                for fut in done:
                    i, bag, out = pending[fut]
                    try:
                        finish(i, fut.result())
                    except Exception as exc:  # noqa: BLE001 - a worker that died (killed, out of memory)
                        finish(i, BagOutcome(bag, Path(out).name, out, "failed", error=f"{type(exc).__name__}: {exc}"))
                    del pending[fut]  # only once recorded: a Ctrl-C in between finds it below
                now = time.monotonic()
                if stream is not None and now - last >= 10.0:
                    last = now
                    stream.write(f"applefit run: {len(jobs) - len(pending)}/{len(jobs)} bags, {counter.value} frames, "
                                 f"{counter.value / max(now - t0, 1e-9):.1f} frames/s\n")
                    stream.flush()
        except KeyboardInterrupt:
            stop.set()  # the running bags stop at their next frame, the queued ones before they start
            pool.shutdown(wait=True, cancel_futures=True)
            # A bag whose worker finished before the interrupt, but that the loop above had not yet seen
            # (it polls once a second), is finished: keep it, so that it enters the season files.
            for fut, (i, _, _) in pending.items():
                if fut.done() and not fut.cancelled() and fut.exception() is None \
                        and fut.result().error != INTERRUPTED:
                    finish(i, fut.result())
            raise


def _run_dask(jobs: list[tuple[int, str, str]], options: BatchOptions, address: str,
              finish: Callable[[int, BagOutcome], None]) -> int:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        raise AppleFitError("--dask needs dask.distributed: pip install 'applefit[batch]'") from exc
    with Client(address) as client:  # type: ignore[no-untyped-call]  # distributed is not annotated
        n_workers = len(client.scheduler_info().get("workers", {}))
        # Dask's convention is one thread per library in a worker (its nanny sets OMP_NUM_THREADS=1):
        # OpenCV's own pool would oversubscribe the cores shared with the other workers.
        client.run(_opencv_threads, 1)
        futures = {client.submit(process_bag, bag, out, options, pure=False): i for i, bag, out in jobs}
        try:
            for fut in as_completed(futures):  # type: ignore[no-untyped-call]  # distributed is not annotated
                finish(futures[fut], fut.result())
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise
    return n_workers


def outcome_rows(summary: BatchSummary) -> list[dict[str, Any]]:
    """The outcomes as JSON-ready dicts (``batch.json``)."""
    return [asdict(o) for o in summary.outcomes]
