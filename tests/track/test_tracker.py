"""Apple ID tracker: stable IDs across frames, missed frames, new apples, mask-only matching."""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
import pytest

from applefit.errors import ConfigError, InputError
from applefit.track import AppleTracker, TrackerConfig

H, W = 120, 160


def disc(u: float, v: float, r: float) -> np.ndarray:
    vv, uu = np.mgrid[0:H, 0:W]
    inside: np.ndarray = (uu - u) ** 2 + (vv - v) ** 2 <= r * r
    return inside


def scene(t: int, apples: dict[int, tuple[float, float, float]], speed_px: float = 3.0):
    """Apples (truth id -> u, v at t=0, depth) drifting left as the camera moves right."""
    centers, masks, truth = [], [], []
    for gid, (u, v, z) in apples.items():
        uu = u - speed_px * t
        if not -10 < uu < W + 10:
            continue
        # 3D center consistent with the pixel motion (f = 100 px).
        centers.append([(uu - W / 2) * z / 100.0, (v - H / 2) * z / 100.0, z])
        masks.append(disc(uu, v, 9))
        truth.append(gid)
    return np.array(centers).reshape(-1, 3), np.array(masks).reshape(-1, H, W), truth


def run(tracker: AppleTracker, apples, frames: int, *, skip: Collection[tuple[int, int]] = (),
        shuffle_seed: int | None = 0):
    rng = np.random.default_rng(shuffle_seed)
    pairs: dict[int, set[int]] = {}
    for t in range(frames):
        c, m, truth = scene(t, apples)
        keep = [i for i, g in enumerate(truth) if (t, g) not in skip]
        order = rng.permutation(np.array(keep, dtype=int)) if shuffle_seed is not None else np.array(keep, dtype=int)
        c, m, truth = c[order], m[order], [truth[i] for i in order]
        ids = tracker.update(t * 33_000_000, c, m)
        for g, i in zip(truth, ids, strict=True):
            pairs.setdefault(g, set()).add(i)
    return pairs


APPLES = {1: (30.0, 40.0, 0.8), 2: (60.0, 80.0, 0.9), 3: (150.0, 60.0, 0.7), 4: (200.0, 30.0, 1.0),
          5: (120.0, 100.0, 0.85)}


def test_ids_stable_and_unique_while_apples_enter_and_leave():
    tracker = AppleTracker()
    pairs = run(tracker, APPLES, 60)
    # Every truth apple keeps one ID, and no two apples share one.
    assert all(len(ids) == 1 for ids in pairs.values()), pairs
    all_ids = [next(iter(ids)) for ids in pairs.values()]
    assert len(set(all_ids)) == len(all_ids)
    assert tracker.unique_count == len(pairs)


def test_missed_frames_keep_the_id_but_a_long_absence_does_not():
    cfg = TrackerConfig(max_missed=3, max_missed_in_view=3)
    skip = {(t, 2) for t in range(10, 13)}  # 3 missed frames: within max_missed
    pairs = run(AppleTracker(cfg), APPLES, 30, skip=skip)
    assert len(pairs[2]) == 1
    skip = {(t, 2) for t in range(10, 16)}  # 6 missed frames: the track is closed, a new ID follows
    pairs = run(AppleTracker(cfg), APPLES, 30, skip=skip)
    assert len(pairs[2]) == 2


def test_masks_alone_match_when_centers_are_unknown():
    tracker = AppleTracker()
    ids_seen = []
    for t in range(10):
        c, m, _ = scene(t, {1: (80.0, 60.0, 0.8)}, speed_px=2.0)
        ids_seen.append(tracker.update(t * 33_000_000, np.full_like(c, np.nan), m)[0])
    assert len(set(ids_seen)) == 1


def test_far_apart_detections_never_match():
    tracker = AppleTracker()
    a = tracker.update(0, np.array([[0.0, 0.0, 0.8]]), disc(40, 40, 9)[None])
    b = tracker.update(33_000_000, np.array([[0.3, 0.0, 0.8]]), disc(120, 40, 9)[None])
    assert a != b
    assert tracker.unique_count == 0  # neither seen in min_hits frames


