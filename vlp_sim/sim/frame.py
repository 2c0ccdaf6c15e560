"""Labelled frames: render, label and write one camera image.

The public entry point is :func:`render_frame` (or :class:`FrameRenderer` to
reuse a pose's bases across many frames); :meth:`Frame.save` writes
``frame.png`` (or ``frame.jpg``), optionally ``frame.exr`` and ``labels.json``.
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
from .cull import pose_from_matrix
from .isp import file_image, jpeg_round_trip, process
from .composite import BasisSet, composite, slot_phases
from .render import Renderer
from .scene import LABEL_ALL_MAX, Scene
from .sensor import gaussian_noise, raw_codes

LABELS_SCHEMA = 2


def camera_labels(camera: Camera) -> dict:
    return {
        "width": camera.width, "height": camera.height, "K": camera.K.tolist(), "dist": camera.dist.tolist(),
        "row_time_s": camera.row_time_s, "exposure_s": camera.exposure_s, "frame_start_s": camera.frame_start_s,
        "rolling_axis": camera.rolling_axis, "reference_time_s": camera.reference_time_s,
        "optics": camera.optics.to_dict(), "motion": camera.motion.to_dict(),
    }


def pose_labels(pose: Pose) -> dict:
    return {
        "position_m": pose.position_m.tolist(), "yaw_deg": pose.yaw_deg, "roll_deg": pose.roll_deg,
        "pitch_deg": pose.pitch_deg, "R_world_from_camera": pose.R_world_from_camera.tolist(),
    }


def _project_at_own_line(points: np.ndarray, camera: Camera, pose: Pose, iterations: int = 6) -> tuple:
    """Pixels of world points, each seen from the pose at the time its own line is read.

    Under motion line l is read (the centre of its exposure) at
    ``t0 + l T_row + T_exp / 2``; the line a point falls on depends on that pose,
    so the line is found by fixed-point iteration. Returns ``(uv (N, 2), t (N,))``.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    if camera.motion.still:
        return camera.project(pts, pose), np.full(len(pts), camera.reference_time_s)
    t_ref = camera.reference_time_s
    uv = camera.project(pts, pose)
    ax = 1 if camera.rolling_axis == "rows" else 0
    t = np.full(len(pts), t_ref)
    for _ in range(iterations):
        line = np.clip(uv[:, ax], 0, camera.n_lines - 1)
        t = camera.frame_start_s + line * camera.row_time_s + 0.5 * camera.exposure_s
        C, R = camera.motion.poses(pose.position_m, pose.R_world_from_camera, t - t_ref)
        pc = np.einsum("nji,nj->ni", R, pts - C)  # R^T (P - C), point by point
        new = camera.distort_normalized(pc[:, :2] / pc[:, 2:3])
        done = np.max(np.abs(new - uv)) < 1e-6
        uv = new
        if done:
            break
    return uv, t


