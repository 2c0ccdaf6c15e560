"""Fit luminaire and camera profiles to real photos of a rig (docs/design.md section 22).

    .venv/bin/python scripts/fit_luxapose_profiles.py --photos ../shared/realdata/luxapose \\
        --truth ../shared/realdata/luxapose/truth.json \\
        --scene test_rig=scenes/luxapose_test_rig.toml --scene chandelier=scenes/luxapose_chandelier.toml \\
        --camera cameras/lumia_1020.toml [--write]

Every value comes from the photos (nothing per photo is written into a file);
``--truth`` only says which photos show which scene (its ``rooms.NAME.photos``;
without it every photo in the folder is fitted to every scene and must be
located there). Works on any rig's photos: the scene gives the layout, the
camera file the geometry. Method:

1. **pose**: each photo is located as ``vlp-sim locate`` does (detection,
   frequency IDs, PnP); each identified LED's depth Z gives its face radius
   ``R = diameter / 2 * f / Z`` (px), and its frequency and the row time its
   stripe period.
2. **JPEG quality**: the photos' luminance quantisation table against the
   IJG tables scaled to each quality 1-100 (least squares); median.
3. **colour**: the LEDs' pixels between 10 % and 90 % of full scale, made
   linear by the inverse sRGB curve (the phone writes sRGB JPEGs; ASSUMED),
   mean R / G and B / G per scene: the luminaire's ``color_rgb`` (normalised
   to a channel mean of 1; the camera's white balance stays 1).
4. **noise**: the darkest 64 x 64 patches of each photo (the background): the
   standard deviation of the grey codes; ``read_noise_e`` is the value whose
   simulated dark patch (the product's sensor, ISP and JPEG at the fitted
   quality) has the same deviation (bisection).
5. **profile, PSF, bloom, radiance**: on each LED's *fully-on lines* (readout
   lines at 92 % or more of the running maximum over one stripe period: lines
   exposed while the LED was on throughout, which show the face without
   stripes), the grey codes against a forward model: the face's profile
   (``peaked``: ``edge + (1 - edge) exp(-(rho / sigma)^p / 2)``, the face cut at
   its measured 10 % outline), blurred by the PSF (Gaussian) and bloom
   (a Gaussian halo carrying a share of the light), scaled by the LED's
   radiance, clipped at full well and toned by the sRGB curve, per channel with
   the fitted colour, averaged over channels. Least squares (SciPy) over every
   LED of the scene's photos: per-scene profile parameters, per-LED radiance
   (median per luminaire over the photos). The camera's PSF and bloom come from
   the scene whose faces have the sharpest edge (the flat chandelier lamps show
   the lens; a frosted bulb's own glow would be taken for bloom); the other
   scenes are then fitted with those optics fixed.

``--write`` writes the fitted keys into the scene and camera files between
``# MEASURED by scripts/fit_luxapose_profiles.py`` markers (a rerun replaces
them); without it the values are printed. Needs the photos (exit 2 when absent).
"""
from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vlp_sim.io import photo_iso, read_image  # noqa: E402
from vlp_sim.sim.isp import jpeg_round_trip, process, tone  # noqa: E402
from vlp_sim.sim.luminaire import Luminaire, profile_value  # noqa: E402
from vlp_sim.sim.optics import Optics, apply_psf  # noqa: E402
from vlp_sim.sim.scene import load_scene  # noqa: E402
from vlp_sim.sim.sensor import SensorParams, raw_codes  # noqa: E402
from vlp_sim.study import led_look as L  # noqa: E402
from vlp_sim.seeds import frame_rng  # noqa: E402

MARK = "# MEASURED by scripts/fit_luxapose_profiles.py"
END = "# end MEASURED"
SRGB = SensorParams(tone_curve="srgb")

# IJG (libjpeg) standard luminance table, quality 50, natural order.
_IJG_LUMA = np.array([16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69,
                      56, 14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104,
                      113, 92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99], float)
_ZIGZAG = np.array([0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
                    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
                    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63])


def srgb_linear(codes: np.ndarray) -> np.ndarray:
    """Inverse sRGB curve of 8-bit codes: linear signal in [0, 1]."""
    x = np.asarray(codes, np.float64) / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def srgb_codes(lin: np.ndarray) -> np.ndarray:
    """sRGB codes (float, 0-255) of a linear signal (clipped to [0, 1])."""
    y = np.clip(np.asarray(lin, np.float32), 0.0, 1.0).copy()
    return 255.0 * tone(SRGB, y)


