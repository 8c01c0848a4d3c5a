"""Reader for the habitat-sim "SceneDataset" layout (the format of HSSD ``hssd-hab``).

One reader serves real HSSD data (a user points ``--scene-root`` at their hssd-hab) and the
built-in procedural houses, which :mod:`evoworld_build.procgen` writes in the same layout.
Format reference: ``research/scene-format.md`` sections 2-10 (cited below as §N).

Frames: habitat files are Y up, -Z forward. Every mesh, receptacle and region polygon is
converted to the scene model's Z-up world frame with :data:`~evoworld_build.scene.HABITAT_TO_WORLD`.

Coverage: dataset configs (folder and glob ``paths``, ``default_attributes``, ``configs``
overrides, ``%%CONFIG_NAME_AS_ASSET_FILENAME%%``), scene instances (``[w, x, y, z]``
rotations, any-case ``motion_type``, missing rotation/scale, per-instance and scene-level
``translation_origin`` including ``COM``), stage/object configs (``up``/``front``,
``scale``, ``units_to_meters``), ``receptacle_aabb_*`` (half extents) and
``receptacle_mesh_*`` (one receptacle per mesh assignment, ``.NNNN``), articulated objects
(URDF links at ``initial_joint_pose``, receptacles on ``parent_link``), filter files,
region annotations, the semantic lexicon, and hssd-hab's category CSVs when present.

Errors: structural problems (malformed JSON, a missing mesh, an unknown template, a
receptacle entry without ``position``) raise :class:`~evoworld_build.errors.SceneError`
naming the file and field. Problems with one receptacle or one filter entry (outside its
parent, tilted, outside every region, an unmatched filter name) become
:class:`~evoworld_build.scene.Exclusion` records on the scene, counted by reason; with
``strict=True`` they raise instead. Nothing is skipped silently.
"""

from __future__ import annotations

import glob
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cache, lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from .config import MANIFESTS_DIR
from .errors import ConfigError, SceneError, describe
from .scene import HABITAT_TO_WORLD, Exclusion, Furniture, Receptacle, Region, Scene

#: Config-file suffix each dataset section indexes (habitat's per-type extensions).
SECTION_SUFFIX = {
    "stages": ".stage_config.json",
    "objects": ".object_config.json",
    "articulated_objects": ".ao_config.json",
    "scene_instances": ".scene_instance.json",
    "light_setups": ".lighting_config.json",
    "semantic_scene_descriptor_instances": ".semantic_config.json",
}
#: Keys of a dataset section that are not handle -> path entries.
_SECTION_RESERVED = {"paths", "default_attributes", "configs"}
CONFIG_NAME_TOKEN = "%%CONFIG_NAME_AS_ASSET_FILENAME%%"
#: Filter-file lists that exclude a receptacle (habitat-lab get_excluded_recs_from_filter_file).
FILTER_EXCLUDING = ("manually_filtered", "access_filtered", "stability_filtered", "height_filtered")
FILTER_LIST_KEYS = ("active", *FILTER_EXCLUDING, "within_set")
FILTER_SCALAR_KEYS = ("access_threshold", "stability threshold", "max_height", "min_height")
GRAVITY_HAB = np.array([0.0, -1.0, 0.0])


# --------------------------------------------------------------------------- tolerances
@dataclass(frozen=True)
class ReaderTolerances:
    """Reader thresholds, read from ``manifests/scenes/reader_tolerances.json`` (authored).

    Attributes
    ----------
    parent_margin_m : float
        Allowed xy overhang of a receptacle beyond its parent's world AABB, metres.
    support_gap_max_m : float
        Allowed gap between a receptacle's bottom and its parent's top, metres.
    tilt_tolerance : float
        Minimum dot(receptacle down, gravity) (habitat-lab ``tilt_tolerance``).
    placeable_normal_min_dot : float
        Minimum dot(face normal, up) for a support face to be placeable.
    """

    parent_margin_m: float
    support_gap_max_m: float
    tilt_tolerance: float
    placeable_normal_min_dot: float

    @classmethod
    def load(cls, path: Path | None = None) -> ReaderTolerances:
        path = path or MANIFESTS_DIR / "scenes" / "reader_tolerances.json"
        doc = read_json(path)
        try:
            return cls(**{k: float(doc[k]["value"]) for k in cls.__dataclass_fields__})
        except (KeyError, TypeError, ValueError) as exc:
            msg = describe("malformed reader tolerances", file=path, field=str(exc),
                           expected="{name: {value: number}} for every tolerance")
            raise ConfigError(msg) from exc


