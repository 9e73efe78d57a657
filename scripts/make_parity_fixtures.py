#!/usr/bin/env python3
"""Reference predictions of ultralytics itself for the parity test (tests/detect/test_parity.py).

Needs the train extra (torch + ultralytics, .venv-train). Two sets, each written only when asked:

    # fixed-size set: the bundled models, square letterbox (parity.npz, parity.json)
    .venv-train/bin/python scripts/make_parity_fixtures.py --fixed \
        --seg applefit/models/apple_seg.onnx --pose applefit/models/apple_pose.onnx
    # dynamic set: a YOLO11n-seg model trained briefly here and exported with dynamic=True
    .venv-train/bin/python scripts/make_parity_fixtures.py --dynamic --train-dynamic 5 --dyn-conf 0.05 \
        --dynamic-pose applefit/training/checkpoints/apple_pose.pt

**Fixed set.** Renders synthetic frames (seeds 300000+, never used for training), stores each as a
JPEG (quality 92, to keep the fixtures small; the JPEG-decoded pixels are the reference input),
runs ``YOLO.predict`` on the decoded BGR image at each model's export size with the predict
defaults conf=0.25, iou=0.7 and ``rect=False`` (a square letterbox: the input of a fixed-size
export, and of the bundled dynamic segmentation export with ``letterbox="square"``), and saves
boxes, scores, keypoints and masks (resized to the image with ultralytics' own ``scale_masks``,
> 0.5, then ``np.packbits``) in parity.npz. The committed parity.npz was made from the bundled
ONNX files themselves (24 Dec 2026, when the segmentation model became a 576 px dynamic export of
applefit/training/checkpoints/apple_seg.pt; before, from the original .pt weights, since lost).

**Dynamic set.** ``--train-dynamic MINUTES`` trains ``yolo11n-seg.yaml`` from scratch (no
pretrained weights) for that wall time at 320 px on a small rendered dataset (400 + 40 frames,
seed offset 50000), exports it to ONNX with ``dynamic=True`` (opset 17, simplified) and stores
its conv weights as int8 with one scale per output channel and a DequantizeLinear (computation stays
float32; the file is a quarter of the size): tests/fixtures/detect/yolo11n_seg_dynamic.onnx. Then
``YOLO(onnx).predict`` with its defaults (``rect=True``: the smallest stride-aligned rectangle;
no ``imgsz`` given, so ultralytics' 640) and again with ``imgsz=320`` (the export size, which
applefit takes from the metadata) runs on frames of several shapes: 640x480, 1280x720, a
480x640 portrait camera and a 731x389 crop. Boxes, scores, masks and ultralytics' input shape
per image go to parity_dynamic.npz / parity_dynamic.json. ``--dynamic-pose PT`` adds a pose model
to the set: the recovered bundled pose checkpoint exported the same way (dynamic, 320 px, int8
weights; apple_pose_dynamic.onnx), its predictions at conf 0.25 in parity_dynamic_pose.npz.
The script also checks applefit's
letterbox against ultralytics' ``LetterBox`` pixel for pixel on many random shapes.

**Retina set** (``--retina``): ``YOLO(onnx).predict(..., retina_masks=True)`` on the images both sets
above already hold (read back from their JPEGs): the bundled segmentation export (square input) on the
fixed set's frames, the dynamic YOLO11n-seg export (its rectangle input, imgsz 640 and 320) on the
dynamic set's; boxes, scores and masks (at image size, as that option gives them) in
parity_retina.npz / parity_retina.json. applefit's ``retina_masks`` must give the same masks.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "fixtures" / "detect"
CKPT = ROOT / "applefit" / "training" / "checkpoints"
SEED0 = 300_000
DYN_SEED0 = 302_000
DYN_ONNX = "yolo11n_seg_dynamic.onnx"
DYN_POSE_ONNX = "apple_pose_dynamic.onnx"
DYN_IMGSZ = 320
CONF, IOU = 0.25, 0.7


def _setup_ultralytics() -> Any:
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / "runs/.ultralytics"))
    import ultralytics
    from ultralytics import settings

    settings.update({"sync": False})
    return ultralytics


def _write_jpeg(path: Path, rgb: np.ndarray) -> np.ndarray:
    """Store ``rgb`` as JPEG (quality 92) and return the decoded BGR pixels (the reference input)."""
    import cv2

    cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 92])
    bgr = cv2.imread(str(path))
    if bgr is None:
        raise OSError(f"cannot read back {path}")
    return bgr


def _image_masks(result: Any, shape: tuple[int, int]) -> np.ndarray:
    """(N, h, w) bool masks of an ultralytics result at image size (its own ``scale_masks``, > 0.5)."""
    from ultralytics.utils import ops

    if result.masks is None or not len(result.boxes):
        return np.zeros((0, *shape), bool)
    masks = ops.scale_masks(result.masks.data[None].float(), shape)[0] > 0.5
    return np.asarray(masks.cpu().numpy(), dtype=bool)


def make_fixed(args: argparse.Namespace) -> None:
    import torch
    from ultralytics import YOLO

    from applefit.camera import D435_640x480, D435_1280x720
    from applefit.synth import render_frame

    ul = _setup_ultralytics()
    seg, pose = YOLO(str(args.seg)), YOLO(str(args.pose))
    records: dict[str, list[np.ndarray]] = {k: [] for k in (
        "seg_boxes", "seg_scores", "seg_masks", "pose_boxes", "pose_scores", "pose_kpts")}
    counts_seg, counts_pose, names, shapes = [], [], [], []
    jobs = [(SEED0 + i, D435_640x480) for i in range(args.n)] + [(SEED0 + 1000 + i, D435_1280x720)
                                                                  for i in range(args.n_hd)]
    for seed, K in jobs:
        name = f"parity_{seed}.jpg"
        bgr = _write_jpeg(args.out / name, render_frame(seed, intrinsics=K).rgb)
        h, w = bgr.shape[:2]
        # rect=False: square letterbox, the input of the fixed-size ONNX export. (For .pt weights
        # YOLO.predict defaults to rect=True, a minimum-rectangle 320x256 input: another image.)
        kw = {"conf": CONF, "iou": IOU, "verbose": False, "device": "cpu", "rect": False}
        rs = seg.predict(bgr, imgsz=args.seg_imgsz, **kw)[0]
        rp = pose.predict(bgr, imgsz=args.pose_imgsz, **kw)[0]
        masks = _image_masks(rs, (h, w))
        records["seg_boxes"].append(rs.boxes.xyxy.cpu().numpy().astype(np.float32))
        records["seg_scores"].append(rs.boxes.conf.cpu().numpy().astype(np.float32))
        records["seg_masks"].append(np.packbits(masks.reshape(-1)))  # per image, all masks, row-major (N, h, w)
        records["pose_boxes"].append(rp.boxes.xyxy.cpu().numpy().astype(np.float32))
        records["pose_scores"].append(rp.boxes.conf.cpu().numpy().astype(np.float32))
        kd = rp.keypoints.data.cpu().numpy() if rp.keypoints is not None else np.zeros((0, 3, 3))
        records["pose_kpts"].append(kd.astype(np.float32).reshape(-1, 3, 3))
        counts_seg.append(len(rs.boxes))
        counts_pose.append(len(rp.boxes))
        names.append(name)
        shapes.append((h, w))
        print(f"{name}: {len(rs.boxes)} masks, {len(rp.boxes)} poses")

    arrays = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in records.items()}
    # Masks of image i: the next ceil(n_i * h_i * w_i / 8) bytes.
    np.savez_compressed(args.out / "parity.npz", allow_pickle=False, counts_seg=np.array(counts_seg),
                        counts_pose=np.array(counts_pose), shapes=np.array(shapes), **arrays)
    meta = {"images": names, "conf": CONF, "iou": IOU, "seg_imgsz": args.seg_imgsz, "pose_imgsz": args.pose_imgsz,
            "ultralytics": ul.__version__, "torch": torch.__version__,
            "seg_weights": str(args.seg.name), "pose_weights": str(args.pose.name),
            "seeds": [s for s, _ in jobs], "command": " ".join(["scripts/make_parity_fixtures.py", *sys.argv[1:]])}
    (args.out / "parity.json").write_text(json.dumps(meta, indent=1))


# --------------------------------------------------------------------------------------- dynamic set


def int8_weights(src: Path, dst: Path) -> None:
    """Copy an ONNX model with each conv weight stored as int8 (symmetric, one scale per output channel)
    and a DequantizeLinear back to float32 in the graph; biases and small constants stay float32.

    The graph still computes in float32 (only the stored weights are rounded, to 1/127 of each channel's
    largest weight), and the file is a quarter of the size: a test fixture of a few MB.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model = onnx.load(str(src))
    graph = model.graph
    keep, dq = [], []
    for init in graph.initializer:
        w = numpy_helper.to_array(init)
        if init.data_type != TensorProto.FLOAT or w.ndim < 2 or w.size < 64:
            keep.append(init)
            continue
        peak = np.abs(w.reshape(w.shape[0], -1)).max(axis=1)
        scale = np.where(peak > 0, peak / 127.0, 1.0).astype(np.float32)
        q = np.clip(np.round(w / scale.reshape(-1, *([1] * (w.ndim - 1)))), -127, 127).astype(np.int8)
        names = (f"{init.name}__q", f"{init.name}__scale", f"{init.name}__zero")
        keep += [numpy_helper.from_array(q, names[0]), numpy_helper.from_array(scale, names[1]),
                 numpy_helper.from_array(np.zeros(w.shape[0], np.int8), names[2])]
        dq.append(helper.make_node("DequantizeLinear", list(names), [init.name], axis=0, name=f"{init.name}__dq"))
    del graph.initializer[:]
    graph.initializer.extend(keep)
    nodes = dq + list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes)
    onnx.checker.check_model(model)
    onnx.save(model, str(dst))


