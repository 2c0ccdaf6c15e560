"""From raw codes to the output image, as a camera's processing does it (DESIGN section 11.5).

- ``grey``: the ADC's codes (with their pedestal), or, with a gamma, the
  black-subtracted signal raised to 1 / gamma.
- ``raw``: the CFA mosaic as read (linear, with the pedestal), one channel.
- ``rgb``: black subtraction, white balance on the mosaic (per CFA site, as an
  ISP does before demosaicing), the tone curve (gamma or sRGB), OpenCV's
  demosaicing (bilinear, VNG or edge-aware), quantisation; BGR channel order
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


def white_balance_from_raw(p: SensorParams, raw: np.ndarray) -> np.ndarray:
    """Grey-world gains from a raw mosaic: each channel's black-subtracted mean brought to green's."""
    tile = p.cfa_tile()
    sub = raw[: raw.shape[0] // 2 * 2, : raw.shape[1] // 2 * 2]
    sums, counts = np.zeros(3), np.zeros(3)
    for dy in (0, 1):
        for dx in (0, 1):
            c = tile[dy, dx]
            sums[c] += float(sub[dy::2, dx::2].mean()) - p.black_level
            counts[c] += 1
    means = sums / counts
    if means.min() <= 0:
        return np.ones(3)
    return means[1] / means


_OFFSETS: dict = {}


def _site_offsets(p: SensorParams, shape: tuple) -> np.ndarray:
    """Per pixel, its CFA channel times the LUT's length: the row of the per-channel LUT it reads."""
    key = (p.cfa, p.max_code, tuple(shape))
    if key not in _OFFSETS:
        if len(_OFFSETS) > 4:
            _OFFSETS.clear()
        tile = p.cfa_tile().astype(np.uint16) * np.uint16(p.max_code + 1)
        H, W = shape
        _OFFSETS[key] = np.tile(tile, ((H + 1) // 2, (W + 1) // 2))[:H, :W].copy()
    return _OFFSETS[key]


def code_lut(p: SensorParams, gains, out_max: int) -> np.ndarray:
    """Per-channel table from a raw code to the output code: black level off, white balance, tone, scale.

    Raw codes are integers, so the whole per-pixel chain before demosaicing is one
    lookup, exact to the output's rounding.
    """
    codes = np.arange(p.max_code + 1, dtype=np.float64)
    x = (codes - p.black_level) / float(p.max_code - p.black_level)
    rows = []
    for g in np.atleast_1d(gains):
        y = np.clip(x * g, 0.0, 1.0).astype(np.float32)
        tone(p, y)
        rows.append(np.rint(y * out_max))
    dtype = np.uint8 if out_max <= 255 else np.uint16
    return np.clip(np.array(rows), 0, out_max).astype(dtype)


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
    if p.output == "grey":
        lut = code_lut(p, [1.0], p.max_code)[0]
        return np.take(lut, raw), info
    gains = white_balance_from_raw(p, raw) if p.auto_white_balance else np.asarray(p.white_balance_rgb, float)
    info["white_balance_rgb"] = [float(g) for g in gains]
    # Black level, white balance per CFA site (as an ISP does before demosaicing) and
    # the tone curve, by lookup; then OpenCV's demosaicing of the toned mosaic (a
    # third of the work of toning three demosaiced channels; flat colours are exact,
    # a stripe's edge is interpolated in toned values).
    eight = p.out_max == 255 and p.demosaic != "vng" or p.demosaic == "vng"
    depth = 255 if eight else 65535
    lut = code_lut(p, gains, depth)
    if raw.dtype == np.uint8 and depth == 255:
        # 8-bit codes: OpenCV's table lookup, one CFA site (a quarter of the pixels) at a time.
        mos = np.empty_like(raw)
        tile = p.cfa_tile()
        for dy in (0, 1):
            for dx in (0, 1):
                mos[dy::2, dx::2] = cv2.LUT(np.ascontiguousarray(raw[dy::2, dx::2]), lut[tile[dy, dx]])
    else:
        mos = np.take(lut.ravel(), raw.astype(np.uint16) + _site_offsets(p, raw.shape))
    rgb = cv2.cvtColor(mos, _bayer_code(p))
    if eight and p.out_max == 255:
        return rgb, info
    if eight:  # VNG (8-bit only) into a 16-bit file
        return (rgb.astype(np.float32) * np.float32(p.out_max / 255.0) + np.float32(0.5)).astype(np.uint16), info
    if p.out_max == 65535:
        return rgb, info
    return (rgb.astype(np.float32) * np.float32(p.out_max / 65535.0) + np.float32(0.5)).astype(np.uint16), info


def tone(p: SensorParams, x: np.ndarray) -> np.ndarray:
    """Apply the tone curve in place to a linear signal in [0, 1]."""
    if p.tone_curve == "srgb":
        low = x * np.float32(12.92)
        np.power(x, np.float32(1.0 / 2.4), out=x)
        x *= np.float32(1.055)
        x -= np.float32(0.055)
        # Below the knee (linear 0.0031308, toned 0.04045) the curve is linear.
        np.copyto(x, low, where=low < np.float32(0.04045))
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


__all__ = ["process", "tone", "code_lut", "site_map", "white_balance_from_raw", "file_image", "jpeg_round_trip"]
