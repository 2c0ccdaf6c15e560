"""The sharp-disc path of LED detection: bright bands, their chord ends, one disc or ellipse per LED.

Step 2 of :mod:`vlp_sim.vlp.detection` (docs/design.md section 6): inside one
candidate window at full resolution, threshold at half of the window's own bright
level and label the bright bands; join the bands of one LED (their edge points fit
one circle or ellipse, the dark gaps between them repeat as a PWM period does);
fit the whole disc through the sub-pixel chord ends, even where its top or bottom
lies in a dark stripe; and measure the stripes on the on-fraction profile. A
second, dimmer LED in the window is searched for after blanking the first.

Length: the sharp-disc path is one algorithm whose pieces share the per-line band
arrays (:class:`_Bands`) and the window's integral image; splitting it would
spread one data structure over several files.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["analyse_window", "measure", "merge_boxes", "MAX_DARK_GAP", "MAX_BANDS", "DISC_COST", "ELLIPSE_COST"]

MAX_DARK_GAP = 200   # longest dark stripe (lines) bridged between bands of one LED: periods up to ~150 lines
_WALK = 4             # pixels searched outwards from a band's end for a line's half-level crossing
_STEPS = np.arange(_WALK + 1)
_BLURRED = 2.2       # rim width (px) above which the image counts as optically blurred
_PEEL_FRACTION = 0.2  # a second, dimmer LED in a window must reach this fraction of the first's level
#: Most bright bands of one window the sharp-disc path looks at: an LED 2000 px across
#: with a 2.2-line period has ~900; more is texture (a field of dots, a lit grille).
MAX_BANDS = 2048
#: Work units of measuring one group of bands (:func:`measure`), in the units of
#: :class:`vlp_sim.vlp.detection.WorkBudget` (one unit: about one window's sharp-disc pass).
DISC_COST = 0.1
#: Work units of one ellipse tried for a union of bands (a tilted disc).
ELLIPSE_COST = 0.3


# ----------------------------------------------------------------------- geometry


def _fit_ellipse(x: np.ndarray, y: np.ndarray):
    """Direct least-squares ellipse (Fitzgibbon's method in Halir and Flusser's stable form).

    Returns
    -------
    (conic, cx, cy, a, b, rms) or None
        ``conic`` = (A, B, C, D, E, F) of ``A x^2 + B x y + C y^2 + D x + E y + F = 0``
        in pixel coordinates; centre (px); semi-axes a >= b (px); rms Sampson
        distance of the points (px).
    """
    mx, my = x.mean(), y.mean()
    s = max(float(np.abs(x - mx).max()), float(np.abs(y - my).max()), 1e-9)
    xs, ys = (x - mx) / s, (y - my) / s
    D1 = np.stack([xs * xs, xs * ys, ys * ys], 1)
    D2 = np.stack([xs, ys, np.ones_like(xs)], 1)
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
        M = S1 + S2 @ T
        M = np.array([M[2] / 2, -M[1], M[0] / 2])
        _, V = np.linalg.eig(M)
    except np.linalg.LinAlgError:
        return None
    V = np.real(V)
    ok = np.nonzero(4 * V[0] * V[2] - V[1] ** 2 > 0)[0]
    if ok.size == 0:
        return None
    A, B, C = V[:, ok[0]]
    Dn, En, Fn = T @ V[:, ok[0]]
    # Undo the normalisation x = mx + s xs.
    A2, B2, C2 = A / s ** 2, B / s ** 2, C / s ** 2
    D2_ = Dn / s - 2 * A2 * mx - B2 * my
    E2_ = En / s - 2 * C2 * my - B2 * mx
    F2_ = Fn + A2 * mx * mx + B2 * mx * my + C2 * my * my - Dn / s * mx - En / s * my
    det = 4 * A2 * C2 - B2 * B2
    if not det > 0:
        return None
    cx = (B2 * E2_ - 2 * C2 * D2_) / det
    cy = (B2 * D2_ - 2 * A2 * E2_) / det
    F0 = A2 * cx * cx + B2 * cx * cy + C2 * cy * cy + D2_ * cx + E2_ * cy + F2_
    ev = np.linalg.eigvalsh(np.array([[A2, B2 / 2], [B2 / 2, C2]]))
    if F0 == 0 or np.any(-F0 / ev <= 0):
        return None
    ax = np.sqrt(-F0 / ev)
    val = A2 * x * x + B2 * x * y + C2 * y * y + D2_ * x + E2_ * y + F2_
    gx, gy = 2 * A2 * x + B2 * y + D2_, B2 * x + 2 * C2 * y + E2_
    g = np.maximum(np.sqrt(gx * gx + gy * gy), 1e-12)
    rms = float(np.sqrt(np.mean((val / g) ** 2)))
    conic = (A2, B2, C2, D2_, E2_, F2_)
    return conic, float(cx), float(cy), float(ax.max()), float(ax.min()), rms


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


def _ellipse_extent(conic, cx, cy):
    """Half-widths (px) of an ellipse's bounding box along x and y."""
    A, B, C, D, E, F = conic
    F0 = A * cx * cx + B * cx * cy + C * cy * cy + D * cx + E * cy + F
    det = 4 * A * C - B * B
    return math.sqrt(max(-4 * C * F0 / det, 0.0)), math.sqrt(max(-4 * A * F0 / det, 0.0))


