"""Cost grows with what is in view: the same 3 x 3 luminaires in view, in halls of 9, 100 and 400 luminaires.

    .venv/bin/python benchmarks/bench_halls.py [--poses 4] [--json results/benchmarks/halls.json]

The halls are ``scenes/hall_20x20.toml`` (400 luminaires on a 1 m grid) and its
10 x 10 and 3 x 3 blocks around the camera, in the same room. The camera sits
1.5 m up under a luminaire and sees the 3 x 3 block; it yaws by up to 2 degrees
between poses, which keeps the same nine in view. The three scenes take turns on
each pose, so the machine's load falls on all alike; the first pose (kernel
compilation) is left out. Issue 12 item 2 asks for new-pose time(400) /
time(9) <= 1.3.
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

import vlp_sim as v  # noqa: E402


def subset(scene: v.Scene, centre_xy, n: int) -> v.Scene:
    """The ``n`` luminaires nearest ``centre_xy`` (by the larger of |dx|, |dy|: square blocks)."""
    d = np.max(np.abs(np.array([led.position_m[:2] for led in scene.leds]) - np.asarray(centre_xy)), axis=1)
    keep = sorted(np.argsort(d, kind="stable")[:n])
    return scene.replace(leds=tuple(scene.leds[i] for i in keep), name=f"{scene.name}_{n}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=4)
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args()

    hall = v.load_scene("hall_20x20")
    c = hall.default_pose.position_m
    scenes = {n: subset(hall, c[:2], n) for n in (9, 100, 400)}
    renderers = {n: v.FrameRenderer(s) for n, s in scenes.items()}
    rng = np.random.default_rng(0)
    times = {n: [] for n in scenes}
    in_view = {n: set() for n in scenes}
    for i in range(args.poses + 1):
        pose = v.Pose.from_degrees(c[0] + rng.uniform(-0.05, 0.05), c[1] + rng.uniform(-0.05, 0.05), c[2],
                                   rng.uniform(-2, 2))
        for n, fr in renderers.items():
            t = time.perf_counter()
            b = fr.bases(pose, seed=1, pose_index=i, scene_check=False)
            fr.frame(b, seed=1, frame_index=0)
            times[n].append(time.perf_counter() - t)
            in_view[n].add(len(b.slot_bases))
    med = {n: statistics.median(x[1:]) for n, x in times.items()}
    out = {
        "machine_cores": os.cpu_count(),
        "luminaires_in_view": {n: sorted(x) for n, x in in_view.items()},
        "new_pose_s_median": {n: round(x, 3) for n, x in med.items()},
        "ratio_new_pose_100_vs_9": round(med[100] / med[9], 3),
        "ratio_new_pose_400_vs_9": round(med[400] / med[9], 3),
        "target_ratio_400_vs_9": 1.3,
        "poses": args.poses,
    }
    for k, val in out.items():
        print(f"{k:26s} {val}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
