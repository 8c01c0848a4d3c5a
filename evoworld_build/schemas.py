"""Schemas are the source of truth: JSON Schema files under ``schemas/`` define every record.

Each property carries ``x-arrow-type`` (e.g. ``int64``, ``list<float64>``,
``timestamp[us]``, ``fixed_size_list<float64,3>``), ``x-visibility``
(``public``/``private``/``analysis``) and ``x-unit`` where it has one. This module
derives the pyarrow schema from the file, validates JSON documents with jsonschema and
Arrow tables by schema equality, and stamps schema id + version into file metadata.
"""

from __future__ import annotations

import functools
import json
import re
from pathlib import Path
from typing import Any

import pyarrow as pa

from .config import SCHEMAS_DIR
from .errors import SchemaError, UsageError, describe

VISIBILITIES = ("public", "private", "analysis")
METADATA_KEY = b"evoworld"

_SIMPLE_TYPES: dict[str, pa.DataType] = {
    "string": pa.string(),
    "large_string": pa.large_string(),
    "binary": pa.binary(),
    "bool": pa.bool_(),
    "int8": pa.int8(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "uint8": pa.uint8(),
    "uint16": pa.uint16(),
    "uint32": pa.uint32(),
    "uint64": pa.uint64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "date32": pa.date32(),
    # Nested documents inside JSON manifests; stored as JSON text when put in a table.
    "json": pa.string(),
}


def parse_arrow_type(text: str) -> pa.DataType:
    """Parse the ``x-arrow-type`` notation into a pyarrow type.

    Examples
    --------
    >>> parse_arrow_type("list<float64>")
    ListType(list<item: double>)
    >>> parse_arrow_type("fixed_size_list<float64,3>")
    FixedSizeListType(fixed_size_list<item: double>[3])
    >>> parse_arrow_type("timestamp[us]")
    TimestampType(timestamp[us])
    """
    t = text.replace(" ", "")
    if t in _SIMPLE_TYPES:
        return _SIMPLE_TYPES[t]
    if m := re.fullmatch(r"timestamp\[(s|ms|us|ns)(?:,tz=([^\]]+))?\]", t):
        return pa.timestamp(m.group(1), tz=m.group(2))
    if m := re.fullmatch(r"fixed_size_list<(.+),(\d+)>", t):
        return pa.list_(parse_arrow_type(m.group(1)), int(m.group(2)))
    if m := re.fullmatch(r"list<(.+)>", t):
        return pa.list_(parse_arrow_type(m.group(1)))
    if m := re.fullmatch(r"dictionary<(.+)>", t):
        return pa.dictionary(pa.int32(), parse_arrow_type(m.group(1)))
    msg = describe("unknown x-arrow-type", expected="a type such as int64, string, list<float64>, "
                   "timestamp[us]", found=text, fix="use one of the notations in evoworld_build/schemas.py")
    raise SchemaError(msg)


def available() -> list[str]:
    """Names of every schema file (``source_event`` for ``source_event.schema.json``)."""
    return sorted(p.name.removesuffix(".schema.json") for p in SCHEMAS_DIR.glob("*.schema.json"))


def schema_path(name: str) -> Path:
    return SCHEMAS_DIR / f"{name}.schema.json"


@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    """The JSON Schema document for record type ``name``."""
    path = schema_path(name)
    if not path.is_file():
        msg = f"unknown schema '{name}': no file {path}. Available: {', '.join(available())}"
        raise UsageError(msg)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        msg = describe("schema file is not valid JSON", file=path, line=exc.lineno,
                       expected="a JSON Schema document", found=exc.msg)
        raise SchemaError(msg) from exc


def schema_id(name: str) -> str:
    return load_schema(name)["$id"]


def schema_version(name: str) -> str:
    return load_schema(name)["x-schema-version"]


def properties(name: str) -> dict[str, dict[str, Any]]:
    """Property name -> property schema, in file order (which is the column order)."""
    return load_schema(name)["properties"]


def visibility(name: str) -> dict[str, str]:
    """Column -> ``public`` / ``private`` / ``analysis``."""
    return {col: spec["x-visibility"] for col, spec in properties(name).items()}


def columns_with(name: str, vis: str) -> list[str]:
    return [col for col, v in visibility(name).items() if v == vis]


@functools.cache
def arrow_schema(name: str) -> pa.Schema:
    """The pyarrow schema derived from the schema file (required -> not nullable)."""
    doc = load_schema(name)
    required = set(doc.get("required", ()))
    fields = []
    for col, spec in doc["properties"].items():
        meta = {"visibility": spec["x-visibility"]}
        if "x-unit" in spec:
            meta["unit"] = spec["x-unit"]
        fields.append(pa.field(col, parse_arrow_type(spec["x-arrow-type"]),
                               nullable=col not in required, metadata=meta))
    return pa.schema(fields)


def empty_table(name: str) -> pa.Table:
    return arrow_schema(name).empty_table()


def table_from_rows(name: str, rows: list[dict[str, Any]]) -> pa.Table:
    """Build a table of record type ``name`` from row dicts (missing keys become null)."""
    schema = arrow_schema(name)
    cols = {f.name: [r.get(f.name) for r in rows] for f in schema}
    try:
        return pa.Table.from_pydict(cols, schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        msg = f"rows do not fit schema '{name}': {exc}"
        raise SchemaError(msg) from exc


def check_table(name: str, table: pa.Table, *, where: str = "table") -> None:
    """Raise :class:`SchemaError` naming the first column that differs from the schema."""
    expected = arrow_schema(name)
    got_names, exp_names = table.schema.names, expected.names
    if got_names != exp_names:
        missing = [c for c in exp_names if c not in got_names]
        extra = [c for c in got_names if c not in exp_names]
        msg = (f"{where}: columns do not match schema '{name}': missing {missing}, unexpected {extra}"
               + ("" if missing or extra else f", order {got_names} instead of {exp_names}"))
        raise SchemaError(msg)
    for exp, got in zip(expected, table.schema, strict=True):
        if not exp.type.equals(got.type):
            msg = describe("column type differs from schema", file=where, field=got.name,
                           expected=f"{exp.type} (schema '{name}')", found=str(got.type))
            raise SchemaError(msg)
        if not exp.nullable and table.column(got.name).null_count:
            msg = describe("required column has nulls", file=where, field=got.name,
                           expected="no nulls", found=f"{table.column(got.name).null_count} nulls")
            raise SchemaError(msg)


def conform(name: str, table: pa.Table, *, where: str = "table") -> pa.Table:
    """Reorder and cast ``table`` to the derived schema; unknown or missing columns raise."""
    expected = arrow_schema(name)
    if set(table.schema.names) != set(expected.names):
        check_table(name, table, where=where)  # raises, naming missing/unexpected columns
    try:
        out = table.select(expected.names).cast(expected, safe=True)
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError) as exc:
        msg = f"{where}: cannot cast to schema '{name}': {exc}"
        raise SchemaError(msg) from exc
    check_table(name, out, where=where)
    return out


def validate_document(name: str, doc: Any, *, where: str = "document") -> None:
    """Validate a JSON document against schema ``name``; the message lists every problem."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(load_schema(name))
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"  - at /{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in errors[:20]]
        more = f"\n  ... and {len(errors) - 20} more" if len(errors) > 20 else ""
        msg = f"{where} does not match schema '{name}' ({len(errors)} problems):\n" + "\n".join(lines) + more
        raise SchemaError(msg)


def stamp(name: str, extra: dict[str, str] | None = None) -> dict[bytes, bytes]:
    """File-level metadata: schema id and version (plus caller's keys such as config hash)."""
    payload = {"schema": name, "schema_id": schema_id(name), "schema_version": schema_version(name)}
    payload.update(extra or {})
    return {METADATA_KEY: json.dumps(payload, sort_keys=True).encode()}


def read_stamp(schema: pa.Schema, *, where: str = "file") -> dict[str, str]:
    meta = schema.metadata or {}
    if METADATA_KEY not in meta:
        msg = f"{where}: no evoworld metadata; expected a file written by evoworld_build.parquet_io"
        raise SchemaError(msg)
    return json.loads(meta[METADATA_KEY])
