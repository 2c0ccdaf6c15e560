"""LED detection: centre and stripe accuracy, robustness, both rolling axes, input checks.

Most tests use ``synth``, a closed-form frame: an area-antialiased disc (8 x 8
supersampling on the rim) whose every row is scaled by the exact rolling-shutter
PWM weight of :meth:`vlp_sim.led.LedProfile.row_weights`, over a 2 DN ambient,
with Poisson shot noise (39 e-/DN, i.e. a 10 000 e- well at 255 DN) and 3 e- read
noise, at the renderer's bright level of 0.8 x full scale (204 DN). One slow test
runs the Mitsuba renderer on the paper's rig and checks against its labels.
"""
from __future__ import annotations

import math
import warnings

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.errors import VlpSimError
from vlp_sim.vlp.detection import (FEATURES_EXTENDED, FEATURES_PAPER, DetectionCapWarning, LedObservation,
                                   detect_leds)
from vlp_sim.sim.led import LedProfile

from helpers import ROOT

T_ROW = 1e-5  # s; only the ratio of times to T_ROW matters for the synthetic frames


def disc_coverage(shape, u, v_, radius, ss=8):
    """Fraction (0-1) of each pixel covered by a disc centred at (u, v_) (px, OpenCV centres)."""
    H, W = shape
    cov = np.zeros(shape)
    u0, u1 = max(int(math.floor(u - radius - 1)), 0), min(int(math.ceil(u + radius + 1)), W - 1)
    v0, v1 = max(int(math.floor(v_ - radius - 1)), 0), min(int(math.ceil(v_ + radius + 1)), H - 1)
    if u1 < u0 or v1 < v0:
        return cov
    yy, xx = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    d = np.hypot(xx - u, yy - v_)
    c = (d < radius - 0.75).astype(float)
    rim = np.abs(d - radius) <= 0.75     # only rim pixels need supersampling
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    sy = yy[rim][:, None, None] + sub[None, :, None]
    sx = xx[rim][:, None, None] + sub[None, None, :]
    c[rim] = ((sx - u) ** 2 + (sy - v_) ** 2 <= radius * radius).mean(axis=(1, 2))
    cov[v0:v1 + 1, u0:u1 + 1] = c
    return cov


def synth(shape, leds, *, exposure_rows=2.5, bg=2.0, level=204.0, seed=0, noise=True, full=255,
          dtype=np.uint8, electrons_per_dn=39.0):
    """A rolling-shutter frame of round PWM LEDs (rolling axis: rows).

    ``leds``: tuples (u, v, radius_px, period_rows, duty[, phase_rows[, level]]).
    Row r integrates over [r, r + exposure_rows] row times, as docs/design.md section 4.
    """
    rng = np.random.default_rng(seed)
    img = np.full(shape, float(bg))
    r = np.arange(shape[0])
    for led in leds:
        u, v_, radius, period, duty = led[:5]
        phase = led[5] if len(led) > 5 else 0.0
        lv = led[6] if len(led) > 6 else level
        w = LedProfile(0, 1.0 / (period * T_ROW), duty).row_weights(r * T_ROW, exposure_rows * T_ROW, phase * T_ROW)
        img += lv * w[:, None] * disc_coverage(shape, u, v_, radius)
    if noise:
        e = rng.poisson(img * electrons_per_dn) + rng.normal(0.0, 3.0, shape)
        img = e / electrons_per_dn
    return np.clip(np.round(img), 0, full).astype(dtype)


def nearest(obs, u, v_):
    d = [math.hypot(o.center_px[0] - u, o.center_px[1] - v_) for o in obs]
    k = int(np.argmin(d))
    return obs[k], d[k]


def confident(obs, c=0.5):
    return [o for o in obs if o.confidence >= c]


# ----------------------------------------------------------------------- accuracy


