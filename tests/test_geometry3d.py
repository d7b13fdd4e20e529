"""3D object geometry: the surface in a box, fused boxes, upright boxes, the up axis, and the
behaviour users see of them (a book on a table stays a book; a y-up world maps as a z-up one)."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from objtrack_cli.core import Camera, Detection, ObjectMap, preset
from objtrack_cli.core import geometry as geo
from objtrack_cli.core.fusion import BoxFusion
from objtrack_cli.core.surface import SurfaceParams, surface
from objtrack_cli.core.up import estimate_up, surface_normals

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
W, H = 640, 480
SAMPLE = ROOT / "sample_data" / "room_loop"


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-from-camera pose (OpenCV optical axes) of a camera at `eye` looking at `target`."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack((x, y, z), axis=1)
    T[:3, 3] = eye
    return T


def render(T: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]], floor: float | None = 0.0):
    """Depth image of axis-aligned boxes (and a floor plane at height `floor`) by ray casting."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack(((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)), -1)
    d = rays @ T[:3, :3].T  # world directions per pixel, optical z = 1
    o = T[:3, 3]
    best = np.full((H, W), np.inf)
    if floor is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (floor - o[2]) / d[..., 2]
        best = np.where(t > 0, t, np.inf)
    for lo, hi in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - o) / d
            t2 = (hi - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (tmax >= tmin) & (tmin > 0)
        best = np.where(hit & (tmin < best), tmin, best)
    depth = best.astype(np.float32)  # t along a ray with optical z = 1 is the depth
    depth[~np.isfinite(depth)] = np.nan
    return depth


def box_of(T, lo, hi) -> tuple[float, float, float, float]:
    c = Camera(K, W, H, T)
    got = geo.project_aabbs([(np.asarray(lo, float), np.asarray(hi, float))], c)[0]
    assert got is not None
    return got


def test_surface_of_a_box_in_front_of_a_wall_gives_its_front_extent():
    """A 0.4 x 0.4 x 0.6 box on the floor, a wall 1.5 m behind it: the surface is the box's
    visible front, not the wall or the floor, and its width and height are the box's."""
    lo, hi = np.array([1.8, -0.2, 0.0]), np.array([2.2, 0.2, 0.6])
    wall = (np.array([3.5, -3, 0]), np.array([3.6, 3, 3]))
    T = look_at([0.0, 0.0, 0.8], [2.0, 0.0, 0.3])
    depth = render(T, [(lo, hi), wall])
    got = surface(depth, box_of(T, lo, hi), K, T, SurfaceParams(), up=np.array([0, 0, 1.0]))
    assert not isinstance(got, str)
    ext = got.hi - got.lo
    assert abs(ext[1] - 0.4) < 0.05 and abs(ext[2] - 0.6) < 0.08  # width, height
    assert got.hi[0] < 2.3 and got.lo[0] > 1.75  # nothing of the wall at x = 3.5
    assert got.lo[2] > -0.02  # nothing below the floor


def test_surface_drops_the_table_a_cup_stands_on():
    table = (np.array([1.0, -1.0, 0.70]), np.array([3.0, 1.0, 0.75]))
    cup = (np.array([1.95, -0.05, 0.75]), np.array([2.05, 0.05, 0.87]))
    T = look_at([0.5, 0.0, 1.3], [2.0, 0.0, 0.8])
    depth = render(T, [table, cup], floor=None)
    box = box_of(T, *cup)
    wide = (box[0] - 6, box[1] - 6, box[2] + 6, box[3] + 6)  # a detector's box is looser
    got = surface(depth, wide, K, T, SurfaceParams(), up=np.array([0, 0, 1.0]))
    assert not isinstance(got, str)
    assert got.lo[2] > 0.755  # the table top (0.75) went
    assert np.all(got.hi - got.lo < 0.16)


def test_tucked_chair_is_not_the_table_in_front_of_it():
    """A chair back standing above a table that hides its seat, 0.4 m behind the table's far
    edge: the chair's box holds more table than chair, but the table runs on beyond the box;
    the chair back does not."""
    table = (np.array([1.0, -1.5, 0.70]), np.array([2.0, 1.5, 0.75]))
    back = (np.array([2.4, -0.22, 0.45]), np.array([2.45, 0.22, 0.95]))
    T = look_at([0.0, 0.0, 1.2], [2.0, 0.0, 0.7])
    depth = render(T, [table, back], floor=None)
    x1, y1, x2, y2 = box_of(T, *back)
    chair_box = (x1, y1, x2, y2 + 0.6 * (y2 - y1))  # the box reaches down behind the table
    got = surface(depth, chair_box, K, T, SurfaceParams(), up=np.array([0, 0, 1.0]))
    assert not isinstance(got, str)
    assert got.lo[0] > 2.3 and got.lo[2] > 0.6  # the back (x 2.4), not the table top (x 1-2)


def test_fused_box_partial_views_and_a_bad_lift():
    """A partial view does not shrink a well-seen object; one bad lift does not blow it up
    once the object has been seen `share` times."""
    f = BoxFusion(share=4)
    full = (np.array([0.0, 0, 0]), np.array([1.0, 1, 1]))
    for _ in range(8):
        f.add(*full)
    for _ in range(3):
        f.add(np.array([0.0, 0, 0]), np.array([0.3, 0.3, 1]))  # close-ups of one corner
    lo, hi = f.bounds()
    assert np.allclose(lo, 0) and np.allclose(hi, 1)
    f.add(np.array([-3.0, 0, 0]), np.array([1.0, 5, 1]))  # the wall behind, once
    lo, hi = f.bounds()
    assert np.allclose(lo, 0) and np.allclose(hi, 1)


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-1.5, 1.5),
    length=st.floats(0.4, 2.0),
    ratio=st.floats(0.2, 0.7),
    height=st.floats(0.1, 1.5),
    axis=st.sampled_from(["z", "y", "-y"]),
)
def test_upright_box_recovers_size_and_yaw(yaw, length, ratio, height, axis):
    up = {"z": np.array([0, 0, 1.0]), "y": np.array([0, 1.0, 0]), "-y": np.array([0, -1.0, 0])}[
        axis
    ]
    rng = np.random.default_rng(1)
    local = rng.uniform(-0.5, 0.5, (3000, 3)) * [length, length * ratio, height]
    e1, e2 = geo.horizontal_axes(up)
    c, s = math.cos(yaw), math.sin(yaw)
    a, b = c * e1 + s * e2, -s * e1 + c * e2
    pts = local[:, :1] * a + local[:, 1:2] * b + local[:, 2:] * up + [1.0, 2.0, 3.0]
    box = geo.upright_box(pts, up, quantile=0.0)
    assert np.allclose(box.size, [length, length * ratio, height], rtol=0.03, atol=0.01)
    assert np.allclose(box.center, [1, 2, 3], atol=0.02)
    assert abs(math.sin(box.yaw - yaw)) < 0.05  # an axis, not a direction


