"""ARAS (Bogazici University): two houses, two residents, one state row per second.

Each day file is a matrix of 86,400 rows x 22 space-separated integers (House A: CRLF,
House B: LF): columns 1-20 are binary sensor states, 21 and 22 the activity ids of
resident 1 and 2 (``research/source-formats.md`` section 2). The adapter

* reads a day with ``pyarrow.csv`` (vectorized; a per-line fallback parser only runs when
  pyarrow rejects the file, so every bad line is quarantined with its line number);
* derives sensor events by diffing consecutive rows per sensor, across day boundaries
  (the previous day's last row is the reference for row 1), so a toggle at midnight is
  neither lost nor duplicated;
* derives activity segments per resident as maximal runs of one id over the days
  concatenated (pyadlml's definition: 1308 / 811 segments in House A). A segment is
  emitted by the file in which it starts, its end found by looking ahead into the next
  days when it runs past midnight;
* places day *n* on a synthetic calendar (``parameters.json``), ``time_basis=synthetic_date``.

Both residents share every sensor, so sensor events carry no actor.
"""

from __future__ import annotations

import functools
import re
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import date, datetime, timedelta
from pathlib import Path

import numpy as np

from adapters.base import (
    Adapter,
    Quarantine,
    SourceEvent,
    Unmapped,
    adapter_parameter,
    adapter_parameters,
)
from adapters.vocab import normalize
from evoworld_build.errors import ConfigError, SourceFormatError, describe

HERE = Path(__file__).resolve().parent
SOURCE = "aras"
N_COLUMNS = 22
DAY_RE = re.compile(r"^DAY_(\d+)\.(csv|txt)$")
README_NAMES = ("README", "README_a.txt", "README_b.txt", "README.txt")
ACTOR_CONTEXT = "two-resident"


# --------------------------------------------------------------------------- parameters

def parameters() -> dict:
    """``parameters.json`` of this adapter (each value with its tag and provenance)."""
    return adapter_parameters(HERE)


def _param(name: str):
    return adapter_parameter(HERE, name)


def house_key(folder_name: str) -> str:
    """``'House A'`` -> ``'house_a'`` (the household id)."""
    return folder_name.strip().lower().replace(" ", "_")


def day_number(path: Path) -> int:
    """Day number from ``DAY_<n>.csv`` / ``DAY_<n>.txt`` (1-based)."""
    m = DAY_RE.match(path.name)
    if not m:
        msg = describe("not an ARAS day file name", file=path, expected="DAY_<n>.csv or DAY_<n>.txt",
                       found=path.name)
        raise SourceFormatError(msg)
    return int(m.group(1))


# --------------------------------------------------------------------------- README legend

@dataclass(frozen=True)
class Sensor:
    column: int  # 1-based column in the day file
    sensor_id: str
    kind: str
    place: str
    room_raw: str | None
    object_raw: str | None


@dataclass(frozen=True)
class Legend:
    sensors: tuple[Sensor, ...]
    activities: dict[int, str]  # id -> README name


def find_readme(house_dir: Path) -> Path:
    for name in README_NAMES:
        if (house_dir / name).is_file():
            return house_dir / name
    msg = describe("ARAS house folder has no README legend", file=house_dir,
                   expected=" or ".join(README_NAMES), found=sorted(p.name for p in house_dir.iterdir())[:8],
                   fix="copy the house's README from the ARAS archive next to its DAY_<n> files")
    raise SourceFormatError(msg)


def _cells(line: str) -> list[str]:
    # README tables use one or more TABs between cells and stray spaces inside them
    return [c.strip() for c in line.split("\t") if c.strip()]


