"""Image sensor model: light -> electrons -> raw codes (docs/design.md section 5).

Per pixel, in physical order (DESIGN section 11.4): the colour filter of its
CFA site (the composite already holds each site's own channel), the system
gain calibrated at a reference exposure, PRNU (a fixed gain map), dark signal
and DSNU (a fixed offset map), Poisson shot noise (exact wherever it is
skewed, a moment-matched Gaussian elsewhere), blooming of
the charge above full well along the readout direction, Gaussian read noise
and a per-line (row) noise, full-well clipping, a black-level pedestal and the
ADC (DSNU, read and row noise enter after the charge is collected and may
pull a dark pixel below its mean: only a black-level pedestal keeps that visible).
:mod:`vlp_sim.sim.isp` turns raw codes into the output image
(demosaicing, white balance, gamma, JPEG).

Calibration: a fully-on reference luminaire of radiance ``reference_radiance``
seen for ``reference_exposure_s`` fills ``reference_fill`` of the full well;
the signal is proportional to the exposure time (a scene file states the
reference exposure, which defaults to the scene camera's exposure when it is
read).
"""
from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import Section
from ..seeds import fixed_pattern_rng

CFA_ORDERS = ("RGGB", "BGGR", "GRBG", "GBRG")
OUTPUTS = ("grey", "raw", "rgb")
DEMOSAIC = ("bilinear", "vng", "ea")
_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class SensorParams:
    """Parameters of the sensor model (every default reproduces the ideal grey sensor).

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
        Exposure at which the calibration holds (s). A scene file fills it in
        (default: its camera's exposure); None is refused when a frame is made.
    adc_bits : int
        ADC resolution (bits): 8, 10, 12, 14 or 16.
    gamma : float
        Output gamma of grey and rgb output (1 = linear); codes are
        ``(signal / full scale) ** (1 / gamma)`` of the black-subtracted signal.
    tone_curve : {"gamma", "srgb"}
        ``gamma``: the power law above; ``srgb``: the sRGB curve (linear toe, then
        ``1.055 x**(1/2.4) - 0.055``), as phones write JPEGs.
    dark_current_e : float
        Mean dark signal added per frame (electrons).
    shot_noise : bool
        Whether to draw Poisson shot noise.
    shot_noise_model : {"hybrid", "exact"}
        "exact" draws every pixel from a Poisson law; "hybrid" (default) does so
        where shot plus read noise is skewed, and uses a moment-matched Gaussian
        elsewhere, by the same rule in every pixel (see :func:`raw_codes`): a
        window-by-window rule would change the noise's law, and in gamma output its
        look, at the window's border.
    black_level : float
        Pedestal added before the ADC (codes); dim pixels then keep their noise
        instead of being clipped at zero.
    prnu : float
        Photo-response non-uniformity: relative standard deviation of a fixed
        per-pixel gain map.
    dsnu_e : float
        Dark-signal non-uniformity: standard deviation of a fixed, signed per-pixel
        offset (electrons).
    fixed_pattern_seed : int
        Seed of the fixed-pattern maps (a property of the camera, not of a frame).
    row_noise_e : float
        Standard deviation of an offset shared by a readout line, drawn per frame (electrons).
    blooming : float
        Share of the charge above full well that spills into the neighbouring
        pixels along the readout direction (the rest is drained), in [0, 1].
    blooming_length_px : float
        Decay length of the spill (px).
    cfa : str
        "none" (a grey sensor) or the colour filter order of the 2 x 2 tile
        (row 0 left to right, then row 1): RGGB, BGGR, GRBG, GBRG.
    response_rgb : 3 x 3 tuple
        Row i: how camera channel i (R, G, B) responds to the light's linear R, G, B.
    response_table : tuple of (wavelength_m, r, g, b)
        Spectral response of the three channels (used for luminaires with a spectrum).
    output : {"grey", "raw", "rgb"}
        Grey codes; the raw CFA mosaic (linear, with the pedestal); or processed
        colour (demosaic, white balance, gamma), written as BGR.
    demosaic : {"bilinear", "vng", "ea"}
        OpenCV's demosaicing method.
    white_balance_rgb : (3,) tuple
        Gains applied to R, G, B before gamma.
    auto_white_balance : bool
        Grey-world white balance (per frame) instead of the fixed gains.
    jpeg_quality : int
        0 writes PNG; 1-100 writes (and returns the decoded) JPEG at that quality.
    auto_exposure : bool
        Choose each frame's exposure so that the ``auto_exposure_percentile``-th
        percentile of the signal reaches ``auto_exposure_target`` of full well,
        within ``auto_exposure_range_s``.
    analog_gain : float
        Gain before the ADC relative to the calibration's (a camera's ISO over the
        ISO it was calibrated at): codes per electron times this; the ADC clips
        at its top code, so a gain above 1 clips below full well.
    """

    full_well_e: float = 10000.0
    read_noise_e: float = 3.0
    reference_fill: float = 0.8
    reference_radiance: float = 1.0
    reference_exposure_s: float | None = None
    adc_bits: int = 8
    gamma: float = 1.0
    tone_curve: str = "gamma"
    dark_current_e: float = 0.0
    shot_noise: bool = True
    shot_noise_model: str = "hybrid"
    black_level: float = 0.0
    prnu: float = 0.0
    dsnu_e: float = 0.0
    fixed_pattern_seed: int = 0
    row_noise_e: float = 0.0
    blooming: float = 0.0
    blooming_length_px: float = 4.0
    cfa: str = "none"
    response_rgb: tuple = _IDENTITY
    response_table: tuple = ()
    output: str = "grey"
    demosaic: str = "bilinear"
    white_balance_rgb: tuple = (1.0, 1.0, 1.0)
    auto_white_balance: bool = False
    jpeg_quality: int = 0
    auto_exposure: bool = False
    auto_exposure_target: float = 0.8
    auto_exposure_percentile: float = 99.9
    auto_exposure_range_s: tuple = (1e-6, 0.1)
    analog_gain: float = 1.0

    @property
    def max_code(self) -> int:
        return (1 << self.adc_bits) - 1

    @property
    def colour(self) -> bool:
        return self.cfa != "none"

    @property
    def png_bits(self) -> int:
        """Bit depth of the image file (8 or 16): JPEG and 8-bit ADCs give 8 bits."""
        return 8 if (self.adc_bits <= 8 or self.jpeg_quality) else 16

    @property
    def out_max(self) -> int:
        """Largest code of the output image (raw and grey: the ADC's; processed: the file's)."""
        if self.output == "rgb" or self.jpeg_quality:
            return 255 if self.png_bits == 8 else self.max_code
        return self.max_code

    def electrons_per_unit(self, exposure_s: float) -> float:
        """Electrons collected per unit of composite radiance at ``exposure_s``."""
        if self.reference_exposure_s is None:
            raise ValueError("the sensor's calibration needs reference_exposure_s (a scene file fills it in)")
        return self.reference_fill * self.full_well_e / self.reference_radiance * (exposure_s /
                                                                                  self.reference_exposure_s)

    # -- colour ----------------------------------------------------------------------
    def channel_gains(self, color_rgb=(1.0, 1.0, 1.0), spectrum=()) -> np.ndarray:
        """Signal of each camera channel (R, G, B) per unit of a light's radiance.

        From ``response_rgb @ color_rgb``, or, for a light given by its spectrum,
        ``int S(l) resp_c(l) dl`` normalised so that the three channels' mean is 1
        (the luminaire's ``radiance`` sets its level).
        """
        if spectrum:
            wl, val = (np.array(x) for x in zip(*spectrum))
            table = self.response_table or default_response_table()
            rw = np.array([r[0] for r in table])
            resp = np.array([r[1:] for r in table])
            grid = np.linspace(max(wl[0], rw[0]), min(wl[-1], rw[-1]), 512)
            s = np.interp(grid, wl, val)
            g = np.array([np.trapezoid(s * np.interp(grid, rw, resp[:, c]), grid) for c in range(3)])
            if g.sum() <= 0:
                raise ValueError("the spectrum and the sensor's response do not overlap")
            return g / g.mean()
        return np.asarray(self.response_rgb, float) @ np.asarray(color_rgb, float)

    def grey_gain(self, color_rgb=(1.0, 1.0, 1.0), spectrum=()) -> float:
        """Signal of a grey (no CFA) pixel per unit radiance: the channels' mean."""
        return float(np.mean(self.channel_gains(color_rgb, spectrum)))

    def cfa_tile(self) -> np.ndarray:
        """2 x 2 array of channel indices (0 R, 1 G, 2 B) of the CFA tile; site (0, 0) first."""
        idx = {"R": 0, "G": 1, "B": 2}
        o = self.cfa
        return np.array([[idx[o[0]], idx[o[1]]], [idx[o[2]], idx[o[3]]]])

    def to_dict(self) -> dict:
        d = {"full_well_e": self.full_well_e, "read_noise_e": self.read_noise_e,
             "reference_fill": self.reference_fill, "reference_radiance": self.reference_radiance,
             "reference_exposure_s": self.reference_exposure_s, "adc_bits": self.adc_bits,
             "gamma": self.gamma, "tone_curve": self.tone_curve, "dark_current_e": self.dark_current_e, "shot_noise": self.shot_noise,
             "shot_noise_model": self.shot_noise_model, "png_bits": self.png_bits,
             "black_level": self.black_level, "prnu": self.prnu, "dsnu_e": self.dsnu_e,
             "fixed_pattern_seed": self.fixed_pattern_seed, "row_noise_e": self.row_noise_e,
             "blooming": self.blooming, "blooming_length_px": self.blooming_length_px, "cfa": self.cfa,
             "output": self.output, "jpeg_quality": self.jpeg_quality, "auto_exposure": self.auto_exposure,
             "analog_gain": self.analog_gain}
        if self.colour:
            d.update(response_rgb=[list(r) for r in self.response_rgb], demosaic=self.demosaic,
                     white_balance_rgb=list(self.white_balance_rgb), auto_white_balance=self.auto_white_balance)
        if self.auto_exposure:
            d.update(auto_exposure_target=self.auto_exposure_target,
                     auto_exposure_percentile=self.auto_exposure_percentile,
                     auto_exposure_range_s=list(self.auto_exposure_range_s))
        return d


