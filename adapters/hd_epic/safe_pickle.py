"""Restricted unpickling for the source datasets that ship pickles (HD-EPIC, ParaHome).

Unpickling runs code named by the file: a crafted pickle can execute anything. The real
files are pandas DataFrames (HD-EPIC narrations) or dicts of numpy arrays (ParaHome), so
this unpickler only resolves the handful of classes and reconstructor functions those
need and refuses every other global with a :class:`SourceFormatError` naming it. It is
used instead of ``pandas.read_pickle``/``pickle.load`` (which resolve any global).
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from evoworld_build.errors import SourceFormatError, describe

#: (module, name) pairs a data pickle may reference. numpy 1.x spells ``numpy.core``,
#: numpy 2 ``numpy._core``; both resolve to the same objects on a numpy 2 install.
_NUMPY = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"), ("numpy.core.numeric", "_frombuffer"),
}
_PANDAS = {
    ("pandas.core.frame", "DataFrame"), ("pandas.core.series", "Series"),
    ("pandas", "DataFrame"), ("pandas", "Series"), ("pandas", "Index"), ("pandas", "RangeIndex"),
    ("pandas.core.internals.managers", "BlockManager"),
    ("pandas.core.internals.managers", "SingleBlockManager"),
    ("pandas._libs.internals", "_unpickle_block"),
    ("pandas.core.internals.blocks", "new_block"),
    ("pandas.core.indexes.base", "_new_Index"), ("pandas.core.indexes.base", "Index"),
    ("pandas.core.indexes.range", "RangeIndex"),
}
_BUILTINS = {
    ("builtins", "slice"), ("builtins", "list"), ("builtins", "tuple"), ("builtins", "set"),
    ("builtins", "frozenset"), ("builtins", "dict"), ("builtins", "complex"),
    ("collections", "OrderedDict"), ("copyreg", "_reconstructor"), ("builtins", "object"),
}
DATA_GLOBALS = frozenset(_NUMPY | _PANDAS | _BUILTINS)


class _Restricted(pickle.Unpickler):
    def __init__(self, fh, path: Path, allowed: frozenset[tuple[str, str]]):
        super().__init__(fh)
        self._path = path
        self._allowed = allowed

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in self._allowed:
            msg = describe("pickle references a global outside the data allowlist", file=self._path,
                           expected="numpy/pandas data classes only", found=f"{module}.{name}",
                           fix="check where the file came from (unpickling untrusted data can run code)")
            raise SourceFormatError(msg)
        return super().find_class(module, name)


def load(path: Path, allowed: frozenset[tuple[str, str]] = DATA_GLOBALS) -> Any:
    """Unpickle ``path`` resolving only ``allowed`` globals.

    Raises
    ------
    SourceFormatError
        When the file references another global or is not a pickle.
    """
    try:
        with open(path, "rb") as fh:
            return _Restricted(fh, path, allowed).load()
    except SourceFormatError:
        raise
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError, ValueError) as exc:
        msg = describe("cannot unpickle file", file=path, expected="a pandas/numpy data pickle",
                       found=f"{type(exc).__name__}: {exc}")
        raise SourceFormatError(msg) from exc
