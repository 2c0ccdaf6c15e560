"""Camera pose from identified LED images (docs/design.md section 6, item 5).

Three solvers share one entry point, :func:`solve_pose`:

``paper``
    Guan et al. (2019), Section 2.2, Eqs. 1-12, kept as the baseline: the
    equal-height assumption of Eq. 7, the midpoint of Eqs. 9-10, the yaw of
    Eq. 11 with the quadrant case analysis of Figure 6, the rotation of Eq. 12.
    On the paper's own rig the two LEDs hang 0.20 m apart in height, so this
    solver is biased by design: over the 4 x 4 test grid at heights 0-0.3 m,
    mean 3-D error 0.100 m, almost all of it in height (mean -0.095 m), and
    0.025 m horizontally (``tests/test_solver.py::test_paper_bias_on_rig``).
``exact``
    The closed form of docs/design.md section 6: two rays and two known LED heights
    give a quadratic in the camera-to-LED height. Exact for a level camera (or
    a tilted one whose roll and pitch come from an IMU). With three or more
    LEDs the closed-form start is refined by Gauss-Newton over all of them.
``pnp``
    OpenCV's general PnP (P3P or SQPnP, then Levenberg-Marquardt): three or
    more identified LEDs give the full 6-DoF pose including roll and pitch.

Frames follow docs/design.md section 3 and :mod:`vlp_sim.sim.camera`: for a level,
upward-looking camera with yaw ``phi`` and an LED at ``L`` seen at the
normalised image point ``q``, ``L_xy - C_xy = (L_z - C_z) R(phi) q``.

Over 600 lines on purpose: the three solvers share the input parsing, the
residual and the :class:`Fix` contract, and splitting them would put private
helpers across modules.

A solver never returns NaN and never raises on bad data: a fix that cannot be
computed comes back with ``status == "failed"`` and a one-line ``reason``. The
only exceptions are programming errors: an unknown ``method`` string
(``ValueError``), a ``led_map`` that is not a mapping or a ``camera`` that is not
a usable Camera (``TypeError``).

Length: the three solvers share one parsing of the observations, the levelling
of rays by a gravity direction, the reprojection residual and the failure
reasons; one entry point chooses between them. Kept together, a fix of any
method is computed and checked by the same code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

import cv2
import numpy as np

from ..sim.camera import Camera, Pose, tilt_matrix

__all__ = ["Fix", "solve_pose", "project_residual", "check_solver_args", "METHODS", "MIN_SEPARATION_PX",
           "AMBIGUITY_FACTOR", "AMBIGUITY_PX"]

#: Accepted values of ``solve_pose(method=...)``.
METHODS = ("auto", "paper", "exact", "pnp")

#: With four or more LEDs, another admissible pose whose RMS residual is at most
#: ``AMBIGUITY_FACTOR * best + AMBIGUITY_PX`` (px) makes the fix ambiguous: with
#: centres good to a few px (real photos), such a pose cannot be ruled out.
AMBIGUITY_FACTOR = 2.0
AMBIGUITY_PX = 1.0

#: Two LED images closer than this (px) carry no usable baseline: the
#: height of Eq. 7 / the quadratic's leading coefficient is then noise over noise.
MIN_SEPARATION_PX = 1.0

# cv2.undistortPoints runs a fixed 5 iterations by default, which leaves
# visible errors near the corners with strong distortion; iterate to convergence.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)
_LM_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-15)

# Rays within ~0.06 deg of the horizon (after levelling) put the LED at
# infinity; treat them as impossible rather than divide by ~0.
_MIN_RAY_Z = 1e-3


class _Failure(Exception):
    """Internal: carries the one-line reason of a failed fix up to solve_pose."""


@dataclass(frozen=True, eq=False)
class Fix:
    """Result of one positioning attempt.

    Parameters
    ----------
    status : {"ok", "suspect", "failed"}
        "ok": a pose that passed every plausibility gate
        (:mod:`vlp_sim.vlp.gates`); "suspect": a pose, but one gate failed or
        could not be tested (``reason`` says which); "failed": no plausible pose.
        The solver itself returns only "ok" or "failed"; :func:`vlp_sim.locate`
        applies the gates.
    position_m : (3,) ndarray or None
        Camera centre in world coordinates (m); ``None`` when failed.
    yaw_deg : float or None
        Yaw, counter-clockwise about +z from world +x to the image's right axis
        X_c (deg), in [0, 360); ``None`` when failed.
    residual_px : float or None
        RMS reprojection residual of ``leds_used`` under the returned pose
        (px; Euclidean distance per LED, RMS over LEDs); ``None`` when failed.
    leds_used : tuple
        IDs of the LEDs the pose was computed from.
    method : str
        Solver that produced the fix (``"paper"``, ``"exact"``, ``"pnp"``; for
        ``method="auto"`` the one actually used).
    reason : str
        One line saying why the fix failed; empty when ``status == "ok"``.
    roll_deg, pitch_deg : float or None
        Tilt (deg), same convention as :class:`~vlp_sim.camera.Pose`: estimated by
        ``pnp``, copied from the ``gravity`` input for ``paper``/``exact``, and
        ``None`` where neither applies (a level camera was assumed).
    ambiguous : bool
        True when another pose that obeys every constraint (camera below the
        LEDs, looking up, inside ``bounds``) explains the image about as well
        (see :func:`solve_pose`, Notes): the fix is then one of
        ``len(alternatives) + 1`` candidates, chosen by a stated rule.
    alternatives : tuple of dict
        Those other poses: ``position_m``, ``yaw_deg``, ``roll_deg``,
        ``pitch_deg``, ``residual_px`` (m, deg, px).
    dropped : tuple of dict
        Detections the consensus left out of the fix (:mod:`vlp_sim.vlp.consensus`):
        ``center_px``, ``led_id`` (the ID it was given, or None), ``reason``.
    checks : dict
        The gates' numbers (``chi2``, ``dof``, ``chi2_bound``,
        ``residual_bound_px``, ``failed_gates``) and, for a fix of the
        consensus, ``position_sigma_m`` (x, y, z standard deviations (m) from
        the LEDs' image uncertainty, :func:`vlp_sim.vlp.gates.position_sigma_m`;
        also in ``to_dict()["position_sigma_m"]``) and, for a level solver
        without gravity, ``level_assumed`` and ``shift_per_deg_tilt_m`` (what
        each degree of unknown tilt moves the fix, m); empty when not gated.
    """

    status: str
    position_m: np.ndarray | None
    yaw_deg: float | None
    residual_px: float | None
    leds_used: tuple = ()
    method: str = ""
    reason: str = ""
    roll_deg: float | None = None
    pitch_deg: float | None = None
    ambiguous: bool = False
    alternatives: tuple = ()
    dropped: tuple = ()
    checks: dict = None

    def __post_init__(self):
        if self.status not in ("ok", "suspect", "failed"):
            raise ValueError(f"Fix.status must be 'ok', 'suspect' or 'failed', got {self.status!r}")
        if self.checks is None:
            object.__setattr__(self, "checks", {})
        if self.position_m is not None:
            object.__setattr__(self, "position_m", np.asarray(self.position_m, float).reshape(3))
        object.__setattr__(self, "leds_used", tuple(_plain(i) for i in self.leds_used))
        if self.status == "ok":
            # An "ok" fix is a promise to the caller that every number is usable.
            vals = [self.yaw_deg, self.residual_px]
            if self.position_m is None or not all(math.isfinite(v) for v in self.position_m.tolist()):
                raise ValueError("an ok Fix needs a finite position")
            if any(v is None or not math.isfinite(v) for v in vals):
                raise ValueError("an ok Fix needs a finite yaw and residual")
            if any(v is not None and not math.isfinite(v) for v in (self.roll_deg, self.pitch_deg)):
                raise ValueError("an ok Fix needs a finite roll and pitch (or None)")

    @classmethod
    def failed(cls, reason: str, method: str = "", leds_used: Sequence = ()) -> "Fix":
        """A failed fix with a one-line ``reason``."""
        return cls("failed", None, None, None, tuple(leds_used), method, reason)

    @property
    def ok(self) -> bool:
        """True when a pose was computed (and, after the gates, passed them)."""
        return self.status == "ok"

    @property
    def pose(self) -> Pose | None:
        """The fix as a :class:`~vlp_sim.camera.Pose` (tilt zero where not known), or None.

        A suspect fix has a pose too (its position is kept for the caller to judge).
        """
        if self.position_m is None or self.yaw_deg is None:
            return None
        return Pose.from_degrees(*self.position_m, self.yaw_deg,
                                 self.roll_deg or 0.0, self.pitch_deg or 0.0)

    def to_dict(self) -> dict:
        """JSON-safe dictionary (plain floats, lists and None; never NaN)."""
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)
        pos = None
        if self.position_m is not None and np.all(np.isfinite(self.position_m)):
            pos = [float(v) for v in self.position_m]
        return {
            "status": self.status,
            "position_m": pos,
            "yaw_deg": num(self.yaw_deg),
            "roll_deg": num(self.roll_deg),
            "pitch_deg": num(self.pitch_deg),
            "residual_px": num(self.residual_px),
            "leds_used": list(self.leds_used),
            "method": self.method,
            "reason": self.reason,
            "ambiguous": bool(self.ambiguous),
            "alternatives": [dict(a) for a in self.alternatives],
            "leds_dropped": [dict(d) for d in self.dropped],
            "position_sigma_m": (self.checks or {}).get("position_sigma_m"),
            "checks": dict(self.checks),
        }


def _plain(i):
    # numpy integer IDs would make to_dict() un-JSON-able
    return int(i) if isinstance(i, np.integer) else i


# --------------------------------------------------------------------------- parsing

def _parse(observations, led_map, min_leds: int = 2) -> tuple[list, list, list]:
    """IDs, pixels [(u, v)] and LED positions [(x, y, z)], validated; raises _Failure."""
    try:
        items = list(observations)
    except TypeError:
        raise _Failure("observations are not a sequence") from None
    ids, px, pts = [], [], []
    for n, item in enumerate(items):
        try:
            if hasattr(item, "led_id") and hasattr(item, "center_px"):
                lid, c = item.led_id, item.center_px
            else:
                lid, c = item
            u, v = c
            u, v = float(u), float(v)
        except (TypeError, ValueError):
            raise _Failure(f"observation {n} is not (led_id, (u, v)) or an object with "
                           f"led_id and center_px") from None
        lid = _plain(lid)
        if not (math.isfinite(u) and math.isfinite(v)):
            raise _Failure(f"LED {lid!r}: non-finite pixel centre ({u}, {v})")
        try:
            known = lid in led_map
        except TypeError:  # unhashable ID
            known = False
        if not known:
            raise _Failure(f"LED {lid!r} is not in the LED map")
        if lid in ids:
            raise _Failure(f"LED {lid!r} observed more than once")
        try:
            entry = led_map[lid]
            try:  # plain unpacking is several times faster than np.asarray for 3 numbers
                x, y, z = entry
                x, y, z = float(x), float(y), float(z)
            except (TypeError, ValueError):
                x, y, z = (float(t) for t in np.asarray(entry, float).reshape(3))
        except (TypeError, ValueError):
            raise _Failure(f"LED {lid!r}: map position is not three numbers") from None
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise _Failure(f"LED {lid!r}: non-finite map position")
        ids.append(lid)
        px.append((u, v))
        pts.append((x, y, z))
    if not ids:
        raise _Failure("no LEDs observed")
    if len(ids) < min_leds:
        raise _Failure(f"only one LED ({ids[0]!r}) observed: need at least 2")
    for a in range(len(px)):
        for b in range(a):
            if math.hypot(px[a][0] - px[b][0], px[a][1] - px[b][1]) < MIN_SEPARATION_PX:
                raise _Failure(f"images of LEDs {ids[b]!r} and {ids[a]!r} coincide "
                               f"(< {MIN_SEPARATION_PX:g} px apart)")
    return ids, px, pts


def _parse_gravity(gravity):
    """(roll_rad, pitch_rad) or None; raises _Failure on unusable input."""
    if gravity is None:
        return None
    try:
        r, p = gravity
        r, p = float(r), float(p)
    except (TypeError, ValueError):
        raise _Failure("gravity must be (roll_deg, pitch_deg)") from None
    if not (math.isfinite(r) and math.isfinite(p)):
        raise _Failure("gravity roll/pitch not finite")
    if abs(r) >= 90.0 or abs(p) >= 90.0:
        raise _Failure(f"gravity roll {r:g} / pitch {p:g} deg: camera would not look upwards")
    return math.radians(r), math.radians(p)


def _normalised(px, camera: Camera, has_dist: bool) -> list:
    """Undistorted normalised image coordinates [(x_n, y_n)] of pixels."""
    if has_dist:
        arr = np.asarray(px, float).reshape(-1, 1, 2)
        out = cv2.undistortPoints(arr, camera.K, camera.dist, criteria=_UNDISTORT_CRITERIA)
        q = [(float(a), float(b)) for a, b in out.reshape(-1, 2)]
        if not all(math.isfinite(a) and math.isfinite(b) for a, b in q):
            raise _Failure("undistortion of the pixel centres did not converge")
        return q
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    return [((u - cx) / fx, (v - cy) / fy) for u, v in px]


def _level(q, tilt):
    """Rays in the levelled frame (tilt_matrix @ [x, y, 1], renormalised to z = 1)."""
    if tilt is None:
        return q
    T = tilt_matrix(*tilt)
    (a, b, c), (d, e, f), (g, h, i) = T.tolist()
    out = []
    for x, y in q:
        z = g * x + h * y + i
        if z < _MIN_RAY_Z:
            raise _Failure("a ray points at or below the horizon once levelled by the gravity input")
        out.append(((a * x + b * y + c) / z, (d * x + e * y + f) / z))
    return out


# --------------------------------------------------------------------------- geometry helpers

def _R_world_from_camera(yaw, tilt) -> list:
    """Rz(yaw) @ tilt_matrix as nested lists (scalar math is faster than numpy at 3x3)."""
    c, s = math.cos(yaw), math.sin(yaw)
    if tilt is None:
        return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T = tilt_matrix(*tilt).tolist()
    return [[c * T[0][j] - s * T[1][j] for j in range(3)],
            [s * T[0][j] + c * T[1][j] for j in range(3)],
            list(T[2])]


def _residual_px(C, R, pts, px, camera: Camera, has_dist: bool, per_led=False):
    """RMS (or per-LED) reprojection residual (px) of world points under pose (C, R_wc).

    Returns inf when a point falls behind the camera: such a pose cannot explain
    the observation at all.
    """
    if has_dist:
        R_cw = np.asarray(R, float).T
        rvec, _ = cv2.Rodrigues(R_cw)
        tvec = -R_cw @ np.asarray(C, float)
        P = np.asarray(pts, float)
        depth = (P - np.asarray(C, float)) @ R_cw[2]
        if np.any(depth <= 0):
            return math.inf
        uv, _ = cv2.projectPoints(P, rvec, tvec, camera.K, camera.dist)
        d = np.hypot(*(uv.reshape(-1, 2) - np.asarray(px, float)).T)
        errs = [float(e) for e in d]
    else:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        errs = []
        for (x, y, z), (u, v) in zip(pts, px):
            dx, dy, dz = x - C[0], y - C[1], z - C[2]
            X = R[0][0] * dx + R[1][0] * dy + R[2][0] * dz
            Y = R[0][1] * dx + R[1][1] * dy + R[2][1] * dz
            Z = R[0][2] * dx + R[1][2] * dy + R[2][2] * dz
            if not Z > 0:
                return math.inf
            errs.append(math.hypot(fx * X / Z + cx - u, fy * Y / Z + cy - v))
    if per_led:
        return errs
    return math.sqrt(sum(e * e for e in errs) / len(errs))


def _wrap_deg(a: float) -> float:
    a = a % 360.0
    # -1e-17 % 360 == 360.0 in floating point
    return 0.0 if a >= 360.0 else a


def _best_pair(q) -> tuple[int, int]:
    """The two rays farthest apart in the image: the best-conditioned baseline."""
    best, pair = -1.0, (0, 1)
    for a in range(len(q)):
        for b in range(a + 1, len(q)):
            d = (q[a][0] - q[b][0]) ** 2 + (q[a][1] - q[b][1]) ** 2
            if d > best:
                best, pair = d, (a, b)
    return pair


# --------------------------------------------------------------------------- paper (Eqs. 1-12)

def _image_angle_fig6(di: float, dj: float) -> float:
    """Direction (deg, [0, 360)) of the image vector (di, dj) by Figure 6's case analysis.

    Eq. 11 gives an angle theta in [0, 90] deg from the magnitudes; the signs of
    the components pick the quadrant. The paper prints the five cases as
    phi = 0, theta, theta + 90, theta + 180, 360 - theta; the second-quadrant
    case is read here as 180 - theta, the only value that makes the fold
    continuous (the printed "theta + 90" is taken for a typo). The result equals
    ``atan2(dj, di)`` folded into [0, 360).
    """
    adi, adj = abs(di), abs(dj)
    theta = 90.0 if adi == 0.0 else math.degrees(math.atan(adj / adi))
    if di >= 0.0 and dj >= 0.0:
        return theta                # Fig. 6a/b: first quadrant (theta = 0 is case a)
    if di < 0.0 and dj >= 0.0:
        return 180.0 - theta        # second quadrant
    if di < 0.0:
        return 180.0 + theta        # Fig. 6d: third quadrant
    return _wrap_deg(360.0 - theta)  # Fig. 6e: fourth quadrant


def _solve_paper(q, pts, camera: Camera):
    """Guan et al. (2019) Eqs. 1-12 on two rays; returns (C, yaw_rad).

    The paper's image coordinates (i, j) (Eqs. 1-3, Fig. 4) are taken as the
    physical image on the sensor, i.e. inverted through the lens with respect to
    OpenCV's virtual image plane: (i, j) = -f (x_n, y_n), with f = fx in pixel
    units. With that reading Eqs. 9-10 hold with the sign they are printed with,
    and Eq. 11's vector from LED 2's image to LED 1's corresponds to the world
    vector from LED 1 to LED 2. Distortion, if any, is removed first (the paper
    has none). Eq. 8 uses z1 (LED 1, the first of the pair), as the paper does
    with z1 = z2 assumed; Eq. 12 rotates the camera's offset from the LED
    midpoint, which on the paper's rig (midpoint at the origin) is the same as
    rotating the whole coordinate.
    """
    f = camera.fx
    (x1, y1, z1), (x2, y2, _z2) = pts
    i1, j1 = -f * q[0][0], -f * q[0][1]      # Eqs. 1-3 (pixels about the principal point)
    i2, j2 = -f * q[1][0], -f * q[1][1]
    p12 = math.hypot(i1 - i2, j1 - j2)        # Eq. 5
    d12 = math.hypot(x1 - x2, y1 - y2)        # Eq. 6
    if d12 <= 0.0:
        raise _Failure("LEDs share a horizontal position: Eq. 7 has no baseline")
    H = f * d12 / p12                         # Eq. 7 (equal heights assumed)
    Zc = z1 - H                               # Eq. 8
    # Eqs. 9-10: camera offset from the LED midpoint, in camera-aligned axes
    Xo = H * 0.5 * (i1 + i2) / f
    Yo = H * 0.5 * (j1 + j2) / f
    # Eq. 11 + Fig. 6: yaw = world direction of LED1->LED2 minus image direction of 2'->1'
    img = _image_angle_fig6(i1 - i2, j1 - j2)
    world = math.degrees(math.atan2(y2 - y1, x2 - x1))
    phi = math.radians(_wrap_deg(world - img))
    c, s = math.cos(phi), math.sin(phi)
    # Eq. 12
    Cx = 0.5 * (x1 + x2) + c * Xo - s * Yo
    Cy = 0.5 * (y1 + y2) + s * Xo + c * Yo
    return (Cx, Cy, Zc), phi


# --------------------------------------------------------------------------- exact (docs/design.md section 6, item 5)

def _exact_pair_candidates(q1, q2, P1, P2):
    """All exact level poses from two rays: list of (C, yaw_rad, h1).

    With h2 = h1 + (Z2 - Z1), |h1 (q1 - q2) - (Z2 - Z1) q2|^2 = D^2 is
    A h1^2 - 2 B h1 + (|b|^2 - D^2) = 0 with a = q1 - q2, b = (Z2 - Z1) q2.
    Only roots with h1 > 0 and h2 > 0 (both LEDs above the camera) are kept.
    """
    dZ = P2[2] - P1[2]
    ax, ay = q1[0] - q2[0], q1[1] - q2[1]
    bx, by = dZ * q2[0], dZ * q2[1]
    wx, wy = P1[0] - P2[0], P1[1] - P2[1]
    D2 = wx * wx + wy * wy
    A = ax * ax + ay * ay
    B = ax * bx + ay * by
    Cq = bx * bx + by * by - D2
    disc = B * B - A * Cq
    if disc < 0.0:
        # disc = A D^2 - |a x b|^2 can only dip below zero by rounding at tangency
        if disc < -1e-12 * max(B * B, abs(A * Cq), 1e-300):
            raise _Failure("no real height solves the two-LED quadratic: image separation "
                           "inconsistent with the LED map")
        disc = 0.0
    sq = math.sqrt(disc)
    # Numerically stable pair of roots (no cancellation in B -/+ sq).
    s = B + math.copysign(sq, B)
    roots = [s / A, Cq / s] if s != 0.0 else [0.0]
    out = []
    for h1 in roots:
        h2 = h1 + dZ
        if not (h1 > 0.0 and h2 > 0.0 and math.isfinite(h1)):
            continue
        vx, vy = h1 * q1[0] - h2 * q2[0], h1 * q1[1] - h2 * q2[1]
        # angle turning v (camera-aligned) onto w (world): full 0-360 deg since IDs order them
        yaw = math.atan2(vx * wy - vy * wx, vx * wx + vy * wy)
        c, s_ = math.cos(yaw), math.sin(yaw)
        Cx = 0.5 * ((P1[0] - h1 * (c * q1[0] - s_ * q1[1])) + (P2[0] - h2 * (c * q2[0] - s_ * q2[1])))
        Cy = 0.5 * ((P1[1] - h1 * (s_ * q1[0] + c * q1[1])) + (P2[1] - h2 * (s_ * q2[0] + c * q2[1])))
        out.append(((Cx, Cy, P1[2] - h1), yaw, h1))
    if not out:
        raise _Failure("no root with both LEDs above the camera: geometry impossible")
    # Equal-height estimate, the tie-break between two exact roots
    out.sort(key=lambda t: abs(t[2] - math.sqrt(D2 / A)))
    return out


def _refine_level(C, yaw, q, pts, scale, iters=10):
    """Gauss-Newton on (Cx, Cy, Cz, yaw) of the level model over all rays.

    Residuals are in normalised coordinates times ``scale`` (fx), i.e. about px.
    Returns the refined (C, yaw), or the start when a step fails to help.
    """
    P = np.asarray(pts, float)
    Q = np.asarray(q, float)

    def resid_jac(x):
        c, s = math.cos(x[3]), math.sin(x[3])
        d = P[:, :2] - x[:2]
        h = P[:, 2] - x[2]
        if np.any(h <= 0.0):
            return None, None
        # p = R(-yaw) d / h
        px = (c * d[:, 0] + s * d[:, 1]) / h
        py = (-s * d[:, 0] + c * d[:, 1]) / h
        r = np.concatenate([px - Q[:, 0], py - Q[:, 1]]) * scale
        n = len(P)
        J = np.zeros((2 * n, 4))
        J[:n, 0], J[:n, 1] = -c / h, -s / h
        J[n:, 0], J[n:, 1] = s / h, -c / h
        J[:n, 2], J[n:, 2] = px / h, py / h
        J[:n, 3], J[n:, 3] = py, -px
        return r, J * scale

    x = np.array([C[0], C[1], C[2], yaw], float)
    r, J = resid_jac(x)
    if r is None:
        return C, yaw
    cost = float(r @ r)
    for _ in range(iters):
        try:
            # Normal equations: 4x4, well conditioned when the rays spread (the
            # coincidence check guarantees a baseline); 3x cheaper than lstsq.
            step = np.linalg.solve(J.T @ J, -(J.T @ r))
        except np.linalg.LinAlgError:
            break
        xn = x + step
        rn, Jn = resid_jac(xn)
        if rn is None or not np.all(np.isfinite(rn)):
            break
        cn = float(rn @ rn)
        if cn > cost:
            break
        x, r, J, cost_old, cost = xn, rn, Jn, cost, cn
        # Converged once a step no longer buys a relative 1e-10 of the cost
        # (GN on a zero-residual problem converges quadratically: ~3 steps).
        if cost_old - cost <= 1e-10 * cost_old or cost < 1e-24:
            break
    return (float(x[0]), float(x[1]), float(x[2])), float(x[3])


def _solve_exact(ql, pts, px, camera, tilt, has_dist):
    """Exact level solve; returns (C, yaw_rad, residual_px)."""
    i, j = _best_pair(ql)
    cands = _exact_pair_candidates(ql[i], ql[j], pts[i], pts[j])
    best = None
    for C, yaw, _h1 in cands:
        if len(pts) > 2:
            C, yaw = _refine_level(C, yaw, ql, pts, camera.fx)
        res = _residual_px(C, _R_world_from_camera(yaw, tilt), pts, px, camera, has_dist)
        # With two LEDs both roots fit exactly, so the first (nearest the
        # equal-height estimate) wins ties; extra LEDs break them by residual.
        if best is None or res < best[2] - 1e-9:
            best = (C, yaw, res)
    if not math.isfinite(best[2]):
        raise _Failure("an LED would lie behind the camera under the level-model solution")
    return best


# --------------------------------------------------------------------------- pnp

def _angles_from_R(R: np.ndarray) -> tuple[float, float, float]:
    """(yaw, roll, pitch) (rad) of R_world_from_camera = Rz(yaw) Rx(roll) Ry(pitch)."""
    roll = math.asin(max(-1.0, min(1.0, float(R[2, 1]))))
    pitch = math.atan2(-float(R[2, 0]), float(R[2, 2]))
    yaw = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    return yaw, roll, pitch


def _in_bounds(C, bounds) -> bool:
    """True when the camera centre C lies inside ``bounds`` ((lo, hi) per axis, m) or there are none."""
    if bounds is None:
        return True
    return all(lo <= c <= hi for c, (lo, hi) in zip(C, bounds))


#: Two PnP candidates closer than this (a fraction of the depth, and deg) are one
#: pose found twice: Levenberg-Marquardt from different starts stops short of the
#: same minimum by up to ~1e-3 of the depth and ~0.1 deg on a real photo (1.7 mm,
#: 0.06 deg at 2.4 m on a Luxapose test-rig photo), which is no ambiguity a user
#: could act on. A planar mirror pose differs by degrees.
SAME_POSE_DEPTH = 5e-3
SAME_POSE_DEG = 0.5


def _same_pose(a, b, depth: float) -> bool:
    """Two candidates (res, prior, C, R_wc) that are one pose found twice (from different starts)."""
    if np.linalg.norm(a[2] - b[2]) > max(1e-3, SAME_POSE_DEPTH * depth):
        return False
    cos = (np.trace(a[3].T @ b[3]) - 1.0) / 2.0
    return cos > math.cos(math.radians(SAME_POSE_DEG))


def _solve_pnp(px, pts, camera: Camera, tilt, has_dist, seeds=(), bounds=None):
    """Full 6-DoF pose by OpenCV PnP; returns (C, R_wc, residual_px, alternatives).

    ``seeds`` are extra starting poses ``(C, R_wc)`` (the level-model solution)
    refined alongside OpenCV's own: SQPnP occasionally (~0.2 % of random noise-free
    poses with four LEDs 0.3 m apart in height) returns a local minimum several
    px off, and Levenberg-Marquardt from a near-level start does not. LEDs on one
    plane (a ceiling) add the two poses of OpenCV's IPPE, the planar PnP that
    returns both minima of the planar pose ambiguity. ``alternatives`` lists the
    other admissible poses that explain the image about as well, as
    ``(C, R_wc, residual_px)`` (see :func:`solve_pose`, Notes).
    """
    P = np.asarray(pts, float)
    U = np.asarray(px, float)
    centred = P - P.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 0.0 or sv[1] < 1e-6 * sv[0]:
        raise _Failure("LEDs are collinear: roll about their line is unobservable by PnP")
    K, dist = camera.K, camera.dist
    starts = []
    if len(P) == 3:
        # P3P has up to four exact solutions: keep them all and choose below.
        n, rvecs, tvecs = cv2.solveP3P(P, U, K, dist, flags=cv2.SOLVEPNP_P3P)
        starts += list(zip(rvecs, tvecs))[:n]
    else:
        n, rvecs, tvecs, _err = cv2.solvePnPGeneric(P, U, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        starts += list(zip(rvecs, tvecs))[:n]
        if sv[2] < 1e-6 * sv[0]:
            try:
                n, rvecs, tvecs, _err = cv2.solvePnPGeneric(P, U, K, dist, flags=cv2.SOLVEPNP_IPPE)
                starts += list(zip(rvecs, tvecs))[:n]
            except cv2.error:
                pass   # IPPE only adds starts; SQPnP and the seeds remain
        for C0, R0 in seeds:
            R_cw = np.asarray(R0, float).T
            starts.append((cv2.Rodrigues(R_cw)[0], -R_cw @ np.asarray(C0, float)))
    if not starts:
        raise _Failure("PnP found no solution")
    # Third row of R_wc = Rz(yaw) Rx Ry does not depend on yaw: it is what an IMU sees.
    Tz = None if tilt is None else tilt_matrix(*tilt)[2]
    cands = []
    outside = 0
    for rvec, tvec in starts:
        rvec = np.asarray(rvec, float).reshape(3, 1).copy()
        tvec = np.asarray(tvec, float).reshape(3, 1).copy()
        if len(P) > 3:
            # Three points fix six unknowns exactly: P3P roots need no refinement
            # (and LM costs ~100 us a start).
            rvec, tvec = cv2.solvePnPRefineLM(P, U, K, dist, rvec, tvec, criteria=_LM_CRITERIA)
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            continue
        R_cw, _ = cv2.Rodrigues(rvec)
        R_wc = R_cw.T
        C = (-R_wc @ tvec).reshape(3)
        # The camera sits below the LEDs and looks up (docs/design.md section 3): drop mirror solutions.
        if R_wc[2, 2] <= 0.0 or np.any(P[:, 2] <= C[2]):
            continue
        if not _in_bounds(C, bounds):
            outside += 1
            continue
        res = _residual_px(C, R_wc.tolist(), pts, px, camera, has_dist)
        if not math.isfinite(res):
            continue
        if Tz is not None:
            prior = float(np.linalg.norm(R_wc[2] - Tz))   # disagreement with the IMU
        else:
            prior = 1.0 - float(R_wc[2, 2])               # tilt away from straight up
        cands.append((res, prior, C, R_wc))
    if not cands:
        where = " inside the room" if outside else ""
        raise _Failure(f"no PnP solution puts the camera below the LEDs looking up{where}")
    depth = float(np.linalg.norm(P.mean(axis=0) - cands[0][2]))
    if len(P) > 3:
        best = min(cands, key=lambda c: c[0])
        limit = AMBIGUITY_FACTOR * best[0] + AMBIGUITY_PX
        close = [c for c in cands if c[0] <= limit]
    else:
        # All P3P roots fit three points exactly, so the residual cannot choose
        # among them: of those fitting as well as the best (to 0.01 px), take the
        # one agreeing with gravity, or else the most upright. The latter is a
        # guess that picks a wrong root for a few % of tilted poses (see Notes of
        # solve_pose).
        best_res = min(c[0] for c in cands)
        close = [c for c in cands if c[0] <= best_res + 1e-2]
        best = min(close, key=lambda c: c[1])
        if Tz is not None:
            # With an IMU, only roots whose tilt agrees with it about as well stay in doubt.
            close = [c for c in close if c[1] <= best[1] + math.radians(2.0)]
    alts = []
    for c in sorted(close, key=lambda c: (c[0], c[1])):
        if _same_pose(c, best, depth) or any(_same_pose(c, a, depth) for a in alts):
            continue
        alts.append(c)
    return best[2], best[3], best[0], [(a[2], a[3], a[0]) for a in alts]


# --------------------------------------------------------------------------- public API

def solve_pose(observations, led_map: Mapping[Any, Sequence[float]], camera: Camera,
               method: str = "auto", gravity: tuple[float, float] | None = None,
               bounds: Sequence[Sequence[float]] | None = None) -> Fix:
    """Camera position and yaw from identified LED images.

    Parameters
    ----------
    observations : sequence
        One item per detected LED: either ``(led_id, (u, v))`` or an object
        with attributes ``led_id`` and ``center_px``; pixel centres (px) in the
        OpenCV convention (docs/design.md section 3), distorted as the camera sees them.
    led_map : mapping
        LED ID -> LED centre ``(x, y, z)`` in world coordinates (m).
    camera : Camera
        Intrinsics and distortion.
    method : {"auto", "paper", "exact", "pnp"}
        ``"paper"``: Guan et al. Eqs. 1-12 on two LEDs (the pair farthest apart
        in the image when more are given); biased when the LED heights differ.
        ``"exact"``: closed-form level solve (docs/design.md section 6, item 5) on the best pair,
        Gauss-Newton refined over all LEDs when there are three or more.
        ``"pnp"``: OpenCV P3P (3 LEDs) or SQPnP (4+), refined by
        Levenberg-Marquardt; estimates roll and pitch too; needs 3 LEDs not on a line.
        ``"auto"``: ``pnp`` with three or more LEDs, falling back to ``exact``
        when it fails; ``exact`` with two.
    gravity : (roll_deg, pitch_deg), optional
        Camera tilt from an IMU (deg), convention of :class:`~vlp_sim.camera.Pose`.
        ``paper`` and ``exact`` level the rays with it
        (``tilt_matrix(roll, pitch) @ [x_n, y_n, 1]``) and report it as the fix's
        roll and pitch; ``pnp`` estimates its own tilt and uses gravity only to
        choose among P3P roots and to seed the refinement. Without it,
        ``paper`` and ``exact`` assume a level camera.
    bounds : ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)), optional
        Where the camera centre can be (m): the room. Poses outside are not
        solutions (a P3P root or a planar mirror pose behind a wall); a fix
        outside fails with a reason saying so.

    Returns
    -------
    Fix
        ``status == "ok"`` with position (m), yaw (deg, [0, 360)) and RMS
        reprojection residual (px), or ``status == "failed"`` with a reason:
        fewer than two LEDs, an ID not in the map or seen twice, non-finite
        pixels or map entries, two images closer than ``MIN_SEPARATION_PX``,
        no root with both LEDs above the camera, degenerate PnP geometry, no
        solution inside ``bounds``.

    Raises
    ------
    ValueError
        For an unknown ``method``.
    TypeError
        For a ``led_map`` that is not a mapping or a ``camera`` that is not a
        usable :class:`~vlp_sim.camera.Camera` (programming errors, not bad data).

    Notes
    -----
    When two exact roots both put the LEDs above the camera (possible only for
    rays more than ``atan(d12 / |z2 - z1|)`` off axis, ~78 deg on the paper's
    rig), two LEDs cannot tell them apart: the root nearer the equal-height
    estimate ``d12 / |q1 - q2|`` is returned; with three or more LEDs the smaller
    residual decides.

    Three LEDs give P3P up to four exact poses. With ``gravity`` the one whose
    tilt matches it is returned (no wrong pick in 3000 random poses tilted up
    to 10 deg); without, the most upright one, which is a guess: on a test map
    of LEDs at 2.0-2.2 m it picked a wrong root for 2.4 %, 6 % and 11 % of
    random poses tilted up to 2, 5 and 10 deg (exact for a level camera). Four
    or more LEDs in general position have one pose; SQPnP plus a level-model
    start, both refined by Levenberg-Marquardt, found it in 3000 of 3000
    random poses tilted up to 10 deg and 2998 of 3000 up to 30 deg.

    A fix says when the choice was not clear (``Fix.ambiguous``, with the
    other candidates in ``Fix.alternatives``): with three LEDs, whenever more
    than one P3P root obeys the constraints (below the LEDs, optical axis
    pointing up, inside ``bounds``; with ``gravity``, whenever another root's
    tilt agrees with it within 2 deg of the chosen one's); with four or more,
    when another admissible local minimum (SQPnP, IPPE for LEDs on one plane,
    the level-model start) has an RMS residual within
    ``AMBIGUITY_FACTOR * best + AMBIGUITY_PX``. Seen from far off axis (a
    chandelier photographed from a balcony 11 m away), a plane of LEDs has such
    a mirror pose on the other side of it.

    The ``paper`` method's "LED 1" (whose height Eq. 8 uses) is the lower ID
    of the pair, so its result does not depend on the order of ``observations``.
    """
    if method not in METHODS:
        raise ValueError(f"unknown solver method {method!r}; expected one of {METHODS}")
    check_solver_args(led_map, camera, "solve_pose")
    with np.errstate(all="ignore"):
        # Overflow on extreme inputs yields inf/NaN, which the finiteness
        # checks turn into a failed fix; a warning would only be noise.
        return _solve(observations, led_map, camera, method, gravity, _parse_bounds(bounds))


def check_solver_args(led_map, camera, who: str) -> None:
    """Raise ``TypeError`` (naming the argument) unless ``led_map`` is a mapping and ``camera`` a usable Camera.

    These are programming errors, not bad data: a wrong object here would
    otherwise surface as an AttributeError from deep inside the solver.
    """
    # type() first: the isinstance checks against ABCs cost a microsecond per fix.
    if type(led_map) is not dict and not isinstance(led_map, Mapping):
        raise TypeError(f"{who}: led_map must be a mapping of LED ID -> (x, y, z) m, got {type(led_map).__name__}")
    if type(camera) is not Camera and not isinstance(camera, Camera):
        raise TypeError(f"{who}: camera must be a vlp_sim Camera, got {type(camera).__name__}")
    try:
        ok = camera.fx > 0 and camera.fy > 0 and math.isfinite(camera.fx + camera.fy + camera.cx + camera.cy)
    except TypeError:
        ok = False
    if not ok:
        raise TypeError(f"{who}: camera intrinsics must be finite numbers with fx, fy > 0, got "
                        f"fx={camera.fx!r}, fy={camera.fy!r}, cx={camera.cx!r}, cy={camera.cy!r}")



def _parse_bounds(bounds):
    """((lo, hi),) * 3 as floats, or None; a malformed box is a programming error (ValueError)."""
    if bounds is None:
        return None
    try:
        out = tuple((float(lo), float(hi)) for lo, hi in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be three (low, high) pairs (m), got {bounds!r}") from None
    if len(out) != 3 or not all(lo <= hi for lo, hi in out):
        raise ValueError(f"bounds must be three (low, high) pairs with low <= high (m), got {bounds!r}")
    return out


def _solve(observations, led_map, camera, method, gravity, bounds=None) -> Fix:
    used: tuple = ()
    try:
        ids, px, pts = _parse(observations, led_map)
        used = tuple(ids)
        tilt = _parse_gravity(gravity)
        if method == "auto":
            if len(ids) < 3:
                return _run("exact", ids, px, pts, camera, tilt, bounds)
            fix = _run("pnp", ids, px, pts, camera, tilt, bounds)
            if fix.ok:
                return fix
            alt = _run("exact", ids, px, pts, camera, tilt, bounds)
            if alt.ok:
                return alt
            return Fix.failed(f"pnp: {fix.reason}; exact: {alt.reason}", "auto", used)
        return _run(method, ids, px, pts, camera, tilt, bounds)
    except _Failure as e:
        return Fix.failed(str(e), method, used)
    except (ArithmeticError, ValueError, TypeError, cv2.error, np.linalg.LinAlgError) as e:
        # Extreme inputs (overflowing floats, OpenCV refusing a configuration)
        # still come back as a failed fix, never as an exception.
        msg = " ".join(str(e).split())[:160]
        return Fix.failed(f"numerical failure: {type(e).__name__}: {msg}", method, used)


def _run(method, ids, px, pts, camera, tilt, bounds=None) -> Fix:
    try:
        fix = _run_inner(method, ids, px, pts, camera, tilt, bounds)
        if fix.ok and not _in_bounds(fix.position_m, bounds):
            where = ", ".join(f"{lo:g}..{hi:g}" for lo, hi in bounds)
            raise _Failure(f"the {method} solution puts the camera at "
                           f"({', '.join(f'{c:.3g}' for c in fix.position_m)}) m, outside the room "
                           f"(x, y, z in {where} m)")
        return fix
    except _Failure as e:
        return Fix.failed(str(e), method, tuple(ids))


def _run_inner(method, ids, px, pts, camera, tilt, bounds=None) -> Fix:
    has_dist = camera.has_distortion   # numpy reduction: evaluate once per fix
    roll_deg = pitch_deg = None
    if tilt is not None:
        roll_deg, pitch_deg = math.degrees(tilt[0]), math.degrees(tilt[1])
    if method == "pnp":
        if len(ids) < 3:
            raise _Failure(f"pnp needs at least 3 LEDs, got {len(ids)}")
        seeds = []
        if len(ids) > 3:
            try:  # the level-model solution: a second PnP start near the usual pose
                ql = _level(_normalised(px, camera, has_dist), tilt)
                C0, yaw0, _ = _solve_exact(ql, pts, px, camera, tilt, has_dist)
                seeds.append((C0, _R_world_from_camera(yaw0, tilt)))
            except _Failure:
                pass   # the seed only helps; PnP can still succeed without it
        C, R_wc, res, alts = _solve_pnp(px, pts, camera, tilt, has_dist, seeds, bounds)
        yaw, roll, pitch = _angles_from_R(R_wc)
        fix = _ok(C, math.degrees(yaw), res, ids, "pnp", math.degrees(roll), math.degrees(pitch))
        if alts:
            fix = replace(fix, ambiguous=True, alternatives=tuple(_pose_dict(*a) for a in alts))
        return fix
    q = _level(_normalised(px, camera, has_dist), tilt)
    if method == "paper":
        pair = list(_best_pair(q))
        try:
            # LED "1" of Eqs. 6-8 is the lower ID, so the fix does not depend on list order
            pair.sort(key=lambda k: ids[k])
        except TypeError:  # IDs of mixed types: keep the caller's order
            pass
        sub_q = [q[k] for k in pair]
        sub_pts = [pts[k] for k in pair]
        C, yaw = _solve_paper(sub_q, sub_pts, camera)
        res = _residual_px(C, _R_world_from_camera(yaw, tilt), sub_pts, [px[k] for k in pair], camera,
                          has_dist)
        if not math.isfinite(res):
            raise _Failure("an LED would lie behind the camera under the paper's solution")
        return _ok(C, math.degrees(yaw), res, [ids[k] for k in pair], "paper", roll_deg, pitch_deg)
    C, yaw, res = _solve_exact(q, pts, px, camera, tilt, has_dist)
    return _ok(C, math.degrees(yaw), res, ids, "exact", roll_deg, pitch_deg)


def _pose_dict(C, R_wc, res) -> dict:
    """A candidate pose as JSON-safe numbers (m, deg, px)."""
    yaw, roll, pitch = _angles_from_R(R_wc)
    return {"position_m": [float(c) for c in C], "yaw_deg": _wrap_deg(math.degrees(yaw)),
            "roll_deg": math.degrees(roll), "pitch_deg": math.degrees(pitch), "residual_px": float(res)}


def _ok(C, yaw_deg, res, ids, method, roll_deg, pitch_deg) -> Fix:
    C = [float(c) for c in C]
    if not all(math.isfinite(v) for v in (*C, yaw_deg, res)):
        raise _Failure("solution not finite (degenerate geometry)")
    return Fix("ok", C, _wrap_deg(yaw_deg), float(res), tuple(ids), method, "", roll_deg, pitch_deg)


def project_residual(fix: Fix, observations, led_map, camera: Camera, per_led: bool = False):
    """Reprojection residual of observations under a fix's pose.

    Parameters
    ----------
    fix : Fix
        An ok fix; its roll and pitch count as zero where ``None``.
    observations, led_map, camera
        As for :func:`solve_pose` (every observed LED is used, not only
        ``fix.leds_used``).
    per_led : bool
        Return one distance per observation instead of the RMS.

    Returns
    -------
    float or list of float
        RMS (or per-LED) distance between observed and projected centres (px);
        ``inf`` for an LED behind the camera.

    Raises
    ------
    ValueError
        If ``fix`` failed or the observations cannot be parsed.
    """
    if not isinstance(fix, Fix):
        raise TypeError(f"project_residual: fix must be a Fix, got {type(fix).__name__}")
    check_solver_args(led_map, camera, "project_residual")
    if not fix.ok:
        raise ValueError(f"cannot project with a failed fix ({fix.reason})")
    try:
        ids, px, pts = _parse(observations, led_map, min_leds=1)
    except _Failure as e:
        raise ValueError(str(e)) from None
    R = fix.pose.R_world_from_camera.tolist()
    return _residual_px(fix.position_m, R, pts, px, camera, camera.has_distortion, per_led=per_led)
