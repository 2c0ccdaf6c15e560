"""The camera's direct view of a luminaire face, ray by ray (docs/design.md section 16).

Each pixel of a luminaire's window is covered by a regular grid of
``supersample x supersample`` rays through the (distorted) lens; each ray is
intersected with the face's plane, and the face's shape, emission profile and
angular pattern (:mod:`vlp_sim.sim.luminaire`) and the scene's occluders decide
what it carries. The pixel's value is the mean over its rays: the box-filtered
radiance, as Mitsuba's ``box`` film filter gives it, without Monte Carlo noise.
Under camera motion each readout line uses the pose at its own time, averaged
over instants within its exposure (:mod:`vlp_sim.sim.motion`).

Everything here is geometry in NumPy; a test compares it with Mitsuba's own
render of the same face.
"""
from __future__ import annotations

import math

import numpy as np

from .camera import Camera, Pose
from .luminaire import angular_factor, face_axes, face_radiance, normalised_radius

#: Spacing (px) of the grid on which distorted pixel positions are undistorted exactly;
#: ray directions in between are interpolated bilinearly (the lens map is smooth).
_UNDISTORT_STEP = 4.0


def segment_blocked(origin: np.ndarray, dirs: np.ndarray, t_max: np.ndarray, occluders) -> np.ndarray:
    """Whether the segments ``origin + t dirs``, ``0 < t < t_max``, pass through an occluder.

    Parameters
    ----------
    origin : (3,) or (N, 3) array
        Segment starts (m).
    dirs : (N, 3) array
        Directions (any length; ``t`` is measured in their units).
    t_max : (N,) array
        Segment ends.
    occluders : sequence of Occluder
    """
    D = np.asarray(dirs, float)
    O = np.broadcast_to(np.asarray(origin, float), D.shape)
    blocked = np.zeros(D.shape[0], bool)
    eps = 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        for occ in occluders:
            lo, hi = occ.lo, occ.hi
            if occ.kind == "box":
                t1 = (lo - O) / D
                t2 = (hi - O) / D
                t_in = np.nanmax(np.minimum(t1, t2), axis=1)
                t_out = np.nanmin(np.maximum(t1, t2), axis=1)
            else:
                cx, cy = occ.center_m[0], occ.center_m[1]
                r = 0.5 * occ.size_m[0]
                ox, oy = O[:, 0] - cx, O[:, 1] - cy
                a = D[:, 0] ** 2 + D[:, 1] ** 2
                b = 2 * (ox * D[:, 0] + oy * D[:, 1])
                c = ox * ox + oy * oy - r * r
                disc = b * b - 4 * a * c
                sq = np.sqrt(np.maximum(disc, 0.0))
                ta = np.where(a > 0, (-b - sq) / (2 * a), -np.inf)
                tb = np.where(a > 0, (-b + sq) / (2 * a), np.inf)
                # A vertical ray inside the circle runs along the pillar: inside for all t.
                inside_vertical = (a <= 0) & (c < 0)
                miss = ((a > 0) & (disc < 0)) | ((a <= 0) & (c >= 0))
                tz1 = (lo[2] - O[:, 2]) / D[:, 2]
                tz2 = (hi[2] - O[:, 2]) / D[:, 2]
                tz_in = np.minimum(tz1, tz2)
                tz_out = np.maximum(tz1, tz2)
                flat = D[:, 2] == 0
                tz_in = np.where(flat, np.where((O[:, 2] > lo[2]) & (O[:, 2] < hi[2]), -np.inf, np.inf), tz_in)
                tz_out = np.where(flat, np.where((O[:, 2] > lo[2]) & (O[:, 2] < hi[2]), np.inf, -np.inf), tz_out)
                ta = np.where(inside_vertical, -np.inf, ta)
                tb = np.where(inside_vertical, np.inf, tb)
                t_in = np.maximum(ta, tz_in)
                t_out = np.where(miss, -np.inf, np.minimum(tb, tz_out))
            blocked |= (t_out > np.maximum(t_in, eps)) & (np.maximum(t_in, eps) < t_max)
    return blocked


def _relevant_occluders(occluders, C: np.ndarray, pts: np.ndarray) -> list:
    """Occluders whose box meets the box spanned by the camera centre(s) and the face points."""
    allp = np.concatenate([np.atleast_2d(C), pts])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return [o for o in occluders if np.all(o.hi >= lo) and np.all(o.lo <= hi)]