def train_dynamic(*, minutes: float, data_root: Path) -> tuple[Path, dict[str, Any]]:
    """Train yolo11n-seg.yaml from scratch for ``minutes`` at 320 px; returns its float32 dynamic ONNX export."""
    from ultralytics import YOLO

    from applefit.training.train import write_datasets

    if not (data_root / "segment.yaml").exists():
        write_datasets(data_root, {"train": 400, "val": 40}, jobs=2, seed_offset=50_000)
    t0 = time.time()
    model = YOLO("yolo11n-seg.yaml")
    model.train(data=str((data_root / "segment.yaml").resolve()), imgsz=DYN_IMGSZ, time=minutes / 60, batch=16,
                nbs=16, workers=2, device="cpu", amp=False, plots=False, cache="ram", optimizer="AdamW", lr0=0.002,
                warmup_epochs=1, close_mosaic=1, seed=0, deterministic=True, patience=1000,
                project=str((ROOT / "runs/parity11").resolve()), name="yolo11n_seg", exist_ok=True)
    train_s = time.time() - t0
    best = ROOT / "runs/parity11/yolo11n_seg/weights/best.pt"
    onnx_path = Path(YOLO(str(best)).export(format="onnx", imgsz=DYN_IMGSZ, dynamic=True, simplify=True,
                                            opset=17, device="cpu"))
    return onnx_path, {"train_minutes": round(train_s / 60, 1), "weights": str(best.relative_to(ROOT))}


