"""applefit report: numbers of the summary against values computed here from known truth and known errors."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from applefit.cli import main
from applefit.geometry import radius_crb_m
from applefit.report import build_comparison, build_report
from applefit.results import ResultsCsvWriter

# Known errors of each method, chosen so that every bin has different numbers.
N_APPLES, N_FRAMES = 24, 5
#: The report's distance bins (m, lo <= depth Z < hi), written out here to check them independently.
DISTANCE_BINS = [(0.3, 0.6), (0.6, 1.0), (1.0, 1.5), (1.5, 2.0)]


def make_run(path: Path, *, seed: int = 0, circle_bias_m: float = -0.002, with_truth: bool = True,
             id_offset: int = 0) -> dict[str, np.ndarray]:
    """A run CSV with known truth: returns the per-row arrays used to build it."""
    rng = np.random.default_rng(seed)
    radius_gt = rng.uniform(0.03, 0.045, N_APPLES)
    axis_gt = np.tile([0.0, -1.0, 0.0], (N_APPLES, 1))
    cols: dict[str, list[float]] = {k: [] for k in ("id", "frame", "dist", "vis", "gt", "circle", "pc", "caliper",
                                                     "sphere", "rec", "angle", "ax", "ay", "az")}
    with ResultsCsvWriter(path) as w:
        for f in range(N_FRAMES):
            rows = []
            for i in range(N_APPLES):
                if (i + f) % 4 == 0:  # not every apple in every frame
                    continue
                dist = 0.35 + 1.6 * ((i * 7 + f * 3) % 29) / 29.0  # depth Z of the centre
                vis = 0.35 + 0.6 * ((i * 5 + f) % 11) / 11.0
                center = np.array([0.05, -0.02, dist])
                circle = radius_gt[i] + circle_bias_m / 2 + 0.001 * rng.standard_normal()
                pc = radius_gt[i] + 0.0006 * rng.standard_normal()
                caliper = radius_gt[i] - 0.0005 + 0.0005 * rng.standard_normal()
                sphere = radius_gt[i] + 0.0004 * dist * rng.standard_normal()
                rec = sphere if vis > 0.5 else pc
                tilt = math.radians(3.0 + 10.0 * ((i + f) % 5))  # known axis error
                axis = np.array([math.sin(tilt), -math.cos(tilt), 0.0])
                row = {"ID": i + 1 + id_offset, "Timestamp": 1000.0 + 0.1 * f, "X_m": center[0], "Y_m": center[1],
                       "Z_m": center[2], "Radius_cm": rec * 100, "Theta_rad": 0.0, "frame": f, "radius_m": rec,
                       "method": "sphere" if vis > 0.5 else "circle_pc", "circle_radius_m": circle,
                       "circle_pc_radius_m": pc, "caliper_radius_m": caliper, "sphere_radius_m": sphere,
                       "axis_x": axis[0], "axis_y": axis[1], "axis_z": axis[2], "axis_status": "stem_and_base",
                       "status": "ok",
                       "distance_m": float(np.linalg.norm(center))}
                if with_truth:
                    row.update(gt_id=i + 1, gt_radius_m=radius_gt[i], gt_visible_fraction=vis, gt_x_m=center[0],
                               gt_y_m=center[1], gt_z_m=center[2], gt_axis_x=axis_gt[i, 0],
                               gt_axis_y=axis_gt[i, 1], gt_axis_z=axis_gt[i, 2])
                rows.append(row)
                for k, v in zip(cols, (i + 1 + id_offset, f, dist, vis, radius_gt[i], circle, pc, caliper, sphere, rec,
                                       math.degrees(tilt), *axis), strict=True):
                    cols[k].append(v)
            w.write_frame(rows)
    return {k: np.asarray(v) for k, v in cols.items()}


def _stats(err_mm: np.ndarray) -> dict[str, float]:
    return {"n": err_mm.size, "mae_mm": np.abs(err_mm).mean(), "bias_mm": err_mm.mean(),
            "rmse_mm": np.sqrt((err_mm**2).mean()), "within_5mm": (np.abs(err_mm) <= 5).mean(),
            "within_10mm": (np.abs(err_mm) <= 10).mean()}


def _close(got: dict[str, Any], want: dict[str, float]) -> None:
    for k, v in want.items():
        assert got[k] == pytest.approx(v, rel=1e-6, abs=1e-6), k


@pytest.fixture(scope="module")
def truth_report(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("run")
    known = make_run(tmp / "apples.csv")
    result = build_report(tmp / "apples.csv", out_dir=tmp / "report")
    return known, result


def test_accuracy_numbers_match_independent_computation(truth_report) -> None:
    k, result = truth_report
    s = result.summary
    assert result.ok
    assert s["has_ground_truth"]
    assert s["input"]["rows"] == k["id"].size
    errs = {"circle": k["circle"], "circle_pc": k["pc"], "caliper": k["caliper"], "sphere": k["sphere"],
            "recommended": k["rec"]}
    for key, est in errs.items():
        err = 2000.0 * (est - k["gt"])
        _close(s["accuracy"]["all"][key], _stats(err))
        for b, (lo, hi) in zip(s["accuracy"]["distance_bins"], DISTANCE_BINS, strict=True):
            sel = (k["dist"] >= lo) & (k["dist"] < hi)
            assert b["n_rows"] == sel.sum()
            _close(b["methods"][key], _stats(err[sel]))
        for b, (lo, hi) in zip(s["accuracy"]["visibility_bins"], [(0.8, 1.0), (0.5, 0.8), (0.3, 0.5)], strict=True):
            sel = (k["vis"] > lo) & (k["vis"] <= hi)
            _close(b["methods"][key], _stats(err[sel]))
    # The thesis circle carries the -2 mm diameter bias built into the data.
    assert s["accuracy"]["all"]["circle"]["bias_mm"] == pytest.approx(-2.0, abs=0.5)
    # Axis error: the known tilt of each row.
    assert s["accuracy"]["axis"]["all"]["median_deg"] == pytest.approx(np.median(k["angle"]), abs=1e-6)
    assert s["accuracy"]["axis"]["all"]["within_10deg"] == pytest.approx((k["angle"] <= 10).mean())


def test_agreement_band_and_consistency_match(truth_report) -> None:
    k, result = truth_report
    s = result.summary
    d = 2000.0 * (k["circle"] - k["sphere"])
    ba = s["agreement"]["circle_vs_sphere"]
    assert ba["bias_mm"] == pytest.approx(d.mean())
    assert ba["loa_high_mm"] == pytest.approx(d.mean() + 1.96 * d.std(ddof=1))
    diam_cm = 200.0 * k["rec"]
    assert s["overview"]["recommended"]["band_share"] == pytest.approx(((diam_cm >= 6.5) & (diam_cm <= 8.5)).mean())
    assert s["overview"]["circle"]["mean_cm"] == pytest.approx(200.0 * k["circle"].mean())
    # Pooled within-apple SD of the sphere diameters.
    num = den = 0.0
    sds = []
    for i in np.unique(k["id"]):
        v = 2000.0 * k["sphere"][k["id"] == i]
        num += ((v - v.mean()) ** 2).sum()
        den += v.size - 1
        sds.append(v.std(ddof=1))
    assert s["consistency"]["sphere"]["pooled_sd_mm"] == pytest.approx(math.sqrt(num / den))
    assert s["consistency"]["sphere"]["median_sd_mm"] == pytest.approx(np.median(sds))
    assert s["consistency"]["sphere"]["n_apples"] == N_APPLES


def test_outputs_are_self_contained_and_json_has_the_same_numbers(truth_report) -> None:
    _, result = truth_report
    page = result.html_path.read_text()
    assert page.startswith("<!doctype html>")
    # Offline: no external resource of any kind.
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", page)
    assert "url(" not in page
    assert page.count("data:image/png;base64,") >= 7
    assert "not measured by applefit" in page
    assert "83.05 % of 118" in page
    data = json.loads(result.json_path.read_text())
    assert data["headline"]["mae_mm"]["circle"] == pytest.approx(result.summary["accuracy"]["all"]["circle"]["mae_mm"])
    # The MAE shown in the page is the JSON's, rounded.
    assert f"{data['accuracy']['all']['sphere']['mae_mm']:.2f}" in page


def test_cramer_rao_numbers(truth_report) -> None:
    k, result = truth_report
    s = result.summary
    curve = np.asarray(s["crb_curve"]["diameter_sigma_mm"])
    assert np.all(np.diff(curve[::4]) > 0)  # worse farther away
    assert np.all(np.asarray(s["crb_curve"]["diameter_sigma_mm_half_visible"]) > curve)
    # Per bin: the RMS over the bin's rows of each apple's own bound (truth radius, range, visible fraction).
    own = np.array([2000.0 * radius_crb_m(r, d, visible_fraction=v, correlation_length_px=2 * math.sqrt(2))
                    for r, d, v in zip(k["gt"], k["dist"], k["vis"], strict=True)])
    for b, (lo, hi) in zip(s["accuracy"]["distance_bins"], DISTANCE_BINS, strict=True):
        sel = (k["dist"] >= lo) & (k["dist"] < hi)
        assert b["crb_rms_mm"] == pytest.approx(np.sqrt(np.mean(own[sel] ** 2)), rel=0.05)


def test_ground_truth_csv_by_id(tmp_path: Path) -> None:
    k = make_run(tmp_path / "apples.csv", with_truth=False)
    assert not build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r0", plots=False).summary["has_ground_truth"]
    # Caliper diameters (mm) for apples 1..10 only.
    ids = np.arange(1, 11)
    gt_mm = np.array([2000.0 * k["gt"][k["id"] == i][0] for i in ids])
    (tmp_path / "calipers.csv").write_text(
        "apple_id,diameter_mm\n" + "".join(f"{i},{d:.4f}\n" for i, d in zip(ids, gt_mm, strict=True)))
    result = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r1", ground_truth=tmp_path / "calipers.csv",
                          plots=False)
    s = result.summary
    sel = k["id"] <= 10
    lookup = dict(zip(ids.tolist(), gt_mm.tolist(), strict=True))
    err = 2000.0 * k["circle"][sel] - np.array([lookup[i] for i in k["id"][sel].tolist()])
    assert s["ground_truth"]["n_matched_ids"] == 10
    assert s["ground_truth"]["n_matched_rows"] == sel.sum()
    assert s["accuracy"]["all"]["circle"]["mae_mm"] == pytest.approx(np.abs(err).mean(), abs=1e-3)
    assert s["accuracy"]["visibility_bins"] is None
    assert s["accuracy"]["axis"] is None
    assert any("visible fraction" in n for n in s["notes"])


def test_without_truth_shows_agreement_and_says_so(tmp_path: Path) -> None:
    make_run(tmp_path / "apples.csv", with_truth=False)
    result = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r", reference_band_cm=(7.0, 8.0),
                          plots=False)
    s = result.summary
    assert result.ok
    assert s["accuracy"] is None
    assert not s["has_ground_truth"]
    assert any("No ground truth" in n for n in s["notes"])
    page = result.html_path.read_text()
    assert "Accuracy against the ground truth" not in page
    assert "Agreement between methods" in page
    assert "in 7.0-8.0 cm" in page


@pytest.mark.parametrize(("content", "expect"), [
    ("", "empty"),
    ("ID,Timestamp\n1,2\n", "lacks required column"),
    ("ID,Timestamp,X_m,Y_m,Z_m,Radius_cm\n1,0.5,x,0,1,3\n", "line 2, column X_m"),
])
def test_bad_input_gives_a_report_that_says_what_is_missing(tmp_path: Path, content: str, expect: str) -> None:
    (tmp_path / "apples.csv").write_text(content)
    result = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r", plots=False)
    assert not result.ok
    assert expect in result.problems[0]
    page = result.html_path.read_text()
    assert "could not be read" in page
    assert expect in page
    assert json.loads(result.json_path.read_text())["input"]["rows"] == 0


def test_zero_apples_and_unmatched_truth(tmp_path: Path) -> None:
    with ResultsCsvWriter(tmp_path / "apples.csv"):
        pass
    result = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r", plots=False)
    assert result.ok
    assert result.summary["input"]["rows"] == 0
    assert "no apples" in result.html_path.read_text()
    make_run(tmp_path / "b.csv", with_truth=False)
    (tmp_path / "gt.csv").write_text("ID,diameter_cm\n900,7.5\n901,7.1\n")
    result = build_report(tmp_path / "b.csv", out_dir=tmp_path / "r2", ground_truth=tmp_path / "gt.csv",
                          plots=False)
    assert not result.summary["has_ground_truth"]
    assert "matched no apple" in result.html_path.read_text()
    assert "900, 901" in " ".join(result.summary["notes"])


def test_compare_puts_runs_side_by_side(tmp_path: Path) -> None:
    make_run(tmp_path / "a.csv", seed=1, circle_bias_m=-0.002)
    make_run(tmp_path / "b.csv", seed=2, circle_bias_m=-0.006)
    result = build_comparison([("D435 640x480", tmp_path / "a.csv"), ("other params", tmp_path / "b.csv")],
                              out_dir=tmp_path / "cmp", plots=False)
    a = build_report(tmp_path / "a.csv", out_dir=tmp_path / "ra", plots=False).summary
    runs = result.summary["runs"]
    assert [r["label"] for r in runs] == ["D435 640x480", "other params"]
    assert runs[0]["summary"]["accuracy"]["all"]["circle"] == a["accuracy"]["all"]["circle"]
    bias = [r["summary"]["accuracy"]["all"]["circle"]["bias_mm"] for r in runs]
    assert bias[1] < bias[0] - 3
    page = result.html_path.read_text()
    assert "D435 640x480" in page
    assert "other params" in page
    assert "colspan=\"2\"" in page


def _cli(*argv: str) -> tuple[int, str, str]:
    # Plain redirection rather than capsys: a closed capsys stream must not outlive this test in
    # modules that main() imports (a default argument bound to sys.stderr would keep it).
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def test_cli(tmp_path: Path) -> None:
    make_run(tmp_path / "run" / "apples.csv")
    code, out, _ = _cli("report", str(tmp_path / "run"))
    assert code == 0
    assert str(tmp_path / "run" / "report" / "report.html") in out
    assert "diameter MAE mm" in out
    make_run(tmp_path / "b.csv", seed=3)
    code, _, _ = _cli("report", "--compare", str(tmp_path / "run" / "apples.csv"), str(tmp_path / "b.csv"),
                      "--out", str(tmp_path / "cmp"), "--no-band", "--no-plots")
    assert code == 0
    assert (tmp_path / "cmp" / "compare.html").exists()
    (tmp_path / "bad.csv").write_text("")
    code, _, err = _cli("report", str(tmp_path / "bad.csv"), "--out", str(tmp_path / "bad"))
    assert code == 1
    assert "empty" in err
    assert "Traceback" not in err
    assert (tmp_path / "bad" / "report.html").exists()
    assert _cli("report")[0] == 1


def test_report_of_a_synthetic_run_through_the_real_pipeline(tmp_path: Path) -> None:
    # Frames rendered by applefit.synth, measured by estimate_apples with the true masks, written with
    # the results CSV writer: the report's numbers equal those computed here from the estimates and the truth.
    synth = pytest.importorskip("applefit.synth")
    from applefit import estimate_apples
    from applefit.results import estimate_row

    circle, sphere, truth_r, dist = [], [], [], []
    with ResultsCsvWriter(tmp_path / "apples.csv") as w:
        for f, seed in enumerate(range(40, 44)):
            fr = synth.render_frame(seed, shapes=("sphere", "ellipsoid"))
            est = estimate_apples(fr.depth, fr.intrinsics, fr.masks, keypoints=fr.keypoints)
            w.write_frame(estimate_row(a, apple_id=g.apple_id, timestamp_s=f * 0.1, frame=f, score=1.0, gt=g)
                          for a, g in zip(est, fr.apples, strict=True))
            for a, g in zip(est, fr.apples, strict=True):
                circle.append(a.circle_radius)
                sphere.append(a.sphere_radius)
                truth_r.append(g.radius)
                dist.append(float(g.center[2]))
    result = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "report", plots=False)
    s = result.summary
    assert result.ok
    assert s["has_ground_truth"]
    assert s["input"]["rows"] == len(truth_r) > 0
    for key, est_r in (("circle", circle), ("sphere", sphere)):
        err = 2000.0 * (np.asarray(est_r) - np.asarray(truth_r))
        err = err[np.isfinite(err)]
        assert s["accuracy"]["all"][key]["n"] == err.size
        assert s["accuracy"]["all"][key]["mae_mm"] == pytest.approx(np.abs(err).mean(), abs=1e-6)
        assert s["accuracy"]["all"][key]["bias_mm"] == pytest.approx(err.mean(), abs=1e-6)
    d = np.asarray(dist)
    for b, (lo, hi) in zip(s["accuracy"]["distance_bins"], DISTANCE_BINS, strict=True):
        assert b["n_rows"] == int(((d >= lo) & (d < hi)).sum())


def test_report_from_results_mcap_with_truth_from_the_input_bag(tmp_path: Path) -> None:
    # applefit run on a synthetic bag, then the report from its results.mcap with the ground truth
    # taken from the input bag: the numbers equal those of the apples.csv the same run wrote.
    from applefit.synth import write_synthetic_bag

    bag = tmp_path / "row.mcap"
    write_synthetic_bag(bag, frames=6, fps=15, seed=5)
    assert _cli("run", str(bag), "--out", str(tmp_path / "run"), "--masks", "gt", "--quiet", "--no-images")[0] == 0
    from_csv = build_report(tmp_path / "run" / "apples.csv", out_dir=tmp_path / "r_csv", plots=False).summary
    result = build_report(tmp_path / "run" / "results.mcap", out_dir=tmp_path / "r_mcap", ground_truth=bag,
                          plots=False)
    s = result.summary
    assert result.ok
    assert s["input"]["rows"] == from_csv["input"]["rows"] > 0
    assert s["ground_truth"]["n_matched_rows"] == s["input"]["rows"]  # every apple matched to its truth
    for key in ("circle", "sphere", "recommended"):
        assert s["accuracy"]["all"][key]["mae_mm"] == pytest.approx(from_csv["accuracy"]["all"][key]["mae_mm"],
                                                                    rel=1e-6)
    assert s["overview"]["circle_pc"]["n"] == 0  # not carried by AppleArray: said so
    assert any("Perspective-correct circle" in n for n in s["notes"])
    # The input bag is not a results bag: a clear problem, and a page saying so.
    bad = build_report(bag, out_dir=tmp_path / "r_bad", plots=False)
    assert not bad.ok
    assert "no applefit_msgs/msg/AppleArray" in bad.problems[0]


def test_independent_frames_get_no_consistency(tmp_path: Path) -> None:
    # Bench-style data: IDs restart in every frame, so an ID is a different apple in each frame.
    rows = []
    rng = np.random.default_rng(2)
    for f in range(4):
        for i in range(5):
            r = rng.uniform(0.03, 0.045)
            rows.append({"ID": i, "Timestamp": float(f), "X_m": 0.0, "Y_m": 0.0, "Z_m": 1.0, "Radius_cm": 100 * r,
                         "frame": f, "radius_m": r, "sphere_radius_m": r, "circle_radius_m": r,
                         "gt_radius_m": r + 0.001})
    with ResultsCsvWriter(tmp_path / "apples.csv") as w:
        w.write_frame(rows)
    s = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r", plots=False).summary
    assert not s["ids_following_apples"]
    assert s["consistency"]["sphere"]["n_apples"] == 0
    assert any("refer to different true apples" in n for n in s["notes"])
    assert s["accuracy"]["all"]["sphere"]["bias_mm"] == pytest.approx(-2.0)


def test_fit_better_than_the_limit_is_flagged(tmp_path: Path) -> None:
    # Exact sphere radii at 1.2 m: an RMSE of 0 cannot come from D435 depth, so the report says the
    # noise model does not match the data.
    rows = [{"ID": i, "Timestamp": 0.0, "X_m": 0.0, "Y_m": 0.0, "Z_m": 1.2, "Radius_cm": 4.0, "frame": 0,
             "radius_m": 0.04, "sphere_radius_m": 0.04, "gt_radius_m": 0.04, "gt_z_m": 1.2, "gt_x_m": 0.0,
             "gt_y_m": 0.0, "gt_visible_fraction": 1.0}
            for i in range(12)]
    with ResultsCsvWriter(tmp_path / "apples.csv") as w:
        w.write_frame(rows)
    s = build_report(tmp_path / "apples.csv", out_dir=tmp_path / "r", plots=False).summary
    assert any("below the depth-only precision limit in 1.0-1.5 m" in n for n in s["notes"])


def test_the_report_counts_confirmed_apples_and_reads_csvs_without_the_column(tmp_path):
    from applefit.results import COUNT_DEFINITION

    def row(apple_id: int, frame: int, confirmed: int | None, radius_m: float = 0.035) -> dict[str, Any]:
        return {"ID": apple_id, "Timestamp": 100.0 + frame, "X_m": 0.0, "Y_m": 0.0, "Z_m": 0.8,
                "Radius_cm": 100 * radius_m, "radius_m": radius_m, "radius_sigma_m": 0.002, "frame": frame,
                "status": "ok", "confirmed": confirmed}

    # Apple 1 confirmed from its third frame; apple 2 a tentative track of two frames.
    path = tmp_path / "apples.csv"
    with ResultsCsvWriter(path) as w:
        for f in range(5):
            w.write_frame([row(1, f, int(f >= 2))] + ([row(2, f, 0)] if f < 2 else []))
    r = build_report(path, out_dir=tmp_path / "rep", plots=False)
    assert (r.headline["apples_counted"], r.headline["unique_ids"]) == (1, 2)
    assert r.summary["input"]["count_definition"] == COUNT_DEFINITION
    assert [a["ID"] for a in r.summary["per_apple"]["rows"]] == [1]
    # A CSV from before the column (thesis columns only): every ID counts, and the report says so.
    old = tmp_path / "old.csv"
    old.write_text("ID,Timestamp,X_m,Y_m,Z_m,Radius_cm,Theta_rad\n1,100.0,0,0,0.8,3.5,0\n2,100.0,0.1,0,0.8,3.6,0\n"
                   "1,101.0,0,0,0.8,3.4,0\n")
    r = build_report(old, out_dir=tmp_path / "rep_old", plots=False)
    assert r.headline["apples_counted"] == 2
    assert any("no 'confirmed' column" in n for n in r.summary["notes"])


def test_the_report_says_how_often_the_fused_sigma_holds_the_truth(tmp_path):
    def row(apple_id: int, frame: int, radius_m: float) -> dict[str, Any]:
        return {"ID": apple_id, "Timestamp": 100.0 + frame, "X_m": 0.0, "Y_m": 0.0, "Z_m": 0.8,
                "Radius_cm": 100 * radius_m, "radius_m": radius_m, "radius_sigma_m": 0.001, "frame": frame,
                "status": "ok", "confirmed": 1, "gt_id": apple_id, "gt_radius_m": 0.035}

    # Apple 1 measured right in its three frames, apple 2 6 mm wide in every one (a shared error).
    path = tmp_path / "apples.csv"
    with ResultsCsvWriter(path) as w:
        for f in range(3):
            w.write_frame([row(1, f, 0.035 + 0.0002 * (f - 1)), row(2, f, 0.038)])
    r = build_report(path, out_dir=tmp_path / "rep", plots=False)
    err = r.summary["per_apple"]["fusion_errors"]
    assert err["n_apples"] == 2
    assert err["within_1sigma"] == pytest.approx(0.5)
    assert "holds the truth for 50.0 % of them" in r.html_path.read_text(encoding="utf-8")