def test_min_hits_counts_only_confirmed_apples():
    tracker = AppleTracker(TrackerConfig(min_hits=3))
    for t in range(2):
        tracker.update(t * 33_000_000, np.array([[0.0, 0.0, 0.8]]), disc(40, 40, 9)[None])
    assert tracker.unique_count == 0
    tracker.update(66_000_000, np.array([[0.0, 0.0, 0.8]]), disc(40, 40, 9)[None])
    assert tracker.unique_count == 1


def test_an_apple_hidden_longer_than_max_missed_while_in_view_keeps_its_id():
    # Apple 5 (in the middle of the view all along) is hidden behind a leaf for 12 frames.
    cfg = TrackerConfig(max_missed=3, max_missed_in_view=15)
    skip = {(t, 5) for t in range(10, 22)}
    tracker = AppleTracker(cfg)
    pairs = run(tracker, APPLES, 30, skip=skip)
    assert len(pairs[5]) == 1, pairs
    assert tracker.unique_count == len(pairs)
    # The same gap beyond max_missed_in_view, or near the border (apple 1 leaves the view while
    # hidden): a new ID.
    pairs = run(AppleTracker(TrackerConfig(max_missed=3, max_missed_in_view=8)), APPLES, 30, skip=skip)
    assert len(pairs[5]) == 2
    skip_border = {(t, 1) for t in range(4, 12)}  # apple 1 drifts out of the left edge meanwhile
    pairs = run(AppleTracker(cfg), APPLES, 30, skip=skip_border)
    assert len(pairs[1]) == 2, pairs


def _border_apple_ids(cfg: TrackerConfig, hidden: range) -> set[int]:
    """An apple on the top edge (its center 1 px inside), drifting left and slightly up, hidden in ``hidden``."""
    tracker, ids = AppleTracker(cfg), set()
    for t in range(30):
        u, v = 100.0 - 3.0 * t, 1.0 - 0.05 * t
        if t in hidden:
            tracker.update(t * 33_000_000, np.zeros((0, 3)), np.zeros((0, H, W), bool))
            continue
        center = np.array([[(u - W / 2) * 0.009, (v - H / 2) * 0.009, 0.9]])
        ids.add(tracker.update(t * 33_000_000, center, disc(u, v, 9)[None])[0])
    return ids


def test_an_apple_cut_by_the_image_border_stays_in_view_while_hidden():
    # Only the lower half of the apple is in the image, so its visible box lies on the border
    # in every frame. Hidden for 12 frames while the camera moves, it keeps its ID.
    assert len(_border_apple_ids(TrackerConfig(max_missed=3, max_missed_in_view=15), range(8, 20))) == 1
    # A gap longer than max_missed_in_view still ends the track.
    assert len(_border_apple_ids(TrackerConfig(max_missed=3, max_missed_in_view=8), range(8, 20))) == 2


def test_a_tentative_track_closes_after_max_missed_even_in_view():
    # Seen twice (not counted), then gone for 6 frames in the middle of the image: its ID is not kept.
    cfg = TrackerConfig(max_missed=3, max_missed_in_view=15)
    tracker = AppleTracker(cfg)
    ids = [tracker.update(t * 33_000_000, np.array([[0.0, 0.0, 0.8]]), disc(80, 60, 9)[None])[0] for t in range(2)]
    for t in range(2, 8):
        tracker.update(t * 33_000_000, np.zeros((0, 3)), np.zeros((0, H, W), bool))
    ids.append(tracker.update(8 * 33_000_000, np.array([[0.0, 0.0, 0.8]]), disc(80, 60, 9)[None])[0])
    assert ids[0] == ids[1] != ids[2]


