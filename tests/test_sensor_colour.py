"""The sensor and its processing: pedestal, fixed-pattern and row noise, blooming, CFA, demosaicing,
white balance, JPEG, auto exposure (issue 9 item 4).

The raw chain is fed synthetic radiance, so each statistic is checked against
its textbook value (the noise model's own moments, the Bayer pattern's
definition), not against the code's output of another run.
"""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.sim.isp import process
from vlp_sim.sim.luminaire import Luminaire
from vlp_sim.sim.sensor import SensorParams, raw_codes

from helpers import small_camera


def _sensor(**kw) -> SensorParams:
    base = dict(full_well_e=10000.0, read_noise_e=3.0, reference_fill=0.8, reference_exposure_s=5e-5, adc_bits=12)
    base.update(kw)
    return SensorParams(**base)


def _flat(level_e: float, p: SensorParams, shape=(400, 500)) -> np.ndarray:
    """Radiance that gives ``level_e`` electrons per pixel at the reference exposure."""
    return np.full(shape, level_e / p.electrons_per_unit(p.reference_exposure_s), np.float32)


def test_black_level_keeps_dark_noise_unbiased():
    """Dark frame: mean code = black level (no clipping bias), std = read noise in codes."""
    p = _sensor(black_level=64.0, shot_noise=False)
    codes = raw_codes(p, _flat(0.0, p), 5e-5, np.random.default_rng(1)).astype(float)
    gain = (p.max_code - p.black_level) / p.full_well_e
    assert codes.mean() == pytest.approx(64.0, abs=0.02)
    assert codes.std() == pytest.approx(math.sqrt((3.0 * gain) ** 2 + 1 / 12), rel=0.03)
    biased = raw_codes(_sensor(shot_noise=False), _flat(0.0, p), 5e-5, np.random.default_rng(1)).astype(float)
    assert biased.mean() > 0.05  # without a pedestal, clipping at 0 biases the dark level up


def test_shot_noise_variance_is_the_mean():
    p = _sensor(read_noise_e=0.0, adc_bits=16, full_well_e=60000.0)
    e = 900.0
    codes = raw_codes(p, _flat(e, p), 5e-5, np.random.default_rng(2)).astype(float)
    gain = p.max_code / p.full_well_e
    assert (codes / gain).mean() == pytest.approx(e, rel=0.002)
    assert (codes / gain).var() == pytest.approx(e, rel=0.03)


def test_prnu_and_dsnu_are_fixed_patterns_of_their_size():
    p = _sensor(prnu=0.02, dsnu_e=4.0, shot_noise=False, read_noise_e=0.0, adc_bits=16, fixed_pattern_seed=7,
                black_level=2000.0)
    gain = (p.max_code - p.black_level) / p.full_well_e

    def e_of(level, seed, params=p):
        return (raw_codes(params, _flat(level, params), 5e-5, np.random.default_rng(seed)).astype(float)
                - params.black_level) / gain

    flat, dark = e_of(5000.0, 3), e_of(0.0, 3)
    # Dark frame: the signed offsets, sigma 4 e-, mean 0; flat - dark: the gain map, relative sigma = prnu.
    assert dark.std() == pytest.approx(4.0, rel=0.03) and abs(dark.mean()) < 0.05
    assert ((flat - dark) / 5000.0).std() == pytest.approx(0.02, rel=0.03)
    assert np.array_equal(flat, e_of(5000.0, 99))  # fixed: the same in every frame (no temporal noise here)
    assert not np.array_equal(flat, e_of(5000.0, 3, dataclasses.replace(p, fixed_pattern_seed=8)))


def test_row_noise_is_shared_along_each_readout_line():
    p = _sensor(row_noise_e=6.0, read_noise_e=2.0, shot_noise=False, adc_bits=16, black_level=1000.0)
    gain = (p.max_code - p.black_level) / p.full_well_e
    for axis in (0, 1):
        codes = raw_codes(p, _flat(0.0, p), 5e-5, np.random.default_rng(4), line_axis=axis).astype(float)
        e = (codes - p.black_level) / gain
        line_means = e.mean(axis=1 - axis)
        other_means = e.mean(axis=axis)
        assert line_means.std() == pytest.approx(6.0, rel=0.15)
        assert other_means.std() < 1.0


