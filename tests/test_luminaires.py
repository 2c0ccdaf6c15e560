"""Luminaires as scene data: shapes, profiles, angular patterns, drive response, flicker (issue 9 item 2).

Every expectation here comes from outside the code under test: analytic areas,
the profile formulas evaluated by hand, a forward-Euler integration of the LED's
first-order response, a trapezoidal integral of the flicker waveform, and
Mitsuba's own ray tracer for the faces' geometry.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.sim.led import DriveResponse, Flicker, LedProfile
from vlp_sim.sim.luminaire import Luminaire
from vlp_sim.sim.raster import rasterize
from vlp_sim.sim.render import Renderer
from vlp_sim.sim.scene import Led, Room


def _camera(scene, w=240, h=240, f=400.0):
    return scene.camera.replace(width=w, height=h, fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2)


def _led(lum: Luminaire, diameter=0.2, z=2.0, radiance=1.0, pos=(0.0, 0.0)):
    return Led(1, np.array([pos[0], pos[1], z]), diameter, radiance, LedProfile(1, 3000.0, 0.5), lum)


SHAPES = [
    (Luminaire(shape="disc"), 0.2, math.pi * 0.1 ** 2),
    (Luminaire(shape="rectangle", size_m=(0.3, 0.15)), 0.2, 0.3 * 0.15),
    (Luminaire(shape="ring", inner_ratio=0.6), 0.2, math.pi * (0.1 ** 2 - 0.06 ** 2)),
    # Lame curve |a/A|^n + |b/B|^n <= 1: area 4 A B Gamma(1 + 1/n)^2 / Gamma(1 + 2/n).
    (Luminaire(shape="superellipse", size_m=(0.24, 0.16), exponent=3.0), 0.2,
     4 * 0.12 * 0.08 * math.gamma(1 + 1 / 3) ** 2 / math.gamma(1 + 2 / 3)),
    (Luminaire(shape="rectangle", size_m=(0.3, 0.1), yaw_rad=math.radians(30)), 0.2, 0.03),
]


@pytest.mark.parametrize("lum,diameter,area", SHAPES, ids=["disc", "rect", "ring", "superellipse", "rect_yaw30"])
def test_face_area_matches_analytic(paper_scene, lum, diameter, area):
    """Coverage summed over pixels times the pixel footprint (d / f)^2 = the shape's analytic area (0.5 %)."""
    cam = _camera(paper_scene)
    led = _led(lum, diameter)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0)
    cov = rasterize(led, cam, pose, (0, 0, cam.width, cam.height), supersample=8, coverage_only=True)
    d = led.position_m[2] - 0.5
    assert cov.sum() * (d / cam.fx) ** 2 == pytest.approx(area, rel=0.005)


@pytest.mark.parametrize("lum", [s[0] for s in SHAPES],
                         ids=["disc", "rect", "ring", "superellipse", "rect_yaw30"])
def test_rasterised_face_matches_mitsuba(paper_scene, lum):
    """The rasteriser's face agrees with Mitsuba's render of the same face mesh (reference path, max_depth 1).

    Flux within 1.5 % (Mitsuba's polygon and Monte Carlo noise at 256 spp) and
    centroid within 0.15 px, at a tilted, off-centre view.
    """
    room = Room((3.0, 3.0, 2.4), 0.0, 0.0, 0.0)
    led = _led(lum, 0.2, 2.0, 1.0, (0.2, -0.1))
    cam = _camera(paper_scene, 160, 120, 160.0)
    scene = paper_scene.replace(room=room, leds=(led,), ambient=dataclasses.replace(paper_scene.ambient, radiance=0.0),
                                camera=cam, render=dataclasses.replace(paper_scene.render, max_depth=1))
    pose = v.Pose.from_degrees(0.0, 0.1, 0.8, 25.0, 4.0, -3.0)
    r = Renderer(scene)
    ref = r.render_state(pose, {0: 1.0}, 0.0, seed=2, spp=256, slots=True)
    fast = rasterize(led, cam, pose, (0, 0, cam.width, cam.height), supersample=8)
    assert fast.sum() == pytest.approx(ref.sum(), rel=0.015)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    c_ref = np.array([(xx * ref).sum(), (yy * ref).sum()]) / ref.sum()
    c_fast = np.array([(xx * fast).sum(), (yy * fast).sum()]) / fast.sum()
    assert np.abs(c_ref - c_fast).max() < 0.15


