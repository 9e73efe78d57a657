"""apple_estimator: measure apples live from RealSense topics (the thesis yolo_gc_node).

    python -m applefit_ros.apple_estimator --ros-args --params-file config/ros.yaml

Subscribes to color, aligned depth and camera_info; pairs color and depth with the
approximate-time synchroniser shared with the bag reader; measures each pair
(detection pipeline, or ``masks:=gt`` for a synthetic bag's ground truth) in a
worker thread (detection, then geometry and tracking in a second one: ``pipelined``); tracks apple IDs; publishes

- ``~/markers`` visualization_msgs/MarkerArray: sphere of the estimated diameter, arrow
  along the 3D axis (thesis colours), text ID; DELETEALL first and a lifetime;
- ``~/poses`` geometry_msgs/PoseArray: each pose's z axis is the apple axis;
- ``~/debug_image`` sensor_msgs/Image: the annotated image;
- ``~/apples_json`` std_msgs/String: one JSON document per frame with the CSV fields;
- ``~/apples`` applefit_msgs/AppleArray and ``~/full_data`` applefit_msgs/AppleData (the thesis
  message, one per apple), when applefit_msgs is built and importable.

The worker queue is bounded: when processing falls behind, the oldest waiting
frame is dropped (counted and logged) rather than letting latency grow; with
``prefer_fresh`` (and ``queue_size`` 1) a frame that has waited over half the frame
interval gives way to the next one (:func:`fresh_wait_s`).

Time jumps (loop playback, a restarted driver) restart the pairing and, when the stamps go
back, the apple tracks; stray stamps are dropped (:mod:`applefit.bag.sync`). Every frame
that is not measured is counted under its cause, every cause is warned about rate-limited
on its own, and the figures (input rates, drops by cause, where the time goes, latency)
go to ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, every ``diagnostics_period_s``)
and to the log line every ``stats_period_s``, both from one snapshot (:meth:`AppleEstimator.report`).

This module is the node's wiring (parameters, subscriptions, pairing, queue, worker,
stats); the output messages are built in :mod:`applefit_ros.messages`.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from applefit.bag import ApproximateTimeSync, BagTopics, FrameBuilder, decode_ground_truth, intrinsics_from_info
from applefit.bag.frames import WarningLimiter
from applefit.camera import CameraIntrinsics
from applefit.pipeline import MODES, FrameLike, FrameProcessor, FrameResult, make_measure
from applefit.track import AppleTracker, TrackerConfig
from applefit_ros import messages
from applefit_ros.common import (
    ERROR,
    OK,
    OPTIONAL_STAGES,
    STAGES,
    WARN,
    declare,
    diagnostic_array,
    incompatible_qos_logger,
    qos,
    stamp_to_ns,
)
from applefit_ros.common import log_info as _log

_T = BagTopics()
DEFAULTS: dict[str, Any] = {
    "color_topic": _T.color,
    "depth_topic": _T.depth,
    "camera_info_topic": _T.camera_info,
    "ground_truth_topic": _T.ground_truth,
    "masks": "model",                  # model | gt (ground-truth masks of a synthetic bag: testing/evaluation)
    "config": "",                      # applefit parameter YAML (detect:, geometry:, tracker:); "" = defaults
    # reliable: no silent loss of large images (realsense-ros and bag players publish reliable);
    # best_effort also receives from best-effort publishers but may lose frames under load.
    "qos_reliability": "reliable",
    "qos_depth": 5,
    "sync_slop_s": 0.015,
    "sync_queue_size": 10,
    "sync_max_jump_s": 1.0,            # a stamp this far from its stream's newest breaks continuity
    "sync_jump_confirm": 3,            # consecutive such stamps that confirm a time jump (else outliers)
    "queue_size": 1,                   # frames waiting for the worker; beyond that the oldest is dropped
    # With queue_size 1: when the worker frees up and the waiting frame has waited longer than half the
    # frame interval, it takes the next frame instead (due sooner than the wait it saves): fresher
    # results when processing is behind the camera. false = always the waiting one.
    "prefer_fresh": True,
    # true: two stages, each in its own thread: the next frame's detection (onnxruntime, which releases
    # the GIL, one thread per model) runs while this frame is measured (geometry and tracking), so a
    # result comes every max(detection, geometry) rather than every detection + geometry: more results
    # a second, each a little later. false: one stage, the detection on all cores: each result sooner.
    "pipelined": False,
    "marker_lifetime_s": 0.5,
    "publish_debug_image": True,
    "gt_wait_s": 5.0,                  # in masks:=gt, how long a frame waits for its ground truth
    "stats_period_s": 5.0,
    "diagnostics_period_s": 1.0,       # /diagnostics (diagnostic_msgs/DiagnosticArray); 0 = not published
    "diagnostics_window_s": 5.0,       # the rates and the status level look at this many recent seconds
}

#: The timing figures (median, p95) are over this many recent frames.
RECENT_FRAMES = 200
#: A stamp this far behind the wall clock is recorded time (a bag played without restamp), not a latency.
WALL_CLOCK_LIMIT_MS = 60_000.0
#: Synchroniser drop reasons, as the figures name them.
SYNC_DROPS = {"late": "sync late", "duplicate": "sync duplicate", "future": "sync future", "past": "sync past",
              "no_partner": "sync no partner", "queue_full": "sync queue full"}

#: Figures that count problems (keys starting so): the log line shows them only once they are not zero.
PROBLEM_KEYS = ("dropped", "malformed", "never arrived", "time jumps", "out of order", "incompatible", "errors")

#: A message in the synchroniser: (message, time.monotonic() and time.time_ns() at its callback).
Arrival = tuple[Any, float, int]


@dataclass(slots=True)
class Job:
    """A paired frame on its way to the worker."""

    cmsg: Any
    dmsg: Any
    intrinsics: CameraIntrinsics
    epoch: int                                             # time base: a new one restarts the tracks
    timing: dict[str, float] = field(default_factory=dict)  # ms spent so far, per stage
    since: float = 0.0                                     # time.monotonic() the current wait began


def fresh_wait_s(waited_s: float, interval_s: float) -> float:
    """How long to wait for the next frame instead of taking one that has waited ``waited_s`` (0: take it).

    The next frame is due in ``interval_s - waited_s``: worth waiting for when that is sooner than
    the wait it saves, i.e. after half an interval; half an interval more allows for jitter. Past
    that, or without a steady rate (NaN, or an interval of a second or more), the waiting frame
    is the newest there is.
    """
    if not 0.0 < interval_s < 1.0 or waited_s <= 0.5 * interval_s:
        return 0.0
    return max(1.5 * interval_s - waited_s, 0.0)


class TimedTracker(AppleTracker):
    """AppleTracker that keeps the duration of its last update, so the node can tell tracking from geometry."""

    last_ms = 0.0

    def update(self, stamp_ns: int, centers: np.ndarray, masks: np.ndarray | Sequence[np.ndarray],
               radii: Sequence[float] | None = None, *, scores: Sequence[float] | None = None,
               evidence: Sequence[float] | None = None, low: Sequence[bool] | np.ndarray | None = None) -> list[int]:
        t0 = time.perf_counter()
        try:
            return super().update(stamp_ns, centers, masks, radii, scores=scores, evidence=evidence, low=low)
        finally:
            self.last_ms = 1000 * (time.perf_counter() - t0)


class AppleEstimator(Node):
    def __init__(self) -> None:
        super().__init__("apple_estimator")
        self.p = declare(self, DEFAULTS)
        self.done = False
        self.exit_code = 0
        log = self.get_logger()
        if self.p["masks"] not in MODES:
            log.error(f"masks:={self.p['masks']!r} unknown; choose one of {MODES}")
            self.done, self.exit_code = True, 2
            return
        config = self.p["config"] or None
        try:
            # One stage has the cores to itself between frames: onnxruntime's own threads (all of them).
            # Two stages share them: one thread per model, the other core for the geometry. A parameter
            # file's detect.threads wins over both.
            measure = make_measure(self.p["masks"], config_path=config, threads=1 if self.p["pipelined"] else 0)
            self.tracker = TimedTracker(TrackerConfig.load(config))
            self.sync = ApproximateTimeSync(
                2, queue_size=int(self.p["sync_queue_size"]), slop_s=float(self.p["sync_slop_s"]),
                max_jump_s=float(self.p["sync_max_jump_s"]), jump_confirm=int(self.p["sync_jump_confirm"]),
                names=("color", "depth"), on_event=self._on_sync_event)
        except Exception as exc:  # noqa: BLE001 - any start-up failure is an exit code, not a traceback
            log.error(f"cannot start: {type(exc).__name__}: {exc}")
            self.done, self.exit_code = True, 1
            return
        self.processor = FrameProcessor(measure, self.tracker)

        def warn(text: str) -> None:
            log.warning(text)

        # Each kind of problem is warned about on its own, rate-limited (rclpy's throttle is per call site).
        self.warn_limited = WarningLimiter(warn)
        # A time jump is said once per jump; only a source that jumps all the time is held back.
        self.warn_jump = WarningLimiter(warn, period_s=1.0)
        self.builder = FrameBuilder(warn=warn)
        self._lock = threading.Lock()
        self.intrinsics: CameraIntrinsics | None = None
        self.truth: OrderedDict[int, str] = OrderedDict()  # stamp_ns -> ground-truth document (masks:=gt)
        self._awaiting_gt: list[Job] = []
        self.queue: queue.Queue[Job] = queue.Queue(maxsize=max(1, int(self.p["queue_size"])))
        self.counts = {"color": 0, "depth": 0, "info": 0, "truth": 0, "pairs": 0, "dropped": 0, "processed": 0,
                       "errors": 0, "no_camera_info": 0, "no_ground_truth": 0, "qos_incompatible": 0}
        self.last_error = ""
        self._last_error_at = 0.0
        self._epoch = 0              # time bases seen by the executor (a backward jump starts one)
        self._worker_epoch = 0       # the one the tracks belong to
        self._last_pair_ns: int | None = None
        self._frame_id = ""
        self._started = time.monotonic()
        self._recent: deque[dict[str, float]] = deque(maxlen=RECENT_FRAMES)  # per frame: timing_ms + latency_ms
        self._arrivals: deque[float] = deque(maxlen=16)  # time.monotonic() of the latest frames queued
        self._history: deque[tuple[float, dict[str, int]]] = deque(maxlen=1000)
        self._history.append((self._started, self._totals()))

        def bump() -> None:
            self._count("qos_incompatible")

        q = qos(self.p["qos_reliability"], self.p["qos_depth"], node=self)

        def sub(msgtype: type[Any], topic: str, cb: Callable[[Any], None], profile: Any = q) -> Subscription[Any]:
            on_incompatible = incompatible_qos_logger(self, f"subscription {topic}", bump)
            ev = SubscriptionEventCallbacks(incompatible_qos=on_incompatible)
            return self.create_subscription(msgtype, topic, cb, profile, event_callbacks=ev)

        self.subs = [
            sub(Image, self.p["color_topic"], self._on_color),
            sub(Image, self.p["depth_topic"], self._on_depth),
            sub(CameraInfo, self.p["camera_info_topic"], self._on_info),
        ]
        if self.p["masks"] == "gt":
            # Small messages, needed for every frame: a deep history so none is overwritten while
            # the executor is busy (the frame queue, not this topic, decides what is dropped).
            self.subs.append(sub(String, self.p["ground_truth_topic"], self._on_truth,
                                 qos("reliable", 100, latched=True)))
        # Results are small: a deep reliable history so a busy subscriber loses none of them.
        out_q = qos("reliable", 100)

        def pub(msgtype: type[Any], topic: str, profile: Any = out_q) -> Publisher[Any]:
            ev = PublisherEventCallbacks(incompatible_qos=incompatible_qos_logger(self, f"publisher {topic}", bump))
            return self.create_publisher(msgtype, topic, profile, event_callbacks=ev)

        self.pub_markers = pub(MarkerArray, "~/markers")
        self.pub_poses = pub(PoseArray, "~/poses")
        self.pub_debug = pub(Image, "~/debug_image", qos("reliable", 2))
        self.pub_json = pub(String, "~/apples_json")
        # The ROS convention: every node reports on the absolute /diagnostics topic.
        self.pub_diagnostics = pub(DiagnosticArray, "/diagnostics", qos("reliable", 10))
        self.pub_apples: Publisher[Any] | None = None
        self.pub_full_data: Publisher[Any] | None = None
        try:
            from applefit_msgs.msg import AppleArray, AppleData  # only in a full ROS install with the package built

            self.pub_apples = pub(AppleArray, "~/apples")
            # The thesis topic: one AppleData (radius in cm) per apple.
            self.pub_full_data = pub(AppleData, "~/full_data")
        except ImportError:
            log.info("applefit_msgs not importable: ~/apples (AppleArray) not published; "
                     "~/apples_json carries the same data")
        self._stop = threading.Event()
        # Detected frames on their way to the measuring stage: one at most, so detection runs no
        # further ahead than the frame after the one being measured (the input queue drops the rest).
        self._detected: queue.Queue[tuple[Job, FrameLike, Any]] = queue.Queue(maxsize=1)
        self.worker = threading.Thread(target=self._work, name="apple_estimator_worker", daemon=True)
        self.threads = [self.worker]
        if self.p["pipelined"]:
            self.threads.append(threading.Thread(target=self._measure_work, name="apple_estimator_measure",
                                                 daemon=True))
        for thread in self.threads:
            thread.start()
        self.stats_timer = self.create_timer(float(self.p["stats_period_s"]), self._log_stats)
        if float(self.p["diagnostics_period_s"]) > 0:
            self.diagnostics_timer = self.create_timer(float(self.p["diagnostics_period_s"]),
                                                       self._publish_diagnostics)
        log.info(f"measuring with {'ground-truth masks' if self.p['masks'] == 'gt' else 'the detection models'}; "
                 f"color {self.p['color_topic']}, depth {self.p['depth_topic']}, info {self.p['camera_info_topic']}, "
                 f"QoS {self.p['qos_reliability']}")

    # -- counters (both threads) --------------------------------------------------------------------

    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counts[key] += n

    def _error(self, text: str) -> None:
        """A failure that is not a frame's fault kind (an exception): counted as an error and kept as the last one."""
        with self._lock:
            self.counts["errors"] += 1
            self.last_error, self._last_error_at = text, time.monotonic()

    def _note(self, text: str) -> None:
        """The reason a frame was not measured, kept as the last error."""
        with self._lock:
            self.last_error, self._last_error_at = text, time.monotonic()

    # -- input callbacks (executor thread) ----------------------------------------------------------

    def _guard(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - a malformed message is logged and skipped, never stops the node
            text = f"{what}: message ignored ({type(exc).__name__}: {exc})"
            self._error(text)
            self.warn_limited(f"ignored:{what}:{type(exc).__name__}", text)

    def _on_color(self, msg: Any) -> None:
        self.counts["color"] += 1
        self._guard("color", self._push, 0, msg)

    def _on_depth(self, msg: Any) -> None:
        self.counts["depth"] += 1
        self._guard("depth", self._push, 1, msg)

    def _on_info(self, msg: Any) -> None:
        self.counts["info"] += 1

        def set_info(m: Any) -> None:
            self.intrinsics = intrinsics_from_info(m)
        self._guard("camera_info", set_info, msg)

    def _on_truth(self, msg: Any) -> None:
        self.counts["truth"] += 1

        def add(m: Any) -> None:
            # Keep the text; the masks are decoded only for frames the worker measures.
            stamp = int(json.loads(m.data)["stamp_ns"])
            with self._lock:
                self.truth[stamp] = m.data
                while len(self.truth) > 256:
                    self.truth.popitem(last=False)
            waiting, self._awaiting_gt = self._awaiting_gt, []
            for job in waiting:
                if stamp_to_ns(job.cmsg.header.stamp) in self.truth:
                    job.timing["gt_wait_ms"] = 1000 * (time.monotonic() - job.since)
                    self._enqueue(job)
                else:
                    self._awaiting_gt.append(job)
        self._guard("ground_truth", add, msg)

    def _on_sync_event(self, kind: str, stream: str, text: str) -> None:
        if kind.startswith("jump"):
            self.warn_jump(kind, text)
        else:
            self.warn_limited(f"sync {kind}:{stream}", text)

    def _push(self, stream: int, msg: Any) -> None:
        arrival: Arrival = (msg, time.monotonic(), time.time_ns())
        if stream == 0:
            self._frame_id = str(msg.header.frame_id)
        for (cstamp, (cmsg, c_mono, c_wall)), (_, (dmsg, _, _)) in self.sync.push(
                stream, stamp_to_ns(msg.header.stamp), arrival):
            self.counts["pairs"] += 1
            if self._last_pair_ns is not None and cstamp < self._last_pair_ns:
                # Pairs come out in stamp order within one time base: the stamps went back (a loop),
                # so the apple tracks of the old stamps must not be continued.
                self._epoch += 1
            self._last_pair_ns = cstamp
            if self.intrinsics is None:
                self._count("no_camera_info")
                self.warn_limited("noinfo", f"no camera_info on {self.p['camera_info_topic']} yet: waiting "
                                            f"({self.counts['no_camera_info']} frames skipped so far)")
                continue
            now = time.monotonic()
            job = Job(cmsg, dmsg, self.intrinsics, self._epoch, since=now,
                      timing={"transport_ms": (c_wall - cstamp) * 1e-6, "sync_ms": 1000 * (now - c_mono)})
            if self.p["masks"] == "gt" and cstamp not in self.truth:
                # Topics are delivered independently (a reliable resend can lag by seconds):
                # hold the frame until its ground truth is in, for at most gt_wait_s.
                self._awaiting_gt.append(job)
                self._expire_awaiting()
                continue
            if self.p["masks"] == "gt":
                job.timing["gt_wait_ms"] = 0.0
            self._enqueue(job)

    def _expire_awaiting(self) -> None:
        limit = time.monotonic() - float(self.p["gt_wait_s"])
        while self._awaiting_gt and (self._awaiting_gt[0].since < limit or len(self._awaiting_gt) > 100):
            self._awaiting_gt.pop(0)
            self._count("no_ground_truth")
            text = f"no ground truth for a frame within gt_wait_s={self.p['gt_wait_s']} s (masks:=gt): skipped"
            self._note(text)
            self.warn_limited("nogt", text)

    def _enqueue(self, job: Job) -> None:
        job.since = time.monotonic()
        self._arrivals.append(job.since)
        try:
            self.queue.put_nowait(job)
        except queue.Full:
            with contextlib.suppress(queue.Empty):  # the worker took it meanwhile
                self.queue.get_nowait()  # drop the oldest: the newest frame matters most
            self._count("dropped")
            self.warn_limited("queue", f"processing is behind: {self.counts['dropped']} frames dropped from the "
                                       "queue so far")
            self.queue.put_nowait(job)

    # -- worker thread ------------------------------------------------------------------------------

    def _work(self) -> None:
        """The first stage: the next frame off the input queue, decoded and detected."""
        while not self._stop.is_set():
            try:
                job = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            with self._guarded():
                if self.p["prefer_fresh"] and self.queue.maxsize == 1:
                    # Only in newest-frame mode: a deeper queue asks for every frame, in order.
                    job = self._fresher(job)
                job.timing["queue_ms"] = 1000 * (time.monotonic() - job.since)
                detected = self._detect(job)
                if detected is None:
                    continue
                if not self.p["pipelined"]:
                    self._measure(job, *detected)
                    continue
                job.since = time.monotonic()
                while not self._stop.is_set():
                    with contextlib.suppress(queue.Full):
                        self._detected.put((job, *detected), timeout=0.1)
                        break

    def _measure_work(self) -> None:
        """The second stage (``pipelined``): geometry, tracking and publishing of the detected frames, in order."""
        while not self._stop.is_set():
            try:
                job, frame, found = self._detected.get(timeout=0.1)
            except queue.Empty:
                continue
            with self._guarded():
                job.timing["handoff_ms"] = 1000 * (time.monotonic() - job.since)
                self._measure(job, frame, found)

    @contextlib.contextmanager
    def _guarded(self) -> Iterator[None]:
        """One bad frame is counted and logged; the stage goes on."""
        try:
            yield
        except Exception as exc:  # noqa: BLE001 - any error of one frame, whatever its type
            if not self.context.ok():
                return  # shutting down (Ctrl-C): publishing fails, nothing to report
            text = f"frame not processed: {type(exc).__name__}: {exc}"
            self._error(text)
            self.warn_limited(f"process:{type(exc).__name__}", text)

    def _fresher(self, job: Job) -> Job:
        """``job``, or the next frame when that is due sooner than ``job`` has waited (see prefer_fresh)."""
        times = np.asarray(self._arrivals)
        interval = float(np.median(np.diff(times))) if len(times) >= 4 else math.nan
        timeout = fresh_wait_s(time.monotonic() - job.since, interval)
        if timeout <= 0.0:
            return job
        try:
            newer = self.queue.get(timeout=timeout)
        except queue.Empty:
            return job
        self._count("dropped")
        return newer

    def _detect(self, job: Job) -> tuple[FrameLike, Any] | None:
        """The frame of ``job`` and its detections; None for a frame that is skipped (counted and noted)."""
        timing = job.timing
        t0 = time.perf_counter()
        frame = self.builder.build(job.cmsg, job.dmsg, job.intrinsics, color_topic=self.p["color_topic"],
                                   depth_topic=self.p["depth_topic"])
        if frame is None:
            if self.builder.last_skip is not None:
                self._note(self.builder.last_skip[1])
            return None
        if self.p["masks"] == "gt":
            with self._lock:
                text = self.truth.get(frame.stamp_ns)
            frame.ground_truth = None if text is None else decode_ground_truth(text)
            if frame.ground_truth is None:
                self._count("no_ground_truth")
                self._note("no ground truth for a frame (masks:=gt): skipped")
                self.warn_limited("nogt", "no ground truth for a frame (masks:=gt): skipped")
                return None
        t1 = time.perf_counter()
        found = self.processor.detect(frame)
        timing["decode_ms"] = 1000 * (t1 - t0)
        timing["detection_ms"] = 1000 * (time.perf_counter() - t1)
        return frame, found

    def _measure(self, job: Job, frame: FrameLike, found: Any) -> None:
        """Geometry and tracking of a detected frame, then its results published."""
        if job.epoch != self._worker_epoch:
            # The stamps went back: old tracks would be matched against predictions into the past.
            self._worker_epoch = job.epoch
            self.tracker.tracks.clear()
        timing = job.timing
        t0 = time.perf_counter()
        result = self.processor(frame, found)
        elapsed_ms = 1000 * (time.perf_counter() - t0)
        timing["tracking_ms"] = self.tracker.last_ms
        timing["geometry_ms"] = elapsed_ms - self.tracker.last_ms
        # decode + detection + geometry + tracking: the work, without the waits between the stages
        timing["processing_ms"] = timing["decode_ms"] + timing["detection_ms"] + elapsed_ms
        self._publish(frame, result, job.cmsg.header, timing)

    def _publish(self, frame: FrameLike, result: FrameResult, header: Any, timing: dict[str, float]) -> None:
        t0 = time.perf_counter()
        self.pub_markers.publish(messages.marker_array(result, header, lifetime_s=float(self.p["marker_lifetime_s"])))
        self.pub_poses.publish(messages.pose_array(result, header))
        if self.pub_apples is not None and self.pub_full_data is not None:
            self.pub_apples.publish(messages.apple_array(result, header))
            for m in messages.apple_data(result, header):
                self.pub_full_data.publish(m)
        # The JSON goes last of the results, so its figures cover the publishing of the others.
        timing["publishing_ms"] = 1000 * (time.perf_counter() - t0)
        latency_ms = (time.time_ns() - stamp_to_ns(header.stamp)) * 1e-6
        c = self.counts
        counts = {"color": c["color"], "depth": c["depth"], "pairs": c["pairs"],
                  "processed": c["processed"] + 1,  # this frame included: it is counted once published
                  "dropped": c["dropped"], "missed": self.sync.stats.missing["color"], "errors": c["errors"],
                  "skipped": sum(self.builder.skipped.values()), "sync_dropped": self.sync.stats.dropped_total(),
                  "time_jumps": sum(self.sync.stats.jumps.values())}
        self.pub_json.publish(messages.apples_json(result, latency_ms=latency_ms, timing_ms=timing, counts=counts))
        recent = {**timing, "latency_ms": latency_ms}
        # Annotating is work on every frame: done only while someone subscribes.
        if self.p["publish_debug_image"] and self.pub_debug.get_subscription_count():
            t1 = time.perf_counter()
            self.pub_debug.publish(messages.debug_image(frame, result, header))
            recent["debug_image_ms"] = 1000 * (time.perf_counter() - t1)
        with self._lock:
            self.counts["processed"] += 1
            self._recent.append(recent)

    # -- figures: one snapshot for the log line and /diagnostics -------------------------------------

    def _totals(self) -> dict[str, int]:
        """Cumulative counters the recent-window figures are differences of."""
        c, st = self.counts, self.sync.stats
        return {"color": c["color"], "depth": c["depth"], "info": c["info"], "truth": c["truth"],
                "pairs": c["pairs"], "processed": c["processed"], "errors": c["errors"],
                "qos_incompatible": c["qos_incompatible"], "jumps": sum(st.jumps.values()),
                "dropped": (c["dropped"] + st.dropped_total() + c["no_camera_info"] + c["no_ground_truth"]
                            + sum(self.builder.skipped.values()))}

    def report(self) -> tuple[int, str, list[tuple[str, str]]]:
        """(level OK/WARN/ERROR, summary, figures as (key, value)) now: what /diagnostics and the log line show."""
        now = time.monotonic()
        totals = self._totals()
        self._history.append((now, totals))
        recent_s = float(self.p["diagnostics_window_s"])
        while len(self._history) > 2 and self._history[1][0] <= now - recent_s:
            self._history.popleft()
        t_old, old = self._history[0]
        span = now - t_old
        delta = {k: totals[k] - old[k] for k in totals}

        def rate(key: str) -> str:
            return f"{delta[key] / span:.1f}" if span > 0 else "n/a"

        c, st = self.counts, self.sync.stats
        gt = self.p["masks"] == "gt"
        with self._lock:
            recent = list(self._recent)
            last_error, error_at = self.last_error, self._last_error_at
        skipped = dict(self.builder.skipped)
        sync_drops = st.dropped_by_reason()
        values: list[tuple[str, str]] = [
            ("color rate (Hz)", rate("color")), ("depth rate (Hz)", rate("depth")),
            ("camera_info rate (Hz)", rate("info"))]
        if gt:
            values.append(("ground truth rate (Hz)", rate("truth")))
        values += [("result rate (Hz)", rate("processed")),
                   ("color received", str(c["color"])), ("depth received", str(c["depth"])),
                   ("camera_info received", str(c["info"])), ("pairs", str(c["pairs"])),
                   ("processed", str(c["processed"])), ("dropped (queue)", str(c["dropped"]))]
        values += [(f"dropped ({name})", str(sync_drops[reason])) for reason, name in SYNC_DROPS.items()]
        values += [("dropped (no camera_info)", str(c["no_camera_info"]))]
        if gt:
            values.append(("dropped (no ground truth)", str(c["no_ground_truth"])))
        values.append(("dropped (malformed)", str(sum(skipped.values()))))
        values += [(f"malformed: {reason}", str(n)) for reason, n in sorted(skipped.items())]
        values += [("out of order (paired)", str(sum(st.out_of_order.values()))),
                   ("never arrived (color)", str(st.missing["color"])),
                   ("never arrived (depth)", str(st.missing["depth"])),
                   ("time jumps back", str(st.jumps["back"])), ("time jumps forward", str(st.jumps["forward"])),
                   ("incompatible QoS events", str(c["qos_incompatible"])),
                   ("errors", str(c["errors"])),
                   ("last error", f"{last_error} ({now - error_at:.0f} s ago)" if last_error else "none")]
        values += _timing_figures(recent)
        values += [("waiting", str(self.queue.qsize() + self._detected.qsize() + len(self._awaiting_gt))),
                   # Counted as applefit run and applefit report count: tracks confirmed on evidence.
                   ("unique apples", str(self.tracker.unique_count))]
        # The level: what a robot's monitor should act on, from the recent window.
        level, message = OK, f"measuring: {rate('processed')} results/s"
        window = f"in the last {span:.0f} s"
        if not all(t.is_alive() for t in self.threads) and not self._stop.is_set():
            level, message = ERROR, "the processing thread stopped"
        elif self.intrinsics is None and delta["color"]:
            level, message = WARN, f"no camera_info on {self.p['camera_info_topic']} yet: frames are skipped"
        elif delta["pairs"] and not delta["processed"] and span >= recent_s:
            level, message = ERROR, (f"not processing: {delta['pairs']} frames paired, no result {window}"
                                     + (f" (last error: {last_error})" if last_error else ""))
        elif not delta["color"] and span >= recent_s:
            level, message = WARN, f"no images on {self.p['color_topic']} {window}"
        else:
            problems = [f"{delta['dropped']} frames dropped" if delta["dropped"] else "",
                        f"{delta['errors']} errors" if delta["errors"] else "",
                        "incompatible QoS" if delta["qos_incompatible"] else ""]
            if any(problems):
                level = WARN
                message += f"; {', '.join(p for p in problems if p)} {window}"
        if delta["jumps"]:
            # Followed without loss (loop playback is one): worth a word, not a warning.
            message += f"; stamps jumped {delta['jumps']} time(s) {window}"
        return level, message, values

    def _log_stats(self) -> None:
        if self.p["masks"] == "gt":
            self._expire_awaiting()
        level, message, values = self.report()
        shown = [f"{k} {v}" for k, v in values if _in_log_line(k, v)]
        _log(self, f"[{('OK', 'WARN', 'ERROR')[level]}] {message} | " + ", ".join(shown))

    def _publish_diagnostics(self) -> None:
        level, message, values = self.report()
        self.pub_diagnostics.publish(diagnostic_array(
            f"{self.get_name()}: apple measurement", level, message, values,
            hardware_id=self._frame_id, stamp=self.get_clock().now().to_msg()))

    def close(self) -> None:
        if getattr(self, "threads", None):
            self._stop.set()
            for thread in self.threads:
                thread.join(timeout=2.0)
            self._log_stats()


def _in_log_line(key: str, value: str) -> bool:
    """The log line leaves out the problem counters that are zero and the figures not known yet."""
    if value == "n/a" or (key == "last error" and value == "none"):
        return False
    return not (value == "0" and key.startswith(PROBLEM_KEYS))


def _timing_figures(recent: list[dict[str, float]]) -> list[tuple[str, str]]:
    """Median (and p95 of the totals) of where the time of the recent frames went, ms."""
    def values(key: str) -> np.ndarray:
        return np.array([r[key] for r in recent if key in r], dtype=float)

    def wall_clock(v: np.ndarray) -> bool:
        # Measured against the image stamp: no figure when the stamps are recorded time.
        return bool(v.size) and float(np.median(v)) < WALL_CLOCK_LIMIT_MS

    out: list[tuple[str, str]] = []
    for key, name in (("latency_ms", "latency"), ("processing_ms", "processing")):
        v = values(key)
        known = wall_clock(v) if key == "latency_ms" else bool(v.size)
        for stat, q in (("median", 50), ("p95", 95)):
            out.append((f"{name} {stat} (ms)", f"{np.percentile(v, q):.1f}" if known else "n/a"))
    for stage in STAGES:
        v = values(f"{stage}_ms")
        if stage in OPTIONAL_STAGES and not v.size:
            continue
        known = wall_clock(v) if stage == "transport" else bool(v.size)
        out.append((f"{stage.replace('_', ' ')} median (ms)", f"{np.median(v):.1f}" if known else "n/a"))
    return out


def main(argv: list[str] | None = None) -> int:
    from applefit_ros.common import run_node

    return run_node(AppleEstimator, argv if argv is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())
