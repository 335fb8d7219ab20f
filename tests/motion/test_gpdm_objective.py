"""The GPDM objective: against a separate numpy/scipy evaluation, gradients, closed-form W."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist
from scipy.stats import multivariate_normal, norm

from hulltrack.motion.gpdm.objective import (
    Box,
    GPDMData,
    HyperParams,
    ObjectiveSettings,
    dynamics_pairs,
    neg_log_posterior,
    objective_terms,
    observation_nll,
)

NATURAL = {"pose_l": 0.9, "pose_s2": 0.05, "feat_l": 1.4, "feat_s2": 0.2, "a1": 0.7, "lD": 1.1,
           "a3": 0.3, "sD2": 0.02}


def _hyper(h: dict[str, float], features: bool = True) -> HyperParams:
    t = lambda v: torch.tensor(math.log(v), dtype=torch.float64)
    kw = {"pose_log_lengthscale": t(h["pose_l"]), "pose_log_noise": t(h["pose_s2"]),
          "dyn_log_rbf_variance": t(h["a1"]), "dyn_log_lengthscale": t(h["lD"]),
          "dyn_log_linear_variance": t(h["a3"]), "dyn_log_noise": t(h["sD2"])}
    if features:
        kw.update(feature_log_lengthscale=t(h["feat_l"]), feature_log_noise=t(h["feat_s2"]))
    return HyperParams(**kw)


# ----------------------------------------------------------------------------- reference
def _rbf(A, B, l):
    return np.exp(-0.5 * cdist(A, B, "sqeuclidean") / l**2)


def _obs_nll_given_w(X, Y, l, s2, jitter, w):
    """-log p(Y | X, W) with y_k ~ N(0, K / w_k^2), scipy densities column by column."""
    n = X.shape[0]
    K = _rbf(X, X, l) + (s2 + jitter) * np.eye(n)
    return -sum(multivariate_normal(np.zeros(n), K / w[k] ** 2).logpdf(Y[:, k])
                for k in range(Y.shape[1]))


def _closed_form_w(X, Y, l, s2, jitter):
    n = X.shape[0]
    K = _rbf(X, X, l) + (s2 + jitter) * np.eye(n)
    q = np.array([Y[:, k] @ np.linalg.solve(K, Y[:, k]) for k in range(Y.shape[1])])
    return np.sqrt(n / q)


def reference_objective(X, Yp, Yv, lengths, h, lambda_v, balanced, x1_std, pairs, pair_weight,
                        jitter):
    d = X.shape[1]
    total = _obs_nll_given_w(X, Yp, h["pose_l"], h["pose_s2"], jitter,
                             _closed_form_w(X, Yp, h["pose_l"], h["pose_s2"], jitter))
    dims = Yp.shape[1]
    if Yv is not None:
        wv = _closed_form_w(X, Yv, h["feat_l"], h["feat_s2"], jitter)
        total += lambda_v * _obs_nll_given_w(X, Yv, h["feat_l"], h["feat_s2"], jitter, wv)
        dims += lambda_v * Yv.shape[1]
    # dynamics over within-sequence pairs only
    t_in, start = [], 0
    for T in lengths:
        t_in += list(range(start, start + T - 1))
        start += T
    t_in = np.array(t_in)
    Xin, Xout = X[t_in], X[t_in + 1]
    Kx = (h["a1"] * _rbf(Xin, Xin, h["lD"]) + h["a3"] * Xin @ Xin.T
          + (h["sD2"] + jitter) * np.eye(len(t_in)))
    dyn = -sum(multivariate_normal(np.zeros(len(t_in)), Kx).logpdf(Xout[:, j]) for j in range(d))
    total += (dims / d if balanced else 1.0) * dyn
    firsts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    total += -norm(0.0, x1_std).logpdf(X[firsts]).sum()
    # p(theta) ∝ prod 1/theta over (1/l^2, 1/s2) per observation GP and (a1, 1/lD^2, a3, 1/sD2)
    theta = [1 / h["pose_l"] ** 2, 1 / h["pose_s2"], h["a1"], 1 / h["lD"] ** 2, h["a3"], 1 / h["sD2"]]
    if Yv is not None:
        theta += [1 / h["feat_l"] ** 2, 1 / h["feat_s2"]]
    total += np.sum(np.log(theta))
    if pairs is not None:
        total += 0.5 * pair_weight * sum(np.sum((X[a] - X[b]) ** 2) for a, b in pairs)
    return total


def _problem(rng, n_seq=(5, 4, 3), dp=4, dv=7, d=3):
    n = sum(n_seq)
    X = rng.standard_normal((n, d))
    Yp = rng.standard_normal((n, dp))
    Yv = rng.standard_normal((n, dv))
    return X, Yp - Yp.mean(0), Yv - Yv.mean(0)


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("balanced,with_features", [(True, True), (False, True), (True, False)])
def test_objective_matches_a_separate_numpy_evaluation(rng, balanced, with_features):
    lengths = (5, 4, 3)
    X, Yp, Yv = _problem(rng, lengths)
    Yv = Yv if with_features else None
    pairs = np.array([[0, 7], [3, 11]])
    settings = ObjectiveSettings(lambda_v=0.37, balanced=balanced, x1_std=1.3,
                                 pairs=torch.from_numpy(pairs), pair_weight=2.5, jitter=1e-8)
    data = GPDMData.create(Yp, Yv, lengths)
    got = float(neg_log_posterior(torch.from_numpy(X), _hyper(NATURAL, with_features), data, settings))
    ref = reference_objective(X, Yp, Yv, lengths, NATURAL, 0.37, balanced, 1.3, pairs, 2.5, 1e-8)
    assert got == pytest.approx(ref, rel=1e-10, abs=1e-8)


def test_profiled_w_is_the_maximum_likelihood_scale(rng):
    X, Yp, _ = _problem(rng)
    l, s2 = NATURAL["pose_l"], NATURAL["pose_s2"]
    w = _closed_form_w(X, Yp, l, s2, 0.0)
    ours = float(observation_nll(torch.from_numpy(X), torch.from_numpy(Yp),
                                 torch.tensor(math.log(l), dtype=torch.float64),
                                 torch.tensor(math.log(s2), dtype=torch.float64), 0.0))
    assert ours == pytest.approx(_obs_nll_given_w(X, Yp, l, s2, 0.0, w), rel=1e-10)
    for k, f in itertools.product(range(Yp.shape[1]), (0.8, 1.25)):
        w2 = w.copy()
        w2[k] *= f
        assert _obs_nll_given_w(X, Yp, l, s2, 0.0, w2) > ours


def test_gradient_matches_finite_differences(rng):
    lengths = (4, 3)
    X, Yp, Yv = _problem(rng, lengths, dp=3, dv=5, d=2)
    data = GPDMData.create(Yp, Yv, lengths)
    settings = ObjectiveSettings(lambda_v=0.6, balanced=True,
                                 pairs=torch.tensor([[0, 5]]), pair_weight=1.5)
    Xt = torch.from_numpy(X).requires_grad_(True)
    v = _hyper(NATURAL).to_vector().clone().requires_grad_(True)
    f = lambda x, h: neg_log_posterior(x, HyperParams.from_vector(h, True), data, settings)
    assert torch.autograd.gradcheck(f, (Xt, v), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("dv", [5, 12])
def test_gradient_matches_finite_differences_on_both_gradient_routes(rng, dv):
    """``_kernel_gradient`` picks K^{-1} (few columns) or two solves (many) by flop count:
    n = 7 samples with 5 feature columns takes the first route, with 12 the second."""
    lengths = (4, 3)
    X, Yp, Yv = _problem(rng, lengths, dp=3, dv=dv, d=2)
    data = GPDMData.create(Yp, Yv, lengths)
    settings = ObjectiveSettings(lambda_v=0.6, balanced=True)
    Xt = torch.from_numpy(X).requires_grad_(True)
    v = _hyper(NATURAL).to_vector().clone().requires_grad_(True)
    f = lambda x, h: neg_log_posterior(x, HyperParams.from_vector(h, True), data, settings)
    assert torch.autograd.gradcheck(f, (Xt, v), eps=1e-6, atol=1e-6, rtol=1e-5)


def _autograd_objective(X, h, data, settings):
    """The objective written plainly (Cholesky and solves under autograd): the pre-speedup form."""
    def chol_terms(K, Y):
        L = torch.linalg.cholesky(K)
        Z = torch.linalg.solve_triangular(L, Y, upper=False)
        return L, Z

    def obs(Y, log_l, log_s2):
        n, dim = Y.shape
        sq = ((X[:, None, :] - X[None, :, :]) ** 2).sum(-1)
        K = torch.exp(-0.5 * sq / torch.exp(2 * log_l)) + (torch.exp(log_s2) + settings.jitter) * torch.eye(n, dtype=X.dtype)
        L, Z = chol_terms(K, Y)
        q = (Z * Z).sum(0)
        return (dim * torch.log(torch.diagonal(L)).sum() + 0.5 * n * torch.log(q).sum()
                + 0.5 * n * dim * (1.0 + math.log(2 * math.pi) - math.log(n)))

    total = obs(data.Yp, h.pose_log_lengthscale, h.pose_log_noise)
    if data.Yv is not None:
        total = total + settings.lambda_v * obs(data.Yv, h.feature_log_lengthscale, h.feature_log_noise)
    Xin, Xout = X[data.in_idx], X[data.out_idx]
    m, d = Xout.shape
    sq = ((Xin[:, None, :] - Xin[None, :, :]) ** 2).sum(-1)
    K = (torch.exp(h.dyn_log_rbf_variance) * torch.exp(-0.5 * sq / torch.exp(2 * h.dyn_log_lengthscale))
         + torch.exp(h.dyn_log_linear_variance) * Xin @ Xin.T
         + (torch.exp(h.dyn_log_noise) + settings.jitter) * torch.eye(m, dtype=X.dtype))
    L, Z = chol_terms(K, Xout)
    dyn = d * torch.log(torch.diagonal(L)).sum() + 0.5 * (Z * Z).sum() + 0.5 * m * d * math.log(2 * math.pi)
    total = total + settings.dynamics_weight(data, d) * dyn
    terms = objective_terms(X, h, data, settings)
    return total + terms["x1"] + terms["hyperprior"] + terms["pairs"]


@pytest.mark.parametrize("n,dv", [(60, 30), (60, 150), (90, 1152)])
def test_hand_written_gradients_equal_autograd_of_the_plain_objective(rng, n, dv):
    """The hand-written backward passes (``_ProfiledNLL``, ``_GaussianNLL``) are exact: value
    and gradients equal autograd through the plain Cholesky form on a realistic shape."""
    lengths = (n // 3, n // 3, n - 2 * (n // 3))
    X, Yp, Yv = _problem(rng, lengths, dp=51, dv=dv, d=6)
    data = GPDMData.create(Yp, Yv, lengths)
    settings = ObjectiveSettings(lambda_v=51 / dv)
    _assert_same_value_and_gradients(
        X, lambda x, h: objective_terms(x, h, data, settings)["total"],
        lambda x, h: _autograd_objective(x, h, data, settings), rel=1e-12, grad_rel=1e-9)


def _assert_same_value_and_gradients(X, f, g, rel: float, grad_rel: float) -> None:
    """f and g of (X, hyper-parameters) agree in value (``rel``) and in both gradients."""
    out = []
    for fn in (f, g):
        Xt = torch.from_numpy(X).requires_grad_(True)
        v = _hyper(NATURAL).to_vector().clone().requires_grad_(True)
        val = fn(Xt, HyperParams.from_vector(v, True))
        val.backward()
        out.append((float(val.detach()), Xt.grad, v.grad))
    (a, gx, gv), (b, hx, hv) = out
    assert a == pytest.approx(b, rel=rel)
    assert torch.allclose(gx, hx, rtol=grad_rel, atol=grad_rel * float(hx.abs().max()))
    assert torch.allclose(gv, hv, rtol=grad_rel, atol=grad_rel * float(hv.abs().max()))


def test_invariant_to_rescaling_an_output_dimension(rng):
    """Mean-only standardization suffices: rescaling column k by c shifts E by N lambda log c."""
    lengths = (6, 6)
    X, Yp, Yv = _problem(rng, lengths)
    s = ObjectiveSettings(lambda_v=0.3)
    h = _hyper(NATURAL)
    Xt = torch.from_numpy(X)
    base = objective_terms(Xt, h, GPDMData.create(Yp, Yv, lengths), s)
    Yp2, Yv2 = Yp.copy(), Yv.copy()
    Yp2[:, 1] *= 10.0
    Yv2[:, 2] *= 0.1
    other = objective_terms(Xt, h, GPDMData.create(Yp2, Yv2, lengths), s)
    n = sum(lengths)
    assert float(other["pose"] - base["pose"]) == pytest.approx(n * math.log(10.0), rel=1e-9)
    assert float(other["feature"] - base["feature"]) == pytest.approx(-0.3 * n * math.log(10.0), rel=1e-9)
    assert float(other["dynamics"]) == pytest.approx(float(base["dynamics"]), rel=1e-12)


def test_dynamics_pairs_never_cross_a_clip_boundary():
    i, o = dynamics_pairs((3, 1, 2))
    assert i.tolist() == [0, 1, 4] and o.tolist() == [1, 2, 5]
    data = GPDMData.create(np.zeros((6, 2)) + np.arange(6)[:, None], None, (3, 1, 2))
    assert data.first_idx.tolist() == [0, 3, 4]


def test_clip_order_does_not_matter_and_no_pair_spans_a_boundary(rng):
    """Reordering the clips gives the same objective; joining two clips (one more pair) not."""
    lengths = (5, 4, 3)
    X, Yp, Yv = _problem(rng, lengths)
    h = _hyper(NATURAL)
    s = ObjectiveSettings(lambda_v=0.5)
    base = float(neg_log_posterior(torch.from_numpy(X), h, GPDMData.create(Yp, Yv, lengths), s))
    order = np.r_[9:12, 0:5, 5:9]  # clips 3, 1, 2
    perm = float(neg_log_posterior(torch.from_numpy(X[order]), h,
                                   GPDMData.create(Yp[order], Yv[order], (3, 5, 4)), s))
    assert perm == pytest.approx(base, rel=1e-10)
    joined = float(neg_log_posterior(torch.from_numpy(X), h, GPDMData.create(Yp, Yv, (9, 3)), s))
    assert abs(joined - base) > 1e-3


def test_box_maps_any_raw_value_inside_and_round_trips():
    names = HyperParams.names(True)
    box = Box.for_names(names)
    raw = torch.tensor([-50.0, 50.0, 0.0, 3.0, -3.0, 1.0, 20.0, -20.0], dtype=torch.float64)
    logs = box.constrain(raw)
    assert torch.all(logs >= box.lo) and torch.all(logs <= box.hi)
    mid = box.constrain(torch.zeros(len(names), dtype=torch.float64))
    assert torch.allclose(box.constrain(box.unconstrain(mid)), mid)


def test_objective_finite_at_every_corner_of_the_box_even_with_duplicate_frames(rng):
    """Duplicated rows let an unbounded GPDM collapse X and the noise; the box forbids it."""
    lengths = (6, 4)
    X, Yp, Yv = _problem(rng, lengths, dp=3, dv=4, d=2)
    Yp[1] = Yp[0]
    Yv[1] = Yv[0]
    X[1] = X[0]  # two identical latent points of identical observations
    data = GPDMData.create(Yp - Yp.mean(0), Yv - Yv.mean(0), lengths)
    box = Box.for_names(HyperParams.names(True))
    values = []
    for signs in itertools.product((-40.0, 40.0), repeat=3):
        raw = torch.tensor([signs[0], signs[1], signs[0], signs[1], signs[2], signs[2], signs[2],
                            signs[0]], dtype=torch.float64)
        h = HyperParams.from_vector(box.constrain(raw), True)
        values.append(float(neg_log_posterior(torch.from_numpy(X), h, data)))
    assert np.all(np.isfinite(values))


# ----------------------------------------------------------------------- projected features
def _basis(Yv, rank):
    from hulltrack.motion.gpdm.train import feature_basis

    U, C, share = feature_basis(Yv - Yv.mean(0), rank)
    return U, C, share


@pytest.mark.parametrize("n,dv", [(30, 80), (60, 1152)])
def test_projected_feature_term_at_full_rank_is_the_exact_term(rng, n, dv):
    """``GPDMConfig.feature_rank``'s projected term (``_ProjectedProfiledNLL``) keeps every
    column's profiled scale: with a basis spanning the columns it is the exact objective,
    value and gradients (to rounding)."""
    lengths = (n // 2, n - n // 2)
    X, Yp, Yv = _problem(rng, lengths, dp=51, dv=dv, d=6)
    Yv = Yv - Yv.mean(0)
    U, C, share = _basis(Yv, n)
    assert U.shape == (n, n - 1) and np.allclose(share, 1.0)
    np.testing.assert_allclose(U.T @ U, np.eye(n - 1), atol=1e-10)
    settings = ObjectiveSettings(lambda_v=51 / dv)
    full, projected = GPDMData.create(Yp, Yv, lengths), GPDMData.create(Yp, Yv, lengths, (U, C))
    _assert_same_value_and_gradients(
        X, lambda x, h: objective_terms(x, h, full, settings)["total"],
        lambda x, h: objective_terms(x, h, projected, settings)["total"], rel=1e-9,
        grad_rel=1e-6)


def test_projected_feature_term_gradient_matches_finite_differences(rng):
    """At a rank below the columns' the projected term is another function; its hand-written
    gradient is still exact (finite differences), and each column stays scale-free: scaling
    one column by c shifts the term by N log c, as the exact term."""
    lengths = (5, 4)
    X, Yp, Yv = _problem(rng, lengths, dp=3, dv=12, d=2)
    U, C, _ = _basis(Yv, 3)
    assert U.shape == (9, 3)
    data = GPDMData.create(Yp, Yv, lengths, (U, C))
    settings = ObjectiveSettings(lambda_v=0.6)
    Xt = torch.from_numpy(X).requires_grad_(True)
    v = _hyper(NATURAL).to_vector().clone().requires_grad_(True)
    f = lambda x, h: neg_log_posterior(x, HyperParams.from_vector(h, True), data, settings)
    assert torch.autograd.gradcheck(f, (Xt, v), eps=1e-6, atol=1e-6, rtol=1e-5)
    C2 = C.copy()
    C2[:, 4] *= 10.0
    h = _hyper(NATURAL)
    base = objective_terms(torch.from_numpy(X), h, data, settings)["feature"]
    other = objective_terms(torch.from_numpy(X), h,
                            GPDMData.create(Yp, Yv, lengths, (U, C2)), settings)["feature"]
    assert float(other - base) == pytest.approx(0.6 * 9 * math.log(10.0), rel=1e-9)
    with pytest.raises(ValueError, match="feature_basis"):
        GPDMData.create(Yp, Yv, lengths, (U[:5], C))
