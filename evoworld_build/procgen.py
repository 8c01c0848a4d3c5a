"""Built-in procedural houses, written to disk in the habitat/HSSD scene-dataset layout.

:func:`generate_house` turns (house id, seed, program) into a :class:`HouseSpec`: rooms of
realistic size in two strips (public: kitchen, dining, living; private: bedrooms, office,
bathroom) with an optional hallway between them, walls with door openings, and furniture
that fits each room's function, placed with front clearances and checked for an agent of
radius 0.18 m. :func:`write_house` writes it exactly as hssd-hab is laid out (40-hex
template names, ``asset_local``, [w, x, y, z] rotations, lowercase ``static``,
``.filteredSupportSurface.glb`` with one mesh per surface, ``receptacle_aabb_*`` interiors,
a filter file, region annotations and a lexicon), so :func:`evoworld_build.hssd.load_scene`
reads built-in and real scenes alike.

Every number comes from ``manifests/houses/house_params.json`` (authored, with its sources
in ``research/procedural-houses.md``). Randomness comes only from
:func:`evoworld_build.seeding.rng`, one keyed stream per stage and room, so the same
(house id, seed) gives byte-identical files.

Local frames: a furniture piece is built in a Z-up frame with its footprint centred on the
origin, its front facing +y, standing on z = 0; it is written in habitat's Y-up asset frame
(front -Z), which is the same orientation seen through :data:`~evoworld_build.scene.HABITAT_TO_WORLD`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy import ndimage

from . import seeding
from .config import MANIFESTS_DIR
from .errors import ConfigError, GenerationError, describe
from .parquet_io import atomic_write_bytes, atomic_write_text, canonical_json
from .scene import HABITAT_TO_WORLD

WORLD_TO_HABITAT = np.linalg.inv(HABITAT_TO_WORLD)
PARAMS_PATH = MANIFESTS_DIR / "houses" / "house_params.json"
DATASET_NAME = "evoworld-houses"


@cache
def load_params(path: Path = PARAMS_PATH) -> dict:
    """The authored generator parameters (see the module docstring)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(describe(f"cannot read house parameters ({exc})", file=path)) from exc
    if doc.get("_label") != "authored":
        raise ConfigError(describe("house parameters must be labelled authored", file=path, field="_label",
                                   expected="'authored'", found=doc.get("_label")))
    return doc


