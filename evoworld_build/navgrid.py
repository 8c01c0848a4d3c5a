"""Navigable floor as an occupancy grid, its islands, and geodesic distances on it.

Construction (the CPU recipe of ``research/scene-format.md`` section 14.2):

1. Cells of ``cell_size`` (0.05 m, habitat's cellSize) cover the scene's xy bounds.
2. A downward ray per cell lists every intersection. The floor of a cell is its lowest
   upward-facing hit whose slope is within ``agent_max_slope``; single-storey scenes are
   assumed, so cells whose floor differs from the median floor level by more than
   ``agent_max_climb`` are not floor.
3. A cell is blocked if any geometry lies strictly between floor + max_climb and floor +
   agent_height: horizontal and slanted faces are caught by the ray's intersection list,
   vertical faces (walls, furniture sides) by horizontal slices through the mesh every
   ``obstacle_slice_step`` whose segments are rasterised into the grid.
4. Free floor is eroded by the agent radius with a Euclidean distance transform.
5. Islands are 8-connected components (``scipy.ndimage.label``). An island is indoor when
   more than ``outdoor_ceiling_fraction`` of upward rays from it hit something (habitat's
   ``is_outdoor``), or when that fraction of it lies inside the scene's region polygons.
   The largest indoor island whose radius reaches ``min_island_radius`` (habitat's
   ISLAND_RADIUS_LIMIT; this keeps out e.g. the floor enclosed inside a closed box) is
   the navigable floor.

Geodesics run on the 16-connected cell graph (orthogonal, diagonal and knight moves,
no corner cutting) with ``scipy.sparse.csgraph.dijkstra``: path lengths are sums of
straight segments, so a geodesic is never shorter than the straight line, and the
knight moves keep it within about 3 % of the true shortest path in open space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ReplayError, describe
from .tolerances import ReplayParams
from .visibility import SceneRaycaster

# (dr, dc) moves of the 16-neighbourhood (one per undirected pair) and the cells a move
# sweeps through besides its ends; those must be navigable too (no corner cutting).
_MOVES: tuple[tuple[int, int, tuple[tuple[int, int], ...]], ...] = (
    (0, 1, ()),
    (1, 0, ()),
    (1, 1, ((1, 0), (0, 1))),
    (1, -1, ((1, 0), (0, -1))),
    (1, 2, ((0, 1), (1, 1))),
    (2, 1, ((1, 0), (1, 1))),
    (1, -2, ((0, -1), (1, -1))),
    (2, -1, ((1, 0), (1, -1))),
)


@dataclass
class NavGrid:
    """The navigable floor of one scene.

    Attributes
    ----------
    origin : (2,) float, world xy of the grid's lower-left corner (metres).
    cell : float, cell edge (metres). Cell ``(row, col)`` spans
        ``x in origin[0] + [col, col+1) * cell``, ``y in origin[1] + [row, row+1) * cell``.
    floor_z : (ny, nx) float32, floor height per cell (NaN where there is no floor).
    labels : (ny, nx) int32, island label per passable cell (0 = not passable).
    island : int, the label of the navigable island (the largest indoor one).
    islands : list of dict, one per examined island (largest first, those below the
        radius limit left out): label, cells, area_m2, radius_m (habitat's island radius),
        indoor fractions (ceiling rays, regions) and indoor.
    floor_level : float, median floor height (metres).
    """

    origin: np.ndarray
    cell: float
    floor_z: np.ndarray
    labels: np.ndarray
    island: int
    islands: list[dict[str, Any]]
    floor_level: float
    snap_m: float = 0.1
    _graph: Any = field(default=None, repr=False, compare=False)
    _node_of: Any = field(default=None, repr=False, compare=False)
    _cells_of: Any = field(default=None, repr=False, compare=False)
    _field_cache: dict = field(default_factory=dict, repr=False, compare=False)
    _sym: Any = field(default=None, repr=False, compare=False)

    # -- frames ----------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.labels.shape)  # type: ignore[return-value]

    @property
    def navigable(self) -> np.ndarray:
        """(ny, nx) bool, cells of the navigable island."""
        return self.labels == self.island

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(m, 2) world xy -> (m, 2) int (row, col); may lie outside the grid."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2]
        col = np.floor((xy[:, 0] - self.origin[0]) / self.cell).astype(np.int64)
        row = np.floor((xy[:, 1] - self.origin[1]) / self.cell).astype(np.int64)
        return np.stack([row, col], axis=1)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """(m, 2) (row, col) -> (m, 2) world xy of the cell centres."""
        rc = np.atleast_2d(np.asarray(rc))
        return np.stack([self.origin[0] + (rc[:, 1] + 0.5) * self.cell,
                         self.origin[1] + (rc[:, 0] + 0.5) * self.cell], axis=1)

    def _inside(self, rc: np.ndarray) -> np.ndarray:
        ny, nx = self.shape
        return (rc[:, 0] >= 0) & (rc[:, 0] < ny) & (rc[:, 1] >= 0) & (rc[:, 1] < nx)

    def is_navigable(self, xy: np.ndarray) -> np.ndarray:
        """(m,) bool: the cell containing each point is on the navigable island."""
        rc = self.world_to_cell(xy)
        ok = self._inside(rc)
        out = np.zeros(len(rc), dtype=bool)
        out[ok] = self.labels[rc[ok, 0], rc[ok, 1]] == self.island
        return out

    def floor_height(self, xy: np.ndarray) -> np.ndarray:
        """(m,) floor z at each point (NaN outside the floor)."""
        rc = self.world_to_cell(xy)
        ok = self._inside(rc)
        out = np.full(len(rc), np.nan)
        out[ok] = self.floor_z[rc[ok, 0], rc[ok, 1]]
        return out

    def snap(self, xy: np.ndarray, max_dist: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest navigable cell of each point within ``max_dist`` (default ``snap_m``).

        Returns ``(rc, ok)``: (m, 2) int cells and (m,) bool; points already on the floor keep
        their own cell.
        """
        max_dist = self.snap_m if max_dist is None else max_dist
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2]
        rc = self.world_to_cell(xy)
        ok = self.is_navigable(xy)
        todo = np.flatnonzero(~ok & self._inside(rc))
        if len(todo) and self.navigable.any():
            near = self._nearest_navigable()[:, rc[todo, 0], rc[todo, 1]].T  # nearest to the cell centre
            d = np.linalg.norm(self.cell_to_world(near) - xy[todo], axis=1)
            good = d <= max_dist
            rc[todo[good]] = near[good]
            ok[todo[good]] = True
        return rc, ok

    def floor_anchor(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The floor point a target off the floor is measured from, and its distance.

        A target stands on furniture, usually farther from the floor than ``snap_m``, so
        ``geodesic`` to it would be inf from everywhere. Rule (iv) (start >= 3 m from the
        target) measures to the centre of the navigable cell nearest the target, with no
        distance limit, plus the straight offset from there. Returns ``(anchor_xy (m, 2),
        offset_m (m,))``; inf offset (and the point itself) outside the grid or with no floor.
        """
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2]
        rc = self.world_to_cell(xy)
        inside = self._inside(rc)
        anchor, offset = xy.copy(), np.full(len(xy), np.inf)
        if inside.any() and self.navigable.any():
            on = np.zeros(len(xy), dtype=bool)
            on[inside] = self.navigable[rc[inside, 0], rc[inside, 1]]
            near = rc.copy()
            todo = inside & ~on
            near[todo] = self._nearest_navigable()[:, rc[todo, 0], rc[todo, 1]].T
            anchor[inside] = self.cell_to_world(near[inside])
            offset[inside] = np.linalg.norm(xy[inside] - anchor[inside], axis=1)
        return anchor, offset

    def geodesic_to_target(self, a_xy: np.ndarray, target_xy: np.ndarray) -> float:
        """Geodesic metres from ``a`` to a target that may stand off the floor (see
        :meth:`floor_anchor`): to its floor anchor, plus the straight offset."""
        anchor, offset = self.floor_anchor(target_xy)
        return float(self.geodesic(a_xy, anchor[0]) + offset[0])

    def _nearest_navigable(self) -> np.ndarray:
        """(2, ny, nx) the (row, col) of the navigable cell nearest to each cell."""
        if "nearest" not in self._field_cache:
            from scipy import ndimage

            _, idx = ndimage.distance_transform_edt(~self.navigable, return_indices=True)
            self._field_cache["nearest"] = idx
        return self._field_cache["nearest"]

    def random_points(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 2) uniform random points on the navigable floor."""
        cells = self._navigable_cells()
        pick = cells[rng.integers(0, len(cells), n)]
        return self.cell_to_world(pick) + (rng.random((n, 2)) - 0.5) * self.cell

    def _navigable_cells(self) -> np.ndarray:
        if self._cells_of is None:
            self._cells_of = np.argwhere(self.navigable)
        return self._cells_of

    # -- geodesics ---------------------------------------------------------------------

    def _build_graph(self) -> None:
        from scipy.sparse import coo_matrix

        nav = self.navigable
        ny, nx = nav.shape
        node_of = np.full(nav.shape, -1, dtype=np.int64)
        cells = self._navigable_cells()
        node_of[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
        pad = 2
        navp = np.pad(nav, pad)
        rows, cols, weights = [], [], []
        r0, c0 = cells[:, 0] + pad, cells[:, 1] + pad
        for dr, dc, via in _MOVES:
            ok = navp[r0 + dr, c0 + dc]
            for vr, vc in via:
                ok &= navp[r0 + vr, c0 + vc]
            src = np.flatnonzero(ok)
            dst = node_of[cells[src, 0] + dr, cells[src, 1] + dc]
            rows.append(src)
            cols.append(dst)
            weights.append(np.full(len(src), self.cell * math.hypot(dr, dc)))
        n = len(cells)
        self._graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(n, n)).tocsr()
        self._node_of = node_of

    def _nodes(self, rc: np.ndarray) -> np.ndarray:
        if self._graph is None:
            self._build_graph()
        return self._node_of[rc[:, 0], rc[:, 1]]

    def _field_from_node(self, node: int) -> tuple[np.ndarray, np.ndarray]:
        from scipy.sparse.csgraph import dijkstra

        if node not in self._field_cache:
            if len(self._field_cache) >= 16:  # small cache: repeated queries from one start
                oldest = next(k for k in self._field_cache if k != "nearest")
                self._field_cache.pop(oldest)
            dist, pred = dijkstra(self._graph, directed=False, indices=int(node), return_predecessors=True)
            self._field_cache[node] = (dist, pred)
        return self._field_cache[node]

    def distance_field(self, sources_xy: np.ndarray) -> np.ndarray:
        """(ny, nx) geodesic metres from the nearest source cell centre (inf off the island).

        Sources off the floor are snapped (``snap_m``); if none can be snapped the whole
        field is inf.
        """
        from scipy.sparse.csgraph import dijkstra

        rc, ok = self.snap(sources_xy)
        out = np.full(self.shape, np.inf)
        if not ok.any():
            return out
        nodes = np.unique(self._nodes(rc[ok]))
        dist = dijkstra(self._graph, directed=False, indices=nodes, min_only=True)
        cells = self._navigable_cells()
        out[cells[:, 0], cells[:, 1]] = dist
        return out

    def offset_distance_field(self, rc: np.ndarray, offset_m: np.ndarray) -> np.ndarray:
        """(ny, nx) min over sources of (its offset + grid geodesic from its cell ``rc``).

        A virtual node joined to each source cell by an edge as long as its offset makes this
        one Dijkstra run: the distance field of points that lie near, not on, the grid (an
        inspection viewpoint snapped to the floor).
        """
        import scipy.sparse as sp
        from scipy.sparse.csgraph import dijkstra

        out = np.full(self.shape, np.inf)
        if not len(rc):
            return out
        nodes = self._nodes(rc)
        best: dict[int, float] = {}
        for n, d in zip(nodes.tolist(), np.asarray(offset_m, dtype=float).tolist(), strict=True):
            best[n] = min(d, best.get(n, np.inf))
        if self._sym is None:
            # The graph keeps half of each undirected edge (dijkstra(directed=False)
            # symmetrises per call); both halves once, plus an empty row and column for the
            # virtual node, so each run here is a directed one on a graph built once.
            sym = (self._graph + self._graph.T).tocsr()
            sym.sort_indices()
            self._sym = (sym.data, sym.indices, np.append(sym.indptr, sym.indptr[-1]), self._graph.shape[0])
        data, indices, indptr, n = self._sym
        keys = sorted(best)
        # The virtual node's row (the last) holds one edge per source cell.
        graph = sp.csr_matrix((np.concatenate([data, [best[k] for k in keys]]),
                               np.concatenate([indices, np.array(keys, dtype=indices.dtype)]),
                               np.concatenate([indptr[:-1], [indptr[-1] + len(keys)]])), shape=(n + 1, n + 1))
        dist = dijkstra(graph, directed=True, indices=n)[:n]
        cells = self._navigable_cells()
        out[cells[:, 0], cells[:, 1]] = dist
        return out

    def geodesic(self, a_xy: np.ndarray, b_xy: np.ndarray) -> float:
        """Geodesic metres between two world points (inf if either is off the floor).

        Points are joined to their snapped cell centres by straight segments, so the
        value is always >= the Euclidean xy distance.
        """
        return float(self.geodesic_many(a_xy, np.atleast_2d(b_xy))[0])

    def geodesic_many(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """(m,) geodesics from one point ``a`` to each of ``b`` (m, 2)."""
        a = np.asarray(a_xy, dtype=np.float64).reshape(-1)[:2]
        b = np.atleast_2d(np.asarray(b_xy, dtype=np.float64))[:, :2]
        out = np.full(len(b), np.inf)
        rca, oka = self.snap(a[None])
        rcb, okb = self.snap(b)
        if not oka[0] or not okb.any():
            return out
        na = int(self._nodes(rca)[0])
        dist, _ = self._field_from_node(na)
        ca = self.cell_to_world(rca)[0]
        cb = self.cell_to_world(rcb[okb])
        nb = self._nodes(rcb[okb])
        out[okb] = np.linalg.norm(a - ca) + dist[nb] + np.linalg.norm(b[okb] - cb, axis=1)
        return out

    def shortest_path(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """(k, 2) world waypoints from ``a`` to ``b`` (both included); empty if unreachable.

        Consecutive waypoints are joined by straight segments; the summed length equals
        :meth:`geodesic`.
        """
        a = np.asarray(a_xy, dtype=np.float64).reshape(-1)[:2]
        b = np.asarray(b_xy, dtype=np.float64).reshape(-1)[:2]
        rc, ok = self.snap(np.stack([a, b]))
        if not ok.all():
            return np.zeros((0, 2))
        na, nb = (int(x) for x in self._nodes(rc))
        dist, pred = self._field_from_node(na)
        if not np.isfinite(dist[nb]):
            return np.zeros((0, 2))
        chain = [nb]
        while chain[-1] != na:
            chain.append(int(pred[chain[-1]]))
        cells = self._navigable_cells()[np.array(chain[::-1])]
        return np.vstack([a, self.cell_to_world(cells), b])

    # -- serialisation -------------------------------------------------------------------

    def meta(self) -> dict[str, Any]:
        return {"origin": [float(v) for v in self.origin], "cell": self.cell, "shape": list(self.shape),
                "island": int(self.island), "islands": self.islands, "floor_level": self.floor_level,
                "snap_m": self.snap_m}

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], floor_z: np.ndarray, labels: np.ndarray) -> NavGrid:
        return cls(origin=np.asarray(meta["origin"], dtype=np.float64), cell=float(meta["cell"]),
                   floor_z=floor_z, labels=labels, island=int(meta["island"]), islands=list(meta["islands"]),
                   floor_level=float(meta["floor_level"]), snap_m=float(meta["snap_m"]))


# -- construction -------------------------------------------------------------------------

def _slice_segments(tri: np.ndarray, h: float) -> np.ndarray:
    """(k, 2, 2) xy segments where triangles (t, 3, 3) cross the plane z = h."""
    d = tri[:, :, 2] - h
    d = np.where(d == 0.0, 1e-9, d)  # a vertex on the plane counts as just above it
    cross = (d.min(axis=1) < 0) & (d.max(axis=1) > 0)
    t, d = tri[cross], d[cross]
    pts = np.full((len(t), 3, 2), np.nan)
    for e, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        hit = d[:, i] * d[:, j] < 0
        w = d[hit, i] / (d[hit, i] - d[hit, j])
        pts[hit, e] = t[hit, i, :2] + w[:, None] * (t[hit, j, :2] - t[hit, i, :2])
    order = np.argsort(np.isnan(pts[:, :, 0]), axis=1, kind="stable")[:, :2]
    return np.take_along_axis(pts, order[:, :, None], axis=1)


def _rasterise_segments(seg: np.ndarray, origin: np.ndarray, cell: float, shape: tuple[int, int]) -> np.ndarray:
    """(ny, nx) bool, cells touched by segments (k, 2, 2), sampled every cell/3."""
    out = np.zeros(shape, dtype=bool)
    if len(seg) == 0:
        return out
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    n = np.ceil(length / (cell / 3)).astype(np.int64) + 1
    idx = np.repeat(np.arange(len(seg)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    frac = (np.arange(n.sum()) - start) / np.maximum(np.repeat(n, n) - 1, 1)
    p = seg[idx, 0] + frac[:, None] * (seg[idx, 1] - seg[idx, 0])
    col = np.floor((p[:, 0] - origin[0]) / cell).astype(np.int64)
    row = np.floor((p[:, 1] - origin[1]) / cell).astype(np.int64)
    ok = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
    out[row[ok], col[ok]] = True
    return out


def build_navgrid(rc: SceneRaycaster, params: ReplayParams, regions: tuple = ()) -> NavGrid:
    """Occupancy grid, islands and the navigable island of the geometry in ``rc``.

    Parameters
    ----------
    rc : the scene's raycaster (stage + furniture, world frame, Z up).
    params : replay thresholds (cell size, agent height/radius/climb/slope, outdoor rule).
    regions : the scene's :class:`~evoworld_build.scene.Region` tuple (for the indoor rule).

    Raises
    ------
    ReplayError
        When the scene has no floor or no (indoor) island the agent fits on.
    """
    from scipy import ndimage

    cell = params.cell_size_m
    v = rc.vertices.astype(np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    origin = np.floor(lo[:2] / cell) * cell - 2 * cell
    nx = int(np.ceil((hi[0] - origin[0]) / cell)) + 2
    ny = int(np.ceil((hi[1] - origin[1]) / cell)) + 2
    rows, cols = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    centres = np.stack([origin[0] + (cols.ravel() + 0.5) * cell, origin[1] + (rows.ravel() + 0.5) * cell], axis=1)

    hits = rc.vertical_hits(centres, z_top=float(hi[2]) + 0.5, length=float(hi[2] - lo[2]) + 1.0)
    up = hits["nz"] >= math.cos(math.radians(params.agent_max_slope_deg))
    floor = np.full(len(centres), np.nan)
    first_ray, first_idx = np.unique(hits["ray"][up], return_index=True)
    floor[first_ray] = hits["z"][up][first_idx]  # hits are sorted by height within a ray
    if not np.isfinite(floor).any():
        msg = describe("scene has no upward-facing floor under any cell", field="static_mesh",
                       expected="a floor within the max slope", found="no floor hits")
        raise ReplayError(msg)
    level = float(np.nanmedian(floor))
    floor[np.abs(floor - level) > params.agent_max_climb_m] = np.nan  # other storeys / ledges

    # Horizontal and slanted faces inside the body band of each cell.
    fz = floor[hits["ray"]]
    band = (hits["z"] > fz + params.agent_max_climb_m) & (hits["z"] < fz + params.agent_height_m)
    blocked = np.zeros(len(centres), dtype=bool)
    blocked[hits["ray"][band]] = True
    blocked = blocked.reshape(ny, nx)

    # Vertical faces: slice the mesh through the body band and rasterise the segments.
    tri = v[rc.faces]
    zmin, zmax = tri[:, :, 2].min(axis=1), tri[:, :, 2].max(axis=1)
    z0, z1 = level + params.agent_max_climb_m, level + params.agent_height_m
    heights = np.unique(np.append(np.arange(z0 + 1e-3, z1, params.obstacle_slice_step_m), z1 - 1e-3))
    near = tri[(zmax > z0) & (zmin < z1)]
    for h in heights:
        blocked |= _rasterise_segments(_slice_segments(near, float(h)), origin, cell, (ny, nx))

    floor = floor.reshape(ny, nx)
    free = np.isfinite(floor) & ~blocked
    clearance = ndimage.distance_transform_edt(free) * cell - cell / 2  # to the obstacle's edge
    passable = free & (clearance >= params.agent_radius_m - 1e-9)
    labels, n_islands = ndimage.label(passable, structure=np.ones((3, 3), dtype=bool))
    if n_islands == 0:
        msg = describe("scene has no floor area the agent fits on", field="static_mesh",
                       expected=f"free floor wider than 2 x agent radius {params.agent_radius_m} m",
                       found=f"{int(np.isfinite(floor).sum())} floor cells, {int(free.sum())} free, 0 passable",
                       fix="check the stage floor and furniture placement")
        raise ReplayError(msg)
    sizes = np.bincount(labels.ravel())[1:]
    order = np.argsort(-sizes, kind="stable") + 1
    islands: list[dict[str, Any]] = []
    chosen = 0
    for lab in order:
        info = _island_info(rc, labels, int(lab), floor, origin, cell, params, regions)
        if info["radius_m"] < params.min_island_radius_m:
            continue  # too small to be the floor (counted in the grid's labels, not listed)
        islands.append(info)
        if info["indoor"] or params.allow_outdoor:
            chosen = int(lab)
            break
    if chosen == 0 and not islands:
        msg = describe("scene has no navigable island large enough for episodes", field="static_mesh",
                       expected=f"an island of radius >= {params.min_island_radius_m} m",
                       found=f"{n_islands} islands, largest {int(sizes.max())} cells "
                             f"({sizes.max() * cell * cell:.2f} m2)",
                       fix="check the stage floor, walls and furniture layout")
        raise ReplayError(msg)
    if chosen == 0:
        msg = describe("scene has no indoor navigable island", field="static_mesh",
                       expected=f"an island of radius >= {params.min_island_radius_m} m with > "
                                f"{params.outdoor_ceiling_fraction} of upward rays hitting a ceiling "
                                "or inside the region polygons",
                       found=[{k: i[k] for k in ("cells", "radius_m", "ceiling_fraction", "region_fraction")}
                              for i in islands[:5]],
                       fix="give the stage a ceiling or region polygons, or set allow_outdoor")
        raise ReplayError(msg)
    return NavGrid(origin=origin, cell=cell, floor_z=floor.astype(np.float32), labels=labels.astype(np.int32),
                   island=chosen, islands=islands, floor_level=level, snap_m=params.geodesic_snap_m)


def _island_info(rc: SceneRaycaster, labels: np.ndarray, lab: int, floor: np.ndarray, origin: np.ndarray,
                 cell: float, params: ReplayParams, regions: tuple) -> dict[str, Any]:
    """Size, radius and the two indoor fractions of island ``lab``."""
    cells = np.argwhere(labels == lab)
    centres = np.stack([origin[0] + (cells[:, 1] + 0.5) * cell, origin[1] + (cells[:, 0] + 0.5) * cell], axis=1)
    radius = float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max())
    base = {"label": lab, "cells": int(len(cells)), "area_m2": round(len(cells) * cell * cell, 4),
            "radius_m": round(radius, 4)}
    if radius < params.min_island_radius_m:
        return base
    # Evenly spaced cells instead of random ones: deterministic without a seed.
    pick = cells[np.unique(np.linspace(0, len(cells) - 1, min(params.outdoor_samples, len(cells))).astype(np.int64))]
    xy = np.stack([origin[0] + (pick[:, 1] + 0.5) * cell, origin[1] + (pick[:, 0] + 0.5) * cell], axis=1)
    z = floor[pick[:, 0], pick[:, 1]] + 0.05
    res = rc.cast(np.column_stack([xy, z]), np.tile([0.0, 0.0, 1.0], (len(xy), 1)))
    ceiling = float(np.isfinite(res["t"]).mean())
    region = 0.0
    if regions:
        inside = np.zeros(len(xy), dtype=bool)
        for r in regions:
            inside |= r.contains(xy)
        region = float(inside.mean())
    thr = params.outdoor_ceiling_fraction
    return {**base, "ceiling_fraction": round(ceiling, 4), "region_fraction": round(region, 4),
            "indoor": bool(ceiling > thr or (bool(regions) and region > thr))}
