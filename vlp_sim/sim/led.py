"""LED drive waveforms and the rolling-shutter exposure weights (docs/design.md section 4).

A drive is a periodic on/off waveform s(t) in {0, 1}: plain PWM (frequency,
duty) or an on-off-keyed Manchester codeword. Both are stored as the list of
on-intervals inside one period, which gives the on-time F(t) in closed form and
hence the exact fraction of each row's exposure during which the LED was on.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Section, load_toml
from ..errors import ConfigError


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

    def on_time(self, t: np.ndarray, phase_s: float = 0.0) -> np.ndarray:
        """Cumulative on-time F(t) (s) since the phase origin.

        Parameters
        ----------
        t : array
            Times (s).
        phase_s : float
            Time at which a period starts (s).
        """
        P = self.period_s
        tau = np.asarray(t, float) - phase_s
        k = np.floor(tau / P)
        frac = (tau - k * P) / P  # in [0, 1)
        on_per_period = sum(b - a for a, b in self.intervals)
        partial = np.zeros_like(frac)
        for a, b in self.intervals:
            partial += np.clip(frac, a, b) - a
        return (k * on_per_period + partial) * P

    def state(self, t: np.ndarray, phase_s: float = 0.0) -> np.ndarray:
        """Instantaneous drive s(t) in {0, 1}."""
        P = self.period_s
        tau = np.asarray(t, float) - phase_s
        frac = tau / P - np.floor(tau / P)
        on = np.zeros(np.shape(frac), bool)
        for a, b in self.intervals:
            on |= (frac >= a) & (frac < b)
        return on.astype(float)

    def row_weights(self, line_start_s: np.ndarray, exposure_s: float, phase_s: float = 0.0) -> np.ndarray:
        """Fraction of each line's exposure during which the LED is on, in [0, 1].

        ``w(r) = (F(t_r + T_exp) - F(t_r)) / T_exp`` with ``t_r`` the start of line r.
        """
        t0 = np.asarray(line_start_s, float)
        w = (self.on_time(t0 + exposure_s, phase_s) - self.on_time(t0, phase_s)) / exposure_s
        return np.clip(w, 0.0, 1.0)

    def stripe_period_lines(self, row_time_s: float) -> float:
        """Stripe period in readout lines, ``1 / (f T_row)``."""
        return 1.0 / (self.frequency_hz * row_time_s)

    def to_dict(self) -> dict:
        d = {"id": self.id, "frequency_hz": self.frequency_hz, "duty": self.duty}
        if self.codeword:
            d["codeword"] = self.codeword
        return d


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


__all__ = ["LedProfile", "Codebook", "load_codebook", "check_resolvable"]
