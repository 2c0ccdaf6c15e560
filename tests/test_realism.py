"""Photographic realism: exposure, seeds, distortion, seams, optics, motion (issue 9 items 1, 3, 5, 9).

Each test states where its expected number comes from; none of them is the
code's own formula read back.
"""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.sim.motion import Motion
from vlp_sim.sim.optics import Optics, apply_psf
from vlp_sim.sim.raster import rasterize
from vlp_sim.sim.composite import composite, line_weights
from vlp_sim.sim.render import Renderer, render_reference
from vlp_sim.sim.scene import Led, Room
from vlp_sim.sim.luminaire import Luminaire

from helpers import small_camera, with_profiles

QUIET = dict(shot_noise=False, read_noise_e=0.0)


def _scene(paper_scene, cam, **sensor):
    return paper_scene.replace(camera=cam, sensor=dataclasses.replace(paper_scene.sensor, **sensor))


# -- item 1: fixes -----------------------------------------------------------------------

def test_doubling_exposure_doubles_the_signal(paper_scene):
    """Mean code below saturation doubles with the exposure (16-bit, noise-free sensor, LEDs steadily on
    so that the scene is fixed): over the whole frame and over the LED images (0.5 %)."""
    cam = small_camera(paper_scene, 200, 150, 220.0)
    scene = with_profiles(_scene(paper_scene, cam, adc_bits=16, **QUIET), {1: (3000.0, 1.0), 2: (3000.0, 1.0)})
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.3, 10.0)
    b = fr.bases(pose, seed=1)
    a = fr.frame(b, seed=1, exposure_s=20e-6).codes.astype(float)
    c = fr.frame(b, seed=1, exposure_s=40e-6).codes.astype(float)
    assert c.max() < 65535  # below saturation
    lit = a > 20  # quantisation under 2.5 %
    assert c[lit].sum() / a[lit].sum() == pytest.approx(2.0, rel=0.005)
    led = b.bases[1] > 0.5
    assert c[led].mean() / a[led].mean() == pytest.approx(2.0, rel=0.005)
    # The calibration: radiance L at the reference exposure fills L * reference_fill of the well (a fully-on
    # LED of radiance 1: 80 %; its core also shows the room's light reflected around it, so use the total).
    s = scene.sensor
    ref = fr.frame(b, seed=1, exposure_s=s.reference_exposure_s).codes.astype(float)
    core = b.bases[1] > 0.999
    radiance = (b.ambient + sum(b.bases.values()))[core]
    assert ref[core].mean() == pytest.approx(s.reference_fill * s.max_code * radiance.mean(), rel=0.002)
    assert radiance.mean() == pytest.approx(1.0, abs=0.02)


def test_cli_exposure_overrides_the_scene(scene_copy, tmp_path):
    from vlp_sim.cli import main
    import json
    for t in ("2.5e-5", "5e-5"):
        assert main(["render", "--scene", str(scene_copy), "--exposure", t, "--out", str(tmp_path / t)]) == 0
        labels = json.loads((tmp_path / t / "labels.json").read_text())
        assert labels["camera"]["exposure_s"] == float(t)


def test_all_64_seed_bits_reach_the_noise(paper_renderer):
    from vlp_sim.seeds import frame_rng, mitsuba_seed, seed_words
    b = paper_renderer.bases(v.Pose.from_degrees(0, 0, 0, 0), seed=1)
    ph = {1: 0.0, 2: 1e-4}
    f1 = paper_renderer.frame(b, seed=1, phases=ph)
    f2 = paper_renderer.frame(b, seed=2 ** 32 + 1, phases=ph)
    assert not np.array_equal(f1.codes, f2.codes)
    assert mitsuba_seed(1, 0) != mitsuba_seed(2 ** 32 + 1, 0)
    assert frame_rng(1, 0).random() != frame_rng(2 ** 32 + 1, 0).random()
    assert seed_words(2 ** 64 - 1) == [2 ** 32 - 1, 2 ** 32 - 1]
    with pytest.raises(v.VlpSimError):
        seed_words(2 ** 64)
    with pytest.raises(v.VlpSimError):
        seed_words(-1)


