"""Model loading, metadata checks and decoding, on small hand-built ONNX graphs with known outputs.

The graphs return constant tensors in the ultralytics export layout, so the exact boxes,
masks and keypoints that decoding must produce are known by construction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from applefit.detect import BUNDLED_POSE, BUNDLED_SEG, Letterbox, YoloModel
from applefit.detect.decode import decode_segment, decode_segment_mirrored
from applefit.errors import InputError, ModelError

IN = 64  # input size of the hand-built models: anchors (64/8)^2 + (64/16)^2 + (64/32)^2
A = 84


def const_model(path: Path, outputs: dict[str, np.ndarray], meta: dict[str, str], *,
                in_shape: tuple[int | str, ...] = (1, 3, IN, IN)) -> Path:
    nodes, outs = [], []
    for name, arr in outputs.items():
        nodes.append(helper.make_node("Constant", [], [name], value=numpy_helper.from_array(arr.astype(np.float32))))
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(arr.shape)))
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("images", TensorProto.FLOAT, list(in_shape))],
                              outs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in meta.items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(model, str(path))
    return path


SEG_META = {"task": "segment", "names": "{0: 'apple'}", "stride": "32", "imgsz": f"[{IN}, {IN}]"}
POSE_META = {"task": "pose", "names": "{0: 'apple'}", "stride": "32", "imgsz": f"[{IN}, {IN}]", "kpt_shape": "[3, 3]"}


def seg_outputs() -> dict[str, np.ndarray]:
    out = np.zeros((1, 4 + 1 + 32, A), np.float32)
    protos = -np.ones((1, 32, IN // 4, IN // 4), np.float32)
    protos[0, 0, 4:10, 3:9] = 1.0  # channel 0: positive region around detection 0
    protos[0, 2] = 1.0  # channel 2: positive everywhere

    def put(i: int, cx: float, cy: float, w: float, h: float, score: float, channel: int) -> None:
        out[0, :5, i] = [cx, cy, w, h, score]
        out[0, 5 + channel, i] = 10.0

    put(0, 24, 28, 16, 16, 0.9, 0)  # kept; mask = its box
    put(1, 25, 28, 16, 16, 0.8, 0)  # IoU 0.89 with 0: suppressed
    put(2, 50, 50, 8, 8, 0.3, 1)  # its mask is empty: dropped as ultralytics does
    put(3, 48, 30, 10, 10, 0.6, 2)  # kept; mask = its box
    return {"output0": out, "output1": protos}


def test_segment_decoding_gives_the_constructed_detections(tmp_path: Path) -> None:
    model = YoloModel(const_model(tmp_path / "seg.onnx", seg_outputs(), SEG_META), task="segment")
    image = np.zeros((48, 64, 3), np.uint8)  # letterboxed with 8 rows of padding on top
    det = model.predict(image, conf=0.25)
    assert len(det) == 2
    assert np.allclose(det.scores, [0.9, 0.6])
    assert np.allclose(det.boxes, [[16, 12, 32, 28], [43, 17, 53, 27]])
    assert det.masks is not None
    expected = np.zeros((48, 64), bool)
    expected[12:28, 16:32] = True
    assert np.array_equal(det.masks[0], expected)
    expected = np.zeros((48, 64), bool)
    expected[17:27, 43:53] = True
    assert np.array_equal(det.masks[1], expected)
    assert len(model.predict(image, conf=0.7)) == 1
    # An image twice as large maps everything by 2 (scale 0.5 letterbox).
    big = model.predict(np.zeros((96, 128, 3), np.uint8), conf=0.25)
    assert np.allclose(big.boxes, 2 * det.boxes)
    assert big.masks is not None
    assert big.masks.shape == (2, 96, 128)
    assert big.masks[0].sum() == 4 * det.masks[0].sum()


def test_pose_decoding_and_keypoint_mapping(tmp_path: Path) -> None:
    out = np.zeros((1, 4 + 1 + 9, A), np.float32)
    out[0, :5, 7] = [24, 28, 16, 16, 0.9]
    out[0, 5:, 7] = [24, 20, 0.95, 18, 34, 0.9, 30, 34, 0.1]
    model = YoloModel(const_model(tmp_path / "pose.onnx", {"output0": out}, POSE_META), task="pose")
    det = model.predict(np.zeros((48, 64, 3), np.uint8))
    assert len(det) == 1
    assert det.masks is None
    assert det.keypoints is not None
    assert np.allclose(det.keypoints[0], [[24, 12, 0.95], [18, 26, 0.9], [30, 26, 0.1]])


def test_dynamic_input_size_is_taken_from_imgsz(tmp_path: Path) -> None:
    path = const_model(tmp_path / "dyn.onnx", seg_outputs(), SEG_META, in_shape=(1, 3, "height", "width"))
    model = YoloModel(path, task="segment")
    assert model.info.dynamic
    assert model.info.imgsz == (IN, IN)
    assert YoloModel(path, task="segment", imgsz=96).info.imgsz == (96, 96)
    with pytest.raises(InputError, match="multiple of the model stride"):
        YoloModel(path, task="segment", imgsz=100)


def test_dynamic_models_get_the_minimum_rectangle_unless_square_is_asked(tmp_path: Path) -> None:
    dyn = const_model(tmp_path / "dyn.onnx", seg_outputs(), SEG_META, in_shape=(1, 3, "height", "width"))
    img = np.zeros((48, 128, 3), np.uint8)  # 128x48: scaled to 64x24, padded to 64x32 (stride 32)
    auto = YoloModel(dyn, task="segment")
    assert auto.letterbox_mode == "auto"
    _, lb = auto.raw(img)
    assert lb.input_shape == (32, 64)
    assert (lb.resized_shape, lb.top) == ((24, 64), 4)
    assert auto.raw(img, rect=False)[1].input_shape == (IN, IN)  # per call, the square
    square = YoloModel(dyn, task="segment", letterbox="square")
    assert square.raw(img)[1].input_shape == (IN, IN)
    assert square.raw(img, rect=True)[1].input_shape == (32, 64)
    # A fixed-size export only takes its own square, whatever the mode.
    fixed = YoloModel(const_model(tmp_path / "fixed.onnx", seg_outputs(), SEG_META), task="segment")
    assert fixed.raw(img)[1].input_shape == (IN, IN)
    assert fixed.raw(img, rect=True)[1].input_shape == (IN, IN)
    with pytest.raises(InputError, match="letterbox"):
        YoloModel(dyn, task="segment", letterbox="rect")


def test_wrong_task_is_refused(tmp_path: Path) -> None:
    seg = const_model(tmp_path / "seg.onnx", seg_outputs(), SEG_META)
    with pytest.raises(ModelError, match="is a 'segment' model, but a 'pose' model"):
        YoloModel(seg, task="pose")
    det = const_model(tmp_path / "det.onnx", {"output0": np.zeros((1, 5, A))}, {**SEG_META, "task": "detect"})
    with pytest.raises(ModelError, match="'detect' model"):
        YoloModel(det, task="segment")


@pytest.mark.skipif(not BUNDLED_SEG.exists() or not BUNDLED_POSE.exists(), reason="bundled models absent")
def test_bundled_models_refuse_the_other_task() -> None:
    with pytest.raises(ModelError, match=r"apple_pose\.onnx is a 'pose' model"):
        YoloModel(BUNDLED_POSE, task="segment")
    with pytest.raises(ModelError, match=r"apple_seg\.onnx is a 'segment' model"):
        YoloModel(BUNDLED_SEG, task="pose")


def test_inconsistent_output_width_is_refused(tmp_path: Path) -> None:
    bad = seg_outputs()
    bad["output0"] = np.zeros((1, 38, A))  # one value too many for 1 class + 32 coefficients
    with pytest.raises(ModelError, match="38 values per candidate, expected 37"):
        YoloModel(const_model(tmp_path / "bad.onnx", bad, SEG_META), task="segment")
    out = np.zeros((1, 4 + 1 + 9, A), np.float32)
    with pytest.raises(ModelError, match="kpt_shape"):
        YoloModel(const_model(tmp_path / "p.onnx", {"output0": out}, {**POSE_META, "kpt_shape": "[4, 3]"}),
                  task="pose")


def test_missing_and_corrupt_files_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nothere.onnx"
    with pytest.raises(ModelError, match=r"nothere\.onnx"):
        YoloModel(missing, task="segment")
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x08\x07this is not an onnx graph" * 10)
    with pytest.raises(ModelError, match=r"corrupt\.onnx"):
        YoloModel(corrupt, task="segment")
    truncated = tmp_path / "truncated.onnx"
    good = const_model(tmp_path / "good.onnx", seg_outputs(), SEG_META).read_bytes()
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(ModelError, match=r"truncated\.onnx"):
        YoloModel(truncated, task="segment")


def test_bad_images_and_options_are_input_errors(tmp_path: Path) -> None:
    model = YoloModel(const_model(tmp_path / "seg.onnx", seg_outputs(), SEG_META), task="segment")
    with pytest.raises(InputError, match="uint8"):
        model.predict(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        model.predict(np.zeros((48, 64), np.uint8))
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        model.predict(np.zeros((48, 64, 4), np.uint8))
    with pytest.raises(InputError, match="channels"):
        model.predict(np.zeros((48, 64, 3), np.uint8), channels="bgra")
    with pytest.raises(InputError, match="conf"):
        model.predict(np.zeros((48, 64, 3), np.uint8), conf=1.5)
    with pytest.raises(InputError, match="numpy array"):
        model.predict([[0, 0, 0]])  # type: ignore[arg-type]  # a wrong type on purpose: the check under test


def mirror_of(outputs: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The outputs a model gives on the left-right mirror of its input, if it sees the same apples."""
    out, protos = outputs["output0"].copy(), outputs["output1"]
    out[0, 0] = IN - out[0, 0]
    return [out, np.ascontiguousarray(protos[..., ::-1])]


