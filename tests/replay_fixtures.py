"""Small scenes built from trimesh primitives with the scene.py dataclasses (replay tests).

``two_room_house`` is a 8 m x 4 m house with a ceiling: two 4 x 4 rooms split by a wall
with a 1 m doorway, a table with a support receptacle in the west room, and an open shelf
with an interior receptacle (its lower compartment) and a support receptacle (its top) in
the east room. Receptacle meshes follow scene.py: support = upward surface triangles 1 cm
above the furniture (like HSSD's filteredSupportSurface), interior = closed box volume.
"""

from __future__ import annotations

import numpy as np
import trimesh

from evoworld_build.scene import Door, Furniture, Receptacle, Region, Scene


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def quad(x0, y0, x1, y1, z) -> trimesh.Trimesh:
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return trimesh.Trimesh(v, np.array([[0, 1, 2], [0, 2, 3]]), process=False)


def stage(width=8.0, depth=4.0, height=2.5, door=(1.5, 2.5), wall=0.1, ceiling=True) -> trimesh.Trimesh:
    parts = [box((-wall, -wall, -0.1), (width + wall, depth + wall, 0.0))]
    if ceiling:
        parts.append(box((-wall, -wall, height), (width + wall, depth + wall, height + 0.1)))
    parts += [box((-wall, -wall, 0), (0, depth + wall, height)), box((width, -wall, 0), (width + wall, depth + wall, height)),
              box((0, -wall, 0), (width, 0, height)), box((0, depth, 0), (width, depth + wall, height))]
    mid = width / 2
    if door is None:
        parts.append(box((mid - wall / 2, 0, 0), (mid + wall / 2, depth, height)))
    else:
        parts.append(box((mid - wall / 2, 0, 0), (mid + wall / 2, door[0], height)))
        parts.append(box((mid - wall / 2, door[1], 0), (mid + wall / 2, depth, height)))
        parts.append(box((mid - wall / 2, door[0], 2.1), (mid + wall / 2, door[1], height)))  # lintel
    return trimesh.util.concatenate(parts)


def table(cx, cy, w=1.2, d=0.8, h=0.75) -> trimesh.Trimesh:
    top = box((cx - w / 2, cy - d / 2, h - 0.04), (cx + w / 2, cy + d / 2, h))
    legs = [box((x - 0.03, y - 0.03, 0), (x + 0.03, y + 0.03, h - 0.04))
            for x in (cx - w / 2 + 0.05, cx + w / 2 - 0.05) for y in (cy - d / 2 + 0.05, cy + d / 2 - 0.05)]
    return trimesh.util.concatenate([top, *legs])


def shelf(x0, y0, w=1.0, d=0.4, h=0.9, t=0.02) -> tuple[trimesh.Trimesh, tuple[float, float, float, float, float, float]]:
    """Open-front shelf (front faces -y) with one middle board; returns mesh and the lower compartment."""
    x1, y1 = x0 + w, y0 + d
    parts = [box((x0, y0, 0), (x1, y1, t)), box((x0, y0, h - t), (x1, y1, h)),
             box((x0, y1 - t, 0), (x1, y1, h)), box((x0, y0, 0), (x0 + t, y1, h)),
             box((x1 - t, y0, 0), (x1, y1, h)), box((x0, y0, h / 2 - t / 2), (x1, y1, h / 2 + t / 2))]
    inner = (x0 + t, y0, t, x1 - t, y1 - t, h / 2 - t / 2)
    return trimesh.util.concatenate(parts), inner


def two_room_house(door: tuple[float, float] | None = (1.5, 2.5), scene_id: str = "test_two_room") -> Scene:
    tbl = table(2.0, 2.0)
    shf, inner = shelf(5.5, 3.5)
    furniture = (
        Furniture("table_:0000", "table", "table", np.eye(4), tbl, region_id="room_w"),
        Furniture("shelf_:0000", "shelf", "shelf", np.eye(4), shf, region_id="room_e"),
    )
    x0, y0, z0, x1, y1, z1 = inner
    receptacles = (
        Receptacle("table_:0000|top", "top", "support", "table_:0000", "room_w", quad(1.45, 1.65, 2.55, 2.35, 0.76),
                   source="mesh"),
        Receptacle("shelf_:0000|top", "top", "support", "shelf_:0000", "room_e", quad(5.55, 3.55, 6.45, 3.85, 0.91),
                   source="mesh"),
        Receptacle("shelf_:0000|lower", "lower", "interior", "shelf_:0000", "room_e", box((x0, y0, z0), (x1, y1, z1)),
                   source="aabb"),
    )
    regions = (
        Region("room_w", "living room", np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)),
        Region("room_e", "bedroom", np.array([[4, 0], [8, 0], [8, 4], [4, 4]], float)),
    )
    doors = (Door("door_0", "room_w", "room_e", np.array([4.0, 2.0, 0.0]), 1.0),) if door else ()
    return Scene(scene_id, regions, furniture, receptacles, stage(door=door), doors=doors)
