"""CASAS adapter: the real AL and CIL files, and the raw Aruba format on a fixture of its quirks."""

from __future__ import annotations

from collections import Counter
from datetime import datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from adapters.base import Quarantine, Unmapped
from adapters.casas.adapter import (
    CasasAdapter,
    Clock,
    parameters,
    parse_timestamp,
    sniff_format,
    split_cil_name,
)
from evoworld_build.errors import SourceFormatError
from evoworld_build.sources import ingest_source

FIXTURES = Path(__file__).resolve().parents[1] / "adapters" / "casas" / "fixtures"
GAP = parameters()["session_gap_s"]["value"]


@pytest.fixture(scope="module")
def casas_root(sources_root: Path) -> Path:
    return sources_root / "casas"


def _sessions_by_gap(times: pd.Series) -> int:
    """Independent count: 1 + number of gaps longer than the session gap."""
    t = times.sort_values().to_numpy()
    return 1 + int((np.diff(t) > np.timedelta64(int(GAP * 1e6), "us")).sum())


# ----------------------------------------------------------------------------- parsing units

def test_fraction_is_decimal_not_microsecond_count():
    assert parse_timestamp("2011-06-22", "17:53:48.35") == (datetime(2011, 6, 22, 17, 53, 48, 350_000), False)
    assert parse_timestamp("2011-06-15", "01:03:39.14962")[0].microsecond == 149_620
    assert parse_timestamp("2010-11-04", "00:31:02") == (datetime(2010, 11, 4, 0, 31, 2), True)
    for bad in ("00:31:02.", "00:31:02.1234567", "0:31:02.1", "00:31:02.00000x"):
        with pytest.raises(ValueError):
            parse_timestamp("2010-11-04", bad)


def test_clock_dst_fold_and_gap():
    clock = Clock("America/Los_Angeles")
    first, note1 = clock.instant(datetime(2010, 11, 7, 1, 50))
    second, note2 = clock.instant(datetime(2010, 11, 7, 1, 5))  # back into the repeated hour
    assert note1 is None and note2 == "dst_repeated_hour"
    assert (second - first).total_seconds() == 15 * 60
    after, note3 = clock.instant(datetime(2010, 11, 7, 2, 10))
    assert note3 is None and (after - second).total_seconds() == 65 * 60
    t0, _ = clock.instant(datetime(2011, 3, 13, 1, 59))
    t1, note = clock.instant(datetime(2011, 3, 13, 2, 30))  # does not exist
    t2, _ = clock.instant(datetime(2011, 3, 13, 3, 1))
    assert note == "dst_nonexistent_time" and t0 < t1 < t2


def test_cil_names_split_into_room_and_object():
    assert split_cil_name("KitchenARefrigerator") == ("Kitchen", "KitchenA", "Refrigerator")
    assert split_cil_name("LivingRoomAArea") == ("LivingRoom", "LivingRoomA", None)
    assert split_cil_name("HallwayA") == ("Hallway", "HallwayA", None)
    assert split_cil_name("MainEntryway") == ("MainEntryway", "MainEntryway", None)
    assert split_cil_name("KitchenADiningChair") == ("Kitchen", "KitchenA", "DiningChair")
    assert split_cil_name("Garden") == (None, None, None)


# ----------------------------------------------------------------------------- real files

def test_discover_and_sniff_real_files(casas_root: Path):
    files = CasasAdapter().discover(casas_root)
    rel = [p.relative_to(casas_root).as_posix() for p in files]
    assert rel == ["al-smarthome-sample/data", "cil-tests/tm000.20160207_AM_InactivitySeq.txt",
                   "cil-tests/tm000.multiday_absence.txt"]
    assert [sniff_format(p) for p in files] == ["al", "cil", "cil"]


@pytest.fixture(scope="module")
def al_result(casas_root: Path):
    return ingest_source("casas", casas_root, files=[casas_root / "al-smarthome-sample" / "data"])