# ------------------------------------------------------------------ band edges


def _solve3(a11, a12, a13, a22, a23, a33, b1, b2, b3):
    """Solve a symmetric 3 x 3 system by Cramer's rule (no numpy call overhead); None if singular."""
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    if not abs(det) > 1e-12 * max(abs(a11 * a22 * a33), 1e-300):
        return None
    c22 = a11 * a33 - a13 * a13
    c23 = a12 * a13 - a11 * a23
    c33 = a11 * a22 - a12 * a12
    return ((c11 * b1 + c12 * b2 + c13 * b3) / det, (c12 * b1 + c22 * b2 + c23 * b3) / det,
            (c13 * b1 + c23 * b2 + c33 * b3) / det)


def _kasa(m):
    """Kasa circle from accumulated moments.

    Parameters
    ----------
    m : sequence of 10 floats
        Sums over points of (1, x, y, xx, yy, xy, zx, zy, z, zz), z = x^2 + y^2.

    Returns
    -------
    cx, cy, r, rms : float
        Circle (px) and the rms geometric residual (px) estimated from the algebraic
        one (which is ~2 r times the geometric distance near the circle); r = nan
        when the points do not fix a circle.
    """
    n, sx, sy, sxx, syy, sxy, szx, szy, sz, szz = (float(v) for v in m)
    if n < 3:
        return math.nan, math.nan, math.nan, math.inf
    # Normal equations of z = 2a x + 2b y + c.
    t = _solve3(sxx, sxy, sx, syy, sy, n, szx, szy, sz)
    if t is None:
        return math.nan, math.nan, math.nan, math.inf
    a, b = 0.5 * t[0], 0.5 * t[1]
    r2 = t[2] + a * a + b * b
    if not r2 > 0:
        return math.nan, math.nan, math.nan, math.inf
    r = math.sqrt(r2)
    ssr = max(szz - (t[0] * szx + t[1] * szy + t[2] * sz), 0.0)
    return a, b, r, math.sqrt(ssr / n) / (2 * r)


class _Bands:
    """The bright bands of one window (components above half its bright level).

    Per band ``k``: ``top``, ``bottom``, ``left``, ``right`` (window px), ``touch``
    (reaches the image border) and ``mom[k]`` (Kasa moments of its valid edge
    points). Per edge point (two per line, left then right): ``px``, ``py`` (px),
    ``ok``, ``slope`` (rim steepness, fraction of the line level per px), ``amp`` (line
    level above background) and ``band``.
    """

    __slots__ = ("top", "bottom", "left", "right", "touch", "mom", "px", "py", "ok", "slope", "amp", "band", "n")


def _line_runs(binary):
    """Bright runs line by line: (rows, labels, first, last, pixels) arrays, one entry per
    (component, line), sorted by component then line; None when nothing is set, or when
    there are more than :data:`MAX_BANDS` components (texture, not LEDs).

    Components are ``cv2.connectedComponents`` labels (8-connectivity); a run spans a
    component's first to last pixel on the line.
    """
    H, W = binary.shape
    pts = cv2.findNonZero(binary)
    if pts is None:
        return None
    pts = pts.reshape(-1, 2)
    xs, ys = pts[:, 0], pts[:, 1]
    # Pixel runs (consecutive pixels of a line), then their components: a line holds
    # one run per component, except where noise breaks a band's edge (exposure ramps).
    brk = np.flatnonzero((xs[1:] - xs[:-1] != 1) | (ys[1:] != ys[:-1])) + 1
    starts = np.concatenate(([0], brk))
    ends = np.concatenate((brk, [xs.size])) - 1
    ry, rx0, rx1 = ys[starts], xs[starts], xs[ends]
    rn = ends - starts + 1
    # Components of the set pixels' bounding box only (an LED covers a fraction of
    # its window).
    bx, by, bw, bh = cv2.boundingRect(pts)
    n_lab, lab = cv2.connectedComponentsWithAlgorithm(np.ascontiguousarray(binary[by:by + bh, bx:bx + bw]), 8,
                                                      cv2.CV_32S, cv2.CCL_SPAGHETTI)
    if n_lab - 1 > MAX_BANDS:
        return None
    key = lab.ravel().take((ry - by) * bw + (rx0 - bx)).astype(np.int64) * H + ry
    d = key[1:] - key[:-1]
    if d.size and not (d > 0).all():
        if (d < 0).any():
            # Components sharing lines: sort by (label, line), keeping the raster
            # order within each (one LED per line needs no sort).
            order = np.argsort(key, kind="stable")
            key, rx0, rx1, rn = key[order], rx0[order], rx1[order], rn[order]
            d = key[1:] - key[:-1]
        # Several runs of one component on a line: first to last pixel, all pixels.
        g = np.concatenate(([0], np.flatnonzero(d) + 1))
        key = key[g]
        rx0 = np.minimum.reduceat(rx0, g)
        rx1 = np.maximum.reduceat(rx1, g)
        rn = np.add.reduceat(rn, g)
    return key % H, key // H, rx0.astype(np.intp), rx1.astype(np.intp), rn


