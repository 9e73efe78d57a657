"""Mask perturbations: exact masks changed the way a detector's masks differ from the truth.

Dev time only (``applefit bench accuracy --masks perturbed``): each function takes an (H, W)
bool mask and returns a new (H, W) bool mask; an empty mask (given or produced) stays
empty, so an apple the perturbation wipes out is measured as the estimator meets it.

- :func:`dilate` / :func:`erode`: the outline moved out / in by whole pixels (a 3x3
  elliptic kernel, once per pixel), a mask that is too fat / too thin everywhere;
- :func:`jitter`: a random, spatially smooth displacement of the outline along its normal
  (the signed distance to the outline plus smooth noise, thresholded at zero), about
  ``rms_px`` RMS, deterministic for a seed;
- :func:`proto_round_trip`: the mask area-averaged onto a coarse grid and upsampled
  bilinearly back, thresholded at 0.5: what a YOLO-seg mask goes through, whose masks are
  combinations of low-resolution prototypes (:data:`PROTO_STRIDE_PX`);
- :func:`perturb_masks`: one of those by name (:data:`PERTURBATIONS`) on a stack of masks.

The colour image can be degraded too, the way a real camera path does it
(``applefit bench accuracy --colour``, ``scripts/detect_sweeps.py --colour``):

- :func:`jpeg`: a JPEG round trip at a quality (a recorded ``CompressedImage`` topic: its
  publisher's quality setting, e.g. 95 by default for ROS 2's turbojpeg_compressed_image_transport);
- :func:`motion_blur`: a horizontal box blur of a length, the smear of a camera moving along
  the row during the exposure;
- :func:`degrade_colour`: one of those by name (``jpegQ``, ``blurN``).
"""

from __future__ import annotations

import math
import re

import cv2
import numpy as np

from applefit.errors import InputError

#: The perturbations ``applefit bench accuracy --masks perturbed`` runs by default.
PERTURBATIONS: tuple[str, ...] = ("dilate1", "dilate2", "dilate3", "erode1", "erode2", "erode3", "jitter", "proto")

#: Image pixels per prototype cell of a 416 px segmentation model on a 640x480 image (the bundled
#: model's input until 24 Dec 2026; kept so that the perturbation means what it meant): the 640 px
#: side is letterboxed to 416 px, and the prototypes have a quarter of the input's resolution (104).
PROTO_STRIDE_PX = 640.0 / 104.0

_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
_NAME = re.compile(r"^(?:(dilate|erode)(\d+)|(jitter|proto))$")
_COLOUR = re.compile(r"^(jpeg|blur)(\d+)$")


def _check_mask(mask: np.ndarray) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise InputError(f"a mask must be (H, W), got shape {m.shape}")
    return m.astype(bool, copy=False)


def dilate(mask: np.ndarray, px: int) -> np.ndarray:
    """The mask grown by ``px`` whole pixels (3x3 elliptic kernel, ``px`` iterations)."""
    m = _check_mask(mask)
    if px < 0:
        raise InputError(f"dilate by px >= 0, got {px}")
    if px == 0 or not m.any():
        return m.copy()
    return cv2.dilate(m.astype(np.uint8), _KERNEL, iterations=int(px)).astype(bool)


def erode(mask: np.ndarray, px: int) -> np.ndarray:
    """The mask shrunk by ``px`` whole pixels (3x3 elliptic kernel, ``px`` iterations).

    OpenCV's default border counts the outside of the image as mask, so a mask cut by the
    image border is not eroded along the border: that edge is no outline.
    """
    m = _check_mask(mask)
    if px < 0:
        raise InputError(f"erode by px >= 0, got {px}")
    if px == 0 or not m.any():
        return m.copy()
    return cv2.erode(m.astype(np.uint8), _KERNEL, iterations=int(px)).astype(bool)


def _smooth_noise(shape: tuple[int, int], corr_px: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian-filtered white noise of unit variance (before the image edges' reflection)."""
    ksize = 2 * math.ceil(3.0 * corr_px) + 1
    k = cv2.getGaussianKernel(ksize, corr_px)
    white = rng.standard_normal(shape).astype(np.float32)
    field = cv2.sepFilter2D(white, cv2.CV_32F, k, k, borderType=cv2.BORDER_REFLECT)
    # Filtered unit white noise has variance sum(kernel^2): divide that out, so the RMS is the
    # one requested whatever the crop size (an empirical std would vary with the crop).
    return field / float(np.sum(k * k))


def jitter(mask: np.ndarray, *, rms_px: float = 1.0, corr_px: float = 6.0,
           seed: int | tuple[int, ...] | np.random.Generator = 0) -> np.ndarray:
    """The outline displaced along its normal by smooth Gaussian noise of ``rms_px`` RMS.

    Signed distance s to the outline (positive inside; the outline between the outermost
    inside pixel and the first outside one), plus a noise field filtered with a Gaussian of
    ``corr_px`` pixels; the new mask is s + noise > 0. ``corr_px`` sets how fast the error
    changes along the outline (about a prototype cell by default). Deterministic for a seed.
    """
    m = _check_mask(mask)
    if rms_px < 0 or corr_px <= 0:
        raise InputError(f"jitter needs rms_px >= 0 and corr_px > 0, got {rms_px}, {corr_px}")
    if not m.any() or rms_px == 0:
        return m.copy()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    # Work on the mask's box, padded by more than any displacement the noise reaches (6 sigma).
    pad = math.ceil(6.0 * rms_px) + 2
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, m.shape[0])
    c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, m.shape[1])
    crop = m[r0:r1, c0:c1].astype(np.uint8)
    # Distances from pixel centres: inside to the nearest outside pixel, outside to the nearest
    # inside one; minus half a pixel puts the outline on the pixel edge between them. The image
    # edge is no outline (distanceTransform finds zeros inside the image only).
    d_in = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    signed = np.where(crop > 0, d_in - 0.5, 0.5 - d_out)
    noise = float(rms_px) * _smooth_noise(crop.shape, float(corr_px), rng)
    out = np.zeros_like(m)
    out[r0:r1, c0:c1] = signed + noise > 0
    return out


