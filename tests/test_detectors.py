"""Detectors: the real ONNX models on real images, exact decoding of each layout, recorded detections."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from conftest import FIXTURES, PICODET, TUM, YOLOX, need
from onnx import TensorProto, helper, numpy_helper

from objtrack_cli.errors import DetectorError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.bagwriter import BagWriter
from objtrack_cli.io.detectors import load_detector
from objtrack_cli.io.recorded import detection_to_json, from_jsonl, from_topic


def real_images():
    imgs = [cv2.imread(str(need(TUM) / "raw_imgs" / f"{i:04d}_rgb_raw.jpg")) for i in (0, 20, 40)]
    with Bag(need(FIXTURES / "spot_ctu" / "raw.bag")) as b:
        from objtrack_cli.io.images import decode_color

        t = "/spot/camera/hand_color/image"
        imgs.append(
            decode_color(b.topics[t].msgtype, b.decode(t, next(iter(b.messages([t]))).data))
        )
    return imgs


@pytest.mark.parametrize("model", [YOLOX, PICODET], ids=["yolox", "picodet"])
def test_prepared_images_do_not_share_buffers(model):
    """The read-ahead thread prepares the next images while the network runs on this one:
    preparing them all first must detect the same as one call per image."""
    det = load_detector(need(model), score_threshold=0.1)
    imgs = real_images()

    def as_json(found):
        return [[detection_to_json(d) for d in dets] for dets in found]

    one_by_one = as_json(det(img) for img in imgs)
    prepared = [det.prepare(img) for img in imgs]
    assert as_json(det.detect(p) for p in prepared) == one_by_one
    assert sum(map(len, one_by_one)) >= 3
    assert det.timing["frames"] == 2 * len(imgs)


@pytest.mark.parametrize("model", [YOLOX, PICODET], ids=["yolox", "picodet"])
def test_real_model_boxes_scores_and_flip(model):
    det = load_detector(need(model), score_threshold=0.25)
    low = load_detector(need(model), score_threshold=0.05)
    assert det.layout == ("yolox" if model == YOLOX else "picodet")
    found = kept = 0
    for img in real_images():
        h, w = img.shape[:2]
        dets = det(img)
        flipped = low(np.ascontiguousarray(img[:, ::-1]))
        for d in dets:
            x1, y1, x2, y2 = d.box
            assert 0 <= x1 < x2 <= w and 0 <= y1 < y2 <= h and 0.25 <= d.score <= 1
        for d in (d for d in dets if d.score > 0.5):
            mirrored = (w - d.box[2], d.box[1], w - d.box[0], d.box[3])
            near = [
                f
                for f in flipped
                if max(abs(a - b) for a, b in zip(f.box, mirrored, strict=True)) < 12
            ]
            assert near, f"no mirrored box for {d}"
            # Same place, same class: a flip is not a new view. The cabinet of the TUM scene is no
            # COCO class, so there the top two classes may swap; the class must stay near the top.
            kept += d.class_name in {f.class_name for f in near}
            top3 = {int(i) for f in near for i in np.argsort(-f.probs)[:3]}
            assert d.class_id in top3
            found += 1
    assert found >= 1 and kept >= found / 2


def _const_model(path, outputs: dict[str, np.ndarray], input_shape, extra_meta=None):
    """A graph whose outputs are fixed tensors (plus 0 * the input, so the input is used)."""
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, input_shape)
    nodes = [
        helper.make_node("ReduceSum", ["images"], ["s"], keepdims=0),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
    ]
    inits = [numpy_helper.from_array(np.array(0, np.float32), "zero")]
    outs = []
    for name, arr in outputs.items():
        inits.append(numpy_helper.from_array(arr, name + "_c"))
        cast = arr.dtype != np.float32
        if cast:
            nodes.append(helper.make_node("Identity", [name + "_c"], [name]))
        else:
            nodes.append(helper.make_node("Add", [name + "_c", "z"], [name]))
        outs.append(
            helper.make_tensor_value_info(
                name,
                TensorProto.INT64 if arr.dtype == np.int64 else TensorProto.FLOAT,
                list(arr.shape),
            )
        )
    graph = helper.make_graph(nodes, "g", [inp], outs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    for k, v in (extra_meta or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.save(model, path)
    return path


def test_ultralytics_layout_letterbox_and_names(tmp_path):
    # 640x640 input; a 640x480 image is scaled by 1 and padded 80 px top and bottom.
    out = np.zeros((1, 4 + 3, 8400), np.float32)
    out[0, :4, 5] = [320, 80 + 240, 100, 50]  # cx, cy, w, h in letterbox pixels
    out[0, 4 + 2, 5] = 0.9
    out[0, :4, 6] = [322, 80 + 241, 100, 50]  # a duplicate NMS must remove
    out[0, 4 + 2, 6] = 0.8
    path = _const_model(
        tmp_path / "u.onnx",
        {"output0": out},
        [1, 3, 640, 640],
        {"names": "{0: 'cat', 1: 'dog', 2: 'robot'}"},
    )
    det = load_detector(path)
    assert det.layout == "ultralytics"
    got = det(np.zeros((480, 640, 3), np.uint8))
    assert len(got) == 1 and got[0].class_name == "robot"
    assert got[0].box == pytest.approx((270, 215, 370, 265), abs=1e-3) and got[
        0
    ].score == pytest.approx(0.9)


def test_yolov5_layout(tmp_path):
    cells = 80 * 80 + 40 * 40 + 20 * 20
    out = np.zeros((1, 3 * cells, 5 + 80), np.float32)
    out[0, 10, :4] = [320, 320, 64, 128]
    out[0, 10, 4] = 0.8
    out[0, 10, 5 + 56] = 0.9
    path = _const_model(tmp_path / "v5.onnx", {"output": out}, [1, 3, 640, 640])
    det = load_detector(path)
    assert det.layout == "yolov5"
    got = det(np.zeros((320, 640, 3), np.uint8))  # scale 1, pad 160 top
    assert len(got) == 1 and got[0].class_name == "chair" and got[0].score == pytest.approx(0.72)
    assert got[0].box == pytest.approx((288, 96, 352, 224), abs=1e-3)


def test_rcnn_layout_with_masks(tmp_path):
    boxes = np.array([[10, 20, 110, 220], [300, 100, 400, 200]], np.float32)
    labels = np.array([62, 1], np.int64)  # torchvision COCO-91 ids: 62 chair, 1 person
    scores = np.array([0.9, 0.2], np.float32)
    masks = np.zeros((2, 1, 240, 320), np.float32)
    masks[0, 0, 20:220, 10:110] = 0.9
    path = _const_model(
        tmp_path / "r.onnx",
        {"boxes": boxes, "labels": labels, "scores": scores, "masks": masks},
        [3, 240, 320],
    )
    det = load_detector(path, score_threshold=0.5)
    assert det.layout == "rcnn"
    got = det(
        np.zeros((480, 640, 3), np.uint8)
    )  # resized to the fixed 320x240 input, boxes scaled back
    assert len(got) == 1 and got[0].class_name == "chair"
    assert got[0].box == pytest.approx((20, 40, 220, 440))
    assert got[0].mask.shape == (480, 640) and got[0].mask[100, 100] and not got[0].mask[5, 5]


def test_bad_models_get_clear_errors(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(DetectorError, match="not a loadable ONNX"):
        load_detector(junk)
    odd = _const_model(tmp_path / "odd.onnx", {"y": np.zeros((1, 7), np.float32)}, [1, 3, 32, 32])
    with pytest.raises(DetectorError, match="--model-format"):
        load_detector(odd)
    with pytest.raises(DetectorError, match="no such file"):
        load_detector(tmp_path / "missing.onnx")
    grey = _const_model(
        tmp_path / "grey.onnx", {"y": np.zeros((1, 10, 85), np.float32)}, [1, 1, 32, 32]
    )
    with pytest.raises(DetectorError, match="3-channel"):
        load_detector(grey)


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1"])
def test_recorded_detection2darray_round_trips(tmp_path, fmt):
    path = tmp_path / ("d.bag" if fmt == "ros1" else "d")
    dets = [
        (10.0, 20.0, 110.0, 220.0, 56 if fmt == "ros1" else "chair", 0.75),
        (0.0, 0.0, 5.0, 5.0, 62 if fmt == "ros1" else "tv", 0.5),
    ]
    with BagWriter(path, fmt) as w:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        for i in range(3):
            w.write("/detections", 10**9 * (i + 1), w.detections(10**9 * (i + 1), "cam", dets))
    with Bag(path) as b:
        rec = from_topic(b, "/detections")
    assert len(rec) == 3
    got = rec.for_stamp(2 * 10**9)
    assert [(d.box, d.class_name, d.score) for d in got] == [
        ((10, 20, 110, 220), "chair", 0.75),
        ((0, 0, 5, 5), "tv", 0.5),
    ]
    assert rec.for_stamp(2 * 10**9 + 3_000_000) is got  # nearest within tolerance


def test_an_unstamped_detections_array_takes_its_detections_stamp(tmp_path):
    """A Detection2DArray whose header is unset, each Detection2D stamped with its image, and
    received 80 ms later: its stamp is the image's, not the receive time (which gave each frame
    the boxes of two frames before). With no stamp at all the receive time is used, counted."""
    path = tmp_path / "d"
    with BagWriter(path, "ros2-mcap") as w:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        for k in range(3):
            s = 10**9 + k * 33_333_333
            m = w.detections(s, "cam", [(1, 1, 20, 20, "chair", 0.9)])
            m.header = w.header(0, "cam")
            if k == 2:
                m.detections[0].header = w.header(0, "cam")
            w.write("/detections", s + 80_000_000, m)
    with Bag(path) as b:
        rec = from_topic(b, "/detections")
    assert rec.span() == (10**9, 10**9 + 2 * 33_333_333 + 80_000_000)
    assert rec.problems["messages without a stamp (their receive time used)"] == 1


def test_paired_frames_take_only_their_own_detections():
    """60 Hz frames with detections for every other one: a frame the detector skipped gets
    none, instead of its neighbour's (each detection counted twice)."""
    from objtrack_cli.core.types import Detection
    from objtrack_cli.io.recorded import RecordedDetections

    dt = 16_666_667
    stamps = [0, 2 * dt, 4 * dt + 1_000_000]
    det = [Detection((1, 1, 9, 9), 56, "chair", 0.9)]
    rec = RecordedDetections(stamps, [0, 0, 0], [1, 1, 1], lambda start, n: det, "test")
    frames = np.arange(6) * dt
    assert rec.for_stamp(int(frames[1])) is not None  # unpaired: the nearest within 25 ms
    rec.pair_frames(frames, 25_000_000)
    got = [rec.for_stamp(int(t)) is not None for t in frames]
    assert got == [True, False, True, False, True, False]


