"""The bundled models through the Detector on held-out synthetic frames, against their exact truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from applefit.detect import BUNDLED_POSE, DetectConfig, Detector
from applefit.detect.decode import greedy_match
from applefit.errors import ConfigError, ModelError
from applefit.synth import Frame
from applefit.training.evaluate import RecallStats, mask_iou
from tests.support import BUNDLED_MODELS

pytestmark = pytest.mark.skipif(not BUNDLED_MODELS, reason="bundled models absent")

#: Lower bounds a little under what the bundled models reach on 200 held-out frames
#: (MODEL_CARD.md), so that a decoding or matching regression fails.
BOX_RECALL_MIN = 0.75
MASK_RECALL_MIN = 0.7
PRECISION_MIN = 0.6


@pytest.fixture(scope="module")
def detector() -> Detector:
    return Detector.from_config()


@pytest.fixture(scope="module")
def pose_detector() -> Detector:
    """Keypoints from the bundled pose model (as with a pose model of one's own), not the keypoint model."""
    return Detector.from_config(keypoints="pose")


def test_recall_and_keypoints_on_held_out_frames(pose_detector: Detector, held_out_frames: list[Frame]) -> None:
    stats = RecallStats()
    kp_err = []
    for f in held_out_frames:
        found = pose_detector.detect(f.rgb)
        assert found.segmentation is not None
        assert found.pose is not None
        assert found.pose.keypoints is not None
        vis = np.array([a.visible_fraction for a in f.apples])
        stats.add(found.segmentation, f.masks, vis, min_visible=0.3)
        m = greedy_match(mask_iou(f.masks, found.masks), 0.5)
        for t, d in enumerate(m):
            if d < 0 or vis[t] < 0.3 or found.pose_index[d] < 0:
                continue
            # Raw keypoints of the matched pose detection against the truth's visible keypoints.
            truth = f.apples[t].keypoints
            seen = truth[:, 2] > 0
            raw = found.pose.keypoints[found.pose_index[d]]
            kp_err += list(np.linalg.norm(truth[seen, :2] - raw[seen, :2], axis=1))
    assert stats.n_truth >= 10
    assert stats.box_recall >= BOX_RECALL_MIN, f"box recall {stats.box_recall:.3f} of {stats.n_truth}"
    assert stats.mask_recall >= MASK_RECALL_MIN, f"mask recall {stats.mask_recall:.3f}"
    assert np.median(stats.mask_ious) >= 0.75
    assert stats.precision >= PRECISION_MIN, f"precision {stats.precision:.3f}"
    assert len(kp_err) >= 5, f"only {len(kp_err)} matched keypoints"
    assert np.median(kp_err) < 15.0, f"keypoint errors {np.round(kp_err, 1)}"


def test_detections_are_one_entry_per_mask(pose_detector: Detector, held_out_frames: list[Frame]) -> None:
    detector = pose_detector
    found = detector.detect(held_out_frames[0].rgb)
    n = len(found)
    assert n >= 1
    assert found.masks.shape == (n, 480, 640)
    assert found.masks.dtype == bool
    assert found.boxes.shape == (n, 4)
    assert found.keypoints.shape == (n, 3, 3)
    assert found.pose_index.shape == (n,)
    # Unmatched masks have all-zero keypoints; matched confidences are 0 or >= kpt_conf.
    conf = found.keypoints[..., 2]
    assert np.all((conf == 0) | (conf >= detector.config.kpt_conf))
    assert np.all(found.keypoints[found.pose_index < 0] == 0)


def test_config_file_sets_thresholds_and_model_paths(tmp_path: Path, held_out_frames: list[Frame]) -> None:
    cfg = tmp_path / "a.yaml"
    cfg.write_text("detect:\n  conf: 0.9\n  use_pose: false\n")
    strict = Detector.from_config(cfg)
    assert strict.config == DetectConfig(conf=0.9, use_pose=False)
    assert strict.pose_model is None
    loose = Detector.from_config(conf=0.25, use_pose=False)
    n_strict = sum(len(strict.detect(f.rgb)) for f in held_out_frames[:3])
    n_loose = sum(len(loose.detect(f.rgb)) for f in held_out_frames[:3])
    assert n_strict < n_loose
    (tmp_path / "b.yaml").write_text("detect:\n  seg_model: models/missing_seg.onnx\n")
    with pytest.raises(ModelError, match=r"missing_seg\.onnx"):
        Detector.from_config(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text("detect:\n  confidence: 0.5\n")
    with pytest.raises(ConfigError, match="confidence"):
        Detector.from_config(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("detect:\n  channels: rgba\n")
    with pytest.raises(ConfigError, match="channels"):
        Detector.from_config(tmp_path / "d.yaml")
    (tmp_path / "e.yaml").write_text("detect:\n  letterbox: rect\n")
    with pytest.raises(ConfigError, match="letterbox"):
        Detector.from_config(tmp_path / "e.yaml")


def test_keypoints_come_from_the_keypoint_model_unless_a_pose_model_is_named(tmp_path: Path) -> None:
    default = Detector.from_config(use_pose=True)
    assert default.keypoint_model is not None
    assert default.pose_model is None
    own = Detector.from_config(pose_model=str(BUNDLED_POSE))  # a pose model of one's own: its keypoints
    assert own.pose_model is not None
    assert own.keypoint_model is None
    with pytest.raises(ConfigError, match="keypoints"):
        DetectConfig(keypoints="heatmap")
    with pytest.raises(ModelError, match="not an applefit keypoints model"):
        Detector.from_config(keypoint_model=str(BUNDLED_POSE))


def test_the_keypoint_model_finds_visible_keypoints(detector: Detector, held_out_frames: list[Frame]) -> None:
    """Top-down keypoints against the truth: placed within a few pixels, and confident where seen."""
    err, conf_seen, conf_hidden = [], [], []
    for f in held_out_frames:
        found = detector.detect(f.rgb)
        assert found.pose is None
        vis = np.array([a.visible_fraction for a in f.apples])
        m = greedy_match(mask_iou(f.masks, found.masks), 0.5)
        for t, d in enumerate(m):
            if d < 0 or vis[t] < 0.5:
                continue
            truth = f.apples[t].keypoints
            seen = truth[:, 2] > 0
            kp = found.keypoints[d]
            err += list(np.linalg.norm(truth[seen & (kp[:, 2] > 0), :2] - kp[seen & (kp[:, 2] > 0), :2], axis=1))
            conf_seen += list(kp[seen, 2])
            conf_hidden += list(kp[~seen, 2])
    assert len(err) >= 10
    assert np.median(err) < 6.0, f"keypoint errors {np.round(err, 1)}"
    # The confidence is a visibility test: most seen keypoints pass kpt_conf, most hidden ones do not.
    assert np.mean(np.asarray(conf_seen) > 0) >= 0.7
    assert np.mean(np.asarray(conf_hidden) > 0) <= 0.3


def test_defaults_follow_ultralytics_predict() -> None:
    cfg = DetectConfig()
    assert (cfg.conf, cfg.iou, cfg.max_det, cfg.letterbox) == (0.25, 0.7, 300, "auto")
    square = Detector.from_config(letterbox="square", use_pose=False)
    assert square.config.letterbox == "square"
    assert square.seg_model.letterbox_mode == "square"


def test_the_old_pipeline_name_says_where_it_went() -> None:
    import applefit.detect

    with pytest.raises(AttributeError, match=r"applefit\.pipeline"):
        applefit.detect.Pipeline  # noqa: B018 - the attribute access is the test


def test_the_pose_model_in_its_own_thread_gives_the_same_detections(pose_detector: Detector,
                                                                    held_out_frames: list[Frame]) -> None:
    detector = pose_detector
    assert detector.config.parallel_models  # the default
    sequential = Detector(detector.seg_model, detector.pose_model, verify_model=detector.verify_model,
                          config=DetectConfig(**{**dataclasses.asdict(detector.config), "parallel_models": False}))
    for f in held_out_frames[:4]:
        a, b = detector.detect(f.rgb), sequential.detect(f.rgb)
        assert len(a) > 0
        np.testing.assert_array_equal(a.masks, b.masks)
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        np.testing.assert_array_equal(a.pose_index, b.pose_index)
        assert a.pose is not None
        assert b.pose is not None
        np.testing.assert_array_equal(a.pose.boxes, b.pose.boxes)


@pytest.mark.parametrize("merge", ["mean", "union"])
def test_with_the_mirrored_view_an_image_and_its_mirror_give_mirrored_detections(
        detector: Detector, held_out_frames: list[Frame], merge: str) -> None:
    assert detector.config.mirrored == "off"  # the default
    single = detector
    both = Detector(detector.seg_model, keypoint_model=detector.keypoint_model, verify_model=detector.verify_model,
                    config=dataclasses.replace(detector.config, mirrored=merge))
    asymmetric = 0
    for f in held_out_frames[:3]:
        flipped = np.ascontiguousarray(f.rgb[:, ::-1])
        a, b = both.detect(f.rgb), both.detect(flipped)
        assert len(a) == len(b) > 0
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-4)
        w = f.rgb.shape[1]
        np.testing.assert_allclose(a.boxes, np.column_stack([w - b.boxes[:, 2], b.boxes[:, 1], w - b.boxes[:, 0],
                                                             b.boxes[:, 3]]), atol=0.5)
        # Masks agree up to the box crop's half-open pixel convention (ultralytics'), which is not
        # symmetric: a column more or less at each side of an apple 30 px across.
        assert np.diag(mask_iou(a.masks, b.masks[:, :, ::-1])).min() > 0.85
        s, t = single.detect(f.rgb), single.detect(flipped)
        asymmetric += len(s) != len(t) or not np.allclose(s.scores, t.scores, atol=1e-4)
    assert asymmetric > 0  # one view alone is not symmetric: the test can tell the merge from one view


def test_mirrored_must_name_a_merge() -> None:
    with pytest.raises(ConfigError, match="mirrored"):
        DetectConfig(mirrored="yes")


def test_mirrored_masks_keeps_the_detections_of_the_image_alone(detector: Detector,
                                                                  held_out_frames: list[Frame]) -> None:
    both = Detector(detector.seg_model, keypoint_model=detector.keypoint_model, verify_model=detector.verify_model,
                    config=dataclasses.replace(detector.config, mirrored="masks"))
    changed = 0
    for f in held_out_frames[:3]:
        a, b = detector.detect(f.rgb), both.detect(f.rgb)
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-6)
        np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-4)
        assert np.diag(mask_iou(a.masks, b.masks)).min() > 0.8
        changed += int((a.masks != b.masks).sum())
    assert changed > 0  # the mirror image's logits move the outlines
