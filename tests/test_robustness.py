"""Bad input: one clear line, a documented exit code, no traceback, no partial output."""

from __future__ import annotations

import contextlib
import json
import os
import shutil

import cv2
import numpy as np
from conftest import FIXTURES, ROOT, fails, need, write_tum_bag
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.errors import ConfigError, DecodeError, DetectorError
from objtrack_cli.io.bagwriter import BagWriter

runner = CliRunner()
SAMPLE = ROOT / "sample_data" / "room_loop"


def test_paths(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    fails(["info", empty], 3, "empty")
    (tmp_path / "d").mkdir()
    fails(["info", tmp_path / "d"], 3, "metadata.yaml")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"hello world, not a bag")
    fails(["run", junk, "-o", tmp_path / "o"], 3, "not a ROS1 bag", out=tmp_path / "o")
    ros2 = write_tum_bag(tmp_path / "looks.bag", "ros2-mcap", limit=2)  # a ROS2 folder named .bag
    res = runner.invoke(app, ["info", str(ros2), "--json"])
    assert res.exit_code == 0 and '"ros2-dir"' in res.output


def test_truncated_mcap_reads_what_is_intact(tmp_path):
    bag = write_tum_bag(tmp_path / "t", "ros2-mcap", limit=10)
    src = next(bag.glob("*.mcap"))
    data = src.read_bytes()
    for cut in (0.5, 0.8):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[: int(len(data) * cut)])
        res = runner.invoke(app, ["info", str(part), "--json"])
        report = json.loads(res.stdout)  # the report comes whether objtrack can use the rest
        assert res.exit_code == report["objtrack"].get("exit_code", 0), res.output
        assert "truncated" in res.output or "damaged" in res.output


def test_missing_streams_name_the_fix(tmp_path):
    need(FIXTURES)
    fails(
        ["run", FIXTURES / "evo" / "tf_example.bag", "-o", tmp_path / "o"],
        4,
        "the bag has no Image or CompressedImage topic",
        out=tmp_path / "o",
    )
    fails(["info", FIXTURES / "spot_ctu" / "qoi_compressed.bag"], 4, "qoi")
    bag = tmp_path / "zero"
    K = np.zeros((3, 3))
    with BagWriter(bag, "ros2-mcap") as w:
        w.add("/cam/image", "sensor_msgs/msg/Image")
        w.add("/cam/depth", "sensor_msgs/msg/Image")
        w.add("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/odom", "nav_msgs/msg/Odometry")
        for i in range(3):
            t = 10**9 + i * 10**8
            w.write("/cam/image", t, w.image(t, "cam", np.zeros((8, 8, 3), np.uint8), "rgb8"))
            w.write("/cam/depth", t, w.image(t, "cam", np.zeros((8, 8), np.uint16), "16UC1"))
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 8, 8))
            w.write("/odom", t, w.odometry(t, "odom", "cam", (0, 0, 0), (0, 0, 0, 1)))
    fails(["info", bag], 4, "--intrinsics")
    res = runner.invoke(app, ["info", str(bag), "--json", "--intrinsics", "5,5,4,4"])
    assert res.exit_code == 0 and '"frames": 3' in res.output


def test_bad_detections_are_counted_not_fatal(tmp_path):
    dets = tmp_path / "d.jsonl"
    stamps = []
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource

    with Bag(SAMPLE) as b:
        stamps = [f.stamp_ns for f in FrameSource(b)][:5]
    lines = [
        f'{{"stamp_ns": {stamps[0]}, "detections": [{{"box": [-50, -50, -10, -10], "class_id": 1, "score": 0.9}}]}}',
        f'{{"stamp_ns": {stamps[1]}, "detections": [{{"box": [10, 10, 5, 5], "class_id": 999, "score": 0.9}}]}}',
        f'{{"stamp_ns": {stamps[2]}, "detections": [{{"box": [10, 10, 50, 50], "class_id": 3, "score": NaN}}]}}',
        "{ this line is broken",
        f'{{"stamp_ns": {stamps[3]}, "detections": [{{"box": [10, 10, 60, 60], "class_id": 56, "score": 0.8}}]}}',
    ]
    dets.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o"
    res = runner.invoke(
        app, ["run", str(SAMPLE), "--detections", str(dets), "-o", str(out), "-q", "--no-plot"]
    )
    assert res.exit_code == 0, res.output
    import json

    run = json.loads((out / "run.json").read_text())
    assert run["detection_problems"]["broken line in detections file"] == 1
    rows = [json.loads(x) for x in (out / "decisions.jsonl").read_text().splitlines()]
    reasons = {r.get("reason") for r in rows if r["action"] == "skipped"}
    assert {"box outside the image", "empty box"} <= reasons


