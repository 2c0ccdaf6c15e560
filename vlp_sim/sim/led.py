"""LED drive waveforms and the rolling-shutter exposure weights (docs/design.md section 4).

A drive is a periodic on/off waveform s(t) in {0, 1}: plain PWM (frequency,
duty) or an on-off-keyed Manchester codeword. Both are stored as the list of
on-intervals inside one period, which gives the on-time F(t) in closed form and
hence the exact fraction of each row's exposure during which the LED was on.

A real LED and its driver do not switch instantly: :class:`DriveResponse` is a
first-order (RC) response with separate rise and fall times. The light output
y(t) then relaxes towards 1 while the drive is on and towards 0 while it is
off; its steady periodic solution and its integral are piecewise exponentials,
so the filtered on-time, and the row weights, stay in closed form (exact).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Section, load_toml
from ..errors import ConfigError


#: 10-90 % rise time of a first-order response in time constants: ln 9.
_LN9 = math.log(9.0)


@dataclass(frozen=True)
class DriveResponse:
    """First-order response of an LED (and its driver) to its on/off drive.

    Parameters
    ----------
    rise_time_s : float
        10-90 % rise time of the light output after the drive switches on (s); 0 is
        an instant switch. The time constant is ``rise_time_s / ln 9``.
    fall_time_s : float
        90-10 % fall time after the drive switches off (s).
    """

    rise_time_s: float = 0.0
    fall_time_s: float = 0.0

    def __post_init__(self):
        for name in ("rise_time_s", "fall_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite time >= 0 s, got {v}")

    @property
    def instant(self) -> bool:
        return self.rise_time_s == 0.0 and self.fall_time_s == 0.0

    @property
    def tau_rise_s(self) -> float:
        return self.rise_time_s / _LN9

    @property
    def tau_fall_s(self) -> float:
        return self.fall_time_s / _LN9


def _relax(y0, length_s, tau_s: float, on: bool):
    """Output at the end of, and integral over, a segment of constant drive.

    Starting from ``y0``, the output relaxes towards 1 (``on``) or 0 with time
    constant ``tau_s`` for ``length_s`` seconds. Returns ``(y_end, integral)``.
    """
    L = np.asarray(length_s, float)
    if tau_s <= 0.0:
        return (np.ones_like(L) if on else np.zeros_like(L)) + 0.0 * y0, (L if on else np.zeros_like(L)) + 0.0 * y0
    e = np.exp(-L / tau_s)
    g = tau_s * -np.expm1(-L / tau_s)  # tau (1 - e), exact for small L
    if on:
        return 1.0 - (1.0 - y0) * e, L - (1.0 - y0) * g
    return y0 * e, y0 * g


@dataclass(frozen=True)
class LedProfile:
    """How one LED is driven.

    Parameters
    ----------
    id : int
        LED identifier (the class the LED-ID classifier predicts).
    frequency_hz : float
        PWM frequency (Hz); for a Manchester codeword, the repetition rate of the
        whole codeword.
    duty : float
        Fraction of each period the LED is on, in (0, 1].
    codeword : str, optional
        Bits ("0"/"1") sent with Manchester coding (1 -> on-off, 0 -> off-on).
        When set, ``duty`` is derived (0.5) and ``frequency_hz`` is the codeword rate.
    """

    id: int
    frequency_hz: float
    duty: float
    codeword: str | None = None
    intervals: tuple = field(default=(), compare=False, repr=False)

    def __post_init__(self):
        if self.codeword:
            chips = "".join("10" if b == "1" else "01" for b in self.codeword)
            n = len(chips)
            runs = []
            i = 0
            while i < n:
                if chips[i] == "1":
                    j = i
                    while j < n and chips[j] == "1":
                        j += 1
                    runs.append((i / n, j / n))
                    i = j
                else:
                    i += 1
            object.__setattr__(self, "intervals", tuple(runs))
            object.__setattr__(self, "duty", 0.5)
        else:
            object.__setattr__(self, "intervals", ((0.0, float(self.duty)),))

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    @property
    def shortest_feature_s(self) -> float:
        """Shortest on or off run (s): what a row must resolve."""
        iv = self.intervals
        lengths = [b - a for a, b in iv]
        gaps = [iv[(i + 1) % len(iv)][0] - b + (1.0 if i == len(iv) - 1 else 0.0)
                for i, (a, b) in enumerate(iv)]
        gaps = [g for g in gaps if g > 1e-12]
        return min(lengths + gaps) * self.period_s if (lengths + gaps) else self.period_s

    def on_time(self, t: np.ndarray, phase_s: float = 0.0, response: DriveResponse | None = None) -> np.ndarray:
        """Cumulative light output F(t) = integral of y (s) since the phase origin.

        Without a response (or an instant one) y is the drive itself and F is the
        on-time. With a :class:`DriveResponse`, y is the LED's steady periodic
        output, and F its exact integral (piecewise exponentials).

        Parameters
        ----------
        t : array
            Times (s).
        phase_s : float
            Time at which a period starts (s).
        response : DriveResponse, optional
            Rise and fall of the light output.
        """
        P = self.period_s
        tau = np.asarray(t, float) - phase_s
        k = np.floor(tau / P)
        x = tau - k * P  # in [0, P)
        if response is None or response.instant:
            frac = x / P
            on_per_period = sum(b - a for a, b in self.intervals)
            partial = np.zeros_like(frac)
            for a, b in self.intervals:
                partial += np.clip(frac, a, b) - a
            return (k * on_per_period + partial) * P
        starts, ons, y0, cum, total = _steady_segments(self.intervals, P, response)
        i = np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(starts) - 1)
        partial = np.empty_like(x)
        for j, on in enumerate(ons):
            m = i == j
            if np.any(m):
                tau_j = response.tau_rise_s if on else response.tau_fall_s
                _, integral = _relax(y0[j], x[m] - starts[j], tau_j, on)
                partial[m] = cum[j] + integral
        return k * total + partial

    def output(self, t: np.ndarray, phase_s: float = 0.0, response: DriveResponse | None = None) -> np.ndarray:
        """Instantaneous light output y(t) in [0, 1] (the drive itself without a response)."""
        if response is None or response.instant:
            return self.state(t, phase_s)
        P = self.period_s
        tau = np.asarray(t, float) - phase_s
        x = tau - np.floor(tau / P) * P
        starts, ons, y0, _, _ = _steady_segments(self.intervals, P, response)
        i = np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(starts) - 1)
        out = np.empty_like(x)
        for j, on in enumerate(ons):
            m = i == j
            if np.any(m):
                tau_j = response.tau_rise_s if on else response.tau_fall_s
                out[m], _ = _relax(y0[j], x[m] - starts[j], tau_j, on)
        return out

    def state(self, t: np.ndarray, phase_s: float = 0.0) -> np.ndarray:
        """Instantaneous drive s(t) in {0, 1}."""
        P = self.period_s
        tau = np.asarray(t, float) - phase_s
        frac = tau / P - np.floor(tau / P)
        on = np.zeros(np.shape(frac), bool)
        for a, b in self.intervals:
            on |= (frac >= a) & (frac < b)
        return on.astype(float)

    def row_weights(self, line_start_s: np.ndarray, exposure_s: float, phase_s: float = 0.0,
                    response: DriveResponse | None = None) -> np.ndarray:
        """Mean light output over each line's exposure, in [0, 1].

        ``w(r) = (F(t_r + T_exp) - F(t_r)) / T_exp`` with ``t_r`` the start of line r
        and F the (filtered, with ``response``) cumulative output.
        """
        t0 = np.asarray(line_start_s, float)
        w = (self.on_time(t0 + exposure_s, phase_s, response) - self.on_time(t0, phase_s, response)) / exposure_s
        return np.clip(w, 0.0, 1.0)

    def mean_output(self, response: DriveResponse | None = None) -> float:
        """Mean light output over a period (the duty for an instant response)."""
        return float(self.on_time(np.array([self.period_s]), 0.0, response)[0] / self.period_s)

    def stripe_period_lines(self, row_time_s: float) -> float:
        """Stripe period in readout lines, ``1 / (f T_row)``."""
        return 1.0 / (self.frequency_hz * row_time_s)

    def to_dict(self) -> dict:
        d = {"id": self.id, "frequency_hz": self.frequency_hz, "duty": self.duty}
        if self.codeword:
            d["codeword"] = self.codeword
        return d


@functools.lru_cache(maxsize=256)
def _steady_segments(intervals: tuple, period_s: float, response: DriveResponse) -> tuple:
    """The steady periodic state of a filtered drive.

    Returns ``(starts_s, ons, y_start, cum_s, total_s)``: the start of each segment
    of constant drive within a period (s), whether the drive is on in it, the
    output at its start, the integral of the output from the period start to it
    (s), and the integral over a whole period (s). The output at a period's start
    is the fixed point of the (linear) map over one period.
    """
    edges = []
    for a, b in intervals:
        edges += [(a * period_s, True), (b * period_s, False)]
    segs = []
    pos, on = 0.0, False
    # Drive is off from the period start to the first on-interval (if it does not start at 0).
    for x, turns_on in edges:
        if x > pos + 1e-15 * period_s:
            segs.append((pos, x - pos, on))
        pos, on = x, turns_on
    if period_s > pos + 1e-15 * period_s:
        segs.append((pos, period_s - pos, on))
    # y_end = A y_start + B over one period: compose the segment maps (linear in y).
    A, B = 1.0, 0.0
    for _, L, o in segs:
        tau = response.tau_rise_s if o else response.tau_fall_s
        e = math.exp(-L / tau) if tau > 0 else 0.0
        A, B = (e * A, e * B + (1.0 - e)) if o else (e * A, e * B)
    y = B / (1.0 - A) if A < 1.0 else 0.0
    starts, ons, ys, cum = [], [], [], []
    total = 0.0
    for x0, L, o in segs:
        starts.append(x0)
        ons.append(o)
        ys.append(y)
        cum.append(total)
        tau = response.tau_rise_s if o else response.tau_fall_s
        y_end, integral = _relax(np.float64(y), L, tau, o)
        y, total = float(y_end), total + float(integral)
    return np.array(starts), tuple(ons), np.array(ys), np.array(cum), total


@dataclass(frozen=True)
class Flicker:
    """Light output of mains-driven ambient light: mean 1, modulated at ``frequency_hz``.

    Parameters
    ----------
    frequency_hz : float
        Flicker frequency (Hz): twice the mains frequency (100 Hz on 50 Hz mains, 120 Hz on 60 Hz).
    depth : float
        Modulation depth in [0, 1]: the output swings between 1 - depth and 1 + depth
        (``sine``), or falls to 1 - depth at the mains zero crossings (``rectified``).
    waveform : {"sine", "rectified"}
        ``sine``: ``1 + depth cos(2 pi f t)``; ``rectified``: a full-wave rectified
        sine (an incandescent or driverless LED lamp), ``1 - depth + depth (pi/2)
        |sin(pi f t)|``, also of mean 1.
    """

    frequency_hz: float = 100.0
    depth: float = 0.0
    waveform: str = "sine"

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    def on_time(self, t: np.ndarray, phase_s: float = 0.0) -> np.ndarray:
        """Integral of the output from the phase origin to ``t`` (s), in closed form."""
        tau = np.asarray(t, float) - phase_s
        f, d = self.frequency_hz, self.depth
        if self.waveform == "sine":
            return tau + d * np.sin(2 * math.pi * f * tau) / (2 * math.pi * f)
        # Antiderivative of |sin(x)|: 2 floor(x / pi) + 1 - cos(x mod pi), with x = pi f tau.
        x = math.pi * f * tau
        k = np.floor(x / math.pi)
        anti = 2.0 * k + 1.0 - np.cos(x - k * math.pi)
        return (1.0 - d) * tau + d * (math.pi / 2) * anti / (math.pi * f)

    def output(self, t: np.ndarray, phase_s: float = 0.0) -> np.ndarray:
        tau = np.asarray(t, float) - phase_s
        if self.waveform == "sine":
            return 1.0 + self.depth * np.cos(2 * math.pi * self.frequency_hz * tau)
        return 1.0 - self.depth + self.depth * (math.pi / 2) * np.abs(np.sin(math.pi * self.frequency_hz * tau))

    def row_weights(self, line_start_s: np.ndarray, exposure_s: float, phase_s: float = 0.0) -> np.ndarray:
        """Mean output over each line's exposure (1 on average)."""
        t0 = np.asarray(line_start_s, float)
        return (self.on_time(t0 + exposure_s, phase_s) - self.on_time(t0, phase_s)) / exposure_s

    def to_dict(self) -> dict:
        return {"frequency_hz": self.frequency_hz, "depth": self.depth, "waveform": self.waveform}


