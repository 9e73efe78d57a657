"""Parity of applefit's ONNX Runtime decoding with ultralytics' own predictions (no torch needed).

The reference predictions (parity.*) were made by ``YOLO(onnx).predict`` with the bundled ONNX
models (scripts/make_parity_fixtures.py, train extra) on synthetic frames stored as JPEG in
tests/fixtures/detect/, with ``rect=False``: a square input (the bundled segmentation model is a
dynamic-shape export, run here with ``letterbox="square"`` at its 576 px; the pose model a fixed
320 px one). Here the bundled ONNX models run on the same decoded pixels.

The dynamic set (parity_dynamic.*) holds ``YOLO(onnx).predict`` with its defaults (``rect=True``:
the smallest stride-aligned rectangle) on a YOLO11n-seg export with ``dynamic=True``, on images
of several shapes (640x480, 1280x720, 480x640 portrait, 731x389), once at ultralytics' default
imgsz 640 and once at the export size 320, with ultralytics' input shape per image.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from applefit.detect import BUNDLED_POSE, BUNDLED_SEG, YoloModel, box_iou
from applefit.detect.decode import greedy_match
from tests.support import FIXTURES

FIX = FIXTURES / "detect"

needs_fixed = pytest.mark.skipif(not (FIX / "parity.npz").exists() or not BUNDLED_SEG.exists(),
                                 reason="parity fixtures or bundled models absent (scripts/make_parity_fixtures.py)")
needs_dynamic = pytest.mark.skipif(not (FIX / "parity_dynamic.npz").exists(),
                                   reason="dynamic parity fixtures absent (scripts/make_parity_fixtures.py --dynamic)")


def _load():
    meta = json.loads((FIX / "parity.json").read_text())
    data = dict(np.load(FIX / "parity.npz"))
    frames = []
    s_off = p_off = m_off = 0
    for i, name in enumerate(meta["images"]):
        h, w = (int(x) for x in data["shapes"][i])
        ns, np_ = int(data["counts_seg"][i]), int(data["counts_pose"][i])
        nbytes = (ns * h * w + 7) // 8
        masks = np.unpackbits(data["seg_masks"][m_off : m_off + nbytes], count=ns * h * w).reshape(ns, h, w)
        frames.append({
            "name": name,
            "seg_boxes": data["seg_boxes"][s_off : s_off + ns],
            "seg_scores": data["seg_scores"][s_off : s_off + ns],
            "masks": masks.astype(bool),
            "pose_boxes": data["pose_boxes"][p_off : p_off + np_],
            "pose_scores": data["pose_scores"][p_off : p_off + np_],
            "kpts": data["pose_kpts"][p_off : p_off + np_],
        })
        s_off, p_off, m_off = s_off + ns, p_off + np_, m_off + nbytes
    return meta, frames


def _imread_bgr(name: str) -> np.ndarray:
    """A fixture image as OpenCV decodes it (BGR), the pixels the reference predictions were made on."""
    bgr = cv2.imread(str(FIX / name))
    assert bgr is not None, f"cannot read {FIX / name}"
    return bgr


@pytest.fixture(scope="module")
def reference():
    return _load()


def _load_dynamic():
    meta = json.loads((FIX / "parity_dynamic.json").read_text())
    data = dict(np.load(FIX / "parity_dynamic.npz"))
    sets = {}
    for s in meta["sets"]:
        frames = []
        off = m_off = 0
        for i, name in enumerate(meta["images"]):
            h, w = (int(x) for x in data["shapes"][i])
            n = int(data[f"{s}__counts"][i])
            nbytes = (n * h * w + 7) // 8
            bits = data[f"{s}__masks"][m_off : m_off + nbytes]
            frames.append({"name": name, "boxes": data[f"{s}__boxes"][off : off + n],
                           "scores": data[f"{s}__scores"][off : off + n],
                           "masks": np.unpackbits(bits, count=n * h * w).reshape(n, h, w).astype(bool),
                           "input_shape": tuple(int(x) for x in data[f"{s}__input_shapes"][i])})
            off, m_off = off + n, m_off + nbytes
        sets[s] = frames
    return meta, sets


@pytest.fixture(scope="module")
def dynamic_reference():
    return _load_dynamic()


def _pairs(ref_boxes: np.ndarray, boxes: np.ndarray, ref_scores: np.ndarray, scores: np.ndarray,
           conf: float) -> np.ndarray:
    """Match reference to applefit's detections; those within 0.01 of the threshold may exist on one side only."""
    iou = box_iou(ref_boxes, boxes) if len(ref_boxes) and len(boxes) else np.zeros((len(ref_boxes), len(boxes)))
    m = greedy_match(iou, 0.5)
    unmatched_ref = ref_scores[m < 0]
    unmatched_ours = np.setdiff1d(np.arange(len(boxes)), m[m >= 0])
    assert np.all(np.abs(unmatched_ref - conf) < 0.01), f"reference detections missing: scores {unmatched_ref}"
    assert np.all(np.abs(scores[unmatched_ours] - conf) < 0.01), f"extra detections: {scores[unmatched_ours]}"
    return m


