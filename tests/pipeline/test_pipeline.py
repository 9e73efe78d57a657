"""Pipeline.process: the bundled models and the geometry on held-out synthetic frames."""

from __future__ import annotations

import numpy as np
import pytest

from applefit.camera import D435_640x480
from applefit.errors import InputError
from applefit.geometry.cloud import depth_to_metres
from applefit.pipeline import Pipeline, RGBDFrame, duplicate_masks, split_overlaps
from applefit.synth import Frame


def test_process_returns_one_result_per_mask(pipeline: Pipeline, held_out_frames: list[Frame]) -> None:
    f = held_out_frames[0]
    res = pipeline.process(f.rgb, f.depth, f.intrinsics)
    n = len(res.apples)
    assert n >= 1
    assert res.masks.shape == (n, 480, 640)
    assert res.masks.dtype == bool
    assert res.keypoints.shape == (n, 3, 3)
    assert res.scores.shape == (n,)
    assert res.boxes.shape == (n, 4)
    assert [a.index for a in res.apples] == list(range(n))
    # No two kept masks are duplicates of one apple.
    assert duplicate_masks(res.masks, res.scores).all()


def test_process_drops_duplicate_masks_of_the_detector(pipeline: Pipeline, held_out_frames: list[Frame]) -> None:
    """process() measures the detector's masks minus the duplicates, overlaps split, in the detector's order."""
    for f in held_out_frames:
        found = pipeline.detector.detect(f.rgb)
        depth_m = depth_to_metres(f.depth, f.depth_scale)
        keep = duplicate_masks(found.masks, found.scores, max_covered=pipeline.max_covered, depth_m=depth_m)
        res = pipeline.process(f.rgb, f.depth, f.intrinsics, depth_scale=f.depth_scale)
        assert np.array_equal(res.scores, found.scores[keep])
        assert np.array_equal(res.masks, split_overlaps(found.masks[keep], found.scores[keep], depth_m=depth_m,
                                                        image=f.rgb))
        # Every kept mask is the detector's, less the pixels another one took.
        assert not (res.masks & ~found.masks[keep]).any()


def test_process_and_measure_are_one_chain(pipeline: Pipeline, held_out_frames: list[Frame]) -> None:
    f = held_out_frames[1]
    a = pipeline.process(f.rgb, f.depth, f.intrinsics)
    b = pipeline.measure(RGBDFrame(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics))
    assert len(a.apples) == len(b.apples) >= 1
    assert np.array_equal([x.radius for x in a.apples], [y.radius for y in b.apples], equal_nan=True)


def test_estimate_leaves_the_detections_it_is_given_as_they_were(pipeline: Pipeline,
                                                                   held_out_frames: list[Frame]) -> None:
    f = held_out_frames[0]
    frame = RGBDFrame(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics)
    found = pipeline.detect(frame)
    first = pipeline.estimate(frame, found)
    assert found.apples == []
    assert len(first.apples) == len(found) >= 1
    # Measured again (another geometry, a benchmark), the first result stands.
    radii = [a.radius for a in first.apples]
    again = pipeline.estimate(frame, found)
    assert again is not first
    assert [a.radius for a in first.apples] == radii
    assert np.array_equal([a.radius for a in again.apples], radii, equal_nan=True)


def test_empty_scene_gives_no_apples(pipeline: Pipeline) -> None:
    sky = np.zeros((480, 640, 3), np.uint8)
    sky[:] = (200, 215, 230)
    res = pipeline.process(sky, np.zeros((480, 640), np.uint16), D435_640x480)
    assert res.apples == []
    assert res.masks.shape == (0, 480, 640)
    assert res.keypoints.shape == (0, 3, 3)


def test_bad_inputs_raise_input_errors(pipeline: Pipeline) -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.zeros((480, 640), np.uint16)
    with pytest.raises(InputError, match="uint8"):
        pipeline.process(rgb.astype(np.float32), depth, D435_640x480)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        pipeline.process(rgb[..., 0], depth, D435_640x480)
    with pytest.raises(InputError, match="depth shape"):
        pipeline.process(rgb, depth[:240], D435_640x480)
    with pytest.raises(InputError, match="intrinsics"):
        pipeline.process(rgb[:240, :320], depth[:240, :320], D435_640x480)


def test_the_pipeline_lifts_its_models_keypoints_as_noisy_ones() -> None:
    """The detector's keypoint error replaces the geometry's exact-keypoint default, as its mask sigma does."""
    pipe = Pipeline.from_config(None)
    assert pipe.geometry.keypoint_sigma_r == pipe.detector.config.keypoint_sigma_r > 0
    assert pipe.geometry.mask_edge_sigma_px == pipe.detector.config.mask_edge_sigma_px
