#!/usr/bin/env python3
"""Trained on renders, tested on real photos: regenerate models/luxapose_test_rig.json and results/sim_to_real/.

    .venv/bin/python scripts/train_luxapose_test_rig.py [--seed N] [--data DIR] [--workers 1] [--stage all|...]

1. Renders the randomised training and held-out test sets of
   ``experiments/luxapose_test_rig_{train,test}.toml`` into ``--data`` (default
   ``tmp/sim_to_real_data``, git-ignored; resumable). ``--seed N`` renders both with
   other root seeds (N for training, N + 1 for the test set; configs written beside
   the data) instead of the configs' own.
2. Trains LDA and linear SVM on each feature kind (paper, extended, invariant) with
   ``vlp-sim train`` and scores each on the held-out renders with ``vlp-sim evaluate-id``.
3. Runs ``vlp-sim locate PHOTO --scene luxapose_test_rig --model MODEL`` on every
   test-rig development photo (``$VLP_SIM_REALDATA`` or ``../shared/realdata``) with
   every model, pairs each detection with the nearest LED of ``truth.json`` (within
   40 px) and records predicted against true ID with the classifier's confidence.
4. Ships the best LDA model that identifies every development LED (most held-out
   accuracy, then the order invariant, extended, paper) as ``models/luxapose_test_rig.json``
   and writes ``results/sim_to_real/summary.{md,json}``, ``leds.csv`` and ``commands.json``.
   The same for the chandelier (``--rigs``; an extra: ``models/luxapose_chandelier.json``).

Nothing is fitted to the photos (the realism ranges of the configs are stated there,
broad on purpose); they score the trained models and pick which one ships (step 4).
Every step is a printed ``vlp-sim`` command.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "sim_to_real"
VLP = [str(Path(sys.executable).with_name("vlp-sim"))]
if not Path(VLP[0]).exists():
    VLP = [sys.executable, "-m", "vlp_sim.cli"]
#: Scene -> the room of truth.json its photos are listed under. The test rig is the
#: task; the chandelier is an extra (same method, its own configs and model).
RIGS = {"luxapose_test_rig": "test_rig", "luxapose_chandelier": "chandelier"}


def rig_configs(scene: str) -> dict:
    return {part: ROOT / "experiments" / f"{scene}_{part}.toml" for part in ("train", "test")}
FEATURES = ("paper", "extended", "invariant")
MODELS = ("lda", "svm")
PREFERENCE = ("invariant", "extended", "paper")   # tie-break: fewer features that depend on distance first
MATCH_PX = 40.0     # truth.json's centres are good to ~10 px; the LEDs' images are >= 300 px apart


def run(cmd: list, log: list, capture: bool = False, check: bool = True):
    text = " ".join(shlex.quote(str(c)) for c in cmd)
    shown = text.replace(str(ROOT) + "/", "").replace(str(ROOT.parent / "shared") + "/", "../shared/")
    print(f"$ {shown}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    p = subprocess.run([str(c) for c in cmd], check=False, cwd=ROOT, capture_output=capture, text=True)
    if check and p.returncode != 0:
        if capture:
            sys.stderr.write(p.stderr)
        raise SystemExit(f"command failed ({p.returncode}): {shown}")
    log.append({"command": shown.replace(VLP[0].replace(str(ROOT) + "/", ""), "vlp-sim"),
                "wall_s": round(time.perf_counter() - t0, 1)})
    return p


def configs(scene: str, data: Path, seed: int | None) -> dict:
    """The configs to render: the shipped ones, or copies with root seeds ``seed`` and ``seed + 1``."""
    if seed is None:
        return rig_configs(scene)
    out = {}
    for k, (part, path) in enumerate(rig_configs(scene).items()):
        text = path.read_text()
        text, n = re.subn(r"(?m)^seed = \d+", f"seed = {seed + k}", text)
        if n != 1:
            raise SystemExit(f"{path}: expected one top-level 'seed = N' line")
        dst = data / f"{path.stem}_seed{seed + k}.toml"
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_text(text)
        out[part] = dst
    return out


def dataset_dir(data: Path, cfg: Path) -> Path:
    return data / cfg.stem


def realdata() -> Path:
    env = os.environ.get("VLP_SIM_REALDATA")
    return Path(env) if env else ROOT.parent / "shared" / "realdata"


def locate_photo(scene: str, photo: Path, model: Path, truth_leds: list, by_hz: dict, log: list) -> dict:
    """``vlp-sim locate`` with ``model``; each detection paired with truth and given its confidence."""
    import numpy as np

    from vlp_sim import load_scene
    from vlp_sim.io import read_image
    from vlp_sim.vlp.classifier import LedIdClassifier
    from vlp_sim.vlp.locate import locate_detailed

    p = run([*VLP, "locate", photo, "--scene", scene, "--model", model], log, capture=True, check=False)
    if p.returncode not in (0, 1, 3):   # a fix, no fix, a suspect fix (docs/design.md section 21)
        sys.stderr.write(p.stderr)
        raise SystemExit(f"vlp-sim locate failed on {photo}")
    out = json.loads(p.stdout)
    # The confidences `locate` does not print: the same detections through the same model.
    clf = LedIdClassifier.load(model)
    res = locate_detailed(read_image(photo), load_scene(scene), model=clf)
    ids, conf = clf.predict_observations(list(res.detections), return_confidence=True)
    if [int(i) for i in res.predicted] != ids or len(ids) != len(out["leds"]):
        raise SystemExit(f"{photo.name}: the API and the CLI disagree on the IDs")
    rows = []
    used = set()
    for t in truth_leds:
        c = np.array(t["center_px_approx"], float)
        d = [np.hypot(*(np.array(led["center_px"]) - c)) for led in out["leds"]]
        k = int(np.argmin(d)) if d else -1
        row = {"photo": photo.name, "true_hz": t["frequency_hz"], "true_id": by_hz[float(t["frequency_hz"])],
               "truth_px": t["center_px_approx"]}
        if k < 0 or d[k] > MATCH_PX:
            row.update(detected=False, predicted_id=None, confidence=None, correct=False)
        else:
            used.add(k)
            led = out["leds"][k]
            row.update(detected=True, predicted_id=led.get("led_id"), confidence=round(conf[k], 4),
                       center_px=[round(x, 1) for x in led["center_px"]],
                       stripe_period_lines=round(led["stripe_period_rows"], 2),
                       radius_px=round(led["radius_px"], 1), used_in_fix=bool(led.get("used")),
                       correct=led.get("led_id") == row["true_id"])
        rows.append(row)
    extra = [{"center_px": out["leds"][k]["center_px"], "predicted_id": out["leds"][k].get("led_id")}
             for k in range(len(out["leds"])) if k not in used]
    return {"status": out["status"], "reason": out.get("reason", ""), "position_m": out.get("position_m"),
            "leds": rows, "unmatched_detections": extra, "time_s": out.get("time_s")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT / "tmp" / "sim_to_real_data", help="datasets and models")
    ap.add_argument("--seed", type=int, default=None, help="root seed of each training set (its test set: "
                    "seed + 1); default the configs' own")
    ap.add_argument("--workers", type=int, default=1, help="processes rendering and detecting (default 1)")
    ap.add_argument("--rigs", default=",".join(RIGS), help=f"scenes to do, comma-separated (default {','.join(RIGS)})")
    ap.add_argument("--stage", choices=["all", "datasets", "train", "report"], default="all")
    args = ap.parse_args()
    data = args.data.resolve()
    rigs = [r for r in args.rigs.split(",") if r]
    bad = [r for r in rigs if r not in RIGS]
    if bad:
        raise SystemExit(f"--rigs: unknown {bad}; expected some of {list(RIGS)}")
    log: list = []
    summaries = {}
    for scene in rigs:
        cfgs = configs(scene, data, args.seed)
        dsets = {part: dataset_dir(data, c) for part, c in cfgs.items()}
        mdir = data / "models" / scene
        if args.stage in ("all", "datasets"):
            for part, cfg in cfgs.items():
                run([*VLP, "dataset", cfg, "--out", dsets[part], "--workers", args.workers], log)
        if args.stage in ("all", "train"):
            mdir.mkdir(parents=True, exist_ok=True)
            for feat in FEATURES:
                for model in MODELS:
                    m = mdir / f"{feat}_{model}.json"
                    run([*VLP, "train", dsets["train"], "--features", feat, "--model", model, "--workers",
                         args.workers, "--out", m], log)
                    run([*VLP, "evaluate-id", m, dsets["test"], "--workers", args.workers, "--no-predictions",
                         "--out", RESULTS / scene / "heldout" / f"{feat}_{model}"], log)
        if args.stage in ("all", "report"):
            summaries[scene] = report(scene, dsets, mdir, cfgs, log)
    if summaries:
        cmd = "bash scripts/train_luxapose_test_rig.sh" + (f" --seed {args.seed}" if args.seed is not None else "")
        if args.rigs != ",".join(RIGS):
            cmd += f" --rigs {args.rigs}"
        summary = {"command": cmd, "match_px": MATCH_PX, "rigs": summaries}
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
        write_csv(summary)
        (RESULTS / "commands.json").write_text(json.dumps(log, indent=1) + "\n")
        (RESULTS / "summary.md").write_text(summary_md(summary))
        print((RESULTS / "summary.md").read_text())
    return 0


def report(scene: str, dsets: dict, mdir: Path, cfgs: dict, log: list) -> dict:
    """Score every model of ``scene`` on its development photos; ship the best; return the rig's summary."""
    from vlp_sim import load_scene

    lux = realdata() / "luxapose"
    truth_path = lux / "truth.json"
    if not truth_path.is_file():
        raise SystemExit(f"development photos not found at {lux} (set VLP_SIM_REALDATA)")
    truth = json.loads(truth_path.read_text())
    by_hz = {led.profile.frequency_hz: led.id for led in load_scene(scene).leds}
    photos = truth["rooms"][RIGS[scene]]["photos"]
    runs = {}
    for feat in FEATURES:
        for model in MODELS:
            key = f"{feat}_{model}"
            m = mdir / f"{key}.json"
            met = json.loads((RESULTS / scene / "heldout" / key / "metrics.json").read_text())
            info = json.loads(m.read_text())
            per_photo = {ph: locate_photo(scene, lux / ph, m, truth["photos"][ph]["leds"], by_hz, log)
                         for ph in photos}
            leds = [r for p in per_photo.values() for r in p["leds"]]
            runs[key] = {
                "features": feat, "model": model,
                "heldout_accuracy": met["accuracy"], "heldout_end_to_end_accuracy": met["end_to_end_accuracy"],
                "heldout_counts": met["counts"], "heldout_metrics": f"{scene}/heldout/{key}/metrics.json",
                "train_accuracy": info["payload"]["info"]["train_accuracy"],
                "train_samples": info["payload"]["info"]["train_samples"],
                "real_correct": sum(r["correct"] for r in leds), "real_leds": len(leds),
                "real_fixes_ok": sum(p["status"] == "ok" for p in per_photo.values()),
                "real_fixes_suspect": sum(p["status"] == "suspect" for p in per_photo.values()),
                "real_spurious_identified": sum(1 for p in per_photo.values() for e in p["unmatched_detections"]
                                                if e["predicted_id"] is not None),
                "photos": per_photo,
            }
    ok = [k for k, r in runs.items() if r["model"] == "lda" and r["real_correct"] == r["real_leds"]]
    best = None
    if ok:
        best = max(ok, key=lambda k: (runs[k]["heldout_accuracy"], -PREFERENCE.index(runs[k]["features"])))
        shutil.copyfile(mdir / f"{best}.json", ROOT / "models" / f"{scene}.json")
    counts = {}
    for part, d in dsets.items():
        card = json.loads((d / "card.json").read_text())
        counts[part] = {"config": str(cfgs[part]).replace(str(ROOT) + "/", ""), "seed": card.get("root_seed"),
                        "frames": card["counts"]["frames"], "led_observations": card["counts"]["led_observations"]}
    return {"scene": scene, "datasets": counts, "photos": photos, "runs": runs, "shipped_model": best and {
        "path": f"models/{scene}.json", "features": runs[best]["features"], "model": runs[best]["model"]}}


