"""The ``vlp-sim`` command line.

Every user-facing failure (bad config, bad input image, missing file) is a
:class:`vlp_sim.config.VlpSimError`: it is printed as one line on stderr and
the command exits with status 2. Machine-read output (``locate``'s JSON) goes
to stdout alone.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .config import VlpSimError, parse_floats

# Options whose values may start with '-' (negative coordinates): argparse would
# take "-0.3,0.1,0,90" for an option, so such values are glued on as "--pose=...".
_SIGNED_VALUE_OPTIONS = {"--pose", "--tilt", "--gravity"}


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


def _existing_file(text: str, what: str) -> Path:
    p = Path(text)
    if not p.exists():
        raise VlpSimError(f"{what}: file not found: {text}")
    if not p.is_file():
        raise VlpSimError(f"{what}: not a file: {text}")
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


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The options every sharded run (dataset, experiment) takes: output, workers, scheduler."""
    p.add_argument("config", metavar="EXPERIMENT.toml")
    p.add_argument("--out", required=True, help="output folder (re-run the same command to resume)")
    p.add_argument("--workers", type=positive_int, help="local worker processes (default: config run.workers or 1)")
    p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT (default: config run.scheduler)")


def _out_dir(text: str) -> Path:
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise VlpSimError(f"--out: {text} exists and is not a folder")
    return p


# -- render ---------------------------------------------------------------------

def cmd_render(args) -> int:
    from .camera import Pose
    from .frame import FrameRenderer
    from .scene import load_scene

    scene = load_scene(_existing_file(args.scene, "--scene"))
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
    out = _out_dir(args.out)
    fr = FrameRenderer(scene)
    bases = fr.bases(pose, args.seed)
    frame = fr.frame(bases, args.seed, 0)
    paths = frame.save(out, exr=args.exr)
    vis = [led["id"] for led in frame.labels["leds"] if led["visible"]]
    print(f"wrote {', '.join(str(p) for p in paths.values())} (LEDs visible: {vis or 'none'})", file=sys.stderr)
    return 0


# -- main -----------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vlp-sim", description="Rolling-shutter VLP simulator and dataset generator")
    from . import __version__
    ap.add_argument("--version", action="version", version=f"vlp-sim {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("render", help="render one labelled frame")
    p.add_argument("--scene", required=True, help="scene file, e.g. scenes/paper_rig.toml")
    p.add_argument("--pose", help="camera pose X,Y,Z,YAW_DEG (m, deg); default: the scene's [camera.pose]")
    p.add_argument("--tilt", help="camera tilt ROLL_DEG,PITCH_DEG (deg)")
    p.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    p.add_argument("--exr", action="store_true", help="also write the linear frame as frame.exr")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_render)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return ap


_EXTRA_COMMANDS: list = []


def command(register):
    """Decorator: ``register(subparsers)`` adds a subcommand (used by other modules)."""
    _EXTRA_COMMANDS.append(register)
    return register


def _load_extra_commands() -> None:
    # Subcommands live next to the concept they run; importing registers them.
    import importlib

    for mod in ("dataset", "classification", "pipeline", "experiment"):
        try:
            importlib.import_module(f"vlp_sim.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"vlp_sim.{mod}":
                raise


def main(argv: list[str] | None = None) -> int:
    argv = _glue_signed_values(list(sys.argv[1:] if argv is None else argv))
    _load_extra_commands()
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