def test_a_static_detection_with_inconsistent_geometry_is_never_counted():
    """A bright leaf: detected in every frame at one place (scores up to 0.8) but its sphere fit
    never agrees with its outline; a real apple beside it, with lower scores, is counted."""
    tracker = AppleTracker()
    rng = np.random.default_rng(3)
    leaf, apple = disc(40, 60, 10), disc(110, 60, 9)
    for t in range(25):
        ids = tracker.update(t * 66_000_000, np.array([[-0.3, 0.0, 0.9], [0.2, 0.0, 0.8]]),
                             np.stack([leaf, apple]), radii=[0.05, 0.035],
                             scores=[rng.uniform(0.4, 0.8), rng.uniform(0.35, 0.6)], evidence=[-1.0, 1.0])
    assert tracker.confirmed_ids == {ids[1]}
    assert not tracker.is_confirmed(ids[0])
    # The same leaf judged only by min_hits (every detection consistent) would be counted.
    plain = AppleTracker()
    for t in range(25):
        plain.update(t * 66_000_000, np.array([[-0.3, 0.0, 0.9]]), leaf[None], scores=[0.6])
    assert plain.unique_count == 1


def test_a_few_consistent_frames_among_many_inconsistent_ones_do_not_count():
    tracker = AppleTracker(TrackerConfig(min_evidence=1.5, inconsistent_penalty=0.5))
    for t in range(20):
        tracker.update(t * 66_000_000, np.array([[0.0, 0.0, 0.9]]), disc(80, 60, 10)[None],
                       scores=[0.5], evidence=[1.0 if t % 4 == 0 else -1.0])  # 1 in 4 frames looks like an apple
    assert tracker.unique_count == 0


def test_two_split_masks_of_one_apple_get_one_id():
    """A branch crosses an apple: its visible part is two masks whose 3D centers (from each piece's
    sphere fit) lie within the apple's radius. Both pieces get the apple's one ID, in every frame."""
    tracker = AppleTracker()
    _vv, uu = np.mgrid[0:H, 0:W]
    seen: set[int] = set()
    for t in range(12):
        u = 100 - 2 * t
        whole = disc(u, 60, 14)
        left, right = whole & (uu < u - 2), whole & (uu > u + 2)
        center = np.array([(u - W / 2) * 0.8 / 100, 0.0, 0.8])
        centers = np.stack([center + [-0.008, 0.0, 0.002], center + [0.009, 0.0, -0.001]])
        pieces = np.stack([left, right]) if t >= 3 else whole[None]
        c = centers if t >= 3 else center[None]
        ids = tracker.update(t * 66_000_000, c, pieces, radii=[0.04] * len(c), scores=[0.7, 0.6][:len(c)])
        seen.update(ids)
        if t >= 3:
            assert tracker.last_merged == {1: 0}
    assert len(seen) == 1
    assert tracker.unique_count == 1
    # Two touching apples (centers a diameter apart) stay two.
    tracker = AppleTracker()
    ids = tracker.update(0, np.array([[0.0, 0.0, 0.8], [0.075, 0.0, 0.8]]),
                         np.stack([disc(60, 60, 9), disc(79, 60, 9)]), radii=[0.038, 0.037])
    assert ids[0] != ids[1]
    assert tracker.last_merged == {}


def test_a_depth_glitch_matched_by_the_mask_does_not_derail_the_track():
    # One frame's center is 15 cm off (depth glitch); the mask still overlaps, the track coasts.
    tracker = AppleTracker()
    seen = set()
    for t in range(20):
        u = 120 - 3 * t
        c = np.array([[(u - W / 2) * 0.8 / 100, 0.0, 0.8]])
        if t == 8:
            c = c + [0.0, -0.05, -0.15]
        seen.update(tracker.update(t * 33_000_000, c, disc(u, 60, 12)[None], radii=[0.04]))
    assert len(seen) == 1


