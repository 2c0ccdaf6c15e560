"""The compiled kernels of the detector against plain NumPy / OpenCV references.

The kernels (vlp/disc_kernels.py, vlp/profile_kernels.py) replaced NumPy code that
did the same arithmetic; these references are that arithmetic written the obvious
way, and the kernels must agree with them exactly (or to rounding where summation
order differs).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vlp_sim.vlp import disc_kernels, profile_kernels, stripes
from vlp_sim.vlp.candidates import Frame


@pytest.mark.parametrize("shape", [(1536, 2048), (1537, 2051), (101, 77, 3), (9, 8)])
def test_reduced_copy_is_the_area_average(shape):
    # 8-bit frames are halved with INTER_LINEAR, which must equal INTER_AREA bit for bit.
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    a = img
    for _ in range(3):
        h, w = a.shape[0] // 2, a.shape[1] // 2
        a = cv2.resize(a[:2 * h, :2 * w], (w, h), interpolation=cv2.INTER_AREA)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    assert np.array_equal(Frame(img).reduced(8), a)


def _line_runs_reference(binary):
    """(line, label, first, last, count) per (component, line), by (label, line)."""
    n, lab = cv2.connectedComponents(binary, connectivity=8)
    out = []
    for k in range(1, n):
        for y in np.flatnonzero((lab == k).any(1)):
            xs = np.flatnonzero(lab[y] == k)
            out.append((y, k, xs[0], xs[-1], xs.size))
    return np.array(sorted(out, key=lambda t: (t[1], t[0])), np.int64).T


@pytest.mark.parametrize("seed", range(5))
def test_line_runs_match_connected_components(seed):
    rng = np.random.default_rng(seed)
    binary = (cv2.blur(rng.random((60, 80)).astype(np.float32), (5, 5)) > 0.55).astype(np.uint8)
    pts = cv2.findNonZero(binary).reshape(-1, 2)
    bx, by, bw, bh = cv2.boundingRect(pts)
    _, lab = cv2.connectedComponents(np.ascontiguousarray(binary[by:by + bh, bx:bx + bw]), connectivity=8)
    got = disc_kernels.line_runs(pts, lab.astype(np.int32).ravel(), bx, by, bw, binary.shape[0])
    assert np.array_equal(got, _line_runs_reference(binary))


def test_circle_fits_recover_a_circle():
    t = np.linspace(0, 2 * math.pi, 50, endpoint=False)
    x, y = 12.3 + 7.5 * np.cos(t), -4.1 + 7.5 * np.sin(t)
    z = x * x + y * y
    m = np.array([x.size, x.sum(), y.sum(), (x * x).sum(), (y * y).sum(), (x * y).sum(), (z * x).sum(),
                  (z * y).sum(), z.sum(), (z * z).sum()])
    cx, cy, r, rms = disc_kernels.kasa(m)
    assert (cx, cy, r) == pytest.approx((12.3, -4.1, 7.5), abs=1e-9) and rms < 1e-6
    cx, cy, r, rms, gain = disc_kernels.refine_circle(x, y, 12.0, -4.0, 7.0, 2)
    assert (cx, cy, r) == pytest.approx((12.3, -4.1, 7.5), abs=1e-9) and rms < 1e-9
    assert gain == pytest.approx(math.sqrt(4.0 / x.size), rel=1e-6)   # sqrt(tr) of (J^T J)^-1's centre block


def _envelope_reference(p, period):
    """The stripe envelope in NumPy (before the quarter-period smoothing)."""
    n = p.size
    logp, flat = stripes._envelope_prep(p)   # log profile and ramp-free samples: NumPy already
    size = max(int(int(period) + 1) | 1, 1)
    mm = cv2.dilate(p.reshape(-1, 1), np.ones((size, 1), np.uint8)).ravel() if size > 1 else p
    bright = p > 0.3 * mm
    U = p
    for _ in range(2):
        idx = np.flatnonzero(bright)
        if idx.size == 0:
            break
        new_run = np.r_[True, idx[1:] != idx[:-1] + 1]
        starts = np.flatnonzero(new_run)
        run_of = np.cumsum(new_run) - 1
        pv = p[idx]
        rm = np.maximum.reduceat(pv, starts)[run_of]
        good = flat[idx] & (pv >= 0.5 * rm)
        knots = idx[np.where(np.maximum.reduceat(good, starts)[run_of], good, pv >= rm)]
        U = np.exp(np.interp(np.arange(n), knots, logp[knots])).astype(np.float32)
        bright = p > 0.5 * U
    return U, logp, flat, size


@pytest.mark.parametrize("seed", range(20))
def test_envelope_kernel_is_numpys(seed):
    rng = np.random.default_rng(seed)
    n, P = int(rng.integers(8, 1500)), float(rng.uniform(2.2, 120))
    x = np.arange(n)
    p = (np.exp(-((x - n / 2) / (n / 3)) ** 2) * (((x + rng.uniform(0, P)) % P) < 0.5 * P) * 150
         + rng.normal(0, 2, n)).astype(np.float32)
    ref, logp, flat, size = _envelope_reference(p, P)
    assert np.array_equal(profile_kernels.envelope_tops(p, size, logp, flat), ref)
    # And the normalised profile: float32 arithmetic as NumPy's with a Python-float floor.
    npx = rng.uniform(1, 200, n).astype(np.float32)
    U = stripes.upper_envelope(p, P)
    floor = 1e-3 * float(p.max())
    ok = U > floor
    q = np.where(ok, p / np.maximum(U, floor), 0.0).astype(np.float64)
    wt = np.where(ok, np.sqrt(npx * U / (U + 0.1 * float(U.max()))), 0.0).astype(np.float64)
    got_q, got_wt = profile_kernels.normalised_profile(p, U, npx, floor)
    assert np.array_equal(got_q, q) and np.array_equal(got_wt, wt / wt.max())
