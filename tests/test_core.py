"""The pure core: geometry properties, the objectness score, Algorithm 1 and its rivals."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from objtrack_cli.core import Camera, Detection, ObjectMap, preset
from objtrack_cli.core import geometry as geo
from objtrack_cli.core.objectness import depth_score
from objtrack_cli.core.spatial import SpatialIndex
from objtrack_cli.errors import ConfigError

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
finite = st.floats(-5, 5, allow_nan=False)


def cam(T=None) -> Camera:
    return Camera(K, 640, 480, np.eye(4) if T is None else T)


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> np.ndarray:
    """Camera looking along world +x... expressed as an optical frame rotated by yaw about world z."""
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    # optical z (forward) = world (c, s, 0); optical x (right) = (s, -c, 0); optical y (down) = (0, 0, -1)
    T[:3, :3] = np.array([[s, 0, c], [-c, 0, s], [0, -1, 0]])
    T[:3, 3] = [x, y, z]
    return T


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(0, 639),
    v=st.floats(0, 479),
    z=st.floats(0.2, 20),
    x=finite,
    y=finite,
    yaw=st.floats(-3.1, 3.1),
)
def test_backproject_then_project_round_trips(u, v, z, x, y, yaw):
    c = cam(pose(x, y, 0.4, yaw))
    pw = geo.to_world(geo.backproject(u, v, z, K), c.T_world_cam)
    got = geo.project_point(pw, c)
    assert got is not None
    assert (
        got[0] == pytest.approx(u, abs=1e-6)
        and got[1] == pytest.approx(v, abs=1e-6)
        and got[2] == pytest.approx(z, rel=1e-9)
    )


boxes = st.tuples(st.floats(0, 600), st.floats(0, 400), st.floats(1, 300), st.floats(1, 300)).map(
    lambda b: (b[0], b[1], b[0] + b[2], b[1] + b[3])
)


@settings(max_examples=200, deadline=None)
@given(a=boxes, b=boxes)
def test_iou_symmetric_and_bounded(a, b):
    assert geo.iou_2d(a, b) == pytest.approx(geo.iou_2d(b, a))
    assert 0.0 <= geo.iou_2d(a, b) <= 1.0
    assert geo.iou_2d(a, a) == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(0.8, 3.0), b=st.floats(0.8, 3.0))
def test_depth_score_monotone_on_range(a, b):
    lo, hi = min(a, b), max(a, b)
    assert depth_score(lo, 0.8, 3.0) <= depth_score(hi, 0.8, 3.0)
    assert depth_score(0.1, 0.8, 3.0) == 0.0 and depth_score(9.0, 0.8, 3.0) == 1.0
    assert (
        depth_score(9.0, 0.8, 3.0, "plateau") == 0.0
        and depth_score(2.0, 0.8, 3.0, "plateau") == 1.0
    )


def test_iou_3d():
    a = np.array([[0, 0, 0], [1, 1, 1.0]])
    assert geo.iou_3d(a, a) == pytest.approx(1)
    assert geo.iou_3d(a, a + 0.5) == pytest.approx(0.125 / 1.875)
    assert geo.iou_3d(a, a + 2) == 0


def test_lift_mean_mask_and_median_fallback():
    depth = np.full((480, 640), 3.0, np.float32)
    depth[200:280, 280:360] = 2.0
    det = Detection((270, 190, 370, 290), 62, "tv", 0.9)
    mean = geo.lift(det, depth, cam(), "mean")
    med = geo.lift(det, depth, cam(), "median-inner")
    assert 2.0 < mean.distance < 3.0 and med.distance == pytest.approx(2.0)
    mask = np.zeros((480, 640), bool)
    mask[200:280, 280:360] = True
    assert geo.lift(
        Detection(det.box, 62, "tv", 0.9, mask=mask), depth, cam(), "mean"
    ).distance == pytest.approx(2.0)
    # A screen returns no depth: the centre is empty, the frame around it is not.
    depth[215:265, 295:345] = np.nan
    got = geo.lift(det, depth, cam(), "median-inner")
    assert got.method == "median-box" and np.isfinite(got.distance)
    assert (
        geo.lift(det, np.full((480, 640), np.nan, np.float32), cam(), "mean")
        == "no valid depth in box"
    )
    # the metric size follows w_m = w_px * d / fx
    assert med.size[0] == pytest.approx(100 * 2.0 / 500)


def test_project_box_behind_and_outside():
    c = cam()
    assert geo.project_box(np.array([0, 0, -1.0]), (0.5, 0.5), c) is None
    assert geo.project_box(np.array([100, 0, 1.0]), (0.5, 0.5), c) is None
    box = geo.project_box(np.array([0, 0, 2.0]), (0.4, 0.4), c)
    assert box == pytest.approx((270, 190, 370, 290))


@settings(max_examples=80, deadline=None)
@given(
    pts=st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=400),
    q=st.tuples(finite, finite, finite),
    k=st.integers(1, 5),
    radius=st.sampled_from([math.inf, 0.5, 3.0]),
    cell=st.sampled_from([0.05, 0.5, 1.0, 4.0]),
    reach=st.integers(1, 4),
    small=st.sampled_from([0, 64]),
)
def test_spatial_index_matches_brute_force(pts, q, k, radius, cell, reach, small):
    """Inserts, moves and removes, then queries: answers must equal a brute-force search,
    whatever the cell size (tiny cells send most queries past the cubes they visit), through
    the cubes and through the small maps' measure-all path."""
    idx = SpatialIndex(cell, reach, small)
    P = np.array(pts, dtype=float)
    alive = np.ones(len(P), dtype=bool)
    for i, p in enumerate(P):
        idx.insert(i, p)
    for i in range(0, len(P), 3):
        P[i] *= 0.5
        idx.move(i, P[i])
    for i in range(1, len(P), 7):
        idx.remove(i)
        alive[i] = False

    def brute(query):
        d = np.linalg.norm(P - np.array(query), axis=1)
        return sorted(
            (x, i) for i, (x, a) in enumerate(zip(d, alive, strict=True)) if a and x <= radius
        )[:k]

    for query in (q, P[0], P[-1] + 0.1):
        got = idx.nearest(query, k, radius)
        want = brute(query)
        assert [d for _, d in got] == pytest.approx([d for d, _ in want])
        assert [i for i, _ in got] == [i for _, i in want]
    assert len(idx) == int(alive.sum())


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), spread=st.sampled_from([5.0, 40.0, 1e6]))
def test_view_count_of_a_large_map_checks_only_the_cubes_in_view(seed, spread):
    """The cubes a large map files its objects under lose no object a camera sees: the same
    ids as checking every object, with moved and removed objects and with occluding depth."""
    from objtrack_cli.core import visibility

    rng = np.random.default_rng(seed)
    views = visibility.ViewCounter()
    pts = rng.uniform(-spread, spread, (600, 3))
    for i, p in enumerate(pts):
        views.set(i, p, float(rng.uniform(0.05, 2.0)))
    for i in range(0, len(pts), 5):
        views.set(i, pts[i] + rng.normal(0, 6, 3), 0.4)
    for i in range(1, len(pts), 9):
        views.remove(i)
    K = np.array([[400.0, 0, 100], [0, 380.0, 200], [0, 0, 1]])  # off-centre, not square
    for _ in range(10):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        T = np.eye(4)
        T[:3, :3] = R * np.sign(np.linalg.det(R))
        T[:3, 3] = rng.uniform(-spread, spread, 3) * 0.5
        cam = Camera(K, 320, 240, T)
        # and objects the camera sees at the edge of what it can: image corners, far away
        px = rng.uniform(0, 1, (40, 2)) ** 0.2 * np.where(rng.uniform(size=(40, 2)) < 0.5, -1, 1)
        uv = np.column_stack([160 + 160 * px[:, 0], 120 + 120 * px[:, 1]]).clip(0, [319.9, 239.9])
        z = rng.uniform(8.0, 10.0, 40)
        cam_pts = np.column_stack([(uv[:, 0] - 100) / 400 * z, (uv[:, 1] - 200) / 380 * z, z])
        for j, q in enumerate(cam_pts @ T[:3, :3].T + T[:3, 3]):
            views.set(10_000 + 100 * len(pts) + j, q, 1.0)
        depth = rng.uniform(0.2, 12, (24, 32)) if rng.uniform() < 0.5 else None
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(visibility, "ALL_UP_TO", 10**9)
            every = views.in_view(cam, depth, 10.0)
            mp.setattr(visibility, "ALL_UP_TO", 0)
            culled = views.in_view(cam, depth, 10.0)
        assert sorted(culled.tolist()) == sorted(every.tolist())