def test_centre_and_period_accuracy_random_discs():
    """80 random LEDs: 15-80 px across, 8-60 row periods, duty 0.2-0.8, any phase and sub-pixel centre."""
    rng = np.random.default_rng(7)
    cerr, perr, shown = [], [], 0
    for i in range(80):
        radius, period, duty = rng.uniform(7.5, 40), rng.uniform(8, 60), rng.uniform(0.2, 0.8)
        u, v_ = rng.uniform(60, 100), rng.uniform(60, 100)
        phase = rng.uniform(0, period)
        img = synth((160, 160), [(u, v_, radius, period, duty, phase)], seed=i)
        # The LED must show at least one full-level line to be "visible".
        w = LedProfile(0, 1 / (period * T_ROW), duty).row_weights(np.arange(160) * T_ROW, 2.5 * T_ROW, phase * T_ROW)
        rows_in = np.abs(np.arange(160) - v_) < radius - 2
        if not np.any(w[rows_in] > 0.9):
            continue
        shown += 1
        obs = detect_leds(img)
        assert len(obs) >= 1, f"LED {i} (r={radius:.1f}, P={period:.1f}, D={duty:.2f}) not found"
        o, d = nearest(obs, u, v_)
        cerr.append(d)
        if o.stripe_period_rows > 0:
            perr.append(abs(o.stripe_period_rows / period - 1))
        if o.confidence >= 0.6:
            # A confident detection must be right: 0.3 px is the requirement.
            assert d <= 0.3, (i, d, o)
        assert len(confident(obs, 0.3)) <= 1, obs
    assert shown >= 60
    # Measured: median ~0.015 px; the requirement is 0.3 px.
    assert np.median(cerr) <= 0.1
    assert np.percentile(cerr, 90) <= 0.3
    # Periods are measured whenever >= 3 edges lie in the disc: most LEDs here.
    # Measured median ~1e-4; the requirement is 1 %.
    assert len(perr) >= 0.4 * shown
    assert np.median(perr) <= 0.002
    assert max(perr) <= 0.02


def test_duty_ratio_is_blur_free():
    """50 % crossings: bright width = D P exactly while D P and (1 - D) P exceed the 2.5-row blur."""
    for duty in (0.2, 0.35, 0.5, 0.65, 0.8):
        img = synth((200, 200), [(100.3, 99.6, 45.0, 30.0, duty, 7.0)], seed=3)
        (o,) = detect_leds(img)
        assert o.stripe_period_rows == pytest.approx(30.0, rel=2e-3)
        assert o.duty_ratio == pytest.approx(duty, abs=0.01)
        # 90 rows of disc, 30-row period: 3 or 4 bright stripes.
        assert o.bright_stripes in (3, 4)
        assert o.confidence > 0.8


@pytest.mark.slow
def test_rendered_frames_match_labels(paper_scene, paper_renderer):
    """The paper's rig rendered at several heights, yaws and one tilt (Mitsuba, ~10 s)."""
    poses = [v.Pose.from_degrees(0.0, 0.0, 0.0, 0.0), v.Pose.from_degrees(-0.3, 0.1, 0.2, 90.0),
             v.Pose.from_degrees(0.1, 0.3, 0.1, 200.0), v.Pose.from_degrees(0.3, -0.3, 0.3, 300.0, 3.0, -2.0)]
    cerr, perr, derr = [], [], []
    for i, pose in enumerate(poses):
        bases = paper_renderer.bases(pose, seed=1, pose_index=i)
        for j in range(3):  # new PWM phases: the stripes move, the centre must not
            frame = paper_renderer.frame(bases, seed=1, frame_index=j)
            obs = detect_leds(frame.codes)
            leds = [led for led in frame.labels["leds"] if led["visible"]]
            assert len(leds) == 2
            # Every LED found, and nothing else that claims to be one (the walls they
            # light are striped too, at ~10 % of their level).
            assert len(confident(obs)) == 2, obs
            for led in leds:
                o, d = nearest(obs, *led["pixel"])
                cerr.append(d)
                perr.append(abs(o.stripe_period_rows / led["stripe_period_rows"] - 1))
                derr.append(abs(o.duty_ratio - led["duty"]))
                assert o.confidence > 0.8 and not o.touches_border
                # ~47-55 px discs: area and radius follow the projected 0.1 m diameter.
                assert o.radius_px == pytest.approx(0.05 * 937.5 / led["depth_m"], rel=0.05)
    # Measured: median 0.025 px, max 0.1 px; median period error 1e-4, duty 3e-4.
    assert np.median(cerr) <= 0.1 and max(cerr) <= 0.3
    assert np.median(perr) <= 0.002 and max(perr) <= 0.01
    assert np.median(derr) <= 0.01


