"""How detection holds up when the development photos are changed as other cameras and rooms change them.

    .venv/bin/python scripts/photo_robustness.py [--realdata DIR] [--out results/real_photos]

Each Luxapose development photo (``DIR/luxapose``, default ``$VLP_SIM_REALDATA`` or
``../shared/realdata``; never copied) is detected as it is and after each of these
changes, one at a time:

- ``rot90``, ``rot180``: turned (the readout lines run along rows after a quarter turn);
- ``half``, ``quarter``: area-reduced 2x and 4x (LEDs 2-4x smaller, stripe periods 2-4x
  shorter; the frequency then uses a 2-4x longer line time);
- ``jpeg40``: re-encoded at JPEG quality 40;
- ``noise5``, ``noise8``: Gaussian noise of 5 and 8 DN per channel (seed 0), clipped at 0
  and 255 as a sensor's black level and saturation clip it;
- ``dark0.4``: exposure scaled by 0.4 (integer truncation);
- ``grey``: converted to one channel;
- ``blur1.5``, ``blur3``: Gaussian blur of 1.5 and 3 px (defocus, a soft lens).

A striped LED counts as found when a beacon with a period lies within max(40 px / scale,
3 radii) of its truth centre (mapped through the change); every other beacon with a
period is spurious. The frequency error uses truth.json's row time (times the scale).
Writes ``robustness.md`` and ``robustness.json`` into ``--out`` and prints the table.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from vlp_sim.vlp.detection import DetectionCapWarning, compile_kernels, detect_leds  # noqa: E402


def variants(img: np.ndarray):
    """(name, image, scale, map of a truth centre (u, v) into the changed image)."""
    H, W = img.shape[:2]
    yield "orig", img, 1.0, lambda u, v: (u, v)
    yield "rot90", cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE), 1.0, lambda u, v: (H - 1 - v, u)
    yield "rot180", cv2.rotate(img, cv2.ROTATE_180), 1.0, lambda u, v: (W - 1 - u, H - 1 - v)
    yield "half", cv2.resize(img, (W // 2, H // 2), interpolation=cv2.INTER_AREA), 2.0, lambda u, v: (u / 2, v / 2)
    yield "quarter", cv2.resize(img, (W // 4, H // 4), interpolation=cv2.INTER_AREA), 4.0, lambda u, v: (u / 4, v / 4)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 40])
    yield "jpeg40", cv2.imdecode(buf, cv2.IMREAD_COLOR), 1.0, lambda u, v: (u, v)
    for sd in (5, 8):
        noisy = np.clip(img + np.random.default_rng(0).normal(0.0, sd, img.shape), 0, 255).astype(np.uint8)
        yield f"noise{sd}", noisy, 1.0, lambda u, v: (u, v)
    yield "dark0.4", (img * 0.4).astype(np.uint8), 1.0, lambda u, v: (u, v)
    yield "grey", cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), 1.0, lambda u, v: (u, v)
    for sg in (1.5, 3.0):
        yield f"blur{sg:g}", cv2.GaussianBlur(img, (0, 0), sg), 1.0, lambda u, v: (u, v)


def score(obs, leds, scale, mapping, row_time):
    """Found, spurious and frequency errors (%) of one detection against the truth."""
    beacons = [o for o in obs if o.is_beacon and o.stripe_period_rows > 0]
    used, errors = set(), []
    for led in leds:
        u, v = mapping(*led["center_px_approx"])
        cands = [(float(np.hypot(o.center_px[0] - u, o.center_px[1] - v)), i) for i, o in enumerate(beacons)
                 if i not in used]
        cands = [c for c in cands if c[0] <= max(40.0 / scale, 3.0 * beacons[c[1]].radius_px)]
        if cands:
            _, i = min(cands)
            used.add(i)
            f = 1.0 / (beacons[i].stripe_period_rows * row_time * scale)
            errors.append(100.0 * (f / led["frequency_hz"] - 1.0))
    return len(used), len(beacons) - len(used), errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = os.environ.get("VLP_SIM_REALDATA") or str(ROOT.parent / "shared" / "realdata")
    ap.add_argument("--realdata", default=default, help="folder holding luxapose/ (default: %(default)s)")
    ap.add_argument("--out", default=str(ROOT / "results" / "real_photos"), help="where to write robustness.md/json")
    args = ap.parse_args()
    lux = Path(args.realdata) / "luxapose"
    truth_path = lux / "truth.json"
    if not truth_path.is_file():
        sys.exit(f"photo_robustness: {truth_path} not found (give --realdata DIR holding luxapose/truth.json)")
    truth = json.loads(truth_path.read_text())
    row_time = float(truth["row_time_s"])
    compile_kernels()
    rows, per_photo = {}, []
    for name, ph in sorted(truth["photos"].items()):
        img = cv2.imread(str(lux / name), cv2.IMREAD_COLOR)
        if img is None:
            sys.exit(f"photo_robustness: cannot read {lux / name}")
        for vname, im, scale, mapping in variants(img):
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DetectionCapWarning)
                obs = detect_leds(im)
            dt = time.perf_counter() - t0
            found, spurious, errors = score(obs, ph["leds"], scale, mapping, row_time)
            r = rows.setdefault(vname, {"found": 0, "present": 0, "spurious": 0, "errors": [], "seconds": 0.0})
            r["found"] += found
            r["present"] += len(ph["leds"])
            r["spurious"] += spurious
            r["errors"] += errors
            r["seconds"] += dt
            per_photo.append({"photo": name, "change": vname, "found": found, "present": len(ph["leds"]),
                              "spurious": spurious, "freq_error_pct": [round(e, 2) for e in errors],
                              "seconds": round(dt, 3)})
    lines = ["# Detection on changed development photos", "",
             "Regenerate: `.venv/bin/python scripts/photo_robustness.py` (the photos from `VLP_SIM_REALDATA`"
             " or `../shared/realdata`; docstring: what each change is).", "",
             "| change | LEDs found / present | spurious beacons | freq. error median / max (%) | detect time (s, all photos) |",
             "|---|---|---|---|---|"]
    summary = {}
    for vname, r in rows.items():
        e = np.abs(np.asarray(r["errors"], float))
        med = float(np.median(e)) if e.size else float("nan")
        mx = float(e.max()) if e.size else float("nan")
        summary[vname] = {"found": r["found"], "present": r["present"], "spurious": r["spurious"],
                          "freq_error_median_pct": round(med, 2), "freq_error_max_pct": round(mx, 2),
                          "seconds": round(r["seconds"], 2)}
        lines.append(f"| {vname} | {r['found']} / {r['present']} | {r['spurious']} | {med:.2f} / {mx:.2f} | "
                     f"{r['seconds']:.2f} |")
    lines += ["", "Per photo, where anything was missed or spurious:", "",
              "| photo | change | found / present | spurious | freq. errors (%) |", "|---|---|---|---|---|"]
    for p in per_photo:
        if p["found"] < p["present"] or p["spurious"]:
            lines.append(f"| {p['photo']} | {p['change']} | {p['found']} / {p['present']} | {p['spurious']} | "
                         f"{', '.join(f'{e:.1f}' for e in p['freq_error_pct'])} |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.md").write_text("\n".join(lines) + "\n")
    (out / "robustness.json").write_text(json.dumps({"summary": summary, "per_photo": per_photo}, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
