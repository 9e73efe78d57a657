#!/usr/bin/env python3
"""Rebuild trainable ultralytics checkpoints (.pt) from the shipped ONNX models.

The .pt weights the bundled models were exported from were lost (runs/ is not kept), and
the next training stage has to resume from something. An ultralytics ONNX export keeps
every learned tensor under its module name (``model.0.conv.weight``, ...), but with each
batch norm folded into the convolution before it (weight and bias of the fused conv).
This script (train extra, .venv-train)::

    .venv-train/bin/python scripts/recover_checkpoints.py            # both bundled models
    .venv-train/bin/python scripts/recover_checkpoints.py --smoke    # + a few training batches each

1. builds the architecture named in the ONNX metadata (``description``: "YOLOv8n-seg" ->
   ``yolov8n-seg.yaml``) with its ``names`` and ``kpt_shape``, unfused, as training needs it;
2. copies every ONNX initializer onto the parameter of the same name; for a Conv + BN pair the
   fused weight goes to the conv and the fused bias to the BN. The BN statistics the fusion
   folded away cannot be recovered, so they are re-estimated: the conv outputs are measured on
   rendered frames (seeds 250000+, used by no dataset) and the BN gets mean = their per-channel
   mean, var = their variance, gamma = sqrt(var + eps), beta = fused bias + mean. In eval mode
   that BN is exactly the fused affine map; in training mode, which normalises with batch
   statistics, it stays close to it (an identity BN would renormalise every channel to unit
   variance, a different network);
3. checks the rebuilt network against onnxruntime on the same input tensors (fp32 before
   saving), saves an ultralytics checkpoint (half precision, as ultralytics saves), and checks
   ``YOLO(pt).predict`` (``rect=False``: the square input of the fixed-size export) against
   applefit's decoder on the shipped ONNX: boxes, masks, keypoints, counts;
4. with ``--smoke``, trains each checkpoint for one epoch on a tiny rendered dataset
   (8 training frames, 2 batches) with ``YOLO(pt).train`` to show that training resumes.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import re
import sys
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "applefit" / "models"
OUT = ROOT / "applefit" / "training" / "checkpoints"
CALIB_SEED0 = 250_000  # no dataset uses these seeds (train 0+, val 100000+, test 200000+, parity 300000+)
CHECK_SEED0 = 251_000


def onnx_contents(path: Path) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """The ONNX file's metadata and its named initializers as numpy arrays."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    meta = {p.key: p.value for p in model.metadata_props}
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    return meta, inits


def architecture(meta: dict[str, str]) -> str:
    """The ultralytics model yaml of an export: its description names it ("Ultralytics YOLOv8n-seg model ...")."""
    m = re.search(r"\b(YOLO\w*?-(?:seg|pose))\b", meta.get("description", ""), flags=re.IGNORECASE)
    if m is None:
        raise SystemExit(f"cannot tell the architecture from the description {meta.get('description')!r}; "
                         "pass --seg-arch / --pose-arch")
    return m.group(1).lower() + ".yaml"


def build(meta: dict[str, str], arch: str) -> Any:
    """An unfused ultralytics model of the export's architecture, classes and keypoint layout."""
    import ast

    from ultralytics.nn.tasks import PoseModel, SegmentationModel

    names = {int(k): str(v) for k, v in ast.literal_eval(meta["names"]).items()}
    if meta["task"] == "segment":
        model = SegmentationModel(cfg=arch, nc=len(names), verbose=False)
    elif meta["task"] == "pose":
        kpt_shape = tuple(int(v) for v in ast.literal_eval(meta["kpt_shape"]))
        model = PoseModel(cfg=arch, nc=len(names), data_kpt_shape=kpt_shape, verbose=False)
        if "kpt_names" in meta:
            model.kpt_names = ast.literal_eval(meta["kpt_names"])
    else:
        raise SystemExit(f"task {meta['task']!r} is neither segment nor pose")
    model.names = names
    return model


def conv_bn_pairs(model: Any) -> dict[str, Any]:
    """Modules holding a conv and the batch norm after it (what ``fuse()`` folds), by name."""
    import torch

    return {name: m for name, m in model.named_modules()
            if isinstance(getattr(m, "conv", None), torch.nn.Conv2d) and isinstance(getattr(m, "bn", None),
                                                                                   torch.nn.BatchNorm2d)}


