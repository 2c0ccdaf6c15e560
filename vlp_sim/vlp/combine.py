"""One candidate window through both detection paths, and what is reported (used by :mod:`vlp_sim.vlp.detection`).

A module of its own so that :mod:`vlp_sim.vlp.detection` keeps the sharp-disc path it has
always had; this one decides, per window, between it and the luminaire-envelope
path of :mod:`vlp_sim.vlp.envelope`, and which detections are reported.

Per window (rolling frame, readout lines as rows):

1. The sharp-disc path (:func:`vlp_sim.vlp.disc.analyse_window`) runs first. A
   disc whose edge-time period is precise keeps it; otherwise its line profile also
   goes through :func:`vlp_sim.vlp.stripes.measure_stripes` and the better determined
   period is kept (:func:`disc_stripes`).
2. When sharp striped discs explain the window's light (nothing brighter than a
   fifth of their level, and than 5 noise sigmas of the window's border, is left
   outside them: renders, clean cameras, dim LEDs under noise), that is all.
3. Otherwise the envelope path runs, and each luminaire it finds is matched with the
   discs inside it: one well-fitted disc of a compatible size keeps its (more
   precise) outline; two or more are LEDs that the stripe fill joined; none, or only
   poor fits (fragments of a bulb's glow), leave the luminaire's own outline. A
   luminaire too elongated to be one (a streak, a lit edge) takes the poor discs
   inside it with it.

Reported (:func:`keep`): beacons with a fitted outline (an envelope-only luminaire
needs confidence 0.3: clear stripes); steady lights only as sharp, isolated discs
(a lamp; not the corner of a lit window, which a disc fit can also match), flagged
as no beacon with a confidence under 0.5 and no period. Over the whole frame,
:func:`drop_streak_fragments` then drops the pieces of striped streaks: a luminaire's
light ends at its outline, a streak's goes on along the rolling axis with the same
stripes.

Length: the per-window choice between the two paths and the frame-wide rules of what
is reported are one decision, read together; split, each half would need the other's
thresholds.
"""
from __future__ import annotations

import itertools
import math

import cv2
import numpy as np

from . import envelope, frame_kernels, window_kernels
from .candidates import split_large
from .disc import analyse_window, merge_boxes
from .disc import grey_window as disc_grey_window
from .stripes import measure_stripes

__all__ = ["windows", "window", "keep", "mean_bgr", "drop_streak_fragments", "window_cost",
           "WINDOW_COST", "WINDOW_PX_PER_UNIT", "STRIPES_COST", "NON_BEACON_MAX", "ENVELOPE_MIN_CONF"]

NON_BEACON_MAX = 0.45    # confidence cap of a steady (unmodulated) light
ENVELOPE_MIN_CONF = 0.3  # least confidence of a reported luminaire found by its envelope only
#: A sharp disc inside a luminaire's envelope stands for it only when their centres agree to
#: this fraction of the luminaire's radius (or 3 px): a circle fitted to the bands of a
#: rectangular panel (or to one of its stripes) lands up to half the panel away.
DISC_LUMINAIRE_AGREE = 0.1
BIG_WINDOW = 384         # px: candidate regions larger than this either way ...
BIG_AREA = 1_000_000     # ... and than this (px^2) are reduced to their compact cores
#: Most boxes :func:`windows` joins by greedy passes (more: the pairs at once, with NumPy).
GREEDY_BOXES = 48
_PEEL_FRACTION = 0.2     # light left outside the discs, as a fraction of their level, that needs a look
#: Light beyond a detection's outline along the rolling axis, on its own columns and
#: in its own bright stripes, from this fraction of its level (and brighter than its
#: dark stripes there by STREAK_CONTRAST) makes it a piece of a streak
#: (:func:`drop_streak_fragments`). Measured on the development photos: real
#: luminaires 0.0-0.29 (glow of saturated bulbs), the reflected streak 1.1.
STREAK_LEVEL = 0.5
STREAK_CONTRAST = 0.3


#: Work units of starting one window (crop, sharp-disc pass): the unit of
#: :class:`vlp_sim.vlp.detection.WorkBudget` ...
WINDOW_COST = 1.0
#: ... plus one unit per this many pixels of the window (per-pixel passes over it).
WINDOW_PX_PER_UNIT = 32768


def window_cost(box) -> float:
    """Work units of starting the analysis of a window (r0, r1, c0, c1)."""
    return WINDOW_COST + (box[1] - box[0]) * (box[3] - box[2]) / WINDOW_PX_PER_UNIT
#: Work units of one envelope-normalised stripe fit of a disc's profile (measure_stripes),
#: plus one per 128 lines of the profile.
STRIPES_COST = 2.0


