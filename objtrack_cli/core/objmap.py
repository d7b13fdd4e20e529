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

import numpy as np

from objtrack_cli.core import geometry as geo
from objtrack_cli.core.objectness import depth_score, objectness
from objtrack_cli.core.params import MapParams, preset
from objtrack_cli.core.spatial import SpatialIndex
from objtrack_cli.core.types import Camera, Decision, Detection, MapObject, Observation

DEFAULT_NUM_CLASSES = 80
_LOG_FLOOR = 1e-6


def _extent(size: tuple[float, float]) -> float:
    return max(size[0], size[1])


def _add_log_probs(logs: dict[str, float], log_other: float, add: dict[str, float]) -> float:
    """Add one detection's log probabilities to `logs` in place; return the new 'other' total.

    A class first seen now starts from what every unseen class has accumulated so far.
    """
    rest = add["__other__"]
    for name in add:
        if name != "__other__":
            logs.setdefault(name, log_other)
    for name in logs:
        logs[name] += add.get(name, rest)
    return log_other + rest


def _size_ratio(a: tuple[float, float], b: tuple[float, float]) -> float:
    ea, eb = max(math.sqrt(a[0] * a[1]), 1e-6), max(math.sqrt(b[0] * b[1]), 1e-6)
    return max(ea, eb) / min(ea, eb)


def reject_reason(det: Detection, camera: Camera, min_score: float) -> str | None:
    """Why a detection cannot be used at all (bad numbers, empty or off-image box), or None."""
    x1, y1, x2, y2 = det.box
    if not all(map(math.isfinite, det.box)) or not math.isfinite(det.score):
        return "non-finite box or score"
    if x2 <= x1 or y2 <= y1:
        return "empty box"
    cx1, cy1, cx2, cy2 = geo.clip_box(det.box, camera.width, camera.height)
    if cx2 <= cx1 or cy2 <= cy1:
        return "box outside the image"
    if det.score < min_score:
        return f"score below min_score {min_score}"
    return None


def lift_detections(
    detections: Sequence[Detection],
    depth: np.ndarray,
    camera: Camera,
    params: MapParams,
    frame_index: int = 0,
    stamp_ns: int = 0,
) -> tuple[list[Observation | None], dict[int, str]]:
    """Observations (None where a detection cannot be lifted) and the reason for each None."""
    observations: list[Observation | None] = []
    reasons: dict[int, str] = {}
    for i, det in enumerate(detections):
        why = reject_reason(det, camera, params.min_score)
        got = None
        if why is None:
            got = geo.lift(
                det,
                depth,
                camera,
                params.lift,
                inner_fraction=params.inner_fraction,
                min_depth=params.min_depth,
                max_depth=params.max_depth,
            )
            if isinstance(got, str):
                why = got
        if why is not None:
            reasons[i] = why
            observations.append(None)
            continue
        box = geo.clip_box(det.box, camera.width, camera.height)
        observations.append(
            Observation(det, got.position, got.distance, got.size, stamp_ns, frame_index, box)
        )
    return observations, reasons


