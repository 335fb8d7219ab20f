"""MAP training of the GPDM and the fitted model: dynamics, round trips, float32, determinism.

The GPDM file format is tested in tests/tools/test_gpdm_file.py."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import hulltrack.motion.gpdm.train as train_mod
from hulltrack.motion.gpdm import GPDM, GPDMConfig, fit_gpdm
from hulltrack.motion.gpdm.objective import DEFAULT_BOUNDS, HyperParams


# ----------------------------------------------------------------------------- data
def rotation_data(seed: int = 0, n_train: int = 120, n_test: int = 20, step: float = 2 * np.pi / 20):
    """A 2-D rotation (small process noise) seen in 20-D through a random map plus noise."""
    rng = np.random.default_rng(seed)
    c, s = math.cos(step), math.sin(step)
    R = np.array([[c, -s], [s, c]])
    z = np.empty((n_train, 2))
    z[0] = (1.0, 0.0)
    for t in range(1, n_train):
        z[t] = R @ z[t - 1] + 0.01 * rng.standard_normal(2)
    A = rng.standard_normal((2, 20))
    Y = z @ A + 0.05 * rng.standard_normal((n_train, 20))
    future = np.stack([np.linalg.matrix_power(R, k) @ z[-1] for k in range(1, n_test + 1)]) @ A
    return Y, future


def feature_data(seed: int = 1, n: int = 60, dp: int = 51, dv: int = 200):
    """Poses and features: two smooth periodic maps of one phase, plus noise."""
    rng = np.random.default_rng(seed)
    ph = 2 * np.pi * np.arange(n) / 20.0
    Z = np.stack([np.cos(ph), np.sin(ph), np.cos(2 * ph)], 1)
    P = np.tanh(Z @ rng.standard_normal((3, dp))) + 0.01 * rng.standard_normal((n, dp))
    F = np.exp(0.5 * Z @ rng.standard_normal((3, dv))) + 0.02 * rng.standard_normal((n, dv))
    F = (F - F.mean(0)) / F.std(0)
    return P, F


@pytest.fixture(scope="module")
def rotation_model():
    Y, future = rotation_data()
    model, report = fit_gpdm([Y], None, GPDMConfig(max_iter=100))
    return model, report, Y, future


@pytest.fixture(scope="module")
def feature_model():
    P, F = feature_data()
    # two sequences: frames 0..39 and 40..59
    model, report = fit_gpdm([P[:40], P[40:]], [F[:40], F[40:]], GPDMConfig(max_iter=60))
    return model, report, P, F


# ----------------------------------------------------------------------------- dynamics
def test_rotation_dynamics_predict_held_out_steps(rotation_model):
    model, _, Y, future = rotation_model
    scale = np.sqrt(np.mean((Y - Y.mean(0)) ** 2))
    x = model.X[-1:]
    preds = []
    for _ in range(len(future)):
        x = model.dynamics_mean(x)
        preds.append(model.pose_mean(x).numpy()[0])
    err = np.sqrt(np.mean((np.array(preds) - future) ** 2, axis=1)) / scale
    assert err.max() < 0.1, err
    # one step from every training latent lands near the next training latent
    step = model.dynamics_mean(model.X[:-1]) - model.X[1:]
    spread = float(model.latent_spread().norm())
    assert float(step.norm(dim=1).mean()) < 0.05 * spread


def test_training_ends_finite_with_the_objective_decreasing(rotation_model):
    model, report, _, _ = rotation_model
    assert report["stopped"] in ("converged", "max_iter")
    assert math.isfinite(report["objective"]) and report["objective"] < report["initial_objective"]
    assert report["iterations"] > 0 and report["evaluations"] >= report["iterations"]
    assert torch.isfinite(model.X).all()
    assert abs(float(torch.sqrt(torch.mean(model.X**2))) - 1.0) < 1e-9  # fixed latent scale
    assert all(math.isfinite(v) for v in model.hyper.values())


def test_degenerate_data_with_a_held_pose_trains_finite():
    """Many identical frames: the trap where an unbounded objective runs off (DESIGN.md)."""
    rng = np.random.default_rng(3)
    moving = np.cumsum(0.1 * rng.standard_normal((15, 12)), 0)
    held = np.repeat(moving[-1:], 25, 0)
    Y = np.concatenate([moving, held])
    model, report = fit_gpdm([Y], None, GPDMConfig(max_iter=80))
    assert report["stopped"] != "nan" and math.isfinite(report["objective"])
    assert torch.isfinite(model.X).all()
    lo, hi = DEFAULT_BOUNDS["log_noise"]
    assert lo - 1e-9 <= model.hyper["pose_log_noise"] <= hi + 1e-9
    assert torch.isfinite(model.pose_mean(model.X)).all()


# ----------------------------------------------------------------------------- model
def test_feature_model_reconstructs_its_training_data(feature_model):
    model, report, P, F = feature_model
    assert model.seq_lengths == (40, 20) and model.X.shape == (60, 6)
    assert report["lambda_v"] == pytest.approx(51 / 200)
    rel_f = np.linalg.norm(model.feature_mean(model.X).numpy() - F) / np.linalg.norm(F - F.mean(0))
    rel_p = np.linalg.norm(model.pose_mean(model.X).numpy() - P) / np.linalg.norm(P - P.mean(0))
    assert rel_f < 0.1 and rel_p < 0.1


def test_variance_is_normalized(feature_model):
    model = feature_model[0]
    v_train = model.variance(model.X)
    v_far = model.variance(torch.full((3, 6), 50.0, dtype=torch.float64))
    assert torch.all(v_train >= 0) and torch.all(v_train < 0.05)
    assert torch.allclose(v_far, torch.ones(3, dtype=torch.float64))
    mid = 0.5 * (model.X[:-1] + model.X[1:])
    v_mid = model.variance(mid)
    assert torch.all((v_mid >= 0) & (v_mid <= 1))


def test_dynamics_inputs_skip_each_sequence_last_frame(feature_model):
    model = feature_model[0]
    keep = [i for i in range(60) if i not in (39, 59)]
    assert torch.equal(model.dynamics_inputs, model.X[keep])
    assert model.dynamics_noise() >= math.exp(0.5 * DEFAULT_BOUNDS["dyn_log_noise"][0]) - 1e-12
    assert torch.allclose(model.latent_spread(), model.X.std(0, unbiased=False))


def test_to_dict_from_dict_round_trip(feature_model):
    model = feature_model[0]
    state = model.to_dict()
    back = GPDM.from_dict(state).to_dict()
    assert back.keys() == state.keys()
    for k, v in state.items():  # no factor is recomputed: the same tensors come back
        assert torch.equal(back[k], v) if isinstance(v, torch.Tensor) else back[k] == v, k
    x = model.X[::3] + 0.05
    assert torch.equal(GPDM.from_dict(state).variance(x), model.variance(x))
    d = model.to_dict()
    del d["dyn_chol"]
    with pytest.raises(KeyError, match="dyn_chol"):
        GPDM.from_dict(d)


def test_config_to_dict_from_dict_round_trip():
    cfg = GPDMConfig(max_iter=7, init_dyn=(2.0, 1.0, 0.5, 0.1), bounds={"log_noise": (-9.0, 1.0)})
    as_json = json.loads(json.dumps(cfg.to_dict()))  # tuples become lists in a file
    assert GPDMConfig.from_dict(as_json) == cfg == GPDMConfig.from_dict(cfg.to_dict())
    assert GPDMConfig.from_dict({"max_iter": 7, "retired_option": 1}) == GPDMConfig(max_iter=7)


def test_float32_predictor_agrees_with_float64(feature_model):
    model, _, P, F = feature_model
    p32 = model.predictor(dtype=torch.float32)
    rng = np.random.default_rng(5)
    x = model.X[rng.integers(0, 60, 200)] + 0.1 * torch.from_numpy(rng.standard_normal((200, 6)))
    assert p32.dynamics_mean(x).dtype == torch.float32
    spread = float(model.latent_spread().max())
    pairs = [("dynamics_mean", spread), ("pose_mean", P.std()), ("feature_mean", F.std())]
    for name, scale in pairs:
        err = (getattr(p32, name)(x).double() - getattr(model, name)(x)).abs()
        # the solves stay float64 (model.py): float32 only rounds the final products
        assert float(err.max()) < 1e-4 * scale, name
    np.testing.assert_allclose(p32.variance(x).numpy(), model.variance(x).numpy(), atol=1e-6)
    f, v = p32.feature_mean_and_variance(x)
    assert torch.equal(f, p32.feature_mean(x)) and torch.equal(v, p32.variance(x))


def test_pose_only_model_has_no_feature_mean(rotation_model):
    model = rotation_model[0]
    assert not model.has_features
    with pytest.raises(ValueError, match="without features"):
        model.feature_mean(model.X[:2])


# ----------------------------------------------------------------------------- training loop
def _small():
    Y, _ = rotation_data(seed=2, n_train=40)
    return Y


def test_seeded_training_is_deterministic():
    Y = _small()
    cfg = GPDMConfig(max_iter=25)
    a, _ = fit_gpdm([Y], None, cfg)
    b, _ = fit_gpdm([Y], None, cfg)
    c, _ = fit_gpdm([Y], None, GPDMConfig(max_iter=25, seed=1))
    assert torch.equal(a.X, b.X) and a.hyper == b.hyper
    assert not torch.equal(a.X, c.X)


def test_progress_is_reported():
    calls = []
    fit_gpdm([_small()], None, GPDMConfig(max_iter=20, chunk=5),
             progress=lambda i, n, f: calls.append((i, n, f)))
    assert calls and all(n == 20 for _, n, _ in calls)
    assert [c[0] for c in calls] == sorted(c[0] for c in calls)
    assert all(math.isfinite(f) for _, _, f in calls)


def test_nan_guard_stops_and_keeps_the_best_finite_point(monkeypatch):
    real = train_mod.objective_terms
    count = {"n": 0}

    def flaky(*args, **kwargs):
        count["n"] += 1
        terms = real(*args, **kwargs)
        if count["n"] == 9:  # one failed evaluation in the middle of a line search
            terms["total"] = terms["total"] * float("nan")
        return terms

    monkeypatch.setattr(train_mod, "objective_terms", flaky)
    model, report = fit_gpdm([_small()], None, GPDMConfig(max_iter=50))
    assert report["stopped"] == "nan"
    assert torch.isfinite(model.X).all() and math.isfinite(report["objective"])
    assert report["objective"] <= report["initial_objective"]


def test_pair_term_pulls_paired_samples_together():
    Y, _ = rotation_data(seed=4, n_train=40)
    other = Y[::-1].copy() + 3.0  # a second, displaced clip run backwards
    pairs = np.array([[i, 40 + (39 - i)] for i in range(0, 40, 5)])
    cfg = GPDMConfig(max_iter=40, pair_weight=50.0)
    free, _ = fit_gpdm([Y, other], None, cfg)
    tied, rep = fit_gpdm([Y, other], None, cfg, pairs=pairs)
    dist = lambda m: float((m.X[pairs[:, 0]] - m.X[pairs[:, 1]]).norm(dim=1).mean())
    assert dist(tied) < 0.5 * dist(free)
    assert rep["terms"]["pairs"] > 0


def test_bad_inputs_are_clear_errors():
    Y = _small()
    with pytest.raises(ValueError, match=r"poses\[1\]: 3 columns"):
        fit_gpdm([Y, Y[:, :3]])
    bad = Y.copy()
    bad[7, 2] = np.nan
    with pytest.raises(ValueError, match=r"poses\[0\]: non-finite value at frame 7"):
        fit_gpdm([bad])
    with pytest.raises(ValueError, match="lengths"):
        fit_gpdm([Y], [Y[:-1]])
    with pytest.raises(ValueError, match="pairs"):
        fit_gpdm([Y], None, pairs=np.array([[0, 400]]))
    with pytest.raises(ValueError, match="no dynamics pair"):
        fit_gpdm([Y[:1], Y[1:2]])


def test_hyper_parameters_stay_in_their_box(rotation_model):
    model = rotation_model[0]
    names = HyperParams.names(False)
    for n in names:
        key = n if n.startswith("dyn_") else n.split("_", 1)[1]
        lo, hi = DEFAULT_BOUNDS[key]
        assert lo - 1e-9 <= model.hyper[n] <= hi + 1e-9, n


# ----------------------------------------------------------------------------- walking
def _gait_period(P: np.ndarray, lo: int = 15, hi: int = 60) -> int:
    """Lag (frames) minimizing the mean squared pose difference: one gait cycle."""
    errs = [np.mean(np.sum((P[k:] - P[:-k]) ** 2, 1)) for k in range(lo, min(hi, len(P) // 2))]
    return lo + int(np.argmin(errs))


def _loop_and_reconstruction(motion, max_iter: int = 100):
    from scipy.spatial.distance import pdist

    from hulltrack.motion.skeleton import forward_kinematics, remove_heading

    P = remove_heading(motion.poses)
    model, report = fit_gpdm([P], None, GPDMConfig(max_iter=max_iter))
    X = model.X.numpy()
    k = _gait_period(P)
    gap = np.linalg.norm(X[k:] - X[:-k], axis=1).mean()
    half = np.linalg.norm(X[k // 2:] - X[: -(k // 2)], axis=1).mean()
    diameter = pdist(X).max()
    J = forward_kinematics(motion.skeleton, P)
    Jr = forward_kinematics(motion.skeleton, model.pose_mean(model.X).numpy())
    rms_mm = 1000 * np.sqrt(np.mean(np.sum((J - Jr) ** 2, -1)))
    return report, gap / diameter, gap / half, rms_mm


def test_periodic_synthetic_walk_closes_a_loop_and_reconstructs():
    from hulltrack.motion.procedural import procedural_motion

    report, gap_ratio, gap_vs_half, rms_mm = _loop_and_reconstruction(
        procedural_motion("walk", 90, seed=0))
    assert math.isfinite(report["objective"])
    # measured: gap/diameter 0.16, gap/half-cycle gap 0.18, FK RMS 0.02 mm
    assert gap_ratio < 0.3 and gap_vs_half < 0.4
    assert rms_mm < 5.0


def test_cmu_35_01_walk_closes_a_loop_and_reconstructs(shared_data):
    from hulltrack.motion.mocap import load_mocap

    d = shared_data / "mocap" / "cmu" / "035"
    motion = load_mocap(d / "35_01.amc", asf=d / "35.asf", fps=30.0)
    report, gap_ratio, gap_vs_half, rms_mm = _loop_and_reconstruction(motion)
    assert math.isfinite(report["objective"])
    # measured: gap/diameter 0.06, gap/half-cycle gap 0.08, FK joint RMS 0.8 mm (90 frames)
    assert gap_ratio < 0.15 and gap_vs_half < 0.25
    assert rms_mm < 10.0


# ----------------------------------------------------------------------------- feature rank
@pytest.mark.parametrize("n,dim", [(12, 30), (30, 12)])
def test_feature_basis_spans_the_columns_at_full_rank(rng, n, dim):
    """The basis is orthonormal; at full rank it spans every centred column (each keeps all
    its energy); at a lower rank it keeps the directions shared by the unit columns, and
    each column's share is its projection's energy over its own."""
    Yc = rng.standard_normal((n, dim)) * np.linspace(3.0, 0.1, dim)
    Yc -= Yc.mean(0)
    U, C, share = train_mod.feature_basis(Yc, max(n, dim))
    # centred rows span n - 1 dimensions at most: the null direction is dropped
    assert U.shape == (n, min(n - 1, dim)) and C.shape == (U.shape[1], dim)
    np.testing.assert_allclose(U.T @ U, np.eye(U.shape[1]), atol=1e-10)
    np.testing.assert_allclose(U @ C, Yc, atol=1e-9 * np.abs(Yc).max())
    np.testing.assert_allclose(share, 1.0, atol=1e-9)
    U3, C3, share3 = train_mod.feature_basis(Yc, 3)
    assert U3.shape == (n, 3)
    np.testing.assert_allclose(share3, np.sum(C3**2, 0) / np.sum(Yc**2, 0), rtol=1e-9)
    assert np.all(share3 <= 1.0 + 1e-12)
    # the loudness of a column does not move the basis (the objective is scale-free per column)
    Ys = Yc * rng.uniform(0.1, 10.0, dim)
    np.testing.assert_allclose(np.abs(train_mod.feature_basis(Ys, 3)[0]), np.abs(U3), atol=1e-9)


def test_feature_rank_above_the_frames_rank_trains():
    """A rank above what N centred frames span (N - 1) keeps the N - 1 directions that carry
    variance: every column keeps all its energy, and the objective stays finite."""
    P, F = feature_data()
    n = 20
    _model, rep = fit_gpdm([P[:n]], [F[:n]], GPDMConfig(max_iter=5, feature_rank=n + 5))
    assert rep["objective_feature_rank"] == n - 1
    assert math.isfinite(rep["objective"]) and rep["feature_energy_kept"] == pytest.approx(1.0)


def test_feature_rank_projects_the_columns_but_the_model_keeps_every_feature():
    P, F = feature_data()
    full, rep_full = fit_gpdm([P], [F], GPDMConfig(max_iter=5))
    same, _ = fit_gpdm([P], [F], GPDMConfig(max_iter=5, feature_rank=F.shape[1]))
    assert torch.equal(full.X, same.X)  # a rank >= D_V is the default
    model, rep = fit_gpdm([P], [F], GPDMConfig(max_iter=30, feature_rank=8))
    assert rep["objective_feature_rank"] == 8 and rep_full["objective_feature_rank"] is None
    # every column stays in the term, with its own scale: lambda_V is the full objective's
    assert rep["objective_feature_dims"] == F.shape[1] == rep_full["objective_feature_dims"]
    assert rep["lambda_v"] == pytest.approx(rep_full["lambda_v"])
    assert 0.3 < rep["feature_energy_kept"] <= 1.0
    assert model.feature_dim == F.shape[1]
    recon = model.feature_mean(model.X).numpy()
    assert np.sqrt(np.mean((recon - F) ** 2)) < 0.1 * F.std()
    with pytest.raises(ValueError, match="feature_rank"):
        GPDMConfig(feature_rank=0)


# ----------------------------------------------------------------------------- stop rule
def test_relative_stop_rule_stops_when_the_objective_stalls():
    """rel_tolerance stops once the best objective gains less than rel_tolerance * |E| over
    stall_window iterations; 0 (the default) leaves the run to max_iter as before."""
    P, F = feature_data()
    _, rep_off = fit_gpdm([P], [F], GPDMConfig(max_iter=120, chunk=10))
    assert rep_off["stopped"] == "max_iter" and rep_off["stop_rule"] == "max_iter"
    loose, rep = fit_gpdm([P], [F], GPDMConfig(max_iter=120, chunk=10, rel_tolerance=1e-2,
                                               stall_window=20))
    assert rep["stopped"] == "converged" and rep["stop_rule"] == "rel_tolerance"
    assert 20 <= rep["iterations"] < 120
    # the same trajectory as without the rule, cut where it stalled
    again, _ = fit_gpdm([P], [F], GPDMConfig(max_iter=rep["iterations"], chunk=10))
    assert torch.equal(again.X, loose.X)
    with pytest.raises(ValueError, match="rel_tolerance"):
        GPDMConfig(rel_tolerance=-1.0)