def _random_pose(rng) -> np.ndarray:
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = R * np.sign(np.linalg.det(R))
    T[:3, 3] = rng.normal(0, 3, 3)
    return T


def _random_box(rng, scale: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """A world box, sometimes flat along an axis (thinner than MIN_SIDE) or a point."""
    lo = rng.normal(0, scale, 3)
    side = rng.uniform(0, 1.5, 3) * (rng.uniform(size=3) > 0.2)
    if rng.uniform() < 0.2:
        side *= 1e-3
    return lo, lo + side


def _box_overlap_loop(alo, ahi, blo, bhi) -> tuple[float, float, float]:
    """The reference: box_overlap as one plain loop over the axes (the code before the map
    kept each stored box's half of it)."""
    inter = va = vb = 1.0
    gap2 = 0.0
    for i in range(3):
        a0, a1, b0, b1 = float(alo[i]), float(ahi[i]), float(blo[i]), float(bhi[i])
        if a1 - a0 < geo.MIN_SIDE:
            m = (a0 + a1) / 2
            a0, a1 = m - geo.MIN_SIDE / 2, m + geo.MIN_SIDE / 2
        if b1 - b0 < geo.MIN_SIDE:
            m = (b0 + b1) / 2
            b0, b1 = m - geo.MIN_SIDE / 2, m + geo.MIN_SIDE / 2
        e = min(a1, b1) - max(a0, b0)
        if e <= 0:
            gap2 += e * e
            inter = 0.0
        else:
            inter *= e
        va *= a1 - a0
        vb *= b1 - b0
    if inter == 0.0:
        return 0.0, 0.0, gap2**0.5
    return inter / (va + vb - inter), inter / min(va, vb), 0.0


_CORNER_PICK = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=bool)


