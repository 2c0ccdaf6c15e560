"""The ``vlp-sim`` command line: every subcommand, on top of the library.

Every user-facing failure (bad config, bad input image, missing file) is a
:class:`vlp_sim.errors.VlpSimError`: it is printed as one line on stderr and
the command exits with status 2. Machine-read output (``locate``'s JSON) goes
to stdout alone; progress and notes go to stderr: a bar on a terminal, a line
every 10 s with rate and ETA elsewhere (:mod:`vlp_sim.progress`).

Files are accepted as paths or, where vlp_sim ships one, by name
(``--scene paper_rig``; :mod:`vlp_sim.resources`). Heavy modules load inside
each command, so ``vlp-sim --help`` stays fast.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from .config import parse_floats
from .errors import VlpSimError

EXIT_CODES = """exit status:
  0  success
  1  the command ran but its result is negative (no fix; dataset has problems)
  2  bad input (config, file, image, option), printed as one line on stderr
  130  interrupted (Ctrl-C); files already written are complete"""

# Options whose values may start with '-' (negative coordinates): argparse would
# take "-0.3,0.1,0,90" for an option, so such values are glued on as "--pose=...".
_SIGNED_VALUE_OPTIONS = {"--pose", "--tilt", "--gravity", "--velocity", "--angular-velocity", "--near"}


def _glue_signed_values(argv: list[str]) -> list[str]:
    out = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in _SIGNED_VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") \
                and len(argv[i + 1]) > 1 and (argv[i + 1][1].isdigit() or argv[i + 1][1] == "."):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


# -- argument helpers -----------------------------------------------------------

def named_file(text: str, kind: str, what: str) -> Path:
    """A shipped file by name (``paper_rig``) or a path (:func:`vlp_sim.resources.resolve`)."""
    from .resources import resolve

    try:
        return resolve(kind, text)
    except VlpSimError as exc:
        raise VlpSimError(f"{what}: {exc}") from None


def out_dir(text: str) -> Path:
    """An output folder: created later; must not be an existing file nor lie under one."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise VlpSimError(f"--out: {text} exists and is not a folder")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise VlpSimError(f"--out: {text} lies under {parent}, which is not a folder")
            break
    return p


def positive_floats(text: str, what: str) -> list[float]:
    """A comma-separated list of one or more positive, finite numbers typed on the command line."""
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise VlpSimError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise VlpSimError(f"{what}: expected one or more positive numbers, got {text!r}")
    return vals


