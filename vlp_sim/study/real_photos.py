"""The real-photo report: locate every photo of a list, score it against what is known (docs/design.md section 14).

``vlp-sim experiment experiments/real_photos.toml --out results/real_photos``
runs :func:`run_real_photos` on a config of ``kind = "real_photos"``: for each
photo, the full pipeline of ``vlp-sim locate`` (the photo's scene gives camera,
LED map and codebook), then a comparison with the photo's truth, where given:

- **found / present**: a truth LED is found when a striped detection (one with
  a stripe period) lies within ``max(match_radius_px, its radius)`` of it;
- **frequency error**: measured (stripe period and the camera's row time) over
  nominal frequency, minus 1;
- **ID**: right when the decoder's (or classifier's) ID has the truth LED's
  frequency, wrong when it has another, none when the LED was not identified;
- **spurious**: striped detections near no truth LED (and IDs given to them),
  and unmodulated lamps that were identified;
- **fix**: status, position, yaw, roll, pitch, RMS residual, whether it was
  ambiguous, and whether the position lies in the range the photo's notes give;
- **row time**: :func:`vlp_sim.vlp.row_time.fit_row_time` on the photo's striped
  detections with its scene's codebook frequencies (which LED is which is not
  used), per photo and pooled over the photos of each scene, against the
  camera's row time.

Outputs in ``--out``: ``summary.md`` (the tables), ``summary.json``, ``row_time.json``,
``photos.csv`` (one row per photo), ``leds.csv`` (one row per truth LED),
``fixes/<photo>.json`` (what ``vlp-sim locate`` prints) and
``overlays/<photo>.png``: a reduced full view (outlines, truth marks) beside
enlarged crops of each LED with its ID, frequency and confidence.

Config (paths relative to the config file; photos are never copied)::

    kind = "real_photos"
    name = "real_photos"
    photo_root = "../../shared/realdata"   # VLP_SIM_REALDATA, when set, replaces it
    match_radius_px = 30
    [[photos]]
    file = "luxapose/chandelier0__2013-05-11--02-08-21-25.jpg"
    scene = "luxapose_chandelier"          # shipped name or path
    leds = [{frequency_hz = 5000, center_px = [2608, 3411]}, ...]   # optional truth
    unmodulated_px = [[2688, 3458]]        # optional: lamps without stripes
    camera_position_m = {x = [-2, -1], y = [0.5, 1.5], z = [-0.5, 0.5]}   # optional noted ranges
    note = "..."
"""
from __future__ import annotations

import csv
import io as _io
import math
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..config import Section, file_kind, load_toml
from ..errors import VlpSimError
from ..io import atomic_write_bytes, json_bytes, png_bytes, read_image, to_jsonable
from ..resources import resolve
from ..sim.scene import load_scene
from ..vlp.decoder import DEFAULT_TOLERANCE
from ..vlp.detection import compile_kernels
from ..vlp.locate import FREQUENCY, locate_detailed
from ..vlp.row_time import fit_row_time, periods_from_detections

__all__ = ["RealPhotosConfig", "load_real_photos", "run_real_photos", "is_real_photos_config", "photo_root", "ENV_ROOT"]

#: Environment variable that, when set, replaces the config's ``photo_root``.
ENV_ROOT = "VLP_SIM_REALDATA"

#: Size of the reduced full view and of each enlarged crop in an overlay (px).
_VIEW_H = 640
_CROP = 200


@dataclass(frozen=True)
class PhotoSpec:
    """One photo of the list and its truth (all optional but the file and the scene)."""

    file: Path
    scene: Path
    leds: tuple            # ((frequency_hz, (u, v)), ...)
    unmodulated_px: tuple  # ((u, v), ...)
    camera_range_m: dict   # {"x": (lo, hi), ...}
    note: str


@dataclass(frozen=True)
class RealPhotosConfig:
    name: str
    description: str
    path: Path
    photo_root: Path
    match_radius_px: float
    model: str | None
    tolerance: float
    photos: tuple


def is_real_photos_config(path: str | Path) -> bool:
    """True when the TOML file at ``path`` says ``kind = "real_photos"``."""
    return file_kind(path) == "real_photos"


