"""The error budget of issue 11 §1: where a track's millimetres come from.

For a test sequence with ground truth, four figures per frame, each root-relative and
heading-free joint RMS (mm) on the test subject's skeleton, like ``tracker.metrics.pose_error``:

- representation floor (``representation_floor_mm``): the nearest training pose, any action;
- model floor (``model_floor_mm``): the pose a bank can express nearest to the truth, the
  ``pose_mean`` f_O^P of the true action's model at the best latent point, found by a short
  optimization (Adam on the latent, from the training latent whose pose is nearest);
- feature optimum (``feature_optimum``): per frame, the latent point of any model that
  Eq. 1 scores highest on the frame's own feature, with no dynamics and no particles: what the
  features alone can tell. Model floor to feature optimum is the error of the features (a
  pose they cannot tell from another); feature optimum to oracle is the filter's;
- oracle selection (``tracker.smc.track(..., oracle=labels)``): the same filter with its
  particles held in the true action's model, which separates choosing the model from
  tracking within it;
- the method itself.

The experiment assembles them, per sequence, into its "where the error comes from" table;
``track_budget`` puts them together for one track of a user's own capture
(``hulltrack evaluate --budget``), from the bank alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from hulltrack.motion.skeleton import (
    JOINTS,
    N_JOINTS,
    PARENTS,
    Skeleton,
    forward_kinematics,
    remove_heading,
)
from hulltrack.tracker.config import TrackerConfig
from hulltrack.tracker.likelihood import observation_ok
from hulltrack.tracker.metrics import pose_error, transition_mask
from hulltrack.tracker.state_space import BankStateSpace, median_step, sample_labels

__all__ = ["BUDGET_FIGURES", "bank_model_floor_mm", "budget_summary", "feature_optimum",
           "model_floor_mm", "representation_floor_mm", "torch_positions", "track_budget"]

BUDGET_FIGURES = ("nearest_training_pose", "model_floor", "feature_optimum", "track")
"""The figures of ``track_budget``, from the data's floor to the track."""


def _rotvec_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors -> (..., 3, 3) (Rodrigues; smooth at 0 through the series)."""
    th2 = (r * r).sum(-1, keepdim=True)[..., None]
    th = torch.sqrt(th2.clamp_min(1e-24))
    small = th2 < 1e-8
    a = torch.where(small, 1 - th2 / 6, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th2.clamp_min(1e-24))
    x, y, z = r.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*r.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand_as(K)
    return eye + a * K + b * (K @ K)


def torch_positions(offsets: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """Differentiable ``motion.skeleton.forward_kinematics``: (P, 51) -> (P, 17, 3), root 0."""
    R = _rotvec_to_matrix(poses.reshape(-1, N_JOINTS, 3))
    glob: list[torch.Tensor] = []
    pos: list[torch.Tensor] = []
    for j, p in enumerate(PARENTS):
        if p < 0:
            glob.append(R[:, j])
            pos.append(offsets[j].expand(len(poses), 3))
        else:
            glob.append(glob[p] @ R[:, j])
            pos.append(pos[p] + glob[p] @ offsets[j])
    return torch.stack(pos, 1)


def representation_floor_mm(train_poses: np.ndarray, skeleton: Skeleton,
                            true_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The training pose nearest to each true frame (any action), on the test subject's
    skeleton (the experiment's "nearest training pose" column).

    Returns
    -------
    (T,) its RMS (mm) and (T,) its index in ``train_poses`` (whose action says what the
    poses alone would name the frame: the selection half of the budget).
    """
    from scipy.spatial.distance import cdist

    pt = forward_kinematics(skeleton, remove_heading(true_poses)).reshape(len(true_poses), -1)
    pr = forward_kinematics(skeleton, remove_heading(np.asarray(train_poses)))
    d2 = cdist(pt, pr.reshape(len(pr), -1), "sqeuclidean")
    j = d2.argmin(axis=1)
    return 1000.0 * np.sqrt(d2[np.arange(len(j)), j] / N_JOINTS), j


