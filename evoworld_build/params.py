"""Authored parameters: read from ``manifests/``, each value with its provenance.

Anything the paper calls benchmark-authored lives in a JSON file under ``manifests/`` as
``{"value": ..., "provenance": "paper"|"authored"|..., "note": ...}`` so that a reader can
see where every number came from, and code never buries one as a constant.
"""

from __future__ import annotations

import functools
import json
from typing import Any

from .config import MANIFESTS_DIR
from .errors import ConfigError, describe


@functools.cache
def load(name: str) -> dict[str, Any]:
    """The parameter file ``manifests/<name>.json`` (``name`` like ``build/default``)."""
    path = MANIFESTS_DIR / f"{name}.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        msg = describe("parameter file missing", file=path, fix="restore it from git")
        raise ConfigError(msg) from exc
    except json.JSONDecodeError as exc:
        msg = describe("parameter file is not valid JSON", file=path, line=exc.lineno,
                       expected="JSON", found=exc.msg)
        raise ConfigError(msg) from exc
    for key, entry in doc.items():
        if key.startswith("_") or key == "provenance":
            continue
        if not isinstance(entry, dict) or "value" not in entry or "provenance" not in entry:
            msg = describe("parameter lacks value/provenance", file=path, field=key,
                           expected='{"value": ..., "provenance": ...}', found=entry)
            raise ConfigError(msg)
    return doc


def value(name: str, key: str) -> Any:
    """One parameter's value, e.g. ``value("build/default", "history_capacity_k")``."""
    doc = load(name)
    if key not in doc or key.startswith("_"):
        known = sorted(k for k in doc if not k.startswith("_") and k != "provenance")
        msg = f"manifests/{name}.json has no parameter '{key}'; known: {', '.join(known)}"
        raise ConfigError(msg)
    return doc[key]["value"]


def values(name: str) -> dict[str, Any]:
    """All parameters of a file as ``{key: value}`` (for config hashing)."""
    return {k: v["value"] for k, v in load(name).items() if not k.startswith("_") and k != "provenance"}


def read_tsv(path, columns: tuple[str, ...], *, what: str = "table"):
    """Rows of a tab-separated authored table as ``(line number, {column: cell})``.

    Blank lines and ``#`` comments are skipped; the first other line must be exactly
    ``columns``, and every row must have as many cells. Errors name file and line.
    """
    from pathlib import Path

    header_seen = False
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        cells = line.split("\t")
        if not header_seen:
            if tuple(cells) != tuple(columns):
                raise ConfigError(describe(f"bad {what} header", file=path, line=n, expected=list(columns),
                                           found=cells))
            header_seen = True
            continue
        if len(cells) != len(columns):
            raise ConfigError(describe(f"bad {what} row", file=path, line=n, expected=f"{len(columns)} cells",
                                       found=cells))
        yield n, dict(zip(columns, cells, strict=True))
