"""Compiled per-line kernels of the sharp-disc path (:mod:`vlp_sim.vlp.disc`) and of the
stripe envelope (:mod:`vlp_sim.vlp.stripes`).

A sharp LED disc of a 2048 x 1536 frame has ~50-100 lines; the NumPy version of
these steps spent ~150 array calls of a few microseconds each on them, which is
most of a window's cost and several ``cv2.threshold`` passes of the whole frame
(issue 12's detection target). Numba compiles them once per machine (``cache=True``:
in the package's ``__pycache__``, or Numba's user-wide cache where that is not
writable); the first call of a new install pays ~2-4 s of compilation.

Every kernel does the arithmetic of the NumPy code it replaced, in the same order
where the result depends on it (float32 pixel differences, integral-image sums in
the integral's own type, chord ends as ceil/floor of the same expressions), so the
detections agree with it to rounding (sums run sequentially here, NumPy's pairwise).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["line_runs", "bands", "circle_profile", "chord_profile", "refine_circle", "stripe_profile",
           "circle_stripes", "chord_stripes", "group_points", "envelope_tops", "normalised_profile"]

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_JIT)
def line_runs(xs, ys, lab, bx, by, bw, H):
    """Per (component, line): first and last pixel and pixel count of its runs.

    Parameters
    ----------
    xs, ys : (N,) int arrays
        Set pixels in raster order (``cv2.findNonZero``).
    lab : (h * w,) int32
        Flattened ``cv2.connectedComponents`` labels of the pixels' bounding box,
        whose top-left corner is (``bx``, ``by``) and width ``bw``.
    H : int
        Lines of the window.

    Returns
    -------
    (5, M) int64
        Rows: line, label, first pixel, last pixel, pixel count; sorted by (label,
        line). (One array: every array a kernel returns costs a few microseconds.)
    """
    n = xs.size
    # Pixel runs: consecutive pixels of a line.
    n_runs = 1
    for i in range(1, n):
        if xs[i] - xs[i - 1] != 1 or ys[i] != ys[i - 1]:
            n_runs += 1
    key = np.empty(n_runs, np.int64)
    rx0 = np.empty(n_runs, np.int64)
    rx1 = np.empty(n_runs, np.int64)
    rn = np.empty(n_runs, np.int64)
    j = 0
    start = 0
    for i in range(1, n + 1):
        if i == n or xs[i] - xs[i - 1] != 1 or ys[i] != ys[i - 1]:
            y = np.int64(ys[start])
            x0 = np.int64(xs[start])
            key[j] = np.int64(lab[(y - by) * bw + (x0 - bx)]) * H + y
            rx0[j] = x0
            rx1[j] = xs[i - 1]
            rn[j] = i - start
            j += 1
            start = i
    increasing = True
    decreasing = False
    for i in range(1, n_runs):
        if key[i] <= key[i - 1]:
            increasing = False
            if key[i] < key[i - 1]:
                decreasing = True
    if decreasing:
        # Components sharing lines: sort by (label, line), raster order kept within each.
        order = np.argsort(key, kind="mergesort")
        key, rx0, rx1, rn = key[order], rx0[order], rx1[order], rn[order]
    if not increasing:
        # Several runs of one component on a line: first to last pixel, all pixels.
        m = 0
        for i in range(n_runs):
            if m > 0 and key[i] == key[m - 1]:
                rx0[m - 1] = min(rx0[m - 1], rx0[i])
                rx1[m - 1] = max(rx1[m - 1], rx1[i])
                rn[m - 1] += rn[i]
            else:
                key[m], rx0[m], rx1[m], rn[m] = key[i], rx0[i], rx1[i], rn[i]
                m += 1
        key, rx0, rx1, rn = key[:m], rx0[:m], rx1[:m], rn[:m]
    out = np.empty((5, key.size), np.int64)
    out[0], out[1], out[2], out[3], out[4] = key % H, key // H, rx0, rx1, rn
    return out


@njit(**_JIT)
def bands(roi, S, bg, rows, labs, jl, jr, cnt, edge_left, edge_right, ox, oy, d_max, walk):
    """Bands of the runs of :func:`line_runs` and the sub-pixel chord ends of their lines.

    Parameters
    ----------
    roi : (h, w) float32
        The window.
    S : (h + 1, w + 1) int32 or float64
        Its ``cv2.integral``.
    bg : float
        Background level.
    rows, labs, jl, jr, cnt : int64 arrays
        From :func:`line_runs`.
    edge_left, edge_right : bool
        False where the window's side is the image border.
    ox, oy : float
        Point the moments are taken about (px).
    d_max : float
        Largest disc diameter (px).
    walk : int
        Pixels searched outwards from a run's end for the line's half-level crossing.

    Returns
    -------
    n_all : int
        Bands before specks and non-disc bands were dropped.
    extent : (4, K) int64
        Kept bands' top, bottom, left and right (window px).
    ends : (4, 2 L) float64
        Per kept line, left end then right end: crossing x, line y (px), rim slope
        (fraction of the line level per px) and line level above ``bg``.
    ok, band : (2 L,) bool, int64
        Whether the end is a valid crossing; its band.
    mom : (K, 10) float64
        Kasa moments (1, x, y, xx, yy, xy, zx, zy, z, zz) of each band's valid ends.
    """
    H, W = roi.shape
    n = rows.size
    n_all = 1
    for i in range(1, n):
        if labs[i] != labs[i - 1]:
            n_all += 1
    lb = np.empty(n_all, np.int64)
    le = np.empty(n_all, np.int64)
    b = 0
    lb[0] = 0
    for i in range(1, n):
        if labs[i] != labs[i - 1]:
            le[b] = i - 1
            b += 1
            lb[b] = i
    le[n_all - 1] = n - 1
    # Drop specks (noise, hot pixels): fewer than 3 pixels or 2 columns. A band of a
    # disc also fills at least 40 % of its box and is no larger than the largest disc.
    good = np.zeros(n_all, np.bool_)
    lo = np.empty(n_all, np.int64)
    hi = np.empty(n_all, np.int64)
    n_keep, lines = 0, 0
    for k in range(n_all):
        a, l_, h_ = 0, jl[lb[k]], jr[lb[k]]
        for i in range(lb[k], le[k] + 1):
            a += cnt[i]
            l_ = min(l_, jl[i])
            h_ = max(h_, jr[i])
        lo[k], hi[k] = l_, h_
        t, bt = rows[lb[k]], rows[le[k]]
        if (a >= 3 and h_ > l_ and a >= 0.4 * (h_ - l_ + 1) * (bt - t + 1) and h_ - l_ + 1 <= d_max + 4
                and bt - t + 1 <= d_max + 4):
            good[k] = True
            n_keep += 1
            lines += le[k] - lb[k] + 1
    extent = np.empty((4, n_keep), np.int64)
    mom = np.zeros((n_keep, 10))
    ends = np.empty((4, 2 * lines))
    px, py, slope, amp = ends[0], ends[1], ends[2], ends[3]
    ok = np.zeros(2 * lines, np.bool_)
    band = np.empty(2 * lines, np.int64)
    q, kk = 0, 0
    for k in range(n_all):
        if not good[k]:
            continue
        extent[0, kk], extent[1, kk], extent[2, kk], extent[3, kk] = rows[lb[k]], rows[le[k]], lo[k], hi[k]
        for i in range(lb[k], le[k] + 1):
            r = rows[i]
            n_int = jr[i] - jl[i] - 1
            # Line level: mean of the chord interior (the end pixels are only partly covered).
            a_, e_ = min(jl[i] + 1, W), max(jr[i], 1)
            i0 = r * (W + 1)
            i1 = i0 + (W + 1)
            lev = (S.flat[i1 + e_] - S.flat[i1 + a_] - S.flat[i0 + e_] + S.flat[i0 + a_]) / max(n_int, 1)
            a2 = (lev - bg) if n_int >= 1 else 0.0
            thr = bg + 0.5 * a2
            for side in range(2):
                # Walk outwards to the first pixel under the line's own half level: short
                # or blurred lines sit below the band threshold, so it can lie a few pixels out.
                kf = 0
                for s in range(walk + 1):
                    c = jl[i] - s if side == 0 else jr[i] + s
                    if c < 0 or c > W - 1 or roi[r, c] < thr:
                        kf = s
                        break
                co = jl[i] - kf if side == 0 else jr[i] + kf
                inside = 0 <= co <= W - 1
                vo = roi[r, min(max(co, 0), W - 1)]
                ci = (jl[i] - (kf - 1) if side == 0 else jr[i] + (kf - 1)) if kf >= 1 else (
                    jl[i] - walk if side == 0 else jr[i] + walk)
                vi = roi[r, min(max(ci, 0), W - 1)]
                good_end = kf >= 1 and inside and a2 > 0
                if side == 0 and not edge_left:
                    good_end = good_end and co > 0
                if side == 1 and not edge_right:
                    good_end = good_end and co < W - 1
                den = np.float64(np.float32(vi - vo)) if good_end else 1.0
                frac = (thr - np.float64(vo)) / den if good_end else 0.0
                if side == 1:
                    frac = -frac
                x = co + frac
                px[q], py[q], ok[q], amp[q], band[q] = x, r, good_end, a2, kk
                slope[q] = den / max(a2, 1e-12)
                if good_end:
                    u, v = x - ox, r - oy
                    z = u * u + v * v
                    m = mom[kk]
                    m[0] += 1.0
                    m[1] += u
                    m[2] += v
                    m[3] += u * u
                    m[4] += v * v
                    m[5] += u * v
                    m[6] += z * u
                    m[7] += z * v
                    m[8] += z
                    m[9] += z * z
                q += 1
        kk += 1
    return n_all, extent, ends, ok, band, mom


@njit(**_JIT)
def _levels(S, W, rows, a, e, bg):
    """Mean level above ``bg`` of pixels a:e on each of ``rows`` (those with n >= 2)."""
    n_ok = 0
    for i in range(rows.size):
        if e[i] - a[i] >= 2:
            n_ok += 1
    vr = np.empty(n_ok, np.int64)
    nv = np.empty(n_ok)
    lev = np.empty(n_ok)
    j = 0
    for i in range(rows.size):
        nn = e[i] - a[i]
        if nn >= 2:
            ai, ei = np.int64(a[i]), np.int64(e[i])
            i0 = rows[i] * (W + 1)
            i1 = i0 + (W + 1)
            vr[j], nv[j] = rows[i], nn
            lev[j] = (S.flat[i1 + ei] - S.flat[i1 + ai] - S.flat[i0 + ei] + S.flat[i0 + ai]) / nn - bg
            j += 1
    return vr, nv, lev


@njit(**_JIT)
def circle_profile(S, W, H, cx, cy, r, ext_r, bg):
    """On-fraction lines of a circle: the pixels wholly inside it on each line.

    Near the top and bottom the rim is nearly parallel to the lines and cuts through
    the pixels, so the narrower chord of the line's two borders (v -/+ 0.5) is taken,
    a pixel inside it (also clears optical blur).

    Returns
    -------
    rows, n, level : arrays
        Lines with at least 2 such pixels, their pixel counts and mean level above
        ``bg`` (window units).
    """
    p0 = max(int(math.ceil(cy - ext_r)), 0)
    p1 = min(int(math.floor(cy + ext_r)), H - 1)
    m = max(p1 - p0 + 1, 0)
    rows = np.empty(m, np.int64)
    a = np.empty(m)
    e = np.empty(m)
    for i in range(m):
        p = p0 + i
        rows[i] = p
        dy = abs(p - cy) + 0.5
        h = math.sqrt(max(r * r - dy * dy, 0.0))
        a[i] = min(max(math.ceil((cx - h) + 1.0), 0.0), W)
        e[i] = min(max(math.floor((cx + h) - 1.0) + 1.0, 0.0), W)
    return _levels(S, W, rows, a, e, bg)


@njit(**_JIT)
def chord_profile(S, W, rows, xl, xr, bg):
    """:func:`circle_profile` for chords given per line: ``xl``, ``xr`` (px) the
    narrower ends of each line's two borders (nan outside the shape)."""
    m = rows.size
    a = np.empty(m)
    e = np.empty(m)
    for i in range(m):
        # nan (line outside the shape) stays nan and fails the n >= 2 test.
        a[i] = min(max(math.ceil(xl[i] + 1.0), 0.0), W) if xl[i] == xl[i] else np.nan
        e[i] = min(max(math.floor(xr[i] - 1.0) + 1.0, 0.0), W) if xr[i] == xr[i] else np.nan
    return _levels(S, W, rows.astype(np.int64), a, e, bg)


