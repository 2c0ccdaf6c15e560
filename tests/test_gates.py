"""Plausibility gates and consensus (issue 10 item 1, issue 12 item 3): "ok" only when consistent."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.cli import main
from vlp_sim.errors import VlpSimError
from vlp_sim.vlp.consensus import consensus_fix
from vlp_sim.vlp.gates import BELOW_LIGHTS_M, LEVEL_TILT_SIGMA_DEG, gate_fix, gate_batch, residual_check
from vlp_sim.vlp.locate import room_bounds
from vlp_sim.vlp.solver import Fix

from helpers import PAPER_SCENE, ROOT, with_profiles

MODEL = ROOT / "models" / "paper_rig.json"


@pytest.fixture(scope="module")
def rig_frame(paper_renderer):
    pose = v.Pose.from_degrees(-0.2, 0.1, 0.2, 40.0)
    return pose, paper_renderer.frame(paper_renderer.bases(pose, seed=5), seed=5)


def test_rig_frame_is_ok(paper_scene, rig_frame):
    """The reference: an untouched frame passes every gate (so the refusals below are the gates' doing)."""
    pose, frame = rig_frame
    fix = v.locate(frame.codes, paper_scene)
    assert fix.status == "ok", fix.reason
    assert np.linalg.norm(fix.position_m - pose.position_m) < 0.005


@pytest.mark.parametrize("how", ["crop", "pad"])
def test_cropped_or_padded_by_200_px_is_never_ok(paper_scene, rig_frame, tmp_path, capsys, how):
    _, frame = rig_frame
    img = frame.codes
    img = img[200:, 200:] if how == "crop" else cv2.copyMakeBorder(img, 0, 200, 0, 200, cv2.BORDER_CONSTANT, value=0)
    with pytest.raises(VlpSimError, match=r"2048 x 1536 px.*not resized or cropped"):
        v.locate(img, paper_scene)
    p = tmp_path / "f.png"
    cv2.imwrite(str(p), img)
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    cap = capsys.readouterr()
    assert rc == 2 and '"ok"' not in cap.out and "2048 x 1536" in cap.err


def test_512x384_with_the_rig_scene_is_refused(paper_scene, rig_frame, tmp_path, capsys):
    _, frame = rig_frame
    small = cv2.resize(frame.codes, (512, 384), interpolation=cv2.INTER_AREA)
    p = tmp_path / "small.png"
    cv2.imwrite(str(p), small)
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == "" and "512 x 384 px but the camera is 2048 x 1536" in cap.err


@pytest.mark.parametrize("model", [None, MODEL])
def test_drives_not_in_the_codebook_never_give_ok(paper_scene, model):
    """LEDs 15 % off every codebook frequency: the decoder refuses them, and the classifier's IDs
    fail the drive gate (their stripes lie outside the acceptance region of the ID it gave)."""
    odd = with_profiles(paper_scene, {1: (2300.0, 0.5), 2: (3450.0, 0.3)})
    fr = v.FrameRenderer(odd)
    pose = v.Pose.from_degrees(0.1, -0.1, 0.3, 70.0)
    frame = fr.frame(fr.bases(pose, seed=2), seed=2)
    res = v.locate_detailed(frame.codes, paper_scene, model)
    assert len(res.detections) == 2
    assert res.fix.status == "failed" and "no LED identified" in res.fix.reason, res.fix.reason
    if model is not None:
        assert sum("outside that ID's acceptance region" in n for n in res.notes) == 2, res.notes


def _fix(pos, ids=(1, 2, 3), ambiguous=False):
    return Fix("ok", np.asarray(pos, float), 10.0, 0.1, ids, "exact", ambiguous=ambiguous)


def test_gate_outside_the_room_fails(paper_scene):
    b = room_bounds(paper_scene)
    f, info = gate_fix(_fix([5.0, 0.0, 0.2]), [0.1] * 3, [0.5] * 3, [2.0] * 3, b, 4)
    assert f.status == "failed" and "outside the room" in f.reason and f.position_m is None
    assert info["failed_gates"] == ["room"]


def test_gate_above_the_lights_fails(paper_scene):
    b = ((-5, 5), (-5, 5), (-1, 5))
    f, _ = gate_fix(_fix([0.0, 0.0, 2.0 - BELOW_LIGHTS_M / 2]), [0.1] * 3, [0.5] * 3, [2.0, 2.2, 2.4], b, 4)
    assert f.status == "failed" and "below the lowest LED" in f.reason
    f, _ = gate_fix(_fix([0.0, 0.0, 1.0]), [0.1] * 3, [0.5] * 3, [2.0, 2.2, 2.4], b, 4)
    assert f.status == "ok"


def test_gate_residual_bound_and_redundancy():
    b = ((-5, 5), (-5, 5), (-1, 5))
    # 3 LEDs, 4 parameters: 2 dof; 99.9 % of chi2(2) is 13.8, i.e. 2.15 sigma RMS at equal sigmas.
    rc = residual_check([1.0, 1.0, 1.0], [1.0] * 3, 4)
    assert rc["dof"] == 2 and rc["chi2_bound"] == pytest.approx(13.8155, abs=1e-3) and rc["passed"]
    assert rc["residual_bound_px"] == pytest.approx(math.sqrt(13.8155 / 3), abs=1e-3)
    f, info = gate_fix(_fix([0, 0, 1]), [3.0, 2.0, 2.0], [1.0] * 3, [2.0] * 3, b, 4)
    assert f.status == "suspect" and "exceeds" in f.reason and info["failed_gates"] == ["residual"]
    # 3 LEDs and 6 parameters (PnP without gravity): nothing to test, so not ok.
    f, _ = gate_fix(_fix([0, 0, 1]), [0.0] * 3, [1.0] * 3, [2.0] * 3, b, 6)
    assert f.status == "suspect" and "no redundancy" in f.reason
    # Two LEDs, exact: the pair has no redundancy either, but that is the two-LED method; it passes.
    f, _ = gate_fix(_fix([0, 0, 1], ids=(1, 2)), [0.0] * 2, [1.0] * 2, [2.0] * 2, b, 4)
    assert f.status == "ok"
    alt = lambda d: ({"position_m": [d, 0.0, 1.0], "yaw_deg": 10.0, "roll_deg": 0.0, "pitch_deg": 0.0,
                      "residual_px": 0.2},)
    amb = replace(_fix([0, 0, 1], ids=(1, 2, 3, 4)), ambiguous=True, alternatives=alt(2.4))
    f, _ = gate_fix(amb, [0.1] * 4, [1.0] * 4, [2.0] * 4, b, 6)
    assert f.status == "suspect" and "2.40 m away" in f.reason
    f, _ = gate_fix(replace(amb, alternatives=alt(0.05)), [0.1] * 4, [1.0] * 4, [2.0] * 4, b, 6)
    assert f.status == "ok"


def test_gate_batch_matches_gate_fix():
    b = ((-1, 1), (-1, 1), (0, 3))
    P = np.array([[0, 0, 1], [2, 0, 1], [0, 0, 2.98], [np.nan] * 3])
    in_room, below = gate_batch(P, [3.0] * 4, b)
    assert in_room.tolist() == [True, False, True, False] and below.tolist() == [True, True, False, False]


# -- consensus on exact projections of a many-light scene ------------------------------------

@pytest.fixture(scope="module")
def office():
    return v.load_scene(ROOT / "scenes" / "office_4x4.toml")


def _project(scene, pose, leds, sigma_px, rng):
    cam = scene.camera
    P = np.array([led.position_m for led in leds])
    uv = cam.project(P, pose) + rng.normal(0, sigma_px, (len(leds), 2))
    keep = [(led, tuple(p)) for led, p in zip(leds, uv) if 0 <= p[0] < cam.width and 0 <= p[1] < cam.height]
    return keep


def _positions(scene):
    out = {}
    for led in scene.leds:
        out.setdefault(led.id, []).append(led.position_m)
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("n", [4, 5])
@pytest.mark.parametrize("gravity", [True, False])
def test_one_wrong_id_among_four_or_five_is_dropped(office, gravity, n):
    rng = np.random.default_rng(4)
    pose = v.Pose.from_degrees(0.3, -0.2, 1.0, 30.0, 2.0, -3.0)
    seen = _project(office, pose, office.leds, 0.2, rng)[:n]
    assert len(seen) == n
    px = [p for _, p in seen]
    ids = [[led.id] for led, _ in seen]
    others = sorted({led.id for led in office.leds} - {i[0] for i in ids})
    ids[2] = [others[0]]                          # LED 2 gets an ID of a luminaire elsewhere
    g = (2.0, -3.0) if gravity else None
    fix, used = consensus_fix(px, [0.6] * n, ids, _positions(office), office.camera, "auto", g,
                              room_bounds(office))
    if n == 4 and not gravity:
        # Three LEDs left and no gravity: PnP's other minimum lies far away, so not ok; the wrong ID
        # is still dropped.
        assert fix.status == "suspect" and "ambiguous" in fix.reason, fix.reason
        assert [d["led_id"] for d in fix.dropped] == [others[0]]
        return
    assert fix.status == "ok", fix.reason
    assert others[0] not in fix.leds_used and len(fix.leds_used) == n - 1
    assert [d["led_id"] for d in fix.dropped] == [others[0]]
    # Measured: 0.19 cm from four right LEDs, 1.45 cm from three (PnP, 0.2 px centre noise).
    assert np.linalg.norm(fix.position_m - pose.position_m) < (0.01 if n == 5 else 0.03)


def test_second_choice_id_is_used(office):
    """A detection whose first ID is wrong but whose second is right is kept with the second."""
    rng = np.random.default_rng(5)
    pose = v.Pose.from_degrees(-0.2, 0.4, 0.8, 200.0)
    seen = _project(office, pose, office.leds, 0.2, rng)[:4]
    px = [p for _, p in seen]
    wrong = sorted({led.id for led in office.leds} - {led.id for led, _ in seen})[0]
    ids = [[led.id] for led, _ in seen]
    ids[1] = [wrong, seen[1][0].id]
    fix, _ = consensus_fix(px, [0.6] * 4, ids, _positions(office), office.camera, "exact", (0.0, 0.0),
                           room_bounds(office))
    assert fix.status == "ok" and sorted(fix.leds_used) == sorted(led.id for led, _ in seen) and not fix.dropped


@pytest.mark.parametrize("gravity", [True, False])
def test_three_leds_with_a_wrong_id_are_never_a_wrong_ok(office, gravity):
    rng = np.random.default_rng(6)
    for trial in range(6):
        pose = v.Pose.from_degrees(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 1.5), rng.uniform(0, 360),
                                   1.0, -2.0)
        seen = _project(office, pose, office.leds, 0.2, rng)[:3]
        if len(seen) < 3:
            continue
        px = [p for _, p in seen]
        ids = [[led.id] for led, _ in seen]
        ids[trial % 3] = [sorted({led.id for led in office.leds} - {i[0] for i in ids})[trial]]
        fix, _ = consensus_fix(px, [0.6] * 3, ids, _positions(office), office.camera, "auto",
                               (1.0, -2.0) if gravity else None, room_bounds(office))
        if fix.status == "ok":
            assert np.linalg.norm(fix.position_m - pose.position_m) < 0.05, (trial, fix)


