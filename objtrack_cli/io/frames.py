"""Synchronised RGB + depth + pose frames from the streams chosen in a bag.

Pass 1 reads header stamps (straight from the serialised bytes), camera info and every
pose/tf message; the streams are chosen (io/streams.py), K and the image size fixed, the
stamps paired (core/sync.py) and the poses sampled. Pass 2 streams the image payloads and
hands out frames whose RGB and depth are decoded only when asked for.

What is kept for the whole bag is kept compact (int64 arrays of stamps, one (N, 4, 4) array
of poses): on a long bag it is most of what grows with the number of frames.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise, takewhile

import numpy as np

from objtrack_cli.core.poses import NO_POSE, POSE_GAP, PoseSeries, TfTree, make_transform
from objtrack_cli.core.registration import DepthRegistration
from objtrack_cli.core.sync import median_step, pair_nearest
from objtrack_cli.core.types import Camera, Detection
from objtrack_cli.errors import DecodeError, StreamError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.distortion import Undistortion, distortion_of, implausible
from objtrack_cli.io.images import compressed_size, decode_color, decode_depth, refuse_size
from objtrack_cli.io.streams import (
    INFO_TYPE,
    POSE_TYPES,
    TF_TYPES,
    WORLD_FRAME_PREFERENCE,
    StreamChooser,
    StreamOptions,
    add_tf,
    camera_matrix,
    distortion_model,
    is_rectified,
    k_problem,
    msg_stamp,
    pose_of,
    topic_namespace,
    usable_k,
    zero_is_sim_time,
)

# A depth camera may have another resolution than colour (and colour another than its
# CameraInfo, a republish), but an image declaring more than this many times the pixels of
# the stream's sizes is damaged or hostile: refused before it is decoded (io/images.py).
MAX_PIXEL_RATIO = 16
# ... and never below this many pixels (8192 x 4096; 64 MiB of 16-bit depth): a depth camera
# may have several times the colour camera's pixels (a RealSense at 1280x720 beside colour at
# 424x240 is 9x) and a CameraInfo may be of a smaller size than its images, while a bomb
# declares hundreds of millions (20000 x 20000).
MIN_PIXEL_LIMIT = 1 << 25


@dataclass
class Frame:
    """One synchronised RGB-D-pose frame. `bgr` and `depth` decode on first access; `depth`
    is in the pinhole image of K (lens distortion removed, see io/distortion.py), and so are
    detections after `undistorted()`. `bgr` is the image as recorded."""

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
    undistortion: Undistortion | None = None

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

    def undistorted(self, detections: list[Detection]) -> list[Detection]:
        """Detections of the recorded (distorted) image moved into the pinhole image that K
        and `depth` describe; unchanged for a camera without distortion."""
        if self.undistortion is None or not detections:
            return detections
        return self.undistortion.detections(detections)

    def pinhole_bgr(self) -> np.ndarray:
        """The colour image in the pinhole camera (as the undistorted detections see it)."""
        return self.bgr if self.undistortion is None else self.undistortion.image(self.bgr)


@dataclass
class Plan:
    """The frames to hand out, in stamp order: colour stamp, index of the colour and of the
    depth message in their topics, depth stamp, and world <- camera pose."""

    stamps: np.ndarray  # int64
    rgb_index: np.ndarray  # int64
    depth_index: np.ndarray  # int64
    depth_stamps: np.ndarray  # int64
    poses: np.ndarray  # (N, 4, 4)

    def __len__(self) -> int:
        return len(self.stamps)

    def __getitem__(self, k: int) -> tuple[int, int, int, int, np.ndarray]:
        return (
            int(self.stamps[k]),
            int(self.rgb_index[k]),
            int(self.depth_index[k]),
            int(self.depth_stamps[k]),
            self.poses[k],
        )


NO_HEADER = -1  # pass 1's stamp of a message too short to hold a header
NEGATIVE_STAMP = -2  # and of one stamped before 1970 (a negative sec)
ZERO_STAMP = -3  # stamped 0, until the topic's other stamps say whether that is sim time


def _int64(values) -> np.ndarray:
    return np.array(values, dtype=np.int64)


def _series_notes(series: PoseSeries, source: str = "", repeated: bool = True) -> list[str]:
    """What PoseSeries dropped or normalised, for the run's notes: of a pose topic (`source`
    empty), or of one tf edge; `repeated`: count repeated stamps too (tf repeats its stamps
    harmlessly, a pose topic should not)."""
    notes = []
    dropped = series.dropped if repeated else series.invalid
    if dropped:
        why = "NaN or infinite values, zero quaternion" + (" or repeated stamp" if repeated else "")
        notes.append(f"{source}{dropped} pose samples dropped ({why})")
    if series.renormalised:
        notes.append(
            f"{source}{series.renormalised} pose quaternions were not unit length: normalised"
        )
    jumps = _jumps(series)
    if jumps:
        notes.append(f"warning: {source or 'poses: '}{jumps}")
    return notes


def _jumps(series: PoseSeries, speed: float = 10.0, least: int = 3) -> str:
    """Steps faster than a ground robot moves (10 m/s, over at least 5 cm) that the next step
    takes back, `least` times or more: one edge from two publishers that disagree (wheel
    odometry and an EKF both broadcasting odom -> base_link) zig-zags every pose between two
    tracks (a fast vehicle goes on: not said); '' when none."""
    if len(series) < 2:
        return ""
    dt = np.diff(series.stamps) / 1e9
    d = np.diff(series.t, axis=0)
    step = np.linalg.norm(d, axis=1)
    fast = (step > 0.05) & (step > speed * dt)
    # ... that the next step takes back (a zig-zag between two tracks), not a fast vehicle
    back = np.zeros(len(step), dtype=bool)
    if len(step) > 1:
        dot = np.einsum("ij,ij->i", d[:-1], d[1:])
        back[:-1] = dot < -0.5 * step[:-1] * step[1:]
    fast &= back
    n = int(fast.sum())
    if n < least:
        return ""
    k = int(np.argmax(np.where(fast, step, 0.0)))
    return (
        f"{n} jumps faster than {speed:g} m/s (the largest {step[k]:.2f} m in "
        f"{dt[k] * 1e3:.0f} ms): two publishers of one transform, or a reset? poses between "
        "the jumps are interpolated across them"
    )


class _PoseBytes:
    """One pose topic's messages, in bag order: their bytes in one buffer (an object and a
    tuple per message cost ~150 bytes more each)."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.log_ns, self.ends = array("q"), array("q")

    def add(self, raw) -> None:
        self.blob += raw.data
        self.log_ns.append(raw.log_ns)
        self.ends.append(len(self.blob))

    def __iter__(self) -> Iterator[tuple[int, memoryview]]:
        view, start = memoryview(self.blob), 0
        for log_ns, end in zip(self.log_ns, self.ends, strict=True):
            yield log_ns, view[start:end]
            start = end


