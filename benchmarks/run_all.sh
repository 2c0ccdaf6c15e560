#!/usr/bin/env bash
# Run every benchmark and keep what it printed under results/benchmarks/ (the README quotes these).
#   bash benchmarks/run_all.sh            # after `bash bootstrap.sh test` (or main) has set up .venv
# Figures are timings on this machine: run it on an otherwise idle machine.
set -euo pipefail
cd "$(dirname "$0")/.."
out=results/benchmarks
mkdir -p "$out"
py=.venv/bin/python
run() { name=$1; shift; echo "== $name: $*"; "$py" "$@" | tee "$out/$name.txt"; }
run render         benchmarks/bench_render.py --json "$out/render.json"
run detection      benchmarks/bench_detection.py --repeats 400 --photos --hostile --json "$out/detection.json"
run solver         benchmarks/bench_solver.py
run classification benchmarks/bench_classification.py --model models/paper_rig.json
run locate         benchmarks/bench_locate.py --json "$out/locate.json"
run scale          benchmarks/bench_scale.py --json results/scale/scale.json
# 2000 full-size hall frames through a loopback Dask cluster and one local worker (~8 min on 2 cores).
echo "== cluster"; "$py" benchmarks/bench_cluster.py --json results/scale/cluster.json --txt results/scale/cluster.txt
run halls          benchmarks/bench_halls.py --json "$out/halls.json"
run seams          benchmarks/seam_check.py --json "$out/seams.json"
