"""What the filter needs from motion/: the structural types of a bank, its models and their
predictors (``motion.bank.ModelBank``, ``motion.gpdm.GPDM`` satisfy them; the tests' fakes too).

The tracker imports these Protocols, never motion's classes, so that the state-space model
(``tracker.state_space``) works on anything shaped like a bank.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch

__all__ = ["ActionModelLike", "BankLike", "GPDMLike", "Predictor"]


class Predictor(Protocol):
    """The batched predictions of one GPDM (``GPDM.predictor(dtype)``): torch (P, d) latent
    points in, tensors of the predictor's dtype out."""

    def dynamics_mean(self, x: torch.Tensor) -> torch.Tensor: ...  # (P, d) f_D
    def variance(self, x: torch.Tensor) -> torch.Tensor: ...  # (P,) sigma^2 of Eq. 1, in [0, 1]
    def feature_mean(self, x: torch.Tensor) -> torch.Tensor: ...  # (P, F) f_O^V
    def pose_mean(self, x: torch.Tensor) -> torch.Tensor: ...  # (P, 51) f_O^P


class GPDMLike(Protocol):
    X: Any  # (N, d) training latents

    def predictor(self, dtype: torch.dtype = torch.float32) -> Predictor: ...
    def latent_spread(self) -> Any: ...
    def dynamics_noise(self) -> Any: ...


class ActionModelLike(Protocol):
    name: str
    gpdm: GPDMLike
    sample_action: np.ndarray  # (N,) str
    portal_target_model: np.ndarray  # (N,) int, -1 none
    portal_target_latent: np.ndarray  # (N, d)


class BankLike(Protocol):
    kind: str
    actions: list[str]
    models: Sequence[ActionModelLike]
    raw_feature_dim: int  # a frame's features before ``normalize`` (which may add values)

    def normalize(self, features_raw: np.ndarray) -> np.ndarray: ...
