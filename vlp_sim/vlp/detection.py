"""Finding rolling-shutter LED images and measuring their stripes (docs/design.md section 6, steps 1-3).

A PWM-driven LED seen by a rolling-shutter sensor is cut into bright and dark bands
across the rolling axis: every readout line ("row" below, whatever the rolling axis)
carries one on-fraction ``w(r)`` of the LED's light. :func:`detect_leds` turns a
frame, a render or a camera photo, into one :class:`LedObservation` per luminaire:

1. **Search** (:mod:`vlp_sim.vlp.candidates`): the frame is averaged down (2x2 area
   steps, about one threshold pass over it) and regions above a noise-based
   threshold are listed; a colour frame is converted to grey only where it is
   looked at. The readout direction, unless given, is voted from the stripes of the
   brightest regions. Regions that could be bands of one LED are joined into
   windows; regions over 1 MP (lit ceilings, windows) are reduced to their compact
   bright cores.
2. **Sharp discs** (:mod:`vlp_sim.vlp.disc`, inside each window at full resolution): threshold at
   half of the window's own bright level (never an absolute level: an LED lights
   the wall next to it at up to ~10 % of its brightness) and label the bright
   bands. A second, dimmer LED in the same window is searched for after blanking
   the first (if it reaches 20 % of its level). Bands whose cross-line extents
   overlap are merged into one LED when the edge points of both fit one circle, or
   one ellipse (a tilted camera), and the dark gaps between bands repeat as a PWM
   period does; per line, sub-pixel crossings of half the line's own level give the
   chord ends, and a circle (Kasa, then Gauss-Newton) or an ellipse through them
   gives the centre of the *whole* disc, even where its top or bottom lies in a
   dark stripe. The on-fraction profile (mean of the pixels wholly inside the disc
   on each line, over the plateau level) is cut at 0.5; rising and falling
   crossings, interpolated between lines, are fitted jointly as ``a + k P`` and
   ``a + k P + W``: ``P`` is the stripe period, ``W / P`` the duty ratio. The
   exposure blur (a linear ramp of ``T_exp / T_row`` lines) is symmetric, so the
   half-level crossings do not move with it.
3. **Luminaires that are no sharp discs** (:mod:`vlp_sim.vlp.envelope`): bulbs with a
   saturated core and glow, soft or vignetted lamps. Their dark stripes are filled
   along the rolling axis with their own period, the outline is an ellipse through
   the half-peak chord ends of the fully lit lines, and the stripes are measured on
   the envelope-normalised line profile (:mod:`vlp_sim.vlp.stripes`).
4. **Combination and report** (:mod:`vlp_sim.vlp.combine`): per window, the sharp-disc
   results stand where they explain the light; otherwise each luminaire takes the
   disc fitted inside it when there is a good one, its own outline when not. The
   period is the better determined of the disc's edge fit and the profile fit.
   A detection whose light goes on beyond its outline along the rolling axis, on its
   own columns, with its own stripes, is a piece of a streak (a reflection on a
   fixture) and is dropped (:func:`vlp_sim.vlp.combine.drop_streak_fragments`).
   Glow and reflections that repeat a brighter beacon's stripes are dropped
   (:func:`vlp_sim.vlp.envelope.suppress_glow`); steady lights are reported only as
   sharp, isolated discs, flagged.

The sharp-disc path of step 2 lives in :mod:`vlp_sim.vlp.disc`; what real photos
added lives in the three modules named in steps 1, 3 and 4.

Everything is computed in a "rolling frame" in which stripes are horizontal (the
image itself for ``rolling_axis="rows"``, its transpose for ``"columns"``) and
mapped back at the end, so the two axes give exactly transposed results.

Limitations (measured with the tests' synthetic frames):

- ``duty_ratio`` is blur-free only while both stripes are longer than the
  exposure blur ``e = T_exp / T_row`` lines; when ``D P < e`` the bright stripe
  never reaches full level and its half-level width is ``e``, so the duty reads
  ``e / P``. Saturated (clipped) LEDs read wider bright stripes, hence a larger
  duty; the period is unaffected.
- Designed for focused images: Gaussian optical blur up to sigma ~1.5 px keeps
  the centre error of confident detections under 0.1 px; beyond ~2 px, lines mix
  with their neighbours' chords and errors of ~0.5 px appear (the confidence drops
  with the measured rim width, and very soft rims are dropped as reflections).
- An LED dimmer than 20 % of a brighter one in the same window (overlapping across
  the lines and less than ~200 lines away along them) is taken for wall glow.
- An LED shorter than about 1.5 of its stripe periods shows stripes but no period
  (``stripe_period_rows`` 0); when it also lies partly in a dark stripe, its visible
  part fits a disc poorly and it may not be reported at all.
- The readout direction is voted from stripes; a frame whose LEDs all show fewer
  than about two stripes gets ``"rows"``.
- The centre is that of the fitted ellipse; under perspective the image of the
  LED's centre is off it by ~(r/Z)^2 f tan(tilt), ~0.05 px for the paper's rig at 5
  degrees of tilt.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import VlpSimError
from . import combine, envelope, search_kernels, stripes
from .candidates import (AXIS_DECISIVE, AXIS_MARGIN, MAX_BLOBS, VOTE_BLOBS, Frame, find_blobs, noise_threshold,
                         reduced_threshold, reduction_factor, vote_axis)
from .disc import MAX_DARK_GAP

__all__ = ["LedObservation", "detect_leds", "compile_kernels", "work_limit", "WorkBudget", "DetectionCapWarning", "FEATURES_PAPER",
           "FEATURES_EXTENDED", "WORK_UNITS_BASE", "WORK_UNITS_PER_MP"]

#: Work allowed for one frame (:func:`work_limit`), in the units of
#: :class:`WorkBudget` (one unit: about one window's sharp-disc
#: pass): a base (a frame of nine peaked, glowing bulbs needs ~80-100) plus a share
#: per megapixel (the development photos use up to 419 of their 1838; a 1024 x 768 hall
#: frame of 15 luminaires 187 of its 199). The stated bound of docs/design.md
#: section 15 (no hostile frame over 100 clean frames) held at these limits before the
#: clean path was compiled; it does not today (the figures are there).
WORK_UNITS_BASE = 160.0
WORK_UNITS_PER_MP = 50.0


class WorkBudget:
    """Work units left for one frame's analysis (detection's bound on work, docs/design.md section 15).

    One unit is about one window's sharp-disc pass (:data:`vlp_sim.vlp.combine.WINDOW_COST`); a disc
    measured costs :data:`vlp_sim.vlp.disc.DISC_COST`, a stripe fit of its profile
    :data:`vlp_sim.vlp.combine.STRIPES_COST`, a luminaire of the envelope path
    :data:`vlp_sim.vlp.envelope.LUMINAIRE_COST`. The steps ask before they start
    (:meth:`take`); what is refused is skipped and counted.

    Parameters
    ----------
    units : float
        Units available.
    """

    def __init__(self, units: float):
        self.total = float(units)
        self.left = float(units)
        self.refused = 0

    def take(self, cost: float) -> bool:
        """Spend ``cost`` units if they are left (True), else refuse and count it (False)."""
        if self.left < cost:
            self.refused += 1
            return False
        self.left -= cost
        return True

    def spend(self, cost: float) -> None:
        """Spend ``cost`` units unconditionally (a step that cannot stop half way)."""
        self.left -= cost


class DetectionCapWarning(UserWarning):
    """Issued by :func:`detect_leds` when its work cap skipped candidates (``stats`` says which)."""

#: Names of :meth:`LedObservation.features` columns for ``kind="paper"``.
FEATURES_PAPER = ("area_px", "bright_stripes", "duty_ratio")
#: Names of :meth:`LedObservation.features` columns for ``kind="extended"``.
FEATURES_EXTENDED = FEATURES_PAPER + ("stripe_period_rows", "radius_px", "stripe_frequency_per_row",
                                      "period_measured")

_P_MAX = 200.0       # longest stripe period searched (lines)


@dataclass(frozen=True)
class LedObservation:
    """One luminaire image found in a frame.

    Coordinates follow OpenCV: pixel (0, 0) is centred at (u, v) = (0.0, 0.0),
    u to the right, v down. "Lines" are the readout lines: image rows when
    ``rolling_axis`` is ``"rows"``, image columns when it is ``"columns"``.

    Attributes
    ----------
    center_px : tuple of float
        (u, v) of the centre of the luminaire's image (px), from an outline fit that
        does not depend on the stripe phase: for a sharp disc, the disc or ellipse
        through its chord ends; for a luminaire that is none (a bulb with a saturated
        core and glow, a soft or vignetted lamp), the ellipse through the half-peak
        crossings of its fully lit lines (``method``). Not the centroid of the
        bright stripes.
    bbox : tuple of int
        (u0, v0, u1, v1): inclusive pixel bounds of the fitted outline, clipped to the
        image.
    area_px : float
        Area of the fitted (whole) outline, ``pi a b`` (px^2); for a disc cut by the
        border this is the area of the whole fitted disc, not of its visible part.
    bright_stripes : int
        Number of bright stripes crossing the outline (partial ones at its ends
        included).
    duty_ratio : float
        Bright fraction along the rolling axis, in [0, 1]: ``W / P`` from the stripe
        edges of a sharp disc when its period is measured (blur-free); else the bright
        fraction of the fitted stripe waveform (envelope path) or of the disc's lines
        above half the plateau.
    stripe_period_rows : float
        Stripe period in lines along the rolling axis (sub-line precision); 0.0 when it
        cannot be measured (an LED image shorter than about 1.5 periods, edges that do
        not repeat) and always for a steady light (``is_beacon`` False). Estimated by
        the edge-time fit of a sharp disc when that is precise (4+ edges, standard
        error under 0.3 %), else by the envelope-normalised harmonic fit of
        :mod:`vlp_sim.vlp.stripes` on the disc's or the luminaire's line profile, which
        ever has the smaller standard error.
    confidence : float
        In [0, 1]. Beacons: 0.95 times quality factors. For a sharp disc, the rim
        residual, rim sharpness, point count and how well the visible arc fixes the
        centre (a good fit gives >= 0.6); 0.55 instead of 0.95 when stripes are seen
        but the period cannot be measured. For a luminaire outlined by its envelope,
        the centre's standard error from the outline fit and the stripes' clarity
        (contrast, variance explained, periods spanned, relative standard error of the
        period); such a luminaire is reported only from 0.3. Steady lights (not
        beacons): at most 0.45, ``0.45 x (1 - diameter / 150 px)`` times the fit
        quality for a sharp disc (an LED smaller than one stripe period, or a lamp
        that is not modulated). Halved when the outline is cut by the image border.
        Below 0.3: probably not usable as an LED.
    touches_border : bool
        The region reaches the image border or the fitted outline extends past it.
    radius_px : float
        Fitted outline radius (px); for an ellipse, ``sqrt(a b)``.
    rolling_axis : {"rows", "columns"}
        The readout direction used (given, or found by ``rolling_axis="auto"``).
    period_std_rows : float
        Standard error of ``stripe_period_rows`` (lines): from the residuals of the
        edge-time fit (its covariance, the residual standard deviation at least 0.01
        line), or from the harmonic fit's covariance inflated for correlated residuals
        (:mod:`vlp_sim.vlp.stripes`). Statistical only: a wrong row time or a lamp off its
        nominal frequency is not in it. 0.0 when there is no period.
    is_beacon : bool
        The light is modulated: stripes seen (a period measured, or a dark stripe or a
        sharp exposure step inside a disc too short for one). False for a steady lamp,
        which is reported only as a sharp isolated disc, with a confidence under 0.5
        and no period.
    stripe_contrast : float
        Peak-to-peak of the stripes relative to the luminaire's brightness envelope
        (about 1 when the dark stripes are dark, 0 for steady light; 0.0 when not
        measured).
    mean_bgr : tuple of float
        Mean (B, G, R) of the lit pixels (inside the outline, above half its level),
        in image units; three equal values for a grey frame.
    method : {"disc", "envelope"}
        Which outline gave the centre: the sharp-disc fit, or the brightness envelope.
    """

    center_px: tuple
    bbox: tuple
    area_px: float
    bright_stripes: int
    duty_ratio: float
    stripe_period_rows: float
    confidence: float
    touches_border: bool
    radius_px: float
    rolling_axis: str = "rows"
    period_std_rows: float = 0.0
    is_beacon: bool = True
    stripe_contrast: float = 0.0
    mean_bgr: tuple = (0.0, 0.0, 0.0)
    method: str = "disc"

    @classmethod
    def _of(cls, fields: dict) -> "LedObservation":
        """An observation from a dict of all its fields, in order (what :func:`detect_leds`
        makes; a frozen dataclass's ``__init__`` sets each field through
        ``object.__setattr__``, ~3 x slower)."""
        if fields.keys() != cls.__dataclass_fields__.keys():
            raise VlpSimError(f"LedObservation: fields {sorted(fields)} given, {sorted(cls.__dataclass_fields__)} expected")
        obs = object.__new__(cls)
        obs.__dict__.update(fields)
        return obs

    def features(self, kind: str = "paper") -> np.ndarray:
        """Feature vector for the LED-ID classifier.

        Parameters
        ----------
        kind : {"paper", "extended"}
            ``"paper"``: the paper's three, ``[area_px, bright_stripes, duty_ratio]``
            (px^2, count, fraction). ``"extended"`` appends

            - ``stripe_period_rows`` (lines): does not change with distance;
            - ``radius_px`` (px): scale of the image, pairs with the stripe count;
            - ``stripe_frequency_per_row`` = 1 / period (1/line, 0.0 when the period
              is unknown): proportional to the PWM frequency, so linear classifiers
              separate frequencies evenly;
            - ``period_measured`` (1.0 or 0.0): whether the two period columns hold a
              measurement, so a classifier can discount the zeros.

        Returns
        -------
        ndarray of float64, shape (3,) or (7,)
            In the order of :data:`FEATURES_PAPER` / :data:`FEATURES_EXTENDED`.
        """
        base = [self.area_px, float(self.bright_stripes), self.duty_ratio]
        if kind == "paper":
            return np.array(base, float)
        if kind == "extended":
            p = self.stripe_period_rows
            return np.array(base + [p, self.radius_px, 1.0 / p if p > 0 else 0.0, 1.0 if p > 0 else 0.0], float)
        raise VlpSimError(f"features: kind must be 'paper' or 'extended', got {kind!r}")


# ------------------------------------------------------------------------- public


def compile_kernels() -> None:
    """Compile (or load from Numba's cache) every kernel the detector calls.

    :mod:`vlp_sim.vlp.disc_kernels`, :mod:`vlp_sim.vlp.profile_kernels`,
    :mod:`vlp_sim.vlp.frame_kernels`, :mod:`vlp_sim.vlp.search_kernels`,
    :mod:`vlp_sim.vlp.window_kernels` and :mod:`vlp_sim.vlp.grey_window_kernels` compile
    on first use, once per install and argument type (~80 s on a 2-core machine);
    ``bootstrap.sh`` calls this so that no later command pays it. It runs
    :func:`detect_leds` on small synthetic frames (a striped disc and a striped
    ellipse; 8-bit, 16-bit and float; both readout directions) and
    :func:`vlp_sim.vlp.stripes.measure_stripes` on a striped profile. (Numba's
    ``compile(signature)`` would not do: a later call does not find what it cached.)
    Once per process: later calls return at once. Returns nothing.
    """
    global _KERNELS_READY
    if _KERNELS_READY:
        return
    yy, xx = np.mgrid[0:240, 0:320].astype(np.float32)
    bright = (np.arange(240) // 6) % 2 == 0
    disc = ((xx - 90) ** 2 + (yy - 120) ** 2 < 40 ** 2)
    ellipse = (((xx - 230) / 45) ** 2 + ((yy - 110) / 30) ** 2 < 1)
    img = (10 + 200 * ((disc | ellipse) & bright[:, None])).astype(np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for frame in (img, img.astype(np.uint16) * 16, img.astype(np.float32) / 255, np.ascontiguousarray(img.T)):
            detect_leds(frame)
    lines = np.arange(200)
    stripes.measure_stripes((100.0 * np.exp(-((lines - 100) / 60.0) ** 2) * ((lines // 7) % 2)).astype(np.float32))
    _KERNELS_READY = True


_KERNELS_READY = False


def work_limit(height: int, width: int) -> float:
    """Work units :func:`detect_leds` may spend on an ``height`` x ``width`` frame:
    ``WORK_UNITS_BASE + WORK_UNITS_PER_MP * megapixels``."""
    return WORK_UNITS_BASE + WORK_UNITS_PER_MP * height * width / 1e6


def detect_leds(image: np.ndarray, rolling_axis: str = "auto", *, min_diameter_px: float = 10,
                max_diameter_px: float = 2500, threshold: float | None = None,
                stats: dict | None = None) -> list[LedObservation]:
    """Find the LED images of a rolling-shutter frame and measure their stripes.

    Parameters
    ----------
    image : ndarray
        Grey (H x W) or BGR / BGRA (H x W x 3 / 4) frame: uint8, uint16, or float32 /
        float64 scaled to [0, 1]. Renders and camera photos alike: JPEG, colour
        casts, blooming, saturated cores, soft-edged and peaked luminaires, uneven
        LED brightness.
    rolling_axis : {"auto", "rows", "columns"}
        ``"rows"``: each image row is read at one time, stripes are horizontal bands;
        ``"columns"``: each column is, stripes are vertical (transpose semantics: the
        results are those of the transposed image, transposed back). ``"auto"``
        (default): found from the stripes (:func:`vlp_sim.vlp.candidates.vote_axis`),
        ``"rows"`` when the frame shows none; each observation says which was used.
    min_diameter_px, max_diameter_px : float
        Range of fitted diameters (px) kept. The search runs on a copy reduced so
        that an LED of ``min_diameter_px`` (at least 10 px) still spans 2.5 pixels.
    threshold : float, optional
        Absolute candidate threshold in image units (DN, or [0, 1] for floats). By
        default ``background + max(8 sigma, 4 % of full scale)`` from a sparse sample
        of the frame (full scale: 255, the smallest of 2^{8,10,12,14,16}-1 holding a
        uint16 frame's maximum, or 1.0). Only the search uses it: windows whose
        pixels all stay at or below it are skipped, and outlines are always cut at
        half of each luminaire's own level.
    stats : dict, optional
        Filled with what the search found and what the work cap skipped (a frame of
        hundreds of candidates, texture, a hostile input): ``blobs`` (candidate
        regions found), ``blobs_kept`` (at most :data:`vlp_sim.vlp.candidates.MAX_BLOBS`,
        the least promising dropped), ``windows``, ``windows_analysed``,
        ``windows_skipped`` (windows are analysed brightest first while the work
        limit :func:`work_limit` lasts), ``work_limit``, ``work_used`` (units),
        ``steps_refused`` (discs or luminaires inside windows not measured) and
        ``capped`` (anything skipped). When ``capped``, a
        :class:`DetectionCapWarning` is issued too.

    Returns
    -------
    list of LedObservation
        Sorted by (v, u) of the centre. One per luminaire: the bands of one LED, its
        glow and the reflections that repeat its stripes are one detection. Steady
        (unmodulated) lights are reported only when they are sharp discs, flagged
        ``is_beacon=False`` with a confidence below 0.5 and no period; soft unstriped
        regions (reflections, lit walls) and regions outside the diameter range are
        dropped.

    Raises
    ------
    VlpSimError
        Empty array, wrong number of dimensions or channels, unsupported dtype,
        non-finite float values, or bad parameters.
    """
    if rolling_axis not in ("auto", "rows", "columns"):
        raise VlpSimError(f"detect_leds: rolling_axis must be 'auto', 'rows' or 'columns', got {rolling_axis!r}")
    try:
        d_min, d_max = float(min_diameter_px), float(max_diameter_px)
    except (TypeError, ValueError):
        raise VlpSimError("detect_leds: min_diameter_px and max_diameter_px must be numbers") from None
    if not (math.isfinite(d_min) and math.isfinite(d_max) and 0 <= d_min <= d_max):
        raise VlpSimError(f"detect_leds: need 0 <= min_diameter_px <= max_diameter_px, got {d_min}, {d_max}")
    if threshold is not None:
        try:
            thr_user = float(threshold)
        except (TypeError, ValueError):
            raise VlpSimError(f"detect_leds: threshold must be a number, got {threshold!r}") from None
        if not math.isfinite(thr_user):
            raise VlpSimError(f"detect_leds: threshold must be finite, got {threshold!r}")
    frame = Frame(image)
    H, W = frame.H, frame.W
    if H < 2 or W < 2:
        return []
    max_gap = int(min(MAX_DARK_GAP, d_max))
    bg, sigma, thr, floor, n_blobs, n_kept, axis, boxes = _search(frame, rolling_axis, d_min, max_gap,
                                                                  None if threshold is None else thr_user)
    budget = WorkBudget(work_limit(H, W))
    info = {"blobs": n_blobs, "blobs_kept": n_kept, "windows": 0, "windows_analysed": 0,
            "windows_skipped": 0, "work_limit": budget.total, "work_used": 0.0, "steps_refused": 0,
            "capped": n_blobs > n_kept}
    if stats is not None:
        stats.clear()
        stats.update(info)
    if not n_kept:
        return []
    roll_rows = axis == "rows"
    shape_rf = (H, W) if roll_rows else (W, H)
    found = []
    analysed = 0
    for box in boxes:
        # Brightest first, while the work limit lasts.
        if not budget.take(combine.window_cost(box)):
            continue
        analysed += 1
        found.extend(combine.window(frame, box, roll_rows, shape_rf, sigma, floor, thr, d_min, d_max, _P_MAX,
                                    budget))
    info.update(windows=len(boxes), windows_analysed=analysed, windows_skipped=len(boxes) - analysed,
                work_used=round(budget.total - budget.left, 2), steps_refused=budget.refused)
    info["capped"] = bool(info["capped"] or info["windows_skipped"] or info["steps_refused"])
    if stats is not None:
        stats.update(info)
    if info["capped"]:
        warnings.warn(DetectionCapWarning(
            f"detect_leds: work cap reached on a {W} x {H} frame: {info['blobs_kept']} of {info['blobs']} candidate "
            f"regions kept, {analysed} of {len(boxes)} windows analysed, {budget.refused} steps refused "
            f"(limit {budget.total:.0f} work units); the least promising were skipped"), stacklevel=2)
    found = [m for m in _dedupe(found) if combine.keep(m)]
    for m in found:
        m.setdefault("period_std", 0.0)
        m.setdefault("phase_line", math.nan)
        m["period"] = m["period"] if m["beacon"] else 0.0
    found = combine.drop_streak_fragments(frame, roll_rows, found)
    found = envelope.suppress_glow(found)
    obs = []
    Hr, Wr = shape_rf
    for m in found:
        c, r = m["c"], m["r_"]
        # Pixel i covers [i - 0.5, i + 0.5): the pixels the disc's extent reaches.
        c0 = min(max(math.floor(c - m["ext_c"] + 0.5), 0), Wr - 1)
        c1 = min(max(math.floor(c + m["ext_c"] + 0.5), 0), Wr - 1)
        rr0 = min(max(math.floor(r - m["ext_r"] + 0.5), 0), Hr - 1)
        rr1 = min(max(math.floor(r + m["ext_r"] + 0.5), 0), Hr - 1)
        if roll_rows:
            center, bbox = (c, r), (c0, rr0, c1, rr1)
        else:
            center, bbox = (r, c), (rr0, c0, rr1, c1)
        beacon = bool(m["beacon"])
        contrast = m.get("contrast", math.nan)
        # (math.floor gives ints: bbox is a tuple of ints.)
        obs.append(LedObservation._of({
            "center_px": (float(center[0]), float(center[1])), "bbox": bbox,
            "area_px": float(m["area"]), "bright_stripes": int(m["stripes"]), "duty_ratio": float(m["duty"]),
            "stripe_period_rows": float(m["period"]), "confidence": float(min(max(m["conf"], 0.0), 1.0)),
            "touches_border": bool(m["touch"]), "radius_px": float(m["radius"]), "rolling_axis": axis,
            "period_std_rows": float(m["period_std"]) if beacon and m["period"] > 0 else 0.0,
            "is_beacon": beacon, "stripe_contrast": float(contrast) if math.isfinite(contrast) else 0.0,
            "mean_bgr": combine.mean_bgr(frame, bbox, center, m), "method": m.get("method", "disc")}))
    obs.sort(key=lambda o: (o.center_px[1], o.center_px[0]))
    return obs


_AXIS_MODES = {"auto": 0, "rows": 1, "columns": 2}


def _search(frame, rolling_axis, d_min, max_gap, threshold, compiled=True):
    """Step 1 (module docstring): the frame's levels, its candidate regions, the readout
    direction and the windows to analyse.

    Returns
    -------
    (bg, sigma, thr, floor, n_blobs, n_kept, axis, boxes)
        Background, noise sigma, candidate threshold and least LED level (image units);
        candidate regions found and kept; ``"rows"`` or ``"columns"`` (None when no region
        was kept); the windows (r0, r1, c0, c1) in the rolling frame, brightest first.
        ``compiled=False`` takes the Python steps for 8-bit grey frames too (the reference
        of :func:`vlp_sim.vlp.search_kernels.search_u8`'s tests).
    """
    H, W = frame.H, frame.W
    s = reduction_factor(H, W, d_min)
    R = frame.reduced(s)
    if compiled and threshold is None and frame.img.ndim == 2 and frame.img.dtype == np.uint8:
        # An 8-bit grey frame: the steps below in one call, with the same values.
        st, bg, sigma, thr, floor, _, n_blobs, n_kept, rows, boxes = search_kernels.search_u8(
            frame.img, R, s, _AXIS_MODES[rolling_axis], MAX_BLOBS, max_gap, VOTE_BLOBS, AXIS_MARGIN,
            AXIS_DECISIVE, combine.BIG_WINDOW, combine.BIG_AREA, combine.GREEDY_BOXES)
        if st == search_kernels.SEARCH_NO_BLOBS:
            return bg, sigma, thr, floor, n_blobs, 0, None, []
        if st == search_kernels.SEARCH_OK:
            return (bg, sigma, thr, floor, n_blobs, n_kept, "rows" if rows else "columns",
                    [tuple(b) for b in boxes.tolist()])
    peak_r = float(cv2.minMaxLoc(R)[1])
    bg, sigma, thr, floor = noise_threshold(frame, peak_r)
    if threshold is not None:
        thr = threshold
        floor = max(min(floor, 0.5 * (thr - bg)), 0.0)
    floor = max(floor, 4.0 * sigma)
    # Averaging over s x s pixels dilutes a striped LED to about its duty times its
    # level (and the noise by s): search the reduced copy at a lower threshold.
    thr_r = thr if s == 1 else bg + 0.4 * (thr - bg)
    if s > 1 and threshold is None:
        thr_r = max(thr_r, reduced_threshold(R, peak_r))
    counts = {}
    blobs = find_blobs(R, thr_r, s, H, W, MAX_BLOBS, counts)
    if not blobs:
        return bg, sigma, thr, floor, counts["blobs"], 0, None, []
    axis = rolling_axis if rolling_axis != "auto" else vote_axis(frame, blobs, bg)
    roll_rows = axis == "rows"
    shape_rf = (H, W) if roll_rows else (W, H)
    boxes = combine.windows(blobs, roll_rows, shape_rf, max_gap, R, bg, thr_r, s)
    order = sorted(((-_window_peak(R, box, roll_rows, s), box) for box in boxes), key=lambda t: t[0])
    return bg, sigma, thr, floor, counts["blobs"], len(blobs), axis, [box for _, box in order]


def _window_peak(R, box, roll_rows, s):
    """Brightest reduced pixel of a rolling-frame window: how promising it is."""
    r0, r1, c0, c1 = box
    v0, v1, u0, u1 = (r0, r1, c0, c1) if roll_rows else (c0, c1, r0, r1)
    sub = R[v0 // s:max(-(-v1 // s), v0 // s + 1), u0 // s:max(-(-u1 // s), u0 // s + 1)]
    return float(cv2.minMaxLoc(sub)[1]) if sub.size else 0.0


def _dedupe(found):
    """Drop detections whose centre lies inside a more confident one's disc (a blooming
    halo or a rim found again when dimmer LEDs are searched for)."""
    found = sorted(found, key=lambda m: -m["conf"])
    keep = []
    for m in found:
        if any((m["c"] - k["c"]) ** 2 + (m["r_"] - k["r_"]) ** 2 < (0.6 * max(k["radius"], m["radius"])) ** 2
               for k in keep):
            continue
        keep.append(m)
    return keep
