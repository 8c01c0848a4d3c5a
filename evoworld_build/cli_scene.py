"""``evoworld scene list|show|validate``: thin wrappers over the catalog and the reader.

Scenes come from the built-in catalog (``manifests/scenes/catalog.tsv``), written on demand
under ``--work-dir`` (default ``<output dir>/scenes``), or, with ``--scene-root``, from a
user's habitat/HSSD dataset (e.g. their ``hssd-hab`` folder). The lead attaches replay's
``render``/``prepare`` commands to :data:`scene_group`.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import click

from . import catalog, config, hssd
from .errors import SceneError
from .scene import Scene

_ROOT_OPT = click.option("--scene-root", type=click.Path(exists=True, path_type=Path), default=None,
                         help="A habitat/HSSD dataset folder (or its *.scene_dataset_config.json) "
                              "instead of the built-in catalog.")
_WORK_OPT = click.option("--work-dir", type=click.Path(path_type=Path), default=None,
                         help="Where built-in houses are written (default: <output dir>/scenes).")


def work_dir_or_default(work_dir: Path | None) -> Path:
    return Path(work_dir) if work_dir else config.output_dir() / "scenes"


def load_any(scene_id: str, scene_root: Path | None, work_dir: Path | None, strict: bool = False) -> Scene:
    """A catalog house, or ``scene_id`` of the dataset under ``scene_root``."""
    if scene_root is not None:
        return catalog.load_external(scene_root, scene_id, strict=strict)
    return catalog.load(scene_id, work_dir_or_default(work_dir), strict=strict)


@click.group("scene")
def scene_group() -> None:
    """Scenes: the built-in procedural houses and habitat/HSSD datasets."""


@scene_group.command("list")
@click.option("--split", type=click.Choice(["all", "release", "heldout"]), default="all", show_default=True)
@_ROOT_OPT
def list_cmd(split: str, scene_root: Path | None) -> None:
    """List scene ids (the catalog, or every scene instance under --scene-root)."""
    if scene_root is not None:
        ds = hssd.load_dataset(catalog.external_dataset_config(scene_root))
        for sid in ds.scene_ids():
            click.echo(sid)
        click.echo(f"{len(ds.scene_ids())} scenes in {ds.config_path}")
        return
    params = catalog.procgen.load_params()
    rows = [e for e in catalog.load_catalog() if split in ("all", e.split)]
    click.echo(f"{'scene_id':<18} {'split':<8} {'program':<9} rooms  seed")
    for e in rows:
        mark = "  (default)" if e.is_default else ""
        rooms = len(params["programs"][e.program])
        click.echo(f"{e.scene_id:<18} {e.split:<8} {e.program:<9} {rooms:>5}  {e.seed}{mark}")
    click.echo(f"{len(rows)} scenes ({sum(e.split == 'release' for e in rows)} release, "
               f"{sum(e.split == 'heldout' for e in rows)} held out)")


@scene_group.command("show")
@click.argument("scene_id", required=False)
@_ROOT_OPT
@_WORK_OPT
def show_cmd(scene_id: str | None, scene_root: Path | None, work_dir: Path | None) -> None:
    """Rooms, furniture and receptacle counts of a scene (default: the default house)."""
    if scene_id is None:
        if scene_root is not None:
            raise click.UsageError("give a SCENE_ID with --scene-root")
        scene_id = catalog.default_scene_id()
    scene = load_any(scene_id, scene_root, work_dir)
    click.echo(f"scene {scene.scene_id}  ({scene.source_path})")
    gen = scene.metadata.get("generator")
    if gen:
        click.echo(f"generator {gen.get('generator')} program {gen.get('program')} seed {gen.get('seed')}")
    lo, hi = scene.static_mesh.bounds if len(scene.static_mesh.faces) else ((0, 0, 0), (0, 0, 0))
    click.echo(f"extent x {lo[0]:.2f}..{hi[0]:.2f} m, y {lo[1]:.2f}..{hi[1]:.2f} m, z {lo[2]:.2f}..{hi[2]:.2f} m")
    furn_by_region = Counter(f.region_id for f in scene.furniture)
    recs_by_region: dict[str | None, Counter] = {}
    for r in scene.receptacles:
        recs_by_region.setdefault(r.region_id, Counter())[r.kind] += 1
    click.echo(f"rooms ({len(scene.regions)}):")
    for reg in scene.regions:
        rc = recs_by_region.get(reg.region_id, Counter())
        click.echo(f"  {reg.region_id:<14} {reg.name:<12} {reg.area:6.1f} m^2  furniture {furn_by_region[reg.region_id]:>2}"
                   f"  receptacles {rc['support']:>2} support / {rc['interior']:>2} interior")
    click.echo(f"furniture ({len(scene.furniture)}): " + ", ".join(
        f"{c} {n}" for c, n in sorted(Counter(f.category for f in scene.furniture).items())))
    kinds = Counter(r.kind for r in scene.receptacles)
    status = Counter(r.status for r in scene.receptacles)
    click.echo(f"receptacles ({len(scene.receptacles)}): support {kinds['support']}, interior {kinds['interior']}; "
               + ", ".join(f"{k} {v}" for k, v in sorted(status.items())))
    if scene.doors:
        click.echo(f"doors ({len(scene.doors)}): " + ", ".join(
            f"{d.region_a}-{d.region_b or 'outside'} {d.width:.2f} m" for d in scene.doors))
    _echo_exclusions(scene)


def _echo_exclusions(scene: Scene) -> None:
    counts = scene.exclusion_counts()
    click.echo(f"exclusions ({len(scene.exclusions)}): " + (", ".join(f"{k} {v}" for k, v in counts.items()) or "none"))


@scene_group.command("validate")
@click.argument("scene_ids", nargs=-1)
@click.option("--all", "all_", is_flag=True, help="Every scene of the catalog (or of --scene-root).")
@click.option("--strict", is_flag=True, help="Treat per-receptacle exclusions as errors.")
@click.option("--verbose-exclusions", is_flag=True, help="Print every exclusion with its file and field.")
@_ROOT_OPT
@_WORK_OPT
def validate_cmd(scene_ids: tuple[str, ...], all_: bool, strict: bool, verbose_exclusions: bool,
                 scene_root: Path | None, work_dir: Path | None) -> None:
    """Read scenes with every reader check; report exclusions; exit 1 on any problem."""
    if all_:
        if scene_root is not None:
            scene_ids = tuple(hssd.load_dataset(catalog.external_dataset_config(scene_root)).scene_ids())
        else:
            scene_ids = tuple(e.scene_id for e in catalog.load_catalog())
    elif not scene_ids:
        scene_ids = (catalog.default_scene_id(),) if scene_root is None else ()
    if not scene_ids:
        raise click.UsageError("give SCENE_IDS or --all")
    failed = 0
    for sid in scene_ids:
        try:
            scene = load_any(sid, scene_root, work_dir, strict=strict)
        except SceneError as exc:
            failed += 1
            click.echo(f"FAIL {sid}: {exc}")
            continue
        problems = hssd.check_scene(scene)
        state = "FAIL" if problems else "ok"
        failed += bool(problems)
        click.echo(f"{state:<4} {sid}: {len(scene.regions)} rooms, {len(scene.furniture)} furniture, "
                   f"{len(scene.receptacles)} receptacles, {len(scene.exclusions)} exclusions "
                   + str(scene.exclusion_counts() or ""))
        for p in problems:
            click.echo(f"     problem: {p}")
        if verbose_exclusions:
            for ex in scene.exclusions:
                click.echo(f"     excluded {ex.kind} {ex.item}: {ex.reason} ({ex.detail})")
    click.echo(f"{len(scene_ids) - failed}/{len(scene_ids)} scenes valid")
    if failed:
        raise SceneError(f"{failed} of {len(scene_ids)} scenes failed validation")
