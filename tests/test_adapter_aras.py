"""ARAS adapter: real House A/B files, pyadlml's published counts, fixture days for the quirks."""

from __future__ import annotations

import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute  # noqa: F401 - pa.compute
import pytest

from adapters.aras.adapter import ArasAdapter, legend, parse_readme, read_day
from adapters.base import Quarantine, Unmapped
from evoworld_build.errors import SourceFormatError
from evoworld_build.sources import ingest_source


@pytest.fixture(scope="module")
def aras_root(sources_root: Path) -> Path:
    return sources_root / "aras"


def _tables(adapter: ArasAdapter, root: Path, files: list[Path]):
    q, u = Quarantine("aras"), Unmapped()
    table = pa.concat_tables([adapter.file_table(p, root, q, u) for p in files])
    return table, q, u


# ----------------------------------------------------------------------------- real files

def test_readme_legends_parse(aras_root: Path):
    sensors, acts = parse_readme(aras_root / "House A" / "README_a.txt")
    assert len(sensors) == 20 and len(acts) == 27
    assert sensors[6][1] == "Di4"  # 'Di4 ' with a trailing space in the README
    assert acts[1] == "Other" and acts[27] == "Changing Clothes"
    leg_b = legend(aras_root / "House B")
    assert [s.sensor_id for s in leg_b.sensors][14:16] == ["pr3", "pr4"]


def test_discover_sorts_days_numerically(aras_root: Path):
    files = ArasAdapter().discover(aras_root)
    assert len(files) == 60
    assert [p.name for p in files[:11]] == [f"DAY_{n}.csv" for n in range(1, 12)]
    assert files[29].parent.name == "House A" and files[30].parent.name == "House B"


@pytest.fixture(scope="module")
def all_days(aras_root: Path):
    """Both houses, all 60 day files, through the columnar path (read once per module)."""
    adapter = ArasAdapter()
    table, q, u = _tables(adapter, aras_root, adapter.discover(aras_root))
    return adapter, table, q, u


def test_house_a_reproduces_pyadlml_counts(aras_root: Path, all_days):
    """pyadlml (testing/test_dataset_aras.py): 1308 / 811 segments, 26 / 23 distinct ids."""
    adapter, table, q, u = all_days
    files = [p for p in adapter.discover(aras_root) if p.parent.name == "House A"]
    assert q.total == 0 and not u.counts
    table = table.filter(pa.compute.equal(table["household"], "house_a"))
    df = table.select(["event_kind", "actor", "prov_upstream_id", "from_state", "duration_s"]).to_pandas()
    acts = df[df.event_kind == "activity"]
    assert acts.groupby("actor").size().to_dict() == {"R1": 1308, "R2": 811}
    assert acts.groupby("actor").prov_upstream_id.nunique().to_dict() == {"R1": 26, "R2": 23}
    # segments tile the 30 days exactly once per resident
    assert acts.groupby("actor").duration_s.sum().to_dict() == {"R1": 30 * 86400.0, "R2": 30 * 86400.0}
    sensors = df[df.event_kind == "sensor"]
    assert len(sensors) == 103_995 and sensors.from_state.notna().all()
    # pyadlml's row filter (df.diff().sum(axis=1) == 0: per day on all 22 columns, then on
    # the 20 sensor columns of the concatenation, first row kept) drops rows where sensors
    # toggle in opposite directions in the same second: reproduce its 102,233 from the same
    # matrices, to show the 1,762 transitions we keep and it loses
    kept = []
    for p in files:
        m = read_day(p, frozenset(range(1, 28))).matrix.astype(np.int64)
        kept.append(m[np.r_[True, np.diff(m, axis=0).sum(axis=1) != 0]])
    s = np.concatenate(kept)[:, :20]
    s = s[np.r_[True, np.diff(s, axis=0).sum(axis=1) != 0]]
    assert int(np.abs(np.diff(s, axis=0)).sum()) == 102_233

