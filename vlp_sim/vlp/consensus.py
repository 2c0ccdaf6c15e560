"""Positioning among many lights: consensus over ID hypotheses and subsets (docs/design.md section 21).

:func:`consensus_fix` turns detections with candidate IDs into one gated fix:

1. **Hypotheses.** Each detection carries the IDs it may be (the decoder's or
   the classifier's choice and the other entries whose drive the stripes are
   consistent with), and each ID the luminaires that carry it (one in most
   scenes; several in a building whose IDs repeat, ``Scene.positions_of``).
2. **Association (RANSAC over pairs, exhaustive at these sizes).** Every pair
   of the most confident detections, with every pair of their candidate
   luminaires no farther apart than the camera can see at once, is solved by
   the exact two-LED solver (with gravity when known); the pose projects every
   candidate luminaire of every detection, and a detection is an inlier of the
   hypothesis when one of its candidates lands within the association
   tolerance. The hypotheses with the largest inlier score (1 per inlier under
   its first ID, :data:`SECOND_CHOICE_WEIGHT` under another; then the smallest
   summed error) win.
3. **Placements.** Where IDs repeat on a tiling, a patch of IDs fits at every
   copy of the tile: the neighbours make the IDs consistent with each other
   but cannot say which copy was seen. The winning hypotheses are grouped by
   camera position; several groups are several placements. A prior position
   (``near_xy``, known to better than half the reuse distance) chooses one;
   without it the fix is "suspect" and lists the other placements.
4. **Refinement and subsets.** The inliers are solved with the requested
   method and gated (:func:`vlp_sim.vlp.gates.gate_fix`). When the residual
   gate fails, every subset leaving out one LED (then two, from five LEDs on)
   is tried; the largest subset that passes, then the smallest chi-square,
   is kept, and the fix lists the LEDs it dropped. Where only two of three or
   more identified LEDs agree, the fix is "suspect": any pair fits exactly, so
   the wrong one cannot be told; so is, without gravity, a fix whose kept LEDs
   fit exactly (three under PnP) while others identified disagree.
5. **Uncertainty.** Every fix carries ``checks["position_sigma_m"]``: the x, y, z
   standard deviations (m) that the LEDs' image uncertainty gives
   (:func:`vlp_sim.vlp.gates.position_sigma_m`).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np

from .gates import (LEVEL_TILT_SIGMA_DEG, gate_fix, image_sigma_px, level_assumption_m, level_check,
                    pose_parameters, position_sigma_m)
from .solver import Fix, solve_pose
from .solver_batch import solve_exact_batch

__all__ = ["consensus_fix", "ASSOC_TOL_F", "ASSOC_TOL_F_GRAVITY", "PAIR_LEDS"]

#: Association tolerance (fraction of the focal length, px/px) without gravity:
#: the exact pair solver assumes a level camera, and a tilt of up to ~10 deg moves
#: the other LEDs' predicted images by up to about this much.
ASSOC_TOL_F = 0.2

#: The same with gravity known (the pair pose is then exact up to centre noise).
ASSOC_TOL_F_GRAVITY = 0.03

#: Pair hypotheses are drawn from the this-many most confident detections.
PAIR_LEDS = 6

#: Weight of an inlier under a detection's second (or later) candidate ID.
SECOND_CHOICE_WEIGHT = 0.5

#: Two winning hypotheses whose camera positions differ by more than this (m)
#: are different placements.
PLACEMENT_SEPARATION_M = 1.0


def consensus_fix(px, sigmas, hyps, positions, camera, method="auto", gravity=None, bounds=None,
                  near_xy=None, reuse_m=math.inf, view_m=math.inf, confidences=None, level_known=False) -> tuple:
    """One gated fix from detections with candidate IDs (see the module notes).

    Parameters
    ----------
    px : list of (u, v)
        Detected centres (px).
    sigmas : list of float
        Their standard deviations (px, :func:`~vlp_sim.vlp.gates.centre_sigma_px`).
    hyps : list of list of int
        Candidate IDs per detection, most likely first (empty: not identified).
    positions : dict
        LED-ID -> (m, 3) array of the positions (m) of the luminaires with it.
    camera : Camera
    method, gravity, bounds
        As for :func:`vlp_sim.solve_pose` (``bounds``: the room with margin).
    near_xy : (x, y), optional
        A prior camera position (m), needed where IDs repeat.
    reuse_m : float
        Smallest distance between luminaires sharing an ID (m); inf when unique.
    view_m : float
        Largest distance (m) between two luminaires seen in one frame.
    confidences : list of float, optional
        Detection confidences (pair hypotheses come from the most confident).
    level_known : bool
        The scene's mount holds the camera level (:func:`vlp_sim.vlp.gates.level_check`).

    Returns
    -------
    (Fix, list of (int, int, ndarray))
        The gated fix (``leds_used`` are LED-IDs, ``dropped`` the detections
        left out) and the assignment actually used: (detection index, ID,
        luminaire position).
    """
    n = len(px)
    cands = [[(lid, np.asarray(p, float)) for lid in h for p in np.asarray(positions.get(lid, ()), float).reshape(-1, 3)]
             for h in hyps]
    # An inlier counts 1 under the detection's first ID, SECOND_CHOICE_WEIGHT under another: on a
    # grid whose neighbouring luminaires carry neighbouring drives, the second choices of every LED
    # can describe the whole patch shifted by one luminaire, as consistent geometrically as the truth.
    weight = [{lid: (1.0 if r == 0 else SECOND_CHOICE_WEIGHT) for r, lid in enumerate(h)} for h in hyps]
    usable = [k for k in range(n) if cands[k]]
    if len(usable) < 2:
        ids = [hyps[k][0] for k in usable]
        return Fix.failed(f"only one LED ({ids[0]!r}) identified: need at least 2" if ids else "no LEDs identified",
                          method, ids), []
    single = all(len(cands[k]) == 1 for k in usable)
    if single and len(usable) == 2:
        assign = [(k, *cands[k][0]) for k in usable]
        placements = [(None, assign)]
    else:
        placements = _associate(px, cands, usable, camera, gravity, bounds, view_m, confidences, weight)
        if not placements and single:
            # No pair solves level (a strongly tilted camera): with one candidate each, the
            # refinement's residual gate is the only consistency test left.
            placements = [(None, [(k, *cands[k][0]) for k in usable])]
        if not placements:
            return Fix.failed(f"no pair of the {len(usable)} identified LEDs gives a pose inside the room",
                              method, [hyps[k][0] for k in usable]), []
    chosen, notes = placements[0], ""
    if len(placements) > 1 and near_xy is not None:
        d = [math.hypot(C[0] - near_xy[0], C[1] - near_xy[1]) for C, _ in placements]
        chosen = placements[int(np.argmin(d))]
        if min(d) > reuse_m / 2:
            return Fix.failed(f"no placement of the IDs lies within {reuse_m / 2:g} m of the prior position "
                              f"({near_xy[0]:g}, {near_xy[1]:g}) m (nearest {min(d):.2f} m)", method), []
        placements = [chosen]
    fix, used = _refine(px, sigmas, chosen[1], camera, method, gravity, bounds)
    dropped = [{"center_px": [float(px[k][0]), float(px[k][1])],
                "led_id": hyps[k][0] if hyps[k] else None,
                "reason": "not identified" if not cands[k] else "fits no pose of the others (wrong ID or a reflection)"}
               for k in range(n) if k not in {a[0] for a in used} and cands[k]]
    fix = replace(fix, dropped=tuple(dropped))
    if fix.status == "ok" and len(used) < 3 <= len(usable):
        # Two of three agree: any pair fits exactly, so which LED is wrong cannot be told.
        fix = replace(fix, status="suspect",
                      reason=f"only {len(used)} of the {len(usable)} identified LEDs agree on a pose: which ID is "
                             "wrong cannot be told")
    elif (fix.status == "ok" and gravity is None and len(used) < len(usable)
          and fix.checks.get("passed", True) is None):
        # The LEDs kept fit exactly (no redundancy) and the others disagree: the kept ones may be
        # the wrong ones just as well. (With gravity, each kept LED was also within the tight
        # gravity tolerance of the pair poses: a test that a wrong triple fails.)
        fix = replace(fix, status="suspect",
                      reason=f"{len(used)} of the {len(usable)} identified LEDs fit a pose exactly (no redundancy "
                             f"left to test it) and the other {len(usable) - len(used)} disagree: which IDs are wrong "
                             "cannot be told")
    fix = level_check(fix, gravity, level_known)
    if len(placements) > 1 and fix.status != "failed":
        others = [C for C, _ in placements[1:]]
        alts = tuple({"position_m": [float(c) for c in C], "yaw_deg": None, "roll_deg": None, "pitch_deg": None,
                      "residual_px": None} for C in others)
        fix = replace(fix, status="suspect", ambiguous=True, alternatives=alts + tuple(fix.alternatives),
                      reason=f"LED-IDs repeat every {reuse_m:g} m: {len(placements)} placements of the IDs seen fit "
                             f"equally well (camera near {', '.join(_xy(C) for C, _ in placements)}); give a prior "
                             f"position known to within {reuse_m / 2:g} m (near)" + notes)
    return fix, used


def _xy(C):
    return f"({C[0]:.1f}, {C[1]:.1f})"


def _associate(px, cands, usable, camera, gravity, bounds, view_m, confidences, weight):
    """Placements: [(camera position, [(k, id, position), ...])], best first."""
    order = sorted(usable, key=lambda k: -(confidences[k] if confidences is not None else 0.0))[:PAIR_LEDS]
    tol = (ASSOC_TOL_F_GRAVITY if gravity is not None else ASSOC_TOL_F) * float(camera.fx)
    # Every candidate of every usable detection, flattened for one projection per pose.
    flat = [(k, lid, p) for k in usable for lid, p in cands[k]]
    P = np.array([p for _, _, p in flat], float)
    owner = np.array([k for k, _, _ in flat])
    obs_px = np.array([px[k] for k, _, _ in flat], float)
    # Every pair hypothesis at once (the batch exact solver: the same fixes as one
    # solve_pose call each, ~100x faster; the room bounds are only a check on the
    # exact solution, applied after). Keys of the map are indices into ``flat``.
    start = {}
    for j, (k, _, _) in enumerate(flat):
        start.setdefault(k, j)
    ids, pix = [], []
    for a, b in itertools.combinations(order, 2):
        for ja, (_, pa) in enumerate(cands[a]):
            for jb, (_, pb) in enumerate(cands[b]):
                if math.hypot(pa[0] - pb[0], pa[1] - pb[1]) > view_m or np.array_equal(pa, pb):
                    continue
                ids.append((start[a] + ja, start[b] + jb))
                pix.append((px[a], px[b]))
    if not ids:
        return []
    lmap = {j: P[j] for j in range(len(flat))}
    batch = solve_exact_batch(np.array(ids, dtype=object), np.array(pix, float), lmap, camera, gravity=gravity)
    keep = batch.ok.copy()
    if bounds is not None:
        for axis, (lo, hi) in enumerate(bounds):
            keep &= (batch.position_m[:, axis] >= lo) & (batch.position_m[:, axis] <= hi)
    scored = []
    for i in np.flatnonzero(keep):
        f = batch.fix(i)
        pose = f.pose
        zc = camera.to_camera(P, pose)[:, 2]
        uv = camera.project(P, pose)
        err = np.where(zc > 0, np.hypot(*(uv - obs_px).T), np.inf)
        best = {}
        for j in np.argsort(err):
            k = int(owner[j])
            if err[j] > tol:
                break
            if k not in best:
                best[k] = j
        # One luminaire explains at most one detection: keep the closer.
        seen = {}
        for k, j in sorted(best.items(), key=lambda kv: err[kv[1]]):
            key = tuple(np.round(P[j], 6))
            if key not in seen:
                seen[key] = k
        assign = [(k, flat[best[k]][1], flat[best[k]][2]) for k in sorted(seen.values())]
        if len(assign) < 2:
            continue
        cost = float(sum(min(err[best[k]], tol) for k, _, _ in assign))
        score = round(sum(weight[k][lid] for k, lid, _ in assign), 6)
        scored.append((score, cost, np.asarray(f.position_m), assign))
    if not scored:
        return []
    top = max(s[0] for s in scored)
    scored = sorted((s for s in scored if s[0] == top), key=lambda s: s[1])
    placements = []
    for _, _, C, assign in scored:
        if all(np.hypot(*(C[:2] - Q[:2])) > PLACEMENT_SEPARATION_M for Q, _ in placements):
            placements.append((C, assign))
    return placements


def _solve_gated(px, sigmas, assign, camera, method, gravity, bounds):
    ids = [k for k, _, _ in assign]
    obs = [(k, px[k]) for k in ids]
    lmap = {k: p for k, _, p in assign}
    fix = solve_pose(obs, lmap, camera, method=method, gravity=gravity, bounds=bounds)
    p = pose_parameters(fix.method or method, gravity)
    if fix.ok:
        R = fix.pose
        P = np.array([lmap[k] for k in ids], float)
        uv = camera.project(P, R)
        zc = camera.to_camera(P, R)[:, 2]
        per = np.where(zc > 0, np.hypot(*(uv - np.array([px[k] for k in ids], float)).T), np.inf)
        sig = image_sigma_px([sigmas[k] for k in ids], float(camera.fx), zc)
    else:
        per = np.full(len(ids), np.inf)
        sig = np.asarray([sigmas[k] for k in ids], float)
    # Three LEDs under PnP leave the residual no redundancy; they were still checked against each
    # other by the association (each within the association tolerance of a pair's pose), so they
    # pass like a two-LED pair does (the checks say the residual was untested).
    gated, info = gate_fix(fix, per, sig, [lmap[k][2] for k in ids], bounds, p,
                           n_leds_min_test=4)
    checks = dict(info["residual"] or {})
    checks["failed_gates"] = info["failed_gates"]
    if fix.ok:
        P = np.array([lmap[k] for k in ids], float)
        checks["position_sigma_m"] = position_sigma_m(fix.pose, P, sig, camera, p == 6)
        if p == 4 and gravity is None:
            # A level solver without gravity: the real tilt is a bias no residual of two LEDs shows.
            checks["level_assumed"] = True
            shift = level_assumption_m(fix.position_m, P)
            checks["shift_per_deg_tilt_m"] = shift
            sig_xyz = checks["position_sigma_m"]
            if sig_xyz is not None:
                # The assumed level is good to LEVEL_TILT_SIGMA_DEG about each axis: it moves the
                # fix sideways by the distance to the LEDs times the tilt.
                t = shift * LEVEL_TILT_SIGMA_DEG
                checks["position_sigma_m"] = [math.hypot(sig_xyz[0], t), math.hypot(sig_xyz[1], t), sig_xyz[2]]
    gated = replace(gated, leds_used=tuple(lid for _, lid, _ in assign), checks=checks)
    return gated


def _rank(fix):
    # ok before suspect before failed; then more LEDs; then the smaller chi-square per dof.
    order = {"ok": 0, "suspect": 1, "failed": 2}[fix.status]
    c = fix.checks.get("chi2")
    dof = fix.checks.get("dof") or 1
    return (order, -len(fix.leds_used), (c / max(dof, 1)) if c is not None else math.inf)


def _refine(px, sigmas, assign, camera, method, gravity, bounds):
    """The gated fix of the assignment, or of its best subset when the residual gate fails."""
    fix = _solve_gated(px, sigmas, assign, camera, method, gravity, bounds)
    if fix.status == "ok" or "residual" not in fix.checks.get("failed_gates", ()) or len(assign) < 3:
        return fix, assign
    best, best_assign = fix, assign
    for drop in (1, 2):
        if len(assign) - drop < (3 if drop == 1 else 4):
            break
        tried = []
        for sub in itertools.combinations(assign, len(assign) - drop):
            f = _solve_gated(px, sigmas, list(sub), camera, method, gravity, bounds)
            tried.append((f, list(sub)))
        tried.sort(key=lambda t: _rank(t[0]))
        if tried and tried[0][0].status == "ok":
            return tried[0]
        if tried and _rank(tried[0][0]) < _rank(best):
            best, best_assign = tried[0]
    return best, best_assign