def _bands(roi, S, bg, runs, edge_valid, origin, d_max=math.inf):
    """Sub-pixel chord ends of every component's runs (:func:`_line_runs`), line by line, in one pass.

    Parameters
    ----------
    roi : (h, w) float32
        The window (rolling frame).
    S : (h + 1, w + 1) float64
        ``cv2.integral`` of ``roi`` (line sums are differences of it).
    bg : float
        Background level of the window.
    runs : tuple of arrays
        From :func:`_line_runs`.
    edge_valid : (bool, bool)
        False where the window's left / right side is the image border (a crossing
        found there is the border, not the LED's rim).
    origin : (float, float)
        Point (x, y) the moments are taken about (keeps them well conditioned).
    d_max : float
        Largest disc diameter (px).

    Returns
    -------
    _Bands or None
    """
    H, W = roi.shape
    rows, labs, jl, jr, cnt = runs
    n = rows.size
    chg = np.empty(n, bool)
    chg[0] = True
    np.not_equal(labs[1:], labs[:-1], out=chg[1:])
    lb = np.flatnonzero(chg)
    le = np.empty_like(lb)
    le[:-1] = lb[1:] - 1
    le[-1] = n - 1
    # Drop specks (noise, hot pixels): fewer than 3 pixels or 2 columns. A band of a
    # disc (one bright stripe across it, or the whole disc) also fills at least 40 %
    # of its box and is no larger than the largest disc: texture and lit surfaces are
    # left to the envelope path. (Few bands: plain Python.)
    lo_l = np.minimum.reduceat(jl, lb).tolist()
    hi_l = np.maximum.reduceat(jr, lb).tolist()
    top_l, bot_l = rows[lb].tolist(), rows[le].tolist()
    good = [a >= 3 and h > lo and a >= 0.4 * (h - lo + 1) * (b - t + 1) and h - lo + 1 <= d_max + 4
            and b - t + 1 <= d_max + 4
            for a, lo, h, t, b in zip(np.add.reduceat(cnt, lb).tolist(), lo_l, hi_l, top_l, bot_l)]
    if not all(good):
        keep = np.repeat(np.array(good), le - lb + 1)
        rows, jl, jr = rows[keep], jl[keep], jr[keep]
        n = rows.size
        if n == 0:
            return None
        lens = (le - lb + 1)[np.array(good)]
        le = np.cumsum(lens) - 1
        lb = le - lens + 1
        sel = [i for i, g in enumerate(good) if g]
        lo_l, hi_l = [lo_l[i] for i in sel], [hi_l[i] for i in sel]
        top_l, bot_l = [top_l[i] for i in sel], [bot_l[i] for i in sel]
    n_int = jr - jl - 1
    # Line level: mean of the chord interior (the end pixels are only partly covered).
    a_, e_ = np.minimum(jl + 1, W), np.maximum(jr, 1)
    Sf, i0 = S.ravel(), rows * (W + 1)
    i1 = i0 + (W + 1)
    lev = (Sf.take(i1 + e_) - Sf.take(i1 + a_) - Sf.take(i0 + e_) + Sf.take(i0 + a_)) / np.maximum(n_int, 1)
    # Interleaved per line: left end, right end.
    a2 = np.empty(2 * n)
    a2[0::2] = lev
    a2[0::2] -= bg
    a2[0::2] *= n_int >= 1
    a2[1::2] = a2[0::2]
    # Both ends of every line at once, walking outwards to the first pixel under the
    # line's own half level: short or blurred lines sit below the band threshold, so
    # it can lie a few pixels out.
    cols = np.empty((n, 2, _STEPS.size), np.intp)
    np.subtract(jl[:, None], _STEPS, out=cols[:, 0])
    np.add(jr[:, None], _STEPS, out=cols[:, 1])
    cols = cols.reshape(2 * n, -1)
    cl = np.minimum(np.maximum(cols, 0), W - 1)
    r2 = np.empty(2 * n, np.intp)
    r2[0::2] = rows
    r2[1::2] = rows
    thr = bg + 0.5 * a2
    vals = roi.ravel().take(cl + (r2 * W)[:, None])
    below = vals < thr[:, None]
    inside = cols == cl
    below |= ~inside
    k = np.argmax(below, axis=1)
    ii = np.arange(2 * n)
    vo, vi = vals[ii, k], vals[ii, k - 1]
    co = cols[ii, k]
    # Valid: a real crossing inside the window (there, ``below`` means under the
    # line's half level), not at the image border.
    ok = (k >= 1) & inside[ii, k] & (a2 > 0)
    if not edge_valid[0]:
        ok[0::2] &= co[0::2] > 0
    if not edge_valid[1]:
        ok[1::2] &= co[1::2] < W - 1
    den = np.where(ok, vi - vo, 1.0)
    frac = (thr - vo) / den
    frac *= ok
    frac[1::2] *= -1.0   # left ends step back in (+x) from the outside pixel, right ends in -x
    x = co + frac
    B = _Bands()
    B.n = lb.size
    B.px, B.py, B.ok, B.amp = x, r2.astype(float), ok, a2
    B.slope = den / np.maximum(a2, 1e-12)
    band_of_line = np.zeros(n, np.intp)
    band_of_line[lb[1:]] = 1
    np.cumsum(band_of_line, out=band_of_line)
    B.band = np.empty(2 * n, np.intp)
    B.band[0::2] = band_of_line
    B.band[1::2] = band_of_line
    B.top, B.bottom, B.left, B.right = top_l, bot_l, lo_l, hi_l
    B.touch = [bool((not edge_valid[0] and l_ <= 0) or (not edge_valid[1] and h_ >= W - 1))
               for l_, h_ in zip(lo_l, hi_l)]
    # Kasa moments of the valid points, per band, about ``origin``.
    T = np.empty((10, x.size))
    w, u, v, z = T[0], T[1], T[2], T[8]
    np.copyto(w, ok)
    np.subtract(x, origin[0], out=u)
    u *= w
    np.subtract(B.py, origin[1], out=v)
    v *= w
    np.multiply(u, u, out=T[3])
    np.multiply(v, v, out=T[4])
    np.add(T[3], T[4], out=z)
    np.multiply(u, v, out=T[5])
    np.multiply(z, u, out=T[6])
    np.multiply(z, v, out=T[7])
    np.multiply(z, z, out=T[9])
    B.mom = np.add.reduceat(T, 2 * lb, axis=1).T.tolist()
    return B