# --------------------------------------------------------------------------- small helpers
def read_json(path: Path) -> Any:
    """Parse a JSON file; a decode error becomes a SceneError naming file and line."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise SceneError(describe("file not found", file=path, fix="check the path")) from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        msg = describe(f"malformed JSON ({exc.msg})", file=path, line=exc.lineno,
                       expected="valid JSON", found=text.splitlines()[exc.lineno - 1][:80]
                       if text.splitlines() else "")
        raise SceneError(msg) from exc


def _expect_dict(doc: Any, file: Path, fld: str | None) -> dict:
    if not isinstance(doc, dict):
        raise SceneError(describe("wrong JSON type", file=file, field=fld,
                                  expected="an object", found=type(doc).__name__))
    return doc


def _vec(doc: dict, key: str, n: int, default: Iterable[float] | None, file: Path,
         record: int | str | None = None) -> np.ndarray:
    """Read a numeric vector of length ``n`` (or the default when absent)."""
    if key not in doc:
        if default is None:
            raise SceneError(describe("required field missing", file=file, record=record,
                                      field=key, expected=f"a list of {n} numbers"))
        return np.array(list(default), dtype=float)
    val = doc[key]
    try:
        arr = np.array(val, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = np.array([])
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise SceneError(describe("bad vector", file=file, record=record, field=key,
                                  expected=f"a list of {n} finite numbers", found=val))
    return arr


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) [w, x, y, z] quaternion -> (3, 3) rotation matrix (normalised first)."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q)
    if norm < 1e-12:
        return np.eye(3)
    return trimesh.transformations.quaternion_matrix(q / norm)[:3, :3]


def orientation_matrix(up: np.ndarray, front: np.ndarray, file: Path) -> np.ndarray:
    """(3, 3) rotation taking an asset's (up, front) to habitat's (+Y, -Z) (§4, §6).

    habitat's right axis is front x up (-Z x Y = +X), so the matrix rows are the asset's
    right, up and back (-front) vectors.
    """
    u = np.asarray(up, float) / max(np.linalg.norm(up), 1e-12)
    f = np.asarray(front, float) / max(np.linalg.norm(front), 1e-12)
    if abs(float(u @ f)) > 1e-6:
        raise SceneError(describe("up and front are not perpendicular", file=file,
                                  field="up/front", expected="orthogonal vectors",
                                  found=[list(up), list(front)]))
    r = np.cross(f, u)
    return np.vstack([r, u, -f])


def _homog(rot: np.ndarray | None = None, trans: np.ndarray | None = None,
           scale: np.ndarray | None = None) -> np.ndarray:
    m = np.eye(4)
    if rot is not None:
        m[:3, :3] = rot
    if scale is not None:
        m[:3, :3] = m[:3, :3] @ np.diag(scale)
    if trans is not None:
        m[:3, 3] = trans
    return m


def to_world(m_hab: np.ndarray) -> np.ndarray:
    """(4, 4) habitat-frame transform -> the Z-up world frame."""
    return HABITAT_TO_WORLD @ m_hab


def _principal_axis(up: np.ndarray, file: Path, fld: str) -> np.ndarray:
    u = np.asarray(up, float)
    if np.count_nonzero(np.abs(u) > 1e-9) != 1:
        raise SceneError(describe("receptacle up must lie on a principal axis", file=file,
                                  field=fld, expected="e.g. [0, 1, 0]", found=list(up)))
    return u / np.linalg.norm(u)


# --------------------------------------------------------------------------- meshes
def _load_scene_file(path: str) -> trimesh.Scene:
    """Load a mesh file as a trimesh Scene; cached by (path, size, mtime) so edits are seen."""
    st = Path(path).stat()
    return _load_scene_cached(path, st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=1024)
def _load_scene_cached(path: str, size: int, mtime_ns: int) -> trimesh.Scene:
    del size, mtime_ns  # cache keys only
    return trimesh.load(path, force="scene", process=False)


def _resolve_asset(base_dir: Path, rel: str, file: Path, fld: str) -> Path:
    if not isinstance(rel, str) or not rel:
        raise SceneError(describe("asset path missing", file=file, field=fld,
                                  expected="a file path relative to the config", found=rel))
    path = (base_dir / rel).resolve()
    if not path.is_file():
        msg = describe("mesh file not found", file=file, field=fld,
                       expected="an existing .glb/.ply/.obj file", found=str(path),
                       fix="restore the file or correct the path (relative to the config's folder)")
        raise SceneError(msg)
    return path


def _gltf_header(path: Path) -> dict | None:
    """The JSON chunk of a .glb (or the .gltf document); None for other formats."""
    try:
        if path.suffix.lower() == ".gltf":
            return json.loads(path.read_text(encoding="utf-8"))
        if path.suffix.lower() != ".glb":
            return None
        raw = path.read_bytes()
        if raw[:4] != b"glTF":
            return None
        length = int.from_bytes(raw[12:16], "little")
        return json.loads(raw[20:20 + length])
    except (OSError, ValueError):
        return None


def _mesh_assignment_order(header: dict) -> list[int]:
    """Node indices that carry a mesh, reachable from the default scene, in node-index order.

    habitat-lab's ``import_tri_mesh`` takes one mesh per (node, mesh) assignment of the
    default scene in the importer's object order, with the node's absolute transform, so a
    mesh referenced by two nodes gives two receptacles.
    """
    nodes = header.get("nodes", [])
    scenes = header.get("scenes", [])
    roots = scenes[header.get("scene", 0)].get("nodes", []) if scenes else range(len(nodes))
    seen: set[int] = set()
    stack = list(roots)
    while stack:
        i = stack.pop()
        if i in seen or not 0 <= i < len(nodes):
            continue
        seen.add(i)
        stack.extend(nodes[i].get("children", []))
    return sorted(i for i in seen if "mesh" in nodes[i])


def _trimesh_node_names(header: dict) -> dict[int, str]:
    """glTF node index -> trimesh graph frame name (trimesh's own unique-name rule)."""
    from trimesh.util import unique_name

    index: dict[str, int] = {}
    counts: dict = {}
    for i, n in enumerate(header.get("nodes", [])):
        index[unique_name(n.get("name", str(i)), index, counts=counts)] = i
    return {v: k for k, v in index.items()}


def load_submeshes(path: Path, file: Path, fld: str) -> list[tuple[str, trimesh.Trimesh]]:
    """The meshes of a GLB/PLY file in habitat's receptacle order, node transforms applied (§8).

    For glTF: one entry per mesh primitive of each mesh-carrying node of the default
    scene, nodes in index order (habitat-lab ``import_tri_mesh``: a mesh used by two nodes
    counts twice); on ``5boxes.glb`` this equals the ``meshes[]`` order. Other formats
    (PLY, OBJ) hold one mesh or follow trimesh's geometry order.

    Returns
    -------
    list of (name, mesh): meshes in the asset's own frame (glTF node scale included).
    """
    try:
        sc = _load_scene_file(str(path))
    except Exception as exc:  # trimesh raises many types for broken files
        raise SceneError(describe(f"unreadable mesh ({type(exc).__name__}: {exc})",
                                  file=file, field=fld, found=str(path))) from exc
    out: list[tuple[str, trimesh.Trimesh]] = []
    header = _gltf_header(Path(path))
    if header is not None and header.get("nodes"):
        names = _trimesh_node_names(header)
        children = sc.graph.transforms.children
        for node in _mesh_assignment_order(header):
            frame = names[node]
            if frame not in sc.graph.nodes:
                continue
            frames = [frame] if sc.graph[frame][1] is not None else list(children.get(frame, []))
            for f in frames:
                transform, geom_name = sc.graph[f]
                geom = sc.geometry.get(geom_name) if geom_name else None
                if isinstance(geom, trimesh.Trimesh):
                    out.append((geom_name, geom.copy().apply_transform(np.asarray(transform))))
    else:
        by_geom: dict[str, list[np.ndarray]] = {}
        for node in sc.graph.nodes_geometry:
            transform, geom_name = sc.graph[node]
            by_geom.setdefault(geom_name, []).append(np.asarray(transform))
        for name, geom in sc.geometry.items():
            if not isinstance(geom, trimesh.Trimesh):
                continue  # point clouds / paths carry no triangles
            for t in by_geom.get(name, [np.eye(4)]):
                out.append((name, geom.copy().apply_transform(t)))
    if not out:
        raise SceneError(describe("mesh file holds no triangles", file=file, field=fld,
                                  found=str(path)))
    return out


def load_mesh(path: Path, file: Path, fld: str) -> trimesh.Trimesh:
    """All meshes of a file joined, in the asset frame."""
    parts = [m for _, m in load_submeshes(path, file, fld)]
    return trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0].copy()


# --------------------------------------------------------------------------- dataset
@dataclass
class Template:
    """A stage or object template: merged attributes and the folder its assets are relative to."""

    handle: str
    attributes: dict
    base_dir: Path
    source_file: Path


@dataclass
class SceneDataset:
    """A parsed ``*.scene_dataset_config.json`` (§3) with every referenced file indexed."""

    config_path: Path
    stages: dict[str, Template] = field(default_factory=dict)
    objects: dict[str, Template] = field(default_factory=dict)
    articulated: dict[str, Template] = field(default_factory=dict)
    scene_files: dict[str, Path] = field(default_factory=dict)
    semantic_files: dict[str, Path] = field(default_factory=dict)
    semantic_handles: dict[str, Path] = field(default_factory=dict)
    scene_defaults: dict = field(default_factory=dict)
    semantic_defaults: dict = field(default_factory=dict)
    notes: list[Exclusion] = field(default_factory=list)

    @property
    def root(self) -> Path:
        return self.config_path.parent

    def scene_ids(self) -> list[str]:
        return sorted(self.scene_files)

    def template(self, handle: str, kind: str, *, file: Path, record: int | str | None) -> Template:
        """Look a template up by handle, relative path or basename; unknown -> SceneError."""
        index = {"stage": self.stages, "object": self.objects}.get(kind, self.articulated)
        for key in (handle, _strip_config_suffix(handle), Path(handle).name.split(".")[0]):
            if key in index:
                return index[key]
        msg = describe(f"unknown {kind} template", file=file, record=record,
                       field="template_name", expected=f"one of {len(index)} indexed {kind} templates",
                       found=handle, fix=f"add its config under the dataset's '{kind}s' paths")
        raise SceneError(msg)


def _strip_config_suffix(handle: str) -> str:
    for suffix in SECTION_SUFFIX.values():
        if handle.endswith(suffix):
            return handle[: -len(suffix)]
    return handle


def _section_files(root: Path, section: dict, suffix: str, config: Path, name: str,
                   notes: list[Exclusion]) -> list[Path]:
    """Files named by a section's ``paths`` (folders or globs, relative to the config)."""
    paths = section.get("paths", {})
    _expect_dict(paths, config, f"{name}.paths")
    found: list[Path] = []
    for ext, entries in sorted(paths.items()):
        if not isinstance(entries, list):
            raise SceneError(describe("paths entry must be a list", file=config,
                                      field=f"{name}.paths.{ext}", found=entries))
        want = suffix if ext == ".json" else ext
        for entry in entries:
            matches = sorted(glob.glob(str(root / entry))) if glob.has_magic(entry) else [str(root / entry)]
            if not matches or not Path(matches[0]).exists():
                notes.append(Exclusion("dataset_path", entry, "missing",
                                       f"{config}: {name}.paths.{ext} entry {entry!r} matches nothing",
                                       str(config), f"{name}.paths"))
                continue
            for m in matches:
                p = Path(m)
                if p.is_dir():
                    found.extend(sorted(q for q in p.iterdir() if q.name.endswith(want) and q.is_file()))
                elif p.name.endswith(want):
                    found.append(p)
    return found


