"""Helpers shared by the tests (imported as ``from helpers import ...``; fixtures live in conftest.py)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import vlp_sim as v
from vlp_sim.sim.led import LedProfile

ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENE = ROOT / "scenes" / "paper_rig.toml"
SMOKE = ROOT / "experiments" / "smoke_dataset.toml"


def small_camera(scene: v.Scene, width: int = 160, height: int = 120, fx: float = 300.0) -> v.Camera:
    """A small sensor (fast to render) with the same timing as the scene's camera."""
    return scene.camera.replace(width=width, height=height, fx=fx, fy=fx,
                                cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)


def with_profiles(scene: v.Scene, profiles: dict) -> v.Scene:
    """The scene with LED-ID -> (frequency_hz, duty) drives swapped in."""
    leds = tuple(dataclasses.replace(led, profile=LedProfile(led.id, *profiles[led.id])) if led.id in profiles
                 else led for led in scene.leds)
    return scene.replace(leds=leds)


def tree_bytes(d: Path) -> dict:
    """Every file of a dataset except the timing record and the feature cache, as bytes."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name not in ("timing.json", "led_id_features.npz")}
