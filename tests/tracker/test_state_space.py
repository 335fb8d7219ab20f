"""The state-space model's steps (``tracker.state_space``) on the fake circle models, whose
dynamics, features, variances and poses have closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hulltrack.tracker import TrackerConfig
from hulltrack.tracker.likelihood import log_likelihood, normalize_log_weights
from hulltrack.tracker.state_space import BankStateSpace
from tests.tracker.fakes import N_FAKE, fake_bank


def _ssm(**cfg) -> BankStateSpace:
    return BankStateSpace(fake_bank(), TrackerConfig(**cfg), portals=True)


def test_portal_move_probability():
    """Particles near a portal sample, with variance s_m^2 there and s_n^2 = 0 at the target
    (a training latent of the fake): the fraction that moves is 1 / (exp(-s_m^2) + 1)."""
    bank = fake_bank()
    n = 4000
    ssm = BankStateSpace(bank, TrackerConfig(n_particles=n, dtype="float64"), portals=True)
    rng = np.random.default_rng(3)
    m0 = ssm.models[0]
    assert float(m0.portal_var.max()) < 1e-12  # targets are training latents of the fake
    for r in (1.0, 1.02, 1.04):  # radial offsets keep sample 5 (a portal) the nearest
        x = torch.as_tensor(np.repeat(r * m0.X_np[[5]], n, 0))
        s_m = float(m0.pred.variance(x[:1])[0])
        x2, mid2 = ssm.portal_moves(x, np.zeros(n, np.int64), rng)
        moved = mid2 == 1
        p = 1.0 / (np.exp(-s_m) + 1.0)
        assert abs(moved.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
        # movers sit at the target latent, the others did not move
        np.testing.assert_allclose(x2[torch.as_tensor(moved)].numpy(),
                                   np.repeat(bank.models[0].portal_target_latent[[5]],
                                             moved.sum(), 0))
        np.testing.assert_allclose(x2[torch.as_tensor(~moved)].numpy(), x[:(~moved).sum()])
        assert np.all(np.diff(mid2) >= 0)  # kept sorted by model
    assert s_m > 0.1  # the offsets did span a range of variances
    # a particle whose nearest sample has no portal never moves
    x = torch.as_tensor(np.repeat(1.04 * m0.X_np[[6]], 500, 0))
    _, mid2 = ssm.portal_moves(x, np.zeros(500, np.int64), rng)
    assert np.all(mid2 == 0)


def test_diffusion_scale():
    chord = 2 * np.sin(np.pi / N_FAKE)
    np.testing.assert_allclose(_ssm(diffusion=0.5).sigma, 0.5 * chord, rtol=1e-9)
    np.testing.assert_allclose(_ssm(diffusion=2.0, diffusion_scale="dynamics_noise").sigma, 0.02)
    np.testing.assert_allclose(_ssm(diffusion_scale="latent_spread").sigma, 0.5 * np.sqrt(0.5),
                               rtol=1e-6)


def test_spread_evenly_over_models():
    ssm = _ssm(n_particles=101)
    x, mid = ssm.spread(101, np.random.default_rng(0))
    assert sorted(np.bincount(mid).tolist()) == [50, 51]
    assert np.all(np.diff(mid) >= 0)
    # at training latents plus a diffusion of one chord: near the circle
    r = x.norm(dim=1).numpy()
    assert np.all(np.abs(r - 1) < 6 * ssm.models[0].scale)


def test_propagate_without_diffusion_is_f_d_of_the_ancestors():
    """Weight on one particle of each model: every copy is that particle's f_D (the fake
    rotates by one sample step and pulls the radius half-way to 1)."""
    ssm = _ssm(diffusion=0.0, dtype="float64")
    rng = np.random.default_rng(1)
    x, mid = ssm.spread(40, rng)
    logw = np.full(40, -np.inf)
    logw[[3, 30]] = 0.0  # one of model 0, one of model 1 (20 each)
    x2, mid2 = ssm.propagate(x, mid, logw, rng)
    assert np.bincount(mid2).tolist() == [20, 20]
    for k, i in ((0, 3), (1, 30)):
        r, phi = float(x[i].norm()), float(torch.atan2(x[i, 1], x[i, 0]))
        r, phi = 0.5 + 0.5 * r, phi + 2 * np.pi / N_FAKE
        np.testing.assert_allclose(x2[torch.as_tensor(mid2 == k)].numpy(),
                                   np.tile([r * np.cos(phi), r * np.sin(phi)], (20, 1)),
                                   rtol=1e-12)


def test_diffuse_has_each_models_sigma():
    ssm = _ssm(diffusion=0.7, dtype="float64")
    n = 20000
    mid = np.repeat([0, 1], n // 2)
    x = torch.zeros(n, 2, dtype=torch.float64)
    x2 = ssm.diffuse(x, mid, np.random.default_rng(2)).numpy()
    for k in (0, 1):
        np.testing.assert_allclose(x2[mid == k].std(), ssm.sigma[k], rtol=0.03)


@pytest.mark.parametrize("sharpness", [1.0, 2.0, 0.25])
def test_log_weight_is_eq1_and_never_nan(sharpness):
    """Step 3 is Eq. 1 with the weights times ``sharpness`` (1: the paper's literal)."""
    ssm = _ssm(dtype="float64", w_v=0.3, w_o=0.8, sharpness=sharpness)
    x, mid = ssm.spread(30, np.random.default_rng(4))
    x[5] = torch.nan
    f = np.random.default_rng(5).normal(size=ssm.feature_dim)
    logc = ssm.log_weight(x, mid, f)
    assert logc[5] == -np.inf and not np.isnan(logc).any()
    for k, m in enumerate(ssm.models):
        sel = np.flatnonzero((mid == k) & np.isfinite(logc))
        xs = x[torch.as_tensor(sel)]
        ref = log_likelihood(m.pred.variance(xs), m.pred.feature_mean(xs), f,
                             0.3 * sharpness, 0.8 * sharpness)
        np.testing.assert_allclose(logc[sel], ref.numpy(), rtol=1e-12)


def test_model_scores_are_log_sums_per_model():
    ssm = _ssm()
    mid = np.array([1, 1, 1])  # model 0 has no particle
    logc = np.log([0.2, 0.3, 0.1])
    s = ssm.model_scores(mid, logc)
    assert s[0] == -np.inf
    np.testing.assert_allclose(s[1], np.log(0.6))


def test_estimate_is_pose_of_weighted_mean_latent():
    ssm = _ssm(dtype="float64")
    m = ssm.models[1]
    x = torch.as_tensor(m.X_np[[10, 11, 12]])
    mid = np.ones(3, np.int64)
    logc = np.log([0.5, 0.25, 0.25])
    pose, xbar = ssm.estimate(1, x, mid, logc)
    W, _ = normalize_log_weights(logc)
    np.testing.assert_allclose(xbar, W @ m.X_np[[10, 11, 12]])
    np.testing.assert_allclose(pose, m.pred.pose_mean(xbar[None])[0].numpy())
    # a particle at a non-finite place is left out of the mean
    x[0] = torch.inf
    _, xbar = ssm.estimate(1, x, mid, logc)
    np.testing.assert_allclose(xbar, m.X_np[[11, 12]].mean(0))


def _split_cloud(ssm: BankStateSpace, f_row: int):
    """Model 1's particles in two clusters on opposite sides of its circle (samples 10-12 and
    40-42), and the frame's feature that of sample ``f_row``."""
    m = ssm.models[1]
    rows = [10, 11, 12, 40, 41, 42]
    x = torch.as_tensor(m.X_np[rows])
    mid = np.ones(len(rows), np.int64)
    f = m.pred.feature_mean(torch.as_tensor(m.X_np[[f_row]]))[0].numpy()
    return m, rows, x, mid, f


def test_guard_takes_the_mode_of_a_split_cloud():
    """Eq. 1 is higher at the best particle (sample 11, the frame's own, by the weights) than
    at the weighted mean, which falls near the circle's centre, off the latents: the guarded estimate is the
    mean of the cluster about the best particle (within the radius), the paper's the mean of
    all six."""
    ssm = _ssm(dtype="float64")
    m, rows, x, mid, f = _split_cloud(ssm, 11)
    # nearly even weights, as a model's particles carry them when their prior dominates
    logc = np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.0])
    W, _ = normalize_log_weights(logc)
    plain = W @ m.X_np[rows]
    assert np.linalg.norm(plain) < 0.5  # the paper's mean: off the circle
    pose, xbar = ssm.estimate(1, x, mid, logc, f=f)
    near = W[:3] / W[:3].sum()
    np.testing.assert_allclose(xbar, near @ m.X_np[rows[:3]], atol=1e-12)
    np.testing.assert_allclose(pose, m.pred.pose_mean(xbar[None])[0].numpy())
    _, xbar_none = BankStateSpace(fake_bank(), TrackerConfig(dtype="float64",
                                                             estimate_guard="none"),
                                  portals=True).estimate(1, x, mid, logc, f=f)
    np.testing.assert_allclose(xbar_none, plain, atol=1e-12)
    # radius 0: the best particle itself; without the frame's feature: the paper's mean
    _, xbar0 = _ssm(dtype="float64", guard_radius=0.0).estimate(1, x, mid, logc, f=f)
    np.testing.assert_allclose(xbar0, m.X_np[11], atol=1e-12)
    _, xbar_nof = ssm.estimate(1, x, mid, logc)
    np.testing.assert_allclose(xbar_nof, plain, atol=1e-12)