def params_hash(params: dict) -> str:
    """sha256 of the canonical parameter JSON (recorded in every written house)."""
    return hashlib.sha256(canonical_json(params).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- geometry types
@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle in the floor plane, metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def w(self) -> float:
        return self.x1 - self.x0

    @property
    def h(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return max(self.w, 0.0) * max(self.h, 0.0)

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    def intersects(self, o: Rect, tol: float = 1e-6) -> bool:
        return self.x0 < o.x1 - tol and o.x0 < self.x1 - tol and self.y0 < o.y1 - tol and o.y0 < self.y1 - tol

    def contains(self, o: Rect, tol: float = 1e-6) -> bool:
        return o.x0 >= self.x0 - tol and o.x1 <= self.x1 + tol and o.y0 >= self.y0 - tol and o.y1 <= self.y1 + tol

    def expand(self, d: float) -> Rect:
        return Rect(self.x0 - d, self.y0 - d, self.x1 + d, self.y1 + d)

    def union(self, o: Rect) -> Rect:
        return Rect(min(self.x0, o.x0), min(self.y0, o.y0), max(self.x1, o.x1), max(self.y1, o.y1))

    def distance_to(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        dx = np.maximum(np.maximum(self.x0 - x, x - self.x1), 0.0)
        dy = np.maximum(np.maximum(self.y0 - y, y - self.y1), 0.0)
        return np.hypot(dx, dy)


@dataclass(frozen=True)
class Room:
    region_id: str
    kind: str
    rect: Rect


@dataclass(frozen=True)
class WallSegment:
    """A straight wall on the line ``axis = c`` from ``a0`` to ``a1``.

    ``axis`` "h" runs along x at y = c (``neg`` is the room below, ``pos`` above); "v" runs
    along y at x = c (``neg`` left, ``pos`` right). A side is None outside the house.
    """

    axis: str
    c: float
    a0: float
    a1: float
    neg: str | None
    pos: str | None

    @property
    def length(self) -> float:
        return self.a1 - self.a0

    @property
    def exterior(self) -> bool:
        return self.neg is None or self.pos is None


@dataclass(frozen=True)
class DoorSpec:
    """An opening (or the closed entrance) in a wall segment, centred at ``t`` along it."""

    door_id: str
    region_a: str
    region_b: str | None
    segment: WallSegment
    t: float
    width: float
    height: float
    kind: str  # "door" | "open" (open-plan opening) | "entrance" (closed, not cut)

    @property
    def center(self) -> tuple[float, float]:
        return (self.t, self.segment.c) if self.segment.axis == "h" else (self.segment.c, self.t)


@dataclass(frozen=True)
class Box:
    """A solid box part of a furniture model: centre and full extents in the local frame."""

    center: tuple[float, float, float]
    extents: tuple[float, float, float]


@dataclass(frozen=True)
class FurnitureModel:
    """One furniture template: parts, support surfaces and interiors in the local Z-up frame.

    ``supports`` are (x0, y0, x1, y1, z) rectangles; ``interiors`` are (label, centre, half
    extents) boxes, both local.
    """

    ftype: str
    category: str
    size: tuple[float, float, float]
    parts: tuple[Box, ...]
    supports: tuple[tuple[float, float, float, float, float], ...]
    interiors: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float]], ...]

    @property
    def template(self) -> str:
        """40-hex template name: sha1 of the model's canonical description (HSSD style)."""
        doc = {"t": self.ftype, "c": self.category, "p": [[b.center, b.extents] for b in self.parts],
               "s": self.supports, "i": self.interiors}
        return hashlib.sha1(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class Placement:
    """A furniture instance: model, floor position (x, y) and yaw index k (yaw = k * 90 deg)."""

    model: FurnitureModel
    x: float
    y: float
    k: int
    region_id: str

    @property
    def footprint(self) -> Rect:
        w, d, _ = self.model.size
        if self.k % 2:
            w, d = d, w
        return Rect(self.x - w / 2, self.y - d / 2, self.x + w / 2, self.y + d / 2)

    @property
    def yaw(self) -> float:
        return self.k * math.pi / 2

    def world_boxes(self) -> np.ndarray:
        """(n, 2, 3) world AABBs (min, max) of the model's parts (exact: yaw is a multiple of 90 deg)."""
        out = []
        for b in self.model.parts:
            cx, cy = _local_to_world(self.k, self.x, self.y, b.center[0], b.center[1])
            ex, ey = (b.extents[1], b.extents[0]) if self.k % 2 else (b.extents[0], b.extents[1])
            half = np.array([ex, ey, b.extents[2]]) / 2
            c = np.array([cx, cy, b.center[2]])
            out.append((c - half, c + half))
        return np.array(out)


@dataclass
class HouseSpec:
    """Everything :func:`write_house` writes; produced by :func:`generate_house`."""

    house_id: str
    seed: int
    program: str
    wall_height: float
    rooms: list[Room]
    walls: list[WallSegment]
    doors: list[DoorSpec]
    placements: list[Placement]
    params_hash: str
    attempt: int
    nav_report: dict[str, Any] = field(default_factory=dict)

    def room(self, region_id: str) -> Room:
        return next(r for r in self.rooms if r.region_id == region_id)


class _Retry(Exception):
    """Internal: this attempt failed a hard constraint; resample with the next attempt key."""


def _u(rng: np.random.Generator, lo_hi: list[float]) -> float:
    lo, hi = lo_hi
    return float(lo if hi <= lo else rng.uniform(lo, hi))


def _snap(v: float, grid: float) -> float:
    return round(round(v / grid) * grid, 6)


# --------------------------------------------------------------------------- floorplan
def _layout(program: list[str], rng: np.random.Generator, P: dict) -> list[Room]:
    """Rooms in strips: public (y from 0), optional hallway, private above (metres)."""
    g = P["grid_m"]
    zones = P["zones"]
    public = [r for r in program if r in zones["public"]]
    private = [r for r in program if r in zones["private"]]
    has_hall = "hallway" in program
    ids: dict[str, int] = {}
    named = []
    for kind in program:
        ids[kind] = ids.get(kind, 0) + 1
        named.append((kind, f"{kind}_{ids[kind]}" if program.count(kind) > 1 else kind))
    pub_named = [n for n in named if n[0] in public]
    priv_named = [n for n in named if n[0] in private]
    rng.shuffle(pub_named)
    rng.shuffle(priv_named)
    areas = {rid: _u(rng, P["rooms"][k]["area_m2"]) for k, rid in named if k != "hallway"}
    d_pub = _snap(_u(rng, zones["public_depth_m"]), g)
    d_priv = _snap(_u(rng, zones["private_depth_m"]), g)
    rooms: list[Room] = []

    def width(kind: str, rid: str, depth: float) -> float:
        # never narrower than the room's minimum side (the area grows instead)
        return max(_snap(areas[rid] / depth, g), _snap(P["rooms"][kind]["min_side_m"] + g / 2, g))

    def strip(items: list[tuple[str, str]], y0: float, depth: float, x_start: float) -> float:
        x = x_start
        for kind, rid in items:
            w = width(kind, rid, depth)
            rooms.append(Room(rid, kind, Rect(x, y0, round(x + w, 6), round(y0 + depth, 6))))
            x = round(x + w, 6)
        return x - x_start

    len_pub = sum(width(k, rid, d_pub) for k, rid in pub_named)
    len_priv = sum(width(k, rid, d_priv) for k, rid in priv_named)
    # the shorter strip is aligned with the left or the right end of the longer one
    align_right = bool(rng.random() < 0.5)
    off_pub = (len_priv - len_pub) if (align_right and len_priv > len_pub) else 0.0
    off_priv = (len_pub - len_priv) if (align_right and len_pub > len_priv) else 0.0
    strip(pub_named, 0.0, d_pub, _snap(off_pub, g))
    y = d_pub
    if has_hall:
        hw = _snap(_u(rng, zones["hallway_width_m"]), g)
        x0 = _snap(off_priv, g)
        rooms.append(Room("hallway", "hallway", Rect(x0, y, round(x0 + len_priv, 6), round(y + hw, 6))))
        y = round(y + hw, 6)
    strip(priv_named, y, d_priv, _snap(off_priv, g))
    _check_room_sizes(rooms, P)
    return rooms


def _check_room_sizes(rooms: list[Room], P: dict) -> None:
    tol = P["size_tolerance"]
    for r in rooms:
        spec = P["rooms"][r.kind]
        lo, hi = spec["area_m2"]
        if min(r.rect.w, r.rect.h) < spec["min_side_m"] - 1e-6:
            raise _Retry(f"{r.region_id} side {min(r.rect.w, r.rect.h):.2f} < {spec['min_side_m']}")
        if not lo * tol["area_low_factor"] <= r.rect.area <= hi * tol["area_high_factor"]:
            raise _Retry(f"{r.region_id} area {r.rect.area:.1f} outside {lo}-{hi}")


def wall_segments(rooms: list[Room]) -> list[WallSegment]:
    """Split every room edge into maximal segments with the same room on each side."""
    out: list[WallSegment] = []
    for axis in ("h", "v"):
        lines: dict[float, list[tuple[float, float, str, str]]] = {}
        for r in rooms:
            x0, y0, x1, y1 = r.rect.x0, r.rect.y0, r.rect.x1, r.rect.y1
            if axis == "h":
                lines.setdefault(round(y0, 6), []).append((x0, x1, r.region_id, "pos"))
                lines.setdefault(round(y1, 6), []).append((x0, x1, r.region_id, "neg"))
            else:
                lines.setdefault(round(x0, 6), []).append((y0, y1, r.region_id, "pos"))
                lines.setdefault(round(x1, 6), []).append((y0, y1, r.region_id, "neg"))
        for c in sorted(lines):
            items = lines[c]
            cuts = sorted({round(v, 6) for a, b, _, _ in items for v in (a, b)})
            current: list = []
            for p, q in zip(cuts[:-1], cuts[1:], strict=True):
                mid = (p + q) / 2
                neg = next((rid for a, b, rid, s in items if s == "neg" and a <= mid <= b), None)
                pos = next((rid for a, b, rid, s in items if s == "pos" and a <= mid <= b), None)
                if neg is None and pos is None:
                    if current:
                        out.append(WallSegment(axis, c, *current))
                        current = []
                    continue
                if current and current[1] == p and current[2] == neg and current[3] == pos:
                    current[1] = q
                else:
                    if current:
                        out.append(WallSegment(axis, c, *current))
                    current = [p, q, neg, pos]
            if current:
                out.append(WallSegment(axis, c, *current))
    return out


# --------------------------------------------------------------------------- doors
_PRIVATE_DOOR_PREF = ("hallway", "living_room", "dining_room")
_BATH_DOOR_PREF = ("hallway", "living_room", "bedroom", "office", "dining_room")


def _choose_doors(rooms: list[Room], walls: list[WallSegment], rng: np.random.Generator,
                  P: dict) -> list[DoorSpec]:
    """Door graph (hallway hub, one bathroom door, connected) and openings on shared walls."""
    dp = P["door"]
    margin = dp["corner_margin_m"] + P["wall"]["exterior_thickness_m"] / 2
    kind_of = {r.region_id: r.kind for r in rooms}
    adj: dict[frozenset, list[WallSegment]] = {}
    for s in walls:
        if not s.exterior and s.length >= dp["interior_width_m"][1] + 2 * margin:
            adj.setdefault(frozenset((s.neg, s.pos)), []).append(s)
    doors: list[DoorSpec] = []
    pairs: set[frozenset] = set()

    def neighbours(rid: str) -> list[str]:
        return sorted(next(iter(p - {rid})) for p in adj if rid in p)

    def add(a: str, b: str, open_ok: bool = False) -> None:
        key = frozenset((a, b))
        if key in pairs or key not in adj:
            raise _Retry(f"no wall for a door {a}-{b}")
        segs = adj[key]
        seg = segs[int(rng.integers(len(segs)))] if len(segs) > 1 else segs[0]
        kind = "open" if open_ok and rng.random() < dp["open_plan_p"] else "door"
        width = _u(rng, dp["open_plan_width_m"] if kind == "open" else dp["interior_width_m"])
        width = min(width, seg.length - 2 * margin)
        width = _snap(width, P["grid_m"] / 5)
        lo, hi = seg.a0 + margin + width / 2, seg.a1 - margin - width / 2
        t = _snap(_u(rng, [lo, hi]), 0.01)
        t = min(max(t, lo), hi)
        doors.append(DoorSpec(f"door_{len(doors):02d}", a, b, seg, t, width, _u(rng, dp["height_m"]), kind))
        pairs.add(key)

    def pick(rid: str, prefs: tuple[str, ...]) -> str | None:
        nb = neighbours(rid)
        for kind in prefs:
            cands = [n for n in nb if kind_of[n] == kind]
            if cands:
                return cands[int(rng.integers(len(cands)))]
        return None

    has_hall = "hallway" in kind_of
    for r in rooms:
        if r.kind in ("bedroom", "office"):
            target = "hallway" if has_hall else pick(r.region_id, _PRIVATE_DOOR_PREF)
            if target is None:
                raise _Retry(f"{r.region_id} touches no hallway, living or dining room")
            add(r.region_id, target)
    for r in rooms:
        if r.kind == "bathroom":
            target = "hallway" if has_hall else pick(r.region_id, _BATH_DOOR_PREF)
            if target is None:
                raise _Retry("bathroom has no legal neighbour")
            add(r.region_id, target)
    if has_hall:
        living = pick("hallway", ("living_room",))
        if living is None:
            raise _Retry("hallway does not touch the living room")
        add("hallway", living)
    kitchens = [r.region_id for r in rooms if r.kind == "kitchen"]
    dinings = [r.region_id for r in rooms if r.kind == "dining_room"]
    for k in kitchens:
        t = pick(k, ("dining_room", "living_room")) if dinings else pick(k, ("living_room", "hallway"))
        if t is None:
            t = pick(k, ("living_room", "dining_room", "hallway"))
        if t is None:
            raise _Retry("kitchen touches no public room")
        add(k, t, open_ok=kind_of[t] != "hallway")
    for d in dinings:
        if frozenset((d, "living_room")) in adj and frozenset((d, "living_room")) not in pairs:
            add(d, "living_room", open_ok=True)
    _connect(rooms, adj, pairs, add, kind_of)
    for key in sorted(adj, key=lambda p: sorted(p)):
        if key in pairs:
            continue
        if all(kind_of[x] in P["zones"]["public"] for x in key) and rng.random() < dp["extra_loop_door_p"]:
            a, b = sorted(key)
            add(a, b, open_ok=True)
    doors.append(_entrance(rooms, walls, rng, P, len(doors)))
    return doors


def _connect(rooms, adj, pairs, add, kind_of) -> None:
    """Add doors along adjacencies until every room is reachable (never a 2nd bathroom door)."""
    ids = [r.region_id for r in rooms]
    for _ in range(len(ids)):
        comp = _components(ids, pairs)
        if len(set(comp.values())) == 1:
            return
        root = comp[ids[0]]
        options = sorted(sorted(p) for p in adj if p not in pairs
                         and len({comp[x] for x in p}) == 2 and root in {comp[x] for x in p}
                         and not any(kind_of[x] == "bathroom" for x in p)
                         and not {kind_of[x] for x in p} == {"kitchen", "bedroom"})
        if not options:
            raise _Retry("rooms cannot all be connected")
        add(*options[0])
    raise _Retry("rooms cannot all be connected")


def _components(ids: list[str], pairs: set[frozenset]) -> dict[str, int]:
    comp = {rid: i for i, rid in enumerate(ids)}
    changed = True
    while changed:
        changed = False
        for p in pairs:
            a, b = sorted(p)
            m = min(comp[a], comp[b])
            if comp[a] != m or comp[b] != m:
                comp[a] = comp[b] = m
                changed = True
    return comp


def _entrance(rooms, walls, rng, P, n) -> DoorSpec:
    """The closed front door: on an exterior wall of the hallway, else the living room."""
    dp = P["door"]
    margin = dp["corner_margin_m"] + P["wall"]["exterior_thickness_m"] / 2
    kinds = {r.region_id: r.kind for r in rooms}
    for want in ("hallway", "living_room", "kitchen"):
        segs = [s for s in walls if s.exterior and kinds.get(s.neg or s.pos) == want
                and s.length >= dp["entrance_width_m"][1] + 2 * margin]
        if segs:
            seg = segs[int(rng.integers(len(segs)))]
            width = _snap(_u(rng, dp["entrance_width_m"]), 0.01)
            t = _snap(_u(rng, [seg.a0 + margin + width / 2, seg.a1 - margin - width / 2]), 0.01)
            return DoorSpec(f"door_{n:02d}", seg.neg or seg.pos, None, seg, t, width,
                            _u(rng, dp["height_m"]), "entrance")
    raise _Retry("no exterior wall for the entrance")


# --------------------------------------------------------------------------- furniture models
def _box(x0, y0, z0, x1, y1, z1) -> Box:
    return Box(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), (x1 - x0, y1 - y0, z1 - z0))


