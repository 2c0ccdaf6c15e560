"""Compiled kernels of each candidate window of 8-bit and float frames (:mod:`vlp_sim.vlp.combine`, :mod:`vlp_sim.vlp.disc`).

Per window, the set-up (peak, border percentiles) and each peel of the sharp-disc path
(threshold, labels, runs, chord ends, band groups, each group's circle and stripes)
were a dozen Python steps and kernel calls of a few microseconds each. Here:

- :func:`window_levels` finds an 8-bit window's peak and border percentiles in one pass;
- :func:`peel` thresholds a window, labels the bright pixels' 8-connected components
  as ``cv2.connectedComponents`` numbers them, and measures their bands
  (:func:`vlp_sim.vlp.disc_kernels.bands`);
- :func:`fit_group` fits the circle of one group of bands and measures its stripes;
- :func:`peel_fit` does a whole peel: :func:`peel`, the band groups and
  :func:`fit_group` for each, spending the work budget as the Python did.

Each gives the values of the OpenCV / NumPy / Python code it replaced bit for bit
(tests/test_detection_kernels.py). The frame-wide kernels they share (masks, runs,
labels) are in :mod:`vlp_sim.vlp.frame_kernels`; Numba options as in
:mod:`vlp_sim.vlp.disc_kernels`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import disc_kernels, profile_kernels
from .frame_kernels import JIT, find_root, join_runs, kth, mask_words, word_runs

__all__ = ["window_levels", "peel", "fit_group", "peel_fit"]


@njit(**JIT)
def window_levels(native, thr, in_top, in_bottom, in_left, in_right):
    """A window's peak and border percentiles, in one pass.

    Parameters
    ----------
    native : (h, w) uint8
        The window's pixels.
    thr : float
        Search threshold: when the peak is not above it, nothing else is done.
    in_top, in_bottom, in_left, in_right : bool
        Whether the first line, the last line, the first column and the last column lie
        inside the image (not on its border).

    Returns
    -------
    (peak, median, p50, p75) : floats
        The window's maximum; the median of its border ring (the first and last lines,
        then the first and last columns, corners twice: element ``n // 2`` when sorted);
        and element ``m // 2`` and ``(3 m) // 4`` of the border pixels on the sides
        inside the image (all four when they are; ``native[0, 0]`` alone when none is).
        When the peak is not above ``thr`` the others are nan.
    """
    h, w = native.shape
    peak = np.uint8(0)
    for i in range(h):
        row = native[i]
        for j in range(w):
            peak = max(peak, row[j])
    if not peak > thr:
        return float(peak), np.nan, np.nan, np.nan
    ring = np.zeros(256, np.int64)
    side = np.zeros(256, np.int64)
    n_side = 0
    inside = (in_top, in_bottom, in_left, in_right)
    for t in range(4):
        m = w if t < 2 else h
        for q in range(m):
            if t == 0:
                v = native[0, q]
            elif t == 1:
                v = native[h - 1, q]
            elif t == 2:
                v = native[q, 0]
            else:
                v = native[q, w - 1]
            ring[v] += 1
            if inside[t]:
                side[v] += 1
                n_side += 1
    med = float(kth(ring, (2 * (w + h)) // 2))
    if n_side == 0:
        v0 = float(native[0, 0])
        return float(peak), med, v0, v0
    return float(peak), med, float(kth(side, n_side // 2)), float(kth(side, (3 * n_side) // 4))


@njit(**JIT)
def peel(roi, level, free, use_free, min_px, max_bands, S, bg, edge_left, edge_right, ox, oy, d_max, walk):
    """One peel of the sharp-disc path: the bright pixels, their components, their bands.

    Does what ``binary = (roi > level) & free``, ``cv2.connectedComponents`` (8-connected)
    on the set pixels' bounding box, :func:`vlp_sim.vlp.disc_kernels.line_runs` and
    :func:`vlp_sim.vlp.disc_kernels.bands` did, in one call. Components are numbered as
    OpenCV's block-based labelling numbers them: by the first 2 x 2 block of the
    bounding box (in raster order of blocks) that holds one of their pixels; the runs,
    and so the bands, come in that order.

    Parameters
    ----------
    roi : (h, w) float32
        The window.
    level : number
        Band threshold (a pixel is set when above it): :func:`vlp_sim.vlp.frame_kernels.native_threshold`.
    free : (h, w) uint8
        Where no band or disc explains the pixel yet (1) or does (0). When ``use_free``,
        only pixels with ``free`` set count, and the set ones are cleared in it (status 3
        and 4); otherwise it is written whole, 1 where no pixel is set (any status).
    min_px : int
        Fewer set pixels than this: status 1 (``free`` unchanged when ``use_free``).
    max_bands : int
        More components than this: status 2 (texture).
    S, bg, edge_left, edge_right, ox, oy, d_max, walk
        As for :func:`vlp_sim.vlp.disc_kernels.bands`.

    Returns
    -------
    status : int
        0 no set pixel, 1 fewer than ``min_px``, 2 more than ``max_bands`` components,
        4 fewer than 3 set pixels (``free`` updated, no bands), 3 bands measured.
    n_px : int
        Set pixels.
    n_all, extent, ends, ok, band, mom
        :func:`vlp_sim.vlp.disc_kernels.bands`' results (empty unless status 3).
    """
    H, W = roi.shape
    # The mask on lines of whole 64-bit words, so that runs are found a word at a time:
    # most of a window is background, much of an LED solid.
    words, counts, n_px = mask_words(roi, level, free, use_free, True)
    e_extent = np.empty((4, 0), np.int64)
    e_ends = np.empty((4, 0))
    e_ok = np.zeros(0, np.bool_)
    e_band = np.empty(0, np.int64)
    e_mom = np.zeros((0, 10))
    if n_px == 0:
        return 0, 0, 0, e_extent, e_ends, e_ok, e_band, e_mom
    if n_px < min_px:
        return 1, n_px, 0, e_extent, e_ends, e_ok, e_band, e_mom
    ry, rx0, rx1, first = word_runs(words, counts, W, n_px)
    n_runs = ry.size
    bx = rx0.min()
    by = ry[0]
    # 8-connected runs of neighbouring lines join; the root of a set is its least run.
    parent = join_runs(first, rx0, rx1, n_runs, 1)
    # Each component's first 2 x 2 block of the bounding box, in raster order of blocks.
    big = np.int64(1) << 62
    comp_key = np.full(n_runs, big, np.int64)
    n_comp = 0
    root = np.empty(n_runs, np.int64)
    for r in range(n_runs):
        q = find_root(parent, r)
        root[r] = q
        if q == r:
            n_comp += 1
        kb = ((ry[r] - by) >> 1) * (W + 1) + ((rx0[r] - bx) >> 1)
        if kb < comp_key[q]:
            comp_key[q] = kb
    if n_comp > max_bands:
        return 2, n_px, 0, e_extent, e_ends, e_ok, e_band, e_mom
    roots = np.empty(n_comp, np.int64)
    c = 0
    for r in range(n_runs):
        if root[r] == r:
            roots[c] = r
            c += 1
    order = np.argsort(comp_key[roots])
    rank = np.empty(n_runs, np.int64)
    for t in range(n_comp):
        rank[roots[order[t]]] = t + 1
    # Per (component, line): first and last pixel, pixel count; by (label, line).
    key = np.empty(n_runs, np.int64)
    for r in range(n_runs):
        key[r] = rank[root[r]] * H + ry[r]
    srt = np.argsort(key, kind="mergesort")
    m = 0
    kk = np.empty(n_runs, np.int64)
    jl = np.empty(n_runs, np.int64)
    jr = np.empty(n_runs, np.int64)
    cnt = np.empty(n_runs, np.int64)
    for t in range(n_runs):
        r = srt[t]
        if m > 0 and key[r] == kk[m - 1]:
            jl[m - 1] = min(jl[m - 1], rx0[r])
            jr[m - 1] = max(jr[m - 1], rx1[r])
            cnt[m - 1] += rx1[r] - rx0[r] + 1
        else:
            kk[m], jl[m], jr[m], cnt[m] = key[r], rx0[r], rx1[r], rx1[r] - rx0[r] + 1
            m += 1
    if use_free:
        for r in range(n_runs):
            row = free[ry[r]]
            for x in range(rx0[r], rx1[r] + 1):
                row[x] = 0
    if n_px < 3:
        return 4, n_px, 0, e_extent, e_ends, e_ok, e_band, e_mom
    rows = np.empty(m, np.int64)
    labs = np.empty(m, np.int64)
    for t in range(m):
        rows[t] = kk[t] % H
        labs[t] = kk[t] // H
    n_all, extent, ends, ok, band, mom = disc_kernels.bands(
        roi, S, bg, rows, labs, jl[:m], jr[:m], cnt[:m], edge_left, edge_right, ox, oy, d_max, walk)
    return 3, n_px, n_all, extent, ends, ok, band, mom


@njit(**JIT)
def fit_group(ends, ok, band, mom, extent, idx, ox, oy, blurred, edge_left, edge_right, S, W, H, d_min, d_max, bg):
    """The circle of one group of bands and, when no ellipse is to be tried, its stripes.

    What :func:`vlp_sim.vlp.disc.analyse_window` did per group with :func:`vlp_sim.vlp.disc_kernels.group_points`,
    ``kasa``, ``refine_circle`` and :func:`vlp_sim.vlp.profile_kernels.circle_stripes`
    and the Python between them, in one call (the same arithmetic, in the same order).

    Parameters
    ----------
    ends, ok, band, mom, extent : arrays
        From :func:`vlp_sim.vlp.disc_kernels.bands`.
    idx : (g,) int64
        Band indices of the group.
    ox, oy : float
        Point the moments were taken about (px).
    blurred : float
        Rim width (px) above which only the lines near full level are fitted.
    edge_left, edge_right : bool
        False where the window's side is the image border.
    S, W, H : array, int, int
        The window's integral (or the 8-bit window: :func:`vlp_sim.vlp.disc_kernels.line_sum`) and size.
    d_min, d_max, bg : float
        Diameter range (px); background level.

    Returns
    -------
    status : int
        0: fewer than 4 chord ends; 1: the circle fit failed; 2: a circle whose stripes
        are measured; 3: a circle for which an ellipse is to be tried (the caller
        measures the stripes); 4: outside the diameter range or the window, or a rim
        too soft; 5: no line inside the disc, or nothing above the background.
    x, y : (n,) float64
        The chord ends fitted (px).
    edge_w, top, bottom, left, right, widest, n_bright, touch, fitted, cx, cy, r, rms, gain
        Rim width (px), the group's extent (window px; widest chord, bright stripes
        along the lines), whether a band reaches the image border, whether a circle
        was fitted, its centre, radius and rms (px), and the centre's error gain.
    rows, n, level, plateau, n_on, P, Wd, n_edges, P_se, rise
        :func:`vlp_sim.vlp.profile_kernels.circle_stripes`' results (status 2; empty
        or nan otherwise).
    level_min : float
        The least of ``level`` (nan when empty).
    """
    xya, moments, med = disc_kernels.group_points(ends, ok, band, mom, idx)
    x = xya[0]
    y = xya[1]
    e_i = np.empty(0, np.int64)
    e_f = np.empty(0)
    nan = np.nan
    top, bottom = extent[0, idx[0]], extent[1, idx[0]]
    left, right = extent[2, idx[0]], extent[3, idx[0]]
    widest = right - left + 1
    touch = False
    for i in idx:
        top = min(top, extent[0, i])
        bottom = max(bottom, extent[1, i])
        left = min(left, extent[2, i])
        right = max(right, extent[3, i])
        widest = max(widest, extent[3, i] - extent[2, i] + 1)
        touch = touch or (not edge_left and extent[2, i] <= 0) or (not edge_right and extent[3, i] >= W - 1)
    # Bright stripes: runs of lines covered by the group's bands (caps included).
    order = np.argsort(extent[0][idx], kind="mergesort")
    n_bright = 0
    end = -10
    for t in order:
        i = idx[t]
        if extent[0, i] > end + 1:
            n_bright += 1
        end = max(end, extent[1, i])
    if x.size < 4:
        return (0, x, y, nan, top, bottom, left, right, widest, n_bright, touch, False, nan, nan, nan, nan, nan,
                e_i, e_f, e_f, nan, 0, nan, nan, 0, nan, nan, nan)
    edge_w = 1.0 / max(med, 1e-6)
    span = bottom - top + 1
    cx, cy, r, rms = disc_kernels.kasa(moments)
    fitted = not (not math.isfinite(r) or span < 3 or r > 2.0 * widest + 4)
    if not fitted:
        cx, cy, r = 0.5 * (left + right), 0.5 * (top + bottom), 0.5 * widest
        rms, gain = 0.0, np.inf
    else:
        iters = 1
        if edge_w > blurred:
            amp = xya[2]
            strong = amp >= 0.9 * amp.max()
            if strong.sum() >= max(8, 0.5 * x.size):
                x, y, iters = x[strong], y[strong], 2
        cx, cy, r, rms, gain = disc_kernels.refine_circle(x, y, cx + ox, cy + oy, r, iters)
        if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(rms) and r > 0):
            return (1, x, y, edge_w, top, bottom, left, right, widest, n_bright, touch, fitted, cx, cy, r, rms,
                    gain, e_i, e_f, e_f, nan, 0, nan, nan, 0, nan, nan, nan)
        if rms > 0.12 and x.size >= 12 and span >= 0.5 * r:
            return (3, x, y, edge_w, top, bottom, left, right, widest, n_bright, touch, fitted, cx, cy, r, rms,
                    gain, e_i, e_f, e_f, nan, 0, nan, nan, 0, nan, nan, nan)
    if (not (d_min <= 2 * r <= d_max) or not (-r < cx < W + r and -r < cy < H + r)
            or edge_w > max(6.0, 0.35 * r)):
        return (4, x, y, edge_w, top, bottom, left, right, widest, n_bright, touch, fitted, cx, cy, r, rms, gain,
                e_i, e_f, e_f, nan, 0, nan, nan, 0, nan, nan, nan)
    vr, nv, lev, good, plateau, n_on, P, Wd, n_edges, P_se, rise = profile_kernels.circle_stripes(
        S, W, H, cx, cy, r, r, bg)
    return (2 if good else 5, x, y, edge_w, top, bottom, left, right, widest, n_bright, touch, fitted, cx, cy, r,
            rms, gain, vr, nv, lev, plateau, n_on, P, Wd, n_edges, P_se, rise, lev.min() if lev.size else nan)


@njit(**JIT)
def peel_fit(roi, level, free, use_free, min_px, max_bands, S, bg, edge_left, edge_right, ox, oy, d_max, walk,
             max_groups, budget_left, ellipse_cost, disc_cost, max_dark_gap, blurred, d_min):
    """One peel of the sharp-disc path through to each group's circle and stripes.

    :func:`peel`, :func:`vlp_sim.vlp.disc_kernels.group_bands` and :func:`fit_group` for
    each group in turn, in one call, with the work budget as
    :func:`vlp_sim.vlp.disc.analyse_window` spends it: ellipses tried while grouping
    cost ``ellipse_cost``, each group measured ``disc_cost``; the first group refused
    stops the peel (``stopped``).

    Returns
    -------
    status, n_px : int
        As :func:`peel`'s.
    n_bands, n_all, n_grouped : int
        Bands kept, bands found, bands placed in groups (0 when the groups were too many).
    left, refused : float, int
        Budget left; steps refused (ellipses and groups).
    n_done, stopped : int, bool
        Groups measured; whether a group was refused.
    gstat : (n_done,) int64
        :func:`fit_group`'s status of each group.
    gsc : (n_done, 22) float64
        Its scalars: edge_w, top, bottom, left, right, widest, n_bright, touch, fitted,
        cx, cy, r, rms, gain, plateau, n_on, P, Wd, n_edges, P_se, rise, level_min.
    goff, xs, ys : arrays
        Chord ends fitted of group g: ``xs[goff[g]:goff[g + 1]]`` (and ``ys``).
    poff, vr, nv, lev : arrays
        Stripe profile of group g (status 2): ``vr[poff[g]:poff[g + 1]]`` and so on.
    """
    H, W = roi.shape
    status, n_px, n_all, extent, ends, ok, band, mom = peel(roi, level, free, use_free, min_px, max_bands, S, bg,
                                                            edge_left, edge_right, ox, oy, d_max, walk)
    n_bands = extent.shape[1]
    left = budget_left
    refused = 0
    n_done = 0
    stopped = False
    n_grouped = 0
    n_groups = 0
    group = np.empty(0, np.int64)
    order = np.empty(0, np.int64)
    if status == 3 and n_bands > 0:
        group, n_groups, order, too_many, left, refused = disc_kernels.group_bands(
            extent, mom, ends, ok, band, max_groups, left, ellipse_cost, max_dark_gap)
        if too_many:
            n_groups = 0
        else:
            n_grouped = order.size
    # Each group's bands, in the order they were placed.
    # (No groups: too many, or no bands; then nothing below runs.)
    gsize = np.zeros(n_groups + 1, np.int64)
    members = np.empty(order.size if n_groups > 0 else 0, np.int64)
    if n_groups > 0:
        for i in order:
            gsize[group[i] + 1] += 1
        for g in range(n_groups):
            gsize[g + 1] += gsize[g]
        fill = gsize[:n_groups].copy()
        for i in order:
            members[fill[group[i]]] = i
            fill[group[i]] += 1
    gstat = np.zeros(n_groups, np.int64)
    gsc = np.full((n_groups, 22), np.nan)
    goff = np.zeros(n_groups + 1, np.int64)
    poff = np.zeros(n_groups + 1, np.int64)
    xs = np.empty(2 * ends.shape[1] + 1)
    ys = np.empty(2 * ends.shape[1] + 1)
    n_prof = 0
    vr = np.empty(0, np.int64)
    nv = np.empty(0)
    lev = np.empty(0)
    for g in range(n_groups):
        if left < disc_cost:
            refused += 1
            stopped = True
            break
        left -= disc_cost
        res = fit_group(ends, ok, band, mom, extent, members[gsize[g]:gsize[g + 1]], ox, oy, blurred, edge_left,
                        edge_right, S, W, H, d_min, d_max, bg)
        gstat[g] = res[0]
        x, y = res[1], res[2]
        goff[g + 1] = goff[g] + x.size
        xs[goff[g]:goff[g + 1]] = x
        ys[goff[g]:goff[g + 1]] = y
        row = gsc[g]
        row[0], row[1], row[2], row[3], row[4], row[5], row[6] = res[3], res[4], res[5], res[6], res[7], res[8], res[9]
        row[7], row[8], row[9], row[10], row[11], row[12], row[13] = (res[10], res[11], res[12], res[13], res[14],
                                                                       res[15], res[16])
        row[14], row[15], row[16], row[17] = res[20], res[21], res[22], res[23]
        row[18], row[19], row[20], row[21] = res[24], res[25], res[26], res[27]
        gvr, gnv, glev = res[17], res[18], res[19]
        m = gvr.size
        if n_prof + m > vr.size:
            cap = max(2 * vr.size, n_prof + m, 64)
            vr2, nv2, lev2 = np.empty(cap, np.int64), np.empty(cap), np.empty(cap)
            vr2[:n_prof], nv2[:n_prof], lev2[:n_prof] = vr[:n_prof], nv[:n_prof], lev[:n_prof]
            vr, nv, lev = vr2, nv2, lev2
        vr[n_prof:n_prof + m], nv[n_prof:n_prof + m], lev[n_prof:n_prof + m] = gvr, gnv, glev
        n_prof += m
        poff[g + 1] = n_prof
        n_done += 1
    return (status, n_px, n_bands, n_all, n_grouped, left, refused, n_done, stopped, gstat[:n_done], gsc[:n_done],
            goff[:n_done + 1], xs[:goff[n_done]], ys[:goff[n_done]], poff[:n_done + 1], vr[:n_prof], nv[:n_prof],
            lev[:n_prof])
