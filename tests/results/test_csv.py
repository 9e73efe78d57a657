"""Results CSV: writer/reader round trip, interrupted runs, bad files."""

from __future__ import annotations

import csv
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from applefit.errors import InputError
from applefit.results import (
    COLUMNS,
    AppleEstimate,
    ApplesTable,
    AxisStatus,
    Method,
    ResultsCsvWriter,
    estimate_row,
    read_apples_csv,
)


def _apple(i: int) -> AppleEstimate:
    return AppleEstimate(
        index=i, center=np.array([0.1 * i, -0.05, 0.8 + i]), radius=0.0375 + 0.001 * i, radius_sigma=0.0004,
        method=Method.SPHERE, sphere_center=np.array([0.1 * i, -0.05, 0.81 + i]), sphere_radius=0.038,
        circle_radius=0.036, circle_pc_radius=0.0371, axis=np.array([0.0, -1.0, 0.0]) if i == 0 else None,
        axis_status=AxisStatus.STEM_AND_BASE if i == 0 else AxisStatus.NONE, theta=0.25, n_points=1234,
        inlier_ratio=0.91, cap_angle_deg=75.0)


def test_header_is_the_pinned_column_list(tmp_path: Path) -> None:
    path = tmp_path / "apples.csv"
    with ResultsCsvWriter(path):
        pass
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    assert header[:7] == ["ID", "Timestamp", "X_m", "Y_m", "Z_m", "Radius_cm", "Theta_rad"]
    assert tuple(header) == COLUMNS
    table = read_apples_csv(path)
    assert len(table) == 0
    assert not table.has_ground_truth


def test_round_trip_typed_columns(tmp_path: Path) -> None:
    path = tmp_path / "run" / "apples.csv"
    truth = SimpleNamespace(apple_id=7, radius=0.04, visible_fraction=0.66, center=[0.0, 0.0, 0.8],
                            axis=[0.0, -1.0, 0.0])
    with ResultsCsvWriter(path) as w:
        w.write_frame([estimate_row(_apple(0), apple_id=3, timestamp_s=1_700_000_000.123456789, frame=0,
                                    score=0.9, gt=truth)])
        w.write_frame([estimate_row(_apple(1), apple_id=4, timestamp_s=1_700_000_000.2, frame=1)])
    t = read_apples_csv(path.parent)  # a run directory works too
    assert len(t) == 2
    assert t.missing_columns == ()
    assert t["ID"].dtype == np.int64
    assert t["ID"].tolist() == [3, 4]
    assert t["frame"].tolist() == [0, 1]
    assert t["Timestamp"][0] == pytest.approx(1_700_000_000.123456789, abs=1e-6)
    assert t["Radius_cm"][0] == pytest.approx(3.75)
    assert t["radius_m"][1] == pytest.approx(0.0385)
    assert t["distance_m"][0] == pytest.approx(np.linalg.norm([0.0, -0.05, 0.8]))
    assert t["axis_y"][0] == -1.0
    assert np.isnan(t["axis_x"][1])
    assert t["method"].tolist() == ["sphere", "sphere"]
    assert t["axis_status"][1] == "none"
    assert t["gt_id"][0] == 7
    assert np.isnan(t["gt_id"][1])
    assert t["gt_radius_m"][0] == 0.04
    assert t.has_ground_truth
    assert t.records()[0]["n_points"] == 1234


def test_interrupted_run_keeps_finished_frames(tmp_path: Path) -> None:
    path = tmp_path / "apples.csv"
    w = ResultsCsvWriter(path).open()
    w.write_frame([estimate_row(_apple(0), apple_id=1, timestamp_s=1.0, frame=0)])
    # Still open (process "killed" now): the flushed frame is on disk.
    assert len(read_apples_csv(path)) == 1
    assert w._file is not None
    w._file.write("2,2.0,0.1,0.2")  # a half-written line, as a kill mid-write leaves
    w._file.flush()
    t = read_apples_csv(path)
    assert len(t) == 1
    assert t.warnings
    assert "incomplete" in t.warnings[0]
    w.close()


def test_unknown_column_is_rejected(tmp_path: Path) -> None:
    with ResultsCsvWriter(tmp_path / "a.csv") as w, pytest.raises(InputError, match="radius_mm"):
        w.write_frame([{"ID": 1, "radius_mm": 3.0}])


