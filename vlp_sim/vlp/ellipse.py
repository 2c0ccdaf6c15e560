"""Ellipses of the sharp-disc path: a direct least-squares fit and the bounding box.

A tilted camera images a round LED as an ellipse; :mod:`vlp_sim.vlp.disc` fits one
to a disc's chord ends where a circle misses them, and :mod:`vlp_sim.vlp.disc_kernels`
calls the fit (through Numba's object mode) when it joins the bands of a tilted LED.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["fit_ellipse", "fit_ellipse_flat", "ellipse_extent"]


def fit_ellipse(x: np.ndarray, y: np.ndarray):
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


def fit_ellipse_flat(x: np.ndarray, y: np.ndarray) -> tuple:
    """:func:`fit_ellipse` as 12 floats, for compiled callers: (1, A, B, C, D, E, F, cx, cy,
    a, b, rms), or (0, nan, ...) when it returns None."""
    el = fit_ellipse(x, y)
    if el is None:
        return (0.0,) + (math.nan,) * 11
    conic, cx, cy, a, b, rms = el
    return (1.0,) + tuple(float(v) for v in conic) + (cx, cy, a, b, rms)


def ellipse_extent(conic, cx, cy):
    """Half-widths (px) of an ellipse's bounding box along x and y."""
    A, B, C, D, E, F = conic
    F0 = A * cx * cx + B * cx * cy + C * cy * cy + D * cx + E * cy + F
    det = 4 * A * C - B * B
    return math.sqrt(max(-4 * C * F0 / det, 0.0)), math.sqrt(max(-4 * A * F0 / det, 0.0))
