"""The top-down keypoint model (:mod:`applefit.detect.keypoints`): crops from synthetic frames, training, export.

``applefit train keypoint-data`` renders frames and cuts one crop per labelled apple, the
way the detector cuts it (:func:`applefit.detect.keypoints.crop_inputs`), but around a
perturbed copy of the exact mask (dilated or eroded by up to 3 px, its window shifted and
scaled a little), because at run time the mask comes from the segmentation model, whose
outline is a few pixels off. Targets are the keypoints in crop units and their visibility
(``applefit.synth``'s: in the image, facing the camera, not hidden).

``applefit train keypoints`` trains a small convolutional network on those crops with
torch (the ``train`` extra), flipping crops left-right (base_left and base_right swap) and
jittering their colours, and exports it to ONNX with the metadata the runtime checks.

Seeds: crops come from the ``train`` split with ``--seed-offset`` (default 10000, scenes
no YOLO set used) and validation crops from the ``val`` split at the same offset.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from applefit.detect.keypoints import CROP_MARGIN, CROP_PX, crop_inputs, crop_windows, to_crop
from applefit.training.crops import (
    add_data_parser,
    add_train_parser,
    one_cycle,
    report_training,
    split_seeds,
    write_crop_set,
)
from applefit.training.labels import LabelPolicy, keep_instances

#: Default first seed of the keypoint crops within each split (disjoint from the YOLO sets A-E and T).
KEYPOINT_SEED_OFFSET = 10_000


def perturbed_mask(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The mask grown or shrunk by 0-3 px (as a segmentation model's outline may be), never emptied."""
    step = int(rng.integers(-2, 4))
    if step == 0:
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(step) + 1, 2 * abs(step) + 1))
    op = cv2.dilate if step > 0 else cv2.erode
    out = op(mask.astype(np.uint8), kernel).astype(bool)
    return out if out.any() else mask


def frame_crops(seed: int, *, size: int = CROP_PX, margin: float = CROP_MARGIN,
                policy: LabelPolicy = LabelPolicy()) -> dict[str, np.ndarray]:
    """Crops of one rendered frame's labelled apples: ``crops`` (n, 4, S, S) uint8, ``targets`` (n, 3, 3)
    (x, y in crop units, visible 1/0), ``z_m`` (n,) center depth, ``visible`` (n,) visible fraction."""
    from applefit.synth import render_frame

    frame = render_frame(seed)
    rng = np.random.default_rng(seed + 7_000_000)
    vis = np.array([a.visible_fraction for a in frame.apples], float)
    keep = keep_instances(frame.masks, vis, policy=policy) if len(vis) else np.zeros(0, bool)
    idx = np.flatnonzero(keep)
    if not idx.size:
        return {"crops": np.zeros((0, 4, size, size), np.uint8), "targets": np.zeros((0, 3, 3), np.float32),
                "z_m": np.zeros(0, np.float32), "visible": np.zeros(0, np.float32)}
    masks = np.stack([perturbed_mask(frame.masks[i], rng) for i in idx])
    windows = crop_windows(masks, margin=margin)
    # Window jitter: the model mask's box is off by a few pixels too.
    side = windows[:, 2]
    windows[:, :2] += rng.uniform(-0.06, 0.06, (len(idx), 2)) * side[:, None]
    scale = rng.uniform(0.92, 1.1, len(idx))
    windows[:, :2] += (1.0 - scale[:, None]) * side[:, None] / 2.0
    windows[:, 2] = side * scale
    crops = crop_inputs(frame.rgb, masks, windows, size=size)
    kp = frame.keypoints[idx]
    targets = np.concatenate([to_crop(kp[..., :2], windows), kp[..., 2:3]], axis=2)
    return {"crops": np.round(np.clip(crops, 0, 1) * 255).astype(np.uint8), "targets": targets.astype(np.float32),
            "z_m": np.array([frame.apples[i].center[2] for i in idx], np.float32),
            "visible": vis[idx].astype(np.float32)}


def write_keypoint_data(path: Path, seeds: list[int], *, jobs: int = 1) -> int:
    """Render ``seeds`` and write their crops to one ``.npz``; returns the number of crops."""
    n = len(write_crop_set(path, seeds, frame_crops, jobs=jobs)["crops"])
    print(f"wrote {n} apple crops to {path}")
    return n


