"""Batch solving: the exact two-LED solver over arrays of observations, vectorised with NumPy.

:func:`solve_exact_batch` takes N rows of two identified LEDs (IDs and pixel
centres) and returns N fixes as arrays (:class:`BatchFixes`), computing what
:func:`vlp_sim.vlp.solver.solve_pose` computes with ``method="exact"`` for each
row: the same checks in the same order with the same one-line reasons, the
same quadratic and root choice, the same residual. Results agree with the
one-at-a-time solver to 1e-12 (m, deg, px), not bitwise: NumPy's ``arctan2``
and ``hypot`` differ from the ``math`` module's in the last bit for a few % of
inputs, and with lens distortion the residual is projected here in closed form
where the scalar solver goes through ``cv2.Rodrigues`` / ``cv2.projectPoints``.
A row whose arithmetic leaves the common path (a zero baseline after levelling,
overflow) is handed to the scalar solver, so its reason is the scalar's too.

:func:`solve_pose_batch` takes the same rows as lists of observations (what
``solve_pose`` takes) and returns :class:`~vlp_sim.vlp.solver.Fix` objects:
rows of two LEDs for the exact solver go through :func:`solve_exact_batch`,
every other row through ``solve_pose``.

Failed rows carry NaN in the numeric arrays and their reason in ``reason``; an
ok row never holds a NaN.

Why this module is long (~650 lines): it restates ``solve_pose``'s exact path
check by check (parsing, gravity, undistortion, levelling, the quadratic, the
root choice, the residual) over arrays. Keep it in step with vlp/solver.py;
``tests/test_solver_batch.py`` compares the two on random and hostile rows.

Length: the vectorised solver repeats every check of the scalar one, in the same
order and with the same reasons, so that the two can be read side by side;
splitting it would part the checks from the arithmetic they guard.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import cv2
import numpy as np

from ..sim.camera import Camera
from .solver import METHODS, MIN_SEPARATION_PX, Fix, check_solver_args, solve_pose

__all__ = ["BatchFixes", "solve_exact_batch", "solve_pose_batch"]

# The scalar solver's constants (vlp/solver.py): the same values, restated because
# their names there are private to that module.
_MIN_RAY_Z = 1e-3
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)
_RAD2DEG = 180.0 / math.pi


class BatchFixes:
    """N fixes as arrays (row i is what ``solve_pose`` returns for row i of the input).

    Attributes
    ----------
    ok : (N,) bool
    position_m : (N, 3) float
        Camera centre (m); NaN in failed rows.
    yaw_deg : (N,) float
        In [0, 360); NaN in failed rows.
    residual_px : (N,) float
        RMS reprojection residual (px); NaN in failed rows.
    roll_deg, pitch_deg : (N,) float
        The gravity input of each row (deg); NaN where none was given.
    reason : (N,) object
        One line per failed row; ``""`` where ok.
    method : (N,) object
        ``"exact"``, or the requested method where the observations or the
        gravity input were refused (as ``solve_pose`` reports it).
    leds_used : list of tuple
        IDs of the LEDs each fix used (empty where the observations were refused).
    """

    def __init__(self, ok, position_m, yaw_deg, residual_px, roll_deg, pitch_deg, reasons: dict,
                 methods: dict, id_rows, refused, used: dict | None = None):
        self.ok, self.position_m, self.yaw_deg, self.residual_px = ok, position_m, yaw_deg, residual_px
        self.roll_deg, self.pitch_deg = roll_deg, pitch_deg
        # Failures are rare: their reasons and methods are kept sparse, by row.
        self._reasons, self._methods, self._id_rows, self._refused = reasons, methods, id_rows, refused
        self._used = used or {}

    def __len__(self) -> int:
        return int(self.ok.shape[0])

    @property
    def reason(self) -> np.ndarray:
        out = np.full(len(self), "", dtype=object)
        for i, r in self._reasons.items():
            out[i] = r
        return out

    @property
    def method(self) -> np.ndarray:
        out = np.full(len(self), "exact", dtype=object)
        for i, m in self._methods.items():
            out[i] = m
        return out

    def used(self, i: int) -> tuple:
        """IDs of the LEDs row ``i`` used."""
        if i in self._used:
            return self._used[i]
        return () if self._refused[i] else tuple(_plain(x) for x in self._id_rows[i])

    @property
    def leds_used(self) -> list:
        return [self.used(i) for i in range(len(self))]

    def fix(self, i: int) -> Fix:
        """Row ``i`` as a :class:`~vlp_sim.vlp.solver.Fix`."""
        i = int(i)
        if not self.ok[i]:
            return Fix.failed(self._reasons.get(i, ""), self._methods.get(i, "exact"), self.used(i))
        r, p = float(self.roll_deg[i]), float(self.pitch_deg[i])
        return Fix("ok", self.position_m[i], float(self.yaw_deg[i]), float(self.residual_px[i]), self.used(i),
                   "exact", "", None if math.isnan(r) else r, None if math.isnan(p) else p)

    def fixes(self) -> list:
        """Every row as a :class:`~vlp_sim.vlp.solver.Fix`."""
        return [self.fix(i) for i in range(len(self))]


#: Rows solved per NumPy pass: small enough that every temporary stays in cache.
CHUNK_ROWS = 8192


def _plain(i):
    return int(i) if isinstance(i, np.integer) else i


def _map_entry(lid, led_map):
    """(x, y, z) of ``lid`` or the scalar solver's reason (``_parse`` in vlp/solver.py)."""
    try:
        known = lid in led_map
    except TypeError:
        known = False
    if not known:
        return f"LED {lid!r} is not in the LED map"
    try:
        entry = led_map[lid]
        try:
            x, y, z = entry
            x, y, z = float(x), float(y), float(z)
        except (TypeError, ValueError):
            x, y, z = (float(t) for t in np.asarray(entry, float).reshape(3))
    except (TypeError, ValueError):
        return f"LED {lid!r}: map position is not three numbers"
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return f"LED {lid!r}: non-finite map position"
    return (x, y, z)


