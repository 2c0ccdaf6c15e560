"""What an LED looks like in an image, measured the same way on a photo and on a render (docs/design.md section 22).

Every function here takes an 8-bit image crop (grey or BGR, as
:func:`vlp_sim.io.read_image` returns a photo and a frame holds a render) and
the LED's stripe period, and returns one number, so that a photo and a render
of the same LED are compared by the same code:

- **stripe contrast**: along the readout direction, through the LED's centre
  (a band of lines' worth of pixels averaged along the stripes), the upper and
  lower envelopes U, L (a running max / min over one stripe period); the
  contrast is the median of ``(U - L) / (U + L)`` where U is at least half its
  peak (the LED's bright part);
- **apparent duty**: the profile normalised between its envelopes, the share
  of that same region above one half;
- **edge width**: the 10-90 % width (px) of each stripe edge of the
  normalised profile there (linearly interpolated), median over the edges;
- **radial ratio**: the crop blurred by a Gaussian of ``0.6 x period`` (which
  leaves under 0.1 % of the stripes' fundamental), the number of pixels above
  50 % of its peak over the number above 10 %: ~0.5 and more for a flat disc,
  ~0.25 for a bulb whose glow falls off over tens of pixels;
- **colour**: mean R / G and B / G of the pixels whose grey level lies between
  10 % and 90 % of full scale (neither noise nor a clipped core, where every
  channel reads full scale whatever the light's colour).

The readout axis (``"rows"`` or ``"columns"``: what a readout line is in the
image) says which way the stripes run.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

#: Quantities of :func:`measure_crop`, with what each is.
QUANTITIES = {
    "stripe_contrast": "median (U - L) / (U + L) of the stripe envelopes where U >= 50 % of its peak",
    "radial_ratio": "area above 50 % of the blurred peak over area above 10 %",
    "edge_width_px": "median 10-90 % width of the stripe edges (px)",
    "duty": "share of the bright part above half-way between the envelopes",
    "colour_r_g": "mean R / G of pixels between 10 % and 90 % of full scale",
    "colour_b_g": "mean B / G of pixels between 10 % and 90 % of full scale",
}


def grey(img: np.ndarray) -> np.ndarray:
    """The channels' mean as float32 (a grey image unchanged)."""
    a = np.asarray(img, np.float32)
    return a.mean(axis=2) if a.ndim == 3 else a


def crop(image: np.ndarray, center_px, half: int) -> tuple[np.ndarray, tuple]:
    """A ``(2 half + 1)``-square crop centred on the pixel nearest ``center_px`` (zero outside the image).

    Returns the crop and the centre's position in it (x, y, px).
    """
    cx, cy = (float(v) for v in center_px)
    ix, iy = int(round(cx)), int(round(cy))
    H, W = image.shape[:2]
    shape = (2 * half + 1, 2 * half + 1) + image.shape[2:]
    out = np.zeros(shape, image.dtype)
    x0, y0 = ix - half, iy - half
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + shape[1], W), min(y0 + shape[0], H)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out, (cx - x0, cy - y0)


def lines_along_x(g: np.ndarray, readout_axis: str) -> np.ndarray:
    """The grey crop turned so that the readout index runs along x (axis 1): columns as given, rows transposed."""
    if readout_axis not in ("rows", "columns"):
        raise ValueError(f"readout_axis must be 'rows' or 'columns', got {readout_axis!r}")
    return g if readout_axis == "columns" else g.T


def blur_sigma_px(period_px: float) -> float:
    """The Gaussian (px) that removes the stripes of ``period_px`` (their fundamental to under 0.1 %)."""
    return 0.6 * float(period_px)


def refine_center(g: np.ndarray, center, period_px: float) -> tuple:
    """Centroid (x, y) of the part of the blurred crop above 50 % of its peak, in the component nearest ``center``."""
    b = cv2.GaussianBlur(g.astype(np.float32), (0, 0), blur_sigma_px(period_px))
    if b.max() <= 0:
        return tuple(center)
    mask = (b >= 0.5 * b.max()).astype(np.uint8)
    n, lab = cv2.connectedComponents(mask)
    cx, cy = (int(round(v)) for v in center)
    cx, cy = min(max(cx, 0), g.shape[1] - 1), min(max(cy, 0), g.shape[0] - 1)
    k = lab[cy, cx]
    if k == 0:
        ys, xs = np.nonzero(lab)
        j = np.argmin((xs - cx) ** 2 + (ys - cy) ** 2)
        k = lab[ys[j], xs[j]]
    ys, xs = np.nonzero(lab == k)
    w = b[ys, xs]
    return float((xs * w).sum() / w.sum()), float((ys * w).sum() / w.sum())