def ellipse_coverage(shape, u, v_, a, b, theta, ss=6):
    """Pixel coverage of an ellipse (semi-axes a, b px, a rotated by theta rad from +u)."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    cov = np.zeros(shape)
    c, s = math.cos(theta), math.sin(theta)
    for dy in (np.arange(ss) + 0.5) / ss - 0.5:
        for dx in (np.arange(ss) + 0.5) / ss - 0.5:
            X, Y = xx + dx - u, yy + dy - v_
            cov += ((X * c + Y * s) / a) ** 2 + ((-X * s + Y * c) / b) ** 2 <= 1.0
    return cov / ss ** 2


@pytest.mark.parametrize("ratio", [0.95, 0.8, 0.7])
def test_tilted_camera_sees_ellipses(ratio):
    """A disc seen 18-46 degrees off axis is an ellipse: grouped and fitted as one."""
    rng = np.random.default_rng(int(ratio * 100))
    err = []
    for i in range(6):
        u, v_ = rng.uniform(95, 105, 2)
        a, theta = rng.uniform(20, 40), rng.uniform(0, math.pi)
        period, duty = rng.uniform(12, 40), rng.uniform(0.3, 0.7)
        w = LedProfile(0, 1 / (period * T_ROW), duty).row_weights(np.arange(200) * T_ROW, 2.5 * T_ROW,
                                                                  rng.uniform(0, period) * T_ROW)
        img = 2 + 204 * w[:, None] * ellipse_coverage((200, 200), u, v_, a, ratio * a, theta)
        img = np.clip(np.round(rng.poisson(img * 39) / 39), 0, 255).astype(np.uint8)
        obs = detect_leds(img)
        assert len(obs) == 1, obs
        err.append(math.hypot(obs[0].center_px[0] - u, obs[0].center_px[1] - v_))
        assert obs[0].area_px == pytest.approx(math.pi * a * a * ratio, rel=0.02)
    # Measured: median ~0.015 px.
    assert np.median(err) <= 0.1


def test_optical_blur_of_a_real_lens():
    """Gaussian blur of sigma 1 px (a focused camera lens) on 30 random LEDs.

    Blur along the rolling axis mixes each line with its neighbours' chords, so the
    fit keeps the lines near full level. Measured: median 0.015 px, max 0.1 px.
    """
    rng = np.random.default_rng(3)
    err = []
    for i in range(30):
        u, v_ = rng.uniform(90, 110, 2)
        radius, period, duty = rng.uniform(10, 40), rng.uniform(10, 50), rng.uniform(0.3, 0.7)
        lin = synth((200, 200), [(u, v_, radius, period, duty, rng.uniform(0, period))], noise=False,
                    dtype=np.float64, full=10 ** 9)
        lin = cv2.GaussianBlur(lin, (0, 0), 1.0)
        img = np.clip(np.round(rng.poisson(lin * 39) / 39), 0, 255).astype(np.uint8)
        obs = detect_leds(img)
        if not obs:
            continue   # the LED may lie in a dark stripe
        o, d = nearest(obs, u, v_)
        err.append(d)
        if o.confidence >= 0.6:
            assert d <= 0.3, (i, d, o)
    assert len(err) >= 25
    assert np.median(err) <= 0.1


# --------------------------------------------------------------- false positives


def _dim_noisy_frame(axis, striped=True, noise=8.0, seed=1):
    """Two 80 px LEDs 40 DN above a black background (1 DN), 12-line stripes (or none),
    Gaussian noise clipped at 0 as a sensor's black level clips it (1200 x 900, 8 bit)."""
    H, W = 900, 1200
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.full((H, W), 1.0, np.float32)
    centres = [(400.0, 450.0), (800.0, 430.0)]
    t = xx if axis == "columns" else yy
    on = (t / 12.0) % 1.0 < 0.5 if striped else np.ones((H, W), bool)
    for cx, cy in centres:
        img += 40.0 * ((((xx - cx) ** 2 + (yy - cy) ** 2) < 40.0 ** 2) & on)
    img += np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), centres


@pytest.mark.parametrize("axis", ["rows", "columns"])
@pytest.mark.parametrize("noise", [5.0, 8.0])
def test_dim_leds_in_noise_clipped_at_black(axis, noise):
    """A dark room at high gain: LEDs at 5-8 noise sigmas, half the background pixels 0.

    The full-resolution noise estimate misses such noise (its low percentiles are 0), so
    the search sees the reduced copy's own noise and the windows their border's: before,
    ~1800 noise blobs filled the work cap, and a noise peak beside a found LED sent the
    window to the envelope path, which lost it or reported a fragment."""
    img, centres = _dim_noisy_frame(axis, noise=noise)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DetectionCapWarning)
        obs = detect_leds(img)
    assert len(obs) == 2 and all(o.is_beacon for o in obs), [(o.center_px, o.stripe_period_rows) for o in obs]
    for o, (cx, cy) in zip(sorted(obs, key=lambda o: o.center_px[0]), centres):
        assert math.hypot(o.center_px[0] - cx, o.center_px[1] - cy) < 1.0
        assert o.stripe_period_rows == pytest.approx(12.0, rel=0.01)
        assert o.rolling_axis == axis


def test_dim_unstriped_lights_in_noise_are_no_beacons():
    """The same frame with steady lights: noise makes no stripes."""
    img, _ = _dim_noisy_frame("rows", striped=False)
    assert not [o for o in detect_leds(img) if o.is_beacon]


