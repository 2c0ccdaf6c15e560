"""Scene files: the paper's rig loads as Table 1 says; broken files fail with one clear line."""
from __future__ import annotations

import re

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.cli import main


def test_paper_rig_matches_table_1(paper_scene):
    cam = paper_scene.camera
    assert (cam.width, cam.height) == (2048, 1536)
    assert cam.fx == pytest.approx(3e-3 / 3.2e-6)  # f / pixel pitch = 937.5 px
    assert (cam.cx, cam.cy) == (1023.5, 767.5)
    assert cam.exposure_s == 5e-5 and cam.row_time_s == 2e-5
    assert paper_scene.room.size_m[:2] == (0.8, 0.8)
    pos = {led.id: tuple(led.position_m) for led in paper_scene.leds}
    assert pos == {1: (-0.33, -0.33, 2.0), 2: (0.33, 0.33, 2.2)}
    assert all(led.diameter_m == 0.10 for led in paper_scene.leds)
    assert "camera.pixel_pitch_m" in paper_scene.assumed and "camera.row_time_s" in paper_scene.assumed
    assert paper_scene.room.height > 2.2  # LED 2 hangs above the nominal 2 m frame


def _edit(path, old, new, count=1):
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))


BROKEN = [
    # (edit in the scene file, key the message must name)
    ("width = 2048\n", "", "camera.width"),
    ("width = 2048\n", 'width = "wide"\n', "camera.width"),
    ("position_m = [0.33, 0.33, 2.20]", "position_m = [0.33, 0.33, 2.60]", "leds[1].position_m"),
    ("position_m = [0.33, 0.33, 2.20]", "position_m = [0.55, 0.33, 2.20]", "leds[1].position_m"),
    ("position_m = [0.0, 0.0, 0.0]", "position_m = [0.0, 0.0, 2.1]", "camera.pose.position_m"),
    ("exposure_s = 5.0e-5", "exposure_sec = 5.0e-5", "camera.exposure_s"),
    ("[ambient]", "[ambient]\nradiance_w = 1.0", "ambient.radiance_w"),
    ("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]", "diameter_m = -0.1\n\n[[leds]]",
     "leds[0].diameter_m"),
    ("[room]", "[room\n", ""),
]


@pytest.mark.parametrize("old,new,key", BROKEN)
def test_broken_scene_exits_with_one_line(scene_copy, tmp_path, capsys, old, new, key):
    _edit(scene_copy, old, new)
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(scene_copy), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    assert len(err) == 1, err
    assert str(scene_copy) in err[0]
    if key:
        assert f": {key}:" in err[0], err[0]
    assert not out.exists()


def test_unknown_key_suggests_the_right_one(scene_copy, capsys):
    _edit(scene_copy, "exposure_s = 5.0e-5", "exposure_sec = 5.0e-5")
    with pytest.raises(v.ConfigError, match=r"exposure_s: missing required key \(found 'exposure_sec': a typo\?\)"):
        v.load_scene(scene_copy)
    _edit(scene_copy, "exposure_sec = 5.0e-5", "exposure_s = 5.0e-5\nexposur_time = 1")
    with pytest.raises(v.ConfigError, match=r"camera.exposur_time: unknown key \(did you mean 'exposure_s'\?\)"):
        v.load_scene(scene_copy)


def test_pwm_period_shorter_than_two_rows(scene_copy, tmp_path, capsys):
    # 30 kHz -> period 33 us, under two 20 us rows: no stripes possible.
    _edit(scene_copy.parent.parent / "led_profiles" / "paper_rig.toml", "frequency_hz = 3000.0", "frequency_hz = 30000.0")
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(scene_copy), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1
    assert "paper_rig.toml: profile[1].frequency_hz:" in err[0] and "two rows" in err[0]
    assert not out.exists()


def test_missing_codebook_names_key(scene_copy, capsys):
    _edit(scene_copy, 'codebook = "../led_profiles/paper_rig.toml"', 'codebook = "../led_profiles/nope.toml"')
    with pytest.raises(v.ConfigError, match=r"codebook: file not found"):
        v.load_scene(scene_copy)


