"""Inspection viewpoints per receptacle (habitat-lab OVMM ``generate_viewpoints`` on CPU).

For each receptacle:

1. Candidates: a global lattice of ``viewpoint_cell`` (0.15 m) points over the receptacle's
   xy bounds expanded by ``viewpoint_max_distance`` (1.0 m). The lattice is anchored at
   the world origin so candidates do not depend on processing order.
2. Keep points whose grid cell is on the navigable island (habitat snaps to the island and
   rejects moves > cell/2 = 0.075 m; our cells are 0.05 m, so the containing cell is the
   snap) and within 1.0 m (xy) of the receptacle's footprint (its convex hull).
3. Camera at the floor height + ``camera_height`` (0.88 m), yawed at the centroid of the
   receptacle's surface samples; each tilt of ``tilts_deg`` is tried and the one that sees
   the most samples is kept as the pose's pitch.
4. Keep the point if it sees at least ``min_receptacle_view_fraction`` of the samples;
   sort by that fraction (ties by lattice order) and keep the best
   ``max_viewpoints_per_receptacle``.
"""

from __future__ import annotations

import math

import numpy as np

from .navgrid import NavGrid
from .tolerances import ReplayParams
from .visibility import Camera, SceneRaycaster, in_frustum, unoccluded_pairs


def camera_for(params: ReplayParams) -> Camera:
    """The inspection camera (hfov, vfov from the image aspect, depth range)."""
    return Camera(params.hfov_deg, params.vfov_deg, params.depth_min_m, params.depth_max_m)


def footprint_distance(vertices_xy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(m,) xy distance from points (m, 2) to the convex hull of ``vertices_xy`` (0 inside)."""
    import shapely

    hull = shapely.MultiPoint([tuple(p) for p in np.asarray(vertices_xy, dtype=np.float64)]).convex_hull
    return shapely.distance(hull, shapely.points(np.asarray(points, dtype=np.float64)))


def lattice_candidates(vertices_xy: np.ndarray, nav: NavGrid, params: ReplayParams) -> np.ndarray:
    """(m, 2) navigable lattice points within ``viewpoint_max_distance`` of the footprint."""
    step, reach = params.viewpoint_cell_m, params.viewpoint_max_distance_m
    lo = np.asarray(vertices_xy).min(axis=0) - reach
    hi = np.asarray(vertices_xy).max(axis=0) + reach
    ix = np.arange(math.ceil(lo[0] / step), math.floor(hi[0] / step) + 1)
    iy = np.arange(math.ceil(lo[1] / step), math.floor(hi[1] / step) + 1)
    gx, gy = np.meshgrid(ix * step, iy * step, indexing="xy")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[nav.is_navigable(pts)]
    if len(pts) == 0:
        return pts
    return pts[footprint_distance(vertices_xy, pts) <= reach + 1e-9]


def select_viewpoints(rc: SceneRaycaster, nav: NavGrid, params: ReplayParams, footprints: list[np.ndarray],
                      samples: list[tuple[np.ndarray, np.ndarray]]) -> tuple[list[np.ndarray], int]:
    """Kept viewpoints of every receptacle, all occlusion rays cast in one batch.

    Parameters
    ----------
    footprints : per receptacle, (v, 2) xy of its mesh vertices.
    samples : per receptacle, (points (s, 3), normals (s, 3)) surface samples.

    Returns
    -------
    poses : per receptacle, (k, 6) float array ``[x, y, z, yaw, pitch, fraction]`` sorted
        best first (k may be 0).
    rays : number of occlusion rays cast.
    """
    cam = camera_for(params)
    cand = [lattice_candidates(fp, nav, params) for fp in footprints]
    cams, pts, nrm, blocks, owner = [], [], [], [], []
    c_off = s_off = 0
    for r, ((p, n), c) in enumerate(zip(samples, cand, strict=True)):
        z = nav.floor_height(c) + params.camera_height_m if len(c) else np.zeros(0)
        cams.append(np.column_stack([c, z]) if len(c) else np.zeros((0, 3)))
        pts.append(p)
        nrm.append(n)
        blocks.append((np.arange(len(c)) + c_off, np.arange(len(p)) + s_off))
        owner.append(np.full(len(c), r))
        c_off += len(c)
        s_off += len(p)
    cams_a, pts_a, nrm_a = np.concatenate(cams), np.concatenate(pts), np.concatenate(nrm)
    owner_a = np.concatenate(owner).astype(np.int64)
    n_samp = np.array([len(p) for p, _ in samples], dtype=np.int64)
    centroid = np.array([p.mean(axis=0) if len(p) else np.zeros(3) for p, _ in samples])
    if len(cams_a) == 0:
        return [np.zeros((0, 6)) for _ in samples], 0
    d = centroid[owner_a] - cams_a
    yaw = np.arctan2(d[:, 1], d[:, 0])
    pv = unoccluded_pairs(rc, cams_a, pts_a, nrm_a, cam, params.sample_normal_offset_m, blocks=blocks)
    best = np.zeros(len(cams_a))
    best_pitch = np.zeros(len(cams_a))
    for tilt in params.tilts_deg:
        pitch = math.radians(tilt)
        ok = in_frustum(pv.rel, yaw, pitch, cam, index=pv.cam)
        count = np.bincount(pv.cam[ok], minlength=len(cams_a))
        frac = count / np.maximum(n_samp[owner_a], 1)
        better = frac > best + 1e-12  # first tilt wins ties: deterministic
        best[better], best_pitch[better] = frac[better], pitch
    out = []
    for r in range(len(samples)):
        idx = np.flatnonzero(owner_a == r)
        keep = idx[best[idx] >= params.min_receptacle_view_fraction]
        keep = keep[np.lexsort((keep, -best[keep]))][: params.max_viewpoints_per_receptacle]
        out.append(np.column_stack([cams_a[keep], yaw[keep], best_pitch[keep], best[keep]]))
    return out, pv.n_rays