def _project_aabbs_numpy(boxes, camera) -> list:
    """The reference: project_aabbs as one numpy pass over all corners (the code before the
    float version)."""
    if not boxes:
        return []
    lo = np.array([b[0] for b in boxes], dtype=np.float64)
    hi = np.array([b[1] for b in boxes], dtype=np.float64)
    corners = np.where(_CORNER_PICK[None, :, :], hi[:, None, :], lo[:, None, :]).reshape(-1, 3)
    T = camera.T_world_cam
    pc = (corners - T[:3, 3]) @ T[:3, :3]
    z = pc[:, 2]
    front = z > geo.NEAR_PLANE_M
    zs = np.where(front, z, 1.0)
    u = (camera.K[0, 0] * pc[:, 0] / zs + camera.K[0, 2]).reshape(-1, 8)
    v = (camera.K[1, 1] * pc[:, 1] / zs + camera.K[1, 2]).reshape(-1, 8)
    front = front.reshape(-1, 8)
    x1 = np.where(front, u, np.inf).min(axis=1)
    y1 = np.where(front, v, np.inf).min(axis=1)
    x2 = np.where(front, u, -np.inf).max(axis=1)
    y2 = np.where(front, v, -np.inf).max(axis=1)
    w, h = float(camera.width), float(camera.height)

    def clip(x, top):
        return min(max(float(x), 0.0), top)

    out = []
    for i in range(len(boxes)):
        if not front[i].any():
            out.append(None)
            continue
        a, b, c, d = clip(x1[i], w), clip(y1[i], h), clip(x2[i], w), clip(y2[i], h)
        out.append((a, b, c, d) if c > a and d > b else None)
    return out


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_slab_overlap_equals_box_overlap_bit_for_bit(seed):
    """The map's overlap of one box with its candidates, split so that each stored box's half
    is kept, gives the plain loop's figures exactly (they are reported and thresholded)."""
    from objtrack_cli.core.geometry import slab, slab_overlap

    rng = np.random.default_rng(seed)
    for _ in range(50):
        a, b = _random_box(rng), _random_box(rng)
        if rng.uniform() < 0.2:
            b = (a[0] + rng.normal(0, 0.01, 3), a[1] + rng.normal(0, 0.01, 3))  # near-identical
        want = _box_overlap_loop(*a, *b)
        assert geo.box_overlap(*a, *b) == want
        got = slab_overlap(slab(a[0].tolist(), a[1].tolist()), slab(b[0].tolist(), b[1].tolist()))
        assert got == want


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 9))
def test_float_projection_of_boxes_equals_project_aabbs_bit_for_bit(seed, n):
    """geometry.project_aabbs (plain floats around one numpy rotation) re-projects the
    candidates exactly as one numpy pass over all corners does: boxes in front, behind, cut by
    the near plane, and off the image."""
    from objtrack_cli.core.geometry import project_aabbs

    rng = np.random.default_rng(seed)
    T = _random_pose(rng)
    camera = Camera(np.array([[480.0, 0, 300], [0, 470.0, 250], [0, 0, 1]]), 640, 480, T)
    boxes = []
    for _ in range(n):
        lo, hi = _random_box(rng, 4.0)
        if rng.uniform() < 0.5:  # in front of the camera, 0-6 m away
            ahead = T[:3, :3] @ np.array([*rng.normal(0, 1, 2), rng.uniform(-0.5, 6)]) + T[:3, 3]
            lo, hi = lo - lo + ahead, hi - lo + ahead
        boxes.append((lo, hi))
    want = _project_aabbs_numpy(boxes, camera)
    got = project_aabbs([(tuple(lo.tolist()), tuple(hi.tolist())) for lo, hi in boxes], camera)
    assert got == want


