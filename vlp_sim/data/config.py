"""Dataset (and experiment) configs: which poses, LED-IDs, exposures, noise and as-built errors to draw.

A config (``experiments/*.toml``; every key in ``docs/config_reference.md``)
names a scene and overrides parts of it through the scene's own section
parsers, so an override meets the same bounds as a scene file. The result,
:class:`DatasetConfig`, is everything a plan of frames depends on, with a
digest of it that keys resumable output folders.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

from ..config import Section, load_toml
from ..errors import ConfigError, VlpSimError
from ..io import json_bytes, to_jsonable
from ..sim.led import Codebook, check_resolvable, load_codebook
from ..sim.scene import Scene, check_scene, check_scene_parts, load_scene, parse_camera, parse_render
from ..sim.sensor import load_sensor
from .randomize import Randomization, RandomDraw, apply_randomization, parse_randomization

__all__ = ["PoseSampling", "Perturbation", "DatasetConfig", "load_dataset_config", "parse_perturbation",
           "check_randomization",
           "parse_card", "check_dataset_physics", "PERTURB_TRUNCATION", "MAX_FRAMES", "MAX_SHARDS"]

#: As-built errors are Gaussians truncated at this many sigma (docs/design.md
#: section 15): the checks that a perturbed rig stays physical hold for every draw.
PERTURB_TRUNCATION = 5.0
#: Most frames in one dataset or experiment scenario.
MAX_FRAMES = 10_000_000
#: Most shards in one run (frames / shard_size): each is a task and a manifest.
MAX_SHARDS = 1_000_000

@dataclass(frozen=True)
class PoseSampling:
    """How camera poses are drawn (metres, degrees as in the file)."""

    mode: str
    x_m: tuple
    y_m: tuple
    z_m: tuple
    yaw_deg: tuple
    roll_deg: tuple
    pitch_deg: tuple
    repeats: int
    poses: tuple = ()    # mode "list": explicit (x_m, y_m, z_m, yaw_deg, roll_deg, pitch_deg) per pose


@dataclass(frozen=True)
class Perturbation:
    """As-built errors drawn per pose (1-sigma Gaussian spreads)."""

    led_position_m: float = 0.0
    tilt_deg: float = 0.0
    focal_rel: float = 0.0
    principal_point_px: float = 0.0

    @property
    def any(self) -> bool:
        return any(dataclasses.astuple(self))


@dataclass(frozen=True)
class DatasetConfig:
    """A resolved dataset config (see ``experiments/smoke_dataset.toml``)."""

    name: str
    path: Path
    scene: Scene
    seed: int
    frames: int
    frames_per_pose: int
    shard_size: int
    write_exr: bool
    poses: PoseSampling
    exposure_s: tuple
    codebook: Codebook | None
    assign: str
    perturb: Perturbation
    scheduler: str | None
    workers: int
    raw: dict
    card: dict = dataclasses.field(default_factory=dict)  # [card]: licence, creator, date, split (not in digest)
    randomize: Randomization = dataclasses.field(default_factory=Randomization)  # [randomize]: realism ranges

    @property
    def n_poses(self) -> int:
        return math.ceil(self.frames / self.frames_per_pose)

    @property
    def n_shards(self) -> int:
        return math.ceil(self.frames / self.shard_size)

    def shard_frames(self, shard: int) -> range:
        return range(shard * self.shard_size, min((shard + 1) * self.shard_size, self.frames))

    def digest(self) -> str:
        """Hash of everything that decides the frames' bytes."""
        return hashlib.sha256(json_bytes(self.resolved())).hexdigest()

    def resolved(self) -> dict:
        sc = self.scene
        return to_jsonable({
            "name": self.name, "seed": self.seed, "frames": self.frames, "frames_per_pose": self.frames_per_pose,
            "shard_size": self.shard_size, "write_exr": self.write_exr,
            "pose": dataclasses.asdict(self.poses), "exposure_s": list(self.exposure_s),
            "codebook": None if self.codebook is None else {
                "name": self.codebook.name, "profiles": [self.codebook[i].to_dict() for i in self.codebook.ids]},
            "assign": self.assign, "perturb": dataclasses.asdict(self.perturb),
            **({"randomize": self.randomize.to_dict()} if self.randomize.any else {}),
            "scene": {
                "name": sc.name, "room": dataclasses.asdict(sc.room), "ambient_radiance": sc.ambient_radiance,
                "leds": [{"id": led.id, "position_m": led.position_m, "diameter_m": led.diameter_m,
                          "radiance": led.radiance, "profile": led.profile.to_dict()} for led in sc.leds],
                "camera": {"width": sc.camera.width, "height": sc.camera.height, "fx": sc.camera.fx,
                           "fy": sc.camera.fy, "cx": sc.camera.cx, "cy": sc.camera.cy, "dist": sc.camera.dist,
                           "exposure_s": sc.camera.exposure_s, "row_time_s": sc.camera.row_time_s,
                           "frame_start_s": sc.camera.frame_start_s, "rolling_axis": sc.camera.rolling_axis},
                "sensor": sc.sensor.to_dict(), "render": dataclasses.asdict(sc.render),
            },
        })