def load_fused(model: Any, inits: dict[str, np.ndarray]) -> dict[str, int]:
    """Copy the ONNX initializers onto ``model``; Conv + BN pairs get an identity BN carrying the fused bias.

    Every learned tensor of the unfused model must be set and every named initializer used,
    else this raises: the mapping is by name, and a missing name means another architecture.
    """
    import torch

    pairs = conv_bn_pairs(model)
    state = model.state_dict()
    done: set[str] = set()
    used: set[str] = set()

    def put(key: str, value: np.ndarray, src: str) -> None:
        if tuple(state[key].shape) != value.shape:
            raise SystemExit(f"{src} has shape {value.shape}, {key} needs {tuple(state[key].shape)}")
        state[key] = torch.from_numpy(np.array(value)).to(state[key].dtype)
        done.add(key)
        used.add(src)

    for name, m in pairs.items():
        w, b = f"{name}.conv.weight", f"{name}.conv.bias"
        if w not in inits or b not in inits:
            raise SystemExit(f"the ONNX file has no fused {w} / {b}")
        put(w, inits[w], w)
        put(f"{name}.bn.bias", inits[b], b)
        eps = float(m.bn.eps)
        state[f"{name}.bn.weight"] = torch.ones_like(state[f"{name}.bn.weight"])
        state[f"{name}.bn.running_mean"] = torch.zeros_like(state[f"{name}.bn.running_mean"])
        state[f"{name}.bn.running_var"] = torch.full_like(state[f"{name}.bn.running_var"], 1.0 - eps)
        done |= {f"{name}.bn.weight", f"{name}.bn.running_mean", f"{name}.bn.running_var",
                 f"{name}.bn.num_batches_tracked"}
    for key in state:
        if key not in done and key in inits:
            put(key, inits[key], key)
    missing = [k for k in state if k not in done]
    unused = sorted(k for k in inits if k.startswith("model.") and k not in used)
    if missing or unused:
        raise SystemExit(f"name mapping incomplete: model tensors not in the ONNX file {missing[:8]}, "
                         f"ONNX tensors not used {unused[:8]}")
    model.load_state_dict(state)
    return {"tensors": len(used), "conv_bn": len(pairs)}


