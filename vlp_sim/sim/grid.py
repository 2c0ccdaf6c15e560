"""Geometry of the reduced renders: the pinhole film of the reflections and the frame's grid (docs/design.md section 16).

The reflections are rendered by Mitsuba on a *pinhole film* ``background_scale``
times coarser than the sensor, with its own size and principal point chosen so
that it covers every ray of the (distorted) frame, over the whole readout under
camera motion. Each basis is then resampled onto the *grid*: the frame's
readout lines at full resolution, the other axis reduced by the same factor.
The weighted sum of a frame is taken on the grid and interpolated to full
resolution once, after the sum (linear interpolation commutes with it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import Camera, Pose
from .motion import Motion
from .optics import Optics, vignetting_factor

_Q_CACHE: dict = {}


def _cached_normalized(camera: Camera, key: tuple, points_fn) -> np.ndarray:
    k = (camera.key, key)
    if k not in _Q_CACHE:
        if len(_Q_CACHE) > 32:
            _Q_CACHE.clear()
        pts = points_fn()
        _Q_CACHE[k] = camera.normalized(pts.reshape(-1, 2)).reshape(pts.shape).astype(np.float64)
    return _Q_CACHE[k]


@dataclass
class Grid:
    """The frame's reduced grid.

    Attributes
    ----------
    width, height : int
        The sensor (px).
    axis : int
        0 when readout lines are rows (grid ``(H, m)``), 1 for columns (``(m, W)``).
    m : int
        Reduced size across the lines.
    film : Camera
        The reduced pinhole film of the reflections (no distortion, no motion).
    plane_z : float
        Height (m) of the plane through which motion carries the reflections (the ceiling).
    """

    width: int
    height: int
    axis: int
    m: int
    film: Camera
    plane_z: float = 3.0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def shape(self) -> tuple:
        return (self.height, self.m) if self.axis == 0 else (self.m, self.width)

    def points(self) -> np.ndarray:
        """Sensor pixel positions (u, v) of the grid's samples, shape + (2,)."""
        if self.axis == 0:
            u = (np.arange(self.m) + 0.5) * self.width / self.m - 0.5
            v = np.arange(self.height, dtype=float)
        else:
            u = np.arange(self.width, dtype=float)
            v = (np.arange(self.m) + 0.5) * self.height / self.m - 0.5
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv], axis=-1)

    def upsample(self, img: np.ndarray) -> np.ndarray:
        """Full-resolution (H, W) image of a grid image (linear interpolation across the lines)."""
        return cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_LINEAR)

    def q(self, camera: Camera) -> np.ndarray:
        """Undistorted normalised coordinates of the grid's samples (cached per camera)."""
        return _cached_normalized(camera, ("grid", self.axis, self.m), self.points)

    def maps(self, camera: Camera, pose: Pose, exposure_s: float) -> tuple:
        """``cv2.remap`` maps from the grid into the reduced pinhole film.

        Each grid sample looks along its pixel's ray; under motion the ray is that
        of the pose at its line's time (centre of its exposure), carried into the
        reference pose through the ceiling plane (exact for rotation, and for
        translation on the ceiling, where the view of an upward camera lies).
        """
        q = self.q(camera)
        f = self.film
        if camera.motion.still:
            key = ("still", camera.key)
            if key not in self._cache:
                mx = (q[..., 0] * f.fx + f.cx).astype(np.float32)
                my = (q[..., 1] * f.fy + f.cy).astype(np.float32)
                self._cache[key] = (mx, my)
            return self._cache[key]
        n = camera.n_lines
        lines = np.arange(n)
        t_mid = camera.frame_start_s + lines * camera.row_time_s + 0.5 * exposure_s
        t_ref = camera.frame_start_s + 0.5 * (n - 1) * camera.row_time_s + 0.5 * exposure_s
        C, R = camera.motion.poses(pose.position_m, pose.R_world_from_camera, t_mid - t_ref)
        R0 = pose.R_world_from_camera
        C0 = pose.position_m
        d = np.concatenate([q, np.ones(q.shape[:-1] + (1,))], axis=-1)  # grid shape + (3,)
        if self.axis == 0:
            dw = np.einsum("rij,rcj->rci", R, d)
            Cl = C[:, None, :]
        else:
            dw = np.einsum("cij,rcj->rci", R, d)
            Cl = C[None, :, :]
        plane_z = self.plane_z
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (plane_z - Cl[..., 2]) / dw[..., 2]
        s = np.where(np.isfinite(s) & (s > 0), s, 1e6)
        P = Cl + s[..., None] * dw
        pc = (P - C0) @ R0
        with np.errstate(divide="ignore", invalid="ignore"):
            qx, qy = pc[..., 0] / pc[..., 2], pc[..., 1] / pc[..., 2]
        mx = np.nan_to_num(qx * f.fx + f.cx, nan=-1e6).astype(np.float32)
        my = np.nan_to_num(qy * f.fy + f.cy, nan=-1e6).astype(np.float32)
        return mx, my

    def vignetting_full(self, camera: Camera) -> np.ndarray | None:
        """Relative illumination at every pixel (H, W), or None without vignetting (cached per camera)."""
        o = camera.optics
        if not o.has_vignetting:
            return None
        key = ("vigfull", camera.key, o)
        if key not in self._cache:
            self._cache[key] = self.window_vignetting(camera, (0, 0, self.width, self.height))
        return self._cache[key]

    def window_vignetting(self, camera: Camera, window: tuple) -> np.ndarray:
        """Relative illumination at each pixel of a window."""
        x0, y0, x1, y1 = window
        uu, vv = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
        if camera.has_distortion:
            step = 4
            gu = np.arange(x0, x1 + step, step, dtype=float)
            gv = np.arange(y0, y1 + step, step, dtype=float)
            g = np.stack(np.meshgrid(gu, gv), -1)
            q = camera.normalized(g.reshape(-1, 2)).reshape(g.shape)
            q2g = (q ** 2).sum(-1).astype(np.float32)
            mx = ((uu - x0) / step).astype(np.float32)
            my = ((vv - y0) / step).astype(np.float32)
            q2 = cv2.remap(q2g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        else:
            q2 = ((uu - camera.cx) / camera.fx) ** 2 + ((vv - camera.cy) / camera.fy) ** 2
        return vignetting_factor(camera.optics, q2).astype(np.float32)

    def glare(self, direct: np.ndarray, window: tuple, optics: Optics) -> np.ndarray:
        """A window's veiling glare on the grid: its light, spread by the glare Gaussian, times the glare share.

        The light is gathered on a reduced copy of the whole sensor (area
        averaging keeps its total), spread there and brought to the grid; what the
        spread carries past the frame's edge is lost, as on a real sensor.
        """
        W, H = self.width, self.height
        s = W / self.m if self.axis == 0 else H / self.m
        w, h = max(1, int(round(W / s))), max(1, int(round(H / s)))
        canvas = np.zeros((H, W), np.float32)
        x0, y0, x1, y1 = window
        canvas[y0:y1, x0:x1] = direct
        lr = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA)
        sigma = optics.glare_sigma_px / s
        k = 2 * int(math.ceil(5 * sigma)) + 1
        lr = cv2.GaussianBlur(lr, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
        lr *= np.float32(optics.glare_fraction)
        shape = self.shape
        return cv2.resize(lr, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def lowres_film(camera: Camera, pose: Pose, scale: int, exposure_s: float) -> tuple[Camera, Grid]:
    """The reduced pinhole film that covers the frame (distortion and motion included) and the frame's grid."""
    W, H = camera.width, camera.height
    s = max(1, int(scale))
    axis = 0 if camera.rolling_axis == "rows" else 1
    m = max(2, int(math.ceil((W if axis == 0 else H) / s)))
    # The frame's rays: its border (and, under motion, the border as seen from the
    # first and last lines' poses, carried into the reference pose).
    u = np.linspace(-0.5, W - 0.5, 33)
    v = np.linspace(-0.5, H - 0.5, 25)
    border = np.concatenate([np.stack([u, np.full_like(u, -0.5)], 1), np.stack([u, np.full_like(u, H - 0.5)], 1),
                             np.stack([np.full_like(v, -0.5), v], 1), np.stack([np.full_like(v, W - 0.5), v], 1)])
    q = camera.normalized(border)
    qs = [q]
    if not camera.motion.still:
        n = camera.n_lines
        t_ref = camera.frame_start_s + 0.5 * (n - 1) * camera.row_time_s + 0.5 * exposure_s
        ts = np.array([camera.frame_start_s, camera.frame_start_s + (n - 1) * camera.row_time_s + exposure_s])
        _, R = camera.motion.poses(pose.position_m, pose.R_world_from_camera, ts - t_ref)
        R0 = pose.R_world_from_camera
        d = np.concatenate([q, np.ones((len(q), 1))], 1)
        for Rl in R:
            dc = d @ (R0.T @ Rl).T
            qs.append(dc[:, :2] / np.maximum(dc[:, 2:3], 1e-6))
        # Translation moves near surfaces further: allow a margin of 5 % of the field.
    qq = np.concatenate(qs)
    span = np.ptp(qq, axis=0)
    margin = 0.0 if camera.motion.still else 0.05
    lo = qq.min(axis=0) - margin * span
    hi = qq.max(axis=0) + margin * span
    f = camera.fx / s
    pad = 2
    fw = int(math.ceil((hi[0] - lo[0]) * f)) + 2 * pad
    fh = int(math.ceil((hi[1] - lo[1]) * f)) + 2 * pad
    cx = -lo[0] * f - 0.5 + pad
    cy = -lo[1] * f - 0.5 + pad
    film = Camera(fw, fh, f, f, cx, cy, np.zeros(5), camera.exposure_s, camera.row_time_s, camera.frame_start_s,
                  camera.rolling_axis, Optics(), Motion(), None)
    grid = Grid(W, H, axis, m, film)
    return film, grid


def remap_to_grid(lowres: np.ndarray, maps: tuple) -> np.ndarray:
    """Sample a reduced film image on the grid (bilinear; edges repeat)."""
    return cv2.remap(lowres, maps[0], maps[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


#: Sub-pixels per side with which the reference path resamples a pinhole render onto a distorted frame.
REFERENCE_SUBPIXELS = 3


@dataclass
class PinholeFull:
    """A full-resolution pinhole film covering a (distorted) frame, and the resampling onto it.

    Each distorted pixel averages the pinhole image at ``REFERENCE_SUBPIXELS**2``
    points spread over its area, so a pixel gathers what its area sees even where
    the lens compresses the image several pinhole pixels into one.
    """

    film: Camera
    camera: Camera
    maps: tuple | None

    def resample(self, img: np.ndarray) -> np.ndarray:
        if self.maps is None:
            return img
        n = REFERENCE_SUBPIXELS
        sub = cv2.remap(img, self.maps[0], self.maps[1], interpolation=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        H, W = self.camera.height, self.camera.width
        return sub.reshape(H, n, W, n).mean(axis=(1, 3)).astype(np.float32)


_PIN_CACHE: dict = {}


def to_pinhole_full(camera: Camera) -> PinholeFull:
    """The pinhole film that covers every ray of ``camera``'s frame at full resolution.

    Without distortion it is the camera itself. With distortion (barrel or
    pincushion) it is larger or offset, with its own principal point, so that
    every pixel of the distorted frame finds its ray on it.
    """
    if not camera.has_distortion:
        film = camera.replace(optics=Optics(), motion=Motion())
        return PinholeFull(film, camera, None)
    key = camera.key
    if key in _PIN_CACHE:
        return _PIN_CACHE[key]
    W, H = camera.width, camera.height
    n = REFERENCE_SUBPIXELS
    offs = (np.arange(n) + 0.5) / n - 0.5
    us = (np.arange(W)[:, None] + offs[None, :]).ravel()
    vs = (np.arange(H)[:, None] + offs[None, :]).ravel()
    uu, vv = np.meshgrid(us, vs)
    q = camera.normalized(np.stack([uu.ravel(), vv.ravel()], 1))
    lo, hi = q.min(axis=0), q.max(axis=0)
    f = camera.fx
    pad = 2
    fw = int(math.ceil((hi[0] - lo[0]) * f)) + 2 * pad
    fh = int(math.ceil((hi[1] - lo[1]) * f)) + 2 * pad
    cx = -lo[0] * f + pad
    cy = -lo[1] * f + pad
    film = Camera(fw, fh, f, f, cx, cy, np.zeros(5), camera.exposure_s, camera.row_time_s, camera.frame_start_s,
                  camera.rolling_axis, Optics(), Motion(), None)
    mx = (q[:, 0] * f + cx).reshape(H * n, W * n).astype(np.float32)
    my = (q[:, 1] * f + cy).reshape(H * n, W * n).astype(np.float32)
    out = PinholeFull(film, camera, (mx, my))
    if len(_PIN_CACHE) > 4:
        _PIN_CACHE.clear()
    _PIN_CACHE[key] = out
    return out


__all__ = ["Grid", "lowres_film", "remap_to_grid", "PinholeFull", "to_pinhole_full"]
