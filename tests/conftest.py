"""Shared fixtures: the paper's rig, a cached renderer, the smoke dataset (rendered once per session).

Helpers that are not fixtures live in ``tests/helpers.py``.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import vlp_sim as v
from helpers import PAPER_SCENE, ROOT, SMOKE


@pytest.fixture(scope="session")
def paper_scene() -> v.Scene:
    return v.load_scene(PAPER_SCENE)


@pytest.fixture(scope="session")
def paper_renderer(paper_scene) -> v.FrameRenderer:
    return v.FrameRenderer(paper_scene)


@pytest.fixture(scope="session")
def smoke_dataset(tmp_path_factory) -> Path:
    """``experiments/smoke_dataset.toml`` rendered once (8 frames of 640 x 480); treat it as read-only.

    Tests that write into a dataset (a feature cache, damage) use :func:`smoke_copy`.
    """
    from vlp_sim.data.export import generate_dataset

    out = tmp_path_factory.mktemp("smoke") / "ds"
    generate_dataset(SMOKE, out)
    return out


@pytest.fixture
def smoke_copy(smoke_dataset, tmp_path) -> Path:
    """A writable copy of the smoke dataset."""
    d = tmp_path / "smoke"
    shutil.copytree(smoke_dataset, d)
    return d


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
