"""Side by side with reality: every LED of a photo next to its render at the located pose (docs/design.md section 22).

``vlp-sim experiment experiments/sim_vs_real.toml --out results/sim_vs_real``
runs :func:`run_sim_vs_real` on a config of ``kind = "sim_vs_real"``. For each
photo: ``locate`` (as ``vlp-sim locate``), a render of the photo's scene at that
pose (the product's renderer and sensor; each LED's stripe phase matched to the
photo's, which a render cannot know), and for every identified LED the same
crop of both images, measured by the same code
(:func:`vlp_sim.study.led_look.measure_crop`): stripe contrast, radial ratio,
edge width, apparent duty, colour.

Outputs: ``crops/<photo>__led<ID>.png`` (real | render, the row profile
through the centre and the radial profile of both overlaid), ``summary.md``
and ``summary.json``: per LED and per scene (median over its LEDs) the real and
rendered value of each quantity, the relative gap ``|render - real| / |real|``
and *pass* (gap <= ``tolerance``) or the cause the config names for that scene
and quantity (``[causes.SCENE] QUANTITY = "..."``), or "cause not named".

Config::

    kind = "sim_vs_real"
    photo_root = "../../shared/realdata"   # VLP_SIM_REALDATA, when set, replaces it
    tolerance = 0.15
    seed = 0
    reference_iso = 100    # optional: the ISO the scenes' radiances hold at; a photo's EXIF
                           # ISO over it is the render's analog_gain
    [[photos]]
    file = "luxapose/2014-02-27--18-16-34-97.jpg"
    scene = "luxapose_test_rig"
    group = "floor"        # optional: medians per group of photos too
    [causes.luxapose_test_rig]
    edge_width_px = "why the gap remains"
"""
from __future__ import annotations

import io as _io
import math
import statistics
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..config import file_kind
from ..errors import VlpSimError
from ..io import atomic_write_bytes, json_bytes, photo_iso, read_image
from ..sim.frame import FrameRenderer
from ..sim.scene import load_scene
from . import led_look as L
from .real_photos import ENV_ROOT, open_photo_config

__all__ = ["SimVsRealConfig", "load_sim_vs_real", "is_sim_vs_real_config", "run_sim_vs_real", "compare",
           "phase_of", "ENV_ROOT"]

_QUANTITIES = [k for k in L.QUANTITIES]


@dataclass(frozen=True)
class SimVsRealConfig:
    name: str
    description: str
    path: Path
    photo_root: Path
    tolerance: float
    seed: int
    reference_iso: float | None
    photos: tuple       # ((file, scene path), ...)
    causes: dict        # scene name -> {quantity: cause}


def is_sim_vs_real_config(path: str | Path) -> bool:
    """True when the TOML file at ``path`` says ``kind = "sim_vs_real"``."""
    return file_kind(path) == "sim_vs_real"


def load_sim_vs_real(path: str | Path) -> SimVsRealConfig:
    """Load and validate a sim-vs-real config (format in the module notes).

    Raises
    ------
    ConfigError
        Naming the file and key of the first problem.
    """
    path, root, name, desc, photos_at = open_photo_config(path, "sim_vs_real")
    tol = root.number("tolerance", 0.15, min=0.0, min_exclusive=True, max=10.0)
    seed = root.integer("seed", 0, min=0, max=2 ** 63 - 1)
    ref_iso = root.number("reference_iso", None, min=1.0, max=1e6)
    photos = []
    for sec in root.sections("photos"):
        photos.append((Path(sec.string("file")), sec.resource("scene", "scenes"), sec.string("group", "")))
        sec.finish()
    if not photos:
        raise root.error("photos", "a sim_vs_real config needs at least one [[photos]] table")
    causes = {}
    cs = root.section("causes", optional=True)
    for scene_name in list(cs.data):
        sub = cs.section(scene_name, doc="a scene's causes (the table is named after the scene)")
        causes[scene_name] = {}
        for q in _QUANTITIES:
            if sub.has(q):
                causes[scene_name][q] = sub.string(q, doc=f"why the scene's {q} misses the tolerance")
        sub.finish()
    cs.finish()
    root.finish()
    return SimVsRealConfig(name, desc, path, photos_at, tol, seed, ref_iso, tuple(photos), causes)


# -- measuring -------------------------------------------------------------------------

def phase_of(profile: np.ndarray, period_px: float) -> float:
    """Phase (rad) of the stripes' fundamental along a profile (its first sample at 0).

    Taken on the profile normalised between its envelopes, over its bright part
    (:func:`vlp_sim.study.led_look.normalised`): the LED's own envelope, a bump about
    a period wide, would otherwise lend the fundamental a phase of its own.
    """
    n, m = L.normalised(np.asarray(profile, np.float32), period_px)
    if m.sum() < 2:
        m = np.ones(n.shape, bool)
    x = np.flatnonzero(m)
    w = n[m] - 0.5
    z = np.sum(w * np.exp(-2j * math.pi * x / period_px))
    return float(np.angle(z))


