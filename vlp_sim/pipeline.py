"""End to end: image in, camera position and yaw out (detect -> classify -> solve).

``vlp-sim locate IMAGE --scene SCENE [--model MODEL]`` prints one JSON object on
stdout: ``status``, ``position_m``, ``yaw_deg``, ``leds_used``, ``residual_px``
(and ``reason`` when the fix failed).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .cli import command
from .config import VlpSimError
from .detection import LedObservation, detect_leds
from .scene import Scene, load_scene
from .solver import Fix, solve_pose

PROJECT_ROOT = Path(__file__).resolve().parents[1]
MODELS_DIR = PROJECT_ROOT / "models"


@dataclass(frozen=True)
class IdentifiedLed:
    """A detected LED with the ID the classifier gave it."""

    led_id: int
    center_px: tuple
    observation: LedObservation


def default_model_path(scene: Scene) -> Path:
    """The model the project ships for the scene's codebook (``models/<codebook>.json``)."""
    name = scene.codebook.name if scene.codebook is not None else scene.name
    return MODELS_DIR / f"{name}.json"


_MODEL_CACHE: dict = {}


def load_model(model=None, scene: Scene | None = None):
    """A :class:`vlp_sim.classification.LedIdClassifier` from a path, an instance, or the default."""
    from .classification import LedIdClassifier

    if model is not None and not isinstance(model, (str, Path)):
        return model
    path = Path(model) if model is not None else default_model_path(scene)
    if not path.exists():
        hint = "" if model is not None else " (regenerate it with `bash experiments/run_led_id.sh`)"
        raise VlpSimError(f"model file not found: {path}{hint}")
    key = (str(path.resolve()), path.stat().st_mtime_ns)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = LedIdClassifier.load(path)
    return _MODEL_CACHE[key]


def identify(observations: list, model, led_map: dict) -> tuple:
    """Classify detections; keep one per ID (the most confident) and IDs in the map.

    Returns
    -------
    (list of IdentifiedLed, list of str)
        The identified LEDs and notes on what was dropped.
    """
    notes = []
    if not observations:
        return [], notes
    ids = model.predict_observations(observations)
    best: dict = {}
    for obs, led_id in zip(observations, ids):
        led_id = int(led_id)
        if led_id not in led_map:
            notes.append(f"LED classified as ID {led_id}, which the map lacks")
            continue
        if led_id in best:
            notes.append(f"two LEDs classified as ID {led_id}; kept the more confident")
            if obs.confidence <= best[led_id].observation.confidence:
                continue
        best[led_id] = IdentifiedLed(led_id, obs.center_px, obs)
    return [best[k] for k in sorted(best)], notes


@dataclass(frozen=True)
class LocateResult:
    """A fix with what led to it and how long each stage took (s)."""

    fix: Fix
    identified: tuple
    detections: tuple
    t_detect_s: float
    t_classify_s: float
    t_solve_s: float
    notes: tuple = ()

    @property
    def t_total_s(self) -> float:
        return self.t_detect_s + self.t_classify_s + self.t_solve_s


def locate_detailed(image: np.ndarray, scene: Scene, model=None, method: str = "auto",
                    gravity: tuple | None = None, camera=None, min_confidence: float = 0.3) -> LocateResult:
    """:func:`locate` with the detections, IDs and stage timings.

    Parameters
    ----------
    image : ndarray
        Grey or BGR, uint8 or uint16.
    scene : Scene
        Gives the LED map, the camera intrinsics and the rolling axis.
    model : path or LedIdClassifier, optional
        LED-ID classifier (default: the project's model for the scene's codebook).
    method : str
        Solver method (see :func:`vlp_sim.solve_pose`).
    gravity : (roll_deg, pitch_deg), optional
        Camera tilt from an IMU (deg).
    camera : Camera, optional
        Intrinsics to solve with (default the scene's).
    min_confidence : float
        Detections below this confidence (e.g. stripeless reflections) are ignored.
    """
    clf = load_model(model, scene)
    cam = camera or scene.camera
    t0 = time.perf_counter()
    dets = [d for d in detect_leds(image, rolling_axis=cam.rolling_axis) if d.confidence >= min_confidence]
    t1 = time.perf_counter()
    led_map = scene.led_map()
    ident, notes = identify(dets, clf, led_map)
    t2 = time.perf_counter()
    fix = solve_pose([(i.led_id, i.center_px) for i in ident], led_map, cam, method=method, gravity=gravity)
    t3 = time.perf_counter()
    if not fix.ok and not dets:
        fix = replace(fix, reason="no LED detected in the image")
    return LocateResult(fix, tuple(ident), tuple(dets), t1 - t0, t2 - t1, t3 - t2, tuple(notes))


