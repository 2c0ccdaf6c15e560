"""Labelled frames: render, label and write one camera image.

The public entry point is :func:`render_frame` (or :class:`FrameRenderer` to
reuse a pose's bases across many frames); :meth:`Frame.save` writes
``frame.png``, optionally ``frame.exr`` and ``labels.json``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import backend
from ..io import atomic_write_bytes, json_bytes, png_bytes, write_exr
from ..seeds import frame_rng, mitsuba_seed
from .camera import Camera, Pose
from .render import BasisSet, Renderer, composite, led_image_bbox
from .scene import Scene

LABELS_SCHEMA = 1


def camera_labels(camera: Camera) -> dict:
    return {
        "width": camera.width, "height": camera.height, "K": camera.K.tolist(), "dist": camera.dist.tolist(),
        "row_time_s": camera.row_time_s, "exposure_s": camera.exposure_s, "frame_start_s": camera.frame_start_s,
        "rolling_axis": camera.rolling_axis,
    }


def pose_labels(pose: Pose) -> dict:
    return {
        "position_m": pose.position_m.tolist(), "yaw_deg": pose.yaw_deg, "roll_deg": pose.roll_deg,
        "pitch_deg": pose.pitch_deg, "R_world_from_camera": pose.R_world_from_camera.tolist(),
    }


def led_labels(leds, camera: Camera, pose: Pose, phases: dict, map_leds=None) -> list:
    """One label per LED (visible or not).

    Parameters
    ----------
    leds : sequence of Led
        The LEDs as rendered: their true positions give ``pixel`` and ``bbox``.
    camera : Camera
        The camera as rendered (true intrinsics).
    pose : Pose
        True camera pose.
    phases : dict
        LED-ID -> PWM phase (s).
    map_leds : sequence of Led, optional
        The same LEDs as the user's map has them (nominal positions); ``position_m``
        then holds the map's value and ``true_position_m`` the rendered one.
    """
    out = []
    W, H = camera.width, camera.height
    for slot, led in enumerate(leds):
        c = np.asarray(led.position_m, float)
        zc = float(camera.to_camera(c[None], pose)[0, 2])
        bb = led_image_bbox(camera, pose, led)
        if bb is None or zc <= 0:
            pixel = [math.nan, math.nan]
            visible = fully = False
            bbox = None
        else:
            pixel = camera.project(c[None], pose)[0].tolist()
            # A pixel covers [i - 0.5, i + 0.5): the image touches the sensor when its
            # box overlaps [-0.5, W - 0.5) x [-0.5, H - 0.5).
            visible = bb[2] >= -0.5 and bb[0] < W - 0.5 and bb[3] >= -0.5 and bb[1] < H - 0.5
            fully = bb[0] >= -0.5 and bb[2] < W - 0.5 and bb[1] >= -0.5 and bb[3] < H - 0.5
            bbox = list(bb)
        p = led.profile
        nominal = np.asarray(map_leds[slot].position_m, float) if map_leds is not None else c
        out.append({
            "id": led.id, "position_m": nominal.tolist(), "true_position_m": c.tolist(), "diameter_m": led.diameter_m,
            "pixel": pixel if bbox is not None else None, "bbox": bbox,
            "visible": bool(visible), "fully_visible": bool(fully), "depth_m": zc,
            "distance_m": float(np.linalg.norm(c - pose.position_m)),
            "frequency_hz": p.frequency_hz, "duty": p.duty, "codeword": p.codeword,
            "phase_s": float(phases.get(led.id, 0.0)),
            "stripe_period_rows": p.stripe_period_lines(camera.row_time_s),
        })
    return out


@dataclass
class Frame:
    """One rendered, labelled camera frame.

    Attributes
    ----------
    codes : (H, W) uint8 or uint16 array
        ADC output (0 .. 2**adc_bits - 1).
    linear : (H, W) float32 array
        Composite radiance before the sensor (scene units).
    labels : dict
        Everything ``labels.json`` holds.
    png : (H, W) array
        What ``frame.png`` stores (16-bit PNGs hold MSB-aligned codes).
    """

    codes: np.ndarray
    linear: np.ndarray
    labels: dict
    png: np.ndarray

    def save(self, out_dir: str | Path, exr: bool = False, stem: str = "frame",
             labels_name: str = "labels.json") -> dict:
        """Write ``<stem>.png`` (+ ``<stem>.exr``) and the labels; return the paths written."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = {"png": out_dir / f"{stem}.png"}
        atomic_write_bytes(paths["png"], png_bytes(self.png))
        if exr:
            paths["exr"] = out_dir / f"{stem}.exr"
            write_exr(paths["exr"], self.linear)
        paths["labels"] = out_dir / labels_name
        atomic_write_bytes(paths["labels"], json_bytes(self.labels))
        return paths


