"""The command line a person uses: help for every option, progress off a terminal, the README's commands."""
from __future__ import annotations

import io
import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vlp_sim.cli import build_parser
from vlp_sim.progress import Progress

from helpers import ROOT


def _subparsers():
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command")
    return sub.choices


def test_every_option_has_help_with_its_default_and_each_command_an_example():
    for name, p in _subparsers().items():
        text = p.format_help()
        assert "example:\n  vlp-sim " + name in text, name
        assert "exit status:" in text and "130" in text, name
        for a in p._actions:
            if a.dest == "help":
                continue
            where = f"{name} {'/'.join(a.option_strings) or a.dest}"
            assert a.help, where
            if a.option_strings:
                if a.required:
                    assert "required" in a.help, where
                else:
                    assert "default" in a.help, where


def test_options_that_take_files_take_shipped_names(tmp_path, capsys):
    from vlp_sim.cli import main

    # --scene, CONFIG and MODEL by name: a bad name is named back with a did-you-mean.
    assert main(["render", "--scene", "paper_rgi", "--out", str(tmp_path / "o")]) == 2
    assert "did you mean 'paper_rig'" in capsys.readouterr().err
    assert main(["dataset", "smoke_datset", "--out", str(tmp_path / "o")]) == 2
    assert "did you mean 'smoke_dataset'" in capsys.readouterr().err
    assert main(["evaluate-id", "codebook12", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "did you mean 'codebook_12'" in capsys.readouterr().err
    assert main(["train", str(tmp_path), "--min-confidence", "2", "--out", str(tmp_path / "m.json")]) == 2
    assert "--min-confidence must be in [0, 1]" in capsys.readouterr().err


def test_progress_off_a_terminal_logs_rate_and_eta_at_an_interval(monkeypatch):
    monkeypatch.setenv("VLP_SIM_PROGRESS_S", "0.2")
    buf = io.StringIO()
    with Progress(10, "dataset demo", "frame", initial=2, stream=buf) as p:
        for _ in range(4):
            time.sleep(0.15)
            p.update(2)
    lines = buf.getvalue().splitlines()
    assert len(lines) >= 3, lines  # ~0.6 s at 0.2 s: periodic lines, then the closing one
    assert re.fullmatch(r"dataset demo: \d+/10 frames \(\d+ %\), [\d.]+ frame/s, ETA \d+s", lines[0]), lines[0]
    assert re.fullmatch(r"dataset demo: 10/10 frames, \d+s \([\d.]+ frame/s\)", lines[-1]), lines[-1]
    # A run that fails at once (or has nothing to do) writes nothing: its error stays the only line.
    buf = io.StringIO()
    Progress(10, "x", stream=buf).close()
    assert buf.getvalue() == ""


def test_progress_on_a_terminal_is_a_tqdm_bar():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    buf = Tty()
    with Progress(4, "features demo", stream=buf) as p:
        p.update(4)
    assert "features demo" in buf.getvalue() and "4/4" in buf.getvalue() and "it/s" not in buf.getvalue()


# ------------------------------------------------------------------------ the README's commands

#: Subcommands whose README examples finish in seconds (the others render hundreds of full frames).
SHORT = {"render", "locate", "dataset", "validate", "train", "evaluate-id"}


def readme_commands() -> list:
    """The README's ``.venv/bin/vlp-sim`` lines of short subcommands, in order, and its Python example."""
    text = (ROOT / "README.md").read_text()
    cmds = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith(".venv/bin/vlp-sim "):
                words = shlex.split(line)
                if words[1] in SHORT and "--scheduler" not in words:
                    cmds.append(line)
    python = re.findall(r"```python\n(.*?)```", text, re.S)
    return cmds, python


@pytest.mark.slow
def test_readme_commands_run_verbatim(tmp_path):
    """In a folder laid out like a fresh clone (the shipped folders, .venv), every short command the
    README shows runs as written, in order, and so does its Python example."""
    venv_bin = Path(sys.prefix) / "bin" / "vlp-sim"
    if not venv_bin.exists():
        pytest.skip(f"no vlp-sim console script in {venv_bin.parent} (run from the project's venv)")
    cmds, python = readme_commands()
    assert len(cmds) >= 7 and any(c.split()[1] == "train" for c in cmds), cmds
    for d in ("scenes", "led_profiles", "cameras", "models", "experiments"):
        (tmp_path / d).symlink_to(ROOT / d)
    (tmp_path / ".venv").symlink_to(Path(sys.prefix))
    env = dict(os.environ, VLP_SIM_PROGRESS_S="1")
    for cmd in cmds:
        r = subprocess.run(cmd, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{cmd}\n{r.stderr[-2000:]}"
        if " locate " in cmd:
            assert json.loads(r.stdout)["status"] == "ok", r.stdout
        if " dataset " in cmd:
            # Off a terminal: a progress line with rate and ETA, or at least the closing one.
            assert re.search(r"dataset smoke: \d+/8 frames", r.stderr), r.stderr
    assert (tmp_path / "out" / "eval" / "metrics.json").exists()
    for code in python:
        r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{code}\n{r.stderr[-2000:]}"
        assert r.stdout.startswith("ok "), r.stdout