def _segment_ious(ref_boxes: np.ndarray, ref_scores: np.ndarray, ref_masks: np.ndarray, det, conf: float,
                  box_ious: list[float], mask_ious: list[float]) -> None:
    """Pair one image's reference and applefit detections; append their box and mask IoUs (scores must agree)."""
    m = _pairs(ref_boxes, det.boxes, ref_scores, det.scores, conf)
    for r, o in enumerate(m):
        if o < 0:
            continue
        box_ious.append(box_iou(ref_boxes[r : r + 1], det.boxes[o : o + 1])[0, 0])
        a, b = ref_masks[r], det.masks[o]
        mask_ious.append((a & b).sum() / max((a | b).sum(), 1))
        assert abs(ref_scores[r] - det.scores[o]) < 0.01


def _assert_segment_parity(box_ious: list[float], mask_ious: list[float], n_ref: int, n_ours: int) -> None:
    assert n_ref >= 20, "the fixtures should hold at least 20 detections"
    assert min(box_ious) >= 0.99, f"box IoU {min(box_ious):.4f}"
    assert min(mask_ious) >= 0.98, f"mask IoU {min(mask_ious):.4f}"
    # Same number of detections: _pairs allows a difference only for scores within 0.01 of conf.
    assert len(box_ious) >= n_ref - 2
    assert len(box_ious) >= n_ours - 2


@needs_fixed
def test_segmentation_parity(reference) -> None:
    meta, frames = reference
    model = YoloModel(BUNDLED_SEG, task="segment", imgsz=meta["seg_imgsz"], letterbox="square")  # rect=False there
    n_ref = n_ours = 0
    box_ious: list[float] = []
    mask_ious: list[float] = []
    for f in frames:
        det = model.predict(_imread_bgr(f["name"]), channels="bgr", conf=meta["conf"], iou=meta["iou"])
        assert det.masks is not None
        n_ref, n_ours = n_ref + len(f["seg_boxes"]), n_ours + len(det)
        _segment_ious(f["seg_boxes"], f["seg_scores"], f["masks"], det, meta["conf"], box_ious, mask_ious)
    _assert_segment_parity(box_ious, mask_ious, n_ref, n_ours)