def write_csv(summary: dict) -> None:
    with open(RESULTS / "leds.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene", "features", "model", "photo", "true_hz", "true_id", "predicted_id", "confidence",
                    "correct", "stripe_period_lines", "radius_px", "fix_status"])
        for scene, rig in summary["rigs"].items():
            for r in rig["runs"].values():
                for ph, p in r["photos"].items():
                    for led in p["leds"]:
                        w.writerow([scene, r["features"], r["model"], ph, led["true_hz"], led["true_id"],
                                    led["predicted_id"], led["confidence"], int(led["correct"]),
                                    led.get("stripe_period_lines"), led.get("radius_px"), p["status"]])


def _mean(xs):
    return sum(xs) / len(xs) if xs else float("nan")


def summary_md(s: dict) -> str:
    lines = ["# Trained on renders, tested on real photos", "",
             f"`{s['command']}` regenerates everything here (datasets into `tmp/sim_to_real_data/`, git-ignored). "
             "Each rig's training and held-out sets are rendered only, with the realism drawn per pose over the "
             "ranges of the configs' `[randomize]` tables; no development photo was used to train or tune a model. "
             "The photos score them (and pick which LDA model ships): `vlp-sim locate PHOTO --scene SCENE --model MODEL`, each detection "
             f"paired with the nearest LED of truth.json within {s['match_px']:g} px. Confidence: the LDA "
             "posterior of the predicted ID (SVM: the smallest pairwise margin, clipped to [0, 1]).", ""]
    # summary.json's keys are sorted: list the rigs and runs in RIGS, FEATURES, MODELS order.
    order = [f"{f}_{m}" for f in FEATURES for m in MODELS]
    for scene in sorted(s["rigs"], key=list(RIGS).index):
        rig = dict(s["rigs"][scene])
        rig["runs"] = {k: rig["runs"][k] for k in order if k in rig["runs"]}
        d = rig["datasets"]
        n_real = next(iter(rig["runs"].values()))["real_leds"]
        lines += [f"## {scene}", "",
                  f"Training: `{d['train']['config']}`, {d['train']['frames']} frames ({d['train']['led_observations']} "
                  f"LED images, seed {d['train']['seed']}); held-out renders: `{d['test']['config']}`, "
                  f"{d['test']['frames']} frames ({d['test']['led_observations']} LED images, seed "
                  f"{d['test']['seed']}). Real: the {n_real} striped LEDs of {len(rig['photos'])} development photos.",
                  "",
                  "| features | model | held-out renders | real LEDs right | locate ok / suspect | mean / min confidence "
                  "(real) | spurious detections given an ID |",
                  "|---|---|---|---|---|---|---|"]
        for r in rig["runs"].values():
            confs = [led["confidence"] for p in r["photos"].values() for led in p["leds"]
                     if led["confidence"] is not None]
            lines.append(f"| {r['features']} | {r['model'].upper()} | {100 * r['heldout_accuracy']:.1f} % | "
                         f"{r['real_correct']} / {r['real_leds']} | {r['real_fixes_ok']} / {r.get('real_fixes_suspect', 0)} of {len(r['photos'])} | "
                         f"{_mean(confs):.3f} / {min(confs) if confs else float('nan'):.3f} | "
                         f"{r['real_spurious_identified']} |")
        sm = rig["shipped_model"]
        lines += ["", (f"Shipped: `{sm['path']}` = {sm['features']} features, {sm['model'].upper()} (the best LDA "
                       "model that identifies every development LED: most held-out accuracy, then fewest "
                       "distance-dependent features)." if sm else
                       "No LDA model identified every development LED: nothing shipped."), "",
                  f"### {scene}: per LED (true ID: the scene's LED of truth.json's frequency)", "",
                  "| features | model | photo | true Hz (ID) | predicted ID | confidence | right | stripe period "
                  "(lines) | radius (px) |", "|---|---|---|---|---|---|---|---|---|"]
        for r in rig["runs"].values():
            for ph, p in r["photos"].items():
                for led in p["leds"]:
                    conf = "-" if led["confidence"] is None else f"{led['confidence']:.3f}"
                    lines.append(f"| {r['features']} | {r['model'].upper()} | {ph} | {led['true_hz']} "
                                 f"({led['true_id']}) | {led['predicted_id']} | {conf} | "
                                 f"{'yes' if led['correct'] else '**no**'} | {led.get('stripe_period_lines', '-')} | "
                                 f"{led.get('radius_px', '-')} |")
        lines += ["", f"`locate` status per model and photo ({scene}; \"ok\" means every plausibility gate passed; "
                  "\"suspect\": a pose exists but a gate could not be passed, with the reason):", ""]
        for r in rig["runs"].values():
            st = "; ".join(f"{ph}: {p['status']}" + (f" ({p['reason']})" if p["reason"] else "")
                           for ph, p in r["photos"].items())
            lines.append(f"- {r['features']} / {r['model'].upper()}: {st}")
        lines.append("")
    lines += ["Files: `summary.json` (everything above), `leds.csv`, `<scene>/heldout/*/` (`vlp-sim evaluate-id` "
              "reports on the held-out renders), `commands.json` (every command run, with its wall time).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
