"""What the two crop networks' training shares (the keypoint model, the apple verifier): crop sets and their CLI.

A crop set is one ``.npz`` of per-frame arrays concatenated over rendered frames
(:func:`write_crop_set`); ``applefit train keypoint-data`` and ``verify-data`` take the
same options (:func:`add_data_parser`) and seed ranges (:func:`split_seeds`).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from applefit.errors import InputError

#: Seed bases of the splits (as applefit train data).
SPLIT_BASE = {"train": 0, "val": 100_000}


def write_crop_set(path: Path, seeds: list[int], frame_crops: Callable[[int], dict[str, np.ndarray]], *,
                   jobs: int = 1) -> dict[str, np.ndarray]:
    """``frame_crops(seed)`` for every seed (``jobs`` processes), concatenated and written to ``path`` (.npz)."""
    t0 = time.time()
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs) as pool:
            parts = list(pool.map(frame_crops, seeds, chunksize=16))
    else:
        parts = [frame_crops(s) for s in seeds]
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, seeds=np.asarray(seeds), **data)  # type: ignore[arg-type]
    print(f"{len(seeds)} frames in {time.time() - t0:.0f} s", end="; ")
    return data


def split_seeds(args: argparse.Namespace) -> list[int]:
    """The seeds of ``--split`` / ``--seed-offset`` / ``--frames``."""
    if args.frames < 1:
        raise InputError("--frames must be >= 1")
    base = SPLIT_BASE[args.split] + args.seed_offset
    return [base + i for i in range(args.frames)]


def add_data_parser(sub: Any, name: str, *, help: str, frames: int, seed_offset: int,
                    run: Callable[[argparse.Namespace], int]) -> None:
    """A ``applefit train NAME`` command that renders frames into one crop set."""
    d = sub.add_parser(name, help=help)
    d.add_argument("--out", type=Path, required=True)
    d.add_argument("--split", choices=tuple(SPLIT_BASE), default="train")
    d.add_argument("--frames", type=int, default=frames)
    d.add_argument("--seed-offset", type=int, default=seed_offset)
    d.add_argument("--jobs", type=int, default=1)
    d.set_defaults(_train_step=run)


def add_train_parser(sub: Any, name: str, *, help: str, out: Path, epochs: int, batch: int, lr: float,
                     run: Callable[[argparse.Namespace], int], many_data: bool = False) -> argparse.ArgumentParser:
    """A ``applefit train NAME`` command that trains a crop network on crop sets; returned to add options."""
    k: argparse.ArgumentParser = sub.add_parser(name, help=help)
    k.add_argument("--data", type=Path, nargs="+" if many_data else None, required=True,
                   help="training crop set(s) (.npz)")
    k.add_argument("--val", type=Path, required=True, help="validation crop set (.npz, --split val)")
    k.add_argument("--out", type=Path, default=out)
    k.add_argument("--epochs", type=int, default=epochs)
    k.add_argument("--batch", type=int, default=batch)
    k.add_argument("--lr", type=float, default=lr)
    k.add_argument("--resume", type=Path, default=None, help="start from this state dict (.pt)")
    k.set_defaults(_train_step=run)
    return k


def one_cycle(model: Any, *, lr: float, steps: int, resume: Path | None = None) -> tuple[Any, Any]:
    """AdamW and a one-cycle learning rate over ``steps`` for ``model``, first loading ``resume`` (a state dict)."""
    import torch

    if resume is not None:
        model.load_state_dict(torch.load(resume, map_location="cpu"))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    return opt, torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.15)


def report_training(out: Path, result: dict[str, Any]) -> int:
    """Write a training run's result next to its ONNX file (.json) and say which epoch was kept."""
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    print(f"best epoch {result['best']['epoch']}: {result['best']}; ONNX {result['onnx']}")
    return 0


__all__ = ["SPLIT_BASE", "add_data_parser", "add_train_parser", "one_cycle", "report_training", "split_seeds",
           "write_crop_set"]