def _merge_bands(boxes, max_gap):
    """Union of boxes (r0, r1, c0, c1) that could be bands of one LED: overlapping across
    the lines by half the narrower one and at most ``max_gap`` lines apart along them
    (a dark stripe) when both are band-like (no longer than ``max_gap`` lines, one
    bright stripe at most), else at most 8 lines apart. Long lit structures then do
    not chain windows across the frame."""
    if len(boxes) > GREEDY_BOXES:
        return _merge_bands_many(boxes, max_gap)
    # Pass by pass over the boxes sorted, each joined to the first merged one it
    # qualifies with (frame_kernels.merge_bands).
    B = frame_kernels.merge_bands(np.asarray(boxes, np.int64).reshape(-1, 4), int(max_gap))
    return [tuple(b) for b in B.tolist()]


def _merge_bands_many(boxes, max_gap):
    """:func:`_merge_bands` for many boxes: the same rule, pairs tested at once with NumPy,
    the connected groups joined, until no pair qualifies (quadratic in the number of
    boxes, which the search caps at :data:`vlp_sim.vlp.candidates.MAX_BLOBS`)."""
    B = np.asarray(boxes, np.int64).reshape(-1, 4)
    while B.shape[0] > 1:
        r0, r1, c0, c1 = B.T
        n = r0.size
        ov = np.minimum(c1[:, None], c1[None, :]) - np.maximum(c0[:, None], c0[None, :])
        w = c1 - c0
        gap = np.maximum(r0[:, None] - r1[None, :], r0[None, :] - r1[:, None])
        band = r1 - r0 <= max_gap
        A = (ov >= 0.5 * np.minimum(w[:, None], w[None, :])) & (
            gap <= np.where(band[:, None] & band[None, :], max_gap, 8))
        np.fill_diagonal(A, False)
        if not A.any():
            break
        # Connected groups: smallest label among neighbours, with pointer jumping.
        lab = np.arange(n)
        while True:
            nl = np.minimum(lab, np.where(A, lab[None, :], n).min(axis=1))
            nl = nl[nl]
            if np.array_equal(nl, lab):
                break
            lab = nl
        _, g = np.unique(lab, return_inverse=True)
        m = int(g.max()) + 1
        out = np.empty((m, 4), np.int64)
        out[:, 0], out[:, 2] = np.iinfo(np.int64).max, np.iinfo(np.int64).max
        out[:, 1], out[:, 3] = np.iinfo(np.int64).min, np.iinfo(np.int64).min
        np.minimum.at(out[:, 0], g, r0)
        np.maximum.at(out[:, 1], g, r1)
        np.minimum.at(out[:, 2], g, c0)
        np.maximum.at(out[:, 3], g, c1)
        B = out
    return [tuple(int(v) for v in b) for b in B]


def windows(blobs, roll_rows: bool, shape_rf, max_gap: int, R, bg, thr_r, s):
    """Analysis windows (rolling frame: r0, r1, c0, c1) from the blobs' boxes (image v0, v1, u0, u1).

    Boxes that could be bands of one LED are joined; a joined region larger than
    ``BIG_WINDOW`` px either way and ``BIG_AREA`` px^2 in all (a lit ceiling, a
    window: analysing it at full resolution would cost more than the rest of the
    frame) is replaced by its compact bright cores
    (:func:`vlp_sim.vlp.candidates.split_large`).
    """

    Hr, Wr = shape_rf
    boxes = [[v0, v1, u0, u1] if roll_rows else [u0, u1, v0, v1] for v0, v1, u0, u1, *_ in blobs]
    out = []
    for r0, r1, c0, c1 in _merge_bands(boxes, max_gap):
        if max(r1 - r0, c1 - c0) > BIG_WINDOW and (r1 - r0) * (c1 - c0) > BIG_AREA:
            out.extend(split_large(R, (r0, r1, c0, c1), bg, thr_r, s, roll_rows, max_gap))
            continue
        size = max(r1 - r0, c1 - c0)
        pad_c = 6
        pad_r = 6 + int(min(0.25 * size, max_gap))  # dark caps of the disc along the rolling axis
        out.append((r0 - pad_r, r1 + pad_r, c0 - pad_c, c1 + pad_c))
    out = [(max(r0, 0), min(r1, Hr), max(c0, 0), min(c1, Wr)) for r0, r1, c0, c1 in out]
    return merge_boxes([list(b) for b in out if b[1] > b[0] and b[3] > b[2]], 0)


