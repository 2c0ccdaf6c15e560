"""Plausibility gates: when a fix may say "ok" (docs/design.md section 21).

A pose that the solver computed is only *a* pose. :func:`gate_fix` decides
whether it is consistent with everything the image and the scene say:

- every LED it used has a measured drive (stripe frequency, and duty where the
  codebook tells IDs apart by duty) inside the codebook's acceptance region for
  its ID (:func:`drive_candidates`; checked before solving, so an LED outside
  it never reaches the solver);
- the camera lies in the scene's room, widened by a stated margin
  (:func:`vlp_sim.vlp.locate.room_bounds`), and at least
  :data:`BELOW_LIGHTS_M` below the lowest LED it used;
- the reprojection residual is within the bound that the detection
  uncertainty allows: with per-LED centre standard deviations ``sigma_i``
  (:func:`centre_sigma_px`), ``chi2 = sum_i (r_i / sigma_i)^2`` over the LEDs
  used follows a chi-square law with ``2 N - p`` degrees of freedom (``p`` =
  4 pose parameters for the exact solver, level or with a known gravity, 6 for PnP) when
  every ID is right; a fix whose ``chi2`` exceeds the
  :data:`RESIDUAL_QUANTILE` quantile is not "ok".

Statuses: ``"ok"`` (every gate passed), ``"suspect"`` (a pose exists but one
gate could not be passed or could not be tested: residual over its bound, an
ambiguous pose whose alternative lies over :data:`AMBIGUITY_SUSPECT_M` away, four
or more LEDs whose residual has no redundancy; from
:mod:`vlp_sim.vlp.consensus`: only two of three LEDs agreeing, several
placements of repeated IDs),
``"failed"`` (no plausible pose: outside the room, above the lights, no LED
identified). The reason says which gate and by how much.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.stats import chi2 as _chi2

from .decoder import DUTY_SE, measured_frequency

__all__ = ["CENTRE_SIGMA_FLOOR_PX", "CENTRE_SIGMA_REL", "MAP_SIGMA_M", "image_sigma_px", "BORDER_SIGMA_FACTOR", "RESIDUAL_QUANTILE",
           "BELOW_LIGHTS_M", "LEVEL_TILT_SIGMA_DEG", "centre_sigma_px", "pose_parameters", "position_sigma_m",
           "level_assumption_m", "level_check",
           "residual_check", "drive_candidates",
           "gate_fix", "gate_batch"]

#: Floor of a detected centre's standard deviation (px): outline fits of sharp
#: rendered discs are good to a few tenths of a pixel (docs/design.md section 21).
CENTRE_SIGMA_FLOOR_PX = 0.5

#: Standard deviation (m) of a luminaire's mapped position: a map measured by
#: hand (the Luxapose rigs, a building plan) is good to about a centimetre. It
#: enters each LED's image as ``f * MAP_SIGMA_M / depth`` (px).
MAP_SIGMA_M = 0.01

#: Part of the centre's standard deviation that grows with the image radius
#: (px/px): blur, vignetting and a diffuser's soft edge move a large outline
#: by a fixed fraction of its size.
CENTRE_SIGMA_REL = 0.02

#: An outline cut by the image border is fitted on part of its rim: its
#: centre's standard deviation is taken this many times larger.
BORDER_SIGMA_FACTOR = 4.0

#: A fix whose chi-square exceeds this quantile of its distribution is not "ok":
#: one fix in a thousand with right IDs is marked suspect.
RESIDUAL_QUANTILE = 0.999

#: An ambiguous fix (another admissible pose explains the image about as well,
#: :func:`vlp_sim.solve_pose`) is suspect when that pose lies farther than this (m).
AMBIGUITY_SUSPECT_M = 0.10

#: How well (deg, about each horizontal axis) a camera assumed level is level: a rig's mount
#: or a phone held flat by hand to about a degree. A level solver without gravity adds the
#: sideways shift this tilt causes to its position_sigma_m (:mod:`vlp_sim.vlp.consensus`).
LEVEL_TILT_SIGMA_DEG = 1.0

#: The camera must lie at least this far (m) below the lowest LED it used.
BELOW_LIGHTS_M = 0.05


def centre_sigma_px(obs) -> float:
    """Standard deviation (px) of a detected LED centre, per image axis.

    ``hypot(CENTRE_SIGMA_FLOOR_PX, CENTRE_SIGMA_REL * radius_px)``, times
    :data:`BORDER_SIGMA_FACTOR` when the outline touches the image border.
    The map's share (:data:`MAP_SIGMA_M`) is added by :func:`image_sigma_px`.
    """
    r = float(getattr(obs, "radius_px", 0.0) or 0.0)
    s = math.hypot(CENTRE_SIGMA_FLOOR_PX, CENTRE_SIGMA_REL * max(r, 0.0))
    if getattr(obs, "touches_border", False):
        s *= BORDER_SIGMA_FACTOR
    return s


def image_sigma_px(centre_sigma, focal_px: float, depth_m) -> np.ndarray:
    """Per-LED standard deviation (px) of the residual: the centre's and the map's in quadrature.

    ``hypot(centre_sigma, focal_px * MAP_SIGMA_M / depth_m)``; ``depth_m`` is
    each LED's distance along the optical axis (m).
    """
    d = np.maximum(np.asarray(depth_m, float), 1e-3)
    return np.hypot(np.asarray(centre_sigma, float), focal_px * MAP_SIGMA_M / d)


def pose_parameters(method: str, gravity) -> int:
    """Number of pose parameters a solver fits: 6 for PnP (it estimates the tilt even when
    gravity is given, using gravity only to choose between its minima), 4 (x, y, z, yaw)
    for the exact and paper solvers (level, or tilted by the given gravity)."""
    return 6 if method == "pnp" else 4


def position_sigma_m(pose, points_m, sigmas_px, camera, free_tilt: bool) -> list | None:
    """Standard deviation (m) of a fix's x, y, z from the image uncertainty of its LEDs.

    The Gauss-Newton covariance ``(J^T W J)^-1`` of the pose parameters, with
    ``J`` the derivative of the LEDs' projections (u and v of each) with respect
    to x, y, z, yaw (and roll, pitch when ``free_tilt``: PnP), by central
    differences, and ``W`` the inverse of each LED's image variance
    (``sigmas_px``, per axis, map share included). What it does not hold: a
    wrong ID, a biased centre, and for a level solver without gravity the
    camera's real tilt (a tilt ``t`` moves the fix by about the distance to the
    LEDs times ``tan t``; :func:`level_assumption_m` states it).

    Returns
    -------
    list of float or None
        ``[sx, sy, sz]`` (m); None where the geometry does not fix the pose
        (singular normal matrix) or a point lies behind the camera.
    """
    P = np.asarray(points_m, float).reshape(-1, 3)
    s = np.asarray(sigmas_px, float).reshape(-1)
    base = [*pose.position_m, pose.yaw_rad, pose.roll_rad, pose.pitch_rad]
    n_par = 6 if free_tilt else 4
    steps = [1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5]
    J = np.empty((2 * len(P), n_par))
    for j in range(n_par):
        cols = []
        for sign in (1.0, -1.0):
            q = list(base)
            q[j] += sign * steps[j]
            pz = type(pose)(np.array(q[:3]), q[3], q[4], q[5])
            if np.any(camera.to_camera(P, pz)[:, 2] <= 0):
                return None
            cols.append(camera.project(P, pz).reshape(-1))
        J[:, j] = (cols[0] - cols[1]) / (2 * steps[j])
    w = np.repeat(1.0 / s ** 2, 2)
    N = J.T @ (J * w[:, None])
    if not np.all(np.isfinite(N)) or np.linalg.cond(N) > 1e12:
        return None
    cov = np.linalg.inv(N)
    return [float(math.sqrt(max(cov[i, i], 0.0))) for i in range(3)]


def level_check(fix, gravity, level_known: bool):
    """The fix, "suspect" when it rests on an untested level camera.

    A level solver (exact, paper) without gravity from two LEDs fits them exactly
    (``dof == 0``): the camera's real tilt moves the fix by about the distance to the
    LEDs times ``tan(tilt)`` (``checks["shift_per_deg_tilt_m"]`` per degree) and
    nothing in the image shows it. Unless the scene says its mount holds the camera
    level (``level_known``, ``[camera.pose] level``), such a fix is suspect. Three or
    more LEDs test the level through the residual gate.
    """
    c = fix.checks or {}
    if fix.status != "ok" or gravity is not None or level_known or not c.get("level_assumed"):
        return fix
    if c.get("dof") is None or c["dof"] > 0:
        return fix
    shift = c.get("shift_per_deg_tilt_m")
    per = f"; each degree of tilt moves it about {100 * shift:.1f} cm" if shift else ""
    return replace(fix, status="suspect",
                   reason=f"{len(fix.leds_used)} LEDs without gravity: the fix assumes a level camera, which "
                          f"nothing in the image tests{per} (give --gravity ROLL,PITCH from an IMU, or 0,0 for a "
                          "camera known to be level)")


def level_assumption_m(position_m, points_m, tilt_deg: float = 1.0) -> float:
    """How far (m) an unknown tilt of ``tilt_deg`` moves a level fix: the mean
    distance from the camera to its LEDs times ``tan(tilt_deg)``."""
    d = np.linalg.norm(np.asarray(points_m, float).reshape(-1, 3) - np.asarray(position_m, float), axis=1)
    return float(np.mean(d) * math.tan(math.radians(tilt_deg)))


def residual_check(per_led_px, sigmas_px, n_params: int) -> dict:
    """The residual gate's numbers.

    Parameters
    ----------
    per_led_px : sequence of float
        Euclidean reprojection error of each LED used (px).
    sigmas_px : sequence of float
        Centre standard deviation of each, per axis (px).
    n_params : int
        Pose parameters fitted.

    Returns
    -------
    dict
        ``chi2``, ``dof`` (``2 N - n_params``), ``chi2_bound`` (the
        :data:`RESIDUAL_QUANTILE` quantile; None when ``dof <= 0``),
        ``residual_bound_px`` (the RMS residual the bound allows at these
        sigmas), ``passed`` (None when there is nothing to test).
    """
    r = np.asarray(per_led_px, float)
    s = np.asarray(sigmas_px, float)
    chi2 = float(np.sum((r / s) ** 2)) if r.size else 0.0
    dof = 2 * int(r.size) - int(n_params)
    if dof <= 0 or not np.all(np.isfinite(r)):
        finite = bool(np.all(np.isfinite(r)))
        return {"chi2": chi2 if finite else None, "dof": dof, "chi2_bound": None, "residual_bound_px": None,
                "passed": None if finite else False}
    bound = float(_chi2.ppf(RESIDUAL_QUANTILE, dof))
    rms_bound = math.sqrt(bound * float(np.mean(s ** 2)) / r.size)
    return {"chi2": chi2, "dof": dof, "chi2_bound": bound, "residual_bound_px": rms_bound,
            "passed": bool(chi2 <= bound)}


def drive_candidates(obs, codebook, row_time_s: float, tolerance: float, row_time_se_s: float = 0.0) -> list:
    """IDs whose drive the detection's stripes are consistent with, closest first.

    The acceptance region of entry ``i`` (frequency ``f_i``, duty ``D_i``) is
    the frequency decoder's (:class:`~vlp_sim.vlp.decoder.FrequencyDecoder`):
    ``|f - f_i| <= 3 s_i`` with ``s_i = hypot(sigma_f, tolerance / 3 * f_i)``,
    and, when the codebook carries several duties at one frequency,
    ``|D - D_i| <= 3 DUTY_SE``.

    Returns
    -------
    list of (int, float)
        ``(led_id, chi2)`` inside the region, by increasing ``chi2``; empty for
        a detection without a stripe period, or a codebook of codewords (whose
        drive the stripes alone do not give: then every ID is acceptable and
        ``None`` is returned).
    """
    profs = list(codebook.profiles.values())
    if any(p.codeword for p in profs):
        return None
    f, se = measured_frequency(obs, row_time_s, row_time_se_s)
    if f is None:
        return []
    freqs = [float(p.frequency_hz) for p in profs]
    uses_duty = len(set(freqs)) < len(freqs)
    duty = float(getattr(obs, "duty_ratio", 0.0) or 0.0)
    out = []
    for p in profs:
        fi = float(p.frequency_hz)
        s = math.hypot(se, tolerance / 3.0 * fi)
        c = ((f - fi) / s) ** 2
        if c > 9.0:
            continue
        if uses_duty:
            cd = ((duty - float(p.duty)) / DUTY_SE) ** 2
            if cd > 9.0:
                continue
            c += cd
        out.append((int(p.id), c))
    out.sort(key=lambda t: t[1])
    return out


def gate_fix(fix, per_led_px, sigmas_px, led_z_m, bounds, n_params: int, n_leds_min_test: int = 3):
    """The fix with its status set by the gates (see the module notes), and the gate numbers.

    Parameters
    ----------
    fix : Fix
        As the solver returned it ("ok" or "failed").
    per_led_px, sigmas_px : sequence of float
        Reprojection error and centre standard deviation (px) of each LED used.
    led_z_m : sequence of float
        Heights (m) of the LEDs used.
    bounds : ((lo, hi),) * 3 or None
        The room with its margin (m).
    n_params : int
        Pose parameters fitted (:func:`pose_parameters`).
    n_leds_min_test : int
        From this many LEDs on, a fix whose residual cannot be tested
        (``dof <= 0``) is suspect; two LEDs solved exactly always have
        ``dof == 0`` and pass (the pair's IDs are vouched for by the drive gate).

    Returns
    -------
    (Fix, dict)
        The gated fix and ``{"residual": residual_check(...), "gates": [names failed]}``.
    """
    info = {"residual": None, "failed_gates": []}
    if not fix.ok:
        return fix, info
    C = np.asarray(fix.position_m, float)
    if bounds is not None and not all(lo <= c <= hi for c, (lo, hi) in zip(C, bounds)):
        where = ", ".join(f"{lo:.3g}..{hi:.3g}" for lo, hi in bounds)
        info["failed_gates"].append("room")
        return _fail(fix, f"camera at ({', '.join(f'{c:.3g}' for c in C)}) m lies outside the room with its margin "
                          f"(x, y, z in {where} m)"), info
    zmin = float(np.min(led_z_m)) if len(led_z_m) else math.inf
    if not C[2] <= zmin - BELOW_LIGHTS_M:
        info["failed_gates"].append("below_lights")
        return _fail(fix, f"camera at height {C[2]:.3f} m is not {BELOW_LIGHTS_M:g} m below the lowest LED used "
                          f"({zmin:.3f} m)"), info
    rc = residual_check(per_led_px, sigmas_px, n_params)
    info["residual"] = rc
    if rc["passed"] is False:
        info["failed_gates"].append("residual")
        if rc["chi2"] is None:
            return replace(fix, status="suspect", reason="an LED used projects behind the camera"), info
        rms = math.sqrt(float(np.mean(np.square(per_led_px))))
        return replace(fix, status="suspect",
                       reason=f"reprojection residual {rms:.2f} px RMS over {len(per_led_px)} LEDs exceeds the "
                              f"{rc['residual_bound_px']:.2f} px the detection uncertainty allows "
                              f"(chi2 {rc['chi2']:.1f} > {rc['chi2_bound']:.1f}, {rc['dof']} dof, "
                              f"{100 * RESIDUAL_QUANTILE:g} %): an ID, the map or the intrinsics do not fit"), info
    if rc["passed"] is None and len(per_led_px) >= n_leds_min_test:
        info["failed_gates"].append("redundancy")
        return replace(fix, status="suspect",
                       reason=f"{len(per_led_px)} LEDs and {n_params} pose parameters leave the residual no "
                              "redundancy: a wrong ID would not show (give gravity from an IMU, or get a fourth "
                              "LED in view)"), info
    if fix.ambiguous:
        far = [a for a in fix.alternatives if a.get("position_m") is not None and
               float(np.linalg.norm(np.asarray(a["position_m"], float) - C)) > AMBIGUITY_SUSPECT_M]
        if far:
            info["failed_gates"].append("ambiguous")
            d = max(float(np.linalg.norm(np.asarray(a["position_m"], float) - C)) for a in far)
            return replace(fix, status="suspect",
                           reason=f"ambiguous: {len(far)} other pose(s) up to {d:.2f} m away explain the image "
                                  "about as well (see alternatives)"), info
    return fix, info


def _fail(fix, reason):
    return replace(fix, status="failed", reason=reason, position_m=None, yaw_deg=None, residual_px=None,
                   roll_deg=None, pitch_deg=None)


def gate_batch(positions_m, led_z_min_m, bounds) -> tuple:
    """The room and below-the-lights gates on many fixes at once (vectorised).

    Parameters
    ----------
    positions_m : (n, 3) array
        Camera centres (m); rows of failed fixes may hold NaN.
    led_z_min_m : (n,) array
        Height of the lowest LED each fix used (m).
    bounds : ((lo, hi),) * 3 or None

    Returns
    -------
    (in_room, below) : two (n,) bool arrays
    """
    P = np.asarray(positions_m, float).reshape(-1, 3)
    with np.errstate(invalid="ignore"):
        if bounds is None:
            in_room = np.all(np.isfinite(P), axis=1)
        else:
            lo = np.array([b[0] for b in bounds])
            hi = np.array([b[1] for b in bounds])
            in_room = np.all((P >= lo) & (P <= hi), axis=1)
        below = P[:, 2] <= np.asarray(led_z_min_m, float) - BELOW_LIGHTS_M
    return in_room, below
