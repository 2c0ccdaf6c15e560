"""Luminaires that are not sharp discs: real lamps in camera photos (used by :mod:`vlp_sim.vlp.combine`).

A module of its own because :mod:`vlp_sim.vlp.detection` holds the sharp-disc path
(exact chord-end circle fits for rendered LEDs) and is long already; what real
photos need on top of it lives here: luminaires segmented on their brightness
envelope, their outline, their stripes, and the glow test.

Real luminaires are rarely flat discs: bulbs have a saturated core whose
brightness falls over tens of lines into a soft glow that still carries the
stripes, diffusers vignette, JPEG and demosaicking add blocks and colour, and
lamps light the fixture around them. Per window of the frame (:func:`analyse_window`,
in the rolling frame, where readout lines are rows and stripes horizontal):

1. **Core.** The brightest pixel not explained yet and its connected pixels above
   half of it (``cv2.floodFill``) form a *core*: one bright stripe across a striped
   luminaire, or the whole of a steady one.
2. **Fill the stripes** (:func:`_refill`). On the core's columns, the line profile
   over the lines the luminaire lights (bright runs continuing the core along the
   rolling axis, within about its width) gives the luminaire's own period
   (:func:`vlp_sim.vlp.stripes.measure_stripes`); a grey closing along the rolling axis
   one period long then fills its dark stripes with the level of the bright ones
   around them, its brightness envelope, and the core is taken again on it. Each
   luminaire gets its own fill: a neighbour with a shorter period does not set it.
3. **Support and outline.** The envelope's component above 5 % of the peak is the
   luminaire's *support* (glow included). On the core's fully lit lines (their
   level within 20 % of the envelope, and the line profile of step 4 within 10 % of
   its own envelope, which still tells an exposure ramp where the core saturates),
   the sub-pixel crossings of half the peak are the outline's chord ends; an
   ellipse (``cv2.fitEllipseDirect``, one pass of outlier rejection) through them
   gives the centre of the luminaire's image, its size and its shape. Lines in dark
   stripes are not used, so a stripe phase that hides a cap does not pull the
   centre. With too few chord ends the core's centroid is used instead.
4. **Stripes.** The line profile over the support (each line's mean over the middle
   half of its chord) goes to :func:`vlp_sim.vlp.stripes.measure_stripes`: envelope
   normalisation, period, its standard error and the evidence of modulation.
5. **Next.** The core (and the lines its stripes light, across its width) is
   blanked, and dimmer luminaires are searched for while the next peak reaches 20 %
   of the first. Cores too elongated for a luminaire's image (axes beyond 1:4: a
   streak reflected by a fixture, a lit edge) are returned flagged ``rejected``.

A luminaire is a *beacon* (modulated) when the fitted stripes have a contrast of at
least 0.4 (in units of the envelope), explain at least half of the profile's
variance, span at least 1.5 periods, fix the period to 5 % (standard error), run
straight across it (the stripes on the two halves of its lines correlate by 0.6 or
more: texture and lit structures do not) and cross the luminaire itself (its outline
spans at least 2/3 of a period along the rolling axis).

:func:`suppress_glow` then drops beacons that are the glow or a reflection of a
brighter one: dimmer than 35 % of it, within three radii, with the same period
(within 3 %, or three standard errors) and the same stripe phase (within 0.15 of a
period); or, anywhere in the frame, dimmer than 90 % of it, smaller, with the same
duty, period (1 %) and phase (0.1 period). Light reflected by a fixture is read on
the same lines at the same time as the lamp itself, so its stripes continue the
lamp's exactly; an LED of another frequency or duty never matches.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from . import frame_kernels
from .stripes import StripeFit, measure_stripes, upper_envelope

__all__ = ["analyse_window", "axis_gradients", "axis_variation", "aspect_ratio", "suppress_glow", "BEACON_CONTRAST", "BEACON_R2",
           "BEACON_CYCLES", "CORE_COST", "REFILL_COST", "LUMINAIRE_COST", "LUMINAIRE_PX_PER_UNIT",
           "LINES_PER_UNIT"]

#: Least fitted stripe contrast (envelope units) of a modulated luminaire.
BEACON_CONTRAST = 0.4
#: Least fraction of the profile's variance the stripes must explain.
BEACON_R2 = 0.5
#: Fewest periods the profile must span.
BEACON_CYCLES = 1.5
#: Largest relative standard error of the period.
BEACON_REL_STD = 0.05
#: Work units (:class:`vlp_sim.vlp.detection.WorkBudget`) of one core (its fill: plus one
#: unit per LUMINAIRE_PX_PER_UNIT pixels of the window), of the stripe fit that refills
#: a thin core, and of a luminaire's support, outline and stripes (both plus one unit
#: per LINES_PER_UNIT lines of the window, twice for a luminaire: stripe fits cost
#: with the profile's length).
CORE_COST = 0.25
LUMINAIRE_PX_PER_UNIT = 131072
REFILL_COST = 1.0
LUMINAIRE_COST = 2.0
LINES_PER_UNIT = 256

_SUPPORT = 0.05        # support: envelope above this fraction of the luminaire's peak
_ON_LINE = 0.8         # a line is "on" when its level is within 20 % of the envelope's
_PEEL = 0.2            # dimmer luminaires in a window down to this fraction of the first
_GLOW_LEVEL = 0.35     # glow: dimmer than this fraction of a brighter beacon ...
_GLOW_DIST = 3.0       # ... within this many radii (sum of both) ...
_GLOW_PERIOD = 0.03    # ... same period within 3 % ...
_GLOW_PHASE = 0.15     # ... and same phase within 0.15 period
#: Least correlation of the stripes on the two halves of the luminaire's lines.
COHERENCE = 0.6
#: Most elongated core (major / minor axis) taken for a luminaire; a disc seen
#: 70 degrees off axis is 1:2.9.
MAX_ASPECT = 4.0


def is_beacon(fit: StripeFit | None) -> bool:
    """Whether fitted stripes are evidence of a modulated light (module docstring)."""
    return bool(fit is not None and fit.contrast >= BEACON_CONTRAST and fit.r2 >= BEACON_R2
                and fit.cycles >= BEACON_CYCLES and fit.period_std <= BEACON_REL_STD * fit.period)


def axis_gradients(grey: np.ndarray) -> tuple[float, float]:
    """Summed absolute differences between neighbouring pixels along v and along u.

    Stripes lie across the rolling axis, so a striped luminaire has far more
    variation along it than across it; a round, unstriped one has about as much
    along both. Cheap, but pixel noise adds to both alike and can drown the stripes
    of a dim lamp (:func:`axis_variation` does not). Returns ``(g_v, g_u)`` (image
    units times pixels).
    """
    g = grey if grey.dtype in (np.uint8, np.uint16, np.float32) else grey.astype(np.float32)
    if g.shape[0] < 2 or g.shape[1] < 2:
        return 0.0, 0.0
    if g.dtype == np.uint8:
        return frame_kernels.axis_gradients(g)   # the same sums, in one call
    gv = float(cv2.norm(g[1:], g[:-1], cv2.NORM_L1))
    gu = float(cv2.norm(g[:, 1:], g[:, :-1], cv2.NORM_L1))
    return gv, gu


def axis_variation(grey: np.ndarray) -> tuple[float, float]:
    """Total variation of the line sums along v and of the column sums along u.

    Stripes lie across the rolling axis and are uniform along each line, so the sums
    of the lines across it carry every stripe edge while the sums along it average
    the stripes out; a round, unstriped light gives both profiles about the same
    variation (its rise and fall), whatever its box's aspect. Summing first makes the
    measure robust to pixel noise: a sum of ``n`` pixels keeps the stripes and grows
    their noise by only sqrt(n), where neighbour differences of single pixels
    (high-ISO noise on a dim lamp) swamp the stripes of the whole box. Returns
    ``(tv_v, tv_u)`` (image units times pixels).
    """
    g = grey if grey.dtype in (np.uint8, np.uint16, np.float32) else grey.astype(np.float32)
    if g.shape[0] < 2 or g.shape[1] < 2:
        return 0.0, 0.0
    # Each sum runs over one line or column: exact in 32-bit integers (16-bit values, up to
    # 32768 px a line) and several times faster than float64.
    depth = cv2.CV_32F if g.dtype == np.float32 else cv2.CV_32S
    pv = cv2.reduce(g, 1, cv2.REDUCE_SUM, dtype=depth)
    pu = cv2.reduce(g, 0, cv2.REDUCE_SUM, dtype=depth)
    return float(cv2.norm(pv[1:], pv[:-1], cv2.NORM_L1)), float(cv2.norm(pu[:, 1:], pu[:, :-1], cv2.NORM_L1))


def _ellipse(points: np.ndarray):
    """Direct least-squares ellipse with one pass of outlier rejection.

    Returns
    -------
    (cx, cy, s1, s2, angle_deg, rms) or None
        Centre (px); half axes ``s1`` along ``angle_deg`` (from +x towards +y) and
        ``s2`` across it (px), as ``cv2.fitEllipseDirect`` gives them; rms radial
        residual (px).
    """
    pts = points.astype(np.float32)
    for it in range(2):
        if pts.shape[0] < 6:
            return None
        (cx, cy), (d1, d2), ang = cv2.fitEllipseDirect(pts)
        s1, s2 = 0.5 * d1, 0.5 * d2
        if not (min(s1, s2) > 0.5 and math.isfinite(cx) and math.isfinite(cy)):
            return None
        th = math.radians(ang)
        ct, st = math.cos(th), math.sin(th)
        dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
        rho = np.sqrt(((dx * ct + dy * st) / s1) ** 2 + ((-dx * st + dy * ct) / s2) ** 2)
        res = (rho - 1.0) * math.sqrt(s1 * s2)
        rms = float(np.sqrt(np.mean(res * res)))
        if it == 0:
            mad = float(np.median(np.abs(res)))
            keep = np.abs(res) <= max(3.0 * 1.4826 * mad, 0.5)
            if keep.all():
                break
            pts = pts[keep]
    return float(cx), float(cy), float(s1), float(s2), float(ang), rms


def _coherence(pl, pr, period, ok) -> float:
    """Correlation of two envelope-normalised half-line profiles (1 = the same stripes)."""
    if ok.sum() < 6:
        return math.nan
    ql = pl / np.maximum(upper_envelope(pl, period), 1e-6)
    qr = pr / np.maximum(upper_envelope(pr, period), 1e-6)
    a, b = ql[ok] - ql[ok].mean(), qr[ok] - qr[ok].mean()
    den = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b) / den if den > 0 else math.nan


def aspect_ratio(core) -> float:
    """Ratio of the major to the minor axis of a mask's second moments."""
    m = cv2.moments(core.astype(np.uint8), binaryImage=True)
    if m["m00"] <= 0:
        return math.inf
    a, b, c = m["mu20"] / m["m00"], m["mu11"] / m["m00"], m["mu02"] / m["m00"]
    t = math.sqrt(max(0.25 * (a - c) ** 2 + b * b, 0.0))
    l1, l2 = 0.5 * (a + c) + t, 0.5 * (a + c) - t
    return math.sqrt(l1 / l2) if l2 > 1e-9 else math.inf