def crop_half(led: dict) -> int:
    """Half size (px) of an LED's crop: its glow (1.6 face radii) or three detected radii, at least 40 px."""
    return int(round(max(1.6 * led.get("face_radius_px", 0.0), 3.0 * led["radius_px"], 40.0)))


def compare(real: np.ndarray, render: np.ndarray, center, period_px: float, readout_axis: str) -> dict:
    """The quantities of two crops of the same LED (the same code on both), and their relative gaps."""
    a = L.measure_crop(real, center, period_px, readout_axis)
    b = L.measure_crop(render, center, period_px, readout_axis)
    gaps = {}
    for q in _QUANTITIES:
        ra, rb = a[q], b[q]
        gaps[q] = abs(rb - ra) / abs(ra) if (math.isfinite(ra) and math.isfinite(rb) and ra != 0) else math.nan
    return {"real": a, "render": b, "gap": gaps}


def _figure(real: np.ndarray, render: np.ndarray, m: dict, period_px: float, axis: str, title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(14, 3.6), dpi=72, gridspec_kw={"width_ratios": [1, 1, 1.4, 1.1]})
    for a, img, t in ((ax[0], real, "real"), (ax[1], render, "render")):
        a.imshow(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img, cmap="gray",
                 interpolation="nearest", vmin=0, vmax=255)
        a.set_title(t, fontsize=9)
        a.axis("off")
    band = max(int(round(0.25 * period_px)), 1)
    for img, key, style in ((real, "real", "-"), (render, "render", "--")):
        g = L.grey(img)
        c = m[key]["center"]
        ax[2].plot(L.stripe_profile(g, c, axis, band), style, lw=1, label=key)
        r_max = img.shape[0] // 2
        ax[3].plot(L.radial_profile(g, c, period_px, r_max), style, lw=1, label=key)
    ax[2].set_title("profile across the stripes (codes)", fontsize=8)
    ax[3].set_title("radial profile, blurred (codes)", fontsize=8)
    for a in ax[2:]:
        a.tick_params(labelsize=7)
        a.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _render_matched(fr: FrameRenderer, scene, pose, leds: list, real: np.ndarray, seed: int) -> np.ndarray:
    """The render at ``pose`` with each LED's stripe phase shifted onto the photo's."""
    bases = fr.bases(pose, seed=seed)
    # Phases given (zero), not drawn: the shifts below are measured from this frame.
    first = fr.frame(bases, seed=seed, phases=[0.0] * len(scene.leds)).codes
    axis = scene.camera.rolling_axis
    phases = [0.0] * len(scene.leds)
    for led in leds:
        per = led["period_px"]
        rc, cc = L.crop(real, led["center_px"], crop_half(led))
        sc, _ = L.crop(first, led["center_px"], crop_half(led))
        band = max(int(round(0.25 * per)), 1)
        pr = L.stripe_profile(L.grey(rc), cc, axis, band)
        ps = L.stripe_profile(L.grey(sc), cc, axis, band)
        d = phase_of(ps, per) - phase_of(pr, per)
        # A later phase moves the stripes towards higher line indices: delay = shift / (f) in time.
        f = scene.leds[led["slot"]].profile.frequency_hz
        phases[led["slot"]] = (d / (2 * math.pi)) / f
    return fr.frame(bases, seed=seed, phases=phases).codes


def _medians(rs: list, cfg: SimVsRealConfig, scene_name: str) -> dict:
    """Per quantity: the median real and rendered value over ``rs``, the gap, pass or the named cause."""
    qs = {}
    for q in _QUANTITIES:
        a = [r[f"real_{q}"] for r in rs if math.isfinite(r[f"real_{q}"])]
        b = [r[f"render_{q}"] for r in rs if math.isfinite(r[f"render_{q}"])]
        ra = statistics.median(a) if a else math.nan
        rb = statistics.median(b) if b else math.nan
        gap = abs(rb - ra) / abs(ra) if a and b and ra != 0 else math.nan
        ok = math.isfinite(gap) and gap <= cfg.tolerance
        cause = "" if ok else cfg.causes.get(scene_name, {}).get(q, "cause not named")
        qs[q] = {"real": ra, "render": rb, "gap": gap, "pass": ok, "cause": cause, "leds": len(a)}
    return qs


def _fmt(v, digits=3):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}g}"


