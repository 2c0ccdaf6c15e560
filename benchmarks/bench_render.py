"""Renderer speed: seconds per new pose, per extra frame of the same pose, peak memory.

    .venv/bin/python benchmarks/bench_render.py [--poses 6] [--frames 20] [--json results/bench_render.json]

A "new pose" is a full 2048 x 1536 labelled frame from a pose not seen before
(Mitsuba renders the bases, then one frame is composited, noised and labelled);
an "extra frame" reuses the pose's bases with a new PWM phase and new noise. The
first pose also pays for Dr.Jit's kernel compilation and is reported apart.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import vlp_sim as v  # noqa: E402
from vlp_sim.io import png_bytes  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "paper_rig.toml"))
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args()

    scene = v.load_scene(args.scene)
    t = time.perf_counter()
    fr = v.FrameRenderer(scene)
    t_init = time.perf_counter() - t
    rng = np.random.default_rng(0)
    pose_s, frame_s, encode_s = [], [], []
    for i in range(args.poses + 1):
        pose = v.Pose.from_degrees(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0, 0.3),
                                   rng.uniform(0, 360))
        t = time.perf_counter()
        b = fr.bases(pose, seed=1, pose_index=i)
        fr.frame(b, seed=1, frame_index=0)
        pose_s.append(time.perf_counter() - t)
        for j in range(args.frames // max(args.poses, 1) + 1):
            t = time.perf_counter()
            f = fr.frame(b, seed=1, frame_index=j + 1)
            frame_s.append(time.perf_counter() - t)
            t = time.perf_counter()
            png_bytes(f.png)
            encode_s.append(time.perf_counter() - t)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out = {
        "machine_cores": __import__("os").cpu_count(),
        "variant": fr.renderer.variant,
        "resolution": [scene.camera.width, scene.camera.height],
        "renderer_init_s": round(t_init, 3),
        "first_pose_s_with_compile": round(pose_s[0], 3),
        "new_pose_s_median": round(statistics.median(pose_s[1:]), 3),
        "new_pose_s_max": round(max(pose_s[1:]), 3),
        "extra_frame_s_median": round(statistics.median(frame_s), 4),
        "extra_frame_s_max": round(max(frame_s), 4),
        "png_encode_s_median": round(statistics.median(encode_s), 4),
        "peak_rss_mib": round(peak_mib, 1),
        "poses": args.poses, "extra_frames": len(frame_s),
        "targets": {"new_pose_s": 3.0, "extra_frame_s": 0.1},
    }
    for k, val in out.items():
        print(f"{k:28s} {val}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
