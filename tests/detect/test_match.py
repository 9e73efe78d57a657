"""Pose-to-mask matching, NMS, letterbox geometry and label conversion on constructed cases."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from applefit.detect import Letterbox, box_iou, mask_boxes, match_pose_to_masks, nms
from applefit.detect.decode import decode_masks
from applefit.errors import InputError
from applefit.training.labels import keep_instances, mask_to_polygon, pose_lines, segment_lines

H, W = 120, 160


def disc(cx: float, cy: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    inside: np.ndarray = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    return inside


def kp_for(cx: float, cy: float, r: float, conf: float = 0.9) -> np.ndarray:
    """Stem at the top, base points low left/right, as the pose model reports them."""
    return np.array([[cx, cy - r, conf], [cx - 0.7 * r, cy + 0.7 * r, conf], [cx + 0.7 * r, cy + 0.7 * r, conf]])


def test_match_assigns_each_pose_to_its_mask_regardless_of_order() -> None:
    apples = [(30, 40, 15), (80, 60, 20), (130, 50, 12)]
    masks = np.stack([disc(*a) for a in apples])
    boxes = mask_boxes(masks)
    order = [2, 0, 1]  # pose detections come in another order, with slightly different boxes
    pose_boxes = boxes[order] + np.array([1.0, -1.0, 2.0, 1.0])
    kps = np.stack([kp_for(*apples[i]) for i in order])
    index = match_pose_to_masks(boxes, masks, pose_boxes, kps)
    assert index.tolist() == [1, 2, 0]


def test_match_uses_keypoints_when_boxes_are_ambiguous() -> None:
    # Two overlapping apples: a pose box halfway between them, whose keypoints lie on apple 1.
    a, b = (60, 60, 20), (85, 60, 20)
    masks = np.stack([disc(*a), disc(*b)])
    boxes = mask_boxes(masks)
    pose_box = (boxes[0] + boxes[1]) / 2 + np.array([3.0, 0, 3.0, 0])  # IoU with apple 1 a bit higher
    pose_box_a = pose_box - np.array([6.0, 0, 6.0, 0])  # IoU with apple 0 higher
    iou = box_iou(np.stack([pose_box_a]), boxes)[0]
    assert iou[0] > iou[1]
    # ... but its keypoints sit on apple 1 (and off apple 0): keypoints must win.
    kp = np.array([[100.0, 45.0, 0.9], [95.0, 75.0, 0.9], [102.0, 70.0, 0.9]])
    index = match_pose_to_masks(boxes, masks, pose_box_a[None], kp[None])
    assert index.tolist() == [-1, 0]


def test_match_leaves_unmatched_masks_and_rejects_far_poses() -> None:
    masks = np.stack([disc(40, 40, 15), disc(120, 80, 15)])
    boxes = mask_boxes(masks)
    far_box = np.array([[0.0, 90.0, 20.0, 119.0]])
    index = match_pose_to_masks(boxes, masks, far_box, kp_for(10, 105, 10)[None])
    assert index.tolist() == [-1, -1]
    # A pose on mask 1 only: mask 0 stays unmatched.
    index = match_pose_to_masks(boxes, masks, boxes[1:2], kp_for(120, 80, 15)[None])
    assert index.tolist() == [-1, 0]
    # Empty inputs.
    assert match_pose_to_masks(boxes, masks, np.zeros((0, 4)), np.zeros((0, 3, 3))).tolist() == [-1, -1]
    assert match_pose_to_masks(np.zeros((0, 4)), np.zeros((0, H, W), bool), boxes, np.zeros((2, 3, 3))).size == 0


def test_match_with_hidden_keypoints_falls_back_to_the_box() -> None:
    masks = disc(60, 60, 20)[None]
    boxes = mask_boxes(masks)
    kp = kp_for(60, 60, 20, conf=0.05)  # nothing confident
    assert match_pose_to_masks(boxes, masks, boxes, kp[None]).tolist() == [0]


def test_match_rejects_bad_shapes() -> None:
    masks = disc(60, 60, 20)[None]
    with pytest.raises(InputError):
        match_pose_to_masks(mask_boxes(masks), masks, mask_boxes(masks), np.zeros((1, 3)))


def test_nms_suppresses_overlaps_by_score() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 9.0]], dtype=np.float32)
    scores = np.array([0.5, 0.9, 0.3, 0.4], dtype=np.float32)
    keep = nms(boxes, scores, 0.5)
    assert keep.tolist() == [1, 2]  # box 1 (best) removes 0 and 3 (IoU > 0.5); 2 is apart
    assert nms(boxes, scores, 0.99).tolist() == [1, 0, 3, 2]


def test_letterbox_matches_ultralytics_arithmetic() -> None:
    # 640x480 into 320x320: scale 0.5, content 320x240, padding 40 top and bottom.
    lb = Letterbox.compute((480, 640), (320, 320))
    assert (lb.resized_shape, lb.top, lb.left) == ((240, 320), 40, 0)
    # 1280x720 into 416: scale 0.325, content 416x234, 182 rows of padding: 91 / 91.
    lb2 = Letterbox.compute((720, 1280), (416, 416))
    assert (lb2.resized_shape, lb2.top, lb2.left) == ((234, 416), 91, 0)
    # Odd padding (7 rows) goes 3 top / 4 bottom as ultralytics' round(dh/2 -/+ 0.1).
    lb3 = Letterbox.compute((100, 200), (64, 128))
    assert lb3.resized_shape == (64, 128)
    assert lb3.top == 0
    lb4 = Letterbox.compute((57, 100), (64, 100))
    assert lb4.top == 3
    img = np.full((480, 640, 3), 7, np.uint8)
    out = lb.apply(img)
    assert out.shape == (320, 320, 3)
    assert out[0, 0, 0] == 114
    assert out[160, 160, 0] == 7
    # Boxes and points map back exactly.
    b = lb.boxes_to_orig(np.array([[10.0, 50.0, 110.0, 150.0]]))
    assert np.allclose(b, [[20.0, 20.0, 220.0, 220.0]])
    p = lb.points_to_orig(np.array([[[10.0, 50.0, 0.7]]]))
    assert np.allclose(p, [[[20.0, 20.0, 0.7]]])
    # Auto (minimum rectangle) padding only to the stride.
    lb5 = Letterbox.compute((480, 640), (320, 320), auto=True)
    assert lb5.input_shape == (256, 320)
    assert lb5.top == 8


@pytest.mark.parametrize(("orig_shape", "imgsz", "input_shape", "resized", "top", "left"), [
    ((480, 640), 640, (480, 640), (480, 640), 0, 0),  # the example: 640x480 at 640 stays 640x480
    ((480, 640), 416, (320, 416), (312, 416), 4, 0),
    ((720, 1280), 640, (384, 640), (360, 640), 12, 0),
    ((720, 1280), 320, (192, 320), (180, 320), 6, 0),
    ((640, 480), 320, (320, 256), (320, 240), 0, 8),  # portrait
    ((1920, 1080), 640, (640, 384), (640, 360), 0, 12),  # portrait 1080x1920
    ((500, 333), 320, (320, 224), (320, 213), 0, 5),  # odd padding: 11 columns, 5 left / 6 right
])
def test_auto_letterbox_is_the_smallest_stride_aligned_rectangle(orig_shape: tuple[int, int], imgsz: int,
                                                                 input_shape: tuple[int, int],
                                                                 resized: tuple[int, int], top: int,
                                                                 left: int) -> None:
    lb = Letterbox.compute(orig_shape, (imgsz, imgsz), stride=32, auto=True)
    assert (lb.input_shape, lb.resized_shape, lb.top, lb.left) == (input_shape, resized, top, left)
    ih, iw = lb.input_shape
    nh, nw = lb.resized_shape
    assert (ih % 32, iw % 32) == (0, 0)
    assert 0 <= ih - nh < 32  # no whole stride of padding left
    assert 0 <= iw - nw < 32
    assert max(nh, nw) == imgsz  # scaled as the square letterbox: the longer side fills imgsz
    square = Letterbox.compute(orig_shape, (imgsz, imgsz), stride=32)
    assert square.resized_shape == lb.resized_shape
    assert square.input_shape == (imgsz, imgsz)


def _mask_case(orig_shape: tuple[int, int], seed: int) -> tuple[Letterbox, np.ndarray, np.ndarray, np.ndarray]:
    """A 64 px input with 16x16 prototypes: letterbox, prototypes, 6 detections' coefficients and input boxes."""
    rng = np.random.default_rng(seed)
    protos = rng.normal(size=(32, 16, 16)).astype(np.float32)
    coeffs = rng.normal(size=(6, 32)).astype(np.float32)
    xy = rng.uniform(-4, 60, size=(6, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(3, 30, size=(6, 2))], axis=1).astype(np.float32)
    return Letterbox.compute(orig_shape, (64, 64)), protos, coeffs, boxes