def photo_root(path: Path, text_root: str) -> Path:
    """Where a config's photos are: ``$VLP_SIM_REALDATA`` when set, else the config's
    ``photo_root`` key ``text_root``, relative to the config file at ``path``."""
    env = os.environ.get(ENV_ROOT)
    return Path(env) if env else (path.parent / text_root)


def open_photo_config(path: str | Path, kind: str) -> tuple:
    """A photo-based config's root section, checked to be of ``kind``, with its ``name``,
    ``description`` and photo folder (:func:`photo_root`): ``(path, root, name, desc, photos_at)``."""
    path = Path(path)
    root = Section(load_toml(path), path)
    if root.string("kind") != kind:
        raise root.error("kind", f'expected "{kind}"')
    name = root.string("name", path.stem)
    desc = root.string("description", "")
    return path, root, name, desc, photo_root(path, root.string("photo_root", "."))


def load_real_photos(path: str | Path) -> RealPhotosConfig:
    """Load and validate a real-photo config (format in the module notes).

    Raises
    ------
    ConfigError
        Naming the file and key of the first problem.
    """
    path, root, name, desc, photos_at = open_photo_config(path, "real_photos")
    radius = root.number("match_radius_px", 30.0, min=1.0, max=1000.0)
    model = root.string("model", None)
    tol = root.number("tolerance", DEFAULT_TOLERANCE, min=0.0, min_exclusive=True, max=0.5, max_exclusive=True)
    photos = []
    for sec in root.sections("photos"):
        f = sec.string("file")
        scene = sec.resource("scene", "scenes")
        leds = []
        raw = sec.raw("leds", [])
        if not isinstance(raw, list):
            raise sec.error("leds", "expected an array of {frequency_hz, center_px} tables")
        for i, item in enumerate(raw):
            s = Section(item, path, sec.key(f"leds[{i}]"))
            fr = s.number("frequency_hz", min=0.0, min_exclusive=True, max=1e7)
            c = s.vector("center_px", 2, min=-1e5, max=1e5)
            s.finish()
            leds.append((fr, (c[0], c[1])))
        un = sec.raw("unmodulated_px", [])
        if not isinstance(un, list) or not all(isinstance(u, list) and len(u) == 2 and
                                                all(isinstance(x, (int, float)) for x in u) for u in un):
            raise sec.error("unmodulated_px", "expected an array of [u, v] pixel pairs")
        rng = {}
        cr = sec.section("camera_position_m", optional=True)
        for ax in ("x", "y", "z"):
            if cr.has(ax):
                rng[ax] = cr.range(ax, min=-1e4, max=1e4)
        cr.finish()
        note = sec.string("note", "")
        sec.finish()
        photos.append(PhotoSpec(Path(f), scene, tuple(leds), tuple((float(a), float(b)) for a, b in un), rng, note))
    if not photos:
        raise root.error("photos", "a real-photo config needs at least one [[photos]] table")
    root.finish()
    return RealPhotosConfig(name, desc, path, photos_at, radius, model, tol, tuple(photos))


# ----------------------------------------------------------------------------- scoring