def test_al_sample_parses_every_line(al_result):
    res = al_result
    assert res.quarantine.total == 0 and not res.unmapped.counts
    df = res.table.to_pandas()
    lines = df[df.event_kind.isin(["sensor", "object_state"])]
    assert len(lines) == 61_578 and lines.prov_index.tolist() == list(range(1, 61_579))
    assert Counter(lines.value_raw) == {"ON": 30_555, "OFF": 30_557, "OPEN": 233, "CLOSE": 233}
    assert Counter(lines[lines.event_kind == "object_state"].to_state) == {"open": 233, "closed": 233}
    assert lines.activity_raw.nunique() == 30
    assert set(lines.room) == {"bedroom", "bathroom", "kitchen", "living_room", "office", "entrance"}
    assert lines.t_start.is_monotonic_increasing
    assert lines.t_start.iloc[0] == pd.Timestamp("2011-06-15 01:03:39.149620")
    assert lines.t_start.iloc[14_676] == pd.Timestamp("2011-06-22 17:53:48.350000")
    assert set(df.time_basis) == {"local_wallclock"} and df.event_key.is_unique


def test_al_activity_runs_and_sessions(al_result):
    df = al_result.table.to_pandas()
    lines = df[df.event_kind.isin(["sensor", "object_state"])]
    runs = 1 + int((lines.activity_raw.to_numpy()[1:] != lines.activity_raw.to_numpy()[:-1]).sum())
    acts = df[df.event_kind == "activity"]
    assert len(acts) == runs
    # runs tile the file: from the first to the last event
    span = (lines.t_start.iloc[-1] - lines.t_start.iloc[0]).total_seconds()
    assert acts.duration_s.sum() == pytest.approx(span, abs=1e-3)
    sessions = df[(df.event_kind == "occupancy") & (df.prov_upstream_id == "session")]
    assert len(sessions) == _sessions_by_gap(lines.t_start)
    visits = df[(df.event_kind == "occupancy") & (df.prov_upstream_id == "room_visit")]
    assert visits.room.notna().all() and (visits.duration_s >= 0).all()
    assert set(visits.session) == set(sessions.session)


def test_cil_files_parse(casas_root: Path):
    res = ingest_source("casas", casas_root, files=sorted((casas_root / "cil-tests").glob("*.txt")))
    assert res.quarantine.total == 0 and not res.unmapped.counts
    df = res.table.to_pandas()
    lines = df[df.event_kind == "sensor"]
    per_file = lines.groupby("prov_file").size().to_dict()
    assert per_file == {"cil-tests/tm000.multiday_absence.txt": 21_968,
                        "cil-tests/tm000.20160207_AM_InactivitySeq.txt": 202}
    multi = lines[lines.prov_file.str.endswith("multiday_absence.txt")]
    assert multi.sensor_id.nunique() == 22 and multi.room.notna().all()
    assert set(df.household) == {"tm000"} and set(lines.to_state) == {"on", "off"}
    assert Counter(multi[multi.sensor_id == "KitchenARefrigerator"].object_category) == {"fridge": 318}
    for name, part in lines.groupby("prov_file"):
        sessions = df[(df.prov_file == name) & (df.prov_upstream_id == "session")]
        assert len(sessions) == _sessions_by_gap(part.t_start)


# ----------------------------------------------------------------------------- Aruba fixture

@pytest.fixture(scope="module")
def aruba():
    return ingest_source("casas", FIXTURES, files=[FIXTURES / "aruba" / "data"])


def test_aruba_fixture_quarantine_and_repairs_exact(aruba):
    by = {r: v["count"] for r, v in aruba.quarantine.to_dict()["by_reason"].items()}
    assert by == {
        # dropped lines / annotations
        "bad_timestamp": 1, "bad_value": 1, "too_few_fields": 1, "empty_line": 1,
        "unknown_sensor": 1, "end_without_begin": 1, "begin_never_ended": 1,
        "duplicate_line": 4,
        # kept after a documented repair
        "repaired:missing_fraction": 1, "repaired:value_suffix_c": 2, "repaired:value_digit_5": 1,
        "repaired:fused_sensor_id": 1, "repaired:sensor_id_c": 1, "repaired:value_one_char": 1,
        "repaired:value_at_time": 1, "repaired:dst_repeated_hour": 2,
        "repaired:dst_nonexistent_time": 1, "repaired:out_of_order": 1,
    }
    first = aruba.quarantine.first_locations
    assert first["duplicate_line"] == [f"aruba/data:{n}" for n in (44, 45, 46, 47)]
    assert first["begin_never_ended"] == ["aruba/data:49"]
    assert first["repaired:value_suffix_c"] == ["aruba/data:6", "aruba/data:12"]
    assert aruba.files["aruba/data"]["events"] == aruba.n_events