# ------------------------------------------------------------------ one window


def _group_bands(B, max_groups: int = 32, budget=None):
    """Join the bright bands of each LED (module docstring, step 3).

    Returns
    -------
    list of band-index lists
        Empty when the bands form more than ``max_groups`` groups: a textured, lit
        surface, not LEDs (the envelope path still looks at the window). Each ellipse
        tried for a union asks ``budget`` for :data:`ELLIPSE_COST`; refused, the union
        is not made.
    """
    order = sorted(range(B.n), key=lambda i: (B.top[i], B.left[i]))
    groups: list[dict] = []
    for i in order:
        if len(groups) > max_groups:
            return []
        placed = False
        # Groups reaching furthest down first: the band just above is the likeliest partner.
        for g in sorted(groups, key=lambda g: -g["bottom"]):
            if B.right[i] < g["left"] or B.left[i] > g["right"]:
                continue
            mom = [a + b for a, b in zip(g["mom"], B.mom[i])]
            cx, cy, r, rms = _kasa(mom)
            if not math.isfinite(r):
                continue
            # Edge noise is ~0.1 px; a wrong union misses by pixels.
            tol = max(0.5, 0.012 * r, 2.5 * g["rms"])
            half_w = r
            if rms > tol:
                # A tilted camera sees an ellipse, which a circle misses by pixels too.
                el = _group_ellipse(B, g["bands"] + [i], budget)
                if el is None or el[5] > tol:
                    continue
                rms, half_w = el[5], _ellipse_extent(el[0], el[1], el[2])[0]
            widest = max(g["widest"], B.right[i] - B.left[i] + 1)
            if 2 * half_w < widest - 2.0:
                continue
            gap = max(B.top[i] - g["bottom"] - 1, 0)
            if max(g["gmax"], gap) > min(2 * r, MAX_DARK_GAP):
                continue
            # Positive gaps so far (dark stripes): count, shortest, longest.
            n_gp = g["n_gp"] + (gap > 0)
            gmin = min(g["gmin"], gap) if gap > 0 else g["gmin"]
            gmax = max(g["gmax"], gap)
            if n_gp >= 2 and gmax - gmin > max(3.0, 0.15 * gmax):
                continue  # the dark stripes of one LED repeat with its period: equal lengths
            g["bands"].append(i)
            g.update(mom=mom, widest=widest, n_gp=n_gp, gmin=gmin, gmax=gmax,
                     left=min(g["left"], B.left[i]), right=max(g["right"], B.right[i]),
                     bottom=max(g["bottom"], B.bottom[i]), rms=rms if len(g["bands"]) >= 3 else 0.0)
            placed = True
            break
        if not placed:
            groups.append({"bands": [i], "mom": list(B.mom[i]), "widest": B.right[i] - B.left[i] + 1,
                           "n_gp": 0, "gmin": math.inf, "gmax": 0, "left": B.left[i], "right": B.right[i],
                           "bottom": B.bottom[i], "rms": 0.0})
    return [g["bands"] for g in groups]


