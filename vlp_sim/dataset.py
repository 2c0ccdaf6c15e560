"""Synthetic datasets: plans of labelled frames, shards, manifests, resume and validation.

A dataset config (``experiments/*.toml``) says which poses, LED-IDs, exposures,
noise and as-built errors to draw; :func:`plan_frames` turns it into frame
specs that depend only on the config and its root seed. The frames are cut into
shards (keyed by frame index, aligned to poses so that a pose's basis images are
rendered once) that run locally (in-process or a process pool) or on a Dask
cluster. Only the coordinating process writes files, each one atomically; a
shard is complete when its manifest, written last, says so. Re-running the same
command redoes only incomplete shards.

Folder layout (DESIGN.md section 7)::

    DIR/config.json              resolved config + its hash (written first)
    DIR/frames/000123.png        camera output (8 or MSB-aligned 16 bit)
    DIR/frames/000123.json       full labels of the frame
    DIR/frames/000123.exr        linear radiance (when write_exr)
    DIR/shards/00007.json        manifest: frames, files with SHA-256, table rows
    DIR/labels/frames.csv        one row per frame
    DIR/labels/leds.csv          one row per LED seen in a frame
    DIR/labels/coco.json         COCO boxes (category = LED-ID)
    DIR/card.json                the dataset card (no timing: byte-stable)
    DIR/timing.json              wall time, frames per second, workers, backend
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import backend
from .camera import Camera, Pose
from .cli import add_run_options, command
from .config import Section, VlpSimError, load_toml
from .io import atomic_write_bytes, json_bytes, png_bytes, remove_stale_temporaries, to_jsonable
from .led import Codebook, check_resolvable, load_codebook
from .scene import Scene, load_scene

DATASET_SCHEMA = 1


# -- config -----------------------------------------------------------------------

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


PROJECT_ROOT = Path(__file__).resolve().parents[1]


def _resolve_named(sec: Section, key: str, default_dir: str, suffix: str = ".toml") -> Path:
    """A file given by name (``paper_rig`` -> ``<project>/scenes/paper_rig.toml``) or by path.

    A path must stay inside the project or inside the config file's own folder: a
    config that names ``../../etc/passwd`` is refused rather than read.
    """
    text = sec.string(key)
    if not text.strip():
        raise sec.error(key, "expected a name or a path, got an empty string")
    if "/" not in text and "\\" not in text and not text.endswith(suffix):
        p = PROJECT_ROOT / default_dir / (text + suffix)
        if not p.exists():
            known = sorted(q.stem for q in (PROJECT_ROOT / default_dir).glob(f"*{suffix}"))
            import difflib
            close = difflib.get_close_matches(text, known, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(known)})"
            raise sec.error(key, f"no {default_dir}/{text}{suffix}{hint}")
        return p
    p = Path(text)
    if not p.is_absolute():
        p = sec.path.parent / p
    p = p.resolve()
    allowed = (PROJECT_ROOT, sec.path.parent.resolve())
    if not any(p == a or a in p.parents for a in allowed):
        raise sec.error(key, f"{text!r} points outside the project and the config's folder; "
                        f"give a name from {default_dir}/ or a path inside the project")
    if not p.is_file():
        raise sec.error(key, f"file not found: {p}")
    return p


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
    path = Path(path)
    data = load_toml(path)
    root = Section(data, path)
    root.allow(["schema", "kind", "name", "description", "scene", "seed", "frames", "frames_per_pose", "shard_size",
                "write_exr", "camera", "sensor", "render", "leds", "pose", "frame", "perturb", "run",
                *other_sections])
    root.integer("schema", 1, min=1, max=1)
    k = root.string("kind", kind, choices=["dataset", "experiment"])
    if k != kind:
        raise root.error("kind", f"this is a {k} config; use `vlp-sim {k}`")
    name = root.string("name", path.stem)
    root.string("description", "")
    scene = load_scene(_resolve_named(root, "scene", "scenes"))
    seed = root.integer("seed", 0, min=0, max=2**63 - 1)
    frames = root.integer("frames", min=1, max=10**9) if root.has("frames") else None
    fpp = root.integer("frames_per_pose", 1, min=1, max=10000)
    shard = root.integer("shard_size", max(fpp, 8), min=1, max=100000)
    if shard % fpp:
        raise root.error("shard_size", f"must be a multiple of frames_per_pose ({fpp}) so a pose's bases "
                         "are rendered in one shard")
    write_exr = root.boolean("write_exr", False)

    # Camera overrides (a smaller sensor for quick sets, other timing).
    cs = root.section("camera", optional=True)
    cam = scene.camera
    w = cs.integer("width", cam.width, min=8, max=20000)
    h = cs.integer("height", cam.height, min=8, max=20000)
    fx = cs.number("fx_px", cam.fx, min=1.0)
    pp = cs.vector("principal_point_px", 2, None)
    cx, cy = pp if pp is not None else ((w - 1) / 2.0 if w != cam.width else cam.cx,
                                        (h - 1) / 2.0 if h != cam.height else cam.cy)
    cam = cam.replace(width=w, height=h, fx=fx, fy=fx, cx=cx, cy=cy,
                      exposure_s=cs.number("exposure_s", cam.exposure_s, min=0.0, min_exclusive=True, max=1.0),
                      row_time_s=cs.number("row_time_s", cam.row_time_s, min=0.0, min_exclusive=True, max=1.0),
                      rolling_axis=cs.string("rolling_axis", cam.rolling_axis, choices=["rows", "columns"]))
    cs.finish()

    ss = root.section("sensor", optional=True)
    sensor = scene.sensor
    changes = {}
    for f in dataclasses.fields(sensor):
        if not ss.has(f.name):
            continue
        # Field types are strings here (postponed annotations).
        if f.type in ("float", "float | None"):
            changes[f.name] = ss.number(f.name, min=0.0)
        elif f.type == "int":
            changes[f.name] = ss.integer(f.name, min=1, max=16)
        elif f.type == "bool":
            changes[f.name] = ss.boolean(f.name)
        else:
            changes[f.name] = ss.string(f.name, choices=["hybrid", "exact"])
    ss.finish()
    if "adc_bits" in changes and changes["adc_bits"] not in (8, 10, 12, 14, 16):
        raise ss.error("adc_bits", f"expected one of 8, 10, 12, 14, 16, got {changes['adc_bits']}")
    sensor = dataclasses.replace(sensor, **changes)

    rs = root.section("render", optional=True)
    rchanges = {}
    for key in ("spp_led", "spp_background", "background_scale", "max_depth", "window_margin_px"):
        if rs.has(key):
            rchanges[key] = rs.integer(key, min=1, max=1 << 16)
    rs.finish()
    render = dataclasses.replace(scene.render, **rchanges)

    ls = root.section("leds", optional=True)
    codebook = None
    if ls.has("codebook"):
        codebook = load_codebook(_resolve_named(ls, "codebook", "led_profiles"))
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
        raw_list = ps.data.get("poses")
        ps._seen.add("poses")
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
        frames = root.integer("frames", min=1, max=10**9)  # raises, with a did-you-mean
    if frames <= 0:
        raise root.error("frames", "expected at least one frame")

    fs = root.section("frame", optional=True)
    exposure = fs.range("exposure_s", (cam.exposure_s, cam.exposure_s), min=1e-7, max=1.0)
    fs.finish()

    pe = root.section("perturb", optional=True)
    perturb = Perturbation(
        led_position_m=pe.number("led_position_m", 0.0, min=0.0, max=0.5),
        tilt_deg=pe.number("tilt_deg", 0.0, min=0.0, max=30.0),
        focal_rel=pe.number("focal_rel", 0.0, min=0.0, max=0.5),
        principal_point_px=pe.number("principal_point_px", 0.0, min=0.0, max=1000.0),
    )
    pe.finish()

    run = root.section("run", optional=True)
    scheduler = run.string("scheduler", "") or None
    workers = run.integer("workers", 1, min=1, max=256)
    run.finish()

    root._seen.update(other_sections)
    root.finish()
    return DatasetConfig(name, path, scene, seed, frames, fpp, shard, write_exr, poses, exposure, codebook, assign,
                         perturb, scheduler, workers, data)


# -- planning ------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseSpec:
    """Everything one pose renders with (true values) and the map the user has."""

    index: int
    pose: Pose
    leds: tuple          # as rendered: IDs, drives, true positions
    map_leds: tuple      # as surveyed (nominal positions), same slots
    camera: Camera       # as built (true intrinsics)
    grid_point: tuple | None = None


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(seed) >> 32, *keys]))


def pose_spec(cfg: DatasetConfig, pose_index: int) -> PoseSpec:
    """The ``pose_index``-th pose of the plan: a function of the config and seed only."""
    rng = _rng(cfg.seed, 1, pose_index)
    ps = cfg.poses
    if ps.mode == "grid":
        nx, ny, nz = len(ps.x_m), len(ps.y_m), len(ps.z_m)
        g = pose_index // ps.repeats
        iz, rem = divmod(g, nx * ny)
        iy, ix = divmod(rem, nx)
        x, y, z = ps.x_m[ix], ps.y_m[iy], ps.z_m[iz]
        grid = (ix, iy, iz, pose_index % ps.repeats)
    elif ps.mode == "list":
        x, y, z = ps.poses[pose_index][:3]
        grid = None
    else:
        x, y, z = (rng.uniform(*ps.x_m), rng.uniform(*ps.y_m), rng.uniform(*ps.z_m))
        grid = None
    yaw = rng.uniform(*ps.yaw_deg) % 360.0
    roll = rng.uniform(*ps.roll_deg)
    pitch = rng.uniform(*ps.pitch_deg)
    if ps.mode == "list":
        yaw, roll, pitch = ps.poses[pose_index][3:]
    scene = cfg.scene
    leds = scene.leds
    if cfg.assign == "random":
        ids = rng.choice(cfg.codebook.ids, size=len(leds), replace=False)
        leds = tuple(dataclasses.replace(led, id=int(i), profile=cfg.codebook[int(i)]) for led, i in zip(leds, ids))
    map_leds = leds
    pt = cfg.perturb
    cam = scene.camera
    # Always draw the perturbations so that switching one on does not reshuffle the others.
    d_led = rng.standard_normal((len(leds), 3)) * pt.led_position_m
    d_tilt = rng.standard_normal(2) * pt.tilt_deg
    d_f = rng.standard_normal() * pt.focal_rel
    d_pp = rng.standard_normal(2) * pt.principal_point_px
    if pt.led_position_m:
        leds = tuple(dataclasses.replace(led, position_m=np.asarray(led.position_m) + d) for led, d in zip(leds, d_led))
    if pt.tilt_deg:
        roll += d_tilt[0]
        pitch += d_tilt[1]
    if pt.focal_rel or pt.principal_point_px:
        cam = cam.replace(fx=cam.fx * (1 + d_f), fy=cam.fy * (1 + d_f), cx=cam.cx + d_pp[0], cy=cam.cy + d_pp[1])
    pose = Pose.from_degrees(x, y, z, yaw, roll, pitch)
    return PoseSpec(pose_index, pose, leds, map_leds, cam, grid)


def frame_exposure(cfg: DatasetConfig, frame_index: int) -> float:
    lo, hi = cfg.exposure_s
    return float(lo if lo == hi else _rng(cfg.seed, 2, frame_index).uniform(lo, hi))


# -- workers ---------------------------------------------------------------------------

_WORKER_CACHE: dict = {}


def _frame_renderer(cfg: DatasetConfig):
    from .frame import FrameRenderer

    key = cfg.digest()
    fr = _WORKER_CACHE.get(key)
    if fr is None:
        _WORKER_CACHE.clear()
        fr = FrameRenderer(cfg.scene)
        _WORKER_CACHE[key] = fr
    return fr


def render_shard_frames(cfg: DatasetConfig, shard: int):
    """Yield ``(frame_index, Frame)`` for every frame of one shard (reusing pose bases)."""
    fr = _frame_renderer(cfg)
    bases = None
    current = None
    for i in cfg.shard_frames(shard):
        p = i // cfg.frames_per_pose
        if p != current:
            spec = pose_spec(cfg, p)
            bases = fr.bases(spec.pose, cfg.seed, p, camera=spec.camera, leds=spec.leds, scene_check=False)
            current = p
        extra = {"dataset": {"name": cfg.name, "frame": i, "pose_index": p, "shard": shard,
                             "grid_point": spec.grid_point}}
        frame = fr.frame(bases, cfg.seed, i, exposure_s=frame_exposure(cfg, i), extra_labels=extra,
                         map_leds=spec.map_leds)
        yield i, frame


def run_dataset_shard(cfg: DatasetConfig, shard: int) -> dict:
    """Render one shard and return its files (bytes) and table rows; writes nothing."""
    files = {}
    frame_rows, led_rows = [], []
    for i, frame in render_shard_frames(cfg, shard):
        stem = f"frames/{i:06d}"
        files[f"{stem}.png"] = png_bytes(frame.png)
        files[f"{stem}.json"] = json_bytes(frame.labels)
        if cfg.write_exr:
            files[f"{stem}.exr"] = _exr_bytes(frame.linear)
        fr_row, l_rows = table_rows(frame.labels, f"{stem}.png")
        frame_rows.append(fr_row)
        led_rows.extend(l_rows)
    return {"shard": shard, "files": files, "frame_rows": frame_rows, "led_rows": led_rows,
            "variant": backend.active_variant()}


def _exr_bytes(img: np.ndarray) -> bytes:
    import tempfile
    from .io import write_exr

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f.exr"
        write_exr(p, img)
        return p.read_bytes()


FRAME_COLUMNS = ["frame", "pose_index", "shard", "file", "x_m", "y_m", "z_m", "yaw_deg", "roll_deg", "pitch_deg",
                 "exposure_s", "n_visible", "seed"]
LED_COLUMNS = ["frame", "slot", "led_id", "u_px", "v_px", "bbox_u0", "bbox_v0", "bbox_u1", "bbox_v1", "fully_visible",
               "x_m", "y_m", "z_m", "true_x_m", "true_y_m", "true_z_m", "depth_m", "distance_m", "frequency_hz",
               "duty", "phase_s", "stripe_period_rows"]


def table_rows(labels: dict, file: str) -> tuple:
    """The frame's row and its visible LEDs' rows of the label tables."""
    d = labels["dataset"]
    pose = labels["pose"]
    vis = [led for led in labels["leds"] if led["visible"]]
    fr = [d["frame"], d["pose_index"], d["shard"], file, *pose["position_m"], pose["yaw_deg"], pose["roll_deg"],
          pose["pitch_deg"], labels["camera"]["exposure_s"], len(vis), labels["seed"]]
    rows = []
    for slot, led in enumerate(labels["leds"]):
        if not led["visible"]:
            continue
        rows.append([d["frame"], slot, led["id"], *led["pixel"], *led["bbox"], int(led["fully_visible"]),
                     *led["position_m"], *led["true_position_m"], led["depth_m"], led["distance_m"],
                     led["frequency_hz"], led["duty"], led["phase_s"], led["stripe_period_rows"]])
    return fr, rows


# -- execution -------------------------------------------------------------------------

def _set_threads(workers: int) -> None:
    try:
        import drjit as dr
        dr.set_thread_count(max(1, (os.cpu_count() or 1) // max(1, workers)))
    except Exception:  # noqa: BLE001 - thread count is a tuning knob only
        pass


def _pool_init(workers: int) -> None:
    _set_threads(workers)


def run_tasks(fn, cfg, tasks: list, workers: int = 1, scheduler: str | None = None):
    """Run ``fn(cfg, task)`` for each task; yield results as they complete.

    Parameters
    ----------
    fn : callable
        A module-level function (so that worker processes can import it).
    cfg : object
        Picklable config passed to every call.
    tasks : list
        Task keys (shard numbers).
    workers : int
        Local processes (1 = in this process).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://HOST:PORT``).
    """
    if not tasks:
        return
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise VlpSimError("--scheduler needs Dask: pip install 'vlp_sim[dask]'") from None
        _check_reachable(scheduler)
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, TimeoutError) as exc:
            raise VlpSimError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            futures = [client.submit(fn, cfg, t, key=f"vlp-{cfg.digest()[:12]}-{fn.__name__}-{t}", pure=False)
                       for t in tasks]
            for fut in as_completed(futures):
                yield fut.result()
                fut.release()
        finally:
            client.close()
        return
    if workers <= 1:
        for t in tasks:
            yield fn(cfg, t)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # spawn: a forked child would inherit Dr.Jit's LLVM threads in an unknown state.
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_pool_init, initargs=(workers,)) as ex:
        pending = {ex.submit(fn, cfg, t) for t in tasks[: 2 * workers]}
        queue = list(tasks[2 * workers:])
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                if queue:
                    pending.add(ex.submit(fn, cfg, queue.pop(0)))
                yield f.result()


class loopback_cluster:
    """A Dask scheduler and ``n_workers`` single-threaded workers on 127.0.0.1.

    Started with the ``dask scheduler`` / ``dask worker`` command lines (as on a real
    cluster) for tests, benchmarks and trying ``--scheduler`` on one machine::

        with loopback_cluster(2) as address:
            generate_dataset(cfg, out, scheduler=address)
    """

    def __init__(self, n_workers: int = 2, timeout_s: float = 60.0):
        self.n_workers = n_workers
        self.timeout_s = timeout_s
        self.procs: list = []

    def __enter__(self) -> str:
        import shutil
        import socket
        import subprocess

        dask = Path(sys.executable).with_name("dask")
        if not dask.exists():
            found = shutil.which("dask")
            if not found:
                raise VlpSimError("the `dask` command is missing: pip install 'vlp_sim[dask]'")
            dask = Path(found)
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        self.address = f"tcp://127.0.0.1:{port}"
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        try:
            self.procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                                "--no-dashboard"], **quiet))
            deadline = time.time() + self.timeout_s
            while True:
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=1).close()
                    break
                except OSError:
                    if time.time() > deadline:
                        raise VlpSimError("the loopback Dask scheduler did not start") from None
                    time.sleep(0.2)
            for i in range(self.n_workers):
                self.procs.append(subprocess.Popen([str(dask), "worker", self.address, "--nworkers", "1",
                                                    "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"], **quiet))
            from distributed import Client
            with Client(self.address, timeout=self.timeout_s) as c:
                c.wait_for_workers(self.n_workers, timeout=self.timeout_s)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self.address

    def __exit__(self, *exc) -> bool:
        import subprocess

        for p in self.procs[::-1]:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        self.procs = []
        return False


def _check_reachable(address: str) -> None:
    """Fail fast, in one line, when nothing listens at a ``tcp://HOST:PORT`` address."""
    import socket
    from urllib.parse import urlparse

    u = urlparse(address if "://" in address else f"tcp://{address}")
    if u.scheme not in ("tcp", "tls") or not u.hostname or not u.port:
        raise VlpSimError(f"--scheduler: expected tcp://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((u.hostname, u.port), timeout=5).close()
    except OSError as exc:
        raise VlpSimError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def shard_manifest_path(out: Path, shard: int) -> Path:
    return out / "shards" / f"{shard:05d}.json"


def shard_complete(out: Path, shard: int, digest: str) -> bool:
    """True when the shard's manifest exists, matches the config and all its files are intact."""
    mp = shard_manifest_path(out, shard)
    try:
        m = json.loads(mp.read_text())
    except (OSError, ValueError):
        return False
    if m.get("config_digest") != digest or not m.get("complete"):
        return False
    for rel, info in m.get("files", {}).items():
        p = out / rel
        try:
            if p.stat().st_size != info["size"] or _sha(p.read_bytes()) != info["sha256"]:
                return False
        except OSError:
            return False
    return True


def write_shard(out: Path, result: dict, digest: str, extra: dict | None = None) -> None:
    """Write a shard's files, then its manifest (last: the shard's commit point)."""
    files = {}
    for rel, data in sorted(result["files"].items()):
        atomic_write_bytes(out / rel, data)
        files[rel] = {"sha256": _sha(data), "size": len(data)}
    manifest = {"schema": DATASET_SCHEMA, "shard": result["shard"], "config_digest": digest, "complete": True,
                "files": files, **{k: v for k, v in result.items() if k not in ("files", "shard")}}
    if extra:
        manifest.update(extra)
    atomic_write_bytes(shard_manifest_path(out, result["shard"]), json_bytes(manifest))


def prepare_output(out: Path, cfg: DatasetConfig, kind: str) -> str:
    """Create ``out`` (or check that it holds a run of the same config); return the digest."""
    digest = cfg.digest()
    cfg_path = out / "config.json"
    if out.exists() and not out.is_dir():
        raise VlpSimError(f"--out: {out} exists and is not a folder")
    if cfg_path.exists():
        try:
            old = json.loads(cfg_path.read_text()).get("digest")
        except ValueError:
            old = None
        if old != digest:
            raise VlpSimError(f"{out} holds a {kind} made from another config (or a damaged config.json); "
                              "choose a new --out folder or delete it")
    elif out.exists() and any(out.iterdir()):
        raise VlpSimError(f"--out: {out} is not empty and holds no vlp_sim {kind}; choose a new folder")
    if out.exists():
        # A killed run may have left temporaries (never under a final name): drop them.
        remove_stale_temporaries(out)
    atomic_write_bytes(cfg_path, json_bytes({"kind": kind, "digest": digest, "config": cfg.resolved(),
                                             "source": str(cfg.path)}))
    return digest


def execute_shards(cfg: DatasetConfig, out: Path, fn, kind: str, workers: int, scheduler: str | None,
                   progress_unit: str = "frame") -> dict:
    """Run the incomplete shards of ``cfg`` into ``out``; return timing figures."""
    from tqdm import tqdm

    digest = prepare_output(out, cfg, kind)
    todo = [s for s in range(cfg.n_shards) if not shard_complete(out, s, digest)]
    done_frames = cfg.frames - sum(len(cfg.shard_frames(s)) for s in todo)
    t0 = time.perf_counter()
    variants = set()
    bar = tqdm(total=cfg.frames, initial=done_frames, unit=progress_unit, desc=f"{kind} {cfg.name}",
               file=sys.stderr, disable=None, dynamic_ncols=True)
    try:
        for result in run_tasks(fn, cfg, todo, workers, scheduler):
            variants.add(result.pop("variant", None))
            write_shard(out, result, digest)
            bar.update(len(cfg.shard_frames(result["shard"])))
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    rendered = cfg.frames - done_frames
    return {"wall_s": round(wall, 3), "frames_rendered": rendered, "frames_resumed": done_frames,
            "frames_per_s": round(rendered / wall, 3) if wall > 0 and rendered else None,
            "workers": workers, "scheduler": scheduler or "local", "shards_run": len(todo),
            "backend": sorted(v for v in variants if v)}


def load_manifests(out: Path, cfg: DatasetConfig) -> list:
    ms = []
    for s in range(cfg.n_shards):
        ms.append(json.loads(shard_manifest_path(out, s).read_text()))
    return ms


def _csv_bytes(columns: list, rows: list) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(x) if isinstance(x, float) else x for x in r])
    return buf.getvalue().encode()