@pytest.mark.parametrize("orig_shape", [(120, 160), (48, 64), (97, 131)])
def test_box_wise_mask_decoding_equals_the_full_frame_computation(orig_shape: tuple[int, int]) -> None:
    """decode_masks works per box; the reference resamples whole frames as ultralytics does."""
    lb, protos, coeffs, boxes = _mask_case(orig_shape, 3)
    masks, nonempty = decode_masks(protos, coeffs, boxes, lb)
    logits = (coeffs @ protos.reshape(32, -1)).reshape(6, 16, 16)
    h, w = orig_shape
    nh, nw = lb.resized_shape
    for k in range(6):
        up = cv2.resize(logits[k], (64, 64), interpolation=cv2.INTER_LINEAR) > 0
        rows, cols = np.arange(64)[:, None], np.arange(64)[None, :]
        up &= (cols >= boxes[k, 0]) & (cols < boxes[k, 2]) & (rows >= boxes[k, 1]) & (rows < boxes[k, 3])
        assert nonempty[k] == up.any()
        content = up[lb.top : lb.top + nh, lb.left : lb.left + nw].astype(np.float32)
        ref = cv2.resize(content, (w, h), interpolation=cv2.INTER_LINEAR) > 0.5
        assert (ref != masks[k]).sum() <= 2, f"mask {k}: {(ref != masks[k]).sum()} pixels differ"


