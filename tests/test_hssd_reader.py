"""The habitat/HSSD reader on the real files in ../shared/scenes.

habitat-sim test assets (MIT): geometry checks against the documented facts of
research/scene-format.md sections 8 and 15. HSSD excerpts (CC BY-NC): text-level checks only
(they are read in place, never copied). Bad-input tests copy MIT assets into tmp_path and
break them one way each.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from evoworld_build import hssd
from evoworld_build.errors import SceneError
from evoworld_build.scene import HABITAT_TO_WORLD


@pytest.fixture(scope="module")
def assets(scenes_root: Path) -> Path:
    return scenes_root / "habitat-sim-test-assets" / "test_assets"


@pytest.fixture(scope="module")
def excerpts(scenes_root: Path) -> Path:
    return scenes_root / "hssd-excerpts"


@pytest.fixture(scope="module")
def simple_room(assets):
    return hssd.scene_from_configs("simple_room", stage_config=assets / "scenes" / "simple_room.stage_config.json")


def _top_below(mesh, xy, z_max):
    """Highest upward-facing triangle height under point xy that lies below z_max."""
    tri = mesh.triangles
    up = mesh.face_normals[:, 2] > 0.99
    best = -np.inf
    for t in tri[up]:
        lo, hi = t[:, :2].min(0), t[:, :2].max(0)
        z = t[:, 2].mean()
        if np.all(xy >= lo - 1e-6) and np.all(xy <= hi + 1e-6) and z < z_max:
            best = max(best, z)
    return best


# --------------------------------------------------------------------- habitat-sim test assets
def test_simple_room_z_up_stage_is_reoriented(simple_room):
    lo, hi = simple_room.static_mesh.bounds
    # a 10.5 x 10.8 m slab, Z-up asset: world = asset for this up/front pair
    assert np.isclose(hi[0] - lo[0], 10.53, atol=0.02) and np.isclose(hi[1] - lo[1], 10.85, atol=0.02)
    assert np.isclose(hi[2], 2.1535, atol=1e-3) and lo[2] < 0


def test_simple_room_mesh_receptacle_sits_1_55_cm_above_the_table(simple_room):
    rec = simple_room.receptacle_by_id()["stage|receptacle_mesh_simpleroom_test.0000"]
    assert rec.kind == "support" and rec.source == "mesh" and rec.parent_id is None
    assert np.isclose(rec.height, 1.1675, atol=1e-4)
    centre = rec.bounds.mean(axis=0)[:2]
    table_top = _top_below(simple_room.static_mesh, centre, rec.height)
    assert np.isclose(rec.height - table_top, 0.0155, atol=0.002)
    assert len(rec.placeable_faces()) == 2 and np.allclose(rec.up, [0, 0, 1])


def test_simple_room_aabb_receptacle_uses_half_extents_in_stage_asset_frame(simple_room):
    rec = simple_room.receptacle_by_id()["stage|receptacle_aabb_simpleroom_test"]
    assert rec.kind == "interior" and rec.source == "aabb"
    lo, hi = rec.bounds
    assert np.allclose(lo, [1.3694, -2.3934, 2.2248], atol=1e-3)
    assert np.allclose(hi, [3.3694, -0.3934, 3.0082], atol=1e-3)
    box_top = _top_below(simple_room.static_mesh, rec.bounds.mean(axis=0)[:2], lo[2])
    assert np.isclose(box_top, 2.154, atol=0.002)  # it starts 7 cm above the 2 m box
    assert 0.06 < lo[2] - box_top < 0.08
    assert simple_room.exclusions == ()


def test_chair_both_receptacle_kinds_and_gltf_node_scale(assets):
    cfg = assets / "objects" / "chair.object_config.json"
    sc = hssd.scene_from_configs("chair", objects=[(cfg, {"translation": [0, 0, 0]})])
    chair = sc.furniture[0]
    assert chair.instance_id == "chair_:0000"
    assert np.all(chair.mesh.extents < 1.0)  # vertex data in cm x node scale 0.01
    recs = sc.receptacle_by_id()
    mesh_rec = recs["chair_:0000|receptacle_mesh_chair_test.0000"]
    aabb = recs["chair_:0000|receptacle_aabb_chair_test"]
    assert {r.kind for r in sc.receptacles} == {"support", "interior"}
    assert np.isclose(mesh_rec.height, 0.0092, atol=2e-4)  # seat mesh at local y 0.0092
    assert np.isclose(aabb.height, 0.119772 - 0.11, atol=1e-5)  # half extent 0.11
    assert np.allclose(aabb.mesh.extents, 2 * np.array([0.158802, 0.19, 0.11]), atol=1e-5)
    for r in sc.receptacles:
        lo, hi = r.bounds
        assert np.all(lo[:2] >= chair.bounds[0, :2] - 0.01) and np.all(hi[:2] <= chair.bounds[1, :2] + 0.01)


def test_chair_receptacles_follow_instance_transform_and_scale(assets):
    cfg = assets / "objects" / "chair.object_config.json"
    inst = {"translation": [1.0, 0.5, -2.0], "rotation": [0.7071068, 0, 0.7071068, 0],
            "non_uniform_scale": [1.0, 2.0, 1.0], "motion_type": "DYNAMIC"}
    sc = hssd.scene_from_configs("chair", objects=[(cfg, inst)])
    chair = sc.furniture[0]
    assert chair.motion_type == "dynamic"
    expected_origin = HABITAT_TO_WORLD[:3, :3] @ np.array([1.0, 0.5, -2.0])
    assert np.allclose(chair.transform[:3, 3], expected_origin)
    seat = sc.receptacle_by_id()["chair_:0000|receptacle_mesh_chair_test.0000"]
    assert np.isclose(seat.height, 0.5 + 2 * 0.0092, atol=5e-4)  # y scale 2 doubles the seat height
    aabb = sc.receptacle_by_id()["chair_:0000|receptacle_aabb_chair_test"]
    assert np.isclose(aabb.mesh.extents[2], 2 * 0.22, atol=1e-4)


def test_dataset_globbing_configs_overrides_and_semantics(assets):
    cfg = assets / "dataset_tests" / "dataset_0" / "test_dataset_0.scene_dataset_config.json"
    ds = hssd.load_dataset(cfg)
    assert ds.scene_ids() == ["dataset_test_scene"]
    assert {"glbload_test_stage0", "glbload_test_stage1", "glbload_test_stage2"} <= set(ds.stages)
    mod = ds.stages["modified_test_stage"]
    assert mod.attributes["margin"] == 0.041 and mod.attributes["render_asset"] == "dataset_test_stage.glb"
    assert ds.stages["dataset_test_stage"].attributes["origin"] == [0, 0, 0]  # file beats defaults
    assert ds.objects["new_test_object3"].base_dir.resolve() == cfg.parent.resolve()  # no original_file
    assert ds.objects["dataset_test_object0"].attributes["mass"] == 9
    assert ds.objects["dataset_test_object2"].attributes["inertia"] == [3, 2, 1]  # default_attributes
    sc = hssd.load_scene(cfg, "dataset_test_scene")
    # %%CONFIG_NAME_AS_ASSET_FILENAME%% -> dataset_test_scene.semantic_config.json with 2 regions
    assert [r.name for r in sc.regions] == ["bedroom", "bathroom"]
    assert sc.region_of(np.array([[-15.0, 0.0], [15.0, 0.0], [0.0, 0.0]])) == [
        "test_region_negativeX", "test_region_positiveX", None]
    assert all(r.floor_z == -2.0 and r.height == 4.0 for r in sc.regions)
    # per-instance asset_local overrides the scene-level "com"
    t = sc.furniture_by_id()["dataset_test_object1_:0000"].transform
    assert np.allclose(t[:3, 3], HABITAT_TO_WORLD[:3, :3] @ [0.1, 0.2, 0.3])


def test_com_translation_origin_places_the_render_aabb_centre(assets, tmp_path):
    src = assets / "dataset_tests" / "dataset_0"
    dst = tmp_path / "dataset_0"
    shutil.copytree(src, dst)
    inst_file = dst / "scenes" / "dataset_test_scene.scene_instance.json"
    doc = json.loads(inst_file.read_text())
    for inst in doc["object_instances"]:
        inst.pop("translation_origin")  # fall back to the scene-level "com"
    inst_file.write_text(json.dumps(doc))
    sc = hssd.load_scene(dst / "test_dataset_0.scene_dataset_config.json", "dataset_test_scene")
    obj2 = sc.furniture_by_id()["dataset_test_object2_:0000"]  # no COM in its config
    centre = obj2.bounds.mean(axis=0)
    assert np.allclose(centre, HABITAT_TO_WORLD[:3, :3] @ [0.3, 0.4, 0.5], atol=1e-5)
    obj1 = sc.furniture_by_id()["dataset_test_object1_:0000"]  # COM [0,0,0] given: origin = translation
    assert np.allclose(obj1.transform[:3, 3], HABITAT_TO_WORLD[:3, :3] @ [0.1, 0.2, 0.3])


def _object_with_mesh_receptacle(tmp_path: Path, glb: Path) -> Path:
    shutil.copy(glb, tmp_path / glb.name)
    shutil.copy(glb, tmp_path / "rec.glb")
    cfg = tmp_path / "thing.object_config.json"
    cfg.write_text(json.dumps({"render_asset": glb.name, "user_defined": {"receptacle_mesh_multi": {
        "name": "receptacle_mesh_multi", "position": [0, 0, 0], "scale": [1, 1, 1],
        "mesh_filepath": "rec.glb"}}}))
    return cfg


def test_mesh_receptacle_one_per_submesh_in_gltf_mesh_order(assets, tmp_path):
    import struct

    import trimesh

    glb = assets / "objects" / "5boxes.glb"
    cfg = _object_with_mesh_receptacle(tmp_path, glb)
    sc = hssd.scene_from_configs("boxes", objects=[(cfg, {})], tolerances=_loose())
    names = sorted(r.name for r in sc.receptacles)
    assert names == [f"receptacle_mesh_multi.{i:04d}" for i in range(5)]
    raw = glb.read_bytes()
    n = struct.unpack("<I", raw[12:16])[0]
    gltf = json.loads(raw[20:20 + n])
    mesh_names = [m["name"] for m in gltf["meshes"]]
    scene = trimesh.load(glb, force="scene")
    for i, mname in enumerate(mesh_names):
        node = next(nd for nd in scene.graph.nodes_geometry if scene.graph[nd][1] == mname)
        expected = scene.geometry[mname].copy().apply_transform(scene.graph[node][0])
        expected.apply_transform(HABITAT_TO_WORLD)
        rec = sc.receptacle_by_id()[f"thing_:0000|receptacle_mesh_multi.{i:04d}"]
        assert np.allclose(rec.bounds, expected.bounds, atol=1e-5)


def _loose() -> hssd.ReaderTolerances:
    t = hssd.ReaderTolerances.load()
    return hssd.ReaderTolerances(10.0, 10.0, -1.0, t.placeable_normal_min_dot)


# --------------------------------------------------------------------- HSSD excerpts (text level)
def test_hssd_object_configs_v025_and_pre_v025(excerpts):
    cfg = excerpts / "objects" / "7022b08ca078badcddff8d9fb0b6028f97d107e3.object_config.json"
    entries = hssd.parse_receptacle_entries(hssd.read_json(cfg)["user_defined"], cfg)
    assert [k for k, _ in entries] == ["receptacle_mesh_7022b08ca078badcddff8d9fb0b6028f97d107e3"]
    assert entries[0][1]["mesh_filepath"].endswith(".filteredSupportSurface.glb")
    old = hssd.read_json(excerpts / "objects" / "201606bee197e205567d4e885433cc2928645e19.object_config.v0.2.4-no-receptacle.json")
    assert "user_defined" not in old and old["semantic_id"] == 14
    assert np.allclose(hssd.template_orientation(old, Path("x")), np.eye(3))


def test_hssd_dataset_config_indexes_decomposed_parts_and_reports_missing_paths(excerpts):
    ds = hssd.load_dataset(excerpts / "hssd-hab.scene_dataset_config.json")
    assert "22f3b3efa84b92a078228d7702c188faf141dc40_part_1" in ds.objects
    assert "7022b08ca078badcddff8d9fb0b6028f97d107e3" in ds.objects
    assert ds.stages["stages/102344307"].attributes["margin"] == 0.01
    assert ds.semantic_handles["hssd_ssd_map"].name == "hssd-hab_semantic_lexicon.json"
    missing = {n.item for n in ds.notes if n.reason == "missing"}
    assert "scenes" in missing  # the excerpt ships no loadable scene instances; recorded, not skipped


def _instances_from_excerpt(path: Path) -> list[dict]:
    text = "".join(line for line in path.read_text().splitlines(keepends=True) if not line.startswith("#"))
    dec = json.JSONDecoder()
    out, pos = [], 0
    while (pos := text.find('{"template_name"', pos)) >= 0:
        try:
            obj, end = dec.raw_decode(text, pos)
        except json.JSONDecodeError:
            break  # the truncated last instance
        if "translation" in obj:
            out.append(obj)
        pos = end
    return out


def test_hssd_scene_excerpts_motion_type_case_and_missing_defaults(excerpts):
    folder = excerpts / "scenes-excerpts"
    upper = _instances_from_excerpt(folder / "102817200.scene_instance.EXCERPT.txt")
    lower = _instances_from_excerpt(folder / "102816036.uncluttered.scene_instance.EXCERPT.txt")
    assert {i["motion_type"] for i in upper} == {"STATIC"} and {i["motion_type"] for i in lower} == {"static"}
    f = Path("excerpt")
    assert {hssd._motion_type(i, f, 0) for i in upper + lower} == {"static"}
    assert "rotation" not in lower[0]
    no_scale = [i for i in lower if "non_uniform_scale" not in i]
    assert no_scale, "the excerpt documents instances without non_uniform_scale"
    tmpl = hssd.Template("t", {}, Path("."), f)
    import trimesh

    unit = trimesh.creation.box()
    asset, _ = hssd._instance_transform(lower[0], tmpl, f, 0, "asset_local", unit)
    assert np.allclose(asset[:3, :3] @ np.diag(1 / np.array(lower[0]["non_uniform_scale"])), np.eye(3))
    asset, _ = hssd._instance_transform(no_scale[0], tmpl, f, 0, "asset_local", unit)
    assert np.allclose(np.linalg.norm(asset[:3, :3], axis=0), 1.0)


def test_hssd_filter_file_grammar(excerpts):
    ff = hssd.read_filter_file(excerpts / "scene_filter_files" / "103997895_171031182.rec_filter.ABRIDGED.json")
    assert ff.scalars["stability threshold"] == -1 and ff.scalars["max_height"] == 1.2
    assert set(ff.lists) == {"active", "manually_filtered", "access_filtered", "stability_filtered",
                             "height_filtered", "within_set"}
    names = [hssd.parse_unique_name(n) for lst in ff.lists.values() for n in lst]
    assert names and all(n.template and n.instance_index is not None for n in names)
    # decomposed-part handles (documented grammar, scene-format.md section 9)
    part = hssd.parse_unique_name("22f3b3efa84b92a078228d7702c188faf141dc40_part_3_:0000|receptacle_mesh_x.0002")
    assert (part.template, part.instance_index, part.mesh_index) == (
        "22f3b3efa84b92a078228d7702c188faf141dc40_part_3", 0, 2)
    inner = [n for n in names if n.base_name.endswith(".001")]
    assert inner and all(n.mesh_index == 0 for n in inner)
    some = ff.lists["within_set"][0]
    assert ff.status_of(some) in ("within_set", "access_filtered", "manually_filtered", "height_filtered")


# --------------------------------------------------------------------- bad input
@pytest.fixture()
def chair_dataset(assets, tmp_path) -> Path:
    """A minimal dataset (MIT chair + simple_room stage) to break one way per test."""
    root = tmp_path / "ds"
    (root / "objects").mkdir(parents=True)
    (root / "stages").mkdir()
    (root / "scenes").mkdir()
    for name in ("chair.glb", "chair.object_config.json", "receptacle_mesh_chair.ply"):
        shutil.copy(assets / "objects" / name, root / "objects" / name)
    for name in ("simple_room.glb", "simple_room.stage_config.json", "receptacle_mesh_simple_room_table.ply"):
        shutil.copy(assets / "scenes" / name, root / "stages" / name)
    (root / "ds.scene_dataset_config.json").write_text(json.dumps({
        "stages": {"paths": {".json": ["stages"]}}, "objects": {"paths": {".json": ["objects"]}},
        "scene_instances": {"paths": {".json": ["scenes"]}}}))
    (root / "scenes" / "s.scene_instance.json").write_text(json.dumps({
        "stage_instance": {"template_name": "stages/simple_room"}, "translation_origin": "asset_local",
        "object_instances": [{"template_name": "chair", "translation": [0, 0.3, 0], "motion_type": "STATIC"}]}))
    return root


def _load(root: Path, **kw):
    return hssd.load_scene(root / "ds.scene_dataset_config.json", "s", **kw)


def test_bad_input_baseline_loads(chair_dataset):
    sc = _load(chair_dataset)
    assert len(sc.furniture) == 1 and len(sc.receptacles) == 4 and sc.exclusions == ()
    assert hssd.check_scene(sc) == []


def test_malformed_json_names_file_and_line(chair_dataset):
    p = chair_dataset / "objects" / "chair.object_config.json"
    p.write_text(p.read_text().replace('"mass": 9,', '"mass": 9,,'))
    with pytest.raises(SceneError, match=r"chair\.object_config\.json:\d+: malformed JSON"):
        _load(chair_dataset)


def test_missing_mesh_names_file_and_field(chair_dataset):
    (chair_dataset / "objects" / "chair.glb").unlink()
    with pytest.raises(SceneError, match=r"chair\.object_config\.json field 'render_asset': mesh file not found"):
        _load(chair_dataset)
    (chair_dataset / "objects" / "receptacle_mesh_chair.ply").unlink()


def test_missing_receptacle_mesh_names_the_receptacle_field(chair_dataset):
    (chair_dataset / "objects" / "receptacle_mesh_chair.ply").unlink()
    with pytest.raises(SceneError, match=r"field 'user_defined\.receptacle_mesh_chair_test\.mesh_filepath'"):
        _load(chair_dataset)


def test_unknown_template_names_file_record_and_field(chair_dataset):
    p = chair_dataset / "scenes" / "s.scene_instance.json"
    doc = json.loads(p.read_text())
    doc["object_instances"][0]["template_name"] = "0123456789abcdef0123456789abcdef01234567"
    p.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match=r"s\.scene_instance\.json record 0 field 'template_name': unknown object template"):
        _load(chair_dataset)


def test_receptacle_outside_parent_is_an_exclusion_with_reason_or_strict_error(chair_dataset):
    p = chair_dataset / "objects" / "chair.object_config.json"
    doc = json.loads(p.read_text())
    doc["user_defined"]["receptacle_aabb_chair_test"]["position"] = [3.0, 0.12, 0.0]
    p.write_text(json.dumps(doc))
    sc = _load(chair_dataset)
    assert sc.exclusion_counts() == {"receptacle:outside_parent": 1}
    ex = sc.exclusions[0]
    assert ex.item == "chair_:0000|receptacle_aabb_chair_test"
    assert ex.file.endswith("chair.object_config.json") and ex.field == "user_defined.receptacle_aabb_chair_test"
    assert "chair_:0000|receptacle_aabb_chair_test" not in sc.receptacle_by_id()
    with pytest.raises(SceneError, match="lies outside its parent"):
        _load(chair_dataset, strict=True)


def test_receptacle_without_position_or_of_unknown_kind_is_an_error(chair_dataset):
    p = chair_dataset / "objects" / "chair.object_config.json"
    doc = json.loads(p.read_text())
    del doc["user_defined"]["receptacle_aabb_chair_test"]["position"]
    p.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match=r"field 'user_defined\.receptacle_aabb_chair_test\.position'"):
        _load(chair_dataset)
    doc = json.loads(p.read_text())
    doc["user_defined"] = {"receptacle_box_x": {"position": [0, 0, 0], "scale": [1, 1, 1]}}
    p.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match="receptacle key of unknown kind"):
        _load(chair_dataset)


def test_tilted_receptacle_is_excluded(chair_dataset):
    p = chair_dataset / "objects" / "chair.object_config.json"
    doc = json.loads(p.read_text())
    doc["user_defined"]["receptacle_mesh_chair_test"]["up"] = [1, 0, 0]
    p.write_text(json.dumps(doc))
    sc = _load(chair_dataset)
    assert sc.exclusion_counts() == {"receptacle:tilted": 1}


def test_filter_file_entries_set_status_and_unmatched_entries_are_recorded(chair_dataset):
    (chair_dataset / "filters").mkdir()
    (chair_dataset / "filters" / "s.rec_filter.json").write_text(json.dumps({
        "active": ["chair_:0000|receptacle_mesh_chair_test.0000"],
        "within_set": ["chair_:0000|receptacle_aabb_chair_test"],
        "height_filtered": ["stage|receptacle_aabb_simpleroom_test", "chair_:0001|receptacle_mesh_chair_test.0000"],
        "manually_filtered": [], "access_filtered": [], "stability_filtered": [],
        "access_threshold": -1, "stability threshold": -1, "max_height": 1.2, "min_height": 0}))
    p = chair_dataset / "scenes" / "s.scene_instance.json"
    doc = json.loads(p.read_text())
    doc["user_defined"] = {"scene_filter_file": "filters/s.rec_filter.json"}
    p.write_text(json.dumps(doc))
    sc = _load(chair_dataset)
    status = {r.receptacle_id: r.status for r in sc.receptacles}
    assert status["chair_:0000|receptacle_mesh_chair_test.0000"] == "active"
    assert status["chair_:0000|receptacle_aabb_chair_test"] == "within_set"
    assert status["stage|receptacle_aabb_simpleroom_test"] == "height_filtered"
    assert status["stage|receptacle_mesh_simpleroom_test.0000"] == "unlisted"
    assert [e.item for e in sc.exclusions if e.reason == "unmatched"] == ["chair_:0001|receptacle_mesh_chair_test.0000"]


def test_bad_filter_key_and_bad_unique_name_are_errors(tmp_path):
    p = tmp_path / "f.rec_filter.json"
    p.write_text(json.dumps({"active": [], "actve": []}))
    with pytest.raises(SceneError, match="field 'actve': unknown filter-file key"):
        hssd.read_filter_file(p)
    p.write_text(json.dumps({"active": ["no-bar-here"]}))
    with pytest.raises(SceneError, match="record 0 field 'active'"):
        hssd.read_filter_file(p)


def test_bad_lexicon_and_regions_are_errors(tmp_path):
    p = tmp_path / "lex.json"
    p.write_text(json.dumps({"classes": [{"name": "bed", "id": 1}, {"name": "sofa", "id": 1}]}))
    with pytest.raises(SceneError, match="duplicate lexicon id"):
        hssd.read_lexicon(p)
    r = tmp_path / "r.semantic_config.json"
    r.write_text(json.dumps({"region_annotations": [{"name": "a", "label": "kitchen", "poly_loop": [[0, 0, 0], [1, 0, 0]]}]}))
    with pytest.raises(SceneError, match="record 0 field 'poly_loop'"):
        hssd.read_regions(r)


def test_unknown_scene_id_lists_known_ones(chair_dataset):
    with pytest.raises(SceneError, match="unknown scene id"):
        hssd.load_scene(chair_dataset / "ds.scene_dataset_config.json", "nope")


def _glb_bytes(doc: dict, blob: bytes) -> bytes:
    import struct

    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    blob += b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def test_mesh_receptacle_order_follows_node_assignments_not_mesh_index(tmp_path):
    """Two quads; nodes list mesh 1 before mesh 0, and mesh 0 is used twice (habitat order)."""
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 0, -1], [0, 0, -1]], np.float32)  # y-up, facing +y
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    blob = quad.tobytes() + idx.tobytes()
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1, 2]}],
           "nodes": [{"name": "first", "mesh": 1, "translation": [0, 0.5, 0]},
                     {"name": "second", "mesh": 0, "translation": [0, 0.2, 0]},
                     {"name": "third", "mesh": 0, "translation": [0, 0.9, 0]}],
           "meshes": [{"name": "m0", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]},
                      {"name": "m1", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
           "buffers": [{"byteLength": len(blob)}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                           {"buffer": 0, "byteOffset": 48, "byteLength": 12}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                          "min": [0, 0, -1], "max": [1, 0, 0]},
                         {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"}]}
    (tmp_path / "rec.glb").write_bytes(_glb_bytes(doc, blob))
    meshes = hssd.load_submeshes(tmp_path / "rec.glb", tmp_path / "x.json", "mesh_filepath")
    assert [round(float(m.bounds[0, 1]), 3) for _, m in meshes] == [0.5, 0.2, 0.9]


def test_category_tables_name_furniture_and_bad_headers_are_errors(chair_dataset):
    # real hssd-hab metadata CSVs are not in ../shared; this fixture follows the documented
    # columns of metadata/fpmodels-with-decomposed.csv (id, name, main_category; scene-format.md section 10)
    meta = chair_dataset / "metadata"
    meta.mkdir()
    (meta / "fpmodels-with-decomposed.csv").write_text("id,name,main_category\nchair,frl apartment chair,armchair\n")
    assert _load(chair_dataset).furniture[0].category == "armchair"  # not the template name
    (meta / "fpmodels-with-decomposed.csv").write_text("model,label\nchair,chair\n")
    with pytest.raises(SceneError, match=r"fpmodels-with-decomposed\.csv:1: category table without id"):
        _load(chair_dataset)


def test_partnr_episode_receptacle_names_join_with_the_filter_file(excerpts):
    ep = json.loads((excerpts / "partnr-episode-excerpt" / "T1-ACC-BASE.dataset.ABRIDGED.json").read_text())
    ff = hssd.read_filter_file(excerpts / "scene_filter_files" / "103997895_171031182.rec_filter.ABRIDGED.json")
    listed = {n for lst in ff.lists.values() for n in lst}
    parsed = [hssd.parse_unique_name(v) for v in ep["name_to_receptacle"].values()]
    assert all(p.mesh_index == 0 and p.instance_index == 0 for p in parsed)
    # the episode's receptacles are the filter file's unique names, joined exactly
    assert set(ep["name_to_receptacle"].values()) <= listed


@pytest.fixture()
def fridge_dataset(assets, tmp_path) -> Path:
    """The MIT test fridge URDF as an articulated object with an ao_config receptacle (§7 format)."""
    root = tmp_path / "ao"
    shutil.copytree(assets / "urdf" / "fridge", root / "urdf" / "fridge")
    (root / "scenes").mkdir()
    # a shelf volume in the body link frame: the body's z axis points down (root_rotation
    # turns it up), so the receptacle's up is -z; parent_link is required for AOs
    (root / "urdf" / "fridge" / "fridge.ao_config.json").write_text(json.dumps({
        "urdf_filepath": "fridge.urdf", "uniform_scale": 1.0, "semantic_id": 3,
        "user_defined": {"receptacle_aabb_middle_shelf": {
            "name": "receptacle_aabb_middle_shelf", "parent_link": "body", "position": [0, 0, -0.70],
            "scale": [0.28, 0.30, 0.09], "up": [0, 0, -1]}}}))
    (root / "ao.scene_dataset_config.json").write_text(json.dumps({
        "articulated_objects": {"paths": {".json": ["urdf/*"]}},
        "scene_instances": {"paths": {".json": ["scenes"]}}}))
    (root / "scenes" / "s.scene_instance.json").write_text(json.dumps({
        "translation_origin": "asset_local", "object_instances": [],
        "articulated_object_instances": [{"template_name": "fridge", "translation": [1.0, 0.96, -2.0],
                                          "fixed_base": True, "motion_type": "STATIC"}]}))
    return root


def _load_ao(root: Path):
    return hssd.load_scene(root / "ao.scene_dataset_config.json", "s")


def test_articulated_object_links_and_link_receptacles(fridge_dataset):
    sc = _load_ao(fridge_dataset)
    fridge = sc.furniture[0]
    assert fridge.instance_id == "fridge_:0000" and fridge.motion_type == "static" and fridge.semantic_id == 3
    lo, hi = fridge.bounds
    assert np.isclose(hi[2] - lo[2], 1.917, atol=0.02)  # 1.9 m tall after the URDF's root rotation
    assert abs(lo[2]) < 0.02  # standing on the floor at translation y = 0.96
    rec = sc.receptacle_by_id()["fridge_:0000|receptacle_aabb_middle_shelf"]
    assert rec.kind == "interior" and np.allclose(rec.up, [0, 0, 1], atol=1e-2)
    assert np.isclose(rec.bounds.mean(axis=0)[2], 0.96 + 0.70, atol=0.01)
    assert sc.exclusions == ()


def test_articulated_joint_pose_moves_doors_not_the_body_receptacle(fridge_dataset):
    closed = _load_ao(fridge_dataset)
    p = fridge_dataset / "scenes" / "s.scene_instance.json"
    doc = json.loads(p.read_text())
    doc["articulated_object_instances"][0]["initial_joint_pose"] = {"top_door_hinge": 1.5}
    p.write_text(json.dumps(doc))
    opened = _load_ao(fridge_dataset)
    assert not np.allclose(closed.furniture[0].bounds, opened.furniture[0].bounds, atol=0.05)
    rid = "fridge_:0000|receptacle_aabb_middle_shelf"
    assert np.allclose(closed.receptacle_by_id()[rid].bounds, opened.receptacle_by_id()[rid].bounds)
    doc["articulated_object_instances"][0]["initial_joint_pose"] = {"no_such_joint": 1.0}
    p.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match="initial_joint_pose names unknown joints"):
        _load_ao(fridge_dataset)


def test_articulated_receptacle_without_parent_link_is_an_error(fridge_dataset):
    p = fridge_dataset / "urdf" / "fridge" / "fridge.ao_config.json"
    doc = json.loads(p.read_text())
    del doc["user_defined"]["receptacle_aabb_middle_shelf"]["parent_link"]
    p.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match=r"field 'user_defined\.receptacle_aabb_middle_shelf\.parent_link'"):
        _load_ao(fridge_dataset)
