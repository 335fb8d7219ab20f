"""A hull drawn over a camera's image: the check of an import one can look at.

Every occupied voxel centre is projected with the camera's own model
(``Camera.project``, distortion included) and painted, coloured by height, over the image,
half transparent; the joints of a pose can be drawn on top.
"""

from __future__ import annotations

import cv2
import numpy as np

from hulltrack.motion.skeleton import BONES
from hulltrack.recon.camera import Camera

__all__ = ["hull_figure", "overlay_hull"]


def overlay_hull(image_rgb: np.ndarray, camera: Camera, points: np.ndarray,
                 joints: np.ndarray | None = None, alpha: float = 0.55) -> np.ndarray:
    """(H, W, 3) uint8 RGB: ``image_rgb`` with the hull voxels ``points`` (N, 3, world) and
    optionally a skeleton's ``joints`` (17, 3, world) projected into ``camera``."""
    out = image_rgb.copy()
    h, w = out.shape[:2]
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    uv, z = camera.project(pts)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if ok.any():
        zs = pts[ok, 2]
        level = ((zs - zs.min()) / max(np.ptp(zs), 1e-9) * 255).astype(np.uint8)
        colors = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)[:, ::-1]
        layer = out.copy()
        px = uv[ok].round().astype(int)
        layer[px[:, 1], px[:, 0]] = colors
        # each voxel covers a few pixels at studio distances: close the gaps between centres
        mask = np.zeros((h, w), np.uint8)
        mask[px[:, 1], px[:, 0]] = 255
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8)) > 0
        layer = cv2.dilate(layer, np.ones((3, 3), np.uint8))
        out[mask] = ((1 - alpha) * out[mask] + alpha * layer[mask]).astype(np.uint8)
    if joints is not None:
        juv, jz = camera.project(np.asarray(joints, dtype=np.float64))
        for p, c in BONES:
            if jz[p] > 0 and jz[c] > 0:
                cv2.line(out, tuple(juv[p].round().astype(int)), tuple(juv[c].round().astype(int)),
                         (255, 255, 255), 2, cv2.LINE_AA)
    return out


def hull_figure(images: dict[str, np.ndarray], cameras, surface: np.ndarray, body: np.ndarray,
                tile: int = 160) -> np.ndarray:
    """One frame's hull over every view, side by side: each view cropped to a square around
    the hull's projection (``body`` points) and scaled to ``tile`` pixels; the ``surface``
    points are drawn (``overlay_hull``)."""
    tiles = []
    for c in cameras:
        img = overlay_hull(images[c.name], c, surface)
        uv, z = c.project(body)
        uv = uv[z > 0]
        if not len(uv):
            tiles.append(cv2.resize(img, (tile, tile), interpolation=cv2.INTER_AREA))
            continue
        (u0, v0), (u1, v1) = uv.min(0), uv.max(0)
        half = 0.65 * max(u1 - u0, v1 - v0, 8.0)
        cu, cv_ = (u0 + u1) / 2, (v0 + v1) / 2
        a, b = int(max(cu - half, 0)), int(min(cu + half, c.width))
        d, e = int(max(cv_ - half, 0)), int(min(cv_ + half, c.height))
        tiles.append(cv2.resize(img[d:e, a:b], (tile, tile), interpolation=cv2.INTER_AREA))
    return np.hstack(tiles)
