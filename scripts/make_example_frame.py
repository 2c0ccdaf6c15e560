"""Regenerate results/example_frame: one labelled frame of the paper's rig and its LEDs enlarged.

    .venv/bin/python scripts/make_example_frame.py [--out results/example_frame]

Runs ``vlp-sim render --scene paper_rig --pose -0.1,0.2,0.1,30 --seed 7`` into the
folder (``frame.png``, ``labels.json``), then writes ``led_crops_x4.png``: a 96 x 96 px
crop around each visible LED's labelled pixel, enlarged 4x (nearest neighbour, so the
stripes' rows stay visible), side by side.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VLP = [sys.executable, "-m", "vlp_sim"]
HALF = 48
SCALE = 4


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "example_frame", help="output folder")
    args = ap.parse_args(argv)
    subprocess.run([*VLP, "render", "--scene", "paper_rig", "--pose", "-0.1,0.2,0.1,30", "--seed", "7",
                    "--out", str(args.out)], check=True, cwd=ROOT)
    img = cv2.imread(str(args.out / "frame.png"), cv2.IMREAD_UNCHANGED)
    labels = json.loads((args.out / "labels.json").read_text())
    crops = []
    for led in labels["leds"]:
        if not led["visible"]:
            continue
        u, v = (int(round(c)) for c in led["pixel"])
        pad = np.pad(img, HALF, mode="constant")
        crop = pad[v:v + 2 * HALF, u:u + 2 * HALF]
        crops.append(cv2.resize(crop, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_NEAREST))
    if not crops:
        raise SystemExit("no visible LED in the example frame")
    gap = np.full((crops[0].shape[0], 8) + crops[0].shape[2:], 255 if img.dtype == np.uint8 else 65535, img.dtype)
    row = crops[0]
    for c in crops[1:]:
        row = np.hstack([row, gap, c])
    cv2.imwrite(str(args.out / "led_crops_x4.png"), row)
    print(f"wrote {args.out / 'led_crops_x4.png'} ({len(crops)} LEDs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