@settings(max_examples=60, deadline=None)
@given(
    faces=st.lists(
        st.tuples(*[st.floats(-3, 3, allow_nan=False, width=32)] * 6), min_size=1, max_size=60
    ),
    share=st.integers(1, 6),
)
def test_fused_box_as_floats_equals_its_numpy_form(faces, share):
    """BoxFusion's plain-float box, centre and size are the figures its numpy bounds gave:
    np.maximum(hi, lo) for the corners (outliers may cross the faces), (lo + hi) / 2 and
    box_size of them."""
    from objtrack_cli.core.fusion import KEEP, BoxFusion

    f = BoxFusion(share)
    for v in faces:
        f.add(v[:3], v[3:])
    k = min(1 + f.n // share, KEEP)
    lo = np.array([fs[min(k, len(fs)) - 1] for fs in f._lo])
    hi = np.maximum(np.array([-fs[min(k, len(fs)) - 1] for fs in f._hi]), lo)
    got_lo, got_hi = f.bounds()
    assert got_lo.tolist() == lo.tolist() and got_hi.tolist() == hi.tolist()
    assert f.box() == (tuple(lo.tolist()), tuple(hi.tolist()))
    assert f.center() == tuple(float(v) for v in (lo + hi) / 2)
    assert f.size() == geo.box_size(lo, hi)


def _in_view_reference(xyz, size, camera, depth, max_depth):
    """The per-object check as ViewCounter first wrote it, over every object: what the cubes, the
    frustum and the column-wise arithmetic must reproduce exactly."""
    from objtrack_cli.core.visibility import MIN_PIXELS

    T = camera.T_world_cam
    R = T[:3, :3]
    d = xyz - T[:3, 3]
    z = d[:, 0] * R[0, 2] + d[:, 1] * R[1, 2] + d[:, 2] * R[2, 2]
    near = (z > 0.1) & (z <= max_depth)
    idx, d, z = np.nonzero(near)[0], d[near], z[near]
    x = d[:, 0] * R[0, 0] + d[:, 1] * R[1, 0] + d[:, 2] * R[2, 0]
    y = d[:, 0] * R[0, 1] + d[:, 1] * R[1, 1] + d[:, 2] * R[2, 1]
    u = camera.K[0, 0] * x / z + camera.K[0, 2]
    v = camera.K[1, 1] * y / z + camera.K[1, 2]
    ok = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    ok &= size[idx] * camera.K[0, 0] / z >= MIN_PIXELS
    idx, z, u, v = idx[ok], z[ok], u[ok], v[ok]
    if depth is not None and len(idx):
        dh, dw = depth.shape[:2]
        ui = np.minimum((u * dw / camera.width).astype(np.int64), dw - 1)
        vi = np.minimum((v * dh / camera.height).astype(np.int64), dh - 1)
        seen = np.asarray(depth[vi, ui], dtype=np.float64)
        margin = np.maximum(0.15, 0.5 * size[idx])
        with np.errstate(invalid="ignore"):
            hidden = np.isfinite(seen) & (seen > 0) & (seen < z - margin)
        idx = idx[~hidden]
    return set(idx.tolist())


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), spread=st.sampled_from([20.0, 200.0, 3e7]))
def test_view_count_equals_the_first_per_object_check(seed, spread):
    """Old vs new: a large map's frame check (cubes in the frustum, rows gathered by take, the
    camera as floats) names exactly the objects the original check over all objects named,
    objects at the frustum's edges included, and far out where cube indices are clipped."""
    from objtrack_cli.core import visibility

    rng = np.random.default_rng(seed)
    views = visibility.ViewCounter()
    centre = rng.uniform(-spread, spread, 3)
    pts = centre + rng.uniform(-15, 15, (5000, 3))
    size = rng.uniform(0.05, 2.0, len(pts))
    K2 = np.array([[400.0, 0, 100], [0, 380.0, 200], [0, 0, 1]])  # off-centre, not square
    T = _random_pose(rng)
    T[:3, 3] = centre + rng.normal(0, 3, 3)
    camera = Camera(K2, 320, 240, T)
    # and objects at the edges of what the camera sees: image borders, near max_depth
    uv = np.column_stack([rng.choice([0.0, 319.999], 300), rng.uniform(0, 240, 300)])
    z = rng.uniform(0.1, 10.0, 300)
    edge = np.column_stack([(uv[:, 0] - 100) / 400 * z, (uv[:, 1] - 200) / 380 * z, z])
    pts = np.vstack([pts, edge @ T[:3, :3].T + T[:3, 3]])
    size = np.concatenate([size, np.full(300, 1.0)])
    for i, (p, sz) in enumerate(zip(pts, size, strict=True)):
        views.set(i, p, float(sz))
    depth = rng.uniform(0.2, 12, (24, 32)) if rng.uniform() < 0.5 else None
    got = views.in_view(camera, depth, 10.0)
    assert views._filed  # the cubes were used
    assert set(got.tolist()) == _in_view_reference(pts, size, camera, depth, 10.0)


