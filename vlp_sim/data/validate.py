"""``vlp-sim validate``: a dataset folder checked against its card, config record and shard manifests.

What is checked (docs/design.md section 15):

- ``card.json`` is a vlp_sim dataset card whose content hashes to its own
  ``card_sha256`` and whose bytes are the canonical JSON vlp_sim writes;
  ``config.json`` matches the card's
  config digest, its content hashes to that digest, and its bytes match the
  SHA-256 the card records;
- every shard manifest is well formed, of this config and complete; their
  SHA-256s together match the digest the card records (so a frame edited together
  with its manifest's entry is caught);
- every file a manifest lists is present, regular, of its size and SHA-256;
  every table the card lists likewise;
- every file under the dataset root is one of these (or the feature cache that
  ``vlp-sim train`` / ``evaluate-id`` write): extra files and folders are listed.

Damaged files give a problem each, never an exception.
"""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from ..errors import VlpSimError, one_line
from ..io import MAX_JSON_BYTES, json_bytes, read_bytes_limited, read_json, sha256_file
from .config import MAX_SHARDS
from .shards import file_problem, manifest_entry_ok, manifest_problems, seal_card, shard_manifest_path

__all__ = ["validate_dataset", "DERIVED_FILES"]

#: Files a dataset folder may gain after it is made (not covered by the card):
#: the LED-ID feature cache of :mod:`vlp_sim.data.features`, keyed by the card's SHA-256.
DERIVED_FILES = ("led_id_features.npz",)
_ROOT_FILES = ("card.json", "config.json", "timing.json")
_TABLE = re.compile(r"labels/[A-Za-z0-9_.-]+")


def _read(path: Path, what: str, problems: list):
    try:
        return read_json(path, MAX_JSON_BYTES, what)
    except VlpSimError as exc:
        problems.append(str(exc) if "not found" not in str(exc) else f"{path}: missing")
        return None


def validate_dataset(path: str | Path) -> list[str]:
    """Check a dataset folder; return the problems found, one line each (empty: valid).

    Parameters
    ----------
    path : str or Path
        A folder written by ``vlp-sim dataset``.
    """
    if not isinstance(path, (str, Path)):
        raise TypeError(f"validate_dataset: path must be a str or Path, got {type(path).__name__}")
    # (File names may hold line breaks: each problem is still one line.)
    return [one_line(p) for p in _problems(Path(path))]


