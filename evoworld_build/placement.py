"""Collision-free placement slots on receptacles (habitat-lab's object sampler, on CPU).

A *slot* is a pose where an object of one *size class* (a box proxy, see
``size_classes`` in the replay manifest) rests stably on a receptacle:

1. Sample a point on the receptacle's placeable triangles (area-weighted) and a yaw.
2. ``snap_down`` (habitat ``sim_utilities.snap_down`` + ``bb_ray_prescreen``): lift it by
   ``translation_up_offset``, cast rays down from the box's centre and four bottom
   corners; every first hit must be the receptacle's parent (the stage for stage
   receptacles) no deeper than ``support_drop_tolerance`` below the surface; the box's
   bottom rests on the highest hit plus ``rest_gap``. Interior slots must fit inside the
   receptacle volume.
3. python-fcl: the box lifted by ``max_collision_depth`` (0.01 m) must touch nothing in
   the scene, i.e. no penetration of the support deeper than 0.01 m and no contact with
   anything else.
4. Within one (receptacle, size class) the kept slots are mutually disjoint (their
   circumscribed discs do not overlap).
5. pybullet settle test: all slots settle at once for ``settle_duration`` (5 s) at
   ``settle_dt`` (1/30 s); proxies collide with the scene but not with each other. A slot
   whose box moved more than ``settle_error_eps`` (0.1 m) is unstable and dropped.
6. Conflicts: every pair of kept slots whose boxes overlap is recorded, so the household
   generator never puts two objects in the same space.

Boxes only rotate about Z, so box overlap is exact with a 2-D separating-axis test on the
footprints plus a z-interval test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import MissingDependencyError, ReplayError
from .scene import Receptacle, Scene
from .tolerances import ReplayParams
from .visibility import SceneRaycaster, sample_triangles

#: Faces count as horizontal (placeable) when |normal . up| >= this (about 25 degrees).
_HORIZONTAL_COS = 0.9


@dataclass
class PlacementStats:
    """Counters reported by the benchmark and the SceneIndex."""

    candidates: int = 0
    collision_checks: int = 0
    collision_seconds: float = 0.0
    settle_bodies: int = 0
    settle_seconds: float = 0.0
    rejected: dict[str, int] = field(default_factory=dict)
    per_receptacle: dict[str, dict[str, int]] = field(default_factory=dict)

    def reject(self, reason: str, n: int = 1) -> None:
        if n:
            self.rejected[reason] = self.rejected.get(reason, 0) + int(n)


def placeable_triangles(rec: Receptacle) -> np.ndarray:
    """(t, 3, 3) world-frame triangles an object can rest on.

    ``support``: the receptacle's horizontal faces. ``interior``: its horizontal bottom
    faces (within 1 cm of its lowest point).
    """
    mesh = rec.mesh
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    if len(tri) == 0:
        return tri.reshape(0, 3, 3)
    up = np.asarray(rec.up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    n = np.asarray(mesh.face_normals, dtype=np.float64)
    horizontal = np.abs(n @ up) >= _HORIZONTAL_COS
    if rec.kind == "interior":
        h = tri.reshape(-1, 3) @ up
        centroid_h = tri.mean(axis=1) @ up
        horizontal &= centroid_h <= h.min() + 0.01
    return tri[horizontal]


def yaw_corners(centre: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(n, 4, 2) footprint corners of boxes with xy ``centre`` (n, 2), ``yaw`` (n,), half extents (2,)."""
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64) * half
    x = local[None, :, 0] * c[:, None] - local[None, :, 1] * s[:, None]
    y = local[None, :, 0] * s[:, None] + local[None, :, 1] * c[:, None]
    return np.stack([x, y], axis=-1) + centre[:, None, :]