def _group_ellipse(B, idx, budget=None):
    """Ellipse through the valid edge points of bands ``idx``; None unless plausible (or
    ``budget`` refuses :data:`ELLIPSE_COST`)."""
    lut = np.zeros(B.n, bool)
    lut[idx] = True
    sel = B.ok & lut[B.band]
    if sel.sum() < 12 or (budget is not None and not budget.take(ELLIPSE_COST)):
        return None
    el = _fit_ellipse(B.px[sel], B.py[sel])
    # A disc tilted by up to ~60 degrees; flatter conics are chance fits.
    if el is None or el[4] < 0.5 * el[3]:
        return None
    return el


def _stripe_fit(p: np.ndarray, rows: np.ndarray):
    """Period, bright width, edge count and the period's standard error from an on-fraction profile.

    Parameters
    ----------
    p : array
        On-fraction per line (bright plateau = 1) on ``rows`` (line indices).

    Returns
    -------
    period, width : float
        Stripe period and bright width at half level (lines); nan when not measurable.
    n_edges : int
        Number of half-level crossings inside the disc.
    period_se : float
        Standard error of the period (lines) from the residuals of the edge-time fit
        (``s^2 (X^T X)^-1`` with ``s`` the residual standard deviation, at least 0.01
        line, or 0.1 line when three edges leave no residual); inf when not fitted.
    rise : float
        Line (in ``rows`` units) of a fitted rising edge; nan when not measured.
    """
    s = p - 0.5
    cross = s[:-1] * s[1:] < 0
    if rows[-1] - rows[0] != rows.size - 1:
        cross &= rows[1:] - rows[:-1] == 1
    idx = np.flatnonzero(cross)
    ne = int(idx.size)
    if ne < 3:
        return math.nan, math.nan, ne, math.inf, math.nan
    s0, s1 = s[idx], s[idx + 1]
    # A few edges: the normal equations in plain Python.
    t = (rows[idx] + s0 / (s0 - s1)).tolist()
    rising = (s1 > 0).tolist()
    # Index edges by PWM period: rising edge k at a + k P, the falling edge after it
    # at a + k P + W (a falling edge before the first rising one has k = -1).
    k, c = [], -1.0
    for up in rising:
        c += up
        k.append(c)
    fall = [0.0 if up else 1.0 for up in rising]
    nf = sum(fall)
    if nf == 0 or nf == ne:
        km, tm = 0.5 * (ne - 1), sum(t) / ne
        kc = [i - km for i in range(ne)]
        skk = sum(v * v for v in kc)
        P = sum(a * (b - tm) for a, b in zip(kc, t)) / skk
        ssr = sum((b - tm - P * a) ** 2 for a, b in zip(kc, t))
        se = max(math.sqrt(ssr / (ne - 2)), 0.01) / math.sqrt(skk)
        rise = t[0] if rising[0] else math.nan
        return (P if P > 1.0 else math.nan), math.nan, ne, (se if P > 1.0 else math.inf), rise
    # Normal equations of t = a + P k + W fall.
    sk, skk = sum(k), sum(v * v for v in k)
    skf = sum(a * b for a, b in zip(k, fall))
    sol = _solve3(float(ne), sk, nf, skk, skf, nf, sum(t), sum(a * b for a, b in zip(k, t)),
                  sum(a * b for a, b in zip(fall, t)))
    if sol is None:
        return math.nan, math.nan, ne, math.inf, math.nan
    a0, P, Wd = sol
    ssr = sum((a0 + P * a + Wd * f - b) ** 2 for a, f, b in zip(k, fall, t))
    if not (P > 1.0 and 0.0 < Wd < P) or math.sqrt(ssr / ne) > max(0.75, 0.1 * P):
        return math.nan, math.nan, ne, math.inf, math.nan
    se = math.inf
    col = _solve3(float(ne), sk, nf, skk, skf, nf, 0.0, 1.0, 0.0)   # column of (X^T X)^-1
    if col is not None and col[1] > 0:
        # Edge-time noise from the residuals; with three edges (no residual degrees
        # of freedom) a prior of 0.1 line, the scatter of half-level crossings of a
        # sharp, exposure-blurred edge interpolated between lines.
        s_edge = max(math.sqrt(ssr / (ne - 3)), 0.01) if ne > 3 else 0.1
        se = s_edge * math.sqrt(col[1])
    return P, Wd, ne, se, float(a0)