@njit(**_JIT)
def _solve3(a11, a12, a13, a22, a23, a33, b1, b2, b3):
    """Symmetric 3 x 3 system by Cramer's rule; ok False when singular."""
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    if not abs(det) > 1e-12 * max(abs(a11 * a22 * a33), 1e-300):
        return False, 0.0, 0.0, 0.0
    c22 = a11 * a33 - a13 * a13
    c23 = a12 * a13 - a11 * a23
    c33 = a11 * a22 - a12 * a12
    return (True, (c11 * b1 + c12 * b2 + c13 * b3) / det, (c12 * b1 + c22 * b2 + c23 * b3) / det,
            (c13 * b1 + c23 * b2 + c33 * b3) / det)


@njit(**_JIT)
def refine_circle(x, y, cx, cy, r, iters):
    """Geometric Gauss-Newton steps from a Kasa circle (:func:`vlp_sim.vlp.disc.measure`).

    Returns
    -------
    cx, cy, r, rms, gain : float
        Circle and rms residual (px); ``gain`` = sqrt(tr of the centre block of
        (J^T J)^-1): the centre's standard error is ``gain`` times the edge noise
        (inf where not computed).
    """
    n = float(x.size)
    gain = np.inf
    for it in range(iters + 1):
        a11 = a12 = sa = a22 = sb = 0.0
        b1 = b2 = b3 = 0.0
        dmin = np.inf
        for i in range(x.size):
            du, dv = x[i] - cx, y[i] - cy
            d = math.hypot(du, dv)
            dmin = min(dmin, d)
            ju, jv = du / d, dv / d
            res = d - r
            a11 += ju * ju
            a12 += ju * jv
            sa += ju
            a22 += jv * jv
            sb += jv
            b1 += ju * res
            b2 += jv * res
            b3 += res
        if dmin < 1e-9:
            break
        if it == iters:
            c11, c22 = a22 * n - sb * sb, a11 * n - sa * sa
            det = a11 * c11 + a12 * (sa * sb - a12 * n) + sa * (a12 * sb - sa * a22)
            if det > 0:
                gain = math.sqrt(max(c11 + c22, 0.0) / det)
            break
        good, s0, s1, s2 = _solve3(a11, a12, sa, a22, sb, n, b1, b2, b3)
        if not good:
            break
        cx, cy, r = cx + s0, cy + s1, r + s2
    ss = 0.0
    for i in range(x.size):
        res = math.hypot(x[i] - cx, y[i] - cy) - r
        ss += res * res
    return cx, cy, r, math.sqrt(ss / n), gain