def letterbox_check(n: int = 500) -> int:
    """Pixel-exact comparison of applefit's Letterbox with ultralytics' LetterBox (auto and square)."""
    from ultralytics.data.augment import LetterBox

    from applefit.detect import Letterbox

    rng = np.random.default_rng(0)
    cases = [((480, 640), 640), ((480, 640), 416), ((720, 1280), 640), ((640, 480), 320), ((1920, 1080), 640)]
    cases += [((int(rng.integers(20, 2000)), int(rng.integers(20, 2000))), 32 * int(rng.integers(2, 21)))
              for _ in range(n)]
    bad = 0
    for (h, w), s in cases:
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        for auto in (True, False):
            ref = LetterBox((s, s), auto=auto, stride=32)(image=img)
            ours = Letterbox.compute((h, w), (s, s), stride=32, auto=auto).apply(img)
            bad += int(ref.shape != ours.shape or not np.array_equal(ref, ours))
    print(f"letterbox: {2 * len(cases)} shapes x modes, {bad} differ from ultralytics LetterBox")
    return bad


def dynamic_frames() -> list[tuple[str, np.ndarray]]:
    """(name, rgb) of the dynamic set: 640x480, 1280x720, a 480x640 portrait camera, a 731x389 crop."""
    from applefit.camera import CameraIntrinsics, D435_640x480, D435_1280x720
    from applefit.synth import render_frame

    k = D435_640x480
    portrait = CameraIntrinsics(fx=k.fy, fy=k.fx, cx=k.cy, cy=k.cx, width=k.height, height=k.width)
    frames = []
    seed = DYN_SEED0
    for kind, K, count in (("vga", D435_640x480, 2), ("hd", D435_1280x720, 4), ("portrait", portrait, 4),
                           ("crop", D435_1280x720, 2)):
        for _ in range(count):
            rgb = render_frame(seed, intrinsics=K).rgb
            if kind == "crop":
                rgb = np.ascontiguousarray(rgb[200:589, 300:1031])
            frames.append((f"parity_dyn_{seed}_{rgb.shape[1]}x{rgb.shape[0]}.jpg", rgb))
            seed += 1
    return frames


