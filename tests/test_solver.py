"""Tests of vlp_sim.solver (docs/design.md section 6, item 5).

Every pixel input comes from ``Camera.project`` (``cv2.projectPoints``), so the
noise-free tests check the solvers against OpenCV's projection, not against
themselves. Where a test asserts a number it says where the number came from.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vlp_sim import load_scene
from vlp_sim.sim.camera import Pose, rot_z
from vlp_sim.vlp.solver import Fix, MIN_SEPARATION_PX, project_residual, solve_pose
from vlp_sim.vlp import solver as solver_mod

ROOT = Path(__file__).resolve().parents[1]

# Four LEDs at four heights (2.0-2.3 m) over the rig's footprint: not coplanar,
# no three on a line.
MAP4 = {1: np.array([-0.40, -0.30, 2.00]), 2: np.array([0.35, -0.25, 2.20]),
        3: np.array([0.30, 0.40, 2.10]), 4: np.array([-0.30, 0.35, 2.30])}

TOL_M = 1e-6
TOL_DEG = 1e-6


@pytest.fixture(scope="module")
def rig(paper_scene):
    return paper_scene.camera, paper_scene.led_map()

# ``rng`` (a seeded Generator) is a fixture of conftest.py.


def angle_err(a_deg, b_deg):
    """Smallest difference of two angles (deg), with wrap-around."""
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)


def observe(camera, led_map, pose, ids):
    uv = camera.project(np.array([led_map[i] for i in ids]), pose)
    return [(i, tuple(p)) for i, p in zip(ids, uv)]


def random_pose(rng, tilt_deg=0.0, z_max=1.2):
    x, y = rng.uniform(-0.35, 0.35, 2)
    roll, pitch = rng.uniform(-tilt_deg, tilt_deg, 2) if tilt_deg else (0.0, 0.0)
    return Pose.from_degrees(x, y, rng.uniform(0.0, z_max), rng.uniform(0.0, 360.0), roll, pitch)


def assert_no_nan(d):
    # allow_nan=False raises on NaN/inf anywhere in the structure
    json.dumps(d, allow_nan=False)


# ----------------------------------------------------------------------------- exact

@pytest.mark.parametrize("swap_heights", [False, True])
def test_exact_recovers_random_poses(rig, rng, swap_heights):
    camera, led_map = rig
    if swap_heights:
        led_map = {1: led_map[1].copy(), 2: led_map[2].copy()}
        led_map[1][2], led_map[2][2] = led_map[2][2], led_map[1][2]
    for n in range(400):
        pose = random_pose(rng)
        ids = [1, 2] if n % 2 else [2, 1]          # both orders of the observation list
        fix = solve_pose(observe(camera, led_map, pose, ids), led_map, camera, method="exact")
        assert fix.ok, fix.reason
        assert fix.method == "exact"
        assert np.linalg.norm(fix.position_m - pose.position_m) < TOL_M
        assert angle_err(fix.yaw_deg, pose.yaw_deg) < TOL_DEG
        assert 0.0 <= fix.yaw_deg < 360.0
        assert fix.residual_px < 1e-6
        assert fix.roll_deg is None and fix.pitch_deg is None   # level assumed, not estimated
        assert set(fix.leds_used) == {1, 2}


def test_exact_with_distortion(rig, rng):
    # Strong-ish barrel distortion: the solver must undistort to convergence
    # (cv2.undistortPoints' default 5 iterations leave ~1e-4 px errors here).
    camera, led_map = rig
    camera = camera.replace(dist=np.array([-0.12, 0.05, 1e-3, -5e-4, -0.01]))
    for _ in range(100):
        pose = random_pose(rng)
        fix = solve_pose(observe(camera, led_map, pose, [1, 2]), led_map, camera, method="exact")
        assert fix.ok, fix.reason
        assert np.linalg.norm(fix.position_m - pose.position_m) < TOL_M
        assert angle_err(fix.yaw_deg, pose.yaw_deg) < TOL_DEG


def test_exact_accepts_observation_objects(rig):
    @dataclass
    class Obs:
        led_id: int
        center_px: tuple

    camera, led_map = rig
    pose = Pose.from_degrees(0.1, -0.2, 0.25, 123.0)
    pairs = observe(camera, led_map, pose, [1, 2])
    a = solve_pose(pairs, led_map, camera, method="exact")
    b = solve_pose([Obs(i, np.asarray(c)) for i, c in pairs], led_map, camera, method="exact")
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.position_m, b.position_m)
    assert a.yaw_deg == b.yaw_deg


def test_exact_refines_over_more_leds():
    # With 4 LEDs and pixel noise, Gauss-Newton over all LEDs beats the best
    # pair alone: mean error 1.35 mm against 1.73 mm (ratio 0.78) measured for
    # this seed and sigma 0.5 px; asserted with a margin, ratio < 0.9.
    rng = np.random.default_rng(20190321)   # own seed: the figures below are for it
    camera = load_scene(ROOT / "scenes" / "paper_rig.toml").camera
    err_pair, err_all = [], []
    for _ in range(200):
        pose = random_pose(rng)
        obs = observe(camera, MAP4, pose, [1, 2, 3, 4])
        noisy = [(i, (u + rng.normal(0, 0.5), v + rng.normal(0, 0.5))) for i, (u, v) in obs]
        full = solve_pose(noisy, MAP4, camera, method="exact")
        i, j = solver_mod._best_pair(solver_mod._normalised([c for _, c in noisy], camera, False))
        pair = solve_pose([noisy[i], noisy[j]], MAP4, camera, method="exact")
        assert full.ok and pair.ok
        assert len(full.leds_used) == 4
        err_all.append(np.linalg.norm(full.position_m - pose.position_m))
        err_pair.append(np.linalg.norm(pair.position_m - pose.position_m))
    assert np.mean(err_all) < 0.9 * np.mean(err_pair)
    # noise-free, the refinement is exact too
    pose = Pose.from_degrees(0.2, -0.1, 0.6, 250.0)
    fix = solve_pose(observe(camera, MAP4, pose, [4, 2, 1, 3]), MAP4, camera, method="exact")
    assert np.linalg.norm(fix.position_m - pose.position_m) < TOL_M
    assert angle_err(fix.yaw_deg, pose.yaw_deg) < TOL_DEG


def test_exact_two_root_ambiguity():
    # LED 2 one metre above LED 1 and only 5 cm beside it, seen ~60 deg off
    # axis by a wide-angle camera: both roots of the quadratic put the LEDs
    # above the camera, and two LEDs cannot tell them apart (docs/design.md section 6, item 5).
    from vlp_sim.sim.camera import Camera
    cam = Camera(width=4000, height=4000, fx=500.0, fy=500.0, cx=1999.5, cy=1999.5)
    led_map = {1: np.array([0.0, 0.0, 2.0]), 2: np.array([0.05, 0.0, 3.0]),
               3: np.array([-0.8, 0.6, 2.2])}
    truth = Pose.from_degrees(-1.0, 0.0, 1.5, 0.0)
    # q1 = (2, 0), q2 = (0.7, 0): roots h1 = 0.5 (truth) and 0.2885 / 0.5 = 0.577 m
    q = [((led_map[k][0] + 1.0) / (led_map[k][2] - 1.5), 0.0) for k in (1, 2)]
    a, b = q[0][0] - q[1][0], 1.0 * q[1][0]
    roots = np.roots([a * a, -2 * a * b, b * b - 0.05 ** 2])
    assert np.all(roots > 0) and np.isclose(roots, 0.5).any()
    two = solve_pose(observe(cam, led_map, truth, [1, 2]), led_map, cam, method="exact")
    assert two.ok and two.residual_px < 1e-6
    # Documented tie-break: the root nearest the equal-height estimate 0.05/1.3 m
    h1 = 2.0 - two.position_m[2]
    assert np.isclose(h1, min(roots, key=lambda r: abs(r - 0.05 / 1.3)), atol=1e-9)
    # The other root is a real pose (yaw 180 deg, on the far side) with the same
    # two images; when it is the truth, a third LED decides by residual.
    r = max(roots)
    mirror = Pose.from_degrees(2.0 * r, 0.0, 2.0 - r, 180.0)
    np.testing.assert_allclose(cam.project(np.array([led_map[1], led_map[2]]), mirror),
                               cam.project(np.array([led_map[1], led_map[2]]), truth), atol=1e-9)
    for pose in (truth, mirror):
        three = solve_pose(observe(cam, led_map, pose, [1, 2, 3]), led_map, cam, method="exact")
        assert three.ok and np.linalg.norm(three.position_m - pose.position_m) < TOL_M
        assert angle_err(three.yaw_deg, pose.yaw_deg) < TOL_DEG


# ----------------------------------------------------------------------------- paper

def paper_model(pose, L1, L2):
    """The paper's estimate computed from true geometry (not from pixels).

    a_k = R(-yaw) (L_k - C)_xy / h_k are the exact normalised image points;
    Eq. 7 H = d12 / |a1 - a2|, Eq. 8 Z = z1 - H, Eqs. 9-12: C_xy = midpoint -
    H R(yaw_est) mean(a), yaw_est = angle(L1 - L2) - angle(a1 - a2).
    """
    C = pose.position_m
    Rinv = rot_z(-pose.yaw_rad)[:2, :2]
    a = [Rinv @ (L[:2] - C[:2]) / (L[2] - C[2]) for L in (L1, L2)]
    H = np.linalg.norm(L1[:2] - L2[:2]) / np.linalg.norm(a[0] - a[1])
    d_img, d_world = a[0] - a[1], L1[:2] - L2[:2]
    yaw = math.atan2(d_world[1], d_world[0]) - math.atan2(d_img[1], d_img[0])
    xy = 0.5 * (L1[:2] + L2[:2]) - H * rot_z(yaw)[:2, :2] @ (0.5 * (a[0] + a[1]))
    return np.array([xy[0], xy[1], L1[2] - H]), math.degrees(yaw) % 360.0


def test_paper_bias_on_rig(rig):
    camera, led_map = rig
    grid = [-0.3, -0.1, 0.1, 0.3]                     # docs/design.md section 11 test points
    err3, errxy, dz = [], [], []
    for yaw in (0.0, 77.0, 200.0, 315.0):             # the bias is yaw-invariant: check it
        for z in (0.0, 0.1, 0.2, 0.3):
            for x in grid:
                for y in grid:
                    pose = Pose.from_degrees(x, y, z, yaw)
                    fix = solve_pose(observe(camera, led_map, pose, [2, 1]), led_map, camera,
                                     method="paper")
                    assert fix.ok and fix.method == "paper", fix.reason
                    want_pos, want_yaw = paper_model(pose, led_map[1], led_map[2])
                    assert np.linalg.norm(fix.position_m - want_pos) < 1e-9
                    assert angle_err(fix.yaw_deg, want_yaw) < 1e-9
                    d = fix.position_m - pose.position_m
                    err3.append(np.linalg.norm(d))
                    errxy.append(np.hypot(d[0], d[1]))
                    dz.append(d[2])
                    assert fix.residual_px > 0.1          # the bias shows in the reprojection
    err3, errxy, dz = map(np.asarray, (err3, errxy, dz))
    # Measured with paper_model above (and the solver, identically) over the
    # 4 x 4 grid at heights 0-0.3 m: mean 3-D error 0.0997 m (max 0.190 m),
    # mean horizontal error 0.0249 m (max 0.047 m), mean height error -0.0955 m.
    # H of Eq. 7 lies between h1 and h2, so |dz| < z2 - z1 = 0.20 m.
    assert 0.095 < err3.mean() < 0.105
    assert 0.185 < err3.max() < 0.195
    assert 0.020 < errxy.mean() < 0.030
    assert np.all(dz < 0) and np.all(np.abs(dz) < 0.20)
    # The exact solver on the same inputs has no bias.
    pose = Pose.from_degrees(0.3, 0.3, 0.0, 0.0)
    fix = solve_pose(observe(camera, led_map, pose, [1, 2]), led_map, camera, method="exact")
    assert np.linalg.norm(fix.position_m - pose.position_m) < TOL_M


def test_paper_exact_when_heights_equal(rig, rng):
    # With z1 = z2, Eq. 7 holds and the paper's method is exact: its only bias
    # is the equal-height assumption.
    camera, _ = rig
    led_map = {1: np.array([-0.33, -0.33, 2.0]), 2: np.array([0.33, 0.33, 2.0])}
    for _ in range(100):
        pose = random_pose(rng)
        fix = solve_pose(observe(camera, led_map, pose, [1, 2]), led_map, camera, method="paper")
        assert np.linalg.norm(fix.position_m - pose.position_m) < TOL_M
        assert angle_err(fix.yaw_deg, pose.yaw_deg) < TOL_DEG


def test_fig6_case_analysis_is_atan2():
    # The quadrant fold of Figure 6 must equal a four-quadrant atan2, axes included.
    angles = np.concatenate([np.arange(0.0, 360.0, 0.7), [0, 90, 180, 270]])
    for a in angles:
        di, dj = math.cos(math.radians(a)), math.sin(math.radians(a))
        if abs(di) < 1e-15:
            di = 0.0
        if abs(dj) < 1e-15:
            dj = 0.0
        got = solver_mod._image_angle_fig6(di, dj)
        assert 0.0 <= got < 360.0
        assert angle_err(got, math.degrees(math.atan2(dj, di))) < 1e-9


# ----------------------------------------------------------------------------- gravity

def test_gravity_recovers_tilted_camera(rig, rng):
    camera, led_map = rig
    for _ in range(200):
        pose = random_pose(rng, tilt_deg=5.0)
        obs = observe(camera, led_map, pose, [1, 2])
        g = (pose.roll_deg, pose.pitch_deg)
        fix = solve_pose(obs, led_map, camera, method="exact", gravity=g)
        assert fix.ok, fix.reason
        assert np.linalg.norm(fix.position_m - pose.position_m) < TOL_M
        assert angle_err(fix.yaw_deg, pose.yaw_deg) < TOL_DEG
        assert (fix.roll_deg, fix.pitch_deg) == pytest.approx(g, abs=1e-12)
        assert fix.residual_px < 1e-6
        level = solve_pose(obs, led_map, camera, method="exact")
        if max(abs(pose.roll_deg), abs(pose.pitch_deg)) >= 1.0:
            # 1 deg of tilt moves the ray by ~h * 0.017 = 1-3.5 cm at h = 0.8-2.2 m
            assert not level.ok or np.linalg.norm(level.position_m - pose.position_m) > 5e-3


# ----------------------------------------------------------------------------- pnp

def check_full_pose(fix, pose, tol_m=TOL_M, tol_deg=TOL_DEG):
    assert fix.ok, fix.reason
    assert np.linalg.norm(fix.position_m - pose.position_m) < tol_m
    assert angle_err(fix.yaw_deg, pose.yaw_deg) < tol_deg
    assert angle_err(fix.roll_deg, pose.roll_deg) < tol_deg
    assert angle_err(fix.pitch_deg, pose.pitch_deg) < tol_deg


def test_pnp_four_leds_full_pose(rig, rng):
    camera, _ = rig
    for n in range(150):
        pose = random_pose(rng, tilt_deg=10.0)
        ids = list(rng.permutation([1, 2, 3, 4]))
        fix = solve_pose(observe(camera, MAP4, pose, ids), MAP4, camera, method="pnp")
        check_full_pose(fix, pose)
        assert fix.method == "pnp" and fix.residual_px < 1e-6


def test_pnp_four_coplanar_leds(rig, rng):
    # All LEDs at one ceiling height: coplanar points, a case SQPnP must handle.
    camera, _ = rig
    flat = {k: np.array([v[0], v[1], 2.1]) for k, v in MAP4.items()}
    for _ in range(50):
        pose = random_pose(rng, tilt_deg=10.0)
        check_full_pose(solve_pose(observe(camera, flat, pose, [1, 2, 3, 4]), flat, camera,
                                   method="pnp"), pose)


def test_pnp_three_leds(rig, rng):
    # Three points: up to four exact P3P roots. Level camera: the most upright
    # root is the truth. Tilted camera: the IMU's gravity picks the root.
    camera, _ = rig
    for _ in range(100):
        pose = random_pose(rng)
        check_full_pose(solve_pose(observe(camera, MAP4, pose, [1, 2, 3]), MAP4, camera,
                                   method="pnp"), pose)
        pose = random_pose(rng, tilt_deg=10.0)
        fix = solve_pose(observe(camera, MAP4, pose, [3, 1, 2]), MAP4, camera, method="pnp",
                         gravity=(pose.roll_deg, pose.pitch_deg))
        check_full_pose(fix, pose)


def test_auto_dispatch(rig):
    camera, led_map = rig
    pose = Pose.from_degrees(0.05, 0.1, 0.2, 40.0, 2.0, -1.0)
    assert solve_pose(observe(camera, led_map, pose, [1, 2]), led_map, camera).method == "exact"
    fix = solve_pose(observe(camera, MAP4, pose, [1, 2, 3, 4]), MAP4, camera)
    assert fix.method == "pnp"
    check_full_pose(fix, pose)
    # Three LEDs on a line: PnP is degenerate, auto falls back to the level model.
    line = {1: np.array([-0.3, -0.3, 2.0]), 2: np.array([0.0, 0.0, 2.1]), 3: np.array([0.3, 0.3, 2.2])}
    level = Pose.from_degrees(0.1, -0.2, 0.3, 10.0)
    obs = observe(camera, line, level, [1, 2, 3])
    assert not solve_pose(obs, line, camera, method="pnp").ok
    fix = solve_pose(obs, line, camera, method="auto")
    assert fix.ok and fix.method == "exact"
    assert np.linalg.norm(fix.position_m - level.position_m) < TOL_M
    one = solve_pose(obs[:1], line, camera)
    assert not one.ok and "one LED" in one.reason


# ----------------------------------------------------------------------------- failures

def _failure_cases(camera, led_map):
    pose = Pose.from_degrees(0.1, 0.1, 0.1, 30.0)
    good = observe(camera, led_map, pose, [1, 2])
    (u1, v1), (u2, v2) = good[0][1], good[1][1]
    # q1 = (0.1, 0.5), q2 = (0, 0.5) with LED 2 1 m higher and 1 cm away:
    # |a x b| = 0.05 > |a| D = 0.001, so the quadratic has no real root.
    norootmap = {1: np.array([0.0, 0.0, 2.0]), 2: np.array([0.01, 0.0, 3.0])}
    f, cx, cy = camera.fx, camera.cx, camera.cy
    noroot = [(1, (cx + 0.1 * f, cy + 0.5 * f)), (2, (cx, cy + 0.5 * f))]
    # q1 = (0.9, 0), q2 = (1, 0): a.b < 0 and |b| > D, both roots negative.
    negroot = [(1, (cx + 0.9 * f, cy)), (2, (cx + 1.0 * f, cy))]
    return {
        "zero LEDs": ([], led_map, {}),
        "one LED": (good[:1], led_map, {}),
        "coincident images": ([(1, (u1, v1)), (2, (u1 + 0.3, v1 - 0.3))], led_map, {}),
        "unknown id": ([good[0], (7, (u2, v2))], led_map, {}),
        "duplicate id": ([good[0], (1, (u2, v2))], led_map, {}),
        "nan pixel": ([good[0], (2, (math.nan, v2))], led_map, {}),
        "inf pixel": ([good[0], (2, (u2, math.inf))], led_map, {}),
        "malformed item": ([good[0], (2, (u2,))], led_map, {}),
        "non-finite map": (good, {1: led_map[1], 2: np.array([0.3, math.nan, 2.2])}, {}),
        "no real root": (noroot, norootmap, {"method": "exact"}),
        "negative roots": (negroot, norootmap, {"method": "exact"}),
        "pnp with two LEDs": (good, led_map, {"method": "pnp"}),
        "gravity upside down": (good, led_map, {"gravity": (170.0, 0.0)}),
        "gravity not finite": (good, led_map, {"gravity": (math.nan, 0.0)}),
    }


def _failure_params():
    scene = load_scene(ROOT / "scenes" / "paper_rig.toml")
    for case, (_obs, _m, kw) in _failure_cases(scene.camera, scene.led_map()).items():
        # a case that names its method runs with that one only
        for method in [kw["method"]] if "method" in kw else ["auto", "paper", "exact", "pnp"]:
            yield pytest.param(case, method, id=f"{case}-{method}")


@pytest.mark.parametrize("case, method", list(_failure_params()))
def test_failure_cases(rig, case, method):
    camera, led_map = rig
    obs, m, kw = _failure_cases(camera, led_map)[case]
    kw = dict(kw, method=method)
    fix = solve_pose(obs, m, camera, **kw)
    assert fix.status == "failed" and not fix.ok
    assert fix.reason and "\n" not in fix.reason
    assert fix.position_m is None and fix.yaw_deg is None and fix.residual_px is None
    d = fix.to_dict()
    assert_no_nan(d)
    assert d["status"] == "failed" and d["position_m"] is None


def test_failure_reasons_name_the_problem(rig):
    camera, led_map = rig
    cases = _failure_cases(camera, led_map)
    expect = {"zero LEDs": "no LEDs", "one LED": "one LED", "coincident images": "coincide",
              "unknown id": "not in the LED map", "duplicate id": "more than once",
              "nan pixel": "non-finite", "no real root": "no real", "negative roots": "above the camera",
              "pnp with two LEDs": "at least 3", "gravity upside down": "look upwards"}
    for case, words in expect.items():
        obs, m, kw = cases[case]
        assert words in solve_pose(obs, m, camera, **kw).reason, case


def test_coincidence_threshold(rig):
    camera, led_map = rig
    u, v = 1000.0, 700.0
    d = MIN_SEPARATION_PX
    assert "coincide" in solve_pose([(1, (u, v)), (2, (u + 0.99 * d, v))], led_map, camera).reason
    assert "coincide" not in solve_pose([(1, (u, v)), (2, (u + 1.01 * d, v))], led_map, camera).reason


def test_unknown_method_raises(rig):
    camera, led_map = rig
    with pytest.raises(ValueError, match="unknown solver method"):
        solve_pose([], led_map, camera, method="magic")


# ----------------------------------------------------------------------------- Fix API

def test_fix_to_dict_and_residual(rig):
    camera, led_map = rig
    pose = Pose.from_degrees(-0.2, 0.3, 0.2, 359.9999)
    obs = observe(camera, led_map, pose, [1, 2])
    fix = solve_pose(obs, led_map, camera, method="paper")
    d = fix.to_dict()
    assert_no_nan(d)
    assert d["status"] == "ok" and len(d["position_m"]) == 3 and d["leds_used"] == [1, 2]
    assert project_residual(fix, obs, led_map, camera) == pytest.approx(fix.residual_px, rel=1e-9)
    per = project_residual(fix, obs, led_map, camera, per_led=True)
    assert math.sqrt(np.mean(np.square(per))) == pytest.approx(fix.residual_px, rel=1e-9)
    assert fix.pose.position_m == pytest.approx(fix.position_m)
    with pytest.raises(ValueError):
        project_residual(Fix.failed("x"), obs, led_map, camera)
    with pytest.raises(ValueError):
        Fix("ok", [0.0, math.nan, 0.0], 0.0, 0.0)
    # numpy integer IDs come back as plain ints (JSON-able)
    f2 = solve_pose([(np.int64(i), c) for i, c in obs], led_map, camera)
    json.dumps(f2.to_dict(), allow_nan=False)


# ----------------------------------------------------------------------------- properties

_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_ids = st.sampled_from([1, 2, 3, 4, 99, "a"])
_obs = st.lists(st.tuples(_ids, st.tuples(_finite, _finite)), max_size=5)
_pos = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10))
_maps = st.dictionaries(st.sampled_from([1, 2, 3, 4]), _pos, min_size=0, max_size=4)
_grav = st.none() | st.tuples(st.floats(-120, 120), st.floats(-120, 120))
_method = st.sampled_from(["auto", "paper", "exact", "pnp"])


def _check_fix(fix):
    assert isinstance(fix, Fix)
    assert_no_nan(fix.to_dict())
    if fix.ok:
        assert np.all(np.isfinite(fix.position_m))
        assert 0.0 <= fix.yaw_deg < 360.0
        assert math.isfinite(fix.residual_px) and fix.residual_px >= 0
        assert fix.reason == ""
    else:
        assert fix.reason


_CAMERA = load_scene(ROOT / "scenes" / "paper_rig.toml").camera


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obs=_obs, led_map=_maps, method=_method, gravity=_grav)
def test_property_arbitrary_inputs_never_raise(obs, led_map, method, gravity):
    _check_fix(solve_pose(obs, led_map, _CAMERA, method=method, gravity=gravity))


_px = st.floats(-5e3, 5e3) | _finite
_obs_known = st.lists(st.tuples(st.sampled_from([1, 2, 3, 4]), st.tuples(_px, _px)),
                      min_size=2, max_size=4, unique_by=lambda t: t[0])
_full_maps = st.fixed_dictionaries({k: _pos for k in (1, 2, 3, 4)})


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obs=_obs_known, led_map=_full_maps, method=_method, gravity=_grav)
def test_property_known_ids_random_geometry(obs, led_map, method, gravity):
    # Well-formed input (known, distinct IDs) with random pixels and LED
    # positions, so that the solvers themselves run on nonsense geometry.
    _check_fix(solve_pose(obs, led_map, _CAMERA, method=method, gravity=gravity))


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-0.35, 0.35), y=st.floats(-0.35, 0.35), z=st.floats(0, 1.9),
       yaw=st.floats(0, 360), roll=st.floats(-15, 15), pitch=st.floats(-15, 15),
       noise=st.lists(st.floats(-3, 3), min_size=8, max_size=8),
       n=st.integers(2, 4), method=_method, use_gravity=st.booleans())
def test_property_plausible_inputs(x, y, z, yaw, roll, pitch, noise, n, method, use_gravity):
    # Near-real inputs (projected LEDs plus up to 3 px of error): still never
    # raises or returns NaN, and a fix lies in the room: below the lowest LED
    # (2.0 m), at most 25 cm under the floor and within 1.5 m of the LEDs' centre
    # (6000 random draws of these inputs: z in [-0.11, 2.0), |x|, |y| <= 1.15 m, an
    # unknown tilt of up to 15 deg moving the fix by up to ~2 m x tan(15 deg)). With
    # the tilt known and two LEDs the exact solver is within 10 cm (measured: 2.4 cm).
    pose = Pose.from_degrees(x, y, z, yaw, roll, pitch)
    ids = [1, 2, 3, 4][:n]
    obs = observe(_CAMERA, MAP4, pose, ids)
    obs = [(i, (u + noise[2 * k], v + noise[2 * k + 1])) for k, (i, (u, v)) in enumerate(obs)]
    fix = solve_pose(obs, MAP4, _CAMERA, method=method,
                     gravity=(roll, pitch) if use_gravity else None)
    _check_fix(fix)
    if fix.ok:
        fx, fy, fz = fix.position_m
        assert -0.25 <= fz < 2.0 and abs(fx) <= 1.5 and abs(fy) <= 1.5, fix
        if method == "exact" and use_gravity and n == 2:
            assert np.linalg.norm(fix.position_m - pose.position_m) < 0.10, fix
