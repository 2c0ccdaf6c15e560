"""Compositing: the frame of a pose from its bases, line by line (docs/design.md section 4).

A pose's bases (:class:`BasisSet`) hold each luminaire's reflections on the
frame's reduced grid and its direct image in a window (:mod:`vlp_sim.sim.render`
makes them); a frame is their sum weighted by each luminaire's output over each
readout line's exposure, at each pixel's CFA channel.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import Camera, Pose
from .grid import Grid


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
    lowres : dict
        Slot (None: ambient) -> its reduced reflection render (hole-filled).
    flicker : Flicker or None
        The ambient light's flicker.
    frame_cache : dict
        What a frame renderer keeps between frames of this pose (channel gains).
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
    frame_cache: dict = field(default_factory=dict)

    @property
    def ambient(self) -> np.ndarray:
        """The ambient basis at full resolution (H, W)."""
        return self.ambient_basis.image(self.grid, self.camera)

    @property
    def bases(self) -> dict:
        """LED-ID -> full-resolution basis of each luminaire in view (where IDs are unique)."""
        return {self.leds[k].id: b.image(self.grid, self.camera) for k, b in self.slot_bases.items()}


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


__all__ = ["Basis", "BasisSet", "composite", "line_weights", "slot_phases"]
