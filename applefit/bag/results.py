"""Results as messages: applefit_msgs/AppleArray (rosbags) and per-frame JSON with the CSV fields."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from applefit.bag.measure import Measure, Measurement
from applefit.bag.types import APPLE_ARRAY, typestore
from applefit.bag.writer import header_msg
from applefit.result import AppleEstimate
from applefit.results_csv import estimate_row
from applefit.track import AppleTracker


@dataclass(slots=True)
class FrameResult:
    """One processed frame: the measurement and the tracker's apple IDs (same order)."""

    index: int
    stamp_ns: int
    frame_id: str
    measurement: Measurement
    ids: list[int]

    @property
    def apples(self) -> list[AppleEstimate]:
        return self.measurement.apples

    def rows(self) -> list[dict[str, Any]]:
        """CSV rows (applefit.results_csv columns)."""
        m = self.measurement
        truth = m.truth if len(m.truth) == len(m.apples) else [None] * len(m.apples)
        return [estimate_row(a, apple_id=i, timestamp_s=self.stamp_ns * 1e-9, frame=self.index,
                             score=float(s), gt=g)
                for a, i, s, g in zip(m.apples, self.ids, m.scores, truth)]

    def to_json(self) -> str:
        """One JSON document: stamp, frame_id and one object of CSV fields per apple (NaN -> null)."""
        def clean(v: Any) -> Any:
            if isinstance(v, (float, np.floating)):
                return float(v) if math.isfinite(float(v)) else None
            if isinstance(v, np.integer):
                return int(v)
            return v
        apples = [{k: clean(v) for k, v in r.items()} for r in self.rows()]
        return json.dumps({"stamp_ns": int(self.stamp_ns), "frame_id": self.frame_id, "frame": self.index,
                           "apples": apples}, separators=(",", ":"))


class FrameProcessor:
    """measure + track: the per-frame work shared by ``applefit run`` and the ROS node."""

    def __init__(self, measure: Measure, tracker: AppleTracker | None = None) -> None:
        self.measure = measure
        self.tracker = tracker or AppleTracker()
        self.count = 0
        self.apples = 0

    def prepare(self, frame: Any) -> Any:
        """The first half of the measure (detection) when it has one, else None."""
        prepare = getattr(self.measure, "prepare", None)
        return prepare(frame) if prepare is not None else None

    def __call__(self, frame: Any, prepared: Any = None) -> FrameResult:
        m = self.measure(frame) if prepared is None else self.measure.finish(frame, prepared)  # type: ignore[attr-defined]
        centers = np.array([a.center for a in m.apples], dtype=float).reshape(-1, 3)
        masks = m.masks if len(m.apples) else np.zeros((0,) + frame.depth.shape[:2], dtype=bool)
        ids = self.tracker.update(frame.stamp_ns, centers, masks, radii=[a.radius for a in m.apples])
        result = FrameResult(self.count, int(frame.stamp_ns), str(getattr(frame, "frame_id", "")), m, ids)
        self.count += 1
        self.apples += len(ids)
        return result


def _f(x: float) -> float:
    return float(x)


def apple_array_msg(result: FrameResult) -> Any:
    """applefit_msgs/msg/AppleArray (rosbags message) for one frame."""
    store = typestore()
    apple_t = store.types["applefit_msgs/msg/Apple"]
    point_t = store.types["geometry_msgs/msg/Point"]
    vec_t = store.types["geometry_msgs/msg/Vector3"]
    array_t = store.types[APPLE_ARRAY]
    apples = []
    for a, i, s in zip(result.apples, result.ids, result.measurement.scores):
        axis = np.zeros(3) if a.axis is None or not np.all(np.isfinite(a.axis)) else np.asarray(a.axis, float)
        c = np.asarray(a.center, float)
        apples.append(apple_t(
            id=int(i), center=point_t(x=_f(c[0]), y=_f(c[1]), z=_f(c[2])), radius=_f(a.radius),
            radius_sigma=_f(a.radius_sigma), circle_radius=_f(a.circle_radius), sphere_radius=_f(a.sphere_radius),
            axis=vec_t(x=_f(axis[0]), y=_f(axis[1]), z=_f(axis[2])), axis_status=str(a.axis_status),
            theta=_f(a.theta), method=str(a.method), status=str(a.status), score=float(s)))
    return array_t(header=header_msg(result.stamp_ns, result.frame_id), apples=apples)


__all__ = ["FrameProcessor", "FrameResult", "apple_array_msg"]