def test_bad_configs_rejected_before_work(tmp_path):
    cfg = tmp_path / "c.toml"
    for text, word in (
        ("alpha = 1.5", "alpha"),
        ("dmin = 4.0", "dmin"),
        ("[map]\nbogus = 1", "bogus"),
        ("k = 'three'", "k"),
        ("not toml = = =", "invalid TOML"),
        ("strict = true", "'strict' is a command-line flag only (--strict)"),
    ):
        cfg.write_text(text + "\n")
        fails(["run", SAMPLE, "-o", tmp_path / "o", "--config", cfg], 2, word, out=tmp_path / "o")
    junk = tmp_path / "m.onnx"
    junk.write_bytes(b"\x00\x01garbage")
    fails(["run", SAMPLE, "-o", tmp_path / "o", "--model", junk], 5, "ONNX", out=tmp_path / "o")
    fails(
        ["run", SAMPLE, "-o", tmp_path / "o", "--preset", "fast"], 2, "preset", out=tmp_path / "o"
    )


# ------------------------------------------------------------------ fuzzing (bounded in CI)
# benchmarks/fuzz_long.py runs these with OBJTRACK_FUZZ_EXAMPLES set much higher.
FUZZ = int(os.environ.get("OBJTRACK_FUZZ_EXAMPLES", "60"))
_IMG = np.random.default_rng(0).integers(0, 255, (24, 32, 3), np.uint8)
VALID = {
    "rgb8; jpeg compressed bgr8": cv2.imencode(".jpg", _IMG)[1].tobytes(),
    "16UC1; png compressed": cv2.imencode(".png", (_IMG[..., 0].astype(np.uint16) * 40))[
        1
    ].tobytes(),
    "png": cv2.imencode(".png", _IMG)[1].tobytes(),
}
# compressedDepth: a 12-byte header (format, quantisation) in front of a PNG
VALID["16UC1; compressedDepth"] = bytes(12) + VALID["16UC1; png compressed"]
VALID["32FC1; compressedDepth png"] = bytes(12) + VALID["16UC1; png compressed"]


@st.composite
def mutated(draw, valid: bytes):
    """A valid image with bytes flipped, cut short, or spliced."""
    data = bytearray(valid)
    for _ in range(draw(st.integers(0, 8))):
        i = draw(st.integers(0, len(data) - 1))
        data[i] = draw(st.integers(0, 255))
    cut = draw(st.integers(0, len(data)))
    return bytes(data[:cut]) + draw(st.binary(max_size=16))


def _decode_all(fmt: str, data: bytes) -> None:
    from types import SimpleNamespace

    from objtrack_cli.io.images import decode_color, decode_depth

    msg = SimpleNamespace(format=fmt, data=np.frombuffer(data, np.uint8))
    for fn in (decode_color, decode_depth):
        with contextlib.suppress(DecodeError):
            fn("sensor_msgs/msg/CompressedImage", msg)


@settings(max_examples=FUZZ, deadline=None)
@given(data=st.binary(max_size=300), fmt=st.sampled_from([*VALID, "qoi; rgb8", "rvl"]))
def test_fuzz_image_decoders_random_bytes(data, fmt):
    _decode_all(fmt, data)


@settings(max_examples=FUZZ, deadline=None)
@given(st.sampled_from(sorted(VALID)).flatmap(lambda f: st.tuples(st.just(f), mutated(VALID[f]))))
def test_fuzz_image_decoders_mutated_images(case):
    _decode_all(*case)


VALID_LINE = (
    '{"stamp_ns": 1000000000, "detections": [{"box": [10, 10, 50, 60], "class_id": 56, '
    '"class": "chair", "score": 0.8}]}'
)
VALID_TOML = '[map]\nalpha = 0.4\nlabel_policy = "vote"\n[streams]\nsync_tolerance_ms = 30\n'


@st.composite
def mutated_text(draw, valid: str):
    chars = list(valid)
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, len(chars) - 1))
        op = draw(st.sampled_from(["set", "drop", "insert"]))
        c = draw(st.characters(codec="utf-8"))
        if op == "set":
            chars[i] = c
        elif op == "drop":
            del chars[i]
        else:
            chars.insert(i, c)
        if not chars:
            break
    return "".join(chars)


@settings(
    max_examples=FUZZ, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=st.one_of(st.text(max_size=200), mutated_text(VALID_LINE), mutated_text(VALID_TOML)))
def test_fuzz_detections_file_and_config(tmp_path_factory, text):
    from objtrack_cli.config import build_settings
    from objtrack_cli.io.recorded import from_jsonl

    d = tmp_path_factory.mktemp("f")
    p = d / "x.jsonl"
    p.write_text(text + "\n" + VALID_LINE + "\n")
    with contextlib.suppress(DetectorError):
        rec = from_jsonl(p)
        rec.for_stamp(1_000_000_000)
    c = d / "x.toml"
    c.write_text(text)
    with contextlib.suppress(ConfigError):
        build_settings(c)
    shutil.rmtree(d)
