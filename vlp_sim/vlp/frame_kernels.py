"""Compiled kernels of the search over a whole frame, for 8-bit grey frames mostly (:mod:`vlp_sim.vlp.candidates`, :mod:`vlp_sim.vlp.detection`, :mod:`vlp_sim.vlp.combine`).

Issue 12 asks for detection at the cost of a few ``cv2.threshold`` passes over the
rig's 2048 x 1536 frame. The frame-wide steps cost much of it: OpenCV's 2 x 2
halvings (three calls, ~1.4 passes), the noise statistics (partial sorts of a few
thousand samples, ~0.5 pass), the candidate regions (threshold, contours, a box and a
peak each) and the joining of their boxes (Python loops).

Every kernel here gives the result of the OpenCV / NumPy / Python code it replaces bit
for bit (tests/test_detection_kernels.py holds them to it):

- :func:`halve_u8` computes the cascade of rounded 2 x 2 means, ``(a + b + c + d + 2)
  >> 2`` per level as ``cv2.resize`` does at exactly half size, on 64-bit words that
  hold 8 pixels (the lanes never overflow: 4 x 255 + 2 < 2^16), so that 2 or 3 levels
  cost about one read of the frame;
- :func:`sample_levels` and :func:`reduced_levels` take order statistics of 8-bit
  values from 256-bin histograms: the k-th smallest value is the k-th smallest, however
  it is found;
- :func:`external_blobs` lists the candidate regions of the reduced frame as
  ``cv2.findContours(RETR_EXTERNAL)``, ``cv2.boundingRect`` and ``cv2.minMaxLoc``
  list them, in one call;
- :func:`merge_bands` and :func:`merge_boxes` join candidate boxes into windows as the
  Python loops did, pass by pass;
- :func:`axis_gradients` sums a crop's neighbour differences both ways (the readout
  vote) in one pass.

The masks, runs and union-find here serve the window kernels too
(:mod:`vlp_sim.vlp.window_kernels`). Numba options as in :mod:`vlp_sim.vlp.disc_kernels`
(cached on disk, GIL released).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["halve_u8", "swar_ok", "native_threshold", "sample_levels", "reduced_levels", "axis_gradients", "external_blobs",
           "merge_bands", "merge_boxes", "kth", "find_root", "join_runs", "mask_words",
           "word_runs", "pmax", "pmin", "streak_sides"]

JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**JIT, inline="always")
def pmax(a, b):
    """Python's ``max(a, b)`` in compiled code: ``a`` unless ``b > a`` (so that NaN and
    the sign of a zero come out as in the Python it replaces)."""
    return b if b > a else a


@njit(**JIT, inline="always")
def pmin(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


def swar_ok(a: np.ndarray, n: int) -> bool:
    """Whether :func:`halve_u8` can take ``n`` levels of ``a`` reading it as 64-bit words:
    2-D uint8, at least ``2^n`` lines, each line contiguous, starting on an 8-byte
    boundary and a whole number of words wide."""
    # (The word view's ``aligned`` flag, not ``a.ctypes.data``: a few microseconds less.)
    return (a.ndim == 2 and a.dtype == np.uint8 and a.shape[1] % 8 == 0 and a.shape[1] > 0
            and a.shape[0] >= (1 << n) and a.strides[1] == 1 and a.strides[0] % 8 == 0
            and a.view(np.uint64).flags.aligned)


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
    # (Means stored as words, then narrowed to bytes in a loop of their own: ~6 % faster
    # than storing each byte from the word arithmetic.)
    tmp = np.empty(W8, np.uint64)
    two = np.uint64(2)
    for i in range(ho):
        b = 8 * i
        r0, r1, r2, r3 = a64[b], a64[b + 1], a64[b + 2], a64[b + 3]
        r4, r5, r6, r7 = a64[b + 4], a64[b + 5], a64[b + 6], a64[b + 7]
        for j in range(W8):
            s = (_level2(_level1(r0[j], r1[j]), _level1(r2[j], r3[j]))
                 + _level2(_level1(r4[j], r5[j]), _level1(r6[j], r7[j])))
            s = (s & _M32) + (s >> np.uint64(32))
            tmp[j] = (s + two) >> two
        o = out[i]
        for j in range(W8):
            o[j] = np.uint8(tmp[j])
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
def kth(hist, k):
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
        out[t] = kth(hist, int(qs[t] * (n - 1)))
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
    p10 = kth(hl, int(0.10 * (n - 1)))
    dmed = kth(hd, nd // 2) if nd > 0 else -1
    return float(p10), float(dmed)


@njit(**JIT)
def find_root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(**JIT)
def join_runs(first, x0, x1, n, reach):
    """Union-find over ``n`` runs (first and last pixel ``x0``, ``x1``, line by line:
    ``first[y]`` the first run of line y, ``first[H]`` = n) joining runs of neighbouring
    lines that overlap, or that come within ``reach`` pixels (1: 8-connected, 0:
    4-connected). Returns the parents (the root of a set is its least run)."""
    parent = np.arange(n)
    for y in range(1, first.size - 1):
        i, i_end = first[y - 1], first[y]
        k, k_end = first[y], first[y + 1]
        while i < i_end and k < k_end:
            if x1[i] + reach < x0[k]:
                i += 1
            elif x1[k] + reach < x0[i]:
                k += 1
            else:
                a, b = find_root(parent, i), find_root(parent, k)
                if a < b:
                    parent[b] = a
                elif b < a:
                    parent[a] = b
                if x1[i] < x1[k]:
                    i += 1
                else:
                    k += 1
    return parent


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
def mask_words(R, t, free, use_free, write_free):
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
def word_runs(words, counts, W, n_px):
    """The runs of set bytes of :func:`mask_words`' lines (``counts`` set per line,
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
    words, counts, n_px = mask_words(R, t, np.empty((1, 1), np.uint8), False, False)
    e = np.empty(0, np.int64)
    ef = np.empty(0)
    if n_px == 0:
        return 0, e, e, e, e, ef
    ry, rx0, rx1, ffirst = word_runs(words, counts, W, n_px)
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
    # Foreground runs join 8-connected; background runs 4-connected, and background
    # regions reaching the frame border are outside every component (OpenCV pads the
    # frame with zeros).
    parent = join_runs(ffirst, rx0, rx1, n_runs, 1)
    bpar = join_runs(bfirst, gx0, gx1, g, 0)
    outer = np.zeros(g, np.bool_)
    for q in range(g):
        if gy[q] == 0 or gy[q] == H - 1 or gx0[q] == 0 or gx1[q] == W - 1:
            outer[find_root(bpar, q)] = True
    # Components: bounding boxes; a component whose first pixel (raster order) has a hole
    # of another component on its left lies inside that hole.
    x_lo = np.empty(n_runs, np.int64)
    x_hi = np.empty(n_runs, np.int64)
    y_hi = np.empty(n_runs, np.int64)
    ext = np.zeros(n_runs, np.bool_)
    for r in range(n_runs):
        q = find_root(parent, r)
        if q == r:
            x_lo[q], x_hi[q], y_hi[q] = rx0[r], rx1[r], ry[r]
            ext[q] = left_bg[r] < 0 or outer[find_root(bpar, left_bg[r])]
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