def _index_templates(files: list[Path], root: Path, kind: str, defaults: dict,
                     config: Path) -> dict[str, Template]:
    index: dict[str, Template] = {}
    owner: dict[str, Path] = {}
    for f in files:
        if f.name.endswith(".json"):
            attrs = {**defaults, **_expect_dict(read_json(f), f, None)}
        else:  # a bare render asset (e.g. stages/*.glb): the file is its own template
            attrs = {**defaults, "render_asset": f.name}
        base = f.name.split(".")[0]
        rel = _strip_config_suffix(str(f.relative_to(root))) if f.is_relative_to(root) else base
        tmpl = Template(handle=base, attributes=attrs, base_dir=f.parent, source_file=f)
        if base in owner and owner[base] != f:
            msg = describe(f"duplicate {kind} template name", file=config, field=f"{kind}s.paths",
                           expected="unique basenames", found=[str(owner[base]), str(f)])
            raise SceneError(msg)
        owner[base] = f
        index[base] = tmpl
        index.setdefault(rel, tmpl)
    return index


def _apply_configs(section: dict, index: dict[str, Template], root: Path, config: Path,
                   name: str, defaults: dict) -> None:
    """``configs`` overrides: new handles built from an original file plus attributes (§3)."""
    configs = section.get("configs", [])
    if not isinstance(configs, list):
        raise SceneError(describe("configs must be a list", file=config, field=f"{name}.configs"))
    for i, entry in enumerate(configs):
        _expect_dict(entry, config, f"{name}.configs[{i}]")
        handle = entry.get("template_handle")
        if not isinstance(handle, str) or not handle:
            raise SceneError(describe("template_handle missing", file=config, record=i,
                                      field=f"{name}.configs.template_handle"))
        attrs = dict(defaults)
        base_dir, source = root, config
        if "original_file" in entry:
            orig = root / entry["original_file"]
            if not orig.is_file():
                raise SceneError(describe("original_file not found", file=config, record=i,
                                          field=f"{name}.configs.original_file", found=str(orig)))
            attrs.update(_expect_dict(read_json(orig), orig, None))
            base_dir, source = orig.parent, orig
        attrs.update(_expect_dict(entry.get("attributes", {}), config, f"{name}.configs.attributes"))
        index[handle] = Template(handle=handle, attributes=attrs, base_dir=base_dir, source_file=source)


def _index_articulated(doc: dict, root: Path, config: Path, notes: list[Exclusion]) -> dict[str, Template]:
    """``articulated_objects``: bare ``.urdf`` files and ``.ao_config.json`` files (§7).

    An ao_config names its URDF (``urdf_filepath``) and wins over a bare URDF of the same name.
    """
    section = _expect_dict(doc.get("articulated_objects", {}), config, "articulated_objects")
    if not section:
        return {}
    defaults = _expect_dict(section.get("default_attributes", {}), config, "articulated_objects.default_attributes")
    index: dict[str, Template] = {}
    for f in _section_files(root, section, ".urdf", config, "articulated_objects", notes):
        if f.suffix == ".urdf":
            index[f.stem] = Template(f.stem, {**defaults, "urdf_filepath": f.name}, f.parent, f)
    json_only = {"paths": {".json": section.get("paths", {}).get(".json", [])}}
    for f in _section_files(root, json_only, SECTION_SUFFIX["articulated_objects"], config,
                            "articulated_objects", notes):
        base = f.name.split(".")[0]
        index[base] = Template(base, {**defaults, **_expect_dict(read_json(f), f, None)}, f.parent, f)
    return index


def load_dataset(config_path: Path) -> SceneDataset:
    """Parse a scene dataset config and index its stages, objects, scenes and semantics."""
    config_path = Path(config_path).resolve()
    doc = _expect_dict(read_json(config_path), config_path, None)
    ds = SceneDataset(config_path=config_path)
    root = ds.root
    for name in ("stages", "objects"):
        section = _expect_dict(doc.get(name, {}), config_path, name)
        defaults = _expect_dict(section.get("default_attributes", {}), config_path,
                                f"{name}.default_attributes")
        files = _section_files(root, section, SECTION_SUFFIX[name], config_path, name, ds.notes)
        index = _index_templates(files, root, name[:-1], defaults, config_path)
        _apply_configs(section, index, root, config_path, name, defaults)
        setattr(ds, name, index)
    ds.articulated = _index_articulated(doc, root, config_path, ds.notes)
    scenes = _expect_dict(doc.get("scene_instances", {}), config_path, "scene_instances")
    ds.scene_defaults = _expect_dict(scenes.get("default_attributes", {}), config_path,
                                     "scene_instances.default_attributes")
    for f in _section_files(root, scenes, SECTION_SUFFIX["scene_instances"], config_path,
                            "scene_instances", ds.notes):
        sid = f.name[: -len(SECTION_SUFFIX["scene_instances"])]
        if sid in ds.scene_files:
            raise SceneError(describe("duplicate scene id", file=config_path,
                                      field="scene_instances.paths", found=[str(ds.scene_files[sid]), str(f)]))
        ds.scene_files[sid] = f
    sem = _expect_dict(doc.get("semantic_scene_descriptor_instances", {}), config_path,
                       "semantic_scene_descriptor_instances")
    ds.semantic_defaults = _expect_dict(sem.get("default_attributes", {}), config_path,
                                        "semantic_scene_descriptor_instances.default_attributes")
    for f in _section_files(root, sem, SECTION_SUFFIX["semantic_scene_descriptor_instances"],
                            config_path, "semantic_scene_descriptor_instances", ds.notes):
        ds.semantic_files[f.name] = f
    for key, val in sem.items():
        if key not in _SECTION_RESERVED and isinstance(val, str):
            ds.semantic_handles[key] = root / val
    return ds


# --------------------------------------------------------------------------- semantics
def read_lexicon(path: Path) -> dict[int, str]:
    """Semantic lexicon ``{"classes": [{"name", "id"}]}`` -> {id: name} (§10)."""
    doc = _expect_dict(read_json(path), path, None)
    classes = doc.get("classes")
    if not isinstance(classes, list):
        raise SceneError(describe("lexicon without classes", file=path, field="classes",
                                  expected="a list of {name, id}", found=type(classes).__name__))
    out: dict[int, str] = {}
    for i, c in enumerate(classes):
        if not isinstance(c, dict) or not isinstance(c.get("name"), str) or not isinstance(c.get("id"), int):
            raise SceneError(describe("bad lexicon class", file=path, record=i, field="classes",
                                      expected="{name: str, id: int}", found=c))
        if c["id"] in out:
            raise SceneError(describe("duplicate lexicon id", file=path, record=i, field="id",
                                      found=c["id"]))
        out[c["id"]] = c["name"]
    return out


@cache
def _room_synonyms() -> dict[str, str]:
    path = MANIFESTS_DIR / "scenes" / "region_labels.tsv"
    out: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines()[1:]:
        if line.strip() and not line.startswith("#"):
            label, room = line.split("\t")[:2]
            out[label.strip().lower()] = room.strip()
    return out


def normalise_room_label(label: str) -> str:
    """Map an annotation label ("Living Room", "bedroom_2") to the shared room vocabulary.

    Unknown labels are returned lower-case with spaces as underscores (never dropped).
    """
    key = re.sub(r"[\s_\-]*\d+$", "", label.strip().lower())
    syn = _room_synonyms()
    return syn.get(key, syn.get(key.replace("_", " "), key.replace(" ", "_")))


def read_regions(path: Path) -> list[Region]:
    """``region_annotations`` of a semantic config -> Regions in world frame (§10).

    habitat polygons are [x, y, z] (Y up) loops; the floor polygon is (x, -z) and is made
    counter-clockwise. ``floor_height`` and ``extrusion_height`` default to 0 and 2.5.
    """
    doc = _expect_dict(read_json(path), path, None)
    anns = doc.get("region_annotations", [])
    if not isinstance(anns, list):
        raise SceneError(describe("region_annotations must be a list", file=path,
                                  field="region_annotations"))
    regions = []
    seen: set[str] = set()
    for i, a in enumerate(anns):
        _expect_dict(a, path, "region_annotations")
        name, label = a.get("name"), a.get("label", "")
        if not isinstance(name, str) or not name:
            raise SceneError(describe("region without name", file=path, record=i, field="name"))
        if name in seen:
            raise SceneError(describe("duplicate region name", file=path, record=i, field="name", found=name))
        seen.add(name)
        loop = a.get("poly_loop")
        try:
            pts = np.array(loop, dtype=float)
        except (TypeError, ValueError):
            pts = np.zeros((0,))
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
            raise SceneError(describe("bad poly_loop", file=path, record=i, field="poly_loop",
                                      expected=">= 3 [x, y, z] points", found=loop))
        poly = np.column_stack([pts[:, 0], -pts[:, 2]])
        signed = 0.5 * (np.dot(poly[:, 0], np.roll(poly[:, 1], -1)) - np.dot(poly[:, 1], np.roll(poly[:, 0], -1)))
        if signed < 0:
            poly = poly[::-1].copy()
        regions.append(Region(region_id=name, name=normalise_room_label(str(label)), polygon=poly,
                              floor_z=float(a.get("floor_height", 0.0)),
                              height=float(a.get("extrusion_height", 2.5)), label=str(label)))
    return regions


