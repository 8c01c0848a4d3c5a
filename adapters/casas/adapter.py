"""WSU CASAS smart homes: raw annotated logs (Aruba, Milan, ...), the AL and the CIL formats.

Three line formats (``research/source-formats.md`` section 1), told apart per file by
:func:`sniff_format`:

* ``raw``: ``<date> <time> <sensor> <value> [<activity ...> <begin|end>]``, mixed spaces and
  TABs; activities are annotated by begin/end markers and overlap (a set of open
  activities keyed by name is kept, never one current label);
* ``al``: ``date time area sensor message label``, every event labelled with the activity in
  progress (segments are runs of one label);
* ``cil``: ``timestamp<TAB>sensor<TAB>message<TAB>``, sensor names encoding the room.

Every line becomes a measured sensor / door-state / presence event; the adapter also
derives activity intervals, occupancy sessions (split at inactivity gaps longer than
``session_gap_s`` of ``parameters.json``) and room visits inside a session. Corrupt tokens
are repaired by the documented rules of ``repairs.tsv``; every repair is counted in the
quarantine as ``repaired:<reason>`` (the line is kept), every other reason means the line
(or the annotation it carried) was dropped. Timestamps stay naive local wall-clock time
(``time_basis=local_wallclock``); the zone of ``parameters.json`` is used only to order
lines and measure gaps across DST changes.
"""

from __future__ import annotations

import csv
import functools
import re
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import date, datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

from adapters.base import (
    Adapter,
    Quarantine,
    SourceEvent,
    Unmapped,
    adapter_parameter,
    adapter_parameters,
)
from adapters.vocab import normalize
from evoworld_build.errors import ConfigError, describe

HERE = Path(__file__).resolve().parent
SOURCE = "casas"
MARKERS = ("begin", "end")
PRESENCE = {"ENTERHOME": "home", "LEAVEHOME": "away"}
STATE_NAMES = {"ON": "on", "OFF": "off", "OPEN": "open", "CLOSE": "closed", "CLOSED": "closed",
               "PRESENT": "present", "ABSENT": "absent"}
#: family -> event kind of its sensor events
EVENT_KIND = {"door": "object_state", "presence": "presence"}
ACTOR_RE = re.compile(r"^(R\d+)[_ ](.+)$")


# --------------------------------------------------------------------------- data files

def parameters() -> dict:
    """``parameters.json`` of this adapter (each value with its tag and provenance)."""
    return adapter_parameters(HERE)


def _param(name: str):
    return adapter_parameter(HERE, name)


def _read_table(path: Path) -> list[dict[str, str]]:
    """A TAB-separated data file with a header row; lines starting with '#' are comments."""
    with open(path, encoding="utf-8", newline="") as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.startswith("#")]
    rows = list(csv.DictReader(lines, delimiter="\t", quoting=csv.QUOTE_NONE))
    for i, row in enumerate(rows, start=2):
        if None in row or any(v is None for v in row.values()):
            msg = describe("row does not have the header's columns", file=path, record=i, found=row)
            raise ConfigError(msg)
    return rows


@dataclass(frozen=True)
class Family:
    name: str
    occupancy: bool
    values: frozenset[str] | None  # None: numeric


@functools.cache
def families() -> tuple[tuple[re.Pattern, Family], ...]:
    out = []
    for row in _read_table(HERE / "sensor_families.tsv"):
        vals = None if row["values"] == "numeric" else frozenset(
            v for v in row["values"].split(",") if v and v != "-")
        out.append((re.compile(row["pattern"]), Family(row["family"], row["occupancy"] == "1", vals)))
    return tuple(out)


@functools.lru_cache(maxsize=4096)
def family_of(sensor: str) -> Family | None:
    """Family of a raw-format sensor id (``sensor_families.tsv``), None when unknown."""
    for pattern, fam in families():
        if pattern.fullmatch(sensor):
            return fam
    return None


ONOFF = Family("motion", True, frozenset({"ON", "OFF"}))
DOOR = Family("door", True, frozenset({"OPEN", "CLOSE", "CLOSED"}))
LIGHT = Family("light", True, frozenset({"ON", "OFF"}))


