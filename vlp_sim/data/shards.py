"""Resumable output folders: shard manifests (the commit points), preparing a folder, running its shards.

A shard's files are written atomically, then its manifest (SHA-256 and size of
every file, plus the shard's table rows); a shard counts as done only when its
manifest exists, matches the config's digest and every file it lists is intact.
Re-running the same command therefore redoes only what a killed run lost.
"""
from __future__ import annotations

import hashlib
import os
import re
import stat
import time
from pathlib import Path

from ..errors import VlpSimError
from ..io import (MAX_IMAGE_BYTES, MAX_JSON_BYTES, atomic_write_bytes, json_bytes, make_folder, read_json,
                  remove_stale_temporaries, sha256_file)
from ..progress import Progress
from .config import DatasetConfig
from .executor import run_tasks

__all__ = ["DATASET_SCHEMA", "sha256_hex", "shard_manifest_path", "shard_complete", "write_shard", "prepare_output",
           "execute_shards", "load_manifests", "manifest_problems", "manifest_entry_ok", "file_problem", "dataset_integrity",
           "seal_card",
           "MAX_FILE_BYTES"]

#: Largest file a shard may hold (bytes): frames, labels, EXRs.
MAX_FILE_BYTES = MAX_IMAGE_BYTES
_SHARD_FILE = re.compile(r"frames/[0-9]{6,}\.(png|json|exr)")

#: Version of the manifest and card layout.
DATASET_SCHEMA = 1

