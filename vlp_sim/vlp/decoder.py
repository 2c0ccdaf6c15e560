"""LED-ID without training: the PWM frequency read from the stripes (docs/design.md section 13).

A PWM-driven LED seen by a rolling shutter draws stripes whose period, in
readout lines, is ``P = 1 / (f T_row)`` (docs/design.md section 4). With the
camera's row time ``T_row`` a detection's period therefore *is* a frequency
measurement, ``f = 1 / (P T_row)``, and an LED of a codebook whose frequencies
differ (each frequency once: a "frequency-only" codebook, such as Luxapose's
transmitters) is identified by physics alone: no classifier, no training data,
any camera whose row time is known. :class:`FrequencyDecoder` does that:

- **uncertainty**: ``sigma_f / f = sqrt((sigma_P / P)^2 + (sigma_T / T_row)^2)``,
  with ``sigma_P`` the standard error of the stripe period the detector reports
  (``LedObservation.period_std_rows``; :data:`FALLBACK_PERIOD_REL_SE` of the
  period when the detector gives none) and ``sigma_T`` that of the row time
  (e.g. from ``vlp-sim calibrate-row-time``);
- **drive spread**: real drives run off nominal (the Luxapose chandelier's
  lamps by ~1 %), and a detector's period may be biased by a fraction of a
  line. Both are folded into a relative spread ``delta = tolerance / 3`` per
  entry, so entry ``i`` predicts ``f_i`` with a standard deviation
  ``s_i = sqrt(sigma_f^2 + (delta f_i)^2)``;
- **match**: ``chi2_i = ((f - f_i) / s_i)^2`` (plus ``((D - D_i) / sigma_D)^2``
  with the measured duty ``D`` when the codebook has more than one duty per
  frequency); the confidence is the posterior probability of the best entry
  with equal priors, ``exp(-chi2_i / 2) / s_i`` normalised over the codebook,
  so it is set by the margin to the next entry in units of the measurement's
  uncertainty (:attr:`Decoded.margin_sigma`);
- **refusal**: an LED is *refused* (not identified) when the nearest entry lies
  more than ``3 s_i`` away (for a sharp measurement: ``tolerance`` of its
  frequency), when the measurement itself is less certain than ``tolerance``,
  or when it has no period (an unmodulated lamp is never identified). A match
  whose confidence is below ``min_confidence`` is *ambiguous* and not used.

Codebooks of Manchester codewords are not PWM: they cannot be decoded this way.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import VlpSimError

__all__ = ["Decoded", "FrequencyDecoder", "is_frequency_only", "measured_frequency", "DEFAULT_TOLERANCE",
           "FALLBACK_PERIOD_REL_SE", "DUTY_SE", "MIN_ID_CONFIDENCE", "STATUSES"]

#: Largest relative offset (3 sigma of the drive spread) between a measured and a
#: nominal frequency that still identifies an LED: the Luxapose chandelier's
#: lamps run ~1 % off nominal, and issue 8 asks detection for 3 % worst case.
DEFAULT_TOLERANCE = 0.03

#: Relative standard error assumed for a stripe period when the detector reports
#: none (``period_std_rows`` missing): an assumption, not a measurement.
FALLBACK_PERIOD_REL_SE = 0.01

#: Standard deviation of a measured duty ratio against the nominal one (used only
#: when a frequency carries several duties): exposure blur and saturation move it
#: by a few % (docs/design.md section 4); an assumption.
DUTY_SE = 0.05

#: A match less probable than this (posterior, equal priors) is ambiguous, not an ID.
MIN_ID_CONFIDENCE = 0.6

#: Values of :attr:`Decoded.status`.
STATUSES = ("identified", "ambiguous", "refused", "unmodulated")


@dataclass(frozen=True)
class Decoded:
    """What the stripes of one detection say about its ID.

    Attributes
    ----------
    status : {"identified", "ambiguous", "refused", "unmodulated"}
        Only ``"identified"`` LEDs are used for positioning.
    led_id : int or None
        The nearest codebook entry (None when unmodulated or refused for want of
        a frequency).
    frequency_hz, frequency_se_hz : float or None
        Measured frequency and its standard error (Hz).
    nominal_hz : float or None
        Frequency of ``led_id``'s entry (Hz).
    error_rel : float or None
        ``frequency_hz / nominal_hz - 1``.
    margin_sigma : float or None
        Distance to the second-nearest entry minus distance to the nearest, in
        units of the nearest entry's ``s_i`` (inf for a one-entry codebook).
    confidence : float
        Posterior probability of ``led_id`` (0 when unmodulated or refused).
    reason : str
        Why the LED was not identified; empty when it was.
    """

    status: str
    led_id: int | None
    frequency_hz: float | None
    frequency_se_hz: float | None
    nominal_hz: float | None
    error_rel: float | None
    margin_sigma: float | None
    confidence: float
    reason: str = ""

    @property
    def identified(self) -> bool:
        return self.status == "identified"

    def to_dict(self) -> dict:
        """JSON-safe dictionary (None for what is unknown; never NaN or inf)."""
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)
        return {"id_status": self.status, "led_id": self.led_id, "frequency_hz": num(self.frequency_hz),
                "frequency_se_hz": num(self.frequency_se_hz), "nominal_hz": num(self.nominal_hz),
                "frequency_error_rel": num(self.error_rel), "id_margin_sigma": num(self.margin_sigma),
                "id_confidence": float(self.confidence), "id_reason": self.reason}


def is_frequency_only(codebook) -> bool:
    """True when every entry of ``codebook`` has its own PWM frequency (no codewords)."""
    profs = list(codebook.profiles.values())
    if any(p.codeword for p in profs):
        return False
    freqs = [p.frequency_hz for p in profs]
    return len(set(freqs)) == len(freqs)


def _modulated(obs) -> bool:
    # The detector of issue 8 flags lamps without stripes; older ones only report
    # a period of 0. Any of the flags' spellings saying "no" means unmodulated.
    for name in ("modulated", "is_beacon", "beacon"):
        flag = getattr(obs, name, None)
        if flag is not None and not bool(flag):
            return False
    return True


def measured_frequency(obs, row_time_s: float, row_time_se_s: float = 0.0):
    """``(f, sigma_f)`` (Hz) of a detection from its stripe period, or ``(None, None)``.

    Parameters
    ----------
    obs : LedObservation
        Needs ``stripe_period_rows`` (lines); ``period_std_rows`` (lines, standard
        error) is used when present and positive, else :data:`FALLBACK_PERIOD_REL_SE`.
    row_time_s, row_time_se_s : float
        Row time and its standard error (s).
    """
    P = float(getattr(obs, "stripe_period_rows", 0.0) or 0.0)
    if not (math.isfinite(P) and P > 0.0) or not _modulated(obs):
        return None, None
    se = getattr(obs, "period_std_rows", None)
    try:
        se = float(se)
    except (TypeError, ValueError):
        se = None
    if se is None or not math.isfinite(se) or se <= 0.0:
        # Not reported (a detector may say 0.0 for "not measured"): assume one.
        se = FALLBACK_PERIOD_REL_SE * P
    f = 1.0 / (P * row_time_s)
    rel = math.hypot(se / P, row_time_se_s / row_time_s)
    return f, f * rel


class FrequencyDecoder:
    """Identify LEDs by the PWM frequency of their stripes (see the module notes).

    Parameters
    ----------
    codebook : Codebook
        The LEDs that may be in view (PWM profiles).
    row_time_s : float
        The camera's row time (s).
    row_time_se_s : float
        Its standard error (s), default 0 (known exactly).
    tolerance : float
        Relative offset between measured and nominal frequency beyond which an
        LED is refused, in (0, 0.5); default :data:`DEFAULT_TOLERANCE`.
    duty_se : float
        Standard deviation of a measured duty (fraction), used only where the
        codebook has several duties at one frequency.
    min_confidence : float
        Posterior below which a match is ambiguous, in [0, 1].

    Raises
    ------
    VlpSimError
        A codebook with Manchester codewords, or out-of-range parameters.
    """

    def __init__(self, codebook, row_time_s: float, *, row_time_se_s: float = 0.0,
                 tolerance: float = DEFAULT_TOLERANCE, duty_se: float = DUTY_SE,
                 min_confidence: float = MIN_ID_CONFIDENCE):
        if any(p.codeword for p in codebook.profiles.values()):
            raise VlpSimError(f"codebook {codebook.name}: Manchester codewords cannot be identified by "
                              "their stripe frequency; use a trained LED-ID model")
        for name, v, lo, hi in (("row_time_s", row_time_s, 0.0, 1.0), ("row_time_se_s", row_time_se_s, 0.0, 1.0),
                                ("tolerance", tolerance, 0.0, 0.5), ("duty_se", duty_se, 0.0, 1.0),
                                ("min_confidence", min_confidence, 0.0, 1.0)):
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise VlpSimError(f"frequency decoder: {name} must be a number, got {v!r}") from None
            strict = name in ("row_time_s", "tolerance", "duty_se")
            if not math.isfinite(v) or v < lo or v > hi or (strict and v == lo):
                raise VlpSimError(f"frequency decoder: {name} = {v!r} is outside "
                                  f"{'(' if strict else '['}{lo:g}, {hi:g}]")
        self.codebook = codebook
        self.row_time_s = float(row_time_s)
        self.row_time_se_s = float(row_time_se_s)
        self.tolerance = float(tolerance)
        self.duty_se = float(duty_se)
        self.min_confidence = float(min_confidence)
        self._entries = [(p.id, float(p.frequency_hz), float(p.duty)) for p in
                         sorted(codebook.profiles.values(), key=lambda p: p.id)]
        freqs = [f for _, f, _ in self._entries]
        #: Whether the duty takes part in the match (some frequency carries several duties).
        self.uses_duty = len(set(freqs)) < len(freqs)

    def decode(self, obs) -> Decoded:
        """Decode one detection (an :class:`~vlp_sim.vlp.detection.LedObservation`)."""
        f, se = measured_frequency(obs, self.row_time_s, self.row_time_se_s)
        if f is None:
            return Decoded("unmodulated", None, None, None, None, None, None, 0.0,
                           "no stripe period: an unmodulated lamp (or an LED smaller than one period) "
                           "is never identified")
        delta = self.tolerance / 3.0
        duty = float(getattr(obs, "duty_ratio", 0.0) or 0.0)
        scored = []
        for led_id, fi, di in self._entries:
            s = math.hypot(se, delta * fi)
            chi2 = ((f - fi) / s) ** 2
            if self.uses_duty:
                chi2 += ((duty - di) / self.duty_se) ** 2
            scored.append((chi2, s, led_id, fi))
        scored.sort()
        chi2_1, s1, led_id, fi = scored[0]
        # Posterior with equal priors; log-sum-exp keeps far entries from underflowing to 0/0.
        logp = [-0.5 * c - math.log(s) for c, s, _, _ in scored]
        m = max(logp)
        conf = math.exp(logp[0] - m) / sum(math.exp(v - m) for v in logp)
        margin = math.inf if len(scored) == 1 else math.sqrt(scored[1][0]) - math.sqrt(chi2_1)
        err = f / fi - 1.0
        common = (f, se, fi, err, margin)
        if se > self.tolerance * f:
            return Decoded("refused", led_id, *common, 0.0,
                           f"frequency {f:.0f} +- {se:.0f} Hz: the measurement is less certain than the "
                           f"{100 * self.tolerance:g} % tolerance")
        if abs(f - fi) > 3.0 * s1:
            return Decoded("refused", led_id, *common, 0.0,
                           f"{f:.0f} Hz is {100 * err:+.1f} % from the nearest codebook frequency ({fi:g} Hz, "
                           f"ID {led_id}): beyond the {100 * self.tolerance:g} % tolerance")
        if conf < self.min_confidence:
            return Decoded("ambiguous", led_id, *common, conf,
                           f"{f:.0f} Hz lies between codebook entries (ID {led_id} at {fi:g} Hz is only "
                           f"{100 * conf:.0f} % probable)")
        return Decoded("identified", led_id, *common, conf)

    def decode_all(self, observations) -> list:
        """:meth:`decode` of each detection, in order."""
        return [self.decode(o) for o in observations]
