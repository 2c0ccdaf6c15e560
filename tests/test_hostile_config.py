"""Hostile configs and overrides: every override meets the scene file's physical checks, in one line.

Covers issue 10 items 2 and 3 for configs: LEDs inside the room after the
(5-sigma truncated) perturbation, exposure that leaves signal, no Poisson
overflow, float64 time resolution, size, sample and frame limits, the
experiment's model following the codebook in use. Each case asserts the exact
refusal (exit 2, one line naming the file and key, nothing written) or, for the
boundary cases, that what is accepted is physically right.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.cli import main
from vlp_sim.data.config import MAX_FRAMES, PERTURB_TRUNCATION, load_dataset_config
from vlp_sim.data.plan import pose_spec
from vlp_sim.errors import ConfigError
from vlp_sim.sim.scene import (MIN_LED_SIGNAL_CODES, TIME_RESOLUTION_FRACTION, check_leds_in_room,
                               max_frame_start_s)
from vlp_sim.study.experiment import load_experiment

from helpers import PAPER_SCENE, ROOT

SMOKE = ROOT / "experiments" / "smoke_dataset.toml"
PAPER_EXP = ROOT / "experiments" / "paper_double_led.toml"


def _write(tmp_path, text: str, name="cfg.toml"):
    p = tmp_path / "cfgs" / name
    p.parent.mkdir(exist_ok=True)
    p.write_text(text.replace('scene = "paper_rig"', f'scene = "{PAPER_SCENE}"'))
    return p


def smoke(tmp_path, append: str = "", **replace):
    text = SMOKE.read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return _write(tmp_path, text + "\n" + append)


# (edit of the smoke dataset config: text appended or {old: new}; key named; words of the message)
DATASET_CASES = [
    # Shared section bounds (one parser, one set of bounds, overrides included).
    ("zero_full_well", "[sensor]\nfull_well_e = 0.0\n", {}, "sensor.full_well_e", "expected a value >= 1"),
    ("zero_gamma", "[sensor]\ngamma = 0.0\n", {}, "sensor.gamma", "expected a value >= 0.1"),
    ("negative_read_noise", "[sensor]\nread_noise_e = -1.0\n", {}, "sensor.read_noise_e", ">= 0"),
    ("bits_9", "[sensor]\nadc_bits = 9\n", {}, "sensor.adc_bits", "expected one of 8, 10"),
    # Exposure that leaves no signal: refused, never a black frame with "visible" LEDs.
    ("black_sensor", "[sensor]\nreference_fill = 1e-6\n", {}, "sensor", "every frame would show it black"),
    ("black_noise", "[sensor]\nread_noise_e = 1e5\n", {}, "sensor", "every frame would show it black"),
    ("black_exposure", "[sensor]\nreference_exposure_s = 5e-5\n",
     {"exposure_s = [4.0e-5, 6.0e-5]": "exposure_s = [1.0e-7, 6.0e-5]"}, "sensor", "shortest exposure 1e-07 s"),
    ("black_full_well", "[sensor]\nfull_well_e = 1e9\nreference_fill = 1e-4\n", {}, "sensor", "black"),
    # Overflow of the noise model (radiance x gain above 1e15 electrons).
    ("overflow_gain", "[sensor]\nreference_radiance = 1e-300\n", {}, "sensor", "more than the 1e+15"),
    # LEDs inside the room, also after the perturbation (5 sigma).
    ("huge_leds", "", {'assign = "random"': 'assign = "random"\ndiameter_m = 5.0'}, "scene",
     "does not fit inside the room"),
    ("perturb_out_of_room", "[perturb]\nled_position_m = 0.01\n", {}, "perturb.led_position_m",
     "when moved by up to 0.05 m"),
    ("perturb_above_ceiling", "[perturb]\nled_position_m = 0.5\n", {}, "perturb.led_position_m", "room"),
    ("perturb_tilt", "[perturb]\ntilt_deg = 9.0\n", {}, "perturb.tilt_deg", "expected a value <= 8"),
    ("perturb_focal", "[perturb]\nfocal_rel = 0.3\n", {}, "perturb.focal_rel", "expected a value <= 0.1"),
    ("perturb_principal_point", "[perturb]\nprincipal_point_px = 60.0\n", {}, "perturb.principal_point_px",
     "off the 640 x 480 sensor"),
    # Time values whose float64 resolution would lose the PWM phase.
    ("frame_start_1e12", "", {"height = 480": "height = 480\nframe_start_s = 1e12"}, "camera.frame_start_s",
     "PWM phase would be lost"),
    ("frame_start_negative", "", {"height = 480": "height = 480\nframe_start_s = -1e9"}, "camera.frame_start_s",
     "PWM phase"),
    # Size, sample and frame limits, stated in the message.
    ("camera_20000", "", {"width = 640": "width = 20000", "height = 480": "height = 20000"}, "camera.width",
     "64 MP"),
    ("camera_wide", "", {"width = 640": "width = 20001"}, "camera.width", "expected a value <= 20000"),
    ("spp_huge", "[render]\nspp_led = 65536\n", {"width = 640": "width = 4000", "height = 480": "height = 3000"},
     "render", "Mitsuba pass"),
    ("frames_1e9", "", {"frames = 8": "frames = 1000000000"}, "frames", f"expected a value <= {MAX_FRAMES}"),
    ("shards_too_many", "", {"frames = 8": "frames = 9000000", "shard_size = 4": "shard_size = 2"},
     "shard_size", "more than the 1000000"),
    # Scheduler addresses in the config.
    ("scheduler_port", '[run]\nscheduler = "tcp://127.0.0.1:99999"\n', {}, "run.scheduler", "port in 1-65535"),
    ("scheduler_scheme", '[run]\nscheduler = "http://127.0.0.1:8786"\n', {}, "run.scheduler", "tcp://HOST:PORT"),
    ("scheduler_no_port", '[run]\nscheduler = "127.0.0.1"\n', {}, "run.scheduler", "tcp://HOST:PORT"),
]


@pytest.mark.parametrize("name,append,replace,key,msg", DATASET_CASES, ids=[c[0] for c in DATASET_CASES])
def test_dataset_override_refused_in_one_line(tmp_path, capsys, name, append, replace, key, msg):
    cfg = smoke(tmp_path, append, **replace)
    out = tmp_path / "out"
    rc = main(["dataset", str(cfg), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert f"{cfg}: {key}:" in err[0] and msg in err[0], err[0]
    assert not out.exists()


SCENE_CASES = [
    ("radiance_1e300", ("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]",
                        "diameter_m = 0.10\nradiance = 1e300\n\n[[leds]]"), "leds[0].radiance", "<= 1000000"),
    ("ambient_1e300", ("radiance = 0.002", "radiance = 1e300"), "ambient.radiance", "<= 1000000"),
    ("frame_start", ("frame_start_s = 0.0", "frame_start_s = 1e12"), "camera.frame_start_s", "PWM phase"),
    ("zero_full_well", ("full_well_e = 10000.0", "full_well_e = 0.0"), "sensor.full_well_e", ">= 1"),
    ("zero_gamma", ("gamma = 1.0", "gamma = 0"), "sensor.gamma", ">= 0.1"),
    ("black", ("reference_fill = 0.8", "reference_fill = 1e-7"), "sensor", "black"),
    ("led_5m", ("diameter_m = 0.10          # ASSUMED (configurable)\n\n[[leds]]", "diameter_m = 5.0\n\n[[leds]]"),
     "leds[0].position_m", "does not fit"),
    ("spp", ("spp_led = 64", "spp_led = 2000"), "render", "Mitsuba pass"),
]


@pytest.mark.parametrize("name,edit,key,msg", SCENE_CASES, ids=[c[0] for c in SCENE_CASES])
def test_scene_file_refused_in_one_line(scene_copy, tmp_path, capsys, name, edit, key, msg):
    text = scene_copy.read_text()
    assert edit[0] in text, edit[0]
    scene_copy.write_text(text.replace(edit[0], edit[1], 1))
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(scene_copy), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert f"{scene_copy}: {key}:" in err[0] and msg in err[0], err[0]
    assert not out.exists()


def test_frames_limit_is_immediate(tmp_path):
    """`frames = 1000000000` is refused by the parser (no planning), with the stated limit."""
    cfg = smoke(tmp_path, **{"frames = 8": "frames = 1000000000"})
    with pytest.raises(ConfigError, match=f"frames: expected a value <= {MAX_FRAMES}"):
        load_dataset_config(cfg)
    # The largest accepted run plans without a per-shard scan: a million shards, no manifest yet.
    big = smoke(tmp_path, **{"frames = 8": f"frames = {MAX_FRAMES}", "shard_size = 4": "shard_size = 10"})
    cfg = load_dataset_config(big)
    assert cfg.n_shards == MAX_FRAMES // 10


# -- boundaries: what is accepted is physically right --------------------------------------------

def test_dimmest_accepted_sensor_shows_the_leds(tmp_path):
    """Just above the signal floor the rendered LEDs are not black (the check matches the renderer)."""
    base = load_dataset_config(smoke(tmp_path))
    sc = base.scene
    s = sc.sensor
    # reference_fill giving 3 codes for a fully-on pixel at the shortest exposure (4e-5 s vs 5e-5 reference).
    fill = 3.0 / s.max_code / (4e-5 / 5e-5)
    cfg = load_dataset_config(smoke(tmp_path, f"[sensor]\nreference_fill = {fill!r}\nread_noise_e = 0.5\n"))
    with pytest.raises(ConfigError, match="black"):
        load_dataset_config(smoke(tmp_path, f"[sensor]\nreference_fill = {fill / 3!r}\nread_noise_e = 0.5\n"))
    from vlp_sim.data.plan import render_shard_frames

    i, frame = next(render_shard_frames(cfg, 0))
    vis = [led for led in frame.labels["leds"] if led["visible"] and led["fully_visible"]]
    assert vis, "the smoke poses see their LEDs"
    for led in vis:
        u0, v0, u1, v1 = (int(round(x)) for x in led["bbox"])
        assert frame.codes[max(v0, 0):v1 + 1, max(u0, 0):u1 + 1].max() >= MIN_LED_SIGNAL_CODES
    assert frame.codes.max() <= 8   # and the frame is dim, as configured (3 codes + noise)


def test_largest_accepted_frame_start_keeps_the_pwm_phase(paper_scene):
    cam = paper_scene.camera
    prof = paper_scene.leds[0].profile
    t_max = max_frame_start_s(cam, cam.exposure_s)
    assert 1e4 < t_max < 1e6   # about a day of frame time at 20 us rows (9.0e4 s)
    # A whole number of PWM periods later the rows must see the same on-fractions.
    k = math.floor(t_max / prof.period_s)
    t0 = k * prof.period_s
    rows = np.arange(cam.height) * cam.row_time_s
    w0 = prof.row_weights(rows, cam.exposure_s, 0.0)
    w1 = prof.row_weights(t0 + rows, cam.exposure_s, 0.0)
    # The period itself is only known to float64 precision: t0 carries k ulps of it.
    drift = k * np.spacing(prof.period_s) / cam.exposure_s
    assert np.abs(w1 - w0).max() <= 10 * TIME_RESOLUTION_FRACTION + 4 * drift
    assert w0.max() == 1.0 and w0.min() == 0.0 and w1.max() > 0.99 and w1.min() < 0.01


def test_perturbation_at_the_limit_keeps_every_led_in_the_room(tmp_path):
    """The largest accepted LED spread (0.02 m / 5 sigma on the rig) never leaves the room on any draw."""
    room_margin = 0.4 - 0.05 - 0.33           # half room - LED radius - LED offset (m)
    sigma = room_margin / PERTURB_TRUNCATION
    cfg = load_dataset_config(smoke(tmp_path, f"[perturb]\nled_position_m = {sigma!r}\n",
                                    **{"frames = 8": "frames = 4000"}))
    with pytest.raises(ConfigError, match="perturb.led_position_m"):
        load_dataset_config(smoke(tmp_path, f"[perturb]\nled_position_m = {sigma * 1.02!r}\n"))
    room = cfg.scene.room
    worst = 0.0
    for k in range(cfg.n_poses):
        spec = pose_spec(cfg, k)
        check_leds_in_room(room, spec.leds, AssertionError, camera_top_m=spec.pose.position_m[2])
        worst = max(worst, max(float(np.abs(np.subtract(a.position_m, b.position_m)).max())
                               for a, b in zip(spec.leds, spec.map_leds)))
    assert worst <= sigma * PERTURB_TRUNCATION + 1e-15


# -- experiments: scenario overrides and the model ----------------------------------------------

def experiment(tmp_path, append="", **replace):
    text = PAPER_EXP.read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return _write(tmp_path, text + "\n" + append, "exp.toml")


SOLVERS_LINE = 'solvers = ["paper", "exact", "exact+imu"]'
EXPERIMENT_CASES = [
    # (text appended, {old: new}, key, message)
    ("scenario_black_sensor", "[scenarios.sensor]\nreference_fill = 1e-7\n", {}, "scenarios[1].sensor", "black"),
    ("scenario_perturb_room", "", {"led_position_m = 0.003": "led_position_m = 0.02"},
     "scenarios[1].perturb.led_position_m", "does not fit"),
    ("scenario_zero_full_well", "[scenarios.sensor]\nfull_well_e = 0\n", {}, "scenarios[1].sensor.full_well_e",
     ">= 1"),
    ("codebook_without_model", "", {SOLVERS_LINE: SOLVERS_LINE + '\n[leds]\ncodebook = "codebook_32"\n'
                                    'assign = "random"'}, "model",
     "no shipped LED-ID model for codebook 'codebook_32'"),
    ("model_misses_ids", "", {SOLVERS_LINE: SOLVERS_LINE + '\nmodel = "paper_rig"\n[leds]\n'
                              'codebook = "codebook_12"\nassign = "random"'}, "model", "could never be identified"),
    ("model_missing", "", {SOLVERS_LINE: SOLVERS_LINE + '\nmodel = "no_such_model"'}, "model",
     "no shipped model named 'no_such_model'"),
    ("model_dev_zero", "", {SOLVERS_LINE: SOLVERS_LINE + '\nmodel = "/dev/zero"'}, "model", "not a file: /dev/zero"),
]


@pytest.mark.parametrize("name,append,replace,key,msg", EXPERIMENT_CASES, ids=[c[0] for c in EXPERIMENT_CASES])
def test_experiment_refused_in_one_line(tmp_path, capsys, name, append, replace, key, msg):
    cfg = experiment(tmp_path, append, **replace)
    out = tmp_path / "out"
    rc = main(["experiment", str(cfg), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert f"{cfg}: {key}:" in err[0] and msg in err[0], err[0]
    assert not out.exists()


def test_experiment_default_model_follows_the_codebook_in_use(tmp_path):
    """A config drawing IDs from codebook_12 gets models/codebook_12.json, not the scene's paper_rig model."""
    exp = load_experiment(experiment(tmp_path, **{
        'solvers = ["paper", "exact", "exact+imu"]':
            'solvers = ["paper", "exact", "exact+imu"]\n[leds]\ncodebook = "codebook_12"\nassign = "random"'}))
    assert {r.model.rsplit("/", 1)[-1] for r in exp.scenarios} == {"codebook_12.json"}
    clf = v.LedIdClassifier.load(exp.scenarios[0].model)
    assert set(exp.scenarios[0].dataset.codebook.ids) <= set(clf.classes_.tolist())
    plain = load_experiment(PAPER_EXP)
    assert {r.model.rsplit("/", 1)[-1] for r in plain.scenarios} == {"paper_rig.json"}


