"""Datasets: smoke run, determinism across workers and Dask, kill + resume, validate, hostile configs."""
from __future__ import annotations

import csv
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vlp_sim.cli import main
from vlp_sim.errors import ConfigError
from vlp_sim.data.config import load_dataset_config
from vlp_sim.data.executor import loopback_cluster
from vlp_sim.data.export import generate_dataset
from vlp_sim.data.shards import shard_complete
from vlp_sim.data.validate import validate_dataset

from helpers import ROOT, SMOKE, tree_bytes

VLP = [sys.executable, "-m", "vlp_sim"]


def test_smoke_dataset_is_complete_and_self_describing(smoke_dataset):
    card = json.loads((smoke_dataset / "card.json").read_text())
    assert card["counts"]["frames"] == 8 and card["counts"]["shards"] == 2
    assert card["root_seed"] == 7 and {"vlp_sim", "mitsuba", "drjit"} <= set(card["versions"])
    assert "labels/leds.csv" in card["fields"] and card["fields"]["labels/leds.csv"]["u_px"] == "px"
    frames = list(csv.DictReader((smoke_dataset / "labels/frames.csv").open()))
    leds = list(csv.DictReader((smoke_dataset / "labels/leds.csv").open()))
    assert len(frames) == 8
    assert len(leds) == card["counts"]["led_observations"] == sum(int(f["n_visible"]) for f in frames)
    # Two frames per pose share the pose (bases reused) but not their noise or phase.
    assert frames[0]["x_m"] == frames[1]["x_m"] and frames[0]["exposure_s"] != frames[1]["exposure_s"]
    ids = {int(r["led_id"]) for r in leds}
    assert ids <= set(range(1, 13)) and len(ids) > 2  # random IDs from the 12-ID codebook
    for f in frames:
        lab = json.loads((smoke_dataset / f["file"].replace(".png", ".json")).read_text())
        assert lab["dataset"]["frame"] == int(f["frame"])
        assert lab["camera"]["width"] == 640
    coco = json.loads((smoke_dataset / "labels/coco.json").read_text())
    assert len(coco["annotations"]) == len(leds) and len(coco["images"]) == 8
    assert validate_dataset(smoke_dataset) == []


@pytest.mark.slow
def test_two_workers_give_identical_files(smoke_dataset, tmp_path):
    out = tmp_path / "w2"
    generate_dataset(SMOKE, out, workers=2)
    assert tree_bytes(out) == tree_bytes(smoke_dataset)
    t = json.loads((out / "timing.json").read_text())
    assert t["workers"] == 2 and t["frames_rendered"] == 8


