"""Argument checks of the public entry points whose modules do not check them themselves.

``vlp_sim.render_frame``, ``vlp_sim.FrameRenderer``, ``vlp_sim.locate``,
``vlp_sim.locate_detailed`` and ``vlp_sim.load_codebook`` are the functions of
:mod:`vlp_sim.sim.frame`, :mod:`vlp_sim.vlp.locate` and :mod:`vlp_sim.sim.led`
behind a check of their arguments: a wrong object (``None``, a path where a
Scene is expected, a number where a model is expected) raises ``TypeError`` or
``ValueError`` naming the argument, never an ``AttributeError`` from deep
inside (docs/design.md section 15). The other public functions check their
arguments where they are defined.

This module sits above ``sim`` and ``vlp`` and below the CLI; the checks can
move into those modules, and the names here become plain re-exports.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from .sim import frame as _frame
from .sim import led as _led
from .sim.camera import Camera, Pose
from .sim.scene import Scene, check_camera, check_work_limits

__all__ = ["render_frame", "FrameRenderer", "locate", "locate_detailed", "load_codebook"]


def _type(who: str, name: str, value, types, what: str) -> None:
    if not isinstance(value, types):
        raise TypeError(f"{who}: {name} must be {what}, got {type(value).__name__}")


def _seed(who: str, seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TypeError(f"{who}: seed must be an integer >= 0, got {seed!r}")


def _phases(who: str, phases) -> None:
    if phases is None:
        return
    if not isinstance(phases, dict):
        raise TypeError(f"{who}: phases must be a dict of LED ID -> phase (s), got {type(phases).__name__}")
    for k, v in phases.items():
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise ValueError(f"{who}: phases[{k!r}] must be a finite number of seconds, got {v!r}")


class FrameRenderer(_frame.FrameRenderer):
    __doc__ = _frame.FrameRenderer.__doc__

    def __init__(self, scene: Scene, variant: str | None = None):
        _type("FrameRenderer", "scene", scene, Scene, "a Scene (from vlp_sim.load_scene)")
        if variant is not None:
            _type("FrameRenderer", "variant", variant, str, "a Mitsuba variant name")
        super().__init__(scene, variant)

    @functools.wraps(_frame.FrameRenderer.bases)
    def bases(self, pose, seed=0, pose_index=0, camera=None, leds=None, scene_check=True):
        _type("FrameRenderer.bases", "pose", pose, Pose, "a Pose")
        _seed("FrameRenderer.bases", seed)
        _seed("FrameRenderer.bases (pose_index)", pose_index)
        if camera is not None:
            check_camera(camera, "FrameRenderer.bases")
            check_work_limits(camera, self.scene.render, "FrameRenderer.bases")
        if leds is not None:
            _type("FrameRenderer.bases", "leds", leds, tuple, "a tuple of Led")
        return super().bases(pose, seed, pose_index, camera, leds, scene_check)

    @functools.wraps(_frame.FrameRenderer.frame)
    def frame(self, bases, seed=0, frame_index=0, phases=None, exposure_s=None, extra_labels=None, map_leds=None):
        from .sim.render import BasisSet

        _type("FrameRenderer.frame", "bases", bases, BasisSet, "a BasisSet (from FrameRenderer.bases)")
        _seed("FrameRenderer.frame", seed)
        _seed("FrameRenderer.frame (frame_index)", frame_index)
        _phases("FrameRenderer.frame", phases)
        if exposure_s is not None and not (isinstance(exposure_s, (int, float)) and not isinstance(exposure_s, bool)
                                           and math.isfinite(exposure_s) and 0 < exposure_s <= 1):
            raise ValueError(f"FrameRenderer.frame: exposure_s must be in (0, 1] s, got {exposure_s!r}")
        if extra_labels is not None:
            _type("FrameRenderer.frame", "extra_labels", extra_labels, dict, "a dict")
        return super().frame(bases, seed, frame_index, phases, exposure_s, extra_labels, map_leds)


@functools.wraps(_frame.render_frame)
def render_frame(scene, pose, seed=0, phases=None, renderer=None):
    _type("render_frame", "scene", scene, Scene, "a Scene (from vlp_sim.load_scene)")
    _type("render_frame", "pose", pose, Pose, "a Pose")
    _seed("render_frame", seed)
    _phases("render_frame", phases)
    if renderer is not None:
        _type("render_frame", "renderer", renderer, _frame.FrameRenderer, "a FrameRenderer")
        if renderer.scene is not scene:
            raise ValueError("render_frame: renderer was made for another scene")
    return _frame.render_frame(scene, pose, seed, phases, renderer or FrameRenderer(scene))


def _locate_args(who, image, scene, model, method, gravity, camera=None, min_confidence=0.3):
    from .vlp.classifier import LedIdClassifier
    from .vlp.solver import METHODS

    if not isinstance(image, np.ndarray):
        raise TypeError(f"{who}: image must be a numpy array (e.g. from vlp_sim.read_image), "
                        f"got {type(image).__name__}")
    _type(who, "scene", scene, Scene, "a Scene (from vlp_sim.load_scene)")
    if model is not None:
        _type(who, "model", model, (str, Path, LedIdClassifier), "a model path or a LedIdClassifier")
    if method not in METHODS:
        raise ValueError(f"{who}: method must be one of {', '.join(METHODS)}, got {method!r}")
    if gravity is not None:
        try:
            r, p = gravity
            ok = all(isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
                     and math.isfinite(x) for x in (r, p))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"{who}: gravity must be (roll_deg, pitch_deg), two finite numbers, got {gravity!r}")
    if camera is not None:
        check_camera(camera, who)
    if isinstance(min_confidence, bool) or not isinstance(min_confidence, (int, float)) \
            or not 0.0 <= min_confidence <= 1.0:
        raise ValueError(f"{who}: min_confidence must be a number in [0, 1], got {min_confidence!r}")


def _wraps_locate(name):
    from .vlp import locate as _locate_mod
    return functools.wraps(getattr(_locate_mod, name))


@_wraps_locate("locate")
def locate(image, scene, model=None, method="auto", gravity=None, near_xy=None):
    from .vlp.locate import locate as _impl

    _locate_args("locate", image, scene, model, method, gravity)
    return _impl(image, scene, model, method, gravity, _near("locate", near_xy))


@_wraps_locate("locate_detailed")
def locate_detailed(image, scene, model=None, method="auto", gravity=None, camera: Camera | None = None,
                    min_confidence: float = 0.3, near_xy=None):
    from .vlp.locate import locate_detailed as _impl

    _locate_args("locate_detailed", image, scene, model, method, gravity, camera, min_confidence)
    return _impl(image, scene, model, method, gravity, camera, min_confidence,
                 near_xy=_near("locate_detailed", near_xy))


def _near(fn: str, near_xy):
    """``near_xy`` as two finite floats (m), or None."""
    if near_xy is None:
        return None
    try:
        x, y = (float(c) for c in near_xy)
    except (TypeError, ValueError):
        raise TypeError(f"{fn}: near_xy must be (x, y) in metres, got {near_xy!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{fn}: near_xy must be finite, got {near_xy!r}")
    return (x, y)


@functools.wraps(_led.load_codebook)
def load_codebook(path):
    _type("load_codebook", "path", path, (str, Path), "a str or Path of an LED profile file")
    return _led.load_codebook(path)
