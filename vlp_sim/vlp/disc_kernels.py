"""Compiled per-line kernels of the sharp-disc path (:mod:`vlp_sim.vlp.disc`): runs, chord ends, band grouping, circle fits.

A sharp LED disc of a 2048 x 1536 frame has ~50-100 lines; the NumPy version of
these steps spent ~150 array calls of a few microseconds each on them, which is
most of a window's cost and several ``cv2.threshold`` passes of the whole frame
(issue 12's detection target). Numba compiles them once per machine (``cache=True``:
in the package's ``__pycache__``, or Numba's user-wide cache where that is not
writable); the first call of a new install pays tens of seconds of compilation
(:func:`vlp_sim.vlp.detection.compile_kernels` does it up front).

Every kernel does the arithmetic of the NumPy code it replaced, in the same order
where the result depends on it (float32 pixel differences, integral-image sums in
the integral's own type), so the detections agree with it to rounding (sums run
sequentially here, NumPy's pairwise). The profile and stripe kernels are in
:mod:`vlp_sim.vlp.profile_kernels`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import overload

__all__ = ["JIT", "line_sum", "bands", "solve3", "refine_circle", "group_points", "kasa", "fit_ellipse",
           "ellipse_extent", "group_bands"]

#: Numba options of every kernel: cached on disk, GIL released, NumPy's error model
#: (division by zero gives inf / nan as NumPy's would, no exception).
JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


def line_sum(S, W, r, a, e):
    """Sum of pixels ``a:e`` (``a <= e``) of line ``r`` of a window of width ``W``: from
    its integral image ``S`` ((h + 1, w + 1), any depth), or, when ``S`` is the 8-bit
    window itself, summed directly (the same integer: only the lines measured are read,
    instead of an integral of the whole window). Compiled per type of ``S``."""
    i0 = r * (W + 1)
    i1 = i0 + (W + 1)
    return S.flat[i1 + e] - S.flat[i1 + a] - S.flat[i0 + e] + S.flat[i0 + a]


@overload(line_sum, jit_options=JIT, inline="always")
def _line_sum_typed(S, W, r, a, e):
    if isinstance(S.dtype, types.Integer) and S.dtype.bitwidth == 8:
        def direct(S, W, r, a, e):
            # (A slice indexed from 0: indices known non-negative, so no wrap-around
            # test per pixel and the loop vectorises, ~10 x faster than row[a:e] by index.)
            row = S[r, a:e]
            t = 0
            for x in range(row.size):
                t += row[x]
            return t
        return direct

    def integral(S, W, r, a, e):
        i0 = r * (W + 1)
        i1 = i0 + (W + 1)
        return S.flat[i1 + e] - S.flat[i1 + a] - S.flat[i0 + e] + S.flat[i0 + a]
    return integral


@njit(**JIT)
def bands(roi, S, bg, rows, labs, jl, jr, cnt, edge_left, edge_right, ox, oy, d_max, walk):
    """Bands of a window's bright runs and the sub-pixel chord ends of their lines.

    Parameters
    ----------
    roi : (h, w) float32 or uint8
        The window.
    S : (h + 1, w + 1) int32 or float64, or (h, w) uint8
        Its ``cv2.integral``, or, for an 8-bit window, the window itself
        (:func:`line_sum`).
    bg : float
        Background level.
    rows, labs, jl, jr, cnt : int64 arrays
        Per (component, line), sorted by (component, line): line, component label,
        first and last pixel of the component on the line, its pixel count there
        (:func:`vlp_sim.vlp.window_kernels.peel`).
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
            a2 = (line_sum(S, W, r, a_, e_) / max(n_int, 1) - bg) if n_int >= 1 else 0.0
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
                vo = np.float32(roi[r, min(max(co, 0), W - 1)])
                ci = (jl[i] - (kf - 1) if side == 0 else jr[i] + (kf - 1)) if kf >= 1 else (
                    jl[i] - walk if side == 0 else jr[i] + walk)
                vi = np.float32(roi[r, min(max(ci, 0), W - 1)])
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


@njit(**JIT)
def solve3(a11, a12, a13, a22, a23, a33, b1, b2, b3):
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


