"""The calibration's scale against its own checkerboard (a sanity check of the import).

A board lying on the floor, seen by a calibrated camera: its inner corners
(``cv2.findChessboardCornersSB`` on an upscaled image, for boards a few dozen pixels wide)
back-projected onto the floor plane z = 0 give the square size as the calibration measures
it. Its ratio to the printed size is the calibration's scale error (1 when right): a board
defined with the wrong square size when calibrating scales every length by that ratio.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from hulltrack.recon.camera import Camera

__all__ = ["Board", "board_check", "measured_square", "parse_board"]

Board = tuple[int, int, float]  # inner corners across, down, square size (calibration units)


def parse_board(text: str) -> Board:
    """``"8x6x115"`` (inner corners across x down x square size, in the calibration's units)
    or an OpenCV file with ``CheckerBoardWidth``, ``CheckerBoardHeight`` and
    ``CheckerBoardSquareSize`` (the UU recording's checkerboard.xml)."""
    m = re.fullmatch(r"\s*(\d+)x(\d+)x([0-9.]+)\s*", text)
    if m:
        return int(m[1]), int(m[2]), float(m[3])
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"--board takes COLSxROWSxSQUARE (e.g. 8x6x115) or a board file, "
                         f"got {text!r}")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        vals = [fs.getNode(k).real() for k in ("CheckerBoardWidth", "CheckerBoardHeight",
                                               "CheckerBoardSquareSize")]
    finally:
        fs.release()
    if not all(v > 0 for v in vals):
        raise ValueError(f"{path}: no CheckerBoardWidth / Height / SquareSize")
    return int(vals[0]), int(vals[1]), float(vals[2])


def measured_square(camera: Camera, image_rgb: np.ndarray, board: Board,
                    upscale: int = 2) -> float | None:
    """The square size (metres, world frame) of the board on the floor as ``camera``'s
    calibration measures it; None when the board is not found."""
    cols, rows, _ = board
    gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
    big = cv2.resize(gray, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_CUBIC)
    found, corners = cv2.findChessboardCornersSB(big, (cols, rows))
    if not found:
        return None
    uv = corners.reshape(-1, 2) / upscale
    rays = camera.pixel_rays(uv)
    c = camera.center
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -c[2] / rays[:, 2]
    if not np.all(s > 0):
        return None
    grid = (c + s[:, None] * rays).reshape(rows, cols, 3)
    steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()])
    return float(np.median(steps))


def board_check(cameras: Sequence[Camera], images: Mapping[str, np.ndarray], board: Board,
                units: str, unit_m: float) -> dict:
    """The sanity check: the square size the ``cameras`` (in metres, any ``--scale``
    applied) measure against the printed one (``board[2]`` ``units`` of ``unit_m`` metres)
    on every camera that finds the board."""
    printed = board[2] * unit_m
    by_name = {c.name: c for c in cameras}
    ratios = {}
    for name, img in images.items():
        sq = measured_square(by_name[name], img, board)
        if sq is not None:
            ratios[name] = round(sq / printed, 3)
    if not ratios:
        return {"check": "checkerboard scale", "ok": False, "ratios": {},
                "message": f"the {board[0]}x{board[1]} board was found in no checkerboard view"}
    r = float(np.median(list(ratios.values())))
    ok = abs(r - 1.0) < 0.05
    msg = (f"the calibration measures the board's {board[2]:g} {units} squares as "
           f"{r * board[2]:.0f} {units} ({r:.3f}x; per camera {ratios})")
    if not ok:
        msg += f": its lengths are {r:.2f}x too {'large' if r > 1 else 'small'}; " \
               f"--scale {1 / r:.3f} (times any --scale given) corrects them"
    return {"check": "checkerboard scale", "ok": ok, "ratios": ratios, "message": msg}
