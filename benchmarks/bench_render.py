"""Renderer speed against today's code, in one run: new pose, extra frame, with default and with every effect.

    .venv/bin/python benchmarks/bench_render.py [--poses 6] [--frames 24] [--json results/benchmarks/render.json]

A "new pose" is a full 2048 x 1536 labelled frame from a pose not seen before
(bases, then one frame composited, noised and labelled); an "extra frame"
reuses the pose's bases with a new PWM phase and new noise (and, with JPEG
output, its encoding and decoding, which stand in for the PNG encoding that is
timed apart). Three renderers take turns on the same poses, so that the
machine's load (shared cores) falls on all three alike:

- ``legacy``: the renderer before issue 9 (``benchmarks/legacy_render.py``, a
  frozen copy: windowed Mitsuba bases, compositing and sensor of commit 2125acb);
- ``default``: today's renderer on the scene as shipped;
- ``all_effects``: every effect on (peaked coloured bulbs with rise and fall
  times, mains flicker, PSF, defocus, bloom, glare, vignetting, distortion,
  camera motion, Bayer CFA, demosaicing, white balance, sRGB, black level,
  PRNU, DSNU, row noise, blooming, JPEG, auto exposure).

The ratios against ``legacy`` are the figures of issue 9 item 10 (all effects
<= 1.3) and issue 12 item 6 (default new pose <= 0.6 / 0.86 = 0.70, default
extra frame <= 0.03 / 0.059 = 0.51). The first pose of each renderer also pays
for kernel compilation and is reported apart.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import vlp_sim as v  # noqa: E402
from vlp_sim.io import png_bytes  # noqa: E402
from vlp_sim.sim.led import Flicker  # noqa: E402
from vlp_sim.sim.luminaire import Luminaire  # noqa: E402
from vlp_sim.sim.led import DriveResponse  # noqa: E402
from vlp_sim.sim.motion import Motion  # noqa: E402
from vlp_sim.sim.optics import Optics  # noqa: E402

from legacy_render import LegacyFrameRenderer  # noqa: E402


def all_effects(scene: v.Scene) -> v.Scene:
    """The scene with every realism effect switched on (values like the Luxapose photos' where they apply)."""
    cam = scene.camera.replace(
        dist=np.array([-0.08, 0.01, 0.0005, -0.0005, 0.0]),
        optics=Optics(psf_sigma_px=1.2, aperture_diameter_m=scene.camera.focal_length_m / 2.0, focus_distance_m=1.5,
                      bloom_fraction=0.04, bloom_sigma_px=6.0, glare_fraction=0.01, glare_sigma_px=80.0,
                      vignetting_cos_power=4.0),
        motion=Motion(velocity_m_s=(0.3, -0.1, 0.05), angular_velocity_rad_s=(0.2, -0.3, 0.5)))
    lum = Luminaire(profile="peaked", peak_sigma=0.3, peak_exponent=1.0, color_rgb=(0.7, 1.0, 1.0),
                    response=DriveResponse(3e-6, 8e-6))
    leds = tuple(dataclasses.replace(led, luminaire=lum, radiance=4.0) for led in scene.leds)
    sensor = dataclasses.replace(scene.sensor, cfa="RGGB", output="rgb", demosaic="bilinear", tone_curve="srgb",
                                 white_balance_rgb=(1.3, 1.0, 1.1), black_level=16.0, prnu=0.01, dsnu_e=2.0,
                                 row_noise_e=1.5, blooming=0.3, jpeg_quality=90, auto_exposure=True,
                                 auto_exposure_target=0.9, auto_exposure_percentile=99.9,
                                 auto_exposure_range_s=(2e-5, 1e-4))
    ambient = dataclasses.replace(scene.ambient, flicker=Flicker(100.0, 0.2))
    return scene.replace(camera=cam, leds=leds, sensor=sensor, ambient=ambient)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "paper_rig.toml"))
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--frames", type=int, default=24, help="extra frames in all, spread over the poses")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args()

    scene = v.load_scene(args.scene)
    renderers = {}
    init = {}
    for name, make in (("legacy", lambda: LegacyFrameRenderer(scene)), ("default", lambda: v.FrameRenderer(scene)),
                       ("all_effects", lambda: v.FrameRenderer(all_effects(scene)))):
        t = time.perf_counter()
        renderers[name] = make()
        init[name] = time.perf_counter() - t
    rng = np.random.default_rng(0)
    pose_s = {k: [] for k in renderers}
    frame_s = {k: [] for k in renderers}
    encode_s = []
    per_pose = max(1, math.ceil(args.frames / max(args.poses, 1)))
    for i in range(args.poses + 1):
        pose = v.Pose.from_degrees(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0, 0.3),
                                   rng.uniform(0, 360))
        bases = {}
        for name, fr in renderers.items():
            t = time.perf_counter()
            b = fr.bases(pose, seed=1, pose_index=i)
            f = fr.frame(b, seed=1, frame_index=0)
            pose_s[name].append(time.perf_counter() - t)
            bases[name] = b
        for j in range(per_pose):
            for name, fr in renderers.items():
                t = time.perf_counter()
                f = fr.frame(bases[name], seed=1, frame_index=j + 1)
                frame_s[name].append(time.perf_counter() - t)
                if name == "default":
                    t = time.perf_counter()
                    png_bytes(f.png)
                    encode_s.append(time.perf_counter() - t)
    med = {k: statistics.median(v_[1:]) for k, v_ in pose_s.items()}
    fmed = {k: statistics.median(v_) for k, v_ in frame_s.items()}
    out = {
        "machine_cores": os.cpu_count(),
        "variant": renderers["default"].renderer.variant,
        "resolution": [scene.camera.width, scene.camera.height],
        "renderer_init_s": {k: round(x, 3) for k, x in init.items()},
        "first_pose_s_with_compile": {k: round(x[0], 3) for k, x in pose_s.items()},
        "new_pose_s_median": {k: round(x, 3) for k, x in med.items()},
        "extra_frame_s_median": {k: round(x, 4) for k, x in fmed.items()},
        "png_encode_s_median": round(statistics.median(encode_s), 4),
        "ratio_new_pose_vs_legacy": {k: round(med[k] / med["legacy"], 3) for k in ("default", "all_effects")},
        "ratio_extra_frame_vs_legacy": {k: round(fmed[k] / fmed["legacy"], 3) for k in ("default", "all_effects")},
        "targets": {"default_new_pose_ratio": round(0.6 / 0.86, 3), "default_extra_frame_ratio": round(0.03 / 0.059, 3),
                    "all_effects_ratio": 1.3},
        "poses": args.poses, "extra_frames_per_renderer": len(frame_s["default"]),
    }
    for k, val in out.items():
        print(f"{k:30s} {val}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
