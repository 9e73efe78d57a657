"""Pipeline.estimate joins the pieces of one apple: a leaf across it must not make two apples of it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from applefit.detect import mask_boxes
from applefit.pipeline import Measurement, Pipeline, RGBDFrame
from applefit.pipeline.pieces import join_pieces, piece_groups
from applefit.synth import Frame, render_frame

# A frame whose largest apple is wholly visible, away from the border, with neighbours in its cluster.
SEED = 7


def _split_frame() -> tuple[Frame, RGBDFrame, Measurement, int]:
    """The frame's true masks with the largest wholly visible apple cut in two by a 4 px band (a twig in front)."""
    f = render_frame(SEED)
    areas = f.masks.reshape(len(f.masks), -1).sum(axis=1)
    whole = [i for i, a in enumerate(f.apples) if a.visible_fraction > 0.95]
    assert whole, "the frame has no wholly visible apple"
    big = max(whole, key=lambda i: areas[i])
    cols = np.flatnonzero(f.masks[big].any(axis=0))
    mid = int(cols.mean())
    left, right = f.masks[big].copy(), f.masks[big].copy()
    left[:, mid - 2:] = False
    right[:, : mid + 2] = False
    masks = np.concatenate([f.masks, right[None]])
    masks[big] = left
    n = len(masks)
    found = Measurement([], masks, np.zeros((n, 3, 3)), np.linspace(0.9, 0.5, n), mask_boxes(masks))
    frame = RGBDFrame(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics, depth_scale=f.depth_scale)
    return f, frame, found, big


def test_the_two_pieces_of_one_apple_are_measured_once_on_their_joined_mask(pipeline: Pipeline) -> None:
    f, frame, found, big = _split_frame()
    out = pipeline.estimate(frame, found)
    # One apple per true apple: only the piece was joined; touching neighbours stay apart.
    assert len(out.apples) == len(f.apples) >= 2
    assert [a.index for a in out.apples] == list(range(len(out.apples)))
    joined = found.masks[big] | found.masks[-1]
    assert np.array_equal(out.masks[big], joined)
    np.testing.assert_array_equal(out.boxes[big], mask_boxes(joined[None])[0])
    # The joined apple keeps its head's score; its size is the whole apple's.
    assert out.scores[big] == found.scores[big]
    assert abs(out.apples[big].radius - f.apples[big].radius) < 0.003, (out.apples[big].radius, f.apples[big].radius)
    # The other apples are measured as they were.
    others = [i for i in range(len(f.apples)) if i != big]
    assert np.array_equal(out.masks[others], found.masks[others])


def test_without_joining_the_pieces_stay_two_apples_each_measured_apart(pipeline: Pipeline, tmp_path: Path) -> None:
    f, frame, found, big = _split_frame()
    params = tmp_path / "params.yaml"
    params.write_text("detect:\n  join_pieces: false\n")
    apart = Pipeline.from_config(params).estimate(frame, found)
    assert len(apart.apples) == len(f.apples) + 1
    zero = Pipeline(pipeline.detector, geometry=pipeline.geometry, join_radius_factor=0.0).estimate(frame, found)
    assert np.array_equal([a.radius for a in zero.apples], [a.radius for a in apart.apples], equal_nan=True)
    # Their fitted centers lie within the apple's radius of each other: what piece_groups joins on.
    parent = piece_groups(apart, factor=1.0)
    assert parent[-1] == big
    assert parent[big] == big
    assert (parent[:-1] == np.arange(len(f.apples))).all()


def test_join_pieces_keeps_the_measurement_when_nothing_is_a_piece(pipeline: Pipeline) -> None:
    f = render_frame(SEED)
    frame = RGBDFrame(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics, depth_scale=f.depth_scale)
    n = len(f.masks)
    found = Measurement([], f.masks, np.zeros((n, 3, 3)), np.full(n, 0.8), mask_boxes(f.masks))
    measured = pipeline.estimate(frame, found)
    same, kept = join_pieces(frame, measured, np.arange(n), pipeline.estimate)
    assert same is measured
    assert kept.all()


def test_a_negative_join_factor_is_refused(pipeline: Pipeline) -> None:
    from applefit.errors import InputError

    with pytest.raises(InputError, match="join_radius_factor"):
        Pipeline(pipeline.detector, join_radius_factor=-1.0)