def test_spatial_index_refuses_a_bad_cell():
    with pytest.raises(ValueError):
        SpatialIndex(0.0)


# ------------------------------------------------------------------ the paper's experiment
def approach(
    labeller, heading_deg: float, start: float = 3.0, stop: float = 0.3, step: float = 0.1
):
    """A chair 0.5 m wide at the origin, approached along a heading; depth is the chair plane."""
    a = math.radians(heading_deg)
    frames = []
    d = start
    i = 0
    while d >= stop - 1e-9:
        yaw = a
        x, y = -d * math.cos(a), -d * math.sin(a)
        T = pose(x, y, 0.45, yaw)
        c = Camera(K, 640, 480, T)
        depth = np.full((480, 640), np.nan, np.float32)
        u, v, z = geo.project_point(np.array([0.0, 0.0, 0.45]), c)
        half = 0.25 * 500 / z
        box = (u - half, v - half, u + half, v + half)
        cb = geo.clip_box(box, 640, 480)
        depth[int(cb[1]) : math.ceil(cb[3]), int(cb[0]) : math.ceil(cb[2])] = z
        name, score = labeller(d)
        frames.append((i, c, depth, [Detection(box, 0, name, score)]))
        d -= step
        i += 1
    return frames


def run_frames(params, frames):
    m = ObjectMap(params)
    decisions = []
    for i, c, depth, dets in frames:
        _, dec = m.observe(dets, depth, c, frame_index=i, stamp_ns=i)
        decisions += dec
    return m, decisions