def _gravity_rows(gravity, n):
    """Per-row (roll_deg, pitch_deg) arrays (NaN where unusable) and the scalar solver's reasons."""
    roll = np.full(n, np.nan)
    pitch = np.full(n, np.nan)
    reasons = [None] * n
    if gravity is None:
        return roll, pitch, reasons, False
    try:
        a = np.asarray(gravity, dtype=float)
    except (TypeError, ValueError):
        raise TypeError("solve_exact_batch: gravity must be None, (roll_deg, pitch_deg) or an (N, 2) array") from None
    if a.shape == (2,):
        a = np.broadcast_to(a, (n, 2))
    elif a.shape != (n, 2):
        raise ValueError(f"solve_exact_batch: gravity must have shape (2,) or ({n}, 2), got {a.shape}")
    roll[:], pitch[:] = a[:, 0], a[:, 1]
    bad = ~(np.isfinite(roll) & np.isfinite(pitch))
    for i in np.flatnonzero(bad):
        reasons[i] = "gravity roll/pitch not finite"
    up = ~bad & ((np.abs(roll) >= 90.0) | (np.abs(pitch) >= 90.0))
    for i in np.flatnonzero(up):
        reasons[i] = f"gravity roll {roll[i]:g} / pitch {pitch[i]:g} deg: camera would not look upwards"
    roll[bad | up] = np.nan
    pitch[bad | up] = np.nan
    return roll, pitch, reasons, True