def _r(v: float) -> float:
    return round(float(v), 4)


def build_model(ftype: str, rng: np.random.Generator, P: dict) -> FurnitureModel:
    """Sample sizes for a furniture type and build its parts, supports and interiors."""
    spec = P["furniture_types"][ftype]
    w, d, h = (_r(_u(rng, spec[k])) for k in ("w", "d", "h"))
    rp = P["receptacle"]
    builder = spec["builder"]
    parts: list[Box] = []
    supports: list[tuple] = []
    interiors: list[tuple] = []
    ins, off = rp["support_inset_m"], rp["support_offset_m"]
    hw, hd = w / 2, d / 2
    if builder == "table":
        top = rp["top_m"] + 0.005
        parts.append(_box(-hw, -hd, h - top, hw, hd, h))
        leg = 0.05
        for sx in (-1, 1):
            for sy in (-1, 1):
                cx, cy = sx * (hw - leg / 2 - 0.02), sy * (hd - leg / 2 - 0.02)
                parts.append(_box(cx - leg / 2, cy - leg / 2, 0, cx + leg / 2, cy + leg / 2, h - top))
        supports.append((-hw + ins, -hd + ins, hw - ins, hd - ins, h + off))
        if rng.random() < spec.get("drawer_unit_p", 0.0):
            uw = 0.40
            x0 = hw - 0.02 - uw
            parts.extend(_compartment_box(x0, -hd + 0.02, 0.0, hw - 0.02, hd - 0.02, h - top, rp))
            interiors.append(("drawer_0", *_interior(x0, -hd + 0.02, 0.10, hw - 0.02, hd - 0.02, h - top, rp)))
    elif builder == "cabinet":
        parts, supports, interiors = _cabinet(w, d, h, spec, rng, rp)
    elif builder == "shelf":
        p = rp["panel_m"]
        levels = int(rng.integers(spec["levels"][0], spec["levels"][1] + 1))
        parts += [_box(-hw, -hd, 0, -hw + p, hd, h), _box(hw - p, -hd, 0, hw, hd, h),
                  _box(-hw, -hd, 0, hw, -hd + p, h), _box(-hw, -hd, 0, hw, hd, rp["plinth_m"] / 2)]
        zs = np.linspace(rp["plinth_m"] / 2, h - p, levels + 1)
        for z in zs[1:]:
            parts.append(_box(-hw + p, -hd + p, z, hw - p, hd, z + p))
        for z in zs[:-1]:
            zt = z if z == zs[0] else z + p
            supports.append((-hw + p + ins, -hd + p + ins, hw - p - ins, hd - ins, _r(zt + off)))
        supports.append((-hw + ins, -hd + ins, hw - ins, hd - ins, _r(h + off)))
    elif builder == "sofa":
        back_h = _r(_u(rng, spec["back_h"]))
        arm, back = 0.15 if w > 1.2 else 0.12, 0.20
        parts += [_box(-hw + arm, -hd + back, 0, hw - arm, hd, h), _box(-hw, -hd, 0, hw, -hd + back, back_h),
                  _box(-hw, -hd, 0, -hw + arm, hd, h + 0.20), _box(hw - arm, -hd, 0, hw, hd, h + 0.20)]
        supports.append((-hw + arm + ins, -hd + back + ins, hw - arm - ins, hd - ins, h + off))
    elif builder == "bed":
        head = 0.06
        parts += [_box(-hw, -hd + head, 0, hw, hd, h), _box(-hw, -hd, 0, hw, -hd + head, _r(h + 0.45))]
        supports.append((-hw + 0.05, -hd + head + 0.05, hw - 0.05, hd - 0.05, h + off))
    elif builder == "chair":
        seat, leg = 0.45, 0.04
        parts.append(_box(-hw, -hd, seat - 0.04, hw, hd, seat))
        for sx in (-1, 1):
            for sy in (-1, 1):
                cx, cy = sx * (hw - leg), sy * (hd - leg)
                parts.append(_box(cx - leg / 2, cy - leg / 2, 0, cx + leg / 2, cy + leg / 2, seat - 0.04))
        parts.append(_box(-hw, -hd, seat, hw, -hd + 0.04, h))
    elif builder == "toilet":
        tank = 0.20
        parts += [_box(-hw, -hd + tank, 0, hw, hd, 0.42), _box(-hw, -hd, 0, hw, -hd + tank, h)]
        supports.append((-hw + 0.02, -hd + 0.02, hw - 0.02, -hd + tank - 0.02, h + off))
    elif builder == "block":
        parts.append(_box(-hw, -hd, 0, hw, hd, h))
        supports.append((-hw + ins, -hd + ins, hw - ins, hd - ins, h + off))
    else:
        raise ConfigError(describe("unknown furniture builder", file=PARAMS_PATH,
                                   field=f"furniture_types.{ftype}.builder", found=builder))
    rnd = tuple(tuple(_r(v) for v in s) for s in supports)
    rint = tuple((lbl, tuple(_r(v) for v in c), tuple(_r(v) for v in e)) for lbl, c, e in interiors)
    rparts = tuple(Box(tuple(_r(v) for v in b.center), tuple(_r(v) for v in b.extents)) for b in parts)
    return FurnitureModel(ftype, spec["category"], (w, d, h), rparts, rnd, rint)