# -- JPEG quality ------------------------------------------------------------------------

def luma_quant_table(path: Path) -> np.ndarray | None:
    """The first (luminance) 8-bit quantisation table of a JPEG, natural order; None if absent."""
    data = path.read_bytes()
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker, n = data[i + 1], int.from_bytes(data[i + 2:i + 4], "big")
        if marker == 0xDB:
            seg = data[i + 4:i + 2 + n]
            pq, tq = seg[0] >> 4, seg[0] & 15
            if pq == 0 and tq == 0:
                q = np.frombuffer(seg[1:65], np.uint8).astype(float)
                out = np.empty(64)
                out[_ZIGZAG] = q
                return out
        if marker == 0xDA:
            return None
        i += 2 + n
    return None


def ijg_table(quality: int) -> np.ndarray:
    """The IJG luminance table libjpeg (and OpenCV) use at ``quality``."""
    s = 5000 / quality if quality < 50 else 200 - 2 * quality
    return np.clip(np.floor((_IJG_LUMA * s + 50) / 100), 1, 255)


def jpeg_quality(path: Path) -> int | None:
    """The IJG quality whose luminance table is nearest the file's (least squares)."""
    q = luma_quant_table(path)
    if q is None:
        return None
    err = [float(((ijg_table(k) - q) ** 2).sum()) for k in range(1, 101)]
    return int(np.argmin(err)) + 1


# -- noise ---------------------------------------------------------------------------------

def dark_patch_std(grey: np.ndarray, size: int = 64, share: float = 1.0) -> float:
    """Median std of the darkest ``share`` of the ``size``-square patches (the background's noise, codes)."""
    H, W = grey.shape
    h, w = H // size, W // size
    p = grey[:h * size, :w * size].reshape(h, size, w, size).swapaxes(1, 2).reshape(h * w, size * size)
    means = p.mean(axis=1)
    keep = means <= np.quantile(means, share)
    return float(np.median(p[keep].std(axis=1)))


def simulated_dark_std(sensor: SensorParams, read_noise_e: float, seed: int = 0) -> float:
    """Std of the grey codes of a dark 256 x 256 patch through the product's sensor, ISP and JPEG."""
    from dataclasses import replace

    p = replace(sensor, read_noise_e=read_noise_e, reference_exposure_s=1.0)
    rng = frame_rng(seed, 0)
    raw = raw_codes(p, np.zeros((256, 256), np.float32), 1.0, rng, line_axis=1)
    img, _ = process(p, raw)
    if p.jpeg_quality:
        img, _ = jpeg_round_trip(img, p.jpeg_quality)
    return float(L.grey(img).std())


def fit_read_noise(sensor: SensorParams, target_std: float) -> float:
    """Read noise (e-) whose simulated dark patch has ``target_std`` (bisection in log e-)."""
    lo, hi = 0.1, 2000.0
    if simulated_dark_std(sensor, hi) < target_std:
        return hi
    for _ in range(30):
        mid = math.sqrt(lo * hi)
        if simulated_dark_std(sensor, mid) < target_std:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


# -- LED samples and the forward model ----------------------------------------------------

def on_lines(p: np.ndarray, period_px: float, level: float = 0.92) -> np.ndarray:
    """Readout lines (indices along the profile) at ``level`` or more of the running maximum over a period."""
    U, _ = L.envelopes(p, period_px)
    return np.flatnonzero((p >= level * U) & (U >= 0.05 * max(float(U.max()), 1.0)))


def led_samples(img: np.ndarray, led: dict, readout_axis: str, half: int) -> dict:
    """The fully-on lines of one LED's crop: pixel offsets from the centre and their codes (grey, B, G, R)."""
    c, cc = L.crop(img, led["center_px"], half)
    g = L.grey(c)
    cen = L.refine_center(g, cc, led["period_px"])
    prof = L.stripe_profile(g, cen, readout_axis, max(int(round(0.25 * led["period_px"])), 1))
    lines = on_lines(prof, led["period_px"])
    a = L.lines_along_x(g, readout_axis)
    y, x = np.indices(a.shape)
    sel = np.isin(x, lines)
    cx, cy = (cen if readout_axis == "columns" else (cen[1], cen[0]))
    return {"dx": (x[sel] - cx).astype(np.float32), "dy": (y[sel] - cy).astype(np.float32),
            "code": a[sel].astype(np.float32), "half": half, "face_radius_px": led["face_radius_px"]}


