"""Renderer: labels, geometry, linearity, stripes, brute-force agreement, determinism."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.sim.composite import composite
from vlp_sim.sim.render import Renderer, render_reference

from helpers import small_camera, with_profiles

# Poses covering every yaw quadrant, the paper's heights and one tilted camera.
POSES = [
    v.Pose.from_degrees(0.0, 0.0, 0.0, 0.0),
    v.Pose.from_degrees(-0.3, 0.1, 0.2, 95.0),
    v.Pose.from_degrees(0.1, 0.3, 0.1, 200.0),
    v.Pose.from_degrees(0.3, -0.3, 0.3, 300.0, 3.0, -2.0),
]


def filled_centre(basis: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Intensity-weighted centre of the LED's filled image in a fully-on basis.

    The mask is the component above half the peak that contains ``near``, grown by
    two pixels to take in the partly covered rim; the LED also lights walls next to
    it, so a low absolute threshold would pull the centre towards them.
    """
    m = (basis > 0.5 * basis.max()).astype(np.uint8)
    _, lab = cv2.connectedComponents(m)
    k = lab[int(round(near[1])), int(round(near[0]))]
    assert k > 0, "label pixel is not inside the LED image"
    grown = cv2.dilate((lab == k).astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool)
    ys, xs = np.nonzero(grown)
    w = basis[grown]
    return np.array([np.sum(xs * w) / w.sum(), np.sum(ys * w) / w.sum()])


def test_labels_match_projectpoints(paper_scene, paper_renderer):
    for i, pose in enumerate(POSES):
        bases = paper_renderer.bases(pose, seed=1, pose_index=i)
        labels = paper_renderer.frame(bases, seed=1).labels
        K = np.array(labels["camera"]["K"])
        dist = np.array(labels["camera"]["dist"])
        R = np.array(labels["pose"]["R_world_from_camera"])
        C = np.array(labels["pose"]["position_m"])
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        rvec, _ = cv2.Rodrigues(R.T)
        for led in labels["leds"]:
            uv, _ = cv2.projectPoints(np.array([led["position_m"]]), rvec, -R.T @ C, K, dist)
            assert np.abs(uv.reshape(2) - np.array(led["pixel"])).max() < 0.01
            assert led["visible"]
            # The label's box holds the label's centre.
            u0, v0, u1, v1 = led["bbox"]
            assert u0 < led["pixel"][0] < u1 and v0 < led["pixel"][1] < v1


@pytest.mark.slow
def test_rendered_led_centre_matches_label(paper_scene, paper_renderer):
    """Each LED's filled image is centred on its label to < 0.3 px (measured: < 0.05 px)."""
    errs = []
    for i, pose in enumerate(POSES):
        bases = paper_renderer.bases(pose, seed=2, pose_index=i)
        for led in paper_scene.leds:
            label = paper_scene.camera.project(led.position_m[None], pose)[0]
            c = filled_centre(bases.bases[led.id], label)
            errs.append(np.linalg.norm(c - label))
    assert max(errs) < 0.3, errs


def test_small_camera_centre_and_principal_point(paper_scene):
    """A non-ideal principal point and a small film still put the LED where the labels say."""
    cam = small_camera(paper_scene, 200, 150, 220.0).replace(cx=96.25, cy=80.5)
    r = Renderer(paper_scene)
    pose = v.Pose.from_degrees(0.05, -0.1, 0.6, 33.0)
    b = r.render_bases(pose, seed=3, camera=cam, windowed=False, spp=256)
    for led in paper_scene.leds:
        label = cam.project(led.position_m[None], pose)[0]
        assert np.linalg.norm(filled_centre(b.bases[led.id], label) - label) < 0.3


def test_distorted_camera_centre(paper_scene):
    """With Brown-Conrady distortion the rendered LED sits at cv2.projectPoints' pixel."""
    cam = small_camera(paper_scene, 240, 180, 220.0).replace(dist=np.array([-0.3, 0.08, 0.001, -0.002, 0.0]))
    r = Renderer(paper_scene)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 160.0)
    b = r.render_bases(pose, seed=3, camera=cam, windowed=True, spp=256)
    for led in paper_scene.leds:
        label = cam.project(led.position_m[None], pose)[0]
        assert np.linalg.norm(filled_centre(b.bases[led.id], label) - label) < 0.3


