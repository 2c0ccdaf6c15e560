"""Luminaires as scene data: shape, emission profile over the face, angular pattern, colour, drive response.

A luminaire is a flat, downward-facing emitting face (docs/design.md section 17):

- **shape**: ``disc``, ``rectangle`` (a square panel when both sides are equal),
  ``ring`` (an annulus) or ``superellipse`` (the Lame curve
  ``|a/A|**n + |b/B|**n <= 1``), turned by ``yaw_deg`` about the vertical;
- **profile** over the face, as a function of the normalised radius
  ``rho`` (0 at the centre, 1 on the rim, following the shape: ``r/R`` for a
  disc or ring, ``max(|a|/A, |b|/B)`` for a rectangle, the Lame radius for a
  superellipse): ``uniform`` (a diffuser), ``peaked`` (a bulb: a hot core with
  a fall-off, ``edge_level + (1 - edge_level) exp(-(rho / peak_sigma)**p / 2)``
  with ``p = peak_exponent``: 2 is Gaussian, 1 exponential, as the frosted bulbs
  of the Luxapose photos, whose brightness halves every few pixels), or
  ``table`` (a measured radial profile, linearly interpolated);
- **angular pattern**: Lambertian of order m (intensity ``I(theta) = I0
  cos(theta)**m``, i.e. radiance ``cos(theta)**(m - 1)``; m = 1 is a perfect
  diffuser) or a table of relative intensity ``I(theta) / I0``;
- **colour** (linear RGB gains of the light) or a **spectrum** (read through
  the sensor's spectral response), a **drive response** (rise and fall times,
  :class:`~vlp_sim.sim.led.DriveResponse`) and a **dimming** level (a scale of
  the radiance).

``radiance`` (of :class:`~vlp_sim.sim.scene.Led`) is the radiance at the face's
centre seen head-on, fully on and undimmed; the sensor is calibrated against
1.0. The camera sees the face through :mod:`vlp_sim.sim.raster`, which
evaluates all of this per ray, exactly. The room's reflections come from
Mitsuba, which models the shape (a mesh built here) but not a profile or an
angular pattern on an area emitter: there the face emits uniformly, as a
Lambertian emitter of the same total flux (:func:`flux_radiance`). The
reflections are dim and smooth, and a luminaire's flux, not how it spreads
over a few centimetres of face, sets them.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..config import Section
from .led import DriveResponse

SHAPES = ("disc", "rectangle", "ring", "superellipse")
PROFILES = ("uniform", "peaked", "table")
ANGULAR = ("lambertian", "table")


@dataclass(frozen=True)
class Luminaire:
    """What a luminaire looks like (see the module docstring).

    Parameters
    ----------
    shape : {"disc", "rectangle", "ring", "superellipse"}
    size_m : (2,) tuple or None
        Width and depth (m) along the face's own axes; None takes the LED's
        ``diameter_m`` for both (a disc, a square panel).
    inner_ratio : float
        Ring only: inner diameter / outer diameter, in [0, 1).
    exponent : float
        Superellipse only: the Lame exponent n (2 = ellipse, large = rectangle).
    yaw_rad : float
        Rotation of the face's axes about the vertical (rad).
    profile : {"uniform", "peaked", "table"}
    peak_sigma : float
        Peaked: the core's width in units of the face's half size.
    peak_exponent : float
        Peaked: the fall-off's exponent p (2 Gaussian, 1 exponential), 0.2-8.
    edge_level : float
        Peaked: radiance far from the core relative to the centre, in [0, 1].
    profile_table : tuple of (rho, value)
        Table profile: normalised radius in [0, 1] and relative radiance.
    angular : {"lambertian", "table"}
    lambertian_order : float
        Order m of the Lambertian pattern (1 = perfect diffuser).
    angular_table : tuple of (theta_rad, relative intensity)
        Table pattern: intensity relative to the axis, linearly interpolated.
    color_rgb : (3,) tuple
        Linear RGB gains of the light (the camera's R, G, B channels see these times
        the sensor's ``response_rgb``); grey sensors use their mean.
    spectrum : tuple of (wavelength_m, value)
        Relative spectral radiance; when given it replaces ``color_rgb`` and is read
        through the sensor's spectral response.
    response : DriveResponse
        Rise and fall of the light output.
    dimming : float
        Scale of the radiance, in (0, 1].
    """

    shape: str = "disc"
    size_m: tuple | None = None
    inner_ratio: float = 0.5
    exponent: float = 4.0
    yaw_rad: float = 0.0
    profile: str = "uniform"
    peak_sigma: float = 0.35
    edge_level: float = 0.0
    profile_table: tuple = ()
    angular: str = "lambertian"
    lambertian_order: float = 1.0
    angular_table: tuple = ()
    color_rgb: tuple = (1.0, 1.0, 1.0)
    spectrum: tuple = ()
    response: DriveResponse = field(default_factory=DriveResponse)
    dimming: float = 1.0
    peak_exponent: float = 2.0

    @property
    def is_default_disc(self) -> bool:
        """A uniform Lambertian disc (what every luminaire was before shapes existed)."""
        return (self.shape == "disc" and self.profile == "uniform" and self.angular == "lambertian"
                and self.lambertian_order == 1.0)

    def to_dict(self) -> dict:
        d = {"shape": self.shape, "size_m": list(self.size_m) if self.size_m else None,
             "yaw_deg": math.degrees(self.yaw_rad), "profile": self.profile, "angular": self.angular,
             "lambertian_order": self.lambertian_order, "color_rgb": list(self.color_rgb),
             "rise_time_s": self.response.rise_time_s, "fall_time_s": self.response.fall_time_s,
             "dimming": self.dimming}
        if self.shape == "ring":
            d["inner_ratio"] = self.inner_ratio
        if self.shape == "superellipse":
            d["exponent"] = self.exponent
        if self.profile == "peaked":
            d.update(peak_sigma=self.peak_sigma, peak_exponent=self.peak_exponent, edge_level=self.edge_level)
        if self.profile == "table":
            d["profile_table"] = [list(r) for r in self.profile_table]
        if self.angular == "table":
            d["angular_table_deg"] = [[math.degrees(a), v] for a, v in self.angular_table]
        if self.spectrum:
            d["spectrum_nm"] = [[w * 1e9, v] for w, v in self.spectrum]
        return d


#: Keys of a luminaire table (also accepted in a ``[[leds]]`` table, where they override its type).
LUMINAIRE_KEYS = ("shape", "size_m", "inner_ratio", "exponent", "yaw_deg", "profile", "peak_sigma", "peak_exponent",
                  "edge_level",
                  "profile_radius", "profile_value", "angular", "lambertian_order", "angular_deg",
                  "angular_intensity", "color_rgb", "spectrum_nm", "spectrum_value", "rise_time_s", "fall_time_s",
                  "dimming")


def _table(sec: Section, xkey: str, ykey: str, base: tuple, *, xmin: float, xmax: float, ymin: float = 0.0,
           ymax: float = 1e6, xscale: float = 1.0, what: str) -> tuple:
    """A table given as two arrays of equal length with strictly increasing x."""
    if not (sec.has(xkey) or sec.has(ykey)):
        return base
    if not (sec.has(xkey) and sec.has(ykey)):
        missing = ykey if sec.has(xkey) else xkey
        raise sec.error(missing, f"{what} needs both {xkey} and {ykey}")
    xs = sec.vector(xkey, None, min=xmin, max=xmax)
    ys = sec.vector(ykey, None, min=ymin, max=ymax)
    if len(xs) != len(ys) or len(xs) < 2:
        raise sec.error(ykey, f"expected as many values as {xkey} ({len(xs)}), at least 2; got {len(ys)}")
    if any(b <= a for a, b in zip(xs, xs[1:])):
        raise sec.error(xkey, f"expected strictly increasing values, got {xs}")
    return tuple((x * xscale, y) for x, y in zip(xs, ys))


def parse_luminaire(sec: Section, base: Luminaire | None = None) -> Luminaire:
    """Read the luminaire keys of a table (every key optional, defaults from ``base``).

    Used for a ``[luminaires.NAME]`` type table and for the same keys in a
    ``[[leds]]`` table (which override the LED's type). Keys and units:
    ``shape`` (disc, rectangle, ring, superellipse); ``size_m`` ([width, depth] m);
    ``inner_ratio`` (ring, [0, 1)); ``exponent`` (superellipse, 1-100); ``yaw_deg``;
    ``profile`` (uniform, peaked, table) with ``peak_sigma`` (0.005-10 half sizes),
    ``peak_exponent`` (0.2-8) and ``edge_level`` (0-1), or ``profile_radius`` / ``profile_value`` (rho in
    [0, 1], relative radiance >= 0); ``angular`` (lambertian, table) with
    ``lambertian_order`` (0-100), or ``angular_deg`` / ``angular_intensity``
    (0-90 deg, relative intensity >= 0); ``color_rgb`` (three gains >= 0) or
    ``spectrum_nm`` / ``spectrum_value`` (300-1100 nm); ``rise_time_s``,
    ``fall_time_s`` (10-90 % times, 0-0.1 s); ``dimming`` ((0, 1]). The caller
    calls ``sec.finish()``.
    """
    b = base or Luminaire()
    shape = sec.string("shape", b.shape, choices=SHAPES)
    size = sec.vector("size_m", 2, list(b.size_m) if b.size_m else None, min=1e-4, max=50.0)
    inner = sec.number("inner_ratio", b.inner_ratio, min=0.0, max=1.0, max_exclusive=True)
    expo = sec.number("exponent", b.exponent, min=1.0, max=100.0)
    yaw = math.radians(sec.number("yaw_deg", math.degrees(b.yaw_rad), min=-360.0, max=360.0))
    profile = sec.string("profile", b.profile, choices=PROFILES)
    sigma = sec.number("peak_sigma", b.peak_sigma, min=0.005, max=10.0)
    pexp = sec.number("peak_exponent", b.peak_exponent, min=0.2, max=8.0)
    edge = sec.number("edge_level", b.edge_level, min=0.0, max=1.0)
    ptable = _table(sec, "profile_radius", "profile_value", b.profile_table, xmin=0.0, xmax=1.0,
                    what="a measured radial profile")
    if profile == "table":
        if not ptable:
            raise sec.error("profile", "profile = 'table' needs profile_radius and profile_value")
        if ptable[0][0] != 0.0 or ptable[-1][0] != 1.0:
            raise sec.error("profile_radius", "a radial table must run from rho = 0 (centre) to 1 (rim)")
        if max(v for _, v in ptable) <= 0:
            raise sec.error("profile_value", "a radial table needs a positive value somewhere")
    angular = sec.string("angular", b.angular, choices=ANGULAR)
    order = sec.number("lambertian_order", b.lambertian_order, min=0.0, max=100.0)
    atable = _table(sec, "angular_deg", "angular_intensity", b.angular_table, xmin=0.0, xmax=90.0,
                    xscale=math.pi / 180.0, what="an angular table")
    if angular == "table":
        if not atable:
            raise sec.error("angular", "angular = 'table' needs angular_deg and angular_intensity")
        if atable[0][0] != 0.0:
            raise sec.error("angular_deg", "an angular table must start on the axis (0 deg)")
        if atable[0][1] <= 0:
            raise sec.error("angular_intensity", "the on-axis intensity (first value) must be positive")
    color = sec.vector("color_rgb", 3, list(b.color_rgb), min=0.0, max=100.0)
    if max(color) <= 0:
        raise sec.error("color_rgb", "a luminaire needs a positive gain in some channel")
    spectrum = _table(sec, "spectrum_nm", "spectrum_value", b.spectrum, xmin=300.0, xmax=1100.0, xscale=1e-9,
                      what="a spectrum")
    if spectrum and max(v for _, v in spectrum) <= 0:
        raise sec.error("spectrum_value", "a spectrum needs a positive value somewhere")
    rise = sec.number("rise_time_s", b.response.rise_time_s, min=0.0, max=0.1)
    fall = sec.number("fall_time_s", b.response.fall_time_s, min=0.0, max=0.1)
    dim = sec.number("dimming", b.dimming, min=0.0, max=1.0, min_exclusive=True)
    return Luminaire(shape, tuple(size) if size else None, inner, expo, yaw, profile, sigma, edge, ptable, angular,
                     order, atable, tuple(color), spectrum, DriveResponse(rise, fall), dim, pexp)


# -- geometry of the face ----------------------------------------------------------

def half_sizes(lum: Luminaire, diameter_m: float) -> tuple[float, float]:
    """Half width and half depth (m) of the face along its own axes."""
    if lum.size_m:
        return 0.5 * lum.size_m[0], 0.5 * lum.size_m[1]
    return 0.5 * diameter_m, 0.5 * diameter_m


def face_axes(lum: Luminaire) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World unit vectors ``(e1, e2, n)``: the face's width and depth axes and its normal (down)."""
    c, s = math.cos(lum.yaw_rad), math.sin(lum.yaw_rad)
    e1 = np.array([c, s, 0.0])
    n = np.array([0.0, 0.0, -1.0])
    e2 = np.cross(n, e1)  # (e1, e2, n) right-handed
    return e1, e2, n


def normalised_radius(lum: Luminaire, a: np.ndarray, b: np.ndarray, A: float, B: float) -> np.ndarray:
    """``rho`` of face points at local coordinates (a, b) (m); the face is ``rho <= 1``."""
    x, y = np.abs(a) / A, np.abs(b) / B
    if lum.shape in ("disc", "ring"):
        return np.hypot(x, y)
    if lum.shape == "rectangle":
        return np.maximum(x, y)
    n = lum.exponent
    return (x ** n + y ** n) ** (1.0 / n)


def face_radiance(lum: Luminaire, a: np.ndarray, b: np.ndarray, A: float, B: float) -> np.ndarray:
    """Relative radiance (1 at the centre of a full face) at local coordinates (a, b) (m); 0 off the face."""
    rho = normalised_radius(lum, a, b, A, B)
    inside = rho <= 1.0
    if lum.shape == "ring":
        inside &= rho >= lum.inner_ratio
    return np.where(inside, profile_value(lum, rho), 0.0)


def profile_value(lum: Luminaire, rho: np.ndarray) -> np.ndarray:
    """The emission profile at normalised radius ``rho`` (1 at the centre for uniform and peaked)."""
    rho = np.asarray(rho, float)
    if lum.profile == "uniform":
        return np.ones_like(rho)
    if lum.profile == "peaked":
        return lum.edge_level + (1.0 - lum.edge_level) * np.exp(-0.5 * (rho / lum.peak_sigma) ** lum.peak_exponent)
    xs, ys = zip(*lum.profile_table)
    return np.interp(rho, xs, ys)


def angular_factor(lum: Luminaire, cos_theta: np.ndarray) -> np.ndarray:
    """Radiance relative to the axis seen at angle theta from the face normal (0 behind the face)."""
    c = np.clip(np.asarray(cos_theta, float), 0.0, 1.0)
    if lum.angular == "lambertian":
        m = lum.lambertian_order
        if m == 1.0:
            return np.where(c > 0, 1.0, 0.0)
        with np.errstate(divide="ignore"):
            return np.where(c > 0, c ** (m - 1.0), 0.0)
    xs, ys = zip(*lum.angular_table)
    theta = np.arccos(c)
    intensity = np.interp(theta, xs, ys, right=0.0) / ys[0]
    # Radiance = intensity / projected area, i.e. I(theta) / (I0 cos(theta)).
    return np.where(c > 1e-6, intensity / np.maximum(c, 1e-6), 0.0)


def outline_local(lum: Luminaire, A: float, B: float, n: int = 72) -> np.ndarray:
    """Points on the face's outer rim in local coordinates (m), (n, 2)."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    if lum.shape in ("disc", "ring"):
        return np.stack([A * c, B * s], axis=1)
    if lum.shape == "rectangle":
        # Walk the rectangle's perimeter with its four corners included.
        k = max(n // 4, 1)
        u = np.linspace(-1.0, 1.0, k, endpoint=False)
        pts = np.concatenate([np.stack([u, -np.ones_like(u)], 1), np.stack([np.ones_like(u), u], 1),
                              np.stack([-u, np.ones_like(u)], 1), np.stack([-np.ones_like(u), -u], 1)])
        return pts * np.array([A, B])
    e = 2.0 / lum.exponent
    return np.stack([A * np.sign(c) * np.abs(c) ** e, B * np.sign(s) * np.abs(s) ** e], axis=1)


def outline_world(lum: Luminaire, position_m, A: float, B: float, n: int = 72) -> np.ndarray:
    """The rim as world points (m), (n, 3)."""
    e1, e2, _ = face_axes(lum)
    loc = outline_local(lum, A, B, n)
    return np.asarray(position_m, float) + loc[:, :1] * e1 + loc[:, 1:] * e2


def face_samples_world(lum: Luminaire, position_m, A: float, B: float) -> np.ndarray:
    """A few points spread over the face (centre, and rings at 0.5 and 0.9 of the rim), world (m).

    Used to decide whether occluders hide a face entirely (no point seen), partly or not at all.
    """
    loc = [np.zeros((1, 2))]
    for f in (0.5, 0.9):
        loc.append(outline_local(lum, A, B, 12) * f)
    loc = np.concatenate(loc)
    if lum.shape == "ring":
        rho = normalised_radius(lum, loc[:, 0], loc[:, 1], A, B)
        loc = np.concatenate([loc[rho >= lum.inner_ratio], outline_local(lum, A, B, 12) *
                              (0.5 * (1.0 + lum.inner_ratio))])
    e1, e2, _ = face_axes(lum)
    return np.asarray(position_m, float) + loc[:, :1] * e1 + loc[:, 1:] * e2


@functools.lru_cache(maxsize=256)
def _face_stats(lum: Luminaire, A: float, B: float) -> tuple[float, float]:
    """Area (m^2) and mean relative radiance of the face, by a fine midpoint grid."""
    n = 400
    u = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    a, b = np.meshgrid(u * A, u * B)
    f = face_radiance(lum, a, b, A, B)
    inside = f > 0 if lum.profile != "table" else (normalised_radius(lum, a, b, A, B) <= 1.0)
    if lum.shape == "ring":
        inside &= normalised_radius(lum, a, b, A, B) >= lum.inner_ratio
    cell = (2 * A / n) * (2 * B / n)
    area = float(inside.sum() * cell)
    mean = float(f[inside].mean()) if inside.any() else 0.0
    return area, mean


def face_area_m2(lum: Luminaire, A: float, B: float) -> float:
    """Emitting area of the face (m^2)."""
    return _face_stats(lum, A, B)[0]


def flux_factor(lum: Luminaire) -> float:
    """Flux of the angular pattern relative to a Lambertian emitter of the same on-axis radiance.

    ``2 int_0^(pi/2) (I(theta) / I0) sin(theta) d theta``: 1 for m = 1, ``2 / (m + 1)`` for order m.
    """
    if lum.angular == "lambertian":
        return 2.0 / (lum.lambertian_order + 1.0)
    theta = np.linspace(0.0, math.pi / 2, 2001)
    xs, ys = zip(*lum.angular_table)
    rel = np.interp(theta, xs, ys, right=0.0) / ys[0]
    return float(2.0 * np.trapezoid(rel * np.sin(theta), theta))


def flux_radiance(lum: Luminaire, radiance: float, A: float, B: float) -> float:
    """Radiance of the uniform Lambertian face of equal flux (what Mitsuba's reflections see)."""
    return float(radiance * lum.dimming * _face_stats(lum, A, B)[1] * flux_factor(lum))


def mesh_rings(lum: Luminaire) -> np.ndarray:
    """Normalised radii of the mesh's rings: one for a uniform face, 16 (denser at the core) for a profile."""
    inner = lum.inner_ratio if lum.shape == "ring" else 0.0
    if lum.profile == "uniform":
        return np.array([inner, 1.0])
    t = np.linspace(0.0, 1.0, 17)
    return inner + (1.0 - inner) * t ** 2


def face_mesh(lum: Luminaire, position_m, A: float, B: float, n: int = 64) -> tuple:
    """Triangles of the face, facing down, with the relative radiance at each vertex.

    Returns ``(vertices (V, 3) m, faces (F, 3) uint32, radiance (V,))``: concentric
    rings of the face's outline (:func:`mesh_rings`), a fan around the centre for a
    full face, strips between rings; the radiance is the profile at each vertex
    (Mitsuba interpolates it linearly over each triangle). The winding makes the
    normal point down (the emitting side).
    """
    e1, e2, _ = face_axes(lum)
    rim = outline_local(lum, A, B, n)
    m = len(rim)
    rings = mesh_rings(lum)
    loc, rho, tris = [], [], []
    if rings[0] == 0.0:
        loc.append(np.zeros((1, 2)))
        rho.append(np.zeros(1))
        i = np.arange(m)
        tris.append(np.stack([np.zeros(m, int), 1 + i, 1 + (i + 1) % m], 1))
        first = 1
    else:
        first = 0
    base = 0 if rings[0] != 0.0 else 1
    for r in rings[first:]:
        loc.append(rim * r)
        rho.append(np.full(m, r))
    # Strips between consecutive rings (clockwise seen from above, as the fan).
    n_rings = len(rings) - first
    for k in range(n_rings - 1):
        a0 = base + k * m
        b0 = base + (k + 1) * m
        i = np.arange(m)
        j = (i + 1) % m
        tris.append(np.stack([a0 + i, b0 + j, a0 + j], 1))
        tris.append(np.stack([a0 + i, b0 + i, b0 + j], 1))
    loc = np.concatenate(loc)
    rho = np.concatenate(rho)
    verts = np.asarray(position_m, float) + loc[:, :1] * e1 + loc[:, 1:] * e2
    return verts, np.concatenate(tris).astype(np.uint32), profile_value(lum, rho)


__all__ = ["Luminaire", "LUMINAIRE_KEYS", "SHAPES", "PROFILES", "ANGULAR", "parse_luminaire", "half_sizes",
           "face_axes", "normalised_radius", "face_radiance", "profile_value", "angular_factor", "outline_local",
           "outline_world", "face_samples_world", "face_area_m2", "flux_factor", "flux_radiance", "face_mesh",
           "mesh_rings"]