def test_aruba_fixture_repaired_values(aruba):
    df = aruba.table.to_pandas().set_index("event_key")
    line = lambda n: df.loc[f"casas/aruba/data/{n}"]  # noqa: E731
    assert line(6).value_raw == "OFF" and line(8).value_raw == "ON" and line(10).value_raw == "ON"
    assert line(12).value_raw == "ON" and line(16).value_raw == "ON" and line(17).value_raw == "OFF"
    assert line(13).sensor_id == "M014" and line(13).room == "dining_room"
    assert line(5).t_start == pd.Timestamp("2010-11-04 00:31:02")
    assert line(3).value_raw == "21.5" and pd.isna(line(3).to_state)
    # the duplicated copy left no events of its own
    assert not any(f"casas/aruba/data/{n}" in df.index for n in (44, 45, 46, 47))


def test_aruba_fixture_nested_activities(aruba):
    df = aruba.table.to_pandas()
    acts = df[df.event_kind == "activity"].sort_values("prov_index")
    assert list(zip(acts.prov_index, acts.activity_raw, strict=True)) == [
        (1, "Sleeping"), (10, "Meal_Preparation"), (12, "Relax"), (19, "Leave_Home"),
        (23, "Enter_Home"), (39, "Sleeping"), (43, "Sleeping")]
    meal = acts[acts.activity_raw == "Meal_Preparation"].iloc[0]
    relax = acts[acts.activity_raw == "Relax"].iloc[0]
    # Relax begins inside Meal_Preparation and ends after it: both intervals survive
    assert meal.t_start < relax.t_start < meal.t_end < relax.t_end
    assert meal.activity == "meal_preparation" and relax.activity == "relaxing"
    assert acts[acts.prov_index == 39].t_end.item() == pd.Timestamp("2011-05-23 02:43:44.902903")


def test_aruba_fixture_presence_doors_sessions(aruba):
    df = aruba.table.to_pandas()
    pres = df[df.event_kind == "presence"]
    assert list(zip(pres.prov_index, pres.to_state, strict=True)) == [(20, "away"), (22, "home")]
    doors = df[df.event_kind == "object_state"]
    assert doors.to_state.tolist() == ["open", "closed", "open", "closed"]
    assert doors.from_state.tolist()[1:] == ["open", "closed", "open"]
    assert set(doors.object_category) == {"door"} and set(doors.room) == {"entrance"}
    sessions = df[df.prov_upstream_id == "session"].sort_values("prov_index")
    # temperature lines (3, 4) are no evidence of activity: line 5 starts a new session
    # (27 min after line 2); across the DST fall-back lines 32 -> 33 are 15 min apart
    # (01:50 PDT -> 01:05 PST), not a backwards jump, so they share a session
    assert sessions.prov_index.tolist() == [1, 5, 7, 10, 17, 22, 31, 32, 34, 35, 36, 39, 40, 41, 43, 48]
    s32 = df[(df.prov_index == 33) & (df.event_kind == "sensor")].session.item()
    assert s32 == df[(df.prov_index == 32) & (df.event_kind == "sensor")].session.item()


def test_aruba_fixture_strict_stops_at_first_problem():
    q = Quarantine("casas", strict=True)
    with pytest.raises(SourceFormatError, match=r"aruba/data:5: casas: repaired:missing_fraction"):
        list(CasasAdapter().iter_events(FIXTURES / "aruba" / "data", FIXTURES, q, Unmapped()))


