"""Scenes: the room, its luminaires and the camera, loaded and validated from TOML.

A scene file (``scenes/*.toml``, format in ``docs/config_reference.md``) names
a codebook of LED drives, a room, its luminaires, the camera and its sensor.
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
from .led import Codebook, LedProfile, check_resolvable, load_codebook
from .sensor import SensorParams, load_sensor


@dataclass(frozen=True)
class Led:
    """One luminaire: a round, downward-facing Lambertian emitter.

    Parameters
    ----------
    id : int
        LED-ID (key into the codebook).
    position_m : (3,) array
        Centre of the emitting disc (m).
    diameter_m : float
        Disc diameter (m).
    radiance : float
        Radiance when on (scene units; the sensor is calibrated against 1.0).
    profile : LedProfile
        Drive waveform.
    """

    id: int
    position_m: np.ndarray
    diameter_m: float
    radiance: float
    profile: LedProfile

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m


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
    """

    variant: str = "llvm_ad_mono"
    spp_led: int = 64
    spp_background: int = 16
    background_scale: int = 8
    max_depth: int = 3
    window_margin_px: int = 16


@dataclass(frozen=True)
class Scene:
    """Everything needed to render frames of one rig."""

    name: str
    room: Room
    leds: tuple
    camera: Camera
    sensor: SensorParams
    render: RenderSettings
    ambient_radiance: float = 0.0
    default_pose: Pose = field(default_factory=lambda: Pose(np.zeros(3)))
    codebook: Codebook | None = None
    path: Path | None = None
    assumed: tuple = ()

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
        for led in self.leds:
            if led.id == led_id:
                return led
        raise KeyError(led_id)

    def led_map(self) -> dict:
        """LED-ID -> position (m), as the solver takes it."""
        return {led.id: np.asarray(led.position_m, float) for led in self.leds}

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
              "reference_radiance": (1e-300, 1e9), "gamma": (0.1, 10.0), "dark_current_e": (0.0, 1e9)}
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
        d, m = led.diameter_m, spread_m
        if not (-room.half_x + d / 2 + m <= x <= room.half_x - d / 2 - m
                and -room.half_y + d / 2 + m <= y <= room.half_y - d / 2 - m):
            extra = f" when moved by up to {m:g} m per axis" if m else ""
            raise err(f"LED {led.id} at ({x:g}, {y:g}) m with diameter {d:g} m does not fit inside the room "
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
    ``frame_start_s`` (s); ``rolling_axis`` ("rows" or "columns"). In a scene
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
    if sec.has("focal_length_px"):
        if sec.has("focal_length_m"):
            raise sec.error("focal_length_px", "give focal_length_px or focal_length_m (with pixel_pitch_m), "
                            "not both")
        fpx = sec.number("focal_length_px", min=1.0, max=1e6)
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
    cam = Camera(W, H, fpx, fpx, cx, cy, np.array(dist), exposure, row_time, frame_start, axis)
    check_time_precision(cam, exposure, lambda m: sec.error("frame_start_s", m))
    return cam


def parse_render(sec: Section, base: RenderSettings | None = None) -> RenderSettings:
    """Read a ``[render]`` table (every key optional, defaults from ``base``).

    Keys: ``variant`` (Mitsuba variant), ``spp_led``, ``spp_background`` (samples
    per pixel), ``background_scale`` (reduction of the background render),
    ``max_depth`` (path length), ``window_margin_px`` (px). See
    :class:`RenderSettings`.
    """
    b = base or RenderSettings()
    r = RenderSettings(
        variant=sec.string("variant", b.variant),
        spp_led=sec.integer("spp_led", b.spp_led, min=1, max=1 << 16),
        spp_background=sec.integer("spp_background", b.spp_background, min=1, max=1 << 16),
        background_scale=sec.integer("background_scale", b.background_scale, min=1, max=64),
        max_depth=sec.integer("max_depth", b.max_depth, min=1, max=64),
        window_margin_px=sec.integer("window_margin_px", b.window_margin_px, min=2, max=4096),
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

    amb = root.section("ambient", optional=True)
    ambient = amb.number("radiance", 0.0, min=0.0, max=1e6)
    amb.finish()

    cs = root.section("camera")
    camera = parse_camera(cs)
    ps = cs.section("pose", optional=True)
    pos = ps.vector("position_m", 3, [0.0, 0.0, 0.0])
    pose = Pose.from_degrees(*pos, ps.number("yaw_deg", 0.0), ps.number("roll_deg", 0.0, min=-89, max=89),
                             ps.number("pitch_deg", 0.0, min=-89, max=89))
    ps.finish()
    cs.finish()

    leds = []
    led_secs = root.sections("leds")
    if not led_secs:
        raise root.error("leds", "a scene needs at least one [[leds]] table")
    for sec in led_secs:
        led_id = sec.integer("id", min=0)
        if led_id not in codebook:
            raise sec.error("id", f"LED id {led_id} is not in codebook {codebook.path.name} "
                            f"(ids {codebook.ids[0]}..{codebook.ids[-1]})")
        if any(led.id == led_id for led in leds):
            raise sec.error("id", f"duplicate LED id {led_id}")
        p = sec.vector("position_m", 3)
        d = sec.number("diameter_m", 0.10, min=0.0, min_exclusive=True, max=5.0)
        rad = sec.number("radiance", 1.0, min=0.0, min_exclusive=True, max=1e6)
        sec.finish()
        led = Led(led_id, np.array(p), d, rad, codebook[led_id])
        check_led_in_room(room, led, sec)
        idx = codebook.ids.index(led_id)
        check_resolvable(led.profile, camera.row_time_s, camera.exposure_s, codebook.path,
                         f"profile[{idx}].frequency_hz")
        leds.append(led)

    lowest = min(led.position_m[2] for led in leds)
    if pose.position_m[2] >= lowest:
        raise ps.error("position_m", f"camera at z={pose.position_m[2]:g} m is not below the lowest LED "
                       f"(z={lowest:g} m): an upward-looking camera would not see it")
    if not (-room.half_x < pose.position_m[0] < room.half_x and -room.half_y < pose.position_m[1] < room.half_y
            and pose.position_m[2] >= 0):
        raise ps.error("position_m", f"camera at {list(pose.position_m)} m is outside the room")

    sensor = load_sensor(root.section("sensor", optional=True))
    render = parse_render(root.section("render", optional=True))
    root.finish()
    check_scene_parts(camera, leds, sensor, render, ambient, lambda part, m: ConfigError(path, part, m))
    scene = Scene(name, room, tuple(leds), camera, sensor, render, ambient, pose, codebook, path, tuple(assumed))
    check_scene(scene, lambda key, m: ConfigError(path, key, m))
    return scene
