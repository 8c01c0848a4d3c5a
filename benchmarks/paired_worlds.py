"""Benchmark: paired-world gains pooled over several households of one or more houses (issue 9).

One house's test split holds about 160 queries, so a difference of a few SR points between
the routine and the random world is inside the noise of a single build. This script draws N
households of each scene: the development seed, then N - 1 root seeds derived from it. It
builds each one, runs Last Seen (shared planner) and the reference agent on every test
episode, and prints the gain table of each household, of each scene and of all of them
pooled. The pooled bootstrap resamples (scene, household, query) triples. A last table gives
SR per world and target transition (unchanged, returned, changed), pooled.

    .venv/bin/python benchmarks/paired_worlds.py --out DIR [--scene ID ...] [--households 4]
        [--cache DIR] [--methods planner_last_seen,reference]

DIR/<scene>/h<k>/ holds household k's build, its seed file and its validation report. The
validation logs name true states, so DIR is private. DIR/paired_worlds.json holds the tables.
Rerunning reuses every household whose validation report was made by the same code (the git
commit plus uncommitted changes, recorded in h<k>/code.txt); a household measured by other
code is measured again. One household takes 4-8 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from evoworld_build import catalog, config, evaluator, parquet_io, seeding, solvability  # noqa: E402
from evoworld_build.cli_build import MIN_ROOT_SEED  # noqa: E402
from evoworld_build.metrics import MetricParams  # noqa: E402

DEFAULT_METHODS = ("planner_last_seen", "reference")


def household_seed(k: int) -> int:
    """Household 0 is the development build; the others get root seeds derived from it."""
    dev = evaluator.dev_root_seed()
    if k == 0:
        return dev
    return MIN_ROOT_SEED + seeding.derive_int(dev, "benchmark-household", k, bits=31) % (2**31 - MIN_ROOT_SEED)


def build_household(scene: str, k: int, home: Path, cache: Path) -> tuple[Path, int]:
    """Build household k into ``home`` (stages cached); returns the scene folder and seed."""
    from evoworld_build import cli

    seed = household_seed(k)
    args = ["build-scene", scene, "--out", str(home / "build"), "--cache", str(cache), "--no-solvability"]
    if k:
        seed_file = home / "root_seed.txt"
        parquet_io.atomic_write_text(seed_file, f"{seed}\n")
        args += ["--seed-file", str(seed_file)]
    cli.main(args, standalone_mode=False)
    return home / "build" / scene, seed


def code_fingerprint() -> str:
    """The repository's commit and a hash of its uncommitted changes (what a measurement depends on)."""
    import hashlib
    import subprocess

    def git(*args: str) -> bytes:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, check=True).stdout

    try:
        head = git("rev-parse", "HEAD").decode().strip()
        dirty = hashlib.sha256(git("diff", "HEAD")).hexdigest()[:16]
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return f"{head} {dirty}"


def validate_household(scene_dir: Path, seed: int, out: Path, methods: list[str]) -> None:
    solvability.validate(scene_dir, out, split="test", limit=None, root_seed=seed, oracle_splits=["test"],
                         methods=methods, predictions=False, echo=print)


