"""bag_player: publish a bag's camera topics at the recorded rate (the thesis mcap_publisher_node).

    python -m applefit_ros.bag_player --ros-args -p bag:=run.mcap -p rate:=1.0 -p loop:=false

Reads the bag with rosbags (no rosbag2 install needed) and publishes color, depth,
camera_info and, when present, the synthetic ground truth, keeping the recorded
spacing scaled by ``rate``. ``restamp:=true`` shifts every stamp so the first
message is "now" (to measure live latency downstream).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator
from typing import Any

from rclpy.node import Node

from applefit.bag.reader import BagTopics, iter_messages
from applefit.errors import AppleFitError
from applefit_ros.common import declare, incompatible_qos_logger, qos, ros_class, to_ros

_T = BagTopics()
DEFAULTS: dict[str, Any] = {
    "bag": "",
    "rate": 1.0,                      # playback speed factor (2.0 = twice as fast)
    "loop": False,
    "restamp": False,                 # shift stamps so the first message is now
    "color_topic": _T.color,
    "depth_topic": _T.depth,
    "camera_info_topic": _T.camera_info,
    "ground_truth_topic": _T.ground_truth,
    "publish_ground_truth": True,
    "qos_reliability": "reliable",
    "qos_depth": 10,
    "wait_for_subscribers": 0,        # wait until the color topic has this many subscribers
    "wait_timeout_s": 10.0,
    "start_delay_s": 0.0,
    "exit_when_done": True,
    "linger_s": 2.0,                  # stay this long after the last message so reliable resends complete
}


class BagPlayer(Node):
    def __init__(self) -> None:
        super().__init__("bag_player")
        self.p = declare(self, DEFAULTS)
        self.done = False
        self.exit_code = 0
        self.published = 0
        self.frames = 0
        self._frames_t0: float | None = None
        self._last_report = time.monotonic()
        if not self.p["bag"]:
            self.get_logger().error("parameter 'bag' is empty: pass -p bag:=PATH")
            self.done, self.exit_code = True, 2
            return
        topics = [self.p["color_topic"], self.p["depth_topic"], self.p["camera_info_topic"]]
        if self.p["publish_ground_truth"]:
            topics.append(self.p["ground_truth_topic"])
        self.topics = set(topics)
        self.q = qos(self.p["qos_reliability"], self.p["qos_depth"], node=self)
        self.pubs: dict[str, Any] = {}
        self.loops = 0
        self._messages = self._iterate()
        self._t0_wall: float | None = None
        self._t0_bag: int | None = None
        self._offset_ns = 0
        self._last_t = -(2**63)
        self._waiting_since = time.monotonic()
        self._matched_at: float | None = None
        self._next: tuple[str, str, int, Any] | None = None
        # Polls every 10 ms while waiting for subscribers; then wakes when each message is due (_wake_in).
        self.timer = self.create_timer(0.01, self._tick)

    def _iterate(self) -> Iterator[tuple[str, str, int, Any]]:
        """(topic, msgtype, log_time_ns, message) of the bag, over and over with loop:=true."""
        while True:
            n = 0
            for item in iter_messages(self.p["bag"], self.topics):
                n += 1
                yield item
            self.loops += 1
            if n == 0:
                self.get_logger().error(f"bag {self.p['bag']} has none of the topics {sorted(self.topics)}")
                return
            if not self.p["loop"]:
                return
            # Subscribers see the stamps start over (unless restamped): say when, so their reaction is explained.
            self.get_logger().info(f"pass {self.loops} done ({n} messages): playing the bag again, "
                                   + ("stamps shifted to now (restamp:=true)" if self.p["restamp"]
                                      else "stamps start over (restamp:=false)"))

    def _publisher(self, topic: str, msgtype: str) -> Any:
        pub = self.pubs.get(topic)
        if pub is None:
            from rclpy.event_handler import PublisherEventCallbacks

            cb = PublisherEventCallbacks(incompatible_qos=incompatible_qos_logger(self, f"publisher {topic}"))
            # Ground truth is small and needed for every frame: latched, so a late subscriber still gets it.
            profile = qos("reliable", 100, latched=True) if topic == self.p["ground_truth_topic"] else self.q
            pub = self.pubs[topic] = self.create_publisher(ros_class(msgtype), topic, profile, event_callbacks=cb)
        return pub

    def _tick(self) -> None:
        if self.done:
            return
        if self._t0_wall is None:
            # Create publishers early so subscribers can discover them while we wait.
            for topic, msgtype in ((self.p["color_topic"], "sensor_msgs/msg/Image"),
                                   (self.p["depth_topic"], "sensor_msgs/msg/Image"),
                                   (self.p["camera_info_topic"], "sensor_msgs/msg/CameraInfo")):
                self._publisher(topic, msgtype)
            if self.p["publish_ground_truth"]:
                self._publisher(self.p["ground_truth_topic"], "std_msgs/msg/String")
            now = time.monotonic()
            waited = now - self._waiting_since
            need = int(self.p["wait_for_subscribers"])
            camera = [self.pubs[self.p[k]] for k in ("color_topic", "depth_topic", "camera_info_topic")]
            if need and self._matched_at is None:
                if min(pub.get_subscription_count() for pub in camera) < need:
                    if waited < float(self.p["wait_timeout_s"]):
                        return
                    self.get_logger().warning(f"no subscriber after {waited:.1f} s: publishing anyway")
                self._matched_at = now
            # A publisher can see a subscriber shortly before that subscriber has matched it: settle.
            if need and now - (self._matched_at or now) < 1.0:
                return
            if waited < float(self.p["start_delay_s"]):
                return
            self._t0_wall = time.monotonic()
        rate = max(float(self.p["rate"]), 1e-6)
        try:
            while True:
                if self._next is None:
                    self._next = next(self._messages, None)
                    if self._next is None:
                        self.get_logger().info(f"bag done: {self.published} messages published")
                        self.timer.cancel()
                        if self.p["exit_when_done"]:
                            # Exiting at once would drop samples a busy reliable reader has not acked yet.
                            self._linger = self.create_timer(max(0.01, float(self.p["linger_s"])), self._finish)
                        return
                topic, msgtype, t, msg = self._next
                if self._t0_bag is None or t < self._last_t:
                    # First message, or the bag started over (loop): restart the clock.
                    self._t0_bag = t
                    self._t0_wall = time.monotonic()
                    if self.p["restamp"]:
                        self._offset_ns = time.time_ns() - t
                due_s = (t - self._t0_bag) * 1e-9 / rate - (time.monotonic() - self._t0_wall)
                if due_s > 0:
                    self._wake_in(due_s)
                    return
                self._publish(topic, msgtype, msg)
                self._last_t = t
                self._next = None
        except AppleFitError as exc:
            self.get_logger().error(str(exc))
            self.done, self.exit_code = True, 1

    def _wake_in(self, seconds: float) -> None:
        """Next tick when the next message is due (polling at a fixed high rate would keep a core busy)."""
        period_ns = int(min(max(seconds, 0.0005), 0.05) * 1e9)
        if period_ns != self.timer.timer_period_ns:
            self.timer.timer_period_ns = period_ns
        self.timer.reset()

    def _finish(self) -> None:
        self.done = True

    def _publish(self, topic: str, msgtype: str, msg: Any) -> None:
        try:
            out = to_ros(msg)
            if self._offset_ns and hasattr(out, "header"):
                from applefit_ros.common import ns_to_stamp, stamp_to_ns

                out.header.stamp = ns_to_stamp(stamp_to_ns(out.header.stamp) + self._offset_ns)
            if self._offset_ns and topic == self.p["ground_truth_topic"]:
                doc = json.loads(out.data)
                doc["stamp_ns"] = int(doc["stamp_ns"]) + self._offset_ns
                out.data = json.dumps(doc, separators=(",", ":"))
            self._publisher(topic, msgtype).publish(out)
            self.published += 1
            if topic == self.p["color_topic"]:
                self.frames += 1
                now = time.monotonic()
                if self._frames_t0 is None:
                    self._frames_t0 = now
                elif now - self._last_report >= 5.0:
                    self._last_report = now
                    self.get_logger().info(f"published {self.frames} frames, "
                                           f"{(self.frames - 1) / (now - self._frames_t0):.1f} frames/s")
        except Exception as exc:  # noqa: BLE001 - one message that does not convert must not stop the playback
            self.get_logger().warning(f"{topic}: message not published ({type(exc).__name__}: {exc})")


def main(argv: list[str] | None = None) -> int:
    from applefit_ros.common import run_node

    return run_node(BagPlayer, argv if argv is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())
