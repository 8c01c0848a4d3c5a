"""HD-EPIC adapter: narrations, pick-up/put-down tracks, fixtures, high-level activities.

Formats are in ``research/source-formats.md`` section 4 and ``adapters/hd_epic/README.md``.
Files are visited in dependency order: lookup files first (class lists, erratum,
mask fixtures), then the files that produce events (video list, tracks, narrations,
high-level activities). Lookup files yield no events but are checksummed like every
other input. When one file is ingested alone (``files=``), the lookups it needs are
read from the source root on demand.

Absolute time: ``video_id`` = ``P<XX>-<YYYYMMDD>-<HHMMSS>`` is the capture start in the
participant's local wall clock; every annotation time is seconds from the start of the
video, so ``t_start = video start + offset`` (``time_basis = local_wallclock``).
"""

from __future__ import annotations

import ast
import csv
import json
import re
from collections.abc import Iterator
from datetime import datetime, timedelta
from pathlib import Path

from adapters.base import Adapter, Quarantine, SourceEvent, Unmapped
from adapters.vocab import UNMAPPED_TERM, normalize, vocabulary
from evoworld_build.config import ADAPTERS_DIR
from evoworld_build.errors import SourceFormatError, describe

from . import safe_pickle

SOURCE = "hd_epic"
NOUN_CLASSES = "official/narrations-and-action-segments/HD_EPIC_noun_classes.csv"
VERB_CLASSES = "official/narrations-and-action-segments/HD_EPIC_verb_classes.csv"
ERRATA = ("upstream-2026-01/narrations-and-action-segments/HD_EPIC_Narrations_erratum.csv",
          "official/narrations-and-action-segments/HD_EPIC_Narrations_erratum.csv")
VIDEOS = "official/youtube-links/HD_EPIC_YouTube_URLs.csv"
MASK_INFO = "official/scene-and-object-movements/mask_info.json"
ASSOC_INFO = "official/scene-and-object-movements/assoc_info.json"
SCENE_GRAPHS = "mirror-kartikvrama/outputs/scene_graphs"
NARRATIONS_FULL = ("official/narrations-and-action-segments/HD_EPIC_Narrations.pkl",
                   "upstream-2026-01/narrations-and-action-segments/HD_EPIC_Narrations.pkl")
NARRATION_SUBSETS = "mirror-minhman293/outputs"
ACTIVITIES = "official/high-level/activities"

#: Aria glasses record at 30 fps; used only to place one-mask tracks' mask at the
#: pick-up or the put-down end (research/source-formats.md section 4).
VIDEO_FPS = 30.0
VIDEO_ID = re.compile(r"^(P\d{2})-(\d{8})-(\d{6})$")
#: Placeholder association names: not an identified object (1,318 associations).
PLACEHOLDER = re.compile(r"^(track \d+( \(skipped\))?|new track.*)$", re.IGNORECASE)
FIXTURE_ID = re.compile(r"^(P\d{2})_([A-Za-z_ -]+?)(?:\.(\d+))?$")
NARRATION_COLUMNS = ("unique_narration_id", "participant_id", "video_id", "start_timestamp",
                     "end_timestamp", "nouns", "verbs", "noun_classes", "verb_classes",
                     "main_action_classes")


def parse_video_id(video_id: str) -> tuple[str, datetime] | None:
    """``P08-20240613-123547`` -> ("P08", 2024-06-13 12:35:47); None when malformed."""
    m = VIDEO_ID.match(str(video_id))
    if not m:
        return None
    try:
        return m.group(1), datetime.strptime(m.group(2) + m.group(3), "%Y%m%d%H%M%S")
    except ValueError:
        return None


def fixture_type(fixture: str | None) -> str | None:
    """``P01_cupboard.009`` -> ``cupboard``; ``mid-air`` -> ``mid-air``; None stays None."""
    if fixture is None:
        return None
    m = FIXTURE_ID.match(fixture)
    return m.group(2).lower() if m else fixture.lower()


def object_name_stem(name: str) -> str:
    """Strip the instance number of an association name: ``plate2`` -> ``plate``."""
    return re.sub(r"\s*\d+$", "", name.strip()).strip().lower()