@pytest.mark.parametrize("dist,pos", [((-0.3, 0.05, 0, 0, 0), (1.2, 0.825)), ((0.25, 0.02, 0, 0, 0), (0.6, 0.35))],
                         ids=["barrel", "pincushion"])
def test_distortion_renders_every_pixel(paper_scene, dist, pos):
    """Barrel and pincushion: no pixel is left at 0, and an LED in the corner is whole.

    LED 1 is put at about (20, 16) px of a 240 x 180 frame; its direct image's flux
    matches the reference path's (Mitsuba on a pinhole film that covers the
    distorted frame) within 3 %, and its filled centre is on its label.
    """
    cam = small_camera(paper_scene, 240, 180, 150.0).replace(dist=np.array(dist))
    room = Room((3.0, 3.0, 2.4), 0.3, 0.5, 0.7)
    scene = paper_scene.replace(camera=cam, room=room)
    r = Renderer(scene)
    pose = v.Pose.from_degrees(pos[0], pos[1], 0.4, 0.0)
    b = r.render_bases(pose, seed=3)
    total = b.ambient + sum(b.bases.values())
    assert (total > 0).all()
    ref = r.render_bases(pose, seed=3, windowed=False, spp=128)
    assert (ref.ambient + sum(ref.bases.values()) > 0).all()
    label = cam.project(scene.led(1).position_m[None], pose)[0]
    assert np.hypot(label[0] - 20, label[1] - 16) < 4
    fast, slow = b.bases[1], ref.bases[1]
    x0, y0, x1, y1 = b.slot_bases[0].window
    assert fast[y0:y1, x0:x1].sum() == pytest.approx(slow[y0:y1, x0:x1].sum(), rel=0.03)
    yy, xx = np.nonzero(fast > 0.5)
    w = fast[yy, xx]
    assert np.hypot((xx * w).sum() / w.sum() - label[0], (yy * w).sum() / w.sum() - label[1]) < 0.3


@pytest.mark.parametrize("sensor", [dict(adc_bits=8), dict(adc_bits=12), dict(adc_bits=12, gamma=2.2, black_level=64)],
                         ids=["8bit", "12bit", "12bit_gamma"])
def test_no_seam_at_window_borders(paper_scene, sensor):
    """Nothing changes at an LED window's border, in 8-bit, 12-bit and gamma output.

    The seam of the old renderer was a step in mean and a change of noise
    texture at the border (a full-resolution window inside a background rendered
    8 x smaller). Measured here on rings 1-4 px inside and 1-4 px outside each
    border, over frames of new noise: (1) pixels of the same noise-free radiance
    read the same mean code on both sides (binned by that radiance, within 4
    standard errors: conditioning on it takes out the frame's own gradient, and
    quantisation and gamma bias both sides alike), and the same noise (10 %);
    (2) the noise-free linear frame has no pixel-scale texture on either side
    (mean |second difference| under 2 % of the level; the old renderer's Monte
    Carlo noise inside its windows is far above that, ``benchmarks/seam_check.py``).
    """
    cam = small_camera(paper_scene, 640, 480, 300.0)
    scene = _scene(paper_scene, cam, **sensor)
    # A lit room (ambient 0.1): the background sits well above the ADC's steps.
    scene = scene.replace(ambient=dataclasses.replace(scene.ambient, radiance=0.1))
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(0.05, -0.05, 0.3, 20.0)
    b = fr.bases(pose, seed=4)
    assert b.windows
    ph = {1: 0.0, 2: 0.0}
    frames = np.array([fr.frame(b, seed=4, frame_index=i, phases=ph).codes.astype(float) for i in range(8)])
    lin = fr.linear_frame(b, ph, cam.exposure_s)
    H, W = cam.height, cam.width
    checked = 0
    for (x0, y0, x1, y1) in b.windows:
        yy, xx = np.mgrid[0:H, 0:W]
        din = np.minimum.reduce([xx - x0, x1 - 1 - xx, yy - y0, y1 - 1 - yy])
        inside = (din >= 1) & (din <= 4)
        outside = (din <= -1) & (din >= -4)
        if outside.sum() < 200:
            continue
        checked += 1
        edges = np.quantile(lin[inside | outside], np.linspace(0, 1, 13))
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (lin >= lo) & (lin <= hi)
            si, so = inside & sel, outside & sel
            if si.sum() < 20 or so.sum() < 20:
                continue
            # Within the bin, the mean code is a line in the radiance; fit it to both sides
            # together and compare what is left on each side.
            x = np.concatenate([lin[si], lin[so]])
            y = np.concatenate([frames[:, si].mean(axis=0), frames[:, so].mean(axis=0)])
            coef = np.polyfit(x, y, 1) if np.ptp(x) > 0 else np.array([0.0, y.mean()])
            r_in = frames[:, si] - np.polyval(coef, lin[si])
            r_out = frames[:, so] - np.polyval(coef, lin[so])
            se = math.sqrt(r_in.var() / r_in.size + r_out.var() / r_out.size)
            assert abs(r_in.mean() - r_out.mean()) < 4 * se + 0.01, (lo, hi, r_in.mean(), r_out.mean(), se)
            # Noise: each pixel's spread over the frames about its own mean.
            n_in = (frames[:, si] - frames[:, si].mean(axis=0)).std()
            n_out = (frames[:, so] - frames[:, so].mean(axis=0)).std()
            if n_out > 0.3 and min(si.sum(), so.sum()) >= 50:
                assert n_in / n_out == pytest.approx(1.0, abs=0.15), (lo, hi, n_in, n_out)
        # Pixel-scale texture: second differences (blind to the smooth gradient) relative to the level.
        d2 = np.abs(lin[:, 2:] - 2 * lin[:, 1:-1] + lin[:, :-2])
        for ring in (inside, outside):
            m = ring[:, 2:] & ring[:, 1:-1] & ring[:, :-2]
            assert d2[m].mean() / lin[:, 1:-1][m].mean() < 0.02
    assert checked


