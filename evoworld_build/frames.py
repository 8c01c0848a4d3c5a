"""Depth and instance-segmentation frames rendered by ray casting (no GPU, no OpenGL).

One ray per pixel through the pinhole of :mod:`visibility`'s camera convention (pose
``x, y, z, yaw, pitch``; pixel (0, 0) is the top-left corner). Depth is z-depth along the
optical axis in metres, 0 where nothing is hit or the hit lies outside the sensor's depth
range (habitat's convention for invalid depth). The instance frame holds the part index of
the raycaster (0 = stage, then furniture in scene order) or of the extra meshes appended
after them (e.g. placed objects), and -1 for no hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from .visibility import SceneRaycaster, camera_axes


@dataclass(frozen=True)
class Frame:
    """``depth`` (h, w) float32 metres; ``instance`` (h, w) int32; ``labels[i]`` names instance i;
    the first ``n_scene`` labels are the scene's parts, the rest the ``extra`` meshes."""

    depth: np.ndarray
    instance: np.ndarray
    labels: tuple[str, ...]
    n_scene: int = 0


def pixel_rays(pose: np.ndarray, width: int, height: int, hfov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (h*w, 3) through pixel centres, and the forward axis (3,)."""
    fwd, right, up = (a[0] for a in camera_axes(np.array([pose[3]]), np.array([pose[4]])))
    tan_h = math.tan(math.radians(hfov_deg) / 2)
    tan_v = tan_h * height / width  # square pixels
    u = ((np.arange(width) + 0.5) / width * 2 - 1) * tan_h
    v = (1 - (np.arange(height) + 0.5) / height * 2) * tan_v
    uu, vv = np.meshgrid(u, v, indexing="xy")
    d = fwd[None, :] + uu.reshape(-1, 1) * right[None, :] + vv.reshape(-1, 1) * up[None, :]
    return d / np.linalg.norm(d, axis=1, keepdims=True), fwd


def render(rc: SceneRaycaster, pose: np.ndarray, width: int, height: int, hfov_deg: float,
           depth_min: float = 0.0, depth_max: float = math.inf,
           extra: list[tuple[str, trimesh.Trimesh]] | None = None) -> Frame:
    """Render depth and instance frames from ``pose`` (x, y, z, yaw, pitch).

    ``extra`` meshes (world frame) are rendered with the scene: they are cast in a second
    raycaster and the nearer hit wins, so the scene's raycaster is reused untouched.
    """
    pose = np.asarray(pose, dtype=np.float64)
    dirs, fwd = pixel_rays(pose, width, height, hfov_deg)
    origins = np.tile(pose[:3], (len(dirs), 1))
    hit = rc.cast(origins, dirs)
    t, inst = hit["t"].astype(np.float64), hit["part"].astype(np.int32)
    labels = list(rc.names)
    n_scene = len(labels)
    if extra:
        other = SceneRaycaster.from_parts(extra, ray_batch=rc.ray_batch)
        h2 = other.cast(origins, dirs)
        nearer = h2["t"] < t
        t[nearer] = h2["t"][nearer]
        inst[nearer] = h2["part"][nearer] + len(labels)
        labels += other.names
    depth = t * (dirs @ fwd)
    valid = np.isfinite(depth) & (depth >= depth_min) & (depth <= depth_max)
    depth = np.where(valid, depth, 0.0).astype(np.float32).reshape(height, width)
    return Frame(depth=depth, instance=inst.reshape(height, width), labels=tuple(labels), n_scene=n_scene)