def _compartment_box(x0, y0, z0, x1, y1, z1, rp) -> list[Box]:
    """An open-front box (two sides, back, bottom) between the given bounds."""
    p = rp["panel_m"]
    return [_box(x0, y0, z0, x0 + p, y1, z1), _box(x1 - p, y0, z0, x1, y1, z1),
            _box(x0, y0, z0, x1, y0 + p, z1), _box(x0, y0, z0, x1, y1, 0.10)]


def _interior(x0, y0, zb, x1, y1, zt, rp):
    """(centre, half extents) of the free volume of an open-front compartment."""
    p, ins, gap = rp["panel_m"], rp["interior_inset_m"], rp["interior_floor_gap_m"]
    ax0, ax1 = x0 + p + ins, x1 - p - ins
    ay0, ay1 = y0 + p + ins, y1 - ins
    az0, az1 = zb + gap, zt - ins
    return ((ax0 + ax1) / 2, (ay0 + ay1) / 2, (az0 + az1) / 2), ((ax1 - ax0) / 2, (ay1 - ay0) / 2, (az1 - az0) / 2)


def _cabinet(w, d, h, spec, rng, rp):
    """Carcass with open-front compartments (rows x cols), a top slab and an optional sink.

    The sink is an undermount basin recessed ``basin_depth_m`` into the top near the right
    end; compartments and dividers under it stop below the basin.
    """
    p, top, plinth = rp["panel_m"], rp["top_m"], rp["plinth_m"]
    ins, off = rp["support_inset_m"], rp["support_offset_m"]
    hw, hd = w / 2, d / 2
    rows = int(rng.integers(spec["rows"][0], spec["rows"][1] + 1))
    cols = int(rng.integers(spec["cols"][0], spec["cols"][1] + 1))
    basin = None
    if rng.random() < spec.get("basin_p", 0.0):
        bw, bd = min(0.5, 0.45 * w), min(0.40, d - 0.12)
        bx1 = hw - 0.06
        basin = (bx1 - bw, -hd + 0.06, bx1, -hd + 0.06 + bd)
    parts = [_box(-hw, -hd, 0, -hw + p, hd, h - top), _box(hw - p, -hd, 0, hw, hd, h - top),
             _box(-hw, -hd, 0, hw, -hd + p, h - top), _box(-hw, -hd, 0, hw, hd, plinth)]
    bh, bt = rp["basin_depth_m"], rp["basin_wall_m"]
    if basin is None:
        parts.append(_box(-hw, -hd, h - top, hw, hd, h))
    else:
        bx0, by0, bx1, by1 = basin
        parts += [_box(-hw, -hd, h - top, bx0, hd, h), _box(bx1, -hd, h - top, hw, hd, h),
                  _box(bx0, -hd, h - top, bx1, by0, h), _box(bx0, by1, h - top, bx1, hd, h),
                  _box(bx0, by0, h - bh, bx0 + bt, by1, h), _box(bx1 - bt, by0, h - bh, bx1, by1, h),
                  _box(bx0 + bt, by0, h - bh, bx1 - bt, by0 + bt, h), _box(bx0 + bt, by1 - bt, h - bh, bx1 - bt, by1, h),
                  _box(bx0 + bt, by0 + bt, h - bh, bx1 - bt, by1 - bt, h - bh + bt)]

    def ceiling(xa: float, xb: float) -> float:
        """Top of the free space of a column spanning xa..xb (lower under the basin)."""
        if basin is not None and xa < basin[2] and xb > basin[0]:
            return h - bh - p
        return h - top

    zs = np.linspace(plinth, h - top, rows + 1)
    xs = np.linspace(-hw + p, hw - p, cols + 1)
    for z in zs[1:-1]:
        parts.append(_box(-hw + p, -hd + p, z - p / 2, hw - p, hd, z + p / 2))
    for x in xs[1:-1]:
        parts.append(_box(x - p / 2, -hd + p, plinth, x + p / 2, hd, ceiling(x - p / 2, x + p / 2)))
    interiors = []
    label = "drawer" if spec["category"] in ("chest_of_drawers", "counter", "sink", "stand", "cabinet") else "interior"
    k = 0
    for i in range(rows):
        zb = zs[i] + (p / 2 if i else 0.0)
        for j in range(cols):
            xa = xs[j] + (p / 2 if j else 0.0) - p
            xb = xs[j + 1] - (p / 2 if j < cols - 1 else 0.0) + p
            zt = zs[i + 1] - p / 2 if i < rows - 1 else ceiling(xa + p, xb - p)
            if zt - zb < 0.12:  # too low to hold anything once the basin hangs into it
                continue
            c, e = _interior(xa, -hd, zb, xb, hd, zt, rp)
            interiors.append((f"{label}_{k}", c, e))
            k += 1
    supports = []
    if basin is None:
        supports.append((-hw + ins, -hd + ins, hw - ins, hd - ins, h + off))
    else:
        bx0, by0, bx1, by1 = basin
        ia = ((bx0 + bx1) / 2, (by0 + by1) / 2, (h - bh + bt + h) / 2 + 0.0025)
        ie = ((bx1 - bx0) / 2 - bt - 0.01, (by1 - by0) / 2 - bt - 0.01, (bh - bt) / 2 - 0.0125)
        interiors.append(("sink_basin", ia, ie))
        if bx0 - ins - (-hw + ins) > 0.15:
            supports.append((-hw + ins, -hd + ins, bx0 - ins, hd - ins, h + off))
    return parts, supports, interiors


def model_mesh(model: FurnitureModel) -> trimesh.Trimesh:
    """All parts as one mesh in the local Z-up frame."""
    boxes = [trimesh.creation.box(extents=b.extents, transform=trimesh.transformations.translation_matrix(b.center))
             for b in model.parts]
    return trimesh.util.concatenate(boxes)


# --------------------------------------------------------------------------- furniture placement
@dataclass
class _RoomState:
    room: Room
    inner: Rect
    keepouts: list[Rect]
    door_cells: list[tuple[float, float]]
    placed: list[tuple[Placement, Rect, Rect]] = field(default_factory=list)  # (placement, footprint, clearance)


