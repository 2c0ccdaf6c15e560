"""The ``vlp-sim`` command line: every subcommand, on top of the library.

Every user-facing failure (bad config, bad input image, missing file) is a
:class:`vlp_sim.errors.VlpSimError`: it is printed as one line on stderr and
the command exits with status 2. Machine-read output (``locate``'s JSON) goes
to stdout alone; progress and notes go to stderr.

Files are accepted as paths or, where vlp_sim ships one, by name
(``--scene paper_rig``; :mod:`vlp_sim.resources`). Heavy modules load inside
each command, so ``vlp-sim --help`` stays fast.
"""
from __future__ import annotations

import argparse
import json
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
_SIGNED_VALUE_OPTIONS = {"--pose", "--tilt", "--gravity", "--velocity", "--angular-velocity"}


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

def existing_file(text: str, what: str) -> Path:
    """A path given on the command line that must name an existing file."""
    p = Path(text)
    if not p.exists():
        raise VlpSimError(f"{what}: file not found: {text}")
    if not p.is_file():
        raise VlpSimError(f"{what}: not a file: {text}")
    return p


def named_file(text: str, kind: str, what: str) -> Path:
    """A shipped file by name (``paper_rig``) or a path (:func:`vlp_sim.resources.resolve`)."""
    from .resources import resolve

    try:
        return resolve(kind, text)
    except VlpSimError as exc:
        raise VlpSimError(f"{what}: {exc}") from None


def out_dir(text: str) -> Path:
    """An output folder: created later; must not be an existing file."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise VlpSimError(f"--out: {text} exists and is not a folder")
    return p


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
    p.add_argument("--out", required=True, help="output folder (re-run the same command to resume)")
    p.add_argument("--workers", type=positive_int,
                   help="local worker processes (default: the config's run.workers, else 1)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="Dask scheduler to run on (default: the config's run.scheduler, else local)")


# -- commands -------------------------------------------------------------------

def cmd_render(args) -> int:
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
    paths = frame.save(out, exr=args.exr)
    vis = [led["id"] for led in frame.labels["leds"] if led["visible"]]
    print(f"wrote {', '.join(str(p) for p in paths.values())} (LEDs visible: {vis or 'none'})", file=sys.stderr)
    return 0


def cmd_locate(args) -> int:
    from .io import read_image
    from .sim.scene import load_scene
    from .vlp.locate import locate_detailed

    scene = load_scene(named_file(args.scene, "scenes", "--scene"))
    model = named_file(args.model, "models", "--model") if args.model else None
    img = read_image(args.image)
    gravity = tuple(parse_floats(args.gravity, [2], "--gravity ROLL_DEG,PITCH_DEG")) if args.gravity else None
    res = locate_detailed(img, scene, model, args.method, gravity)
    fix = res.fix
    out = fix.to_dict()
    out.update({"leds_detected": len(res.detections), "time_s": round(res.t_total_s, 6)})
    if res.notes:
        out["notes"] = list(res.notes)
    print(json.dumps(out, sort_keys=True))
    if not fix.ok:
        print(f"vlp-sim locate: no fix: {fix.reason}", file=sys.stderr)
    return 0 if fix.ok else 1


def cmd_dataset(args) -> int:
    from .data.config import load_dataset_config
    from .data.export import generate_dataset

    cfg = load_dataset_config(named_file(args.config, "experiments", "CONFIG"))
    card = generate_dataset(cfg, out_dir(args.out), args.workers, args.scheduler)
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

    exp = load_experiment(named_file(args.config, "experiments", "CONFIG"))
    summary = run_experiment(exp, out_dir(args.out), args.workers, args.scheduler)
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
    from . import __version__

    ap = argparse.ArgumentParser(prog="vlp-sim", description="Rolling-shutter VLP simulator and dataset generator",
                                 epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"vlp-sim {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _sub(sub, "render", "render one labelled frame",
             "vlp-sim render --scene paper_rig --pose -0.3,0.1,0,90 --tilt 2,-1 --seed 3 --out out/frame1", cmd_render)
    p.add_argument("--scene", required=True, help="scene file, or the name of a shipped scene (e.g. paper_rig)")
    p.add_argument("--pose", metavar="X,Y,Z,YAW_DEG",
                   help="camera position (m) and yaw (deg); default: the scene's [camera.pose]")
    p.add_argument("--tilt", metavar="ROLL_DEG,PITCH_DEG", help="camera roll and pitch (deg; default level)")
    p.add_argument("--seed", type=int, default=0,
                   help="root seed in [0, 2**64): the same seed gives the same bytes (default 0)")
    p.add_argument("--exposure", metavar="SECONDS",
                   help="exposure time (s, 1e-7 to 1) instead of the scene's camera.exposure_s; the signal scales "
                        "with it (the sensor is calibrated at sensor.reference_exposure_s)")
    p.add_argument("--velocity", metavar="VX,VY,VZ",
                   help="camera velocity during the frame (m/s, world frame; default the scene's camera.motion)")
    p.add_argument("--angular-velocity", metavar="WX,WY,WZ_DEG_S",
                   help="camera turn rate about its own X, Y, Z axes (deg/s; default the scene's camera.motion)")
    p.add_argument("--exr", action="store_true", help="also write the linear frame as frame.exr (default off)")
    p.add_argument("--out", required=True, help="output folder (created)")

    p = _sub(sub, "locate", "camera position and yaw from an image (JSON on stdout)",
             "vlp-sim locate out/frame1/frame.png --scene paper_rig", cmd_locate)
    p.add_argument("image", metavar="IMAGE", help="camera image (PNG, JPEG, TIFF; grey or colour, 8 or 16 bit)")
    p.add_argument("--scene", required=True, help="scene with the LED map and camera: a file or a shipped name")
    p.add_argument("--model", help="LED-ID model file or shipped name (default: models/<codebook>.json)")
    p.add_argument("--method", default="auto", choices=["auto", "exact", "paper", "pnp"],
                   help="pose solver: auto (PnP with 3+ LEDs, exact with 2), exact (two-LED closed form), "
                        "paper (Guan et al. Eqs. 1-12), pnp (OpenCV, 3+ LEDs) (default auto)")
    p.add_argument("--gravity", metavar="ROLL_DEG,PITCH_DEG", help="camera tilt from an IMU (deg; default none)")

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
    p.add_argument("--out", required=True, help="model file to write (JSON), e.g. out/model.json")

    p = _sub(sub, "evaluate-id", "score an LED-ID model on a dataset",
             "vlp-sim evaluate-id out/model.json out/smoke --out out/eval", cmd_evaluate_id)
    p.add_argument("model", metavar="MODEL", help="model file from `vlp-sim train`, or a shipped model's name")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder from `vlp-sim dataset`")
    p.add_argument("--out", required=True, help="folder for metrics.json, confusion.png, ...")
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
    except KeyboardInterrupt:
        print(f"vlp-sim {args.command}: interrupted; files already written are complete", file=sys.stderr)
        return 130
