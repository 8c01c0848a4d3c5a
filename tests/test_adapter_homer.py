"""HOMER / HOMER+ adapter: every real day script parses, .pt days load without torch, fixtures."""

from __future__ import annotations

import io
import json
import pickle
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from adapters.homer.adapter import SIM_EPOCH, hhmm
from adapters.homer.torch_zip import load_pt
from evoworld_build.config import ADAPTERS_DIR
from evoworld_build.errors import SourceFormatError
from evoworld_build.sources import ingest_source

FIXTURES = ADAPTERS_DIR / "homer" / "fixtures" / "root"
PLUS_PT = "HOMER_PLUS/HouseholdA/processed_seqLM_coarse/train/000.pt"
HOMER_PT = "SpatioTemporalObjectTracking/data/HOMER/household2/processed/train/010.pt"


@pytest.fixture(scope="module")
def homer_root(sources_root: Path) -> Path:
    return sources_root / "homer"


@pytest.fixture(scope="module")
def real(homer_root: Path):
    return ingest_source("homer", homer_root)


def _rows(result, **where) -> list[dict]:
    return [r for r in result.table.to_pylist() if all(r[k] == v for k, v in where.items())]


def test_scripts_parse_for_every_household(real, homer_root):
    scripts = sorted(homer_root.glob("HOMER_PLUS/Household*/scripts_*/*.txt"))
    assert {p.parts[-3] for p in scripts} == {"HouseholdA", "HouseholdB", "HouseholdC"}
    assert real.quarantine.total == 0
    for path in scripts:
        rel = path.relative_to(homer_root).as_posix()
        lines = path.read_text().split("\n")
        header = lines[:lines.index("")]
        actions = [ln for ln in lines if ln.startswith("[")]
        acts = _rows(real, prov_file=rel, event_kind="activity")
        assert [a["activity_raw"] for a in acts] == [h.split(" (")[0] for h in header]  # repeats kept
        assert len(_rows(real, prov_file=rel, event_kind="object_interaction")) == len(actions)
    a000 = "HOMER_PLUS/HouseholdA/scripts_train/000.txt"
    assert len(_rows(real, prov_file=a000, event_kind="object_interaction")) == 642
    assert len(_rows(real, prov_file=a000, event_kind="object_state")) == 98


def test_time_and_marker_on_one_line_keeps_the_action_time(real):
    b = next(r for r in _rows(real, prov_file="HOMER_PLUS/HouseholdB/scripts_train/000.txt") if r["prov_index"] == 1665)
    assert b["verb"] == "open" and b["object_raw"] == "cupboard"
    assert (b["t_start"] - SIM_EPOCH).total_seconds() / 60 == pytest.approx(1040.9999999999982)
    c = next(r for r in _rows(real, prov_file="HOMER_PLUS/HouseholdC/scripts_train/000.txt") if r["prov_index"] == 284)
    assert (c["t_start"] - SIM_EPOCH).total_seconds() / 60 == pytest.approx(423.0000000000003)


def test_converted_teleports_keyed_by_dataset_household_id(real):
    d0 = _rows(real, prov_file="HOMER_PLUS/HouseholdA/converted_scripts_train/000.json")
    d1 = _rows(real, prov_file="HOMER_PLUS/HouseholdA/converted_scripts_train/001.json")
    assert (len(d0), len(d1)) == (105, 96)
    first = d0[0]
    assert first["object_instance"] == "homer_plus/HouseholdA/1203" and first["object_raw"] == "tooth_paste"
    assert (first["from_state"], first["to_state"]) == ("toothbrush_holder", "toothbrush")  # initial parent from .pt
    assert {r["measurement"] for r in real.table.to_pylist()} == {"simulated"}
    assert {r["time_basis"] for r in real.table.to_pylist()} == {"simulated"}
    # days with a converted script take their moves from it, not from the script's graph changes
    assert _rows(real, prov_file="HOMER_PLUS/HouseholdA/scripts_train/000.txt", event_kind="object_move") == []
    assert len(_rows(real, prov_file="HOMER_PLUS/HouseholdB/scripts_train/000.txt", event_kind="object_move")) > 0


