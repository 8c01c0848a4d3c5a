"""The one module that writes and reads files: atomic, stamped, public/private kept apart.

Every write goes to a temporary file in the destination folder, is fsynced, then renamed
over the target, so a crash (exception, Ctrl-C, SIGKILL) never leaves a half-written file.
Parquet files carry schema id/version, config hash and code version in their metadata and
are checked on read. A table written to the ``public`` tree may only hold columns whose
schema visibility is ``public``: anything else is refused with the column named.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from . import __version__, schemas
from .errors import ManifestMismatchError, SchemaError, VisibilityError, describe

#: Trees a file can belong to; what each may hold.
TREES = {
    "public": {"public"},
    "private": {"public", "private", "analysis"},
    "analysis": {"public", "analysis"},
    "internal": {"public", "private", "analysis"},  # build-internal caches, never released
}

#: Parquet writer settings fixed so the same table always gives the same bytes.
_PARQUET_OPTS = dict(compression="zstd", compression_level=3, use_dictionary=True,
                     write_statistics=True, version="2.6", data_page_version="1.0")


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


UMASK = _current_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path beside ``path``; on success fsync + rename it into place."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    for stale in target.parent.glob(f".{target.name}.*.tmp"):  # left by a killed writer
        stale.unlink(missing_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.fchmod(fd, 0o666 & ~UMASK)  # mkstemp makes 0600; outputs are meant to be shared
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every filesystem lets a folder be fsynced
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def canonical_json(doc: Any) -> str:
    """Deterministic JSON: sorted keys, two-space indent, trailing newline."""
    return json.dumps(doc, sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def atomic_write_json(path: str | os.PathLike, doc: Any, *, schema: str | None = None) -> Path:
    """Write ``doc`` as canonical JSON; validate it against ``schema`` first when given."""
    if schema is not None:
        schemas.validate_document(schema, doc, where=str(path))
    return atomic_write_text(path, canonical_json(doc))


def read_json(path: str | os.PathLike, *, schema: str | None = None) -> Any:
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        msg = describe("file not found", file=p, fix="build it first or check the path")
        raise SchemaError(msg) from exc
    except json.JSONDecodeError as exc:
        msg = describe("not valid JSON", file=p, line=exc.lineno, expected="JSON", found=exc.msg)
        raise SchemaError(msg) from exc
    if schema is not None:
        schemas.validate_document(schema, doc, where=str(p))
    return doc


#: The one split whose public files may hold training labels, and the one schema whose
#: ``analysis`` columns are training labels (elsewhere they are build-side analysis).
LABELLED_SPLIT = "train"
LABEL_SCHEMA = "episode_public"


def check_visibility(table: pa.Table, schema: str, tree: str, *, where: str, split: str | None = None) -> None:
    """Refuse columns whose visibility is not allowed in ``tree`` (names the column).

    A public episode file may carry an ``analysis`` column (a training label) when it is all
    null, or when it belongs to the train split: ``split`` names the split of the file.
    """
    if tree not in TREES:
        msg = f"unknown tree '{tree}' for {where}; expected one of {sorted(TREES)}"
        raise SchemaError(msg)
    vis = schemas.visibility(schema)
    for col in table.column_names:
        v = vis.get(col)
        if v is None:
            msg = describe("column not in schema", file=where, field=col,
                           expected=f"a property of schema '{schema}'", found=col)
            raise SchemaError(msg)
        if tree == "public" and v == "analysis" and schema == LABEL_SCHEMA:
            if split != LABELLED_SPLIT and table.column(col).null_count != table.num_rows:
                msg = describe(f"refusing to write training labels to a public {split or 'unsplit'} file",
                               file=where, field=col, expected=f"values only in {LABELLED_SPLIT} files",
                               found=f"{table.num_rows - table.column(col).null_count} labelled rows",
                               fix="null the column outside the train split (the answers of val and test "
                                   "are private)")
                raise VisibilityError(msg)
            continue
        if v not in TREES[tree]:
            msg = describe(f"refusing to write a {v} column to the {tree} tree", file=where,
                           field=col, expected=f"only {sorted(TREES[tree])} columns",
                           found=v, fix=f"drop '{col}' or write this table to the private tree")
            raise VisibilityError(msg)


def write_table(table: pa.Table, path: str | os.PathLike, *, schema: str, tree: str,
                config_hash: str = "", extra: dict[str, str] | None = None, split: str | None = None) -> Path:
    """Write ``table`` (conformed to ``schema``) as Parquet, atomically, with stamped metadata.

    For the public tree, pass a table holding only public columns: private columns are
    refused, not silently dropped, so a caller's mistake is loud. ``split`` is the split the
    file belongs to (training labels are allowed in train files only).
    """
    where = str(path)
    check_visibility(table, schema, tree, where=where, split=split)
    full = schemas.arrow_schema(schema)
    expected = pa.schema([full.field(c) for c in full.names if c in table.column_names])
    try:
        table = table.select(expected.names).cast(expected, safe=True)
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        msg = f"{where}: table does not fit schema '{schema}': {exc}"
        raise SchemaError(msg) from exc
    meta = {"tree": tree, "config_hash": config_hash, "code_version": __version__}
    meta.update(extra or {})
    table = table.replace_schema_metadata(schemas.stamp(schema, meta))
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, **_PARQUET_OPTS)
    return Path(path)


def drop_rows(path: str | os.PathLike, column: str, values: set[str]) -> int:
    """Rewrite a Parquet file without the rows whose ``column`` is in ``values`` (schema and
    stamped metadata kept, atomically); returns the rows dropped (0: the file is untouched)."""
    import pyarrow.compute as pc

    t = pq.read_table(path)
    drop = pc.is_in(t[column], pa.array(sorted(values), t.schema.field(column).type))
    n = int(pc.sum(drop).as_py() or 0)
    if n:
        with atomic_path(path) as tmp:
            pq.write_table(t.filter(pc.invert(drop)), tmp, **_PARQUET_OPTS)
    return n


def read_table(path: str | os.PathLike, *, schema: str | None = None,
               config_hash: str | None = None) -> pa.Table:
    """Read a Parquet file written by :func:`write_table`, checking its stamp."""
    p = Path(path)
    if not p.is_file():
        msg = describe("file not found", file=p, fix="build it first or check the path")
        raise SchemaError(msg)
    table = pq.read_table(p)
    stamp = schemas.read_stamp(table.schema, where=str(p))
    if schema is not None:
        if stamp.get("schema") != schema or stamp.get("schema_version") != schemas.schema_version(schema):
            msg = describe("file was written for another schema", file=p,
                           expected=f"{schema} v{schemas.schema_version(schema)}",
                           found=f"{stamp.get('schema')} v{stamp.get('schema_version')}",
                           fix="rebuild the file with this version of evoworld-build")
            raise ManifestMismatchError(msg)
        full = schemas.arrow_schema(schema)
        for name in table.column_names:
            if not full.field(name).type.equals(table.schema.field(name).type):
                msg = describe("column type differs from schema", file=p, field=name,
                               expected=str(full.field(name).type),
                               found=str(table.schema.field(name).type))
                raise SchemaError(msg)
    if config_hash is not None and stamp.get("config_hash") != config_hash:
        msg = describe("file was built with another configuration", file=p,
                       expected=config_hash, found=stamp.get("config_hash"),
                       fix="rebuild (the stage cache does this automatically)")
        raise ManifestMismatchError(msg)
    return table


def file_stamp(path: str | os.PathLike) -> dict[str, str]:
    """The evoworld metadata of a Parquet file without reading its data."""
    return schemas.read_stamp(pq.read_schema(path), where=str(path))