def test_shipped_configs_still_load():
    from vlp_sim.study.real_photos import is_real_photos_config, load_real_photos
    from vlp_sim.study.sim_vs_real import is_sim_vs_real_config, load_sim_vs_real

    for p in sorted((ROOT / "experiments").glob("*.toml")):
        text = p.read_text()
        if is_real_photos_config(p):
            load_real_photos(p)  # photos are checked when the report runs, not when the config loads
        elif is_sim_vs_real_config(p):
            load_sim_vs_real(p)
        else:
            (load_experiment if 'kind = "experiment"' in text else load_dataset_config)(p)


def test_scene_replace_in_the_api_meets_the_caps(paper_scene):
    """Scene objects built in code get the size caps and type checks too (not only files)."""
    with pytest.raises(v.VlpSimError, match="64 MP"):
        paper_scene.replace(camera=paper_scene.camera.replace(width=20000, height=20000))
    with pytest.raises(v.VlpSimError, match="Mitsuba pass"):
        paper_scene.replace(render=dataclasses.replace(paper_scene.render, spp_led=1 << 20))
    with pytest.raises(v.VlpSimError, match="frequency_hz"):
        led = paper_scene.leds[0]
        paper_scene.replace(leds=(dataclasses.replace(led, profile=v.LedProfile(led.id, 0.0, 0.5)),))
    with pytest.raises(v.VlpSimError, match="radiance"):
        paper_scene.replace(leds=(dataclasses.replace(paper_scene.leds[0], radiance=1e300),))
    with pytest.raises(TypeError, match="Scene.camera"):
        paper_scene.replace(camera=None)
    # The sensor's guard: no path asks NumPy's Poisson sampler for an overflowing mean.
    with pytest.raises(v.VlpSimError, match="sensor full_well_e"):
        paper_scene.replace(sensor=dataclasses.replace(paper_scene.sensor, full_well_e=0.0))
    with pytest.raises(v.VlpSimError, match="sensor gamma"):
        paper_scene.replace(sensor=dataclasses.replace(paper_scene.sensor, gamma=0.0))
    with pytest.raises(v.VlpSimError, match="brightest pixel"):
        paper_scene.replace(sensor=dataclasses.replace(paper_scene.sensor, reference_radiance=1e-300))
    with pytest.raises(v.VlpSimError, match="ambient_radiance"):
        paper_scene.replace(ambient=dataclasses.replace(paper_scene.ambient, radiance=1e300))
    with pytest.raises(v.VlpSimError, match="camera fx"):
        paper_scene.replace(camera=paper_scene.camera.replace(fx=float("nan")))