def solve_exact_batch(ids, pixels, led_map: Mapping[Any, Sequence[float]], camera: Camera, gravity=None,
                      method: str = "exact") -> BatchFixes:
    """The exact two-LED solver on N rows at once.

    Parameters
    ----------
    ids : (N, 2) array-like
        LED IDs of each row (keys of ``led_map``).
    pixels : (N, 2, 2) array-like
        Pixel centres ``[[u1, v1], [u2, v2]]`` of each row (px, OpenCV convention,
        distorted as the camera sees them).
    led_map : mapping
        LED ID -> LED centre ``(x, y, z)`` (m).
    camera : Camera
        Intrinsics and distortion.
    gravity : None, (roll_deg, pitch_deg) or (N, 2) array-like
        IMU tilt (deg): none, one for every row, or one per row. A row's
        non-finite or beyond-90-deg value fails that row as ``solve_pose`` does.
    method : {"exact", "auto"}
        Reported as the fix's method where the observations are refused (as
        ``solve_pose`` does); two LEDs always use the exact solver.

    Returns
    -------
    BatchFixes
        What ``solve_pose(row, led_map, camera, method, gravity_row)`` returns for
        each row, to 1e-12 (see the module notes).

    Raises
    ------
    TypeError, ValueError
        Arrays of the wrong shape, a method other than exact/auto, a led_map that
        is not a mapping or a camera that is not a Camera.
    """
    if method not in ("exact", "auto"):
        raise ValueError(f"solve_exact_batch: method must be 'exact' or 'auto', got {method!r}")
    check_solver_args(led_map, camera, "solve_exact_batch")
    ids = np.asarray(ids, dtype=object) if not isinstance(ids, np.ndarray) else ids
    if ids.ndim != 2 or ids.shape[1] != 2:
        raise ValueError(f"solve_exact_batch: ids must have shape (N, 2), got {ids.shape}")
    try:
        px = np.asarray(pixels, dtype=float)
    except (TypeError, ValueError):
        raise TypeError("solve_exact_batch: pixels must be numbers of shape (N, 2, 2)") from None
    n = ids.shape[0]
    if px.shape != (n, 2, 2):
        raise ValueError(f"solve_exact_batch: pixels must have shape ({n}, 2, 2), got {px.shape}")
    roll_in, pitch_in, g_reasons, any_g = _gravity_rows(gravity, n)
    lookup = _Lookup(led_map, ids)
    ok = np.zeros(n, bool)
    pos = np.full((n, 3), np.nan)
    yaw = np.full(n, np.nan)
    res = np.full(n, np.nan)
    roll_out = np.full(n, np.nan)
    pitch_out = np.full(n, np.nan)
    refused = np.zeros(n, bool)
    reasons: dict = {}
    methods: dict = {}
    fallback = []
    with np.errstate(all="ignore"):
        for a in range(0, n, CHUNK_ROWS):
            b = min(n, a + CHUNK_ROWS)
            g = (roll_in[a:b], pitch_in[a:b], g_reasons[a:b], any_g)
            _solve_chunk(a, ids[a:b], px[a:b], lookup, camera, g, method, ok, pos, yaw, res, roll_out, pitch_out,
                         refused, reasons, methods, fallback)
    id_rows = _IdRows(ids)
    result = BatchFixes(ok, pos, yaw, res, roll_out, pitch_out, reasons, methods, id_rows, refused)
    for i in fallback:
        _fill_scalar(result, i, id_rows[i], px[i], led_map, camera, method,
                     None if math.isnan(roll_in[i]) else (float(roll_in[i]), float(pitch_in[i])))
    return result


class _IdRows:
    """Row i of the ID array as a list, made when asked (an ok batch never asks for most rows)."""

    def __init__(self, ids):
        self._ids = ids

    def __getitem__(self, i):
        return self._ids[i].tolist()


