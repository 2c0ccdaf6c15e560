"""Detection on camera photos: the development photos, and synthetic frames with what they show.

Two parts:

- **Real photos** (``../shared/realdata/luxapose``, or ``$VLP_SIM_REALDATA/luxapose``;
  skipped, saying why, when absent): seven Nokia Lumia 1020 JPEGs (33.6 MP, stored
  portrait, so the readout lines run along image columns). ``truth.json`` gives every
  striped LED's nominal frequency and approximate centre (good to about 10 px) and
  the unmodulated lamps. Every striped LED must be found exactly once, its
  frequency ``1 / (stripe_period_rows * row_time)`` within 3 % of nominal (2 % in the
  median), no beacon may sit on an unmodulated lamp, and the readout axis must come
  out as columns.
- **Synthetic camera-like frames** (:func:`camera_frame`) for what the photos show
  and renders do not: peaked luminaires (a Gaussian core at twice full scale, so it
  saturates, plus a wide glow), soft edges (Gaussian optical blur), JPEG at quality
  85, colour casts, a brightness fall-off along the rolling axis, unmodulated lamps
  beside modulated ones, either readout direction found automatically, LEDs of 15
  and 2000 px, and reflections that repeat an LED's stripes.

Tolerances state what was measured when they were set (on these machines).
"""
from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from vlp_sim.vlp.detection import detect_leds
from vlp_sim.sim.led import LedProfile
from vlp_sim.io import read_image
from vlp_sim.vlp.stripes import measure_stripes

T_ROW = 1e-5   # s; only ratios of times to T_ROW matter in the synthetic frames


def _realdata() -> Path:
    """``$VLP_SIM_REALDATA``, else ``../shared/realdata`` beside the repository (or beside
    a folder above it, for a git worktree kept inside another folder)."""
    env = os.environ.get("VLP_SIM_REALDATA")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[1]
    for up in root.parents:
        if (up / "shared" / "realdata").is_dir():
            return up / "shared" / "realdata"
    return root.parent / "shared" / "realdata"


LUX = _realdata() / "luxapose"
TRUTH = LUX / "truth.json"
needs_photos = pytest.mark.skipif(
    not TRUTH.is_file(),
    reason=f"real photos not found at {LUX} (set VLP_SIM_REALDATA to the folder holding luxapose/)")


def _truth() -> dict:
    return json.loads(TRUTH.read_text()) if TRUTH.is_file() else {"photos": {}}


_CACHE: dict = {}


def _detect_photo(name: str):
    if name not in _CACHE:
        img = cv2.imread(str(LUX / name), cv2.IMREAD_COLOR)
        assert img is not None, name
        stats = {}
        _CACHE[name] = detect_leds(img, stats=stats)
        # The work limit never bites on a real photo (measured: 49-419 of 1463 units).
        assert not stats["capped"] and stats["work_used"] < 0.7 * stats["work_limit"], stats
    return _CACHE[name]


PHOTOS = sorted(_truth()["photos"])


# ------------------------------------------------------------------ real photos


@needs_photos
@pytest.mark.slow
@pytest.mark.parametrize("name", PHOTOS)
def test_every_striped_led_once(name):
    """One beacon per striped LED, matched one to one with the truth centres."""
    truth = _truth()
    row_time = truth["row_time_s"]
    leds = truth["photos"][name]["leds"]
    obs = _detect_photo(name)
    beacons = [o for o in obs if o.is_beacon]
    assert len(beacons) == len(leds), [(o.center_px, o.stripe_period_rows) for o in obs]
    used = set()
    for led in leds:
        x, y = led["center_px_approx"]
        d = [math.hypot(o.center_px[0] - x, o.center_px[1] - y) for o in beacons]
        k = int(np.argmin(d))
        o = beacons[k]
        # Truth centres are good to ~10 px; measured offsets 0.15-3.2 px.
        assert d[k] <= max(15.0, o.radius_px), (led, o.center_px)
        assert k not in used
        used.add(k)
        f = 1.0 / (o.stripe_period_rows * row_time)
        # Measured: within 1.75 % of nominal (the chandelier's 3 and 5 kHz lamps run
        # ~1 % high); the requirement is 3 %.
        assert f == pytest.approx(led["frequency_hz"], rel=0.03), (led, f)
        assert o.period_std_rows > 0 and o.period_std_rows < 0.05 * o.stripe_period_rows
        # Usable by locate (its default threshold is 0.3); measured 0.50-0.91.
        assert o.confidence >= 0.3
    # The readout lines of these portrait photos run along image columns.
    assert all(o.rolling_axis == "columns" for o in obs)


