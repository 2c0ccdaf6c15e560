"""Hostile images for detection cost: many small dots must not cost more than a stated multiple of a clean frame.

Issue 10 item 3 asks for detection work bounded by a cap on candidates (with a
message), so that no image costs more than a stated multiple of a clean frame.
The detector (vlp/detection.py) is being rewritten by another engineer; this is
the failing test they are handed: ``xfail(strict=True)`` until the bound lands,
when it must pass (and the marker go).

Measured here (2-core machine, `detect_leds` alone): the full 2048 x 1536 frame
of 12288 dots 8 px wide, 16 px apart, took 145 s against 0.015 s for a frame
with one LED; the 512 x 384 crop used below takes about 1.5 s.
"""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from vlp_sim.vlp.detection import detect_leds

#: The bound the issue asks for: no image costs more than this many clean frames.
MAX_COST_RATIO = 10.0


def dots(h: int, w: int, pitch: int = 16, diameter: int = 8) -> np.ndarray:
    img = np.zeros((h, w), np.uint8)
    for cy in range(pitch // 2, h, pitch):
        for cx in range(pitch // 2, w, pitch):
            cv2.circle(img, (cx, cy), diameter // 2, 255, -1)
    return img


def clean(h: int, w: int) -> np.ndarray:
    """One striped LED image, as the rig's camera sees it."""
    img = np.zeros((h, w), np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    disc = (yy - h / 2) ** 2 + (xx - w / 2) ** 2 < 40 ** 2
    img[disc & ((yy // 4) % 2 == 0)] = 220
    return img


def _cost(img, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        detect_leds(img)
        best = min(best, time.perf_counter() - t0)
    return best


@pytest.mark.xfail(strict=True, reason="detection has no candidate cap yet (issue 10 item 3: bound the candidate "
                                       "stage of vlp/detection.py, owned by the detection rewrite)")
def test_many_dots_cost_at_most_a_stated_multiple_of_a_clean_frame():
    h, w = 384, 512
    t_clean = _cost(clean(h, w))
    t_dots = _cost(dots(h, w), repeats=1)
    assert t_dots <= MAX_COST_RATIO * max(t_clean, 1e-3), (t_dots, t_clean)
