"""From raw codes to the output image, as a camera's processing does it (DESIGN section 11.5).

- ``grey``: the ADC's codes (with their pedestal), or, with a gamma, the
  black-subtracted signal raised to 1 / gamma.
- ``raw``: the CFA mosaic as read (linear, with the pedestal), one channel.
- ``rgb``: black subtraction, white balance on the mosaic (per CFA site, as an
  ISP does before demosaicing), OpenCV's demosaicing (bilinear, VNG or
  edge-aware) of the linear mosaic, gamma, quantisation; BGR channel order
  (OpenCV's, as :func:`vlp_sim.io.read_image` returns photos).

JPEG output encodes that image at ``jpeg_quality`` and decodes it again: the
frame's array is what the file holds, compression artefacts included.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import VlpSimError
from .sensor import SensorParams


def _bayer_code(p: SensorParams) -> int:
    suffix = {"bilinear": "", "vng": "_VNG", "ea": "_EA"}[p.demosaic]
    return getattr(cv2, f"COLOR_Bayer{p.cfa}2BGR{suffix}")


def site_map(p: SensorParams, shape: tuple, values) -> np.ndarray:
    """A (H, W) float32 map holding ``values[channel]`` at each CFA site (R, G, B order)."""
    tile = p.cfa_tile()
    v = np.asarray(values, np.float32)
    t = v[tile]
    H, W = shape
    return np.tile(t, ((H + 1) // 2, (W + 1) // 2))[:H, :W]


def white_balance_gains(p: SensorParams, linear: np.ndarray) -> np.ndarray:
    """R, G, B gains: the fixed ones, or grey-world (each channel's mean brought to green's)."""
    if not p.auto_white_balance:
        return np.asarray(p.white_balance_rgb, float)
    tile = p.cfa_tile()
    sub = linear[: linear.shape[0] // 2 * 2, : linear.shape[1] // 2 * 2]
    means = np.zeros(3)
    counts = np.zeros(3)
    for dy in (0, 1):
        for dx in (0, 1):
            c = tile[dy, dx]
            means[c] += float(sub[dy::2, dx::2].mean())
            counts[c] += 1
    means /= counts
    if means.min() <= 0:
        return np.ones(3)
    return means[1] / means


def process(p: SensorParams, raw: np.ndarray) -> tuple[np.ndarray, dict]:
    """The output image of raw codes, and what was applied (for the labels).

    Returns
    -------
    image : (H, W) or (H, W, 3) uint8 / uint16 array
        Codes 0 .. ``p.out_max``.
    info : dict
        ``white_balance_rgb`` used (rgb output).
    """
    info: dict = {}
    linear_out = p.gamma == 1.0 and p.tone_curve == "gamma"
    if p.output == "raw" or (p.output == "grey" and linear_out):
        return raw, info
    full = float(p.max_code - p.black_level)
    x = raw.astype(np.float32)
    x -= np.float32(p.black_level)
    x *= np.float32(1.0 / full)
    if p.output == "grey":
        np.clip(x, 0.0, 1.0, out=x)
        tone(p, x)
        x *= np.float32(p.max_code)
        np.rint(x, out=x)
        return x.astype(raw.dtype), info
    gains = white_balance_gains(p, x)
    info["white_balance_rgb"] = [float(g) for g in gains]
    if not np.allclose(gains, 1.0):
        x *= site_map(p, x.shape, gains)
    np.clip(x, 0.0, 1.0, out=x)
    if p.demosaic == "vng":
        # OpenCV's VNG takes 8-bit mosaics only.
        mos = cv2.convertScaleAbs(x, alpha=255.0)
        rgb = cv2.cvtColor(mos, _bayer_code(p)).astype(np.float32) * np.float32(1.0 / 255.0)
    else:
        mos = (x * np.float32(65535.0) + np.float32(0.5)).astype(np.uint16)
        rgb = cv2.cvtColor(mos, _bayer_code(p)).astype(np.float32)
        rgb *= np.float32(1.0 / 65535.0)
    tone(p, rgb)
    if p.out_max == 255:
        return cv2.convertScaleAbs(rgb, alpha=255.0), info
    rgb *= np.float32(p.out_max)
    np.rint(rgb, out=rgb)
    return rgb.astype(np.uint16), info


def tone(p: SensorParams, x: np.ndarray) -> np.ndarray:
    """Apply the tone curve in place to a linear signal in [0, 1]."""
    if p.tone_curve == "srgb":
        low = x <= 0.0031308
        lo_vals = x[low] * np.float32(12.92)
        np.power(x, np.float32(1.0 / 2.4), out=x)
        x *= np.float32(1.055)
        x -= np.float32(0.055)
        x[low] = lo_vals
    elif p.gamma != 1.0:
        np.power(x, np.float32(1.0 / p.gamma), out=x)
    return x


def file_image(p: SensorParams, image: np.ndarray) -> np.ndarray:
    """The array the image file stores: 16-bit PNGs hold MSB-aligned codes."""
    if p.png_bits == 8:
        return image.astype(np.uint8, copy=False)
    bits = p.adc_bits
    return (image.astype(np.uint16) << np.uint16(16 - bits)).astype(np.uint16)


def jpeg_round_trip(image: np.ndarray, quality: int) -> tuple[np.ndarray, bytes]:
    """Encode an 8-bit grey or BGR image as JPEG at ``quality``; return the decoded array and the bytes."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV encodes any 8-bit array
        raise VlpSimError("OpenCV could not encode the frame as JPEG")
    data = buf.tobytes()
    flag = cv2.IMREAD_GRAYSCALE if image.ndim == 2 else cv2.IMREAD_COLOR
    return cv2.imdecode(buf, flag), data


__all__ = ["process", "tone", "site_map", "white_balance_gains", "file_image", "jpeg_round_trip"]