@functools.lru_cache(maxsize=1)
def default_response_table() -> tuple:
    """An illustrative Bayer response (Gaussian bands: B 460 nm, G 535 nm, R 600 nm) for spectra."""
    wl = np.linspace(380e-9, 780e-9, 81)

    def band(c, s):
        return np.exp(-0.5 * ((wl - c) / s) ** 2)

    r, g, b = band(600e-9, 35e-9), band(535e-9, 40e-9), band(460e-9, 30e-9)
    return tuple((float(w), float(x), float(y), float(z)) for w, x, y, z in zip(wl, r, g, b))


# -- raw chain --------------------------------------------------------------------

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


_FPN_CACHE: dict = {}


def fixed_pattern(p: SensorParams, shape: tuple) -> tuple:
    """The sensor's (PRNU gain map or None, DSNU offset map or None), float32, cached."""
    key = (p.prnu, p.dsnu_e, p.fixed_pattern_seed, tuple(shape))
    if key not in _FPN_CACHE:
        prnu = dsnu = None
        if p.prnu:
            g = fixed_pattern_rng(p.fixed_pattern_seed, 1).standard_normal(shape, dtype=np.float32)
            prnu = np.maximum(1.0 + np.float32(p.prnu) * g, 0.0).astype(np.float32)
        if p.dsnu_e:
            g = fixed_pattern_rng(p.fixed_pattern_seed, 2).standard_normal(shape, dtype=np.float32)
            dsnu = (np.float32(p.dsnu_e) * g).astype(np.float32)
        if len(_FPN_CACHE) > 4:
            _FPN_CACHE.clear()
        _FPN_CACHE[key] = (prnu, dsnu)
    return _FPN_CACHE[key]


