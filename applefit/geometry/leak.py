"""A detector's mask that leaked onto a neighbour: the part of it that lies off the apple's fitted sphere.

A segmentation network often draws one mask over an apple and part of the apple (or leaf) beside
or behind it. The outline then bounds both, and every silhouette estimate takes in the
neighbour. The robust sphere fit, whose consensus is the apple that fills most of the mask, says
which pixels are not on that apple: their back-projected depth lies well outside its sphere.
:func:`beyond_sphere` finds such pixels where they form a region of their own (a thin strip of
flying pixels along the rim is not a neighbour), so that the outline can be taken from the rest.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from applefit.camera import CameraIntrinsics
from applefit.geometry.cloud import backproject

_OPEN = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))


def beyond_sphere(mask: NDArray[np.bool_], depth_m: NDArray[np.float64], intrinsics: CameraIntrinsics, *,
                  center_m: NDArray[np.float64], radius_m: float, threshold_m: float,
                  origin_px: tuple[int, int] = (0, 0), min_share: float = 0.05,
                  min_pixels: int = 15) -> NDArray[np.bool_]:
    """The mask's pixels more than ``threshold_m`` outside the sphere (``center_m``, ``radius_m``), as regions.

    ``mask`` and ``depth_m`` (metres, NaN invalid) are crops whose top-left pixel is ``origin_px``
    in the image of ``intrinsics``. A pixel counts when its 3D point is farther than
    ``radius_m + threshold_m`` from the center; the pixels that count are opened (5x5 disc) and only
    connected regions of at least ``min_share`` of the mask and ``min_pixels`` are returned, so
    depth noise and the flying pixels along the apple's own rim never are. Pixels without depth
    are never returned.
    """
    out = np.zeros(mask.shape, dtype=bool)
    at = np.flatnonzero(mask)
    z = depth_m.ravel().take(at)
    ok = np.isfinite(z)
    at, z = at[ok], z[ok]
    # Opening only removes pixels: too few pixels off the sphere cannot make a region that counts.
    min_region = max(min_share * float(len(ok)), float(min_pixels))
    if len(z) < min_region:
        return out
    v, u = np.divmod(at, mask.shape[1])
    d = backproject(u + float(origin_px[0]), v + float(origin_px[1]), z, intrinsics) - np.asarray(center_m, dtype=float)
    reach = float(radius_m) + threshold_m
    off = np.einsum("ij,ij->i", d, d) > reach * reach  # squared distances from the center
    if np.count_nonzero(off) < min_region:
        return out
    far = np.zeros(mask.size, dtype=np.uint8)
    far[at[off]] = 1
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        cv2.morphologyEx(far.reshape(mask.shape), cv2.MORPH_OPEN, _OPEN), connectivity=8)
    if n <= 1:
        return out
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_region) + 1
    return np.isin(labels, big) & mask


def without_leak(mask: NDArray[np.bool_], leak: NDArray[np.bool_], *, neck_px: int = 5) -> NDArray[np.bool_]:
    """``mask`` less ``leak``: its largest region once necks narrower than ``neck_px`` are cut.

    Between an apple and a neighbour the mask was drawn over, the pixels without depth (the
    neighbour's rim) survive as a thin band that would still join the two outlines.
    """
    rest: NDArray[np.bool_] = mask & ~leak
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (neck_px, neck_px))
    opened = cv2.morphologyEx(rest.astype(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)
    return largest_component(opened) & rest


def largest_component(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The largest 8-connected region of ``mask`` (all False for an empty mask)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, dtype=bool)
    keep: NDArray[np.bool_] = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return keep
