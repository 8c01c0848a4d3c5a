"""ParaHome adapter: real annotation vocabulary and intervals map to from/to states; fixtures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from adapters.parahome.adapter import ANNOT2ITEM, COLOR, INDEX, object_keys, parse_action
from evoworld_build.config import ADAPTERS_DIR
from evoworld_build.errors import SourceFormatError
from evoworld_build.sources import ingest_source

FIXTURES = ADAPTERS_DIR / "parahome" / "fixtures" / "root"


@pytest.fixture(scope="module")
def ph_root(sources_root: Path) -> Path:
    return sources_root / "parahome"


@pytest.fixture(scope="module")
def real(ph_root: Path):
    return ingest_source("parahome", ph_root)


def test_every_real_action_string_parses(ph_root):
    vocab = json.loads((ph_root / ANNOT2ITEM).read_text())
    assert len(vocab) == 123
    parsed = {text: parse_action(text) for text in vocab}
    assert [t for t, p in parsed.items() if p is None] == []
    # every object the template names is one annot2item lists for that string (placeholders aside)
    for text, p in parsed.items():
        named = set(p.objects) | {p.src, p.dst} - {None}
        listed = set(vocab[text]) | {"sth", "ingredients", "food", "laundry"}
        assert named <= listed | {"cabinet", "freezer"}, text


def test_templates_give_from_to_states():
    move = parse_action("Move cup and kettle from table to desk")
    assert (move.kind, move.objects, move.src, move.dst) == ("object_move", ("cup", "kettle"), "table", "desk")
    take = parse_action("Take out cutting board and knife from cabinet")
    assert (take.objects, take.src, take.dst) == (("cutting board", "knife"), "cabinet", None)
    put = parse_action("Put ingredients from cutting board to pot")
    assert (put.src, put.dst) == ("cutting board", "pot")
    assert parse_action("Open refrigerator").states == ("closed", "open")
    assert parse_action("Turn off gas stove").states == ("on", "off")
    assert parse_action("Throw away STH in trash can").dst == "trash can"
    assert parse_action("Dance on table") is None


def test_real_intervals_map_to_from_to(real):
    assert real.n_events == 1_415 and real.quarantine.total == 0
    rows = real.table.to_pylist()
    by_verb: dict[str, list[dict]] = {}
    for r in rows:
        by_verb.setdefault(r["verb"], []).append(r)
    assert {v: len(r) for v, r in by_verb.items()} == {
        "open": 400, "close": 398, "sit": 226, "get up": 184, "throw_away": 99, "take_out": 100, "put": 8}
    assert all((r["from_state"], r["to_state"]) == ("closed", "open") for r in by_verb["open"])
    assert all(r["from_state"] == "drawer" and r["to_state"] is None for r in by_verb["take_out"])
    assert all(r["to_state"] == "trash_can" for r in by_verb["throw_away"])
    # the index files 'Put salt in cabinet' under "throw away in trash": the text decides, not the group
    assert {r["to_state"] for r in by_verb["put"]} == {"cabinet"}
    first = rows[0]
    assert (first["session"], first["actor"], first["activity_raw"]) == ("s1", "p1", "Open microwave")
    assert first["duration_s"] == pytest.approx(90 / 30) and first["object_instance"] == "microwave"
    assert real.unmapped.to_dict() == {"objects": {"sth": 199}}
    assert INDEX in real.files


def test_object_key_aliases_are_real_keys(ph_root):
    keys = set(json.loads((ph_root / COLOR).read_text()))
    assert set(object_keys().values()) <= keys


def test_fixture_sequences_quarantine_and_displacement():
    res = ingest_source("parahome", FIXTURES)
    assert {r: n for r, n in res.quarantine.counts.items()} == {
        "action text matches no template": 1, "end_frame before start_frame": 1,
        "end_frame beyond the sequence length": 1, "interval key is not '<start_frame> <end_frame>'": 1}
    rows = res.table.to_pylist()
    move = next(r for r in rows if r["verb"] == "move")
    assert (move["from_state"], move["to_state"]) == ("table", "sink")
    assert move["displacement_m"] == pytest.approx(2.5)  # (1.5, 2.0) carried between frames 10 and 40
    assert move["duration_s"] == pytest.approx(1.0)
    assert [r["session"] for r in rows].count("s2") == 3  # README-tree spelling text_annotations.json
    assert INDEX not in res.files  # sequences present: the derived index is not read
    with pytest.raises(SourceFormatError, match="Dance on table"):  # the first bad interval
        ingest_source("parahome", FIXTURES, strict=True)