def test_hall_repeated_ids_need_a_prior():
    """IDs repeat every 8 m on a periodic tiling: the neighbours make the IDs consistent but every tile
    copy fits, so without a prior the fix is suspect with the placements; a prior picks the right one."""
    hall = v.load_scene(ROOT / "scenes" / "hall_20x20.toml")
    rng = np.random.default_rng(7)
    pose = v.Pose.from_degrees(2.3, -1.4, 1.2, 75.0, 1.0, 2.0)
    seen = _project(hall, pose, hall.leds, 0.2, rng)
    assert 6 <= len(seen) <= 20
    px = [p for _, p in seen]
    ids = [[led.id] for led, _ in seen]
    cam = hall.camera
    view = 2 * 4.2 * math.hypot(cam.width, cam.height) / 2 / cam.fx + 1
    args = (px, [0.6] * len(px), ids, _positions(hall), cam, "exact", (1.0, 2.0), room_bounds(hall))
    fix, _ = consensus_fix(*args, reuse_m=8.0, view_m=view)
    assert fix.status == "suspect" and "placements" in fix.reason and fix.ambiguous
    near = (pose.position_m[0] + 1.5, pose.position_m[1] - 1.5)
    fix, _ = consensus_fix(*args, near_xy=near, reuse_m=8.0, view_m=view)
    assert fix.status == "ok", fix.reason
    assert np.linalg.norm(fix.position_m - pose.position_m) < 0.01
    fix, _ = consensus_fix(*args, near_xy=(near[0] + 8.0, near[1]), reuse_m=8.0, view_m=view)
    assert fix.status != "ok" or np.linalg.norm(fix.position_m - pose.position_m) < 0.01


