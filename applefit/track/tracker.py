"""Apple IDs across frames: 3D center gating plus mask overlap, solved as an assignment.

Each apple gets an ID that stays the same while it is in view, so it is counted and
picked once. Per frame:

1. **Split detections are merged.** Two detections of one frame whose 3D centers lie
   within ``merge_radius_factor`` times the larger radius of each other are one apple
   seen in two pieces (visible masks of different apples never overlap, and their
   centers are at least the sum of their radii apart): the lower-scoring one gets the
   higher-scoring one's ID and the tracker follows the union of their masks.
2. **Matching.** The cost of matching track *t* with detection *d* is

       cost = w_center * |c_d - (c_t + v_t * dt)| / gate  +  w_mask * (1 - IoU(mask_t, mask_d))

   over the pairs that pass the gate (predicted 3D center within ``gate_m``, widened by
   ``gate_growth_m`` per missed frame, or mask IoU at least ``min_iou``), minimised with
   the Hungarian method (scipy.optimize.linear_sum_assignment). Detections the caller marks
   *low* (scores under the detector's threshold, down to ``low_conf``) are matched in a second
   round, to the tracks the others left unmatched, and never start a track: an apple whose
   score dips for a few frames (half hidden, in shade) keeps its track, while a low-scoring
   leaf does not become one (ByteTrack's two rounds: Zhang et al., "ByteTrack: Multi-Object
   Tracking by Associating Every Detection Box", ECCV 2022). A pair matched by the mask alone
   does not move the track's 3D center (a depth glitch), unless the track's previous match was
   mask-only too and the two detections' centers agree (moved with the scene): then the track's
   own center is the wrong one (its first detection's center was pulled off by a neighbour), and
   it takes the detection's.
3. **Survival.** A track survives ``max_missed`` frames without a match; a confirmed track
   whose predicted box center is still inside the image survives ``max_missed_in_view``, so an
   apple hidden behind a leaf for a while keeps its ID, while short false detections and
   apples that left the view close soon.
4. **Counting on evidence.** Each matched detection adds evidence: its score times the
   caller's evidence factor, 1 when its geometry looks like an apple (e.g. the sphere fit
   agrees with the silhouette and the radius is plausible), less where the geometry says
   less (a mask cut by the image border), and ``-inconsistent_penalty * score`` when it
   does not look like one. A
   track counts as an apple (is *confirmed*, for good) once it has been matched in
   ``min_hits`` frames and its evidence reaches ``min_evidence``. A static bright leaf
   tracks cleanly, but its flat surface gives no sphere that agrees with its outline.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from applefit.config import load_section
from applefit.errors import ConfigError, InputError

Box = tuple[int, int, int, int]


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """The ``tracker:`` section of config/applefit.yaml."""

    #: Largest distance (m) between a track's predicted center and a detection's center.
    gate_m: float = 0.06
    #: The gate widens by this much (m) per frame the track went unmatched (the prediction drifts).
    gate_growth_m: float = 0.002
    #: Mask IoU that lets a pair match even without a usable 3D center.
    min_iou: float = 0.3
    #: Weights of the center and mask terms of the cost.
    center_weight: float = 1.0
    mask_weight: float = 1.0
    #: Frames a track may go unmatched before it is closed.
    max_missed: int = 5
    #: Frames a confirmed track predicted inside the image may go unmatched (occluded apples).
    max_missed_in_view: int = 30
    #: Frames a track must be matched in to count as an apple (1 counts every detection).
    min_hits: int = 3
    #: Evidence (sum of the scores of geometrically consistent detections, less the penalty of
    #: inconsistent ones) a track needs to count as an apple; 0 counts on ``min_hits`` alone.
    min_evidence: float = 1.5
    #: An inconsistent detection takes away this many times its score.
    inconsistent_penalty: float = 0.5
    #: The evidence of a detection cut by the image border counts this much (its silhouette is cut).
    border_weight: float = 0.5
    #: Two detections of one frame closer (3D centers) than this times the larger radius are one apple.
    merge_radius_factor: float = 1.0
    #: Predict every track with the median velocity of the tracked apples (they hang still and
    #: move with the camera); false: each track with its own velocity (apples that move on their own).
    scene_motion: bool = True
    #: Smoothing of the per-track velocity (0 = constant position, 1 = last displacement only).
    velocity_alpha: float = 0.5
    #: Detections scoring from this up to ``detect.conf`` extend tracks (second round) but start none;
    #: 0 or at least ``detect.conf``: no second round. (ultralytics' trackers detect down to 0.1 alike.)
    low_conf: float = 0.1

    def __post_init__(self) -> None:
        if not self.gate_m > 0:
            raise ConfigError(f"tracker.gate_m must be > 0, got {self.gate_m}")
        if not self.gate_growth_m >= 0:
            raise ConfigError(f"tracker.gate_growth_m must be >= 0, got {self.gate_growth_m}")
        if not 0 < self.min_iou <= 1:
            raise ConfigError(f"tracker.min_iou must be in (0, 1], got {self.min_iou}")
        if int(self.max_missed) < 0 or int(self.min_hits) < 1:
            raise ConfigError("tracker.max_missed must be >= 0 and tracker.min_hits >= 1")
        if int(self.max_missed_in_view) < int(self.max_missed):
            raise ConfigError(f"tracker.max_missed_in_view ({self.max_missed_in_view}) must be >= "
                              f"tracker.max_missed ({self.max_missed})")
        if not self.min_evidence >= 0 or not self.inconsistent_penalty >= 0:
            raise ConfigError("tracker.min_evidence and tracker.inconsistent_penalty must be >= 0")
        if not 0 <= self.border_weight <= 1:
            raise ConfigError(f"tracker.border_weight must be in [0, 1], got {self.border_weight}")
        if not self.merge_radius_factor >= 0:
            raise ConfigError(f"tracker.merge_radius_factor must be >= 0, got {self.merge_radius_factor}")
        if not 0 <= self.velocity_alpha <= 1:
            raise ConfigError(f"tracker.velocity_alpha must be in [0, 1], got {self.velocity_alpha}")
        if not 0 <= self.low_conf <= 1:
            raise ConfigError(f"tracker.low_conf must be in [0, 1], got {self.low_conf}")

    @classmethod
    def load(cls, path: str | None = None) -> TrackerConfig:
        return load_section(cls, "tracker", path)


@dataclass(slots=True)
class Track:
    """One apple followed over frames."""

    track_id: int
    center: np.ndarray          # last measured center (NaN if unknown), m
    velocity: np.ndarray        # m/s in the camera frame (camera motion shows up here)
    mask: np.ndarray | None     # last visible mask, (H, W) bool
    box: Box
    last_stamp_ns: int
    hits: int = 1
    missed: int = 0
    radii: list[float] = field(default_factory=list)
    #: Accumulated evidence that this is an apple (see the module docstring).
    evidence: float = 0.0
    confirmed: bool = False
    #: Box-center velocity in pixels/s (to tell whether a lost track is still in view).
    pixel_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: Center of the detection of the last frame when the mask alone matched it (NaN otherwise), m.
    off_center: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


def _box(mask: np.ndarray) -> Box:
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    if not rows.any():
        return (0, 0, 0, 0)
    y0, y1 = np.flatnonzero(rows)[[0, -1]]
    x0, x1 = np.flatnonzero(cols)[[0, -1]]
    return (int(x0), int(y0), int(x1) + 1, int(y1) + 1)


def _box_center(box: Box) -> np.ndarray:
    return np.array([(box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0])


def _iou(a: np.ndarray, box_a: Box, b: np.ndarray, box_b: Box, area_a: int, area_b: int) -> float:
    x0, y0 = max(box_a[0], box_b[0]), max(box_a[1], box_b[1])
    x1, y1 = min(box_a[2], box_b[2]), min(box_a[3], box_b[3])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    inter = int(np.count_nonzero(a[y0:y1, x0:x1] & b[y0:y1, x0:x1]))
    union = area_a + area_b - inter
    return inter / union if union else 0.0


def split_groups(centers: np.ndarray, radii: np.ndarray, scores: np.ndarray, *, factor: float) -> np.ndarray:
    """For each detection the index of the detection it is a piece of (itself if none).

    Detections whose 3D centers are closer than ``factor`` times the larger of their radii
    are one apple; each group is represented by its highest-scoring member. NaN centers
    or radii never merge.
    """
    n = len(centers)
    parent = np.arange(n)
    if n < 2 or factor <= 0:
        return parent
    dist = np.linalg.norm(centers[:, None, :] - centers[None, :, :], axis=2)
    reach = factor * np.maximum(radii[:, None], radii[None, :])
    close = np.nan_to_num(dist, nan=np.inf) < np.nan_to_num(reach, nan=-np.inf)
    np.fill_diagonal(close, False)
    for i in np.argsort(-scores, kind="stable"):  # over detections (a few dozen at most), best first
        if parent[i] != i:
            continue
        members = np.flatnonzero(close[i] & (parent == np.arange(n)))
        parent[members] = i
    return parent


class AppleTracker:
    """Assign stable integer IDs (from 1) to the apples of successive frames.

    ``update(stamp_ns, centers, masks, radii, scores=..., evidence=...)`` returns one ID
    per detection, in order (pieces of one apple share an ID; :attr:`last_merged` says
    which). ``unique_count`` is the number of confirmed tracks: apples counted on
    evidence (module docstring).
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next_id = 1
        self._confirmed_ids: set[int] = set()
        self.frames = 0
        self._scene_velocity: np.ndarray | None = None
        #: Of the last update: detection index -> index of the detection it was merged into.
        self.last_merged: dict[int, int] = {}

    @property
    def unique_count(self) -> int:
        """Apples counted so far (confirmed tracks, open or closed)."""
        return len(self._confirmed_ids)

    @property
    def confirmed_ids(self) -> set[int]:
        return set(self._confirmed_ids)

    def is_confirmed(self, track_id: int) -> bool:
        """Whether the track with this ID counts as an apple (so far)."""
        return track_id in self._confirmed_ids

    def update(self, stamp_ns: int, centers: np.ndarray, masks: np.ndarray | Sequence[np.ndarray],
               radii: Sequence[float] | None = None, *, scores: Sequence[float] | None = None,
               evidence: Sequence[float] | None = None, low: Sequence[bool] | np.ndarray | None = None) -> list[int]:
        """Match this frame's detections to the tracks; returns their IDs in detection order.

        ``centers`` (N, 3) metres in the camera frame (NaN rows allowed: then only the
        masks decide); ``masks`` (N, H, W) bool visible masks; ``radii`` (N,) m (needed to
        merge split detections); ``scores`` (N,) detection scores (default 1);
        ``evidence`` (N,) how much each detection's geometry says it is an apple, -1 (it is
        not) to 1 (it is), 0 where it cannot tell (default all 1: evidence then grows by
        the scores alone); ``low`` (N,) the detections that only extend tracks (module
        docstring; default none): a low one that matches no track gets ID 0.
        """
        cfg = self.config
        centers = np.asarray(centers, dtype=float).reshape(-1, 3)
        n = len(centers)
        masks = np.asarray(masks, dtype=bool)
        if masks.shape[0] != n:
            raise InputError(f"tracker: {n} centers but {masks.shape[0]} masks")
        r = np.full(n, np.nan) if radii is None else np.asarray(radii, dtype=float).reshape(-1)
        s = np.ones(n) if scores is None else np.asarray(scores, dtype=float).reshape(-1)
        ok = np.ones(n) if evidence is None else np.clip(np.asarray(evidence, dtype=float).reshape(-1), -1.0, 1.0)
        weak = np.zeros(n, dtype=bool) if low is None else np.asarray(low, dtype=bool).reshape(-1)
        if len(r) != n or len(s) != n or len(ok) != n or len(weak) != n:
            raise InputError(f"tracker: {n} detections but {len(r)} radii, {len(s)} scores, {len(ok)} evidence "
                             f"factors, {len(weak)} low flags")
        self.frames += 1
        parent = split_groups(centers, r, s, factor=cfg.merge_radius_factor)
        self.last_merged = {int(j): int(parent[j]) for j in range(n) if parent[j] != j}
        heads = np.flatnonzero(parent == np.arange(n))
        # Each group is tracked as one detection: its best member's center and their joined mask.
        group_masks = masks[heads].copy() if n else masks
        for j, p in self.last_merged.items():
            group_masks[int(np.searchsorted(heads, p))] |= masks[j]
        # A group is low when its best member is: a low piece of a strong detection follows it.
        head_ids = self._assign(stamp_ns, centers[heads], group_masks, r[heads], s[heads], ok[heads], weak[heads])
        ids = [0] * n
        for k, h in enumerate(heads):
            ids[int(h)] = head_ids[k]
        for j, p in self.last_merged.items():
            ids[j] = ids[p]
        return ids

    def _assign(self, stamp_ns: int, centers: np.ndarray, masks: np.ndarray, radii: np.ndarray,
                scores: np.ndarray, evidence: np.ndarray, low: np.ndarray) -> list[int]:
        n = len(centers)
        boxes = [_box(m) for m in masks]
        areas = [int(np.count_nonzero(m)) for m in masks]
        ids = [0] * n
        m = len(self.tracks)
        matched_tracks: set[int] = set()
        if n and m:
            allowed, near, cost, pred = self._costs(stamp_ns, centers, masks, boxes, areas)
            # First round: the detections that count by themselves; second: the low ones, to the tracks left.
            for round_cols in (np.flatnonzero(~low), np.flatnonzero(low)):
                free = np.array([i for i in range(m) if i not in matched_tracks], dtype=np.int64)
                if not len(round_cols) or not len(free):
                    continue
                sub = cost[np.ix_(free, round_cols)]
                for a, b in zip(*linear_sum_assignment(sub), strict=True):
                    i, j = int(free[a]), int(round_cols[b])
                    if not allowed[i, j]:
                        continue
                    t = self.tracks[i]
                    # A match made by the mask alone (no center, or one far off the prediction: a depth
                    # glitch) does not move the 3D state: the track coasts along its prediction. Unless the
                    # last frame's match was one too and its detection's center, moved with the scene,
                    # meets this one: two frames agree, so the track's own center was the wrong one (it
                    # began on a detection whose center a neighbour pulled away).
                    center = centers[j] if near[i, j] or self._reanchors(t, centers[j], stamp_ns) else pred[i]
                    t.off_center = np.full(3, np.nan) if near[i, j] else centers[j].copy()
                    self._update_track(t, stamp_ns, center, bool(near[i, j]), masks[j], boxes[j], float(radii[j]))
                    self._add_evidence(t, float(scores[j]), float(evidence[j]))
                    ids[j] = t.track_id
                    matched_tracks.add(i)
        for i, t in enumerate(self.tracks):
            if i not in matched_tracks:
                t.missed += 1
        self._coast_lost(matched_tracks)
        shape = masks.shape[1:] if n else None
        self.tracks = [t for t in self.tracks if t.missed <= self._allowed_missed(t, stamp_ns, shape)]
        for j in range(n):
            if ids[j] or low[j]:
                continue
            t = Track(track_id=self._next_id, center=centers[j].copy(), velocity=np.zeros(3), mask=masks[j].copy(),
                      box=boxes[j], last_stamp_ns=int(stamp_ns))
            if np.isfinite(radii[j]):
                t.radii.append(float(radii[j]))
            self._next_id += 1
            self.tracks.append(t)
            self._add_evidence(t, float(scores[j]), float(evidence[j]))
            ids[j] = t.track_id
        return ids

    def _costs(self, stamp_ns: int, centers: np.ndarray, masks: np.ndarray, boxes: list[Box],
               areas: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tracks, detections): which pairs may match, which are near in 3D, their costs; and the predicted centers."""
        cfg = self.config
        n, m = len(centers), len(self.tracks)
        dt = np.array([(stamp_ns - t.last_stamp_ns) * 1e-9 for t in self.tracks])
        vel = np.stack([t.velocity for t in self.tracks])
        if self._scene_velocity is not None:
            # Apples hang still: every track moves with the camera, whose motion the median
            # over the tracks measures better than a track's own few noisy centers.
            vel = np.broadcast_to(self._scene_velocity, vel.shape)
        pred = np.stack([t.center for t in self.tracks]) + vel * dt[:, None]
        dist = np.linalg.norm(pred[:, None, :] - centers[None, :, :], axis=2)  # (m, n), NaN if unknown
        iou = np.zeros((m, n))
        for i, t in enumerate(self.tracks):
            if t.mask is None:
                continue
            area_t = int(np.count_nonzero(t.mask))
            for j in range(n):
                iou[i, j] = _iou(t.mask, t.box, masks[j], boxes[j], area_t, areas[j])
        gate = cfg.gate_m + cfg.gate_growth_m * np.array([t.missed for t in self.tracks], dtype=float)
        near = np.nan_to_num(dist, nan=np.inf) <= gate[:, None]
        allowed = near | (iou >= cfg.min_iou)
        dist_term = np.where(np.isfinite(dist), np.nan_to_num(dist, nan=0.0) / gate[:, None], 1.0)
        cost = cfg.center_weight * dist_term + cfg.mask_weight * (1.0 - iou)
        cost = np.where(allowed, cost, 1e6)
        return allowed, near, cost, pred

    def _reanchors(self, t: Track, center: np.ndarray, stamp_ns: int) -> bool:
        """Whether a mask-only match at ``center`` agrees with the track's last one (see _assign)."""
        if not (np.all(np.isfinite(t.off_center)) and np.all(np.isfinite(center))):
            return False
        vel = t.velocity if self._scene_velocity is None else self._scene_velocity
        moved = t.off_center + vel * ((stamp_ns - t.last_stamp_ns) * 1e-9)
        return bool(np.linalg.norm(moved - center) <= self.config.gate_m)

    def _allowed_missed(self, t: Track, stamp_ns: int, shape: tuple[int, ...] | None) -> int:
        """How many missed frames this track may have: longer for a confirmed apple still in view."""
        cfg = self.config
        if not t.confirmed or t.mask is None:
            return cfg.max_missed
        if t.missed <= cfg.max_missed:
            return cfg.max_missed_in_view
        h, w = t.mask.shape if shape is None else shape[:2]
        dt = (stamp_ns - t.last_stamp_ns) * 1e-9
        u, v = _box_center(t.box) + t.pixel_velocity * dt
        # In view while the center of its visible box is predicted inside the image: an apple
        # cut by the image border has its box on the border all along, and stays in view.
        in_view = 0.0 <= u <= w and 0.0 <= v <= h
        return cfg.max_missed_in_view if in_view else cfg.max_missed

    def _add_evidence(self, t: Track, score: float, factor: float) -> None:
        cfg = self.config
        t.evidence += factor * score * (1.0 if factor >= 0 else cfg.inconsistent_penalty)
        if not t.confirmed and t.hits >= cfg.min_hits and t.evidence >= cfg.min_evidence:
            t.confirmed = True
            self._confirmed_ids.add(t.track_id)

    def _coast_lost(self, matched: set[int]) -> None:
        """Lost tracks move with the scene: the median velocity of the tracks matched this frame.

        Apples hang still while the camera moves, so they share one apparent motion; a
        lost track's own velocity, estimated from its last few noisy centers, drifts more.
        """
        moving = [t for i, t in enumerate(self.tracks) if i in matched and t.hits >= 3]
        if len(moving) < 2:
            self._scene_velocity = None
            return
        scene_v = np.median(np.stack([t.velocity for t in moving]), axis=0)
        self._scene_velocity = scene_v if self.config.scene_motion else None
        scene_pv = np.median(np.stack([t.pixel_velocity for t in moving]), axis=0)
        for i, t in enumerate(self.tracks):
            if i not in matched:
                t.velocity, t.pixel_velocity = scene_v.copy(), scene_pv.copy()

    def _update_track(self, t: Track, stamp_ns: int, center: np.ndarray, measured: bool, mask: np.ndarray,
                      box: Box, radius: float) -> None:
        dt = (stamp_ns - t.last_stamp_ns) * 1e-9
        a = self.config.velocity_alpha
        if measured and dt > 0 and np.all(np.isfinite(center)) and np.all(np.isfinite(t.center)):
            t.velocity = (1 - a) * t.velocity + a * (center - t.center) / dt
        if dt > 0 and box[2] > box[0] and t.box[2] > t.box[0]:
            t.pixel_velocity = (1 - a) * t.pixel_velocity + a * (_box_center(box) - _box_center(t.box)) / dt
        if np.all(np.isfinite(center)):
            t.center = center.copy()
        t.mask, t.box = mask.copy(), box
        t.last_stamp_ns = int(stamp_ns)
        t.hits += 1
        t.missed = 0
        if np.isfinite(radius):
            t.radii.append(float(radius))
