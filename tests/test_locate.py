"""End to end: locate on rendered frames (API and CLI), bad images, a reduced experiment."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.cli import main

from helpers import PAPER_SCENE, ROOT

MODEL = ROOT / "models" / "paper_rig.json"


@pytest.fixture(scope="module")
def frames(paper_renderer):
    out = []
    for i, pose in enumerate([v.Pose.from_degrees(-0.3, 0.1, 0.0, 95.0), v.Pose.from_degrees(0.2, -0.25, 0.3, 250.0),
                              v.Pose.from_degrees(0.1, 0.3, 0.8, 10.0)]):
        b = paper_renderer.bases(pose, seed=3, pose_index=i)
        out.append((pose, paper_renderer.frame(b, seed=3, frame_index=i)))
    return out


@pytest.mark.parametrize("model", [MODEL, None])
def test_locate_recovers_pose_with_the_shipped_model(paper_scene, frames, model):
    """The shipped classifier, and the frequency decoder (the default: the paper rig's codebook
    has one frequency per ID), both identify the LEDs and give the same fix."""
    for pose, frame in frames:
        fix = v.locate(frame.codes, paper_scene, model)
        assert fix.ok, fix.reason
        assert sorted(fix.leds_used) == [1, 2]
        # Ideal rig, exact solver: sub-centimetre (measured: about 0.1 mm).
        assert np.linalg.norm(fix.position_m - pose.position_m) < 0.005
        assert abs((fix.yaw_deg - pose.yaw_deg + 180) % 360 - 180) < 0.2


def test_locate_cli_prints_json(frames, tmp_path, capsys):
    pose, frame = frames[0]
    p = frame.save(tmp_path)["png"]
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE), "--model", str(MODEL)])
    out = capsys.readouterr().out
    res = json.loads(out)
    assert rc == 0 and res["status"] == "ok"
    assert {"status", "position_m", "yaw_deg", "leds_used", "residual_px"} <= set(res)
    assert np.allclose(res["position_m"], pose.position_m, atol=0.005)


def test_locate_colour_jpeg(paper_scene, frames):
    """A BGR JPEG of the frame (what a phone camera app would save) still locates."""
    pose, frame = frames[1]
    bgr = cv2.cvtColor(frame.codes, cv2.COLOR_GRAY2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    fix = v.locate(img, paper_scene)
    assert fix.ok and np.linalg.norm(fix.position_m - pose.position_m) < 0.01


@pytest.mark.parametrize("content,msg", [
    (None, "file not found"),
    (b"", "empty file"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not a readable image"),
    (b"this is not an image", "not a readable image"),
])
def test_locate_bad_image_files(tmp_path, capsys, content, msg):
    p = tmp_path / "img.png"
    if content is not None:
        p.write_bytes(content)
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == ""
    assert msg in cap.err and len(cap.err.strip().splitlines()) == 1


def test_locate_truncated_png(frames, tmp_path, capsys):
    data = cv2.imencode(".png", frames[0][1].codes)[1].tobytes()
    p = tmp_path / "cut.png"
    p.write_bytes(data[: len(data) // 3])
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    cap = capsys.readouterr()
    assert rc in (1, 2)  # unreadable (2) or readable-but-damaged without LEDs (1): never a traceback
    assert "Traceback" not in cap.err


@pytest.mark.parametrize("img,words", [
    (np.zeros((1536, 2048), np.uint8), "no LED detected"),
    (np.full((1536, 2048), 255, np.uint8), "blown out"),
    (np.full((1536, 2048, 3), 4095, np.uint16), "blown out"),
    (np.zeros((1536, 2048, 3), np.uint16), "no LED detected")])
def test_locate_without_leds_fails_cleanly(paper_scene, img, words, tmp_path, capsys):
    fix = v.locate(img, paper_scene)
    assert not fix.ok and words in fix.reason
    d = fix.to_dict()
    assert d["position_m"] is None and "NaN" not in json.dumps(d)
    p = tmp_path / "x.png"
    cv2.imwrite(str(p), img)
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    res = json.loads(capsys.readouterr().out)
    assert rc == 1 and res["status"] == "failed" and words in res["reason"]


@pytest.mark.parametrize("shape", [(1, 1), (480, 640), (2048, 1536), (1536, 2047, 3)])
def test_locate_refuses_an_image_of_another_size(paper_scene, shape, tmp_path, capsys):
    """An image that is not the camera's (resized, cropped or turned) would be solved with
    wrong intrinsics: refused, naming both sizes, exit 2."""
    img = np.zeros(shape, np.uint8)
    with pytest.raises(v.VlpSimError, match="2048 x 1536"):
        v.locate(img, paper_scene)
    p = tmp_path / "x.png"
    cv2.imwrite(str(p), img)
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == ""
    W, H = shape[1], shape[0]
    assert f"{W} x {H}" in cap.err and "2048 x 1536" in cap.err and len(cap.err.strip().splitlines()) == 1
    if (W, H) == (1536, 2048):
        assert "quarter turn" in cap.err


def test_one_led_in_view_is_a_failed_fix(paper_scene, paper_renderer):
    # Straight under LED 1 and high up: LED 2 falls outside the frame.
    pose = v.Pose.from_degrees(-0.33, -0.33, 1.5, 0.0)
    f = paper_renderer.frame(paper_renderer.bases(pose, seed=1), seed=1)
    assert [led["visible"] for led in f.labels["leds"]] == [True, False]
    fix = v.locate(f.codes, paper_scene)
    assert not fix.ok and "LED" in fix.reason


def test_tampered_model_refused(tmp_path, capsys, frames):
    text = MODEL.read_text()
    bad = tmp_path / "m.json"
    bad.write_text(text.replace('"lda"', '"svm"', 1) if '"lda"' in text else text[:-20])
    p = frames[0][1].save(tmp_path)["png"]
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE), "--model", str(bad)])
    assert rc == 2 and "Traceback" not in capsys.readouterr().err


def test_error_budget_is_the_committed_one():
    """The paper experiment's error budget (exact projections, no rendering: ~0.5 s) reproduces
    results/paper_double_led/summary.json, where camera tilt dominates (README: 1.41 cm mean alone)."""
    from vlp_sim.study.experiment import error_budget, load_experiment

    committed = json.loads((ROOT / "results" / "paper_double_led" / "summary.json").read_text())["error_budget"]
    budget = error_budget(load_experiment(ROOT / "experiments" / "paper_double_led.toml"))
    b, c = budget["as_built"], committed["as_built"]
    assert b["dominant_term"] == c["dominant_term"] == "tilt_deg"
    for term, t in c["terms"].items():
        for stat in ("mean", "p90", "max"):
            assert b["terms"][term]["error_3d_m"][stat] == pytest.approx(t["error_3d_m"][stat], rel=1e-6), (term, stat)
    assert b["terms"]["tilt_deg"]["error_3d_m"]["mean"] == pytest.approx(0.0141, abs=5e-5)


@pytest.mark.slow
def test_reduced_paper_experiment(tmp_path):
    """The paper's experiment on a 2 x 2 grid at two heights: every output, sane numbers."""
    text = (ROOT / "experiments" / "paper_double_led.toml").read_text()
    text = (text.replace("x_m = [-0.3, -0.1, 0.1, 0.3]", "x_m = [-0.3, 0.3]")
                .replace("y_m = [-0.3, -0.1, 0.1, 0.3]", "y_m = [-0.1, 0.3]")
                .replace("z_m = [0.0, 0.1, 0.2, 0.3]", "z_m = [0.0, 0.3]")
                .replace("repeats = 6", "repeats = 1")
                .replace('scene = "paper_rig"', f'scene = "{PAPER_SCENE}"'))
    cfg = tmp_path / "exp.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    assert main(["experiment", str(cfg), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    ideal = s["scenarios"]["ideal"]["solvers"]
    for solver in ("paper", "exact"):
        st = ideal[solver]
        # The paper solver's height bias can put a camera on the floor below it: the room gate fails it.
        assert st["fixes"] == 8 and st["failed"] == sum(n for r, n in st["failure_reasons"].items()
                                                         if solver == "paper" and "outside the room" in r)
        assert set(st["error_3d_m"]) >= {"mean", "median", "p90", "max"}
        assert set(st) >= {"error_2d_m", "yaw_error_deg", "time_per_fix_s", "per_height", "id_accuracy"}
    # The floors for the ideal scenario with the exact solver.
    assert ideal["exact"]["error_3d_m"]["mean"] <= 0.005 and ideal["exact"]["error_3d_m"]["max"] <= 0.015
    assert ideal["exact"]["yaw_error_deg"]["max"] <= 0.2
    # The paper's equal-height assumption: decimetre-scale height error on this rig.
    assert ideal["paper"]["error_3d_m"]["mean"] > 0.05
    assert s["scenarios"]["as_built"]["solvers"]["exact"]["error_3d_m"]["mean"] > ideal["exact"]["error_3d_m"]["mean"]
    budget = s["error_budget"]["as_built"]
    singles = {k: v["error_3d_m"]["mean"] for k, v in budget["terms"].items() if k != "all"}
    assert set(singles) == {"led_position_m", "tilt_deg", "focal_rel", "principal_point_px"}
    assert budget["dominant_term"] == max(singles, key=singles.get) and min(singles.values()) > 0
    for name in ("fixes.csv", "summary.md", "fig09_positions_ideal.png", "fig10_error_vs_height.png",
                 "fig11_error_cdf.png", "fig12_error_histogram.png"):
        assert (out / name).stat().st_size > 0
    assert "56.28" in (out / "summary.md").read_text()
    # Re-running resumes: nothing to render, same summary.
    before = (out / "summary.json").read_bytes()
    assert main(["experiment", str(cfg), "--out", str(out)]) == 0
    assert (out / "summary.json").read_bytes() == before


@pytest.mark.slow
def test_office_scene_many_leds_pnp_with_tilt():
    """A bigger room (nine LEDs): with 3+ LEDs in view `auto` uses PnP and recovers the tilt too."""
    scene = v.load_scene(ROOT / "scenes" / "office_4x4.toml")
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(-0.4, 0.5, 1.1, 135.0, 2.0, -1.5)
    frame = fr.frame(fr.bases(pose, seed=9), seed=9)
    fix = v.locate(frame.codes, scene)  # models/codebook_12.json
    assert fix.ok and fix.method == "pnp" and len(fix.leds_used) >= 4, fix
    assert np.linalg.norm(fix.position_m - pose.position_m) < 0.005
    assert abs(fix.roll_deg - 2.0) < 0.1 and abs(fix.pitch_deg + 1.5) < 0.1
    assert abs((fix.yaw_deg - 135.0 + 180) % 360 - 180) < 0.1
