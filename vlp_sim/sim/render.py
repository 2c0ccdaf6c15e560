"""Rolling-shutter rendering by basis compositing (docs/design.md sections 4, 16-19).

Light transport is linear in emitter power and the scene is static within a
frame, so a frame is exactly::

    image(r, c) = w_amb(r) ambient(r, c) + sum_k w_k(r) basis_k(r, c)

with w_k(r) the mean (filtered) output of luminaire k over line r's exposure
(:meth:`vlp_sim.sim.led.LedProfile.row_weights`) and w_amb the ambient light's
flicker. The bases of a pose are rendered once; each further frame (phases,
exposures, noise) is a multiply-add.

Fast path (``windowed=True``). A basis is the sum of two images, each made
where it is cheap and exact:

- the luminaire's *direct* image, the face as the camera sees it, rasterised
  ray by ray at full resolution in a window around it (:mod:`vlp_sim.sim.raster`:
  shape, profile, angular pattern, occluders, lens distortion, per-line poses
  under motion), then the optics (PSF, defocus, bloom, vignetting,
  :mod:`vlp_sim.sim.optics`);
- the *reflections*, rendered by Mitsuba on a reduced pinhole film that covers
  the whole (distorted, moving) frame, with directly seen emitters hidden, the
  faces' holes filled from their surroundings, smoothed to remove Monte Carlo
  noise and interpolated onto the frame's lines at full resolution and its
  other axis reduced (the *grid*; the last interpolation happens per frame,
  after the weighted sum). Veiling glare, being smooth, is added on this grid.

There is no seam: the reflections are one smooth image over the whole frame,
and a direct image is exactly zero outside its face's blur. The ambient basis
(the ceiling panel and every luminaire out of view at its mean output) is made
the same way.

Reference path (``windowed=False``): each basis rendered by Mitsuba at full
resolution with every emitter visible, on a pinhole film that covers the
distorted frame (resampled onto it), then the optics applied to the whole
basis image. :func:`render_reference` is the brute-force check: the frame
rendered slice by slice in time from each luminaire's instantaneous output.
"""
from __future__ import annotations

import cv2
import numpy as np

from .. import backend
from .camera import Camera, Pose
from .composite import Basis, BasisSet, composite, line_weights, slot_phases
from .cull import Visibility, visibility
from .grid import lowres_film, remap_to_grid, to_pinhole_full
from .luminaire import face_area_m2
from .mitsuba_scene import luminaire_meshes, merged_arrays, mitsuba_scene_dict, mitsuba_sensor, slot_arrays
from .optics import apply_psf, gaussian_blur, vignetting_factor
from .raster import exposure_samples_for, rasterize
from .scene import Scene


def _state_key(on: dict, ambient: float) -> tuple:
    return tuple(sorted((k, round(float(v), 12)) for k, v in on.items() if v)), round(float(ambient), 12)


def _assign(params, key: str, array: np.ndarray) -> None:
    """Set a flat Mitsuba buffer parameter from a NumPy array, in whatever type the variant uses."""
    params[key] = type(params[key])(np.ascontiguousarray(array).ravel())