@needs_photos
@pytest.mark.slow
@pytest.mark.parametrize("name", PHOTOS)
def test_unmodulated_lamp_is_no_beacon(name):
    """Nothing but striped LEDs and the listed unmodulated lamps is reported; a lamp, when
    reported, is flagged: not a beacon, confidence < 0.5, no period."""
    truth = _truth()["photos"][name]
    obs = _detect_photo(name)
    lamps = truth.get("unstriped_px_approx", [])
    for o in obs:
        if o.is_beacon:
            for x, y in lamps:
                assert math.hypot(o.center_px[0] - x, o.center_px[1] - y) > max(15.0, o.radius_px)
        else:
            assert any(math.hypot(o.center_px[0] - x, o.center_px[1] - y) <= max(15.0, o.radius_px)
                       for x, y in lamps), o
            assert o.confidence < 0.5 and o.stripe_period_rows == 0.0 and o.period_std_rows == 0.0


@needs_photos
@pytest.mark.slow
def test_photo_with_high_gain_noise():
    """The chandelier photo 01-25-07-75 (three dim lamps, ~40 DN of 255, on a black room)
    with 8 DN of Gaussian noise per channel, clipped at 0 as a camera's black level
    clips it: every striped lamp still found once, at its centre, with its frequency.
    (Before the axis vote summed lines, the noise outvoted the stripes: no lamp.)"""
    truth = _truth()
    name = "chandelier0__2013-05-11--01-25-07-75.jpg"
    img = cv2.imread(str(LUX / name), cv2.IMREAD_COLOR)
    noisy = np.clip(img + np.random.default_rng(0).normal(0.0, 8.0, img.shape), 0, 255).astype(np.uint8)
    beacons = [o for o in detect_leds(noisy) if o.is_beacon]
    leds = truth["photos"][name]["leds"]
    assert len(beacons) == len(leds), [(o.center_px, o.stripe_period_rows) for o in beacons]
    for led in leds:
        x, y = led["center_px_approx"]
        o = min(beacons, key=lambda o: math.hypot(o.center_px[0] - x, o.center_px[1] - y))
        assert math.hypot(o.center_px[0] - x, o.center_px[1] - y) <= 15.0
        assert o.rolling_axis == "columns"
        f = 1.0 / (o.stripe_period_rows * truth["row_time_s"])
        assert f == pytest.approx(led["frequency_hz"], rel=0.03), (led, f)


@needs_photos
@pytest.mark.slow
def test_frequencies_median():
    truth = _truth()
    errs = []
    for name in PHOTOS:
        for led in truth["photos"][name]["leds"]:
            x, y = led["center_px_approx"]
            o = min((o for o in _detect_photo(name) if o.is_beacon),
                    key=lambda o: math.hypot(o.center_px[0] - x, o.center_px[1] - y))
            errs.append(abs(1.0 / (o.stripe_period_rows * truth["row_time_s"]) / led["frequency_hz"] - 1.0))
    assert len(errs) == 25
    # Measured: median 0.47 %, max 1.75 %; the requirements are 2 % and 3 %.
    assert np.median(errs) <= 0.02 and max(errs) <= 0.03


# ---------------------------------------------------------- synthetic frames