def sha256_hex(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def shard_manifest_path(out: Path, shard: int) -> Path:
    return out / "shards" / f"{shard:05d}.json"


def manifest_problems(m, shard: int, digest: str | None) -> list[str]:
    """What is wrong with a parsed shard manifest (empty: well formed, of this config, complete).

    Checks types and keys, the shard number, the config digest, and that every
    listed file is a frame file (``frames/NNNNNN.png|json|exr``: no absolute path,
    no ``..``) with a hex SHA-256 and a size.
    """
    if not isinstance(m, dict):
        return ["damaged manifest (not a JSON object)"]
    out = []
    if m.get("shard") != shard:
        out.append(f"damaged manifest (shard {m.get('shard')!r}, expected {shard})")
    if m.get("config_digest") != digest or m.get("complete") is not True:
        out.append("belongs to another config or is incomplete")
    files = m.get("files")
    if not isinstance(files, dict):
        return out + ["damaged manifest (files is not a table)"]
    for rel, info in files.items():
        if not isinstance(rel, str) or not _SHARD_FILE.fullmatch(rel):
            out.append(f"damaged manifest (lists {rel!r}, not a frames/NNNNNN.png|json|exr file)")
        elif not manifest_entry_ok(rel, info):
            out.append(f"damaged manifest (entry of {rel} lacks a SHA-256 and size)")
    for key in ("frame_rows", "led_rows", "rows"):
        if key in m and not isinstance(m[key], list):
            out.append(f"damaged manifest ({key} is not a list)")
    return out


def manifest_entry_ok(rel, info) -> bool:
    """True for a well-formed manifest entry: a frame file's relative path and ``{"sha256", "size"}``."""
    return (isinstance(rel, str) and bool(_SHARD_FILE.fullmatch(rel)) and isinstance(info, dict)
            and isinstance(info.get("sha256"), str) and bool(re.fullmatch(r"[0-9a-f]{64}", info["sha256"]))
            and isinstance(info.get("size"), int) and not isinstance(info.get("size"), bool) and info["size"] >= 0)


def file_problem(path: Path, info: dict) -> str | None:
    """None when ``path`` is a regular file of the recorded size and SHA-256, else what differs."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if st.st_size != info["size"]:
        return "altered (size differs)"
    try:
        sha, _size = sha256_file(path, MAX_FILE_BYTES, "dataset file")
    except VlpSimError as exc:
        return f"cannot be read ({exc})"
    return None if sha == info["sha256"] else "altered"


def shard_complete(out: Path, shard: int, digest: str) -> bool:
    """True when the shard's manifest exists, matches the config and all its files are intact."""
    mp = shard_manifest_path(out, shard)
    try:
        m = read_json(mp, MAX_JSON_BYTES, "shard manifest")
    except VlpSimError:
        return False
    if manifest_problems(m, shard, digest):
        return False
    return all(file_problem(out / rel, info) is None for rel, info in m["files"].items())


def dataset_integrity(out: Path, n_shards: int) -> dict:
    """What the card records so that ``validate`` catches any edit: config.json's and all manifests' SHA-256.

    ``shard_manifests.sha256`` is the SHA-256 of the manifests' own SHA-256s (hex,
    one per line, in shard order): editing a frame together with its manifest's
    entry changes it.
    """
    cfg_sha, cfg_size = sha256_file(out / "config.json", MAX_JSON_BYTES, "config record")
    return {"config.json": {"sha256": cfg_sha, "size": cfg_size},
            "shard_manifests": {"count": n_shards, "sha256": manifests_digest(out, n_shards)}}


def seal_card(card: dict) -> dict:
    """``card`` with ``card_sha256``: the SHA-256 of its canonical JSON without that key.

    ``validate`` recomputes it, so an edited card (a count, a field, the integrity
    record itself) is caught; like every checksum here it catches edits and
    damage, not a forger who recomputes it.
    """
    body = {k: val for k, val in card.items() if k != "card_sha256"}
    return {**body, "card_sha256": hashlib.sha256(json_bytes(body)).hexdigest()}


def manifests_digest(out: Path, n_shards: int) -> str:
    """SHA-256 over the SHA-256s of ``shards/00000.json`` ... in order (see :func:`dataset_integrity`)."""
    h = hashlib.sha256()
    for s in range(n_shards):
        h.update(sha256_file(shard_manifest_path(out, s), MAX_JSON_BYTES, "shard manifest")[0].encode() + b"\n")
    return h.hexdigest()


def write_shard(out: Path, result: dict, digest: str, extra: dict | None = None) -> None:
    """Write a shard's files, then its manifest (last: the shard's commit point)."""
    files = {}
    for rel, data in sorted(result["files"].items()):
        atomic_write_bytes(out / rel, data)
        files[rel] = {"sha256": sha256_hex(data), "size": len(data)}
    manifest = {"schema": DATASET_SCHEMA, "shard": result["shard"], "config_digest": digest, "complete": True,
                "files": files, **{k: v for k, v in result.items() if k not in ("files", "shard")}}
    if extra:
        manifest.update(extra)
    atomic_write_bytes(shard_manifest_path(out, result["shard"]), json_bytes(manifest))


def prepare_output(out: Path, cfg: DatasetConfig, kind: str) -> str:
    """Create ``out`` (or check that it holds a run of the same config); return the digest."""
    digest = cfg.digest()
    cfg_path = out / "config.json"
    if out.exists() and not out.is_dir():
        raise VlpSimError(f"--out: {out} exists and is not a folder")
    if cfg_path.exists():
        try:
            old = read_json(cfg_path, MAX_JSON_BYTES, "config record")
            old = old.get("digest") if isinstance(old, dict) else None
        except VlpSimError:
            old = None
        if old != digest:
            raise VlpSimError(f"{out} holds a {kind} made from another config (or a damaged config.json); "
                              "choose a new --out folder or delete it")
    else:
        try:
            occupied = out.exists() and any(out.iterdir())
        except OSError as exc:
            raise VlpSimError(f"--out: {out} cannot be listed ({exc.strerror or exc})") from None
        if occupied:
            raise VlpSimError(f"--out: {out} is not empty and holds no vlp_sim {kind}; choose a new folder")
    make_folder(out, "--out")
    if not os.access(out, os.W_OK | os.X_OK):
        raise VlpSimError(f"--out: {out} is not writable")
    # A killed run may have left temporaries (never under a final name): drop them.
    remove_stale_temporaries(out)
    atomic_write_bytes(cfg_path, json_bytes({"kind": kind, "digest": digest, "config": cfg.resolved(),
                                             "source": str(cfg.path)}))
    return digest


def _committed_shards(out: Path) -> set:
    # One listing instead of one stat per shard: planning a million shards stays fast.
    try:
        names = os.listdir(out / "shards")
    except OSError:
        return set()
    return {int(n[:-5]) for n in names if n.endswith(".json") and n[:-5].isdigit()}


def execute_shards(cfg: DatasetConfig, out: Path, fn, kind: str, workers: int, scheduler: str | None,
                   progress_unit: str = "frame", scheduler_timeout_s: float | None = None) -> dict:
    """Run the incomplete shards of ``cfg`` into ``out``; return timing figures.

    ``scheduler_timeout_s`` bounds connecting to a Dask scheduler and its
    handshake (default :data:`vlp_sim.data.executor.SCHEDULER_TIMEOUT_S`).
    """
    digest = prepare_output(out, cfg, kind)
    committed = _committed_shards(out)
    todo = [s for s in range(cfg.n_shards) if s not in committed or not shard_complete(out, s, digest)]
    done_frames = cfg.frames - sum(len(cfg.shard_frames(s)) for s in todo)
    t0 = time.perf_counter()
    variants = set()
    bar = Progress(cfg.frames, f"{kind} {cfg.name}", progress_unit, initial=done_frames)
    try:
        for result in run_tasks(fn, cfg, todo, workers, scheduler, scheduler_timeout_s=scheduler_timeout_s):
            variants.add(result.pop("variant", None))
            write_shard(out, result, digest)
            bar.update(len(cfg.shard_frames(result["shard"])))
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    rendered = cfg.frames - done_frames
    return {"wall_s": round(wall, 3), "frames_rendered": rendered, "frames_resumed": done_frames,
            "frames_per_s": round(rendered / wall, 3) if wall > 0 and rendered else None,
            # On a cluster the scheduler's workers render, not local processes.
            "workers": None if scheduler else workers, "scheduler": scheduler or "local", "shards_run": len(todo),
            "backend": sorted(v for v in variants if v)}


def load_manifests(out: Path, cfg: DatasetConfig) -> list:
    """The shard manifests of a finished run, in shard order."""
    return [read_json(shard_manifest_path(out, s), MAX_JSON_BYTES, "shard manifest") for s in range(cfg.n_shards)]