def proto_round_trip(mask: np.ndarray, *, stride_px: float = PROTO_STRIDE_PX) -> np.ndarray:
    """The mask area-averaged onto cells of ``stride_px`` pixels, upsampled bilinearly, thresholded at 0.5.

    The grid starts at the image's top-left corner, as the prototypes of a letterboxed
    640x480 image do (the letterbox pads whole prototype rows above and below).
    """
    m = _check_mask(mask)
    if stride_px < 1:
        raise InputError(f"proto stride must be >= 1 pixel, got {stride_px}")
    if not m.any():
        return m.copy()
    h, w = m.shape
    gh, gw = max(1, round(h / stride_px)), max(1, round(w / stride_px))
    # INTER_AREA averages over the (fractional) cells; INTER_LINEAR samples at pixel centres
    # (half-pixel offsets), as the bilinear upsampling of YOLO's prototypes does.
    coarse = cv2.resize(m.astype(np.float32), (gw, gh), interpolation=cv2.INTER_AREA)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR) > 0.5


def check_perturbation(name: str) -> str:
    """``name`` if it is a perturbation ``perturb_masks`` knows (dilateN, erodeN, jitter, proto), else InputError."""
    if _NAME.match(name) is None:
        raise InputError(f"unknown mask perturbation {name!r}: use dilateN, erodeN (N whole pixels), jitter or proto")
    return name


def perturb_masks(masks: np.ndarray, name: str, *, seed: int = 0) -> np.ndarray:
    """Apply the perturbation ``name`` to each mask of an (N, H, W) stack; mask i's jitter is seeded by (seed, i)."""
    match = _NAME.match(check_perturbation(name))
    assert match is not None  # checked above
    stack = np.asarray(masks, dtype=bool)
    if stack.ndim != 3:
        raise InputError(f"masks must be (N, H, W), got shape {stack.shape}")
    op, n, other = match.groups()
    out = np.empty_like(stack)
    for i, m in enumerate(stack):
        if op == "dilate":
            out[i] = dilate(m, int(n))
        elif op == "erode":
            out[i] = erode(m, int(n))
        elif other == "jitter":
            out[i] = jitter(m, seed=(int(seed), i))
        else:
            out[i] = proto_round_trip(m)
    return out


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    image = np.asarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"rgb must be (H, W, 3) uint8, got {image.dtype} {image.shape}")
    return image


def jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 after a JPEG encode and decode at ``quality`` (1-100, OpenCV's encoder)."""
    image = _check_rgb(rgb)
    if not 1 <= quality <= 100:
        raise InputError(f"JPEG quality must be 1-100, got {quality}")
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError("OpenCV could not encode the image as JPEG")
    decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if decoded is None:
        raise InputError("OpenCV could not decode its own JPEG")
    return np.ascontiguousarray(decoded[..., ::-1])


def motion_blur(rgb: np.ndarray, length_px: int) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 averaged over ``length_px`` pixels along each row (image edges reflected)."""
    image = _check_rgb(rgb)
    if length_px < 1:
        raise InputError(f"motion blur length must be >= 1 px, got {length_px}")
    kernel = np.full((1, int(length_px)), 1.0 / length_px, np.float32)
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)


def check_colour_degradation(name: str) -> str:
    """``name`` if :func:`degrade_colour` knows it (``jpegQ``, ``blurN``), else InputError."""
    if _COLOUR.match(name) is None:
        raise InputError(f"unknown colour degradation {name!r}: use jpegQ (quality 1-100) or blurN (N px)")
    return name


def degrade_colour(rgb: np.ndarray, name: str) -> np.ndarray:
    """``rgb`` degraded by ``name``: ``jpegQ`` (:func:`jpeg` at quality Q) or ``blurN`` (:func:`motion_blur`, N px)."""
    match = _COLOUR.match(check_colour_degradation(name))
    assert match is not None  # checked above
    kind, value = match.group(1), int(match.group(2))
    return jpeg(rgb, value) if kind == "jpeg" else motion_blur(rgb, value)
