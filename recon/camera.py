"""Calibrated pinhole cameras (OpenCV convention) and the paper's ring studio.

A camera maps world points to camera coordinates by ``x_cam = R @ x_world + t`` (metres),
OpenCV's axes (x right, y down, z forward), then through the distortion (k1 k2 p1 p2 k3,
OpenCV order) and the full K, skew K[0, 1] included, to pixels.

``Camera.project_xyz`` is the one implementation of that model in the code: ``project``, the
hull's voxel tables (recon/hull.py) and the studio renderer all call it. It is plain
element-wise numpy, so a point's pixel is bitwise independent of the batch it is projected in.
It agrees with ``cv2.projectPoints`` (which ignores the skew) to ~1e-9 px for a skew-free K.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name : str
    K : (3, 3) intrinsics
    dist : (5,) distortion k1 k2 p1 p2 k3
    R : (3, 3) world-to-camera rotation
    t : (3,) world-to-camera translation (metres)
    width, height : int image size in pixels
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        dist = np.zeros(5) if self.dist is None else np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size < 5:
            dist = np.concatenate([dist, np.zeros(5 - dist.size)])
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError(f"camera {self.name!r}: K, R and t must be finite")
        if not np.all(np.isfinite(dist)):
            raise ValueError(f"camera {self.name!r}: distortion must be finite, got {dist}")
        _check_intrinsics(self.name, K)
        err = np.abs(R @ R.T - np.eye(3)).max()
        if err > 1e-5 or np.linalg.det(R) < 0:
            raise ValueError(
                f"camera {self.name!r}: R is not a rotation (|R R^T - I| = {err:.2e}, "
                f"det = {np.linalg.det(R):.3f})"
            )
        width, height = _pixels(self.name, "width", self.width), _pixels(self.name, "height",
                                                                          self.height)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dist", dist[:5])
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", height)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.width, self.height

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, C = -R^T t."""
        return -self.R.T @ self.t

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) camera coordinates."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project_xyz(
        self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project world coordinates given as three arrays (any, equal shapes) to pixels.

        The pinhole model with OpenCV's distortion (k1 k2 p1 p2 k3) and the full K:
        ``u = K00 x_d + K01 y_d + K02``, ``v = K11 y_d + K12`` with (x_d, y_d) the distorted
        normalized coordinates. Element-wise only (no BLAS): each point's result is bitwise
        independent of the batch it comes in, which the hull's chunked tables rely on. With
        K01 = 0 the skew term adds exactly 0, so skew-free cameras give the floats they gave
        before the skew was applied.

        Returns
        -------
        u, v : pixel coordinates (x right, y down; pixel centres at integers).
        z : depth in the camera frame; where z <= 0 the point lies behind the camera and its
            (u, v) is meaningless (z = 0 is guarded as OpenCV does: 1/z taken as 1).
        """
        R, t, K = self.R, self.t, self.K
        xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
        yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
        zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            iz = np.where(zc != 0, 1.0 / zc, 1.0)  # OpenCV's guard
            xn = xc * iz
            yn = yc * iz
            k1, k2, p1, p2, k3 = self.dist
            if k1 or k2 or p1 or p2 or k3:
                r2 = xn * xn + yn * yn
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xy2 = 2.0 * xn * yn
                xd = xn * radial + p1 * xy2 + p2 * (r2 + 2.0 * xn * xn)
                yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + p2 * xy2
                xn, yn = xd, yd
            u = K[0, 0] * xn + K[0, 1] * yn + K[0, 2]
            v = K[1, 1] * yn + K[1, 2]
        return u, v, zc

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to pixels, distortion and skew included (``project_xyz``).

        Parameters
        ----------
        points : (N, 3) world points.

        Returns
        -------
        uv : (N, 2) pixel coordinates (x right, y down; pixel centres at integers).
        depth : (N,) z in the camera frame; points with depth <= 0 lie behind the camera
            and their uv is meaningless.
        """
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        u, v, z = self.project_xyz(P[:, 0], P[:, 1], P[:, 2])
        return np.column_stack([u, v]), z

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit viewing-ray directions in world coordinates.

        The inverse of ``project``: each ray starts at ``center``. The skew is taken out of u
        first (``cv2.undistortPoints`` ignores K[0, 1]; with K01 = 0 u is left exactly as it
        is), then the distortion is removed (cv2.undistortPoints).
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        K = self.K
        y_d = (uv[:, 1] - K[1, 2]) / K[1, 1]
        skew_free = np.column_stack([uv[:, 0] - K[0, 1] * y_d, uv[:, 1]])
        norm = cv2.undistortPoints(skew_free.reshape(-1, 1, 2), K, self.dist).reshape(-1, 2)
        d_cam = np.column_stack([norm, np.ones(len(norm))])
        d = d_cam @ self.R  # R^T d for each row
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def projection_matrix(self) -> np.ndarray:
        """(3, 4) P = K [R | t]: ``project`` of a distortion-free camera, skew included."""
        return self.K @ np.column_stack([self.R, self.t])


