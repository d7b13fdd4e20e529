"""Property tests: every parser and decoder over the numeric edge values.

Each test draws numbers from 0, negatives, NaN, +-inf, values at and beyond 2^63 (and the
types that stand where a number belongs: booleans, text, null, lists) and feeds them to one
parser or decoder: it must either give back usable values (finite, in range) or refuse with
objtrack's own error for that input, never anything else (a traceback).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from objtrack_cli.errors import ConfigError, DecodeError, DetectorError, ObjtrackError

EXAMPLES = int(os.environ.get("OBJTRACK_FUZZ_EXAMPLES", "60"))
SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
EDGES = [
    0,
    -1,
    1,
    0.5,
    -0.0,
    1e-300,
    -1e300,
    1e300,
    float("nan"),
    float("inf"),
    float("-inf"),
    2**63 - 1,
    2**63,
    2**64,
    -(2**63) - 1,
    1e19,
    10**30,
]
numbers_ = st.one_of(
    st.sampled_from(EDGES),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
)
anything = st.one_of(numbers_, st.booleans(), st.none(), st.text(max_size=5), st.just([]))


def _toml_value(v) -> str:
    """A value as TOML writes it (TOML has inf and nan, no null: written as a string)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if v is None:
        return '"null"'
    return json.dumps(v)


# ------------------------------------------------------------------ objtrack_cli.numbers
@SETTINGS
@given(value=anything, integer=st.booleans())
def test_number_gives_a_finite_value_or_bad_number(value, integer):
    from objtrack_cli.numbers import INT64_MAX, INT64_MIN, BadNumber, number

    try:
        got = number(value, "x", integer=integer, at_least=-1e6)
    except BadNumber as err:
        assert "x must" in str(err)
        return
    assert math.isfinite(got) and got >= -1e6
    if integer:
        assert isinstance(got, int) and INT64_MIN <= got <= INT64_MAX


# ------------------------------------------------------------------ config: TOML, JSON, flags
NUMERIC_KEYS = [
    "alpha",
    "dmin",
    "dmax",
    "k",
    "gate",
    "iou",
    "min_observations",
    "sync_tolerance_ms",
    "max_pose_gap_ms",
    "pose_slack_ms",
    "match_tolerance_ms",
    "score_threshold",
    "nms_iou",
    "threads",
]


def _usable(s) -> None:
    """Settings that validated: every number finite."""
    for section in (s.params, s.streams, s.detection):
        for k, v in vars(section).items():
            if isinstance(v, float):
                assert math.isfinite(v), k
            if isinstance(v, tuple):
                assert all(math.isfinite(x) for x in v), k


@SETTINGS
@given(key=st.sampled_from(NUMERIC_KEYS), value=anything, fmt=st.sampled_from(["toml", "json"]))
def test_config_files_take_usable_numbers_or_exit_2(tmp_path_factory, key, value, fmt):
    from objtrack_cli.config import build_settings

    d = tmp_path_factory.mktemp("c")
    if fmt == "toml":
        path = d / "c.toml"
        path.write_text(f"{key} = {_toml_value(value)}\n")
    else:
        path = d / "c.json"
        path.write_text(json.dumps({key: value}))  # NaN and Infinity as Python's json writes
    with contextlib.suppress(ConfigError):
        _usable(build_settings(path))


@SETTINGS
@given(key=st.sampled_from(NUMERIC_KEYS), value=numbers_)
def test_flags_take_usable_numbers_or_exit_2(key, value):
    from objtrack_cli.config import build_settings

    with contextlib.suppress(ConfigError):
        _usable(build_settings(**{key: value}))


@SETTINGS
@given(
    values=st.lists(numbers_, min_size=1, max_size=8),
    key=st.sampled_from(["intrinsics", "extrinsic"]),
)
def test_intrinsics_and_extrinsic_flags(values, key):
    from objtrack_cli.config import build_settings

    text = ",".join(repr(v) for v in values)
    try:
        s = build_settings(**{key: text})
    except ConfigError:
        return
    got = getattr(s.streams, key)
    assert all(math.isfinite(v) for v in got)
    if key == "intrinsics":
        assert got[0] > 0 and got[1] > 0
    else:
        assert math.hypot(*got[3:]) > 0


@SETTINGS
@given(a=numbers_, b=numbers_, step=numbers_)
def test_compare_sweeps(a, b, step):
    from objtrack_cli.compare import parse_sweep, sweep_count

    text = f"{a!r}:{b!r}:{step!r}"
    try:
        n = sweep_count(text)
    except ConfigError:
        return
    assert n >= 1
    if n <= 1000:
        values = parse_sweep(text)
        assert len(values) == n and all(math.isfinite(v) for v in values)


