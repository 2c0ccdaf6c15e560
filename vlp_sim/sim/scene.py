"""Scenes: the room, its luminaires and the camera, loaded and validated from TOML.

(Longer than most modules by design: it holds the one parser of every scene
table, docs/design.md section 10, so that a key is checked in one place.)

A scene file (``scenes/*.toml``, format in ``docs/config_reference.md``) names
a codebook of LED drives, a room, its luminaires (listed one by one in
``[[leds]]`` or laid out on ``[[led_grid]]`` grids, each of a
``[luminaires.NAME]`` type), occluders (``[[occluders]]``: pillars, beams), the
ambient light, the camera (with its ``optics`` and ``motion``) and its sensor.
The section parsers here (:func:`parse_camera`, :func:`parse_render`,
:func:`parse_room`, and :func:`vlp_sim.sim.sensor.load_sensor`) are the only
readers of those tables: dataset and experiment overrides go through them too,
so a value is checked against the same bounds wherever it is written. The
Mitsuba side lives in :mod:`vlp_sim.sim.mitsuba_scene`.

Length: the scene's dataclasses, the one parser per table and the physical
checks that scene files, overrides and scenes built in code share sit together
so that each bound is written once, next to the key it bounds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import Section, load_toml
from ..errors import ConfigError, VlpSimError
from .camera import Camera, Pose
from .camera_file import ROTATIONS, load_camera_file
from .led import Codebook, Flicker, LedProfile, check_resolvable, load_codebook
from .luminaire import Luminaire, half_sizes, outline_world, parse_luminaire
from .motion import parse_motion
from .optics import parse_optics
from .sensor import SensorParams, load_sensor


@dataclass(frozen=True)
class Led:
    """One luminaire: a downward-facing emitting face driven by its LED-ID's waveform.

    Parameters
    ----------
    id : int
        LED-ID (key into the codebook). In a building IDs repeat (far apart); the
        luminaire's slot (its index in ``Scene.leds``) tells two of them apart.
    position_m : (3,) array
        Centre of the emitting face (m).
    diameter_m : float
        Size of the face (m): a disc's or ring's outer diameter, a square panel's
        side, unless ``luminaire.size_m`` gives width and depth.
    radiance : float
        Radiance at the face's centre when on (scene units; the sensor is
        calibrated against 1.0).
    profile : LedProfile
        Drive waveform.
    luminaire : Luminaire
        Shape, emission profile, angular pattern, colour, drive response, dimming.
    """

    id: int
    position_m: np.ndarray
    diameter_m: float
    radiance: float
    profile: LedProfile
    luminaire: Luminaire = field(default_factory=Luminaire)

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m

    @property
    def half_sizes_m(self) -> tuple[float, float]:
        """Half width and half depth of the face (m)."""
        return half_sizes(self.luminaire, self.diameter_m)

    @property
    def extent_m(self) -> float:
        """Radius (m) of a circle around the centre that holds the whole face."""
        A, B = self.half_sizes_m
        return math.hypot(A, B) if self.luminaire.shape in ("rectangle", "superellipse") else max(A, B)

    def outline(self, n: int = 72) -> np.ndarray:
        """Points (m) on the face's outer rim, (n, 3)."""
        A, B = self.half_sizes_m
        return outline_world(self.luminaire, self.position_m, A, B, n)


@dataclass(frozen=True)
class Occluder:
    """An opaque, diffuse obstacle: a pillar, a beam, a duct.

    Parameters
    ----------
    kind : {"box", "cylinder"}
        An axis-aligned box, or a vertical cylinder.
    center_m : (3,) tuple
        Centre (m).
    size_m : (3,) tuple
        Box: extents along x, y, z (m). Cylinder: (diameter, diameter, height) (m).
    reflectance : float
        Diffuse reflectance, 0-1.
    """

    kind: str
    center_m: tuple
    size_m: tuple
    reflectance: float = 0.5

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.center_m) - 0.5 * np.asarray(self.size_m)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.center_m) + 0.5 * np.asarray(self.size_m)

    def contains(self, p: np.ndarray) -> bool:
        """Whether point ``p`` (m) is inside or on the occluder."""
        p = np.asarray(p, float)
        if self.kind == "box":
            return bool(np.all(p >= self.lo) and np.all(p <= self.hi))
        c = np.asarray(self.center_m)
        return bool(math.hypot(p[0] - c[0], p[1] - c[1]) <= 0.5 * self.size_m[0] and
                    self.lo[2] <= p[2] <= self.hi[2])

    def to_dict(self) -> dict:
        return {"kind": self.kind, "center_m": list(self.center_m), "size_m": list(self.size_m),
                "reflectance": self.reflectance}


@dataclass(frozen=True)
class Ambient:
    """Room light other than the luminaires: a dim diffuse ceiling panel, optionally flickering.

    Parameters
    ----------
    radiance : float
        Radiance of the ceiling panel (scene units; 0 = dark room).
    color_rgb : (3,) tuple
        Linear RGB gains of its light.
    flicker : Flicker or None
        Mains flicker of its output (None: steady).
    """

    radiance: float = 0.0
    color_rgb: tuple = (1.0, 1.0, 1.0)
    flicker: Flicker | None = None

    def to_dict(self) -> dict:
        return {"radiance": self.radiance, "color_rgb": list(self.color_rgb),
                "flicker": self.flicker.to_dict() if self.flicker else None}


def parse_ambient(sec: Section, base: Ambient | None = None) -> Ambient:
    """Read an ``[ambient]`` table (every key optional, defaults from ``base``).

    Keys: ``radiance`` (scene units, 0-1e6), ``color_rgb`` (three gains >= 0),
    ``flicker_hz`` (Hz, 1-10000: twice the mains frequency), ``flicker_depth``
    (0-1; 0 = steady), ``flicker_waveform`` (sine, rectified).
    """
    b = base or Ambient()
    rad = sec.number("radiance", b.radiance, min=0.0, max=1e6)
    color = sec.vector("color_rgb", 3, list(b.color_rgb), min=0.0, max=100.0)
    bf = b.flicker or Flicker()
    f = sec.number("flicker_hz", bf.frequency_hz, min=1.0, max=1e4)
    depth = sec.number("flicker_depth", bf.depth, min=0.0, max=1.0)
    wf = sec.string("flicker_waveform", bf.waveform, choices=["sine", "rectified"])
    sec.finish()
    return Ambient(rad, tuple(color), Flicker(f, depth, wf) if depth > 0 else None)


