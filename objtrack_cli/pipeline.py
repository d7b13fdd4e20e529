"""Wiring only: bag -> frames -> detections -> observations -> decisions -> sinks."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import platform
import queue
import re
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, closing, contextmanager
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TypeVar

import numpy as np

from objtrack_cli import __version__, interrupts
from objtrack_cli.config import DetectionOptions, RunSettings
from objtrack_cli.core.lift import lift_detections
from objtrack_cli.core.objmap import ObjectMap
from objtrack_cli.core.params import MapParams, parse_up
from objtrack_cli.core.types import Detection
from objtrack_cli.core.up import Up, estimate_up, surface_normals
from objtrack_cli.errors import BagError, DetectorError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.frames import Frame, FrameSource
from objtrack_cli.io.inputs import check_input, path_text
from objtrack_cli.io.labels import COCO80, read_labels
from objtrack_cli.io.outdir import atomic_output
from objtrack_cli.io.recorded import RecordedDetections, detection_topics, from_jsonl, from_topic
from objtrack_cli.io.writers import (
    DecisionLog,
    McapSink,
    benchbot_map,
    decision_rows,
    write_json,
)
from objtrack_cli.plot_process import MapPlotter

Progress = Callable[[int, int, int], None]  # frames done, frames planned, objects reported
T = TypeVar("T")


@dataclass
class DetectionSource:
    """Where a frame's detections come from, and whether it needs the colour image.

    `prepare(frame)` runs in the reading thread (a detector's preprocessing) and its result
    is handed to `fn(frame, prepared)`, which runs in the network's thread for a detector and
    in the reading thread for recorded detections (frames_with_detections)."""

    describe: str
    class_names: list[str]
    needs_rgb: bool
    fn: Callable[[Frame, object], list[Detection] | None]
    detector: object = None
    problems: Counter = field(default_factory=Counter)
    prepare: Callable[[Frame], object] | None = None
    recorded: RecordedDetections | None = None  # detections read from a file or a topic


def load_model(opts: DetectionOptions):
    from objtrack_cli.io.detectors import load_detector

    return load_detector(
        opts.model,
        opts.model_format,
        labels=opts.labels,
        score_threshold=opts.score_threshold,
        nms_iou=opts.nms_iou,
        threads=opts.threads,
    )


def in_background(fn: Callable[..., T], *args) -> Future[T]:
    """Start fn(*args) in a thread now; `.result()` waits for it and re-raises its error.

    For setup work that releases the GIL and does not touch the bag (onnxruntime building
    its session, hashing the input), so that it overlaps opening the bag and pass 1 of the
    sync instead of adding to them."""
    pool = ThreadPoolExecutor(1, thread_name_prefix="objtrack-setup")
    try:
        return pool.submit(fn, *args)
    finally:
        pool.shutdown(wait=False)


def open_detections(
    bag: Bag,
    opts: DetectionOptions,
    model=None,
    camera_frame: str = "",
    other_cameras: set[str] | frozenset[str] = frozenset(),
) -> DetectionSource:
    """Detections for the bag's frames: from `model` (loaded from opts when not given), a
    JSONL file, or a recorded topic (its messages for `other_cameras`, the frames of the bag's
    other image topics, left out: they are not for the colour images, `camera_frame`)."""
    labels = read_labels(opts.labels) if opts.labels else None
    if opts.model:
        det = model if model is not None else load_model(opts)
        return DetectionSource(
            f"model {opts.model} ({det.layout})",
            det.class_names,
            True,
            lambda _f, prepared: det.detect(prepared),
            det,
            prepare=lambda f: det.prepare(f.bgr),
        )
    if opts.detections:
        rec = from_jsonl(opts.detections, labels)
    else:
        topic = opts.detections_topic
        reason = "given by --detections-topic"
        if topic is None:
            topics = detection_topics(bag)
            if not topics:
                raise DetectorError(
                    f"{bag.path}: no detections to use: the bag has no vision_msgs/Detection2DArray topic; "
                    "pass --model MODEL.onnx, --detections FILE.jsonl or --detections-topic TOPIC"
                )
            # Prefer a recorded real detector over a simulated one (`simulate` writes
            # /detections/sim; a `simple_dets` is not one); otherwise the first by name.
            real = [t for t in topics if not _simulated_topic(t)]
            topic = (real or topics)[0]
            reason = (
                "the only detections topic"
                if len(topics) == 1
                else f"chosen among {', '.join(topics)} (pass --detections-topic to pick)"
            )
        rec = from_topic(bag, topic, labels, camera_frame, other_cameras)
        rec.source += f" ({reason})"
    names = labels or list(COCO80)
    src = DetectionSource(
        rec.source,
        names,
        False,
        lambda f, _: rec.for_stamp(f.stamp_ns, int(opts.match_tolerance_ms * 1e6)),
        None,
        rec.problems,
        recorded=rec,
    )
    return src


def _simulated_topic(topic: str) -> bool:
    """A detections topic named as a simulated detector's: `sim` as a word of its last part."""
    return "sim" in re.split(r"[^a-z0-9]+", topic.rsplit("/", 1)[-1].lower())


@contextmanager
def opened(
    bag_path: Path, settings: RunSettings, strict: bool = False
) -> Iterator[tuple[Bag, FrameSource, DetectionSource]]:
    """The bag, its synchronised frames and their detections; a model loads meanwhile.
    `strict`: a damaged MCAP chunk stops the run (exit 3) instead of being dropped."""
    model = in_background(load_model, settings.detection) if settings.detection.model else None
    with Bag(bag_path, strict=strict) as bag:
        if model is not None and model.done():
            model.result()  # a model that failed to load stops the run before pass 1
        source = FrameSource(bag, settings.streams)
        detector = interrupts.result(model) if model is not None else None
        dets = open_detections(
            bag,
            settings.detection,
            detector,
            source.streams.camera_frame,
            source.other_camera_frames(),
        )
        try:
            _refuse_detections_of_another_bag(dets, source, settings.detection)
            _refuse_detections_of_another_size(dets, source)
            if dets.recorded is not None:  # each frame its own detections, once
                tol = int(settings.detection.match_tolerance_ms * 1e6)
                dets.recorded.pair_frames(source.colour_stamps, tol)
            yield bag, source, dets
        finally:
            if dets.recorded is not None:
                dets.recorded.close()


def _refuse_detections_of_another_bag(
    dets: DetectionSource, source: FrameSource, opts: DetectionOptions
) -> None:
    """Recorded detections none of whose stamps is near a frame of this bag belong to another
    bag (or another clock): a map of nothing, said before any work (exit 5)."""
    rec, stamps = dets.recorded, source.plan.stamps
    tol = int(opts.match_tolerance_ms * 1e6)
    span = rec.span() if rec is not None else None
    if span is None or not len(stamps) or rec.matched(stamps, tol):
        return

    def when(a: int, b: int) -> str:
        return f"{a / 1e9:.3f}-{b / 1e9:.3f} s"

    first, last = span
    raise DetectorError(
        f"{rec.source}: no detections within {opts.match_tolerance_ms:g} ms of any frame of "
        f"{source.bag.path}: they are stamped {when(first, last)}, the frames "
        f"{when(int(stamps[0]), int(stamps[-1]))} (detections of another bag?)"
    )


def _refuse_detections_of_another_size(dets: DetectionSource, source: FrameSource) -> None:
    """A detections file whose lines say their boxes are for images of another size than
    this bag's frames (`detect` on another resolution, or on another camera of the bag whose
    stamps match) would be lifted at the wrong pixels: said before any work (exit 5)."""
    rec = dets.recorded
    if rec is None or not rec.sizes or source.size is None:
        return
    other = {s: n for s, n in rec.sizes.items() if s != tuple(source.size)}
    if not other:
        return
    w, h = source.size
    said = ", ".join(f"{n} for {a}x{b}" for (a, b), n in sorted(other.items(), key=lambda x: -x[1]))
    raise DetectorError(
        f"{rec.source}: its lines say their boxes are for images of another size ({said}), "
        f"but the frames of {source.bag.path} ({source.streams.rgb}) are {w}x{h}: detections "
        "of another camera or resolution; run `objtrack detect` on this bag, or pass the "
        "--rgb-topic they were made on"
    )


def _reusable(parameters: dict) -> dict:
    """The settings as run.json keeps them for `--config OUT/run.json`: the model, labels and
    detections files as absolute paths. As typed (relative to where the run was started), a
    run.json reused from another folder read another file of that name, or none."""
    detection = dict(parameters["detection"])
    for key in ("model", "labels", "detections"):
        value = detection.get(key)
        if isinstance(value, str) and value and "://" not in value:
            detection[key] = os.path.abspath(os.path.expanduser(value))
    return {**parameters, "detection": detection}


def reader_warnings(bag: Bag, source: FrameSource) -> list[str]:
    """What the reader met (damaged chunks, a file cut short, a bare .db3 of a split bag) and
    what the streams could not honour (a distortion model): the summary line's warnings."""
    notes = source.streams.notes
    return bag.warnings + [n.removeprefix("warning: ") for n in notes if n.startswith("warning:")]


def file_digest(path: Path) -> dict:
    """Size and sha256 of a bag (every file of a ROS2 folder); big files hash head and tail.
    A file that cannot be read (unreadable, gone meanwhile: the bag's reader may never need
    it) leaves the digest out and says why, rather than failing a run that has finished."""
    h = hashlib.sha256()
    size = 0
    partial = False
    try:
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for p in files:
            n = p.stat().st_size
            size += n
            with p.open("rb") as f:
                if n <= 64 << 20:
                    _hash_blocks(h, f, n)
                else:  # in 1 MiB blocks: not 16 MiB at once in memory
                    partial = True
                    _hash_blocks(h, f, 16 << 20)
                    f.seek(n - (16 << 20))
                    _hash_blocks(h, f, 16 << 20)
    except OSError as err:
        where = path_text(err.filename) if err.filename else path_text(path)
        return {"path": path_text(path), "sha256": None, "digest_error": f"{where}: {err.strerror}"}
    return {
        "path": path_text(path),
        "bytes": size,
        "sha256": h.hexdigest(),
        "digest_of": "first and last 16 MiB of large files" if partial else "all bytes",
    }


def _hash_blocks(h, f, size: int) -> None:
    while size > 0:
        block = f.read(min(size, 1 << 20))
        if not block:
            return
        h.update(block)
        size -= len(block)


def versions() -> dict:
    out = {"objtrack": __version__, "python": platform.python_version()}
    for dist in (
        "rosbags",
        "mcap",
        "numpy",
        "scipy",
        "onnxruntime",
        "opencv-python-headless",
        "foxglove-sdk",
        "typer",
        "matplotlib",
    ):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def decoded(source: FrameSource, need_rgb: bool, need_depth: bool = True) -> Iterator[Frame]:
    """Frames with the images asked for decoded now; a frame whose image cannot be decoded is
    counted as a drop and skipped (a broken image drops its frame, not the run)."""
    from objtrack_cli.errors import DecodeError

    for frame in source:
        try:
            if need_depth:
                frame.depth  # noqa: B018 - property access decodes
        except DecodeError as err:
            source.drops[f"depth decode: {err}"] += 1
            continue
        try:
            if need_rgb:
                frame.bgr  # noqa: B018
        except DecodeError as err:
            source.drops[f"colour decode: {err}"] += 1
            continue
        yield frame


class _Failed:
    def __init__(self, err: BaseException) -> None:
        self.err = err


def read_ahead(items: Iterator[T], depth: int = 2, linger_s: float = 0.0) -> Iterator[T]:
    """The same items (frames), made up to `depth` ahead in a thread.

    onnxruntime and OpenCV's decoders release the GIL, so with two cores or more the next
    frame's bag read and JPEG/depth decode run while the network works on this one, instead
    of adding to it. Order and content are unchanged; an error in the thread is raised here,
    at the item where it happened. Close the generator (or exhaust it) to stop the thread;
    the thread closes `items` when it stops, so stages chained this way stop together.

    Closing waits for the thread to stop, except after a Ctrl-C or SIGTERM, when it waits at
    most `linger_s`: a thread may be stuck for ever on a lock the signal left taken (see
    interrupts.result). The network's stage lingers: an onnxruntime session destroyed while
    a thread is still inside its run aborts the process ("terminate called without an
    active exception", exit 134), and one network call ends well within the bound.
    """
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def hand(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not hand(item):
                    return
            hand(done)
        except BaseException as err:  # handed over to the consumer, raised there
            hand(_Failed(err))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    worker = threading.Thread(target=produce, name="objtrack-read-ahead", daemon=True)
    worker.start()
    try:
        while True:
            try:
                item = q.get(timeout=interrupts.POLL_S)
            except queue.Empty:
                interrupts.check()  # the worker may be stuck on a lock a swallowed Ctrl-C left
                continue
            if item is done:
                return
            if isinstance(item, _Failed):
                raise item.err
            yield item
    finally:
        stop.set()
        while worker.is_alive():
            if interrupts.requested:  # a stop: the thread gets `linger_s` more, no longer
                worker.join(linger_s)
                break
            worker.join(interrupts.POLL_S)


NETWORK_LINGER_S = 5.0  # how long a stopped run waits for the network's current call


def _detected(
    staged: Generator[tuple[Frame, object], None, None], dets: DetectionSource, timing: Counter
) -> Generator[tuple[Frame, list[Detection] | None], None, None]:
    """Each frame with what `dets` gives for it, the time that takes counted as `detect_s`.
    Closing this closes `staged` (and so stops its thread, when it is `read_ahead`'s)."""
    with closing(staged):
        for frame, prepared in staged:
            t0 = time.perf_counter()
            got = dets.fn(frame, prepared)
            timing["detect_s"] += time.perf_counter() - t0
            yield frame, got


def frames_with_detections(
    source: FrameSource,
    dets: DetectionSource,
    timing: Counter,
    need_rgb: bool = False,
    need_depth: bool = True,
    undistort: bool = True,
) -> Iterator[tuple[Frame, list[Detection]]]:
    """Synchronised, decoded frames with their detections (colour decoded when the detector
    or `need_rgb` asks for it), made ahead of the caller in threads: reading, decoding and a
    detector's preprocessing in one, the network in a second (so with two cores the network
    runs while this thread lifts, maps and writes the frame before), recorded detections
    looked up in the first. `detect_s` in `timing` counts the network and its decoding (or the
    look-up), `read_s` the caller's waits for a frame, which the threads did not hide: the two
    overlap. `undistort`: detections moved into the pinhole image the depth and K describe
    (io/distortion.py), as the lift needs them; `detect` saves them as the detector gave them."""
    frames = decoded(source, dets.needs_rgb or need_rgb, need_depth)
    prepare = dets.prepare
    staged = ((f, prepare(f) if prepare else None) for f in frames)
    if dets.detector is not None:  # a network: a thread of its own, fed by the reading one
        detected = read_ahead(
            _detected(read_ahead(staged), dets, timing), linger_s=NETWORK_LINGER_S
        )
    else:
        detected = read_ahead(_detected(staged, dets, timing))
    with closing(detected) as it:
        while True:
            t0 = time.perf_counter()
            item = next(it, None)
            if item is None:
                return
            timing["read_s"] += time.perf_counter() - t0
            frame, got = item
            if got is None:
                dets.problems["frames without a detections message"] += 1
                got = []
            n_names = len(dets.class_names)
            unnamed = sum(  # named by labels.name_of's fallback, not by the source
                1
                for d in got
                if not 0 <= d.class_id < n_names and d.class_name == f"class_{d.class_id}"
            )
            if unnamed:  # kept as class_<id>, a class of its own, and said
                dets.problems[f"detections with a class id outside the {n_names} labels"] += unnamed
            if undistort:
                got = frame.undistorted(got)
            interrupts.check()  # a Ctrl-C a finalizer swallowed still stops the run here
            yield frame, got


UP_FRAMES = 15  # frames whose depth surfaces say which way is up (see core/up.py)


def settle_up(
    params: MapParams, frames: Iterator[tuple[Frame, list[Detection]]]
) -> tuple[Up, Iterator[tuple[Frame, list[Detection]]]]:
    """The world's up for this bag, and the same frames: `--up` when given, else estimated from
    the first UP_FRAMES frames (their camera orientation and depth surfaces), which are held
    back meanwhile and handed on first."""
    given = parse_up(params.up)
    if given is not None:
        return Up(given, "given", f"up = {params.up}"), frames
    head = list(itertools.islice(frames, UP_FRAMES))
    normals = [surface_normals(f.depth, f.K, f.T_world_cam) for f, _ in head]
    up = estimate_up([f.T_world_cam for f, _ in head], np.concatenate(normals) if normals else None)
    return up, itertools.chain(head, frames)


@dataclass
class OutputOptions:
    force: bool = False
    with_images: bool = False
    plot: bool = True
    benchbot: bool = False
    strict: bool = False  # damaged MCAP chunks are an error (exit 3), not dropped frames


def run_bag(
    bag_path: Path,
    out: Path,
    settings: RunSettings,
    outputs: OutputOptions,
    progress: Progress | None = None,
    shown: tuple[str, str] | None = None,
) -> dict:
    """The main job for one bag; writes OUT atomically and returns the summary.

    `shown`: the (bag, output) to record instead of the local paths, for a bag copied here
    from a URL and an output uploaded after (remote.py)."""
    started = time.perf_counter()
    timing: Counter = Counter()
    # before the digest's thread opens it: a named pipe would block that thread for ever
    check_input(bag_path, "", BagError, folders=True)
    digest = in_background(file_digest, Path(bag_path))
    plotter = MapPlotter() if outputs.plot else None  # imports matplotlib meanwhile
    try:
        return _run_bag(
            bag_path, out, settings, outputs, progress, started, timing, digest, plotter, shown
        )
    finally:
        if plotter is not None:
            plotter.close()


def _run_bag(
    bag_path: Path,
    out: Path,
    settings: RunSettings,
    outputs: OutputOptions,
    progress: Progress | None,
    started: float,
    timing: Counter,
    digest: Future,
    plotter: MapPlotter | None,
    shown: tuple[str, str] | None = None,
) -> dict:
    bag_name, out_name = (path_text(p) for p in shown or (bag_path, out))
    det_opts = settings.detection
    inputs = [Path(bag_path)]
    inputs += [Path(p) for p in (det_opts.model, det_opts.labels, det_opts.detections) if p]
    marker = {"written_by": "objtrack", "version": __version__, "command": "run"}
    with (
        atomic_output(out, outputs.force, inputs, marker=marker) as tmp,
        opened(bag_path, settings, outputs.strict) as (bag, source, dets),
    ):
        log = DecisionLog(tmp / "decisions.jsonl")
        s = source.streams
        about = {
            "objtrack": __version__,
            "bag": bag_name,
            "preset": settings.preset,
            "detections": dets.describe,
            "parameters": json.dumps(settings.to_dict(), sort_keys=True),
        }
        with ExitStack() as opening:  # a full disk, a file size limit: the log is closed too
            opening.callback(log.close)
            mcap = McapSink(
                tmp / "objtrack.mcap", s.world_frame, s.camera_frame, outputs.with_images, about
            )
            opening.pop_all()
        timing["setup_s"] = time.perf_counter() - started
        total = len(source)
        if progress:
            progress(0, total, 0)
        frames = frames_with_detections(source, dets, timing, need_rgb=outputs.with_images)
        failed = True
        try:
            mapped = _map_frames(
                frames, settings, dets, log, mcap, outputs, progress, total, timing
            )
            failed = False
        finally:
            with ExitStack() as closing_all:  # each closed even when another fails (disk full)
                closing_all.callback(mcap.close, failed)
                closing_all.callback(log.close)
                frames.close()  # stops the read-ahead thread before the bag closes
        t0 = time.perf_counter()
        objects = mapped.omap.snapshot()
        write_json(
            tmp / "objects.json",
            {"world_frame": s.world_frame, "objects": [o.to_dict(s.world_frame) for o in objects]},
        )
        if outputs.benchbot:
            bb = benchbot_map(objects, dets.class_names, environment=path_text(Path(bag_path).name))
            write_json(tmp / "benchbot.json", bb)
        timing["write_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if plotter is not None:
            plotter.save(
                tmp / "map.png",
                mapped.trajectory,
                objects,
                title=f"{path_text(bag_path.name)}: {plural(len(objects), 'object')}, "
                f"preset {settings.preset}",
                frame=s.world_frame,
                up=mapped.up.vector,
                gt=ground_truth_boxes(bag_path),
                colours=mcap.palette.assigned,  # as the 3D panel colours them
            )
        timing["plot_s"] += time.perf_counter() - t0
        names = (bag_name, out_name)
        run = _run_record(
            bag, source, dets, settings, mapped, len(objects), names, started, digest, timing
        )
        write_json(tmp / "run.json", run)
    return run["summary"]


@dataclass
class _Mapped:
    """What the frame loop leaves behind: the map, the world's up, the camera path and the
    counts run.json reports."""

    omap: ObjectMap
    up: Up
    trajectory: list[list[float]]
    actions: Counter
    detections: int
    frames: int
    skipped: Counter = field(default_factory=Counter)  # reason -> detections


def _map_frames(
    frames: Iterator[tuple[Frame, list[Detection]]],
    settings: RunSettings,
    dets: DetectionSource,
    log: DecisionLog,
    mcap: McapSink,
    outputs: OutputOptions,
    progress: Progress | None,
    total: int,
    timing: Counter,
) -> _Mapped:
    """Each frame's detections lifted, the map updated, the decisions and the frame written;
    the camera path written last."""
    up, stream = settle_up(settings.params, frames)
    omap = ObjectMap(settings.params, dets.class_names, up=up.vector)
    actions: Counter = Counter()
    skipped: Counter = Counter()  # why detections could not be used
    path = array("d")  # camera positions, x y z per frame (24 bytes a frame on long bags)
    first_ns = n_det = done = 0
    for frame, detections in stream:
        t0 = time.perf_counter()
        camera = frame.camera
        observations, reasons = lift_detections(
            detections,
            frame.depth,
            camera,
            settings.params,
            frame.index,
            frame.stamp_ns,
            up.vector,
        )
        decisions = omap.update(
            observations,
            camera,
            frame_index=frame.index,
            stamp_ns=frame.stamp_ns,
            reasons=reasons,
            depth=frame.depth,
        )
        t1 = time.perf_counter()
        distances = [o.distance if o is not None else None for o in observations]
        rows = decision_rows(frame.index, frame.stamp_ns, detections, decisions, distances)
        log.write(rows)
        jpeg = _jpeg(frame) if outputs.with_images else None
        reported = omap.snapshot()
        mcap.write_frame(frame.stamp_ns, camera, detections, rows, reported, jpeg)
        t2 = time.perf_counter()
        timing["map_s"] += t1 - t0
        timing["write_s"] += t2 - t1
        actions.update(d.action for d in decisions)
        skipped.update(d.reason for d in decisions if d.action == "skipped")
        n_det += len(detections)
        path.extend(camera.T_world_cam[:3, 3].tolist())
        if not done:
            first_ns = frame.stamp_ns
        done += 1
        if progress:
            progress(done, total, len(reported))
    trajectory = np.frombuffer(path, dtype=np.float64).reshape(-1, 3).tolist()
    if trajectory:
        mcap.write_camera_path(first_ns, trajectory)
    return _Mapped(omap, up, trajectory, actions, n_det, done, skipped)


def _run_record(
    bag: Bag,
    source: FrameSource,
    dets: DetectionSource,
    settings: RunSettings,
    mapped: _Mapped,
    n_objects: int,
    names: tuple[str, str],
    started: float,
    digest: Future,
    timing: Counter,
) -> dict:
    """run.json: the summary a command prints (`names`: the bag and output as shown), the
    parameters, the inputs' digests, versions, the bag, the streams' report, the up, the
    timings."""
    elapsed = time.perf_counter() - started
    report = source.report()
    done = mapped.frames
    summary = {
        "bag": names[0],
        "out": names[1],
        "frames": done,
        "frames_planned": len(source),
        "frames_dropped": sum(source.drops.values()),
        "detections": mapped.detections,
        "objects": n_objects,
        "tentative_objects": len(mapped.omap.snapshot(tentative=True)) - n_objects,
        "decisions": dict(sorted(mapped.actions.items())),
        "seconds": round(elapsed, 3),
        "frames_per_second": round(done / elapsed, 2) if elapsed > 0 else None,
        "detections_source": dets.describe,
        "detection_problems": dict(sorted(dets.problems.items())),
        # What the reader met (damaged chunks, a bare .db3 of a split bag) and what the
        # streams could not honour (a distortion model): said on the summary line too.
        "warnings": reader_warnings(bag, source)
        + no_frames(done, source.drops)
        + mostly_dropped(
            done,
            source.drops,
            source.counts.get("depth"),
            source.depth_slower,
            source.counts.get("rgb"),
        )
        + mostly_skipped(mapped.skipped, mapped.detections),
    }
    run = {
        "summary": summary,
        "parameters": _reusable(settings.to_dict()),
        "inputs": [{**interrupts.result(digest), "path": names[0]}],
        "versions": versions(),
        "bag": {
            "kind": bag.kind,
            "warnings": bag.warnings,
            "topics": {
                t: {"type": i.msgtype, "count": i.count} for t, i in sorted(bag.topics.items())
            },
        },
        "sync": report,
        "up": mapped.up.to_dict(),
        "detection_problems": dict(sorted(dets.problems.items())),
        "timings_s": {k: round(v, 4) for k, v in sorted(timing.items())},
    }
    if dets.detector is not None:
        run["detector_timing_s"] = {
            k: round(v, 4) if isinstance(v, float) else v for k, v in dets.detector.timing.items()
        }
    return run


def ground_truth_boxes(bag_path: Path) -> list[dict] | None:
    """The boxes of a `<bag>.gt.json` sidecar beside the bag, for map.png; None when there is
    none or it cannot be read (the map is drawn without)."""
    from objtrack_cli.errors import ConfigError
    from objtrack_cli.evaluation import find_gt, load_gt

    path = find_gt(Path(bag_path))
    if path is None:
        return None
    try:
        return [{"aabb": g.aabb.tolist(), "class": g.class_name} for g in load_gt(path)]
    except ConfigError:
        return None


def _jpeg(frame: Frame) -> bytes:
    import cv2

    # The pinhole image: the annotations drawn over it are in the undistorted image.
    ok, buf = cv2.imencode(".jpg", frame.pinhole_bgr(), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return buf.tobytes() if ok else b""


def plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def no_frames(done: int, drops: Counter) -> list[str]:
    """A run that used no frame says why, on the summary line, not only in run.json."""
    if done or not drops:
        return []
    why = ", ".join(f"{n} x {reason}" for reason, n in drops.most_common(2))
    return [f"no frame could be used ({why}; all reasons in run.json)"]


def mostly_dropped(
    done: int,
    drops: Counter,
    depth_images: int | None = None,
    depth_slower: bool = False,
    colour_images: int | None = None,
) -> list[str]:
    """More than half the frames dropped (but not all: that is `no_frames`): the main reason,
    and the flag that may help. Colour at twice the depth's rate leaves half the colour images
    without depth by design (every depth image used): said as such, with no flag. Frames are
    colour images (`colour_images`); drops of pose or depth messages are no frames."""
    frame_drops = Counter(
        {w: k for w, k in drops.items() if "pose message" not in w and "depth message" not in w}
    )
    n = sum(frame_drops.values()) if colour_images is None else max(colour_images - done, 0)
    if not done or n <= done or not frame_drops:
        return []
    why, most = frame_drops.most_common(1)[0]
    hint = ""
    if why.startswith("no depth within") and depth_slower and depth_images is not None:
        return [
            f"{n} of {n + done} frames have no depth: {depth_images} depth images for "
            f"{n + done} colour images (depth at a lower rate: the colour images between depth "
            "images are left out)"
        ]
    if why.startswith("pose gap"):
        hint = " (--max-pose-gap-ms, or --world-frame odom where map -> odom is slow)"
    elif why.startswith("no pose at stamp"):
        hint = " (the poses do not cover these frames: --pose-topic, --world-frame)"
    elif why.startswith("no depth within"):
        hint = " (--sync-tolerance-ms, --depth-offset-ms)"
    return [f"{n} of {n + done} frames dropped, {most} x {why}{hint}"]


def mostly_skipped(skipped: Counter, detections: int) -> list[str]:
    """A run that could use almost none of its detections looks like an empty room; say why
    (most often no depth in the boxes: a dead depth stream, or depth in another unit)."""
    n = sum(skipped.values())
    if detections < 10 or n < 0.5 * detections:
        return []
    why, most = skipped.most_common(1)[0]
    hint = ""
    if why.startswith("no valid depth"):
        hint = " (no depth in the boxes: is the depth stream dead, or in another unit?)"
    return [f"{n} of {detections} detections could not be used: {most} x {why}{hint}"]


def summary_line(summary: dict, prefix: str = "", width: int = 80) -> str:
    """What a run did, wrapped between words to `width` columns (continuation lines indented),
    then its warnings, one each."""
    import textwrap

    d = summary["decisions"]
    dropped = f" ({summary['frames_dropped']} dropped)" if summary["frames_dropped"] else ""
    tentative = (
        f" (+{summary['tentative_objects']} tentative)" if summary["tentative_objects"] else ""
    )
    actions = ", ".join(
        f"{d[a]} {a}" for a in ("inserted", "replaced", "kept", "skipped", "merged") if d.get(a)
    )
    rate = summary["frames_per_second"]
    text = (
        f"{prefix}{Path(summary['bag']).name}: {plural(summary['frames'], 'frame')}{dropped}, "
        f"{plural(summary['detections'], 'detection')} -> "
        f"{plural(summary['objects'], 'object')}{tentative}; {actions or 'no decisions'}; "
        f"{summary['seconds']:.1f} s"
        + (f", {rate:.1f} frames/s" if rate else "")
        + f" -> {summary['out']}"
    )
    warnings = list(summary.get("warnings") or [])
    problems = summary.get("detection_problems") or {}
    if problems:
        warnings.insert(0, ", ".join(f"{n} x {why}" for why, n in problems.items()))

    def wrap(line: str, indent: str = "  ") -> str:
        return textwrap.fill(
            line, width, subsequent_indent=indent, break_long_words=False, break_on_hyphens=False
        )

    # One line (wrapped) for what was done, then one per warning: easier to read than one
    # run-on paragraph, and a script can still take the first line.
    return "\n".join([wrap(text), *(wrap(f"  warning: {w}", "    ") for w in warnings)])
