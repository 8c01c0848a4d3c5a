"""HOMER / HOMER+ adapter: simulated day scripts, simulator effects, processed daily graphs.

Formats: ``research/source-formats.md`` section 6 and ``adapters/homer/README.md``. Every
event is ``measurement = simulated`` and ``time_basis = simulated``: minutes from the
simulated midnight (values over 1440 run into the next day) on a fixed epoch day, because
HOMER days are independent samples, not a calendar (each day restarts from the same scene
graph). Object ids are keyed by (dataset, household, id): ``object_instance =
"<dataset>/<household>/<id>"``; classes come from that dataset's own files.

Per simulated day the inputs overlap; to count each fact once the adapter emits:
- activities from the day script header (``scripts_*/NNN.txt``), else from the converted
  script's ``schedule``, else from the routine JSON's activity labels;
- object moves from the converted script's ``[TELEPORT]`` effects (ids, exact times), else
  from the day script's ``-``/``+`` graph-change pairs, else from the processed day's
  parent changes (10-minute grid), else from the routine JSON graphs;
- state changes and actions from the day script;
- one start-of-day -> end-of-day placement per movable object (``object_state``, verb
  ``day_terminal``) from the processed day, else from the routine JSON.
"""

from __future__ import annotations

import ast
import json
import re
from collections.abc import Iterator
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from adapters.base import Adapter, Quarantine, SourceEvent, Unmapped
from adapters.vocab import aliases, normalize
from evoworld_build.errors import SourceFormatError, describe

from .torch_zip import load_pt

SOURCE = "homer"
#: Simulated clock origin: minute 0 of every simulated day.
SIM_EPOCH = datetime(2000, 1, 1)
HEADER = re.compile(r"^(?P<act>[A-Za-z_]+) \((?P<a>\d\d:\d\d) - (?P<b1>1day - )?(?P<b>\d\d:\d\d)\) ?$")
BLOCK = re.compile(r"^### (?P<act>[A-Za-z_]+)-(?P<n>\d+[a-d]?)\.txt$")
ACTION = re.compile(r"^\[(?P<verb>[A-Z]+)\](?: <(?P<c1>[^>]+)> \((?P<i1>-?\d+)\))?"
                    r"(?: <(?P<c2>[^>]+)> \((?P<i2>-?\d+)\))? \[(?P<step>\d+)\]$")
TIME = re.compile(r"^(\d+(?:\.\d+)?)(<<Activity Change>>)?$")
MICRO = re.compile(r"^## .* until (1day - )?\d\d:\d\d$")
STATE = re.compile(r"^\(s\)(-?\d+)([A-Za-z_]+)(\[.*\])->(\[.*\])$")
EDGE = re.compile(r"^(?P<sign>[-+]) (?P<obj>[A-Za-z_]+) (?P<rel>ON|INSIDE) (?P<dst>[A-Za-z_]+)$")
MOVED = re.compile(r"^\d+(?:\.\d+)?: [A-Za-z_, ]+ (moved|moved_under_sensor)$")
TELEPORT = re.compile(r"^\[TELEPORT\] <(?P<c1>[^>]+)> \((?P<i1>-?\d+)\) <(?P<c2>[^>]+)> \((?P<i2>-?\d+)\) \[\d+\]$")
def hhmm(text: str, next_day: bool = False) -> float:
    """``"06:10"`` -> 370.0 minutes; ``1day - HH:MM`` adds 1440."""
    h, m = text.split(":")
    return int(h) * 60 + int(m) + (1440 if next_day else 0)


def sim_time(minutes: float) -> datetime:
    # rounding noise (1503.9999999999955) is kept to the microsecond
    return SIM_EPOCH + timedelta(minutes=float(minutes))


class _Day:
    """Where one simulated day's files are, to decide which file supplies which events."""

    def __init__(self, dataset: str, household: str, split: str, day: str, folder: Path) -> None:
        self.dataset, self.household, self.split, self.day = dataset, household, split, day
        self.folder = folder
        self.session = f"{household}/{split}/{day}"


