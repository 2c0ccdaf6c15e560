"""``vlp-sim validate``: a dataset folder checked against its card and shard manifests."""
from __future__ import annotations

import json
from pathlib import Path

from .shards import shard_manifest_path, sha256_hex

__all__ = ["validate_dataset"]

def validate_dataset(path: str | Path) -> list[str]:
    """Check a dataset folder against its manifests; return the problems found (empty: valid)."""
    out = Path(path)
    problems = []
    if not out.is_dir():
        return [f"{out}: not a folder"]
    try:
        card = json.loads((out / "card.json").read_text())
    except FileNotFoundError:
        return [f"{out}/card.json: missing (the run did not finish: run the same command again to resume)"]
    except ValueError as exc:
        return [f"{out}/card.json: not valid JSON ({exc})"]
    n_shards = card.get("counts", {}).get("shards", 0)
    digest = card.get("config_digest")
    listed = set()
    for s in range(n_shards):
        mp = shard_manifest_path(out, s)
        try:
            m = json.loads(mp.read_text())
        except FileNotFoundError:
            problems.append(f"{mp}: missing manifest")
            continue
        except ValueError:
            problems.append(f"{mp}: damaged manifest")
            continue
        if m.get("config_digest") != digest or not m.get("complete"):
            problems.append(f"{mp}: belongs to another config or is incomplete")
        for rel, info in m.get("files", {}).items():
            listed.add(rel)
            p = out / rel
            if not p.exists():
                problems.append(f"{p}: missing")
                continue
            data = p.read_bytes()
            if len(data) != info["size"] or sha256_hex(data) != info["sha256"]:
                problems.append(f"{p}: altered (SHA-256 differs from {mp.name})")
    for sub in ("frames",):
        d = out / sub
        if d.is_dir():
            for p in sorted(d.iterdir()):
                rel = f"{sub}/{p.name}"
                if rel not in listed:
                    problems.append(f"{p}: extra file not in any manifest")
    extra_manifests = sorted(p for p in (out / "shards").glob("*.json") if int(p.stem) >= n_shards) \
        if (out / "shards").is_dir() else []
    problems += [f"{p}: extra manifest" for p in extra_manifests]
    for rel, info in card.get("tables", {}).items():
        p = out / rel
        if not p.exists():
            problems.append(f"{p}: missing")
        elif sha256_hex(p.read_bytes()) != info["sha256"]:
            problems.append(f"{p}: altered (SHA-256 differs from card.json)")
    return problems