def model_image(lum: Luminaire, R_px: float, optics: Optics, half: int, sub: float = 0.0) -> np.ndarray:
    """Linear image (peak 1 before blur) of a face of radius ``R_px`` centred in a ``2 half + 1`` crop."""
    y, x = np.indices((2 * half + 1, 2 * half + 1), dtype=np.float32)
    rho = np.hypot(x - half, y - half) / R_px
    face = np.where(rho <= 1.0, profile_value(lum, rho), 0.0).astype(np.float32)
    return apply_psf(face, optics, 0.0)


def predicted_codes(lum, optics, radiance, colour, s: dict) -> np.ndarray:
    """Grey codes the model gives at a sample set's pixels (per channel clip and sRGB tone, channel mean)."""
    img = model_image(lum, s["face_radius_px"], optics, s["half"])
    h = s["half"]
    v = cv2.remap(img, (s["dx"] + h).reshape(1, -1), (s["dy"] + h).reshape(1, -1), cv2.INTER_LINEAR)[0]
    return np.mean([srgb_codes(radiance * c * v) for c in colour], axis=0)


#: Knots (normalised radius) of a fitted profile written as a table.
TABLE_RHO = tuple(round(0.05 * k, 2) for k in range(21))


def profile_luminaire(sigma: float, exponent: float, glow: float, glow_length: float) -> Luminaire:
    """The face profile ``(1 - g) exp(-(rho / sigma)^p / 2) + g exp(-rho / t)``: a core and an exponential glow.

    Without glow it is the product's ``peaked`` profile (edge level 0); with it, a
    ``table`` profile on :data:`TABLE_RHO` (the product interpolates linearly).
    """
    if glow <= 0.0:
        return Luminaire(profile="peaked", peak_sigma=sigma, peak_exponent=exponent, edge_level=0.0)
    rho = np.array(TABLE_RHO)
    val = (1.0 - glow) * np.exp(-0.5 * (rho / sigma) ** exponent) + glow * np.exp(-rho / glow_length)
    return Luminaire(profile="table", profile_table=tuple((float(r), float(v)) for r, v in zip(rho, val)))


def fit_scene(samples: list, colour: tuple, fixed_optics: Optics | None, glow: bool = False) -> dict:
    """Least squares of the forward model over a scene's LED samples (see the module docstring).

    Parameters: the core's sigma and exponent, with ``glow`` the glow's share and
    decay length (normalised radius), without ``fixed_optics`` the PSF sigma and the
    bloom's share and sigma, and each LED's radiance (log). No floor out to the rim:
    it would end in a visible step there (the outline is where the glow has faded).
    """
    n = len(samples)
    free_optics = fixed_optics is None
    x0 = [0.5, 1.5] + ([0.05, 0.3] if glow else []) + ([1.0, 0.05, 6.0] if free_optics else [])
    lo = [0.02, 0.3] + ([0.0, 0.03] if glow else []) + ([0.3, 0.0, 1.0] if free_optics else [])
    hi = [5.0, 8.0] + ([0.6, 3.0] if glow else []) + ([6.0, 0.6, 80.0] if free_optics else [])
    k = len(x0)
    x0, lo, hi = x0 + [math.log(1.5)] * n, lo + [math.log(0.05)] * n, hi + [math.log(200.0)] * n

    def unpack(x):
        g, t = (float(x[2]), float(x[3])) if glow else (0.0, 1.0)
        lum = profile_luminaire(float(x[0]), float(x[1]), g, t)
        if free_optics:
            j = 4 if glow else 2
            optics = Optics(psf_sigma_px=float(x[j]), bloom_fraction=float(x[j + 1]), bloom_sigma_px=float(x[j + 2]))
        else:
            optics = fixed_optics
        return lum, optics, np.exp(x[k:]), g, t

    def resid(x):
        lum, optics, rad, _, _ = unpack(x)
        out = []
        for s, r in zip(samples, rad):
            out.append((predicted_codes(lum, optics, r, colour, s) - s["code"]) / math.sqrt(s["code"].size))
        return np.concatenate(out)

    sol = least_squares(resid, np.array(x0), bounds=(lo, hi), diff_step=1e-3, max_nfev=300)
    lum, optics, rad, g, t = unpack(sol.x)
    rms = float(np.sqrt(np.mean(np.concatenate(
        [(predicted_codes(lum, optics, r, colour, s) - s["code"]) ** 2 for s, r in zip(samples, rad)]))))
    return {"peak_sigma": float(sol.x[0]), "peak_exponent": float(sol.x[1]), "glow": g, "glow_length": t,
            "psf_sigma_px": optics.psf_sigma_px, "bloom_fraction": optics.bloom_fraction,
            "bloom_sigma_px": optics.bloom_sigma_px, "radiance_fill": [float(r) for r in rad], "rms_codes": rms,
            "optics": optics, "luminaire": lum}


