"""ROS 2 nodes with real rclpy on loopback: player -> estimator -> receiver on a synthetic bag.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID
chosen here (from the pid and pytest-xdist worker), so DDS traffic stays on this machine.
"""

from __future__ import annotations

import json
import re
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy", reason="rclpy (the ros extra) is not installed")

from applefit.results import read_apples_csv
from applefit.synth import write_synthetic_bag
from tests.support import REPO_ROOT, ros_context, ros_env, start, stop

ROOT = REPO_ROOT


def wait_for_graph(env: dict[str, str], topic: str, *, publishers: int, subscribers: int,
                   timeout: float = 30.0) -> bool:
    """Wait until ``topic`` has that many publishers and subscribers (seen from a third participant)."""
    import rclpy

    with ros_context(env) as ctx:
        node = rclpy.create_node("test_graph_probe", context=ctx)
        try:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if node.count_publishers(topic) >= publishers and node.count_subscribers(topic) >= subscribers:
                    time.sleep(0.5)  # the two peers match each other about when a third sees both
                    return True
                time.sleep(0.1)
            return False
        finally:
            node.destroy_node()


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("nodes") / "row.mcap"
    info = write_synthetic_bag(path, frames=20, fps=10, speed_mps=0.25, seed=5)
    return path, info


@pytest.mark.parametrize("pipelined", [True, False], ids=["two stages", "one stage"])
def test_player_estimator_receiver_on_a_synthetic_bag(bag, tmp_path, pipelined):
    env = ros_env(0)
    csv = tmp_path / "received.csv"
    logs = {n: tmp_path / f"{n}.log" for n in ("rx", "est", "play")}
    latency_csv = tmp_path / "latency.csv"
    rx = start("applefit_ros.apple_receiver", {"csv_path": csv, "idle_exit_s": 8.0, "latency_csv": latency_csv},
               env, logs["rx"])
    est = start("applefit_ros.apple_estimator", {"masks": "gt", "qos_reliability": "reliable", "queue_size": 30,
                                          "stats_period_s": 1.0, "pipelined": pipelined}, env, logs["est"])
    try:
        assert wait_for_graph(env, "/apple_estimator/apples_json", publishers=1, subscribers=1), logs["est"].read_text()
        play = start("applefit_ros.bag_player", {"bag": bag[0], "wait_for_subscribers": 1, "wait_timeout_s": 20.0,
                                          "start_delay_s": 0.0}, env, logs["play"])
        assert play.wait(timeout=40) == 0, logs["play"].read_text()
        assert rx.wait(timeout=40) == 0, logs["rx"].read_text()
    finally:
        for p in (rx, est):
            stop(p)
    est_log = logs["est"].read_text()
    assert "Traceback" not in est_log, est_log
    table = read_apples_csv(csv)
    frames = set(table["frame"].tolist())
    # Reliable QoS and a deep queue: the estimator measures every frame (its own count, in its last stats line).
    processed = [int(m) for m in re.findall(r", processed (\d+),", est_log)]
    assert processed, est_log[-2000:]
    assert processed[-1] >= 19, est_log[-2000:]
    # The receiver gets every result from the first one on. Results published before the estimator's writer
    # has matched the receiver's reader are lost (volatile durability): a third participant can see both
    # endpoints seconds before they match each other on a loaded machine (frames 0-5 lost once in a CI clone).
    assert frames == set(range(min(frames), processed[-1])), (sorted(frames), est_log[-2000:])
    assert len(frames) >= 10, (len(frames), est_log[-2000:])
    ok = table.select((table["status"] == "ok") & (table["gt_z_m"] <= 1.0))
    assert len(ok) >= 40
    assert 2000 * np.abs(ok["radius_m"] - ok["gt_radius_m"]).max() <= 5.0
    center_err = np.sqrt((ok["X_m"] - ok["gt_x_m"]) ** 2 + (ok["Y_m"] - ok["gt_y_m"]) ** 2
                         + (ok["Z_m"] - ok["gt_z_m"]) ** 2)
    assert 1000 * center_err.max() <= 10.0
    by_truth: defaultdict[int, set[int]] = defaultdict(set)
    by_id: defaultdict[int, set[int]] = defaultdict(set)
    for i, g in zip(table["ID"].tolist(), table["gt_id"].astype(int).tolist(), strict=True):
        by_truth[g].add(i)
        by_id[i].add(g)
    assert all(len(v) == 1 for v in by_truth.values())
    assert all(len(v) == 1 for v in by_id.values())
    assert "unique apples" in est_log
    # The latency log says where each frame's time went, stage by stage, and the stages add up.
    timing = np.atleast_1d(np.genfromtxt(latency_csv, delimiter=",", names=True))
    assert timing.size == len(frames)
    for stage in ("transport", "sync", "queue", "decode", "detection", "geometry", "tracking", "publishing"):
        assert np.all(np.isfinite(timing[f"{stage}_ms"])), stage
        assert np.all(timing[f"{stage}_ms"] >= 0), stage
    parts = timing["decode_ms"] + timing["detection_ms"] + timing["geometry_ms"] + timing["tracking_ms"]
    assert np.allclose(parts, timing["processing_ms"], atol=0.3)
    assert np.all(timing["geometry_ms"] > 0)
    # Two stages: the wait of each detected frame for the measuring one is its own figure.
    if pipelined:
        assert np.all(timing["handoff_ms"] >= 0)
    else:
        assert not np.any(np.isfinite(timing["handoff_ms"]))