def _points_normalized(camera: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions (N, 3) of pixel positions ``u``, ``v`` (px)."""
    if not camera.has_distortion:
        xn = (u - camera.cx) / camera.fx
        yn = (v - camera.cy) / camera.fy
    else:
        # Exact on a coarse grid over the points' box, bilinear in between (the lens map is smooth).
        step = _UNDISTORT_STEP
        gu = np.arange(u.min(), u.max() + 2 * step, step)
        gv = np.arange(v.min(), v.max() + 2 * step, step)
        gg = np.stack(np.meshgrid(gu, gv), axis=-1).reshape(-1, 2)
        q = camera.normalized(gg).reshape(gv.size, gu.size, 2)
        fu = (u - gu[0]) / step
        fv = (v - gv[0]) / step
        iu = np.clip(np.floor(fu).astype(int), 0, gu.size - 2)
        iv = np.clip(np.floor(fv).astype(int), 0, gv.size - 2)
        au = (fu - iu)[:, None]
        av = (fv - iv)[:, None]
        qq = ((1 - av) * ((1 - au) * q[iv, iu] + au * q[iv, iu + 1])
              + av * ((1 - au) * q[iv + 1, iu] + au * q[iv + 1, iu + 1]))
        xn, yn = qq[:, 0], qq[:, 1]
    return np.stack([xn, yn, np.ones_like(xn)], axis=1)


class _Face:
    """Evaluates rays against one luminaire face (and the occluders in front of it)."""

    def __init__(self, led, camera: Camera, pose: Pose, window: tuple, occluders, exposure_s, exposure_samples,
                 coverage_only: bool):
        self.led = led
        self.lum = led.luminaire
        self.A, self.B = led.half_sizes_m
        self.e1, self.e2, self.n = face_axes(self.lum)
        self.L = np.asarray(led.position_m, float)
        self.camera = camera
        self.coverage_only = coverage_only
        motion = camera.motion
        self.moving = not motion.still
        T = camera.exposure_s if exposure_s is None else float(exposure_s)
        x0, y0, x1, y1 = window
        if self.moving:
            self.line0 = y0 if camera.rolling_axis == "rows" else x0
            lines = np.arange(y0, y1) if camera.rolling_axis == "rows" else np.arange(x0, x1)
            t_ref = camera.frame_start_s + 0.5 * (camera.n_lines - 1) * camera.row_time_s + 0.5 * T
            starts = camera.frame_start_s + lines * camera.row_time_s
            n_t = max(1, int(exposure_samples))
            self.samples = [motion.poses(pose.position_m, pose.R_world_from_camera,
                                         starts + (j + 0.5) / n_t * T - t_ref) for j in range(n_t)]
        else:
            self.samples = [(pose.position_m[None, :], pose.R_world_from_camera[None])]
        centres = np.concatenate([c for c, _ in self.samples])
        self.occluders = _relevant_occluders(occluders, centres, led.outline(16)) if occluders else []

    def values(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Radiance (relative, without the level) or coverage of rays through pixel positions (u, v)."""
        dc = _points_normalized(self.camera, u, v)
        acc = np.zeros(u.size)
        lum = self.lum
        for C, R in self.samples:
            if self.moving:
                line = np.rint(v if self.camera.rolling_axis == "rows" else u).astype(int) - self.line0
                line = np.clip(line, 0, R.shape[0] - 1)
                dw = np.einsum("nij,nj->ni", R[line], dc)
                Cp = C[line]
            else:
                dw = dc @ R[0].T
                Cp = np.broadcast_to(C[0], dw.shape)
            dn = dw @ self.n
            with np.errstate(divide="ignore", invalid="ignore"):
                s = ((self.L - Cp) @ self.n) / dn
            ok = (dn < 0) & (s > 0)
            rel = Cp + s[:, None] * dw - self.L
            a = rel @ self.e1
            b = rel @ self.e2
            if self.coverage_only:
                rho = normalised_radius(lum, a, b, self.A, self.B)
                val = (rho <= 1.0) & ((rho >= lum.inner_ratio) if lum.shape == "ring" else True)
                val = val.astype(float)
            else:
                val = face_radiance(lum, a, b, self.A, self.B)
                if not lum.is_default_disc:
                    val = val * angular_factor(lum, -dn / np.linalg.norm(dw, axis=1))
            val = np.where(ok, val, 0.0)
            if self.occluders:
                hit = np.flatnonzero(val > 0)
                if hit.size:
                    blocked = segment_blocked(Cp[hit], dw[hit], s[hit], self.occluders)
                    val[hit[blocked]] = 0.0
            acc += val
        return acc / len(self.samples)


def face_bbox_px(led, camera: Camera, pose: Pose) -> tuple | None:
    """Bounding box ``(u0, v0, u1, v1)`` (px) of a face's image at ``pose`` (None when behind the camera
    or beyond the field the lens maps)."""
    rim = led.outline(72)
    pc = camera.to_camera(rim, pose)
    if np.any(pc[:, 2] <= 1e-6):
        return None
    q = pc[:, :2] / pc[:, 2:3]
    if camera.has_distortion and np.max(np.sum(q * q, axis=1)) > camera_field_limit(camera):
        return None
    uv = camera.project(rim, pose)
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


_FIELD_CACHE: dict = {}


def camera_field_limit(camera: Camera) -> float:
    key = camera.key
    if key not in _FIELD_CACHE:
        if len(_FIELD_CACHE) > 16:
            _FIELD_CACHE.clear()
        _FIELD_CACHE[key] = camera.field_limit_q2()
    return _FIELD_CACHE[key]


def rasterize(led, camera: Camera, pose: Pose, window: tuple, *, supersample: int = 4, occluders=(),
              exposure_s: float | None = None, exposure_samples: int = 1, coverage_only: bool = False,
              profile_radiance: bool = True, face_box: tuple | None = None) -> np.ndarray:
    """The direct image of one luminaire face in a window.

    Pixels are first evaluated with one ray at their centre; those within one
    pixel of a change (the face's outline, a ring's hole, an occluder's edge) get
    ``supersample**2`` rays on a regular grid, the others keep the centre ray
    (the profile and the angular pattern are smooth over a pixel). A face under
    four pixels across is supersampled everywhere.

    Parameters
    ----------
    led : Led
        The luminaire (position, size, luminaire description, radiance).
    camera : Camera
        The camera (intrinsics, distortion, timing, motion).
    pose : Pose
        Pose at the frame's reference time.
    window : (x0, y0, x1, y1)
        Pixels to fill (half-open).
    supersample : int
        Rays per pixel side.
    occluders : sequence of Occluder
        Obstacles between camera and face.
    exposure_s : float, optional
        Exposure (s) for motion within a line's exposure (default the camera's).
    exposure_samples : int
        Instants per exposure under motion.
    coverage_only : bool
        Return the fraction of each pixel covered by the (unoccluded) face instead
        of its radiance.
    profile_radiance : bool
        Include the radiance level (``led.radiance``, dimming); False gives the
        relative profile.
    face_box : (u0, v0, u1, v1), optional
        The face's image box (px) if known (default: projected here at ``pose``;
        under motion pass the union over the frame).

    Returns
    -------
    (y1 - y0, x1 - x0) float32 array
        Radiance (scene units), or coverage in [0, 1].
    """
    x0, y0, x1, y1 = (int(v) for v in window)
    out = np.zeros((y1 - y0, x1 - x0), np.float32)
    if x1 <= x0 or y1 <= y0:
        return out
    bb = face_box if face_box is not None else face_bbox_px(led, camera, pose)
    if bb is None:
        return out
    # Only the face's own box (plus a pixel) can hold light.
    bx0, by0 = max(x0, int(math.floor(bb[0])) - 2), max(y0, int(math.floor(bb[1])) - 2)
    bx1, by1 = min(x1, int(math.ceil(bb[2])) + 3), min(y1, int(math.ceil(bb[3])) + 3)
    if bx1 <= bx0 or by1 <= by0:
        return out
    face = _Face(led, camera, pose, (x0, y0, x1, y1), occluders, exposure_s, exposure_samples, coverage_only)
    h, w = by1 - by0, bx1 - bx0
    vv, uu = np.mgrid[by0:by1, bx0:bx1]
    centre = face.values(uu.ravel().astype(float), vv.ravel().astype(float)).reshape(h, w)
    n = int(supersample)
    small = min(bb[2] - bb[0], bb[3] - bb[1]) < 4.0
    thin = led.luminaire.shape == "ring" and (1 - led.luminaire.inner_ratio) * 0.5 * min(
        bb[2] - bb[0], bb[3] - bb[1]) < 3.0
    if n > 1:
        if small or thin:
            edge = np.ones((h, w), bool)
        else:
            # A pixel is near a change when its centre's value differs from a neighbour's
            # in kind (lit / dark): the outline, a hole or an occluder passes through it.
            lit = centre > 0
            pad = np.pad(lit, 1, mode="edge")
            nb_any = np.zeros_like(lit)
            nb_all = np.ones_like(lit)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    sh = pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
                    nb_any |= sh
                    nb_all &= sh
            edge = nb_any & ~nb_all
        iy, ix = np.nonzero(edge)
        if iy.size:
            offs = (np.arange(n) + 0.5) / n - 0.5
            su = (ix[:, None, None] + bx0 + offs[None, None, :]) + 0.0 * offs[None, :, None]
            sv = (iy[:, None, None] + by0 + offs[None, :, None]) + 0.0 * offs[None, None, :]
            vals = face.values(su.ravel(), sv.ravel()).reshape(iy.size, n * n).mean(axis=1)
            centre[iy, ix] = vals
    out[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] = centre
    if not coverage_only and profile_radiance:
        out *= np.float32(led.radiance * led.luminaire.dimming)
    return out


def exposure_samples_for(camera: Camera, depth_m: float, exposure_s: float | None = None) -> int:
    """Instants per exposure so that the image moves under a quarter pixel between them."""
    m = camera.motion
    if m.still:
        return 1
    if m.exposure_samples:
        return m.exposure_samples
    T = camera.exposure_s if exposure_s is None else exposure_s
    half_diag = 0.5 * math.hypot(camera.width, camera.height)
    px = m.image_speed_px_s(camera.fx, depth_m, half_diag) * T
    return int(min(64, max(1, math.ceil(px / 0.25))))


__all__ = ["rasterize", "segment_blocked", "face_bbox_px", "camera_field_limit", "exposure_samples_for"]
