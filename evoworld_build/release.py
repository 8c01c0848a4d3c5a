"""Versioned dataset releases: a public folder in the Hugging Face layout and a separate
private evaluator bundle.

Public folder ``<out>/<name>-<version>/``::

    data/<config>/<split>-NNNNN-of-NNNNN.parquet   config = protocol (P, N1..N5, VLN, EQA) or history
    README.md                 dataset card, YAML front matter (configs, splits, sizes, licence, citations)
    croissant.json            Croissant 1.0 JSON-LD, sha256 per file, RAI fields (validated by mlcroissant)
    sources/<source>.json     source accounting of the build (N_raw, N_std, N_used, N_ref ...)
    assumptions.json          every authored parameter (manifests/**/*.json) with its provenance
    audit/audit_summary.json  outcome of every audit check; excluded episodes counted by reason
    figures/change_density.png  relocations per hour of day, routine vs random worlds
    release_manifest.json     version, seed commitment, config hash, canary, every file + sha256
    SHA256SUMS                checksum manifest (``sha256sum -c`` format)

Private bundle ``<out>/<name>-<version>-private/`` (never inside the public folder):
``data/<config>/<split>-...parquet`` (``episode_private`` rows), ``scenes/<scene>/{index,
worlds,patrol}`` (what the validity audits and the evaluator replay), ``audit/`` (the full
per-episode audit manifest).

Every release file carries the canary string (Parquet: file metadata; text: a line or key;
PNG: a text chunk). Public rows are in a permutation keyed by the root seed. The test split's
analysis labels are nulled (:func:`null_analysis_labels`). Episodes failing a blocking
per-episode audit are excluded with their whole pair group before writing; the exclusion is
recorded in the audit manifest (``action``) and counted in the summary.

Semantic versions: patch = the same records (documentation, metadata); minor = new fields
or configs, existing records unchanged; major = records or split membership changed.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from . import __version__, config, parquet_io, schemas, seeding
from . import params as manifest_params
from .errors import AuditError, ConfigError, LeakageError, SchemaError, UsageError, describe

SEMVER = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)$")
HISTORY = "history"
SPLITS = ("train", "val", "test")
SCENE_PRODUCTS = {"index": ("scene_index", "index"), "worlds": ("worlds", None), "patrol": ("patrol", None)}


def release_params() -> dict[str, Any]:
    return manifest_params.values("release/release")


def canary() -> str:
    return str(manifest_params.value("release/release", "canary"))


def folder_names(out: Path, version: str) -> tuple[Path, Path]:
    """(public folder, private bundle) of a release."""
    name = f"{release_params()['dataset_name']}-{version}"
    return Path(out) / name, Path(out) / f"{name}-private"


def check_version(version: str) -> None:
    if not SEMVER.match(version):
        msg = describe("release version is not semantic", field="--version", expected="MAJOR.MINOR.PATCH, e.g. 1.0.0",
                       found=version)
        raise UsageError(msg)


def shard_name(split: str, i: int, n: int) -> str:
    return f"{split}-{i:05d}-of-{n:05d}.parquet"


# ---------------------------------------------------------------------------------------
# Inputs: built scene folders
# ---------------------------------------------------------------------------------------


@dataclass
class SceneBuild:
    """One built scene: its published folder (``<staging>/<scene>``, build layout)."""

    scene_id: str
    folder: Path
    config_hash: str


def read_scene_tables(sb: SceneBuild) -> dict[str, dict[tuple[str, str], pa.Table]]:
    """``{"public"|"private": {(config, split): table}}`` of a built scene (history included)."""
    out: dict[str, dict[tuple[str, str], pa.Table]] = {"public": {}, "private": {}}
    for tree in ("public", "private"):
        for path in sorted((sb.folder / tree).rglob("*.parquet")):
            fam, split = path.parent.name, path.parent.parent.name
            schema = "observation" if fam == HISTORY else ("episode_public" if tree == "public" else "episode_private")
            t = parquet_io.read_table(path, schema=schema)
            key = (fam, split)
            out[tree][key] = pa.concat_tables([out[tree][key], t]) if key in out[tree] else t
    return out


def null_analysis_labels(table: pa.Table, schema: str, split: str) -> pa.Table:
    """The test split carries no analysis labels: null every ``analysis`` column."""
    if split != "test":
        return table
    vis = schemas.visibility(schema)
    for i, name in enumerate(table.column_names):
        if vis.get(name) == "analysis":
            table = table.set_column(i, name, pa.nulls(table.num_rows, table.schema.field(name).type))
    return table


# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------


def _meta(version: str) -> dict[str, str]:
    return {"canary": canary(), "release_version": version}


def _write_config(folder: Path, config_name: str, split: str, table: pa.Table, *, schema: str, tree: str,
                  config_hash: str, version: str) -> list[Path]:
    rows = int(release_params()["max_shard_rows"])
    n = max(1, -(-table.num_rows // rows))
    paths = []
    for i in range(n):
        part = table.slice(i * rows, rows)
        paths.append(parquet_io.write_table(part, folder / "data" / config_name / shard_name(split, i, n),
                                            schema=schema, tree=tree, config_hash=config_hash,
                                            extra=_meta(version)))
    return paths


def _permuted(table: pa.Table, key: str, root_seed: int, *keys: str) -> pa.Table:
    table = table.sort_by([(key, "ascending")])
    order = seeding.secret_permutation(root_seed, table.num_rows, "release", *keys)
    return table.take(pa.array(order, pa.int64()))


def write_shards(public_dir: Path, private_dir: Path, builds: Sequence[SceneBuild], excluded: set[str], *,
                 root_seed: int, config_hash: str, version: str) -> dict[str, dict[str, int]]:
    """Merge the scenes' shards per (config, split), drop excluded episodes, write both trees.

    Returns ``{config: {split: rows}}`` of the public episode configs and the history.
    """
    merged: dict[str, dict[tuple[str, str], list[pa.Table]]] = {"public": {}, "private": {}}
    for sb in builds:
        for tree, tables in read_scene_tables(sb).items():
            for key, t in tables.items():
                merged[tree].setdefault(key, []).append(t)
    ex = pa.array(sorted(excluded), pa.string())
    sizes: dict[str, dict[str, int]] = {}
    kept_evidence: dict[str, set[str]] = {}
    for (fam, split), parts in sorted(merged["public"].items()):
        if fam == HISTORY:
            continue
        pub = pa.concat_tables(parts)
        pub = pub.filter(pc.invert(pc.is_in(pub["episode_id"], value_set=ex)))
        priv = pa.concat_tables(merged["private"].get((fam, split), []) or [schemas.empty_table("episode_private")])
        priv = priv.filter(pc.is_in(priv["episode_id"], value_set=pub["episode_id"]))
        if pub.num_rows == 0:
            continue
        kept_evidence.setdefault(split, set()).update(pc.list_flatten(pub["history_evidence_ids"]).to_pylist())
        pub = null_analysis_labels(_permuted(pub, "episode_id", root_seed, fam, split), "episode_public", split)
        _write_config(public_dir, fam, split, pub, schema="episode_public", tree="public",
                      config_hash=config_hash, version=version)
        priv = priv.sort_by([("episode_id", "ascending")])
        _write_config(private_dir, fam, split, priv, schema="episode_private", tree="private",
                      config_hash=config_hash, version=version)
        sizes.setdefault(fam, {})[split] = pub.num_rows
    for (fam, split), parts in sorted(merged["public"].items()):
        if fam != HISTORY:
            continue
        hist = pa.concat_tables(parts)
        keep = pa.array(sorted(kept_evidence.get(split, set())), pa.string())
        hist = hist.filter(pc.is_in(hist["evidence_id"], value_set=keep))
        if hist.num_rows == 0:
            continue
        hist = _permuted(hist, "evidence_id", root_seed, HISTORY, split)
        _write_config(public_dir, HISTORY, split, hist, schema="observation", tree="public",
                      config_hash=config_hash, version=version)
        sizes.setdefault(HISTORY, {})[split] = hist.num_rows
    return sizes


def copy_scene_products(private_dir: Path, sb: SceneBuild) -> None:
    """The private build products the audits and the evaluator replay, per scene."""
    for name, (stage, sub) in SCENE_PRODUCTS.items():
        src = (sb.folder / "stages" / stage).resolve()
        src = src / sub if sub else src
        dst = private_dir / "scenes" / sb.scene_id / name
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("_stage.json", "*.tmp"))


def _json_with_canary(path: Path, doc: Any) -> Path:
    if isinstance(doc, dict):
        doc = {**doc, "canary": canary()}
    else:
        doc = {"canary": canary(), "content": doc}
    return parquet_io.atomic_write_json(path, doc)


def write_sources(public_dir: Path, builds: Sequence[SceneBuild]) -> dict[str, dict[str, Any]]:
    """Source accounting manifests of the build (same for every scene: one priors stage)."""
    docs: dict[str, dict[str, Any]] = {}
    src = (builds[0].folder / "stages" / "priors").resolve() / "sources"
    for path in sorted(src.glob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        docs[path.stem] = doc
        _json_with_canary(public_dir / "sources" / path.name, doc)
    return docs


def authored_assumptions() -> dict[str, Any]:
    """Every parameter file under ``manifests/`` with values and provenance."""
    out = {}
    for path in sorted(config.MANIFESTS_DIR.rglob("*.json")):
        rel = path.relative_to(config.MANIFESTS_DIR).with_suffix("").as_posix()
        if rel.startswith("sources/"):
            continue  # source accounting is published separately, under sources/
        doc = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(doc, dict) and any(isinstance(v, dict) and "provenance" in v for v in doc.values()):
            out[rel] = doc
    return out


def change_density_figure(path: Path, builds: Sequence[SceneBuild]) -> Path:
    """Mean relocations per scene-day in each hour-of-day bin, routine vs random worlds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    days = int(manifest_params.value("build/default", "days"))
    dens = {}
    for v in ("routine", "random"):
        counts = np.zeros(24)
        for sb in builds:
            ev = parquet_io.read_table((sb.folder / "stages" / "worlds").resolve() / "worlds" / f"{v}.parquet",
                                       schema="world_event")
            t = ev["t"].to_numpy(zero_copy_only=False)
            counts += np.bincount(((t % 86400.0) // 3600.0).astype(int), minlength=24)[:24]
        dens[v] = counts / max(1, days * len(builds))
    fig, ax = plt.subplots(figsize=(8, 2.2), dpi=100)
    im = ax.imshow(np.stack([dens["routine"], dens["random"]]), aspect="auto", cmap="viridis")
    ax.set_yticks([0, 1], ["routine", "random"])
    ax.set_xticks(range(0, 24, 3))
    ax.set_xlabel("hour of day")
    fig.colorbar(im, ax=ax, label="change rate")
    ax.set_title("Temporal change density (relocations per scene-day and hour)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with parquet_io.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Comment": canary(), "Software": None})
    plt.close(fig)
    return path


# -- card, croissant, checksums -------------------------------------------------------------


def citations() -> dict[str, str]:
    """Licence-and-citation section of every adapter README (``adapters/<source>/README.md``)."""
    out = {}
    for readme in sorted((config.REPO_ROOT / "adapters").glob("*/README.md")):
        text = readme.read_text(encoding="utf-8")
        m = re.search(r"^## Licen[cs]e and citation\s*\n(.*?)(?=^## |\Z)", text, flags=re.S | re.M)
        if m is None:
            msg = describe("adapter README lacks a licence and citation section", file=readme,
                           expected="a '## License and citation' section", fix="add it to the README")
            raise ConfigError(msg)
        out[readme.parent.name] = " ".join(m.group(1).split())
    return out


PAPER_CITATION = ("Beyond the Remembered World: Predictive 4D Belief for Persistent Navigation in Evolving "
                  "Worlds (EvoWorld-Bench).")


def dataset_card(version: str, sizes: dict[str, dict[str, int]], sources: dict[str, dict[str, Any]],
                 audit: dict[str, Any], scenes: Sequence[str], file_bytes: dict[str, int]) -> str:
    p = release_params()
    configs = []
    for cfg in sorted(sizes):
        files = [{"split": s, "path": f"data/{cfg}/{s}-*.parquet"} for s in SPLITS if s in sizes[cfg]]
        configs.append({"config_name": cfg, "data_files": files})
    info = []
    for cfg in sorted(sizes):
        splits = [{"name": s, "num_examples": int(sizes[cfg][s]),
                   "num_bytes": int(sum(b for f, b in file_bytes.items() if f.startswith(f"data/{cfg}/{s}-")))}
                  for s in SPLITS if s in sizes[cfg]]
        info.append({"config_name": cfg, "splits": splits})
    front = {"pretty_name": p["pretty_name"], "license": p["license"], "version": version,
             "language": ["en"], "tags": ["embodied-ai", "object-search", "benchmark", "canary"],
             "configs": configs, "dataset_info": info}
    lines = ["---", _yaml(front).rstrip(), "---", "",
             f"# {p['pretty_name']} {version}", "",
             f"Canary: `{canary()}`. Do not train on this dataset; if you find this string in a model's "
             "training data, the benchmark is contaminated.", "",
             "Object search in homes that change while the robot is away: each episode gives a target, a "
             "query time, candidate states, a start pose, budgets and the robot's causal observation history "
             "up to the query. Answers (true state, goal viewpoints, hidden regime) are kept by the private "
             "evaluator.", "",
             f"Scenes: {', '.join(scenes)}.", "",
             "## Configs and splits", "", "| config | " + " | ".join(SPLITS) + " |", "|---|" + "---|" * len(SPLITS)]
    for cfg in sorted(sizes):
        lines.append(f"| {cfg} | " + " | ".join(str(sizes[cfg].get(s, 0)) for s in SPLITS) + " |")
    lines += ["", "Load: `datasets.load_dataset(\"parquet\", data_dir=\"data/P\")`, or DuckDB "
              "`SELECT * FROM 'data/P/*.parquet'`. Configs `P`, `N1`..`N5`, `VLN`, `EQA` hold `episode_public` "
              "rows; `history` holds the `observation` rows the episodes reference by `history_evidence_ids`.",
              "", "## Source accounting", "",
              "| source | status | N_raw | N_std | N_used | N_ref |", "|---|---|---|---|---|---|"]
    for name, doc in sorted(sources.items()):
        if name == "accounting":
            continue
        c = doc.get("counts", doc)
        lines.append(f"| {doc.get('display_name', name)} | {doc.get('status', '')} | {c.get('n_raw', '')} | "
                     f"{c.get('n_std', '')} | {c.get('n_used', '')} | {c.get('n_ref', '')} |")
    lines += ["", "Full manifests: `sources/*.json`. Authored assumptions (every parameter with its "
              "provenance: paper, derived, authored, measured): `assumptions.json`.", "",
              "## Audit summary", "", f"Audit passed: {audit.get('passed')}. Episodes excluded before release: "
              f"{audit.get('excluded_episodes', 0)} (by check: {json.dumps(audit.get('excluded_by_check', {}), sort_keys=True)}).",
              "", "| family | check | blocking | episodes | failed |", "|---|---|---|---|---|"]
    for c in audit.get("checks", []):
        lines.append(f"| {c['family']} | {c['check']} | {c['blocking']} | {c['episodes_checked']} | "
                     f"{c['episodes_failed'] + c['release_rows_failed']} |")
    lines += ["", "## Versioning", "", "Semantic versions: **patch** = the same records (documentation or "
              "metadata only); **minor** = new fields or configs, existing records unchanged; **major** = "
              "records or split membership changed.", "", "## Licence", "",
              f"{p['license']}. Derived from the sources below; respect each source's terms.", "",
              "## Citations", "", f"- EvoWorld-Bench: {PAPER_CITATION}"]
    lines += [f"- {name}: {text}" for name, text in sorted(citations().items())]
    lines += ["", "Change density of the paired worlds: `figures/change_density.png`.", ""]
    return "\n".join(lines)


def _yaml(value: Any, indent: int = 0) -> str:
    """Minimal YAML emitter for the card's front matter (dicts, lists, scalars)."""
    pad = "  " * indent
    if isinstance(value, dict):
        out = ""
        for k, v in value.items():
            if isinstance(v, dict | list) and v:
                out += f"{pad}{k}:\n{_yaml(v, indent + 1)}"
            else:
                out += f"{pad}{k}: {_scalar(v)}\n"
        return out
    if isinstance(value, list):
        out = ""
        for v in value:
            if isinstance(v, dict):
                body = _yaml(v, indent + 1).lstrip()
                out += f"{pad}- {body}"
            else:
                out += f"{pad}- {_scalar(v)}\n"
        return out
    return f"{pad}{_scalar(value)}\n"


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return str(v)
    if isinstance(v, list) and not v:
        return "[]"
    return json.dumps(str(v))


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_CR_TYPES = {"string": "sc:Text", "float64": "sc:Float", "int32": "sc:Integer", "int64": "sc:Integer",
             "bool": "sc:Boolean"}


def _cr_field(rs_id: str, file_id: str, name: str, arrow_type: str, description: str) -> dict[str, Any]:
    base = arrow_type
    repeated = False
    m = re.match(r"^(?:fixed_size_)?list<(\w+)(?:,\s*\d+)?>$", arrow_type)
    if m:
        base, repeated = m.group(1), True
    f = {"@type": "cr:Field", "@id": f"{rs_id}/{name}", "name": name, "description": description,
         "dataType": _CR_TYPES.get(base, "sc:Text"),
         "source": {"fileObject": {"@id": file_id}, "extract": {"column": name}}}
    if repeated:
        f["repeated"] = True
    return f


def croissant(public_dir: Path, version: str, sizes: dict[str, dict[str, int]]) -> dict[str, Any]:
    """Croissant 1.0 JSON-LD with one FileObject (sha256) per shard and RAI fields."""
    p = release_params()
    dist, record_sets = [], []
    for path in sorted((public_dir / "data").rglob("*.parquet")):
        rel = path.relative_to(public_dir).as_posix()
        cfg = path.parent.name
        dist.append({"@type": "cr:FileObject", "@id": rel, "name": rel, "contentUrl": rel,
                     "encodingFormat": "application/x-parquet", "contentSize": f"{path.stat().st_size} B",
                     "sha256": sha256_file(path)})
        schema = "observation" if cfg == HISTORY else "episode_public"
        props = schemas.properties(schema)
        cols = schemas.columns_with(schema, "public")
        rs_id = rel.removesuffix(".parquet").replace("/", "_")
        record_sets.append({"@type": "cr:RecordSet", "@id": rs_id, "name": rs_id,
                            "description": f"{cfg} {path.name.split('-')[0]} rows ({schema})",
                            "field": [_cr_field(rs_id, rel, c, props[c]["x-arrow-type"], props[c]["description"])
                                      for c in cols]})
    return {
        "@context": _CROISSANT_CONTEXT, "@type": "sc:Dataset", "name": p["dataset_name"],
        "description": (f"{p['pretty_name']} {version}: object search in changing homes. Canary: {canary()}"),
        "conformsTo": "http://mlcommons.org/croissant/1.0", "license": f"https://spdx.org/licenses/{p['license'].upper()}",
        "url": "https://github.com/evoworld-bench", "version": version, "citeAs": PAPER_CITATION,
        "datePublished": "2026-01-01",
        "distribution": dist, "recordSet": record_sets,
        "rai:dataCollection": ("Synthetic: household worlds generated from aggregate statistics of public human-"
                               "activity datasets (see sources/) in procedural or HSSD scenes; no source trajectory "
                               "is copied."),
        "rai:dataCollectionType": "Simulation",
        "rai:personalSensitiveInformation": "None: residents are simulated; sources contribute aggregate statistics only.",
        "rai:dataBiases": ("Scene and household layouts follow the few source homes; activity statistics come "
                           "from a handful of households, mostly in one country."),
        "rai:dataLimitations": ("Observations come from a simulated detector on box proxies; the release is not a "
                                "substitute for real-robot evaluation."),
        "rai:dataUseCases": "Evaluating object-location belief and search in changing homes. Do not train on test.",
        "rai:dataSocialImpact": "Household robots that find objects; no people are observed.",
        "rai:dataReleaseMaintenancePlan": "Semantic versions; see README (patch/minor/major).",
        "rai:annotationsPerItem": "Answers generated by the simulator; held by the private evaluator.",
    }


_CROISSANT_CONTEXT = {
    "@language": "en", "@vocab": "https://schema.org/", "citeAs": "cr:citeAs", "column": "cr:column",
    "conformsTo": "dct:conformsTo", "cr": "http://mlcommons.org/croissant/", "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"}, "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/", "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract", "field": "cr:field", "fileProperty": "cr:fileProperty", "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet", "format": "cr:format", "includes": "cr:includes", "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath", "key": "cr:key", "md5": "cr:md5", "parentField": "cr:parentField", "path": "cr:path",
    "recordSet": "cr:recordSet", "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated",
    "replace": "cr:replace", "sc": "https://schema.org/", "separator": "cr:separator", "source": "cr:source",
    "subField": "cr:subField", "transform": "cr:transform", "samplingRate": "cr:samplingRate",
    "equivalentProperty": "cr:equivalentProperty",
}


