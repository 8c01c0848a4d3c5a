"""The scene catalog: which houses exist, their seeds, splits, and how to get them on disk.

``manifests/scenes/catalog.tsv`` (authored) lists the built-in procedural houses: 54 for the
paper-scale release (the paper builds on 54 HSSD scenes) and held-out houses, each with its
room program and seed. Seeds are derived from the catalog's root seed with
:func:`evoworld_build.seeding.derive_int` and written into the file, so the catalog is the
record and :func:`check_catalog` verifies it. One row is flagged as the default scene.

:func:`materialize` writes a house in the hssd layout (once; a stamp records what was
written) and :func:`load` reads it back through the one reader, :mod:`evoworld_build.hssd`.
Real HSSD scenes are read with :func:`load_external` from a user's ``--scene-root``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from . import hssd, procgen, seeding
from .config import MANIFESTS_DIR
from .errors import ConfigError, SceneError, UsageError, describe
from .params import read_tsv
from .parquet_io import atomic_write_text, canonical_json
from .scene import Scene

CATALOG_PATH = MANIFESTS_DIR / "scenes" / "catalog.tsv"
COLUMNS = ("scene_id", "source", "program", "seed", "split", "default")
STAMP_NAME = ".evoworld-house.json"


@dataclass(frozen=True)
class CatalogEntry:
    """One catalog row. ``split`` is ``release`` (the 54) or ``heldout``."""

    scene_id: str
    source: str  # "procedural"
    program: str
    seed: int
    split: str
    is_default: bool


def _header(path: Path) -> tuple[int, dict[str, str]]:
    """(root seed, header key/values) from the ``# key: value`` comment lines."""
    meta: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#") and ":" in line:
            k, v = line[1:].split(":", 1)
            meta[k.strip()] = v.strip()
    try:
        return int(meta["root_seed"]), meta
    except (KeyError, ValueError) as exc:
        raise ConfigError(describe("catalog header lacks '# root_seed: <int>'", file=path)) from exc


@cache
def load_catalog(path: Path = CATALOG_PATH) -> tuple[CatalogEntry, ...]:
    """Every catalog row, in file order; malformed rows raise ConfigError naming the line."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(describe("scene catalog not found", file=path))
    _, meta = _header(path)
    if meta.get("label") != "authored":
        raise ConfigError(describe("catalog must be labelled '# label: authored'", file=path))
    entries: list[CatalogEntry] = []
    programs = procgen.load_params()["programs"]
    for n, row in read_tsv(path, COLUMNS, what="catalog"):
        if row["source"] != "procedural":
            raise ConfigError(describe("unknown scene source", file=path, line=n, field="source",
                                       expected="procedural", found=row["source"]))
        if row["program"] not in programs:
            raise ConfigError(describe("unknown program", file=path, line=n, field="program",
                                       expected=sorted(programs), found=row["program"]))
        if row["split"] not in ("release", "heldout") or row["default"] not in ("0", "1"):
            raise ConfigError(describe("bad split/default", file=path, line=n, field="split/default",
                                       expected="release|heldout and 0|1", found=[row["split"], row["default"]]))
        try:
            seed = int(row["seed"])
        except ValueError as exc:
            raise ConfigError(describe("seed must be an integer", file=path, line=n, field="seed", found=row["seed"])) from exc
        entries.append(CatalogEntry(row["scene_id"], row["source"], row["program"], seed, row["split"],
                                    row["default"] == "1"))
    ids = [e.scene_id for e in entries]
    if len(set(ids)) != len(ids):
        raise ConfigError(describe("duplicate scene ids in catalog", file=path))
    if sum(e.is_default for e in entries) != 1:
        raise ConfigError(describe("exactly one catalog row must be the default", file=path, field="default",
                                   found=sum(e.is_default for e in entries)))
    return tuple(entries)


def check_catalog(path: Path = CATALOG_PATH) -> list[str]:
    """Problems with the catalog's derived seeds (empty when every seed matches its derivation)."""
    root, _ = _header(Path(path))
    return [f"{e.scene_id}: seed {e.seed} != derive_int(root_seed, 'house', id) = {derived_seed(root, e.scene_id)}"
            for e in load_catalog(path) if e.seed != derived_seed(root, e.scene_id)]