def _weights(n, period, duty, phase, exposure):
    return LedProfile(0, 1.0 / (period * T_ROW), duty).row_weights(np.arange(n) * T_ROW, exposure * T_ROW,
                                                                   phase * T_ROW)


def camera_frame(shape, leds, *, axis="rows", exposure=2.85, bg=2.0, seed=0, jpeg=85, cast=(1.0, 1.0, 1.0),
                 blur=1.0, colour=True, electrons_per_dn=20.0):
    """A camera-like rolling-shutter frame of luminaires (uint8, BGR unless ``colour`` is False).

    ``leds``: dicts with ``u``, ``v`` (px); ``radius`` (px: the disc's, or a peaked
    luminaire's half-maximum radius); ``period`` (lines), ``duty``, ``phase``
    (lines); ``level`` (DN: a disc's plateau; a peaked luminaire peaks at twice it,
    so it saturates); ``kind`` ("flat", "peaked", or "streak": a reflection on a
    fixture, ``length`` px along the rolling axis turned by ``angle`` degrees, ends
    ramped over 4 px, Gaussian across with ``width`` px at half maximum; ``radius``
    unused); ``modulated`` (default True);
    ``glow`` (fraction of the level in a Gaussian 2.5 radii wide, default 0);
    ``tilt`` (linear fall-off along the rolling axis, fraction per radius, default 0).
    The optical image (blur) is formed per luminaire, then the rolling shutter
    weights each readout line, then shot and read noise, the colour cast, 8 bits
    and JPEG.
    """
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.full(shape, float(bg), np.float32)
    n_lines = H if axis == "rows" else W
    for led in leds:
        u, v, r = led["u"], led["v"], led.get("radius", 1.0)
        rho = np.sqrt((xx - u) ** 2 + (yy - v) ** 2)
        lv = led.get("level", 180.0)
        if led.get("kind") == "streak":
            th = math.radians(led.get("angle", 0.0))
            du, dv = (xx - u, yy - v) if axis == "columns" else (yy - v, xx - u)
            along, across = du * math.cos(th) + dv * math.sin(th), -du * math.sin(th) + dv * math.cos(th)
            E = (lv * np.exp(-0.5 * (across / (led["width"] / 2.355)) ** 2)
                 * np.clip((0.5 * led["length"] - np.abs(along)) / 4.0, 0.0, 1.0))
        elif led.get("kind", "flat") == "peaked":
            sig = r / math.sqrt(2 * math.log(2))
            E = 2.0 * lv * np.exp(-0.5 * (rho / sig) ** 2)
        else:
            E = lv * np.clip(r + 0.5 - rho, 0.0, 1.0)
        if led.get("glow", 0.0):
            E = E + led["glow"] * lv * np.exp(-0.5 * (rho / (2.5 * r)) ** 2)
        if led.get("tilt", 0.0):
            along = (yy - v) if axis == "rows" else (xx - u)
            E = E * np.clip(1.0 + led["tilt"] * along / r, 0.05, None)
        if blur:
            E = cv2.GaussianBlur(E, (0, 0), blur)
        if led.get("modulated", True):
            w = _weights(n_lines, led["period"], led["duty"], led.get("phase", 0.0), exposure).astype(np.float32)
            E = E * (w[:, None] if axis == "rows" else w[None, :])
        img += E
    rng = np.random.default_rng(seed)
    img = rng.poisson(np.maximum(img, 0) * electrons_per_dn) / electrons_per_dn + rng.normal(0, 0.7, shape)
    out = np.stack([img * c for c in cast], axis=2) if colour else img
    out = np.clip(np.round(out), 0, 255).astype(np.uint8)
    if jpeg:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg)])
        assert ok
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    return out


def _match(obs, leds):
    """Per LED, the nearest observation and its distance (px)."""
    out = []
    for led in leds:
        d = [math.hypot(o.center_px[0] - led["u"], o.center_px[1] - led["v"]) for o in obs]
        k = int(np.argmin(d)) if d else -1
        out.append((obs[k] if d else None, d[k] if d else math.inf))
    return out


