"""The search of an 8-bit grey frame in one compiled call (:mod:`vlp_sim.vlp.detection`, step 1).

On the rig's frame the search (noise statistics, thresholds, candidate regions, the
readout vote, the windows and their order) was a dozen kernel calls joined by Python:
~0.1 ms, most of it the Python between them. :func:`search_u8` makes the same steps,
in the same order and with the same float arithmetic, in one call; it gives the values
of :func:`vlp_sim.vlp.candidates.noise_threshold`, ``reduced_threshold``,
:func:`vlp_sim.vlp.candidates.find_blobs`, :func:`vlp_sim.vlp.candidates.vote_axis`,
:func:`vlp_sim.vlp.combine.windows` and the brightest-first order of
:func:`vlp_sim.vlp.detection.detect_leds` bit for bit (tests/test_detection_kernels.py).
Where those take a path kept in Python (more than ``max_blobs`` regions, where the cap
chooses; more than :data:`vlp_sim.vlp.combine.GREEDY_BOXES` boxes to join; a window
large enough to be split into its cores) it says so, and the caller runs the Python
steps instead: texture and hostile frames, whose cost is elsewhere.

Python's ``max(a, b)`` returns ``a`` unless ``b > a`` (and ``min`` unless ``b < a``);
:func:`vlp_sim.vlp.frame_kernels.pmax` and ``pmin`` keep that, so that even the sign of
a zero is the same.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .frame_kernels import JIT, axis_gradients, external_blobs, merge_bands, merge_boxes, reduced_levels, sample_levels
from .frame_kernels import pmax as _pmax
from .frame_kernels import pmin as _pmin

__all__ = ["search_u8", "SEARCH_OK", "SEARCH_NO_BLOBS", "SEARCH_IN_PYTHON"]

#: :func:`search_u8` status: windows found (possibly none).
SEARCH_OK = 0
#: No candidate region.
SEARCH_NO_BLOBS = 1
#: A step the kernel does not take (see the module docstring): run the Python search.
SEARCH_IN_PYTHON = 2


@njit(**JIT)
def _line_variation(crop):
    """``axis_variation`` of an 8-bit crop: total variation of its line sums and of its
    column sums (exact integer sums, as ``cv2.reduce`` to 32-bit and ``cv2.norm`` give them)."""
    h, w = crop.shape
    cols = np.zeros(w, np.int64)
    tv_v = 0
    prev = 0
    for i in range(h):
        row = crop[i]
        t = 0
        for j in range(w):
            t += np.int64(row[j])
            cols[j] += np.int64(row[j])
        if i > 0:
            tv_v += abs(t - prev)
        prev = t
    tv_u = 0
    for j in range(1, w):
        tv_u += abs(cols[j] - cols[j - 1])
    return float(tv_v), float(tv_u)


@njit(**JIT)
def search_u8(img, R, s, axis_mode, max_blobs, max_gap, vote_k, axis_margin, axis_decisive, big_window, big_area,
              many_boxes):
    """Noise levels, thresholds, candidate regions, readout direction and ordered windows of an 8-bit grey frame.

    Parameters
    ----------
    img : (H, W) uint8
        The frame.
    R : (H // s, W // s) uint8
        Its copy reduced by ``s`` (:meth:`vlp_sim.vlp.candidates.Frame.reduced`).
    s : int
        Reduction factor (a power of two; 1: ``R`` is the frame).
    axis_mode : int
        0: vote on the readout direction (``"auto"``); 1: rows; 2: columns.
    max_blobs, max_gap, vote_k, axis_margin, axis_decisive, big_window, big_area, many_boxes
        :data:`vlp_sim.vlp.candidates.MAX_BLOBS`; the longest dark gap bridged (lines);
        the blobs that vote (``k`` of ``vote_axis``); ``AXIS_MARGIN``, ``AXIS_DECISIVE``;
        :data:`vlp_sim.vlp.combine.BIG_WINDOW`, ``BIG_AREA``; and the most boxes that
        ``combine._merge_bands`` joins by its greedy passes.

    Returns
    -------
    status : int
        :data:`SEARCH_OK`, :data:`SEARCH_NO_BLOBS` or :data:`SEARCH_IN_PYTHON` (then only
        the levels, ``n_blobs`` and ``n_kept`` hold; ``n_kept`` is then 0).
    bg, sigma, thr, floor, thr_r : float
        Background, noise sigma, candidate threshold, least LED level (``max(4 % of full
        scale, 4 sigma)``) and the threshold of the reduced copy (image units).
    n_blobs, n_kept : int
        Regions found; kept (at most ``max_blobs``).
    rows : bool
        Readout direction: rows (else columns).
    boxes : (n, 4) int64
        Windows (r0, r1, c0, c1) in the rolling frame, brightest first.
    """
    H, W = img.shape
    full = 255.0
    none = np.empty((0, 4), np.int64)
    # (A running maximum in the pixels' own type: the loop vectorises.)
    pk8 = np.uint8(0)
    for i in range(R.shape[0]):
        row = R[i]
        for j in range(R.shape[1]):
            pk8 = max(pk8, row[j])
    peak_r = float(pk8)
    # candidates.noise_threshold
    step = max(1, int(math.sqrt(H * W / 2000.0)))
    lv = sample_levels(img, step)
    p5, p30, p50, p75, p90 = lv[0], lv[1], lv[2], lv[3], lv[4]
    bg = p30
    sigma = (p30 - p5) / 1.12
    upper = _pmax((p75 - p50) / 0.674, (p90 - p50) / 1.2816)
    sigma = _pmax(sigma, _pmin(upper, (peak_r - bg) / 24.0))
    floor = 0.04 * full
    thr = bg + _pmax(8.0 * sigma, floor)
    floor = _pmax(floor, 4.0 * sigma)
    thr_r = thr if s == 1 else bg + 0.4 * (thr - bg)
    if s > 1:
        # candidates.reduced_threshold
        rstep = max(1, -(-R.shape[0] * R.shape[1] // 2048))
        p10, dmed = reduced_levels(R, rstep)
        sig_r = 1.4826 * dmed / math.sqrt(2.0) if dmed >= 0 else 0.0
        thr_r = _pmax(thr_r, _pmin(p10 + 7.0 * sig_r, p10 + (peak_r - p10) / 3.0))
    # candidates.find_blobs (native_threshold: floor, clipped to [-1, 255])
    t = np.int16(_pmin(_pmax(np.floor(thr_r), -1.0), 255.0))
    n, bx, by, bw, bh, pk = external_blobs(R, t)
    if n > max_blobs or n > many_boxes:
        # The cap's choice of blobs, or boxes joined with NumPy: in Python.
        return SEARCH_IN_PYTHON, bg, sigma, thr, floor, thr_r, n, 0, True, none
    # candidates._padded
    blob = np.empty((n, 4), np.int64)
    for q in range(n):
        v0, v1 = (by[q] - 1) * s, (by[q] + bh[q] + 1) * s
        u0, u1 = (bx[q] - 1) * s, (bx[q] + bw[q] + 1) * s
        blob[q, 0], blob[q, 1] = (v0 if v0 > 0 else 0), (v1 if v1 < H else H)
        blob[q, 2], blob[q, 3] = (u0 if u0 > 0 else 0), (u1 if u1 < W else W)
    peaks = pk
    nk = n
    if nk == 0:
        return SEARCH_NO_BLOBS, bg, sigma, thr, floor, thr_r, n, 0, True, none
    # candidates.vote_axis
    rows = axis_mode != 2
    if axis_mode == 0:
        top = np.argsort(-peaks, kind="mergesort")[:vote_k]
        gv_t = 0.0
        gu_t = 0.0
        top_pk = peaks[top[0]]
        for q in top:
            v0, v1, u0, u1 = blob[q, 0], blob[q, 1], blob[q, 2], blob[q, 3]
            if v1 - v0 < 3 or u1 - u0 < 3 or peaks[q] - bg < 0.25 * (top_pk - bg):
                continue
            crop = img[v0:v1, u0:u1]
            gv, gu = axis_gradients(crop)
            if _pmax(gv, gu) < axis_decisive * _pmin(gv, gu):
                gv, gu = _line_variation(crop)
            tot = gv + gu
            if tot <= 0:
                continue
            w = _pmax(peaks[q] - bg, 0.0)
            gv_t += w * gv / tot
            gu_t += w * gu / tot
        rows = not gu_t > axis_margin * gv_t
    # combine.windows
    Hr, Wr = (H, W) if rows else (W, H)
    rb = np.empty((nk, 4), np.int64)
    for q in range(nk):
        if rows:
            rb[q, 0], rb[q, 1], rb[q, 2], rb[q, 3] = blob[q, 0], blob[q, 1], blob[q, 2], blob[q, 3]
        else:
            rb[q, 0], rb[q, 1], rb[q, 2], rb[q, 3] = blob[q, 2], blob[q, 3], blob[q, 0], blob[q, 1]
    mb = merge_bands(rb, max_gap)
    padded = np.empty_like(mb)
    m = 0
    for q in range(mb.shape[0]):
        r0, r1, c0, c1 = mb[q, 0], mb[q, 1], mb[q, 2], mb[q, 3]
        if max(r1 - r0, c1 - c0) > big_window and (r1 - r0) * (c1 - c0) > big_area:
            return SEARCH_IN_PYTHON, bg, sigma, thr, floor, thr_r, n, 0, rows, none
        size = max(r1 - r0, c1 - c0)
        pad_r = 6 + int(_pmin(0.25 * size, float(max_gap)))
        r0, r1, c0, c1 = max(r0 - pad_r, 0), min(r1 + pad_r, Hr), max(c0 - 6, 0), min(c1 + 6, Wr)
        if r1 > r0 and c1 > c0:
            padded[m, 0], padded[m, 1], padded[m, 2], padded[m, 3] = r0, r1, c0, c1
            m += 1
    boxes = merge_boxes(padded[:m], 0)
    # detection._window_peak: the brightest reduced pixel of each window, brightest first.
    nb = boxes.shape[0]
    wpk = np.empty(nb)
    for q in range(nb):
        r0, r1, c0, c1 = boxes[q, 0], boxes[q, 1], boxes[q, 2], boxes[q, 3]
        v0, v1, u0, u1 = (r0, r1, c0, c1) if rows else (c0, c1, r0, r1)
        y0, x0 = v0 // s, u0 // s
        y1, x1 = min(max(-(-v1 // s), y0 + 1), R.shape[0]), min(max(-(-u1 // s), x0 + 1), R.shape[1])
        best = np.uint8(0)
        for y in range(y0, y1):
            row = R[y]
            for x in range(x0, x1):
                best = max(best, row[x])
        wpk[q] = float(best)
    order = np.argsort(-wpk, kind="mergesort")
    return SEARCH_OK, bg, sigma, thr, floor, thr_r, n, nk, rows, boxes[order]
