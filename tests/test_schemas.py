"""Schemas are the source of truth: metaschema, annotations, derived Arrow types."""

from __future__ import annotations

import json

import jsonschema
import pyarrow as pa
import pytest

from evoworld_build import schemas
from evoworld_build.errors import SchemaError

ALL = schemas.available()
REQUIRED_RECORDS = {"source_event", "world_event", "observation", "memory_version", "query",
                    "episode_public", "episode_private", "audit_result", "submission_prediction",
                    "build_manifest", "release_manifest"}


def test_every_record_type_has_a_schema():
    assert REQUIRED_RECORDS <= set(ALL)


@pytest.mark.parametrize("name", ALL)
def test_schema_is_valid_2020_12(name):
    doc = schemas.load_schema(name)
    assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(doc)
    assert doc["$id"] == f"urn:evoworld:schema:{name}"
    assert doc["x-schema-version"].count(".") == 2


@pytest.mark.parametrize("name", ALL)
def test_every_property_is_annotated(name):
    for col, spec in schemas.properties(name).items():
        assert spec.get("description"), f"{name}.{col} has no description"
        assert spec.get("x-visibility") in schemas.VISIBILITIES, f"{name}.{col} visibility"
        schemas.parse_arrow_type(spec["x-arrow-type"])  # raises on unknown notation


@pytest.mark.parametrize("name", ALL)
def test_required_columns_exist(name):
    doc = schemas.load_schema(name)
    assert set(doc["required"]) <= set(doc["properties"])


def test_unknown_arrow_type_is_a_clear_error():
    with pytest.raises(SchemaError, match="unknown x-arrow-type.*found 'decimal"):
        schemas.parse_arrow_type("decimal<9>")


def test_derived_schema_nullability_and_metadata():
    s = schemas.arrow_schema("episode_public")
    assert not s.field("episode_id").nullable
    assert s.field("question").nullable
    assert s.field("start_pose").type == pa.list_(pa.float64(), 4)
    assert s.field("query_time").metadata[b"unit"] == b"s"
    assert s.field("episode_id").metadata[b"visibility"] == b"public"


def test_check_table_names_the_differing_column():
    t = schemas.table_from_rows("submission_prediction",
                                [{"episode_id": "e", "state_id": "s", "probability": 1.0}])
    bad = t.set_column(2, "probability", pa.array(["1.0"]))
    with pytest.raises(SchemaError, match="field 'probability'.*expected double"):
        schemas.check_table("submission_prediction", bad)
    with pytest.raises(SchemaError, match=r"missing \['probability'\]"):
        schemas.check_table("submission_prediction", t.drop_columns(["probability"]))


def test_required_nulls_are_rejected():
    t = pa.table({"episode_id": pa.array([None], pa.string()), "state_id": ["s"],
                  "probability": [1.0]})
    with pytest.raises(SchemaError, match="field .episode_id.: required column has nulls"):
        schemas.check_table("submission_prediction", t)


def test_validate_document_lists_every_problem():
    doc = {"schema": "release_manifest", "name": "x", "version": "1.0", "code_version": "0",
           "seed_commitment": "nope", "config_hash": "h", "files": []}
    with pytest.raises(SchemaError) as info:
        schemas.validate_document("release_manifest", doc)
    text = str(info.value)
    assert "2 problems" in text and "/version" in text and "/seed_commitment" in text


def test_schema_files_are_canonical_json():
    for name in ALL:
        raw = schemas.schema_path(name).read_text()
        json.loads(raw)
        assert raw.endswith("\n")