def test_recorded_classes_that_are_empty_padded_or_huge(tmp_path):
    """A ROS 2 hypothesis class that is empty is counted and left out (objects.json would hold
    a class eval refuses); " 56 " is class 56; a 5000-digit id is beyond 64 bits (int() of it
    raised an internal error)."""
    path = tmp_path / "d"
    dets = [(0, 0, 9, 9, "", 0.8), (0, 0, 9, 9, " 56 ", 0.8), (0, 0, 9, 9, "1" + "0" * 5000, 0.8)]
    with BagWriter(path, "ros2-mcap") as w:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        w.write("/detections", 10**9, w.detections(10**9, "cam", dets))
    with Bag(path) as b:
        rec = from_topic(b, "/detections")
    assert [(d.class_id, d.class_name) for d in rec.for_stamp(10**9)] == [(56, "chair")]
    assert rec.problems["detection with an empty class"] == 1
    assert rec.problems["class id beyond 64 bits"] == 1


def test_jsonl_round_trip_and_broken_lines(tmp_path):
    from objtrack_cli.core.types import Detection

    d = Detection((1.5, 2, 30, 40), 56, "chair", 0.5, probs=np.array([0.1, 0.9], np.float32))
    path = tmp_path / "d.jsonl"
    path.write_text(
        json.dumps({"stamp_ns": 5, "detections": [detection_to_json(d)]})
        + "\n{broken\n"
        + json.dumps({"stamp_ns": 6, "detections": [{"box": [1, 2]}]})
        + "\n"
    )
    rec = from_jsonl(path)
    back = rec.for_stamp(5)[0]
    assert (
        back.box == d.box
        and back.class_name == "chair"
        and back.probs.tolist() == pytest.approx([0.1, 0.9])
    )
    assert (
        rec.problems["broken line in detections file"] == 1
        and rec.problems["broken detection in detections file"] == 1
    )
    bad = tmp_path / "bad.jsonl"
    bad.write_text("nope\n")
    with pytest.raises(DetectorError, match="no readable line"):
        from_jsonl(bad)


