"""OPPORTUNITY (UCI): 4 subjects x (5 ADL runs + 1 drill run) in one sensor-rich kitchen.

Each ``S<k>-ADL<n>.dat`` / ``S<k>-Drill.dat`` is a text matrix, one line per sample at 30 Hz,
250 space-separated columns, **no header**, missing values as the literal ``NaN``
(``research/source-formats.md`` section 3). Column 1 is ``MILLISEC`` since the start of the
run; 244-250 are seven independent label tracks. The adapter

* takes column and label meanings from the dataset's own ``column_names.txt`` and
  ``label_legend.txt`` (:func:`parse_columns`, :func:`parse_legend`), naming the three
  object acceleration columns X/Y/Z by position (all three are called ``accX`` upstream)
  and checking the label code arithmetic (left = right - 200; ML = verb x 1000 + object);
* emits every label track as its own segments (tracks overlap; code 0 = unlabelled is not
  a segment): ``activity`` for Locomotion and HL_Activity, ``object_interaction`` for the
  arm verb / arm object tracks and the mid-level gestures (decoded into verb + object);
* turns the reed switches into ``object_state`` changes of their fixture (fridge,
  dishwasher, drawers: closed / half_open / open / between, ``reed_switches.tsv``);
  NaN samples hold the last known state.

Times are ``relative``: MILLISEC placed on the epoch day of ``parameters.json``.
"""

from __future__ import annotations

import csv
import functools
import re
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
SOURCE = "opportunity"
DAT_RE = re.compile(r"^S(\d+)-(ADL(\d+)|Drill)\.dat$")
COLUMN_RE = re.compile(r"^Column:\s+(\d+)\s+(.*?)\s*$")
LABEL_TRACKS = ("Locomotion", "HL_Activity", "LL_Left_Arm", "LL_Left_Arm_Object",
                "LL_Right_Arm", "LL_Right_Arm_Object", "ML_Both_Arms")
ACTIVITY_TRACKS = ("Locomotion", "HL_Activity")
VERB_TRACKS = {"LL_Left_Arm": "left arm", "LL_Right_Arm": "right arm"}
OBJECT_TRACKS = {"LL_Left_Arm_Object": "left arm", "LL_Right_Arm_Object": "right arm"}
ACTOR_CONTEXT = "single subject, scripted ADL run"


def parameters() -> dict:
    """``parameters.json`` of this adapter (each value with its tag and provenance)."""
    return adapter_parameters(HERE)


def _param(name: str):
    return adapter_parameter(HERE, name)


# --------------------------------------------------------------------------- maps

@dataclass(frozen=True)
class Column:
    """One column of the data matrix (1-based ``number``)."""

    number: int
    name: str       # e.g. 'Accelerometer CUP accY' (object axes renamed by position)
    kind: str       # 'time', 'Accelerometer', 'InertialMeasurementUnit', 'REED SWITCH', 'label', ...
    formula: str | None
    unit: str | None


def parse_columns(path: Path) -> list[Column]:
    """``column_names.txt`` -> the 250 columns in order.

    Lines are ``Column: <n> <name>[; value = <formula>, unit = <unit>]`` (CRLF or LF). The
    three acceleration columns of each object are all named ``accX`` upstream; they are
    renamed ``accX``/``accY``/``accZ`` by position so names are unique.
    """
    text = path.read_text(encoding="ascii")
    cols: list[Column] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        m = COLUMN_RE.match(line.strip())
        if not m:
            continue
        number, rest = int(m.group(1)), m.group(2)
        name, _, spec = rest.partition(";")
        formula = unit = None
        if spec:
            fm = re.match(r"\s*value = (.*), unit = (.*)$", spec)
            if not fm:
                msg = describe("column spec not 'value = ..., unit = ...'", file=path, line=lineno,
                               found=spec.strip())
                raise SourceFormatError(msg)
            formula, unit = fm.group(1).strip(), fm.group(2).strip()
        name = name.strip()
        kind = "time" if number == 1 else ("label" if name in LABEL_TRACKS else
                                           ("REED SWITCH" if name.startswith("REED SWITCH")
                                            else name.split(" ")[0]))
        cols.append(Column(number, name, kind, formula, unit))
    expected = list(range(1, _param("n_columns") + 1))
    if [c.number for c in cols] != expected:
        msg = describe("column list is not 1..250 in order", file=path,
                       expected="Column: 1 ... Column: 250", found=f"{len(cols)} columns")
        raise SourceFormatError(msg)
    return _rename_object_axes(cols)


