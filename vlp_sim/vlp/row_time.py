"""Row-time calibration from LEDs of known frequency (docs/design.md section 14).

A camera's row time ``T_row`` (the delay between the starts of consecutive
readout lines) sets every stripe period: ``P = 1 / (f T_row)``, i.e.
``P f = L`` with ``L = 1 / T_row`` the line rate. Photos of LEDs whose drive
frequencies are known *as a set* (not which LED has which) calibrate it:

1. **search**: every pairing of a measured period ``P_k`` with a listed
   frequency ``f_j`` proposes ``L = P_k f_j``; a proposal is scored by how many
   periods it maps onto *some* listed frequency within ``tolerance``
   (``|L / (P_k f_j) - 1| <= tolerance`` for the nearest ``f_j``);
2. **fit**: for the best proposal (most LEDs matched, then the smallest
   chi-square), the weighted least-squares line rate of the matched LEDs,
   ``L = sum(w_k P_k f_k) / sum(w_k)`` with ``w_k = 1 / (sigma_k f_k)^2``,
   re-matched until the assignment is stable;
3. **uncertainty**: ``sigma_L = 1 / sqrt(sum w_k)``, scaled by the Birge ratio
   ``sqrt(chi2 / (n - 1))`` when the LEDs scatter more than their stated period
   errors (drives running off nominal do), and ``sigma_T = sigma_L / L^2``.
   Pooled photos show the same lamps again, and a lamp's drive offset repeats
   with it: the standard error is at least the scatter of the per-frequency
   means over the root of their number (``G`` distinct frequencies, G >= 2).
   A common offset of all drives (every lamp 1 % fast) is not observable here
   and biases the estimate by as much.

It needs two or more matched LEDs. Another line rate that matches as many LEDs
(a harmonic alias such as ``L`` and ``2 L`` for ``{2, 4} kHz``, or 7/6 L for
``{3, 3.5, 4}`` among ``{2, 2.5, ..., 4}`` kHz) is listed with its chi-square
excess; the fit is ambiguous when that excess is under :data:`AMBIGUITY_CHI2`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..errors import VlpSimError
from .decoder import FALLBACK_PERIOD_REL_SE
from .detection import detect_leds

__all__ = ["RowTimeFit", "fit_row_time", "calibration_periods", "periods_from_detections", "DEFAULT_ROW_TIME_RANGE_S", "AMBIGUITY_CHI2"]

#: An alias matching as many periods makes the fit ambiguous unless its chi-square exceeds
#: the best one's by this much (scaled by the best fit's Birge ratio squared): ~3 sigma.
AMBIGUITY_CHI2 = 9.0

#: Row times searched by default (s): 2 us to 100 us holds the CMOS sensors of
#: phones and machine-vision cameras (the Lumia 1020: 21 us; the iPhone 5: 18 us).
DEFAULT_ROW_TIME_RANGE_S = (2e-6, 1e-4)


@dataclass(frozen=True)
class RowTimeFit:
    """A row-time estimate.

    Attributes
    ----------
    status : {"ok", "failed"}
    row_time_s, row_time_se_s : float or None
        Estimate and standard error (s).
    leds : tuple of dict
        Per matched period: ``period_rows``, ``period_se_rows``, ``frequency_hz``
        (the listed frequency it matched), ``residual_rel`` (measured over fitted
        frequency minus 1), plus what the caller attached (photo, centre).
    unmatched : tuple of dict
        Periods no listed frequency explains at the estimate.
    birge_ratio : float or None
        ``sqrt(chi2 / (n - 1))`` (1 when the scatter matches the stated errors).
    ambiguous : bool
        Another line rate matches as many periods about as well.
    alternatives : tuple of dict
        Line rates matching as many periods: ``row_time_s``, ``matched``,
        ``birge_ratio``, ``delta_chi2`` (chi-square excess over the best fit).
    reason : str
        Why it failed; empty when ok.
    """

    status: str
    row_time_s: float | None
    row_time_se_s: float | None
    leds: tuple = ()
    unmatched: tuple = ()
    birge_ratio: float | None = None
    ambiguous: bool = False
    alternatives: tuple = ()
    reason: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        """JSON-safe dictionary (s, Hz)."""
        lr = lr_se = None
        if self.row_time_s:
            lr = 1.0 / self.row_time_s
            lr_se = self.row_time_se_s / self.row_time_s ** 2 if self.row_time_se_s is not None else None
        d = {"status": self.status, "row_time_s": self.row_time_s, "row_time_se_s": self.row_time_se_s,
             "line_rate_hz": lr, "line_rate_se_hz": lr_se, "leds_used": len(self.leds),
             "leds": [dict(x) for x in self.leds], "unmatched": [dict(x) for x in self.unmatched],
             "birge_ratio": self.birge_ratio, "ambiguous": self.ambiguous,
             "alternatives": [dict(a) for a in self.alternatives], "reason": self.reason}
        d.update(self.extra)
        return d


def _assign(L, periods, freqs, tol):
    """(matched [(k, f)], unmatched [k]) of periods at line rate L."""
    matched, unmatched = [], []
    for k, (P, _se, _m) in enumerate(periods):
        f_meas = L / P
        f = min(freqs, key=lambda fj: abs(math.log(f_meas / fj)))
        if abs(f_meas / f - 1.0) <= tol:
            matched.append((k, f))
        else:
            unmatched.append(k)
    return matched, unmatched


def _wls(matched, periods):
    """Weighted mean line rate, its raw standard error and the chi-square."""
    w = [1.0 / (periods[k][1] * f) ** 2 for k, f in matched]
    Lk = [periods[k][0] * f for k, f in matched]
    sw = sum(w)
    L = sum(wi * li for wi, li in zip(w, Lk)) / sw
    chi2 = sum(wi * (li - L) ** 2 for wi, li in zip(w, Lk))
    return L, 1.0 / math.sqrt(sw), chi2


def _solve_from(L, periods, freqs, tol):
    """Iterate match -> fit from a proposed line rate; None when < 1 match."""
    seen = set()
    for _ in range(10):
        matched, unmatched = _assign(L, periods, freqs, tol)
        if not matched:
            return None
        key = tuple(matched)
        L, se, chi2 = _wls(matched, periods)
        if key in seen:
            break
        seen.add(key)
    return L, se, chi2, matched, unmatched


def fit_row_time(periods, frequencies, *, row_time_range_s=DEFAULT_ROW_TIME_RANGE_S,
                 tolerance: float = 0.03) -> RowTimeFit:
    """Estimate the row time from stripe periods of LEDs whose frequencies are listed.

    Parameters
    ----------
    periods : sequence of (period_rows, period_se_rows or None, dict)
        Measured stripe periods (lines), their standard errors (lines; None:
        :data:`~vlp_sim.vlp.decoder.FALLBACK_PERIOD_REL_SE` of the period) and
        anything to carry into the result per LED (photo, centre).
    frequencies : sequence of float
        The drive frequencies present (Hz), in any order.
    row_time_range_s : (lo, hi)
        Row times searched (s).
    tolerance : float
        Relative frequency offset within which a period matches a listed
        frequency (drives run ~1 % off nominal).

    Returns
    -------
    RowTimeFit
        ``status`` "failed" with a reason when fewer than two periods match.

    Raises
    ------
    VlpSimError
        No frequencies, non-positive or non-finite ones, a bad range or tolerance.
    """
    freqs = sorted({float(f) for f in frequencies})
    if not freqs or not all(math.isfinite(f) and f > 0 for f in freqs):
        raise VlpSimError(f"frequencies must be positive numbers (Hz), got {list(frequencies)!r}")
    lo, hi = (float(v) for v in row_time_range_s)
    if not (0 < lo < hi and math.isfinite(hi)):
        raise VlpSimError(f"row-time range must be 0 < low < high (s), got {row_time_range_s!r}")
    if not (0 < tolerance < 0.5):
        raise VlpSimError(f"tolerance must be in (0, 0.5), got {tolerance!r}")
    clean = []
    for P, se, meta in periods:
        P = float(P)
        if not (math.isfinite(P) and P > 0):
            continue
        se = FALLBACK_PERIOD_REL_SE * P if se is None or not math.isfinite(se) or se <= 0 else float(se)
        clean.append((P, se, dict(meta)))
    if len(clean) < 2:
        return RowTimeFit("failed", None, None, reason=f"{len(clean)} LED(s) with a measured stripe period: "
                          "need at least 2")
    sols = []
    for P, _se, _m in clean:
        for f in freqs:
            L0 = P * f
            if not (1.0 / hi <= L0 <= 1.0 / lo):
                continue
            s = _solve_from(L0, clean, freqs, tolerance)
            if s is None or not (1.0 / hi <= s[0] <= 1.0 / lo):
                continue
            if any(abs(s[0] / t[0] - 1.0) < tolerance / 3.0 for t in sols):
                continue
            sols.append(s)
    if not sols:
        return RowTimeFit("failed", None, None, reason="no row time in the searched range maps the periods "
                          f"onto the listed frequencies ({', '.join(f'{f:g}' for f in freqs)} Hz)")

    def birge(s):
        n = len(s[3])
        return math.sqrt(s[2] / (n - 1)) if n > 1 else None

    sols.sort(key=lambda s: (-len(s[3]), (birge(s) or 0.0)))
    L, se, chi2, matched, unmatched = sols[0]
    n = len(matched)
    if n < 2:
        return RowTimeFit("failed", None, None, reason="no row time maps two or more periods onto the listed "
                          "frequencies")
    b = birge(sols[0])
    se_L = se * max(1.0, b)
    groups: dict = {}
    for k, f in matched:
        groups.setdefault(f, []).append(clean[k][0] * f)
    if len(groups) >= 2:
        means = [sum(g) / len(g) for g in groups.values()]
        m = sum(means) / len(means)
        sd = math.sqrt(sum((x - m) ** 2 for x in means) / (len(means) - 1))
        se_L = max(se_L, sd / math.sqrt(len(means)))
    T, se_T = 1.0 / L, se_L / L ** 2
    leds = []
    for k, f in matched:
        P, pse, meta = clean[k]
        leds.append({**meta, "period_rows": P, "period_se_rows": pse, "frequency_hz": f,
                     "residual_rel": (L / P) / f - 1.0})
    miss = [{**clean[k][2], "period_rows": clean[k][0], "frequency_hz_at_fit": L / clean[k][0]}
            for k in unmatched]
    # Another line rate matching as many periods is a real alternative unless its fit is
    # much worse: chi-square larger by AMBIGUITY_CHI2 or more, in units of the best fit's
    # own scatter (so underestimated period errors do not make a doubtful alias look excluded).
    scale = max(1.0, (b or 0.0) ** 2)
    alts = [{"row_time_s": 1.0 / s[0], "matched": len(s[3]), "birge_ratio": birge(s),
             "delta_chi2": (s[2] - chi2) / scale} for s in sols[1:] if len(s[3]) == n]
    doubtful = any(a["delta_chi2"] < AMBIGUITY_CHI2 for a in alts)
    return RowTimeFit("ok", T, se_T, tuple(leds), tuple(miss), b, doubtful, tuple(alts),
                      extra={"frequencies_matched": len(groups)})


def periods_from_detections(detections, min_confidence: float = 0.3, meta: dict | None = None) -> list:
    """``(period_rows, period_se_rows or None, dict)`` of the striped, confident detections.

    Detections flagged as not modulated (or without a period) are left out; each
    entry carries ``meta`` and the detection's centre (px).
    """
    out = []
    for d in detections:
        if d.confidence < min_confidence or not d.stripe_period_rows > 0:
            continue
        if any(getattr(d, n, True) is False for n in ("modulated", "is_beacon", "beacon")):
            continue
        m = dict(meta or {})
        m["center_px"] = [round(float(d.center_px[0]), 2), round(float(d.center_px[1]), 2)]
        out.append((float(d.stripe_period_rows), getattr(d, "period_std_rows", None), m))
    return out


def calibration_periods(image, rolling_axis: str = "auto", min_confidence: float = 0.3, meta: dict | None = None):
    """Stripe periods of the striped LEDs in one image, for :func:`fit_row_time`.

    Parameters
    ----------
    image : ndarray
        The photo (grey or BGR).
    rolling_axis : {"auto", "rows", "columns"}
        Readout direction. ``"auto"`` lets the detector find it; a detector
        without that option (before issue 8) is run along both axes and the one
        giving more striped LEDs is kept.
    min_confidence : float
        Detections below this confidence are ignored.
    meta : dict, optional
        Attached to each period (e.g. the photo's name).

    Returns
    -------
    (list of (period_rows, period_se_rows or None, dict), str)
        The periods and the rolling axis used.
    """
    def periods_of(dets):
        return periods_from_detections(dets, min_confidence, meta)

    if rolling_axis != "auto":
        return periods_of(detect_leds(image, rolling_axis=rolling_axis)), rolling_axis
    try:
        return periods_of(detect_leds(image, rolling_axis="auto")), "auto"
    except VlpSimError:
        pass   # a detector that cannot find the readout direction itself
    best = None
    for axis in ("rows", "columns"):
        p = periods_of(detect_leds(image, rolling_axis=axis))
        if best is None or len(p) > len(best[0]):
            best = (p, axis)
    return best