def _unexplained(roi, bg, discs, r0, c0):
    """Brightest level (above ``bg``) of ``roi`` outside the discs found in it: a
    luminaire that is no sharp disc (its bands were looked at, but gave no disc), or a
    dimmer one."""
    rest = np.full(roi.shape, 1, np.uint8)
    for m in discs:
        rad = max(m["ext_r"], m["ext_c"]) + 3
        centre = (int(round((m["c"] - c0) * 16)), int(round((m["r_"] - r0) * 16)))
        cv2.circle(rest, centre, int(round(rad * 16)), 0, thickness=-1, shift=4)
    return float(cv2.minMaxLoc(roi, rest)[1]) - bg if rest.any() else 0.0


def _explained(roi, bg, discs, r0, c0, info, limit):
    """Whether the light of ``roi`` outside the ``discs`` stays under ``limit`` above ``bg``
    (from analyse_window's ``info``: the brightest pixel left, or a bound on it)."""
    rest = info["rest_peak"]
    if rest is None:
        return _unexplained(roi, bg, discs, r0, c0) < limit
    if not rest - bg < limit and "rest_exact" in info:
        rest = info["rest_exact"]()   # the bound does not settle it: the pixel itself
    return rest - bg < limit


def _contiguous_profile(lev, nv, rows):
    """A line profile on consecutive lines (missing ones interpolated, weight 0)."""
    r0 = int(rows[0])
    n = int(rows[-1]) - r0 + 1
    if n == rows.size:
        return np.asarray(lev, np.float64), np.asarray(nv, np.float64), r0
    p = np.interp(np.arange(r0, r0 + n), rows, lev)
    w = np.zeros(n)
    w[rows - r0] = nv
    return p, w, r0


def disc_stripes(m, p_max, budget=None):
    """Stripe evidence and period for a sharp disc (``_measure`` result, updated in place).

    A disc whose edge-time fit is precise (at least 4 edges, standard error under 0.3 %
    of the period) keeps it: on flat, sharp discs that fit is exact to ~1e-4.
    Otherwise the disc's line profile also goes through
    :func:`vlp_sim.vlp.stripes.measure_stripes`, and the estimate with the smaller standard
    error is kept.
    """
    lev, nv, rows = m["profile"]
    m["fit"] = None
    m["contrast"] = math.nan
    m["phase_line"] = math.nan
    edge = m["period"] > 0
    if edge and m["n_edges"] >= 4 and m["period_se"] <= 3e-3 * m["period"]:
        m["beacon"], m["period_std"], m["phase_line"] = True, m["period_se"], m["rise"]
        m["contrast"] = min(max(1.0 - m["level_min"] / max(m["level"], 1e-12), 0.0), 1.0)
        return m
    fit = None
    if rows.size >= 8:
        if budget is not None:
            budget.spend(STRIPES_COST + rows.size / 128.0)
        p, w, r0 = _contiguous_profile(lev, nv, rows)
        fit = measure_stripes(np.maximum(p, 0.0), w, p_max=p_max,
                              period_guess=m["period"] if edge else None)
    m["fit"] = fit
    if fit is not None:
        m["contrast"] = fit.contrast
    harmonic = envelope.is_beacon(fit) and _stripe_quality(fit) >= 0.3
    if edge and m["quality"] >= 0.5:
        # Edges repeat on a well-fitted disc: a beacon. Its period is the better
        # determined of the two estimates.
        m["beacon"] = True
        se = m["period_se"] if math.isfinite(m["period_se"]) else 0.25 * m["period"]
        if harmonic and fit.period_std < se:
            m["period"], m["period_std"], m["phase_line"] = fit.period, fit.period_std, fit.phase + r0
        else:
            m["period_std"], m["phase_line"] = se, m["rise"]
        return m
    if harmonic:
        m["beacon"] = True
        m["period"], m["period_std"], m["phase_line"] = fit.period, fit.period_std, fit.phase + r0
        m["duty"] = min(max(fit.duty, 0.0), 1.0) if m["n_edges"] < 3 else m["duty"]
        m["conf"] = m["quality"] * 0.95 * _stripe_quality(fit) * (0.5 if m["touch"] else 1.0)
        return m
    m["period"] = 0.0
    m["period_std"] = 0.0
    # No period. Stripes are seen when a line inside the disc falls below 30 % of the
    # disc's level between lines above 70 % (a dark stripe), or when the level steps
    # between those within a few lines (an exposure ramp); a steady lamp's shading
    # towards its rim does neither.
    # Only a disc shorter than two of the longest periods searched can show stripes
    # without showing their period.
    rel = lev / max(m["level"], 1e-12)
    m["beacon"] = bool(m["striped"] and m["rim_quality"] >= 0.5 and m["ext_r"] <= p_max
                       and (_dark_stripe(rel) or _sharp_step(rel)))
    if not m["beacon"]:
        m["conf"] = min(m["conf"], NON_BEACON_MAX)
    return m


