"""applefit bench real and its AKFruitData reader: real Azure Kinect frames against their own files and calipers.

The data come from ``../shared/data/grap_akfruitdata`` (or ``$APPLEFIT_AKFRUIT_DATA``), else from the
lossless copy in tests/fixtures, so a clone runs them too; they skip only where ``$APPLEFIT_AKFRUIT_DATA``
points at a folder without the data. The bounds are physical (documented sizes and counts, the data set's own
derived table, a loose tolerance on a sphere of known size), not today's numbers.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from applefit.bench import akfruit
from applefit.bench.real import (
    AZURE_KINECT_DEPTH_FX_PX,
    AZURE_KINECT_NOISE,
    SourceResult,
    measure_hand,
    noise_setting,
    sphere_config,
)
from applefit.cli import main
from applefit.errors import InputError
from applefit.geometry.config import GeometryConfig
from applefit.results import read_apples_csv
from tests.support import BUNDLED_MODELS

needs_data = pytest.mark.skipif(not akfruit.available(),
                                reason=f"AKFruitData not found in {akfruit.data_dir()} "
                                       f"(${akfruit.DATA_ENV} points elsewhere?)")

#: What the data set's README documents: 1920x1080 frames, 26 tagged apples and 2 spheres in each.
WIDTH, HEIGHT = 1920, 1080
APPLES_PER_FRAME, SPHERES_PER_FRAME = 26, 2


@pytest.fixture(scope="module")
def frames() -> list[akfruit.AkFruitFrame]:
    return akfruit.load_frames()


# -- without the data -----------------------------------------------------------------------------


def test_data_dir_override(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(akfruit.DATA_ENV, str(tmp_path))
    assert akfruit.data_dir() == tmp_path
    assert akfruit.data_dir(tmp_path / "x") == tmp_path / "x"
    monkeypatch.delenv(akfruit.DATA_ENV)
    expected = akfruit.DEFAULT_DIR if akfruit.available(akfruit.DEFAULT_DIR) else akfruit.CHECKOUT_COPY
    assert akfruit.data_dir() == expected


def test_the_checkout_copy_holds_the_data_set() -> None:
    # The copy ships with the repository; where ../shared has the original, every pixel must be the same.
    assert akfruit.available(akfruit.CHECKOUT_COPY)
    names = akfruit.frame_names(akfruit.CHECKOUT_COPY)
    assert len(names) == 2
    original = akfruit.available(akfruit.DEFAULT_DIR)
    for name in names:
        copy = akfruit.load_frame(name, akfruit.CHECKOUT_COPY)
        assert copy.rgb.shape == (HEIGHT, WIDTH, 3)
        assert copy.depth_mm.dtype == np.uint16
        if original:
            data = akfruit.load_frame(name, akfruit.DEFAULT_DIR)
            assert np.array_equal(copy.rgb, data.rgb)
            assert np.array_equal(copy.depth_mm, data.depth_mm)
            assert np.array_equal(copy.masks(), data.masks())


def test_missing_folder_is_an_input_error(tmp_path: Path) -> None:
    assert not akfruit.available(tmp_path)
    with pytest.raises(InputError, match="frames folder not found"):
        akfruit.load_frames(tmp_path)
    code = main(["bench", "real", "--source", "hand", "--data", str(tmp_path)])
    assert code == 1


def test_azure_kinect_noise_follows_the_specification() -> None:
    # The published bound (17 mm) at the far end of the NFOV unbinned range (3.86 m), square law below it.
    assert AZURE_KINECT_NOISE.sigma_z_m(3.86) == pytest.approx(0.017)
    assert AZURE_KINECT_NOISE.sigma_z_m(1.93) == pytest.approx(0.017 / 4)
    cfg, text = noise_setting(GeometryConfig(), "azure-kinect")
    assert cfg.noise.sigma_z_m(2.0) == pytest.approx(AZURE_KINECT_NOISE.sigma_z_m(2.0))
    assert "Azure Kinect" in text
    same, text = noise_setting(GeometryConfig(), "config")
    assert same == GeometryConfig()
    assert "stereo" in text


def test_azure_kinect_masks_are_eroded_by_its_native_depth_pixels() -> None:
    # 640 depth pixels across the NFOV unbinned 75 degrees (the specification); the frames' colour fx (README).
    assert math.degrees(2 * math.atan(320 / AZURE_KINECT_DEPTH_FX_PX)) == pytest.approx(75.0)
    colour_fx = 917.123
    cfg, text = noise_setting(GeometryConfig(), "azure-kinect", colour_fx_px=colour_fx)
    assert cfg.edge_erode_px == round(colour_fx / AZURE_KINECT_DEPTH_FX_PX) == 2
    assert "one depth pixel is 2.2 colour pixels" in text
    assert noise_setting(GeometryConfig(edge_erode_px=0), "azure-kinect", colour_fx_px=colour_fx)[0].edge_erode_px == 0
    assert noise_setting(GeometryConfig(), "azure-kinect")[0].edge_erode_px == GeometryConfig().edge_erode_px
    assert noise_setting(GeometryConfig(), "config", colour_fx_px=colour_fx)[0] == GeometryConfig()


# -- the reader -----------------------------------------------------------------------------------


@needs_data
def test_frames_load_with_documented_sizes(frames: list[akfruit.AkFruitFrame]) -> None:
    assert len(frames) == 2
    for f in frames:
        assert f.rgb.shape == (HEIGHT, WIDTH, 3)
        assert f.rgb.dtype == np.uint8
        assert f.depth_mm.shape == (HEIGHT, WIDTH)
        assert f.depth_mm.dtype == np.uint16
        assert f.intrinsics.shape == (HEIGHT, WIDTH)
        # Orchard depth in millimetres: the apples hang 1-2 m away, nothing is kilometres off.
        valid = f.depth_mm[f.depth_mm > 0]
        assert 0.05 < valid.size / f.depth_mm.size < 0.95
        assert 300 < float(np.median(valid)) < 10_000
        assert math.isfinite(f.stamp_s)


@needs_data
def test_object_counts_and_truth(frames: list[akfruit.AkFruitFrame]) -> None:
    assert sum(len(f.apples) for f in frames) == 2 * APPLES_PER_FRAME
    for f in frames:
        assert len(f.apples) == APPLES_PER_FRAME
        assert sorted(o.diameter_mm for o in f.spheres) == [60.0, 120.0]
        assert all(40.0 < o.diameter_mm < 110.0 for o in f.apples)
        assert len({o.fruit_id for o in f.apples}) == APPLES_PER_FRAME
    # One scene shot twice: the same tagged apples, with the same measurements and flags.
    first, second = ({o.fruit_id: (o.diameter_mm, o.occluded) for o in f.apples} for f in frames)
    assert first == second


@needs_data
def test_masks_are_inside_their_boxes_with_depth(frames: list[akfruit.AkFruitFrame]) -> None:
    fractions = []
    for f in frames:
        for o in f.objects:
            x0, y0, x1, y1 = o.box_xyxy
            assert o.mask.dtype == bool
            assert o.mask.shape == (HEIGHT, WIDTH)
            inside = int(o.mask[y0:y1, x0:x1].sum())
            assert inside > 0, o.fruit_id
            assert inside == int(o.mask.sum()), o.fruit_id
            fractions.append(np.count_nonzero(f.depth_mm[o.mask]) / inside)
    # Depth covers part of the colour image only; the labelled fruit lie inside it, mostly valid.
    assert min(fractions) > 0
    assert np.mean(np.array(fractions) > 0.5) >= 0.9


@needs_data
def test_reader_agrees_with_the_joined_table(frames: list[akfruit.AkFruitFrame]) -> None:
    # per_box_gt_JOINED.csv is the data set's own derived table: mask pixels, valid depth and median
    # depth inside mask AND box, and each box's fruit measurements.
    path = akfruit.data_dir() / "ground_truth" / "per_box_gt_JOINED.csv"
    if not path.is_file():
        pytest.skip(f"{path} absent")
    with path.open(newline="") as fh:
        joined = {(r["frame"], r["fruit_id"]): r for r in csv.DictReader(fh)}
    seen = 0
    for f in frames:
        for o in f.objects:
            r = joined[(f.name, o.fruit_id)]
            z = f.depth_mm[o.mask]
            z = z[z > 0]
            assert int(o.mask.sum()) == int(r["mask_px_in_box"])
            assert z.size == int(r["depth_valid_px_in_mask"])
            assert abs(float(np.median(z)) - float(r["depth_med_mm"])) <= 1.0
            assert o.diameter_mm == pytest.approx(float(r["caliber_mm"]))
            assert o.occluded == (r["occluded"] == "YES")
            assert o.box_xywh == tuple(int(r[k]) for k in "xywh")
            seen += 1
    assert seen == len(joined)


@needs_data
def test_colour_is_rgb(frames: list[akfruit.AkFruitFrame]) -> None:
    # The tagged apples are red: in RGB order the first channel dominates inside their masks.
    for f in frames:
        pixels = f.rgb[f.masks(f.apples).any(axis=0)].astype(float)
        assert pixels[:, 0].mean() > pixels[:, 1].mean() + 20


@needs_data
def test_missing_file_is_an_input_error(frames: list[akfruit.AkFruitFrame], tmp_path: Path) -> None:
    root = akfruit.data_dir()
    for sub in ("frames", "ground_truth"):
        (tmp_path / sub).mkdir()
        for p in (root / sub).iterdir():
            if not p.name.endswith(akfruit.DEPTH_SUFFIXES):
                os.symlink(p, tmp_path / sub / p.name)
    with pytest.raises(InputError, match=r"_D\.mat"):
        akfruit.load_frame(frames[0].name, tmp_path)


# -- the geometry and the bench -------------------------------------------------------------------


@needs_data
def test_hand_mask_geometry(frames: list[akfruit.AkFruitFrame]) -> None:
    cfg, _ = noise_setting(GeometryConfig(), "azure-kinect", colour_fx_px=frames[0].intrinsics.fx)
    result = measure_hand(frames, cfg)
    apples = result.apples
    assert len(apples) == 2 * APPLES_PER_FRAME
    diameters = np.array([v.diameter_mm("radius") for v in apples])
    assert np.mean(np.isfinite(diameters)) >= 0.9
    # Physical: apples are a few centimetres across, whatever the method's error.
    finite = diameters[np.isfinite(diameters)]
    assert np.all((finite > 30) & (finite < 130))
    for v in result.spheres:
        if v.obj.diameter_mm == 120.0:
            # The big sphere's outline is 60-90 px across at this range: a loose 10 % is physical scale.
            assert abs(v.diameter_mm("radius") / 120.0 - 1) < 0.10, v.frame_name
    # Every estimate, the spheres' measured again with their own settings too, names its mask in the frame.
    for f, frame in enumerate(frames):
        assert [v.est.index for v in result.views if v.frame == f and v.est is not None] == list(
            range(len(frame.objects)))


def test_the_big_sphere_is_measured_not_held_at_the_apples_radius_prior(frames: list[akfruit.AkFruitFrame]) -> None:
    cfg, _ = noise_setting(GeometryConfig(radius_max_m=0.06), "azure-kinect", colour_fx_px=frames[0].intrinsics.fx)
    # 60 mm is the apples' upper radius: the 120 mm sphere sits on it, so the bench widens it for the spheres.
    assert sphere_config(cfg, frames).radius_max_m > 0.06
    assert sphere_config(cfg, frames[:0]) is cfg
    result = measure_hand(frames, cfg)
    held = [v for v in result.spheres if v.est is None or "held at its bound" in v.est.method_reason]
    assert not held, [v.frame_name for v in held]
    big = [v.diameter_mm("radius") for v in result.spheres if v.obj.diameter_mm == 120.0]
    # Measured, so not exactly the bound 120.0 mm that the apples' prior would give.
    assert len(big) == 2
    assert all(abs(d - 120.0) > 0.05 for d in big)


@pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")
def test_tiles_let_the_bundled_models_find_the_labelled_apples(frames: list[akfruit.AkFruitFrame]) -> None:
    # 1920x1080 frames with apples 30-90 px across: letterboxed whole to the 576 px model they shrink 3.3
    # times. The bound is issue 12's target (recall 0.80 at mask IoU 0.5), not a measured value.
    from applefit.detect import Detector
    from applefit.pipeline import match_truth

    found = {}
    for tiles in ("auto", "off"):
        detector = Detector.from_config(threads=1, tiles=tiles)
        hits = 0
        for frame in frames:
            # auto at the bundled 576 px model: the whole image and 2x1 windows (3x2 at 416 px)
            assert len(detector.windows(WIDTH, HEIGHT)) == (3 if tiles == "auto" else 1)
            pairs = match_truth(frame.masks(), detector.detect(frame.rgb).masks, min_iou=0.5)
            hits += sum(pairs[i] is not None for i, o in enumerate(frame.objects) if not o.is_sphere)
        found[tiles] = hits / (len(frames) * APPLES_PER_FRAME)
    assert found["auto"] >= 0.80
    assert found["auto"] > found["off"]


@needs_data
def test_bench_real_writes_csv_and_json(tmp_path: Path) -> None:
    out_csv, out_json = tmp_path / "real.csv", tmp_path / "real.json"
    sources = "both" if BUNDLED_MODELS else "hand"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["bench", "real", "--source", sources, "--csv", str(out_csv), "--json", str(out_json),
                     "--verbose"])
    assert code == 0
    text = buf.getvalue()
    assert "depth noise: Azure Kinect" in text
    assert "BALL_120" in text
    data = json.loads(out_json.read_text())
    hand = data["sources"]["hand"]
    assert hand["apple_views"] == 2 * APPLES_PER_FRAME
    assert len(hand["spheres"]) == 2 * SPHERES_PER_FRAME
    assert hand["errors_mm"]["all"]["views"] == 2 * APPLES_PER_FRAME
    assert {"circle", "circle_pc", "caliper", "sphere", "recommended"} <= set(hand["errors_mm"]["all"])
    # Hand-drawn masks, declared exact: most are refuted by their colour edges (and the bench says how many).
    assert 0.8 * len(hand["views"]) <= hand["refuted_exact_masks"] <= len(hand["views"])
    assert "masks declared exact that their colour edges refute" in text
    assert data["noise"]["choice"] == "azure-kinect"
    table = read_apples_csv(out_csv)
    assert len(table) == 2 * APPLES_PER_FRAME
    assert np.all(np.isfinite(table["gt_radius_m"]))
    assert np.all(table["ID"] == table["gt_id"])
    if BUNDLED_MODELS:
        model = data["sources"]["model"]
        assert 0 < model["found"] <= model["apple_views"]
        assert 0.5 <= model["median_iou"] <= 1.0
        assert len(read_apples_csv(tmp_path / "real_model.csv")) == model["found"]


def _bench_json(tmp_path: Path, *args: str) -> dict[str, Any]:
    out = tmp_path / f"real_{len(list(tmp_path.iterdir()))}.json"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["bench", "real", "--json", str(out), *args]) == 0
    data: dict[str, Any] = json.loads(out.read_text())
    return data


def test_bench_real_reports_the_spread_over_random_draws(tmp_path: Path) -> None:
    """--draws 3: the hand masks measured with geometry.seed 0, 1, 2. The thesis circle draws nothing at random,
    so its MAE is the same in each; the sphere fit does, and the first draw is the bench's own run."""
    data = _bench_json(tmp_path, "--source", "hand", "--draws", "3")
    hand = data["sources"]["hand"]
    draws = hand["draws"]
    assert draws["seeds"] == [0, 1, 2]
    assert len(set(draws["mae_mm"]["circle"])) == 1
    assert draws["mae_mm"]["recommended"][0] == pytest.approx(hand["errors_mm"]["all"]["recommended"]["mae"])
    assert draws["mae_mm"]["sphere"][0] == pytest.approx(hand["errors_mm"]["all"]["sphere"]["mae"])
    assert draws["mae_mean_mm"]["sphere"] == pytest.approx(float(np.mean(draws["mae_mm"]["sphere"])))
    assert 0 < draws["sphere_range_mm"]["views"] <= 2 * APPLES_PER_FRAME
    assert draws["sphere_range_mm"]["max"] > 0.0  # the seed reaches the fit