@njit(**_JIT)
def _edge_fit(p, rows):
    """Period fit of an on-fraction profile: see :func:`stripe_profile`."""
    nan = np.nan
    m = p.size
    contiguous = rows[m - 1] - rows[0] == m - 1
    ne = 0
    for i in range(m - 1):
        s0, s1 = p[i] - 0.5, p[i + 1] - 0.5
        if s0 * s1 < 0 and (contiguous or rows[i + 1] - rows[i] == 1):
            ne += 1
    if ne < 3:
        return nan, nan, ne, np.inf, nan
    t = np.empty(ne)
    k = np.empty(ne)
    fall = np.empty(ne)
    j, c = 0, -1.0
    for i in range(m - 1):
        s0, s1 = p[i] - 0.5, p[i + 1] - 0.5
        if s0 * s1 < 0 and (contiguous or rows[i + 1] - rows[i] == 1):
            t[j] = rows[i] + s0 / (s0 - s1)
            # Index edges by PWM period: rising edge k at a + k P, the falling edge after
            # it at a + k P + W (a falling edge before the first rising one has k = -1).
            up = s1 > 0
            c += 1.0 if up else 0.0
            k[j] = c
            fall[j] = 0.0 if up else 1.0
            j += 1
    nf = 0.0
    for i in range(ne):
        nf += fall[i]
    if nf == 0 or nf == ne:
        km, st = 0.5 * (ne - 1), 0.0
        for i in range(ne):
            st += t[i]
        tm = st / ne
        skk, spt = 0.0, 0.0
        for i in range(ne):
            skk += (i - km) * (i - km)
        for i in range(ne):
            spt += (i - km) * (t[i] - tm)
        P = spt / skk
        ssr = 0.0
        for i in range(ne):
            ssr += (t[i] - tm - P * (i - km)) ** 2
        se = max(math.sqrt(ssr / (ne - 2)), 0.01) / math.sqrt(skk)
        rise = t[0] if fall[0] == 0.0 else nan
        return (P if P > 1.0 else nan), nan, ne, (se if P > 1.0 else np.inf), rise
    # Normal equations of t = a + P k + W fall.
    sk = skk = skf = st = skt = sft = 0.0
    for i in range(ne):
        sk += k[i]
        skk += k[i] * k[i]
        skf += k[i] * fall[i]
        st += t[i]
        skt += k[i] * t[i]
        sft += fall[i] * t[i]
    good, a0, P, Wd = _solve3(float(ne), sk, nf, skk, skf, nf, st, skt, sft)
    if not good:
        return nan, nan, ne, np.inf, nan
    ssr = 0.0
    for i in range(ne):
        ssr += (a0 + P * k[i] + Wd * fall[i] - t[i]) ** 2
    if not (P > 1.0 and 0.0 < Wd < P) or math.sqrt(ssr / ne) > max(0.75, 0.1 * P):
        return nan, nan, ne, np.inf, nan
    se = np.inf
    good, _, c1, _ = _solve3(float(ne), sk, nf, skk, skf, nf, 0.0, 1.0, 0.0)   # column of (X^T X)^-1
    if good and c1 > 0:
        # Edge-time noise from the residuals; with three edges (no residual degrees
        # of freedom) a prior of 0.1 line, the scatter of half-level crossings of a
        # sharp, exposure-blurred edge interpolated between lines.
        s_edge = max(math.sqrt(ssr / (ne - 3)), 0.01) if ne > 3 else 0.1
        se = s_edge * math.sqrt(c1)
    return P, Wd, ne, se, a0