@njit(**JIT, inline="always")
def _joins(rule, b0, b1, b2, b3, m0, m1, m2, m3, max_gap):
    """Whether box b joins merged box m: rule 0 is :func:`merge_bands`', 1 :func:`merge_boxes`'."""
    if rule == 0:
        band = b1 - b0 <= max_gap and m1 - m0 <= max_gap
        return (min(b3, m3) - max(b2, m2) >= 0.5 * min(b3 - b2, m3 - m2)
                and max(b0 - m1, m0 - b1) <= (max_gap if band else 8))
    return b2 < m3 and m2 < b3 and max(b0 - m1, m0 - b1) <= max_gap


@njit(**JIT)
def _greedy_union(boxes, max_gap, rule):
    """Pass by pass over the boxes sorted, each joined to the first merged box it
    qualifies with (:func:`_joins`), until a pass joins none."""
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
                if _joins(rule, b0, b1, b2, b3, m0, m1, m2, m3, max_gap):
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
def merge_bands(boxes, max_gap):
    """:func:`vlp_sim.vlp.combine._merge_bands`' greedy union of (n, 4) int64 boxes
    (r0, r1, c0, c1): overlapping across the lines by half the narrower one and within
    ``max_gap`` lines when both are band-like, else 8, pass by pass as the Python did it."""
    return _greedy_union(boxes, max_gap, 0)


@njit(**JIT)
def merge_boxes(boxes, max_gap):
    """:func:`vlp_sim.vlp.disc.merge_boxes`' greedy union of (n, 4) int64 boxes:
    overlapping across the lines and within ``max_gap`` lines, pass by pass as the Python
    did it."""
    return _greedy_union(boxes, max_gap, 1)


@njit(**JIT)
def streak_sides(img, roll_rows, det, streak_level):
    """Which detections :func:`vlp_sim.vlp.combine._continued` has to look at: those whose
    light beyond their outline along the rolling axis, on their own columns, reaches
    ``streak_level`` of their level on one side (the brightest pixel of the lines it
    examines there, as it finds them).

    Parameters
    ----------
    img : (H, W) array
        The grey frame.
    roll_rows : bool
        Whether the readout lines are the image rows.
    det : (n, 9) float64
        Per detection: c, r_, ext_c, ext_r (rolling-frame px), period (lines), phase
        line, beacon (1 or 0), level and bg (image units).
    streak_level : float
        :data:`vlp_sim.vlp.combine.STREAK_LEVEL`.

    Returns
    -------
    (n,) bool
    """
    H, W = img.shape
    Hr, Wr = (H, W) if roll_rows else (W, H)
    out = np.zeros(det.shape[0], np.bool_)
    for q in range(det.shape[0]):
        c, r, ec, er, P, phase, beacon, level, bg = det[q]
        if not (beacon != 0 and P > 0 and math.isfinite(phase)):
            continue
        ca, cb = max(int(math.ceil(c - ec)), 0), min(int(math.floor(c + ec)) + 1, Wr)
        if cb - ca < 2:
            continue
        L = int(math.ceil(1.25 * P)) + 2
        level = level if level > 1e-12 else 1e-12
        for side in (-1, 1):
            edge = r + side * (er + 1.0)
            if side < 0:
                lo, hi = int(math.floor(edge)) - L, int(math.floor(edge))
            else:
                lo, hi = int(math.ceil(edge)), int(math.ceil(edge)) + L
            lo, hi = max(lo, 0), min(hi, Hr)
            if hi - lo < 2:
                continue
            y0, y1, x0, x1 = (lo, hi, ca, cb) if roll_rows else (ca, cb, lo, hi)
            m = img[y0, x0]
            for y in range(y0, y1):
                row = img[y]
                for x in range(x0, x1):
                    m = max(m, row[x])
            if not float(m) - bg < streak_level * level:
                out[q] = True
                break
    return out
