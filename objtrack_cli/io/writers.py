"""Result sinks: JSON files, the Foxglove MCAP, the BenchBot export. Plots live in plots.py.

The output folder itself, written atomically and replaced only under objtrack's own rule,
is `io/outdir.py`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import re
from pathlib import Path

import numpy as np

from objtrack_cli.colours import Palette
from objtrack_cli.core.poses import matrix_to_quat
from objtrack_cli.core.types import Camera, Decision, Detection, MapObject
from objtrack_cli.io.recorded import detection_to_json

DECISION_COLOURS = {
    "inserted": (0.2, 0.8, 0.2, 1.0),
    "replaced": (1.0, 0.55, 0.0, 1.0),
    "kept": (0.2, 0.5, 1.0, 1.0),
    "skipped": (0.6, 0.6, 0.6, 1.0),
}
STORED_COLOUR = (1.0, 1.0, 0.0, 0.9)

_NUMBER = {"type": "number"}
_OPT_NUMBER = {"type": ["number", "null"]}
_BOX = {"type": ["array", "null"], "items": _NUMBER, "minItems": 4, "maxItems": 4}
# A decision row as decisions.jsonl and /objtrack/decisions carry it (decision_rows below,
# core/types.py Decision.to_dict): Foxglove offers these fields in its message paths (Plot,
# Raw Messages, filters); tests/test_run.py checks every row against it.
DECISION_SCHEMA = {
    "type": "object",
    "title": "objtrack.Decision",
    "required": ["frame", "stamp_ns", "detection_index", "detection", "action", "candidates"],
    "additionalProperties": False,
    "properties": {
        "frame": {"type": "integer", "description": "frame index in the run"},
        "stamp_ns": {"type": "integer", "description": "the colour image's header.stamp"},
        "detection_index": {"type": "integer", "description": "-1 for a merge of two objects"},
        "detection": {
            "type": ["object", "null"],
            "additionalProperties": False,
            "properties": {
                "box": _BOX,
                "class_id": {"type": "integer"},
                "class": {"type": "string"},
                "score": _NUMBER,
                "distance": _OPT_NUMBER,
            },
        },
        "action": {"enum": ["inserted", "replaced", "kept", "skipped", "merged"]},
        "object_id": {"type": "integer"},
        "reason": {"type": "string"},
        "old_class": {"type": "string"},
        "new_class": {"type": "string"},
        "s_new": _NUMBER,
        "s_stored": _NUMBER,
        "s_poc": _NUMBER,
        "s_depth": _NUMBER,
        "iou": _NUMBER,
        "distance_3d": _NUMBER,
        "candidates": {
            "type": "array",
            "items": {
                "type": "object",
                "additionalProperties": False,
                "properties": {
                    "id": {"type": "integer"},
                    "class": {"type": "string"},
                    "iou": _NUMBER,
                    "distance": _NUMBER,
                    "s_stored": _NUMBER,
                    "match": {"type": "boolean"},
                    "box": _BOX,
                    "iou_3d": _NUMBER,
                    "containment": _NUMBER,
                },
            },
        },
    },
}
PATH_COLOUR = (0.85, 0.85, 0.85, 1.0)  # the camera path in the 3D panel


def write_json(path: Path, data) -> None:
    path.write_text(json.dumps(_clean(data), indent=2, sort_keys=False) + "\n")


def _clean(v):
    """JSON without NaN/inf (jq refuses them) and without numpy scalars."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def decision_rows(
    frame_index: int,
    stamp_ns: int,
    detections: list[Detection],
    decisions: list[Decision],
    distances: list[float | None],
) -> list[dict]:
    """One frame's decisions as the JSON rows both decisions.jsonl and the MCAP carry."""
    rows = []
    for d in decisions:
        row = {"frame": frame_index, "stamp_ns": stamp_ns, "detection_index": d.detection_index}
        if d.detection_index >= 0:
            det = detections[d.detection_index]
            distance = distances[d.detection_index]
            row["detection"] = {
                **detection_to_json(det, probs=False),
                "distance": None if distance is None else round(distance, 6),
            }
        else:
            row["detection"] = None
        row.update(d.to_dict())
        rows.append(_clean(row))
    return rows


