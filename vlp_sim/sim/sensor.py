"""Image sensor model (docs/design.md section 5).

Linear radiance (Mitsuba's units, with an LED of radiance 1 filling a pixel
giving 1.0) -> electrons -> Poisson shot noise -> Gaussian read noise ->
full-well clipping -> ADC -> optional gamma. The system gain is calibrated so
that a fully-on reference LED of radiance ``reference_radiance``, seen for the
reference exposure, fills ``reference_fill`` of the full well; a longer
exposure gives proportionally more signal.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..config import Section


@dataclass(frozen=True)
class SensorParams:
    """Parameters of the sensor model.

    Parameters
    ----------
    full_well_e : float
        Full-well capacity (electrons).
    read_noise_e : float
        Standard deviation of the Gaussian read noise (electrons).
    reference_fill : float
        Fraction of the full well that a fully-on reference LED reaches.
    reference_radiance : float
        Radiance of that reference LED (scene units).
    reference_exposure_s : float or None
        Exposure at which the calibration holds (s); None means the camera's.
    adc_bits : int
        ADC resolution (bits): 8, 10, 12 or 16.
    gamma : float
        Output gamma (1 = linear); codes are ``(e / full_well) ** (1 / gamma)``.
    dark_current_e : float
        Mean dark signal added per frame (electrons).
    shot_noise : bool
        Whether to draw Poisson shot noise (False gives an ideal, noiseless sensor
        apart from read noise).
    shot_noise_model : {"hybrid", "exact"}
        "exact" draws every pixel from a Poisson law; "hybrid" (default) does so in
        the LED windows and where the noise is skewed, and uses a moment-matched
        Gaussian elsewhere (see :meth:`apply`).
    """

    full_well_e: float = 10000.0
    read_noise_e: float = 3.0
    reference_fill: float = 0.8
    reference_radiance: float = 1.0
    reference_exposure_s: float | None = None
    adc_bits: int = 8
    gamma: float = 1.0
    dark_current_e: float = 0.0
    shot_noise: bool = True
    shot_noise_model: str = "hybrid"

    @property
    def max_code(self) -> int:
        return (1 << self.adc_bits) - 1

    @property
    def png_bits(self) -> int:
        """Bit depth of the PNG the frame is written to (8 or 16)."""
        return 8 if self.adc_bits <= 8 else 16

    def electrons_per_unit(self, exposure_s: float) -> float:
        """Electrons collected per unit of composite radiance at ``exposure_s``."""
        ref_t = self.reference_exposure_s or exposure_s
        return self.reference_fill * self.full_well_e / self.reference_radiance * (exposure_s / ref_t)

    def apply(self, radiance: np.ndarray, exposure_s: float, rng: np.random.Generator,
              exact_regions: list | None = None) -> np.ndarray:
        """Turn a linear composite frame into ADC codes.

        Parameters
        ----------
        radiance : (H, W) float array
            Exposure-weighted radiance (scene units); each row already carries its
            PWM on-fraction.
        exposure_s : float
            Exposure time (s).
        rng : numpy Generator
            Source of this frame's noise.
        exact_regions : list of (x0, y0, x1, y1), optional
            With ``shot_noise_model == "hybrid"``, the windows (px, half-open) where
            shot noise is drawn exactly from a Poisson law (the LED windows).
            Elsewhere the sum of shot and read noise is drawn from a Gaussian with the
            same mean and variance wherever that sum is nearly symmetric (skewness
            ``lambda / (lambda + sigma_read**2) ** 1.5`` below 0.15), and exactly
            everywhere else. NumPy's Poisson sampler costs about 40 ns a pixel, 0.25 s
            for a 2048 x 1536 frame; the dim background does not need it.

        Returns
        -------
        (H, W) uint8 or uint16 array
            ADC codes (0 .. 2**adc_bits - 1).
        """
        e = np.asarray(radiance, np.float32) * np.float32(self.electrons_per_unit(exposure_s))
        if self.dark_current_e:
            e += np.float32(self.dark_current_e)
        np.maximum(e, 0.0, out=e)
        s2 = np.float32(self.read_noise_e ** 2)
        if self.shot_noise and self.shot_noise_model == "exact":
            e = rng.poisson(e).astype(np.float32)
            if self.read_noise_e > 0:
                e += rng.standard_normal(e.shape, dtype=np.float32) * np.float32(self.read_noise_e)
        elif self.shot_noise:
            g = rng.standard_normal(e.shape, dtype=np.float32)
            out = np.sqrt(e + s2) * g
            out += e
            skewed = _skewed_interval(self.read_noise_e)
            if skewed is not None:
                # Skewness of Poisson(lam) + N(0, s2) is lam / (lam + s2)**1.5, largest
                # (0.385 / sigma_read) at lam = 2 s2; only this band needs the exact law.
                idx = np.flatnonzero((e > skewed[0]) & (e < skewed[1]))
                if idx.size:
                    out.ravel()[idx] = rng.poisson(e.ravel()[idx]) + g.ravel()[idx] * np.float32(self.read_noise_e)
            for (x0, y0, x1, y1) in exact_regions or []:
                out[y0:y1, x0:x1] = rng.poisson(e[y0:y1, x0:x1]) + g[y0:y1, x0:x1] * np.float32(self.read_noise_e)
            e = out
        elif self.read_noise_e > 0:
            e = e + rng.standard_normal(e.shape, dtype=np.float32) * np.float32(self.read_noise_e)
        np.clip(e, 0.0, self.full_well_e, out=e)
        x = e
        x *= np.float32(self.max_code / self.full_well_e)
        if self.gamma != 1.0:
            x *= np.float32(1.0 / self.max_code)
            np.power(x, np.float32(1.0 / self.gamma), out=x)
            x *= np.float32(self.max_code)
        np.rint(x, out=x)
        return x.astype(np.uint8 if self.adc_bits <= 8 else np.uint16)

    def to_png(self, codes: np.ndarray) -> np.ndarray:
        """Codes as stored in the PNG: 16-bit PNGs hold MSB-aligned codes."""
        if self.png_bits == 8:
            return codes.astype(np.uint8)
        return (codes.astype(np.uint16) << np.uint16(16 - self.adc_bits)).astype(np.uint16)

    def to_dict(self) -> dict:
        return {"full_well_e": self.full_well_e, "read_noise_e": self.read_noise_e,
                "reference_fill": self.reference_fill, "reference_radiance": self.reference_radiance,
                "reference_exposure_s": self.reference_exposure_s, "adc_bits": self.adc_bits,
                "gamma": self.gamma, "dark_current_e": self.dark_current_e, "shot_noise": self.shot_noise, "shot_noise_model": self.shot_noise_model,
                "png_bits": self.png_bits}


_SKEW_LIMIT = 0.15


@functools.lru_cache(maxsize=32)
def _skewed_interval(read_noise_e: float) -> tuple | None:
    """The band of means (e-) where shot plus read noise is skewed beyond ``_SKEW_LIMIT``."""
    s2 = read_noise_e ** 2
    lam = np.logspace(-4, 7, 4000)
    bad = lam / (lam + s2) ** 1.5 > _SKEW_LIMIT
    if not bad.any():
        return None
    i = np.flatnonzero(bad)
    # Widen by one grid step on each side so the band is never too narrow.
    return float(lam[max(i[0] - 1, 0)]), float(lam[min(i[-1] + 1, lam.size - 1)])


def load_sensor(sec: Section, base: SensorParams | None = None) -> SensorParams:
    """Read a ``[sensor]`` table: a scene's sensor, or an override of ``base``.

    Every key is optional and defaults to ``base`` (or :class:`SensorParams`'s
    defaults); the bounds are the same for a scene file and an override.
    """
    b = base or SensorParams()
    bits = sec.integer("adc_bits", b.adc_bits)
    if bits not in (8, 10, 12, 14, 16):
        raise sec.error("adc_bits", f"expected one of 8, 10, 12, 14, 16, got {bits}")
    p = SensorParams(
        full_well_e=sec.number("full_well_e", b.full_well_e, min=1.0, max=1e9),
        read_noise_e=sec.number("read_noise_e", b.read_noise_e, min=0.0, max=1e6),
        reference_fill=sec.number("reference_fill", b.reference_fill, min=0.0, max=10.0, min_exclusive=True),
        reference_radiance=sec.number("reference_radiance", b.reference_radiance, min=0.0, min_exclusive=True,
                                      max=1e9),
        reference_exposure_s=sec.number("reference_exposure_s", b.reference_exposure_s, min=0.0,
                                        min_exclusive=True, max=1.0),
        adc_bits=bits,
        gamma=sec.number("gamma", b.gamma, min=0.1, max=10.0),
        dark_current_e=sec.number("dark_current_e", b.dark_current_e, min=0.0, max=1e9),
        shot_noise=sec.boolean("shot_noise", b.shot_noise),
        shot_noise_model=sec.string("shot_noise_model", b.shot_noise_model, choices=["hybrid", "exact"]),
    )
    sec.finish()
    return p