RIG = [  # three luminaires in a row along u, 2.5-5 kHz-like periods at the Lumia's row time
    dict(u=160.3, v=210.6, radius=22.0, period=23.8, duty=0.55, phase=3.0, level=150.0),
    dict(u=420.7, v=190.2, radius=28.0, period=13.6, duty=0.45, phase=7.0, level=120.0),
    dict(u=650.1, v=230.9, radius=18.0, period=9.5, duty=0.5, phase=1.0, level=170.0),
]


@pytest.mark.parametrize("axis", ["rows", "columns"])
@pytest.mark.parametrize("kind,glow", [("peaked", 0.15), ("peaked", 0.0), ("flat", 0.0)])
def test_peaked_saturated_jpeg_colour_both_axes(kind, glow, axis):
    """Saturated peaked bulbs with glow, blurred discs: JPEG q85, a colour cast, auto axis."""
    leds = [dict(led, kind=kind, glow=glow) for led in RIG]
    if axis == "columns":
        # The same layout read along columns: the luminaires then lie across the lines.
        leds = [dict(led, u=led["v"] + 40.0, v=led["u"]) for led in leds]
        shape = (800, 400)
    else:
        shape = (400, 800)
    img = camera_frame(shape, leds, axis=axis, cast=(1.25, 1.0, 0.7), seed=11)
    obs = detect_leds(img)
    assert len(obs) == 3 and all(o.is_beacon for o in obs), obs
    assert all(o.rolling_axis == axis for o in obs)
    for led, (o, d) in zip(leds, _match(obs, leds)):
        # Measured: peaked 0.02-0.42 px, discs 0.01-0.1 px.
        assert d <= (1.5 if kind == "peaked" else 0.3), (led, o)
        # Measured: within 0.6 %.
        assert o.stripe_period_rows == pytest.approx(led["period"], rel=0.01)
        # A 44 px disc spans under two 24-line periods: its standard error is ~1 %.
        assert 0 < o.period_std_rows < 0.03 * o.stripe_period_rows
        assert o.confidence >= 0.5
        # The colour cast (B 1.25, R 0.7 of G) shows in the lit pixels' colour.
        b, g, r = o.mean_bgr
        assert b > g > r


@pytest.mark.parametrize("tilt", [0.0, 0.5, 0.8])
def test_brightness_falloff_does_not_bias_the_period(tilt):
    """A disc whose brightness falls by 80 % per radius along the rolling axis."""
    led = dict(u=200.2, v=200.7, radius=60.0, period=15.3, duty=0.5, phase=4.0, level=150.0, tilt=tilt)
    obs = detect_leds(camera_frame((400, 400), [led], colour=False, seed=5))
    (o,) = obs
    # Measured: at most 1.6e-4, the centre within 0.03 px.
    assert o.stripe_period_rows == pytest.approx(15.3, rel=1e-3)
    assert math.hypot(o.center_px[0] - 200.2, o.center_px[1] - 200.7) < 0.3


@pytest.mark.parametrize("envelope", ["flat", "gauss", "ramp", "gauss+saturation"])
def test_stripe_fit_is_envelope_normalised(envelope):
    """Profiles p = E(r) w(r): the envelope E must not move the fitted period, and the
    standard error must describe the scatter."""
    rng = np.random.default_rng(2)
    n, P = 120, 11.9
    r = np.arange(n)
    E = {"flat": np.ones(n), "gauss": np.exp(-0.5 * ((r - 60) / 30.0) ** 2), "ramp": 0.3 + 0.7 * r / n,
         "gauss+saturation": np.exp(-0.5 * ((r - 60) / 30.0) ** 2)}[envelope]
    err, z = [], []
    for i in range(40):
        p = E * _weights(n, P, rng.uniform(0.3, 0.7), rng.uniform(0, P), 2.85)
        if envelope == "gauss+saturation":
            p = np.minimum(4 * p, 1.0)
        p = p + rng.normal(0, 0.01, n)
        f = measure_stripes(p)
        # Clipped stripes are flat-topped: the harmonic model explains less of them.
        assert f is not None and f.contrast > 0.8 and f.r2 > (0.7 if "saturation" in envelope else 0.8)
        err.append(f.period / P - 1)
        z.append((f.period - P) / f.period_std)
    # Measured: median |error| 2e-4 to 1.5e-3, max 2.7e-3; rms of the z-scores 0.7-1.4.
    assert np.median(np.abs(err)) < 2e-3 and np.max(np.abs(err)) < 1e-2
    assert 0.2 < np.sqrt(np.mean(np.square(z))) < 3.0