def footprints_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(n,) bool: convex quads ``a[i]`` and ``b[i]`` (each (n, 4, 2)) overlap (separating axes).

    ``margin`` > 0 counts quads closer than ``margin`` as overlapping.
    """
    out = np.ones(len(a), dtype=bool)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=1) - poly
        axes = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
        axes /= np.maximum(np.linalg.norm(axes, axis=-1, keepdims=True), 1e-12)
        for k in range(4):
            ax = axes[:, k, :]
            pa = np.einsum("nij,nj->ni", a, ax)
            pb = np.einsum("nij,nj->ni", b, ax)
            out &= (pa.max(axis=1) + margin > pb.min(axis=1)) & (pb.max(axis=1) + margin > pa.min(axis=1))
    return out


def _fcl():
    try:
        import fcl
    except ImportError as exc:  # pragma: no cover - python-fcl is a core dependency
        msg = "python-fcl is required for placement collision checks (pip install python-fcl)"
        raise MissingDependencyError(msg) from exc
    return fcl


class CollisionWorld:
    """python-fcl broad phase over the scene parts of a :class:`SceneRaycaster`."""

    def __init__(self, rc: SceneRaycaster) -> None:
        fcl = _fcl()
        self._fcl = fcl
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self._objects = []
        for g in range(len(rc.names)):
            faces = rc.faces[rc.face_part == g]
            used, inv = np.unique(faces, return_inverse=True)
            bvh = fcl.BVHModel()
            bvh.beginModel(len(used), len(faces))
            bvh.addSubModel(rc.vertices[used].astype(np.float64), inv.reshape(-1, 3).astype(np.int64))
            bvh.endModel()
            obj = fcl.CollisionObject(bvh, fcl.Transform())
            self._objects.append(obj)
        self.manager.registerObjects(self._objects)
        self.manager.setup()
        self.checks = 0
        self.seconds = 0.0

    def box_collides(self, centre: np.ndarray, yaw: float, extents: np.ndarray) -> bool:
        """Whether a Z-rotated box (full ``extents``) centred at ``centre`` touches any part."""
        import time

        fcl = self._fcl
        t0 = time.perf_counter()
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        obj = fcl.CollisionObject(fcl.Box(*(float(e) for e in extents)), fcl.Transform(rot, np.asarray(centre, float)))
        data = fcl.CollisionData(request=fcl.CollisionRequest())
        self.manager.collide(obj, data, fcl.defaultCollisionCallback)
        self.checks += 1
        self.seconds += time.perf_counter() - t0
        return bool(data.result.is_collision)


def _support_parts(rec: Receptacle, part_index: dict[str, int]) -> set[int]:
    """Parts an object on ``rec`` may rest on: its parent furniture, or the stage."""
    if rec.parent_id is not None and rec.parent_id in part_index:
        return {part_index[rec.parent_id]}
    return {part_index["stage"]}


def _inside_interior(rec: Receptacle, corners_xy: np.ndarray, z0: np.ndarray, z1: np.ndarray) -> np.ndarray:
    """(n,) bool: the boxes (footprints (n, 4, 2), bottom z0, top z1) lie within the interior's convex hull."""
    n = len(corners_xy)
    inset = corners_xy + 1e-3 * np.sign(corners_xy.mean(axis=1, keepdims=True) - corners_xy)
    # The box may rest up to the drop tolerance below the volume's bottom face (HSSD-style
    # interiors start just above the compartment floor): test from the bottom face up.
    floor = float(rec.mesh.bounds[0, 2])
    zb = np.maximum(z0, floor) + 1e-3
    pts = np.concatenate([np.concatenate([inset, np.repeat(z[:, None, None], 4, axis=1)], axis=2)
                          for z in (zb, z1 - 1e-3)], axis=1).reshape(-1, 3)
    # Interiors are compartments (boxes); test against the convex hull's half-spaces.
    hull = rec.mesh.convex_hull
    normals = np.asarray(hull.face_normals)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles)[:, 0])
    inside = (pts @ normals.T <= offsets + 1e-9).all(axis=1)
    return inside.reshape(n, 8).all(axis=1)


