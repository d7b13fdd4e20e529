"""What `--force` may replace: only objtrack's own outputs, never an input, never a parent of one.

Each case builds its own bag folder in tmp_path and checks that every byte of it survives.
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, fails
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.errors import OutputError
from objtrack_cli.io.outdir import MARKER, atomic_output, check_replace, clean_stale

SAMPLE = ROOT / "sample_data" / "room_loop"


def _tree_digest(path: Path) -> dict[str, str]:
    files = sorted(p for p in path.rglob("*") if p.is_file())
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


@pytest.fixture
def bag(tmp_path, monkeypatch) -> Path:
    """A copy of the sample bag in data/room_loop, with a neighbour file beside it."""
    monkeypatch.chdir(tmp_path)
    data = tmp_path / "data"
    shutil.copytree(SAMPLE, data / "room_loop")
    (data / "notes.txt").write_text("the user's own file\n")
    return data / "room_loop"


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.parametrize(
    "target",
    [
        lambda bag: bag,  # the input itself
        lambda bag: bag.parent,  # the folder that holds it (and its neighbours)
        lambda bag: bag / "out",  # inside the bag folder
        lambda bag: Path("."),  # the current folder
        lambda bag: Path(".."),  # above it
        lambda bag: Path("/"),
        lambda bag: Path("~"),
    ],
    ids=["input", "parent", "inside-input", "cwd", "above-cwd", "root", "home"],
)
def test_force_never_touches_inputs_or_their_parents(bag, target):
    before = _tree_digest(bag.parent.parent)
    out = target(bag)
    fails(["run", bag, "-o", out, "--force", "-q", "--no-plot"], 6, "objtrack")
    assert _tree_digest(bag.parent.parent) == before
    assert not list(bag.parent.parent.rglob("*.partial-*"))


def test_force_refuses_a_folder_objtrack_did_not_write(bag, tmp_path):
    mine = tmp_path / "results"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep me")
    fails(["run", bag, "-o", mine, "--force", "-q"], 6, "not written by objtrack", MARKER)
    assert (mine / "thesis.tex").read_text() == "keep me"


def test_force_replaces_its_own_output(bag, tmp_path):
    out = tmp_path / "o"
    assert _run("run", bag, "-o", out, "-q", "--no-plot").exit_code == 0
    assert (out / MARKER).is_file()
    (out / "benchbot.json").write_text("from before")  # one of run's own files
    fails(["run", bag, "-o", out, "-q", "--no-plot"], 6, "--force")
    assert _run("run", bag, "-o", out, "-q", "--no-plot", "--force").exit_code == 0
    assert not (out / "benchbot.json").exists() and (out / "objects.json").is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".o.")] == []


def test_symlink_to_an_input_is_refused(bag, tmp_path):
    link = tmp_path / "link"
    link.symlink_to(bag)
    before = _tree_digest(bag)
    fails(["run", bag, "-o", link, "--force", "-q"], 6)
    assert _tree_digest(bag) == before and link.is_symlink()


def test_detect_never_writes_over_its_bag(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    bag = tmp_path / "room.mcap"
    shutil.copy(SAMPLE / "room_loop.mcap", bag)
    model = tmp_path / "model.onnx"
    model.write_bytes(b"not a model")
    digest = hashlib.sha256(bag.read_bytes()).hexdigest()
    for target in (bag, model):
        fails(["detect", bag, "-m", model, "-o", target, "--force", "-q"], 6, "input")
    assert hashlib.sha256(bag.read_bytes()).hexdigest() == digest


def test_stale_partials_of_a_killed_run_are_cleaned(tmp_path):
    """A run killed with SIGKILL leaves its temporary folder; the next run of that output removes
    it, but never the temporary of a run still going."""
    script = (
        "import os, sys\n"
        "from pathlib import Path\n"
        "from objtrack_cli.io.outdir import atomic_output\n"
        "with atomic_output(Path(sys.argv[1]), False) as tmp:\n"
        "    (tmp / 'half.json').write_text('{')\n"
        "    os.kill(os.getpid(), 9)\n"
    )
    out = tmp_path / "out"
    import objtrack_cli  # the child imports the same objtrack as this test (checkout or wheel)

    env = {**os.environ, "PYTHONPATH": str(Path(objtrack_cli.__file__).parents[1])}
    proc = subprocess.run(
        [sys.executable, "-c", script, str(out)], cwd=tmp_path, env=env, check=False
    )
    assert proc.returncode == -9
    left = list(tmp_path.glob(".out.partial-*"))
    assert len(left) == 1 and (left[0] / "half.json").exists()
    with atomic_output(out, False) as tmp:
        live = list(tmp_path.glob(".out.partial-*"))
        assert live == [tmp]  # the dead one is gone, ours is there
        assert clean_stale(tmp_path, "out") == []  # a live process's temporary is kept
        (tmp / "objects.json").write_text("{}")
    assert (out / "objects.json").is_file() and not list(tmp_path.glob(".out.*"))


def test_failure_inside_leaves_previous_output_whole(tmp_path):
    out = tmp_path / "o"
    with atomic_output(out, False) as tmp:
        (tmp / "a.txt").write_text("first")
    with pytest.raises(RuntimeError), atomic_output(out, True) as tmp:
        (tmp / "a.txt").write_text("second")
        raise RuntimeError("boom")
    assert (out / "a.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_file_output_is_atomic_and_refuses_folders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "dets.jsonl"
    with atomic_output(target, False, kind="file") as tmp:
        tmp.write_text("line\n")
        assert not target.exists()
    assert target.read_text() == "line\n"
    (tmp_path / "d").mkdir()
    from objtrack_cli.errors import OutputError

    with (
        pytest.raises(OutputError, match="folder"),
        atomic_output(tmp_path / "d", True, kind="file"),
    ):
        pass
    assert sorted(os.listdir(tmp_path)) == ["d", "dets.jsonl"]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT, errno.EROFS])
def test_a_full_disk_while_writing_is_an_output_error(tmp_path, code):
    """What only writing can fail with is exit 6 with nothing left, whichever writer met it."""
    from objtrack_cli.errors import OutputError

    out = tmp_path / "out"
    with (
        pytest.raises(OutputError, match=r"cannot write .*no partial results") as info,
        atomic_output(out, False) as tmp,
    ):
        (tmp / "objects.json").write_text("{")
        raise OSError(code, os.strerror(code))  # as a write() on a full disk raises it
    assert info.value.exit_code == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    # An OSError naming a file of the output (permission denied there) is the output's too.
    with pytest.raises(OutputError), atomic_output(out, False) as tmp:
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp / "map.png"))
    # Reading an input is not: that error goes on as it was raised.
    with pytest.raises(FileNotFoundError), atomic_output(out, False):
        (tmp_path.parent / "no-such-input").read_bytes()


def test_force_replaces_only_files_objtrack_wrote(tmp_path, monkeypatch):
    """A file output (detect's JSONL, simulate's bag and sidecar) is replaced with --force only
    when its content says objtrack wrote it; any other file stays byte for byte."""
    from objtrack_cli.io.recorded import is_detections_file

    monkeypatch.chdir(tmp_path)
    model = tmp_path / "model.onnx"
    model.write_bytes(b"not a model")
    (tmp_path / "dd").mkdir()
    foreign = {
        tmp_path / "notes.txt": "the user's own notes\n",
        tmp_path / "other.jsonl": '{"frame": 1, "boxes": []}\n',
        tmp_path / "dd" / "room_loop.jsonl": "mine\n",
    }
    for path, text in foreign.items():
        path.write_text(text)
    for target in (tmp_path / "notes.txt", tmp_path / "other.jsonl"):
        fails(["detect", SAMPLE, "-m", model, "-o", target, "--force", "-q"], 6, "not written")
    twin = tmp_path / "twin" / "room_twin"
    shutil.copytree(SAMPLE, twin)
    res = CliRunner().invoke(
        app, ["detect", str(SAMPLE), str(twin), "-m", str(model), "-o", "dd", "--force", "-q"]
    )
    assert res.exit_code == 6 and "not written by objtrack" in res.output, res.output
    for path, text in foreign.items():
        assert path.read_text() == text
    # what detect writes (and an empty file) it may replace
    ours = tmp_path / "dets.jsonl"
    for before in ('{"stamp_ns": 1, "detections": []}\n', ""):
        ours.write_text(before)
        with atomic_output(ours, True, kind="file", owned=is_detections_file) as tmp:
            tmp.write_text('{"stamp_ns": 2, "detections": []}\n')
        assert ours.read_text() == '{"stamp_ns": 2, "detections": []}\n'


def test_simulate_force_replaces_only_what_it_simulated(tmp_path, monkeypatch):
    pytest.importorskip("pybullet")
    monkeypatch.chdir(tmp_path)
    small = ["--width", "64", "--height", "48", "--duration", "1", "-q", "--force"]
    (tmp_path / "s.gt.json").write_text('{"objects": []}\n')
    fails(["simulate", "s", *small], 6, "s.gt.json was not written by objtrack")
    (tmp_path / "r.bag").write_bytes(b"#ROSBAG V2.0\nsomeone's recording")
    fails(["simulate", "r.bag", "--format", "ros1", *small], 6, "r.bag was not written")
    assert (tmp_path / "r.bag").read_bytes() == b"#ROSBAG V2.0\nsomeone's recording"
    assert (tmp_path / "s.gt.json").read_text() == '{"objects": []}\n'
    (tmp_path / "r.bag").unlink()
    for _ in range(2):  # its own bag and sidecar it replaces
        res = CliRunner().invoke(app, ["simulate", "r.bag", "--format", "ros1", *small])
        assert res.exit_code == 0, res.output


# ---------------------------------------------------------------- found by a hostile-input hunt
@pytest.mark.parametrize(
    "args",
    [
        lambda bag: (f"file://{bag.resolve()}", "-o", bag.resolve(), "--force"),
        lambda bag: (bag, "-o", f"file://{bag.resolve()}", "--force"),
        lambda bag: (f"file://{bag.resolve()}", "-o", bag.resolve() / "out"),
        lambda bag: (f"file://{bag.resolve()}", "-o", f"file://{bag.resolve().parent}", "--force"),
    ],
    ids=["url-in-path-out", "path-in-url-out", "url-in-inside-out", "url-both-parent"],
)
def test_a_file_url_is_the_same_input_as_its_path(bag, args):
    before = _tree_digest(bag.parent)
    res = _run("run", *args(bag), "-q", "--no-plot")
    assert res.exit_code == 6, res.output
    assert "never writes over its inputs" in res.output or "inside the input" in res.output
    assert _tree_digest(bag.parent) == before


def test_a_file_url_bag_runs_and_is_read_in_place(bag, tmp_path):
    res = _run("run", f"file://{bag.resolve()}", "-o", tmp_path / "o", "-q", "--no-plot")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "o" / "objects.json").is_file()
    info = _run("info", f"file://{bag.resolve()}")
    assert info.exit_code == 0 and str(bag.resolve()) in info.output, info.output


def test_force_replaces_only_what_the_same_command_wrote(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sim = ("simulate", "sim", "--width", "32", "--height", "24", "--duration", "1", "-q")
    assert _run(*sim).exit_code == 0
    before = _tree_digest(tmp_path / "sim")
    res = _run("run", SAMPLE, "-o", "sim", "--force", "-q", "--no-plot")
    assert res.exit_code == 6 and "simulated bag" in res.output, res.output
    assert _tree_digest(tmp_path / "sim") == before
    assert _run("run", SAMPLE, "-o", "out", "-q", "--no-plot").exit_code == 0
    res = _run("simulate", "out", "--force", "-q", "--width", "32", "--height", "24")
    assert res.exit_code == 6 and "output of objtrack run" in res.output, res.output
    assert (tmp_path / "out" / "objects.json").is_file()
    # the same command replaces its own
    assert _run("run", SAMPLE, "-o", "out", "--force", "-q", "--no-plot").exit_code == 0


def test_what_appears_at_the_output_while_writing_is_kept(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputError) as err, atomic_output(out, force=False) as tmp:
        (tmp / "objects.json").write_text("{}")
        out.mkdir()  # another program makes the folder meanwhile
        (out / "thesis.tex").write_text("mine\n")
    assert (out / "thesis.tex").read_text() == "mine\n" and len(list(out.iterdir())) == 1
    kept = tmp_path / "out.kept-1"
    assert (kept / "objects.json").read_text() == "{}" and str(kept) in str(err.value)
    # with --force, an objtrack output that appeared meanwhile is replaced as usual
    shutil.rmtree(out)
    with atomic_output(out, force=True, marker={"command": "run"}) as tmp:
        shutil.copytree(kept, out)
        (tmp / "objects.json").write_text("[]")
    assert (out / "objects.json").read_text() == "[]"


def test_an_empty_folder_is_a_fine_output(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results").mkdir()
    res = _run("run", SAMPLE, "-o", "results", "-q", "--no-plot")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "results" / "objects.json").is_file()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_loops_pipes_and_long_names_are_one_line_errors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.symlink("loopb", "loopa")
    os.symlink("loopa", "loopb")
    os.mkfifo("pipe.mcap")
    os.mkfifo("pipe.jsonl")
    for folder, name in (("fifo_meta", "metadata.yaml"), ("fifo_store", "room_loop.mcap")):
        os.mkdir(folder)  # a ROS 2 bag folder whose metadata or storage file is a pipe
        if name != "metadata.yaml":
            shutil.copy(SAMPLE / "metadata.yaml", folder)
        os.mkfifo(os.path.join(folder, name))
    shutil.copytree(SAMPLE, "with_socket_beside")  # what the bag's reader never opens
    os.mkfifo(os.path.join("with_socket_beside", ".recorder.fifo"))
    long = "a" * 300
    cases = [
        (("run", "with_socket_beside", "-o", "sock_out", "--no-plot"), 0, "objects"),
        (("run", "fifo_meta", "-o", "x"), 3, "named pipe"),
        (("info", "fifo_store"), 3, "named pipe"),
        (("run", SAMPLE, "-o", "loopa"), 6, "symbolic link loop"),
        (("run", "loopa", "-o", "x"), 3, "symbolic link loop"),
        (("info", "loopa"), 3, "symbolic link loop"),
        (("run", SAMPLE, "--detections", "loopa", "-o", "x"), 5, "symbolic link loop"),
        (("info", "pipe.mcap"), 3, "named pipe"),
        (("run", SAMPLE, "--detections", "pipe.jsonl", "-o", "x"), 5, "named pipe"),
        (("detect", SAMPLE, "-m", "pipe.jsonl", "-o", "d.jsonl"), 5, "named pipe"),
        (("run", SAMPLE, "--labels", "pipe.jsonl", "-o", "x"), 2, "named pipe"),
        (("run", SAMPLE, "-o", long), 6, "too long"),
    ]
    for args, code, words in cases:
        # a subprocess with a timeout: a pipe that blocks the open must fail the test, not hang it
        res = subprocess.run(
            [sys.executable, "-m", "objtrack_cli", *map(str, args)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == code, (args, res.stderr)
        assert words in res.stderr and "internal error" not in res.stderr, (args, res.stderr)


# ---------------------------------------------------------------- found by this round's review
def test_a_tilde_the_shell_left_is_the_home_folder_and_protected_as_such(tmp_path, monkeypatch):
    home = tmp_path / "home"
    (home / "precious").mkdir(parents=True)
    (home / "precious" / "file.txt").write_text("keep")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(tmp_path)
    fails(["run", SAMPLE, "--out=~/precious", "-q", "--no-plot"], 6, "--force")
    assert (home / "precious" / "file.txt").read_text() == "keep"
    assert _run("run", SAMPLE, "--out=~/results", "-q", "--no-plot").exit_code == 0
    assert (home / "results" / "objects.json").is_file()


def test_dot_dot_after_a_link_is_where_the_system_says(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "elsewhere" / "dir").mkdir(parents=True)
    (tmp_path / "keepme").mkdir()
    (tmp_path / "keepme" / "f").write_text("mine")
    os.symlink("elsewhere/dir", "link")
    assert _run("run", SAMPLE, "-o", "link/../keepme", "-q", "--no-plot").exit_code == 0
    assert (tmp_path / "keepme" / "f").read_text() == "mine"  # not this one ...
    assert (tmp_path / "elsewhere" / "keepme" / "objects.json").is_file()  # ... but that one


def test_an_output_named_like_a_pattern_cleans_only_its_own_leftovers(tmp_path):
    (tmp_path / ".thesis.old-draft").write_text("mine")
    (tmp_path / ".photos.partial-2019").mkdir()
    assert clean_stale(tmp_path, "*") == []
    assert (tmp_path / ".thesis.old-draft").exists() and (
        tmp_path / ".photos.partial-2019"
    ).exists()


def test_names_beside_the_output_that_only_look_like_its_leftovers_stay(tmp_path, monkeypatch):
    """`run -o maps` removes only temporaries objtrack made (host.pid.token of a dead process):
    a user's `.maps.old-backup/`, `.maps.partial-2024/` or `.maps.old-1` beside it are theirs."""
    monkeypatch.chdir(tmp_path)
    from objtrack_cli.io import outdir

    host = outdir._HOST
    theirs = [".maps.old-backup", ".maps.partial-2024", ".maps.old-1", ".maps.partial-x.12"]
    theirs += [f".maps.old-{host}.\u00b2.x", f".maps.old-{host}.{10**20}.x"]  # not pids
    for name in theirs:
        (tmp_path / name).mkdir()
        (tmp_path / name / "thesis.tex").write_text("mine")
    assert _run("run", SAMPLE, "-o", "maps", "-q", "--no-plot").exit_code == 0
    for name in theirs:
        assert (tmp_path / name / "thesis.tex").read_text() == "mine", name


