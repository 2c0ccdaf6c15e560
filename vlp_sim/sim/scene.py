"""Scenes: the room, its luminaires and the camera, loaded and validated from TOML.

A scene file (``scenes/*.toml``, format in ``docs/config_reference.md``) names
a codebook of LED drives, a room, its luminaires, the camera and its sensor.
The section parsers here (:func:`parse_camera`, :func:`parse_render`,
:func:`parse_room`, and :func:`vlp_sim.sim.sensor.load_sensor`) are the only
readers of those tables: dataset and experiment overrides go through them too,
so a value is checked against the same bounds wherever it is written. The
Mitsuba side lives in :mod:`vlp_sim.sim.mitsuba_scene`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import Section, load_toml
from ..errors import VlpSimError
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


# -- loading -------------------------------------------------------------------

#: Largest sensor a scene may describe (pixels): a 64 MP frame of float32 bases
#: already needs ~0.25 GB per luminaire in view.
MAX_PIXELS = 64_000_000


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
    return Camera(W, H, fpx, fpx, cx, cy, np.array(dist), exposure, row_time, frame_start, axis)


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
    x, y, z = (float(v) for v in led.position_m)
    d = led.diameter_m
    if not (-room.half_x + d / 2 <= x <= room.half_x - d / 2 and -room.half_y + d / 2 <= y <= room.half_y - d / 2):
        raise sec.error(key, f"LED {led.id} at ({x:g}, {y:g}) m with diameter {d:g} m does not fit "
                        f"inside the room (|x| <= {room.half_x:g}, |y| <= {room.half_y:g} m)")
    if not (0.0 < z < room.height):
        raise sec.error(key, f"LED {led.id} at z={z:g} m must lie below the ceiling "
                        f"(room height {room.height:g} m) and above the floor")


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
    return Scene(name, room, tuple(leds), camera, sensor, render, ambient, pose, codebook, path, tuple(assumed))