@dataclass(frozen=True)
class Room:
    """A box room centred on the origin in x, y with its floor at z = 0 (m)."""

    size_m: tuple
    floor_reflectance: float = 0.5
    wall_reflectance: float = 0.6
    ceiling_reflectance: float = 0.8

    @property
    def half_x(self) -> float:
        return 0.5 * self.size_m[0]

    @property
    def half_y(self) -> float:
        return 0.5 * self.size_m[1]

    @property
    def height(self) -> float:
        return self.size_m[2]


@dataclass(frozen=True)
class RenderSettings:
    """How a pose's basis images are rendered.

    Parameters
    ----------
    variant : str
        Preferred Mitsuba variant.
    spp_led : int
        Samples per pixel inside LED windows.
    spp_background : int
        Samples per pixel of the reduced full-frame background render.
    background_scale : int
        Reduction factor of the background render (1 = full resolution).
    max_depth : int
        Path length limit of Mitsuba's ``path`` integrator.
    window_margin_px : int
        Margin added around each LED's image in its window (px).
    supersample : int
        Samples per pixel side with which a luminaire's face is rasterised
        (``supersample**2`` rays per pixel, on a regular grid).
    background_smooth_px : float
        Gaussian sigma (full-resolution px) with which the reduced background
        render is smoothed before it is interpolated (0 = none): it removes the
        Monte Carlo noise of the dim reflections, leaving the sensor's own noise.
    cull_margin_px : int
        A luminaire gets a basis when its image (with its blur) comes within this
        many pixels of the frame.
    """

    variant: str = "llvm_ad_mono"
    spp_led: int = 64
    spp_background: int = 16
    background_scale: int = 8
    max_depth: int = 3
    window_margin_px: int = 16
    supersample: int = 4
    background_smooth_px: float = 8.0
    cull_margin_px: int = 16


@dataclass(frozen=True)
class Scene:
    """Everything needed to render frames of one rig.

    ``camera_level`` (``[camera.pose] level``): the mount holds the camera level (a rig),
    which a level solver may then take as known (:func:`vlp_sim.vlp.gates.level_check`).
    """

    name: str
    room: Room
    leds: tuple
    camera: Camera
    sensor: SensorParams
    render: RenderSettings
    ambient: Ambient = field(default_factory=Ambient)
    default_pose: Pose = field(default_factory=lambda: Pose(np.zeros(3)))
    codebook: Codebook | None = None
    path: Path | None = None
    assumed: tuple = ()
    occluders: tuple = ()
    reuse: dict = field(default_factory=dict)
    grids: tuple = ()
    camera_level: bool = False

    @property
    def ambient_radiance(self) -> float:
        return self.ambient.radiance

    def __post_init__(self):
        # Every path that builds a scene (a file, an override, Scene.replace in the
        # API) goes through here: types and the size caps that bound the work.
        for name, typ in (("room", Room), ("camera", Camera), ("sensor", SensorParams),
                          ("render", RenderSettings), ("default_pose", Pose)):
            if not isinstance(getattr(self, name), typ):
                raise TypeError(f"Scene.{name} must be a {typ.__name__}, got {type(getattr(self, name)).__name__}")
        if isinstance(self.leds, list):
            object.__setattr__(self, "leds", tuple(self.leds))
        if not isinstance(self.leds, tuple) or not self.leds or not all(isinstance(x, Led) for x in self.leds):
            raise TypeError("Scene.leds must be a non-empty tuple of Led")
        if len(self.leds) > MAX_LEDS:
            raise VlpSimError(f"scene {self.name}: {len(self.leds)} luminaires, more than the {MAX_LEDS} "
                              "vlp_sim renders")
        check_scene_parts(self.camera, self.leds, self.sensor, self.render, self.ambient_radiance,
                          lambda part, m: VlpSimError(f"scene {self.name}: {m}"))

    def led(self, led_id: int) -> Led:
        """The luminaire with this LED-ID (the first one, where IDs repeat)."""
        for led in self.leds:
            if led.id == led_id:
                return led
        raise KeyError(led_id)

    @property
    def ids_repeat(self) -> bool:
        return len({led.id for led in self.leds}) < len(self.leds)

    def positions_of(self, led_id: int) -> np.ndarray:
        """Positions (m) of every luminaire with this LED-ID, (n, 3)."""
        return np.array([led.position_m for led in self.leds if led.id == led_id], float).reshape(-1, 3)

    def led_map(self) -> dict:
        """LED-ID -> position (m), as the solver takes it.

        Raises
        ------
        VlpSimError
            When IDs repeat (a building): an ID alone does not say which luminaire
            was seen; see :meth:`positions_of` and ``reuse``.
        """
        if self.ids_repeat:
            raise VlpSimError(f"scene {self.name}: LED-IDs repeat ({len(self.leds)} luminaires, "
                              f"{len({led.id for led in self.leds})} IDs; reuse: {self.reuse.get('method', '?')}), "
                              "so an ID does not name one position; resolve it from its neighbours "
                              "(Scene.positions_of, Scene.reuse)")
        return {led.id: np.asarray(led.position_m, float) for led in self.leds}

    def id_reuse_distance_m(self) -> float:
        """Smallest horizontal distance (m) between two luminaires with the same LED-ID (inf if none repeat)."""
        by_id: dict = {}
        for led in self.leds:
            by_id.setdefault(led.id, []).append(np.asarray(led.position_m[:2], float))
        best = math.inf
        for pts in by_id.values():
            if len(pts) > 1:
                P = np.array(pts)
                d = np.sqrt(((P[:, None, :] - P[None, :, :]) ** 2).sum(-1))
                d[np.arange(len(P)), np.arange(len(P))] = math.inf
                best = min(best, float(d.min()))
        return best

    def replace(self, **kw) -> "Scene":
        return replace(self, **kw)

    def check_pose(self, pose: Pose, where: str = "pose") -> None:
        """Raise :class:`VlpSimError` if the camera cannot be at ``pose`` in this room."""
        x, y, z = pose.position_m
        r = self.room
        if not (-r.half_x < x < r.half_x and -r.half_y < y < r.half_y):
            raise VlpSimError(f"{where}: camera at x={x:g}, y={y:g} m is outside the room "
                              f"(|x| < {r.half_x:g}, |y| < {r.half_y:g} m)")
        lowest = min(led.position_m[2] for led in self.leds)
        if not (0.0 <= z < lowest):
            raise VlpSimError(f"{where}: camera height z={z:g} m must be in [0, {lowest:g}) m "
                              f"(floor to the lowest LED)")
        for i, occ in enumerate(self.occluders):
            if occ.contains(pose.position_m):
                raise VlpSimError(f"{where}: camera at ({x:g}, {y:g}, {z:g}) m is inside occluders[{i}] "
                                  f"({occ.kind} at {list(occ.center_m)} m)")