# -- stripe timing: duty and effective exposure --------------------------------------------

def stripe_timing(img: np.ndarray, led: dict, readout_axis: str, row_time_s: float, half: int) -> dict | None:
    """Duty, effective exposure (lines) and frequency of one LED's stripes, fitted to its linearised profile.

    The profile through the centre (codes) is made linear (inverse sRGB), normalised
    between its envelopes (running max / min over a period) and fitted, where it is
    bright and unclipped, by the product's line weights: the share of each line's
    exposure window ``[t_r, t_r + e T_row]`` that the LED is on (PWM of duty d,
    frequency f within 3 % of nominal, a phase). Least squares from 12 phase starts.
    """
    from vlp_sim.sim.led import LedProfile

    c, cc = L.crop(img, led["center_px"], half)
    g = L.grey(c)
    P = led["period_px"]
    cen = L.refine_center(g, cc, P)
    p = L.stripe_profile(g, cen, readout_axis, max(int(round(0.25 * P)), 1))
    lin = srgb_linear(p)
    U, Lo = L.envelopes(lin.astype(np.float32), P)
    # The bright part (the dim glow's stripes are too noisy once linearised), unclipped.
    m = (U >= 0.5 * U.max()) & (U - Lo > 0.2 * U.max())
    clipped = p >= 245
    # Lines whose period window holds a clipped value tell nothing about the envelope's top.
    near_clip = cv2.dilate(clipped.astype(np.uint8)[None], np.ones((1, max(int(round(P)) | 1, 3)), np.uint8))[0] > 0
    m &= ~near_clip
    if m.sum() < 2 * P:
        return None
    n = (lin - Lo) / np.maximum(U - Lo, 1e-9)
    x = np.flatnonzero(m).astype(float)
    f0 = 1.0 / (P * row_time_s)

    def model(q):
        t0, d, e, f = q
        return LedProfile(0, float(f), float(d)).row_weights(x * row_time_s + t0, float(e) * row_time_s)

    best = None
    for k in range(12):
        q0 = [k / 12.0 / f0, 0.5, 2.0, f0]
        try:
            sol = least_squares(lambda q: model(q) - n[m], q0, bounds=([-1.0 / f0, 0.05, 0.2, 0.97 * f0],
                                                                     [2.0 / f0, 0.95, 0.9 * P, 1.03 * f0]),
                                x_scale=[0.1 / f0, 0.1, 1.0, 0.01 * f0])
        except ValueError:
            continue
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        return None
    t0, d, e, f = best.x
    return {"duty": float(d), "exposure_lines": float(e), "frequency_hz": float(f),
            "rms": float(np.sqrt(2 * best.cost / m.sum())), "samples": int(m.sum())}


# -- writing -------------------------------------------------------------------------------

def profile_lines(f: dict) -> list:
    """TOML lines of a fitted profile (``peaked`` without glow, else the table)."""
    lum = f["luminaire"]
    head = (f"# core: sigma {f['peak_sigma']:.3g} half sizes, exponent {f['peak_exponent']:.3g}; glow: share "
            f"{f['glow']:.3g}, decay length {f['glow_length']:.3g} half sizes")
    if lum.profile == "peaked":
        return [head, 'profile = "peaked"', f"peak_sigma = {lum.peak_sigma:.3g}      # MEASURED (half sizes)",
                f"peak_exponent = {lum.peak_exponent:.3g}   # MEASURED",
                "edge_level = 0.0          # fixed: no floor (the fitted profile sets the level at the rim)"]
    rho = ", ".join(f"{r:g}" for r, _ in lum.profile_table)
    val = ", ".join(f"{v:.4g}" for _, v in lum.profile_table)
    return [head, 'profile = "table"', f"profile_radius = [{rho}]", f"profile_value = [{val}]   # MEASURED"]


