"""Pieces of one apple: detections of one frame that are parts of one apple, joined into one.

A leaf or a branch across an apple can cut its visible part in two, and the detector may then
find each piece on its own. Measured apart, each piece gives a fraction of the apple's outline
and a box that matches neither the apple nor anything else. Their spheres do coincide: the 3D
centers of two pieces of one apple lie within its radius of each other, while two different
apples' centers are at least the sum of their radii apart (visible masks do not overlap).
:func:`applefit.track.split_groups` finds such groups; :func:`join_pieces` measures each group
once, on the union of its masks.

:class:`~applefit.pipeline.Pipeline` joins the pieces of every frame it measures
(``join_radius_factor``); the tracker's own merge (``tracker.merge_radius_factor``) is the same
rule, for a measure that does not join them itself.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from applefit.detect import mask_boxes
from applefit.pipeline.frame import FrameLike
from applefit.track import split_groups

if TYPE_CHECKING:  # measure.py imports this module
    from applefit.pipeline.measure import Measurement

Estimate = Callable[[FrameLike, "Measurement"], "Measurement"]


def piece_groups(found: Measurement, *, factor: float) -> np.ndarray:
    """For each measured apple of ``found`` the index of the apple it is a piece of (itself if none)."""
    centers = np.array([a.center for a in found.apples], dtype=float).reshape(-1, 3)
    radii = np.array([a.radius for a in found.apples], dtype=float)
    return split_groups(centers, radii, np.asarray(found.scores, dtype=float), factor=factor)


def join_pieces(frame: FrameLike, found: Measurement, parent: np.ndarray,
                estimate: Estimate) -> tuple[Measurement, np.ndarray]:
    """``found`` with each group of pieces (``parent``, as :func:`piece_groups`) measured once on its joined mask.

    The group's head (``parent[j] == j``) keeps its score, keypoints and ground-truth match; its
    mask becomes the union of the group's and its box that mask's (the joined mask is no
    detector's); ``estimate`` measures it again. Returns the measurement without the other
    members, in order, and the (N,) bool of the detections kept.
    """
    parent = np.asarray(parent)
    n = len(found.masks)
    keep = parent == np.arange(n)
    if keep.all():
        return found, keep
    masks, boxes = found.masks.copy(), found.boxes.copy()
    apples = list(found.apples)
    has_truth = len(found.truth) == n
    for head in np.unique(parent[~keep]):
        masks[head] = found.masks[parent == head].any(axis=0)
        boxes[head] = mask_boxes(masks[head][None])[0]
        one = dataclasses.replace(found, apples=[], masks=masks[head][None], keypoints=found.keypoints[[head]],
                                  scores=found.scores[[head]], boxes=boxes[[head]],
                                  truth=[found.truth[head]] if has_truth else [])
        apples[head] = estimate(frame, one).apples[0]
    return dataclasses.replace(found, apples=apples, masks=masks, boxes=boxes).select(keep), keep
