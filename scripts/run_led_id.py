#!/usr/bin/env python3
"""Regenerate results/led_id/, models/paper_rig.json and models/codebook_12.json end to end.

    .venv/bin/python scripts/run_led_id.py [--data DIR] [--workers 2] [--stage all|datasets|train|report]

1. Renders the datasets of ``experiments/led_id_*.toml`` and
   ``experiments/train_paper_rig.toml`` into ``--data`` (default ``tmp/led_id_data``,
   git-ignored; about 20 min on 2 cores, resumable: rerun the same command).
2. For the 12-, 32- and 64-ID codebooks trains LDA and linear SVM on the paper's, the
   extended and the distance-invariant features (``vlp-sim train``) on heights 0-0.3 m, and evaluates each
   (``vlp-sim evaluate-id``) on other poses at 0-0.3 m (in range) and at 0.3-1.2 m
   (out of range): 36 runs in ``results/led_id/runs/``, plus an ablation of LDA's
   covariance shrinkage.
3. Trains the shipped model ``models/paper_rig.json`` (best settings) on
   ``train_paper_rig`` and evaluates it on ``led_id_paper_rig_test``.
4. Writes ``results/led_id/summary.json``, ``accuracy.md`` and the figures
   ``accuracy_summary.png`` and ``features_vs_distance.png``.

Every step is a ``vlp-sim`` command (printed before it runs), so each result can be
remade by hand.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "led_id"
VLP = [str(Path(sys.executable).with_name("vlp-sim"))]
if not Path(VLP[0]).exists():
    VLP = [sys.executable, "-m", "vlp_sim.cli"]

CODEBOOKS = ("12", "32", "64")
FEATURES = ("paper", "extended", "invariant")
MODELS = ("lda", "svm")
# The shipped model's settings. Extended and invariant features both reach 100 % on every
# test; the invariant ones (duty and stripe period only) cannot be led astray by the LED's
# image size, whatever the height, LED diameter or lens (see README.md).
BEST = {"features": "invariant", "model": "lda"}


def run(cmd: list, log: list) -> None:
    text = " ".join(shlex.quote(str(c)) for c in cmd)
    shown = text.replace(str(ROOT) + "/", "")
    print(f"$ {shown}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    subprocess.run([str(c) for c in cmd], check=True, cwd=ROOT)
    log.append({"command": shown.replace(VLP[0].replace(str(ROOT) + "/", ""), "vlp-sim"),
                "wall_s": round(time.perf_counter() - t0, 1)})


def datasets(data: Path, workers: int, log: list) -> None:
    names = [f"led_id_{cb}_{part}" for cb in CODEBOOKS for part in ("train", "test_in", "test_out")]
    names += ["train_paper_rig", "led_id_paper_rig_test"]
    for n in names:
        run([*VLP, "dataset", ROOT / "experiments" / f"{n}.toml", "--out", data / n, "--workers", workers], log)


def train_and_evaluate(data: Path, workers: int, log: list) -> None:
    mdir = data / "models"
    mdir.mkdir(parents=True, exist_ok=True)
    for cb in CODEBOOKS:
        for feat in FEATURES:
            for model in MODELS:
                m = mdir / f"led_id_{cb}_{feat}_{model}.json"
                run([*VLP, "train", data / f"led_id_{cb}_train", "--features", feat, "--model", model,
                     "--workers", workers, "--out", m], log)
                for part, tag in (("test_in", "in_range"), ("test_out", "out_of_range")):
                    run([*VLP, "evaluate-id", m, data / f"led_id_{cb}_{part}", "--workers", workers,
                         "--no-predictions", "--out", RESULTS / "runs" / f"{cb}ids_{tag}_{feat}_{model}"], log)
    # Ablation: the Fisher discriminant without covariance shrinkage (sklearn's default SVD solver).
    for cb in CODEBOOKS:
        m = mdir / f"led_id_{cb}_extended_lda_noshrink.json"
        run([*VLP, "train", data / f"led_id_{cb}_train", "--features", "extended", "--model", "lda",
             "--shrinkage", "none", "--workers", workers, "--out", m], log)
        for part, tag in (("test_in", "in_range"), ("test_out", "out_of_range")):
            run([*VLP, "evaluate-id", m, data / f"led_id_{cb}_{part}", "--workers", workers, "--no-predictions",
                 "--out", RESULTS / "runs" / f"{cb}ids_{tag}_extended_lda_noshrink"], log)
    # Context: the paper's own two IDs (2 kHz / 50 %, 3 kHz / 30 %) differ in duty as well,
    # so its features are given a fair chance here.
    for model in MODELS:
        m = mdir / f"paper_rig_paper_{model}.json"
        run([*VLP, "train", data / "train_paper_rig", "--features", "paper", "--model", model, "--workers", workers,
             "--out", m], log)
        run([*VLP, "evaluate-id", m, data / "led_id_paper_rig_test", "--workers", workers, "--no-predictions",
             "--out", RESULTS / "runs" / f"paper_rig_paper_{model}"], log)
    run([*VLP, "train", data / "train_paper_rig", "--features", BEST["features"], "--model", BEST["model"],
         "--workers", workers, "--out", ROOT / "models" / "paper_rig.json"], log)
    run([*VLP, "evaluate-id", ROOT / "models" / "paper_rig.json", data / "led_id_paper_rig_test", "--workers",
         workers, "--no-predictions", "--out", RESULTS / "runs" / "paper_rig_shipped_model"], log)
    # The office scene's model (scenes/office_4x4.toml uses codebook_12): the same settings
    # on the 12-ID training set; its features do not depend on the distance to the LEDs.
    run([*VLP, "train", data / "led_id_12_train", "--features", BEST["features"], "--model", BEST["model"],
         "--workers", workers, "--out", ROOT / "models" / "codebook_12.json"], log)


def _fig_png(fig) -> bytes:
    import io

    b = io.BytesIO()
    fig.savefig(b, format="png", metadata={"Software": None})
    return b.getvalue()


def report(data: Path, log: list) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from vlp_sim.data.features import extract_features
    from vlp_sim.io import atomic_write_bytes, json_bytes

    rows = []
    for cb in CODEBOOKS:
        for tag in ("in_range", "out_of_range"):
            for feat in FEATURES:
                for model in MODELS:
                    d = RESULTS / "runs" / f"{cb}ids_{tag}_{feat}_{model}"
                    s = json.loads((d / "metrics.json").read_text())
                    rows.append({"ids": int(cb), "test": tag, "features": feat, "model": model,
                                 "accuracy": s["accuracy"], "accuracy_fully_visible": s["accuracy_fully_visible"],
                                 "end_to_end_accuracy": s["end_to_end_accuracy"], "errors": s["errors"],
                                 "detected": s["counts"]["detected"], "missed": s["counts"]["missed"],
                                 "period_not_measured": s["period_not_measured"],
                                 "run": str(d.relative_to(RESULTS))})
    shipped = json.loads((RESULTS / "runs" / "paper_rig_shipped_model" / "metrics.json").read_text())

    def pct(v):
        return "n/a" if v is None else f"{100 * v:.2f}"
    lines = ["| IDs | test heights | features | model | accuracy (%) | errors / detected LEDs | "
             "fully visible (%) | missed LEDs |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['ids']} | {'0-0.3 m (in range)' if r['test'] == 'in_range' else '0.3-1.2 m (out of range)'}"
                     f" | {r['features']} | {r['model'].upper()} | {pct(r['accuracy'])} | {r['errors']} / "
                     f"{r['detected']} | {pct(r['accuracy_fully_visible'])} | {r['missed']} |")
    lines += ["", "Ablation, LDA on extended features without covariance shrinkage (`--shrinkage none`):", "",
              "| IDs | test heights | accuracy (%) | errors / detected LEDs |", "|---|---|---|---|"]
    ablation = []
    for cb in CODEBOOKS:
        for tag in ("in_range", "out_of_range"):
            s = json.loads((RESULTS / "runs" / f"{cb}ids_{tag}_extended_lda_noshrink" / "metrics.json").read_text())
            ablation.append({"ids": int(cb), "test": tag, "features": "extended", "model": "lda", "shrinkage": None,
                             "accuracy": s["accuracy"], "errors": s["errors"], "detected": s["counts"]["detected"]})
            lines.append(f"| {cb} | {'0-0.3 m' if tag == 'in_range' else '0.3-1.2 m'} | {pct(s['accuracy'])} | "
                         f"{s['errors']} / {s['counts']['detected']} |")
    context = {}
    for model in MODELS:
        s = json.loads((RESULTS / "runs" / f"paper_rig_paper_{model}" / "metrics.json").read_text())
        context[model] = {"accuracy": s["accuracy"], "errors": s["errors"], "detected": s["counts"]["detected"]}
    lines += ["", "The paper rig's own 2 IDs (`train_paper_rig` -> `led_id_paper_rig_test`, heights 0-1.2 m) with the "
              "paper's features: " + ", ".join(f"{m.upper()} {pct(v['accuracy'])} % ({v['errors']} errors / "
                                               f"{v['detected']})" for m, v in context.items()) + "."]
    lines += ["", f"Shipped model `models/paper_rig.json` ({BEST['model'].upper()}, {BEST['features']} features, "
              f"trained at 0-1.2 m) on `led_id_paper_rig_test` (0-1.2 m): accuracy {pct(shipped['accuracy'])} % "
              f"({shipped['errors']} errors / {shipped['counts']['detected']} detected LEDs)."]
    atomic_write_bytes(RESULTS / "accuracy.md", ("\n".join(lines) + "\n").encode())
    shipped_summary = {"model": "models/paper_rig.json", "settings": BEST, "accuracy": shipped["accuracy"],
                       "errors": shipped["errors"], "detected": shipped["counts"]["detected"]}
    atomic_write_bytes(RESULTS / "summary.json", json_bytes({"runs": rows, "ablation": ablation,
                                                             "paper_rig_paper_features": context,
                                                             "shipped_model": shipped_summary}))
    if log:
        atomic_write_bytes(RESULTS / "commands.json", json_bytes(log))

    # Accuracy summary: one panel per codebook x range, bars per feature/model.
    fig, axes = plt.subplots(1, 2 * len(CODEBOOKS), figsize=(3.5 * 2 * len(CODEBOOKS), 3.6), dpi=110, sharey=True)
    k = 0
    for cb in CODEBOOKS:
        for tag in ("in_range", "out_of_range"):
            ax = axes[k]
            k += 1
            sel = [r for r in rows if r["ids"] == int(cb) and r["test"] == tag]
            labels = [f"{r['features']}\n{r['model'].upper()}" for r in sel]
            acc = [100 * (r["accuracy"] or 0) for r in sel]
            bars = ax.bar(range(len(sel)), acc, color=["#c9733d", "#e0a47a", "#3d6fc9", "#7aa0e0", "#3d9c5a",
                                                       "#86c79a"])
            for b, a in zip(bars, acc):
                ax.text(b.get_x() + b.get_width() / 2, min(a, 100) + 1, f"{a:.1f}", ha="center", fontsize=7)
            ax.set_xticks(range(len(sel)), labels, fontsize=7)
            ax.set_title(f"{cb} IDs, test {'0-0.3 m' if tag == 'in_range' else '0.3-1.2 m'}", fontsize=9)
            ax.set_ylim(0, 110)
            ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("LED-ID accuracy (%)")
    fig.suptitle("Trained at camera heights 0-0.3 m", fontsize=10)
    fig.tight_layout()
    atomic_write_bytes(RESULTS / "accuracy_summary.png", _fig_png(fig))
    plt.close(fig)

    # Why the paper's features fall short: each feature against the LED's depth, by PWM frequency.
    tabs = [extract_features(data / n, progress=False) for n in ("led_id_12_train", "led_id_12_test_out")]
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.4), dpi=110)
    prof = {p["id"]: p for p in tabs[0].meta["codebook"]["profiles"]}
    freqs = sorted({p["frequency_hz"] for p in prof.values()})
    colors = dict(zip(freqs, ["#c9733d", "#3d9c5a", "#3d6fc9", "#8c4fb5"]))
    cols = [("area_px", "area (px$^2$)"), ("bright_stripes", "bright stripes"), ("duty_ratio", "duty ratio"),
            ("stripe_period_rows", "stripe period (rows)")]
    rng = np.random.default_rng(0)
    for t in tabs:
        c, det = t.columns, t.detected
        f = np.array([prof[int(i)]["frequency_hz"] for i in c["led_id"]])
        for ax, (key, lab) in zip(axes, cols):
            for fr, col in colors.items():
                m = det & (f == fr)
                # Stripe counts are integers: a little jitter shows how many points share one.
                jitter = 0.3 * (rng.random(m.sum()) - 0.5) if key == "bright_stripes" else 0.0
                ax.scatter(c["depth_m"][m], c[key][m] + jitter, s=3, alpha=0.35, color=col, rasterized=True,
                           label=f"{fr / 1000:g} kHz" if t is tabs[0] else None)
            ax.set_xlabel("LED depth above the camera (m)")
            ax.set_ylabel(lab)
    d0 = tabs[0].columns["depth_m"]
    for ax in axes:
        ax.axvspan(float(d0.min()), float(d0.max()), color="0.88", zorder=-1,
                   label="training depths" if ax is axes[0] else None)
    axes[0].legend(fontsize=7, markerscale=3)
    fig.suptitle("12-ID codebook, trained at camera heights 0-0.3 m (grey), tested to 1.2 m: area and stripe "
                 "count change with depth, stripe period and duty do not", fontsize=10)
    fig.tight_layout()
    atomic_write_bytes(RESULTS / "features_vs_distance.png", _fig_png(fig))
    plt.close(fig)
    print("\n".join(lines), file=sys.stderr)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT / "tmp" / "led_id_data"), help="folder for the (uncommitted) datasets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--stage", choices=["all", "datasets", "train", "report"], default="all")
    args = ap.parse_args()
    data = Path(args.data).resolve()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    log: list = []
    if args.stage in ("all", "datasets"):
        datasets(data, args.workers, log)
    if args.stage in ("all", "train"):
        train_and_evaluate(data, args.workers, log)
    if args.stage in ("all", "train", "report"):
        report(data, log if args.stage != "report" else [])
    return 0


if __name__ == "__main__":
    sys.exit(main())