class HomerAdapter(Adapter):
    """HOMER (CoRL 2022) and HOMER+ (CoRL 2023): simulated activity order and terminal states."""

    name = SOURCE
    folder = "homer"
    role = "simulated long-horizon activity order and terminal-state priors (marked simulated)"

    def __init__(self) -> None:
        super().__init__()
        self._classes: dict[tuple[str, str], dict[int, str]] = {}  # (dataset, household) -> id -> class
        self._initial_parent: dict[tuple[str, str], dict[int, int]] = {}
        self._static: dict[tuple[str, str], set[int]] = {}  # common_data.json 'static_nodes'

    # ----------------------------------------------------------------- discovery
    def discover(self, root: Path) -> list[Path]:
        """Lookups first, then per household: processed days, routines, converted, day scripts."""
        out: list[Path] = []
        plus, homer = root / "HOMER_PLUS", root / "SpatioTemporalObjectTracking" / "data" / "HOMER"
        if (plus / "common_data.json").is_file():
            out.append(plus / "common_data.json")
        for hh in sorted(p for p in plus.glob("Household*") if p.is_dir()):
            for pattern in ("processed_seqLM_coarse/common_data.json", "processed_seqLM_coarse/*/*.pt",
                            "routines_*/*.json", "converted_scripts_*/*.json", "scripts_*/*.txt"):
                out += sorted(hh.glob(pattern))
        for hh in sorted(p for p in homer.glob("household*") if p.is_dir()):
            out += sorted(hh.glob("processed/common_data.json")) + sorted(hh.glob("processed/*/*.pt"))
        return out

    def count_raw(self, path: Path, root: Path) -> int:
        """Raw unit = simulated day sequence: one per day, counted once over its files."""
        day = self._day_of(path, root)
        if day is None:
            return 0
        return 1 if path == self._primary_file(path, day) else 0

    def _primary_file(self, path: Path, day: _Day) -> Path:
        """The first existing of script, converted script, routine, processed day for ``day``."""
        for candidate in self._siblings(day):
            if candidate.is_file():
                return candidate
        return path

    @staticmethod
    def _siblings(day: _Day) -> list[Path]:
        """Candidate files of one day: script, converted script, routine, processed (2 layouts)."""
        hh = day.folder
        return [hh / f"scripts_{day.split}" / f"{day.day}.txt",
                hh / f"converted_scripts_{day.split}" / f"{day.day}.json",
                hh / f"routines_{day.split}" / f"{day.day}.json",
                hh / "processed_seqLM_coarse" / day.split / f"{day.day}.pt",
                hh / "processed" / day.split / f"{day.day}.pt"]

    @staticmethod
    def _day_of(path: Path, root: Path) -> _Day | None:
        parts = path.parts
        for i, part in enumerate(parts):
            if re.fullmatch(r"Household[A-Z]|household\d+", part):
                dataset = "homer_plus" if part.startswith("Household") else "homer"
                folder, rest = Path(*parts[:i + 1]), parts[i + 1:]
                if not path.stem.isdigit():
                    return None
                if len(rest) == 2 and path.suffix in (".txt", ".json") and "_" in rest[0]:
                    return _Day(dataset, part, rest[0].rsplit("_", 1)[-1], path.stem, folder)
                if len(rest) == 3 and path.suffix == ".pt":
                    return _Day(dataset, part, rest[1], path.stem, folder)
                return None
        return None

    # ------------------------------------------------------------------- parsing
    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name
        self.raw_rows[rel] = self.count_raw(path, root)  # one per simulated day, from file names only
        if path.name == "common_data.json":
            self._read_common(path, root)
            return
        day = self._day_of(path, root)
        if day is None:
            msg = describe("not a HOMER day file this adapter reads", file=path,
                           expected="Household<X>/{scripts,converted_scripts,routines}_<split>/NNN.* or "
                                    "processed*/<split>/NNN.pt")
            raise SourceFormatError(msg)
        self._ensure_classes(path, day)
        sib = self._siblings(day)
        has_txt, has_conv, has_routine = sib[0].is_file(), sib[1].is_file(), sib[2].is_file()
        if path.suffix == ".txt":
            yield from self._iter_script(path, rel, day, quarantine, unmapped, moves=not has_conv)
        elif path.parent.name.startswith("converted_scripts"):
            yield from self._iter_converted(path, rel, day, quarantine, unmapped, schedule=not has_txt)
        elif path.parent.name.startswith("routines"):
            yield from self._iter_routine(path, rel, day, quarantine, unmapped,
                                          activities=not (has_txt or has_conv), moves=not (has_txt or has_conv))
        else:
            yield from self._iter_processed(path, rel, day, quarantine, unmapped,
                                            moves=not (has_txt or has_conv or has_routine),
                                            terminal=not has_routine)

    def _read_common(self, path: Path, root: Path) -> None:
        doc = _load_json(path)
        ids, classes = _literal(doc.get("node_ids")), _literal(doc.get("node_classes"))
        if not isinstance(ids, list) or not isinstance(classes, list) or len(ids) != len(classes):
            msg = describe("common_data.json node_ids/node_classes missing or of different length", file=path,
                           expected="two parallel lists", found=(type(ids).__name__, type(classes).__name__))
            raise SourceFormatError(msg)
        table = {int(i): str(c) for i, c in zip(ids, classes, strict=True)}
        hh = next((p for p in path.parts if re.fullmatch(r"Household[A-Z]|household\d+", p)), "*")
        dataset = "homer" if "SpatioTemporalObjectTracking" in path.parts else "homer_plus"
        self._classes[(dataset, hh)] = table
        self._static[(dataset, hh)] = {int(i) for i in _literal(doc.get("static_nodes")) or []}

    def _ensure_classes(self, path: Path, day: _Day) -> None:
        if self._class_table(day):
            return
        for cand in (path.parents[1] / "common_data.json", path.parents[2] / "common_data.json",
                     path.parents[1] / "processed_seqLM_coarse" / "common_data.json"):
            if cand.is_file():
                self._read_common(cand, cand.parent)
                if self._class_table(day):
                    return

    def _class_table(self, day: _Day) -> dict[int, str]:
        return self._classes.get((day.dataset, day.household)) or self._classes.get((day.dataset, "*"), {})

    def _base(self, day: _Day, rel: str, index: int, sub: int | None = None, **fields) -> SourceEvent:
        key = f"{SOURCE}/{rel}/{index}" + (f"/{sub}" if sub is not None else "")
        return SourceEvent(event_key=key, source=SOURCE, dataset=day.dataset, household=day.household,
                           session=day.session, time_basis="simulated", measurement="simulated",
                           actor=f"{day.household}/resident", actor_context="simulated-agent, one resident",
                           prov_file=rel, prov_index=index, **fields)

    def _instance(self, day: _Day, node: int) -> str:
        return f"{day.dataset}/{day.household}/{node}"

    # --- day script (.txt)
    def _iter_script(self, path: Path, rel: str, day: _Day, quarantine: Quarantine,
                     unmapped: Unmapped, moves: bool) -> Iterator[SourceEvent]:
        lines = path.read_text(encoding="ascii").split("\n")
        n = 0
        # header: activity lines until the first blank line
        while n < len(lines) and lines[n].strip():
            m = HEADER.match(lines[n])
            if m:
                t0, t1 = hhmm(m["a"]), hhmm(m["b"], bool(m["b1"]))
                if t1 < t0:
                    quarantine.add("header interval ends before it starts", rel, n + 1, found=lines[n])
                else:
                    yield self._base(day, rel, n + 1, event_kind="activity", t_start=sim_time(t0),
                                     t_end=sim_time(t1), duration_s=(t1 - t0) * 60.0,
                                     activity=normalize(SOURCE, "activities", m["act"], unmapped),
                                     activity_raw=m["act"], prov_upstream_id=f"{day.session}/header/{n + 1}")
            else:
                quarantine.add("header line is not '<activity> (HH:MM - HH:MM)'", rel, n + 1, found=lines[n])
            n += 1
        activity, pending, block_removed = None, None, {}
        t_now, room = None, None
        rooms = aliases(SOURCE, "rooms")
        for lineno in range(n + 1, len(lines) + 1):
            line = lines[lineno - 1]
            if pending is not None:  # the line after an action must be its time
                tm = TIME.match(line)
                if tm:
                    t_now = float(tm.group(1))
                    yield self._action_event(day, rel, pending, t_now, activity, unmapped)
                    pending = None
                    continue
                quarantine.add("action without a time line", rel, pending[0], found=line,
                               expected="minutes, e.g. 370.25")
                pending = None
            if not line.strip() or line == "<<Graph Changes>>" or line == "<<Activity Change>>":
                continue
            if m := BLOCK.match(line):
                activity, block_removed = m["act"], {}
            elif m := ACTION.match(line):
                if m["verb"] == "WALK" and m["c1"] and m["c1"].lower() in rooms:
                    room = m["c1"]  # the resident's room: the last room walked to
                pending = (lineno, m, room)
            elif TIME.match(line) or MICRO.match(line) or MOVED.match(line):
                # stray times repeat the previous one; 'moved' lines restate graph changes
                continue
            elif m := STATE.match(line.strip()):
                try:
                    before, after = ast.literal_eval(m.group(3)), ast.literal_eval(m.group(4))
                except (ValueError, SyntaxError):
                    quarantine.add("state list not a Python list literal", rel, lineno, found=line)
                    continue
                node, cls = int(m.group(1)), m.group(2)
                if t_now is None:
                    quarantine.add("state change before any timed action", rel, lineno, found=line)
                    continue
                yield self._base(day, rel, lineno, event_kind="object_state", t_start=sim_time(t_now),
                                 activity=normalize(SOURCE, "activities", activity, unmapped), activity_raw=activity,
                                 object_category=normalize(SOURCE, "objects", cls, unmapped), object_raw=cls,
                                 object_instance=self._instance(day, node), verb="state_change",
                                 from_state=",".join(sorted(before)), to_state=",".join(sorted(after)),
                                 value_raw=line.strip())
            elif m := EDGE.match(line.strip()):
                if m["sign"] == "-":
                    block_removed[m["obj"]] = m["dst"]
                elif moves and t_now is not None:
                    yield self._base(day, rel, lineno, event_kind="object_move", t_start=sim_time(t_now),
                                     activity=normalize(SOURCE, "activities", activity, unmapped),
                                     activity_raw=activity,
                                     object_category=normalize(SOURCE, "objects", m["obj"], unmapped),
                                     object_raw=m["obj"], verb=m["rel"].lower(),
                                     from_state=block_removed.pop(m["obj"], None), to_state=m["dst"],
                                     value_raw=line.strip())
            else:
                quarantine.add("line matches no day-script grammar rule", rel, lineno, found=line)
        if pending is not None:
            quarantine.add("action without a time line", rel, pending[0], found="<end of file>")

    def _action_event(self, day: _Day, rel: str, pending: tuple, t: float, activity: str | None,
                      unmapped: Unmapped) -> SourceEvent:
        lineno, m, room = pending
        target = m["c2"]
        is_room = bool(m["c1"]) and m["c1"].lower() in aliases(SOURCE, "rooms")
        return self._base(day, rel, lineno, event_kind="object_interaction", t_start=sim_time(t),
                          activity=normalize(SOURCE, "activities", activity, unmapped), activity_raw=activity,
                          room=normalize(SOURCE, "rooms", room, unmapped), room_raw=room,
                          object_category=None if is_room else normalize(SOURCE, "objects", m["c1"], unmapped),
                          object_raw=m["c1"],
                          object_instance=self._instance(day, int(m["i1"])) if m["i1"] else None,
                          verb=m["verb"].lower(),
                          to_state=target, prov_upstream_id=f"{day.session}/step/{m['step']}")

    # --- converted script (.json)
    def _iter_converted(self, path: Path, rel: str, day: _Day, quarantine: Quarantine,
                        unmapped: Unmapped, schedule: bool) -> Iterator[SourceEvent]:
        doc = _load_json(path)
        keys = ("lines", "timestamps", "activity_labels")
        if not isinstance(doc, dict) or any(not isinstance(doc.get(k), list) for k in keys):
            msg = describe("converted script lacks parallel lists", file=path, expected=list(keys),
                           found=sorted(doc) if isinstance(doc, dict) else type(doc).__name__)
            raise SourceFormatError(msg)
        if len({len(doc[k]) for k in keys}) != 1:
            msg = describe("converted script lists differ in length", file=path,
                           expected="one entry per step", found={k: len(doc[k]) for k in keys})
            raise SourceFormatError(msg)
        parent = dict(self._initial_parent.get((day.dataset, day.household), {}))
        classes = self._class_table(day)
        for k, (effects, t, act) in enumerate(zip(doc["lines"], doc["timestamps"], doc["activity_labels"],
                                                 strict=True)):
            for j, line in enumerate(effects or []):
                if not line.startswith("[TELEPORT]"):
                    continue  # OPEN/CLOSE/SWITCH effects restate the day script's state lines
                m = TELEPORT.match(line)
                if not m:
                    quarantine.add("TELEPORT effect not '[TELEPORT] <obj> (id) <dest> (id) [n]'", rel, k, found=line)
                    continue
                node, dest = int(m["i1"]), int(m["i2"])
                src = parent.get(node)
                parent[node] = dest
                yield self._base(day, rel, k, j, event_kind="object_move", t_start=sim_time(t),
                                 activity=normalize(SOURCE, "activities", act, unmapped), activity_raw=act,
                                 object_category=normalize(SOURCE, "objects", m["c1"], unmapped),
                                 object_raw=m["c1"], object_instance=self._instance(day, node), verb="teleport",
                                 from_state=classes.get(src) if src is not None else None, to_state=m["c2"],
                                 value_raw=line, prov_upstream_id=f"{day.session}/step/{k}")
        if schedule:  # no day script for this day: its state changes and schedule come from here
            for k, change in enumerate(doc.get("state_changes") or []):
                for j, item in enumerate(_state_items(change)):
                    if item is None:
                        quarantine.add("state change not [class, before, after]", rel, k, found=change)
                        continue
                    cls, before, after = item
                    yield self._base(day, rel, k, 1000 + j, event_kind="object_state",
                                     t_start=sim_time(doc["timestamps"][k]),
                                     activity=normalize(SOURCE, "activities", doc["activity_labels"][k], unmapped),
                                     activity_raw=doc["activity_labels"][k],
                                     object_category=normalize(SOURCE, "objects", cls, unmapped), object_raw=cls,
                                     verb="state_change", from_state=",".join(sorted(before)),
                                     to_state=",".join(sorted(after)))
            for i, item in enumerate(doc.get("schedule") or []):
                try:
                    t0, t1, act = float(item["start"]), float(item["end"]), str(item["activity"])
                except (KeyError, TypeError, ValueError):
                    quarantine.add("schedule item not {activity, start, end}", rel, i, found=item)
                    continue
                yield self._base(day, rel, 100000 + i, event_kind="activity", t_start=sim_time(t0),
                                 t_end=sim_time(t1), duration_s=(t1 - t0) * 60.0,
                                 activity=normalize(SOURCE, "activities", act, unmapped), activity_raw=act,
                                 prov_upstream_id=f"{day.session}/schedule/{i}")

    # --- processed day (.pt)
    def _iter_processed(self, path: Path, rel: str, day: _Day, quarantine: Quarantine,
                        unmapped: Unmapped, moves: bool, terminal: bool) -> Iterator[SourceEvent]:
        doc = load_pt(path)
        if isinstance(doc, dict) and "edges" in doc:  # HOMER+: one dict with a (T, N, N) stack
            edges, times = np.asarray(doc["edges"]), np.asarray(doc["times"], dtype=float)
            node_ids = [int(i) for i in doc.get("node_ids", [])]
            classes = list(doc.get("class_names", [])) or [self._class_table(day).get(i, str(i)) for i in node_ids]
            movable = np.asarray(doc["active_edges"]).sum(axis=1) > 0 if "active_edges" in doc else None
        elif isinstance(doc, list) and doc and isinstance(doc[0], dict) and "edges" in doc[0]:  # HOMER
            edges = np.stack([np.asarray(doc[0]["prev_edges"])] + [np.asarray(s["edges"]) for s in doc])
            times = np.asarray([float(doc[0]["time"])] + [float(s["time"]) for s in doc])
            table = self._class_table(day)
            node_ids = list(table)
            classes = [table[i] for i in node_ids]
            movable = None
        else:
            msg = describe("processed day is neither a HOMER+ dict nor a HOMER sample list", file=path,
                           expected="{'edges','times',...} or [{'prev_edges','edges','time',...}]",
                           found=type(doc).__name__)
            raise SourceFormatError(msg)
        n_nodes = edges.shape[1]
        if edges.ndim != 3 or edges.shape[2] != n_nodes or len(classes) != n_nodes or len(times) != edges.shape[0]:
            msg = describe("processed day shapes disagree", file=path,
                           expected="edges (T, N, N), times (T,), N node classes",
                           found=(edges.shape, len(times), len(classes)))
            raise SourceFormatError(msg)
        has_parent = edges.sum(axis=2) > 0  # HOMER rooms have no parent (rows sum to 0)
        parents = np.where(has_parent, edges.argmax(axis=2), -1)
        if movable is None:  # HOMER: every node with a parent that common_data does not mark static
            static = self._static.get((day.dataset, day.household)) or self._static.get((day.dataset, "*"), set())
            movable = np.asarray([node_ids[n] not in static for n in range(n_nodes)]) & has_parent[0]
        self._initial_parent.setdefault((day.dataset, day.household), {
            node_ids[n]: node_ids[parents[0, n]] for n in range(n_nodes) if parents[0, n] >= 0 and node_ids})
        for n in range(n_nodes):
            if not movable[n] or parents[0, n] < 0:
                continue
            cls = classes[n]
            common = dict(object_category=normalize(SOURCE, "objects", cls, unmapped), object_raw=cls,
                          object_instance=self._instance(day, node_ids[n]) if node_ids else None)
            if moves:
                for t in np.flatnonzero(parents[1:, n] != parents[:-1, n]) + 1:
                    yield self._base(day, rel, int(t) * n_nodes + n, event_kind="object_move",
                                     t_start=sim_time(times[t]), verb="parent_change",
                                     from_state=classes[parents[t - 1, n]], to_state=classes[parents[t, n]],
                                     **common)
            if terminal:
                yield self._base(day, rel, n, event_kind="object_state", t_start=sim_time(times[0]),
                                 t_end=sim_time(times[-1]), duration_s=float(times[-1] - times[0]) * 60.0,
                                 verb="day_terminal", from_state=classes[parents[0, n]],
                                 to_state=classes[parents[-1, n]], **common)

    # --- routine JSON (documented only)
    def _iter_routine(self, path: Path, rel: str, day: _Day, quarantine: Quarantine, unmapped: Unmapped,
                      activities: bool, moves: bool) -> Iterator[SourceEvent]:
        doc = _load_json(path)
        if not isinstance(doc, dict) or not isinstance(doc.get("graphs"), list) or not isinstance(doc.get("times"), list):
            msg = describe("routine file lacks 'graphs' and 'times' lists", file=path,
                           expected='{"graphs": [...], "times": [...], "activities": [...]}')
            raise SourceFormatError(msg)
        graphs, times = doc["graphs"], doc["times"]
        if len(graphs) != len(times) or not graphs:
            msg = describe("routine graphs and times differ in length", file=path,
                           expected="one time per graph", found=(len(graphs), len(times)))
            raise SourceFormatError(msg)
        trees, classes = [], {}
        for g_index, graph in enumerate(graphs):
            tree = {}
            try:
                for node in graph["nodes"]:
                    classes[int(node["id"])] = str(node["class_name"])
                tree = _parent_tree(graph["edges"])
            except (KeyError, TypeError, ValueError):
                quarantine.add("graph is not a VirtualHome {nodes, edges} dict", rel, g_index)
            trees.append(tree)
        acts = doc.get("activities") or []
        if activities and acts:
            start = 0
            for i in range(1, len(acts) + 1):
                if i == len(acts) or acts[i] != acts[start]:
                    t0, t1 = float(times[start]), float(times[min(i, len(times) - 1)])
                    yield self._base(day, rel, start, event_kind="activity", t_start=sim_time(t0),
                                     t_end=sim_time(t1), duration_s=(t1 - t0) * 60.0,
                                     activity=normalize(SOURCE, "activities", str(acts[start]), unmapped),
                                     activity_raw=str(acts[start]), prov_upstream_id=f"{day.session}/activity/{start}")
                    start = i
        movable = sorted({n for tr in trees for n in tr if len({tr2.get(n) for tr2 in trees}) > 1})
        for n in movable:
            cls = classes.get(n, str(n))
            common = dict(object_category=normalize(SOURCE, "objects", cls, unmapped), object_raw=cls,
                          object_instance=self._instance(day, n))
            if moves:
                for g in range(1, len(trees)):
                    a, b = trees[g - 1].get(n), trees[g].get(n)
                    if a != b:
                        yield self._base(day, rel, g, n, event_kind="object_move", t_start=sim_time(times[g]),
                                         verb="parent_change", from_state=classes.get(a), to_state=classes.get(b),
                                         **common)
            yield self._base(day, rel, 0, n, event_kind="object_state", t_start=sim_time(times[0]),
                             t_end=sim_time(times[-1]), duration_s=(float(times[-1]) - float(times[0])) * 60.0,
                             verb="day_terminal", from_state=classes.get(trees[0].get(n)),
                             to_state=classes.get(trees[-1].get(n)), **common)