def test_no_led_no_detection():
    rng = np.random.default_rng(1)
    assert detect_leds(np.zeros((480, 640), np.uint8)) == []
    noise = np.clip(rng.normal(20, 5, (480, 640)), 0, 255).astype(np.uint8)
    assert detect_leds(noise) == []
    shot = rng.poisson(2.0, (480, 640)).astype(np.uint8)
    shot[rng.integers(0, 480, 30), rng.integers(0, 640, 30)] = 255  # hot pixels
    assert detect_leds(shot) == []
    assert detect_leds(np.full((300, 400), 0.3, np.float32)) == []


def test_unstriped_blobs_are_dropped_or_flagged():
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:200, 0:200]
    # A specular reflection: soft-edged, no stripes -> dropped.
    blob = 2 + 180 * np.exp(-((xx - 100.0) ** 2 + (yy - 100.0) ** 2) / (2 * 15.0 ** 2))
    assert detect_leds(np.clip(rng.poisson(blob * 39) / 39, 0, 255).astype(np.uint8)) == []
    # A sharp 120 px disc without stripes: no PWM LED of a supported period (<= 150
    # rows) can light 120 rows at once... unless its bright stripe is longer, so it
    # is kept but flagged.
    disc = 2 + 180 * disc_coverage((300, 300), 150.2, 149.7, 60)
    (o,) = detect_leds(np.clip(rng.poisson(disc * 39) / 39, 0, 255).astype(np.uint8))
    assert o.confidence < 0.3 and o.stripe_period_rows == 0.0 and o.bright_stripes == 1
    # A 15 px disc without stripes may be an LED smaller than one stripe period:
    # kept, centred, moderate confidence, no period.
    small = 2 + 180 * disc_coverage((100, 100), 50.2, 49.7, 7.5)
    (o,) = detect_leds(np.clip(rng.poisson(small * 39) / 39, 0, 255).astype(np.uint8))
    assert 0.3 <= o.confidence < 0.6 and o.stripe_period_rows == 0.0
    assert math.hypot(o.center_px[0] - 50.2, o.center_px[1] - 49.7) < 0.3


def test_lit_wall_next_to_led_is_not_an_led():
    """A striped glow at 10 % of the LED's level beside it (the renderer's walls)."""
    img = synth((200, 240), [(90.3, 100.4, 27.5, 25.0, 0.5, 4.0)], seed=4).astype(float)
    rng = np.random.default_rng(4)
    w = LedProfile(0, 1 / (25.0 * T_ROW), 0.5).row_weights(np.arange(200) * T_ROW, 2.5 * T_ROW, 4.0 * T_ROW)
    yy, xx = np.mgrid[0:200, 0:240]
    glow = 20.0 * np.exp(-((xx - 160.0) ** 2) / (2 * 12.0 ** 2)) * (np.abs(yy - 100) < 50) * w[:, None]
    img = np.clip(img + rng.poisson(glow * 39) / 39, 0, 255).astype(np.uint8)
    obs = detect_leds(img)
    assert len(obs) == 1
    assert math.hypot(obs[0].center_px[0] - 90.3, obs[0].center_px[1] - 100.4) < 0.3


# ------------------------------------------------------------------- hard cases


def test_saturated_led_with_blooming():
    lin = synth((200, 200), [(100.3, 99.6, 27.5, 25.0, 0.5, 3.0, 600.0)], seed=5, full=10 ** 6, dtype=np.float64)
    # Charge above full well spills into neighbours (Gaussian, 2 px); then the ADC clips.
    bloom = 0.5 * cv2.GaussianBlur(np.maximum(lin - 255.0, 0.0), (0, 0), 2.0)
    img = np.clip(lin + bloom, 0, 255).astype(np.uint8)
    assert (img == 255).sum() > 1000
    (o,) = detect_leds(img)
    assert math.hypot(o.center_px[0] - 100.3, o.center_px[1] - 99.6) < 0.3
    assert o.stripe_period_rows == pytest.approx(25.0, rel=0.01)
    assert o.radius_px == pytest.approx(27.5, abs=1.0)   # blooming widens it a little
    assert o.duty_ratio > 0.5   # clipped ramps widen the bright stripes: documented bias
    assert o.confidence > 0.6


