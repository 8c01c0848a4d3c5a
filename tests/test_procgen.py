"""Procedural houses: determinism, layout, realistic rooms, doors, walls, furniture, receptacles."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from evoworld_build import hssd, procgen, small_objects
from evoworld_build.errors import ConfigError

PARAMS = procgen.load_params()


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    """An 8-room house (hallway, office, dining) written and read back."""
    spec = procgen.generate_house("test-house-8", 11, "8")
    out = tmp_path_factory.mktemp("houses")
    cfg = procgen.write_house(spec, out)
    return spec, cfg, hssd.load_scene(cfg, spec.house_id)


def test_same_seed_gives_byte_identical_files(tmp_path):
    a = procgen.write_house(procgen.generate_house("h", 5, "5-office"), tmp_path / "a").parent
    b = procgen.write_house(procgen.generate_house("h", 5, "5-office"), tmp_path / "b").parent
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys() and len(fa) > 10
    assert all(fa[k] == fb[k] for k in fa)


def test_different_seeds_give_different_houses(tmp_path):
    a = procgen.generate_house("h", 1, "6")
    b = procgen.generate_house("h", 2, "6")
    sig = lambda s: ([(r.region_id, r.rect) for r in s.rooms], [p.model.template for p in s.placements])  # noqa: E731
    assert sig(a) != sig(b)
    fa = _files(procgen.write_house(a, tmp_path / "a").parent)
    fb = _files(procgen.write_house(b, tmp_path / "b").parent)
    assert fa["scenes/h.scene_instance.json"] != fb["scenes/h.scene_instance.json"]


def test_written_layout_follows_hssd_conventions(house):
    spec, cfg, _ = house
    root = cfg.parent
    inst = json.loads((root / "scenes" / f"{spec.house_id}.scene_instance.json").read_text())
    assert inst["translation_origin"] == "asset_local"
    assert inst["stage_instance"]["template_name"] == f"stages/{spec.house_id}"
    for o in inst["object_instances"]:
        assert re.fullmatch(r"[0-9a-f]{40}", o["template_name"])
        assert o["motion_type"] == "static"
        assert np.isclose(np.linalg.norm(o["rotation"]), 1.0, atol=1e-4)  # [w, x, y, z]
        assert o["rotation"][1] == 0.0 and o["rotation"][3] == 0.0  # yaw about habitat Y only
        cfg_path = root / "objects" / o["template_name"][0] / f"{o['template_name']}.object_config.json"
        assert cfg_path.is_file()
    configs = list((root / "objects").rglob("*.object_config.json"))
    with_mesh = [c for c in configs if any(k.startswith("receptacle_mesh_") for k in json.loads(c.read_text()).get("user_defined", {}))]
    assert with_mesh and all(c.with_name(c.name.replace(".object_config.json", ".filteredSupportSurface.glb")).is_file()
                             for c in with_mesh)
    filt = json.loads((root / "scene_filter_files" / f"{spec.house_id}.rec_filter.json").read_text())
    assert set(filt) == {"active", "manually_filtered", "access_filtered", "stability_filtered", "height_filtered",
                         "within_set", "access_threshold", "stability threshold", "max_height", "min_height"}
    lex = json.loads((root / "semantics" / f"{procgen.DATASET_NAME}_semantic_lexicon.json").read_text())
    assert {c["name"] for c in lex["classes"]} >= {"bed", "counter", "fridge", "toilet", "sink", "couch"}


def test_every_receptacle_inside_its_parent_and_a_region(house):
    _, _, sc = house
    assert sc.exclusions == ()
    assert hssd.check_scene(sc) == []
    furn = sc.furniture_by_id()
    for r in sc.receptacles:
        parent = furn[r.parent_id]
        lo, hi = r.bounds
        plo, phi = parent.bounds
        assert np.all(lo[:2] >= plo[:2] - 1e-6) and np.all(hi[:2] <= phi[:2] + 1e-6), r.receptacle_id
        assert plo[2] - 1e-6 <= lo[2] <= phi[2] + 0.02, r.receptacle_id
        assert r.region_id == parent.region_id
        assert len(r.placeable_faces()) >= 2


def test_both_receptacle_kinds_and_filter_statuses(house):
    _, _, sc = house
    kinds = Counter(r.kind for r in sc.receptacles)
    assert kinds["support"] >= 15 and kinds["interior"] >= 5
    for r in sc.receptacles:
        if r.height > PARAMS["receptacle"]["max_height_m"]:
            assert r.status == "height_filtered"
        elif r.kind == "interior":
            assert r.status == "within_set"
        else:
            assert r.status == "active"


def test_rooms_have_realistic_sizes():
    tol = PARAMS["size_tolerance"]
    for program in PARAMS["programs"]:
        for seed in (3, 4):
            spec = procgen.generate_house(f"size-{program}", seed, program)
            kinds = Counter(r.kind for r in spec.rooms)
            assert kinds == Counter(PARAMS["programs"][program])
            assert 3 <= len(spec.rooms) <= 8
            for r in spec.rooms:
                lo, hi = PARAMS["rooms"][r.kind]["area_m2"]
                assert lo * tol["area_low_factor"] <= r.rect.area <= hi * tol["area_high_factor"], (program, r)
                assert min(r.rect.w, r.rect.h) >= PARAMS["rooms"][r.kind]["min_side_m"] - 1e-6
            for a in spec.rooms:  # rooms tile without overlap
                for b in spec.rooms:
                    if a is not b:
                        assert not a.rect.intersects(b.rect)


def test_doors_connect_all_rooms_and_bathroom_has_one_door(house):
    spec, _, sc = house
    rooms = {r.region_id for r in sc.regions}
    edges = [(d.region_a, d.region_b) for d in sc.doors if d.region_b is not None]
    reached, frontier = {"living_room"}, ["living_room"]
    while frontier:
        cur = frontier.pop()
        for a, b in edges:
            for x, y in ((a, b), (b, a)):
                if x == cur and y not in reached:
                    reached.add(y)
                    frontier.append(y)
    assert reached == rooms
    assert sum("bathroom" in e for e in edges) == 1
    assert sum(d.region_b is None for d in sc.doors) == 1  # one (closed) entrance
    for d in spec.doors:
        if d.kind == "door":
            lo, hi = PARAMS["door"]["interior_width_m"]
            assert lo - 1e-6 <= d.width <= hi + 1e-6
    hall = [e for e in edges if "hallway" in e]
    assert all(("hallway" in e) for e in edges if any(x.startswith(("bedroom", "office")) for x in e))
    assert len(hall) >= 4


def _raycaster(mesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def _first_hit(scene, origin, direction):
    import open3d as o3d

    ray = np.array([[*origin, *direction]], np.float32)
    return float(scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])


def test_walls_block_and_door_openings_pass(house):
    spec, _, sc = house
    rc = _raycaster(sc.static_mesh)
    for d in spec.doors:
        s = d.segment
        cx, cy = d.center
        normal = np.array([0.0, 1.0, 0.0]) if s.axis == "h" else np.array([1.0, 0.0, 0.0])
        start = np.array([cx, cy, 1.0]) - 0.5 * normal
        t = _first_hit(rc, start, normal)
        if d.kind == "entrance":
            assert t < 0.6  # the front door is closed
        else:
            assert t > 1.0, d.door_id  # nothing in the opening at 1 m height
            # beside the opening (outside its width) the wall blocks
            along = np.array([1.0, 0.0, 0.0]) if s.axis == "h" else np.array([0.0, 1.0, 0.0])
            for side in (-1, 1):
                p = start + side * (d.width / 2 + 0.08) * along
                if s.a0 + 0.05 < (p[0] if s.axis == "h" else p[1]) < s.a1 - 0.05:
                    assert _first_hit(rc, p, normal) < 0.6
    # floor below and ceiling above every room centre
    for r in sc.regions:
        c = r.polygon.mean(axis=0)
        assert np.isclose(_first_hit(rc, [c[0], c[1], 1.0], [0, 0, -1]), 1.0, atol=1e-3)
        assert np.isclose(_first_hit(rc, [c[0], c[1], 1.0], [0, 0, 1]), spec.wall_height - 1.0, atol=1e-3)


def test_furniture_fits_room_function_and_does_not_overlap(house):
    spec, _, sc = house
    by_room: dict[str, set[str]] = {}
    for p in spec.placements:
        by_room.setdefault(spec.room(p.region_id).kind, set()).add(p.model.ftype)
    assert {"counter", "fridge"} <= by_room["kitchen"]
    assert {"sofa", "tv_stand"} <= by_room["living_room"]
    assert {"toilet", "vanity"} <= by_room["bathroom"]
    assert by_room["bedroom"] & {"bed", "single_bed"}
    assert "desk" in by_room["office"]
    assert "dining_table" in by_room["dining_room"]
    fps = [p.footprint for p in spec.placements]
    boxes = [p.world_boxes() for p in spec.placements]
    for i, a in enumerate(fps):
        assert spec.room(spec.placements[i].region_id).rect.contains(a)
        for j in range(i + 1, len(fps)):
            if not a.intersects(fps[j], tol=0.005):
                continue
            # only a chair tucked under its table/desk may share floor area, and no solids touch
            pair = {spec.placements[i].model.ftype, spec.placements[j].model.ftype}
            assert pair & {"dining_chair", "desk_chair"}, pair
            lo = np.maximum(boxes[i][:, None, 0], boxes[j][None, :, 0])
            hi = np.minimum(boxes[i][:, None, 1], boxes[j][None, :, 1])
            assert not np.any(np.all(hi - lo > 1e-4, axis=-1)), pair
    cats = {f.category for f in sc.furniture}
    assert {"bed", "counter", "fridge", "toilet", "sink", "couch", "table", "shelves"} <= cats


def test_every_catalog_house_has_each_rooms_required_furniture():
    """A required item whose model left no room (a dining table with its chairs) used to end
    the placement loop without the retry: 13 of the 64 houses had a dining room without a table."""
    from evoworld_build import catalog

    missing = []
    for e in catalog.load_catalog():
        if e.source != "procedural":
            continue
        spec = procgen.generate_house(e.scene_id, e.seed, e.program)
        for room in spec.rooms:
            have = {p.model.ftype.removeprefix("single_") for p in spec.placements if p.region_id == room.region_id}
            missing += [(e.scene_id, room.region_id, t) for t in PARAMS["room_furniture"][room.kind]["required"]
                        if t not in have]
    assert missing == []


def test_floor_stays_navigable_for_the_agent(house):
    spec, _, sc = house
    rep = sc.metadata["generator"]["nav_check"]
    assert rep["erosion_m"] == pytest.approx(0.2)
    for rid, r in rep["rooms"].items():
        assert r["connected"] and r["reachable_m2"] >= PARAMS["agent"]["min_room_reachable_m2"], rid


def test_generation_is_fast_enough_for_the_catalog():
    import time

    t = time.perf_counter()
    procgen.generate_house("speed", 1, "8")
    assert time.perf_counter() - t < 5.0  # 'well under a few seconds' (typically ~0.1 s)


def test_unknown_program_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown house program"):
        procgen.generate_house("x", 1, "9-rooms")


def test_small_objects_have_vocabulary_categories_and_real_meshes():
    objs = small_objects.load_small_objects()
    vocab = {ln.split("\t")[0] for ln in small_objects.VOCAB_PATH.read_text().splitlines()[1:] if ln}
    assert len(objs) >= 25 and all(o.category in vocab for o in objs)
    pyb = [o for o in objs if o.source.startswith("pybullet_data:")]
    assert {o.object_id for o in pyb} >= {"mug_pb", "tray_pb", "lego_pb", "jenga_pb"}
    for o in objs:
        lo, hi = o.mesh.bounds
        assert np.isclose(lo[2], 0.0, atol=1e-9) and np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        assert 0.005 < o.extents.max() < 0.35, o.object_id
    mug = next(o for o in objs if o.object_id == "mug_pb")
    assert len(mug.mesh.faces) > 500 and mug.upright  # the real pybullet mug, not a primitive
    classes = {"small": [0.08, 0.08, 0.12], "medium": [0.16, 0.16, 0.2], "large": [0.3, 0.24, 0.3]}
    assert small_objects.size_class(next(o for o in objs if o.object_id == "keys"), classes) == "small"
    assert all(small_objects.size_class(o, classes) is not None for o in objs)


def test_written_support_meshes_keep_the_surface_order(house):
    """receptacle_mesh_<t>.NNNN is the model's NNNN-th support surface after the round trip."""
    spec, _, sc = house
    recs = sc.receptacle_by_id()
    counts: dict[str, int] = {}
    checked = 0
    for p in spec.placements:
        t = p.model.template
        handle = f"{t}_:{counts.get(t, 0):04d}"
        counts[t] = counts.get(t, 0) + 1
        for i, sup in enumerate(p.model.supports):
            r = recs[f"{handle}|receptacle_mesh_{t}.{i:04d}"]
            assert np.isclose(r.height, sup[4], atol=1e-5)
            assert np.isclose(r.mesh.area, (sup[2] - sup[0]) * (sup[3] - sup[1]), rtol=1e-4)
            checked += 1
    assert checked >= 15