def derived_seed(root_seed: int, scene_id: str) -> int:
    """The catalog seed of a house: 31 bits derived from (root seed, 'house', scene id)."""
    return seeding.derive_int(root_seed, "house", scene_id, bits=31)


def default_scene_id() -> str:
    """The README's default scene."""
    return next(e.scene_id for e in load_catalog() if e.is_default)


def entry(scene_id: str) -> CatalogEntry:
    """The catalog row of ``scene_id``; unknown ids raise UsageError listing a few known ones."""
    for e in load_catalog():
        if e.scene_id == scene_id:
            return e
    ids = [e.scene_id for e in load_catalog()]
    raise UsageError(describe("unknown scene id", file=CATALOG_PATH, expected=f"one of {ids[:5]} ... ({len(ids)} scenes)",
                              found=scene_id, fix="run `evoworld scene list`"))


def _stamp(e: CatalogEntry) -> dict:
    params = procgen.load_params()
    return {"scene_id": e.scene_id, "program": e.program, "seed": e.seed,
            "generator": params["generator_version"], "params_hash": procgen.params_hash(params)}


def materialize(scene_id: str, out_root: Path) -> tuple[Path, str]:
    """Write the house ``scene_id`` under ``out_root/<scene_id>/`` unless already there.

    Returns
    -------
    (dataset_config_path, scene_id)
        Pass them to :func:`evoworld_build.hssd.load_scene`.
    """
    e = entry(scene_id)
    folder = Path(out_root) / scene_id
    config = folder / f"{scene_id}.scene_dataset_config.json"
    stamp_path = folder / STAMP_NAME
    stamp = _stamp(e)
    if config.is_file() and stamp_path.is_file():
        try:
            if json.loads(stamp_path.read_text(encoding="utf-8")) == stamp and _manifest_ok(folder):
                return config, scene_id
        except json.JSONDecodeError:
            pass  # a broken stamp: regenerate below
    spec = procgen.generate_house(e.scene_id, e.seed, e.program)
    config = procgen.write_house(spec, Path(out_root))
    atomic_write_text(stamp_path, canonical_json(stamp))
    return config, scene_id


def _manifest_ok(folder: Path) -> bool:
    """Every file listed in the house's MANIFEST.sha256 exists with its checksum."""
    import hashlib

    manifest = folder / "MANIFEST.sha256"
    if not manifest.is_file():
        return False
    for line in manifest.read_text(encoding="utf-8").splitlines():
        digest, rel = line.split("  ", 1)
        p = folder / rel
        if not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != digest:
            return False
    return True


def load(scene_id: str, work_dir: Path, *, strict: bool = False) -> Scene:
    """Materialize (if needed) and read a catalog house into the scene model."""
    config, sid = materialize(scene_id, Path(work_dir))
    return hssd.load_scene(config, sid, strict=strict)


def external_dataset_config(scene_root: Path) -> Path:
    """The dataset config of a user's scene root (hssd-hab: prefer ``hssd-hab.scene_dataset_config.json``)."""
    root = Path(scene_root)
    if root.is_file() and root.name.endswith(".scene_dataset_config.json"):
        return root
    configs = hssd.find_dataset_configs(root)
    if not configs:
        raise SceneError(describe("no *.scene_dataset_config.json in the scene root", file=root,
                                  fix="point --scene-root at your hssd-hab folder or at a dataset config file"))
    preferred = [c for c in configs if c.name == "hssd-hab.scene_dataset_config.json"]
    return preferred[0] if preferred else configs[0]


def load_external(scene_root: Path, scene_id: str, *, strict: bool = False) -> Scene:
    """Read ``scene_id`` from a user's habitat/HSSD dataset (``--scene-root``)."""
    return hssd.load_scene(external_dataset_config(scene_root), scene_id, strict=strict)