def input_tensors(imgsz: int, seeds: range) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(BGR image, (1, 3, S, S) square-letterboxed float32 RGB tensor) of rendered frames."""
    from applefit.detect.preprocess import Letterbox, to_input_tensor
    from applefit.synth import render_frame

    for seed in seeds:
        rgb = render_frame(seed).rgb
        lb = Letterbox.compute(rgb.shape[:2], (imgsz, imgsz))
        yield np.ascontiguousarray(rgb[..., ::-1]), to_input_tensor(rgb, lb, channels="rgb")


def calibrate(model: Any, imgsz: int, *, frames: int) -> None:
    """Re-estimate each BN's statistics from its conv's outputs on rendered frames (eval output unchanged)."""
    import torch

    pairs = conv_bn_pairs(model)
    sums: dict[str, list[Any]] = {name: [0.0, 0.0, 0] for name in pairs}

    def hook(name: str) -> Any:
        def record(_mod: Any, _inp: Any, out: Any) -> None:
            y = out.detach().double()
            acc = sums[name]
            acc[0] = acc[0] + y.sum(dim=(0, 2, 3))
            acc[1] = acc[1] + (y * y).sum(dim=(0, 2, 3))
            acc[2] += y.numel() // y.shape[1]
        return record

    handles = [m.conv.register_forward_hook(hook(name)) for name, m in pairs.items()]
    model.eval()
    with torch.no_grad():
        for _, x in input_tensors(imgsz, range(CALIB_SEED0, CALIB_SEED0 + frames)):
            model(torch.from_numpy(x))
    for h in handles:
        h.remove()
    with torch.no_grad():
        for name, m in pairs.items():
            s, ss, n = sums[name]
            mean = s / n
            var = (ss / n - mean * mean).clamp(min=0.0)
            eps = float(m.bn.eps)
            bias = m.bn.bias.detach().double()  # the fused bias (identity BN)
            m.bn.running_mean.copy_(mean.float())
            m.bn.running_var.copy_(var.float())
            m.bn.weight.copy_(torch.sqrt(var + eps).float())
            m.bn.bias.copy_((bias + mean).float())


def torch_vs_onnx(model: Any, onnx_path: Path, imgsz: int, *, frames: int) -> float:
    """Largest absolute difference of the raw outputs, torch (fp32, eval) against onnxruntime, same inputs."""
    import onnxruntime as ort
    import torch

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    model.eval()
    worst = 0.0
    with torch.no_grad():
        for _, x in input_tensors(imgsz, range(CHECK_SEED0, CHECK_SEED0 + frames)):
            ref = sess.run(None, {sess.get_inputs()[0].name: x})
            out = model(torch.from_numpy(x))
            # eval output: segment ((detections, prototypes), raw), pose (detections, raw)
            first = out[0] if isinstance(out, (list, tuple)) else out
            ours = [t.numpy() for t in first] if isinstance(first, (list, tuple)) else [first.numpy()]
            for r, o in zip(ref, ours, strict=True):
                worst = max(worst, float(np.abs(r - o).max()))
    return worst


def train_mode_change(model: Any, imgsz: int, *, frames: int = 8) -> float:
    """Median relative change of the head's raw outputs when BN uses batch statistics (training) instead of
    its running statistics (eval), on one batch of rendered frames: how far training starts from the model."""
    import torch

    seeds = range(CHECK_SEED0 + 500, CHECK_SEED0 + 500 + frames)
    x = torch.from_numpy(np.concatenate([t for _, t in input_tensors(imgsz, seeds)]))
    model.eval()
    with torch.no_grad():
        ev = model(x)[1]  # eval returns (decoded, raw head outputs)
        tr = copy.deepcopy(model).train()(x)  # a copy: a training forward updates the running statistics

    def leaves(o: Any) -> list[Any]:
        if isinstance(o, torch.Tensor):
            return [o]
        items = o.values() if isinstance(o, dict) else o if isinstance(o, (list, tuple)) else []
        return [t for item in items for t in leaves(item)]

    rel = [float((a - b).norm() / a.norm()) for a, b in zip(leaves(ev), leaves(tr), strict=False)
           if a.shape == b.shape and a.norm() > 0]
    return float(np.median(rel))


def save_checkpoint(model: Any, path: Path, *, meta: dict[str, str], onnx_path: Path, arch: str,
                    bn: str) -> None:
    """An ultralytics checkpoint (the dict its trainer saves; the model in half precision, no optimiser)."""
    import ast

    import torch
    import ultralytics

    imgsz = ast.literal_eval(meta["imgsz"])
    train_args = {"task": meta["task"], "imgsz": int(imgsz[0]) if isinstance(imgsz, list) else int(imgsz),
                  "model": arch, "single_cls": False}
    m = copy.deepcopy(model).half()
    m.args = dict(train_args)
    ckpt = {
        "epoch": -1,
        "best_fitness": None,
        "model": m,
        "ema": None,
        "updates": None,
        "optimizer": None,
        "train_args": train_args,
        "train_metrics": None,
        "train_results": None,
        "date": datetime.now(UTC).isoformat(),
        "version": ultralytics.__version__,
        "license": meta.get("license", ""),
        "docs": "applefit/models/MODEL_CARD.md",
        "applefit_recovered_from": {
            "onnx": onnx_path.name, "sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
            "exported": meta.get("date", ""), "description": meta.get("description", ""),
            "bn": bn,
        },
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, path)


def compare_predictions(pt: Path, onnx_path: Path, task: str, imgsz: int, *, frames: int) -> dict[str, Any]:
    """``YOLO(pt).predict`` (square input) against applefit's decoder on the shipped ONNX, on rendered frames."""
    from ultralytics import YOLO
    from ultralytics.utils import ops

    from applefit.detect import YoloModel, box_iou
    from applefit.detect.decode import greedy_match

    yolo = YOLO(str(pt))
    ours = YoloModel(onnx_path, task=task)
    n_ref = n_ours = n_pairs = 0
    box_ious: list[float] = []
    mask_ious: list[float] = []
    kpt_err: list[float] = []
    for bgr, _ in input_tensors(imgsz, range(CHECK_SEED0, CHECK_SEED0 + frames)):
        r = yolo.predict(bgr, imgsz=imgsz, conf=0.25, iou=0.7, rect=False, verbose=False, device="cpu")[0]
        det = ours.predict(bgr, channels="bgr", conf=0.25, iou=0.7)
        ref_boxes = r.boxes.xyxy.cpu().numpy()
        n_ref, n_ours = n_ref + len(ref_boxes), n_ours + len(det)
        if not len(ref_boxes) or not len(det):
            continue
        m = greedy_match(box_iou(ref_boxes, det.boxes), 0.5)
        for i, j in enumerate(m):
            if j < 0:
                continue
            n_pairs += 1
            box_ious.append(float(box_iou(ref_boxes[i : i + 1], det.boxes[j : j + 1])[0, 0]))
            if task == "segment" and r.masks is not None and det.masks is not None:
                a = (ops.scale_masks(r.masks.data[None].float(), bgr.shape[:2])[0] > 0.5).cpu().numpy()[i]
                b = det.masks[j]
                mask_ious.append(float((a & b).sum() / max((a | b).sum(), 1)))
            if task == "pose" and r.keypoints is not None and det.keypoints is not None:
                ref_k = r.keypoints.data.cpu().numpy()[i]
                kpt_err.append(float(np.abs(ref_k[:, :2] - det.keypoints[j, :, :2]).max()))
    out: dict[str, Any] = {"frames": frames, "ultralytics_pt": n_ref, "applefit_onnx": n_ours, "matched": n_pairs,
                           "min_box_iou": min(box_ious, default=float("nan"))}
    if mask_ious:
        out["min_mask_iou"] = min(mask_ious)
    if kpt_err:
        out["max_kpt_px"] = max(kpt_err)
    return out


