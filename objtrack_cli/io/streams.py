"""Which topics of a bag to use, and why: the colour, depth, CameraInfo and pose streams.

Chosen once, from the first message of each image topic, the tf tree and the topic names and
types, before any frame is read; every choice has a flag and a reason that `info` prints.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from objtrack_cli.core.poses import TfTree, make_transform, valid_samples
from objtrack_cli.errors import ConfigError, DecodeError, StreamError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.images import image_kind

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
)
# tf2's message, and tf's older twin (the same fields; ROS1 recordings before tf2, the TUM
# RGB-D benchmark's own .bag files)
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
WORLD_FRAME_PREFERENCE = ("map", "odom", "world")
CLASSIFY_TRIES = 20  # messages of an image topic tried before it is called unsupported


@dataclass(frozen=True)
class StreamOptions:
    """User overrides and tolerances. Times in milliseconds."""

    rgb_topic: str | None = None
    depth_topic: str | None = None
    camera_info_topic: str | None = None
    pose_topic: str | None = None  # a pose topic, or "tf"
    world_frame: str | None = None
    base_frame: str | None = None  # frame the pose topic describes, when the message does not say
    extrinsic: tuple[float, ...] | None = None  # body -> camera x y z qx qy qz qw
    intrinsics: tuple[float, float, float, float] | None = None  # fx fy cx cy
    sync_tolerance_ms: float = 30.0
    # How much later depth is stamped than colour for images taken together (a driver's
    # stamping latency): depth stamps are paired as if this much earlier. 0: as stamped.
    depth_offset_ms: float = 0.0
    max_pose_gap_ms: float = 250.0
    pose_slack_ms: float = 25.0


@dataclass
class StreamMap:
    rgb: str
    depth: str
    camera_info: str | None
    pose: str  # topic name or "tf"
    world_frame: str
    camera_frame: str
    body_frame: str | None
    why: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # The frame a pose topic's messages are in, when --world-frame names another: the poses
    # are moved into the world through tf (None: they are in the world frame).
    pose_frame: str | None = None

    def to_dict(self) -> dict:
        return {
            "rgb": self.rgb,
            "depth": self.depth,
            "camera_info": self.camera_info,
            "pose": self.pose,
            "world_frame": self.world_frame,
            "camera_frame": self.camera_frame,
            "body_frame": self.body_frame,
            "why": self.why,
            "notes": self.notes,
            **({"pose_frame": self.pose_frame} if self.pose_frame else {}),
        }


def _ambiguous(what: str, flag: str, candidates: list[str]) -> StreamError:
    return StreamError(f"several {what} topics: {', '.join(candidates)}; pick one with {flag}")


def _rank_image_topics(topics: list[str], prefer: tuple[str, ...]) -> list[str]:
    """Drop a '/compressed' twin of a raw topic, then keep those naming a preferred word."""
    names = set(topics)
    topics = [t for t in topics if not any(t != o and t.startswith(o + "/") for o in names)]
    for word in prefer:
        hits = [t for t in topics if word in t.lower()]
        if hits:
            return hits
    return topics


def _image_parts(topic: str) -> tuple[list[str], str]:
    """A topic's path without its transport suffixes (`compressed`, ...), split into the
    namespace's parts and the image's own name (`image_raw`, `image_rect_color`, realsense2's
    `image_rect_raw`, kinect2_bridge's `image_color_rect`; '' when the last part is no image
    name)."""
    parts = topic.strip("/").split("/")
    while parts and parts[-1] in TRANSPORTS:
        parts.pop()
    if parts and parts[-1].startswith("image"):
        return parts[:-1], parts[-1]
    return parts, ""


def topic_namespace(topic: str) -> str:
    """The camera namespace a topic belongs to, so that `.../depth/image_rect_raw` finds
    `.../depth/camera_info`: its path without the image's own name and transport suffixes."""
    return "/".join(_image_parts(topic)[0])