def parse_perturbation(sec: Section, base: Perturbation | None = None) -> Perturbation:
    """Read a ``[perturb]`` table (1-sigma spreads; every key optional, defaults from ``base``).

    Keys: ``led_position_m`` (m per axis, <= 0.5), ``tilt_deg`` (deg about each
    axis, <= 8), ``focal_rel`` (relative, <= 0.1), ``principal_point_px`` (px, <= 1000).
    Each draw is truncated at :data:`PERTURB_TRUNCATION` sigma;
    :func:`check_dataset_physics` checks that the rig stays physical at that extreme.
    """
    b = base or Perturbation()
    # Draws are truncated at PERTURB_TRUNCATION (5) sigma: a 0.1 focal spread moves
    # the focal length by at most 50 %, an 8 deg tilt spread by at most 40 deg.
    p = Perturbation(
        led_position_m=sec.number("led_position_m", b.led_position_m, min=0.0, max=0.5),
        tilt_deg=sec.number("tilt_deg", b.tilt_deg, min=0.0, max=8.0),
        focal_rel=sec.number("focal_rel", b.focal_rel, min=0.0, max=0.1),
        principal_point_px=sec.number("principal_point_px", b.principal_point_px, min=0.0, max=1000.0),
    )
    sec.finish()
    return p


def parse_card(sec: Section) -> dict:
    """Read a ``[card]`` table: what the dataset card says of the data (not what is rendered).

    Keys: ``licence`` (SPDX identifier, default ``CC-BY-4.0``), ``creator`` (who made
    the dataset; default unset), ``date`` (``YYYY-MM-DD``; default unset: the card
    then takes ``SOURCE_DATE_EPOCH`` or stays undated, so the same seed gives the same
    bytes), ``split`` (what the dataset is for, e.g. ``train``; default ``all``).
    """
    import datetime
    import re

    licence = sec.string("licence", "CC-BY-4.0", doc="licence of the data (SPDX identifier)")
    if not re.fullmatch(r"[A-Za-z0-9.+-]+", licence):
        raise sec.error("licence", f"expected an SPDX licence identifier (e.g. CC-BY-4.0, MIT), got {licence!r}")
    creator = sec.string("creator", None, doc="who made the dataset (person or organisation)")
    date = sec.string("date", None, doc="creation date YYYY-MM-DD (else SOURCE_DATE_EPOCH, else undated)")
    if date is not None:
        try:
            datetime.date.fromisoformat(date)
        except ValueError:
            raise sec.error("date", f"expected a date YYYY-MM-DD, got {date!r}") from None
    split = sec.string("split", "all", doc="what the dataset is for (train, test, all, ...)")
    if not split.replace("_", "").replace("-", "").isalnum():
        raise sec.error("split", f"expected letters, digits, - and _, got {split!r}")
    sec.finish()
    return {"licence": licence, "creator": creator, "date": date, "split": split}