def smoke_train(pt: Path, task: str, imgsz: int, data_root: Path) -> dict[str, Any]:
    """One epoch of ``YOLO(pt).train`` on a tiny rendered dataset (8 training frames, batch 4: 2 batches)."""
    from ultralytics import YOLO

    from applefit.training.train import write_datasets

    if not (data_root / f"{task}.yaml").exists():
        write_datasets(data_root, {"train": 8, "val": 4}, seed_offset=90_000)
    t0 = time.time()
    yolo = YOLO(str(pt))
    results = yolo.train(data=str((data_root / f"{task}.yaml").resolve()), epochs=1, imgsz=imgsz, batch=4, nbs=4,
                         workers=0, device="cpu", amp=False, plots=False, cache=False, optimizer="AdamW",
                         lr0=0.0005, warmup_epochs=0, mosaic=0.0, project=str((ROOT / "runs/recover").resolve()),
                         name=f"smoke_{task}", exist_ok=True, verbose=False, seed=0)
    metrics = {k: float(v) for k, v in getattr(results, "results_dict", {}).items()}
    return {"seconds": round(time.time() - t0, 1), "metrics": metrics}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seg", type=Path, default=MODELS / "apple_seg.onnx")
    ap.add_argument("--pose", type=Path, default=MODELS / "apple_pose.onnx")
    ap.add_argument("--seg-arch", default=None, help="model yaml (default: from the ONNX description)")
    ap.add_argument("--pose-arch", default=None, help="model yaml (default: from the ONNX description)")
    ap.add_argument("--out", type=Path, default=OUT, help="checkpoint folder (default %(default)s)")
    ap.add_argument("--calib", type=int, default=16, help="rendered frames for the BN statistics")
    ap.add_argument("--check", type=int, default=6, help="rendered frames for the checks")
    ap.add_argument("--identity-bn", action="store_true",
                    help="leave each BN an identity carrying the fused bias (no re-estimated statistics)")
    ap.add_argument("--smoke", action="store_true", help="also train each checkpoint for 2 batches")
    ap.add_argument("--smoke-root", type=Path, default=ROOT / "runs/recover/data")
    args = ap.parse_args()

    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / "runs/.ultralytics"))
    import torch

    torch.manual_seed(0)
    report: dict[str, Any] = {}
    for task, onnx_path, arch_arg, stem in (("segment", args.seg, args.seg_arch, "apple_seg"),
                                            ("pose", args.pose, args.pose_arch, "apple_pose")):
        meta, inits = onnx_contents(onnx_path)
        if meta.get("task") != task:
            raise SystemExit(f"{onnx_path} is a {meta.get('task')!r} model, expected {task!r}")
        arch = arch_arg or architecture(meta)
        imgsz = int(json.loads(meta["imgsz"])[0])
        model = build(meta, arch)
        mapped = load_fused(model, inits)
        identity_diff = torch_vs_onnx(model, onnx_path, imgsz, frames=2)
        if not args.identity_bn:
            calibrate(model, imgsz, frames=args.calib)
        fp32_diff = torch_vs_onnx(model, onnx_path, imgsz, frames=args.check)
        pt = args.out.resolve() / f"{stem}.pt"
        bn = ("identity (fused bias as beta)" if args.identity_bn
              else f"statistics re-estimated on {args.calib} rendered frames, seeds {CALIB_SEED0}+")
        save_checkpoint(model, pt, meta=meta, onnx_path=onnx_path, arch=arch, bn=bn)
        rec: dict[str, Any] = {"arch": arch, "imgsz": imgsz, **mapped, "bn": bn,
                               "max_abs_diff_identity_bn_fp32": identity_diff,
                               "max_abs_diff_fp32": fp32_diff,
                               "train_mode_change": train_mode_change(model, imgsz),
                               "checkpoint": str(pt.relative_to(ROOT)), "bytes": pt.stat().st_size}
        saved = torch.load(pt, weights_only=False)["model"].float()
        rec["max_abs_diff_saved_half"] = torch_vs_onnx(saved, onnx_path, imgsz, frames=args.check)
        rec["predict_vs_onnx"] = compare_predictions(pt, onnx_path, task, imgsz, frames=args.check)
        if args.smoke:
            rec["smoke"] = smoke_train(pt, task, imgsz, args.smoke_root)
        report[stem] = rec
        print(stem, json.dumps(rec, indent=1), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "recover_report.json").write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
