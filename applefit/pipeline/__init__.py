"""The per-frame chain: one RGB-D frame -> detected, measured and tracked apples.

Every path through applefit measures a frame here: ``applefit demo``, the benchmarks,
``applefit run`` and the ROS node.

- :class:`Pipeline` (a :class:`Measure`): the detection models (:mod:`applefit.detect`),
  duplicate masks dropped (:func:`duplicate_masks`), pixels two masks claim given to one
  (:func:`split_overlaps`), then :func:`applefit.estimate_apples`; detections that are pieces of
  one apple (a leaf across it) measured once on their joined mask (:func:`join_pieces`).
  ``Pipeline.from_config().process(rgb, depth, K)`` measures one frame given as arrays.
- :class:`GroundTruthMeasure`: the masks and keypoints of a synthetic bag's ground truth
  (the geometry alone); :func:`make_measure` picks one by :class:`MeasureMode`.
- :class:`FrameProcessor`: measure + track (apple IDs), giving a :class:`FrameResult`.
- :func:`run_bag`: ``applefit run``, a whole bag to CSV, images and ``results.mcap``;
  :func:`detect_ahead` its detection of the next frames while one is measured.

Quick use::

    from applefit.pipeline import Pipeline
    pipeline = Pipeline.from_config()             # bundled models; or Pipeline.from_config("my_params.yaml")
    found = pipeline.process(rgb, depth, K)       # rgb (H, W, 3) uint8 RGB, depth aligned to it
    found.apples, found.masks, found.keypoints, found.scores, found.boxes
"""

from applefit.pipeline.ahead import DETECT_WORKERS, detect_ahead, one_blas_thread
from applefit.pipeline.duplicates import duplicate_masks
from applefit.pipeline.frame import FrameLike, RGBDFrame
from applefit.pipeline.measure import (
                                       MODES,
                                       GroundTruthMeasure,
                                       Measure,
                                       Measurement,
                                       MeasureMode,
                                       Pipeline,
                                       make_measure,
)
from applefit.pipeline.overlaps import split_overlaps
from applefit.pipeline.pieces import join_pieces, piece_groups
from applefit.pipeline.processor import FrameProcessor, FrameResult
from applefit.pipeline.run import RESULTS_TOPIC, RunSummary, run_bag
from applefit.pipeline.truth import match_truth

__all__ = [
    "DETECT_WORKERS",
    "MODES",
    "RESULTS_TOPIC",
    "FrameLike",
    "FrameProcessor",
    "FrameResult",
    "GroundTruthMeasure",
    "Measure",
    "MeasureMode",
    "Measurement",
    "Pipeline",
    "RGBDFrame",
    "RunSummary",
    "detect_ahead",
    "duplicate_masks",
    "join_pieces",
    "make_measure",
    "match_truth",
    "one_blas_thread",
    "piece_groups",
    "run_bag",
    "split_overlaps",
]