def _upright_reference(points, up, quantile=0.02):
    """upright_box as first written, with np.cov and np.quantile: its bit-for-bit reference."""
    pts = np.asarray(points, dtype=float)
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    e1, e2 = geo.horizontal_axes(u)
    a, b, hgt = pts @ e1, pts @ e2, pts @ u
    vals, vecs = np.linalg.eigh(np.cov(np.stack((a - a.mean(), b - b.mean()))))
    major = vecs[:, int(np.argmax(vals))]
    yaw = float(np.arctan2(major[1], major[0]))
    yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
    c, s = np.cos(yaw), np.sin(yaw)
    along, across = c * a + s * b, -s * a + c * b
    lo = np.quantile(np.stack((along, across, hgt)), quantile, axis=1)
    hi = np.quantile(np.stack((along, across, hgt)), 1.0 - quantile, axis=1)
    mid = (lo + hi) / 2
    a0, b0 = c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]
    return a0 * e1 + b0 * e2 + mid[2] * u, hi - lo, yaw


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(3, 600),
    seed=st.integers(0, 2**32 - 1),
    quantile=st.sampled_from([0.0, 0.02, 0.05, 0.25, 0.5, 0.49999]),
    up=st.sampled_from([(0, 0, 1.0), (0, -1.0, 0), (0.04, -0.02, 0.999), (1.0, 1.0, 0)]),
)
def test_upright_box_is_np_quantile_and_cov_bit_for_bit(n, seed, quantile, up):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * rng.uniform(0.01, 3, 3) + rng.uniform(-5, 5, 3)
    box = geo.upright_box(pts, up, quantile)
    center, size, yaw = _upright_reference(pts, up, quantile)
    assert box.yaw == yaw
    assert box.center.tobytes() == center.tobytes()
    assert box.size.tobytes() == size.tobytes()


boxes3 = st.tuples(st.tuples(*[st.floats(-3, 3)] * 3), st.tuples(*[st.floats(0.0, 2.0)] * 3)).map(
    lambda t: (np.array(t[0]), np.array(t[0]) + np.array(t[1]))
)


@settings(max_examples=200, deadline=None)
@given(a=boxes3, b=boxes3)
def test_box_overlap_properties(a, b):
    iou, cont, gap = geo.box_overlap(*a, *b)
    iou2, cont2, gap2 = geo.box_overlap(*b, *a)
    assert iou == pytest.approx(iou2) and cont == pytest.approx(cont2)
    assert gap == pytest.approx(gap2)
    assert 0 <= iou <= cont <= 1 + 1e-9
    assert not (gap > 0 and cont > 0)  # apart, or touching/overlapping: never both
    assert gap <= np.linalg.norm(((a[0] + a[1]) - (b[0] + b[1])) / 2) + 1e-9