FIELDS = {
    "frames/NNNNNN.png": "camera output, (H, W) uint8 ADC codes, or uint16 holding MSB-aligned codes when "
                         "sensor.adc_bits > 8 (code = value >> (16 - adc_bits))",
    "frames/NNNNNN.exr": "linear radiance before the sensor, (H, W) float32, channel Y, scene units (LED = 1)",
    "frames/NNNNNN.json": "full labels: camera (K px, dist, row_time_s, exposure_s), pose (position_m, yaw/roll/"
                          "pitch_deg, R_world_from_camera), leds[] (pixel px, bbox px, phase_s, ...)",
    "labels/frames.csv": {c: u for c, u in zip(FRAME_COLUMNS, [
        "int", "int", "int", "path", "m", "m", "m", "deg", "deg", "deg", "s", "count", "int"])},
    "labels/leds.csv": {c: u for c, u in zip(LED_COLUMNS, [
        "int", "int (LED's position in the scene file)", "int", "px", "px", "px", "px", "px", "px", "0/1",
        "m (map)", "m (map)", "m (map)", "m (as rendered)", "m", "m", "m (along optical axis)", "m", "Hz", "1",
        "s", "rows"])},
    "labels/coco.json": "COCO detection format: bbox [x, y, w, h] px (clipped to the image), category_id = LED-ID",
    "pixel convention": "OpenCV: pixel (0, 0) centred at (0.0, 0.0), u right, v down",
}


