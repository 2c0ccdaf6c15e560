"""Domain randomisation of datasets ([randomize], vlp_sim/data/randomize.py): range checks, determinism, effect."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vlp_sim.cli import main
from vlp_sim.data.config import load_dataset_config
from vlp_sim.data.randomize import apply_randomization, draw_randomization
from vlp_sim.errors import ConfigError

from helpers import ROOT, tree_bytes

BASE = f"""schema = 1
kind = "dataset"
name = "rnd"
scene = "{ROOT}/scenes/paper_rig.toml"
seed = 11
frames = 4
frames_per_pose = 2
shard_size = 2

[camera]
width = 320
height = 240

[pose]
x_m = [-0.02, 0.02]
y_m = [-0.02, 0.02]
z_m = [0.0, 0.1]
"""

RANGES = """
[randomize]
diameter_scale = [0.5, 1.5]
peak_sigma = [0.2, 0.6]
peak_exponent = [1.0, 2.0]
edge_level = [0.0, 0.1]
psf_sigma_px = [0.5, 2.0]
glare_fraction = [0.0, 0.3]
glare_sigma_px = [5.0, 20.0]
brightness = [0.5, 8.0]
read_noise_e = [1.0, 5.0]
"""


def _cfg(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("line, key, words", [
    ("peak_sigma = [0.6, 0.2]", "peak_sigma", "low <= high"),
    ("edge_level = [0.0, 1.5]", "edge_level", "<= 1.0"),
    ("brightness = [0.0, 2.0]", "brightness", ">= 0.001"),
    ("jpeg_quality = [60.5, 90]", "jpeg_quality", "whole numbers"),
    ("psf_sigma_px = 'wide'", "psf_sigma_px", "expected"),
    ("peak_sigmaa = [0.1, 0.2]", "peak_sigmaa", "peak_sigma"),
])
def test_bad_ranges_are_refused_naming_the_key(tmp_path, line, key, words):
    p = _cfg(tmp_path, BASE + "\n[randomize]\n" + line + "\n")
    with pytest.raises(ConfigError) as e:
        load_dataset_config(p)
    msg = str(e.value)
    assert f"randomize.{key}" in msg and words in msg and str(p) in msg


def test_jpeg_quality_needs_an_8_bit_output(tmp_path):
    p = _cfg(tmp_path, BASE + "\n[sensor]\nadc_bits = 12\n\n[randomize]\njpeg_quality = [70, 90]\n")
    with pytest.raises(ConfigError, match="randomize.jpeg_quality.*8 bits"):
        load_dataset_config(p)


def test_draws_are_a_function_of_seed_and_pose_and_stay_in_range(tmp_path):
    cfg = load_dataset_config(_cfg(tmp_path, BASE + RANGES))
    r = cfg.randomize
    a = [draw_randomization(r, cfg.seed, i).to_dict() for i in range(40)]
    assert a == [draw_randomization(r, cfg.seed, i).to_dict() for i in range(40)]
    assert a[0] != a[1]
    assert a[0] != draw_randomization(r, cfg.seed + 1, 0).to_dict()
    for key, (lo, hi) in r.ranges.items():
        vals = np.array([d[key] for d in a])
        assert vals.min() >= lo and vals.max() <= hi, key
        assert vals.max() - vals.min() > 0.3 * (hi - lo), key   # spread over the range, not stuck
    # Randomising one more parameter leaves the others' draws as they were.
    cfg2 = load_dataset_config(_cfg(tmp_path, BASE + RANGES + "white_balance_jitter = [0.0, 0.2]\n", "d.toml"))
    b = draw_randomization(cfg2.randomize, cfg.seed, 3).to_dict()
    assert {k: b[k] for k in a[3]} == a[3]


def test_a_draw_changes_what_is_rendered(tmp_path):
    cfg = load_dataset_config(_cfg(tmp_path, BASE + RANGES))
    d = draw_randomization(cfg.randomize, cfg.seed, 0)
    v = d.values
    scene, leds, cam = apply_randomization(d, cfg.scene, cfg.scene.leds, cfg.scene.camera)
    for led, base in zip(leds, cfg.scene.leds):
        assert led.diameter_m == pytest.approx(base.diameter_m * v["diameter_scale"])
        assert led.luminaire.profile == "peaked" and led.luminaire.peak_sigma == pytest.approx(v["peak_sigma"])
    assert [led.diameter_m for led in scene.leds] == [led.diameter_m for led in leds]
    assert cam.optics.psf_sigma_px == pytest.approx(v["psf_sigma_px"]) and scene.camera is cam
    assert scene.sensor.reference_radiance == pytest.approx(cfg.scene.sensor.reference_radiance / v["brightness"])
    assert scene.sensor.read_noise_e == pytest.approx(v["read_noise_e"])


def test_randomised_dataset_is_byte_identical_and_labelled(tmp_path, capsys):
    p = _cfg(tmp_path, BASE + RANGES)
    outs = []
    for k in range(2):
        out = tmp_path / f"out{k}"
        assert main(["dataset", str(p), "--out", str(out)]) == 0
        outs.append(out)
    capsys.readouterr()
    assert tree_bytes(outs[0]) == tree_bytes(outs[1])
    lab = [json.loads((outs[0] / "frames" / f"{i:06d}.json").read_text()) for i in range(4)]
    assert lab[0]["randomize"] == lab[1]["randomize"] != lab[2]["randomize"]   # drawn per pose
    ref = load_dataset_config(p).scene.sensor.reference_radiance
    assert lab[0]["sensor"]["reference_radiance"] == pytest.approx(ref / lab[0]["randomize"]["brightness"])
    assert lab[0]["leds"][0]["diameter_m"] != lab[2]["leds"][0]["diameter_m"]
    card = json.loads((outs[0] / "card.json").read_text())
    assert card["config"]["randomize"]["peak_sigma"] == [0.2, 0.6]
