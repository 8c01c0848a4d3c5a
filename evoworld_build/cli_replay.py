"""``evoworld scene prepare|render``: thin click wrappers over :mod:`replay`, :mod:`scene_map`, :mod:`frames`.

The lead attaches ``prepare_command`` and ``render_command`` to the ``scene`` group. A scene
is named by its catalog id (default: the README's default house) or read from a user's
habitat/HSSD dataset with ``--scene-root`` (their hssd-hab folder) or ``--dataset-config``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import click
import numpy as np

from . import config
from .errors import UsageError
from .parquet_io import atomic_write_bytes, atomic_write_json


def load_scene_arg(scene_id: str | None, scene_root: Path | None, dataset_config: Path | None,
                   work_dir: Path | None = None):
    """Resolve the CLI's scene arguments to a :class:`~evoworld_build.scene.Scene`.

    Catalog houses are written under ``work_dir`` (default ``<output dir>/scenes``, as
    ``evoworld scene show`` does).
    """
    from . import catalog, hssd

    if scene_root is not None and dataset_config is not None:
        msg = "give either --scene-root or --dataset-config, not both"
        raise UsageError(msg)
    if scene_root is not None or dataset_config is not None:
        if not scene_id:
            msg = "a scene id is required with --scene-root/--dataset-config (e.g. 102344250)"
            raise UsageError(msg)
        if scene_root is not None:
            return catalog.load_external(scene_root, scene_id)
        return hssd.load_scene(dataset_config, scene_id)
    sid = scene_id or catalog.default_scene_id()
    return catalog.load(sid, Path(work_dir) if work_dir else config.output_dir() / "scenes")


def _scene_options(f):
    f = click.option("--work-dir", type=click.Path(path_type=Path), default=None,
                     help="Where built-in houses are written (default: <output dir>/scenes).")(f)
    f = click.option("--dataset-config", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                     help="A *.scene_dataset_config.json to read the scene from.")(f)
    f = click.option("--scene-root", type=click.Path(exists=True, path_type=Path),
                     help="Your hssd-hab (or any habitat scene dataset) folder.")(f)
    return click.argument("scene_id", required=False)(f)


@click.command("prepare")
@_scene_options
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Folder for the SceneIndex (default: <output dir>/scenes/<scene id>/replay).")
@click.option("--map/--no-map", "with_map", default=True, help="Also write the top-down map PNG beside it.")
@click.option("--allow-outdoor", is_flag=True, help="Accept an outdoor island (scenes without a ceiling).")
def prepare_command(scene_id: str | None, scene_root: Path | None, dataset_config: Path | None,
                    work_dir: Path | None, out: Path | None, with_map: bool, allow_outdoor: bool) -> None:
    """Prepare the physical replay of a scene: nav grid, slots, viewpoints, visibility."""
    from . import replay, scene_map, tolerances

    scene = load_scene_arg(scene_id, scene_root, dataset_config, work_dir)
    params = tolerances.load_params({"allow_outdoor": True} if allow_outdoor else None)
    index = replay.prepare(scene, params)
    out = out or config.output_dir() / "scenes" / scene.scene_id / "replay"
    index.save(out)
    if with_map:
        scene_map.write_map(scene, index, out.parent / f"{scene.scene_id}.map.png")
    c = index.counts
    click.echo(f"{scene.scene_id}: {c['receptacles_kept']}/{c['receptacles']} receptacles kept "
               f"({json.dumps(c['exclusions'], sort_keys=True)}), {c['slots']} slots, {c['viewpoints']} viewpoints, "
               f"{c['navigable_cells'] * index.nav.cell ** 2:.1f} m2 navigable, "
               f"{index.timings['total_s']:.1f} s -> {out}")


@click.command("render")
@_scene_options
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Map PNG path (default: <output dir>/scenes/<scene id>/<scene id>.map.png).")
@click.option("--frames", "n_frames", type=int, default=0, show_default=True,
              help="Also render depth+instance frames at the best viewpoint of the first N kept receptacles.")
@click.option("--width", type=int, default=None, help="Frame width (default: the replay camera's).")
@click.option("--height", type=int, default=None, help="Frame height (default: the replay camera's).")
@click.option("--allow-outdoor", is_flag=True, help="Accept an outdoor island (scenes without a ceiling).")
@click.option("--index", "index_dir", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Use a SceneIndex folder written by `scene prepare` instead of preparing again.")
def render_command(scene_id: str | None, scene_root: Path | None, dataset_config: Path | None,
                   work_dir: Path | None, out: Path | None, n_frames: int, width: int | None, height: int | None,
                   allow_outdoor: bool, index_dir: Path | None) -> None:
    """Write a scene's top-down map PNG (and optionally ray-cast depth/instance frames)."""
    from . import frames, replay, scene_map, tolerances

    scene = load_scene_arg(scene_id, scene_root, dataset_config, work_dir)
    if index_dir is not None:
        index = replay.SceneIndex.load(index_dir)
        if index.scene_id != scene.scene_id:
            msg = f"--index {index_dir} holds scene {index.scene_id!r}, not {scene.scene_id!r}"
            raise UsageError(msg)
        params = index.params
    else:
        params = tolerances.load_params({"allow_outdoor": True} if allow_outdoor else None)
        index = replay.prepare(scene, params)
    out = out or config.output_dir() / "scenes" / scene.scene_id / f"{scene.scene_id}.map.png"
    scene_map.write_map(scene, index, out)
    click.echo(f"map -> {out}")
    w, h = width or params.image_width, height or params.image_height
    for rid in index.kept_receptacles()[: max(n_frames, 0)]:
        v = index.viewpoints_for(rid).iloc[0]
        fr = frames.render(index.raycaster, np.array([v.x, v.y, v.z, v.yaw, v.pitch]), w, h, params.hfov_deg,
                           params.depth_min_m, params.depth_max_m)
        buf = io.BytesIO()
        np.savez_compressed(buf, depth=fr.depth, instance=fr.instance)
        path = out.parent / "frames" / f"{v.viewpoint_id.replace('|', '__').replace('#', '_')}.npz"
        atomic_write_bytes(path, buf.getvalue())
        atomic_write_json(path.with_suffix(".labels.json"), {"labels": list(fr.labels),
                                                             "pose": [v.x, v.y, v.z, v.yaw, v.pitch]})
        click.echo(f"frame -> {path}")