def _rename_object_axes(cols: list[Column]) -> list[Column]:
    out = list(cols)
    i = 0
    while i < len(out):
        c = out[i]
        if c.name.endswith(" accX") and i + 2 < len(out) and out[i + 1].name == c.name == out[i + 2].name:
            stem = c.name[: -len("accX")]
            for k, axis in enumerate("XYZ"):
                o = out[i + k]
                out[i + k] = Column(o.number, f"{stem}acc{axis}", o.kind, o.formula, o.unit)
            i += 3
        else:
            i += 1
    return out


@dataclass(frozen=True)
class Legend:
    """``label_legend.txt``: track -> {code: label name}."""

    tracks: dict[str, dict[int, str]]

    def name(self, track: str, code: int) -> str | None:
        return self.tracks.get(track, {}).get(code)

    def decode_ml(self, code: int) -> tuple[str, str]:
        """Mid-level gesture code -> (right-arm verb, right-arm object): code = verb*1000 + object."""
        verb = self.name("LL_Right_Arm", code // 1000)
        obj = self.name("LL_Right_Arm_Object", code % 1000)
        if verb is None or obj is None:
            msg = describe("ML_Both_Arms code does not decode as verb*1000 + object", record=code,
                           expected="LL_Right_Arm code (401-413) * 1000 + LL_Right_Arm_Object code (501-523)",
                           found=code)
            raise SourceFormatError(msg)
        return verb, obj


def parse_legend(path: Path) -> Legend:
    """Parse ``label_legend.txt`` (rows ``<code>   -   <track>   -   <name>``) and check it.

    Checks the documented arithmetic: left-arm codes are right-arm codes - 200 with the
    same names (verbs 201-213 / 401-413, objects 301-323 / 501-523) and every ML code
    decodes as right-arm verb * 1000 + right-arm object.
    """
    tracks: dict[str, dict[int, str]] = {t: {} for t in LABEL_TRACKS}
    lines = path.read_text(encoding="ascii").splitlines()
    for lineno, line in enumerate(lines, start=1):
        if not line.strip() or line.startswith("Unique index"):
            continue
        parts = [p.strip() for p in line.split("   -   ")]
        if len(parts) != 3 or not parts[0].isdigit() or parts[1] not in tracks:
            msg = describe("legend row is not '<code>   -   <track>   -   <label>'", file=path,
                           line=lineno, found=line)
            raise SourceFormatError(msg)
        tracks[parts[1]][int(parts[0])] = parts[2]
    legend = Legend(tracks)
    for left, right in (("LL_Left_Arm", "LL_Right_Arm"), ("LL_Left_Arm_Object", "LL_Right_Arm_Object")):
        shifted = {code - 200: name for code, name in tracks[right].items()}
        if shifted != tracks[left]:
            msg = describe(f"{left} codes are not {right} codes - 200 with the same names", file=path,
                           expected=shifted, found=tracks[left])
            raise SourceFormatError(msg)
    for code in tracks["ML_Both_Arms"]:
        legend.decode_ml(code)
    return legend


@dataclass(frozen=True)
class ReedSwitch:
    column: int
    switch: str     # 'FRIDGE S3'
    fixture: str    # 'FRIDGE'
    position: str   # closed | half_open | open | any
    room_raw: str


@functools.cache
def _reed_table() -> dict[str, tuple[str, str, str]]:
    path = HERE / "reed_switches.tsv"
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader((ln for ln in fh if ln.strip() and not ln.startswith("#")),
                                   delimiter="\t"))
    return {r["switch"]: (r["fixture"], r["position"], r["room_raw"]) for r in rows}


def reed_switches(columns: list[Column]) -> list[ReedSwitch]:
    """Reed switch columns joined with ``reed_switches.tsv`` (every switch must be listed)."""
    table = _reed_table()
    out = []
    for c in columns:
        if c.kind != "REED SWITCH":
            continue
        switch = c.name[len("REED SWITCH "):]
        if switch not in table:
            msg = describe("reed switch not in adapters/opportunity/reed_switches.tsv", record=c.number,
                           found=switch, fix="add its fixture and position to reed_switches.tsv")
            raise ConfigError(msg)
        fixture, position, room = table[switch]
        out.append(ReedSwitch(c.number, switch, fixture, position, room))
    return out


