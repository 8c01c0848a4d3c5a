"""Source accounting: N_raw / N_std / N_used / N_ref, checksums, quarantine, absent sources."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import adapters
from evoworld_build import accounting as acc
from evoworld_build import schemas
from evoworld_build.sources import file_sha256

MINE = ["hd_epic", "parahome", "homer"]


@pytest.fixture(scope="module")
def mine(sources_root: Path):
    return acc.accounting(MINE, sources_root)


def test_counts_on_the_real_files(mine, sources_root):
    runs, fit, manifests = mine
    hd, ph, ho = (manifests[n] for n in MINE)
    # HD-EPIC annotation rows: 156 videos + 19,812 tracks + 278 narrations + 1,490 activity rows
    assert hd["n_raw"] == 156 + 19_812 + 278 + 1_490
    assert hd["raw_unit"] == "annotation rows"
    assert (ph["n_raw"], ph["raw_unit"]) == (207, "sequences")  # sequences listed in metadata.json
    assert (ho["n_raw"], ho["raw_unit"]) == (6, "sequences")  # 5 HOMER+ days + 1 HOMER day
    for name, m in manifests.items():
        run = runs[name]
        assert m["status"] == "present" and m["n_std"] == run.result.n_events
        used = [r for r in fit.usage[name].values()]
        assert m["n_used"] == np.unique(np.concatenate(used)).size <= m["n_std"]
        assert m["n_ref"] == sum(len(r) for r in used) >= m["n_used"]
        assert set(m["parameters"]) == set(fit.usage[name])
        assert sum(m["events_by_kind"].values()) == m["n_std"]
    assert ph["n_used"] == 1_415  # every interval feeds the transition-timing prior


def test_checksums_quarantine_and_unmapped_in_manifest(mine, sources_root):
    _, _, manifests = mine
    hd = manifests["hd_epic"]
    for rel, info in hd["files"].items():
        path = sources_root / "hd-epic" / rel
        assert info["sha256"] == file_sha256(path) and info["bytes"] == path.stat().st_size
    assert hd["files"]["official/scene-and-object-movements/assoc_info.json"]["raw_records"] == 19_812
    assert hd["files"]["official/narrations-and-action-segments/HD_EPIC_noun_classes.csv"]["raw_records"] == 0
    reason = hd["quarantine"]["by_reason"]["placeholder track name (object not identified)"]
    assert reason["count"] == 1_400 and reason["first"][0] == "official/scene-and-object-movements/assoc_info.json:106"
    assert manifests["parahome"]["unmapped"] == {"objects": {"sth": 199}}


def test_manifests_validate_and_are_byte_stable(mine, sources_root, tmp_path):
    _, _, manifests = mine
    first = acc.write_manifests(manifests, tmp_path / "a")
    again = acc.write_manifests(acc.accounting(MINE, sources_root)[2], tmp_path / "b")
    assert [p.name for p in first] == ["hd_epic.json", "homer.json", "parahome.json", "accounting.json"]
    for a, b in zip(first, again, strict=True):
        assert a.read_bytes() == b.read_bytes()
    for p in first[:-1]:
        schemas.validate_document("source_manifest", json.loads(p.read_text()))
    summary = json.loads(first[-1].read_text())
    assert [r["source"] for r in summary["rows"]] == ["hd_epic", "parahome", "homer"]  # the paper's order


def test_source_table_prints_present_sources(mine):
    table = acc.format_table(mine[2]).splitlines()
    assert table[0].split()[:5] == ["Source", "N_raw", "N_std", "N_used", "N_ref"]
    hd = next(line for line in table if line.startswith("HD-EPIC"))
    assert "21,736" in hd and "20,330" in hd
    assert any(line.startswith("ParaHome") and "207 seq." in line for line in table)
    assert any(line.startswith("HOMER+ (sim.)") for line in table)


def test_absent_and_unavailable_sources(tmp_path, monkeypatch):
    (tmp_path / "hd-epic").mkdir()  # a folder with nothing the adapter reads
    monkeypatch.setitem(adapters.REGISTRY, "opportunity", "adapters.no_such_module.adapter:Nope")
    runs = acc.run_sources(["hd_epic", "parahome", "opportunity"], tmp_path)
    assert runs["hd_epic"].status == "absent" and "no readable input" in runs["hd_epic"].reason
    assert runs["parahome"].status == "absent" and "no folder" in runs["parahome"].reason
    assert runs["opportunity"].status == "unavailable" and "cannot be imported" in runs["opportunity"].reason
    manifests = acc.build_manifests(runs, None)
    assert manifests["hd_epic"]["n_raw"] == 0 and manifests["hd_epic"]["files"] == {}
    text = acc.format_table(manifests)
    assert "absent" in text and "unavailable" in text
    acc.write_manifests(manifests, tmp_path / "out")  # absent manifests validate too


def test_line_count_fallback_on_sources_a_casas(sources_root):
    """Adapters without ``count_raw`` are counted by non-empty lines: the CASAS AL sample has 61,578."""
    run = acc.run_source("casas", sources_root)
    assert run.status == "present"
    raw = acc.count_raw("casas", run.result)
    assert raw["al-smarthome-sample/data"] == 61_578


@pytest.mark.slow
def test_full_accounting_table_all_sources(sources_root, tmp_path):
    runs, fit, manifests = acc.accounting(None, sources_root)
    assert manifests["aras"]["n_raw"] == 5_184_000  # 60 days x 86,400 rows
    present = [n for n, r in runs.items() if r.status == "present"]
    assert {"casas", "aras", "hd_epic", "parahome", "homer"} <= set(present)
    for n in present:
        assert 0 < manifests[n]["n_used"] <= manifests[n]["n_std"] and manifests[n]["n_ref"] >= manifests[n]["n_used"]
    acc.write_manifests(manifests, tmp_path)
    print(acc.format_table(manifests))


def test_event_keys_are_unique(mine):
    for name, run in mine[0].items():
        keys = run.result.table.column("event_key").to_pylist()
        assert len(set(keys)) == len(keys), name
