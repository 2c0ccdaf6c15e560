"""Batch solving (vlp_sim.vlp.solver_batch) against the one-at-a-time solver: same fixes, same reasons.

Agreement is to 1e-12 (m, deg) for positions and yaw, 1e-9 px for residuals
(NumPy's arctan2 and the closed-form distortion differ from math / OpenCV in the
last bits); statuses, reasons, methods, LEDs used and tilts are identical.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import vlp_sim as v
from vlp_sim.sim.camera import Pose
from vlp_sim.vlp.solver import solve_pose
from vlp_sim.vlp.solver_batch import CHUNK_ROWS, solve_exact_batch, solve_pose_batch

from helpers import PAPER_SCENE


@pytest.fixture(scope="module")
def rig():
    s = v.load_scene(PAPER_SCENE)
    return s.camera, s.led_map()


def _rows(ids, px):
    return [[(a, tuple(p[0])), (b, tuple(p[1]))] for (a, b), p in zip(ids, px)]


def assert_same(batch, refs):
    assert len(batch) == len(refs)
    for k, ref in enumerate(refs):
        got = batch.fix(k) if hasattr(batch, "fix") else batch[k]
        assert got.status == ref.status, (k, got.reason, ref.reason)
        assert got.reason == ref.reason, k
        assert got.method == ref.method, k
        assert got.leds_used == ref.leds_used, k
        assert got.roll_deg == ref.roll_deg and got.pitch_deg == ref.pitch_deg, k
        if ref.ok:
            assert np.all(np.isfinite(got.position_m)) and math.isfinite(got.yaw_deg)
            assert np.abs(got.position_m - ref.position_m).max() <= 1e-12, k
            dyaw = abs((got.yaw_deg - ref.yaw_deg + 180.0) % 360.0 - 180.0)
            assert dyaw <= 1e-12 and 0.0 <= got.yaw_deg < 360.0, k
            assert abs(got.residual_px - ref.residual_px) <= 1e-9, k


def _random_pixels(camera, led_map, n, rng, tilt_deg=0.0, noise_px=0.3):
    P = np.array([led_map[1], led_map[2]])
    px = np.empty((n, 2, 2))
    tilts = np.zeros((n, 2))
    for k in range(n):
        r, p = rng.uniform(-tilt_deg, tilt_deg, 2) if tilt_deg else (0.0, 0.0)
        tilts[k] = r, p
        pose = Pose.from_degrees(*rng.uniform(-0.35, 0.35, 2), rng.uniform(0.0, 1.5), rng.uniform(0, 360), r, p)
        px[k] = camera.project(P, pose)
    return px + rng.normal(0.0, noise_px, px.shape), tilts


def test_random_poses_match_the_scalar_solver(rig):
    camera, lm = rig
    rng = np.random.default_rng(3)
    n = CHUNK_ROWS + 517           # more than one chunk
    px, _ = _random_pixels(camera, lm, n, rng)
    ids = np.tile([1, 2], (n, 1))
    out = solve_exact_batch(ids, px, lm, camera)
    refs = [solve_pose(r, lm, camera, method="exact") for r in _rows(ids, px)]
    assert out.ok.all()
    assert_same(out, refs)
    assert not np.isnan(out.position_m[out.ok]).any()


def test_tilted_poses_with_gravity_and_a_distorted_lens(rig):
    camera, lm = rig
    cam = camera.replace(dist=np.array([-0.08, 0.01, 1e-4, -2e-4, 0.0]))
    rng = np.random.default_rng(4)
    px, tilts = _random_pixels(cam, lm, 600, rng, tilt_deg=8.0)
    ids = np.tile([2, 1], (600, 1))
    px = px[:, ::-1]   # the order of the LEDs in a row is the caller's
    out = solve_exact_batch(ids, px, lm, cam, gravity=tilts)
    refs = [solve_pose(r, lm, cam, method="exact", gravity=tuple(g)) for r, g in zip(_rows(ids, px), tilts)]
    assert out.ok.mean() > 0.99
    assert_same(out, refs)
    # One gravity for every row, and none.
    out1 = solve_exact_batch(ids[:50], px[:50], lm, cam, gravity=(1.5, -2.0))
    assert_same(out1, [solve_pose(r, lm, cam, method="exact", gravity=(1.5, -2.0)) for r in _rows(ids[:50], px[:50])])


def test_failure_rows_give_the_scalar_reasons(rig):
    camera, lm = rig
    lm = dict(lm, bad=("x", 1, 2), nanled=(0.0, float("nan"), 2.0), short=(1.0, 2.0))
    rng = np.random.default_rng(5)
    good, _ = _random_pixels(camera, lm, 1, rng)
    g = good[0]
    far = np.array([[10.0, 10.0], [2000.0, 1500.0]])    # too far apart for the map: no real height
    rows = [
        ((1, 2), g), ((1, 2), [[np.nan, 3.0], g[1]]), ((1, 2), [g[0], [np.inf, 1.0]]),
        ((7, 2), g), ((1, 7), g), ((1, 1), g), ((2, 2), [g[0], g[0]]),
        ((1, 2), [g[0], g[0] + 0.5]), ((1, "bad"), g), ((1, "nanled"), g), (("short", 2), g),
        ((1, 2), far), ((1, 2), [[1023.5, 767.5], [1023.5, 767.5 + 5.0]]),
        ((1.0, 2), g), ((np.int64(1), np.int32(2)), g), ((True, 2), g),
    ]
    ids = np.empty((len(rows), 2), dtype=object)
    ids[:] = [r[0] for r in rows]
    px = np.array([np.asarray(r[1], float) for r in rows])
    out = solve_exact_batch(ids, px, lm, camera, method="auto")
    refs = [solve_pose([(a, tuple(p[0])), (b, tuple(p[1]))], lm, camera, method="auto")
            for (a, b), p in zip(ids.tolist(), px)]
    assert_same(out, refs)
    reasons = set(out.reason[~out.ok])
    assert {"LED 1 observed more than once", "LED 7 is not in the LED map",
            "images of LEDs 1 and 2 coincide (< 1 px apart)"} <= reasons
    assert len(reasons) >= 8
    assert np.isnan(out.position_m[~out.ok]).all()
    assert out.leds_used[3] == () and out.leds_used[0] == (1, 2)


def test_gravity_failures_per_row(rig):
    camera, lm = rig
    rng = np.random.default_rng(6)
    px, _ = _random_pixels(camera, lm, 6, rng)
    px[5] = [[5.0, 5.0], [2040.0, 1530.0]]       # rays near the horizon once tilted 85 deg
    grav = np.array([[0.0, 0.0], [np.nan, 1.0], [95.0, 0.0], [0.0, -90.0], [3.0, 2.0], [85.0, 0.0]])
    ids = np.tile([1, 2], (6, 1))
    out = solve_exact_batch(ids, px, lm, camera, gravity=grav)
    refs = [solve_pose(r, lm, camera, method="exact", gravity=tuple(g)) for r, g in zip(_rows(ids, px), grav)]
    assert_same(out, refs)
    assert not out.ok[1] and "not finite" in out.reason[1]
    assert not out.ok[2] and "would not look upwards" in out.reason[2]


def test_overflowing_rows_go_to_the_scalar_solver(rig):
    camera, lm = rig
    huge = camera.replace(fx=1e300, fy=1e300)
    rng = np.random.default_rng(7)
    px, _ = _random_pixels(camera, lm, 3, rng)
    ids = np.tile([1, 2], (3, 1))
    out = solve_exact_batch(ids, px, lm, huge)
    assert_same(out, [solve_pose(r, lm, huge, method="exact") for r in _rows(ids, px)])
    assert not out.ok.any()


def test_solve_pose_batch_mixed_rows(rig):
    camera, lm = rig
    map4 = {**lm, 3: np.array([0.3, -0.3, 2.1]), 4: np.array([-0.3, 0.3, 2.3])}
    rng = np.random.default_rng(8)
    pose = Pose.from_degrees(0.05, -0.1, 0.2, 33.0)
    uv = camera.project(np.array([map4[i] for i in (1, 2, 3, 4)]), pose)
    two = [(1, tuple(uv[0])), (2, tuple(uv[1]))]
    rows = [two, two[:1], [], [(i, tuple(uv[i - 1])) for i in (1, 2, 3, 4)], "garbage", [(1, "x"), (2, (1, 2))],
            [(3, tuple(uv[2])), (4, tuple(uv[3]))], None]
    for method in ("auto", "exact", "paper", "pnp"):
        got = solve_pose_batch(rows, map4, camera, method=method)
        assert_same(got, [solve_pose(r, map4, camera, method=method) for r in rows])
    grav = [None, (1.0, 2.0), None, (0.5, 0.5), None, None, ("a", 1), (1.0, 1.0)]
    got = solve_pose_batch(rows, map4, camera, gravity=grav)
    assert_same(got, [solve_pose(r, map4, camera, gravity=g) for r, g in zip(rows, grav)])
    got = solve_pose_batch(rows, map4, camera, gravity=(2.0, -1.0))
    assert_same(got, [solve_pose(r, map4, camera, gravity=(2.0, -1.0)) for r in rows])
    del rng


def test_batch_argument_errors(rig):
    camera, lm = rig
    with pytest.raises(ValueError, match="shape"):
        solve_exact_batch(np.zeros((3, 3)), np.zeros((3, 2, 2)), lm, camera)
    with pytest.raises(ValueError, match="shape"):
        solve_exact_batch(np.zeros((3, 2)), np.zeros((2, 2, 2)), lm, camera)
    with pytest.raises(TypeError, match="led_map"):
        solve_exact_batch(np.zeros((1, 2)), np.zeros((1, 2, 2)), None, camera)
    with pytest.raises(TypeError, match="camera"):
        solve_exact_batch(np.zeros((1, 2)), np.zeros((1, 2, 2)), lm, "camera")
    with pytest.raises(ValueError, match="method"):
        solve_exact_batch(np.zeros((1, 2)), np.zeros((1, 2, 2)), lm, camera, method="pnp")
    with pytest.raises(ValueError, match="gravity"):
        solve_exact_batch(np.zeros((2, 2)), np.zeros((2, 2, 2)), lm, camera, gravity=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="gravity has 1 entries"):
        solve_pose_batch([[], []], lm, camera, gravity=[None])
    empty = solve_exact_batch(np.zeros((0, 2), int), np.zeros((0, 2, 2)), lm, camera)
    assert len(empty) == 0 and empty.fixes() == []


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from([1, 2, 3]), st.sampled_from([1, 2, 3]),
                          st.lists(st.one_of(st.floats(-1e4, 1e4), st.sampled_from([np.nan, np.inf, 0.0, 1023.5])),
                                   min_size=4, max_size=4)), min_size=1, max_size=12),
       st.one_of(st.none(), st.tuples(st.floats(-100, 100), st.floats(-100, 100))))
def test_property_any_pixels_match_the_scalar_solver(rig, rows, gravity):
    camera, lm = rig
    ids = np.array([(a, b) for a, b, _ in rows], dtype=np.int64)
    px = np.array([np.reshape(p, (2, 2)) for _, _, p in rows], float)
    out = solve_exact_batch(ids, px, lm, camera, gravity=gravity)
    refs = [solve_pose(r, lm, camera, method="exact", gravity=gravity) for r in _rows(ids.tolist(), px)]
    assert_same(out, refs)