def _refine_circle(x, y, cx, cy, r, iters=1):
    """Geometric Gauss-Newton steps from a Kasa circle.

    Returns
    -------
    cx, cy, r, rms, gain : float
        Circle and rms residual (px); ``gain`` = sqrt(tr of the centre block of
        (J^T J)^-1): the centre's standard error is ``gain`` times the edge noise.
        Short arcs (a disc mostly hidden in a dark stripe) have a large gain.
    """
    n = float(x.size)
    gain = math.inf
    J = np.empty((3, x.size))
    J[2] = 1.0
    for it in range(iters + 1):
        du, dv = x - cx, y - cy
        d = np.hypot(du, dv)
        if d.min() < 1e-9:
            break
        np.divide(du, d, out=J[0])
        np.divide(dv, d, out=J[1])
        res = d - r
        (a11, a12, sa), (_, a22, sb), _ = (J @ J.T).tolist()
        if it == iters:
            c11, c22 = a22 * n - sb * sb, a11 * n - sa * sa
            det = a11 * c11 + a12 * (sa * sb - a12 * n) + sa * (a12 * sb - sa * a22)
            if det > 0:
                gain = math.sqrt(max(c11 + c22, 0.0) / det)
            return float(cx), float(cy), float(r), math.sqrt(float(res @ res) / n), gain
        b1, b2, b3 = (J @ res).tolist()
        step = _solve3(a11, a12, sa, a22, sb, n, b1, b2, b3)
        if step is None:
            break
        cx, cy, r = cx + step[0], cy + step[1], r + step[2]
    res = np.hypot(x - cx, y - cy) - r
    return float(cx), float(cy), float(r), math.sqrt(float(res @ res) / n), gain