TRANSPORTS = ("compressed", "compressedDepth", "qoi", "theora", "zstd")


def zero_is_sim_time(stamps, received_ns: int) -> bool:
    """Whether a topic's stamps of 0 are real: its other stamps are on another clock than the
    receive time of a message stamped 0 (a simulator's clock, which starts at 0, recorded
    with wall-clock log times), so that receive time would put the message decades away.
    On the receive time's clock, a 0 is an unset header and the receive time stands in."""
    arr = np.asarray(stamps, dtype=np.int64)
    nonzero = arr[arr > 0]
    if not len(nonzero):
        return False
    return abs(float(np.median(nonzero)) - received_ns) > 86_400e9  # more than a day apart


def msg_stamp(msg, fallback: int) -> int:
    h = getattr(msg, "header", None)
    if h is None:
        return fallback
    ns = int(h.stamp.sec) * 1_000_000_000 + int(
        getattr(h.stamp, "nanosec", getattr(h.stamp, "nsec", 0))
    )
    return ns if ns > 0 else fallback


def _vec(v) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _quat(q) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def pose_of(msgtype: str, msg) -> tuple[str, str | None, tuple, tuple]:
    """(parent frame, child frame or None, translation, quaternion) of one pose message."""
    parent = msg.header.frame_id.lstrip("/")
    if msgtype.endswith("/Odometry"):
        p = msg.pose.pose
        return (
            parent,
            msg.child_frame_id.lstrip("/") or None,
            _vec(p.position),
            _quat(p.orientation),
        )
    if msgtype.endswith("/PoseWithCovarianceStamped"):
        p = msg.pose.pose
        return parent, None, _vec(p.position), _quat(p.orientation)
    if msgtype.endswith("/PoseStamped"):
        return parent, None, _vec(msg.pose.position), _quat(msg.pose.orientation)
    tr = msg.transform
    return parent, msg.child_frame_id.lstrip("/") or None, _vec(tr.translation), _quat(tr.rotation)


def _note(notes: list[str] | None, note: str) -> None:
    if notes is not None and note not in notes:
        notes.append(note)


def _static_sample(
    parent: str, child: str, t: tuple, q: tuple, notes: list[str] | None
) -> tuple | None:
    """A static transform's quaternion as PoseSeries takes a dynamic one (core/poses.py
    valid_samples): None (not used) for NaN or infinite values, normalised when it is not
    unit length; said in `notes`. A zero quaternion is left to TfTree (the identity)."""
    ok, norm = valid_samples(np.array([t]), np.array([q]))
    if not ok[0] and not (np.isfinite([*t, *q]).all() and norm[0] <= 1e-6):
        _note(
            notes,
            f"tf_static {parent} -> {child} has NaN, infinite or overflowing values: not used",
        )
        return None
    if ok[0] and abs(norm[0] - 1) > 1e-3:
        _note(
            notes,
            f"tf_static {parent} -> {child}: quaternion of norm {norm[0]:g}, not unit length: "
            "normalised",
        )
        return tuple(float(v) for v in np.asarray(q) / norm[0])
    return q


def add_tf(tree: TfTree, bag: Bag, raw, notes: list[str] | None = None) -> None:
    """The transforms of one tf message into `tree`. A static transform given again with
    other values replaces the earlier one (tf_static is latched: the last one published
    wins), said in `notes`; undecodable messages are skipped. Bad dynamic samples are
    dropped or normalised by PoseSeries (and noted by io/frames.py), bad static ones here."""
    try:
        msg = bag.decode(raw.topic, raw.data)
    except DecodeError:
        return
    is_static = raw.topic.rstrip("/").endswith("tf_static")
    for tr in msg.transforms:
        t, q = _vec(tr.transform.translation), _quat(tr.transform.rotation)
        parent, child = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
        if is_static:
            q = _static_sample(parent, child, t, q, notes)
            if q is None:
                continue
        if is_static and notes is not None and (parent, child) in tree.static:
            before = tree.static[(parent, child)]
            if not np.allclose(before, make_transform(t, q), atol=1e-6):
                note = (
                    f"tf_static gives {parent} -> {child} more than once with different values: "
                    "the last one published is used for every frame"
                )
                if note not in notes:
                    notes.append(note)
        tree.add(parent, child, msg_stamp(tr, raw.log_ns), t, q, is_static)


