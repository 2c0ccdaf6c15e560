"""Time per fix of the pose solvers (vlp_sim.solver), one at a time and batched.

Run from the repository root::

    .venv/bin/python benchmarks/bench_solver.py [--calls N] [--poses P] [--batch B]

Each method is timed on P random poses over the paper's rig (heights 0-1.2 m,
any yaw), each solved N // P times; the figure is the median wall time of one
``solve_pose`` call (us), input parsing, undistortion and the residual
included. ``paper`` and ``exact`` use the rig's two LEDs; ``pnp`` needs three
or more and uses a four-LED map at 2.0-2.3 m (and a three-LED subset), tilts up
to 5 deg; ``exact`` on the four-LED map uses level poses. The paper reports 56.28 ms per fix on an i7-7700HQ for its whole
pipeline, image processing included; these numbers cover the solver only.

Batch: ``solve_exact_batch`` (vlp_sim.vlp.solver_batch) on B rows of the rig's
two LEDs (noisy centres, 0.3 px), best of 5 runs, against the median
one-at-a-time ``solve_pose(..., method="exact")`` call of the same run; the
ratio is the throughput gain (target >= 100x). The batch's fixes are checked
against the scalar ones on 2000 of the rows (largest deviation printed).
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from vlp_sim import load_scene
from vlp_sim.sim.camera import Pose
from vlp_sim.vlp.solver import solve_pose

ROOT = Path(__file__).resolve().parents[1]
MAP4 = {1: np.array([-0.40, -0.30, 2.00]), 2: np.array([0.35, -0.25, 2.20]),
        3: np.array([0.30, 0.40, 2.10]), 4: np.array([-0.30, 0.35, 2.30])}
TARGET_EXACT_US = 50.0
TARGET_BATCH_RATIO = 100.0


def make_inputs(camera, led_map, ids, n, tilt_deg, rng):
    out = []
    for _ in range(n):
        x, y = rng.uniform(-0.35, 0.35, 2)
        r, p = rng.uniform(-tilt_deg, tilt_deg, 2) if tilt_deg else (0.0, 0.0)
        pose = Pose.from_degrees(x, y, rng.uniform(0.0, 1.2), rng.uniform(0.0, 360.0), r, p)
        uv = camera.project(np.array([led_map[i] for i in ids]), pose)
        out.append([(i, (float(u), float(v))) for i, (u, v) in zip(ids, uv)])
    return out


def time_method(inputs, led_map, camera, method, calls):
    per_pose = max(1, calls // len(inputs))
    for obs in inputs[:20]:                         # warm caches and imports
        solve_pose(obs, led_map, camera, method=method)
    times = []
    fails = 0
    clock = time.perf_counter_ns
    for obs in inputs:
        for _ in range(per_pose):
            t0 = clock()
            fix = solve_pose(obs, led_map, camera, method=method)
            times.append(clock() - t0)
        fails += not fix.ok
    t = np.asarray(times) / 1e3
    return np.median(t), np.percentile(t, 90), len(t), fails


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000, help="calls per method (default 20000)")
    ap.add_argument("--poses", type=int, default=200, help="random poses per method (default 200)")
    ap.add_argument("--batch", type=int, default=100000, help="rows of the batch solve (default 100000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    scene = load_scene(ROOT / "scenes" / "paper_rig.toml")
    camera, rig = scene.camera, scene.led_map()
    rng = np.random.default_rng(args.seed)
    two = make_inputs(camera, rig, [1, 2], args.poses, 0.0, rng)
    four_level = make_inputs(camera, MAP4, [1, 2, 3, 4], args.poses, 0.0, rng)
    four = make_inputs(camera, MAP4, [1, 2, 3, 4], args.poses, 5.0, rng)
    three = make_inputs(camera, MAP4, [1, 2, 3], args.poses, 5.0, rng)
    cases = [
        ("paper", "paper", two, rig, args.calls),
        ("exact", "exact", two, rig, args.calls),
        ("exact (4 LEDs, Gauss-Newton)", "exact", four_level, MAP4, args.calls // 4),
        ("pnp (3 LEDs, P3P)", "pnp", three, MAP4, args.calls // 4),
        ("pnp (4 LEDs, SQPnP + LM)", "pnp", four, MAP4, args.calls // 10),
    ]
    print(f"vlp_sim solver benchmark  ({platform.python_implementation()} "
          f"{platform.python_version()}, {platform.processor() or platform.machine()})")
    print(f"{'method':32s} {'median us':>10s} {'p90 us':>9s} {'calls':>7s} {'failed':>7s}")
    results = {}
    for label, method, inputs, led_map, calls in cases:
        med, p90, n, fails = time_method(inputs, led_map, camera, method, calls)
        results[label] = med
        print(f"{label:32s} {med:10.1f} {p90:9.1f} {n:7d} {fails:7d}")
    verdict = "meets" if results["exact"] <= TARGET_EXACT_US else "MISSES"
    print(f"exact (2 LEDs): {results['exact']:.1f} us per fix, {verdict} the "
          f"{TARGET_EXACT_US:g} us target")
    batch(camera, rig, args.batch, rng, results["exact"])


def batch(camera, rig, n, rng, scalar_us):
    from vlp_sim.vlp.solver_batch import solve_exact_batch

    P = np.array([rig[1], rig[2]])
    px = np.empty((n, 2, 2))
    for k in range(n):
        x, y = rng.uniform(-0.35, 0.35, 2)
        pose = Pose.from_degrees(x, y, rng.uniform(0.0, 1.2), rng.uniform(0.0, 360.0))
        px[k] = camera.project(P, pose)
    px += rng.normal(0.0, 0.3, px.shape)
    ids = np.tile(np.array([1, 2]), (n, 1))
    solve_exact_batch(ids[:100], px[:100], rig, camera)          # warm up
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        out = solve_exact_batch(ids, px, rig, camera)
        runs.append(time.perf_counter() - t0)
    per = min(runs) / n * 1e6
    m = min(n, 2000)
    ref = [solve_pose([(1, tuple(px[k, 0])), (2, tuple(px[k, 1]))], rig, camera, method="exact") for k in range(m)]
    same_ok = all(f.ok == bool(out.ok[k]) for k, f in enumerate(ref))
    dp = max((float(np.abs(f.position_m - out.position_m[k]).max()) for k, f in enumerate(ref) if f.ok), default=0.0)
    dy = max((abs((f.yaw_deg - out.yaw_deg[k] + 180.0) % 360.0 - 180.0) for k, f in enumerate(ref) if f.ok),
             default=0.0)
    ratio = scalar_us / per
    print(f"exact batch ({n} rows): {per:.3f} us per fix (best of 5), {int(out.ok.sum())} ok; "
          f"one-at-a-time {scalar_us:.1f} us: throughput x{ratio:.0f}, "
          f"{'meets' if ratio >= TARGET_BATCH_RATIO else 'MISSES'} the x{TARGET_BATCH_RATIO:g} target")
    print(f"  batch vs one-at-a-time on {m} rows: same status {same_ok}, largest difference "
          f"{dp:.2e} m in position, {dy:.2e} deg in yaw")


if __name__ == "__main__":
    main()