@dataclass(frozen=True)
class Repair:
    reason: str
    dataset: str
    target: str  # sensor | value | marker
    family: str
    time: str
    pattern: re.Pattern
    replacement: str


@functools.cache
def repairs() -> tuple[Repair, ...]:
    return tuple(Repair(r["reason"], r["dataset"], r["target"], r["family"], r["time"],
                        re.compile(r["pattern"]), r["replacement"])
                 for r in _read_table(HERE / "repairs.tsv"))


@functools.cache
def _repair_times() -> frozenset[str]:
    """Times named by line-specific repairs (those apply even to valid-looking tokens)."""
    return frozenset(r.time for r in repairs() if r.time)


@functools.cache
def sensor_rooms(dataset: str) -> dict[str, tuple[str | None, str | None]]:
    """``sensor_rooms/<dataset>.tsv``: sensor -> (room_raw, object_raw); empty when absent."""
    path = HERE / "sensor_rooms" / f"{dataset}.tsv"
    if not path.is_file():
        return {}
    return {r["sensor"]: (r["room_raw"] or None, r["object_raw"] or None) for r in _read_table(path)}


@functools.cache
def cil_room_prefixes() -> tuple[str, ...]:
    rows = _read_table(HERE / "cil_rooms.tsv")
    return tuple(sorted((r["prefix"] for r in rows), key=len, reverse=True))


def split_cil_name(name: str) -> tuple[str | None, str | None, str | None]:
    """``KitchenARefrigerator`` -> (``Kitchen``, ``KitchenA``, ``Refrigerator``).

    Returns (room prefix, room instance, object); the object is None for area sensors
    (``...Area``) and bare room names (``HallwayA``).
    """
    for prefix in cil_room_prefixes():
        if name.startswith(prefix):
            rest = name[len(prefix):]
            letter = rest[:1] if rest[:1].isupper() and (len(rest) == 1 or rest[1:2].isupper()) else ""
            obj = rest[len(letter):] or None
            return prefix, prefix + letter, (None if obj == "Area" else obj)
    return None, None, None


# --------------------------------------------------------------------------- time

def parse_timestamp(date_s: str, time_s: str) -> tuple[datetime, bool]:
    """``YYYY-MM-DD``, ``HH:MM:SS[.f{1,6}]`` -> (naive datetime, fraction was missing).

    The fraction is a decimal fraction (right-padded to microseconds), never a count of
    microseconds: ``.35`` is 350,000 us. Raises ValueError for anything else.
    """
    if len(date_s) != 10 or date_s[4] != "-" or date_s[7] != "-":
        raise ValueError(date_s)
    hms, _, frac = time_s.partition(".")
    if len(hms) != 8 or hms[2] != ":" or hms[5] != ":" or (frac and not frac.isdigit()) or len(frac) > 6:
        raise ValueError(time_s)
    missing = "." not in time_s
    if not missing and not frac:
        raise ValueError(time_s)
    return datetime(int(date_s[:4]), int(date_s[5:7]), int(date_s[8:]), int(hms[:2]), int(hms[3:5]),
                    int(hms[6:]), int(frac.ljust(6, "0")) if frac else 0), missing