def several_parents(tree: TfTree) -> dict[str, list[str]]:
    """Frames that tf gives more than one parent (a tree has one): frame -> parents."""
    parents: dict[str, set[str]] = {}
    for p, c in list(tree.static) + list(tree.dynamic):
        parents.setdefault(c, set()).add(p)
    return {c: sorted(ps) for c, ps in sorted(parents.items()) if len(ps) > 1}


def _infrared(topic: str, msg) -> bool:
    """A mono16 image on a topic named as an infrared camera's (`ir`, `infra1`, ...):
    intensities, which read as millimetres would make a depth image of nonsense."""
    words = re.split(r"[^a-z0-9]+", topic.lower())
    named = any(w == "ir" or w.startswith("infra") for w in words)
    return named and str(getattr(msg, "encoding", "")).lower() == "mono16"


def _parents_text(tree: TfTree) -> str:
    two = several_parents(tree)
    return "; ".join(f"tf gives {c!r} {len(ps)} parents ({', '.join(ps)})" for c, ps in two.items())


def read_tf(bag: Bag) -> TfTree:
    tree = TfTree()
    for raw in bag.messages(bag.topics_of(*TF_TYPES)):
        add_tf(tree, bag, raw)
    tree.break_cycles()
    return tree


def intrinsics_of(msg) -> tuple[np.ndarray, np.ndarray, int, int, str]:
    K = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=float).reshape(3, 3)
    D = np.asarray(getattr(msg, "d", getattr(msg, "D", [])), dtype=float).reshape(-1)
    return K, D, int(msg.width), int(msg.height), msg.header.frame_id.lstrip("/")


def projection_of(msg) -> np.ndarray | None:
    """The camera matrix of the CameraInfo's P (its left 3x3), or None when P is not 3x4."""
    P = np.asarray(getattr(msg, "p", getattr(msg, "P", [])), dtype=float).reshape(-1)
    return P.reshape(3, 4)[:, :3].copy() if P.size == 12 else None


def is_rectified(topic: str) -> bool:
    """Whether a topic's name says its images are already rectified (image_proc's
    `image_rect`, `image_rect_color`, realsense2_camera's depth `image_rect_raw`,
    kinect2_bridge's `image_color_rect`). Such images share the raw camera's CameraInfo, whose
    D describes the raw lens and whose P, not K, is their camera matrix (REP 104 /
    sensor_msgs/CameraInfo)."""
    name = _image_parts(topic)[1]
    return name.startswith("image_rect") or name.endswith("_rect")


def camera_matrix(msg, rectified: bool) -> tuple[np.ndarray, np.ndarray, str]:
    """K and D to project a topic's images with, and a note when they are not the message's
    K and D: P and no distortion for rectified images, and P when K is unset (zeros) but P is
    a camera's."""
    K, D = intrinsics_of(msg)[:2]
    P = projection_of(msg)
    p_ok = P is not None and k_problem(P) is None
    if rectified and p_ok:
        return P, np.zeros(0), "rectified images: the camera matrix is P, no distortion applied"
    if k_problem(K) is not None and p_ok:
        return P, np.zeros(0), "K is unusable: the camera matrix is taken from P"
    return K, D, ""


def distortion_model(msg) -> str:
    return str(getattr(msg, "distortion_model", "") or "").strip().lower()


