"""The reconstruction settings (``ReconSettings``): what keys the hull cache and a bank.

Kept apart from the stages so that the command line can offer their choices without
importing the stages.
"""

from __future__ import annotations

from dataclasses import dataclass

from hulltrack.tools.io.errors import UserError

__all__ = ["BACKENDS", "DEFAULT_RECON", "ReconSettings"]

BACKENDS = ("fast", "open3d")


@dataclass(frozen=True)
class ReconSettings:
    """Settings of the reconstruction stage; they key its cache.

    Attributes
    ----------
    voxel : voxel edge in metres (15 mm default)
    backend : "fast" (centre-projection hull) or "open3d" (Open3D's carve_silhouette)
    tolerance : a voxel survives when at most this many views see it as background
    volume : ((xmin, ymin, zmin), (xmax, ymax, zmax)) or None for the capture's own / default
    use_color : the colour cue of the silhouette extractor
    """

    voxel: float = 0.015
    backend: str = "fast"
    tolerance: int = 0
    volume: tuple | None = None
    use_color: bool = False

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise UserError(f"unknown reconstruction backend {self.backend!r}; one of {BACKENDS}")
        if self.backend == "open3d" and self.tolerance:
            # Open3D's carve_silhouette keeps a voxel only where every view agrees
            raise UserError("the open3d backend has no tolerance: use --backend fast for "
                             f"--tolerance {self.tolerance}")
        if self.tolerance < 0 or not self.voxel > 0:
            raise UserError(f"reconstruction needs a voxel > 0 and a tolerance >= 0, got "
                             f"voxel {self.voxel}, tolerance {self.tolerance}")


DEFAULT_RECON = ReconSettings()