def check_dataset_physics(cfg: DatasetConfig, err=None) -> None:
    """The scene checks of :func:`vlp_sim.sim.scene.check_scene` on a config's scene as overridden.

    Also at the extremes of what the plan draws: LEDs moved by the truncated
    perturbation (:data:`PERTURB_TRUNCATION` sigma) stay inside the room and above
    the highest camera position; the tilted camera stays within 89 deg of level;
    the perturbed principal point stays on the sensor; every exposure of
    ``[frame] exposure_s`` shows every LED (any drive of the codebook) without
    overflowing the sensor model; frame and shard counts stay within
    :data:`MAX_FRAMES` and :data:`MAX_SHARDS`.

    Parameters
    ----------
    cfg : DatasetConfig
        The resolved config (a scenario of an experiment included).
    err : callable, optional
        ``err(key, message)`` -> exception; default a :class:`ConfigError` of ``cfg.path``.
    """
    err = err or (lambda key, m: ConfigError(cfg.path, key, m))
    k = PERTURB_TRUNCATION
    pt, ps, sc = cfg.perturb, cfg.poses, cfg.scene
    if cfg.frames > MAX_FRAMES:
        raise err("frames", f"{cfg.frames} frames, more than the {MAX_FRAMES} of one run; split the set into "
                  "several configs (different seeds)")
    if cfg.n_shards > MAX_SHARDS:
        raise err("shard_size", f"{cfg.frames} frames in shards of {cfg.shard_size} make {cfg.n_shards} shards, more "
                  f"than the {MAX_SHARDS} of one run; raise shard_size")
    if ps.mode == "list":
        z_top = max(p[2] for p in ps.poses)
        tilt = max(max(abs(p[4]), abs(p[5])) for p in ps.poses)
    else:
        z_top = max(ps.z_m)
        tilt = max(abs(v) for v in (*ps.roll_deg, *ps.pitch_deg))
    if tilt + k * pt.tilt_deg >= 89.0:
        raise err("perturb.tilt_deg", f"poses tilted up to {tilt:g} deg plus {k:g} sigma of {pt.tilt_deg:g} deg "
                  "reach 89 deg from level: the camera would not look up")
    cam = sc.camera
    m = k * pt.principal_point_px
    if pt.principal_point_px and not (-0.5 <= cam.cx - m and cam.cx + m <= cam.width - 0.5
                                      and -0.5 <= cam.cy - m and cam.cy + m <= cam.height - 0.5):
        raise err("perturb.principal_point_px", f"{k:g} sigma of {pt.principal_point_px:g} px moves the principal "
                  f"point ({cam.cx:g}, {cam.cy:g}) px off the {cam.width} x {cam.height} sensor")
    profiles = [cfg.codebook[i] for i in cfg.codebook.ids] if cfg.assign == "random" else None
    led_key = "perturb.led_position_m" if pt.led_position_m else "scene"
    check_scene(sc, lambda key, msg: err(led_key if key == "leds" else key, msg),
                exposures=cfg.exposure_s, profiles=profiles, led_spread_m=k * pt.led_position_m,
                camera_top_m=z_top)


def check_randomization(rnd: Randomization, scene: Scene, err) -> None:
    """Refuse ``[randomize]`` ranges whose extremes give a camera, luminaire or sensor the scene checks refuse.

    Every corner of the box is not needed: each parameter is checked at its low and
    at its high end with the others at their low ends, which is where the bounds of
    the scene's own keys (:func:`vlp_sim.sim.scene.check_scene_parts`) bite.
    ``jpeg_quality`` needs an 8-bit or processed-colour output (a JPEG holds 8 bits).
    """
    if not rnd.any:
        return
    s = scene.sensor
    if "jpeg_quality" in rnd.ranges and s.output != "rgb" and s.adc_bits > 8:
        raise err("jpeg_quality", f"JPEG holds 8 bits: the scene's {s.output} output of a {s.adc_bits}-bit ADC "
                  "would lose its low bits (set [sensor] adc_bits = 8 or output = 'rgb')")
    low = {k: lo for k, (lo, hi) in rnd.ranges.items()}
    for key, (lo, hi) in rnd.ranges.items():
        for v in (lo, hi):
            vals = dict(low, **{key: v})
            vals = {k: (int(x) if k == "jpeg_quality" else x) for k, x in vals.items()}
            if "color_jitter" in vals:
                vals["color_gains"] = (1.0 - vals["color_jitter"],) * 3
            if "white_balance_jitter" in vals:
                vals["white_balance_gains"] = (1.0 - vals["white_balance_jitter"],) * 3
            try:
                sc, leds, cam = apply_randomization(RandomDraw(vals), scene, scene.leds, scene.camera)
                check_scene_parts(cam, leds, sc.sensor, sc.render, sc.ambient_radiance,
                                  lambda part, m: err(key, f"at {v:g}: {m}"))
            except (TypeError, ValueError) as exc:
                raise err(key, f"at {v:g}: {exc}") from None


