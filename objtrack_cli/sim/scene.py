"""Indoor scenes for pybullet: a textured room and COCO-class objects.

pybullet_data ships a table, a mug, a teddy and a football; chairs, monitors, bottles,
couches, plants and books are built here from boxes and cylinders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class SceneObject:
    id: int
    class_name: str
    bodies: list[int]
    aabb: np.ndarray  # (2, 3) world min/max


def _quat_z(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


class SceneBuilder:
    def __init__(self, p) -> None:
        self.p = p
        self.objects: list[SceneObject] = []
        self.body_to_object: dict[int, int] = {}

    def _box(self, half, pos, rgba, yaw=0.0, centre=(0.0, 0.0)) -> int:
        p = self.p
        c, s = math.cos(yaw), math.sin(yaw)
        x = centre[0] + c * pos[0] - s * pos[1]
        y = centre[1] + s * pos[0] + c * pos[1]
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
        return p.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=vis,
            basePosition=[x, y, pos[2]],
            baseOrientation=_quat_z(yaw),
        )

    def _cyl(self, r, h, pos, rgba) -> int:
        p = self.p
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=h, rgbaColor=rgba)
        return p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, basePosition=pos)

    def _sphere(self, r, pos, rgba) -> int:
        p = self.p
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=rgba)
        return p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, basePosition=pos)

    def room(self, half_size: float, seed: int) -> None:
        """Checkered floor in 1 m tiles (faces toward the camera only) and four walls."""
        rng = np.random.default_rng(seed)
        n = math.ceil(half_size)
        for i in range(-n, n):
            for j in range(-n, n):
                shade = 0.55 + 0.15 * ((i + j) % 2) + rng.uniform(-0.03, 0.03)
                self._box(
                    [0.5, 0.5, 0.005],
                    [i + 0.5, j + 0.5, -0.005],
                    [shade, shade * 0.92, shade * 0.8, 1],
                )
        wall = [0.85, 0.85, 0.8, 1]
        h = 1.25
        for yaw, (x, y) in (
            (0, (0, n)),
            (0, (0, -n)),
            (math.pi / 2, (n, 0)),
            (math.pi / 2, (-n, 0)),
        ):
            for k in range(-n, n):
                shade = 0.8 + 0.06 * (k % 2)
                self._box(
                    [0.5, 0.02, h],
                    [k + 0.5, 0, h],
                    [shade, shade, wall[2] * shade / 0.85, 1],
                    yaw=yaw,
                    centre=(x, y),
                )

    def _add(self, class_name: str, bodies: list[int], aabb) -> SceneObject:
        obj = SceneObject(len(self.objects) + 1, class_name, bodies, np.asarray(aabb, dtype=float))
        self.objects.append(obj)
        for b in bodies:
            self.body_to_object[b] = obj.id
        return obj

    def add(self, class_name: str, x: float, y: float, yaw: float, z: float = 0.0) -> SceneObject:
        builder = getattr(self, "_" + class_name.replace(" ", "_"))
        return builder(x, y, yaw, z)

    # --------------------------------------------------- pybullet_data assets
    def _urdf(self, name, path, x, y, yaw, z, scale=1.0, roll=0.0, aabb=None):
        p = self.p
        q = p.getQuaternionFromEuler([roll, 0, yaw])
        b = p.loadURDF(
            path, basePosition=[x, y, z], baseOrientation=q, globalScaling=scale, useFixedBase=True
        )
        if aabb is None:
            lo, hi = p.getAABB(b)
            aabb = [lo, hi]
        return self._add(name, [b], aabb)

    def _dining_table(self, x, y, yaw, z):
        # Its collision shape is only the top: the box comes from the visual size (1.5 x 1.0 x 0.625).
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        hx, hy = 0.75 * c + 0.5 * s, 0.75 * s + 0.5 * c
        return self._urdf(
            "dining table",
            "table/table.urdf",
            x,
            y,
            yaw,
            z,
            aabb=[[x - hx, y - hy, z], [x + hx, y + hy, z + 0.626]],
        )

    def _cup(self, x, y, yaw, z):
        return self._urdf("cup", "objects/mug.urdf", x, y, yaw, z, scale=1.2)

    def _teddy_bear(self, x, y, yaw, z):
        return self._urdf(
            "teddy bear", "teddy_vhacd.urdf", x, y, yaw, z, scale=4.0, roll=math.pi / 2
        )

    def _sports_ball(self, x, y, yaw, z):
        return self._urdf("sports ball", "soccerball.urdf", x, y, yaw, z + 0.11, scale=0.22)

    # --------------------------------------------------- procedural objects
    def _parts(self, name, x, y, yaw, z, parts):
        bodies, pts = [], []
        c, s = math.cos(yaw), math.sin(yaw)
        for kind, dims, pos, rgba in parts:
            if kind == "box":
                bodies.append(
                    self._box(dims, [pos[0], pos[1], z + pos[2]], rgba, yaw=yaw, centre=(x, y))
                )
                for sx in (-1, 1):
                    for sy in (-1, 1):
                        for sz in (-1, 1):
                            lx, ly = pos[0] + sx * dims[0], pos[1] + sy * dims[1]
                            pts.append(
                                [
                                    x + c * lx - s * ly,
                                    y + s * lx + c * ly,
                                    z + pos[2] + sz * dims[2],
                                ]
                            )
            elif kind == "cyl":
                r, h = dims
                wx, wy = x + c * pos[0] - s * pos[1], y + s * pos[0] + c * pos[1]
                bodies.append(self._cyl(r, h, [wx, wy, z + pos[2]], rgba))
                pts += [[wx - r, wy - r, z + pos[2] - h / 2], [wx + r, wy + r, z + pos[2] + h / 2]]
            else:
                r = dims
                wx, wy = x + c * pos[0] - s * pos[1], y + s * pos[0] + c * pos[1]
                bodies.append(self._sphere(r, [wx, wy, z + pos[2]], rgba))
                pts += [[wx - r, wy - r, z + pos[2] - r], [wx + r, wy + r, z + pos[2] + r]]
        pts = np.asarray(pts)
        return self._add(name, bodies, [pts.min(0), pts.max(0)])

    def _chair(self, x, y, yaw, z):
        wood = [0.45, 0.28, 0.15, 1]
        seat = [0.6, 0.15, 0.12, 1]
        parts = [
            ("box", [0.22, 0.22, 0.03], [0, 0, 0.45], seat),
            ("box", [0.22, 0.025, 0.22], [0, -0.2, 0.7], seat),
        ]
        for lx in (-0.19, 0.19):
            for ly in (-0.19, 0.19):
                parts.append(("box", [0.02, 0.02, 0.21], [lx, ly, 0.21], wood))
        return self._parts("chair", x, y, yaw, z, parts)

    def _tv(self, x, y, yaw, z):
        black = [0.05, 0.05, 0.06, 1]
        screen = [0.1, 0.15, 0.3, 1]
        parts = [
            ("box", [0.15, 0.12, 0.02], [0, 0, 0.02], black),
            ("box", [0.03, 0.03, 0.2], [0, 0, 0.22], black),
            ("box", [0.45, 0.03, 0.28], [0, 0, 0.68], black),
            ("box", [0.42, 0.005, 0.25], [0, 0.032, 0.68], screen),
        ]
        return self._parts("tv", x, y, yaw, z, parts)

    def _bottle(self, x, y, yaw, z):
        green = [0.1, 0.45, 0.2, 1]
        return self._parts(
            "bottle",
            x,
            y,
            yaw,
            z,
            [("cyl", (0.04, 0.2), [0, 0, 0.1], green), ("cyl", (0.015, 0.08), [0, 0, 0.24], green)],
        )

    def _couch(self, x, y, yaw, z):
        fabric = [0.25, 0.3, 0.55, 1]
        parts = [
            ("box", [0.9, 0.4, 0.2], [0, 0, 0.2], fabric),
            ("box", [0.9, 0.1, 0.25], [0, -0.35, 0.6], fabric),
            ("box", [0.1, 0.4, 0.15], [-0.85, 0, 0.5], fabric),
            ("box", [0.1, 0.4, 0.15], [0.85, 0, 0.5], fabric),
        ]
        return self._parts("couch", x, y, yaw, z, parts)

    def _potted_plant(self, x, y, yaw, z):
        return self._parts(
            "potted plant",
            x,
            y,
            yaw,
            z,
            [
                ("cyl", (0.15, 0.3), [0, 0, 0.15], [0.6, 0.3, 0.2, 1]),
                ("sphere", 0.25, [0, 0, 0.5], [0.15, 0.55, 0.15, 1]),
                ("sphere", 0.15, [0.08, 0.05, 0.72], [0.2, 0.6, 0.2, 1]),
            ],
        )

    def _book(self, x, y, yaw, z):
        return self._parts(
            "book",
            x,
            y,
            yaw,
            z,
            [
                ("box", [0.12, 0.09, 0.025], [0, 0, 0.025], [0.7, 0.1, 0.1, 1]),
                ("box", [0.115, 0.085, 0.005], [0, 0, 0.052], [0.95, 0.95, 0.9, 1]),
            ],
        )

    def _keyboard(self, x, y, yaw, z):
        return self._parts(
            "keyboard",
            x,
            y,
            yaw,
            z,
            [
                ("box", [0.22, 0.075, 0.012], [0, 0, 0.012], [0.12, 0.12, 0.13, 1]),
                ("box", [0.2, 0.06, 0.004], [0, 0, 0.028], [0.35, 0.35, 0.37, 1]),
            ],
        )

    def long_table(self, x, y, length: float, width: float, height: float = 0.75) -> SceneObject:
        """A kitchen table along x: a top and four legs ("dining table")."""
        wood = [0.62, 0.45, 0.3, 1]
        hl, hw, top = length / 2, width / 2, 0.02
        parts = [("box", [hl, hw, top], [0, 0, height - top], wood)]
        for lx in (-hl + 0.05, hl - 0.05):
            for ly in (-hw + 0.05, hw - 0.05):
                parts.append(
                    (
                        "box",
                        [0.03, 0.03, (height - 2 * top) / 2],
                        [lx, ly, (height - 2 * top) / 2],
                        wood,
                    )
                )
        return self._parts("dining table", x, y, 0.0, 0.0, parts)

    def counter(self, x, y, length: float, depth: float, height: float) -> None:
        """A kitchen counter against a wall: furniture of no COCO class, so not ground truth."""
        self._box([length / 2, depth / 2, height / 2], [x, y, height / 2], [0.78, 0.78, 0.74, 1])


OBJECT_CLASSES = (
    "chair",
    "tv",
    "dining table",
    "cup",
    "teddy bear",
    "sports ball",
    "bottle",
    "couch",
    "potted plant",
    "book",
)
