"""D435-like depth sensor artefacts applied to an exact depth image.

Model (defaults in :class:`DepthSensorModel`):

- axial noise sigma_z = z^2 sigma_d / (f B) from
  :class:`applefit.geometry.noise.DepthNoiseModel` (about 0.9 / 3.8 / 15 mm at
  0.5 / 1 / 2 m), multiplied by a *spatially correlated* unit-variance field:
  white noise Gaussian-filtered with ``corr_sigma_px`` and rescaled by the exact
  factor that restores unit variance (stereo matching works on windows, so
  neighbouring pixels share errors);
- flying pixels: at depth discontinuities some pixels take a depth between the
  foreground and the background (the matching window straddles both);
- stereo occlusion shadows: background pixels that the second imager cannot see
  (left of nearer objects; width f B (1/z_near - 1/z_far) px) are invalid (0);
- invalid pixels at grazing surfaces and at depth edges, random holes (blobs),
  and no depth outside the working range (sky, < 0.17 m or > 10 m);
- quantisation to uint16 millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from applefit.geometry.noise import D435_DEPTH_NOISE, DepthNoiseModel


@dataclass(frozen=True, slots=True)
class DepthSensorModel:
    noise: DepthNoiseModel = field(default_factory=lambda: D435_DEPTH_NOISE)
    corr_sigma_px: float = 2.0  # correlation length of the noise field (Gaussian sigma, pixels)
    min_m: float = 0.17
    max_m: float = 10.0
    baseline_m: float = 0.050  # stereo baseline for occlusion shadows
    flying_edge_m: float = 0.03  # depth jump (3x3 window) that counts as a discontinuity
    flying_prob: float = 0.5  # share of edge pixels that become flying pixels
    edge_invalid_prob: float = 0.15  # share of edge pixels that become invalid
    grazing_cos: float = 0.2  # surfaces seen more obliquely than this (|cos|) ...
    grazing_invalid_prob: float = 0.5  # ... are invalid with this probability
    hole_fraction: tuple[float, float] = (0.0, 0.03)  # range of the random hole area share
    shadows: bool = True


def correlated_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Unit-variance Gaussian noise field with Gaussian correlation of ``sigma_px`` pixels (float32)."""
    white = rng.standard_normal(shape, dtype=np.float32)
    if sigma_px <= 0:
        return white
    ksize = int(2 * np.ceil(3 * sigma_px) + 1)
    g = cv2.getGaussianKernel(ksize, sigma_px).ravel()
    # Filtered white noise has variance sum(kernel^2) = (sum g^2)^2 for a separable kernel.
    gain = 1.0 / float(np.sum(g * g))
    smooth = cv2.sepFilter2D(white, -1, g, g, borderType=cv2.BORDER_REFLECT)
    return smooth * np.float32(gain)


def apply_sensor(depth_m: np.ndarray, normal: np.ndarray, fx: float, rng: np.random.Generator,
                 model: DepthSensorModel = DepthSensorModel()) -> np.ndarray:
    """Turn exact depth (H, W) metres (inf = nothing) into a D435-like uint16 mm image."""
    h, w = depth_m.shape
    z = depth_m
    finite = np.isfinite(z)
    zf = np.where(finite, z, model.max_m * 2).astype(np.float32)
    field_ = correlated_noise(rng, (h, w), model.corr_sigma_px)
    # sigma_z = z^2 sigma_d / (f B), as DepthNoiseModel.sigma_z_m, in float32.
    gain = np.float32(model.noise.sigma_z_m(1.0))
    field_ *= zf
    field_ *= zf
    field_ *= gain
    out = zf + field_

    # Discontinuities in a 3x3 window.
    kernel = np.ones((3, 3), np.uint8)
    zmax = cv2.dilate(zf, kernel)
    zmin = cv2.erode(zf, kernel)
    edge = (zmax - zmin) > model.flying_edge_m
    u = rng.random((h, w), dtype=np.float32)
    fly = edge & (u < model.flying_prob) & (zmax < model.max_m)
    mix = rng.random((h, w), dtype=np.float32)
    out = np.where(fly, zmin + mix * (zmax - zmin), out)
    invalid = ~finite | (edge & (u > 1.0 - model.edge_invalid_prob))

    # Grazing angles: the projector pattern smears and matching fails.
    cos = np.abs(normal[..., 2] * 1.0)
    invalid |= (cos < model.grazing_cos) & (rng.random((h, w), dtype=np.float32) < model.grazing_invalid_prob) & finite

    # Stereo occlusion shadows: pixel x is hidden from the second imager if some pixel x' > x
    # has disparity d(x') - d(x) >= x' - x  <=>  g(x') >= g(x) with g = d - x.
    if model.shadows:
        disp = np.where(finite, fx * model.baseline_m / np.maximum(zf, 1e-3), 0.0).astype(np.float32)
        g = disp - np.arange(w, dtype=np.float32)[None, :]
        suffix = np.maximum.accumulate(g[:, ::-1], axis=1)[:, ::-1]
        right_max = np.concatenate([suffix[:, 1:], np.full((h, 1), -np.inf, np.float32)], axis=1)
        invalid |= right_max > g + 1.0

    # Random holes: blobs of a low-frequency field above a threshold giving the wanted area share.
    lo, hi = model.hole_fraction
    frac = rng.uniform(lo, hi)
    if frac > 0:
        blob = correlated_noise(rng, (max(h // 8, 2), max(w // 8, 2)), 1.5)
        blob = cv2.resize(blob, (w, h), interpolation=cv2.INTER_LINEAR)
        thr = np.quantile(blob[::4, ::4], 1.0 - frac)
        invalid |= blob > thr

    out = np.where(invalid | (out < model.min_m) | (out > model.max_m), 0.0, out)
    return np.clip(np.round(out * 1000.0), 0, 65535).astype(np.uint16)
