"""The bundled models through Pipeline on held-out synthetic frames, against their exact truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from applefit.camera import D435_640x480
from applefit.detect import BUNDLED_POSE, BUNDLED_SEG, DetectConfig, Pipeline
from applefit.detect.evaluate import RecallStats, greedy_match, mask_iou
from applefit.errors import ConfigError, InputError, ModelError

pytestmark = pytest.mark.skipif(not BUNDLED_SEG.exists() or not BUNDLED_POSE.exists(), reason="bundled models absent")

#: Held-out seeds (training used 0-1799, validation 100000+).
SEEDS = [200_000 + i for i in range(6)]
#: Lower bounds a little under what the bundled models reach on 200 held-out frames
#: (MODEL_CARD.md), so that a decoding or matching regression fails.
BOX_RECALL_MIN = 0.75
MASK_RECALL_MIN = 0.7
PRECISION_MIN = 0.6


@pytest.fixture(scope="module")
def pipe() -> Pipeline:
    return Pipeline.from_config()


@pytest.fixture(scope="module")
def frames():
    from applefit.synth import render_frame

    return [render_frame(s) for s in SEEDS]


def test_recall_and_keypoints_on_held_out_frames(pipe: Pipeline, frames) -> None:
    stats = RecallStats()
    kp_err = []
    for f in frames:
        seg, pose, index = pipe.detect(f.rgb)
        vis = np.array([a.visible_fraction for a in f.apples])
        stats.add(seg, f.masks, vis, min_visible=0.3)
        m = greedy_match(mask_iou(f.masks, seg.masks), 0.5)
        for t, d in enumerate(m):
            if d < 0 or vis[t] < 0.3 or index[d] < 0:
                continue
            # Raw keypoints of the matched pose detection against the truth's visible keypoints.
            truth = f.apples[t].keypoints
            seen = truth[:, 2] > 0
            kp_err += list(np.linalg.norm(truth[seen, :2] - pose.keypoints[index[d], seen, :2], axis=1))
    assert stats.n_truth >= 10
    assert stats.box_recall >= BOX_RECALL_MIN, f"box recall {stats.box_recall:.3f} of {stats.n_truth}"
    assert stats.mask_recall >= MASK_RECALL_MIN, f"mask recall {stats.mask_recall:.3f}"
    assert np.median(stats.mask_ious) >= 0.75
    assert stats.precision >= PRECISION_MIN, f"precision {stats.precision:.3f}"
    assert len(kp_err) >= 5 and np.median(kp_err) < 15.0, f"keypoint errors {np.round(kp_err, 1)}"


def test_process_returns_one_result_per_mask(pipe: Pipeline, frames) -> None:
    f = frames[0]
    res = pipe.process(f.rgb, f.depth, f.intrinsics)
    n = len(res.apples)
    assert n >= 1
    assert res.masks.shape == (n, 480, 640) and res.masks.dtype == bool
    assert res.keypoints.shape == (n, 3, 3) and res.scores.shape == (n,) and res.boxes.shape == (n, 4)
    assert [a.index for a in res.apples] == list(range(n))
    # Unmatched masks have all-zero keypoints; matched confidences are 0 or >= kpt_conf.
    conf = res.keypoints[..., 2]
    assert np.all((conf == 0) | (conf >= pipe.config.kpt_conf))


def test_empty_scene_gives_no_apples(pipe: Pipeline) -> None:
    sky = np.zeros((480, 640, 3), np.uint8)
    sky[:] = (200, 215, 230)
    res = pipe.process(sky, np.zeros((480, 640), np.uint16), D435_640x480)
    assert res.apples == [] and res.masks.shape == (0, 480, 640) and res.keypoints.shape == (0, 3, 3)


def test_bad_inputs_raise_input_errors(pipe: Pipeline) -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.zeros((480, 640), np.uint16)
    with pytest.raises(InputError, match="uint8"):
        pipe.process(rgb.astype(np.float32), depth, D435_640x480)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        pipe.process(rgb[..., 0], depth, D435_640x480)
    with pytest.raises(InputError, match="depth shape"):
        pipe.process(rgb, depth[:240], D435_640x480)
    with pytest.raises(InputError, match="intrinsics"):
        pipe.process(rgb[:240, :320], depth[:240, :320], D435_640x480)


def test_config_file_sets_thresholds_and_model_paths(tmp_path: Path, frames) -> None:
    cfg = tmp_path / "a.yaml"
    cfg.write_text("detect:\n  conf: 0.9\n  use_pose: false\n")
    strict = Pipeline.from_config(cfg)
    assert strict.config == DetectConfig(conf=0.9, use_pose=False) and strict.pose_model is None
    loose = Pipeline.from_config(conf=0.25, use_pose=False)
    n_strict = sum(len(strict.detect(f.rgb)[0]) for f in frames[:3])
    n_loose = sum(len(loose.detect(f.rgb)[0]) for f in frames[:3])
    assert n_strict < n_loose
    (tmp_path / "b.yaml").write_text("detect:\n  seg_model: models/missing_seg.onnx\n")
    with pytest.raises(ModelError, match="missing_seg.onnx"):
        Pipeline.from_config(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text("detect:\n  confidence: 0.5\n")
    with pytest.raises(ConfigError, match="confidence"):
        Pipeline.from_config(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("detect:\n  channels: rgba\n")
    with pytest.raises(ConfigError, match="channels"):
        Pipeline.from_config(tmp_path / "d.yaml")