def _solve_chunk(off, ids, px, lookup, camera, g, method, ok_out, pos_out, yaw_out, res_out, roll_o, pitch_o,
                 refused_out, reasons_out, methods_out, fallback_out) -> None:
    """Solve rows ``off .. off + len(ids)``; write into the ``*_out`` arrays and dicts."""
    n = ids.shape[0]
    reasons: dict = {}
    fallback = np.zeros(n, bool)

    # -- observations (the scalar _parse, check by check, in its order)
    u1, v1, u2, v2 = np.ascontiguousarray(px.reshape(n, 4).T)
    finite_px = np.stack([np.isfinite(u1) & np.isfinite(v1), np.isfinite(u2) & np.isfinite(v2)], axis=1)
    (P1x, P1y, P1z, P2x, P2y, P2z), map_bad, same = lookup(ids)
    # First failing check of each row, as _parse meets them: LED 1's pixel, LED 1 in
    # the map, LED 2's pixel, LED 2 in the map, LED 2 = LED 1.
    bad = ~finite_px[:, 0] | (map_bad[:, 0] != 0) | ~finite_px[:, 1] | (map_bad[:, 1] != 0) | same
    id_rows = _IdRows(ids)
    for i in np.flatnonzero(bad):
        a, b = (_plain(x) for x in id_rows[i])
        reasons[i] = _parse_reason(i, a, b, px, finite_px, map_bad, same, lookup.led_map)
    du, dv = u1 - u2, v1 - v2
    # sqrt(du^2 + dv^2): NumPy's hypot costs 10x more and differs from math.hypot as much.
    close = ~bad & (np.sqrt(du * du + dv * dv) < MIN_SEPARATION_PX)
    for i in np.flatnonzero(close):
        a, b = (_plain(x) for x in id_rows[i])
        reasons[i] = f"images of LEDs {a!r} and {b!r} coincide (< {MIN_SEPARATION_PX:g} px apart)"
    refused = bad | close
    live = ~refused

    # -- gravity
    roll_in, pitch_in, g_reasons, any_g = g
    if any_g:
        for i in np.flatnonzero(live):
            if g_reasons[i] is not None:
                reasons[i] = g_reasons[i]
                live[i] = False
    tilted = np.isfinite(roll_in)
    rr = np.radians(np.where(tilted, roll_in, 0.0))
    pr = np.radians(np.where(tilted, pitch_in, 0.0))
    roll_out = np.where(tilted, np.degrees(rr), np.nan)
    pitch_out = np.where(tilted, np.degrees(pr), np.nan)

    def fail(mask, text):
        for i in np.flatnonzero(mask):
            reasons[i] = text
        live[mask] = False

    # -- normalised rays
    has_dist = camera.has_distortion
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    if has_dist:
        q = np.full((n, 2, 2), np.nan)
        if live.any():
            pts = np.ascontiguousarray(px[live].reshape(-1, 1, 2))
            q[live] = cv2.undistortPoints(pts, camera.K, camera.dist, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2, 2)
        fail(live & ~np.isfinite(q).all(axis=(1, 2)), "undistortion of the pixel centres did not converge")
        q1x, q1y, q2x, q2y = q[:, 0, 0].copy(), q[:, 0, 1].copy(), q[:, 1, 0].copy(), q[:, 1, 1].copy()
    else:
        q1x, q1y = (u1 - cx) / fx, (v1 - cy) / fy
        q2x, q2y = (u2 - cx) / fx, (v2 - cy) / fy

    # -- levelling by gravity: T = Rx(roll) Ry(pitch) (camera.tilt_matrix), rows of T
    T = None
    if any_g:
        ca, sa, cb, sb = np.cos(rr), np.sin(rr), np.cos(pr), np.sin(pr)
        zero = np.zeros(n)
        T = ((cb, zero, sb), (sa * sb, ca, -sa * cb), (-ca * sb, sa, ca * cb))
        (a_, b_, c_), (d_, e_, f_), (g_, h_, i_) = T
        z1 = g_ * q1x + h_ * q1y + i_
        z2 = g_ * q2x + h_ * q2y + i_
        fail(live & tilted & ((z1 < _MIN_RAY_Z) | (z2 < _MIN_RAY_Z)),
             "a ray points at or below the horizon once levelled by the gravity input")
        l1x, l1y = (a_ * q1x + b_ * q1y + c_) / z1, (d_ * q1x + e_ * q1y + f_) / z1
        l2x, l2y = (a_ * q2x + b_ * q2y + c_) / z2, (d_ * q2x + e_ * q2y + f_) / z2
        q1x, q1y = np.where(tilted, l1x, q1x), np.where(tilted, l1y, q1y)
        q2x, q2y = np.where(tilted, l2x, q2x), np.where(tilted, l2y, q2y)

    # -- the quadratic (_exact_pair_candidates)
    dZ = P2z - P1z
    ax, ay = q1x - q2x, q1y - q2y
    bx, by = dZ * q2x, dZ * q2y
    wx, wy = P1x - P2x, P1y - P2y
    D2 = wx * wx + wy * wy
    A = ax * ax + ay * ay
    B = ax * bx + ay * by
    Cq = bx * bx + by * by - D2
    disc = B * B - A * Cq
    # Off the common path (the scalar solver would divide by zero or meet inf): let it answer.
    odd = live & ~(np.isfinite(A) & (A > 0.0) & np.isfinite(B) & np.isfinite(Cq) & np.isfinite(disc))
    fallback |= odd
    live &= ~odd
    neg = disc < 0.0
    tol = -1e-12 * np.maximum(np.maximum(B * B, np.abs(A * Cq)), 1e-300)
    fail(live & neg & (disc < tol), "no real height solves the two-LED quadratic: image separation "
                                    "inconsistent with the LED map")
    sq = np.sqrt(np.where(neg, 0.0, disc))
    s = B + np.copysign(sq, B)
    zero_s = live & (s == 0.0)
    fallback |= zero_s   # a double root at h1 = 0: rare enough for the scalar path
    live &= ~zero_s
    h_eq = np.sqrt(D2 / A)

    def candidate(h1, sel=None):
        """Pose (C, yaw), cos/sin of yaw and residual of root h1 (rows ``sel``, default all)."""
        g_ = (lambda a: a) if sel is None else (lambda a: a[sel])
        dz_, a1x, a1y, a2x, a2y = g_(dZ), g_(q1x), g_(q1y), g_(q2x), g_(q2y)
        w_x, w_y = g_(wx), g_(wy)
        p = tuple(g_(t) for t in (P1x, P1y, P1z, P2x, P2y, P2z))
        h2 = h1 + dz_
        vx, vy = h1 * a1x - h2 * a2x, h1 * a1y - h2 * a2y
        sy, cy_ = vx * w_y - vy * w_x, vx * w_x + vy * w_y
        yaw = np.arctan2(sy, cy_)
        # cos and sin of yaw = atan2(sy, cy) without evaluating them (a zero vector goes
        # to the scalar solver).
        r = np.sqrt(sy * sy + cy_ * cy_)
        c, s_ = cy_ / r, sy / r
        Cx = 0.5 * ((p[0] - h1 * (c * a1x - s_ * a1y)) + (p[3] - h2 * (c * a2x - s_ * a2y)))
        Cy = 0.5 * ((p[1] - h1 * (s_ * a1x + c * a1y)) + (p[4] - h2 * (s_ * a2x + c * a2y)))
        Cz = p[2] - h1
        Tsel = None if T is None else tuple(tuple(g_(t) for t in row) for row in T)
        res = _residual(Cx, Cy, Cz, c, s_, Tsel, p, tuple(g_(t) for t in (u1, v1, u2, v2)), camera, has_dist)
        return (Cx, Cy, Cz), yaw, res, ~(r > 0.0)

    h_a, h_b = s / A, Cq / s
    ka = (h_a > 0.0) & (h_a + dZ > 0.0) & np.isfinite(h_a)
    kb = (h_b > 0.0) & (h_b + dZ > 0.0) & np.isfinite(h_b)
    fail(live & ~ka & ~kb, "no root with both LEDs above the camera: geometry impossible")
    # The scalar solver sorts the kept roots by |h1 - equal-height estimate| (stable),
    # keeps the first, and takes the second only when its residual is lower by 1e-9 px.
    b_first = kb & (~ka | (np.abs(h_b - h_eq) < np.abs(h_a - h_eq)))
    (Cx, Cy, Cz), yaw, res, zero_v = candidate(np.where(b_first, h_b, h_a))
    both = np.flatnonzero(live & ka & kb)
    if both.size:
        h2nd = np.where(b_first[both], h_a[both], h_b[both])
        (Cx2, Cy2, Cz2), yaw2, res2, zero2 = candidate(h2nd, both)
        zero_v[both] |= zero2
        better = res2 < res[both] - 1e-9
        rows = both[better]
        Cx[rows], Cy[rows], Cz[rows] = Cx2[better], Cy2[better], Cz2[better]
        yaw[rows], res[rows] = yaw2[better], res2[better]
    zero_v &= live
    fallback |= zero_v
    live &= ~zero_v
    fail(live & ~np.isfinite(res), "an LED would lie behind the camera under the level-model solution")
    yaw_deg = yaw * _RAD2DEG
    fail(live & ~(np.isfinite(Cx) & np.isfinite(Cy) & np.isfinite(Cz) & np.isfinite(yaw_deg) & np.isfinite(res)),
         "solution not finite (degenerate geometry)")
    # yaw_deg % 360 for yaw_deg in [-180, 180] (atan2's range), as Python's float modulo gives it.
    yaw_deg = np.where(yaw_deg < 0.0, yaw_deg + 360.0, yaw_deg)
    yaw_deg[yaw_deg >= 360.0] = 0.0

    ok = live
    sl = slice(off, off + n)
    ok_out[sl] = ok
    pos_out[sl, 0], pos_out[sl, 1], pos_out[sl, 2] = Cx, Cy, Cz
    yaw_out[sl], res_out[sl] = yaw_deg, res
    failed = np.flatnonzero(~ok) + off
    pos_out[failed] = np.nan
    yaw_out[failed] = np.nan
    res_out[failed] = np.nan
    roll_o[sl], pitch_o[sl] = roll_out, pitch_out
    refused_out[sl] = refused
    for i, r in reasons.items():
        reasons_out[off + i] = r
    for i in np.flatnonzero(refused):
        methods_out[off + i] = method
    if any_g:
        for i in np.flatnonzero(~refused):
            if g_reasons[i] is not None:
                methods_out[off + i] = method
    fallback_out.extend(int(off + i) for i in np.flatnonzero(fallback))