def _check_intrinsics(name: str, K: np.ndarray) -> None:
    """K must be a pinhole's: upper-triangular, fx, fy > 0 and K[2, 2] = 1 (to rounding; a
    singular or scaled K would silently drop the camera from the carving, issue 13)."""
    scale = max(abs(K[0, 0]), abs(K[1, 1]), 1.0)
    lower = np.abs(K[[1, 2, 2], [0, 0, 1]]).max()
    if lower > 1e-9 * scale:
        raise ValueError(f"camera {name!r}: K is not upper-triangular (K[1,0], K[2,0], "
                         f"K[2,1] = {K[1, 0]:g}, {K[2, 0]:g}, {K[2, 1]:g})")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"camera {name!r}: K needs focal lengths fx, fy > 0, got "
                         f"{K[0, 0]:g}, {K[1, 1]:g}")
    if abs(K[2, 2] - 1.0) > 1e-9:
        raise ValueError(f"camera {name!r}: K[2,2] must be 1, got {K[2, 2]:g}")


def _pixels(name: str, key: str, value) -> int:
    """A positive whole number of pixels (a bool, NaN, Infinity or 2.5 is refused)."""
    try:
        ok = not isinstance(value, bool) and float(value) == int(value) and int(value) > 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"camera {name!r}: image {key} must be a positive whole number of "
                         f"pixels, got {value!r}")
    return int(value)


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """World-to-camera rotation of a camera at ``center`` looking at ``target``, image y down."""
    center, target, up = (np.asarray(v, dtype=np.float64) for v in (center, target, up))
    f = target - center
    f /= np.linalg.norm(f)
    x = np.cross(f, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    return np.vstack([x, y, f])


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(3, 3) K of an ideal pinhole with horizontal field of view ``hfov_deg``, square pixels."""
    fx = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1.0]])


def ring_rig(
    n: int = 8,
    radius: float = 4.0,
    height: float = 2.0,
    size: tuple[int, int] = (1024, 768),
    hfov_deg: float = 50.0,
    target: tuple[float, float, float] = (0.0, 0.0, 0.9),
    start_deg: float = 0.0,
) -> list[Camera]:
    """The paper's studio: ``n`` cameras on a horizontal ring, all looking at ``target``.

    Parameters
    ----------
    n : number of cameras (8 in the paper)
    radius : ring radius in metres around the vertical axis through ``target``
    height : camera height above the floor (metres)
    size : image (width, height); 1024x768 in the paper
    hfov_deg : horizontal field of view
    target : the point every camera looks at (the capture volume's centre)
    start_deg : azimuth of the first camera
    """
    w, h = size
    K = intrinsics(w, h, hfov_deg)
    cams = []
    for i in range(n):
        a = np.radians(start_deg + 360.0 * i / n)
        c = np.array([target[0] + radius * np.cos(a), target[1] + radius * np.sin(a), height])
        R = look_at(c, np.asarray(target, dtype=np.float64))
        cams.append(Camera(f"cam{i}", K, np.zeros(5), R, -R @ c, w, h))
    return cams