class FrameRenderer:
    """Renders labelled frames of one scene, reusing each pose's bases.

    Parameters
    ----------
    scene : Scene
        The rig.
    variant : str, optional
        Mitsuba variant to prefer.
    """

    def __init__(self, scene: Scene, variant: str | None = None):
        self.scene = scene
        self.renderer = Renderer(scene, variant)

    def bases(self, pose: Pose, seed: int = 0, pose_index: int = 0, camera: Camera | None = None,
              leds: tuple | None = None, scene_check: bool = True) -> BasisSet:
        """Render (and return) the bases of one pose.

        Parameters
        ----------
        pose : Pose
            Camera pose.
        seed, pose_index : int
            The sample seed comes from these only.
        camera : Camera, optional
            The camera as built (e.g. with a focal-length error); default the scene's.
        leds : tuple of Led, optional
            The scene's luminaires slot by slot with other IDs, drives or positions.
        scene_check : bool
            Refuse poses outside the room or above the LEDs.
        """
        if scene_check:
            self.scene.check_pose(pose)
        return self.renderer.render_bases(pose, mitsuba_seed(seed, pose_index), camera=camera, leds=leds)

    def frame(self, bases: BasisSet, seed: int = 0, frame_index: int = 0, phases: dict | None = None,
              exposure_s: float | None = None, extra_labels: dict | None = None,
              map_leds: tuple | None = None) -> Frame:
        """Composite, add sensor noise and label one frame of a pose.

        Parameters
        ----------
        bases : BasisSet
            From :meth:`bases`.
        seed, frame_index : int
            The frame's randomness (PWM phases, noise) comes from these only.
        phases : dict, optional
            LED-ID -> PWM phase (s); drawn uniformly over a period when omitted.
        exposure_s : float, optional
            Override of the exposure (the bases do not depend on it).
        extra_labels : dict, optional
            Merged into the labels (e.g. dataset indices).
        map_leds : tuple of Led, optional
            The LEDs as the user's map has them (nominal positions, slot by slot),
            written to the labels' ``position_m`` when the rendered ones carry survey errors.
        """
        scene = self.scene
        cam = bases.camera if exposure_s is None else bases.camera.replace(exposure_s=float(exposure_s))
        rng = frame_rng(seed, frame_index)
        if phases is None:
            phases = {led.id: float(rng.uniform(0.0, led.profile.period_s)) for led in bases.leds}
        b = bases if cam is bases.camera else BasisSet(bases.pose, cam, bases.ambient, bases.bases,
                                                      bases.windows, bases.seed, bases.leds)
        linear = composite(b, phases)
        codes = scene.sensor.apply(linear, cam.exposure_s, rng, exact_regions=bases.windows)
        labels = {
            "schema": LABELS_SCHEMA,
            "scene": scene.name,
            "camera": camera_labels(cam),
            "pose": pose_labels(bases.pose),
            "leds": led_labels(bases.leds, cam, bases.pose, phases, map_leds),
            "sensor": scene.sensor.to_dict(),
            "seed": int(seed),
            "frame_index": int(frame_index),
            "render": {"variant": self.renderer.variant, "mitsuba_seed": bases.seed,
                       "spp_led": scene.render.spp_led, "spp_background": scene.render.spp_background,
                       "background_scale": scene.render.background_scale, "max_depth": scene.render.max_depth,
                       "windows": [list(w) for w in bases.windows]},
            "versions": backend.versions(),
        }
        if extra_labels:
            labels.update(extra_labels)
        return Frame(codes, linear, labels, scene.sensor.to_png(codes))


def render_frame(scene: Scene, pose: Pose, seed: int = 0, phases: dict | None = None,
                 renderer: FrameRenderer | None = None) -> Frame:
    """Render one labelled frame.

    Parameters
    ----------
    scene : Scene
        From :func:`vlp_sim.load_scene`.
    pose : Pose
        Camera pose.
    seed : int
        Root seed: the same seed gives the same bytes.
    phases : dict, optional
        LED-ID -> PWM phase (s); random (from the seed) when omitted.
    renderer : FrameRenderer, optional
        Reuse an existing renderer (and its compiled kernels).

    Returns
    -------
    Frame
    """
    fr = renderer or FrameRenderer(scene)
    bases = fr.bases(pose, seed)
    return fr.frame(bases, seed, 0, phases)