class _Lookup:
    """LED positions of ID arrays, with a code per ID (0 usable, 1 not in the map, 2 unusable entry).

    Integer IDs with an all-integer map are looked up by ``searchsorted`` on the
    map's sorted keys; anything else one ID at a time (as ``solve_pose`` does).
    """

    def __init__(self, led_map, ids):
        self.led_map = led_map
        keys = list(led_map.keys())
        self.fast = ids.dtype.kind in "iu" and bool(keys) and all(
            isinstance(k, (int, np.integer)) and not isinstance(k, bool) for k in keys)
        self.cache: dict = {}
        if self.fast:
            self.keys = np.array(sorted(int(k) for k in keys), dtype=np.int64)
            self.table = np.full((len(self.keys), 3), np.nan)
            self.code = np.zeros(len(self.keys), np.int8)
            for j, k in enumerate(self.keys.tolist()):
                e = _map_entry(k, led_map)
                if isinstance(e, str):
                    self.code[j] = 2
                else:
                    self.table[j] = e

    def __call__(self, ids):
        n = ids.shape[0]
        if self.fast:
            idx = np.minimum(np.searchsorted(self.keys, ids), len(self.keys) - 1)
            found = self.keys[idx] == ids
            code = np.where(found, self.code[idx], 1).astype(np.int8)
            # Positions of IDs not in the map come out NaN (their rows fail on `code`).
            tab = np.vstack([self.table, np.full((1, 3), np.nan)])
            i0 = np.where(found[:, 0], idx[:, 0], len(self.keys))
            i1 = np.where(found[:, 1], idx[:, 1], len(self.keys))
            comps = tuple(np.take(tab[:, j], i0) for j in range(3)) + tuple(np.take(tab[:, j], i1) for j in range(3))
            return comps, code, ids[:, 0] == ids[:, 1]
        P = np.full((n, 2, 3), np.nan)
        code = np.zeros((n, 2), np.int8)
        same = np.zeros(n, bool)
        for i, (a, b) in enumerate(ids.tolist()):
            a, b = _plain(a), _plain(b)
            for k, lid in enumerate((a, b)):
                try:
                    e = self.cache[lid]
                except KeyError:
                    e = self.cache[lid] = _map_entry(lid, self.led_map)
                except TypeError:   # unhashable
                    e = _map_entry(lid, self.led_map)
                if isinstance(e, str):
                    code[i, k] = 1 if e.endswith("is not in the LED map") else 2
                else:
                    P[i, k] = e
            try:
                same[i] = bool(b == a)
            except (TypeError, ValueError):
                same[i] = False
        return tuple(np.ascontiguousarray(P[:, k, j]) for k in range(2) for j in range(3)), code, same


