"""A detector's mask re-segmented on the full-resolution colour image in a narrow band around its outline.

A segmentation network's mask is built on a coarse prototype grid, so its outline is off by a
pixel or two, more where the apple's colour is close to its surroundings' (where the search
along the outline normals of :func:`~applefit.geometry.outline.refine_outline` finds no step).
:func:`grabcut_mask` hands the mask to OpenCV's GrabCut (Rother, Kolmogorov and Blake 2004):
pixels more than ``band_px`` inside the mask are the apple, more than ``band_px`` outside it
its surroundings, and the band between is labelled by a graph cut over the colour models
(Gaussian mixtures) learnt from the two, with a smoothness term that follows colour edges.
The colour models are the whole apple's and its neighbourhood's, not one profile's, so the cut
holds where a single normal's profile is ambiguous. The result is a pixel mask; the outline
refinement then places its points to sub-pixel precision.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray


def grabcut_mask(mask: NDArray[np.bool_], rgb: NDArray[np.uint8], *, band_px: int = 3, iterations: int = 1,
                 min_kept: float = 0.5) -> NDArray[np.bool_]:
    """``mask`` re-segmented by GrabCut within ``band_px`` of its outline (see the module).

    ``mask`` (H, W) bool and ``rgb`` (H, W, 3) uint8 are crops of the same window. The cut runs
    on the mask's box grown by ``band_px`` + 2 (its cost grows with that area). Returns the
    mask unchanged where GrabCut cannot run (no surroundings in the window, an empty band) or
    keeps less than ``min_kept`` of it (a cut that lost the apple).
    """
    if band_px < 1 or not mask.any():
        return mask
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    reach = band_px + 2
    y0, x0 = max(int(rows[0]) - reach, 0), max(int(cols[0]) - reach, 0)
    y1, x1 = int(rows[-1]) + reach + 1, int(cols[-1]) + reach + 1
    m8 = mask[y0:y1, x0:x1].astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band_px + 1, 2 * band_px + 1))
    sure_apple = cv2.erode(m8, kernel) > 0
    near = cv2.dilate(m8, kernel) > 0
    labels = np.full(m8.shape, cv2.GC_BGD, np.uint8)
    labels[near] = cv2.GC_PR_BGD
    labels[m8 > 0] = cv2.GC_PR_FGD
    labels[sure_apple] = cv2.GC_FGD
    if not (labels == cv2.GC_BGD).any() or not ((labels == cv2.GC_PR_FGD) | (labels == cv2.GC_PR_BGD)).any():
        return mask
    image = np.ascontiguousarray(rgb[y0:y1, x0:x1])
    # GrabCut starts its colour models by k-means from OpenCV's random generator (one per thread),
    # whose state earlier calls have moved: seeded, the same mask and image give the same cut.
    cv2.setRNGSeed(0)
    try:
        # The rectangle is unused when the labels initialise the cut.
        cv2.grabCut(image, labels, (0, 0, 0, 0), np.zeros((1, 65)), np.zeros((1, 65)), iterations,
                    cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return mask
    cut = (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)
    if cut.sum() < min_kept * m8.sum():
        return mask
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = cut
    return out
