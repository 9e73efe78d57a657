"""The detection metrics (COCO-style AP50, OKS, recall) against hand-computed values and an oracle."""

from __future__ import annotations

import numpy as np
import pytest

from applefit.detect import mask_boxes
from applefit.detect.decode import Detections
from applefit.synth import Frame, render_frame
from applefit.training.evaluate import AP50, evaluate_ap, oks
from applefit.training.labels import keep_instances, visible_in_image


def test_ap50_interpolates_like_coco() -> None:
    ap = AP50()
    # Two apples; detections: hit (0.9), miss (0.8), hit (0.7).
    sim = np.array([[0.9, 0.0], [0.1, 0.2], [0.0, 0.8]])
    ap.add(sim, np.array([0.9, 0.8, 0.7]), np.zeros(2, bool))
    # Precision 1 up to recall 0.5 (51 of 101 grid points), then 2/3 up to recall 1 (50 points).
    assert ap.value == pytest.approx((51 * 1.0 + 50 * 2 / 3) / 101)


def test_ap50_ignored_truth_counts_neither_way() -> None:
    ap = AP50()
    sim = np.array([[0.9, 0.0], [0.0, 0.9]])
    ap.add(sim, np.array([0.9, 0.95]), np.array([False, True]))  # the better-scored one finds an ignored apple
    assert ap.n_gt == 1
    assert ap.tp == [True]
    assert ap.value == pytest.approx(1.0)


def test_oks_matches_hand_value() -> None:
    gt = np.array([[[10.0, 10.0, 1.0], [20.0, 20.0, 1.0], [0.0, 0.0, 0.0]]])
    pred = np.array([[[13.0, 14.0, 0.9], [20.0, 20.0, 0.9], [99.0, 99.0, 0.1]]])
    area = np.array([400.0])
    e = 25.0 / ((2 / 3) ** 2 * 0.53 * 400.0 * 2)
    assert oks(pred, gt, area)[0, 0] == pytest.approx((np.exp(-e) + 1.0) / 2)
    none = gt * [1, 1, 0]
    assert oks(pred, none, area)[0, 0] == 0.0  # no labelled keypoint and no box: OKS 0 (ultralytics)
    # COCO: distance outside the box grown by its size; box (10, 10)-(30, 30) grows to (-10, -10)-(50, 50).
    box = np.array([[10.0, 10.0, 30.0, 30.0]])
    e_out = (49.0**2 + 49.0**2) / ((2 / 3) ** 2 * 0.53 * 400.0 * 2)
    assert oks(pred, none, area, gt_boxes=box)[0, 0] == pytest.approx((1.0 + 1.0 + np.exp(-e_out)) / 3)


class _Oracle:
    """A perfect model: it outputs exactly the frame's labelled apples (the training label policy), with
    keypoint confidence 1 where the labels mark a keypoint visible (seen and inside the image), else 0."""

    def __init__(self, frame, *, task: str) -> None:
        self.frame, self.task = frame, task

    def selection(self) -> np.ndarray:
        vis = np.array([a.visible_fraction for a in self.frame.apples])
        return keep_instances(self.frame.masks, vis)

    def predict(self, rgb: np.ndarray, **_: object) -> Detections:
        keep = self.selection()
        masks = np.asarray(self.frame.masks, bool)[keep]
        kp = np.asarray(self.frame.keypoints, float)[keep].copy()
        kp[..., 2] = visible_in_image(kp, rgb.shape[1], rgb.shape[0])
        return Detections(boxes=mask_boxes(masks), scores=np.linspace(0.99, 0.9, len(masks)),
                          classes=np.zeros(len(masks), np.int64),
                          masks=masks if self.task == "segment" else None,
                          keypoints=kp if self.task == "pose" else None)


#: Scenes for the perfect model: enough to hold border-cut apples, apples without a visible keypoint
#: beside others, clusters and the YCB scan.
PERFECT_SEEDS = range(20)


@pytest.fixture(scope="module")
def perfect_frames() -> list[Frame]:
    frames = [render_frame(s) for s in PERFECT_SEEDS]
    assert sum(a.shape == "ycb" for f in frames for a in f.apples) >= 10
    return frames


def _not_perfect(frames: list[Frame], keys: tuple[str, ...]) -> dict[int, dict[str, float]]:
    """Per seed, the metrics in ``keys`` on which the perfect model does not score 1."""
    wrong = {}
    for seed, frame in zip(PERFECT_SEEDS, frames, strict=True):
        out = evaluate_ap(_Oracle(frame, task="segment"), _Oracle(frame, task="pose"), [frame])
        assert out["frames"] == 1
        assert out["apples_labelled"] > 0
        bad = {k: out[k] for k in keys if out[k] != pytest.approx(1.0)}
        if out["kpt_visible_median_error_px"] != pytest.approx(0.0):
            bad["kpt_visible_median_error_px"] = out["kpt_visible_median_error_px"]
        if bad:
            wrong[seed] = bad
    return wrong


def test_evaluate_ap_of_a_perfect_model_is_one(perfect_frames) -> None:
    keys = ("seg_box_ap50", "seg_mask_ap50", "pose_box_ap50", "seg_mask_ap50_ge30", "box_recall", "mask_recall",
            "precision", "kpt_visibility_precision", "kpt_visibility_recall")
    assert _not_perfect(perfect_frames, keys) == {}


def test_keypoint_ap_of_a_perfect_model_is_one(perfect_frames) -> None:
    assert _not_perfect(perfect_frames, ("kpt_oks_ap50", "kpt_oks_ap50_ge30")) == {}


class _MissesBorderSlivers(_Oracle):
    """A perfect model except that it misses apples whose visible part is under 30 % of the whole apple."""

    def selection(self) -> np.ndarray:
        whole = np.array([a.whole_visible_fraction for a in self.frame.apples])
        keep: np.ndarray = super().selection() & (whole >= 0.3)
        return keep


def test_recall_counts_apples_by_the_visible_share_of_the_whole_apple() -> None:
    frame = render_frame(6)  # two apples are >= 30 % visible inside the image but mostly outside it
    vis = np.array([a.visible_fraction for a in frame.apples])
    whole = np.array([a.whole_visible_fraction for a in frame.apples])
    slivers = int(((vis >= 0.3) & (whole < 0.3)).sum())
    assert slivers == 2
    out = evaluate_ap(_MissesBorderSlivers(frame, task="segment"), _Oracle(frame, task="pose"), [frame])
    assert out["box_recall"] == pytest.approx(1.0)
    assert out["apples_ge_30pct_visible"] == int((whole >= 0.3).sum())
    assert out["box_recall_in_image"] == pytest.approx(1 - slivers / int((vis >= 0.3).sum()))
    assert out["seg_mask_ap50_ge30"] == pytest.approx(1.0)  # the slivers are ignored regions there