class Clock:
    """Naive local time -> naive UTC instant, following DST as the home lived it.

    On the fall-back day the hour 01:00-02:00 occurs twice; a jump back into it marks the
    second pass (fold=1). On the spring-forward day 02:00-03:00 does not exist; such a time
    is kept and counted. Days without a transition take a cached constant offset.
    """

    def __init__(self, tz: str) -> None:
        self.tz = ZoneInfo(tz)
        self._offsets: dict[date, timedelta | None] = {}
        self._second_pass = False
        self._last: datetime | None = None

    def _day_offset(self, d: date) -> timedelta | None:
        if d not in self._offsets:
            a = datetime(d.year, d.month, d.day, tzinfo=self.tz).utcoffset()
            b = datetime(d.year, d.month, d.day, 23, 59, 59, tzinfo=self.tz).utcoffset()
            self._offsets[d] = a if a == b else None
        return self._offsets[d]

    def instant(self, local: datetime) -> tuple[datetime, str | None]:
        """(UTC instant, DST note): note is ``dst_repeated_hour``, ``dst_nonexistent_time`` or None."""
        last, self._last = self._last, local
        off = self._day_offset(local.date())
        if off is not None:
            self._second_pass = False
            return local - off, None
        early = local.replace(tzinfo=self.tz, fold=0).utcoffset()
        late = local.replace(tzinfo=self.tz, fold=1).utcoffset()
        if early == late:
            self._second_pass = False
            return local - early, None
        if early < late:
            # spring forward: this wall time never happened; place it at the transition
            # instant (the gap's start hour read on the old offset) so order is kept
            return local.replace(minute=0, second=0, microsecond=0) - early, "dst_nonexistent_time"
        # fall back: ambiguous hour; a step back in wall time into it starts the second pass
        if last is not None and local < last and last - local <= early - late + timedelta(minutes=5):
            self._second_pass = True
        if self._second_pass:
            return local - late, "dst_repeated_hour"
        return local - early, None


# --------------------------------------------------------------------------- line records

@dataclass
class Record:
    """One parsed line, after repairs."""

    lineno: int
    local: datetime
    sensor: str
    value: str | None
    family: Family | None
    room_raw: str | None = None
    room_key: str | None = None  # term looked up in the room aliases
    object_raw: str | None = None
    markers: list[tuple[str, str]] = field(default_factory=list)  # raw: (activity, begin|end)
    label: str | None = None  # al: activity in progress
    time_s: str = ""

    def key(self, instant: datetime) -> tuple:
        """Identity for duplicate detection: on the UTC instant, so the two passes of a
        DST fall-back hour are different events even when their wall times are equal."""
        return (instant, self.sensor, self.value, tuple(self.markers), self.label)


def sniff_format(path: Path) -> str:
    """``cil``, ``al`` or ``raw`` from the first non-empty lines of ``path``."""
    sample: list[str] = []
    with open(path, encoding="ascii", errors="replace", newline=None) as fh:
        for line in fh:
            if line.strip():
                sample.append(line.rstrip("\n"))
            if len(sample) >= _param("sniff_lines"):
                break
    if sample and all(len(s.rstrip("\t").split("\t")) == 3 and " " in s.split("\t")[0] for s in sample):
        return "cil"
    if sample and all(len(s.split(" ")) == 6 and "\t" not in s and s.split(" ")[5] not in MARKERS
                      for s in sample):
        return "al"
    return "raw"


