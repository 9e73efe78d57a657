"""What a wheel carries: the default parameters (one source, the repository copy equal to it),
the models, the message definitions (kept once, in the ROS interface package), the type marker."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from applefit.config import DEFAULT_CONFIG, load_section, read_yaml
from applefit.detect import DetectConfig
from applefit.geometry import GeometryConfig
from applefit.track import TrackerConfig
from tests.support import REPO_ROOT

SECTIONS = {"geometry": GeometryConfig, "detect": DetectConfig, "tracker": TrackerConfig}


def test_the_default_parameters_ship_inside_the_package() -> None:
    assert DEFAULT_CONFIG.is_relative_to(REPO_ROOT / "applefit")
    assert DEFAULT_CONFIG.is_file()


def test_the_repository_copy_of_the_defaults_is_the_shipped_file() -> None:
    assert (REPO_ROOT / "config" / "applefit.yaml").read_bytes() == DEFAULT_CONFIG.read_bytes()


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_the_shipped_defaults_equal_the_dataclass_defaults(section: str) -> None:
    cls = SECTIONS[section]
    assert set(read_yaml(DEFAULT_CONFIG)) == set(SECTIONS)
    assert load_section(cls, section, DEFAULT_CONFIG) == cls()
    assert load_section(cls, section) == cls()  # path=None reads the shipped file


def _tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO_ROOT,
                         capture_output=True, text=True, check=True)
    return [f for f in out.stdout.splitlines() if (REPO_ROOT / f).exists() or (REPO_ROOT / f).is_symlink()]


def test_message_definitions_exist_once() -> None:
    if not (REPO_ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    msgs = [f for f in _tracked_files() if f.endswith(".msg")]
    assert msgs
    assert all(f.startswith("ros/applefit_msgs/msg/") for f in msgs), msgs
    link = REPO_ROOT / "applefit" / "msg"
    assert link.is_symlink()
    assert link.resolve() == (REPO_ROOT / "ros" / "applefit_msgs" / "msg").resolve()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A wheel built by ``pip wheel`` from a copy of the checkout (what a clone holds)."""
    if not (REPO_ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    src = tmp_path_factory.mktemp("src")
    for rel in _tracked_files():
        target = src / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        path = REPO_ROOT / rel
        if path.is_symlink():
            target.symlink_to(os.readlink(path))
        elif path.is_file():
            shutil.copy2(path, target)
    dist = tmp_path_factory.mktemp("dist")
    result = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist),
                             str(src)], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        pytest.fail(f"pip wheel failed:\n{result.stdout}\n{result.stderr}")
    (built,) = dist.glob("applefit-*.whl")
    return built


def test_the_wheel_carries_parameters_models_messages_and_types(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        assert z.read("applefit/data/applefit.yaml") == DEFAULT_CONFIG.read_bytes()
        for name in ("AppleData", "Apple", "AppleArray"):
            source = REPO_ROOT / "ros" / "applefit_msgs" / "msg" / f"{name}.msg"
            assert z.read(f"applefit/msg/{name}.msg") == source.read_bytes()
    assert {"applefit/models/apple_seg.onnx", "applefit/models/apple_pose.onnx", "applefit/models/apple_keypoints.onnx",
            "applefit/models/apple_verify.onnx", "applefit/py.typed"} <= names
    assert not any(n.startswith("tests/") for n in names)


def test_the_installed_wheel_finds_its_default_parameters(wheel: Path, tmp_path: Path) -> None:
    """Installed (not editable), applefit reads the parameters it carries, not the repository's."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)
    site_packages = next(p for p in sys.path if p.endswith("site-packages"))
    # -S: no .pth files, so the editable install of this checkout does not shadow the wheel.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), site_packages])}
    probe = ("import applefit.config as c; from applefit.geometry import GeometryConfig; "
             "print(c.DEFAULT_CONFIG); assert c.load_section(GeometryConfig, 'geometry') == GeometryConfig()")
    out = subprocess.run([sys.executable, "-S", "-c", probe], env=env, cwd=tmp_path, capture_output=True, text=True,
                         check=True)
    assert Path(out.stdout.strip()).is_relative_to(target)
    printed = subprocess.run([sys.executable, "-S", "-m", "applefit", "config"], env=env, cwd=tmp_path,
                             capture_output=True, text=True, check=True)
    assert printed.stdout == DEFAULT_CONFIG.read_text()


def test_the_node_parameters_exist_once() -> None:
    """config/ros.yaml is the ROS package's own parameter file (a link), so pip and colcon users read the same."""
    link = REPO_ROOT / "config" / "ros.yaml"
    assert link.is_symlink()
    assert link.resolve() == (REPO_ROOT / "ros" / "applefit_ros" / "config" / "ros.yaml").resolve()