@pytest.mark.parametrize("pose,msg", [
    ("0,0,2.5,0", "camera height"),
    ("0.9,0,0,0", "outside the room"),
    ("0,0,x,0", "comma-separated"),
    ("0,0,0", "4 comma-separated"),
    ("nan,0,0,0", "finite"),
])
def test_bad_pose_on_command_line(tmp_path, capsys, pose, msg):
    from helpers import PAPER_SCENE
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(PAPER_SCENE), "--pose", pose, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_negative_coordinates_and_relative_out(tmp_path, monkeypatch, capsys):
    """`--pose -0.3,0.1,0,90` (a value that starts with '-') and a relative --out work."""
    from helpers import PAPER_SCENE
    import json
    monkeypatch.chdir(tmp_path)
    rc = main(["render", "--scene", str(PAPER_SCENE), "--pose", "-0.3,0.1,0,90", "--tilt", "-2,1.5",
               "--seed", "4", "--out", "rel/out"])
    assert rc == 0
    labels = json.loads((tmp_path / "rel/out/labels.json").read_text())
    assert labels["pose"]["position_m"] == [-0.3, 0.1, 0.0]
    assert labels["pose"]["yaw_deg"] == pytest.approx(90.0)
    assert labels["pose"]["roll_deg"] == pytest.approx(-2.0) and labels["pose"]["pitch_deg"] == pytest.approx(1.5)
    assert labels["seed"] == 4
    assert set(labels["versions"]) >= {"vlp_sim", "mitsuba", "drjit"}
    for led in labels["leds"]:
        assert {"id", "position_m", "diameter_m", "pixel", "bbox", "visible", "frequency_hz", "duty",
                "phase_s", "stripe_period_rows"} <= set(led)
    assert (tmp_path / "rel/out/frame.png").stat().st_size > 0
    assert re.search(r"wrote .*frame\.png", capsys.readouterr().err)


def test_codebook_validation(tmp_path):
    p = tmp_path / "cb.toml"
    p.write_text('name = "x"\n[[profile]]\nid = 1\nfrequency_hz = 1000.0\nduty = 1.5\n')
    with pytest.raises(v.ConfigError, match=r"profile\[0\]\.duty: expected a value <= 1"):
        v.load_codebook(p)
    p.write_text('name = "x"\n[[profile]]\nid = 1\nfrequency_hz = 1000.0\ncodeword = "10x1"\n')
    with pytest.raises(v.ConfigError, match=r"codeword"):
        v.load_codebook(p)


def test_manchester_drive_on_time():
    """A Manchester codeword is on exactly half the time, and F(t) is its running integral."""
    prof = v.LedProfile(7, 1000.0, 0.5, codeword="1101")
    t = np.linspace(0, 3e-3, 30001)
    s = prof.state(t)
    F = prof.on_time(t)
    assert F[-1] == pytest.approx(1.5e-3, rel=1e-9)
    assert np.allclose(np.cumsum(s)[:-1] * (t[1] - t[0]), F[1:], atol=2e-7)


# -- new keys: every one validated where it is read, before anything is rendered ---------------

_RIG_END = "window_margin_px = 16\n"

