"""Mask -> 3D points: depth conversion, vectorised back-projection, depth outlier rejection, PLY export."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from applefit.camera import CameraIntrinsics


def depth_to_metres(depth: np.ndarray, depth_scale: float = 0.001) -> np.ndarray:
    """Depth image -> float64 metres with NaN for invalid pixels (0, NaN, inf, negative).

    Integer images are in units of ``depth_scale`` metres (RealSense 16UC1: millimetres);
    float images are metres already.
    """
    if np.issubdtype(depth.dtype, np.integer):
        z = depth.astype(np.float64) * float(depth_scale)
    else:
        z = depth.astype(np.float64, copy=True)
    z[~(np.isfinite(z) & (z > 0))] = np.nan
    return z


def erode(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Binary erosion by ``pixels`` (a (2p+1)^2 square), used to drop flying pixels at the mask edge."""
    if pixels <= 0:
        return mask
    kernel = np.ones((2 * pixels + 1, 2 * pixels + 1), np.uint8)
    return cv2.erode(mask.astype(np.uint8), kernel, borderValue=0).astype(bool)


def mask_pixels(mask: np.ndarray, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, z) of the mask's pixels with valid depth (1-D arrays)."""
    v, u = np.nonzero(mask)
    z = depth_m[v, u]
    ok = np.isfinite(z)
    return u[ok].astype(np.float64), v[ok].astype(np.float64), z[ok]


def backproject(u: np.ndarray, v: np.ndarray, z: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Pixels with depth Z along the optical axis -> (N, 3) camera-frame points, metres."""
    k = intrinsics
    return np.column_stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z])


def depth_gate(z: np.ndarray, *, half_width_m: float) -> np.ndarray:
    """Keep depths within ``half_width_m`` of the median (background through gaps, far flying pixels)."""
    if z.size == 0:
        return np.zeros(0, dtype=bool)
    keep: np.ndarray = np.abs(z - np.median(z)) <= half_width_m
    return keep


def statistical_outliers(points: np.ndarray, *, neighbors: int = 16, std_ratio: float = 2.5) -> np.ndarray:
    """Open3D statistical outlier removal: True for the points it keeps."""
    import open3d as o3d

    keep = np.zeros(len(points), dtype=bool)
    if len(points) <= neighbors:
        keep[:] = True
        return keep
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=int(neighbors), std_ratio=float(std_ratio))
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def save_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write a point cloud (N, 3) metres, optional colors (N, 3) in [0, 1] or uint8, to PLY for inspection."""
    import open3d as o3d

    path = Path(path)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if colors is not None:
        c = np.asarray(colors)
        c = c / 255.0 if c.dtype == np.uint8 else c
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(c, dtype=np.float64))
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(path, pcd):
        from applefit.errors import AppleFitError

        raise AppleFitError(f"could not write PLY file {path}")
    return path


def sphere_points(center: np.ndarray, radius_m: float, *, n: int = 2000) -> np.ndarray:
    """Evenly spread points on a sphere (Fibonacci lattice), e.g. to save a fit beside its cloud."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    d = np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])
    points: np.ndarray = np.asarray(center, float) + radius_m * d
    return points
