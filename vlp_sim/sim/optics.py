"""Lens optics applied to each basis image: PSF, defocus, bloom, veiling glare, vignetting (docs/design.md section 18).

Light reaches the sensor through the lens at every instant, and the rolling
shutter is the sensor's: the optics act on each luminaire's optical image (its
*basis*), never on the composited frame. A PSF therefore blurs a luminaire's
outline but not its stripes, which the sensor draws afterwards, as in real
photos. Every kernel here is normalised to unit sum (energy is conserved; what
falls outside the frame is lost, as on a real sensor).

- **PSF**: a Gaussian of ``psf_sigma_px`` (diffraction and aberrations) convolved
  with a **defocus** disc whose diameter follows from the thin lens: with
  aperture diameter A, focal length f, focus distance s_f and object distance d,
  the image of a point lies at v = f d / (d - f) and the blur disc on the sensor
  has diameter ``A |v_d - v_f| / v_d``, exact per luminaire (its own depth).
- **Bloom**: a share ``bloom_fraction`` of each luminaire's light spread as a
  Gaussian halo of ``bloom_sigma_px`` around it (scatter in the lens and cover
  glass: the soft glow around bright sources), at full resolution.
- **Veiling glare**: a share ``glare_fraction`` spread as a wide Gaussian of
  ``glare_sigma_px``; it is smooth, so it is computed on the reduced grid of the
  background.
- **Vignetting**: relative illumination ``cos(theta)**vignetting_cos_power``
  (4 is the natural cos^4 law of a thin lens) times an optional table over the
  field angle theta (the angle of the chief ray from the optical axis).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import Section

#: Gaussian kernels are cut at this many sigma (the tail beyond holds < 4e-6 of the peak).
GAUSS_CUT = 5.0


@dataclass(frozen=True)
class Optics:
    """Parameters of the lens (see the module docstring). Defaults: an ideal lens."""

    psf_sigma_px: float = 0.0
    aperture_diameter_m: float | None = None
    focus_distance_m: float | None = None
    bloom_fraction: float = 0.0
    bloom_sigma_px: float = 0.0
    glare_fraction: float = 0.0
    glare_sigma_px: float = 0.0
    vignetting_cos_power: float = 0.0
    vignetting_table: tuple = ()

    @property
    def has_defocus(self) -> bool:
        return self.aperture_diameter_m is not None and self.focus_distance_m is not None

    @property
    def has_vignetting(self) -> bool:
        return self.vignetting_cos_power != 0.0 or bool(self.vignetting_table)

    @property
    def ideal(self) -> bool:
        return (self.psf_sigma_px == 0.0 and not self.has_defocus and self.bloom_fraction == 0.0
                and self.glare_fraction == 0.0 and not self.has_vignetting)

    def defocus_diameter_px(self, depth_m: float, focal_length_m: float | None, focal_px: float) -> float:
        """Diameter (px) of the defocus disc of a point at ``depth_m`` along the axis (0 without defocus)."""
        if not self.has_defocus or focal_length_m is None:
            return 0.0
        f, A, sf, d = focal_length_m, self.aperture_diameter_m, self.focus_distance_m, float(depth_m)
        if d <= f:
            return 0.0
        v_f = f * sf / (sf - f)
        v_d = f * d / (d - f)
        c_m = A * abs(v_d - v_f) / v_d
        return float(c_m * focal_px / f)  # metres on the sensor -> pixels (pitch = f / f_px)

    def psf_radius_px(self, defocus_px: float = 0.0) -> float:
        """Radius (px) beyond which the PSF, bloom included, holds no light."""
        r = GAUSS_CUT * self.psf_sigma_px + 0.5 * defocus_px + 1.0
        if self.bloom_fraction > 0:
            r = max(r, GAUSS_CUT * self.bloom_sigma_px + 0.5 * defocus_px + 1.0)
        return r

    def to_dict(self) -> dict:
        return {"psf_sigma_px": self.psf_sigma_px, "aperture_diameter_m": self.aperture_diameter_m,
                "focus_distance_m": self.focus_distance_m, "bloom_fraction": self.bloom_fraction,
                "bloom_sigma_px": self.bloom_sigma_px, "glare_fraction": self.glare_fraction,
                "glare_sigma_px": self.glare_sigma_px, "vignetting_cos_power": self.vignetting_cos_power,
                "vignetting_table_deg": [[math.degrees(a), v] for a, v in self.vignetting_table]}


def parse_optics(sec: Section, base: Optics | None = None, *, width: int, height: int,
                 focal_length_m: float | None) -> Optics:
    """Read a ``[camera.optics]`` table (every key optional, defaults from ``base``).

    Keys and units: ``psf_sigma_px`` (px, >= 0); ``f_number`` (needs the camera's
    ``focal_length_m``) or ``aperture_diameter_m`` (m), with ``focus_distance_m``
    (m) for defocus; ``bloom_fraction`` (0-1) and ``bloom_sigma_px`` (px);
    ``glare_fraction`` (0-1) and ``glare_sigma_px`` (px); ``vignetting_cos_power``
    (0-8; 4 = natural); ``vignetting_deg`` / ``vignetting_value`` (field angle deg,
    relative illumination 0-1). A PSF or bloom whose kernel is wider than the frame
    is refused, as are a share without its width and a defocus without a focus
    distance.
    """
    b = base or Optics()
    short = min(width, height)
    sigma = sec.number("psf_sigma_px", b.psf_sigma_px, min=0.0, max=1e4)
    if 2 * GAUSS_CUT * sigma > short:
        raise sec.error("psf_sigma_px", f"a PSF of sigma {sigma:g} px ({2 * GAUSS_CUT * sigma:g} px across) is wider "
                        f"than the {width} x {height} frame")
    aperture = b.aperture_diameter_m
    if sec.has("f_number") and sec.has("aperture_diameter_m"):
        raise sec.error("f_number", "give f_number or aperture_diameter_m, not both")
    if sec.has("f_number"):
        n = sec.number("f_number", min=0.5, max=128.0)
        if focal_length_m is None:
            raise sec.error("f_number", "needs the camera's focal length in metres (camera.focal_length_m with "
                            "pixel_pitch_m); give aperture_diameter_m instead")
        aperture = focal_length_m / n
    aperture = sec.number("aperture_diameter_m", aperture, min=0.0, min_exclusive=True, max=1.0)
    focus = sec.number("focus_distance_m", b.focus_distance_m, min=0.0, min_exclusive=True, max=1e6)
    if aperture is not None and focus is None:
        raise sec.error("focus_distance_m", "defocus needs the focus distance (m) with the aperture")
    if focus is not None and aperture is None:
        raise sec.error("focus_distance_m", "defocus needs f_number or aperture_diameter_m with the focus distance")
    if focus is not None and focal_length_m is None:
        raise sec.error("focus_distance_m", "defocus needs the camera's focal length in metres "
                        "(camera.focal_length_m with pixel_pitch_m)")
    if focus is not None and focus <= 1.01 * focal_length_m:
        raise sec.error("focus_distance_m", f"{focus:g} m is inside the lens's focal length {focal_length_m:g} m")
    bf = sec.number("bloom_fraction", b.bloom_fraction, min=0.0, max=1.0, max_exclusive=True)
    bs = sec.number("bloom_sigma_px", b.bloom_sigma_px, min=0.0, max=1e4)
    if bf > 0 and bs <= 0:
        raise sec.error("bloom_sigma_px", "bloom_fraction > 0 needs a halo width bloom_sigma_px > 0")
    if 2 * GAUSS_CUT * bs > short:
        raise sec.error("bloom_sigma_px", f"a bloom halo of sigma {bs:g} px is wider than the {width} x {height} frame"
                        f" (use glare_* for frame-wide veiling glare)")
    gf = sec.number("glare_fraction", b.glare_fraction, min=0.0, max=1.0, max_exclusive=True)
    gs = sec.number("glare_sigma_px", b.glare_sigma_px, min=0.0, max=4.0 * max(width, height))
    if gf > 0 and gs <= 0:
        raise sec.error("glare_sigma_px", "glare_fraction > 0 needs a width glare_sigma_px > 0")
    if bf + gf >= 1.0:
        raise sec.error("glare_fraction", f"bloom_fraction + glare_fraction = {bf + gf:g} leaves no light in the "
                        "image itself (must be < 1)")
    cos_p = sec.number("vignetting_cos_power", b.vignetting_cos_power, min=0.0, max=8.0)
    table = b.vignetting_table
    if sec.has("vignetting_deg") or sec.has("vignetting_value"):
        xs = sec.vector("vignetting_deg", None, min=0.0, max=89.0)
        ys = sec.vector("vignetting_value", None, min=0.0, max=1.0)
        if len(xs) != len(ys) or len(xs) < 2:
            raise sec.error("vignetting_value", f"expected as many values as vignetting_deg ({len(xs)}), at least 2")
        if any(q <= p for p, q in zip(xs, xs[1:])) or xs[0] != 0.0:
            raise sec.error("vignetting_deg", "expected strictly increasing angles starting at 0 deg")
        table = tuple((math.radians(x), y) for x, y in zip(xs, ys))
    return Optics(sigma, aperture, focus, bf, bs, gf, gs, cos_p, table)


# -- kernels -----------------------------------------------------------------------

@functools.lru_cache(maxsize=64)
def disc_kernel(diameter_px: float) -> np.ndarray:
    """A uniform disc of ``diameter_px``, anti-aliased (8 x 8 samples per pixel), unit sum."""
    r = 0.5 * diameter_px
    n = int(math.ceil(r + 0.5))
    ss = 8
    u = (np.arange((2 * n + 1) * ss) + 0.5) / ss - (n + 0.5)
    x, y = np.meshgrid(u, u)
    cover = (x * x + y * y <= r * r).reshape(2 * n + 1, ss, 2 * n + 1, ss).mean(axis=(1, 3))
    return (cover / cover.sum()).astype(np.float32)


def gaussian_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur with zero outside the image (the window holds all the light)."""
    if sigma_px <= 0:
        return img
    k = 2 * int(math.ceil(GAUSS_CUT * sigma_px)) + 1
    return cv2.GaussianBlur(img, (k, k), sigma_px, borderType=cv2.BORDER_CONSTANT)