@needs_fixed
def test_pose_parity(reference) -> None:
    meta, frames = reference
    model = YoloModel(BUNDLED_POSE, task="pose")
    errors, n_ref = [], 0
    for f in frames:
        det = model.predict(_imread_bgr(f["name"]), channels="bgr", conf=meta["conf"], iou=meta["iou"])
        assert det.keypoints is not None
        n_ref += len(f["pose_boxes"])
        m = _pairs(f["pose_boxes"], det.boxes, f["pose_scores"], det.scores, meta["conf"])
        for r, o in enumerate(m):
            if o < 0:
                continue
            assert box_iou(f["pose_boxes"][r : r + 1], det.boxes[o : o + 1])[0, 0] >= 0.99
            errors.append(np.abs(f["kpts"][r, :, :2] - det.keypoints[o, :, :2]).max())
            assert np.abs(f["kpts"][r, :, 2] - det.keypoints[o, :, 2]).max() < 0.01
    assert n_ref >= 20
    assert max(errors) <= 1.0, f"keypoints differ by up to {max(errors):.3f} px"


@needs_fixed
def test_rgb_and_bgr_inputs_agree(reference) -> None:
    _, frames = reference
    model = YoloModel(BUNDLED_SEG, task="segment")
    bgr = _imread_bgr(frames[0]["name"])
    a = model.predict(bgr, channels="bgr")
    b = model.predict(np.ascontiguousarray(bgr[..., ::-1]), channels="rgb")
    assert len(a) == len(b)
    assert np.allclose(a.boxes, b.boxes)


@needs_dynamic
@pytest.mark.parametrize("set_name", ["default", "imgsz320"])
def test_dynamic_export_parity_with_ultralytics_default_predict(dynamic_reference, set_name: str) -> None:
    """The default letterbox ("auto") gives ultralytics' rectangle input and the same detections, on any shape."""
    meta, sets = dynamic_reference
    imgsz = meta["sets"][set_name].get("imgsz", 640)  # ultralytics' predict default for a dynamic export: 640
    model = YoloModel(FIX / meta["model"], task="segment", imgsz=imgsz)
    assert model.info.dynamic
    n_ref = n_ours = 0
    box_ious: list[float] = []
    mask_ious: list[float] = []
    shapes: set[tuple[int, ...]] = set()
    for f in sets[set_name]:
        bgr = _imread_bgr(f["name"])
        shapes.add(bgr.shape[:2])
        lb = model.letterbox(bgr.shape[:2])
        if f["input_shape"][0] > 0:  # ultralytics' input shape is known where it found something
            assert lb.input_shape == f["input_shape"], f["name"]
        det = model.predict(bgr, channels="bgr", conf=meta["conf"], iou=meta["iou"])
        assert det.masks is not None
        n_ref, n_ours = n_ref + len(f["boxes"]), n_ours + len(det)
        _segment_ious(f["boxes"], f["scores"], f["masks"], det, meta["conf"], box_ious, mask_ious)
    assert {(480, 640), (720, 1280), (640, 480), (389, 731)} <= shapes  # 4:3, 16:9, portrait, odd
    _assert_segment_parity(box_ious, mask_ious, n_ref, n_ours)


@needs_dynamic
def test_square_letterbox_is_another_input_for_dynamic_exports(dynamic_reference) -> None:
    """letterbox="square" pads dynamic exports to imgsz x imgsz, not ultralytics' rectangle."""
    meta, sets = dynamic_reference
    model = YoloModel(FIX / meta["model"], task="segment", letterbox="square")
    rect = [f["input_shape"] for f in sets["imgsz320"] if f["input_shape"][0] > 0]
    assert rect
    assert all(shape != (320, 320) for shape in rect)  # no frame of the set is square
    for f in sets["imgsz320"]:
        assert model.letterbox(_imread_bgr(f["name"]).shape[:2]).input_shape == (320, 320)


needs_retina = pytest.mark.skipif(not (FIX / "parity_retina.npz").exists() or not BUNDLED_SEG.exists(),
                                  reason="retina parity fixtures absent (scripts/make_parity_fixtures.py --retina)")