class DecisionLog:
    """decisions.jsonl: one line per detection per frame (plus merge events), in frame order."""

    def __init__(self, path: Path) -> None:
        self.f = path.open("w")

    def write(self, rows: list[dict]) -> None:
        for row in rows:
            self.f.write(json.dumps(row, separators=(",", ":")) + "\n")

    def close(self) -> None:
        self.f.close()


BENCHBOT_BACKGROUND = "background"  # BenchBot's last class; objtrack gives it no probability


def benchbot_map(
    objects: list[MapObject], class_names: list[str], environment: str = "objtrack"
) -> dict:
    """BenchBot semantic-SLAM results (the format of its eval_omq add-on): task and environment
    details, and per object label_probs over class_list (ending with "background"),
    centroid, extent.

    label_probs is how often each class was observed, with the map's label (its label
    policy's decision, also written as "label") the most probable, so the two agree."""
    used = sorted({o.class_name for o in objects} | {c for o in objects for c in o.class_counts})
    classes = [c for c in class_names if c in used] + [c for c in used if c not in class_names]
    classes = [c for c in classes if c != BENCHBOT_BACKGROUND]
    out = []
    for o in objects:
        probs = o.label_probs()  # the same distribution objects.json reports
        lo, hi = o.bounds()  # BenchBot's cuboids are axis-aligned: the fitted world box
        out.append(
            {
                "label_probs": [round(probs.get(c, 0.0), 6) for c in classes]
                + [round(max(0.0, 1.0 - sum(probs.values())), 6)],  # background: the rest
                "label": o.class_name,
                "centroid": [round(float(v), 6) for v in (lo + hi) / 2],
                "extent": [round(float(v), 6) for v in hi - lo],
            }
        )
    return {
        # A recorded bag: nothing steered the robot (passive), poses are its own odometry.
        "task_details": {
            "type": "semantic_slam",
            "control_mode": "passive",
            "localisation_mode": "dead_reckoning",
        },
        "environment_details": {"name": environment, "numbers": [1]},
        "objects": out,
        "class_list": [*classes, BENCHBOT_BACKGROUND],
    }


