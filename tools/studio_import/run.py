"""``import_recording``: videos (or image folders), backgrounds and a calibration -> capture.

The steps, each logged (``logging.getLogger(__name__)``): read the calibration in any of
``calibration_formats.FORMATS`` (image sizes from the videos), detect or check its units and
up axis and move the rig to metres, z up (``frame``); count the frames that decode on every
camera and keep the range all of them have; make each background plate (per-pixel median);
write the frames into a ``CaptureWriter``; carve a few sample frames coarsely to find the
volume (``volume``) and run the sanity checks (``sanity``); and store the result, with what
was detected, in capture.json (``"volume"``, ``"import"``).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hulltrack.recon.hull import Carver, Grid
from hulltrack.recon.silhouette import extract_silhouette
from hulltrack.tools.io.calibration_formats import FORMAT_UNITS, load_cameras
from hulltrack.tools.io.capture import CaptureWriter
from hulltrack.tools.studio_import.board import Board, board_check
from hulltrack.tools.studio_import.frame import (
    PLAUSIBLE_M,
    UNITS,
    detect_units,
    detect_up,
    rig_centre,
    studio_distance,
    to_world,
    up_rotation,
)
from hulltrack.tools.studio_import.sanity import (
    check_cameras_above_floor,
    check_hulls,
    check_volume_seen,
)
from hulltrack.tools.studio_import.sources import FrameSource, background_plate
from hulltrack.tools.studio_import.volume import (
    seen_fraction,
    silhouette_centre,
    subject_volume,
)

__all__ = ["ImportReport", "import_recording"]

log = logging.getLogger(__name__)

CODECS = {"avi": ".avi", "mp4": ".mp4", "png": None}
SAMPLE_VOXEL = 0.03  # m: the sample frames' coarse carving, for the volume and the checks


@dataclass
class ImportReport:
    """What ``import_recording`` found and wrote (also capture.json's "import" entry)."""

    out: str
    format: str
    cameras: list[str]
    units: str
    units_detected: str
    studio_distance_m: float
    up: str
    up_detected: str
    fps: float
    frames: tuple[int, int]
    decodable: dict[str, int]
    volume: tuple
    volume_from: str
    checks: list[dict] = field(default_factory=list)
    scale: float = 1.0

    @property
    def ok(self) -> bool:
        """Whether every sanity check passed."""
        return all(c["ok"] for c in self.checks)

    def to_dict(self) -> dict:
        return asdict(self)


def _units(cams, units: str | None, fmt: str) -> tuple[str, str, float]:
    """(units used, units detected, studio distance in metres of the units used)."""
    detected, _ = detect_units(cams)
    raw = studio_distance(cams)
    if units is None:
        units = detected
        hint = FORMAT_UNITS.get(fmt)
        if hint is not None and hint != detected:
            log.warning("the calibration's camera distances (median %.4g) look like %s, but "
                        "%s files are usually in %s: give --units", raw, detected, fmt, hint)
        log.info("units: %s (detected from the cameras' median distance %.4g)", units, raw)
    elif units not in UNITS:
        raise ValueError(f"--units must be one of {list(UNITS)}, got {units!r}")
    d = raw * UNITS[units]
    lo, hi = PLAUSIBLE_M
    if not lo <= d <= hi:
        log.warning("with --units %s the cameras stand %.3g m from the studio's centre, which "
                    "is implausible (%g-%g m); the distances suggest --units %s",
                    units, d, lo, hi, detected)
    return units, detected, d


def _sample_indices(start: int, stop: int, k: int) -> list[int]:
    return sorted(set(np.linspace(start, stop - 1, min(k, stop - start)).round().astype(int)
                      .tolist()))


def import_recording(calibration: Sequence[str | Path], videos: Mapping[str, str | Path],
                     out: str | Path, backgrounds: Mapping[str, str | Path] | None = None,
                     units: str | None = None, up: str | None = None,
                     volume: tuple | None = None, fmt: str | None = None,
                     frames: slice | None = None, fps: float | None = None,
                     codec: str = "avi", subject: str = "subject", samples: int = 5,
                     overwrite: bool = False, scale: float = 1.0,
                     checkerboards: Mapping[str, str | Path] | None = None,
                     board: Board | None = None) -> ImportReport:
    """A studio recording as a capture directory (issue 12 §1); returns the import report.

    Parameters
    ----------
    calibration : the calibration file(s), in any of ``calibration_formats.FORMATS``
    videos : {camera: video file or image folder}; the camera names must be the
        calibration's (an OpenCV file per camera is named by its stem, or its folder)
    out : the capture directory to write
    backgrounds : {camera: background video, image folder or image}, every camera or none;
        each becomes the per-pixel median plate
    units : "mm", "cm" or "m"; None detects them (a warning when implausible either way)
    up : "+z", "-z", "+y" or "-y", the calibration's up axis; None detects it
    volume : ((xmin, ymin, zmin), (xmax, ymax, zmax)) in metres in the project's world;
        None finds it from the silhouettes and the cameras' common view
    frames : the range of frames to import (of those that decode on every camera)
    fps : the frame rate (default: the first video's)
    codec : "avi" (lossless FFV1), "mp4" (mp4v) or "png" (one image per frame)
    samples : frames carved coarsely for the volume and the sanity checks
    scale : an extra factor on the calibration's lengths (e.g. 0.767 for a calibration made
        with 150 mm squares on a 115 mm board)
    checkerboards, board : {camera: video or image of the calibration board on the floor}
        and the board (``board.parse_board``): checks the calibration's scale against it
    """
    out = Path(out)
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {list(CODECS)}, got {codec!r}")
    if not videos:
        raise ValueError("give at least one --video CAM=FILE")
    sources = {n: FrameSource(p, n) for n, p in videos.items()}
    sizes = {n: s.size() for n, s in sources.items()}
    raw, fmt = load_cameras(list(calibration), fmt, 1.0, sizes, names=list(sources))
    for c in raw:
        if c.size != sizes[c.name]:
            raise ValueError(f"camera {c.name!r}: the calibration says {c.width}x{c.height}, "
                             f"its video {videos[c.name]} is {sizes[c.name][0]}x"
                             f"{sizes[c.name][1]}")
    units, units_detected, distance = _units(raw, units, fmt)
    up_detected = detect_up(raw)
    if up is None:
        up = up_detected
        log.info("up axis: %s (detected from the cameras' mean up vector)", up)
    else:
        up_rotation(up)
        if up != up_detected:
            log.warning("--up %s, but the cameras' mean up vector says %s", up, up_detected)
    if not scale > 0:
        raise ValueError(f"--scale must be > 0, got {scale}")
    cams = to_world(raw, UNITS[units] * scale, up)

    decodable = {n: s.count() for n, s in sources.items()}
    n_all = min(decodable.values())
    if len(set(decodable.values())) > 1:
        log.warning("the cameras decode different numbers of frames %s: importing the %d "
                    "all of them have", decodable, n_all)
    start, stop, _ = (frames or slice(None)).indices(n_all)
    if stop <= start:
        raise ValueError(f"no frames to import: the range {start}:{stop} of the {n_all} "
                         "frames every camera decodes is empty")
    if fps is None:
        first = next(s for s in sources.values())
        fps = float(cv2.VideoCapture(str(first.path)).get(cv2.CAP_PROP_FPS)) \
            if first.is_video else 0.0
        if not fps > 0:
            raise ValueError(f"{first.path}: no frame rate in the source; give --fps")
    backgrounds = dict(backgrounds or {})
    unknown = sorted(set(backgrounds) - set(sources))
    if unknown:
        raise ValueError(f"--background for camera(s) {unknown} without a --video")
    if backgrounds and set(backgrounds) != set(sources):
        raise ValueError(f"--background missing for camera(s) "
                         f"{sorted(set(sources) - set(backgrounds))}: give one for every "
                         "camera or none")
    plates = {n: background_plate(p, n) for n, p in backgrounds.items()}
    for n, plate in plates.items():
        if (plate.shape[1], plate.shape[0]) != sizes[n]:
            raise ValueError(f"{backgrounds[n]}: the background of camera {n!r} is "
                             f"{plate.shape[1]}x{plate.shape[0]}, its video {sizes[n]}")

    picks = _sample_indices(start, stop, samples)
    sample_images: dict[int, dict] = {i - start: {} for i in picks}
    with CaptureWriter(out, cams, fps, subject=subject, video=CODECS[codec],
                       overwrite=overwrite) as writer:
        for n, src in sources.items():
            for i, rgb in src.frames(start, stop):
                writer.write_image(i - start, n, rgb)
                if i - start in sample_images:
                    sample_images[i - start][n] = rgb
        for n, plate in plates.items():
            writer.write_background(n, plate)
        masks = [{n: extract_silhouette(img[n], plates[n]) for n in img}
                 for img in sample_images.values()] if plates else []
        if volume is not None:
            lo, hi = (tuple(map(float, v)) for v in volume)
            volume_from = "--volume"
        else:
            centre = silhouette_centre(cams, masks)
            volume_from = "the silhouettes' triangulated centre"
            if centre is None:
                centre = rig_centre(cams)
                volume_from = "the cameras' common centre (no silhouettes)"
            lo, hi = subject_volume(cams, centre)
        log.info("volume %s - %s m (from %s)", lo, hi, volume_from)
        checks = [check_cameras_above_floor(cams),
                  check_volume_seen(seen_fraction(cams, lo, hi))]
        if checkerboards:
            if board is None:
                raise ValueError("--checkerboard needs --board (e.g. 8x6x115)")
            views = {n: next(FrameSource(p, n).frames(0, 1))[1]
                     for n, p in checkerboards.items()}
            checks.append(board_check(cams, views, board, units, UNITS[units]))
        if masks:
            grid = Grid.around(np.array(lo), np.array(hi), SAMPLE_VOXEL)
            carver = Carver(cams, grid)
            occ = [carver.carve([m[c.name] for c in cams]) for m in masks]
            checks += check_hulls(occ, list(sample_images))
        for c in checks:
            (log.info if c["ok"] else log.warning)("sanity: %s", c["message"])
        report = ImportReport(str(out), fmt, [c.name for c in cams], units, units_detected,
                              round(distance, 3), up, up_detected, float(fps), (start, stop),
                              decodable, (lo, hi), volume_from, checks, float(scale))
        writer.metadata.update({
            "volume": [list(lo), list(hi)],
            "import": report.to_dict() | {
                "calibration": [str(Path(p).resolve()) for p in calibration],
                "videos": {n: str(Path(p).resolve()) for n, p in videos.items()},
                "backgrounds": {n: str(Path(p).resolve()) for n, p in backgrounds.items()}}})
    log.info("wrote capture %s: %d frames of %d cameras at %g fps", out, stop - start,
             len(cams), fps)
    return report
