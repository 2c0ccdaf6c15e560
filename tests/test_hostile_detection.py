"""Hostile images for detection cost: many small dots must not cost more than a stated multiple of a clean frame.

Issue 10 item 3: detection work is bounded by a cap with a note the caller can see.
``detect_leds`` keeps at most ``candidates.MAX_BLOBS`` candidate regions (the
smallest and dimmest dropped first), analyses windows brightest first and spends at
most ``detection.work_limit(H, W)`` work units on a frame (one unit: about one
window's sharp-disc pass; docs/design.md section 15); what the cap skipped is in
``stats`` and a ``DetectionCapWarning``.

Before the cap (2-core machine, ``detect_leds`` alone): the full 2048 x 1536 frame of
12288 dots 8 px wide, 16 px apart, took 145 s against 0.015 s for a frame with one
LED; the 512 x 384 crop used below about 1.5 s (~1500 clean frames).
"""
from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from vlp_sim.vlp.candidates import MAX_BLOBS
from vlp_sim.vlp.detection import DetectionCapWarning, detect_leds, work_limit

# The stated bound in time, which the work limit keeps (docs/design.md section 15): no
# image costs more than 100 clean frames of its size (a clean frame: one striped LED
# on black). These tests count work units against the limit, which is deterministic;
# the time ratio is printed by ``benchmarks/bench_detection.py --hostile`` (2-core
# machine under load, two runs): at most 61-68x at 512 x 384 (the three frames below
# 9-57x) and 78-85x at 2048 x 1536 (the full frame of dots below: 31-35x).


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


def _work(img) -> tuple:
    """(work units spent, work limit) of one detection: counted, not timed, so the
    bound holds on a loaded machine too; the seconds they cost are the benchmark's
    (``bench_detection.py --hostile``)."""
    stats = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionCapWarning)
        detect_leds(img, stats=stats)
    return stats["work_used"], stats["work_limit"]


#: A step may start with a unit or so left and finish past the limit, never by much.
OVERRUN_UNITS = 8.0


@pytest.mark.parametrize("pitch,diameter", [(16, 8), (40, 16), (40, 24)])
def test_many_dots_cost_at_most_a_stated_multiple_of_a_clean_frame(pitch, diameter):
    h, w = 384, 512
    used_clean, limit = _work(clean(h, w))
    used, _ = _work(dots(h, w, pitch, diameter))
    assert 0 < used_clean < limit
    assert used <= limit + OVERRUN_UNITS, (used, limit)


def test_full_frame_of_dots_is_bounded():
    """The 2048 x 1536 frame that took 145 s: within the same limit."""
    used_clean, limit = _work(clean(1536, 2048))
    used, _ = _work(dots(1536, 2048))
    assert 0 < used_clean < limit
    assert used <= limit + OVERRUN_UNITS, (used, limit)


def test_the_cap_is_reported():
    """What the cap skipped is in ``stats`` and a warning; a clean frame is not capped."""
    stats = {}
    with pytest.warns(DetectionCapWarning, match="work cap reached"):
        detect_leds(dots(384, 512, 40, 16), stats=stats)
    assert stats["capped"] and stats["work_limit"] == pytest.approx(work_limit(384, 512))
    # A step may start with a unit or so left and finish past the limit, never by much.
    assert stats["work_used"] <= stats["work_limit"] + OVERRUN_UNITS
    assert stats["windows_skipped"] > 0 or stats["steps_refused"] > 0
    stats = {}
    with pytest.warns(DetectionCapWarning, match="128 of 768 candidate regions kept"):
        detect_leds(dots(384, 512), stats=stats)
    assert stats["blobs"] == 24 * 32 and stats["blobs_kept"] == MAX_BLOBS and stats["capped"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", DetectionCapWarning)
        obs = detect_leds(clean(384, 512), stats=stats)
    assert len(obs) == 1 and not stats["capped"] and stats["windows_skipped"] == 0
    assert 0 < stats["work_used"] < stats["work_limit"]


def test_brightest_windows_first():
    """Beyond the cap the dimmest candidates are skipped: a bright LED among many dim dots is found."""
    img = dots(384, 512, 24, 10) // 3
    yy, xx = np.mgrid[0:384, 0:512]
    disc = (yy - 190.3) ** 2 + (xx - 250.7) ** 2 < 30 ** 2
    img[disc] = 0
    img[disc & ((yy // 6) % 2 == 0)] = 230
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionCapWarning)
        stats = {}
        obs = detect_leds(img, stats=stats)
    assert stats["capped"]
    assert any(abs(o.center_px[0] - 250.7) < 1 and abs(o.center_px[1] - 190.3) < 1 and o.stripe_period_rows > 0
               for o in obs), obs
