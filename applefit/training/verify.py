"""The apple verifier (:mod:`applefit.detect.verify`): crops of real detections, training, export.

``applefit train verify-data`` renders frames, runs the bundled detection chain on them at
a low score threshold (so that the leaves and background the segmentation model half
believes in are plentiful) and cuts every detection's crop the way the keypoint model
does (:func:`applefit.detect.keypoints.crop_inputs`). A detection is an apple when its
box matches an apple's (IoU >= 0.5, hidden apples included) or most of its mask lies on
one; it is not an apple when almost none of its mask lies on any apple; anything between
(a mask across two apples and a leaf) is left out.

``applefit train verify`` trains a small convolutional network on those crops with torch
(the ``train`` extra) and exports it to ONNX with the metadata the runtime checks.

Seeds: the ``train`` split from ``--seed-offset`` (default 20000, scenes no other model
was trained on), validation from the ``val`` split at the same offset.
"""

from __future__ import annotations

import argparse
import functools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from applefit.detect.keypoints import CROP_MARGIN, CROP_PX, crop_inputs, crop_windows
from applefit.training.crops import (
    add_data_parser,
    add_train_parser,
    one_cycle,
    report_training,
    split_seeds,
    write_crop_set,
)
from applefit.training.keypoints import colour_jitter, conv_stages, export_crop_onnx

#: Default first seed of the verifier's frames within each split (disjoint from the YOLO and keypoint sets).
VERIFY_SEED_OFFSET = 20_000
#: The segmentation threshold the training detections are taken at (below the runtime default 0.25).
DATA_CONF = 0.05
#: Share of a detection's mask on apples: at least ``APPLE_SHARE`` on one, an apple; under ``OTHER_SHARE`` on any,
#: not one; at least ``SECOND_SHARE`` on a second apple, a mask over two apples (not one apple either).
APPLE_SHARE, OTHER_SHARE, SECOND_SHARE = 0.7, 0.2, 0.25


def detection_overlaps(truth_masks: np.ndarray, masks: np.ndarray, boxes: np.ndarray) -> dict[str, np.ndarray]:
    """Per detection (N,): the share of its mask on the apple it covers most (``first``), on the next one
    (``second``), on any apple (``any``), and its best box IoU with an apple's box (``box_iou``)."""
    from applefit.detect import box_iou, mask_boxes

    n = len(masks)
    truth = np.asarray(truth_masks, bool)
    if not n or not len(truth):
        zero = np.zeros(n)
        return {"first": zero, "second": zero, "any": zero, "box_iou": zero}
    area = np.maximum(masks.sum(axis=(1, 2)), 1)
    shares = np.sort((masks[:, None] & truth[None]).sum(axis=(2, 3)) / area[:, None], axis=1)
    return {"first": shares[:, -1], "second": shares[:, -2] if len(truth) > 1 else np.zeros(n),
            "any": (masks & truth.any(axis=0)).sum(axis=(1, 2)) / area,
            "box_iou": box_iou(mask_boxes(truth), boxes).max(axis=0)}


