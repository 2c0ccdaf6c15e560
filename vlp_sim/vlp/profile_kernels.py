"""Compiled line-profile kernels: a disc's on-fraction profile and its stripe fit
(:mod:`vlp_sim.vlp.disc`), and the stripe envelope (:mod:`vlp_sim.vlp.stripes`).

Compiled with Numba as :mod:`vlp_sim.vlp.disc_kernels` (same options, same rule:
the NumPy code's arithmetic, in float32 where it was float32, so the results are
equal to it; the envelope and the normalised profile bit for bit).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .disc_kernels import JIT, line_sum, solve3

__all__ = ["circle_profile", "chord_profile", "stripe_profile", "circle_stripes", "chord_stripes", "envelope_tops",
           "normalised_profile"]


@njit(**JIT)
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
            vr[j], nv[j] = rows[i], nn
            lev[j] = line_sum(S, W, rows[i], ai, ei) / nn - bg
            j += 1
    return vr, nv, lev


@njit(**JIT)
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


@njit(**JIT)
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


@njit(**JIT)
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
    good, a0, P, Wd = solve3(float(ne), sk, nf, skk, skf, nf, st, skt, sft)
    if not good:
        return nan, nan, ne, np.inf, nan
    ssr = 0.0
    for i in range(ne):
        ssr += (a0 + P * k[i] + Wd * fall[i] - t[i]) ** 2
    if not (P > 1.0 and 0.0 < Wd < P) or math.sqrt(ssr / ne) > max(0.75, 0.1 * P):
        return nan, nan, ne, np.inf, nan
    se = np.inf
    good, _, c1, _ = solve3(float(ne), sk, nf, skk, skf, nf, 0.0, 1.0, 0.0)   # column of (X^T X)^-1
    if good and c1 > 0:
        # Edge-time noise from the residuals; with three edges (no residual degrees
        # of freedom) a prior of 0.1 line, the scatter of half-level crossings of a
        # sharp, exposure-blurred edge interpolated between lines.
        s_edge = max(math.sqrt(ssr / (ne - 3)), 0.01) if ne > 3 else 0.1
        se = s_edge * math.sqrt(c1)
    return P, Wd, ne, se, a0


@njit(**JIT)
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


@njit(**JIT)
def _with_stripes(vr, nv, lev):
    if lev.size == 0 or not lev.max() > 0:
        return vr, nv, lev, False, np.nan, 0, np.nan, np.nan, 0, np.inf, np.nan
    plateau, n_on, P, Wd, ne, se, rise = stripe_profile(lev, vr)
    return vr, nv, lev, True, plateau, n_on, P, Wd, ne, se, rise


@njit(**JIT)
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


@njit(**JIT)
def chord_stripes(S, W, rows, xl, xr, bg):
    """:func:`chord_profile` and :func:`stripe_profile` in one call (see :func:`circle_stripes`)."""
    vr, nv, lev = chord_profile(S, W, rows, xl, xr, bg)
    return _with_stripes(vr, nv, lev)


@njit(**JIT)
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


@njit(**JIT)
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