def test_all_60_days_ingest(all_days):
    """Both houses, 60 days, 5,184,000 raw rows, nothing quarantined."""
    adapter, table, q, u = all_days
    assert sum(adapter.raw_rows.values()) == 5_184_000
    assert len(adapter.raw_rows) == 60 and set(adapter.raw_rows.values()) == {86_400}
    assert q.total == 0 and not u.counts
    df = table.select(["household", "event_kind", "actor", "from_state", "time_basis",
                       "day_index", "event_key"]).to_pandas()
    assert df.event_key.is_unique
    assert set(df.time_basis) == {"synthetic_date"}
    counts = Counter(zip(df.household, df.event_kind, df.actor.fillna("-"), strict=True))
    assert counts == {("house_a", "sensor", "-"): 103_995, ("house_a", "activity", "R1"): 1308,
                      ("house_a", "activity", "R2"): 811, ("house_b", "sensor", "-"): 31_144,
                      ("house_b", "activity", "R1"): 641, ("house_b", "activity", "R2"): 384}
    # House B: pr3, pr4 on at second 0 of day 1 -> two initial-state events
    b = df[(df.household == "house_b") & (df.event_kind == "sensor")]
    assert int(b.from_state.isna().sum()) == 2
    assert sorted(df.day_index.unique()) == list(range(30))


def test_generic_path_equals_columnar_on_one_real_day(aras_root: Path):
    day = aras_root / "House A" / "DAY_2.csv"
    res = ingest_source("aras", aras_root, files=[day])
    table, _, _ = _tables(ArasAdapter(), aras_root, [day])
    assert res.table.equals(table)
    assert res.files["House A/DAY_2.csv"]["events"] == table.num_rows > 0
    t = res.table.to_pandas()
    assert str(t.t_start.min()).startswith("2000-01-02")  # day 2 on the synthetic calendar


@pytest.mark.slow
def test_all_60_days_generic_ingest_source(aras_root: Path):
    res = ingest_source("aras", aras_root)
    assert res.n_events == 138_283 and res.quarantine.total == 0 and len(res.files) == 60


# ----------------------------------------------------------------------------- fixtures

def _matrix(rows: int = 86_400) -> np.ndarray:
    m = np.zeros((rows, 22), dtype=np.int64)
    m[:, 20] = 11  # R1 sleeping
    m[:, 21] = 12  # R2 watching TV
    return m


def _write_day(path: Path, m: np.ndarray, newline: str, patch: dict[int, str] | None = None) -> None:
    lines = [" ".join(map(str, r)) for r in m.tolist()]
    for lineno, text in (patch or {}).items():
        lines[lineno - 1] = text
    path.write_bytes((newline.join(lines) + newline).encode("ascii"))


@pytest.fixture()
def fixture_house(tmp_path: Path, aras_root: Path) -> Path:
    """A House A folder in the official layout (README + DAY_<n>.txt, CRLF)."""
    root = tmp_path / "aras"
    house = root / "House A"
    house.mkdir(parents=True)
    shutil.copy(aras_root / "House A" / "README_a.txt", house / "README")
    d1, d2, d10 = _matrix(), _matrix(), _matrix()
    d1[-1, 7] = 1            # Ph3 fridge on in the last second of day 1 ...
    d2[:5, 7] = 1            # ... and stays on until second 5 of day 2
    d1[86_000:, 20] = 4      # R1 Having Breakfast from 23:53:20 across midnight ...
    d2[:600, 20] = 4         # ... until 00:10:00 of day 2
    _write_day(house / "DAY_1.txt", d1, "\r\n")
    _write_day(house / "DAY_2.txt", d2, "\r\n")
    _write_day(house / "DAY_10.txt", d10, "\r\n")
    return root