def _parse_reason(i, a, b, px, finite_px, map_bad, same, led_map) -> str:
    for k, lid in enumerate((a, b)):
        if not finite_px[i, k]:
            return f"LED {lid!r}: non-finite pixel centre ({float(px[i, k, 0])}, {float(px[i, k, 1])})"
        if map_bad[i, k] == 1:
            return f"LED {lid!r} is not in the LED map"
        if k == 1 and same[i]:
            return f"LED {lid!r} observed more than once"
        if map_bad[i, k] == 2:
            return _map_entry(lid, led_map)
    raise AssertionError("row has no failing check")  # pragma: no cover


def _residual(Cx, Cy, Cz, c, s, T, P, uv, camera, has_dist):
    """RMS reprojection residual (px) of both LEDs under (C, Rz(yaw) T) per row; inf when one is behind.

    ``T`` is the rows of the tilt matrix per row, or None for level cameras
    (then R = Rz(yaw), as ``_R_world_from_camera`` in vlp/solver.py).
    """
    P1x, P1y, P1z, P2x, P2y, P2z = P
    u1, v1, u2, v2 = uv
    if T is None:
        R = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
    else:
        R = (tuple(c * T[0][j] - s * T[1][j] for j in range(3)),
             tuple(s * T[0][j] + c * T[1][j] for j in range(3)), T[2])
    errs, behind = [], None
    for (x, y, z), (u, v) in (((P1x, P1y, P1z), (u1, v1)), ((P2x, P2y, P2z), (u2, v2))):
        dx, dy, dz = x - Cx, y - Cy, z - Cz
        if T is None:
            X = c * dx + s * dy
            Y = -s * dx + c * dy
            Z = dz
        else:
            X = R[0][0] * dx + R[1][0] * dy + R[2][0] * dz
            Y = R[0][1] * dx + R[1][1] * dy + R[2][1] * dz
            Z = R[0][2] * dx + R[1][2] * dy + R[2][2] * dz
        b = ~(Z > 0.0)
        behind = b if behind is None else behind | b
        xn, yn = X / Z, Y / Z
        if has_dist:
            k1, k2, p1, p2, k3 = (float(t) for t in camera.dist)
            r2 = xn * xn + yn * yn
            r4 = r2 * r2
            radial = 1.0 + k1 * r2 + k2 * r4 + k3 * r4 * r2
            a1 = 2.0 * xn * yn
            xn, yn = (xn * radial + p1 * a1 + p2 * (r2 + 2.0 * xn * xn),
                      yn * radial + p1 * (r2 + 2.0 * yn * yn) + p2 * a1)
        eu, ev = camera.fx * xn + camera.cx - u, camera.fy * yn + camera.cy - v
        errs.append(eu * eu + ev * ev)   # squared distance: the RMS needs no square root per LED
    res = np.sqrt((errs[0] + errs[1]) / 2.0)
    res[behind] = np.inf
    return res


