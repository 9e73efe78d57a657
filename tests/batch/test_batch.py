"""applefit run over many bags: local worker processes and a local Dask cluster give the sequential results."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from applefit.batch import DASK_WORKER_CONFIG, BatchOptions, dask_worker_environment, find_bags, output_names, run_bags
from applefit.errors import InputError
from applefit.pipeline import run_bag
from applefit.synth import write_synthetic_bag
from tests.support import ROSBAG2_FIXTURES

OPTIONS = BatchOptions(mode="gt", images=False)


@pytest.fixture(scope="module")
def season(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three good synthetic bags, one truncated, one without camera topics."""
    root = tmp_path_factory.mktemp("season")
    bags = root / "bags"
    bags.mkdir()
    for seed in (41, 42, 43):
        write_synthetic_bag(bags / f"row_{seed}.mcap", frames=4, fps=10, speed_mps=0.1, seed=seed)
    data = (bags / "row_41.mcap").read_bytes()
    (bags / "truncated.mcap").write_bytes(data[: len(data) // 3])
    shutil.copytree(ROSBAG2_FIXTURES / "talker_mcap", bags / "talker")  # std_msgs/String only
    return {"root": root, "bags": bags}


def _sequential(season: dict[str, Path]) -> Path:
    out = season["root"] / "sequential"
    if not out.exists():
        for seed in (41, 42, 43):
            run_bag(season["bags"] / f"row_{seed}.mcap", out / f"row_{seed}", mode="gt", images=False, progress=False)
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_find_bags_takes_folders_globs_and_paths(season: dict[str, Path]) -> None:
    bags = season["bags"]
    found = find_bags([bags])
    assert [p.name for p in found] == ["row_41.mcap", "row_42.mcap", "row_43.mcap", "talker", "truncated.mcap"]
    assert find_bags([str(bags / "row_4*.mcap"), bags / "row_41.mcap"]) == found[:3]  # each bag once
    with pytest.raises(InputError, match="no bag"):
        find_bags([bags / "nothing_*.mcap"])
    assert output_names([Path("a/x.mcap"), Path("b/x.mcap"), Path("c/y")]) == ["a_x", "b_x", "y"]


def _check_same_as_sequential(season: dict[str, Path], out: Path) -> None:
    seq = _sequential(season)
    for seed in (41, 42, 43):
        name = f"row_{seed}"
        assert (out / name / "apples.csv").read_text() == (seq / name / "apples.csv").read_text()
        assert (out / name / "apples_unique.csv").read_text() == (seq / name / "apples_unique.csv").read_text()
    merged = _rows(out / "season_apples.csv")
    assert len(merged) == sum(len(_rows(seq / f"row_{s}" / "apples.csv")) for s in (41, 42, 43))
    assert {r["bag"] for r in merged} == {"row_41", "row_42", "row_43"}


def test_local_workers_match_sequential_runs_and_a_rerun_skips_finished_bags(season: dict[str, Path]) -> None:
    out = season["root"] / "local"
    summary = run_bags(find_bags([season["bags"]]), out, options=OPTIONS, workers=2, progress=False)
    status = {o.name: o.status for o in summary.outcomes}
    assert status == {"row_41": "done", "row_42": "done", "row_43": "done", "talker": "failed",
                      "truncated": "failed"}
    errors = {o.name: o.error or "" for o in summary.failed}
    assert "BagError" in errors["talker"], errors
    assert "BagError" in errors["truncated"], errors
    assert all(name in summary.text() for name in ("talker", "truncated"))
    _check_same_as_sequential(season, out)
    # Failed bags leave no output folder (their attempt stays in .partial), finished ones are complete.
    assert not (out / "talker").exists()
    report = (out / "season_report.md").read_text()
    assert "row_42" in report
    assert "**all**" in report
    # The season's figures are the bags' figures pooled.
    season_json = json.loads((out / "season_report.json").read_text())
    bags = season_json["bags"].values()
    overall = season_json["overall"]
    assert overall["apples_counted"] == sum(b["apples_counted"] for b in bags) == len(_rows(out / "season_unique.csv"))
    agreement = [b["recommended_minus_thesis_circle_mm"] for b in bags]
    pooled = overall["recommended_minus_thesis_circle_mm"]
    assert pooled["n"] == sum(a["n"] for a in agreement) > 0
    assert pooled["mean"] == pytest.approx(sum(a["n"] * a["mean"] for a in agreement) / pooled["n"])

    before = (out / "row_41" / "apples.csv").stat().st_mtime_ns
    again = run_bags(find_bags([season["bags"]]), out, options=OPTIONS, workers=2, progress=False)
    assert {o.name: o.status for o in again.outcomes if o.status != "failed"} == {
        "row_41": "skipped", "row_42": "skipped", "row_43": "skipped"}
    assert (out / "row_41" / "apples.csv").stat().st_mtime_ns == before
    assert again.frames == 0
    forced = run_bags([season["bags"] / "row_41.mcap"], out, options=OPTIONS, workers=1, force=True, progress=False)
    assert [o.status for o in forced.outcomes] == ["done"]
    assert (out / "row_41" / "apples.csv").read_text() == (_sequential(season) / "row_41" / "apples.csv").read_text()


def test_a_local_dask_cluster_on_loopback_matches_sequential_runs(season: dict[str, Path]) -> None:
    distributed = pytest.importorskip("distributed")
    psutil = pytest.importorskip("psutil")
    import dask

    out = season["root"] / "dask"
    with dask.config.set(DASK_WORKER_CONFIG), \
            distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1",
                                     dashboard_address=None, protocol="tcp") as cluster:
        with distributed.Client(cluster) as client:
            # The recommended settings reach the worker processes (through their nannies).
            seen = client.run(lambda: [dask.config.get(k) for k in DASK_WORKER_CONFIG])
            assert list(seen.values()) == [list(DASK_WORKER_CONFIG.values())] * 2
        # Every listener this test started (scheduler here, nannies and workers in children) is on loopback.
        procs = [psutil.Process(), *psutil.Process().children(recursive=True)]
        listening = [c.laddr for p in procs for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert listening, "the cluster should listen somewhere"
        assert all(addr.ip == "127.0.0.1" for addr in listening), listening
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        summary = run_bags(find_bags([season["bags"]]), out, options=OPTIONS, dask_address=cluster.scheduler_address,
                           progress=False)
    assert summary.workers == 2
    assert sorted(o.name for o in summary.failed) == ["talker", "truncated"]
    _check_same_as_sequential(season, out)


def test_the_worker_environment_sets_the_recommended_dask_config() -> None:
    dask = pytest.importorskip("dask")
    # What `dask worker` (and dask-jobqueue's job scripts) read from their environment.
    with dask.config.set(dask.config.collect_env(dask_worker_environment())):
        assert [dask.config.get(k) for k in DASK_WORKER_CONFIG] == list(DASK_WORKER_CONFIG.values())
    assert dask.config.get("distributed.admin.tick.interval") == "20ms"  # Dask's own default, outside


@pytest.mark.parametrize("to", ["process group", "batch process only"])
def test_ctrl_c_stops_the_batch_and_keeps_the_finished_bags(tmp_path: Path, to: str) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    bags = tmp_path / "bags"
    bags.mkdir()
    write_synthetic_bag(bags / "a_short.mcap", frames=3, fps=10, speed_mps=0.1, seed=51)
    write_synthetic_bag(bags / "b_long.mcap", frames=40, fps=10, speed_mps=0.1, seed=52)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "applefit", "run", str(bags), "--out", str(out), "--masks", "gt", "--no-images",
           "--workers", "1"]
    # Its own process group, as a terminal's Ctrl-C reaches the command and its worker processes.
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "a_short" / "summary.json").exists() and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.05)
        assert (out / "a_short" / "summary.json").exists(), "the first bag did not finish"
        # A terminal's Ctrl-C reaches every process of the group; `kill -INT` only the batch
        # process: either way the worker stops within a frame instead of finishing its bag.
        if to == "process group":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        text, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, text
    assert "Traceback" not in text, text
    assert not (out / "b_long" / "summary.json").exists()
    season = _rows(out / "season_apples.csv")
    assert season, "the finished bag's rows are in the season table"
    assert {r["bag"] for r in season} == {"a_short"}
    # A rerun finishes what was interrupted and leaves the finished bag as it was.
    before = (out / "a_short" / "apples.csv").stat().st_mtime_ns
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (out / "b_long" / "summary.json").exists()
    assert (out / "a_short" / "apples.csv").stat().st_mtime_ns == before
    assert {r["bag"] for r in _rows(out / "season_apples.csv")} == {"a_short", "b_long"}
