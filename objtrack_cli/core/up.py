"""Which way is up in a bag's world frame.

A robot's `odom`/`map` frame follows REP 103 (z up), but hand-held RGB-D data (TUM, 7-Scenes,
anything whose world is a camera-frame SLAM's) may have gravity along another axis, or along
no axis at all when the SLAM world starts from a tilted first view. Two cues, combined:
- the camera's own down: an RGB-D camera is held or mounted roughly upright, so the image's
  down direction (the optical y axis) averaged over the bag points roughly down. It is biased
  by how the camera looks down at a desk or a floor (40 degrees on TUM fr1/rpy), so it is only
  the starting point;
- horizontal surfaces: floors, table tops and desks are the largest surfaces indoors, and
  their normals are up. Surface normals from a few depth frames, followed from the camera's
  estimate to the nearest dense cluster of directions (a mean shift on the sphere that narrows
  from 45 to 10 degrees), give up to a couple of degrees.
The result snaps to a world axis when it lies within `SNAP_DEG` of one (worlds are nearly
always axis-aligned with gravity, and heights are then exactly one coordinate).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

SNAP_DEG = 5.0
_CONES_DEG = (45.0, 30.0, 20.0, 10.0)
_MIN_NORMALS = 200


@dataclass(frozen=True)
class Up:
    vector: tuple[float, float, float]
    source: str  # given | surfaces | camera | default
    detail: str

    def to_dict(self) -> dict:
        v = np.asarray(self.vector)
        axis = int(np.argmax(np.abs(v)))
        angle = float(np.degrees(np.arccos(min(abs(v[axis]), 1.0))))
        return {
            "vector": [round(float(x), 6) for x in v],
            "source": self.source,
            "detail": self.detail,
            "nearest_axis": ("-" if v[axis] < 0 else "+") + "xyz"[axis],
            "degrees_from_axis": round(angle, 2),
        }


def camera_down(T_world_cams: Sequence[np.ndarray]) -> tuple[np.ndarray, float]:
    """Mean 'up' of the camera over the frames (minus its optical y axis) as a unit vector, and
    how consistent it was (the length of the mean of unit vectors, 0..1)."""
    if not len(T_world_cams):
        return np.array([0.0, 0.0, 1.0]), 0.0
    ups = -np.array([np.asarray(T)[:3, 1] for T in T_world_cams], dtype=float)
    mean = ups.mean(axis=0)
    n = float(np.linalg.norm(mean))
    return (mean / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])), n


def surface_normals(
    depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, step: int = 8
) -> np.ndarray:
    """World-frame unit normals of the depth surface on a grid `step` pixels apart, from the
    cross product of the neighbouring points; where depth is missing or jumps (an edge), none."""
    d = np.asarray(depth[::step, ::step], dtype=np.float64)
    h, w = d.shape
    if h < 3 or w < 3:
        return np.zeros((0, 3))
    v, u = np.mgrid[0:h, 0:w] * step
    z = np.where(np.isfinite(d) & (d > 0.1) & (d < 8.0), d, np.nan)
    pts = np.stack(((u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z), axis=-1)
    a = pts[1:-1, 2:] - pts[1:-1, :-2]  # along the row
    b = pts[2:, 1:-1] - pts[:-2, 1:-1]  # along the column
    n = np.cross(a, b).reshape(-1, 3)
    zc = z[1:-1, 1:-1].reshape(-1)
    span = np.maximum(np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)).reshape(-1)
    norm = np.linalg.norm(n, axis=1)
    ok = np.isfinite(norm) & (norm > 1e-12) & (span < 0.05 * step * np.nan_to_num(zc, nan=1.0))
    n = n[ok] / norm[ok, None]
    return n @ np.asarray(T_world_cam)[:3, :3].T


def estimate_up(
    T_world_cams: Sequence[np.ndarray],
    normals: np.ndarray | None = None,
) -> Up:
    """Up from the camera's mean down (`T_world_cams`) refined by surface normals (world frame,
    any sign), snapped to a world axis within SNAP_DEG."""
    prior, consistency = camera_down(T_world_cams)
    if consistency < 0.3:
        return Up((0.0, 0.0, 1.0), "default", "camera orientation gives no consistent down; +z")
    est, source = prior, "camera"
    detail = f"camera down, consistency {consistency:.2f}"
    if normals is not None and len(normals) >= _MIN_NORMALS:
        u = prior
        support = 0
        for cone in _CONES_DEG:
            dots = normals @ u
            near = np.abs(dots) >= np.cos(np.radians(cone))
            if near.sum() < _MIN_NORMALS // 4:
                break
            s = (normals[near] * np.sign(dots[near])[:, None]).sum(axis=0)
            u = s / np.linalg.norm(s)
            support = int(near.sum())
        if support:
            est, source = u, "surfaces"
            shift = float(np.degrees(np.arccos(np.clip(abs(float(prior @ u)), 0.0, 1.0))))
            detail = (
                f"{support} surface normals within 10 deg of the horizontal surfaces; "
                f"{shift:.1f} deg from the camera's down"
            )
    axis = int(np.argmax(np.abs(est)))
    if np.degrees(np.arccos(min(abs(float(est[axis])), 1.0))) <= SNAP_DEG:
        snapped = np.zeros(3)
        snapped[axis] = np.sign(est[axis])
        detail += f"; snapped to {'-' if est[axis] < 0 else '+'}{'xyz'[axis]}"
        est = snapped
    return Up(tuple(float(x) for x in est), source, detail)