def finalize_dataset(out: Path, cfg: DatasetConfig, timing: dict) -> dict:
    """Assemble the tables, COCO file and card from the shard manifests."""
    ms = load_manifests(out, cfg)
    frame_rows = [r for m in ms for r in m["frame_rows"]]
    led_rows = [r for m in ms for r in m["led_rows"]]
    tables = {
        "labels/frames.csv": _csv_bytes(FRAME_COLUMNS, frame_rows),
        "labels/leds.csv": _csv_bytes(LED_COLUMNS, led_rows),
    }
    W, H = cfg.scene.camera.width, cfg.scene.camera.height
    ids = cfg.codebook.ids if cfg.codebook is not None else sorted(led.id for led in cfg.scene.leds)
    coco = {"info": {"description": f"vlp_sim dataset {cfg.name}", "version": str(DATASET_SCHEMA)},
            "images": [{"id": r[0], "file_name": r[3], "width": W, "height": H} for r in frame_rows],
            "categories": [{"id": i, "name": f"led_{i}"} for i in ids], "annotations": []}
    for k, r in enumerate(led_rows):
        u0, v0, u1, v1 = r[5:9]
        x0, y0 = max(u0, -0.5), max(v0, -0.5)
        x1, y1 = min(u1, W - 0.5), min(v1, H - 0.5)
        coco["annotations"].append({"id": k + 1, "image_id": r[0], "category_id": r[2],
                                    "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0),
                                    "iscrowd": 0})
    tables["labels/coco.json"] = json_bytes(coco)
    for rel, data in tables.items():
        atomic_write_bytes(out / rel, data)
    card = {
        "schema": DATASET_SCHEMA, "kind": "vlp_sim dataset", "name": cfg.name, "source_config": cfg.path.name,
        "config_digest": cfg.digest(), "config": cfg.resolved(), "root_seed": cfg.seed,
        "versions": backend.versions(),
        "counts": {"frames": cfg.frames, "poses": cfg.n_poses, "shards": cfg.n_shards,
                   "led_observations": len(led_rows),
                   "frames_without_visible_led": sum(1 for r in frame_rows if r[11] == 0)},
        "fields": FIELDS,
        "tables": {rel: {"sha256": _sha(data), "size": len(data)} for rel, data in tables.items()},
        "decode": "cv2.imread(path, cv2.IMREAD_UNCHANGED); labels via json; tables via csv (floats in repr form)",
    }
    atomic_write_bytes(out / "card.json", json_bytes(card))
    atomic_write_bytes(out / "timing.json", json_bytes(timing))
    return card