def _inner_rect(room: Room, walls: list[WallSegment], P: dict) -> Rect:
    """Room rectangle minus half of each bounding wall's thickness."""
    t_in, t_ex = P["wall"]["interior_thickness_m"], P["wall"]["exterior_thickness_m"]
    r = room.rect

    def half(axis: str, c: float) -> float:
        segs = [s for s in walls if s.axis == axis and abs(s.c - c) < 1e-6 and room.region_id in (s.neg, s.pos)]
        return max(((t_ex if s.exterior else t_in) / 2 for s in segs), default=t_ex / 2)

    return Rect(r.x0 + half("v", r.x0), r.y0 + half("h", r.y0), r.x1 - half("v", r.x1), r.y1 - half("h", r.y1))


def _door_zones(room: Room, inner: Rect, doors: list[DoorSpec], P: dict) -> tuple[list[Rect], list[tuple[float, float]]]:
    dp = P["door"]
    zones, cells = [], []
    for dr in doors:
        if room.region_id not in (dr.region_a, dr.region_b):
            continue
        s = dr.segment
        half = (dr.width + dp["keepout_extra_width_m"]) / 2
        depth = dp["keepout_depth_m"]
        if s.axis == "h":
            inside_up = room.rect.y0 >= s.c - 1e-6  # room lies above the wall line
            y0, y1 = (inner.y0, inner.y0 + depth) if inside_up else (inner.y1 - depth, inner.y1)
            zones.append(Rect(dr.t - half, y0, dr.t + half, y1))
            cells.append((dr.t, inner.y0 + 0.25 if inside_up else inner.y1 - 0.25))
        else:
            inside_right = room.rect.x0 >= s.c - 1e-6
            x0, x1 = (inner.x0, inner.x0 + depth) if inside_right else (inner.x1 - depth, inner.x1)
            zones.append(Rect(x0, dr.t - half, x1, dr.t + half))
            cells.append((inner.x0 + 0.25 if inside_right else inner.x1 - 0.25, dr.t))
    return zones, cells


_SIDES = ("south", "north", "west", "east")
_SIDE_K = {"south": 0, "north": 2, "west": 3, "east": 1}  # yaw index making the front face inward


def _front_vec(k: int) -> tuple[float, float]:
    return [(0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (1.0, 0.0)][k % 4]


def _local_to_world(k: int, x: float, y: float, lx: float, ly: float) -> tuple[float, float]:
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k % 4]
    return x + c * lx - s * ly, y + s * lx + c * ly


def _clearance(fp: Rect, k: int, depth: float) -> Rect:
    fx, fy = _front_vec(k)
    if fy > 0:
        return Rect(fp.x0, fp.y1, fp.x1, fp.y1 + depth)
    if fy < 0:
        return Rect(fp.x0, fp.y0 - depth, fp.x1, fp.y0)
    if fx > 0:
        return Rect(fp.x1, fp.y0, fp.x1 + depth, fp.y1)
    return Rect(fp.x0 - depth, fp.y0, fp.x0, fp.y1)


def _wall_position(st: _RoomState, side: str, along_len: float, depth: float,
                   rng: np.random.Generator, at: float | None = None) -> tuple[float, float, int]:
    """Centre (x, y) and yaw index for a piece of width ``along_len`` backed against ``side``."""
    inn = st.inner
    k = _SIDE_K[side]
    if side in ("south", "north"):
        lo, hi = inn.x0 + along_len / 2, inn.x1 - along_len / 2
        t = at if at is not None else _u(rng, [lo, hi]) if hi > lo else (lo + hi) / 2
        y = inn.y0 + depth / 2 if side == "south" else inn.y1 - depth / 2
        return _snap(t, 0.01), y, k
    lo, hi = inn.y0 + along_len / 2, inn.y1 - along_len / 2
    t = at if at is not None else _u(rng, [lo, hi]) if hi > lo else (lo + hi) / 2
    x = inn.x0 + depth / 2 if side == "west" else inn.x1 - depth / 2
    return x, _snap(t, 0.01), k


def _group(model: FurnitureModel, x: float, y: float, k: int, rid: str,
           companions: list[tuple[FurnitureModel, float, float, int]]) -> list[Placement]:
    """The main placement and its companions (offsets in the main piece's local frame)."""
    out = [Placement(model, x, y, k, rid)]
    for cm, lx, ly, dk in companions:
        wx, wy = _local_to_world(k, x, y, lx, ly)
        out.append(Placement(cm, _r(wx), _r(wy), (k + dk) % 4, rid))
    return out


def _companions(model: FurnitureModel, ftype: str, rng, P) -> list[tuple[FurnitureModel, float, float, int]]:
    comp = P["furniture_types"][ftype].get("companion")
    if not comp:
        return []
    w, d, _ = model.size
    if comp == "desk_chair":
        cm = build_model(comp, rng, P)
        # centre the chair in the knee space, left of a drawer unit when the desk has one
        knee_x1 = min((c[0] - e[0] for _, c, e in model.interiors), default=w / 2) - 0.03
        lx = (-w / 2 + knee_x1) / 2
        return [(cm, _r(lx), d / 2 + cm.size[1] / 2 - 0.15, 2)]
    cm = build_model(comp, rng, P)  # dining chairs share one model (one template)
    n = 2 if w >= 1.4 else 1
    xs = [-w / 4, w / 4] if n == 2 else [0.0]
    out = []
    for lx in xs:
        out.append((cm, lx, d / 2 + cm.size[1] / 2 - 0.10, 2))
        out.append((cm, lx, -d / 2 - cm.size[1] / 2 + 0.10, 0))
    return out


def _propose(ftype: str, st: _RoomState, rng: np.random.Generator, P: dict):
    """One candidate group for ``ftype`` in the room, or None when its anchor is absent."""
    spec = P["furniture_types"][ftype]
    model = build_model(ftype, rng, P)
    comps = _companions(model, ftype, rng, P)
    anchor = spec["anchor"]
    w, d, _ = model.size
    rid = st.room.region_id
    cl = P["clearance"]
    parent: Placement | None = None
    if anchor == "wall":
        side = _SIDES[int(rng.integers(4))]
        x, y, k = _wall_position(st, side, w, d, rng)
    elif anchor.startswith(("beside:", "front_of:", "opposite:")):
        how, target = anchor.split(":")
        hosts = [p for p, _, _ in st.placed if p.model.ftype in (target, f"single_{target}")]
        if not hosts:
            return None
        parent = hosts[int(rng.integers(len(hosts)))]
        pw, pd, _ = parent.model.size
        if how == "beside":
            sgn = 1 if rng.random() < 0.5 else -1
            lx = sgn * (pw / 2 + 0.03 + w / 2)
            ly = -pd / 2 + d / 2
            x, y = _local_to_world(parent.k, parent.x, parent.y, lx, ly)
            k = parent.k
        elif how == "front_of":
            gap = _u(rng, spec["gap_m"])
            x, y = _local_to_world(parent.k, parent.x, parent.y, 0.0, pd / 2 + gap + d / 2)
            k = parent.k
        else:  # opposite: back to the wall that the host faces
            k_opp = (parent.k + 2) % 4
            side = {v: s for s, v in _SIDE_K.items()}[k_opp]
            at = parent.x if side in ("south", "north") else parent.y
            x, y, k = _wall_position(st, side, w, d, rng, at=at)
    elif anchor == "middle":
        inn = st.inner
        foot = Rect(-w / 2, -d / 2, w / 2, d / 2)
        for cm, lx, ly, _ in comps:
            cw, cd, _ = cm.size
            foot = foot.union(Rect(lx - cw / 2, ly - cd / 2, lx + cw / 2, ly + cd / 2))
        k = int(rng.integers(2))
        gw, gd = (foot.w, foot.h) if k == 0 else (foot.h, foot.w)
        m = cl["middle_m"]
        lo_x, hi_x = inn.x0 + m + gw / 2, inn.x1 - m - gw / 2
        lo_y, hi_y = inn.y0 + m + gd / 2, inn.y1 - m - gd / 2
        if hi_x < lo_x or hi_y < lo_y:
            return None
        x, y = _snap(_u(rng, [lo_x, hi_x]), 0.01), _snap(_u(rng, [lo_y, hi_y]), 0.01)
    else:
        raise ConfigError(describe("unknown anchor", file=PARAMS_PATH, field=f"furniture_types.{ftype}.anchor",
                                   found=anchor))
    group = _group(model, _r(x), _r(y), k, rid, comps)
    return group, anchor, parent