class Renderer:
    """Renders basis images of a scene with Mitsuba and the face rasteriser.

    Parameters
    ----------
    scene : Scene
        The scene.
    variant : str, optional
        Mitsuba variant (default: the scene's preference, with fallback).
    """

    def __init__(self, scene: Scene, variant: str | None = None):
        self.scene = scene
        self.variant = backend.set_variant(variant or scene.render.variant)
        import drjit as dr
        import mitsuba as mi

        self._mi = mi
        self._dr = dr
        self._meshes = luminaire_meshes(scene.leds)
        # Two scenes (mitsuba_scene_dict): "vis", every face and the ceiling emitting as
        # told (ambient basis, reference path); "hid", one switchable emitter in front of
        # the luminaire being rendered and nothing else emitting (its reflections).
        self._scenes = {k: mi.load_dict(mitsuba_scene_dict(scene, k, self._meshes), optimize=False)
                        for k in ("vis", "hid")}
        self._params = {k: mi.traverse(s) for k, s in self._scenes.items()}
        self._integrators = {
            hide: mi.load_dict({"type": "path", "max_depth": scene.render.max_depth, "hide_emitters": hide})
            for hide in (False, True)}
        self._leds = scene.leds
        self._state = {"vis": None, "hid": None}
        self.face_areas = [face_area_m2(led.luminaire, *led.half_sizes_m) for led in scene.leds]
        self.emitter_radiance = list(self._meshes.radiance)

    # -- emitter switching ----------------------------------------------------------
    def _place(self, leds) -> None:
        """Move the luminaires to ``leds``' positions (e.g. a survey error)."""
        moved = [k for k, (a, b) in enumerate(zip(leds, self._leds)) if tuple(a.position_m) != tuple(b.position_m)]
        self._leds = leds
        if not moved:
            return
        self._meshes = luminaire_meshes(leds)
        params = self._params["vis"]
        if self._meshes.merged:
            _assign(params, "lums.vertex_positions", merged_arrays(self._meshes)[0])
        else:
            for k in moved:
                _assign(params, f"lum_{k}.vertex_positions", self._meshes.meshes[k][0])
        params.update()
        self._state = {"vis": None, "hid": None}

    def _set_vis(self, power, ambient: float, uniform: bool = False) -> None:
        """Set the "vis" scene: luminaire k at ``power[k]`` (0-1), the ceiling at ``ambient``.

        Emitter sampling follows power (``uniform`` False), so luminaires that
        are off cost no samples. With ``uniform`` every emitter keeps weight 1
        whatever its power: the same seed then traces the same paths in every
        state, so renders of single luminaires add up to the render of all of
        them to float rounding (the reference path).
        """
        power = np.asarray(power, np.float64)
        state = (power.tobytes(), float(ambient), uniform)
        if state == self._state["vis"]:
            return
        params = self._params["vis"]
        prev = self._state["vis"]
        old = np.frombuffer(prev[0]) if prev is not None and prev[2] == uniform else None
        flux = power * np.array(self.emitter_radiance) * np.array(self.face_areas)
        if self._meshes.merged:
            # One emitter for all faces: samples follow area, not power (see mitsuba_scene_dict).
            rad = np.repeat((power * np.array(self.emitter_radiance)).astype(np.float32).reshape(1, -1, 1), 2, axis=0)
            params["lums.emitter.radiance.data"] = type(params["lums.emitter.radiance.data"])(rad)
            params["lums.emitter.sampling_weight"] = 1.0 if uniform or flux.sum() == 0 else float(flux.sum())
        else:
            for k in range(len(power)):
                if old is not None and old[k] == power[k]:
                    continue
                params[f"lum_{k}.emitter.radiance.value"] = float(self.emitter_radiance[k] * power[k])
                params[f"lum_{k}.emitter.sampling_weight"] = 1.0 if uniform else float(flux[k])
        amb = 0.0
        if self.scene.ambient_radiance > 0:
            r = self.scene.room
            amb = self.scene.ambient_radiance * float(ambient) * 4 * r.half_x * r.half_y
            params["ceiling.emitter.radiance.value"] = self.scene.ambient_radiance * float(ambient)
            params["ceiling.emitter.sampling_weight"] = 1.0 if uniform else amb
        # Mitsuba refuses a scene whose emitters all have zero weight; such a state is never rendered.
        if not uniform and flux.sum() == 0 and amb == 0 and not self._meshes.merged:
            params["lum_0.emitter.sampling_weight"] = 1.0
        params.update()
        self._state["vis"] = state

    def _set_hid(self, slot: int) -> None:
        """Put the "hid" scene's one emitter on luminaire ``slot``, fully on."""
        if self._state["hid"] == slot:
            return
        m = self._meshes
        V, F = slot_arrays(self._leds[slot], m.slot_vertices, m.slot_faces)
        params = self._params["hid"]
        _assign(params, "slot.vertex_positions", V)
        _assign(params, "slot.faces", F)
        params["slot.emitter.radiance.value"] = float(m.slot_radiance[slot])
        params.update()
        self._state["hid"] = slot

    def _render(self, key: str, hide: bool, sensor, spp: int, seed: int) -> np.ndarray:
        img = self._mi.render(self._scenes[key], sensor=sensor, integrator=self._integrators[hide], spp=int(spp),
                              seed=int(seed))
        a = np.array(img, dtype=np.float32)
        if a.ndim == 3:
            a = a.mean(axis=2) if a.shape[2] > 1 else a[:, :, 0]
        return a

    # -- public API -------------------------------------------------------------------
    def render_bases(self, pose: Pose, seed: int = 0, camera: Camera | None = None,
                     windowed: bool = True, spp: int | None = None, leds: tuple | None = None,
                     exposure_s: float | None = None) -> BasisSet:
        """Render the ambient basis and one basis per luminaire in view at ``pose``.

        Parameters
        ----------
        pose : Pose
            Camera pose (at the frame's reference time under motion).
        seed : int
            Mitsuba sample seed (the same for every basis, which keeps the sum of
            the bases equal to the all-on render).
        camera : Camera, optional
            Override of the scene's camera (e.g. a perturbed one).
        windowed : bool
            Fast path (rasterised faces, reduced reflections) or reference path
            (every basis rendered whole by Mitsuba at full resolution).
        spp : int, optional
            Override of the samples per pixel.
        leds : tuple of Led, optional
            The scene's luminaires, slot by slot, with other IDs, drives or positions.
        exposure_s : float, optional
            Exposure (s) that motion during the exposure is rendered for (default the camera's).
        """
        camera = camera or self.scene.camera
        leds = tuple(leds) if leds is not None else self.scene.leds
        if len(leds) != len(self.scene.leds):
            raise ValueError("leds must give one entry per LED of the scene")
        self._place(leds)
        T = camera.exposure_s if exposure_s is None else float(exposure_s)
        vis = visibility(self.scene, leds, camera, pose, T)
        in_view = [k for k, v in enumerate(vis) if v.in_view]
        static = {k: leds[k].profile.mean_output(leds[k].luminaire.response) for k in range(len(leds))
                  if not vis[k].in_view}
        if not windowed:
            # The reference is exact: every luminaire gets a basis, seen or not.
            return self._reference_bases(pose, seed, camera, spp, leds, vis, list(range(len(leds))), {}, T)
        rs = self.scene.render
        s = rs.background_scale
        film, grid = lowres_film(camera, pose, s, T)
        sensor = mitsuba_sensor(film, pose)
        n_spp = spp or rs.spp_background
        lowres = {}
        # The faces in view are holes in the reflections (hidden or switched off): fill them.
        cover = np.zeros((film.height, film.width), np.float32)
        still = film.replace(motion=camera.motion.__class__())
        for k in in_view:
            cover += rasterize(leds[k], still, pose, (0, 0, film.width, film.height), supersample=4,
                               occluders=self.scene.occluders, coverage_only=True)
        np.minimum(cover, 1.0, out=cover)
        if self.scene.ambient_radiance > 0 or static:
            power = np.zeros(len(leds))
            for k, p in static.items():
                power[k] = p
            self._set_vis(power, 1.0)
            lowres[None] = _fill_holes(self._render("vis", False, sensor, n_spp, seed), cover)
        for k in in_view:
            self._set_hid(k)
            lowres[k] = _fill_holes(self._render("hid", True, sensor, n_spp, seed), cover)
        grid.plane_z = float(np.median([led.position_m[2] for led in leds]))
        b = BasisSet(pose, camera, Basis(None), {}, [], seed, leds, vis, grid, T, lowres, self.scene.ambient.flicker)
        self.assemble(b, T)
        return b

    def assemble(self, b: BasisSet, exposure_s: float) -> None:
        """(Re)build ``b``'s grid images and direct windows for ``exposure_s`` (motion depends on it)."""
        camera, pose, leds, vis = b.camera, b.pose, b.leds, b.vis
        rs = self.scene.render
        grid = b.grid
        sigma_lr = rs.background_smooth_px / rs.background_scale
        maps = grid.maps(camera, pose, exposure_s)

        def smooth_of(key):
            lr = b.lowres.get(key)
            if lr is None:
                return np.zeros(grid.shape, np.float32)
            if sigma_lr > 0:
                lr = cv2.GaussianBlur(lr, (0, 0), sigma_lr, borderType=cv2.BORDER_REPLICATE)
            return remap_to_grid(lr, maps)

        b.ambient_basis = Basis(None, smooth_of(None))
        b.slot_bases = {}
        b.windows = []
        optics = camera.optics
        for k, v in enumerate(vis):
            if not v.in_view:
                continue
            basis = Basis(k, smooth_of(k))
            if v.window is not None:
                led = leds[k]
                depth = float(camera.to_camera(led.position_m[None], pose)[0, 2])
                n_t = exposure_samples_for(camera, depth, exposure_s)
                img = rasterize(led, camera, pose, v.window, supersample=rs.supersample,
                                occluders=self.scene.occluders, exposure_s=exposure_s, exposure_samples=n_t,
                                face_box=v.bbox)
                if not optics.ideal:
                    img = apply_psf(img, optics, v.defocus_px)
                    if optics.has_vignetting:
                        img *= grid.window_vignetting(camera, v.window)
                    if optics.glare_fraction > 0:
                        basis.smooth += grid.glare(img, v.window, optics)
                        img *= np.float32(1.0 - optics.glare_fraction)
                basis.window, basis.direct = v.window, img
                b.windows.append(v.window)
            b.slot_bases[k] = basis
        b.exposure_s = exposure_s

    def _reference_bases(self, pose, seed, camera, spp, leds, vis, in_view, static, T) -> BasisSet:
        n = spp or self.scene.render.spp_led
        amb = None
        if self.scene.ambient_radiance > 0 or static:
            amb = self.render_state(pose, {}, 1.0, seed, camera, spp=n, static=static)
        bases = {}
        for k in in_view:
            bases[k] = Basis(k, full=self.render_state(pose, {k: 1.0}, 0.0, seed, camera, spp=n, slots=True))
        if amb is None:
            amb = np.zeros((camera.height, camera.width), np.float32)
        windows = [v.window for v in vis if v.in_view and v.window is not None]
        return BasisSet(pose, camera, Basis(None, full=amb), bases, windows, seed, leds, vis, None, T, {},
                        self.scene.ambient.flicker)

    def render_state(self, pose: Pose, on: dict, ambient: float = 1.0, seed: int = 0,
                     camera: Camera | None = None, windowed: bool = False, spp: int | None = None,
                     slots: bool = False, static: dict | None = None) -> np.ndarray:
        """A global-shutter image at full resolution, rendered whole by Mitsuba, through the optics.

        Parameters
        ----------
        pose : Pose
            Camera pose.
        on : dict
            LED-ID (or slot, with ``slots``) -> power in [0, 1].
        ambient : float or bool
            Power of the ambient ceiling light (0-1).
        seed : int
            Sample seed.
        camera : Camera, optional
            Override of the scene's camera.
        windowed : bool
            Ignored (kept for compatibility): the image is always rendered whole.
        spp : int, optional
            Samples per pixel (default ``spp_led``).
        slots : bool
            ``on`` is keyed by slot rather than LED-ID.
        static : dict, optional
            Slot -> power of further luminaires.
        """
        camera = camera or self.scene.camera
        leds = self.scene.leds
        if slots:
            power = dict(on)
        else:
            power = {}
            for k, led in enumerate(leds):
                if led.id in on:
                    power[k] = float(on[led.id])
        power.update(static or {})
        amb = float(ambient) if self.scene.ambient_radiance > 0 else 0.0
        if not any(power.values()) and amb == 0:
            return np.zeros((camera.height, camera.width), np.float32)
        vec = np.zeros(len(leds))
        for k, p in power.items():
            vec[k] = p
        self._set_vis(vec, amb, uniform=True)
        pin = to_pinhole_full(camera)
        img = self._render("vis", False, mitsuba_sensor(pin.film, pose), spp or self.scene.render.spp_led, seed)
        img = pin.resample(img)
        return apply_full_optics(img, camera, pose, leds, power)