def validate_croissant(path: Path) -> None:
    """Validate Croissant metadata with mlcroissant (raises SchemaError listing the issues)."""
    try:
        import mlcroissant as mlc
    except ImportError as exc:
        from .errors import MissingDependencyError

        msg = "mlcroissant is needed to validate releases: pip install 'evoworld-build[release]'"
        raise MissingDependencyError(msg) from exc
    try:
        mlc.Dataset(jsonld=str(path))
    except Exception as exc:  # noqa: BLE001 - mlcroissant raises its own ValidationError types
        msg = describe("Croissant metadata does not validate", file=path, expected="valid Croissant 1.0",
                       found=str(exc)[:2000])
        raise SchemaError(msg) from exc


def write_checksums(public_dir: Path, exclude: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Every file of the release: relative path, bytes, sha256 (sorted by path)."""
    files = []
    for path in sorted(p for p in public_dir.rglob("*") if p.is_file()):
        rel = path.relative_to(public_dir).as_posix()
        if rel in exclude or path.name.endswith(".tmp"):
            continue
        files.append({"path": rel, "bytes": path.stat().st_size, "sha256": sha256_file(path)})
    return files


def sha256sums_text(files: list[dict[str, Any]]) -> str:
    return f"# {canary()}\n" + "".join(f"{f['sha256']}  {f['path']}\n" for f in files)


# ---------------------------------------------------------------------------------------
# The whole release
# ---------------------------------------------------------------------------------------


@dataclass
class ReleaseResult:
    public_dir: Path
    private_dir: Path
    sizes: dict[str, dict[str, int]]
    excluded: dict[str, str]
    audit_passed: bool


def make_release(version: str, out: Path, builds: Sequence[SceneBuild], *, root_seed: int,
                 echo: Callable[[str], None] = lambda s: None) -> ReleaseResult:
    """Audit the built scenes, exclude failed pair groups, write and re-audit the release."""
    from audits import inputs as audit_inputs
    from audits import runner

    check_version(version)
    if int(root_seed) in {int(s) for s in release_params()["public_seeds"]}:
        msg = describe("refusing to release with a public seed", field="--seed-file",
                       expected="a secret root seed", found="a seed listed in manifests/release/release.json",
                       fix="pass --seed-file with your secret seed (or set EVOWORLD_SEED_FILE)")
        raise UsageError(msg)
    public_dir, private_dir = folder_names(out, version)
    for d in (public_dir, private_dir):
        if d.exists():
            msg = describe("release folder exists", file=d, fix="choose a new version or remove the folder")
            raise UsageError(msg)
    # 1) Audit every built scene; episodes failing a blocking per-episode check go, with their pair group.
    excluded: dict[str, str] = {}
    pre_reports = []
    for sb in builds:
        rep = runner.run(audit_inputs.load_build(sb.folder, root_seed))
        pre_reports.append(rep)
        fails = rep.failed_episodes()
        release_level = [s for s in rep.blocking_failures if s.release_rows_failed]
        if release_level:
            names = ", ".join(f"{s.check} ({s.first_failure})" for s in release_level[:3])
            msg = f"scene {sb.scene_id}: blocking release-level audit failures, nothing released: {names}"
            raise LeakageError(msg)
        pub = audit_inputs.load_build(sb.folder, root_seed).public
        group_of = dict(zip(pub["episode_id"].to_pylist(), pub["pair_group_id"].to_pylist(), strict=True))
        bad_groups = {group_of[e]: checks[0] for e, checks in fails.items()}
        for e, g in group_of.items():
            if g in bad_groups:
                excluded[e] = bad_groups[g]
        runner.record_exclusions(rep, excluded)
        echo(f"  {sb.scene_id}: {len(fails)} episodes failed blocking checks; {len(excluded)} excluded "
             f"with their pair groups")
    n_total = sum(audit_inputs.load_build(sb.folder, root_seed).public.num_rows for sb in builds)
    if n_total and len(excluded) >= n_total:
        msg = (f"every one of the {n_total} episodes failed a blocking audit; nothing to release. First failures: "
               + "; ".join(f"{s.check}: {s.first_failure}" for r in pre_reports for s in r.blocking_failures)[:800])
        raise AuditError(msg)
    chash = hashlib.sha256("".join(sorted(b.config_hash for b in builds)).encode()).hexdigest()
    # 2) Write public shards and the private bundle.
    sizes = write_shards(public_dir, private_dir, builds, set(excluded), root_seed=root_seed, config_hash=chash,
                         version=version)
    for sb in builds:
        copy_scene_products(private_dir, sb)
    sources = write_sources(public_dir, builds)
    _json_with_canary(public_dir / "assumptions.json", authored_assumptions())
    change_density_figure(public_dir / "figures" / "change_density.png", builds)
    # 3) Re-audit the written release (public folder + private bundle).
    final = runner.run(audit_inputs.load_release(public_dir, private_dir, root_seed),
                       [c.name for c in runner.ALL_CHECKS])  # canary is checked by `release verify`
    runner.write_manifest(final, private_dir / "audit")
    for i, rep in enumerate(pre_reports):
        runner.write_manifest(rep, private_dir / "audit" / f"pre_release_{builds[i].scene_id}")
    by_check: dict[str, int] = {}
    for reason in excluded.values():
        by_check[reason] = by_check.get(reason, 0) + 1
    # Public summary: counts only. Failure details name private values (answers, world ids)
    # and stay in the private bundle's audit manifest.
    checks = [{k: v for k, v in c.items() if k != "first_failure"} for c in final.summary_doc()["checks"]]
    audit_doc = {"passed": final.passed, "layout": "release", "episodes": final.summary_doc()["episodes"],
                 "checks": checks, "excluded_episodes": len(excluded),
                 "excluded_by_check": dict(sorted(by_check.items()))}
    _json_with_canary(public_dir / "audit" / "audit_summary.json", audit_doc)
    if not final.passed:
        names = ", ".join(s.check for s in final.blocking_failures)
        msg = f"the written release fails blocking audits ({names}); see {private_dir / 'audit'}"
        raise AuditError(msg)
    # 4) Card, Croissant, manifest, checksums (last: they describe every other file).
    file_bytes = {f["path"]: f["bytes"] for f in write_checksums(public_dir)}
    parquet_io.atomic_write_text(public_dir / "README.md",
                                 dataset_card(version, sizes, sources, audit_doc, [b.scene_id for b in builds],
                                              file_bytes))
    cr_path = public_dir / "croissant.json"
    parquet_io.atomic_write_json(cr_path, {k: v for k, v in croissant(public_dir, version, sizes).items()
                                           if v is not None})
    validate_croissant(cr_path)
    write_release_manifest(public_dir, version, root_seed=root_seed, config_hash=chash)
    return ReleaseResult(public_dir, private_dir, sizes, excluded, final.passed)


MANIFEST = "release_manifest.json"
CHECKSUMS = "SHA256SUMS"


def write_release_manifest(public_dir: Path, version: str, *, root_seed: int, config_hash: str) -> None:
    files = write_checksums(public_dir, exclude=(MANIFEST, CHECKSUMS))
    doc = {"schema": "release_manifest", "name": release_params()["dataset_name"], "version": version,
           "code_version": __version__,
           "seed_commitment": seeding.public_seed_commitment(root_seed),
           "config_hash": config_hash, "canary": canary(), "files": files,
           "schemas": {n: schemas.schema_version(n) for n in ("episode_public", "observation", "episode_private",
                                                             "audit_result", "release_manifest")}}
    parquet_io.atomic_write_json(public_dir / MANIFEST, doc, schema="release_manifest")
    all_files = write_checksums(public_dir, exclude=(CHECKSUMS,))
    parquet_io.atomic_write_text(public_dir / CHECKSUMS, sha256sums_text(all_files))


def verify_files(public_dir: Path) -> list[str]:
    """Problems with the release's files: checksums, sizes, missing or unlisted files, schemas."""
    public_dir = Path(public_dir)
    problems = []
    manifest = parquet_io.read_json(public_dir / MANIFEST, schema="release_manifest")
    listed = {f["path"]: f for f in manifest["files"]}
    for rel, f in sorted(listed.items()):
        path = public_dir / rel
        if not path.is_file():
            problems.append(f"{rel}: listed in {MANIFEST} but missing")
            continue
        if path.stat().st_size != f["bytes"] or sha256_file(path) != f["sha256"]:
            problems.append(f"{rel}: checksum or size differs from {MANIFEST}")
    actual = {p.relative_to(public_dir).as_posix() for p in public_dir.rglob("*") if p.is_file()}
    for rel in sorted(actual - set(listed) - {MANIFEST, CHECKSUMS}):
        problems.append(f"{rel}: not listed in {MANIFEST}")
    sums = public_dir / CHECKSUMS
    if not sums.is_file():
        problems.append(f"{CHECKSUMS} missing")
    else:
        for line in sums.read_text(encoding="utf-8").splitlines():
            if not line or line.startswith("#"):
                continue
            digest, rel = line.split("  ", 1)
            if not (public_dir / rel).is_file() or sha256_file(public_dir / rel) != digest:
                problems.append(f"{rel}: {CHECKSUMS} entry does not match")
    for path in sorted((public_dir / "data").rglob("*.parquet")):
        schema = "observation" if path.parent.name == HISTORY else "episode_public"
        try:
            parquet_io.read_table(path, schema=schema)
        except Exception as exc:  # noqa: BLE001 - every unreadable shard is a reported problem
            problems.append(f"{path.relative_to(public_dir)}: {exc}")
    try:
        validate_croissant(public_dir / "croissant.json")
    except SchemaError as exc:
        problems.append(str(exc)[:500])
    return problems