def _fits(st: _RoomState, group: list[Placement], anchor: str, parent: Placement | None, P: dict) -> tuple[Rect, Rect] | None:
    cl = P["clearance"]
    fp = group[0].footprint
    for p in group[1:]:
        fp = fp.union(p.footprint)
    if anchor == "middle" or anchor.startswith("front_of"):
        clear = fp.expand(cl["middle_m"])
    else:
        clear = _clearance(fp, group[0].k, cl["front_m"])
    if not st.inner.contains(fp) or not st.inner.contains(clear):
        return None
    if any(fp.intersects(z) for z in st.keepouts):
        return None
    for p, ofp, ocl in st.placed:
        related = parent is not None and p is parent
        if fp.intersects(ofp):
            return None
        if fp.intersects(ocl) and not related:
            return None
        if clear.intersects(ofp) and not related:
            return None
    covered = sum(ofp.area for _, ofp, _ in st.placed) + fp.area
    if covered > cl["max_cover_fraction"] * st.inner.area:
        return None
    return fp, clear


def _nav_ok(st: _RoomState, extra: list[Rect], access: list[Rect], P: dict) -> bool:
    """Room-local check: door cells connected, >= 1 m^2 reachable, every access zone reachable.

    ``access`` holds, per receptacle-bearing piece, its clearance zone (front strip or ring)
    grown by ``agent.access_margin_m``: at least ``agent.min_access_m2`` of it must be on
    the room's main island, so the agent can stand in front of each piece, not only near it.
    """
    g = P["grid_m"]
    ag = P["agent"]
    free, origin = _room_grid(st, [fp for _, fp, _ in st.placed] + extra, g)
    ok = ndimage.distance_transform_edt(free) * g > ag["radius_m"] + ag["nav_slack_m"]
    lab, _ = ndimage.label(ok, structure=np.ones((3, 3)))
    ids = set()
    for cx, cy in st.door_cells:
        i, j = int((cy - origin[1]) / g), int((cx - origin[0]) / g)
        if not (0 <= i < lab.shape[0] and 0 <= j < lab.shape[1]) or lab[i, j] == 0:
            return False
        ids.add(int(lab[i, j]))
    if len(ids) != 1:
        return False
    main = lab == ids.pop()
    if main.sum() * g * g < ag["min_room_reachable_m2"]:
        return False
    ii, jj = np.nonzero(main)
    xs, ys = origin[0] + (jj + 0.5) * g, origin[1] + (ii + 0.5) * g
    need = ag["min_access_m2"] / (g * g)
    return all(int((zone.distance_to(xs, ys) <= 0.0).sum()) >= need for zone in access)


def _room_grid(st: _RoomState, footprints: list[Rect], g: float):
    inn = st.inner
    nx, ny = int(round(inn.w / g)), int(round(inn.h / g))
    free = np.ones((ny + 2, nx + 2), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False  # the walls
    origin = (inn.x0 - g, inn.y0 - g)
    for fp in footprints:
        j0, j1 = int(np.floor((fp.x0 - origin[0]) / g)), int(np.ceil((fp.x1 - origin[0]) / g))
        i0, i1 = int(np.floor((fp.y0 - origin[1]) / g)), int(np.ceil((fp.y1 - origin[1]) / g))
        free[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)] = False
    return free, origin


def _furnish(room: Room, st: _RoomState, program: list[str], rng: np.random.Generator, P: dict) -> None:
    table = P["room_furniture"][room.kind]
    items: list[tuple[str, bool]] = [(t, True) for t in table["required"]]
    if room.kind == "bedroom" and rng.random() < table.get("single_bed_p", 0.0):
        items = [("single_bed" if t == "bed" else t, req) for t, req in items]
    if "dining_room" not in program and "dining_if_no_dining_room_p" in table:
        # the house has no dining room: the kitchen or the living room takes the table
        host = "kitchen" if "kitchen" in program else "living_room"
        if room.kind == host and rng.random() < table["dining_if_no_dining_room_p"]:
            items.append(("dining_table", False))
    for t, p in table["optional"]:
        if rng.random() < p:
            items.append((t, False))
    attempts = P["clearance"]["placement_attempts"]
    for ftype, required in items:
        for _ in range(attempts):
            prop = _propose(ftype, st, rng, P)
            if prop is None:
                if required:  # e.g. this table model and its chairs leave no middle: draw another
                    continue
                break
            group, anchor, parent = prop
            fit = _fits(st, group, anchor, parent, P)
            if fit is None:
                continue
            fp, clear = fit
            grow = P["agent"]["access_margin_m"]
            access = [clear.expand(grow)] if any(p.model.supports or p.model.interiors for p in group) else []
            access += [c.expand(grow) for pl, _, c in st.placed if (pl.model.supports or pl.model.interiors) and c.area > 0]
            if not _nav_ok(st, [p.footprint for p in group], access, P):
                continue
            for i, p in enumerate(group):
                st.placed.append((p, p.footprint if i else fp, clear if i == 0 else Rect(0, 0, 0, 0)))
            break
        else:
            if required:
                raise _Retry(f"{room.region_id}: cannot place required {ftype}")


# --------------------------------------------------------------------------- house
def generate_house(house_id: str, seed: int, program: str, params: dict | None = None) -> HouseSpec:
    """A house for (house id, seed, program); deterministic, resampled on hard failures.

    Parameters
    ----------
    house_id : str
        Scene id, e.g. ``"evo-house-000"``; keys the random streams together with ``seed``.
    seed : int
        Root seed (the catalog derives it with :func:`evoworld_build.seeding.derive_int`).
    program : str
        Key of ``programs`` in the parameter file (the room list).
    params : dict, optional
        Generator parameters; default ``manifests/houses/house_params.json``.

    Raises
    ------
    GenerationError
        When no attempt within ``clearance.house_attempts`` satisfies every constraint.
    """
    P = params or load_params()
    if program not in P["programs"]:
        raise ConfigError(describe("unknown house program", file=PARAMS_PATH, field="programs",
                                   expected=sorted(P["programs"]), found=program))
    rooms_list = list(P["programs"][program])
    failures: dict[str, int] = {}
    for attempt in range(P["clearance"]["house_attempts"]):
        try:
            return _attempt(house_id, seed, program, rooms_list, attempt, P)
        except _Retry as exc:
            key = str(exc).split(":")[0] if ":" in str(exc) else str(exc)
            failures[key] = failures.get(key, 0) + 1
    msg = describe(f"could not generate house {house_id} (seed {seed}, program {program})",
                   found=dict(sorted(failures.items())), fix="use another seed or relax house_params.json")
    raise GenerationError(msg)


