"""LED-look measurements, the profile fit's methods, camera-file imaging, and the sim-vs-real report.

- ``vlp_sim.study.led_look`` on synthetic profiles with known answers (contrast,
  duty, edge width, radial ratio, colour);
- ``scripts/fit_luxapose_profiles.py``'s methods on synthetic data made with known
  parameters (JPEG quality, sRGB inverse, read noise, stripe timing, the profile
  forward model);
- a camera file's ``[optics]`` and ``[imaging]`` tables reach a scene, and the
  scene's ``[sensor]`` overrides them; bad keys name the file and key;
- the report's quantities on a render against itself (gap 0) and against a
  render that differs in a known way;
- on the development photos (skipped, saying why, when absent): the measured
  quantities lie where the photos' README puts them, and the fitted scenes
  render within the tolerance for the quantities the report says pass.
"""
from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.errors import ConfigError, VlpSimError
from vlp_sim.sim.led import LedProfile
from vlp_sim.study import led_look as L
from vlp_sim.study import sim_vs_real as S

from helpers import ROOT, small_camera
from test_real_photos import LUX, needs_photos

TR = 2.103491796381994e-05   # the Lumia's row time (s)


def _fit_module():
    spec = importlib.util.spec_from_file_location("fit_luxapose_profiles", ROOT / "scripts" /
                                                  "fit_luxapose_profiles.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("fit_luxapose_profiles", mod)
    spec.loader.exec_module(mod)
    return mod


F = _fit_module()


# -- measurements on profiles with known answers ------------------------------------------

def _square(n, period, duty, lo, hi, phase=0.0):
    x = (np.arange(n) + phase) % period
    return np.where(x < duty * period, hi, lo).astype(np.float32)


def test_contrast_of_a_square_wave():
    p = _square(120, 12.0, 0.5, 10.0, 90.0)
    assert L.stripe_contrast(p, 12.0) == pytest.approx(0.8, abs=1e-6)


@pytest.mark.parametrize("duty", [0.3, 0.5, 0.7])
def test_duty_of_a_square_wave(duty):
    p = _square(240, 20.0, duty, 0.0, 200.0)
    assert L.duty(p, 20.0) == pytest.approx(duty, abs=0.04)


def test_edge_width_of_a_linear_ramp():
    # A trapezoid wave whose edges rise linearly over w px: 10-90 % is 0.8 w.
    w, P = 5.0, 24.0
    x = np.arange(400, dtype=float) % P
    up = np.clip(x / w, 0, 1)
    down = np.clip((P / 2 + w - x) / w, 0, 1)
    p = (200 * np.minimum(up, down)).astype(np.float32)
    assert L.edge_width(p, P) == pytest.approx(0.8 * w, abs=0.1)


def test_radial_ratio_of_a_flat_disc_and_of_a_bulb():
    n, R, P = 301, 60.0, 10.0
    y, x = np.indices((n, n))
    r = np.hypot(x - 150, y - 150)
    disc = np.where(r <= R, 200.0, 0.0).astype(np.float32)
    sig = L.blur_sigma_px(P)
    # Blurred disc: 50 % contour near R, 10 % near R + 1.28 sigma.
    assert L.radial_ratio(disc, P) == pytest.approx((R / (R + 1.2816 * sig)) ** 2, abs=0.02)
    bulb = (200.0 * np.exp(-r / 12.0)).astype(np.float32)
    # exp(-r / a) (blur aside): 50 % at a ln 2, 10 % at a ln 10: ratio (ln 2 / ln 10)^2 = 0.09.
    assert L.radial_ratio(bulb, 2.0) == pytest.approx((math.log(2) / math.log(10)) ** 2, abs=0.02)


def test_colour_ratios_and_grey_input():
    img = np.zeros((20, 20, 3), np.uint8)
    img[5:15, 5:15] = (50, 100, 150)   # BGR
    rg, bg = L.colour_ratios(img)
    assert rg == pytest.approx(1.5) and bg == pytest.approx(0.5)
    assert all(math.isnan(q) for q in L.colour_ratios(img[..., 0]))


def test_measure_crop_refuses_a_bad_period():
    with pytest.raises(ValueError, match="period_px"):
        L.measure_crop(np.zeros((10, 10), np.uint8), (5, 5), 0.5, "columns")
    with pytest.raises(ValueError, match="readout_axis"):
        L.lines_along_x(np.zeros((3, 3)), "diagonal")


def test_crop_pads_outside_the_image():
    img = np.arange(100, dtype=np.uint8).reshape(10, 10)
    c, cen = L.crop(img, (0.0, 0.0), 3)
    assert c.shape == (7, 7) and cen == (3.0, 3.0)
    assert c[3, 3] == img[0, 0] and c[0, 0] == 0


# -- the fit's methods ------------------------------------------------------------------------

@pytest.mark.parametrize("quality", [60, 80, 95])
def test_jpeg_quality_from_the_quantisation_table(tmp_path, quality):
    img = (np.random.default_rng(1).random((64, 64, 3)) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    p = tmp_path / "x.jpg"
    p.write_bytes(buf.tobytes())
    assert F.jpeg_quality(p) == quality
    (tmp_path / "y.jpg").write_bytes(b"\xff\xd8\xff\xd9")
    assert F.jpeg_quality(tmp_path / "y.jpg") is None


def test_srgb_inverse_is_the_inverse():
    lin = np.linspace(0, 1, 101)
    assert np.allclose(F.srgb_linear(F.srgb_codes(lin)), lin, atol=3e-3)


def test_read_noise_fit_recovers_a_simulated_value():
    from vlp_sim.sim.sensor import SensorParams

    sensor = SensorParams(cfa="RGGB", output="rgb", adc_bits=10, black_level=64.0, tone_curve="srgb",
                            jpeg_quality=95)
    target = F.simulated_dark_std(sensor, 12.0, seed=3)
    assert F.fit_read_noise(sensor, target) == pytest.approx(12.0, rel=0.15)


@pytest.mark.parametrize("duty,exposure_lines", [(0.45, 2.0), (0.35, 3.0)])
def test_stripe_timing_recovers_duty_and_exposure(duty, exposure_lines):
    f = 4000.0
    P = 1.0 / (f * TR)
    n = 161
    x = np.arange(n)
    w = LedProfile(1, f, duty).row_weights(x * TR + 1e-5, exposure_lines * TR)
    y, xx = np.indices((n, n))
    face = np.where(np.hypot(xx - 80, y - 80) < 60, 0.5, 0.0)
    codes = np.rint(F.srgb_codes(face * w[None, :])).astype(np.uint8)
    img = np.dstack([codes] * 3)
    led = {"center_px": [80.0, 80.0], "period_px": P}
    t = F.stripe_timing(img, led, "columns", TR, 80)
    assert t["duty"] == pytest.approx(duty, abs=0.03)
    assert t["exposure_lines"] == pytest.approx(exposure_lines, abs=0.3)
    assert t["frequency_hz"] == pytest.approx(f, rel=0.005)


def test_profile_fit_recovers_a_synthetic_bulb():
    from vlp_sim.sim.luminaire import Luminaire
    from vlp_sim.sim.optics import Optics

    lum = Luminaire(profile="peaked", peak_sigma=0.35, peak_exponent=1.5, edge_level=0.0)
    optics = Optics(psf_sigma_px=1.0, bloom_fraction=0.05, bloom_sigma_px=8.0)
    colour = (1.0, 1.0, 1.0)
    samples = []
    for R, rad in ((30.0, 2.0), (25.0, 3.0)):
        half = 50
        y, x = np.indices((2 * half + 1, 2 * half + 1))
        s = {"dx": (x - half).ravel().astype(np.float32)[::3], "dy": (y - half).ravel().astype(np.float32)[::3],
             "half": half, "face_radius_px": R}
        s["code"] = F.predicted_codes(lum, optics, rad, colour, s).astype(np.float32)
        samples.append(s)
    fit = F.fit_scene(samples, colour, optics, glow=False)
    assert fit["rms_codes"] < 1.0
    assert fit["peak_sigma"] == pytest.approx(0.35, rel=0.1)
    assert fit["radiance_fill"] == pytest.approx([2.0, 3.0], rel=0.1)


def test_glow_profile_table_follows_its_formula():
    from vlp_sim.sim.luminaire import profile_value

    lum = F.profile_luminaire(0.3, 2.0, 0.1, 0.4)
    rho = np.array([0.0, 0.2, 0.5, 1.0])
    want = 0.9 * np.exp(-0.5 * (rho / 0.3) ** 2) + 0.1 * np.exp(-rho / 0.4)
    assert lum.profile == "table"
    assert np.allclose(profile_value(lum, rho), want, rtol=1e-6)
    assert F.profile_luminaire(0.3, 2.0, 0.0, 0.4).profile == "peaked"


def test_analog_gain_scales_codes_and_clips_at_the_adc(tmp_path):
    from vlp_sim.config import Section
    from vlp_sim.seeds import frame_rng
    from vlp_sim.sim.sensor import SensorParams, load_sensor, raw_codes

    p = SensorParams(adc_bits=12, shot_noise=False, read_noise_e=0.0, reference_exposure_s=1.0)
    img = np.full((4, 4), 0.2, np.float32)
    one = raw_codes(p, img, 1.0, frame_rng(0, 0)).astype(float)
    eight = raw_codes(SensorParams(**{**p.__dict__, "analog_gain": 8.0}), img, 1.0, frame_rng(0, 0)).astype(float)
    # 0.2 x 0.8 of full well = 655 codes of 4095; 8 x that clips at the ADC's top code.
    assert np.allclose(one, round(0.16 * 4095)) and np.all(eight == 4095)
    two = raw_codes(SensorParams(**{**p.__dict__, "analog_gain": 2.0}), img, 1.0, frame_rng(0, 0)).astype(float)
    assert np.allclose(two, round(0.32 * 4095))
    with pytest.raises(ConfigError, match="analog_gain"):
        load_sensor(Section({"analog_gain": 0.0}, tmp_path / "s.toml"))


def test_photo_iso_reads_exif(tmp_path):
    from PIL import Image

    im = Image.fromarray(np.zeros((8, 8, 3), np.uint8))
    exif = Image.Exif()
    exif.get_ifd(0x8769)[34855] = 400
    im.save(tmp_path / "a.jpg", exif=exif)
    im.save(tmp_path / "b.jpg")
    assert v.io.photo_iso(tmp_path / "a.jpg") == 400.0
    assert v.io.photo_iso(tmp_path / "b.jpg") is None
    assert v.io.photo_iso(tmp_path / "missing.jpg") is None


def test_marked_blocks_are_replaced_not_repeated():
    text = "a = 1\n[room]\nb = 2\n"
    block = F._block(["[luminaires.x]", "p = 1"])
    once = F.replace_block(text, block, before="[room]")
    twice = F.replace_block(once, F._block(["[luminaires.x]", "p = 2"]), before="[room]")
    assert once.index("[luminaires.x]") < once.index("[room]")
    assert twice.count(F.MARK) == 1 and "p = 2" in twice and "p = 1" not in twice
    leds = "[[leds]]\nid = 3   # x\npos = 1\n"
    put = F.set_led_keys(F.set_led_keys(leds, {3: {"radiance": "2"}}), {3: {"radiance": "5"}})
    assert put.count("radiance =") == 1 and "radiance = 5" in put


# -- camera files: [optics] and [imaging] --------------------------------------------------

def _camera_file(tmp_path, extra: str) -> Path:
    src = (ROOT / "cameras" / "lumia_1020.toml").read_text()
    src = src.split(F.MARK)[0]
    p = tmp_path / "cam.toml"
    p.write_text(src + extra)
    return p


def test_camera_file_imaging_and_optics_reach_a_scene(tmp_path):
    cam = _camera_file(tmp_path, '[optics]\npsf_sigma_px = 1.5\n[imaging]\ncfa = "RGGB"\ntone_curve = "srgb"\n'
                                 'jpeg_quality = 90\n')
    cf = v.load_camera_file(cam)
    assert cf.camera.optics.psf_sigma_px == 1.5
    assert cf.imaging.tone_curve == "srgb" and cf.imaging.jpeg_quality == 90
    scene_text = (ROOT / "scenes" / "luxapose_test_rig.toml").read_text()
    scene_text = scene_text.replace('model = "lumia_1020"', f'model = "{cam}"')
    scene_text = scene_text.replace('codebook = "luxapose_test_rig"',
                                    f'codebook = "{ROOT / "led_profiles" / "luxapose_test_rig.toml"}"')
    sp = tmp_path / "scene.toml"
    sp.write_text(scene_text)
    s = v.load_scene(sp)
    assert s.sensor.jpeg_quality == 90 and s.sensor.output == "rgb" and s.camera.optics.psf_sigma_px == 1.5
    sp.write_text(scene_text + "\n[sensor]\njpeg_quality = 70\n")
    s = v.load_scene(sp)
    assert s.sensor.jpeg_quality == 70 and s.sensor.tone_curve == "srgb"


def test_camera_file_bad_imaging_key_names_file_and_key(tmp_path):
    cam = _camera_file(tmp_path, "[imaging]\njpeg_quality = 300\n")
    with pytest.raises(ConfigError, match=r"cam\.toml.*jpeg_quality"):
        v.load_camera_file(cam)
    cam = _camera_file(tmp_path, "[optics]\nbloom_fraction = 0.1\n")
    with pytest.raises(ConfigError, match="bloom_sigma_px"):
        v.load_camera_file(cam)


# -- the report's quantities on renders ------------------------------------------------------

@pytest.fixture(scope="module")
def small_rig_frames():
    """Two renders of the test rig on a small sensor: as fitted, and with the LEDs' duty halved."""
    from helpers import with_profiles

    scene = v.load_scene(ROOT / "scenes" / "luxapose_test_rig.toml")
    cam = small_camera(scene, 320, 240, fx=2400.0).replace(rolling_axis="columns")
    scene = scene.replace(camera=cam)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.3, 0.0)
    fr = v.FrameRenderer(scene)
    a = fr.frame(fr.bases(pose)).codes
    half_duty = with_profiles(scene, {led.id: (led.profile.frequency_hz, 0.25) for led in scene.leds})
    fr2 = v.FrameRenderer(half_duty)
    b = fr2.frame(fr2.bases(pose)).codes
    c = cam.project(np.array([scene.leds[4].position_m]), pose)[0]
    per = 1.0 / (scene.leds[4].profile.frequency_hz * cam.row_time_s)
    return a, b, c, per


def test_report_quantities_of_a_render_against_itself_are_equal(small_rig_frames):
    a, _, c, per = small_rig_frames
    ca, cc = L.crop(a, c, 40)
    m = S.compare(ca, ca.copy(), cc, per, "columns")
    finite = [g for g in m["gap"].values() if math.isfinite(g)]
    assert len(finite) >= 4 and max(finite) == 0.0


def test_report_quantities_see_a_known_difference(small_rig_frames):
    a, b, c, per = small_rig_frames
    ca, cc = L.crop(a, c, 40)
    cb, _ = L.crop(b, c, 40)
    m = S.compare(ca, cb, cc, per, "columns")
    # A quarter duty instead of a half: a shorter bright phase.
    assert m["render"]["duty"] < m["real"]["duty"] - 0.1
    assert m["gap"]["duty"] > 0.15


def test_phase_of_follows_a_shift():
    P = 12.0
    p = _square(240, P, 0.5, 0, 100)
    q = _square(240, P, 0.5, 0, 100, phase=3.0)
    d = (S.phase_of(q, P) - S.phase_of(p, P)) % (2 * math.pi)
    assert d == pytest.approx(2 * math.pi * 3.0 / P, abs=0.05)


def test_config_errors_and_missing_photos(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('kind = "sim_vs_real"\n')
    with pytest.raises(ConfigError, match="photos"):
        S.load_sim_vs_real(p)
    p.write_text('kind = "sim_vs_real"\ntolerance = -1\n[[photos]]\nfile = "a.jpg"\nscene = "luxapose_test_rig"\n')
    with pytest.raises(ConfigError, match="tolerance"):
        S.load_sim_vs_real(p)
    p.write_text('kind = "sim_vs_real"\nreference_iso = 0\n[[photos]]\nfile = "a.jpg"\nscene = "luxapose_test_rig"\n')
    with pytest.raises(ConfigError, match=r"x\.toml.*reference_iso"):
        S.load_sim_vs_real(p)
    p.write_text(f'kind = "sim_vs_real"\nphoto_root = "{tmp_path}"\n[[photos]]\nfile = "a.jpg"\n'
                 'scene = "luxapose_test_rig"\n[causes.luxapose_test_rig]\nduty = "why"\n')
    cfg = S.load_sim_vs_real(p)
    assert cfg.causes == {"luxapose_test_rig": {"duty": "why"}}
    with pytest.raises(VlpSimError, match="not found"):
        S.run_sim_vs_real(cfg, tmp_path / "out")


# -- real photos ------------------------------------------------------------------------------

@needs_photos
def test_real_rig_bulbs_measure_as_the_readme_says():
    scene = v.load_scene(ROOT / "scenes" / "luxapose_test_rig.toml")
    img = v.read_image(LUX / "2014-02-27--18-16-34-97.jpg")
    fix, leds = L.photo_leds(img, scene)
    assert fix["status"] == "ok" and len(leds) == 4
    for led in leds:
        c, cc = L.crop(img, led["center_px"], S.crop_half(led))
        m = L.measure_crop(c, cc, led["period_px"], "columns")
        # README: 0.25-0.31 on the real bulbs (blur 20 px; here 0.6 periods), far from a flat disc's 0.56.
        assert 0.2 < m["radial_ratio"] < 0.35
        assert m["stripe_contrast"] > 0.9
        # The bulbs' glow is cyan: less red than green.
        assert m["colour_r_g"] < 0.85


@needs_photos
@pytest.mark.slow
def test_sim_vs_real_on_one_photo(tmp_path):
    cfg_text = (ROOT / "experiments" / "sim_vs_real.toml").read_text().split("[[photos]]")[0]
    p = tmp_path / "svr.toml"
    p.write_text(cfg_text.replace('photo_root = "../../shared/realdata"', f'photo_root = "{LUX.parent}"') +
                 '[[photos]]\nfile = "luxapose/2014-02-27--18-16-34-97.jpg"\n'
                 f'scene = "{ROOT / "scenes" / "luxapose_test_rig.toml"}"\n')
    s = S.run_sim_vs_real(S.load_sim_vs_real(p), tmp_path / "out")
    qs = s["scenes"]["luxapose_test_rig"]
    assert qs["radial_ratio"]["pass"] and qs["stripe_contrast"]["pass"]
    assert len(list((tmp_path / "out" / "crops").glob("*.png"))) == 4
