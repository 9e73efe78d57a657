"""FrameProcessor on split detections: an apple seen as two masks is one apple, one row, one ID."""

from __future__ import annotations

import dataclasses

import numpy as np

from applefit.bag import BagReader
from applefit.detect import mask_boxes
from applefit.pipeline import FrameProcessor, GroundTruthMeasure, Measurement
from applefit.pipeline.frame import FrameLike
from applefit.synth import write_synthetic_bag

DETECTOR_BOX_OFFSET = 0.25


class SplitLargest(GroundTruthMeasure):
    """The ground-truth masks, with the largest one cut into a left and a right piece (a branch in front)."""

    def detect(self, frame: FrameLike, *, min_score: float | None = None) -> Measurement:
        found = super().detect(frame, min_score=min_score)
        big = int(np.argmax(found.masks.reshape(len(found.masks), -1).sum(axis=1)))
        mask = found.masks[big]
        cols = np.flatnonzero(mask.any(axis=0))
        mid = int(cols.mean())
        left, right = mask.copy(), mask.copy()
        left[:, mid - 1:] = False
        right[:, : mid + 2] = False
        masks = np.concatenate([found.masks, right[None]])
        masks[big] = left
        # A detector's box is not its mask's pixel extent: shifted a little, to tell the two apart.
        boxes = found.boxes + DETECTOR_BOX_OFFSET
        return dataclasses.replace(
            found, masks=masks, keypoints=np.concatenate([found.keypoints, found.keypoints[[big]]]),
            scores=np.concatenate([found.scores, [0.9]]), boxes=np.concatenate([boxes, boxes[[big]]]),
            truth=[*found.truth, found.truth[big]])


def test_two_pieces_of_one_apple_are_measured_once_with_one_id(tmp_path):
    bag = tmp_path / "row.mcap"
    write_synthetic_bag(bag, frames=6, fps=10, speed_mps=0.1, seed=21)
    processor = FrameProcessor(SplitLargest())
    ids_of_split: set[int] = set()
    for frame in BagReader(bag).frames():
        truth_n = len(GroundTruthMeasure().detect(frame).masks)
        result = processor(frame)
        # One row per true apple: the piece was joined into its apple, not kept as a second one.
        assert len(result.apples) == len(result.ids) == truth_n
        assert len(set(result.ids)) == truth_n
        g = [t.apple_id if t is not None else None for t in result.measurement.truth]
        assert len(set(g)) == len(g)
        split = max(range(truth_n), key=lambda i: int(result.measurement.masks[i].sum()))
        ids_of_split.add(result.ids[split])
        apple, true_apple = result.apples[split], result.measurement.truth[split]
        assert true_apple is not None
        # Measured on the joined mask: close to the true size (a half mask alone is not).
        assert abs(apple.radius - true_apple.radius) < 0.004, (apple.radius, true_apple.radius)
        assert [a.index for a in result.apples] == list(range(truth_n))
        # The joined apple's box is its joined mask's; every other keeps the detector's own.
        boxes = result.measurement.boxes
        np.testing.assert_allclose(boxes[split], mask_boxes(result.measurement.masks[[split]])[0])
        others = [i for i in range(truth_n) if i != split]
        np.testing.assert_allclose(boxes[others], mask_boxes(result.measurement.masks[others]) + DETECTOR_BOX_OFFSET)
    assert len(ids_of_split) == 1