def test_steady_light_has_no_stripe_evidence():
    rng = np.random.default_rng(3)
    p = np.linspace(1.0, 0.6, 100) + rng.normal(0, 0.02, 100)
    f = measure_stripes(p)
    assert f is None or (f.contrast < 0.1 and f.r2 < 0.3)


@pytest.mark.parametrize("axis", ["rows", "columns"])
@pytest.mark.parametrize("kind", ["flat", "peaked"])
def test_unmodulated_lamp_beside_modulated_ones(kind, axis):
    leds = [dict(u=200, v=200, radius=30, period=12, duty=0.5, phase=3, level=150, kind=kind),
            dict(u=330, v=205, radius=35, level=120, kind=kind, modulated=False),
            dict(u=470, v=195, radius=25, period=20, duty=0.4, phase=7, level=160, kind=kind)]
    img = camera_frame((400, 650), leds, axis=axis, cast=(0.8, 1.0, 1.1), seed=3, blur=0.8)
    obs = detect_leds(img)
    beacons = [o for o in obs if o.is_beacon]
    assert len(beacons) == 2
    for led in (leds[0], leds[2]):
        o = min(beacons, key=lambda o: math.hypot(o.center_px[0] - led["u"], o.center_px[1] - led["v"]))
        assert math.hypot(o.center_px[0] - led["u"], o.center_px[1] - led["v"]) < 1.0
        assert o.stripe_period_rows == pytest.approx(led["period"], rel=0.01)
        assert o.rolling_axis == axis
    for o in obs:
        if not o.is_beacon:
            # The lamp may be reported (a sharp disc), flagged: no period.
            assert math.hypot(o.center_px[0] - 330, o.center_px[1] - 205) < 1.0
            assert o.confidence < 0.5 and o.stripe_period_rows == 0.0


def test_auto_axis_is_the_transpose():
    leds = [dict(u=200.4, v=150.3, radius=30.0, period=14.0, duty=0.5, phase=2.0, level=170.0, kind="peaked",
                 glow=0.1),
            dict(u=480.2, v=260.7, radius=25.0, period=21.0, duty=0.4, phase=5.0, level=160.0)]
    img = camera_frame((400, 700), leds, axis="rows", colour=False, jpeg=None, seed=4)
    rows = detect_leds(img)
    cols = detect_leds(np.ascontiguousarray(img.T))
    assert {o.rolling_axis for o in rows} == {"rows"} and {o.rolling_axis for o in cols} == {"columns"}
    assert len(rows) == len(cols) == 2
    for a, b in zip(rows, sorted(cols, key=lambda o: (o.center_px[0], o.center_px[1]))):
        assert b.center_px == pytest.approx(a.center_px[::-1], abs=1e-6)
        assert b.stripe_period_rows == pytest.approx(a.stripe_period_rows, abs=1e-9)
    # Forcing the wrong axis finds no period.
    assert all(o.stripe_period_rows == 0.0 for o in detect_leds(img, rolling_axis="columns"))


