"""``applefit train``: build YOLO datasets from synthetic frames, train the demo models, export ONNX.

Needs the ``train`` extra (torch, torchvision, ultralytics) in a separate virtual
environment; it is imported only here, never at run time::

    python3.11 -m venv .venv-train
    .venv-train/bin/pip install torch==2.14.1 torchvision==0.29.1 ultralytics onnx onnxruntime onnxslim
    .venv-train/bin/pip install -e . --no-deps   # plus applefit's own dependencies
    .venv-train/bin/applefit train data --root datasets/apples --train 1200 --val 120
    .venv-train/bin/applefit train fit --task segment --root datasets/apples --hours 0.6
    .venv-train/bin/applefit train fit --task pose --root datasets/apples --hours 0.5

The models are trained from scratch (``yolov8n-seg.yaml`` / ``yolov8n-pose.yaml``): no
pretrained weights can be downloaded here, and the synthetic domain is small enough to
learn from scratch. See applefit/models/MODEL_CARD.md for the data, settings and metrics.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from applefit.errors import AppleFitError, InputError
from applefit.training import keypoints as keypoint_training
from applefit.training import verify as verify_training
from applefit.training.labels import FLIP_IDX, KPT_SHAPE, LabelPolicy, keep_instances, pose_lines, segment_lines

if TYPE_CHECKING:
    from applefit.synth.frame import Frame

#: Seed ranges of the synthetic splits; disjoint so held-out evaluation never sees a training scene.
SEED_BASE = {"train": 0, "val": 100_000, "test": 200_000}

#: Augmentation and optimiser settings of the thesis (chapter 4.2.2 segmentation, 4.3.2 pose).
#: ``erasing`` only acts on classification in ultralytics, and ``copy_paste`` needs polygons
#: (segmentation); both are passed as in the thesis and have no effect where ultralytics ignores them.
THESIS_HYP: dict[str, dict[str, Any]] = {
    "segment": {"mosaic": 1.0, "degrees": 15.0, "translate": 0.1, "scale": 0.5, "fliplr": 0.5,
                    "hsv_h": 0.015, "hsv_s": 0.7, "hsv_v": 0.4, "copy_paste": 0.3, "erasing": 0.4},
    "pose": {"mosaic": 1.0, "copy_paste": 0.4, "degrees": 20.0, "scale": 0.9, "perspective": 0.0005, "shear": 5.0,
                 "fliplr": 0.5, "hsv_h": 0.03, "hsv_s": 0.9, "hsv_v": 0.5},
}
#: The thesis trains 300 epochs with AdamW and 5 warm-up epochs; a CPU run has far fewer (``--epochs``
#: or a ``--hours`` budget), so warm-up is shortened to 1 epoch and lr0 is what ultralytics' own "auto"
#: rule picks for AdamW with one class (0.002 * 5 / (4 + nc)). nbs = batch: one optimiser step
#: per batch (ultralytics accumulates to 64 images otherwise, which leaves too few steps).
COMMON_HYP: dict[str, Any] = {"optimizer": "AdamW", "lr0": 0.002, "warmup_epochs": 1.0, "cos_lr": False}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="train_command", metavar="STEP", required=True)
    d = sub.add_parser("data", help="render synthetic frames and write YOLO segment + pose datasets")
    d.add_argument("--root", type=Path, default=Path("datasets/apples"), help="dataset folder (default %(default)s)")
    d.add_argument("--train", type=int, default=1200, help="training frames (default %(default)s)")
    d.add_argument("--val", type=int, default=120, help="validation frames (default %(default)s)")
    d.add_argument("--test", type=int, default=0, help="held-out test frames (default %(default)s)")
    d.add_argument("--jobs", type=int, default=1, help="rendering processes (default %(default)s)")
    d.add_argument("--seed-offset", type=int, default=0,
                   help="first seed within each split's range (another offset renders other scenes)")
    d.add_argument("--scenes", choices=SCENES, default="frames",
                   help="frames: applefit.synth.render_frame scenes (default); treerow: views of a tree row "
                        "(applefit.synth.TreeRow, what `applefit synth --bag` and `bench track` render) at a "
                        "random distance, leaf density and place along the row")
    d.set_defaults(_train_step=_run_data)

    f = sub.add_parser("fit", help="train one model from scratch on a dataset written by 'data'")
    f.add_argument("--task", choices=("segment", "pose"), required=True)
    f.add_argument("--root", type=Path, default=Path("datasets/apples"))
    f.add_argument("--data", type=Path, default=None, help="dataset yaml (default ROOT/TASK.yaml)")
    f.add_argument("--imgsz", type=int, default=320, help="training and export size (default %(default)s)")
    f.add_argument("--hours", type=float, default=None,
                   help="wall-time budget; ultralytics re-sizes the epoch count after epoch 1 (overrides --epochs)")
    f.add_argument("--epochs", type=int, default=15)
    f.add_argument("--batch", type=int, default=16)
    f.add_argument("--workers", type=int, default=2)
    f.add_argument("--model", default=None, help="model yaml or .pt (default yolov8n-seg.yaml / yolov8n-pose.yaml)")
    f.add_argument("--init", type=Path, default=None,
                   help="initialise matching layers from these weights (e.g. the segmentation model's backbone, "
                        "neck and box head for the pose model)")
    f.add_argument("--name", default=None, help="run name (default apple_seg / apple_pose)")
    f.add_argument("--lr0", type=float, default=None, help=f"initial learning rate (default {COMMON_HYP['lr0']})")
    f.add_argument("--warmup-epochs", type=float, default=None)
    f.add_argument("--project", type=Path, default=Path("runs/train"))
    f.add_argument("--export-to", type=Path, default=None,
                   help="copy the exported ONNX here (e.g. applefit/models/apple_seg.onnx)")
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(_train_step=_run_fit)

    v = sub.add_parser("eval", help="held-out metrics: ultralytics val (mAP50) + applefit recall (ONNX)")
    v.add_argument("--root", type=Path, default=Path("datasets/test"),
                   help="dataset with a test split (default %(default)s)")
    v.add_argument("--seg", type=Path, default=Path("runs/train/apple_seg_ft3/weights/best.pt"),
                   help="segmentation weights for ultralytics val (default: the shipped model's, %(default)s)")
    v.add_argument("--pose", type=Path, default=Path("runs/train/apple_pose_ft/weights/best.pt"),
                   help="pose weights for ultralytics val (default: the shipped model's, %(default)s)")
    v.add_argument("--seg-onnx", type=Path, default=None, help="default: the bundled model")
    v.add_argument("--pose-onnx", type=Path, default=None, help="default: the bundled model")
    v.add_argument("--skip-ultralytics", action="store_true", help="only the ONNX evaluation")
    v.add_argument("--seg-imgsz", type=int, default=416)
    v.add_argument("--pose-imgsz", type=int, default=320)
    v.add_argument("--frames", type=int, default=200, help="test frames for the recall (seeds 200000+)")
    v.add_argument("--json", type=Path, default=Path("runs/eval.json"))
    v.set_defaults(_train_step=_run_eval)

    e = sub.add_parser("export", help="export a trained .pt to ONNX (opset 17; fixed input size unless --dynamic)")
    e.add_argument("weights", type=Path)
    e.add_argument("--imgsz", type=int, default=320)
    e.add_argument("--to", type=Path, required=True)
    e.add_argument("--dynamic", action="store_true",
                   help="symbolic input height and width (each image letterboxed to its smallest rectangle at --imgsz)")
    e.set_defaults(_train_step=_run_export)

    keypoint_training.add_arguments(sub)
    verify_training.add_arguments(sub)


def run(args: argparse.Namespace) -> int:
    return int(args._train_step(args) or 0)


# ----------------------------------------------------------------------------------------------- data


#: Scene generators of ``applefit train data --scenes``.
SCENES = ("frames", "treerow")


def _render(seed: int, scenes: str = "frames") -> Frame:
    """One training frame of ``seed``: a render_frame scene, or a view of a tree row built from the seed."""
    if scenes == "frames":
        from applefit.synth import render_frame

        return render_frame(seed)
    from applefit.synth import TreeRow, render_view

    rng = np.random.default_rng(seed)
    # The row is rebuilt per frame (cheap next to the rendering), so every frame is a different row.
    world = TreeRow(length_m=3.0, seed=seed, distance_m=float(rng.uniform(0.6, 1.5)),
                    camera_height_m=float(rng.uniform(1.1, 1.8)), leaves_per_tree=int(rng.integers(150, 400)))
    return render_view(world, world.camera_pose(float(rng.uniform(0.6, 2.4))), seed=seed)


def _write_one(root: Path, split: str, seed: int, policy: LabelPolicy, scenes: str = "frames") -> int:
    import cv2

    frame = _render(seed, scenes)
    name = f"{split}_{seed:07d}"
    img = root / "images" / split / f"{name}.png"
    cv2.imwrite(str(img), np.ascontiguousarray(frame.rgb[..., ::-1]))
    vis = np.array([a.visible_fraction for a in frame.apples], float)
    keep = keep_instances(frame.masks, vis, policy=policy) if len(vis) else np.zeros(0, bool)
    seg = segment_lines(frame.masks, keep) if len(vis) else []
    pose = pose_lines(frame.masks, frame.keypoints, keep) if len(vis) else []
    for task, lines in (("segment", seg), ("pose", pose)):
        (root / task / "labels" / split / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
        link = root / task / "images" / split / f"{name}.png"
        if not link.exists():
            try:
                os.link(img, link)  # one copy of the pixels on disk for both datasets
            except OSError:
                shutil.copyfile(img, link)
    return len(seg)


def write_datasets(root: Path, counts: dict[str, int], *, jobs: int = 1, seed_offset: int = 0,
                   policy: LabelPolicy = LabelPolicy(), scenes: str = "frames") -> dict[str, Path]:
    """Render ``counts[split]`` frames per split and write the YOLO datasets; returns the data yaml paths.

    Split ``s`` uses seeds ``SEED_BASE[s] + seed_offset + i``; the ranges never overlap.
    ``scenes`` picks the generator (:data:`SCENES`, :func:`_render`).
    """
    if scenes not in SCENES:
        raise InputError(f"unknown scenes {scenes!r}; choose one of {SCENES}")
    root = Path(root)
    if seed_offset < 0 or seed_offset + max(counts.values()) > 100_000:
        raise InputError(f"seed_offset + frames must stay within 0..100000, got {seed_offset}")
    for split in counts:
        (root / "images" / split).mkdir(parents=True, exist_ok=True)
        for task in ("segment", "pose"):
            (root / task / "labels" / split).mkdir(parents=True, exist_ok=True)
            (root / task / "images" / split).mkdir(parents=True, exist_ok=True)
    work = [(split, SEED_BASE[split] + seed_offset + i) for split, n in counts.items() for i in range(n)]
    t0 = time.time()
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs) as pool:
            splits, seeds = zip(*work, strict=True)
            n_inst = list(pool.map(_write_one, [root] * len(work), splits, seeds, [policy] * len(work),
                                   [scenes] * len(work), chunksize=8))
    else:
        n_inst = [_write_one(root, split, seed, policy, scenes) for split, seed in work]
    print(f"wrote {len(work)} frames, {sum(n_inst)} labelled apples in {time.time() - t0:.0f} s to {root}")
    return write_yaml(root, splits=tuple(counts))


def write_yaml(root: Path, *, splits: tuple[str, ...] = ("train", "val")) -> dict[str, Path]:
    root = Path(root).resolve()
    out = {}
    for task in ("segment", "pose"):
        lines = [f"path: {root / task}", "train: images/train", "val: images/val"]
        if "test" in splits:
            lines.append("test: images/test")
        if task == "pose":
            lines += [f"kpt_shape: [{KPT_SHAPE[0]}, {KPT_SHAPE[1]}]", f"flip_idx: [{', '.join(map(str, FLIP_IDX))}]",
                      "kpt_names:", "  0: [stem, base_left, base_right]"]
        lines += ["names:", "  0: apple", ""]
        path = root / f"{task}.yaml"
        path.write_text("\n".join(lines))
        out[task] = path
    return out


def _run_data(args: argparse.Namespace) -> int:
    counts = {k: n for k, n in (("train", args.train), ("val", args.val), ("test", args.test)) if n > 0}
    if not counts:
        raise InputError("nothing to write: give --train/--val/--test > 0")
    paths = write_datasets(args.root, counts, jobs=args.jobs, seed_offset=args.seed_offset, scenes=args.scenes)
    for task, p in paths.items():
        print(f"{task}: {p}")
    return 0


# ------------------------------------------------------------------------------------------- training


def _ultralytics() -> Any:
    """Import ultralytics offline (no network checks, no telemetry), or explain how to get it.

    Returns the ``ultralytics`` module (untyped).
    """
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(Path("runs/.ultralytics").resolve()))
    try:
        import ultralytics
        from ultralytics import settings
    except ImportError as exc:
        raise AppleFitError(
            "applefit train needs the 'train' extra (torch, torchvision, ultralytics) in a separate venv: "
            "python3.11 -m venv .venv-train && .venv-train/bin/pip install torch==2.14.1 torchvision==0.29.1 "
            f"ultralytics onnx onnxslim && .venv-train/bin/pip install -e . ({exc})"
        ) from None
    settings.update({"sync": False})
    return ultralytics


def export_onnx(weights: Path, *, imgsz: int, to: Path | None = None, dynamic: bool = False) -> Path:
    """Export ``weights`` (.pt) to ONNX, opset 17; optionally copy it to ``to``.

    ``dynamic``: symbolic input height and width (applefit then letterboxes each image to the
    smallest stride-aligned rectangle at ``imgsz``, the size kept in the metadata); else a fixed
    ``imgsz`` x ``imgsz`` input.
    """
    ul = _ultralytics()
    model = ul.YOLO(str(weights))
    onnx_path = Path(model.export(format="onnx", imgsz=imgsz, opset=17, simplify=True, dynamic=dynamic, device="cpu"))
    if to is not None:
        to = Path(to)
        to.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(onnx_path, to)
        onnx_path = to
    return onnx_path


def _run_fit(args: argparse.Namespace) -> int:
    ul = _ultralytics()
    data = args.data or Path(args.root) / f"{args.task}.yaml"
    if not data.exists():
        raise InputError(f"dataset yaml not found: {data} (run 'applefit train data --root {args.root}' first)")
    model_cfg = args.model or ("yolov8n-seg.yaml" if args.task == "segment" else "yolov8n-pose.yaml")
    name = args.name or ("apple_seg" if args.task == "segment" else "apple_pose")
    hyp = {**THESIS_HYP[args.task], **COMMON_HYP}
    if args.lr0 is not None:
        hyp["lr0"] = args.lr0
    if args.warmup_epochs is not None:
        hyp["warmup_epochs"] = args.warmup_epochs
    epochs = args.epochs
    train_kw: dict[str, Any] = dict(
        data=str(data.resolve()), imgsz=args.imgsz, batch=args.batch, nbs=args.batch, workers=args.workers,
        device="cpu", amp=False, plots=False, cache="ram", seed=args.seed, deterministic=True,
        project=str(Path(args.project).resolve()), name=name, exist_ok=True, patience=1000,
        close_mosaic=2 if args.hours else max(1, epochs // 5), **hyp,
    )
    if args.hours:
        train_kw["time"] = args.hours
    else:
        train_kw["epochs"] = epochs
    print(f"training {model_cfg} on {data}: {json.dumps(train_kw)}")
    if args.init is not None:
        train_kw["pretrained"] = str(Path(args.init).resolve())  # copies every tensor whose name and shape match
    model = ul.YOLO(model_cfg)
    t0 = time.time()
    model.train(**train_kw)
    best = Path(args.project).resolve() / name / "weights" / "best.pt"
    print(f"trained in {(time.time() - t0) / 60:.1f} min: {best}")
    out = export_onnx(best, imgsz=args.imgsz, to=args.export_to)
    print(f"exported {out}")
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    """Held-out metrics: ultralytics' own validator (.pt) on the test split, and applefit's COCO-style
    AP50 (ignoring unlabelled apples, and for keypoints apples without a visible keypoint, which
    ultralytics' validator counts as misses) plus recall of apples >= 30 % visible, with the ONNX
    models on freshly rendered test frames (seeds 200000+)."""
    from applefit.detect.detector import BUNDLED_POSE, BUNDLED_SEG, DetectConfig
    from applefit.detect.model import YoloModel
    from applefit.synth import render_frame
    from applefit.training.evaluate import evaluate_ap

    out: dict[str, Any] = {}
    jobs = [("segment", args.seg, args.seg_imgsz), ("pose", args.pose, args.pose_imgsz)]
    for task, weights, imgsz in [] if args.skip_ultralytics else jobs:
        data = Path(args.root) / f"{task}.yaml"
        if "test:" not in data.read_text():
            raise InputError(f"{data} has no test split: run 'applefit train data --root {args.root} --train 0 "
                             "--val 0 --test 200'")
        m = _ultralytics().YOLO(str(weights)).val(
            data=str(data.resolve()), split="test", imgsz=imgsz, batch=16, plots=False, device="cpu", workers=0,
            verbose=False, project=str(Path("runs/val").resolve()), name=task, exist_ok=True)
        res = {"box_map50": float(m.box.map50), "box_map50_95": float(m.box.map),
               "box_precision": float(m.box.mp), "box_recall": float(m.box.mr)}
        if task == "segment":
            res |= {"mask_map50": float(m.seg.map50), "mask_map50_95": float(m.seg.map)}
        else:
            res |= {"kpt_oks_map50": float(m.pose.map50), "kpt_oks_map50_95": float(m.pose.map)}
        out[task] = res
        print(task, json.dumps(res))
    seg = YoloModel(args.seg_onnx or BUNDLED_SEG, task="segment")
    pose = YoloModel(args.pose_onnx or BUNDLED_POSE, task="pose")
    frames = (render_frame(SEED_BASE["test"] + i) for i in range(args.frames))
    out["onnx"] = evaluate_ap(seg, pose, frames, min_visible=0.3, kpt_conf=DetectConfig().kpt_conf)
    print("onnx", json.dumps(out["onnx"]))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


def _run_export(args: argparse.Namespace) -> int:
    print(export_onnx(args.weights, imgsz=args.imgsz, to=args.to, dynamic=args.dynamic))
    return 0