def test_other_home_marker_quirks(tmp_path: Path):
    """Tulum/Kyoto defects (research/source-formats.md 1.1), written in the raw format."""
    home = tmp_path / "tulum"
    home.mkdir()
    (home / "data").write_text(
        "2009-11-19 00:10:00.000001\tM001\tON\tBathing begub\n"            # marker typo
        "2009-11-19 00:20:00.000001\tM002\tON\tWork_Table  begin  Eating begin\n"  # two begins
        "2009-11-19 00:30:00.000001\tM002\tOFF\tWork_Table  end\n"          # double space
        "2009-11-19 00:33:14.032411\tM001\tOFF\tBathing end\n"
        "2009-11-19 00:40:00.000001\tM003\tON\tEating begin\n"              # begin while open
        "2009-11-19 00:50:00.000002\tM003\tON\tLeave_Home begin\n"          # times swapped:
        "2009-11-19 00:50:00.000001\tM003\tOFF\tLeave_Home end\n"           # end before begin
        "2009-11-19 00:55:00.000001\tM003\tON\tEating end\n"
        "2009-11-19 01:00:00.000001\tM004\tOFF\tSleep end\n"                # markers swapped:
        "2009-11-19 01:00:05.000001\tM004\tON\tSleep begin\n",              # end, then begin
        encoding="ascii")
    q, u = Quarantine("casas"), Unmapped()
    adapter = CasasAdapter()
    events = list(adapter.iter_events(home / "data", tmp_path, q, u))
    assert dict(q.counts) == {"repaired:marker_typo": 1, "repaired:multiple_markers": 1,
                              "begin_while_open": 1, "repaired:end_before_begin": 1,
                              "repaired:out_of_order": 1, "end_without_begin": 1,
                              "begin_never_ended": 1}
    assert q.first_locations["begin_while_open"] == ["tulum/data:2"]  # the earlier begin is dropped
    assert q.first_locations["end_without_begin"] == ["tulum/data:9"]
    assert q.first_locations["begin_never_ended"] == ["tulum/data:10"]
    assert adapter.raw_rows == {"tulum/data": 10}
    acts = sorted((e.prov_index, e.activity_raw, e.duration_s) for e in events if e.event_kind == "activity")
    assert acts == [(1, "Bathing", 1394.032410), (2, "Work_Table", 600.0), (5, "Eating", 900.0),
                    (7, "Leave_Home", 1e-6)]
    # no room map for this home: each sensor is reported unmapped, never guessed
    assert u.to_dict()["rooms"] == {"tulum:M001": 2, "tulum:M002": 2, "tulum:M003": 4, "tulum:M004": 2}


def test_dst_repeated_hour_is_not_a_duplicate(tmp_path: Path):
    home = tmp_path / "aruba"
    home.mkdir()
    (home / "data").write_text(
        "2010-11-07 01:30:00.000000 M003 ON\n"
        "2010-11-07 01:59:00.000000 M003 OFF\n"
        "2010-11-07 01:30:00.000000 M003 ON\n"     # same wall time, one hour later (PST)
        "2010-11-07 01:30:00.000000 M003 ON\n",    # an exact repeat of the line before: duplicate
        encoding="ascii")
    q = Quarantine("casas")
    events = list(CasasAdapter().iter_events(home / "data", tmp_path, q, Unmapped()))
    # line 4 is dropped as a duplicate before any DST note: only line 3 is a repeated-hour line
    assert dict(q.counts) == {"repaired:dst_repeated_hour": 1, "duplicate_line": 1}
    assert q.first_locations["duplicate_line"] == ["aruba/data:4"]
    assert sorted(e.prov_index for e in events if e.event_kind == "sensor") == [1, 2, 3]


def test_ingest_is_deterministic():
    a = ingest_source("casas", FIXTURES, files=[FIXTURES / "aruba" / "data"])
    b = ingest_source("casas", FIXTURES, files=[FIXTURES / "aruba" / "data"])
    assert a.table.equals(b.table) and a.quarantine.to_dict() == b.quarantine.to_dict()
