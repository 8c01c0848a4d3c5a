"""Top-down map of a prepared scene as a PNG (matplotlib, Agg backend, deterministic bytes).

Layers, bottom to top: the geodesic distance field from one source (default: the
navigable cell nearest the island's centroid) shaded over the navigable island, other
islands in grey, region polygons with their names, furniture footprints (convex hulls),
kept receptacles (green) and excluded ones (red, with the reason in the legend counts),
and the kept viewpoints as dots with a short heading tick.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .parquet_io import atomic_write_bytes
from .replay import SceneIndex
from .scene import Scene


def _hull_xy(vertices: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull, QhullError

    xy = np.unique(np.round(np.asarray(vertices)[:, :2], 5), axis=0)
    if len(xy) < 3:
        return xy
    try:
        return xy[ConvexHull(xy).vertices]
    except QhullError:  # collinear points: draw their extent
        return xy[[np.argmin(xy[:, 0]), np.argmax(xy[:, 0])]]


def render_map(scene: Scene, index: SceneIndex, *, source_xy: np.ndarray | None = None, dpi: int = 110) -> bytes:
    """PNG bytes of the scene's top-down map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    nav = index.nav
    ny, nx = nav.shape
    extent = (nav.origin[0], nav.origin[0] + nx * nav.cell, nav.origin[1], nav.origin[1] + ny * nav.cell)
    if source_xy is None:
        cells = np.argwhere(nav.navigable)
        centre = nav.cell_to_world(cells).mean(axis=0)
        rc, _ = nav.snap(centre[None], max_dist=np.inf)
        source_xy = nav.cell_to_world(rc)[0]
    fld = nav.distance_field(np.atleast_2d(source_xy))

    fig, ax = plt.subplots(figsize=(max(4.0, nx * nav.cell * 0.9), max(3.0, ny * nav.cell * 0.9)))
    other = (nav.labels > 0) & ~nav.navigable
    ax.imshow(np.where(other, 1.0, np.nan), origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=2,
              interpolation="nearest")
    shown = np.where(np.isfinite(fld), fld, np.nan)
    im = ax.imshow(shown, origin="lower", extent=extent, cmap="viridis", alpha=0.75, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02, label="geodesic distance (m)")
    ax.plot([source_xy[0]], [source_xy[1]], marker="*", color="white", markeredgecolor="black", markersize=12)
    for reg in scene.regions:
        ax.add_patch(Polygon(reg.polygon, closed=True, fill=False, edgecolor="black", linewidth=1.2))
        c = np.asarray(reg.polygon).mean(axis=0)
        ax.text(c[0], c[1], reg.name, ha="center", va="center", fontsize=7, color="black",
                bbox={"facecolor": "white", "alpha": 0.6, "linewidth": 0})
    for f in scene.furniture:
        if len(f.mesh.vertices):
            ax.add_patch(Polygon(_hull_xy(f.mesh.vertices), closed=True, facecolor="tan", edgecolor="saddlebrown",
                                 alpha=0.6, linewidth=0.6))
    rec_status = dict(zip(index.receptacles.receptacle_id, index.receptacles.status, strict=True))
    for r in scene.receptacles:
        kept = rec_status.get(r.receptacle_id) == "kept"
        hull = _hull_xy(r.mesh.vertices)
        if len(hull) >= 3:
            ax.add_patch(Polygon(hull, closed=True, fill=False, edgecolor="green" if kept else "red",
                                 linewidth=1.0, linestyle="-" if kept else "--"))
    vp = index.viewpoints
    if len(vp):
        ax.scatter(vp.x, vp.y, s=4, color="orange", zorder=5)
        ax.quiver(vp.x, vp.y, np.cos(vp.yaw), np.sin(vp.yaw), color="orange", scale=40, width=0.002, zorder=5)
    if len(index.slots):
        ax.scatter(index.slots.x, index.slots.y, s=2, color="magenta", zorder=6)
    n_ex = int((index.receptacles.status == "excluded").sum())
    ax.set_title(f"{index.scene_id}: {int(nav.navigable.sum() * nav.cell ** 2)} m² floor, "
                 f"{len(index.kept_receptacles())} receptacles kept, {n_ex} excluded, "
                 f"{len(vp)} viewpoints, {len(index.slots)} slots", fontsize=8)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def write_map(scene: Scene, index: SceneIndex, path: str | Path, **kw) -> Path:
    """Render the map and write it atomically to ``path``."""
    return atomic_write_bytes(path, render_map(scene, index, **kw))
