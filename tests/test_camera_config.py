"""CameraIntrinsics, config loading and the CLI's error handling (lead-owned basics)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from applefit import CameraIntrinsics, ConfigError, InputError
from applefit.cli import main
from applefit.config import from_mapping, load_section, read_yaml

K = CameraIntrinsics(fx=615.0, fy=610.0, cx=320.0, cy=240.0, width=640, height=480)


def test_project_backproject_roundtrip():
    rng = np.random.default_rng(0)
    pts = np.column_stack((rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.4, 0.4, 50), rng.uniform(0.3, 2.0, 50)))
    uv = K.project(pts)
    back = K.backproject(uv[:, 0], uv[:, 1], pts[:, 2])
    np.testing.assert_allclose(back, pts, atol=1e-12)
    rays = K.rays(uv[:, 0], uv[:, 1])
    np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-12)


def test_from_camera_info_object_and_dict():
    msg = types.SimpleNamespace(k=[615.0, 0, 321.5, 0, 612.0, 239.5, 0, 0, 1], width=640, height=480)
    k = CameraIntrinsics.from_camera_info(msg)
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (615.0, 612.0, 321.5, 239.5, 640, 480)
    k2 = CameraIntrinsics.from_camera_info({"K": msg.k, "width": 640, "height": 480})
    assert k2 == k
    with pytest.raises(InputError, match="K"):
        CameraIntrinsics.from_camera_info({"width": 640, "height": 480})


@pytest.mark.parametrize(("kwargs", "word"), [({"fx": 0.0}, "focal"), ({"fy": -1.0}, "focal"),
                                          ({"width": 0}, "size"), ({"cx": float("nan")}, "cx")])
def test_bad_intrinsics_raise(kwargs, word):
    base = {"fx": 615.0, "fy": 615.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    with pytest.raises(InputError, match=word):
        CameraIntrinsics(**{**base, **kwargs})


def test_scaled_keeps_field_of_view():
    half = K.scaled(320, 240)
    assert half.fx == pytest.approx(307.5)
    assert half.width == 320
    # The same 3D point lands on the same relative image position.
    p = np.array([0.1, -0.05, 1.0])
    np.testing.assert_allclose((K.project(p) + 0.5) / 2.0, half.project(p) + 0.5, atol=1e-9)


def test_config_unknown_key_and_yaml_errors(tmp_path):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Section:
        radius_range_m: tuple[float, float] = (0.02, 0.06)
        threshold: float = 1.0

    assert from_mapping(Section, {"radius_range_m": [0.03, 0.05]}).radius_range_m == (0.03, 0.05)
    with pytest.raises(ConfigError, match="thresold"):
        from_mapping(Section, {"thresold": 2.0})
    bad = tmp_path / "bad.yaml"
    bad.write_text("geometry: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml"):
        read_yaml(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_section(Section, "geometry", tmp_path / "missing.yaml")


@pytest.mark.parametrize("window", [4, 12, -1])
def test_outline_smoothing_window_is_checked(window: int) -> None:
    from applefit.geometry.config import GeometryConfig

    assert GeometryConfig(outline_smooth_px=0).outline_smooth_px == 0  # off
    with pytest.raises(ConfigError, match="outline_smooth_px"):
        GeometryConfig(outline_smooth_px=window)


def test_cli_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in ("estimate", "synth", "run", "report", "bench", "demo"):
        assert name in out


def test_a_bare_off_or_on_in_yaml_means_the_word_where_the_parameter_is_a_word(tmp_path):
    from applefit.detect.detector import load_detect_config

    # YAML 1.1 reads bare off/on as booleans; the README tells users to write `tiles: off`.
    params = tmp_path / "params.yaml"
    params.write_text("detect:\n  tiles: off\n  verify: on\n  use_pose: off\n")
    cfg = load_detect_config(params)
    assert (cfg.tiles, cfg.verify, cfg.use_pose) == ("off", "on", False)


def test_caliper_gains_are_checked() -> None:
    from applefit.geometry.config import GeometryConfig

    with pytest.raises(ConfigError, match="caliper_min_gain <= caliper_max_gain"):
        GeometryConfig(caliper_min_gain=0.1, caliper_max_gain=0.05)
    with pytest.raises(ConfigError, match="caliper"):
        GeometryConfig(caliper_min_gain=-0.01)