@pytest.mark.parametrize("where,tol", [("left", 0.3), ("top", 0.3), ("bottom-right", 1.5)])
def test_led_cut_by_border(where, tol):
    u, v_ = {"left": (10.3, 99.6), "top": (100.3, 5.2), "bottom-right": (195.1, 196.3)}[where]
    img = synth((200, 200), [(u, v_, 27.5, 25.0, 0.5, 3.0)], seed=6)
    obs = detect_leds(img)
    assert len(obs) == 1
    o = obs[0]
    assert o.touches_border
    assert o.confidence < 0.6   # halved for the cut
    assert 0 <= o.bbox[0] <= o.bbox[2] <= 199 and 0 <= o.bbox[1] <= o.bbox[3] <= 199
    # The fit extrapolates the rim: measured 0.04 px when more than half the disc
    # shows; ~0.8 px with only a quarter in the corner, which the confidence says.
    assert math.hypot(o.center_px[0] - u, o.center_px[1] - v_) < tol
    assert o.radius_px == pytest.approx(27.5, abs=tol)
    if tol > 0.3:
        assert o.confidence < 0.3


def test_led_mostly_outside_does_not_crash():
    img = synth((200, 200), [(100.3, -20.2, 27.5, 25.0, 0.5, 3.0)], seed=6)
    for o in detect_leds(img):
        assert o.touches_border and o.confidence < 0.3


def test_two_leds_close_together():
    # 3 px apart horizontally, different codes.
    a, b = (70.2, 100.3, 27.5, 25.0, 0.5, 3.0), (70.2 + 55 + 3, 101.1, 27.5, 16.7, 0.3, 8.0)
    obs = detect_leds(synth((200, 200), [a, b], seed=7))
    assert len(obs) == 2
    for led, o in zip(sorted([a, b], key=lambda t: t[0]), sorted(obs, key=lambda o: o.center_px[0])):
        assert math.hypot(o.center_px[0] - led[0], o.center_px[1] - led[1]) < 0.3
        assert o.stripe_period_rows == pytest.approx(led[3], rel=0.01)
        assert o.duty_ratio == pytest.approx(led[4], abs=0.02)
    # 4 px apart along the rolling axis, same code: their bands overlap in u.
    a, b = (100.2, 70.3, 27.5, 25.0, 0.5, 3.0), (101.2, 70.3 + 55 + 4, 27.5, 25.0, 0.5, 3.0)
    obs = detect_leds(synth((300, 200), [a, b], seed=8))
    assert len(obs) == 2
    for led, o in zip([a, b], obs):   # sorted by v
        assert math.hypot(o.center_px[0] - led[0], o.center_px[1] - led[1]) < 0.3


def test_dim_led_next_to_a_bright_one():
    """Uneven brightness: a 30 % LED 6 px from a full one is found too."""
    a, b = (70.2, 100.3, 27.5, 25.0, 0.5, 3.0), (70.2 + 55 + 6, 100.3, 20.0, 16.7, 0.3, 8.0, 0.3 * 204)
    obs = detect_leds(synth((200, 200), [a, b], seed=9))
    assert len(obs) == 2
    o, d = nearest(obs, b[0], b[1])
    assert d < 0.3 and o.stripe_period_rows == pytest.approx(16.7, rel=0.01)


@pytest.mark.parametrize("period", [4.0, 4.3, 8.0])
def test_small_led_15px(period):
    img = synth((120, 120), [(60.3, 58.7, 7.5, period, 0.5, 1.3)], seed=3)
    (o,) = detect_leds(img)
    assert math.hypot(o.center_px[0] - 60.3, o.center_px[1] - 58.7) < 0.3
    assert o.radius_px == pytest.approx(7.5, abs=0.3)
    assert o.stripe_period_rows == pytest.approx(period, rel=0.01)
    assert o.confidence > 0.6


def test_small_led_long_period_has_no_period():
    # 15 px disc, 150-row period: inside one bright stripe -> no stripes at all.
    img = synth((120, 120), [(60.3, 58.7, 7.5, 150.0, 0.5, 0.0)], seed=3)
    (o,) = detect_leds(img)
    assert o.stripe_period_rows == 0.0 and o.bright_stripes == 1 and o.duty_ratio == 1.0
    assert 0.3 <= o.confidence < 0.6
    assert math.hypot(o.center_px[0] - 60.3, o.center_px[1] - 58.7) < 0.3
    f = o.features("extended")
    assert np.all(np.isfinite(f)) and f[3] == 0.0 and f[5] == 0.0 and f[6] == 0.0


@pytest.mark.parametrize("period,duty", [(4.2, 0.5), (150.0, 0.3)])
def test_large_led_600px(period, duty):
    img = synth((700, 700), [(350.4, 349.6, 300.0, period, duty, 17.0)], seed=4)
    (o,) = detect_leds(img)
    assert math.hypot(o.center_px[0] - 350.4, o.center_px[1] - 349.6) < 0.1
    assert o.radius_px == pytest.approx(300.0, abs=0.2)
    assert o.area_px == pytest.approx(math.pi * 300.0 ** 2, rel=2e-3)
    assert o.stripe_period_rows == pytest.approx(period, rel=1e-3)
    # 600 rows / period bright stripes (+1 for a partial one).
    assert abs(o.bright_stripes - 600 / period) <= 1.5
    if period > 10:
        assert o.duty_ratio == pytest.approx(duty, abs=0.01)
    else:
        # D P = 2.1 rows < 2.5 rows of exposure blur: the bright stripe never reaches
        # its full level, and the half-level width is the blur, 2.5 / 4.2 = 0.595.
        assert o.duty_ratio == pytest.approx(2.5 / 4.2, abs=0.02)