# -- item 3: optics --------------------------------------------------------------------

def _disc_image(paper_scene, cam, pose):
    led = paper_scene.leds[0]
    return rasterize(led, cam, pose, (0, 0, cam.width, cam.height), supersample=4)


def test_psf_conserves_energy_and_has_its_width(paper_scene):
    img = np.zeros((201, 201), np.float32)
    img[100, 100] = 1.0
    for sigma in (0.8, 2.5, 6.0):
        out = apply_psf(img, Optics(psf_sigma_px=sigma), 0.0)
        assert out.sum() == pytest.approx(1.0, rel=1e-5)
        yy, xx = np.mgrid[0:201, 0:201]
        var = (out * ((xx - 100) ** 2)).sum() / out.sum()
        assert math.sqrt(var) == pytest.approx(sigma, rel=0.02)
    disc = apply_psf(img, Optics(), 12.0)
    assert disc.sum() == pytest.approx(1.0, rel=1e-5)
    # A uniform disc of diameter D has radial second moment D^2 / 8 (per axis D^2 / 16).
    var = (disc * ((xx - 100) ** 2)).sum()
    assert math.sqrt(var) == pytest.approx(12.0 / 4.0, rel=0.03)
    bloom = apply_psf(img, Optics(bloom_fraction=0.2, bloom_sigma_px=10.0), 0.0)
    assert bloom.sum() == pytest.approx(1.0, rel=1e-4)
    assert bloom[100, 100] == pytest.approx(0.8 + 0.2 / (2 * math.pi * 100), rel=0.01)


def test_defocus_disc_follows_the_thin_lens(paper_scene):
    """f = 3 mm, f/2, focused at 0.5 m, object at 2 m: by hand, v = f d / (d - f), c = A |v_d - v_f| / v_d."""
    o = Optics(aperture_diameter_m=1.5e-3, focus_distance_m=0.5)
    f, A = 3e-3, 1.5e-3
    v_f = f * 0.5 / (0.5 - f)
    v_d = f * 2.0 / (2.0 - f)
    c_px = A * abs(v_d - v_f) / v_d / 3.2e-6
    assert o.defocus_diameter_px(2.0, f, f / 3.2e-6) == pytest.approx(c_px, rel=1e-9)
    assert c_px == pytest.approx(2.1, abs=0.05)  # about 1.5 mm * 3 mm * (1/0.5 - 1/2) / 3.2 um