def test_mirrored_views_that_agree_give_the_single_view_detections() -> None:
    lb = Letterbox.compute((48, 64), (IN, IN))
    views = seg_outputs()
    single = decode_segment(list(views.values()), lb, nc=1, conf=0.25, iou=0.7, max_det=300)
    for merge in ("mean", "union"):
        both = decode_segment_mirrored(list(views.values()), mirror_of(views), lb, nc=1, conf=0.25, iou=0.7,
                                       max_det=300, merge=merge)
        assert len(both) == len(single) == 2
        np.testing.assert_allclose(both.boxes, single.boxes, atol=1e-4)
        np.testing.assert_allclose(both.scores, single.scores, atol=1e-6)
        assert both.masks is not None
        assert single.masks is not None
        np.testing.assert_array_equal(both.masks, single.masks)


def test_mirrored_views_average_what_both_see_and_keep_what_one_sees() -> None:
    lb = Letterbox.compute((48, 64), (IN, IN))
    views = seg_outputs()
    other = seg_outputs()
    other["output0"][0, 4, 3] = 0.0  # the mirrored view misses detection 3
    other["output0"][0, 4, 0] = 0.7  # and scores detection 0 lower
    other["output0"][0, 4, 1] = 0.0  # (without its near duplicate, which would win that view's NMS)
    # ... and draws detection 0's prototype region two cells (8 input px) further right.
    other["output1"][0, 0] = -1.0
    other["output1"][0, 0, 4:10, 5:11] = 1.0
    det = decode_segment_mirrored(list(views.values()), mirror_of(other), lb, nc=1, conf=0.25, iou=0.7, max_det=300)
    assert len(det) == 2
    # The views' mean; detection 3, 0.6 in one view and unseen in the other, half its score.
    np.testing.assert_allclose(det.scores, [0.8, 0.3], atol=1e-6)
    np.testing.assert_allclose(det.boxes, [[16, 12, 32, 28], [43, 17, 53, 27]], atol=1e-4)
    # At conf 0.35 the mean drops detection 3; the union keeps it, as one view scores it above conf.
    mean = decode_segment_mirrored(list(views.values()), mirror_of(other), lb, nc=1, conf=0.35, iou=0.7, max_det=300)
    union = decode_segment_mirrored(list(views.values()), mirror_of(other), lb, nc=1, conf=0.35, iou=0.7, max_det=300,
                                    merge="union")
    assert len(mean) == 1
    np.testing.assert_allclose(union.scores, [0.8, 0.3], atol=1e-6)
    assert union.masks is not None
    assert det.masks is not None
    np.testing.assert_array_equal(union.masks, det.masks)
    # "masks": the image's own detections, boxes and scores; only the masks come from both views.
    own = decode_segment_mirrored(list(views.values()), mirror_of(other), lb, nc=1, conf=0.35, iou=0.7, max_det=300,
                                  merge="masks")
    single = decode_segment(list(views.values()), lb, nc=1, conf=0.35, iou=0.7, max_det=300)
    np.testing.assert_allclose(own.scores, single.scores, atol=1e-6)
    np.testing.assert_allclose(own.boxes, single.boxes, atol=1e-4)
    assert own.masks is not None
    np.testing.assert_array_equal(own.masks, det.masks)
    assert det.masks is not None
    # The mean logit is +10 on the cells both views' regions cover (from input column 20 on) and 0 on
    # cell 4 (columns 16-20), which only one covers: upsampled bilinearly, it is positive from that
    # cell's centre on (column 18), where one view alone is positive from column 12; cut to the box (16-32).
    expected = np.zeros((48, 64), bool)
    expected[12:28, 18:32] = True
    np.testing.assert_array_equal(det.masks[0], expected)
    expected = np.zeros((48, 64), bool)
    expected[17:27, 43:53] = True
    np.testing.assert_array_equal(det.masks[1], expected)


def test_mirrored_runs_the_network_twice_and_is_for_segment_models(tmp_path: Path) -> None:
    model = YoloModel(const_model(tmp_path / "seg.onnx", seg_outputs(), SEG_META), task="segment")
    image = np.zeros((48, 64, 3), np.uint8)
    outputs, _ = model.raw(image, mirrored=True)
    assert len(outputs) == 4
    # A constant model "sees" detection 0 at x 16-32 in both views: mirrored back, the second is at 32-48.
    det = model.predict(image, mirrored="union")
    assert np.any(np.all(np.isclose(det.boxes, [32, 12, 48, 28], atol=1e-4), axis=1))
    pose = YoloModel(const_model(tmp_path / "pose.onnx", {"output0": np.zeros((1, 4 + 1 + 9, A))}, POSE_META),
                     task="pose")
    with pytest.raises(InputError, match="segment"):
        pose.predict(image, mirrored="mean")
    with pytest.raises(InputError, match="mirrored"):
        model.predict(image, mirrored="max")
