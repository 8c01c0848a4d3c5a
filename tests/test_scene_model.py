"""The scene model: frames, regions, receptacle faces, exclusion bookkeeping."""

from __future__ import annotations

import numpy as np
import trimesh

from evoworld_build.scene import (
    HABITAT_TO_WORLD,
    Exclusion,
    Furniture,
    Receptacle,
    Region,
    Scene,
)


def _square(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def test_habitat_to_world_is_a_proper_rotation_taking_y_up_to_z_up():
    r = HABITAT_TO_WORLD[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3))
    assert np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r @ [0, 1, 0], [0, 0, 1])  # habitat up -> world up
    assert np.allclose(r @ [0, 0, -1], [0, 1, 0])  # habitat forward (-Z) -> world +y


def test_region_area_bounds_and_contains():
    reg = Region("r", "kitchen", _square(0, 0, 4, 2.5))
    assert np.isclose(reg.area, 10.0)
    assert np.allclose(reg.bounds(), [[0, 0], [4, 2.5]])
    inside = reg.contains(np.array([[1, 1], [4, 2.5], [4.01, 1], [-0.1, 0]]))
    assert inside.tolist() == [True, True, False, False]


def test_scene_region_of_and_lookups():
    a = Region("a", "kitchen", _square(0, 0, 2, 2))
    b = Region("b", "bedroom", _square(2, 0, 4, 2))
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    f = Furniture("t_:0000", "t", "table", np.eye(4), box, region_id="a")
    rec = Receptacle("t_:0000|top", "top", "support", "t_:0000", "a", box)
    sc = Scene("s", (a, b), (f,), (rec,), box,
               exclusions=(Exclusion("receptacle", "x", "tilted"), Exclusion("receptacle", "y", "tilted"),
                           Exclusion("filter_entry", "z", "unmatched")))
    assert sc.region_of(np.array([[1, 1], [3, 1], [9, 9]])) == ["a", "b", None]
    assert set(sc.furniture_by_id()) == {"t_:0000"} and set(sc.receptacle_by_id()) == {"t_:0000|top"}
    assert sc.region_by_id()["b"].name == "bedroom"
    assert sc.exclusion_counts() == {"filter_entry:unmatched": 1, "receptacle:tilted": 2}
    assert sc.collision_mesh().faces.shape[0] == 2 * box.faces.shape[0]


def test_placeable_faces_support_up_and_interior_bottom():
    box = trimesh.creation.box(extents=(1, 1, 0.4))
    interior = Receptacle("p|in", "in", "interior", "p", None, box)
    bottom = interior.placeable_faces()
    assert len(bottom) == 2 and np.allclose(box.face_normals[bottom], [0, 0, -1])
    quad = trimesh.Trimesh(vertices=[[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], faces=[[0, 1, 2], [0, 2, 3]])
    support = Receptacle("p|top", "top", "support", "p", None, quad, source="mesh")
    assert support.placeable_faces().tolist() == [0, 1]
    assert np.isclose(support.height, 1.0)
    assert support.bounds.shape == (2, 3)
