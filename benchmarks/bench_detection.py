"""LED detection speed on one core: detect_leds + features against one cv2.threshold pass.

    .venv/bin/python benchmarks/bench_detection.py [--repeats 300] [--json results/bench_detection.json]

The frame is the paper's rig (2048 x 1536, uint8) rendered from x, y, z = (0.1, -0.1,
0.3) m, yaw 30 degrees: two LEDs of ~55 and ~49 px diameter with 25- and 16.7-line
stripes, plus the walls they light. ``--synthetic`` uses a closed-form frame with
the same two LEDs instead (no Mitsuba needed). OpenCV is held to one thread
(``cv2.setNumThreads(1)``), and the two timings alternate inside one loop, so the
ratio compares like with like on a loaded machine.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

import vlp_sim as v  # noqa: E402
from vlp_sim.vlp.detection import detect_leds  # noqa: E402
from vlp_sim.sim.led import LedProfile  # noqa: E402


def rendered_frame(scene_path: str):
    scene = v.load_scene(scene_path)
    fr = v.FrameRenderer(scene)
    pose = v.Pose.from_degrees(0.1, -0.1, 0.3, 30.0)
    frame = fr.frame(fr.bases(pose, seed=1), seed=1, frame_index=0)
    truth = [(led["pixel"], led["stripe_period_rows"]) for led in frame.labels["leds"] if led["visible"]]
    return frame.codes, truth


def synthetic_frame():
    """Two sharp discs with closed-form PWM row weights, Poisson + read noise (8 bit)."""
    H, W, t_row = 1536, 2048, 2e-5
    img = np.full((H, W), 1.0)
    rows = np.arange(H) * t_row
    truth = []
    for (u, v_, r, f, d, ph) in [(850.3, 700.6, 27.6, 2000.0, 0.5, 1e-4), (1200.7, 420.2, 24.6, 3000.0, 0.3, 2e-4)]:
        w = LedProfile(0, f, d).row_weights(rows, 5e-5, ph)
        yy, xx = np.mgrid[0:H, 0:W]
        ss = np.zeros((H, W))
        for dy in (-0.375, -0.125, 0.125, 0.375):
            for dx in (-0.375, -0.125, 0.125, 0.375):
                ss += ((xx + dx - u) ** 2 + (yy + dy - v_) ** 2 <= r * r) / 16.0
        img += 204.0 * w[:, None] * ss
        truth.append(([u, v_], 1.0 / (f * t_row)))
    rng = np.random.default_rng(0)
    img = rng.poisson(img * 39.0) / 39.0 + rng.normal(0, 3.0 / 39.0, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "paper_rig.toml"))
    ap.add_argument("--synthetic", action="store_true", help="closed-form frame instead of a Mitsuba render")
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args()

    img, truth = synthetic_frame() if args.synthetic else rendered_frame(args.scene)
    cv2.setNumThreads(1)
    obs = detect_leds(img)
    thr = 0.5 * float(img.max())
    for _ in range(20):  # warm caches and lazy imports
        [o.features("extended") for o in detect_leds(img)]
        cv2.threshold(img, thr, 255, cv2.THRESH_BINARY)
    t_det, t_thr = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        feats = [o.features("extended") for o in detect_leds(img)]
        t1 = time.perf_counter()
        cv2.threshold(img, thr, 255, cv2.THRESH_BINARY)
        t2 = time.perf_counter()
        t_det.append(t1 - t0)
        t_thr.append(t2 - t1)
    det_ms, thr_ms = 1e3 * statistics.median(t_det), 1e3 * statistics.median(t_thr)
    centre_err, period_err = [], []
    for (uv, period) in truth:
        d = [np.hypot(o.center_px[0] - uv[0], o.center_px[1] - uv[1]) for o in obs]
        k = int(np.argmin(d))
        centre_err.append(d[k])
        period_err.append(abs(obs[k].stripe_period_rows / period - 1.0))
    out = {
        "frame": "synthetic" if args.synthetic else "rendered paper_rig",
        "shape": list(img.shape), "dtype": str(img.dtype), "leds_found": len(obs), "features": len(feats),
        "detect_plus_features_median_ms": round(det_ms, 4), "threshold_median_ms": round(thr_ms, 4),
        "ratio": round(det_ms / thr_ms, 2), "repeats": args.repeats, "opencv_threads": cv2.getNumThreads(),
        "centre_error_px": [round(e, 4) for e in centre_err],
        "period_error_rel": [round(e, 6) for e in period_err],
    }
    print(f"frame: {out['frame']} {img.shape[1]}x{img.shape[0]} {img.dtype}, LEDs found: {len(obs)}")
    print(f"detect_leds + features: median {det_ms:.3f} ms (target <= 3 ms, one core)")
    print(f"cv2.threshold:          median {thr_ms:.3f} ms")
    print(f"ratio:                  {det_ms / thr_ms:.2f} (target <= 8)")
    print(f"centre error (px):      {', '.join(f'{e:.3f}' for e in centre_err)}")
    print(f"period error (rel):     {', '.join(f'{e:.2e}' for e in period_err)}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
