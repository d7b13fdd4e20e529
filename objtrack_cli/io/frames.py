"""Synchronised RGB + depth + pose frames from the streams chosen in a bag.

Pass 1 reads header stamps (straight from the serialised bytes), camera info and every
pose/tf message; the streams are chosen (io/streams.py), K and the image size fixed, the
stamps paired (core/sync.py) and the poses sampled. Pass 2 streams the image payloads and
hands out frames whose RGB and depth are decoded only when asked for.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from objtrack_cli.core.geometry import DepthRegistration, register_depth
from objtrack_cli.core.poses import PoseSeries, TfTree, invert, make_transform
from objtrack_cli.core.sync import pair_nearest
from objtrack_cli.core.types import Camera
from objtrack_cli.errors import DecodeError, StreamError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.images import decode_color, decode_depth
from objtrack_cli.io.streams import (
    INFO_TYPE,
    POSE_TYPES,
    TF_TYPE,
    StreamChooser,
    StreamMap,
    StreamOptions,
    add_tf,
    intrinsics_of,
    msg_stamp,
    pose_of,
    read_tf,
    topic_namespace,
)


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


class FrameSource:
    """Streams chosen in a bag, and its synchronised frames."""

    def __init__(self, bag: Bag, options: StreamOptions | None = None) -> None:
        self.bag = bag
        self.options = options or StreamOptions()
        self.drops: Counter[str] = Counter()
        chooser = StreamChooser(bag, self.options)
        self.kinds = chooser.kinds
        self._first = chooser.first
        self._scan()
        self.streams = chooser.choose(self.tf)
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
                add_tf(self.tf, bag, raw)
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
            stamps.append(msg_stamp(msg, log_ns))
            ts.append(t)
            qs.append(q)
        return stamps, ts, qs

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
        self._probe_size(self._first[s.rgb])
        self._depth_setup(first_depth)

        rgb = np.asarray(rgb_stamps, dtype=np.int64)
        dep = np.asarray(depth_stamps, dtype=np.int64)
        pairing = pair_nearest(rgb, dep, tol)
        if pairing.repeated:
            self.drops["repeated colour stamp"] += pairing.repeated
        if pairing.unmatched:
            self.drops[f"no depth within {o.sync_tolerance_ms:g} ms"] += pairing.unmatched
        ok_rgb = pairing.rgb_index
        stamps = rgb[ok_rgb]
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
                di = int(pairing.depth_index[j])
                plan.append((int(stamps[j]), int(ri), di, int(dep[di]), T[j]))
        plan.sort(key=lambda p: (p[0], p[1]))
        self.plan = plan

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

    def _probe_size(self, first_rgb) -> None:
        """Fix K and the image size before any frame, from the first colour image, so that
        `info` (which reads no frame) and `run` report the same intrinsics. An undecodable
        first image leaves the check to the first frame that decodes."""
        bag, topic = self.bag, self.streams.rgb
        try:
            msg = bag.decode(topic, first_rgb.data)
            w, h = int(getattr(msg, "width", 0)), int(getattr(msg, "height", 0))
            if not w:  # compressed: the size is in the image itself
                h, w = decode_color(bag.topics[topic].msgtype, msg).shape[:2]
        except DecodeError:
            return
        self._fit_intrinsics(w, h)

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
                if topic_namespace(t.rsplit("/", 1)[0] + "/image") == topic_namespace(s.depth)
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
                return self._registration(d.shape, (h, w))(d)
            if d.shape != (h, w):
                import cv2

                d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
            return d

        return load

    @property
    def registration(self) -> DepthRegistration | None:
        """The registration of the last depth image decoded (None: depth is registered)."""
        return self._reg[1] if self._reg else None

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


__all__ = [
    "INFO_TYPE",
    "Frame",
    "FrameSource",
    "StreamMap",
    "StreamOptions",
    "intrinsics_of",
    "invert",
    "pose_of",
    "read_tf",
    "register_depth",
]
