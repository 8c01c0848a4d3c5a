"""Placement slots: collision-free, resting on their support, disjoint per class, conflicts, settle."""

from __future__ import annotations

import math

import fcl
import numpy as np
import pytest

from evoworld_build import placement, replay, tolerances
from evoworld_build.scene import Furniture, Scene
from tests.replay_fixtures import box, two_room_house


def _house_with_vase() -> Scene:
    """The test house with a 0.2 m vase standing in the middle of the table top."""
    h = two_room_house()
    vase = Furniture("vase_:0000", "vase", "vase", np.eye(4), box((1.9, 1.9, 0.75), (2.1, 2.1, 0.95)),
                     region_id="room_w")
    return Scene(h.scene_id, h.regions, (*h.furniture, vase), h.receptacles, h.static_mesh, h.doors)


@pytest.fixture(scope="module")
def index():
    return replay.prepare(_house_with_vase())


def _fcl_parts(rc):
    objs = []
    for g, name in enumerate(rc.names):
        faces = rc.faces[rc.face_part == g]
        bvh = fcl.BVHModel()
        bvh.beginModel(len(rc.vertices), len(faces))
        bvh.addSubModel(rc.vertices.astype(np.float64), faces.astype(np.int64))
        bvh.endModel()
        objs.append((name, fcl.CollisionObject(bvh, fcl.Transform())))
    return objs


def _box_obj(row, lift):
    c, s = math.cos(row.yaw), math.sin(row.yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    centre = np.array([row.x, row.y, row.z + row.ext_z / 2 + lift])
    return fcl.CollisionObject(fcl.Box(row.ext_x, row.ext_y, row.ext_z), fcl.Transform(rot, centre))


def test_slots_collide_with_nothing(index):
    """Every slot, checked pairwise against every scene part with a fresh fcl setup."""
    p = index.params
    parts = _fcl_parts(index.raycaster)
    assert len(index.slots) > 20
    for row in index.slots.itertuples():
        obj = _box_obj(row, p.max_collision_depth_m)
        for name, part in parts:
            res = fcl.CollisionResult()
            assert fcl.collide(obj, part, fcl.CollisionRequest(), res) == 0, (row.slot_id, name)


def test_slots_rest_on_their_parent(index):
    """A ray down from each slot's centre hits its parent within the rest gap (no hovering, no sinking)."""
    rc = index.raycaster
    parts = rc.part_index()
    origins = np.column_stack([index.slots.x, index.slots.y, index.slots.z + 0.05])
    hit = rc.cast(origins, np.tile([0.0, 0.0, -1.0], (len(origins), 1)))
    drop = hit["t"] - 0.05
    assert (np.abs(drop) <= index.params.rest_gap_m + 1e-4).all()
    expect = [parts[pid] for pid in index.slots.parent_id]
    assert np.array_equal(hit["part"], expect)


def test_vase_blocks_slots(index):
    """The vase's footprint holds no slot, and slots near it were rejected for collision."""
    tbl = index.slots[index.slots.receptacle_id == "table_:0000|top"]
    assert len(tbl) > 0
    corners = np.concatenate([placement.yaw_corners(np.array([[r.x, r.y]]), np.array([r.yaw]),
                                                    np.array([r.ext_x, r.ext_y]) / 2) for r in tbl.itertuples()])
    vase = np.array([[[1.9, 1.9], [2.1, 1.9], [2.1, 2.1], [1.9, 2.1]]] * len(tbl))
    assert not placement.footprints_overlap(corners, vase).any()
    assert index.counts["placement_rejections"].get("collision", 0) > 0


def test_slots_disjoint_within_class(index):
    conf = set(zip(index.conflicts.slot_a, index.conflicts.slot_b, strict=True))
    key = dict(zip(index.slots.slot_id, zip(index.slots.receptacle_id, index.slots.size_class, strict=True),
                   strict=True))
    assert all(key[a] != key[b] for a, b in conf)


def test_conflicts_match_brute_force(index):
    """Conflict pairs = box pairs that fcl says intersect (exact OBB test)."""
    rows = list(index.slots.itertuples())
    brute = set()
    for i in range(len(rows)):
        for j in range(i + 1, len(rows)):
            a, b = _box_obj(rows[i], 0.0), _box_obj(rows[j], 0.0)
            if fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()):
                brute.add((rows[i].slot_id, rows[j].slot_id))
    got = set(zip(index.conflicts.slot_a, index.conflicts.slot_b, strict=True))
    assert brute <= got  # every real overlap is recorded
    assert len(got - brute) <= max(2, len(brute) // 20)  # extras only from the 1 mm touch margin
    assert len(got) > 0  # different size classes on one table do overlap
    some = next(iter(got))
    assert some[1] in index.conflicting_slots(some[0])


def test_interior_slots_inside_volume(index):
    rec = index.receptacles.set_index("receptacle_id").loc["shelf_:0000|lower"]
    assert rec.status == "kept"
    inner = index.slots[index.slots.receptacle_id == "shelf_:0000|lower"]
    assert len(inner) > 0
    scene = two_room_house()
    lo, hi = scene.receptacle_by_id()["shelf_:0000|lower"].mesh.bounds
    for r in inner.itertuples():
        c = placement.yaw_corners(np.array([[r.x, r.y]]), np.array([r.yaw]), np.array([r.ext_x, r.ext_y]) / 2)[0]
        assert (c >= lo[:2] - 1e-6).all() and (c <= hi[:2] + 1e-6).all()
        assert r.z + r.ext_z <= hi[2] + 1e-6


def test_settle_flags_overhanging_box():
    """A box whose centre hangs past the table edge falls off (> 0.1 m); one in the middle stays."""
    scene = two_room_house()
    params = tolerances.load_params()
    rc = replay.raycaster_for(scene, params)
    ext = [0.16, 0.16, 0.2]
    slots = [{"x": 2.0, "y": 2.2, "z": 0.751, "yaw": 0.3, "extents": ext},
             {"x": 2.66, "y": 2.0, "z": 0.751, "yaw": 0.0, "extents": ext}]  # table edge at x = 2.6
    shift = placement.settle(rc, slots, params)
    assert shift[0] < 0.01
    assert shift[1] > params.settle_error_eps_m


def test_placement_deterministic():
    a = replay.prepare(two_room_house()).slots
    b = replay.prepare(two_room_house()).slots
    assert a.equals(b)
