"""Measure the luminaire diameters of the Luxapose scenes from the development photos.

Method (quoted in scenes/luxapose_*.toml): for each striped LED of a photo,

1. the camera pose is the PnP fix (OpenCV SQPnP / P3P + LM, vlp_sim.solve_pose) on
   the approximate centres of truth.json (good to ~10 px), with the Lumia camera;
   its depth Z_c (m) is the LED's coordinate along the optical axis;
2. the luminaire's outline: the grey image around the centre, a running maximum
   over one stripe period across the stripes (which fills the dark stripes), a
   Gaussian blur (sigma 2 px), and the region above a fraction (10 %, 50 %) of
   the peak over the background; its extent ALONG the stripes (px), which the
   running maximum does not widen, is the outline diameter;
3. diameter (m) = outline diameter (px) * Z_c / f (f = 5620 px).

Photos whose PnP has several admissible solutions (3 LEDs) use the chosen one;
the depth differs between P3P roots by ~10 %. Prints one line per LED and the
median per luminaire. Needs the development set (../shared/realdata or
VLP_SIM_REALDATA).

    .venv/bin/python scripts/measure_luminaire_diameters.py
"""
from __future__ import annotations

import json
import os
import statistics
import sys
from pathlib import Path

import cv2
import numpy as np

import vlp_sim as v

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get("VLP_SIM_REALDATA", ROOT.parent / "shared" / "realdata")) / "luxapose"


def outline_px(grey, u, v, period, frac, half=220):
    c = grey[max(v - half, 0):v + half, max(u - half, 0):u + half].astype(np.float32)
    k = int(round(period)) | 1
    env = cv2.dilate(c, np.ones((1, k), np.uint8))          # stripes run along image y (readout along x)
    env = cv2.GaussianBlur(env, (0, 0), 2.0)
    border = np.concatenate([env[:15].ravel(), env[-15:].ravel(), env[:, :15].ravel(), env[:, -15:].ravel()])
    bg = float(np.median(border))
    peak = float(env.max()) - bg
    mask = ((env - bg) > frac * peak).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask)
    cy, cx = min(v, half), min(u, half)
    k = lab[cy, cx] if lab[cy, cx] > 0 else 1 + int(np.argmax(st[1:, 4]))
    return float(st[k, 3])   # height of the region: extent along the stripes (px)


def main() -> int:
    if not REAL.is_dir():
        print(f"development photos not found at {REAL} (set VLP_SIM_REALDATA)", file=sys.stderr)
        return 2
    truth = json.loads((REAL / "truth.json").read_text())
    cam = v.load_scene(ROOT / "scenes" / "luxapose_test_rig.toml").camera
    per = {}
    for name, info in truth["photos"].items():
        room = "test_rig" if name.startswith("2014") else "chandelier"
        r = truth["rooms"][room]
        leds = {int(f): (x, y, r["led_height_m"]) for f, (x, y) in r["leds_hz_to_xy_m"].items()}
        obs = [(l["frequency_hz"], l["center_px_approx"]) for l in info["leds"]]
        fix = v.solve_pose(obs, leds, cam, method="pnp")
        if not fix.ok:
            print(f"{name}: no fix ({fix.reason})")
            continue
        grey = cv2.imread(str(REAL / name), cv2.IMREAD_GRAYSCALE)
        R = fix.pose.R_world_from_camera
        for f, (u, vv) in obs:
            z = float(((np.array(leds[f]) - fix.position_m) @ R)[2])
            period = 1.0 / (f * cam.row_time_s)
            d10, d50 = (outline_px(grey, int(u), int(vv), period, q) for q in (0.1, 0.5))
            m10, m50 = d10 * z / cam.fx, d50 * z / cam.fx
            per.setdefault((room, f), []).append((m10, m50))
            print(f"{name:44s} {f:5d} Hz  Z_c {z:6.2f} m  outline {d10:5.0f} px (10 %) {d50:5.0f} px (50 %)"
                  f" -> {100 * m10:5.1f} cm / {100 * m50:5.1f} cm{'  [ambiguous fix]' if fix.ambiguous else ''}")
    print("\nmedian diameter per luminaire (10 % outline / 50 % core):")
    for (room, f), vals in sorted(per.items()):
        print(f"  {room:10s} {f:5d} Hz: {100 * statistics.median(a for a, _ in vals):5.1f} cm / "
              f"{100 * statistics.median(b for _, b in vals):5.1f} cm  ({len(vals)} photos)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