def method_records(out: Path, method: str) -> list[dict]:
    path = out / "runs" / "test" / method / "episodes.jsonl"
    if not path.is_file():
        sys.exit(f"{path}: missing; the validation of this household did not run {method}. Delete {out} and rerun")
    with path.open(encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def gains(succ: dict[tuple[str, int], dict[str, dict]], methods: list[str], p: MetricParams, key: str) -> dict:
    """The gain table over the given (scene, household) successes per method, pooled."""
    base, *rest = methods
    pooled = {m: {} for m in methods}
    for cluster in sorted(succ):
        for m in methods:
            pooled[m].update(succ[cluster][m])
    others = [(m, m, pooled[m]) for m in rest]
    return solvability.gain_table(pooled[base], others, p, base, seeding.rng(0, "bootstrap", key))


#: Transition classes of the private episodes, grouped: where the gains can come from.
CLASS_GROUPS = {"unchanged": "unchanged", "returned": "returned", "cross_region": "changed",
                "within_region": "changed"}


def transition_classes(scene_dir: Path) -> dict[str, str]:
    """Episode id -> unchanged | returned | changed (private: the hidden transition class)."""
    eps = evaluator.load_episodes(scene_dir, "test", evaluator.NAV_FAMILIES, with_history=False)
    return {e: CLASS_GROUPS.get(str(row["transition_class"]), str(row["transition_class"]))
            for e, row in eps.private.items()}


def by_transition(records: dict[tuple[str, int], dict[str, list[dict]]], classes: dict[tuple[str, int], dict],
                  methods: list[str]) -> list[str]:
    """SR per world and transition class, pooled: a gain that is equal in both worlds on
    changed targets cannot become a routine-minus-random contrast."""
    cells: dict[tuple[str, str], dict[str, list[float]]] = {}
    for cluster, per_method in records.items():
        for m in methods:
            for rec in per_method[m]:
                key = (rec["world_variant"], classes[cluster].get(rec["episode_id"], "?"))
                cells.setdefault(key, {x: [] for x in methods})[m].append(float(bool(rec["success"])))
    lines = ["| world | targets | episodes | " + " | ".join(f"{m} SR" for m in methods)
             + f" | gain over {methods[0]} |", "|---|---|---|" + "---|" * (len(methods) + 1)]
    for (world, cls), sr in sorted(cells.items()):
        n = len(sr[methods[0]])
        rates = [100.0 * sum(sr[m]) / max(1, len(sr[m])) for m in methods]
        lines.append(f"| {world} | {cls} | {n} | " + " | ".join(f"{r:.1f}" for r in rates)
                     + " | " + " / ".join(f"{r - rates[0]:+.1f}" for r in rates[1:]) + " |")
    return lines


def show(title: str, table: dict) -> None:
    print(f"\n{title}: {table['queries']} queries")
    print("\n".join(solvability.paired_gains_lines(table)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scene", action="append", default=None,
                    help="scene id (repeatable; default: the default scene)")
    ap.add_argument("--households", type=int, default=4, help="households per scene")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                    help="comma-separated; the first is the gain reference")
    a = ap.parse_args()
    if a.households < 1:
        sys.exit("--households must be at least 1")
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    if len(methods) < 2:
        sys.exit("--methods needs the gain reference and at least one method to compare with it")
    scenes = a.scene or [catalog.default_scene_id()]
    cache = a.cache or config.cache_dir()
    p = MetricParams.from_manifest()
    succ: dict[tuple[str, int], dict[str, dict]] = {}
    records: dict[tuple[str, int], dict[str, list[dict]]] = {}
    classes: dict[tuple[str, int], dict[str, str]] = {}
    code = code_fingerprint()
    for scene in scenes:
        for k in range(a.households):
            home = a.out / scene / f"h{k}"
            out = home / "validate"
            stamp = home / "code.txt"
            measured_by = stamp.read_text(encoding="utf-8").strip() if stamp.is_file() else None
            if (out / "solvability.json").is_file() and measured_by != code:
                print(f"{scene} household {k}: measured by other code ({measured_by or 'unrecorded'}); measuring again")
                shutil.rmtree(out)
            if not (out / "solvability.json").is_file():
                t0 = time.perf_counter()
                scene_dir, seed = build_household(scene, k, home, cache)
                validate_household(scene_dir, seed, out, methods)
                parquet_io.atomic_write_text(stamp, code + "\n")
                print(f"{scene} household {k}: {time.perf_counter() - t0:.0f} s")
            records[scene, k] = {m: method_records(out, m) for m in methods}
            succ[scene, k] = {m: solvability.successes(records[scene, k][m], cluster=(scene, k)) for m in methods}
            classes[scene, k] = transition_classes(home / "build" / scene)
    tables: dict = {"scenes": scenes, "methods": methods, "households": {}, "per_scene": {}}
    for (scene, k), one in succ.items():
        t = gains({(scene, k): one}, methods, p, f"HOUSEHOLD|{scene}|{k}")
        tables["households"][f"{scene}/h{k}"] = t
        show(f"{scene} household {k} ({'development seed' if k == 0 else 'derived seed'})", t)
    for scene in scenes:
        t = gains({c: v for c, v in succ.items() if c[0] == scene}, methods, p, f"SCENE|{scene}")
        tables["per_scene"][scene] = t
        show(f"{scene}, {a.households} households pooled", t)
    tables["pooled"] = gains(succ, methods, p, "POOLED")
    show(f"pooled over {len(scenes)} scene(s) x {a.households} households", tables["pooled"])
    tables["by_transition"] = by_transition(records, classes, methods)
    print("\nSR (%) by world and target transition, pooled (changed = cross- or within-region):")
    print("\n".join(tables["by_transition"]))
    parquet_io.atomic_write_json(a.out / "paired_worlds.json", tables)
    print(f"\nwrote {a.out / 'paired_worlds.json'}")


if __name__ == "__main__":
    main()