def test_validate_catches_deleted_altered_and_extra_files(smoke_dataset, smoke_copy):
    d = smoke_copy
    (d / "frames/000003.png").unlink()
    data = bytearray((d / "frames/000005.png").read_bytes())
    data[len(data) // 2] ^= 0x01
    (d / "frames/000005.png").write_bytes(bytes(data))
    (d / "frames/999999.png").write_bytes(b"stray")
    problems = validate_dataset(d)
    text = "\n".join(problems)
    assert "000003.png: missing" in text
    assert "000005.png: altered" in text
    assert "999999.png: extra file" in text
    assert main(["validate", str(d)]) == 1
    assert main(["validate", str(smoke_dataset)]) == 0


def _config_variant(tmp_path: Path, **changes) -> Path:
    text = SMOKE.read_text()
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / "cfg.toml"
    p.write_text(text.replace('scene = "paper_rig"', f'scene = "{ROOT / "scenes" / "paper_rig.toml"}"'))
    return p


@pytest.mark.slow
def test_killed_run_resumes_to_identical_dataset(tmp_path):
    """SIGKILL at three different moments (right after a shard's commit, and twice at a
    random time inside the next render), then resume: identical to an uninterrupted run."""
    # Four shards of two frames.
    cfg = _config_variant(tmp_path, **{"shard_size = 4": "shard_size = 2"})
    ref = tmp_path / "ref"
    generate_dataset(cfg, ref)
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = VLP + ["dataset", str(cfg), "--out", str(out)]

    def run_and_kill(until, extra_delay_s=0.0):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 120
        while time.time() < deadline and not until():
            if proc.poll() is not None:
                return False  # finished before the kill: nothing left to interrupt
            time.sleep(0.02)
        time.sleep(extra_delay_s)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        return True

    assert run_and_kill(lambda: (out / "shards/00000.json").exists())
    assert not (out / "card.json").exists()
    assert validate_dataset(out)  # incomplete: validate says so
    # Damage a committed frame too: resume must redo that shard.
    digest = load_dataset_config(cfg).digest()
    assert shard_complete(out, 0, digest)
    (out / "frames/000000.png").write_bytes(b"half a png")
    assert not shard_complete(out, 0, digest)
    rng = random.Random(5)
    for _ in range(2):
        run_and_kill(lambda: (out / "config.json").exists(), extra_delay_s=rng.uniform(0.5, 3.0))
    # A killed writer's temporary, as SIGKILL mid-write leaves it: resume clears it.
    (out / "frames" / ".000002.png.k1ll3d.part").write_bytes(b"partial")
    # What the last run must redo: every shard not intact now (the killed runs resumed too).
    redo = [s for s in range(4) if not shard_complete(out, s, digest)]
    rc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    assert tree_bytes(out) == tree_bytes(ref)
    assert validate_dataset(out) == []
    timing = json.loads((out / "timing.json").read_text())
    assert timing["frames_rendered"] == 2 * len(redo) and timing["shards_run"] == len(redo)
    assert timing["frames_resumed"] == 8 - 2 * len(redo)


def test_resume_refuses_other_config(smoke_dataset, smoke_copy, tmp_path, capsys):
    d = smoke_copy
    cfg = _config_variant(tmp_path, **{"seed = 7": "seed = 8"})
    assert main(["dataset", str(cfg), "--out", str(d)]) == 2
    assert "another config" in capsys.readouterr().err
    assert tree_bytes(d) == tree_bytes(smoke_dataset)  # nothing damaged


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_dask_cluster_gives_identical_files(smoke_dataset, tmp_path):
    """A real scheduler and two workers on loopback (the `dask` command line)."""
    pytest.importorskip("distributed")
    with loopback_cluster(2) as addr:
        out = tmp_path / "dask"
        assert main(["dataset", str(SMOKE), "--out", str(out), "--scheduler", addr]) == 0
    assert tree_bytes(out) == tree_bytes(smoke_dataset)
    timing = json.loads((out / "timing.json").read_text())
    assert timing["scheduler"] == addr and timing["workers"] is None   # no local processes


#: experiments/hall_dataset.toml (the cluster benchmark's 400-luminaire hall) at a test's size:
#: 6 frames of 160 x 120 (f = 300 px: a few luminaires in view), 2 per pose, a shard per pose.
HALL_TINY = {"frames = 2000": "frames = 6", "frames_per_pose = 80": "frames_per_pose = 2",
             "shard_size = 80": "shard_size = 2", "[pose]": "[camera]\nwidth = 160\nheight = 120\n"
             "focal_length_px = 300.0\n\n[pose]"}


@pytest.mark.slow
def test_hall_through_a_dask_cluster_is_byte_identical_and_leaves_no_process(tmp_path):
    """The hall's 400-luminaire config through `dask scheduler` + two workers: the same bytes as
    one local worker, and no process (nannies' workers included) left after the block."""
    psutil = pytest.importorskip("psutil")
    pytest.importorskip("distributed")
    text = (ROOT / "experiments" / "hall_dataset.toml").read_text()
    for old, new in HALL_TINY.items():
        assert old in text
        text = text.replace(old, new)
    cfg = tmp_path / "hall_tiny.toml"
    cfg.write_text(text)
    generate_dataset(cfg, tmp_path / "local", workers=1)
    cluster = loopback_cluster(2, memory_limit="2GiB")
    with cluster as addr:
        procs = [psutil.Process(p.pid) for p in cluster.procs]
        procs += [c for p in procs for c in p.children(recursive=True)]   # nannies' worker processes
        assert len(procs) >= 5      # scheduler, two nannies, their two workers
        assert main(["dataset", str(cfg), "--out", str(tmp_path / "dask"), "--scheduler", addr]) == 0
    assert tree_bytes(tmp_path / "dask") == tree_bytes(tmp_path / "local")
    assert validate_dataset(tmp_path / "dask") == []
    assert json.loads((tmp_path / "local" / "card.json").read_text())["counts"]["led_observations"] > 0
    gone, alive = psutil.wait_procs(procs, timeout=5)
    assert alive == []


def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    port = _free_port()
    rc = main(["dataset", str(SMOKE), "--out", str(tmp_path / "x"), "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Dask scheduler" in err[0]


HOSTILE = [
    ("frames = 8", "frames = [8", "malformed TOML"),
    ("frames_per_pose = 2", "frames_per_pos = 2", "unknown key (did you mean 'frames_per_pose'?)"),
    ("frames = 8", "framess = 8", "framess: unknown key (did you mean 'frames'?)"),
    ("frames = 8", 'frames = "eight"', "frames: expected an integer"),
    ("frames = 8", "frames = -3", "frames: expected a value >= 1"),
    ("shard_size = 4", "shard_size = 3", "shard_size: must be a multiple of frames_per_pose"),
    ("z_m = [0.0, 0.3]", "z_m = [0.0, 2.5]", "pose.z_m: expected a value <="),
    ("x_m = [-0.05, 0.05]", "x_m = [0.05, -0.05]", "pose.x_m: expected [low, high]"),
    # User files are accepted anywhere; one that is not a scene still fails in one line.
    ('scene = "paper_rig"', 'scene = "/etc/passwd"', "malformed TOML"),
    ('scene = "paper_rig"', 'scene = "../no_such_rig.toml"', "scene: file not found"),
    ('scene = "paper_rig"', 'scene = "paper_rgi"', "did you mean 'paper_rig'"),
    ('codebook = "codebook_12"', 'codebook = "/etc/hostname"', "/etc/hostname"),
    ("exposure_s = [4.0e-5, 6.0e-5]", "exposure_s = [4.0e-5, nan]", "finite"),
    ('assign = "random"', 'assign = "randon"', "did you mean 'random'"),
]


@pytest.mark.parametrize("old,new,msg", HOSTILE)
def test_hostile_config_is_one_clear_line(tmp_path, capsys, old, new, msg):
    text = SMOKE.read_text()
    assert old in text
    cfg = tmp_path / "exp" / "bad.toml"
    cfg.parent.mkdir()
    cfg.write_text(text.replace(old, new))
    out = tmp_path / "out"
    rc = main(["dataset", str(cfg), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(cfg) in err[0] and msg in err[0], err[0]
    assert not out.exists()


def test_missing_config_file(tmp_path, capsys):
    assert main(["dataset", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_config_loader_property_never_crashes():
    """Random edits of a valid config give a config or a ConfigError, nothing else."""
    hyp = pytest.importorskip("hypothesis")
    from hypothesis import given, settings, strategies as st
    import tempfile

    base = SMOKE.read_text().splitlines()
    values = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
                       st.text(max_size=12), st.booleans(), st.lists(st.floats(-5, 5), max_size=4))

    def toml_value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, float):
            return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
        if isinstance(v, list):
            return "[" + ", ".join(repr(float(x)) for x in v) + "]"
        return str(v)

    editable = [i for i, line in enumerate(base) if " = " in line and not line.startswith("#")]

    @settings(max_examples=60, deadline=None)
    @given(st.sampled_from(editable), values)
    def check(i, v):
        lines = list(base)
        key = lines[i].split(" = ")[0]
        lines[i] = f"{key} = {toml_value(v)}"
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "c.toml"
            p.write_text("\n".join(lines).replace('scene = "paper_rig"', 'scene = "paper_rig"'))
            try:
                load_dataset_config(p)
            except ConfigError as exc:
                assert str(p) in str(exc) and "\n" not in str(exc)

    del hyp
    check()
