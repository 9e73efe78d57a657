"""Apple ID tracking across frames (3D center gating + mask overlap, Hungarian assignment)."""

from applefit.track.tracker import AppleTracker, Track, TrackerConfig, split_groups

__all__ = ["AppleTracker", "Track", "TrackerConfig", "split_groups"]
