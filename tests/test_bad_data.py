"""Bad data inside otherwise readable bags, broken containers, permissions and interrupts.

Each case builds a real bag (rosbags writers) with one defect and runs the real CLI on it:
the run either copes and says so in run.json, or stops with one line and a documented code.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ROOT, YOLOX, fails, need, objtrack_command, write_tum_bag
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.io.bagwriter import BagWriter

runner = CliRunner()
K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
JPEG = cv2.imencode(".jpg", np.full((48, 64, 3), 120, np.uint8))[1].tobytes()


def robot_bag(
    path, n=12, *, depth=None, info_wh=(64, 48), stamps=None, poses=None, jpeg=None, odom=None
):
    """A small RGB-D robot bag with one chair detection per frame; every part can be spoilt."""
    with BagWriter(path, "ros2-mcap") as w:
        w.add("/cam/color", "sensor_msgs/msg/CompressedImage")
        w.add("/cam/depth", "sensor_msgs/msg/Image")
        w.add("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/odom", "nav_msgs/msg/Odometry")
        w.add("/dets", "vision_msgs/msg/Detection2DArray")
        for i in range(n):
            t = stamps[i] if stamps else 10**9 + i * 10**8
            data = np.frombuffer(jpeg(i) if jpeg else JPEG, np.uint8)
            w.write(
                "/cam/color",
                t,
                w.T["sensor_msgs/msg/CompressedImage"](
                    header=w.header(t, "cam"), format="rgb8; jpeg compressed bgr8", data=data
                ),
            )
            d = depth(i) if depth else np.full((48, 64), 1500, np.uint16)
            enc = "16UC1" if d.dtype == np.uint16 else "32FC1"
            w.write("/cam/depth", t, w.image(t, "cam", d, enc))
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, *info_wh))
            tr, q = poses(i) if poses else ((0.01 * i, 0, 0), (0, 0, 0, 1))
            if odom is None or odom(i):
                w.write("/odom", t, w.odometry(t, "odom", "cam", tr, q))
            w.write("/dets", t, w.detections(t, "cam", [(10, 10, 30, 30, 56, 0.8)]))
    return path


def run_ok(bag, out, *extra):
    res = runner.invoke(app, ["run", str(bag), "-o", str(out), "-q", "--no-plot", *extra])
    assert res.exit_code == 0, res.output
    run = json.loads((out / "run.json").read_text())
    rows = [json.loads(x) for x in (out / "decisions.jsonl").read_text().splitlines()]
    return run, rows


@pytest.mark.parametrize(
    "name, depth",
    [
        ("zeros", lambda i: np.zeros((48, 64), np.uint16)),
        ("65535", lambda i: np.full((48, 64), 65535, np.uint16)),
        ("nan", lambda i: np.full((48, 64), np.nan, np.float32)),
        ("inf", lambda i: np.full((48, 64), np.inf, np.float32)),
    ],
)
def test_depth_without_valid_pixels_skips_detections_with_a_reason(tmp_path, name, depth):
    run, rows = run_ok(robot_bag(tmp_path / "b", depth=depth), tmp_path / "o")
    assert run["summary"]["frames"] == 12
    assert {r["action"] for r in rows} == {"skipped"}
    assert {r["reason"] for r in rows} == {"no valid depth in box"}


def test_camera_info_for_another_resolution_is_scaled_or_refused(tmp_path):
    run, _ = run_ok(robot_bag(tmp_path / "b", info_wh=(640, 480)), tmp_path / "o")
    assert run["sync"]["intrinsics"]["fx"] == pytest.approx(5.0)
    assert any("scaled by 0.1" in n for n in run["sync"]["streams"]["notes"])
    bad = robot_bag(tmp_path / "c", info_wh=(640, 360))
    fails(
        ["run", bad, "-o", tmp_path / "o2"], 4, "aspect ratio", "--intrinsics", out=tmp_path / "o2"
    )


def test_corrupt_jpeg_drops_the_frame_only_when_colour_is_needed(tmp_path):
    bag = robot_bag(tmp_path / "b", jpeg=lambda i: JPEG[: len(JPEG) // 3] if i % 2 else JPEG)
    run, _ = run_ok(bag, tmp_path / "o")  # replaying detections: colour is never decoded
    assert run["summary"]["frames"] == 12
    run, _ = run_ok(bag, tmp_path / "o1", "--with-images")  # colour wanted in the MCAP
    assert run["summary"]["frames"] == 6
    need(YOLOX)
    run, _ = run_ok(bag, tmp_path / "o2", "--model", str(YOLOX))
    assert run["summary"]["frames"] == 6
    dets = tmp_path / "d.jsonl"
    res = runner.invoke(app, ["detect", str(bag), "-m", str(YOLOX), "-o", str(dets)])
    assert res.exit_code == 0 and "6 dropped" in res.output, res.output
    assert len(dets.read_text().splitlines()) == 6
    assert sum(v for k, v in run["sync"]["dropped"].items() if "colour decode" in k) == 6


def test_stamps_that_repeat_or_go_backwards_are_counted(tmp_path):
    back = [10**9 + (i if i != 5 else 2) * 10**8 for i in range(12)]
    run, _ = run_ok(robot_bag(tmp_path / "b", stamps=back), tmp_path / "o")
    assert run["summary"]["frames"] == 11
    assert run["sync"]["dropped"] == {"repeated colour stamp": 1}
    twice = [10**9 + (i // 2) * 10**8 for i in range(12)]
    run, _ = run_ok(robot_bag(tmp_path / "c", stamps=twice), tmp_path / "o2")
    assert run["summary"]["frames"] == 6


def test_bad_poses(tmp_path):
    nan = robot_bag(
        tmp_path / "nan", poses=lambda i: ((np.nan if i == 3 else 0.01 * i, 0, 0), (0, 0, 0, 1))
    )
    run, _ = run_ok(nan, tmp_path / "o1")
    assert run["summary"]["frames"] == 12  # interpolated across the one bad sample
    assert any("1 pose samples dropped" in n for n in run["sync"]["streams"]["notes"])
    scaled = robot_bag(tmp_path / "q2", poses=lambda i: ((0.01 * i, 0, 0), (0, 0, 0, 2.0)))
    run, _ = run_ok(scaled, tmp_path / "o2")
    assert any("normalised" in n for n in run["sync"]["streams"]["notes"])
    zero = robot_bag(tmp_path / "q0", poses=lambda i: ((0.01 * i, 0, 0), (0, 0, 0, 0)))
    fails(
        ["run", zero, "-o", tmp_path / "o3"],
        4,
        "/odom",
        "none of its 12 poses",
        out=tmp_path / "o3",
    )
    # A long gap in odometry (0.8 s): frames inside it have no pose and are dropped, by reason.
    gap = robot_bag(tmp_path / "gap", n=20, odom=lambda i: not 6 <= i <= 13)
    run, _ = run_ok(gap, tmp_path / "o4")
    assert run["summary"]["frames"] == 12
    assert sum(v for k, v in run["sync"]["dropped"].items() if "gap" in k) == 8


def _tf_bag(path, joined: bool):
    with BagWriter(path, "ros2-mcap") as w:
        for topic, typ in (
            ("/cam/color", "sensor_msgs/msg/Image"),
            ("/cam/depth", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/tf", "tf2_msgs/msg/TFMessage"),
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ):
            w.add(topic, typ)
        for i in range(3):
            t = 10**9 + i * 10**8
            w.write("/cam/color", t, w.image(t, "cam", np.zeros((8, 8, 3), np.uint8), "rgb8"))
            w.write("/cam/depth", t, w.image(t, "cam", np.zeros((8, 8), np.uint16), "16UC1"))
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 8, 8))
            w.write(
                "/tf", t, w.tf([w.transform(t, "odom", "base_link", (0.1 * i, 0, 0), (0, 0, 0, 1))])
            )
            if i == 0:
                parent = "base_link" if joined else "cam_mount"
                w.write(
                    "/tf_static", t, w.tf([w.transform(t, parent, "cam", (0, 0, 0), (0, 0, 0, 1))])
                )
    return path


def test_missing_depth_pose_and_split_tf(tmp_path):
    fails(["info", _tf_bag(tmp_path / "joined", True)], 0, "tf chain odom -> cam")
    fails(["run", _tf_bag(tmp_path / "split", False), "-o", tmp_path / "o"], 4,
          "tf is split", "cam_mount", out=tmp_path / "o")  # fmt: skip
    bag = tmp_path / "nodepth"
    with BagWriter(bag, "ros2-mcap") as w:
        w.add("/cam/color", "sensor_msgs/msg/Image")
        w.add("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        w.write("/cam/color", 10**9, w.image(10**9, "cam", np.zeros((8, 8, 3), np.uint8), "rgb8"))
    fails(
        ["run", bag, "-o", tmp_path / "o"],
        4,
        "no depth image topic",
        "--depth-topic",
        out=tmp_path / "o",
    )
    empty = tmp_path / "empty"
    with BagWriter(empty, "ros2-mcap") as w:
        w.add("/cam/depth", "sensor_msgs/msg/Image")
    fails(["run", empty, "-o", tmp_path / "o"], 4, "no colour image topic", out=tmp_path / "o")
    fails(["run", empty, "--rgb-topic", "/cam/depth", "-o", tmp_path / "o"], 4,
          "/cam/depth", "no messages", out=tmp_path / "o")  # fmt: skip


def test_truncated_ros1_bag_and_bz2_chunks(tmp_path):
    bag = write_tum_bag(tmp_path / "t.bag", "ros1", limit=6)
    data = bag.read_bytes()
    for cut in (0.3, 0.7, 0.97):
        part = tmp_path / f"cut{cut}.bag"
        part.write_bytes(data[: int(len(data) * cut)])
        fails(["run", part, "-o", tmp_path / "o"], 3, "rosbag reindex", out=tmp_path / "o")
    from rosbags.rosbag1 import Writer

    slow = tmp_path / "bz2.bag"
    w = BagWriter(slow, "ros1")
    w._w.set_compression(Writer.CompressionFormat.BZ2)
    with w:
        w.add("/cam/depth", "sensor_msgs/msg/Image")
        w.write("/cam/depth", 10**9, w.image(10**9, "cam", np.zeros((8, 8), np.uint16), "16UC1"))
    # The report (with its warning) is printed, and the exit says objtrack cannot use it.
    fails(["info", slow], 4, "bz2", "lz4", "cannot use this bag")


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions")
def test_unreadable_bag_says_permission_denied():
    # Not under tmp_path: pytest's base folder is private, and the bag file itself should be
    # what cannot be read.
    where = Path(tempfile.mkdtemp(prefix="objtrack-perm-"))
    try:
        where.chmod(0o755)
        bag = where / "bag"
        shutil.copytree(ROOT / "sample_data" / "room_loop", bag)
        for f in bag.iterdir():
            f.chmod(0)
        cmd = [*objtrack_command(), "info", str(bag)]
        if os.geteuid() == 0:  # root reads anything: ask as nobody
            setpriv = shutil.which("setpriv")
            if setpriv is None:
                pytest.skip("running as root without setpriv: cannot test a permission error")
            as_nobody = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
            probe = subprocess.run(
                [*as_nobody, *objtrack_command(), "--version"],
                capture_output=True,
                cwd=where,
                timeout=60,
            )
            if probe.returncode != 0:
                pytest.skip("the project or its venv is not readable by user nobody here")
            cmd = [*as_nobody, *cmd]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=where, timeout=120)
        assert res.returncode == 3, res.stderr
        assert "permission denied" in res.stderr.lower() and "Traceback" not in res.stderr
        assert "metadata.yaml" in res.stderr or "room_loop.mcap" in res.stderr
    finally:
        shutil.rmtree(where, ignore_errors=True)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupting_a_real_run_keeps_the_previous_results(tmp_path, sig):
    """Ctrl-C or SIGTERM mid-run: the earlier OUT stays whole, nothing partial is left."""
    need(YOLOX)
    bag = ROOT / "sample_data" / "room_loop"
    out = tmp_path / "out"
    base = [*objtrack_command(), "run", str(bag), "-o", str(out), "--no-plot"]
    subprocess.run([*base, "-q"], check=True, cwd=tmp_path, timeout=300)
    before = (out / "objects.json").read_bytes()
    # A slower run of the same bag (the real detector, with images in the MCAP), stopped midway.
    proc = subprocess.Popen(
        [*base, "--force", "--model", str(YOLOX), "--with-images"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # As from a terminal: a background job (CI) inherits SIGINT ignored, and Python then
        # leaves it ignored.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    while not list(tmp_path.glob(".out.partial-*/decisions.jsonl")) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    assert (out / "objects.json").read_bytes() == before
    json.loads((out / "run.json").read_text())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_sigterm_while_the_cli_imports_is_an_interrupt(tmp_path):
    """A SIGTERM that comes before the CLI has installed its handlers, while it imports (the
    start of a batch job), ends it as Ctrl-C does: exit 130 and its line, not death by the
    signal (-15). Here the signal is sent from inside the CLI's import."""
    code = (
        "import builtins, os, signal, sys\n"
        "import objtrack_cli.entry as entry\n"
        "real = builtins.__import__\n"
        "def imp(name, *a, **k):\n"
        "    if name == 'objtrack_cli.cli':\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "    return real(name, *a, **k)\n"
        "builtins.__import__ = imp\n"
        "sys.argv = ['objtrack', '--help']\n"
        "entry.main()\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 130, (res.returncode, res.stderr)
    assert "interrupted" in res.stderr and "Traceback" not in res.stderr


def test_a_second_signal_while_the_command_says_it_stops_leaves_the_line_said(monkeypatch):
    """The first Ctrl-C stops the command, which says so; a second one landing while it says
    so is recorded, not raised: raised there, it ended the command with exit 130 and no line
    (seen once in ~400 SIGTERMs to a local pool)."""
    import importlib
    import os
    import signal

    import typer

    from objtrack_cli import interrupts

    app = importlib.import_module("objtrack_cli.cli.app")  # the module, not its Typer app
    said = []

    def echo(message, err=False):
        said.append(message)
        os.kill(os.getpid(), signal.SIGINT)  # the second signal, while the line is written

    def body():
        raise KeyboardInterrupt  # the first one

    monkeypatch.setattr(app.typer, "echo", echo)
    monkeypatch.setattr(interrupts, "announced", False)
    monkeypatch.setattr(interrupts, "requested", False)
    before = signal.signal(signal.SIGINT, app._interrupt)
    try:
        app.guarded(body, False)
        code = None
    except typer.Exit as done:
        code = done.exit_code
    except KeyboardInterrupt:
        code = "a KeyboardInterrupt escaped"
    finally:
        signal.signal(signal.SIGINT, before)
    assert code == 130 and said == ["objtrack: interrupted; no partial results were left"]
    assert interrupts.requested


def test_a_swallowed_ctrl_c_ends_every_wait_on_a_stuck_thread(monkeypatch):
    """A Ctrl-C that lands in importlib's bookkeeping is swallowed and can leave the import lock
    taken, so a thread loading the detector (or reading frames) never finishes (CI once hung
    60 s on it). The waits on those threads must end on the recorded stop instead."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from objtrack_cli import interrupts
    from objtrack_cli.pipeline import read_ahead

    stuck = threading.Event()
    monkeypatch.setattr(interrupts, "requested", True)
    with ThreadPoolExecutor(1) as pool:
        future = pool.submit(stuck.wait, 30)
        started = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            interrupts.result(future)

        def frames():
            stuck.wait(30)
            yield 1

        with pytest.raises(KeyboardInterrupt):
            next(read_ahead(frames()))
        assert time.monotonic() - started < 5
        stuck.set()


def test_a_ros2_folder_with_its_mcap_cut_short_says_how_to_read_it(tmp_path):
    """rosbags will not open a ROS 2 folder whose MCAP was cut short; objtrack reads the bare
    file up to the cut, and the error now says to pass it (it said only 'File end magic')."""
    bag = tmp_path / "cut"
    bag.mkdir()
    sample = ROOT / "sample_data" / "room_loop"
    shutil.copy(sample / "metadata.yaml", bag)
    data = (sample / "room_loop.mcap").read_bytes()
    (bag / "room_loop.mcap").write_bytes(data[: len(data) // 2])
    fails(["info", bag], 3, "pass that file", "room_loop.mcap")


WAL_WRITER = """
import os, sqlite3, sys
db = sqlite3.connect(sys.argv[1])
db.execute("pragma journal_mode=wal")
db.execute("pragma wal_autocheckpoint=0")
rows = db.execute("select topic_id, timestamp, data from messages").fetchall()
db.executemany("insert into messages(topic_id, timestamp, data) values (?, ?, ?)",
               [(t, s + 10**9, d) for t, s, d in rows])
db.commit()
os._exit(0)  # killed: never checkpointed, never closed
"""


def test_a_db3_whose_recording_did_not_close_says_what_the_folder_leaves_out(tmp_path):
    """`ros2 bag record --storage-preset-profile resilient` writes sqlite3 in WAL mode; killed,
    its last messages are only in NAME.db3-wal, which the folder's reader (rosbags opens the
    file immutable) leaves out without a word. It is a warning, and with --strict exit 3; the
    bare .db3 is read with them."""
    bag = write_tum_bag(tmp_path / "res", "ros2-db3", limit=4)
    (db,) = bag.glob("*.db3")
    subprocess.run([sys.executable, "-c", WAL_WRITER, str(db)], check=True)
    assert db.with_name(db.name + "-wal").stat().st_size > 0
    res = CliRunner().invoke(app, ["info", str(bag), "--json"])
    warned = [w for w in json.loads(res.stdout)["warnings"] if "-wal holds" in w]
    assert len(warned) == 1 and str(db) in warned[0]
    fails(["run", bag, "--strict", "-o", tmp_path / "o", "--preset", "paper"], 3, "-wal holds")
    whole = json.loads(CliRunner().invoke(app, ["info", str(db), "--json"]).stdout)
    part = json.loads(res.stdout)
    assert whole["objtrack"]["messages"]["rgb"] == 2 * part["objtrack"]["messages"]["rgb"]


def test_an_mcap_whose_schemas_are_empty_is_read_with_objtracks_definitions(tmp_path):
    """The MCAP spec allows an empty schema (a writer that knew only the type's name); parsed,
    it was an empty type that clashed with the standard ones, and every topic was unreadable.
    It is no definition: objtrack's own are used, as for a db3 bag recorded without them."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = ROOT / "sample_data" / "room_loop" / "room_loop.mcap"
    out = tmp_path / "empty_schemas.mcap"
    with src.open("rb") as f, out.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start(profile="ros2", library="test")
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages():
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, b"")
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            writer.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time)
        writer.finish()
    res = CliRunner().invoke(app, ["run", str(out), "-o", str(tmp_path / "o"), "-q", "--no-plot"])
    assert res.exit_code == 0, res.output
    mine = json.loads((tmp_path / "o" / "objects.json").read_text())["objects"]
    res = CliRunner().invoke(app, ["run", str(src), "-o", str(tmp_path / "s"), "-q", "--no-plot"])
    assert mine == json.loads((tmp_path / "s" / "objects.json").read_text())["objects"]