def _fill_scalar(result: BatchFixes, i: int, ids, px, led_map, camera, method, gravity) -> None:
    fix = solve_pose([(ids[0], tuple(px[0])), (ids[1], tuple(px[1]))], led_map, camera, method=method,
                     gravity=gravity)
    result.ok[i] = fix.ok
    result._used[i] = fix.leds_used
    if fix.ok:
        result._reasons.pop(i, None)
        result._methods.pop(i, None)
    else:
        result._reasons[i] = fix.reason
        result._methods[i] = fix.method
    if fix.ok:
        result.position_m[i] = fix.position_m
        result.yaw_deg[i] = fix.yaw_deg
        result.residual_px[i] = fix.residual_px


def _row_arrays(row):
    """((id1, id2), [[u1, v1], [u2, v2]]) of a two-observation row as solve_pose parses it, or None."""
    try:
        items = list(row)
    except TypeError:
        return None
    if len(items) != 2:
        return None
    out_ids, out_px = [], []
    for item in items:
        try:
            if hasattr(item, "led_id") and hasattr(item, "center_px"):
                lid, c = item.led_id, item.center_px
            else:
                lid, c = item
            u, v = c
            out_px.append((float(u), float(v)))
        except (TypeError, ValueError):
            return None
        out_ids.append(_plain(lid))
    return out_ids, out_px


