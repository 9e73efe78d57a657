"""The per-frame work of ``applefit run`` and the ROS node: measure, then track apple IDs."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from applefit.pipeline.frame import FrameLike
from applefit.pipeline.measure import Measure, Measurement
from applefit.pipeline.pieces import join_pieces
from applefit.results import AppleEstimate, AppleStatus, Method, SphereStatus, estimate_row
from applefit.track import AppleTracker


@dataclass(slots=True)
class FrameResult:
    """One processed frame: the measurement and the tracker's apple IDs (same order)."""

    index: int
    stamp_ns: int
    frame_id: str
    measurement: Measurement
    ids: list[int]
    #: Per apple: whether its track counts as an apple by this frame (empty: not known).
    confirmed: list[bool] = dataclasses.field(default_factory=list)

    @property
    def apples(self) -> list[AppleEstimate]:
        return self.measurement.apples

    def rows(self) -> list[dict[str, Any]]:
        """Results CSV rows (:data:`applefit.results.COLUMNS`)."""
        m = self.measurement
        truth = m.truth if len(m.truth) == len(m.apples) else [None] * len(m.apples)
        confirmed: list[bool | None] = list(self.confirmed) if len(self.confirmed) == len(m.apples) \
            else [None] * len(m.apples)
        return [estimate_row(a, apple_id=i, timestamp_s=self.stamp_ns * 1e-9, frame=self.index,
                             score=float(s), confirmed=c, gt=g)
                for a, i, s, c, g in zip(m.apples, self.ids, m.scores, confirmed, truth, strict=True)]

    def to_json(self) -> str:
        """One JSON document: stamp, frame_id and one object of CSV fields per apple (NaN -> null)."""
        apples = [{k: _json_value(v) for k, v in r.items()} for r in self.rows()]
        return json.dumps({"stamp_ns": int(self.stamp_ns), "frame_id": self.frame_id, "frame": self.index,
                           "apples": apples}, separators=(",", ":"))


def _json_value(v: Any) -> Any:
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def geometry_evidence(apple: AppleEstimate, *, border_weight: float = 0.5) -> float:
    """How much one detection's geometry says it is an apple, -1 to 1: the tracker's evidence factor.

    1 when the sphere fitted to the mask's depth stays inside the radius prior and agrees
    with the silhouette's size (the fusion weighted both); -1 otherwise: a flat leaf or a
    background patch gives a sphere at the prior's bound or one that disagrees with its
    outline. A mask cut by the image border has a cut silhouette and few depth points:
    agreement counts ``border_weight``, disagreement nothing.
    """
    agrees = apple.sphere_status == SphereStatus.OK and apple.method in (Method.WEIGHTED, Method.SPHERE)
    if apple.status == AppleStatus.TOUCHES_BORDER:
        return float(border_weight) if agrees else 0.0
    return 1.0 if agrees else -1.0


class FrameProcessor:
    """measure + track: the per-frame work shared by ``applefit run`` and the ROS node.

    ``processor(frame)`` measures and tracks one frame. ``applefit run`` splits it:
    ``found = processor.detect(frame)`` in detection threads
    (:func:`~applefit.pipeline.ahead.detect_ahead`), then ``processor(frame, found)``.
    """

    def __init__(self, measure: Measure, tracker: AppleTracker | None = None) -> None:
        self.measure = measure
        self.tracker = tracker or AppleTracker()
        self.count = 0
        self.apples = 0
        # The tracker's second round (applefit.track): detections from tracker.low_conf up to the
        # measure's own threshold only extend tracks. (A measure of one's own written before
        # score_threshold existed has none: every detection counts, as before.)
        self._threshold = float(getattr(measure, "score_threshold", 0.0))
        low = float(self.tracker.config.low_conf)
        self._min_score = low if 0 < low < self._threshold else None

    def detect(self, frame: FrameLike) -> Measurement:
        """The first half of the measure: what :meth:`__call__` then measures."""
        if self._min_score is None:
            return self.measure.detect(frame)
        return self.measure.detect(frame, min_score=self._min_score)

    def __call__(self, frame: FrameLike, found: Measurement | None = None) -> FrameResult:
        m = self.measure.estimate(frame, found if found is not None else self.detect(frame))
        centers = np.array([a.center for a in m.apples], dtype=float).reshape(-1, 3)
        masks = m.masks if len(m.apples) else np.zeros((0, *frame.depth.shape[:2]), dtype=bool)
        low = np.asarray(m.scores, dtype=float) < self._threshold
        ids = self.tracker.update(frame.stamp_ns, centers, masks, radii=[a.radius for a in m.apples],
                                  scores=[float(x) for x in m.scores],
                                  evidence=[geometry_evidence(a, border_weight=self.tracker.config.border_weight)
                                            for a in m.apples], low=low)
        if self.tracker.last_merged:
            # One apple seen in pieces (the tracker merged them): measured once, on the joined mask.
            # A group that extends no track (ID 0) is dropped below: not worth measuring again.
            parent = np.arange(len(ids))
            for j, head in self.tracker.last_merged.items():
                if ids[head]:
                    parent[j] = head
            m, kept = join_pieces(frame, m, parent, self.measure.estimate)
            ids = [i for i, k in zip(ids, kept, strict=True) if k]
        if 0 in ids:  # low-scoring detections that extend no track are not reported
            m, ids = _select(m, ids, np.array([i != 0 for i in ids], dtype=bool))
        confirmed = [self.tracker.is_confirmed(i) for i in ids]
        result = FrameResult(self.count, int(frame.stamp_ns), str(frame.frame_id), m, ids, confirmed)
        self.count += 1
        self.apples += len(ids)
        return result


def _select(m: Measurement, ids: list[int], keep: np.ndarray) -> tuple[Measurement, list[int]]:
    """The apples of ``m`` (and their IDs) where ``keep``, renumbered in order."""
    return m.select(keep), [i for i, k in zip(ids, keep, strict=True) if k]
