"""The scene model every later stage reads: regions, furniture, receptacles, static geometry, doors.

Frame: metres, **Z up** (x, y horizontal). Habitat/HSSD files are Y up, -Z forward; the
reader converts with :data:`HABITAT_TO_WORLD` so nothing downstream has to think about it.
Receptacle ids are habitat's unique names (``<object handle>|<receptacle name>``) so that
filter files and episodes join directly.

Contract notes (scenes-C, owner): every name above is stable. Added, all with defaults so
existing constructors keep working: ``Region.label`` (the raw annotation label),
``Furniture.semantic_id``/``bounds``, ``Receptacle.status`` (the filter-file list it is in:
"active", "within_set", "height_filtered", ...; "unfiltered" without a filter file),
``Receptacle.bounds``/``height``, ``Scene.exclusions`` (what the reader refused and why, never a
silent skip), ``Scene.metadata`` (generator, seed, dataset config, ...),
:class:`Exclusion`, and :meth:`Receptacle.placeable_faces`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

#: Rotation taking habitat (Y up, -Z forward) coordinates to ours (Z up, +Y forward):
#: (x, y, z)_habitat -> (x, -z, y).
HABITAT_TO_WORLD = np.array(
    [[1.0, 0.0, 0.0, 0.0],
     [0.0, 0.0, -1.0, 0.0],
     [0.0, 1.0, 0.0, 0.0],
     [0.0, 0.0, 0.0, 1.0]]
)


@dataclass(frozen=True)
class Region:
    """A room: name (shared room vocabulary), floor polygon in xy, floor height and ceiling."""

    region_id: str
    name: str
    polygon: np.ndarray  # (n, 2) float, metres, counter-clockwise
    floor_z: float = 0.0
    height: float = 2.5
    label: str = ""  # the raw label of the annotation ("living room"); name is normalised

    @property
    def area(self) -> float:
        """Floor area in m^2 (shoelace formula)."""
        x, y = self.polygon[:, 0], self.polygon[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    def bounds(self) -> np.ndarray:
        """(2, 2) float: [[xmin, ymin], [xmax, ymax]] of the floor polygon, metres."""
        return np.array([self.polygon.min(axis=0), self.polygon.max(axis=0)])

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(m, 2) points -> (m,) bool, inside the floor polygon (boundary counts as inside)."""
        from matplotlib.path import Path as MplPath

        return MplPath(self.polygon).contains_points(np.atleast_2d(xy), radius=1e-9)


@dataclass(frozen=True)
class Furniture:
    """A furniture instance: template, category, world transform and mesh in world frame."""

    instance_id: str  # habitat unique name, e.g. "<template>_:0000"
    template: str
    category: str
    transform: np.ndarray  # (4, 4) float, world_T_object
    mesh: trimesh.Trimesh  # collision/visual mesh already in world frame
    region_id: str | None = None
    motion_type: str = "static"
    semantic_id: int | None = None

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float: world AABB of the mesh, metres."""
        return np.asarray(self.mesh.bounds, dtype=float)


@dataclass(frozen=True)
class Receptacle:
    """Where a small object can rest: a support surface or a container interior.

    ``mesh`` is in world frame: for ``support``, the surface triangles (upward faces are the
    placeable area); for ``interior``, the closed volume whose bottom faces are placeable.
    """

    receptacle_id: str  # "<parent instance>|<receptacle name>"
    name: str
    kind: str  # "support" | "interior"
    parent_id: str | None  # furniture instance id; None for stage receptacles
    region_id: str | None
    mesh: trimesh.Trimesh
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    source: str = "aabb"  # "aabb" | "mesh" (which habitat receptacle kind it came from)
    status: str = "unfiltered"  # filter-file list: active, within_set, height_filtered, ...

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float: world AABB of the receptacle geometry, metres."""
        return np.asarray(self.mesh.bounds, dtype=float)

    @property
    def height(self) -> float:
        """Height of the placeable surface (min z of the geometry), metres."""
        return float(self.mesh.bounds[0, 2])

    def placeable_faces(self, min_dot: float = 0.9) -> np.ndarray:
        """(k,) int indices of faces an object can rest on.

        For ``support`` meshes: faces whose normal is within ``arccos(min_dot)`` of ``up``.
        For ``interior`` boxes: faces whose normal points *down* (the bottom of the volume,
        where an object rests on the floor of the compartment).
        """
        normals = np.asarray(self.mesh.face_normals)
        sign = 1.0 if self.kind == "support" else -1.0
        return np.flatnonzero(normals @ (sign * np.asarray(self.up)) >= min_dot)


@dataclass(frozen=True)
class Door:
    """A doorway between two regions (or to outside when one side is None)."""

    door_id: str
    region_a: str | None
    region_b: str | None
    center: np.ndarray  # (3,) float, metres, on the floor
    width: float
    yaw: float = 0.0  # radians, direction of the wall normal


@dataclass(frozen=True)
class Exclusion:
    """Something the reader (or generator) refused, with the reason: never a silent skip.

    ``kind`` is what was refused ("receptacle", "object_instance", "filter_entry", ...),
    ``item`` its id, ``reason`` a short machine-readable code ("outside_parent", "tilted",
    "unmatched", ...), ``detail`` the human message naming file and field.
    """

    kind: str
    item: str
    reason: str
    detail: str = ""
    file: str | None = None
    field: str | None = None


@dataclass(frozen=True)
class Scene:
    """A whole house in world frame. ``static_mesh`` is the stage (walls, floor, ceiling)."""

    scene_id: str
    regions: tuple[Region, ...]
    furniture: tuple[Furniture, ...]
    receptacles: tuple[Receptacle, ...]
    static_mesh: trimesh.Trimesh
    doors: tuple[Door, ...] = ()
    source_path: str | None = None
    exclusions: tuple[Exclusion, ...] = ()
    metadata: dict = field(default_factory=dict)

    def region_by_id(self) -> dict[str, Region]:
        return {r.region_id: r for r in self.regions}

    def exclusion_counts(self) -> dict[str, int]:
        """Exclusions counted by ``kind:reason``, sorted by key."""
        counts: dict[str, int] = {}
        for ex in self.exclusions:
            key = f"{ex.kind}:{ex.reason}"
            counts[key] = counts.get(key, 0) + 1
        return dict(sorted(counts.items()))

    def region_of(self, xy: np.ndarray) -> list[str | None]:
        """Region id for each (m, 2) point, None outside every region."""
        pts = np.atleast_2d(xy)
        out: list[str | None] = [None] * len(pts)
        for region in self.regions:
            inside = region.contains(pts)
            for i in np.flatnonzero(inside):
                if out[i] is None:
                    out[i] = region.region_id
        return out

    def furniture_by_id(self) -> dict[str, Furniture]:
        return {f.instance_id: f for f in self.furniture}

    def receptacle_by_id(self) -> dict[str, Receptacle]:
        return {r.receptacle_id: r for r in self.receptacles}

    def collision_mesh(self) -> trimesh.Trimesh:
        """Stage plus every static furniture mesh, one mesh in world frame."""
        parts = [self.static_mesh, *(f.mesh for f in self.furniture if f.motion_type == "static")]
        return trimesh.util.concatenate(parts)
