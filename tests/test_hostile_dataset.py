"""Hostile dataset folders: `vlp-sim validate` finds every edit, extra or missing file, and never raises.

Issue 10 item 4: the config record against the card, every file under the root,
a digest of all manifests in the card (a frame edited together with its
manifest's SHA-256 is caught), damaged manifests listed as problems.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vlp_sim.cli import main
from vlp_sim.data.export import generate_dataset
from vlp_sim.data.validate import validate_dataset
from vlp_sim.io import json_bytes

from helpers import ROOT

SMOKE = ROOT / "experiments" / "smoke_dataset.toml"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("hostile_ds") / "ds"
    generate_dataset(SMOKE, out)
    assert validate_dataset(out) == []
    return out


@pytest.fixture
def copy(dataset, tmp_path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(dataset, d, symlinks=True)
    return d


def _edit_json(p: Path, fn) -> None:
    doc = json.loads(p.read_text())
    fn(doc)
    p.write_bytes(json_bytes(doc))


def _reseal_manifest(d: Path, shard: int, rel: str) -> None:
    """Edit a frame *and* its manifest entry consistently (what a careful forger would do)."""
    data = bytearray((d / rel).read_bytes())
    data[-20] ^= 0xFF
    (d / rel).write_bytes(bytes(data))
    mp = d / "shards" / f"{shard:05d}.json"
    _edit_json(mp, lambda m: m["files"].__setitem__(rel, {"sha256": hashlib.sha256(data).hexdigest(),
                                                           "size": len(data)}))


EDITS = {
    # name: (edit, words the problem list must contain)
    "config_source": (lambda d: _edit_json(d / "config.json", lambda c: c.__setitem__("source", "elsewhere.toml")),
                      "config.json: altered (SHA-256 differs from card.json)"),
    "config_body": (lambda d: _edit_json(d / "config.json", lambda c: c["config"].__setitem__("seed", 8)),
                    "config.json: altered (its config does not hash"),
    "config_digest": (lambda d: _edit_json(d / "config.json", lambda c: c.__setitem__("digest", "0" * 64)),
                      "digest differs from card.json"),
    "config_missing": (lambda d: (d / "config.json").unlink(), "config.json: missing"),
    "config_not_json": (lambda d: (d / "config.json").write_text("{"), "config.json: not valid JSON"),
    "extra_root": (lambda d: (d / "notes.txt").write_text("x"), "notes.txt: extra file"),
    "extra_labels": (lambda d: (d / "labels" / "extra.csv").write_text("x"), "labels/extra.csv: extra file"),
    "extra_frames": (lambda d: (d / "frames" / "999999.png").write_bytes(b"x"), "999999.png: extra file"),
    "extra_shard": (lambda d: shutil.copy(d / "shards/00000.json", d / "shards/00002.json"),
                    "shards/00002.json: extra file"),
    "extra_folder": (lambda d: (d / "frames" / "sub").mkdir(), "frames/sub: extra folder"),
    "extra_symlink": (lambda d: (d / "link").symlink_to("/dev/zero"), "link: extra file"),
    "missing_timing": (lambda d: (d / "timing.json").unlink(), "timing.json: missing"),
    "missing_coco": (lambda d: (d / "labels/coco.json").unlink(), "coco.json: missing"),
    "missing_manifest": (lambda d: (d / "shards/00001.json").unlink(), "00001.json: missing manifest"),
    "missing_frame": (lambda d: (d / "frames/000003.png").unlink(), "000003.png: missing"),
    "frame_and_manifest": (lambda d: _reseal_manifest(d, 0, "frames/000001.png"),
                           "manifests altered (their digest differs from card.json's)"),
    "frame_is_dev_zero": (lambda d: ((d / "frames/000002.png").unlink(),
                                     (d / "frames/000002.png").symlink_to("/dev/zero")),
                          "000002.png: not a regular file"),
    "frame_is_fifo": (lambda d: ((d / "frames/000002.json").unlink(), os.mkfifo(d / "frames/000002.json")),
                      "000002.json: not a regular file"),
    "table_edited": (lambda d: (d / "labels/frames.csv").write_text("frame\n"), "frames.csv: altered"),
    "card_integrity_removed": (lambda d: _edit_json(d / "card.json", lambda c: c.pop("integrity")),
                               "no integrity record"),
    "card_count_edited": (lambda d: _edit_json(d / "card.json", lambda c: c["counts"].__setitem__("frames", 9)),
                          "card.json: altered (its content does not hash to card_sha256)"),
    "card_whitespace": (lambda d: (d / "card.json").write_bytes((d / "card.json").read_bytes() + b" "),
                        "card.json: altered (not the bytes vlp_sim writes)"),
    # Damaged manifests: a problem each, never a traceback.
    "manifest_not_json": (lambda d: (d / "shards/00000.json").write_text("{not json"), "damaged manifest"),
    "manifest_list": (lambda d: (d / "shards/00000.json").write_text("[1, 2]"), "damaged manifest (not a JSON"),
    "manifest_files_list": (lambda d: _edit_json(d / "shards/00000.json", lambda m: m.__setitem__("files", [1])),
                            "files is not a table"),
    "manifest_entry_no_sha": (lambda d: _edit_json(d / "shards/00000.json",
                                                   lambda m: m["files"]["frames/000000.png"].pop("sha256")),
                              "entry of frames/000000.png lacks"),
    "manifest_size_string": (lambda d: _edit_json(d / "shards/00000.json",
                                                  lambda m: m["files"]["frames/000000.png"].__setitem__("size", "9")),
                             "lacks a SHA-256 and size"),
    "manifest_escapes_root": (lambda d: _edit_json(d / "shards/00000.json",
                                                   lambda m: m["files"].__setitem__("../../etc/passwd",
                                                                                    {"sha256": "0" * 64, "size": 1})),
                              "not a frames/NNNNNN.png|json|exr file"),
    "manifest_wrong_shard": (lambda d: _edit_json(d / "shards/00001.json", lambda m: m.__setitem__("shard", 0)),
                             "shard 0, expected 1"),
    "manifest_incomplete": (lambda d: _edit_json(d / "shards/00001.json", lambda m: m.__setitem__("complete", 1)),
                            "belongs to another config or is incomplete"),
    "manifest_deep": (lambda d: (d / "shards/00000.json").write_text("[" * 5000 + "]" * 5000), "nested more than"),
    "manifest_1e999": (lambda d: (d / "shards/00000.json").write_text('{"shard": 1e999}'), "out of range"),
    "manifest_rows_dict": (lambda d: _edit_json(d / "shards/00000.json", lambda m: m.__setitem__("frame_rows", {})),
                           "frame_rows is not a list"),
    # Damaged cards.
    "card_not_json": (lambda d: (d / "card.json").write_text("]"), "card.json: not valid JSON"),
    "card_list": (lambda d: (d / "card.json").write_text("[]"), "not a vlp_sim dataset card"),
    "card_shards_string": (lambda d: _edit_json(d / "card.json", lambda c: c["counts"].__setitem__("shards", "2")),
                           "counts.shards is '2'"),
    "card_shards_huge": (lambda d: _edit_json(d / "card.json", lambda c: c["counts"].__setitem__("shards", 10**12)),
                         "counts.shards"),
    "card_tables_escape": (lambda d: _edit_json(d / "card.json", lambda c: c["tables"].__setitem__(
        "../card.json", {"sha256": "0" * 64, "size": 1})), "lists table '../card.json'"),
    "card_counts_list": (lambda d: _edit_json(d / "card.json", lambda c: c.__setitem__("counts", [])),
                         "counts.shards is None"),
    "card_dev_zero": (lambda d: ((d / "card.json").unlink(), (d / "card.json").symlink_to("/dev/zero")),
                      "card.json: is a device"),
}


@pytest.mark.parametrize("name", EDITS)
def test_validate_finds_the_edit(copy, capsys, name):
    edit, words = EDITS[name]
    edit(copy)
    problems = validate_dataset(copy)
    assert problems, name
    assert all("\n" not in p for p in problems)
    assert any(words in p for p in problems), problems
    assert main(["validate", str(copy)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"problem(s) in {copy}" in err


def test_the_feature_cache_is_allowed(copy):
    (copy / "led_id_features.npz").write_bytes(b"cache")
    assert validate_dataset(copy) == []


def test_validate_of_non_datasets(tmp_path):
    assert validate_dataset(tmp_path / "nope") == [f"{tmp_path / 'nope'}: not a folder"]
    assert "card.json: missing" in validate_dataset(tmp_path)[0]
    with pytest.raises(TypeError, match="validate_dataset: path"):
        validate_dataset(None)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(st.data())
def test_property_any_single_byte_change_is_found(dataset, tmp_path_factory, data):
    """Flip, drop or append one byte of any file: validate reports it (timing.json's content is free)."""
    d = tmp_path_factory.mktemp("flip") / "d"
    shutil.copytree(dataset, d)
    files = sorted(p for p in d.rglob("*") if p.is_file() and p.name != "timing.json")
    p = data.draw(st.sampled_from(files))
    raw = bytearray(p.read_bytes())
    op = data.draw(st.sampled_from(["flip", "drop", "append"]))
    if op == "flip" and raw:
        k = data.draw(st.integers(0, len(raw) - 1))
        raw[k] ^= data.draw(st.integers(1, 255))
    elif op == "drop" and raw:
        del raw[data.draw(st.integers(0, len(raw) - 1))]
    else:
        raw += b" "
    p.write_bytes(bytes(raw))
    problems = validate_dataset(d)
    assert problems, (p, op)
    shutil.rmtree(d)
