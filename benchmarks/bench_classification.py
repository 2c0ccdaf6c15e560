#!/usr/bin/env python3
"""Time LED-ID classification: one feature vector, one detected LED, batches; model load.

    .venv/bin/python benchmarks/bench_classification.py [--model models/paper_rig.json]

Without ``--model`` it fits LDA and linear SVM on synthetic extended features of
the 12- and 32-ID codebooks (the detector's measured spreads) and times those;
with it, it also times the given model file. Target: <= 50 us per feature vector.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vlp_sim.vlp.classifier import LedIdClassifier
from vlp_sim.vlp.features import observation_features
from vlp_sim.vlp.detection import LedObservation


def synthetic(n_ids: int, n: int, rng):
    """Observations of a frequency x 4-duty grid (2-4.5 kHz), as in led_profiles/codebook_*.toml."""
    nf = n_ids // 4
    freqs = np.repeat(np.geomspace(2000.0, 4500.0, nf) if nf > 3 else [2000.0, 3000.0, 4000.0][:nf], 4)
    duties = np.tile([0.30, 0.45, 0.60, 0.75], nf)
    y = rng.integers(1, n_ids + 1, n)
    depth = rng.uniform(1.7, 2.2, n)
    obs = []
    for i, d in zip(y, depth):
        period = 1.0 / (freqs[i - 1] * 20e-6)
        r = 937.5 * 0.10 / (2 * d)
        obs.append(LedObservation((0.0, 0.0), (0, 0, 0, 0), float(np.pi * r * r), int(2 * r / period + rng.random()),
                                  float(duties[i - 1] + rng.normal(0, 0.003)),
                                  float(period * rng.normal(1, 0.0015)), 0.95, False, float(r)))
    return obs, y


def per_call(fn, reps: int) -> float:
    """Median over 5 rounds of the mean time of ``reps`` calls (s)."""
    out = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - t0) / reps)
    return float(np.median(out))


def bench(name: str, clf: LedIdClassifier, obs: list) -> None:
    X = observation_features(obs, clf.features)
    x = X[0]
    one = per_call(lambda: clf.predict_one(x), 20000)
    one_checked = per_call(lambda: clf.predict(x), 5000)
    one_obs = per_call(lambda: clf.predict_observations(obs[:1]), 5000)
    two_obs = per_call(lambda: clf.predict_observations(obs[:2], return_confidence=True), 5000)
    batch = per_call(lambda: clf.predict(X), 20) / len(X)
    with tempfile.TemporaryDirectory() as d:
        p = clf.save(Path(d) / "m.json")
        load = per_call(lambda: LedIdClassifier.load(p), 50)
    pipe = getattr(clf, "pipeline_", None)
    sk = per_call(lambda: pipe.predict(x[None, :]), 500) if pipe is not None else float("nan")
    print(f"{name:<24} {1e6 * one:8.2f} {1e6 * one_checked:9.2f} {1e6 * one_obs:9.2f} {1e6 * two_obs:10.2f} "
          f"{1e6 * batch:9.3f} {1e6 * sk:10.1f} {1e3 * load:8.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", action="append", default=[], help="also time this model file (repeatable)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print("times in microseconds per LED (batch: 1000 LEDs in one call), model load in ms")
    print(f"{'model':<24} {'vector':>8} {'predict':>9} {'1 obs':>9} {'2 obs+conf':>10} {'batch/LED':>9} "
          f"{'sklearn 1':>10} {'load ms':>8}")
    for n_ids in (12, 32):
        obs, y = synthetic(n_ids, 3000, rng)
        for feats in ("extended", "invariant"):
            for model in ("lda", "svm"):
                clf = LedIdClassifier(model=model, features=feats).fit(obs[:2000], y[:2000])
                bench(f"{n_ids} IDs {model} {feats}", clf, obs[2000:])
    for p in args.model:
        clf = LedIdClassifier.load(p)
        obs, _ = synthetic(12, 1000, rng)
        bench(Path(p).name, clf, obs)
    print("vector: predict_one (numpy dot product on the stored parameters); predict: the same with input "
          "checks; obs: predict_observations from LedObservation; sklearn 1: the fitted sklearn Pipeline on one row")
    return 0


if __name__ == "__main__":
    sys.exit(main())