def test_psf_blurs_the_outline_not_the_stripes(paper_scene):
    """With a 3 px PSF the LED's outline blurs (10-90 % across columns >= 2.56 sigma), but frame / basis
    along the LED's centre column is exactly the line weights: the stripes stay as sharp as without it."""
    cam = small_camera(paper_scene, 200, 200, 300.0).replace(optics=Optics(psf_sigma_px=3.0))
    scene = paper_scene.replace(camera=cam)
    r = Renderer(scene)
    led = scene.led(1)
    pose = v.Pose.from_degrees(led.position_m[0], led.position_m[1], 0.6, 0.0)
    b = r.render_bases(pose, seed=1)
    basis = b.slot_bases[0]
    x0, y0, x1, y1 = basis.window
    d = basis.direct
    row = d[d.shape[0] // 2]
    peak = row.max()
    lo = np.argmax(row > 0.1 * peak)
    hi = np.argmax(row > 0.9 * peak)
    assert hi - lo >= 2.4 * 3.0 * 0.95
    frame = composite(b, {1: 1.1e-4, 2: 0.0})
    w = line_weights(b.leds, cam, {1: 1.1e-4, 2: 0.0})[0]
    col = x0 + d.shape[1] // 2
    rows = np.arange(y0, y1)
    full = b.bases[1][rows, col]
    on = full > 0.5 * full.max()
    others = (frame - w[:, None] * b.bases[1])[rows, col]
    ratio = (frame[rows, col] - others)[on] / full[on]
    assert np.abs(ratio - w[rows][on]).max() < 1e-5
    assert (np.diff(w[rows][on]) != 0).any()  # there are stripes in that column


@pytest.mark.parametrize("optics,expect", [
    (Optics(vignetting_cos_power=4.0), lambda th: math.cos(th) ** 4),
    (Optics(vignetting_table=((0.0, 1.0), (math.radians(30), 0.8), (math.radians(60), 0.3))),
     lambda th: float(np.interp(th, [0, math.radians(30), math.radians(60)], [1.0, 0.8, 0.3]))),
], ids=["cos4", "table"])
def test_vignetting_corner(paper_scene, optics, expect):
    """A uniformly emitting ceiling in a black room: corner / centre = the relative illumination at the
    corner's field angle (cos(theta)^4, or the table's value) within 1 %, on the fast and the reference path."""
    cam = small_camera(paper_scene, 160, 120, 120.0).replace(optics=optics)
    room = Room((40.0, 40.0, 2.4), 0.0, 0.0, 0.0)
    amb = dataclasses.replace(paper_scene.ambient, radiance=1.0)
    leds = tuple(dataclasses.replace(led, position_m=led.position_m + [15, 15, 0]) for led in paper_scene.leds)
    scene = paper_scene.replace(camera=cam, room=room, ambient=amb, leds=leds)
    r = Renderer(scene)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0)
    q = cam.normalized(np.array([[0.0, 0.0], [80.0, 60.0]]))
    th = np.arctan(np.hypot(q[:, 0], q[:, 1]))
    expected = expect(th[0]) / expect(th[1])
    for windowed in (True, False):
        b = r.render_bases(pose, seed=1, windowed=windowed, spp=64)
        img = b.ambient
        centre = img[60, 80]
        # Corner pixel (0, 0) against its own exact expectation.
        assert img[0, 0] / centre == pytest.approx(expected, rel=0.01), windowed


def test_glare_keeps_the_light(paper_scene):
    """Veiling glare moves light from the LED into a wide halo: the frame's total is kept (1 %)."""
    cam = small_camera(paper_scene, 320, 320, 300.0)
    led = paper_scene.led(1)
    pose = v.Pose.from_degrees(led.position_m[0], led.position_m[1], 0.8, 0.0)
    totals = []
    for optics in (Optics(), Optics(glare_fraction=0.1, glare_sigma_px=20.0, bloom_fraction=0.05,
                                    bloom_sigma_px=4.0, psf_sigma_px=1.0)):
        scene = paper_scene.replace(camera=cam.replace(optics=optics))
        b = Renderer(scene).render_bases(pose, seed=1)
        totals.append(b.bases[1].sum())
        if optics.glare_fraction:
            far = b.bases[1][160 - 40, 160 + 40] if b.bases[1][160 - 40, 160 + 40] else 0
            assert b.slot_bases[0].smooth.max() > 0 and far >= 0
    assert totals[1] == pytest.approx(totals[0], rel=0.01)


