"""Scenes: the room, its LEDs and the camera, loaded from TOML and built in Mitsuba.

This module is the one place that knows Mitsuba's camera frame (+x = image
left, +y = image up); everything outside it uses the OpenCV convention of
:mod:`vlp_sim.camera`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .camera import Camera, Pose
from .config import ConfigError, Section, VlpSimError, load_toml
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

    @property
    def led_positions(self) -> np.ndarray:
        return np.array([led.position_m for led in self.leds])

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

def load_scene(path: str | Path) -> Scene:
    """Load and validate a scene file.

    Parameters
    ----------
    path : str or Path
        A ``scenes/*.toml`` file.

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        Naming the file and key of the first problem found.
    """
    path = Path(path)
    root = Section(load_toml(path), path)
    root.integer("schema", 1, min=1, max=1)
    name = root.string("name", path.stem)
    root.string("description", "")
    assumed = root.data.get("assumed", [])
    root._seen.add("assumed")
    if not isinstance(assumed, list) or not all(isinstance(a, str) for a in assumed):
        raise root.error("assumed", "expected an array of dotted key names")

    cb_path = root.path_value("codebook")
    codebook = load_codebook(cb_path)

    rs = root.section("room")
    size = rs.vector("size_m", 3, min=0.0)
    if min(size) <= 0:
        raise rs.error("size_m", f"expected three positive extents, got {size}")
    room = Room(tuple(size),
                rs.number("floor_reflectance", 0.5, min=0.0, max=1.0),
                rs.number("wall_reflectance", 0.6, min=0.0, max=1.0),
                rs.number("ceiling_reflectance", 0.8, min=0.0, max=1.0))
    rs.finish()

    amb = root.section("ambient", optional=True)
    ambient = amb.number("radiance", 0.0, min=0.0)
    amb.finish()

    cs = root.section("camera")
    width = cs.integer("width", min=8, max=20000)
    height = cs.integer("height", min=8, max=20000)
    f_m = cs.number("focal_length_m", min=0.0, min_exclusive=True, max=1.0)
    pitch = cs.number("pixel_pitch_m", min=0.0, min_exclusive=True, max=1e-3)
    fpx = f_m / pitch
    pp = cs.vector("principal_point_px", 2, None)
    cx, cy = pp if pp is not None else ((width - 1) / 2.0, (height - 1) / 2.0)
    dist = cs.vector("dist", 5, [0.0] * 5)
    exposure = cs.number("exposure_s", min=0.0, min_exclusive=True, max=1.0)
    row_time = cs.number("row_time_s", min=0.0, min_exclusive=True, max=1.0)
    frame_start = cs.number("frame_start_s", 0.0)
    axis = cs.string("rolling_axis", "rows", choices=["rows", "columns"])
    camera = Camera(width, height, fpx, fpx, cx, cy, np.array(dist), exposure, row_time, frame_start, axis)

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
            raise sec.error("id", f"LED id {led_id} is not in codebook {cb_path.name} "
                            f"(ids {codebook.ids[0]}..{codebook.ids[-1]})")
        if any(led.id == led_id for led in leds):
            raise sec.error("id", f"duplicate LED id {led_id}")
        p = sec.vector("position_m", 3)
        d = sec.number("diameter_m", 0.10, min=0.0, min_exclusive=True, max=5.0)
        rad = sec.number("radiance", 1.0, min=0.0, min_exclusive=True)
        sec.finish()
        x, y, z = p
        if not (-room.half_x + d / 2 <= x <= room.half_x - d / 2 and -room.half_y + d / 2 <= y <= room.half_y - d / 2):
            raise sec.error("position_m", f"LED {led_id} at ({x:g}, {y:g}) m with diameter {d:g} m does not fit "
                            f"inside the room (|x| <= {room.half_x:g}, |y| <= {room.half_y:g} m)")
        if not (0.0 < z < room.height):
            raise sec.error("position_m", f"LED {led_id} at z={z:g} m must lie below the ceiling "
                            f"(room height {room.height:g} m) and above the floor")
        prof = codebook[led_id]
        idx = sorted(codebook.profiles).index(led_id)
        check_resolvable(prof, row_time, exposure, codebook.path, f"profile[{idx}].frequency_hz")
        leds.append(Led(led_id, np.array(p), d, rad, prof))

    lowest = min(led.position_m[2] for led in leds)
    if pose.position_m[2] >= lowest:
        raise ps.error("position_m", f"camera at z={pose.position_m[2]:g} m is not below the lowest LED "
                       f"(z={lowest:g} m): an upward-looking camera would not see it")
    if not (-room.half_x < pose.position_m[0] < room.half_x and -room.half_y < pose.position_m[1] < room.half_y
            and pose.position_m[2] >= 0):
        raise ps.error("position_m", f"camera at {list(pose.position_m)} m is outside the room")

    sensor = load_sensor(root.section("sensor", optional=True))

    rd = root.section("render", optional=True)
    render = RenderSettings(
        variant=rd.string("variant", "llvm_ad_mono"),
        spp_led=rd.integer("spp_led", 64, min=1, max=1 << 16),
        spp_background=rd.integer("spp_background", 16, min=1, max=1 << 16),
        background_scale=rd.integer("background_scale", 8, min=1, max=64),
        max_depth=rd.integer("max_depth", 3, min=1, max=64),
        window_margin_px=rd.integer("window_margin_px", 16, min=2, max=4096),
    )
    rd.finish()
    root.finish()
    return Scene(name, room, tuple(leds), camera, sensor, render, ambient, pose, codebook, path, tuple(assumed))


# -- Mitsuba -------------------------------------------------------------------

def _matrix(R: np.ndarray, t: np.ndarray, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(scale)
    M[:3, 3] = t
    return M


_FLIP_X = np.diag([1.0, -1.0, -1.0])  # turns a +z-facing primitive to face -z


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
        rr = led.radius_m
        d[f"led_{led.id}"] = {
            "type": "disk", "to_world": T(_matrix(_FLIP_X, led.position_m, (rr, rr, 1))),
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
