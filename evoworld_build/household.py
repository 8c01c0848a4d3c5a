"""Household profile: priors in, placement space in, residents and movable objects out.

Two small typed inputs keep this stage independent of how its neighbours are written:

- :class:`HouseholdPriors` - every parameter the generator needs, each with value,
  provenance and tag (measured / derived / authored / simulated). Built from the priors
  document fitted from the sources (:meth:`HouseholdPriors.from_document`); a parameter the
  document lacks falls back to ``manifests/household/priors_fallback.json`` and is recorded
  as a fallback, never silently.
- :class:`PlacementSpace` - regions, receptacles (region, parent furniture category, kind,
  receptacle class) and collision-free slots (size class, conflict sets), built from the
  replay stage's SceneIndex (:meth:`PlacementSpace.from_scene_index`).

:func:`draw_household` then fixes the household once per scene: 1-4 residents with schedule
anchors, a persona of habitual meal and free-time hours (:func:`draw_persona`), room
preferences and work pattern; orderliness; 40-120 movable objects with
category, mobility regime, home slot, legal receptacles (authored category-to-receptacle
allowlists), owner and habit spots (personal), and concrete chain locations (routine).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import params as manifest_params
from .config import MANIFESTS_DIR
from .errors import ConfigError, describe
from .seeding import rng as seeded_rng

REGIMES = ("stable", "routine", "personal", "irregular")
TAGS = ("measured", "derived", "authored", "simulated")
SIZE_CLASSES = ("small", "medium", "large")
MEALS = ("breakfast", "lunch", "dinner")

# ----------------------------------------------------------------------------------------
# Priors
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Param:
    """One generator parameter.

    ``origin`` says where the value came from: ``priors_document`` (fitted from sources by
    the priors stage), ``fallback_manifest`` (authored, the document lacked it),
    ``calibration`` (authored, calibrated to the paper's realized statistics) or
    ``override`` (a caller changed it, e.g. a test or a sensitivity run).
    """

    name: str
    value: Any
    provenance: str
    tag: str
    origin: str
    note: str = ""


def _doc_param(doc: Mapping[str, Any], name: str) -> Mapping[str, Any] | None:
    params = doc.get("parameters", {})
    entry = params.get(name) if isinstance(params, Mapping) else None
    return entry if isinstance(entry, Mapping) and "value" in entry else None


def _doc_tag_prov(entry: Mapping[str, Any], name: str, how: str) -> tuple[str, str]:
    """Tag and provenance text of a value taken from the priors document entry ``name``."""
    prov = entry.get("provenance", {}) or {}
    tag = str(entry.get("tag", "measured"))
    if entry.get("status") == "fallback":
        tag = "authored"
    text = (f"priors:{name} [{entry.get('status', 'fitted')}] source={prov.get('source', entry.get('source', '?'))} "
            f"n_records={prov.get('n_records', '?')} method={prov.get('method', '?')}; {how}")
    return tag, text


def _lognorm_pair(v: Mapping[str, Any]) -> list[float]:
    """``[median, sigma]`` from a document lognormal (median/sigma or mu/sigma)."""
    median = v.get("median")
    if median is None:
        median = math.exp(float(v["mu"]))
    return [float(median), float(v["sigma"])]


def _window_mean_sd(profile: list[float], lo: int, hi: int) -> list[float] | None:
    """Mean and sd (h) of an hourly onset share restricted to hours [lo, hi)."""
    h = np.arange(lo, hi, dtype=float)
    w = np.asarray([profile[int(x) % 24] for x in h], dtype=float)
    if w.sum() <= 0:
        return None
    mean = float((w * (h + 0.5)).sum() / w.sum())
    sd = float(math.sqrt(max((w * (h + 0.5 - mean) ** 2).sum() / w.sum(), 0.04)))
    return [round(mean, 6), round(sd, 6)]


def _normal_hour_profile(mean_h: float, sd_h: float) -> list[float]:
    """24-bin hourly share of a (circular) normal onset distribution."""
    h = np.arange(24) + 0.5
    d = np.minimum(np.abs(h - mean_h), 24 - np.abs(h - mean_h))
    w = np.exp(-0.5 * (d / max(sd_h, 0.25)) ** 2)
    return [round(float(x), 6) for x in w / w.sum()]


#: Meal windows (clock hours) used to split the eating onset profile into three anchors. Authored.
MEAL_WINDOWS = {"breakfast": (5, 11), "lunch": (11, 16), "dinner": (16, 26)}


def map_priors_document(doc: Mapping[str, Any], fallback: Mapping[str, Any]) -> dict[str, tuple[Any, str, str]]:
    """Generator parameters derivable from the sources' priors document.

    Returns ``{name: (value, tag, provenance)}`` for every parameter of this module that the
    document (``evoworld_build.priors``) informs; the mapping from document parameters to
    generator parameters is written out here, one rule per line, so the report can show it.
    """
    out: dict[str, tuple[Any, str, str]] = {}

    def put(name: str, value: Any, entry: Mapping[str, Any], doc_name: str, how: str) -> None:
        tag, prov = _doc_tag_prov(entry, doc_name, how)
        out[name] = (value, tag, prov)

    e = _doc_param(doc, "schedule.sleep_anchors")
    if e:
        v = e["value"]
        put("sleep.wake_hour", [float(v["wake"]["mean_h"]), float(v["wake"]["sd_h"])], e, "schedule.sleep_anchors", "wake mean/sd")
        put("sleep.bed_hour", [float(v["bedtime"]["mean_h"]), float(v["bedtime"]["sd_h"])], e, "schedule.sleep_anchors",
            "bedtime mean/sd")
    e = _doc_param(doc, "schedule.away")
    if e:
        v = e["value"]
        put("away.rate_per_day", float(v["episodes_per_day"]), e, "schedule.away", "episodes_per_day")
        put("away.duration", _lognorm_pair(v["duration_s"]), e, "schedule.away", "duration lognormal")
        put("away.hour_profile", _normal_hour_profile(float(v["onset_hour"]["mean_h"]), float(v["onset_hour"]["sd_h"])),
            e, "schedule.away", "onset mean/sd as a 24-bin normal (derived)")
    dur = _doc_param(doc, "activity.duration_s")
    if dur:
        dv = dur["value"]
        for name, act in (("meal.prep_duration", "meal_preparation"), ("meal.eat_duration", "eating"),
                          ("meal.wash_duration", "washing_dishes"), ("toilet.duration", "toileting"),
                          ("hygiene.duration", "personal_hygiene"), ("bathing.duration", "bathing")):
            if act in dv:
                put(name, _lognorm_pair(dv[act]), dur, "activity.duration_s", f"{act} lognormal")
        merged = dict(fallback["leisure.duration"]["value"])
        taken = sorted(a for a in merged if a in dv)
        for a in taken:
            merged[a] = _lognorm_pair(dv[a])
        if taken:
            put("leisure.duration", merged, dur, "activity.duration_s",
                f"lognormals of {taken}; others from the fallback manifest")
    epd = _doc_param(doc, "activity.episodes_per_day")
    if epd:
        ev = epd["value"]
        for name, act, cap in (("toilet.rate_per_day", "toileting", None), ("bathing.prob_per_day", "bathing", 1.0),
                               ("cleaning.activity_rate", "cleaning", None), ("laundry.activity_rate", "laundry", None)):
            if act in ev:
                val = float(ev[act]) if cap is None else min(cap, float(ev[act]))
                put(name, val, epd, "activity.episodes_per_day", f"{act} per resident-day")
        weights = dict(fallback["leisure.weights"]["value"])
        taken = sorted(a for a in weights if a in ev)
        for a in taken:
            weights[a] = round(float(ev[a]), 6)
        if taken:
            put("leisure.weights", weights, epd, "activity.episodes_per_day",
                f"episodes per day of {taken} as free-time weights; others from the fallback manifest")
    e = _doc_param(doc, "activity.successor")
    if e and isinstance(e["value"], Mapping) and e["value"]:
        succ = {str(a): {str(b): float(p) for b, p in sorted(nxt.items())} for a, nxt in sorted(e["value"].items())
                if isinstance(nxt, Mapping)}
        put("activity.successor", succ, e, "activity.successor",
            "P(next | previous activity) for the free-time router")
    if e and "eating" in e["value"]:
        put("meal.wash_prob", float(e["value"]["eating"].get("washing_dishes", 0.0)), e, "activity.successor",
            "P(washing_dishes next | eating)")
    e = _doc_param(doc, "activity.hour_profile")
    if e and "eating" in e["value"]:
        prof = list(e["value"]["eating"])
        for meal, (lo, hi) in MEAL_WINDOWS.items():
            ms = _window_mean_sd(prof, lo, hi)
            if ms:
                put(f"meal.{meal}_hour", ms, e, "activity.hour_profile",
                    f"eating onsets in clock hours [{lo}, {hi}) -> mean/sd (derived split of a measured profile)")
        leisure = sorted(a for a in fallback["leisure.weights"]["value"] if a in e["value"])
        if leisure:
            put("leisure.hour_profile", {a: [float(x) for x in e["value"][a]] for a in leisure}, e,
                "activity.hour_profile", f"onset profiles of {leisure} (habitual hours of the residents)")
        if "watching_tv" in e["value"]:
            tv = np.asarray(e["value"]["watching_tv"], dtype=float)
            if tv[:18].sum() > 0 and tv.sum() > 0:
                boost = float((tv[18:].mean()) / max(tv[6:18].mean(), 1e-9))
                put("leisure.evening_tv_boost", round(boost, 6), e, "activity.hour_profile",
                    "watching_tv onset share 18-24 h / 06-18 h (per hour)")
    e = _doc_param(doc, "handling.hold_time_s")
    if e:
        put("hold.duration", _lognorm_pair(e["value"]), e, "handling.hold_time_s", "hold-time lognormal")
    e = _doc_param(doc, "handling.fixture_transition")
    if e and "same_fixture_share" in e["value"]:
        put("putback.same_prob", float(e["value"]["same_fixture_share"]), e, "handling.fixture_transition",
            "same-fixture share of put-downs")
    return out


def _fallback_doc() -> dict[str, Any]:
    return manifest_params.load("household/priors_fallback")


def _calibration_doc() -> dict[str, Any]:
    return manifest_params.load("household/calibration")


@dataclass(frozen=True)
class HouseholdPriors:
    """All household parameters by name (see ``manifests/household/priors_fallback.json``)."""

    params: Mapping[str, Param]
    document_id: str = ""

    def __getitem__(self, name: str) -> Any:
        try:
            return self.params[name].value
        except KeyError:
            known = ", ".join(sorted(self.params))
            msg = f"household prior '{name}' is not defined; known: {known}"
            raise ConfigError(msg) from None

    def lognormal(self, name: str) -> tuple[float, float]:
        """``[median, sigma]`` parameter as ``(mu, sigma)`` of the underlying normal."""
        median, sigma = self[name]
        return float(np.log(median)), float(sigma)

    def with_value(self, name: str, value: Any, note: str = "") -> HouseholdPriors:
        """A copy with one parameter replaced (origin ``override``)."""
        old = self.params.get(name)
        if old is None:
            msg = f"cannot override unknown household prior '{name}'"
            raise ConfigError(msg)
        new = dict(self.params)
        new[name] = replace(old, value=value, origin="override", note=note or old.note)
        return HouseholdPriors(new, self.document_id)

    def rows(self) -> list[dict[str, Any]]:
        """One row per parameter (name, value, provenance, tag, origin, note), sorted by name."""
        return [{"name": p.name, "value": p.value, "provenance": p.provenance, "tag": p.tag,
                 "origin": p.origin, "note": p.note} for _, p in sorted(self.params.items())]

    def origin_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for p in self.params.values():
            out[p.origin] = out.get(p.origin, 0) + 1
        return dict(sorted(out.items()))

    @classmethod
    def fallback_only(cls) -> HouseholdPriors:
        """Priors from the authored fallback manifest plus the calibration (no document)."""
        return cls.from_document(None)

    @classmethod
    def from_document(cls, doc: Mapping[str, Any] | None) -> HouseholdPriors:
        """Read the priors document of the sources stage; fill gaps from the fallback manifest.

        The document is either ``{"parameters": [{"id"|"name", "value", "provenance", "tag"}, ...]}``
        or ``{"parameters": {id: {"value", "provenance", "tag"}}}``. Calibrated values
        (``manifests/household/calibration.json``) replace fallbacks of the same name, but a
        value fitted from the sources always wins over both.
        """
        fallback = _fallback_doc()
        calibration = _calibration_doc()
        mapped = map_priors_document(doc, fallback) if doc is not None else {}
        direct = _document_entries(doc) if doc is not None else {}
        out: dict[str, Param] = {}
        for name, spec in fallback.items():
            if name.startswith("_") or name == "provenance":
                continue
            if name in mapped:
                value, tag, prov = mapped[name]
                out[name] = Param(name, value, prov, tag, "priors_document")
            elif name in direct:  # a document that already speaks this module's names
                out[name] = _param_from_entry(name, direct[name], fallback_value=spec["value"])
            elif name in calibration:
                c = calibration[name]
                out[name] = Param(name, c["value"], c.get("provenance", "authored"), "authored",
                                  "calibration", c.get("note", ""))
            else:
                out[name] = Param(name, spec["value"], spec.get("provenance", "authored"),
                                  spec.get("tag", "authored"), "fallback_manifest", spec.get("note", ""))
        doc_id = ""
        if doc is not None:
            doc_id = str(doc.get("document_id") or doc.get("config_hash") or doc.get("schema", ""))
        return cls(out, doc_id)


def _document_entries(doc: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    params = doc.get("parameters", doc)
    if isinstance(params, Mapping):
        return {str(k): dict(v) for k, v in params.items() if isinstance(v, Mapping) and "value" in v}
    if isinstance(params, list):
        out = {}
        for i, entry in enumerate(params):
            if not isinstance(entry, Mapping) or "value" not in entry:
                msg = describe("priors document entry lacks a value", record=i, field="parameters",
                               expected='{"id": ..., "value": ..., "tag": ...}', found=entry)
                raise ConfigError(msg)
            out[str(entry.get("id") or entry.get("name"))] = dict(entry)
        return out
    msg = describe("priors document has no parameters", field="parameters",
                   expected="a list or mapping of parameters", found=type(params).__name__)
    raise ConfigError(msg)


def _param_from_entry(name: str, entry: Mapping[str, Any], fallback_value: Any) -> Param:
    value = entry["value"]
    if isinstance(fallback_value, list) and isinstance(value, Mapping):
        # Document lognormals / normals as mappings: accept the common spellings.
        for a, b in (("median", "sigma"), ("mean", "sd"), ("mean", "std")):
            if a in value and b in value:
                value = [float(value[a]), float(value[b])]
                break
    tag = str(entry.get("tag", "measured"))
    if tag not in TAGS:
        msg = describe("priors document parameter has an unknown tag", field=name,
                       expected=" | ".join(TAGS), found=tag)
        raise ConfigError(msg)
    prov = entry.get("provenance", "")
    if not isinstance(prov, str):
        prov = json.dumps(prov, sort_keys=True)
    return Param(name, value, prov, tag, "priors_document", str(entry.get("note", "")))


# ----------------------------------------------------------------------------------------
# Placement space
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RegionInfo:
    region_id: str
    room_type: str  # shared room vocabulary (kitchen, living_room, ...)


@dataclass(frozen=True)
class ReceptacleInfo:
    receptacle_id: str
    region_id: str
    parent_category: str
    kind: str  # support | interior
    name: str
    rclass: str  # receptacle class from manifests/household/receptacle_classes.tsv


@dataclass(frozen=True)
class SlotInfo:
    slot_id: str
    receptacle_id: str
    size_class: str
    conflicts: tuple[str, ...] = ()  # other slot ids overlapping this one


def _receptacle_class_rules() -> list[tuple[re.Pattern[str], str, str]]:
    path = MANIFESTS_DIR / "household" / "receptacle_classes.tsv"
    rules = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip() or line.startswith("#"):
                continue
            parts = line.rstrip("\n").split("\t")
            if parts[0] == "pattern":
                continue
            if len(parts) != 3 or parts[1] not in ("support", "interior", "any"):
                msg = describe("bad receptacle class rule", file=path, line=lineno,
                               expected="pattern<TAB>support|interior|any<TAB>class", found=line.strip())
                raise ConfigError(msg)
            rules.append((re.compile(parts[0]), parts[1], parts[2]))
    return rules


def classify_receptacle(parent_category: str, name: str, kind: str,
                        rules: list[tuple[re.Pattern[str], str, str]] | None = None, room_type: str = "") -> str:
    """Receptacle class of a receptacle (``"other"`` when no rule matches).

    Examples
    --------
    >>> classify_receptacle("kitchen_counter", "top", "support")
    'counter'
    >>> classify_receptacle("counter", "drawer_0", "interior", room_type="kitchen")
    'cabinet'
    >>> classify_receptacle("stand", "top", "support", room_type="bedroom")
    'nightstand'
    """
    text = f"{room_type} {parent_category} {name}".lower()
    for pattern, k, cls in rules if rules is not None else _receptacle_class_rules():
        if k in ("any", kind) and pattern.search(text):
            return cls
    return "other"


@dataclass
class PlacementSpace:
    """Where objects can be: regions, receptacles and collision-free slots with conflicts.

    Arrays (built in ``__post_init__``) index slots ``0..S-1`` and receptacles ``0..R-1``:
    ``slot_rec (S,)``, ``slot_size (S,)`` (index into :data:`SIZE_CLASSES`),
    ``rec_region (R,)``, and ``conflicts[s]`` (int array of slots overlapping ``s``).
    """

    scene_id: str
    regions: tuple[RegionInfo, ...]
    receptacles: tuple[ReceptacleInfo, ...]
    slots: tuple[SlotInfo, ...]
    exclusions: tuple[tuple[str, str, str], ...] = ()  # (kind, item, reason)
    content_hash: str = ""

    def __post_init__(self) -> None:
        self.region_index = {r.region_id: i for i, r in enumerate(self.regions)}
        self.rec_index = {r.receptacle_id: i for i, r in enumerate(self.receptacles)}
        self.slot_index = {s.slot_id: i for i, s in enumerate(self.slots)}
        for s in self.slots:
            if s.receptacle_id not in self.rec_index:
                msg = describe("slot names an unknown receptacle", record=s.slot_id, field="receptacle_id",
                               expected="a receptacle of the placement space", found=s.receptacle_id)
                raise ConfigError(msg)
            if s.size_class not in SIZE_CLASSES:
                msg = describe("slot has an unknown size class", record=s.slot_id, field="size_class",
                               expected=" | ".join(SIZE_CLASSES), found=s.size_class)
                raise ConfigError(msg)
        for r in self.receptacles:
            if r.region_id not in self.region_index:
                msg = describe("receptacle lies in an unknown region", record=r.receptacle_id, field="region_id",
                               expected="a region of the placement space", found=r.region_id)
                raise ConfigError(msg)
        self.slot_rec = np.array([self.rec_index[s.receptacle_id] for s in self.slots], dtype=np.int64)
        self.slot_size = np.array([SIZE_CLASSES.index(s.size_class) for s in self.slots], dtype=np.int64)
        self.rec_region = np.array([self.region_index[r.region_id] for r in self.receptacles], dtype=np.int64)
        self.conflicts = [np.array(sorted(self.slot_index[c] for c in s.conflicts if c in self.slot_index),
                                   dtype=np.int64) for s in self.slots]
        # slots per (receptacle, size class), in slot order
        self.rec_slots: dict[tuple[int, int], np.ndarray] = {}
        order = np.lexsort((np.arange(len(self.slots)), self.slot_size, self.slot_rec))
        for s in order:
            self.rec_slots.setdefault((int(self.slot_rec[s]), int(self.slot_size[s])), []).append(int(s))
        self.rec_slots = {k: np.array(v, dtype=np.int64) for k, v in self.rec_slots.items()}

    @property
    def unclassified(self) -> list[str]:
        """Receptacle ids whose class is ``other`` (no allowlist will use them)."""
        return [r.receptacle_id for r in self.receptacles if r.rclass == "other"]

    def regions_of_type(self, room_type: str) -> list[int]:
        return [i for i, r in enumerate(self.regions) if r.room_type == room_type]

    def receptacles_of_class(self, rclass: str, size: int | None = None) -> list[int]:
        out = [i for i, r in enumerate(self.receptacles) if r.rclass == rclass]
        if size is not None:
            out = [i for i in out if (i, size) in self.rec_slots]
        return out

    @classmethod
    def build(cls, scene_id: str, regions: Iterable[tuple[str, str]],
              receptacles: Iterable[dict[str, Any]], slots: Iterable[dict[str, Any]],
              conflict_pairs: Iterable[tuple[str, str]] = (), content_hash: str = "") -> PlacementSpace:
        """From plain records: regions ``(region_id, room_type)``; receptacles with
        ``receptacle_id, region_id, parent_category, kind, name``; slots with
        ``slot_id, receptacle_id, size_class``; conflict pairs of slot ids.

        Receptacles without any slot are excluded (recorded), as are receptacles outside
        every region.
        """
        rules = _receptacle_class_rules()
        region_infos = tuple(RegionInfo(str(a), str(b)) for a, b in regions)
        region_ids = {r.region_id for r in region_infos}
        room_of = {r.region_id: r.room_type for r in region_infos}
        slot_list = list(slots)
        with_slots = {str(s["receptacle_id"]) for s in slot_list}
        exclusions: list[tuple[str, str, str]] = []
        recs: list[ReceptacleInfo] = []
        for r in receptacles:
            rid = str(r["receptacle_id"])
            if rid not in with_slots:
                exclusions.append(("receptacle", rid, "no_placement_slot"))
                continue
            region = r.get("region_id")
            if region is None or str(region) not in region_ids:
                exclusions.append(("receptacle", rid, "outside_every_region"))
                continue
            pc = str(r.get("parent_category") or "")
            name = str(r.get("name") or "")
            kind = str(r.get("kind") or "support")
            room = room_of.get(str(region), "")
            recs.append(ReceptacleInfo(rid, str(region), pc, kind, name,
                                       classify_receptacle(pc, name, kind, rules, room_type=room)))
        kept = {r.receptacle_id for r in recs}
        conflicts: dict[str, set[str]] = {}
        for a, b in conflict_pairs:
            conflicts.setdefault(str(a), set()).add(str(b))
            conflicts.setdefault(str(b), set()).add(str(a))
        slot_infos = []
        for s in slot_list:
            if str(s["receptacle_id"]) not in kept:
                exclusions.append(("slot", str(s["slot_id"]), "receptacle_excluded"))
                continue
            sid = str(s["slot_id"])
            slot_infos.append(SlotInfo(sid, str(s["receptacle_id"]), str(s["size_class"]),
                                       tuple(sorted(conflicts.get(sid, ())))))
        return cls(scene_id, region_infos, tuple(recs), tuple(slot_infos), tuple(exclusions), content_hash)

    @classmethod
    def from_scene_index(cls, index: Any, scene: Any = None) -> PlacementSpace:
        """Adapter from the replay stage's ``SceneIndex`` (``evoworld_build.replay.prepare``).

        Pass the ``Scene`` too so receptacles get their parent furniture category and
        regions their room type; receptacles the replay excluded are recorded with reasons.
        """
        rec = _placement_records_from_index(index, scene)
        excluded = rec.pop("excluded")
        space = cls.build(**rec)
        space.exclusions = tuple(("receptacle", rid, f"replay:{why}") for rid, why in excluded) + space.exclusions
        return space


def _placement_records_from_index(index: Any, scene: Any = None) -> dict[str, Any]:
    """Plain records for :meth:`PlacementSpace.build` from a replay ``SceneIndex``.

    The index holds receptacles (kept/excluded with reasons), slots and conflict pairs;
    room types and parent furniture categories come from the ``Scene`` when given, else
    from the region id (``"bedroom_1"`` -> ``bedroom``) and the receptacle name.
    """
    recs_df = index.receptacles
    room_of: dict[str, str] = {}
    cat_of: dict[str, str] = {}
    if scene is not None:
        room_of = {r.region_id: r.name for r in scene.regions}
        cat_of = {f.instance_id: f.category for f in scene.furniture}
        stray = sorted({str(p) for p in recs_df.parent_id if p is not None and str(p) not in cat_of} - {"None", "nan"})
        if stray:
            msg = describe("SceneIndex and Scene disagree", record=index.scene_id, field="parent_id",
                           expected="every receptacle parent among the scene's furniture",
                           found=f"{len(stray)} unknown parents, e.g. {stray[0]}",
                           fix="re-run replay.prepare on this scene (the index is stale)")
            raise ConfigError(msg)
    regions = set()
    receptacles = []
    for row in recs_df.itertuples(index=False):
        if row.status != "kept":
            continue
        rid = None if row.region_id is None or (isinstance(row.region_id, float) and math.isnan(row.region_id)) \
            else str(row.region_id)
        if rid is not None:
            regions.add(rid)
        receptacles.append({"receptacle_id": row.receptacle_id, "region_id": rid,
                            "parent_category": cat_of.get(str(row.parent_id), ""), "kind": row.kind,
                            "name": str(row.name)})
    if scene is not None:
        regions |= set(room_of)
    region_rows = sorted((r, room_of.get(r) or re.sub(r"[_ ]?\d+$", "", r)) for r in regions)
    slots = [{"slot_id": s.slot_id, "receptacle_id": s.receptacle_id, "size_class": s.size_class}
             for s in index.slots.itertuples(index=False)]
    pairs = [(a, b) for a, b in zip(index.conflicts.slot_a, index.conflicts.slot_b, strict=True)]
    excluded = [(r.receptacle_id, r.reason) for r in recs_df.itertuples(index=False) if r.status != "kept"]
    return {"scene_id": index.scene_id, "regions": region_rows, "receptacles": receptacles, "slots": slots,
            "conflict_pairs": pairs, "content_hash": str(index.params.digest()), "excluded": excluded}


# ----------------------------------------------------------------------------------------
# Household profile
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChainStep:
    """One step of a routine chain: when (``at``, ``scope``) and where (receptacle variants)."""

    at: str  # start | end | next_start:<activity> | next_end:<activity>
    scope: str  # actor | house
    targets: tuple[int, ...]  # receptacle indices (variants); empty = home
    weights: tuple[float, ...]
    max_wait_s: float


@dataclass(frozen=True)
class RoutineRole:
    chain: str
    trigger: str
    meals: tuple[str, ...]
    use_prob: float
    steps: tuple[ChainStep, ...]


@dataclass(frozen=True)
class Resident:
    resident_id: str
    index: int
    chronotype_h: float
    worker: bool
    takes_medication: bool
    bedroom: int  # region index
    pref_region: int  # region index of free-time activities
    # persona: habitual clock hours (before the chronotype offset) of each meal's onset and of
    # each free-time activity, fixed for the household (see :func:`draw_persona`)
    meal_hours: tuple[tuple[str, float], ...] = ()
    free_time_hours: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class MovableObject:
    index: int
    object_id: str  # opaque public id
    category: str
    regime: str
    size: int  # index into SIZE_CLASSES
    home_rec: int
    home_slot: int
    legal: tuple[int, ...]  # legal receptacle indices (allowlist x slot of this size)
    legal_weights: tuple[float, ...]
    owner: int | None = None  # resident index (personal)
    habit: tuple[int, ...] = ()  # personal: habit spot receptacles (primary first)
    habit_weights: tuple[float, ...] = ()
    triggers: tuple[tuple[str, float], ...] = ()  # personal: (activity, use probability)
    roles: tuple[RoutineRole, ...] = ()


@dataclass(frozen=True)
class HouseholdProfile:
    scene_id: str
    household_id: str
    orderliness: float
    residents: tuple[Resident, ...]
    objects: tuple[MovableObject, ...]
    exclusions: tuple[tuple[str, str, str], ...] = ()
    prior_origins: Mapping[str, str] = field(default_factory=dict)


def _categories() -> dict[str, Any]:
    return manifest_params.value("household/object_categories", "categories")


def behaviour() -> dict[str, Any]:
    """The authored behaviour rules (``manifests/household/behaviour.json``) as values."""
    return manifest_params.values("household/behaviour")


def _norm(w: np.ndarray) -> np.ndarray:
    s = float(w.sum())
    return w / s if s > 0 else np.full(len(w), 1.0 / len(w))


def _choose_region(space: PlacementSpace, types: list[str], rng: np.random.Generator) -> int:
    for t in types:
        idx = space.regions_of_type(t)
        if idx:
            return int(idx[int(rng.integers(len(idx)))])
    return 0


def draw_household(priors: HouseholdPriors, space: PlacementSpace, *, root_seed: int,
                   scene_id: str | None = None, n_residents: int | None = None) -> HouseholdProfile:
    """Fix the household of one scene (residents, orderliness, objects). Deterministic.

    Randomness: ``rng(root_seed, scene, "shared", 0, "household", <part>)``.
    """
    from .seeding import id_secret, opaque_id

    scene = scene_id or space.scene_id
    cats = _categories()
    objcfg = manifest_params.values("household/object_categories")
    beh = behaviour()
    secret = id_secret(root_seed, "household-ids")
    g = seeded_rng(root_seed, scene, "shared", 0, "household", "residents")
    exclusions: list[tuple[str, str, str]] = list(space.exclusions)

    if not space.slots:
        msg = describe("placement space has no slots", record=scene, expected="collision-free slots",
                       found="none", fix="check the replay stage's exclusions for this scene")
        raise ConfigError(msg)

    # --- residents ---------------------------------------------------------------------
    weights = np.asarray(priors["residents.count_weights"], dtype=float)
    bedrooms = space.regions_of_type("bedroom")
    if n_residents is None:
        n_residents = int(g.choice(np.arange(1, len(weights) + 1), p=_norm(weights)))
    if not 1 <= n_residents <= 4:
        msg = describe("resident count out of range", field="n_residents", expected="1-4", found=n_residents)
        raise ConfigError(msg)
    o_a, o_b = priors["orderliness.beta"]
    orderliness = float(g.beta(o_a, o_b))
    pref_types = [t for t in beh["pref_room_types"] if space.regions_of_type(t)]
    residents = []
    for i in range(n_residents):
        if bedrooms:
            # couples share the first bedroom; others get their own while bedrooms last
            bed = bedrooms[0] if i < 2 or len(bedrooms) == 1 else bedrooms[min(i - 1, len(bedrooms) - 1)]
        else:
            bed = _choose_region(space, ["living_room", "office"], g)
            exclusions.append(("resident", f"r{i}", "no_bedroom_sleeps_in_" + space.regions[bed].room_type))
        ptype = pref_types[int(g.integers(len(pref_types)))] if pref_types else "living_room"
        pref = bed if ptype == "bedroom" else _choose_region(space, [ptype, "living_room"], g)
        meal_hours, free_time_hours = draw_persona(
            priors, seeded_rng(root_seed, scene, "shared", 0, "household", "persona", i))
        residents.append(Resident(
            resident_id=opaque_id(secret, scene, "resident", i, prefix="res_"), index=i,
            chronotype_h=float(g.normal(0.0, priors["sleep.chronotype_sd_h"])),
            worker=bool(g.random() < priors["work.prob_worker"]),
            takes_medication=bool(g.random() < priors["medication.prob_resident"]),
            bedroom=int(bed), pref_region=int(pref), meal_hours=meal_hours, free_time_hours=free_time_hours))

    # --- objects: how many of which category -------------------------------------------
    go = seeded_rng(root_seed, scene, "shared", 0, "household", "objects")
    n_usable = len({int(r) for r in space.slot_rec})
    lo, hi = objcfg["object_count_range"]
    target = int(np.clip(round(objcfg["objects_per_slot_receptacle"] * n_usable), lo, hi))
    legal_cache: dict[str, tuple[list[int], list[float]]] = {}
    for cat, spec in sorted(cats.items()):
        size = SIZE_CLASSES.index(spec["size"])
        recs, ws = [], []
        for ri, r in enumerate(space.receptacles):
            w = spec["allow"].get(r.rclass)
            if w and (ri, size) in space.rec_slots:
                recs.append(ri)
                ws.append(float(w))
        if len(recs) < objcfg["min_legal_receptacles"]:
            exclusions.append(("category", cat, f"only_{len(recs)}_legal_receptacles"))
            continue
        legal_cache[cat] = (recs, ws)
    plan: list[tuple[str, int | None]] = []  # (category, owner)
    for cat in sorted(legal_cache):
        spec = cats[cat]
        p_per = spec.get("personal_per_resident")
        if p_per:
            for r in residents:
                if go.random() < p_per:
                    plan.append((cat, r.index))
        c_lo, c_hi = spec["count"]
        for _ in range(int(go.integers(c_lo, c_hi + 1))):
            plan.append((cat, None))
    extra_cats = sorted(c for c in legal_cache if not cats[c].get("personal_per_resident"))
    while len(plan) < target and extra_cats:
        plan.append((extra_cats[int(go.integers(len(extra_cats)))], None))
    if len(plan) > hi:
        keep = np.sort(go.choice(len(plan), size=hi, replace=False))
        plan = [plan[i] for i in keep]

    # --- regimes: category weights, then no category reveals its regime ----------------
    regimes = []
    for cat, owner in plan:
        reg = _draw_regime(cats[cat]["regimes"], go)
        if reg == "personal" and owner is None:
            owner = int(go.integers(n_residents))
        if reg != "personal" and owner is not None and "personal" in cats[cat]["regimes"]:
            reg = "personal" if go.random() < 0.8 else reg
        regimes.append([cat, reg, owner])
    by_cat: dict[str, list[int]] = {}
    for i, (cat, _, _) in enumerate(regimes):
        by_cat.setdefault(cat, []).append(i)
    for cat, idx in sorted(by_cat.items()):
        if len(idx) >= 2 and len({regimes[i][1] for i in idx}) == 1:
            rw = cats[cat]["regimes"]
            current = regimes[idx[0]][1]
            alt = sorted((r for r in rw if r != current), key=lambda r: -rw[r])[0]
            j = idx[int(go.integers(len(idx)))]
            regimes[j][1] = alt
            if alt == "personal" and regimes[j][2] is None:
                regimes[j][2] = int(go.integers(n_residents))

    # --- homes and initial slots (no two objects in conflicting slots) -----------------
    occupied = np.zeros(len(space.slots), dtype=bool)
    rec_fill: dict[int, int] = {}
    used_by_size = np.zeros(len(SIZE_CLASSES), dtype=np.int64)
    cap_by_size = np.bincount(space.slot_size, minlength=len(SIZE_CLASSES))
    chains = beh["routine_chains"]
    triggers_cfg = beh["personal_triggers"]
    use_scale = float(priors["personal.use_scale"])
    vlo, vhi = objcfg["variants_per_step"]
    objects: list[MovableObject] = []

    def place(k: int, cat: str, reg: str, owner: int | None, go: np.random.Generator) -> None:
        """Give object ``k`` a home slot and its behaviour, or record why it does not fit."""
        spec = cats[cat]
        size = SIZE_CLASSES.index(spec["size"])
        recs, ws = legal_cache[cat]
        if used_by_size[size] + 1 > objcfg["max_slot_fill"] * cap_by_size[size]:
            exclusions.append(("object", f"{cat}#{k}", "slot_capacity"))
            return
        home_classes = spec["home"]
        if reg == "personal":
            # primary spot: where the owner keeps it (allowlist-weighted, any room)
            cand = [(r, w) for r, w in zip(recs, ws, strict=True)]
        else:
            cand = [(r, w) for r, w in zip(recs, ws, strict=True) if space.receptacles[r].rclass in home_classes]
            cand = cand or list(zip(recs, ws, strict=True))
        order = go.permutation(len(cand))
        pw = _norm(np.array([cand[i][1] for i in order]))
        order = order[np.argsort(-pw * go.random(len(order)) ** 0.5, kind="stable")]
        home_rec, home_slot = -1, -1
        for i in order:
            r = cand[i][0]
            # keep part of every receptacle free at the start, so moves find room
            if rec_fill.get(r, 0) + 1 > max(1, int(objcfg["max_slot_fill"] * len(space.rec_slots[(r, size)]) + 0.5)):
                continue
            for s in space.rec_slots[(r, size)]:
                if not occupied[s] and not occupied[space.conflicts[s]].any():
                    home_rec, home_slot = r, int(s)
                    break
            if home_slot >= 0:
                break
        if home_slot < 0:
            exclusions.append(("object", f"{cat}#{k}", "no_free_home_slot"))
            return
        occupied[home_slot] = True
        used_by_size[size] += 1
        rec_fill[home_rec] = rec_fill.get(home_rec, 0) + 1
        habit: tuple[int, ...] = ()
        habit_w: tuple[float, ...] = ()
        trig: tuple[tuple[str, float], ...] = ()
        roles: tuple[RoutineRole, ...] = ()
        if reg == "personal":
            others = [r for r in recs if r != home_rec]
            n_sec = int(go.integers(objcfg["habit_spots"][0], objcfg["habit_spots"][1] + 1))
            sec = list(go.choice(others, size=min(n_sec, len(others)), replace=False)) if others else []
            habit = (home_rec, *map(int, sec))
            kappa = float(objcfg["habit_primary_weight"])
            rest = _norm(go.dirichlet(np.ones(len(sec)))) * (1 - kappa) if sec else np.zeros(0)
            habit_w = (kappa, *map(float, rest))
            table = triggers_cfg.get(cat) or triggers_cfg[beh["personal_other_categories"][0]]
            trig = tuple((a, float(min(1.0, p * use_scale))) for a, p in sorted(table.items()))
        elif reg == "routine":
            roles = _draw_roles(cat, recs, ws, space, chains, go, vlo, vhi, objcfg["variant_concentration"],
                                exclusions, f"{cat}#{k}")
            if not roles:
                reg = "irregular"
                exclusions.append(("object", f"{cat}#{k}", "no_chain_location_routine_to_irregular"))
        objects.append(MovableObject(
            index=len(objects), object_id=opaque_id(secret, scene, "object", k, prefix="obj_"),
            category=cat, regime=reg, size=size, home_rec=int(home_rec), home_slot=int(home_slot),
            legal=tuple(int(r) for r in recs), legal_weights=tuple(float(w) for w in ws),
            owner=owner if reg == "personal" else None, habit=habit, habit_weights=habit_w,
            triggers=trig, roles=roles))

    for k, (cat, reg, owner) in enumerate(regimes):
        place(k, cat, reg, owner, go)
    # Too few fitted (big items took the room, or the house is small): top up with further
    # objects of categories that still fit, drawn from a generator of their own, so that a
    # household that fitted the first time is unchanged.
    gt = seeded_rng(root_seed, scene, "shared", 0, "household", "objects-topup")
    fillers = sorted(c for c in legal_cache if not cats[c].get("personal_per_resident"))
    k, misses = len(regimes), 0
    while len(objects) < lo and fillers and misses < objcfg["topup_max_misses"]:
        cat = fillers[int(gt.integers(len(fillers)))]
        reg = _draw_regime(cats[cat]["regimes"], gt)
        owner = int(gt.integers(n_residents)) if reg == "personal" else None
        before = len(objects)
        place(k, cat, reg, owner, gt)
        misses = 0 if len(objects) > before else misses + 1
        k += 1
    objects = _mix_regimes(objects, cats, space, chains, go, vlo, vhi, objcfg["variant_concentration"], exclusions)
    if len(objects) < lo:
        msg = describe("too few movable objects fit the scene", record=scene,
                       expected=f">= {lo} objects", found=len(objects),
                       fix="use a scene with more receptacles/slots (see the profile exclusions)")
        raise ConfigError(msg)
    hh = opaque_id(secret, scene, "household", prefix="hh_")
    return HouseholdProfile(scene, hh, orderliness, tuple(residents), tuple(objects), tuple(exclusions),
                            {p.name: p.origin for p in priors.params.values()})


def meal_habit_split(priors: HouseholdPriors, meal: str) -> tuple[float, float]:
    """``(between_sd_h, day_sd_h)`` of a meal's onset: the day-to-day sd of one resident around
    their habitual time and the spread of habitual times between residents. Together they
    keep the population sd fitted from the sources (``meal.<meal>_hour``)."""
    _, sd = priors[f"meal.{meal}_hour"]
    day = min(float(sd), float(priors["persona.meal_day_sd_h"]))
    return math.sqrt(max(float(sd) ** 2 - day**2, 0.0)), day


def draw_persona(priors: HouseholdPriors, g: np.random.Generator
                 ) -> tuple[tuple[tuple[str, float], ...], tuple[tuple[str, float], ...]]:
    """One resident's habitual hours: ``(meal_hours, free_time_hours)``, each ``((name, hour), ...)``.

    A meal's habitual onset is the population mean plus the between-resident spread
    (:func:`meal_habit_split`), kept inside the meal's window and the waking day of the
    population's sleep anchors (a habit past bedtime would skip that meal every day). A
    free-time activity's habitual hour is drawn from its measured onset profile
    (``leisure.hour_profile``; uniform where none is known) inside that waking day.
    """
    wake, _ = priors["sleep.wake_hour"]
    bed, _ = priors["sleep.bed_hour"]
    meals = []
    for m in MEALS:
        mu, _ = priors[f"meal.{m}_hour"]
        between, _ = meal_habit_split(priors, m)
        lo, hi = MEAL_WINDOWS[m]
        lo, hi = max(lo, float(wake) + 0.25), min(hi - 0.5, float(bed) - 1.0)
        meals.append((m, round(float(np.clip(float(mu) + between * g.standard_normal(), lo, max(lo, hi))), 6)))
    lo, hi = float(wake) + 1.0, float(bed) - 0.5
    profiles = priors["leisure.hour_profile"]
    hours = np.arange(int(math.floor(lo)), int(math.ceil(hi)))
    free = []
    for a in sorted(priors["leisure.weights"]):
        prof = profiles.get(a)
        w = np.ones(len(hours)) if not prof else np.array([float(prof[h % 24]) for h in hours])
        if w.sum() <= 0:
            w = np.ones(len(hours))
        h = int(hours[int(g.choice(len(hours), p=w / w.sum()))])
        free.append((a, round(float(np.clip(h + g.random(), lo, hi)), 6)))
    return tuple(meals), tuple(free)


def _draw_regime(weights: dict[str, float], g: np.random.Generator) -> str:
    """A category's mobility regime, drawn by its regime weights."""
    names = [r for r in REGIMES if r in weights]
    return names[int(g.choice(len(names), p=_norm(np.array([weights[r] for r in names], dtype=float))))]


def _mix_regimes(objects: list[MovableObject], cats: dict[str, Any], space: PlacementSpace, chains: dict[str, Any],
                 g: np.random.Generator, vlo: int, vhi: int, conc: float,
                 exclusions: list[tuple[str, str, str]]) -> list[MovableObject]:
    """After placement (which can drop objects): no category with >= 2 objects may hold a
    single regime (paper B.4), so one object of such a category takes another allowed regime."""
    by_cat: dict[str, list[int]] = {}
    for i, o in enumerate(objects):
        by_cat.setdefault(o.category, []).append(i)
    for cat, idx in sorted(by_cat.items()):
        if len(idx) < 2 or len({objects[i].regime for i in idx}) > 1:
            continue
        current = objects[idx[0]].regime
        rw = cats[cat]["regimes"]
        for alt in sorted((r for r in rw if r != current and r != "personal"), key=lambda r: -rw[r]):
            j = idx[int(g.integers(len(idx)))]
            o = objects[j]
            roles: tuple[RoutineRole, ...] = ()
            if alt == "routine":
                roles = _draw_roles(cat, list(o.legal), list(o.legal_weights), space, chains, g, vlo, vhi, conc,
                                    exclusions, f"{cat}#{j}")
                if not roles:
                    continue
            objects[j] = replace(o, regime=alt, owner=None, habit=(), habit_weights=(), triggers=(), roles=roles)
            exclusions.append(("object", o.object_id, f"regime_{current}_to_{alt}_so_{cat}_does_not_reveal_regime"))
            break
    return objects


def _draw_roles(cat: str, recs: list[int], ws: list[float], space: PlacementSpace, chains: dict[str, Any],
                g: np.random.Generator, vlo: int, vhi: int, conc: float,
                exclusions: list[tuple[str, str, str]], label: str) -> tuple[RoutineRole, ...]:
    """Concrete chain locations of one routine object: 1-3 receptacle variants per step."""
    roles = []
    wmap = dict(zip(recs, ws, strict=True))
    rooms = behaviour()["activity_rooms"]
    for chain_name, chain in sorted(chains.items()):
        if cat not in chain["categories"]:
            continue
        act_regions: set[int] = set()
        for t in rooms.get(chain["trigger"], []):
            idx = space.regions_of_type(t) if not t.startswith("@") else []
            if idx:
                act_regions = set(idx)
                break
        steps = []
        ok = True
        for st in chain["steps"]:
            at = st["at"]
            scope = st.get("scope", "actor")
            wait = float(st.get("max_wait_h", 24.0)) * 3600.0
            if st["to"] == "home":
                steps.append(ChainStep(at, scope, (), (), wait))
                continue
            # candidates: legal receptacles of any listed class; best = earliest class, in the
            # room where the trigger activity happens (kitchen chains stay in the kitchen)
            classes = [c for c in st["to"] if c != "home"]
            scored = []
            for r in recs:
                cls = space.receptacles[r].rclass
                if cls in classes:
                    away = int(space.rec_region[r]) not in act_regions
                    scored.append((classes.index(cls) + away * len(classes), r))
            pool = [r for sc, r in scored if sc == min(scored)[0]] if scored else []
            if not pool:
                if "home" in st["to"]:
                    steps.append(ChainStep(at, scope, (), (), wait))
                    continue
                ok = False
                break
            nv = int(min(len(pool), g.integers(vlo, vhi + 1)))
            p = _norm(np.array([wmap[r] for r in pool]))
            pick = g.choice(pool, size=nv, replace=False, p=p)
            vw = _norm(g.dirichlet(np.full(nv, conc)))
            order = np.argsort(-vw, kind="stable")
            steps.append(ChainStep(at, scope, tuple(int(pick[i]) for i in order),
                                   tuple(float(vw[i]) for i in order), wait))
        if not ok:
            exclusions.append(("role", f"{label}:{chain_name}", "no_legal_receptacle_for_step"))
            continue
        meals = tuple(chain.get("meals", {}).get(cat, ()))
        if meals:
            n = int(g.integers(1, len(meals) + 1))
            meals = tuple(sorted(g.choice(list(meals), size=n, replace=False).tolist()))
        u_lo, u_hi = chain["use_prob"]
        roles.append(RoutineRole(chain_name, chain["trigger"], meals, float(g.uniform(u_lo, u_hi)), tuple(steps)))
    return tuple(roles)


# ----------------------------------------------------------------------------------------
# Serialisation
# ----------------------------------------------------------------------------------------


def profile_document(profile: HouseholdProfile, space: PlacementSpace, priors: HouseholdPriors) -> dict[str, Any]:
    """The household profile as a JSON document (schema ``household_profile``).

    Object rows carry their public id, category and initial placement (shared by the
    three paired worlds) plus private generator latents (regime, owner, habits, chains).
    """
    recs = space.receptacles
    residents = [{"resident_id": r.resident_id, "index": r.index, "chronotype_h": round(r.chronotype_h, 6),
                  "worker": r.worker, "takes_medication": r.takes_medication,
                  "bedroom_region": space.regions[r.bedroom].region_id,
                  "pref_region": space.regions[r.pref_region].region_id,
                  "meal_hours": dict(r.meal_hours), "free_time_hours": dict(r.free_time_hours)}
                 for r in profile.residents]
    objects = []
    for o in profile.objects:
        objects.append({
            "object_id": o.object_id, "category": o.category, "size_class": SIZE_CLASSES[o.size],
            "mobility": o.regime,
            "home_receptacle": recs[o.home_rec].receptacle_id,
            "home_region": space.regions[int(space.rec_region[o.home_rec])].region_id,
            "initial_slot": space.slots[o.home_slot].slot_id,
            "legal_receptacles": [recs[r].receptacle_id for r in o.legal],
            "owner": profile.residents[o.owner].resident_id if o.owner is not None else None,
            "habit_spots": [{"receptacle_id": recs[r].receptacle_id, "weight": round(w, 6)}
                            for r, w in zip(o.habit, o.habit_weights, strict=True)],
            "triggers": [{"activity": a, "use_prob": round(p, 6)} for a, p in o.triggers],
            "routine_roles": [{"chain": ro.chain, "trigger": ro.trigger, "meals": list(ro.meals),
                               "use_prob": round(ro.use_prob, 6),
                               "steps": [{"at": s.at, "scope": s.scope,
                                          "to": [recs[t].receptacle_id for t in s.targets] or ["home"],
                                          "weights": [round(w, 6) for w in s.weights]} for s in ro.steps]}
                              for ro in o.roles]})
    return {
        "schema": "household_profile", "scene_id": profile.scene_id, "household_id": profile.household_id,
        "orderliness": round(profile.orderliness, 6), "n_residents": len(profile.residents),
        "n_objects": len(profile.objects), "residents": residents, "objects": objects,
        "exclusions": [{"kind": k, "item": i, "reason": r} for k, i, r in profile.exclusions],
        "parameters": priors.rows(),
    }



# ----------------------------------------------------------------------------------------
# Real inputs: the default house and the priors fitted from the sources
# ----------------------------------------------------------------------------------------


@dataclass
class Inputs:
    """What the household stage reads, with a note of where each part came from."""

    scene_id: str
    space: PlacementSpace
    priors: HouseholdPriors
    notes: dict[str, str]


def default_priors_path() -> Any:
    """Where ``evoworld sources accounting`` writes the priors document by default."""
    return MANIFESTS_DIR / "priors" / "priors.json"


def load_priors_document(path: Any = None, *, fit_if_missing: bool = True) -> tuple[dict[str, Any], str]:
    """The priors document: ``path``, else the default location, else fitted now from the
    real sources (cached under the cache dir). Returns ``(document, where)``."""
    from pathlib import Path

    from . import config
    from .parquet_io import read_json

    if path is not None:
        return read_json(Path(path), schema="priors"), str(path)
    default = Path(default_priors_path())
    if default.is_file():
        return read_json(default, schema="priors"), str(default)
    cached = config.cache_dir() / "household" / "priors.json"
    if cached.is_file():
        return read_json(cached, schema="priors"), str(cached)
    if not fit_if_missing:
        msg = describe("no priors document", file=default, expected="the priors fitted from the sources",
                       found="missing", fix="run `evoworld sources accounting` (or pass --priors PATH)")
        raise ConfigError(msg)
    from . import accounting
    from .priors import write_priors

    _, fit, _ = accounting.accounting(None)
    write_priors(fit, cached)
    return read_json(cached, schema="priors"), f"{cached} (fitted now from {config.sources_root()})"


def load_scene_space(scene_id: str | None = None) -> tuple[str, PlacementSpace, str]:
    """The placement space of a catalog scene (default: the built-in default house), from the
    replay stage's SceneIndex, cached under the cache dir and rebuilt when stale."""
    from . import catalog, config, replay
    from .errors import EvoWorldError

    sid = scene_id or catalog.default_scene_id()
    scene = catalog.load(sid, config.cache_dir() / "scenes")
    from .tolerances import load_params

    params = load_params()
    folder = config.cache_dir() / "household" / "scene_index" / sid / params.digest()[:16]
    index = None
    if folder.is_dir():
        try:
            index = replay.SceneIndex.load(folder)
            space = PlacementSpace.from_scene_index(index, scene)
            return sid, space, f"SceneIndex {folder} (cached)"
        except EvoWorldError:
            index = None  # stale or from another version: rebuild below
    index = replay.prepare(scene, params)
    index.save(folder)
    return sid, PlacementSpace.from_scene_index(index, scene), f"SceneIndex {folder} (prepared now)"


def load_inputs(scene_id: str | None = None, priors_path: Any = None) -> Inputs:
    """Placement space of the scene and household priors from the priors document."""
    sid, space, where_space = load_scene_space(scene_id)
    doc, where_priors = load_priors_document(priors_path)
    return Inputs(sid, space, HouseholdPriors.from_document(doc), {"space": where_space, "priors": where_priors})
