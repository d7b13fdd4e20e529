"""Lens distortion from CameraInfo, removed at the I/O edge with OpenCV.

The core works in an ideal pinhole camera (p = K [R|t] P). A camera whose CameraInfo gives
plumb_bob, rational_polynomial or equidistant (fisheye) coefficients records images in which
a box near the edge is up to tens of pixels away from where the pinhole model puts it (0.2-0.3
m at 3 m). So before the lift: detection boxes (sampled along their outline, then their
bounding box) and masks are moved into the undistorted image with the same K, and so is a
depth image registered to the distorted colour image. Depth that objtrack registers itself
(core DepthRegistration) is already in the pinhole image.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from objtrack_cli.core.types import Detection

STANDARD = ("plumb_bob", "rational_polynomial")  # OpenCV's model, 5 or 8 coefficients
FISHEYE = ("equidistant", "fisheye")  # cv2.fisheye, 4 coefficients
SAMPLES_PER_EDGE = 5  # points along each side of a box; distortion bends straight edges
_CONVERGED = (3, 50, 1e-9)  # cv2.TERM_CRITERIA_COUNT | EPS: 50 iterations or 1e-9 (normalised)


def distortion_of(model: str, D: np.ndarray) -> tuple[str, np.ndarray] | None:
    """(model, coefficients) when they distort, None when D is empty or zero. Raises
    ValueError for a model or a coefficient count OpenCV cannot take (said, not guessed)."""
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    if not D.size or not np.any(D):
        return None
    if not np.isfinite(D).all():
        raise ValueError(f"distortion coefficients are not finite ({D.tolist()})")
    if model in STANDARD and D.size in (4, 5, 8, 12, 14):
        return "standard", D
    if model in FISHEYE and D.size >= 4:
        return "fisheye", D[:4]
    raise ValueError(f"distortion model {model or '(none)'!r} with {D.size} coefficients")


def _outline(x1: float, y1: float, x2: float, y2: float, n: int) -> np.ndarray:
    """(4 n, 2) points along a rectangle's sides: top, bottom, left, right, n on each (corners
    included): distortion bends straight edges, so a box is followed along them."""
    s = np.linspace(0.0, 1.0, n)
    xs, ys = x1 + s * (x2 - x1), y1 + s * (y2 - y1)
    return np.concatenate(
        [
            np.stack([xs, np.full_like(xs, y1)], 1),
            np.stack([xs, np.full_like(xs, y2)], 1),
            np.stack([np.full_like(ys, x1), ys], 1),
            np.stack([np.full_like(ys, x2), ys], 1),
        ]
    )


@dataclass
class Undistortion:
    """Moves pixels of the distorted image to the pinhole image with the same K."""

    K: np.ndarray
    D: np.ndarray
    kind: str  # standard | fisheye
    width: int
    height: int
    _maps: tuple | None = None

    def points(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels to (N, 2) pinhole pixels."""
        import cv2  # here, not at the top: `info` reads the model without OpenCV

        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2)
        if self.kind == "fisheye":
            out = cv2.fisheye.undistortPoints(pts, self.K, self.D, P=self.K)
        else:
            # More iterations than undistortPoints' 5: strong wide-angle lenses (Azure
            # Kinect's rational model) are 2 px off at the corners after 5.
            if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
                out = cv2.undistortPointsIter(pts, self.K, self.D, None, self.K, _CONVERGED)
            else:  # OpenCV 5 takes the criteria in undistortPoints itself
                out = cv2.undistortPoints(pts, self.K, self.D, P=self.K, criteria=_CONVERGED)
        return out.reshape(-1, 2)

    def box(self, box) -> tuple[float, float, float, float]:
        x1, y1, x2, y2 = (float(v) for v in box)
        p = self.points(_outline(x1, y1, x2, y2, SAMPLES_PER_EDGE))
        if not np.isfinite(p).all():
            return (x1, y1, x2, y2)
        return (
            float(p[:, 0].min()),
            float(p[:, 1].min()),
            float(p[:, 0].max()),
            float(p[:, 1].max()),
        )

    def detections(self, dets: list[Detection]) -> list[Detection]:
        out = []
        for d in dets:
            mask = d.mask
            if mask is not None and mask.shape == (self.height, self.width):
                mask = self.image(mask.astype(np.uint8), nearest=True).astype(bool)
            out.append(replace(d, box=self.box(d.box), mask=mask))
        return out

    def image(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        """An image of the distorted camera as the pinhole camera sees it (depth: nearest
        neighbour, NaN where nothing maps)."""
        import cv2

        if self._maps is None:
            size = (self.width, self.height)
            if self.kind == "fisheye":
                self._maps = cv2.fisheye.initUndistortRectifyMap(
                    self.K, self.D, np.eye(3), self.K, size, cv2.CV_32FC1
                )
            else:
                self._maps = cv2.initUndistortRectifyMap(
                    self.K, self.D, None, self.K, size, cv2.CV_32FC1
                )
        border = np.nan if img.dtype.kind == "f" else 0
        return cv2.remap(
            img,
            *self._maps,
            cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )


ROUND_TRIP_PX = 1.0  # how far a border pixel may land after undistorting and distorting back
# How far undistortion may move the border of a standard (not fisheye) lens, as a share of its
# distance from the principal point: strong real lenses stay within 0.85-1.25 (TUM's Kinect
# 0.94-0.98, Azure Kinect's wide-angle rational model 0.87-0.97, barrel k1 -0.3 1.08-1.25).
BORDER_MOVE = (0.5, 4.0)


def implausible(und: Undistortion) -> str | None:
    """Why the coefficients cannot be the camera's lens, or None.

    Coefficients from a broken driver or a hand-edited CameraInfo (1e10, say) would move every
    box to the image centre or off the image without a word. A real lens model is invertible
    over its own image (a pixel undistorted and distorted again comes back where it was), and
    a standard one moves the border by a fraction of its distance from the centre. The border
    and the diagonals of the image are checked, where distortion is largest. A fisheye that
    sees past 90 degrees has no pinhole image there, so only its pull inwards is checked."""
    import cv2

    w, h = und.width, und.height
    s = np.linspace(0.0, 1.0, 9)
    diagonal = np.stack([s * (w - 1), s * (h - 1)], 1)
    xy = np.concatenate([_outline(0.0, 0.0, w - 1.0, h - 1.0, len(s)), diagonal])
    K = und.K
    with np.errstate(all="ignore"):
        flat = und.points(xy)
        if not np.isfinite(flat).all():
            return "they undistort the image border to no pixel"
        if np.ptp(flat, axis=0).max() < 1.0:  # OpenCV's fisheye marks failure as (-1e6, -1e6)
            return "they undistort the whole image border to one pixel"
        centre = K[:2, 2]
        far = np.linalg.norm(xy - centre, axis=1)
        edge = far > 0.25 * max(w, h)  # near the centre a ratio says little
        ratio = np.linalg.norm(flat - centre, axis=1)[edge] / far[edge]
        # A fisheye's pinhole image grows without bound towards 90 degrees off axis: only
        # a border pulled in towards the centre is wrong there.
        top = BORDER_MOVE[1] if und.kind != "fisheye" else np.inf
        if ratio.size and (ratio.min() < BORDER_MOVE[0] or ratio.max() > top):
            return (
                f"they move the border of the {w}x{h} image to {ratio.min():.3g}-"
                f"{ratio.max():.3g} times its distance from the principal point"
            )
        if und.kind == "fisheye":
            return None
        rays = np.stack([(flat[:, 0] - K[0, 2]) / K[0, 0], (flat[:, 1] - K[1, 2]) / K[1, 1]], 1)
        obj = np.concatenate([rays, np.ones((len(rays), 1))], 1)
        back, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, und.D)
        back = back.reshape(-1, 2)
        err = float(np.max(np.abs(back - xy))) if np.isfinite(back).all() else np.inf
    if err > ROUND_TRIP_PX:
        return (
            f"they are not invertible over the {w}x{h} image (a border pixel comes back "
            f"{err:.3g} px away after undistorting)"
        )
    return None
