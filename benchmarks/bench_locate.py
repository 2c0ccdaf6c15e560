"""End-to-end positioning speed: `locate` (detect + classify + solve) on 2048 x 1536 frames.

    .venv/bin/python benchmarks/bench_locate.py [--frames 6] [--repeats 50] [--json results/bench_locate.json]

Runs on one core (OpenCV and BLAS limited to one thread) and prints the median
time per fix next to the paper's 56.28 ms (i7-7700HQ), and each stage's share.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import vlp_sim as v  # noqa: E402
from vlp_sim.vlp.locate import load_model, locate_detailed  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--json")
    args = ap.parse_args()
    scene = v.load_scene(ROOT / "scenes" / "paper_rig.toml")
    fr = v.FrameRenderer(scene)
    rng = np.random.default_rng(5)
    frames = []
    for i in range(args.frames):
        pose = v.Pose.from_degrees(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0, 0.3),
                                   rng.uniform(0, 360))
        frames.append(fr.frame(fr.bases(pose, seed=2, pose_index=i), seed=2, frame_index=i).codes)
    cv2.setNumThreads(1)
    model = load_model(None, scene)
    tot, det, cls, sol = [], [], [], []
    ok = 0
    for _ in range(args.repeats):
        for img in frames:
            r = locate_detailed(img, scene, model, method="exact")
            ok += r.fix.ok
            tot.append(r.t_total_s)
            det.append(r.t_detect_s)
            cls.append(r.t_classify_s)
            sol.append(r.t_solve_s)
    out = {
        "frames": args.frames, "calls": len(tot), "fixes_ok": ok,
        "locate_ms_median": round(1e3 * statistics.median(tot), 3),
        "locate_ms_p90": round(1e3 * float(np.percentile(tot, 90)), 3),
        "detect_ms_median": round(1e3 * statistics.median(det), 3),
        "classify_ms_median": round(1e3 * statistics.median(cls), 3),
        "solve_ms_median": round(1e3 * statistics.median(sol), 4),
        "paper_ms": 56.28, "speed_up_vs_paper": round(56.28 / (1e3 * statistics.median(tot)), 1),
        "target_ms": 5.0,
    }
    for k, val in out.items():
        print(f"{k:22s} {val}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
