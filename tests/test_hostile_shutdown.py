"""Clean shutdown: after kill -9 or Ctrl-C of a run no worker survives its parent, and a rerun completes identically.

Issue 10 item 6. The runs render full-size (2048 x 1536) frames so that a pool
worker is busy for several seconds when its parent dies: a worker that did not
watch its parent would still be running when the assertions look.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vlp_sim.data.export import generate_dataset
from vlp_sim.data.validate import validate_dataset

from helpers import ROOT

SMOKE = ROOT / "experiments" / "smoke_dataset.toml"
VLP = [sys.executable, "-m", "vlp_sim"]

try:
    import psutil
except ImportError:  # pragma: no cover - psutil comes with distributed; /proc is the fallback
    psutil = None


def descendants(pid: int) -> set:
    """PIDs of every live process below ``pid``."""
    if psutil is not None:
        try:
            return {p.pid for p in psutil.Process(pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            return set()
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                parent[int(d.name)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.update(kids)
        todo += kids
    return out


def alive(pids: set) -> set:
    out = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as fh:
                state = fh.read().rsplit(")", 1)[1].split()[0]
            if state != "Z":
                out.add(p)
        except OSError:
            continue
    return out


def tree_bytes(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != "timing.json"}


@pytest.fixture(scope="module")
def big_config(tmp_path_factory) -> tuple:
    """32 full-size frames in four shards of eight poses, and the dataset they make (enough that a
    2-worker run lasts well past the interrupts below on a quiet machine: ~10 s)."""
    d = tmp_path_factory.mktemp("shutdown")
    text = SMOKE.read_text()
    for old, new in {"frames = 8": "frames = 32", "frames_per_pose = 2": "frames_per_pose = 1",
                     "shard_size = 4": "shard_size = 8", "width = 640": "width = 2048",
                     "height = 480": "height = 1536"}.items():
        assert old in text
        text = text.replace(old, new)
    cfg = d / "big.toml"
    cfg.write_text(text.replace('scene = "paper_rig"', f'scene = "{ROOT / "scenes" / "paper_rig.toml"}"'))
    ref = d / "ref"
    generate_dataset(cfg, ref)
    return cfg, ref


def _default_sigint() -> None:
    # As a command typed at a terminal has it: a test run in the background (``pytest &``,
    # nohup) ignores SIGINT, and an ignored signal is inherited across exec, so the command
    # would never see the Ctrl-C below.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(cfg: Path, out: Path, new_session: bool = False) -> subprocess.Popen:
    return subprocess.Popen(VLP + ["dataset", str(cfg), "--out", str(out), "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=new_session,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=_default_sigint)


def _wait_for_workers(proc: subprocess.Popen, n: int = 2, timeout_s: float = 120.0) -> set:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        kids = descendants(proc.pid)
        workers = [k for k in kids if "spawn_main" in _cmdline(k)]
        if len(workers) >= n:
            return kids
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"workers did not start (rc {proc.poll()})")


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _assert_no_survivor(pids: set, within_s: float = 5.0) -> None:
    deadline = time.monotonic() + within_s
    while alive(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = alive(pids)
    for p in left:           # do not leave them behind even when the assertion fails
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
    assert not left, f"processes outlived their parent: {[(p, _cmdline(p)[:80]) for p in left]}"


@pytest.mark.slow
def test_kill_9_at_random_moments_leaves_no_worker_and_resumes_identically(big_config, tmp_path):
    cfg, ref = big_config
    out = tmp_path / "killed"
    rng = random.Random(10)
    kills = 0
    for delay in (rng.uniform(0.5, 2.0), rng.uniform(2.0, 6.0), rng.uniform(0.0, 0.5)):
        proc = _start(cfg, out)
        kids = _wait_for_workers(proc)
        time.sleep(delay)
        kids |= descendants(proc.pid)
        if proc.poll() is not None:
            break    # finished before the kill
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills += 1
        _assert_no_survivor(kids)
        proc.stderr.close()
    assert kills >= 2
    r = subprocess.run(VLP + ["dataset", str(cfg), "--out", str(out), "--workers", "2"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert tree_bytes(out) == tree_bytes(ref)
    assert validate_dataset(out) == []


@pytest.mark.slow
def test_ctrl_c_stops_the_pool_at_once_and_resumes(big_config, tmp_path):
    cfg, ref = big_config
    out = tmp_path / "interrupted"
    proc = _start(cfg, out, new_session=True)
    kids = _wait_for_workers(proc)
    # Interrupt once the pool is rendering (its first frame is on disk), not after a fixed time:
    # a quiet machine could finish the whole run in a fixed wait.
    deadline = time.monotonic() + 120
    while not any(out.rglob("*.png")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    kids |= descendants(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)      # what a terminal's Ctrl-C does: the whole foreground group
    t0 = time.monotonic()
    rc = proc.wait(timeout=60)
    stopped_s = time.monotonic() - t0
    err = proc.stderr.read().decode()
    assert rc == 130, err
    assert err.strip().splitlines()[-1].endswith("interrupted; files already written are complete"), err
    assert "Traceback" not in err
    assert stopped_s < 10, stopped_s     # the workers are terminated, not waited for
    _assert_no_survivor(kids)
    r = subprocess.run(VLP + ["dataset", str(cfg), "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert tree_bytes(out) == tree_bytes(ref)
    assert not list(out.rglob("*.part"))