_WORK = threading.local()
_SCALED: dict = {}


def _scaled(p: SensorParams, gain_map: np.ndarray, k: np.float32) -> np.ndarray:
    """``gain_map * k``, kept for the last few exposures (the PRNU map times the system gain)."""
    key = (p.prnu, p.fixed_pattern_seed, gain_map.shape, float(k))
    if key not in _SCALED:
        if len(_SCALED) > 4:
            _SCALED.clear()
        _SCALED[key] = (gain_map * k).astype(np.float32)
    return _SCALED[key]


def _buffers(shape: tuple, n: int) -> list:
    """``n`` float32 work arrays of ``shape``, kept per thread (a frame's 12 MB arrays are not
    allocated and page-faulted anew each time)."""
    key = tuple(shape)
    got = getattr(_WORK, "bufs", None)
    if got is None or got[0] != key or len(got[1]) < n:
        got = (key, [np.empty(key, np.float32) for _ in range(n)])
        _WORK.bufs = got
    return got[1][:n]


def gaussian_fill(out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Fill ``out`` (float32) with standard normal numbers.

    OpenCV's generator is several times faster than NumPy's for a whole frame; it
    is seeded from ``rng`` (so from the frame's own stream, all 64 bits of the
    root seed included) in the calling thread, whose generator OpenCV keeps apart.
    """
    cv2.setRNGSeed(int(rng.integers(1, 2 ** 31 - 1)))
    cv2.randn(out, 0.0, 1.0)
    return out


def _bloom_region(e: np.ndarray, p: SensorParams, line_axis: int) -> None:
    """Spill a share of the charge above full well to the neighbours along the readout direction (in place)."""
    fw = np.float32(p.full_well_e)
    over = e > fw
    if not over.any():
        return
    rows = np.flatnonzero(over.any(axis=1))
    cols = np.flatnonzero(over.any(axis=0))
    L = p.blooming_length_px
    reach = int(math.ceil(6 * L)) + 1
    y0, y1 = max(rows[0] - (reach if line_axis == 0 else 0), 0), min(rows[-1] + 1 + (reach if line_axis == 0 else 0),
                                                                     e.shape[0])
    x0, x1 = max(cols[0] - (reach if line_axis == 1 else 0), 0), min(cols[-1] + 1 + (reach if line_axis == 1 else 0),
                                                                     e.shape[1])
    sub = e[y0:y1, x0:x1]
    excess = np.maximum(sub - fw, 0.0)
    d = np.arange(-reach, reach + 1, dtype=np.float64)
    k = np.where(d == 0, 0.0, np.exp(-np.abs(d) / L))
    k = (p.blooming * k / k.sum()).astype(np.float32)
    kernel = k[:, None] if line_axis == 0 else k[None, :]
    spill = cv2.filter2D(excess, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    np.minimum(sub, fw, out=sub)
    sub += spill


def _bloom(e: np.ndarray, p: SensorParams, line_axis: int, regions=None) -> None:
    """Blooming: in the LED windows (where charge can overflow), then wherever else the well still overflows."""
    reach = int(math.ceil(6 * p.blooming_length_px)) + 1
    H, W = e.shape
    for (x0, y0, x1, y1) in regions or []:
        # Widen along the readout direction so the spill stays inside the region.
        if line_axis == 0:
            y0, y1 = max(y0 - reach, 0), min(y1 + reach, H)
        else:
            x0, x1 = max(x0 - reach, 0), min(x1 + reach, W)
        _bloom_region(e[y0:y1, x0:x1], p, line_axis)
    if float(e.max()) > p.full_well_e:
        _bloom_region(e, p, line_axis)


def gaussian_noise(shape: tuple, seed: int) -> np.ndarray:
    """A fresh (H, W) float32 array of standard normal numbers from OpenCV's generator seeded with ``seed``.

    Meant to run in a helper thread while the frame is composited (OpenCV keeps one
    generator per thread and releases the GIL): the result depends on ``seed`` only.
    """
    out = np.empty(shape, np.float32)
    cv2.setRNGSeed(int(seed))
    cv2.randn(out, 0.0, 1.0)
    return out


def raw_codes(p: SensorParams, radiance: np.ndarray, exposure_s: float, rng: np.random.Generator,
              exact_regions: list | None = None, line_axis: int = 0, bloom_regions: list | None = None,
              gaussian: np.ndarray | None = None) -> np.ndarray:
    """Turn a linear composite frame (each pixel its own CFA channel) into raw ADC codes.

    Parameters
    ----------
    p : SensorParams
        The sensor.
    radiance : (H, W) float array
        Exposure-weighted radiance (scene units) at each pixel's CFA channel; each
        line already carries its luminaires' on-fractions. Not modified.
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
        everywhere else.
    line_axis : int
        0 when readout lines are rows, 1 when they are columns (row noise and
        blooming follow the lines).
    bloom_regions : list of (x0, y0, x1, y1), optional
        Where charge can overflow (the LED windows): blooming is looked for there
        first (default ``exact_regions``), then wherever else the well overflows.
    gaussian : (H, W) float32 array, optional
        This frame's standard normal numbers, made beforehand (:func:`gaussian_noise`);
        drawn here from ``rng`` when omitted. Used up (overwritten).

    Returns
    -------
    (H, W) uint8 or uint16 array
        Codes 0 .. 2**adc_bits - 1, with the black-level pedestal.
    """
    shape = radiance.shape
    if bloom_regions is None:
        bloom_regions = exact_regions
    k = np.float32(p.electrons_per_unit(exposure_s))
    prnu, dsnu = fixed_pattern(p, shape)
    e, g, out = _buffers(shape, 3)
    if gaussian is not None:
        g = gaussian

    def normals():
        return g if gaussian is not None else gaussian_fill(g, rng)
    if prnu is None:
        np.multiply(np.asarray(radiance, np.float32), k, out=e)
    else:
        np.multiply(np.asarray(radiance, np.float32), _scaled(p, prnu, k), out=e)
    if p.dark_current_e:
        e += np.float32(p.dark_current_e)
    s = np.float32(p.read_noise_e)
    if p.shot_noise and p.shot_noise_model == "exact":
        out[:] = rng.poisson(e)
        if p.blooming:
            _bloom(out, p, line_axis, bloom_regions)
        if s > 0:
            out += normals() * s
    elif p.shot_noise:
        normals()
        np.add(e, s * s, out=out)
        cv2.sqrt(out, out)
        cv2.multiply(out, g, out)
        cv2.add(out, e, out)
        skewed = _skewed_interval(p.read_noise_e)
        if skewed is not None:
            # Skewness of Poisson(lam) + N(0, s2) is lam / (lam + s2)**1.5, largest
            # (0.385 / sigma_read) at lam = 2 s2; only this band needs the exact law.
            idx = np.flatnonzero((e > skewed[0]) & (e < skewed[1]))
            if idx.size:
                out.ravel()[idx] = rng.poisson(e.ravel()[idx]) + g.ravel()[idx] * s
        for (x0, y0, x1, y1) in exact_regions or []:
            out[y0:y1, x0:x1] = rng.poisson(e[y0:y1, x0:x1]) + g[y0:y1, x0:x1] * s
        if p.blooming:
            _bloom(out, p, line_axis, bloom_regions)
    else:
        out[:] = e
        if p.blooming:
            _bloom(out, p, line_axis, bloom_regions)
        if s > 0:
            out += gaussian_fill(g, rng) * s
    if dsnu is not None:
        # A fixed offset per pixel (dark-signal and offset non-uniformity), signed: the
        # pedestal shows both sides of it.
        out += dsnu
    if p.row_noise_e:
        n_lines = shape[line_axis]
        offs = (rng.standard_normal(n_lines) * p.row_noise_e).astype(np.float32)
        out += offs[:, None] if line_axis == 0 else offs[None, :]
    # Full well, then the ADC: the pedestal keeps dim pixels' noise above zero.
    scale = (p.max_code - p.black_level) / p.full_well_e * p.analog_gain
    if p.adc_bits <= 8:
        np.clip(out, 0.0, np.float32(p.full_well_e), out=out)
        return cv2.convertScaleAbs(out, alpha=scale, beta=p.black_level)
    np.minimum(out, np.float32(p.full_well_e), out=out)
    out *= np.float32(scale)
    out += np.float32(p.black_level)
    np.rint(out, out=out)
    np.clip(out, 0, p.max_code, out=out)
    return out.astype(np.uint16)


# -- configuration ------------------------------------------------------------------

def load_sensor(sec: Section, base: SensorParams | None = None) -> SensorParams:
    """Read a ``[sensor]`` table: a scene's sensor, or an override of ``base``.

    Every key is optional and defaults to ``base`` (or :class:`SensorParams`'s
    defaults); the bounds are the same for a scene file and an override. Keys and
    units: ``full_well_e``, ``read_noise_e``, ``dark_current_e``, ``dsnu_e``,
    ``row_noise_e`` (electrons); ``reference_fill`` (of full well),
    ``reference_radiance`` (scene units), ``reference_exposure_s`` (s);
    ``adc_bits``; ``gamma``; ``tone_curve`` (gamma, srgb); ``black_level`` (codes); ``prnu`` (relative);
    ``fixed_pattern_seed``; ``blooming`` (share, 0-1), ``blooming_length_px`` (px);
    ``cfa`` (none, RGGB, BGGR, GRBG, GBRG); ``response_rgb`` (3 x 3);
    ``response_nm`` with ``response_r``, ``response_g``, ``response_b``;
    ``output`` (grey, raw, rgb); ``demosaic`` (bilinear, vng, ea);
    ``white_balance_rgb``; ``auto_white_balance``; ``jpeg_quality`` (0 = PNG,
    1-100); ``auto_exposure``, ``auto_exposure_target`` (of full well),
    ``auto_exposure_percentile``, ``auto_exposure_range_s`` ([min, max] s);
    ``analog_gain`` (relative, 0.01-100: ISO over the calibration's ISO).
    Combinations that cannot work are refused here, before anything is rendered.
    """
    b = base or SensorParams()
    bits = sec.integer("adc_bits", b.adc_bits)
    if bits not in (8, 10, 12, 14, 16):
        raise sec.error("adc_bits", f"expected one of 8, 10, 12, 14, 16, got {bits}")
    max_code = (1 << bits) - 1
    cfa = sec.string("cfa", b.cfa, choices=("none", *CFA_ORDERS))
    # A new CFA (or none) brings its own default output: processed colour, or grey.
    default_output = b.output if cfa == b.cfa else ("grey" if cfa == "none" else "rgb")
    output = sec.string("output", default_output, choices=OUTPUTS)
    if cfa == "none" and output != "grey":
        raise sec.error("output", f"output '{output}' needs a colour filter array (cfa = RGGB, ...)")
    if cfa != "none" and output == "grey":
        raise sec.error("output", "a sensor with a colour filter array writes 'raw' or 'rgb'")
    resp = b.response_rgb
    if sec.has("response_rgb"):
        rows = sec.raw("response_rgb")
        if (not isinstance(rows, list) or len(rows) != 3 or
                any(not isinstance(r, list) or len(r) != 3 or
                    any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0
                        for x in r) for r in rows)):
            raise sec.error("response_rgb", "expected a 3 x 3 array of gains >= 0 (row: camera R, G, B; column: "
                            "light R, G, B)")
        if any(sum(r) <= 0 for r in rows):
            raise sec.error("response_rgb", "every camera channel needs a positive response to some light")
        resp = tuple(tuple(float(x) for x in r) for r in rows)
    table = b.response_table
    if any(sec.has(k) for k in ("response_nm", "response_r", "response_g", "response_b")):
        nm = sec.vector("response_nm", None, min=300.0, max=1100.0)
        chans = [sec.vector(k, None, min=0.0, max=1e6) for k in ("response_r", "response_g", "response_b")]
        if len(nm) < 2 or any(len(c) != len(nm) for c in chans):
            raise sec.error("response_r", f"response_r, _g, _b need as many values as response_nm ({len(nm)}), >= 2")
        if any(q <= p for p, q in zip(nm, nm[1:])):
            raise sec.error("response_nm", "expected strictly increasing wavelengths")
        table = tuple((w * 1e-9, r, g, bb) for w, r, g, bb in zip(nm, *chans))
    gamma = sec.number("gamma", b.gamma, min=0.1, max=10.0)
    tone = sec.string("tone_curve", b.tone_curve, choices=["gamma", "srgb"])
    if output == "raw" and (gamma != 1.0 or tone != "gamma"):
        raise sec.error("gamma" if gamma != 1.0 else "tone_curve", "raw output is linear: gamma must be 1 and "
                        "tone_curve 'gamma' (use output = 'rgb' for a processed image)")
    jpeg = sec.integer("jpeg_quality", b.jpeg_quality)
    if jpeg != 0 and not 1 <= jpeg <= 100:
        raise sec.error("jpeg_quality", f"expected 0 (PNG) or a JPEG quality 1-100, got {jpeg}")
    if jpeg and output != "rgb" and bits > 8:
        raise sec.error("jpeg_quality", f"JPEG holds 8 bits: {output} output of a {bits}-bit ADC would lose its low "
                        "bits (use adc_bits = 8 or output = 'rgb')")
    black = sec.number("black_level", b.black_level, min=0.0, max=max_code / 2)
    wb = sec.vector("white_balance_rgb", 3, list(b.white_balance_rgb), min=0.0, max=100.0)
    if min(wb) <= 0:
        raise sec.error("white_balance_rgb", f"expected three gains > 0, got {wb}")
    ae_range = sec.range("auto_exposure_range_s", b.auto_exposure_range_s, min=1e-7, max=1.0)
    if ae_range[0] <= 0:
        raise sec.error("auto_exposure_range_s", "the shortest exposure must be > 0 s")
    p = SensorParams(
        full_well_e=sec.number("full_well_e", b.full_well_e, min=1.0, max=1e9),
        read_noise_e=sec.number("read_noise_e", b.read_noise_e, min=0.0, max=1e6),
        reference_fill=sec.number("reference_fill", b.reference_fill, min=0.0, max=10.0, min_exclusive=True),
        reference_radiance=sec.number("reference_radiance", b.reference_radiance, min=0.0, min_exclusive=True,
                                      max=1e9),
        reference_exposure_s=sec.number("reference_exposure_s", b.reference_exposure_s, min=0.0,
                                        min_exclusive=True, max=1.0),
        adc_bits=bits,
        gamma=gamma,
        tone_curve=tone,
        dark_current_e=sec.number("dark_current_e", b.dark_current_e, min=0.0, max=1e9),
        shot_noise=sec.boolean("shot_noise", b.shot_noise),
        shot_noise_model=sec.string("shot_noise_model", b.shot_noise_model, choices=["hybrid", "exact"]),
        black_level=black,
        prnu=sec.number("prnu", b.prnu, min=0.0, max=0.5),
        dsnu_e=sec.number("dsnu_e", b.dsnu_e, min=0.0, max=1e6),
        fixed_pattern_seed=sec.integer("fixed_pattern_seed", b.fixed_pattern_seed, min=0, max=2 ** 63 - 1),
        row_noise_e=sec.number("row_noise_e", b.row_noise_e, min=0.0, max=1e6),
        blooming=sec.number("blooming", b.blooming, min=0.0, max=1.0),
        blooming_length_px=sec.number("blooming_length_px", b.blooming_length_px, min=0.1, max=1000.0),
        cfa=cfa,
        response_rgb=resp,
        response_table=table,
        output=output,
        demosaic=sec.string("demosaic", b.demosaic, choices=DEMOSAIC),
        white_balance_rgb=tuple(wb),
        auto_white_balance=sec.boolean("auto_white_balance", b.auto_white_balance),
        jpeg_quality=jpeg,
        auto_exposure=sec.boolean("auto_exposure", b.auto_exposure),
        auto_exposure_target=sec.number("auto_exposure_target", b.auto_exposure_target, min=0.01, max=1.0),
        auto_exposure_percentile=sec.number("auto_exposure_percentile", b.auto_exposure_percentile, min=50.0,
                                            max=100.0),
        auto_exposure_range_s=tuple(ae_range),
        analog_gain=sec.number("analog_gain", b.analog_gain, min=0.01, max=100.0),
    )
    sec.finish()
    return p


__all__ = ["SensorParams", "CFA_ORDERS", "OUTPUTS", "DEMOSAIC", "load_sensor", "raw_codes", "fixed_pattern",
           "gaussian_fill", "gaussian_noise", "default_response_table"]