@needs_retina
@pytest.mark.parametrize("set_name", ["fixed", "dynamic", "dynamic_imgsz320"])
def test_retina_masks_parity_with_ultralytics(set_name: str) -> None:
    """retina_masks=True: the masks ultralytics resamples from the prototypes straight to the image, on any shape."""
    meta = json.loads((FIX / "parity_retina.json").read_text())["sets"][set_name]
    data = dict(np.load(FIX / "parity_retina.npz"))
    model_path = BUNDLED_SEG if set_name == "fixed" else FIX / meta["model"]
    letterbox = "auto" if meta["predict"].get("rect", True) else "square"  # ultralytics' rect=True: the rectangle
    model = YoloModel(model_path, task="segment", imgsz=meta["predict"].get("imgsz", 640),  # ultralytics: 640
                      letterbox=letterbox)
    off = m_off = n_ref = n_ours = 0
    box_ious: list[float] = []
    mask_ious: list[float] = []
    for i, name in enumerate(meta["images"]):
        h, w = (int(x) for x in data[f"{set_name}__shapes"][i])
        n = int(data[f"{set_name}__counts"][i])
        nbytes = (n * h * w + 7) // 8
        ref_masks = np.unpackbits(data[f"{set_name}__masks"][m_off : m_off + nbytes], count=n * h * w)
        ref_boxes = data[f"{set_name}__boxes"][off : off + n]
        ref_scores = data[f"{set_name}__scores"][off : off + n]
        off, m_off = off + n, m_off + nbytes
        det = model.predict(_imread_bgr(name), channels="bgr", conf=meta["conf"], iou=0.7, retina_masks=True)
        assert det.masks is not None
        n_ref, n_ours = n_ref + n, n_ours + len(det)
        _segment_ious(ref_boxes, ref_scores, ref_masks.reshape(n, h, w).astype(bool), det, meta["conf"],
                      box_ious, mask_ious)
    _assert_segment_parity(box_ious, mask_ious, n_ref, n_ours)


needs_dynamic_pose = pytest.mark.skipif(not (FIX / "parity_dynamic_pose.npz").exists(),
                                        reason="dynamic pose fixtures absent (make_parity_fixtures.py --dynamic-pose)")


@needs_dynamic_pose
@pytest.mark.parametrize("set_name", ["default", "imgsz320"])
def test_dynamic_pose_export_parity_with_ultralytics_default_predict(set_name: str) -> None:
    """The bundled pose weights exported with dynamic=True: same poses and keypoints as ultralytics' predict."""
    meta = json.loads((FIX / "parity_dynamic.json").read_text())
    pose = meta["pose"]
    data = dict(np.load(FIX / "parity_dynamic_pose.npz"))
    imgsz = meta["sets"][set_name].get("imgsz", 640)
    model = YoloModel(FIX / pose["model"], task="pose", imgsz=imgsz)
    assert model.info.dynamic
    errors, n_ref, n_pairs, off = [], 0, 0, 0
    for i, name in enumerate(meta["images"]):
        n = int(data[f"{set_name}__counts"][i])
        boxes, scores = data[f"{set_name}__boxes"][off : off + n], data[f"{set_name}__scores"][off : off + n]
        kpts = data[f"{set_name}__kpts"][off : off + n]
        off += n
        det = model.predict(_imread_bgr(name), channels="bgr", conf=pose["conf"], iou=meta["iou"])
        assert det.keypoints is not None
        n_ref += n
        m = _pairs(boxes, det.boxes, scores, det.scores, pose["conf"])
        for r, o in enumerate(m):
            if o < 0:
                continue
            n_pairs += 1
            assert box_iou(boxes[r : r + 1], det.boxes[o : o + 1])[0, 0] >= 0.99
            errors.append(np.abs(kpts[r, :, :2] - det.keypoints[o, :, :2]).max())
            assert np.abs(kpts[r, :, 2] - det.keypoints[o, :, 2]).max() < 0.01
    assert n_ref >= 20
    assert n_pairs >= n_ref - 2
    assert max(errors) <= 1.0, f"keypoints differ by up to {max(errors):.3f} px"