@njit(**_JIT)
def stripe_profile(lev, rows):
    """Plateau, period, bright width and edge count of a disc's line-level profile.

    The plateau is the 80th percentile of the lines above half the peak (bright
    stripes, not their ramps); the on-fraction is the level over it. Its half-level
    crossings (linear interpolation between lines) are fitted as edge times
    ``t = a + P k + W fall``: rising edge ``k`` of period ``P`` at ``a + k P``, the
    falling edge after it ``W`` later. The period's standard error is
    ``s sqrt((X^T X)^-1)_PP`` with ``s`` the residual standard deviation (at least
    0.01 line, or 0.1 line when three edges leave no residual). With only rising or
    only falling edges the fit is a line through them (``W`` unmeasured).

    Parameters
    ----------
    lev : (n,) float64
        Level above background per line (image units), peak > 0.
    rows : (n,) int64
        Their line indices.

    Returns
    -------
    plateau : float
        Bright level (image units).
    n_on : int
        Lines with on-fraction above 0.5.
    period, width : float
        Stripe period and bright width at half level (lines); nan when not measured.
    n_edges : int
        Half-level crossings between adjacent lines.
    period_se : float
        Standard error of the period (lines); inf when not fitted.
    rise : float
        Line of a fitted rising edge (``a``); nan when not measured.
    """
    peak = lev.max()
    n_hi = 0
    for v in lev:
        if v > 0.5 * peak:
            n_hi += 1
    hi = np.empty(n_hi)
    j = 0
    for v in lev:
        if v > 0.5 * peak:
            hi[j] = v
            j += 1
    hi.sort()
    plateau = hi[int(0.8 * (n_hi - 1))]
    vp = lev / plateau
    n_on = 0
    for v in vp:
        if v > 0.5:
            n_on += 1
    P, Wd, ne, se, rise = _edge_fit(vp, rows)
    return plateau, n_on, P, Wd, ne, se, rise


