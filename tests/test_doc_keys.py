"""docs/config_reference.md is generated from the parsers' getters and must match them."""
from __future__ import annotations

import vlp_sim.sim.scene as scene_module
from vlp_sim import doc_keys
from vlp_sim.config import KEY_LISTENERS

from helpers import ROOT

REFERENCE = ROOT / "docs" / "config_reference.md"


def test_committed_reference_is_current():
    fresh = doc_keys.render()
    assert REFERENCE.read_text() == fresh, (
        "docs/config_reference.md is stale: regenerate it with "
        "`python -m vlp_sim.doc_keys > docs/config_reference.md`")
    assert not KEY_LISTENERS  # the generator leaves no listener behind


def test_every_description_belongs_to_a_key_that_is_read():
    assert doc_keys.stale_descriptions() == []


def test_every_key_a_getter_reads_is_documented():
    """Each literal key of a getter call in the source was read by a run (so it has a row), or is listed
    among the keys no run reaches."""
    read = {(r.parser, r.key) for r in doc_keys.collect()}
    text = doc_keys.render()
    unreached = text.split("## Keys no shipped file or probe reaches")[1] if "## Keys no shipped" in text else ""
    for rel, fn, key, getter in doc_keys.source_keys():
        assert (fn, key) in read or f"| `{key}` | {getter} | `{fn}` ({rel}) |" in unreached, (fn, key)


def test_a_new_key_appears_without_work_beyond_the_getter(monkeypatch):
    """A parser that reads one more key (as another engineer would add one) shows up with its type,
    default, bounds and the getter's doc/units."""
    original = scene_module.parse_room

    def parse_room(sec):
        sec.number("glow_lm", 2.5, min=0.0, max_exclusive=True, max=1e4, doc="test-only key", units="lm")
        return original(sec)

    monkeypatch.setattr(scene_module, "parse_room", parse_room)
    text = doc_keys.render()
    row = next(line for line in text.splitlines() if line.startswith("| `glow_lm` |"))
    assert row.split(" | ")[1:6] == ["number", "lm", "`2.5`", ">= 0, < 10000", "test-only key"], row
    room = text.split("### `[room]`")[1].split("###")[0]
    assert "glow_lm" in room  # in the table it belongs to