def led_labels(leds, camera: Camera, pose: Pose, phases, map_leds=None, vis=None, slots=None) -> list:
    """One label per luminaire (all of them in small scenes, those near the view in large ones).

    Parameters
    ----------
    leds : sequence of Led
        The luminaires as rendered: their true positions give ``pixel`` and ``bbox``.
    camera : Camera
        The camera as rendered (true intrinsics).
    pose : Pose
        True camera pose (at the frame's reference time).
    phases : dict or sequence
        LED-ID -> PWM phase (s), or per slot.
    map_leds : sequence of Led, optional
        The same luminaires as the user's map has them (nominal positions);
        ``position_m`` then holds the map's value and ``true_position_m`` the rendered one.
    vis : list of Visibility, optional
        From the renderer: in view, occlusion, reasons.
    slots : sequence of int, optional
        Which slots to label (default all).
    """
    out = []
    W, H = camera.width, camera.height
    ph = slot_phases(leds, phases)
    for slot in (range(len(leds)) if slots is None else slots):
        led = leds[slot]
        c = np.asarray(led.position_m, float)
        zc = float(camera.to_camera(c[None], pose)[0, 2])
        v = vis[slot] if vis is not None else None
        rim = led.outline(72)
        behind = zc <= 0 or np.any(camera.to_camera(rim, pose)[:, 2] <= 1e-6)
        reason = v.reason if v is not None else None
        if behind or (v is not None and v.reason in ("behind the camera", "beyond the lens's field")):
            pixel, bbox, t_line = None, None, None
            visible = fully = False
            reason = reason or "behind the camera"
        else:
            uv, tl = _project_at_own_line(np.concatenate([c[None], rim]), camera, pose)
            pixel = uv[0].tolist()
            t_line = float(tl[0])
            bb = (float(uv[1:, 0].min()), float(uv[1:, 1].min()), float(uv[1:, 0].max()), float(uv[1:, 1].max()))
            # A pixel covers [i - 0.5, i + 0.5): the image touches the sensor when its
            # box overlaps [-0.5, W - 0.5) x [-0.5, H - 0.5).
            on_sensor = bb[2] >= -0.5 and bb[0] < W - 0.5 and bb[3] >= -0.5 and bb[1] < H - 0.5
            inside = bb[0] >= -0.5 and bb[2] < W - 0.5 and bb[1] >= -0.5 and bb[3] < H - 0.5
            occ = v.occluded_fraction if v is not None else 0.0
            hidden = v is not None and v.reason is not None and v.reason.startswith("occluded")
            visible = on_sensor and not hidden
            fully = inside and occ == 0.0 and not hidden
            if not on_sensor and reason is None:
                reason = "outside the frame"
            bbox = list(bb)
        p = led.profile
        nominal = np.asarray(map_leds[slot].position_m, float) if map_leds is not None else c
        entry = {
            "id": led.id, "slot": int(slot), "position_m": nominal.tolist(), "true_position_m": c.tolist(),
            "diameter_m": led.diameter_m, "shape": led.luminaire.shape,
            "pixel": pixel, "bbox": bbox,
            "visible": bool(visible), "fully_visible": bool(fully), "depth_m": zc,
            "in_view": bool(v.in_view) if v is not None else bool(visible),
            "not_visible_reason": None if visible else (reason or "outside the frame"),
            "occluded_fraction": float(v.occluded_fraction) if v is not None else 0.0,
            "distance_m": float(np.linalg.norm(c - pose.position_m)),
            "frequency_hz": p.frequency_hz, "duty": p.duty, "codeword": p.codeword,
            "phase_s": float(ph[slot]),
            "stripe_period_rows": p.stripe_period_lines(camera.row_time_s),
        }
        if not camera.motion.still and t_line is not None:
            C, R = camera.motion.poses(pose.position_m, pose.R_world_from_camera,
                                       np.array([t_line - camera.reference_time_s]))
            entry["line_time_s"] = t_line
            entry["pose_at_line"] = pose_labels(pose_from_matrix(C[0], R[0]))
        out.append(entry)
    return out


def trajectory_labels(camera: Camera, pose: Pose, exposure_s: float) -> dict | None:
    """The camera's trajectory over the frame: velocities, reference time and the poses of the first and last line."""
    m = camera.motion
    if m.still:
        return None
    t_ref = camera.reference_time_s
    n = camera.n_lines
    t = np.array([camera.frame_start_s + 0.5 * exposure_s,
                  camera.frame_start_s + (n - 1) * camera.row_time_s + 0.5 * exposure_s])
    C, R = m.poses(pose.position_m, pose.R_world_from_camera, t - t_ref)
    return {"model": "constant velocity", "reference_time_s": t_ref, "velocity_m_s": list(m.velocity_m_s),
            "angular_velocity_deg_s": [math.degrees(x) for x in m.angular_velocity_rad_s],
            "line_time_s": "frame_start_s + line * row_time_s + exposure_s / 2",
            "first_line": {"time_s": float(t[0]), **pose_labels(pose_from_matrix(C[0], R[0]))},
            "last_line": {"time_s": float(t[1]), **pose_labels(pose_from_matrix(C[1], R[1]))}}


