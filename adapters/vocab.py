"""Shared vocabularies and per-adapter alias maps.

Vocabularies (``manifests/vocab/{activities,rooms,objects}.tsv``, columns ``term``,
``description``) are the normalized terms every source maps into. Each adapter keeps
alias maps in ``adapters/<source>/aliases/<kind>.tsv`` (columns ``raw``, ``term``;
lookup is case-insensitive on ``raw``). A raw term with no alias maps to ``other`` and is
counted in :class:`~adapters.base.Unmapped`, so the accounting reports it.
"""

from __future__ import annotations

import csv
import functools
from pathlib import Path

from evoworld_build.config import ADAPTERS_DIR, MANIFESTS_DIR
from evoworld_build.errors import ConfigError, describe

from .base import Unmapped

KINDS = ("activities", "rooms", "objects")
UNMAPPED_TERM = "other"


def _read_tsv(path: Path, columns: tuple[str, str]) -> list[tuple[str, str, int]]:
    if not path.is_file():
        msg = describe("vocabulary file missing", file=path, fix="restore it from git")
        raise ConfigError(msg)
    rows = []
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh, delimiter="\t")
        header = next(reader, None)
        if tuple(header or ()) [:2] != columns:
            msg = describe("bad header", file=path, line=1, expected="\t".join(columns), found=header)
            raise ConfigError(msg)
        for lineno, row in enumerate(reader, start=2):
            if not row or row[0].startswith("#"):
                continue
            if len(row) < 2:
                msg = describe("row has too few columns", file=path, line=lineno, expected=2, found=row)
                raise ConfigError(msg)
            rows.append((row[0].strip(), row[1].strip(), lineno))
    return rows


@functools.cache
def vocabulary(kind: str) -> frozenset[str]:
    """The normalized terms of ``kind`` (activities, rooms or objects), plus ``other``."""
    if kind not in KINDS:
        msg = f"unknown vocabulary kind '{kind}'; expected one of {KINDS}"
        raise ConfigError(msg)
    terms = {t for t, _, _ in _read_tsv(MANIFESTS_DIR / "vocab" / f"{kind}.tsv", ("term", "description"))}
    return frozenset(terms | {UNMAPPED_TERM})


@functools.cache
def aliases(source: str, kind: str) -> dict[str, str]:
    """Lower-cased raw term -> vocabulary term for one adapter; checks every target exists."""
    path = ADAPTERS_DIR / source / "aliases" / f"{kind}.tsv"
    vocab = vocabulary(kind)
    table: dict[str, str] = {}
    for raw, term, lineno in _read_tsv(path, ("raw", "term")):
        if term not in vocab:
            msg = describe(f"alias target is not in manifests/vocab/{kind}.tsv", file=path,
                           line=lineno, expected="a vocabulary term", found=term,
                           fix=f"add '{term}' to the vocabulary or fix the alias")
            raise ConfigError(msg)
        table[raw.lower()] = term
    return table


def normalize(source: str, kind: str, raw: str | None, unmapped: Unmapped) -> str | None:
    """Map a raw term to the vocabulary; unknown terms become ``other`` and are counted."""
    if raw is None or raw == "":
        return None
    term = aliases(source, kind).get(raw.strip().lower())
    if term is None:
        unmapped.add(kind, raw)
        return UNMAPPED_TERM
    return term
