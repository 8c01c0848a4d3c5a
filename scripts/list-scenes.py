#!/usr/bin/env python3
"""Print the scenes `make build-scene SCENE=...` accepts (stdlib only: runs before setup)."""

import csv
import sys
from pathlib import Path

CATALOG = Path(__file__).resolve().parent.parent / "manifests" / "scenes" / "catalog.tsv"


def main() -> int:
    lines = [ln for ln in CATALOG.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]
    rows = list(csv.DictReader(lines, delimiter="\t"))
    default = [r["scene_id"] for r in rows if r.get("default") == "1"]
    for split in ("release", "heldout"):
        ids = [r["scene_id"] for r in rows if r["split"] == split]
        if ids:
            print(f"  {split} ({len(ids)}): {' '.join(ids)}")
    if default:
        print(f"  default: {default[0]}   e.g. make build-scene SCENE={default[0]}")
    print("  (or any scene of your own hssd-hab: evoworld build-scene ID --scene-root PATH)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
