"""Today's renderer, frozen for the benchmark's comparison (vlp_sim at commit 2125acb).

The compositing, windowed Mitsuba bases and sensor of vlp_sim before the realism
work (issue 9) and the culling of issue 12, copied as they were so that
``bench_render.py`` can time the old path and the new one in one run, on the
same machine and load. Nothing in the package imports this file.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vlp_sim import backend
from vlp_sim.errors import VlpSimError
from vlp_sim.sim.camera import Camera, Pose
from vlp_sim.sim.scene import Scene


LABELS_SCHEMA = 1


def legacy_frame_rng(seed: int, frame_index: int, stream: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(frame_index), int(stream)]))


def legacy_mitsuba_seed(seed: int, pose_index: int) -> int:
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(pose_index), 0x6D69])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def _matrix(R: np.ndarray, t: np.ndarray, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(scale)
    M[:3, 3] = t
    return M


_FLIP_X = np.diag([1.0, -1.0, -1.0])  # turns a +z-facing primitive to face -z


def led_to_world(position_m, radius_m: float) -> np.ndarray:
    """4 x 4 transform (m) of a downward-facing luminaire disc of ``radius_m`` centred at ``position_m``."""
    r = float(radius_m)
    return _matrix(_FLIP_X, np.asarray(position_m, float), (r, r, 1.0))


def mitsuba_scene_dict(scene: Scene) -> dict:
    """The Mitsuba scene (no sensor) as a dict for ``mi.load_dict``.

    LED k's emitter is ``led_<id>``; the ambient emitter, when present, sits on the
    ceiling as a dim diffuse panel (``ceiling``).
    """
    import mitsuba as mi

    T = mi.ScalarTransform4f
    r = scene.room
    hx, hy, hz = r.half_x, r.half_y, r.height

    def diffuse(v):
        return {"type": "diffuse", "reflectance": {"type": "uniform", "value": float(v)}}

    d = {"type": "scene", "integrator": {"type": "path", "max_depth": scene.render.max_depth}}
    d["floor"] = {"type": "rectangle", "to_world": T(_matrix(np.eye(3), [0, 0, 0], (hx, hy, 1))),
                  "bsdf": diffuse(r.floor_reflectance)}
    ceiling = {"type": "rectangle", "to_world": T(_matrix(_FLIP_X, [0, 0, hz], (hx, hy, 1))),
               "bsdf": diffuse(r.ceiling_reflectance)}
    if scene.ambient_radiance > 0:
        ceiling["emitter"] = {"type": "area", "radiance": {"type": "uniform", "value": float(scene.ambient_radiance)}}
    d["ceiling"] = ceiling
    # Walls: rectangles whose +z normal is turned to point into the room.
    for name, normal, centre, (a, b) in (
        ("wall_px", np.array([-1.0, 0, 0]), [hx, 0, hz / 2], (hy, hz / 2)),
        ("wall_nx", np.array([1.0, 0, 0]), [-hx, 0, hz / 2], (hy, hz / 2)),
        ("wall_py", np.array([0, -1.0, 0]), [0, hy, hz / 2], (hx, hz / 2)),
        ("wall_ny", np.array([0, 1.0, 0]), [0, -hy, hz / 2], (hx, hz / 2)),
    ):
        z_axis = normal
        x_axis = np.array([0, 0, 1.0])
        y_axis = np.cross(z_axis, x_axis)
        R = np.stack([x_axis, y_axis, z_axis], axis=1)
        ext = (hz / 2, a, 1.0)
        d[name] = {"type": "rectangle", "to_world": T(_matrix(R, centre, ext)), "bsdf": diffuse(r.wall_reflectance)}
    for led in scene.leds:
        d[f"led_{led.id}"] = {
            "type": "disk", "to_world": T(led_to_world(led.position_m, led.radius_m)),
            "bsdf": diffuse(0.0),
            "emitter": {"type": "area", "radiance": {"type": "uniform", "value": float(led.radiance)}},
        }
    return d


def mitsuba_sensor(camera: Camera, pose: Pose, crop: tuple | None = None, scale: int = 1):
    """A Mitsuba perspective sensor that images like ``camera`` at ``pose`` (pinhole part).

    Parameters
    ----------
    camera : Camera
        Intrinsics; ``fx`` must equal ``fy``.
    pose : Pose
        Camera pose.
    crop : (x0, y0, w, h), optional
        Window of the (scaled) film to render (px).
    scale : int
        Render the film ``scale`` times smaller than the sensor.
    """
    import mitsuba as mi

    if abs(camera.fx - camera.fy) > 1e-9 * camera.fx:
        raise VlpSimError("rendering needs square pixels (fx == fy)")
    W, H = camera.width // scale, camera.height // scale
    s = camera.width / W  # exact reduction along x
    fx = camera.fx / s
    fov_x = 2.0 * math.degrees(math.atan(0.5 * W / fx))
    # OpenCV pixel centres sit at Mitsuba film coordinates + 0.5; at reduced scale a
    # full-resolution pixel centre u maps to (u + 0.5) / s on the small film.
    cx_film = (camera.cx + 0.5) / s
    cy_film = (camera.cy + 0.5) / (camera.height / H)
    R = pose.R_world_from_camera
    M = np.eye(4)
    M[:3, 0] = -R[:, 0]   # Mitsuba +x = image left
    M[:3, 1] = -R[:, 1]   # Mitsuba +y = image up
    M[:3, 2] = R[:, 2]
    M[:3, 3] = pose.position_m
    film = {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
            "pixel_format": "luminance", "component_format": "float32"}
    if crop is not None:
        x0, y0, w, h = (int(v) for v in crop)
        film.update(crop_offset_x=x0, crop_offset_y=y0, crop_width=w, crop_height=h)
    return mi.load_dict({
        "type": "perspective", "fov": fov_x, "fov_axis": "x",
        # Mitsuba measures the offset in its own frame (+x image left, +y image up).
        "principal_point_offset_x": -(cx_film - W / 2.0) / W,
        "principal_point_offset_y": -(cy_film - H / 2.0) / H,
        "near_clip": 1e-3, "far_clip": 100.0,
        "to_world": mi.ScalarTransform4f(M),
        "sampler": {"type": "independent"},
        "film": film,
    })


_SKEW_LIMIT = 0.15


@functools.lru_cache(maxsize=32)
def _skewed_interval(read_noise_e: float) -> tuple | None:
    """The band of means (e-) where shot plus read noise is skewed beyond ``_SKEW_LIMIT``."""
    s2 = read_noise_e ** 2
    lam = np.logspace(-4, 7, 4000)
    bad = lam / (lam + s2) ** 1.5 > _SKEW_LIMIT
    if not bad.any():
        return None
    i = np.flatnonzero(bad)
    # Widen by one grid step on each side so the band is never too narrow.
    return float(lam[max(i[0] - 1, 0)]), float(lam[min(i[-1] + 1, lam.size - 1)])



def legacy_sensor_apply(self, radiance: np.ndarray, exposure_s: float, rng: np.random.Generator,
              exact_regions: list | None = None) -> np.ndarray:
        """Turn a linear composite frame into ADC codes.

        Parameters
        ----------
        radiance : (H, W) float array
            Exposure-weighted radiance (scene units); each row already carries its
            PWM on-fraction.
        exposure_s : float
            Exposure time (s).
        rng : numpy Generator
            Source of this frame's noise.
        exact_regions : list of (x0, y0, x1, y1), optional
            With ``shot_noise_model == "hybrid"``, the windows (px, half-open) where
            shot noise is drawn exactly from a Poisson law (the LED windows).
            Elsewhere the sum of shot and read noise is drawn from a Gaussian with the
            same mean and variance wherever that sum is nearly symmetric (skewness
            ``lambda / (lambda + sigma_read**2) ** 1.5`` below 0.15), and exactly
            everywhere else. NumPy's Poisson sampler costs about 40 ns a pixel, 0.25 s
            for a 2048 x 1536 frame; the dim background does not need it.

        Returns
        -------
        (H, W) uint8 or uint16 array
            ADC codes (0 .. 2**adc_bits - 1).
        """
        e = np.asarray(radiance, np.float32) * np.float32(self.reference_fill * self.full_well_e / self.reference_radiance)
        if self.dark_current_e:
            e += np.float32(self.dark_current_e)
        np.maximum(e, 0.0, out=e)
        s2 = np.float32(self.read_noise_e ** 2)
        if self.shot_noise and self.shot_noise_model == "exact":
            e = rng.poisson(e).astype(np.float32)
            if self.read_noise_e > 0:
                e += rng.standard_normal(e.shape, dtype=np.float32) * np.float32(self.read_noise_e)
        elif self.shot_noise:
            g = rng.standard_normal(e.shape, dtype=np.float32)
            out = np.sqrt(e + s2) * g
            out += e
            skewed = _skewed_interval(self.read_noise_e)
            if skewed is not None:
                # Skewness of Poisson(lam) + N(0, s2) is lam / (lam + s2)**1.5, largest
                # (0.385 / sigma_read) at lam = 2 s2; only this band needs the exact law.
                idx = np.flatnonzero((e > skewed[0]) & (e < skewed[1]))
                if idx.size:
                    out.ravel()[idx] = rng.poisson(e.ravel()[idx]) + g.ravel()[idx] * np.float32(self.read_noise_e)
            for (x0, y0, x1, y1) in exact_regions or []:
                out[y0:y1, x0:x1] = rng.poisson(e[y0:y1, x0:x1]) + g[y0:y1, x0:x1] * np.float32(self.read_noise_e)
            e = out
        elif self.read_noise_e > 0:
            e = e + rng.standard_normal(e.shape, dtype=np.float32) * np.float32(self.read_noise_e)
        np.clip(e, 0.0, self.full_well_e, out=e)
        x = e
        x *= np.float32(self.max_code / self.full_well_e)
        if self.gamma != 1.0:
            x *= np.float32(1.0 / self.max_code)
            np.power(x, np.float32(1.0 / self.gamma), out=x)
            x *= np.float32(self.max_code)
        np.rint(x, out=x)
        return x.astype(np.uint8 if self.adc_bits <= 8 else np.uint16)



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




def camera_labels(camera: Camera) -> dict:
    return {
        "width": camera.width, "height": camera.height, "K": camera.K.tolist(), "dist": camera.dist.tolist(),
        "row_time_s": camera.row_time_s, "exposure_s": camera.exposure_s, "frame_start_s": camera.frame_start_s,
        "rolling_axis": camera.rolling_axis,
    }


def pose_labels(pose: Pose) -> dict:
    return {
        "position_m": pose.position_m.tolist(), "yaw_deg": pose.yaw_deg, "roll_deg": pose.roll_deg,
        "pitch_deg": pose.pitch_deg, "R_world_from_camera": pose.R_world_from_camera.tolist(),
    }


def led_labels(leds, camera: Camera, pose: Pose, phases: dict, map_leds=None) -> list:
    """One label per LED (visible or not).

    Parameters
    ----------
    leds : sequence of Led
        The LEDs as rendered: their true positions give ``pixel`` and ``bbox``.
    camera : Camera
        The camera as rendered (true intrinsics).
    pose : Pose
        True camera pose.
    phases : dict
        LED-ID -> PWM phase (s).
    map_leds : sequence of Led, optional
        The same LEDs as the user's map has them (nominal positions); ``position_m``
        then holds the map's value and ``true_position_m`` the rendered one.
    """
    out = []
    W, H = camera.width, camera.height
    for slot, led in enumerate(leds):
        c = np.asarray(led.position_m, float)
        zc = float(camera.to_camera(c[None], pose)[0, 2])
        bb = led_image_bbox(camera, pose, led)
        if bb is None or zc <= 0:
            pixel = [math.nan, math.nan]
            visible = fully = False
            bbox = None
        else:
            pixel = camera.project(c[None], pose)[0].tolist()
            # A pixel covers [i - 0.5, i + 0.5): the image touches the sensor when its
            # box overlaps [-0.5, W - 0.5) x [-0.5, H - 0.5).
            visible = bb[2] >= -0.5 and bb[0] < W - 0.5 and bb[3] >= -0.5 and bb[1] < H - 0.5
            fully = bb[0] >= -0.5 and bb[2] < W - 0.5 and bb[1] >= -0.5 and bb[3] < H - 0.5
            bbox = list(bb)
        p = led.profile
        nominal = np.asarray(map_leds[slot].position_m, float) if map_leds is not None else c
        out.append({
            "id": led.id, "position_m": nominal.tolist(), "true_position_m": c.tolist(), "diameter_m": led.diameter_m,
            "pixel": pixel if bbox is not None else None, "bbox": bbox,
            "visible": bool(visible), "fully_visible": bool(fully), "depth_m": zc,
            "distance_m": float(np.linalg.norm(c - pose.position_m)),
            "frequency_hz": p.frequency_hz, "duty": p.duty, "codeword": p.codeword,
            "phase_s": float(phases.get(led.id, 0.0)),
            "stripe_period_rows": p.stripe_period_lines(camera.row_time_s),
        })
    return out




class LegacyFrameRenderer:
    """Today's FrameRenderer (bases + one composited, noised, labelled frame)."""

    def __init__(self, scene: Scene, variant: str | None = None):
        self.scene = scene
        self.renderer = Renderer(scene, variant)

    def bases(self, pose: Pose, seed: int = 0, pose_index: int = 0) -> "BasisSet":
        return self.renderer.render_bases(pose, legacy_mitsuba_seed(seed, pose_index))

    def frame(self, bases: BasisSet, seed: int = 0, frame_index: int = 0, phases: dict | None = None,
              exposure_s: float | None = None, extra_labels: dict | None = None,
              map_leds: tuple | None = None):
        """Composite, add sensor noise and label one frame of a pose.

        Parameters
        ----------
        bases : BasisSet
            From :meth:`bases`.
        seed, frame_index : int
            The frame's randomness (PWM phases, noise) comes from these only.
        phases : dict, optional
            LED-ID -> PWM phase (s); drawn uniformly over a period when omitted.
        exposure_s : float, optional
            Override of the exposure (the bases do not depend on it).
        extra_labels : dict, optional
            Merged into the labels (e.g. dataset indices).
        map_leds : tuple of Led, optional
            The LEDs as the user's map has them (nominal positions, slot by slot),
            written to the labels' ``position_m`` when the rendered ones carry survey errors.
        """
        scene = self.scene
        cam = bases.camera if exposure_s is None else bases.camera.replace(exposure_s=float(exposure_s))
        rng = legacy_frame_rng(seed, frame_index)
        if phases is None:
            phases = {led.id: float(rng.uniform(0.0, led.profile.period_s)) for led in bases.leds}
        b = bases if cam is bases.camera else BasisSet(bases.pose, cam, bases.ambient, bases.bases,
                                                      bases.windows, bases.seed, bases.leds)
        linear = composite(b, phases)
        codes = legacy_sensor_apply(scene.sensor, linear, cam.exposure_s, rng, exact_regions=bases.windows)
        labels = {
            "schema": LABELS_SCHEMA,
            "scene": scene.name,
            "camera": camera_labels(cam),
            "pose": pose_labels(bases.pose),
            "leds": led_labels(bases.leds, cam, bases.pose, phases, map_leds),
            "sensor": scene.sensor.to_dict(),
            "seed": int(seed),
            "frame_index": int(frame_index),
            "render": {"variant": self.renderer.variant, "mitsuba_seed": bases.seed,
                       "spp_led": scene.render.spp_led, "spp_background": scene.render.spp_background,
                       "background_scale": scene.render.background_scale, "max_depth": scene.render.max_depth,
                       "windows": [list(w) for w in bases.windows]},
            "versions": backend.versions(),
        }
        if extra_labels:
            labels.update(extra_labels)
        return codes, linear, labels