def _dark_stripe(rel):
    """A sample under 0.3 between two samples over 0.7."""
    hi = np.flatnonzero(rel >= 0.7)
    return bool(hi.size >= 2 and np.any(rel[hi[0]:hi[-1] + 1] < 0.3))


def _sharp_step(rel, max_lines=6):
    """A step between under 0.2 and over 0.8 within ``max_lines`` samples (an exposure
    ramp of a few lines, not a shading over tens)."""
    lo = np.flatnonzero(rel <= 0.2)
    hi = np.flatnonzero(rel >= 0.8)
    if lo.size == 0 or hi.size == 0:
        return False
    # Nearest low sample to each high one.
    j = np.searchsorted(lo, hi)
    d = np.full(hi.size, np.inf)
    ok = j < lo.size
    d[ok] = lo[j[ok]] - hi[ok]
    ok = j > 0
    d[ok] = np.minimum(d[ok], hi[ok] - lo[j[ok] - 1])
    return bool(d.min() <= max_lines)


def _stripe_quality(fit):
    """In (0, 1]: how firmly the fitted stripes fix a period (contrast, fit, standard error)."""
    rel = fit.period_std / fit.period
    return (min(fit.contrast / 0.6, 1.0) * min(fit.r2 / 0.8, 1.0) * min(fit.cycles / 2.5, 1.0)
            / (1.0 + (rel / 0.02) ** 2))


def _from_luminaire(lum, r0, c0, shape_rf):
    """A luminaire (:func:`vlp_sim.envelope.analyse_window`) as a detection record."""
    fit = lum["fit"]
    Hr, Wr = shape_rf
    gc, gr = lum["c"] + c0, lum["r_"] + r0
    touch = bool(lum["touch"] or gc - lum["ext_c"] < 0.5 or gc + lum["ext_c"] > Wr - 1.5
                 or gr - lum["ext_r"] < 0.5 or gr + lum["ext_r"] > Hr - 1.5)
    beacon = lum["beacon"]
    r = lum["radius"]
    # Outline quality from the centre's standard error: the ellipse's radial rms over
    # the square root of half its chord ends; the core's centroid (too few chord
    # ends) is taken as good to a third of the radius.
    if math.isfinite(lum["outline_rms"]) and lum["n_outline"] >= 6:
        centre_se = max(lum["outline_rms"], 0.1) * math.sqrt(2.0 / lum["n_outline"])
    elif lum.get("centre_se") is not None:
        # No ellipse (a panel): the core's centroid, checked against the chord midpoints.
        centre_se = lum["centre_se"]
    else:
        centre_se = 0.3 * r
    geo = 1.0 / (1.0 + (centre_se / 1.0) ** 2)
    conf = 0.95 * geo * (_stripe_quality(fit) if beacon else 1.0)
    if touch:
        conf *= 0.5
    if not beacon:
        conf = min(conf, NON_BEACON_MAX)
    return {"c": gc, "r_": gr, "ext_c": lum["ext_c"], "ext_r": lum["ext_r"],
            "area": lum["area"], "stripes": lum["stripes"],
            "duty": min(max(fit.duty, 0.0), 1.0) if fit is not None else 1.0,
            "period": fit.period if beacon else 0.0, "period_std": fit.period_std if beacon else 0.0,
            "conf": conf, "touch": touch, "radius": r, "quality": geo, "level": lum["peak"],
            "beacon": beacon, "contrast": fit.contrast if fit is not None else 0.0,
            "phase_line": lum["phase_line"] + r0 if beacon else math.nan, "method": "envelope", "fit": fit}


