"""One error hierarchy for the whole toolkit.

Every message says where (file, line/record, field), what was expected, what was
found and how to fix it. Build them with :func:`describe` so they read alike. The CLI
turns any :class:`EvoWorldError` into one line and exit code 1.
"""

from __future__ import annotations

from os import PathLike


def where(
    file: str | PathLike | None = None,
    line: int | None = None,
    record: int | str | None = None,
    field: str | None = None,
) -> str:
    """Render a location as ``file:line [record r] field 'f'`` (parts that are None are left out)."""
    parts = []
    if file is not None:
        parts.append(f"{file}:{line}" if line is not None else str(file))
    elif line is not None:
        parts.append(f"line {line}")
    if record is not None:
        parts.append(f"record {record}")
    if field is not None:
        parts.append(f"field '{field}'")
    return " ".join(parts) if parts else "<unknown location>"


def describe(
    problem: str,
    *,
    file: str | PathLike | None = None,
    line: int | None = None,
    record: int | str | None = None,
    field: str | None = None,
    expected: object = None,
    found: object = None,
    fix: str | None = None,
) -> str:
    """Compose the standard message: ``<where>: <problem>; expected X, found Y. Fix: ...``."""
    loc = where(file, line, record, field)
    msg = f"{loc}: {problem}" if loc != "<unknown location>" else problem
    if expected is not None:
        msg += f"; expected {expected}"
    if found is not None:
        msg += f", found {found!r}" if expected is not None else f"; found {found!r}"
    if fix:
        msg += f". Fix: {fix}"
    return msg


class EvoWorldError(Exception):
    """Root of every error evoworld-build raises on purpose."""


class ConfigError(EvoWorldError):
    """A configuration or authored-parameter file is missing or malformed."""


class UsageError(EvoWorldError):
    """The user asked for something that does not exist (unknown scene, source, stage)."""


class SharedDataMissingError(EvoWorldError, FileNotFoundError):
    """The ``../shared`` folder (real sources and scenes) cannot be found."""


class SchemaError(EvoWorldError):
    """A record or table does not match its JSON Schema / derived Arrow schema."""


class VisibilityError(SchemaError):
    """A private or analysis column was about to be written to the public tree."""


class ManifestMismatchError(EvoWorldError):
    """A file's metadata (schema id, version, config hash, checksum) is not what was expected."""


class AdapterError(EvoWorldError):
    """A source adapter failed."""


class UnknownAdapterError(AdapterError, KeyError):
    """No adapter is registered under the requested name."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class SourceFormatError(AdapterError):
    """A raw source row does not have the documented format (raised under ``--strict``)."""


class SceneError(EvoWorldError):
    """A scene file is malformed or inconsistent (missing mesh, unknown template, ...)."""


class ReplayError(EvoWorldError):
    """Physical replay failed (no navigable island, no collision-free placement, ...)."""


class GenerationError(EvoWorldError):
    """The household / world generator could not satisfy its constraints."""


class StageError(EvoWorldError):
    """A pipeline stage is declared wrongly or failed."""


class LeakageError(EvoWorldError):
    """Private information was found where only public information may be."""


class AuditError(EvoWorldError):
    """A validity or leakage audit failed."""


class EvaluationError(EvoWorldError):
    """A submission could not be scored."""


class MissingDependencyError(EvoWorldError, ImportError):
    """An optional dependency is not installed; the message names the pip extra."""
