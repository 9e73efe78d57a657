"""Annotated images: thesis arrow colours by keypoint visibility, circle, sphere outline, ID label."""

from __future__ import annotations

import numpy as np
import pytest

from applefit.camera import D435_640x480
from applefit.results import AppleEstimate
from applefit.results.status import AxisStatus
from applefit.viz import ARROW_RGB, annotate
from applefit.viz.annotate import place_label

K = D435_640x480


def apple(status: AxisStatus, u: float = 320.0, v: float = 240.0) -> AppleEstimate:
    z, r = 0.8, 0.04
    c = np.array([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z])
    r_px = K.fx * r / z
    return AppleEstimate(index=0, center=c, radius=r, sphere_center=c, sphere_radius=r, circle_px=(u, v, r_px),
                         axis=np.array([0.0, -1.0, 0.0]), axis_status=status, theta=0.0)


def count(img: np.ndarray, rgb: tuple[int, int, int]) -> int:
    return int(np.all(img == np.array(rgb, np.uint8), axis=-1).sum())


@pytest.mark.parametrize("status", [AxisStatus.STEM_AND_BASE, AxisStatus.STEM_ONLY, AxisStatus.BASE_ONLY])
def test_arrow_colour_follows_the_thesis(status):
    img = annotate(np.zeros((480, 640, 3), np.uint8), [apple(status)], K, ids=[7])
    assert count(img, ARROW_RGB[status]) > 30
    for other, rgb in ARROW_RGB.items():
        if other != status:
            assert count(img, rgb) == 0
    # The arrow points up (axis -y): its pixels lie above the center.
    ys, _ = np.nonzero(np.all(img == np.array(ARROW_RGB[status], np.uint8), axis=-1))
    assert ys.mean() < 240


def test_no_arrow_without_keypoints_but_circle_and_label():
    img = annotate(np.zeros((480, 640, 3), np.uint8), [apple(AxisStatus.NONE)], K, ids=[3])
    assert all(count(img, rgb) == 0 for rgb in ARROW_RGB.values())
    assert count(img, (255, 255, 255)) > 20  # the label
    ring = np.hypot(*np.meshgrid(np.arange(640) - 320, np.arange(480) - 240))
    on_circle = np.abs(ring - K.fx * 0.04 / 0.8) < 1.5
    assert (img[on_circle].max(axis=1) > 200).mean() > 0.5  # drawn on the mask's enclosing circle


def test_input_is_not_modified():
    rgb = np.full((480, 640, 3), 90, np.uint8)
    annotate(rgb, [apple(AxisStatus.STEM_ONLY)], K)
    assert (rgb == 90).all()


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def test_labels_of_a_cluster_do_not_overlap():
    # Four touching apples (the demo's cluster): each label goes where no earlier one is.
    centers = [(300.0, 240.0), (330.0, 240.0), (315.0, 265.0), (345.0, 262.0)]
    taken: list[tuple[int, int, int, int]] = []
    for c in centers:
        taken.append(place_label((92, 10), c, 18.0, (480, 640), taken))
    assert not any(_overlap(a, b) for i, a in enumerate(taken) for b in taken[i + 1:])
    # Without the others to avoid, they would have piled up on the upper right of each fruit.
    alone = [place_label((92, 10), c, 18.0, (480, 640)) for c in centers]
    assert any(_overlap(a, b) for i, a in enumerate(alone) for b in alone[i + 1:])


@pytest.mark.parametrize("center", [(635.0, 3.0), (2.0, 478.0), (320.0, 240.0)])
def test_label_stays_inside_the_image(center):
    x0, y0, x1, y1 = place_label((92, 10), center, 25.0, (480, 640))
    assert 0 <= x0 < x1 <= 640
    assert 0 <= y0 < y1 <= 480


def test_a_lone_label_sits_to_the_upper_right_of_its_fruit():
    x0, _, _, y1 = place_label((92, 10), (320.0, 240.0), 20.0, (480, 640))
    assert x0 >= 320 + 15 - 1
    assert y1 <= 240