def parse_readme(path: Path) -> tuple[list[tuple[int, str, str, str]], dict[int, str]]:
    """Sensor rows ``(column, id, type, place)`` and activity ids of an ARAS README.

    The sensor table follows the header ``Column  Sensor ID  Sensor Type  Place`` and the
    activity table the header ``ID  ACTIVITY``; cells are separated by runs of TABs.
    """
    lines = path.read_text(encoding="ascii").splitlines()
    sensors: list[tuple[int, str, str, str]] = []
    activities: dict[int, str] = {}
    section = None
    for lineno, line in enumerate(lines, start=1):
        cells = _cells(line)
        if cells[:2] == ["Column", "Sensor ID"]:
            section = "sensors"
            continue
        if cells[:2] == ["ID", "ACTIVITY"]:
            section = "activities"
            continue
        if not cells or not cells[0].isdigit():
            if section == "sensors" and sensors:
                section = None
            continue
        if section == "sensors":
            if len(cells) != 4:
                msg = describe("sensor row must have 4 cells", file=path, line=lineno,
                               expected="column, sensor id, type, place", found=cells)
                raise SourceFormatError(msg)
            sensors.append((int(cells[0]), cells[1], cells[2], cells[3]))
        elif section == "activities":
            if len(cells) != 2:
                msg = describe("activity row must have 2 cells", file=path, line=lineno,
                               expected="id, name", found=cells)
                raise SourceFormatError(msg)
            activities[int(cells[0])] = cells[1]
    n_sensors = _param("sensor_columns")
    if [c for c, *_ in sensors] != list(range(1, n_sensors + 1)):
        msg = describe("README sensor table is not columns 1..20 in order", file=path,
                       expected=list(range(1, n_sensors + 1)), found=[c for c, *_ in sensors])
        raise SourceFormatError(msg)
    if not activities:
        msg = describe("README has no activity table", file=path, expected="'ID<TAB>ACTIVITY' header")
        raise SourceFormatError(msg)
    return sensors, activities


@functools.cache
def _sensor_interpretation() -> dict[tuple[str, str], tuple[str, str | None, str | None]]:
    """``sensors.tsv``: (house, sensor id) -> (README place, room_raw, object_raw)."""
    path = HERE / "sensors.tsv"
    out = {}
    with open(path, encoding="utf-8") as fh:
        rows = [ln.rstrip("\n") for ln in fh if ln.strip() and not ln.startswith("#")]
    for lineno, row in enumerate(rows[1:], start=2):
        cells = row.split("\t")
        if len(cells) != 5:
            msg = describe("sensors.tsv row needs 5 TAB-separated cells", file=path, record=lineno,
                           found=cells)
            raise ConfigError(msg)
        house, sid, place, room, obj = cells
        out[(house, sid)] = (place, room or None, obj or None)
    return out


@functools.cache
def legend(house_dir: Path) -> Legend:
    """The README legend of one house joined with the adapter's room/object reading of it."""
    readme = find_readme(house_dir)
    rows, activities = parse_readme(readme)
    house = house_key(house_dir.name)
    table = _sensor_interpretation()
    sensors = []
    for column, sid, kind, place in rows:
        if (house, sid) not in table:
            msg = describe("sensor is not in adapters/aras/sensors.tsv", file=readme, record=column,
                           expected=f"a row for ({house}, {sid})", found=place,
                           fix="add the sensor's room/object reading to sensors.tsv")
            raise ConfigError(msg)
        known_place, room, obj = table[(house, sid)]
        if known_place != place:
            msg = describe("README place differs from adapters/aras/sensors.tsv", file=readme,
                           record=column, expected=known_place, found=place,
                           fix="check the README; update sensors.tsv if the legend changed")
            raise ConfigError(msg)
        sensors.append(Sensor(column, sid, kind, place, room, obj))
    return Legend(tuple(sensors), activities)


# --------------------------------------------------------------------------- reading a day

@dataclass
class Day:
    """One parsed day: the state matrix plus the problems found while reading it."""

    matrix: np.ndarray  # (rows, 22) int16; quarantined rows already forward-filled
    raw_rows: int       # lines in the file
    issues: list[tuple[str, int, object, str]]  # (reason, line, found, expected)