# ------------------------------------------------------------------ JSON Lines detections
@SETTINGS
@given(
    stamp=anything,
    box=st.lists(anything, min_size=0, max_size=5),
    score=anything,
    class_id=anything,
)
def test_detections_file_lines(tmp_path_factory, stamp, box, score, class_id):
    from objtrack_cli.io.recorded import from_jsonl
    from objtrack_cli.numbers import stamp as parse_stamp

    d = tmp_path_factory.mktemp("j")
    path = d / "d.jsonl"
    line = {"stamp_ns": stamp, "detections": [{"box": box, "score": score, "class_id": class_id}]}
    good = {"stamp_ns": 5, "detections": []}
    path.write_text(json.dumps(line) + "\n" + json.dumps(good) + "\n")
    rec = from_jsonl(path)  # the good line keeps it from refusing the file
    problems = Counter(rec.problems)
    # a random stamp equal to the good line's is a repeated stamp, said as such (and only then)
    repeated = problems.pop("lines whose stamp_ns an earlier line has (their detections joined)", 0)
    try:
        same = parse_stamp(stamp, text=True) == 5
    except ValueError:  # BadNumber: the line is broken, not indexed
        same = False
    assert repeated == int(same)
    assert sum(problems.values()) <= 1
    for t in (5, stamp if isinstance(stamp, int) and 0 <= stamp < 2**63 else 0):
        for det in rec.for_stamp(t, 0) or []:
            assert all(math.isfinite(v) for v in det.box) and math.isfinite(det.score)
            assert -(2**63) <= det.class_id < 2**63


# ------------------------------------------------------------------ labels, ONNX metadata
@SETTINGS
@given(
    mapping=st.dictionaries(
        st.one_of(numbers_.map(repr), st.text(max_size=4)), anything, max_size=4
    ),
    encoding=st.sampled_from(["utf-8", "utf-8-sig", "utf-16"]),
)
def test_labels_files(tmp_path_factory, mapping, encoding):
    from objtrack_cli.io.labels import read_labels

    path = tmp_path_factory.mktemp("l") / "labels.json"
    path.write_bytes(json.dumps(mapping).encode(encoding))
    try:
        names = read_labels(path)
    except ConfigError:
        return
    assert names and all(isinstance(n, str) and n for n in names) and len(names) <= 1 << 20


@settings(max_examples=min(EXAMPLES, 20), deadline=None)
@given(
    names=st.one_of(anything.map(repr), st.dictionaries(numbers_, anything, max_size=3).map(repr))
)
def test_onnx_metadata_names(tmp_path_factory, names):
    """A real ONNX model whose metadata `names` holds the drawn value."""
    pytest.importorskip("onnx")
    from test_detectors import _const_model

    from objtrack_cli.io.detectors import load_detector

    out = np.zeros((1, 4 + 3, 8400), np.float32)
    path = _const_model(
        tmp_path_factory.mktemp("m") / "u.onnx", {"output0": out}, [1, 3, 64, 64], {"names": names}
    )
    try:
        det = load_detector(path)
    except DetectorError as err:
        assert "names" in str(err) or "layout" in str(err)
        return
    assert det.class_names and all(isinstance(n, str) for n in det.class_names)


# ------------------------------------------------------------------ ground truth
@SETTINGS
@given(centre=st.lists(anything, max_size=4), extent=st.lists(anything, max_size=4), oid=anything)
def test_ground_truth_files(tmp_path_factory, centre, extent, oid):
    from objtrack_cli.evaluation import load_gt

    path = tmp_path_factory.mktemp("g") / "gt.json"
    obj = {"id": oid, "class": "chair", "centroid": centre, "extent": extent}
    path.write_text(json.dumps({"objects": [obj]}))
    try:
        (gt,) = load_gt(path)
    except ConfigError:
        return
    assert np.isfinite(gt.aabb).all() and (gt.aabb[1] >= gt.aabb[0]).all()


# ------------------------------------------------------------------ image decoders
@SETTINGS
@given(
    width=numbers_.filter(lambda v: not isinstance(v, float)).map(
        lambda v: max(min(v, 2**40), -(2**40))
    ),
    height=st.sampled_from([0, 1, 2, 3, -1, 2**31, 2**40]),
    step=st.sampled_from([0, 1, 2, 3, 6, 2**31, 2**62]),
    size=st.sampled_from([0, 2, 3, 6, 12, 36]),
    encoding=st.sampled_from(
        ["rgb8", "bgra8", "rgb16", "mono8", "16UC1", "32FC1", "yuv422", "bayer_rggb8"]
    ),
)
def test_raw_image_decoders(width, height, step, size, encoding):
    """width/height/step as a damaged or hostile message may carry them, against payloads of
    0 to 36 bytes: a picture that fits, or DecodeError."""
    from objtrack_cli.io.images import decode_color, decode_depth

    msg = SimpleNamespace(
        width=width,
        height=height,
        step=step,
        encoding=encoding,
        is_bigendian=0,
        data=np.zeros(size, np.uint8),
    )
    for fn in (decode_color, decode_depth):
        try:
            img = fn("sensor_msgs/msg/Image", msg)
        except DecodeError:
            continue
        assert img.shape[:2] == (height, width) and img.size


