"""The object map: the paper's Algorithm 1 and the rival policies behind one `update` call.

What Algorithm 1 leaves open, and what we do:
- A replaced object keeps its id: users track identities, and "replace" in the paper
  means the stored record's content (class, score, position, box) becomes o_new's.
- Several stored neighbours may overlap o_new. The literal loop would copy o_new into each
  of them, leaving identical duplicates; we decide against the best-overlapping one only.
- Two detections of one frame may both match one object unless `one_to_one` is set: the
  paper's chair came back as two boxes ("traffic light" on top, "umbrella" below).
- Every detection gets exactly one Decision: inserted, replaced, kept or skipped. Merges of
  converged duplicates (robust preset) are extra Decisions with action "merged" and
  detection_index -1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from objtrack_cli.core import geometry as geo
from objtrack_cli.core.association import ASSOCIATIONS, Candidate, Pair, size_ratio
from objtrack_cli.core.fusion import BoxFusion, Vec3, add_sample
from objtrack_cli.core.labels import LABEL_POLICIES, Vote, add_log_probs, detection_log_probs
from objtrack_cli.core.lift import lift_detections
from objtrack_cli.core.objectness import depth_score, objectness
from objtrack_cli.core.params import MapParams, parse_up, preset
from objtrack_cli.core.spatial import SpatialIndex
from objtrack_cli.core.types import Camera, Decision, Detection, MapObject, Observation
from objtrack_cli.core.visibility import ViewCounter


def _extent(size: tuple[float, float]) -> float:
    return max(size[0], size[1])


class _KeptBox(NamedTuple):
    """What the candidates' checks read of a stored object's box, kept until it changes."""

    lo: Vec3
    hi: Vec3
    slab: geo.Slab


def _reach(position, lo, hi) -> float:
    """How far a box (thickened as the 3D overlaps count it) reaches from a point."""
    c = [float(v) for v in position]
    far = [max(abs(c[i] - float(lo[i])), abs(float(hi[i]) - c[i])) + geo.MIN_SIDE for i in range(3)]
    return math.sqrt(far[0] ** 2 + far[1] ** 2 + far[2] ** 2)


def _floats(v) -> list[float]:
    """A 3-vector (numpy or a sequence) as plain floats, the same values float() gives."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]


