"""The sharp-disc path of LED detection: bright bands, their chord ends, one disc or ellipse per LED.

Step 2 of :mod:`vlp_sim.vlp.detection` (docs/design.md section 6): inside one
candidate window at full resolution, threshold at half of the window's own bright
level and label the bright bands; join the bands of one LED (their edge points fit
one circle or ellipse, the dark gaps between them repeat as a PWM period does);
fit the whole disc through the sub-pixel chord ends, even where its top or bottom
lies in a dark stripe; and measure the stripes on the on-fraction profile. A
second, dimmer LED in the window is searched for after blanking the first.

The per-pixel and per-line work is compiled (:mod:`vlp_sim.vlp.window_kernels`: one
call per peel through bands, groups and each group's circle and stripes; for 8-bit grey
frames :mod:`vlp_sim.vlp.grey_window_kernels` also makes a window's first peel, the
records of its circles and a bound on the light left outside them, in one call); this
module keeps the decisions between peels, the ellipse of a tilted disc and the record
of each disc.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from . import disc_kernels as kernels
from . import frame_kernels, grey_window_kernels, profile_kernels, window_kernels

__all__ = ["analyse_window", "grey_window", "merge_boxes", "MAX_DARK_GAP", "MAX_BANDS", "MAX_GROUPS", "DISC_COST", "ELLIPSE_COST"]

MAX_DARK_GAP = 200   # longest dark stripe (lines) bridged between bands of one LED: periods up to ~150 lines
_WALK = 4             # pixels searched outwards from a band's end for a line's half-level crossing
_BLURRED = 2.2       # rim width (px) above which the image counts as optically blurred
_PEEL_FRACTION = 0.2  # a second, dimmer LED in a window must reach this fraction of the first's level
#: Most bright bands of one window the sharp-disc path looks at: an LED 2000 px across
#: with a 2.2-line period has ~900; more is texture (a field of dots, a lit grille).
MAX_BANDS = 2048
#: More groups of bands than this in one peel: a textured, lit surface, not LEDs (the
#: envelope path still looks at the window).
MAX_GROUPS = 32
#: Work units of measuring one group of bands (:func:`_disc`), in the units of
#: :class:`vlp_sim.vlp.detection.WorkBudget` (one unit: about one window's sharp-disc pass).
DISC_COST = 0.1
#: Work units of one ellipse tried for a union of bands (a tilted disc).
ELLIPSE_COST = 0.3


# ----------------------------------------------------------------------- geometry


def _fit_ellipse(x: np.ndarray, y: np.ndarray):
    """Direct least-squares ellipse through points ``x``, ``y`` (px); see
    :func:`vlp_sim.vlp.disc_kernels.fit_ellipse`.

    Returns
    -------
    (conic, cx, cy, a, b, rms) or None
        ``conic`` = (A, B, C, D, E, F) of ``A x^2 + B x y + C y^2 + D x + E y + F = 0``
        in pixel coordinates; centre (px); semi-axes a >= b (px); rms Sampson
        distance of the points (px).
    """
    el = kernels.fit_ellipse(np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64))
    if el[0] == 0.0:
        return None
    return el[1:7], el[7], el[8], el[9], el[10], el[11]


def _chords(shape, rows: np.ndarray):
    """Left and right ends (px) of the disc's chords on ``rows``; nan outside the disc.

    ``shape`` is ("circle", cx, cy, r) or ("ellipse", conic).
    """
    rows = rows.astype(float)
    if shape[0] == "circle":
        _, cx, cy, r = shape
        h2 = r * r - (rows - cy) ** 2
        h = np.sqrt(np.where(h2 > 0, h2, np.nan))
        return cx - h, cx + h
    A, B, C, D, E, F = shape[1]
    # A x^2 + (B y + D) x + (C y^2 + E y + F) = 0 on each line y.
    bq = B * rows + D
    cq = C * rows * rows + E * rows + F
    disc = bq * bq - 4 * A * cq
    sq = np.sqrt(np.where(disc > 0, disc, np.nan))
    x1, x2 = (-bq - sq) / (2 * A), (-bq + sq) / (2 * A)
    return np.minimum(x1, x2), np.maximum(x1, x2)


# ------------------------------------------------------------------ one peel


def _peel(roi, S, bg, level, free, use_free, edge_valid, origin, d_min, d_max, budget, min_px):
    """One peel (:func:`vlp_sim.vlp.window_kernels.peel_fit`): bands, groups and each group's fit."""
    return window_kernels.peel_fit(
        roi, frame_kernels.native_threshold(roi, np.float32(level)), free, bool(use_free), int(min_px), MAX_BANDS, S,
        float(bg), bool(edge_valid[0]), bool(edge_valid[1]), float(origin[0]), float(origin[1]), float(d_max), _WALK,
        MAX_GROUPS, budget.left if budget is not None else math.inf, ELLIPSE_COST, DISC_COST if budget is not None else 0.0,
        float(MAX_DARK_GAP), _BLURRED, float(d_min))


