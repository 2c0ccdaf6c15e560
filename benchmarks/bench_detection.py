"""LED detection speed on one core: detect_leds against cv2.threshold passes over the same frame.

    .venv/bin/python benchmarks/bench_detection.py [--repeats 300] [--photos [JPG ...]] [--hostile] [--json results/benchmarks/detection.json]

Two measurements, each as a ratio of medians within one loop that alternates the
timings (``cv2.setNumThreads(1)``), so that a loaded machine slows both alike:

1. **Render** (target <= 4 passes): the paper's rig (2048 x 1536, uint8) rendered
   from x, y, z = (0.1, -0.1, 0.3) m, yaw 30 degrees: two LEDs of ~55 and ~49 px
   diameter with 25- and 16.7-line stripes, plus the walls they light;
   ``detect_leds`` + ``features("extended")`` against one ``cv2.threshold`` of the
   frame. ``--synthetic`` uses a closed-form frame with the same two LEDs instead (no
   Mitsuba needed).
3. **Hostile frames** (``--hostile``; the bound of docs/design.md section 15): dots,
   striped dots and random blobs at 512 x 384 and 2048 x 1536, each ``detect_leds``
   (best of 3) over a clean frame of the same size (one striped LED, best of 5), with
   the work units spent and whether the cap skipped anything.
2. **Photos** (target <= 10 passes of the BGR threshold): each 33.6 MP development
   photo as ``cv2.imread`` decodes it (7712 x 4352 x 3 uint8), ``detect_leds`` against
   ``cv2.threshold`` of that BGR array (the target's unit) and, printed too, against
   ``cv2.threshold`` of its grey version (one third of the bytes). ``--photos`` with no
   paths takes the development photos (``../shared/realdata/luxapose`` or
   ``$VLP_SIM_REALDATA/luxapose``); decoding is not timed.
"""
from __future__ import annotations

import argparse
import json
import os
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


#: The stated bound of docs/design.md section 15: no frame costs more than this many
#: clean frames of its size.
HOSTILE_BOUND = 100.0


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


def _photo_paths(arg):
    if arg is None:
        return []
    if arg:
        return [Path(p) for p in arg]
    env = os.environ.get("VLP_SIM_REALDATA")
    roots = [Path(env)] if env else [p / "shared" / "realdata" for p in ROOT.parents]
    for root in roots:
        if (root / "luxapose").is_dir():
            return sorted((root / "luxapose").glob("*.jpg"))
    return []


