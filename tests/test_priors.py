"""Household priors: fitted from real normalized events, provenance and tags, fallbacks, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from evoworld_build import priors
from evoworld_build.config import MANIFESTS_DIR
from evoworld_build.sources import ingest_source


@pytest.fixture(scope="module")
def tables(sources_root: Path) -> dict:
    out = {}
    for name, folder in (("hd_epic", "hd-epic"), ("parahome", "parahome"), ("homer", "homer")):
        res = ingest_source(name, sources_root / folder)
        out[name] = res
    return out


@pytest.fixture(scope="module")
def fit(tables):
    return priors.fit_priors({n: r.table for n, r in tables.items()}, {n: list(r.files) for n, r in tables.items()})


def _param(fit, name):
    return fit.doc["parameters"][name]


def test_authored_fallbacks_cover_every_parameter():
    authored = priors.authored_values()
    assert {p.name for p in priors.PARAMETERS} <= set(authored)
    assert all(authored[p]["tag"] == "authored" and authored[p]["note"] for p in authored)
    assert (MANIFESTS_DIR / "priors" / "authored.json").is_file()


def test_hd_epic_handling_matches_the_measured_statistics(fit):
    hold = _param(fit, "handling.hold_time_s")
    assert (hold["status"], hold["tag"], hold["source"]) == ("fitted", "measured", "hd_epic")
    assert hold["value"]["median"] == pytest.approx(4.13, abs=0.01)
    assert (hold["value"]["mu"], hold["value"]["sigma"]) == pytest.approx((1.41, 1.28), abs=0.01)
    assert hold["provenance"]["n_records"] == 18_412
    assert hold["provenance"]["files"] == ["official/scene-and-object-movements/assoc_info.json"]
    assert _param(fit, "handling.tracks_per_hour")["value"]["rate"] == pytest.approx(446, abs=1)
    repick = _param(fit, "handling.repick_delay_s")["value"]
    assert repick["median"] == pytest.approx(37.3, abs=0.1)
    assert (repick["tracks_per_object"], repick["share_moved_once"]) == pytest.approx((2.61, 0.51), abs=0.01)
    fixtures = _param(fit, "handling.fixture_transition")["value"]
    assert fixtures["n"] == 71 and 0.4 < fixtures["same_fixture_share"] < 0.7  # 2 videos with fixture ids
    verbs = _param(fit, "object_action.verb_frequency")
    assert verbs["provenance"]["n_records"] == 278 and sum(v["n"] for v in verbs["value"].values()) == 278


def test_parahome_and_homer_priors(fit):
    timing = _param(fit, "transition.action_duration_s")["value"]
    assert timing["open"]["n"] == 400 and timing["open"]["median"] == pytest.approx(2.0)
    assert timing["sit"]["median"] == pytest.approx(4.0)
    order = _param(fit, "order.activity_order")
    assert order["tag"] == "simulated" and order["value"]["first"] == {"wake_up": 1.0}
    assert order["value"]["successor"]["breakfast"] == {"wash_dishes_breakfast": 1.0}
    assert order["value"]["to_vocabulary"]["breakfast"] == "eating"
    assert _param(fit, "order.precedence")["value"]["wake_up"]["breakfast"] == 1.0
    terminal = _param(fit, "terminal.end_state")["value"]
    assert terminal["by_object"]["plate"]["end"] and 0 < terminal["moved_share"] < 0.2


def test_absent_sources_fall_back_to_authored_values(fit):
    authored = priors.authored_values()
    for name in ("occupancy.room_hour_share", "activity.duration_s", "fixture.openings_per_run"):
        p = _param(fit, name)
        assert (p["status"], p["tag"]) == ("fallback", "authored")
        assert p["provenance"]["fallback_reason"].startswith("source '") and "absent" in p["provenance"]["fallback_reason"]
        assert p["value"] == priors.rounded(authored[name]["value"])
    assert fit.doc["sources"]["casas"] == {"status": "absent", "n_events": 0, "files": []}
    assert fit.doc["sources"]["hd_epic"]["status"] == "present"
    # ParaHome has no object transforms upstream: displacement is authored, and says why
    disp = _param(fit, "displacement.move_m")
    assert disp["status"] == "fallback" and "fewer than" in disp["provenance"]["fallback_reason"]


def test_document_validates_and_is_byte_stable(fit, tables, tmp_path):
    a = priors.write_priors(fit, tmp_path / "a.json")
    again = priors.fit_priors({n: r.table for n, r in tables.items()}, {n: list(r.files) for n, r in tables.items()})
    b = priors.write_priors(again, tmp_path / "b.json")
    assert a.read_bytes() == b.read_bytes()
    doc = priors.load_priors(a)
    assert list(doc) == sorted(doc)
    assert priors.parameter(doc, "handling.hold_time_s")["n"] == 18_412


def test_changing_the_events_changes_the_prior(tables):
    table = tables["hd_epic"].table
    half = table.filter(pc.is_in(table["household"], value_set=pa.array(["P01", "P02", "P03"])))
    full = priors.fit_priors({"hd_epic": table})
    part = priors.fit_priors({"hd_epic": half})
    a, b = (f.doc["parameters"]["handling.hold_time_s"] for f in (full, part))
    assert b["provenance"]["n_records"] < a["provenance"]["n_records"]
    assert a["value"]["median"] != b["value"]["median"]
    tiny = priors.fit_priors({"hd_epic": table.slice(0, 3)})
    p = tiny.doc["parameters"]["handling.hold_time_s"]
    assert p["status"] == "fallback" and "fewer than 5" in p["provenance"]["fallback_reason"]


def test_usage_rows_point_at_the_records_used(fit, tables):
    rows = fit.usage["hd_epic"]["handling.hold_time_s"]
    kinds = set(np.asarray(tables["hd_epic"].table.column("event_kind").to_pylist())[rows])
    assert kinds == {"object_move"}
    assert "handling.hold_time_s" not in fit.usage.get("casas", {})


def test_casas_occupancy_from_sources_a_adapter(sources_root):
    res = ingest_source("casas", sources_root / "casas")
    doc = priors.fit_priors({"casas": res.table}).doc["parameters"]
    occ = doc["occupancy.room_hour_share"]
    assert occ["status"] == "fitted" and occ["tag"] == "measured"
    assert occ["value"]["bedroom"][3] > 0.8  # nights are spent in the bedroom
    hours = np.array(list(occ["value"].values())).sum(axis=0)
    assert np.allclose(hours[hours > 0], 1.0, atol=1e-5)
    session = doc["occupancy.session_duration_s"]["value"]
    assert 300 < session["median"] < 900  # CASAS AL bouts split at 900 s: median 9.3 min
    sleep = doc["schedule.sleep_anchors"]["value"]["bedtime"]
    assert abs(sleep["mean_h"] - 22.9) < 0.5


def test_statistics_helpers():
    mean = priors.circular_hour(np.array([23.0, 1.0]))["mean_h"]
    assert min(mean, 24 - mean) < 1e-6
    assert sum(priors.hour_share(np.array([0, 5, 5, 23]))) == pytest.approx(1.0)
    x = np.exp(np.linspace(-2, 2, 2001) + 3.0)
    ln = priors.lognormal(x)
    assert ln["mu"] == pytest.approx(3.0, abs=1e-6) and ln["median"] == pytest.approx(np.exp(3.0), rel=1e-3)
    assert json.dumps(priors.rounded({"b": np.float32(0.1), "a": [np.int64(2)]})) == '{"b": 0.1, "a": [2]}'


@pytest.mark.slow
def test_aras_activity_context_from_sources_a_adapter(sources_root):
    res = ingest_source("aras", sources_root / "aras")
    doc = priors.fit_priors({"aras": res.table}).doc["parameters"]
    co = doc["activity.co_activity"]["value"]["by_household"]
    # research/household-generation.md 3.1: same non-Other label 35.7 % (A) and 73.9 % (B) of the time
    assert co["house_a"] == pytest.approx(0.357, abs=0.03) and co["house_b"] == pytest.approx(0.739, abs=0.03)
    for name in ("activity.hour_profile", "activity.duration_s", "activity.successor", "activity.room_context",
                 "activity.episodes_per_day"):
        assert doc[name]["status"] == "fitted" and doc[name]["tag"] == "measured", name
    assert doc["activity.successor"]["value"]["meal_preparation"]["eating"] > 0.4
    assert doc["activity.room_context"]["value"]["meal_preparation"]["kitchen"] > 0.5


def test_committed_priors_document_is_current():
    """manifests/priors/priors.json (from `evoworld sources accounting`) has every parameter."""
    doc = priors.load_priors()
    assert set(doc["parameters"]) == {p.name for p in priors.PARAMETERS}
    for name, p in doc["parameters"].items():
        assert (p["status"] == "fallback") == (p["tag"] == "authored"), name
        assert (p["provenance"]["n_records"] > 0) == (p["status"] == "fitted"), name
