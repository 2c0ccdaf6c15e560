"""Rolling-shutter rendering by basis compositing (docs/design.md section 4).

Per camera pose we render, with Mitsuba, one *basis* image per LED (that LED
alone at full power) plus an *ambient* image (every LED off). Light transport
is linear in emitter power and the scene is static within a frame, so the
frame is exactly::

    image(r, c) = ambient(r, c) + sum_k w_k(r) * basis_k(r, c)

with w_k(r) the fraction of row r's exposure during which LED k is on
(:meth:`vlp_sim.led.LedProfile.row_weights`). Any number of frames (phases,
exposures, noise) then cost a multiply-add each.

To be fast at 2048 x 1536, each basis is rendered in two parts: the LED
*windows* (the LED's image plus a margin) at full resolution and
``spp_led`` samples, and the rest of the frame, which holds only dim
reflections, at ``1/background_scale`` resolution, upsampled. All bases and
the ambient image of a pose use the same sample seeds, so their sum equals
the all-on render to float rounding.

:func:`render_reference` is the brute-force check: the frame rendered slice
by slice in time from the LEDs' instantaneous on/off states.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .. import backend
from .camera import Camera, Pose
from .mitsuba_scene import led_to_world, mitsuba_scene_dict, mitsuba_sensor
from .scene import Scene

_WINDOW_QUANTUM = 32  # window sizes are rounded up to this so Dr.Jit's kernel cache hits


@dataclass
class BasisSet:
    """The linear images of one pose.

    Attributes
    ----------
    pose : Pose
        Camera pose they were rendered at.
    camera : Camera
        Camera they were rendered with.
    ambient : (H, W) float32 array
        Every LED off (scene units of radiance).
    bases : dict[int, (H, W) float32 array]
        LED-ID -> that LED alone, fully on.
    windows : list of (x0, y0, x1, y1)
        Full-resolution windows (px, half-open).
    seed : int
        Mitsuba sample seed.
    leds : tuple of Led
        The LEDs as rendered (IDs, drives and true positions).
    """

    pose: Pose
    camera: Camera
    ambient: np.ndarray
    bases: dict
    windows: list = field(default_factory=list)
    seed: int = 0
    leds: tuple = ()


def led_outline(led, n: int = 72) -> np.ndarray:
    """Points (m) on the rim of a horizontal LED disc, (n, 3)."""
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    r = led.radius_m
    return np.asarray(led.position_m) + np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)


def led_image_bbox(camera: Camera, pose: Pose, led) -> tuple | None:
    """Bounding box ``[u0, v0, u1, v1]`` (px) of an LED's image, or None when behind the camera."""
    rim = led_outline(led)
    zc = camera.to_camera(rim, pose)[:, 2]
    if np.any(zc <= 1e-6):
        return None
    uv = camera.project(rim, pose)
    return (float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max()))


