"""Every physical-replay threshold, read from ``manifests/replay/replay_params.json``.

The manifest holds each number with its provenance (habitat-lab / habitat-sim value,
paper value, or authored by this project) and a note citing the source; this module only
types them. :func:`load_params` is the one way code obtains a :class:`ReplayParams`;
tests and benchmarks override single fields with ``dataclasses.replace`` or
``load_params(overrides={...})``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any

from . import params as authored
from .errors import ConfigError, describe

MANIFEST = "replay/replay_params"


@dataclass(frozen=True)
class ReplayParams:
    """Typed view of the replay manifest (units in the field names; see the manifest notes)."""

    replay_seed: int
    cell_size_m: float
    agent_height_m: float
    agent_radius_m: float
    agent_max_climb_m: float
    agent_max_slope_deg: float
    obstacle_slice_step_m: float
    outdoor_ceiling_fraction: float
    outdoor_samples: int
    allow_outdoor: bool
    min_island_radius_m: float
    geodesic_snap_m: float
    size_classes: tuple[tuple[str, tuple[float, float, float]], ...]
    slots_per_class: int
    max_placement_attempts: int
    translation_up_offset_m: float
    max_collision_depth_m: float
    support_drop_tolerance_m: float
    rest_gap_m: float
    settle_duration_s: float
    settle_dt_s: float
    settle_substeps: int
    settle_stop_margin: float
    settle_error_eps_m: float
    object_mass_kg: float
    friction: float
    max_receptacle_height_m: float
    viewpoint_cell_m: float
    viewpoint_max_distance_m: float
    camera_height_m: float
    hfov_deg: float
    image_width: int
    image_height: int
    depth_min_m: float
    depth_max_m: float
    tilts_deg: tuple[float, ...]
    min_receptacle_view_fraction: float
    max_viewpoints_per_receptacle: int
    receptacle_samples_per_m2: float
    receptacle_samples_min: int
    receptacle_samples_max: int
    receptacle_sample_lift_m: float
    object_samples: int
    sample_normal_offset_m: float
    success_visible_fraction: float
    inspection_coverage: float
    new_coverage_min: float
    coarse_pose_spacing_m: float
    coarse_headings: int
    ray_batch: int

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view implied by hfov and the image aspect ratio."""
        half = math.atan(math.tan(math.radians(self.hfov_deg) / 2) * self.image_height / self.image_width)
        return math.degrees(2 * half)

    def size_class(self, name: str) -> tuple[float, float, float]:
        """Full box extents (x, y, z) in metres of size class ``name``."""
        for key, dims in self.size_classes:
            if key == name:
                return dims
        msg = describe("unknown size class", field="size_classes", expected=[k for k, _ in self.size_classes],
                       found=name)
        raise ConfigError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (round-trips through :func:`params_from_dict`)."""
        out = dataclasses.asdict(self)
        out["size_classes"] = {k: list(v) for k, v in self.size_classes}
        out["tilts_deg"] = list(self.tilts_deg)
        return out

    def digest(self) -> str:
        """sha256 of the canonical JSON of :meth:`to_dict` (part of the SceneIndex cache key)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def params_from_dict(doc: dict[str, Any], *, where: str = MANIFEST) -> ReplayParams:
    """Build :class:`ReplayParams` from ``{name: value}``; every field is required."""
    names = [f.name for f in dataclasses.fields(ReplayParams)]
    missing = [n for n in names if n not in doc]
    unknown = sorted(set(doc) - set(names))
    if missing or unknown:
        msg = describe("replay parameters do not match ReplayParams", file=where,
                       expected=f"exactly the fields {names}", found={"missing": missing, "unknown": unknown})
        raise ConfigError(msg)
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(ReplayParams):
        v = doc[f.name]
        if f.name == "size_classes":
            if not isinstance(v, dict) or not v:
                msg = describe("size_classes must be a non-empty mapping", file=where, field=f.name,
                               expected='{"small": [x, y, z], ...}', found=v)
                raise ConfigError(msg)
            items = []
            for k, dims in v.items():
                if not (isinstance(dims, list | tuple) and len(dims) == 3 and all(float(d) > 0 for d in dims)):
                    msg = describe("size class extents must be three positive metres", file=where,
                                   field=f"size_classes.{k}", expected="[x, y, z] > 0", found=dims)
                    raise ConfigError(msg)
                items.append((str(k), tuple(float(d) for d in dims)))
            # Smallest box first (size_class_for picks the first that fits); JSON key order is not kept.
            kw[f.name] = tuple(sorted(items, key=lambda kv: (kv[1][0] * kv[1][1] * kv[1][2], kv[0])))
        elif f.name == "tilts_deg":
            kw[f.name] = tuple(float(t) for t in v)
        elif f.type in ("int", int):
            kw[f.name] = int(v)
        elif f.type in ("bool", bool):
            kw[f.name] = bool(v)
        else:
            kw[f.name] = float(v)
    return ReplayParams(**kw)


def load_params(overrides: dict[str, Any] | None = None) -> ReplayParams:
    """The authored replay parameters, optionally with some values replaced."""
    doc = dict(authored.values(MANIFEST))
    for k, v in (overrides or {}).items():
        doc[k] = v
    return params_from_dict(doc)