NEW_BROKEN = [
    # (text appended to the scene, or (old, new) edit; key the one-line message must name; words it must say)
    ("[camera.optics]\npsf_sigma_px = 300.0\n", "camera.optics.psf_sigma_px", "wider than"),
    ("[camera.optics]\npsf_sigma_px = -1.0\n", "camera.optics.psf_sigma_px", ">= 0"),
    ("[camera.optics]\nbloom_fraction = 0.2\n", "camera.optics.bloom_sigma_px", "needs"),
    ("[camera.optics]\nglare_fraction = 0.6\nglare_sigma_px = 50.0\nbloom_fraction = 0.5\nbloom_sigma_px = 3.0\n",
     "camera.optics.glare_fraction", "< 1"),
    ("[camera.optics]\nf_number = 2.0\n", "camera.optics.focus_distance_m", "focus distance"),
    ("[camera.optics]\nf_number = 2.0\nfocus_distance_m = 0.002\n", "camera.optics.focus_distance_m", "focal length"),
    ("[camera.optics]\nvignetting_deg = [0, 30]\nvignetting_value = [1.0]\n", "camera.optics.vignetting_value",
     "as many"),
    ("[camera.motion]\nangular_velocity_deg_s = [0, 0]\n", "camera.motion.angular_velocity_deg_s", "3 numbers"),
    ("[camera.motion]\nvelocity_m_s = [0, 0, 500]\n", "camera.motion.velocity_m_s", "<= 100"),
    (("adc_bits = 8\n", "adc_bits = 8\njpeg_quality = 101\n"), "sensor.jpeg_quality", "1-100"),
    (("adc_bits = 8\n", "adc_bits = 8\njpeg_quality = 0.5\n"), "sensor.jpeg_quality", "integer"),
    (("adc_bits = 8\n", "adc_bits = 8\ncfa = \"RGBG\"\n"), "sensor.cfa", "RGGB"),
    (("adc_bits = 8\n", "adc_bits = 8\noutput = \"raw\"\n"), "sensor.output", "colour filter"),
    (("adc_bits = 8\ngamma = 1.0\n", "adc_bits = 12\ncfa = \"RGGB\"\noutput = \"raw\"\ngamma = 2.2\n"), "sensor.gamma",
     "linear"),
    (("adc_bits = 8\n", "adc_bits = 12\ncfa = \"BGGR\"\noutput = \"raw\"\njpeg_quality = 90\n"), "sensor.jpeg_quality",
     "8 bits"),
    (("adc_bits = 8\n", "adc_bits = 8\nblack_level = 200\n"), "sensor.black_level", "<="),
    (("adc_bits = 8\n", "adc_bits = 8\nprnu = 2\n"), "sensor.prnu", "<= 0.5"),
    (("adc_bits = 8\n", "adc_bits = 8\nresponse_rgb = [[1, 0], [0, 1]]\n"), "sensor.response_rgb", "3 x 3"),
    (("adc_bits = 8\n", "adc_bits = 8\nwhite_balance_rgb = [1, 0, 1]\n"), "sensor.white_balance_rgb", "> 0"),
    (("adc_bits = 8\n", "adc_bits = 8\nauto_exposure_range_s = [1e-3, 1e-5]\n"), "sensor.auto_exposure_range_s",
     "low <= high"),
    (("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]\nid = 2",
      "diameter_m = 0.10\nrise_time_s = -1e-6\n\n[[leds]]\nid = 2"), "leds[0].rise_time_s", ">= 0.0"),
    (("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]\nid = 2",
      "diameter_m = 0.10\nshape = \"hexagon\"\n\n[[leds]]\nid = 2"), "leds[0].shape", "disc"),
    (("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]\nid = 2",
      "diameter_m = 0.10\nluminaire = \"bulb\"\n\n[[leds]]\nid = 2"), "leds[0].luminaire", "unknown luminaire type"),
    (("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]\nid = 2",
      "diameter_m = 0.10\nprofile = \"table\"\nprofile_radius = [0.1, 1.0]\nprofile_value = [1, 0.5]\n\n[[leds]]\nid = 2"),
     "leds[0].profile_radius", "rho = 0"),
    (("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]\nid = 2",
      "diameter_m = 0.10\ndimming = 0\n\n[[leds]]\nid = 2"), "leds[0].dimming", "> 0.0"),
    ("[[occluders]]\ncenter_m = [0.0, 0.0, 1.0]\nsize_m = [2.0, 0.1, 0.1]\n", "occluders[0].center_m", "inside the room"),
    ("[[occluders]]\nkind = \"sphere\"\ncenter_m = [0.0, 0.0, 1.0]\n", "occluders[0].kind", "box"),
    ("[[occluders]]\ncenter_m = [0.0, 0.0, 0.5]\nsize_m = [0.2, 0.2, 1.0]\n", "camera.pose.position_m", "inside"),
    (("[ambient]", "[ambient]\nflicker_depth = 1.5"), "ambient.flicker_depth", "<= 1"),
    (("[ambient]", "[ambient]\nflicker_waveform = \"square\""), "ambient.flicker_waveform", "sine"),
    (("[render]", "[render]\nsupersample = 0"), "render.supersample", ">= 1"),
    (("[[leds]]\nid = 2\n", "[[leds]]\nid = 1\n"), "leds[1].id", "duplicate LED id"),
    ("[reuse]\nmin_distance_m = 5.0\n[[led_grid]]\norigin_m = [-0.3, 0.3, 2.1]\npitch_m = [0.6, 0.1]\ncount = [2, 1]\n"
     "id_tile = [[1, 2]]\n", "reuse.min_distance_m", "closer than"),
    ("[[led_grid]]\norigin_m = [-0.3, 0.3, 2.1]\npitch_m = [0.6, 0.1]\ncount = [2, 1]\nid_tile = [[7, 2]]\n",
     "led_grid[0].id_tile", "not in codebook"),
]


