"""Benchmark: prepare the default house's SceneIndex and report throughput.

Prints, for the README's default house (catalog default scene):

- seconds to prepare (best of ``--repeat`` runs) and the per-step split;
- rays per second achieved by the visibility pipeline (occlusion rays cast by the
  viewpoint, slot-visibility and coverage steps divided by the wall time of those steps,
  numpy set-up and bookkeeping included) versus open3d's raw ``cast_rays`` throughput on
  the same scene, in the same run, for as many rays from the same camera centres to the
  same receptacle samples (and raw ``test_occlusions``, the query the pipeline uses);
- python-fcl collision checks per second during placement.

Usage: ``python benchmarks/scene_prepare.py [--scene ID] [--repeat 2]``.
Goal (issue 3): prepare <= 30 s on 2 cores, achieved rays/s >= 50 % of raw cast_rays.
"""

from __future__ import annotations

import argparse
import atexit
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from evoworld_build import catalog, replay, tolerances

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=None, help="catalog scene id (default: the default house)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    sid = args.scene or catalog.default_scene_id()
    work = Path(tempfile.mkdtemp(prefix="evoworld-bench-"))
    atexit.register(shutil.rmtree, work, ignore_errors=True)
    t0 = time.perf_counter()
    scene = catalog.load(sid, work)
    t_load = time.perf_counter() - t0
    params = tolerances.load_params()
    print(f"scene {sid}: {len(scene.furniture)} furniture, {len(scene.receptacles)} receptacles, "
          f"{len(scene.static_mesh.faces) + sum(len(f.mesh.faces) for f in scene.furniture)} triangles; "
          f"load {t_load:.2f} s; cpu cores {os.cpu_count()}")

    import open3d as o3d

    runs = []  # (prepare seconds, visibility seconds, index, raw cast_rays rays/s, raw test_occlusions rays/s)
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        idx = replay.prepare(scene, params)
        dt = time.perf_counter() - t0
        tm, c = idx.timings, idx.counts
        vis_s = tm["viewpoints_s"] + tm["slot_visibility_s"] + tm["coverage_s"]
        # Raw open3d right after, on the same scene: as many rays from the kept viewpoint
        # centres to the receptacle samples as the pipeline cast (same load conditions).
        vis_rays = sum(c["rays"].values())
        cams = idx.viewpoints[["x", "y", "z"]].to_numpy()
        pts = idx.sample_points
        n_cam = max(1, min(len(cams), vis_rays // max(len(pts), 1)))
        ci = np.repeat(np.arange(n_cam), len(pts))
        sj = np.tile(np.arange(len(pts)), n_cam)
        tensor = o3d.core.Tensor(np.concatenate([cams[ci], pts[sj] - cams[ci]], axis=1).astype(np.float32))
        raw_scene = idx.raycaster._scene
        raw_scene.cast_rays(tensor[:1000])  # warm-up
        t0 = time.perf_counter()
        raw_scene.cast_rays(tensor)
        raw_cast = len(ci) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        raw_scene.test_occlusions(tensor, tnear=0.0, tfar=0.999)
        raw_occ = len(ci) / (time.perf_counter() - t0)
        runs.append((dt, vis_s, idx, raw_cast, raw_occ, len(ci)))
    dt, _, idx, _, _, n_raw = min(runs, key=lambda r: r[0])
    vis_s = min(r[1] for r in runs)
    raw_cast = max(r[3] for r in runs)
    raw_occ = max(r[4] for r in runs)
    tm, c = idx.timings, idx.counts
    print(f"prepare: {dt:.2f} s (best of {len(runs)}: {', '.join(f'{r[0]:.2f}' for r in runs)}); goal <= 30 s")
    for k in ("navgrid_s", "samples_s", "viewpoints_s", "placement_s", "slot_visibility_s", "coverage_s"):
        print(f"  {k:<18} {tm[k]:7.3f} s")
    print(f"  (settle {tm['settle_s']:.3f} s for {c['settle_bodies']} bodies; fcl {tm['collision_s']:.3f} s)")
    print(f"counts: {c['receptacles_kept']}/{c['receptacles']} receptacles kept {c['exclusions']}, {c['slots']} slots, "
          f"{c['conflicts']} conflicts, {c['viewpoints']} viewpoints, {c['samples']} samples, "
          f"{c['coarse_poses']} coarse poses")
    vis_rays = sum(c["rays"].values())
    achieved = vis_rays / vis_s
    print(f"rays: pipeline cast {vis_rays:,} occlusion rays; visibility steps {vis_s:.3f} s (best run) "
          f"= {achieved / 1e6:.2f} M rays/s achieved")
    print(f"      raw open3d cast_rays       {raw_cast / 1e6:.2f} M rays/s (best run, {n_raw:,} rays) -> ratio "
          f"{achieved / raw_cast:.2f} (goal >= 0.50)")
    print(f"      raw open3d test_occlusions {raw_occ / 1e6:.2f} M rays/s (the query the pipeline uses) -> ratio "
          f"{achieved / raw_occ:.2f}")
    checks_s = c["collision_checks"] / tm["collision_s"] if tm["collision_s"] else float("nan")
    cand_s = c["placement_candidates"] / tm["placement_s"]
    print(f"collision: {c['collision_checks']} fcl checks in {tm['collision_s']:.3f} s = {checks_s:,.0f} checks/s; "
          f"{c['placement_candidates']} placement candidates screened = {cand_s:,.0f}/s (incl. settle)")


if __name__ == "__main__":
    main()