def test_a_detections_file_replaced_during_the_run_is_read_as_it_was_indexed(tmp_path):
    """The file a run indexed stays the one it reads: replacing it meanwhile (`objtrack detect
    -o FILE --force` in another terminal, an editor's save) left later frames reading the new
    file at the old offsets, which dropped their detections without a word."""
    from objtrack_cli.core.types import Detection

    lines = [
        {
            "stamp_ns": t,
            "detections": [detection_to_json(Detection((t, 2, 30, 40), 56, "chair", 0.5))],
        }
        for t in (5, 6, 7)
    ]
    path = tmp_path / "d.jsonl"
    path.write_text("".join(json.dumps(row) + "\n" for row in lines))
    rec = from_jsonl(path)
    new = tmp_path / "new.jsonl"  # the same detections, every line longer
    new.write_text("".join(json.dumps({**row, "note": "x" * 37}) + "\n" for row in lines))
    new.replace(path)
    assert [rec.for_stamp(t)[0].box[0] for t in (5, 6, 7)] == [5, 6, 7]
    rec.close()


def test_a_simulated_detections_topic_is_told_by_its_name_as_a_word():
    """With no source given, a real detector's topic is preferred to a simulated one: `sim`
    as a word of the topic's last part, not any name holding the letters (simple_dets)."""
    from objtrack_cli.pipeline import _simulated_topic

    assert _simulated_topic("/detections/sim") and _simulated_topic("/d/dets_sim")
    assert not _simulated_topic("/a/simple_dets") and not _simulated_topic("/x/yolo_similar")