def _attempt(house_id: str, seed: int, program: str, rooms_list: list[str], attempt: int, P: dict) -> HouseSpec:
    def stream(*keys):
        return seeding.rng(seed, "procgen", house_id, attempt, *keys)

    rooms = _layout(rooms_list, stream("floorplan"), P)
    walls = wall_segments(rooms)
    doors = _choose_doors(rooms, walls, stream("doors"), P)
    height = _snap(_u(stream("height"), P["wall"]["height_m"]), 0.05)
    placements: list[Placement] = []
    states = {}
    for room in rooms:
        inner = _inner_rect(room, walls, P)
        zones, cells = _door_zones(room, inner, [d for d in doors if d.kind != "entrance"], P)
        st = _RoomState(room, inner, zones, cells)
        _furnish(room, st, rooms_list, stream("furniture", room.region_id), P)
        states[room.region_id] = st
        placements.extend(p for p, _, _ in st.placed)
    spec = HouseSpec(house_id, seed, program, height, rooms, walls, doors, placements,
                     params_hash(P), attempt)
    spec.nav_report = house_nav_report(spec, P)
    bad = [rid for rid, rep in spec.nav_report["rooms"].items() if not rep["connected"]]
    if bad:
        raise _Retry(f"rooms not reachable from the main island: {bad}")
    return spec


def house_nav_report(spec: HouseSpec, P: dict) -> dict:
    """Whole-house raster check: walls with openings + furniture, eroded by radius + slack.

    Returns per room the reachable area (m^2) on the largest island and whether the room's
    door cells lie on it; grid 0.05 m, the same rule the generator enforces.
    """
    g = P["grid_m"]
    ag = P["agent"]
    occ, origin = _house_occupancy(spec, P)
    ok = ndimage.distance_transform_edt(~occ) * g > ag["radius_m"] + ag["nav_slack_m"]
    lab, n = ndimage.label(ok, structure=np.ones((3, 3)))
    if n == 0:
        raise _Retry("no navigable floor")
    sizes = np.bincount(lab.ravel())[1:]
    main = lab == (int(np.argmax(sizes)) + 1)
    rooms = {}
    ny, nx = occ.shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    cx, cy = origin[0] + (xx + 0.5) * g, origin[1] + (yy + 0.5) * g
    for room in spec.rooms:
        r = room.rect
        inside = (cx > r.x0) & (cx < r.x1) & (cy > r.y0) & (cy < r.y1)
        area = float((inside & main).sum() * g * g)
        rooms[room.region_id] = {"reachable_m2": round(area, 2), "area_m2": round(r.area, 2),
                                 "connected": area >= ag["min_room_reachable_m2"]}
    return {"grid_m": g, "erosion_m": ag["radius_m"] + ag["nav_slack_m"],
            "main_island_m2": round(float(main.sum() * g * g), 2), "rooms": rooms}


def _house_occupancy(spec: HouseSpec, P: dict) -> tuple[np.ndarray, tuple[float, float]]:
    g = P["grid_m"]
    xs = [r.rect.x0 for r in spec.rooms] + [r.rect.x1 for r in spec.rooms]
    ys = [r.rect.y0 for r in spec.rooms] + [r.rect.y1 for r in spec.rooms]
    origin = (min(xs) - 0.5, min(ys) - 0.5)
    nx, ny = int(np.ceil((max(xs) + 0.5 - origin[0]) / g)), int(np.ceil((max(ys) + 0.5 - origin[1]) / g))
    occ = np.ones((ny, nx), dtype=bool)

    def fill(rect: Rect, value: bool) -> None:
        j0, j1 = int(np.floor((rect.x0 - origin[0]) / g + 1e-6)), int(np.ceil((rect.x1 - origin[0]) / g - 1e-6))
        i0, i1 = int(np.floor((rect.y0 - origin[1]) / g + 1e-6)), int(np.ceil((rect.y1 - origin[1]) / g - 1e-6))
        occ[max(i0, 0):i1, max(j0, 0):j1] = value

    for room in spec.rooms:
        fill(room.rect, False)
    for box in wall_boxes(spec, P):
        (x0, y0, z0), (x1, y1, z1) = box
        if z0 < 0.88:  # the agent's height band; lintels above doors do not block
            fill(Rect(x0, y0, x1, y1), True)
    for p in spec.placements:
        fill(p.footprint, True)
    return occ, origin


def wall_boxes(spec: HouseSpec, P: dict) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """Wall solids as (min, max) corners in world metres, door openings cut out (lintels kept)."""
    wp = P["wall"]
    H = spec.wall_height
    out = []
    for s in spec.walls:
        t = wp["exterior_thickness_m"] if s.exterior else wp["interior_thickness_m"]
        ext = wp["exterior_thickness_m"] / 2  # close the corners
        openings = sorted((d.t - d.width / 2, d.t + d.width / 2, d.height) for d in spec.doors
                          if d.segment == s and d.kind != "entrance")
        cursor = s.a0 - ext
        pieces = []
        for a, b, dh in openings:
            pieces.append((cursor, a, 0.0, H))
            pieces.append((a, b, dh, H))
            cursor = b
        pieces.append((cursor, s.a1 + ext, 0.0, H))
        for a, b, z0, z1 in pieces:
            if b - a <= 1e-6 or z1 - z0 <= 1e-6:
                continue
            if s.axis == "h":
                out.append(((a, s.c - t / 2, z0), (b, s.c + t / 2, z1)))
            else:
                out.append(((s.c - t / 2, a, z0), (s.c + t / 2, b, z1)))
    return out


# --------------------------------------------------------------------------- writing
def _glb(named_meshes: list[tuple[str, trimesh.Trimesh]]) -> bytes:
    """A GLB with one mesh per entry (in order), vertices converted to habitat's Y-up frame."""
    sc = trimesh.Scene()
    for name, mesh in named_meshes:
        m = mesh.copy()
        m.apply_transform(WORLD_TO_HABITAT)
        sc.add_geometry(m, geom_name=name, node_name=name)
    return sc.export(file_type="glb")


def _boxes_mesh(boxes) -> trimesh.Trimesh:
    parts = []
    for (x0, y0, z0), (x1, y1, z1) in boxes:
        parts.append(trimesh.creation.box(extents=(x1 - x0, y1 - y0, z1 - z0),
                                          transform=trimesh.transformations.translation_matrix(
                                              ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2))))
    return trimesh.util.concatenate(parts)


def _quad(x0, y0, x1, y1, z) -> trimesh.Trimesh:
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=float)
    return trimesh.Trimesh(vertices=v, faces=np.array([[0, 1, 2], [0, 2, 3]]), process=False)


def stage_meshes(spec: HouseSpec, P: dict) -> list[tuple[str, trimesh.Trimesh]]:
    """Floor, walls and ceiling of the house in world frame (floor top at z = 0)."""
    slab = P["wall"]["slab_thickness_m"]
    H = spec.wall_height
    floor = [((r.rect.x0, r.rect.y0, -slab), (r.rect.x1, r.rect.y1, 0.0)) for r in spec.rooms]
    ceil = [((r.rect.x0, r.rect.y0, H), (r.rect.x1, r.rect.y1, H + slab)) for r in spec.rooms]
    return [("floor", _boxes_mesh(floor)), ("walls", _boxes_mesh(wall_boxes(spec, P))),
            ("ceiling", _boxes_mesh(ceil))]


def _f(v: float) -> float:
    return round(float(v), 5)


def lexicon_classes(P: dict) -> list[dict]:
    """Lexicon classes: furniture categories, sorted, ids from 1."""
    cats = sorted({t["category"] for t in P["furniture_types"].values()})
    return [{"name": c, "id": i + 1} for i, c in enumerate(cats)]


