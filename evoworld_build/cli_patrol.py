"""``evoworld patrol run``: patrol one world and write its public and private observation logs.

A thin wrapper over :func:`evoworld_build.patrol.patrol_world`. The lead attaches
``patrol_group`` to the top-level CLI (``SUBCOMMANDS`` in :mod:`evoworld_build.cli`).
"""

from __future__ import annotations

from pathlib import Path

import click

from .errors import UsageError


@click.group("patrol")
def patrol_group() -> None:
    """Patrol a world: the robot's visibility-qualified observation history."""


@patrol_group.command("run")
@click.option("--scene-index", "index_dir", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="SceneIndex folder written by `evoworld scene prepare`.")
@click.option("--profile", "profile_path", required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="household_profile.json (objects with their initial slots).")
@click.option("--world-events", "events_path", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="The world's world_event Parquet (omit for a world without events).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder: public/observations.parquet, public/patrol_routes.json, "
                   "private/observations.parquet.")
@click.option("--world-id", default=None, help="Private world id (default: the events' world_id).")
@click.option("--seed", "root_seed", type=int, default=None,
              help="Root seed (default: the development seed of manifests/build/default.json).")
@click.option("--days", type=int, default=None, help="Horizon in days (default: the build manifest's 90).")
@click.option("--frame-every", type=int, default=0, show_default=True,
              help="Render a depth frame with the detector's instance masks (public/frames/<frame_id>.npz) "
                   "and the ground-truth instance segmentation (private/frames/<frame_id>.npz) at every "
                   "N-th view; 0 renders none.")
@click.option("--frame-size", default="160x120", show_default=True, help="Frame width x height in pixels.")
def run_command(index_dir: Path, profile_path: Path, events_path: Path | None, out_dir: Path, world_id: str | None,
                root_seed: int | None, days: int | None, frame_every: int, frame_size: str) -> None:
    """Patrol one world of a household and write its observation logs."""
    from . import params, patrol, replay
    from .observation import WorldTimeline
    from .parquet_io import atomic_write_json, read_json, read_table, write_table

    root_seed = params.value("build/default", "dev_root_seed") if root_seed is None else root_seed
    days = params.value("build/default", "days") if days is None else days
    if days < 1:
        msg = f"--days must be >= 1, found {days}"
        raise UsageError(msg)
    index = replay.SceneIndex.load(index_dir)
    profile = read_json(profile_path)
    events = read_table(events_path, schema="world_event") if events_path else None
    if world_id is None:
        ids = sorted(set(events["world_id"].to_pylist())) if events is not None and events.num_rows else []
        if len(ids) != 1:
            msg = f"give --world-id: the world events name {len(ids)} worlds ({', '.join(ids[:3])})"
            raise UsageError(msg)
        world_id = ids[0]
    spec = None
    if frame_every > 0:
        try:
            w, h = (int(v) for v in frame_size.lower().split("x"))
        except ValueError:
            msg = f"--frame-size must look like 160x120, found {frame_size!r}"
            raise UsageError(msg) from None
        spec = patrol.FrameSpec(w, h, frame_every)
    timeline = WorldTimeline.from_profile(index, profile, events, where=str(events_path or profile_path))
    result = patrol.patrol_world(index, timeline, root_seed=root_seed, world_id=world_id,
                                 household_id=str(profile["household_id"]), days=days, frames=spec)
    write_table(result.public, out_dir / "public" / "observations.parquet", schema="observation", tree="public")
    write_table(result.private, out_dir / "private" / "observations.parquet", schema="observation", tree="private")
    atomic_write_json(out_dir / "public" / "patrol_routes.json", {"schedule": result.schedule.tolist(),
                                                                   "routes": result.routes_table().to_dict("records")})
    patrol.write_frames(result.frames, out_dir / "public" / "frames", out_dir / "private" / "frames")
    s = result.stats
    click.echo(f"patrolled {days} days: {s['patrols']} patrols, {s['views']} views, {s['rows']} rows "
               f"({s['seen']} seen, {s['notseen']} notseen; {s['false_alarms']} false alarms, {s['misses']} misses)"
               + (f", {len(result.frames)} frames" if result.frames else ""))