def test_detections_for_another_image_size_are_refused(tmp_path):
    """Lines that say their boxes are for 160x120 images, against the sample's frames of
    another size (detect on another resolution or camera): exit 5 before any work, naming both
    sizes; they were lifted at the wrong pixels without a word."""
    from conftest import fails

    from objtrack_cli.io.recorded import from_jsonl

    sample = Path(__file__).resolve().parents[1] / "sample_data" / "room_loop"
    det = {"box": [1, 1, 9, 9], "class_id": 56, "class": "chair", "score": 0.9}
    line = {"stamp_ns": 1_700_000_000 * 10**9, "width": 160, "height": 120, "detections": [det]}
    path = tmp_path / "d.jsonl"
    path.write_text(json.dumps(line) + "\n")
    rec = from_jsonl(path)
    assert rec.sizes == {(160, 120): 1}
    rec.close()
    fails(["run", sample, "--detections", path, "-o", tmp_path / "o"], 5, "160x120", "another size")


def test_a_model_format_the_outputs_do_not_have_is_refused(tmp_path):
    """--model-format yolox for a YOLOv5 export (or any format its outputs do not have): exit 5
    naming the layout the outputs fit; it crashed in the decoding or decoded nothing."""
    cells = 80 * 80 + 40 * 40 + 20 * 20
    out = np.zeros((1, 3 * cells, 5 + 80), np.float32)
    path = _const_model(tmp_path / "v5.onnx", {"output": out}, [1, 3, 640, 640])
    assert load_detector(path, "yolov5").layout == "yolov5"
    for wrong in ("yolox", "ultralytics", "picodet", "rcnn"):
        with pytest.raises(DetectorError, match=f"--model-format {wrong} does not fit.*yolov5"):
            load_detector(path, wrong)


