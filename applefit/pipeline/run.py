"""The bag runner behind ``applefit run``: every paired frame of a ROS 2 bag measured, tracked and written.

:func:`run_bag` writes, as frames finish (so an interrupted run keeps every finished frame):
``apples.csv`` (thesis columns first; ``confirmed`` marks the rows of tracks counted as
apples), ``images/`` (annotated frames), ``results.mcap`` and ``summary.json``; at the end
``apples_unique.csv``, one fused row per counted apple (:mod:`applefit.results.unique`).
Reading, detection (two frames at once by default), geometry and tracking, and writing run in
their own threads (:mod:`applefit.pipeline.ahead`).

``results.mcap`` holds per frame, in the camera frame with the frame's stamp and frame_id:

- :data:`RESULTS_TOPIC` ``/applefit/apples``: applefit_msgs AppleArray (every field of each apple);
- :data:`MARKERS_TOPIC` ``/applefit/markers``: visualization_msgs/MarkerArray, exactly what the
  node publishes on ``~/markers`` (:func:`applefit.viz.marker_specs`);
- :data:`POSES_TOPIC` ``/applefit/poses``: geometry_msgs/PoseArray, as the node's ``~/poses``.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from applefit.bag import (
    APPLE_ARRAY,
    MARKER_ARRAY,
    POSE_ARRAY,
    BagFrame,
    BagReader,
    BagTopics,
    BagWriter,
    ReadStats,
    SyncConfig,
    apple_array_msg,
    marker_array_msg,
    pose_array_msg,
)
from applefit.errors import BagError, ModelError
from applefit.pipeline.ahead import DETECT_WORKERS, detect_ahead, one_blas_thread
from applefit.pipeline.measure import Measure, Measurement, MeasureMode, make_measure
from applefit.pipeline.processor import FrameProcessor, FrameResult
from applefit.pipeline.progress import Progress
from applefit.pipeline.truth import TRUTH_COUNT_DEFINITION, TRUTH_MIN_FRAMES, countable_truth
from applefit.results import COUNT_DEFINITION, ResultsCsvWriter, fuse_apples, read_apples_csv, write_unique_csv
from applefit.track import AppleTracker, TrackerConfig
from applefit.viz import annotate, marker_specs, pose_specs, save_image

#: Topics of results.mcap (module docstring).
RESULTS_TOPIC = "/applefit/apples"
MARKERS_TOPIC = "/applefit/markers"
POSES_TOPIC = "/applefit/poses"


@dataclass
class RunSummary:
    bag: str
    out: str
    mode: str
    frames: int = 0
    paired: int = 0
    messages: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    apples: int = 0
    unique_apples: int = 0
    count_definition: str = COUNT_DEFINITION
    truth_unique_apples: int | None = None
    truth_definition: str | None = None
    seconds: float = 0.0
    frames_per_s: float = 0.0
    error: str | None = None

    def text(self) -> str:
        lines = [f"bag: {self.bag}", f"mode: {self.mode}",
                 f"frames: {self.frames} processed ({self.paired} color/depth pairs; "
                 f"{sum(self.messages.values())} messages read)"]
        if self.skipped:
            lines.append("skipped: " + "; ".join(f"{n} {why}" for why, n in self.skipped.items()))
        else:
            lines.append("skipped: none")
        uniq = f"unique apples: {self.unique_apples} ({self.count_definition})"
        lines += [f"apples: {self.apples} measurements", uniq]
        if self.truth_unique_apples is not None:
            lines.append(f"ground truth: {self.truth_unique_apples} ({self.truth_definition})")
        lines += [
                  f"speed: {self.frames_per_s:.1f} frames/s ({self.seconds:.1f} s)", f"outputs: {self.out}"]
        if self.error:
            lines.append(f"error: {self.error}")
        return "\n".join(lines)


class RunOutputs:
    """apples.csv, annotated images and results.mcap (results and 3D-viewer topics), each written as frames finish."""

    def __init__(self, out: Path, *, images: bool = True, image_every: int = 1, image_ext: str = "jpg",
                 results_bag: bool = True) -> None:
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self.csv = ResultsCsvWriter(out / "apples.csv").open()
        self.images_dir = out / "images" if images else None
        if self.images_dir is not None:
            self.images_dir.mkdir(exist_ok=True)
        self.image_every = max(1, int(image_every))
        self.image_ext = image_ext
        self.bag: BagWriter | None = None
        if results_bag:
            # A rerun into the same directory replaces its outputs (apples.csv is rewritten too).
            self.bag = BagWriter(out / "results.mcap", overwrite=True).open()

    def write(self, frame: BagFrame, result: FrameResult) -> None:
        self.csv.write_frame(result.rows())
        if self.bag is not None:
            stamp, frame_id = result.stamp_ns, result.frame_id
            self.bag.write(RESULTS_TOPIC, APPLE_ARRAY, stamp,
                           apple_array_msg(result.apples, result.ids, result.measurement.scores,
                                           stamp_ns=stamp, frame_id=frame_id))
            self.bag.write(MARKERS_TOPIC, MARKER_ARRAY, stamp,
                           marker_array_msg(marker_specs(result.apples, result.ids), stamp_ns=stamp, frame_id=frame_id))
            self.bag.write(POSES_TOPIC, POSE_ARRAY, stamp,
                           pose_array_msg(pose_specs(result.apples), stamp_ns=stamp, frame_id=frame_id))
        if self.images_dir is not None and result.index % self.image_every == 0:
            img = annotate(frame.rgb, result.apples, frame.intrinsics, ids=result.ids, masks=result.measurement.masks,
                           header=f"frame {result.index}  t={result.stamp_ns * 1e-9:.3f}s")
            save_image(str(self.images_dir / f"frame_{result.index:06d}.{self.image_ext}"), img)

    def close(self) -> None:
        self.csv.close()
        if self.bag is not None:
            self.bag.close()


def run_bag(bag: str | Path, out: str | Path, *, mode: str = MeasureMode.MODEL, topics: BagTopics | None = None,
            sync: SyncConfig | None = None, tracker: TrackerConfig | None = None,
            config_path: str | Path | None = None, images: bool = True, image_every: int = 1,
            max_frames: int | None = None, progress: bool = True, results_bag: bool = True,
            measure: Measure | None = None, on_frame: Callable[[], None] | None = None,
            detect_workers: int = DETECT_WORKERS) -> RunSummary:
    """Measure every paired frame of ``bag`` into the folder ``out``; returns the summary (also ``summary.json``).

    ``mode``: ``"model"`` (the detection pipeline) or ``"gt"`` (a synthetic bag's
    ground-truth masks); ``config_path``: parameter YAML (``detect:``, ``geometry:``,
    ``tracker:``); ``images``/``image_every``: annotated images, every Nth frame;
    ``results_bag``: also write ``results.mcap`` (results, markers and poses); ``measure``:
    a measure already built (a batch worker reuses its models across bags; it must match
    ``mode`` and ``config_path``); ``on_frame``: called after each measured frame;
    ``detect_workers``: frames detected at once while the geometry measures the frame before
    (:func:`~applefit.pipeline.ahead.detect_ahead`). A damaged
    bag is processed up to the damage, its outputs written, then :class:`BagError` raised
    with the summary's text.
    """
    topics = topics if topics is not None else BagTopics()
    sync = sync if sync is not None else SyncConfig()
    out = Path(out)
    reader = BagReader(bag, topics=topics, sync=sync)
    t0 = time.monotonic()
    frames = reader.frames()
    first = next(frames, None)  # opens the bag: a bag without camera topics fails before any output
    try:
        measure = measure if measure is not None else make_measure(mode, config_path=config_path)
    except ModelError as exc:
        hint = " (a synthetic bag can be measured with its ground-truth masks: --masks gt)" \
            if first is not None and first.ground_truth is not None else ""
        raise ModelError(f"{exc}{hint}") from None
    tracker = tracker or TrackerConfig.load(None if config_path is None else str(config_path))
    processor = FrameProcessor(measure, AppleTracker(tracker))
    gt_topic = topics.ground_truth

    def read() -> Iterator[tuple[BagFrame, int]]:
        frame = first
        while frame is not None:
            yield frame, sum(reader.stats.messages.values()) - reader.stats.messages[gt_topic]
            frame = next(frames, None)

    # Built here, before any output exists: a bad detect_workers fails at once.
    detected = detect_ahead(lambda item: processor.detect(item[0]), read(), workers=detect_workers)

    def read_ahead() -> Iterator[tuple[BagFrame, Measurement, int]]:
        for (frame, done), found in detected:
            yield frame, found, done

    summary = RunSummary(bag=str(bag), out=str(out),
                         mode="ground-truth masks" if mode == MeasureMode.GT else "detection models")
    truth_ids: Counter[int] = Counter()  # ground-truth apple -> frames it was countable in (detector aside)
    outputs = RunOutputs(out, images=images, image_every=image_every, results_bag=results_bag)
    bar = Progress(reader.message_count, enabled=progress)

    # Reading, detection (detect_workers frames at once), geometry + tracking, and writing overlap
    # in threads (cv2, numpy, zlib and onnxruntime release the GIL); results are still written in
    # frame order. numpy's BLAS stays on one thread: these threads already fill the cores.
    with one_blas_thread():
        source = _Background(read_ahead(), depth=2)
        sink = _Writer(outputs.write, depth=3)
        try:
            for frame, prepared, done in source:
                result = processor(frame, prepared)
                sink.put(frame, result)
                if frame.ground_truth is not None:
                    truth_ids.update(set(countable_truth(frame.ground_truth)))
                bar.update(done, processor.count, processor.apples)
                if on_frame is not None:
                    on_frame()
                if max_frames is not None and processor.count >= max_frames:
                    break
        finally:
            source.stop()
            sink.close()  # every measured frame is written, even on Ctrl-C
            bar.close()
            outputs.close()
            _write_unique(out)
            _fill(summary, reader.stats, processor, truth_ids, time.monotonic() - t0)
            (out / "summary.json").write_text(json.dumps(summary.__dict__, indent=2) + "\n")
    if summary.error:
        raise BagError(f"{summary.error}. The {summary.frames} frames before the damage were processed and "
                       f"written to {out}")
    return summary


def _write_unique(out: Path) -> None:
    """``apples_unique.csv`` from the finished ``apples.csv``: one fused row per counted apple."""
    write_unique_csv(out / "apples_unique.csv", fuse_apples(read_apples_csv(out / "apples.csv")))


class _Background:
    """Iterate a generator in a thread, ``depth`` items ahead; its exceptions re-raise here."""

    def __init__(self, gen: Iterator[Any], *, depth: int) -> None:
        self._q: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._gen = gen
        self._thread = threading.Thread(target=self._run, name="applefit-read", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for item in self._gen:
                if not self._put(("item", item)):
                    return
            self._put(("end", None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, which re-raises it
            self._put(("error", exc))
        finally:
            close = getattr(self._gen, "close", None)
            if close is not None:
                close()  # a stopped generator still releases what it holds (the detection threads)

    def _put(self, item: tuple[str, Any]) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Iterator[Any]:
        while True:
            kind, item = self._q.get()
            if kind == "end":
                return
            if kind == "error":
                raise item
            yield item

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


class _Writer:
    """Write results in a thread, in order; ``close`` waits until all are written."""

    def __init__(self, write: Callable[[BagFrame, FrameResult], None], *, depth: int) -> None:
        self._write = write
        self._q: queue.Queue[tuple[BagFrame, FrameResult] | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="applefit-write", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self._error is None:
                try:
                    self._write(*item)
                except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread
                    self._error = exc

    def put(self, frame: BagFrame, result: FrameResult) -> None:
        if self._error is not None:
            raise self._error
        self._q.put((frame, result))

    def close(self) -> None:
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error


def _fill(summary: RunSummary, stats: ReadStats, processor: FrameProcessor, truth_ids: Counter[int],
          seconds: float) -> None:
    summary.frames = processor.count
    summary.paired = stats.paired
    summary.messages = dict(stats.messages)
    summary.skipped = dict(Counter(stats.skipped).most_common())
    summary.apples = processor.apples
    summary.unique_apples = processor.tracker.unique_count
    # The truth counts what was there to be seen, whatever the detector found.
    if truth_ids:
        summary.truth_unique_apples = sum(1 for n in truth_ids.values() if n >= TRUTH_MIN_FRAMES)
        summary.truth_definition = TRUTH_COUNT_DEFINITION
    summary.seconds = seconds
    summary.frames_per_s = processor.count / seconds if seconds > 0 else 0.0
    summary.error = stats.error