# ---------------------------------------------------------------- formats, axes


def test_columns_axis_is_the_transpose():
    img = synth((200, 300), [(100.2, 70.3, 27.5, 25.0, 0.5, 3.0), (200.7, 120.3, 20.0, 16.7, 0.3, 3.0)], seed=8)
    rows = detect_leds(img)
    cols = detect_leds(np.ascontiguousarray(img.T), rolling_axis="columns")
    view = detect_leds(img.T, rolling_axis="columns")   # a non-contiguous view works too
    assert len(rows) == len(cols) == len(view) == 2
    cols = sorted(cols, key=lambda o: o.center_px[1])
    for a, b, c in zip(rows, cols, sorted(view, key=lambda o: o.center_px[1])):
        assert b == c
        assert b.center_px == pytest.approx(a.center_px[::-1], abs=1e-9)
        assert b.bbox == (a.bbox[1], a.bbox[0], a.bbox[3], a.bbox[2])
        for f in ("area_px", "duty_ratio", "stripe_period_rows", "confidence", "radius_px"):
            assert getattr(b, f) == pytest.approx(getattr(a, f), abs=1e-9)
        assert b.bright_stripes == a.bright_stripes and b.touches_border == a.touches_border
    # Read with the wrong axis, the stripes run across the lines: no confident LED.
    assert all(o.stripe_period_rows == 0.0 for o in detect_leds(img, rolling_axis="columns"))


def test_results_sorted_by_v_then_u():
    leds = [(150.3, 40.2, 15, 20, 0.5, 1), (50.3, 80.4, 15, 20, 0.5, 1), (100.1, 150.3, 15, 20, 0.5, 5),
            (180.2, 150.1, 15, 20, 0.5, 5)]
    obs = detect_leds(synth((220, 220), leds, seed=10))
    keys = [(o.center_px[1], o.center_px[0]) for o in obs]
    assert keys == sorted(keys)
    assert [round(o.center_px[0]) for o in obs] == [150, 50, 180, 100]


def test_uint16_and_float_inputs():
    ref = (100.3, 99.6, 27.5, 25.0, 0.5, 3.0)
    img16 = synth((200, 200), [ref[:6] + (0.8 * 65535,)], seed=9, full=65535, dtype=np.uint16,
                  electrons_per_dn=10000 / 65535)
    img12 = synth((200, 200), [ref[:6] + (0.8 * 4095,)], seed=9, full=4095, dtype=np.uint16,
                  electrons_per_dn=10000 / 4095)
    for img in (img16, img12, (img12 / 4095.0).astype(np.float32), img12 / 4095.0):
        (o,) = detect_leds(img)
        assert math.hypot(o.center_px[0] - 100.3, o.center_px[1] - 99.6) < 0.1
        assert o.stripe_period_rows == pytest.approx(25.0, rel=0.002)
        assert o.duty_ratio == pytest.approx(0.5, abs=0.01)


def test_bgr_jpeg_round_trip():
    leds = [(100.3, 99.6, 27.5, 25.0, 0.5, 3.0), (230.8, 140.1, 20.0, 16.7, 0.3, 6.0)]
    grey = synth((260, 300), leds, seed=10)
    bgr = cv2.merge([grey, grey, grey])
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    assert dec.shape == (260, 300, 3) and not np.array_equal(dec[:, :, 0], grey)   # lossy
    obs = detect_leds(dec)
    assert len(obs) == 2
    for led in leds:
        o, d = nearest(obs, led[0], led[1])
        assert d < 0.3
        assert o.stripe_period_rows == pytest.approx(led[3], rel=0.01)
        assert o.duty_ratio == pytest.approx(led[4], abs=0.03)
        assert o.confidence > 0.6
    # BGRA and single-channel 3-D arrays are grey too.
    assert len(detect_leds(cv2.cvtColor(dec, cv2.COLOR_BGR2BGRA))) == 2
    assert len(detect_leds(grey[:, :, None])) == 2


