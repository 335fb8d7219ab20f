"""Step 4's local refinement of the estimate against the frame's hull (issue 11 §5).

The particles of a model sample its latent space coarsely: a few hundred points, spread by
Eq. 2's diffusion. Step 4's estimate, their likelihood-weighted mean latent, is therefore off
the best latent point by about one diffusion step even when the model can express the pose.
``refine_latent`` moves the estimate, and only the estimate (the particles and their weights,
hence the filter's next frame, are untouched), to the maximum a posteriori point of

    J(x) = log c(x) - 1/2 (x - xbar)^T S^-1 (x - xbar),

Eq. 1's log likelihood of the frame times a Gaussian approximation of the particles'
posterior: mean xbar, covariance S = the particles' weighted covariance + sigma^2 I (sigma:
the model's Eq. 2 diffusion, so that S stays positive when the weights sit on one particle),
scaled by ``prior``. A few L-BFGS steps on the d latent coordinates find it (d = 6: the cost
is a handful of kernel solves against the model's N training latents per frame).

Decisions
---------
- The Gaussian prior keeps the refinement local: without it the maximum of Eq. 1 alone can
  lie on another part of the cycle that explains the hull almost as well (a left-right swap of
  the legs), which the particles' history has ruled out.
- A refinement that does not raise J, or leaves finite numbers, keeps xbar.
"""

from __future__ import annotations

import numpy as np
import torch

from hulltrack.tracker.likelihood import ModelLikelihood

__all__ = ["refine_latent"]


def refine_latent(obs: ModelLikelihood, xs: np.ndarray, W: np.ndarray, xbar: np.ndarray,
                  f: np.ndarray, sigma: float, steps: int, w_v: float, w_o: float,
                  prior: float = 1.0) -> np.ndarray:
    """The MAP latent of Eq. 1 x the particles' Gaussian, from ``xbar`` (module docstring).

    Parameters
    ----------
    obs : the model's ``ModelLikelihood`` (fused predictor; otherwise ``xbar`` is returned).
    xs, W : (P, d) the model's particles and their normalized weights (finite rows only).
    xbar : (d,) step 4's weighted mean latent.
    f : (F,) the frame's feature, normalized units (the same array the weights used).
    sigma : the model's Eq. 2 diffusion standard deviation.
    steps : L-BFGS iterations (0: no refinement).
    w_v, w_o : Eq. 1's weights.
    prior : the Gaussian's precision multiplier (1: the particles' own spread).

    Returns
    -------
    (d,) float64 refined latent (``xbar`` when nothing better is found).
    """
    xbar = np.asarray(xbar, dtype=np.float64)
    if steps <= 0 or not obs.fused or np.ndim(f) != 1 or len(xs) == 0:
        return xbar
    d = len(xbar)
    diff = np.asarray(xs, dtype=np.float64) - xbar
    S = (np.asarray(W, dtype=np.float64)[:, None] * diff).T @ diff + sigma ** 2 * np.eye(d)
    prec = torch.as_tensor(prior * np.linalg.inv(S), dtype=obs.dtype, device=obs.device)
    x0 = torch.as_tensor(xbar[None], dtype=obs.dtype, device=obs.device)

    def objective(x: torch.Tensor) -> torch.Tensor:
        dx = x - x0
        return -(obs.log_c_differentiable(x, f, w_v, w_o)[0]
                 - 0.5 * (dx @ prec @ dx.T)[0, 0])

    with torch.enable_grad():
        x = x0.clone().requires_grad_(True)
        opt = torch.optim.LBFGS([x], lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = objective(x)
            loss.backward()
            return loss

        start = float(objective(x0).detach())
        opt.step(closure)
        end = float(objective(x).detach())
    out = x.detach().double().cpu().numpy()[0]
    if not (np.isfinite(end) and end < start and np.all(np.isfinite(out))):
        return xbar
    return out