def test_fixture_midnight_transitions_and_segments(fixture_house: Path):
    adapter = ArasAdapter()
    files = adapter.discover(fixture_house)
    assert [p.name for p in files] == ["DAY_1.txt", "DAY_2.txt", "DAY_10.txt"]
    table, q, _ = _tables(adapter, fixture_house, files)
    assert q.total == 0
    df = table.to_pandas()
    fridge = df[df.sensor_id == "Ph3"]
    # one 'on' at day 1 line 86400, one 'off' at day 2 line 6: nothing at day 2 line 1
    assert list(zip(fridge.prov_file, fridge.prov_index, fridge.to_state, strict=True)) == [
        ("House A/DAY_1.txt", 86_400, "on"), ("House A/DAY_2.txt", 6, "off")]
    assert fridge.object_category.tolist() == ["fridge", "fridge"]
    assert fridge.room.tolist() == ["kitchen", "kitchen"]
    r1 = df[(df.event_kind == "activity") & (df.actor == "R1")]
    breakfast = r1[r1.prov_upstream_id == "4"]
    assert len(breakfast) == 1  # emitted once, by the day it starts in
    assert breakfast.duration_s.item() == 400 + 600
    assert breakfast.activity.item() == "eating" and breakfast.activity_raw.item() == "Having Breakfast"
    # DAY_10 follows DAY_2 in this folder (days 3-9 absent): R1 sleeping continues across
    assert r1.duration_s.sum() == 3 * 86_400


def test_fixture_quarantine_counts(tmp_path: Path, aras_root: Path):
    root = tmp_path / "aras"
    house = root / "House B"
    house.mkdir(parents=True)
    shutil.copy(aras_root / "House B" / "README_b.txt", house / "README_b.txt")
    m = _matrix()
    m[100:200, 0] = 1  # co1 open 100..199
    bad = {
        150: " ".join(["2"] + ["0"] * 19 + ["11", "12"]),  # sensor value not binary
        160: " ".join(["0"] * 20 + ["0", "12"]),           # activity id 0 is not in the legend
        170: " ".join(["1"] * 5 + ["x"] + ["0"] * 16),      # not an integer
        180: "1 0 0 11 12",                               # too few fields
    }
    _write_day(house / "DAY_1.csv", m, "\n", bad)
    _write_day(house / "DAY_2.csv", _matrix(86_399), "\n")
    adapter = ArasAdapter()
    table, q, _ = _tables(adapter, root, adapter.discover(root))
    assert dict(q.counts) == {"sensor_value_not_binary": 1, "unknown_activity_id": 1,
                              "not_integer": 1, "field_count": 1, "day_length": 1}
    assert q.first_locations["not_integer"] == ["House B/DAY_1.csv:170"]
    assert q.first_locations["day_length"] == ["House B/DAY_2.csv:86399"]
    co1 = table.to_pandas().query("sensor_id == 'co1'")
    # the quarantined rows hold the previous state: still exactly one open and one close
    assert co1.prov_index.tolist() == [101, 201]
    assert adapter.raw_rows == {"House B/DAY_1.csv": 86_400, "House B/DAY_2.csv": 86_399}


def test_fixture_strict_stops_at_first(tmp_path: Path, aras_root: Path):
    root = tmp_path / "aras"
    house = root / "House A"
    house.mkdir(parents=True)
    shutil.copy(aras_root / "House A" / "README_a.txt", house / "README_a.txt")
    _write_day(house / "DAY_1.csv", _matrix(), "\r\n", {7: "0 0 0"})
    with pytest.raises(SourceFormatError, match=r"DAY_1.csv:7.*field_count"):
        list(ArasAdapter().iter_events(house / "DAY_1.csv", root, Quarantine("aras", strict=True),
                                       Unmapped()))


def test_read_day_crlf_and_lf_identical(tmp_path: Path):
    m = _matrix()
    m[10:20, 3] = 1
    _write_day(tmp_path / "DAY_1.csv", m, "\r\n")
    _write_day(tmp_path / "DAY_2.csv", m, "\n")
    ids = frozenset(range(1, 28))
    a, b = read_day(tmp_path / "DAY_1.csv", ids), read_day(tmp_path / "DAY_2.csv", ids)
    assert not a.issues and not b.issues
    assert np.array_equal(a.matrix, b.matrix) and np.array_equal(a.matrix, m)