# ----------------------------------------------------------------------------------------------- model


def conv_stages(widths: list[tuple[int, int]]) -> Any:
    """Stages of 3x3 convolutions (BatchNorm, ReLU): per (in, out) width one stride-2 and one stride-1 layer."""
    from torch import nn

    def block(cin: int, cout: int, stride: int) -> list[nn.Module]:
        return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    layers: list[nn.Module] = []
    for cin, cout in widths:
        layers += block(cin, cout, 2) + block(cout, cout, 1)
    return nn.Sequential(*layers)


def build_model(size: int = CROP_PX) -> Any:
    """The network: a stride-2 stem, then 3 stride-2 stages of 3x3 convolutions (BatchNorm, ReLU), two linear layers."""
    import torch
    from torch import nn

    class KeypointNet(nn.Module):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.features = conv_stages([(4, 16), (16, 32), (32, 64), (64, 128)])
            cells = (size // 16) ** 2
            self.head = nn.Sequential(nn.Flatten(), nn.Linear(128 * cells, 192), nn.ReLU(inplace=True),
                                      nn.Linear(192, 9))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            raw = self.head(self.features(x)).view(-1, 3, 3)
            # x, y in crop units (0.5 = the crop's centre); the third column a visibility probability.
            return torch.cat([raw[..., :2] + 0.5, torch.sigmoid(raw[..., 2:3])], dim=2)

    return KeypointNet()


def _augment(x: Any, y: Any, gen: Any) -> tuple[Any, Any]:
    """Random left-right flip (base points swap) and colour jitter of a batch (torch tensors)."""
    import torch

    flip = torch.rand(x.shape[0], generator=gen) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(3), x)
    yf = y[:, [0, 2, 1]].clone()
    yf[..., 0] = 1.0 - yf[..., 0]
    y = torch.where(flip[:, None, None], yf, y)
    return colour_jitter(x, gen), y


def colour_jitter(x: Any, gen: Any) -> Any:
    """A batch of crops (N, 4, S, S) with each crop's RGB gains and brightness jittered (the mask kept)."""
    import torch

    n = x.shape[0]
    gain = 1.0 + 0.25 * (torch.rand(n, 3, 1, 1, generator=gen) - 0.5)
    bias = 0.12 * (torch.rand(n, 1, 1, 1, generator=gen) - 0.5)
    rgb = (x[:, :3] * gain + bias).clamp(0.0, 1.0)
    return torch.cat([rgb, x[:, 3:]], dim=1)


def keypoint_loss(pred: Any, y: Any) -> Any:
    """Smooth-L1 of the positions (visible keypoints weighted 1, hidden 0.2) + visibility cross-entropy."""
    import torch.nn.functional as F

    vis = y[..., 2]
    weight = 0.2 + 0.8 * vis
    pos = F.smooth_l1_loss(pred[..., :2], y[..., :2], reduction="none", beta=0.02).sum(-1)
    bce = F.binary_cross_entropy(pred[..., 2].clamp(1e-6, 1 - 1e-6), vis)
    return (pos * weight).mean() * 20.0 + bce


def evaluate(model: Any, crops: np.ndarray, targets: np.ndarray) -> dict[str, float]:
    """Median position error of visible keypoints (crop px) and the visibility AUC."""
    import torch
    from scipy.stats import mannwhitneyu

    model.eval()
    with torch.no_grad():
        pred = torch.cat([model(torch.from_numpy(crops[i:i + 512].astype(np.float32) / 255.0))
                          for i in range(0, len(crops), 512)]).numpy()
    vis = targets[..., 2] > 0.5
    err = np.linalg.norm(pred[..., :2] - targets[..., :2], axis=-1)[vis] * crops.shape[-1]
    conf = pred[..., 2]
    u = mannwhitneyu(conf[vis], conf[~vis]).statistic if vis.any() and (~vis).any() else math.nan
    auc = float(u) / (vis.sum() * (~vis).sum()) if vis.any() and (~vis).any() else math.nan
    return {"median_px": float(np.median(err)), "p90_px": float(np.percentile(err, 90)), "auc": auc}


