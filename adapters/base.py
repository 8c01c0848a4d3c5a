"""What every source adapter is: discovery kept apart from parsing, events out, quarantine counted.

An adapter turns one raw source dataset into :class:`SourceEvent` records (the
``source_event`` schema). ``discover(root)`` lists the raw files it can read under the
source root; ``iter_events(path, ...)`` streams one file. Malformed rows never vanish:
they go to :class:`Quarantine`, counted by reason with their first line numbers, and
``strict=True`` turns the first one into a :class:`SourceFormatError`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import ClassVar

import pyarrow as pa

from evoworld_build.errors import ConfigError, SourceFormatError, describe


@dataclass(frozen=True, slots=True)
class SourceEvent:
    """One normalized event; field meanings are in ``schemas/source_event.schema.json``."""

    event_key: str
    source: str
    dataset: str
    household: str
    event_kind: str
    time_basis: str
    t_start: datetime
    measurement: str
    prov_file: str
    prov_index: int
    session: str | None = None
    t_end: datetime | None = None
    duration_s: float | None = None
    day_index: int | None = None
    weekday: int | None = None
    activity: str | None = None
    activity_raw: str | None = None
    actor: str | None = None
    actor_context: str | None = None
    room: str | None = None
    room_raw: str | None = None
    object_category: str | None = None
    object_raw: str | None = None
    object_instance: str | None = None
    verb: str | None = None
    from_state: str | None = None
    to_state: str | None = None
    sensor_id: str | None = None
    value_raw: str | None = None
    displacement_m: float | None = None
    prov_upstream_id: str | None = None

    def to_row(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


#: Column order of the source_event schema, for building tables from events.
EVENT_FIELDS = tuple(f.name for f in dataclasses.fields(SourceEvent))


@functools.cache
def adapter_parameters(adapter_dir: Path) -> dict:
    """``<adapter_dir>/parameters.json``: the adapter's numbers, each with tag and provenance."""
    path = Path(adapter_dir) / "parameters.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError) as exc:
        msg = describe("adapter parameter file missing or not JSON", file=path, found=str(exc),
                       fix="restore it from git")
        raise ConfigError(msg) from exc


def adapter_parameter(adapter_dir: Path, name: str):
    """One value of :func:`adapter_parameters`."""
    return adapter_parameters(Path(adapter_dir))[name]["value"]


#: A quarantine reason with this prefix is a repair: the row was fixed and kept.
REPAIRED_PREFIX = "repaired:"


@dataclass
class Quarantine:
    """Malformed input, counted by reason; the first few locations kept for the report.

    ``strict`` raises at the first problem instead (the CLI's ``--strict``).
    """

    source: str
    strict: bool = False
    keep_first: int = 5
    counts: Counter = field(default_factory=Counter)
    first_locations: dict[str, list[str]] = field(default_factory=dict)

    def add(self, reason: str, file: str | Path, index: int, found: object = None,
            expected: str | None = None) -> None:
        """Record one quarantined row (``index``: 1-based line or 0-based record)."""
        if self.strict:
            msg = describe(f"{self.source}: {reason}", file=file, line=index,
                           expected=expected, found=found,
                           fix="repair the row, or run without --strict to quarantine it")
            raise SourceFormatError(msg)
        self.counts[reason] += 1
        locs = self.first_locations.setdefault(reason, [])
        if len(locs) < self.keep_first:
            locs.append(f"{file}:{index}")

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    @property
    def repaired(self) -> int:
        """Rows kept after a documented repair (reasons prefixed ``repaired:``)."""
        return sum(n for r, n in self.counts.items() if r.startswith(REPAIRED_PREFIX))

    @property
    def dropped(self) -> int:
        """Rows (or annotations) that did not become events."""
        return self.total - self.repaired

    def to_dict(self) -> dict:
        return {
            "total": self.total,
            "dropped": self.dropped,
            "repaired": self.repaired,
            "by_reason": {r: {"count": n, "first": self.first_locations.get(r, [])}
                          for r, n in sorted(self.counts.items())},
        }


@dataclass
class Unmapped:
    """Raw vocabulary terms with no alias, counted, so the accounting can report them."""

    counts: Counter = field(default_factory=Counter)

    def add(self, kind: str, term: str) -> None:
        self.counts[(kind, term)] += 1

    def to_dict(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        for (kind, term), n in sorted(self.counts.items()):
            out.setdefault(kind, {})[term] = n
        return out


class Adapter(ABC):
    """Base class of the six source adapters (and of any adapter an author adds)."""

    #: Registry name, also the ``source`` column value.
    name: ClassVar[str]
    #: Folder under ``shared/sources`` holding this source's raw files.
    folder: ClassVar[str]
    #: What the paper uses the source for (source table), for the accounting report.
    role: ClassVar[str]

    @abstractmethod
    def discover(self, root: Path) -> list[Path]:
        """Raw files this adapter reads under ``root`` (the source folder), sorted."""

    def __init__(self) -> None:
        #: Raw records read per file (relative path -> count): the accounting's N_raw.
        self.raw_rows: dict[str, int] = {}

    @abstractmethod
    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        """Stream the events of one raw file; bad rows go to ``quarantine``."""

    def file_table(self, path: Path, root: Path, quarantine: Quarantine,
                   unmapped: Unmapped) -> pa.Table | None:
        """Optional fast path: the same events as one ``source_event`` table.

        Adapters whose files are large and columnar (ARAS) build the table column-wise
        instead of one Python object per event; the default returns None, meaning
        "use :meth:`iter_events`".
        """
        del path, root, quarantine, unmapped
        return None