def bench_photos(paths, repeats):
    """Per photo: median ms of detect_leds, BGR threshold and grey threshold, alternated."""
    rows = []
    for path in paths:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            print(f"{path}: not readable, skipped")
            continue
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        obs = detect_leds(img)
        t_det, t_bgr, t_grey = [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            detect_leds(img)
            t1 = time.perf_counter()
            cv2.threshold(img, 128, 255, cv2.THRESH_BINARY)
            t2 = time.perf_counter()
            cv2.threshold(grey, 128, 255, cv2.THRESH_BINARY)
            t3 = time.perf_counter()
            t_det.append(t1 - t0)
            t_bgr.append(t2 - t1)
            t_grey.append(t3 - t2)
        det, bgr, gry = (1e3 * statistics.median(t) for t in (t_det, t_bgr, t_grey))
        rows.append({"photo": path.name, "shape": list(img.shape), "detections": len(obs),
                     "beacons": sum(o.is_beacon for o in obs), "detect_median_ms": round(det, 2),
                     "threshold_bgr_median_ms": round(bgr, 3), "threshold_grey_median_ms": round(gry, 3),
                     "ratio_vs_bgr_threshold": round(det / bgr, 2), "ratio_vs_grey_threshold": round(det / gry, 2),
                     "repeats": repeats})
        print(f"{path.name:42s} {img.shape[1]}x{img.shape[0]}x3: detect {det:7.1f} ms | "
              f"BGR threshold {bgr:5.1f} ms -> {det / bgr:5.2f} passes (target <= 10) | "
              f"grey threshold {gry:5.1f} ms -> {det / gry:5.1f} passes | beacons {rows[-1]['beacons']}")
    return rows


def hostile_frames(h: int, w: int) -> dict:
    """The hostile set: regular dots, striped dots and random blobs (uint8, h x w)."""
    import cv2 as _cv2

    def dots(pitch, d, period=0):
        img = np.zeros((h, w), np.uint8)
        for cy in range(pitch // 2, h, pitch):
            for cx in range(pitch // 2, w, pitch):
                _cv2.circle(img, (cx, cy), d // 2, 255, -1)
        if period:
            img[(np.arange(h) // (period // 2)) % 2 == 1] = 0
        return img

    def blobs(seed, striped):
        rng = np.random.default_rng(seed)
        img = np.zeros((h, w), np.uint8)
        for _ in range(int(2000 * h * w / (384 * 512))):
            _cv2.circle(img, (int(rng.uniform(0, w)), int(rng.uniform(0, h))), int(rng.uniform(5, 30)),
                        int(rng.uniform(80, 255)), -1)
        if striped:
            img[((np.arange(h) / 11.3) % 1.0) > 0.5] //= 8
        return img

    return {"dots 16/8": dots(16, 8), "dots 24/10": dots(24, 10), "dots 40/16": dots(40, 16), "dots 64/30": dots(64, 30),
            "striped dots 16/8": dots(16, 8, 4), "striped dots 40/24": dots(40, 24, 6),
            "striped dots 80/60": dots(80, 60, 10), "random blobs": blobs(1, False),
            "random striped blobs": blobs(0, True)}


def bench_hostile(sizes=((384, 512), (1536, 2048))):
    """Per size: cost of each hostile frame over a clean frame (one striped LED) of that size."""
    import warnings

    from vlp_sim.vlp.detection import DetectionCapWarning

    def best(img, n):
        t = []
        for _ in range(n):
            t0 = time.perf_counter()
            detect_leds(img)
            t.append(time.perf_counter() - t0)
        return min(t)

    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionCapWarning)
        for h, w in sizes:
            yy, xx = np.mgrid[0:h, 0:w]
            clean = np.zeros((h, w), np.uint8)
            clean[((yy - h / 2) ** 2 + (xx - w / 2) ** 2 < 40 ** 2) & ((yy // 4) % 2 == 0)] = 220
            # Minimum of many runs: on a shared host the clean frame (1-3 ms) swings by 2x
            # between runs, and it is the ratio's denominator.
            t_clean = best(clean, 25)
            for name, img in hostile_frames(h, w).items():
                stats = {}
                detect_leds(img, stats=stats)
                t = best(img, 5)
                rows.append({"size": [w, h], "frame": name, "ms": round(1e3 * t, 2), "clean_ms": round(1e3 * t_clean, 3),
                             "ratio": round(t / t_clean, 1), "work_used": stats["work_used"],
                             "work_limit": round(stats["work_limit"], 1), "capped": stats["capped"]})
                print(f"{w}x{h} {name:22s} {1e3 * t:8.2f} ms = {t / t_clean:6.1f} clean frames ({1e3 * t_clean:.2f} ms) | "
                      f"work {stats['work_used']:6.1f} of {stats['work_limit']:.0f} units{' (capped)' if stats['capped'] else ''}")
    worst = {f"{w}x{h}": max(r["ratio"] for r in rows if r["size"] == [w, h]) for h, w in sizes}
    print("worst ratio per size:", worst, "(stated bound: 100 clean frames,",
          "met)" if max(worst.values()) <= HOSTILE_BOUND else "NOT met)")
    return {"frames": rows, "worst_ratio": worst}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "paper_rig.toml"))
    ap.add_argument("--synthetic", action="store_true", help="closed-form frame instead of a Mitsuba render")
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--photos", nargs="*", help="33.6 MP photos to time (no paths: the development photos)")
    ap.add_argument("--photo-repeats", type=int, default=7)
    ap.add_argument("--hostile", action="store_true", help="also time the hostile frames of the work cap")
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
    print(f"detect_leds + features: median {det_ms:.3f} ms (one core)")
    print(f"cv2.threshold:          median {thr_ms:.3f} ms")
    print(f"ratio:                  {det_ms / thr_ms:.2f} threshold passes (target <= 4)")
    print(f"centre error (px):      {', '.join(f'{e:.3f}' for e in centre_err)}")
    print(f"period error (rel):     {', '.join(f'{e:.2e}' for e in period_err)}")
    photos = _photo_paths(args.photos)
    if args.photos is not None:
        if photos:
            print("33.6 MP photos (ratios: detect_leds over one cv2.threshold of the BGR array, and of its grey version):")
        else:
            print("no photos found (give paths, or set VLP_SIM_REALDATA)")
        out["photos"] = bench_photos(photos, args.photo_repeats)
    if args.hostile:
        print("hostile frames (detect_leds over a clean frame of the same size, one core):")
        out["hostile"] = bench_hostile()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
