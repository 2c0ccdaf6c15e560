"""Resumable output folders: shard manifests (the commit points), preparing a folder, running its shards.

A shard's files are written atomically, then its manifest (SHA-256 and size of
every file, plus the shard's table rows); a shard counts as done only when its
manifest exists, matches the config's digest and every file it lists is intact.
Re-running the same command therefore redoes only what a killed run lost.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from ..errors import VlpSimError
from ..io import atomic_write_bytes, json_bytes, remove_stale_temporaries
from ..progress import Progress
from .config import DatasetConfig
from .executor import run_tasks

__all__ = ["DATASET_SCHEMA", "sha256_hex", "shard_manifest_path", "shard_complete", "write_shard", "prepare_output",
           "execute_shards", "load_manifests"]

#: Version of the manifest and card layout.
DATASET_SCHEMA = 1

def sha256_hex(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def shard_manifest_path(out: Path, shard: int) -> Path:
    return out / "shards" / f"{shard:05d}.json"


def shard_complete(out: Path, shard: int, digest: str) -> bool:
    """True when the shard's manifest exists, matches the config and all its files are intact."""
    mp = shard_manifest_path(out, shard)
    try:
        m = json.loads(mp.read_text())
    except (OSError, ValueError):
        return False
    if m.get("config_digest") != digest or not m.get("complete"):
        return False
    for rel, info in m.get("files", {}).items():
        p = out / rel
        try:
            if p.stat().st_size != info["size"] or sha256_hex(p.read_bytes()) != info["sha256"]:
                return False
        except OSError:
            return False
    return True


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
            old = json.loads(cfg_path.read_text()).get("digest")
        except ValueError:
            old = None
        if old != digest:
            raise VlpSimError(f"{out} holds a {kind} made from another config (or a damaged config.json); "
                              "choose a new --out folder or delete it")
    elif out.exists() and any(out.iterdir()):
        raise VlpSimError(f"--out: {out} is not empty and holds no vlp_sim {kind}; choose a new folder")
    if out.exists():
        # A killed run may have left temporaries (never under a final name): drop them.
        remove_stale_temporaries(out)
    atomic_write_bytes(cfg_path, json_bytes({"kind": kind, "digest": digest, "config": cfg.resolved(),
                                             "source": str(cfg.path)}))
    return digest


def execute_shards(cfg: DatasetConfig, out: Path, fn, kind: str, workers: int, scheduler: str | None,
                   progress_unit: str = "frame") -> dict:
    """Run the incomplete shards of ``cfg`` into ``out``; return timing figures."""
    digest = prepare_output(out, cfg, kind)
    todo = [s for s in range(cfg.n_shards) if not shard_complete(out, s, digest)]
    done_frames = cfg.frames - sum(len(cfg.shard_frames(s)) for s in todo)
    t0 = time.perf_counter()
    variants = set()
    bar = Progress(cfg.frames, f"{kind} {cfg.name}", progress_unit, initial=done_frames)
    try:
        for result in run_tasks(fn, cfg, todo, workers, scheduler):
            variants.add(result.pop("variant", None))
            write_shard(out, result, digest)
            bar.update(len(cfg.shard_frames(result["shard"])))
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    rendered = cfg.frames - done_frames
    return {"wall_s": round(wall, 3), "frames_rendered": rendered, "frames_resumed": done_frames,
            "frames_per_s": round(rendered / wall, 3) if wall > 0 and rendered else None,
            "workers": workers, "scheduler": scheduler or "local", "shards_run": len(todo),
            "backend": sorted(v for v in variants if v)}


def load_manifests(out: Path, cfg: DatasetConfig) -> list:
    ms = []
    for s in range(cfg.n_shards):
        ms.append(json.loads(shard_manifest_path(out, s).read_text()))
    return ms
