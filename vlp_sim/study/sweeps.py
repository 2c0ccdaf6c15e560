"""One-axis-at-a-time sweeps: camera height, yaw and tilt, each varied with the others held.

An experiment's ``[sweep]`` table (keys in ``docs/config_reference.md``) turns
its scenarios' pose plans into explicit pose lists: for each height, yaw step
and tilt, ``per_value`` poses at random x, y (and random yaw or tilt direction
where that axis is not the one swept).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..config import Section
from ..data.config import DatasetConfig

__all__ = ["load_sweep", "sweep_poses", "sweep_dataset"]

def load_sweep(sec: Section, dataset: DatasetConfig) -> dict:
    """Read an experiment's ``[sweep]`` table; ``dataset`` (the experiment's own plan) gives the room and LEDs."""
    sw = {
        "heights_m": sec.vector("heights_m", None, [0.0, 0.3, 0.6, 0.9, 1.2], min=0.0),
        "yaw_step_deg": sec.number("yaw_step_deg", 15.0, min=0.1, max=360.0),
        "tilts_deg": sec.vector("tilts_deg", None, [0.0, 1.0, 2.0, 3.0], min=0.0, max=30.0),
        "per_value": sec.integer("per_value", 8, min=1, max=10000),
        "base_height_m": sec.number("base_height_m", 0.15, min=0.0),
        "xy_m": sec.number("xy_m", 0.2, min=0.0, max=min(dataset.scene.room.half_x, dataset.scene.room.half_y)),
    }
    lowest = min(led.position_m[2] for led in dataset.scene.leds)
    if max(sw["heights_m"] + [sw["base_height_m"]]) >= lowest:
        raise sec.error("heights_m", f"heights must stay below the lowest LED ({lowest:g} m)")
    sec.finish()
    return sw


def sweep_poses(sw: dict, seed: int) -> list:
    """Poses of a one-axis-at-a-time sweep: (axis, value, (x, y, z, yaw, roll, pitch))."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EE9]))
    out = []

    def xy():
        return rng.uniform(-sw["xy_m"], sw["xy_m"], 2)

    for h in sw["heights_m"]:
        for _ in range(sw["per_value"]):
            x, y = xy()
            out.append(("height_m", h, (x, y, h, rng.uniform(0, 360), 0.0, 0.0)))
    yaws = np.arange(0.0, 360.0, sw["yaw_step_deg"])
    for yaw in yaws:
        for _ in range(max(1, sw["per_value"] // 2)):
            x, y = xy()
            out.append(("yaw_deg", float(yaw), (x, y, sw["base_height_m"], float(yaw), 0.0, 0.0)))
    for t in sw["tilts_deg"]:
        for _ in range(sw["per_value"]):
            x, y = xy()
            a = rng.uniform(0, 2 * math.pi)
            out.append(("tilt_deg", t, (x, y, sw["base_height_m"], rng.uniform(0, 360), t * math.cos(a),
                                        t * math.sin(a))))
    return out


def sweep_dataset(ds: DatasetConfig, sw: dict) -> DatasetConfig:
    poses = sweep_poses(sw, ds.seed)
    listed = tuple(tuple(float(v) for v in p) for _, _, p in poses)
    ps = dataclasses.replace(ds.poses, mode="list", poses=listed)
    return dataclasses.replace(ds, poses=ps, frames=len(listed) * ds.frames_per_pose)
