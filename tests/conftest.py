"""Shared fixtures: the paper's rig, small cameras for fast renders, a cached renderer."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.sim.led import LedProfile

ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENE = ROOT / "scenes" / "paper_rig.toml"


@pytest.fixture(scope="session")
def paper_scene() -> v.Scene:
    return v.load_scene(PAPER_SCENE)


@pytest.fixture(scope="session")
def paper_renderer(paper_scene) -> v.FrameRenderer:
    return v.FrameRenderer(paper_scene)


def small_camera(scene: v.Scene, width: int = 160, height: int = 120, fx: float = 300.0) -> v.Camera:
    """A small sensor (fast to render) with the same timing as the scene's camera."""
    return scene.camera.replace(width=width, height=height, fx=fx, fy=fx,
                                cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)


def with_profiles(scene: v.Scene, profiles: dict) -> v.Scene:
    """The scene with LED-ID -> (frequency_hz, duty) drives swapped in."""
    leds = tuple(dataclasses.replace(led, profile=LedProfile(led.id, *profiles[led.id])) if led.id in profiles
                 else led for led in scene.leds)
    return scene.replace(leds=leds)


@pytest.fixture
def scene_copy(tmp_path):
    """A writable copy of the paper's scene and its LED profiles; returns the scene path."""
    (tmp_path / "scenes").mkdir()
    shutil.copytree(ROOT / "led_profiles", tmp_path / "led_profiles")
    dst = tmp_path / "scenes" / "paper_rig.toml"
    # Point the copy at the copied codebook (a path), not the shipped one (a name).
    text = PAPER_SCENE.read_text()
    assert 'codebook = "paper_rig"' in text
    dst.write_text(text.replace('codebook = "paper_rig"', 'codebook = "../led_profiles/paper_rig.toml"'))
    return dst


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20190325)