def _problems(out: Path) -> list[str]:
    """:func:`validate_dataset`'s problems, as found."""
    if not out.is_dir():
        return [f"{out}: not a folder"]
    problems: list[str] = []
    card_path = out / "card.json"
    if not card_path.exists():
        return [f"{card_path}: missing (the run did not finish: run the same command again to resume)"]
    card = _read(card_path, "dataset card", problems)
    if card is None:
        return problems
    if not isinstance(card, dict) or card.get("kind") != "vlp_sim dataset":
        return problems + [f"{card_path}: not a vlp_sim dataset card"]
    if seal_card(card).get("card_sha256") != card.get("card_sha256"):
        problems.append(f"{card_path}: altered (its content does not hash to card_sha256)")
    else:
        try:
            if read_bytes_limited(card_path, MAX_JSON_BYTES, "dataset card") != json_bytes(card):
                problems.append(f"{card_path}: altered (not the bytes vlp_sim writes)")
        except VlpSimError as exc:
            problems.append(str(exc))
    counts = card.get("counts")
    n_shards = counts.get("shards") if isinstance(counts, dict) else None
    if isinstance(n_shards, bool) or not isinstance(n_shards, int) or not 0 <= n_shards <= MAX_SHARDS:
        return problems + [f"{card_path}: damaged card (counts.shards is {n_shards!r})"]
    digest = card.get("config_digest")
    if not isinstance(digest, str):
        problems.append(f"{card_path}: damaged card (no config_digest)")
    integrity = card.get("integrity")
    if not (isinstance(integrity, dict) and isinstance(integrity.get("config.json"), dict)
            and isinstance(integrity.get("shard_manifests"), dict)):
        problems.append(f"{card_path}: no integrity record (config.json and manifest digests); the card was "
                        "made by an older vlp_sim or edited")
        integrity = None

    # -- config record
    cfg_path = out / "config.json"
    cfg = _read(cfg_path, "config record", problems)
    if cfg is not None:
        if not isinstance(cfg, dict):
            problems.append(f"{cfg_path}: damaged (not a JSON object)")
        else:
            if cfg.get("digest") != digest:
                problems.append(f"{cfg_path}: digest differs from card.json's config_digest")
            try:
                body_digest = hashlib.sha256(json_bytes(cfg.get("config"))).hexdigest()
            except (TypeError, ValueError):
                body_digest = None
            if body_digest != digest:
                problems.append(f"{cfg_path}: altered (its config does not hash to the config digest)")
            elif cfg.get("config") != card.get("config"):
                problems.append(f"{cfg_path}: config differs from card.json's")
        if integrity is not None:
            rec = integrity["config.json"]
            try:
                sha, size = sha256_file(cfg_path, MAX_JSON_BYTES, "config record")
                if sha != rec.get("sha256") or size != rec.get("size"):
                    problems.append(f"{cfg_path}: altered (SHA-256 differs from card.json)")
            except VlpSimError as exc:
                problems.append(str(exc))

    # -- shard manifests and the files they list
    listed: set[str] = set()
    manifest_shas = []
    for s in range(n_shards):
        mp = shard_manifest_path(out, s)
        if not mp.exists():
            problems.append(f"{mp}: missing manifest")
            manifest_shas.append(None)
            continue
        try:
            manifest_shas.append(sha256_file(mp, MAX_JSON_BYTES, "shard manifest")[0])
            m = read_json(mp, MAX_JSON_BYTES, "shard manifest")
        except VlpSimError as exc:
            problems.append(f"{mp}: damaged manifest ({str(exc).removeprefix(str(mp) + ': ')})")
            continue
        mprob = manifest_problems(m, s, digest)
        problems += [f"{mp}: {p}" for p in mprob]
        files = m.get("files") if isinstance(m, dict) else None
        if not isinstance(files, dict):
            continue
        for rel, info in files.items():
            if not manifest_entry_ok(rel, info):
                continue
            listed.add(rel)
            why = file_problem(out / rel, info)
            if why is not None:
                problems.append(f"{out / rel}: {why}" + (f" (SHA-256 differs from {mp.name})" if why == "altered"
                                                          else ""))
    if integrity is not None and None not in manifest_shas:
        rec = integrity["shard_manifests"]
        h = hashlib.sha256(b"".join(x.encode() + b"\n" for x in manifest_shas)).hexdigest()
        if rec.get("count") != n_shards or rec.get("sha256") != h:
            problems.append(f"{out / 'shards'}: manifests altered (their digest differs from card.json's)")

    # -- tables
    tables = card.get("tables")
    if not isinstance(tables, dict):
        problems.append(f"{card_path}: damaged card (tables is not a table)")
        tables = {}
    for rel, info in tables.items():
        if not isinstance(rel, str) or not _TABLE.fullmatch(rel) or ".." in rel:
            problems.append(f"{card_path}: damaged card (lists table {rel!r})")
            continue
        if not (isinstance(info, dict) and isinstance(info.get("sha256"), str) and isinstance(info.get("size"), int)):
            problems.append(f"{card_path}: damaged card (entry of {rel})")
            continue
        listed.add(rel)
        why = file_problem(out / rel, info)
        if why is not None:
            problems.append(f"{out / rel}: {why}" + (" (SHA-256 differs from card.json)" if why == "altered" else ""))
    timing = out / "timing.json"
    if timing.exists() or timing.is_symlink():
        _read(timing, "timing record", problems)
    else:
        problems.append(f"{timing}: missing")

    # -- every file under the root
    expected = listed | set(_ROOT_FILES) | set(DERIVED_FILES) | {
        f"shards/{s:05d}.json" for s in range(n_shards)}
    expected_dirs = {"frames", "labels", "shards"}
    for dirpath, dirnames, filenames in os.walk(out):
        rel_dir = os.path.relpath(dirpath, out)
        rel_dir = "" if rel_dir == "." else rel_dir
        for d in sorted(dirnames):
            rel = f"{rel_dir}/{d}" if rel_dir else d
            if rel not in expected_dirs or os.path.islink(os.path.join(dirpath, d)):
                problems.append(f"{out / rel}: extra folder not in the dataset's layout")
        dirnames[:] = [d for d in dirnames if (f"{rel_dir}/{d}" if rel_dir else d) in expected_dirs
                       and not os.path.islink(os.path.join(dirpath, d))]
        for f in sorted(filenames):
            rel = f"{rel_dir}/{f}" if rel_dir else f
            if rel not in expected:
                where = "any manifest" if rel.startswith("frames/") else "card.json or a manifest"
                problems.append(f"{out / rel}: extra file not in {where}")
    return problems