def test_peaked_and_table_profiles_follow_their_formulas(paper_scene):
    """Head-on pixel values equal the profile at each pixel's radius (1 %)."""
    cam = _camera(paper_scene, 301, 301, 600.0)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0)
    d = 1.5
    R_px = 0.1 * cam.fx / d  # 40 px
    for lum, f in [
        (Luminaire(profile="peaked", peak_sigma=0.3, edge_level=0.1),
         lambda r: 0.1 + 0.9 * np.exp(-0.5 * (r / 0.3) ** 2)),
        (Luminaire(profile="peaked", peak_sigma=0.2, peak_exponent=1.0),
         lambda r: np.exp(-0.5 * r / 0.2)),
        (Luminaire(profile="table", profile_table=((0.0, 1.0), (0.5, 0.6), (1.0, 0.2))),
         lambda r: np.interp(r, [0, 0.5, 1.0], [1.0, 0.6, 0.2])),
    ]:
        img = rasterize(_led(lum, 0.2, 2.0, 2.0), cam, pose, (0, 0, 301, 301), supersample=1)
        for r_px in (0.0, 8.0, 20.0, 32.0):
            u = 150 + int(r_px)
            rho = r_px / R_px
            assert img[150, u] == pytest.approx(2.0 * f(rho), rel=0.01), (lum.profile, r_px)


@pytest.mark.parametrize("order", [1.0, 2.0, 5.0])
def test_lambertian_order_off_axis(paper_scene, order):
    """Radiance seen at angle theta from the face's normal, relative to head-on, is cos(theta)^(m - 1) (1 %)."""
    cam = _camera(paper_scene, 200, 200, 2000.0)
    lum = Luminaire(angular="lambertian", lambertian_order=order)
    led = _led(lum, 0.05, 2.0)
    head_on = v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0)
    theta = math.radians(35.0)
    # Camera displaced so the LED lies at 35 deg from the vertical, tilted to look at it.
    off = v.Pose.from_degrees(-1.5 * math.tan(theta), 0.0, 0.5, 0.0, 0.0, 35.0)
    a = rasterize(led, cam, head_on, (0, 0, 200, 200), supersample=4)
    b = rasterize(led, cam, off, (0, 0, 200, 200), supersample=4)
    ca = rasterize(led, cam, head_on, (0, 0, 200, 200), supersample=4, coverage_only=True)
    cb = rasterize(led, cam, off, (0, 0, 200, 200), supersample=4, coverage_only=True)
    ratio = (b.sum() / cb.sum()) / (a.sum() / ca.sum())
    assert ratio == pytest.approx(math.cos(theta) ** (order - 1.0), rel=0.01)


def test_angular_table_is_intensity(paper_scene):
    """A table of relative intensity I(theta)/I0 gives radiance I(theta) / (I0 cos theta)."""
    lum = Luminaire(angular="table", angular_table=((0.0, 1.0), (math.radians(60), 0.25), (math.pi / 2, 0.0)))
    from vlp_sim.sim.luminaire import angular_factor, flux_factor
    th = math.radians(40.0)
    expected = np.interp(th, [0, math.radians(60)], [1.0, 0.25]) / math.cos(th)
    assert angular_factor(lum, np.array([math.cos(th)]))[0] == pytest.approx(expected, rel=1e-9)
    # Flux factor 2 int I/I0 sin: by a fine trapezoid here, independent of the code's grid.
    t = np.linspace(0, math.pi / 2, 100001)
    rel = np.interp(t, [0, math.radians(60), math.pi / 2], [1.0, 0.25, 0.0])
    assert flux_factor(lum) == pytest.approx(2 * np.trapezoid(rel * np.sin(t), t), rel=1e-3)
    assert flux_factor(Luminaire(lambertian_order=3.0)) == pytest.approx(0.5)


def test_dimming_scales_radiance(paper_scene):
    cam = _camera(paper_scene)
    pose = v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0)
    a = rasterize(_led(Luminaire()), cam, pose, (0, 0, 240, 240))
    b = rasterize(_led(Luminaire(dimming=0.3)), cam, pose, (0, 0, 240, 240))
    assert b.sum() == pytest.approx(0.3 * a.sum(), rel=1e-6)


# -- drive response -------------------------------------------------------------------

def _euler_output(profile: LedProfile, resp: DriveResponse, t_end: float, dt: float = 2e-9):
    n = int(t_end / dt)
    t = np.arange(n) * dt
    s = profile.state(t)
    y = np.empty(n)
    yy = 0.0
    tr, tf = resp.rise_time_s / math.log(9), resp.fall_time_s / math.log(9)
    for i in range(n):
        y[i] = yy
        yy += dt * ((1 - yy) / tr if s[i] else -yy / tf)
    return t, y