MIN_FOCAL_PX = 1.0  # below a pixel no lens exists, and OpenCV calls the matrix singular
MAX_FOCAL_PX = 1e6  # a 1 degree view of a 17k-pixel image: beyond, a damaged or unset value
# A principal point more than this many focal lengths from the image's corner (a view over
# 157 degrees to one side; fisheyes stay near 3) is a typo, not a lens.
MAX_CENTRE_OFF = 5.0


# objtrack projects with fx, fy, cx, cy alone: a skew beyond this share of fx (cameras have
# none) means the matrix is not a camera's K (a transposed or garbled one).
MAX_SKEW = 0.1
PINHOLE_TOL = 1e-6  # on K's lower triangle (0 0 in a pinhole matrix) and K[2, 2] (1)


def k_problem(K: np.ndarray) -> str | None:
    """Why objtrack cannot project with K (None: it can): it needs all values finite, focal
    lengths of a pixel to MAX_FOCAL_PX, a centre within MAX_CENTRE_OFF focal lengths (what
    --intrinsics is held to as well), and a pinhole matrix: bottom row 0 0 1 (a transposed
    K has cx cy 1 there), nothing below the diagonal and a skew under MAX_SKEW fx."""
    if not np.isfinite(K).all():
        return "not all finite"
    fx, fy = K[0, 0], K[1, 1]
    if not (MIN_FOCAL_PX <= fx <= MAX_FOCAL_PX and MIN_FOCAL_PX <= fy <= MAX_FOCAL_PX):
        return f"focal lengths {fx:g}, {fy:g} outside 1 to 1e6 pixels"
    if not (abs(K[0, 2]) / fx <= MAX_CENTRE_OFF and abs(K[1, 2]) / fy <= MAX_CENTRE_OFF):
        return f"centre {K[0, 2]:g}, {K[1, 2]:g} over {MAX_CENTRE_OFF:g} focal lengths off"
    below = (K[1, 0], K[2, 0], K[2, 1], K[2, 2] - 1)
    if max(abs(v) for v in below) > PINHOLE_TOL:
        return (
            f"not a pinhole matrix (bottom row {K[2, 0]:g} {K[2, 1]:g} {K[2, 2]:g}, K[1][0] "
            f"{K[1, 0]:g}; transposed?)"
        )
    if abs(K[0, 1]) > MAX_SKEW * fx:
        return f"skew {K[0, 1]:g} over {MAX_SKEW:g} fx"
    return None


def usable_k(K: np.ndarray) -> bool:
    """A K objtrack can project with (see k_problem)."""
    return k_problem(K) is None


