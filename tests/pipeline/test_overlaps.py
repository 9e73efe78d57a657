"""Pixels two masks both claim: given back to the apple they show, by depth, colour or position."""

from __future__ import annotations

import numpy as np

from applefit.pipeline.overlaps import split_overlaps

SHAPE = (120, 160)


def disc(u: float, v: float, r: float) -> np.ndarray:
    vv, uu = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    inside: np.ndarray = (uu - u) ** 2 + (vv - v) ** 2 <= r * r
    return inside


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


COLS = np.mgrid[0:SHAPE[0], 0:SHAPE[1]][1]


def apple_in_front() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An apple at 0.5 m hiding part of one at 0.8 m, and its mask as a detector drew it, over the other too.

    Returns the front apple's true mask, the back apple's visible mask, the depth (m) and the drawn mask.
    """
    front, back = disc(60, 60, 30), disc(100, 60, 25)
    depth = np.zeros(SHAPE, np.float32)
    depth[back] = 0.80
    depth[front] = 0.50
    back_visible = back & ~front
    return front, back_visible, depth, front | (back_visible & (COLS < 105))


def test_a_mask_run_over_the_apple_behind_gives_its_pixels_back_by_depth() -> None:
    # The detector drew the front apple's mask over part of the one behind, in the same colour.
    front, back_visible, depth, leaked = apple_in_front()
    back = disc(100, 60, 25)
    image = np.zeros((*SHAPE, 3), np.uint8)
    image[front | back] = (180, 30, 30)
    out = split_overlaps(np.stack([leaked, back_visible]), np.array([0.9, 0.6]), depth_m=depth, image=image)
    assert not (out[0] & out[1]).any()
    assert np.array_equal(out[0], front)
    assert np.array_equal(out[1], back_visible)
    assert np.array_equal(leaked, apple_in_front()[3])  # the input is not changed


def test_a_red_apple_and_a_yellow_one_at_one_depth_are_told_apart_by_colour() -> None:
    red, yellow = disc(55, 60, 28), disc(110, 60, 27)
    yellow &= ~red
    image = np.full((*SHAPE, 3), 40, np.uint8)
    image[red] = (170, 25, 30)
    image[yellow] = (200, 190, 60)
    rng = np.random.default_rng(0)
    image = np.clip(image + rng.normal(0, 6, image.shape), 0, 255).astype(np.uint8)
    depth = np.where(red | yellow, 0.7, 0.0).astype(np.float32)
    wide_red = red | (disc(55, 60, 36) & yellow)  # a prototype-grid mask 8 px too wide on the yellow side
    out = split_overlaps(np.stack([wide_red, yellow]), np.array([0.8, 0.7]), depth_m=depth, image=image)
    assert iou(out[0], red) > 0.99
    assert np.array_equal(out[1], yellow)
    # By position alone the band would be shared between them.
    blind = split_overlaps(np.stack([wide_red, yellow]), np.array([0.8, 0.7]), depth_m=depth)
    assert iou(blind[0], red) < 0.98


def test_masks_that_nothing_tells_apart_are_left_whole() -> None:
    # Two overlapping masks at one depth in one colour: as likely two pieces of one apple (the tracker
    # joins them) as two alike apples side by side, so neither gives up the shared pixels.
    wide_a, wide_b = disc(55, 60, 29), disc(100, 60, 29)
    image = np.zeros((*SHAPE, 3), np.uint8)
    image[wide_a | wide_b] = (180, 30, 30)
    depth = np.where(wide_a | wide_b, 0.7, 0.0).astype(np.float32)
    masks = np.stack([wide_a, wide_b])
    scores = np.array([0.8, 0.8])
    assert np.array_equal(split_overlaps(masks, scores), masks)
    assert np.array_equal(split_overlaps(masks, scores, depth_m=depth, image=image), masks)


def test_pixels_without_depth_go_to_the_mask_they_lie_deeper_inside() -> None:
    front, back_visible, depth, leaked = apple_in_front()
    depth[:, 100:104] = 0.0  # a band without depth, across the leak
    out = split_overlaps(np.stack([leaked, back_visible]), np.array([0.9, 0.6]), depth_m=depth)
    assert not (out[0] & out[1]).any()
    # Where there is depth, exactly; the band lies mostly deep in the back apple's visible part, at the
    # leak's far edge: most of it goes back too (its tips, near the back apple's rim, may not).
    band = leaked & back_visible & (depth == 0)
    assert np.array_equal(out[1] & ~band, back_visible & ~band)
    assert np.array_equal(out[0] & ~band, front & ~band)
    assert (out[1] & band).sum() > 0.8 * band.sum()
    # Masks that do not overlap come back as they were.
    a = disc(55, 60, 25)
    far = split_overlaps(np.stack([a, disc(140, 20, 10)]), np.array([0.9, 0.9]), depth_m=depth)
    assert np.array_equal(far[0], a)
