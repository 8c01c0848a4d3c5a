"""The one observation model, shared by the patrol and by the evaluation environment.

A *view* is a camera pose ``(x, y, z, yaw, pitch)`` at a time ``t`` of one world. From the
scene index alone it gives, per candidate state (a kept receptacle):

- the covered receptacle surface samples (bits) and the coverage ``C`` of each state;
- the range and viewing angle to the centroid of the covered samples (public features).

With the world state at ``t`` (private) it gives each object's true visible fraction
(its slot's box-proxy samples that are unoccluded and in the frustum) and the detector's
report. The detector fires for an object present at a looked-at state with probability

    p = recall(category) * sigmoid((vis - v50) / s) * range_factor(r) * angle_factor(cos)

(:func:`detection_probability`), and reports each (object, looked-at state) pair where the
object is *not* with the false-alarm rate scaled by ``C``. A notseen report's confidence is
the detector's *public* estimate of its own detection probability (the paper's
``r_hat``, from ``C``, range, angle and category: :func:`expected_detection`), never the
object's true visibility, which stays in the private ``true_visible_fraction`` column.

Noise is seeded per observation: a view's generator is
``rng(root_seed, f"observation|{stream_key}|{view_key}")`` and its draws fill arrays indexed
by the scene's slots and receptacles in index order, so a report depends only on the view's
identity, never on which views were computed before it or in which order.

Entry points: :meth:`ObservationModel.viewpoint_geometry` (SceneIndex viewpoints: coverage
from the precomputed bits, slot visibility ray cast once per viewpoint and cached) and
:meth:`ObservationModel.pose_geometry` (any pose, live ray cast: the agent's views);
:meth:`ObservationModel.detect` / :meth:`~ObservationModel.detect_many` (positive reports),
:meth:`ObservationModel.reports` (one seen/notseen report per looked-at state of the asked
objects: the evaluation environment's call) and :meth:`ObservationModel.notseen_confidence`.
World state comes from :class:`WorldTimeline` (initial slots + ``world_event`` rows).
Candidate-state ids are :func:`receptacle_state_id` (the household generator's ids).

Visibility is against the static scene: placed objects occlude neither each other nor the
receptacle samples, and carried objects are seen nowhere.

Parameters: ``manifests/observation/detector.json`` (authored, with provenance).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from . import params as manifest_params
from . import visibility
from .errors import ConfigError, SchemaError, describe
from .replay import SceneIndex, object_samples
from .seeding import id_secret, opaque_id, rng, rng_streams
from .viewpoints import camera_for

CARRIED = "carried"
UNPLACED = -1  # slot index of an object that is carried (on no receptacle)
#: id_secret purpose of state ids: the household generator's (worlds.state_ids), so the
#: world events' to_state and the observations' state_id name a receptacle the same way.
STATE_ID_PURPOSE = "household-ids"


def receptacle_state_id(root_seed: int, scene_id: str, receptacle_id: str) -> str:
    """Opaque public id of the candidate state "on/in receptacle ``receptacle_id``".

    Equal to :func:`evoworld_build.worlds.state_ids` for the same receptacle.
    """
    return opaque_id(id_secret(root_seed, STATE_ID_PURPOSE), scene_id, "state", receptacle_id, prefix="st_")


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DetectorParams:
    """Detector parameters (see ``manifests/observation/detector.json`` for each value's note)."""

    recall_by_size: Mapping[str, float]
    recall_default: float
    recall_by_category: Mapping[str, float]
    visible_fraction_midpoint: float
    visible_fraction_scale: float
    range_full_m: float
    range_falloff_m: float
    angle_floor: float
    false_alarm_rate: float
    false_alarm_confidence: tuple[float, float]
    confidence_noise_sd: float
    min_report_coverage: float
    public_visible_fraction_full: float
    person_recall: float
    person_body_heights_m: tuple[float, ...]
    person_false_alarm_rate: float
    activity_confusion_rate: float

    @classmethod
    def from_manifest(cls, overrides: Mapping[str, Any] | None = None) -> DetectorParams:
        vals = dict(manifest_params.values("observation/detector"))
        for k, v in (overrides or {}).items():
            if k not in vals:
                msg = describe("unknown detector parameter", file="manifests/observation/detector.json",
                               field=k, expected=sorted(vals), found=k)
                raise ConfigError(msg)
            vals[k] = v
        vals["false_alarm_confidence"] = tuple(float(x) for x in vals["false_alarm_confidence"])
        vals["person_body_heights_m"] = tuple(float(x) for x in vals["person_body_heights_m"])
        return cls(**vals)

    def recall_for(self, category: str) -> float:
        """Recall of a category: its override, else its size class, else the default."""
        if category in self.recall_by_category:
            return float(self.recall_by_category[category])
        cats = manifest_params.value("household/object_categories", "categories")
        size = cats.get(category, {}).get("size")
        return float(self.recall_by_size.get(size, self.recall_default))

    def to_dict(self) -> dict[str, Any]:
        return {k: (dict(v) if isinstance(v, Mapping) else list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()}


def detection_probability(vis: np.ndarray, range_m: np.ndarray, angle_cos: np.ndarray, recall: np.ndarray,
                          p: DetectorParams) -> np.ndarray:
    """Probability that the detector fires for an object (vectorised, all arrays (k,)).

    Parameters
    ----------
    vis : visible fraction of the object in [0, 1].
    range_m : camera-to-object distance, metres.
    angle_cos : cosine of the angle between the optical axis and the ray to the object.
    recall : recall of the object's category.
    """
    vis = np.asarray(vis, dtype=np.float64)
    f_vis = 1.0 / (1.0 + np.exp(-(vis - p.visible_fraction_midpoint) / p.visible_fraction_scale))
    f_vis = np.where(vis > 0, f_vis, 0.0)  # nothing visible: nothing to detect
    f_range = np.exp(-np.maximum(0.0, np.asarray(range_m) - p.range_full_m) / p.range_falloff_m)
    f_angle = p.angle_floor + (1.0 - p.angle_floor) * np.clip(np.asarray(angle_cos), 0.0, 1.0)
    return np.asarray(recall) * f_vis * f_range * f_angle


def expected_detection(coverage: np.ndarray, range_m: np.ndarray, angle_cos: np.ndarray, recall: np.ndarray,
                       p: DetectorParams) -> np.ndarray:
    """The detector's public estimate ``r_hat`` of its detection probability at a state.

    Uses only public view features: the state's coverage ``C`` (an object on the state is
    assumed to show ``C * public_visible_fraction_full`` of itself), range and angle to the
    covered samples, and the category's recall. This is a notseen report's confidence.
    """
    vis = np.asarray(coverage, dtype=np.float64) * p.public_visible_fraction_full
    return detection_probability(vis, range_m, angle_cos, recall, p)


# ---------------------------------------------------------------------------------------
# Objects and world state
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjectSet:
    """The household's movable objects, sorted by object id (public ids and categories)."""

    object_ids: tuple[str, ...]
    categories: tuple[str, ...]

    @classmethod
    def from_rows(cls, rows: Sequence[Mapping[str, Any]]) -> ObjectSet:
        """From rows with ``object_id`` and ``category`` (e.g. the household profile's objects)."""
        pairs = sorted({(str(r["object_id"]), str(r["category"])) for r in rows})
        ids = [a for a, _ in pairs]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            msg = describe("object listed with two categories", record=dup[0], expected="one category per object",
                           found=[c for a, c in pairs if a == dup[0]])
            raise SchemaError(msg)
        return cls(tuple(ids), tuple(c for _, c in pairs))

    def __len__(self) -> int:
        return len(self.object_ids)

    def index_of(self) -> dict[str, int]:
        return {o: i for i, o in enumerate(self.object_ids)}

    def recall(self, p: DetectorParams) -> np.ndarray:
        return np.array([p.recall_for(c) for c in self.categories], dtype=np.float64)


class WorldTimeline:
    """Private world state over time: the slot of every object at any time ``t``.

    The state at ``t`` is, per object, the slot of its last event with ``t_event <= t``
    (its initial slot before any event; :data:`UNPLACED` while carried). Queries in
    non-decreasing time advance a cursor (the patrol's case); an earlier time restarts it.
    """

    def __init__(self, objects: ObjectSet, initial_slot: np.ndarray, t: np.ndarray, obj: np.ndarray,
                 slot: np.ndarray) -> None:
        self.objects = objects
        self.initial = np.asarray(initial_slot, dtype=np.int64)
        order = np.lexsort((np.arange(len(t)), np.asarray(t, dtype=np.float64)))
        self.t = np.asarray(t, dtype=np.float64)[order]
        self.obj = np.asarray(obj, dtype=np.int64)[order]
        self.slot = np.asarray(slot, dtype=np.int64)[order]
        self._cursor = 0
        self._state = self.initial.copy()
        self._t_last = -np.inf

    @classmethod
    def from_tables(cls, index: SceneIndex, objects: ObjectSet, initial_slots: Mapping[str, str],
                    world_events: pa.Table | None, *, where: str = "world events") -> WorldTimeline:
        """Build from initial slot ids (object id -> slot id) and a ``world_event`` table.

        Raises SchemaError naming the record when an event or initial slot names an unknown
        object or slot (nothing is dropped silently).
        """
        slot_of = {s: i for i, s in enumerate(index.slots.slot_id.tolist())}
        obj_of = objects.index_of()
        init = np.full(len(objects), UNPLACED, dtype=np.int64)
        for o, s in initial_slots.items():
            if o not in obj_of:
                msg = describe("initial placement of an unknown object", file=where, record=o,
                               expected="an object of the household", found=o)
                raise SchemaError(msg)
            if s is None:
                continue
            if s not in slot_of:
                msg = describe("initial slot is not in the scene index", file=where, record=o, field="initial_slot",
                               expected="a slot_id of the SceneIndex", found=s)
                raise SchemaError(msg)
            init[obj_of[o]] = slot_of[s]
        missing = [o for o in objects.object_ids if o not in initial_slots]
        if missing:
            msg = describe("objects without an initial placement", file=where, record=missing[0],
                           expected="every household object placed at t=0", found=f"{len(missing)} missing")
            raise SchemaError(msg)
        if world_events is None or world_events.num_rows == 0:
            z = np.zeros(0, dtype=np.int64)
            return cls(objects, init, np.zeros(0), z, z)
        ev_obj = world_events["object_id"].to_pylist()
        ev_slot = world_events["slot_id"].to_pylist() if "slot_id" in world_events.column_names else None
        if ev_slot is None:
            msg = describe("world events lack slot ids", file=where, field="slot_id",
                           expected="the slot of every to_state (null while carried)", found="no slot_id column")
            raise SchemaError(msg)
        ev_to = world_events["to_state"].to_pylist()
        oi = np.empty(len(ev_obj), dtype=np.int64)
        si = np.empty(len(ev_obj), dtype=np.int64)
        for k, (o, s, to) in enumerate(zip(ev_obj, ev_slot, ev_to, strict=True)):
            if o not in obj_of:
                msg = describe("world event names an unknown object", file=where, record=k, field="object_id",
                               expected="an object of the household", found=o)
                raise SchemaError(msg)
            oi[k] = obj_of[o]
            if s is None:
                if to != CARRIED:
                    msg = describe("world event has no slot but is not carried", file=where, record=k,
                                   field="slot_id", expected=f"a slot id, or to_state '{CARRIED}'", found=to)
                    raise SchemaError(msg)
                si[k] = UNPLACED
            elif s in slot_of:
                si[k] = slot_of[s]
            else:
                msg = describe("world event slot is not in the scene index", file=where, record=k, field="slot_id",
                               expected="a slot_id of the SceneIndex", found=s)
                raise SchemaError(msg)
        t = np.asarray(world_events["t"].to_numpy(zero_copy_only=False), dtype=np.float64)
        return cls(objects, init, t, oi, si)

    @classmethod
    def from_profile(cls, index: SceneIndex, profile: Mapping[str, Any], world_events: pa.Table | None, *,
                     where: str = "household profile") -> WorldTimeline:
        """Build from a household profile document (``objects[]`` with ``object_id``,
        ``category``, ``initial_slot``) and one world's ``world_event`` table."""
        try:
            rows = list(profile["objects"])
            initial = {str(o["object_id"]): o["initial_slot"] for o in rows}
        except (KeyError, TypeError) as exc:
            msg = describe("household profile lacks object placements", file=where, field="objects[].initial_slot",
                           expected="objects with object_id, category, initial_slot", found=repr(exc))
            raise SchemaError(msg) from exc
        return cls.from_tables(index, ObjectSet.from_rows(rows), initial, world_events, where=where)

    def state_at(self, t: float) -> np.ndarray:
        """(n_objects,) slot index of every object at time ``t`` (a copy)."""
        if t < self._t_last:
            self._cursor, self._state, self._t_last = 0, self.initial.copy(), -np.inf
        end = int(np.searchsorted(self.t, t, side="right"))
        if end > self._cursor:
            sl = slice(self._cursor, end)
            # Last event per object wins: assign in chronological order.
            self._state[self.obj[sl]] = self.slot[sl]
            self._cursor = end
        self._t_last = t
        return self._state.copy()


# ---------------------------------------------------------------------------------------
# View geometry
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewGeometry:
    """What one camera pose sees of the scene (no world state in it).

    ``bits`` (n_samples,) bool covered receptacle samples; ``coverage``, ``range_m``,
    ``angle_cos`` (R,) per kept receptacle (range/angle to the centroid of the covered
    samples; NaN/0 where nothing is covered); ``slot_vis`` (S,) float visible fraction of
    each slot's box (0 for slots on states the view does not look at), ``slot_range``,
    ``slot_angle_cos`` (S,) to each slot's box centre. ``slot_*`` are private inputs of
    the detector; everything else is public.
    """

    pose: np.ndarray
    bits: np.ndarray
    coverage: np.ndarray
    range_m: np.ndarray
    angle_cos: np.ndarray
    slot_vis: np.ndarray
    slot_range: np.ndarray
    slot_angle_cos: np.ndarray


@dataclass(frozen=True)
class Detections:
    """The detector's reports of one view (private truth kept alongside).

    ``obj``, ``rec`` (k,) object and receptacle (kept index) of each positive report,
    ``confidence`` (k,), ``false_alarm`` (k,) bool, ``true_vis`` (k,) the object's true
    visible fraction at that state (0 for false alarms). ``object_vis`` (n_objects,) the
    true visible fraction of every object from this view (0 when not on a looked-at state).
    """

    obj: np.ndarray
    rec: np.ndarray
    confidence: np.ndarray
    false_alarm: np.ndarray
    true_vis: np.ndarray
    object_vis: np.ndarray


class ObservationModel:
    """Coverage, visibility and detector of one scene (see the module docstring).

    Parameters
    ----------
    index : the scene's :class:`~evoworld_build.replay.SceneIndex`.
    detector : detector parameters (default: the manifest).
    """

    def __init__(self, index: SceneIndex, detector: DetectorParams | None = None) -> None:
        self.index = index
        self.detector = detector or DetectorParams.from_manifest()
        self.camera = camera_for(index.params)
        recs = index.receptacles
        kept = recs[recs.status == "kept"]
        self.rec_ids: tuple[str, ...] = tuple(kept.receptacle_id.tolist())
        self.rec_of = {r: k for k, r in enumerate(self.rec_ids)}
        row_to_kept = np.full(len(recs), -1, dtype=np.int64)
        row_to_kept[kept.index.to_numpy()] = np.arange(len(kept))
        self.sample_rec = row_to_kept[np.asarray(index.sample_receptacle, dtype=np.int64)]
        self.rec_n = np.bincount(self.sample_rec, minlength=len(self.rec_ids)).astype(np.float64)
        self.rec_start = kept.sample_start.to_numpy().astype(np.int64)  # (R,) first sample of each state
        slots = index.slots
        self.slot_ids: tuple[str, ...] = tuple(slots.slot_id.tolist())
        self.slot_rec = np.array([self.rec_of[r] for r in slots.receptacle_id], dtype=np.int64)
        self.slot_centre = np.column_stack([slots.x, slots.y, slots.z + slots.ext_z / 2]).astype(np.float64)
        self._obj_pts, self._obj_nrm, self._obj_owner = self._object_samples()
        self._vp_cache: dict[int, ViewGeometry] = {}
        self._det_cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    # -- geometry ---------------------------------------------------------------------------

    def _object_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pts, nrm, owner = [], [], []
        for i, r in enumerate(self.index.slots.itertuples(index=False)):
            p, n = object_samples(self.index.params, self.index.scene_id, r.x, r.y, r.z, r.yaw,
                                  np.array([r.ext_x, r.ext_y, r.ext_z]))
            pts.append(p)
            nrm.append(n)
            owner.append(np.full(len(p), i, dtype=np.int64))
        if not pts:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        return np.concatenate(pts), np.concatenate(nrm), np.concatenate(owner)

    def _public_features(self, poses: np.ndarray, bits: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(V, R) coverage, range and angle cosine to the covered samples' centroid."""
        n_v, n_r = len(poses), len(self.rec_ids)
        cov = np.zeros((n_v, n_r))
        rng_m = np.full((n_v, n_r), np.nan)
        ang = np.zeros((n_v, n_r))
        fwd, _, _ = visibility.camera_axes(poses[:, 3], poses[:, 4])
        pts = self.index.sample_points
        for v in range(n_v):
            idx = np.flatnonzero(bits[v])
            if len(idx) == 0:
                continue
            rec = self.sample_rec[idx]
            cnt = np.bincount(rec, minlength=n_r)
            cov[v] = cnt / np.maximum(self.rec_n, 1)
            has = cnt > 0
            cen = np.stack([np.bincount(rec, weights=pts[idx, d], minlength=n_r) for d in range(3)], axis=1)
            cen = cen[has] / cnt[has, None]
            rel = cen - poses[v, :3]
            dist = np.linalg.norm(rel, axis=1)
            rng_m[v, has] = dist
            ang[v, has] = (rel @ fwd[v]) / np.maximum(dist, 1e-9)
        return cov, rng_m, ang

    def _slot_visibility(self, poses: np.ndarray, looked: np.ndarray) -> np.ndarray:
        """(V, S) visible fraction of each slot on a looked-at state (one batched ray cast)."""
        n_v, n_s = len(poses), len(self.slot_ids)
        out = np.zeros((n_v, n_s), dtype=np.float64)
        if n_s == 0 or n_v == 0:
            return out
        per_slot = self.index.params.object_samples
        blocks = []
        for v in range(n_v):
            slots = np.flatnonzero(looked[v][self.slot_rec])
            if len(slots):
                samples = (slots[:, None] * per_slot + np.arange(per_slot)[None, :]).ravel()
                blocks.append((np.array([v]), samples))
        if not blocks:
            return out
        # Same recipe as the SceneIndex visibility table (frustum-culled dense blocks).
        pv = visibility.unoccluded_pairs(self.index.raycaster, poses[:, :3], self._obj_pts, self._obj_nrm,
                                         self.camera, self.index.params.sample_normal_offset_m,
                                         blocks=blocks, frusta=poses[:, 3:5])
        flat = pv.cam * n_s + self._obj_owner[pv.sample]
        counts = np.bincount(flat, minlength=n_v * n_s).reshape(n_v, n_s)
        return counts / per_slot

    def _slot_range_angle(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rel = self.slot_centre - pose[:3]
        dist = np.linalg.norm(rel, axis=1)
        fwd, _, _ = visibility.camera_axes(np.array([pose[3]]), np.array([pose[4]]))
        return dist, (rel @ fwd[0]) / np.maximum(dist, 1e-9)

    def geometry_from_bits(self, poses: np.ndarray, bits: np.ndarray) -> list[ViewGeometry]:
        """Geometries of poses (V, 5) whose coverage bits (V, n_samples) are already known."""
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        bits = np.atleast_2d(np.asarray(bits, dtype=bool))
        cov, rng_m, ang = self._public_features(poses, bits)
        looked = cov >= self.detector.min_report_coverage
        vis = self._slot_visibility(poses, looked)
        out = []
        for v in range(len(poses)):
            sr, sa = self._slot_range_angle(poses[v])
            out.append(ViewGeometry(poses[v].copy(), bits[v], cov[v], rng_m[v], ang[v], vis[v], sr, sa))
        return out

    def viewpoint_geometry(self, rows: Sequence[int]) -> list[ViewGeometry]:
        """Geometries of SceneIndex viewpoints (row numbers of ``index.viewpoints``), cached.

        Coverage comes from the precomputed viewpoint coverage bits; slot visibility is ray
        cast once per viewpoint in one batch for all rows not yet cached.
        """
        todo = sorted({int(r) for r in rows if int(r) not in self._vp_cache})
        if todo:
            vp = self.index.viewpoints
            poses = vp.loc[vp.index[todo], ["x", "y", "z", "yaw", "pitch"]].to_numpy(dtype=np.float64)
            for r, g in zip(todo, self.geometry_from_bits(poses, self.index.viewpoint_cover[todo]), strict=True):
                self._vp_cache[r] = g
        return [self._vp_cache[int(r)] for r in rows]

    def pose_geometry(self, pose: np.ndarray) -> ViewGeometry:
        """Geometry of an arbitrary pose (live ray cast: the evaluation environment's views)."""
        pose = np.asarray(pose, dtype=np.float64)
        return self.geometry_from_bits(pose[None], self.index.coverage_from_pose(pose)[None])[0]

    def state_ids(self, root_seed: int) -> tuple[str, ...]:
        """Opaque state id of every kept receptacle, in kept order (see :func:`receptacle_state_id`)."""
        return tuple(receptacle_state_id(root_seed, self.index.scene_id, r) for r in self.rec_ids)

    # -- detector ---------------------------------------------------------------------------

    def detect(self, geom: ViewGeometry, object_slots: np.ndarray, recall: np.ndarray, *, root_seed: int,
               stream_key: str, view_key: str) -> Detections:
        """The detector's positive reports for one view of a world state.

        Parameters
        ----------
        geom : the view's geometry.
        object_slots : (n_objects,) slot index of every object at the view's time
            (:data:`UNPLACED` when carried) - private world state.
        recall : (n_objects,) recall of each object's category.
        root_seed, stream_key, view_key : identity of the view; the noise generator is
            ``rng(root_seed, f"observation|{stream_key}|{view_key}")``.
        """
        p = self.detector
        looked, base, lam_unit, _ = self._detector_view(geom)
        # One generator per view identity; its draws fill arrays indexed by the scene's slots
        # and states in index order, independent of which objects exist or were asked about.
        g = rng(root_seed, f"observation|{stream_key}|{view_key}")
        n_s, n_o = len(self.slot_ids), len(object_slots)
        u_det = g.random(n_s)
        z_conf = g.standard_normal(n_s)
        n_fa = g.poisson(lam_unit * n_o)
        n_total = int(n_fa.sum())

        object_slots = np.asarray(object_slots, dtype=np.int64)
        placed = object_slots >= 0
        safe = np.where(placed, object_slots, 0)
        obj_base = np.where(placed, base[safe], 0.0)
        obj_vis = np.where(obj_base > 0, geom.slot_vis[safe], 0.0)
        cand = np.flatnonzero(obj_base > 0)
        sc = object_slots[cand]
        prob = recall[cand] * obj_base[cand]
        hit = u_det[sc] < prob
        tp_obj, sc_hit = cand[hit], sc[hit]
        tp_rec = self.slot_rec[sc_hit]
        tp_conf = np.clip(prob[hit] + p.confidence_noise_sd * z_conf[sc_hit], 0.05, 0.99)
        if n_total == 0:  # the common case: no false alarm in this view
            return Detections(tp_obj, tp_rec, tp_conf, np.zeros(len(tp_obj), bool), obj_vis[tp_obj], obj_vis)

        # False alarms: the object is reported where it is not (drop those that land on the truth).
        fa_obj = g.integers(0, max(n_o, 1), n_total)
        fa_conf = g.uniform(p.false_alarm_confidence[0], p.false_alarm_confidence[1], n_total)
        fa_rec = np.repeat(np.arange(len(self.rec_ids)), n_fa)
        obj_rec = np.where(placed, self.slot_rec[safe], -1)
        keep = obj_rec[fa_obj] != fa_rec
        fa_obj, fa_rec, fa_conf = fa_obj[keep], fa_rec[keep], fa_conf[keep]
        if len(fa_obj) > 1:  # one report per (object, state): keep the first drawn
            _, first = np.unique(fa_obj * len(self.rec_ids) + fa_rec, return_index=True)
            first = np.sort(first)
            fa_obj, fa_rec, fa_conf = fa_obj[first], fa_rec[first], fa_conf[first]
        return Detections(
            obj=np.concatenate([tp_obj, fa_obj]).astype(np.int64),
            rec=np.concatenate([tp_rec, fa_rec]).astype(np.int64),
            confidence=np.concatenate([tp_conf, fa_conf]),
            false_alarm=np.concatenate([np.zeros(len(tp_obj), bool), np.ones(len(fa_obj), bool)]),
            true_vis=np.concatenate([obj_vis[tp_obj], np.zeros(len(fa_obj))]),
            object_vis=obj_vis)

    def detect_many(self, geoms: Sequence[ViewGeometry], object_slots: np.ndarray, recall: np.ndarray, *,
                    root_seed: int, stream_key: str, view_keys: Sequence[str]) -> list[Detections]:
        """:meth:`detect` for several views at once (a patrol route): the same reports,
        vectorised over the views (each view still has its own generator)."""
        n_v = len(geoms)
        if n_v == 0:
            return []
        p = self.detector
        n_s, n_o = len(self.slot_ids), object_slots.shape[1]
        consts = [self._detector_view(g) for g in geoms]
        base = np.stack([c[1] for c in consts])
        vis = np.stack([g.slot_vis for g in geoms])
        u = np.empty((n_v, n_s))
        z = np.empty((n_v, n_s))
        gens, n_fa = [], []
        streams = rng_streams(root_seed)
        for v, key in enumerate(view_keys):
            g = streams(f"observation|{stream_key}|{key}")
            u[v] = g.random(n_s)
            z[v] = g.standard_normal(n_s)
            n_fa.append(g.poisson(consts[v][2] * n_o))
            gens.append(g)
        slots = np.asarray(object_slots, dtype=np.int64)
        placed = slots >= 0
        safe = np.where(placed, slots, 0)
        rows = np.arange(n_v)[:, None]
        obj_base = np.where(placed, base[rows, safe], 0.0)
        obj_vis = np.where(obj_base > 0, vis[rows, safe], 0.0)
        prob = recall[None, :] * obj_base
        hit = (u[rows, safe] < prob) & (obj_base > 0)
        conf = np.clip(prob + p.confidence_noise_sd * z[rows, safe], 0.05, 0.99)
        out = []
        for v in range(n_v):
            tp_obj = np.flatnonzero(hit[v])
            tp_rec = self.slot_rec[slots[v, tp_obj]]
            total = int(n_fa[v].sum())
            if total == 0:
                out.append(Detections(tp_obj, tp_rec, conf[v, tp_obj], np.zeros(len(tp_obj), bool),
                                      obj_vis[v, tp_obj], obj_vis[v]))
                continue
            g = gens[v]
            fa_obj = g.integers(0, max(n_o, 1), total)
            fa_conf = g.uniform(p.false_alarm_confidence[0], p.false_alarm_confidence[1], total)
            fa_rec = np.repeat(np.arange(len(self.rec_ids)), n_fa[v])
            obj_rec = np.where(placed[v], self.slot_rec[safe[v]], -1)
            keep = obj_rec[fa_obj] != fa_rec
            fa_obj, fa_rec, fa_conf = fa_obj[keep], fa_rec[keep], fa_conf[keep]
            if len(fa_obj) > 1:
                _, first = np.unique(fa_obj * len(self.rec_ids) + fa_rec, return_index=True)
                first = np.sort(first)
                fa_obj, fa_rec, fa_conf = fa_obj[first], fa_rec[first], fa_conf[first]
            out.append(Detections(
                obj=np.concatenate([tp_obj, fa_obj]).astype(np.int64),
                rec=np.concatenate([tp_rec, fa_rec]).astype(np.int64),
                confidence=np.concatenate([conf[v, tp_obj], fa_conf]),
                false_alarm=np.concatenate([np.zeros(len(tp_obj), bool), np.ones(len(fa_obj), bool)]),
                true_vis=np.concatenate([obj_vis[v, tp_obj], np.zeros(len(fa_obj))]),
                object_vis=obj_vis[v]))
        return out

    def reports(self, geom: ViewGeometry, object_slots: np.ndarray, recall: np.ndarray, objects: np.ndarray, *,
                root_seed: int, stream_key: str, view_key: str) -> dict[str, np.ndarray]:
        """What the detector reports about ``objects`` (k,) from one view (the agent's case).

        Every looked-at state of each asked object gets one report: ``seen`` where the
        detector fired (truly or falsely), else ``notseen`` with the public confidence.
        Returns arrays ``obj, rec, seen, confidence, coverage, true_vis`` (rows sorted by
        object, state). ``true_vis`` is private (the evaluator's success check).
        """
        det = self.detect(geom, object_slots, recall, root_seed=root_seed, stream_key=stream_key, view_key=view_key)
        looked = np.flatnonzero(geom.coverage >= self.detector.min_report_coverage)
        objects = np.unique(np.asarray(objects, dtype=np.int64))
        obj = np.repeat(objects, len(looked))
        rec = np.tile(looked, len(objects))
        hit = {(int(o), int(r)): i for i, (o, r) in enumerate(zip(det.obj, det.rec, strict=True))}
        idx = np.array([hit.get((int(o), int(r)), -1) for o, r in zip(obj, rec, strict=True)], dtype=np.int64)
        seen = idx >= 0
        conf = self.notseen_confidence(geom, rec, recall[obj]) if len(obj) else np.zeros(0)
        conf[seen] = det.confidence[idx[seen]]
        slots = np.asarray(object_slots, dtype=np.int64)[obj]
        true_rec = np.where(slots >= 0, self.slot_rec[np.maximum(slots, 0)], -1)
        true_vis = np.where(true_rec == rec, det.object_vis[obj], 0.0)
        return {"obj": obj, "rec": rec, "seen": seen, "confidence": conf, "coverage": geom.coverage[rec],
                "true_vis": true_vis}

    def _detector_view(self, geom: ViewGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-view detector constants, cached by pose: looked-at states (R,) bool, each slot's
        detection probability per unit recall (S,) (0 off looked-at states), false-alarm
        rate per object and state (R,), and the public estimate per unit recall (R,)."""
        key = geom.pose.tobytes() + geom.coverage.tobytes()
        hit = self._det_cache.get(key)
        if hit is None:
            p = self.detector
            looked = geom.coverage >= p.min_report_coverage
            base = detection_probability(geom.slot_vis, geom.slot_range, geom.slot_angle_cos,
                                         np.ones(len(self.slot_ids)), p)
            base = np.where(looked[self.slot_rec], base, 0.0)
            lam_unit = np.where(looked, geom.coverage, 0.0) * p.false_alarm_rate
            rng_m = np.where(np.isfinite(geom.range_m), geom.range_m, np.inf)
            public = expected_detection(geom.coverage, rng_m, geom.angle_cos, np.ones(len(self.rec_ids)), p)
            hit = (looked, base, lam_unit, public)
            if len(self._det_cache) < 4096:
                self._det_cache[key] = hit
        return hit

    def notseen_confidence(self, geom: ViewGeometry, rec: np.ndarray, recall: np.ndarray) -> np.ndarray:
        """Public confidence of notseen reports at kept receptacles ``rec`` (k,) for objects of ``recall`` (k,)
        (:func:`expected_detection`, which is linear in the recall)."""
        return np.asarray(recall, dtype=np.float64) * self._detector_view(geom)[3][np.asarray(rec, dtype=np.int64)]


# ---------------------------------------------------------------------------------------
# Residents: activity evidence
# ---------------------------------------------------------------------------------------

#: ``outcome`` of an activity evidence row: a resident was reported doing ``activity``.
ACTIVITY = "activity"
OUTSIDE = "outside"  # region of a stay away from home (never observable)
#: Activity terms no camera in the home can report (the resident is not there).
UNOBSERVABLE_ACTIVITIES = frozenset({"away"})


def observable_activities() -> tuple[str, ...]:
    """Terms of the normalized activity ontology (``manifests/vocab/activities.tsv``) a
    camera can report, in file order (every term but :data:`UNOBSERVABLE_ACTIVITIES`)."""
    from .config import MANIFESTS_DIR

    rows = manifest_params.read_tsv(MANIFESTS_DIR / "vocab" / "activities.tsv", ("term", "description"),
                                    what="activity vocabulary")
    return tuple(r["term"] for _, r in rows if r["term"] not in UNOBSERVABLE_ACTIVITIES)


def resident_entity_id(root_seed: int, household_id: str, resident_id: str) -> str:
    """Opaque public id of a resident as the robot's person tracker names it (``rs_...``).

    A keyed hash of the private resident id: stable over the 90 days and the paired worlds
    (the same people live in them), unlinkable to the private id without the root seed.
    """
    return opaque_id(id_secret(root_seed), household_id, "resident-entity", resident_id, prefix="rs_")


def _unit_hash(secret: bytes, key: str) -> float:
    """A uniform in [0, 1) keyed by ``secret`` and ``key`` (cheap per-view gate)."""
    import hashlib

    h = hashlib.blake2b(key.encode(), key=secret[:64], digest_size=8).digest()
    return int.from_bytes(h, "little") / 2.0 ** 64


class ResidentTimeline:
    """Private: where every resident is and what they do, over time (``resident_event`` stays).

    During a stay the resident is at one *anchor* of the stay's region: a navigable position
    next to furniture of that region (the floor point under a kept inspection viewpoint of
    one of its receptacles), drawn per stay: draw ``stay_index`` of
    ``rng(root_seed, "resident-anchor", household_id, resident_id).integers(0, 2**62, n)``
    modulo the region's anchor count.
    Stays ``outside`` and stays in regions without anchors are not observable.

    Attributes: ``resident_ids`` (n,) private ids, sorted; ``entity_ids`` (n,) their public
    ids (:func:`resident_entity_id`); ``anchors`` (A, 3) floor points; ``anchor_region`` (A,);
    per resident ``start``/``end`` (s), ``region``, ``activity``, ``anchor`` (-1 = none).
    """

    def __init__(self, resident_ids: Sequence[str], entity_ids: Sequence[str], anchors: np.ndarray,
                 anchor_region: Sequence[str], stays: list[dict[str, np.ndarray]]) -> None:
        self.resident_ids = tuple(resident_ids)
        self.entity_ids = tuple(entity_ids)
        self.anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
        self.anchor_region = tuple(anchor_region)
        self.stays = stays

    def __len__(self) -> int:
        return len(self.resident_ids)

    @staticmethod
    def anchor_points(index: SceneIndex) -> tuple[np.ndarray, tuple[str, ...]]:
        """(A, 3) anchor floor points and their regions, from the kept viewpoints (public scene data)."""
        vp = index.viewpoints
        rec_region = dict(zip(index.receptacles.receptacle_id, index.receptacles.region_id, strict=True))
        rows = sorted((str(rec_region.get(r) or ""), str(v), float(x), float(y), float(z))
                      for v, r, x, y, z in zip(vp.viewpoint_id, vp.receptacle_id, vp.x, vp.y, vp.z, strict=True))
        rows = [r for r in rows if r[0]]
        pts = np.array([[x, y, z - index.params.camera_height_m] for _, _, x, y, z in rows]).reshape(-1, 3)
        return pts, tuple(r[0] for r in rows)

    @classmethod
    def from_table(cls, index: SceneIndex, residents: pa.Table | None, *, root_seed: int, household_id: str,
                   where: str = "residents") -> ResidentTimeline:
        """Build from a ``resident_event`` table (None or empty: a household nobody is seen in)."""
        anchors, anchor_region = cls.anchor_points(index)
        by_region: dict[str, np.ndarray] = {}
        for k, r in enumerate(anchor_region):
            by_region.setdefault(r, []).append(k)
        by_region = {r: np.asarray(v, dtype=np.int64) for r, v in by_region.items()}
        if residents is None or residents.num_rows == 0:
            return cls((), (), anchors, anchor_region, [])
        need = ("resident_id", "stay_index", "t_start", "t_end", "region_id", "activity")
        missing = [c for c in need if c not in residents.column_names]
        if missing:
            msg = describe("resident stays lack columns", file=where, field=missing[0],
                           expected=list(need), found=residents.column_names)
            raise SchemaError(msg)
        cols = {c: residents[c].to_pylist() for c in need}
        ids = sorted(set(cols["resident_id"]))
        stays = []
        for rid in ids:
            idx = [i for i, x in enumerate(cols["resident_id"]) if x == rid]
            idx.sort(key=lambda i: (cols["t_start"][i], cols["stay_index"][i]))
            start = np.array([cols["t_start"][i] for i in idx], dtype=np.float64)
            end = np.array([cols["t_end"][i] for i in idx], dtype=np.float64)
            if np.any(end < start) or np.any(start[1:] < end[:-1] - 1e-6):
                k = int(np.flatnonzero((end < start) | np.r_[start[1:] < end[:-1] - 1e-6, False])[0])
                msg = describe("resident stays overlap or run backwards", file=where, record=f"{rid} stay {k}",
                               expected="t_start <= t_end and stays in sequence", found=(start[k], end[k]))
                raise SchemaError(msg)
            region = np.array([cols["region_id"][i] for i in idx], dtype=object)
            anchor = np.full(len(idx), -1, dtype=np.int64)
            stay_no = [int(cols["stay_index"][i]) for i in idx]
            draws = rng(root_seed, "resident-anchor", household_id, rid).integers(0, 2 ** 62, max(stay_no, default=-1) + 1)
            for j, k in enumerate(stay_no):
                cand = by_region.get(str(region[j]))
                if region[j] != OUTSIDE and cand is not None:
                    anchor[j] = cand[int(draws[k]) % len(cand)]
            stays.append({"start": start, "end": end, "region": region, "anchor": anchor,
                          "activity": np.array([cols["activity"][i] for i in idx], dtype=object)})
        entity = [resident_entity_id(root_seed, household_id, r) for r in ids]
        return cls(ids, entity, anchors, anchor_region, stays)

    def present(self, t: np.ndarray) -> list[list[tuple[int, int]]]:
        """Per time of ``t`` (k,), the observable ``(resident, stay)`` pairs at home then."""
        t = np.asarray(t, dtype=np.float64)
        out: list[list[tuple[int, int]]] = [[] for _ in range(len(t))]
        for r, st in enumerate(self.stays):
            j = np.searchsorted(st["start"], t, side="right") - 1
            ok = j >= 0
            jj = np.where(ok, j, 0)
            ok &= (t < st["end"][jj]) & (st["anchor"][jj] >= 0)
            for k in np.flatnonzero(ok).tolist():
                out[k].append((r, int(jj[k])))
        return out


@dataclass(frozen=True)
class ActivityReports:
    """The detector's resident reports of one view: ``resident`` (k,) index, ``region`` (k,)
    region id, ``activity`` (k,) reported label, ``confidence`` (k,); private truth:
    ``true_vis`` (k,) the resident's visible fraction (0 for a false alarm)."""

    resident: np.ndarray
    region: np.ndarray
    activity: np.ndarray
    confidence: np.ndarray
    true_vis: np.ndarray

    @classmethod
    def empty(cls) -> ActivityReports:
        """The (shared, read-only) report of a view that saw nobody."""
        return _NO_REPORTS

    def __len__(self) -> int:
        return len(self.resident)


_NO_REPORTS = ActivityReports(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object), np.zeros(0, dtype=object),
                              np.zeros(0), np.zeros(0))


class ResidentDetector:
    """The observation model's person detector: who is seen doing what from a view.

    Same detector form as for objects (:func:`detection_probability`: recall x visibility
    logistic x range x angle factors) with ``person_recall``; the visible fraction is the
    share of the resident's body points (``person_body_heights_m`` above the anchor's floor
    point) in the frustum and unoccluded by the static scene. A detected resident's activity
    is reported with a wrong label at ``activity_confusion_rate``; hallucinated residents
    appear at ``person_false_alarm_rate`` per view in the region of a looked-at state.

    Noise is seeded per observation: a view's draws come from
    ``rng(root_seed, f"activity-observation|{stream_key}|{view_key}")`` in resident order,
    created only when a resident is in view or the view's keyed false-alarm gate fires.
    """

    def __init__(self, model: ObservationModel, residents: ResidentTimeline) -> None:
        self.model = model
        self.residents = residents
        p = model.detector
        h = np.asarray(p.person_body_heights_m, dtype=np.float64)
        self.n_body = len(h)
        a = residents.anchors
        self.body = (np.repeat(a, len(h), axis=0) + np.tile(np.c_[np.zeros((len(h), 2)), h], (len(a), 1)))
        self.centre = a + np.array([0.0, 0.0, float(h.mean()) if len(h) else 0.0])
        self.labels = observable_activities()
        self.label_index = {x: i for i, x in enumerate(self.labels)}
        self.rec_region = np.asarray(model.index.receptacles.set_index("receptacle_id")
                                     .loc[list(model.rec_ids), "region_id"].fillna("").astype(str), dtype=object)
        self._vis: dict[tuple[bytes, int], float] = {}
        self.p_gate = -np.expm1(-p.person_false_alarm_rate)  # P(at least one false alarm in a view)

    def _visibility(self, poses: np.ndarray, pairs: list[tuple[int, int]]) -> None:
        """Fill the cache for (view, anchor) pairs: the share of the body points in the view's
        frustum and unoccluded by the static scene (one batched occlusion test)."""
        todo = sorted({(v, a) for v, a in pairs if (poses[v].tobytes(), a) not in self._vis})
        if not todo:
            return
        m = self.model
        v_i = np.repeat(np.array([v for v, _ in todo]), self.n_body)
        pts = self.body[(np.array([a for _, a in todo])[:, None] * self.n_body + np.arange(self.n_body)).ravel()]
        cams = poses[v_i, :3]
        inside = visibility.in_frustum(pts - cams, poses[v_i, 3], poses[v_i, 4], m.camera)
        ok = inside.copy()
        if inside.any():
            ok[inside] = ~m.index.raycaster.occluded(cams[inside], pts[inside])
        frac = ok.reshape(len(todo), self.n_body).mean(axis=1)
        for (v, a), f in zip(todo, frac.tolist(), strict=True):
            self._vis[(poses[v].tobytes(), a)] = f

    def detect_route(self, poses: np.ndarray, times: Sequence[float], looked: Sequence[np.ndarray], *,
                     root_seed: int, stream_key: str, view_keys: Sequence[str]) -> list[ActivityReports]:
        """Resident reports of a sequence of views (a patrol route).

        ``poses`` (V, 5), ``times`` (V,) s, ``looked`` per view the kept-receptacle indices
        it looks at (public; where a hallucinated resident may appear).
        """
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        res = self.residents
        if len(res) == 0 or len(poses) == 0:
            return [ActivityReports.empty() for _ in range(len(poses))]
        present = res.present(np.asarray(times, dtype=np.float64))
        self._visibility(poses, [(v, int(res.stays[r]["anchor"][j])) for v, pr in enumerate(present) for r, j in pr])
        secret = id_secret(root_seed, "activity-observation-gate")
        return [self._view(poses[v], present[v], looked[v], root_seed=root_seed, stream_key=stream_key,
                           view_key=view_keys[v], secret=secret) for v in range(len(poses))]

    def _view(self, pose: np.ndarray, present: list[tuple[int, int]], looked: np.ndarray, *, root_seed: int,
              stream_key: str, view_key: str, secret: bytes) -> ActivityReports:
        p, res = self.model.detector, self.residents
        key = pose.tobytes()
        vis = {r: self._vis[(key, int(res.stays[r]["anchor"][j]))] for r, j in present}
        in_view = [(r, j) for r, j in present if vis[r] > 0]
        fa_gate = _unit_hash(secret, f"{stream_key}|{view_key}") < self.p_gate
        if not in_view and not fa_gate:
            return _NO_REPORTS
        n_r, n_l = len(res), len(self.labels)
        g = rng(root_seed, f"activity-observation|{stream_key}|{view_key}")
        u_det, z_conf = g.random(n_r), g.standard_normal(n_r)
        u_lab, k_lab = g.random(n_r), g.integers(0, max(n_l - 1, 1), n_r)
        rows: list[tuple[int, str, str, float, float]] = []
        # the optical axis of visibility.camera_axes (yaw about z, pitch up), without its batch machinery
        cp = np.cos(pose[4])
        fwd = np.array([cp * np.cos(pose[3]), cp * np.sin(pose[3]), np.sin(pose[4])])
        for r, j in in_view:
            a = int(res.stays[r]["anchor"][j])
            rel = self.centre[a] - pose[:3]
            dist = float(np.linalg.norm(rel))
            cos = float(rel @ fwd) / max(dist, 1e-9)
            prob = float(detection_probability(np.array([vis[r]]), np.array([dist]), np.array([cos]),
                                               np.array([p.person_recall]), p)[0])
            if u_det[r] >= prob:
                continue  # a miss
            label = str(res.stays[r]["activity"][j])
            if label in self.label_index and u_lab[r] < p.activity_confusion_rate:
                others = [x for x in self.labels if x != label]  # a confused label
                label = others[int(k_lab[r]) % len(others)]
            conf = float(np.clip(prob + p.confidence_noise_sd * z_conf[r], 0.05, 0.99))
            rows.append((r, str(res.stays[r]["region"][j]), label, conf, vis[r]))
        if fa_gate:
            regions = sorted({self.rec_region[k] for k in np.asarray(looked, dtype=np.int64).tolist()} - {""})
            n_fa = max(1, int(g.poisson(p.person_false_alarm_rate)))  # the gate said at least one
            for _ in range(n_fa if regions else 0):
                r = int(g.integers(0, n_r))
                region = regions[int(g.integers(0, len(regions)))]
                label = self.labels[int(g.integers(0, n_l))]
                conf = float(g.uniform(p.false_alarm_confidence[0], p.false_alarm_confidence[1]))
                if any(x[0] == r for x in rows):
                    continue  # the tracker already has this resident in view: no second report
                rows.append((r, region, label, conf, 0.0))
        if not rows:
            return _NO_REPORTS
        rows.sort(key=lambda x: x[0])
        return ActivityReports(np.array([x[0] for x in rows], dtype=np.int64), np.array([x[1] for x in rows], dtype=object),
                               np.array([x[2] for x in rows], dtype=object), np.array([x[3] for x in rows]),
                               np.array([x[4] for x in rows]))