def _read_fast(path: Path) -> np.ndarray | None:
    """pyarrow read of a well-formed day; None when pyarrow rejects the file.

    Returns a (rows, 22) int16 view in column-major order (each column contiguous, which
    is what the per-sensor diffs and per-resident runs read).
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv

    names = [f"c{i}" for i in range(N_COLUMNS)]
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=names),
            parse_options=pacsv.ParseOptions(delimiter=" "),
            convert_options=pacsv.ConvertOptions(column_types=dict.fromkeys(names, pa.int16())),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return None
    if any(col.null_count for col in table.columns):
        return None  # empty fields: let the line parser say where
    # chunk-wise to_numpy: ChunkedArray.to_numpy takes a much slower generic path
    cols = [np.concatenate([ch.to_numpy(zero_copy_only=False) for ch in col.chunks])
            for col in table.columns]
    return np.array(cols, dtype=np.int16).T


def _read_slow(path: Path) -> tuple[np.ndarray, np.ndarray, list]:
    """Per-line parse; returns (matrix, valid mask, issues). Used only for bad files."""
    rows: list[list[int]] = []
    valid: list[bool] = []
    issues: list[tuple[str, int, object, str]] = []
    with open(path, encoding="ascii", errors="replace", newline=None) as fh:
        for lineno, line in enumerate(fh, start=1):
            cells = line.split()
            if len(cells) != N_COLUMNS:
                issues.append(("field_count", lineno, line.rstrip("\n")[:80], f"{N_COLUMNS} integers"))
                rows.append([0] * N_COLUMNS)
                valid.append(False)
                continue
            try:
                rows.append([int(c) for c in cells])
                valid.append(True)
            except ValueError:
                issues.append(("not_integer", lineno, line.rstrip("\n")[:80], "integers"))
                rows.append([0] * N_COLUMNS)
                valid.append(False)
    matrix = np.array(rows, dtype=np.int16).reshape(-1, N_COLUMNS)
    return matrix, np.array(valid, dtype=bool), issues


def _forward_fill(matrix: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace invalid rows by the last valid row (leading ones by the first valid row).

    A quarantined second then neither creates nor hides a transition: the state is held.
    """
    if valid.all():
        return matrix
    if not valid.any():
        return matrix
    idx = np.where(valid, np.arange(len(valid)), -1)
    np.maximum.accumulate(idx, out=idx)
    idx[idx < 0] = int(np.argmax(valid))
    return matrix[idx]