def close_confusion(d):
    return ("traffic light", 0.97) if d < 1.0 else ("chair", 0.72)


def far_confusion(d):
    return ("umbrella", 0.6) if d > 1.5 else ("chair", 0.55)


@pytest.mark.parametrize("heading", [-45.0, 0.0, 45.0])
@pytest.mark.parametrize("name", ["paper", "robust"])
def test_objectness_keeps_chair_where_maxprob_does_not(name, heading):
    frames = approach(close_confusion, heading)
    obj, _ = run_frames(preset(name), frames)
    mp, _ = run_frames(preset(name).with_(label_policy="maxprob"), frames)
    latest, _ = run_frames(preset(name).with_(label_policy="latest"), frames)
    labels = lambda m: {o.class_name for o in m.snapshot() if o.n_obs > 2}  # noqa: E731
    assert labels(obj) == {"chair"}
    assert "traffic light" in labels(mp) and "traffic light" in labels(latest)


def test_objectness_fails_when_far_views_are_wrong():
    """The paper's assumption (far is reliable) does not hold here: objectness keeps the far label."""
    frames = approach(far_confusion, 0.0)
    obj, _ = run_frames(preset("robust"), frames)
    vote, _ = run_frames(preset("robust").with_(label_policy="latest"), frames)
    assert [o.class_name for o in obj.snapshot()] == ["umbrella"]
    assert [o.class_name for o in vote.snapshot()] == ["chair"]


def test_one_decision_per_detection_and_determinism():
    frames = approach(close_confusion, 45.0)
    frames[3][3].append(Detection((0, 0, 0, 0), 0, "chair", 0.5))
    _m1, d1 = run_frames(preset("paper"), frames)
    _m2, d2 = run_frames(preset("paper"), frames)
    assert [d.to_dict() for d in d1] == [d.to_dict() for d in d2]
    per_frame = [d for d in d1 if d.detection_index >= 0]
    assert len(per_frame) == sum(len(f[3]) for f in frames)
    assert any(d.action == "skipped" and d.reason == "empty box" for d in d1)
    assert {d.action for d in d1} <= {"inserted", "replaced", "kept", "skipped", "merged"}
    replaced = [d for d in d1 if d.action == "replaced"]
    assert all(d.object_id is not None and d.s_new > d.s_stored for d in replaced)


def test_params_validation_names_the_key():
    with pytest.raises(ConfigError, match="alpha"):
        preset().with_(alpha=1.5)
    with pytest.raises(ConfigError, match="dmin"):
        preset().with_(dmin=3.0, dmax=2.0)
    with pytest.raises(ConfigError, match="association"):
        preset().with_(association="magic")
    with pytest.raises(ConfigError, match="unknown parameter"):
        preset().with_(nope=1)
    # the geometric rule compares depth-point boxes: with the size extent it had none (KeyError)
    with pytest.raises(ConfigError, match=r"geometric .* needs extent 'points'"):
        preset("robust").with_(extent="size")