def model_floor_mm(gpdm: Any, skeleton: Skeleton, true_poses: np.ndarray, steps: int = 150,
                   lr: float | None = None, radius: float | None = 0.5
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Model floor: per frame, min over the latent x of the RMS between f_O^P(x) and the truth.

    Starts from the training latent whose mean pose is nearest to the truth (joint
    positions), then ``steps`` Adam steps on all frames at once (the frames are independent,
    so the summed objective has a per-frame gradient). ``lr`` defaults to a tenth of the
    median step s between consecutive training latents. The figure is an upper bound on the
    true floor (a local optimum), and never above the start.

    **Decided** (``radius``, default 0.5): x is kept within ``radius * s`` of its nearest
    training latent (projected after every step). Unconstrained, the nearly noise-free pose
    GP (noise ratio ~1e-5, long length-scale) extrapolates into any pose: on the demo it
    reaches 0.5 mm of every test frame at latents where the feature GP's variance is ~1, which
    no particle with Eq. 1 weights occupies. ``radius=None`` drops the constraint.

    Returns
    -------
    (T,) mm per frame and (T, d) the latent points found.
    """
    pred = gpdm.predictor(torch.float64)
    X = torch.as_tensor(np.asarray(gpdm.X), dtype=torch.float64)
    off = torch.as_tensor(skeleton.offsets, dtype=torch.float64)
    truth = torch.as_tensor(forward_kinematics(skeleton, remove_heading(true_poses)))
    T = len(truth)

    with torch.no_grad():
        pX = torch_positions(off, pred.pose_mean(X)).reshape(len(X), -1)
        d = torch.cdist(truth.reshape(T, -1), pX)
        x0 = X[d.argmin(1)].clone()
    steps_len = torch.linalg.norm(X[1:] - X[:-1], dim=1)
    if not len(steps_len):
        steps_len = torch.ones(1, dtype=torch.float64)
    if lr is None:
        lr = 0.1 * float(steps_len.median())
    x = x0.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    best = x0.clone()
    with torch.no_grad():
        best_e = ((torch_positions(off, pred.pose_mean(x0)) - truth) ** 2).sum(-1).mean(-1)
    for _ in range(steps):
        opt.zero_grad()
        e = ((torch_positions(off, pred.pose_mean(x)) - truth) ** 2).sum(-1).mean(-1)
        with torch.no_grad():
            better = e < best_e
            best[better] = x.detach()[better]
            best_e = torch.where(better, e, best_e)
        e.sum().backward()
        opt.step()
        if radius is not None:
            with torch.no_grad():
                dx = x - X[torch.cdist(x, X).argmin(1)]
                n = torch.linalg.norm(dx, dim=1, keepdim=True)
                x -= dx * (1 - (radius * float(steps_len.median()) / n).clamp(max=1.0))
    return 1000.0 * np.sqrt(best_e.numpy()), best.numpy()


def feature_optimum(bank: Any, features: np.ndarray, config: Any = None, per_sample: int = 16,
                    radius: float = 0.5, seed: int = 0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The error budget's feature optimum (module docstring): per frame, f_O^P at the latent
    point that maximizes Eq. 1 on the frame, over every model of ``bank``.

    The candidates are each model's training latents and ``per_sample`` seeded points per
    latent, uniform in a ball of ``radius`` x the model's median latent step around it: the
    region ``model_floor_mm`` searches (its ``radius``), so that the two figures compare the
    same poses, one chosen by the truth, one by the features.

    Parameters
    ----------
    bank : ModelBank (``tracker.protocols.BankLike``).
    features : (T, F) the frames' features in the bank's normalized units (``bank.normalize``);
        a frame that is not ``observation_ok`` gets NaN poses and model -1.
    config : TrackerConfig (Eq. 1's weights, dtype); None: the default.

    Returns
    -------
    (T, 51) poses, (T,) the model index of each frame's optimum and (T,) its action, named
    as the filter names its estimate (``BankStateSpace.action``: by default the label of the
    nearest training sample's pose); "" where the model is -1.
    """
    config = TrackerConfig() if config is None else config
    ssm = BankStateSpace(bank, config, portals=False)
    rng = np.random.default_rng(seed)
    cands = []
    for m in ssm.models:
        X = m.X_np
        r = radius * (median_step(X) if len(X) > 1 else 1.0)
        u = rng.normal(size=(len(X), per_sample, X.shape[1]))
        u *= (rng.uniform(size=(len(X), per_sample, 1)) ** (1 / X.shape[1])
              / np.linalg.norm(u, axis=2, keepdims=True))
        C = np.concatenate([X, (X[:, None] + r * u).reshape(-1, X.shape[1])])
        cands.append(torch.as_tensor(C, dtype=ssm.dtype, device=ssm.device))
    scorers = [m.obs.at_points(c) for m, c in zip(ssm.models, cands)]  # one solve a model
    F = np.asarray(features, dtype=np.float64)
    poses = np.full((len(F), N_JOINTS * 3), np.nan)
    model = np.full(len(F), -1, dtype=np.int64)
    action = np.full(len(F), "", dtype=object)
    for t, f in enumerate(F):
        if not observation_ok(f):
            continue
        best = [(float(lc.max()), int(lc.argmax())) for lc in
                (sc.log_c(f, *config.eq1_weights) for sc in scorers)]
        k = int(np.argmax([b[0] for b in best]))
        if not np.isfinite(best[k][0]):
            continue
        x = cands[k][best[k][1]:best[k][1] + 1]
        poses[t] = np.asarray(ssm.models[k].pred.pose_mean(x).double().cpu())[0]
        model[t] = k
        action[t] = ssm.action(k, np.asarray(x.double().cpu())[0])
    return poses, model, action


def bank_model_floor_mm(bank: Any, skeleton: Skeleton, true_poses: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model floor of a whole bank: per frame, the best of ``model_floor_mm`` over its
    models (its defaults).

    Over every model, not only the labelled action's: the filter may express a frame with
    any model, and on a crossfaded transition the label changes before the motion does, so
    the labelled model's floor is no floor there (the demo: 21.4 mm for the labelled model,
    5.9 mm over both, M5 itself 16.9 mm).

    Returns
    -------
    (T,) mm per frame; (T,) the action of that pose: the label of its model's training
    sample nearest to the latent found (``ModelBank.pose_labels``, as the filter names its
    estimate by default); (T, 51) the pose itself, f_O^P of that model at that latent.
    """
    found = [model_floor_mm(m.gpdm, skeleton, true_poses) for m in bank.models]
    mm = np.stack([f[0] for f in found])
    k = mm.argmin(axis=0)
    action = np.empty(len(k), dtype=object)
    poses = np.zeros((len(k), N_JOINTS * 3))
    for i, (m, (_, x)) in enumerate(zip(bank.models, found)):
        at = k == i
        if at.any():
            action[at] = sample_labels(np.asarray(m.gpdm.X),
                                       np.asarray(bank.pose_labels(i), dtype=object), x[at])
            poses[at] = np.asarray(m.gpdm.pose_mean(torch.as_tensor(x[at])))
    return mm[k, np.arange(len(k))], action, poses


def track_budget(bank: Any, skeleton: Skeleton, true_poses: np.ndarray, features: np.ndarray,
                 track_poses: np.ndarray, selected: Any, labels: Any = None,
                 config: Any = None, margin: int = 15) -> dict[str, Any]:
    """The error budget of one track on its capture (issue 11 §1 for a user's own data):
    the nearest training pose of the bank's real frames, the bank's model floor
    (``bank_model_floor_mm``), the feature optimum (``feature_optimum``) and the track, over
    the same frames.

    Parameters
    ----------
    bank : the ModelBank the track was made with (any kind: the floors are of its models).
    skeleton, true_poses : the capture's ground truth (its subject's skeleton, (T, 51)).
    features : (T, F) the frames' features in the bank's normalized units.
    track_poses, selected : (T, 51) the track's estimate and (T,) its selected actions.
    labels : (T,) the true actions, or None (then nothing is said of naming).
    config : the track's TrackerConfig (Eq. 1's weights for the feature optimum).
    margin : frames this close to a change of label are left out of the naming figures.

    Returns
    -------
    dict: ``frames`` (those every figure scores: with evidence, and with a model of their
    labelled action when there are labels) and ``frames_left_out``; ``rms_mm`` of each of
    ``BUDGET_FIGURES``; ``steps_mm``, the differences along the chain (``model``: model
    floor - nearest pose, ``features``: feature optimum - model floor, ``filter``: track -
    feature optimum); ``naming_away``, the fraction of frames away from transitions on which
    each figure's pose names the true action (None without labels); ``per_frame_mm`` (NaN on
    the frames left out); ``per_joint_mm``, each figure's RMS per joint (``JOINTS``) over
    the frames scored (None when there are none): where in the body each step loses.
    """
    true_poses = np.asarray(true_poses, dtype=np.float64)
    n = len(true_poses)
    if len(features) != n or len(track_poses) != n or len(selected) != n:
        raise ValueError(f"{len(features)} features, {len(track_poses)} track poses and "
                         f"{len(selected)} selected actions for {n} true poses")
    train_poses, train_labels = bank.training_poses()
    near, j = representation_floor_mm(train_poses, skeleton, true_poses)
    floor, floor_action, floor_poses = bank_model_floor_mm(bank, skeleton, true_poses)
    fo_poses, fo_model, fo_action = feature_optimum(bank, features, config)
    seen = fo_model >= 0
    fo_poses = np.where(seen[:, None], fo_poses, train_poses[j])  # placeholders: not scored
    errors = [pose_error(skeleton, p, true_poses) for p in
              (train_poses[j], floor_poses, fo_poses, np.asarray(track_poses))]
    per = dict(zip(BUDGET_FIGURES, (e.per_frame_mm for e in errors)))
    # the floors' own figures (the same poses as the errors' positions)
    per["nearest_training_pose"], per["model_floor"] = near, floor
    per["feature_optimum"] = np.where(seen, per["feature_optimum"], np.nan)
    scored = np.logical_and.reduce([np.isfinite(v) for v in per.values()])
    if labels is not None:
        labels = np.asarray(list(labels), dtype=object)
        if len(labels) != n:
            raise ValueError(f"{len(labels)} labels for {n} frames")
        scored &= np.isin(labels, list(bank.actions))
    rms = {k: (float(np.sqrt(np.mean(v[scored] ** 2))) if scored.any() else None)
           for k, v in per.items()}
    chain = [rms[k] for k in BUDGET_FIGURES]
    steps = {name: (None if a is None or b is None else b - a)
             for name, a, b in zip(("model", "features", "filter"), chain, chain[1:])}
    naming = None
    if labels is not None:
        away = scored & ~transition_mask(labels, margin)
        named = dict(zip(BUDGET_FIGURES, (train_labels[j], floor_action, fo_action,
                                          np.asarray(list(selected), dtype=object))))
        naming = {k: (float(np.mean(v[away] == labels[away])) if away.any() else None)
                  for k, v in named.items()}
    per_joint = None
    if scored.any():
        per_joint = {k: dict(zip(JOINTS, 1000.0 * np.sqrt(np.mean(np.sum(
            (e.est_positions[scored] - e.true_positions[scored]) ** 2, axis=2), axis=0))))
            for k, e in zip(BUDGET_FIGURES, errors)}
    return {"frames": int(scored.sum()), "frames_left_out": int(n - scored.sum()),
            "rms_mm": rms, "steps_mm": steps, "naming_away": naming, "margin": margin,
            "per_frame_mm": {k: np.where(scored, v, np.nan) for k, v in per.items()},
            "per_joint_mm": per_joint}


def budget_summary(budget: dict[str, Any]) -> list[str]:
    """The summary lines of a ``track_budget`` dict (``hulltrack evaluate --budget``, the
    demo): the figures, the steps between them, and which name the true action."""
    names = dict(zip(BUDGET_FIGURES, ("nearest training pose", "model floor",
                                      "feature optimum", "this track")))

    def mm(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    lines = [f"error budget over {budget['frames']} frames (RMS mm; "
             f"{budget['frames_left_out']} left out: no evidence or no model): "
             + ", ".join(f"{names[k]} {mm(budget['rms_mm'][k])}" for k in BUDGET_FIGURES)]
    s = budget["steps_mm"]
    if None not in s.values():
        lines.append(f"  steps: the bank's poses {s['model']:+.1f} mm (model floor - nearest "
                     f"pose), the features {s['features']:+.1f} mm (feature optimum - model "
                     f"floor), the filter {s['filter']:+.1f} mm (track - feature optimum)")
    if budget.get("naming_away") is not None:
        lines.append(f"  true action named away from transitions ({budget['margin']} "
                     "frames either side): " + ", ".join(
                         f"{names[k]} {'-' if v is None else f'{100 * v:.0f}%'}"
                         for k, v in budget["naming_away"].items()))
    joints = budget.get("per_joint_mm")
    if joints is not None:
        lost = {j: joints["feature_optimum"][j] - joints["model_floor"][j]
                for j in joints["model_floor"]}
        worst = sorted(lost, key=lost.get, reverse=True)[:3]
        lines.append("  where the features lose most (feature optimum - model floor, per "
                     "joint): " + ", ".join(f"{j} {lost[j]:+.1f} mm" for j in worst))
    return lines