def test_incompatible_qos_is_reported_and_bad_messages_do_not_kill_the_node(bag, tmp_path):
    from applefit.bag.reader import BagTopics

    env = ros_env(1)
    received: list[str] = []
    outputs: dict[str, list[Any]] = {"markers": [], "poses": [], "debug": []}
    log = tmp_path / "est.log"
    est = start("applefit_ros.apple_estimator", {"masks": "gt", "qos_reliability": "reliable", "stats_period_s": 1.0,
                                          "queue_size": 30}, env, log)
    try:
        with ros_context(env) as ctx:
            _publish_garbage_then_the_bag(ctx, bag[0], BagTopics(), received, log, outputs)
    finally:
        code = stop(est)
    text = log.read_text()
    assert "incompatible QoS" in text, text
    assert "RELIABILITY" in text, text
    assert "unsupported color encoding 'yuv422'" in text, text
    assert "truncated color data (image data too short" in text, text
    assert "Traceback" not in text, text
    assert code == 0, text
    assert len(received) >= 15, text  # the node kept measuring after the garbage
    _check_outputs(received, outputs)


def _check_outputs(received: list[str], outputs: dict[str, list[Any]]) -> None:
    """Markers, poses and the debug image agree with the JSON results of the same frame."""
    from visualization_msgs.msg import Marker

    docs = {d["stamp_ns"]: d for d in map(json.loads, received)}
    checked = 0
    for ma in outputs["markers"]:
        assert ma.markers[0].action == Marker.DELETEALL
        stamp = ma.markers[0].header.stamp.sec * 10**9 + ma.markers[0].header.stamp.nanosec
        doc = docs.get(stamp)
        if doc is None:
            continue
        spheres = {m.id: m for m in ma.markers if m.ns == "apples"}
        texts = {m.id for m in ma.markers if m.ns == "ids" and m.type == Marker.TEXT_VIEW_FACING}
        arrows = [m for m in ma.markers if m.ns == "axes"]
        for a in doc["apples"]:
            if a["radius_m"] is None or a["X_m"] is None:
                continue
            sph = spheres[a["ID"]]
            assert sph.type == Marker.SPHERE
            assert abs(sph.scale.x - 2 * a["radius_m"]) < 1e-9
            assert abs(sph.pose.position.z - a["Z_m"]) < 1e-9
            assert sph.lifetime.nanosec + sph.lifetime.sec > 0
            assert a["ID"] in texts
            checked += 1
        for arrow in arrows:
            assert len(arrow.points) == 2
            assert arrow.color.a == 1.0
    assert checked >= 20
    poses = {p.header.stamp.sec * 10**9 + p.header.stamp.nanosec: p for p in outputs["poses"]}
    matched = 0
    for stamp, doc in docs.items():
        p = poses.get(stamp)
        if p is None:
            continue
        assert len(p.poses) == len(doc["apples"])
        for pose, a in zip(p.poses, doc["apples"], strict=True):
            if a["axis_x"] is None:
                continue
            # The pose's z axis is the apple axis: R(q) e_z == axis.
            x, y, z, w = pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w
            ez = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
            assert np.allclose(ez, [a["axis_x"], a["axis_y"], a["axis_z"]], atol=1e-6)
            matched += 1
    assert matched >= 10, (matched, len(poses), len(docs))
    assert outputs["debug"]
    assert outputs["debug"][0].encoding == "rgb8"
    assert (outputs["debug"][0].width, outputs["debug"][0].height) == (640, 480)


