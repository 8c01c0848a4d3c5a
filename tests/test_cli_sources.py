"""``evoworld sources list|ingest|stats|accounting`` through click's CliRunner."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from evoworld_build import priors
from evoworld_build.cli import EvoWorldGroup
from evoworld_build.cli_sources import sources_group
from evoworld_build.config import ADAPTERS_DIR
from evoworld_build.parquet_io import read_table


@pytest.fixture
def cli() -> click.Group:
    """The group as the top-level CLI mounts it (errors become one line and exit 1)."""
    return EvoWorldGroup(commands={"sources": sources_group})


def test_list_shows_every_adapter(cli):
    res = CliRunner().invoke(cli, ["sources", "list"])
    assert res.exit_code == 0, res.output
    for name in ("hd_epic", "parahome", "homer", "casas", "aras", "opportunity"):
        assert name in res.output
    assert "sources/hd-epic" in res.output and "present (18 files)" in res.output


def test_ingest_writes_source_event_parquet(cli, tmp_path):
    res = CliRunner().invoke(cli, ["sources", "ingest", "--source", "parahome", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    table = read_table(tmp_path / "sources" / "parahome" / "events.parquet", schema="source_event")
    assert table.num_rows == 1_415
    assert "parahome: 1,415 events" in res.output and "nothing quarantined" in res.output


def test_stats_prints_kinds_and_unmapped(cli):
    res = CliRunner().invoke(cli, ["sources", "stats", "--source", "homer"])
    assert res.exit_code == 0, res.output
    assert "object_interaction" in res.output and "unmapped objects" in res.output and "character" in res.output


def test_accounting_prints_the_source_table(cli, tmp_path):
    res = CliRunner().invoke(cli, ["sources", "accounting", "--source", "hd_epic", "--source", "homer",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "N_raw" in res.output and "N_used" in res.output
    assert "21,736" in res.output and "HOMER+ (sim.)" in res.output
    assert "1,400  placeholder track name (object not identified)" in res.output  # quarantine on screen
    manifest = json.loads((tmp_path / "sources" / "hd_epic.json").read_text())
    assert manifest["n_raw"] == 21_736
    doc = priors.load_priors(tmp_path / "priors" / "priors.json")
    assert doc["parameters"]["handling.hold_time_s"]["status"] == "fitted"
    assert doc["parameters"]["occupancy.room_hour_share"]["status"] == "fallback"


def test_strict_stops_with_one_line_error(cli, tmp_path, monkeypatch):
    shutil.copytree(ADAPTERS_DIR / "hd_epic" / "fixtures" / "root", tmp_path / "sources" / "hd-epic")
    monkeypatch.setenv("EVOWORLD_SHARED", str(tmp_path))
    lenient = CliRunner().invoke(cli, ["sources", "ingest", "--source", "hd_epic", "--out", str(tmp_path / "o")])
    assert lenient.exit_code == 0 and "4 quarantined" in lenient.output
    strict = CliRunner().invoke(cli, ["sources", "ingest", "--source", "hd_epic", "--strict"])
    assert strict.exit_code == 1
    assert "error:" in strict.output and "mask without integer frame_number" in strict.output
    assert "mask_info.json:5" in strict.output


def test_unknown_source_is_a_clear_error(cli):
    res = CliRunner().invoke(cli, ["sources", "stats", "--source", "nope"])
    assert res.exit_code == 1 and "no source adapter named 'nope'" in res.output


def test_out_defaults_are_not_the_shared_folder(tmp_path, monkeypatch, cli):
    monkeypatch.setenv("EVOWORLD_OUT", str(tmp_path))
    res = CliRunner().invoke(cli, ["sources", "ingest", "--source", "homer"])
    assert res.exit_code == 0, res.output
    assert Path(tmp_path / "sources" / "homer" / "events.parquet").is_file()