def _read_keyword_rules() -> list[tuple[str, str]]:
    path = ADAPTERS_DIR / SOURCE / "aliases" / "activity_keywords.tsv"
    vocab = vocabulary("activities")
    rules = []
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh, delimiter="\t")
        next(reader)
        for lineno, row in enumerate(reader, start=2):
            if not row or row[0].startswith("#"):
                continue
            if len(row) != 2 or row[1] not in vocab:
                msg = describe("bad keyword rule", file=path, line=lineno,
                               expected="keyword<TAB>activity term", found=row)
                raise SourceFormatError(msg)
            rules.append((row[0].lower(), row[1]))
    return rules


class HdEpicAdapter(Adapter):
    """HD-EPIC (CVPR 2025): kitchen object-action frequencies and pick-up/put-down tracks."""

    name = SOURCE
    folder = "hd-epic"
    role = "object-action frequencies; pick-up/put-down hold times and fixture transitions"

    def __init__(self) -> None:
        super().__init__()
        self._nouns: dict[int, tuple[str, str]] | None = None  # id -> (key, category)
        self._verbs: dict[int, str] | None = None
        self._noun_instances: dict[str, str] = {}  # instance text -> noun key
        self._errata: set[str] | None = None
        self._durations: dict[str, float] | None = None
        self._first_day: dict[str, datetime] = {}
        self._mask_fixture: dict[str, tuple[str | None, int | None]] | None = None
        self._keyword_rules: list[tuple[str, str]] | None = None

    # ----------------------------------------------------------------- discovery
    def discover(self, root: Path) -> list[Path]:
        """Input files under ``root`` in dependency order (lookups first)."""
        found: list[Path] = []

        def add(rel: str) -> None:
            if (root / rel).is_file():
                found.append(root / rel)

        add(NOUN_CLASSES)
        add(VERB_CLASSES)
        for rel in ERRATA:
            add(rel)
        if (root / MASK_INFO).is_file():
            add(MASK_INFO)
        else:  # third-party fixture ids for a few videos, only when the official file is absent
            found.extend(sorted((root / SCENE_GRAPHS).glob("scene_graphs_*.jsonl")))
        add(VIDEOS)
        add(ASSOC_INFO)
        full = [root / rel for rel in NARRATIONS_FULL if (root / rel).is_file()]
        if full:
            found.append(full[0])  # the official full table supersedes the subsets
        else:
            found.extend(sorted((root / NARRATION_SUBSETS).glob("recipe_narrations_*.pkl")))
        found.extend(sorted((root / ACTIVITIES).glob("P*_recipe_timestamps.csv")))
        return found

    def count_raw(self, path: Path, root: Path) -> int:
        """Raw annotation records in one file (the accounting's N_raw unit); 0 for lookups."""
        rel = _rel(path, root)
        if rel == ASSOC_INFO or path.name == "assoc_info.json":
            doc = _load_json(path)
            return sum(len(a.get("tracks", [])) for v in doc.values() for a in v.values())
        if path.suffix == ".pkl":
            return len(safe_pickle.load(path))
        if rel == VIDEOS or path.name.endswith("_recipe_timestamps.csv"):
            with open(path, encoding="utf-8", newline="") as fh:
                return max(sum(1 for _ in csv.reader(fh)) - 1, 0)
        return 0

    # ------------------------------------------------------------------- parsing
    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        rel = _rel(path, root)
        name = path.name
        self.raw_rows[rel] = 0  # lookups hold no annotation rows; event files set their count below
        if name == Path(NOUN_CLASSES).name:
            self._nouns = self._read_classes(path, rel, quarantine, nouns=True)
        elif name == Path(VERB_CLASSES).name:
            self._verbs = {k: v[0] for k, v in self._read_classes(path, rel, quarantine, nouns=False).items()}
        elif name.endswith("_erratum.csv"):
            self._errata = (self._errata or set()) | self._read_errata(path)
        elif name == "mask_info.json":
            self._mask_fixture = self._read_mask_info(path, rel, quarantine)
        elif name.startswith("scene_graphs_") and name.endswith(".jsonl"):
            merged = dict(self._mask_fixture or {})
            merged.update(self._read_scene_graph(path, rel, quarantine))
            self._mask_fixture = merged
        elif name == Path(VIDEOS).name:
            yield from self._iter_videos(path, rel, quarantine)
        elif name == "assoc_info.json":
            self._ensure_lookups(root, quarantine)
            yield from self._iter_tracks(path, rel, quarantine, unmapped)
        elif path.suffix == ".pkl":
            self._ensure_lookups(root, quarantine)
            yield from self._iter_narrations(path, rel, quarantine, unmapped)
        elif name.endswith("_recipe_timestamps.csv"):
            self._ensure_lookups(root, quarantine)
            yield from self._iter_activities(path, rel, quarantine, unmapped)
        else:
            msg = describe("not an HD-EPIC input this adapter reads", file=path,
                           expected="one of the files listed in adapters/hd_epic/README.md")
            raise SourceFormatError(msg)

    def _ensure_lookups(self, root: Path, quarantine: Quarantine) -> None:
        """Read lookups not yet seen (when a single file is ingested)."""
        if self._nouns is None and (root / NOUN_CLASSES).is_file():
            self._nouns = self._read_classes(root / NOUN_CLASSES, NOUN_CLASSES, quarantine, nouns=True)
        if self._verbs is None and (root / VERB_CLASSES).is_file():
            self._verbs = {k: v[0] for k, v in
                           self._read_classes(root / VERB_CLASSES, VERB_CLASSES, quarantine, nouns=False).items()}
        if self._errata is None:
            self._errata = set()
            for rel in ERRATA:
                if (root / rel).is_file():
                    self._errata |= self._read_errata(root / rel)
        if self._durations is None and (root / VIDEOS).is_file():
            for _ in self._iter_videos(root / VIDEOS, VIDEOS, Quarantine(SOURCE)):
                pass

    def _read_classes(self, path: Path, rel: str, quarantine: Quarantine,
                      nouns: bool) -> dict[int, tuple[str, str]]:
        """``id,key,instances,category`` rows; ``instances`` is a Python literal list."""
        out: dict[int, tuple[str, str]] = {}
        with open(path, encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            header = [h.strip().lower() for h in next(reader, [])]
            if header[:4] != ["id", "key", "instances", "category"]:
                msg = describe("bad class-list header", file=path, line=1,
                               expected="id,key,instances,category", found=header)
                raise SourceFormatError(msg)
            for lineno, row in enumerate(reader, start=2):
                try:
                    cid, key, instances = int(row[0]), row[1], ast.literal_eval(row[2])
                    if not isinstance(instances, list):
                        raise ValueError("instances is not a list")
                except (ValueError, SyntaxError, IndexError) as exc:
                    quarantine.add("class row unparsable", rel, lineno, found=str(exc),
                                   expected="id,key,['instance', ...],category")
                    continue
                out[cid] = (key, row[3] if len(row) > 3 else "")
                if nouns:
                    for inst in instances:
                        self._noun_instances.setdefault(str(inst).lower(), key)
        return out

    @staticmethod
    def _read_errata(path: Path) -> set[str]:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))
        return {r[0].strip() for r in rows[1:] if r and r[0].strip()}

    def _read_mask_info(self, path: Path, rel: str,
                        quarantine: Quarantine) -> dict[str, tuple[str | None, int | None]]:
        """mask id -> (fixture or None, frame number) from the official ``mask_info.json``."""
        doc = _load_json(path)
        out: dict[str, tuple[str | None, int | None]] = {}
        index = 0
        for video, masks in doc.items():
            if not isinstance(masks, dict):
                quarantine.add("mask_info video entry is not an object", rel, index, found=video)
                continue
            for mask_id, info in masks.items():
                fixture = info.get("fixture") if isinstance(info, dict) else None
                frame = info.get("frame_number") if isinstance(info, dict) else None
                if not isinstance(info, dict) or not isinstance(frame, int):
                    quarantine.add("mask without integer frame_number", rel, index, found=mask_id,
                                   expected='{"frame_number": int, "fixture": str, ...}')
                elif fixture in (None, "Null", "null", ""):
                    out[mask_id] = (None, frame)
                else:
                    out[mask_id] = (str(fixture), frame)
                index += 1
        return out

    def _read_scene_graph(self, path: Path, rel: str,
                          quarantine: Quarantine) -> dict[str, tuple[str | None, int | None]]:
        """Third-party scene graphs: the fixture an object left (PICK) or reached (DROP).

        A PICK record's fixture is where the object was in the previous record's graph; a
        DROP record's fixture is where it is in its own graph (``Human`` = in hand,
        ``Free Space`` = unassigned, both mapped to None).
        """
        out: dict[str, tuple[str | None, int | None]] = {}
        previous: dict = {}
        with open(path, encoding="utf-8") as fh:
            for lineno, line in enumerate(fh, start=1):
                try:
                    rec = json.loads(line)
                    graph = rec["scene_graph"]
                except (json.JSONDecodeError, KeyError, TypeError) as exc:
                    quarantine.add("scene-graph line unparsable", rel, lineno, found=str(exc))
                    continue
                if rec.get("action") in ("PICK", "DROP") and rec.get("mask_id"):
                    where = previous if rec["action"] == "PICK" else graph
                    spots = sorted(f for f, objs in where.items()
                                   if rec.get("object_name") in objs and f not in ("Human", "Free Space"))
                    out[rec["mask_id"]] = (spots[0] if spots else None, None)
                previous = graph
        return out

    def _iter_videos(self, path: Path, rel: str, quarantine: Quarantine) -> Iterator[SourceEvent]:
        """One kitchen ``occupancy`` event per recorded video (exposure for the rates)."""
        self._durations = {}
        with open(path, encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, [])
            if [h.strip() for h in header[:3]] != ["video_id", "youtube_url", "duration"]:
                msg = describe("bad video-list header", file=path, line=1,
                               expected="video_id,youtube_url,duration", found=header)
                raise SourceFormatError(msg)
            rows = list(enumerate(reader, start=2))
        self.raw_rows[rel] = len(rows)
        parsed = []
        for lineno, row in rows:
            vid = parse_video_id(row[0]) if row else None
            try:
                duration = float(row[2])
                if not duration > 0:
                    raise ValueError
            except (ValueError, IndexError):
                quarantine.add("video duration not a positive number", rel, lineno, found=row)
                continue
            if vid is None:
                quarantine.add("malformed video_id", rel, lineno, found=row[0],
                               expected="P<XX>-<YYYYMMDD>-<HHMMSS>")
                continue
            self._durations[row[0]] = duration
            parsed.append((lineno, row[0], vid, duration))
            first = self._first_day.get(vid[0])
            if first is None or vid[1] < first:
                self._first_day[vid[0]] = vid[1]
        for lineno, video_id, (participant, start), duration in parsed:
            yield self._event(rel, lineno, participant, video_id, start, duration,
                              event_kind="occupancy", room="kitchen", room_raw="kitchen",
                              actor_context="single-resident kitchen recording",
                              prov_upstream_id=video_id)

    def _iter_tracks(self, path: Path, rel: str, quarantine: Quarantine,
                     unmapped: Unmapped) -> Iterator[SourceEvent]:
        """Each pick-up -> put-down track is one ``object_move`` (hold interval)."""
        doc = _load_json(path)
        self.raw_rows[rel] = sum(len(a.get("tracks") or []) for v in doc.values() for a in v.values()
                                 if isinstance(a, dict))
        index = 0  # ordinal of the track in file order: the record index
        for video_id, assocs in doc.items():
            vid = parse_video_id(video_id)
            for assoc_id, assoc in assocs.items():
                tracks = assoc.get("tracks") if isinstance(assoc, dict) else None
                if not isinstance(tracks, list):
                    quarantine.add("association without a track list", rel, index, found=assoc_id)
                    continue
                numbered = list(enumerate(tracks, start=index))
                index += len(tracks)
                name = str(assoc.get("name", "")).strip()
                if vid is None:
                    for i, _ in numbered:
                        quarantine.add("malformed video_id", rel, i, found=video_id)
                    continue
                if PLACEHOLDER.match(name) or not name:
                    for i, _ in numbered:
                        quarantine.add("placeholder track name (object not identified)", rel, i,
                                       found=name, expected="an object name")
                    continue
                good = []
                for i, track in numbered:
                    seg = track.get("time_segment") if isinstance(track, dict) else None
                    if (not isinstance(seg, list) or len(seg) != 2
                            or not all(isinstance(x, int | float) for x in seg) or not seg[1] > seg[0]):
                        quarantine.add("time_segment not [pick_up_s, put_down_s] with end > start",
                                       rel, i, found=seg)
                        continue
                    good.append((seg[0], i, track))
                stem = object_name_stem(name)
                noun = self._noun_for_name(stem)
                category = normalize(SOURCE, "objects", noun, unmapped) if noun else None
                if noun is None:
                    unmapped.add("objects", stem)
                    category = UNMAPPED_TERM
                for t0, i, track in sorted(good):  # 130 associations list tracks out of order
                    t1 = track["time_segment"][1]
                    src, dst = self._track_fixtures(track, t0, t1)
                    yield self._event(rel, i, vid[0], video_id, vid[1] + timedelta(seconds=t0), t1 - t0,
                                      event_kind="object_move", room="kitchen", room_raw="kitchen",
                                      object_category=category, object_raw=name,
                                      object_instance=f"{video_id}/{assoc_id}", verb="carry",
                                      from_state=src, to_state=dst,
                                      prov_upstream_id=str(track.get("track_id")))

    def _noun_for_name(self, stem: str) -> str | None:
        """Free-text object name -> noun class key (exact instance, then head word)."""
        if stem in self._noun_instances:
            return self._noun_instances[stem]
        words = stem.split()
        for k in range(1, len(words)):  # "juicer bowl" -> try "bowl"... longest tail first
            tail = " ".join(words[k:])
            if tail in self._noun_instances:
                return self._noun_instances[tail]
        return None

    def _track_fixtures(self, track: dict, t0: float, t1: float) -> tuple[str | None, str | None]:
        masks = track.get("masks") or []
        lookup = self._mask_fixture or {}
        if len(masks) >= 2:
            return lookup.get(masks[0], (None, None))[0], lookup.get(masks[1], (None, None))[0]
        if len(masks) == 1 and masks[0] in lookup:
            fixture, frame = lookup[masks[0]]
            if frame is None:  # third-party graphs: a lone mask is the pick-up one
                return fixture, None
            at = frame / VIDEO_FPS
            return (fixture, None) if abs(at - t0) <= abs(at - t1) else (None, fixture)
        return None, None

    def _iter_narrations(self, path: Path, rel: str, quarantine: Quarantine,
                         unmapped: Unmapped) -> Iterator[SourceEvent]:
        """Narrated verb-noun actions (``object_interaction``), main action per row."""
        df = safe_pickle.load(path)
        missing = [c for c in NARRATION_COLUMNS if c not in getattr(df, "columns", ())]
        if missing:
            msg = describe("narrations table lacks columns", file=path, expected=list(NARRATION_COLUMNS),
                           found=f"missing {missing}")
            raise SourceFormatError(msg)
        errata = self._errata or set()
        records = df[list(NARRATION_COLUMNS)].to_dict("records")
        self.raw_rows[rel] = len(records)
        for i, row in enumerate(records):
            nid = str(row["unique_narration_id"])
            if nid in errata:
                quarantine.add("listed in narrations erratum (unfixable verbs/nouns)", rel, i, found=nid)
                continue
            vid = parse_video_id(row["video_id"])
            if vid is None:
                quarantine.add("malformed video_id", rel, i, found=row["video_id"])
                continue
            t0, t1 = float(row["start_timestamp"]), float(row["end_timestamp"])
            if not t1 >= t0:
                quarantine.add("end_timestamp before start_timestamp", rel, i, found=(t0, t1))
                continue
            if (len(row["nouns"]) != len(row["noun_classes"])
                    or len(row["verbs"]) != len(row["verb_classes"])):
                quarantine.add("nouns/verbs and their class lists differ in length", rel, i, found=nid)
                continue
            main = list(row["main_action_classes"])
            if not main or len(main[0]) != 2:
                quarantine.add("no main action (verb class, noun class)", rel, i, found=main)
                continue
            vcls, ncls = int(main[0][0]), int(main[0][1])
            verb = (self._verbs or {}).get(vcls)
            noun = (self._nouns or {}).get(ncls, (None, None))[0]
            if verb is None or noun is None:
                quarantine.add("class id not in the class lists", rel, i, found=(vcls, ncls))
                continue
            yield self._event(rel, i, vid[0], row["video_id"], vid[1] + timedelta(seconds=t0), t1 - t0,
                              event_kind="object_interaction", room="kitchen", room_raw="kitchen",
                              object_category=normalize(SOURCE, "objects", noun, unmapped),
                              object_raw=noun, verb=verb, prov_upstream_id=nid)

    def _iter_activities(self, path: Path, rel: str, quarantine: Quarantine,
                         unmapped: Unmapped) -> Iterator[SourceEvent]:
        """High-level activity segments; ``end`` means the end of the video."""
        with open(path, encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, [])
            if header[:5] != ["video_id", "recipe_id", "high_level_activity_label", "start_time", "end_time"]:
                msg = describe("bad high-level activity header", file=path, line=1,
                               expected="video_id,recipe_id,high_level_activity_label,start_time,end_time",
                               found=header)
                raise SourceFormatError(msg)
            for lineno, row in enumerate(reader, start=2):
                self.raw_rows[rel] = lineno - 1
                if len(row) != 5:
                    quarantine.add("row does not have 5 columns", rel, lineno, found=row)
                    continue
                video_id, recipe, label, start, end = row
                vid = parse_video_id(video_id)
                if vid is None:
                    quarantine.add("malformed video_id", rel, lineno, found=video_id)
                    continue
                try:
                    t0 = float(start)
                    t1 = (self._durations or {})[video_id] if end == "end" else float(end)
                except KeyError:
                    quarantine.add("end_time 'end' for a video missing from the video list", rel, lineno,
                                   found=video_id)
                    continue
                except ValueError:
                    quarantine.add("start_time/end_time not numbers", rel, lineno, found=(start, end))
                    continue
                if t1 < t0:
                    quarantine.add("end_time before start_time", rel, lineno, found=(t0, t1))
                    continue
                yield self._event(rel, lineno, vid[0], video_id, vid[1] + timedelta(seconds=t0), t1 - t0,
                                  event_kind="activity", room="kitchen", room_raw="kitchen",
                                  activity=self._activity(label, recipe, unmapped), activity_raw=label,
                                  prov_upstream_id=f"{video_id}/{recipe or 'background'}/{lineno}")

    def _activity(self, label: str, recipe: str, unmapped: Unmapped) -> str:
        if recipe:  # steps of a recipe are cooking
            return "meal_preparation"
        from adapters.vocab import aliases
        exact = aliases(SOURCE, "activities").get(label.strip().lower())
        if exact:
            return exact
        if self._keyword_rules is None:
            self._keyword_rules = _read_keyword_rules()
        low = label.lower()
        for keyword, term in self._keyword_rules:
            if keyword in low:
                return term
        unmapped.add("activities", label)
        return UNMAPPED_TERM

    def _event(self, rel: str, index: int, participant: str, video_id: str, t_start: datetime,
               duration: float, **fields) -> SourceEvent:
        first = self._first_day.get(participant)
        return SourceEvent(
            event_key=f"{SOURCE}/{rel}/{index}", source=SOURCE, dataset="hd_epic",
            household=participant, session=video_id, time_basis="local_wallclock",
            t_start=t_start, t_end=t_start + timedelta(seconds=duration), duration_s=duration,
            day_index=(t_start.date() - first.date()).days if first else None,
            weekday=t_start.weekday(), actor=participant, measurement="measured",
            prov_file=rel, prov_index=index, **fields)


def _rel(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name


def _load_json(path: Path):
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except json.JSONDecodeError as exc:
        msg = describe("not valid JSON", file=path, line=exc.lineno, expected="JSON", found=exc.msg)
        raise SourceFormatError(msg) from exc