@SETTINGS
@given(data=st.binary(max_size=40), quant=st.tuples(numbers_, numbers_))
def test_compressed_depth_header(data, quant):
    """compressedDepth's 12-byte header with any quantisation values, before any bytes."""
    import cv2

    from objtrack_cli.io.images import decode_depth

    png = cv2.imencode(".png", np.full((4, 4), 1000, np.uint16))[1].tobytes()
    a, b = (
        float(v) if isinstance(v, (int, float)) and abs(float(v)) < 1e38 else 0.0 for v in quant
    )
    for payload in (data, struct.pack("<iff", 0, a, b) + png):
        msg = SimpleNamespace(
            format="32FC1; compressedDepth png", data=np.frombuffer(payload, np.uint8)
        )
        try:
            out = decode_depth("sensor_msgs/msg/CompressedImage", msg)
        except DecodeError:
            continue
        assert out.dtype == np.float32 and (np.isnan(out) | (out > 0)).all()


# ------------------------------------------------------------------ bag payloads and CameraInfo
SAMPLE = ROOT / "sample_data" / "room_loop"


@pytest.fixture(scope="module")
def sample_bag():
    from objtrack_cli.io.bags import Bag

    with Bag(SAMPLE) as bag:
        yield bag


@SETTINGS
@given(payload=st.binary(max_size=16))
def test_short_payloads_of_every_topic(sample_bag, payload):
    """Zero-length, 2-byte and other short payloads of each message type the bag holds."""
    for topic in sample_bag.topics:
        if sample_bag.topics[topic].decodable:
            with contextlib.suppress(DecodeError):
                sample_bag.decode(topic, payload)
        stamp = sample_bag.header_stamp(topic, payload)
        assert stamp is None or isinstance(stamp, int)


@settings(
    max_examples=min(EXAMPLES, 25),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    fx=numbers_,
    size=st.sampled_from([(0, 0), (64, 48), (32, 24), (64, 0), (2**31 - 1, 48)]),
    d=st.lists(numbers_, min_size=0, max_size=6),
    model=st.sampled_from(["plumb_bob", "equidistant", "rational_polynomial", "", "weird"]),
)
# found in a CI run: a positive focal length OpenCV calls singular when undistorting
@example(fx=8.3e-185, size=(0, 0), d=[0, 0, 0, -1], model="plumb_bob")
def test_camera_info_values(tmp_path_factory, fx, size, d, model):
    """CameraInfo with any focal length, size and distortion in a real bag: frames with a
    usable K, or a StreamError that says what to pass."""
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.bagwriter import BagWriter
    from objtrack_cli.io.frames import FrameSource

    fx = float(fx) if isinstance(fx, (int, float)) and abs(float(fx)) < 1e300 else float("nan")
    path = tmp_path_factory.mktemp("ci") / "bag"
    K = np.array([[fx, 0, 32], [0, fx, 24], [0, 0, 1.0]])
    dist = np.array(
        [float(v) if isinstance(v, (int, float)) and abs(float(v)) < 1e300 else 0.0 for v in d]
    )
    with BagWriter(path, "ros2-mcap") as w:
        for topic, msgtype in (
            ("/cam/image", "sensor_msgs/msg/Image"),
            ("/cam/depth", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/odom", "nav_msgs/msg/Odometry"),
        ):
            w.add(topic, msgtype)
        for i in range(3):
            t = 10**9 + i * 10**8
            w.write("/cam/image", t, w.image(t, "cam", np.zeros((48, 64, 3), np.uint8), "rgb8"))
            w.write("/cam/depth", t, w.image(t, "cam", np.full((48, 64), 1000, np.uint16), "16UC1"))
            info = w.camera_info(t, "cam", K, *size)
            info.d, info.distortion_model = dist, model
            w.write("/cam/camera_info", t, info)
            w.write("/odom", t, w.odometry(t, "odom", "cam", (0, 0, 0), (0, 0, 0, 1)))
    with Bag(path) as bag:
        try:
            src = FrameSource(bag)
        except ObjtrackError as err:
            assert err.exit_code in (2, 4) and "\n" not in str(err)
            return
        for frame in src:
            assert np.isfinite(frame.K).all() and frame.K[0, 0] > 0
            assert frame.depth.shape == (48, 64)
            frame.undistorted([])


@settings(
    max_examples=min(EXAMPLES, 25),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(log_time=st.sampled_from([0, 1, 2**63 - 1, 2**63, 2**64 - 1]), chunked=st.booleans())
def test_mcap_log_times(tmp_path_factory, log_time, chunked):
    """An MCAP message at any uint64 log time: read, or skipped and said when beyond 2^63 ns."""
    from mcap.writer import Writer

    from objtrack_cli.io.bags import Bag

    path = tmp_path_factory.mktemp("t") / "t.mcap"
    with path.open("wb") as f:
        w = Writer(f, chunk_size=1 << 20 if chunked else 1, use_chunking=chunked)
        w.start()
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/s", "cdr", sid)
        w.add_message(
            cid,
            log_time=log_time,
            data=b"\x00\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00",
            publish_time=0,
        )
        w.finish()
    with Bag(path) as bag:
        got = list(bag.messages(["/s"]))
        assert [m.log_ns for m in got] == ([log_time] if log_time < 2**63 else [])
        if log_time >= 2**63:
            assert any("2^63" in w for w in bag.warnings)