def test_a_track_born_on_a_wrong_center_takes_the_apples_after_two_agreeing_mask_matches():
    """An apple comes into view (frame 4) while two others give the scene's motion. Its first detection's
    center is 8 cm off (a neighbour pulled it); from then on its centers are right, so only its mask
    matches the track. Two such frames agree: the track takes the apple's center, and a leaf that turns up
    later where the wrong center would be does not take the apple's ID."""
    tracker = AppleTracker()
    offset = np.array([0.0, -0.05, 0.06])  # 7.8 cm: outside the 6 cm gate
    apple_ids, leaf_ids = set(), set()
    for t in range(20):
        others = [_apple_at(t, u0=150.0, v=20.0), _apple_at(t, u0=100.0, v=100.0, z=0.9)]
        centers, masks = [o[0][0] for o in others], [o[1][0] for o in others]
        if t >= 4:
            c, m = _apple_at(t, u0=140.0)
            centers.append(c[0] + offset if t == 4 else c[0])
            masks.append(m[0])
        if t >= 8:
            centers.append(c[0] + offset)
            masks.append(disc(140 - 3 * t, 33, 8))  # above the apple, not overlapping it
        ids = tracker.update(t * 33_000_000, np.array(centers), np.array(masks), radii=[0.04] * len(centers))
        if t >= 4:
            apple_ids.add(ids[2])
        if t >= 8:
            leaf_ids.add(ids[3])
    assert len(apple_ids) == 1
    assert not apple_ids & leaf_ids


def _apple_at(t: int, u0: float = 120.0, v: float = 60.0, z: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    u = u0 - 3 * t
    return np.array([[(u - W / 2) * z / 100, (v - H / 2) * z / 100, z]]), disc(u, v, 9)[None]


def test_a_low_scoring_detection_extends_a_track_but_starts_none():
    tracker = AppleTracker(TrackerConfig(max_missed=1))
    ids = []
    for t in range(12):
        c, m = _apple_at(t)
        # Frames 3-9 score under the detector's threshold: the apple half hidden, in shade.
        ids += tracker.update(t * 33_000_000, c, m, radii=[0.04], scores=[0.6 if t < 3 or t > 9 else 0.15],
                              low=[3 <= t <= 9])
    assert ids == [1] * 12  # without the second round max_missed=1 would have closed it at frame 5
    assert tracker.tracks[0].hits == 12
    # A low-scoring detection with no track (a leaf) gets no ID and leaves no track behind.
    c, m = _apple_at(0, u0=40.0, v=30.0)
    assert tracker.update(12 * 33_000_000, c, m, radii=[0.04], scores=[0.2], low=[True]) == [0]
    assert len(tracker.tracks) == 1


def test_the_second_round_only_takes_the_tracks_the_first_left():
    def frame3(tracker: AppleTracker, low: list[bool] | None) -> list[int]:
        for t in range(3):
            c, m = _apple_at(t)
            tracker.update(t * 33_000_000, c, m, radii=[0.04], scores=[0.9])
        c, m = _apple_at(3)
        # A weak detection 5 cm beside the apple (within the gate, too far to be a piece of it), listed
        # first, and the apple's strong one.
        side, side_mask = c + [0.05, 0.0, 0.0], np.roll(m, 6, axis=2)
        return tracker.update(3 * 33_000_000, np.vstack([side, c]), np.vstack([side_mask, m]), radii=[0.04, 0.04],
                              scores=[0.15, 0.9], low=low)

    # The strong one takes the track; the weak one finds no track left and gets no ID.
    assert frame3(AppleTracker(), [True, False]) == [0, 1]
    # Counted like any detection, the weak one starts a track of its own.
    assert frame3(AppleTracker(), None) == [2, 1]


def test_bad_inputs_and_config():
    with pytest.raises(InputError):
        AppleTracker().update(0, np.zeros((2, 3)), np.zeros((1, H, W), bool))
    with pytest.raises(ConfigError):
        TrackerConfig(gate_m=0)
    with pytest.raises(ConfigError):
        TrackerConfig(min_hits=0)
    with pytest.raises(ConfigError):
        TrackerConfig(max_missed=10, max_missed_in_view=5)
    with pytest.raises(ConfigError):
        TrackerConfig(min_evidence=-1.0)
    with pytest.raises(InputError):
        AppleTracker().update(0, np.zeros((1, 3)), np.zeros((1, H, W), bool), scores=[0.5, 0.5])
    with pytest.raises(InputError):
        AppleTracker().update(0, np.zeros((1, 3)), np.zeros((1, H, W), bool), low=[True, False])
    with pytest.raises(ConfigError):
        TrackerConfig(low_conf=1.5)