@pytest.mark.parametrize(("content", "message"), [
    ("", "empty"),
    ("\n\n", "empty"),
    ("foo,bar\n1,2\n", "lacks required column"),
    ("ID,Timestamp,X_m,Y_m,Z_m,Radius_cm\n1,0.5,0.1,0.2\n", "line 2: 4 fields"),
    ("ID,Timestamp,X_m,Y_m,Z_m,Radius_cm\n1,0.5,0.1,abc,0.8,3.7\n", "line 2, column Y_m"),
    ("ID,Timestamp,X_m,Y_m,Z_m,Radius_cm\n1.5,0.5,0.1,0.1,0.8,3.7\n", "column ID"),
])
def test_malformed_files_raise_input_error(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "apples.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=message):
        read_apples_csv(path)


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_apples_csv(tmp_path / "nope.csv")
    (tmp_path / "b.csv").write_bytes(b"\x89PNG\x00\x01\xff\xfe")
    with pytest.raises(InputError, match=r"UTF-8|NUL"):
        read_apples_csv(tmp_path / "b.csv")


def test_thesis_style_csv_is_read(tmp_path: Path) -> None:
    path = tmp_path / "thesis.csv"
    path.write_text("ID,Timestamp,X_m,Y_m,Z_m,Radius_cm,Theta_rad\n1,10.0,0.0,0.0,1.6,3.9,0.1\n"
                    "1,10.5,0.0,0.0,1.6,4.0,0.1\n")
    t = read_apples_csv(path)
    assert t["radius_m"].tolist() == pytest.approx([0.039, 0.040])
    assert t["frame"].tolist() == [0, 1]
    assert "sphere_radius_m" in t.missing_columns
    assert np.isnan(t["sphere_radius_m"]).all()


def test_from_rows_matches_reader(tmp_path: Path) -> None:
    rows = [estimate_row(_apple(i), apple_id=i, timestamp_s=float(i), frame=i) for i in range(3)]
    t = ApplesTable.from_rows(rows)
    with ResultsCsvWriter(tmp_path / "a.csv") as w:
        w.write_frame(rows)
    u = read_apples_csv(tmp_path / "a.csv")
    for c in COLUMNS:
        np.testing.assert_array_equal(t[c], u[c])


def test_fusion_errors_compare_the_same_apples_when_some_frames_have_no_truth():
    """An apple with a frame the truth did not match (gt empty there) counts in both MAEs, not in one."""
    from applefit.results import fusion_errors
    from applefit.results.table import ApplesTable

    nan = float("nan")
    cols = {"ID": np.array([1, 1, 2, 2]), "status": np.array(["ok"] * 4, dtype=object),
            "radius_m": np.array([0.041, 0.039, 0.031, 0.033]),
            "gt_radius_m": np.array([0.040, nan, 0.030, 0.030])}
    table = ApplesTable(None, cols)
    rows = [{"ID": 1, "diameter_m": 0.080, "gt_diameter_m": 0.080}, {"ID": 2, "diameter_m": 0.064,
                                                                      "gt_diameter_m": 0.060}]
    err = fusion_errors(table, rows)
    assert err["n_apples"] == 2
    # Apple 1: per-frame error 2 mm (one frame with truth), fused 0; apple 2: 2 and 6 mm -> 4, fused 4.
    assert err["frame_mae_mm"] == pytest.approx(3.0)
    assert err["fused_mae_mm"] == pytest.approx(2.0)


def test_a_single_frame_keeps_its_own_sigma_in_the_fused_estimate():
    from applefit.results import fuse_radius

    r, sigma, n = fuse_radius(np.array([0.040]), np.array([0.002]))
    assert r == pytest.approx(0.040)
    assert n == 1
    assert sigma == pytest.approx(0.002)


def test_many_frames_of_one_apple_do_not_shrink_the_fused_sigma_below_their_shared_part():
    from applefit.results import FRAME_CORRELATION, fuse_radius

    frames = np.full(100, 0.040)
    _, sigma, _ = fuse_radius(frames, np.full(100, 0.002))
    # Independent frames would give 0.002 / 10; the shared part stays.
    assert sigma == pytest.approx(0.002 * np.sqrt(FRAME_CORRELATION + (1 - FRAME_CORRELATION) / 100))
    _, sigma0, _ = fuse_radius(frames, np.full(100, 0.002), frame_correlation=0.0)
    assert sigma0 == pytest.approx(0.0002)
    with pytest.raises(InputError, match="frame_correlation"):
        fuse_radius(frames, np.full(100, 0.002), frame_correlation=1.0)


def test_an_outlier_hiding_inside_its_cautious_sigma_is_dropped_by_the_frames_own_spread():
    from applefit.results import fuse_radius

    # Nine frames agree within 0.3 mm; a tenth (a merged neighbour) is 6 mm off, within 3 of its cautious 3 mm sigma.
    r = np.array([0.0400, 0.0403, 0.0397, 0.0401, 0.0399, 0.0402, 0.0398, 0.0400, 0.0401, 0.0460])
    fused, _, n = fuse_radius(r, np.full(10, 0.003))
    assert n == 9
    assert fused == pytest.approx(0.04001, abs=1e-5)
    # With fewer frames than MIN_FRAMES_FOR_SPREAD their spread says too little: only the sigmas bound them.
    _, _, n_few = fuse_radius(np.array([0.0400, 0.0401, 0.0460]), np.full(3, 0.003))
    assert n_few == 3


def _fused_coverage(frame_correlation: float, *, n_apples: int = 3000, sigma_frame: float = 0.002) -> float:
    """Share of simulated apples (1-39 frames sharing half their error variance) whose fused 1-sigma holds the truth."""
    from applefit.results import fuse_radius

    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(n_apples):
        n = int(rng.integers(1, 40))
        shared = rng.normal(0.0, sigma_frame * np.sqrt(0.5))
        r = 0.040 + shared + rng.normal(0.0, sigma_frame * np.sqrt(0.5), n)
        fused, sigma, _ = fuse_radius(r, np.full(n, sigma_frame), frame_correlation=frame_correlation)
        hits += abs(fused - 0.040) <= sigma
    return hits / n_apples


def test_the_fused_sigma_is_honest_when_frames_share_part_of_their_error():
    assert 0.65 <= _fused_coverage(0.5) <= 0.72
    # Treating the frames as independent claims far too small a sigma on the same apples.
    assert _fused_coverage(0.0) < 0.5


def test_frame_correlation_recovers_the_shared_share_of_simulated_errors():
    from applefit.results import frame_correlation
    from applefit.results.table import ApplesTable

    rng = np.random.default_rng(7)
    ids, radius, gt_id = [], [], []
    for apple in range(400):
        n = int(rng.integers(2, 30))
        shared = rng.normal(0.0, 0.002 * np.sqrt(0.3))  # 30 % of a 2 mm frame variance is the apple's own
        ids += [apple] * n
        gt_id += [apple] * n
        radius += list(0.040 + shared + rng.normal(0.0, 0.002 * np.sqrt(0.7), n))
    m = len(ids)
    table = ApplesTable(None, {"ID": np.array(ids), "status": np.array(["ok"] * m, dtype=object),
                               "confirmed": np.ones(m), "radius_m": np.array(radius),
                               "radius_sigma_m": np.full(m, 0.002), "gt_id": np.array(gt_id, float),
                               "gt_radius_m": np.full(m, 0.040)})
    rho, n_apples = frame_correlation([table])
    assert n_apples == 400
    assert rho == pytest.approx(0.3, abs=0.06)


def test_frames_cut_by_the_border_count_in_the_fused_size():
    """An apple at the image's edge for 12 frames and inside it for one (a misread mask) is fused over them all."""
    from applefit.results import fuse_apples
    from applefit.results.table import ApplesTable

    nan = float("nan")
    n_edge = 12
    radius = [0.046 + 0.001 * (i % 3) for i in range(n_edge)] + [0.024]  # the one ok frame misread
    status = ["touches_border"] * n_edge + ["ok"]
    m = len(radius)
    table = ApplesTable(None, {
        "ID": np.ones(m, int), "status": np.array(status, dtype=object), "radius_m": np.array(radius),
        "radius_sigma_m": np.full(m, 0.004), "frame": np.arange(m), "score": np.full(m, 0.8),
        **{k: np.zeros(m) for k in ("X_m", "Y_m", "Z_m")},
        **{k: np.full(m, nan) for k in ("axis_x", "axis_y", "axis_z")},
        "gt_id": np.full(m, nan), "gt_radius_m": np.full(m, nan)})
    (row,) = fuse_apples(table, ids=np.array([1]))
    assert row["n_fused"] == n_edge  # the border frames; the misread frame is an outlier among them
    assert row["diameter_m"] == pytest.approx(0.094, abs=0.002)
