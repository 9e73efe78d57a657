"""``applefit estimate FRAME.npz``: measure the apples of one saved frame and print JSON.

The frame is an npz written by ``applefit synth`` (applefit.synth.save_frame): its depth,
intrinsics and masks are used, and its keypoints unless ``--no-keypoints``. With ``--truth``
each result also carries the frame's ground truth for that apple.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from applefit.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("frame", type=Path, help="frame .npz (from applefit synth)")
    parser.add_argument("--config", type=Path, default=None, help="YAML parameter file (geometry section)")
    parser.add_argument("--no-keypoints", action="store_true", help="ignore the frame's keypoints")
    parser.add_argument("--truth", action="store_true", help="add the ground truth of each apple")
    parser.add_argument("--ply", type=Path, default=None,
                        help="write each apple's back-projected mask cloud to DIR/apple_<i>.ply")
    parser.add_argument("--indent", type=int, default=2, help="JSON indent (0: one line)")


def _clean(value: Any) -> Any:
    """JSON has no NaN: write null instead, so every parser reads the output."""
    if isinstance(value, float):
        return None if not math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def run(args: argparse.Namespace) -> int:
    from applefit.config import load_section
    from applefit.estimate import estimate_apples
    from applefit.geometry.config import GeometryConfig

    if not args.frame.is_file():
        raise InputError(f"frame file not found: {args.frame}")
    try:
        from applefit.synth import load_frame
    except ImportError as exc:  # pragma: no cover - synth ships with the package
        raise InputError(f"cannot read frames: {exc}") from None
    frame = load_frame(args.frame)
    cfg = load_section(GeometryConfig, "geometry", args.config)
    kp = None if args.no_keypoints else frame.keypoints
    apples = estimate_apples(frame.depth, frame.intrinsics, frame.masks, keypoints=kp, config=cfg)
    out = []
    for est in apples:
        row = est.to_dict()
        row["diameter"] = est.diameter
        if args.truth and est.index < len(frame.apples):
            row["truth"] = frame.apples[est.index].to_dict()
        out.append(row)
    if args.ply is not None:
        _write_plys(args.ply, frame)
    doc = {"frame": str(args.frame), "n_apples": len(out), "apples": out}
    json.dump(_clean(doc), sys.stdout, indent=args.indent or None)
    sys.stdout.write("\n")
    return 0


def _write_plys(folder: Path, frame: Any) -> None:
    from applefit.geometry.cloud import backproject, depth_to_metres, mask_pixels, save_ply

    depth_m = depth_to_metres(frame.depth)
    for i, mask in enumerate(frame.masks):
        u, v, z = mask_pixels(mask, depth_m)
        if len(z):
            colors = frame.rgb[v.astype(int), u.astype(int)]
            save_ply(folder / f"apple_{i}.ply", backproject(u, v, z, frame.intrinsics), colors)
