"""Ray-cast visibility with open3d's ``RaycastingScene``: who sees which surface samples.

Camera convention (shared with :mod:`frames`): world frame, Z up; a pose is
``(x, y, z, yaw, pitch)`` in metres and radians, yaw about +Z from the +X axis, pitch
positive looking up. A surface sample is *visible* from a camera when it faces the camera,
lies in the frustum (``|x_c/z_c| <= tan(hfov/2)``, ``|y_c/z_c| <= tan(vfov/2)``, depth within
``[depth_min, depth_max]``) and the segment camera -> sample (lifted by a small offset along
its normal) hits nothing. Occlusion does not depend on where the camera looks, so every
function casts one ray per (camera position, sample) pair and then applies any number of
(yaw, pitch) frusta to the result; rays are batched into a few large ``test_occlusions``
calls (Embree any-hit queries) for throughput.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import trimesh

from .errors import MissingDependencyError, ReplayError


def _o3d():
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - open3d is a core dependency
        msg = "open3d is required for ray casting; install evoworld-build's dependencies (pip install open3d)"
        raise MissingDependencyError(msg) from exc
    return o3d


@dataclass
class RayStats:
    """Counters for throughput reporting: rays cast and seconds inside open3d calls."""

    rays: int = 0
    seconds: float = 0.0
    calls: int = 0

    def add(self, n: int, dt: float) -> None:
        self.rays += int(n)
        self.seconds += dt
        self.calls += 1


class SceneRaycaster:
    """An open3d raycasting scene over named parts (stage + furniture), one geometry each.

    Parameters
    ----------
    names : list of str
        Part names; ``names[g]`` is the part with open3d geometry id ``g``.
    vertices : (n, 3) float32 array, metres, world frame.
    faces : (f, 3) int32 array into ``vertices``.
    face_part : (f,) int32 array, the part index of every face.
    ray_batch : int
        Largest number of rays per open3d call.
    """

    def __init__(self, names: list[str], vertices: np.ndarray, faces: np.ndarray,
                 face_part: np.ndarray, ray_batch: int = 2_000_000) -> None:
        o3d = _o3d()
        self.names = list(names)
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.face_part = np.ascontiguousarray(face_part, dtype=np.int32)
        self.ray_batch = int(ray_batch)
        self.stats = RayStats()
        self._scene = o3d.t.geometry.RaycastingScene()
        # Faces are grouped by part so that primitive ids map back to global face ids.
        self._part_face_start = np.zeros(len(self.names) + 1, dtype=np.int64)
        for g in range(len(self.names)):
            sel = np.flatnonzero(self.face_part == g)
            if sel.size == 0:
                msg = f"scene part {self.names[g]!r} has no triangles; every part needs geometry"
                raise ReplayError(msg)
            if sel[0] != self._part_face_start[g] or sel[-1] != sel[0] + sel.size - 1:
                msg = "SceneRaycaster faces must be grouped by part in part order"
                raise ReplayError(msg)
            self._part_face_start[g + 1] = sel[-1] + 1
            tri = self.faces[sel]
            used, inverse = np.unique(tri, return_inverse=True)
            gid = self._scene.add_triangles(
                o3d.core.Tensor(self.vertices[used]),
                o3d.core.Tensor(inverse.reshape(-1, 3).astype(np.uint32)),
            )
            if gid != g:
                msg = f"open3d returned geometry id {gid} for part {g}; expected sequential ids"
                raise ReplayError(msg)
        # Unit face normals (zeros for degenerate faces), used for floor slope tests.
        n, ok = trimesh.triangles.normals(self.vertices[self.faces].astype(np.float64))
        self.face_normals = np.zeros((len(self.faces), 3), dtype=np.float32)
        self.face_normals[ok] = n

    @classmethod
    def from_parts(cls, parts: list[tuple[str, trimesh.Trimesh]], ray_batch: int = 2_000_000) -> SceneRaycaster:
        """Build from ``[(name, mesh)]`` (meshes in world frame)."""
        verts, faces, fpart, off = [], [], [], 0
        for g, (_, mesh) in enumerate(parts):
            v = np.asarray(mesh.vertices, dtype=np.float32)
            f = np.asarray(mesh.faces, dtype=np.int64)
            verts.append(v)
            faces.append(f + off)
            fpart.append(np.full(len(f), g, dtype=np.int32))
            off += len(v)
        return cls([p[0] for p in parts], np.concatenate(verts), np.concatenate(faces).astype(np.int32),
                   np.concatenate(fpart), ray_batch=ray_batch)

    def part_index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    # -- raw queries ---------------------------------------------------------------------

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """First hits. Returns ``t`` (m,) float32 (inf on miss; in units of ``directions``),
        ``part`` (m,) int32 (-1 on miss), ``face`` (m,) int64 global face (-1 on miss),
        ``normal`` (m, 3) float32 face normal (zeros on miss)."""
        o3d = _o3d()
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        m = len(rays)
        t = np.full(m, np.inf, dtype=np.float32)
        part = np.full(m, -1, dtype=np.int32)
        face = np.full(m, -1, dtype=np.int64)
        for s in range(0, m, self.ray_batch):
            chunk = rays[s:s + self.ray_batch]
            t0 = time.perf_counter()
            res = self._scene.cast_rays(o3d.core.Tensor(chunk))
            self.stats.add(len(chunk), time.perf_counter() - t0)
            th = res["t_hit"].numpy()
            gid = res["geometry_ids"].numpy().astype(np.int64)
            pid = res["primitive_ids"].numpy().astype(np.int64)
            hit = np.isfinite(th)
            t[s:s + len(chunk)] = th
            part[s:s + len(chunk)][hit] = gid[hit]
            face[s:s + len(chunk)][hit] = self._part_face_start[gid[hit]] + pid[hit]
        normal = np.zeros((m, 3), dtype=np.float32)
        hit = face >= 0
        normal[hit] = self.face_normals[face[hit]]
        return {"t": t, "part": part, "face": face, "normal": normal}

    def occluded(self, origins: np.ndarray, targets: np.ndarray, eps: float = 1e-3) -> np.ndarray:
        """(m,) bool: the open segment origin -> target (shortened by ``eps`` of its length) hits anything."""
        o = np.asarray(origins, dtype=np.float32)
        return self.occluded_rays(np.concatenate([o, np.asarray(targets, dtype=np.float32) - o], axis=1), eps)

    def occluded_rays(self, rays: np.ndarray, eps: float = 1e-3) -> np.ndarray:
        """(m,) bool for rays (m, 6) float32 ``[origin, target - origin]``: anything hit before the target."""
        o3d = _o3d()
        out = np.zeros(len(rays), dtype=bool)
        for s in range(0, len(rays), self.ray_batch):
            chunk = np.ascontiguousarray(rays[s:s + self.ray_batch], dtype=np.float32)
            t0 = time.perf_counter()
            occ = self._scene.test_occlusions(o3d.core.Tensor.from_numpy(chunk), tnear=0.0, tfar=1.0 - eps)
            self.stats.add(len(chunk), time.perf_counter() - t0)
            out[s:s + len(chunk)] = occ.numpy().astype(bool)
        return out

    def vertical_hits(self, xy: np.ndarray, z_top: float, length: float) -> dict[str, np.ndarray]:
        """All intersections of downward rays from ``(x, y, z_top)`` over ``length`` metres.

        Returns ``ray`` (k,) int64 ray index, ``z`` (k,) float64 hit height, ``nz`` (k,) the
        z component of the hit face normal, ``part`` (k,) int32, sorted by ray then height.
        """
        o3d = _o3d()
        rays_all = np.zeros((len(xy), 6), dtype=np.float32)
        rays_all[:, :2] = xy
        rays_all[:, 2] = z_top
        rays_all[:, 5] = -length
        rid, zz, nz, pp = [], [], [], []
        for s in range(0, len(rays_all), self.ray_batch):
            chunk = rays_all[s:s + self.ray_batch]
            t0 = time.perf_counter()
            res = self._scene.list_intersections(o3d.core.Tensor(chunk))
            self.stats.add(len(chunk), time.perf_counter() - t0)
            t = res["t_hit"].numpy().astype(np.float64)
            keep = t <= 1.0
            gid = res["geometry_ids"].numpy().astype(np.int64)[keep]
            pid = res["primitive_ids"].numpy().astype(np.int64)[keep]
            rid.append(res["ray_ids"].numpy().astype(np.int64)[keep] + s)
            zz.append(z_top - t[keep] * length)
            nz.append(self.face_normals[self._part_face_start[gid] + pid, 2].astype(np.float64))
            pp.append(gid.astype(np.int32))
        ray = np.concatenate(rid) if rid else np.zeros(0, np.int64)
        z = np.concatenate(zz) if zz else np.zeros(0)
        order = np.lexsort((z, ray))
        return {"ray": ray[order], "z": z[order], "nz": np.concatenate(nz)[order] if nz else z,
                "part": np.concatenate(pp)[order] if pp else np.zeros(0, np.int32)}


# -- sampling ------------------------------------------------------------------------------

def sample_triangles(triangles: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform samples on triangles.

    Parameters
    ----------
    triangles : (t, 3, 3) float array, metres.
    n : number of samples.
    rng : generator from :func:`evoworld_build.seeding.rng`.

    Returns
    -------
    points : (n, 3) float64; faces : (n,) int64 index of the sampled triangle.
    """
    tri = np.asarray(triangles, dtype=np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if n <= 0 or total <= 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    cdf = np.cumsum(area) / total
    face = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(tri) - 1)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, face.astype(np.int64)