def _book_on_table_frames():
    table = (np.array([-0.8, -0.45, 0.70]), np.array([0.8, 0.45, 0.75]))
    book = (np.array([-0.12, -0.1, 0.75]), np.array([0.12, 0.1, 0.80]))
    frames = []
    for i, ang in enumerate(np.linspace(-0.6, 0.6, 9)):
        eye = [-1.6 * math.cos(ang), -1.6 * math.sin(ang), 1.25]
        T = look_at(eye, [0.0, 0.0, 0.72])
        depth = render(T, [table, book])
        dets = [
            Detection(box_of(T, *table), 60, "dining table", 0.8),
            Detection(box_of(T, *book), 73, "book", 0.6),
        ]
        frames.append((i, Camera(K, W, H, T), depth, dets))
    return frames


def test_book_on_a_table_stays_its_own_object():
    m = ObjectMap(preset("robust"), up=(0.0, 0.0, 1.0))
    for i, c, depth, dets in _book_on_table_frames():
        m.observe(dets, depth, c, frame_index=i, stamp_ns=i * 100_000_000)
    objects = m.snapshot()
    assert sorted(o.class_name for o in objects) == ["book", "dining table"]
    book = next(o for o in objects if o.class_name == "book")
    lo, hi = book.bounds()
    assert np.all(hi - lo < 0.35) and lo[2] > 0.74  # the book's box, not the table's


def test_up_is_found_in_a_y_up_world():
    """The same scene in a z-up and in a y-up world frame: up comes out as +z and as +y."""
    frames = _book_on_table_frames()
    R = np.eye(4)
    R[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # z-up -> y-up
    for rot, want in ((np.eye(4), (0, 0, 1)), (R, (0, 1, 0))):
        poses = [rot @ c.T_world_cam for _, c, _, _ in frames]
        normals = np.concatenate(
            [surface_normals(d, K, T) for (_, _, d, _), T in zip(frames, poses, strict=True)]
        )
        assert estimate_up(poses, normals).vector == want


def test_y_up_world_gives_the_same_top_down_map():
    """The sample bag's frames with the world turned to y-up: after estimating up, the objects'
    top-down footprints equal those of the z-up run (mapped through the turn)."""
    from contextlib import closing

    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import frames_with_detections, opened, settle_up
    from objtrack_cli.plots import top_down

    settings = build_settings()
    R = np.eye(4)
    R[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    runs = []
    for rot in (np.eye(4), R):
        with opened(SAMPLE, settings) as (_, src, dets):
            with closing(
                frames_with_detections(src, dets, __import__("collections").Counter())
            ) as it:
                turned = []
                for f, d in it:
                    f.T_world_cam = rot @ f.T_world_cam
                    turned.append((f, d))
            up, stream = settle_up(settings.params, iter(turned))
            m = ObjectMap(settings.params, dets.class_names, up=up.vector)
            for f, d in stream:
                m.observe(d, f.depth, f.camera, frame_index=f.index, stamp_ns=f.stamp_ns)
        e1, e2, _, _ = top_down(up.vector)
        runs.append((up.vector, {o.id: (o.position @ e1, o.position @ e2) for o in m.snapshot()}))
    (up_a, a), (up_b, b) = runs
    assert up_a == (0, 0, 1) and up_b == (0, 1, 0)
    assert a.keys() == b.keys() and len(a) >= 3
    # z-up plots (x, y); y-up plots (z, x) turned: the same picture up to that fixed turn
    pa = np.array([a[k] for k in sorted(a)])
    pb = np.array([b[k] for k in sorted(b)])
    fit, *_ = np.linalg.lstsq(pa, pb, rcond=None)
    assert np.allclose(pa @ fit, pb, atol=1e-6) and np.allclose(np.abs(np.linalg.det(fit)), 1)


def test_paper_preset_decisions_are_unchanged(tmp_path):
    """The paper's method on the sample bag: decisions.jsonl byte for byte as before 3D boxes
    (sha256 recorded from the commit before they were added)."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    out = tmp_path / "paper"
    res = CliRunner().invoke(
        app, ["run", str(SAMPLE), "-o", str(out), "--preset", "paper", "-q", "--no-plot"]
    )
    assert res.exit_code == 0, res.output
    digest = hashlib.sha256((out / "decisions.jsonl").read_bytes()).hexdigest()
    assert digest == PAPER_DECISIONS_SHA256


PAPER_DECISIONS_SHA256 = "beb99e9430c57a20fa5b8f413587a61ef3789342cdfd44e4e3b9dea42cae023e"


def test_cross3_is_np_cross_bit_for_bit():
    from objtrack_cli.core.geometry import cross3

    rng = np.random.default_rng(3)
    for _ in range(2000):
        a = rng.normal(size=3) * 10 ** rng.uniform(-6, 6, 3)
        b = rng.normal(size=3) * 10 ** rng.uniform(-6, 6, 3)
        assert np.array_equal(cross3(a, b), np.cross(a, b))