def test_a_yolox_with_a_dynamic_input_is_recognised_and_can_be_named(tmp_path):
    """A YOLOX export with a dynamic input: its test run is fed 320x320 (2100 cells), and the
    layout check counts cells for that size, not 640 (auto failed on it, and the explicit
    --model-format yolox it asked for was then refused)."""
    cells = 40 * 40 + 20 * 20 + 10 * 10
    path = _const_model(
        tmp_path / "dyn.onnx", {"output": np.zeros((1, cells, 85), np.float32)}, [1, 3, "h", "w"]
    )
    assert load_detector(path).layout == "yolox"
    assert load_detector(path, "yolox").layout == "yolox"


def test_a_model_with_other_classes_than_its_names_is_refused(tmp_path):
    """A custom 2-class YOLOX exported without names: every detection was labelled with
    COCO-80's first names ('person'), without a word. With --labels of its 2 names it runs."""
    out = np.zeros((1, 3549, 5 + 2), np.float32)
    path = _const_model(tmp_path / "c2.onnx", {"output": out}, [1, 3, 416, 416])
    with pytest.raises(DetectorError, match=r"hold 2 classes.*COCO-80 \(80 names\).*--labels"):
        load_detector(path, model_format="yolox")
    labels = tmp_path / "l.txt"
    labels.write_text("apple\npear\n")
    assert load_detector(path, model_format="yolox", labels=labels).class_names == ["apple", "pear"]
    labels.write_text("apple\npear\nplum\n")
    with pytest.raises(DetectorError, match="--labels has 3 names"):
        load_detector(path, model_format="yolox", labels=labels)


def test_a_format_taken_at_the_users_word_that_does_not_decode_is_refused(tmp_path):
    """Outputs of no layout objtrack knows, --model-format yolox named: the decoding failed on
    the first frame as an internal error (IndexError). One blank image at load says so."""
    out = np.zeros((1, 1600, 85), np.float32)  # one stride level: no YOLOX grid has 1600 cells
    path = _const_model(tmp_path / "dyn.onnx", {"output": out}, [1, 3, "H", "W"])
    with pytest.raises(DetectorError, match="do not decode as --model-format yolox"):
        load_detector(path, model_format="yolox")


def test_detect_leaves_no_empty_output_folder_it_made(tmp_path):
    """Every bag failed (or the command was interrupted): the -o folder detect made stayed,
    empty, where run removes it."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    out = np.zeros((1, 3549, 85), np.float32)
    model = _const_model(tmp_path / "y.onnx", {"output": out}, [1, 3, 416, 416])
    res = CliRunner().invoke(
        app,
        [
            "detect",
            str(tmp_path / "no1"),
            str(tmp_path / "no2"),
            "-m",
            str(model),
            "-o",
            str(tmp_path / "dk"),
        ],
    )
    assert res.exit_code == 3, res.output
    assert not (tmp_path / "dk").exists()


def test_labels_beside_a_detections_file_that_names_its_classes_is_said(tmp_path):
    """--labels with detect's own output (its lines name their classes): the labels named
    nothing, without a word."""
    from objtrack_cli.io.recorded import from_jsonl

    path = tmp_path / "d.jsonl"
    det = {"box": [1, 2, 30, 40], "class_id": 3, "class": "car", "score": 0.9}
    path.write_text(
        "".join(json.dumps({"stamp_ns": k, "detections": [det]}) + "\n" for k in range(3))
    )
    rec = from_jsonl(path, ["a", "b", "c", "d"])
    assert rec.problems == {
        "lines whose detections name their class: --labels names only those without one": 3
    }
    assert not from_jsonl(path).problems