def stripe_profile(g: np.ndarray, center, readout_axis: str, band_px: int) -> np.ndarray:
    """Mean over ``2 band_px + 1`` pixels along the stripes through the centre: a profile along the readout index."""
    a = lines_along_x(g, readout_axis)
    c = center[1] if readout_axis == "columns" else center[0]
    i = int(round(c))
    lo, hi = max(i - band_px, 0), min(i + band_px + 1, a.shape[0])
    return a[lo:hi].mean(axis=0)


def envelopes(p: np.ndarray, period_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower envelopes of a stripe profile: running max and min over one period."""
    k = max(int(round(period_px)) | 1, 3)
    p = np.asarray(p, np.float32)[None, :]
    kern = np.ones((1, k), np.uint8)
    U = cv2.dilate(p, kern, borderType=cv2.BORDER_REPLICATE)[0]
    L = cv2.erode(p, kern, borderType=cv2.BORDER_REPLICATE)[0]
    return U, L


def _bright(U: np.ndarray) -> np.ndarray:
    return U >= 0.5 * U.max() if U.max() > 0 else np.zeros(U.shape, bool)


def stripe_contrast(p: np.ndarray, period_px: float) -> float:
    """Median Michelson contrast ``(U - L) / (U + L)`` of the stripe envelopes over the bright part."""
    U, L = envelopes(p, period_px)
    m = _bright(U)
    if not m.any():
        return math.nan
    return float(np.median((U[m] - L[m]) / np.maximum(U[m] + L[m], 1e-6)))


def normalised(p: np.ndarray, period_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The profile between its envelopes (0 at L, 1 at U) and the bright part's mask."""
    U, L = envelopes(p, period_px)
    n = (np.asarray(p, np.float32) - L) / np.maximum(U - L, 1e-6)
    return np.clip(n, 0.0, 1.0), _bright(U) & (U - L > 0.1 * max(float(U.max()), 1e-6))


def duty(p: np.ndarray, period_px: float) -> float:
    """Share of the bright part above half-way between the envelopes (sampled 8 x finer, linearly)."""
    n, m = normalised(p, period_px)
    if m.sum() < 2:
        return math.nan
    x = np.arange(n.size)
    fine = np.linspace(0, n.size - 1, 8 * (n.size - 1) + 1)
    nf, mf = np.interp(fine, x, n), np.interp(fine, x, m.astype(float)) > 0.5
    return float((nf[mf] > 0.5).mean())


def edge_widths(p: np.ndarray, period_px: float) -> np.ndarray:
    """10-90 % widths (px) of every stripe edge in the bright part of the profile."""
    n, m = normalised(p, period_px)
    out = []
    half = 0.5 * float(period_px)
    for i in range(n.size - 1):
        a, b = n[i], n[i + 1]
        if not (m[i] and m[i + 1]) or (a - 0.5) * (b - 0.5) > 0 or a == b:
            continue
        x50 = i + (0.5 - a) / (b - a)
        rising = b > a
        # Walk out from the crossing to where the edge reaches 10 % and 90 % (within half a period).
        xs = np.arange(max(int(x50 - half), 0), min(int(x50 + half) + 2, n.size))
        fine = np.linspace(xs[0], xs[-1], 16 * (xs[-1] - xs[0]) + 1)
        nf = np.interp(fine, np.arange(n.size), n)
        j = int(np.argmin(np.abs(fine - x50)))
        lo_side = nf[:j + 1][::-1] if rising else nf[j:]
        hi_side = nf[j:] if rising else nf[:j + 1][::-1]
        k10 = np.flatnonzero(lo_side <= 0.1)
        k90 = np.flatnonzero(hi_side >= 0.9)
        if k10.size and k90.size:
            out.append((k10[0] + k90[0]) / 16.0)
    return np.array(out)


def edge_width(p: np.ndarray, period_px: float) -> float:
    """Median 10-90 % stripe edge width (px); NaN without a complete edge."""
    w = edge_widths(p, period_px)
    return float(np.median(w)) if w.size else math.nan


def radial_ratio(g: np.ndarray, period_px: float) -> float:
    """Pixels above 50 % of the blurred crop's peak over pixels above 10 % (see the module docstring)."""
    b = cv2.GaussianBlur(g.astype(np.float32), (0, 0), blur_sigma_px(period_px))
    peak = float(b.max())
    if peak <= 0:
        return math.nan
    above10 = int((b >= 0.1 * peak).sum())
    return float((b >= 0.5 * peak).sum() / above10)


def radial_profile(g: np.ndarray, center, period_px: float, r_max: int) -> np.ndarray:
    """Azimuthal mean of the blurred crop at integer radii 0 .. r_max (px) about ``center``."""
    b = cv2.GaussianBlur(g.astype(np.float32), (0, 0), blur_sigma_px(period_px))
    y, x = np.indices(b.shape)
    r = np.rint(np.hypot(x - center[0], y - center[1])).astype(int)
    keep = r <= r_max
    s = np.bincount(r[keep], b[keep], minlength=r_max + 1)
    c = np.bincount(r[keep], minlength=r_max + 1)
    return s / np.maximum(c, 1)


def colour_ratios(img: np.ndarray, full_scale: float = 255.0) -> tuple[float, float]:
    """Mean R / G and B / G of pixels between 10 % and 90 % of full scale (BGR input); NaN for grey input."""
    if img.ndim != 3:
        return math.nan, math.nan
    a = img.astype(np.float32)
    gmean = a.mean(axis=2)
    m = (gmean >= 0.1 * full_scale) & (gmean <= 0.9 * full_scale)
    if m.sum() < 4:
        return math.nan, math.nan
    b, gch, r = (float(a[..., c][m].mean()) for c in range(3))
    if gch <= 0:
        return math.nan, math.nan
    return r / gch, b / gch


def measure_crop(img: np.ndarray, center, period_px: float, readout_axis: str, band_px: int | None = None,
                 full_scale: float = 255.0) -> dict:
    """Every quantity of :data:`QUANTITIES` for one LED crop, and the centre it used.

    Parameters
    ----------
    img : (h, w) or (h, w, 3) array
        The crop (BGR for colour).
    center : (x, y)
        Approximate centre in the crop (px); refined by :func:`refine_center`.
    period_px : float
        The stripe period (px): the LED's frequency and the camera's row time give it.
    readout_axis : {"rows", "columns"}
        What a readout line is in the image.
    band_px : int, optional
        Half width of the band averaged along the stripes (default a quarter period, at least 1).
    """
    if not period_px > 1.0:
        raise ValueError(f"period_px must be > 1 px, got {period_px!r}")
    g = grey(img)
    c = refine_center(g, center, period_px)
    band = band_px if band_px is not None else max(int(round(0.25 * period_px)), 1)
    p = stripe_profile(g, c, readout_axis, band)
    rg, bg = colour_ratios(img, full_scale)
    return {"center": [float(c[0]), float(c[1])], "stripe_contrast": stripe_contrast(p, period_px),
            "radial_ratio": radial_ratio(g, period_px), "edge_width_px": edge_width(p, period_px),
            "duty": duty(p, period_px), "colour_r_g": rg, "colour_b_g": bg}


__all__ = ["QUANTITIES", "grey", "crop", "lines_along_x", "blur_sigma_px", "refine_center", "stripe_profile",
           "envelopes", "stripe_contrast", "normalised", "duty", "edge_widths", "edge_width", "radial_ratio",
           "radial_profile", "colour_ratios", "measure_crop", "photo_leds", "pose_of"]


# -- LEDs of a located photo ----------------------------------------------------------

def photo_leds(image: np.ndarray, scene) -> tuple:
    """Locate a photo (or render) and describe each identified LED for :func:`measure_crop`.

    Returns ``(fix, leds)``: the ``vlp-sim locate`` result as a dict, and one dict
    per identified LED whose ID is in the scene: ``led_id``, ``slot`` (index in
    ``scene.leds``), ``center_px`` (detected), ``radius_px``, ``period_px`` (from
    the nominal frequency and the camera's row time), and, when the fix is ok,
    ``depth_m`` (along the optical axis) and ``face_radius_px`` (the face's
    radius at that depth, ``diameter / 2 * f / Z``). No fix: no depth.
    """
    from ..sim.camera import Pose
    from ..vlp.locate import locate_detailed

    res = locate_detailed(image, scene).to_dict()
    cam = scene.camera
    pose = None
    if res.get("status") == "ok":
        pose = Pose.from_degrees(*res["position_m"], res["yaw_deg"], res["roll_deg"], res["pitch_deg"])
    slots = {led.id: k for k, led in enumerate(scene.leds)}
    leds = []
    for d in res["leds"]:
        if d.get("id_status") != "identified" or d.get("led_id") not in slots:
            continue
        k = slots[d["led_id"]]
        led = scene.leds[k]
        e = {"led_id": int(d["led_id"]), "slot": k, "center_px": [float(v) for v in d["center_px"]],
             "radius_px": float(d["radius_px"]),
             "period_px": 1.0 / (led.profile.frequency_hz * cam.row_time_s)}
        if pose is not None:
            z = float(cam.to_camera(np.asarray(led.position_m, float)[None], pose)[0, 2])
            e.update(depth_m=z, face_radius_px=0.5 * led.diameter_m * cam.fx / z)
        leds.append(e)
    return res, leds


def pose_of(fix: dict):
    """The :class:`~vlp_sim.sim.camera.Pose` of an ok fix (a ``locate`` dict), else None."""
    from ..sim.camera import Pose

    if fix.get("status") != "ok":
        return None
    return Pose.from_degrees(*fix["position_m"], fix["yaw_deg"], fix["roll_deg"], fix["pitch_deg"])
