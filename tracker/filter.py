"""The multi-model particle filter (Sec. 4.1, 4.3; M5) and the baselines M1-M4 as
configurations of the same machinery.

Condensation over a model bank, NOTES.md "Tracking with multiple models", steps 1-5:

1. *Spread* (frame 0, and whenever every weight vanishes): the particles are split as evenly
   as possible over the allowed models (the remainder to models chosen at random), each put at
   a training latent of its model drawn at random (real and synthesized samples alike) plus
   Gaussian diffusion of ``spread_diffusion`` times the model's diffusion scale.
2. *Resample* in proportion to the previous frame's likelihoods (systematic by default,
   ``tracker.resampling``), *drift* each particle by its model's dynamics mean f_D, *diffuse*
   (Eq. 2), then *move between models* (Sec. 4.3, M4 / M5 only): a particle whose nearest
   training sample (Euclidean, in its model's latent space) has a portal (the bank's
   ``portal_target_model >= 0``) moves to the portal's target model n, at the portal's target
   latent, with probability exp(-s_n^2) / (exp(-s_m^2) + exp(-s_n^2)), s_m^2 its predictive
   variance at its place in m and s_n^2 that of the target latent in n.
3. *Weight* every particle by Eq. 1 (``tracker.likelihood``) on the bank's normalized features.
4. *Score* of a model = sum of its particles' likelihoods (kept as a log); the model with the
   largest score is selected; the pose is f_O^P (``pose_mean``) of the likelihood-weighted mean
   latent of the selected model's particles.
5. *Prune*: particles whose likelihood is below ``prune_ratio`` times the largest likelihood
   of the frame (M3 / M4: of the selected model) are removed (weight 0) and replaced by draws
   from the survivors at the next resampling (so the particle count stays fixed).

Decisions (NOTES.md **decide** points owned here)
------------------------------------------------
- Diffusion scale (Eq. 2). Eq. 2 is a unit Gaussian, but latent spaces have arbitrary scale:
  the standard deviation in model m is ``diffusion * scale_m``, isotropic, where ``scale_m`` is
  by default (``diffusion_scale="step"``) the median distance between consecutive training
  latents of m, i.e. how far one frame of motion moves in that space (robust to clip
  boundaries). ``"latent_spread"`` uses ``gpdm.latent_spread()`` (the per-dimension std of X,
  averaged over dimensions) and ``"dynamics_noise"`` ``gpdm.dynamics_noise()`` (the dynamics
  GP's noise standard deviation sigma_D).
- Threshold of step 5: relative, ``c_i < prune_ratio * max_j c_j`` (default 1e-3), because
  absolute likelihoods depend on the feature normalization; removed particles are re-drawn
  from the survivors (plain resampling of the truncated weights), never spread.
- Portal target: the particle is put exactly at the portal's target latent (the latent point
  in n of the corresponding path pose, see motion/bank.py); diffusion at the next frame moves
  it on. Only M4 / M5 use portals; the candidate test runs on the particles after diffusion.
- Lost track: a frame whose raw feature is non-finite or all zero (occlusion, an empty hull)
  carries no observation: the particles are re-spread, the frame is flagged (``respread``,
  ``observed = False``), every particle gets the uninformative log c = 0 (so the model scores
  are the log particle counts and the next resampling is uniform), and the selected model and
  the pose of the previous frame are held (at frame 0: the model with most particles and its
  mean latent). A frame with an observation where every weight vanishes (non-finite
  predictions) re-spreads and weights the spread particles; if they vanish too the frame is
  treated as unobserved. Nothing produces NaN; -inf appears only as the log score of a model
  without particles and the log c of a particle that cannot be resampled.
- M5: particles in all models at once, portals. Resampling is global over all models, so the
  models' particle counts follow their likelihood mass.
- M4 (paths, switching): after every frame's selection the next resampling draws only from
  the selected model's particles, so all particles live in one model; in between, particles
  near portals still hop individually (step 2) and are weighted in their new model, and the
  filter switches when the hopped particles' summed likelihood exceeds that of those left in
  the current model. At frame 0 (and after a re-spread) particles are spread over all models.
- M3 (independent models, no paths, switching): all particles in the current model, no
  portals. Switch test, scale-free: let D_t = -max_i log c_{t,i} (the best particle's
  dissimilarity, w_v s^2 + w_o d^2). When D_t > ``switch_ratio`` (1.5) x the median of D
  over the last ``switch_window`` frames of this model that did not trigger the test (at
  least 3 of them), P fresh particles are spread over all models and weighted; if the best
  fresh particle beats the best current one (a fresh spread is not concentrated, so its summed
  score would be biased against it), the filter takes the fresh particles of that particle's
  model (the others get c = 0), otherwise it keeps its own and
  tests again at the next degraded frame (a failed test does not raise the reference, so a
  persistently worse fit keeps being tested). The test also runs at least every
  ``switch_window`` frames, so that a model chosen wrongly at the start, whose fit never
  degrades relative to itself, is still challenged.
- M1 / M2: one filter in the single model of a ``unified`` / ``topological`` bank (no portals);
  the selected action is the action label of the training sample nearest (Euclidean, latent
  space) to the weighted mean latent. For M3-M5 the selected action is the selected model's
  name.
- Batched: the particles are kept sorted by model, so each model's particles are one
  contiguous slice; per frame and model, one ``dynamics_mean`` call over the distinct
  resampled ancestors (copies share their drift), one ``torch.cdist`` to the training latents
  for the portal test (``variance`` only for the candidates), and one fused Eq. 1 evaluation
  (``tracker.likelihood.ModelLikelihood``: one kernel and one triangular solve give both the
  variance and the feature distance, without forming the (P, F) predicted features);
  resampling, pruning and scores run over the concatenated particles of all models. The
  portal targets' variances are computed once at set-up.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from hulltrack.motion.skeleton import POSE_DIM, Skeleton, forward_kinematics
from hulltrack.tracker.likelihood import ModelLikelihood, normalize_log_weights, observation_ok
from hulltrack.tracker.resampling import SCHEMES

__all__ = [
    "METHODS",
    "FrameEstimate",
    "MethodSpec",
    "MultiModelFilter",
    "TrackFormatError",
    "TrackResult",
    "TrackerConfig",
    "load_track",
    "track",
]

TRACK_FORMAT_VERSION = 1


# ---------------------------------------------------------------------------------------------
# what the filter needs from motion/ (the state-space model, apart from the algorithm)


class Predictor(Protocol):
    """The batched predictions of one GPDM (``GPDM.predictor(dtype)``); torch (P, d) in."""

    def dynamics_mean(self, x: torch.Tensor) -> torch.Tensor: ...  # (P, d)
    def variance(self, x: torch.Tensor) -> torch.Tensor: ...  # (P,)
    def feature_mean(self, x: torch.Tensor) -> torch.Tensor: ...  # (P, F)
    def pose_mean(self, x: torch.Tensor) -> torch.Tensor: ...  # (P, 51)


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

    def normalize(self, features_raw: np.ndarray) -> np.ndarray: ...


# ---------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class MethodSpec:
    """How a method uses the machinery.

    bank_kind : the bank kind the method runs on.
    portals : particles move between models through the paths (Sec. 4.3).
    single_model : all particles in the one selected model at a time (switching).
    respread_switch : M3's switch test by re-spreading.
    """

    bank_kind: str
    portals: bool
    single_model: bool
    respread_switch: bool


METHODS: dict[str, MethodSpec] = {
    "M1": MethodSpec("unified", False, False, False),
    "M2": MethodSpec("topological", False, False, False),
    "M3": MethodSpec("independent", False, True, True),
    "M4": MethodSpec("independent", True, True, False),
    "M5": MethodSpec("independent", True, False, False),
}

DIFFUSION_SCALES = ("step", "latent_spread", "dynamics_noise")


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of the filter (paper defaults where the paper gives one).

    Attributes
    ----------
    n_particles : total number of particles over all models (500 in Sec. 6).
    w_v, w_o : the weights of Eq. 1 (0.5, 0.5 in Sec. 6).
    resampling : "systematic" (default) | "stratified" | "multinomial" | "residual".
    diffusion : standard deviation of Eq. 2 in units of each model's diffusion scale.
    diffusion_scale : "step" | "latent_spread" | "dynamics_noise" (module docstring).
    spread_diffusion : diffusion around the training latents at a spread, same units.
    prune_ratio : step 5, particles with c < prune_ratio * max c are removed (0 disables).
    switch_ratio, switch_window : M3's switch test (module docstring).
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
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        for name in ("w_v", "w_o", "diffusion", "spread_diffusion", "prune_ratio"):
            if not (getattr(self, name) >= 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        if self.prune_ratio >= 1:
            raise ValueError(f"prune_ratio must be < 1, got {self.prune_ratio}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {self.num_threads}")
        if not self.switch_ratio > 1 or self.switch_window < 3:
            raise ValueError("switch_ratio must be > 1 and switch_window >= 3")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------
# per-frame and whole-track results


@dataclass
class FrameEstimate:
    """What the filter says about one frame (``MultiModelFilter.step``)."""

    pose: np.ndarray  # (51,)
    latent_mean: np.ndarray  # (d,) weighted mean latent in the selected model
    selected: int
    selected_action: str
    counts: np.ndarray  # (M,) particles per model
    log_scores: np.ndarray  # (M,) log sum of likelihoods per model (-inf: none)
    score_share: np.ndarray  # (M,) each model's share of the total likelihood
    respread: bool
    observed: bool
    switched: bool  # the selected model changed at this frame
    particles: np.ndarray  # (P, d)
    particle_model: np.ndarray  # (P,)
    particle_logc: np.ndarray  # (P,) log c of Eq. 1 (0 on frames without evidence)


class TrackFormatError(ValueError):
    """A file that cannot be read as a hulltrack track."""


@dataclass
class TrackResult:
    """A whole track.

    Attributes
    ----------
    method : "M1" .. "M5"
    seed : int
    model_names : (M,) names of the bank's models ("unified" for M1 / M2)
    actions : the bank's actions
    poses : (T, 51) estimated heading-free, root-relative poses
    latent_mean : (T, d) weighted mean latent of the selected model
    selected : (T,) int index of the selected model
    selected_action : (T,) str
    counts : (T, M) int particles per model
    log_scores : (T, M) log of each model's score (sum of likelihoods); -inf = no particle;
        the log particle count on frames without evidence
    score_share : (T, M) each model's share of the frame's likelihood mass (counts / P on
        frames without observation)
    respread : (T,) bool, the particles were re-spread at this frame
    observed : (T,) bool, the frame had a usable feature
    switched : (T,) bool, the selected model changed at this frame
    config : dict (TrackerConfig.to_dict())
    particles : (T, P, d) float32 or None
    particle_model : (T, P) int16 or None
    particle_logc : (T, P) float32 or None
    """

    method: str
    seed: int
    model_names: list[str]
    actions: list[str]
    poses: np.ndarray
    latent_mean: np.ndarray
    selected: np.ndarray
    selected_action: list[str]
    counts: np.ndarray
    log_scores: np.ndarray
    score_share: np.ndarray
    respread: np.ndarray
    observed: np.ndarray
    switched: np.ndarray
    config: dict = field(default_factory=dict)
    particles: np.ndarray | None = None
    particle_model: np.ndarray | None = None
    particle_logc: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.poses)

    def positions(self, skeleton: Skeleton) -> np.ndarray:
        """(T, 17, 3) root-relative joint positions of the estimate on ``skeleton`` (metres)."""
        return forward_kinematics(skeleton, self.poses)

    def save(self, path: str | Path) -> None:
        """Write the track as .npz, atomically (temp file, then rename)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp.npz")
        arrays = {
            "format_version": np.array(TRACK_FORMAT_VERSION),
            "method": np.array(self.method), "seed": np.array(self.seed),
            "model_names": np.array(self.model_names, dtype=str),
            "actions": np.array(self.actions, dtype=str),
            "poses": self.poses, "latent_mean": self.latent_mean, "selected": self.selected,
            "selected_action": np.array(self.selected_action, dtype=str),
            "counts": self.counts, "log_scores": self.log_scores,
            "score_share": self.score_share, "respread": self.respread,
            "observed": self.observed, "switched": self.switched,
            "config": np.array(json.dumps(self.config)),
            "has_particles": np.array(self.particles is not None),
        }
        if self.particles is not None:
            arrays.update(particles=self.particles, particle_model=self.particle_model,
                          particle_logc=self.particle_logc)
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()