# -- limits (docs/design.md section 15) -----------------------------------------

#: Largest sensor a scene may describe (pixels): a 64 MP frame of float32 bases
#: already needs ~0.25 GB per luminaire in view.
MAX_PIXELS = 64_000_000
#: Most luminaires in one scene.
MAX_LEDS = 10_000
#: Most Monte Carlo samples of one render pass (pixels x samples per pixel):
#: Mitsuba 3 refuses a wavefront above 2**32; a pass of this size takes minutes.
MAX_SAMPLES_PER_PASS = 1 << 32
#: float64 resolution of the frame's times, as a fraction of the shorter of the
#: row time and the exposure: 1e-6 keeps the error of a line's on-fraction under
#: ~2e-6, below half a code of a 16-bit ADC.
TIME_RESOLUTION_FRACTION = 1e-6
#: Least mean signal of a fully-on LED pixel, in ADC codes (and 3 sigma above
#: its shot and read noise): below it the frame shows no LED.
MIN_LED_SIGNAL_CODES = 2.0
#: Most mean electrons per pixel the sensor model draws (NumPy's Poisson sampler
#: refuses means above ~9e18; no real sensor holds a millionth of this).
MAX_PIXEL_ELECTRONS = 1e15


def _finite(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)


def check_camera(camera, where: str = "camera") -> None:
    """Raise ``TypeError``/:class:`VlpSimError` unless ``camera`` is a usable :class:`Camera`.

    Catches cameras built in code with missing or impossible values (a config's
    camera has passed :func:`parse_camera`'s bounds already).
    """
    if not isinstance(camera, Camera):
        raise TypeError(f"{where}: camera must be a vlp_sim Camera, got {type(camera).__name__}")
    for name in ("width", "height"):
        v = getattr(camera, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise VlpSimError(f"{where}: camera {name} must be a positive integer (px), got {v!r}")
    for name in ("fx", "fy", "exposure_s", "row_time_s"):
        v = getattr(camera, name)
        if not (_finite(v) and v > 0):
            raise VlpSimError(f"{where}: camera {name} must be a finite number > 0, got {v!r}")
    for name in ("cx", "cy", "frame_start_s"):
        if not _finite(getattr(camera, name)):
            raise VlpSimError(f"{where}: camera {name} must be a finite number, got {getattr(camera, name)!r}")
    if not np.all(np.isfinite(camera.dist)):
        raise VlpSimError(f"{where}: camera dist must be finite")
    if camera.rolling_axis not in ("rows", "columns"):
        raise VlpSimError(f"{where}: camera rolling_axis must be 'rows' or 'columns', got {camera.rolling_axis!r}")


def check_scene_parts(camera, leds, sensor, render, ambient_radiance, err) -> None:
    """The checks every :class:`Scene` passes on construction, whatever built it.

    Camera, LEDs, ambient and sensor values in their bounds, the noise model's
    overflow guard (at the longest exposure a frame may use, 1 s, no pixel asks
    NumPy's Poisson sampler for more than :data:`MAX_PIXEL_ELECTRONS`) and the
    work limits. ``err(part, message)`` builds the exception, ``part`` being
    "camera", "leds", "ambient", "sensor" or "render".
    """
    def run(part, fn, *args):
        try:
            fn(*args)
        except VlpSimError as exc:
            raise err(part, str(exc).removeprefix("scene: ")) from None

    run("camera", check_camera, camera, "camera")
    for led in leds:
        run("leds", check_led, led, "scene")
    if not (_finite(ambient_radiance) and 0.0 <= ambient_radiance <= 1e6):
        raise err("ambient", f"ambient_radiance must be in [0, 1e6], got {ambient_radiance!r}")
    run("sensor", check_sensor, sensor, "sensor")
    t_max = 1.0 if sensor.reference_exposure_s else camera.exposure_s
    peak = (max(led.radiance for led in leds) + ambient_radiance) * sensor.electrons_per_unit(t_max)
    if not peak <= MAX_PIXEL_ELECTRONS:
        raise err("sensor", f"the brightest pixel could hold {peak:.3g} e-, more than the {MAX_PIXEL_ELECTRONS:g} "
                  "the sensor model draws; lower reference_fill or the radiance (or raise reference_radiance)")
    try:
        check_work_limits(camera, render, "camera")
    except VlpSimError as exc:
        raise err("render" if "pass" in str(exc) else "camera", str(exc).removeprefix("camera: ")) from None


def check_sensor(sensor, where: str = "scene") -> None:
    """Raise ``TypeError``/:class:`VlpSimError` unless ``sensor`` holds values :func:`load_sensor` would accept."""
    if not isinstance(sensor, SensorParams):
        raise TypeError(f"{where} must be a SensorParams, got {type(sensor).__name__}")
    bounds = {"full_well_e": (1.0, 1e9), "read_noise_e": (0.0, 1e6), "reference_fill": (1e-300, 10.0),
              "reference_radiance": (1e-300, 1e9), "gamma": (0.1, 10.0), "dark_current_e": (0.0, 1e9),
              "analog_gain": (0.01, 100.0)}
    for name, (lo, hi) in bounds.items():
        val = getattr(sensor, name)
        if not (_finite(val) and lo <= val <= hi):
            raise VlpSimError(f"{where} {name} must be in [{lo:g}, {hi:g}], got {val!r}")
    t = sensor.reference_exposure_s
    if t is not None and not (_finite(t) and 0.0 < t <= 1.0):
        raise VlpSimError(f"{where} reference_exposure_s must be in (0, 1] s or None, got {t!r}")
    if sensor.adc_bits not in (8, 10, 12, 14, 16):
        raise VlpSimError(f"{where} adc_bits must be one of 8, 10, 12, 14, 16, got {sensor.adc_bits!r}")
    if sensor.shot_noise_model not in ("hybrid", "exact"):
        raise VlpSimError(f"{where} shot_noise_model must be 'hybrid' or 'exact'")


def check_led(led, where: str = "scene") -> None:
    """Raise ``TypeError``/:class:`VlpSimError` unless ``led`` is a usable :class:`Led` (finite, positive sizes)."""
    if not isinstance(led, Led):
        raise TypeError(f"{where}: LEDs must be vlp_sim Led objects, got {type(led).__name__}")
    p = np.asarray(led.position_m, dtype=float) if _finite_array(led.position_m) else None
    if p is None or p.shape != (3,):
        raise VlpSimError(f"{where}: LED {led.id!r} position_m must be three finite numbers (m)")
    if not (_finite(led.diameter_m) and led.diameter_m > 0):
        raise VlpSimError(f"{where}: LED {led.id!r} diameter_m must be > 0, got {led.diameter_m!r}")
    if not (_finite(led.radiance) and 0 < led.radiance <= 1e6):
        raise VlpSimError(f"{where}: LED {led.id!r} radiance must be in (0, 1e6], got {led.radiance!r}")
    prof = led.profile
    if not isinstance(prof, LedProfile):
        raise TypeError(f"{where}: LED {led.id!r} profile must be a LedProfile, got {type(prof).__name__}")
    if not (_finite(prof.frequency_hz) and 0 < prof.frequency_hz <= 1e7):
        raise VlpSimError(f"{where}: LED {led.id!r} frequency_hz must be in (0, 1e7] Hz, got {prof.frequency_hz!r}")
    if not (_finite(prof.duty) and 0 < prof.duty <= 1):
        raise VlpSimError(f"{where}: LED {led.id!r} duty must be in (0, 1], got {prof.duty!r}")


def _finite_array(v) -> bool:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    return bool(np.all(np.isfinite(a)))


def check_work_limits(camera: Camera, render: RenderSettings, where: str) -> None:
    """Raise :class:`VlpSimError` when a frame would exceed :data:`MAX_PIXELS` or :data:`MAX_SAMPLES_PER_PASS`."""
    W, H = camera.width, camera.height
    if not (isinstance(W, (int, np.integer)) and isinstance(H, (int, np.integer)) and W >= 1 and H >= 1):
        raise VlpSimError(f"{where}: camera width and height must be positive integers, got {W!r} x {H!r}")
    if W * H > MAX_PIXELS:
        raise VlpSimError(f"{where}: camera {W} x {H} = {W * H / 1e6:.1f} MP is larger than the "
                          f"{MAX_PIXELS / 1e6:g} MP that vlp_sim renders")
    s = -(-W // render.background_scale) * -(-H // render.background_scale) * render.spp_background
    if s > MAX_SAMPLES_PER_PASS:
        raise VlpSimError(f"{where}: the background pass would take {s:.3g} samples (render.spp_background x "
                          f"pixels / background_scale^2), more than the {MAX_SAMPLES_PER_PASS:.3g} of one "
                          "Mitsuba pass")
    s = W * H * render.spp_led
    if s > MAX_SAMPLES_PER_PASS:
        raise VlpSimError(f"{where}: an LED window as large as the {W} x {H} frame would take {s:.3g} samples "
                          f"(render.spp_led x pixels), more than the {MAX_SAMPLES_PER_PASS:.3g} of one Mitsuba pass")


def max_frame_start_s(camera: Camera, exposure_s: float) -> float:
    """Largest ``|frame_start_s|`` (s) whose float64 times keep :data:`TIME_RESOLUTION_FRACTION`."""
    limit = TIME_RESOLUTION_FRACTION * min(camera.row_time_s, exposure_s)
    # spacing(t) <= t * 2**-52: times up to limit * 2**52 are resolved to `limit`.
    span = camera.n_lines * camera.row_time_s + exposure_s
    return max(0.0, limit * 2.0 ** 52 - span)


def check_time_precision(camera: Camera, exposure_s: float, err) -> None:
    """Refuse a ``frame_start_s`` so large that float64 times lose the PWM phase.

    Line r starts at ``frame_start_s + r * row_time_s``; near t = 1e12 s float64
    resolves only ~1e-4 s, five row times, and every line would get the same
    on-fraction. ``err(message)`` builds the exception (a ConfigError naming the key).
    """
    t_end = abs(camera.frame_start_s) + camera.n_lines * camera.row_time_s + exposure_s
    res = float(np.spacing(t_end))
    limit = TIME_RESOLUTION_FRACTION * min(camera.row_time_s, exposure_s)
    if res > limit:
        raise err(f"{camera.frame_start_s:g} s: float64 resolves times near {t_end:.6g} s only to {res:.3g} s, "
                  f"coarser than {TIME_RESOLUTION_FRACTION:g} of the row time / exposure ({limit:.3g} s), so the "
                  f"PWM phase would be lost; give times relative to the frame (|frame_start_s| <= "
                  f"{max_frame_start_s(camera, exposure_s):.4g} s)")


def led_peak_fraction(profile: LedProfile, exposure_s: float) -> float:
    """Largest on-fraction of one line's exposure that ``profile`` can give (0-1]."""
    longest_on = max(b - a for a, b in profile.intervals) * profile.period_s
    return min(1.0, longest_on / exposure_s)


def check_signal(leds, profiles, sensor: SensorParams, exposures: tuple, ambient_radiance: float, err) -> None:
    """Refuse a sensor and exposure that leave an LED black, or that overflow the noise model.

    A fully-on pixel of LED k holds ``radiance_k x electrons_per_unit(T) x peak
    on-fraction`` electrons at exposure T. At the shortest exposure it must give
    at least :data:`MIN_LED_SIGNAL_CODES` codes and stand 3 sigma above its shot
    and read noise (otherwise the labels would call a black image "visible"); at
    the longest it must stay under :data:`MAX_PIXEL_ELECTRONS`. ``profiles`` are
    every drive an LED may carry (a dataset may draw IDs from a codebook).
    ``err(message)`` builds the exception.
    """
    t_lo, t_hi = exposures
    frac = min(led_peak_fraction(p, t_lo) for p in profiles)
    for led in leds:
        e = led.radiance * sensor.electrons_per_unit(t_lo) * frac
        codes = sensor.max_code * min(1.0, e / sensor.full_well_e) ** (1.0 / sensor.gamma)
        noise = math.sqrt(e + sensor.read_noise_e ** 2) if sensor.shot_noise else sensor.read_noise_e
        if codes < MIN_LED_SIGNAL_CODES or e < 3.0 * noise:
            raise err(f"LED {led.id} would give {e:.3g} e- ({codes:.3g} ADC codes, noise {noise:.3g} e-) at the "
                      f"shortest exposure {t_lo:g} s: every frame would show it black (need >= "
                      f"{MIN_LED_SIGNAL_CODES:g} codes and 3 sigma); raise the exposure, reference_fill or the "
                      "LED's radiance, or lower full_well_e or reference_radiance")
    peak = (max(led.radiance for led in leds) + ambient_radiance) * sensor.electrons_per_unit(t_hi)
    if not peak <= MAX_PIXEL_ELECTRONS:
        raise err(f"the brightest pixel would hold {peak:.3g} e- at exposure {t_hi:g} s, more than the "
                  f"{MAX_PIXEL_ELECTRONS:g} the sensor model draws; lower reference_fill, the exposure or the radiance "
                  "(or raise reference_radiance)")


def check_leds_in_room(room: Room, leds, err, spread_m: float = 0.0, camera_top_m: float | None = None) -> None:
    """Every LED fits inside ``room`` below its ceiling, also when moved by ``spread_m`` on each axis.

    ``spread_m`` is the largest perturbation a pose may draw (a dataset's
    ``perturb.led_position_m`` times :data:`vlp_sim.data.config.PERTURB_TRUNCATION`);
    ``camera_top_m`` the highest camera position, which every LED must stay above.
    """
    for led in leds:
        x, y, z = (float(v) for v in led.position_m)
        m = spread_m
        # The luminaire's own outline (disc, panel, ring...), not a disc of its size.
        rim = led.outline(36)
        if not (rim[:, 0].min() - m >= -room.half_x - 1e-9 and rim[:, 0].max() + m <= room.half_x + 1e-9
                and rim[:, 1].min() - m >= -room.half_y - 1e-9 and rim[:, 1].max() + m <= room.half_y + 1e-9):
            extra = f" when moved by up to {m:g} m per axis" if m else ""
            raise err(f"LED {led.id} at ({x:g}, {y:g}) m with size {led.diameter_m:g} m does not fit inside the room "
                      f"(|x| <= {room.half_x:g}, |y| <= {room.half_y:g} m){extra}")
        if not (m < z < room.height - m):
            extra = f" also when moved by up to {m:g} m" if m else ""
            raise err(f"LED {led.id} at z={z:g} m must lie below the ceiling (room height {room.height:g} m) "
                      f"and above the floor{extra}")
        if camera_top_m is not None and not z - m > camera_top_m:
            raise err(f"LED {led.id} at z={z:g} m{f' (moved by up to {m:g} m)' if m else ''} is not above the "
                      f"highest camera position z={camera_top_m:g} m: an upward-looking camera would not see it")


def check_scene(scene: "Scene", err, exposures: tuple | None = None, profiles=None,
                led_spread_m: float = 0.0, camera_top_m: float | None = None) -> None:
    """The physical checks every scene passes, from a file or built from overrides.

    LEDs inside the room (after a perturbation of up to ``led_spread_m``) and
    above every camera position, sizes within :data:`MAX_PIXELS` and
    :data:`MAX_SAMPLES_PER_PASS`, frame times within float64's resolution
    (:func:`check_time_precision`) and a sensor that shows the LEDs without
    overflowing (:func:`check_signal`) at every exposure in ``exposures``
    (default the camera's). ``err(key, message)`` builds the exception naming
    the config key.
    """
    exposures = exposures or (scene.camera.exposure_s, scene.camera.exposure_s)
    check_work_limits(scene.camera, scene.render, f"scene {scene.name}")
    check_leds_in_room(scene.room, scene.leds, lambda m: err("leds", m), led_spread_m, camera_top_m)
    check_time_precision(scene.camera, exposures[0], lambda m: err("camera.frame_start_s", m))
    check_signal(scene.leds, profiles or [led.profile for led in scene.leds], scene.sensor, exposures,
                 scene.ambient_radiance, lambda m: err("sensor", m))


# -- loading -------------------------------------------------------------------


def parse_camera(sec: Section, base: Camera | None = None) -> Camera:
    """Read a ``[camera]`` table: the camera of a scene file, or an override of ``base``.

    Keys (units): ``width``, ``height`` (px); the focal length as
    ``focal_length_px`` (px) or as ``focal_length_m`` (m) with ``pixel_pitch_m``
    (m); ``principal_point_px`` ([cx, cy] px, default the sensor centre);
    ``dist`` (k1, k2, p1, p2, k3); ``exposure_s``, ``row_time_s``,
    ``frame_start_s`` (s); ``rolling_axis`` ("rows" or "columns"); the
    sub-tables ``optics`` (:func:`vlp_sim.sim.optics.parse_optics`) and ``motion``
    (:func:`vlp_sim.sim.motion.parse_motion`). In a scene
    file (``base`` None) the size, focal length, exposure and row time are
    required; as an override every key is optional and defaults to ``base``. The
    same bounds hold either way. The caller reads any ``pose`` sub-table.

    ``model`` names a camera file (a shipped name such as ``lumia_1020``, or a
    path; :mod:`vlp_sim.sim.camera_file`) whose stored-image camera becomes
    ``base``, so the table's other keys override it; ``storage_rotation_deg``
    (0, 90, 180, 270) replaces the file's storage rotation.

    Raises
    ------
    ConfigError
        Naming the file and key of the first problem.
    """
    if sec.has("model") or sec.has("storage_rotation_deg"):
        rot = sec.integer("storage_rotation_deg") if sec.has("storage_rotation_deg") else None
        if rot is not None and rot not in ROTATIONS:
            raise sec.error("storage_rotation_deg", f"expected one of {ROTATIONS} (deg, clockwise), got {rot}")
        base = load_camera_file(sec.resource("model", "cameras"), rot).camera
    W = sec.integer("width", base.width if base else _REQUIRED, min=8, max=20000)
    H = sec.integer("height", base.height if base else _REQUIRED, min=8, max=20000)
    if W * H > MAX_PIXELS:
        raise sec.error("width", f"{W} x {H} = {W * H / 1e6:.1f} MP is larger than the {MAX_PIXELS / 1e6:g} MP "
                        "that vlp_sim renders")
    f_m = base.focal_length_m if base else None
    if sec.has("focal_length_px"):
        if sec.has("focal_length_m"):
            raise sec.error("focal_length_px", "give focal_length_px or focal_length_m (with pixel_pitch_m), "
                            "not both")
        fpx = sec.number("focal_length_px", min=1.0, max=1e6)
        f_m = None
    elif sec.has("focal_length_m") or base is None:
        f_m = sec.number("focal_length_m", min=0.0, min_exclusive=True, max=1.0)
        pitch = sec.number("pixel_pitch_m", min=0.0, min_exclusive=True, max=1e-3)
        fpx = f_m / pitch
    else:
        fpx = base.fx
    pp = sec.vector("principal_point_px", 2, None)
    if pp is None:
        # A new size moves the default principal point to its centre.
        same = base is not None and (W, H) == (base.width, base.height)
        pp = (base.cx, base.cy) if same else ((W - 1) / 2.0, (H - 1) / 2.0)
    cx, cy = pp
    if not (-0.5 <= cx <= W - 0.5 and -0.5 <= cy <= H - 0.5):
        raise sec.error("principal_point_px", f"({cx:g}, {cy:g}) px lies outside the {W} x {H} sensor")
    dist = sec.vector("dist", 5, list(base.dist) if base else [0.0] * 5, min=-100.0, max=100.0)
    exposure = sec.number("exposure_s", base.exposure_s if base else _REQUIRED, min=0.0, min_exclusive=True,
                          max=1.0)
    row_time = sec.number("row_time_s", base.row_time_s if base else _REQUIRED, min=0.0, min_exclusive=True,
                          max=1.0)
    frame_start = sec.number("frame_start_s", base.frame_start_s if base else 0.0)
    axis = sec.string("rolling_axis", base.rolling_axis if base else "rows", choices=["rows", "columns"])
    os_ = sec.section("optics", optional=True)
    optics = parse_optics(os_, base.optics if base else None, width=W, height=H, focal_length_m=f_m)
    os_.finish()
    ms = sec.section("motion", optional=True)
    motion = parse_motion(ms, base.motion if base else None)
    ms.finish()
    cam = Camera(W, H, fpx, fpx, cx, cy, np.array(dist), exposure, row_time, frame_start, axis, optics, motion, f_m)
    check_time_precision(cam, exposure, lambda m: sec.error("frame_start_s", m))
    return cam


def parse_render(sec: Section, base: RenderSettings | None = None) -> RenderSettings:
    """Read a ``[render]`` table (every key optional, defaults from ``base``).

    Keys: ``variant`` (Mitsuba variant), ``spp_led``, ``spp_background`` (samples
    per pixel), ``background_scale`` (reduction of the background render),
    ``max_depth`` (path length), ``window_margin_px`` (px), ``supersample``
    (rays per pixel side on luminaire faces, 1-16), ``background_smooth_px`` (px),
    ``cull_margin_px`` (px). See :class:`RenderSettings`.
    """
    b = base or RenderSettings()
    r = RenderSettings(
        variant=sec.string("variant", b.variant),
        spp_led=sec.integer("spp_led", b.spp_led, min=1, max=1 << 16),
        spp_background=sec.integer("spp_background", b.spp_background, min=1, max=1 << 16),
        background_scale=sec.integer("background_scale", b.background_scale, min=1, max=64),
        max_depth=sec.integer("max_depth", b.max_depth, min=1, max=64),
        window_margin_px=sec.integer("window_margin_px", b.window_margin_px, min=2, max=4096),
        supersample=sec.integer("supersample", b.supersample, min=1, max=16),
        background_smooth_px=sec.number("background_smooth_px", b.background_smooth_px, min=0.0, max=256.0),
        cull_margin_px=sec.integer("cull_margin_px", b.cull_margin_px, min=0, max=4096),
    )
    sec.finish()
    return r


def parse_room(sec: Section) -> Room:
    """Read the ``[room]`` table: ``size_m`` ([x, y, z] m) and the three reflectances (0-1)."""
    size = sec.vector("size_m", 3, min=0.0, max=1000.0)
    if min(size) <= 0:
        raise sec.error("size_m", f"expected three positive extents, got {size}")
    room = Room(tuple(size),
                sec.number("floor_reflectance", 0.5, min=0.0, max=1.0),
                sec.number("wall_reflectance", 0.6, min=0.0, max=1.0),
                sec.number("ceiling_reflectance", 0.8, min=0.0, max=1.0))
    sec.finish()
    return room


def check_led_in_room(room: Room, led: Led, sec: Section, key: str = "position_m") -> None:
    """Raise a :class:`ConfigError` at ``sec.key`` unless ``led`` fits inside ``room`` below its ceiling."""
    check_leds_in_room(room, [led], lambda m: sec.error(key, m))


_REQUIRED = Section.REQUIRED

#: Scenes with at most this many luminaires label every one of them in each frame;
#: larger ones label those whose image comes near the frame.
LABEL_ALL_MAX = 64


def parse_occluder(sec: Section, room: Room) -> Occluder:
    """Read one ``[[occluders]]`` table.

    Keys: ``kind`` (box, cylinder); ``center_m`` ([x, y, z] m); ``size_m`` (box:
    [x, y, z] extents m) or, for a cylinder, ``diameter_m`` and ``height_m`` (m);
    ``reflectance`` (0-1, default 0.5). The occluder must lie inside the room.
    """
    kind = sec.string("kind", "box", choices=["box", "cylinder"])
    c = sec.vector("center_m", 3)
    if kind == "box":
        size = sec.vector("size_m", 3, min=1e-3, max=1000.0)
    else:
        d = sec.number("diameter_m", min=1e-3, max=1000.0)
        h = sec.number("height_m", min=1e-3, max=1000.0)
        size = [d, d, h]
    refl = sec.number("reflectance", 0.5, min=0.0, max=1.0)
    sec.finish()
    occ = Occluder(kind, tuple(c), tuple(size), refl)
    lo, hi = occ.lo, occ.hi
    if not (lo[0] >= -room.half_x - 1e-9 and hi[0] <= room.half_x + 1e-9 and lo[1] >= -room.half_y - 1e-9
            and hi[1] <= room.half_y + 1e-9 and lo[2] >= -1e-9 and hi[2] <= room.height + 1e-9):
        raise sec.error("center_m", f"{kind} from {lo.round(3).tolist()} to {hi.round(3).tolist()} m does not fit "
                        f"inside the room ({room.size_m} m)")
    return occ


def _luminaire_types(root: Section) -> dict:
    types = {"default": Luminaire()}
    ls = root.section("luminaires", optional=True)
    for name in list(ls.data):
        if not isinstance(name, str) or not name.replace("_", "").isalnum():
            raise ls.error(str(name), "a luminaire type name must be letters, digits and _")
        sub = ls.section(name)
        types[name] = parse_luminaire(sub)
        sub.finish()
    ls.finish()
    return types


def _luminaire_of(sec: Section, types: dict, key: str = "luminaire") -> Luminaire:
    name = sec.string(key, "default")
    if name not in types:
        raise sec.error(key, f"unknown luminaire type {name!r}; the scene defines "
                        f"{', '.join(sorted(types))} ([luminaires.NAME] tables)")
    return types[name]


def _grid_leds(sec: Section, types: dict, codebook: Codebook) -> tuple[list, dict]:
    """The luminaires of one ``[[led_grid]]`` table and a description of its ID tiling."""
    origin = sec.vector("origin_m", 3)
    pitch = sec.vector("pitch_m", 2, min=1e-3, max=1000.0)
    count = sec.raw("count")
    if (not isinstance(count, list) or len(count) != 2 or
            any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in count)):
        raise sec.error("count", f"expected [nx, ny], two integers >= 1, got {count!r}")
    nx, ny = count
    if nx * ny > 100_000:
        raise sec.error("count", f"{nx} x {ny} luminaires is more than the 100000 a scene may hold")
    diameter = sec.number("diameter_m", 0.10, min=0.0, min_exclusive=True, max=5.0)
    rad = sec.number("radiance", 1.0, min=0.0, min_exclusive=True, max=1e6)
    pattern = sec.raw("luminaire_pattern", None)
    if pattern is not None:
        if not isinstance(pattern, list) or not pattern or not all(isinstance(x, str) for x in pattern):
            raise sec.error("luminaire_pattern", "expected an array of luminaire type names")
        for name in pattern:
            if name not in types:
                raise sec.error("luminaire_pattern", f"unknown luminaire type {name!r}")
        lums = [types[n] for n in pattern]
        if sec.has("luminaire"):
            raise sec.error("luminaire", "give luminaire or luminaire_pattern, not both")
    else:
        lums = [_luminaire_of(sec, types)]
    diameters = sec.vector("diameter_pattern_m", len(lums), [diameter] * len(lums), min=1e-4, max=5.0)
    tile = sec.raw("id_tile", None)
    if tile is not None:
        if (not isinstance(tile, list) or not tile or not all(isinstance(r, list) and r for r in tile)
                or len({len(r) for r in tile}) != 1
                or any(isinstance(x, bool) or not isinstance(x, int) for r in tile for x in r)):
            raise sec.error("id_tile", "expected a rectangular array of arrays of LED-IDs (rows along y)")
        tile_ids = [list(r) for r in tile]
        if sec.has("id_start") or sec.has("id_tile_size"):
            raise sec.error("id_tile", "give id_tile, or id_start with id_tile_size, not both")
    else:
        start = sec.integer("id_start", 1, min=0)
        tsize = sec.raw("id_tile_size", [nx, ny])
        if (not isinstance(tsize, list) or len(tsize) != 2 or
                any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in tsize)):
            raise sec.error("id_tile_size", f"expected [tx, ty], two integers >= 1, got {tsize!r}")
        tx, ty = tsize
        tile_ids = [[start + i + tx * j for i in range(tx)] for j in range(ty)]
    ty, tx = len(tile_ids), len(tile_ids[0])
    for r in tile_ids:
        for x in r:
            if x not in codebook:
                raise sec.error("id_tile" if tile is not None else "id_start",
                                f"LED id {x} of the grid's tiling is not in codebook {codebook.path.name} "
                                f"(ids {codebook.ids[0]}..{codebook.ids[-1]})")
    leds = []
    for j in range(ny):
        for i in range(nx):
            k = (i + j) % len(lums)
            led_id = tile_ids[j % ty][i % tx]
            pos = np.array([origin[0] + i * pitch[0], origin[1] + j * pitch[1], origin[2]])
            leds.append(Led(led_id, pos, diameters[k], rad, codebook[led_id], lums[k]))
    info = {"origin_m": origin, "pitch_m": pitch, "count": [nx, ny], "id_tile": tile_ids,
            "reuse_period_m": [tx * pitch[0], ty * pitch[1]]}
    return leds, info