class _WriteErrors(logging.Handler):
    """What foxglove's MCAP writer reports while writing. Its log() does not raise: a full
    disk or a file size limit arrives as a warning on the `foxglove` logger (one per later
    message), and only close() raises, a RuntimeError. Kept here, and turned into one
    OutputError (exit 6) by McapSink instead of a flood of warnings and an internal error."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.first: str | None = None

    def emit(self, record: logging.LogRecord) -> None:
        if self.first is None:
            text = record.getMessage()
            found = re.search(r'message: "([^"]+)"', text)  # the OS error inside Rust's Debug
            self.first = found.group(1) if found else text


def _by_count(item: tuple[str, int]) -> tuple[int, str]:
    return -item[1], item[0]


def _same_source(a: tuple, b: tuple) -> bool:
    """The same sample arrays (by identity: the kept tuple holds them, so an id is not reused)
    and equal bounds and up."""
    parts_a, parts_b = a[0], b[0]
    return (
        len(parts_a) == len(parts_b)
        and all(x is y for x, y in zip(parts_a, parts_b, strict=True))
        and a[1:] == b[1:]
    )


class McapSink:
    """objtrack.mcap for Foxglove: SceneUpdate (objects, camera path), ImageAnnotations,
    FrameTransforms, decisions (JSON)."""

    def __init__(
        self,
        path: Path,
        world_frame: str,
        camera_frame: str,
        with_images: bool,
        about: dict[str, str] | None = None,
    ) -> None:
        """`about`: how the file was made (tool version, bag, parameters), written as the MCAP
        metadata record "objtrack", which Foxglove lists among the file's metadata.

        Log times are the colour image's header.stamp of each frame (when it was taken), so
        the file lines up with the source bag's messages. The camera is published as its own
        frame, `objtrack/<camera frame>` under the world frame, so that the file opens beside
        the source bag, whose tf tree holds the camera frame under another parent."""
        import foxglove
        from foxglove import messages
        from foxglove.channels import (
            CameraCalibrationChannel,
            CompressedImageChannel,
            FrameTransformsChannel,
            ImageAnnotationsChannel,
            SceneUpdateChannel,
        )

        self.m = messages
        self.file = path
        self._errors = _WriteErrors()
        self._logger = logging.getLogger("foxglove")
        self._logger.addHandler(self._errors)
        self._propagate, self._logger.propagate = self._logger.propagate, False
        self.ctx = foxglove.Context()
        try:
            self.writer = foxglove.open_mcap(str(path), context=self.ctx)
        except RuntimeError as err:
            self._detach()
            raise self._failed(err) from err
        self.world, self.cam = world_frame, f"objtrack/{camera_frame or 'camera'}"
        if about:
            about = {
                **about,
                "log_time": "header.stamp of each frame's colour image",
                "camera_frame": f"{self.cam} (child of {self.world}; objtrack's own copy "
                "of the camera, beside the source bag's tf tree)",
            }
            try:
                self.writer.write_metadata("objtrack", about)
            except RuntimeError as err:  # a full disk or a file size limit already here
                with contextlib.suppress(RuntimeError):  # closed now, not when dropped (it
                    self.writer.close()  # would print "Failed to close MCAP writer")
                self._detach()
                raise self._failed(err) from err
        self.scene = SceneUpdateChannel("/objtrack/objects", context=self.ctx)
        self.annotations = ImageAnnotationsChannel("/objtrack/annotations", context=self.ctx)
        # Not /tf: opened beside the source bag, one topic would carry two schemas (the bag's
        # tf2_msgs/TFMessage and this FrameTransforms); Foxglove reads transforms from any topic.
        self.tf = FrameTransformsChannel("/objtrack/tf", context=self.ctx)
        self.calib = CameraCalibrationChannel("/objtrack/camera_info", context=self.ctx)
        self.decisions = foxglove.Channel(
            "/objtrack/decisions", schema=DECISION_SCHEMA, message_encoding="json", context=self.ctx
        )
        self.images = (
            CompressedImageChannel("/objtrack/image", context=self.ctx) if with_images else None
        )
        self.camera_path = SceneUpdateChannel("/objtrack/camera_path", context=self.ctx)
        self.palette = Palette()  # class colours, handed to map.png at the end
        self._known: set[int] = set()
        self._cubes: dict[int, tuple] = {}  # object id -> (what its cube came from, the cube)
        self._about: dict[int, tuple] = {}  # object id -> (what its metadata came from, it)

    def _ts(self, ns: int):
        return self.m.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

    def _at(self, x: float, y: float, z: float):
        """A pose at (x, y, z), axes aligned with the world."""
        m = self.m
        return m.Pose(
            position=m.Vector3(x=x, y=y, z=z), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        )

    def _colour(self, rgba):
        return self.m.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])

    def write_frame(
        self,
        stamp_ns: int,
        camera: Camera,
        detections: list[Detection],
        rows: list[dict],
        objects: list[MapObject],
        jpeg: bytes | None,
    ) -> None:
        """One frame: the camera pose and calibration, the image (with --with-images), the
        detections drawn by decision, the decision rows, and the reported objects."""
        ts = self._ts(stamp_ns)
        self._log_camera(ts, stamp_ns, camera)
        if self.images is not None and jpeg is not None:
            self.images.log(
                self.m.CompressedImage(timestamp=ts, frame_id=self.cam, data=jpeg, format="jpeg"),
                log_time=stamp_ns,
            )
        self._log_annotations(ts, stamp_ns, detections, rows, {o.id for o in objects})
        for r in rows:
            self.decisions.log(r, log_time=stamp_ns)
        self._scene(ts, stamp_ns, objects)
        if self._errors.first is not None:  # stop at the first frame the disk refused
            raise self._failed()

    def _log_camera(self, ts, stamp_ns: int, camera: Camera) -> None:
        m, T, K = self.m, camera.T_world_cam, camera.K
        q = matrix_to_quat(T[:3, :3])
        self.tf.log(
            m.FrameTransforms(
                transforms=[
                    m.FrameTransform(
                        timestamp=ts,
                        parent_frame_id=self.world,
                        child_frame_id=self.cam,
                        translation=m.Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                        rotation=m.Quaternion(
                            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                        ),
                    )
                ]
            ),
            log_time=stamp_ns,
        )
        fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
        self.calib.log(
            m.CameraCalibration(
                timestamp=ts,
                frame_id=self.cam,
                width=camera.width,
                height=camera.height,
                # No distortion: detections, boxes and --with-images are all in the pinhole
                # (undistorted) image the map works in, whatever lens the bag's camera has.
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=[float(v) for v in K.reshape(-1)],
                R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                P=[fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0],
            ),
            log_time=stamp_ns,
        )

    def _log_annotations(
        self, ts, stamp_ns: int, detections: list[Detection], rows: list[dict], reported: set[int]
    ) -> None:
        """Each detection's box coloured by its decision and labelled with it, and, thinner in
        yellow with their ids, the stored boxes the detections were compared with, as they
        were re-projected then. An object not (yet) in the map is labelled tentative: the 3D
        panel shows reported objects only."""
        m = self.m
        points, texts = [], []
        compared = {c["id"]: c["box"] for r in rows for c in r["candidates"] if c["box"]}
        for oid in sorted(compared):
            box = compared[oid]
            points.append(self._box(box, STORED_COLOUR, ts, 1.5))
            texts.append(self._text(ts, box[0], box[3] + 14, f"#{oid}", STORED_COLOUR, 11.0))
        for r in rows:
            if r["detection_index"] < 0:
                continue
            det = detections[r["detection_index"]]
            rgba = DECISION_COLOURS.get(r["action"], (1, 1, 1, 1))
            points.append(self._box(det.box, rgba, ts, 3.0))
            label = f"{det.class_name} {det.score:.2f} {r['action']}"
            oid = r.get("object_id")
            if oid is not None:
                label += f" #{oid}" + ("" if oid in reported else " (tentative)")
            texts.append(self._text(ts, det.box[0], max(det.box[1] - 4, 10), label, rgba, 14.0))
        self.annotations.log(
            m.ImageAnnotations(timestamp=ts, points=points, texts=texts), log_time=stamp_ns
        )

    def _text(self, ts, x: float, y: float, text: str, rgba, size: float):
        m = self.m
        return m.TextAnnotation(
            timestamp=ts,
            position=m.Point2(x=float(x), y=float(y)),
            text=text,
            font_size=size,
            text_color=self._colour(rgba),
            background_color=self._colour((0, 0, 0, 0.6)),
        )

    def _box(self, box, rgba, ts, thickness):
        m = self.m
        x1, y1, x2, y2 = (float(v) for v in box)
        return m.PointsAnnotation(
            timestamp=ts,
            type=m.PointsAnnotationType.LineLoop,
            points=[
                m.Point2(x=x1, y=y1),
                m.Point2(x=x2, y=y1),
                m.Point2(x=x2, y=y2),
                m.Point2(x=x1, y=y2),
            ],
            outline_color=self._colour(rgba),
            thickness=thickness,
        )

    def _scene(self, ts, stamp_ns: int, objects: list[MapObject]) -> None:
        """Every reported object, each frame: Foxglove shows a topic's latest message after a
        seek, so each one holds the whole map (a cube and a label per object, and what the
        object is in its metadata, shown when one clicks the cube); deletions for objects no
        longer reported."""
        m = self.m
        entities = []
        ids = set()
        for o in objects:
            ids.add(o.id)
            r, g, b = self.palette.colour(o.class_name)
            pose, (sx, sy, sz), top = self._cube(o)
            entities.append(
                m.SceneEntity(
                    timestamp=ts,
                    frame_id=self.world,
                    id=f"object-{o.id}",
                    metadata=self._metadata(o),
                    cubes=[
                        m.CubePrimitive(
                            pose=pose,
                            size=m.Vector3(x=sx, y=sy, z=sz),
                            color=m.Color(r=r, g=g, b=b, a=0.5),
                        )
                    ],
                    texts=[
                        m.TextPrimitive(
                            pose=top,
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=m.Color(r=1, g=1, b=1, a=1),
                            text=f"#{o.id} {o.class_name} (S_obj {o.s_obj:.2f})",
                        )
                    ],
                )
            )
        gone = self._known - ids
        deletions = [
            m.SceneEntityDeletion(
                timestamp=ts, type=m.SceneEntityDeletionType.MatchingId, id=f"object-{i}"
            )
            for i in sorted(gone)
        ]
        self._known = ids
        for i in gone:
            self._cubes.pop(i, None)
            self._about.pop(i, None)
        self.scene.log(m.SceneUpdate(deletions=deletions, entities=entities), log_time=stamp_ns)

    def _metadata(self, o: MapObject) -> list:
        """What objects.json says of an object, as the key/value pairs of its entity; kept
        until an observation changes it (the view count alone is left out: it changes in every
        frame the object is in view)."""
        source = (o.n_obs, o.class_name, o.s_obj, o.flips)
        kept = self._about.get(o.id)
        if kept is not None and kept[0] == source:
            return kept[1]
        history = ", ".join(f"{c} {n}" for c, n in sorted(o.class_counts.items(), key=_by_count))
        pairs = {
            "id": str(o.id),
            "class": o.class_name,
            "s_obj": f"{o.s_obj:.3f}",
            "s_poc": f"{o.s_poc:.3f}",
            "s_depth": f"{o.s_depth:.3f}",
            "observations": str(o.n_obs),
            "class_history": history,
            "label_changes": str(o.flips),
            "first_seen_ns": str(o.first_seen_ns),
            "last_seen_ns": str(o.last_seen_ns),
        }
        got = [self.m.KeyValuePair(key=k, value=v) for k, v in pairs.items()]
        self._about[o.id] = (source, got)
        return got

    def _cube(self, o: MapObject):
        """(pose, size, label pose) of an object's cube: its upright box (turned by its yaw
        about up) when it has surface points, else its world-aligned box; the label above."""
        c, q, size, above = self._cube_numbers(o)
        m = self.m
        pose = m.Pose(
            position=m.Vector3(x=c[0], y=c[1], z=c[2]),
            orientation=m.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        return pose, size, self._at(*above)

    def _cube_numbers(self, o: MapObject) -> tuple:
        """Centre, orientation, size and label position of an object's cube, as floats. Kept
        per object while what they come from is the same: its surface sample (the same
        arrays: the map appends a view's points and drops old views, never changes one),
        bounds and up. Most reported objects are not seen again in a frame, and their upright
        box (quantiles of the sample) was most of the time spent writing the MCAP."""
        lo, hi = o.bounds()
        source = (tuple(o.sample_parts), lo.tobytes(), hi.tobytes(), tuple(o.up))
        kept = self._cubes.get(o.id)
        if kept is not None and _same_source(kept[0], source):
            return kept[1]
        box = o.upright()
        if box is not None:
            q = matrix_to_quat(box.axes())
            c = box.center
            size = tuple(max(float(v), 0.01) for v in box.size)
            above = box.center + box.up * (box.size[2] / 2 + 0.1)
        else:
            c = (lo + hi) / 2
            q = (0.0, 0.0, 0.0, 1.0)
            size = tuple(max(float(v), 0.01) for v in hi - lo)
            up = np.asarray(o.up, dtype=float)
            above = c + up * (float(np.abs(up) @ (hi - lo)) / 2 + 0.1)
        numbers = (
            tuple(float(v) for v in c),
            tuple(float(v) for v in q),
            size,
            tuple(float(v) for v in above),
        )
        self._cubes[o.id] = (source, numbers)
        return numbers

    def write_camera_path(self, first_ns: int, positions: list[list[float]]) -> None:
        """The whole camera path as one line, stamped at the first frame and kept for good, so
        that the 3D panel shows where the robot went whatever time one seeks to. It is known
        only at the end; MCAP indexes let it be written last with an earlier log time."""
        m = self.m
        ts = self._ts(first_ns)
        line = m.LinePrimitive(
            type=m.LinePrimitiveLineType.LineStrip,
            pose=self._at(0.0, 0.0, 0.0),
            thickness=2.0,
            scale_invariant=True,
            points=[m.Point3(x=x, y=y, z=z) for x, y, z in positions],
            color=self._colour(PATH_COLOUR),
        )
        entity = m.SceneEntity(timestamp=ts, frame_id=self.world, id="camera-path", lines=[line])
        self.camera_path.log(m.SceneUpdate(entities=[entity]), log_time=first_ns)

    def _failed(self, err: BaseException | None = None):
        from objtrack_cli.errors import OutputError

        why = self._errors.first or str(err or "write failed").removeprefix("FoxgloveError: ")
        return OutputError(f"cannot write {self.file.name}: {why}; no partial results were left")

    def _detach(self) -> None:
        self._logger.removeHandler(self._errors)
        self._logger.propagate = self._propagate

    def close(self, after_failure: bool = False) -> None:
        """Finish the file. `after_failure`: the run already failed (its error is the one to
        tell), so a file that cannot be finished is not a second error."""
        try:
            self.writer.close()
        except RuntimeError as err:  # foxglove's FoxgloveError: the file could not be finished
            if not after_failure:
                raise self._failed(err) from err
        finally:
            self._detach()