def analyse_window(roi: np.ndarray, bg: float, noise: float, floor: float, *, p_max: float,
                   d_min: float, d_max: float, edge_valid=(True, True), max_luminaires: int = 6,
                   budget=None) -> list[dict]:
    """Luminaires of one window (rolling frame), by their brightness envelope.

    Parameters
    ----------
    roi : (h, w) float32
        The window, readout lines as rows.
    bg, noise : float
        Background level and its noise (image units).
    floor : float
        Least peak above the background for a luminaire (image units).
    p_max : float
        Longest stripe period searched (lines).
    d_min, d_max : float
        Range of outline diameters (px) kept.
    edge_valid : (bool, bool)
        False where the window's left / right side is the image border.
    max_luminaires : int
        Most luminaires looked for in the window.
    budget : object, optional
        Asked (``take(cost) -> bool``, :class:`vlp_sim.vlp.detection.WorkBudget`) before
        each core (:data:`CORE_COST`) and each luminaire measured
        (:data:`LUMINAIRE_COST`); when it refuses, the search stops.

    Returns
    -------
    list of dict
        Per luminaire, in window coordinates (``c`` across the lines, ``r_`` along):
        ``c``, ``r_``, ``a``, ``b``, ``angle`` (outline ellipse, px and deg), ``radius``,
        ``area``, ``ext_c``, ``ext_r`` (half extents), ``peak`` (level above the
        background), ``fit`` (:class:`~vlp_sim.vlp.stripes.StripeFit` or None),
        ``beacon``, ``phase_line`` (a rising stripe edge, window line), ``stripes``,
        ``outline_rms`` (px), ``n_outline`` (chord ends used), ``touch``, ``coherence``,
        ``aspect``, ``core_box`` (x0, y0, x1, y1), ``core`` (its mask) and ``rejected`` (too elongated or
        outside the diameter range: not a luminaire, but what lies inside it is not one
        either).
    """
    A = roi - np.float32(bg)
    H, W = A.shape
    if H < 4 or W < 3:
        return []
    # No fill yet: each luminaire's own period sets its fill (_refill).
    L = 3
    F = cv2.morphologyEx(A, cv2.MORPH_CLOSE, np.ones((L, 1), np.uint8))
    free = np.full((H, W), 255, np.uint8)
    out = []
    first = None
    for _ in range(max_luminaires):
        _, pk, _, (px, py) = cv2.minMaxLoc(F, free)
        if not pk > floor:
            break
        if first is None:
            first = pk
        elif pk < _PEEL * first:
            break
        if budget is not None and not budget.take(CORE_COST + H * W / LUMINAIRE_PX_PER_UNIT):
            break
        # The core: pixels of the envelope above half the peak, connected to it, not
        # explained yet (blanked pixels are barriers of the fill).
        fill = np.zeros((H + 2, W + 2), np.uint8)
        np.invert(free, out=fill[1:-1, 1:-1])   # free is 0 or 255: blanked pixels are barriers
        _, _, _, (x0, y0, w, h) = cv2.floodFill(F, fill, (px, py), 0, loDiff=0.5 * pk, upDiff=1e30,
                                                 flags=8 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (2 << 8))
        core = fill[1 + y0:1 + y0 + h, 1 + x0:1 + x0 + w] == 2
        # The core is one bright stripe of a striped luminaire (or a whole steady
        # one): measure the period on its own columns and fill its dark stripes.
        P0 = None
        extent = None
        if budget is not None and h < 0.7 * w:
            budget.spend(REFILL_COST + H / LINES_PER_UNIT)   # _refill fits the stripes of such a core
        refilled = _refill(A, F, free, (x0, y0, w, h), (px, py), pk, L, noise, p_max)
        if refilled is not None:
            F, (x0, y0, w, h), core, P0, extent = refilled
        area = int(np.count_nonzero(core))
        aspect = aspect_ratio(core)
        if aspect > MAX_ASPECT or area < 0.3 * w * h or not (d_min <= 2.0 * math.sqrt(area / math.pi) <= 1.5 * d_max):
            # Not the image of a luminaire (a streak, a lit edge, texture), or far
            # outside the diameter range: no outline or stripes are worth measuring.
            free[max(y0 - 2, 0):y0 + h + 2, max(x0 - 2, 0):x0 + w + 2] = 0
            out.append({"rejected": True, "core_box": (x0, y0, x0 + w - 1, y0 + h - 1), "core": core,
                        "c": x0 + 0.5 * w, "r_": y0 + 0.5 * h, "radius": math.sqrt(area / math.pi)})
            continue
        if budget is not None and not budget.take(LUMINAIRE_COST + 2.0 * H / LINES_PER_UNIT):
            break
        lum = _luminaire(A, F, core, x0, y0, pk, noise, P0, p_max, edge_valid)
        # Blank the core with a margin of half its size before the next peak (its glow
        # falls below the next peak's fifth; its whole support may reach neighbours).
        lum.pop("support_box")
        my, mx = max(h // 2, 2), max(w // 2, 2)
        free[max(y0 - my, 0):y0 + h + my, max(x0 - mx, 0):x0 + w + mx] = 0
        if extent is not None:
            # Its other stripes (a peaked luminaire's side stripes stay under half its
            # peak, outside the core) over the lines it was found to light.
            e0, e1, f0_, f1_ = extent
            cm = max(w // 4, 1)
            free[e0:e1, max(x0 - cm, 0):x0 + w + cm] = 0
        # Too elongated for a luminaire's image (a streak reflected by a fixture, a lit
        # edge) or outside the diameter range: kept, flagged, so that the sharp-disc
        # fragments inside it are not reported either.
        lum["rejected"] = not (d_min <= 2.0 * lum["radius"] <= d_max) or lum["aspect"] > MAX_ASPECT
        lum["core_box"] = (x0, y0, x0 + w - 1, y0 + h - 1)
        lum["core"] = core
        out.append(lum)
    return out


def _refill(A, F, free, box, seed, pk, L, noise, p_max):
    """Fill one luminaire's dark stripes with its own period.

    Only a core thinner along the rolling axis than 0.7 of its width (one bright
    stripe across a luminaire) is refilled. The period is measured on the
    line-maximum profile of the core's columns, over the lines that continue the core
    along the rolling axis: bright runs (above 5 % of the peak) separated by gaps no
    longer than four times the core plus four lines (a dark stripe, for duties down to
    0.2), within 1.2 widths plus two core heights of it (a round luminaire spans about
    its width); a wider gap or a farther line ends the luminaire, so that a neighbour
    along the rolling axis does not bring its own period.

    Returns
    -------
    (F, box, core, period, extent) or None
        ``F`` updated around the luminaire, the new core's box (x, y, w, h) and mask,
        the period (lines) and the filled region (r0, r1, c0, c1: the luminaire's lit
        lines, and as far again across them as its core is wide); None when no period
        longer than the current fill is found (a steady light, or stripes already
        filled).
    """
    H, W = A.shape
    x0, y0, w, h = box
    if h >= 0.7 * w:
        # A round core is a whole luminaire already: steady, or with stripes short
        # enough for the initial fill.
        return None
    # Lines the luminaire can reach from this band: a round luminaire spans about
    # its width along the rolling axis (its glow a little more).
    mid = y0 + 0.5 * h
    reach = 1.2 * w + 2 * h + 4
    r_lo, r_hi = max(int(mid - reach), 0), min(int(mid + reach) + 1, H)
    m = A[r_lo:r_hi, x0:x0 + w].max(axis=1)
    lit = np.flatnonzero(m > max(_SUPPORT * pk, 3.0 * noise)) + r_lo
    if lit.size < 8:
        return None
    m = np.concatenate((np.zeros(r_lo, m.dtype), m))   # index by window line
    gap = 4 * h + 4
    cut = np.flatnonzero(np.diff(lit) > gap)
    starts = np.concatenate(([0], cut + 1))
    ends = np.concatenate((cut, [lit.size - 1]))
    j = int(np.searchsorted(lit[ends], y0))
    j = min(j, starts.size - 1)
    lo, hi = int(lit[starts[j]]), int(lit[ends[j]])
    if hi - lo + 1 < 8:
        return None
    f = measure_stripes(m[lo:hi + 1], p_max=p_max)
    if f is None or f.contrast < 0.3 or f.r2 < 0.3 or f.period <= 1.2 * max(L - 2, 1):
        return None
    L2 = int(math.ceil(f.period)) + 2
    # Fill around the lit lines, and as far again across them as the core is wide (a
    # bulb's glow, which carries the stripes too, is wider than its core).
    b_lo, b_hi = max(lo - L2, 0), min(hi + L2 + 1, H)
    c_lo, c_hi = max(x0 - w - 2, 0), min(x0 + 2 * w + 2, W)
    # F is the caller's own closing, replaced by the result: updated in place (a
    # copy of a megapixel window per luminaire cost more than the fill).
    local = cv2.morphologyEx(np.ascontiguousarray(A[b_lo:b_hi, c_lo:c_hi]), cv2.MORPH_CLOSE,
                             np.ones((L2, 1), np.uint8))
    np.maximum(F[b_lo:b_hi, c_lo:c_hi], local, out=F[b_lo:b_hi, c_lo:c_hi])
    fill = np.zeros((H + 2, W + 2), np.uint8)
    np.invert(free, out=fill[1:-1, 1:-1])
    _, _, _, (x0, y0, w, h) = cv2.floodFill(F, fill, seed, 0, loDiff=0.5 * pk, upDiff=1e30,
                                             flags=8 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (2 << 8))
    return F, (x0, y0, w, h), fill[1 + y0:1 + y0 + h, 1 + x0:1 + x0 + w] == 2, f.period, (b_lo, b_hi, c_lo, c_hi)


def _luminaire(A, F, core, x0, y0, pk, noise, P0, p_max, edge_valid):
    """Outline and stripes of one luminaire whose core (bool, box at x0, y0) is given."""
    H, W = A.shape
    h, w = core.shape
    # Support: envelope above 5 % of the peak, connected to the core, within a box
    # around it (the glow of a bulb reaches about as far again as its core).
    grow_r = max(h, int(2 * P0) if P0 else 0) + 2
    grow_c = max(w // 2, 2) + 2
    bx0, bx1 = max(x0 - grow_c, 0), min(x0 + w + grow_c, W)
    by0, by1 = max(y0 - grow_r, 0), min(y0 + h + grow_r, H)
    Fb = F[by0:by1, bx0:bx1]
    sup = cv2.compare(Fb, max(_SUPPORT * pk, 3.0 * noise), cv2.CMP_GT)
    _, slab = cv2.connectedComponents(sup, connectivity=8)
    cy_, cx_ = np.unravel_index(int(np.argmax(np.where(core, F[y0:y0 + h, x0:x0 + w], -np.inf))), core.shape)
    sk = slab[y0 + cy_ - by0, x0 + cx_ - bx0]
    supp = slab == sk
    srows = np.flatnonzero(supp.any(axis=1))
    # Chords of the support, per line; the profile is the mean over their middle half.
    first = np.argmax(supp, axis=1)
    last = supp.shape[1] - 1 - np.argmax(supp[:, ::-1], axis=1)
    r_lo, r_hi = int(srows[0]), int(srows[-1])
    fr, la = first[r_lo:r_hi + 1], last[r_lo:r_hi + 1]
    has = supp[r_lo:r_hi + 1].any(axis=1)
    width = np.where(has, la - fr + 1, 0)
    a_ = fr + width // 4
    e_ = la - width // 4 + 1
    Ab = A[by0:by1, bx0:bx1]
    S = cv2.integral(Ab[r_lo:r_hi + 1], sdepth=cv2.CV_64F)
    rr = np.arange(r_hi - r_lo + 1)
    npx = np.where(has, e_ - a_, 0).astype(np.float64)
    sums = S[rr + 1, e_] - S[rr + 1, a_] - S[rr, e_] + S[rr, a_]
    prof = np.where(npx > 0, sums / np.maximum(npx, 1), 0.0)
    fit = measure_stripes(prof, npx, p_max=p_max, period_guess=P0) if prof.size >= 8 else None
    coherence = math.nan
    if fit is not None:
        # Rolling-shutter stripes run straight across the luminaire: the two halves of
        # every line see the same on-fraction. Texture, edges and lit structures do not.
        mid = (fr + la + 1) // 2
        lh = np.where(has, mid - fr, 0).astype(np.float64)
        rh = np.where(has, la + 1 - mid, 0).astype(np.float64)
        pl = np.where(lh > 0, (S[rr + 1, mid] - S[rr + 1, fr] - S[rr, mid] + S[rr, fr]) / np.maximum(lh, 1), 0.0)
        pr = np.where(rh > 0, (S[rr + 1, la + 1] - S[rr + 1, mid] - S[rr, la + 1] + S[rr, mid]) / np.maximum(rh, 1), 0.0)
        coherence = _coherence(pl.astype(np.float32), pr.astype(np.float32), fit.period, lh * rh > 0)
    beacon = is_beacon(fit) and coherence >= COHERENCE

    # Outline: chord ends at half the peak on the fully-on lines of the core.
    band = A[y0:y0 + h, max(x0 - 3, 0):min(x0 + w + 3, W)]
    cb0 = max(x0 - 3, 0)
    above = band > 0.5 * pk
    rows_on = core.any(axis=1)
    smb = cv2.blur(band, (5, 1)) if band.shape[1] >= 5 else band
    lev = smb.max(axis=1)
    envl = F[y0:y0 + h, max(x0 - 3, 0):min(x0 + w + 3, W)].max(axis=1)
    on = rows_on & above.any(axis=1) & (lev >= _ON_LINE * envl)
    if fit is not None:
        # Where the core saturates, a line on an exposure ramp still peaks at full
        # scale; the line profile (which averages the fall-off around the core too)
        # tells it from a fully-on line: within 10 % of its envelope.
        U = upper_envelope(prof.astype(np.float32), fit.period)   # (the stripe count below uses it too)
        qn = prof / np.maximum(U, 1e-6)
        lines = np.arange(y0, y0 + h) - (by0 + r_lo)
        inside = (lines >= 0) & (lines < qn.size)
        q_on = np.zeros(h, bool)
        q_on[inside] = qn[lines[inside]] >= 0.9
        on &= q_on
    pts = []
    if on.any():
        ab = above[on]
        bd = band[on]
        ri = np.flatnonzero(on)
        li = np.argmax(ab, axis=1)
        rj = ab.shape[1] - 1 - np.argmax(ab[:, ::-1], axis=1)
        half = 0.5 * pk
        okl = li >= 1
        okr = rj <= ab.shape[1] - 2
        if not edge_valid[0] and cb0 == 0:
            okl &= li + cb0 > 1
        if not edge_valid[1] and cb0 + band.shape[1] == W:
            okr &= rj + cb0 < W - 2
        idx = np.arange(ri.size)
        vl0, vl1 = bd[idx, np.maximum(li - 1, 0)], bd[idx, li]
        vr0, vr1 = bd[idx, rj], bd[idx, np.minimum(rj + 1, ab.shape[1] - 1)]
        xl = li - 1 + (half - vl0) / np.where(vl1 > vl0, vl1 - vl0, 1.0)
        xr = rj + (vr0 - half) / np.where(vr0 > vr1, vr0 - vr1, 1.0)
        yy = ri.astype(np.float64) + y0
        pts = np.concatenate((np.stack([xl[okl] + cb0, yy[okl]], 1), np.stack([xr[okr] + cb0, yy[okr]], 1)))
    el = _ellipse(pts) if len(pts) >= 6 else None
    m = cv2.moments(core.astype(np.uint8), binaryImage=True)
    r_core = math.sqrt(max(m["m00"], 1.0) / math.pi)
    mx, my = x0 + m["m10"] / max(m["m00"], 1.0), y0 + m["m01"] / max(m["m00"], 1.0)
    if el is not None:
        cx, cy, s1, s2, ang, rms = el
        # A plausible outline: not much flatter than 1:3, centred on the core (along
        # the lines the core may miss a cap in a dark stripe), sized like it.
        if not (min(s1, s2) >= 0.3 * max(s1, s2) and abs(cx - mx) < max(r_core, 2.0)
                and abs(cy - my) < max(r_core, 2.0) + (P0 or 0.0) and 0.5 * r_core < math.sqrt(s1 * s2) < 2.0 * r_core + 2.0):
            el = None
    centre_se = None
    if el is None:
        cx, cy, s1, s2, ang, rms = mx, my, r_core, r_core, 0.0, math.inf
        if len(pts):
            centre_se = _symmetric_centre_se(xl[okl & okr] + cb0, yy[okl & okr], xr[okl & okr] + cb0, mx, my)
            if centre_se is not None:
                # Along the lines: the core's first and last lines, symmetric about its centroid
                # unless a cap was lost in a dark stripe.
                lines_on = np.flatnonzero(rows_on)
                centre_se = max(centre_se, abs(y0 + 0.5 * (lines_on[0] + lines_on[-1]) - my))
    th = math.radians(ang)
    # Half extents of the rotated ellipse along c (x) and along r (y).
    ext_c = math.hypot(s1 * math.cos(th), s2 * math.sin(th))
    ext_r = math.hypot(s1 * math.sin(th), s2 * math.cos(th))
    a, b = max(s1, s2), min(s1, s2)
    # The stripes must cross the luminaire itself, not only the glow or the lit
    # surroundings of its support: its outline spans at least 2/3 of a period.
    beacon = beacon and fit.period <= 1.5 * (2.0 * ext_r + 2.0)
    n_br = 0
    if fit is not None:
        lo_r, hi_r = int(math.floor(cy - ext_r)) - by0 - r_lo, int(math.ceil(cy + ext_r)) - by0 - r_lo
        seg = (prof > 0.5 * U)[max(lo_r, 0):max(hi_r + 1, 0)]
        n_br = int(np.count_nonzero(seg[1:] & ~seg[:-1])) + int(seg[:1].sum()) if seg.size else 0
    touch = bool((not edge_valid[0] and cx - ext_c < 1.0) or (not edge_valid[1] and cx + ext_c > W - 2))
    return {"c": cx, "r_": cy, "a": a, "b": b, "angle": ang, "radius": math.sqrt(a * b), "area": math.pi * a * b,
            "ext_c": ext_c, "ext_r": ext_r, "peak": float(pk), "fit": fit, "beacon": beacon,
            "phase_line": (fit.phase + by0 + r_lo) if fit is not None else math.nan, "stripes": max(n_br, 1),
            "outline_rms": rms, "n_outline": len(pts), "centre_se": centre_se, "touch": touch,
            "coherence": coherence,
            "aspect": aspect_ratio(core),
            "support_box": (bx0 + int(np.argmax(supp.any(axis=0))), by0 + r_lo,
                            bx0 + supp.shape[1] - 1 - int(np.argmax(supp.any(axis=0)[::-1])), by0 + r_hi)}


def _symmetric_centre_se(xl, y, xr, mx, my):
    """Standard error (px) of the core's centroid ``(mx, my)`` as the centre of a luminaire
    that no ellipse outlines (a rectangular panel, square or turned), or None.

    The chord midpoints of a centrally symmetric outline lie on a straight line through
    its centre (one line per pair of sides; a panel's chords at half level cross at most
    two pairs): their linear fit in the line index, at ``my``, must meet ``mx``. The
    error is the larger of their disagreement and the fit's standard error there, at
    least 0.1 px (the caller adds the check along the lines); None with fewer than 6
    lines whose two ends were both found.
    """
    if len(y) < 6:
        return None
    mid = 0.5 * (xl + xr)
    A = np.stack([np.ones_like(y), y - my], axis=1)
    coef, *_ = np.linalg.lstsq(A, mid, rcond=None)
    res = mid - A @ coef
    dof = max(len(y) - 2, 1)
    s2 = float(res @ res) / dof
    try:
        se_fit = math.sqrt(s2 * float(np.linalg.inv(A.T @ A)[0, 0]))
    except np.linalg.LinAlgError:
        return None
    return max(abs(float(coef[0]) - mx), se_fit, 0.1)


def suppress_glow(items: list[dict]) -> list[dict]:
    """Drop beacons that are the glow or a reflection of a brighter one (module docstring).

    ``items``: dicts with ``c``, ``r_`` (rolling frame, px), ``radius``, ``level``
    (image units above the background), ``period`` (lines, 0 when unknown),
    ``phase_line`` (absolute line of a rising edge, nan when unknown), ``duty``,
    ``beacon`` and ``method``.

    Two rules, both requiring the same period (within 3 %, or three combined standard
    errors when larger; never when that error exceeds 2 %) and a stripe phase that
    continues the brighter beacon's (within 0.15 period at the dimmer one's lines):

    - *glow*: dimmer than 35 % of it and within three radii (sum of both);
    - *reflection*, anywhere in the frame: dimmer than 90 % of it, smaller (radius
      under 0.7 of it), with the same duty (within 0.1), period (within 1 %) and phase
      (within 0.1 period): an LED of another ID (frequency or duty) is never taken for
      a reflection; one with the same ID, smaller, dimmer and in phase by chance
      (about one in five) would be.
    """
    order = sorted(range(len(items)), key=lambda i: -items[i]["level"])
    keep = []

    def coherent(m, kk, tol_p, tol_phase):
        P = kk["period"]
        # Same period within tol_p, or within three combined standard errors (a dim,
        # peaked reflection fixes its own period poorly); a period known worse than
        # to 2 % cannot tell.
        se = math.hypot(m.get("period_std", 0.0) / m["period"], kk.get("period_std", 0.0) / P)
        if se > 0.02 or abs(m["period"] / P - 1.0) > max(tol_p, 3.0 * se):
            return False
        dph = ((m["phase_line"] - kk["phase_line"]) / P) % 1.0
        return min(dph, 1.0 - dph) <= tol_phase

    for i in order:
        m = items[i]
        drop = False
        if m["beacon"] and m["period"] > 0 and math.isfinite(m["phase_line"]):
            for k in keep:
                kk = items[k]
                if not (kk["beacon"] and kk["period"] > 0 and math.isfinite(kk["phase_line"])):
                    continue
                near = math.hypot(m["c"] - kk["c"], m["r_"] - kk["r_"]) <= _GLOW_DIST * (m["radius"] + kk["radius"])
                if near and m["level"] <= _GLOW_LEVEL * kk["level"] and coherent(m, kk, _GLOW_PERIOD, _GLOW_PHASE):
                    drop = True
                elif (m["level"] <= 0.9 * kk["level"] and m["radius"] <= 0.7 * kk["radius"]
                      and abs(m["duty"] - kk["duty"]) <= 0.1 and coherent(m, kk, 0.01, 0.1)):
                    drop = True
                if drop:
                    break
        if not drop:
            keep.append(i)
    return [items[i] for i in sorted(keep)]
