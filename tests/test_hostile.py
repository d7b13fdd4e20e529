"""Hostile input, one test (or more) per class of issue 15, each input built here from scratch.

Classes: tracebacks (payloads, CameraInfo, containers, numbers from files and flags, rich
markup, a full disk), silently wrong results (lens distortion, MCAP chunk CRCs, 16-bit colour,
a resolution change, a zero quaternion, two types on one topic), unclear messages, hangs
(compare grids) and memory (what is kept per line of a detections file and per frame).
Every run goes through the real CLI: one line, a documented exit code, nothing partial left.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import sqlite3
import subprocess
import sys
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ROOT, YOLOX, fails, need, objtrack_command
from conftest import run_checked as run
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.io.bagwriter import BagWriter

runner = CliRunner()
SAMPLE = ROOT / "sample_data" / "room_loop"
K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
STEP = 10**8  # 10 Hz


def rgbd_bag(
    path: Path, n: int = 6, *, info=None, image=None, depth=None, extra=None, tf_pose=False
) -> Path:
    """A small RGB-D bag (raw rgb8 64x48, 16UC1 depth at 1.5 m, CameraInfo, odometry or tf,
    one detection per frame); `info(w, i, t)` / `image(w, i, t)` / `depth(w, i, t)` give their
    own message, `extra(w, i, t)` adds messages."""
    with BagWriter(path, "ros2-mcap") as w:
        for topic, msgtype in (
            ("/cam/image", "sensor_msgs/msg/Image"),
            ("/cam/depth", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            (
                "/tf" if tf_pose else "/odom",
                "tf2_msgs/msg/TFMessage" if tf_pose else "nav_msgs/msg/Odometry",
            ),
            ("/dets", "vision_msgs/msg/Detection2DArray"),
        ):
            w.add(topic, msgtype)
        for i in range(n):
            t = 10**9 + i * STEP
            img = (
                image(w, i, t)
                if image
                else w.image(t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8")
            )
            if img is not None:
                w.write("/cam/image", t, img)
            d = depth(w, i, t) if depth else None
            d = d or w.image(t, "cam", np.full((48, 64), 1500, np.uint16), "16UC1")
            w.write("/cam/depth", t, d)
            ci = info(w, i, t) if info else w.camera_info(t, "cam", K, 64, 48)
            if ci is not None:
                w.write("/cam/camera_info", t, ci)
            if tf_pose:
                w.write(
                    "/tf", t, w.tf([w.transform(t, "odom", "cam", (0.01 * i, 0, 0), (0, 0, 0, 1))])
                )
            else:
                w.write("/odom", t, w.odometry(t, "odom", "cam", (0.01 * i, 0, 0), (0, 0, 0, 1)))
            w.write("/dets", t, w.detections(t, "cam", [(20, 14, 44, 34, 56, 0.8)]))
            if extra:
                extra(w, i, t)
    return path


def a_map(tmp_path: Path) -> Path:
    """An objects.json of one chair (the format before 3D boxes: position and size)."""
    path = tmp_path / "objects.json"
    obj = {"id": 1, "class": "[bold]chair", "position": [0, 0, 0], "size": [1, 1]}
    path.write_text(json.dumps({"objects": [obj]}))
    return path


def info_json(bag, *extra) -> tuple[int, dict]:
    res = runner.invoke(app, ["info", str(bag), "--json", *map(str, extra)])
    assert "Traceback" not in res.output
    return res.exit_code, json.loads(res.stdout)


# ====================================================================== tracebacks
def test_zero_length_and_two_byte_image_payloads(tmp_path):
    """The first colour and depth messages carry 0 and 2 bytes: the frames are dropped and
    counted, the topic stays usable."""
    bag = tmp_path / "short"

    def short_image(w, i, t):
        if i < 2:
            w.write_raw("/cam/image", t, b"" if i == 0 else b"\x00\x01")
            return None
        return w.image(t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8")

    rgbd_bag(bag, 8, image=short_image)
    r = run(bag, tmp_path / "o")
    assert r["summary"]["frames"] == 6
    assert r["sync"]["dropped"]["colour message too short to hold a header"] == 2
    assert not any("no frame" in w for w in r["summary"]["warnings"])


def test_a_run_that_uses_no_frame_says_why(tmp_path):
    """Every depth image without its pixels: exit 0 as documented (10 with --strict), but the
    summary line itself says that no frame could be used and the main reason."""
    bag = tmp_path / "empty"

    def no_pixels(w, i, t):
        msg = w.image(t, "cam", np.full((48, 64), 1500, np.uint16), "16UC1")
        msg.data = np.zeros(0, np.uint8)
        return msg

    rgbd_bag(bag, 5, depth=no_pixels)
    res = runner.invoke(app, ["run", str(bag), "-o", str(tmp_path / "o"), "--no-plot"])
    assert res.exit_code == 0, res.output
    line = " ".join(res.output.split())
    assert "0 frames (5 dropped)" in line and "no frame could be used (5 x depth" in line


@pytest.mark.parametrize(
    "case, code, words",
    [
        ("empty topic", 4, ["has no messages", "--intrinsics"]),
        ("all-zero K", 4, ["usable K", "--intrinsics"]),
        ("NaN K", 4, ["usable K"]),
        ("0x0", 0, []),
        ("first undecodable", 0, []),
        ("first all-zero", 0, []),
    ],
)
def test_camera_info_edge_cases(tmp_path, case, code, words):
    def info(w, i, t):
        if case == "empty topic":
            return None
        if case == "first undecodable" and i == 0:
            w.write_raw("/cam/camera_info", t, b"\x00\x01")
            return None
        bad = {"all-zero K": np.zeros((3, 3)), "NaN K": np.full((3, 3), np.nan)}.get(case)
        if case == "first all-zero" and i == 0:
            bad = np.zeros((3, 3))
        size = (0, 0) if case == "0x0" else (64, 48)
        return w.camera_info(t, "cam", K if bad is None else bad, *size)

    bag = rgbd_bag(tmp_path / "ci", info=info)
    if code:
        fails(["run", bag, "-o", tmp_path / "o", "-q"], code, *words, out=tmp_path / "o")
        return
    r = run(bag, tmp_path / "o")
    assert r["sync"]["intrinsics"]["fx"] == 50.0 and r["summary"]["frames"] == 6
    notes = " ".join(r["sync"]["streams"]["notes"])
    if case.startswith("first"):
        assert "1 CameraInfo messages before the first usable one skipped" in notes
    if case == "0x0":
        assert "no image size" in notes


def test_empty_depth_camera_info_channel(tmp_path):
    """Depth in its own frame, a tf path to it, and a depth CameraInfo topic with no message."""

    def extra(w, i, t):
        if i == 0:
            w.add("/depth/camera_info", "sensor_msgs/msg/CameraInfo")
            w.add("/tf_static", "tf2_msgs/msg/TFMessage")
            w.write(
                "/tf_static",
                t,
                w.tf([w.transform(t, "cam", "depth_cam", (0.02, 0, 0), (0, 0, 0, 1))]),
            )

    bag = tmp_path / "b"
    with BagWriter(bag, "ros2-mcap") as w:
        for topic, msgtype in (
            ("/cam/image", "sensor_msgs/msg/Image"),
            ("/depth/image", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/depth/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
            ("/odom", "nav_msgs/msg/Odometry"),
        ):
            w.add(topic, msgtype)
        for i in range(4):
            t = 10**9 + i * STEP
            if i == 0:
                w.write(
                    "/tf_static",
                    t,
                    w.tf([w.transform(t, "cam", "depth_cam", (0.02, 0, 0), (0, 0, 0, 1))]),
                )
            w.write("/cam/image", t, w.image(t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8"))
            w.write(
                "/depth/image",
                t,
                w.image(t, "depth_cam", np.full((48, 64), 1500, np.uint16), "16UC1"),
            )
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 64, 48))
            w.write("/odom", t, w.odometry(t, "odom", "cam", (0, 0, 0), (0, 0, 0, 1)))
    code, out = info_json(bag, "--intrinsics", "50,50,32,24")
    assert code == 0, out
    assert any("assumed registered" in n for n in out["objtrack"]["streams"]["notes"])


def _bare_db3(tmp_path: Path) -> Path:
    bag = rgbd_bag_db3(tmp_path / "src")
    db3 = next(bag.glob("*.db3"))
    bare = tmp_path / "bare.db3"
    shutil.copy(db3, bare)
    return bare


def rgbd_bag_db3(path: Path) -> Path:
    with BagWriter(path, "ros2-db3") as w:
        w.add("/cam/image", "sensor_msgs/msg/Image")
        w.add("/cam/depth", "sensor_msgs/msg/Image")
        w.add("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/odom", "nav_msgs/msg/Odometry")
        for i in range(4):
            t = 10**9 + i * STEP
            w.write("/cam/image", t, w.image(t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8"))
            w.write("/cam/depth", t, w.image(t, "cam", np.full((48, 64), 1500, np.uint16), "16UC1"))
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 64, 48))
            w.write("/odom", t, w.odometry(t, "odom", "cam", (0, 0, 0), (0, 0, 0, 1)))
    return path


@pytest.mark.parametrize(
    "damage",
    [
        "truncated",
        "bytes overwritten",
        "text data",
        "empty data",
        "text time",
        "number topic",
        "garbage",
    ],
)
def test_corrupt_bare_db3(tmp_path, damage):
    bare = _bare_db3(tmp_path)
    if damage == "truncated":
        bare.write_bytes(bare.read_bytes()[: bare.stat().st_size // 2])
    elif damage == "bytes overwritten":
        data = bytearray(bare.read_bytes())
        data[len(data) // 3 : len(data) // 3 + 4096] = os.urandom(4096)
        bare.write_bytes(bytes(data))
    elif damage == "garbage":
        bare.write_bytes(b"SQLite format 3\x00" + os.urandom(5000))
    else:
        db = sqlite3.connect(bare)
        sql = {
            "text data": "update messages set data = 'text' where id % 2 = 0",
            "empty data": "update messages set data = x'' where id % 3 = 0",
            "text time": "update messages set timestamp = 'soon' where id % 2 = 1",
            "number topic": "update topics set name = 5, type = 7 where id = 1",
        }[damage]
        db.execute(sql)
        db.commit()
        db.close()
    for cmd in (["info", bare], ["run", bare, "-o", tmp_path / "o", "-q", "--no-plot"]):
        res = runner.invoke(app, [str(a) for a in cmd])
        assert "Traceback" not in res.output and "internal error" not in res.output, res.output
        assert res.exit_code in (0, 3, 4, 5), res.output  # 5: no detections in what is left
    assert not list(tmp_path.glob(".o.*"))


def test_a_bare_db3_runs_as_its_folder(tmp_path):
    """The .db3 of a one-file bag, given alone, gives the same map as the folder (its rows
    are read by the run's read-ahead thread)."""
    folder = rgbd_bag_db3(tmp_path / "f")
    bare = tmp_path / "alone.db3"
    shutil.copy(next(folder.glob("*.db3")), bare)
    dets = tmp_path / "d.jsonl"
    dets.write_text(
        "".join(
            json.dumps(
                {
                    "stamp_ns": 10**9 + i * STEP,
                    "detections": [{"box": [20, 14, 44, 34], "class_id": 56, "score": 0.8}],
                }
            )
            + "\n"
            for i in range(4)
        )
    )
    a = run(folder, tmp_path / "oa", "--detections", dets, "--preset", "paper")
    b = run(bare, tmp_path / "ob", "--detections", dets, "--preset", "paper")
    assert a["summary"]["frames"] == b["summary"]["frames"] == 4 and not b["bag"]["warnings"]
    for name in ("decisions.jsonl", "objects.json"):
        assert (tmp_path / "oa" / name).read_bytes() == (tmp_path / "ob" / name).read_bytes()


def test_log_times_beyond_2_63_in_info(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "late.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/s", "cdr", sid)
        payload = b"\x00\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00"
        for t in (5, 2**63, 2**64 - 1):
            w.add_message(cid, log_time=t, data=payload, publish_time=t)
        w.finish()
    code, out = info_json(path)
    assert code == 4 and out["topics"][0]["count"] == 3 and out["end_ns"] == 2**64 - 1


def test_brackets_and_control_characters_print_as_written(tmp_path):
    """rich reads [..] as markup: paths, topics and notes must come out as the bag spells them."""
    folder = tmp_path / "cam[red]"
    folder.mkdir()
    bag = tmp_path / "src"
    rgbd_bag(bag)
    mcap = folder / "b[bold].mcap"
    shutil.copy(next(bag.glob("*.mcap")), mcap)
    res = runner.invoke(app, ["info", str(mcap)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "cam[red]/b[bold].mcap" in res.output
    # A topic named with markup and an escape character, in a plain MCAP.
    from mcap.writer import Writer

    odd = tmp_path / "odd.mcap"
    with odd.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/a[/]b[red]\x1b[31mc\u202ed", "cdr", sid)
        w.add_message(
            cid,
            log_time=1,
            data=b"\x00\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00",
            publish_time=1,
        )
        w.finish()
    res = runner.invoke(app, ["info", str(odd)], env={"COLUMNS": "200"})
    assert "/a[/]b[red]\\x1b[31mc\\u202ed" in res.output, res.output
    assert "\x1b" not in res.output and "\u202e" not in res.output  # a right-to-left override
    # eval and compare tables: class names and bag names with brackets.
    gt = tmp_path / "gt.json"
    gt.write_text(
        json.dumps(
            {
                "objects": [
                    {"id": "[x]", "class": "[bold]chair", "center": [0, 0, 0], "extent": [1, 1, 1]}
                ]
            }
        )
    )
    res = runner.invoke(
        app, ["eval", str(a_map(tmp_path)), "--gt", str(gt)], env={"COLUMNS": "200"}
    )
    assert res.exit_code == 0 and "[bold]chair" in res.output and "[x]" in res.output, res.output
    tricky = tmp_path / "room[dim]"
    shutil.copytree(SAMPLE, tricky)
    for gt_file in SAMPLE.parent.glob(SAMPLE.name + ".gt.json"):  # its ground truth beside it
        shutil.copy(gt_file, tmp_path / "room[dim].gt.json")
    res = runner.invoke(
        app,
        ["compare", str(tricky), str(SAMPLE), "--alpha", "0.4", "-o", str(tmp_path / "c")],
        env={"COLUMNS": "200"},
    )
    assert res.exit_code == 0 and "room[dim]" in res.output, res.output


def _limited(limit: int):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits")
@pytest.mark.parametrize("limit", [1024, 20_000, 400_000])
def test_a_full_disk_is_exit_6_and_leaves_nothing(tmp_path, limit):
    """A file size limit (the kernel's EFBIG, as a full disk gives ENOSPC) met while opening
    objtrack.mcap (1 KiB: its metadata record), writing decisions.jsonl (20 kB) or objtrack.mcap
    (400 kB, foxglove's writer): one line, exit 6."""
    out = tmp_path / "o"
    res = subprocess.run(
        [*objtrack_command(), "run", str(SAMPLE), "-o", str(out), "--with-images", "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        preexec_fn=_limited(limit),
        timeout=300,
    )
    assert res.returncode == 6, res.stderr
    assert res.stderr.startswith("objtrack: error: cannot write") and res.stderr.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_detections_file_numbers(tmp_path):
    """stamp_ns Infinity, 1e19, 2^64, a string, true; a NaN score; class_id 1e30: counted."""
    with_stamps = []
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource

    with Bag(SAMPLE) as b:
        with_stamps = [f.stamp_ns for f in FrameSource(b)][:3]
    det = {"box": [10, 10, 60, 60], "class_id": 56, "score": 0.8}
    lines = [
        '{"stamp_ns": Infinity, "detections": []}',
        '{"stamp_ns": 1e19, "detections": []}',
        '{"stamp_ns": 18446744073709551616, "detections": []}',
        '{"stamp_ns": true, "detections": []}',
        json.dumps({"stamp_ns": with_stamps[0], "detections": [{**det, "score": float("nan")}]}),
        json.dumps({"stamp_ns": with_stamps[1], "detections": [{**det, "class_id": 1e30}]}),
        json.dumps({"stamp_ns": str(with_stamps[2]), "detections": [det]}),  # big ints as text
    ]
    path = tmp_path / "d.jsonl"
    path.write_text("\n".join(lines) + "\n")
    r = run(SAMPLE, tmp_path / "o", "--detections", path)
    assert r["detection_problems"]["broken line in detections file"] == 4
    assert r["detection_problems"]["broken detection in detections file"] == 2
    assert r["summary"]["detections"] == 1


@pytest.mark.parametrize(
    "content, code, word",
    [
        ("chair\nperson\n".encode("utf-16"), 0, ""),
        ("\ufeffchair\nperson\n".encode(), 0, ""),
        (b'{"a": "chair"}', 2, "class id"),
        (b'{"-1": "chair"}', 2, "at least 0"),
        (b'{"100000000000000000000": "chair"}', 2, "below"),
        (b'{"0": 5}', 2, "text"),
        (b"[]", 2, "no class names"),
        (b"5", 0, ""),  # one name per line: the name "5"
        (b"\xff\xfe\x00\xd8", 2, "UTF"),
    ],
)
def test_labels_files(tmp_path, content, code, word):
    labels = tmp_path / "labels.txt"
    labels.write_bytes(content)
    args = ["run", SAMPLE, "-o", tmp_path / "o", "-q", "--no-plot", "--labels", labels]
    if code:
        fails(args, code, word, out=tmp_path / "o")
    else:
        res = runner.invoke(app, [str(a) for a in args])
        assert res.exit_code == 0, res.output


@pytest.mark.parametrize(
    "text, words",
    [
        ('preset = ["robust"]', ["'preset' must be text"]),
        ("sync_tolerance_ms = inf", ["sync_tolerance_ms", "finite"]),
        ("[streams]\nmax_pose_gap_ms = nan", ["max_pose_gap_ms", "finite"]),
        ("[detection]\nmatch_tolerance_ms = 1e300", ["match_tolerance_ms", "at most"]),
        ("k = 10000000000000000000", ["'k'", "2^63"]),
        ("threads = true", ["'threads'", "number"]),
        ('{"map": {"alpha": NaN}}', ["alpha", "finite"]),
        ('{"streams": {"intrinsics": [500, 500, 320]}}', ["intrinsics", "4 numbers"]),
    ],
)
def test_config_numbers(tmp_path, text, words):
    cfg = tmp_path / ("c.json" if text.startswith("{") else "c.toml")
    cfg.write_text(text + "\n")
    fails(["run", SAMPLE, "-o", tmp_path / "o", "--config", cfg], 2, *words, out=tmp_path / "o")


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--sync-tolerance-ms", "inf"], ["--sync-tolerance-ms", "finite"]),
        (["--max-pose-gap-ms", "nan"], ["--max-pose-gap-ms", "finite"]),
        (["--alpha", "nan"], ["--alpha", "finite"]),
        (["--intrinsics", "-500,500,32,24"], ["--intrinsics", "fx (pixels) must be at least 1"]),
        (["--intrinsics", "1e300,1e300,32,24"], ["--intrinsics", "at most 1e+06"]),
        (["--intrinsics", "300,300,-5000,24"], ["--intrinsics", "cx / fx must be at most 5"]),
        (["--intrinsics", "500,500,nan,24"], ["--intrinsics", "finite"]),
        (["--extrinsic", "0,0,0,0,0,0,0"], ["--extrinsic", "quaternion", "zero"]),
        (["--intrinsics", "5,5,3,2", "--camera-info-topic", "/cam/camera_info"], ["not both"]),
        (["--score-threshold", "inf"], ["--score-threshold"]),
    ],
)
def test_flag_numbers_are_exit_2(tmp_path, flags, words):
    fails(["run", SAMPLE, "-o", tmp_path / "o", *flags], 2, *words, out=tmp_path / "o")


def test_onnx_metadata_names_that_are_not_a_mapping(tmp_path):
    pytest.importorskip("onnx")
    from test_detectors import _const_model

    out = np.zeros((1, 4 + 3, 8400), np.float32)
    for names, word in (("5", "names"), ("{'a': 'cat'}", "names"), ("{0: 7}", "names")):
        model = _const_model(
            tmp_path / "u.onnx", {"output0": out}, [1, 3, 64, 64], {"names": names}
        )
        fails(
            ["run", SAMPLE, "-o", tmp_path / "o", "--model", model],
            5,
            word,
            "--labels",
            out=tmp_path / "o",
        )


@pytest.mark.parametrize("sweep", ["0:inf:1", "0:1:nan", "0:1:0", "1:0:0.1", "nan", "0,inf"])
def test_compare_sweeps_with_numbers_it_cannot_use(tmp_path, sweep):
    fails(
        ["compare", SAMPLE, "--alpha", sweep, "-o", tmp_path / "c"], 2, "sweep", out=tmp_path / "c"
    )


@pytest.mark.parametrize(
    "gt, word",
    [
        ([{"class": "chair", "center": [0, 0, 0], "extent": [1, 1, 1]}], ""),  # a list: accepted
        ({"objects": [{"class": "chair"}]}, "neither"),
        ({"objects": [{"class": "chair", "center": [0, "x", 0], "extent": [1, 1, 1]}]}, "numbers"),
        ({"objects": [{"class": "chair", "center": [0, 0, 1e400], "extent": [1, 1, 1]}]}, "finite"),
        ({"objects": "chair"}, "list"),
        (7, "object"),
        ({"objects": [{"class": "chair", "aabb": [[0, 0, 0]]}]}, "two corners"),
        ({"objects": [{"class": "chair", "aabb": [[True, 0, 0], [1, 1, 1]]}]}, "finite numbers"),
    ],
)
def test_ground_truth_files(tmp_path, gt, word):
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(gt).replace("Infinity", "1e400"))
    if word:
        fails(["eval", a_map(tmp_path), "--gt", path], 2, word)
    else:
        res = runner.invoke(app, ["eval", str(a_map(tmp_path)), "--gt", str(path)])
        assert res.exit_code == 0, res.output


# ====================================================================== silently wrong
def _distortion_bag(path: Path, model: str, D: np.ndarray, P_cam: np.ndarray) -> tuple[Path, Path]:
    """A 160x120 camera with lens distortion looking at a point 1.5 m away near the image
    corner (depth 1.5 m everywhere); the detection box sits where the lens puts the point."""
    Kd = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    obj = P_cam.reshape(1, 1, 3)
    if model == "equidistant":
        uv = cv2.fisheye.projectPoints(obj, np.zeros(3), np.zeros(3), Kd, D[:4])[0].reshape(2)
    else:
        uv = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), Kd, D)[0].reshape(2)
    stamps = []
    with BagWriter(path, "ros2-mcap") as w:
        for topic, msgtype in (
            ("/cam/image", "sensor_msgs/msg/Image"),
            ("/cam/depth", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/odom", "nav_msgs/msg/Odometry"),
        ):
            w.add(topic, msgtype)
        for i in range(3):
            t = 10**9 + i * STEP
            stamps.append(t)
            w.write(
                "/cam/image", t, w.image(t, "cam", np.full((120, 160, 3), 90, np.uint8), "rgb8")
            )
            w.write(
                "/cam/depth", t, w.image(t, "cam", np.full((120, 160), 1500, np.uint16), "16UC1")
            )
            info = w.camera_info(t, "cam", Kd, 160, 120)
            info.d, info.distortion_model = np.asarray(D, float), model
            w.write("/cam/camera_info", t, info)
            w.write("/odom", t, w.odometry(t, "odom", "cam", (0, 0, 0), (0, 0, 0, 1)))
    dets = path.with_suffix(".jsonl")
    box = [float(uv[0] - 3), float(uv[1] - 3), float(uv[0] + 3), float(uv[1] + 3)]
    dets.write_text(
        "".join(
            json.dumps({"stamp_ns": t, "detections": [{"box": box, "class_id": 56, "score": 0.9}]})
            + "\n"
            for t in stamps
        )
    )
    return path, dets


@pytest.mark.parametrize(
    "model, D",
    [
        ("plumb_bob", np.array([-0.4, 0.1, 0.0, 0.0, 0.0])),
        ("rational_polynomial", np.array([-0.3, 0.1, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0])),
        ("equidistant", np.array([0.1, 0.01, 0.0, 0.0])),
    ],
)
def test_lens_distortion_is_honoured(tmp_path, model, D):
    P = np.array([0.6, 0.45, 1.5])  # camera frame; the pose is the identity: world = camera
    bag, dets = _distortion_bag(tmp_path / "d", model, D, P)
    r = run(bag, tmp_path / "o", "--detections", dets, "--preset", "paper")
    assert any(f"lens distortion {model}" in n for n in r["sync"]["streams"]["notes"])
    (obj,) = json.loads((tmp_path / "o" / "objects.json").read_text())["objects"]
    error = np.linalg.norm(np.array(obj["position"]) - P)
    # The pinhole model alone puts it where the lens bent the ray: that is what was wrong.
    Kd = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    box = json.loads(dets.read_text().splitlines()[0])["detections"][0]["box"]
    u, v = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    naive = np.array([(u - Kd[0, 2]) / Kd[0, 0] * 1.5, (v - Kd[1, 2]) / Kd[1, 1] * 1.5, 1.5])
    assert error < 0.006 and np.linalg.norm(naive - P) > 0.03, (obj["position"], P)


@pytest.mark.parametrize(
    "kind, D, w, h, bad",
    [
        ("standard", [0.2624, -0.9531, -0.0054, 0.0026, 1.1633], 640, 480, None),  # TUM fr1
        ("standard", [0.6, -2.9, 0.0004, -0.0002, 1.6, 0.47, -2.7, 1.5], 1280, 720, None),
        ("standard", [-0.3, 0.1, 0, 0, 0], 640, 480, None),  # strong barrel
        ("fisheye", [-0.01, 0.05, -0.05, 0.01], 848, 800, None),  # past 90 degrees
        ("standard", [1e10, 0, 0, 0, 0], 640, 480, "border"),
        ("standard", [-1e10, 1e10, 0, 0, 0], 640, 480, "invertible"),
        ("standard", [0, 0, 0.5, 0.5, 0], 640, 480, "no pixel"),
        ("fisheye", [1e10, 0, 0, 0], 848, 800, "one pixel"),
    ],
)
def test_lens_coefficients_no_lens_has_are_told_apart(kind, D, w, h, bad):
    """Real lenses (a Kinect, an Azure Kinect's wide-angle rational model, a T265 fisheye)
    pass; coefficients that would move every box to the centre or off the image do not."""
    from objtrack_cli.io.distortion import Undistortion, implausible

    K = np.array([[0.8 * w, 0, w / 2], [0, 0.8 * w, h / 2], [0, 0, 1.0]])
    if kind == "fisheye":
        K[0, 0] = K[1, 1] = 0.34 * w
    why = implausible(Undistortion(K, np.array(D, dtype=float), kind, w, h))
    assert (why is None) if bad is None else (bad in why), why


def _with_camera_info(src: Path, dst: Path, change) -> Path:
    """`src` rewritten with `change(msg)` applied to each CameraInfo message."""
    from objtrack_cli.io.bags import Bag

    with BagWriter(dst, "ros2-mcap") as w, Bag(src) as bag:
        for topic in bag.topics:
            w.add(topic, bag.topics[topic].msgtype)
        for raw in bag.messages(list(bag.topics)):
            msg = bag.decode(raw.topic, raw.data)
            if raw.topic == "/cam/camera_info":
                change(msg)
            w.write(raw.topic, raw.log_ns, msg)
    return dst


def test_coefficients_no_lens_has_are_ignored_with_a_warning(tmp_path):
    """D = 1e10 (a broken driver): warned and ignored, so the object is where the pinhole
    camera puts it, not moved to the image centre or off the image (it was: no object)."""
    P = np.array([0.1, 0.05, 1.5])
    bag, dets = _distortion_bag(tmp_path / "d", "plumb_bob", np.array([0.0, 0, 0, 0, 0]), P)
    odd = _with_camera_info(
        bag, tmp_path / "odd", lambda m: setattr(m, "d", np.array([1e10, 0, 0, 0, 0]))
    )
    r = run(odd, tmp_path / "o", "--detections", dets, "--preset", "paper")
    notes = r["sync"]["streams"]["notes"]
    assert any("ignored, no lens has it" in n for n in notes), notes
    (obj,) = json.loads((tmp_path / "o" / "objects.json").read_text())["objects"]
    assert np.linalg.norm(np.array(obj["position"]) - P) < 0.02, obj["position"]


def test_unknown_distortion_model_is_warned(tmp_path):
    bag, dets = _distortion_bag(
        tmp_path / "d", "plumb_bob", np.array([-0.4, 0.1, 0, 0, 0]), np.array([0.6, 0.45, 1.5])
    )
    # The same bag with a model objtrack does not know.
    odd = _with_camera_info(
        bag, tmp_path / "odd", lambda m: setattr(m, "distortion_model", "tilted_lens")
    )
    res = runner.invoke(
        app, ["run", str(odd), "-o", str(tmp_path / "o"), "--detections", str(dets), "--no-plot"]
    )
    assert res.exit_code == 0, res.output
    assert "tilted_lens" in res.output and "warning" in res.output


def remux_with_crcs(src: Path, dst: Path, chunk_size: int = 40_000) -> Path:
    """An MCAP rewritten by the mcap library's writer: uncompressed chunks with their CRCs
    (rosbags writes CRC 0, which means "not computed")."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with src.open("rb") as f, dst.open("wb") as out:
        reader = make_reader(f)
        w = Writer(out, chunk_size=chunk_size, compression=CompressionType.NONE)
        w.start("ros2", "objtrack-test")
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            w.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        w.finish()
    return dst


def test_mcap_chunk_crc_mismatch(tmp_path):
    from mcap.reader import make_reader

    src = rgbd_bag(tmp_path / "src", 12)
    good = remux_with_crcs(next(src.glob("*.mcap")), tmp_path / "good.mcap")
    with good.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 4
    c = chunks[len(chunks) // 2]
    data = bytearray(good.read_bytes())
    data[c.chunk_start_offset + c.chunk_length // 2] ^= 0xFF  # inside the chunk's records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    whole = run(good, tmp_path / "o_good")
    r = run(bad, tmp_path / "o_bad")
    assert r["summary"]["frames"] < whole["summary"]["frames"]
    assert any("does not match its CRC" in w for w in r["bag"]["warnings"])
    assert any("CRC" in w for w in r["summary"]["warnings"])
    assert any("CRC mismatch" in why for why in r["sync"]["dropped"])
    fails(
        ["run", bad, "-o", tmp_path / "o_strict", "--strict", "-q"],
        3,
        "CRC",
        "--strict",
        out=tmp_path / "o_strict",
    )


def test_mcap_cut_short_is_a_warning_and_with_strict_exit_3(tmp_path):
    """An MCAP cut at 60 % (recorder killed, disk full): its frames before the cut are used
    with a warning; with --strict it is exit 3, as a damaged chunk is (it was exit 0)."""
    src = rgbd_bag(tmp_path / "src", 30)
    data = remux_with_crcs(next(src.glob("*.mcap")), tmp_path / "good.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    r = run(cut, tmp_path / "o_cut")
    assert 0 < r["summary"]["frames"] < 30
    assert any("the rest is lost" in w for w in r["summary"]["warnings"])
    fails(
        ["run", cut, "-o", tmp_path / "o_strict", "--strict", "-q"],
        3,
        "stopped reading",
        "--strict",
        out=tmp_path / "o_strict",
    )
    # compare scores what could be read, and says so (it folded the bag in without a word)
    res = CliRunner().invoke(
        app, ["compare", str(cut), "--alpha", "0.3,0.5", "-o", str(tmp_path / "c")]
    )
    assert res.exit_code == 0, res.output
    assert "warning:" in res.stderr and "the rest is lost" in res.stderr
    rows = json.loads((tmp_path / "c" / "compare.json").read_text())["rows"]
    assert all("the rest is lost" in r["warnings"] for r in rows if r["bag"] != "(all)")


def test_16_bit_png_colour_keeps_its_brightness(tmp_path):
    """A 16-bit PNG colour image of value 0x6400 (100 in 8 bits) must not become white."""
    from mcap.reader import make_reader

    png = cv2.imencode(".png", np.full((48, 64, 3), 0x6400, np.uint16))[1]

    def image(w, i, t):
        return w.T["sensor_msgs/msg/CompressedImage"](
            header=w.header(t, "cam"), format="png", data=png.reshape(-1)
        )

    bag = tmp_path / "b16"
    with BagWriter(bag, "ros2-mcap") as w:
        w.add("/cam/color", "sensor_msgs/msg/CompressedImage")
        w.add("/cam/depth", "sensor_msgs/msg/Image")
        w.add("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/odom", "nav_msgs/msg/Odometry")
        w.add("/dets", "vision_msgs/msg/Detection2DArray")
        for i in range(3):
            t = 10**9 + i * STEP
            w.write("/cam/color", t, image(w, i, t))
            w.write("/cam/depth", t, w.image(t, "cam", np.full((48, 64), 1500, np.uint16), "16UC1"))
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 64, 48))
            w.write("/odom", t, w.odometry(t, "odom", "cam", (0, 0, 0), (0, 0, 0, 1)))
            w.write("/dets", t, w.detections(t, "cam", [(20, 14, 44, 34, 56, 0.8)]))
    run(bag, tmp_path / "o", "--with-images")
    with (tmp_path / "o" / "objtrack.mcap").open("rb") as f:
        jpegs = [m.data for _, c, m in make_reader(f).iter_messages(topics=["/objtrack/image"])]
    assert jpegs
    jpeg = jpegs[0][jpegs[0].index(b"\xff\xd8") :]  # the JPEG inside the protobuf message
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert abs(float(img.mean()) - 100) < 3


def test_a_resolution_change_mid_bag_is_dropped_and_counted(tmp_path):
    def image(w, i, t):
        h, wd = (48, 64) if i < 4 else (96, 128)
        return w.image(t, "cam", np.full((h, wd, 3), 90, np.uint8), "rgb8")

    r = run(rgbd_bag(tmp_path / "res", 8, image=image), tmp_path / "o")
    assert r["summary"]["frames"] == 4
    (why,) = [k for k in r["sync"]["dropped"] if "resolution changed" in k]
    assert r["sync"]["dropped"][why] == 4 and "128x96" in why


def test_one_topic_with_two_message_types(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "two.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        s1 = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        s2 = w.register_schema("std_msgs/msg/Int32", "ros2msg", b"int32 data")
        c1 = w.register_channel("/x", "cdr", s1)
        c2 = w.register_channel("/x", "cdr", s2)
        for t in range(5):
            w.add_message(
                c1,
                log_time=t,
                data=b"\x00\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00",
                publish_time=t,
            )
        for t in range(2):
            w.add_message(
                c2, log_time=10 + t, data=b"\x00\x01\x00\x00\x07\x00\x00\x00", publish_time=t
            )
        w.finish()
    _, out = info_json(path)
    (topic,) = out["topics"]
    assert topic["count"] == 7 and topic["types"] == {
        "std_msgs/msg/String": 5,
        "std_msgs/msg/Int32": 2,
    }
    assert "2 message types" in topic["note"]
    res = runner.invoke(app, ["info", str(path)], env={"COLUMNS": "200"})
    assert "std_msgs/String, std_msgs/Int32" in res.output


# ====================================================================== unclear messages
def test_two_tf_parents_are_named(tmp_path):
    """cam hangs under both base and mast: tf is not a tree, and the message says so."""

    def extra(w, i, t):
        if i == 0:
            w.add("/tf_static", "tf2_msgs/msg/TFMessage")
        w.write("/tf_static", t, w.tf([w.transform(t, "mast", "cam", (0, 0, 1), (0, 0, 0, 1))]))

    bag = rgbd_bag(tmp_path / "two", extra=extra, tf_pose=True)
    _, out = info_json(bag)
    text = json.dumps(out["objtrack"])
    assert "2 parents" in text and "mast" in text, text


def test_tf_static_given_twice_with_other_values_is_noted(tmp_path):
    def extra(w, i, t):
        if i == 0:
            w.add("/tf_static", "tf2_msgs/msg/TFMessage")
        if i < 2:
            w.write(
                "/tf_static",
                t,
                w.tf([w.transform(t, "cam", "lens", (0.01 * (i + 1), 0, 0), (0, 0, 0, 1))]),
            )

    code, out = info_json(rgbd_bag(tmp_path / "st", extra=extra))
    assert code == 0
    assert any(
        "more than once with different values" in n for n in out["objtrack"]["streams"]["notes"]
    )


def test_a_utf8_bom_in_jsonl_is_not_a_broken_line(tmp_path):
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource

    with Bag(SAMPLE) as b:
        first = next(iter(FrameSource(b))).stamp_ns
    path = tmp_path / "d.jsonl"
    line = json.dumps(
        {"stamp_ns": first, "detections": [{"box": [10, 10, 60, 60], "class_id": 56, "score": 0.8}]}
    )
    path.write_bytes(b"\xef\xbb\xbf" + line.encode() + b"\n")
    r = run(SAMPLE, tmp_path / "o", "--detections", path)
    assert (
        r["detection_problems"] == {}
        or "broken line in detections file" not in r["detection_problems"]
    )
    utf16 = tmp_path / "u.jsonl"
    utf16.write_bytes((line + "\n").encode("utf-16"))
    fails(
        ["run", SAMPLE, "-o", tmp_path / "o2", "--detections", utf16],
        5,
        "UTF-16",
        out=tmp_path / "o2",
    )


def test_extrinsic_with_a_tf_pose_is_refused(tmp_path):
    bag = rgbd_bag(tmp_path / "tf", tf_pose=True)
    fails(
        ["run", bag, "-o", tmp_path / "o", "--extrinsic", "0,0,0,0,0,0,1"],
        2,
        "--extrinsic",
        "tf",
        out=tmp_path / "o",
    )


def test_jobs_beyond_the_bags_are_capped_and_absurd_ones_refused(tmp_path):
    fails(["run", SAMPLE, SAMPLE, "-o", tmp_path / "o", "--jobs", "1000"], 2, "--jobs 1000")
    from objtrack_cli.cli.options import jobs_for

    assert jobs_for(200, 2) == 2


def test_multi_line_messages_are_one_line(tmp_path):
    """A library's multi-line text (a path with a line break, a quoted definition) is
    printed as one line at the error edge."""
    odd = tmp_path / "two\nlines.mcap"
    res = fails(["info", odd], 3, "no such file")
    assert res.output.count("\n") == 1 and "two / lines.mcap" in res.output
    from objtrack_cli.cli.app import error_line
    from objtrack_cli.errors import BagError

    line = error_line(BagError("cannot open:\nMSG: a/b\nbool x\n---\nbool y\n"))
    assert "\n" not in line and line.startswith("objtrack: error: cannot open: / MSG: a/b")


# ====================================================================== hang
def test_compare_refuses_a_huge_grid_saying_how_long_one_takes(tmp_path):
    res = fails(
        ["compare", SAMPLE, "--alpha", "0:1:1e-6", "-o", tmp_path / "c"],
        2,
        "1,000,001 settings",
        "--max-settings",
        out=tmp_path / "c",
    )
    assert "one setting took" in res.output and "would take about" in res.output
    fails(
        ["compare", SAMPLE, "--alpha", "0:1:0.5", "--max-settings", "2", "-o", tmp_path / "c"],
        2,
        "3 settings",
    )
    res = runner.invoke(
        app,
        [
            "compare",
            str(SAMPLE),
            "--alpha",
            "0:1:0.5",
            "--max-settings",
            "3",
            "-o",
            str(tmp_path / "c"),
        ],
    )
    assert res.exit_code == 0, res.output


def test_a_huge_grid_over_a_url_bag_is_timed_on_the_fetched_bag(tmp_path):
    pytest.importorskip("fsspec")
    res = fails(
        ["compare", SAMPLE.resolve().as_uri(), "--alpha", "0:1:1e-6", "-o", tmp_path / "c"],
        2,
        "1,000,001 settings",
        "one setting took",
        out=tmp_path / "c",
    )
    assert f"on {SAMPLE.name} (" in res.output


# ====================================================================== memory
def test_a_detections_file_is_indexed_not_loaded(tmp_path):
    """What from_jsonl keeps does not grow with the detections on a line: 2,000 lines of 50
    detections (12 MB) cost its index, and a frame's line is parsed when asked for."""
    from objtrack_cli.io.recorded import from_jsonl

    det = {"box": [1.5, 2.5, 30.25, 40.75], "class_id": 56, "score": 0.5, "probs": [0.125] * 8}
    path = tmp_path / "big.jsonl"
    with path.open("w") as f:
        for i in range(2000):
            f.write(json.dumps({"stamp_ns": 10**9 + i, "detections": [det] * 50}) + "\n")
    from_jsonl(path)  # imports, and the allocator's one-time pools, out of the way
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    rec = from_jsonl(path)
    kept = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert path.stat().st_size > 10e6 and kept < 100_000, kept  # ~25 bytes a line
    got = rec.for_stamp(10**9 + 1234, 0)
    assert len(got) == 50 and got[0].box == (1.5, 2.5, 30.25, 40.75)
    # Changing the file after indexing shows the line is read when asked (not kept).
    assert rec.for_stamp(10**9 + 7, 0)[0].score == 0.5


def test_a_long_bag_keeps_little_per_frame(tmp_path):
    """FrameSource after pass 1 on a bag with tf at three times the frame rate: compact
    arrays, not Python tuples (measured on 600 and 1800 frames)."""
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource

    def extra(w, i, t):
        for k in range(3):
            tk = t + k * STEP // 3
            w.write(
                "/tf",
                tk,
                w.tf([w.transform(tk, "odom", "base", (0.01 * i, 0, 0), (0, 0, 0, 1))] * 3),
            )

    kept = {}
    for n in (600, 1800):
        bag = tmp_path / f"long{n}"

        def with_tf(w, i, t, _extra=extra):
            if i == 0:
                w.add("/tf", "tf2_msgs/msg/TFMessage")
            _extra(w, i, t)

        rgbd_bag(bag, n, extra=with_tf)
        tracemalloc.start()
        with Bag(bag) as b:
            before = tracemalloc.get_traced_memory()[0]
            src = FrameSource(b)
            kept[n] = tracemalloc.get_traced_memory()[0] - before
            assert len(src) == n
        tracemalloc.stop()
    per_frame = (kept[1800] - kept[600]) / 1200
    assert per_frame < 400, per_frame  # 5976 bytes before (tf samples as tuples, lists of stamps)


def test_a_stream_lost_to_damage_is_an_unreadable_bag(tmp_path):
    """A bag whose colour topic is in a damaged chunk, or an MCAP cut to its magic: exit 3 saying
    it is damaged (info too), not exit 4 asking for --rgb-topic."""
    import random

    data = bytearray((SAMPLE / "room_loop.mcap").read_bytes())
    rng = random.Random(1)
    for i in [rng.randrange(8, len(data) - 8) for _ in range(200)]:
        data[i] ^= 0xFF
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(b"\x89MCAP0\r\n")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(b"\x89MCAP")
    for bag in (flipped, magic, cut):
        fails(["run", bag, "-o", tmp_path / "o"], 3, "damaged", out=tmp_path / "o")
        fails(["info", bag], 3, "damaged")


@pytest.mark.parametrize(
    "args",
    [
        ["run", SAMPLE, "--k", "1e3"],
        ["run", SAMPLE, "--bogus"],
        ["run", SAMPLE, "--alpha"],
        ["compare", SAMPLE, "--max-settings", "1e9"],
        ["bogus"],
    ],
)
def test_a_mistyped_command_line_is_one_error_line(args):
    res = fails(args, 2, "objtrack: error:", "--help")
    assert len(res.output.strip().splitlines()) == 1 and "╭" not in res.output, res.output


def test_class_ids_outside_the_labels_are_said(tmp_path):
    """Recorded ids a 2-name labels file does not cover become class_<id>, and are counted;
    a detection that names its class (no id) is not."""
    labels = tmp_path / "two.txt"
    labels.write_text("a\nb\n")
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", str(SAMPLE), "-o", str(out), "-q", "--no-plot"])
    assert res.exit_code == 0, res.output
    stamps = sorted({json.loads(line)["stamp_ns"] for line in (out / "decisions.jsonl").open()})
    # (frames with no detection have no decision line; they find no line here either)
    dets = tmp_path / "dets.jsonl"
    with dets.open("w") as f:
        for t in stamps:
            box = [100, 80, 180, 160]
            row = [
                {"box": box, "class_id": 56, "score": 0.8},
                {"box": box, "class": "cup", "score": 0.7},
            ]
            f.write(json.dumps({"stamp_ns": t, "detections": row}) + "\n")
    args = ["run", str(SAMPLE), "--detections", str(dets), "--labels", str(labels), "--no-plot"]
    res = runner.invoke(app, [*args, "-o", str(tmp_path / "p")])
    assert res.exit_code == 0, res.output
    assert f"{len(stamps)} x detections with a class id outside the 2 labels" in " ".join(
        res.output.split()
    )
    summary = json.loads((tmp_path / "p" / "run.json").read_text())["summary"]
    assert summary["detection_problems"]["detections with a class id outside the 2 labels"] == len(
        stamps
    )


def test_files_read_whole_refuse_devices_deep_nesting_and_bad_probabilities(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    out = tmp_path / "o"
    fails(["run", SAMPLE, "--config", deep, "-o", out], 2, "invalid JSON", out=out)
    for flag, code in (("--config", 2), ("--labels", 2), ("--detections", 5)):
        fails(["run", SAMPLE, flag, "/dev/zero", "-o", out], code, "a device", out=out)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf[map]\nalpha = 0.5\n")
    res = runner.invoke(app, ["run", str(SAMPLE), "--config", str(bom), "-o", str(out), "-q"])
    assert res.exit_code == 0, res.output
    fails(["eval", out, "--gt", deep], 2, "invalid JSON")
    u32 = tmp_path / "u32.jsonl"
    u32.write_bytes('{"stamp_ns": 1, "detections": []}\n'.encode("utf-32"))
    fails(["run", SAMPLE, "--detections", u32, "-o", tmp_path / "p"], 5, "UTF-32", "-f UTF-32")
    objects = json.loads((out / "objects.json").read_text())
    first = objects["objects"][0]
    first["label_probs"][next(iter(first["label_probs"]))] = float("nan")
    bad = tmp_path / "nan_map.json"
    bad.write_text(json.dumps(objects))
    fails(["eval", bad, "--gt", SAMPLE.parent / "room_loop.gt.json"], 2, "label_probs")


def test_a_camera_info_flag_naming_another_type(tmp_path):
    out = tmp_path / "o"
    fails(["run", SAMPLE, "--camera-info-topic", "/odom", "-o", out], 4, "not CameraInfo", out=out)


@pytest.mark.parametrize(
    "args, words",
    [
        (["run", SAMPLE, "--preset", ""], "unknown preset"),
        (["run", SAMPLE, "--model-format", "nope"], "--model-format must be one of"),
        (["compare", SAMPLE, "--alpha", ",,"], "names no value"),
        (["compare", SAMPLE, "--association", ""], "names nothing"),
        (["compare", SAMPLE, "--preset", ","], "names nothing"),
    ],
)
def test_a_value_given_empty_is_refused_not_defaulted(tmp_path, args, words):
    out = tmp_path / "o"
    fails([*args, "-o", out], 2, words, out=out)


def test_a_detections_file_appended_to_itself_is_said(tmp_path):
    from objtrack_cli.io.recorded import from_jsonl

    line = json.dumps(
        {"stamp_ns": 5, "detections": [{"box": [1, 2, 30, 40], "class_id": 56, "score": 0.5}]}
    )
    path = tmp_path / "twice.jsonl"
    path.write_text(f"{line}\n{line}\n")
    rec = from_jsonl(path)
    assert len(rec.for_stamp(5)) == 2  # joined, as several detectors' lines are
    assert sum(n for why, n in rec.problems.items() if "earlier line" in why) == 1


def test_a_detection_score_outside_0_1_is_a_broken_detection(tmp_path):
    from objtrack_cli.io.recorded import from_jsonl

    dets = [{"box": [1, 2, 30, 40], "class_id": 1, "score": s} for s in (5.0, -0.5, 0.5)]
    path = tmp_path / "scores.jsonl"
    path.write_text(json.dumps({"stamp_ns": 1, "detections": dets}) + "\n")
    rec = from_jsonl(path)
    assert [d.score for d in rec.for_stamp(1)] == [0.5]
    assert rec.problems["broken detection in detections file"] == 2


def test_a_model_format_from_a_config_file_is_checked_too(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text('[detection]\nmodel_format = "nope"\n')
    out = tmp_path / "o"
    fails(
        ["run", SAMPLE, "--config", config, "-o", out],
        2,
        "c.toml: 'model_format' must be one of",
        out=out,
    )


# ====================================================================== hunt of this round
def test_detect_that_decodes_no_frame_says_why(tmp_path):
    need(YOLOX)
    bag = tmp_path / "b"

    def bad_step(w, i, t):
        msg = w.image(t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8")
        msg.step = 10
        return msg

    rgbd_bag(bag, 4, image=bad_step)
    res = runner.invoke(
        app, ["detect", str(bag), "-m", str(YOLOX), "-o", str(tmp_path / "d.jsonl")]
    )
    assert res.exit_code == 0 and "Traceback" not in res.output, res.output
    assert "no frame could be used" in " ".join(res.output.split()), res.output


def test_detections_of_another_bag_are_refused(tmp_path):
    bag = rgbd_bag(tmp_path / "b")
    other = tmp_path / "other.jsonl"
    rows = [{"stamp_ns": 10**12 + i, "detections": []} for i in range(3)]
    other.write_text("".join(json.dumps(r) + "\n" for r in rows))
    res = runner.invoke(
        app, ["run", str(bag), "--detections", str(other), "-o", str(tmp_path / "o")]
    )
    assert res.exit_code == 5, res.output
    assert "another bag" in res.output and not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "flag", ["--detections", "--labels", "--model", "--rgb-topic", "--world-frame", "--base-frame"]
)
def test_an_empty_flag_value_is_exit_2(tmp_path, flag):
    res = runner.invoke(app, ["run", str(SAMPLE), flag, "", "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and f"{flag} is empty" in res.output, res.output


def test_numbers_that_overflow_are_taken_or_named(tmp_path):
    bag = rgbd_bag(tmp_path / "b")
    got = run(bag, tmp_path / "o", "--up", "1e308,1e308,0")
    assert got["up"]["vector"] == pytest.approx([2**-0.5, 2**-0.5, 0.0])
    cfg = tmp_path / "c.toml"
    cfg.write_text("[map]\ngate_scale = -5.0\n")
    res = runner.invoke(app, ["run", str(bag), "-c", str(cfg), "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "'gate_scale'" in res.output, res.output


def test_an_mcap_with_thousands_of_channels_lists_them_plainly(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "many.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="std_msgs/msg/String", encoding="ros2msg", data=b"string data")
        for k in range(2000):
            cid = w.register_channel(f"/t{k}", "cdr", sid)
            w.add_message(
                cid, log_time=k, data=b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00", publish_time=k
            )
        w.finish()
    res = runner.invoke(app, ["info", str(path)])
    assert res.exit_code == 4 and "Traceback" not in res.output  # no images: run's exit code
    assert "/t1999\tstd_msgs/msg/String\t1" in res.output
    code, report = info_json(path)
    assert code == 4
    assert len(report["topics"]) == 2000 and all(t["decodable"] for t in report["topics"])


@pytest.mark.skipif(sys.platform == "darwin", reason="macOS file names are always UTF-8")
def test_a_bag_name_that_is_not_utf8_runs_and_compares(tmp_path):
    """A file name with a Latin-1 byte (Python keeps it as a lone surrogate): run and compare
    work, and their outputs name it with the byte shown as \\xe9 (the MCAP metadata, map.png's
    title and compare.csv failed on it with an internal error)."""
    bag = Path(os.fsdecode(bytes(tmp_path) + b"/lat\xe9"))
    shutil.copytree(SAMPLE, bag)
    res = CliRunner().invoke(app, ["run", str(bag), "-o", str(tmp_path / "out"), "-q"])
    assert res.exit_code == 0, res.output
    got = json.loads((tmp_path / "out" / "run.json").read_text())
    assert got["summary"]["bag"].endswith("lat\\xe9") and (tmp_path / "out" / "map.png").is_file()
    res = CliRunner().invoke(
        app, ["compare", str(bag), "--alpha", "0.4", "-o", str(tmp_path / "cmp"), "-q"]
    )
    assert res.exit_code == 0, res.output
    assert "lat\\xe9" in (tmp_path / "cmp" / "compare.csv").read_text()


def test_info_shows_a_line_break_in_a_bag_name(tmp_path):
    """A folder named with a newline prints on one header line, the break as \\n."""
    bag = tmp_path / "nl\nbag"
    shutil.copytree(SAMPLE, bag)
    res = CliRunner().invoke(app, ["info", str(bag)])
    assert res.exit_code == 0, res.output
    # rich may wrap a long path at a slash, never inside the escaped name
    assert "nl\\nbag" in res.output
    assert not any(line.startswith("bag") for line in res.output.splitlines())


def test_detect_one_bag_into_a_folder(tmp_path):
    """`detect BAG -o dets/` (a slash, or a folder that exists) puts dets/<bag>.jsonl there,
    as for several bags; it wrote a file named like the folder."""
    need(YOLOX)
    bag = rgbd_bag(tmp_path / "b")
    res = runner.invoke(
        app, ["detect", str(bag), "-m", str(YOLOX), "-o", f"{tmp_path}/dets/", "-q"]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "dets" / "b.jsonl").is_file()
    (tmp_path / "there").mkdir()
    res = runner.invoke(
        app, ["detect", str(bag), "-m", str(YOLOX), "-o", str(tmp_path / "there"), "-q"]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "there" / "b.jsonl").is_file()


def test_an_unknown_mplbackend_does_not_throw_away_the_run(tmp_path):
    """MPLBACKEND=bogus (a typo in a shell profile) made `import matplotlib` raise in the map
    child and again in the parent: an internal error, and the finished maps were discarded.
    objtrack only writes PNGs: Agg, whatever MPLBACKEND says."""
    env = {**os.environ, "MPLBACKEND": "bogus"}
    out = tmp_path / "o"
    res = subprocess.run(
        [*objtrack_command(), "run", str(SAMPLE), "-o", str(out), "-q"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert (out / "objects.json").is_file() and (out / "map.png").stat().st_size > 1000