def box_surface_samples(extents: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Samples on the five faces of an axis-aligned box other than its bottom, box frame.

    The box's origin is the centre of its bottom face. Returns points (n, 3) and outward
    normals (n, 3); the bottom is left out because it rests on the support and is never seen.
    """
    ex, ey, ez = (float(e) for e in extents)
    box = trimesh.creation.box(extents=(ex, ey, ez))
    box.apply_translation((0.0, 0.0, ez / 2))
    keep = box.face_normals[:, 2] > -0.5
    pts, face = sample_triangles(box.triangles[keep], n, rng)
    return pts, box.face_normals[keep][face]


# -- frustum and visibility ------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """Pinhole frustum: fields of view in degrees, depth range in metres (z-depth)."""

    hfov_deg: float
    vfov_deg: float
    depth_min: float
    depth_max: float

    @property
    def tan_h(self) -> float:
        return math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def tan_v(self) -> float:
        return math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def max_range(self) -> float:
        """Farthest Euclidean distance a point in the frustum can have."""
        return self.depth_max * math.sqrt(1 + self.tan_h ** 2 + self.tan_v ** 2)


def camera_axes(yaw: np.ndarray, pitch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, right and up unit vectors, each (k, 3), for yaw/pitch arrays (radians)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    pitch = np.asarray(pitch, dtype=np.float64)
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    fwd = np.stack([cp * cy, cp * sy, sp], axis=-1)
    right = np.stack([sy, -cy, np.zeros_like(yaw)], axis=-1)
    up = np.cross(right, fwd)
    return fwd, right, up


def _frustum(rx, ry, rz, cy, sy, cp, sp, cam: Camera) -> np.ndarray:
    """Frustum test on offset components; yaw/pitch enter as cos/sin (arrays broadcast)."""
    a = rx * cy + ry * sy  # along the horizontal forward axis
    x = rx * sy - ry * cy  # along the right axis
    z = cp * a + sp * rz  # optical axis
    y = cp * rz - sp * a  # image up
    return (z >= cam.depth_min) & (z <= cam.depth_max) & (np.abs(x) <= cam.tan_h * z) & (np.abs(y) <= cam.tan_v * z)


def in_frustum(rel: np.ndarray, yaw: np.ndarray | float, pitch: np.ndarray | float, cam: Camera,
               index: np.ndarray | None = None) -> np.ndarray:
    """(k,) bool: offsets ``rel`` (k, 3) = point - camera lie in the frustum of (yaw, pitch).

    ``yaw``/``pitch`` are scalars, per-offset (k,) arrays, or per-camera arrays with
    ``index`` (k,) naming each offset's camera (trig once per camera, then a gather).
    """
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    if index is not None:
        cy, sy = np.broadcast_to(cy, np.shape(yaw))[index], np.broadcast_to(sy, np.shape(yaw))[index]
        if np.ndim(pitch):
            cp, sp = cp[index], sp[index]
    return _frustum(rel[:, 0], rel[:, 1], rel[:, 2], cy, sy, cp, sp, cam)


@dataclass
class PairVisibility:
    """Unoccluded (camera position, sample) pairs.

    ``cam`` (k,) camera index, ``sample`` (k,) sample index, ``rel`` (k, 3) float32 sample
    minus camera, ``camera`` the frustum model, ``n_rays`` occlusion rays cast to find them.
    """

    cam: np.ndarray
    sample: np.ndarray
    rel: np.ndarray
    camera: Camera
    n_rays: int = 0


#: Largest dense (cameras x samples) block evaluated at once (bounds temporaries to ~100 MB).
_BLOCK = 1 << 21


def unoccluded_pairs(rc: SceneRaycaster, cams: np.ndarray, points: np.ndarray, normals: np.ndarray,
                     cam: Camera, offset: float, blocks: list[tuple[np.ndarray, np.ndarray]] | None = None,
                     frusta: np.ndarray | None = None) -> PairVisibility:
    """Pairs (camera position i, sample j) where j faces i, is in range and is unoccluded.

    Parameters
    ----------
    cams : (c, 3) camera centres; points, normals : (s, 3) samples and unit normals (a zero
        normal marks a point seen from every side).
    offset : samples are lifted by this along their normal before the occlusion test.
    blocks : ``[(camera indices, sample indices)]`` whose dense cross products are tested;
        default one block of all cameras x all samples.
    frusta : optional (c, 2) yaw, pitch per camera: pairs outside that camera's frustum are
        culled before casting (use when each camera has exactly one orientation).

    All candidate rays of all blocks go to open3d in as few ``test_occlusions`` calls as
    ``ray_batch`` allows; the candidate tests (range, facing, frustum) run on dense float32
    (cameras x samples) component arrays, so only surviving pairs are extracted.
    """
    cams32 = np.asarray(cams, dtype=np.float32)
    nrm_all = np.asarray(normals, dtype=np.float64)
    lifted = (np.asarray(points, dtype=np.float64) + offset * nrm_all).astype(np.float32)
    nrm32 = nrm_all.astype(np.float32)
    omni = ~nrm_all.any(axis=1)
    if blocks is None:
        blocks = [(np.arange(len(cams32)), np.arange(len(lifted)))]
    trig = None
    if frusta is not None:
        f = np.asarray(frusta, dtype=np.float64)
        trig = [np.cos(f[:, 0]), np.sin(f[:, 0]), np.cos(f[:, 1]), np.sin(f[:, 1])]
        trig = [t.astype(np.float32) for t in trig]
    rmax2, rmin2 = np.float32(cam.max_range ** 2), np.float32(cam.depth_min ** 2)
    out_c, out_s, out_o, out_r = [], [], [], []
    for ci_all, sj in blocks:
        ci_all, sj = np.asarray(ci_all, dtype=np.int64), np.asarray(sj, dtype=np.int64)
        if len(ci_all) == 0 or len(sj) == 0:
            continue
        P, N, is_omni = lifted[sj], nrm32[sj], omni[sj]
        step = max(1, _BLOCK // len(sj))
        for a in range(0, len(ci_all), step):
            ci = ci_all[a:a + step]
            C = cams32[ci]
            # Dense (cameras x samples) float32 component arrays: broadcasting, no gathers.
            rx = P[None, :, 0] - C[:, None, 0]
            ry = P[None, :, 1] - C[:, None, 1]
            rz = P[None, :, 2] - C[:, None, 2]
            d2 = rx * rx + ry * ry + rz * rz
            m = (d2 <= rmax2) & (d2 >= rmin2)
            if not is_omni.all():
                m &= (rx * N[None, :, 0] + ry * N[None, :, 1] + rz * N[None, :, 2] < 0) | is_omni[None, :]
            if trig is not None:
                cy, sy, cp, sp = (t[ci][:, None] for t in trig)
                m &= _frustum(rx, ry, rz, cy, sy, cp, sp, cam)
            cc, ss = np.nonzero(m)
            out_c.append(ci[cc])
            out_s.append(sj[ss])
            out_o.append(np.repeat(C, m.sum(axis=1), axis=0))  # rows of m are in camera order
            out_r.append(np.stack([rx[m], ry[m], rz[m]], axis=1))
    if not out_c:
        z3 = np.zeros((0, 3), dtype=np.float32)
        return PairVisibility(np.zeros(0, np.int64), np.zeros(0, np.int64), z3, camera=cam, n_rays=0)
    ci, sj = np.concatenate(out_c), np.concatenate(out_s)
    rays = np.empty((len(ci), 6), dtype=np.float32)
    rays[:, :3] = np.concatenate(out_o)
    rays[:, 3:] = np.concatenate(out_r)
    keep = ~rc.occluded_rays(rays)
    return PairVisibility(ci[keep], sj[keep], rays[keep, 3:], camera=cam, n_rays=int(len(ci)))


def frustum_blocks(cams: np.ndarray, frusta: np.ndarray | None, points: np.ndarray,
                   groups: list[np.ndarray], cam: Camera) -> list[tuple[np.ndarray, np.ndarray]]:
    """Blocks for :func:`unoccluded_pairs`: per sample group, the cameras that may see any of it.

    A group (e.g. one receptacle's samples) is bounded by a sphere; a camera is kept for it
    when the sphere reaches within ``max_range`` and, with ``frusta`` (c, 2) yaw/pitch, when
    the sphere meets the cone around the optical axis that holds the whole frustum. The
    test is conservative: it only skips pairs that the exact per-pair test would reject.
    """
    cams = np.asarray(cams, dtype=np.float64)
    half_diag = math.atan(math.hypot(cam.tan_h, cam.tan_v))
    fwd = camera_axes(frusta[:, 0], frusta[:, 1])[0] if frusta is not None else None
    blocks = []
    for g in groups:
        if len(g) == 0:
            continue
        p = np.asarray(points, dtype=np.float64)[g]
        centre = p.mean(axis=0)
        radius = float(np.sqrt(((p - centre) ** 2).sum(axis=1).max())) + 1e-6
        d = centre[None, :] - cams
        dist = np.linalg.norm(d, axis=1)
        keep = dist - radius <= cam.max_range
        if fwd is not None:
            cosang = np.einsum("ck,ck->c", d, fwd) / np.maximum(dist, 1e-12)
            ang = np.arccos(np.clip(cosang, -1.0, 1.0))
            slack = np.arcsin(np.clip(radius / np.maximum(dist, 1e-12), 0.0, 1.0))
            keep &= (dist <= radius) | (ang <= half_diag + slack + 1e-6)
        ci = np.flatnonzero(keep)
        if len(ci):
            blocks.append((ci, np.asarray(g, dtype=np.int64)))
    return blocks


def visible_bits(pv: PairVisibility, yaw: np.ndarray, pitch: np.ndarray, n_samples: int) -> np.ndarray:
    """(c, n_samples) bool: sample j visible from camera i looking along (yaw[i], pitch[i])."""
    yaw = np.asarray(yaw, dtype=np.float64)
    pitch = np.asarray(pitch, dtype=np.float64)
    out = np.zeros((len(yaw), n_samples), dtype=bool)
    if len(pv.cam):
        ok = in_frustum(pv.rel, yaw, pitch, pv.camera, index=pv.cam)
        out[pv.cam[ok], pv.sample[ok]] = True
    return out


def pose_visible(rc: SceneRaycaster, pose: np.ndarray, points: np.ndarray, normals: np.ndarray,
                 cam: Camera, offset: float, groups: list[np.ndarray] | None = None) -> np.ndarray:
    """(s,) bool: which samples a single pose ``(x, y, z, yaw, pitch)`` sees (live ray cast).

    ``groups`` (sample index arrays, e.g. per receptacle) let whole groups outside the
    frustum be skipped; the answer is the same with or without them.
    """
    pose = np.asarray(pose, dtype=np.float64)
    blocks = frustum_blocks(pose[None, :3], pose[None, 3:5], points, groups, cam) if groups else None
    pv = unoccluded_pairs(rc, pose[None, :3], points, normals, cam, offset, frusta=pose[None, 3:5], blocks=blocks)
    out = np.zeros(len(points), dtype=bool)
    out[pv.sample] = True
    return out
