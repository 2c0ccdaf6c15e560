"""Hostile input, property-based: detect_leds on random images never crashes nor returns NaN."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vlp_sim.errors import VlpSimError
from vlp_sim.vlp.detection import detect_leds

SHAPES = st.one_of(
    hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=96),
    st.tuples(st.integers(1, 64), st.integers(1, 64), st.sampled_from([1, 3, 4])),
)
DTYPES = st.sampled_from([np.uint8, np.uint16, np.float32, np.float64])


def _finite_result(obs) -> None:
    for o in obs:
        vals = [*o.center_px, o.area_px, o.duty_ratio, o.stripe_period_rows, o.confidence, o.radius_px,
                *o.bbox, o.bright_stripes]
        assert all(math.isfinite(float(x)) for x in vals), o
        assert 0.0 <= o.confidence <= 1.0 and 0.0 <= o.duty_ratio <= 1.0
        assert np.all(np.isfinite(o.features("extended")))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(SHAPES, DTYPES, st.integers(0, 2**32 - 1), st.sampled_from(["noise", "blobs", "saturated", "dark", "stripes"]),
       st.sampled_from(["rows", "columns"]))
def test_detect_leds_random_images(shape, dtype, seed, kind, axis):
    rng = np.random.default_rng(seed)
    top = 1.0 if np.issubdtype(dtype, np.floating) else np.iinfo(dtype).max
    img = np.zeros(shape, np.float64)
    if kind == "noise":
        img = rng.uniform(0, top, shape)
    elif kind == "saturated":
        img[:] = top
    elif kind == "blobs":
        h, w = shape[:2]
        yy, xx = np.mgrid[0:h, 0:w]
        for _ in range(rng.integers(1, 4)):
            cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(1, max(1.5, max(h, w) / 2))
            disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
            img[disc] = top * rng.uniform(0.3, 1.0)
    elif kind == "stripes":
        h, w = shape[:2]
        rows = (np.arange(h) // max(1, rng.integers(2, 20))) % 2
        img = (rows[:, None] * np.ones((1, w)) * top)
        if len(shape) == 3:
            img = np.repeat(img[:, :, None], shape[2], axis=2)
    img = img.astype(dtype) if np.issubdtype(dtype, np.floating) else np.clip(img, 0, top).astype(dtype)
    try:
        obs = detect_leds(img, rolling_axis=axis)
    except VlpSimError as exc:
        # The only acceptable refusals are about the input itself, in one line.
        assert "\n" not in str(exc)
        return
    _finite_result(obs)


@pytest.mark.parametrize("img", [
    np.full((64, 64), np.nan, np.float32),
    np.array([[np.inf, 0], [0, 0]], np.float64),
    np.zeros((0, 10), np.uint8),
    np.zeros((10, 10), bool),
    np.zeros((10, 10), np.complex64),
    np.zeros((10, 10), np.int64),
    np.zeros((4, 4, 4, 4), np.uint8),
    np.zeros(10, np.uint8),
])
def test_detect_leds_refuses_bad_arrays(img):
    with pytest.raises(VlpSimError):
        detect_leds(img)


def test_detect_leds_tiny_and_saturated_images():
    assert detect_leds(np.zeros((1, 1), np.uint8)) == []
    assert detect_leds(np.full((480, 640), 255, np.uint8)) == [] or all(
        o.confidence < 0.3 for o in detect_leds(np.full((480, 640), 255, np.uint8)))