def test_linearity_all_on_equals_sum_of_bases(paper_scene):
    """All-on = ambient + sum of bases: to float rounding with shared seeds, and
    within Monte Carlo noise (5 sigma of the window mean) with independent seeds."""
    cam = small_camera(paper_scene, 160, 120, 200.0)
    r = Renderer(paper_scene)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 10.0)
    b = r.render_bases(pose, seed=5, camera=cam, windowed=False, spp=64)
    sum_b = b.ambient + sum(b.bases.values())
    on = {led.id: 1.0 for led in paper_scene.leds}
    same = r.render_state(pose, on, ambient=True, seed=5, camera=cam, windowed=False, spp=64)
    assert np.allclose(same, sum_b, rtol=1e-5, atol=1e-7)
    other = r.render_state(pose, on, ambient=True, seed=99, camera=cam, windowed=False, spp=64)
    diff = other - sum_b
    assert not np.array_equal(other, sum_b)  # really independent samples
    # The whole-image mean of the difference is zero within its standard error.
    se = diff.std() / np.sqrt(diff.size)
    assert abs(diff.mean()) < 5 * se + 1e-7


@pytest.mark.parametrize("freq,duty", [(2000.0, 0.3), (5000.0, 0.6), (1200.0, 0.5)])
def test_stripe_period_and_duty(paper_scene, freq, duty):
    """Stripe period = 1 / (f T_row) within 1 %, bright fraction = duty within 0.05."""
    scene = with_profiles(paper_scene, {1: (freq, duty), 2: (freq, duty)})
    cam = scene.camera.replace(width=320, height=320, cx=159.5, cy=159.5)
    r = Renderer(scene)
    led = scene.led(1)
    # Camera 0.6 m under LED 1: its image is 0.1 / 1.4 * 937.5 = 67 px across.
    pose = v.Pose.from_degrees(led.position_m[0], led.position_m[1], 0.6, 0.0)
    b = r.render_bases(pose, seed=4, camera=cam, windowed=False, spp=16)
    frame = composite(b, {1: 1.234e-4, 2: 0.0})
    basis = b.bases[1]
    rows = np.nonzero(basis[:, 160] > 0.9)[0]  # rows crossing the disc's centre column
    # On-fraction of each row, read off the frame against the LED's fully-on image.
    w = frame[rows, 150:170].sum(axis=1) / basis[rows, 150:170].sum(axis=1)
    t = rows.astype(float)
    up = [t[i] + (0.5 - w[i]) / (w[i + 1] - w[i]) for i in range(len(w) - 1) if w[i] < 0.5 <= w[i + 1]]
    down = [t[i] + (w[i] - 0.5) / (w[i] - w[i + 1]) for i in range(len(w) - 1) if w[i] >= 0.5 > w[i + 1]]
    expected = 1.0 / (freq * cam.row_time_s)
    # A rising edge up[k] is followed by a falling edge; periods from the edges' spacing.
    edges = up if len(up) >= 2 else down
    assert len(edges) >= 2, "need two stripes of the same kind"
    period = (edges[-1] - edges[0]) / (len(edges) - 1)
    assert abs(period / expected - 1) < 0.01, (period, expected)
    # Bright fraction from the rows covered by whole periods.
    lo, hi = edges[0], edges[-1]
    sel = (t >= lo) & (t < hi)
    frac = np.mean(w[sel] >= 0.5)
    assert abs(frac - duty) < 0.05, (frac, duty)


