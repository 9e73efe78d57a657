"""The apple verifier: its interface, and what it says about apples and non-apples of synthetic frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from applefit.detect import BUNDLED_KEYPOINTS, BUNDLED_VERIFY, Detector, KeypointModel, VerifyModel
from applefit.errors import ConfigError, ModelError
from applefit.synth import render_frame
from applefit.training.labels import keep_instances
from applefit.training.verify import detection_labels
from tests.support import BUNDLED_MODELS

pytestmark = pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")

#: Held-out scenes (the verifier was trained on 20000+, validated on 120000+).
SEEDS = range(200_000, 200_012)


def test_each_crop_model_refuses_the_other_file() -> None:
    with pytest.raises(ModelError, match="not an applefit apple_verify model"):
        VerifyModel(BUNDLED_KEYPOINTS, threads=1)
    with pytest.raises(ModelError, match="not an applefit keypoints model"):
        KeypointModel(BUNDLED_VERIFY, threads=1)


def test_verify_mode_is_checked_and_auto_follows_the_segmentation_model() -> None:
    with pytest.raises(ConfigError, match=r"detect\.verify"):
        Detector.from_config(verify="maybe")
    assert Detector.from_config(threads=1).verify_model is not None  # bundled segmentation model
    assert Detector.from_config(threads=1, verify="off").verify_model is None
    # One's own segmentation model (here a path to the bundled file) gets no verifier unless asked.
    from applefit.detect import BUNDLED_SEG

    assert Detector.from_config(threads=1, seg_model=str(BUNDLED_SEG)).verify_model is None
    assert Detector.from_config(threads=1, seg_model=str(BUNDLED_SEG), verify="on").verify_model is not None


def test_the_verifier_believes_whole_apples_and_not_discs_of_background() -> None:
    model = VerifyModel(BUNDLED_VERIFY, threads=1)
    apple_prob, background_prob = [], []
    rng = np.random.default_rng(5)
    for seed in SEEDS:
        frame = render_frame(seed)
        vis = np.array([a.whole_visible_fraction for a in frame.apples])
        masks = frame.masks[keep_instances(frame.masks, vis) & (vis >= 0.5)]
        apple_prob += list(model.predict(frame.rgb, masks))
        # A disc where no apple is: a patch of leaves, sky or ground with an apple-sized outline.
        h, w = frame.masks.shape[1:]
        anywhere = frame.masks.any(axis=0)
        vv, uu = np.mgrid[:h, :w]
        for _ in range(3):
            u, v, r = rng.uniform(40, w - 40), rng.uniform(40, h - 40), rng.uniform(10, 30)
            disc = (uu - u) ** 2 + (vv - v) ** 2 <= r * r
            if not (disc & anywhere).any():
                background_prob += list(model.predict(frame.rgb, disc[None]))
    apples, background = np.array(apple_prob), np.array(background_prob)
    assert len(apples) > 40
    assert len(background) > 10
    verify_min = Detector.from_config(threads=1).config.verify_min
    assert np.mean(apples >= verify_min) >= 0.98
    assert np.median(apples) > 0.9
    # Discs of background are not what the verifier was trained to reject (the segmentation model's own
    # mistakes are), but it still ranks them below the apples (the AUC of apples against discs).
    auc = np.mean(apples[:, None] > background[None, :])
    assert auc >= 0.95
    assert np.median(background) < 0.3


def test_the_detector_drops_only_what_the_verifier_rejects() -> None:
    on = Detector.from_config(threads=1)
    off = Detector.from_config(threads=1, verify="off")
    n_apples = n_other = dropped_apples = dropped_other = 0
    for seed in SEEDS:
        frame = render_frame(seed)
        found, every = on.detect(frame.rgb), off.detect(frame.rgb)
        assert found.apple_prob is not None
        assert np.all(found.apple_prob >= on.config.verify_min)
        assert every.apple_prob is None
        # The kept detections are the unverified ones, in the same order, with the same masks.
        kept = [int(np.flatnonzero((every.masks == m).all(axis=(1, 2)))[0]) for m in found.masks]
        assert kept == sorted(kept)
        np.testing.assert_array_equal(every.scores[kept], found.scores)
        label = detection_labels(frame.masks, every.masks, every.boxes)
        gone = np.ones(len(every), bool)
        gone[kept] = False
        n_apples, n_other = n_apples + int((label == 1).sum()), n_other + int((label == 0).sum())
        dropped_apples += int((gone & (label == 1)).sum())
        dropped_other += int((gone & (label == 0)).sum())
    assert n_apples > 50
    assert dropped_apples <= 0.01 * n_apples
    assert n_other == 0 or dropped_other >= 1


def test_a_threshold_of_zero_keeps_every_detection() -> None:
    detector = Detector.from_config(threads=1)
    detector.config = dataclasses.replace(detector.config, verify_min=0.0)
    frame = render_frame(SEEDS[0])
    assert len(detector.detect(frame.rgb)) == len(Detector.from_config(threads=1, verify="off").detect(frame.rgb))


def test_the_keypoints_come_from_the_crops_the_verifier_cut() -> None:
    # The detector cuts each crop once for both crop networks: the keypoints must be what the keypoint
    # model gives on the kept masks by itself.
    detector = Detector.from_config(threads=1)
    assert detector.keypoint_model is not None
    assert detector.verify_model is not None
    assert detector.keypoint_model.cuts_like(detector.verify_model)
    frame = render_frame(SEEDS[1])
    found = detector.detect(frame.rgb)
    assert len(found) > 0
    alone = detector.keypoint_model.predict(frame.rgb, found.masks)
    alone[..., 2] = np.where(alone[..., 2] >= detector.config.kpt_conf, alone[..., 2], 0.0)
    np.testing.assert_allclose(found.keypoints, alone)