def test_15px_led_in_a_large_frame():
    """Found through the reduced search (2048 x 1536 is searched at 1/4 scale)."""
    leds = [dict(u=1000.3, v=700.6, radius=7.5, period=8.0, duty=0.5, phase=2.0, level=180.0),
            dict(u=300.3, v=1200.6, radius=7.5, period=4.3, duty=0.5, phase=1.0, level=180.0),
            dict(u=1700.8, v=300.2, radius=7.5, period=6.0, duty=0.4, phase=1.0, level=150.0, kind="peaked")]
    img = camera_frame((1536, 2048), leds, colour=False, seed=4, blur=0.7)
    obs = detect_leds(img)
    assert len(obs) == 3
    for led, (o, d) in zip(leds, _match(obs, leds)):
        # Measured: discs 0.03-0.04 px, the peaked one 0.07 px; periods within 1.5 %.
        assert d < (0.6 if led.get("kind") == "peaked" else 0.3), (led, o)
        assert o.stripe_period_rows == pytest.approx(led["period"], rel=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("period,kind", [(4.2, "flat"), (150.0, "flat"), (23.0, "peaked")])
def test_2000px_led(period, kind):
    led = dict(u=1100.4, v=1099.6, radius=1000.0 if kind == "flat" else 700.0, period=period, duty=0.5, phase=17.0,
               level=150.0, kind=kind, glow=0.1 if kind == "peaked" else 0.0)
    img = camera_frame((2200, 2200), [led], colour=kind == "peaked", seed=1, blur=0.0 if kind == "flat" else 1.0)
    obs = detect_leds(img)
    assert len(obs) == 1
    (o,) = obs
    # Measured: 0.003 px (discs), 0.27 px (peaked); periods within 1e-6.
    assert math.hypot(o.center_px[0] - 1100.4, o.center_px[1] - 1099.6) < 1.0
    assert o.stripe_period_rows == pytest.approx(period, rel=2e-3)
    if kind == "flat":
        assert o.radius_px == pytest.approx(1000.0, rel=0.01)


def test_reflection_repeating_the_stripes_is_not_an_led():
    """A dim patch lit by the LED (its stripes, in phase) is its glow; a dim LED of another
    frequency at the same distance is an LED."""
    led = dict(u=200, v=200, radius=30, period=14, duty=0.5, phase=3, level=200)
    base = camera_frame((400, 600), [led], colour=False, jpeg=None, seed=2).astype(float)
    yy, xx = np.mgrid[0:400, 0:600]
    refl = 25 * np.exp(-(((xx - 290) / 25.0) ** 2 + ((yy - 205) / 12.0) ** 2)) * _weights(400, 14, 0.5, 3, 2.85)[:, None]
    obs = detect_leds(np.clip(base + refl, 0, 255).astype(np.uint8))
    assert len(obs) == 1 and math.hypot(obs[0].center_px[0] - 200, obs[0].center_px[1] - 200) < 0.3
    other = dict(u=450, v=210, radius=20, period=19, duty=0.5, phase=5, level=45)
    both = camera_frame((400, 600), [led, other], colour=False, jpeg=None, seed=2).astype(float)
    obs = detect_leds(np.clip(both + refl, 0, 255).astype(np.uint8))
    assert len(obs) == 2
    o, d = _match(obs, [other])[0]
    assert d < 0.3 and o.stripe_period_rows == pytest.approx(19, rel=0.01)


@pytest.mark.parametrize("axis", ["rows", "columns"])
@pytest.mark.parametrize("length,width,period", [(60, 15, 9.4), (90, 15, 9.4), (120, 20, 23.8), (200, 30, 30.0)])
@pytest.mark.parametrize("angle", [0.0, 20.0])
def test_striped_streak_along_the_rolling_axis_is_not_an_led(axis, length, width, period, angle):
    """A reflection on a fixture: a thin streak along the rolling axis carrying a lamp's stripes
    (the chandelier photo's, 60 x 15 px at 5 kHz). A disc or outline fitted on a piece of it
    sees its light go on beyond the outline with the same stripes: not a luminaire.
    (Before the rule: 7 of these 16 frames reported a piece.) A streak shorter than
    four widths is as elongated as a disc seen 70 degrees off axis and may be taken for one."""
    st = dict(kind="streak", u=150.3, v=160.7, length=length, width=width, angle=angle, period=period, duty=0.5,
              phase=2.0, level=110.0)
    if axis == "columns":
        st, shape = dict(st, u=st["v"], v=st["u"]), (400, 300)
    else:
        shape = (300, 400)
    img = camera_frame(shape, [st], axis=axis, seed=3)
    assert detect_leds(img, axis) == []
    assert detect_leds(img) == []


@pytest.mark.parametrize("axis", ["rows", "columns"])
@pytest.mark.parametrize("kind", ["flat", "peaked"])
@pytest.mark.parametrize("gap", [3.0, 40.0])
def test_lamps_beside_striped_streaks(axis, kind, gap):
    """A lamp whose reflection streak (in phase, 15 px wide, as bright as the lamp) ends ``gap`` px
    from its rim along the rolling axis, and a lamp of another frequency with a streak of the
    first's stripes beyond it: both lamps, once, and no streak. The lamps' own light ends at
    their outlines; the streaks, thinner than half a lamp, do not make the lamps pieces of them.
    (Before the rule: 4 of 36 such frames, gaps 3-40 px, streaks at 0.5-1 of the level,
    reported a piece of a streak.)"""
    lamp = dict(u=200.3, v=150.7, radius=30.0, period=9.4, duty=0.5, phase=2.0, level=150.0, kind=kind)
    other = dict(u=420.2, v=160.4, radius=20.0, period=14.0, duty=0.4, phase=5.0, level=150.0, kind=kind)
    streaks = [dict(kind="streak", u=200.3 - 30 - gap - 40, v=152.0, length=80, width=15, period=9.4, duty=0.5,
                    phase=2.0, level=150.0),
               dict(kind="streak", u=420.2 + 20 + gap + 45, v=160.0, length=90, width=14, period=9.4, duty=0.5,
                    phase=2.0, level=120.0)]
    leds, shape = [lamp, other] + streaks, (300, 620)
    if axis == "columns":
        leds, shape = [dict(led, u=led["v"], v=led["u"]) for led in leds], (620, 300)
    obs = detect_leds(camera_frame(shape, leds, axis=axis, seed=4))
    assert len(obs) == 2, obs
    for led, (o, d) in zip(leds, _match(obs, leds[:2])):
        # Measured: discs 0.002-0.04 px, peaked 0.06-0.24 px; periods within 0.21 %.
        assert d < (0.5 if kind == "peaked" else 0.1)
        assert o.stripe_period_rows == pytest.approx(led["period"], rel=0.005)


def test_leds_in_phase_in_a_row_along_the_rolling_axis():
    """Three LEDs of one code 1-8 px apart along the rolling axis, 15-55 px across: the light
    beyond each one's outline is its neighbour's, inside the neighbour's own outline, so none
    is taken for a piece of a streak."""
    for gap in (1.0, 4.0, 8.0):
        for rad, period in ((27.5, 25.0), (7.5, 4.3), (15.0, 9.4)):
            leds = [dict(u=100.2 + 0.7 * i, v=40.3 + i * (2 * rad + gap), radius=rad, period=period, duty=0.5,
                         phase=3.0, level=170.0) for i in range(3)]
            img = camera_frame((int(80 + 3 * (2 * rad + gap)), 200), leds, colour=False, seed=8, blur=0.5)
            obs = detect_leds(img, "rows")
            assert len(obs) == 3, (gap, rad, obs)
            # Measured: 0.005-0.08 px.
            assert all(d < 0.2 for _, d in _match(obs, leds)), (gap, rad)


def test_photo_without_leds_and_blown_out_photo():
    rng = np.random.default_rng(0)
    assert detect_leds(np.zeros((1000, 1500, 3), np.uint8)) == []
    assert detect_leds(np.clip(rng.normal(30, 8, (800, 1200, 3)), 0, 255).astype(np.uint8)) == []
    blown = detect_leds(np.full((1000, 1500, 3), 255, np.uint8))
    assert blown == [] or all(o.confidence < 0.3 for o in blown)
    # A lit wall (smooth, unstriped) with a gradient is not an LED either.
    yy, xx = np.mgrid[0:600, 0:800]
    wall = (40 + 60 * np.exp(-((xx - 400) ** 2 + (yy - 300) ** 2) / (2 * 200.0 ** 2))).astype(np.uint8)
    assert detect_leds(cv2.merge([wall, wall, wall])) == []


# ------------------------------------------------------------- EXIF orientation


def _jpeg_with_orientation(jpeg: bytes, tag: int, order: str = "<") -> bytes:
    """``jpeg`` with an APP1 Exif segment holding only the Orientation tag (274)."""
    bo = b"II" if order == "<" else b"MM"
    tiff = (bo + struct.pack(order + "H", 42) + struct.pack(order + "I", 8) + struct.pack(order + "H", 1)
            + struct.pack(order + "HHI", 274, 3, 1) + struct.pack(order + "HH", tag, 0) + struct.pack(order + "I", 0))
    app1 = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + jpeg[2:]


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("tag", range(1, 9))
def test_read_image_honours_exif_orientation(tmp_path, tag, order):
    img = np.zeros((40, 60, 3), np.uint8)
    img[5:15, 10:30] = (255, 0, 0)
    img[25:35, 40:55] = (0, 255, 0)
    img[0:4, 0:4] = 255
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    data = _jpeg_with_orientation(buf.tobytes(), tag, order)
    path = tmp_path / "oriented.jpg"
    path.write_bytes(data)
    got = read_image(path)
    # OpenCV's own colour decoder applies EXIF orientation: the reference.
    ref = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert got.shape == ref.shape == ((40, 60, 3) if tag <= 4 else (60, 40, 3))
    assert np.array_equal(got, ref)


def test_read_image_orientation_restores_the_readout_axis(tmp_path):
    """A rows-read frame stored rotated (its lines along columns) with Orientation 6 reads
    back as displayed: auto finds rows again."""
    led = dict(u=150.2, v=100.4, radius=25.0, period=12.0, duty=0.5, phase=2.0, level=170.0)
    img = camera_frame((200, 300), [led], seed=6)
    ok, buf = cv2.imencode(".jpg", cv2.rotate(img, cv2.ROTATE_90_COUNTERCLOCKWISE), [cv2.IMWRITE_JPEG_QUALITY, 92])
    assert ok
    path = tmp_path / "rotated.jpg"
    path.write_bytes(_jpeg_with_orientation(buf.tobytes(), 6))
    shown = read_image(path)
    assert shown.shape == img.shape
    (o,) = detect_leds(shown)
    assert o.rolling_axis == "rows" and math.hypot(o.center_px[0] - 150.2, o.center_px[1] - 100.4) < 0.5


def test_auto_axis_on_hostile_input():
    """The default (auto) axis on noise, stripes, saturation and odd shapes: finite results."""
    rng = np.random.default_rng(9)
    for i in range(60):
        shape = (int(rng.integers(1, 120)), int(rng.integers(1, 120)))
        kind = i % 4
        if kind == 0:
            img = rng.integers(0, 256, shape).astype(np.uint8)
        elif kind == 1:
            img = ((np.arange(shape[0]) // max(1, int(rng.integers(2, 9)))) % 2)[:, None] * np.full(shape, 255.0)
            img = img.astype(np.uint8)
        elif kind == 2:
            img = np.full(shape + (3,), 255, np.uint8)
        else:
            img = rng.uniform(0, 1, shape).astype(np.float32)
        for o in detect_leds(img):
            vals = [*o.center_px, o.area_px, o.duty_ratio, o.stripe_period_rows, o.period_std_rows, o.confidence,
                    o.radius_px, o.stripe_contrast, *o.mean_bgr]
            assert all(math.isfinite(v) for v in vals), o
            assert o.rolling_axis in ("rows", "columns") and 0.0 <= o.confidence <= 1.0