def generate_dataset(config: str | Path | DatasetConfig, out: str | Path, workers: int | None = None,
                     scheduler: str | None = None) -> dict:
    """Generate (or resume) a dataset; return its card.

    Parameters
    ----------
    config : path or DatasetConfig
        The dataset config.
    out : path
        Output folder (created; a folder holding a run of the same config is resumed).
    workers : int, optional
        Local worker processes (default: the config's ``run.workers``).
    scheduler : str, optional
        Dask scheduler address (default: the config's ``run.scheduler``).
    """
    cfg = config if isinstance(config, DatasetConfig) else load_dataset_config(config)
    out = Path(out)
    timing = execute_shards(cfg, out, run_dataset_shard, "dataset", workers or cfg.workers,
                            scheduler if scheduler is not None else cfg.scheduler)
    return finalize_dataset(out, cfg, timing)


# -- validation --------------------------------------------------------------------------

def validate_dataset(path: str | Path) -> list[str]:
    """Check a dataset folder against its manifests; return the problems found (empty: valid)."""
    out = Path(path)
    problems = []
    if not out.is_dir():
        return [f"{out}: not a folder"]
    try:
        card = json.loads((out / "card.json").read_text())
    except FileNotFoundError:
        return [f"{out}/card.json: missing (the run did not finish: run the same command again to resume)"]
    except ValueError as exc:
        return [f"{out}/card.json: not valid JSON ({exc})"]
    n_shards = card.get("counts", {}).get("shards", 0)
    digest = card.get("config_digest")
    listed = set()
    for s in range(n_shards):
        mp = shard_manifest_path(out, s)
        try:
            m = json.loads(mp.read_text())
        except FileNotFoundError:
            problems.append(f"{mp}: missing manifest")
            continue
        except ValueError:
            problems.append(f"{mp}: damaged manifest")
            continue
        if m.get("config_digest") != digest or not m.get("complete"):
            problems.append(f"{mp}: belongs to another config or is incomplete")
        for rel, info in m.get("files", {}).items():
            listed.add(rel)
            p = out / rel
            if not p.exists():
                problems.append(f"{p}: missing")
                continue
            data = p.read_bytes()
            if len(data) != info["size"] or _sha(data) != info["sha256"]:
                problems.append(f"{p}: altered (SHA-256 differs from {mp.name})")
    for sub in ("frames",):
        d = out / sub
        if d.is_dir():
            for p in sorted(d.iterdir()):
                rel = f"{sub}/{p.name}"
                if rel not in listed:
                    problems.append(f"{p}: extra file not in any manifest")
    extra_manifests = sorted(p for p in (out / "shards").glob("*.json") if int(p.stem) >= n_shards) \
        if (out / "shards").is_dir() else []
    problems += [f"{p}: extra manifest" for p in extra_manifests]
    for rel, info in card.get("tables", {}).items():
        p = out / rel
        if not p.exists():
            problems.append(f"{p}: missing")
        elif _sha(p.read_bytes()) != info["sha256"]:
            problems.append(f"{p}: altered (SHA-256 differs from card.json)")
    return problems