class _Parser:
    """Turns lines of one file into :class:`Record`; repairs and quarantines as it goes."""

    def __init__(self, fmt: str, dataset: str, rel: str, quarantine: Quarantine,
                 unmapped: Unmapped) -> None:
        self.fmt, self.dataset, self.rel, self.q, self.u = fmt, dataset, rel, quarantine, unmapped
        self.rooms = sensor_rooms(dataset)

    def repaired(self, reason: str, lineno: int, found: object) -> None:
        self.q.add(f"repaired:{reason}", self.rel, lineno, found=found,
                   expected="a valid token (repaired by adapters/casas/repairs.tsv)")

    def drop(self, reason: str, lineno: int, found: object, expected: str) -> None:
        self.q.add(reason, self.rel, lineno, found=found, expected=expected)

    def _apply(self, target: str, token: str, fam: Family | None, time_s: str, lineno: int,
               valid) -> str:
        if time_s not in _repair_times() and valid(token):
            return token  # the common case: nothing to repair
        for r in repairs():
            if r.target != target or (r.dataset != "*" and r.dataset != self.dataset):
                continue
            if r.family != "*" and (fam is None or fam.name != r.family):
                continue
            if r.time:
                if r.time != time_s or not r.pattern.search(token):
                    continue
            elif valid(token) or not r.pattern.search(token):
                continue
            new = r.pattern.sub(r.replacement, token)
            if new != token:
                self.repaired(r.reason, lineno, token)
                token = new
        return token

    def _check_value(self, value: str, fam: Family, time_s: str, lineno: int) -> str | None:
        def valid(v: str) -> bool:
            if fam.values is None:
                try:
                    float(v)
                except ValueError:
                    return False
                return True
            return v in fam.values

        value = self._apply("value", value, fam, time_s, lineno, valid)
        if not valid(value):
            expected = "a number" if fam.values is None else " or ".join(sorted(fam.values))
            self.drop("bad_value", lineno, value, f"{fam.name} value: {expected}")
            return None
        return value

    def _time(self, date_s: str, time_s: str, lineno: int, line: str) -> datetime | None:
        try:
            local, missing = parse_timestamp(date_s, time_s)
        except ValueError:
            self.drop("bad_timestamp", lineno, line[:60], "YYYY-MM-DD HH:MM:SS[.ffffff]")
            return None
        if missing:
            self.repaired("missing_fraction", lineno, time_s)
        return local

    def parse(self, lineno: int, line: str) -> Record | None:
        if not line.strip():
            self.drop("empty_line", lineno, line, "an event line")
            return None
        return getattr(self, f"_parse_{self.fmt}")(lineno, line)

    # ---- raw annotated (Aruba, Milan, Cairo, Kyoto, Tulum)
    def _parse_raw(self, lineno: int, line: str) -> Record | None:
        tokens = line.split()  # runs of spaces and TABs
        if len(tokens) < 3 or (len(tokens) < 4 and tokens[2] not in PRESENCE):
            self.drop("too_few_fields", lineno, line.strip()[:60], "date time sensor value [activity marker]")
            return None
        local = self._time(tokens[0], tokens[1], lineno, line)
        if local is None:
            return None
        sensor = self._apply("sensor", tokens[2], None, tokens[1], lineno, family_of)
        if sensor in PRESENCE:
            return Record(lineno, local, sensor, tokens[3] if len(tokens) > 3 else None,
                          family_of(sensor), time_s=tokens[1])
        fam = family_of(sensor)
        if fam is None:
            self.drop("unknown_sensor", lineno, sensor, "an id matching adapters/casas/sensor_families.tsv")
            return None
        value = self._check_value(tokens[3], fam, tokens[1], lineno)
        if value is None:
            return None
        markers = self._markers(tokens[4:], lineno)
        if sensor not in self.rooms:  # no sensor_rooms/<dataset>.tsv row: room unknown, counted
            self.u.add("rooms", f"{self.dataset}:{sensor}")
        room_raw, obj = self.rooms.get(sensor, (None, None))
        return Record(lineno, local, sensor, value, fam, room_raw, room_raw, obj, markers,
                      time_s=tokens[1])

    def _markers(self, tokens: list[str], lineno: int) -> list[tuple[str, str]]:
        """Activity tokens -> [(activity, marker)]: the marker closes every preceding word."""
        out: list[tuple[str, str]] = []
        words: list[str] = []
        for tok in tokens:
            tok = self._apply("marker", tok, None, "", lineno, lambda t: t in MARKERS)
            if tok in MARKERS and words:
                out.append((" ".join(words), tok))
                words = []
            else:
                words.append(tok)
        if words:
            self.repaired("annotation_dropped_no_marker", lineno, " ".join(words))
        if len(out) > 1:
            self.repaired("multiple_markers", lineno, tokens)
        return out

    # ---- AL (activity-labelled, 6 fields)
    def _parse_al(self, lineno: int, line: str) -> Record | None:
        tokens = line.rstrip("\r\n").split(" ")
        if len(tokens) != 6 or any(not t for t in tokens):
            self.drop("field_count", lineno, line.strip()[:60], "6 single-space-separated fields")
            return None
        date_s, time_s, area, sensor, message, label = tokens
        local = self._time(date_s, time_s, lineno, line)
        if local is None:
            return None
        fam = DOOR if message in DOOR.values else (LIGHT if sensor.endswith("Light") else ONOFF)
        value = self._check_value(message, fam, time_s, lineno)
        if value is None:
            return None
        obj = sensor if sensor != area and sensor not in ("LivingRoom", "Entry") else None
        return Record(lineno, local, sensor, value, fam, area, area, obj, label=label, time_s=time_s)

    # ---- CIL (TAB-separated, room in the sensor name)
    def _parse_cil(self, lineno: int, line: str) -> Record | None:
        fields = line.rstrip("\r\n").rstrip("\t").split("\t")
        if len(fields) != 3:
            self.drop("field_count", lineno, line.strip()[:60], "timestamp<TAB>sensor<TAB>message<TAB>")
            return None
        stamp, sensor, message = fields
        date_s, _, time_s = stamp.partition(" ")
        local = self._time(date_s, time_s, lineno, line)
        if local is None:
            return None
        value = self._check_value(message, ONOFF, time_s, lineno)
        if value is None:
            return None
        prefix, instance, obj = split_cil_name(sensor)
        if prefix is None:
            self.drop("unknown_sensor", lineno, sensor, "a name starting with a room of adapters/casas/cil_rooms.tsv")
            return None
        return Record(lineno, local, sensor, value, ONOFF, instance, prefix, obj, time_s=time_s)