@njit(**_JIT)
def group_points(ends, ok, band, mom, idx):
    """The valid chord ends of the bands ``idx`` and their summed moments.

    Parameters
    ----------
    ends, ok, band, mom : arrays
        From :func:`bands`.
    idx : (g,) int64
        Band indices of the group.

    Returns
    -------
    xya : (3, n) float64
        x, y (px) and line level of the group's valid ends, in band-array order.
    moments : (10,) float64
        Sum of the bands' Kasa moments, in ``idx`` order.
    median_slope : float
        Median rim slope of the ends (the upper median; nan when there are none).
    """
    inb = np.zeros(mom.shape[0], np.bool_)
    for i in idx:
        inb[i] = True
    n = 0
    for q in range(ok.size):
        if ok[q] and inb[band[q]]:
            n += 1
    xya = np.empty((3, n))
    sl = np.empty(n)
    j = 0
    for q in range(ok.size):
        if ok[q] and inb[band[q]]:
            xya[0, j], xya[1, j], xya[2, j] = ends[0, q], ends[1, q], ends[3, q]
            sl[j] = ends[2, q]
            j += 1
    moments = np.zeros(10)
    for i in idx:
        for c in range(10):
            moments[c] += mom[i, c]
    sl.sort()
    return xya, moments, (sl[n // 2] if n > 0 else np.nan)


@njit(**_JIT)
def _with_stripes(vr, nv, lev):
    if lev.size == 0 or not lev.max() > 0:
        return vr, nv, lev, False, np.nan, 0, np.nan, np.nan, 0, np.inf, np.nan
    plateau, n_on, P, Wd, ne, se, rise = stripe_profile(lev, vr)
    return vr, nv, lev, True, plateau, n_on, P, Wd, ne, se, rise


@njit(**_JIT)
def circle_stripes(S, W, H, cx, cy, r, ext_r, bg):
    """:func:`circle_profile` and :func:`stripe_profile` in one call.

    Returns
    -------
    rows, n, level : arrays
        As :func:`circle_profile`.
    ok : bool
        Whether any line is left and the peak is above ``bg``; the rest is
        :func:`stripe_profile`'s (plateau, n_on, period, width, n_edges, period_se,
        rise), meaningless when not ``ok``.
    """
    vr, nv, lev = circle_profile(S, W, H, cx, cy, r, ext_r, bg)
    return _with_stripes(vr, nv, lev)


@njit(**_JIT)
def chord_stripes(S, W, rows, xl, xr, bg):
    """:func:`chord_profile` and :func:`stripe_profile` in one call (see :func:`circle_stripes`)."""
    vr, nv, lev = chord_profile(S, W, rows, xl, xr, bg)
    return _with_stripes(vr, nv, lev)



@njit(**_JIT)
def envelope_tops(p, size, logp, flat):
    """The unsmoothed upper envelope of :func:`vlp_sim.vlp.stripes.upper_envelope`.

    Bright samples are those above 0.3 of the moving maximum over ``size`` samples
    (centred; odd), then above half the envelope found so far; each run of them
    gives its samples off the exposure ramps (``flat``) at half its maximum or more
    as knots, or its maximum when it has none; the knots are joined linearly in
    ``logp`` (NumPy's ``interp`` arithmetic) and exponentiated.

    Parameters
    ----------
    p : (n,) float32
        Profile (background removed, >= 0).
    size : int
        Moving-maximum length (samples, odd; 1: none).
    logp : (n,) float32
        Log of the profile (floored).
    flat : (n,) bool
        Samples within a factor 1.4 of both neighbours.

    Returns
    -------
    (n,) float32
        ``p`` itself when no sample is bright.
    """
    n = p.size
    half = size // 2
    bright = np.empty(n, np.bool_)
    c3 = np.float32(0.3)
    for i in range(n):
        m = p[max(i - half, 0)]
        for j in range(max(i - half, 0) + 1, min(i + half, n - 1) + 1):
            if p[j] > m:
                m = p[j]
        bright[i] = p[i] > np.float32(c3 * m)
    U = p
    knots = np.empty(n, np.int64)
    for _ in range(2):
        nk = 0
        i = 0
        found = False
        while i < n:
            if not bright[i]:
                i += 1
                continue
            found = True
            j = i
            rm = p[i]
            while j < n and bright[j]:
                if p[j] > rm:
                    rm = p[j]
                j += 1
            hr = np.float32(0.5) * rm
            has_good = False
            for q in range(i, j):
                if flat[q] and p[q] >= hr:
                    has_good = True
                    break
            for q in range(i, j):
                if (flat[q] and p[q] >= hr) if has_good else p[q] >= rm:
                    knots[nk] = q
                    nk += 1
            i = j
        if not found:
            break
        # Geometric interpolation across the dark runs: fall-offs are close to
        # exponential or Gaussian, straight lines in log.
        U = np.empty(n, np.float32)
        k = 0
        for x in range(n):
            if x <= knots[0]:
                v = np.float64(logp[knots[0]])
            elif x >= knots[nk - 1]:
                v = np.float64(logp[knots[nk - 1]])
            else:
                while knots[k + 1] <= x:
                    k += 1
                x0, x1 = knots[k], knots[k + 1]
                f0, f1 = np.float64(logp[x0]), np.float64(logp[x1])
                v = (f1 - f0) / (x1 - x0) * (x - x0) + f0
            U[x] = math.exp(v)
        for x in range(n):
            bright[x] = p[x] > np.float32(0.5) * U[x]
    return U


@njit(**_JIT)
def normalised_profile(p, U, npx, floor):
    """Envelope-normalised profile and its weights (:func:`vlp_sim.vlp.stripes.measure_stripes`).

    ``q = p / U`` where ``U > floor``, else 0; weights ``sqrt(n U / (U + 0.1 max U))``
    (shot noise, flattened above a tenth of the peak), 0 where ``U <= floor``,
    scaled to a maximum of 1. The arithmetic is float32, as NumPy's on these float32
    arrays with a Python-float ``floor``.

    Parameters
    ----------
    p, U, npx : (n,) float32
        Profile, its upper envelope and the pixels per line.
    floor : float
        Least envelope level used.

    Returns
    -------
    q, wt : (n,) float64
    """
    n = p.size
    f = np.float32(floor)
    um = U[0]
    for i in range(1, n):
        if U[i] > um:
            um = U[i]
    c = np.float32(0.1 * np.float64(um))
    q = np.empty(n)
    wt = np.empty(n)
    s = 0.0
    for i in range(n):
        if U[i] > f:
            q[i] = np.float32(p[i] / max(U[i], f))
            w = np.float32(np.sqrt(np.float32(np.float32(npx[i] * U[i]) / np.float32(U[i] + c))))
            wt[i] = w
            if w > s:
                s = w
        else:
            q[i] = 0.0
            wt[i] = 0.0
    if s > 0:
        for i in range(n):
            wt[i] = wt[i] / s
    return q, wt
