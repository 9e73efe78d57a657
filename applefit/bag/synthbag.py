"""Synthetic ROS 2 bags: the three realsense-ros camera topics plus exact ground truth.

The camera moves along a tree row so apples enter, stay in and leave the view.
Color and depth stamps are slightly jittered (as the D435's color and depth
sensors are) so the approximate-time pairing matters. The ground truth topic is a
std_msgs/String JSON document per frame (:mod:`applefit.bag.groundtruth`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from applefit.bag.groundtruth import GROUND_TRUTH_TOPIC, encode_ground_truth
from applefit.bag.reader import BagTopics
from applefit.bag.spheres import SphereRow, render_spheres
from applefit.bag.types import CAMERA_INFO, IMAGE, STRING, typestore
from applefit.bag.writer import BagWriter, header_msg
from applefit.camera import D435_640x480, CameraIntrinsics
from applefit.errors import InputError

#: Renderers: "spheres" (analytic, fast, exact) or "treerow" (applefit.synth: leaves, branches, shapes).
RENDERERS = ("spheres", "treerow")
START_NS = 1_700_000_000_000_000_000


@dataclass(slots=True)
class SyntheticBagInfo:
    path: Path
    frames: int
    apple_ids: set[int]          # every apple seen (visible_fraction > 0) in some frame
    duration_s: float


def camera_info_msg(k: CameraIntrinsics, stamp_ns: int, frame_id: str) -> Any:
    info_t = typestore().types[CAMERA_INFO]
    roi_t = typestore().types["sensor_msgs/msg/RegionOfInterest"]
    return info_t(
        header=header_msg(stamp_ns, frame_id), height=k.height, width=k.width, distortion_model="plumb_bob",
        d=np.zeros(5), k=k.matrix.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=np.array([k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0, binning_y=0,
        roi=roi_t(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def image_msg(array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str) -> Any:
    image_t = typestore().types[IMAGE]
    array = np.ascontiguousarray(array)
    h, w = array.shape[:2]
    return image_t(header=header_msg(stamp_ns, frame_id), height=h, width=w, encoding=encoding,
                   is_bigendian=0, step=array.strides[0], data=array.reshape(-1).view(np.uint8))


def _treerow_renderer(length_m: float, seed: int, k: CameraIntrinsics) -> Callable[[float, int], Any]:
    from applefit import synth  # the full renderer (synth engineer's API)

    world = synth.TreeRow(length_m=length_m, seed=seed)  # type: ignore[attr-defined]

    def render(x_m: float, frame_seed: int) -> Any:
        pose = np.eye(4)
        pose[0, 3] = x_m
        return synth.render_view(world, pose, k, frame_seed)  # type: ignore[attr-defined]
    return render


def write_synthetic_bag(
    path: str | Path,
    *,
    frames: int = 60,
    fps: float = 15.0,
    speed_mps: float = 0.2,
    n_apples: int | None = None,
    seed: int = 0,
    intrinsics: CameraIntrinsics = D435_640x480,
    renderer: str = "spheres",
    jitter_ms: float = 4.0,
    topics: BagTopics = BagTopics(),
    frame_id: str = "camera_color_optical_frame",
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> SyntheticBagInfo:
    """Write a synthetic RGB-D bag to ``path`` (``.mcap`` file, or a rosbag2 directory otherwise).

    The camera starts at the row's left end and moves ``speed_mps`` along it; the
    row is long enough for the whole pass, plus some apples beyond both ends.
    Depth stamps differ from color stamps by up to ``jitter_ms`` (uniform).
    """
    if frames < 1 or fps <= 0:
        raise InputError(f"need frames >= 1 and fps > 0, got frames={frames}, fps={fps}")
    if renderer not in RENDERERS:
        raise InputError(f"unknown renderer {renderer!r}; choose one of {RENDERERS}")
    period_ns = int(round(1e9 / fps))
    travel_m = speed_mps * (frames - 1) / fps
    rng = np.random.default_rng(seed + 7919)
    if renderer == "spheres":
        half_w = 0.8 * intrinsics.width / (2 * intrinsics.fx)  # half view width at 0.8 m
        row = SphereRow.random(length_m=travel_m + 2 * half_w,
                               n_apples=n_apples or max(4, int(round(10 * (travel_m + 2 * half_w)))), seed=seed)
        row.centers[:, 0] -= half_w
        render = lambda x_m, s: render_spheres(row, x_m, intrinsics, seed=s)  # noqa: E731
    else:
        render = _treerow_renderer(travel_m + 1.0, seed, intrinsics)
    seen: set[int] = set()
    with BagWriter(path, overwrite=overwrite) as bag:
        for i in range(frames):
            t = START_NS + i * period_ns
            td = t + int(rng.uniform(-jitter_ms, jitter_ms) * 1e6)
            view = render(speed_mps * i / fps, seed * 100_003 + i)
            seen.update(int(a.apple_id) for a, m in zip(view.apples, view.masks) if m.any())
            # Ground truth first, so a reader has it when the color image arrives.
            bag.write(topics.ground_truth, STRING, t,
                      typestore().types[STRING](data=encode_ground_truth(view, t)))
            bag.write(topics.camera_info, CAMERA_INFO, t, camera_info_msg(intrinsics, t, frame_id))
            bag.write(topics.color, IMAGE, t, image_msg(view.rgb, "rgb8", t, frame_id))
            bag.write(topics.depth, IMAGE, max(td, t - period_ns // 2),
                      image_msg(view.depth, "16UC1", td, frame_id))
            if progress is not None:
                progress(i + 1, frames)
    return SyntheticBagInfo(Path(path), frames, seen, (frames - 1) / fps)


__all__ = ["GROUND_TRUTH_TOPIC", "RENDERERS", "SyntheticBagInfo", "write_synthetic_bag"]