def _row_checks(matrix: np.ndarray, n_sensors: int,
                activity_ids: frozenset[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per-row masks: sensor values all 0/1, label ids all in the README legend.

    A column-wise min/max (plus a set check of the label columns) settles the common case
    without touching every row twice.
    """
    rows = len(matrix)
    ids = np.array(sorted(activity_ids), dtype=np.int64)
    if rows and matrix[:, :n_sensors].min() >= 0 and matrix[:, :n_sensors].max() <= 1:
        sensors_ok = np.ones(rows, dtype=bool)
    else:
        sensors_ok = ((matrix[:, :n_sensors] | 1) == 1).all(axis=1)
    labels = matrix[:, n_sensors:]
    if rows and labels.min() >= 0 and np.isin(np.unique(labels), ids).all():
        labels_ok = np.ones(rows, dtype=bool)
    else:
        known = np.zeros(1 << 16, dtype=bool)
        known[ids] = True
        labels_ok = known[labels.astype(np.uint16)].all(axis=1)
    return sensors_ok, labels_ok


def read_day(path: Path, activity_ids: frozenset[int]) -> Day:
    """Parse one day file into a checked state matrix (see :class:`Day`)."""
    n_sensors = _param("sensor_columns")
    matrix = _read_fast(path)
    issues: list[tuple[str, int, object, str]] = []
    if matrix is None:
        matrix, valid, issues = _read_slow(path)
    else:
        valid = np.ones(len(matrix), dtype=bool)
    sensors_ok, labels_ok = _row_checks(matrix, n_sensors, activity_ids)
    for lineno in np.flatnonzero(valid & ~sensors_ok) + 1:
        issues.append(("sensor_value_not_binary", int(lineno),
                       matrix[lineno - 1, :n_sensors].tolist(), "0 or 1"))
    for lineno in np.flatnonzero(valid & sensors_ok & ~labels_ok) + 1:
        issues.append(("unknown_activity_id", int(lineno), matrix[lineno - 1, n_sensors:].tolist(),
                       f"ids {min(activity_ids)}..{max(activity_ids)} of the README"))
    valid &= sensors_ok & labels_ok
    raw_rows = len(matrix)
    day_rows = _param("day_rows")
    if raw_rows != day_rows:
        issues.append(("day_length", raw_rows, raw_rows, f"{day_rows} rows (one per second)"))
    if len(matrix) and not valid.any():
        msg = describe("no valid row in the day file", file=path, expected=f"{N_COLUMNS} integers per line")
        raise SourceFormatError(msg)
    issues.sort(key=lambda it: it[1])
    return Day(_forward_fill(matrix, valid), raw_rows, issues)


# --------------------------------------------------------------------------- adapter

class ArasAdapter(Adapter):
    """ARAS House A and House B, all days (``DAY_<n>.csv`` or official ``DAY_<n>.txt``)."""

    name = SOURCE
    folder = "aras"
    role = "activity context (activity-time context and durations, two residents)"

    def __init__(self, cache_days: int = 4) -> None:
        self._cache: OrderedDict[Path, Day] = OrderedDict()
        self._cache_days = cache_days
        # last row of every day parsed so far: the reference for the next day's first row,
        # kept apart from the cache so a long look-ahead never forces a re-read
        self._last_rows: dict[Path, np.ndarray] = {}
        #: lines read per file (N_raw of the accounting), filled by iter_events
        self.raw_rows: dict[str, int] = {}

    # ---- discovery
    def discover(self, root: Path) -> list[Path]:
        """Day files of every ``House *`` folder, houses by name, days numerically."""
        files: list[tuple[str, int, Path]] = []
        for house_dir in sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("House")):
            for p in house_dir.iterdir():
                if DAY_RE.match(p.name):
                    files.append((house_dir.name, day_number(p), p))
        files.sort(key=lambda t: (t[0], t[1]))
        return [p for _, _, p in files]

    def house_days(self, house_dir: Path) -> list[Path]:
        """Day files of one house in day order (the neighbours of a day)."""
        return [p for p in self.discover(house_dir.parent) if p.parent == house_dir]

    # ---- reading with a small cache (look-behind/ahead across midnight)
    def _day(self, path: Path) -> Day:
        if path in self._cache:
            self._cache.move_to_end(path)
            return self._cache[path]
        leg = legend(path.parent)
        day = read_day(path, frozenset(leg.activities))
        self._cache[path] = day
        if len(day.matrix):
            self._last_rows[path] = day.matrix[-1].copy()
        if len(self._cache) > self._cache_days:
            self._cache.popitem(last=False)
        return day

    # ---- events
    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        """Sensor transitions and activity segments that start in day file ``path``."""
        cols, _ = self.file_columns(path, root, quarantine, unmapped)
        names = list(cols)
        # tolist() turns numpy scalars into Python ones (datetime64[us] -> datetime, NaT -> None)
        lists = [(cols[k].astype(object) if cols[k].dtype.kind == "M" else cols[k]).tolist()
                 for k in names]
        for values in zip(*lists, strict=True):
            yield SourceEvent(**dict(zip(names, values, strict=True)))

    def file_table(self, path: Path, root: Path, quarantine: Quarantine,
                   unmapped: Unmapped):
        """The same events as :meth:`iter_events`, built column-wise as a ``source_event`` table.

        This is the fast path (no Python object per event); ``iter_events`` is the generic
        adapter interface. Both come from :meth:`file_columns`, so they cannot disagree.
        """
        import pyarrow as pa

        from evoworld_build import schemas

        cols, n = self.file_columns(path, root, quarantine, unmapped)
        schema = schemas.arrow_schema("source_event")
        arrays = []
        for f in schema:
            if f.name in cols:
                v = cols[f.name]
                arrays.append(pa.array(v, type=f.type) if not isinstance(v, np.ndarray)
                              or v.dtype != object else pa.array(v.tolist(), type=f.type))
            else:
                arrays.append(pa.nulls(n, type=f.type))
        return pa.Table.from_arrays(arrays, schema=schema)

    def file_columns(self, path: Path, root: Path, quarantine: Quarantine,
                     unmapped: Unmapped) -> tuple[dict[str, object], int]:
        """Column arrays (``source_event`` field -> values) of one day file, and their length.

        Rows are in line order (sensor events in column order, then R1 and R2 segments
        starting on that line). Columns absent from the dict are null for every event.
        """
        path = Path(path)
        leg = legend(path.parent)
        rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.as_posix()
        days = self.house_days(path.parent)
        pos = days.index(path) if path in days else None
        day = self._day(path)
        for reason, lineno, found, expected in day.issues:
            quarantine.add(reason, rel, lineno, found=found, expected=expected)
        self.raw_rows[rel] = day.raw_rows
        prev_row = None
        if pos is not None and pos > 0:
            before = days[pos - 1]
            if before not in self._last_rows:
                self._day(before)
            prev_row = self._last_rows.get(before)
        following = days[pos + 1:] if pos is not None else []
        ctx = _Context(rel, house_key(path.parent.name), day_number(path), leg)
        parts = [self._sensor_columns(ctx, day.matrix, prev_row, unmapped),
                 self._segment_columns(ctx, day.matrix, prev_row, following, unmapped)]
        keys = list(dict.fromkeys(k for p in parts for k in p))
        n = sum(len(p["prov_index"]) for p in parts)
        cols: dict[str, object] = {}
        for k in keys:
            if all(k in p for p in parts):
                cols[k] = np.concatenate([p[k] for p in parts])
            else:  # a field only one kind of event has: null for the others
                cols[k] = np.concatenate([np.asarray(p[k], dtype=object) if k in p
                                          else np.full(len(p["prov_index"]), None, dtype=object)
                                          for p in parts])
        # file order: by line, sensor events before the segments starting on the same line
        order = np.argsort(cols["prov_index"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        # constant columns
        for k, v in (("source", SOURCE), ("dataset", SOURCE), ("household", ctx.house),
                     ("session", f"day_{ctx.day:02d}"), ("time_basis", "synthetic_date"),
                     ("measurement", "derived"), ("prov_file", rel),
                     ("actor_context", ACTOR_CONTEXT)):
            cols[k] = np.full(n, v, dtype=object)
        cols["day_index"] = np.full(n, ctx.day - 1, dtype=np.int32)
        return cols, n

    def _sensor_columns(self, ctx: _Context, m: np.ndarray, prev_row: np.ndarray | None,
                        unmapped: Unmapped) -> dict[str, np.ndarray]:
        n = _param("sensor_columns")
        states = m[:, :n]
        if prev_row is None:
            # first day of a house: sensors already on at second 0 are reported as an
            # initial state (from_state unknown, -1); off is the assumed default
            before = np.where(states[0] == 1, -1, 0).astype(np.int16) if len(states) else np.zeros(n, np.int16)
        else:
            before = prev_row[:n].astype(np.int16)
        # per column (contiguous) change rows, then one sort into time, then column, order
        per_col = []
        for c in range(n):
            col = states[:, c]
            changed = np.flatnonzero(col[1:] != col[:-1]) + 1
            per_col.append(np.r_[0, changed] if col[0] != before[c] else changed)
        rows = np.concatenate(per_col).astype(np.int64)
        cols = np.repeat(np.arange(n), [len(r) for r in per_col])
        order = np.lexsort((cols, rows))
        rows, cols = rows[order], cols[order]
        sensors = ctx.legend.sensors
        sid = np.array([s.sensor_id for s in sensors], dtype=object)
        room_raw = np.array([s.room_raw for s in sensors], dtype=object)
        obj_raw = np.array([s.object_raw for s in sensors], dtype=object)
        room = np.array([normalize(SOURCE, "rooms", s.room_raw, unmapped) if s.room_raw else None
                         for s in sensors], dtype=object)
        obj = np.array([normalize(SOURCE, "objects", s.object_raw, unmapped) if s.object_raw else None
                        for s in sensors], dtype=object)
        new = states[rows, cols]
        old = np.where(rows > 0, states[np.maximum(rows - 1, 0), cols], before[cols])
        names = np.array(["off", "on"], dtype=object)
        from_state = np.where(old < 0, None, names[np.clip(old, 0, 1)])
        lines = rows + 1
        keys = [f"{SOURCE}/{ctx.rel}/{ln}/{s}" for ln, s in zip(lines.tolist(), sid[cols].tolist(),
                                                               strict=True)]
        return {
            "event_key": np.array(keys, dtype=object),
            "event_kind": np.full(len(rows), "sensor", dtype=object),
            "t_start": ctx.times(rows),
            "t_end": np.full(len(rows), np.datetime64("NaT"), dtype="datetime64[us]"),
            "prov_index": lines.astype(np.int64),
            "room": room[cols], "room_raw": room_raw[cols],
            "object_category": obj[cols], "object_raw": obj_raw[cols],
            "from_state": from_state, "to_state": names[new],
            "sensor_id": sid[cols], "value_raw": np.array(["0", "1"], dtype=object)[new],
        }

    def _segment_columns(self, ctx: _Context, m: np.ndarray, prev_row: np.ndarray | None,
                         following: list[Path], unmapped: Unmapped) -> dict[str, np.ndarray]:
        n = _param("sensor_columns")
        out: dict[str, list] = {k: [] for k in ("starts", "lengths", "ids", "actor")}
        for k, actor in enumerate(("R1", "R2")):
            col = n + k
            labels = m[:, col]
            starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
            ends = np.r_[starts[1:], len(labels)]  # exclusive row index
            if prev_row is not None and len(starts) and prev_row[col] == labels[0]:
                starts, ends = starts[1:], ends[1:]  # continues a segment of the previous day
            if not len(starts):
                continue
            lengths = ends - starts
            # the last run may continue into the next days: extend it by look-ahead
            lengths[-1] += self._run_beyond(following, col, int(labels[-1]))
            out["starts"].append(starts)
            out["lengths"].append(lengths)
            out["ids"].append(labels[starts].astype(np.int64))
            out["actor"].append(np.full(len(starts), actor, dtype=object))
        if not out["starts"]:
            return {"prov_index": np.zeros(0, dtype=np.int64)}
        starts, lengths, ids = (np.concatenate(out[k]) for k in ("starts", "lengths", "ids"))
        actor = np.concatenate(out["actor"])
        names = ctx.legend.activities
        raw = np.array([names[i] for i in ids.tolist()], dtype=object)
        activity = np.array([normalize(SOURCE, "activities", r, unmapped) for r in raw.tolist()],
                            dtype=object)
        t0 = ctx.times(starts)
        return {
            "event_key": np.array([f"{SOURCE}/{ctx.rel}/{s + 1}/{a}" for s, a in
                                   zip(starts.tolist(), actor.tolist(), strict=True)], dtype=object),
            "event_kind": np.full(len(starts), "activity", dtype=object),
            "t_start": t0, "t_end": t0 + lengths.astype("timedelta64[s]"),
            "duration_s": lengths.astype(np.float64),
            "prov_index": (starts + 1).astype(np.int64),
            "activity": activity, "activity_raw": raw, "actor": actor,
            "prov_upstream_id": np.array([str(i) for i in ids.tolist()], dtype=object),
        }

    def _run_beyond(self, following: list[Path], col: int, label: int) -> int:
        """Seconds the label ``label`` continues into the days after the current one."""
        extra = 0
        for p in following:
            labels = self._day(p).matrix[:, col]
            change = np.flatnonzero(labels != label)
            if len(change):
                return extra + int(change[0])
            extra += len(labels)
        return extra


@dataclass(frozen=True)
class _Context:
    rel: str
    house: str
    day: int
    legend: Legend

    @functools.cached_property
    def start(self) -> datetime:
        base = date.fromisoformat(_param("synthetic_base_date"))
        return datetime(base.year, base.month, base.day) + timedelta(days=self.day - 1)

    def times(self, rows: np.ndarray) -> np.ndarray:
        """Row indices (0-based second of the day) -> synthetic timestamps, datetime64[us]."""
        return np.datetime64(self.start, "us") + rows.astype("timedelta64[s]")
