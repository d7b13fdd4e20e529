"""Which topics to use, and synchronised RGB + depth + pose frames from them.

Pass 1 reads header stamps (straight from the serialised bytes), camera info and every
pose/tf message, then pairs and interpolates. Pass 2 streams the image payloads and hands
out frames whose RGB and depth are decoded only when asked for.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from objtrack_cli.core.geometry import DepthRegistration, RegisteredDepth, register_depth
from objtrack_cli.core.poses import PoseSeries, TfTree, invert, make_transform
from objtrack_cli.core.types import Camera
from objtrack_cli.errors import DecodeError, StreamError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.images import decode_color, decode_depth, image_kind

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
)
TF_TYPE = "tf2_msgs/msg/TFMessage"
WORLD_FRAME_PREFERENCE = ("map", "odom", "world")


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
        }


@dataclass
class Frame:
    """One synchronised RGB-D-pose frame. `bgr` and `depth` decode on first access."""

    index: int
    stamp_ns: int
    depth_stamp_ns: int
    K: np.ndarray
    D: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray
    _bgr: object = None
    _depth: object = None

    @property
    def bgr(self) -> np.ndarray:
        if callable(self._bgr):
            self._bgr = self._bgr()
        return self._bgr

    @property
    def depth(self) -> np.ndarray:
        if callable(self._depth):
            self._depth = self._depth()
        return self._depth

    @property
    def camera(self) -> Camera:
        return Camera(self.K, self.width, self.height, self.T_world_cam)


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


def _namespace(topic: str) -> str:
    parts = topic.strip("/").split("/")
    while parts and parts[-1] in (
        "compressed",
        "compressedDepth",
        "image_raw",
        "image_rect_color",
        "image_rect",
        "image_color",
        "image",
        "qoi",
    ):
        parts.pop()
    return "/".join(parts)


def _stamp(msg, fallback: int) -> int:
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


def _add_tf(tree: TfTree, bag: Bag, raw) -> None:
    try:
        msg = bag.decode(raw.topic, raw.data)
    except DecodeError:
        return
    is_static = raw.topic.rstrip("/").endswith("tf_static")
    for tr in msg.transforms:
        tree.add(
            tr.header.frame_id,
            tr.child_frame_id,
            _stamp(tr, raw.log_ns),
            _vec(tr.transform.translation),
            _quat(tr.transform.rotation),
            is_static,
        )


def read_tf(bag: Bag) -> TfTree:
    tree = TfTree()
    for raw in bag.messages(bag.topics_of(TF_TYPE)):
        _add_tf(tree, bag, raw)
    return tree


def intrinsics_of(msg) -> tuple[np.ndarray, np.ndarray, int, int, str]:
    K = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=float).reshape(3, 3)
    D = np.asarray(getattr(msg, "d", getattr(msg, "D", [])), dtype=float)
    return K, D, int(msg.width), int(msg.height), msg.header.frame_id.lstrip("/")


class FrameSource:
    """Streams chosen in a bag, and its synchronised frames."""

    def __init__(self, bag: Bag, options: StreamOptions | None = None) -> None:
        self.bag = bag
        self.options = options or StreamOptions()
        self.drops: Counter[str] = Counter()
        self.kinds: dict[str, str] = {}
        self._classify_images()
        self._scan()
        self.streams = self._choose()
        self._plan()

    def _scan(self) -> None:
        """Pass 1, in one read of the bag: tf, the messages of every pose topic, and the header
        stamps of every usable image topic. Reading a big bag costs the same for one topic as
        for all of them (chunks interleave topics), so streams are chosen afterwards; pose
        messages are kept as bytes and only the chosen topic's are decoded."""
        bag = self.bag
        tf_topics = set(bag.topics_of(TF_TYPE))
        pose_topics = set(bag.topics_of(*POSE_TYPES))
        images = {t for t, k in self.kinds.items() if k in ("color", "depth", "mono")}
        self.tf = TfTree()
        self._stamps: dict[str, list[int]] = {t: [] for t in images}
        self._pose_raw: dict[str, list[tuple[int, bytes]]] = {t: [] for t in pose_topics}
        for raw in bag.messages(tf_topics | pose_topics | images):
            topic = raw.topic
            if topic in images:
                self._stamps[topic].append(bag.header_stamp(topic, raw.data) or raw.log_ns)
            elif topic in tf_topics:
                _add_tf(self.tf, bag, raw)
            else:
                self._pose_raw[topic].append((raw.log_ns, bytes(raw.data)))

    def _pose_samples(self, topic: str) -> tuple[list[int], list[tuple], list[tuple]]:
        """Stamps, translations and quaternions of one pose topic, in bag order."""
        bag, msgtype = self.bag, self.bag.topics[topic].msgtype
        stamps, ts, qs = [], [], []
        for log_ns, data in self._pose_raw[topic]:
            try:
                msg = bag.decode(topic, data)
            except DecodeError:
                self.drops["undecodable pose message"] += 1
                continue
            _, _, t, q = pose_of(msgtype, msg)
            stamps.append(_stamp(msg, log_ns))
            ts.append(t)
            qs.append(q)
        return stamps, ts, qs

    # ------------------------------------------------------------ stream choice
    def _classify_images(self) -> None:
        """Each image topic's kind, from its first message (kept: depth setup reads it again)."""
        self._first: dict[str, object] = {}
        for topic in self.bag.topics_of(*IMAGE_TYPES):
            info = self.bag.topics[topic]
            try:
                raw = self._first[topic] = next(iter(self.bag.messages([topic])))
                self.kinds[topic] = image_kind(info.msgtype, self.bag.decode(topic, raw.data))
            except StopIteration:
                self.kinds[topic] = "empty"
            except DecodeError as err:
                self.kinds[topic] = f"unsupported:{err}"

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
            return topic, f"given by {flag}"
        cands = sorted(t for t, k in self.kinds.items() if k == kind)
        if not cands:
            unsupported = [
                f"{t} ({k.split(':', 1)[1]})"
                for t, k in self.kinds.items()
                if k.startswith("unsupported")
            ]
            extra = f"; unsupported image topics: {', '.join(unsupported)}" if unsupported else ""
            raise StreamError(
                f"{self.bag.path}: no {what} image topic found{extra}; pass {flag} if one exists"
            )
        ranked = _rank_image_topics(cands, prefer)
        if len(ranked) > 1:
            raise _ambiguous(what, flag, ranked)
        return ranked[0], f"the only {what} image topic" if len(
            cands
        ) == 1 else f"preferred among {', '.join(cands)}"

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

        first_rgb = bag.decode(rgb, self._first[rgb].data)
        camera_frame = first_rgb.header.frame_id.lstrip("/")

        infos = bag.topics_of(INFO_TYPE)
        info_topic = None
        if o.camera_info_topic:
            info_topic, why["camera_info"] = (
                bag.resolve(o.camera_info_topic),
                "given by --camera-info-topic",
            )
        elif o.intrinsics is None:
            ns = _namespace(rgb)
            same_ns = [t for t in infos if _namespace(t.rsplit("/", 1)[0] + "/image") == ns]
            if same_ns:
                info_topic, why["camera_info"] = same_ns[0], f"beside {rgb}"
            elif len(infos) == 1:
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

        pose, world, body = self._choose_pose(camera_frame, why, notes)
        return StreamMap(rgb, depth, info_topic, pose, world, camera_frame, body, why, notes)

    def _tf_split(self, camera_frame: str) -> str:
        """Where the tf tree breaks, for the error message ('' when tf says nothing useful)."""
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
        return self.bag.decode(topic, raw.data).header.frame_id.lstrip("/") if raw else ""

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
            if world is not None and dyn:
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
        parent, child, _, _ = pose_of(
            self.bag.topics[topic].msgtype, self.bag.decode(topic, raw.data)
        )
        world = (self.options.world_frame or parent or "world").lstrip("/")
        body = (self.options.base_frame or child or "").lstrip("/") or None
        return topic, world, body

    # ------------------------------------------------------------ pass 1
    def _plan(self) -> None:
        o, bag, s = self.options, self.bag, self.streams
        tol = int(o.sync_tolerance_ms * 1e6)
        rgb_stamps, depth_stamps = self._stamps[s.rgb], self._stamps[s.depth]
        first_depth = self._first.get(s.depth)
        self.counts = {"rgb": len(rgb_stamps), "depth": len(depth_stamps)}
        if not rgb_stamps or not depth_stamps:
            raise StreamError(
                f"{bag.path}: {'no colour' if not rgb_stamps else 'no depth'} messages to pair"
            )
        self._intrinsics()
        self._depth_setup(first_depth)

        rgb = np.asarray(rgb_stamps, dtype=np.int64)
        dep = np.asarray(depth_stamps, dtype=np.int64)
        pairs = self._pair(rgb, dep, tol)
        ok_rgb = np.array(sorted(pairs), dtype=np.int64)
        stamps = rgb[ok_rgb] if len(ok_rgb) else np.zeros(0, np.int64)
        T, code = self._poses(stamps)
        self._pose_raw.clear()  # decoded where used; the bytes are not needed again
        plan = []
        for j, ri in enumerate(ok_rgb):
            if code[j] == 1:
                self.drops["no pose at stamp (outside the pose stream, no extrapolation)"] += 1
            elif code[j] == 2:
                self.drops[f"pose gap over {o.max_pose_gap_ms:g} ms"] += 1
            elif not np.isfinite(T[j]).all():
                self.drops["invalid pose"] += 1
            else:
                plan.append(
                    (int(stamps[j]), int(ri), int(pairs[int(ri)][0]), int(pairs[int(ri)][1]), T[j])
                )
        plan.sort(key=lambda p: (p[0], p[1]))
        self.plan = plan

    def _pair(self, rgb: np.ndarray, dep: np.ndarray, tol: int) -> dict[int, tuple[int, int]]:
        """Nearest depth within tolerance, each depth used at most once (closest pairs first)."""
        order = np.argsort(dep, kind="stable")
        ds = dep[order]
        cands = []
        seen_rgb: set[int] = set()
        for i, t in enumerate(rgb):
            if int(t) in seen_rgb:
                self.drops["repeated colour stamp"] += 1
                continue
            seen_rgb.add(int(t))
            k = np.searchsorted(ds, t)
            for j in (k - 1, k, k + 1):
                if 0 <= j < len(ds) and abs(int(ds[j]) - int(t)) <= tol:
                    cands.append((abs(int(ds[j]) - int(t)), i, int(order[j])))
        cands.sort()
        used_r, used_d, pairs = set(), set(), {}
        for _dt, i, j in cands:
            if i in used_r or j in used_d:
                continue
            used_r.add(i)
            used_d.add(j)
            pairs[i] = (j, int(dep[j]))
        missing = len(seen_rgb) - len(pairs)
        if missing:
            self.drops[f"no depth within {self.options.sync_tolerance_ms:g} ms"] += missing
        return pairs

    def _poses(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o, s = self.options, self.streams
        gap, slack = int(o.max_pose_gap_ms * 1e6), int(o.pose_slack_ms * 1e6)
        if s.pose == "tf":
            got = self.tf.lookup(s.world_frame, s.camera_frame, stamps, gap, slack)
            assert got is not None
            return got
        st, ts, qs = self._pose_samples(s.pose)
        series = PoseSeries.from_samples(st, ts, qs)
        if st and not len(series):
            raise StreamError(
                f"{s.pose}: none of its {len(st)} poses is usable (NaN values or zero "
                "quaternions); pick another source with --pose-topic"
            )
        if series.dropped:
            s.notes.append(
                f"{series.dropped} pose samples dropped (NaN, zero quaternion or repeated stamp)"
            )
        if series.renormalised:
            s.notes.append(
                f"{series.renormalised} pose quaternions were not unit length: normalised"
            )
        T_wb, code = series.at(stamps, gap, slack)
        T_bc = self._extrinsic(stamps, gap, slack)
        return T_wb @ T_bc, code

    def _extrinsic(self, stamps, gap, slack) -> np.ndarray:
        o, s = self.options, self.streams
        if o.extrinsic is not None:
            s.notes.append("camera extrinsic given by --extrinsic")
            return make_transform(o.extrinsic[:3], o.extrinsic[3:])
        if s.body_frame is None or s.body_frame == s.camera_frame:
            s.notes.append(
                f"pose taken as the pose of camera frame {s.camera_frame!r} (no body frame known)"
            )
            return np.eye(4)
        got = self.tf.lookup(s.body_frame, s.camera_frame, stamps, gap, slack)
        if got is None:
            raise StreamError(
                f"no tf chain from pose frame {s.body_frame!r} to camera frame {s.camera_frame!r}; "
                "pass --extrinsic x,y,z,qx,qy,qz,qw (body -> camera)"
            )
        s.notes.append(f"camera extrinsic {s.body_frame} -> {s.camera_frame} from tf")
        return got[0]

    def _intrinsics(self) -> None:
        o, s, bag = self.options, self.streams, self.bag
        self._size_checked = False
        if o.intrinsics is not None:
            fx, fy, cx, cy = o.intrinsics
            self.K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
            self.D = np.zeros(0)
            self.size = None
        else:
            for raw in bag.messages([s.camera_info]):
                K, D, w, h, _ = intrinsics_of(bag.decode(raw.topic, raw.data))
                if K[0, 0] > 0 and K[1, 1] > 0 and np.isfinite(K).all():
                    self.K, self.D, self.size = K, D, (w, h)
                    break
            else:
                raise StreamError(
                    f"{s.camera_info}: camera info has an all-zero (or invalid) K; pass --intrinsics fx,fy,cx,cy"
                )
        if not (self.K[0, 0] > 0 and self.K[1, 1] > 0):
            raise StreamError("intrinsics must have positive fx and fy")

    def _depth_setup(self, first_depth) -> None:
        """Note whether depth is registered to colour; keep what registration needs."""
        s, bag = self.streams, self.bag
        self.register = None
        self._reg: tuple | None = None
        msg = bag.decode(first_depth.topic, first_depth.data)
        depth_frame = msg.header.frame_id.lstrip("/")
        if depth_frame and depth_frame != s.camera_frame:
            path = self.tf.path(s.camera_frame, depth_frame)
            dinfo = [
                t
                for t in bag.topics_of(INFO_TYPE)
                if _namespace(t.rsplit("/", 1)[0] + "/image") == _namespace(s.depth)
            ]
            if path is not None and dinfo:
                raw = next(iter(bag.messages([dinfo[0]])))
                Kd, _, _wd, _hd, _ = intrinsics_of(bag.decode(raw.topic, raw.data))
                T = self.tf.lookup(
                    s.camera_frame, depth_frame, np.zeros(1, np.int64), 2**62, 2**62
                )[0][0]
                self.register = (Kd, T)
                s.notes.append(
                    f"depth ({depth_frame}) registered into the colour camera ({s.camera_frame}) through tf"
                )
            else:
                s.notes.append(
                    f"depth frame {depth_frame!r} differs from colour frame {s.camera_frame!r} and no transform "
                    "or depth camera info is known: depth is assumed registered to colour"
                )

    # ------------------------------------------------------------ pass 2
    def __len__(self) -> int:
        return len(self.plan)

    def __iter__(self) -> Iterator[Frame]:
        s, bag = self.streams, self.bag
        rgb_type, depth_type = bag.topics[s.rgb].msgtype, bag.topics[s.depth].msgtype
        want_rgb = {p[1]: k for k, p in enumerate(self.plan)}
        want_depth = {p[2]: k for k, p in enumerate(self.plan)}
        got_rgb: dict[int, object] = {}
        got_depth: dict[int, object] = {}
        ri = di = 0
        nxt = 0
        for raw in bag.messages([s.rgb, s.depth]):
            if raw.topic == s.rgb:
                k = want_rgb.get(ri)
                ri += 1
                if k is not None:
                    got_rgb[k] = bytes(raw.data)
            else:
                k = want_depth.get(di)
                di += 1
                if k is not None:
                    got_depth[k] = bytes(raw.data)
            while nxt < len(self.plan) and nxt in got_rgb and nxt in got_depth:
                frame = self._frame(nxt, got_rgb.pop(nxt), got_depth.pop(nxt), rgb_type, depth_type)
                nxt += 1
                if frame is not None:
                    yield frame
        if nxt < len(self.plan):
            self.drops["image data missing (bag truncated?)"] += len(self.plan) - nxt

    def _frame(
        self, k: int, rgb_raw: bytes, depth_raw: bytes, rgb_type: str, depth_type: str
    ) -> Frame | None:
        stamp, _ri, _di, dstamp, T = self.plan[k]
        bag, s = self.bag, self.streams

        def rgb():
            return decode_color(rgb_type, bag.decode(s.rgb, rgb_raw))

        if not self._size_checked:
            try:
                msg = bag.decode(s.rgb, rgb_raw)
                w, h = int(getattr(msg, "width", 0)), int(getattr(msg, "height", 0))
                if not w:  # compressed: the size is in the image itself
                    h, w = rgb().shape[:2]
                self._fit_intrinsics(w, h)
            except DecodeError as err:
                if self.size is None:  # nothing else says how big the images are
                    self.drops[f"colour decode: {err}"] += 1
                    return None
                # trust the camera info for now, check again on the next frame
        try:
            dmsg = bag.decode(s.depth, depth_raw)
        except DecodeError as err:
            self.drops[f"depth decode: {err}"] += 1
            return None
        w, h = self.size
        depth_fn = self._depth_loader(depth_type, dmsg, w, h)
        return Frame(k, stamp, dstamp, self.K, self.D, w, h, T, rgb, depth_fn)

    def _fit_intrinsics(self, w: int, h: int) -> None:
        """Check the camera info against the real image size, once; scale K when only the
        resolution differs (a downscaled republish), refuse when the aspect ratio differs."""
        self._size_checked = True
        if self.size is None or self.size == (w, h):
            self.size = (w, h)
            return
        iw, ih = self.size
        sx, sy = w / iw, h / ih
        if abs(sx - sy) > 0.01 * max(sx, sy):
            raise StreamError(
                f"{self.streams.rgb}: images are {w}x{h} but {self.streams.camera_info} describes "
                f"{iw}x{ih} (another aspect ratio); pass --intrinsics fx,fy,cx,cy for the images"
            )
        K = self.K.copy()
        K[0, 0], K[0, 2] = K[0, 0] * sx, (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1], K[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
        self.K, self.size = K, (w, h)
        self.streams.notes.append(
            f"camera info describes {iw}x{ih} but images are {w}x{h}: intrinsics scaled by {sx:g}"
        )

    def _depth_loader(self, depth_type: str, dmsg, w: int, h: int):
        def load():
            d = decode_depth(depth_type, dmsg)
            if self.register is not None:
                return RegisteredDepth(d, self._registration(d.shape, (h, w)))
            if d.shape != (h, w):
                import cv2

                d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
            return d

        return load

    def _registration(self, depth_shape, shape) -> DepthRegistration:
        """The registration for these image sizes and the current K, built once."""
        key = (tuple(depth_shape), tuple(shape), self.K.tobytes())
        if self._reg is None or self._reg[0] != key:
            Kd, T = self.register
            self._reg = (key, DepthRegistration(Kd, self.K, T, depth_shape, shape))
        return self._reg[1]

    # ------------------------------------------------------------ reporting
    def report(self) -> dict:
        return {
            "streams": self.streams.to_dict(),
            "messages": self.counts,
            "frames": len(self.plan),
            "dropped": dict(sorted(self.drops.items())),
            "intrinsics": {
                "fx": self.K[0, 0],
                "fy": self.K[1, 1],
                "cx": self.K[0, 2],
                "cy": self.K[1, 2],
            },
            "image_size": list(self.size) if self.size else None,
        }


__all__ = ["Frame", "FrameSource", "StreamMap", "StreamOptions", "invert", "register_depth"]
