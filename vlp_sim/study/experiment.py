"""Experiments: the paper's 384-fix double-LED experiment, error budgets and sweeps.

``vlp-sim experiment experiments/paper_double_led.toml --out results/paper_double_led``
renders every frame of every scenario, locates each one end to end (detect,
classify, solve) with each configured solver, and writes:

- ``fixes.csv``: one row per (scenario, frame, solver);
- ``summary.json``: ``scenarios.<scenario>.solvers.<solver>.error_3d_m.{mean,median,p90,max}``,
  likewise ``error_2d_m``, ``yaw_error_deg``, ``time_per_fix_s``, per-height tables,
  ID accuracy, failures with their reasons, the paper's numbers and the error budget;
- ``summary.md``: the same as tables;
- the paper's figures: 3-D and horizontal views per height (Fig. 9), mean error
  against height (Fig. 10), error CDF (Fig. 11), error histogram (Fig. 12).

Frames are rendered and located in shards (the same engine as datasets), so a
killed run resumes, and ``--workers`` / ``--scheduler`` spread the work.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import backend
from ..config import Section, load_toml
from ..data.config import DatasetConfig, Perturbation, check_dataset_physics, load_dataset_config, parse_perturbation
from ..errors import ConfigError, VlpSimError
from ..data.plan import pose_spec, render_shard_frames
from ..data.shards import execute_shards, shard_manifest_path
from ..io import MAX_MODEL_BYTES, atomic_write_bytes, json_bytes, make_folder, read_json, sha256_file
from ..sim.scene import check_scene_parts
from ..resources import is_name, shipped
from ..sim.sensor import load_sensor
from ..vlp.detection import compile_kernels
from ..vlp.gates import gate_batch, gate_fix
from ..vlp.locate import FREQUENCY, identify_stage, load_model, room_bounds, solve_stage
from ..vlp.solver import solve_pose
from ..vlp.solver_batch import solve_pose_batch
from .plots import experiment_figures, sweep_figures
from .sweeps import load_sweep, sweep_dataset, sweep_poses

PAPER = {"mean_error_3d_m": 0.0199, "max_error_3d_m": 0.0385, "p90_below_m": 0.03, "time_per_fix_s": 0.05628,
         "cpu": "Intel i7-7700HQ @ 2.8 GHz", "source": "Guan et al., Appl. Sci. 9(6):1238 (2019), Section 3"}

SOLVERS = ("paper", "exact", "exact+imu", "pnp", "auto")


@dataclass(frozen=True)
class ScenarioRun:
    """One scenario of an experiment: a dataset plan plus how its frames are located."""

    name: str
    dataset: DatasetConfig
    solvers: tuple
    model: str | None
    description: str = ""

    # The shard engine needs these from its config.
    @property
    def frames(self) -> int:
        return self.dataset.frames

    @property
    def n_shards(self) -> int:
        return self.dataset.n_shards

    @property
    def path(self) -> Path:
        return self.dataset.path

    def shard_frames(self, shard: int) -> range:
        return self.dataset.shard_frames(shard)

    def resolved(self) -> dict:
        model_hash = None
        if self.model and self.model != FREQUENCY and Path(self.model).exists():
            model_hash = sha256_file(self.model, MAX_MODEL_BYTES, "model")[0]
        return {"scenario": self.name, "dataset": self.dataset.resolved(), "solvers": list(self.solvers),
                "model": self.model, "model_sha256": model_hash}

    def digest(self) -> str:
        return hashlib.sha256(json_bytes(self.resolved())).hexdigest()


@dataclass(frozen=True)
class Experiment:
    name: str
    path: Path
    scenarios: tuple
    budget: bool
    sweep: dict | None
    description: str = ""


def load_experiment(path: str | Path) -> Experiment:
    """Load and validate an experiment config (``kind = "experiment"``): a file or a shipped name."""
    if not isinstance(path, (str, Path)):
        raise TypeError(f"load_experiment: path must be a str or Path, got {type(path).__name__}")
    if isinstance(path, str) and is_name(path, "experiments"):
        path = shipped("experiments", path)
    path = Path(path)
    base = load_dataset_config(path, kind="experiment",
                               other_sections=("scenarios", "solvers", "model", "budget", "sweep"))
    root = Section(load_toml(path), path)
    solvers = root.raw("solvers", ["paper", "exact"])
    if not isinstance(solvers, list) or not solvers or not all(isinstance(s, str) for s in solvers):
        raise root.error("solvers", f"expected a list of solver names from {', '.join(SOLVERS)}")
    for s in solvers:
        if s not in SOLVERS:
            import difflib
            close = difflib.get_close_matches(s, SOLVERS, n=1)
            raise root.error("solvers", f"unknown solver {s!r}" + (f" (did you mean '{close[0]}'?)" if close else
                                                                 f"; known: {', '.join(SOLVERS)}"))
    model = _experiment_model(root, base)
    budget = root.boolean("budget", True)
    scen_secs = root.sections("scenarios", optional=True)
    scenarios = []
    if not scen_secs:
        scenarios.append(ScenarioRun("ideal", base, tuple(solvers), model))
    for sec in scen_secs:
        name = sec.string("name")
        if not name.replace("_", "").isalnum():
            raise sec.error("name", f"expected letters, digits and _, got {name!r}")
        if any(s.name == name for s in scenarios):
            raise sec.error("name", f"duplicate scenario {name!r}")
        desc = sec.string("description", "")
        perturb = parse_perturbation(sec.section("perturb", optional=True), base=base.perturb)
        sensor = load_sensor(sec.section("sensor", optional=True), base=base.scene.sensor)
        sec.finish()
        sc = base.scene
        check_scene_parts(sc.camera, sc.leds, sensor, sc.render, sc.ambient_radiance,
                          lambda part, m: sec.error(part if part == "sensor" else "", m))
        scene = base.scene.replace(sensor=sensor)
        ds = dataclasses.replace(base, name=f"{base.name}.{name}", perturb=perturb, scene=scene)
        # A scenario's overrides meet the same physical checks as the base config's.
        check_dataset_physics(ds, lambda key, m, _s=sec: ConfigError(path, _scenario_key(_s, key), m))
        scenarios.append(ScenarioRun(name, ds, tuple(solvers), model, desc))
    sweep = None
    if root.has("sweep"):
        sweep = load_sweep(root.section("sweep", optional=True), base)
        scenarios = [dataclasses.replace(s, dataset=sweep_dataset(s.dataset, sweep)) for s in scenarios]
        for s in scenarios:
            check_dataset_physics(s.dataset, lambda key, m: ConfigError(path, "sweep", f"{key}: {m}"))
    return Experiment(base.name, path, tuple(scenarios), budget, sweep, root.string("description", ""))


def _scenario_key(sec: Section, key: str) -> str:
    # perturb/sensor keys belong to the scenario's tables; others to the base config.
    return sec.key(key) if key.split(".")[0] in ("perturb", "sensor") else key


def _experiment_model(root: Section, base: DatasetConfig) -> str:
    """The LED-ID model of an experiment: ``model`` (a name or path), or the one for the codebook in use.

    The codebook in use is the config's ``[leds] codebook`` when IDs are drawn
    from it, else the scene's. A model whose classes do not cover every ID the
    frames may carry is refused: it could never identify those LEDs, and the
    experiment would report a meaningless ID accuracy.
    """
    from ..vlp.classifier import LedIdClassifier

    cb = base.codebook if base.assign == "random" else base.scene.codebook
    ids = sorted(cb.ids) if base.assign == "random" else sorted({led.id for led in base.scene.leds})
    if root.has("model") and root.raw("model") == FREQUENCY:
        return FREQUENCY
    if root.has("model") and root.raw("model"):
        path = root.resource("model", "models")
        key = "model"
    else:
        try:
            path = shipped("models", cb.name)
        except VlpSimError:
            raise root.error("model", f"no shipped LED-ID model for codebook {cb.name!r} (the codebook in use); "
                             "train one with `vlp-sim train` and name it here") from None
        key = "leds.codebook" if base.assign == "random" else "scene"
    try:
        clf = LedIdClassifier.load(path)
    except VlpSimError as exc:
        raise root.error("model", str(exc)) from None
    known = {int(c) for c in clf.classes_}
    missing = [i for i in ids if i not in known]
    if missing:
        raise root.error(key, f"model {path.name} knows LED IDs {sorted(known)}, but the frames carry IDs {ids} "
                         f"(codebook {cb.name}): {missing} could never be identified; give a model trained on "
                         "this codebook (`model = ...`)")
    return str(path)


# -- running ---------------------------------------------------------------------------

FIX_COLUMNS = ["scenario", "frame", "pose_index", "grid_ix", "grid_iy", "grid_iz", "repeat", "true_x_m", "true_y_m",
               "true_z_m", "true_yaw_deg", "true_roll_deg", "true_pitch_deg", "solver", "status", "reason",
               "x_m", "y_m", "z_m", "yaw_deg", "error_3d_m", "error_2d_m", "error_z_m", "yaw_error_deg",
               "residual_px", "sigma_3d_m", "n_detected", "n_in_view", "n_used", "n_dropped", "true_ids", "ids_used", "ids_correct", "t_detect_s", "t_classify_s",
               "t_solve_s", "t_fix_s"]


def _wrap(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


#: Where a scene's IDs repeat, each frame is located with a prior position this far (m) from
#: the truth, in a direction drawn from the frame's seed: what a previous fix or a coarse
#: radio position gives, well inside half the reuse distance (docs/design.md section 21).
PRIOR_OFFSET_M = 2.0


def run_experiment_shard(run: ScenarioRun, shard: int) -> dict:
    """Render and locate one shard of a scenario; return its fix rows (writes nothing).

    Every frame is detected and identified as ``vlp-sim locate`` does
    (:func:`vlp_sim.vlp.locate.identify_stage`) and solved per solver through
    the same consensus and plausibility gates; frames of exactly two LEDs with
    one candidate each (IDs unique) take the batch fast path instead
    (:func:`vlp_sim.vlp.solver_batch.solve_pose_batch`, two-LED exact fixes
    vectorised, then the vectorised room and below-the-lights gates of
    :func:`vlp_sim.vlp.gates.gate_batch`), so ``t_solve_s`` of those is the
    batch's time per fix.
    """
    ds = run.dataset
    scene = ds.scene  # the nominal scene: what the user's map and calibration say
    cam = scene.camera
    model = FREQUENCY if run.model == FREQUENCY else load_model(run.model, scene)
    led_map = None if scene.ids_repeat else scene.led_map()
    bounds = room_bounds(scene)
    compile_kernels()   # (loads once per process, ~0.5 s: not in the first frame's detection time)
    frames = []
    for i, frame in render_shard_frames(ds, shard):
        p = i // ds.frames_per_pose
        spec = pose_spec(ds, p)
        st = identify_stage(frame.codes, scene, model, cam)
        vis = [led for led in frame.labels["leds"] if led["visible"] and led["pixel"] is not None]
        near = None
        if scene.ids_repeat:
            a = np.random.default_rng([ds.seed, i, 7]).uniform(0.0, 2.0 * np.pi)
            near = (spec.pose.position_m[0] + PRIOR_OFFSET_M * np.cos(a),
                    spec.pose.position_m[1] + PRIOR_OFFSET_M * np.sin(a))
        frames.append((i, p, spec, st, vis, near))
    fast = [led_map is not None and sum(1 for h in st.hyps if h) == 2 and all(len(h) <= 1 for h in st.hyps)
            for _i, _p, _s, st, _v, _n in frames]
    solved = {}
    for solver in run.solvers:
        method = "exact" if solver == "exact+imu" else solver
        imu = solver == "exact+imu"
        out = [None] * len(frames)
        # (Without gravity the batch path is for mounts that hold the camera level: elsewhere the
        # consensus marks such two-LED fixes suspect, gates.level_check.)
        idx = [k for k, f in enumerate(fast) if f and (imu or scene.camera_level)]
        t0 = time.perf_counter()
        if idx:
            pairs = [[(h[0], st.dets[j].center_px) for j, h in enumerate(st.hyps) if h]
                     for st in (frames[k][3] for k in idx)]
            grav = [(frames[k][2].pose.roll_deg, frames[k][2].pose.pitch_deg) for k in idx] if imu else None
            fixes = solve_pose_batch(pairs, led_map, cam, method=method, gravity=grav)
            P = np.array([f.position_m if f.ok else [np.nan] * 3 for f in fixes], float)
            zmin = np.array([min(led_map[i][2] for i, _ in row) for row in pairs], float)
            in_room, below = gate_batch(P, zmin, bounds)
            for k, f, row, r_ok, b_ok in zip(idx, fixes, pairs, in_room, below):
                if f.ok and not (r_ok and b_ok):
                    # The scalar gate gives the same verdict with its reason.
                    f, _ = gate_fix(f, [0.0, 0.0], [1.0, 1.0], [led_map[i][2] for i, _ in row], bounds, 4)
                st = frames[k][3]
                used = [(j, h[0], led_map[h[0]]) for j, h in enumerate(st.hyps) if h]
                out[k] = (st.explain(f), used)
        t_fast = (time.perf_counter() - t0) / max(1, len(idx))
        for k, (_i, _p, spec, st, _v, near) in enumerate(frames):
            if out[k] is not None:
                out[k] = (*out[k], t_fast)
                continue
            t1 = time.perf_counter()
            g = (spec.pose.roll_deg, spec.pose.pitch_deg) if imu else None
            f, used = solve_stage(st, scene, cam, method, g, near)
            out[k] = (st.explain(f), used, time.perf_counter() - t1)
        solved[solver] = out
    rows = []
    for k, (i, p, spec, st, vis, near) in enumerate(frames):
        truth = spec.pose
        base_t = st.t_detect_s + st.t_identify_s
        g = spec.grid_point or (None, None, None, None)
        for solver in run.solvers:
            fix, used, t_solve = solved[solver][k]
            row = {"scenario": run.name, "frame": i, "pose_index": p, "grid_ix": g[0], "grid_iy": g[1],
                   "grid_iz": g[2], "repeat": g[3], "true_x_m": truth.position_m[0], "true_y_m": truth.position_m[1],
                   "true_z_m": truth.position_m[2], "true_yaw_deg": truth.yaw_deg % 360.0,
                   "true_roll_deg": truth.roll_deg, "true_pitch_deg": truth.pitch_deg, "solver": solver,
                   "status": fix.status, "reason": fix.reason, "n_detected": len(st.dets),
                   "n_in_view": len(vis), "n_used": len(fix.leds_used) if fix.status != "failed" else 0,
                   "n_dropped": len(fix.dropped),
                   "true_ids": " ".join(map(str, sorted(led["id"] for led in vis))),
                   "ids_used": " ".join(map(str, fix.leds_used)),
                   "t_detect_s": st.t_detect_s, "t_classify_s": st.t_identify_s, "t_solve_s": t_solve,
                   "t_fix_s": base_t + t_solve}
            # An ID is right when the label of the luminaire imaged nearest the detection matches it.
            row["ids_correct"] = int(_ids_correct(st, used, vis))
            if fix.position_m is not None:
                e = np.asarray(fix.position_m) - truth.position_m
                row.update({"x_m": fix.position_m[0], "y_m": fix.position_m[1], "z_m": fix.position_m[2],
                            "yaw_deg": fix.yaw_deg, "error_3d_m": float(np.linalg.norm(e)),
                            "error_2d_m": float(np.hypot(e[0], e[1])), "error_z_m": float(e[2]),
                            "yaw_error_deg": abs(_wrap(fix.yaw_deg - truth.yaw_deg)), "residual_px": fix.residual_px})
                sig = (fix.checks or {}).get("position_sigma_m")
                if sig is not None:
                    row["sigma_3d_m"] = float(np.linalg.norm(sig))
            rows.append(row)
    return {"shard": shard, "files": {}, "rows": rows, "variant": backend.active_variant()}


def _ids_correct(st, used, vis) -> bool:
    if not used:
        return False
    for k, led_id, _ in used:
        u, v = st.dets[k].center_px
        near = min(vis, key=lambda led: (led["pixel"][0] - u) ** 2 + (led["pixel"][1] - v) ** 2, default=None)
        if near is None or near["id"] != led_id:
            return False
    return True


def run_experiment(exp: Experiment, out: str | Path, workers: int | None = None, scheduler: str | None = None,
                   plots: bool = True, scheduler_timeout_s: float | None = None) -> dict:
    """Run (or resume) every scenario, then write fixes, summary and figures; return the summary.

    Parameters
    ----------
    exp : Experiment
        From :func:`load_experiment`.
    out : path
        Output folder (a folder holding a run of the same experiment is resumed).
    workers : int, optional
        Local worker processes (default: the config's ``run.workers``).
    scheduler : str, optional
        Dask scheduler address (default: the config's ``run.scheduler``).
    plots : bool
        Write the figures.
    scheduler_timeout_s : float, optional
        Limit (s) on reaching the scheduler (default
        :data:`vlp_sim.data.executor.SCHEDULER_TIMEOUT_S`).
    """
    if not isinstance(exp, Experiment):
        raise TypeError(f"run_experiment: exp must be an Experiment (from load_experiment), got {type(exp).__name__}")
    if not isinstance(out, (str, Path)):
        raise TypeError(f"run_experiment: out must be a str or Path, got {type(out).__name__}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise TypeError(f"run_experiment: workers must be an integer >= 1, got {workers!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise VlpSimError(f"--out: {out} exists and is not a folder")
    make_folder(out, "--out")
    timings = {}
    for run in exp.scenarios:
        timings[run.name] = execute_shards(run, out / "scenarios" / run.name, run_experiment_shard, "experiment",
                                           workers or run.dataset.workers,
                                           scheduler if scheduler is not None else run.dataset.scheduler,
                                           scheduler_timeout_s=scheduler_timeout_s)
    rows = []
    for run in exp.scenarios:
        d = out / "scenarios" / run.name
        for s in range(run.n_shards):
            rows += read_json(shard_manifest_path(d, s), what="shard manifest")["rows"]
    atomic_write_bytes(out / "fixes.csv", _rows_csv(rows))
    summary = summarize(exp, rows)
    if exp.sweep is not None:
        summary["sweep"] = sweep_summary(exp, rows)
    if exp.budget and any(r.dataset.perturb.any for r in exp.scenarios) and exp.sweep is None:
        summary["error_budget"] = error_budget(exp)
    atomic_write_bytes(out / "summary.json", json_bytes(summary))
    atomic_write_bytes(out / "summary.md", summary_markdown(exp, summary).encode())
    atomic_write_bytes(out / "timing.json", json_bytes(timings))
    if plots:
        if exp.sweep is not None:
            sweep_figures(exp, rows, out)
        else:
            experiment_figures(exp, rows, out)
    return summary


def _rows_csv(rows: list) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, FIX_COLUMNS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else ("" if v is None else v)) for k, v in r.items()})
    return buf.getvalue().encode()


# -- summaries -------------------------------------------------------------------------

def _stats(vals) -> dict:
    a = np.asarray([v for v in vals if v is not None], float)
    if a.size == 0:
        return {"mean": None, "median": None, "p90": None, "max": None, "n": 0}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "max": float(a.max()), "n": int(a.size)}


def summarize(exp: Experiment, rows: list) -> dict:
    """Statistics per scenario and solver (m, deg, s), per height, failures explained."""
    out = {"experiment": exp.name, "paper": PAPER, "scenarios": {}}
    for run in exp.scenarios:
        sc = {"description": run.description, "frames": run.frames,
              "perturb": dataclasses.asdict(run.dataset.perturb), "solvers": {}}
        for solver in run.solvers:
            rs = [r for r in rows if r["scenario"] == run.name and r["solver"] == solver]
            ok = [r for r in rs if r["status"] == "ok"]
            fails = {}
            for r in rs:
                if r["status"] != "ok":
                    fails[r["reason"]] = fails.get(r["reason"], 0) + 1
            st = {
                "fixes": len(rs), "ok": len(ok), "suspect": sum(1 for r in rs if r["status"] == "suspect"),
                "failed": sum(1 for r in rs if r["status"] == "failed"),
                "failure_reasons": dict(sorted(fails.items(), key=lambda kv: -kv[1])),
                "error_3d_m": _stats(r["error_3d_m"] for r in ok),
                "error_2d_m": _stats(r["error_2d_m"] for r in ok),
                "error_z_m": _stats(abs(r["error_z_m"]) for r in ok),
                "yaw_error_deg": _stats(r["yaw_error_deg"] for r in ok),
                "residual_px": _stats(r["residual_px"] for r in ok),
                "time_per_fix_s": _stats(r["t_fix_s"] for r in rs),
                "id_accuracy": (sum(r["ids_correct"] for r in rs) / len(rs)) if rs else None,
                "fraction_3d_below_3cm": (sum(1 for r in ok if r["error_3d_m"] < 0.03) / len(rs)) if rs else None,
            }
            # Per-height tables for grid experiments; a sweep reports per swept value instead.
            heights = sorted({round(r["true_z_m"], 6) for r in rs}) if exp.sweep is None else []
            st["per_height"] = {f"{h:g}": {"error_3d_m": _stats(r["error_3d_m"] for r in ok
                                                                if round(r["true_z_m"], 6) == h),
                                           "error_2d_m": _stats(r["error_2d_m"] for r in ok
                                                                if round(r["true_z_m"], 6) == h)}
                                for h in heights}
            st["per_leds_in_view"] = _per_count(rs, "n_in_view")
            st["per_leds_detected"] = _per_count(rs, "n_detected")
            sc["solvers"][solver] = st
        out["scenarios"][run.name] = sc
    return out


def _per_count(rs: list, key: str) -> dict:
    """3-D error percentiles (m) of the ok fixes, and the status counts, per value of ``key`` (a count of LEDs)."""
    out = {}
    for n in sorted({r.get(key) for r in rs if r.get(key) is not None}):
        group = [r for r in rs if r.get(key) == n]
        e = np.asarray([r["error_3d_m"] for r in group if r["status"] == "ok"], float)
        pct = {f"p{q}": (float(np.percentile(e, q)) if e.size else None) for q in (50, 90, 95)}
        out[str(n)] = {"frames": len(group), "ok": int(e.size),
                       "suspect": sum(1 for r in group if r["status"] == "suspect"),
                       "failed": sum(1 for r in group if r["status"] == "failed"),
                       "error_3d_m": dict(pct, max=float(e.max()) if e.size else None),
                       "wrong_ok_over_10cm": int(np.count_nonzero(e > 0.10))}
    return out


def sweep_summary(exp: Experiment, rows: list) -> dict:
    """3-D error (m) per swept value: ``<scenario>.<solver>.<axis>.<value>`` -> statistics."""
    out = {}
    for run in exp.scenarios:
        axes_of = {i: (a, v) for i, (a, v, _) in enumerate(sweep_poses(exp.sweep, run.dataset.seed))}
        sc = {}
        for solver in run.solvers:
            rs = [r for r in rows if r["scenario"] == run.name and r["solver"] == solver]
            per = {}
            for r in rs:
                a, v = axes_of[r["pose_index"]]
                per.setdefault(a, {}).setdefault(f"{v:g}", []).append(r)
            sc[solver] = {a: {v: dict(_stats(r["error_3d_m"] for r in group if r["status"] == "ok"),
                                      failed=sum(1 for r in group if r["status"] != "ok"))
                              for v, group in vals.items()} for a, vals in per.items()}
        out[run.name] = sc
    return out


def error_budget(exp: Experiment, solver: str = "exact") -> dict:
    """Geometric error budget: each as-built error term alone, on the experiment's poses.

    The LED centres are projected exactly (cv2.projectPoints) from the perturbed
    rig and solved with the nominal map and intrinsics, so each term's effect is
    isolated from detection noise; the rendered scenarios give the end-to-end figures.
    """
    out = {}
    for run in exp.scenarios:
        pt = run.dataset.perturb
        if not pt.any:
            continue
        terms = {"all": pt}
        for f in dataclasses.fields(pt):
            if getattr(pt, f.name):
                terms[f.name] = Perturbation(**{f.name: getattr(pt, f.name)})
        res = {}
        for term, p in terms.items():
            ds = dataclasses.replace(run.dataset, perturb=p)
            errs = []
            scene = ds.scene
            for k in range(ds.n_poses):
                spec = pose_spec(ds, k)
                obs = []
                for led, nominal in zip(spec.leds, spec.map_leds):
                    if spec.camera.to_camera(np.asarray(led.position_m)[None], spec.pose)[0, 2] <= 0:
                        continue
                    uv = spec.camera.project(np.asarray(led.position_m)[None], spec.pose)[0]
                    obs.append((nominal.id, tuple(uv)))
                fix = solve_pose(obs, scene.led_map(), scene.camera, method=solver)
                if fix.ok:
                    errs.append(float(np.linalg.norm(np.asarray(fix.position_m) - spec.pose.position_m)))
            res[term] = {"spread": dataclasses.asdict(p), "error_3d_m": _stats(errs)}
        singles = {k: v for k, v in res.items() if k != "all" and v["error_3d_m"]["mean"] is not None}
        dominant = max(singles, key=lambda k: singles[k]["error_3d_m"]["mean"]) if singles else None
        out[run.name] = {"solver": solver, "terms": res, "dominant_term": dominant}
    return out


def _cm(v):
    return "-" if v is None else f"{100 * v:.2f}"


def summary_markdown(exp: Experiment, s: dict) -> str:
    lines = [f"# {exp.name}", "", exp.description or "", "",
             "Errors in cm (3-D and horizontal), yaw error in degrees, time per fix in ms "
             "(detection + classification + solve, one core of this machine).", ""]
    lines += ["| scenario | solver | fixes ok | 3-D mean | 3-D median | 3-D p90 | 3-D max | 2-D mean | 2-D max | "
              "yaw mean (deg) | yaw max (deg) | ID acc. | < 3 cm | ms/fix mean | ms/fix median |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, sc in s["scenarios"].items():
        for solver, st in sc["solvers"].items():
            e3, e2, y, t = st["error_3d_m"], st["error_2d_m"], st["yaw_error_deg"], st["time_per_fix_s"]
            lines.append(f"| {name} | {solver} | {st['ok']}/{st['fixes']} | {_cm(e3['mean'])} | {_cm(e3['median'])} | "
                         f"{_cm(e3['p90'])} | {_cm(e3['max'])} | {_cm(e2['mean'])} | {_cm(e2['max'])} | "
                         f"{_f(y['mean'], 3)} | {_f(y['max'], 3)} | {_pct(st['id_accuracy'])} | "
                         f"{_pct(st['fraction_3d_below_3cm'])} | {_f(t['mean'], 3, 1e3)} | {_f(t['median'], 3, 1e3)} |")
    p = s["paper"]
    lines += [f"| paper (Guan et al. 2019) | double-light | 384 | {_cm(p['mean_error_3d_m'])} | - | < 3 (90 %) | "
              f"{_cm(p['max_error_3d_m'])} | - | - | - | - | - | 90 % | {p['time_per_fix_s'] * 1e3:.2f} | - |", ""]
    for name, sc in s["scenarios"].items():
        for solver, st in sc["solvers"].items():
            lines += [f"## {name} / {solver}: statuses and 3-D error against the LEDs in view", "",
                      f"ok {st['ok']}, suspect {st.get('suspect', 0)}, failed {st['failed']} of {st['fixes']}.", "",
                      "| LEDs in view | frames | ok | suspect | failed | 3-D p50 (cm) | p90 | p95 | max | ok > 10 cm |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for n, g in st.get("per_leds_in_view", {}).items():
                lines.append(_count_row(n, g))
            lines += ["", f"Against the LEDs detected ({name} / {solver}):", "",
                      "| LEDs detected | frames | ok | suspect | failed | 3-D p50 (cm) | p90 | p95 | max | ok > 10 cm |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for n, g in st.get("per_leds_detected", {}).items():
                lines.append(_count_row(n, g))
            lines.append("")
    for name, sc in s["scenarios"].items():
        for solver, st in sc["solvers"].items():
            if not st["per_height"] or len(st["per_height"]) > 20:
                continue
            lines += [f"## {name} / {solver}: per camera height", "",
                      "| height (m) | 3-D mean | 3-D median | 3-D p90 | 3-D max | 2-D mean | 2-D median | 2-D p90 | 2-D max |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for h, hs in st["per_height"].items():
                a, b = hs["error_3d_m"], hs["error_2d_m"]
                lines.append(f"| {h} | {_cm(a['mean'])} | {_cm(a['median'])} | {_cm(a['p90'])} | {_cm(a['max'])} | "
                             f"{_cm(b['mean'])} | {_cm(b['median'])} | {_cm(b['p90'])} | {_cm(b['max'])} |")
            if st["failed"]:
                lines += ["", f"Failed fixes: {st['failed']}: " +
                          "; ".join(f"{n} x {r}" for r, n in st["failure_reasons"].items())]
            lines.append("")
    for name, sc in s.get("sweep", {}).items():
        for solver, axes in sc.items():
            for axis, vals in axes.items():
                lines += [f"## Sweep of {axis} ({name}, {solver})", "",
                          f"| {axis} | fixes ok | failed | 3-D median | 3-D p90 | 3-D max |", "|---|---|---|---|---|---|"]
                for v, st in vals.items():
                    lines.append(f"| {v} | {st['n']} | {st['failed']} | {_cm(st['median'])} | {_cm(st['p90'])} | "
                                 f"{_cm(st['max'])} |")
                lines.append("")
    if "error_budget" in s:
        for name, b in s["error_budget"].items():
            lines += [f"## Error budget ({name}, {b['solver']} solver, exact projections)", "",
                      "| term | spread (1 sigma) | 3-D mean | 3-D p90 | 3-D max |", "|---|---|---|---|---|"]
            for term, t in b["terms"].items():
                spread = ", ".join(f"{k}={v:g}" for k, v in t["spread"].items() if v)
                e = t["error_3d_m"]
                lines.append(f"| {term} | {spread} | {_cm(e['mean'])} | {_cm(e['p90'])} | {_cm(e['max'])} |")
            lines += ["", f"Dominant term: **{b['dominant_term']}**.", ""]
    return "\n".join(lines) + "\n"


def _count_row(n, g) -> str:
    e = g["error_3d_m"]
    return (f"| {n} | {g['frames']} | {g['ok']} | {g['suspect']} | {g['failed']} | {_cm(e['p50'])} | "
            f"{_cm(e['p90'])} | {_cm(e['p95'])} | {_cm(e['max'])} | {g['wrong_ok_over_10cm']} |")


def _f(v, nd, scale=1.0):
    return "-" if v is None else f"{v * scale:.{nd}f}"


def _pct(v):
    return "-" if v is None else f"{100 * v:.1f} %"


__all__ = ["load_experiment", "run_experiment", "summarize", "error_budget", "sweep_poses"]
