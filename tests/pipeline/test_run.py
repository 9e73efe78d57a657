"""`applefit run` on synthetic bags: CSV against the truth, stable IDs, results.mcap, images, damage."""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np
import pytest

from applefit.bag import APPLE_ARRAY, iter_messages
from applefit.cli import main
from applefit.detect import load_detect_config
from applefit.errors import InputError
from applefit.pipeline.run import MARKERS_TOPIC, POSES_TOPIC, RESULTS_TOPIC, run_bag
from applefit.results import THESIS_COLUMNS, read_apples_csv
from applefit.synth import write_synthetic_bag
from applefit.track import TrackerConfig
from tests.support import BUNDLED_MODELS, ROSBAG2_FIXTURES

FRAMES = 24


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "row.mcap"
    info = write_synthetic_bag(path, frames=FRAMES, fps=10, speed_mps=0.25, seed=11)
    return path, info


@pytest.fixture(scope="module")
def run_out(bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    summary = run_bag(bag[0], out, mode="gt", progress=False)
    return out, summary


def test_csv_matches_the_ground_truth(run_out):
    out, summary = run_out
    table = read_apples_csv(out / "apples.csv")
    header = (out / "apples.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[:7]) == THESIS_COLUMNS
    assert summary.frames == FRAMES
    assert set(table["frame"]) == set(range(FRAMES))
    ok = table.select((table["status"] == "ok") & (table["gt_z_m"] <= 1.0))
    assert len(ok) >= 3 * FRAMES
    diameter_err_mm = 2000 * np.abs(ok["radius_m"] - ok["gt_radius_m"])
    center_err_mm = 1000 * np.sqrt((ok["X_m"] - ok["gt_x_m"]) ** 2 + (ok["Y_m"] - ok["gt_y_m"]) ** 2
                                   + (ok["Z_m"] - ok["gt_z_m"]) ** 2)
    assert diameter_err_mm.max() <= 5.0, diameter_err_mm.max()
    assert center_err_mm.max() <= 10.0, center_err_mm.max()
    assert np.allclose(table["Radius_cm"], 100 * table["radius_m"])


def test_ids_are_stable_and_unique_count_matches_truth(run_out, bag):
    out, summary = run_out
    table = read_apples_csv(out / "apples.csv")
    by_truth, by_id = defaultdict(set), defaultdict(set)
    for i, g in zip(table["ID"], table["gt_id"].astype(int), strict=True):
        by_truth[g].add(int(i))
        by_id[int(i)].add(g)
    assert all(len(v) == 1 for v in by_truth.values()), by_truth
    assert all(len(v) == 1 for v in by_id.values()), by_id
    assert summary.truth_unique_apples is not None
    assert summary.truth_unique_apples >= 5
    assert summary.unique_apples == summary.truth_unique_apples
    # The camera moves: apples enter and leave during the bag.
    first = {g: table["frame"][table["gt_id"] == g].min() for g in by_truth}
    last = {g: table["frame"][table["gt_id"] == g].max() for g in by_truth}
    assert any(f > 0 for f in first.values())
    assert any(v < FRAMES - 1 for v in last.values())


def test_results_bag_and_images(run_out):
    out, _ = run_out
    everything = list(iter_messages(out / "results.mcap"))
    # Per frame the results and the two 3D-viewer topics (their content: tests/bag/test_results_mcap.py).
    assert Counter(t for t, _, _, _ in everything) == dict.fromkeys((RESULTS_TOPIC, MARKERS_TOPIC, POSES_TOPIC), FRAMES)
    msgs = [m for m in everything if m[0] == RESULTS_TOPIC]
    assert all(m == APPLE_ARRAY for _, m, _, _ in msgs)
    table = read_apples_csv(out / "apples.csv")
    assert sum(len(msg.apples) for _, _, _, msg in msgs) == len(table)
    first = msgs[0][3]
    rows0 = table.select(table["frame"] == 0)
    assert sorted(a.id for a in first.apples) == sorted(rows0["ID"].tolist())
    assert first.header.stamp.sec == int(rows0["Timestamp"][0])
    assert len(list((out / "images").glob("frame_*.jpg"))) == FRAMES
    assert (out / "summary.json").is_file()


def test_truncated_bag_keeps_the_frames_before_the_damage(bag, tmp_path, capsys):
    data = bag[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    code = main(["run", str(cut), "--out", str(tmp_path / "o"), "--masks", "gt", "--quiet", "--no-images"])
    err = capsys.readouterr().err
    assert code == 1
    assert "damaged" in err
    assert "Traceback" not in err
    table = read_apples_csv(tmp_path / "o" / "apples.csv")
    frames = set(table["frame"].tolist())
    assert FRAMES // 3 <= len(frames) < FRAMES
    assert frames == set(range(len(frames)))
    assert len(list(iter_messages(tmp_path / "o" / "results.mcap", {RESULTS_TOPIC}))) == len(frames)


def test_a_bad_detect_workers_fails_before_writing(bag, tmp_path):
    with pytest.raises(InputError, match="workers must be >= 1"):
        run_bag(bag[0], tmp_path / "o", mode="gt", progress=False, detect_workers=0)
    assert not (tmp_path / "o").exists()


def test_bag_without_camera_topics_fails_before_writing(tmp_path, capsys):

    talker = ROSBAG2_FIXTURES / "talker_mcap"
    code = main(["run", str(talker), "--out", str(tmp_path / "o"), "--masks", "gt", "--quiet"])
    assert code == 1
    err = capsys.readouterr().err
    assert "Topics found: /parameter_events" in err
    assert "/topic [std_msgs/msg/String]" in err
    assert not (tmp_path / "o").exists()


def test_an_interrupted_run_keeps_every_finished_frame(bag, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "applefit", "run", str(bag[0]), "--out", str(out), "--masks", "gt",
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv = out / "apples.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not csv.exists() or csv.read_text().count("\n") < 12):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert "Traceback" not in err
    table = read_apples_csv(csv)
    frames = sorted(set(table["frame"].tolist()))
    assert frames == list(range(len(frames)))
    assert 1 <= len(frames) < FRAMES
    # Every frame in the CSV is complete and also in the results bag and the images.
    msgs = list(iter_messages(out / "results.mcap", {RESULTS_TOPIC}))
    assert len(msgs) >= len(frames)
    for f in frames:
        assert len(msgs[f][3].apples) == int((table["frame"] == f).sum())


@pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled detection models not present")
def test_detection_models_on_a_tree_row_bag(tmp_path):
    path = tmp_path / "row.mcap"
    write_synthetic_bag(path, frames=10, fps=10, speed_mps=0.2, renderer="treerow", seed=4)
    summary = run_bag(path, tmp_path / "out", mode="model", progress=False, images=False)
    assert summary.frames == 10
    # Detecting one frame at a time instead of two gives the same results, in the same order.
    run_bag(path, tmp_path / "one", mode="model", progress=False, images=False, detect_workers=1)
    assert (tmp_path / "one" / "apples.csv").read_bytes() == (tmp_path / "out" / "apples.csv").read_bytes()
    table = read_apples_csv(tmp_path / "out" / "apples.csv")
    # Loose checks: the models are the detect issue's; here the pipeline must run end to end,
    # find most clearly visible apples and keep their IDs.
    matched = table.select(np.isfinite(table["gt_id"]))
    assert len(matched) >= 0.5 * len(table)
    by_truth = defaultdict(set)
    for i, g in zip(matched["ID"].tolist(), matched["gt_id"].astype(int).tolist(), strict=True):
        by_truth[g].add(i)
    assert by_truth
    assert np.mean([len(v) == 1 for v in by_truth.values()]) >= 0.7
    ok = matched.select(matched["status"] == "ok")
    assert np.median(2000 * np.abs(ok["radius_m"] - ok["gt_radius_m"])) < 10.0
    # Detections under detect.conf (down to tracker.low_conf) are reported only on a track that a
    # detection over it started in an earlier frame: they extend tracks, never start one.
    conf, low_conf = load_detect_config().conf, TrackerConfig().low_conf
    assert table["score"].min() >= low_conf
    started: dict[int, int] = {}
    for i, f, sc in zip(table["ID"].tolist(), table["frame"].tolist(), table["score"].tolist(), strict=True):
        if sc >= conf:
            started.setdefault(i, f)
    weak = table.select(table["score"] < conf)
    assert all(i in started and started[i] < f for i, f in zip(weak["ID"].tolist(), weak["frame"].tolist(),
                                                                 strict=True))
    # The same bag without the second round reports no detection under detect.conf.
    config = tmp_path / "no_second_round.yaml"
    config.write_text("tracker:\n  low_conf: 0.0\n")
    run_bag(path, tmp_path / "off", mode="model", progress=False, images=False, config_path=config)
    off = read_apples_csv(tmp_path / "off" / "apples.csv")
    assert off["score"].min() >= conf
    assert len(weak) > 0, "this bag has no detection under detect.conf to check"


def test_one_count_definition_in_the_csv_the_per_apple_csv_the_summary_and_the_report(run_out, tmp_path):
    from applefit.report import build_report
    from applefit.results import COUNT_DEFINITION, read_unique_csv

    out, summary = run_out
    table = read_apples_csv(out / "apples.csv")
    # Every row says whether its track counted by then; an ID's first frames are tentative.
    assert set(np.unique(table["confirmed"])) <= {0.0, 1.0}
    confirmed_ids = set(table["ID"][table["confirmed"] == 1].tolist())
    assert (table["confirmed"] == 0).any()
    unique = read_unique_csv(out / "apples_unique.csv")
    assert set(unique["ID"].tolist()) == confirmed_ids
    assert len(confirmed_ids) == summary.unique_apples
    assert summary.count_definition == COUNT_DEFINITION
    report = build_report(out / "apples.csv", out_dir=tmp_path / "report", plots=False)
    assert report.headline["apples_counted"] == summary.unique_apples
    assert report.headline["unique_ids"] >= summary.unique_apples
    assert f"{summary.unique_apples} apples counted" in report.headline_text()
    assert len(report.summary["per_apple"]["rows"]) == summary.unique_apples
    assert "Per apple (fused over its frames)" in report.html_path.read_text()


def test_the_truth_count_counts_the_truth_not_what_was_measured(run_out, bag):
    from applefit.bag import BagReader

    _, summary = run_out
    frames: Counter[int] = Counter()
    for f in BagReader(bag[0]).frames():
        assert f.ground_truth is not None
        frames.update({a.apple_id for a in f.ground_truth.apples
                       if a.visible_fraction >= 0.25 and a.mask_crop is not None and a.mask_crop.sum() >= 150})
    assert summary.truth_unique_apples == sum(1 for n in frames.values() if n >= 3)
    assert summary.truth_definition is not None
    assert "25 %" in summary.truth_definition


def test_the_fused_diameter_is_closer_to_the_truth_than_the_per_frame_ones(run_out):
    from applefit.results import fusion_errors, read_unique_csv

    out, _ = run_out
    table = read_apples_csv(out / "apples.csv")
    unique = read_unique_csv(out / "apples_unique.csv")
    rows = [dict(zip(unique, vals, strict=True)) for vals in zip(*(unique[k].tolist() for k in unique), strict=True)]
    err = fusion_errors(table, rows)
    assert err["n_apples"] >= 5
    assert err["fused_mae_mm"] < err["frame_mae_mm"], err
    # Each fused diameter lies within its frames' range (a weighted mean of some of them) and its sigma is positive.
    for r in rows:
        d = 2 * table["radius_m"][(table["ID"] == r["ID"]) & np.isfinite(table["radius_m"])]
        if d.size:
            assert d.min() - 1e-9 <= r["diameter_m"] <= d.max() + 1e-9
            assert r["diameter_sigma_m"] > 0