def load_track(path: str | Path) -> TrackResult:
    """Read a track written by ``TrackResult.save``.

    Raises
    ------
    TrackFormatError
        Unreadable file, missing entries or another format version (the message names the file).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["format_version"])
            if version != TRACK_FORMAT_VERSION:
                raise TrackFormatError(f"{path}: track format version {version}, this hulltrack "
                                       f"reads {TRACK_FORMAT_VERSION}")
            has_p = bool(z["has_particles"])
            return TrackResult(
                method=str(z["method"]), seed=int(z["seed"]),
                model_names=[str(s) for s in z["model_names"]],
                actions=[str(s) for s in z["actions"]],
                poses=z["poses"], latent_mean=z["latent_mean"], selected=z["selected"],
                selected_action=[str(s) for s in z["selected_action"]], counts=z["counts"],
                log_scores=z["log_scores"], score_share=z["score_share"],
                respread=z["respread"], observed=z["observed"], switched=z["switched"],
                config=json.loads(str(z["config"])),
                particles=z["particles"] if has_p else None,
                particle_model=z["particle_model"] if has_p else None,
                particle_logc=z["particle_logc"] if has_p else None,
            )
    except TrackFormatError:
        raise
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as exc:
        raise TrackFormatError(f"{path}: not a hulltrack track file ({exc})") from exc


# ---------------------------------------------------------------------------------------------
# the machinery


def _np(a: Any) -> np.ndarray:
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=np.float64)


class _Model:
    """One bank model prepared for the hot path: frozen predictor, latents, portals, scale."""

    def __init__(self, am: ActionModelLike, config: TrackerConfig, dtype: torch.dtype,
                 device: torch.device) -> None:
        self.name = str(am.name)
        g = am.gpdm
        self.pred = g.predictor(dtype=dtype) if hasattr(g, "predictor") else g
        X = _np(g.X)
        if X.ndim != 2 or len(X) == 0 or not np.all(np.isfinite(X)):
            raise ValueError(f"model {self.name!r}: training latents must be finite (N, d)")
        self.X_np = X
        self.X = torch.as_tensor(X, dtype=dtype, device=device)
        self.n, self.d = X.shape
        self.sample_action = np.asarray(am.sample_action, dtype=str)
        ptm = getattr(am, "portal_target_model", None)
        ptl = getattr(am, "portal_target_latent", None)
        self.portal_model = (np.full(self.n, -1, np.int64) if ptm is None
                             else np.asarray(ptm, dtype=np.int64).reshape(-1))
        if len(self.portal_model) != self.n:
            raise ValueError(f"model {self.name!r}: {len(self.portal_model)} portal entries for "
                             f"{self.n} samples")
        lat = np.zeros((self.n, self.d)) if ptl is None else _np(ptl).reshape(self.n, -1)
        has = self.portal_model >= 0
        if lat.shape != (self.n, self.d) or not np.all(np.isfinite(lat[has])):
            raise ValueError(f"model {self.name!r}: portal target latents must be finite "
                             f"({self.n}, {self.d}) where a portal exists")
        self.portal_latent_np = np.where(has[:, None], lat, 0.0)
        self.has_portals = bool(np.any(self.portal_model >= 0))
        self.scale = self._scale(g, config.diffusion_scale)
        self.obs = ModelLikelihood(self.pred, dtype, device)

    def _scale(self, g: Any, source: str) -> float:
        if source == "step":
            steps = np.linalg.norm(np.diff(self.X_np, axis=0), axis=1)
            s = float(np.median(steps)) if len(steps) else 0.0
        elif source == "latent_spread":
            s = float(np.mean(_np(g.latent_spread())))
        else:
            s = float(np.mean(_np(g.dynamics_noise())))  # a standard deviation (motion/gpdm)
        if not np.isfinite(s) or s <= 0:
            # a degenerate model (one sample, constant latents): fall back to its latent std
            s = float(np.mean(self.X_np.std(axis=0))) or 1e-3
        return s


def _call(fn: Callable, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    out = fn(x)
    return torch.as_tensor(out).to(dtype=dtype, device=x.device)


class MultiModelFilter:
    """Condensation over a model bank, one frame at a time (the module docstring).

    Parameters
    ----------
    bank : ModelBank (motion/bank.py) or anything with ``kind``, ``actions``, ``models``
        and ``normalize``.
    method : "M1" | "M2" | "M3" | "M4" | "M5"
    config : TrackerConfig
    seed : int or numpy Generator
    """

    def __init__(self, bank: BankLike, method: str = "M5",
                 config: TrackerConfig | None = None,
                 seed: int | np.random.Generator = 0) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; one of {sorted(METHODS)}")
        self.spec = METHODS[method]
        if bank.kind != self.spec.bank_kind:
            raise ValueError(f"method {method} runs on a {self.spec.bank_kind!r} bank, got a "
                             f"{bank.kind!r} bank")
        if not bank.models:
            raise ValueError("the bank has no models")
        self.method = method
        self.bank = bank
        self.config = config if config is not None else TrackerConfig()
        self.dtype = torch.float32 if self.config.dtype == "float32" else torch.float64
        self.device = torch.device(self.config.device)
        self.models = [_Model(am, self.config, self.dtype, self.device) for am in bank.models]
        dims = {m.d for m in self.models}
        if len(dims) != 1:
            raise ValueError(f"all models need one latent dimension, got {sorted(dims)}")
        self.d = dims.pop()
        self.M = len(self.models)
        self.P = self.config.n_particles
        self.sigma = np.array([self.config.diffusion * m.scale for m in self.models])
        self._resample = SCHEMES[self.config.resampling]
        self._prepare_portals()
        fdims = {m.obs.feature_dim for m in self.models}
        if len(fdims) != 1:
            raise ValueError(f"all models need one feature dimension, got {sorted(fdims)}")
        self.feature_dim = fdims.pop()
        self.reset(seed)

    # -- set-up ----------------------------------------------------------------------------

    def _prepare_portals(self) -> None:
        """Portal targets as tensors and their variance in the target model (fixed points)."""
        for m in self.models:
            m.portal_var = torch.zeros(m.n, dtype=self.dtype, device=self.device)
            m.portal_latent = torch.as_tensor(m.portal_latent_np, dtype=self.dtype,
                                              device=self.device)
            if not (self.spec.portals and m.has_portals):
                continue
            bad = (m.portal_model >= self.M)
            if bad.any():
                raise ValueError(f"model {m.name!r}: portal to model {int(m.portal_model[bad][0])}"
                                 f" of a bank of {self.M}")
            for n in np.unique(m.portal_model[m.portal_model >= 0]):
                rows = np.flatnonzero(m.portal_model == n)
                var = _call(self.models[n].pred.variance, m.portal_latent[rows], self.dtype)
                m.portal_var[torch.as_tensor(rows)] = var.reshape(-1)

    def reset(self, seed: int | np.random.Generator = 0) -> None:
        """Start a new track (the next ``step`` spreads the particles)."""
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.t = 0
        self.x: torch.Tensor | None = None
        self.mid = np.zeros(0, dtype=np.int64)
        self.logw_next: np.ndarray | None = None
        self.selected = -1
        self.last_pose: np.ndarray | None = None
        self.last_latent: np.ndarray | None = None
        self.history: deque[float] = deque(maxlen=self.config.switch_window)
        self.since_test = 0

    # -- the steps ---------------------------------------------------------------------------

    def _bounds(self, mid: np.ndarray) -> np.ndarray:
        """(M+1,) slice bounds of each model's particles (mid sorted)."""
        return np.searchsorted(mid, np.arange(self.M + 1), side="left")

    def _sort(self, x: torch.Tensor, mid: np.ndarray, *others):
        order = np.argsort(mid, kind="stable")
        o = torch.as_tensor(order, device=self.device)
        return (x[o], mid[order]) + tuple(a[o] if isinstance(a, torch.Tensor) else a[order]
                                          for a in others)

    def _spread(self, n: int) -> tuple[torch.Tensor, np.ndarray]:
        """Step 1: n particles over all models, at random training latents plus diffusion."""
        base, rem = divmod(n, self.M)
        per = np.full(self.M, base, dtype=np.int64)
        per[self.rng.permutation(self.M)[:rem]] += 1
        xs, mids = [], []
        for k, m in enumerate(self.models):
            if per[k] == 0:
                continue
            rows = self.rng.integers(0, m.n, size=per[k])
            noise = self.rng.standard_normal((per[k], self.d))
            xs.append(m.X_np[rows] + self.config.spread_diffusion * m.scale * noise)
            mids.append(np.full(per[k], k, dtype=np.int64))
        x = torch.as_tensor(np.concatenate(xs), dtype=self.dtype, device=self.device)
        return x, np.concatenate(mids)

    def _propagate(self) -> tuple[torch.Tensor, np.ndarray]:
        """Step 2: resample by the previous likelihoods, drift by f_D, diffuse (Eq. 2)."""
        W, _ = normalize_log_weights(self.logw_next)
        if W is None:  # cannot happen (step() leaves finite weights), but never divide by 0
            W = np.full(len(self.logw_next), 1.0 / len(self.logw_next))
        A = self._resample(W, self.P, self.rng)
        # f_D of each distinct ancestor once (after resampling most particles are copies);
        # self.mid is sorted, so the sorted distinct ancestors are grouped by model
        uniq, inverse = np.unique(A, return_inverse=True)
        xu = self.x[torch.as_tensor(uniq, device=self.device)]
        mu = self.mid[uniq]
        b = self._bounds(mu)
        parts = []
        for k, m in enumerate(self.models):
            if b[k + 1] > b[k]:
                parts.append(_call(m.pred.dynamics_mean, xu[b[k]:b[k + 1]], self.dtype))
        x = torch.cat(parts)[torch.as_tensor(inverse, device=self.device)]
        mid = mu[inverse]
        if np.any(np.diff(mid) < 0):  # only for a scheme that returns unsorted ancestors
            x, mid = self._sort(x, mid)
        noise = self.rng.standard_normal((self.P, self.d)) * self.sigma[mid][:, None]
        x = x + torch.as_tensor(noise, dtype=self.dtype, device=self.device)
        return x, mid

    def _portal_moves(self, x: torch.Tensor, mid: np.ndarray):
        """Step 2, Sec. 4.3: moves between models through the synthesized samples.

        Only the candidates (nearest training sample has a portal) need their variance s_m^2;
        the targets' s_n^2 are precomputed. Returns x, mid re-sorted by model.
        """
        u = self.rng.random(len(mid))
        b = self._bounds(mid)
        x = x.clone()
        mid = mid.copy()
        for k, m in enumerate(self.models):
            lo, hi = b[k], b[k + 1]
            if hi == lo or not m.has_portals:
                continue
            nn = torch.cdist(x[lo:hi], m.X).argmin(dim=1).cpu().numpy()
            target = m.portal_model[nn]
            cand = np.flatnonzero(target >= 0)
            if cand.size == 0:
                continue
            xc = x[lo:hi][torch.as_tensor(cand, device=self.device)]
            s_m = _call(m.pred.variance, xc, self.dtype).reshape(-1).double().cpu().numpy()
            s_n = m.portal_var[torch.as_tensor(nn[cand])].double().cpu().numpy()
            # exp(-s_n)/(exp(-s_m)+exp(-s_n)) = 1/(1+exp(s_n-s_m)), overflow-free
            p_move = 0.5 * (1.0 + np.tanh(0.5 * (s_m - s_n)))
            go = cand[u[lo:hi][cand] < p_move]
            if go.size == 0:
                continue
            rows = torch.as_tensor(lo + go, device=self.device)
            x[rows] = m.portal_latent[torch.as_tensor(nn[go], device=self.device)]
            mid[lo + go] = target[go]
        return self._sort(x, mid)

    def _weigh(self, x: torch.Tensor, mid: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Step 3: log c of Eq. 1 for every particle (float64 numpy)."""
        b = self._bounds(mid)
        parts = []
        for k, m in enumerate(self.models):
            lo, hi = b[k], b[k + 1]
            if hi > lo:
                parts.append(m.obs.log_c(x[lo:hi], f, self.config.w_v, self.config.w_o))
        logc = np.concatenate(parts)
        # a particle that drifted to a non-finite place can never be chosen
        bad = ~torch.isfinite(x).all(dim=1).cpu().numpy()
        logc[bad | np.isnan(logc)] = -np.inf
        return logc

    def _scores(self, mid: np.ndarray, logc: np.ndarray) -> np.ndarray:
        """Step 4: log of each model's summed likelihood (-inf when it has no particle)."""
        b = self._bounds(mid)
        out = np.full(self.M, -np.inf)
        for k in range(self.M):
            if b[k + 1] > b[k]:
                out[k] = normalize_log_weights(logc[b[k]:b[k + 1]])[1]
        return out

    def _estimate(self, k: int, x: torch.Tensor, mid: np.ndarray,
                  logc: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Step 4: f_O^P of the likelihood-weighted mean latent of model k's particles."""
        b = self._bounds(mid)
        xs = x[b[k]:b[k + 1]].double().cpu().numpy()
        W = None if logc is None else normalize_log_weights(logc[b[k]:b[k + 1]])[0]
        if W is None:
            W = np.full(len(xs), 1.0 / max(len(xs), 1))
        ok = np.all(np.isfinite(xs), axis=1)
        if not ok.all():
            W = np.where(ok, W, 0.0)
            W = W / W.sum() if W.sum() > 0 else ok / max(ok.sum(), 1)
        xbar = (W[:, None] * np.where(ok[:, None], xs, 0.0)).sum(axis=0)
        if not np.all(np.isfinite(xbar)) or len(xs) == 0:
            xbar = self.models[k].X_np.mean(axis=0)
        xt = torch.as_tensor(xbar[None], dtype=self.dtype, device=self.device)
        pose = _call(self.models[k].pred.pose_mean, xt, self.dtype).double().cpu().numpy()[0]
        if pose.shape != (POSE_DIM,) or not np.all(np.isfinite(pose)):
            pose = self.last_pose if self.last_pose is not None else np.zeros(POSE_DIM)
        return pose, xbar

    def _action(self, k: int, xbar: np.ndarray) -> str:
        if self.bank.kind == "independent":
            return self.models[k].name
        m = self.models[k]
        j = int(np.argmin(np.sum((m.X_np - xbar) ** 2, axis=1)))
        return str(m.sample_action[j])

    def _switch_test(self, x, mid, logc, f):
        """M3: re-spread into all models when the current model's best particle degrades,
        and at least every ``switch_window`` frames (so that a model chosen wrongly at the
        start, whose fit never degrades relative to itself, is still tested)."""
        D = -float(np.max(logc))
        h = self.history
        self.since_test += 1
        degraded = len(h) >= 3 and D > self.config.switch_ratio * float(np.median(h))
        if degraded or self.since_test >= self.config.switch_window:
            self.since_test = 0
            x2, mid2 = self._spread(self.P)
            logc2 = self._weigh(x2, mid2, f)
            # judged by the best particle: a fresh spread is not concentrated, so its summed
            # likelihood is biased against it, while its best particle is a fair sample
            if np.isfinite(logc2).any() and np.max(logc2) > np.max(logc):
                h.clear()
                best = mid2[int(np.argmax(logc2))]
                logc2 = np.where(mid2 == best, logc2, -np.inf)  # keep the winner's particles
                return x2, mid2, logc2
            if not degraded:  # a routine test that failed: the frame is a normal one
                h.append(D)
            return x, mid, logc  # a failed test on a degraded frame leaves the reference
        h.append(D)
        return x, mid, logc

    def step(self, feature: np.ndarray | None) -> FrameEstimate:
        """One frame: ``feature`` (F,) in the bank's normalized units, or None for a frame
        without observation (call ``observation_ok`` on the raw feature to decide)."""
        cfg = self.config
        observed = feature is not None
        if observed:
            f = np.asarray(feature, dtype=np.float64).reshape(-1)
            if f.shape[0] != self.feature_dim:
                raise ValueError(f"frame {self.t}: feature of {f.shape[0]} values, the bank's "
                                 f"models predict {self.feature_dim}")
            if not np.all(np.isfinite(f)):
                observed = False
        respread = False
        if not observed:
            x, mid = self._spread(self.P)
            respread = True
            logc = np.full(self.P, -np.inf)  # no evidence (made uninformative below)
            self.history.clear()
        else:
            ft = f
            if self.x is None:
                x, mid = self._spread(self.P)
            else:
                x, mid = self._propagate()
                if self.spec.portals:
                    x, mid = self._portal_moves(x, mid)
            logc = self._weigh(x, mid, ft)
            if not np.isfinite(logc).any():
                respread = True
                self.history.clear()
                x, mid = self._spread(self.P)
                logc = self._weigh(x, mid, ft)
            elif self.spec.respread_switch and len(np.unique(mid)) == 1:
                x, mid, logc = self._switch_test(x, mid, logc, ft)

        counts = np.bincount(mid, minlength=self.M)
        evidence = bool(np.isfinite(logc).any())
        if not evidence:
            # no usable likelihood: uninformative log c = 0 for every particle, so the scores
            # are the log particle counts and the next resampling is uniform
            logc = np.zeros(self.P)
        scores = self._scores(mid, logc)
        if evidence:
            share, _ = normalize_log_weights(scores)
            sel = int(np.argmax(scores))
            if self.spec.single_model and (self.x is None or respread):
                # committing all particles to one model from a fresh spread: judged by the
                # best particle, since a spread's summed score favours the model whose
                # samples cover more of the latent space, not the one that fits
                sel = int(mid[int(np.argmax(logc))])
        else:
            share = counts / counts.sum()
            sel = self.selected if self.selected >= 0 else int(np.argmax(counts))
        if evidence or self.last_pose is None:
            pose, xbar = self._estimate(sel, x, mid, logc)
        else:  # no evidence: hold the previous estimate
            pose, xbar = self.last_pose, self.last_latent
        switched = self.selected >= 0 and sel != self.selected

        # step 5 and the next resampling's weights
        logw = logc.copy()
        if evidence:
            if self.spec.single_model:
                logw[mid != sel] = -np.inf
            if cfg.prune_ratio > 0:  # relative to the best particle that may be resampled
                logw[logw < np.max(logw) + np.log(cfg.prune_ratio)] = -np.inf
        self.x, self.mid, self.logw_next = x, mid, logw
        self.selected, self.last_pose, self.last_latent = sel, pose, xbar
        self.t += 1
        return FrameEstimate(
            pose=pose, latent_mean=np.asarray(xbar, dtype=np.float64), selected=sel,
            selected_action=self._action(sel, xbar), counts=counts, log_scores=scores,
            score_share=np.asarray(share, dtype=np.float64), respread=respread,
            observed=observed, switched=bool(switched),
            particles=x.detach().cpu().numpy().astype(np.float32), particle_model=mid,
            particle_logc=logc.astype(np.float32),
        )


def track(
    bank: BankLike,
    features_raw: np.ndarray,
    method: str = "M5",
    config: TrackerConfig | None = None,
    seed: int = 0,
    progress: Callable[[int, int], Any] | None = None,
    keep_particles: bool = False,
) -> TrackResult:
    """Track a sequence of raw features with a model bank (M1-M5).

    Parameters
    ----------
    bank : ModelBank
    features_raw : (T, F) raw per-frame features (normalized here by ``bank.normalize``); a
        frame that is non-finite or all zero has no observation (re-spread, flagged).
    method : "M1" | "M2" | "M3" | "M4" | "M5"
    config : TrackerConfig (default: the paper's settings)
    seed : same seed, same track
    progress : optional ``progress(frames_done, n_frames)`` callback
    keep_particles : keep every frame's particles (T, P, d), their model (T, P) and log
        likelihood (T, P) in the result, for logging

    Returns
    -------
    TrackResult
    """
    F = np.asarray(features_raw, dtype=np.float64)
    if F.ndim != 2 or len(F) == 0:
        raise ValueError(f"features must be (T, F) with T >= 1, got {F.shape}")
    flt = MultiModelFilter(bank, method, config, seed)
    ok = np.array([observation_ok(row) for row in F])
    Fn = np.zeros_like(F)
    if ok.any():
        Fn[ok] = np.asarray(bank.normalize(F[ok]), dtype=np.float64)
    if Fn.shape[1] != flt.feature_dim:
        raise ValueError(f"features have {Fn.shape[1]} values per frame after normalization, the "
                         f"bank's models predict {flt.feature_dim}")
    T, M = len(F), flt.M
    poses = np.zeros((T, POSE_DIM))
    lat = np.zeros((T, flt.d))
    sel = np.zeros(T, dtype=np.int64)
    sel_action: list[str] = []
    counts = np.zeros((T, M), dtype=np.int64)
    scores = np.zeros((T, M))
    share = np.zeros((T, M))
    flags = np.zeros((3, T), dtype=bool)
    keep = (np.zeros((T, flt.P, flt.d), np.float32), np.zeros((T, flt.P), np.int16),
            np.zeros((T, flt.P), np.float32)) if keep_particles else None
    threads = torch.get_num_threads()
    if flt.config.num_threads is not None:
        torch.set_num_threads(flt.config.num_threads)
    try:
        for t in range(T):
            e = flt.step(Fn[t] if ok[t] else None)
            poses[t], lat[t], sel[t] = e.pose, e.latent_mean, e.selected
            sel_action.append(e.selected_action)
            counts[t], scores[t], share[t] = e.counts, e.log_scores, e.score_share
            flags[:, t] = e.respread, e.observed, e.switched
            if keep is not None:
                keep[0][t], keep[1][t], keep[2][t] = (e.particles, e.particle_model,
                                                      e.particle_logc)
            if progress is not None:
                progress(t + 1, T)
    finally:
        torch.set_num_threads(threads)
    return TrackResult(
        method=method, seed=int(seed), model_names=[m.name for m in flt.models],
        actions=list(bank.actions), poses=poses, latent_mean=lat, selected=sel,
        selected_action=sel_action, counts=counts, log_scores=scores, score_share=share,
        respread=flags[0], observed=flags[1], switched=flags[2], config=flt.config.to_dict(),
        particles=None if keep is None else keep[0],
        particle_model=None if keep is None else keep[1],
        particle_logc=None if keep is None else keep[2],
    )