def test_an_empty_output_folder_keeps_its_mode(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "shared").mkdir(mode=0o2775)
    os.chmod(tmp_path / "shared", 0o2775)
    assert _run("run", SAMPLE, "-o", "shared", "-q", "--no-plot").exit_code == 0
    assert (tmp_path / "shared" / "objects.json").is_file() and (
        tmp_path / "shared" / MARKER
    ).is_file()
    assert os.stat(tmp_path / "shared").st_mode & 0o7777 == 0o2775


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_run_on_a_named_pipe_ends(tmp_path):
    os.mkfifo(tmp_path / "pp")
    res = subprocess.run(
        [sys.executable, "-m", "objtrack_cli", "run", "pp", "-o", "o"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 3 and "named pipe" in res.stderr, res.stderr


@pytest.mark.parametrize("url", ["file:///tmp/x?v2", "file:///tmp/x#a", "file:///tmp/o%00x"])
def test_file_urls_that_name_no_clear_path_are_refused(tmp_path, url):
    fails(["run", SAMPLE, "-o", url, "-q"], 2, "file://")


def test_a_bag_moves_in_only_with_its_ground_truth(tmp_path):
    """simulate checks the sidecar again with the bag: a sidecar someone wrote meanwhile
    keeps both out (the bag is left aside), never a new bag beside an old ground truth."""
    out = tmp_path / "bag"
    sidecar = tmp_path / "bag.gt.json"

    def gt_check():
        sidecar.write_text("someone's notes")  # appears while the bag was rendered
        check_replace(sidecar, False, "file")

    with pytest.raises(OutputError), atomic_output(out, False, together=gt_check) as tmp:
        (tmp / "bag.mcap").write_bytes(b"new")
    assert not out.exists() and (tmp_path / "bag.kept-1" / "bag.mcap").read_bytes() == b"new"
    assert sidecar.read_text() == "someone's notes"


def test_simulate_force_keeps_a_recording_with_a_ground_truth_topic(tmp_path, monkeypatch):
    """`simulate X.bag --format ros1 --force` replaces only a bag objtrack simulated: a real
    recording that happens to have a std_msgs/String /ground_truth topic stays."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    monkeypatch.chdir(tmp_path)
    ts = get_typestore(Stores.ROS1_NOETIC)
    string = ts.types["std_msgs/msg/String"]
    with Writer(tmp_path / "rec.bag") as w:
        c = w.add_connection("/ground_truth", "std_msgs/msg/String", typestore=ts)
        msg = string(data='{"world_frame": "map", "objects": [], "site": "lab"}')
        w.write(c, 1, ts.serialize_ros1(msg, "std_msgs/msg/String"))
    with Writer(tmp_path / "notes.bag") as w:  # objtrack's words, but not its topic
        c = w.add_connection("/notes", "std_msgs/msg/String", typestore=ts)
        msg = string(data='{"written_by": "objtrack simulate", "world_frame": "odom"}')
        w.write(c, 1, ts.serialize_ros1(msg, "std_msgs/msg/String"))
    for name in ("rec.bag", "notes.bag"):
        before = (tmp_path / name).read_bytes()
        res = _run("simulate", name, "--format", "ros1", "--duration", "1", "--force", "-q")
        assert res.exit_code == 6 and "not written by objtrack" in res.output
        assert (tmp_path / name).read_bytes() == before


def test_force_keeps_an_output_folder_that_also_holds_the_users_files(tmp_path, monkeypatch):
    """--force replaces objtrack's output, not what a user put in it: a run folder holding a
    copied model or notes (also one of a version before the marker, known by its run.json)
    is refused, exit 6, every byte kept."""
    monkeypatch.chdir(tmp_path)
    assert _run("run", SAMPLE, "-o", "out", "-q", "--no-plot").exit_code == 0
    (tmp_path / "out" / "notes.txt").write_text("mine")
    legacy = tmp_path / "proj"
    legacy.mkdir()
    (legacy / "run.json").write_text('{"versions": {"objtrack": "0.0.1"}}')
    (legacy / "thesis.tex").write_text("mine")
    for folder in ("out", "proj"):
        before = {p: p.read_bytes() for p in (tmp_path / folder).iterdir()}
        res = _run("run", SAMPLE, "-o", folder, "--force", "-q", "--no-plot")
        assert res.exit_code == 6 and "did not write" in res.output, res.output
        assert {p: p.read_bytes() for p in (tmp_path / folder).iterdir()} == before
    (tmp_path / "out" / "notes.txt").unlink()  # objtrack's own files only: replaced
    (tmp_path / "out" / ".DS_Store").write_bytes(b"\0")  # and what a file browser leaves
    assert _run("run", SAMPLE, "-o", "out", "--force", "-q", "--no-plot").exit_code == 0


@pytest.mark.parametrize("out", [".", "./", "/", "", ".."])
def test_simulate_into_a_folder_not_a_name_is_refused(tmp_path, monkeypatch, out):
    """`simulate .` (or /, '', ..) names no bag: exit 6 saying so (it was an internal error
    from the ground truth's name), nothing written."""
    monkeypatch.chdir(tmp_path)
    fails(["simulate", out, "--duration", "1", "-q"], 6, "name the bag to write")
    assert list(tmp_path.iterdir()) == []


def test_outputs_blocked_by_a_file_or_a_link_say_so(tmp_path, monkeypatch):
    """`-o notes.txt/x` names the file in the way (mkdir said only "File exists"); a symbolic
    link at -o is refused as one at once, not first as "exists; pass --force"."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    fails(["run", SAMPLE, "-o", "notes.txt/x", "-q"], 6, "is a file, not a folder")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    fails(["run", SAMPLE, "-o", "dangling", "-q"], 6, "is a symbolic link")
    assert (tmp_path / "notes.txt").read_text() == "mine" and (tmp_path / "dangling").is_symlink()


def test_simulate_force_keeps_other_recordings_in_the_bag_folder(tmp_path, monkeypatch):
    """A ROS 2 bag folder `s` holds s.mcap (or s.db3): only that bag is simulate's. A recording
    copied in beside it, another .mcap or .db3, is the user's: --force is refused, exit 6,
    every byte kept (it was deleted with the folder)."""
    monkeypatch.chdir(tmp_path)
    small = ("--width", "32", "--height", "32", "--duration", "0.5", "-q")
    assert _run("simulate", "s", *small).exit_code == 0
    for name in ("robot_recording.mcap", "other.db3"):
        mine = tmp_path / "s" / name
        mine.write_bytes(b"a recording")
        before = {p.name: p.read_bytes() for p in (tmp_path / "s").iterdir()}
        res = _run("simulate", "s", *small, "--force")
        assert res.exit_code == 6 and name in res.output, res.output
        assert {p.name: p.read_bytes() for p in (tmp_path / "s").iterdir()} == before
        mine.unlink()
    res = _run("simulate", "s", *small, "--force", "--format", "ros2-db3")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [
        ".objtrack",
        "metadata.yaml",
        "s.db3",
    ]


@pytest.mark.parametrize("existing", ["empty folder", "old output"])
def test_a_stop_during_the_final_renames_acts_after_them(tmp_path, monkeypatch, existing):
    """Ctrl-C landing between the renames that put the results in place (into an empty
    folder entry by entry, or the old output set aside and the new one put there) acts after
    them: the output is whole, new, with nothing of the old one left beside it (it was half
    an output, or the old one half deleted, under 'no partial results were left')."""
    import signal

    import objtrack_cli.io.outdir as outdir

    out = tmp_path / "out"
    out.mkdir()
    if existing == "old output":
        (out / MARKER).write_text('{"written_by": "objtrack", "command": "run"}\n')
        (out / "objects.json").write_text("old")
    real = os.rename
    calls = []

    def rename(src, dst):
        real(src, dst)
        calls.append(dst)
        if len(calls) == 1:
            signal.raise_signal(signal.SIGINT)  # lands right after the first rename

    def stop(_signum, _frame):
        raise KeyboardInterrupt

    monkeypatch.setattr(outdir.os, "rename", rename)
    old = signal.signal(signal.SIGINT, stop)
    try:
        with (
            pytest.raises(KeyboardInterrupt),
            atomic_output(out, force=True, marker={"command": "run"}) as work,
        ):
            for name in ("objects.json", "run.json", "decisions.jsonl"):
                (work / name).write_text("new")
    finally:
        signal.signal(signal.SIGINT, old)
    assert len(calls) >= 2  # the renames all happened before the stop
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [MARKER, "objects.json", "run.json", "decisions.jsonl"]
    )
    assert (out / "objects.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_results_move_into_an_empty_mount_point(tmp_path, monkeypatch):
    """An empty folder that is a mount point (another file system than its parent, where the
    temporary is): a rename into it fails with EXDEV, and the run ended in .kept-1; the
    results are copied in instead."""
    import objtrack_cli.io.outdir as outdir

    out = tmp_path / "mnt"
    out.mkdir()
    real = os.rename

    def rename(src, dst):
        if Path(dst).parent == out:
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        real(src, dst)

    monkeypatch.setattr(outdir.os, "rename", rename)
    with atomic_output(out, force=False, marker={"command": "run"}) as work:
        (work / "objects.json").write_text("new")
        (work / "sub").mkdir()
        (work / "sub" / "x").write_text("x")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "objects.json", "sub"]
    assert (out / "sub" / "x").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mnt"]


def test_a_copy_into_a_mount_point_that_fails_leaves_it_empty(tmp_path, monkeypatch):
    """The copy into an empty mount point runs first into a temporary inside it: a full disk
    halfway leaves the mount point empty and every result kept aside whole (it left one whole
    file, one half file and no marker in the output)."""
    import objtrack_cli.io.outdir as outdir

    out = tmp_path / "mnt"
    out.mkdir()
    monkeypatch.setattr(outdir, "_other_file_system", lambda a, b: True)
    real, copies = shutil.copy2, []

    def copy2(src, dst, **kw):
        copies.append(dst)
        if len(copies) == 2:
            Path(dst).write_bytes(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst, **kw)

    monkeypatch.setattr(outdir.shutil, "copy2", copy2)
    with (
        pytest.raises(OutputError, match="they are in"),
        atomic_output(out, force=False, marker={"command": "run"}) as work,
    ):
        for name in ("a.json", "b.json", "c.json"):
            (work / name).write_text("x" * 100)
    assert list(out.iterdir()) == []
    kept = tmp_path / "mnt.kept-1"
    assert sorted(p.name for p in kept.iterdir()) == [MARKER, "a.json", "b.json", "c.json"]
    assert all((kept / n).read_text() == "x" * 100 for n in ("a.json", "b.json", "c.json"))


def test_a_long_output_name_gets_temporaries_the_file_system_takes(tmp_path):
    """An output named with 240 characters is legal; its temporary beside it
    (`.NAME.partial-HOST.PID.TOKEN`) was not: exit 6 'File name too long'. The temporary
    carries a cut name with a hash, and the output its full name."""
    from objtrack_cli.io.outdir import atomic_output, clean_stale

    name = "b" * 240
    with atomic_output(tmp_path / name, force=False) as tmp:
        (tmp / "objects.json").write_text("{}")
        assert len(tmp.name.encode()) <= 255
    assert (tmp_path / name / "objects.json").exists()
    assert clean_stale(tmp_path, name) == []