def window(frame, box, roll_rows, shape_rf, sigma, floor, thr, d_min, d_max, p_max, budget=None):
    """Detections of one window (module docstring).

    Parameters
    ----------
    frame : vlp_sim.vlp.candidates.Frame
        The frame.
    box : (r0, r1, c0, c1)
        The window in the rolling frame (px; lines are rows there).
    roll_rows : bool
        Whether the rolling frame is the image itself (else its transpose).
    shape_rf : (int, int)
        Shape of the rolling frame.
    sigma, floor, thr : float
        Frame noise, least LED level above the background and search threshold
        (image units): windows whose pixels all stay at or below ``thr`` are skipped.
    d_min, d_max : float
        Diameter range (px).
    p_max : float
        Longest stripe period searched (lines).
    budget : vlp_sim.vlp.detection.WorkBudget, optional
        Work left for the frame: discs and luminaires are measured while it lasts.

    Returns
    -------
    list of dict
        Detection records in rolling-frame pixels (``c`` across the lines, ``r_``
        along), before de-duplication, :func:`keep` and the glow test.
    """

    r0, r1, c0, c1 = box
    if (not frame.colour and frame.img.dtype == np.uint8 and 0 <= r0 < r1 <= shape_rf[0]
            and 0 <= c0 < c1 <= shape_rf[1] and (r1 - r0) * (c1 - c0) * 255 < 2 ** 31):
        # An 8-bit grey frame: the window's pixels, its levels and its first peel in one
        # call (the values of the steps below and of analyse_window's first peel).
        if r1 - r0 < 2 or c1 - c0 < 3:
            return []
        code, roi, free, peak, bg, noise_floor, res, recs, bound = disc_grey_window(
            frame.img, roll_rows, box, shape_rf, thr, floor, d_min, d_max, budget)
        if code == 0:
            return []
        return _window_discs(frame, box, roll_rows, shape_rf, sigma, floor, d_min, d_max, p_max, budget, roi, roi,
                             peak, bg, noise_floor, (free, res, recs, bound) if code == 2 else None)
    native = frame.crop_grey(r0, r1, c0, c1, native=True) if roll_rows else frame.crop_grey(c0, c1, r0, r1, native=True)
    if not roll_rows:
        # One contiguous transposed copy (OpenCV's is the fastest), shared by the float
        # window and the integral below.
        native = cv2.transpose(np.ascontiguousarray(native))
    if native.shape[0] < 2 or native.shape[1] < 3:
        return []
    # The background is the median of the window's border ring. The window's own noise
    # comes from the upper spread of its border (the frame's estimate misses noise
    # clipped at black), on the sides inside the image (an LED cut by the image edge lies
    # on that side): a peak within 5 sigma (10^4 pixels' noise reaches ~4) is noise, not
    # light for another peel or an unexplained luminaire. Line sums are differences of
    # the window's float64 integral, or, for 8-bit windows, sums of the pixels.
    inside = (r0 > 0, r1 < shape_rf[0], c0 > 0, c1 < shape_rf[1])
    if native.dtype == np.uint8 and native.size * 255 < 2 ** 31:
        # The levels in one compiled pass (window_kernels.window_levels: the same values);
        # the sharp-disc path reads the 8-bit pixels themselves, and a float copy is made
        # only for the envelope path.
        peak, bg, p50, p75 = window_kernels.window_levels(native, float(thr), *inside)
        if not peak > thr:
            return []
        # (One contiguous copy: the kernels' loops vectorise on it.) The kernels sum the
        # lines they measure from its pixels (disc_kernels.line_sum): no integral image.
        roi = np.ascontiguousarray(native)
        S = roi
    else:
        peak = float(cv2.minMaxLoc(native)[1]) if native.flags.c_contiguous or roll_rows else float(native.max())
        if not peak > thr:
            return []
        roi = np.ascontiguousarray(native, dtype=np.float32)
        ring = np.concatenate((roi[0], roi[-1], roi[:, 0], roi[:, -1]))
        k50, k75 = ring.size // 2, (3 * ring.size) // 4
        part = np.partition(ring, (k50, k75))
        bg = float(part[k50])
        sides = [a for a, ok in zip((roi[0], roi[-1], roi[:, 0], roi[:, -1]), inside) if ok]
        if len(sides) < 4:
            inner = np.concatenate(sides) if sides else ring[:1]
            k50, k75 = inner.size // 2, (3 * inner.size) // 4
            part = np.partition(inner, (k50, k75))
        p50, p75 = float(part[k50]), float(part[k75])
        S = cv2.integral(roi, sdepth=cv2.CV_64F)
    noise_floor = 5.0 * (p75 - p50) / 0.674
    return _window_discs(frame, box, roll_rows, shape_rf, sigma, floor, d_min, d_max, p_max, budget, roi, S, peak, bg,
                         noise_floor, None)