def apply_psf(img: np.ndarray, optics: Optics, defocus_px: float) -> np.ndarray:
    """The optical image of a window: PSF (Gaussian, defocus disc) and bloom, energy conserved.

    ``img`` is the window's pinhole image with enough margin for the kernels
    (:meth:`Optics.psf_radius_px`); light is never lost at its edges.
    """
    out = np.asarray(img, np.float32)
    if optics.psf_sigma_px > 0:
        out = gaussian_blur(out, optics.psf_sigma_px)
    if defocus_px >= 1.0:
        out = cv2.filter2D(out, -1, disc_kernel(round(defocus_px * 8) / 8), borderType=cv2.BORDER_CONSTANT)
    if optics.bloom_fraction > 0:
        out = (1.0 - optics.bloom_fraction) * out + optics.bloom_fraction * gaussian_blur(out, optics.bloom_sigma_px)
    return out.astype(np.float32, copy=False)


def vignetting_factor(optics: Optics, q2: np.ndarray) -> np.ndarray:
    """Relative illumination at undistorted normalised radius squared ``q2 = x_n**2 + y_n**2``."""
    q2 = np.asarray(q2, float)
    cos_t = 1.0 / np.sqrt(1.0 + q2)
    v = np.ones_like(q2)
    if optics.vignetting_cos_power:
        v = cos_t ** optics.vignetting_cos_power
    if optics.vignetting_table:
        xs, ys = zip(*optics.vignetting_table)
        v = v * np.interp(np.arccos(cos_t), xs, ys)
    return v


__all__ = ["Optics", "parse_optics", "GAUSS_CUT", "disc_kernel", "gaussian_blur", "apply_psf", "vignetting_factor"]
