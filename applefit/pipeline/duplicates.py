"""Duplicate detections: two masks of one apple."""

from __future__ import annotations

import numpy as np

#: Below this many valid depth pixels (on the half-resolution grid) a region's depth is not read.
MIN_DEPTH_SAMPLES = 8


def coarse_overlaps(masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, P) masks on every other pixel in each direction as float32, and (N, N) pixels shared (diagonal: areas).

    A quarter of the pixels is ample for overlap shares; one matrix product gives every pair.
    """
    flat = np.asarray(masks, bool)[:, ::2, ::2].reshape(len(masks), -1).astype(np.float32)
    return flat, flat @ flat.T


def duplicate_masks(masks: np.ndarray, scores: np.ndarray, *, max_covered: float = 0.7,
                    depth_m: np.ndarray | None = None, max_depth_step_m: float = 0.06) -> np.ndarray:
    """Boolean keep-mask: of two masks where the smaller lies mostly inside the other, keep the higher-scoring.

    Visible masks of different apples never overlap (the nearer one hides the other),
    so a mask whose share ``max_covered`` or more lies inside another is the same apple
    detected twice. A detector's mask can break that rule: drawn over an apple and the one
    behind it, it covers the hidden apple's own mask. With ``depth_m`` ((H, W) metres,
    NaN or 0 where invalid) such a pair is told apart: where the rest of the larger mask is
    most of it and the overlap lies farther than that rest by more than ``max_depth_step_m``
    (median depths; about an apple's radius, more than one apple's visible surface spans),
    both masks are kept. A rest farther away is background the larger mask leaked onto, a
    small rest nearer a leaf's edge drawn into it: a duplicate still.
    """
    n = len(masks)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    scores = np.asarray(scores, float)
    flat, inter = coarse_overlaps(masks)
    area = np.maximum(np.diag(inter), 1.0)
    z: np.ndarray | None = None
    for i in np.argsort(-scores):  # over masks (a few dozen at most), highest score first
        if not keep[i]:
            continue
        covered = inter[i] / np.minimum(area, area[i])  # share of the smaller mask inside the other
        dup = (covered >= max_covered) & keep & (scores <= scores[i])
        dup[i] = False
        if depth_m is not None and dup.any():
            if z is None:  # the same grid as the masks', read only where a pair needs it
                z = np.nan_to_num(np.asarray(depth_m)[::2, ::2].astype(np.float32), nan=0.0).reshape(-1)
            for j in np.flatnonzero(dup):
                dup[j] = not _behind(flat[i] > 0, flat[j] > 0, z, max_step_m=max_depth_step_m)
        keep &= ~dup
    return keep


def _behind(a: np.ndarray, b: np.ndarray, z: np.ndarray, *, max_step_m: float) -> bool:
    """Whether the overlap of flat masks ``a`` and ``b`` lies behind the rest of the larger one."""
    larger, smaller = (a, b) if a.sum() >= b.sum() else (b, a)
    valid = z > 0
    overlap = z[larger & smaller & valid]
    rest = z[larger & ~smaller & valid]
    # The larger mask must be mostly the nearer object: a sliver of a leaf in front is the same apple's mask.
    if len(overlap) < MIN_DEPTH_SAMPLES or len(rest) <= len(overlap):
        return False
    return bool(float(np.median(overlap)) - float(np.median(rest)) > max_step_m)