class StreamChooser:
    """The image topics' kinds (from their first messages, kept for the camera setup) and,
    given the tf tree, the StreamMap."""

    def __init__(self, bag: Bag, options: StreamOptions) -> None:
        self.bag = bag
        self.options = options
        self.kinds: dict[str, str] = {}
        self.first: dict[str, object] = {}
        self._classify_images()

    def choose(self, tf: TfTree) -> StreamMap:
        self.tf = tf
        return self._choose()

    def _classify_images(self) -> None:
        """Each image topic's kind, from its first message that decodes (kept: depth setup
        reads it again); a few broken ones first (a zero-length payload) do not condemn the
        topic, a topic none of whose first CLASSIFY_TRIES messages decodes is unsupported."""
        self.first: dict[str, object] = {}
        for topic in self.bag.topics_of(*IMAGE_TYPES):
            info = self.bag.topics[topic]
            self.kinds[topic] = "empty"
            failed = None
            for n, raw in enumerate(self.bag.messages([topic])):
                try:
                    msg = self.bag.decode(topic, raw.data)
                except DecodeError as err:
                    failed = failed or err
                    if n + 1 >= CLASSIFY_TRIES:
                        break
                    continue
                self.first[topic] = raw
                self.kinds[topic] = image_kind(info.msgtype, msg)
                if self.kinds[topic] == "depth" and _infrared(topic, msg):
                    self.kinds[topic] = "mono"  # intensities, not millimetres
                break
            if topic not in self.first and failed is not None:
                self.kinds[topic] = f"unsupported:{failed}"

    def _no_images(self) -> str:
        """Why a bag has no image topic objtrack reads: none recorded, or images in an encoding
        it does not decode (a Foxglove-schema MCAP: foxglove.RawImage in JSON or protobuf)."""
        other = sorted(
            {i.encoding for i in self.bag.topics.values() if i.encoding not in ("cdr", "ros1")}
        )
        looks = [t for t, i in self.bag.topics.items() if "image" in i.msgtype.lower()]
        if looks and other:
            return (
                f"its image topics ({', '.join(sorted(looks)[:3])}) are in {', '.join(other)} "
                "encoding (Foxglove schemas?): objtrack reads ROS messages (cdr, ros1) only"
            )
        return "the bag has no Image or CompressedImage topic"

    def _pick(
        self, what: str, flag: str, given: str | None, kind: str, prefer: tuple[str, ...]
    ) -> tuple[str, str]:
        if given:
            topic = self.bag.resolve(given)
            k = self.kinds.get(topic)
            if k is None:
                raise StreamError(f"{flag} {given}: not an Image/CompressedImage topic")
            if k.startswith("unsupported"):
                raise StreamError(f"{topic}: {k.split(':', 1)[1]} is not a supported encoding")
            if k == "empty":
                raise StreamError(f"{flag} {topic}: the topic has no messages")
            # Colour reads grey images too, depth reads grey PNGs (and says what they hold);
            # a colour topic as depth, or a depth topic as colour, cannot be read at all.
            wrong = {"color": "depth", "depth": "color"}[kind]
            if k == wrong:
                name = {"color": "colour", "depth": "depth"}[k]
                raise StreamError(
                    f"{flag} {topic}: a {name} image topic ({self._encoding(topic)}), not {what}; "
                    f"pass the {what} image topic"
                )
            return topic, f"given by {flag}"
        cands = sorted(t for t, k in self.kinds.items() if k == kind)
        if not cands:
            unsupported = [
                f"{t} ({k.split(':', 1)[1]})"
                for t, k in self.kinds.items()
                if k.startswith("unsupported")
            ]
            extra = f"; unsupported image topics: {', '.join(unsupported)}" if unsupported else ""
            if not self.kinds:  # no image topic at all: no flag can help
                raise StreamError(f"{self.bag.path}: {self._no_images()}")
            raise StreamError(
                f"{self.bag.path}: no {what} image topic found{extra}; pass {flag} if one exists"
            )
        ranked = _rank_image_topics(cands, prefer)
        if len(ranked) > 1:
            raise _ambiguous(what, flag, ranked)
        return ranked[0], f"the only {what} image topic" if len(
            cands
        ) == 1 else f"preferred among {', '.join(cands)}"

    def _encoding(self, topic: str) -> str:
        """The encoding or format of a topic's first decoded message, for messages."""
        msg = self.bag.decode(topic, self.first[topic].data)
        return str(getattr(msg, "encoding", None) or getattr(msg, "format", "") or "?")

    def _choose(self) -> StreamMap:
        o, bag = self.options, self.bag
        why: dict[str, str] = {}
        notes: list[str] = []
        rgb, why["rgb"] = self._pick(
            "colour", "--rgb-topic", o.rgb_topic, "color", ("color", "rgb")
        )
        depth, why["depth"] = self._pick(
            "depth", "--depth-topic", o.depth_topic, "depth", ("aligned", "registered", "depth")
        )
        if rgb == depth:  # a mono topic given as both: pass 2 could never pair them
            raise StreamError(
                f"{rgb} is both the colour and the depth topic; pass --rgb-topic and "
                "--depth-topic with two different topics"
            )

        first_rgb = bag.decode(rgb, self.first[rgb].data)
        camera_frame = first_rgb.header.frame_id.lstrip("/")

        infos = bag.topics_of(INFO_TYPE)
        info_topic = None
        if o.camera_info_topic:
            info_topic, why["camera_info"] = (
                bag.resolve(o.camera_info_topic),
                "given by --camera-info-topic",
            )
            got = bag.topics[info_topic].msgtype
            if got != INFO_TYPE:
                raise StreamError(
                    f"--camera-info-topic {o.camera_info_topic}: a {got} topic, not CameraInfo"
                )
        elif o.intrinsics is None:
            ns = topic_namespace(rgb)
            same_ns = [t for t in infos if topic_namespace(t.rsplit("/", 1)[0] + "/image") == ns]
            if same_ns:
                info_topic, why["camera_info"] = same_ns[0], f"beside {rgb}"
            elif len(infos) == 1:
                other = self._info_frame(infos[0])
                if other and camera_frame and other != camera_frame:
                    # the depth camera's (a topic list that forgot the colour one): its K
                    # would place every object off, and registration would be skipped
                    raise StreamError(
                        f"{bag.path}: no CameraInfo of the colour camera: the only one, "
                        f"{infos[0]}, is of frame {other!r}, not the colour images' "
                        f"{camera_frame!r}; pass --intrinsics fx,fy,cx,cy (or "
                        f"--camera-info-topic {infos[0]} if it does describe them)"
                    )
                info_topic, why["camera_info"] = infos[0], "the only CameraInfo topic"
            elif infos:
                by_frame = [t for t in infos if self._info_frame(t) == camera_frame]
                if len(by_frame) == 1:
                    info_topic, why["camera_info"] = (
                        by_frame[0],
                        f"frame_id {camera_frame} matches the image",
                    )
                else:
                    raise _ambiguous("CameraInfo", "--camera-info-topic", infos)
            else:
                raise StreamError(f"{bag.path}: no CameraInfo topic; pass --intrinsics fx,fy,cx,cy")
        else:
            why["camera_info"] = "--intrinsics given"

        self._pose_frame: str | None = None
        pose, world, body = self._choose_pose(camera_frame, why, notes)
        two = _parents_text(self.tf)
        if two:
            notes.append(f"{two}: tf must be a tree; the chain objtrack follows may be wrong")
        return StreamMap(
            rgb, depth, info_topic, pose, world, camera_frame, body, why, notes, self._pose_frame
        )

    def _tf_split(self, camera_frame: str) -> str:
        """Where the tf tree breaks, for the error message ('' when tf says nothing useful)."""
        two = _parents_text(self.tf)
        if two:
            return f" ({two}: tf must be a tree, fix the publishers or pass --pose-topic)"
        if not self.tf.dynamic:
            return ""
        moving = sorted({(self.tf.parents(p) or [p])[-1] for p, _ in self.tf.dynamic})
        if camera_frame not in self.tf.frames:
            return f" (tf moves {', '.join(moving)} but never mentions {camera_frame!r})"
        root = (self.tf.parents(camera_frame) or [camera_frame])[-1]
        return (
            f" (tf is split: {camera_frame!r} hangs under {root!r}, which no transform joins to "
            f"the moving tree of {', '.join(moving)}: the transform to {root!r} was not recorded)"
        )

    def _info_frame(self, topic: str) -> str:
        raw = next(iter(self.bag.messages([topic])), None)
        try:
            return self.bag.decode(topic, raw.data).header.frame_id.lstrip("/") if raw else ""
        except DecodeError:
            return ""

    def _choose_pose(
        self, camera_frame: str, why: dict, notes: list
    ) -> tuple[str, str, str | None]:
        o, bag = self.options, self.bag
        pose_topics = bag.topics_of(*POSE_TYPES)
        tf_frames = self.tf.frames
        if o.pose_topic and o.pose_topic != "tf":
            topic = bag.resolve(o.pose_topic)
            if bag.topics[topic].msgtype not in POSE_TYPES:
                raise StreamError(
                    f"--pose-topic {topic}: {bag.topics[topic].msgtype} is not a pose type ({', '.join(POSE_TYPES)})"
                )
            why["pose"] = "given by --pose-topic"
            return self._pose_topic_frames(topic, camera_frame, notes)
        if camera_frame in tf_frames and self.tf.dynamic:
            ancestors = self.tf.parents(camera_frame)
            if o.world_frame:
                world = o.world_frame.lstrip("/")
                if self.tf.path(world, camera_frame) is None:
                    raise StreamError(
                        f"tf has no chain from --world-frame {world} to camera frame {camera_frame}"
                    )
            else:
                world = next(
                    (f for f in WORLD_FRAME_PREFERENCE if f in ancestors),
                    ancestors[-1] if ancestors else None,
                )
            dyn = world is not None and any(
                e in self.tf.dynamic for e, _ in self.tf.path(world, camera_frame) or []
            )
            if (
                dyn
                and not o.world_frame
                and o.pose_topic != "tf"
                and world not in WORLD_FRAME_PREFERENCE
                and pose_topics
            ):
                # tf moves only the robot's joints (a pan head) up to a root that is no world
                # frame (base_link): a map in the robot's own frame. The pose topic places
                # the robot; tf's joints become its extrinsic.
                notes.append(
                    f"tf's root {world!r} above camera frame {camera_frame!r} is no world frame "
                    "(map, odom, world): the pose topic places the robot"
                )
                dyn = False
            if world is not None and dyn:
                if o.extrinsic is not None:
                    raise ConfigError(
                        f"--extrinsic applies to a pose topic, but the pose comes from the tf "
                        f"chain {world} -> {camera_frame}, which already holds the camera: drop "
                        "--extrinsic, or pass --pose-topic to use a pose topic with it"
                    )
                why["pose"] = f"tf chain {world} -> {camera_frame}"
                return "tf", world, None
        if o.pose_topic == "tf":
            raise StreamError(
                f"--pose-topic tf: tf has no moving chain to camera frame {camera_frame!r}"
            )
        if not pose_topics:
            split = self._tf_split(camera_frame)
            raise StreamError(
                f"{bag.path}: no pose source: no Odometry/PoseStamped/TransformStamped topic and no "
                f"moving tf chain to camera frame {camera_frame!r}{split}; pass --pose-topic"
            )
        if len(pose_topics) > 1:
            odom = [t for t in pose_topics if bag.topics[t].msgtype.endswith("/Odometry")]
            if len(odom) != 1:
                raise _ambiguous("pose", "--pose-topic", pose_topics)
            pose_topics = odom
        why["pose"] = (
            f"the only {'odometry' if bag.topics[pose_topics[0]].msgtype.endswith('Odometry') else 'pose'} topic"
        )
        return self._pose_topic_frames(pose_topics[0], camera_frame, notes)

    def _pose_topic_frames(
        self, topic: str, camera_frame: str, notes: list
    ) -> tuple[str, str, str | None]:
        raw = next(iter(self.bag.messages([topic])), None)
        if raw is None:
            raise StreamError(f"{topic}: pose topic has no messages")
        try:
            msg = self.bag.decode(topic, raw.data)
        except DecodeError as err:
            raise StreamError(f"{topic}: its first pose message does not decode ({err})") from err
        parent, child, _, _ = pose_of(self.bag.topics[topic].msgtype, msg)
        parent = (parent or "").lstrip("/")
        world = (self.options.world_frame or parent or "world").lstrip("/")
        if self.options.world_frame and parent and world != parent:
            # --world-frame map with /odom in odom: the poses go through tf's map -> odom
            if self.tf.path(world, parent) is None:
                raise StreamError(
                    f"--world-frame {world}: tf has no chain from {world} to {parent}, the frame "
                    f"of {topic}'s poses; drop --world-frame to map in {parent}"
                )
            self._pose_frame = parent
        body = (self.options.base_frame or child or "").lstrip("/") or None
        return topic, world, body