def apply_full_optics(img: np.ndarray, camera: Camera, pose: Pose, leds, power: dict) -> np.ndarray:
    """The optics on a whole image (reference path): PSF and defocus, bloom, glare, vignetting."""
    o = camera.optics
    if o.ideal:
        return img
    on = [k for k, p in power.items() if p]
    d_px = 0.0
    if on:
        depths = [float(camera.to_camera(leds[k].position_m[None], pose)[0, 2]) for k in on]
        d_px = o.defocus_diameter_px(float(np.mean(depths)), camera.focal_length_m, camera.fx)
    out = apply_psf(img, o, d_px)
    if o.glare_fraction > 0:
        out = (1.0 - o.glare_fraction) * out + o.glare_fraction * gaussian_blur(out, o.glare_sigma_px)
    if o.has_vignetting:
        uu, vv = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
        q = camera.normalized(np.stack([uu.ravel(), vv.ravel()], 1))
        out = out * vignetting_factor(o, (q * q).sum(1)).reshape(out.shape).astype(np.float32)
    return out.astype(np.float32)


def _fill_holes(img: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """Fill the reduced render where luminaire faces cover it with the surrounding reflections.

    A pixel partly covered (share ``c`` < 0.5) keeps its value divided by ``1 - c``;
    more covered ones take the normalised Gaussian average of the uncovered
    pixels around them, at the smallest scale (1, 2, 4, ... px) that reaches enough of them.
    """
    if not cover.any():
        return img
    out = img.copy()
    part = (cover > 0) & (cover < 0.5)
    out[part] /= (1.0 - cover[part])
    hole = cover >= 0.5
    if not hole.any():
        return out
    valid = (~hole).astype(np.float32)
    known = out * valid
    todo = hole.copy()
    sigma = 1.0
    while todo.any() and sigma < 4 * max(img.shape):
        num = cv2.GaussianBlur(known, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        den = cv2.GaussianBlur(valid, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        ok = todo & (den > 0.2)
        out[ok] = num[ok] / den[ok]
        todo &= ~ok
        sigma *= 2.0
    return out


def render_reference(renderer: Renderer, pose: Pose, phases, slices_per_exposure: int = 40,
                     seed: int = 0, spp: int | None = None, ambient_phase_s: float = 0.0) -> np.ndarray:
    """Brute-force rolling-shutter frame, rendered time slice by time slice.

    Time runs from the first line's exposure start to the last line's end in
    steps ``dt = T_exp / slices_per_exposure``. At each slice's midpoint every
    luminaire is set to its instantaneous output (its drive through its rise and
    fall response), the ambient light to its flicker, the camera to its pose at
    that instant (under motion); the whole (small) frame is rendered with Mitsuba
    and passed through the optics, and each line whose exposure contains the
    slice accumulates ``dt / T_exp`` of it. The midpoint rule misplaces each
    on/off edge by at most ``dt / 2``, so a line's weight is off by at most
    ``n_edges * dt / (2 T_exp)``.

    Parameters
    ----------
    renderer : Renderer
        For a small camera (each slice is a full render).
    pose : Pose
        Camera pose (at the reference time).
    phases : dict or sequence
        LED-ID -> PWM phase (s), or one per slot.
    slices_per_exposure : int
        Time resolution.
    seed : int
        Sample seed (the same for every slice).
    spp : int, optional
        Samples per pixel.
    ambient_phase_s : float
        Phase of the ambient light's flicker (s).
    """
    from .cull import pose_from_matrix

    scene = renderer.scene
    cam = scene.camera
    dt = cam.exposure_s / slices_per_exposure
    t_lines = cam.line_start_times()
    t_begin, t_end = t_lines[0], t_lines[-1] + cam.exposure_s
    n_slices = int(round((t_end - t_begin) / dt))
    out = np.zeros((cam.height, cam.width), np.float64)
    ph = slot_phases(scene.leds, phases)
    flicker = scene.ambient.flicker
    moving = not cam.motion.still
    t_ref = cam.reference_time_s
    cache = {}
    for j in range(n_slices):
        t = t_begin + (j + 0.5) * dt
        lines = np.nonzero((t_lines <= t) & (t < t_lines + cam.exposure_s))[0]
        if lines.size == 0:
            continue
        on = {k: float(led.profile.output(np.array([t]), ph[k], led.luminaire.response)[0])
              for k, led in enumerate(scene.leds)}
        amb = float(flicker.output(np.array([t]), ambient_phase_s)[0]) if flicker else 1.0
        p = pose
        if moving:
            C, R = cam.motion.poses(pose.position_m, pose.R_world_from_camera, np.array([t - t_ref]))
            p = pose_from_matrix(C[0], R[0])
        key = (_state_key(on, amb), j if moving else 0)
        if key not in cache:
            # The scene is identical for identical states and the seed is fixed, so a
            # repeated state would render the same image: keep it rather than re-render.
            cache[key] = renderer.render_state(p, on, amb, seed=seed, spp=spp, slots=True)
        img = cache[key]
        if cam.rolling_axis == "rows":
            out[lines, :] += img[lines, :] * (dt / cam.exposure_s)
        else:
            out[:, lines] += img[:, lines] * (dt / cam.exposure_s)
    return out.astype(np.float32)


__all__ = ["Basis", "BasisSet", "Renderer", "composite", "line_weights", "slot_phases", "render_reference",
           "apply_full_optics", "Visibility"]