@njit(**JIT)
def refine_circle(x, y, cx, cy, r, iters):
    """Geometric Gauss-Newton steps from a Kasa circle (:func:`vlp_sim.vlp.window_kernels.fit_group`).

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
        good, s0, s1, s2 = solve3(a11, a12, sa, a22, sb, n, b1, b2, b3)
        if not good:
            break
        cx, cy, r = cx + s0, cy + s1, r + s2
    ss = 0.0
    for i in range(x.size):
        res = math.hypot(x[i] - cx, y[i] - cy) - r
        ss += res * res
    return cx, cy, r, math.sqrt(ss / n), gain


@njit(**JIT)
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


@njit(**JIT)
def kasa(m):
    """Kasa circle from accumulated moments.

    Parameters
    ----------
    m : (10,) float64
        Sums over points of (1, x, y, xx, yy, xy, zx, zy, z, zz), z = x^2 + y^2.

    Returns
    -------
    cx, cy, r, rms : float
        Circle (px) and the rms geometric residual (px) estimated from the algebraic
        one (which is ~2 r times the geometric distance near the circle); r = nan
        (rms inf) when the points do not fix a circle.
    """
    n, sx, sy, sxx, syy, sxy, szx, szy, sz, szz = m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9]
    if n < 3:
        return np.nan, np.nan, np.nan, np.inf
    # Normal equations of z = 2a x + 2b y + c.
    good, t0, t1, t2 = solve3(sxx, sxy, sx, syy, sy, n, szx, szy, sz)
    if not good:
        return np.nan, np.nan, np.nan, np.inf
    a, b = 0.5 * t0, 0.5 * t1
    r2 = t2 + a * a + b * b
    if not r2 > 0:
        return np.nan, np.nan, np.nan, np.inf
    r = math.sqrt(r2)
    ssr = max(szz - (t0 * szx + t1 * szy + t2 * sz), 0.0)
    return a, b, r, math.sqrt(ssr / n) / (2 * r)


@njit(**JIT)
def fit_ellipse(x, y):
    """Direct least-squares ellipse (Fitzgibbon's method in Halir and Flusser's stable form).

    Parameters
    ----------
    x, y : (n,) float64
        Points (px).

    Returns
    -------
    tuple of 12 floats
        (1, A, B, C, D, E, F, cx, cy, a, b, rms): the conic ``A x^2 + B x y + C y^2 +
        D x + E y + F = 0`` in pixel coordinates, its centre (px), semi-axes a >= b (px)
        and the rms Sampson distance of the points (px); (0, nan, ...) when the points
        fix no ellipse (singular scatter, complex eigenvalues, no elliptic solution).
    """
    nan = np.nan
    fail = (0.0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    n = x.size
    if n < 5:
        return fail
    mx, my = x.mean(), y.mean()
    s = 1e-9
    for i in range(n):
        s = max(s, abs(x[i] - mx), abs(y[i] - my))
    # Scatter matrices of the quadratic (xx, xy, yy) and linear (x, y, 1) parts.
    S1 = np.zeros((3, 3))
    S2 = np.zeros((3, 3))
    S3 = np.zeros((3, 3))
    d1 = np.empty(3)
    d2 = np.empty(3)
    for i in range(n):
        xs, ys = (x[i] - mx) / s, (y[i] - my) / s
        d1[0], d1[1], d1[2] = xs * xs, xs * ys, ys * ys
        d2[0], d2[1], d2[2] = xs, ys, 1.0
        for a in range(3):
            for b in range(3):
                S1[a, b] += d1[a] * d1[b]
                S2[a, b] += d1[a] * d2[b]
                S3[a, b] += d2[a] * d2[b]
    try:
        T = -np.linalg.solve(S3, np.ascontiguousarray(S2.T))
        R = S1 + S2 @ T
        M = np.empty((3, 3))
        M[0], M[1], M[2] = R[2] / 2, -R[1], R[0] / 2
        _, V = np.linalg.eig(M)
    except Exception:   # singular scatter, or eigenvalues off the real line
        return fail
    col = -1
    for j in range(3):
        if 4 * V[0, j] * V[2, j] - V[1, j] ** 2 > 0:
            col = j
            break
    if col < 0:
        return fail
    A, B, C = V[0, col], V[1, col], V[2, col]
    Dn = T[0, 0] * A + T[0, 1] * B + T[0, 2] * C
    En = T[1, 0] * A + T[1, 1] * B + T[1, 2] * C
    Fn = T[2, 0] * A + T[2, 1] * B + T[2, 2] * C
    # Undo the normalisation x = mx + s xs.
    A2, B2, C2 = A / s ** 2, B / s ** 2, C / s ** 2
    D2_ = Dn / s - 2 * A2 * mx - B2 * my
    E2_ = En / s - 2 * C2 * my - B2 * mx
    F2_ = Fn + A2 * mx * mx + B2 * mx * my + C2 * my * my - Dn / s * mx - En / s * my
    det = 4 * A2 * C2 - B2 * B2
    if not det > 0:
        return fail
    cx = (B2 * E2_ - 2 * C2 * D2_) / det
    cy = (B2 * D2_ - 2 * A2 * E2_) / det
    F0 = A2 * cx * cx + B2 * cx * cy + C2 * cy * cy + D2_ * cx + E2_ * cy + F2_
    # Eigenvalues of [[A2, B2 / 2], [B2 / 2, C2]].
    mean, dev = 0.5 * (A2 + C2), math.sqrt((0.5 * (A2 - C2)) ** 2 + (0.5 * B2) ** 2)
    e1, e2 = mean - dev, mean + dev
    if F0 == 0 or -F0 / e1 <= 0 or -F0 / e2 <= 0:
        return fail
    a1, a2 = math.sqrt(-F0 / e1), math.sqrt(-F0 / e2)
    ss = 0.0
    for i in range(n):
        val = A2 * x[i] * x[i] + B2 * x[i] * y[i] + C2 * y[i] * y[i] + D2_ * x[i] + E2_ * y[i] + F2_
        gx, gy = 2 * A2 * x[i] + B2 * y[i] + D2_, B2 * x[i] + 2 * C2 * y[i] + E2_
        g = max(math.sqrt(gx * gx + gy * gy), 1e-12)
        ss += (val / g) ** 2
    return 1.0, A2, B2, C2, D2_, E2_, F2_, cx, cy, max(a1, a2), min(a1, a2), math.sqrt(ss / n)


@njit(**JIT)
def ellipse_extent(conic, cx, cy):
    """Half-widths (px) along x and y of the bounding box of the ellipse ``conic`` =
    (A, B, C, D, E, F) centred at (``cx``, ``cy``) (px)."""
    A, B, C, D, E, F = conic
    F0 = A * cx * cx + B * cx * cy + C * cy * cy + D * cx + E * cy + F
    det = 4 * A * C - B * B
    return math.sqrt(max(-4 * C * F0 / det, 0.0)), math.sqrt(max(-4 * A * F0 / det, 0.0))


@njit(**JIT)
def group_bands(extent, mom, ends, ok, band, max_groups, budget_left, ellipse_cost, max_dark_gap):
    """Join the bright bands of each LED (:func:`vlp_sim.vlp.disc.analyse_window`, step 3).

    Bands are taken by (top, left); each joins the first group (lowest-reaching first)
    that it overlaps across the lines and whose circle it continues: the union's
    Kasa circle fits within max(0.5, 1.2 % of r, 2.5 x the group's rms) px, or else
    an ellipse does (a tilted camera; costs ``ellipse_cost`` of ``budget_left``, not
    tried when refused), the union is at least as wide as its widest band (2 px
    slack), the dark gap is at most min(2 r, ``max_dark_gap``) lines, and the dark
    gaps of the group repeat (equal within max(3, 15 %) lines) as a PWM period does.

    Parameters
    ----------
    extent, mom, ends, ok, band : arrays
        From :func:`bands`.
    max_groups : int
        More groups than this: a textured, lit surface, not LEDs.
    budget_left, ellipse_cost : float
        Work units left and the cost of one ellipse tried (inf: no limit).
    max_dark_gap : float
        Longest dark stripe bridged (lines).

    Returns
    -------
    group : (K,) int64
        Group of each band (groups numbered in order of creation).
    n_groups : int
    order : (K,) int64
        Bands in the order they were placed (each group's bands in this order).
    too_many : bool
        More than ``max_groups`` groups (then the grouping stopped).
    budget_left : float
        Units left.
    refused : int
        Ellipses refused for want of units.
    """
    top, bottom, left, right = extent[0], extent[1], extent[2], extent[3]
    nb = top.size
    order = np.argsort(top * (right.max() + 2) + left, kind="mergesort")
    group = np.full(nb, -1, np.int64)
    gmom = np.zeros((nb, 10))
    gwid = np.zeros(nb, np.int64)
    gngp = np.zeros(nb, np.int64)
    ggmin = np.full(nb, np.inf)
    ggmax = np.zeros(nb)
    gleft = np.zeros(nb, np.int64)
    gright = np.zeros(nb, np.int64)
    gbottom = np.zeros(nb, np.int64)
    grms = np.zeros(nb)
    gcount = np.zeros(nb, np.int64)
    m = np.empty(10)
    ng, refused = 0, 0
    for i in order:
        if ng > max_groups:
            return group, ng, order, True, budget_left, refused
        placed = False
        # Groups reaching furthest down first: the band just above is the likeliest partner.
        for g in np.argsort(-gbottom[:ng], kind="mergesort"):
            if right[i] < gleft[g] or left[i] > gright[g]:
                continue
            for c in range(10):
                m[c] = gmom[g, c] + mom[i, c]
            cx, cy, r, rms = kasa(m)
            if not math.isfinite(r):
                continue
            # Edge noise is ~0.1 px; a wrong union misses by pixels.
            tol = max(0.5, 0.012 * r, 2.5 * grms[g])
            half_w = r
            if rms > tol:
                # A tilted camera sees an ellipse, which a circle misses by pixels too.
                n_pts = 0
                for q in range(ok.size):
                    if ok[q] and (group[band[q]] == g or band[q] == i):
                        n_pts += 1
                if n_pts < 12:
                    continue
                if budget_left < ellipse_cost:
                    refused += 1
                    continue
                budget_left -= ellipse_cost
                xs = np.empty(n_pts)
                ys = np.empty(n_pts)
                j = 0
                for q in range(ok.size):
                    if ok[q] and (group[band[q]] == g or band[q] == i):
                        xs[j], ys[j] = ends[0, q], ends[1, q]
                        j += 1
                el = fit_ellipse(xs, ys)
                # A disc tilted by up to ~60 degrees; flatter conics are chance fits.
                if el[0] == 0.0 or el[10] < 0.5 * el[9] or el[11] > tol:
                    continue
                rms, half_w = el[11], ellipse_extent(el[1:7], el[7], el[8])[0]
            widest = max(gwid[g], right[i] - left[i] + 1)
            if 2 * half_w < widest - 2.0:
                continue
            gap = max(top[i] - gbottom[g] - 1, 0)
            if max(ggmax[g], gap) > min(2 * r, max_dark_gap):
                continue
            # Positive gaps so far (dark stripes): count, shortest, longest.
            n_gp = gngp[g] + (1 if gap > 0 else 0)
            gmin = min(ggmin[g], gap) if gap > 0 else ggmin[g]
            gmax = max(ggmax[g], gap)
            if n_gp >= 2 and gmax - gmin > max(3.0, 0.15 * gmax):
                continue  # the dark stripes of one LED repeat with its period: equal lengths
            group[i] = g
            gcount[g] += 1
            gmom[g] = m
            gwid[g], gngp[g], ggmin[g], ggmax[g] = widest, n_gp, gmin, gmax
            gleft[g], gright[g] = min(gleft[g], left[i]), max(gright[g], right[i])
            gbottom[g] = max(gbottom[g], bottom[i])
            grms[g] = rms if gcount[g] >= 3 else 0.0
            placed = True
            break
        if not placed:
            group[i] = ng
            gmom[ng] = mom[i]
            gwid[ng], gngp[ng], ggmin[ng], ggmax[ng] = right[i] - left[i] + 1, 0, np.inf, 0.0
            gleft[ng], gright[ng], gbottom[ng], grms[ng], gcount[ng] = left[i], right[i], bottom[i], 0.0, 1
            ng += 1
    return group, ng, order, False, budget_left, refused