@dataclass
class Frame:
    """One rendered, labelled camera frame.

    Attributes
    ----------
    codes : array
        The image as the file holds it: grey or raw codes (H, W), or BGR (H, W, 3)
        (after JPEG compression when the sensor writes JPEG).
    linear : (H, W) float32 array
        Composite radiance before the sensor, at each pixel's CFA channel (scene units).
    labels : dict
        Everything ``labels.json`` holds.
    png : array
        What a PNG of the frame stores (16-bit PNGs hold MSB-aligned codes).
    encoded : bytes or None
        The JPEG file's bytes (JPEG output only).
    """

    codes: np.ndarray
    linear: np.ndarray
    labels: dict
    png: np.ndarray
    encoded: bytes | None = None

    @property
    def suffix(self) -> str:
        return ".jpg" if self.encoded is not None else ".png"

    def image_bytes(self) -> bytes:
        """The frame's image file (JPEG or PNG)."""
        return self.encoded if self.encoded is not None else png_bytes(self.png)

    def save(self, out_dir: str | Path, exr: bool = False, stem: str = "frame",
             labels_name: str = "labels.json") -> dict:
        """Write ``<stem>.png`` or ``<stem>.jpg`` (+ ``<stem>.exr``) and the labels; return the paths written."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        key = "jpg" if self.encoded is not None else "png"
        paths = {key: out_dir / f"{stem}{self.suffix}"}
        atomic_write_bytes(paths[key], self.image_bytes())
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
        The scene.
    variant : str, optional
        Mitsuba variant to prefer.
    """

    def __init__(self, scene: Scene, variant: str | None = None):
        self.scene = scene
        self.renderer = Renderer(scene, variant)
        self._gain_cache: dict = {}
        self._pool = None

    def _noise_pool(self):
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vlp-sim-noise")
        return self._pool

    def bases(self, pose: Pose, seed: int = 0, pose_index: int = 0, camera: Camera | None = None,
              leds: tuple | None = None, scene_check: bool = True) -> BasisSet:
        """Render (and return) the bases of one pose.

        Parameters
        ----------
        pose : Pose
            Camera pose (at the frame's reference time under motion).
        seed, pose_index : int
            The sample seed comes from these only.
        camera : Camera, optional
            The camera as built (e.g. with a focal-length error); default the scene's.
        leds : tuple of Led, optional
            The scene's luminaires slot by slot with other IDs, drives or positions.
        scene_check : bool
            Refuse poses outside the room, above the LEDs or inside an occluder.
        """
        if scene_check:
            self.scene.check_pose(pose)
        return self.renderer.render_bases(pose, mitsuba_seed(seed, pose_index), camera=camera, leds=leds)

    def _gains(self, lum_color, spectrum) -> np.ndarray | float:
        key = (tuple(lum_color), tuple(spectrum))
        if key not in self._gain_cache:
            s = self.scene.sensor
            self._gain_cache[key] = (s.channel_gains(lum_color, spectrum) if s.colour
                                     else s.grey_gain(lum_color, spectrum))
        return self._gain_cache[key]

    def _ambient_gain(self, bases: BasisSet):
        """Channel gains of the ambient basis: the ceiling's light and the luminaires out of view, by flux."""
        sc = self.scene
        parts, weights = [], []
        if sc.ambient_radiance > 0:
            parts.append(np.atleast_1d(self._gains(sc.ambient.color_rgb, ())))
            weights.append(sc.ambient_radiance * 4 * sc.room.half_x * sc.room.half_y)
        r = self.renderer
        for k, v in enumerate(bases.vis):
            if not v.in_view:
                led = bases.leds[k]
                parts.append(np.atleast_1d(self._gains(led.luminaire.color_rgb, led.luminaire.spectrum)))
                weights.append(r.emitter_radiance[k] * r.face_areas[k] * led.profile.mean_output(led.luminaire.response))
        if not parts or sum(weights) <= 0:
            return 1.0
        g = np.average(np.array(parts), axis=0, weights=np.array(weights))
        return g if sc.sensor.colour else float(g[0])

    def linear_frame(self, bases: BasisSet, phases, exposure_s: float, ambient_phase_s: float = 0.0,
                     step: int = 1) -> np.ndarray:
        """The composite (linear radiance at each pixel's channel) at ``exposure_s`` (every ``step``-th pixel)."""
        sensor = self.scene.sensor
        cam = bases.camera
        if step == 1 and not cam.motion.still and bases.grid is not None:
            # Under motion a line's image depends on its exposure (the instant at its centre, the
            # smear within it). Rebuild the motion-dependent parts when the change moves the image
            # by more than 0.02 px.
            half_diag = 0.5 * math.hypot(cam.width, cam.height)
            depth = float(np.median([cam.to_camera(bases.leds[k].position_m[None], bases.pose)[0, 2]
                                     for k in bases.slot_bases] or [3.0]))
            moved = cam.motion.image_speed_px_s(cam.fx, max(depth, 0.1), half_diag) * abs(exposure_s -
                                                                                         bases.exposure_s)
            if moved > 0.02:
                self.renderer.assemble(bases, exposure_s)
        cached = bases.frame_cache.get("gains")
        if cached is None or cached[0] is not sensor:
            gains = {k: self._gains(bases.leds[k].luminaire.color_rgb, bases.leds[k].luminaire.spectrum)
                     for k in bases.slot_bases}
            cached = (sensor, gains, self._ambient_gain(bases))
            bases.frame_cache["gains"] = cached
        cfa = sensor.cfa_tile() if sensor.colour else None
        return composite(bases, phases, exposure_s=exposure_s, ambient_phase_s=ambient_phase_s, gains=cached[1],
                         ambient_gain=cached[2], cfa=cfa, step=step)

    def frame(self, bases: BasisSet, seed: int = 0, frame_index: int = 0, phases=None,
              exposure_s: float | None = None, extra_labels: dict | None = None,
              map_leds: tuple | None = None) -> Frame:
        """Composite, add sensor noise, process and label one frame of a pose.

        Parameters
        ----------
        bases : BasisSet
            From :meth:`bases`.
        seed, frame_index : int
            The frame's randomness (PWM phases, flicker phase, noise) comes from these only.
        phases : dict or sequence, optional
            LED-ID -> PWM phase (s), or one per slot; drawn uniformly over a period
            for each luminaire when omitted.
        exposure_s : float, optional
            Override of the exposure (s); with ``auto_exposure`` the starting point.
        extra_labels : dict, optional
            Merged into the labels (e.g. dataset indices).
        map_leds : tuple of Led, optional
            The luminaires as the user's map has them (nominal positions, slot by
            slot), written to the labels' ``position_m`` when the rendered ones carry
            survey errors.
        """
        scene = self.scene
        sensor = scene.sensor
        rng = frame_rng(seed, frame_index)
        # The frame's Gaussian noise depends on the seed only: draw it in a helper thread
        # (OpenCV releases the GIL) while the frame is composited.
        shape = (bases.camera.height, bases.camera.width)
        noise = self._noise_pool().submit(gaussian_noise, shape, int(rng.integers(1, 2 ** 31 - 1)))
        if phases is None:
            phases = np.array([rng.uniform(0.0, led.profile.period_s) for led in bases.leds])
        flicker = scene.ambient.flicker
        amb_phase = float(rng.uniform(0.0, flicker.period_s)) if flicker is not None else 0.0
        T = float(exposure_s) if exposure_s is not None else bases.camera.exposure_s
        auto = None
        if sensor.auto_exposure:
            T, linear, auto = self._auto_expose(bases, phases, T, amb_phase)
        else:
            linear = self.linear_frame(bases, phases, T, amb_phase)
        cam = bases.camera if T == bases.camera.exposure_s else bases.camera.replace(exposure_s=T)
        axis = 0 if cam.rolling_axis == "rows" else 1
        raw = raw_codes(sensor, linear, T, rng, exact_regions=None, bloom_regions=bases.windows, line_axis=axis,
                        gaussian=noise.result())
        image, isp_info = process(sensor, raw)
        encoded = None
        if sensor.jpeg_quality:
            image8 = image if image.dtype == np.uint8 else (image >> np.uint16(sensor.adc_bits - 8)).astype(np.uint8)
            image, encoded = jpeg_round_trip(image8, sensor.jpeg_quality)
        slots = None
        if len(bases.leds) > LABEL_ALL_MAX:
            slots = [k for k, v in enumerate(bases.vis) if v.in_view or v.bbox is not None]
        labels = {
            "schema": LABELS_SCHEMA,
            "scene": scene.name,
            "camera": camera_labels(cam),
            "pose": pose_labels(bases.pose),
            "trajectory": trajectory_labels(cam, bases.pose, T),
            "leds": led_labels(bases.leds, cam, bases.pose, phases, map_leds, bases.vis, slots),
            "leds_labelled": "all" if slots is None else "near the view",
            "ambient": {**scene.ambient.to_dict(), "flicker_phase_s": amb_phase},
            "sensor": sensor.to_dict(),
            "output": {"kind": sensor.output, "channels": 3 if image.ndim == 3 else 1,
                       "channel_order": "BGR" if image.ndim == 3 else "grey",
                       "bits": sensor.png_bits, "format": "jpeg" if encoded else "png",
                       "max_code": sensor.out_max, "black_level": sensor.black_level,
                       "cfa": sensor.cfa if sensor.colour else None, **isp_info},
            "auto_exposure": auto,
            "seed": int(seed),
            "frame_index": int(frame_index),
            "render": {"variant": self.renderer.variant, "mitsuba_seed": bases.seed,
                       "path": "fast" if bases.grid is not None else "reference",
                       "spp_background": scene.render.spp_background, "supersample": scene.render.supersample,
                       "background_scale": scene.render.background_scale, "max_depth": scene.render.max_depth,
                       "background_smooth_px": scene.render.background_smooth_px,
                       "windows": [list(w) for w in bases.windows],
                       "luminaires_in_view": [int(k) for k in bases.slot_bases],
                       "luminaires_in_scene": len(bases.leds)},
            "versions": backend.versions(),
        }
        if extra_labels:
            labels.update(extra_labels)
        return Frame(image, linear, labels, file_image(sensor, image), encoded)

    def _auto_expose(self, bases: BasisSet, phases, T: float, amb_phase: float) -> tuple:
        """Pick the exposure that brings the chosen percentile of the signal to the target fill of the well.

        Every pixel's signal grows with the exposure, so the percentile does too,
        but not in proportion (a longer exposure fills the dark stripes, and the
        percentile may move from the background onto the LEDs): the meter brackets
        the exposure and refines it in log-exposure (Illinois regula falsi), as a
        camera converges over its preview frames, to 1 % of the target or eight
        composites.
        """
        s = self.scene.sensor
        lo, hi = s.auto_exposure_range_s
        target = s.auto_exposure_target * s.full_well_e
        cache = {}

        def meter(t):
            # Every third pixel (an odd step mixes the CFA sites) of the frame at exposure t.
            if t not in cache:
                cache[t] = self.linear_frame(bases, phases, t, amb_phase, step=3)
            sample = cache[t].ravel()
            k = max(int(round(s.auto_exposure_percentile / 100.0 * (sample.size - 1))), 0)
            level = float(np.partition(sample, k)[k]) * s.electrons_per_unit(t)
            return math.log(max(level, 1e-30) / target)

        T = min(max(T, lo), hi)
        f = meter(T)
        a = b = None
        fa = fb = None
        steps = 0
        while abs(f) > 0.01 and steps < 8:
            steps += 1
            if f < 0:
                a, fa = T, f
            else:
                b, fb = T, f
            if a is not None and b is not None:
                # Regula falsi in log T between the bracket's ends.
                la, lb = math.log(a), math.log(b)
                T_new = math.exp(la - fa * (lb - la) / (fb - fa)) if fb != fa else math.sqrt(a * b)
            else:
                T_new = min(max(T * math.exp(-f), lo), hi)
                if T_new == T:
                    break  # at the end of the range
            T = T_new
            f = meter(T)
            # Illinois: halve the stale end's value so the bracket shrinks from both sides.
            if a is not None and b is not None:
                if f < 0 and fa is not None and a != T:
                    fb = fb / 2
                elif f > 0 and fb is not None and b != T:
                    fa = fa / 2
        info = {"metered_exposure_s": float(next(iter(cache))), "percentile": s.auto_exposure_percentile,
                "target_fill": s.auto_exposure_target, "steps": steps, "exposure_s": T,
                "metered_level_e": float(target * math.exp(f)), "metered_pixels": "every third pixel"}
        return T, self.linear_frame(bases, phases, T, amb_phase), info


def render_frame(scene: Scene, pose: Pose, seed: int = 0, phases=None,
                 renderer: FrameRenderer | None = None, exposure_s: float | None = None) -> Frame:
    """Render one labelled frame.

    Parameters
    ----------
    scene : Scene
        From :func:`vlp_sim.load_scene`.
    pose : Pose
        Camera pose.
    seed : int
        Root seed: the same seed gives the same bytes.
    phases : dict or sequence, optional
        LED-ID -> PWM phase (s), or one per slot; random (from the seed) when omitted.
    renderer : FrameRenderer, optional
        Reuse an existing renderer (and its compiled kernels).
    exposure_s : float, optional
        Override of the scene camera's exposure (s).

    Returns
    -------
    Frame
    """
    fr = renderer or FrameRenderer(scene)
    bases = fr.bases(pose, seed)
    return fr.frame(bases, seed, 0, phases, exposure_s=exposure_s)