def test_locate_json_carries_checks_and_dropped(paper_scene, rig_frame, tmp_path, capsys):
    _, frame = rig_frame
    p = frame.save(tmp_path)["png"]
    assert main(["locate", str(p), "--scene", str(PAPER_SCENE)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["status"] == "ok" and res["leds_dropped"] == [] and "failed_gates" in res["checks"]


@pytest.mark.slow
def test_hall_cli_suspect_without_prior_ok_with_it(tmp_path, capsys):
    """Rendered hall frame (1024 x 768, the hall experiment's camera): exit 3 and the placements
    without --near, exit 0 and the right position with it."""
    text = (ROOT / "scenes" / "hall_20x20.toml").read_text()
    text = (text.replace("width = 2048", "width = 1024").replace("height = 1536", "height = 768")
                .replace("focal_length_m = 4.8e-3", "focal_length_m = 2.4e-3"))
    scene_file = tmp_path / "hall.toml"
    scene_file.write_text(text)
    scene = v.load_scene(scene_file)
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(2.5, -1.5, 1.0, 60.0)
    frame = fr.frame(fr.bases(pose, seed=1), seed=1)
    png = frame.save(tmp_path)["png"]
    rc = main(["locate", str(png), "--scene", str(scene_file), "--model", "frequency"])
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert rc == 3 and res["status"] == "suspect" and "placements" in res["reason"] and res["ambiguous"]
    rc = main(["locate", str(png), "--scene", str(scene_file), "--model", "frequency", "--near=1.5,-0.5"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["status"] == "ok", res["reason"]
    assert np.linalg.norm(np.array(res["position_m"]) - pose.position_m) < 0.05


def test_detection_cap_is_a_note(paper_scene, rig_frame, monkeypatch):
    """When the detector's work cap skipped something, locate says so in its notes."""
    import vlp_sim.vlp.locate as loc

    real = loc.detect_leds

    def capped(image, rolling_axis="rows", stats=None):
        out = real(image, rolling_axis=rolling_axis, stats=stats)
        stats.update(capped=True, windows_skipped=3, blobs=10, blobs_kept=8, steps_refused=1)
        return out

    monkeypatch.setattr(loc, "detect_leds", capped)
    res = v.locate_detailed(rig_frame[1].codes, paper_scene)
    assert any("work cap reached: 3 window(s), 2 candidate region(s)" in n for n in res.notes), res.notes
    monkeypatch.setattr(loc, "detect_leds", real)
    assert not any("work cap" in n for n in v.locate_detailed(rig_frame[1].codes, paper_scene).notes)


@pytest.mark.parametrize("method", ["pnp", "exact"])
def test_position_sigma_matches_the_scatter_of_noisy_fixes(office, method):
    """position_sigma_m against Monte Carlo: fixes from centres with 1 px Gaussian noise scatter
    by the stated standard deviations (to 20 %: 300 draws give ~4 % sampling error on a sigma)."""
    from vlp_sim.vlp.gates import position_sigma_m

    pose = v.Pose.from_degrees(0.3, -0.2, 1.0, 30.0, 2.0, -3.0)
    leds = office.leds[:5]
    P = np.array([led.position_m for led in leds])
    uv = office.camera.project(P, pose)
    lmap = {led.id: led.position_m for led in leds}
    g = (2.0, -3.0) if method == "exact" else None
    rng = np.random.default_rng(11)
    pos = []
    for _ in range(300):
        noisy = uv + rng.normal(0.0, 1.0, uv.shape)
        fix = v.solve_pose([(led.id, tuple(p)) for led, p in zip(leds, noisy)], lmap, office.camera,
                           method=method, gravity=g)
        assert fix.ok
        pos.append(fix.position_m)
    scatter = np.std(np.array(pos), axis=0)
    sig = position_sigma_m(pose, P, np.ones(len(P)), office.camera, free_tilt=method == "pnp")
    assert sig is not None and all(s > 0 for s in sig)
    np.testing.assert_allclose(scatter, sig, rtol=0.2)


def test_position_sigma_is_none_for_a_degenerate_geometry(office):
    from vlp_sim.vlp.gates import position_sigma_m

    pose = v.Pose.from_degrees(0.3, -0.2, 1.0, 30.0)
    P = np.array([office.leds[0].position_m] * 3)  # one point thrice: the pose is not fixed
    assert position_sigma_m(pose, P, np.ones(3), office.camera, free_tilt=True) is None


def test_two_leds_without_gravity_are_suspect_unless_the_mount_is_level(office, paper_scene):
    """Two LEDs fit a level pose exactly whatever the real tilt (3 deg here moves the fix by
    ~10 cm): without gravity that is "suspect" in a scene whose camera is hand-held, "ok" on a
    rig that holds it level ([camera.pose] level), and "ok" with gravity given."""
    from vlp_sim.vlp.gates import level_check

    assert paper_scene.camera_level and not office.camera_level
    rng = np.random.default_rng(2)
    pose = v.Pose.from_degrees(0.3, -0.2, 1.0, 30.0, 2.0, -2.0)
    seen = _project(office, pose, office.leds, 0.1, rng)[:2]
    px = [p for _, p in seen]
    ids = [[led.id] for led, _ in seen]
    fix, _ = consensus_fix(px, [0.6] * 2, ids, _positions(office), office.camera, "auto", None,
                           room_bounds(office), level_known=office.camera_level)
    assert fix.status == "suspect" and "assumes a level camera" in fix.reason, fix.reason
    assert fix.checks["level_assumed"] and fix.checks["shift_per_deg_tilt_m"] > 0.01
    assert np.linalg.norm(fix.position_m - pose.position_m) > 0.02   # the bias it warns of is real
    fix, _ = consensus_fix(px, [0.6] * 2, ids, _positions(office), office.camera, "auto", None,
                           room_bounds(office), level_known=True)
    assert fix.status == "ok", fix.reason
    # Its sigma holds the level's own degree of doubt, sideways: the 2 x 2 deg tilt's error is
    # within about 3 of them.
    shift = fix.checks["shift_per_deg_tilt_m"]
    sx, sy, sz = fix.checks["position_sigma_m"]
    assert min(sx, sy) >= shift * LEVEL_TILT_SIGMA_DEG
    err = np.abs(fix.position_m - pose.position_m)
    assert err[0] < 3.5 * sx and err[1] < 3.5 * sy
    fix, _ = consensus_fix(px, [0.6] * 2, ids, _positions(office), office.camera, "auto", (2.0, -2.0),
                           room_bounds(office), level_known=False)
    assert fix.status == "ok", fix.reason
    assert np.linalg.norm(fix.position_m - pose.position_m) < 0.02
    # Three LEDs test the level through the residual: level_check leaves such fixes alone.
    f3 = Fix("ok", np.zeros(3), 0.0, 0.0, (1, 2, 3), "exact", checks={"level_assumed": True, "dof": 2})
    assert level_check(f3, None, False).status == "ok"


def test_camera_level_must_be_a_boolean(tmp_path):
    text = (ROOT / "scenes" / "paper_rig.toml").read_text().replace("level = true", 'level = "yes"')
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(VlpSimError, match="level"):
        v.load_scene(p)