def test_composite_matches_brute_force(paper_scene):
    """Closed-form row weights agree with a frame rendered slice by slice in time.

    Tolerance: with 40 slices per exposure the midpoint rule misplaces each PWM edge
    by at most dt/2 = T_exp/80, so a row's weight is off by at most
    n_edges * 1/80 (2 edges in a 50 us exposure at <= 10 kHz): 0.025 of the basis,
    plus float rounding (the same sample seed is used throughout).
    """
    scene = with_profiles(paper_scene, {1: (4000.0, 0.4), 2: (7000.0, 0.55)})
    cam = scene.camera.replace(width=64, height=48, fx=160.0, fy=160.0, cx=31.5, cy=23.5)
    scene = scene.replace(camera=cam)
    r = Renderer(scene)
    # Under LED 1: its image is 0.1 / 0.8 * 160 = 20 px across, 1.6 stripe periods.
    pose = v.Pose.from_degrees(-0.33, -0.33, 1.2, 20.0)
    phases = {1: 3.3e-5, 2: 1.1e-4}
    b = r.render_bases(pose, seed=8, windowed=False, spp=16)
    comp = composite(b, phases)
    ref = render_reference(r, pose, phases, slices_per_exposure=40, seed=8, spp=16)
    peak = np.maximum(sum(b.bases.values()), 1e-6)
    err = np.abs(comp - ref)
    assert err.max() <= 0.025 * peak.max() + 1e-6
    assert np.all(err <= 0.025 * peak + 1e-5)
    # The frame really has stripes (not a trivial agreement of two flat images).
    assert comp.max() > 0.5 and (comp < 0.2 * comp.max())[peak > 0.5].any()


def test_same_seed_same_bytes_different_seed_different_noise(paper_scene, paper_renderer, tmp_path):
    pose = v.Pose.from_degrees(-0.1, 0.1, 0.1, 45.0)
    b = paper_renderer.bases(pose, seed=11)
    f1 = paper_renderer.frame(b, seed=11, frame_index=0)
    f2 = paper_renderer.frame(paper_renderer.bases(pose, seed=11), seed=11, frame_index=0)
    p1 = f1.save(tmp_path / "a")
    p2 = f2.save(tmp_path / "b")
    assert p1["png"].read_bytes() == p2["png"].read_bytes()
    assert p1["labels"].read_bytes() == p2["labels"].read_bytes()
    f3 = paper_renderer.frame(b, seed=12, frame_index=0, phases=f1.labels and
                              {led["id"]: led["phase_s"] for led in f1.labels["leds"]})
    # Same bases and phases, other seed: identical light, different noise.
    assert np.array_equal(f1.linear, f3.linear)
    assert not np.array_equal(f1.codes, f3.codes)


def test_sixteen_bit_output(paper_scene, paper_renderer, tmp_path):
    import dataclasses
    scene = paper_scene.replace(sensor=dataclasses.replace(paper_scene.sensor, adc_bits=12))
    fr = v.FrameRenderer(scene)
    f = fr.frame(fr.bases(v.Pose.from_degrees(0, 0, 0, 0), seed=1), seed=1)
    paths = f.save(tmp_path)
    png = cv2.imread(str(paths["png"]), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and f.codes.max() <= 4095
    assert np.array_equal(png >> 4, f.codes)  # MSB-aligned 12-bit codes


def test_exr_round_trip(paper_renderer, tmp_path):
    from vlp_sim.io import read_exr
    f = paper_renderer.frame(paper_renderer.bases(v.Pose.from_degrees(0, 0, 0, 0), seed=1), seed=1)
    paths = f.save(tmp_path, exr=True)
    assert np.array_equal(read_exr(paths["exr"]), f.linear)


@pytest.mark.slow
def test_scalar_fallback_without_llvm(tmp_path):
    """No usable LLVM: one notice line on stderr, and the frame still renders (scalar_rgb)."""
    import os
    import subprocess
    import sys
    code = ("import vlp_sim as v\n"
            "s = v.load_scene(r'%s')\n"
            "cam = s.camera.replace(width=160, height=120, fx=80.0, fy=80.0, cx=79.5, cy=59.5)\n"
            "fr = v.FrameRenderer(s.replace(camera=cam))\n"
            "f = fr.frame(fr.bases(v.Pose.from_degrees(0, 0, 0, 0), 1), 1)\n"
            "print(fr.renderer.variant, int(f.codes.max()))\n") % (Path(__file__).parents[1] / "scenes/paper_rig.toml")
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=str(tmp_path / "missing" / "libLLVM.so"))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    variant, peak = r.stdout.split()
    assert variant == "scalar_rgb" and int(peak) > 100
    notices = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(notices) == 1 and "using scalar_rgb" in notices[0], r.stderr