class ObjectMap:
    """Maintained objects, updated one frame of observations at a time."""

    def __init__(
        self,
        params: MapParams | None = None,
        class_names: Sequence[str] | None = None,
    ) -> None:
        self.params = (params or preset()).validate()
        self.class_names = list(class_names) if class_names else None
        self.objects: dict[int, MapObject] = {}
        self._index = SpatialIndex()
        self._aabb: dict[int, tuple] = {}  # world boxes, kept for iou3d only
        self._log_other: dict[int, float] = {}
        self._next_id = 1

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
            detections, depth, camera, self.params, frame_index, stamp_ns
        )
        decisions = self.update(
            observations, camera, frame_index=frame_index, stamp_ns=stamp_ns, reasons=reasons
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
    ) -> list[Decision]:
        """Algorithm 1 (or the configured rival) for each observation of one frame.

        None entries stand for detections that could not be lifted; they produce a
        `skipped` decision so that decisions and detections stay one-to-one.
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
                met = touched.setdefault(decision.object_id, set())
                met.update(c["id"] for c in decision.candidates)
        decisions = [results[i] for i in range(len(observations))]
        if self.params.merge_duplicates and touched:
            decisions.extend(self._merge(touched, camera, frame_index, stamp_ns))
        return decisions

    def snapshot(self, tentative: bool = False) -> list[MapObject]:
        """The map as reported, by id: objects observed at least `min_observations` times
        (a detector's one-frame flicker is not an object); `tentative=True` adds the rest."""
        m = 1 if tentative else self.params.min_observations
        return [self.objects[k] for k in sorted(self.objects) if self.objects[k].n_obs >= m]

    # ------------------------------------------------------------------ internals
    def _scores(self, obs: Observation) -> tuple[float, float, float]:
        p = self.params
        s_poc = float(min(max(obs.detection.score, 0.0), 1.0))
        s_depth = depth_score(obs.distance, p.dmin, p.dmax, p.depth_score)
        return objectness(s_poc, s_depth, p.alpha), s_poc, s_depth

    def _gate(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        if self.params.association == "hybrid":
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
        p = self.params
        s_new, s_poc, s_depth = self._scores(obs)
        det = obs.detection
        base = dict(s_new=s_new, s_poc=s_poc, s_depth=s_depth, new_class=det.class_name)
        if not self.objects:
            oid = self._insert(obs, s_new, s_poc, s_depth, camera)
            return Decision(obs.frame_index, obs.stamp_ns, index, "inserted", oid, **base)

        thr = p.iou_threshold
        assoc = p.association
        objects = self.objects
        neighbours = self._index.nearest(obs.position, p.k)
        near = [objects[oid] for oid, _ in neighbours]
        # Re-projected boxes: what reproj-iou and hybrid compare, and what a viewer draws.
        xyz = self._index.positions
        boxes = geo.project_boxes([xyz[o.id] for o in near], [o.size for o in near], camera)
        if assoc == "iou3d":
            aabb_new = geo.world_aabb(obs.position, obs.size, camera.T_world_cam)
            overlaps = [geo.iou_3d(aabb_new, self._aabb[o.id]) for o in near]
        else:
            overlaps = [0.0 if b is None else geo.iou_2d(b, obs.box) for b in boxes]
        gated = assoc in ("centroid", "hybrid")
        # hybrid's gate scales with the larger extent of the pair (see `_gate`)
        ext_new = _extent(obs.size)
        best: tuple[float, int, float, float] | None = None
        candidates = []
        for (oid, dist), o, overlap, box in zip(neighbours, near, overlaps, boxes, strict=True):
            gate = self._gate_extent(max(_extent(o.size), ext_new)) if assoc == "hybrid" else p.gate
            if assoc in ("iou3d", "reproj-iou"):
                hit = overlap > thr
            elif assoc == "centroid":
                hit = dist <= gate
            else:  # hybrid: a realistic IoU, or a 3D gate scaled by the object's size
                hit = overlap >= thr or dist <= gate
            ok = (
                hit
                and (
                    not p.class_compatible
                    or o.class_name == det.class_name
                    or _size_ratio(o.size, obs.size) <= p.max_size_ratio
                )
                and not (p.one_to_one and oid in matched)
            )
            candidates.append(
                {
                    "id": oid,
                    "class": o.class_name,
                    "iou": overlap,
                    "distance": dist,
                    "s_stored": o.s_obj,
                    "match": ok,
                    "box": box,  # the stored object re-projected into this image, or None
                }
            )
            if ok:
                rank = overlap - dist / gate if gated else overlap
                if best is None or rank > best[0]:
                    best = (rank, oid, overlap, dist)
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
            n_obs=0,
        )
        self.objects[oid] = o
        self._log_other[oid] = 0.0
        self._index.insert(oid, obs.position)
        self._bookkeep(o, obs, camera)
        return oid

    def _apply_label(
        self, o: MapObject, obs: Observation, s_new: float, s_poc: float, s_depth: float
    ) -> bool:
        """Decide whether o_new's label (and, without fusion, its whole record) replaces o's."""
        policy = self.params.label_policy
        det = obs.detection
        if policy == "objectness":
            replace = s_new > o.s_obj
        elif policy == "maxprob":
            replace = s_poc > o.s_poc
        elif policy == "latest":
            replace = True
        else:
            name = det.class_name
            if policy == "vote":  # most observations, then best probability, then name
                counts, best_prob = o.class_counts, o.best_prob
                keys = [(c, best_prob.get(n, 0.0), n) for n, c in counts.items() if n != name]
                keys.append((counts.get(name, 0) + 1, max(best_prob.get(name, 0.0), s_poc), name))
                winner = max(keys)[2]
            else:  # bayes
                logs = self._bayes_logs(o, det)
                winner = max(logs, key=lambda c: (logs[c], c))
            replace = winner == det.class_name and winner != o.class_name
        if replace:
            if det.class_name != o.class_name:
                o.flips += 1
            o.class_id, o.class_name = det.class_id, det.class_name
            o.s_obj, o.s_poc, o.s_depth, o.distance = s_new, s_poc, s_depth, obs.distance
            if not self.params.fuse_position:
                self._place(o, obs.position)
                o.size = tuple(map(float, obs.size))
        return replace

    def _bayes_logs(self, o: MapObject, det: Detection) -> dict[str, float]:
        """Accumulated log class probabilities with this detection added (o is not changed)."""
        logs = dict(o.log_probs)
        _add_log_probs(logs, self._log_other[o.id], self._det_log_probs(det))
        return logs

    def _det_log_probs(self, det: Detection) -> dict[str, float]:
        if det.probs is not None and self.class_names and len(det.probs) == len(self.class_names):
            probs = np.clip(np.asarray(det.probs, dtype=float), _LOG_FLOOR, 1.0)
            out = {
                name: float(np.log(pv))
                for name, pv in zip(self.class_names, probs, strict=True)
                if pv > 0.01
            }
            out["__other__"] = float(np.log(_LOG_FLOOR + 0.01))
            out.setdefault(det.class_name, float(np.log(max(det.score, _LOG_FLOOR))))
            return out
        n = len(self.class_names) if self.class_names else DEFAULT_NUM_CLASSES
        s = min(max(det.score, _LOG_FLOOR), 1 - _LOG_FLOOR)
        return {det.class_name: math.log(s), "__other__": math.log((1 - s) / max(n - 1, 1))}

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
        # Tracked for every policy: bayes decides with it, the BenchBot export reports it.
        add = self._det_log_probs(det)
        self._log_other[o.id] = _add_log_probs(o.log_probs, self._log_other[o.id], add)
        if self.params.fuse_position:
            # Depth noise of structured-light/ToF sensors grows roughly with d^2.
            w = 1.0 / max(obs.distance, 0.5) ** 2
            if o.fused_sum is None:
                o.fused_sum = [0.0] * 5
            fs = o.fused_sum
            x, y, z = obs.position
            fs[0] += w * float(x)
            fs[1] += w * float(y)
            fs[2] += w * float(z)
            fs[3] += w * obs.size[0]
            fs[4] += w * obs.size[1]
            o.fused_weight += w
            self._set_fused(o)
        if self.params.association == "iou3d":
            self._aabb[o.id] = geo.world_aabb(o.position, o.size, camera.T_world_cam)

    def _set_fused(self, o: MapObject) -> None:
        w = o.fused_weight
        x, y, z, sw, sh = o.fused_sum
        self._place(o, (x / w, y / w, z / w))
        o.size = (sw / w, sh / w)

    def _place(self, o: MapObject, xyz) -> None:
        o.position = np.array(xyz, dtype=float)
        self._index.move(o.id, xyz)

    def _merge(
        self, touched: dict[int, set[int]], camera: Camera, frame_index: int, stamp_ns: int
    ) -> list[Decision]:
        """Merge duplicates that converged: an object this frame updated and a stored object its
        detection was compared with, of the same class, within half the gate of each other.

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
                if q.class_name != o.class_name or dist > 0.5 * self._gate(o.size, q.size):
                    continue
                if _size_ratio(o.size, q.size) > self.params.max_size_ratio:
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
            keep.log_probs[name] = keep.log_probs.get(
                name, self._log_other[keep.id]
            ) + gone.log_probs.get(name, self._log_other[gone.id])
        self._log_other[keep.id] += self._log_other.pop(gone.id)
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
        self._aabb.pop(gone.id, None)
        if self.params.association == "iou3d":
            self._aabb[keep.id] = geo.world_aabb(keep.position, keep.size, camera.T_world_cam)
