"""Stripe period of one luminaire from its line profile, normalised by its brightness envelope.

A module of its own because it is the one place where a stripe period is estimated
from a profile, for every luminaire :mod:`vlp_sim.vlp.detection` finds (sharp renders
and real photos alike), and because it is tested on 1-D signals alone.

Model. A rolling-shutter sensor reads line ``r`` at time ``r T_row``, so the mean
level of a luminaire on line ``r`` is ``p(r) = E(r) w(r)``: ``w`` is the PWM
on-fraction of the line's exposure (periodic in ``r`` with the stripe period ``P``
lines) and ``E`` the luminaire's own brightness on that line, which real lamps do
not hold constant: a bulb's saturated core falls to a few per cent within tens of
lines, a diffuser vignettes, a camera's lens shades. Fitted as is, that fall-off
leaks into the period; so the profile is first divided by its envelope.

Method (:func:`measure_stripes`):

1. **Envelope.** ``U(r)`` (:func:`upper_envelope`) joins the tops of the bright
   stripes: the profile is cut into bright and dark runs, each bright run's samples
   off the exposure ramps (within a factor 1.4 of both neighbours) are knots, and
   the knots are joined geometrically (linearly in log: fall-offs are close to
   exponential or Gaussian) across the dark runs, then smoothed over a quarter
   period. ``q = p / U`` has its bright stripes at ~1 wherever they are on the
   luminaire, and a steady light at ~1 everywhere.
2. **Coarse period.** The envelope needs a period: guesses 1.6x apart over the
   searched range (or around a caller's ``period_guess``) each give an envelope and
   the periodogram peak of the weighted, mean-removed ``q`` within their own band
   (zero-padded FFT, parabolic interpolation); the peak holding the largest share of
   the power wins. The plain peak, not a harmonic sum: a PWM square wave's
   fundamental is never weaker than its harmonics.
3. **Fine period.** Weighted least squares of ``q(r) = b0 + b1 t + sum_h a_h cos(h w t)
   + b_h sin(h w t)`` (``t`` = line minus the profile's middle, ``w = 2 pi / P``, up to
   six harmonics, a quarter of the period's lines at most), by Gauss-Newton in all
   parameters from the coarse peak (the envelope redone at it). The trend term
   ``b1`` absorbs what the envelope leaves.
4. **Uncertainty.** ``period_std`` is the standard error of ``P`` from the fit's
   covariance, ``s^2 (J^T W J)^-1`` with ``s^2`` the weighted residual variance, times
   ``sqrt((1 + rho) / (1 - rho))`` where ``rho`` (>= 0) is the lag-1 autocorrelation of
   the residuals: neighbouring lines share optical blur, demosaicking and JPEG
   blocks, so the residuals are not independent and the plain formula would be
   optimistic. It is a statistical error: a systematic one (a camera's wrong row
   time, a lamp running off its nominal frequency) is not in it. On simulated
   profiles (tests/test_real_photos.py: flat, Gaussian, ramped and saturated
   envelopes) the rms of ``(P - P_true) / period_std`` is 0.7-1.4.
5. **Evidence** that the light is modulated: ``contrast`` (peak-to-peak of the fitted
   periodic part over one cycle, in units of the envelope: ~1 for a PWM LED whose
   dark stripes are dark, ~0 for a steady lamp), ``r2`` (fraction of the variance of
   ``q`` about its trend that the periodic part explains) and ``cycles`` (periods
   spanned by the profile).

Weights: line ``r`` counts with ``sqrt(n(r) U(r) / (U(r) + 0.1 U_max))``: shot noise
(the standard deviation of ``q`` goes as ``1 / sqrt(n U)`` for ``n`` pixels at level
``U``) for dim lines, flattened above a tenth of the peak, where a drive's timing
jitter and JPEG, not photons, limit a line's worth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import profile_kernels as kernels

__all__ = ["StripeFit", "measure_stripes", "upper_envelope"]

_TAU = 2.0 * math.pi


@dataclass(frozen=True)
class StripeFit:
    """Stripes measured on one profile.

    Attributes
    ----------
    period : float
        Stripe period (lines).
    period_std : float
        Standard error of ``period`` (lines), see the module docstring.
    contrast : float
        Peak-to-peak of the fitted periodic part over one cycle, in units of the
        envelope (0 = steady light, ~1 = dark stripes fully dark).
    r2 : float
        Fraction of the variance of the normalised profile about its trend explained
        by the periodic part, in [0, 1].
    cycles : float
        Number of periods spanned by the profile's weighted lines.
    duty : float
        Fraction of a cycle during which the fitted waveform is above the midpoint of
        its own minimum and maximum (blur-free only for long periods).
    phase : float
        A line (in the profile's coordinates) where the fitted waveform rises through
        its midpoint.
    rms : float
        Weighted rms residual of the fit (envelope units).
    """

    period: float
    period_std: float
    contrast: float
    r2: float
    cycles: float
    duty: float
    phase: float
    rms: float


def upper_envelope(p: np.ndarray, period: float) -> np.ndarray:
    """Upper envelope of a striped profile: interpolation between its bright stripes' tops.

    The profile is cut into bright and dark runs (first against 0.3 of its moving
    maximum over two periods, then against half of the envelope found so far). The
    envelope's knots are the samples of each bright run that lie off the exposure
    ramps (within a factor 1.4 of both neighbours), or the run's maximum when none
    does; they are joined geometrically (linearly in log) across the dark runs.
    Taking every sample of a stripe's top, not only its maximum, lets the envelope
    follow a fall-off through a long bright stripe.

    Parameters
    ----------
    p : (n,) float32
        Profile (any units, background removed).
    period : float
        Stripe period (samples), or a guess of it.

    Returns
    -------
    (n,) float32
    """
    p = np.ascontiguousarray(p, np.float32)
    return _upper_envelope(p, period, _envelope_prep(p))


def _envelope_prep(p: np.ndarray) -> tuple:
    """The period-independent part of :func:`upper_envelope`: (log profile,
    samples off the exposure ramps), computed once per profile for all its periods."""
    n = p.size
    pk = float(p.max())
    logp = np.log(np.maximum(p, 1e-4 * pk) if pk > 0 else np.full(n, 1e-30, np.float32))
    # Samples off the exposure ramps: within a factor 1.4 of both neighbours.
    d = np.abs(np.diff(logp))
    flat = np.ones(n, bool)
    flat[1:] &= d < math.log(1.4)
    flat[:-1] &= d < math.log(1.4)
    return logp, flat


def _envelope_key(n: int, period: float) -> tuple:
    """What :func:`upper_envelope` of an ``n``-sample profile depends on in ``period``:
    the moving-maximum length and the smoothing length (1 when it does not smooth)."""
    k = int(0.25 * period) | 1
    return max(int(int(period) + 1) | 1, 1), (k if k > 1 and n > k else 1)


def _upper_envelope(p: np.ndarray, period: float, prep: tuple) -> np.ndarray:
    n = p.size
    logp, flat = prep
    # Moving maximum over a period (odd length), as cv2.dilate of the profile would.
    U = kernels.envelope_tops(p, max(int(int(period) + 1) | 1, 1), logp, flat)
    # Smooth over a quarter period: the knots carry the noise of single lines, which
    # would otherwise be divided out of the stripe tops (and out of the residuals).
    k = int(0.25 * period) | 1
    if k > 1 and n > k:
        U = cv2.blur(U.reshape(-1, 1), (1, k), borderType=cv2.BORDER_REPLICATE).ravel()
    return U


def _design(t: np.ndarray, w: float, nh: int, tscale: float) -> np.ndarray:
    B = np.empty((t.size, 2 + 2 * nh), t.dtype)
    B[:, 0] = 1.0
    np.multiply(t, tscale, out=B[:, 1])
    for h in range(1, nh + 1):
        a = (h * w) * t
        # cos / sin of the contiguous ``a``, then copied: the same values as columns
        # stacked one by one.
        B[:, 2 * h] = np.cos(a)
        B[:, 2 * h + 1] = np.sin(a)
    return B


def _coarse(q: np.ndarray, wt: np.ndarray, p_min: float, p_max: float):
    """Periodogram peak of the weighted, mean-removed ``q``: (period, fraction of the power in the peak) or None.

    The plain peak, not a harmonic sum: a PWM square wave's fundamental is never
    weaker than its harmonics (``|sin(pi h D)| / h <= |sin(pi D)|``), and a harmonic sum
    would favour sub-harmonics through the window's leakage.
    """
    n = q.size
    qc = (q - float(q @ wt) / float(wt.sum())) * wt
    nfft = 1 << max(int(math.ceil(math.log2(4 * n))), 6)
    S = np.abs(np.fft.rfft(qc, nfft)) ** 2
    nb = S.size
    k_lo = max(int(math.floor(nfft / p_max)), 1)
    k_hi = min(int(math.ceil(nfft / p_min)), nb - 2)
    if k_hi <= k_lo:
        return None
    j = k_lo + int(np.argmax(S[k_lo:k_hi + 1]))
    a, b, c = S[j - 1], S[j], S[j + 1]
    den = a - 2 * b + c
    off = 0.5 * (a - c) / den if den < 0 else 0.0
    kk = j + max(min(off, 0.5), -0.5)
    # Power within the main lobe (+-2 bins of the 4x padded spectrum) over the total.
    total = float(np.sum(S[1:nb]))
    lobe = float(np.sum(S[max(j - 2, 1):j + 3]))
    return nfft / kk, (lobe / total if total > 0 else 0.0)


def _fit(q, wt, t, w0, nh, tscale, n_iter=6):
    """Gauss-Newton of the harmonic model in all its parameters.

    Returns
    -------
    (w, beta, J, e) or None
        Angular frequency (rad/line), linear coefficients, Jacobian (n, k) at the
        solution (last column: d model / d w) and residuals.
    """
    sw = wt[:, None]
    B = _design(t, w0, nh, tscale)
    BW = B * sw
    try:
        beta = np.linalg.solve(BW.T @ BW, BW.T @ (q * wt))
    except np.linalg.LinAlgError:
        return None
    w = w0
    span = float(t[-1] - t[0]) if t.size > 1 else 1.0
    dw_max = 0.5 * _TAU / max(span, 1.0)  # at most half a periodogram bin per step
    hs = np.arange(1, nh + 1)
    for it in range(n_iter + 1):
        e = q - B @ beta
        # d/dw of a_h cos(h w t) + b_h sin(h w t) = h t (-a_h sin + b_h cos)
        dq = t * ((B[:, 3::2] * (beta[2::2] * hs)).sum(1) * -1.0 + (B[:, 2::2] * (beta[3::2] * hs)).sum(1))
        J = np.concatenate((B, dq[:, None]), 1)
        if it == n_iter:
            break
        JW = J * sw
        try:
            step = np.linalg.solve(JW.T @ JW, JW.T @ (e * wt))
        except np.linalg.LinAlgError:
            return None
        dw = float(step[-1])
        if not math.isfinite(dw):
            return None
        if abs(dw) > dw_max:
            step *= dw_max / abs(dw)
            dw = math.copysign(dw_max, dw)
        beta = beta + step[:-1]
        w += dw
        if w <= 0:
            return None
        B = _design(t, w, nh, tscale)
        if abs(dw) < 1e-7 * w:
            n_iter = it + 1
    return w, beta, J, q - B @ beta


def measure_stripes(p: np.ndarray, n_pix: np.ndarray | None = None, *, p_min: float = 2.2,
                    p_max: float = 200.0, period_guess: float | None = None) -> StripeFit | None:
    """Stripe period, its standard error and the evidence for stripes, from one profile.

    Parameters
    ----------
    p : (n,) array
        Mean level of the luminaire on consecutive lines (background removed; lines
        outside the luminaire should be left out by the caller, not zeroed).
    n_pix : (n,) array, optional
        Pixels averaged on each line (weights); default all equal.
    p_min, p_max : float
        Range of periods searched (lines).
        Periods longer than a ``1 / 1.5`` of the profile are not searched.
    period_guess : float, optional
        A period (lines) known roughly (within a factor 1.5), e.g. from a larger
        profile of the same window: only guesses near it are tried.

    Returns
    -------
    StripeFit or None
        None when the profile is too short (fewer than 8 lines, or shorter than 1.5
        ``p_min``), has no level to normalise by, or the fit does not converge.
    """
    p = np.asarray(p, np.float32)
    n = p.size
    if n < 8:
        return None
    npx = np.ones(n, np.float32) if n_pix is None else np.maximum(np.asarray(n_pix, np.float32), 0.0)
    pk = float(p.max())
    if not pk > 0:
        return None
    p = np.maximum(p, 0.0)
    p_max = min(p_max, n / 1.5)
    if p_max <= p_min:
        return None
    floor = 1e-3 * pk

    prep = _envelope_prep(p)
    cache = {}

    def normalised(period):
        # Periods with the same moving-maximum and smoothing lengths give the same
        # envelope: the final fit often reuses the best guess's.
        key = _envelope_key(n, period)
        if key not in cache:
            cache[key] = _normalised(period)
        return cache[key]

    def _normalised(period):
        # Shot-noise weights sqrt(n U), flattened above a tenth of the peak: there
        # the timing jitter of the drive and the JPEG error, not photon noise, limit
        # a line's worth.
        return kernels.normalised_profile(p, _upper_envelope(p, period, prep), npx, floor)

    # The envelope needs the period: try guesses in steps of 1.6x, each searching the
    # periodogram within its own band, and keep the strongest peak.
    if period_guess is not None and p_min < period_guess < 1.5 * p_max:
        guesses = [period_guess / 1.6, period_guess, period_guess * 1.6]
    else:
        guesses = list(np.geomspace(max(p_min, 2.5), 1.5 * p_max,
                                    max(int(math.log(1.5 * p_max / max(p_min, 2.5)) / math.log(1.6)) + 1, 1)))
    best = None
    for guess in guesses:
        q, wt = normalised(guess)
        c = _coarse(q, wt, max(p_min, guess / 1.6), min(p_max, guess * 1.6))
        if c is not None and (best is None or c[1] > best[1]):
            best = (c[0], c[1])
    if best is None:
        return None
    P0 = best[0]
    q, wt = normalised(P0)
    m = int(np.count_nonzero(wt > 0))
    nh = int(max(1, min(6, math.floor(P0 / 4.0), (m // 4 - 3) // 2)))
    t = np.arange(n, dtype=np.float64) - 0.5 * (n - 1)
    tscale = 2.0 / max(n - 1, 1)
    res = _fit(q, wt, t, _TAU / P0, nh, tscale)
    if res is None:
        return None
    w, beta, J, e = res
    P = _TAU / w
    if not (p_min * 0.9 <= P <= p_max * 1.1) or abs(P / P0 - 1.0) > 0.25:
        return None
    k = J.shape[1]
    if m <= k + 1:
        return None
    we = e * wt
    s2 = float(we @ we) / (m - k)
    JW = J * wt[:, None]
    try:
        var_w = float(np.linalg.inv(JW.T @ JW)[-1, -1]) * s2
    except np.linalg.LinAlgError:
        return None
    if not (var_w >= 0 and math.isfinite(var_w)):
        return None
    # Residual autocorrelation at lag 1 over the weighted lines.
    r_ = we[wt > 0]
    den = float(r_ @ r_)
    rho = float(r_[1:] @ r_[:-1]) / den if den > 0 and r_.size > 2 else 0.0
    rho = min(max(rho, 0.0), 0.95)
    p_std = _TAU / (w * w) * math.sqrt(var_w) * math.sqrt((1.0 + rho) / (1.0 - rho))

    # Evidence: the fitted periodic part over one cycle.
    ph = np.linspace(0.0, _TAU, 64, endpoint=False)
    hs = np.arange(1, nh + 1)[:, None]
    wave = (beta[2::2][:, None] * np.cos(hs * ph) + beta[3::2][:, None] * np.sin(hs * ph)).sum(0)
    hi, lo = float(wave.max()), float(wave.min())
    contrast = hi - lo
    mid = 0.5 * (hi + lo)
    duty = float(np.count_nonzero(wave > mid)) / ph.size
    up = np.flatnonzero((wave < mid) & (np.roll(wave, -1) >= mid))
    a_up = ph[(up[0] + 1) % ph.size] if up.size else 0.0
    phase = float(a_up / w + 0.5 * (n - 1))
    # Variance about the trend alone.
    B0 = J[:, :2] * wt[:, None]
    try:
        b0 = np.linalg.solve(B0.T @ B0, B0.T @ (q * wt))
    except np.linalg.LinAlgError:
        b0 = np.zeros(2)
    e0 = q * wt - B0 @ b0
    v0 = float(e0 @ e0)
    r2 = 1.0 - float(we @ we) / v0 if v0 > 0 else 0.0
    wsum = float(wt.sum())
    tm = float(wt @ t) / wsum
    spread = math.sqrt(max(float(wt @ (t - tm) ** 2) / wsum, 0.0))
    # A uniform profile of length L has a standard deviation of L / sqrt(12).
    cycles = spread * math.sqrt(12.0) / P
    return StripeFit(period=float(P), period_std=float(p_std), contrast=contrast,
                     r2=float(min(max(r2, 0.0), 1.0)), cycles=float(cycles), duty=duty, phase=phase,
                     rms=math.sqrt(max(s2, 0.0)))
