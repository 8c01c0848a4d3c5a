"""Physical replay: ``prepare(scene, params) -> SceneIndex``, the geometry every later stage uses.

:func:`prepare` is a pure function of the scene and the replay parameters (randomness
comes only from ``rng(params.replay_seed, "replay", scene_id, ...)``), so the stage
runner can cache its saved folder by content hash. It builds, in order:

1. a :class:`~evoworld_build.visibility.SceneRaycaster` over the stage and every furniture
   instance (one open3d geometry each);
2. the navigable floor (:func:`~evoworld_build.navgrid.build_navgrid`);
3. receptacle surface samples and the exclusions that need no physics
   (``filter_file_<list>`` when the scene's rec_filter file puts it in an excluding list,
   ``no_placeable_surface``, ``height_filtered``);
4. inspection viewpoints (:mod:`~evoworld_build.viewpoints`; ``no_valid_viewpoint``);
5. placement slots (:mod:`~evoworld_build.placement`; ``no_valid_placement``);
6. the visibility table slot x viewpoint (same receptacle) and slot exclusion
   ``not_visible_from_viewpoints`` when no viewpoint sees >= success_visible_fraction
   (receptacle exclusion ``no_visible_placement`` when no slot is left);
7. slot conflict pairs;
8. coverage bits: for every kept viewpoint and every coarse floor pose, which receptacle
   surface samples are visible.

Coverage bitsets are ``(n_views, n_samples)`` bool arrays over the samples of the *kept*
receptacles; ``coverage(bits, receptacle_id)`` turns one into the public coverage C and
``new_coverage(prev, bits, receptacle_id)`` into dC.
"""

from __future__ import annotations

import functools
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from . import navgrid, placement, viewpoints, visibility
from .errors import ReplayError, describe
from .hssd import FILTER_EXCLUDING
from .parquet_io import atomic_path, atomic_write_bytes, atomic_write_json, canonical_json
from .scene import Scene
from .seeding import rng
from .tolerances import ReplayParams, load_params, params_from_dict

FORMAT = "evoworld-scene-index"
FORMAT_VERSION = "1"
_FILES = ("index.json", "nav.npz", "mesh.npz", "samples.npz", "coverage.npz", "receptacles.parquet",
          "slots.parquet", "slot_exclusions.parquet", "viewpoints.parquet", "visibility.parquet",
          "conflicts.parquet")


def raycaster_for(scene: Scene, params: ReplayParams) -> visibility.SceneRaycaster:
    """Stage + every furniture instance (scene order), one part each."""
    parts = [("stage", scene.static_mesh)]
    for f in scene.furniture:
        if len(f.mesh.faces):
            parts.append((f.instance_id, f.mesh))
    return visibility.SceneRaycaster.from_parts(parts, ray_batch=params.ray_batch)


# -- the index ----------------------------------------------------------------------------