def candidate_slots(rec: Receptacle, size_class: str, extents: np.ndarray, rc: SceneRaycaster,
                    world: CollisionWorld, params: ReplayParams, rng: np.random.Generator,
                    stats: PlacementStats) -> list[dict]:
    """Up to ``slots_per_class`` disjoint, collision-free slots of one class on one receptacle.

    Returns dicts with ``x, y, z`` (bottom centre, metres), ``yaw`` (radians), ``extents``.
    The settle test is run later for all slots of the scene at once (:func:`settle`).
    """
    tri = placeable_triangles(rec)
    want = params.slots_per_class
    n = params.max_placement_attempts * want
    if len(tri) == 0:
        stats.reject("no_placeable_surface")
        return []
    pts, _ = sample_triangles(tri, n, rng)
    yaw = rng.random(n) * 2 * math.pi
    stats.candidates += n
    half = np.asarray(extents[:2], dtype=np.float64) / 2
    corners = yaw_corners(pts[:, :2], yaw, half)  # (n, 4, 2)
    probe_xy = np.concatenate([pts[:, None, :2], corners * 0.999 + pts[:, None, :2] * 0.001], axis=1)  # (n, 5, 2)
    top = float(rec.mesh.bounds[1, 2])
    start_z = pts[:, 2] + params.translation_up_offset_m
    if rec.kind == "interior":
        start_z = np.minimum(start_z, top - 1e-3)
    length = params.translation_up_offset_m + params.support_drop_tolerance_m + 0.5
    origins = np.column_stack([probe_xy.reshape(-1, 2), np.repeat(start_z, 5)])
    dirs = np.tile([0.0, 0.0, -length], (len(origins), 1))
    hit = rc.cast(origins, dirs)
    hz = (origins[:, 2] - hit["t"] * length).reshape(n, 5)
    part = hit["part"].reshape(n, 5)
    support = np.isin(part, list(_support_parts(rec, rc.part_index())))
    on_support = support.all(axis=1) & (hz.min(axis=1) >= pts[:, 2] - params.support_drop_tolerance_m)
    stats.reject("prescreen_not_over_support", int((~on_support).sum()))
    bottom = hz.max(axis=1) + params.rest_gap_m
    ok = on_support & np.isfinite(bottom)
    if rec.kind == "interior":
        fits = np.zeros(n, dtype=bool)
        fits[ok] = _inside_interior(rec, corners[ok], bottom[ok], bottom[ok] + extents[2])
        stats.reject("outside_interior", int((ok & ~fits).sum()))
        ok &= fits
    kept: list[int] = []
    for i in np.flatnonzero(ok):
        if len(kept) >= want:
            break
        if kept:
            # Slots of one class keep their circumscribed discs apart: disjoint whatever the
            # yaws, and one vectorised distance test instead of a box-box test per pair.
            k = np.asarray(kept)
            dist = np.hypot(pts[k, 0] - pts[i, 0], pts[k, 1] - pts[i, 1])
            clash = (dist < 2 * float(np.hypot(*half))) & (np.abs(bottom[k] - bottom[i]) < extents[2])
            if clash.any():
                stats.reject("overlaps_kept_slot")
                continue
        centre = np.array([pts[i, 0], pts[i, 1], bottom[i] + extents[2] / 2 + params.max_collision_depth_m])
        if world.box_collides(centre, float(yaw[i]), extents):
            stats.reject("collision")
            continue
        kept.append(int(i))
    return [{"x": float(pts[i, 0]), "y": float(pts[i, 1]), "z": float(bottom[i]), "yaw": float(yaw[i]),
             "extents": [float(e) for e in extents]} for i in kept]


def settle(rc: SceneRaycaster, slots: list[dict], params: ReplayParams) -> np.ndarray:
    """Settle every slot's box in one pybullet world; returns (n,) displacement in metres.

    Proxies collide with the static scene only (collision filter groups), so slots settle
    independently yet in one simulation. Deterministic: pybullet DIRECT, fixed order. The
    run stops before ``settle_duration`` once no proxy's verdict can change any more
    (see ``settle_stop_margin`` in the manifest; checked every 0.5 s).
    """
    if not slots:
        return np.zeros(0)
    try:
        import pybullet as pb
    except ImportError as exc:  # pragma: no cover - pybullet is a core dependency
        msg = "pybullet is required for the placement settle test (pip install pybullet)"
        raise MissingDependencyError(msg) from exc
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=params.settle_dt_s, numSubSteps=params.settle_substeps,
                                     deterministicOverlappingPairs=1, physicsClientId=cid)
        for g in range(len(rc.names)):
            faces = rc.faces[rc.face_part == g]
            used, inv = np.unique(faces, return_inverse=True)
            shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=rc.vertices[used].astype(np.float64).tolist(),
                                            indices=inv.astype(np.int64).ravel().tolist(),
                                            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid)
            body = pb.createMultiBody(0.0, shape, physicsClientId=cid)
            pb.changeDynamics(body, -1, lateralFriction=params.friction, physicsClientId=cid)
            pb.setCollisionFilterGroupMask(body, -1, 1, 2, physicsClientId=cid)
        bodies, start = [], []
        shapes: dict[tuple[float, ...], int] = {}
        for s in slots:
            ext = tuple(s["extents"])
            if ext not in shapes:
                shapes[ext] = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[e / 2 for e in ext],
                                                      physicsClientId=cid)
            pos = [s["x"], s["y"], s["z"] + ext[2] / 2]
            quat = pb.getQuaternionFromEuler([0.0, 0.0, s["yaw"]])
            body = pb.createMultiBody(params.object_mass_kg, shapes[ext], basePosition=pos, baseOrientation=quat,
                                      physicsClientId=cid)
            pb.changeDynamics(body, -1, lateralFriction=params.friction, physicsClientId=cid)
            pb.setCollisionFilterGroupMask(body, -1, 2, 1, physicsClientId=cid)
            bodies.append(body)
            start.append(pos)
        start_a = np.asarray(start)
        reach = np.array([0.5 * math.sqrt(sum(e * e for e in s["extents"])) for s in slots])
        n_steps = int(round(params.settle_duration_s / params.settle_dt_s))
        check = max(1, int(round(0.5 / params.settle_dt_s)))
        for step in range(1, n_steps + 1):
            pb.stepSimulation(physicsClientId=cid)
            if step % check == 0 and step < n_steps and _all_decided(
                    pb, cid, bodies, start_a, reach, (n_steps - step) * params.settle_dt_s, params):
                break  # no proxy's verdict can change in the rest of the 5 s
        end = np.array([pb.getBasePositionAndOrientation(b, physicsClientId=cid)[0] for b in bodies])
    finally:
        pb.disconnect(cid)
    return np.linalg.norm(end - np.asarray(start), axis=1)