def find_maps(path: Path, root: Path) -> tuple[Path, Path]:
    """``column_names.txt`` and ``label_legend.txt`` for a ``.dat``: beside it, else under root."""
    for folder in (path.parent, root / "OpportunityUCIDataset" / "dataset", root):
        cn, ll = folder / "column_names.txt", folder / "label_legend.txt"
        if cn.is_file() and ll.is_file():
            return cn, ll
    msg = describe("OPPORTUNITY maps not found", file=path,
                   expected="column_names.txt and label_legend.txt beside the .dat file",
                   fix="copy them from the official archive's dataset/ folder")
    raise SourceFormatError(msg)


@functools.cache
def _maps(cn: Path, ll: Path) -> tuple[list[Column], Legend, list[ReedSwitch]]:
    cols = parse_columns(cn)
    return cols, parse_legend(ll), reed_switches(cols)


# --------------------------------------------------------------------------- reading a run

def _read_fast(path: Path, n_cols: int) -> np.ndarray | None:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    names = [f"c{i}" for i in range(1, n_cols + 1)]
    try:
        table = pacsv.read_csv(
            path, read_options=pacsv.ReadOptions(column_names=names),
            parse_options=pacsv.ParseOptions(delimiter=" "),
            convert_options=pacsv.ConvertOptions(column_types=dict.fromkeys(names, pa.float64()),
                                                 null_values=["NaN"], strings_can_be_null=False),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return None
    cols = [np.concatenate([ch.to_numpy(zero_copy_only=False) for ch in col.chunks])
            if col.num_chunks else np.zeros(0) for col in table.columns]
    return np.array(cols, dtype=np.float64).T


def _read_slow(path: Path, n_cols: int, issues: list) -> tuple[np.ndarray, np.ndarray]:
    rows, lines = [], []
    with open(path, encoding="ascii", errors="replace", newline=None) as fh:
        for lineno, line in enumerate(fh, start=1):
            cells = line.split()
            if len(cells) != n_cols:
                issues.append(("field_count", lineno, f"{len(cells)} values", f"{n_cols} values"))
                continue
            try:
                rows.append([float(c) for c in cells])  # float('NaN') is NaN
            except ValueError:
                bad = next(c for c in cells if not _is_number(c))
                issues.append(("not_numeric", lineno, bad, "a number or NaN"))
                continue
            lines.append(lineno)
    return np.array(rows, dtype=np.float64).reshape(-1, n_cols), np.array(lines, dtype=np.int64)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@dataclass
class Run:
    matrix: np.ndarray      # (samples, 250) float64, NaN = missing
    lines: np.ndarray       # 1-based line number of each kept sample
    raw_rows: int
    issues: list[tuple[str, int, object, str]]


def read_run(path: Path, legend: Legend, reeds: list[ReedSwitch]) -> Run:
    """Parse and check one ``.dat`` file; bad lines are listed in ``issues`` and left out."""
    n_cols = _param("n_columns")
    issues: list[tuple[str, int, object, str]] = []
    m = _read_fast(path, n_cols)
    if m is not None:
        lines = np.arange(1, len(m) + 1, dtype=np.int64)
        raw_rows = len(m)
    else:
        m, lines = _read_slow(path, n_cols, issues)
        raw_rows = int(lines[-1]) if len(lines) else 0
        raw_rows = max(raw_rows, max((i[1] for i in issues), default=0))
    keep = np.ones(len(m), dtype=bool)
    # labels: integers known to the legend (0 = unlabelled)
    for k, track in enumerate(LABEL_TRACKS):
        col = m[:, n_cols - len(LABEL_TRACKS) + k]
        known = np.array(sorted(legend.tracks[track]) + [0], dtype=np.float64)
        bad = ~np.isin(col, known)
        for i in np.flatnonzero(bad & keep):
            issues.append(("unknown_label", int(lines[i]), f"{track}={col[i]:g}", f"a {track} code of label_legend.txt or 0"))
        keep &= ~bad
    reed_cols = [r.column - 1 for r in reeds]
    reed = m[:, reed_cols]
    bad = ~(np.isnan(reed) | (reed == 0) | (reed == 1)).all(axis=1)
    for i in np.flatnonzero(bad & keep):
        issues.append(("reed_value_not_binary", int(lines[i]), m[i, reed_cols].tolist(), "0, 1 or NaN"))
    keep &= ~bad
    ms = m[:, 0]
    bad = np.isnan(ms)
    for i in np.flatnonzero(bad & keep):
        issues.append(("millisec_missing", int(lines[i]), "NaN", "MILLISEC of the sample"))
    keep &= ~bad
    # MILLISEC must increase; a sample not after the last kept one is left out
    kept_idx = np.flatnonzero(keep)
    if len(kept_idx):
        running = np.maximum.accumulate(ms[kept_idx])
        back = np.r_[False, ms[kept_idx][1:] <= running[:-1]]
        for i in kept_idx[back]:
            issues.append(("millisec_not_increasing", int(lines[i]), f"{ms[i]:g}", "MILLISEC greater than the previous sample's"))
        keep[kept_idx[back]] = False
    issues.sort(key=lambda t: t[1])
    return Run(m[keep], lines[keep], raw_rows, issues)


# --------------------------------------------------------------------------- adapter

class OpportunityAdapter(Adapter):
    """OPPORTUNITY ``S<k>-ADL<n>.dat`` and ``S<k>-Drill.dat`` runs."""

    name = SOURCE
    folder = "opportunity"
    role = "activity context (activity-object context and durations, fixture open/close states)"

    def __init__(self) -> None:
        #: samples (lines) read per file, the N_raw of the accounting
        self.raw_rows: dict[str, int] = {}

    def discover(self, root: Path) -> list[Path]:
        """Every run file under ``root``, by subject then ADL1..ADL5, Drill."""
        found = [p for p in root.rglob("*.dat") if DAT_RE.match(p.name)]

        def order(p: Path) -> tuple:
            m = DAT_RE.match(p.name)
            return (str(p.parent), int(m.group(1)), int(m.group(3)) if m.group(3) else 99)

        return sorted(found, key=order)

    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        path = Path(path)
        rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.as_posix()
        m = DAT_RE.match(path.name)
        if not m:
            msg = describe("not an OPPORTUNITY run file name", file=path,
                           expected="S<k>-ADL<n>.dat or S<k>-Drill.dat", found=path.name)
            raise SourceFormatError(msg)
        subject, run_name = f"S{m.group(1)}", m.group(2)
        columns, legend, reeds = _maps(*find_maps(path, root))
        run = read_run(path, legend, reeds)
        for reason, lineno, found, expected in run.issues:
            quarantine.add(reason, rel, lineno, found=found, expected=expected)
        self.raw_rows[rel] = run.raw_rows
        ctx = _Ctx(rel, subject, run_name)
        yield from self._label_segments(ctx, run, legend, unmapped)
        yield from self._reed_states(ctx, run, reeds, unmapped)

    # ---- label tracks
    def _label_segments(self, ctx: _Ctx, run: Run, legend: Legend,
                        unmapped: Unmapped) -> Iterator[SourceEvent]:
        n_cols = _param("n_columns")
        ms = run.matrix[:, 0]
        if not len(ms):
            return
        period = 1000.0 / _param("sample_rate_hz")
        ends_ms = np.r_[ms[1:], ms[-1] + period]  # a sample lasts until the next one
        for k, track in enumerate(LABEL_TRACKS):
            codes = run.matrix[:, n_cols - len(LABEL_TRACKS) + k].astype(np.int64)
            starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
            stops = np.r_[starts[1:], len(codes)] - 1  # last sample of the run
            for s, e in zip(starts.tolist(), stops.tolist(), strict=True):
                code = int(codes[s])
                if code == 0:  # unlabelled
                    continue
                yield self._segment(ctx, track, code, legend, run, s, ms[s], ends_ms[e], unmapped)

    def _segment(self, ctx: _Ctx, track: str, code: int, legend: Legend, run: Run, s: int,
                 t0_ms: float, t1_ms: float, unmapped: Unmapped) -> SourceEvent:
        label = legend.name(track, code)
        kw: dict = {}
        if track in ACTIVITY_TRACKS:
            kind = "activity"
            kw.update(activity=normalize(SOURCE, "activities", label, unmapped), activity_raw=label)
            if track == "Locomotion":
                kw["verb"] = label.lower()
        elif track in VERB_TRACKS:
            kind = "object_interaction"
            kw.update(verb=label.lower(), actor_context=f"{ACTOR_CONTEXT}; {VERB_TRACKS[track]}")
        elif track in OBJECT_TRACKS:
            kind = "object_interaction"
            kw.update(object_raw=label, object_category=normalize(SOURCE, "objects", label, unmapped),
                      actor_context=f"{ACTOR_CONTEXT}; {OBJECT_TRACKS[track]}")
        else:  # ML_Both_Arms: code arithmetic gives verb and object
            kind = "object_interaction"
            verb, obj = legend.decode_ml(code)
            kw.update(verb=verb.lower(), object_raw=obj,
                      object_category=normalize(SOURCE, "objects", obj, unmapped),
                      activity_raw=label, actor_context=f"{ACTOR_CONTEXT}; both arms")
        kw.setdefault("actor_context", ACTOR_CONTEXT)
        line = int(run.lines[s])
        return ctx.event(f"/{track}", kind, line, t0_ms, t1_ms, "measured",
                         prov_upstream_id=f"{track}:{code}", **kw)

    # ---- reed switches -> fixture states
    def _reed_states(self, ctx: _Ctx, run: Run, reeds: list[ReedSwitch],
                     unmapped: Unmapped) -> Iterator[SourceEvent]:
        ms = run.matrix[:, 0]
        by_fixture: dict[str, list[ReedSwitch]] = {}
        for r in reeds:
            by_fixture.setdefault(r.fixture, []).append(r)
        for fixture, switches in by_fixture.items():
            bits = run.matrix[:, [r.column - 1 for r in switches]]
            states = _fixture_states(bits, [r.position for r in switches])
            prev = None
            obj = normalize(SOURCE, "objects", fixture, unmapped)
            room = normalize(SOURCE, "rooms", switches[0].room_raw, unmapped)
            for i in np.flatnonzero(states != None).tolist():  # noqa: E711 - elementwise on object array
                st = states[i]
                if st == prev:
                    continue
                value = ",".join(f"{r.switch}={'NaN' if np.isnan(b) else int(b)}"
                                 for r, b in zip(switches, bits[i], strict=True))
                yield ctx.event(f"/{fixture}", "object_state", int(run.lines[i]), ms[i], None, "derived",
                                object_raw=fixture, object_category=obj, room=room,
                                room_raw=switches[0].room_raw, from_state=prev, to_state=st,
                                sensor_id="REED SWITCH " + fixture, value_raw=value,
                                actor_context=ACTOR_CONTEXT)
                prev = st


def _fixture_states(bits: np.ndarray, positions: list[str]) -> np.ndarray:
    """Per sample fixture state from its reed switches (object array, None = unknown).

    One active switch of a triplet gives its position; none active means the fixture is
    between positions ('between'); two or more active is 'ambiguous'. A sample with any
    NaN switch is unknown (None): the state is held. The single UPPERDRAWER switch
    (position 'any') gives 'switch_on'/'switch_off' only, as documented.
    """
    n = len(bits)
    out = np.full(n, None, dtype=object)
    missing = np.isnan(bits).any(axis=1)
    if positions == ["any"]:
        on = bits[:, 0] == 1
        out[~missing & on] = "switch_on"
        out[~missing & ~on] = "switch_off"
        return out
    active = np.nan_to_num(bits, nan=0.0) == 1
    count = active.sum(axis=1)
    names = np.array(positions, dtype=object)
    first = np.argmax(active, axis=1)
    out[(count == 1) & ~missing] = names[first[(count == 1) & ~missing]]
    out[(count == 0) & ~missing] = "between"
    out[(count > 1) & ~missing] = "ambiguous"
    return out


@dataclass(frozen=True)
class _Ctx:
    rel: str
    subject: str
    run: str

    @functools.cached_property
    def epoch(self) -> datetime:
        d = date.fromisoformat(_param("relative_epoch"))
        return datetime(d.year, d.month, d.day)

    def time(self, ms: float) -> datetime:
        return self.epoch + timedelta(milliseconds=float(ms))

    def event(self, key: str, kind: str, line: int, t0_ms: float, t1_ms: float | None,
              measurement: str, **kw) -> SourceEvent:
        t0 = self.time(t0_ms)
        t1 = self.time(t1_ms) if t1_ms is not None else None
        return SourceEvent(
            event_key=f"{SOURCE}/{self.rel}/{line}{key}", source=SOURCE, dataset="opportunity",
            household=self.subject, session=self.run, event_kind=kind, time_basis="relative",
            t_start=t0, t_end=t1, duration_s=(t1 - t0).total_seconds() if t1 else None,
            measurement=measurement, prov_file=self.rel, prov_index=line, actor=self.subject, **kw)