def _window_discs(frame, box, roll_rows, shape_rf, sigma, floor, d_min, d_max, p_max, budget, roi, S, peak, bg,
                  noise_floor, pre):
    """:func:`window` from the window's pixels ``roi`` (and ``S``: its integral, or
    itself when 8-bit), peak, background and noise floor on: the sharp-disc path (``pre``:
    its first peel, made), then the envelope path when the discs do not explain the light."""
    r0, r1, c0, c1 = box
    info = {}
    discs = analyse_window(roi, (r0, c0), shape_rf, max(floor, noise_floor), d_min, d_max, bg, S, peak, budget, info,
                           pre)
    for m in discs:
        disc_stripes(m, p_max, budget)
    if discs and all(m["beacon"] and m["quality"] >= 0.5 for m in discs) and _explained(
            roi, bg, discs, r0, c0, info, max(_PEEL_FRACTION * max(m["level"] for m in discs), noise_floor)):
        # Sharp striped discs explain the window's light (renders, clean cameras): the
        # envelope path would find the same LEDs, less precisely.
        return discs
    refused = budget.refused if budget is not None else 0
    if roi.dtype != np.float32:
        roi = roi.astype(np.float32)
    lums = envelope.analyse_window(roi, bg, sigma, floor, p_max=p_max, d_min=d_min, d_max=d_max,
                                    edge_valid=(c0 > 0, c1 < shape_rf[1]), budget=budget)
    # The work cap stopped the envelope pass: what it did not see may hold luminaires whose
    # weak "discs" are fragments (a panel's stripes), so only confident discs stand alone.
    cut_short = budget is not None and budget.refused > refused
    out, used = [], set()
    for lum in lums:
        lc, lr = lum["c"] + c0, lum["r_"] + r0
        if lum["rejected"]:
            # Not a luminaire (a streak, a lit edge): the discs inside it are its
            # fragments, unless they are sharp and cover most of it (LEDs in a row
            # along the rolling axis, joined by the stripe fill).
            bx0, by0, bx1, by1 = lum["core_box"]
            ins = [i for i, m in enumerate(discs)
                   if bx0 - 2 <= m["c"] - c0 <= bx1 + 2 and by0 - 2 <= m["r_"] - r0 <= by1 + 2]
            if ins and _coverage(lum["core"], (bx0 + c0, by0 + r0), [discs[i] for i in ins]) < 0.7:
                used.update(ins)
            continue
        inside = [i for i, m in enumerate(discs)
                  if math.hypot(m["c"] - lc, m["r_"] - lr) < max(lum["radius"], m["radius"]) + 2.0]
        # A disc cut by the image border has a short arc (low quality): it still wins
        # when the luminaire is cut there too.
        bx0, by0, bx1, by1 = lum["core_box"]
        lum_cut = (c0 + bx0 <= 1 or c0 + bx1 >= shape_rf[1] - 2 or r0 + by0 <= 1 or r0 + by1 >= shape_rf[0] - 2)
        good = [i for i in inside if discs[i]["quality"] >= 0.3
                or (lum_cut and discs[i]["touch"] and discs[i]["rim_quality"] >= 0.5)]
        used.update(inside)
        apart = all(math.hypot(discs[i]["c"] - discs[j]["c"], discs[i]["r_"] - discs[j]["r_"])
                    >= 0.8 * (discs[i]["radius"] + discs[j]["radius"]) for i, j in itertools.combinations(good, 2))
        if len(good) >= 2 and apart:
            # Two LEDs close together along the rolling axis, joined by the stripe fill.
            out.extend(discs[i] for i in good)
        elif len(good) >= 2:
            # Overlapping "discs": circles fitted to the stripes of one luminaire that is no
            # disc (a rectangular panel); the envelope has its outline.
            out.append(_from_luminaire(lum, r0, c0, shape_rf))
        elif len(good) == 1 and 0.6 <= discs[good[0]]["radius"] / max(lum["radius"], 1e-9) <= (
                math.inf if discs[good[0]]["touch"] else 1.6) and (
                discs[good[0]]["touch"] or math.hypot(discs[good[0]]["c"] - lc, discs[good[0]]["r_"] - lr)
                <= max(3.0, DISC_LUMINAIRE_AGREE * lum["radius"])):
            # (At the image border the envelope sees only the visible part.)
            m = discs[good[0]]
            fit = lum["fit"]
            if not m["beacon"] and lum["beacon"]:
                # The disc's own profile missed the stripes the luminaire's support shows.
                m.update(beacon=True, period=fit.period, period_std=fit.period_std, contrast=fit.contrast,
                         phase_line=lum["phase_line"] + r0, fit=fit,
                         conf=m["quality"] * 0.95 * _stripe_quality(fit) * (0.5 if m["touch"] else 1.0))
            elif m["beacon"] and lum["beacon"] and m["period"] > 0 and fit.period_std < m["period_std"]:
                # The support (glow included) spans more lines than the disc: a better period.
                m.update(period=fit.period, period_std=fit.period_std, phase_line=lum["phase_line"] + r0, fit=fit)
            out.append(m)
        else:
            out.append(_from_luminaire(lum, r0, c0, shape_rf))
    out.extend(m for i, m in enumerate(discs) if i not in used and (not cut_short or m["quality"] >= 0.5))
    for m in out:
        m.setdefault("bg", bg)
        if m.get("method") == "disc" and not m["beacon"] and m["quality"] >= 0.5:
            m["isolated"] = _isolated(frame, roll_rows, bg, m)
    return out


