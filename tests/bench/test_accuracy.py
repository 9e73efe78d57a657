"""`applefit bench accuracy --masks ...`: every mask source runs small and writes its tables as JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from applefit.cli import main
from tests.support import BUNDLED_MODELS

DISTANCE_BINS = ["0.3-0.6 m", "0.6-1.0 m", "0.3-1.0 m", "1.0-1.5 m", "1.5-2.0 m", "1.0-2.0 m"]
VISIBLE_BINS = [">80 %", "50-80 %", "30-50 %", "<30 %"]
METHODS = ["circle", "circle_pc", "caliper", "sphere", "recommended"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Frames rendered once for every test here (each source measures the same frames)."""
    return tmp_path_factory.mktemp("acc_cache")


def _bench(tmp_path: Path, cache: Path, *args: str) -> dict[str, Any]:
    out = tmp_path / f"acc_{len(list(tmp_path.iterdir()))}.json"
    assert main(["bench", "accuracy", "--apples", "10", "--seed", "3", "--cache", str(cache), "--json", str(out),
                 *args]) == 0
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


def _check_tables(run: dict[str, Any]) -> None:
    tables = run["tables"]
    assert list(tables["distance"]) == DISTANCE_BINS
    assert list(tables["visible"]) == VISIBLE_BINS
    d = tables["distance"]
    # The ranges are the unions of their bins.
    assert d["0.3-1.0 m"]["n"] == d["0.3-0.6 m"]["n"] + d["0.6-1.0 m"]["n"]
    assert d["1.0-2.0 m"]["n"] == d["1.0-1.5 m"]["n"] + d["1.5-2.0 m"]["n"]
    counted = 0
    for table in ("distance", "shape", "visible", "border"):
        for cell in tables[table].values():
            assert set(cell["methods"]) == set(METHODS)
            for stats in cell["methods"].values():
                assert set(stats) == {"n", "mae", "bias", "rmse"}
                assert 0 <= stats["n"] <= cell["n"]
                if stats["n"]:
                    counted += 1
                    # Diameters of 60-95 mm apples: errors are millimetres, not metres or garbage.
                    assert 0 <= stats["mae"] <= stats["rmse"] < 100
                    assert abs(stats["bias"]) <= stats["mae"] + 1e-9
                else:
                    assert stats["mae"] is None
    assert counted > 0
    assert run["time_ms"]["estimate_per_apple"]["median"] > 0
    assert sum(run["statuses"].values()) == run["n_measured"]
    # Every bin of every table is checked against the thesis circle, and only those that are worse are listed.
    worse_bins = {(w["table"], w["bin"]) for w in run["worse_than_circle"]}
    for worse in run["worse_than_circle"]:
        assert worse["recommended_mae"] > worse["circle_mae"]
    for table in ("distance", "shape", "visible", "border"):
        for label, cell in tables[table].items():
            rec, circle = cell["methods"]["recommended"]["mae"], cell["methods"]["circle"]["mae"]
            worse_here = rec is not None and circle is not None and rec > circle
            assert ((table, label) in worse_bins) == worse_here


def _weighted_bias(run: dict[str, Any], method: str) -> float:
    cells = [run["tables"]["distance"][b]["methods"][method] for b in ("0.3-1.0 m", "1.0-2.0 m")]
    n = sum(c["n"] for c in cells)
    return float(sum(c["n"] * c["bias"] for c in cells if c["n"]) / n)


def test_perturbed_masks_shift_the_circle_as_the_perturbation_says(tmp_path, cache, capsys):
    gt = _bench(tmp_path, cache, "--masks", "gt")
    doc = _bench(tmp_path, cache, "--masks", "perturbed", "--perturb", "dilate1,erode2")
    out = capsys.readouterr().out
    assert "perturbation dilate1" in out
    assert "perturbation erode2" in out
    assert "## check:" in out
    assert "## summary" in out
    assert doc["masks"] == "perturbed"
    assert list(doc["runs"]) == ["dilate1", "erode2"]
    assert doc["frames"] == gt["frames"]
    assert doc["true_apples"] == gt["true_apples"] >= 10
    for run in (gt["runs"]["gt"], *doc["runs"].values()):
        assert run["n_true"] == gt["true_apples"]
        _check_tables(run)
    # Exact masks have IoU 1; a mask grown by a pixel everywhere overlaps its truth less.
    assert gt["runs"]["gt"]["tables"]["distance"]["0.3-1.0 m"]["median_iou"] in (1.0, None)
    for cell in doc["runs"]["dilate1"]["tables"]["visible"].values():
        assert cell["median_iou"] is None or 0.5 < cell["median_iou"] < 1.0
    # The thesis circle encloses the mask: grown masks give larger circles, shrunk ones smaller.
    gt_bias = _weighted_bias(gt["runs"]["gt"], "circle")
    assert _weighted_bias(doc["runs"]["dilate1"], "circle") > gt_bias
    assert _weighted_bias(doc["runs"]["erode2"], "circle") < gt_bias


@pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")
def test_model_masks_are_paired_with_the_truth(tmp_path, cache, capsys):
    doc = _bench(tmp_path, cache, "--masks", "model")
    out = capsys.readouterr().out
    assert "## detection" in out
    assert "recall" in out
    run = doc["runs"]["model"]
    _check_tables(run)
    det = run["detection"]
    assert list(det["distance"]) == DISTANCE_BINS
    assert list(det["visible"]) == VISIBLE_BINS
    for cell in (*det["distance"].values(), *det["visible"].values()):
        assert cell["matched"] + cell["missed"] == cell["n_true"]
        if cell["n_true"]:
            assert 0.0 <= cell["recall"] <= 1.0
        if cell["matched"]:
            # Paired at IoU >= 0.5, and no detector is exact.
            assert 0.5 <= cell["median_iou"] < 1.0
    assert det["unmatched_detections"] >= 0
    # One sample per true apple; the measured ones are the matched ones.
    assert run["n_true"] == doc["true_apples"] >= 10
    assert run["n_measured"] <= run["n_true"]
    assert run["time_ms"]["detect_per_frame"]["median"] > 0
    assert not math.isnan(run["time_ms"]["estimate_per_apple"]["median"])
    cost = run["time_ms"]["outline_work_per_apple"]
    # Every measured detection was timed both ways (unmatched detections too: they are measured).
    assert cost["apples"] >= run["n_measured"]
    assert cost["with"] > 0
    assert cost["without"] > 0
    assert cost["cost"] == pytest.approx(cost["with"] - cost["without"])
    assert cost["share_of_rest"] == pytest.approx(cost["cost"] / cost["without"])
    assert "## outline work" in out
    assert f"{cost['share_of_rest']:.2f}x the rest of the estimate" in out
    # Timing the outline work measures copies: the apples measured are the same without it.
    untimed = _bench(tmp_path, cache, "--masks", "model", "--cost-repeats", "0")["runs"]["model"]
    assert untimed["tables"] == run["tables"]
    assert "outline_work_per_apple" not in untimed["time_ms"]


def test_the_outline_cost_is_timed_on_every_apple_unless_switched_off(tmp_path, cache, capsys):
    doc = _bench(tmp_path, cache, "--masks", "perturbed", "--perturb", "dilate2", "--cost-repeats", "1")
    run = doc["runs"]["dilate2"]
    cost = run["time_ms"]["outline_work_per_apple"]
    # One estimate per true apple's mask, each timed with and without the outline work.
    assert cost["apples"] == run["n_true"] == doc["true_apples"]
    assert cost["with"] > 0
    assert cost["without"] > 0
    assert "## outline work" in capsys.readouterr().out
    assert main(["bench", "accuracy", "--apples", "1", "--cost-repeats", "-1"]) == 1
    assert "--cost-repeats must be >= 0" in capsys.readouterr().err
    off = _bench(tmp_path, cache, "--masks", "gt", "--cost-repeats", "0")
    assert "outline_work_per_apple" not in off["runs"]["gt"]["time_ms"]
    assert "## outline work" not in capsys.readouterr().out


@pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")
def test_a_degraded_colour_image_reaches_the_detector_not_the_cache(tmp_path, cache, capsys):
    plain = _bench(tmp_path, cache, "--masks", "model", "--cost-repeats", "0")
    blurred = _bench(tmp_path, cache, "--masks", "model", "--cost-repeats", "0", "--colour", "blur9")
    again = _bench(tmp_path, cache, "--masks", "model", "--cost-repeats", "0")
    assert "colour image degraded: blur9" in capsys.readouterr().out
    assert blurred["colour"] == "blur9"
    assert plain["colour"] is None
    assert blurred["frames"] == plain["frames"]
    # The detector sees other pixels, so other masks; the cached frames stay as rendered.
    assert blurred["runs"]["model"]["tables"] != plain["runs"]["model"]["tables"]
    assert again["runs"]["model"]["tables"] == plain["runs"]["model"]["tables"]


def test_an_unknown_colour_degradation_is_refused(tmp_path, capsys):
    empty = tmp_path / "cache"
    assert main(["bench", "accuracy", "--apples", "10", "--cache", str(empty), "--colour", "sepia"]) == 1
    assert "unknown colour degradation 'sepia'" in capsys.readouterr().err
    assert not empty.exists() or not any(empty.iterdir())  # refused before any frame was rendered


def test_the_axis_target_row_counts_the_sizing_tables_apples(tmp_path, cache, capsys):
    """Issue 12's axis target is over apples at least 50 % visible; the other rows count any visible fraction."""
    any_row, target_row = "stem visible (truth)", "stem visible (truth), visible >= 50 %"
    default = _bench(tmp_path, cache, "--masks", "gt")["runs"]["gt"]["axis"]
    every = _bench(tmp_path, cache, "--masks", "gt", "--min-visible", "0")["runs"]["gt"]["axis"]
    assert "stem visible (truth), visible >= 50 %" in capsys.readouterr().out
    counted = 0
    for rng in ("0.3-1.0 m", "1.0-2.0 m"):
        # At --min-visible 0 the target row is the any-visibility row; at 0.5 a subset of it.
        assert every[rng]["stem visible (truth), visible >= 0 %"] == every[rng][any_row]
        assert default[rng][any_row] == every[rng][any_row]
        cell = default[rng][target_row]
        assert cell["n"] <= cell["n_truth"] <= default[rng][any_row]["n_truth"]
        counted += cell["n_truth"]
        if cell["n"]:
            # Exact keypoints: an axis within a few tens of degrees, not garbage.
            assert 0.0 <= cell["median_deg"] < 45.0
    assert counted > 0