def grey_window(img, roll_rows, box, shape_rf, thr, floor, d_min, d_max, budget):
    """A window (r0, r1, c0, c1, inside the rolling frame of shape ``shape_rf``) of an
    8-bit grey frame ``img``: its pixels, levels and first peel, in one call
    (:func:`vlp_sim.vlp.grey_window_kernels.grey_window`; ``thr``, ``floor``: the search
    threshold and least LED level, image units). Its ``free``, peel, records and bound
    go to :func:`analyse_window` as ``pre``."""
    r0, r1, c0, c1 = box
    inside = (r0 > 0, r1 < shape_rf[0], c0 > 0, c1 < shape_rf[1])
    return grey_window_kernels.grey_window(
        img, bool(roll_rows), int(r0), int(r1), int(c0), int(c1), int(shape_rf[0]), int(shape_rf[1]), float(thr),
        *inside, float(floor), MAX_BANDS,
        c0 > 0, c1 < shape_rf[1], float(d_max), _WALK, MAX_GROUPS, budget.left if budget is not None else math.inf,
        ELLIPSE_COST, DISC_COST if budget is not None else 0.0, float(MAX_DARK_GAP), _BLURRED, float(d_min))


def _disc(status, x, y, sc, prof, shape_w, S, bg, box, img_shape, d_min, d_max):
    """The detection record of a group of bands fitted by
    :func:`vlp_sim.vlp.window_kernels.fit_group` (``status``, chord ends ``x``, ``y``,
    scalars ``sc``: edge_w ... gain, and the stripe profile and its scalars ``prof``);
    None when it is no LED.

    (:func:`analyse_window` takes the records of status 2 from
    :func:`vlp_sim.vlp.grey_window_kernels.disc_records`, the same arithmetic compiled,
    which tests/test_detection_kernels.py holds to this.) The kernel fitted the circle
    and, unless an ellipse is to be tried (status 3), measured the stripes: a group's
    chord ends (their rim width: px, ~1.5 for a sharp antialiased disc, ~2.5 sigma under
    Gaussian optical blur; a reflection or a lit wall ramps over much of its radius),
    Kasa then Gauss-Newton. One thin band does not fix
    the curvature: its widest chord is taken as the diameter through its middle
    (``fitted`` False), and the confidence says so. Under optical blur along the rolling
    axis each line mixes with its neighbours, so lines on a stripe's ramp see the chords
    of the brighter lines next to them: only the lines near full level are fitted when
    there are enough of them.
    """
    if status in (0, 1, 4, 5):
        return None
    H, W = shape_w
    edge_w, top, bottom, left, right, widest, n_bright, touch_any, fitted, cx, cy, r, rms, gain = sc
    top, bottom, n_bright = int(top), int(bottom), int(n_bright)
    touch_any, fitted = bool(touch_any), bool(fitted)
    shape = ("circle", cx, cy, r)
    a_ax = b_ax = ext_c = ext_r = r
    if status == 3:
        # A tilted camera sees an ellipse; take it only when it clearly fits better.
        el = _fit_ellipse(x, y)
        if el is not None:
            conic, ecx, ecy, ea, eb, erms = el
            if (erms < 0.6 * rms and eb > 0.5 * ea and abs(ecx - cx) < 0.5 * r and abs(ecy - cy) < 0.5 * r
                    and 0.5 * r < math.sqrt(ea * eb) < 2 * r):
                shape = ("ellipse", conic)
                cx, cy, a_ax, b_ax, rms = ecx, ecy, ea, eb, erms
                r = math.sqrt(ea * eb)
                ext_c, ext_r = kernels.ellipse_extent(conic, cx, cy)
    if fitted:
        # Centre standard error from the fit's geometry (the circle's, for an ellipse
        # too): edge noise of at least 0.05 px, plus a bias that grows with the blur.
        # A short arc (most of the disc in a dark stripe) magnifies both.
        centre_se = gain * max(rms, 0.05 + 0.05 * max(edge_w - _BLURRED, 0.0))
        e = centre_se / 0.25
        geom_q = 1.0 / (1.0 + e * e)
    else:
        geom_q = 0.2
    if status == 3:
        if not (d_min <= 2 * r <= d_max) or not (-r < cx < W + r and -r < cy < H + r):
            return None
        if edge_w > max(6.0, 0.35 * r):
            return None  # a specular reflection, or a wall lit (and striped) by an LED
        # On-fraction profile across the disc: mean of the pixels wholly inside the disc
        # on each line. Near the top and bottom the rim is nearly parallel to the lines
        # and cuts through the pixels, so take the narrower chord of the line's two
        # borders (v -/+ 0.5) and stay a pixel inside it (also clears optical blur).
        if shape[0] == "circle":
            prof = profile_kernels.circle_stripes(S, W, H, cx, cy, r, ext_r, float(bg))
        else:
            prow = np.arange(max(int(math.ceil(cy - ext_r)), 0), min(int(math.floor(cy + ext_r)), H - 1) + 1)
            npr = prow.size
            xl, xr = _chords(shape, np.concatenate((prow - 0.5, prow + 0.5)))
            prof = profile_kernels.chord_stripes(
                S, W, prow, np.maximum(xl[:npr], xl[npr:]), np.minimum(xr[:npr], xr[npr:]), float(bg))
        lev_min = None
    else:
        lev_min = prof.pop()
        prof = prof[:3] + [True] + prof[3:]
    vr, nv, lev, ok, plateau, n_on, P, Wd, n_edges, P_se, rise = prof
    n_on, n_edges = int(n_on), int(n_edges)
    sharp_lim = max(3.0, 0.2 * r)
    sharp_q = 1.0 if edge_w <= sharp_lim else (sharp_lim / edge_w) * (sharp_lim / edge_w)
    if not ok:
        return None   # no line inside the disc, or nothing above the background
    duty = Wd / P if math.isfinite(Wd) else n_on / lev.size
    if not math.isfinite(P):
        P = 0.0

    striped = n_edges >= 1 or n_bright >= 2
    if P > 0:
        base = 0.95
    elif striped:
        base = 0.55
    else:
        # An unstriped disc is an LED only if it fits inside one bright stripe, so its
        # extent along the rolling axis must stay under the longest supported period.
        base = 0.45 * min(max(1.0 - 2 * r / 150.0, 0.0), 1.0)
    e = rms / max(0.5, 0.02 * r)
    fit_q = 1.0 / (1.0 + e * e)
    pts_q = 1.0 if x.size >= 8 else 0.6
    quality = fit_q * sharp_q * pts_q * geom_q
    conf = base * quality
    # How disc-like the rim itself is (residual, sharpness), whatever the arc's length.
    rim_q = fit_q * sharp_q

    r0, c0 = box
    Hi, Wi = img_shape
    gcx, gcy = cx + c0, cy + r0
    touch = touch_any or (r0 == 0 and top == 0) or (r0 + H == Hi and bottom == H - 1)
    # The disc itself may run off the image where its rim lies in a dark stripe.
    touch = bool(touch or gcx - ext_c < -1.0 or gcx + ext_c > Wi or gcy - ext_r < -1.0 or gcy + ext_r > Hi)
    if touch:
        conf *= 0.5
    return {"c": gcx, "r_": gcy, "ext_c": ext_c, "ext_r": ext_r, "area": math.pi * a_ax * b_ax,
            "stripes": n_bright, "duty": min(max(duty, 0.0), 1.0), "period": float(P),
            "conf": min(max(conf, 0.0), 1.0), "touch": touch, "radius": float(r),
            "quality": float(quality), "rim_quality": float(rim_q), "level": plateau, "bg": float(bg), "period_se": float(P_se) if P > 0 else math.inf,
            "n_edges": n_edges, "striped": bool(striped), "profile": (lev, nv, vr + r0), "rise": rise + r0,
            "edge_w": float(edge_w), "method": "disc",
            "level_min": float(lev.min()) if lev_min is None else float(lev_min)}


