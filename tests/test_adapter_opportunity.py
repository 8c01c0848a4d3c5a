"""OPPORTUNITY adapter: the real column/label maps, and a fixture run in the documented .dat format."""

from __future__ import annotations

import shutil
from collections import Counter
from pathlib import Path

import pytest

from adapters.base import Quarantine, Unmapped
from adapters.opportunity.adapter import (
    LABEL_TRACKS,
    OpportunityAdapter,
    parse_columns,
    parse_legend,
    reed_switches,
)
from evoworld_build.errors import SourceFormatError
from evoworld_build.sources import ingest_source

FIXTURE = Path(__file__).resolve().parents[1] / "adapters" / "opportunity" / "fixtures" / "S1-ADL1.dat"


@pytest.fixture(scope="module")
def maps_dir(sources_root: Path) -> Path:
    return sources_root / "opportunity" / "OpportunityUCIDataset" / "dataset"


# ----------------------------------------------------------------------------- real maps

def test_columns_parse_crlf_and_lf_alike(maps_dir: Path, sources_root: Path):
    cols = parse_columns(maps_dir / "column_names.txt")
    lf = parse_columns(sources_root / "opportunity" / "alt_copy_xushige_LF" / "column_names.txt")
    assert cols == lf
    assert len(cols) == 250 and cols[0].name == "MILLISEC" and cols[0].kind == "time"
    assert [c.name for c in cols[243:]] == list(LABEL_TRACKS)
    assert Counter(c.kind for c in cols)["label"] == 7
    # object accelerations are all 'accX' upstream: renamed by position, names now unique
    assert [c.name for c in cols[134:137]] == ["Accelerometer CUP accX", "Accelerometer CUP accY",
                                               "Accelerometer CUP accZ"]
    assert len({c.name for c in cols}) == 250
    assert cols[1].formula == "round(original_value)" and cols[1].unit == "milli g"
    reeds = reed_switches(cols)
    assert [(r.column, r.switch) for r in reeds][:4] == [(195, "DISHWASHER S1"), (196, "FRIDGE S3"),
                                                         (197, "FRIDGE S2"), (198, "FRIDGE S1")]
    assert len(reeds) == 13 and {r.unit for r in cols[194:207]} == {"logical (0/1)"}


def test_legend_and_code_arithmetic(maps_dir: Path, sources_root: Path):
    legend = parse_legend(maps_dir / "label_legend.txt")
    assert legend == parse_legend(sources_root / "opportunity" / "alt_copy_xushige_LF" / "label_legend.txt")
    sizes = {t: len(v) for t, v in legend.tracks.items()}
    assert sizes == {"Locomotion": 4, "HL_Activity": 5, "LL_Left_Arm": 13, "LL_Left_Arm_Object": 23,
                     "LL_Right_Arm": 13, "LL_Right_Arm_Object": 23, "ML_Both_Arms": 17}
    assert sum(sizes.values()) == 98
    assert 3 not in legend.tracks["Locomotion"]
    assert legend.decode_ml(406520) == ("open", "Fridge")
    assert legend.decode_ml(405506) == ("reach", "Switch")  # Toggle Switch
    assert legend.decode_ml(404519) == ("close", "Drawer1 (top)")
    assert all(legend.decode_ml(c) for c in legend.tracks["ML_Both_Arms"])
    with pytest.raises(SourceFormatError, match="verb\\*1000"):
        legend.decode_ml(406599)


def test_legend_arithmetic_violation_is_refused(tmp_path: Path, maps_dir: Path):
    text = (maps_dir / "label_legend.txt").read_text(encoding="ascii")
    bad = tmp_path / "label_legend.txt"
    bad.write_text(text.replace("320   -   LL_Left_Arm_Object   -   Fridge", "320   -   LL_Left_Arm_Object   -   Freezer"),
                   encoding="ascii")
    with pytest.raises(SourceFormatError, match="LL_Left_Arm_Object codes are not LL_Right_Arm_Object"):
        parse_legend(bad)


def test_no_dat_files_in_shared_sources(sources_root: Path):
    """The official .dat files are absent (PROVENANCE): discovery finds nothing, not an error."""
    assert OpportunityAdapter().discover(sources_root / "opportunity") == []


# ----------------------------------------------------------------------------- fixture run

def _fixture_root(tmp_path: Path, maps_dir: Path, dat_text: str | None = None) -> Path:
    root = tmp_path / "opportunity"
    d = root / "OpportunityUCIDataset" / "dataset"
    d.mkdir(parents=True)
    for name in ("column_names.txt", "label_legend.txt"):
        shutil.copy(maps_dir / name, d / name)
    if dat_text is None:
        shutil.copy(FIXTURE, d / "S1-ADL1.dat")
    else:
        (d / "S1-ADL1.dat").write_text(dat_text, encoding="ascii")
    return root


