"""``TrackerConfig``: the parameters of the filter and their validation.

The decisions behind the defaults (diffusion scale, pruning threshold, M3's switch test) are
in ``tracker.smc``'s module docstring.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from hulltrack.tracker.resampling import SCHEMES

__all__ = ["DIFFUSION_SCALES", "DTYPES", "TrackerConfig"]

DIFFUSION_SCALES = ("step", "latent_spread", "dynamics_noise")
"""What one unit of Eq. 2's diffusion is in each model's latent space (``tracker.smc``)."""

DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "float64": torch.float64}
"""The predictors' dtypes on the hot path, by name."""


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of the filter (paper defaults where the paper gives one).

    Attributes
    ----------
    n_particles : total number of particles over all models (500 in Sec. 6).
    w_v, w_o : the weights of Eq. 1 (0.5, 0.5 in Sec. 6).
    resampling : a name in ``tracker.resampling.SCHEMES``; "systematic" (default) |
        "stratified" | "multinomial" | "residual".
    diffusion : standard deviation of Eq. 2 in units of each model's diffusion scale.
    diffusion_scale : "step" | "latent_spread" | "dynamics_noise" (``tracker.smc``).
    spread_diffusion : diffusion around the training latents at a spread, same units.
    prune_ratio : step 5, particles with c < prune_ratio * max c are removed (0 disables).
    switch_ratio, switch_window : M3's switch test (``tracker.policies.SwitchTest``).
    dtype : "float32" | "float64", the predictors' dtype on the hot path.
    device : torch device of the predictions.
    num_threads : torch threads during ``track`` (restored after); None leaves torch's
        setting. Default 1: the per-frame operations are small, and on the shared 2-core
        machine two threads oversubscribe the cores (bench/track.py, 6 x 500 particles:
        73 frames/s on one thread, 4-30 on two).
    """

    n_particles: int = 500
    w_v: float = 0.5
    w_o: float = 0.5
    resampling: str = "systematic"
    diffusion: float = 0.5
    diffusion_scale: str = "step"
    spread_diffusion: float = 1.0
    prune_ratio: float = 1e-3
    switch_ratio: float = 1.5
    switch_window: int = 15
    dtype: str = "float32"
    device: str = "cpu"
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        if self.n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {self.n_particles}")
        if self.resampling not in SCHEMES:
            raise ValueError(f"unknown resampling {self.resampling!r}; one of {sorted(SCHEMES)}")
        if self.diffusion_scale not in DIFFUSION_SCALES:
            raise ValueError(f"unknown diffusion_scale {self.diffusion_scale!r}; one of "
                             f"{DIFFUSION_SCALES}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {tuple(DTYPES)}, got {self.dtype!r}")
        for name in ("w_v", "w_o", "diffusion", "spread_diffusion", "prune_ratio"):
            if not (getattr(self, name) >= 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        if self.prune_ratio >= 1:
            raise ValueError(f"prune_ratio must be < 1, got {self.prune_ratio}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {self.num_threads}")
        if not self.switch_ratio > 1 or self.switch_window < 3:
            raise ValueError("switch_ratio must be > 1 and switch_window >= 3")

    @property
    def torch_dtype(self) -> torch.dtype:
        """``dtype`` as a torch dtype."""
        return DTYPES[self.dtype]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrackerConfig:
        """The config of ``to_dict`` (e.g. ``TrackResult.config``); unknown keys are an error."""
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown TrackerConfig keys {sorted(unknown)}")
        return cls(**d)