def test_blooming_spills_along_the_readout_direction_only():
    p = _sensor(blooming=0.5, blooming_length_px=3.0, shot_noise=False, read_noise_e=0.0, adc_bits=16)
    rad = _flat(0.0, p, (101, 101))
    rad[50, 50] = 5 * 10000.0 / p.electrons_per_unit(5e-5)  # five full wells in one pixel
    e = raw_codes(p, rad, 5e-5, np.random.default_rng(5), line_axis=0).astype(float) / (p.max_code / p.full_well_e)
    assert e[50, 50] == pytest.approx(10000.0, rel=1e-3)
    assert e[51, 50] > 1000 and e[49, 50] > 1000  # spilled along the column (across readout rows)
    assert e[50, 51] == 0 and e[50, 49] == 0
    # Half of the 4 full wells above saturation spills (the rest is drained), minus what clips.
    assert e.sum() - 10000.0 == pytest.approx(0.5 * 40000.0, rel=0.05)


# -- colour --------------------------------------------------------------------------------

SITES = {"RGGB": (0, 0), "BGGR": (1, 1), "GRBG": (0, 1), "GBRG": (1, 0)}


@pytest.mark.parametrize("order", sorted(SITES))
def test_bayer_sites(paper_scene, order):
    """A pure red light lands on the red sites only: (row, col) parity (0,0) for RGGB, (1,1) BGGR,
    (0,1) GRBG, (1,0) GBRG, by the patterns' definitions."""
    cam = small_camera(paper_scene, 120, 90, 160.0)
    leds = tuple(dataclasses.replace(led, luminaire=Luminaire(color_rgb=(1.0, 0.0, 0.0))) for led in paper_scene.leds)
    scene = paper_scene.replace(camera=cam, leds=leds, ambient=dataclasses.replace(paper_scene.ambient, radiance=0.0),
                                sensor=dataclasses.replace(paper_scene.sensor, cfa=order, output="raw", shot_noise=False,
                                                           read_noise_e=0.0, adc_bits=12))
    fr = v.FrameRenderer(scene)
    b = fr.bases(v.Pose.from_degrees(0, 0, 0.5, 0), seed=1)
    raw = fr.frame(b, seed=1).codes
    dy, dx = SITES[order]
    red = np.zeros_like(raw, bool)
    red[dy::2, dx::2] = True
    assert raw[red].max() > 1000
    assert raw[~red].max() == 0