@pytest.mark.parametrize("change,key,words", NEW_BROKEN, ids=[b[1] + f"#{i}" for i, b in enumerate(NEW_BROKEN)])
def test_new_keys_are_validated_before_rendering(scene_copy, tmp_path, capsys, change, key, words):
    if isinstance(change, tuple):
        _edit(scene_copy, *change)
    else:
        scene_copy.write_text(scene_copy.read_text() + "\n" + change)
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(scene_copy), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(scene_copy) in err[0]
    assert f": {key}:" in err[0], err[0]
    assert words in err[0], err[0]
    assert not out.exists()


@pytest.mark.parametrize("args,msg", [
    (["--exposure", "0"], "--exposure"),
    (["--exposure", "abc"], "--exposure"),
    (["--velocity", "1,2"], "--velocity"),
    (["--angular-velocity", "0,0,99999"], "--angular-velocity"),
    (["--seed", "-1"], "--seed"),
    (["--seed", str(2 ** 64)], "--seed"),
])
def test_bad_render_options(tmp_path, capsys, args, msg):
    from helpers import PAPER_SCENE
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(PAPER_SCENE), *args, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and msg in err[0], err
    assert not out.exists()


def test_luminaire_types_and_grids(tmp_path):
    """A [luminaires.NAME] type, a [[leds]] override of it and a [[led_grid]] load as written."""
    from helpers import ROOT
    text = (ROOT / "scenes" / "paper_rig.toml").read_text().replace('codebook = "paper_rig"',
                                                                     f'codebook = "{ROOT / "led_profiles" / "codebook_12.toml"}"')
    text = text.replace("[[leds]]\nid = 1\n", "[[leds]]\nid = 1\nluminaire = \"bulb\"\nprofile = \"uniform\"\n")
    text += ('\n[luminaires.bulb]\nshape = "ring"\ninner_ratio = 0.3\nprofile = "peaked"\npeak_sigma = 0.2\n'
             'color_rgb = [1.0, 0.9, 0.7]\nrise_time_s = 2e-6\nfall_time_s = 9e-6\ndimming = 0.5\n'
             '\n[[led_grid]]\norigin_m = [-0.3, 0.0, 2.1]\npitch_m = [0.3, 0.2]\ncount = [3, 1]\nid_tile = [[5, 6, 7]]\n'
             'luminaire_pattern = ["bulb", "default"]\n')
    p = tmp_path / "s.toml"
    p.write_text(text)
    s = v.load_scene(p)
    assert len(s.leds) == 5
    a = s.leds[0].luminaire
    assert a.shape == "ring" and a.profile == "uniform" and a.inner_ratio == 0.3 and a.dimming == 0.5
    assert a.response.rise_time_s == 2e-6 and a.response.fall_time_s == 9e-6
    assert [led.id for led in s.leds[2:]] == [5, 6, 7]
    assert [led.luminaire.shape for led in s.leds[2:]] == ["ring", "disc", "ring"]
    assert s.leds[2].luminaire.profile == "peaked"
