"""applefit bench track: a small tree-row bag scored with py-motmetrics against its truth."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("motmetrics")

from applefit.bench.track import bench_seed


def test_bench_track_on_a_small_bag_gives_figures_in_range(tmp_path):
    result = bench_seed(5, frames=20, modes=["gt"], work=tmp_path, match_m=0.05, config=None)
    r = result["gt"]
    for key in ("idf1", "precision", "recall"):
        assert 0.0 <= r[key] <= 1.0, (key, r[key])
    assert r["mota"] <= 1.0
    # With the ground-truth masks the chain finds and follows the apples.
    assert r["idf1"] >= 0.9
    assert r["recall"] >= 0.9
    assert r["truth_count"] >= 5
    assert abs(r["apples_counted"] - r["truth_count"]) <= 0.2 * r["truth_count"]
    assert r["apple_ids_all"] >= r["apples_counted"]
    assert math.isfinite(r["fused_fused_mae_mm"])
    assert r["fused_fused_mae_mm"] >= 0


def test_pooled_counts_the_seeds_that_meet_the_targets_and_pools_the_apples():
    from applefit.bench.track import pooled

    def seed(idf1: float, count_error: float, n: int, fused: float, frame: float,
             within: float) -> dict[str, dict[str, float]]:
        return {"model": {"idf1": idf1, "count_error": count_error, "fused_n_apples": n,
                          "fused_fused_mae_mm": fused, "fused_frame_mae_mm": frame, "fused_within_1sigma": within}}

    results = {"1": seed(0.98, 0.0, 10, 3.0, 5.0, 0.5), "2": seed(0.93, -0.075, 30, 4.0, 5.0, 0.7),
               "3": seed(0.96, 21 / 20 - 1, 0, 0, 0, float("nan"))}
    p = pooled(results, "model")
    assert p["seeds"] == 3
    assert p["idf1_at_least_0.95"] == 2
    assert p["count_within_5_percent"] == 2  # 21 against 20 is within 5 %
    assert p["idf1_min"] == 0.93
    assert p["fused_n_apples"] == 40
    # (10 * 3 + 30 * 4) / (10 * 5 + 30 * 5): the 30 apples of seed 2 weigh three times those of seed 1.
    assert p["fused_ratio"] == pytest.approx(150 / 200)
    assert p["fused_within_1sigma"] == pytest.approx((10 * 0.5 + 30 * 0.7) / 40)