def test_guard_keeps_a_mean_that_explains_the_frame_better():
    """Two neighbouring particles either side of the frame's own sample: their mean (inside
    the circle by 1 - cos(step), next to sample 11) explains the frame better than either, so
    the guard leaves the paper's mean."""
    ssm = _ssm(dtype="float64")
    m = ssm.models[1]
    x = torch.as_tensor(m.X_np[[10, 12]])
    mid = np.ones(2, np.int64)
    f = m.pred.feature_mean(torch.as_tensor(m.X_np[[11]]))[0].numpy()
    logc = ssm.log_weight(x, mid, f)
    _, xbar = ssm.estimate(1, x, mid, logc, f=f)
    W, _ = normalize_log_weights(logc)
    np.testing.assert_allclose(xbar, W @ m.X_np[[10, 12]], atol=1e-12)
    at = m.obs.log_c(torch.as_tensor(np.vstack([xbar, m.X_np[[10, 12]]])), f,
                     *ssm.config.eq1_weights)
    assert at[0] > at[1:].max()


def test_guard_radius_must_be_finite_and_non_negative():
    with pytest.raises(ValueError, match="guard_radius"):
        TrackerConfig(guard_radius=-1.0)
    with pytest.raises(ValueError, match="estimate_guard"):
        TrackerConfig(estimate_guard="mean")


def test_action_of_independent_model_is_its_name():
    ssm = _ssm()
    assert [ssm.action(k, np.zeros(2)) for k in range(ssm.M)] == ["walk", "jog"]


@pytest.mark.parametrize("break_what", ["latents", "portal_latent", "portal_count"])
def test_bad_models_rejected(break_what):
    bank = fake_bank()
    m = bank.models[0]
    if break_what == "latents":
        m.gpdm.X = m.gpdm.X.copy()
        m.gpdm.X[3] = np.nan
    elif break_what == "portal_latent":
        m.portal_target_latent = m.portal_target_latent.copy()
        m.portal_target_latent[0] = np.nan  # sample 0 has a portal
    else:
        m.portal_target_model = m.portal_target_model[:-1]
    with pytest.raises(ValueError, match="walk"):
        BankStateSpace(bank, TrackerConfig(), portals=True)