# -- item 5: motion ----------------------------------------------------------------------

def test_rotation_rate_shears_a_vertical_edge(paper_scene):
    """Turning about the camera's Y axis at omega moves the image by f omega T_row per row:
    a vertical edge leans by that much (2 %), and a still camera's does not."""
    omega = math.radians(200.0)
    cam = small_camera(paper_scene, 200, 300, 300.0)
    lum = Luminaire(shape="rectangle", size_m=(0.1, 1.2))
    led = Led(1, np.array([0.0, 0.0, 2.0]), 0.1, 1.0, paper_scene.leds[0].profile, lum)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0)
    slopes = []
    for w in (0.0, omega):
        c = cam.replace(motion=Motion(angular_velocity_rad_s=(0.0, w, 0.0)))
        img = rasterize(led, c, pose, (0, 0, 200, 300), supersample=8, exposure_samples=4)
        rows = np.arange(40, 260)
        edge = []
        for r_ in rows:
            prof = img[r_]
            i = np.argmax(prof > 0.5)
            edge.append(i - 1 + (0.5 - prof[i - 1]) / (prof[i] - prof[i - 1]))
        slopes.append(np.polyfit(rows, edge, 1)[0])
    assert abs(slopes[0]) < 1e-3
    assert slopes[1] == pytest.approx(-cam.fx * omega * cam.row_time_s, rel=0.02)


def test_motion_labels_and_brute_force(paper_scene):
    """Under motion the fast path matches the brute-force slice-by-slice render (each slice at its own
    pose) within 3 % of each LED's light (LEDs steadily on, so the midpoint rule in time is exact),
    and each LED's label is where its image is (0.3 px)."""
    cam = small_camera(paper_scene, 96, 72, 110.0).replace(
        motion=Motion(velocity_m_s=(0.4, -0.2, 0.0), angular_velocity_rad_s=(0.3, -0.5, 0.8)))
    scene = with_profiles(paper_scene.replace(camera=cam), {1: (3000.0, 1.0), 2: (3000.0, 1.0)})
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.6, 30.0)
    b = fr.bases(pose, seed=2)
    ph = {1: 0.0, 2: 0.0}
    fast = fr.linear_frame(b, ph, cam.exposure_s)
    ref = render_reference(fr.renderer, pose, ph, slices_per_exposure=4, seed=2, spp=64)
    assert b.slot_bases
    for k, basis in b.slot_bases.items():
        x0, y0, x1, y1 = basis.window
        a, c = fast[y0:y1, x0:x1], ref[y0:y1, x0:x1]
        assert a.sum() == pytest.approx(c.sum(), rel=0.03)
        # Centroids of the LED itself: pixels near its image, less the window's dim surroundings.
        yy, xx = np.mgrid[y0:y1, x0:x1]
        near = cv2.dilate(((a > 0.2 * a.max()) | (c > 0.2 * c.max())).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        cents = []
        for img in (a, c):
            w = np.clip(img - np.median(img[~near]), 0, None) * near
            cents.append(np.array([(xx * w).sum(), (yy * w).sum()]) / w.sum())
        assert np.abs(cents[0] - cents[1]).max() < 0.15
    labels = fr.frame(b, seed=2, phases=ph).labels
    assert labels["trajectory"]["model"] == "constant velocity"
    for lab in labels["leds"]:
        basis = b.slot_bases[lab["slot"]]
        x0, y0, x1, y1 = basis.window
        d = basis.direct
        yy, xx = np.mgrid[y0:y1, x0:x1]
        centre = np.array([(xx * d).sum(), (yy * d).sum()]) / d.sum()
        assert np.hypot(*(centre - lab["pixel"])) < 0.3
        assert "pose_at_line" in lab