# --------------------------------------------------------------------------- receptacle names
_HANDLE_RE = re.compile(r"^(?P<template>.+)_:(?P<index>\d{4})$")
_MESH_INDEX_RE = re.compile(r"^(?P<base>.+)\.(?P<mesh>\d{4})$")


@dataclass(frozen=True)
class UniqueName:
    """A parsed receptacle unique name ``<handle>|<receptacle name>`` (§8, §9)."""

    handle: str  # "<template>_:<NNNN>" or "stage"
    template: str | None
    instance_index: int | None
    receptacle: str  # the full receptacle name, mesh index included
    base_name: str  # receptacle name without the final ".NNNN"
    mesh_index: int | None


def parse_unique_name(text: str) -> UniqueName:
    """Parse a receptacle unique name; the mesh index is the *last* ``.NNNN`` (§9).

    Examples
    --------
    >>> u = parse_unique_name("abc_part_3_:0000|x_inside_receptacle_mesh.001.0000")
    >>> (u.template, u.instance_index, u.base_name, u.mesh_index)
    ('abc_part_3', 0, 'x_inside_receptacle_mesh.001', 0)
    """
    if text.count("|") != 1:
        raise SceneError(describe("bad receptacle unique name", expected="'<handle>|<name>'", found=text))
    handle, rec = text.split("|")
    if handle == "stage":
        template, index = None, None
    else:
        m = _HANDLE_RE.match(handle)
        if not m:
            raise SceneError(describe("bad instance handle in receptacle name",
                                      expected="'<template>_:<NNNN>' or 'stage'", found=handle))
        template, index = m["template"], int(m["index"])
    mm = _MESH_INDEX_RE.match(rec)
    base, mesh = (mm["base"], int(mm["mesh"])) if mm else (rec, None)
    return UniqueName(handle, template, index, rec, base, mesh)


# --------------------------------------------------------------------------- filter files
@dataclass(frozen=True)
class FilterFile:
    """A ``*.rec_filter.json`` (§9): list name -> receptacle unique names, plus scalars."""

    path: Path
    lists: dict[str, tuple[str, ...]]
    scalars: dict[str, float]

    def status_of(self, unique_name: str) -> str:
        """The list a receptacle is in: an excluding list wins, then within_set, then active."""
        for key in FILTER_EXCLUDING:
            if unique_name in self.lists.get(key, ()):
                return key
        if unique_name in self.lists.get("within_set", ()):
            return "within_set"
        if unique_name in self.lists.get("active", ()):
            return "active"
        return "unlisted"


def read_filter_file(path: Path) -> FilterFile:
    """Parse a filter file; unknown keys and malformed names are errors naming the entry."""
    doc = _expect_dict(read_json(path), path, None)
    lists: dict[str, tuple[str, ...]] = {}
    scalars: dict[str, float] = {}
    for key, val in doc.items():
        if key.startswith("_"):
            continue  # annotation keys such as the excerpt's "_note"
        if key in FILTER_LIST_KEYS:
            if not isinstance(val, list) or not all(isinstance(v, str) for v in val):
                raise SceneError(describe("filter list must hold strings", file=path, field=key, found=val))
            for i, v in enumerate(val):
                try:
                    parse_unique_name(v)
                except SceneError as exc:
                    raise SceneError(describe(str(exc), file=path, record=i, field=key)) from exc
            lists[key] = tuple(val)
        elif key in FILTER_SCALAR_KEYS:
            if not isinstance(val, int | float):
                raise SceneError(describe("filter scalar must be a number", file=path, field=key, found=val))
            scalars[key] = float(val)
        else:
            raise SceneError(describe("unknown filter-file key", file=path, field=key,
                                      expected=f"one of {sorted(FILTER_LIST_KEYS + FILTER_SCALAR_KEYS)}"))
    return FilterFile(path=path, lists=lists, scalars=scalars)


# --------------------------------------------------------------------------- configs
def parse_receptacle_entries(user_defined: dict, file: Path) -> list[tuple[str, dict]]:
    """The ``receptacle_*`` sub-configs of ``user_defined`` (§8), validated, in key order."""
    out = []
    for key, sub in user_defined.items():
        if not key.startswith("receptacle_"):
            continue
        fld = f"user_defined.{key}"
        if "receptacle_mesh_" not in key and "receptacle_aabb_" not in key:
            raise SceneError(describe("receptacle key of unknown kind", file=file, field=fld,
                                      expected="a key containing 'receptacle_mesh_' or 'receptacle_aabb_'"))
        _expect_dict(sub, file, fld)
        for req in ("position", "scale"):
            if req not in sub:
                raise SceneError(describe("receptacle field missing", file=file, field=f"{fld}.{req}",
                                          expected="a list of 3 numbers"))
        if "receptacle_mesh_" in key and "mesh_filepath" not in sub:
            raise SceneError(describe("mesh receptacle without mesh_filepath", file=file,
                                      field=f"{fld}.mesh_filepath"))
        out.append((key, sub))
    return out


def template_scale(attrs: dict, file: Path) -> np.ndarray:
    """Template scale x units_to_meters, (3,)."""
    scale = _vec(attrs, "scale", 3, (1.0, 1.0, 1.0), file)
    return scale * float(attrs.get("units_to_meters", 1.0))


def template_orientation(attrs: dict, file: Path) -> np.ndarray:
    up = _vec(attrs, "up", 3, (0.0, 1.0, 0.0), file)
    front = _vec(attrs, "front", 3, (0.0, 0.0, -1.0), file)
    return orientation_matrix(up, front, file)


# --------------------------------------------------------------------------- scene loading
@dataclass
class _Build:
    """Mutable state while one scene is assembled."""

    tol: ReaderTolerances
    strict: bool
    exclusions: list[Exclusion] = field(default_factory=list)
    receptacles: list[Receptacle] = field(default_factory=list)
    names: dict[str, str] = field(default_factory=dict)

    def exclude(self, ex: Exclusion) -> None:
        if self.strict:
            raise SceneError(ex.detail)
        self.exclusions.append(ex)


def _receptacle_meshes(key: str, sub: dict, tmpl: Template, frame_hab: np.ndarray,
                       stage_mesh_identity: bool) -> list[tuple[str, str, trimesh.Trimesh, str]]:
    """Geometry of one receptacle entry in the habitat frame.

    Returns (name, kind, mesh_hab, source) per receptacle: an AABB gives one closed box
    (``interior``), a mesh file gives one ``support`` surface per sub-mesh, ``.NNNN``.
    """
    file = tmpl.source_file
    fld = f"user_defined.{key}"
    name = sub.get("name", key)
    position = _vec(sub, "position", 3, None, file, key)
    scale = _vec(sub, "scale", 3, None, file, key)
    if "receptacle_aabb_" in key:
        if np.any(scale <= 0):
            raise SceneError(describe("AABB receptacle scale must be positive half extents",
                                      file=file, field=f"{fld}.scale", found=list(scale)))
        box = trimesh.creation.box(extents=2.0 * scale)  # scale is the half extent (§1, §8)
        rot = quat_wxyz_to_matrix(_vec(sub, "rotation", 4, (1, 0, 0, 0), file, key))
        box.apply_transform(_homog(rot=rot, trans=position))  # rotated about its own centre
        box.apply_transform(frame_hab)
        return [(name, "interior", box, "aabb")]
    path = _resolve_asset(tmpl.base_dir, sub["mesh_filepath"], file, f"{fld}.mesh_filepath")
    frame = np.eye(4) if stage_mesh_identity else frame_hab
    out = []
    for i, (_, mesh) in enumerate(load_submeshes(path, file, f"{fld}.mesh_filepath")):
        out.append((f"{name}.{i:04d}", "support", mesh.copy().apply_transform(frame), "mesh"))
    return out


