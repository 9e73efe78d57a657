"""Crop sets of the two crop networks: the seeds of a split, and one file holding every frame's crops."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from applefit.errors import InputError
from applefit.training.crops import split_seeds, write_crop_set
from applefit.training.keypoints import frame_crops


def test_split_seeds_start_at_the_split_base_plus_the_offset() -> None:
    args = argparse.Namespace(split="val", seed_offset=20_000, frames=3)
    assert split_seeds(args) == [120_000, 120_001, 120_002]
    with pytest.raises(InputError, match="--frames"):
        split_seeds(argparse.Namespace(split="train", seed_offset=0, frames=0))


def test_a_crop_set_is_every_frame_s_crops_in_seed_order(tmp_path: Path) -> None:
    seeds = [110_000, 110_001]
    data = write_crop_set(tmp_path / "set.npz", seeds, frame_crops, jobs=1)
    parts = [frame_crops(s) for s in seeds]
    with np.load(tmp_path / "set.npz") as saved:
        np.testing.assert_array_equal(saved["seeds"], seeds)
        for key in ("crops", "targets", "z_m", "visible"):
            np.testing.assert_array_equal(saved[key], np.concatenate([p[key] for p in parts]))
            np.testing.assert_array_equal(data[key], saved[key])
    assert len(data["crops"]) == sum(len(p["crops"]) for p in parts) > 0