def _score(spec: PhotoSpec, res, radius_px: float, scene) -> tuple[dict, list]:
    """Per-photo row and per-truth-LED rows."""
    leds = res.leds()
    striped = [k for k, d in enumerate(leds) if d["stripe_period_rows"]]
    freq_of = {led.id: led.profile.frequency_hz for led in scene.leds}
    taken = set()
    rows = []
    for f_true, (u, v) in spec.leds:
        best = None
        for k in striped:
            if k in taken:
                continue
            d = leds[k]
            dist = math.hypot(d["center_px"][0] - u, d["center_px"][1] - v)
            if dist <= max(radius_px, d["radius_px"]) and (best is None or dist < best[0]):
                best = (dist, k)
        row = {"photo": spec.file.name, "truth_hz": f_true, "truth_center_px": [u, v], "found": best is not None,
               "offset_px": None, "frequency_hz": None, "frequency_error_rel": None, "led_id": None,
               "id_hz": None, "id": "none", "id_confidence": None, "id_status": None, "used": False}
        if best is not None:
            taken.add(best[1])
            d = leds[best[1]]
            lid = d["led_id"]
            row.update({"offset_px": best[0], "frequency_hz": d["frequency_hz"],
                        "frequency_error_rel": (d["frequency_hz"] / f_true - 1.0) if d["frequency_hz"] else None,
                        "led_id": lid, "id_confidence": d.get("id_confidence"), "id_status": d.get("id_status"),
                        "used": d["used"]})
            if lid is not None:
                row["id_hz"] = freq_of.get(lid)
                row["id"] = "right" if freq_of.get(lid) == f_true else "wrong"
        rows.append(row)
    spurious = [k for k in striped if k not in taken and not any(
        math.hypot(leds[k]["center_px"][0] - a, leds[k]["center_px"][1] - b) <= max(radius_px, leds[k]["radius_px"])
        for a, b in spec.unmodulated_px)]
    flat_ided = sum(1 for a, b in spec.unmodulated_px for d in leds if d["led_id"] is not None and
                    math.hypot(d["center_px"][0] - a, d["center_px"][1] - b) <= max(radius_px, d["radius_px"]))
    errs = [abs(r["frequency_error_rel"]) for r in rows if r["frequency_error_rel"] is not None]
    fix = res.fix
    # A suspect fix has a pose too (docs/design.md section 21): shown with its status.
    posed = fix.status in ("ok", "suspect") and fix.position_m is not None
    in_range = None
    if posed and spec.camera_range_m:
        in_range = all(lo <= fix.position_m["xyz".index(ax)] <= hi for ax, (lo, hi) in spec.camera_range_m.items())
    photo = {
        "photo": spec.file.name, "scene": scene.name, "leds_present": len(spec.leds),
        "leds_found": sum(r["found"] for r in rows), "ids_right": sum(r["id"] == "right" for r in rows),
        "ids_wrong": sum(r["id"] == "wrong" for r in rows), "spurious_striped": len(spurious),
        "spurious_identified": sum(1 for k in spurious if leds[k]["led_id"] is not None),
        "unmodulated_present": len(spec.unmodulated_px), "unmodulated_identified": flat_ided,
        "freq_error_median_rel": statistics.median(errs) if errs else None,
        "freq_error_max_rel": max(errs) if errs else None,
        "status": fix.status, "reason": fix.reason, "method": fix.method,
        "position_m": [float(c) for c in fix.position_m] if posed else None,
        "yaw_deg": fix.yaw_deg, "roll_deg": fix.roll_deg, "pitch_deg": fix.pitch_deg,
        "residual_px": fix.residual_px, "leds_used": list(fix.leds_used), "ambiguous": fix.ambiguous,
        "position_sigma_m": (fix.checks or {}).get("position_sigma_m") if posed else None,
        "alternatives": [dict(a) for a in fix.alternatives],
        "noted_position_m": {k: list(v) for k, v in spec.camera_range_m.items()}, "in_noted_range": in_range,
        "leds_detected": len(res.detections), "time_s": res.t_total_s,
        "time_detect_s": res.t_detect_s, "note": spec.note,
    }
    return photo, rows


def _row_time(periods, scene) -> dict:
    """The row time of one photo's periods against its scene's camera (relative deviation, SE)."""
    fit = fit_row_time(periods, sorted({led.profile.frequency_hz for led in scene.leds}))
    if not fit.ok:
        return {"row_time_s": None, "row_time_dev_rel": None, "row_time_se_rel": None}
    return {"row_time_s": fit.row_time_s, "row_time_dev_rel": fit.row_time_s / scene.camera.row_time_s - 1.0,
            "row_time_se_rel": fit.row_time_se_s / fit.row_time_s}


# ----------------------------------------------------------------------------- overlays

_COLOURS = {"used": (80, 220, 80), "identified": (0, 220, 255), "ambiguous": (0, 140, 255),
            "refused": (60, 60, 255), "unmodulated": (170, 170, 170), "classifier": (0, 220, 255)}


