"""Navigable floor: real habitat-sim simple_room stage, islands, geodesics, walls, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from evoworld_build import hssd, navgrid, tolerances
from evoworld_build.errors import ReplayError
from evoworld_build.replay import raycaster_for
from evoworld_build.seeding import rng
from tests.replay_fixtures import two_room_house


def _grid(scene, **over):
    params = tolerances.load_params(over or None)
    return navgrid.build_navgrid(raycaster_for(scene, params), params, scene.regions)


@pytest.fixture(scope="module")
def simple_room(scenes_root):
    cfg = scenes_root / "habitat-sim-test-assets" / "test_assets" / "scenes" / "simple_room.stage_config.json"
    return hssd.scene_from_configs("simple_room", stage_config=cfg)


@pytest.fixture(scope="module")
def house_grid():
    return _grid(two_room_house())


def test_simple_room_real_stage(simple_room):
    """The 10.5 x 10.8 m slab (top z = 0.145) with a table and a 2 m box, Z-up stage."""
    g = _grid(simple_room, allow_outdoor=True)
    assert g.floor_level == pytest.approx(0.145, abs=0.01)
    info = next(i for i in g.islands if i["label"] == g.island)
    # slab minus a 0.18 m rim, the inflated 2 m box (~5.6 m2) and the table legs (~1 m2)
    assert 95.0 < info["area_m2"] < 105.0
    assert not info["indoor"]  # no ceiling over the slab
    box_centre, table_centre, open_floor = [2.368, -1.389], [0.25, 0.25], [-3.0, -3.0]
    assert not g.is_navigable(np.array([box_centre, table_centre])).any()
    assert g.is_navigable(np.array([open_floor]))[0]
    # the table top (z 1.11-1.15) is above the agent (0.145 + 0.88): only its legs block
    assert g.is_navigable(np.array([[0.25, -0.35]]))[0]
    # going round the box is longer than the straight line through it
    a, b = np.array([2.37, -2.9]), np.array([2.37, 0.1])
    assert g.geodesic(a, b) > np.linalg.norm(a - b) + 0.3


def test_simple_room_is_outdoor_without_allow_outdoor(simple_room):
    with pytest.raises(ReplayError, match="no indoor navigable island"):
        _grid(simple_room)


def test_house_is_indoor(house_grid):
    info = next(i for i in house_grid.islands if i["label"] == house_grid.island)
    assert info["indoor"] and info["ceiling_fraction"] == 1.0
    # both rooms are on the one island through the 1 m door
    assert house_grid.is_navigable(np.array([[1.0, 0.6], [7.0, 0.6]])).all()
    # walls, the table and the shelf are not floor
    assert not house_grid.is_navigable(np.array([[4.0, 0.6], [2.0, 2.0], [6.0, 3.7], [0.05, 2.0]])).any()


def test_geodesic_at_least_euclidean(house_grid):
    pts = house_grid.random_points(120, rng(5, "test", "geodesic"))
    a, b = pts[:60], pts[60:]
    for p, q in zip(a, b, strict=True):
        geo = house_grid.geodesic(p, q)
        assert np.isfinite(geo)
        assert geo >= np.linalg.norm(p - q) - 1e-9


def test_open_floor_geodesic_is_close_to_straight(house_grid):
    a, b = np.array([0.5, 0.5]), np.array([3.3, 1.1])  # open floor south of the table
    euclid = np.linalg.norm(a - b)
    assert euclid <= house_grid.geodesic(a, b) <= 1.04 * euclid


def test_wall_makes_geodesic_longer():
    with_door = _grid(two_room_house())
    a, b = np.array([3.6, 0.6]), np.array([4.4, 0.6])  # either side of the wall, 0.8 m apart
    euclid = np.linalg.norm(a - b)
    geo = with_door.geodesic(a, b)
    # must go up to the door (y 1.5-2.5) and back: at least 2 x 0.9 m plus the crossing
    assert geo > euclid + 1.5
    no_door = _grid(two_room_house(door=None))
    assert np.isinf(no_door.geodesic(a, b))  # the rooms are separate islands now


def test_shortest_path_matches_geodesic(house_grid):
    a, b = np.array([1.0, 0.6]), np.array([7.0, 3.0])
    path = house_grid.shortest_path(a, b)
    assert np.allclose(path[0], a) and np.allclose(path[-1], b)
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length == pytest.approx(house_grid.geodesic(a, b), rel=1e-9)
    assert house_grid.is_navigable(path[1:-1]).all()


def test_distance_field_agrees_with_geodesic(house_grid):
    a = np.array([1.0, 0.6])
    fld = house_grid.distance_field(a[None])
    b = np.array([7.0, 3.0])
    r, c = house_grid.world_to_cell(b[None])[0]
    ca = house_grid.cell_to_world(house_grid.world_to_cell(a[None]))[0]
    cb = house_grid.cell_to_world(np.array([[r, c]]))[0]
    expect = house_grid.geodesic(a, b) - np.linalg.norm(a - ca) - np.linalg.norm(b - cb)
    assert fld[r, c] == pytest.approx(expect, abs=1e-9)
    assert np.isinf(fld[~house_grid.navigable]).all()


def test_off_floor_points_have_infinite_geodesic(house_grid):
    assert np.isinf(house_grid.geodesic([2.0, 2.0], [1.0, 0.6]))  # under the table
    assert np.isinf(house_grid.geodesic([-5.0, -5.0], [1.0, 0.6]))  # outside the house


def test_navgrid_deterministic():
    g1, g2 = _grid(two_room_house()), _grid(two_room_house())
    assert np.array_equal(g1.labels, g2.labels)
    assert np.array_equal(g1.floor_z, g2.floor_z, equal_nan=True)
    assert g1.islands == g2.islands