def load_dataset_config(path: str | Path, kind: str = "dataset", other_sections: tuple = ()) -> DatasetConfig:
    """Load and validate a dataset (or experiment) config.

    Parameters
    ----------
    path : str or Path
        The TOML file.
    kind : str
        Expected value of its ``kind`` key ("dataset" or "experiment").
    other_sections : tuple of str
        Top-level keys that the caller validates itself (an experiment's scenarios).
    """
    if not isinstance(path, (str, Path)):
        raise TypeError(f"load_dataset_config: path must be a str or Path, got {type(path).__name__}")
    path = Path(path)
    data = load_toml(path)
    root = Section(data, path)
    root.allow(["schema", "kind", "name", "description", "scene", "seed", "frames", "frames_per_pose", "shard_size",
                "write_exr", "camera", "sensor", "render", "leds", "pose", "frame", "perturb", "randomize", "run", "card",
                *other_sections])
    root.integer("schema", 1, min=1, max=1)
    k = root.string("kind", kind, choices=["dataset", "experiment"])
    if k != kind:
        raise root.error("kind", f"this is a {k} config; use `vlp-sim {k}`")
    name = root.string("name", path.stem)
    root.string("description", "")
    scene_path = root.resource("scene", "scenes")
    try:
        scene = load_scene(scene_path)
    except ConfigError as exc:
        # Say which config led to the broken scene file, and keep the scene's own file and key.
        raise root.error("scene", str(exc)) from None
    seed = root.integer("seed", 0, min=0, max=2**63 - 1)
    frames = root.integer("frames", min=1, max=MAX_FRAMES) if root.has("frames") else None
    fpp = root.integer("frames_per_pose", 1, min=1, max=10000)
    shard = root.integer("shard_size", max(fpp, 8), min=1, max=100000)
    if shard % fpp:
        raise root.error("shard_size", f"must be a multiple of frames_per_pose ({fpp}) so a pose's bases "
                         "are rendered in one shard")
    write_exr = root.boolean("write_exr", False)

    # Overrides (a smaller sensor for quick sets, other timing, noise, quality) go
    # through the scene's own section parsers: the same keys and bounds.
    cs = root.section("camera", optional=True)
    cam = parse_camera(cs, base=scene.camera)
    cs.finish()
    sensor = load_sensor(root.section("sensor", optional=True), base=scene.sensor)
    render = parse_render(root.section("render", optional=True), base=scene.render)

    ls = root.section("leds", optional=True)
    codebook = None
    if ls.has("codebook"):
        try:
            codebook = load_codebook(ls.resource("codebook", "led_profiles"))
        except ConfigError as exc:
            raise ls.error("codebook", str(exc)) from None
    assign = ls.string("assign", "random" if codebook is not None else "scene", choices=["scene", "random"])
    if assign == "random" and codebook is None:
        raise ls.error("assign", "'random' needs a codebook to draw IDs from")
    if codebook is not None and len(codebook) < len(scene.leds):
        raise ls.error("codebook", f"has {len(codebook)} IDs, fewer than the scene's {len(scene.leds)} LEDs")
    diam = ls.number("diameter_m", None, min=0.0, min_exclusive=True, max=5.0)
    ls.finish()
    leds = scene.leds
    if diam is not None:
        leds = tuple(dataclasses.replace(led, diameter_m=diam) for led in leds)
    for led in leds:
        check_resolvable(led.profile, cam.row_time_s, cam.exposure_s, scene.codebook.path, "profile")
    if codebook is not None:
        for i, pid in enumerate(codebook.ids):
            check_resolvable(codebook[pid], cam.row_time_s, cam.exposure_s, codebook.path, f"profile[{i}].frequency_hz")

    # The checks Scene makes on construction, with this config's keys in the messages.
    check_scene_parts(cam, leds, sensor, render, scene.ambient_radiance,
                      lambda part, m: root.error({"leds": "leds", "ambient": "scene"}.get(part, part), m))
    scene = scene.replace(camera=cam, sensor=sensor, render=render, leds=leds)

    ps = root.section("pose")
    mode = ps.string("mode", "random", choices=["random", "grid", "list"])
    room = scene.room
    lowest = min(led.position_m[2] for led in scene.leds)

    def axis(key, lo, hi):
        if mode == "list":
            return ps.range(key, (lo, hi))
        if mode == "grid" and key in ("x_m", "y_m", "z_m"):
            vals = ps.vector(key, None, min=lo, max=hi)
            if not vals:
                raise ps.error(key, "expected at least one grid value")
            return tuple(vals)
        return ps.range(key, min=lo, max=hi)

    x = axis("x_m", -room.half_x + 1e-9, room.half_x - 1e-9)
    y = axis("y_m", -room.half_y + 1e-9, room.half_y - 1e-9)
    z = axis("z_m", 0.0, lowest - 1e-3)
    yaw = ps.range("yaw_deg", (0.0, 360.0), min=-720.0, max=720.0)
    roll = ps.range("roll_deg", (0.0, 0.0), min=-45.0, max=45.0)
    pitch = ps.range("pitch_deg", (0.0, 0.0), min=-45.0, max=45.0)
    repeats = ps.integer("repeats", 1, min=1, max=100000)
    listed = ()
    if mode == "list":
        raw_list = ps.raw("poses")
        if raw_list is None and "sweep" in other_sections and "sweep" in data:
            raw_list = [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]  # placeholder: the experiment's [sweep] lists the poses
        if not isinstance(raw_list, list) or not raw_list:
            raise ps.error("poses", "mode 'list' needs poses = [[x_m, y_m, z_m, yaw_deg, roll_deg, pitch_deg], ...]")
        items = []
        for i, item in enumerate(raw_list):
            sub = Section({"p": item}, path, f"{ps.key('poses')}[{i}]")
            v6 = sub.vector("p", 6)
            if not (-room.half_x < v6[0] < room.half_x and -room.half_y < v6[1] < room.half_y
                    and 0 <= v6[2] < lowest and abs(v6[4]) <= 45 and abs(v6[5]) <= 45):
                raise ps.error(f"poses[{i}]", f"pose {v6} is outside the room, above the LEDs or tilted > 45 deg")
            items.append(tuple(v6))
        listed = tuple(items)
    ps.finish()
    poses = PoseSampling(mode, x, y, z, yaw, roll, pitch, repeats, listed)
    if mode == "grid":
        n_grid = len(x) * len(y) * len(z) * repeats
        if frames is None:
            frames = n_grid * fpp
        elif frames != n_grid * fpp:
            raise root.error("frames", f"grid mode gives {n_grid} poses x {fpp} frames = {n_grid * fpp}; "
                             f"got {frames} (leave it out)")
    elif mode == "list":
        if frames is not None and frames != len(listed) * fpp:
            raise root.error("frames", f"{len(listed)} listed poses x {fpp} frames = {len(listed) * fpp}; "
                             f"got {frames} (leave it out)")
        frames = len(listed) * fpp
    elif frames is None:
        frames = root.integer("frames", min=1, max=MAX_FRAMES)  # raises, with a did-you-mean
    if frames <= 0:
        raise root.error("frames", "expected at least one frame")

    fs = root.section("frame", optional=True)
    exposure = fs.range("exposure_s", (cam.exposure_s, cam.exposure_s), min=1e-7, max=1.0)
    fs.finish()

    perturb = parse_perturbation(root.section("perturb", optional=True))
    rs = root.section("randomize", optional=True)
    randomize = parse_randomization(rs)
    check_randomization(randomize, scene, lambda key, m: rs.error(key, m))

    card = parse_card(root.section("card", optional=True))

    run = root.section("run", optional=True)
    scheduler = run.string("scheduler", "") or None
    if scheduler is not None:
        from .executor import parse_scheduler_address
        try:
            parse_scheduler_address(scheduler)
        except VlpSimError as exc:
            raise run.error("scheduler", str(exc).removeprefix("--scheduler: ")) from None
    workers = run.integer("workers", 1, min=1, max=256)
    run.finish()

    root.mark_read(*other_sections)
    root.finish()
    cfg = DatasetConfig(name, path, scene, seed, frames, fpp, shard, write_exr, poses, exposure, codebook, assign,
                        perturb, scheduler, workers, data, card, randomize)
    check_dataset_physics(cfg)
    return cfg
