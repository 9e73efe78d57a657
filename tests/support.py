"""Paths, availability checks and ROS process helpers shared by the tests (fixtures are in conftest.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from applefit.detect import BUNDLED_KEYPOINTS, BUNDLED_POSE, BUNDLED_SEG, BUNDLED_VERIFY

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
FIXTURES = TESTS_DIR / "fixtures"
#: rosbag2's own test bags (Apache-2.0), shipped with the tests: see fixtures/rosbag2/README.md.
ROSBAG2_FIXTURES = FIXTURES / "rosbag2"
#: Real data next to the repository (../shared/data) that is too large to ship (AKFruitData); a clone
#: without it skips the tests that need it.
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"

BUNDLED_MODELS = all(p.is_file() for p in (BUNDLED_SEG, BUNDLED_POSE, BUNDLED_KEYPOINTS, BUNDLED_VERIFY))


# -- ROS 2 processes on loopback ------------------------------------------------------------------
# Every ROS 2 process a test starts runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain
# chosen here (from the pid and the pytest-xdist worker), so DDS traffic stays on this machine.

_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "gw0").lstrip("gw") or "0"
DOMAIN_BASE = 1 + (os.getpid() * 7 + int(_WORKER) * 13) % 90  # 1..90; tests add an offset 0..9


def ros_env(offset: int) -> dict[str, str]:
    """The environment of a ROS process of this test run: loopback only, domain DOMAIN_BASE + offset."""
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(DOMAIN_BASE + offset),
               PYTHONPATH=str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0")
    return env


def start(module: str, params: dict[str, Any], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    """Start node ``module`` (``python -m``) with config/ros.yaml and ``params``; output to ``log``."""
    args = [sys.executable, "-m", module, "--ros-args", "--params-file", str(REPO_ROOT / "config" / "ros.yaml")]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    with log.open("w") as out:  # the child keeps its own descriptor
        return subprocess.Popen(args, cwd=REPO_ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen[bytes], timeout: float = 10.0) -> int:
    """Ctrl-C the process (a node's clean shutdown), kill it if it does not exit in time; its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def stop_cleanly(proc: subprocess.Popen[bytes], log: Path) -> str:
    """Stop a node (:func:`stop`) and return its log, asserting it exited 0 without a traceback."""
    code = stop(proc)
    text = log.read_text()
    assert code == 0, text
    assert "Traceback" not in text, text
    return text


@contextmanager
def ros_context(env: dict[str, str]) -> Iterator[Any]:
    """An rclpy context in this process on the domain of ``env`` (loopback only)."""
    import rclpy

    keys = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")
    old = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: env[k] for k in keys})
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.shutdown(context=ctx)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