def _publish_garbage_then_the_bag(ctx, bag_path: Path, topics, received: list[str], log: Path,
                                  outputs: dict[str, list[Any]]) -> None:
    import rclpy
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import Header, String
    from visualization_msgs.msg import MarkerArray

    from applefit.bag import iter_messages
    from applefit_ros.common import to_ros

    node = rclpy.create_node("test_publisher", context=ctx)
    try:
        best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        # A best-effort publisher clashes with the node's reliable subscriber: it must say so.
        clash = node.create_publisher(Image, topics.color, best_effort)
        color = node.create_publisher(Image, topics.color, reliable)
        depth = node.create_publisher(Image, topics.depth, reliable)
        info = node.create_publisher(CameraInfo, topics.camera_info, reliable)
        latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        truth = node.create_publisher(String, topics.ground_truth, latched)
        subs = [node.create_subscription(String, "/apple_estimator/apples_json", lambda m: received.append(m.data),
                                         reliable),
                node.create_subscription(MarkerArray, "/apple_estimator/markers", outputs["markers"].append, reliable),
                node.create_subscription(PoseArray, "/apple_estimator/poses", outputs["poses"].append, reliable),
                node.create_subscription(Image, "/apple_estimator/debug_image", outputs["debug"].append, reliable)]
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        # Every output matched to its reader before the first frame (volatile durability: what the node
        # publishes before a reader has matched is lost, and on a loaded machine endpoints match seconds apart).
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                color.get_subscription_count() and truth.get_subscription_count()
                and all(sub.get_publisher_count() for sub in subs)):
            ex.spin_once(timeout_sec=0.1)
        assert color.get_subscription_count() >= 1, log.read_text()
        assert all(sub.get_publisher_count() for sub in subs), log.read_text()
        ex.spin_once(timeout_sec=0.5)
        msgs = [to_ros(m) for _, _, _, m in iter_messages(bag_path)]
        first = next(m for m in msgs if isinstance(m, Image) and m.encoding == "rgb8")
        # Garbage first: an all-zero camera_info, an image with too little data, an unknown encoding.
        info.publish(CameraInfo(width=640, height=480))
        info.publish(next(m for m in msgs if isinstance(m, CameraInfo)))
        for _ in range(5):
            ex.spin_once(timeout_sec=0.05)
        depth0 = next(m for m in msgs if isinstance(m, Image) and m.encoding == "16UC1")
        t0 = first.header.stamp.sec * 10**9 + first.header.stamp.nanosec
        for k, (enc, step, size) in enumerate((("rgb8", 1920, 100), ("yuv422", 1280, 1280 * 480))):
            # Stamped before the bag's first frame, so the pairing takes them in order.
            header = Header(frame_id="cam", stamp=Time(sec=(t0 - (2 - k) * 10**8) // 10**9,
                                                       nanosec=(t0 - (2 - k) * 10**8) % 10**9))
            doc = json.loads(next(m for m in msgs if isinstance(m, String)).data)
            doc["stamp_ns"] = header.stamp.sec * 10**9 + header.stamp.nanosec
            truth.publish(String(data=json.dumps(doc)))  # ground truth for it, so masks:=gt decodes it
            color.publish(Image(header=header, height=480, width=640, encoding=enc, step=step, data=b"\0" * size))
            depth.publish(Image(header=header, height=depth0.height, width=depth0.width, encoding="16UC1",
                                step=depth0.step, data=depth0.data))
            ex.spin_once(timeout_sec=0.1)
        for m in msgs:
            if isinstance(m, String):
                truth.publish(m)
            elif isinstance(m, CameraInfo):
                info.publish(m)
            else:
                (color if m.encoding == "rgb8" else depth).publish(m)
            ex.spin_once(timeout_sec=0.02)
        deadline = time.monotonic() + 20
        while len(received) < 15 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        # The markers and poses of the frames received so far follow their JSON result.
        deadline = time.monotonic() + 10
        while min(len(outputs["markers"]), len(outputs["poses"])) < len(received) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        node.destroy_publisher(clash)
    finally:
        node.destroy_node()


def test_parameter_file_matches_the_declared_defaults():
    from applefit_ros import apple_estimator, apple_receiver, bag_player

    # Keyed "/**/<node>" so the file applies whatever namespace the nodes run in (launch namespace:=).
    package = yaml.safe_load((ROOT / "ros" / "applefit_ros" / "config" / "ros.yaml").read_text())
    assert (ROOT / "config" / "ros.yaml").resolve() == (ROOT / "ros" / "applefit_ros" / "config" / "ros.yaml").resolve()
    for name, module in (("bag_player", bag_player), ("apple_estimator", apple_estimator),
                         ("apple_receiver", apple_receiver)):
        assert package[f"/**/{name}"]["ros__parameters"] == module.DEFAULTS, name


