"""Installs anywhere: the wheel, installed into a fresh environment, works from a user's own folder.

The wheel is built offline (``pip wheel --no-deps --no-build-isolation``, with the
test venv's setuptools) and installed with ``--no-deps`` into a new venv whose only
other entry on ``sys.path`` is this venv's site-packages (for numpy, Mitsuba and
friends, without downloading them again; a ``.pth`` line adds the folder without
running the editable install's import hook). Everything then runs from a folder
outside the checkout, so only what the wheel carries can be found.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from vlp_sim.config import load_toml

from helpers import ROOT

pytestmark = pytest.mark.slow

TINY = """schema = 1
kind = "dataset"
name = "{name}"
description = "a user's own config"
scene = "{scene}"
seed = 3
frames = 2
frames_per_pose = 2
shard_size = 2

[camera]
width = 320
height = 240

[leds]
codebook = "{codebook}"
assign = "random"

[pose]
x_m = [-0.05, 0.05]
y_m = [-0.05, 0.05]
z_m = [0.0, 0.3]

[render]
spp_led = 8
spp_background = 2
"""


def _run(cmd, cwd, env=None, timeout=600):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd}\nstdout: {r.stdout[-2000:]}\nstderr: {r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv folder, wheel path) of the wheel installed into a fresh venv."""
    try:
        import setuptools
    except ImportError:
        pytest.skip("setuptools (the test extra) is needed to build the wheel offline")
    if int(setuptools.__version__.split(".")[0]) < 77:
        pytest.skip(f"setuptools {setuptools.__version__} < 77 cannot build this pyproject offline")
    base = tmp_path_factory.mktemp("install")
    # Build from a copy of what a clone holds, so the build leaves nothing in the checkout.
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("vlp_sim", "scenes", "led_profiles", "cameras", "models", "experiments"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
          "-w", dist, src], cwd=base)
    wheel = next(dist.glob("vlp_sim-*.whl"))
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=base)
    py = venv / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=base)
                .stdout.strip())
    (site / "zz_test_venv_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", wheel], cwd=base)
    return venv, wheel


def test_wheel_carries_the_shipped_data_and_schemas(installed):
    _, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for rel in ("vlp_sim/shipped/scenes/paper_rig.toml", "vlp_sim/shipped/led_profiles/codebook_12.toml",
                "vlp_sim/shipped/models/paper_rig.json", "vlp_sim/shipped/experiments/smoke_dataset.toml",
                "vlp_sim/schemas/frame.schema.json", "vlp_sim/schemas/card.schema.json",
                "vlp_sim/schemas/model.schema.json", "vlp_sim/doc_keys.py"):
        assert rel in names, rel
    assert not any(n.startswith(("tests/", "results/", "scenes/")) for n in names)


def test_installed_package_works_from_a_users_folder(installed, tmp_path):
    venv, _ = installed
    exe = venv / "bin" / "vlp-sim"
    user = tmp_path / "user"
    user.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"

    # The installed package is the wheel's (not this checkout), its version is pyproject's and agrees
    # with the editable install running these tests.
    where = _run([venv / "bin" / "python", "-c", "import vlp_sim, vlp_sim.resources as r; "
                  "print(vlp_sim.__file__); print(vlp_sim.__version__); print(r.data_dir('scenes'))"],
                 cwd=user, env=env).stdout.split()
    assert str(venv) in where[0] and ROOT.as_posix() not in where[0]
    import vlp_sim
    assert where[1] == load_toml(ROOT / "pyproject.toml")["project"]["version"] == vlp_sim.__version__
    assert where[2].endswith("vlp_sim/shipped/scenes")
    assert _run([exe, "--version"], cwd=user, env=env).stdout.strip() == f"vlp-sim {where[1]}"

    # render and locate with the scene by name.
    _run([exe, "render", "--scene", "paper_rig", "--pose=-0.2,0.1,0.1,30", "--seed", "1", "--out", "frame"],
         cwd=user, env=env)
    fix = json.loads(_run([exe, "locate", "frame/frame.png", "--scene", "paper_rig"], cwd=user, env=env).stdout)
    assert fix["status"] == "ok" and abs(fix["position_m"][0] + 0.2) < 0.01, fix

    # A user's config in the user's folder: scene and codebook by shipped name ...
    (user / "by_name.toml").write_text(TINY.format(name="by_name", scene="paper_rig", codebook="codebook_12"))
    _run([exe, "dataset", "by_name.toml", "--out", "ds_name"], cwd=user, env=env)
    # ... and by relative path: a shipped scene copied out (it names its codebook by name, so it keeps
    # it) and a codebook copied next to the config.
    shipped = Path(where[2])
    (user / "rigs").mkdir()
    (user / "rigs" / "my_rig.toml").write_text((shipped / "paper_rig.toml").read_text())
    (user / "my_codes.toml").write_text((shipped.parent / "led_profiles" / "codebook_12.toml").read_text())
    (user / "by_path.toml").write_text(TINY.format(name="by_path", scene="rigs/my_rig.toml",
                                                   codebook="my_codes.toml"))
    _run([exe, "dataset", "by_path.toml", "--out", "ds_path"], cwd=user, env=env)
    for ds in ("ds_name", "ds_path"):
        _run([exe, "validate", ds], cwd=user, env=env)
        card = json.loads((user / ds / "card.json").read_text())
        assert card["counts"]["frames"] == 2 and card["description"] == "a user's own config"
        assert card["config"]["codebook"]["name"] == "codebook_12"
    # Same scene, codebook and seed, reached by name or by path: the same frames.
    assert (user / "ds_name" / "frames" / "000001.png").read_bytes() == \
        (user / "ds_path" / "frames" / "000001.png").read_bytes()

    # The key reference generated by the installed package is the committed one (its data is complete).
    ref = _run([venv / "bin" / "python", "-m", "vlp_sim.doc_keys"], cwd=user, env=env).stdout
    assert ref == (ROOT / "docs" / "config_reference.md").read_text()


def test_a_second_bootstrap_run_does_no_system_or_pip_work():
    """With the venv set up for this pyproject.toml, `bash bootstrap.sh test ...` runs neither apt-get nor pip."""
    import hashlib
    import re

    stamp = ROOT / ".venv" / ".vlp_sim_installed"
    want = hashlib.sha1((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if not stamp.is_file() or stamp.read_text().strip() != want:
        pytest.skip("the checkout's .venv was not set up by bootstrap.sh for this pyproject.toml")
    r = _run(["bash", "-x", ROOT / "bootstrap.sh", "test", "--version"], cwd=ROOT)
    trace = r.stderr
    assert "exec .venv/bin/python -m pytest --version" in trace, trace[-2000:]
    assert not re.search(r"^\++ (apt-get|\S*python\S* -m pip) ", trace, re.M), trace[-3000:]