class ObjectMap:
    """Maintained objects, updated one frame of observations at a time."""

    def __init__(
        self,
        params: MapParams | None = None,
        class_names: Sequence[str] | None = None,
        up: Sequence[float] | None = None,
    ) -> None:
        """`up`: the world's up direction (unit vector), for the support removal of the
        `points` extent and for the boxes of objects without points; default: the `up`
        parameter, or +z when that is `auto` and the caller did not estimate it."""
        self.params = (params or preset()).validate()
        self.class_names = list(class_names) if class_names else None
        self.objects: dict[int, MapObject] = {}
        self._index = SpatialIndex()
        self._aabb: dict[int, tuple] = {}  # world boxes, kept for iou3d with the size extent
        self._boxes: dict[int, _KeptBox] = {}  # points extent: see `_remember_box`
        self._next_id = 1
        given = parse_up(self.params.up)
        self.up = tuple(map(float, up if up is not None else given or (0.0, 0.0, 1.0)))
        self._rule = ASSOCIATIONS[self.params.association]
        self._policy = LABEL_POLICIES[self.params.label_policy]
        self._bayes = self.params.label_policy == "bayes"
        self._points = self.params.extent == "points"
        # Frames in view, for the detection rate (kept only when a rate is asked for).
        self._views = ViewCounter() if self.params.min_detection_rate > 0 else None
        # At least the farthest any stored object's box reaches from its position: a centre
        # farther than gate + this + the observation's own reach cannot be within the gate.
        self._reach_max = 0.0

    def __len__(self) -> int:
        return len(self.objects)

    # ------------------------------------------------------------------ public API
    def observe(
        self,
        detections: Sequence[Detection],
        depth: np.ndarray,
        camera: Camera,
        *,
        frame_index: int = 0,
        stamp_ns: int = 0,
    ) -> tuple[list[Observation | None], list[Decision]]:
        """Lift the detections of one frame with the configured depth estimate, then update."""
        observations, reasons = lift_detections(
            detections, depth, camera, self.params, frame_index, stamp_ns, self.up
        )
        decisions = self.update(
            observations,
            camera,
            frame_index=frame_index,
            stamp_ns=stamp_ns,
            reasons=reasons,
            depth=depth,
        )
        return observations, decisions

    def update(
        self,
        observations: Sequence[Observation | None],
        camera: Camera,
        *,
        frame_index: int = 0,
        stamp_ns: int = 0,
        reasons: dict[int, str] | None = None,
        depth: np.ndarray | None = None,
    ) -> list[Decision]:
        """Algorithm 1 (or the configured rival) for each observation of one frame.

        None entries stand for detections that could not be lifted; they produce a
        `skipped` decision so that decisions and detections stay one-to-one. `depth` (any
        resolution) lets the detection rate skip objects hidden behind nearer surfaces.
        """
        order = list(range(len(observations)))
        if self.params.one_to_one:
            order.sort(
                key=lambda i: (-(observations[i].detection.score if observations[i] else 0), i)
            )
        matched: set[int] = set()
        touched: dict[int, set[int]] = {}  # object -> the stored objects its detection met
        results: dict[int, Decision] = {}
        for i in order:
            obs = observations[i]
            if obs is None:
                why = (reasons or {}).get(i, "not lifted")
                results[i] = Decision(frame_index, stamp_ns, i, "skipped", reason=why)
                continue
            decision = self._associate(obs, camera, i, matched)
            results[i] = decision
            if decision.object_id is not None:
                matched.add(decision.object_id)
                if self.params.merge_duplicates:  # what the merge looks among
                    met = touched.setdefault(decision.object_id, set())
                    met.update(c.id for c in decision.candidates)
        decisions = [results[i] for i in range(len(observations))]
        if self.params.merge_duplicates and touched:
            decisions.extend(self._merge(touched, camera, frame_index, stamp_ns))
        if self._views is not None:
            seen = set(self._views.in_view(camera, depth, self.params.max_depth).tolist())
            for oid in seen | (matched & self.objects.keys()):
                self.objects[oid].n_view += 1
        return decisions

    def snapshot(self, tentative: bool = False) -> list[MapObject]:
        """The map as reported, by id: objects observed at least `min_observations` times
        (a detector's one-frame flicker is not an object) and, with `min_detection_rate`,
        detected in at least that share of the frames they were in view; `tentative=True`
        adds the rest."""
        if tentative:
            return [self.objects[k] for k in sorted(self.objects)]
        m, rate = self.params.min_observations, self.params.min_detection_rate
        return [
            o
            for o in (self.objects[k] for k in sorted(self.objects))
            if o.n_obs >= m and (rate <= 0 or o.n_obs >= rate * max(o.n_view, o.n_obs))
        ]

    # ------------------------------------------------------------------ internals
    def _scores(self, obs: Observation) -> tuple[float, float, float]:
        p = self.params
        s_poc = float(min(max(obs.detection.score, 0.0), 1.0))
        s_depth = depth_score(obs.distance, p.dmin, p.dmax, p.depth_score)
        return objectness(s_poc, s_depth, p.alpha), s_poc, s_depth

    def _gate(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """The 3D gate of a pair: hybrid scales it with the larger extent."""
        if self._rule.scales_gate:
            return self._gate_extent(max(_extent(a), _extent(b)))
        return self.params.gate

    def _gate_extent(self, extent: float) -> float:
        """The hybrid gate for a pair whose larger extent is `extent`."""
        p = self.params
        return max(p.gate, p.gate_scale * extent)

    def _associate(
        self,
        obs: Observation,
        camera: Camera,
        index: int,
        matched: set[int],
    ) -> Decision:
        s_new, s_poc, s_depth = self._scores(obs)
        base = dict(s_new=s_new, s_poc=s_poc, s_depth=s_depth, new_class=obs.detection.class_name)
        if not self.objects:
            oid = self._insert(obs, s_new, s_poc, s_depth, camera)
            return Decision(obs.frame_index, obs.stamp_ns, index, "inserted", oid, **base)
        candidates, best = self._candidates(obs, camera, matched)
        if best is None:
            oid = self._insert(obs, s_new, s_poc, s_depth, camera)
            return Decision(
                obs.frame_index, obs.stamp_ns, index, "inserted", oid, candidates=candidates, **base
            )
        _, oid, overlap, dist = best
        o = self.objects[oid]
        old_class, s_stored = o.class_name, o.s_obj
        replaced = self._apply_label(o, obs, s_new, s_poc, s_depth)
        self._bookkeep(o, obs, camera)
        return Decision(
            obs.frame_index,
            obs.stamp_ns,
            index,
            "replaced" if replaced else "kept",
            oid,
            old_class=old_class,
            s_stored=s_stored,
            iou=overlap,
            distance_3d=dist,
            candidates=candidates,
            **base,
        )

    def _neighbours(self, obs: Observation, camera: Camera) -> tuple[bool, list, list, list, list]:
        """The stored objects an observation is compared with: (whether its 3D boxes decide,
        the k nearest as (id, distance), those objects, their boxes re-projected into this
        image (None where not needed or not in view), and each pair's 3D overlap as
        (IoU, containment, gap))."""
        p, rule = self.params, self._rule
        boxed = rule.overlap_3d and self._points and obs.has_box  # the points extent's boxes
        position = _floats(obs.position)
        radius = math.inf
        if boxed:
            lo_new, hi_new = _floats(obs.lo), _floats(obs.hi)
            # Objects whose boxes lie beyond the gate are never candidates (below), so the
            # search stops at the farthest centre that could be within it.
            radius = p.gate + _reach(position, lo_new, hi_new) + self._reach_max
        neighbours = self._index.nearest(position, p.k, radius)
        near = [self.objects[oid] for oid, _ in neighbours]
        if boxed:
            # The 3D boxes first; only those within the gate of the observation are
            # re-projected (farther ones cannot be it).
            mine = geo.slab(lo_new, hi_new)
            overlap3 = [geo.slab_overlap(mine, self._slab(o)) for o in near]
            close = [i for i, (_, _, gap3) in enumerate(overlap3) if gap3 <= p.gate]
            boxes: list = [None] * len(near)
            for i, b in zip(close, self._projected([near[i] for i in close], camera), strict=True):
                boxes[i] = b
        else:
            # Re-projected boxes: what the 2D overlap compares, and what a viewer draws.
            boxes = self._projected(near, camera)
            if rule.overlap_3d:  # iou3d with the size extent's boxes
                aabb_new = geo.world_aabb(obs.position, obs.size, camera.T_world_cam)
                overlap3 = [(geo.iou_3d(aabb_new, self._aabb[o.id]), 0.0, math.inf) for o in near]
            else:
                overlap3 = [(0.0, 0.0, math.inf)] * len(near)
        return boxed, neighbours, near, boxes, overlap3

    def _candidates(
        self, obs: Observation, camera: Camera, matched: set[int]
    ) -> tuple[list[Candidate], tuple[float, int, float, float] | None]:
        """Each neighbour as the association rule and the class checks judge it, and the best
        match as (rank, id, overlap shown, distance), or None."""
        p, rule, det = self.params, self._rule, obs.detection
        boxed, neighbours, near, boxes, overlap3 = self._neighbours(obs, camera)
        ext_new = _extent(obs.size)
        obs_size: list[float] = []  # the observation's box size, computed on first use
        shown_3d = rule.name == "iou3d"
        # The loop runs for k candidates of every detection: settings are read once here.
        thr, gate0, gap, drift, stamp = p.iou_threshold, p.gate, p.gap, p.drift, obs.stamp_ns
        check_sizes, max_ratio, one_to_one = p.class_compatible, p.max_size_ratio, p.one_to_one
        best: tuple[float, int, float, float] | None = None
        candidates = []
        for (oid, dist), o, box, (iou3, cont, gap3) in zip(
            neighbours, near, boxes, overlap3, strict=True
        ):
            if boxed and gap3 > gate0:  # beyond the gate: not it
                candidates.append(
                    Candidate(oid, o.class_name, 0.0, dist, o.s_obj, False, None, iou3, cont)
                )
                continue
            iou2 = 0.0 if box is None else geo.iou_2d(box, obs.box)
            gate = self._gate_extent(max(_extent(o.size), ext_new)) if rule.scales_gate else gate0
            same = o.class_name == det.class_name
            ratio = 1.0 if same else self._size_ratio(o, obs, obs_size)
            since = max(stamp - o.last_seen_ns, 0) * 1e-9
            reach = min(gate0, gap + drift * math.sqrt(since))
            pair = Pair(iou2, dist, gate, same, iou3, cont, gap3, ratio, reach)
            hit, rank = rule.fn(pair, p, thr)
            ok = (
                hit
                and (not check_sizes or same or ratio <= max_ratio)
                and not (one_to_one and oid in matched)
            )
            shown = iou3 if shown_3d else iou2
            candidates.append(
                Candidate(
                    oid,
                    o.class_name,
                    shown,
                    dist,
                    o.s_obj,
                    ok,
                    box,  # the stored object re-projected into this image, or None
                    iou3 if boxed else None,
                    cont if boxed else None,
                )
            )
            if ok and (best is None or rank > best[0]):
                best = (rank, oid, shown, dist)
        return candidates, best

    def _projected(self, near: list[MapObject], camera: Camera) -> list:
        """The stored objects re-projected into this image: their 3D boxes' corners with the
        points extent, else (the paper) their metric width and height at the projected centre."""
        if self._points:
            return geo.project_aabbs([self._box(o) for o in near], camera)
        xyz = self._index.positions
        return geo.project_boxes([xyz[o.id] for o in near], [o.size for o in near], camera)

    def _box(self, o: MapObject) -> tuple[Vec3, Vec3]:
        """A stored object's box (`MapObject.bounds`) as plain floats, kept from its last
        change (see `_track_view`)."""
        got = self._boxes.get(o.id) or self._remember_box(o)
        return got.lo, got.hi

    def _slab(self, o: MapObject) -> geo.Slab:
        """A stored object's box as the 3D overlaps count it, kept from its last change."""
        return (self._boxes.get(o.id) or self._remember_box(o)).slab

    def _remember_box(self, o: MapObject) -> _KeptBox:
        """Compute and keep what the candidates' checks read of an object's box: it changes
        only when an observation is fused into the object, and is read by every detection
        that has the object among its k nearest."""
        if o.geometry is not None and o.geometry.n:
            lo, hi = o.geometry.box()
        else:
            a, b = o.bounds()
            lo, hi = tuple(a.tolist()), tuple(b.tolist())
        got = _KeptBox(lo, hi, geo.slab(lo, hi))
        self._boxes[o.id] = got
        return got

    def _size_ratio(self, o: MapObject, obs: Observation, obs_size: list) -> float:
        """How different in size a stored object and an observation are: of the two largest
        sides of their 3D boxes with the points extent, else of their metric w x h. Classes
        differing this much are not one object: a cup or a book on a table is not the table.
        `obs_size`: the observation's box size, computed on first use (a one-item list)."""
        if self._points and obs.has_box and o.geometry is not None and o.geometry.n:
            if not obs_size:
                obs_size.append(geo.box_size(obs.lo, obs.hi))
            a, b = o.geometry.size(), obs_size[0]
            return max(a, b) / min(a, b)
        return size_ratio(o.size, obs.size)

    def _insert(
        self, obs: Observation, s_new: float, s_poc: float, s_depth: float, camera: Camera
    ) -> int:
        oid = self._next_id
        self._next_id += 1
        det = obs.detection
        o = MapObject(
            id=oid,
            class_id=det.class_id,
            class_name=det.class_name,
            position=np.array(obs.position, dtype=float),
            size=tuple(map(float, obs.size)),
            s_obj=s_new,
            s_poc=s_poc,
            s_depth=s_depth,
            distance=obs.distance,
            first_seen_ns=obs.stamp_ns,
            last_seen_ns=obs.stamp_ns,
            up=self.up,
        )
        self.objects[oid] = o
        self._index.insert(oid, obs.position)
        self._bookkeep(o, obs, camera)
        return oid

    def _apply_label(
        self, o: MapObject, obs: Observation, s_new: float, s_poc: float, s_depth: float
    ) -> bool:
        """Decide whether o_new's label (and, without fusion, its whole record) replaces o's."""
        det = obs.detection
        replace = self._policy.fn(o, Vote(det, s_new, s_poc), self.class_names)
        if replace:
            if det.class_name != o.class_name:
                o.flips += 1
            o.class_id, o.class_name = det.class_id, det.class_name
            o.s_obj, o.s_poc, o.s_depth, o.distance = s_new, s_poc, s_depth, obs.distance
            if not self.params.fuse_position:
                self._place(o, obs.position)
                o.size = tuple(map(float, obs.size))
                if o.geometry is not None:
                    o.geometry = self._fusion()  # replaced wholesale; _bookkeep adds this view
                    o.sample_parts = []
        return replace

    def _bookkeep(self, o: MapObject, obs: Observation, camera: Camera) -> None:
        """What every matched observation adds, whatever the policy decided about the label."""
        det = obs.detection
        o.n_obs += 1
        if obs.stamp_ns > o.last_seen_ns:
            o.last_seen_ns = obs.stamp_ns
        if obs.stamp_ns < o.first_seen_ns:
            o.first_seen_ns = obs.stamp_ns
        name, score = det.class_name, float(det.score)
        o.class_counts[name] = o.class_counts.get(name, 0) + 1
        if score > o.best_prob.get(name, 0.0):
            o.best_prob[name] = score
        if self._bayes:  # the accumulated log probabilities decide bayes, nothing else
            add = detection_log_probs(det, self.class_names)
            o.log_other = add_log_probs(o.log_probs, o.log_other, add)
        if self._points and obs.has_box:
            if o.geometry is None:
                o.geometry = self._fusion()
            o.geometry.add(obs.lo, obs.hi)
            if obs.points is not None:
                add_sample(o.sample_parts, obs.points)
        if self.params.fuse_position:
            # Depth noise of structured-light/ToF sensors grows roughly with d^2.
            w = 1.0 / max(obs.distance, 0.5) ** 2
            if o.fused_sum is None:
                o.fused_sum = [0.0] * 5
            fs = o.fused_sum
            x, y, z = _floats(obs.position)
            fs[0] += w * x
            fs[1] += w * y
            fs[2] += w * z
            fs[3] += w * obs.size[0]
            fs[4] += w * obs.size[1]
            o.fused_weight += w
            self._set_fused(o)
        if self.params.association == "iou3d":
            self._aabb[o.id] = geo.world_aabb(o.position, o.size, camera.T_world_cam)
        self._track_view(o)

    def _set_fused(self, o: MapObject) -> None:
        """Position and size fused over the observations: the centre of the fused 3D box
        with the points extent, else the 1/d^2-weighted mean of the observed points."""
        w = o.fused_weight
        x, y, z, sw, sh = o.fused_sum
        if o.geometry is not None and o.geometry.n:
            self._place(o, o.geometry.center())
        else:
            self._place(o, (x / w, y / w, z / w))
        o.size = (sw / w, sh / w)

    def _place(self, o: MapObject, xyz) -> None:
        o.position = np.array(xyz, dtype=float)
        self._index.move(o.id, xyz)

    def _fusion(self) -> BoxFusion:
        return BoxFusion(self.params.box_share)

    def _track_view(self, o: MapObject) -> None:
        """After each change of an object's box: its view record and the reach bound."""
        if not self._points and self._views is None:
            return
        if self._points:
            lo, hi, _ = self._remember_box(o)
        else:
            lo_arr, hi_arr = o.bounds()
            lo, hi = lo_arr.tolist(), hi_arr.tolist()
        position = _floats(o.position)
        if self._points:
            self._reach_max = max(self._reach_max, _reach(position, lo, hi))
        if self._views is not None:
            self._views.set(o.id, position, max(b - a for a, b in zip(lo, hi, strict=True)))

    def _merge(
        self, touched: dict[int, set[int]], camera: Camera, frame_index: int, stamp_ns: int
    ) -> list[Decision]:
        """Merge duplicates that converged: an object this frame updated and a stored object its
        detection was compared with, when `_same_object` says they are one (the distances are
        those before the first merge of the frame moved the object).

        Looking only among the k nearest the detection met (not a fresh search around the
        object's updated position) keeps the merge free of another neighbour query.
        """
        out = []
        for oid in sorted(touched):
            if oid not in self.objects:
                continue
            o = self.objects[oid]
            near = []
            for other_id in touched[oid]:
                if other_id != oid and other_id in self.objects:
                    q = self.objects[other_id]
                    near.append((math.dist(q.position, o.position), other_id))
            for dist, other_id in sorted(near):
                if other_id not in self.objects:
                    continue
                q = self.objects[other_id]
                if not self._same_object(o, q, dist):
                    continue
                keep, gone = (o, q) if o.id < q.id else (q, o)
                self._absorb(keep, gone, camera)
                out.append(
                    Decision(
                        frame_index,
                        stamp_ns,
                        -1,
                        "merged",
                        keep.id,
                        reason=f"object {gone.id} merged into {keep.id}",
                        new_class=keep.class_name,
                        distance_3d=dist,
                    )
                )
                if gone is o:
                    break
        return out

    def _same_object(self, o: MapObject, q: MapObject, dist: float) -> bool:
        """Are two stored objects one? Only if of the same class (merging two classes lost more
        than it gained on real data: a cup merged into the screen behind it). With 3D boxes:
        boxes that overlap as an observation joining the object would (IoU, containment, or
        within `gap`); else (the size extent): within half the gate, of a similar size."""
        if self._points and o.geometry is not None and q.geometry is not None:
            iou, cont, gap = geo.box_overlap(*o.bounds(), *q.bounds())
            p = self.params
            if o.class_name != q.class_name:
                return False
            return iou >= p.iou_3d or cont >= p.containment or gap <= p.gap
        if q.class_name != o.class_name or dist > 0.5 * self._gate(o.size, q.size):
            return False
        return size_ratio(o.size, q.size) <= self.params.max_size_ratio

    def _absorb(self, keep: MapObject, gone: MapObject, camera: Camera) -> None:
        if gone.s_obj > keep.s_obj and self.params.label_policy in ("objectness", "maxprob"):
            keep.s_obj, keep.s_poc, keep.s_depth, keep.distance = (
                gone.s_obj,
                gone.s_poc,
                gone.s_depth,
                gone.distance,
            )
        for name, c in gone.class_counts.items():
            keep.class_counts[name] = keep.class_counts.get(name, 0) + c
        for name, v in gone.best_prob.items():
            keep.best_prob[name] = max(keep.best_prob.get(name, 0.0), v)
        for name in set(keep.log_probs) | set(gone.log_probs):
            keep.log_probs[name] = keep.log_probs.get(name, keep.log_other) + gone.log_probs.get(
                name, gone.log_other
            )
        keep.log_other += gone.log_other
        if gone.geometry is not None:
            if keep.geometry is None:
                keep.geometry = self._fusion()
            keep.geometry.absorb(gone.geometry)
        for part in gone.sample_parts:
            add_sample(keep.sample_parts, part)
        keep.n_obs += gone.n_obs
        keep.first_seen_ns = min(keep.first_seen_ns, gone.first_seen_ns)
        keep.last_seen_ns = max(keep.last_seen_ns, gone.last_seen_ns)
        keep.flips += gone.flips
        if keep.fused_sum is not None and gone.fused_sum is not None:
            keep.fused_sum = [a + b for a, b in zip(keep.fused_sum, gone.fused_sum, strict=True)]
            keep.fused_weight += gone.fused_weight
            self._set_fused(keep)
        del self.objects[gone.id]
        self._index.remove(gone.id)
        if self._views is not None:
            self._views.remove(gone.id)
            keep.n_view = max(keep.n_view, gone.n_view)
        self._track_view(keep)
        self._aabb.pop(gone.id, None)
        self._boxes.pop(gone.id, None)
        if self.params.association == "iou3d":
            self._aabb[keep.id] = geo.world_aabb(keep.position, keep.size, camera.T_world_cam)