def _all_decided(pb, cid: int, bodies: list[int], start: np.ndarray, reach: np.ndarray, remaining: float,
                 params: ReplayParams) -> bool:
    """Whether every proxy's verdict is fixed: already moved > eps, or cannot reach eps * margin.

    ``reach`` (n,) is each box's half-diagonal: the fastest point of a box moves at most
    |v| + |w| * reach, which bounds its centre's further displacement over ``remaining``.
    """
    eps = params.settle_error_eps_m
    for b, p0, r in zip(bodies, start, reach, strict=True):
        pos, _ = pb.getBasePositionAndOrientation(b, physicsClientId=cid)
        shift = math.dist(pos, p0)
        if shift > eps:
            continue
        lin, ang = pb.getBaseVelocity(b, physicsClientId=cid)
        if shift + (math.hypot(*lin) + math.hypot(*ang) * r) * remaining > eps * params.settle_stop_margin:
            return False
    return True


def conflicts(slots: list[dict]) -> np.ndarray:
    """(k, 2) int pairs (i < j) of slots whose boxes overlap (touching within 1 mm counts)."""
    n = len(slots)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    xy = np.array([[s["x"], s["y"]] for s in slots])
    yaw = np.array([s["yaw"] for s in slots])
    ext = np.array([s["extents"] for s in slots])
    z0 = np.array([s["z"] for s in slots])
    z1 = z0 + ext[:, 2]
    corners = np.concatenate([yaw_corners(xy[i:i + 1], yaw[i:i + 1], ext[i, :2] / 2) for i in range(n)])
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    i, j = np.triu_indices(n, k=1)
    cand = ((lo[i] <= hi[j] + 1e-3) & (lo[j] <= hi[i] + 1e-3)).all(axis=1) & (z0[i] < z1[j]) & (z0[j] < z1[i])
    i, j = i[cand], j[cand]
    hit = footprints_overlap(corners[i], corners[j], margin=1e-3)
    return np.stack([i[hit], j[hit]], axis=1).astype(np.int64)


def place_all(scene: Scene, receptacles: list[Receptacle], rc: SceneRaycaster, params: ReplayParams,
              root_seed: int, stats: PlacementStats) -> tuple[list[dict], list[dict]]:
    """Slots for every receptacle and size class, settled; returns (slots, rejected_slots).

    Each slot dict carries ``receptacle_id, parent_id, region_id, size_class, x, y, z, yaw,
    extents, settle_shift_m``. Rejected slots (unstable) carry a ``reason``.
    """
    import time

    from .seeding import rng as seeded

    world = CollisionWorld(rc)
    slots: list[dict] = []
    for rec in receptacles:
        mine = PlacementStats()
        for name, dims in params.size_classes:
            g = seeded(root_seed, "replay", scene.scene_id, "placement", rec.receptacle_id, name)
            found = candidate_slots(rec, name, np.asarray(dims), rc, world, params, g, mine)
            for s in found:
                s.update({"receptacle_id": rec.receptacle_id, "parent_id": rec.parent_id,
                          "region_id": rec.region_id, "size_class": name})
            slots.extend(found)
        stats.candidates += mine.candidates
        for k, v in mine.rejected.items():
            stats.reject(k, v)
        stats.per_receptacle[rec.receptacle_id] = dict(sorted(mine.rejected.items()))
    stats.collision_checks = world.checks
    stats.collision_seconds = world.seconds
    t0 = time.perf_counter()
    shift = settle(rc, slots, params)
    stats.settle_seconds = time.perf_counter() - t0
    stats.settle_bodies = len(slots)
    if not np.isfinite(shift).all():
        msg = "pybullet returned a non-finite pose while settling placement slots"
        raise ReplayError(msg)
    kept, rejected = [], []
    for s, d in zip(slots, shift, strict=True):
        s["settle_shift_m"] = float(d)
        if d > params.settle_error_eps_m:
            rejected.append({**s, "reason": "unstable_in_settle"})
            per = stats.per_receptacle[s["receptacle_id"]]
            per["unstable_in_settle"] = per.get("unstable_in_settle", 0) + 1
        else:
            kept.append(s)
    stats.reject("unstable_in_settle", len(rejected))
    return kept, rejected