def make_dynamic(args: argparse.Namespace) -> None:
    import torch
    from ultralytics import YOLO

    ul = _setup_ultralytics()
    onnx_path = args.out / DYN_ONNX
    trained: dict[str, Any] = {}
    src = args.dynamic_export
    if args.train_dynamic:
        src, trained = train_dynamic(minutes=args.train_dynamic, data_root=ROOT / "runs/parity11/data")
        print("trained", trained)
    if src is not None:
        int8_weights(src, onnx_path)
        trained |= {"float32_export_bytes": src.stat().st_size, "bytes": onnx_path.stat().st_size}
    elif (args.out / "parity_dynamic.json").exists():  # the committed model: keep what is known about it
        trained = json.loads((args.out / "parity_dynamic.json").read_text())["export"]
    if letterbox_check():
        raise SystemExit("applefit's letterbox differs from ultralytics'")
    model = YOLO(str(onnx_path), task="segment")
    sets: dict[str, dict[str, Any]] = {"default": {}, f"imgsz{DYN_IMGSZ}": {"imgsz": DYN_IMGSZ}}
    rec: dict[str, dict[str, list[np.ndarray]]] = {s: {k: [] for k in ("boxes", "scores", "masks", "counts",
                                                                      "input_shapes")} for s in sets}
    names, shapes = [], []
    for name, rgb in dynamic_frames():
        bgr = _write_jpeg(args.out / name, rgb)
        h, w = bgr.shape[:2]
        names.append(name)
        shapes.append((h, w))
        line = [name]
        for s, kw in sets.items():
            r = model.predict(bgr, conf=args.dyn_conf, iou=IOU, verbose=False, device="cpu", **kw)[0]  # rect=True
            masks = _image_masks(r, (h, w))
            # Masks of a result are at the network input size: that is ultralytics' letterbox shape.
            in_shape = tuple(r.masks.data.shape[1:]) if r.masks is not None and len(r.boxes) else (-1, -1)
            rec[s]["boxes"].append(r.boxes.xyxy.cpu().numpy().astype(np.float32).reshape(-1, 4))
            rec[s]["scores"].append(r.boxes.conf.cpu().numpy().astype(np.float32).reshape(-1))
            rec[s]["masks"].append(np.packbits(masks.reshape(-1)))
            rec[s]["counts"].append(np.array([len(r.boxes)]))
            rec[s]["input_shapes"].append(np.array([in_shape]))
            line.append(f"{s}: {len(r.boxes)} masks, input {in_shape[1]}x{in_shape[0]}")
        print(", ".join(line))
    arrays = {f"{s}__{k}": np.concatenate(v) for s, d in rec.items() for k, v in d.items()}
    np.savez_compressed(args.out / "parity_dynamic.npz", allow_pickle=False, shapes=np.array(shapes), **arrays)
    meta = {"images": names, "conf": args.dyn_conf, "iou": IOU, "model": DYN_ONNX, "sets": sets,
            "export": {"arch": "yolo11n-seg.yaml", "imgsz": DYN_IMGSZ, "dynamic": True, "opset": 17,
                       **trained, "weights_stored": "int8 per output channel + DequantizeLinear"},
            "ultralytics": ul.__version__, "torch": torch.__version__,
            "command": " ".join(["scripts/make_parity_fixtures.py", *sys.argv[1:]])}
    if args.dynamic_pose is not None:
        meta["pose"] = make_dynamic_pose(args, names, sets)
    elif "pose" in (old := json.loads((args.out / "parity_dynamic.json").read_text())
                    if (args.out / "parity_dynamic.json").exists() else {}):
        meta["pose"] = old["pose"]  # the pose set is written only when asked; keep its description
    (args.out / "parity_dynamic.json").write_text(json.dumps(meta, indent=1) + "\n")