@pytest.mark.parametrize("orig_shape", [(120, 160), (48, 64), (97, 131), (100, 64), (64, 101)])
def test_native_mask_decoding_equals_the_full_frame_retina_computation(orig_shape: tuple[int, int]) -> None:
    """decode_masks(native=True) works per box; the reference resamples whole frames in ultralytics' two steps."""
    lb, protos, coeffs, boxes_in = _mask_case(orig_shape, 4)
    masks, nonempty = decode_masks(protos, coeffs, boxes_in, lb, native=True)
    boxes = lb.boxes_to_orig(boxes_in)
    logits = (coeffs @ protos.reshape(32, -1)).reshape(6, 16, 16)
    h, w = orig_shape
    gain = min(64 / h, 64 / w)
    pad = (64 - round(h * gain)) | (64 - round(w * gain))
    f = 4 // math.gcd(4, pad | pad // 2)  # ultralytics: the padding on whole cells of the upsampled grid
    g = min(16 * f / h, 16 * f / w)
    ch, cw = round(h * g), round(w * g)
    top, left = round((16 * f - ch) / 2 - 0.1), round((16 * f - cw) / 2 - 0.1)
    rows, cols = np.arange(h)[:, None], np.arange(w)[None, :]
    for k in range(6):
        up = cv2.resize(logits[k], (16 * f, 16 * f), interpolation=cv2.INTER_LINEAR) if f > 1 else logits[k]
        ref = cv2.resize(up[top : top + ch, left : left + cw], (w, h), interpolation=cv2.INTER_LINEAR) > 0
        ref &= (cols >= boxes[k, 0]) & (cols < boxes[k, 2]) & (rows >= boxes[k, 1]) & (rows < boxes[k, 3])
        assert nonempty[k] == masks[k].any()
        assert (ref != masks[k]).sum() <= 2, f"mask {k}: {(ref != masks[k]).sum()} pixels differ"


