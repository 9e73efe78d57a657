"""estimate_apples: from depth, intrinsics and masks to one result per apple."""
# placeholder: implemented by the geometry work (issue 2)
from __future__ import annotations

from typing import Any

from applefit.camera import CameraIntrinsics
from applefit.result import AppleEstimate


def estimate_apples(depth: Any, intrinsics: CameraIntrinsics, masks: Any, keypoints: Any = None,
                    depth_scale: float = 0.001, **options: Any) -> list[AppleEstimate]:
    raise NotImplementedError
