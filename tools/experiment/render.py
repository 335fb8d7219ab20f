"""The experiment's captures: a motion rendered by the synthetic studio, cached by its spec.

A capture folder is reused when its ``capture.json`` exists and the spec written beside it
(``<capture>.spec.json``: the clips, their offsets, the image size, the cameras and the seed)
equals the one asked for; the pipeline's own caches then reuse its hulls and features.
"""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

from hulltrack.motion.skeleton import Motion
from hulltrack.recon.camera import ring_rig
from hulltrack.tools.experiment.sets import Clip, Settings, Studio
from hulltrack.tools.io.jsonio import JSONFileError, read_json, to_jsonable, write_json
from hulltrack.tools.studio.synth import synthesize_capture

__all__ = ["capture_seed", "clip_spec", "render", "sequence_spec"]


def capture_seed(name: str, base: int) -> int:
    """The studio's noise seed of a capture folder: its name's CRC mixed with the run's seed."""
    return (zlib.crc32(name.encode()) + 7919 * base) % (2 ** 31)


def clip_spec(clip: Clip) -> dict[str, Any]:
    """The render spec of a training clip."""
    return {"clips": [clip.spec()], "offsets": [0]}


def sequence_spec(clips: tuple[Clip, ...], built: dict) -> dict[str, Any]:
    """The render spec of a test sequence (``built``: ``MotionSource.sequence``'s info)."""
    return {"clips": [c.spec() for c in clips], "offsets": built["offsets"],
            "transition_frames": built["transition_frames"]}


def render(motion: Motion, path: Path, spec: dict, settings: Settings, studio: Studio,
           progress: bool = True) -> Path:
    """Synthesize ``motion`` into ``path`` unless a capture of the same spec is there.

    Returns ``path``. The spec gets the image size, the camera count and the seed added; the
    seed is ``capture_seed(path.name, settings.seed)``, so a capture does not depend on the
    order in which the sets are run.
    """
    path = Path(path)
    spec = to_jsonable(dict(spec, size=list(settings.size), cameras=studio.cameras,
                            seed=capture_seed(path.name, settings.seed)))
    side = path.with_name(path.name + ".spec.json")
    if (path / "capture.json").exists() and side.exists():
        try:
            if read_json(side, "capture spec") == spec:
                return path
        except JSONFileError:
            pass  # a damaged spec: render again
    synthesize_capture(motion, path, cameras=ring_rig(studio.cameras, size=tuple(settings.size)),
                       size=tuple(settings.size), fps=studio.fps, seed=spec["seed"],
                       placement=studio.placement, progress=progress, overwrite=path.exists())
    write_json(side, spec, indent=1)
    return path