def _add_receptacles(b: _Build, tmpl: Template, handle: str, parent: Furniture | None,
                     frame_hab: np.ndarray, parent_bounds: np.ndarray,
                     stage_frame_hab: np.ndarray | None = None,
                     link_frames: dict[str, np.ndarray] | None = None) -> None:
    """Parse, place and check every receptacle of one template instance (§8).

    ``link_frames`` (articulated objects, §7): link name -> habitat-frame link transform
    (instance scale included); every entry must then name its ``parent_link``.
    """
    user = tmpl.attributes.get("user_defined", {})
    if not isinstance(user, dict):
        return
    for key, sub in parse_receptacle_entries(user, tmpl.source_file):
        fld = f"user_defined.{key}"
        if link_frames is not None:
            link = sub.get("parent_link")
            if link not in link_frames:
                msg = describe("articulated receptacle must name an existing parent_link", file=tmpl.source_file,
                               field=f"{fld}.parent_link", expected=sorted(link_frames), found=link)
                raise SceneError(msg)
            frame_hab = link_frames[link]
        elif "parent_link" in sub:
            raise SceneError(describe("parent_link on a receptacle of a rigid object or stage",
                                      file=tmpl.source_file, field=f"{fld}.parent_link", found=sub["parent_link"]))
        up_local = _principal_axis(_vec(sub, "up", 3, (0, 1, 0), tmpl.source_file, key),
                                   tmpl.source_file, f"{fld}.up")
        is_stage = parent is None
        if is_stage and "receptacle_aabb_" in key:
            frame = stage_frame_hab  # stage AABBs live in stage-asset coordinates
        else:
            frame = frame_hab
        # Stage receptacles keep ``up`` in the habitat world frame (the stage is the world):
        # simple_room's Z-up stage AABB is only upright that way, and its box then spans the
        # documented footprint of the 2 m block (scene-format.md section 8).
        rot = np.eye(3) if is_stage else _rotation_part(frame)
        up_hab = rot @ up_local
        up_hab /= np.linalg.norm(up_hab)
        for name, kind, mesh_hab, source in _receptacle_meshes(key, sub, tmpl, frame, is_stage):
            rid = f"{handle}|{name}"
            mesh = mesh_hab.apply_transform(HABITAT_TO_WORLD)
            up = HABITAT_TO_WORLD[:3, :3] @ up_hab
            where_ = f"{tmpl.source_file}: field '{fld}'"
            if rid in b.names:
                raise SceneError(describe("duplicate receptacle unique name", file=tmpl.source_file,
                                          field=fld, found=rid))
            b.names[rid] = where_
            if float(-up_hab @ GRAVITY_HAB) < b.tol.tilt_tolerance:
                b.exclude(Exclusion("receptacle", rid, "tilted",
                                    f"{where_}: receptacle {rid} is tilted (dot(down, gravity) "
                                    f"{float(-up_hab @ GRAVITY_HAB):.3f} < {b.tol.tilt_tolerance})",
                                    str(tmpl.source_file), fld))
                continue
            if kind == "support":
                _orient_faces(mesh, up)
            problem = _outside_parent(mesh.bounds, parent_bounds, b.tol)
            if problem:
                b.exclude(Exclusion("receptacle", rid, "outside_parent",
                                    f"{where_}: receptacle {rid} lies outside its parent "
                                    f"{handle} ({problem})", str(tmpl.source_file), fld))
                continue
            b.receptacles.append(Receptacle(
                receptacle_id=rid, name=name, kind=kind,
                parent_id=None if parent is None else parent.instance_id,
                region_id=None, mesh=mesh, up=up, source=source))


