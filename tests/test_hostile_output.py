"""Hostile output places: a full disk (``ulimit -f``) and unwritable ``--out`` folders give one line, no partial file.

A write that fails removes its temporary; nothing appears under a final name
that is not complete, and the rerun (with room) completes the same dataset.
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from vlp_sim.cli import main
from vlp_sim.data.export import generate_dataset
from vlp_sim.data.validate import validate_dataset

from helpers import PAPER_SCENE, ROOT

SMOKE = ROOT / "experiments" / "smoke_dataset.toml"
VLP = [sys.executable, "-m", "vlp_sim"]


def _limit_file_size(nbytes: int):
    def pre():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return pre


def _assert_only_complete_files(out: Path) -> None:
    assert not [p for p in out.rglob("*") if p.name.endswith((".part", ".part.exr"))], "temporaries left"
    for p in out.rglob("*"):
        if p.suffix == ".json":
            json.loads(p.read_text())              # complete JSON
        elif p.suffix == ".png":
            assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None, p


@pytest.mark.slow
@pytest.mark.parametrize("limit", [2_000, 30_000])
def test_full_disk_during_a_dataset(tmp_path, limit):
    out = tmp_path / "ds"
    r = subprocess.run(VLP + ["dataset", str(SMOKE), "--out", str(out)], capture_output=True, text=True,
                       timeout=600, preexec_fn=_limit_file_size(limit))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and lines[-1].startswith("vlp-sim dataset: error: cannot write ")
    assert lines[-1].endswith("File too large")
    _assert_only_complete_files(out)
    assert not (out / "card.json").exists()
    # With room again, the same command completes the same dataset.
    r = subprocess.run(VLP + ["dataset", str(SMOKE), "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert validate_dataset(out) == []
    ref = tmp_path / "ref"
    generate_dataset(SMOKE, ref)
    same = {p.name for p in (out / "frames").iterdir()} == {p.name for p in (ref / "frames").iterdir()}
    assert same and all((out / "frames" / n).read_bytes() == (ref / "frames" / n).read_bytes()
                        for n in (p.name for p in (ref / "frames").iterdir()))


def test_full_disk_during_a_render(tmp_path):
    out = tmp_path / "frame"
    r = subprocess.run(VLP + ["render", "--scene", str(PAPER_SCENE), "--out", str(out)], capture_output=True,
                       text=True, timeout=600, preexec_fn=_limit_file_size(10_000))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].endswith("File too large")
    assert not (out / "frame.png").exists() and not (out / "labels.json").exists()
    _assert_only_complete_files(out)


def _out_cases(tmp_path: Path) -> dict:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {"existing_file": str(a_file), "under_a_file": str(a_file / "sub"), "in_proc": "/proc/vlp_sim_out",
            "name_too_long": str(tmp_path / ("n" * 300)), "dev_null": "/dev/null"}


def _commands(out: str, tmp_path: Path) -> dict:
    return {
        "render": ["render", "--scene", str(PAPER_SCENE), "--out", out],
        "dataset": ["dataset", str(SMOKE), "--out", out],
        "experiment": ["experiment", str(ROOT / "experiments" / "paper_double_led.toml"), "--out", out],
        "train": ["train", str(tmp_path), "--out", out],
        "evaluate-id": ["evaluate-id", str(ROOT / "models" / "paper_rig.json"), str(tmp_path), "--out", out],
    }


@pytest.mark.parametrize("case", ["existing_file", "under_a_file", "in_proc", "name_too_long", "dev_null"])
@pytest.mark.parametrize("command", ["render", "dataset", "experiment"])
def test_unwritable_out_is_one_line(tmp_path, capsys, case, command):
    out = _out_cases(tmp_path)[case]
    rc = main(_commands(out, tmp_path)[command])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"vlp-sim {command}: error: "), err[0]
    assert "Traceback" not in err[0]


@pytest.fixture(scope="module")
def smoke_ds(tmp_path_factory) -> Path:
    ds = tmp_path_factory.mktemp("out_smoke") / "ds"
    generate_dataset(SMOKE, ds)
    return ds


@pytest.mark.parametrize("case", ["under_a_file", "in_proc", "name_too_long"])
def test_unwritable_model_out_after_training(smoke_ds, tmp_path, capsys, case):
    """`train` fails on the output only after training: still one line, no partial model file."""
    ds = smoke_ds
    out = _out_cases(tmp_path)[case]
    rc = main(["train", str(ds), "--out", str(Path(out) / "model.json") if case != "name_too_long" else out])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("vlp-sim train: error: "), err
    assert not any(Path(tmp_path).rglob("*.part"))