def test_features():
    (o,) = detect_leds(synth((200, 200), [(100.3, 99.6, 27.5, 25.0, 0.5, 3.0)], seed=11))
    p = o.features()
    assert p.shape == (len(FEATURES_PAPER),) and p.dtype == np.float64
    assert list(p) == [o.area_px, o.bright_stripes, o.duty_ratio]
    e = o.features("extended")
    assert e.shape == (len(FEATURES_EXTENDED),)
    assert e[3] == o.stripe_period_rows and e[4] == o.radius_px
    assert e[5] == pytest.approx(1 / 25.0, rel=0.01) and e[6] == 1.0
    with pytest.raises(VlpSimError, match="kind"):
        o.features("other")
    assert isinstance(o, LedObservation) and o.bbox == tuple(int(b) for b in o.bbox)


def test_min_max_diameter():
    img = synth((200, 300), [(60.2, 100.3, 7.5, 8.0, 0.5, 3.0), (200.2, 100.3, 40.0, 25.0, 0.5, 3.0)], seed=12)
    assert len(detect_leds(img)) == 2
    (o,) = detect_leds(img, min_diameter_px=20)
    assert o.radius_px == pytest.approx(40.0, abs=0.3)
    (o,) = detect_leds(img, max_diameter_px=30)
    assert o.radius_px == pytest.approx(7.5, abs=0.3)


def test_explicit_threshold():
    img = synth((200, 200), [(100.3, 99.6, 27.5, 25.0, 0.5, 3.0, 30.0)], seed=13)   # a dim LED: 30 DN
    assert len(detect_leds(img)) == 1
    assert detect_leds(img, threshold=40) == []   # above its bright level: nothing to find
    (o,) = detect_leds(img, threshold=8)
    assert math.hypot(o.center_px[0] - 100.3, o.center_px[1] - 99.6) < 0.3


# ------------------------------------------------------------------- bad input


@pytest.mark.parametrize("image,match", [
    (np.zeros((0, 10), np.uint8), "empty"),
    (np.zeros((4, 4, 4, 4), np.uint8), "2-D"),
    (np.zeros(10, np.uint8), "2-D"),
    (np.zeros((10, 10, 2), np.uint8), "channels"),
    (np.zeros((10, 10), bool), "dtype"),
    (np.zeros((10, 10), np.complex64), "dtype"),
    (np.zeros((10, 10), np.int64), "dtype"),
    (np.full((10, 10), np.nan, np.float32), "NaN"),
    (np.array([[0.0, np.inf]]), "NaN"),
    ([[0, 1], [2, 3]], "numpy array"),
])
def test_bad_input(image, match):
    with pytest.raises(VlpSimError, match=match) as exc:
        detect_leds(image)
    assert "\n" not in str(exc.value)


def test_bad_parameters_and_tiny_images():
    img = np.zeros((20, 20), np.uint8)
    with pytest.raises(VlpSimError, match="rolling_axis"):
        detect_leds(img, rolling_axis="diagonal")
    with pytest.raises(VlpSimError, match="diameter"):
        detect_leds(img, min_diameter_px=50, max_diameter_px=10)
    with pytest.raises(VlpSimError, match="threshold"):
        detect_leds(img, threshold=float("nan"))
    assert detect_leds(np.zeros((1, 1), np.uint8)) == []
    assert detect_leds(np.full((1, 1), 255, np.uint8)) == []
    assert detect_leds(np.full((1, 7), 255, np.uint8)) == []
    assert detect_leds(np.full((3, 3), 1.0)) == []


# ------------------------------------------------------------------ realistic renders


def _every_effect(scene: v.Scene, width: int, height: int, fx: float) -> v.Scene:
    """A small camera with every realism effect on (docs/design.md sections 16-18): peaked coloured
    bulbs with rise and fall times, mains flicker, PSF, defocus, bloom, glare, vignetting,
    distortion, camera motion, Bayer CFA, demosaicing, white balance, sRGB, black level, PRNU,
    DSNU, row noise, blooming, JPEG and auto exposure (values like the Luxapose photos')."""
    import dataclasses

    from vlp_sim.sim.led import DriveResponse, Flicker
    from vlp_sim.sim.luminaire import Luminaire
    from vlp_sim.sim.motion import Motion
    from vlp_sim.sim.optics import Optics

    from helpers import small_camera  # noqa: E402

    cam = small_camera(scene, width, height, fx).replace(
        dist=np.array([-0.08, 0.01, 0.0005, -0.0005, 0.0]),
        optics=Optics(psf_sigma_px=1.2, aperture_diameter_m=scene.camera.focal_length_m / 2.0, focus_distance_m=1.5,
                      bloom_fraction=0.04, bloom_sigma_px=6.0, glare_fraction=0.01, glare_sigma_px=80.0,
                      vignetting_cos_power=4.0),
        motion=Motion(velocity_m_s=(0.3, -0.1, 0.05), angular_velocity_rad_s=(0.2, -0.3, 0.5)))
    lum = Luminaire(profile="peaked", peak_sigma=0.3, peak_exponent=1.0, color_rgb=(0.7, 1.0, 1.0),
                    response=DriveResponse(3e-6, 8e-6))
    leds = tuple(dataclasses.replace(led, luminaire=lum, radiance=4.0) for led in scene.leds)
    sensor = dataclasses.replace(scene.sensor, cfa="RGGB", output="rgb", demosaic="bilinear", tone_curve="srgb",
                                 white_balance_rgb=(1.3, 1.0, 1.1), black_level=16.0, prnu=0.01, dsnu_e=2.0,
                                 row_noise_e=1.5, blooming=0.3, jpeg_quality=90, auto_exposure=True,
                                 auto_exposure_target=0.9, auto_exposure_percentile=99.9,
                                 auto_exposure_range_s=(2e-5, 1e-4))
    ambient = dataclasses.replace(scene.ambient, flicker=Flicker(100.0, 0.2))
    return scene.replace(camera=cam, leds=leds, sensor=sensor, ambient=ambient)