def load_scene(path: str | Path) -> Scene:
    """Load and validate a scene file.

    Parameters
    ----------
    path : str or Path
        A scene file (``scenes/*.toml``), or the name of a shipped one (``paper_rig``).

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        Naming the file and key of the first problem found.
    """
    from ..resources import is_name, shipped

    if not isinstance(path, (str, Path)):
        raise TypeError(f"load_scene: path must be a str or Path (a scene file or a shipped scene's name), "
                        f"got {type(path).__name__}")
    if isinstance(path, str) and is_name(path, "scenes"):
        path = shipped("scenes", path)
    path = Path(path)
    root = Section(load_toml(path), path)
    root.integer("schema", 1, min=1, max=1)
    name = root.string("name", path.stem)
    root.string("description", "")
    assumed = root.raw("assumed", [])
    if not isinstance(assumed, list) or not all(isinstance(a, str) for a in assumed):
        raise root.error("assumed", "expected an array of dotted key names")

    codebook = load_codebook(root.resource("codebook", "led_profiles"))
    room = parse_room(root.section("room"))
    ambient = parse_ambient(root.section("ambient", optional=True))

    cs = root.section("camera")
    camera = parse_camera(cs)
    ps = cs.section("pose", optional=True)
    pos = ps.vector("position_m", 3, [0.0, 0.0, 0.0])
    pose = Pose.from_degrees(*pos, ps.number("yaw_deg", 0.0), ps.number("roll_deg", 0.0, min=-89, max=89),
                             ps.number("pitch_deg", 0.0, min=-89, max=89))
    camera_level = ps.boolean("level", False, doc="the camera is held level by its mount (a rig): a fix from "
                              "two LEDs without gravity may then be ok; otherwise it is suspect (its tilt is untested)")
    ps.finish()
    cs.finish()

    types = _luminaire_types(root)
    leds = []
    led_secs = root.sections("leds", optional=True)
    grid_secs = root.sections("led_grid", optional=True)
    if not led_secs and not grid_secs:
        raise root.error("leds", "a scene needs at least one [[leds]] or [[led_grid]] table")
    owners = []
    for sec in led_secs:
        led_id = sec.integer("id", min=0)
        if led_id not in codebook:
            raise sec.error("id", f"LED id {led_id} is not in codebook {codebook.path.name} "
                            f"(ids {codebook.ids[0]}..{codebook.ids[-1]})")
        p = sec.vector("position_m", 3)
        d = sec.number("diameter_m", 0.10, min=0.0, min_exclusive=True, max=5.0)
        rad = sec.number("radiance", 1.0, min=0.0, min_exclusive=True, max=1e6)
        lum = parse_luminaire(sec, _luminaire_of(sec, types))
        sec.finish()
        leds.append(Led(led_id, np.array(p), d, rad, codebook[led_id], lum))
        owners.append((sec, "position_m"))
    grids = []
    for sec in grid_secs:
        gl, info = _grid_leds(sec, types, codebook)
        sec.finish()
        leds.extend(gl)
        owners.extend([(sec, "origin_m")] * len(gl))
        grids.append(info)
    for led, (sec, key) in zip(leds, owners):
        check_led_in_room(room, led, sec, key)
    checked = set()
    for led in leds:
        if led.id not in checked:
            idx = codebook.ids.index(led.id)
            check_resolvable(led.profile, camera.row_time_s, camera.exposure_s, codebook.path,
                             f"profile[{idx}].frequency_hz")
            checked.add(led.id)

    occluders = tuple(parse_occluder(sec, room) for sec in root.sections("occluders", optional=True))

    rs = root.section("reuse", optional=True)
    reuse = {"method": rs.string("method", "IDs unique" if not grids else "grid tiling")}
    stated = rs.number("min_distance_m", None, min=0.0, max=1e6)
    rs.finish()
    # A scene of the layout alone (default sensor, calibrated at this camera's exposure) to measure ID reuse.
    tmp = Scene(name, room, tuple(leds), camera, SensorParams(reference_exposure_s=camera.exposure_s),
                RenderSettings())
    actual = tmp.id_reuse_distance_m()
    if tmp.ids_repeat:
        if stated is None:
            if not grids:
                seen = set()
                for sec, led in zip(led_secs, leds):
                    if led.id in seen:
                        raise sec.error("id", f"duplicate LED id {led.id} (a building that reuses IDs states "
                                        "[reuse] min_distance_m)")
                    seen.add(led.id)
            raise rs.error("min_distance_m", f"LED-IDs repeat (closest repeat {actual:.3g} m apart): state the "
                           "reuse distance ([reuse] min_distance_m) so that positioning can rely on it")
        if actual < stated - 1e-9:
            raise rs.error("min_distance_m", f"two luminaires with the same LED-ID are only {actual:.3g} m apart, "
                           f"closer than the stated {stated:g} m")
    reuse.update(min_distance_m=stated if stated is not None else actual, measured_min_distance_m=actual,
                 grids=grids)

    lowest = min(led.position_m[2] for led in leds)
    if pose.position_m[2] >= lowest:
        raise ps.error("position_m", f"camera at z={pose.position_m[2]:g} m is not below the lowest LED "
                       f"(z={lowest:g} m): an upward-looking camera would not see it")
    if not (-room.half_x < pose.position_m[0] < room.half_x and -room.half_y < pose.position_m[1] < room.half_y
            and pose.position_m[2] >= 0):
        raise ps.error("position_m", f"camera at {list(pose.position_m)} m is outside the room")

    # A camera file's [imaging] table (its measured response and processing) is the
    # base the scene's [sensor] keys override.
    imaging = None
    if cs.has("model"):
        imaging = load_camera_file(cs.resource("model", "cameras")).imaging
    sensor = load_sensor(root.section("sensor", optional=True), imaging)
    if sensor.reference_exposure_s is None:
        # The calibration holds at the scene camera's exposure unless the file says otherwise.
        sensor = replace(sensor, reference_exposure_s=camera.exposure_s)
    render = parse_render(root.section("render", optional=True))
    root.finish()
    check_scene_parts(camera, leds, sensor, render, ambient.radiance, lambda part, m: ConfigError(path, part, m))
    scene = Scene(name, room, tuple(leds), camera, sensor, render, ambient, pose, codebook, path, tuple(assumed),
                  occluders, reuse, tuple(grids), camera_level)
    check_scene(scene, lambda key, m: ConfigError(path, key, m))
    for i, occ in enumerate(occluders):
        if occ.contains(pose.position_m):
            raise ps.error("position_m", f"camera is inside occluders[{i}]")
    return scene