def run_sim_vs_real(cfg: SimVsRealConfig, out: str | Path) -> dict:
    """Compare every photo of ``cfg`` with its render; write the report into ``out``; return the summary.

    Raises
    ------
    VlpSimError
        Photos missing (named, with where they were looked for), unreadable files.
    """
    out = Path(out)
    missing = [str(cfg.photo_root / f) for f, _, _ in cfg.photos if not (cfg.photo_root / f).is_file()]
    if missing:
        raise VlpSimError(f"{len(missing)} of {len(cfg.photos)} photos not found (looked in {cfg.photo_root}; point "
                          f"{ENV_ROOT} at the folder holding them): {', '.join(missing[:3])}")
    scenes, rows, photos = {}, [], []
    for file, scene_path, group in cfg.photos:
        t0 = time.perf_counter()
        if scene_path not in scenes:
            scenes[scene_path] = load_scene(scene_path)
        scene = scenes[scene_path]
        real = read_image(cfg.photo_root / file)
        fix, leds = L.photo_leds(real, scene)
        pose = L.pose_of(fix)
        iso = photo_iso(cfg.photo_root / file)
        gain = iso / cfg.reference_iso if (iso and cfg.reference_iso) else 1.0
        entry = {"photo": file.name, "scene": scene.name, "fix": fix["status"], "reason": fix.get("reason", ""),
                 "leds": len(leds), "iso": iso, "analog_gain": gain}
        if pose is None:
            entry["time_s"] = time.perf_counter() - t0
            photos.append(entry)
            continue
        shot = scene.replace(sensor=replace(scene.sensor, analog_gain=scene.sensor.analog_gain * gain))
        render = _render_matched(FrameRenderer(shot), shot, pose, leds, real, cfg.seed)
        axis = scene.camera.rolling_axis
        for led in leds:
            half = crop_half(led)
            rc, cc = L.crop(real, led["center_px"], half)
            sc, _ = L.crop(render, led["center_px"], half)
            if sc.ndim == 2 and rc.ndim == 3:
                sc = cv2.cvtColor(sc, cv2.COLOR_GRAY2BGR)
            m = compare(rc, sc, cc, led["period_px"], axis)
            title = (f"{file.name}  LED {led['led_id']} ({scene.leds[led['slot']].profile.frequency_hz:g} Hz), "
                     f"depth {led['depth_m']:.2f} m")
            stem = f"{file.stem}__led{led['led_id']}"
            atomic_write_bytes(out / "crops" / f"{stem}.png", _figure(rc, sc, m, led["period_px"], axis, title))
            rows.append({"photo": file.name, "scene": scene.name, "group": group, "led_id": led["led_id"],
                         "depth_m": led["depth_m"], "period_px": led["period_px"],
                         **{f"real_{q}": m["real"][q] for q in _QUANTITIES},
                         **{f"render_{q}": m["render"][q] for q in _QUANTITIES},
                         **{f"gap_{q}": m["gap"][q] for q in _QUANTITIES}, "crop": f"crops/{stem}.png"})
        entry["time_s"] = time.perf_counter() - t0
        photos.append(entry)
        del real, render
    per_scene = {name: _medians([r for r in rows if r["scene"] == name], cfg, name)
                 for name in dict.fromkeys(r["scene"] for r in rows)}
    per_group = {}
    for name, group in dict.fromkeys((r["scene"], r["group"]) for r in rows if r["group"]):
        per_group[f"{name}: {group}"] = _medians([r for r in rows if r["scene"] == name and r["group"] == group],
                                                 cfg, name)
    summary = {"name": cfg.name, "tolerance": cfg.tolerance, "photos": photos, "leds": rows, "scenes": per_scene,
               "groups": per_group, "quantities": L.QUANTITIES}
    atomic_write_bytes(out / "summary.json", json_bytes(summary))
    atomic_write_bytes(out / "summary.md", _markdown(cfg, summary).encode())
    return summary


def _markdown(cfg: SimVsRealConfig, s: dict) -> str:
    lines = [f"# {cfg.name}", "", cfg.description, "",
             f"Regenerate: `vlp-sim experiment experiments/{cfg.path.name} --out results/{cfg.name}` (photos from "
             f"`{ENV_ROOT}` or the config's photo_root; never copied here). Each quantity is measured by the same "
             "code (`vlp_sim/study/led_look.py`) on the photo's crop and on the render's, at the pose `locate` "
             f"finds; pass: relative gap <= {100 * cfg.tolerance:g} %.", "",
             "Quantities: " + "; ".join(f"**{k}**: {v}" for k, v in L.QUANTITIES.items()) + ".", ""]
    tables = [(f"{name} (median over its LEDs)", qs) for name, qs in s["scenes"].items()]
    tables += [(f"{name} (median over the LEDs of these photos)", qs) for name, qs in s.get("groups", {}).items()]
    for title, qs in tables:
        lines += [f"## {title}", "", "| quantity | real | render | gap | pass / cause |",
                  "|---|---|---|---|---|"]
        for q, d in qs.items():
            verdict = "pass" if d["pass"] else f"not met: {d['cause']}"
            lines.append(f"| {q} | {_fmt(d['real'])} | {_fmt(d['render'])} | {_fmt(100 * d['gap'], 2)} % | "
                         f"{verdict} |")
        lines.append("")
    lines += ["## Per LED (real / render)", "", "| photo | LED | " + " | ".join(_QUANTITIES) + " |",
              "|---|---|" + "---|" * len(_QUANTITIES)]
    for r in s["leds"]:
        lines.append(f"| {r['photo']} | {r['led_id']} | " + " | ".join(
            f"{_fmt(r['real_' + q])} / {_fmt(r['render_' + q])}" for q in _QUANTITIES) + " |")
    lines += ["", "Photos:", ""]
    for p in s["photos"]:
        lines.append(f"- {p['photo']}: fix {p['fix']}{' (' + p['reason'] + ')' if p['reason'] else ''}, "
                     f"{p['leds']} LEDs, {p.get('time_s', 0):.1f} s")
    return "\n".join(lines) + "\n"
