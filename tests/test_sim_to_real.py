"""Trained on renders, tested on real photos (issue 9 item 8): the shipped model of the Luxapose test rig.

``models/luxapose_test_rig.json`` was trained on randomised renders only
(``bash scripts/train_luxapose_test_rig.sh``, results/sim_to_real/); here it must
identify every LED of the test rig's development photos in
``../shared/realdata/luxapose`` (or ``$VLP_SIM_REALDATA/luxapose``). The tests skip,
saying why, when the photos are absent (they are never copied into the repository).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.cli import main
from vlp_sim.vlp.classifier import LedIdClassifier

from helpers import ROOT

REAL = Path(os.environ.get("VLP_SIM_REALDATA", ROOT.parent / "shared" / "realdata"))
LUX = REAL / "luxapose"
MODELS = {"luxapose_test_rig": ROOT / "models" / "luxapose_test_rig.json",
          "luxapose_chandelier": ROOT / "models" / "luxapose_chandelier.json"}
ROOMS = {"luxapose_test_rig": "test_rig", "luxapose_chandelier": "chandelier"}


@pytest.fixture(scope="module")
def truth():
    if not (LUX / "truth.json").is_file():
        pytest.skip(f"development photos not found at {LUX} (set VLP_SIM_REALDATA to the realdata folder)")
    return json.loads((LUX / "truth.json").read_text())


def test_shipped_model_was_trained_on_renders_of_the_rig():
    clf = LedIdClassifier.load(MODELS["luxapose_test_rig"])
    info = json.loads(MODELS["luxapose_test_rig"].read_text())["payload"]["info"]
    assert info["dataset"] == "luxapose_test_rig_train" and info["train_samples"] >= 300
    assert [int(c) for c in clf.classes_] == [1, 2, 3, 4, 5]


def _photos(room):
    # Listed here, not read from truth.json, so that parametrisation does not need the photos.
    if room == "test_rig":
        return ["2014-02-27--18-15-03-62.jpg", "2014-02-27--18-16-34-97.jpg"]
    return ["chandelier0__2013-05-11--01-25-07-75.jpg", "chandelier0__2013-05-11--01-25-40-95.jpg",
            "chandelier0__2013-05-11--02-08-21-25.jpg", "chandelier0__2013-05-11--02-09-59-62.jpg",
            "chandelier0__2013-05-11--02-23-04-38.jpg"]


@pytest.mark.slow
@pytest.mark.parametrize("scene, photo", [("luxapose_test_rig", p) for p in _photos("test_rig")]
                         + [("luxapose_chandelier", p) for p in _photos("chandelier")])
def test_locate_with_the_shipped_model_identifies_every_led(truth, capsys, scene, photo):
    if scene != "luxapose_test_rig" and not MODELS[scene].is_file():
        pytest.skip(f"{MODELS[scene].name} not shipped (an extra)")
    assert photo in truth["rooms"][ROOMS[scene]]["photos"]
    rc = main(["locate", str(LUX / photo), "--scene", scene, "--model", str(MODELS[scene])])
    out = json.loads(capsys.readouterr().out)
    by_hz = {led.profile.frequency_hz: led.id for led in v.load_scene(scene).leds}
    info = truth["photos"][photo]
    got, others = {}, []
    for led in out["leds"]:
        d = [np.hypot(*(np.array(led["center_px"]) - t["center_px_approx"])) for t in info["leds"]]
        k = int(np.argmin(d))
        if d[k] <= 40:
            got[k] = led["led_id"]
        else:
            others.append(led)
    want = {k: by_hz[float(t["frequency_hz"])] for k, t in enumerate(info["leds"])}
    assert got == want, (photo, got, want)
    # Any other detection (the unmodulated lamp of two chandelier photos) is not used as a beacon.
    assert not [led for led in others if led.get("used")], others
    if scene == "luxapose_test_rig":
        # Three or four identified bulbs of the rig: a fix that uses every one of them. With
        # three, P3P's two exact minima lie far apart: the gates call that suspect (exit 3).
        if len(want) == 3 and out["status"] == "suspect":
            assert rc == 3 and out["reason"].startswith("ambiguous") and out["alternatives"], out["reason"]
        else:
            assert rc == 0 and out["status"] == "ok", out["reason"]
        assert sorted(out["leds_used"]) == sorted(want.values())