class FrameSource:
    """Streams chosen in a bag, and its synchronised frames."""

    def __init__(self, bag: Bag, options: StreamOptions | None = None) -> None:
        self.bag = bag
        self.options = options or StreamOptions()
        self.drops: Counter[str] = Counter()
        self.undistortion: Undistortion | None = None
        try:
            chooser = StreamChooser(bag, self.options)
            self.kinds = chooser.kinds
            self._first = chooser.first
            self._scan()
            self.streams = chooser.choose(self.tf)
            self.streams.notes.extend(n for n in self._tf_notes if n not in self.streams.notes)
            self._plan()
        except StreamError as err:
            raise bag.unless_damaged(err) from err

    def _scan(self) -> None:
        """Pass 1, in one read of the bag: tf, the messages of every pose topic, and the header
        stamps of every usable image topic. Reading a big bag costs the same for one topic as
        for all of them (chunks interleave topics), so streams are chosen afterwards; pose
        messages are kept as bytes and only the chosen topic's are decoded."""
        bag = self.bag
        tf_topics = set(bag.topics_of(*TF_TYPES))
        pose_topics = set(bag.topics_of(*POSE_TYPES))
        images = {t for t, k in self.kinds.items() if k in ("color", "depth", "mono")}
        self.tf = TfTree()
        self._tf_notes: list[str] = []
        # One stamp per message, in bag order (pass 2 counts messages the same way); NO_HEADER
        # for a payload too short to hold a header, NEGATIVE_STAMP for a stamp before 1970,
        # both left out of the pairing.
        self._stamps: dict[str, array] = {t: array("q") for t in images}
        # Each pose topic's messages as bytes in one buffer (streams are chosen after this
        # pass, and only the chosen topic is decoded: decoding every Odometry here cost 5 %
        # of pass 1 on a rendered bag); one buffer, not an object per message.
        self._pose: dict[str, _PoseBytes] = {t: _PoseBytes() for t in pose_topics}
        zeros: dict[str, list[tuple[int, int]]] = {}  # topic -> (message, receive time)
        for raw in bag.messages(tf_topics | pose_topics | images):
            topic = raw.topic
            if topic in images:
                stamp = bag.header_stamp(topic, raw.data)
                if stamp == 0:
                    zeros.setdefault(topic, []).append((len(self._stamps[topic]), raw.log_ns))
                self._stamps[topic].append(
                    NO_HEADER
                    if stamp is None
                    else NEGATIVE_STAMP
                    if stamp < 0
                    else (stamp or ZERO_STAMP)
                )
            elif topic in tf_topics:
                add_tf(self.tf, bag, raw, self._tf_notes)
            else:
                self._pose[topic].add(raw)
        self._tf_notes.extend(self.tf.break_cycles())
        for topic, where in zeros.items():  # an unset header: the receive time stands in
            stamps = self._stamps[topic]
            sim = zero_is_sim_time(np.frombuffer(stamps, dtype=np.int64), where[0][1])
            for k, log_ns in where:
                stamps[k] = 0 if sim else log_ns

    def _pose_samples(self, topic: str) -> tuple[list[int], list[tuple], list[tuple]]:
        """Stamps, translations and quaternions of one pose topic, in bag order."""
        bag, msgtype = self.bag, self.bag.topics[topic].msgtype
        stamps, ts, qs, received = [], [], [], []
        for log_ns, data in self._pose[topic]:
            try:
                msg = bag.decode(topic, data)
            except DecodeError:
                self.drops["undecodable pose message"] += 1
                continue
            _, _, t, q = pose_of(msgtype, msg)
            stamps.append(msg_stamp(msg, 0))
            received.append(log_ns)
            ts.append(t)
            qs.append(q)
        unset = [r for st, r in zip(stamps, received, strict=True) if not st]
        if unset and not zero_is_sim_time(stamps, unset[0]):  # unset: the receive time
            stamps = [s or r for s, r in zip(stamps, received, strict=True)]
        return stamps, ts, qs

    # ------------------------------------------------------------ pass 1
    def _valid(self, topic: str, what: str) -> tuple[np.ndarray, np.ndarray]:
        """A topic's stamps, and the indices of its messages that can be paired (a payload
        too short for a header, or lost in a damaged MCAP chunk, is counted here)."""
        stamps = _int64(self._stamps[topic])
        ok = np.flatnonzero(stamps >= 0)
        for code, why in (
            (NO_HEADER, "message too short to hold a header"),
            (NEGATIVE_STAMP, "header stamp before 1970 (negative)"),
        ):
            n = int((stamps == code).sum())
            if n:
                self.drops[f"{what} {why}"] += n
        lost = self.bag.damaged_messages(topic)
        if lost:
            self.drops[f"{what} message in a damaged MCAP chunk (CRC mismatch)"] += lost
        return stamps, ok

    def _plan(self) -> None:
        o, bag, s = self.options, self.bag, self.streams
        tol = int(o.sync_tolerance_ms * 1e6)
        rgb, rgb_ok = self._valid(s.rgb, "colour")
        dep, dep_ok = self._valid(s.depth, "depth")
        first_depth = self._first.get(s.depth)
        self.counts = {"rgb": len(rgb), "depth": len(dep)}
        if not len(rgb_ok) or not len(dep_ok):
            what = "colour" if not len(rgb_ok) else "depth"
            why = ", ".join(f"{n} {k}" for k, n in sorted(self.drops.items()) if k.startswith(what))
            raise StreamError(
                f"{bag.path}: no {what} messages to pair" + (f" ({why})" if why else "")
            )
        for topic, stamps, ok in ((s.rgb, rgb, rgb_ok), (s.depth, dep, dep_ok)):
            note = _stamps_going_back(topic, stamps[ok])
            if note:  # one is enough: colour and depth go back together
                s.notes.append(note)
                break
        self._intrinsics()
        self._probe_size(self._first[s.rgb])
        self._depth_setup(first_depth)
        self._stretch_check()

        # Every usable colour stamp, before depth and pose drops: what recorded detections
        # are paired with, so that a dropped frame's detections go to no neighbour.
        self.colour_stamps = np.unique(rgb[rgb_ok])
        offset = round(o.depth_offset_ms * 1e6)
        pairing = pair_nearest(rgb[rgb_ok], dep[dep_ok] - offset, tol)
        if pairing.repeated:
            self.drops["repeated colour stamp"] += pairing.repeated
        if pairing.unmatched:
            self.drops[f"no depth within {o.sync_tolerance_ms:g} ms"] += pairing.unmatched
        ok_rgb = rgb_ok[pairing.rgb_index]
        ok_depth = dep_ok[pairing.depth_index]
        colour_period = median_step(self.colour_stamps)
        self.depth_gap = depth_gap(rgb[ok_rgb], dep[ok_depth], colour_period)
        if offset and self.depth_gap:
            self.depth_gap["paired_with_offset"] = o.depth_offset_ms
        # depth recorded at a lower rate than colour (every depth image paired): the colour
        # images between depth images have none, by design
        depth_period = median_step(np.unique(dep[dep_ok]))
        self.depth_slower = bool(colour_period and depth_period >= 1.5 * colour_period)
        if self.depth_gap.get("steady") and not offset:
            s.notes.append(steady_gap_note(self.depth_gap))
        stamps = rgb[ok_rgb]
        self._pose_span: tuple[int, int] | None = None
        T, code = self._poses(stamps)
        if len(code) and (code == NO_POSE).all() and self._pose_span is not None:
            a, b = self._pose_span
            s.notes.append(
                f"warning: the images are stamped {stamps.min() / 1e9:.3f}-{stamps.max() / 1e9:.3f} s, "
                f"the poses {a / 1e9:.3f}-{b / 1e9:.3f} s: no image falls within the poses (two "
                "clocks? a camera's own hardware clock: record with the system clock, e.g. "
                "RealSense's global time)"
            )
        self._pose.clear()
        for c, why in (
            (NO_POSE, "no pose at stamp (outside the pose stream, no extrapolation)"),
            (POSE_GAP, f"pose gap over {o.max_pose_gap_ms:g} ms"),
        ):
            if (code == c).any():
                self.drops[why] += int((code == c).sum())
        finite = np.isfinite(T).all(axis=(1, 2))
        bad = (code == 0) & ~finite
        if bad.any():
            self.drops["invalid pose"] += int(bad.sum())
        keep = (code == 0) & finite
        order = np.lexsort((ok_rgb[keep], stamps[keep]))  # by stamp, then message order
        self.plan = Plan(
            stamps[keep][order],
            ok_rgb[keep][order],
            ok_depth[keep][order],
            dep[ok_depth[keep]][order],
            np.ascontiguousarray(T[keep][order]),
        )
        for (parent, child), series in sorted(self.tf.series_used().items()):
            s.notes.extend(_series_notes(series, f"tf {parent} -> {child}: ", repeated=False))
        for (parent, child), gap in sorted(self.tf.relaxed.items()):
            period = self.tf.series((parent, child)).period_ns()
            s.notes.append(
                f"tf {parent} -> {child} is published every {period / 1e6:.0f} ms, slower than "
                f"the rest of the chain: interpolated over gaps of up to {gap / 1e6:.0f} ms (a "
                "slowly changing correction)"
            )
        looks_up = _looking_up(s.world_frame, s.camera_frame, self.plan.poses)
        if looks_up:
            s.notes.append(looks_up)
        # Pass 1's stamps and tf samples are not needed again: the plan holds the poses.
        self._stamps = {}
        self.tf = TfTree()

    def _poses(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o, s = self.options, self.streams
        gap, slack = int(o.max_pose_gap_ms * 1e6), int(o.pose_slack_ms * 1e6)
        if s.pose == "tf":
            got = self.tf.lookup(s.world_frame, s.camera_frame, stamps, gap, slack)
            assert got is not None
            spans = [(x.stamps[0], x.stamps[-1]) for x in self.tf.series_used().values() if len(x)]
            if spans:
                self._pose_span = (max(a for a, _ in spans), min(b for _, b in spans))
            return got
        st, ts, qs = self._pose_samples(s.pose)
        self._pose.clear()  # the samples are in the series now
        series = PoseSeries.from_samples(st, ts, qs)
        if st and not len(series):
            raise StreamError(
                f"{s.pose}: none of its {len(st)} poses is usable (NaN or infinite values, zero "
                "quaternions); pick another source with --pose-topic"
            )
        s.notes.extend(_series_notes(series))
        if len(series):
            self._pose_span = (series.stamps[0], series.stamps[-1])
        T_wb, code = series.at(stamps, gap, slack)
        if s.pose_frame:  # poses in odom, the world asked for is map: through tf
            got = self.tf.lookup(s.world_frame, s.pose_frame, stamps, gap, slack)
            assert got is not None  # the chain was checked when the streams were chosen
            T_wb, code = got[0] @ T_wb, np.maximum(code, got[1])
            s.notes.append(f"{s.pose} poses moved from {s.pose_frame} into {s.world_frame} by tf")
        T_bc, code_bc = self._extrinsic(stamps, gap, slack)
        return T_wb @ T_bc, np.maximum(code, code_bc)

    def _extrinsic(self, stamps, gap, slack) -> tuple[np.ndarray, np.ndarray]:
        """body <- camera at each stamp and tf's reason codes (0 = ok): a moving mount (a pan
        head) is interpolated as tf poses are, never extrapolated or bridged over a gap."""
        o, s = self.options, self.streams
        if o.extrinsic is not None:
            q = np.asarray(o.extrinsic[3:], dtype=float)
            norm = math.hypot(*q)  # not zero (the config refuses that); hypot: no overflow
            unit = "" if abs(norm - 1) < 1e-6 else f" (quaternion of norm {norm:g} normalised)"
            s.notes.append(f"camera extrinsic given by --extrinsic{unit}")
            return make_transform(o.extrinsic[:3], q / norm), np.zeros(len(stamps), np.int8)
        if s.body_frame is None:
            s.body_frame = self._pose_body()
        if s.body_frame is None or s.body_frame == s.camera_frame:
            return np.eye(4), np.zeros(len(stamps), np.int8)
        got = self.tf.lookup(s.body_frame, s.camera_frame, stamps, gap, slack)
        if got is None:
            above = self.tf.parents(s.camera_frame)
            hint = (
                f"; tf mounts the camera on {above[-1]!r}: if the poses are of it, pass "
                f"--base-frame {above[-1]}"
                if above
                else ""
            )
            raise StreamError(
                f"no tf chain from pose frame {s.body_frame!r} to camera frame {s.camera_frame!r}; "
                f"pass --extrinsic x,y,z,qx,qy,qz,qw (body -> camera){hint}"
            )
        s.notes.append(f"camera extrinsic {s.body_frame} -> {s.camera_frame} from tf")
        return got

    def _pose_body(self) -> str | None:
        """The frame a pose topic without a child frame (PoseStamped, PoseWithCovarianceStamped)
        gives the pose of, when tf mounts the camera on something: a localiser's
        PoseWithCovarianceStamped (amcl, robot_localization) is the robot's, the root of the
        camera's mount (through moving joints too: a pan/tilt head's camera hangs under
        head_pan, under base_link); a PoseStamped may be the robot's or, from a visual SLAM,
        the camera's own, so it stays the camera's, with a warning that names the flag."""
        s = self.streams
        # The mount ends below the world: map, odom (also when published as static) or the
        # frame the poses are given in are not the robot the pose is of.
        worlds = {*WORLD_FRAME_PREFERENCE, s.world_frame, s.pose_frame or s.world_frame}
        mount = list(takewhile(lambda f: f not in worlds, self.tf.parents(s.camera_frame)))
        if not mount:
            s.notes.append(
                f"pose taken as the pose of camera frame {s.camera_frame!r} (no body frame known)"
            )
            return None
        root = mount[-1]
        if not self.bag.topics[s.pose].msgtype.endswith("/PoseWithCovarianceStamped"):
            s.notes.append(
                f"warning: {s.pose} names no child frame: its poses are taken as the camera's "
                f"own ({s.camera_frame!r}), though tf mounts the camera on {root!r}; pass "
                f"--base-frame {root} if they are the robot's"
            )
            return None
        chain = [s.camera_frame, *mount]
        moving = [f"{p} -> {c}" for c, p in pairwise(chain) if (p, c) in self.tf.dynamic]
        how = f" through the moving joint(s) {', '.join(moving)}" if moving else ""
        both = {"base_footprint", "base_link"} <= set(mount)
        amcl = (
            " (amcl's base_frame_id is base_footprint in Nav2, base_link in ROS 1: pass "
            "--base-frame base_link for the latter)"
            if both
            else "; pass --base-frame to name another"
        )
        s.notes.append(
            f"{s.pose} (a localiser's PoseWithCovarianceStamped) names no child frame: taken as "
            f"the pose of {root!r}, on which tf mounts the camera{how}{amcl}"
        )
        return root

    def _intrinsics(self) -> None:
        """K (and the lens distortion) from the first usable CameraInfo message; messages that
        do not decode or hold no usable K are skipped and counted, not fatal."""
        o, s, bag = self.options, self.streams, self.bag
        self._size_checked = False
        self._distortion = None
        self._info_size: tuple[int, int] | None = None
        self._roi: tuple[int, int, int, int, int, int] | None = None
        if o.intrinsics is not None:
            fx, fy, cx, cy = o.intrinsics
            self.K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
            self.D = np.zeros(0)
            self.size = None
            return
        seen, undecodable, unusable = 0, 0, 0
        why_unusable = ""
        rectified = is_rectified(s.rgb)
        for raw in bag.messages([s.camera_info]):
            seen += 1
            try:
                msg = bag.decode(raw.topic, raw.data)
                K, D, matrix_note = camera_matrix(msg, rectified)
                w, h = int(msg.width), int(msg.height)
            except (DecodeError, ValueError) as err:  # ValueError: a K that is not 3x3
                undecodable += 1
                last = err
                continue
            problem = k_problem(K)
            if problem is not None:
                unusable += 1
                why_unusable = why_unusable or f"; the first: {problem}"
                continue
            self._roi = region_of(msg)
            self.K, self.D = K, D
            if matrix_note:
                s.notes.append(f"{s.camera_info}: {matrix_note}")
            self.size = (w, h) if w > 0 and h > 0 else None
            self._info_size = self.size
            if self.size is None:
                s.notes.append(
                    f"{s.camera_info} gives no image size ({w}x{h}): K taken for the images' size"
                )
            self._distortion = (distortion_model(msg), D)
            break
        else:
            flag = "pass --intrinsics fx,fy,cx,cy"
            if not seen:
                raise StreamError(f"{s.camera_info}: the CameraInfo topic has no messages; {flag}")
            if undecodable == seen:
                raise StreamError(
                    f"{s.camera_info}: none of its {seen} CameraInfo messages decodes "
                    f"({last}); {flag}"
                )
            raise StreamError(
                f"{s.camera_info}: none of its {seen} CameraInfo messages has a usable K "
                "(focal lengths of 1 to 1e6 pixels, a centre within 5 focal lengths, all "
                f"finite, a pinhole matrix{why_unusable}); {flag}"
            )
        skipped = undecodable + unusable
        if skipped:
            s.notes.append(
                f"{skipped} CameraInfo messages before the first usable one skipped "
                f"({undecodable} undecodable, {unusable} with an unusable K{why_unusable})"
            )

    def _setup_distortion(self) -> None:
        """Honour the CameraInfo's lens distortion (io/distortion.py), or say that it cannot."""
        self.undistortion = None
        if self._distortion is None or self.size is None:
            return
        model, D = self._distortion
        try:
            got = distortion_of(model, D)
        except ValueError as err:
            self.streams.notes.append(
                f"warning: {self.streams.camera_info}: {err} is not supported: distortion "
                "ignored, objects seen near the image edges may be placed off"
            )
            return
        if got is None:
            return
        kind, coeffs = got
        w, h = self.size
        undistortion = Undistortion(self.K, coeffs, kind, w, h)
        why = implausible(undistortion)
        if why is not None:
            self.streams.notes.append(
                f"warning: {self.streams.camera_info}: distortion {model} (D = "
                f"{', '.join(f'{v:.4g}' for v in D)}) ignored, no lens has it: {why}"
            )
            return
        self.undistortion = undistortion
        self.streams.notes.append(
            f"lens distortion {model} (D = {', '.join(f'{v:.4g}' for v in D)}) honoured: "
            "detection boxes and depth undistorted before the lift"
        )

    def _probe_size(self, first_rgb) -> None:
        """Fix K and the image size before any frame, from the first colour image, so that
        `info` (which reads no frame) and `run` report the same intrinsics. An undecodable
        first image leaves the check to the first frame that decodes."""
        try:
            size = self._colour_size(self.bag.decode(self.streams.rgb, first_rgb.data))
            refuse_size(*size, self._pixel_limit(self._info_size), "colour image")
        except DecodeError:
            return
        self._fit_intrinsics(*size)

    @staticmethod
    def _pixel_limit(*sizes: tuple[int, int] | None) -> int | None:
        """The most pixels an image may declare: MAX_PIXEL_RATIO times the largest of the
        sizes known, at least MIN_PIXEL_LIMIT (None: none known, no bound)."""
        known = [w * h for w, h in (s for s in sizes if s)]
        return max(MAX_PIXEL_RATIO * max(known), MIN_PIXEL_LIMIT) if known else None

    def _colour_size(self, msg) -> tuple[int, int]:
        """(width, height) of a decoded colour message: from the message (raw Image), else
        from the PNG/JPEG header, else by decoding the image."""
        bag, topic = self.bag, self.streams.rgb
        w, h = int(getattr(msg, "width", 0)), int(getattr(msg, "height", 0))
        if w > 0 and h > 0:
            return w, h
        if bag.topics[topic].msgtype.endswith("/CompressedImage"):
            got = compressed_size(memoryview(msg.data))  # no copy of the image
            if got is not None and got[0] > 0 and got[1] > 0:
                return got
        limit = self._pixel_limit(self._info_size)
        h, w = decode_color(bag.topics[topic].msgtype, msg, limit).shape[:2]
        return w, h

    def _depth_setup(self, first_depth) -> None:
        """Note whether depth is registered to colour; keep what registration needs."""
        s, bag = self.streams, self.bag
        # what registering depth needs: the depth camera's K and colour <- depth (None: the
        # depth is registered already), and the registration built from it, by image sizes
        self.depth_extrinsic: tuple[np.ndarray, np.ndarray] | None = None
        self._registration_cache: tuple | None = None
        msg = bag.decode(first_depth.topic, first_depth.data)
        try:  # decoded once: for its unit, and for its size where the message does not say
            z = decode_depth(bag.topics[s.depth].msgtype, msg, self._pixel_limit(self.size))
        except (DecodeError, ValueError):
            z = None  # pass 2 counts it where it is read
        self._first_depth_size = _depth_size(msg, z)
        if z is not None:
            self._depth_unit_check(z)
        depth_frame = msg.header.frame_id.lstrip("/")
        self._depth_frame = depth_frame
        if not depth_frame or depth_frame == s.camera_frame:
            self._unnamed_depth_check(depth_frame)
        if depth_frame and depth_frame != s.camera_frame:
            path = self.tf.path(s.camera_frame, depth_frame)
            dinfo = self._depth_info_topics()
            said = registered_by_name(s.depth)
            if said:
                s.notes.append(
                    f"depth topic {s.depth} is registered to colour by its name ({said}): its "
                    f"frame {depth_frame!r} is taken as the colour camera's"
                )
                return
            got = self._depth_k(dinfo[0]) if path is not None and dinfo else None
            Kd, Dd, size = got if isinstance(got, tuple) else (None, None, None)
            if Kd is not None and size == self.size and np.allclose(Kd, self.K, rtol=1e-6):
                # OpenNI's hardware registration (TUM RGB-D's bags, Xtion) publishes depth in
                # the colour camera's model under the depth frame's name: the same K at the
                # same size says the depth camera is the colour camera.
                s.notes.append(
                    f"{dinfo[0]} describes the colour camera (the same K and size): depth in "
                    f"frame {depth_frame!r} taken as registered by the driver"
                )
                return
            if Kd is not None:
                T = self.tf.lookup(
                    s.camera_frame, depth_frame, np.zeros(1, np.int64), 2**62, 2**62
                )[0][0]
                self.depth_extrinsic = (Kd, T)
                s.notes.append(
                    f"depth ({depth_frame}) registered into the colour camera ({s.camera_frame}) through tf"
                )
                if distortion_of_any(Dd):
                    s.notes.append(
                        f"warning: {dinfo[0]}: the depth camera's lens distortion (D = "
                        f"{', '.join(f'{v:.4g}' for v in Dd)}) is not applied in registration: "
                        "depth near the image edges may land a few pixels off"
                    )
            else:
                if path is None:
                    why = f"tf has no path from {depth_frame!r} to {s.camera_frame!r}"
                elif not dinfo:
                    why = f"no CameraInfo topic lies beside {s.depth}"
                else:
                    why = got or f"{dinfo[0]} has no usable CameraInfo"
                s.notes.append(
                    f"warning: depth frame {depth_frame!r} differs from colour frame "
                    f"{s.camera_frame!r} and {why}: depth is assumed registered to colour, "
                    "objects may be placed off"
                )

    def other_camera_frames(self) -> set[str]:
        """The frames of the bag's image topics other than the chosen colour and depth ones
        (a second camera): what recorded detections must not be for."""
        s, out = self.streams, set()
        for topic, raw in self._first.items():
            if topic in (s.rgb, s.depth) or raw is None:
                continue
            try:
                frame = self.bag.header_frame(topic, raw.data)
            except DecodeError:
                continue
            if frame and frame not in (s.camera_frame, self._depth_frame):
                out.add(frame)
        return out

    def _depth_info_topics(self) -> list[str]:
        """CameraInfo topics beside the depth topic."""
        mine = topic_namespace(self.streams.depth)
        return [
            t
            for t in self.bag.topics_of(INFO_TYPE)
            if topic_namespace(t.rsplit("/", 1)[0] + "/image") == mine
            and t != self.streams.camera_info  # the colour camera's, compared with itself
        ]

    def _stretch_check(self) -> None:
        """Depth taken as registered is resized to the colour images; of another aspect ratio it
        is stretched, and every depth pixel read at the wrong place (a driver that names one
        frame for every stream, a raw depth topic picked by hand)."""
        w, h = self._first_depth_size
        if self.depth_extrinsic is not None or not (w and h) or self.size is None:
            return
        if not same_aspect((w, h), tuple(self.size)):
            cw, ch = self.size
            self.streams.notes.append(
                f"warning: depth images are {w}x{h}, the colour images {cw}x{ch} (another aspect "
                "ratio): taken as registered, depth is stretched to colour and objects may be "
                "placed off; record the depth CameraInfo and its tf to have it registered"
            )

    def _depth_unit_check(self, z: np.ndarray) -> None:
        """Depth in another unit than its encoding says reads as no depth at all (1500 m) or
        as everything at the camera (0.002 m): an empty map and nothing else to show for it.
        cv_bridge's toCvCopy(msg, "32FC1") of 16UC1 millimetres (no scaling) is the classic."""
        s, topic = self.streams, self.streams.depth
        valid = z[np.isfinite(z) & (z > 0)]
        if valid.size < 100:
            return
        median = float(np.median(valid))
        if median > 50.0:
            s.notes.append(
                f"warning: {topic}: depth readings have a median of {median:.0f} m: are they "
                "millimetres? depth beyond max_depth is not used"
            )
        elif median < 0.05:
            s.notes.append(
                f"warning: {topic}: depth readings have a median of {median * 1000:.1f} mm: are "
                "they metres in an integer image? depth below min_depth is not used"
            )

    def _unnamed_depth_check(self, depth_frame: str) -> None:
        """Depth images that name no frame, or the colour camera's, are taken as registered; a
        CameraInfo beside them that describes another camera says they are not (usb or OpenCV
        bridges, hand-written republishers leave frame_id empty; some drivers stamp every
        stream with one frame)."""
        s = self.streams
        infos = self._depth_info_topics()
        if not infos or registered_by_name(s.depth):
            return
        got = self._depth_k(infos[0])
        if not isinstance(got, tuple):
            return
        Kd, _, size = got
        if _same_camera(Kd, size, self.K, self.size):
            return
        named = f"name the colour frame {depth_frame!r}" if depth_frame else "name no frame"
        s.notes.append(
            f"warning: depth images on {s.depth} {named}, but {infos[0]} describes another "
            f"camera than colour (fx {Kd[0, 0]:.1f} against {self.K[0, 0]:.1f}): depth is "
            "assumed registered to colour and objects may be placed off; record the depth "
            "frame_id (and its tf) to have it registered"
        )

    def _depth_k(self, topic: str) -> tuple | str | None:
        """(K, D, (width, height)) of the depth camera from the first usable message of its
        CameraInfo topic, K for the depth images' own size (None: none usable). A CameraInfo
        of another resolution (a binned or decimated republish) is scaled as the colour
        camera's is; one of another aspect ratio fits no scale: why, as text."""
        s = self.streams
        for raw in self.bag.messages([topic]):
            try:
                msg = self.bag.decode(raw.topic, raw.data)
                Kd, Dd, note = camera_matrix(msg, is_rectified(s.depth))
                iw, ih = int(msg.width), int(msg.height)
            except (DecodeError, ValueError):
                continue
            if usable_k(Kd):
                break
        else:
            return None
        if note:
            s.notes.append(f"{topic}: {note}")
        w, h = self._first_depth_size
        if iw > 0 and ih > 0 and w and (iw, ih) != (w, h):
            if not same_aspect((iw, ih), (w, h)):
                return f"{topic} describes {iw}x{ih}, the depth images are {w}x{h} (another aspect ratio)"
            Kd = scaled_k(Kd, (iw, ih), (w, h), s.depth, topic)
            s.notes.append(
                f"{topic} describes {iw}x{ih} but depth images are {w}x{h}: depth intrinsics "
                f"scaled by {w / iw:g}"
            )
        return Kd, Dd, (w, h) if w else (iw, ih)

    # ------------------------------------------------------------ pass 2
    def __len__(self) -> int:
        return len(self.plan)

    def __iter__(self) -> Iterator[Frame]:
        s, bag, plan = self.streams, self.bag, self.plan
        rgb_type, depth_type = bag.topics[s.rgb].msgtype, bag.topics[s.depth].msgtype
        # Message number in its topic -> frame number (-1: not used), as compact arrays.
        want_rgb = np.full(self.counts["rgb"], -1, np.int64)
        want_rgb[plan.rgb_index] = np.arange(len(plan))
        want_depth = np.full(self.counts["depth"], -1, np.int64)
        want_depth[plan.depth_index] = np.arange(len(plan))
        got_rgb: dict[int, bytes] = {}
        got_depth: dict[int, bytes] = {}
        ri = di = 0
        nxt = 0
        for raw in bag.messages([s.rgb, s.depth]):
            if raw.topic == s.rgb:
                k = int(want_rgb[ri]) if ri < len(want_rgb) else -1
                ri += 1
                if k >= 0:
                    got_rgb[k] = bytes(raw.data)
            else:
                k = int(want_depth[di]) if di < len(want_depth) else -1
                di += 1
                if k >= 0:
                    got_depth[k] = bytes(raw.data)
            while nxt < len(plan) and nxt in got_rgb and nxt in got_depth:
                frame = self._frame(nxt, got_rgb.pop(nxt), got_depth.pop(nxt), rgb_type, depth_type)
                nxt += 1
                if frame is not None:
                    yield frame
        if nxt < len(plan):
            self.drops["image data missing (bag truncated?)"] += len(plan) - nxt

    def _frame(
        self, k: int, rgb_raw: bytes, depth_raw: bytes, rgb_type: str, depth_type: str
    ) -> Frame | None:
        stamp, _ri, _di, dstamp, T = self.plan[k]
        bag, s = self.bag, self.streams

        try:
            msg = bag.decode(s.rgb, rgb_raw)
            size = self._colour_size(msg)
        except DecodeError as err:
            msg = None
            if self.size is None:  # nothing else says how big the images are
                self.drops[f"colour decode: {err}"] += 1
                return None
            size = None  # trust the camera info for now; a decode later counts the drop
        if size is not None:
            try:
                refuse_size(*size, self._pixel_limit(self._info_size), "colour image")
            except DecodeError as err:  # a decompression bomb: dropped before its decode
                self.drops[f"colour decode: {err}"] += 1
                return None
            if not self._size_checked:
                self._fit_intrinsics(*size)
            elif size != self.size:
                # K was fixed for the first images: a frame of another size would be lifted
                # with the wrong intrinsics.
                w0, h0 = self.size
                self.drops[
                    f"colour image {size[0]}x{size[1]}, not {w0}x{h0} as the first images "
                    "(resolution changed mid-bag; K holds for the first size)"
                ] += 1
                return None
        try:
            dmsg = bag.decode(s.depth, depth_raw)
        except DecodeError as err:
            self.drops[f"depth decode: {err}"] += 1
            return None

        limit = self._pixel_limit(self._info_size)

        def rgb():  # the message decoded once, for its size and for its pixels
            m = msg if msg is not None else bag.decode(s.rgb, rgb_raw)
            return decode_color(rgb_type, m, limit)

        w, h = self.size
        depth_fn = self._depth_loader(depth_type, dmsg, w, h)
        return Frame(k, stamp, dstamp, self.K, self.D, w, h, T, rgb, depth_fn, self.undistortion)

    def _fit_intrinsics(self, w: int, h: int) -> None:
        """Check the camera info against the real image size, once; scale K when only the
        resolution differs (a downscaled republish), refuse when the aspect ratio differs."""
        self._size_checked = True
        self._crop(w, h)
        if self.size is None or self.size == (w, h):
            self.size = (w, h)
            self._setup_distortion()
            return
        iw, ih = self.size
        self.K = scaled_k(self.K, self.size, (w, h), self.streams.rgb, self.streams.camera_info)
        self.size = (w, h)
        self.streams.notes.append(
            f"camera info describes {iw}x{ih} but images are {w}x{h}: intrinsics scaled by "
            f"{w / iw:g}"
        )
        self._setup_distortion()

    def _crop(self, w: int, h: int) -> None:
        """Images cut to the CameraInfo's region of interest (and binned): K describes the
        whole sensor, so the ROI's offset moves the principal point and the ROI's size is what
        the images are scaled from (the binning then scales it as a downscale would). An ROI
        is taken only when the images have its size (binned or not): a driver that fills it
        for full-size images (it describes a region, or is wrong) is noted and ignored."""
        roi, size = self._roi, self.size
        if roi is None or size is None:
            return
        x0, y0, rw, rh, bx, by = roi
        if (w, h) not in ((rw, rh), (rw // bx, rh // by)):
            self.streams.notes.append(
                f"{self.streams.camera_info}: region of interest {rw}x{rh} at ({x0}, {y0}) set, "
                f"but the images are {w}x{h}: not used"
            )
            return
        K = np.array(self.K, dtype=float)
        K[0, 2] -= x0
        K[1, 2] -= y0
        self.K, self.size = K, (rw, rh)
        self.streams.notes.append(
            f"{self.streams.camera_info}: images cut to the region of interest {rw}x{rh} at "
            f"({x0}, {y0}) of {size[0]}x{size[1]}: the principal point moved into it"
        )

    def _depth_loader(self, depth_type: str, dmsg, w: int, h: int):
        undistort = self.undistortion
        limit = self._pixel_limit((w, h), self._info_size)

        def load():
            d = decode_depth(depth_type, dmsg, limit)
            if self.depth_extrinsic is not None:  # registration projects into the pinhole image
                return self._registration(d.shape, (h, w))(d)
            if d.shape != (h, w):
                import cv2

                d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
            if undistort is not None:  # registered to the distorted colour image
                d = undistort.image(d, nearest=True)
            return d

        return load

    @property
    def registration(self) -> DepthRegistration | None:
        """The registration of the last depth image decoded (None: depth is registered)."""
        return self._registration_cache[1] if self._registration_cache else None

    def _registration(self, depth_shape, shape) -> DepthRegistration:
        """The registration for these image sizes and the current K, built once."""
        key = (tuple(depth_shape), tuple(shape), self.K.tobytes())
        if self._registration_cache is None or self._registration_cache[0] != key:
            Kd, T = self.depth_extrinsic
            self._registration_cache = (key, DepthRegistration(Kd, self.K, T, depth_shape, shape))
        return self._registration_cache[1]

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
            "depth_gap_ms": self.depth_gap,
        }


def _depth_size(msg, z: np.ndarray | None) -> tuple[int, int]:
    """(width, height) of a depth message: from the message, else from its decoded image
    `z` ((0, 0) when it does not decode: the registration then keeps the CameraInfo's size)."""
    w, h = int(getattr(msg, "width", 0)), int(getattr(msg, "height", 0))
    if w > 0 and h > 0:
        return w, h
    return (z.shape[1], z.shape[0]) if z is not None else (0, 0)


def _same_camera(Kd: np.ndarray, dsize, K: np.ndarray, size) -> bool:
    """Whether a camera matrix for images of `dsize` is `K`'s for `size`, scaled (registered
    depth at a lower resolution: QVGA registered mode, a decimated republish): the same focal
    lengths and principal point, pixel centres kept, within a pixel."""
    if size is None or not (dsize and dsize[0] and dsize[1]) or not same_aspect(dsize, size):
        return False
    sx, sy = size[0] / dsize[0], size[1] / dsize[1]
    scaled = np.array(
        [
            [Kd[0, 0] * sx, 0.0, (Kd[0, 2] + 0.5) * sx - 0.5],
            [0.0, Kd[1, 1] * sy, (Kd[1, 2] + 0.5) * sy - 0.5],
        ]
    )
    return bool(np.all(np.abs(scaled - K[:2]) <= 1.0))


def _looking_up(world: str, camera: str, T: np.ndarray) -> str | None:
    """A camera whose optical axis (its frame's z) points up in most frames, in a world that
    is z-up by convention (REP 103/105's odom and map): the images are stamped with a body
    frame (x forward, z up: a URDF link, the best-known Gazebo camera plugin mistake) instead
    of its optical frame (z forward, x right, y down), and every object is placed wrong. Not
    said where the world is the first camera's frame (a visual odometry's), which is not z-up."""
    if world not in ("odom", "map") or not len(T):
        return None
    first = T[0]
    if np.linalg.norm(first[:3, 3]) < 0.01 and np.allclose(first[:3, :3], np.eye(3), atol=0.02):
        return None  # the world is the first camera (visual odometry): camera axes, no z-up
    up = float(np.median(T[:, 2, 2]))
    if up < 0.7:
        return None
    return (
        f"warning: the camera frame {camera!r} looks up (its z axis {np.degrees(np.arccos(min(up, 1.0))):.0f} "
        f"degrees from {world}'s up, in most frames): is it a body frame (x forward, z up) "
        "rather than the camera's optical frame (z forward, x right, y down)? images must be "
        "stamped with the *_optical_frame; or pass --extrinsic"
    )


def _stamps_going_back(topic: str, stamps: np.ndarray) -> str | None:
    """A topic whose header stamps go back by more than a recorder's reordering (0.5 s) in bag
    order holds two runs (a simulator restarted under the recorder, a clock reset, merged
    bags): frames of both are put on one time line, and poses of one run may be used for the
    other's images."""
    if len(stamps) < 2:
        return None
    step = np.diff(stamps)
    back = np.flatnonzero(step < -500_000_000)
    if not len(back):
        return None
    k = int(back[0])
    return (
        f"warning: {topic}: header stamps go back {-step[k] / 1e9:.1f} s at message {k + 1}"
        + (f" (and {len(back) - 1} more times)" if len(back) > 1 else "")
        + ": two runs in one bag, or a clock reset? their frames and poses are mixed on one "
        "time line; split the bag where the stamps go back"
    )


def depth_gap(colour: np.ndarray, depth: np.ndarray, period_ns: float) -> dict:
    """The paired depth stamps' signed distance from their colour stamps (ms: median, min,
    max), the colour period (`period_ns`, 0: unknown), and whether the gap is steady (90 % of it within an eighth of the
    period) and near half the period (at least 0.4 of it): one camera taking both images at
    once and stamping one of them late pairs each colour image with its neighbour's depth when
    the lag passes half a period (the nearest stamp is then the neighbour's, nearly as near as
    the right one), and nothing else shows it."""
    if not len(colour):
        return {}
    gap = (depth.astype(np.int64) - colour.astype(np.int64)) / 1e6
    out = {
        "median": round(float(np.median(gap)), 3),
        "min": round(float(gap.min()), 3),
        "max": round(float(gap.max()), 3),
    }
    if period_ns and len(gap) > 10:
        period = period_ns / 1e6
        out["colour_period"] = round(period, 3)
        spread = float(np.percentile(gap, 95) - np.percentile(gap, 5))
        out["steady"] = bool(
            period > 0 and spread <= period / 8 and abs(float(np.median(gap))) >= 0.4 * period
        )
    return out


def steady_gap_note(gap: dict) -> str:
    """What a steady colour/depth stamp gap near half a period may mean, both ways, and the
    flag for the other: the stamps alone cannot tell which is right."""
    g, period = gap["median"], gap["colour_period"]
    other = g + period if g < 0 else g - period
    return (
        f"depth is stamped a steady {g:+.1f} ms from colour, near half a frame period: paired "
        f"as stamped, right if that is when depth was taken; if the camera takes both images "
        f"at once and stamps one late, the right depth is one frame over ({other:+.1f} ms): "
        f"then pass --depth-offset-ms {other:.1f}"
    )


def region_of(msg) -> tuple[int, int, int, int, int, int] | None:
    """A CameraInfo's region of interest (x, y, width, height) and binning (x, y), when it
    names a part of the sensor (None: no ROI, or the whole image)."""
    roi = getattr(msg, "roi", None)
    rw, rh = int(getattr(roi, "width", 0)), int(getattr(roi, "height", 0))
    w, h = int(msg.width), int(msg.height)
    if rw <= 0 or rh <= 0 or (rw, rh) == (w, h):
        return None
    bx = max(int(getattr(msg, "binning_x", 0)), 1)
    by = max(int(getattr(msg, "binning_y", 0)), 1)
    return int(roi.x_offset), int(roi.y_offset), rw, rh, bx, by


def registered_by_name(topic: str) -> str:
    """The part of a depth topic's name that says it is registered to colour (openni's and
    freenect's `depth_registered`, realsense2's `aligned_depth_to_color`), or ''. Some
    drivers label such images with the depth camera's frame; the name is the contract."""
    for part in topic.strip("/").split("/"):
        # aligned_depth_to_infra1 is registered to an infrared camera, not to colour
        if part in ("depth_registered", "aligned_depth_to_color", "aligned_depth_to_colour"):
            return part
    return ""


def scaled_k(K: np.ndarray, given: tuple[int, int], size: tuple[int, int], images: str, info: str):
    """K of a CameraInfo for `given` (w, h) rescaled to images of `size`, pixel centres kept
    (a downscaled republish); another aspect ratio is refused: no scale makes it fit."""
    (iw, ih), (w, h) = given, size
    sx, sy = w / iw, h / ih
    if not same_aspect(given, size):
        raise StreamError(
            f"{images}: images are {w}x{h} but {info} describes {iw}x{ih} (another aspect "
            "ratio); pass --intrinsics fx,fy,cx,cy for the images"
        )
    K = np.array(K, dtype=float)
    K[0, 0], K[0, 2] = K[0, 0] * sx, (K[0, 2] + 0.5) * sx - 0.5
    K[1, 1], K[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
    return K


def same_aspect(a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether images of size `b` are those of size `a` scaled (within 1 %)."""
    sx, sy = b[0] / a[0], b[1] / a[1]
    return abs(sx - sy) <= 0.01 * max(sx, sy)


def distortion_of_any(D: np.ndarray) -> bool:
    """Whether distortion coefficients distort at all (finite, not all zero)."""
    D = np.asarray(D, dtype=float).reshape(-1)
    return bool(D.size) and bool(np.any(D[np.isfinite(D)]))