def test_a_foxglove_schema_mcap_is_named_as_such(tmp_path):
    """An MCAP of Foxglove schemas (objtrack's own output given back to it, or a Foxglove SDK
    recording): no flag can make its images readable, so none is suggested."""
    out = tmp_path / "o"
    assert (
        CliRunner()
        .invoke(
            app, ["run", str(ROOT / "sample_data" / "room_loop"), "-o", str(out), "-q", "--no-plot"]
        )
        .exit_code
        == 0
    )
    fails(
        ["run", out / "objtrack.mcap", "-o", tmp_path / "again"],
        4,
        "protobuf",
        "Foxglove schemas",
        "ROS messages (cdr, ros1) only",
    )


def test_a_folder_missing_the_file_its_metadata_names_says_what_it_holds(tmp_path):
    """A renamed (or deleted) storage file: the hint was "if it was cut short, pass that
    file", though nothing was cut."""
    bag = tmp_path / "renamed"
    shutil.copytree(ROOT / "sample_data" / "room_loop", bag)
    (bag / "room_loop.mcap").rename(bag / "other.mcap")
    res = CliRunner().invoke(app, ["run", str(bag), "-o", str(tmp_path / "o")])
    assert res.exit_code == 3 and "the folder holds other.mcap" in res.output, res.output
    assert "cut short" not in res.output
