"""Pixels of a mask that lie off the apple's sphere: a neighbour's region is found, a rim of flying pixels is not."""

from __future__ import annotations

import numpy as np

from applefit.camera import D435_640x480 as K
from applefit.geometry.leak import beyond_sphere, largest_component, without_leak
from applefit.synth.analytic import sphere_depth

CENTER = np.array([0.0, 0.0, 0.6])
RADIUS = 0.04


def _apple() -> tuple[np.ndarray, np.ndarray]:
    z = sphere_depth(K, CENTER, RADIUS)
    return np.isfinite(z), z


def test_a_neighbour_beside_the_apple_is_found_and_only_it() -> None:
    apple, z = _apple()
    nb = sphere_depth(K, CENTER + np.array([0.07, 0.0, 0.05]), 0.035)
    neighbour = np.isfinite(nb) & ~apple
    depth = np.where(apple, z, nb)
    mask = apple | neighbour
    leak = beyond_sphere(mask, depth, K, center_m=CENTER, radius_m=RADIUS, threshold_m=0.012)
    assert leak.sum() > 0.8 * neighbour.sum()
    assert not (leak & apple).any()
    kept = without_leak(mask, leak)
    assert (kept & apple).sum() == apple.sum()
    assert (kept & neighbour).sum() < 0.05 * neighbour.sum()


def test_a_rim_of_flying_pixels_and_pixels_without_depth_are_not_a_neighbour() -> None:
    apple, z = _apple()
    ring = np.zeros_like(apple)
    ring[1:-1, 1:-1] = apple[:-2, 1:-1] | apple[2:, 1:-1] | apple[1:-1, :-2] | apple[1:-1, 2:]
    ring &= ~apple  # one pixel all round, 40 cm behind (mixed depth at a stereo edge)
    depth = np.where(apple, z, np.where(ring, 1.0, np.nan))
    assert not beyond_sphere(apple | ring, depth, K, center_m=CENTER, radius_m=RADIUS, threshold_m=0.012).any()
    # A large region with no depth at all: nothing to judge it by.
    blind = np.zeros_like(apple)
    blind[:, : K.width // 2] = True
    depth = np.where(apple, z, np.nan)
    assert not beyond_sphere(apple | blind, depth, K, center_m=CENTER, radius_m=RADIUS, threshold_m=0.012).any()


def test_largest_component_of_nothing_is_nothing() -> None:
    empty = np.zeros((4, 4), dtype=bool)
    assert not largest_component(empty).any()
    two = empty.copy()
    two[0, 0] = True
    two[2:, 2:] = True
    assert largest_component(two).sum() == 4