def _coverage(core, origin, discs):
    """Fraction of the pixels of ``core`` (bool mask at ``origin`` = (c, r), rolling frame) inside ``discs``."""
    cov = np.zeros(core.shape, np.uint8)
    for m in discs:
        if m["rim_quality"] < 0.5:
            continue
        centre = (int(round((m["c"] - origin[0]) * 16)), int(round((m["r_"] - origin[1]) * 16)))
        cv2.circle(cov, centre, int(round(m["radius"] * 16)), 1, thickness=-1, shift=4)
    n = int(np.count_nonzero(core))
    return float(np.count_nonzero(cov.view(bool) & core)) / n if n else 0.0


def _isolated(frame, roll_rows, bg, m):
    """Whether a disc stands out from its surroundings: a ring from 1.25 to 1.5 radii (+1 to
    +3 px) around it stays under a quarter of its level. A lamp does; a corner of a lit
    wall or window, which a disc fit can also match, does not. At least a fifth of the
    ring must lie in the frame."""
    c, r, rad = m["c"], m["r_"], m["radius"]
    cx, cy = (c, r) if roll_rows else (r, c)
    r_in, r_out = 1.25 * rad + 1.0, 1.5 * rad + 3.0
    x0, x1 = max(int(cx - r_out), 0), min(int(cx + r_out) + 2, frame.W)
    y0, y1 = max(int(cy - r_out), 0), min(int(cy + r_out) + 2, frame.H)
    if x1 <= x0 or y1 <= y0:
        return False
    yy, xx = np.ogrid[y0:y1, x0:x1]
    d2 = (xx - cx) ** 2 + (yy - cy) ** 2
    ring = (d2 >= r_in * r_in) & (d2 <= r_out * r_out)
    if ring.sum() < 0.2 * math.pi * (r_out * r_out - r_in * r_in):
        return False
    return float(frame.crop_grey(y0, y1, x0, x1)[ring].mean()) - bg < 0.25 * m["level"]


def keep(m):
    """Whether a detection is reported: beacons with a fitted outline; steady lights only as sharp discs."""
    if m.get("method") == "disc":
        # A short arc fixes a disc poorly (low quality); at the image border that is
        # expected, elsewhere it is a fragment of something larger.
        if m["beacon"]:
            return m["rim_quality"] >= 0.3 and (m["quality"] >= 0.3 or (m["touch"] and m["rim_quality"] >= 0.8))
        return m["quality"] >= 0.5 and m.get("isolated", False)
    # Without a sharp outline a luminaire counts only when its stripes are clear.
    return bool(m["beacon"]) and m["conf"] >= ENVELOPE_MIN_CONF


def mean_bgr(frame, bbox, center, m):
    """Mean B, G, R of the luminaire's lit pixels: inside its outline, above half its level.

    For a grey frame and a sharp disc, its plateau (the level of its fully lit
    lines, measured already) stands for all three.
    """
    if not frame.colour and m.get("method") == "disc" and "bg" in m:
        g = float(m["level"] + m["bg"])
        return (g, g, g)
    u0, v0, u1, v1 = bbox
    px = frame.crop(v0, v1 + 1, u0, u1 + 1)
    if px.size == 0:
        return (0.0, 0.0, 0.0)
    grey = cv2.cvtColor(px, cv2.COLOR_BGR2GRAY) if px.ndim == 3 else px
    inside = np.zeros(grey.shape, np.uint8)
    rad = max(m["radius"], 1.0)
    cv2.circle(inside, (int(round((center[0] - u0) * 16)), int(round((center[1] - v0) * 16))),
               int(round(rad * 16)), 1, thickness=-1, shift=4)
    if not inside.any():
        inside[:] = 1
    top = cv2.minMaxLoc(grey, inside)[1]
    lit = cv2.compare(grey, 0.5 * top, cv2.CMP_GT) & inside
    mean = cv2.mean(px, lit if lit.any() else inside)
    if px.ndim == 3:
        return (float(mean[0]), float(mean[1]), float(mean[2]))
    return (float(mean[0]),) * 3