def train_keypoints(train: Path | list[Path], val: Path, out: Path, *, epochs: int = 30, batch: int = 128,
                    lr: float = 2e-3, resume: Path | None = None, seed: int = 0) -> dict[str, Any]:
    """Train on the crops of ``train`` (one or more files; validation: ``val``), keep the best checkpoint (lowest
    median keypoint error on ``val``), export ONNX to ``out``."""
    import torch

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    files = [train] if isinstance(train, Path) else list(train)
    parts = [np.load(f) for f in files]
    va = np.load(val)
    x_all = torch.from_numpy(np.concatenate([p["crops"] for p in parts]))
    y_all = torch.from_numpy(np.concatenate([p["targets"] for p in parts]))
    size = int(x_all.shape[-1])
    model = build_model(size)
    opt, sched = one_cycle(model, lr=lr, steps=epochs * math.ceil(len(x_all) / batch), resume=resume)
    best: dict[str, Any] = {"median_px": math.inf}
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt = out.with_suffix(".pt")
    history = []
    t0 = time.time()
    for epoch in range(epochs):
        model.train()
        order = torch.randperm(len(x_all), generator=gen)
        total = 0.0
        for i in range(0, len(order), batch):
            j = order[i:i + batch]
            x, y = _augment(x_all[j].float() / 255.0, y_all[j], gen)
            loss = keypoint_loss(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(j)
        metrics = evaluate(model, va["crops"], va["targets"])
        history.append({"epoch": epoch + 1, "loss": total / len(order), **metrics, "s": time.time() - t0})
        print(f"epoch {epoch + 1}/{epochs}: loss {total / len(order):.4f}, val median {metrics['median_px']:.2f} px "
              f"(p90 {metrics['p90_px']:.2f}), visibility AUC {metrics['auc']:.3f}, {time.time() - t0:.0f} s",
              flush=True)
        if metrics["median_px"] < best["median_px"]:
            best = {"epoch": epoch + 1, **metrics}
            torch.save(model.state_dict(), ckpt)
    model.load_state_dict(torch.load(ckpt, map_location="cpu"))
    export_keypoint_onnx(model, out, size=size)
    return {"best": best, "history": history, "checkpoint": str(ckpt), "onnx": str(out)}


def export_keypoint_onnx(model: Any, out: Path, *, size: int = CROP_PX, margin: float = CROP_MARGIN) -> Path:
    """ONNX export (opset 17, dynamic batch) with the metadata :class:`~applefit.detect.KeypointModel` reads."""
    return export_crop_onnx(model, out, output="keypoints", size=size,
                            metadata={"task": "keypoints", "margin": str(margin),
                                      "kpt_names": "stem,base_left,base_right"})


def export_crop_onnx(model: Any, out: Path, *, output: str, size: int, metadata: dict[str, str]) -> Path:
    """ONNX export of a crop network (opset 17, input ``crops``, dynamic batch) with ``metadata`` added."""
    import onnx
    import torch

    model.eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(model, (torch.zeros(1, 4, size, size),), str(out), input_names=["crops"],
                      output_names=[output], dynamic_axes={"crops": {0: "n"}, output: {0: "n"}},
                      opset_version=17, dynamo=False)
    proto = onnx.load(str(out))
    for key, value in {**metadata, "crop_px": str(size), "author": "applefit"}.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(out))
    return out


# ----------------------------------------------------------------------------------------------- CLI


def add_arguments(sub: Any) -> None:
    add_data_parser(sub, "keypoint-data", help="render frames and write apple crops for the keypoint model (.npz)",
                    frames=3000, seed_offset=KEYPOINT_SEED_OFFSET, run=_run_data)
    add_train_parser(sub, "keypoints", help="train the top-down keypoint model on crops and export ONNX",
                     out=Path("runs/keypoints/apple_keypoints.onnx"), epochs=30, batch=128, lr=2e-3, run=_run_train,
                     many_data=True)


def _run_data(args: argparse.Namespace) -> int:
    write_keypoint_data(args.out, split_seeds(args), jobs=args.jobs)
    return 0


def _run_train(args: argparse.Namespace) -> int:
    result = train_keypoints(args.data, args.val, args.out, epochs=args.epochs, batch=args.batch, lr=args.lr,
                             resume=args.resume)
    return report_training(args.out, result)


__all__ = ["build_model", "colour_jitter", "conv_stages", "export_crop_onnx", "export_keypoint_onnx",
           "frame_crops", "perturbed_mask", "train_keypoints", "write_keypoint_data"]
