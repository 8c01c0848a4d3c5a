"""HD-EPIC adapter on the real files (tracks, narration slice, classes, activities) and fixtures."""

from __future__ import annotations

import json
import pickle
import shutil
from datetime import datetime
from pathlib import Path

import pytest

import adapters
from adapters.base import Quarantine, Unmapped
from adapters.hd_epic import safe_pickle
from adapters.hd_epic.adapter import (
    ASSOC_INFO,
    NOUN_CLASSES,
    VERB_CLASSES,
    fixture_type,
    object_name_stem,
    parse_video_id,
)
from evoworld_build.config import ADAPTERS_DIR
from evoworld_build.errors import SourceFormatError
from evoworld_build.sources import file_sha256, ingest_source

FIXTURES = ADAPTERS_DIR / "hd_epic" / "fixtures" / "root"
PLACEHOLDER = "placeholder track name (object not identified)"


@pytest.fixture(scope="module")
def hd_root(sources_root: Path) -> Path:
    return sources_root / "hd-epic"


@pytest.fixture(scope="module")
def real(hd_root: Path):
    return ingest_source("hd_epic", hd_root)


def _events(result, **where) -> list[dict]:
    rows = result.table.to_pylist()
    return [r for r in rows if all(r[k] == v for k, v in where.items())]


def test_all_19812_real_tracks_load(real, hd_root):
    tracks = _events(real, prov_file=ASSOC_INFO)
    placeholders = real.quarantine.counts[PLACEHOLDER]
    assert len(tracks) + placeholders == 19_812
    assert (len(tracks), placeholders) == (18_412, 1_400)
    assert all(t["event_kind"] == "object_move" and t["duration_s"] > 0 for t in tracks)
    assert len({t["prov_upstream_id"] for t in tracks}) == len(tracks)  # one event per track id
    doc = json.loads((hd_root / ASSOC_INFO).read_text())
    assert sum(len(a["tracks"]) for v in doc.values() for a in v.values()) == 19_812
    # tracks of one association come out in time order even where the file lists them out of order
    by_assoc: dict[str, list[datetime]] = {}
    for t in tracks:
        by_assoc.setdefault(t["object_instance"], []).append(t["t_start"])
    assert all(ts == sorted(ts) for ts in by_assoc.values())


def test_track_absolute_time_and_instance(real, hd_root):
    doc = json.loads((hd_root / ASSOC_INFO).read_text())
    video, assocs = next(iter(doc.items()))
    assoc_id, assoc = next(iter(assocs.items()))
    t0, t1 = assoc["tracks"][0]["time_segment"]
    ev = next(e for e in _events(real, prov_file=ASSOC_INFO) if e["prov_upstream_id"] == assoc["tracks"][0]["track_id"])
    start = datetime(2024, 2, 2, 11, 2, 50)  # P01-20240202-110250
    assert video == "P01-20240202-110250"
    assert abs((ev["t_start"] - start).total_seconds() - t0) < 1e-5
    assert ev["duration_s"] == pytest.approx(t1 - t0)
    assert ev["object_instance"] == f"{video}/{assoc_id}"
    assert ev["household"] == "P01" and ev["time_basis"] == "local_wallclock" and ev["weekday"] == 4


def test_real_narration_slice(real):
    rows = _events(real, event_kind="object_interaction")
    assert len(rows) == 278  # 57 + 221 real rows, none in the erratum
    ev = next(r for r in rows if r["prov_upstream_id"] == "P08-20240613-123547-6")
    # "grab bag of salad seeds": main action classes (0, 19) -> verb class 0 'take', noun class 19
    assert ev["verb"] == "take" and ev["object_raw"] == "bag"
    assert ev["t_start"] == datetime(2024, 6, 13, 12, 36, 11, 820000)  # 12:35:47 + 24.82 s
    assert ev["duration_s"] == pytest.approx(25.56 - 24.82)
    assert ev["object_category"] == "bag" and ev["room"] == "kitchen"


def test_class_lists_load(hd_root):
    adapter = adapters.get("hd_epic")
    q = Quarantine("hd_epic")
    list(adapter.iter_events(hd_root / NOUN_CLASSES, hd_root, q, Unmapped()))
    list(adapter.iter_events(hd_root / VERB_CLASSES, hd_root, q, Unmapped()))
    assert len(adapter._nouns) == 303 and len(adapter._verbs) == 106 and q.total == 0
    assert adapter._nouns[3] == ("cupboard", "storage") and adapter._verbs[1] == "put"