def _block(lines: list) -> str:
    return "\n".join([MARK] + lines + [END]) + "\n"


def replace_block(text: str, block: str, before: str | None = None) -> str:
    """Replace the marked block, or put it before the line that ``before`` starts (default: at the end)."""
    pat = re.compile(re.escape(MARK) + r".*?" + re.escape(END) + r"\n", re.S)
    if pat.search(text):
        return pat.sub(lambda _: block, text, count=1)
    if before is None:
        return text.rstrip("\n") + "\n\n" + block
    i = text.index("\n" + before) + 1
    return text[:i] + block + "\n" + text[i:]


def set_led_keys(text: str, values: dict) -> str:
    """Put ``luminaire`` and ``radiance`` lines (marked) after each ``[[leds]]`` table's ``id = N`` line."""
    text = re.sub(r"^(luminaire|radiance) = .*# MEASURED\n", "", text, flags=re.M)

    def sub(m):
        led_id = int(m.group(1))
        if led_id not in values:
            return m.group(0)
        return m.group(0) + "".join(f"{k} = {v}   # MEASURED\n" for k, v in values[led_id].items())

    return re.sub(r"^id = (\d+).*\n", sub, text, flags=re.M)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", required=True, help="folder of the photos")
    ap.add_argument("--truth", help="truth.json naming each room's photos (rooms.NAME.photos)")
    ap.add_argument("--scene", action="append", required=True, metavar="ROOM=SCENE",
                    help="a room of the truth file and its scene file (repeat)")
    ap.add_argument("--camera", required=True, help="camera file to write the fitted imaging and optics into")
    ap.add_argument("--write", action="store_true", help="write the fitted values into the scene and camera files")
    ap.add_argument("--glow", action="store_true",
                    help="fit a core + exponential glow profile (a table) instead of the peaked core (on the "
                         "development photos it lowers the RMS by 0.1 %% on the rig, 5 %% on the chandelier)")
    args = ap.parse_args(argv)
    folder = Path(args.photos)
    if not folder.is_dir():
        print(f"photo folder {folder} not found", file=sys.stderr)
        return 2
    truth = json.loads(Path(args.truth).read_text()) if args.truth else None
    rooms = {}
    for item in args.scene:
        if "=" not in item:
            ap.error(f"--scene expects ROOM=SCENE, got {item!r}")
        room, scene = item.split("=", 1)
        photos = (truth["rooms"][room]["photos"] if truth else sorted(p.name for p in folder.glob("*.jp*g")))
        rooms[room] = (Path(scene), [folder / p for p in photos])

    all_photos = [p for _, ps in rooms.values() for p in ps]
    qualities = [q for q in (jpeg_quality(p) for p in all_photos) if q]
    known_iso = [i for i in (photo_iso(p) for p in all_photos) if i]
    iso_ref = statistics.median(known_iso) if known_iso else None
    print(f"EXIF ISO: {known_iso} -> radiances at ISO {iso_ref}")
    quality = int(statistics.median(qualities)) if qualities else 0
    print(f"JPEG quality (IJG table fit): {qualities} -> {quality}")

    per_room = {}
    dark = []
    for room, (scene_path, photos) in rooms.items():
        scene = load_scene(scene_path)
        axis = scene.camera.rolling_axis
        samples, owners, ratios, timing, isos = [], [], [], [], []
        for path in photos:
            img = read_image(path)
            dark.append(dark_patch_std(L.grey(img[::2, ::2])))
            fix, leds = L.photo_leds(img, scene)
            if fix["status"] != "ok":
                print(f"  {path.name}: no fix ({fix.get('reason')}): skipped")
                continue
            for led in leds:
                half = int(round(max(1.6 * led["face_radius_px"], 3 * led["radius_px"], 40)))
                samples.append(led_samples(img, led, axis, half))
                owners.append(led["led_id"])
                isos.append(photo_iso(path))
                t = stripe_timing(img, led, axis, scene.camera.row_time_s, half)
                if t is not None and t["rms"] <= 0.15:
                    timing.append((led["led_id"], t))
                c, _ = L.crop(img, led["center_px"], half)
                lin = srgb_linear(c.reshape(-1, 3))
                gm = c.reshape(-1, 3).astype(float).mean(axis=1)
                m = (gm >= 25.5) & (gm <= 229.5)
                if m.sum() > 20:
                    b, g, r = lin[m].mean(axis=0)
                    ratios.append((r / g, b / g))
            print(f"  {path.name}: {len(leds)} LEDs")
        rg, bg = (float(np.median([r[i] for r in ratios])) for i in (0, 1))
        colour = np.array([rg, 1.0, bg])
        colour = colour / colour.mean()
        per_room[room] = dict(scene=scene, scene_path=scene_path, samples=samples, owners=owners,
                              colour=colour, timing=timing, isos=isos)
        for led_id, t in timing:
            print(f"    LED {led_id}: duty {t['duty']:.3f}, exposure {t['exposure_lines']:.2f} lines, "
                  f"{t['frequency_hz']:.0f} Hz, rms {t['rms']:.3f}")
        print(f"{room}: linear R/G {rg:.3f}, B/G {bg:.3f} -> color_rgb {np.round(colour, 3).tolist()}")

    # The camera's optics: each room's freely fitted optics are tried on every room; the set
    # with the least summed squared residual over all LEDs wins (one lens serves every scene).
    free = {room: fit_scene(d["samples"], tuple(d["colour"]), None, args.glow) for room, d in per_room.items()}
    for room, f in free.items():
        print(f"{room} (optics free): " + ", ".join(f"{k} {v:.4g}" for k, v in f.items()
                                                     if isinstance(v, float)))
    best = None
    for lens_room, lf in free.items():
        fits = {lens_room: lf}
        for room, d in per_room.items():
            if room != lens_room:
                fits[room] = fit_scene(d["samples"], tuple(d["colour"]), lf["optics"], args.glow)
                print(f"{room} (optics of {lens_room}): " + ", ".join(
                    f"{k} {v:.4g}" for k, v in fits[room].items() if isinstance(v, float)))
        sse = sum(fits[r]["rms_codes"] ** 2 * sum(s["code"].size for s in per_room[r]["samples"]) for r in fits)
        print(f"optics of {lens_room}: summed squared residual {sse:.4g}")
        if best is None or sse < best[0]:
            best = (sse, lens_room, fits)
    _, lens_room, fits = best
    optics = free[lens_room]["optics"]
    print(f"camera optics: those of {lens_room}")

    sensor = SensorParams(cfa="RGGB", output="rgb", adc_bits=10, black_level=64.0, tone_curve="srgb",
                          jpeg_quality=quality, full_well_e=10000.0)
    target = float(np.median(dark))
    rn = fit_read_noise(sensor, target)
    print(f"dark patch std {target:.3f} codes (median of {len(dark)} photos) -> read_noise_e {rn:.1f}")

    all_t = [t for d in per_room.values() for _, t in d["timing"]]
    cam0 = next(iter(per_room.values()))["scene"].camera
    exposure = None
    if all_t:
        exposure = statistics.median(t["exposure_lines"] for t in all_t) * cam0.row_time_s
        print(f"effective exposure: {exposure:.3g} s (median of {len(all_t)} LEDs; the camera file says "
              f"{cam0.exposure_s:.3g} s)")
    duties = {}
    for room, d in per_room.items():
        by = {}
        for led_id, t in d["timing"]:
            by.setdefault(led_id, []).append(t["duty"])
        duties[room] = {i: statistics.median(v) for i, v in by.items()}
        print(f"{room}: duty per LED " + ", ".join(f"{i}: {v:.3f} ({len(by[i])})" for i, v in sorted(duties[room].items())))
    if not args.write:
        return 0
    cam_path = Path(args.camera)
    text = cam_path.read_text()
    block = _block([
        "# Fitted to the photos: the lens (fully-on readout lines, forward model of face + Gaussian PSF +",
        f"# bloom, least squares; the optics fitted on {lens_room}, which fit every scene best), the JPEG quality",
        "# from the photos' quantisation tables, the read noise from the background's grey std",
        f"# ({target:.2f} codes) matched by simulation. tone_curve, cfa, adc_bits, black_level and",
        "# full_well_e are ASSUMED (a phone's sRGB JPEG from a Bayer sensor; not identifiable here).",
        "[optics]",
        f"psf_sigma_px = {optics.psf_sigma_px:.3g}       # MEASURED (px)",
        f"bloom_fraction = {optics.bloom_fraction:.3g}   # MEASURED (share of the light)",
        f"bloom_sigma_px = {optics.bloom_sigma_px:.3g}   # MEASURED (px)",
        "",
        "[imaging]",
        'cfa = "RGGB"              # ASSUMED order (colour is what matters, not the order)',
        'output = "rgb"',
        'demosaic = "vng"          # CHOSEN: the photos\' stripe edges are as sharp as the exposure allows;',
        '                          # OpenCV\'s bilinear widens them ~0.3-0.5 px more than VNG (results/sim_vs_real)',
        'tone_curve = "srgb"       # ASSUMED: phones write sRGB JPEGs',
        "adc_bits = 10             # ASSUMED",
        "black_level = 64          # ASSUMED (codes of the 10-bit ADC); dark pixels clip at 0 after it, as in the photos",
        "full_well_e = 10000       # ASSUMED",
        f"read_noise_e = {rn:.3g}    # MEASURED (electrons): background grey std {target:.2f} codes",
        f"jpeg_quality = {quality}         # MEASURED: IJG table nearest the photos' quantisation tables",
    ])
    text = replace_block(text, block)
    if exposure is not None:
        text = re.sub(r"^exposure_s = .*\n", f"exposure_s = {exposure:.3g}   # MEASURED effective exposure: stripe "
                      f"edges and plateaus (EXIF ExposureTime says 6e-05 s)\n", text, count=1, flags=re.M)
    cam_path.write_text(text)
    print(f"wrote {cam_path}")
    for room, d in per_room.items():
        f = fits[room]
        name = f"{room}_measured"
        col = d["colour"]
        by_id = {}
        for led_id, r, iso in zip(d["owners"], f["radiance_fill"], d["isos"]):
            # The signal scales with the ISO (the camera's gain): radiances at the reference ISO.
            by_id.setdefault(led_id, []).append(r * (iso_ref / iso if iso and iso_ref else 1.0))
        ref_fill = d["scene"].sensor.reference_fill
        rad = {i: statistics.median(v) / ref_fill for i, v in by_id.items()}
        med = statistics.median(rad.values())
        values = {led.id: {"luminaire": f'"{name}"', "radiance": f"{rad.get(led.id, med):.3g}"}
                  for led in d["scene"].leds}
        block = _block([
            f"# Fitted to the development photos of this scene ({len(d['samples'])} LED crops): the face's",
            "# profile on fully-on readout lines (forward model: profile, camera PSF and bloom, radiance, full-well",
            "# clip, sRGB tone, per channel; SciPy least squares, RMS "
            f"{f['rms_codes']:.1f} codes); colour from the LEDs' unclipped",
            "# pixels made linear (R / G, B / G), normalised to a channel mean of 1. Each LED's radiance",
            "# (per [[leds]] table) is its fitted peak over the full well / reference_fill, median over the",
            "# photos, scaled to the photos' median ISO"
            + (f" ({iso_ref:g}: a photo at another ISO renders with analog_gain = its ISO / {iso_ref:g})"
               if iso_ref else "") + "; LEDs in no photo take the others' median.",
            f"[luminaires.{name}]",
        ] + profile_lines(f) + [
            f"color_rgb = [{col[0]:.3g}, {col[1]:.3g}, {col[2]:.3g}]   # MEASURED (linear gains)",
        ])
        text = d["scene_path"].read_text()
        text = replace_block(text, block, before="[room]")
        text = set_led_keys(text, values)
        d["scene_path"].write_text(text)
        print(f"wrote {d['scene_path']}")
        if duties[room]:
            cb = d["scene"].codebook.path
            ctext = cb.read_text()

            def put(m, table=duties[room]):
                led_id = int(m.group(1))
                if led_id not in table:
                    return m.group(0)
                return (f"id = {m.group(1)}{m.group(2)}duty = {table[led_id]:.3g}   # MEASURED (scripts/"
                        "fit_luxapose_profiles.py: stripe plateaus of the photos)\n")

            ctext = re.sub(r"^id = (\d+)(\n(?:[^\n\[]*\n)*?)duty = .*\n", lambda m: put(m), ctext, flags=re.M)
            cb.write_text(ctext)
            print(f"wrote {cb}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
