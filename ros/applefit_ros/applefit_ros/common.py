"""Helpers shared by the applefit nodes: parameters, QoS, message conversion, diagnostics."""

from __future__ import annotations

import array
import importlib
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}

#: Where the time of a frame goes, in the order it is spent (keys of ``timing_ms``, without "_ms").
STAGES = ("transport", "sync", "gt_wait", "queue", "decode", "detection", "handoff", "geometry", "tracking",
          "publishing", "debug_image")
#: Stages only some setups have (masks:=gt; the estimator's two stages, the wait between them; a debug
#: image subscriber): no figure when absent.
OPTIONAL_STAGES = ("gt_wait", "handoff", "debug_image")


def declare(node: Node, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """Declare every parameter with its default and return the values in effect.

    Overrides for names that are not declared (a typo in a YAML file or on the
    command line) are reported in the log instead of being silently ignored.
    """
    values = {}
    for name, default in defaults.items():
        values[name] = node.declare_parameter(name, default).value
    unknown = sorted(set(getattr(node, "_parameter_overrides", {})) - set(defaults) - {"use_sim_time"})
    if unknown:
        node.get_logger().warning(f"unknown parameter(s) ignored: {unknown}; known: {sorted(defaults)}")
    return values


def qos(reliability: str, depth: int, *, node: Node | None = None, latched: bool = False) -> QoSProfile:
    """Keep-last QoS of the given reliability ("reliable" or "best_effort"); volatile unless ``latched``
    (transient-local: a subscriber that joins late still gets the last ``depth`` messages)."""
    key = str(reliability).lower().replace("-", "_")
    if key not in RELIABILITY:
        if node is not None:
            node.get_logger().error(f"qos_reliability {reliability!r} unknown (reliable | best_effort); using reliable")
        key = "reliable"
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(depth)),
                      reliability=RELIABILITY[key],
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def incompatible_qos_logger(node: Node, what: str, counter: Callable[[], None] | None = None) -> Callable[[Any], None]:
    """An incompatible-QoS event callback that says which policy clashed (instead of silence)."""
    def callback(event: Any) -> None:
        if counter is not None:
            counter()
        policy = getattr(event, "last_policy_kind", "?")
        name = getattr(policy, "name", str(policy))
        node.get_logger().error(
            f"{what}: incompatible QoS with a peer (policy {name}, {event.total_count} total). A reliable "
            "subscriber cannot receive from a best-effort publisher: set qos_reliability:=best_effort")
    return callback


def log_info(node: Node, text: str) -> None:
    """Log at info level, or print to stderr once the context is shut down (Ctrl-C)."""
    import rclpy

    if rclpy.ok():
        node.get_logger().info(text)
    else:
        print(f"[INFO] [{node.get_name()}]: {text}", file=sys.stderr, flush=True)


def ros_class(msgtype: str) -> type:
    """rclpy message class of "pkg/msg/Name"."""
    pkg, _, name = msgtype.split("/")
    cls: type = getattr(importlib.import_module(f"{pkg}.msg"), name)
    return cls


def to_ros(msg: Any) -> Any:
    """Convert a rosbags message (dataclass) to the rclpy message of the same type."""
    out = ros_class(msg.__msgtype__)()
    for name in msg.__dataclass_fields__:
        if name.startswith("__"):
            continue
        value = getattr(msg, name)
        current = getattr(out, name)
        if hasattr(value, "__msgtype__"):
            value = to_ros(value)
        elif isinstance(value, np.ndarray):
            if isinstance(current, array.array):
                value = array.array(current.typecode, np.ascontiguousarray(value).astype(current.typecode).tobytes())
            elif isinstance(current, np.ndarray):
                value = np.asarray(value, dtype=current.dtype)
            else:
                value = value.tolist()
        elif isinstance(value, list) and value and hasattr(value[0], "__msgtype__"):
            value = [to_ros(v) for v in value]
        setattr(out, name, value)
    return out


def stamp_to_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def image_from_rgb(rgb: np.ndarray, header: Any) -> Any:
    from sensor_msgs.msg import Image

    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    msg = Image()
    msg.header = header
    msg.height, msg.width = int(rgb.shape[0]), int(rgb.shape[1])
    msg.encoding = "rgb8"
    msg.is_bigendian = 0
    msg.step = int(rgb.shape[1] * 3)
    msg.data = array.array("B", rgb.tobytes())
    return msg


def run_node(factory: Callable[[], Node], argv: list[str] | None = None, *, multithreaded: bool = False) -> int:
    """rclpy.init, spin until Ctrl-C or the node asks to stop, clean shutdown."""
    import faulthandler
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack
    rclpy.init(args=argv)
    node = None
    try:
        node = factory()
        executor = MultiThreadedExecutor(num_threads=2) if multithreaded else SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, "done", False):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return int(getattr(node, "exit_code", 0) or 0) if node is not None else 1


#: diagnostic_msgs/DiagnosticStatus levels (the message stores them as one byte).
OK, WARN, ERROR = 0, 1, 2


def diagnostic_array(name: str, level: int, message: str, values: Sequence[tuple[str, str]], *,
                     hardware_id: str = "", stamp: Any = None) -> Any:
    """diagnostic_msgs/DiagnosticArray with one status: ``level`` OK/WARN/ERROR, a summary and key/value figures."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(level=bytes([int(level)]), name=name, message=message, hardware_id=hardware_id,
                              values=[KeyValue(key=str(k), value=str(v)) for k, v in values])
    out = DiagnosticArray(status=[status])
    if stamp is not None:
        out.header.stamp = stamp
    return out
