"""One chain: the demo's (``applefit run``'s) measure-and-track step and the live node give identical apples.

The node runs for real (rclpy on loopback, its own domain), fed by the bag player; its
``~/apples_json`` documents carry every float exactly (JSON keeps ``repr`` digits), so the
comparison is exact, not approximate.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from applefit.bag import BagReader
from applefit.pipeline import Pipeline
from applefit.synth import write_synthetic_bag
from tests.support import BUNDLED_MODELS, ros_context, ros_env, start, stop

pytest.importorskip("rclpy", reason="rclpy (the ros extra) is not installed")
pytestmark = pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")

FRAMES = 6
#: Fields of each apple that must agree exactly (thesis columns, every method, axis, status).
FIELDS = ("X_m", "Y_m", "Z_m", "Radius_cm", "Theta_rad", "radius_m", "radius_sigma_m", "method", "circle_radius_m",
          "circle_pc_radius_m", "caliper_radius_m", "sphere_radius_m", "axis_x", "axis_y", "axis_z", "axis_status",
          "status", "score", "n_points")


def _json_value(x: Any) -> Any:
    """As the node's JSON carries it: NaN as None, numpy scalars as Python numbers, enums as strings."""
    if isinstance(x, (float, np.floating)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    return str(x)


def _demo_path(bag: Path) -> dict[int, list[dict[str, Any]]]:
    """Per color stamp, the apples as the demo measures them: ``FrameProcessor`` (measure, then track) per frame."""
    from applefit.pipeline import FrameProcessor
    from applefit.track import AppleTracker

    processor = FrameProcessor(Pipeline.from_config(), AppleTracker())
    out = {}
    for frame in BagReader(bag).frames():
        rows = processor(frame).rows()
        out[frame.stamp_ns] = [{k: _json_value(r[k]) for k in FIELDS} for r in rows]
    return out


def test_a_single_frame_call_measures_the_strong_detections_as_the_tracked_chain(tmp_path: Path) -> None:
    from applefit.pipeline import FrameResult

    bag = tmp_path / "row.mcap"
    write_synthetic_bag(bag, frames=FRAMES, fps=5, speed_mps=0.2, renderer="treerow", seed=31)
    pipeline = Pipeline.from_config()
    tracked = _demo_path(bag)
    for frame in BagReader(bag).frames():
        m = pipeline.process(frame.rgb, frame.depth, frame.intrinsics, depth_scale=frame.depth_scale)
        single = [{k: _json_value(r[k]) for k in FIELDS}
                  for r in FrameResult(0, frame.stamp_ns, frame.frame_id, m, ids=[0] * len(m.apples)).rows()]
        # The tracked chain also reports weaker detections that extend a track (applefit.track);
        # the others are the single-frame call's, measured alike.
        strong = [a for a in tracked[frame.stamp_ns] if a["score"] >= pipeline.score_threshold]
        assert sorted(map(repr, strong)) == sorted(map(repr, single))


def _node_path(bag: Path, tmp_path: Path) -> dict[int, list[dict[str, Any]]]:
    """Per color stamp, the apples the apple_estimator node publishes for the bag played to it."""
    import rclpy
    from std_msgs.msg import String

    env = ros_env(9)
    received: dict[int, list[dict[str, Any]]] = {}
    est = start("applefit_ros.apple_estimator", {"masks": "model", "queue_size": 30}, env, tmp_path / "est.log")
    try:
        with ros_context(env) as ctx:
            node = rclpy.create_node("test_one_chain", context=ctx)

            def on_json(msg: String) -> None:
                doc = json.loads(msg.data)
                received[int(doc["stamp_ns"])] = [{k: a[k] for k in FIELDS} for a in doc["apples"]]

            sub = node.create_subscription(String, "/apple_estimator/apples_json", on_json, 100)
            executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            deadline = time.monotonic() + 60
            # Matched to this reader (not only seen in the graph): a result sent before would be lost.
            while sub.get_publisher_count() < 1 and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
            # Half speed and a deep queue: the node measures every frame instead of dropping the oldest.
            play = start("applefit_ros.bag_player", {"bag": bag, "rate": 0.5, "wait_for_subscribers": 1,
                                              "wait_timeout_s": 30.0}, env, tmp_path / "play.log")
            while len(received) < FRAMES and time.monotonic() < deadline + 60:
                executor.spin_once(timeout_sec=0.1)
            stop(play, timeout=30)
            node.destroy_node()
    finally:
        stop(est)
    log = (tmp_path / "est.log").read_text()
    assert len(received) == FRAMES, f"{len(received)} of {FRAMES} frames answered:\n{log[-3000:]}"
    return received


def test_demo_and_node_measure_the_same_apples(tmp_path: Path) -> None:
    bag = tmp_path / "row.mcap"
    write_synthetic_bag(bag, frames=FRAMES, fps=5, speed_mps=0.2, renderer="treerow", seed=31)
    demo = _demo_path(bag)
    node = _node_path(bag, tmp_path)
    assert sorted(demo) == sorted(node)
    assert sum(len(v) for v in demo.values()) >= 2 * FRAMES  # real detections, not empty frames
    for stamp, apples in demo.items():
        assert node[stamp] == apples, f"frame at {stamp}: node and demo differ"
