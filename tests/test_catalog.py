"""The scene catalog: >= 60 houses, seeds derived from the root seed, materialize/load."""

from __future__ import annotations

from collections import Counter

import pytest

from evoworld_build import catalog, procgen
from evoworld_build.errors import ConfigError, UsageError


def test_catalog_size_splits_and_default():
    entries = catalog.load_catalog()
    assert len(entries) >= 60
    splits = Counter(e.split for e in entries)
    assert splits["release"] == 54 and splits["heldout"] >= 6
    assert sum(e.is_default for e in entries) == 1
    assert catalog.default_scene_id() in {e.scene_id for e in entries if e.split == "release"}
    programs = Counter(e.program for e in entries)
    assert set(programs) == set(procgen.load_params()["programs"])


def test_catalog_seeds_are_derived_from_the_root_seed():
    assert catalog.check_catalog() == []
    assert len({e.seed for e in catalog.load_catalog()}) == len(catalog.load_catalog())


def test_every_catalog_house_generates_and_houses_are_distinct():
    sigs = set()
    for e in catalog.load_catalog():
        spec = procgen.generate_house(e.scene_id, e.seed, e.program)
        sig = (tuple(sorted(r.kind for r in spec.rooms)),
               tuple(sorted((d.region_a, d.region_b or "") for d in spec.doors)),
               tuple(sorted((r.region_id, round(r.rect.area)) for r in spec.rooms)),
               tuple(sorted(Counter(p.model.ftype for p in spec.placements).items())))
        sigs.add(sig)
    assert len(sigs) == len(catalog.load_catalog())


def test_materialize_writes_once_and_load_reads_the_default(tmp_path):
    sid = catalog.default_scene_id()
    cfg, got = catalog.materialize(sid, tmp_path)
    assert got == sid and cfg.is_file()
    inst = cfg.parent / "scenes" / f"{sid}.scene_instance.json"
    mtime = inst.stat().st_mtime_ns
    catalog.materialize(sid, tmp_path)
    assert inst.stat().st_mtime_ns == mtime  # unchanged files are not rewritten
    scene = catalog.load(sid, tmp_path)
    assert scene.scene_id == sid and len(scene.regions) >= 3 and scene.receptacles
    assert scene.metadata["generator"]["seed"] == catalog.entry(sid).seed


def test_materialize_repairs_a_tampered_house(tmp_path):
    sid = catalog.default_scene_id()
    cfg, _ = catalog.materialize(sid, tmp_path)
    inst = cfg.parent / "scenes" / f"{sid}.scene_instance.json"
    good = inst.read_bytes()
    inst.write_text("{}")
    catalog.materialize(sid, tmp_path)
    assert inst.read_bytes() == good


def test_unknown_scene_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown scene id"):
        catalog.entry("no-such-house")


def test_malformed_catalog_row_names_the_line(tmp_path):
    p = tmp_path / "catalog.tsv"
    text = catalog.CATALOG_PATH.read_text().splitlines()
    text[5] = text[5].replace("procedural", "hssd")
    p.write_text("\n".join(text) + "\n")
    with pytest.raises(ConfigError, match=r"catalog\.tsv:6 field 'source'"):
        catalog.load_catalog(p)


def test_external_scene_root_reads_a_habitat_dataset(scenes_root):
    root = scenes_root / "habitat-sim-test-assets" / "test_assets" / "dataset_tests" / "dataset_0"
    scene = catalog.load_external(root, "dataset_test_scene")
    assert len(scene.furniture) == 2 and len(scene.regions) == 2


@pytest.mark.slow
def test_every_catalog_house_loads_clean(tmp_path):
    """All 64 houses written and read back: no exclusions, no check problems, solids disjoint."""
    import numpy as np

    from evoworld_build import hssd

    for e in catalog.load_catalog():
        scene = catalog.load(e.scene_id, tmp_path)
        assert scene.exclusions == (), e.scene_id
        assert hssd.check_scene(scene) == [], e.scene_id
        assert all(r["connected"] for r in scene.metadata["generator"]["nav_check"]["rooms"].values())
        spec = procgen.generate_house(e.scene_id, e.seed, e.program)
        boxes = [p.world_boxes() for p in spec.placements]
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                lo = np.maximum(boxes[i][:, None, 0], boxes[j][None, :, 0])
                hi = np.minimum(boxes[i][:, None, 1], boxes[j][None, :, 1])
                assert not np.any(np.all(hi - lo > 1e-4, axis=-1)), (e.scene_id, i, j)