def test_processed_days_load_without_torch(homer_root, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # importing torch would now fail
    plus = load_pt(homer_root / PLUS_PT)
    assert plus["edges"].shape == (109, 93, 93) and plus["edges"].dtype == np.float32
    assert np.allclose(plus["edges"].sum(-1), 1.0)
    parents = plus["edges"].argmax(-1)
    assert int((parents[1:] != parents[:-1]).sum()) == 68
    assert plus["times"][0] == 360 and plus["times"][-1] == 1440 and plus["activity"].dtype == np.int64
    homer = load_pt(homer_root / HOMER_PT)
    assert len(homer) == 99 and homer[0]["edges"].shape == (108, 108)
    assert all(np.array_equal(homer[k]["prev_edges"], homer[k - 1]["edges"]) for k in range(1, 99))


def test_terminal_states_from_processed_days(real):
    term = _rows(real, prov_file=PLUS_PT, verb="day_terminal")
    assert len(term) == 61  # the movable objects of common_data
    assert sum(r["from_state"] != r["to_state"] for r in term) == 6  # by class (9 by node id)
    homer = _rows(real, prov_file=HOMER_PT)
    assert len([r for r in homer if r["event_kind"] == "object_move"]) == 8
    assert all(r["object_instance"].startswith("homer/household2/") for r in homer)


def test_torch_reader_refuses_other_globals(tmp_path):
    class Evil:
        def __reduce__(self):
            import os
            return (os.system, ("echo pwned",))

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps(Evil()))
    path = tmp_path / "evil.pt"
    path.write_bytes(buf.getvalue())
    with pytest.raises(SourceFormatError, match="system"):
        load_pt(path)
    (tmp_path / "plain.pt").write_bytes(b"not a zip")
    with pytest.raises(SourceFormatError, match="not a torch zip archive"):
        load_pt(tmp_path / "plain.pt")


def test_fixture_script_and_routine():
    res = ingest_source("homer", FIXTURES)
    assert res.quarantine.counts == {"header line is not '<activity> (HH:MM - HH:MM)'": 1,
                                     "line matches no day-script grammar rule": 2,
                                     "action without a time line": 1}
    assert res.quarantine.first_locations["action without a time line"] == [
        "HOMER_PLUS/HouseholdZ/scripts_train/001.txt:25"]
    script = _rows(res, prov_file="HOMER_PLUS/HouseholdZ/scripts_train/001.txt")
    sleep = next(r for r in script if r["activity_raw"] == "sleep")
    assert sleep["duration_s"] == (hhmm("03:02", True) - hhmm("23:02")) * 60 == 4 * 3600
    move = next(r for r in script if r["event_kind"] == "object_move")
    assert (move["from_state"], move["to_state"]) == ("bathroom_counter", "bathroom_cabinet")
    routine = _rows(res, prov_file="HOMER_PLUS/HouseholdZ/routines_train/000.json")
    moves = [(r["from_state"], r["to_state"]) for r in routine if r["event_kind"] == "object_move"]
    # tooth_paste ON counter (and INSIDE bathroom: the more specific parent wins) -> cabinet -> counter
    assert moves == [("bathroom_counter", "bathroom_cabinet"), ("bathroom_cabinet", "bathroom_counter")]
    assert [r["activity_raw"] for r in routine if r["event_kind"] == "activity"] == ["wake_up", "brushing_teeth"]


def test_converted_script_alone_supplies_states_and_schedule(homer_root, tmp_path):
    src = homer_root / "HOMER_PLUS/HouseholdA/converted_scripts_train/000.json"
    dst = tmp_path / "HOMER_PLUS/HouseholdA/converted_scripts_train/000.json"
    dst.parent.mkdir(parents=True)
    dst.write_bytes(src.read_bytes())
    res = ingest_source("homer", tmp_path)
    doc = json.loads(src.read_text())
    kinds = [r["event_kind"] for r in res.table.to_pylist()]
    assert kinds.count("object_move") == 105
    assert kinds.count("object_state") == sum(len(c) for c in doc["state_changes"] if c)
    assert kinds.count("activity") == len(doc["schedule"])
    assert res.quarantine.total == 0
