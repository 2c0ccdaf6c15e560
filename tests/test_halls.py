"""Buildings: the 400-luminaire hall, the garage with pillars, culling and occlusion (issue 12 items 1, 2).

The culling and occlusion are checked against brute force done here: every
luminaire's outline projected with OpenCV, and a textbook slab test of each
face point against each pillar.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.sim.cull import pose_from_matrix, visibility


@pytest.fixture(scope="module")
def hall():
    return v.load_scene("hall_20x20")


@pytest.fixture(scope="module")
def garage():
    return v.load_scene("garage")


def look_at(C, target) -> v.Pose:
    C = np.asarray(C, float)
    z = np.asarray(target, float) - C
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return pose_from_matrix(C, np.stack([x, y, z], axis=1))


def test_hall_layout_and_id_reuse(hall):
    assert len(hall.leds) >= 400
    shapes = {led.luminaire.shape for led in hall.leds}
    assert shapes == {"disc", "rectangle"}
    assert hall.room.size_m == (20.0, 20.0, 4.0)
    assert hall.ids_repeat and len({led.id for led in hall.leds}) == 64
    # The documented tiling reproduces every luminaire's ID (machine-usable).
    g = hall.reuse["grids"][0]
    for led in hall.leds:
        i = round((led.position_m[0] - g["origin_m"][0]) / g["pitch_m"][0])
        j = round((led.position_m[1] - g["origin_m"][1]) / g["pitch_m"][1])
        assert led.id == g["id_tile"][j % len(g["id_tile"])][i % len(g["id_tile"][0])]
    # Same-ID luminaires are at least the stated distance apart, by brute force.
    P = np.array([led.position_m[:2] for led in hall.leds])
    ids = np.array([led.id for led in hall.leds])
    d = np.sqrt(((P[:, None] - P[None]) ** 2).sum(-1))
    same = (ids[:, None] == ids[None]) & ~np.eye(len(ids), dtype=bool)
    assert d[same].min() >= hall.reuse["min_distance_m"] - 1e-9
    # ... and further than the camera's footprint can span: from the floor, the frame's corners
    # reach the luminaire plane at these points (any yaw only turns the footprint).
    cam = hall.camera
    h = hall.leds[0].position_m[2]
    corners = cam.normalized(np.array([[-0.5, -0.5], [cam.width - 0.5, cam.height - 0.5]])) * h
    span = np.linalg.norm(corners[1] - corners[0]) + 2 * max(led.extent_m for led in hall.leds)
    assert span < hall.reuse["min_distance_m"]
    with pytest.raises(v.VlpSimError, match="IDs repeat"):
        hall.led_map()
    assert len(hall.positions_of(1)) == 9


def _brute_in_view(scene, cam, pose):
    """Slots whose outline, projected by OpenCV, comes within the cull margin of the frame."""
    m = scene.render.cull_margin_px + cam.optics.psf_radius_px(0.0)
    out = set()
    for k, led in enumerate(scene.leds):
        rim = led.outline(72)
        if np.any(cam.to_camera(rim, pose)[:, 2] <= 0):
            continue
        uv = cam.project(rim, pose)
        if (uv[:, 0].max() >= -0.5 - m and uv[:, 0].min() <= cam.width - 0.5 + m and
                uv[:, 1].max() >= -0.5 - m and uv[:, 1].min() <= cam.height - 0.5 + m):
            out.add(k)
    return out


@pytest.mark.parametrize("pose", [v.Pose.from_degrees(0.5, 0.5, 1.5, 0.0), v.Pose.from_degrees(-3.2, 4.1, 0.3, 37.0),
                                  v.Pose.from_degrees(8.0, -7.5, 1.0, 200.0, 8.0, -6.0)])
def test_only_luminaires_near_the_frame_get_a_basis(hall, pose):
    vis = visibility(hall, hall.leds, hall.camera, pose)
    got = {k for k, vv in enumerate(vis) if vv.in_view}
    assert got == _brute_in_view(hall, hall.camera, pose)
    assert 0 < len(got) < 60


def test_default_hall_pose_sees_three_by_three(hall):
    fr = v.FrameRenderer(hall)
    b = fr.bases(hall.default_pose, seed=1)
    assert len(b.slot_bases) == 9
    f = fr.frame(b, seed=1)
    vis = [lab for lab in f.labels["leds"] if lab["visible"]]
    assert len(vis) == 9 and all(lab["fully_visible"] for lab in vis)
    assert f.labels["leds_labelled"] == "near the view" and len(f.labels["leds"]) < 60
    assert {lab["slot"] for lab in vis} == set(b.slot_bases)


def test_same_view_same_bases_in_smaller_halls(hall):
    """The 3 x 3 in view renders the same direct images whether the hall holds 9, 100 or 400 luminaires."""
    pose = hall.default_pose
    C = pose.position_m
    d = np.max(np.abs(np.array([led.position_m[:2] for led in hall.leds]) - C[:2]), axis=1)
    directs = []
    for n in (9, 100, 400):
        keep = sorted(np.argsort(d, kind="stable")[:n])
        s = hall.replace(leds=tuple(hall.leds[i] for i in keep))
        b = v.FrameRenderer(s).bases(pose, seed=1, scene_check=False)
        directs.append(sorted((tuple(s.leds[k].position_m), bb.direct.sum()) for k, bb in b.slot_bases.items()))
    assert len(directs[0]) == 9
    assert directs[0] == directs[1] == directs[2]


def _slab_hit(p0, p1, lo, hi) -> bool:
    """Whether the open segment p0 -> p1 enters the box [lo, hi] (Liang-Barsky clipping)."""
    t0, t1 = 0.0, 1.0
    d = p1 - p0
    for a in range(3):
        if abs(d[a]) < 1e-15:
            if p0[a] <= lo[a] or p0[a] >= hi[a]:
                return False
            continue
        ta, tb = (lo[a] - p0[a]) / d[a], (hi[a] - p0[a]) / d[a]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 >= t1:
            return False
    return t1 > 1e-9 and t0 < 1 - 1e-9


def test_pillar_hides_a_luminaire(garage):
    """Next to a pillar, looking past it: the batten behind it gets no basis and is labelled
    occluded, with the pillar named; a clipping test of its face points against the box agrees."""
    target_slot = next(k for k, led in enumerate(garage.leds) if np.allclose(led.position_m[:2], [-2.8, 3.0]))
    target = garage.leds[target_slot]
    C = np.array([-0.9, 5.0, 1.0])
    pose = look_at(C, target.position_m)
    fr = v.FrameRenderer(garage)
    b = fr.bases(pose, seed=1)
    assert target_slot not in b.slot_bases
    vis = b.vis[target_slot]
    assert vis.reason.startswith("occluded by occluders[")
    pillar = garage.occluders[int(vis.reason.split("[")[1].rstrip("]"))]
    # Independent check: every point on the batten's centre line is behind that pillar.
    for s in np.linspace(-0.6, 0.6, 13):
        p = target.position_m + [s, 0.0, 0.0]
        assert _slab_hit(C, p, pillar.lo, pillar.hi)
    labels = fr.frame(b, seed=1).labels["leds"]
    lab = next(x for x in labels if x["slot"] == target_slot)
    assert not lab["visible"] and lab["not_visible_reason"].startswith("occluded")
    assert lab["bbox"] is not None  # it would be in the frame but for the pillar


def test_pillar_cuts_a_luminaire_partly(garage):
    """A batten half behind a pillar: in view, partly occluded, and its direct image holds less light."""
    target_slot = next(k for k, led in enumerate(garage.leds) if np.allclose(led.position_m[:2], [-2.8, 3.0]))
    target = garage.leds[target_slot]
    fr = v.FrameRenderer(garage)
    found = None
    for x in np.linspace(-1.6, 0.2, 19):
        C = np.array([x, 5.0, 1.0])
        pose = look_at(C, target.position_m)
        vis = visibility(garage, garage.leds, garage.camera, pose)[target_slot]
        if vis.in_view and 0.1 < vis.occluded_fraction < 0.9:
            found = pose
            break
    assert found is not None
    b = fr.bases(found, seed=1)
    cut = b.slot_bases[target_slot].direct.sum()
    clear = v.FrameRenderer(garage.replace(occluders=())).bases(found, seed=1).slot_bases[target_slot].direct.sum()
    assert 0.05 * clear < cut < 0.95 * clear


def test_garage_occluders_are_scene_data(garage):
    assert len(garage.occluders) == 10
    assert all(o.kind == "box" and o.size_m[2] == pytest.approx(2.6) for o in garage.occluders)
    with pytest.raises(v.VlpSimError, match="inside occluders"):
        garage.check_pose(v.Pose.from_degrees(-1.4, 4.5, 1.0, 0.0))
    assert garage.room.height < 3.0
    assert math.isclose(garage.id_reuse_distance_m(), 22.4)


def test_merged_luminaire_mesh_lights_the_room_like_separate_meshes(hall):
    """Above FINE_MESH_MAX luminaires the "vis" scene holds one mesh with a per-luminaire
    radiance bitmap: its renders agree with one mesh and emitter per luminaire (Monte Carlo
    noise apart), camera rays and next-event estimation alike, and stay linear in the powers."""
    import dataclasses

    import mitsuba as mi

    from vlp_sim.sim.mitsuba_scene import luminaire_meshes, mitsuba_scene_dict, mitsuba_sensor
    from vlp_sim.sim.render import Renderer

    r = Renderer(hall)  # sets the variant; its meshes are merged
    assert r._meshes.merged and "lums.emitter.radiance.data" in r._params["vis"]
    cam = hall.camera.replace(width=96, height=72, fx=hall.camera.fx * 96 / hall.camera.width,
                              fy=hall.camera.fy * 96 / hall.camera.width, cx=47.5, cy=35.5)
    up = mitsuba_sensor(cam, look_at([0.3, -0.2, 1.0], [1.5, 0.8, 4.0]))  # faces against the ceiling
    down = mitsuba_sensor(cam, look_at([0.3, -0.2, 1.5], [1.5, 0.8, 0.0]))  # the lit floor
    rng = np.random.default_rng(3)
    power = rng.uniform(0.0, 1.0, len(hall.leds))
    power[rng.permutation(len(power))[:300]] = 0.0  # most off, as in a frame's ambient basis

    def render(key_scene, sensor=up, spp=256, seed=5, hide=False):
        img = mi.render(key_scene, sensor=sensor, integrator=r._integrators[hide], spp=spp, seed=seed)
        return np.array(img, np.float64)[..., 0] if np.ndim(img) == 3 else np.array(img, np.float64)

    r._set_vis(power, 0.0, uniform=True)
    merged = render(r._scenes["vis"])
    merged_refl = render(r._scenes["vis"], down)  # the floor lit by next-event estimation
    # Linearity (same paths whatever the powers with uniform sampling): halves add up.
    half = power * (np.arange(len(power)) % 2)
    r._set_vis(half, 0.0, uniform=True)
    a = render(r._scenes["vis"])
    r._set_vis(power - half, 0.0, uniform=True)
    b = render(r._scenes["vis"])
    np.testing.assert_allclose(a + b, merged, rtol=1e-4, atol=1e-6 * merged.max())
    # One emitter per luminaire, as small scenes have, radiances set directly.
    sep = dataclasses.replace(luminaire_meshes(hall.leds), merged=False)
    d = mitsuba_scene_dict(hall, "vis", sep)
    scene = mi.load_dict(d, optimize=False)
    params = mi.traverse(scene)
    for k, p in enumerate(power):
        params[f"lum_{k}.emitter.radiance.value"] = float(sep.radiance[k] * p)
    if "ceiling.emitter.radiance.value" in params:
        params["ceiling.emitter.radiance.value"] = 0.0  # as _set_vis(..., ambient=0) did
    params.update()
    ref, ref_refl = render(scene), render(scene, down)
    # Faces seen directly: the same pixels at the same radiance.
    direct = ref - render(scene, hide=True)
    faces = direct > 0.2 * direct.max()
    assert 20 < faces.sum() < 0.2 * faces.size
    np.testing.assert_allclose(merged[faces], ref[faces], rtol=0.05)
    # Reflections: means over the frame and its quadrants agree to Monte Carlo noise (~1 %).
    assert (ref_refl > 0).mean() > 0.9
    for sl in (np.s_[:, :], np.s_[:36, :48], np.s_[:36, 48:], np.s_[36:, :48], np.s_[36:, 48:]):
        assert merged_refl[sl].mean() == pytest.approx(ref_refl[sl].mean(), rel=0.05)  # seed-to-seed spread ~2 %


def test_panels_are_never_reported_by_a_stripe_fragment(hall):
    """Rectangular panels next to round luminaires, 1024 x 768: every detection lies on a
    luminaire's labelled centre (a circle fitted to one stripe of a panel landed up to half the
    panel away, 6-29 px, and moved PnP fixes by up to 62 cm)."""
    import warnings

    # The hall experiment's camera and its frame 512 (seed 12), where it happened.
    cam = hall.camera.replace(width=1024, height=768, fx=750.0, fy=750.0, cx=511.5, cy=383.5)
    scene = hall.replace(camera=cam)
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(7.80856, -0.85631, 0.54103, 359.66575, -4.52254, 1.01692)
    f = fr.frame(fr.bases(pose, seed=3), seed=3)
    labs = [lab for lab in f.labels["leds"] if lab["visible"] and lab["pixel"] is not None]
    shapes = {hall.leds[lab["slot"]].luminaire.shape for lab in labs if lab["fully_visible"]}
    assert shapes == {"disc", "rectangle"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obs = v.detect_leds(f.codes)
    assert len(obs) >= 6
    # (An outline cut by the border is fitted on its visible rim: not what this checks.)
    for o in (o for o in obs if not o.touches_border):
        d = min(math.hypot(lab["pixel"][0] - o.center_px[0], lab["pixel"][1] - o.center_px[1]) for lab in labs)
        assert d < 3.0, (o.center_px, d, o.method)
    # The panels themselves are found (by their envelope: the core's centroid, checked against
    # the chord midpoints), each once.
    panels = [lab for lab in labs if lab["fully_visible"] and hall.leds[lab["slot"]].luminaire.shape == "rectangle"]
    found = [lab for lab in panels
             if sum(math.hypot(lab["pixel"][0] - o.center_px[0], lab["pixel"][1] - o.center_px[1]) < 3.0
                    for o in obs) == 1]
    assert len(panels) >= 5 and len(found) >= len(panels) - 1, (len(found), len(panels))


def test_luminaire_cut_by_the_frame_corner_is_found(hall):
    """A round luminaire cut by the bottom-right corner of a 1024 x 768 hall frame (the hall
    experiment's frame 378): its window's two sides on the image edge run through the
    luminaire, so they must not count in the window's noise estimate (a noise floor taken
    from the whole border put it above the luminaire's level and lost it)."""
    import warnings

    cam = hall.camera.replace(width=1024, height=768, fx=750.0, fy=750.0, cx=511.5, cy=383.5)
    fr = v.FrameRenderer(hall.replace(camera=cam))
    pose = v.Pose.from_degrees(0.16851, -7.91518, 0.98541, 149.45812, -5.86317, -1.14407)
    f = fr.frame(fr.bases(pose, seed=12), seed=12)
    (lab,) = [lab for lab in f.labels["leds"] if lab["visible"] and lab["pixel"] is not None
              and lab["pixel"][0] > 990 and lab["pixel"][1] > 740]
    assert not lab["fully_visible"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obs = v.detect_leds(f.codes)
    d = min(math.hypot(lab["pixel"][0] - o.center_px[0], lab["pixel"][1] - o.center_px[1]) for o in obs)
    assert d < 5.0, d
