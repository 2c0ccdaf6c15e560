"""Plans of labelled frames and the worker side of a dataset run.

:func:`pose_spec` turns a :class:`~vlp_sim.data.config.DatasetConfig` and a pose
index into everything that pose renders with (true pose, luminaires as
rendered, the map as surveyed, the camera as built): a function of the config
and its root seed only. :func:`run_dataset_shard` renders one shard's frames
(a pose's Mitsuba bases serve all of its frames) and returns their bytes and
table rows; it writes nothing, so it can run in any process.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .. import backend
from ..io import exr_bytes, json_bytes, png_bytes
from ..seeds import plan_rng
from ..sim.camera import Camera, Pose
from ..sim.frame import FrameRenderer
from .config import PERTURB_TRUNCATION, DatasetConfig
from .randomize import apply_randomization, draw_randomization

__all__ = ["PoseSpec", "pose_spec", "frame_exposure", "render_shard_frames", "run_dataset_shard", "table_rows",
           "FRAME_COLUMNS", "LED_COLUMNS"]

@dataclass(frozen=True)
class PoseSpec:
    """Everything one pose renders with (true values) and the map the user has."""

    index: int
    pose: Pose
    leds: tuple          # as rendered: IDs, drives, true positions
    map_leds: tuple      # as surveyed (nominal positions), same slots
    camera: Camera       # as built (true intrinsics)
    grid_point: tuple | None = None


def pose_spec(cfg: DatasetConfig, pose_index: int) -> PoseSpec:
    """The ``pose_index``-th pose of the plan: a function of the config and seed only."""
    rng = plan_rng(cfg.seed, 1, pose_index)
    ps = cfg.poses
    if ps.mode == "grid":
        nx, ny = len(ps.x_m), len(ps.y_m)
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
    # Truncated at PERTURB_TRUNCATION sigma: check_dataset_physics guarantees the rig
    # stays physical up to there (a draw beyond it has probability 6e-7).
    k = PERTURB_TRUNCATION
    d_led = np.clip(rng.standard_normal((len(leds), 3)), -k, k) * pt.led_position_m
    d_tilt = np.clip(rng.standard_normal(2), -k, k) * pt.tilt_deg
    d_f = float(np.clip(rng.standard_normal(), -k, k)) * pt.focal_rel
    d_pp = np.clip(rng.standard_normal(2), -k, k) * pt.principal_point_px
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
    return float(lo if lo == hi else plan_rng(cfg.seed, 2, frame_index).uniform(lo, hi))


_WORKER_CACHE: dict = {}


def _frame_renderer(cfg: DatasetConfig):
    key = cfg.digest()
    fr = _WORKER_CACHE.get(key)
    if fr is None:
        _WORKER_CACHE.clear()
        fr = FrameRenderer(cfg.scene)
        _WORKER_CACHE[key] = fr
    return fr


def render_shard_frames(cfg: DatasetConfig, shard: int):
    """Yield ``(frame_index, Frame)`` for every frame of one shard (reusing pose bases).

    With ``[randomize]`` each pose renders a scene of its own (luminaire, lens and
    sensor as drawn, :mod:`vlp_sim.data.randomize`), through a renderer built for it.
    """
    fr = None if cfg.randomize.any else _frame_renderer(cfg)
    bases = None
    current = None
    drawn = None
    for i in cfg.shard_frames(shard):
        p = i // cfg.frames_per_pose
        if p != current:
            spec = pose_spec(cfg, p)
            leds, camera = spec.leds, spec.camera
            if cfg.randomize.any:
                draw = draw_randomization(cfg.randomize, cfg.seed, p)
                scene_p, leds, camera = apply_randomization(draw, cfg.scene, leds, camera)
                fr = FrameRenderer(scene_p)
                drawn = draw.to_dict()
            bases = fr.bases(spec.pose, cfg.seed, p, camera=camera, leds=leds, scene_check=False)
            current = p
        extra = {"dataset": {"name": cfg.name, "frame": i, "pose_index": p, "shard": shard,
                             "grid_point": spec.grid_point}}
        if drawn is not None:
            extra["randomize"] = drawn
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
            files[f"{stem}.exr"] = exr_bytes(frame.linear)
        fr_row, l_rows = table_rows(frame.labels, f"{stem}.png")
        frame_rows.append(fr_row)
        led_rows.extend(l_rows)
    return {"shard": shard, "files": files, "frame_rows": frame_rows, "led_rows": led_rows,
            "variant": backend.active_variant()}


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