# --------------------------------------------------------------------------- the home stream

@dataclass
class _Span:
    first: Record
    last: Record
    room: str | None = None
    ident: str = ""


class _Home:
    """State of one home while its lines stream by: sessions, visits, open activities."""

    def __init__(self, ctx: _Ctx, quarantine: Quarantine, unmapped: Unmapped) -> None:
        self.ctx, self.q, self.u = ctx, quarantine, unmapped
        self.clock = Clock(_param("timezone"))
        self.gap = timedelta(seconds=_param("session_gap_s"))
        self.window = timedelta(seconds=_param("duplicate_window_s"))
        self.recent: dict[tuple, None] = {}
        self.recent_order: deque[tuple[datetime, tuple]] = deque()
        self.max_instant: datetime | None = None
        self.first_date: date | None = None
        self.state: dict[str, str] = {}
        self.session: _Span | None = None
        self.session_last_instant: datetime | None = None
        self.n_sessions = 0
        self.visit: _Span | None = None
        self.open: dict[str, tuple[Record, datetime]] = {}
        self.run: _Span | None = None  # AL label run

    # ---- helpers
    def _base(self, rec: Record, key: str, kind: str, measurement: str, **kw) -> SourceEvent:
        c = self.ctx
        return SourceEvent(
            event_key=f"{SOURCE}/{c.rel}/{rec.lineno}{key}", source=SOURCE, dataset=c.dataset,
            household=c.household, session=self.session.ident if self.session else None,
            event_kind=kind, time_basis="local_wallclock", t_start=rec.local, measurement=measurement,
            prov_file=c.rel, prov_index=rec.lineno, day_index=(rec.local.date() - self.first_date).days,
            weekday=rec.local.weekday(), actor_context=c.actor_context, **kw)

    def _room(self, rec: Record) -> str | None:
        return normalize(SOURCE, "rooms", rec.room_key, self.u) if rec.room_key else None

    # ---- per line
    def feed(self, rec: Record) -> Iterator[SourceEvent]:
        instant, note = self.clock.instant(rec.local)
        key = rec.key(instant)
        if key in self.recent:
            self.q.add("duplicate_line", self.ctx.rel, rec.lineno, found=f"{rec.time_s} {rec.sensor} {rec.value}",
                       expected="each event once (an exact repeat of an earlier line is skipped)")
            return
        self._remember(instant, key)
        if note:
            self.q.add(f"repaired:{note}", self.ctx.rel, rec.lineno, found=str(rec.local),
                       expected=f"a wall time that occurs once in {_param('timezone')}")
        if self.max_instant is not None and instant < self.max_instant:
            self.q.add("repaired:out_of_order", self.ctx.rel, rec.lineno, found=str(rec.local),
                       expected="time not before the previous line (kept in file order)")
        else:
            self.max_instant = instant
        if self.first_date is None:
            self.first_date = rec.local.date()
        if rec.family is not None and rec.family.occupancy:
            yield from self._session_step(rec, instant)
        yield self._sensor_event(rec)
        if rec.label is not None:
            yield from self._label_step(rec)
        for name, marker in rec.markers:
            yield from self._marker(rec, instant, name, marker)

    def _remember(self, instant: datetime, key: tuple) -> None:
        self.recent[key] = None
        self.recent_order.append((instant, key))
        horizon = (self.max_instant or instant) - self.window
        while self.recent_order and self.recent_order[0][0] < horizon:
            self.recent.pop(self.recent_order.popleft()[1], None)

    def _sensor_event(self, rec: Record) -> SourceEvent:
        fam = rec.family.name if rec.family else "unknown"
        if rec.sensor in PRESENCE:
            return self._base(rec, "", "presence", "measured", sensor_id=rec.sensor, value_raw=rec.value,
                              to_state=PRESENCE[rec.sensor], room="entrance" if rec.room_key is None else
                              self._room(rec))
        new = STATE_NAMES.get(rec.value) if rec.value is not None else None
        old = self.state.get(rec.sensor)
        if new is not None:
            self.state[rec.sensor] = new
        obj = normalize(SOURCE, "objects", rec.object_raw, self.u) if rec.object_raw else None
        if fam == "door" and obj is None:
            obj = "door"
        return self._base(rec, "", EVENT_KIND.get(fam, "sensor"), "measured",
                          room=self._room(rec), room_raw=rec.room_raw, object_category=obj,
                          object_raw=rec.object_raw, from_state=old if new else None, to_state=new,
                          sensor_id=rec.sensor, value_raw=rec.value,
                          activity=normalize(SOURCE, "activities", rec.label, self.u) if rec.label else None,
                          activity_raw=rec.label)

    # ---- sessions and room visits
    def _session_step(self, rec: Record, instant: datetime) -> Iterator[SourceEvent]:
        if self.session is None or instant - self.session_last_instant > self.gap:
            yield from self._close_visit(None)
            yield from self._close_session()
            self.n_sessions += 1
            self.session = _Span(rec, rec, ident=f"{self.ctx.rel}/s{self.n_sessions:05d}")
        self.session.last = rec
        self.session_last_instant = max(instant, self.session_last_instant or instant)
        room = self._room(rec)
        if room is None:
            return
        if self.visit is not None and self.visit.room != room:
            yield from self._close_visit(rec)
        if self.visit is None:
            self.visit = _Span(rec, rec, room=room)
        self.visit.last = rec

    def _close_visit(self, next_rec: Record | None) -> Iterator[SourceEvent]:
        """Close the room visit; it ends when the next room fires, or at its last event."""
        v = self.visit
        if v is None:
            return
        self.visit = None
        end = next_rec.local if next_rec is not None else v.last.local
        yield self._base(v.first, "/visit", "occupancy", "derived", t_end=end,
                         duration_s=max((end - v.first.local).total_seconds(), 0.0), room=v.room,
                         room_raw=v.first.room_raw, prov_upstream_id="room_visit")

    def _close_session(self) -> Iterator[SourceEvent]:
        s = self.session
        if s is None:
            return
        yield self._base(s.first, "/session", "occupancy", "derived", t_end=s.last.local,
                         duration_s=max((s.last.local - s.first.local).total_seconds(), 0.0),
                         prov_upstream_id="session")
        self.session = None

    # ---- activities
    def _activity(self, first: Record, key: str, name: str, end: datetime) -> SourceEvent:
        m = ACTOR_RE.match(name)
        actor, base = (m.group(1), m.group(2)) if m else (None, name)
        start = first.local
        return self._base(first, key, "activity", "derived", t_end=end,
                          duration_s=(end - start).total_seconds(), activity_raw=name,
                          activity=normalize(SOURCE, "activities", base, self.u), actor=actor)

    def _label_step(self, rec: Record) -> Iterator[SourceEvent]:
        if self.run is not None and self.run.first.label != rec.label:
            yield self._activity(self.run.first, "/activity", self.run.first.label, rec.local)
            self.run = None
        if self.run is None:
            self.run = _Span(rec, rec)
        self.run.last = rec

    def _marker(self, rec: Record, instant: datetime, name: str, marker: str) -> Iterator[SourceEvent]:
        rel = self.ctx.rel
        if marker == "begin":
            if name in self.open:
                earlier = self.open[name][0]
                self.q.add("begin_while_open", rel, earlier.lineno, found=name,
                           expected=f"an 'end' before the next '{name} begin' (line {rec.lineno})")
            self.open[name] = (rec, instant)
            return
        if name not in self.open:
            self.q.add("end_without_begin", rel, rec.lineno, found=name, expected=f"an earlier '{name} begin'")
            return
        first, first_instant = self.open.pop(name)
        if instant < first_instant:  # begin/end timestamps swapped (Tulum)
            self.q.add("repaired:end_before_begin", rel, rec.lineno, found=name,
                       expected="end not before begin (interval kept with the times swapped)")
            yield self._activity(rec, f"/activity/{name}", name, first.local)
            return
        yield self._activity(first, f"/activity/{name}", name, rec.local)

    def finish(self) -> Iterator[SourceEvent]:
        if self.run is not None:
            yield self._activity(self.run.first, "/activity", self.run.first.label, self.run.last.local)
            self.run = None
        yield from self._close_visit(None)
        yield from self._close_session()
        for name, (rec, _) in sorted(self.open.items(), key=lambda kv: kv[1][0].lineno):
            self.q.add("begin_never_ended", self.ctx.rel, rec.lineno, found=name,
                       expected=f"a '{name} end' before the end of the file")
        self.open.clear()