def _windows(scene: Scene, camera: Camera, pose: Pose, leds=None) -> tuple:
    """Full-resolution windows (x0, y0, x1, y1) and, for each, the LED slots it holds."""
    W, H = camera.width, camera.height
    wins = []
    owners = []
    for slot, led in enumerate(leds or scene.leds):
        bb = led_image_bbox(camera, pose, led)
        if bb is None:
            continue
        u0, v0, u1, v1 = bb
        m = scene.render.window_margin_px + 0.25 * max(u1 - u0, v1 - v0)
        x0, y0 = math.floor(u0 - m), math.floor(v0 - m)
        x1, y1 = math.ceil(u1 + m) + 1, math.ceil(v1 + m) + 1
        # Round the size up so that windows of similar size share one compiled kernel.
        w = _WINDOW_QUANTUM * math.ceil((x1 - x0) / _WINDOW_QUANTUM)
        h = _WINDOW_QUANTUM * math.ceil((y1 - y0) / _WINDOW_QUANTUM)
        cxw, cyw = (x0 + x1) // 2, (y0 + y1) // 2
        x0, y0 = cxw - w // 2, cyw - h // 2
        x1, y1 = x0 + w, y0 + h
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 > x0 and y1 > y0:
            wins.append([x0, y0, x1, y1])
            owners.append({slot})
    # Merge overlapping windows so no pixel is rendered twice.
    merged = True
    while merged:
        merged = False
        for i in range(len(wins)):
            for j in range(i + 1, len(wins)):
                a, b = wins[i], wins[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    wins[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    owners[i] |= owners[j]
                    del wins[j], owners[j]
                    merged = True
                    break
            if merged:
                break
    return [tuple(w) for w in wins], owners


class Renderer:
    """Renders basis images of a scene with Mitsuba.

    Parameters
    ----------
    scene : Scene
        The rig.
    variant : str, optional
        Mitsuba variant (default: the scene's preference, with fallback).
    """

    def __init__(self, scene: Scene, variant: str | None = None):
        self.scene = scene
        self.variant = backend.set_variant(variant or scene.render.variant)
        import mitsuba as mi

        self._mi = mi
        self.mi_scene = mi.load_dict(mitsuba_scene_dict(scene), optimize=False)
        self.params = mi.traverse(self.mi_scene)
        # Emitters are addressed by slot (their order in the scene file), so a pose may
        # give the same luminaires other IDs, drives or surveyed positions.
        self._emitter_keys = [f"led_{led.id}.emitter.radiance.value" for led in scene.leds]
        self._shape_keys = [f"led_{led.id}.to_world" for led in scene.leds]
        self._positions = [tuple(led.position_m) for led in scene.leds]
        self._ambient_key = "ceiling.emitter.radiance.value" if scene.ambient_radiance > 0 else None
        self._state = None
        self._current_windows, self._current_owners, self._lit_slots = [], [], set()

    # -- emitter switching ----------------------------------------------------------
    def _place(self, leds) -> None:
        """Move the LED discs to ``leds``' positions (e.g. a survey error)."""
        changed = False
        for i, led in enumerate(leds):
            pos = tuple(float(x) for x in led.position_m)
            if pos != self._positions[i]:
                self.params[self._shape_keys[i]] = self._mi.ScalarTransform4f(led_to_world(pos, led.radius_m))
                self._positions[i] = pos
                changed = True
        if changed:
            self.params.update()
            self._state = None

    def _set_state(self, on: dict, ambient: bool) -> None:
        """``on``: slot index -> power in [0, 1]."""
        state = (tuple(sorted(on.items())), ambient)
        if state == self._state:
            return
        for i, led in enumerate(self.scene.leds):
            self.params[self._emitter_keys[i]] = float(led.radiance * on.get(i, 0.0))
        if self._ambient_key:
            self.params[self._ambient_key] = float(self.scene.ambient_radiance if ambient else 0.0)
        self.params.update()
        self._state = state

    def _render(self, sensor, spp: int, seed: int) -> np.ndarray:
        img = self._mi.render(self.mi_scene, sensor=sensor, spp=int(spp), seed=int(seed))
        a = np.array(img, dtype=np.float32)
        if a.ndim == 3:
            a = a.mean(axis=2) if a.shape[2] > 1 else a[:, :, 0]
        return a

    def _render_pinhole(self, camera: Camera, pose: Pose, seed: int, windowed: bool, spp: int | None) -> tuple:
        """One full-frame linear image of the current emitter state (pinhole optics).

        A window gets ``spp_led`` samples when it holds an LED that is on; elsewhere it
        only sees that LED's dim reflections, which ``spp_background`` samples resolve.
        """
        rs = self.scene.render
        W, H = camera.width, camera.height
        if not windowed:
            sensor = mitsuba_sensor(camera, pose)
            return self._render(sensor, spp or rs.spp_led, seed), []
        s = rs.background_scale
        if s > 1 and (W // s) >= 4 and (H // s) >= 4:
            small = self._render(mitsuba_sensor(camera, pose, scale=s), spp or rs.spp_background, seed)
            full = cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)
        else:
            full = self._render(mitsuba_sensor(camera, pose), spp or rs.spp_background, seed)
        wins = self._current_windows
        lit = self._lit_slots
        for i, (x0, y0, x1, y1) in enumerate(wins):
            crop = (x0, y0, x1 - x0, y1 - y0)
            n = spp or (rs.spp_led if self._current_owners[i] & lit else rs.spp_background)
            full[y0:y1, x0:x1] = self._render(mitsuba_sensor(camera, pose, crop=crop), n, seed + 7919 * (i + 1))
        return full, wins

    def render_bases(self, pose: Pose, seed: int = 0, camera: Camera | None = None,
                     windowed: bool = True, spp: int | None = None, leds: tuple | None = None) -> BasisSet:
        """Render the ambient image and one basis per LED at ``pose``.

        Parameters
        ----------
        pose : Pose
            Camera pose.
        seed : int
            Mitsuba sample seed (the same for every basis, which keeps the sum of
            the bases equal to the all-on render).
        camera : Camera, optional
            Override of the scene's camera (e.g. a perturbed one).
        windowed : bool
            Render LED windows at full resolution and the rest reduced (fast), or
            the whole frame at full resolution and ``spp`` (reference quality).
        spp : int, optional
            Override of the samples per pixel.
        leds : tuple of Led, optional
            The scene's LEDs, slot by slot, with other IDs, drives or positions.
        """
        camera = camera or self.scene.camera
        leds = tuple(leds) if leds is not None else self.scene.leds
        if len(leds) != len(self.scene.leds):
            raise ValueError("leds must give one entry per LED of the scene")
        self._place(leds)
        self._current_windows, self._current_owners = _windows(self.scene, camera, pose, leds) if windowed \
            else ([], [])
        ambient = None
        if self._ambient_key:
            self._set_state({}, True)
            self._lit_slots = set()
            ambient, _ = self._render_distorted(camera, pose, seed, windowed, spp)
        bases = {}
        for i, led in enumerate(leds):
            self._set_state({i: 1.0}, False)
            self._lit_slots = {i}
            bases[led.id], _ = self._render_distorted(camera, pose, seed, windowed, spp)
        if ambient is None:
            ambient = np.zeros((camera.height, camera.width), np.float32)
        return BasisSet(pose, camera, ambient, bases, list(self._current_windows), seed, leds)

    def render_state(self, pose: Pose, on: dict, ambient: bool = True, seed: int = 0,
                     camera: Camera | None = None, windowed: bool = True, spp: int | None = None) -> np.ndarray:
        """Render a global-shutter image with each LED at power ``on[id]`` in [0, 1]."""
        camera = camera or self.scene.camera
        self._place(self.scene.leds)
        self._current_windows, self._current_owners = _windows(self.scene, camera, pose) if windowed else ([], [])
        slot = {led.id: i for i, led in enumerate(self.scene.leds)}
        self._set_state({slot[k]: p for k, p in on.items()}, ambient and self._ambient_key is not None)
        self._lit_slots = {slot[k] for k, p in on.items() if p > 0}
        img, _ = self._render_distorted(camera, pose, seed, windowed, spp)
        return img

    def _render_distorted(self, camera: Camera, pose: Pose, seed: int, windowed: bool, spp) -> tuple:
        if not camera.has_distortion:
            return self._render_pinhole(camera, pose, seed, windowed, spp)
        # Render the undistorted (pinhole) image, then resample it onto the distorted
        # pixel grid: each output pixel looks up where its ray lands on the pinhole image.
        pin = camera.replace(dist=np.zeros(5))
        wins_d = self._current_windows
        if windowed:
            # Windows are chosen in distorted coordinates; render the pinhole windows
            # that cover them.
            pin_wins = []
            for (x0, y0, x1, y1) in wins_d:
                corners = np.array([[x, y] for x in np.linspace(x0, x1, 9) for y in np.linspace(y0, y1, 9)])
                q = camera.normalized(corners)
                u = q[:, 0] * pin.fx + pin.cx
                v = q[:, 1] * pin.fy + pin.cy
                pin_wins.append((max(0, math.floor(u.min()) - 2), max(0, math.floor(v.min()) - 2),
                                 min(pin.width, math.ceil(u.max()) + 3), min(pin.height, math.ceil(v.max()) + 3)))
            self._current_windows = pin_wins
        img, _ = self._render_pinhole(pin, pose, seed, windowed, spp)
        self._current_windows = wins_d
        mapx, mapy = _distortion_maps(camera)
        out = cv2.remap(img, mapx, mapy, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out, wins_d


_MAP_CACHE: dict = {}


def _distortion_maps(camera: Camera) -> tuple:
    key = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy, tuple(camera.dist))
    if key not in _MAP_CACHE:
        uu, vv = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        q = camera.normalized(np.stack([uu.ravel(), vv.ravel()], axis=1))
        mapx = (q[:, 0] * camera.fx + camera.cx).reshape(uu.shape).astype(np.float32)
        mapy = (q[:, 1] * camera.fy + camera.cy).reshape(uu.shape).astype(np.float32)
        _MAP_CACHE.clear()
        _MAP_CACHE[key] = (mapx, mapy)
    return _MAP_CACHE[key]


# -- compositing -----------------------------------------------------------------

def line_weights(leds, camera: Camera, phases: dict) -> dict:
    """Per-line on-fractions ``w_k`` of each LED, LED-ID -> (n_lines,) array."""
    t0 = camera.line_start_times()
    return {led.id: led.profile.row_weights(t0, camera.exposure_s, phases.get(led.id, 0.0)) for led in leds}


def composite(bases: BasisSet, phases: dict, out: np.ndarray | None = None) -> np.ndarray:
    """The rolling-shutter frame (linear radiance) from a pose's bases.

    Parameters
    ----------
    bases : BasisSet
        The pose's ambient and per-LED images (and the LEDs' drives).
    phases : dict
        LED-ID -> PWM phase (s).
    out : array, optional
        Buffer to write into.

    Returns
    -------
    (H, W) float32 array
    """
    cam = bases.camera
    weights = line_weights(bases.leds, cam, phases)
    if out is None:
        out = np.empty_like(bases.ambient)
    np.copyto(out, bases.ambient)
    for led_id, basis in bases.bases.items():
        w = weights[led_id].astype(np.float32)
        w = w[:, None] if cam.rolling_axis == "rows" else w[None, :]
        out += w * basis
    return out


def render_reference(renderer: Renderer, pose: Pose, phases: dict, slices_per_exposure: int = 40,
                     seed: int = 0, spp: int | None = None) -> np.ndarray:
    """Brute-force rolling-shutter frame, rendered time slice by time slice.

    Time runs from the first line's exposure start to the last line's end in
    steps ``dt = T_exp / slices_per_exposure``. At each slice's midpoint every
    LED is set on or off from its drive, the whole (small) frame is rendered with
    Mitsuba, and each line whose exposure contains the slice accumulates
    ``dt / T_exp`` of it. The midpoint rule misplaces each on/off edge by at most
    ``dt / 2``, so a line's LED weight is off by at most ``n_edges * dt / (2 T_exp)``.

    Parameters
    ----------
    renderer : Renderer
        For a small camera (each slice is a full render).
    pose : Pose
        Camera pose.
    phases : dict
        LED-ID -> PWM phase (s).
    slices_per_exposure : int
        Time resolution.
    seed : int
        Sample seed (the same for every slice).
    spp : int, optional
        Samples per pixel.
    """
    scene = renderer.scene
    cam = scene.camera
    dt = cam.exposure_s / slices_per_exposure
    t_lines = cam.line_start_times()
    t_begin, t_end = t_lines[0], t_lines[-1] + cam.exposure_s
    n_slices = int(round((t_end - t_begin) / dt))
    out = np.zeros((cam.height, cam.width), np.float64)
    cache = {}
    for j in range(n_slices):
        t = t_begin + (j + 0.5) * dt
        lines = np.nonzero((t_lines <= t) & (t < t_lines + cam.exposure_s))[0]
        if lines.size == 0:
            continue
        on = {led.id: float(led.profile.state(t, phases.get(led.id, 0.0))) for led in scene.leds}
        key = tuple(sorted(on.items()))
        if key not in cache:
            # The scene is identical for identical states and the seed is fixed, so a
            # repeated state would render the same image: keep it rather than re-render.
            cache[key] = renderer.render_state(pose, on, ambient=True, seed=seed, windowed=False, spp=spp)
        img = cache[key]
        if cam.rolling_axis == "rows":
            out[lines, :] += img[lines, :] * (dt / cam.exposure_s)
        else:
            out[:, lines] += img[:, lines] * (dt / cam.exposure_s)
    return out.astype(np.float32)