def seconds(text: str) -> float:
    """argparse type: a time limit in seconds, in (0, 3600]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not 0.0 < v <= 3600.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 3600] s, got {text}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def parse_shrinkage(text: str):
    """``--shrinkage``: "auto", "none" or a number in [0, 1]."""
    t = str(text).strip().lower()
    if t == "auto":
        return "auto"
    if t in ("none", "0", "off"):
        return None
    try:
        v = float(t)
    except ValueError:
        raise VlpSimError(f"--shrinkage must be auto, none or a number in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise VlpSimError(f"--shrinkage must be in [0, 1], got {v}")
    return v


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """The options every sharded run (dataset, experiment) takes: config, output, workers, scheduler."""
    p.add_argument("config", metavar="CONFIG",
                   help="config file (TOML), or the name of a shipped one (e.g. smoke_dataset)")
    p.add_argument("--out", required=True,
                   help="output folder, created (required; re-run the same command to resume)")
    p.add_argument("--workers", type=positive_int,
                   help="local worker processes (default: the config's run.workers, else 1)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="Dask scheduler to run on (default: the config's run.scheduler, else local)")
    p.add_argument("--scheduler-timeout", type=seconds, metavar="SECONDS",
                   help="limit on reaching the scheduler: connection, handshake and first worker, each "
                        "(s, in (0, 3600]; default 30)")


# -- commands -------------------------------------------------------------------

def cmd_render(args) -> int:
    from .io import make_folder
    from .sim.camera import Pose
    from .sim.frame import FrameRenderer
    from .sim.scene import load_scene

    scene = load_scene(named_file(args.scene, "scenes", "--scene"))
    if args.pose is not None:
        x, y, z, yaw = parse_floats(args.pose, [4], "--pose X,Y,Z,YAW_DEG")
        roll = pitch = 0.0
        if args.tilt is not None:
            roll, pitch = parse_floats(args.tilt, [2], "--tilt ROLL_DEG,PITCH_DEG")
            if abs(roll) >= 89 or abs(pitch) >= 89:
                raise VlpSimError("--tilt: roll and pitch must be within +-89 deg of level")
        pose = Pose.from_degrees(x, y, z, yaw, roll, pitch)
    else:
        if args.tilt is not None:
            raise VlpSimError("--tilt needs --pose")
        pose = scene.default_pose
    scene.check_pose(pose, "--pose")
    exposure = None
    if args.exposure is not None:
        exposure = parse_floats(args.exposure, [1], "--exposure SECONDS")[0]
        if not 1e-7 <= exposure <= 1.0:
            raise VlpSimError(f"--exposure must be between 1e-7 and 1 s, got {exposure:g} s")
    if args.velocity is not None or args.angular_velocity is not None:
        import dataclasses
        import math
        m = scene.camera.motion
        vel = m.velocity_m_s
        ang = m.angular_velocity_rad_s
        if args.velocity is not None:
            vel = tuple(parse_floats(args.velocity, [3], "--velocity VX,VY,VZ"))
            if max(abs(x) for x in vel) > 100:
                raise VlpSimError("--velocity: each component must be within +-100 m/s")
        if args.angular_velocity is not None:
            w = parse_floats(args.angular_velocity, [3], "--angular-velocity WX,WY,WZ_DEG_S")
            if max(abs(x) for x in w) > 3600:
                raise VlpSimError("--angular-velocity: each component must be within +-3600 deg/s")
            ang = tuple(math.radians(x) for x in w)
        scene = scene.replace(camera=scene.camera.replace(motion=dataclasses.replace(
            m, velocity_m_s=tuple(vel), angular_velocity_rad_s=tuple(ang))))
    if args.seed < 0 or args.seed >= 2 ** 64:
        raise VlpSimError(f"--seed must be an integer in [0, 2**64), got {args.seed}")
    out = out_dir(args.out)
    fr = FrameRenderer(scene)
    bases = fr.bases(pose, args.seed)
    frame = fr.frame(bases, args.seed, 0, exposure_s=exposure)
    make_folder(out, "--out")
    paths = frame.save(out, exr=args.exr)
    vis = [led["id"] for led in frame.labels["leds"] if led["visible"]]
    print(f"wrote {', '.join(str(p) for p in paths.values())} (LEDs visible: {vis or 'none'})", file=sys.stderr)
    return 0


def cmd_locate(args) -> int:
    from .io import read_image
    from .sim.scene import load_scene
    from .vlp.locate import FREQUENCY, check_image_size, locate_detailed

    scene = load_scene(named_file(args.scene, "scenes", "--scene"))
    if args.model == FREQUENCY:
        model = FREQUENCY
    else:
        model = named_file(args.model, "models", "--model") if args.model else None
    if not 0.0 < args.tolerance < 0.5:
        raise VlpSimError(f"--tolerance must be in (0, 0.5), got {args.tolerance}")
    img = read_image(args.image)
    check_image_size(img, scene.camera, args.image)
    gravity = tuple(parse_floats(args.gravity, [2], "--gravity ROLL_DEG,PITCH_DEG")) if args.gravity else None
    near = tuple(parse_floats(args.near, [2], "--near X,Y")) if args.near else None
    res = locate_detailed(img, scene, model, args.method, gravity, tolerance=args.tolerance, near_xy=near)
    fix = res.fix
    print(json.dumps(res.to_dict(), sort_keys=True))
    if fix.status == "suspect":
        print(f"vlp-sim locate: suspect fix: {fix.reason}", file=sys.stderr)
        return LOCATE_SUSPECT
    if not fix.ok:
        print(f"vlp-sim locate: no fix: {fix.reason}", file=sys.stderr)
    return 0 if fix.ok else 1


#: Exit status of ``vlp-sim locate`` for a pose that failed a plausibility gate ("suspect").
LOCATE_SUSPECT = 3


def cmd_calibrate_row_time(args) -> int:
    from .io import read_image
    from .vlp.row_time import calibration_periods, fit_row_time

    freqs = positive_floats(args.frequencies, "--frequencies F1,F2,... (Hz)")
    lo, hi = parse_floats(args.row_time_range, [2], "--row-time-range LOW_S,HIGH_S")
    cam = None
    if args.camera:
        from .sim.camera_file import load_camera_file

        cam = load_camera_file(named_file(args.camera, "cameras", "--camera")).camera
    axis = args.rolling_axis or (cam.rolling_axis if cam is not None else "auto")
    periods, axes = [], {}
    for path in args.photos:
        img = read_image(path)
        if cam is not None:
            from .vlp.locate import check_image_size

            check_image_size(img, cam, path)
        p, used = calibration_periods(img, axis, meta={"photo": Path(path).name})
        periods += p
        axes[Path(path).name] = used
    fit = fit_row_time(periods, freqs, row_time_range_s=(lo, hi), tolerance=args.tolerance)
    out = fit.to_dict()
    out.update({"photos": [Path(p).name for p in args.photos], "rolling_axis": axes,
                "frequencies_hz": sorted(set(freqs)), "leds_with_period": len(periods)})
    if cam is not None:
        out["camera_row_time_s"] = cam.row_time_s
        out["deviation_from_camera_rel"] = (fit.row_time_s / cam.row_time_s - 1.0) if fit.ok else None
    print(json.dumps(out, sort_keys=True))
    if not fit.ok:
        print(f"vlp-sim calibrate-row-time: no estimate: {fit.reason}", file=sys.stderr)
    return 0 if fit.ok else 1


def _scheduler(args, configured: str | None) -> str | None:
    """The scheduler address to use (option, else config), checked before any work starts."""
    from .data.executor import parse_scheduler_address

    addr = args.scheduler if args.scheduler is not None else configured
    if addr:
        parse_scheduler_address(addr)
    return addr


def cmd_dataset(args) -> int:
    from .data.config import load_dataset_config
    from .data.export import generate_dataset

    cfg = load_dataset_config(named_file(args.config, "experiments", "CONFIG"))
    card = generate_dataset(cfg, out_dir(args.out), args.workers, _scheduler(args, cfg.scheduler),
                            scheduler_timeout_s=args.scheduler_timeout)
    c = card["counts"]
    print(f"dataset {cfg.name}: {c['frames']} frames, {c['led_observations']} LED observations -> {args.out}",
          file=sys.stderr)
    return 0


def cmd_validate(args) -> int:
    from .data.validate import validate_dataset

    problems = validate_dataset(args.dataset)
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        print(f"vlp-sim validate: {len(problems)} problem(s) in {args.dataset}", file=sys.stderr)
        return 1
    print(f"{args.dataset}: valid", file=sys.stderr)
    return 0


def cmd_train(args) -> int:
    from .study.led_id import train_model

    shrinkage = parse_shrinkage(args.shrinkage)
    if not 0.0 <= args.min_confidence <= 1.0:
        raise VlpSimError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise VlpSimError(f"--out: {out} is a folder; give the model file's path (e.g. models/my_model.json)")
    t0 = time.perf_counter()
    clf, held = train_model(args.dataset, args.features, args.model, C=args.C, shrinkage=shrinkage,
                            test_fraction=args.test_fraction,
                            seed=args.seed, workers=args.workers, min_confidence=args.min_confidence)
    clf.info_["command"] = "vlp-sim train " + " ".join(
        [*(Path(d).name for d in args.dataset), f"--features {args.features}", f"--model {args.model}"]
        + ([f"--C {args.C}"] if args.model == "svm" else [f"--shrinkage {args.shrinkage}"])
        + ([f"--test-fraction {args.test_fraction}"] if args.test_fraction else []))
    clf.save(out)
    msg = (f"trained {args.model}/{args.features} on {clf.info_['train_samples']} LEDs "
           f"({clf.info_['train_poses']} poses, IDs {clf.classes_.tolist()}): "
           f"train accuracy {100 * clf.info_['train_accuracy']:.2f} %")
    if held is not None:
        msg += f", held-out poses {100 * held['accuracy']:.2f} % ({held['counts']['detected']} LEDs)"
    print(f"{msg}; {time.perf_counter() - t0:.1f} s -> {out}", file=sys.stderr)
    return 0


def cmd_evaluate_id(args) -> int:
    from .data.features import extract_features
    from .study.led_id import evaluate_model
    from .vlp.classifier import LedIdClassifier

    clf = LedIdClassifier.load(named_file(args.model, "models", "MODEL"))
    out = out_dir(args.out)
    table = extract_features(args.dataset, workers=args.workers)
    s = evaluate_model(clf, table, out, predictions=args.predictions)
    c = s["counts"]
    if s["ids_not_in_model"]:
        print(f"note: IDs {s['ids_not_in_model']} of the dataset are not in the model", file=sys.stderr)
    acc = s["accuracy"]
    print(f"{table.meta.get('dataset')}: accuracy {100 * acc:.2f} % on {c['detected']} detected LEDs "
          f"({s['errors']} errors; {c['missed']} of {c['labelled_leds']} labelled LEDs not detected, "
          f"{c['spurious_detections']} spurious detections) -> {out}" if acc is not None else
          f"{table.meta.get('dataset')}: no LED detected -> {out}", file=sys.stderr)
    return 0


def cmd_experiment(args) -> int:
    from .study.experiment import load_experiment, run_experiment, summary_markdown
    from .study.real_photos import is_real_photos_config, load_real_photos, run_real_photos
    from .study.sim_vs_real import is_sim_vs_real_config, load_sim_vs_real, run_sim_vs_real

    path = named_file(args.config, "experiments", "CONFIG")
    if is_sim_vs_real_config(path):
        # Photos against their renders: one process, no cluster.
        if args.scheduler:
            raise VlpSimError("--scheduler: a sim_vs_real experiment runs in this process only")
        summary = run_sim_vs_real(load_sim_vs_real(path), out_dir(args.out))
        for name, qs in summary["scenes"].items():
            met = sum(1 for d in qs.values() if d["pass"])
            print(f"{summary['name']}: {name}: {met} of {len(qs)} quantities within "
                  f"{100 * summary['tolerance']:g} % of the photos -> {args.out}/summary.md")
        return 0
    if is_real_photos_config(path):
        # Real photos are read, not rendered: one process, no cluster.
        if args.scheduler:
            raise VlpSimError("--scheduler: a real_photos experiment runs in this process only")
        if args.workers:
            print("note: --workers is ignored: a real_photos experiment runs in this process", file=sys.stderr)
        summary = run_real_photos(load_real_photos(path), out_dir(args.out))
        t = summary["totals"]
        print(f"{summary['name']}: {t['photos']} photos, {t['leds_found']} of {t['leds_present']} LEDs found, "
              f"{t['ids_right']} IDs right, {t['ids_wrong']} wrong; {t['fixes_with_3_leds']} ok and "
              f"{t['suspect_with_3_leds']} suspect fixes of {t['photos_with_3_leds']} photos with 3+ LEDs "
              f"-> {args.out}/summary.md")
        return 0
    exp = load_experiment(path)
    sched = _scheduler(args, exp.scenarios[0].dataset.scheduler if exp.scenarios else None)
    summary = run_experiment(exp, out_dir(args.out), args.workers, sched,
                             scheduler_timeout_s=args.scheduler_timeout)
    print(summary_markdown(exp, summary).split("\n## ")[0])
    return 0


# -- parser ---------------------------------------------------------------------

def _sub(sub, name: str, help: str, example: str, func) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".",
                       epilog=f"example:\n  {example}\n\n{EXIT_CODES}",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``vlp-sim`` argument parser with every subcommand."""
    from .version import __version__

    ap = argparse.ArgumentParser(prog="vlp-sim", description="Rolling-shutter VLP simulator and dataset generator",
                                 epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"vlp-sim {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _sub(sub, "render", "render one labelled frame",
             "vlp-sim render --scene paper_rig --pose -0.3,0.1,0,90 --tilt 2,-1 --seed 3 --out out/frame1", cmd_render)
    p.add_argument("--scene", required=True,
                   help="scene file, or the name of a shipped scene, e.g. paper_rig (required)")
    p.add_argument("--pose", metavar="X,Y,Z,YAW_DEG",
                   help="camera position (m) and yaw (deg); default: the scene's [camera.pose]")
    p.add_argument("--tilt", metavar="ROLL_DEG,PITCH_DEG", help="camera roll and pitch (deg; default level)")
    p.add_argument("--seed", type=int, default=0,
                   help="root seed in [0, 2**64): the same seed gives the same bytes (default 0)")
    p.add_argument("--exposure", metavar="SECONDS",
                   help="exposure time (s, 1e-7 to 1; default the scene's camera.exposure_s); the signal scales "
                        "with it (the sensor is calibrated at sensor.reference_exposure_s)")
    p.add_argument("--velocity", metavar="VX,VY,VZ",
                   help="camera velocity during the frame (m/s, world frame; default the scene's camera.motion)")
    p.add_argument("--angular-velocity", metavar="WX,WY,WZ_DEG_S",
                   help="camera turn rate about its own X, Y, Z axes (deg/s; default the scene's camera.motion)")
    p.add_argument("--exr", action="store_true", help="also write the linear frame as frame.exr (default off)")
    p.add_argument("--out", required=True, help="output folder, created (required)")

    p = _sub(sub, "locate", "camera position and yaw from an image or a real photo (JSON on stdout)",
             "vlp-sim locate photo.jpg --scene luxapose_chandelier", cmd_locate)
    p.add_argument("image", metavar="IMAGE",
                   help="camera image at the camera's full size (PNG, JPEG, TIFF; grey or colour, 8 or 16 bit; "
                        "turned upright by its EXIF orientation)")
    p.add_argument("--scene", required=True,
                   help="scene with the LED map and camera: a file or a shipped name (required)")
    p.add_argument("--model",
                   help="LED-ID: 'frequency' (the physics decoder: stripe period and row time), or a model file "
                        "or shipped name (default: frequency when each codebook frequency appears once, else "
                        "models/<codebook>.json)")
    p.add_argument("--tolerance", type=float, default=0.03,
                   help="frequency decoder: largest relative offset from a codebook frequency that still "
                        "identifies an LED, in (0, 0.5) (default 0.03)")
    p.add_argument("--method", default="auto", choices=["auto", "exact", "paper", "pnp"],
                   help="pose solver: auto (PnP with 3+ LEDs, exact with 2), exact (two-LED closed form), "
                        "paper (Guan et al. Eqs. 1-12), pnp (OpenCV, 3+ LEDs) (default auto)")
    p.add_argument("--gravity", metavar="ROLL_DEG,PITCH_DEG", help="camera tilt from an IMU (deg; default none)")
    p.add_argument("--near", metavar="X,Y",
                   help="prior camera position (m), known to within half the ID reuse distance: chooses where a "
                        "building's repeated IDs were seen (default none: several placements give a suspect fix)")
    p.epilog += ("\n  3  locate only: a pose was found but failed a plausibility gate (\"status\": \"suspect\"; "
                 "the reason is on stderr and in the JSON)\n\n\"ok\" means every gate passed: drives inside the "
                 "codebook's acceptance region, camera in the room and below the lights, residual within its "
                 "chi-square bound (docs/design.md section 21).")

    p = _sub(sub, "calibrate-row-time", "estimate a camera's row time from photos of LEDs of known frequency "
             "(JSON on stdout)",
             "vlp-sim calibrate-row-time photo.jpg --frequencies 2000,3000,4000,5000 --camera lumia_1020",
             cmd_calibrate_row_time)
    p.add_argument("photos", nargs="+", metavar="PHOTO",
                   help="photo(s) of the same camera, pooled (JPEG, PNG, TIFF)")
    p.add_argument("--frequencies", required=True, metavar="F1,F2,...",
                   help="drive frequencies of the LEDs in view (Hz), in any order: which LED has which "
                        "need not be known (required)")
    p.add_argument("--camera", help="camera file or shipped name (e.g. lumia_1020): gives the readout direction, "
                        "checks the photo size and compares the estimate with its row time (default none)")
    p.add_argument("--rolling-axis", choices=["auto", "rows", "columns"],
                   help="readout direction (default: the camera's, else auto)")
    p.add_argument("--row-time-range", default="2e-6,1e-4", metavar="LOW_S,HIGH_S",
                   help="row times searched (s) (default 2e-6,1e-4)")
    p.add_argument("--tolerance", type=float, default=0.03,
                   help="relative offset within which a period matches a listed frequency (default 0.03)")

    p = _sub(sub, "dataset", "generate (or resume) a labelled dataset",
             "vlp-sim dataset experiments/smoke_dataset.toml --out out/smoke --workers 2", cmd_dataset)
    _add_run_options(p)

    p = _sub(sub, "validate", "check a dataset against its card and manifests",
             "vlp-sim validate out/smoke", cmd_validate)
    p.add_argument("dataset", metavar="DATASET", help="dataset folder written by `vlp-sim dataset`")

    from .vlp.features import FEATURE_KINDS

    p = _sub(sub, "train", "train an LED-ID classifier on one or more datasets",
             "vlp-sim train out/smoke --features extended --model lda --out out/model.json", cmd_train)
    p.add_argument("dataset", nargs="+", metavar="DATASET", help="dataset folder(s) from `vlp-sim dataset`")
    p.add_argument("--features", choices=FEATURE_KINDS, default="extended",
                   help="paper: area, bright stripes, duty; extended: + stripe period, radius etc.; "
                        "invariant: duty and period only (default extended)")
    p.add_argument("--model", choices=("lda", "svm"), default="lda",
                   help="lda (Fisher) or svm (linear) (default lda)")
    p.add_argument("--C", type=float, default=1.0, help="SVM regularisation, > 0 (default 1.0)")
    p.add_argument("--shrinkage", default="auto", metavar="auto|none|S",
                   help="LDA covariance shrinkage: auto (Ledoit-Wolf), none, or a number in [0, 1] (default auto)")
    p.add_argument("--test-fraction", type=float,
                   help="hold out this fraction of the poses, in (0, 1), and report on it (default none)")
    p.add_argument("--min-confidence", type=float, default=0.0,
                   help="train only on detections at least this confident, in [0, 1] (default 0: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split by pose and the SVM (default 0)")
    p.add_argument("--workers", type=positive_int, default=1, help="processes running the detector (default 1)")
    p.add_argument("--out", required=True, help="model file to write (JSON), e.g. out/model.json (required)")

    p = _sub(sub, "evaluate-id", "score an LED-ID model on a dataset",
             "vlp-sim evaluate-id out/model.json out/smoke --out out/eval", cmd_evaluate_id)
    p.add_argument("model", metavar="MODEL", help="model file from `vlp-sim train`, or a shipped model's name")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder from `vlp-sim dataset`")
    p.add_argument("--out", required=True,
                   help="folder for metrics.json, confusion.png, classification_report.txt, ... (required)")
    p.add_argument("--workers", type=positive_int, default=1, help="processes running the detector (default 1)")
    p.add_argument("--predictions", action=argparse.BooleanOptionalAction, default=True,
                   help="write predictions.csv, one row per detected LED (default on)")

    p = _sub(sub, "experiment", "run an experiment (render, locate, summarise, plot)",
             "vlp-sim experiment experiments/paper_double_led.toml --out out/paper_double_led --workers 2",
             cmd_experiment)
    _add_run_options(p)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run ``vlp-sim`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    argv = _glue_signed_values(list(sys.argv[1:] if argv is None else argv))
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except VlpSimError as exc:
        print(f"vlp-sim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A system refusal that no check above foresaw (a file vanishing mid-run,
        # a full disk in a library's own write): still one line, never a traceback.
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"vlp-sim {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"vlp-sim {args.command}: error: out of memory", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vlp-sim {args.command}: interrupted; files already written are complete", file=sys.stderr)
        return 130
