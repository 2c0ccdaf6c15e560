"""A window of an 8-bit grey frame in one compiled call (:mod:`vlp_sim.vlp.combine`, :mod:`vlp_sim.vlp.disc`).

On the rig's frame each window cost ~0.1 ms, a third of it Python between kernel calls:
the crop, its levels, the first peel (:mod:`vlp_sim.vlp.window_kernels`), each
measured circle's detection record (~25 lines of arithmetic), and the blanking of the
discs found (``cv2.circle``, a masked maximum) to see whether light is left for
another LED. Here:

- :func:`grey_window` copies the window (transposed for column readout), takes its
  levels, makes the first peel and the records of its measured circles, and bounds the
  light left outside its discs;
- :func:`disc_records` is :func:`vlp_sim.vlp.disc._disc`'s arithmetic for a circle
  whose stripes are measured (status 2), in its order and with Python's ``min`` / ``max``;
- :func:`rest_bound` bounds from above what ``cv2.minMaxLoc`` finds once the discs are
  blanked by ``cv2.circle``: both tests that use it only ask whether the light left is
  below a level, so the blanking itself is done only when the bound does not settle them.

tests/test_detection_kernels.py holds each to the code it stands for. Loops run over
slices indexed from 0: a ``range(a, b)`` with a variable start makes Numba test every
index for wrap-around, and the loop does not vectorise (~10 x slower here).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import overload

from .frame_kernels import JIT
from .frame_kernels import pmax as _pmax
from .frame_kernels import pmin as _pmin
from .window_kernels import peel_fit, window_levels

__all__ = ["grey_window", "disc_records", "rest_bound"]


def _span_max(row, frow, x0, x1):
    """The largest of 0 and the pixels ``row[x0:x1]`` where ``frow`` is 1 (compiled per
    pixel type: :func:`_span_max_typed`)."""
    seg, fseg = row[x0:x1], frow[x0:x1]
    return max(0.0, max((float(v) for v, f in zip(seg, fseg) if f), default=0.0))


@overload(_span_max, jit_options=JIT, inline="always")
def _span_max_typed(row, frow, x0, x1):
    # Loops over slices indexed from 0 (no wrap-around test per pixel), the maximum
    # starting from a constant: they vectorise, ~10 x faster than by index.
    if isinstance(row.dtype, types.Integer) and row.dtype.bitwidth == 8:
        def bytes_(row, frow, x0, x1):
            # Masked with 0x00 / 0xFF and kept in bytes.
            seg = row[x0:x1]
            fseg = frow[x0:x1]
            m = np.uint8(0)
            for j in range(seg.size):
                v = np.uint8(seg[j] & np.uint8(-np.int8(fseg[j])))
                m = m if m > v else v
            return m
        return bytes_

    def other(row, frow, x0, x1):
        seg = row[x0:x1]
        fseg = frow[x0:x1]
        m = np.float64(0.0)
        for j in range(seg.size):
            v = np.float64(seg[j]) if fseg[j] != 0 else 0.0
            m = m if m > v else v
        return m
    return other


@njit(**JIT)
def rest_bound(roi, free, circles):
    """An upper bound on what ``cv2.minMaxLoc(roi, free)[1]`` gives once each circle of
    ``circles`` is blanked in ``free`` by ``cv2.circle(free, (cx, cy), r, 0, -1, shift=4)``.

    OpenCV fills a polygon inscribed in the circle (vertices every 5 to 90 degrees, by
    the radius: its ``EllipseEx``), with edges rounded to whole pixels: every pixel
    whose centre lies 2 px inside the polygon's inscribed circle is blanked (checked
    against ``cv2.circle`` on random circles, tests/test_detection_kernels.py). The
    maximum over the pixels of ``free`` outside those (and 0) is at least the masked
    maximum, which ``cv2.minMaxLoc`` gives as 0 when no pixel is left.

    Parameters
    ----------
    roi : (h, w) uint8 or float32
    free : (h, w) uint8
        0 or 1.
    circles : (k, 3) int64
        Centre x, y and radius in 1/16 px (``shift=4``).

    Returns
    -------
    float
    """
    H, W = roi.shape
    k = circles.shape[0]
    cx = np.empty(k)
    cy = np.empty(k)
    in2 = np.empty(k)
    for q in range(k):
        cx[q], cy[q] = circles[q, 0] / 16.0, circles[q, 1] / 16.0
        r16 = circles[q, 2]
        rr = (r16 * 4096 + 32768) >> 16   # the radius that sets OpenCV's vertex spacing
        step = 90.0 if rr < 3 else (30.0 if rr < 10 else (18.0 if rr < 15 else 5.0))
        ri = (r16 / 16.0) * math.cos(math.pi * step / 360.0) - 2.0
        in2[q] = ri * ri if ri > 0 else -1.0
    # Pixels lo..hi of line y lie surely inside one of the circles: the spans of each
    # line, sorted (found first, in a loop of their own: the maximum's loop below then
    # vectorises).
    lo = np.empty((H, k + 1), np.int64)
    hi = np.empty((H, k + 1), np.int64)
    ns = np.zeros(H, np.int64)
    for y in range(H):
        n = 0
        for q in range(k):
            dy = y - cy[q]
            h2 = in2[q] - dy * dy
            if h2 >= 0:
                h = math.sqrt(h2)
                a, b = int(math.ceil(cx[q] - h)), int(math.floor(cx[q] + h))
                a, b = max(a, 0), min(b, W - 1)
                if a <= b:
                    p = n
                    while p > 0 and lo[y, p - 1] > a:
                        lo[y, p], hi[y, p] = lo[y, p - 1], hi[y, p - 1]
                        p -= 1
                    lo[y, p], hi[y, p] = a, b
                    n += 1
        lo[y, n] = hi[y, n] = W   # the last span runs to the line's end
        ns[y] = n
    best = 0.0
    for y in range(H):
        row = roi[y]
        frow = free[y]
        x = 0
        for t in range(ns[y] + 1):
            sm = _span_max(row, frow, x, lo[y, t])
            best = best if best > sm else sm
            x = max(x, hi[y, t] + 1)
    return max(float(best), 0.0)


@njit(**JIT)
def disc_records(gstat, gsc, goff, poff, r0, c0, H, W, Hi, Wi, blurred):
    """The detection record of each group of a peel whose circle and stripes :func:`peel_fit` measured.

    The arithmetic of :func:`vlp_sim.vlp.disc._disc` for status 2 (a circle whose
    stripes are measured), in its order and with Python's ``min`` / ``max``: confidence
    from the rim residual, sharpness, point count and centre error; the touch test; the
    centre in the rolling frame.

    Parameters
    ----------
    gstat, gsc, goff, poff : arrays
        :func:`peel_fit`'s group statuses, scalars, chord-end and profile offsets.
    r0, c0 : int
        The window's origin in the rolling frame (px).
    H, W : int
        The window's size; ``Hi``, ``Wi``: the rolling frame's.
    blurred : float
        Rim width (px) above which the image counts as blurred.

    Returns
    -------
    (n_done, 20) float64
        One row per group: the record's c, r_, ext_c, ext_r, area, stripes, duty, period,
        conf, touch, radius, quality, rim_quality, level, period_se, n_edges, striped,
        rise, edge_w and level_min (booleans as 1.0 / 0.0, counts as whole numbers);
        nan rows for groups of any other status.
    """
    n = gstat.size
    out = np.full((n, 20), np.nan)
    for g in range(n):
        if gstat[g] != 2:
            continue
        sc = gsc[g]
        edge_w, top, bottom = sc[0], int(sc[1]), int(sc[2])
        n_bright, touch_any, fitted = int(sc[6]), sc[7] != 0, sc[8] != 0
        cx, cy, r, rms, gain = sc[9], sc[10], sc[11], sc[12], sc[13]
        plateau, n_on, P, Wd, n_edges, P_se, rise, lev_min = (sc[14], int(sc[15]), sc[16], sc[17], int(sc[18]),
                                                               sc[19], sc[20], sc[21])
        ext_c = ext_r = r
        if fitted:
            centre_se = gain * _pmax(rms, 0.05 + 0.05 * _pmax(edge_w - blurred, 0.0))
            e = centre_se / 0.25
            geom_q = 1.0 / (1.0 + e * e)
        else:
            geom_q = 0.2
        sharp_lim = _pmax(3.0, 0.2 * r)
        sharp_q = 1.0 if edge_w <= sharp_lim else (sharp_lim / edge_w) * (sharp_lim / edge_w)
        duty = Wd / P if math.isfinite(Wd) else n_on / (poff[g + 1] - poff[g])
        if not math.isfinite(P):
            P = 0.0
        striped = n_edges >= 1 or n_bright >= 2
        if P > 0:
            base = 0.95
        elif striped:
            base = 0.55
        else:
            base = 0.45 * _pmin(_pmax(1.0 - 2 * r / 150.0, 0.0), 1.0)
        e = rms / _pmax(0.5, 0.02 * r)
        fit_q = 1.0 / (1.0 + e * e)
        pts_q = 1.0 if goff[g + 1] - goff[g] >= 8 else 0.6
        quality = fit_q * sharp_q * pts_q * geom_q
        conf = base * quality
        rim_q = fit_q * sharp_q
        gcx, gcy = cx + c0, cy + r0
        touch = touch_any or (r0 == 0 and top == 0) or (r0 + H == Hi and bottom == H - 1)
        touch = touch or gcx - ext_c < -1.0 or gcx + ext_c > Wi or gcy - ext_r < -1.0 or gcy + ext_r > Hi
        if touch:
            conf *= 0.5
        row = out[g]
        row[0], row[1], row[2], row[3], row[4] = gcx, gcy, ext_c, ext_r, math.pi * r * r
        row[5], row[6], row[7] = n_bright, _pmin(_pmax(duty, 0.0), 1.0), P
        row[8], row[9], row[10], row[11], row[12] = _pmin(_pmax(conf, 0.0), 1.0), 1.0 if touch else 0.0, r, quality, rim_q
        row[13], row[14], row[15], row[16] = plateau, P_se if P > 0 else np.inf, n_edges, 1.0 if striped else 0.0
        row[17], row[18], row[19] = rise + r0, edge_w, lev_min
    return out


@njit(**JIT)
def grey_window(img, roll_rows, r0, r1, c0, c1, Hi, Wi, thr, in_top, in_bottom, in_left, in_right, floor, max_bands,
                edge_left, edge_right, d_max, walk, max_groups, budget_left, ellipse_cost, disc_cost, max_dark_gap,
                blurred, d_min):
    """A window of an 8-bit grey frame through its levels and, when it has light enough, its first peel.

    What :func:`vlp_sim.vlp.combine.window` and :func:`vlp_sim.vlp.disc.analyse_window`
    did first for such a window, in one call: the contiguous copy of the window in the
    rolling frame (transposed when the lines are image columns), :func:`window_levels`,
    the noise floor of its border, the first peel (:func:`peel_fit` at half of its
    peak above the background, at least 6 pixels), the records of its measured circles
    (:func:`disc_records`) and, when those are all its discs (no ellipse to try, no
    group refused), :func:`rest_bound` on the light left outside them.

    Parameters
    ----------
    img : (H, W) uint8
        The frame.
    roll_rows : bool
        Whether the readout lines are the image rows (else the window is transposed).
    r0, r1, c0, c1 : int
        The window in the rolling frame (px).
    Hi, Wi : int
        The rolling frame's size.
    thr : float
        Search threshold: a window whose peak is not above it is skipped.
    in_top, in_bottom, in_left, in_right : bool
        As for :func:`window_levels`.
    floor : float
        Least LED level above the background (image units), before the window's own
        noise floor.
    max_bands ... d_min
        As for :func:`peel_fit` (``budget_left`` the work left).

    Returns
    -------
    code : int
        0: the peak is not above ``thr``; 1: not bright enough above the background for a
        peel (``peak - bg <= max(floor, noise_floor)``); 2: the first peel was made.
    roi, free : (h, w) uint8
        The window and the peel's free mask (unset unless ``code`` is 2).
    peak, bg, noise_floor : float
        :func:`window_levels`' peak and median, and ``5 (p75 - p50) / 0.674``.
    res : tuple
        :func:`peel_fit`'s results (those of an empty 1 x 1 window unless ``code`` is 2).
    recs : (n_done, 20) float64
        :func:`disc_records` of its groups.
    bound : float
        :func:`rest_bound` of ``free`` outside the discs of ``recs`` (blanked as
        :func:`vlp_sim.vlp.disc.analyse_window` blanks them: radius ``max(ext_r, ext_c) + 3``),
        or nan when not all of the peel's discs are in ``recs`` or there is none.
    """
    h, w = r1 - r0, c1 - c0
    if roll_rows:
        roi = img[r0:r1, c0:c1].copy()   # (a whole-array copy: ~5 x faster than line by line)
    else:
        roi = np.empty((h, w), np.uint8)
        for j in range(w):
            src = img[c0 + j]
            for i in range(h):
                roi[i, j] = src[r0 + i]
    peak, bg, p50, p75 = window_levels(roi, thr, in_top, in_bottom, in_left, in_right)
    noise_floor = 5.0 * (p75 - p50) / 0.674
    code = 0
    free = np.empty((h, w), np.uint8)
    d = np.zeros((1, 1), np.uint8)
    if peak > thr:
        code = 1
        fl = noise_floor if noise_floor > floor else floor
        if not peak - bg <= fl:
            code = 2
    if code == 2:
        level = np.float32(bg + 0.5 * (peak - bg))
        t = np.int16(min(max(np.floor(level), -1), 255))
        res = peel_fit(roi, t, free, False, 6, max_bands, roi, bg, edge_left, edge_right, 0.5 * w, 0.5 * h, d_max,
                       walk, max_groups, budget_left, ellipse_cost, disc_cost, max_dark_gap, blurred, d_min)
    else:
        res = peel_fit(d, np.int16(255), d, False, 6, max_bands, d, bg, edge_left, edge_right, 0.5, 0.5, d_max,
                       walk, max_groups, budget_left, ellipse_cost, disc_cost, max_dark_gap, blurred, d_min)
    gstat, gsc, goff, poff = res[9], res[10], res[11], res[14]
    recs = disc_records(gstat, gsc, goff, poff, r0, c0, h, w, Hi, Wi, blurred)
    bound = np.nan
    n = gstat.size
    if code == 2 and res[0] == 3 and res[2] > 0 and not res[8]:
        blank = np.empty((n, 3), np.int64)
        nb = 0
        only = True
        for g in range(n):
            if gstat[g] == 3:
                only = False   # an ellipse to try: its disc is the caller's
            elif gstat[g] == 2 and not math.isnan(recs[g, 0]):
                rad = _pmax(recs[g, 3], recs[g, 2]) + 3
                blank[nb, 0] = round((recs[g, 0] - c0) * 16)
                blank[nb, 1] = round((recs[g, 1] - r0) * 16)
                blank[nb, 2] = round(rad * 16)
                nb += 1
        if only and nb > 0:
            bound = rest_bound(roi, free, blank[:nb])
    return code, roi, free, peak, bg, noise_floor, res, recs, bound
