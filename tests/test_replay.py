"""prepare(scene, params) -> SceneIndex: determinism, save/load, exclusions, real scenes, map, CLI."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from evoworld_build import cli_replay, hssd, replay, scene_map, tolerances
from evoworld_build.errors import ReplayError, UsageError
from evoworld_build.scene import Scene
from tests.replay_fixtures import two_room_house


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def index():
    return replay.prepare(two_room_house())


def test_prepare_is_deterministic_bytes(index, tmp_path):
    index.save(tmp_path / "a")
    replay.prepare(two_room_house()).save(tmp_path / "b")
    da, db = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert set(da) == set(replay._FILES)
    assert da == db


def test_seed_changes_samples_and_slots(index):
    other = replay.prepare(two_room_house(), tolerances.load_params({"replay_seed": 99}))
    assert not np.array_equal(other.sample_points, index.sample_points)
    assert not other.slots[["x", "y"]].equals(index.slots[["x", "y"]])


def test_save_load_round_trip(index, tmp_path):
    index.save(tmp_path / "idx")
    back = replay.SceneIndex.load(tmp_path / "idx")
    for name in ("receptacles", "slots", "slot_exclusions", "viewpoints", "visibility", "conflicts"):
        assert getattr(back, name).equals(getattr(index, name)), name
    assert np.array_equal(back.viewpoint_cover, index.viewpoint_cover)
    assert np.array_equal(back.coarse_cover, index.coarse_cover)
    assert np.array_equal(back.nav.navigable, index.nav.navigable)
    a, b = [1.0, 0.6], [7.0, 3.0]
    assert back.geodesic(a, b) == index.geodesic(a, b)
    assert back.params == index.params
    # the reloaded raycaster gives the same live answers
    v = index.viewpoints.iloc[0]
    pose = np.array([v.x, v.y, v.z, v.yaw, v.pitch])
    assert np.array_equal(back.coverage_from_pose(pose), index.coverage_from_pose(pose))
    back.save(tmp_path / "again")
    assert _digests(tmp_path / "idx") == _digests(tmp_path / "again")


def test_load_refuses_incomplete_folder(index, tmp_path):
    index.save(tmp_path / "idx")
    (tmp_path / "idx" / "slots.parquet").unlink()
    with pytest.raises(ReplayError, match="slots.parquet"):
        replay.SceneIndex.load(tmp_path / "idx")


def test_index_api(index):
    assert index.kept_receptacles() == ["table_:0000|top", "shelf_:0000|top", "shelf_:0000|lower"]
    s = index.slots_for("table_:0000|top", "small")
    assert len(s) == index.params.slots_per_class and (s.size_class == "small").all()
    assert index.size_class_for([0.05, 0.07, 0.1]) == "small"
    assert index.size_class_for([0.2, 0.1, 0.1]) == "large"
    assert index.size_class_for([1.0, 1.0, 1.0]) is None
    assert set(index.slots.region_id) <= {"room_w", "room_e"}
    assert index.counts["slots"] == len(index.slots)
    with pytest.raises(ReplayError, match="not kept"):
        index.receptacle_samples("nope")


def test_scene_without_floor_fails_clearly():
    h = two_room_house()
    floating = Scene("no_floor", h.regions, (), (), trimesh.creation.box(extents=(1, 1, 1)))
    with pytest.raises(ReplayError, match="no navigable island large enough"):
        replay.prepare(floating)


def test_duplicate_receptacle_ids_fail():
    h = two_room_house()
    dup = Scene(h.scene_id, h.regions, h.furniture, (*h.receptacles, h.receptacles[0]), h.static_mesh, h.doors)
    with pytest.raises(ReplayError, match="duplicate receptacle id"):
        replay.prepare(dup)


def test_real_simple_room(scenes_root):
    """habitat-sim's simple_room through the HSSD reader: the table mesh receptacle is kept
    with viewpoints and slots; the stage AABB box (2.2-3.0 m up) is height-filtered."""
    cfg = scenes_root / "habitat-sim-test-assets" / "test_assets" / "scenes" / "simple_room.stage_config.json"
    scene = hssd.scene_from_configs("simple_room", stage_config=cfg)
    idx = replay.prepare(scene, tolerances.load_params({"allow_outdoor": True}))
    r = idx.receptacles.set_index("name")
    assert r.loc["receptacle_mesh_simpleroom_test.0000", "status"] == "kept"
    assert r.loc["receptacle_aabb_simpleroom_test", "reason"] == "height_filtered"
    table = idx.slots[idx.slots.receptacle_id.str.endswith("receptacle_mesh_simpleroom_test.0000")]
    assert len(table) > 0
    assert (np.abs(table.z - 1.152) < 0.02).all()  # on the table top (z 1.152), not the mesh (1.1675)


def test_map_png_deterministic(index, tmp_path):
    scene = two_room_house()
    png = scene_map.render_map(scene, index)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert scene_map.render_map(scene, index) == png
    path = scene_map.write_map(scene, index, tmp_path / "m.png")
    assert path.read_bytes() == png


def test_cli_usage_errors(tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli_replay.prepare_command, ["--scene-root", str(tmp_path)])
    assert isinstance(res.exception, UsageError)
    res = runner.invoke(cli_replay.prepare_command, ["x", "--scene-root", str(tmp_path),
                                                     "--dataset-config", __file__])
    assert isinstance(res.exception, UsageError)


@pytest.mark.slow
def test_default_house_cli_prepare_and_render(tmp_path):
    """The README's default house end to end: prepare writes the SceneIndex and its map."""
    from evoworld_build import catalog

    runner = CliRunner()
    out = tmp_path / "replay"
    res = runner.invoke(cli_replay.prepare_command, ["--out", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    idx = replay.SceneIndex.load(out)
    assert idx.scene_id == catalog.default_scene_id()
    assert idx.counts["receptacles_kept"] >= 20 and idx.counts["slots"] >= 200
    assert (out.parent / f"{idx.scene_id}.map.png").is_file()
    res = runner.invoke(cli_replay.render_command, ["--out", str(tmp_path / "m.png"), "--frames", "1",
                                                    "--width", "64", "--height", "48", "--index", str(out)],
                        catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert list((tmp_path / "frames").glob("*.npz"))