def _record(v, bg, profile):
    """:func:`_disc`'s record from a row of :func:`vlp_sim.vlp.grey_window_kernels.disc_records` (a list)."""
    return {"c": v[0], "r_": v[1], "ext_c": v[2], "ext_r": v[3], "area": v[4], "stripes": int(v[5]), "duty": v[6],
            "period": v[7], "conf": v[8], "touch": v[9] != 0.0, "radius": v[10], "quality": v[11],
            "rim_quality": v[12], "level": v[13], "bg": float(bg), "period_se": v[14], "n_edges": int(v[15]),
            "striped": v[16] != 0.0, "profile": profile, "rise": v[17], "edge_w": v[18], "method": "disc",
            "level_min": v[19]}


def analyse_window(roi, box, img_shape, floor, d_min, d_max, bg, S=None, peak=None, budget=None, info=None,
                   pre=None):
    """All sharp discs in one candidate window ``roi`` (float32, or uint8; rolling frame) at ``box`` (r0, c0).

    ``S``, ``cv2.integral`` of the window (any exact depth) or the 8-bit window itself
    (:func:`vlp_sim.vlp.disc_kernels.line_sum`), and ``peak``, its maximum, are computed
    when not given. ``budget`` (an object with ``take(cost) -> bool``,
    :class:`vlp_sim.vlp.detection.WorkBudget`) is asked for :data:`DISC_COST` before each
    group of bands is measured; when it refuses, the window's analysis stops there.
    ``info`` (a dict) receives ``rest_peak``: the brightest pixel outside the discs
    found (and their blurred rims), when every band became part of a disc, else None
    (then the caller has to look for itself); it may be an upper bound on that pixel,
    and then ``rest_exact`` (a function of no arguments) gives the pixel itself.
    ``pre``, ``(free, result, records, bound)`` of :func:`grey_window`, is the first peel
    already made. Returns the discs (detection record dicts).
    """
    r0, c0 = box
    H, W = roi.shape
    if H < 2 or W < 3:
        return []
    edge_valid = (c0 > 0, c0 + W < img_shape[1])
    if S is None:
        S = cv2.integral(roi, sdepth=cv2.CV_64F)
    origin = (0.5 * W, 0.5 * H)
    out = []
    free = None     # uint8, 1 where no band or found disc explains the pixel yet
    first = None
    clean = True    # every band so far is part of a disc: ``free`` is what no disc explains
    # Discs found and not yet blanked in ``free`` (centre, radius: 1/16 px). They are
    # blanked only when the light outside them may be another LED: a bound on it
    # (grey_window_kernels.rest_bound) usually shows it is not.
    blank = []
    recs = bound = None
    if info is not None:
        info["rest_peak"] = None
    for it in range(3):
        if it == 0 and pre is not None:
            free, res, recs, bound = pre
            use_free = False
        else:
            if blank:
                if it != 1 or bound is None or bound != bound:
                    bound = grey_window_kernels.rest_bound(roi, free, np.array(blank, np.int64))
                if bound - bg <= floor or (first is not None and bound - bg < _PEEL_FRACTION * first):
                    # The masked maximum is no more than the bound: the test below holds for it.
                    if info is not None and clean:
                        info["rest_peak"] = bound
                        info["rest_exact"] = lambda free=free, blank=blank: _blanked_peak(roi, free, blank)
                    break
                _blank(free, blank)
                blank = []
            if free is not None:
                peak = cv2.minMaxLoc(roi, free)[1]
            elif peak is None:
                peak = float(roi.max())
            # (A 1 x 5 mean below never exceeds the maximum: these two tests hold for it too.)
            if peak - bg <= floor or (first is not None and peak - bg < _PEEL_FRACTION * first):
                if info is not None and clean and free is not None:
                    info["rest_peak"] = float(peak)
                break
            use_free = free is not None
            if free is None:
                free = np.empty((H, W), np.uint8)   # the first peel writes it whole
            res = _peel(roi, S, bg, bg + 0.5 * (peak - bg), free, use_free, edge_valid, origin, d_min, d_max, budget,
                        6)
        if res[0] in (0, 1):
            # Fewer than 6 pixels: a few hot pixels set the maximum; along a line the
            # LED is uniform, so a 1 x 5 mean finds its level without smearing the stripes.
            sm = cv2.blur(roi.astype(np.float32, copy=False), (5, 1)) if W >= 5 else roi
            peak = float(sm.max()) if not use_free else cv2.minMaxLoc(sm, free)[1]
            if peak - bg <= floor or (first is not None and peak - bg < _PEEL_FRACTION * first):
                # (What is left is light the LEDs throw on walls next to them, up to ~10 %
                # of their level, not another LED.)
                break
            res = _peel(roi, S, bg, bg + 0.5 * (peak - bg), free, use_free, edge_valid, origin, d_min, d_max,
                        budget, 0)
        (status, n_px, n_bands, n_all, n_grouped, left, refused, n_done, stopped, gstat, gsc, goff, xs, ys, poff,
         vr, nv, lev) = res
        if first is None:
            first = peak - bg
        if status in (0, 2):
            break   # nothing set, or texture (more than MAX_BANDS components)
        if status == 4 or n_bands == 0:
            clean = False   # fewer than 3 pixels, or no band left
            continue
        if budget is not None:
            budget.left = left
            budget.refused += refused
        if n_bands != n_all:
            clean = False   # specks dropped: bright pixels no disc will explain
        if n_grouped != n_bands:
            clean = False   # too many groups: a textured surface
        rows = gsc.tolist()
        stats = gstat.tolist()
        # Circles with their stripes measured: their records in one call (the arithmetic
        # of _disc, compiled).
        if it > 0 or pre is None:
            recs = (grey_window_kernels.disc_records(gstat, gsc, goff, poff, r0, c0, H, W, img_shape[0], img_shape[1],
                                                _BLURRED) if 2 in stats else None)
        if recs is not None:
            recs = recs.tolist()
        for g in range(n_done):
            sc = rows[g]
            q0, q1, p0, p1 = goff[g], goff[g + 1], poff[g], poff[g + 1]
            if stats[g] == 2:
                m = _record(recs[g], bg, (lev[p0:p1], nv[p0:p1], vr[p0:p1] + r0))
            else:
                m = _disc(stats[g], xs[q0:q1], ys[q0:q1], sc[:14], [vr[p0:p1], nv[p0:p1], lev[p0:p1]] + sc[14:],
                          (H, W), S, bg, (r0, c0), img_shape, d_min, d_max)
            if m is None:
                clean = False
                continue
            out.append(m)
            # The found disc (and its blurred rim) is blanked before looking for dimmer LEDs.
            rad = max(m["ext_r"], m["ext_c"]) + 3
            blank.append((int(round((m["c"] - c0) * 16)), int(round((m["r_"] - r0) * 16)), int(round(rad * 16))))
        if stopped:
            return out   # the work budget refused the next group
    return out


def _blank(free, blank):
    """Blank the discs ``blank`` (centre x, y, radius in 1/16 px) in ``free``."""
    for cx, cy, rad in blank:
        cv2.circle(free, (cx, cy), rad, 0, thickness=-1, shift=4)


def _blanked_peak(roi, free, blank):
    """The brightest pixel of ``roi`` left in ``free`` once the discs ``blank`` are blanked in it."""
    _blank(free, blank)
    return float(cv2.minMaxLoc(roi, free)[1])


# -------------------------------------------------------------------- candidates


def merge_boxes(boxes, max_gap):
    """Union of boxes (r0, r1, c0, c1) that overlap across the lines and lie within ``max_gap`` lines
    (pass by pass over the boxes sorted, each joined to the first merged one it overlaps:
    :func:`vlp_sim.vlp.frame_kernels.merge_boxes`)."""
    B = frame_kernels.merge_boxes(np.asarray(boxes, np.int64).reshape(-1, 4), int(max_gap))
    return [tuple(b) for b in B.tolist()]