@pytest.mark.parametrize("rise,fall", [(5e-6, 20e-6), (20e-6, 2e-6)])
def test_drive_response_matches_ode(rise, fall):
    """Closed-form filtered on-time and row weights = a forward-Euler solution of dy/dt = (s - y) / tau."""
    p = LedProfile(1, 3000.0, 0.4)
    r = DriveResponse(rise, fall)
    t, y = _euler_output(p, r, 12 * p.period_s)
    F = np.concatenate([[0.0], np.cumsum(y) * (t[1] - t[0])])
    tf = np.concatenate([t, [t[-1] + (t[1] - t[0])]])
    t0 = 8 * p.period_s  # steady state
    starts = t0 + np.arange(40) * 2e-5
    T = 5e-5
    w_ode = (np.interp(starts + T, tf, F) - np.interp(starts, tf, F)) / T
    w = p.row_weights(starts, T, 0.0, r)
    assert np.abs(w - w_ode).max() < 2e-3
    # Instantaneous output and the 10-90 % rise: starting from the steady trough it takes the stated time.
    assert np.abs(p.output(t[t > t0][:5000], 0.0, r) - y[t > t0][:5000]).max() < 2e-3


def test_drive_response_10_90_time():
    """From fully off, the output crosses 10 % and 90 % rise_time_s apart (a long period, to settle)."""
    p = LedProfile(1, 50.0, 0.5)  # 10 ms on, 10 ms off: settles fully
    r = DriveResponse(8e-6, 3e-6)
    t = np.linspace(0, 60e-6, 600001)
    y = p.output(t, 0.0, r)
    t10, t90 = t[np.argmax(y >= 0.1)], t[np.argmax(y >= 0.9)]
    assert t90 - t10 == pytest.approx(8e-6, rel=1e-3)


def test_negative_rise_time_refused():
    with pytest.raises(ValueError):
        DriveResponse(-1e-6, 0.0)


# -- mains flicker ---------------------------------------------------------------------

@pytest.mark.parametrize("waveform", ["sine", "rectified"])
def test_flicker_row_weights_match_numerical_integral(waveform):
    f = Flicker(100.0, 0.35, waveform)
    t = np.linspace(0, 0.03, 600001)
    y = f.output(t, 1.3e-3)
    assert y.mean() == pytest.approx(1.0, abs=2e-3)
    F = np.concatenate([[0.0], np.cumsum((y[1:] + y[:-1]) / 2 * np.diff(t))])
    starts = np.arange(0, 0.02, 1e-3)
    T = 4e-4
    w_num = (np.interp(starts + T, t, F) - np.interp(starts, t, F)) / T
    assert np.abs(f.row_weights(starts, T, 1.3e-3) - w_num).max() < 1e-6


def test_flicker_draws_bands_in_the_ambient(paper_scene):
    """With 100 Hz flicker the ambient basis's lines follow the flicker's row weights; its period is 1/(f T_row)."""
    scene = paper_scene.replace(ambient=dataclasses.replace(paper_scene.ambient, flicker=Flicker(100.0, 0.5)))
    cam = scene.camera.replace(width=64, height=600, fx=300.0, fy=300.0, cx=31.5, cy=299.5, row_time_s=1e-4)
    scene = scene.replace(camera=cam, leds=tuple(dataclasses.replace(led, position_m=led.position_m + [5, 5, 0])
                                                 for led in scene.leds),
                          room=Room((12.0, 12.0, 2.4), 0.3, 0.5, 0.7))
    fr = v.FrameRenderer(scene)
    b = fr.bases(v.Pose.from_degrees(0.0, 0.0, 0.5, 0.0), 1, scene_check=False)
    assert not b.slot_bases  # both LEDs far out of view
    lin = fr.linear_frame(b, None, cam.exposure_s, ambient_phase_s=2e-3)
    ratio = lin.sum(axis=1) / b.ambient.sum(axis=1)
    w = scene.ambient.flicker.row_weights(cam.line_start_times(), cam.exposure_s, 2e-3)
    assert np.abs(ratio - w).max() < 1e-4
    period_rows = 1.0 / (100.0 * cam.row_time_s)
    spec = np.abs(np.fft.rfft(ratio - ratio.mean()))
    k = np.argmax(spec[1:]) + 1
    assert len(ratio) / k == pytest.approx(period_rows, rel=0.02)