@pytest.mark.slow
def test_realistic_render_every_effect():
    """The office (nine peaked, saturated, coloured bulbs) on a 1024 x 768 camera with every effect
    on: one detection per LED fully in view, at its label, with its period, and nothing else
    but LEDs cut by the border. The bulbs are 57-76 px across, like the development photos'.
    Measured (3 poses x 2 frames, 14 LEDs): centre error median 0.10 px, max 0.25 px; period
    error median 0.13 %, max 0.29 %. (Smaller bulbs fare worse, see docs/design.md section 6.)"""
    sc = _every_effect(v.load_scene(ROOT / "scenes" / "office_4x4.toml"), 1024, 768, 1000.0)
    fr = v.FrameRenderer(sc)
    poses = [v.Pose.from_degrees(0.1, -0.1, 0.5, 20.0), v.Pose.from_degrees(-0.2, 0.3, 0.8, 200.0, 3.0, -2.0),
             v.Pose.from_degrees(0.3, 0.2, 0.2, 95.0)]
    cerr, perr = [], []
    for i, pose in enumerate(poses):
        bases = fr.bases(pose, seed=1, pose_index=i)
        for j in range(2):
            frame = fr.frame(bases, seed=1, frame_index=j)
            assert frame.codes.ndim == 3   # colour, demosaiced, JPEG
            stats = {}
            obs = detect_leds(frame.codes, stats=stats)
            assert not stats["capped"], stats
            full = [led for led in frame.labels["leds"] if led["fully_visible"]]
            cut = [led for led in frame.labels["leds"] if led["visible"] and not led["fully_visible"]]
            used = set()
            for led in full:
                o, d = nearest(obs, *led["pixel"])
                k = obs.index(o)
                assert d < 0.5 and k not in used, (i, j, led["id"], d)
                used.add(k)
                assert o.is_beacon and o.stripe_period_rows == pytest.approx(led["stripe_period_rows"], rel=0.01)
                cerr.append(d)
                perr.append(abs(o.stripe_period_rows / led["stripe_period_rows"] - 1.0))
            for k, o in enumerate(obs):
                if k not in used:
                    # Only LEDs cut by the frame's border, and those flagged (confidence halved).
                    assert o.touches_border and any(math.hypot(o.center_px[0] - led["pixel"][0],
                                                               o.center_px[1] - led["pixel"][1]) < 40 for led in cut), o
    assert len(cerr) >= 12
    assert np.median(cerr) < 0.2 and np.median(perr) < 0.003


def test_observations_built_from_fields_are_dataclass_instances():
    # detect_leds builds observations without the frozen dataclass's __init__
    # (LedObservation._of): they must be equal, hashable, frozen and picklable as ones
    # built by it, and a wrong set of fields is refused.
    import dataclasses
    import pickle
    fields = dict(center_px=(1.5, 2.5), bbox=(0, 1, 2, 3), area_px=7.0, bright_stripes=2, duty_ratio=0.5,
                  stripe_period_rows=12.0, confidence=0.9, touches_border=False, radius_px=1.5, rolling_axis="rows",
                  period_std_rows=0.01, is_beacon=True, stripe_contrast=0.8, mean_bgr=(1.0, 2.0, 3.0), method="disc")
    a, b = LedObservation(**fields), LedObservation._of(dict(fields))
    assert a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert dataclasses.astuple(a) == dataclasses.astuple(b)
    assert pickle.loads(pickle.dumps(b)) == a
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.area_px = 1.0
    with pytest.raises(VlpSimError, match="fields"):
        LedObservation._of({k: v for k, v in fields.items() if k != "method"})
