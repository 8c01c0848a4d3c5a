"""Read ``torch.save`` zip archives (``.pt``) without torch, resolving only tensor globals.

A ``.pt`` file is a zip: ``<root>/data.pkl`` is a pickle whose tensors are persistent ids
``("storage", <storage class>, <key>, <location>, <numel>)`` pointing at raw little-endian
buffers ``<root>/data/<key>``; each tensor is rebuilt by
``torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks)``.
This reader maps those to numpy arrays and refuses every other global (unpickling can
run code), so the processed HOMER/HOMER+ days load with numpy alone.
"""

from __future__ import annotations

import pickle
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from evoworld_build.errors import SourceFormatError, describe

#: torch storage class -> numpy dtype (little-endian, as in ``<root>/byteorder``).
STORAGE_DTYPES: dict[str, str] = {
    "FloatStorage": "<f4", "DoubleStorage": "<f8", "HalfStorage": "<f2", "LongStorage": "<i8",
    "IntStorage": "<i4", "ShortStorage": "<i2", "CharStorage": "i1", "ByteStorage": "u1",
    "BoolStorage": "?",
}


class _StorageType:
    def __init__(self, name: str) -> None:
        self.dtype = np.dtype(STORAGE_DTYPES[name])


def _rebuild_tensor_v2(storage: np.ndarray, offset: int, size: tuple, stride: tuple, *_: Any) -> np.ndarray:
    """A numpy copy of the strided view ``storage[offset:]`` with ``size`` and ``stride`` (elements)."""
    if not size:
        return storage[offset].copy()
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=tuple(size),
                                           strides=tuple(s * storage.itemsize for s in stride))
    return np.array(view)


class _Unpickler(pickle.Unpickler):
    def __init__(self, fh, archive: zipfile.ZipFile, prefix: str, path: Path) -> None:
        super().__init__(fh)
        self._zip, self._prefix, self._path = archive, prefix, path
        self._cache: dict[str, np.ndarray] = {}

    def find_class(self, module: str, name: str) -> Any:
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return _rebuild_tensor_v2
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(name)
        if module == "collections" and name == "OrderedDict":
            return OrderedDict
        msg = describe("torch archive references a global this reader does not allow", file=self._path,
                       expected="tensors, storages and OrderedDict only", found=f"{module}.{name}",
                       fix="check where the file came from (unpickling untrusted data can run code)")
        raise SourceFormatError(msg)

    def persistent_load(self, pid: Any) -> np.ndarray:
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            msg = describe("unknown persistent id in torch archive", file=self._path, found=pid)
            raise SourceFormatError(msg)
        storage_type, key = pid[1], str(pid[2])
        if key not in self._cache:
            raw = self._zip.read(f"{self._prefix}/data/{key}")
            self._cache[key] = np.frombuffer(raw, dtype=storage_type.dtype)
        return self._cache[key]


def load_pt(path: Path) -> Any:
    """Load a ``torch.save`` zip archive into numpy arrays / dicts / lists.

    Raises
    ------
    SourceFormatError
        When the file is not a torch zip archive, is big-endian, or references other globals.
    """
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile as exc:
        msg = describe("not a torch zip archive", file=path, expected="a .pt file written by torch.save "
                       "(zip format, torch >= 1.6)", found=str(exc))
        raise SourceFormatError(msg) from exc
    with archive:
        names = archive.namelist()
        prefix = names[0].split("/")[0] if names else ""
        if f"{prefix}/data.pkl" not in names:
            msg = describe("torch archive lacks data.pkl", file=path, expected=f"{prefix}/data.pkl",
                           found=names[:5])
            raise SourceFormatError(msg)
        if f"{prefix}/byteorder" in names and archive.read(f"{prefix}/byteorder").strip() != b"little":
            msg = describe("big-endian torch archive", file=path, expected="little", found="big")
            raise SourceFormatError(msg)
        with archive.open(f"{prefix}/data.pkl") as fh:
            try:
                return _Unpickler(fh, archive, prefix, path).load()
            except SourceFormatError:
                raise
            except (pickle.UnpicklingError, EOFError, KeyError, ValueError) as exc:
                msg = describe("cannot unpickle torch archive", file=path, found=f"{type(exc).__name__}: {exc}")
                raise SourceFormatError(msg) from exc
