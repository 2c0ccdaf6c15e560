"""Compiled kernels of the search and of each window's set-up, for 8-bit grey frames (:mod:`vlp_sim.vlp.candidates`, :mod:`vlp_sim.vlp.combine`).

Issue 12 asks for detection at the cost of a few ``cv2.threshold`` passes over the
rig's 2048 x 1536 frame. The frame-wide steps cost most of it: OpenCV's 2 x 2
halvings (three calls, ~1.4 passes), and the noise statistics (partial sorts of a
few thousand samples, ~0.5 pass). Per window, the set-up (peak, float copy, border
percentiles) and the first peel of the sharp-disc path (threshold, labels, runs, chord
ends) were a dozen calls of a few microseconds each.

Every kernel here gives the result of the OpenCV / NumPy code it replaces bit for bit
(tests/test_detection_kernels.py holds them to it):

- :func:`halve_u8` computes the cascade of rounded 2 x 2 means, ``(a + b + c + d + 2)
  >> 2`` per level as ``cv2.resize`` does at exactly half size, on 64-bit words that
  hold 8 pixels (the lanes never overflow: 4 x 255 + 2 < 2^16), so that 2 or 3 levels
  cost about one read of the frame;
- :func:`sample_levels` and :func:`reduced_levels` take order statistics of 8-bit
  values from 256-bin histograms: the k-th smallest value is the k-th smallest, however
  it is found;
- :func:`window_levels` finds the window's peak and border percentiles in one pass;
- :func:`peel` thresholds a window, labels the bright pixels' components as
  ``cv2.connectedComponents`` numbers them, and measures their bands
  (:func:`vlp_sim.vlp.disc_kernels.bands`), in one call;
- :func:`fit_group` fits the circle of one group of bands and measures its stripes,
  in one call;
- :func:`axis_gradients` sums a crop's neighbour differences both ways (the readout
  vote) in one pass;
- :func:`external_blobs` lists the candidate regions of the reduced frame as
  ``cv2.findContours(RETR_EXTERNAL)``, ``cv2.boundingRect`` and ``cv2.minMaxLoc``
  list them, in one call;
- :func:`merge_bands` and :func:`merge_boxes` join candidate boxes into windows as the
  Python loops did, pass by pass.

Numba options as in :mod:`vlp_sim.vlp.disc_kernels` (cached on disk, GIL released).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import disc_kernels, profile_kernels

__all__ = ["halve_u8", "swar_ok", "native_threshold", "sample_levels", "reduced_levels", "window_levels", "peel", "fit_group", "axis_gradients", "external_blobs", "merge_bands",
           "merge_boxes", "peel_fit"]

JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


def swar_ok(a: np.ndarray, n: int) -> bool:
    """Whether :func:`halve_u8` can take ``n`` levels of ``a`` reading it as 64-bit words:
    2-D uint8, at least ``2^n`` lines, each line contiguous, starting on an 8-byte
    boundary and a whole number of words wide."""
    return (a.ndim == 2 and a.dtype == np.uint8 and a.shape[1] % 8 == 0 and a.shape[1] > 0
            and a.shape[0] >= (1 << n) and a.strides[1] == 1 and a.strides[0] % 8 == 0
            and a.ctypes.data % 8 == 0)


def halve_u8(a: np.ndarray, n: int) -> np.ndarray:
    """``n`` (2 or 3) successive rounded 2 x 2 means of an 8-bit frame (:func:`swar_ok`).

    Returns
    -------
    (H >> n, W >> n) uint8
        Equal to ``n`` calls of ``cv2.resize(a[:2 h, :2 w], (w, h))`` (INTER_LINEAR or
        INTER_AREA at exactly half size), each on the previous result.
    """
    words = a.view(np.uint64)
    return _halve3(words) if n == 3 else _halve2(words)


# Bit masks and rounding constants of the word arithmetic: 16-bit lanes of a word hold
# level-1 means, 32-bit lanes level-2 means; each shift moves in bits of the next lane,
# which the masks clear.
_M8 = np.uint64(0x00FF00FF00FF00FF)
_C1 = np.uint64(0x0002000200020002)
_K1 = np.uint64(0x3FFF3FFF3FFF3FFF)
_M16 = np.uint64(0x0000FFFF0000FFFF)
_C2 = np.uint64(0x0000000200000002)
_K2 = np.uint64(0x3FFFFFFF3FFFFFFF)
_M32 = np.uint64(0xFFFFFFFF)


@njit(**JIT, inline="always")
def _level1(x, y):
    """Rounded 2 x 2 means of the 8 pixels of word ``x`` and the 8 below them in ``y``:
    4 of them, in 16-bit lanes."""
    e = np.uint64(8)
    s = (x & _M8) + ((x >> e) & _M8) + (y & _M8) + ((y >> e) & _M8)
    return ((s + _C1) >> np.uint64(2)) & _K1


@njit(**JIT, inline="always")
def _level2(u, v):
    """Rounded 2 x 2 means of two words of level-1 means (one above the other): 2 of
    them, in 32-bit lanes."""
    s = u + v
    s = (s & _M16) + ((s >> np.uint64(16)) & _M16)
    return ((s + _C2) >> np.uint64(2)) & _K2


@njit(**JIT)
def _halve3(a64):
    # Every word column of 8 lines at once, kept in registers (no intermediate levels
    # stored): ~0.8 of the time of three passes over stored levels.
    H, W8 = a64.shape
    ho = H >> 3
    out = np.empty((ho, W8), np.uint8)
    two = np.uint64(2)
    for i in range(ho):
        b = 8 * i
        r0, r1, r2, r3 = a64[b], a64[b + 1], a64[b + 2], a64[b + 3]
        r4, r5, r6, r7 = a64[b + 4], a64[b + 5], a64[b + 6], a64[b + 7]
        o = out[i]
        for j in range(W8):
            s = (_level2(_level1(r0[j], r1[j]), _level1(r2[j], r3[j]))
                 + _level2(_level1(r4[j], r5[j]), _level1(r6[j], r7[j])))
            s = (s & _M32) + (s >> np.uint64(32))
            o[j] = np.uint8((s + two) >> two)
    return out


@njit(**JIT)
def _halve2(a64):
    H, W8 = a64.shape
    ho = H >> 2
    out = np.empty((ho, 2 * W8), np.uint8)
    m = np.uint64(0xFF)
    for i in range(ho):
        b = 4 * i
        r0, r1, r2, r3 = a64[b], a64[b + 1], a64[b + 2], a64[b + 3]
        o = out[i]
        for j in range(W8):
            s = _level2(_level1(r0[j], r1[j]), _level1(r2[j], r3[j]))
            o[2 * j] = np.uint8(s & m)
            o[2 * j + 1] = np.uint8((s >> np.uint64(32)) & m)
    return out


@njit(**JIT)
def _kth(hist, k):
    """The k-th smallest (0-based) of the values counted in ``hist``."""
    acc = 0
    for v in range(hist.size):
        acc += hist[v]
        if acc > k:
            return v
    return hist.size - 1


@njit(**JIT)
def sample_levels(img, step):
    """Order statistics of ``img[::step, ::step]`` (2-D uint8): its 5th, 30th, 50th, 75th
    and 90th percentiles as ``np.partition`` at ``int(q (n - 1))`` gives them."""
    hist = np.zeros(256, np.int64)
    n = 0
    for i in range(0, img.shape[0], step):
        row = img[i]
        for j in range(0, img.shape[1], step):
            hist[row[j]] += 1
            n += 1
    out = np.empty(5, np.float64)
    qs = (0.05, 0.30, 0.50, 0.75, 0.90)
    for t in range(5):
        out[t] = _kth(hist, int(qs[t] * (n - 1)))
    return out


@njit(**JIT)
def reduced_levels(R, step):
    """The darkest tenth (``lev[int(0.1 (n - 1))]`` of the sorted values) of the lines
    ``R[step // 2::step]`` (2-D uint8) and the median (element ``n // 2`` when sorted) of
    their absolute neighbour differences along the lines; -1 for the latter when a line
    has one pixel."""
    hl = np.zeros(256, np.int64)
    hd = np.zeros(256, np.int64)
    n = 0
    nd = 0
    for i in range(step // 2, R.shape[0], step):
        row = R[i]
        prev = np.int64(row[0])
        hl[prev] += 1
        n += 1
        for j in range(1, R.shape[1]):
            v = np.int64(row[j])
            hl[v] += 1
            hd[abs(v - prev)] += 1
            prev = v
        n += R.shape[1] - 1
        nd += R.shape[1] - 1
    p10 = _kth(hl, int(0.10 * (n - 1)))
    dmed = _kth(hd, nd // 2) if nd > 0 else -1
    return float(p10), float(dmed)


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
    med = float(_kth(ring, (2 * (w + h)) // 2))
    if n_side == 0:
        v0 = float(native[0, 0])
        return float(peak), med, v0, v0
    return float(peak), med, float(_kth(side, n_side // 2)), float(_kth(side, (3 * n_side) // 4))


@njit(**JIT)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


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
        Band threshold (a pixel is set when above it): :func:`native_threshold`.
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
    words, counts, n_px = _mask_words(roi, level, free, use_free, True)
    e_extent = np.empty((4, 0), np.int64)
    e_ends = np.empty((4, 0))
    e_ok = np.zeros(0, np.bool_)
    e_band = np.empty(0, np.int64)
    e_mom = np.zeros((0, 10))
    if n_px == 0:
        return 0, 0, 0, e_extent, e_ends, e_ok, e_band, e_mom
    if n_px < min_px:
        return 1, n_px, 0, e_extent, e_ends, e_ok, e_band, e_mom
    ry, rx0, rx1, first = _word_runs(words, counts, W, n_px)
    n_runs = ry.size
    bx = rx0.min()
    by = ry[0]
    # 8-connected runs of neighbouring lines join; the root of a set is its least run.
    parent = np.arange(n_runs)
    for y in range(1, H):
        i, i_end = first[y - 1], first[y]
        k, k_end = first[y], first[y + 1]
        while i < i_end and k < k_end:
            if rx1[i] + 1 < rx0[k]:
                i += 1
            elif rx1[k] + 1 < rx0[i]:
                k += 1
            else:
                a, b = _find(parent, i), _find(parent, k)
                if a < b:
                    parent[b] = a
                elif b < a:
                    parent[a] = b
                if rx1[i] < rx1[k]:
                    i += 1
                else:
                    k += 1
    # Each component's first 2 x 2 block of the bounding box, in raster order of blocks.
    big = np.int64(1) << 62
    comp_key = np.full(n_runs, big, np.int64)
    n_comp = 0
    root = np.empty(n_runs, np.int64)
    for r in range(n_runs):
        q = _find(parent, r)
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

    What :func:`vlp_sim.vlp.disc.measure` did with :func:`vlp_sim.vlp.disc_kernels.group_points`,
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
def axis_gradients(g):
    """Summed absolute differences of neighbouring pixels along v and along u of an
    8-bit (h, w) array, as ``cv2.norm(g[1:], g[:-1], cv2.NORM_L1)`` and
    ``cv2.norm(g[:, 1:], g[:, :-1], cv2.NORM_L1)`` give them (exact integer sums)."""
    h, w = g.shape
    gv = 0
    gu = 0
    for i in range(h):
        row = g[i]
        for j in range(1, w):
            gu += abs(np.int64(row[j]) - np.int64(row[j - 1]))
        if i > 0:
            up = g[i - 1]
            for j in range(w):
                gv += abs(np.int64(row[j]) - np.int64(up[j]))
    return float(gv), float(gu)


@njit(**JIT)
def _mask_words(R, t, free, use_free, write_free):
    """``R > t`` (``& free`` when ``use_free``) as bytes on lines padded to whole 64-bit
    words (zeros past the width), the number of set pixels per line and in all; with ``write_free``
    (and not ``use_free``), ``free`` receives 1 where no pixel is set. ``t`` has a type
    the pixels compare with in their own lanes (:func:`native_threshold`)."""
    H, W = R.shape
    W8 = (W + 8) // 8
    mask = np.zeros((H, 8 * W8), np.uint8)
    counts = np.empty(H, np.int64)
    n_px = 0
    # (Separate loops for the mask, the free mask and the count: each vectorises.)
    for y in range(H):
        r = R[y]
        mrow = mask[y]
        if use_free:
            f = free[y]
            for x in range(W):
                mrow[x] = np.uint8(r[x] > t) & f[x]
        else:
            for x in range(W):
                mrow[x] = np.uint8(r[x] > t)
            if write_free:
                f = free[y]
                for x in range(W):
                    f[x] = np.uint8(1) - mrow[x]
        c = np.uint32(0)
        for x in range(W):
            c += np.uint32(mrow[x])
        counts[y] = c
        n_px += c
    return mask.view(np.uint64), counts, n_px


def native_threshold(a: np.ndarray, t: float):
    """``t`` as the pixels of ``a`` compare with it fastest and exactly as with ``t``:
    floor(t), clipped, as int16 / int32 for 8- / 16-bit pixels; float32 for float32."""
    if a.dtype == np.uint8:
        return np.int16(min(max(np.floor(t), -1), 255))
    if a.dtype == np.uint16:
        return np.int32(min(max(np.floor(t), -1), 65535))
    return np.float32(t) if a.dtype == np.float32 else float(t)


@njit(**JIT)
def _word_runs(words, counts, W, n_px):
    """The runs of set bytes of :func:`_mask_words`' lines (``counts`` set per line,
    ``n_px`` in all): line, first and last pixel, and the index of each line's first run
    (``H + 1`` entries)."""
    H, W8 = words.shape
    mask = words.view(np.uint8)
    n_max = min(n_px, H * ((W + 1) // 2))
    ry = np.empty(n_max, np.int64)
    rx0 = np.empty(n_max, np.int64)
    rx1 = np.empty(n_max, np.int64)
    first = np.empty(H + 1, np.int64)
    ones = np.uint64(0x0101010101010101)
    zero = np.uint64(0)
    j = 0
    for y in range(H):
        first[y] = j
        if counts[y] == 0:
            continue
        wrow = words[y]
        mrow = mask[y]
        inrun = False
        x0 = 0
        for q in range(W8):
            wd = wrow[q]
            if (wd == zero and not inrun) or (wd == ones and inrun):
                continue
            for x in range(8 * q, 8 * q + 8):
                on = mrow[x] != 0
                if on and not inrun:
                    x0 = x
                    inrun = True
                elif inrun and not on:
                    ry[j], rx0[j], rx1[j] = y, x0, x - 1
                    j += 1
                    inrun = False
    first[H] = j
    return ry[:j], rx0[:j], rx1[:j], first


@njit(**JIT)
def external_blobs(R, t):
    """The outer regions of ``R > t`` as ``cv2.findContours(RETR_EXTERNAL)`` lists them, with boxes and peaks.

    8-connected components of the pixels above ``t``; a component lying inside a hole
    of another (its first pixel, in raster order, has on its left a 4-connected
    background region that does not reach the frame border) is not listed, as
    OpenCV's external contours leave it out; the order is OpenCV's (the component
    found last in raster order first).

    Parameters
    ----------
    R : (h, w) array
        The reduced frame (any real dtype).
    t : number
        Threshold (a pixel is set when above it): :func:`native_threshold`.

    Returns
    -------
    n : int
        Regions listed.
    x, y, w, h : (n,) int64
        Their bounding boxes (``cv2.boundingRect`` of the contour).
    peak : (n,) float64
        The maximum of ``R`` over each box.
    """
    H, W = R.shape
    words, counts, n_px = _mask_words(R, t, np.empty((1, 1), np.uint8), False, False)
    e = np.empty(0, np.int64)
    ef = np.empty(0)
    if n_px == 0:
        return 0, e, e, e, e, ef
    ry, rx0, rx1, ffirst = _word_runs(words, counts, W, n_px)
    n_runs = ry.size
    # Background runs: the gaps between a line's runs (one more per line, at most).
    left_bg = np.empty(n_runs, np.int64)   # background run just left of each run (-1: the border)
    nb_max = n_runs + H
    gy = np.empty(nb_max, np.int64)
    gx0 = np.empty(nb_max, np.int64)
    gx1 = np.empty(nb_max, np.int64)
    bfirst = np.empty(H + 1, np.int64)
    g = 0
    for y in range(H):
        bfirst[y] = g
        x = 0
        for j in range(ffirst[y], ffirst[y + 1]):
            if rx0[j] > x:
                gy[g], gx0[g], gx1[g] = y, x, rx0[j] - 1
                g += 1
            left_bg[j] = g - 1 if rx0[j] > 0 else -1
            x = rx1[j] + 1
        if x < W:
            gy[g], gx0[g], gx1[g] = y, x, W - 1
            g += 1
    bfirst[H] = g
    # Foreground: 8-connected runs join (root: least run).
    parent = np.arange(n_runs)
    for y in range(1, H):
        i, i_end = ffirst[y - 1], ffirst[y]
        k, k_end = ffirst[y], ffirst[y + 1]
        while i < i_end and k < k_end:
            if rx1[i] + 1 < rx0[k]:
                i += 1
            elif rx1[k] + 1 < rx0[i]:
                k += 1
            else:
                a, b = _find(parent, i), _find(parent, k)
                if a < b:
                    parent[b] = a
                elif b < a:
                    parent[a] = b
                if rx1[i] < rx1[k]:
                    i += 1
                else:
                    k += 1
    # Background: 4-connected runs join; regions reaching the frame border are outside
    # every component (OpenCV pads the frame with zeros).
    bpar = np.arange(g)
    for y in range(1, H):
        i, i_end = bfirst[y - 1], bfirst[y]
        k, k_end = bfirst[y], bfirst[y + 1]
        while i < i_end and k < k_end:
            if gx1[i] < gx0[k]:
                i += 1
            elif gx1[k] < gx0[i]:
                k += 1
            else:
                a, b = _find(bpar, i), _find(bpar, k)
                if a < b:
                    bpar[b] = a
                elif b < a:
                    bpar[a] = b
                if gx1[i] < gx1[k]:
                    i += 1
                else:
                    k += 1
    outer = np.zeros(g, np.bool_)
    for q in range(g):
        if gy[q] == 0 or gy[q] == H - 1 or gx0[q] == 0 or gx1[q] == W - 1:
            outer[_find(bpar, q)] = True
    # Components: bounding boxes; a component whose first pixel (raster order) has a hole
    # of another component on its left lies inside that hole.
    x_lo = np.empty(n_runs, np.int64)
    x_hi = np.empty(n_runs, np.int64)
    y_hi = np.empty(n_runs, np.int64)
    ext = np.zeros(n_runs, np.bool_)
    for r in range(n_runs):
        q = _find(parent, r)
        if q == r:
            x_lo[q], x_hi[q], y_hi[q] = rx0[r], rx1[r], ry[r]
            ext[q] = left_bg[r] < 0 or outer[_find(bpar, left_bg[r])]
        else:
            x_lo[q] = min(x_lo[q], rx0[r])
            x_hi[q] = max(x_hi[q], rx1[r])
            y_hi[q] = max(y_hi[q], ry[r])
    n = 0
    for r in range(n_runs):
        if parent[r] == r and ext[r]:
            n += 1
    bxs = np.empty(n, np.int64)
    bys = np.empty(n, np.int64)
    bws = np.empty(n, np.int64)
    bhs = np.empty(n, np.int64)
    pk = np.empty(n)
    c = 0
    for r in range(n_runs - 1, -1, -1):   # OpenCV lists the last found first
        if parent[r] == r and ext[r]:
            bxs[c], bys[c] = x_lo[r], ry[r]
            bws[c], bhs[c] = x_hi[r] - x_lo[r] + 1, y_hi[r] - ry[r] + 1
            m = R[ry[r], x_lo[r]]
            for yy in range(ry[r], y_hi[r] + 1):
                row = R[yy]
                for xx in range(x_lo[r], x_hi[r] + 1):
                    if row[xx] > m:
                        m = row[xx]
            pk[c] = m
            c += 1
    return n, bxs, bys, bws, bhs, pk


@njit(**JIT)
def _sort_rows(B, n):
    """Sorts the first n rows of B (k, 4) lexicographically, in place (insertion sort)."""
    for i in range(1, n):
        a0, a1, a2, a3 = B[i, 0], B[i, 1], B[i, 2], B[i, 3]
        j = i - 1
        while j >= 0:
            c0, c1, c2, c3 = B[j, 0], B[j, 1], B[j, 2], B[j, 3]
            if (c0, c1, c2, c3) > (a0, a1, a2, a3):
                B[j + 1, 0], B[j + 1, 1], B[j + 1, 2], B[j + 1, 3] = c0, c1, c2, c3
                j -= 1
            else:
                break
        B[j + 1, 0], B[j + 1, 1], B[j + 1, 2], B[j + 1, 3] = a0, a1, a2, a3

@njit(**JIT)
def merge_bands(boxes, max_gap):
    """:func:`vlp_sim.vlp.combine._merge_bands`' greedy union of (n, 4) int64 boxes
    (r0, r1, c0, c1), pass by pass over the boxes sorted, as the Python did it."""
    B = boxes.copy()
    n = B.shape[0]
    out = np.empty_like(B)
    merged = True
    while merged and n > 1:
        merged = False
        _sort_rows(B, n)
        k = 0
        for i in range(n):
            b0, b1, b2, b3 = B[i, 0], B[i, 1], B[i, 2], B[i, 3]
            b_band = b1 - b0 <= max_gap
            joined = False
            for q in range(k):
                m0, m1, m2, m3 = out[q, 0], out[q, 1], out[q, 2], out[q, 3]
                ov = min(b3, m3) - max(b2, m2)
                gap = max(b0 - m1, m0 - b1)
                wmin = min(b3 - b2, m3 - m2)
                if ov >= 0.5 * wmin and gap <= (max_gap if b_band and m1 - m0 <= max_gap else 8):
                    out[q, 0], out[q, 1], out[q, 2], out[q, 3] = min(m0, b0), max(m1, b1), min(m2, b2), max(m3, b3)
                    merged = True
                    joined = True
                    break
            if not joined:
                out[k, 0], out[k, 1], out[k, 2], out[k, 3] = b0, b1, b2, b3
                k += 1
        B[:k] = out[:k]
        n = k
    return B[:n].copy()

@njit(**JIT)
def merge_boxes(boxes, max_gap):
    """:func:`vlp_sim.vlp.disc.merge_boxes`' greedy union of (n, 4) int64 boxes, pass by
    pass over the boxes sorted, as the Python did it."""
    B = boxes.copy()
    n = B.shape[0]
    out = np.empty_like(B)
    merged = True
    while merged and n > 1:
        merged = False
        _sort_rows(B, n)
        k = 0
        for i in range(n):
            b0, b1, b2, b3 = B[i, 0], B[i, 1], B[i, 2], B[i, 3]
            joined = False
            for q in range(k):
                m0, m1, m2, m3 = out[q, 0], out[q, 1], out[q, 2], out[q, 3]
                if b2 < m3 and m2 < b3 and max(b0 - m1, m0 - b1) <= max_gap:
                    out[q, 0], out[q, 1], out[q, 2], out[q, 3] = min(m0, b0), max(m1, b1), min(m2, b2), max(m3, b3)
                    merged = True
                    joined = True
                    break
            if not joined:
                out[k, 0], out[k, 1], out[k, 2], out[k, 3] = b0, b1, b2, b3
                k += 1
        B[:k] = out[:k]
        n = k
    return B[:n].copy()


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
    gsize = np.zeros(n_groups + 1, np.int64)
    for i in order:
        if n_groups > 0:
            gsize[group[i] + 1] += 1
    for g in range(n_groups):
        gsize[g + 1] += gsize[g]
    members = np.empty(max(gsize[n_groups], 0), np.int64)
    fill = gsize[:n_groups].copy()
    for i in order:
        if n_groups > 0:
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