def measure(B, idx, roi, S, bg, origin, box, img_shape, d_min, d_max):
    """Disc fit and stripe features of one group of bands; None when it is no LED."""
    if len(idx) == B.n:
        sel = B.ok     # one LED in the window: all its bands
    else:
        lut = np.zeros(B.n, bool)
        lut[idx] = True
        sel = B.ok & lut[B.band]
    x, y = B.px[sel], B.py[sel]
    if x.size < 4:
        return None
    # Rim width (px, ~1.5 for a sharp antialiased disc, ~2.5 sigma under Gaussian
    # optical blur): a reflection or a lit wall ramps over much of its radius.
    sl = B.slope[sel]
    edge_w = 1.0 / max(float(np.partition(sl, sl.size // 2)[sl.size // 2]), 1e-6)
    H, W = roi.shape
    top, bottom = min(B.top[i] for i in idx), max(B.bottom[i] for i in idx)
    left, right = min(B.left[i] for i in idx), max(B.right[i] for i in idx)
    widest = max(B.right[i] - B.left[i] + 1 for i in idx)
    span = bottom - top + 1
    mom = [sum(c) for c in zip(*(B.mom[i] for i in idx))]
    cx, cy, r, rms = _kasa(mom)
    fitted = not (not math.isfinite(r) or span < 3 or r > 2.0 * widest + 4)
    if not fitted:
        # One thin band does not fix the curvature: take its widest chord as the
        # diameter through its middle, and say so in the confidence.
        cx, cy, r = 0.5 * (left + right), 0.5 * (top + bottom), 0.5 * widest
        rms, gain, geom_q = 0.0, math.inf, 0.2
    else:
        iters = 1
        if edge_w > _BLURRED:
            # Optical blur along the rolling axis mixes each line with its neighbours,
            # so lines on a stripe's ramp see the chords of the brighter lines next to
            # them: fit the lines near full level when there are enough of them.
            amp = B.amp[sel]
            strong = amp >= 0.9 * float(amp.max())
            if strong.sum() >= max(8, 0.5 * x.size):
                x, y, iters = x[strong], y[strong], 2
        cx, cy, r, rms, gain = _refine_circle(x, y, cx + origin[0], cy + origin[1], r, iters=iters)
        if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(rms) and r > 0):
            return None
    shape = ("circle", cx, cy, r)
    a_ax = b_ax = ext_c = ext_r = r
    if fitted and rms > 0.12 and x.size >= 12 and span >= 0.5 * r:
        # A tilted camera sees an ellipse; take it only when it clearly fits better.
        el = _fit_ellipse(x, y)
        if el is not None:
            conic, ecx, ecy, ea, eb, erms = el
            if (erms < 0.6 * rms and eb > 0.5 * ea and abs(ecx - cx) < 0.5 * r and abs(ecy - cy) < 0.5 * r
                    and 0.5 * r < math.sqrt(ea * eb) < 2 * r):
                shape = ("ellipse", conic)
                cx, cy, a_ax, b_ax, rms = ecx, ecy, ea, eb, erms
                r = math.sqrt(ea * eb)
                ext_c, ext_r = _ellipse_extent(conic, cx, cy)
    if fitted:
        # Centre standard error from the fit's geometry (the circle's, for an ellipse
        # too): edge noise of at least 0.05 px, plus a bias that grows with the blur.
        # A short arc (most of the disc in a dark stripe) magnifies both.
        centre_se = gain * max(rms, 0.05 + 0.05 * max(edge_w - _BLURRED, 0.0))
        geom_q = 1.0 / (1.0 + (centre_se / 0.25) ** 2)
    if not (d_min <= 2 * r <= d_max) or not (-r < cx < W + r and -r < cy < H + r):
        return None

    if edge_w > max(6.0, 0.35 * r):
        return None  # a specular reflection, or a wall lit (and striped) by an LED
    sharp_lim = max(3.0, 0.2 * r)
    sharp_q = 1.0 if edge_w <= sharp_lim else (sharp_lim / edge_w) ** 2

    # On-fraction profile across the disc: mean of the pixels wholly inside the disc
    # on each line. Near the top and bottom the rim is nearly parallel to the lines
    # and cuts through the pixels, so take the narrower chord of the line's two
    # borders (v -/+ 0.5) and stay a pixel inside it (also clears optical blur).
    prow = np.arange(max(int(math.ceil(cy - ext_r)), 0), min(int(math.floor(cy + ext_r)), H - 1) + 1)
    if shape[0] == "circle":
        # The narrower chord is the one on the border farther from the centre.
        dy = np.abs(prow - cy)
        dy += 0.5
        h = r * r - dy * dy
        np.sqrt(np.maximum(h, 0.0, out=h), out=h)   # 0 outside the disc: fails n >= 2
        a = np.ceil((cx - h) + 1.0)
        e = np.floor((cx + h) - 1.0) + 1.0
    else:
        npr = prow.size
        xl, xr = _chords(shape, np.concatenate((prow - 0.5, prow + 0.5)))
        # nan (line outside the disc) propagates through and fails the n >= 2 test.
        a = np.ceil(np.maximum(xl[:npr], xl[npr:]) + 1.0)
        e = np.floor(np.minimum(xr[:npr], xr[npr:]) - 1.0) + 1.0
    a = np.minimum(np.maximum(a, 0.0), W)
    e = np.minimum(np.maximum(e, 0.0), W)
    n = e - a
    valid = n >= 2
    if valid.all():
        vr, av, ev, nv = prow, a.astype(np.intp), e.astype(np.intp), n
    elif not valid.any():
        return None
    else:
        vr, av, ev, nv = prow[valid], a[valid].astype(np.intp), e[valid].astype(np.intp), n[valid]
    Sf, i0, i1 = S.ravel(), vr * (W + 1), (vr + 1) * (W + 1)
    lev = (Sf.take(i1 + ev) - Sf.take(i1 + av) - Sf.take(i0 + ev) + Sf.take(i0 + av)) / nv - bg
    peak = float(lev.max())
    if peak <= 0:
        return None
    hi = lev[lev > 0.5 * peak]
    plateau = float(np.partition(hi, int(0.8 * (hi.size - 1)))[int(0.8 * (hi.size - 1))])
    vp = lev / plateau
    P, Wd, n_edges, P_se, rise = _stripe_fit(vp, vr)
    # Bright stripes: runs of lines covered by the group's bands (caps included).
    spans = sorted((B.top[i], B.bottom[i]) for i in idx)
    n_bright, end = 0, -10
    for t0, t1 in spans:
        if t0 > end + 1:
            n_bright += 1
        end = max(end, t1)
    duty = Wd / P if math.isfinite(Wd) else float(np.count_nonzero(vp > 0.5)) / vp.size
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
    fit_q = 1.0 / (1.0 + (rms / max(0.5, 0.02 * r)) ** 2)
    pts_q = 1.0 if x.size >= 8 else 0.6
    quality = fit_q * sharp_q * pts_q * geom_q
    conf = base * quality
    # How disc-like the rim itself is (residual, sharpness), whatever the arc's length.
    rim_q = fit_q * sharp_q

    r0, c0 = box
    Hi, Wi = img_shape
    gcx, gcy = cx + c0, cy + r0
    touch = any(B.touch[i] for i in idx) or (r0 == 0 and top == 0) or (r0 + H == Hi and bottom == H - 1)
    # The disc itself may run off the image where its rim lies in a dark stripe.
    touch = bool(touch or gcx - ext_c < -1.0 or gcx + ext_c > Wi or gcy - ext_r < -1.0 or gcy + ext_r > Hi)
    if touch:
        conf *= 0.5
    return {"c": gcx, "r_": gcy, "ext_c": ext_c, "ext_r": ext_r, "area": math.pi * a_ax * b_ax,
            "stripes": n_bright, "duty": min(max(duty, 0.0), 1.0), "period": float(P),
            "conf": min(max(conf, 0.0), 1.0), "touch": touch, "radius": float(r),
            "quality": float(quality), "rim_quality": float(rim_q), "level": plateau, "bg": float(bg), "period_se": float(P_se) if P > 0 else math.inf,
            "n_edges": n_edges, "striped": bool(striped), "profile": (lev, nv, vr + r0), "rise": rise + r0,
            "edge_w": float(edge_w), "method": "disc"}


def analyse_window(roi, box, img_shape, floor, d_min, d_max, bg, S=None, peak=None, budget=None, info=None):
    """All sharp discs in one candidate window ``roi`` (float32, rolling frame) at ``box`` (r0, c0).

    ``S``, ``cv2.integral`` of the window (any exact depth), and ``peak``, its maximum,
    are computed when not given. ``budget`` (an object with ``take(cost) -> bool``,
    :class:`vlp_sim.vlp.detection.WorkBudget`) is asked for :data:`DISC_COST` before each
    group of bands is measured; when it refuses, the window's analysis stops there.
    ``info`` (a dict) receives ``rest_peak``: the brightest pixel outside the discs
    found (and their blurred rims), when every band became part of a disc, else None
    (then the caller has to look for itself). Returns the discs (``measure`` dicts).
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
    if info is not None:
        info["rest_peak"] = None
    for _ in range(3):
        if free is not None:
            peak = cv2.minMaxLoc(roi, free)[1]
        elif peak is None:
            peak = float(roi.max())
        # (A 1 x 5 mean below never exceeds the maximum: these two tests hold for it too.)
        if peak - bg <= floor or (first is not None and peak - bg < _PEEL_FRACTION * first):
            if info is not None and clean and free is not None:
                info["rest_peak"] = float(peak)
            break
        binary = (roi > bg + 0.5 * (peak - bg)).view(np.uint8)
        if free is not None:
            binary = binary & free
        if peak - bg > floor and cv2.countNonZero(binary) < 6:
            # A few hot pixels set the maximum; along a line the LED is uniform, so a
            # 1 x 5 mean finds its level without smearing the stripes.
            sm = cv2.blur(roi, (5, 1)) if W >= 5 else roi
            peak = float(sm.max()) if free is None else cv2.minMaxLoc(sm, free)[1]
            binary = (roi > bg + 0.5 * (peak - bg)).view(np.uint8)
            if free is not None:
                binary = binary & free
        if peak - bg <= floor:
            break
        if first is None:
            first = peak - bg
        elif peak - bg < _PEEL_FRACTION * first:
            # What is left is light the LEDs throw on walls next to them (up to ~10 %
            # of their level), not another LED.
            break
        runs = _line_runs(binary)
        if runs is None:
            break
        free = 1 - binary if free is None else free & (1 - binary)
        if int(runs[4].sum()) < 3:
            clean = False
            continue
        B = _bands(roi, S, bg, runs, edge_valid, origin, d_max)
        if B is None:
            clean = False
            continue
        if B.n != int(np.count_nonzero(runs[1][1:] != runs[1][:-1])) + 1:
            clean = False   # specks dropped: bright pixels no disc will explain
        groups = _group_bands(B, budget=budget)
        if sum(len(g) for g in groups) != B.n:
            clean = False
        for idx in groups:
            if budget is not None and not budget.take(DISC_COST):
                return out
            m = measure(B, idx, roi, S, bg, origin, (r0, c0), img_shape, d_min, d_max)
            if m is None:
                clean = False
                continue
            out.append(m)
            # Blank the found disc (and its blurred rim) before looking for dimmer LEDs.
            rad = max(m["ext_r"], m["ext_c"]) + 3
            centre = (int(round((m["c"] - c0) * 16)), int(round((m["r_"] - r0) * 16)))
            cv2.circle(free, centre, int(round(rad * 16)), 0, thickness=-1, shift=4)
    return out


# -------------------------------------------------------------------- candidates


def merge_boxes(boxes, max_gap):
    """Union of boxes (r0, r1, c0, c1) that overlap across the lines and lie within ``max_gap`` lines."""
    boxes = [list(b) for b in boxes]
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        out = []
        for b in sorted(boxes):
            for m in out:
                if b[2] < m[3] and m[2] < b[3] and max(b[0] - m[1], m[0] - b[1]) <= max_gap:
                    m[0], m[1], m[2], m[3] = min(m[0], b[0]), max(m[1], b[1]), min(m[2], b[2]), max(m[3], b[3])
                    merged = True
                    break
            else:
                out.append(b)
        boxes = out
    return [tuple(int(v) for v in b) for b in boxes]