def test_bench_real_refuses_draws_it_cannot_make(tmp_path: Path) -> None:
    for args, message in ((["--draws", "0"], "--draws must be at least 1"),
                          (["--draws", "2", "--source", "model"], "--draws measures the hand masks")):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            assert main(["bench", "real", "--data", str(tmp_path), *args]) == 1
        assert message in err.getvalue()


@needs_data
def test_hand_masks_taken_as_exact_do_not_read_the_degraded_colour(tmp_path: Path) -> None:
    """--colour reaches the frames; an exact mask, the check of its declaration off, is not refined, so
    the hand masks' sizes stay as they were."""
    trusted = tmp_path / "trusted.yaml"
    trusted.write_text("geometry: {exact_mask_max_scatter_px: 0.0}\n")
    plain = _bench_json(tmp_path, "--source", "hand", "--config", str(trusted))
    blurred = _bench_json(tmp_path, "--source", "hand", "--colour", "blur9", "--config", str(trusted))
    assert plain["colour"] is None
    assert blurred["colour"] == "blur9"
    sizes = [{k: v for k, v in run["sources"]["hand"].items() if k != "time_s"}
             for run in (plain, blurred)]
    assert sizes[1] == sizes[0]


@needs_data
def test_hand_drawn_masks_are_found_approximate_and_measured_as_such(frames: list[akfruit.AkFruitFrame]) -> None:
    """The hand masks come declared exact (the geometry's default). Their colour edges scatter about their
    outlines as a detector's do, so most are measured as approximate masks, and better than with the
    declaration trusted (the bound is the trusted reading, not a measured value)."""
    results = {}
    for limit in (0.0, GeometryConfig().exact_mask_max_scatter_px):
        cfg, _ = noise_setting(GeometryConfig(exact_mask_max_scatter_px=limit), "azure-kinect",
                               colour_fx_px=frames[0].intrinsics.fx)
        results[limit] = measure_hand(frames, cfg)
    checked, trusted = results[GeometryConfig().exact_mask_max_scatter_px], results[0.0]
    def reasons(result: SourceResult) -> list[str]:
        return [v.est.method_reason for v in result.apples if v.est is not None]

    assert len(reasons(checked)) == len(checked.apples)
    assert sum("mask declared exact, but" in r for r in reasons(checked)) >= 0.8 * len(checked.apples)
    assert not [r for r in reasons(trusted) if "declared exact" in r]

    def mae(result: SourceResult) -> float:
        return float(np.nanmean(np.abs([v.error_mm("radius") for v in result.apples])))

    assert mae(checked) < mae(trusted)


def test_an_unknown_colour_degradation_is_refused_before_loading(tmp_path: Path) -> None:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["bench", "real", "--source", "hand", "--data", str(tmp_path), "--colour", "sepia"]) == 1
    assert "unknown colour degradation 'sepia'" in err.getvalue()


@needs_data
def test_report_reads_the_bench_csv(tmp_path: Path) -> None:
    from applefit.report import build_report

    out_csv = tmp_path / "real.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["bench", "real", "--source", "hand", "--csv", str(out_csv)]) == 0
    result = build_report(out_csv, out_dir=tmp_path / "report", plots=False)
    assert result.ok, result.problems
    assert (tmp_path / "report" / "report.html").is_file()
