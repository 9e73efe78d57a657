"""bag_player's pacing: the bag's frame rate on the wire, with rclpy on loopback."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="rclpy (the ros extra) is not installed")

from applefit.synth import write_synthetic_bag
from tests.support import ros_context, ros_env, start, stop


def test_the_player_publishes_at_the_bags_rate(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    fps, frames = 15.0, 30
    bag = tmp_path / "row.mcap"
    write_synthetic_bag(bag, frames=frames, fps=fps, speed_mps=0.1, seed=6)
    env = ros_env(11)
    arrivals: list[float] = []
    log = tmp_path / "play.log"
    with ros_context(env) as ctx:
        node = rclpy.create_node("test_player_rate", context=ctx)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(Image, "/camera/camera/color/image_raw",
                                 lambda _m: arrivals.append(time.monotonic()), qos)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        play = start("applefit_ros.bag_player", {"bag": bag, "wait_for_subscribers": 1, "wait_timeout_s": 20.0,
                                                 "start_delay_s": 0.0}, env, log)
        try:
            deadline = time.monotonic() + 60
            while len(arrivals) < frames and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.01)
        finally:
            stop(play)
            node.destroy_node()
    assert len(arrivals) == frames, log.read_text()
    gaps = np.diff(arrivals)
    # Each frame goes out when it is due: the bag's interval between frames, and its duration overall.
    assert np.median(gaps) == pytest.approx(1 / fps, rel=0.15), gaps
    assert arrivals[-1] - arrivals[0] == pytest.approx((frames - 1) / fps, rel=0.1), gaps