def make_dynamic_pose(args: argparse.Namespace, names: list[str], sets: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The pose part of the dynamic set: the .pt exported with dynamic=True (int8 weights), predict defaults."""
    import shutil

    import cv2
    from ultralytics import YOLO

    work = ROOT / "runs/parity11/pose_export"  # ultralytics writes the export beside the weights: not there
    work.mkdir(parents=True, exist_ok=True)
    weights = Path(shutil.copyfile(args.dynamic_pose, work / args.dynamic_pose.name))
    export = Path(YOLO(str(weights)).export(format="onnx", imgsz=DYN_IMGSZ, dynamic=True, simplify=True, opset=17,
                                            device="cpu"))
    onnx_path = args.out / DYN_POSE_ONNX
    int8_weights(export, onnx_path)
    model = YOLO(str(onnx_path), task="pose")
    rec: dict[str, dict[str, list[np.ndarray]]] = {s: {k: [] for k in ("boxes", "scores", "kpts", "counts")}
                                                   for s in sets}
    for name in names:
        bgr = cv2.imread(str(args.out / name))
        line = [name]
        for s, kw in sets.items():
            r = model.predict(bgr, conf=CONF, iou=IOU, verbose=False, device="cpu", **kw)[0]  # rect=True
            kd = r.keypoints.data.cpu().numpy() if r.keypoints is not None else np.zeros((0, 3, 3))
            rec[s]["boxes"].append(r.boxes.xyxy.cpu().numpy().astype(np.float32).reshape(-1, 4))
            rec[s]["scores"].append(r.boxes.conf.cpu().numpy().astype(np.float32).reshape(-1))
            rec[s]["kpts"].append(kd.astype(np.float32).reshape(-1, 3, 3))
            rec[s]["counts"].append(np.array([len(r.boxes)]))
            line.append(f"{s}: {len(r.boxes)} poses")
        print(", ".join(line))
    arrays = {f"{s}__{k}": np.concatenate(v) for s, d in rec.items() for k, v in d.items()}
    np.savez_compressed(args.out / "parity_dynamic_pose.npz", allow_pickle=False, **arrays)
    return {"model": DYN_POSE_ONNX, "conf": CONF, "weights": str(args.dynamic_pose.resolve().relative_to(ROOT)),
            "export": {"imgsz": DYN_IMGSZ, "dynamic": True, "opset": 17, "float32_export_bytes": export.stat().st_size,
                       "bytes": onnx_path.stat().st_size,
                       "weights_stored": "int8 per output channel + DequantizeLinear"}}


def make_retina(args: argparse.Namespace) -> None:
    import cv2
    import torch
    from ultralytics import YOLO

    from applefit.detect import BUNDLED_SEG

    ul = _setup_ultralytics()
    fixed = json.loads((args.out / "parity.json").read_text())
    dynamic = json.loads((args.out / "parity_dynamic.json").read_text())
    sets: dict[str, dict[str, Any]] = {
        "fixed": {"model": str(BUNDLED_SEG), "images": fixed["images"], "kw": {"imgsz": args.seg_imgsz, "rect": False}},
        "dynamic": {"model": str(args.out / DYN_ONNX), "images": dynamic["images"], "kw": {}},
        f"dynamic_imgsz{DYN_IMGSZ}": {"model": str(args.out / DYN_ONNX), "images": dynamic["images"],
                                      "kw": {"imgsz": DYN_IMGSZ}},
    }
    conf = {"fixed": CONF, "dynamic": dynamic["conf"], f"dynamic_imgsz{DYN_IMGSZ}": dynamic["conf"]}
    arrays: dict[str, np.ndarray] = {}
    for s, spec in sets.items():
        model = YOLO(spec["model"], task="segment")
        rec: dict[str, list[np.ndarray]] = {k: [] for k in ("boxes", "scores", "masks", "counts", "shapes")}
        for name in spec["images"]:
            bgr = cv2.imread(str(args.out / name))
            if bgr is None:
                raise SystemExit(f"cannot read {args.out / name}")
            r = model.predict(bgr, conf=conf[s], iou=IOU, verbose=False, device="cpu", retina_masks=True,
                              **spec["kw"])[0]
            h, w = bgr.shape[:2]
            masks = _image_masks(r, (h, w))
            rec["boxes"].append(r.boxes.xyxy.cpu().numpy().astype(np.float32).reshape(-1, 4))
            rec["scores"].append(r.boxes.conf.cpu().numpy().astype(np.float32).reshape(-1))
            rec["masks"].append(np.packbits(masks.reshape(-1)))
            rec["counts"].append(np.array([len(r.boxes)]))
            rec["shapes"].append(np.array([[h, w]]))
        arrays |= {f"{s}__{k}": np.concatenate(v) for k, v in rec.items()}
        print(f"retina {s}: {int(arrays[f'{s}__counts'].sum())} masks on {len(spec['images'])} images")
    np.savez_compressed(args.out / "parity_retina.npz", allow_pickle=False, **arrays)
    meta = {"sets": {s: {"model": Path(v["model"]).name, "images": v["images"], "predict": v["kw"], "conf": conf[s]}
                     for s, v in sets.items()},
            "iou": IOU, "retina_masks": True, "ultralytics": ul.__version__, "torch": torch.__version__,
            "command": " ".join(["scripts/make_parity_fixtures.py", *sys.argv[1:]])}
    (args.out / "parity_retina.json").write_text(json.dumps(meta, indent=1) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fixed", action="store_true", help="write the fixed-size set (parity.npz)")
    ap.add_argument("--dynamic", action="store_true", help="write the dynamic set (parity_dynamic.npz)")
    ap.add_argument("--retina", action="store_true",
                    help="write the retina_masks set (parity_retina.npz) from the two sets' images")
    ap.add_argument("--train-dynamic", type=float, default=0.0, metavar="MINUTES",
                    help="first train and export the dynamic YOLO11n-seg model for this long")
    ap.add_argument("--dynamic-export", type=Path, default=None,
                    help="an existing float32 dynamic YOLO11n-seg export to store as the fixture model")
    ap.add_argument("--dynamic-pose", type=Path, default=None, metavar="PT",
                    help="also a pose model for the dynamic set: these .pt weights exported with dynamic=True "
                         "(e.g. applefit/training/checkpoints/apple_pose.pt)")
    ap.add_argument("--dyn-conf", type=float, default=CONF,
                    help="score threshold of the dynamic set (default %(default)s, ultralytics' predict default)")
    ap.add_argument("--seg", type=Path, default=CKPT / "apple_seg.pt")
    ap.add_argument("--pose", type=Path, default=CKPT / "apple_pose.pt")
    ap.add_argument("--n", type=int, default=20, help="640x480 frames (default %(default)s)")
    ap.add_argument("--n-hd", type=int, default=2, help="extra 1280x720 frames (default %(default)s)")
    ap.add_argument("--seg-imgsz", type=int, default=576, help="size of the bundled segmentation export")
    ap.add_argument("--pose-imgsz", type=int, default=320, help="size of the bundled pose export")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    if not (args.fixed or args.dynamic or args.retina):
        ap.error("nothing to do: give --fixed, --dynamic and/or --retina")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.fixed:
        make_fixed(args)
    if args.dynamic:
        make_dynamic(args)
    if args.retina:
        make_retina(args)
    total = sum(p.stat().st_size for p in args.out.iterdir())
    print(f"fixtures in {args.out}: {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