def write_house(spec: HouseSpec, out_root: Path, params: dict | None = None) -> Path:
    """Write ``spec`` as a habitat scene dataset under ``out_root/<house_id>/``.

    Returns
    -------
    Path
        The ``<house_id>.scene_dataset_config.json`` to pass to :func:`hssd.load_scene`
        with scene id ``spec.house_id``.
    """
    P = params or load_params()
    root = Path(out_root) / spec.house_id
    hid = spec.house_id
    lex = lexicon_classes(P)
    sem_id = {c["name"]: c["id"] for c in lex}
    max_h = P["receptacle"]["max_height_m"]
    files: dict[str, bytes] = {}

    def put_json(rel: str, doc: Any) -> None:
        files[rel] = canonical_json(doc).encode()

    put_json(f"{hid}.scene_dataset_config.json", {
        "stages": {"paths": {".json": ["stages"]}},
        "objects": {"paths": {".json": ["objects/*"]}},
        "scene_instances": {"default_attributes": {"default_lighting": "",
                                                   "semantic_scene_instance": "%%CONFIG_NAME_AS_ASSET_FILENAME%%.semantic_config.json"},
                            "paths": {".json": ["scenes"]}},
        "semantic_scene_descriptor_instances": {
            "default_attributes": {"semantic_descriptor_filename": f"../{DATASET_NAME}_semantic_lexicon.json"},
            "paths": {".json": ["semantics/scenes/*"]}},
    })
    files[f"stages/{hid}.glb"] = _glb(stage_meshes(spec, P))
    put_json(f"stages/{hid}.stage_config.json", {"render_asset": f"{hid}.glb", "up": [0, 1, 0], "front": [0, 0, -1],
                                                  "margin": 0.01, "friction_coefficient": 0.8,
                                                  "restitution_coefficient": 0.0})
    filt: dict[str, list[str]] = {"active": [], "manually_filtered": [], "access_filtered": [],
                                  "stability_filtered": [], "height_filtered": [], "within_set": []}
    instances = []
    counts: dict[str, int] = {}
    written: set[str] = set()
    for pl in spec.placements:
        m = pl.model
        tmpl = m.template
        handle = f"{tmpl}_:{counts.get(tmpl, 0):04d}"
        counts[tmpl] = counts.get(tmpl, 0) + 1
        if tmpl not in written:
            written.add(tmpl)
            _put_template(files, put_json, m, sem_id[m.category], P)
        c, s = math.cos(pl.yaw / 2), math.sin(pl.yaw / 2)
        instances.append({"template_name": tmpl, "translation": [_f(pl.x), 0.0, _f(-pl.y)],
                          "rotation": [_f(c), 0.0, _f(s), 0.0], "non_uniform_scale": [1.0, 1.0, 1.0],
                          "motion_type": "static"})
        for i, sup in enumerate(m.supports):
            uname = f"{handle}|receptacle_mesh_{tmpl}.{i:04d}"
            filt["height_filtered" if sup[4] > max_h else "active"].append(uname)
        for lbl, cen, half in m.interiors:
            uname = f"{handle}|receptacle_aabb_{lbl}"
            if cen[2] - half[2] > max_h:
                filt["height_filtered"].append(uname)
            else:
                filt["active"].append(uname)
                filt["within_set"].append(uname)
    put_json(f"scene_filter_files/{hid}.rec_filter.json", {
        **{k: sorted(v) for k, v in filt.items()}, "access_threshold": -1, "stability threshold": -1,
        "max_height": max_h, "min_height": 0})
    put_json(f"scenes/{hid}.scene_instance.json", {
        "stage_instance": {"template_name": f"stages/{hid}"},
        "translation_origin": "asset_local", "default_lighting": "", "navmesh_instance": "",
        "object_instances": instances,
        "user_defined": {"scene_filter_file": f"scene_filter_files/{hid}.rec_filter.json",
                         "evoworld": _generator_record(spec)},
    })
    put_json(f"semantics/scenes/{hid}.semantic_config.json", {"region_annotations": [
        {"name": r.region_id, "label": P["rooms"][r.kind]["label"],
         "poly_loop": [[_f(x), 0.0, _f(-y)] for x, y in ((r.rect.x0, r.rect.y0), (r.rect.x1, r.rect.y0),
                                                          (r.rect.x1, r.rect.y1), (r.rect.x0, r.rect.y1))],
         "floor_height": 0.0, "extrusion_height": _f(spec.wall_height),
         "min_bounds": [_f(r.rect.x0), 0.0, _f(-r.rect.y1)], "max_bounds": [_f(r.rect.x1), _f(spec.wall_height), _f(-r.rect.y0)]}
        for r in spec.rooms]})
    put_json(f"semantics/{DATASET_NAME}_semantic_lexicon.json", {"classes": lex})
    for rel in sorted(files):
        path = root / rel
        if not path.exists() or path.read_bytes() != files[rel]:
            atomic_write_bytes(path, files[rel])
    atomic_write_text(root / "MANIFEST.sha256", "".join(
        f"{hashlib.sha256(files[rel]).hexdigest()}  {rel}\n" for rel in sorted(files)))
    return root / f"{hid}.scene_dataset_config.json"


def _put_template(files: dict, put_json, m: FurnitureModel, semantic_id: int, P: dict) -> None:
    tmpl = m.template
    folder = f"objects/{tmpl[0]}"
    body = _glb([("body", model_mesh(m))])
    files[f"{folder}/{tmpl}.glb"] = body
    files[f"{folder}/{tmpl}.collider.glb"] = body  # boxes are their own convex-ish collider
    user: dict[str, Any] = {}
    if m.supports:
        files[f"{folder}/{tmpl}.filteredSupportSurface.glb"] = _glb(
            [(f"surface_{i:04d}", _quad(*s)) for i, s in enumerate(m.supports)])
        user[f"receptacle_mesh_{tmpl}"] = {"name": f"receptacle_mesh_{tmpl}", "position": [0, 0, 0],
                                           "rotation": [1, 0, 0, 0], "scale": [1, 1, 1], "up": [0, 1, 0],
                                           "mesh_filepath": f"{tmpl}.filteredSupportSurface.glb"}
    for lbl, cen, half in m.interiors:
        # local Z-up (x, y, z) -> habitat asset (x, z, -y); half extents swap the same way
        user[f"receptacle_aabb_{lbl}"] = {"name": f"receptacle_aabb_{lbl}",
                                          "position": [_f(cen[0]), _f(cen[2]), _f(-cen[1])],
                                          "scale": [_f(half[0]), _f(half[2]), _f(half[1])], "up": [0, 1, 0]}
    doc = {"render_asset": f"{tmpl}.glb", "collision_asset": f"{tmpl}.collider.glb", "up": [0, 1, 0],
           "front": [0, 0, -1], "semantic_id": semantic_id}
    if user:
        doc["user_defined"] = user
    put_json(f"{folder}/{tmpl}.object_config.json", doc)


def _generator_record(spec: HouseSpec) -> dict:
    """What the house was made from, plus doors and the nav check (read back by the reader)."""
    return {
        "generator": load_params()["generator_version"], "house_id": spec.house_id, "seed": spec.seed,
        "program": spec.program, "params_hash": spec.params_hash, "attempt": spec.attempt,
        "wall_height_m": _f(spec.wall_height),
        "doors": [{"door_id": d.door_id, "region_a": d.region_a, "region_b": d.region_b, "kind": d.kind,
                   "center": [_f(d.center[0]), _f(d.center[1]), 0.0], "width": _f(d.width),
                   "height": _f(d.height), "yaw": _f(math.pi / 2) if d.segment.axis == "h" else 0.0}
                  for d in spec.doors],
        "furniture": [{"ftype": p.model.ftype, "region_id": p.region_id} for p in spec.placements],
        "nav_check": spec.nav_report,
    }