@dataclass
class SceneIndex:
    """Prepared replay geometry of one scene (see the module docstring for the pipeline).

    Tables (pandas DataFrames, one row each):

    - ``receptacles``: receptacle_id, name, kind, parent_id, region_id, status
      (``kept``/``excluded``), reason (empty when kept), n_samples, sample_start (into the
      sample arrays; -1 when excluded), area_m2, height_m (above the floor level),
      n_viewpoints, n_slots, rejections (JSON of placement rejection counts).
    - ``slots``: slot_id, receptacle_id, parent_id, region_id, size_class, x, y, z (centre of
      the object's bottom face, metres), yaw (rad), ext_x, ext_y, ext_z (box extents),
      settle_shift_m, best_visible_fraction, n_success_viewpoints.
    - ``slot_exclusions``: the same columns for slots dropped, plus reason.
    - ``viewpoints``: viewpoint_id, receptacle_id, x, y, z (camera centre), yaw, pitch (rad),
      receptacle_fraction (fraction of its receptacle's samples it sees), rank (0 = best).
    - ``visibility``: slot_id, viewpoint_id, visible_fraction (viewpoints of the slot's own
      receptacle only; use :meth:`object_visible_fraction` for any other pose).
    - ``conflicts``: slot_a, slot_b: slots whose boxes overlap (never fill both).

    Arrays: ``sample_points``/``sample_normals`` (n_samples, 3) receptacle surface samples;
    ``sample_receptacle`` (n_samples,) row of ``receptacles``; ``viewpoint_cover``
    (n_viewpoints, n_samples) bool; ``coarse_poses`` (n_poses, 5) x, y, z, yaw, pitch and
    ``coarse_cover`` (n_poses, n_samples) bool.
    """

    scene_id: str
    params: ReplayParams
    nav: navgrid.NavGrid
    raycaster: visibility.SceneRaycaster
    receptacles: pd.DataFrame
    slots: pd.DataFrame
    slot_exclusions: pd.DataFrame
    viewpoints: pd.DataFrame
    visibility: pd.DataFrame
    conflicts: pd.DataFrame
    sample_points: np.ndarray
    sample_normals: np.ndarray
    sample_receptacle: np.ndarray
    viewpoint_cover: np.ndarray
    coarse_poses: np.ndarray
    coarse_cover: np.ndarray
    counts: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)  # not saved: not deterministic

    # -- navigation ------------------------------------------------------------------------

    def geodesic(self, a_xy: np.ndarray, b_xy: np.ndarray) -> float:
        """Geodesic metres on the navigable floor (inf when unreachable or off the floor)."""
        return self.nav.geodesic(a_xy, b_xy)

    def shortest_path(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """(k, 2) xy waypoints from a to b; empty when unreachable."""
        return self.nav.shortest_path(a_xy, b_xy)

    def distance_field(self, sources_xy: np.ndarray) -> np.ndarray:
        """(ny, nx) geodesic metres to the nearest source; index with :meth:`world_to_cell`."""
        return self.nav.distance_field(sources_xy)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        return self.nav.world_to_cell(xy)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        return self.nav.cell_to_world(rc)

    def is_navigable(self, xy: np.ndarray) -> np.ndarray:
        return self.nav.is_navigable(xy)

    # -- receptacles, slots, viewpoints ------------------------------------------------------

    def kept_receptacles(self) -> list[str]:
        return self.receptacles.loc[self.receptacles.status == "kept", "receptacle_id"].tolist()

    def excluded_receptacles(self) -> pd.DataFrame:
        """receptacle_id and reason of every excluded receptacle."""
        return self.receptacles.loc[self.receptacles.status == "excluded", ["receptacle_id", "reason"]]

    def slots_for(self, receptacle_id: str, size_class: str | None = None) -> pd.DataFrame:
        s = self.slots[self.slots.receptacle_id == receptacle_id]
        return s if size_class is None else s[s.size_class == size_class]

    def conflicting_slots(self, slot_id: str) -> list[str]:
        """Slots that overlap ``slot_id`` (sorted)."""
        c = self.conflicts
        out = set(c.loc[c.slot_a == slot_id, "slot_b"]) | set(c.loc[c.slot_b == slot_id, "slot_a"])
        return sorted(out)

    def viewpoints_for(self, receptacle_id: str) -> pd.DataFrame:
        return self.viewpoints[self.viewpoints.receptacle_id == receptacle_id]

    def visible_fraction(self, slot_id: str, viewpoint_id: str) -> float:
        """Tabled visible fraction (NaN when the pair is not in the table)."""
        v = self.visibility
        hit = v[(v.slot_id == slot_id) & (v.viewpoint_id == viewpoint_id)]
        return float(hit.visible_fraction.iloc[0]) if len(hit) else float("nan")

    def success_viewpoints(self, slot_id: str) -> list[str]:
        """Viewpoints of the slot's receptacle from which >= success_visible_fraction is visible."""
        v = self.visibility
        sel = (v.slot_id == slot_id) & (v.visible_fraction >= self.params.success_visible_fraction)
        return v.loc[sel, "viewpoint_id"].tolist()

    def size_class_for(self, extents: np.ndarray) -> str | None:
        """Smallest size class whose box holds an object of bounding ``extents`` (x, y, z)."""
        e = np.asarray(extents, dtype=np.float64)
        foot = np.sort(e[:2])
        for name, dims in self.params.size_classes:
            if (foot <= np.sort(np.asarray(dims[:2])) + 1e-9).all() and e[2] <= dims[2] + 1e-9:
                return name
        return None

    # -- coverage ---------------------------------------------------------------------------

    def receptacle_samples(self, receptacle_id: str) -> slice:
        row = self.receptacles[self.receptacles.receptacle_id == receptacle_id]
        if row.empty or row.status.iloc[0] != "kept":
            msg = describe("receptacle is not kept in this SceneIndex", record=receptacle_id,
                           expected="a kept receptacle id", found=receptacle_id)
            raise ReplayError(msg)
        start, n = int(row.sample_start.iloc[0]), int(row.n_samples.iloc[0])
        return slice(start, start + n)

    def coverage(self, bits: np.ndarray, receptacle_id: str) -> float:
        """Coverage C in [0, 1]: fraction of the receptacle's samples set in ``bits`` (n_samples,)."""
        return float(np.asarray(bits, dtype=bool)[self.receptacle_samples(receptacle_id)].mean())

    def new_coverage(self, prev_bits: np.ndarray, bits: np.ndarray, receptacle_id: str) -> float:
        """New coverage dC: fraction of the receptacle's samples in ``bits`` but not ``prev_bits``."""
        sl = self.receptacle_samples(receptacle_id)
        return float((np.asarray(bits, bool)[sl] & ~np.asarray(prev_bits, bool)[sl]).mean())

    def sufficiently_covered(self, bits: np.ndarray, receptacle_id: str) -> bool:
        """C >= inspection_coverage (0.70, paper): a sufficiently covered inspection."""
        return self.coverage(bits, receptacle_id) >= self.params.inspection_coverage

    def is_new_evidence(self, prev_bits: np.ndarray, bits: np.ndarray, receptacle_id: str) -> bool:
        """dC > new_coverage_min (0.05, paper): the view may create a new negative update."""
        return self.new_coverage(prev_bits, bits, receptacle_id) > self.params.new_coverage_min

    def viewpoint_coverage(self, viewpoint_id: str) -> np.ndarray:
        """(n_samples,) bool samples seen from a kept viewpoint."""
        idx = np.flatnonzero(self.viewpoints.viewpoint_id.to_numpy() == viewpoint_id)
        if len(idx) != 1:
            msg = describe("unknown viewpoint", record=viewpoint_id, expected="a viewpoint_id", found=viewpoint_id)
            raise ReplayError(msg)
        return self.viewpoint_cover[idx[0]]

    def coarse_pose_index(self, x: float, y: float, yaw: float) -> int:
        """Index of the coarse pose nearest in position, then heading (-1 if none)."""
        if len(self.coarse_poses) == 0:
            return -1
        d2 = (self.coarse_poses[:, 0] - x) ** 2 + (self.coarse_poses[:, 1] - y) ** 2
        near = np.flatnonzero(d2 <= d2.min() + 1e-12)
        dyaw = np.abs((self.coarse_poses[near, 3] - yaw + math.pi) % (2 * math.pi) - math.pi)
        return int(near[np.argmin(dyaw)])

    def coarse_coverage(self, x: float, y: float, yaw: float) -> np.ndarray:
        """(n_samples,) bool coverage of the nearest precomputed coarse floor pose."""
        i = self.coarse_pose_index(x, y, yaw)
        return self.coarse_cover[i] if i >= 0 else np.zeros(len(self.sample_points), dtype=bool)

    def coverage_from_pose(self, pose: np.ndarray) -> np.ndarray:
        """(n_samples,) bool live ray-cast coverage from any pose ``(x, y, z, yaw, pitch)``."""
        return visibility.pose_visible(self.raycaster, pose, self.sample_points, self.sample_normals,
                                       viewpoints.camera_for(self.params), self.params.sample_normal_offset_m,
                                       groups=_sample_groups(self.sample_receptacle))

    def path_poses(self, path_xy: np.ndarray, step: float | None = None) -> np.ndarray:
        """(n, 5) camera poses every ``step`` metres (default: the coarse spacing) along a
        polyline (k, 2), looking along the direction of travel, pitch 0, at camera height."""
        path = np.atleast_2d(np.asarray(path_xy, dtype=np.float64))[:, :2]
        step = step or self.params.coarse_pose_spacing_m
        if len(path) < 2:
            return np.zeros((0, 5))
        seg = np.diff(path, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        keep = seg_len > 1e-9
        path = np.vstack([path[:1], path[1:][keep]])
        seg, seg_len = seg[keep], seg_len[keep]
        if len(seg) == 0:
            return np.zeros((0, 5))
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        s = np.append(np.arange(0.0, cum[-1], step), cum[-1])
        k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
        xy = path[k] + seg[k] * ((s - cum[k]) / seg_len[k])[:, None]
        yaw = np.arctan2(seg[k, 1], seg[k, 0])
        z = self.nav.floor_height(xy) + self.params.camera_height_m
        return np.column_stack([xy, z, yaw, np.zeros(len(xy))])

    def path_coverage(self, path_xy: np.ndarray, step: float | None = None, *, live: bool = True) -> np.ndarray:
        """(n_samples,) bool union of what the views along a path see.

        ``live`` ray-casts every pose of :meth:`path_poses` (one batch); otherwise the
        nearest precomputed coarse pose stands in for each.
        """
        poses = self.path_poses(path_xy, step)
        out = np.zeros(len(self.sample_points), dtype=bool)
        if len(poses) == 0:
            return out
        poses = poses[np.isfinite(poses[:, 2])]  # off-floor poses see nothing
        if live:
            bits, _ = _cover(self.raycaster, poses, self.sample_points, self.sample_normals,
                             viewpoints.camera_for(self.params), self.params, _sample_groups(self.sample_receptacle))
            return bits.any(axis=0)
        for p in poses:
            out |= self.coarse_coverage(p[0], p[1], p[3])
        return out

    def object_visible_fraction(self, pose: np.ndarray, slot_id: str | None = None, *,
                                box: tuple[float, float, float, float, np.ndarray] | None = None) -> float:
        """Ground-truth visible fraction of a slot's box (or ``box=(x, y, z, yaw, extents)``) from ``pose``."""
        if slot_id is not None:
            row = self.slots[self.slots.slot_id == slot_id]
            if row.empty:
                msg = describe("unknown slot", record=slot_id, expected="a slot_id of this SceneIndex", found=slot_id)
                raise ReplayError(msg)
            r = row.iloc[0]
            box = (r.x, r.y, r.z, r.yaw, np.array([r.ext_x, r.ext_y, r.ext_z]))
        if box is None:
            msg = "object_visible_fraction needs a slot_id or a box"
            raise ReplayError(msg)
        pts, nrm = object_samples(self.params, self.scene_id, *box)
        vis = visibility.pose_visible(self.raycaster, pose, pts, nrm, viewpoints.camera_for(self.params),
                                      self.params.sample_normal_offset_m)
        return float(vis.mean())

    # -- persistence --------------------------------------------------------------------------

    def save(self, folder: str | Path) -> Path:
        """Write the index into ``folder`` (atomic per file; deterministic bytes)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        rc = self.raycaster
        _write_npz(folder / "nav.npz", floor_z=self.nav.floor_z, labels=self.nav.labels)
        _write_npz(folder / "mesh.npz", vertices=rc.vertices, faces=rc.faces, face_part=rc.face_part)
        _write_npz(folder / "samples.npz", points=self.sample_points, normals=self.sample_normals,
                   receptacle=self.sample_receptacle)
        _write_npz(folder / "coverage.npz", viewpoint_cover=np.packbits(self.viewpoint_cover, axis=1),
                   coarse_poses=self.coarse_poses, coarse_cover=np.packbits(self.coarse_cover, axis=1),
                   n_samples=np.array([len(self.sample_points)]))
        for name in ("receptacles", "slots", "slot_exclusions", "viewpoints", "visibility", "conflicts"):
            _write_parquet(folder / f"{name}.parquet", getattr(self, name))
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "scene_id": self.scene_id,
               "params": self.params.to_dict(), "params_digest": self.params.digest(),
               "nav": self.nav.meta(), "parts": rc.names, "counts": self.counts}
        atomic_write_json(folder / "index.json", doc)
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> SceneIndex:
        """Read a folder written by :meth:`save` (raises ReplayError naming the bad file)."""
        folder = Path(folder)
        missing = [f for f in _FILES if not (folder / f).is_file()]
        if missing:
            msg = describe("SceneIndex folder is incomplete", file=folder, expected=list(_FILES), found=missing,
                           fix="re-run `evoworld scene prepare`")
            raise ReplayError(msg)
        doc = json.loads((folder / "index.json").read_text(encoding="utf-8"))
        if doc.get("format") != FORMAT or doc.get("format_version") != FORMAT_VERSION:
            msg = describe("not a SceneIndex of this version", file=folder / "index.json", field="format_version",
                           expected=f"{FORMAT} v{FORMAT_VERSION}", found=f"{doc.get('format')} v{doc.get('format_version')}")
            raise ReplayError(msg)
        params = params_from_dict(doc["params"], where=str(folder / "index.json"))
        nav_a = np.load(folder / "nav.npz")
        nav = navgrid.NavGrid.from_arrays(doc["nav"], nav_a["floor_z"], nav_a["labels"])
        mesh = np.load(folder / "mesh.npz")
        rc = visibility.SceneRaycaster(doc["parts"], mesh["vertices"], mesh["faces"], mesh["face_part"],
                                       ray_batch=params.ray_batch)
        smp = np.load(folder / "samples.npz")
        cov = np.load(folder / "coverage.npz")
        n_s = int(cov["n_samples"][0])
        tables = {n: pq.read_table(folder / f"{n}.parquet").to_pandas()
                  for n in ("receptacles", "slots", "slot_exclusions", "viewpoints", "visibility", "conflicts")}
        return cls(scene_id=doc["scene_id"], params=params, nav=nav, raycaster=rc, **tables,
                   sample_points=smp["points"], sample_normals=smp["normals"], sample_receptacle=smp["receptacle"],
                   viewpoint_cover=np.unpackbits(cov["viewpoint_cover"], axis=1, count=n_s).astype(bool),
                   coarse_poses=cov["coarse_poses"],
                   coarse_cover=np.unpackbits(cov["coarse_cover"], axis=1, count=n_s).astype(bool),
                   counts=doc["counts"])


def _write_npz(path: Path, **arrays: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # zip entries carry a fixed 1980 timestamp: deterministic
    atomic_write_bytes(path, buf.getvalue())


def _write_parquet(path: Path, df: pd.DataFrame) -> None:
    table = pa.Table.from_pandas(df.reset_index(drop=True), preserve_index=False)
    table = table.replace_schema_metadata({b"evoworld": canonical_json({"format": FORMAT}).encode()})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


# -- sampling helpers ------------------------------------------------------------------------

def object_samples(params: ReplayParams, scene_id: str, x: float, y: float, z: float, yaw: float,
                   extents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame surface samples (points, normals) of a Z-rotated box resting at (x, y, z)."""
    ext = np.asarray(extents, dtype=np.float64)
    pts, nrm = _local_box_samples(params.replay_seed, params.object_samples, ",".join(f"{e:.4f}" for e in ext))
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return pts @ rot.T + np.array([x, y, z]), nrm @ rot.T


@functools.lru_cache(maxsize=64)
def _local_box_samples(seed: int, n: int, key: str) -> tuple[np.ndarray, np.ndarray]:
    """Box-frame samples of one box size (same for every slot of that size: one stream per size)."""
    ext = np.array([float(v) for v in key.split(",")])
    pts, nrm = visibility.box_surface_samples(ext, n, rng(seed, "replay", "object-samples", key))
    pts.flags.writeable = False
    nrm.flags.writeable = False
    return pts, nrm


def _receptacle_samples(scene: Scene, rec, tri: np.ndarray, params: ReplayParams) -> tuple[np.ndarray, np.ndarray, float]:
    area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    n = int(np.clip(round(area * params.receptacle_samples_per_m2), params.receptacle_samples_min,
                    params.receptacle_samples_max))
    pts, _ = visibility.sample_triangles(tri, n, rng(params.replay_seed, "replay", scene.scene_id, "samples",
                                                     rec.receptacle_id))
    up = np.asarray(rec.up, dtype=np.float64)
    pts = pts + params.receptacle_sample_lift_m * up / np.linalg.norm(up)
    nrm = np.zeros_like(pts)  # zero normal: a point in space, seen from any direction
    return pts, nrm, area


# -- prepare ----------------------------------------------------------------------------------

def prepare(scene: Scene, params: ReplayParams | None = None) -> SceneIndex:
    """Prepare the replay geometry of ``scene`` (pure function of scene and params).

    Raises
    ------
    ReplayError
        When the scene has no navigable indoor island; receptacle-level problems are
        recorded as exclusions with their reason instead.
    """
    params = params or load_params()
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    t0 = time.perf_counter()
    rc = raycaster_for(scene, params)
    nav = navgrid.build_navgrid(rc, params, scene.regions)
    timings["navgrid_s"] = time.perf_counter() - t0

    # Receptacles: samples and the exclusions that need no physics.
    t0 = time.perf_counter()
    recs = list(scene.receptacles)
    status: dict[str, str] = {}
    info: dict[str, dict[str, Any]] = {}
    samples: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for rec in recs:
        rid = rec.receptacle_id
        if rid in info:
            msg = describe("duplicate receptacle id", file=scene.source_path, record=rid,
                           expected="unique receptacle ids", found=rid)
            raise ReplayError(msg)
        if rec.status in FILTER_EXCLUDING:  # the scene's rec_filter file already excludes it
            info[rid] = {"height_m": float("nan"), "area_m2": 0.0, "rejections": {}}
            status[rid] = f"filter_file_{rec.status}"
            continue
        tri = placement.placeable_triangles(rec)
        height = float(rec.mesh.bounds[0, 2] - nav.floor_level) if len(rec.mesh.vertices) else float("nan")
        info[rid] = {"height_m": height, "area_m2": 0.0, "rejections": {}}
        if len(tri) == 0:
            status[rid] = "no_placeable_surface"
            continue
        pts, nrm, area = _receptacle_samples(scene, rec, tri, params)
        info[rid]["area_m2"] = area
        if height > params.max_receptacle_height_m:
            status[rid] = "height_filtered"
            continue
        samples[rid] = (pts, nrm)
        status[rid] = ""
    timings["samples_s"] = time.perf_counter() - t0

    # Viewpoints.
    t0 = time.perf_counter()
    cand = [r for r in recs if status[r.receptacle_id] == ""]
    vp_poses, vp_rays = viewpoints.select_viewpoints(
        rc, nav, params, [np.asarray(r.mesh.vertices)[:, :2] for r in cand], [samples[r.receptacle_id] for r in cand])
    vps: dict[str, np.ndarray] = {}
    for r, poses in zip(cand, vp_poses, strict=True):
        if len(poses) == 0:
            status[r.receptacle_id] = "no_valid_viewpoint"
        else:
            vps[r.receptacle_id] = poses
    timings["viewpoints_s"] = time.perf_counter() - t0

    # Placement slots.
    t0 = time.perf_counter()
    pstats = placement.PlacementStats()
    cand = [r for r in recs if status[r.receptacle_id] == ""]
    slots, unstable = placement.place_all(scene, cand, rc, params, params.replay_seed, pstats)
    region_of = _region_lookup(scene)
    for s in slots + unstable:
        if s["region_id"] is None:  # stage receptacles: the region under the slot
            s["region_id"] = region_of(s["x"], s["y"])
    for r in cand:
        info[r.receptacle_id]["rejections"] = pstats.per_receptacle.get(r.receptacle_id, {})
        if not any(s["receptacle_id"] == r.receptacle_id for s in slots):
            status[r.receptacle_id] = "no_valid_placement"
    timings["placement_s"] = time.perf_counter() - t0

    # Slot visibility from the viewpoints of the slot's receptacle.
    t0 = time.perf_counter()
    slots = [s for s in slots if status[s["receptacle_id"]] == ""]
    vis_rows, best, n_ok, vis_rays = _slot_visibility(rc, scene, slots, vps, params)
    excluded_slots = [{**s, "reason": "unstable_in_settle"} for s in unstable]
    kept_slots = []
    for i, s in enumerate(slots):
        s["best_visible_fraction"], s["n_success_viewpoints"] = float(best[i]), int(n_ok[i])
        if n_ok[i] == 0:
            excluded_slots.append({**s, "reason": "not_visible_from_viewpoints"})
        else:
            kept_slots.append(s)
    for r in cand:
        if status[r.receptacle_id] == "" and not any(s["receptacle_id"] == r.receptacle_id for s in kept_slots):
            status[r.receptacle_id] = "no_visible_placement"
    kept_slots = [s for s in kept_slots if status[s["receptacle_id"]] == ""]
    _number_slots(kept_slots)
    _number_slots(excluded_slots, prefix="x")
    slot_id_of = {id(s): s["slot_id"] for s in kept_slots}
    timings["slot_visibility_s"] = time.perf_counter() - t0

    # Tables.
    kept_recs = [r for r in recs if status[r.receptacle_id] == ""]
    sample_start, pts_l, nrm_l, owner_l, off = {}, [], [], [], 0
    rec_rows = []
    row_of = {r.receptacle_id: i for i, r in enumerate(recs)}
    for r in kept_recs:
        p, n = samples[r.receptacle_id]
        sample_start[r.receptacle_id] = off
        pts_l.append(p)
        nrm_l.append(n)
        owner_l.append(np.full(len(p), row_of[r.receptacle_id], dtype=np.int32))
        off += len(p)
    sample_points = np.concatenate(pts_l) if pts_l else np.zeros((0, 3))
    sample_normals = np.concatenate(nrm_l) if nrm_l else np.zeros((0, 3))
    sample_owner = np.concatenate(owner_l) if owner_l else np.zeros(0, dtype=np.int32)
    vp_rows = []
    for r in kept_recs:
        for k, pose in enumerate(vps[r.receptacle_id]):
            vp_rows.append({"viewpoint_id": _vp_id(r.receptacle_id, k), "receptacle_id": r.receptacle_id,
                            "x": pose[0], "y": pose[1], "z": pose[2], "yaw": pose[3], "pitch": pose[4],
                            "receptacle_fraction": pose[5], "rank": k})
    for r in recs:
        rid = r.receptacle_id
        kept = status[rid] == ""
        rec_rows.append({
            "receptacle_id": rid, "name": r.name, "kind": r.kind, "parent_id": r.parent_id,
            "region_id": r.region_id, "status": "kept" if kept else "excluded", "reason": status[rid],
            "n_samples": len(samples[rid][0]) if kept else 0, "sample_start": sample_start.get(rid, -1),
            "area_m2": info[rid]["area_m2"], "height_m": info[rid]["height_m"],
            "n_viewpoints": len(vps.get(rid, ())) if kept else 0,
            "n_slots": sum(1 for s in kept_slots if s["receptacle_id"] == rid),
            "rejections": json.dumps(info[rid]["rejections"], sort_keys=True)})
    vis_si, vis_k, vis_f = vis_rows
    sid_of_index = [slot_id_of.get(id(s)) for s in slots]
    keep = np.array([sid_of_index[i] is not None for i in vis_si], dtype=bool)
    vis_df = pd.DataFrame({
        "slot_id": [sid_of_index[i] for i in vis_si[keep]],
        "viewpoint_id": [_vp_id(slots[i]["receptacle_id"], int(k)) for i, k in zip(vis_si[keep], vis_k[keep],
                                                                                  strict=True)],
        "visible_fraction": vis_f[keep].astype(np.float64)}, columns=["slot_id", "viewpoint_id", "visible_fraction"])
    pairs = placement.conflicts(kept_slots)
    conf_df = pd.DataFrame({"slot_a": [kept_slots[i]["slot_id"] for i in pairs[:, 0]],
                            "slot_b": [kept_slots[j]["slot_id"] for j in pairs[:, 1]]}, columns=["slot_a", "slot_b"])

    # Coverage bits: kept viewpoints and coarse floor poses over all kept receptacle samples.
    t0 = time.perf_counter()
    cam = viewpoints.camera_for(params)
    vp_arr = np.array([[v["x"], v["y"], v["z"], v["yaw"], v["pitch"]] for v in vp_rows]).reshape(-1, 5)
    groups = _sample_groups(sample_owner)
    viewpoint_cover, cov_rays = _cover(rc, vp_arr, sample_points, sample_normals, cam, params, groups)
    coarse = coarse_poses(nav, params)
    coarse_cover, coarse_rays = _cover_lattice(rc, coarse, params.coarse_headings, sample_points, sample_normals,
                                               cam, params)
    timings["coverage_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all

    counts = {
        "receptacles": len(recs), "receptacles_kept": len(kept_recs),
        "exclusions": dict(sorted(pd.Series([s for s in status.values() if s]).value_counts().items())),
        "slots": len(kept_slots), "slots_excluded": len(excluded_slots), "conflicts": int(len(pairs)),
        "viewpoints": len(vp_rows), "samples": int(len(sample_points)), "coarse_poses": int(len(coarse)),
        "navigable_cells": int(nav.navigable.sum()), "placement_candidates": pstats.candidates,
        "collision_checks": pstats.collision_checks, "settle_bodies": pstats.settle_bodies,
        "placement_rejections": dict(sorted(pstats.rejected.items())),
        "rays": {"viewpoints": int(vp_rays), "slot_visibility": int(vis_rays), "viewpoint_cover": int(cov_rays),
                 "coarse_cover": int(coarse_rays)},
    }
    timings.update({"collision_s": pstats.collision_seconds, "settle_s": pstats.settle_seconds,
                    "raycast_s": rc.stats.seconds, "rays_total": float(rc.stats.rays)})
    return SceneIndex(
        scene_id=scene.scene_id, params=params, nav=nav, raycaster=rc,
        receptacles=pd.DataFrame(rec_rows), slots=_slot_frame(kept_slots),
        slot_exclusions=_slot_frame(excluded_slots, with_reason=True),
        viewpoints=pd.DataFrame(vp_rows, columns=["viewpoint_id", "receptacle_id", "x", "y", "z", "yaw", "pitch",
                                                  "receptacle_fraction", "rank"]),
        visibility=vis_df, conflicts=conf_df, sample_points=sample_points, sample_normals=sample_normals,
        sample_receptacle=sample_owner, viewpoint_cover=viewpoint_cover, coarse_poses=coarse,
        coarse_cover=coarse_cover, counts=counts, timings=timings)


def _sample_groups(owner: np.ndarray) -> list[np.ndarray]:
    """Sample indices per receptacle (samples of one receptacle are contiguous)."""
    if len(owner) == 0:
        return []
    cuts = np.flatnonzero(np.diff(owner)) + 1
    return np.split(np.arange(len(owner)), cuts)


def _vp_id(receptacle_id: str, k: int) -> str:
    return f"{receptacle_id}#vp{k:02d}"


def _region_lookup(scene: Scene):
    def region_of(x: float, y: float) -> str | None:
        return scene.region_of(np.array([[x, y]]))[0]
    return region_of


def _number_slots(slots: list[dict], prefix: str = "") -> None:
    """Ids ``<receptacle>#<class>#<k>`` numbered in placement order within (receptacle, class)."""
    seen: dict[tuple[str, str], int] = {}
    for s in slots:
        key = (s["receptacle_id"], s["size_class"])
        k = seen.get(key, 0)
        seen[key] = k + 1
        s["slot_id"] = f"{s['receptacle_id']}#{s['size_class']}#{prefix}{k}"


_SLOT_COLUMNS = ["slot_id", "receptacle_id", "parent_id", "region_id", "size_class", "x", "y", "z", "yaw",
                 "ext_x", "ext_y", "ext_z", "settle_shift_m", "best_visible_fraction", "n_success_viewpoints"]


def _slot_frame(slots: list[dict], with_reason: bool = False) -> pd.DataFrame:
    rows = []
    for s in slots:
        row = {k: s.get(k) for k in _SLOT_COLUMNS if not k.startswith("ext_")}
        row["ext_x"], row["ext_y"], row["ext_z"] = s["extents"]
        row["best_visible_fraction"] = float(s.get("best_visible_fraction", 0.0))
        row["n_success_viewpoints"] = int(s.get("n_success_viewpoints", 0))
        if with_reason:
            row["reason"] = s["reason"]
        rows.append(row)
    cols = _SLOT_COLUMNS + (["reason"] if with_reason else [])
    df = pd.DataFrame(rows, columns=cols)
    for c in ("x", "y", "z", "yaw", "ext_x", "ext_y", "ext_z", "settle_shift_m", "best_visible_fraction"):
        df[c] = df[c].astype(np.float64)
    df["n_success_viewpoints"] = df["n_success_viewpoints"].astype(np.int64)
    return df


def _slot_visibility(rc: visibility.SceneRaycaster, scene: Scene, slots: list[dict], vps: dict[str, np.ndarray],
                     params: ReplayParams) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray,
                                                    np.ndarray, int]:
    """Visible fraction of every slot's box from every viewpoint of its receptacle (one batch).

    Returns ``(slot index, viewpoint rank, fraction)`` arrays, the best fraction and the
    number of success viewpoints per slot, and the rays cast.
    """
    cam = viewpoints.camera_for(params)
    vp_keys = sorted(vps)
    vp_off = {}
    cams = []
    off = 0
    for rid in vp_keys:
        vp_off[rid] = off
        cams.append(vps[rid][:, :5])
        off += len(vps[rid])
    if not slots or not cams:
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        return empty, np.zeros(len(slots)), np.zeros(len(slots), dtype=np.int64), 0
    cams_a = np.concatenate(cams)
    pts, nrm, owner = [], [], []
    by_rec: dict[str, list[np.ndarray]] = {}
    s_off = 0
    for i, s in enumerate(slots):
        p, n = object_samples(params, scene.scene_id, s["x"], s["y"], s["z"], s["yaw"], np.asarray(s["extents"]))
        pts.append(p)
        nrm.append(n)
        owner.append(np.full(len(p), i))
        by_rec.setdefault(s["receptacle_id"], []).append(np.arange(s_off, s_off + len(p)))
        s_off += len(p)
    # One dense block per receptacle: its viewpoints x the samples of all its slots.
    blocks = [(np.arange(vp_off[rid], vp_off[rid] + len(vps[rid])), np.concatenate(idx))
              for rid, idx in sorted(by_rec.items())]
    pts_a, nrm_a, owner_a = np.concatenate(pts), np.concatenate(nrm), np.concatenate(owner)
    pv = visibility.unoccluded_pairs(rc, cams_a[:, :3], pts_a, nrm_a, cam, params.sample_normal_offset_m,
                                     blocks=blocks, frusta=cams_a[:, 3:5])
    n_slots = len(slots)
    counts = np.bincount(pv.cam * n_slots + owner_a[pv.sample], minlength=len(cams_a) * n_slots)
    counts = counts.reshape(len(cams_a), n_slots)
    best = np.zeros(n_slots)
    n_ok = np.zeros(n_slots, dtype=np.int64)
    si, vk, fr = [], [], []
    for i, s in enumerate(slots):
        rid = s["receptacle_id"]
        v0 = vp_off[rid]
        frac = counts[v0:v0 + len(vps[rid]), i] / params.object_samples
        si.append(np.full(len(frac), i))
        vk.append(np.arange(len(frac)))
        fr.append(frac)
        best[i] = frac.max() if len(frac) else 0.0
        n_ok[i] = int((frac >= params.success_visible_fraction).sum())
    return (np.concatenate(si), np.concatenate(vk), np.concatenate(fr)), best, n_ok, pv.n_rays


def coarse_poses(nav: navgrid.NavGrid, params: ReplayParams) -> np.ndarray:
    """(n, 5) poses x, y, z, yaw, pitch=0 on a world-anchored lattice of the navigable floor."""
    step = params.coarse_pose_spacing_m
    cells = np.argwhere(nav.navigable)
    if len(cells) == 0:
        return np.zeros((0, 5))
    xy = nav.cell_to_world(cells)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    gx, gy = np.meshgrid(np.arange(math.ceil(lo[0] / step), math.floor(hi[0] / step) + 1) * step,
                         np.arange(math.ceil(lo[1] / step), math.floor(hi[1] / step) + 1) * step, indexing="xy")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[nav.is_navigable(pts)]
    z = nav.floor_height(pts) + params.camera_height_m
    yaws = np.arange(params.coarse_headings) * (2 * math.pi / params.coarse_headings)
    n = len(pts)
    return np.column_stack([np.repeat(pts, len(yaws), axis=0), np.repeat(z, len(yaws)),
                            np.tile(yaws, n), np.zeros(n * len(yaws))])


def _cover(rc: visibility.SceneRaycaster, poses: np.ndarray, points: np.ndarray, normals: np.ndarray,
           cam: visibility.Camera, params: ReplayParams,
           groups: list[np.ndarray] | None = None) -> tuple[np.ndarray, int]:
    """(n_poses, n_samples) bool coverage of arbitrary poses (each with its own frustum).

    ``groups`` (sample indices per receptacle) let :func:`visibility.frustum_blocks` skip
    receptacles a pose cannot see at all.
    """
    out = np.zeros((len(poses), len(points)), dtype=bool)
    if len(poses) == 0 or len(points) == 0:
        return out, 0
    blocks = visibility.frustum_blocks(poses[:, :3], poses[:, 3:5], points, groups, cam) if groups else None
    pv = visibility.unoccluded_pairs(rc, poses[:, :3], points, normals, cam, params.sample_normal_offset_m,
                                     frusta=poses[:, 3:5], blocks=blocks)
    out[pv.cam, pv.sample] = True
    return out, pv.n_rays


def _cover_lattice(rc: visibility.SceneRaycaster, poses: np.ndarray, headings: int, points: np.ndarray,
                   normals: np.ndarray, cam: visibility.Camera, params: ReplayParams) -> tuple[np.ndarray, int]:
    """Coverage of :func:`coarse_poses` (``headings`` consecutive poses share a centre).

    One occlusion ray per (centre, sample); each heading's frustum is then a cheap test
    with one shared axis triple, so 12 headings cost one cast.
    """
    out = np.zeros((len(poses), len(points)), dtype=bool)
    if len(poses) == 0 or len(points) == 0:
        return out, 0
    centres = poses[::headings, :3]
    pv = visibility.unoccluded_pairs(rc, centres, points, normals, cam, params.sample_normal_offset_m)
    rel = pv.rel.astype(np.float64)
    for k in range(headings):
        yaw, pitch = float(poses[k, 3]), float(poses[k, 4])
        ok = visibility.in_frustum(rel, yaw, pitch, cam)
        out[pv.cam[ok] * headings + k, pv.sample[ok]] = True
    return out, pv.n_rays