def locate(image: np.ndarray, scene: Scene, model=None, method: str = "auto", gravity: tuple | None = None) -> Fix:
    """Camera position and yaw from one image of the scene's LEDs.

    Detects the LEDs (:func:`vlp_sim.detect_leds`), identifies them with the LED-ID
    classifier and solves the pose (:func:`vlp_sim.solve_pose`).

    Parameters
    ----------
    image : ndarray
        Grey or BGR, uint8 or uint16.
    scene : Scene
        The rig: LED map (m), camera intrinsics (px).
    model : path or LedIdClassifier, optional
        Default: ``models/<codebook name>.json``.
    method : str
        ``auto`` (PnP with 3+ LEDs, exact with 2), ``exact``, ``paper`` or ``pnp``.
    gravity : (roll_deg, pitch_deg), optional
        IMU tilt (deg).

    Returns
    -------
    Fix
        ``status`` "ok" with ``position_m`` (m) and ``yaw_deg``, or "failed" with a reason.
    """
    return locate_detailed(image, scene, model, method, gravity).fix


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file for :func:`locate`, with clear errors for bad files.

    Pixels are decoded as stored (``cv2.IMREAD_UNCHANGED``: 16-bit PNG and TIFF keep
    their depth), then turned as the file's EXIF Orientation tag says
    (:mod:`vlp_sim.exif`), so a rotated phone photo comes out as displayed, as
    ``cv2.IMREAD_COLOR`` would give it. The readout direction of the result is then
    the displayed one: detect with ``rolling_axis="auto"`` when unsure.
    """
    import cv2

    from .exif import apply_orientation, orientation

    p = Path(path)
    if not p.exists():
        raise VlpSimError(f"{path}: file not found")
    if not p.is_file():
        raise VlpSimError(f"{path}: not a file")
    data = p.read_bytes()
    if not data:
        raise VlpSimError(f"{path}: empty file")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise VlpSimError(f"{path}: not a readable image (truncated or not PNG/JPEG/TIFF...)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return apply_orientation(img, orientation(data))


def _cmd_locate(args) -> int:
    from .cli import _existing_file, parse_floats

    scene = load_scene(_existing_file(args.scene, "--scene"))
    img = read_image(args.image)
    gravity = tuple(parse_floats(args.gravity, [2], "--gravity ROLL_DEG,PITCH_DEG")) if args.gravity else None
    res = locate_detailed(img, scene, args.model, args.method, gravity)
    fix = res.fix
    out = fix.to_dict()
    out.update({"leds_detected": len(res.detections), "time_s": round(res.t_total_s, 6)})
    if res.notes:
        out["notes"] = list(res.notes)
    print(json.dumps(out, sort_keys=True))
    if not fix.ok:
        print(f"vlp-sim locate: no fix: {fix.reason}", file=sys.stderr)
    return 0 if fix.ok else 1


@command
def _register(sub) -> None:
    p = sub.add_parser("locate", help="camera position and yaw from an image (JSON on stdout)")
    p.add_argument("image", metavar="IMAGE")
    p.add_argument("--scene", required=True, help="scene file with the LED map and camera")
    p.add_argument("--model", help="LED-ID model (default: models/<codebook>.json)")
    p.add_argument("--method", default="auto", choices=["auto", "exact", "paper", "pnp"])
    p.add_argument("--gravity", help="IMU tilt ROLL_DEG,PITCH_DEG (deg)")
    p.set_defaults(func=_cmd_locate)