def test_a_surface_sample_keeps_only_its_own_points():
    """An object's sample holds its few points per view, not the views' whole point arrays
    (a slice would keep each one alive: 25x the memory on a big map)."""
    from objtrack_cli.core.fusion import PART, add_sample

    parts: list = []
    view = np.arange(1200.0).reshape(400, 3)
    add_sample(parts, view)
    assert parts[0].base is None and len(parts[0]) == PART
    assert parts[0].tolist() == view[:: 400 // PART][:PART].tolist()


def test_small_objects_on_a_table_stay_separate():
    """Class/size compatibility: a cup lying on a table does not become part of the table."""
    c = cam(pose(-2.0, 0.0, 0.5, 0.0))
    depth = np.full((480, 640), 2.0, np.float32)
    table = Detection((120, 200, 520, 420), 60, "dining table", 0.8)
    cup = Detection((300, 230, 330, 260), 41, "cup", 0.7)
    m = ObjectMap(preset("robust"))
    for i in range(3):
        m.observe([table, cup], depth, c, frame_index=i)
    assert sorted(o.class_name for o in m.snapshot()) == ["cup", "dining table"]


def test_core_imports_no_io(tmp_path):
    code = "import sys, objtrack_cli.core as c; bad=[m for m in ('rosbags','mcap','cv2','onnxruntime','typer','foxglove') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, cwd=tmp_path)
    assert res.returncode == 0, res.stdout


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(
        lambda q: sum(v * v for v in q) > 1e-3
    )
)
def test_matrix_to_quat_round_trips(q):
    from objtrack_cli.core.poses import make_transform, matrix_to_quat

    R = make_transform((0, 0, 0), np.array(q) / np.linalg.norm(q))[:3, :3]
    got = matrix_to_quat(R)
    assert got[3] >= 0 and np.linalg.norm(got) == pytest.approx(1)
    assert make_transform((0, 0, 0), got)[:3, :3] == pytest.approx(R, abs=1e-9)


def test_a_slow_correction_is_interpolated_over_its_own_rate_but_the_motion_is_not():
    """A localiser's map -> odom at 2 Hz above odom -> cam at 50 Hz: every frame between two
    map -> odom samples is up to 0.5 s from one, over the 250 ms gap limit, and 93 % of a SLAM
    bag's frames were dropped. The slow edge is a correction: it is interpolated over its own
    rate (and a dropout of several of its periods is not); the fast edge, which carries the
    motion, keeps the limit, and so does a camera whose only pose source is slow."""
    from objtrack_cli.core.poses import POSE_GAP, TfTree

    tree = TfTree()
    for k in range(100):
        tree.add("odom", "cam", round(k * 0.02e9), (0.01 * k, 0, 0), (0, 0, 0, 1), False)
    for s in (0.0, 0.5, 1.0, 1.5, 2.0):
        tree.add("map", "odom", round(s * 1e9), (0, 0, 0), (0, 0, 0, 1), False)
    gap, slack = 250_000_000, 25_000_000
    query = np.array([round(s * 1e9) for s in (0.25, 1.2, 1.9)])
    _, code = tree.lookup("map", "cam", query, gap, slack)
    assert list(code) == [0, 0, 0] and ("map", "odom") in tree.relaxed
    alone = TfTree()
    for s in (0.0, 0.5, 1.0, 1.5, 2.0):
        alone.add("odom", "cam", round(s * 1e9), (s, 0, 0), (0, 0, 0, 1), False)
    _, code = alone.lookup("odom", "cam", query, gap, slack)
    assert list(code) == [POSE_GAP] * 3 and not alone.relaxed
