"""Dataset throughput: frames per second locally with 1 and 2 workers and on a Dask cluster.

    .venv/bin/python benchmarks/bench_scale.py [--config experiments/scale_dataset.toml] [--json results/scale/scale.json]

The Dask cluster is the one the tests use: `dask scheduler` and two `dask worker`
processes (one thread each) on loopback. All runs write the same dataset; the
benchmark checks that their files are byte-identical and prints the engine's
overhead as the ratio of frames per second.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vlp_sim.data.executor import loopback_cluster  # noqa: E402
from vlp_sim.data.export import generate_dataset  # noqa: E402


def files(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file() and p.name != "timing.json"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "experiments" / "scale_dataset.toml"))
    ap.add_argument("--json")
    args = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for w in (1, 2):
            t = time.perf_counter()
            card = generate_dataset(args.config, tmp / f"w{w}", workers=w)
            dt = time.perf_counter() - t
            res[f"local_{w}_worker"] = {"frames": card["counts"]["frames"], "wall_s": round(dt, 2),
                                        "frames_per_s": round(card["counts"]["frames"] / dt, 3)}
        with loopback_cluster(2) as addr:
            t = time.perf_counter()
            card = generate_dataset(args.config, tmp / "dask", scheduler=addr)
            dt = time.perf_counter() - t
            res["dask_2_workers"] = {"frames": card["counts"]["frames"], "wall_s": round(dt, 2),
                                     "frames_per_s": round(card["counts"]["frames"] / dt, 3)}
        ref = files(tmp / "w1")
        res["identical_files"] = all(files(tmp / k) == ref for k in ("w2", "dask"))
    base = res["local_1_worker"]["frames_per_s"]
    res["speed_vs_1_worker"] = {k: round(v["frames_per_s"] / base, 2) for k, v in res.items()
                                if isinstance(v, dict)}
    res["config"] = Path(args.config).name
    res["machine"] = "2 cores, shared; Mitsuba llvm_ad_mono"
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
