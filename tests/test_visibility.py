"""Ray-cast visibility: occlusion, frustum, slot visible fractions, coverage C and dC, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evoworld_build import frames, replay, tolerances, visibility
from tests.replay_fixtures import box, two_room_house

CAM = visibility.Camera(hfov_deg=79.0, vfov_deg=63.45, depth_min=0.5, depth_max=5.0)


@pytest.fixture(scope="module")
def index():
    return replay.prepare(two_room_house())


def test_wall_occludes_and_frustum_limits():
    wall = box((1.0, -1.0, 0.0), (1.1, 1.0, 2.0))
    rc = visibility.SceneRaycaster.from_parts([("wall", wall)])
    cams = np.array([[0.0, 0.0, 1.0], [0.0, 3.0, 1.0]])
    pts = np.array([[2.0, 0.0, 1.0], [2.0, 3.0, 1.0]])
    nrm = np.array([[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    pv = visibility.unoccluded_pairs(rc, cams, pts, nrm, CAM, offset=0.005)
    got = set(zip(pv.cam.tolist(), pv.sample.tolist(), strict=True))
    assert (0, 0) not in got  # behind the wall
    assert (1, 1) in got  # clear line above the wall's end
    bits = visibility.visible_bits(pv, np.array([0.0, 0.0]), np.array([0.0, 0.0]), 2)
    assert bits[1, 1]
    bits = visibility.visible_bits(pv, np.array([math.pi, math.pi]), np.array([0.0, 0.0]), 2)
    assert not bits.any()  # looking away
    # a sample facing away from the camera is never visible
    pv = visibility.unoccluded_pairs(rc, cams[1:], pts[1:], -nrm[1:], CAM, offset=0.005)
    assert len(pv.cam) == 0


def test_depth_range_limits_visibility():
    rc = visibility.SceneRaycaster.from_parts([("far", box((20, 20, 0), (21, 21, 1)))])
    pts = np.array([[0.3, 0.0, 1.0], [3.0, 0.0, 1.0], [6.0, 0.0, 1.0]])
    vis = visibility.pose_visible(rc, np.array([0, 0, 1.0, 0, 0]), pts, np.zeros_like(pts), CAM, 0.0)
    assert vis.tolist() == [False, True, False]  # nearer than 0.5 m or beyond 5 m are not measured


def test_slot_table_matches_live_cast(index):
    vis = index.visibility
    assert len(vis) > 0
    sample = vis.iloc[:: max(1, len(vis) // 25)]
    vp = index.viewpoints.set_index("viewpoint_id")
    for row in sample.itertuples():
        v = vp.loc[row.viewpoint_id]
        live = index.object_visible_fraction(np.array([v.x, v.y, v.z, v.yaw, v.pitch]), row.slot_id)
        assert live == pytest.approx(row.visible_fraction, abs=1e-12)


def test_every_kept_slot_has_a_success_viewpoint(index):
    thr = index.params.success_visible_fraction
    assert thr == pytest.approx(0.20)
    for sid in index.slots.slot_id:
        ok = index.success_viewpoints(sid)
        assert ok and all(index.visible_fraction(sid, v) >= thr for v in ok)


def test_coverage_and_new_coverage(index):
    rid = index.kept_receptacles()[0]
    vps = index.viewpoints_for(rid)
    a = index.viewpoint_coverage(vps.viewpoint_id.iloc[0])
    b = index.viewpoint_coverage(vps.viewpoint_id.iloc[-1])
    v0 = vps.iloc[0]
    live = index.coverage_from_pose(np.array([v0.x, v0.y, v0.z, v0.yaw, v0.pitch]))
    assert np.array_equal(a, live)
    assert index.coverage(a, rid) == pytest.approx(v0.receptacle_fraction)
    none = np.zeros_like(a)
    assert index.new_coverage(none, a, rid) == pytest.approx(index.coverage(a, rid))
    assert index.new_coverage(a, a, rid) == 0.0
    both = a | b
    assert index.coverage(both, rid) == pytest.approx(index.coverage(a, rid) + index.new_coverage(a, b, rid))
    assert index.is_new_evidence(none, a, rid) == (index.coverage(a, rid) > 0.05)
    assert not index.is_new_evidence(a, a, rid)
    assert index.sufficiently_covered(a, rid) == (index.coverage(a, rid) >= 0.70)


def test_coarse_poses_cover_live(index):
    poses = index.coarse_poses
    assert len(poses) > 100 and len(poses) % index.params.coarse_headings == 0
    assert index.is_navigable(poses[:, :2]).all()
    idx = np.linspace(0, len(poses) - 1, 12).astype(int)
    for i in idx:
        live = index.coverage_from_pose(poses[i])
        assert np.array_equal(index.coarse_cover[i], live)
        assert index.coarse_pose_index(poses[i, 0], poses[i, 1], poses[i, 3]) == i
    assert index.coarse_cover.any()


def test_depth_and_instance_frame():
    scene = two_room_house()
    params = tolerances.load_params()
    rc = replay.raycaster_for(scene, params)
    # looking +x from x = 1.0 at y = 0.8: the dividing wall's face is at x = 3.95
    fr = frames.render(rc, np.array([1.0, 0.8, 0.88, 0.0, 0.0]), 81, 61, 79.0, 0.5, 5.0)
    assert fr.depth.shape == (61, 81) and fr.instance.shape == (61, 81)
    assert fr.depth[30, 40] == pytest.approx(2.95, abs=1e-4)
    assert fr.labels[fr.instance[30, 40]] == "stage"
    # the table (x 1.4-2.6, y 1.6-2.4) is in view to the left: some pixels show it, nearer than the wall
    table = fr.instance == fr.labels.index("table_:0000")
    assert table.any() and (fr.depth[table] < 2.95).all()
    # an extra mesh in front of the camera wins where it is nearer
    fr2 = frames.render(rc, np.array([1.0, 0.8, 0.88, 0.0, 0.0]), 81, 61, 79.0, 0.5, 5.0,
                        extra=[("mug", box((1.9, 0.7, 0.8), (2.0, 0.9, 0.95)))])
    assert fr2.labels[fr2.instance[30, 40]] == "mug"
    assert fr2.depth[30, 40] == pytest.approx(0.9, abs=1e-4)


def test_path_coverage_is_union_of_its_views(index):
    path = index.shortest_path([1.0, 0.6], [7.0, 3.0])
    poses = index.path_poses(path, 0.5)
    assert len(poses) >= 12 and index.is_navigable(poses[:, :2]).all()
    union = index.path_coverage(path, 0.5)
    each = np.zeros_like(union)
    for p in poses:
        each |= index.coverage_from_pose(p)
    assert np.array_equal(union, each) and union.any()
    coarse = index.path_coverage(path, 0.5, live=False)
    assert coarse.any()
