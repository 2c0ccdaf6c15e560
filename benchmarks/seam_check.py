"""Seams at LED window borders: today's renderer against the renderer before issue 9, measured the same way.

    .venv/bin/python benchmarks/seam_check.py [--frames 6] [--json results/benchmarks/seams.json]

The old renderer drew each LED's window (the LED plus a margin) at full
resolution and the rest of the frame 8 x smaller, upsampled: Monte Carlo noise
per pixel inside the window, blotches 8-16 px wide outside, and a step at the
border. For every window of a 2048 x 1536 frame of the paper's rig (a lit room,
ambient radiance 0.02, so the background is visible) this prints, in 8-bit,
12-bit and 12-bit gamma-2.2 output:

- ``texture``: the mean absolute second difference along rows of the
  noise-free linear frame relative to its level, in a ring 1-4 px inside the
  border and in one 1-4 px outside: pixel-scale texture (Monte Carlo noise),
  blind to the smooth gradient (the same on both sides, and small, = no seam);
- ``step_z`` (today's renderer): pixels of the two rings binned by their
  noise-free radiance, the mean code fitted by a line in each bin, and the
  difference of the two sides' mean residuals over frames of new noise, in
  standard errors (the largest over the bins; under about 3: no step). The old
  renderer's noise-free frame carries its seam itself, so there the texture
  shows it.

``--png`` writes crops of one window's border, old and new, 12-bit gamma output
stretched, for a look.

The test ``tests/test_realism.py::test_no_seam_at_window_borders`` asserts the
new renderer's figures on a smaller frame.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import vlp_sim as v  # noqa: E402
from vlp_sim.sim.sensor import raw_codes  # noqa: E402
from vlp_sim.sim.isp import process  # noqa: E402
from vlp_sim.seeds import frame_rng  # noqa: E402

from legacy_render import LegacyFrameRenderer, legacy_sensor_apply  # noqa: E402


def rings(shape, window):
    H, W = shape
    x0, y0, x1, y1 = window
    yy, xx = np.mgrid[0:H, 0:W]
    din = np.minimum.reduce([xx - x0, x1 - 1 - xx, yy - y0, y1 - 1 - yy])
    return (din >= 1) & (din <= 4), (din <= -1) & (din >= -4)


def step_z(frames, lin, inside, outside) -> float:
    """Largest |difference of the two sides' residuals| / its standard error over radiance bins."""
    worst = 0.0
    edges = np.quantile(lin[inside | outside], np.linspace(0, 1, 6))
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (lin >= lo) & (lin <= hi)
        si, so = inside & sel, outside & sel
        if si.sum() < 20 or so.sum() < 20:
            continue
        x = np.concatenate([lin[si], lin[so]])
        y = np.concatenate([frames[:, si].mean(axis=0), frames[:, so].mean(axis=0)])
        coef = np.polyfit(x, y, 1) if np.ptp(x) > 0 else np.array([0.0, y.mean()])
        r_in, r_out = frames[:, si] - np.polyval(coef, lin[si]), frames[:, so] - np.polyval(coef, lin[so])
        se = math.sqrt(r_in.var() / r_in.size + r_out.var() / r_out.size) + 1e-12
        worst = max(worst, abs(r_in.mean() - r_out.mean()) / se)
    return worst


def texture(lin, mask):
    """Mean |second difference| along rows, relative to the level: pixel-scale texture, blind to gradients."""
    d2 = np.abs(lin[:, 2:] - 2 * lin[:, 1:-1] + lin[:, :-2])
    m = mask[:, 2:] & mask[:, 1:-1] & mask[:, :-2]
    return float(d2[m].mean() / lin[:, 1:-1][m].mean())


def codes_new(sensor, lin, T, rng, windows):
    # As FrameRenderer.frame does: the same noise law everywhere, windows only for blooming.
    return process(sensor, raw_codes(sensor, lin, T, rng, None, bloom_regions=windows))[0].astype(float)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--json")
    ap.add_argument("--png", help="write crops of a window border (old | new) to this PNG")
    args = ap.parse_args()
    base = v.load_scene("paper_rig")
    base = base.replace(ambient=dataclasses.replace(base.ambient, radiance=0.02))
    pose = v.Pose.from_degrees(0.1, -0.05, 0.2, 30.0)
    ph = {1: 0.0, 2: 5e-5}
    modes = {"8bit": dict(adc_bits=8), "12bit": dict(adc_bits=12), "12bit_gamma": dict(adc_bits=12, gamma=2.2)}
    out = {}
    old = LegacyFrameRenderer(base)
    bo = old.bases(pose, 1, 0)
    lin_old = old.frame(bo, 1, 0, phases=ph)[1]
    new = v.FrameRenderer(base)
    bn = new.bases(pose, 1, 0)
    lin_new = new.linear_frame(bn, ph, base.camera.exposure_s)
    T = base.camera.exposure_s
    for mode, kw in modes.items():
        sensor = dataclasses.replace(base.sensor, **kw)
        res = {}
        for name, lin, windows in (("legacy", lin_old, bo.windows), ("new", lin_new, bn.windows)):
            if name == "legacy":
                frames = [legacy_sensor_apply(sensor, lin, T, frame_rng(1, i), exact_regions=windows).astype(float)
                          for i in range(args.frames)]
            else:
                frames = [codes_new(sensor, lin, T, frame_rng(1, i), windows) for i in range(args.frames)]
            frames = np.array(frames)
            tex, zs = [], []
            for w in windows:
                inside, outside = rings(lin.shape, w)
                if outside.sum() < 200:
                    continue
                tex.append((texture(lin, inside), texture(lin, outside)))
                zs.append(step_z(frames, lin, inside, outside))
            res[name] = {"texture_in_out": [[round(a, 4), round(b, 4)] for a, b in tex],
                         "step_z": [round(float(x), 1) for x in zs] if name == "new" else None}
        out[mode] = res
        print(mode)
        for name, r in res.items():
            print(f"  {name:7s} texture inside/outside {r['texture_in_out']}"
                  + (f"  step_z {r['step_z']}" if r["step_z"] else ""))
    if args.png:
        import cv2
        sensor = dataclasses.replace(base.sensor, adc_bits=12, gamma=2.2)
        a = legacy_sensor_apply(sensor, lin_old, T, frame_rng(1, 0), exact_regions=bo.windows).astype(float)
        b = codes_new(sensor, lin_new, T, frame_rng(1, 0), bn.windows)
        x0, y0, x1, y1 = bo.windows[0]
        crops = []
        for img in (a, b):
            c = img[max(y0 - 40, 0):y1 + 40, max(x0 - 40, 0):x1 + 40]
            lo, hi = np.percentile(c, 1), np.percentile(c, 60)
            crops.append(np.clip((c - lo) / max(hi - lo, 1) * 255, 0, 255).astype(np.uint8))
        h = min(c.shape[0] for c in crops)
        cv2.imwrite(args.png, cv2.resize(np.hstack([c[:h] for c in crops]), None, fx=2, fy=2,
                                         interpolation=cv2.INTER_NEAREST))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