def test_demosaic_and_white_balance(paper_scene):
    """A light of linear colour (1, 0.8, 0.4) reads B/G = 0.5 and R/G = 1.25 after demosaicing
    (linear output); fixed white-balance gains (0.8, 1, 2) make it grey; grey world too."""
    cam = small_camera(paper_scene, 160, 120, 200.0)
    # Steadily on: a stripe edge between a red-site row and a blue-site row would tint the demosaiced
    # colour (as in real photos); here the colour itself is under test.
    leds = tuple(dataclasses.replace(led, luminaire=Luminaire(color_rgb=(1.0, 0.8, 0.4)),
                                     profile=v.LedProfile(led.id, 3000.0, 1.0)) for led in paper_scene.leds)
    base = dataclasses.replace(paper_scene.sensor, cfa="RGGB", output="rgb", shot_noise=False, read_noise_e=0.0,
                               adc_bits=12)
    pose = v.Pose.from_degrees(0, 0, 0.5, 0)
    results = {}
    for name, kw in {"plain": {}, "fixed": dict(white_balance_rgb=(0.8, 1.0, 2.0)),
                     "grey_world": dict(auto_white_balance=True)}.items():
        scene = paper_scene.replace(camera=cam, leds=leds, sensor=dataclasses.replace(base, **kw),
                                    ambient=dataclasses.replace(paper_scene.ambient, radiance=0.0))
        fr = v.FrameRenderer(scene)
        b = fr.bases(pose, seed=1)
        img = fr.frame(b, seed=1, phases={1: 0.0, 2: 0.0}).codes.astype(float)
        core = cv2.erode((b.bases[1] > 0.99).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        core &= img[..., 1] > 50
        bgr = img[core].mean(axis=0)
        results[name] = bgr
    B, G, R = results["plain"]
    assert B / G == pytest.approx(0.5, rel=0.02) and R / G == pytest.approx(1.25, rel=0.02)
    B, G, R = results["fixed"]
    assert B / G == pytest.approx(1.0, rel=0.02) and R / G == pytest.approx(1.0, rel=0.02)
    B, G, R = results["grey_world"]
    assert B / G == pytest.approx(1.0, rel=0.05) and R / G == pytest.approx(1.0, rel=0.05)


def test_spectrum_through_the_response(paper_scene):
    """A narrow-band light at 600 nm (the default red band's peak) excites red far more than blue."""
    s = dataclasses.replace(paper_scene.sensor, cfa="RGGB", output="rgb")
    g = s.channel_gains(spectrum=((590e-9, 0.0), (600e-9, 1.0), (610e-9, 0.0)))
    # Default bands: G (535 nm, sigma 40 nm) passes exp(-0.5 (65/40)^2) = 0.27 of red's peak at 600 nm.
    assert g[1] / g[0] == pytest.approx(math.exp(-0.5 * (65 / 40) ** 2), rel=0.05) and g[0] > 1000 * g[2]
    assert g.mean() == pytest.approx(1.0)
    m = dataclasses.replace(s, response_rgb=((1.0, 0.2, 0.0), (0.1, 1.0, 0.1), (0.0, 0.2, 1.0)))
    assert np.allclose(m.channel_gains((1.0, 0.0, 0.0)), [1.0, 0.1, 0.0])


def test_jpeg_output(paper_scene, tmp_path):
    cam = small_camera(paper_scene, 160, 120, 200.0)
    scene = paper_scene.replace(camera=cam, sensor=dataclasses.replace(paper_scene.sensor, cfa="RGGB", output="rgb",
                                                                       jpeg_quality=70, gamma=2.2))
    fr = v.FrameRenderer(scene)
    f = fr.frame(fr.bases(v.Pose.from_degrees(0, 0, 0.3, 0), seed=1), seed=1)
    paths = f.save(tmp_path)
    data = paths["jpg"].read_bytes()
    assert data[:2] == b"\xff\xd8"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(decoded, f.codes) and f.codes.shape == (120, 160, 3)
    assert f.labels["output"]["format"] == "jpeg"
    # Lower quality, smaller file.
    small = dataclasses.replace(scene.sensor, jpeg_quality=10)
    fr2 = v.FrameRenderer(scene.replace(sensor=small))
    f2 = fr2.frame(fr2.bases(v.Pose.from_degrees(0, 0, 0.3, 0), seed=1), seed=1)
    assert len(f2.encoded) < len(data)


def test_grey_output_stays_the_default(paper_scene, paper_renderer):
    f = paper_renderer.frame(paper_renderer.bases(v.Pose.from_degrees(0, 0, 0, 0), seed=1), seed=1)
    assert f.codes.ndim == 2 and f.codes.dtype == np.uint8
    assert f.labels["output"]["kind"] == "grey" and f.labels["output"]["format"] == "png"


def test_auto_exposure_hits_its_target(paper_scene):
    """The chosen exposure puts the metered percentile of the signal at the target fill (2 %)."""
    cam = small_camera(paper_scene, 160, 120, 200.0)
    s = dataclasses.replace(paper_scene.sensor, auto_exposure=True, auto_exposure_target=0.5,
                            auto_exposure_percentile=99.5, shot_noise=False, read_noise_e=0.0, adc_bits=16)
    scene = paper_scene.replace(camera=cam, sensor=s)
    fr = v.FrameRenderer(scene)
    b = fr.bases(v.Pose.from_degrees(0, 0, 0.4, 0), seed=1)
    f = fr.frame(b, seed=1, phases={1: 0.0, 2: 0.0})
    T = f.labels["camera"]["exposure_s"]
    assert T == f.labels["auto_exposure"]["exposure_s"] and T != cam.exposure_s
    lin = fr.linear_frame(b, {1: 0.0, 2: 0.0}, T)
    e = lin * s.electrons_per_unit(T)
    sample = np.sort(e[::3, ::3].ravel())  # the meter reads every third pixel, nearest-rank percentile
    assert sample[round(0.995 * (sample.size - 1))] == pytest.approx(0.5 * s.full_well_e, rel=0.02)
    assert f.labels["auto_exposure"]["steps"] >= 1


def test_processing_refuses_nothing_silently():
    p = _sensor(cfa="RGGB", output="rgb", gamma=2.2, black_level=40.0)
    raw = np.full((8, 8), 40, np.uint16)
    img, _ = process(p, raw)
    assert img.shape == (8, 8, 3) and img.max() == 0  # black level subtracted before the tone curve


@pytest.mark.parametrize("curve", ["srgb", "gamma"])
def test_tone_curves(curve):
    """Grey output through the sRGB curve (IEC 61966-2-1, by hand) or a 2.2 power law."""
    p = _sensor(tone_curve=curve, gamma=2.2 if curve == "gamma" else 1.0, adc_bits=16)
    lin = np.array([0.001, 0.002, 0.01, 0.2, 0.7])
    raw = np.rint(lin * p.max_code).astype(np.uint16).reshape(1, -1)
    out, _ = process(p, raw)
    x = raw[0] / p.max_code
    if curve == "srgb":
        want = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    else:
        want = x ** (1 / 2.2)
    assert np.abs(out[0] / p.max_code - want).max() < 1.5 / p.max_code