def detection_labels(truth_masks: np.ndarray, masks: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) 1 one apple, 0 not one apple, -1 left out, for detections ``masks`` / ``boxes`` against ``truth_masks``.

    One apple: most of the mask on one apple (``APPLE_SHARE``), or its box on an apple's box
    with little of the mask on a second apple. Not one apple: almost nothing on any apple
    (``OTHER_SHARE``: a leaf, background), or a good part on each of two apples (``SECOND_SHARE``:
    one mask over a cluster, which would be measured as one large apple).
    """
    return labels_from_overlaps(detection_overlaps(truth_masks, masks, boxes))


def labels_from_overlaps(o: dict[str, np.ndarray]) -> np.ndarray:
    """:func:`detection_labels` from the overlaps of :func:`detection_overlaps`."""
    label = np.full(len(o["first"]), -1, np.int64)
    label[(o["any"] < OTHER_SHARE) | (o["second"] >= SECOND_SHARE)] = 0
    label[(o["first"] >= APPLE_SHARE) | ((o["box_iou"] >= 0.5) & (o["second"] < OTHER_SHARE))] = 1
    return label


def frame_crops(seed: int, *, size: int = CROP_PX, margin: float = CROP_MARGIN) -> dict[str, np.ndarray]:
    """One rendered frame's labelled detections: ``crops`` (n, 4, S, S) uint8, ``labels`` (n,) 1/0, ``scores`` (n,),
    and ``share_first`` ... ``share_box_iou`` (n,), their :func:`detection_overlaps`."""
    from applefit.synth import render_frame

    detector = _detector()
    frame = render_frame(seed)
    found = detector.detect(frame.rgb)
    overlaps = detection_overlaps(frame.masks, found.masks, found.boxes)
    label = labels_from_overlaps(overlaps)
    keep = label >= 0
    masks = found.masks[keep]
    crops = (crop_inputs(frame.rgb, masks, crop_windows(masks, margin=margin), size=size) if len(masks)
             else np.zeros((0, 4, size, size), np.float32))
    # The overlaps are kept too, so that another labelling rule needs no new rendering.
    return {"crops": np.round(np.clip(crops, 0, 1) * 255).astype(np.uint8), "labels": label[keep].astype(np.uint8),
            "scores": found.scores[keep].astype(np.float32),
            **{f"share_{k}": v[keep].astype(np.float32) for k, v in overlaps.items()}}


@functools.cache
def _detector() -> Any:
    """One detector per process: the bundled segmentation model alone (no keypoints, no verifier) at ``DATA_CONF``."""
    from applefit.detect import Detector

    return Detector.from_config(conf=DATA_CONF, use_pose=False, verify="off", threads=1)


def write_verify_data(path: Path, seeds: list[int], *, jobs: int = 1) -> int:
    """Render ``seeds``, detect, write the labelled crops to one ``.npz``; returns the number of crops."""
    labels = write_crop_set(path, seeds, frame_crops, jobs=jobs)["labels"]
    n, apples = len(labels), int(labels.sum())
    print(f"wrote {n} detection crops ({apples} one apple, {n - apples} not) to {path}")
    return n


# ----------------------------------------------------------------------------------------------- model


def build_model() -> Any:
    """The network: 4 stride-2 stages of 3x3 convolutions (BatchNorm, ReLU), global average pool, a logistic unit."""
    import torch
    from torch import nn

    class VerifyNet(nn.Module):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.features = conv_stages([(4, 16), (16, 32), (32, 64), (64, 96)])
            self.head = nn.Linear(96, 1)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            # Probability that the crop's mask is an apple (a logit during training: see logits()).
            return torch.sigmoid(self.logits(x))

        def logits(self, x: torch.Tensor) -> torch.Tensor:
            return self.head(self.features(x).mean(dim=(2, 3)))

    return VerifyNet()


def evaluate(model: Any, crops: np.ndarray, labels: np.ndarray, scores: np.ndarray, *,
             conf: float = 0.25) -> dict[str, float]:
    """Over the detections scoring at least ``conf`` (the runtime threshold): the AUC of the probability
    (apples against the rest) and, per threshold, the shares of apples kept and of the rest dropped."""
    import torch
    from scipy.stats import mannwhitneyu

    model.eval()
    with torch.no_grad():
        prob = torch.cat([model(torch.from_numpy(crops[i:i + 512].astype(np.float32) / 255.0))
                          for i in range(0, len(crops), 512)]).numpy().reshape(-1)
    sel = scores >= conf
    apple, prob = labels[sel] == 1, prob[sel]
    out = {"n_apples": float(apple.sum()), "n_other": float((~apple).sum())}
    if apple.any() and (~apple).any():
        out["auc"] = float(mannwhitneyu(prob[apple], prob[~apple]).statistic) / (apple.sum() * (~apple).sum())
        for th in THRESHOLDS:
            out[f"apples_kept@{th}"] = float((prob[apple] >= th).mean())
            out[f"other_dropped@{th}"] = float((prob[~apple] < th).mean())
    return out


#: Thresholds the validation reports (``detect.verify_min`` is one of them).
THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.5)


def train_verify(train: Path, val: Path, out: Path, *, epochs: int = 12, batch: int = 256, lr: float = 3e-3,
                 apples_per_epoch: int = 12_000, resume: Path | None = None, seed: int = 0) -> dict[str, Any]:
    """Train on the crops of ``train`` (validation: ``val``), the two classes weighted equally; keep the best
    checkpoint (highest validation AUC), export ONNX to ``out``.

    Each epoch sees every non-apple and a fresh random ``apples_per_epoch`` of the apples
    (apples are ten times as many: all of them every epoch would mostly repeat easy cases).
    """
    import torch
    import torch.nn.functional as F

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    tr, va = np.load(train), np.load(val)
    x_all = torch.from_numpy(tr["crops"])
    y_all = torch.from_numpy(tr["labels"].astype(np.float32))
    apples, other = torch.nonzero(y_all > 0.5).view(-1), torch.nonzero(y_all < 0.5).view(-1)
    per_epoch = min(apples_per_epoch, len(apples))
    # Equal total weight per class in each epoch.
    w_other = per_epoch / max(len(other), 1)
    model = build_model()
    opt, sched = one_cycle(model, lr=lr, steps=epochs * math.ceil((per_epoch + len(other)) / batch), resume=resume)
    best: dict[str, Any] = {"auc": -math.inf}
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt = out.with_suffix(".pt")
    history = []
    t0 = time.time()
    for epoch in range(epochs):
        model.train()
        picked = apples[torch.randperm(len(apples), generator=gen)[:per_epoch]]
        both = torch.cat([picked, other])
        order = both[torch.randperm(len(both), generator=gen)]
        total = 0.0
        for i in range(0, len(order), batch):
            j = order[i:i + batch]
            x = x_all[j].float() / 255.0
            flip = torch.rand(len(j), generator=gen) < 0.5
            x = colour_jitter(torch.where(flip[:, None, None, None], x.flip(3), x), gen)
            y = y_all[j]
            weight = torch.where(y > 0.5, 1.0, w_other)
            loss = F.binary_cross_entropy_with_logits(model.logits(x).view(-1), y, weight=weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(j)
        # Selection on every validation detection (from DATA_CONF: more non-apples than above the runtime 0.25).
        metrics = evaluate(model, va["crops"], va["labels"], va["scores"], conf=DATA_CONF)
        runtime = evaluate(model, va["crops"], va["labels"], va["scores"])
        history.append({"epoch": epoch + 1, "loss": total / len(order), **metrics,
                        "at_conf_0.25": runtime, "s": time.time() - t0})
        print(f"epoch {epoch + 1}/{epochs}: loss {total / len(order):.4f}, val AUC {metrics.get('auc', math.nan):.4f} "
              f"(scores >= 0.25: {runtime.get('auc', math.nan):.4f}, at 0.2 apples kept "
              f"{runtime.get('apples_kept@0.2', math.nan):.4f}, other dropped "
              f"{runtime.get('other_dropped@0.2', math.nan):.3f}), {time.time() - t0:.0f} s", flush=True)
        if metrics.get("auc", -math.inf) > best["auc"]:
            best = {"epoch": epoch + 1, **metrics}
            torch.save(model.state_dict(), ckpt)
    model.load_state_dict(torch.load(ckpt, map_location="cpu"))
    size = int(x_all.shape[-1])
    export_crop_onnx(model, out, output="apple", size=size,
                     metadata={"task": "apple_verify", "margin": str(CROP_MARGIN)})
    return {"best": best, "history": history, "checkpoint": str(ckpt), "onnx": str(out)}


# ----------------------------------------------------------------------------------------------- CLI


def add_arguments(sub: Any) -> None:
    add_data_parser(sub, "verify-data", help="render frames, detect, write labelled detection crops for the verifier",
                    frames=5000, seed_offset=VERIFY_SEED_OFFSET, run=_run_data)
    k = add_train_parser(sub, "verify", help="train the apple verifier on detection crops and export ONNX",
                         out=Path("runs/verify/apple_verify.onnx"), epochs=12, batch=256, lr=3e-3, run=_run_train)
    k.add_argument("--apples-per-epoch", type=int, default=12_000,
                   help="apple crops drawn afresh each epoch (every non-apple crop is used every epoch)")


def _run_data(args: argparse.Namespace) -> int:
    write_verify_data(args.out, split_seeds(args), jobs=args.jobs)
    return 0


def _run_train(args: argparse.Namespace) -> int:
    result = train_verify(args.data, args.val, args.out, epochs=args.epochs, batch=args.batch, lr=args.lr,
                          apples_per_epoch=args.apples_per_epoch, resume=args.resume)
    return report_training(args.out, result)


__all__ = ["build_model", "detection_labels", "detection_overlaps", "frame_crops", "labels_from_overlaps",
           "train_verify", "write_verify_data"]