def _continued(frame, roll_rows, m, others):
    """Whether the light on a detection's own columns continues beyond its outline along the
    rolling axis with its own stripes (:func:`drop_streak_fragments`).

    On the columns of its outline (across the lines), the lines within 1.25 periods
    (+2) beyond each end of the outline (+1 line), less the pixels inside the outlines
    of ``others`` (+2 px), each give the mean of their brightest half of pixels: light
    as wide as half the outline, wherever it lies across it (a streak tilted against
    the rolling axis leaves the outline's middle columns; a thinner one touching a
    lamp does not count). The
    detection's stripes, extrapolated (period, phase, duty), split those lines: ones
    in the middle 60 % of a predicted bright stripe and of a dark one. The light
    continues on a side when the bright ones' median reaches :data:`STREAK_LEVEL` of
    the detection's level and exceeds the dark ones' by :data:`STREAK_CONTRAST`.
    """
    P = m["period"]
    if not (m["beacon"] and P > 0 and math.isfinite(m.get("phase_line", math.nan))):
        return False
    Hr, Wr = (frame.H, frame.W) if roll_rows else (frame.W, frame.H)
    c, r, ec, er = m["c"], m["r_"], m["ext_c"], m["ext_r"]
    ca, cb = max(int(math.ceil(c - ec)), 0), min(int(math.floor(c + ec)) + 1, Wr)
    if cb - ca < 2:
        return False
    k_top = max((cb - ca) // 2, 2)
    L = int(math.ceil(1.25 * P)) + 2
    D = min(max(m["duty"], 0.05), 0.95)
    level = max(m["level"], 1e-12)
    cc = None
    for side in (-1, 1):
        edge = r + side * (er + 1.0)
        lo, hi = (math.floor(edge) - L, math.floor(edge)) if side < 0 else (math.ceil(edge), math.ceil(edge) + L)
        lo, hi = max(lo, 0), min(hi, Hr)
        if hi - lo < 2:
            continue
        raw = frame.crop_grey(lo, hi, ca, cb, native=True) if roll_rows else frame.crop_grey(ca, cb, lo, hi, native=True)
        if float(cv2.minMaxLoc(raw)[1]) - m["bg"] < STREAK_LEVEL * level:
            continue    # nothing that bright beyond the outline (renders, most lamps)
        blk = raw.astype(np.float32) if roll_rows else raw.T.astype(np.float32)
        lines = np.arange(lo, hi)
        if cc is None:
            cc = np.arange(ca, cb)
        free = np.ones(blk.shape, bool)
        for k in others:
            if k is not m:
                d2 = (((cc[None, :] - k["c"]) / (k["ext_c"] + 2.0)) ** 2
                      + ((lines[:, None] - k["r_"]) / (k["ext_r"] + 2.0)) ** 2)
                free &= d2 > 1.0
        good = free.sum(axis=1) >= min(2 * k_top, cb - ca)
        top = -np.sort(np.where(free, -blk, np.inf), axis=1)[:, :k_top]
        prof = (np.where(good, top.mean(axis=1), 0.0) - m["bg"]) / level
        fr = ((lines - m["phase_line"]) / P) % 1.0
        bright = prof[good & (fr >= 0.2 * D) & (fr <= 0.8 * D)]
        dark = prof[good & (fr >= D + 0.2 * (1 - D)) & (fr <= D + 0.8 * (1 - D))]
        if bright.size and dark.size:
            b, d = float(np.median(bright)), float(np.median(dark))
            if b >= STREAK_LEVEL and b - d >= STREAK_CONTRAST:
                return True
    return False


def drop_streak_fragments(frame, roll_rows, found):
    """Drop detections that are pieces of a longer striped streak (a reflection on a fixture).

    A luminaire's image ends at its outline: beyond it along the rolling axis, on its
    own columns, there is at most its glow, which lies under half its level outside the
    half-level outline. A fitted disc (or outline) whose light continues there at
    :data:`STREAK_LEVEL` or more of its level with its own stripes (bright where they
    put bright lines, dark where dark, :func:`_continued`) is a piece of something
    longer: a streak reflected by a fixture, read on the same lines as the lamp.
    Light inside another reported detection's outline does not count (two LEDs close
    together along the rolling axis, in phase); the test is repeated until nothing
    more is dropped, so that pieces of one streak do not vouch for each other.
    """
    keep = list(found)
    look = [True] * len(keep)
    if keep and not frame.colour and all("level" in m and "bg" in m for m in keep):
        # Most detections have nothing that bright beyond their outline: one call finds
        # those that have (the first test of _continued, for all at once).
        det = np.array([[m["c"], m["r_"], m["ext_c"], m["ext_r"], m["period"], m.get("phase_line", math.nan),
                         1.0 if m["beacon"] else 0.0, m["level"], m["bg"]] for m in keep], np.float64)
        look = frame_kernels.streak_sides(frame.img, roll_rows, det, STREAK_LEVEL).tolist()
    looked = {id(m) for m, lk in zip(keep, look) if lk}
    while True:
        nxt = [m for m in keep if not (id(m) in looked and _continued(frame, roll_rows, m, keep))]
        if len(nxt) == len(keep):
            return keep
        keep = nxt