def _rotation_part(m: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a (4, 4) T·R·S transform (scale removed column-wise)."""
    lin = m[:3, :3]
    return lin / np.linalg.norm(lin, axis=0, keepdims=True)


def _orient_faces(mesh: trimesh.Trimesh, up: np.ndarray) -> None:
    """Flip triangles wound against ``up`` so placeable faces point up."""
    normals = mesh.face_normals
    flip = normals @ up < 0
    if flip.any():
        faces = mesh.faces.copy()
        faces[flip] = faces[flip][:, ::-1]
        mesh.faces = faces


def _outside_parent(rb: np.ndarray, pb: np.ndarray, tol: ReaderTolerances) -> str:
    """'' when receptacle bounds ``rb`` sit on/in parent bounds ``pb`` (both (2, 3)), else why."""
    m = tol.parent_margin_m
    if np.any(rb[0, :2] < pb[0, :2] - m) or np.any(rb[1, :2] > pb[1, :2] + m):
        return (f"footprint x {rb[0, 0]:.3f}..{rb[1, 0]:.3f} y {rb[0, 1]:.3f}..{rb[1, 1]:.3f} "
                f"exceeds parent x {pb[0, 0]:.3f}..{pb[1, 0]:.3f} y {pb[0, 1]:.3f}..{pb[1, 1]:.3f} by > {m} m")
    if rb[0, 2] < pb[0, 2] - m or rb[0, 2] > pb[1, 2] + tol.support_gap_max_m:
        return (f"bottom z {rb[0, 2]:.3f} not within parent z {pb[0, 2]:.3f}..{pb[1, 2]:.3f} "
                f"(+{tol.support_gap_max_m} m)")
    return ""


def _instance_transform(inst: dict, tmpl: Template, file: Path, record: int | str,
                        origin: str, mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(world_T_asset, world_T_receptacle_frame), both habitat frame, (4, 4) (§4).

    ``world_T_asset = T · R · S · O``; receptacles of rigid objects use the instance node
    frame ``T · R · S`` (the up/front re-orientation is baked into the mesh data).
    ``mesh`` is the template mesh in its asset frame, used for the COM origin.
    """
    t = _vec(inst, "translation", 3, (0, 0, 0), file, record)
    q = _vec(inst, "rotation", 4, (1, 0, 0, 0), file, record)
    s = template_scale(tmpl.attributes, tmpl.source_file)
    s = s * float(inst.get("uniform_scale", 1.0)) * _vec(inst, "non_uniform_scale", 3, (1, 1, 1), file, record)
    if np.any(s <= 0):
        raise SceneError(describe("scale must be positive", file=file, record=record,
                                  field="non_uniform_scale", found=list(s)))
    o = template_orientation(tmpl.attributes, tmpl.source_file)
    r = quat_wxyz_to_matrix(q)
    if origin == "com":
        if "COM" in tmpl.attributes:
            com = _vec(tmpl.attributes, "COM", 3, None, tmpl.source_file) * s
        else:  # centre of the render AABB in the re-oriented, scaled frame
            oriented = mesh.bounds @ o.T
            com = (oriented.min(axis=0) + oriented.max(axis=0)) / 2.0 * s
        t = t - r @ com
    node = _homog(rot=r, trans=t, scale=s)
    asset = node @ _homog(rot=o)
    return asset, node


def _translation_origin(inst: dict, scene_doc: dict, file: Path, record: int | str) -> str:
    val = inst.get("translation_origin", scene_doc.get("translation_origin", "com"))
    val = str(val).lower()
    if val not in ("asset_local", "com"):
        raise SceneError(describe("unknown translation_origin", file=file, record=record,
                                  field="translation_origin", expected="asset_local or COM", found=val))
    return val


def _motion_type(inst: dict, file: Path, record: int | str) -> str:
    val = str(inst.get("motion_type", "static")).lower()  # habitat lowercases (§1)
    if val not in ("static", "kinematic", "dynamic"):
        raise SceneError(describe("unknown motion_type", file=file, record=record, field="motion_type",
                                  expected="STATIC, KINEMATIC or DYNAMIC (any case)", found=inst.get("motion_type")))
    return val


def _template_mesh(tmpl: Template) -> trimesh.Trimesh:
    attrs = tmpl.attributes
    return load_mesh(_resolve_asset(tmpl.base_dir, attrs.get("render_asset"), tmpl.source_file,
                                    "render_asset"), tmpl.source_file, "render_asset")


def _semantics(ds: SceneDataset, scene_id: str, scene_doc: dict, file: Path,
               b: _Build) -> tuple[list[Region], dict[int, str], str | None]:
    """Regions and lexicon named by the scene's ``semantic_scene_instance`` (§3, §10)."""
    value = scene_doc.get("semantic_scene_instance", ds.scene_defaults.get("semantic_scene_instance", ""))
    value = str(value).replace(CONFIG_NAME_TOKEN, scene_id)
    if not value:
        return [], {}, None
    regions: list[Region] = []
    lexicon_path: Path | None = None
    sem_file: Path | None = None
    if value in ds.semantic_handles:
        target = ds.semantic_handles[value]
        if target.name.endswith(SECTION_SUFFIX["semantic_scene_descriptor_instances"]):
            sem_file = target
        else:
            lexicon_path = target
    elif value in ds.semantic_files:
        sem_file = ds.semantic_files[value]
    elif (ds.root / value).is_file():
        sem_file = ds.root / value
    else:
        b.exclude(Exclusion("semantics", value, "unresolved",
                            f"{file}: semantic_scene_instance {value!r} names no semantic file or handle "
                            f"of {ds.config_path.name}; the scene has no regions", str(file),
                            "semantic_scene_instance"))
        return [], {}, None
    if sem_file is not None:
        if not sem_file.is_file():
            raise SceneError(describe("semantic config not found", file=ds.config_path,
                                      field="semantic_scene_descriptor_instances", found=str(sem_file)))
        regions = read_regions(sem_file)
        doc = read_json(sem_file)
        rel = doc.get("semantic_descriptor_filename", ds.semantic_defaults.get("semantic_descriptor_filename"))
        if rel:
            lexicon_path = sem_file.parent / rel
    lexicon: dict[int, str] = {}
    if lexicon_path is not None:
        if lexicon_path.is_file():
            lexicon = read_lexicon(lexicon_path)
        else:
            b.exclude(Exclusion("semantics", str(lexicon_path), "missing_lexicon",
                                f"{sem_file or ds.config_path}: lexicon {lexicon_path} not found; "
                                "categories fall back to template names", str(sem_file or ds.config_path),
                                "semantic_descriptor_filename"))
    return regions, lexicon, str(sem_file) if sem_file else None


def load_scene(dataset_config: Path, scene_id: str, *, strict: bool = False,
               tolerances: ReaderTolerances | None = None,
               dataset: SceneDataset | None = None) -> Scene:
    """Read one scene of a habitat scene dataset into the Z-up :class:`Scene` model.

    Parameters
    ----------
    dataset_config : Path
        The ``*.scene_dataset_config.json`` file.
    scene_id : str
        Scene instance name (file name without ``.scene_instance.json``).
    strict : bool
        Raise :class:`SceneError` for per-receptacle problems instead of recording exclusions.
    tolerances : ReaderTolerances, optional
        Defaults to ``manifests/scenes/reader_tolerances.json``.
    dataset : SceneDataset, optional
        An already parsed dataset (saves re-indexing when loading many scenes).
    """
    ds = dataset or load_dataset(Path(dataset_config))
    tol = tolerances or ReaderTolerances.load()
    if scene_id not in ds.scene_files:
        known = ds.scene_ids()
        msg = describe("unknown scene id", file=ds.config_path, field="scene_instances",
                       expected=f"one of {known[:8]}{' ...' if len(known) > 8 else ''}", found=scene_id)
        raise SceneError(msg)
    file = ds.scene_files[scene_id]
    doc = _expect_dict(read_json(file), file, None)
    return assemble_scene(ds, scene_id, doc, file, tol, strict)


def scene_from_configs(scene_id: str, *, stage_config: Path | None = None,
                       objects: Iterable[tuple[Path, dict]] = (), strict: bool = False,
                       tolerances: ReaderTolerances | None = None) -> Scene:
    """A scene from loose stage/object config files, as habitat loads a stage by path.

    ``objects`` holds (object_config path, instance dict with translation/rotation/...)
    pairs; translations are ``asset_local``. Used for test assets that ship no dataset
    config (``simple_room.stage_config.json``, ``chair.object_config.json``).
    """
    anchor = Path(stage_config or next(iter(objects))[0]).resolve()
    ds = SceneDataset(config_path=anchor)
    doc: dict = {"translation_origin": "asset_local", "object_instances": []}
    if stage_config is not None:
        p = Path(stage_config).resolve()
        ds.stages = _index_templates([p], p.parent, "stage", {}, p)
        doc["stage_instance"] = {"template_name": p.name.split(".")[0]}
    for path, inst in objects:
        p = Path(path).resolve()
        ds.objects.update(_index_templates([p], p.parent, "object", {}, p))
        doc["object_instances"].append({**inst, "template_name": p.name.split(".")[0]})
    return assemble_scene(ds, scene_id, doc, anchor, tolerances or ReaderTolerances.load(), strict)


def assemble_scene(ds: SceneDataset, scene_id: str, doc: dict, file: Path,
                   tol: ReaderTolerances, strict: bool) -> Scene:
    """Build the Scene of one parsed scene-instance document ``doc`` (read from ``file``)."""
    b = _Build(tol=tol, strict=strict, exclusions=list(ds.notes))

    stage_mesh, stage_frame = _load_stage(ds, doc, file)
    furniture: list[Furniture] = []
    counts: dict[str, int] = {}
    pending: list[tuple[Template, Furniture, np.ndarray]] = []
    instances = doc.get("object_instances", [])
    if not isinstance(instances, list):
        raise SceneError(describe("object_instances must be a list", file=file, field="object_instances"))
    for i, inst in enumerate(instances):
        _expect_dict(inst, file, f"object_instances[{i}]")
        name = inst.get("template_name")
        if not isinstance(name, str):
            raise SceneError(describe("template_name missing", file=file, record=i, field="template_name"))
        tmpl = ds.template(name, "object", file=file, record=i)
        short = Path(name).name.split(".")[0]
        handle = f"{short}_:{counts.get(short, 0):04d}"  # habitat's per-template counter (§4)
        counts[short] = counts.get(short, 0) + 1
        mesh_asset = _template_mesh(tmpl)
        asset_T, node_T = _instance_transform(inst, tmpl, file, i, _translation_origin(inst, doc, file, i),
                                              mesh_asset)
        mesh = mesh_asset.copy().apply_transform(to_world(asset_T))
        sem_id = tmpl.attributes.get("semantic_id")
        furn = Furniture(instance_id=handle, template=short, category=short, transform=to_world(asset_T),
                         mesh=mesh, motion_type=_motion_type(inst, file, i),
                         semantic_id=int(sem_id) if isinstance(sem_id, int) else None)
        furniture.append(furn)
        pending.append((tmpl, furn, node_T))
    ao_pending = []
    ao_counts: dict[str, int] = {}
    aos = doc.get("articulated_object_instances", []) or []
    if not isinstance(aos, list):
        raise SceneError(describe("articulated_object_instances must be a list", file=file,
                                  field="articulated_object_instances"))
    for i, inst in enumerate(aos):
        furn, tmpl, link_frames = _articulated_instance(ds, inst, file, i, ao_counts)
        furniture.append(furn)
        ao_pending.append((tmpl, furn, link_frames))

    stage_tmpl = ds.template(doc.get("stage_instance", {}).get("template_name", ""), "stage",
                             file=file, record="stage_instance") if doc.get("stage_instance") else None
    if stage_tmpl is not None:
        _add_receptacles(b, stage_tmpl, "stage", None, stage_frame, np.asarray(stage_mesh.bounds) if len(stage_mesh.faces) else np.zeros((2, 3)),
                         stage_frame_hab=stage_frame)
    for tmpl, furn, node_T in pending:
        _add_receptacles(b, tmpl, furn.instance_id, furn, node_T, furn.bounds)
    for tmpl, furn, link_frames in ao_pending:
        _add_receptacles(b, tmpl, furn.instance_id, furn, np.eye(4), furn.bounds, link_frames=link_frames)

    regions, lexicon, sem_file = _semantics(ds, scene_id, doc, file, b)
    scene_regions = tuple(regions)
    categories = read_category_tables(ds.root)
    furniture = [_with_region_and_category(f, scene_regions, lexicon, categories) for f in furniture]
    receptacles = _assign_receptacle_regions(b, scene_regions, file)
    filter_path = _filter_path(ds, doc, file)
    if filter_path is not None:
        receptacles = _apply_filter(b, receptacles, read_filter_file(filter_path))
    meta = {"dataset_config": str(ds.config_path), "scene_instance": str(file),
            "semantic_config": sem_file, "filter_file": str(filter_path) if filter_path else None}
    user = doc.get("user_defined", {})
    if isinstance(user, dict) and isinstance(user.get("evoworld"), dict):
        meta["generator"] = user["evoworld"]
    return Scene(scene_id=scene_id, regions=scene_regions, furniture=tuple(furniture),
                 receptacles=tuple(receptacles), static_mesh=stage_mesh,
                 doors=_read_doors(doc, file), source_path=str(file), exclusions=tuple(b.exclusions),
                 metadata=meta)


def _load_stage(ds: SceneDataset, doc: dict, file: Path) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Stage mesh in world frame and the stage's habitat-frame transform T·R·S·O (§6)."""
    inst = doc.get("stage_instance")
    if not inst:
        return trimesh.Trimesh(), np.eye(4)
    _expect_dict(inst, file, "stage_instance")
    tmpl = ds.template(inst.get("template_name", ""), "stage", file=file, record="stage_instance")
    t = _vec(inst, "translation", 3, (0, 0, 0), file, "stage_instance")
    r = quat_wxyz_to_matrix(_vec(inst, "rotation", 4, (1, 0, 0, 0), file, "stage_instance"))
    s = template_scale(tmpl.attributes, tmpl.source_file) * float(inst.get("uniform_scale", 1.0))
    s = s * _vec(inst, "non_uniform_scale", 3, (1, 1, 1), file, "stage_instance")
    frame = _homog(rot=r, trans=t, scale=s) @ _homog(rot=template_orientation(tmpl.attributes, tmpl.source_file))
    mesh = _template_mesh(tmpl).apply_transform(to_world(frame))
    return mesh, frame


#: Category tables of an hssd-hab checkout, tried in order (§10): (relative path, category columns).
CATEGORY_TABLES = (
    ("metadata/fpmodels-with-decomposed.csv", ("main_category", "name")),
    ("metadata/object_categories_filtered.csv", ("clean_category",)),
    ("semantics/objects.csv", ("main_category", "category", "clean_category", "name")),
)


def read_category_tables(root: Path) -> dict[str, str]:
    """Template id -> category from the first category CSVs found under a dataset root.

    The header of ``semantics/objects.csv`` is unverified, so columns are detected: an
    ``id`` column plus the first present category column. A table without them is a
    SceneError naming the file; missing tables are simply absent (categories then come
    from the lexicon or the template name).
    """
    import csv

    out: dict[str, str] = {}
    for rel, cols in CATEGORY_TABLES:
        path = root / rel
        if not path.is_file():
            continue
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            col = next((c for c in cols if c in header), None)
            if "id" not in header or col is None:
                raise SceneError(describe("category table without id/category columns", file=path, line=1,
                                          expected=f"'id' and one of {list(cols)}", found=header))
            for row in reader:
                if row["id"] and row[col] and row["id"] not in out:
                    out[row["id"]] = row[col]
    return out


def _with_region_and_category(f: Furniture, regions: tuple[Region, ...],
                              lexicon: dict[int, str], categories: dict[str, str]) -> Furniture:
    b = f.bounds
    region = _region_at(regions, b.mean(axis=0)[:2], float(b[0, 2]))
    if f.template in categories:
        category = categories[f.template]
    elif f.semantic_id is not None:
        category = lexicon.get(f.semantic_id, f.category)
    else:
        category = f.category
    return Furniture(instance_id=f.instance_id, template=f.template, category=category,
                     transform=f.transform, mesh=f.mesh, region_id=region, motion_type=f.motion_type,
                     semantic_id=f.semantic_id)


def _region_at(regions: tuple[Region, ...], xy: np.ndarray, z: float | None = None) -> str | None:
    """First region whose polygon holds ``xy`` and whose extrusion holds ``z`` (§10).

    habitat's rule is ``floor <= y <= floor + extrusion``; furniture standing on the floor
    may dip a few centimetres below it, hence the 0.05 m allowance.
    """
    for region in regions:
        if z is not None and not region.floor_z - 0.05 <= z <= region.floor_z + region.height:
            continue
        if bool(region.contains(np.asarray(xy)[None])[0]):
            return region.region_id
    return None


def _assign_receptacle_regions(b: _Build, regions: tuple[Region, ...], file: Path) -> list[Receptacle]:
    out = []
    for r in b.receptacles:
        region = _region_at(regions, r.bounds.mean(axis=0)[:2], r.height) if regions else None
        if regions and region is None:
            b.exclude(Exclusion("receptacle", r.receptacle_id, "outside_regions",
                                f"{file}: receptacle {r.receptacle_id} centre lies in no region "
                                "of the semantic config", str(file), "region_annotations"))
            continue
        out.append(Receptacle(receptacle_id=r.receptacle_id, name=r.name, kind=r.kind,
                              parent_id=r.parent_id, region_id=region, mesh=r.mesh, up=r.up,
                              source=r.source, status=r.status))
    return out


def _filter_path(ds: SceneDataset, doc: dict, file: Path) -> Path | None:
    user = doc.get("user_defined", {})
    rel = user.get("scene_filter_file") if isinstance(user, dict) else None
    if not rel:
        return None
    path = ds.root / rel
    if not path.is_file():
        raise SceneError(describe("scene filter file not found", file=file,
                                  field="user_defined.scene_filter_file", found=str(path)))
    return path


def _apply_filter(b: _Build, receptacles: list[Receptacle], ff: FilterFile) -> list[Receptacle]:
    """Set each receptacle's status; names in the file that match nothing are recorded (§9)."""
    known = {r.receptacle_id for r in receptacles} | {e.item for e in b.exclusions}
    for key, names in sorted(ff.lists.items()):
        for name in names:
            if name not in known:
                b.exclude(Exclusion("filter_entry", name, "unmatched",
                                    f"{ff.path}: {key} entry {name!r} matches no receptacle of the scene",
                                    str(ff.path), key))
    return [Receptacle(receptacle_id=r.receptacle_id, name=r.name, kind=r.kind, parent_id=r.parent_id,
                       region_id=r.region_id, mesh=r.mesh, up=r.up, source=r.source,
                       status=ff.status_of(r.receptacle_id)) for r in receptacles]


def _read_doors(doc: dict, file: Path):
    """Doors recorded by the procedural generator in ``user_defined.evoworld.doors`` (HSSD has none)."""
    from .scene import Door

    user = doc.get("user_defined", {})
    gen = user.get("evoworld", {}) if isinstance(user, dict) else {}
    doors = []
    for i, d in enumerate(gen.get("doors", []) if isinstance(gen, dict) else []):
        try:
            doors.append(Door(door_id=str(d["door_id"]), region_a=d["region_a"], region_b=d["region_b"],
                              center=np.array(d["center"], dtype=float), width=float(d["width"]),
                              yaw=float(d.get("yaw", 0.0))))
        except (KeyError, TypeError, ValueError) as exc:
            raise SceneError(describe("bad door record", file=file, record=i,
                                      field=f"user_defined.evoworld.doors.{exc}")) from exc
    return tuple(doors)


def find_dataset_configs(scene_root: Path) -> list[Path]:
    """``*.scene_dataset_config.json`` files directly under a scene root (e.g. hssd-hab)."""
    return sorted(Path(scene_root).glob("*.scene_dataset_config.json"))


# --------------------------------------------------------------------------- articulated objects
@dataclass(frozen=True)
class UrdfModel:
    """Links (visual meshes) and joints of a URDF, frames as written (habitat Y up)."""

    path: Path
    root: str
    visuals: dict[str, tuple[tuple[np.ndarray, Path, np.ndarray], ...]]  # link -> (origin, mesh, scale)
    joints: tuple[tuple[str, str, str, str, np.ndarray, np.ndarray], ...]  # name, type, parent, child, origin, axis


def _origin(el) -> np.ndarray:
    if el is None:
        return np.eye(4)
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    m = trimesh.transformations.euler_matrix(*rpy, axes="sxyz")
    m[:3, 3] = xyz
    return m


def read_urdf(path: Path) -> UrdfModel:
    """Parse the kinematic tree and visual meshes of a URDF (one root link required)."""
    import xml.etree.ElementTree as ET

    try:
        robot = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SceneError(describe(f"unreadable URDF ({exc})", file=path)) from exc
    visuals: dict[str, tuple] = {}
    for link in robot.findall("link"):
        items = []
        for vis in link.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue  # primitive visuals carry no asset; collision-only shapes are ignored
            scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
            items.append((_origin(vis.find("origin")), path.parent / mesh.get("filename", ""),
                          scale if scale.size == 3 else np.repeat(scale, 3)))
        visuals[link.get("name")] = tuple(items)
    joints = []
    for j in robot.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise SceneError(describe("joint without parent/child", file=path, field=f"joint {j.get('name')}"))
        axis = np.array([float(v) for v in (j.find("axis").get("xyz") if j.find("axis") is not None else "1 0 0").split()])
        joints.append((j.get("name"), j.get("type"), parent.get("link"), child.get("link"), _origin(j.find("origin")),
                       axis / max(np.linalg.norm(axis), 1e-12)))
    children = {c for _, _, _, c, _, _ in joints}
    roots = [n for n in visuals if n not in children]
    if len(roots) != 1:
        raise SceneError(describe("URDF must have exactly one root link", file=path, found=roots))
    return UrdfModel(path, roots[0], visuals, tuple(joints))


def link_transforms(model: UrdfModel, base: np.ndarray, pose: dict[str, float]) -> dict[str, np.ndarray]:
    """Link name -> (4, 4) transform for joint positions ``pose`` (missing joints at 0)."""
    frames = {model.root: base}
    pending = list(model.joints)
    while pending:
        progressed = False
        for j in list(pending):
            name, jtype, parent, child, origin, axis = j
            if parent not in frames:
                continue
            q = float(pose.get(name, 0.0))
            if jtype in ("revolute", "continuous"):
                motion = trimesh.transformations.rotation_matrix(q, axis)
            elif jtype == "prismatic":
                motion = trimesh.transformations.translation_matrix(axis * q)
            else:
                motion = np.eye(4)
            frames[child] = frames[parent] @ origin @ motion
            pending.remove(j)
            progressed = True
        if not progressed:
            raise SceneError(describe("URDF joints do not form a tree from the root", file=model.path,
                                      found=[j[0] for j in pending]))
    return frames


def _joint_pose(inst: dict, model: UrdfModel, file: Path, record: int) -> dict[str, float]:
    """``initial_joint_pose``: {joint: value}, or a list over the movable joints in file order."""
    raw = inst.get("initial_joint_pose")
    movable = [j[0] for j in model.joints if j[1] in ("revolute", "continuous", "prismatic")]
    if raw is None:
        return {}
    if isinstance(raw, dict):
        unknown = sorted(set(raw) - set(movable))
        if unknown:
            raise SceneError(describe("initial_joint_pose names unknown joints", file=file, record=record,
                                      field="initial_joint_pose", expected=movable, found=unknown))
        return {k: float(v) for k, v in raw.items()}
    if isinstance(raw, list) and len(raw) == len(movable):
        return dict(zip(movable, (float(v) for v in raw), strict=True))
    raise SceneError(describe("bad initial_joint_pose", file=file, record=record, field="initial_joint_pose",
                              expected=f"a dict or a list of {len(movable)} numbers", found=raw))


def _articulated_instance(ds: SceneDataset, inst: dict, file: Path, i: int,
                          counts: dict[str, int]) -> tuple[Furniture, Template, dict[str, np.ndarray]]:
    """One ``articulated_object_instances`` entry -> Furniture (all links at their initial pose).

    The translation places the base link (habitat AOs are positioned by their base frame);
    ``uniform_scale`` of the template and the instance multiply link frames, meshes and
    receptacles (§7).
    """
    _expect_dict(inst, file, f"articulated_object_instances[{i}]")
    name = inst.get("template_name")
    if not isinstance(name, str):
        raise SceneError(describe("template_name missing", file=file, record=i,
                                  field="articulated_object_instances.template_name"))
    tmpl = ds.template(name, "articulated_object", file=file, record=i)
    urdf = tmpl.base_dir / str(tmpl.attributes.get("urdf_filepath", ""))
    if not urdf.is_file():
        raise SceneError(describe("URDF not found", file=tmpl.source_file, field="urdf_filepath", found=str(urdf)))
    model = read_urdf(urdf)
    scale = float(tmpl.attributes.get("uniform_scale", 1.0)) * float(inst.get("uniform_scale", 1.0))
    t = _vec(inst, "translation", 3, (0, 0, 0), file, i)
    r = quat_wxyz_to_matrix(_vec(inst, "rotation", 4, (1, 0, 0, 0), file, i))
    base = _homog(rot=r, trans=t, scale=np.full(3, scale))
    frames = link_transforms(model, base, _joint_pose(inst, model, file, i))
    parts = []
    for link, items in model.visuals.items():
        for origin, mesh_path, mscale in items:
            if not mesh_path.is_file():
                raise SceneError(describe("mesh file not found", file=urdf, field=f"link {link} visual mesh",
                                          found=str(mesh_path)))
            m = load_mesh(mesh_path, urdf, f"link {link} visual mesh")
            m.apply_transform(frames[link] @ origin @ np.diag([*mscale, 1.0]))
            parts.append(m)
    if not parts and tmpl.attributes.get("render_asset"):  # skinned AOs: one render asset on the base
        parts.append(_template_mesh(tmpl).apply_transform(frames[model.root]))
    if not parts:
        raise SceneError(describe("articulated object has no visual mesh", file=urdf, field="visual"))
    mesh = trimesh.util.concatenate(parts).apply_transform(HABITAT_TO_WORLD)
    short = Path(name).name.split(".")[0]
    handle = f"{short}_:{counts.get(short, 0):04d}"
    counts[short] = counts.get(short, 0) + 1
    default_motion = "static" if inst.get("fixed_base", False) else "dynamic"
    motion = _motion_type({"motion_type": inst.get("motion_type", default_motion)}, file, i)
    sem_id = tmpl.attributes.get("semantic_id")
    furn = Furniture(instance_id=handle, template=short, category=short, transform=to_world(base), mesh=mesh,
                     motion_type=motion, semantic_id=int(sem_id) if isinstance(sem_id, int) else None)
    return furn, tmpl, frames


# --------------------------------------------------------------------------- validation
def check_scene(scene: Scene) -> list[str]:
    """Consistency problems of a loaded scene (empty list when it is sound).

    Checks: a non-empty stage; unique ids; every kept receptacle's parent exists and, when
    the scene has regions, the receptacle lies in one; regions do not overlap; doors name
    existing regions. Exclusions are not problems: they are reported separately.
    """
    problems: list[str] = []
    if len(scene.static_mesh.faces) == 0:
        problems.append("stage mesh is empty")
    furn = scene.furniture_by_id()
    if len(furn) != len(scene.furniture):
        problems.append("duplicate furniture instance ids")
    if len(scene.receptacle_by_id()) != len(scene.receptacles):
        problems.append("duplicate receptacle ids")
    regions = scene.region_by_id()
    for r in scene.receptacles:
        if r.parent_id is not None and r.parent_id not in furn:
            problems.append(f"receptacle {r.receptacle_id}: parent {r.parent_id} is not in the scene")
        if regions and r.region_id not in regions:
            problems.append(f"receptacle {r.receptacle_id} lies in no region")
    problems.extend(_region_overlaps(scene.regions))
    for d in scene.doors:
        for side in (d.region_a, d.region_b):
            if side is not None and side not in regions:
                problems.append(f"door {d.door_id} names unknown region {side}")
    return problems


def _region_overlaps(regions: tuple[Region, ...], tol_m2: float = 1e-3) -> list[str]:
    from shapely.geometry import Polygon

    polys = [(r.region_id, Polygon(r.polygon)) for r in regions]
    out = []
    for i, (a, pa) in enumerate(polys):
        for b, pb in polys[i + 1:]:
            area = pa.intersection(pb).area if pa.is_valid and pb.is_valid else 0.0
            if area > tol_m2:
                out.append(f"regions {a} and {b} overlap by {area:.3f} m^2")
    return out