def test_polygon_labels_refill_the_mask_even_when_split() -> None:
    m = disc(80, 60, 30)
    m[:, 78:83] = False  # a branch splits the visible mask in two parts
    poly = mask_to_polygon(m)
    refill = np.zeros((H, W), np.uint8)
    cv2.fillPoly(refill, [np.round(poly).astype(np.int32)], 1)
    refill = refill.astype(bool)
    iou = (refill & m).sum() / (refill | m).sum()
    assert iou > 0.95
    assert refill[60, 60]
    assert refill[60, 100]
    assert len(mask_to_polygon(np.zeros((H, W), bool))) == 0


def test_label_lines_are_normalised_and_follow_the_policy() -> None:
    masks = np.stack([disc(80, 60, 30), disc(20, 20, 3), disc(120, 90, 20)])
    keep = keep_instances(masks, np.array([0.9, 1.0, 0.1]))
    assert keep.tolist() == [True, False, False]  # too small; too hidden
    seg = segment_lines(masks, keep)
    assert len(seg) == 1
    vals = np.array(seg[0].split()[1:], float)
    assert vals.min() >= 0
    assert vals.max() <= 1
    assert len(vals) % 2 == 0
    kp = np.zeros((3, 3, 3))
    kp[0] = [[80, 30, 1.0], [60, 80, 0.0], [100, 80, 1.0]]
    pose = pose_lines(masks, kp, keep)
    v = np.array(pose[0].split()[1:], float)
    assert np.allclose(v[:4], [80.5 / W, 60.5 / H, 61 / W, 61 / H], atol=1e-5)  # edges: x2 = last column + 1
    assert np.allclose(v[4:].reshape(3, 3), [[0.5, 0.25, 2.0], [0.0, 0.0, 0.0], [100 / W, 80 / H, 2.0]], atol=1e-6)


def test_write_datasets_gives_yolo_files_consistent_with_the_truth(tmp_path: Path) -> None:
    from applefit.synth import render_frame
    from applefit.training.train import SEED_BASE, write_datasets

    paths = write_datasets(tmp_path, {"train": 2, "val": 1})
    assert "flip_idx: [0, 2, 1]" in paths["pose"].read_text()
    assert "kpt_shape: [3, 3]" in paths["pose"].read_text()
    seed = SEED_BASE["train"] + 1
    frame = render_frame(seed)
    name = f"train_{seed:07d}"
    assert (tmp_path / "segment" / "images" / "train" / f"{name}.png").exists()
    seg = (tmp_path / "segment" / "labels" / "train" / f"{name}.txt").read_text().split("\n")
    pose = (tmp_path / "pose" / "labels" / "train" / f"{name}.txt").read_text().split("\n")
    seg, pose = [s for s in seg if s], [p for p in pose if p]
    vis = np.array([a.visible_fraction for a in frame.apples])
    keep = keep_instances(frame.masks, vis)
    assert len(seg) == len(pose) == keep.sum()
    h, w = frame.masks.shape[1:]
    for line, m in zip(seg, frame.masks[keep], strict=True):
        poly = np.array(line.split()[1:], float).reshape(-1, 2) * [w, h]
        refill = np.zeros((h, w), np.uint8)
        cv2.fillPoly(refill, [np.round(poly).astype(np.int32)], 1)
        assert (refill.astype(bool) & m).sum() / (refill.astype(bool) | m).sum() > 0.8


def test_tree_row_scenes_are_written_with_their_own_truth(tmp_path: Path) -> None:
    from applefit.training.train import SEED_BASE, _render, write_datasets

    write_datasets(tmp_path, {"train": 1}, seed_offset=50_000, scenes="treerow")
    seed = SEED_BASE["train"] + 50_000
    frame = _render(seed, "treerow")
    name = f"train_{seed:07d}"
    written = cv2.imread(str(tmp_path / "segment" / "images" / "train" / f"{name}.png"))
    assert written is not None
    np.testing.assert_array_equal(written[..., ::-1], frame.rgb)  # the same view, rendered again from its seed
    vis = np.array([a.visible_fraction for a in frame.apples])
    keep = keep_instances(frame.masks, vis)
    assert keep.sum() >= 1
    lines = [s for s in (tmp_path / "segment" / "labels" / "train" / f"{name}.txt").read_text().split("\n") if s]
    assert len(lines) == keep.sum()
    with pytest.raises(InputError, match="scenes"):
        write_datasets(tmp_path, {"train": 1}, scenes="orchard")