def _display(img: np.ndarray) -> np.ndarray:
    """8-bit BGR with a gamma of 1/2: the dark photos' background becomes visible."""
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    lut = np.array([255.0 * (i / 255.0) ** 0.5 for i in range(256)], np.uint8)
    return cv2.LUT(img, lut)


def _label(img, text, org, scale=0.45, colour=(255, 255, 255)):
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _colour(d: dict) -> tuple:
    if d["used"]:
        return _COLOURS["used"]
    return _COLOURS.get(d.get("id_status") or ("classifier" if d["led_id"] is not None else "refused"),
                        _COLOURS["refused"])


def _overlay(img: np.ndarray, spec: PhotoSpec, res, photo_row: dict, radius_px: float) -> np.ndarray:
    """A reduced full view with outlines and truth marks beside enlarged crops of each LED."""
    H, W = img.shape[:2]
    s = _VIEW_H / H
    view = _display(cv2.resize(img, (max(1, round(W * s)), _VIEW_H), interpolation=cv2.INTER_AREA))
    leds = res.leds()
    for d in leds:
        c = (round(d["center_px"][0] * s), round(d["center_px"][1] * s))
        cv2.circle(view, c, max(4, round(d["radius_px"] * s) + 3), _colour(d), 1, cv2.LINE_AA)
    for _f, (u, v) in spec.leds:
        c = (round(u * s), round(v * s))
        cv2.drawMarker(view, c, (255, 255, 255), cv2.MARKER_CROSS, 6, 1)
    # Crops: every truth LED and every striped detection near none.
    centres = [("truth", f, (u, v)) for f, (u, v) in spec.leds]
    for d in leds:
        if d["stripe_period_rows"] and not any(math.hypot(d["center_px"][0] - u, d["center_px"][1] - v) <=
                                               max(radius_px, d["radius_px"]) for _f, (u, v) in spec.leds):
            centres.append(("extra", None, tuple(d["center_px"])))
    for a, b in spec.unmodulated_px:
        centres.append(("flat", None, (a, b)))
    crops = []
    for kind, f_true, (u, v) in centres[:12]:
        near = [d for d in leds if math.hypot(d["center_px"][0] - u, d["center_px"][1] - v) <=
                max(radius_px, d["radius_px"])]
        r = max([d["radius_px"] for d in near] + [40.0])
        half = int(round(2.2 * r))
        x0, y0 = int(round(u)) - half, int(round(v)) - half
        tile = np.zeros((2 * half, 2 * half, 3), np.uint8)
        sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + 2 * half, W), min(y0 + 2 * half, H)
        if sx1 > sx0 and sy1 > sy0:
            src = img[sy0:sy1, sx0:sx1]
            tile[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = _display(src) if src.ndim == 3 else _display(src)
        k = _CROP / (2 * half)
        tile = cv2.resize(tile, (_CROP, _CROP), interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_NEAREST)
        for d in near:
            c = ((d["center_px"][0] - x0) * k, (d["center_px"][1] - y0) * k)
            cv2.circle(tile, (round(c[0]), round(c[1])), max(3, round(d["radius_px"] * k)), _colour(d), 1,
                       cv2.LINE_AA)
        d = min(near, key=lambda d: math.hypot(d["center_px"][0] - u, d["center_px"][1] - v)) if near else None
        head = f"truth {f_true:g} Hz" if kind == "truth" else {"extra": "not in truth", "flat": "unmodulated lamp"}[kind]
        _label(tile, head, (4, 14))
        if d is None:
            _label(tile, "not detected", (4, _CROP - 8), colour=(60, 60, 255))
        else:
            fr = f"{d['frequency_hz']:.0f} Hz" if d["frequency_hz"] else "no period"
            _label(tile, fr, (4, _CROP - 26), colour=_colour(d))
            if d["led_id"] is not None:
                conf = d.get("id_confidence")
                txt = f"ID {d['led_id']}" + (f"  p={conf:.2f}" if conf is not None else "")
            else:
                txt = d.get("id_status") or "no ID"
            _label(tile, txt, (4, _CROP - 8), colour=_colour(d))
        cv2.rectangle(tile, (0, 0), (_CROP - 1, _CROP - 1), (90, 90, 90), 1)
        crops.append(tile)
    cols = 2
    rows = max(1, -(-len(crops) // cols))
    grid = np.zeros((max(rows * _CROP, _VIEW_H), cols * _CROP, 3), np.uint8)
    for i, t in enumerate(crops):
        r, c = divmod(i, cols)
        grid[r * _CROP:(r + 1) * _CROP, c * _CROP:(c + 1) * _CROP] = t
    canvas = np.zeros((max(_VIEW_H, grid.shape[0]) + 22, view.shape[1] + grid.shape[1] + 6, 3), np.uint8)
    canvas[:_VIEW_H, :view.shape[1]] = view
    canvas[:grid.shape[0], view.shape[1] + 6:] = grid
    fix = res.fix
    if fix.status in ("ok", "suspect") and fix.position_m is not None:
        p = fix.position_m
        line = (("suspect " if fix.status == "suspect" else "") + f"fix ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m, yaw {fix.yaw_deg:.0f}, roll {fix.roll_deg:.1f}, "
                f"pitch {fix.pitch_deg:.1f} deg, residual {fix.residual_px:.2f} px"
                + ("  [ambiguous]" if fix.ambiguous else ""))
    else:
        line = f"no fix: {fix.reason}"[:120]
    _label(canvas, line, (4, canvas.shape[0] - 6), 0.42)
    return canvas


# ----------------------------------------------------------------------------- tables

def _pct(v, digits=1):
    return "-" if v is None else f"{100 * v:.{digits}f}"


def _markdown(cfg: RealPhotosConfig, photos: list, leds: list) -> str:
    lines = [f"# {cfg.name}", "", cfg.description, "",
             "Regenerate: `vlp-sim experiment experiments/real_photos.toml --out results/real_photos` "
             f"(photos from `{ENV_ROOT}` or the config's photo_root; never copied here).", "",
             "| photo | LEDs found / present | IDs right / wrong | spurious (IDed) | freq. error median / max (%) "
             "| fix | position (m) | sigma x / y / z (m) | roll / pitch / yaw (deg) | residual (px) | in noted range "
             "| time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in photos:
        pos = "-" if p["position_m"] is None else "(" + ", ".join(f"{c:.2f}" for c in p["position_m"]) + ")"
        ang = ("-" if p["position_m"] is None else
               f"{p['roll_deg']:.1f} / {p['pitch_deg']:.1f} / {p['yaw_deg']:.1f}" if p["roll_deg"] is not None
               else f"- / - / {p['yaw_deg']:.1f}")
        fix = p["status"] + (" (ambiguous)" if p["ambiguous"] and not p["reason"].startswith("ambiguous") else "")
        if p["status"] != "ok":
            fix += f": {p['reason']}"
        rng = "-" if p["in_noted_range"] is None else ("yes" if p["in_noted_range"] else "no")
        res = "-" if p["residual_px"] is None else f"{p['residual_px']:.2f}"
        sig = ("-" if not p.get("position_sigma_m") else " / ".join(f"{c:.2f}" for c in p["position_sigma_m"]))
        lines.append(f"| {p['photo']} | {p['leds_found']} / {p['leds_present']} | {p['ids_right']} / {p['ids_wrong']} "
                     f"| {p['spurious_striped']} ({p['spurious_identified']}) "
                     f"| {_pct(p['freq_error_median_rel'])} / {_pct(p['freq_error_max_rel'])} | {fix} | {pos} | {sig} | {ang} "
                     f"| {res} | {rng} | {p['time_s']:.2f} |")
    lines += ["", "Per LED:", "",
              "| photo | nominal (Hz) | measured (Hz) | error (%) | ID | confidence | status | used | offset (px) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in leds:
        meas = "-" if r["frequency_hz"] is None else f"{r['frequency_hz']:.0f}"
        conf = "-" if r["id_confidence"] is None else f"{r['id_confidence']:.2f}"
        off = "-" if r["offset_px"] is None else f"{r['offset_px']:.1f}"
        idt = "-" if r["led_id"] is None else f"{r['led_id']} ({r['id']})"
        st = r["id_status"] or ("not found" if not r["found"] else "-")
        lines.append(f"| {r['photo']} | {r['truth_hz']:g} | {meas} | {_pct(r['frequency_error_rel'], 2)} | {idt} "
                     f"| {conf} | {st} | {'yes' if r['used'] else 'no'} | {off} |")
    return "\n".join(lines) + "\n"


def _csv(rows: list, keys: list) -> bytes:
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for r in rows:
        w.writerow(["" if r.get(k) is None else (";".join(f"{x:g}" if isinstance(x, float) else str(x) for x in r[k])
                                                 if isinstance(r.get(k), list) else r[k]) for k in keys])
    return buf.getvalue().encode()


_PHOTO_KEYS = ["photo", "scene", "leds_present", "leds_found", "ids_right", "ids_wrong", "spurious_striped",
               "spurious_identified", "unmodulated_present", "unmodulated_identified", "freq_error_median_rel",
               "freq_error_max_rel", "status", "reason", "position_m", "position_sigma_m", "yaw_deg", "roll_deg",
               "pitch_deg", "residual_px", "ambiguous", "in_noted_range", "leds_detected", "row_time_dev_rel", "row_time_se_rel",
               "time_s"]
_LED_KEYS = ["photo", "truth_hz", "truth_center_px", "found", "offset_px", "frequency_hz", "frequency_error_rel",
             "led_id", "id_hz", "id", "id_confidence", "id_status", "used"]


def run_real_photos(cfg: RealPhotosConfig, out: str | Path) -> dict:
    """Locate and score every photo of ``cfg``; write the report into ``out``; return the summary.

    Raises
    ------
    VlpSimError
        Photos missing (all named, with where they were looked for), a photo of
        the wrong size for its scene's camera, unreadable files.
    """
    out = Path(out)
    missing = [str(cfg.photo_root / p.file) for p in cfg.photos if not (cfg.photo_root / p.file).is_file()]
    if missing:
        where = f"${ENV_ROOT}" if os.environ.get(ENV_ROOT) else f"photo_root of {cfg.path.name}"
        raise VlpSimError(f"{len(missing)} of {len(cfg.photos)} photos not found (looked in {cfg.photo_root}, the "
                          f"{where}; point {ENV_ROOT} at the folder holding them): {', '.join(missing[:3])}"
                          + (" ..." if len(missing) > 3 else ""))
    model = cfg.model
    if model is not None and model != FREQUENCY:
        model = str(resolve("models", model, cfg.path.parent))
    photos, leds = [], []
    scenes: dict = {}
    pooled: dict = {}
    # The detector's compiled kernels load once per process (~0.5 s): before the clock
    # starts, so that a photo's time is the work on that photo.
    compile_kernels()
    for spec in cfg.photos:
        t0 = time.perf_counter()
        img = read_image(cfg.photo_root / spec.file)
        t_read = time.perf_counter() - t0
        if spec.scene not in scenes:
            scenes[spec.scene] = load_scene(spec.scene)
        scene = scenes[spec.scene]
        try:
            res = locate_detailed(img, scene, model, tolerance=cfg.tolerance)
        except VlpSimError as exc:
            raise VlpSimError(f"{spec.file}: {exc}") from None
        photo, rows = _score(spec, res, cfg.match_radius_px, scene)
        photo["time_read_s"] = t_read
        per = periods_from_detections(res.detections, meta={"photo": spec.file.name})
        pooled.setdefault(scene.name, (scene, []))[1].extend(per)
        photo.update(_row_time(per, scene))
        photos.append(photo)
        leds += rows
        stem = spec.file.stem
        atomic_write_bytes(out / "fixes" / f"{stem}.json", json_bytes(res.to_dict()))
        atomic_write_bytes(out / "overlays" / f"{stem}.png",
                           png_bytes(_overlay(img, spec, res, photo, cfg.match_radius_px), compression=9))
        del img
    errs = [abs(r["frequency_error_rel"]) for r in leds if r["frequency_error_rel"] is not None]
    with_truth = [p for p in photos if p["leds_present"] >= 3]
    totals = {
        "photos": len(photos), "leds_present": sum(p["leds_present"] for p in photos),
        "leds_found": sum(p["leds_found"] for p in photos), "ids_right": sum(p["ids_right"] for p in photos),
        "ids_wrong": sum(p["ids_wrong"] for p in photos),
        "spurious_striped": sum(p["spurious_striped"] for p in photos),
        "spurious_identified": sum(p["spurious_identified"] for p in photos),
        "unmodulated_identified": sum(p["unmodulated_identified"] for p in photos),
        "freq_error_median_rel": statistics.median(errs) if errs else None,
        "freq_error_max_rel": max(errs) if errs else None,
        "photos_with_3_leds": len(with_truth),
        "fixes_with_3_leds": sum(1 for p in with_truth if p["status"] == "ok"),
        "suspect_with_3_leds": sum(1 for p in with_truth if p["status"] == "suspect"),
        "fixes_ambiguous": sum(1 for p in photos if p["ambiguous"]),
        "residual_max_px": max((p["residual_px"] for p in photos if p["residual_px"] is not None), default=None),
        "time_median_s": statistics.median(p["time_s"] for p in photos),
    }
    row_times = {}
    for name, (scene, per) in pooled.items():
        fit = fit_row_time(per, sorted({led.profile.frequency_hz for led in scene.leds}))
        d = fit.to_dict()
        d["camera_row_time_s"] = scene.camera.row_time_s
        d["deviation_rel"] = fit.row_time_s / scene.camera.row_time_s - 1.0 if fit.ok else None
        d["photos"] = sum(1 for p in photos if p["scene"] == name)
        row_times[name] = d
    atomic_write_bytes(out / "row_time.json", json_bytes(to_jsonable(row_times)))
    summary = {"name": cfg.name, "description": cfg.description, "config": cfg.path.name, "totals": totals,
               "row_time": {k: {x: v[x] for x in ("status", "row_time_s", "row_time_se_s", "camera_row_time_s",
                                                  "deviation_rel", "leds_used", "photos", "ambiguous", "reason")}
                            for k, v in row_times.items()},
               "photos": photos, "leds": leds}
    atomic_write_bytes(out / "summary.json", json_bytes(to_jsonable(summary)))
    md = _markdown(cfg, photos, leds)
    t = totals
    md += (f"\nTotals: {t['leds_found']} of {t['leds_present']} LEDs found, {t['ids_right']} IDs right, "
           f"{t['ids_wrong']} wrong, {t['spurious_identified']} spurious IDs, {t['unmodulated_identified']} "
           f"unmodulated lamps identified; frequency error median {_pct(t['freq_error_median_rel'], 2)} %, max "
           f"{_pct(t['freq_error_max_rel'], 2)} %; {t['fixes_with_3_leds']} ok and {t['suspect_with_3_leds']} "
           f"suspect fixes of {t['photos_with_3_leds']} photos with 3+ LEDs ({t['fixes_ambiguous']} ambiguous); median time {t['time_median_s']:.2f} s per "
           "photo (detect + identify + solve, one process).\n")
    md += ("\nRow time from the striped detections and the scene's codebook frequencies (which LED is which "
           "unused; `vlp-sim calibrate-row-time`), against the camera file's:\n\n"
           "| scene | photos | LEDs | row time (s) | standard error | vs camera (%) | per photo (%) |\n"
           "|---|---|---|---|---|---|---|\n")
    for name, d in row_times.items():
        per = ", ".join(_pct(p["row_time_dev_rel"], 2) for p in photos if p["scene"] == name)
        if d["status"] == "ok":
            md += (f"| {name} | {d['photos']} | {d['leds_used']} | {d['row_time_s']:.4e} | "
                   f"{100 * d['row_time_se_s'] / d['row_time_s']:.2f} % | {_pct(d['deviation_rel'], 2)} | {per} |\n")
        else:
            md += f"| {name} | {d['photos']} | - | failed: {d['reason']} | - | - | {per} |\n"
    atomic_write_bytes(out / "summary.md", md.encode())
    atomic_write_bytes(out / "photos.csv", _csv(photos, _PHOTO_KEYS))
    atomic_write_bytes(out / "leds.csv", _csv(leds, _LED_KEYS))
    return summary
