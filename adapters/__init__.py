"""The source adapter registry: a literal table, no auto-discovery.

Add a source by adding a folder ``adapters/<name>/`` with an ``adapter.py`` and one line
here. Entries are ``"module:Class"`` strings so that importing the registry does not
import every parser.
"""

from __future__ import annotations

import importlib

from evoworld_build.errors import UnknownAdapterError

from .base import Adapter

REGISTRY: dict[str, str] = {
    "casas": "adapters.casas.adapter:CasasAdapter",
    "aras": "adapters.aras.adapter:ArasAdapter",
    "opportunity": "adapters.opportunity.adapter:OpportunityAdapter",
    "hd_epic": "adapters.hd_epic.adapter:HdEpicAdapter",
    "parahome": "adapters.parahome.adapter:ParaHomeAdapter",
    "homer": "adapters.homer.adapter:HomerAdapter",
}


def names() -> list[str]:
    return list(REGISTRY)


def get(name: str) -> Adapter:
    """An instance of the adapter registered as ``name``."""
    if name not in REGISTRY:
        msg = (f"no source adapter named '{name}'. Registered: {', '.join(REGISTRY)}. "
               "Check the spelling, or add adapters/<name>/adapter.py and a line in adapters/__init__.py")
        raise UnknownAdapterError(msg)
    module, cls = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)()