@dataclass(frozen=True)
class _Ctx:
    rel: str
    dataset: str
    household: str
    actor_context: str


#: dataset -> actor context (from the READMEs)
ACTOR_CONTEXTS = {
    "aruba": "single-resident (visiting family)",
    "milan": "single-resident with a dog",
    "cairo": "two-resident with a dog",
    "twor.2009": "two-resident",
    "twor.2010": "two-resident",
    "kyoto": "two-resident",
    "tulum": "two-resident",
    "al-smarthome": "single-resident",
    "cil": "single-resident test home",
}


def home_of(path: Path, root: Path) -> tuple[str, str]:
    """(dataset, household) of a CASAS file from its place under the source root."""
    rel = path.relative_to(root) if path.is_relative_to(root) else Path(path.name)
    top = rel.parts[0] if len(rel.parts) > 1 else path.parent.name
    if top == "al-smarthome-sample":
        return "al-smarthome", "al-smarthome"
    if top == "cil-tests" or path.parent.name == "cil-tests":
        return "cil", path.name.split(".")[0]
    name = path.parent.name
    return name, name


# --------------------------------------------------------------------------- adapter

class CasasAdapter(Adapter):
    """CASAS homes in the raw annotated, AL and CIL formats."""

    name = SOURCE
    folder = "casas"
    role = "occupancy timing (room occupancy by hour and weekday, session durations)"

    DATA_NAMES = ("data", "annotated")
    SKIP_PREFIXES = ("README", "LICENSE", "PROVENANCE", "SHA256SUMS")

    def __init__(self) -> None:
        #: lines read per file (N_raw of the accounting), filled by iter_events
        self.raw_rows: dict[str, int] = {}
        #: detected format per file
        self.formats: dict[str, str] = {}

    def discover(self, root: Path) -> list[Path]:
        """Event logs under ``root``: files named ``data``/``annotated`` and ``*.txt`` logs."""
        out = []
        for p in sorted(root.rglob("*")):
            if not p.is_file() or p.name.startswith(self.SKIP_PREFIXES):
                continue
            if p.name in self.DATA_NAMES or p.suffix == ".txt":
                out.append(p)
        return out

    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        path = Path(path)
        rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.as_posix()
        fmt = sniff_format(path)
        self.formats[rel] = fmt
        dataset, household = home_of(path, root)
        ctx = _Ctx(rel, dataset, household, ACTOR_CONTEXTS.get(dataset, "unknown"))
        parser = _Parser(fmt, dataset, rel, quarantine, unmapped)
        home = _Home(ctx, quarantine, unmapped)
        n = 0
        with open(path, encoding="ascii", errors="replace", newline=None) as fh:
            for n, line in enumerate(fh, start=1):
                rec = parser.parse(n, line.rstrip("\n"))
                if rec is not None:
                    yield from home.feed(rec)
        self.raw_rows[rel] = n
        yield from home.finish()
