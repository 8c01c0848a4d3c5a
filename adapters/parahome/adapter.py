"""ParaHome adapter: text annotations parsed into from/to moves, object transforms, timing.

Formats: ``research/source-formats.md`` section 5 and ``adapters/parahome/README.md``.
Every annotation interval ``"<start_frame> <end_frame>" -> action text`` is parsed with
the action templates of ``official/data/annot2item.json`` into a verb, the objects
involved and, for moves, the place they came from and went to. Frames become seconds
at an assumed 30 fps (recorded in the README; the dataset does not state its rate).

Inputs, in dependency order: ``metadata.json`` (subject -> sequences), ``annot2item.json``
(the action vocabulary), ``color.json`` (object keys), then per sequence
``data/seq/s<N>/object_transformations.pkl`` (when present) before its
``text_annotation.json``. When no sequence folder is present, the real intervals of the
third-party index ``output_specific_actions/target_action_statistics.json`` are read
instead (1,415 intervals of 10 action types over all 207 sequences).
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from adapters.base import Adapter, Quarantine, SourceEvent, Unmapped
from adapters.hd_epic import safe_pickle
from adapters.vocab import normalize
from evoworld_build.config import ADAPTERS_DIR
from evoworld_build.errors import ConfigError, SourceFormatError, describe

SOURCE = "parahome"
METADATA = ("mirror-Liebesonnen/metadata.json", "official/data/metadata.json", "metadata.json")
ANNOT2ITEM = "official/data/annot2item.json"
COLOR = "official/visualize/color.json"
SEQ_DIRS = ("official/data/seq", "data/seq")
TEXT_NAMES = ("text_annotation.json", "text_annotations.json")  # README spells both
TRANSFORMS = "object_transformations.pkl"
INDEX = "mirror-Liebesonnen/output_specific_actions/target_action_statistics.json"

#: Assumed frame rate (not stated upstream): 1,194 of 1,415 real intervals start on a
#: multiple of 30 frames and 486 min / 207 sequences ~ 4,226 frames at 30 fps.
FPS = 30.0
#: Relative time: frame 0 of every sequence is mapped onto this epoch day.
EPOCH = datetime(1970, 1, 1)
INTERVAL_KEY = re.compile(r"^\s*(\d+)\s+(\d+)\s*$")

_OBJ = r"(?P<objs>.+?)"
#: Action templates, tried in order; named groups objs / src / dst.
TEMPLATES: tuple[tuple[str, str, re.Pattern], ...] = tuple(
    (kind, verb, re.compile(rx, re.IGNORECASE)) for kind, verb, rx in (
        ("object_move", "move", rf"^Move {_OBJ} from (?P<src>.+?) to (?P<dst>.+)$"),
        ("object_move", "move", rf"^Move {_OBJ} to (?P<dst>.+)$"),
        ("object_move", "move", rf"^Move {_OBJ}$"),
        ("object_move", "put", rf"^Put {_OBJ} from (?P<src>.+?) to (?P<dst>.+)$"),
        ("object_move", "put", rf"^Put {_OBJ} (?:in|on) (?P<dst>.+)$"),
        ("object_move", "take_out", rf"^Take out {_OBJ} from (?P<src>.+)$"),
        ("object_move", "throw_away", rf"^Throw away {_OBJ} in (?P<dst>.+)$"),
        ("object_state", "open", rf"^Open {_OBJ}$"),
        ("object_state", "close", rf"^Close {_OBJ}$"),
        ("object_state", "turn_on", rf"^Turn on {_OBJ}$"),
        ("object_state", "turn_off", rf"^Turn off {_OBJ}$"),
        ("object_state", "pull_out", rf"^Pull out {_OBJ}$"),
        ("object_state", "push_in", rf"^Push in {_OBJ}$"),
        ("activity", "sit", rf"^Sit on {_OBJ}$"),
        ("activity", "get up", rf"^Get up from {_OBJ}$"),
        ("object_interaction", "cut", rf"^Cut {_OBJ} on (?P<dst>.+)$"),
        ("object_interaction", "sprinkle", rf"^Sprinkle {_OBJ}$"),
        ("object_interaction", "drink", rf"^Drink from {_OBJ}$"),
        ("object_interaction", "pour", rf"^Pour from {_OBJ}$"),
        ("object_interaction", "type", rf"^Type on {_OBJ}$"),
        ("object_interaction", "look", rf"^Look at {_OBJ}$"),
    ))
#: State pairs of the articulated / switchable verbs.
STATE_CHANGE = {"open": ("closed", "open"), "close": ("open", "closed"), "turn_on": ("off", "on"),
                "turn_off": ("on", "off"), "pull_out": ("pushed_in", "pulled_out"),
                "push_in": ("pulled_out", "pushed_in")}


@dataclass(frozen=True)
class ParsedAction:
    """One annotation text parsed with the templates."""

    text: str
    kind: str  # event_kind
    verb: str
    objects: tuple[str, ...]
    src: str | None = None
    dst: str | None = None
    states: tuple[str, str] | None = field(default=None)


def parse_action(text: str) -> ParsedAction | None:
    """Parse an action text (``"Move cup and kettle from table to desk"``); None if no template fits."""
    clean = " ".join(text.split())
    for kind, verb, rx in TEMPLATES:
        m = rx.match(clean)
        if m:
            objs = tuple(o.strip().lower() for o in re.split(r"\s+and\s+", m.group("objs")))
            gd = m.groupdict()
            return ParsedAction(clean, kind, verb, objs,
                                gd.get("src") and gd["src"].strip().lower(),
                                gd.get("dst") and gd["dst"].strip().lower(),
                                STATE_CHANGE.get(verb))
    return None


def place_state(place: str | None) -> str | None:
    """A place name as a state value: ``gas stove`` -> ``gas_stove``."""
    return place.replace(" ", "_") if place else None


def object_keys() -> dict[str, str]:
    """Annotation object name -> ParaHome object key (``aliases/object_keys.tsv``)."""
    path = ADAPTERS_DIR / SOURCE / "aliases" / "object_keys.tsv"
    out: dict[str, str] = {}
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh, delimiter="\t")
        if next(reader, None) != ["raw", "key"]:
            msg = describe("bad header", file=path, line=1, expected="raw\tkey")
            raise ConfigError(msg)
        for row in reader:
            if row and not row[0].startswith("#"):
                out[row[0].lower()] = row[1]
    return out


class ParaHomeAdapter(Adapter):
    """ParaHome (CVPR 2025): displacement and transition timing of home object actions."""

    name = SOURCE
    folder = "parahome"
    role = "displacement and transition timing of object actions (open/close, moves, sit)"

    def __init__(self) -> None:
        super().__init__()
        self._actor_of: dict[str, str] = {}  # sequence -> subject
        self._vocabulary: set[str] | None = None
        self._keys = object_keys()
        self._transforms: dict[str, dict[int, dict[str, np.ndarray]]] = {}

    # ----------------------------------------------------------------- discovery
    def discover(self, root: Path) -> list[Path]:
        found = [root / rel for rel in (METADATA[0], ANNOT2ITEM, COLOR) if (root / rel).is_file()]
        found += [root / rel for rel in METADATA[1:] if (root / rel).is_file()]
        seqs = self._sequence_dirs(root)
        for seq in seqs:
            if (seq / TRANSFORMS).is_file():
                found.append(seq / TRANSFORMS)
            texts = [seq / n for n in TEXT_NAMES if (seq / n).is_file()]
            found.extend(texts[:1])
        if not any(p.name in TEXT_NAMES for p in found) and (root / INDEX).is_file():
            found.append(root / INDEX)
        return found

    @staticmethod
    def _sequence_dirs(root: Path) -> list[Path]:
        dirs = []
        for rel in SEQ_DIRS:
            base = root / rel
            if base.is_dir():
                dirs += [d for d in base.iterdir() if d.is_dir() and re.fullmatch(r"s\d+", d.name)]
        return sorted(dirs, key=lambda d: (int(d.name[1:]), str(d)))

    def count_raw(self, path: Path, root: Path) -> int:
        """Raw unit = sequence: those listed in metadata, else one per annotation file."""
        if path.name == "metadata.json":
            return sum(len(v) for v in _load_json(path).values())
        if path.name in TEXT_NAMES:
            return 0 if any((root / m).is_file() for m in METADATA) else 1
        return 0

    # ------------------------------------------------------------------- parsing
    def iter_events(self, path: Path, root: Path, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        rel = _rel(path, root)
        self.raw_rows[rel] = self.count_raw(path, root)  # cheap: no parse of large files
        if path.name == "metadata.json":
            self._read_metadata(path, rel, quarantine)
        elif path.name == "annot2item.json":
            self._vocabulary = set(_load_json(path))
        elif path.name == "color.json":
            self._check_keys(path)
        elif path.name == TRANSFORMS:
            self._transforms[path.parent.name] = self._read_transforms(path)
        elif path.name in TEXT_NAMES:
            self._ensure_lookups(root)
            yield from self._iter_sequence(path, rel, quarantine, unmapped)
        elif path.name == Path(INDEX).name:
            self._ensure_lookups(root)
            yield from self._iter_index(path, rel, quarantine, unmapped)
        else:
            msg = describe("not a ParaHome input this adapter reads", file=path,
                           expected="one of the files listed in adapters/parahome/README.md")
            raise SourceFormatError(msg)

    def _ensure_lookups(self, root: Path) -> None:
        if not self._actor_of:
            for rel in METADATA:
                if (root / rel).is_file():
                    self._read_metadata(root / rel, rel, Quarantine(SOURCE))
                    break
        if self._vocabulary is None and (root / ANNOT2ITEM).is_file():
            self._vocabulary = set(_load_json(root / ANNOT2ITEM))

    def _read_metadata(self, path: Path, rel: str, quarantine: Quarantine) -> None:
        for i, (subject, seqs) in enumerate(_load_json(path).items()):
            if not isinstance(seqs, list):
                quarantine.add("metadata subject without a sequence list", rel, i, found=subject)
                continue
            for s in seqs:
                self._actor_of[str(s)] = subject

    def _check_keys(self, path: Path) -> None:
        """Every alias target must be a real object key of color.json."""
        keys = set(_load_json(path))
        bad = sorted(set(self._keys.values()) - keys)
        if bad:
            msg = describe("object-key alias targets not in color.json",
                           file=ADAPTERS_DIR / SOURCE / "aliases" / "object_keys.tsv",
                           expected=f"keys of {path}", found=bad)
            raise ConfigError(msg)

    @staticmethod
    def _read_transforms(path: Path) -> dict[int, dict[str, np.ndarray]]:
        """``object_transformations.pkl``: frame -> {"<obj>_<part>": 4x4}; list or dict by frame."""
        doc = safe_pickle.load(path)
        items = enumerate(doc) if isinstance(doc, list) else doc.items() if isinstance(doc, dict) else None
        if items is None:
            msg = describe("object transforms are neither a list nor a dict by frame", file=path,
                           found=type(doc).__name__)
            raise SourceFormatError(msg)
        out: dict[int, dict[str, np.ndarray]] = {}
        for frame, parts in items:
            if not isinstance(parts, dict):
                msg = describe("frame entry is not a dict of part -> 4x4", file=path, record=frame,
                               found=type(parts).__name__)
                raise SourceFormatError(msg)
            out[int(frame)] = {k: np.asarray(v, dtype=float).reshape(4, 4) for k, v in parts.items()}
        return out

    def _iter_sequence(self, path: Path, rel: str, quarantine: Quarantine,
                       unmapped: Unmapped) -> Iterator[SourceEvent]:
        seq = path.parent.name
        doc = _load_json(path)
        if not isinstance(doc, dict):
            msg = describe("text annotation is not an object", file=path,
                           expected='{"<start_frame> <end_frame>": "action text"}', found=type(doc).__name__)
            raise SourceFormatError(msg)
        transforms = self._transforms.get(seq)
        n_frames = (max(transforms) + 1) if transforms else None
        for i, (key, text) in enumerate(doc.items()):
            m = INTERVAL_KEY.match(str(key))
            if not m:
                quarantine.add("interval key is not '<start_frame> <end_frame>'", rel, i, found=key)
                continue
            st, ed = int(m.group(1)), int(m.group(2))
            if n_frames is not None and ed >= n_frames:
                quarantine.add("end_frame beyond the sequence length", rel, i, found=(ed, n_frames))
                continue
            yield from self._interval_events(rel, i, seq, st, ed, text, quarantine, unmapped, transforms)

    def _iter_index(self, path: Path, rel: str, quarantine: Quarantine,
                    unmapped: Unmapped) -> Iterator[SourceEvent]:
        """Real intervals from the third-party index (its object lists are not used)."""
        doc = _load_json(path)
        groups = doc.get("by_action_type") if isinstance(doc, dict) else None
        if not isinstance(groups, dict):
            msg = describe("index lacks 'by_action_type'", file=path, expected="{summary, by_action_type}")
            raise SourceFormatError(msg)
        i = 0
        for group in groups.values():
            for act in group.get("actions", []):
                try:
                    seq, st, ed, text = act["scene_id"], int(act["start_frame"]), int(act["end_frame"]), act["action_name"]
                except (KeyError, TypeError, ValueError):
                    quarantine.add("index action lacks scene_id/start_frame/end_frame/action_name", rel, i, found=act)
                    i += 1
                    continue
                yield from self._interval_events(rel, i, seq, st, ed, text, quarantine, unmapped, None)
                i += 1

    def _interval_events(self, rel: str, i: int, seq: str, st: int, ed: int, text: str,
                         quarantine: Quarantine, unmapped: Unmapped,
                         transforms: dict | None) -> Iterator[SourceEvent]:
        if ed < st:
            quarantine.add("end_frame before start_frame", rel, i, found=(st, ed))
            return
        if self._vocabulary is not None and text not in self._vocabulary:
            unmapped.add("actions", text)  # outside annot2item.json: parsed, but reported
        action = parse_action(str(text))
        if action is None:
            quarantine.add("action text matches no template", rel, i, found=text,
                           expected="a template of annot2item.json (Move X from A to B, Open X, ...)")
            return
        t0 = EPOCH + timedelta(seconds=st / FPS)
        duration = (ed - st) / FPS  # both ends inclusive in the official lookup; span in frames
        activity = normalize(SOURCE, "activities", action.verb, unmapped) if action.kind in (
            "activity", "object_interaction") else None
        for k, obj in enumerate(action.objects):
            src, dst = place_state(action.src), place_state(action.dst)
            if action.states:
                src, dst = action.states
            key = self._keys.get(obj)
            yield SourceEvent(
                event_key=f"{SOURCE}/{rel}/{i}/{k}", source=SOURCE, dataset="parahome",
                household="parahome-room", session=seq, event_kind=action.kind, time_basis="relative",
                t_start=t0, t_end=t0 + timedelta(seconds=duration), duration_s=duration,
                activity=activity, activity_raw=action.text, actor=self._actor_of.get(seq),
                actor_context="motion-capture subject, one furnished room",
                object_category=normalize(SOURCE, "objects", obj, unmapped), object_raw=obj,
                object_instance=key, verb=action.verb, from_state=src, to_state=dst,
                displacement_m=self._displacement(transforms, key, st, ed) if action.kind == "object_move" else None,
                measurement="measured", prov_file=rel, prov_index=i, prov_upstream_id=f"{seq}:{st} {ed}")

    @staticmethod
    def _displacement(transforms: dict | None, key: str | None, st: int, ed: int) -> float | None:
        """Straight-line distance of ``<key>_base`` between the interval's end frames (m)."""
        if not transforms or key is None:
            return None
        a, b = transforms.get(st, {}).get(f"{key}_base"), transforms.get(ed, {}).get(f"{key}_base")
        if a is None or b is None:
            return None
        return float(np.linalg.norm(b[:3, 3] - a[:3, 3]))


def _rel(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name


def _load_json(path: Path):
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except json.JSONDecodeError as exc:
        msg = describe("not valid JSON", file=path, line=exc.lineno, expected="JSON", found=exc.msg)
        raise SourceFormatError(msg) from exc
