"""Running an adapter: discover files, stream events, checksum inputs, keep the quarantine.

This is the one place that drives adapters; the CLI (``evoworld sources ...``), the
accounting and the priors fit all go through :func:`ingest_source`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

import adapters
from adapters.base import EVENT_FIELDS, Quarantine, SourceEvent, Unmapped

from . import schemas

#: Events are turned into Arrow in batches of this many rows, so memory stays bounded.
BATCH_ROWS = 50_000


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


@dataclass
class IngestResult:
    """Everything one adapter run produced."""

    source: str
    root: Path
    table: pa.Table  # source_event schema, files in discovery order (within a file, adapter order)
    quarantine: Quarantine
    unmapped: Unmapped
    files: dict[str, dict] = field(default_factory=dict)  # rel -> {bytes, sha256, events, raw_rows}

    @property
    def n_events(self) -> int:
        return self.table.num_rows


def events_to_table(events: list[SourceEvent]) -> pa.Table:
    """Arrow table of the ``source_event`` schema from event records."""
    cols = {name: [getattr(e, name) for e in events] for name in EVENT_FIELDS}
    table = pa.Table.from_pydict(cols)
    return schemas.conform("source_event", table) if events else schemas.empty_table("source_event")


def ingest_source(name: str, root: Path, *, strict: bool = False,
                  files: list[Path] | None = None) -> IngestResult:
    """Run adapter ``name`` over every file it discovers under ``root`` (or over ``files``)."""
    adapter = adapters.get(name)
    quarantine = Quarantine(source=name, strict=strict)
    unmapped = Unmapped()
    batches: list[pa.Table] = []
    buffer: list[SourceEvent] = []
    inventory: dict[str, dict] = {}
    for path in files if files is not None else adapter.discover(root):
        rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)
        fast = adapter.file_table(path, root, quarantine, unmapped)
        if fast is not None:
            if buffer:  # keep file order: flush what earlier files produced
                batches.append(events_to_table(buffer))
                buffer = []
            batches.append(schemas.conform("source_event", fast, where=rel))
            count = fast.num_rows
        else:
            count = 0
            for event in adapter.iter_events(path, root, quarantine, unmapped):
                buffer.append(event)
                count += 1
                if len(buffer) >= BATCH_ROWS:
                    batches.append(events_to_table(buffer))
                    buffer = []
        inventory[rel] = {"bytes": path.stat().st_size, "sha256": file_sha256(path), "events": count,
                          "raw_rows": adapter.raw_rows.get(rel)}
    if buffer:
        batches.append(events_to_table(buffer))
    table = pa.concat_tables(batches) if batches else schemas.empty_table("source_event")
    return IngestResult(name, root, table, quarantine, unmapped, inventory)