def solve_pose_batch(rows, led_map: Mapping[Any, Sequence[float]], camera: Camera, method: str = "auto",
                     gravity=None) -> list:
    """``[solve_pose(row, led_map, camera, method, g) for row, g in zip(rows, gravities)]``, batched.

    Rows of exactly two observations for ``method`` "exact" or "auto" are solved
    together by :func:`solve_exact_batch`; all other rows (other methods, one or
    three+ LEDs, unparsable observations or gravity) one at a time by ``solve_pose``.

    Parameters
    ----------
    rows : sequence
        Each row as ``solve_pose`` takes its ``observations``.
    led_map, camera, method
        As for :func:`~vlp_sim.vlp.solver.solve_pose`.
    gravity : None, (roll_deg, pitch_deg) for every row, or a list with one entry per row
        (each None or a (roll_deg, pitch_deg) pair).

    Returns
    -------
    list of Fix
        One per row, as ``solve_pose`` gives it (to 1e-12; see the module notes).
    """
    if method not in METHODS:
        raise ValueError(f"unknown solver method {method!r}; expected one of {METHODS}")
    check_solver_args(led_map, camera, "solve_pose_batch")
    rows = list(rows)
    n = len(rows)
    if isinstance(gravity, list):
        if len(gravity) != n:
            raise ValueError(f"solve_pose_batch: gravity has {len(gravity)} entries for {n} rows")
        g_rows = gravity
    else:
        g_rows = [gravity] * n
    out: list = [None] * n
    groups: dict = {False: ([], [], [], []), True: ([], [], [], [])}
    for i, row in enumerate(rows):
        parsed = _row_arrays(row) if method in ("exact", "auto") else None
        g = g_rows[i]
        gp = None if g is None else _two_numbers(g)
        if parsed is None or (g is not None and gp is None):
            out[i] = solve_pose(row, led_map, camera, method=method, gravity=g)
            continue
        idx, ids, px, gs = groups[g is not None]
        idx.append(i)
        ids.append(parsed[0])
        px.append(parsed[1])
        gs.append(gp)
    for with_g, (idx, ids, px, gs) in groups.items():
        if not idx:
            continue
        id_arr = np.empty((len(idx), 2), dtype=object)
        id_arr[:] = ids
        res = solve_exact_batch(id_arr, np.asarray(px, float), led_map, camera,
                                gravity=np.asarray(gs, float) if with_g else None, method=method)
        for k, i in enumerate(idx):
            out[i] = res.fix(k)
    return out


def _two_numbers(g):
    """(roll, pitch) as floats, or None when ``g`` is not two numbers (solve_pose then explains)."""
    try:
        r, p = g
        return float(r), float(p)
    except (TypeError, ValueError):
        return None
