"""Rolling-shutter rendering by basis compositing (docs/design.md sections 4, 12-15).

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

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .. import backend
from .camera import Camera, Pose
from .cull import Visibility, visibility
from .grid import Grid, lowres_film, remap_to_grid, to_pinhole_full
from .luminaire import face_area_m2
from .mitsuba_scene import luminaire_meshes, mitsuba_scene_dict, mitsuba_sensor, slot_arrays
from .optics import apply_psf, gaussian_blur, vignetting_factor
from .raster import exposure_samples_for, rasterize
from .scene import Scene


@dataclass
class Basis:
    """The linear image of one luminaire (or of the ambient light) at a pose.

    Attributes
    ----------
    slot : int or None
        The luminaire's index in the scene (None for the ambient basis).
    smooth : (n_lines, m) float32 array or None
        Reflections (and glare) on the pose's grid (full resolution along the
        readout lines' axis, reduced across it).
    window : (x0, y0, x1, y1) or None
        Where ``direct`` lies (px, half-open).
    direct : float32 array or None
        The face as the camera sees it, through the optics.
    full : (H, W) float32 array or None
        Reference path: the whole basis at full resolution.
    """

    slot: int | None
    smooth: np.ndarray | None = None
    window: tuple | None = None
    direct: np.ndarray | None = None
    full: np.ndarray | None = None

    def image(self, grid: Grid | None, camera: Camera | None = None) -> np.ndarray:
        """The whole basis at full resolution (H, W) (for tests and figures)."""
        if self.full is not None:
            return self.full
        img = grid.upsample(self.smooth)
        vig = grid.vignetting_full(camera) if camera is not None else None
        if vig is not None:
            img *= vig
        if self.direct is not None:
            x0, y0, x1, y1 = self.window
            img[y0:y1, x0:x1] += self.direct
        return img


@dataclass
class BasisSet:
    """The linear images of one pose.

    Attributes
    ----------
    pose : Pose
        Camera pose (at the frame's reference time).
    camera : Camera
        Camera they were rendered with.
    ambient_basis : Basis
        The ambient light and the luminaires out of view (at their mean output).
    slot_bases : dict[int, Basis]
        Slot -> basis of each luminaire in view.
    windows : list of (x0, y0, x1, y1)
        Windows of the direct images (px, half-open).
    seed : int
        Mitsuba sample seed.
    leds : tuple of Led
        The luminaires as rendered (IDs, drives, true positions), slot by slot.
    vis : list of Visibility
        Per slot.
    grid : Grid or None
        Geometry of the reduced grid (fast path).
    exposure_s : float
        Exposure the motion-dependent parts were made for.
    """

    pose: Pose
    camera: Camera
    ambient_basis: Basis
    slot_bases: dict
    windows: list = field(default_factory=list)
    seed: int = 0
    leds: tuple = ()
    vis: list = field(default_factory=list)
    grid: Grid | None = None
    exposure_s: float = 0.0
    lowres: dict = field(default_factory=dict)
    flicker: object = None

    @property
    def ambient(self) -> np.ndarray:
        """The ambient basis at full resolution (H, W)."""
        return self.ambient_basis.image(self.grid, self.camera)

    @property
    def bases(self) -> dict:
        """LED-ID -> full-resolution basis of each luminaire in view (where IDs are unique)."""
        return {self.leds[k].id: b.image(self.grid, self.camera) for k, b in self.slot_bases.items()}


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
        if not uniform and flux.sum() == 0 and amb == 0:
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


# -- compositing -----------------------------------------------------------------

def slot_phases(leds, phases) -> np.ndarray:
    """Per-slot PWM phases (s) from a dict LED-ID -> phase (every luminaire of that ID) or a per-slot sequence."""
    if phases is None:
        return np.zeros(len(leds))
    if isinstance(phases, dict):
        return np.array([float(phases.get(led.id, 0.0)) for led in leds])
    p = np.asarray(phases, float)
    if p.shape != (len(leds),):
        raise ValueError(f"expected {len(leds)} per-slot phases, got shape {p.shape}")
    return p


def line_weights(leds, camera: Camera, phases, exposure_s: float | None = None, slots=None) -> dict:
    """Per-line output ``w_k`` of each luminaire, slot -> (n_lines,) array."""
    t0 = camera.line_start_times()
    T = camera.exposure_s if exposure_s is None else exposure_s
    ph = slot_phases(leds, phases)
    slots = range(len(leds)) if slots is None else slots
    return {k: leds[k].profile.row_weights(t0, T, ph[k], leds[k].luminaire.response) for k in slots}


def composite(bases: BasisSet, phases, out: np.ndarray | None = None, exposure_s: float | None = None,
              ambient_phase_s: float = 0.0, gains: dict | None = None, ambient_gain=None, cfa=None,
              step: int = 1) -> np.ndarray:
    """The rolling-shutter frame (linear radiance at each pixel's channel) from a pose's bases.

    Parameters
    ----------
    bases : BasisSet
        The pose's bases (and the luminaires' drives).
    phases : dict or sequence
        LED-ID -> PWM phase (s), or one phase per slot.
    out : array, optional
        Buffer to write into.
    exposure_s : float, optional
        Exposure (s) of the line weights (default the camera's).
    ambient_phase_s : float
        Phase (s) of the ambient light's flicker.
    gains : dict, optional
        Slot -> channel gains: a number (grey) or (R, G, B) (colour, with ``cfa``).
        Default 1 (the scene's grey units).
    ambient_gain : float or (3,), optional
        Channel gains of the ambient basis.
    cfa : (2, 2) int array, optional
        CFA tile (channel index per site) for a colour sensor.
    step : int
        Return only every ``step``-th pixel along both axes: a meter's sample (an
        odd step mixes the CFA sites; the smooth reflections are placed within a
        fraction of a sample).

    Returns
    -------
    (H, W) float32 array (``(ceil(H / step), ceil(W / step))`` with ``step``)
    """
    cam = bases.camera
    T = cam.exposure_s if exposure_s is None else exposure_s
    weights = line_weights(bases.leds, cam, phases, T, bases.slot_bases.keys())
    n_lines = cam.n_lines
    w_amb = (bases.flicker.row_weights(cam.line_start_times(), T, ambient_phase_s) if bases.flicker is not None
             else np.ones(n_lines))
    axis = 0 if cam.rolling_axis == "rows" else 1
    chans = [None] if cfa is None else [0, 1, 2]
    terms = [(bases.ambient_basis, w_amb, ambient_gain)] + [(b, weights[k], (gains or {}).get(k))
                                                           for k, b in bases.slot_bases.items()]
    H, W = cam.height, cam.width
    hs, ws = -(-H // step), -(-W // step)
    if out is None:
        out = np.empty((hs, ws), np.float32)

    def line(w):
        return w[:, None] if axis == 0 else w[None, :]

    if bases.grid is None:
        # Reference path: whole images.
        out[:] = 0.0
        for c in chans:
            acc = np.zeros((H, W), np.float32)
            for b, w, g in terms:
                acc += line((w * _gain(g, c)).astype(np.float32)) * b.full
            _put_channel(out, acc[::step, ::step], c, cfa, step)
        _add_windows(out, bases, weights, gains, cfa, axis, step)
        return out
    grid = bases.grid
    # A sampled frame needs only every step-th line of the grid.
    lsel = slice(None, None, step if step > 1 else None)
    for c in chans:
        acc = None
        for b, w, g in terms:
            if b.smooth is None:
                continue
            sm = b.smooth[lsel] if axis == 0 else b.smooth[:, lsel]
            term = line((w[lsel] * _gain(g, c)).astype(np.float32)) * sm
            if acc is None:
                acc = term
            else:
                acc += term
        if acc is None:
            acc = np.zeros(grid.shape, np.float32)
        if step == 1 and c is None:
            cv2.resize(acc, (W, H), dst=out, interpolation=cv2.INTER_LINEAR)
        elif step == 1:
            # Interpolate each channel only on the lines that hold its sites.
            for dy in (0, 1):
                for dx in (0, 1):
                    if cfa[dy, dx] != c:
                        continue
                    if axis == 0:
                        part = cv2.resize(acc[dy::2], (W, acc[dy::2].shape[0]), interpolation=cv2.INTER_LINEAR)
                        out[dy::2, dx::2] = part[:, dx::2]
                    else:
                        part = cv2.resize(acc[:, dx::2], (acc[:, dx::2].shape[1], H), interpolation=cv2.INTER_LINEAR)
                        out[dy::2, dx::2] = part[dy::2]
        else:
            # A meter's sample: the reflections are interpolated straight onto the coarse grid
            # (within a third of a sample of the exact pixels); the direct images below are exact.
            _put_channel(out, cv2.resize(acc, (ws, hs), interpolation=cv2.INTER_LINEAR), c, cfa, step)
    vig = grid.vignetting_full(cam)
    if vig is not None:
        # Vignetting of the reflections, per pixel (the direct images below carry their own).
        out *= vig[::step, ::step]
    _add_windows(out, bases, weights, gains, cfa, axis, step)
    return out


def _gain(g, c) -> float:
    """Gain of channel ``c`` (None: grey) from a number or an (R, G, B) triple."""
    if g is None:
        return 1.0
    if c is None:
        return float(np.mean(g)) if np.ndim(g) else float(g)
    return float(np.asarray(g, float).reshape(-1)[c]) if np.ndim(g) else float(g)


def _add_windows(out, bases, weights, gains, cfa, axis, step) -> None:
    """Add each luminaire's direct image, weighted line by line, to ``out`` (every ``step``-th pixel)."""
    for k, b in bases.slot_bases.items():
        if b.direct is None:
            continue
        x0, y0, x1, y1 = b.window
        oy, ox = (-y0) % step, (-x0) % step
        d = b.direct[oy::step, ox::step]
        if d.size == 0:
            continue
        w = weights[k]
        g = (gains or {}).get(k)
        ww = (w[y0 + oy:y1:step] if axis == 0 else w[x0 + ox:x1:step]).astype(np.float32)
        ww = ww[:, None] if axis == 0 else ww[None, :]
        if cfa is None:
            term = ww * np.float32(_gain(g, None)) * d
        else:
            term = ww * d * _window_site_gains(cfa, b.window, g)[oy::step, ox::step]
        i0, j0 = (y0 + oy) // step, (x0 + ox) // step
        out[i0:i0 + d.shape[0], j0:j0 + d.shape[1]] += term


def _window_site_gains(cfa: np.ndarray, window: tuple, g) -> np.ndarray:
    """Per-pixel channel gain of a window: ``g[channel of the pixel's CFA site]``."""
    x0, y0, x1, y1 = window
    gg = np.ones(3) * (g if np.ndim(g) == 0 else 1.0) if (g is None or np.ndim(g) == 0) else np.asarray(g, float)
    t = gg[cfa].astype(np.float32)
    t = np.roll(np.roll(t, -(y0 % 2), axis=0), -(x0 % 2), axis=1)
    h, w = y1 - y0, x1 - x0
    return np.tile(t, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def _put_channel(out: np.ndarray, img: np.ndarray, c, cfa, step: int = 1) -> None:
    """Write channel ``c`` of a (sampled) image into the sites of ``out`` that hold it."""
    if c is None:
        out[:] = img
        return
    if step % 2 == 0:
        # Every sample sits on site (0, 0).
        if cfa[0, 0] == c:
            out[:] = img
        return
    # An odd step keeps the sites' parity: sample (i, j) sits on site (i % 2, j % 2).
    for dy in (0, 1):
        for dx in (0, 1):
            if cfa[dy, dx] == c:
                out[dy::2, dx::2] = img[dy::2, dx::2]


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
