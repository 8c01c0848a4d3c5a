"""Small movable objects: real meshes from the pybullet wheel plus trimesh primitives.

The table ``manifests/scenes/small_objects.tsv`` (authored) names each object, its category
in the shared vocabulary (``manifests/vocab/objects.tsv``) and where its mesh comes from:
``pybullet`` rows read the first visual mesh of a URDF inside ``pybullet_data`` (shipped in
the pybullet wheel, zlib license) with the URDF's mesh scale and visual origin; ``box``,
``cylinder``, ``sphere`` and ``bowl`` rows build trimesh primitives of the given size.

Every mesh is returned in its own Z-up frame (pybullet is Z up), centred in x/y on the
origin and standing on z = 0, so a placement only needs a yaw and a resting point.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import trimesh

from .config import MANIFESTS_DIR
from .errors import ConfigError, MissingDependencyError, describe
from .params import read_tsv

TABLE_PATH = MANIFESTS_DIR / "scenes" / "small_objects.tsv"
VOCAB_PATH = MANIFESTS_DIR / "vocab" / "objects.tsv"
COLUMNS = ("object_id", "category", "source", "asset", "dims_m", "target_longest_m", "upright")


@dataclass(frozen=True)
class SmallObject:
    """One small object. ``mesh`` is Z up, centred in x/y, base at z = 0 (metres)."""

    object_id: str
    category: str
    mesh: trimesh.Trimesh
    source: str  # "pybullet_data:<urdf path>" or "trimesh:<primitive>"
    license: str
    upright: bool  # must stay upright (mugs, bottles); others may lie in any yaw

    @property
    def extents(self) -> np.ndarray:
        """(3,) float: bounding-box size x, y, z in metres."""
        return np.asarray(self.mesh.extents, dtype=float)


def pybullet_data_path() -> Path:
    """The ``pybullet_data`` folder of the installed pybullet wheel."""
    try:
        import pybullet_data
    except ImportError as exc:  # pybullet is a core dependency; say how to get it
        raise MissingDependencyError("pybullet is not installed; pip install 'pybullet>=3.2.6'") from exc
    return Path(pybullet_data.getDataPath())


def _vocab() -> set[str]:
    lines = VOCAB_PATH.read_text(encoding="utf-8").splitlines()[1:]
    return {ln.split("\t")[0] for ln in lines if ln.strip()}


def _floats(text: str, n: int, line: int, fld: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split()]
    except ValueError:
        vals = []
    if len(vals) != n or any(v <= 0 for v in vals):
        raise ConfigError(describe("bad size", file=TABLE_PATH, line=line, field=fld,
                                   expected=f"{n} positive numbers", found=text))
    return vals


def urdf_visual_mesh(urdf: Path) -> trimesh.Trimesh:
    """First visual mesh of a URDF with its ``scale`` and visual ``origin`` (xyz, rpy) applied."""
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ConfigError(describe(f"unreadable URDF ({exc})", file=urdf)) from exc
    visual = root.find(".//visual")
    mesh_el = visual.find("geometry/mesh") if visual is not None else None
    if mesh_el is None:
        raise ConfigError(describe("URDF has no visual mesh", file=urdf, field="visual/geometry/mesh"))
    path = urdf.parent / mesh_el.get("filename", "")
    if not path.is_file():
        raise ConfigError(describe("URDF mesh file missing", file=urdf, field="mesh.filename", found=str(path)))
    mesh = trimesh.load(path, force="mesh", process=False)
    mesh = trimesh.Trimesh(vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces), process=False)
    scale = np.array([float(v) for v in mesh_el.get("scale", "1 1 1").split()])
    mesh.apply_scale(scale if scale.size == 3 else float(scale[0]))
    origin = visual.find("origin")
    if origin is not None:
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        m = trimesh.transformations.euler_matrix(*rpy, axes="sxyz")
        m[:3, 3] = xyz
        mesh.apply_transform(m)
    return mesh


def _primitive(kind: str, dims: list[float]) -> trimesh.Trimesh:
    if kind == "box":
        return trimesh.creation.box(extents=dims)
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=24)
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
    # bowl: an open annulus with a bottom disc; wall 4 mm
    r, h = dims
    wall = trimesh.creation.annulus(r_min=r - 0.004, r_max=r, height=h, sections=24)
    bottom = trimesh.creation.cylinder(radius=r, height=0.006, sections=24)
    bottom.apply_translation((0, 0, -h / 2 + 0.003))
    return trimesh.util.concatenate([wall, bottom])


_DIMS = {"box": 3, "cylinder": 2, "sphere": 1, "bowl": 2}


def _normalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    lo, hi = mesh.bounds
    mesh = mesh.copy()
    mesh.apply_translation((-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]))
    return mesh


@cache
def load_small_objects(path: Path = TABLE_PATH) -> tuple[SmallObject, ...]:
    """Every object of the table, in file order; bad rows raise ConfigError naming the line."""
    vocab = _vocab()
    data = None
    out: list[SmallObject] = []
    for n, row in read_tsv(path, COLUMNS, what="small-object"):
        if row["category"] not in vocab:
            raise ConfigError(describe("category not in the object vocabulary", file=path, line=n,
                                       field="category", expected=f"a term of {VOCAB_PATH.name}", found=row["category"]))
        if row["source"] == "pybullet":
            data = data or pybullet_data_path()
            mesh = urdf_visual_mesh(data / row["asset"])
            if row["target_longest_m"]:
                target = _floats(row["target_longest_m"], 1, n, "target_longest_m")[0]
                mesh.apply_scale(target / float(mesh.extents.max()))
            source, lic = f"pybullet_data:{row['asset']}", "zlib (pybullet_data)"
        elif row["source"] in _DIMS:
            mesh = _primitive(row["source"], _floats(row["dims_m"], _DIMS[row["source"]], n, "dims_m"))
            source, lic = f"trimesh:{row['source']}", "generated"
        else:
            raise ConfigError(describe("unknown source", file=path, line=n, field="source",
                                       expected=["pybullet", *_DIMS], found=row["source"]))
        out.append(SmallObject(row["object_id"], row["category"], _normalise(mesh), source, lic,
                               row["upright"] == "1"))
    ids = [o.object_id for o in out]
    if len(set(ids)) != len(ids):
        raise ConfigError(describe("duplicate object ids", file=path))
    return tuple(out)


def by_category() -> dict[str, list[SmallObject]]:
    """Objects grouped by vocabulary category (sorted keys)."""
    groups: dict[str, list[SmallObject]] = {}
    for obj in load_small_objects():
        groups.setdefault(obj.category, []).append(obj)
    return dict(sorted(groups.items()))


def size_class(obj: SmallObject, classes: dict[str, list[float]]) -> str | None:
    """Smallest class box (full extents x, y, z) that holds the object in some yaw of 90 deg.

    ``classes`` maps class name to [x, y, z] (e.g. replay's ``size_classes``); None when the
    object fits none.
    """
    ex = obj.extents
    fits = []
    for name, box in classes.items():
        bx, by, bz = box
        if ex[2] <= bz and ((ex[0] <= bx and ex[1] <= by) or (ex[1] <= bx and ex[0] <= by)):
            fits.append((bx * by * bz, name))
    return min(fits)[1] if fits else None