def test_high_level_activity_quirks(real):
    q = real.quarantine.to_dict()["by_reason"]
    assert q["malformed video_id"]["count"] == 2  # 'P09-2024623-154547' on lines 152-153
    assert q["malformed video_id"]["first"] == [
        "official/high-level/activities/P09_recipe_timestamps.csv:152",
        "official/high-level/activities/P09_recipe_timestamps.csv:153"]
    assert q["end_time before start_time"]["count"] == 4
    assert set(q) == {"malformed video_id", "end_time before start_time", PLACEHOLDER}
    acts = _events(real, event_kind="activity")
    assert len(acts) == 1_490 - 6
    coffee = next(a for a in acts if a["session"] == "P08-20240613-122900" and a["activity_raw"] == "Make and serve coffee")
    assert coffee["duration_s"] == pytest.approx(198.8)  # "end" = duration in HD_EPIC_YouTube_URLs.csv
    assert coffee["activity"] == "meal_preparation"


def test_checksums_of_every_input(real, hd_root):
    assert NOUN_CLASSES in real.files and ASSOC_INFO in real.files
    for rel, info in real.files.items():
        assert info["sha256"] == file_sha256(hd_root / rel)


def test_fixture_mask_info_gives_from_to_and_quarantine():
    res = ingest_source("hd_epic", FIXTURES)
    q = res.quarantine.to_dict()["by_reason"]
    assert {r: v["count"] for r, v in q.items()} == {
        "malformed video_id": 1, "mask without integer frame_number": 1, PLACEHOLDER: 1,
        "time_segment not [pick_up_s, put_down_s] with end > start": 1}
    moves = {e["prov_upstream_id"]: e for e in _events(res, event_kind="object_move")}
    assert set(moves) == {"aaaaaaaaaaaaaaa1", "aaaaaaaaaaaaaaa2", "bbbbbbbbbbbbbbb1"}
    first = moves["aaaaaaaaaaaaaaa1"]
    assert (first["from_state"], first["to_state"]) == ("P01_cupboard.009", "P01_counter.002")
    assert moves["aaaaaaaaaaaaaaa2"]["to_state"] is None  # fixture "Null"
    # one-mask track: frame 6090 / 30 fps = 203.0 s is the put-down end of [200, 203]
    assert (moves["bbbbbbbbbbbbbbb1"]["from_state"], moves["bbbbbbbbbbbbbbb1"]["to_state"]) == (None, "P01_sink.001")
    assert [e["prov_index"] for e in _events(res, event_kind="object_move")] == [1, 0, 2]  # time order


def test_strict_stops_at_first_problem():
    # mask_info.json is read first (a lookup): its entry without frame_number is the first problem
    with pytest.raises(SourceFormatError, match="mask without integer frame_number"):
        ingest_source("hd_epic", FIXTURES, strict=True)


def test_erratum_rows_are_quarantined(tmp_path, hd_root):
    root = tmp_path / "hd-epic"
    (root / "official/narrations-and-action-segments").mkdir(parents=True)
    for rel in (NOUN_CLASSES, VERB_CLASSES):
        shutil.copy(hd_root / rel, root / rel)
    df = safe_pickle.load(hd_root / "mirror-minhman293/outputs/recipe_narrations_P08_R01.pkl")
    df.to_pickle(root / "official/narrations-and-action-segments/HD_EPIC_Narrations.pkl", protocol=5)
    (root / "official/narrations-and-action-segments/HD_EPIC_Narrations_erratum.csv").write_text(
        "erratum_narration_id\nP08-20240613-122900-3\nP08-20240613-122900-9")
    res = ingest_source("hd_epic", root)
    assert res.n_events == 55
    reason = "listed in narrations erratum (unfixable verbs/nouns)"
    assert res.quarantine.counts == {reason: 2}
    assert res.quarantine.first_locations[reason] == [
        "official/narrations-and-action-segments/HD_EPIC_Narrations.pkl:2",
        "official/narrations-and-action-segments/HD_EPIC_Narrations.pkl:8"]


class _Evil:
    def __reduce__(self):
        import os
        return (os.system, ("echo pwned",))


def test_safe_pickle_refuses_code(tmp_path):
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(SourceFormatError, match=r"(posix|os)\.system"):
        safe_pickle.load(path)


def test_small_helpers():
    assert parse_video_id("P08-20240613-123547") == ("P08", datetime(2024, 6, 13, 12, 35, 47))
    assert parse_video_id("P09-2024623-154547") is None
    assert fixture_type("P01_cupboard.009") == "cupboard" and fixture_type("mid-air") == "mid-air"
    assert object_name_stem("plate2") == "plate" and object_name_stem("galss2") == "galss"
