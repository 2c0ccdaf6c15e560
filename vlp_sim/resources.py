"""Shipped data found by name, and user files found by path.

vlp_sim ships scenes, LED profiles (codebooks), camera descriptions, LED-ID
models and example experiment configs. In a source checkout they are the
top-level folders ``scenes/``, ``led_profiles/``, ``cameras/``, ``models/`` and
``experiments/``; a wheel carries the same files as package data under
``vlp_sim/shipped/<kind>/`` (``pyproject.toml`` maps the folders there). Either
way :func:`data_dir` finds them, so ``paper_rig`` means the same scene in a
checkout, an editable install and a ``pip install .`` run from any folder.

Wherever a config, the command line or the Python API takes a file, it takes
either a *name* (no path separator and no file suffix: ``paper_rig``), looked up
among the shipped files of that kind, or a *path* (``../my_rig.toml``,
``/data/rig.toml``), taken relative to the file that names it (or to the working
folder on the command line). :func:`resolve` is that one rule.
"""
from __future__ import annotations

import difflib
from pathlib import Path

from .errors import VlpSimError

#: Kinds of shipped data and the suffix of their files.
KINDS = {"scenes": ".toml", "led_profiles": ".toml", "cameras": ".toml", "models": ".json",
         "experiments": ".toml"}

_PACKAGE = Path(__file__).resolve().parent


def data_dir(kind: str) -> Path:
    """Folder of the shipped files of ``kind`` (one of :data:`KINDS`).

    Raises
    ------
    VlpSimError
        Unknown kind, or an installation that lacks its data.
    """
    if kind not in KINDS:
        raise VlpSimError(f"unknown kind of shipped data {kind!r} (known: {', '.join(KINDS)})")
    installed = _PACKAGE / "shipped" / kind
    if installed.is_dir():
        return installed
    # A source checkout (editable install or a run from the tree): the top-level folders.
    checkout = _PACKAGE.parent / kind
    if checkout.is_dir() and (_PACKAGE.parent / "pyproject.toml").is_file():
        return checkout
    raise VlpSimError(f"the shipped {kind} are missing from this installation ({installed}); reinstall vlp_sim")


def names(kind: str) -> list[str]:
    """Names of the shipped files of ``kind``, sorted."""
    suffix = KINDS[kind]
    try:
        return sorted(p.name[: -len(suffix)] for p in data_dir(kind).glob(f"*{suffix}") if p.is_file())
    except VlpSimError:
        return []


def is_name(text: str, kind: str) -> bool:
    """True when ``text`` names a shipped file rather than giving a path."""
    return "/" not in text and "\\" not in text and not text.endswith(KINDS[kind]) and text not in (".", "..")


def shipped(kind: str, name: str) -> Path:
    """Path of the shipped file ``name`` of ``kind``.

    Raises
    ------
    VlpSimError
        No such file, with the known names (and a did-you-mean when one is close).
    """
    p = data_dir(kind) / f"{name}{KINDS[kind]}"
    if not p.is_file():
        known = names(kind)
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(known) or 'none'})"
        raise VlpSimError(f"no shipped {kind[:-1].replace('_', ' ')} named {name!r}{hint}")
    return p


def resolve(kind: str, text: str, relative_to: str | Path | None = None) -> Path:
    """The file that ``text`` means: a shipped name, or a path.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    text : str
        A name (``paper_rig``) or a path (relative or absolute).
    relative_to : path, optional
        Folder a relative path is taken from (the folder of the file that names
        it); default the working folder.

    Returns
    -------
    Path
        An existing file (resolved, absolute).

    Raises
    ------
    VlpSimError
        Empty text, an unknown name, or a path that is missing or not a file.
    """
    if not isinstance(text, (str, Path)):
        raise VlpSimError(f"expected a name or a path of {kind}, got {type(text).__name__}")
    text = str(text)
    if not text.strip():
        raise VlpSimError(f"expected a name or a path of {kind}, got an empty string")
    if is_name(text, kind):
        return shipped(kind, text)
    p = Path(text).expanduser()
    if not p.is_absolute() and relative_to is not None:
        p = Path(relative_to) / p
    p = p.resolve()
    if not p.exists():
        raise VlpSimError(f"file not found: {p}")
    if not p.is_file():
        raise VlpSimError(f"not a file: {p}")
    return p


def schema(name: str) -> dict:
    """The JSON Schema ``vlp_sim/schemas/<name>.schema.json`` (``frame``, ``card`` or ``model``) as a dict.

    The schemas describe the files vlp_sim writes: frame labels, dataset cards and
    LED-ID model files; they ship with the package.
    """
    import json

    p = _PACKAGE / "schemas" / f"{name}.schema.json"
    if not p.is_file():
        known = sorted(q.name.split(".")[0] for q in (_PACKAGE / "schemas").glob("*.schema.json"))
        raise VlpSimError(f"no schema named {name!r} (known: {', '.join(known) or 'none'})")
    return json.loads(p.read_text())


__all__ = ["KINDS", "data_dir", "names", "is_name", "shipped", "resolve", "schema"]