@dataclass(frozen=True)
class Codebook:
    """A set of LED profiles keyed by ID, as read from ``led_profiles/*.toml``."""

    name: str
    profiles: dict
    path: Path | None = None
    description: str = ""

    def __getitem__(self, led_id: int) -> LedProfile:
        return self.profiles[led_id]

    def __contains__(self, led_id: int) -> bool:
        return led_id in self.profiles

    def __len__(self) -> int:
        return len(self.profiles)

    @property
    def ids(self) -> list[int]:
        return sorted(self.profiles)


def load_codebook(path: str | Path) -> Codebook:
    """Load and validate an LED profile file.

    The file holds ``name``, an optional ``description`` and ``[[profile]]``
    tables with ``id``, ``frequency_hz``, ``duty`` and optional ``codeword``.
    """
    path = Path(path)
    root = Section(load_toml(path), path)
    name = root.string("name", path.stem)
    desc = root.string("description", "")
    root.section("selection", optional=True)  # free-form notes on how the IDs were chosen
    profiles: dict[int, LedProfile] = {}
    for sec in root.sections("profile"):
        led_id = sec.integer("id", min=0)
        if led_id in profiles:
            raise sec.error("id", f"duplicate LED id {led_id}")
        f = sec.number("frequency_hz", min=0.0, min_exclusive=True, max=1e7)
        code = sec.string("codeword", None)
        if code is not None:
            if not code or set(code) - {"0", "1"}:
                raise sec.error("codeword", f"expected a string of 0 and 1, got {code!r}")
            duty = sec.number("duty", 0.5, min=0.0, max=1.0)
        else:
            duty = sec.number("duty", min=0.0, max=1.0, min_exclusive=True)
        sec.finish()
        profiles[led_id] = LedProfile(led_id, f, duty, code)
    if not profiles:
        raise ConfigError(path, "profile", "no [[profile]] tables: a codebook needs at least one LED")
    root.finish()
    return Codebook(name, profiles, path, desc)


def check_resolvable(profile: LedProfile, row_time_s: float, exposure_s: float,
                     path: Path | str, key: str) -> list[str]:
    """Raise if the stripes of ``profile`` cannot be resolved; return warnings.

    A PWM period shorter than two readout lines cannot draw stripes at all (an
    error); an exposure longer than the shortest on or off run washes them out
    (a warning).
    """
    period_lines = profile.period_s / row_time_s
    if period_lines < 2.0:
        raise ConfigError(path, key, f"LED {profile.id}: PWM period {profile.period_s * 1e6:.3g} us is shorter than "
                          f"two rows ({2 * row_time_s * 1e6:.3g} us): no stripes can be drawn")
    warnings = []
    if exposure_s >= profile.shortest_feature_s:
        warnings.append(f"LED {profile.id}: exposure {exposure_s * 1e6:.3g} us is not shorter than its shortest "
                        f"on/off run {profile.shortest_feature_s * 1e6:.3g} us: stripes wash out")
    return warnings


__all__ = ["DriveResponse", "Flicker", "LedProfile", "Codebook", "load_codebook", "check_resolvable"]