# -- CLI -------------------------------------------------------------------------------------

def _cmd_dataset(args) -> int:
    from .cli import _existing_file

    cfg = load_dataset_config(_existing_file(args.config, "EXPERIMENT.toml"))
    card = generate_dataset(cfg, args.out, args.workers, args.scheduler)
    c = card["counts"]
    print(f"dataset {cfg.name}: {c['frames']} frames, {c['led_observations']} LED observations -> {args.out}",
          file=sys.stderr)
    return 0


def _cmd_validate(args) -> int:
    problems = validate_dataset(args.dataset)
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        print(f"vlp-sim validate: {len(problems)} problem(s) in {args.dataset}", file=sys.stderr)
        return 1
    print(f"{args.dataset}: valid", file=sys.stderr)
    return 0


@command
def _register(sub) -> None:
    p = sub.add_parser("dataset", help="generate (or resume) a labelled dataset")
    add_run_options(p)
    p.set_defaults(func=_cmd_dataset)
    p = sub.add_parser("validate", help="check a dataset against its manifests")
    p.add_argument("dataset", metavar="DATASET")
    p.set_defaults(func=_cmd_validate)


__all__ = ["DatasetConfig", "load_dataset_config", "pose_spec", "generate_dataset", "validate_dataset",
           "run_tasks", "execute_shards", "render_shard_frames"]