# -- a test camera on loopback (tests/ros/test_time_jumps.py, tests/ros/test_diagnostics.py) -------------------

ESTIMATOR = "apple_estimator"


class TestCamera:
    """A node of the test that publishes camera topics like a driver and collects what apple_estimator publishes.

    Frames are taken from a synthetic bag (``frame(i)``: its color, depth and ground truth) and restamped
    on a timeline the test chooses, so a test can forge stray stamps and faulty images between valid frames.
    """

    __test__ = False  # a helper, not a test class

    def __init__(self, ctx: Any, bag_path: Path) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image
        from std_msgs.msg import String

        from applefit.bag import BagTopics, iter_messages
        from applefit_ros.common import to_ros

        topics = BagTopics()
        self.node = rclpy.create_node("test_camera", context=ctx)
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.color = self.node.create_publisher(Image, topics.color, reliable)
        self.depth = self.node.create_publisher(Image, topics.depth, reliable)
        self.info = self.node.create_publisher(CameraInfo, topics.camera_info, reliable)
        self.truth = self.node.create_publisher(String, topics.ground_truth, latched)
        self.results: list[dict[str, Any]] = []
        self.statuses: list[Any] = []  # apple_estimator's DiagnosticStatus, in arrival order
        self.node.create_subscription(String, f"/{ESTIMATOR}/apples_json",
                                      lambda m: self.results.append(json.loads(m.data)), reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        by_topic: defaultdict[str, list[Any]] = defaultdict(list)
        for topic, _, _, msg in iter_messages(bag_path):
            by_topic[topic].append(to_ros(msg))
        self.colors, self.depths = by_topic[topics.color], by_topic[topics.depth]
        self.infos, self.truths = by_topic[topics.camera_info], by_topic[topics.ground_truth]
        self.t0 = stamp_ns(self.colors[0])

    def _on_diagnostics(self, msg: Any) -> None:
        self.statuses += [s for s in msg.status if s.name.startswith(ESTIMATOR)]

    def close(self) -> None:
        self.node.destroy_node()

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_until(self, condition: Any, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return bool(condition())

    def wait_for_estimator(self, log: Path, timeout: float = 30.0) -> None:
        ok = self.wait_until(lambda: (self.color.get_subscription_count() and self.truth.get_subscription_count()
                                      and self.node.count_publishers(f"/{ESTIMATOR}/apples_json")), timeout)
        assert ok, log.read_text()
        self.spin(0.5)  # the peers match each other about when a third sees both

    def frame(self, i: int, stamp: int, *, color: dict[str, Any] | None = None,
              depth: dict[str, Any] | None = None) -> tuple[Any, Any, str]:
        """Bag frame ``i % n`` stamped ``stamp`` (its depth keeps its offset): color, depth, ground truth;
        ``color`` and ``depth`` replace fields of those images (a forged fault)."""
        from builtin_interfaces.msg import Time
        from sensor_msgs.msg import Image
        from std_msgs.msg import Header

        i %= len(self.colors)

        def restamped(m: Any, t: int, **fields: Any) -> Any:
            out = Image(header=Header(frame_id=m.header.frame_id, stamp=Time(sec=t // 10**9, nanosec=t % 10**9)))
            for name in ("height", "width", "encoding", "is_bigendian", "step", "data"):
                setattr(out, name, fields.get(name, getattr(m, name)))
            return out

        c, d = self.colors[i], self.depths[i]
        doc = json.loads(self.truths[i].data)
        doc["stamp_ns"] = stamp
        return (restamped(c, stamp, **(color or {})), restamped(d, stamp + stamp_ns(d) - stamp_ns(c), **(depth or {})),
                json.dumps(doc))

    def publish(self, frame: tuple[Any, Any, str], *, info: bool = True, spin_s: float = 0.1) -> None:
        """Ground truth, camera_info, color and depth of one frame, as a driver and the synthetic bag give them."""
        from std_msgs.msg import String

        color, depth_msg, truth = frame
        self.truth.publish(String(data=truth))
        if info:
            self.infos[0].header.stamp = color.header.stamp
            self.info.publish(self.infos[0])
        self.color.publish(color)
        self.depth.publish(depth_msg)
        self.spin(spin_s)

    def answered(self) -> set[int]:
        return {int(d["stamp_ns"]) for d in self.results}


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def status_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}
