"""The paired-world ceiling: hand-made timelines with a known answer, and a real quick build."""

from __future__ import annotations

import shutil

import pyarrow as pa
import pytest
from click.testing import CliRunner

from evoworld_build import ceiling, cli, evaluator
from evoworld_build.errors import EvaluationError
from tests.evaluation_fixtures import built_scene

H = 3600.0
DAY = 86400.0
P = ceiling.CeilingParams(grid_s=900.0, grid_hours=(5.0, 24.0), hour_bin_h=2.0)


def _daily_cycle(days: int) -> tuple[pa.Table, pa.Table]:
    """A mug that goes shelf -> table at 08:00 and back at 20:00 every day, seen at 07:00 only."""
    t, frm, to = [], [], []
    for d in range(days):
        t += [d * DAY + 8 * H, d * DAY + 20 * H]
        frm += ["st_shelf", "st_table"]
        to += ["st_table", "st_shelf"]
    events = pa.table({"t": t, "object_id": ["obj_mug"] * len(t), "from_state": frm, "to_state": to})
    obs = pa.table({"t": [d * DAY + 7 * H for d in range(days)], "object_id": ["obj_mug"] * days,
                    "state_id": ["st_shelf"] * days, "outcome": ["seen"] * days})
    return events, obs


def test_clock_table_knows_the_daily_cycle_that_last_seen_misses():
    events, obs = _daily_cycle(10)
    tl, sight = ceiling.timelines(events), ceiling.sightings(obs)
    # 10:00 queries: the 07:00 sighting says shelf, the mug is on the table since 08:00
    eps = [("obj_mug", d * DAY + 10 * H, "st_table", "routine") for d in range(10)]
    out = ceiling.score_world(eps, tl, sight, 10, P)
    assert out["all"]["n"] == 10
    assert out["all"]["last_seen"] == 0
    assert out["all"]["clock_table"] == 10
    assert out["changed"]["next_state"] == 10  # after the shelf comes the table
    # the same clock time a day earlier was the table too, except on day 0 (no yesterday)
    assert out["changed"]["yesterday"] == 9


def test_held_out_changes_credit_the_clock_only_where_the_hour_names_the_place():
    """shelf -> table 08-12 h, shelf -> desk 14-20 h, every day; seen on the shelf at 07:00."""
    t, frm, to = [], [], []
    for d in range(10):
        t += [d * DAY + h * H for h in (8, 12, 14, 20)]
        frm += ["st_shelf", "st_table", "st_shelf", "st_desk"]
        to += ["st_table", "st_shelf", "st_desk", "st_shelf"]
    events = pa.table({"t": t, "object_id": ["obj_mug"] * len(t), "from_state": frm, "to_state": to})
    obs = pa.table({"t": [d * DAY + 7 * H for d in range(10)], "object_id": ["obj_mug"] * 10,
                    "state_id": ["st_shelf"] * 10, "outcome": ["seen"] * 10})
    out = ceiling.held_out_changes(ceiling.timelines(events), ceiling.sightings(obs), {"obj_mug": "routine"},
                                   range(0, 8), range(8, 10), P)
    per_day = (4 + 6) * 4  # changed 15-min grid times a day: 4 h on the table, 6 h on the desk
    assert out["all"]["n"] == out["routine"]["n"] == 2 * per_day
    assert out["all"]["with_time"] == 2 * per_day  # the hour says table or desk
    assert out["all"]["without_time"] == 2 * 6 * 4  # without it, always the desk (the longer stay)


def test_clock_table_falls_back_to_last_seen_without_truth_for_the_key():
    events, obs = _daily_cycle(3)
    # an object with sightings but no events: its table cells are empty, so the ceiling is Last Seen
    obs = pa.concat_tables([obs, pa.table({"t": [7 * H], "object_id": ["obj_book"], "state_id": ["st_desk"],
                                           "outcome": ["seen"]})])
    out = ceiling.score_world([("obj_book", 12 * H, "st_desk", "stable")], ceiling.timelines(events),
                              ceiling.sightings(obs), 3, P)
    assert (out["all"]["last_seen"], out["all"]["clock_table"]) == (1, 1)
    assert "changed" not in out


def test_not_seen_rows_are_not_sightings():
    obs = pa.table({"t": [1.0, 2.0], "object_id": ["o", "o"], "state_id": ["st_a", None],
                    "outcome": ["seen", "not_seen"]})
    t, s = ceiling.sightings(obs)["o"]
    assert t.tolist() == [1.0] and s.tolist() == ["st_a"]


def test_ceiling_of_a_real_build_scores_every_navigation_episode():
    scene = built_scene()
    rep = ceiling.ceiling(scene)
    n_eps = {v: 0 for v in ceiling.VARIANTS}
    for split in ceiling.SPLITS:
        eps = evaluator.load_episodes(scene, split, ceiling.PROTOCOLS, with_history=False)
        for row in eps.public:
            n_eps[eps.private[row["episode_id"]]["world_variant"]] += 1
    for v in ceiling.VARIANTS:
        assert rep["worlds"][v]["all"]["n"] == n_eps[v] > 0
        for row in rep["worlds"][v].values():
            assert all(0.0 <= x <= 100.0 for k, x in row.items() if k != "n" and x is not None)
    seq = [rep["worlds"][v]["changed"]["next_state"] for v in ("routine", "random")]
    assert rep["sequence_gap"] == pytest.approx(seq[0] - seq[1], abs=0.051)
    yday = [rep["worlds"][v]["changed"]["yesterday"] for v in ("routine", "random")]
    assert rep["yesterday_gap"] == pytest.approx(yday[0] - yday[1], abs=0.051)
    # the static world has no events: the clock table can only repeat the last sighting
    assert rep["gain"]["static"] == 0.0
    # held out: only the moving worlds, every changed grid time counted once per stratum
    assert set(rep["held_out"]) == {"routine", "random"}
    for strata in rep["held_out"].values():
        assert strata["all"]["n"] == sum(r["n"] for s, r in strata.items() if s != "all") > 0
        assert 0.0 <= strata["all"]["with_time"] <= 100.0
    assert rep["held_out_gap"] == pytest.approx(
        rep["held_out"]["routine"]["all"]["with_time"] - rep["held_out"]["random"]["all"]["with_time"], abs=0.051)
    # moving worlds: the table is fitted on the truth, so it never does worse than Last Seen by much
    assert rep["worlds"]["routine"]["all"]["clock_table"] >= rep["worlds"]["routine"]["all"]["last_seen"] - 2.0


def test_cli_prints_the_table_and_names_a_missing_stage(tmp_path):
    scene = built_scene()
    result = CliRunner().invoke(cli.main, ["world", "ceiling", "--build", str(scene), "--json", str(tmp_path / "c.json")])
    assert result.exit_code == 0, result.output
    assert "gain of the clock table over Last Seen" in result.output
    assert "sequence gap" in result.output
    assert (tmp_path / "c.json").is_file()
    broken = tmp_path / "broken" / scene.name
    shutil.copytree(scene, broken, ignore=shutil.ignore_patterns("random.parquet"))
    with pytest.raises(EvaluationError, match="random.parquet"):
        ceiling.ceiling(broken)