def test_fixture_segments_per_track(tmp_path: Path, maps_dir: Path):
    res = ingest_source("opportunity", _fixture_root(tmp_path, maps_dir))
    assert res.quarantine.total == 0 and not res.unmapped.counts
    df = res.table.to_pandas()
    segs = df[df.prov_upstream_id.notna()]
    tracks = Counter(segs.prov_upstream_id.str.split(":").str[0])
    assert tracks == {"Locomotion": 3, "HL_Activity": 1, "LL_Left_Arm": 1, "LL_Left_Arm_Object": 1,
                      "LL_Right_Arm": 2, "LL_Right_Arm_Object": 2, "ML_Both_Arms": 2}
    ml = segs[segs.prov_upstream_id.str.startswith("ML_Both_Arms")].sort_values("prov_index")
    assert ml.activity_raw.tolist() == ["Open Fridge", "Close Fridge"]
    assert ml.verb.tolist() == ["open", "close"] and set(ml.object_category) == {"fridge"}
    # tracks overlap: the Open Fridge gesture (lines 35-51) lies inside Coffee time (11-80)
    hl = segs[segs.prov_upstream_id == "HL_Activity:102"].iloc[0]
    assert hl.activity == "drinking" and hl.t_start < ml.iloc[0].t_start < ml.iloc[0].t_end < hl.t_end
    assert ml.prov_index.tolist() == [35, 60]
    assert ml.iloc[0].duration_s == pytest.approx((1700 - 1133) / 1000)  # samples 34..50, ends at sample 51
    loco = segs[segs.event_kind == "activity"].query("verb.notna()", engine="python")
    assert loco.verb.tolist() == ["stand", "walk", "stand"]
    assert set(df.time_basis) == {"relative"} and set(df.household) == {"S1"} and set(df.session) == {"ADL1"}


def test_fixture_reed_switches_as_fixture_states(tmp_path: Path, maps_dir: Path):
    res = ingest_source("opportunity", _fixture_root(tmp_path, maps_dir))
    df = res.table.to_pandas()
    st = df[df.event_kind == "object_state"]
    fridge = st[st.object_raw == "FRIDGE"]
    assert list(zip(fridge.prov_index, fridge.from_state.fillna("-"), fridge.to_state, strict=True)) == [
        (1, "-", "closed"), (41, "closed", "between"), (46, "between", "open"),
        (61, "open", "half_open"), (66, "half_open", "closed")]
    # LOWERDRAWER switches are NaN on lines 71-75: state held, no event
    assert st[st.object_raw == "LOWERDRAWER"].prov_index.tolist() == [1]
    upper = st[st.object_raw == "UPPERDRAWER"]
    assert upper.to_state.tolist() == ["switch_off", "switch_on", "switch_off"]
    assert Counter(st.object_raw) == {"FRIDGE": 5, "DISHWASHER": 1, "MIDDLEDRAWER": 1,
                                      "LOWERDRAWER": 1, "UPPERDRAWER": 3}
    assert set(st.room) == {"kitchen"}


def test_fixture_quarantine_counts(tmp_path: Path, maps_dir: Path):
    lines = FIXTURE.read_text(encoding="ascii").splitlines()
    cells = [ln.split(" ") for ln in lines]
    cells[4] = cells[4][:249]                      # line 5: 249 values
    cells[6][10] = "abc"                           # line 7: not a number
    cells[8][243] = "3"                            # line 9: Locomotion 3 is not in the legend
    cells[11][0] = "100"                           # line 12: MILLISEC 100 after 333
    cells[13][195] = "2"                           # line 14: reed switch value 2
    text = "\n".join(" ".join(c) for c in cells) + "\n"
    adapter = OpportunityAdapter()
    root = _fixture_root(tmp_path, maps_dir, text)
    q, u = Quarantine("opportunity"), Unmapped()
    path = adapter.discover(root)[0]
    events = list(adapter.iter_events(path, root, q, u))
    assert dict(q.counts) == {"field_count": 1, "not_numeric": 1, "unknown_label": 1,
                              "millisec_not_increasing": 1, "reed_value_not_binary": 1}
    assert q.first_locations["millisec_not_increasing"] == ["OpportunityUCIDataset/dataset/S1-ADL1.dat:12"]
    assert adapter.raw_rows == {"OpportunityUCIDataset/dataset/S1-ADL1.dat": 90}
    assert len(events) == 23  # the dropped samples change no segment and no fixture state
    with pytest.raises(SourceFormatError, match="S1-ADL1.dat:5: opportunity: field_count"):
        list(adapter.iter_events(path, root, Quarantine("opportunity", strict=True), Unmapped()))
