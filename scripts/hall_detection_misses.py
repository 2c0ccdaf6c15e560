"""Where the hall's undetected luminaires go: each visible label of some hall-experiment frames
against the detections, by cause.

    .venv/bin/python scripts/hall_detection_misses.py [--shards 3 17]

Renders the frames of the given shards of ``experiments/hall_positioning.toml`` (25 frames
each, seed 12), runs :func:`vlp_sim.detect_leds` on each and counts, per visible labelled
luminaire, whether a detection lies within 5 px of its labelled centre; the misses are split
into cut by the frame's border (``fully_visible`` false; centre inside or outside the frame),
whole luminaires in frames where the work cap stopped the analysis (``stats["capped"]``), and
the rest. Prints the counts (results/hall_positioning/README.md quotes them).
"""
from __future__ import annotations

import argparse
import collections
import math
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vlp_sim.data.plan import render_shard_frames  # noqa: E402
from vlp_sim.study.experiment import load_experiment  # noqa: E402
from vlp_sim.vlp.detection import DetectionCapWarning, detect_leds  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shards", type=int, nargs="+", default=[3, 17])
    args = ap.parse_args()
    exp = load_experiment(ROOT / "experiments" / "hall_positioning.toml")
    ds = exp.scenarios[0].dataset
    scene, cam = ds.scene, ds.scene.camera
    counts = collections.Counter()
    for shard in args.shards:
        for _, frame in render_shard_frames(ds, shard):
            stats = {}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DetectionCapWarning)
                obs = detect_leds(frame.codes, stats=stats)
            counts["frames"] += 1
            counts["frames capped"] += bool(stats["capped"])
            for lab in frame.labels["leds"]:
                if not lab["visible"] or lab["pixel"] is None:
                    continue
                counts["visible"] += 1
                u, v = lab["pixel"]
                if any(math.hypot(o.center_px[0] - u, o.center_px[1] - v) < 5.0 for o in obs):
                    counts["found"] += 1
                    continue
                shape = scene.leds[lab["slot"]].luminaire.shape
                if not lab.get("fully_visible"):
                    inside = 0 <= u < cam.width and 0 <= v < cam.height
                    counts[f"missed: cut by the border, centre {'inside' if inside else 'outside'} ({shape})"] += 1
                elif stats["capped"]:
                    counts[f"missed: whole, frame capped ({shape})"] += 1
                else:
                    counts[f"missed: whole, frame not capped ({shape})"] += 1
    for k in ("frames", "frames capped", "visible", "found"):
        print(f"{k:58s} {counts.pop(k, 0)}")
    for k, n in sorted(counts.items()):
        print(f"{k:58s} {n}")


if __name__ == "__main__":
    main()
