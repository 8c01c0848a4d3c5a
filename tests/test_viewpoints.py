"""Inspection viewpoints: on the largest island, within reach, and seeing their receptacle."""

from __future__ import annotations

import numpy as np
import pytest

from evoworld_build import replay, viewpoints
from evoworld_build.scene import Furniture, Receptacle, Scene
from tests.replay_fixtures import box, quad, two_room_house


def _house_with_hidden_and_high() -> Scene:
    """Adds a receptacle sealed inside a solid crate and one on a 1.5 m high wall shelf."""
    h = two_room_house()
    crate = Furniture("crate_:0000", "crate", "crate", np.eye(4), box((0.3, 3.0, 0.0), (0.9, 3.6, 0.6)),
                      region_id="room_w")
    wall_shelf = Furniture("wallshelf_:0000", "shelf", "shelf", np.eye(4), box((6.5, 0.0, 1.46), (7.5, 0.3, 1.5)),
                           region_id="room_e")
    recs = (*h.receptacles,
            Receptacle("crate_:0000|inside", "inside", "support", "crate_:0000", "room_w",
                       quad(0.4, 3.1, 0.8, 3.5, 0.3), source="mesh"),
            Receptacle("wallshelf_:0000|top", "top", "support", "wallshelf_:0000", "room_e",
                       quad(6.55, 0.02, 7.45, 0.28, 1.51), source="mesh"))
    return Scene(h.scene_id, h.regions, (*h.furniture, crate, wall_shelf), recs, h.static_mesh, h.doors)


@pytest.fixture(scope="module")
def index():
    return replay.prepare(_house_with_hidden_and_high())


def test_every_viewpoint_on_largest_island(index):
    vp = index.viewpoints
    assert len(vp) > 30
    xy = vp[["x", "y"]].to_numpy()
    assert index.is_navigable(xy).all()
    largest = max(index.nav.islands, key=lambda i: i["cells"])
    assert index.nav.island == largest["label"]
    # camera at agent height above the floor
    assert np.allclose(vp.z.to_numpy(), index.nav.floor_height(xy) + index.params.camera_height_m)


def test_viewpoints_within_reach_and_on_lattice(index):
    scene = _house_with_hidden_and_high()
    recs = scene.receptacle_by_id()
    step = index.params.viewpoint_cell_m
    for rid, grp in index.viewpoints.groupby("receptacle_id"):
        xy = grp[["x", "y"]].to_numpy()
        d = viewpoints.footprint_distance(np.asarray(recs[rid].mesh.vertices)[:, :2], xy)
        assert (d <= index.params.viewpoint_max_distance_m + 1e-9).all()
        assert np.allclose(xy / step, np.round(xy / step), atol=1e-6)
        assert len(grp) <= index.params.max_viewpoints_per_receptacle
        assert grp.receptacle_fraction.is_monotonic_decreasing


def test_every_viewpoint_sees_its_receptacle(index):
    """Re-cast live from each kept pose: it sees >= the authored fraction of its receptacle."""
    thr = index.params.min_receptacle_view_fraction
    for row in index.viewpoints.itertuples():
        bits = index.coverage_from_pose(np.array([row.x, row.y, row.z, row.yaw, row.pitch]))
        c = index.coverage(bits, row.receptacle_id)
        assert c >= thr
        assert c == pytest.approx(row.receptacle_fraction, abs=1e-12)


def test_hidden_and_high_receptacles_excluded_with_reason(index):
    r = index.receptacles.set_index("receptacle_id")
    assert r.loc["crate_:0000|inside", "status"] == "excluded"
    assert r.loc["crate_:0000|inside", "reason"] == "no_valid_viewpoint"
    assert r.loc["wallshelf_:0000|top", "reason"] == "height_filtered"
    kept = r[r.status == "kept"]
    assert (kept.reason == "").all() and (kept.n_viewpoints > 0).all() and (kept.n_slots > 0).all()
    assert set(index.excluded_receptacles().receptacle_id) == {"crate_:0000|inside", "wallshelf_:0000|top"}
    assert index.viewpoints_for("crate_:0000|inside").empty