def _state_items(change) -> list[tuple[str, list, list] | None]:
    """``state_changes[k]``: one ``[class, before, after]`` or a list of them (empty: none)."""
    if not change:
        return []
    items = change if isinstance(change[0], list) else [change]
    out: list[tuple[str, list, list] | None] = []
    for it in items:
        ok = isinstance(it, list) and len(it) == 3 and isinstance(it[1], list) and isinstance(it[2], list)
        out.append((str(it[0]), it[1], it[2]) if ok else None)
    return out


def _parent_tree(edges: list[dict]) -> dict[int, int]:
    """Child -> parent from ON/INSIDE edges, keeping the most specific parent.

    Like the official readers (transitive reduction): when a node is ON/INSIDE several
    nodes, drop every candidate that is itself an ancestor of another candidate.
    """
    up: dict[int, set[int]] = {}
    for e in edges:
        if e["relation_type"] in ("ON", "INSIDE"):
            up.setdefault(int(e["from_id"]), set()).add(int(e["to_id"]))
    tree = {}
    for child, cands in up.items():
        specific = [c for c in cands if not any(c in up.get(o, ()) for o in cands if o != c)]
        tree[child] = min(specific) if specific else min(cands)
    return tree


def _literal(value):
    """common_data.json stores some lists as Python-literal strings."""
    if isinstance(value, str):
        try:
            return ast.literal_eval(value)
        except (ValueError, SyntaxError):
            return None
    return value


def _load_json(path: Path):
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except json.JSONDecodeError as exc:
        msg = describe("not valid JSON", file=path, line=exc.lineno, expected="JSON", found=exc.msg)
        raise SourceFormatError(msg) from exc
