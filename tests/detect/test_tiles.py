"""Tiled detection of large images: window grids, the merge of window masks, and the bundled models on
1920x1080 synthetic frames with exact truth."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from applefit.camera import CameraIntrinsics
from applefit.detect import DetectConfig, Detector
from applefit.detect.tiles import (
    WindowMask,
    auto_grid,
    merge_window_masks,
    parse_tiles,
    paste,
    tile_windows,
    window_masks,
)
from applefit.errors import ConfigError
from applefit.pipeline import match_truth
from applefit.synth import Frame, render_frame
from tests.support import BUNDLED_MODELS

needs_models = pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")

#: An Azure Kinect-like 1920x1080 colour camera (the AKFruitData intrinsics, rounded).
KINECT_1080P = CameraIntrinsics(fx=917.1, fy=917.0, cx=957.7, cy=550.8, width=1920, height=1080)
#: Never used for training (MODEL_CARD.md lists the training seeds).
SEEDS = [910_000 + i for i in range(6)]


def test_parse_tiles_accepts_off_auto_and_grids() -> None:
    assert parse_tiles("off") == "off"
    assert parse_tiles(" Auto ") == "auto"
    assert parse_tiles("3x2") == (3, 2)
    for bad in ("3", "0x2", "two", "3x2x1"):
        with pytest.raises(ConfigError, match=r"detect\.tiles"):
            parse_tiles(bad)
    with pytest.raises(ConfigError, match=r"detect\.tiles"):
        DetectConfig(tiles="big")
    with pytest.raises(ConfigError, match="tile_overlap"):
        DetectConfig(tile_overlap=0.8)


@pytest.mark.parametrize(("size", "grid"), [((640, 480), (1, 1)), ((848, 480), (1, 1)), ((1280, 720), (2, 1)),
                                            ((1920, 1080), (3, 2)), ((1080, 1920), (2, 3))])
def test_auto_grid_keeps_each_window_within_the_scale(size: tuple[int, int], grid: tuple[int, int]) -> None:
    width, height = size
    assert auto_grid(width, height, model_px=416, max_scale=2.5, overlap=0.2) == grid
    for x0, y0, x1, y1 in tile_windows(width, height, grid, overlap=0.2):
        assert max(x1 - x0, y1 - y0) <= 2.5 * 416


@pytest.mark.parametrize("grid", [(1, 1), (2, 1), (3, 2), (4, 3)])
def test_windows_cover_the_image_and_overlap_by_the_share(grid: tuple[int, int]) -> None:
    width, height = 1920, 1080
    windows = tile_windows(width, height, grid, overlap=0.2)
    assert len(windows) == grid[0] * grid[1]
    covered = np.zeros((height, width), dtype=bool)
    for x0, y0, x1, y1 in windows:
        assert 0 <= x0 < x1 <= width
        assert 0 <= y0 < y1 <= height
        covered[y0:y1, x0:x1] = True
    assert covered.all()
    xs = sorted({(w[0], w[2]) for w in windows})
    for (a0, a1), (b0, _b1) in itertools.pairwise(xs):
        assert a1 - b0 >= 0.2 * (a1 - a0) - 1  # neighbours share a fifth of a window


def _disc(shape: tuple[int, int], u: float, v: float, r: float) -> np.ndarray:
    vv, uu = np.mgrid[:shape[0], :shape[1]]
    return np.asarray((uu - u) ** 2 + (vv - v) ** 2 <= r * r)


def test_a_mask_cut_by_an_inner_window_edge_gives_way_to_the_whole_one() -> None:
    # Image 200x100, windows [0, 120) and [80, 200): an apple at u = 110 lies wholly in the right window
    # and is cut by the left window's right edge (u = 120), which lies inside the image.
    full = _disc((100, 200), 110, 50, 8)
    left, right = full[:, 0:120], full[:, 80:200]
    cands = window_masks(1, (0, 0), left[None], np.array([0.9]), inner=(False, False, True, False))
    assert cands == []  # cut, although it scores higher
    cands = window_masks(2, (80, 0), right[None], np.array([0.6]), inner=(True, False, False, False))
    assert len(cands) == 1
    np.testing.assert_array_equal(paste(cands, (100, 200))[0], full)
    # Touching the image's own border is not a cut: no other window sees more of that apple.
    edge = _disc((100, 200), 3, 50, 8)[:, 0:120]
    assert len(window_masks(1, (0, 0), edge[None], np.array([0.5]), inner=(False, False, True, False))) == 1


def test_the_same_apple_seen_by_two_windows_is_kept_once_with_the_higher_score() -> None:
    shape = (100, 200)
    a = WindowMask(1, 0, 0.6, 90, 40, _disc(shape, 100, 50, 8)[40:61, 90:111])
    b = WindowMask(2, 3, 0.8, 90, 40, _disc(shape, 101, 50, 8)[40:61, 90:111])
    other = WindowMask(2, 4, 0.5, 130, 40, _disc(shape, 140, 50, 8)[40:61, 130:151])
    kept = merge_window_masks([a, b, other])
    assert [(k.window, k.index) for k in kept] == [(2, 3), (2, 4)]


@pytest.fixture(scope="module")
def large_frames() -> list[Frame]:
    return [render_frame(s, intrinsics=KINECT_1080P, distance_range_m=(1.0, 2.0)) for s in SEEDS]


def _wanted(frame: Frame) -> list[int]:
    """Apples at least half visible with at least 150 visible pixels."""
    visible = frame.masks.sum((1, 2)) / np.maximum(frame.amodal_masks.sum((1, 2)), 1)
    return [i for i in range(len(frame.masks)) if visible[i] >= 0.5 and frame.masks[i].sum() >= 150]


@needs_models
def test_tiles_find_far_apples_in_a_large_image_once_each(large_frames: list[Frame]) -> None:
    # Keypoints from the pose model, whose per-window detections the merge carries over (the keypoint
    # model runs on the merged masks of the whole image).
    tiled = Detector.from_config(threads=1, keypoints="pose")
    whole = Detector.from_config(threads=1, keypoints="pose", tiles="off")
    hits = {"tiled": 0, "whole": 0}
    total = 0
    for frame in large_frames:
        assert len(tiled.windows(frame.rgb.shape[1], frame.rgb.shape[0])) == 3  # whole image + 2x1 at 576 px
        wanted = _wanted(frame)
        total += len(wanted)
        for name, detector in (("tiled", tiled), ("whole", whole)):
            found = detector.detect(frame.rgb)
            pairs = match_truth(frame.masks, found.masks, min_iou=0.5)
            hits[name] += sum(pairs[i] is not None for i in wanted)
            if name == "tiled":
                # One detection per apple: no true apple has two detections lying mostly on it.
                inter = (found.masks[:, None] & frame.masks[None]).sum((2, 3))
                on = inter / np.maximum(found.masks.sum((1, 2))[:, None], 1) >= 0.7
                assert np.all(on.sum(0) <= 1)
                # Keypoints are in image pixels: each matched one is its pose detection's.
                assert found.pose is not None
                assert found.pose.keypoints is not None
                m = found.pose_index >= 0
                raw = found.pose.keypoints[found.pose_index[m]]
                np.testing.assert_allclose(found.keypoints[m][..., :2], raw[..., :2])
    assert total >= 20
    assert hits["tiled"] > hits["whole"]
    assert hits["tiled"] >= 0.9 * total


@needs_models
def test_a_640x480_frame_is_not_tiled(held_out_frames: list[Frame]) -> None:
    tiled, whole = Detector.from_config(threads=1), Detector.from_config(threads=1, tiles="off")
    frame = held_out_frames[0]
    assert tiled.windows(640, 480) == [(0, 0, 640, 480)]
    a, b = tiled.detect(frame.rgb), whole.detect(frame.rgb)
    np.testing.assert_array_equal(a.masks, b.masks)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
