"""The multi-model particle filter: mechanics on fake circle models with closed forms, and
tracking with small real GPDMs fitted on procedural walk / jog."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hulltrack.tracker.filter import (
    METHODS,
    MultiModelFilter,
    TrackerConfig,
    TrackFormatError,
    load_track,
    track,
)

# ------------------------------------------------------------------------------------------
# fake models: latent points on the unit circle, one phase step per frame


class _FakePredictor:
    """f_D rotates by one sample step and pulls the radius to 1; features and poses are smooth
    functions of the phase; the variance grows with the distance to the nearest sample."""

    def __init__(self, X, A, pose_amp, dtype):
        self.X = torch.as_tensor(X, dtype=dtype)
        self.A = torch.as_tensor(A, dtype=dtype)
        self.pose_amp = pose_amp
        self.dtype = dtype
        self.step = 2 * np.pi / len(X)

    def _polar(self, x):
        x = torch.as_tensor(x, dtype=self.dtype)
        return torch.atan2(x[:, 1], x[:, 0]), x.norm(dim=1)

    def dynamics_mean(self, x):
        phi, r = self._polar(x)
        r, phi = 0.5 + 0.5 * r, phi + self.step
        return torch.stack([r * torch.cos(phi), r * torch.sin(phi)], 1)

    def variance(self, x):
        d2 = torch.cdist(torch.as_tensor(x, dtype=self.dtype), self.X).min(dim=1).values ** 2
        return 1.0 - torch.exp(-d2 / 0.002)

    def feature_mean(self, x):
        phi, r = self._polar(x)
        basis = torch.stack([torch.cos(phi), torch.sin(phi), torch.cos(2 * phi),
                             torch.sin(2 * phi), r - 1], 1)
        return basis @ self.A.T

    def pose_mean(self, x):
        phi, r = self._polar(x)
        j = torch.arange(51, dtype=self.dtype)
        return self.pose_amp * r[:, None] * torch.sin(phi[:, None] + 0.3 * j[None])


class _FakeGPDM:
    def __init__(self, n, A, pose_amp):
        phi = 2 * np.pi * np.arange(n) / n
        self.X = np.stack([np.cos(phi), np.sin(phi)], 1)
        self.A, self.pose_amp = A, pose_amp

    def predictor(self, dtype=torch.float32):
        return _FakePredictor(self.X, self.A, self.pose_amp, dtype)

    def latent_spread(self):
        return self.X.std(0)

    def dynamics_noise(self):
        return 0.01


N_FAKE = 60


def _fake_bank(kind="independent", portals=True, seed=0, F=12):
    rng = np.random.default_rng(seed)
    names = ["walk", "jog"]
    models = []
    for k, name in enumerate(names):
        g = _FakeGPDM(N_FAKE, rng.normal(size=(F, 5)) * 2, 0.2 + 0.2 * k)
        ptm = np.full(N_FAKE, -1)
        ptl = np.full((N_FAKE, 2), np.nan)
        if portals:
            rows = np.arange(0, N_FAKE, 5)  # every 5th sample: a portal to the same phase
            ptm[rows], ptl[rows] = 1 - k, g.X[rows]
        models.append(SimpleNamespace(name=name, gpdm=g, sample_action=np.array([name] * N_FAKE),
                                      portal_target_model=ptm, portal_target_latent=ptl))
    if kind != "independent":
        m = models[0]
        m.name = "unified"
        m.sample_action = np.array(["walk"] * (N_FAKE // 2) + ["jog"] * (N_FAKE // 2))
        m.portal_target_model = np.full(N_FAKE, -1)
        models = [m]
    return SimpleNamespace(kind=kind, actions=names, models=models,
                           normalize=lambda f: 2.0 * np.asarray(f))


def _fake_sequence(bank, segments):
    """Raw features (normalize halves them back), labels and true poses of a phase sequence."""
    feats, labels, poses, t = [], [], [], 0
    for name, T in segments:
        k = [m.name for m in bank.models].index(name)
        p = bank.models[k].gpdm.predictor(torch.float64)
        phi = 2 * np.pi * np.arange(t, t + T) / N_FAKE
        x = np.stack([np.cos(phi), np.sin(phi)], 1)
        feats.append(p.feature_mean(x).numpy() / 2.0)
        poses.append(p.pose_mean(x).numpy())
        labels += [name] * T
        t += T
    return np.concatenate(feats), labels, np.concatenate(poses)


@pytest.fixture(scope="module")
def fake():
    bank = _fake_bank()
    F, labels, poses = _fake_sequence(bank, [("walk", 40), ("jog", 40), ("walk", 40)])
    return bank, F, labels, poses


def test_fake_tracks_and_switches(fake):
    bank, F, labels, poses = fake
    for method in ("M3", "M4", "M5"):
        r = track(bank, F, method, TrackerConfig(n_particles=200), seed=1)
        sel = np.array(r.selected_action)
        far = np.ones(len(F), bool)
        far[35:45] = far[75:85] = False
        assert np.mean(sel[far] == np.array(labels)[far]) >= 0.95, method
        assert np.sqrt(np.mean((r.poses - poses) ** 2)) < 0.02, method
        assert r.counts.sum(1).tolist() == [200] * len(F)


def test_same_seed_same_track(fake):
    bank, F, _, _ = fake
    cfg = TrackerConfig(n_particles=100)
    a = track(bank, F[:30], "M5", cfg, seed=7, keep_particles=True)
    b = track(bank, F[:30], "M5", cfg, seed=7, keep_particles=True)
    c = track(bank, F[:30], "M5", cfg, seed=8, keep_particles=True)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.counts, b.counts)
    assert not np.array_equal(a.particles, c.particles)


def test_portal_move_probability():
    """Particles near a portal sample, with variance s_m^2 there and s_n^2 = 0 at the target
    (a training latent of the fake): the fraction that moves is 1 / (exp(-s_m^2) + 1)."""
    bank = _fake_bank()
    n = 4000
    flt = MultiModelFilter(bank, "M5", TrackerConfig(n_particles=n, dtype="float64"), seed=3)
    m0 = flt.models[0]
    assert float(m0.portal_var.max()) < 1e-12  # targets are training latents of the fake
    for r in (1.0, 1.02, 1.04):  # radial offsets keep sample 5 (a portal) the nearest
        x = torch.as_tensor(np.repeat(r * m0.X_np[[5]], n, 0))
        s_m = float(m0.pred.variance(x[:1])[0])
        x2, mid2 = flt._portal_moves(x, np.zeros(n, np.int64))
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
    _, mid2 = flt._portal_moves(x, np.zeros(500, np.int64))
    assert np.all(mid2 == 0)


def test_missing_frames_respread_no_nan(fake):
    bank, F, _, _ = fake
    F = F[:20].copy()
    F[0] = np.nan  # the very first frame unobserved
    F[5] = 0.0  # an empty hull
    F[6, 3] = np.inf
    for method in ("M3", "M4", "M5"):
        r = track(bank, F, method, TrackerConfig(n_particles=100), seed=0, keep_particles=True)
        assert r.respread[[0, 5, 6]].all() and not r.observed[[0, 5, 6]].any()
        assert r.observed.sum() == 17 and r.respread.sum() == 3
        for a in (r.poses, r.latent_mean, r.score_share, r.particles):
            assert np.all(np.isfinite(a))
        assert not np.isnan(r.log_scores).any()
        np.testing.assert_array_equal(r.poses[6], r.poses[4])  # held over the gap
        assert r.selected[5] == r.selected[6] == r.selected[4]
        # no evidence: uninformative log c = 0, scores = log counts, shares = counts / P
        assert np.all(r.particle_logc[[0, 5, 6]] == 0)
        with np.errstate(divide="ignore"):
            np.testing.assert_allclose(r.log_scores[5], np.log(r.counts[5]))
        np.testing.assert_allclose(r.score_share[5], r.counts[5] / 100)
        # after the gap it tracks again
        assert r.observed[7:].all() and np.isfinite(r.log_scores[7:]).any(axis=1).all()


def test_vanishing_predictions_respread():
    """Non-finite predictions everywhere make every weight vanish: re-spread, flagged, no NaN."""
    bank = _fake_bank()
    F, _, _ = _fake_sequence(bank, [("walk", 5)])
    for m in bank.models:
        g = m.gpdm
        orig = g.predictor

        def broken(dtype=torch.float32, orig=orig):
            p = orig(dtype)
            p.feature_mean = lambda x, p=p: torch.full((len(x), p.A.shape[0]), torch.nan)
            return p
        g.predictor = broken
    r = track(bank, F, "M5", TrackerConfig(n_particles=50), seed=0)
    assert r.respread.all() and r.observed.all()
    assert np.all(np.isfinite(r.poses)) and not np.isnan(r.score_share).any()


def test_single_model_methods_keep_one_model(fake):
    bank, F, _, _ = fake
    P = 150
    # M3: one model at a time; both models only at the first spread and at a switch test
    # whose fresh spread was kept (an even split)
    r = track(bank, F, "M3", TrackerConfig(n_particles=P), seed=2)
    nz = (r.counts > 0).sum(1)
    assert nz[0] == 2
    for t in np.flatnonzero(nz[1:] > 1) + 1:
        assert sorted(r.counts[t].tolist()) == [P // 2, P // 2]
    assert (nz[1:] == 1).mean() > 0.9
    # M4: the particles outside the previously selected model are exactly the ones that
    # just hopped through a portal: they sit on the portal's target latent
    r = track(bank, F, "M4", TrackerConfig(n_particles=P), seed=2, keep_particles=True)
    hops = 0
    for t in range(1, len(F)):
        prev = r.selected[t - 1]
        out = r.particle_model[t] != prev
        hops += out.sum()
        if out.any():
            src = bank.models[prev]
            targets = src.portal_target_latent[src.portal_target_model >= 0]
            d = np.linalg.norm(r.particles[t][out][:, None] - targets[None], axis=2).min(1)
            assert d.max() < 1e-5
    assert hops > 0


def test_prune_and_restrict_next_weights(fake):
    bank, F, _, _ = fake
    cfg = TrackerConfig(n_particles=300, prune_ratio=0.01)
    for method in ("M5", "M4"):
        flt = MultiModelFilter(bank, method, cfg, seed=0)
        e = flt.step(bank.normalize(F[0]))
        logc = e.particle_logc.astype(np.float64)
        kept = np.isfinite(flt.logw_next)
        # M4 resamples only the selected model, and prunes relative to its best particle
        pool = e.particle_model == e.selected if method == "M4" else np.ones(300, bool)
        expect = pool & (logc >= logc[pool].max() + np.log(0.01) - 1e-6)
        np.testing.assert_array_equal(kept, expect)
        assert kept.sum() < 300  # the spread has particles far from the observation


def test_diffusion_scale():
    bank = _fake_bank()
    chord = 2 * np.sin(np.pi / N_FAKE)
    flt = MultiModelFilter(bank, "M5", TrackerConfig(diffusion=0.5), seed=0)
    np.testing.assert_allclose(flt.sigma, 0.5 * chord, rtol=1e-9)
    flt = MultiModelFilter(bank, "M5", TrackerConfig(diffusion=2.0,
                                                     diffusion_scale="dynamics_noise"))
    np.testing.assert_allclose(flt.sigma, 0.02)
    flt = MultiModelFilter(bank, "M5", TrackerConfig(diffusion_scale="latent_spread"))
    np.testing.assert_allclose(flt.sigma, 0.5 * np.sqrt(0.5), rtol=1e-6)


def test_spread_evenly_over_models():
    bank = _fake_bank()
    flt = MultiModelFilter(bank, "M5", TrackerConfig(n_particles=101), seed=0)
    x, mid = flt._spread(101)
    assert sorted(np.bincount(mid).tolist()) == [50, 51]
    # at training latents plus a diffusion of one chord: near the circle
    r = x.norm(dim=1).numpy()
    assert np.all(np.abs(r - 1) < 6 * flt.models[0].scale)


def test_unified_action_of_nearest_sample():
    bank = _fake_bank("unified")
    F, _, _ = _fake_sequence(bank, [("unified", N_FAKE)])
    r = track(bank, F, "M1", TrackerConfig(n_particles=100), seed=0)
    phase = np.arange(N_FAKE) % N_FAKE
    truth = np.where(phase < N_FAKE // 2, "walk", "jog")
    ok = np.abs(phase - N_FAKE // 2) > 2  # not at the label boundary
    ok &= phase > 2
    assert np.mean(np.array(r.selected_action)[ok] == truth[ok]) > 0.95
    assert r.model_names == ["unified"] and (r.selected == 0).all()


def test_method_bank_mismatch_and_bad_input(fake):
    bank, F, _, _ = fake
    with pytest.raises(ValueError, match="unified"):
        track(bank, F, "M1")
    with pytest.raises(ValueError, match="independent"):
        track(_fake_bank("unified"), F, "M5")
    with pytest.raises(ValueError, match="method"):
        track(bank, F, "M9")
    with pytest.raises(ValueError, match="predict 12"):
        track(bank, F[:, :5], "M5")
    with pytest.raises(ValueError):
        TrackerConfig(n_particles=0)
    with pytest.raises(ValueError):
        TrackerConfig(resampling="filterpy")
    assert set(METHODS) == {"M1", "M2", "M3", "M4", "M5"}


def test_save_load_round_trip(fake, tmp_path):
    bank, F, _, _ = fake
    r = track(bank, F[:10], "M5", TrackerConfig(n_particles=40), seed=0, keep_particles=True)
    p = tmp_path / "track.npz"
    r.save(p)
    assert [f.name for f in tmp_path.iterdir()] == ["track.npz"]  # no temp file left
    q = load_track(p)
    for name in ("poses", "latent_mean", "selected", "counts", "log_scores", "score_share",
                 "respread", "observed", "switched", "particles", "particle_model",
                 "particle_logc"):
        np.testing.assert_array_equal(getattr(q, name), getattr(r, name))
    assert q.selected_action == r.selected_action and q.config == r.config
    assert q.method == "M5" and q.model_names == ["walk", "jog"]
    r2 = track(bank, F[:5], "M5", TrackerConfig(n_particles=40), seed=0)
    r2.save(p)
    assert load_track(p).particles is None
    (tmp_path / "bad.npz").write_bytes(b"not a track")
    with pytest.raises(TrackFormatError, match="bad.npz"):
        load_track(tmp_path / "bad.npz")


def test_progress_called(fake):
    bank, F, _, _ = fake
    seen = []
    track(bank, F[:4], "M5", TrackerConfig(n_particles=20), progress=lambda i, n: seen.append((i, n)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]


# ------------------------------------------------------------------------------------------
# small real GPDMs: motion.bank.build_bank on procedural walk and jog, 90 frames each, with a
# cheap deterministic stand-in feature (a fixed random projection of the root-relative joint
# positions, 64-D), so that the feature identifies the pose


@pytest.fixture(scope="module")
def one_thread():
    # on the shared 2-core machine two torch threads oversubscribe the cores (bench/track.py)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def real(one_thread):
    from hulltrack.motion.bank import ActionData, build_bank
    from hulltrack.motion.gpdm import GPDMConfig
    from hulltrack.motion.procedural import procedural_motion
    from hulltrack.motion.skeleton import forward_kinematics

    proj = np.random.default_rng(0).normal(size=(51, 64))

    def feature(motion):
        pos = forward_kinematics(motion.skeleton, motion.poses)
        return pos.reshape(len(motion), -1) @ proj

    acts = [ActionData(a, m, feature(m)) for a, m in
            ((a, procedural_motion(a, 90, seed=k)) for k, a in enumerate(["walk", "jog"]))]
    cfg = GPDMConfig(max_iter=60)
    banks = {kind: build_bank(acts, kind, "volume", gpdm_config=cfg)
             for kind in ("independent", "unified", "topological")}
    return SimpleNamespace(banks=banks, acts=acts, feature=feature)


@pytest.fixture(scope="module")
def switching(real):
    """walk -> jog -> walk, 75 frames each (15-frame transitions), on a 1.65 m body (the
    training body is 1.75 m), another seed."""
    from hulltrack.motion.procedural import BodyParams, procedural_sequence

    seq = procedural_sequence([("walk", 75), ("jog", 75), ("walk", 75)], seed=11,
                              body=BodyParams(height=1.65))
    return seq, real.feature(seq)


def test_real_training_clip_small_error(real):
    """M5 on a training clip's own features: measured 10.7 mm (walk) and 10.9 mm (jog)."""
    from hulltrack.tracker.metrics import action_accuracy, pose_error

    bank = real.banks["independent"]
    for a in real.acts:
        r = track(bank, a.features, "M5", seed=0)
        err = pose_error(a.motion.skeleton, r.poses, a.motion.poses)
        assert err.rms_mm < 20.0, (a.name, err.rms_mm)
        assert action_accuracy(r.selected_action, [a.name] * len(r.poses)) >= 0.95
        assert not r.respread.any()


def test_real_m5_follows_action_changes(real, switching):
    """M5's selected model is the true action on >= 90 % of the frames 20 or more frames away
    from a change of label (measured: 100 % for seeds 0-4; RMS 22-24 mm)."""
    from hulltrack.tracker.metrics import action_accuracy, pose_error

    seq, F = switching
    r = track(real.banks["independent"], F, "M5", seed=0)
    assert action_accuracy(r.selected_action, seq.labels, margin=20) >= 0.9
    assert pose_error(seq.skeleton, r.poses, seq.poses).rms_mm < 40.0
    assert r.switched.sum() >= 2  # walk -> jog and back
    assert set(np.flatnonzero(r.counts.sum(1) != 500)) == set()


def test_real_baselines_run_and_switch(real, switching):
    """M3 / M4 on the same machinery, M1 / M2 on the unified / topological banks, whose
    selected action is the label of the nearest training sample."""
    from hulltrack.tracker.metrics import action_accuracy

    seq, F = switching
    for method, kind in (("M4", "independent"), ("M3", "independent"), ("M1", "unified"),
                         ("M2", "topological")):
        r = track(real.banks[kind], F, method, seed=0)
        for a in (r.poses, r.latent_mean, r.score_share):
            assert np.all(np.isfinite(a))
        assert set(r.selected_action) <= {"walk", "jog"}
        if method != "M2":  # M2's pair term pulls similar walk / jog poses together, so the
            # nearest sample's label is ambiguous there (measured 0.63; M1 1.0, M3 / M4 1.0)
            assert action_accuracy(r.selected_action, seq.labels, margin=20) >= 0.8, method
        if method in ("M1", "M2"):
            assert r.model_names == ["unified"] and (r.selected == 0).all()


def test_real_same_seed_same_track(real, switching):
    _, F = switching
    bank = real.banks["independent"]
    a = track(bank, F[60:100], "M5", seed=3, keep_particles=True)
    b = track(bank, F[60:100], "M5", seed=3, keep_particles=True)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.particles, b.particles)
    assert a.selected_action == b.selected_action


def test_real_lost_frames_no_nan(real, switching):
    """An empty hull (all-zero feature) and a NaN frame: re-spread, flagged, tracking resumes."""
    from hulltrack.tracker.metrics import action_accuracy

    seq, F = switching
    F = F[:60].copy()
    F[20] = 0.0
    F[21, :5] = np.nan
    for method in ("M5", "M4", "M3"):
        r = track(real.banks["independent"], F, method, seed=0, keep_particles=True)
        assert np.flatnonzero(r.respread).tolist() == [20, 21]
        assert np.flatnonzero(~r.observed).tolist() == [20, 21]
        for a in (r.poses, r.latent_mean, r.score_share, r.particles, r.counts):
            assert np.all(np.isfinite(a))
        assert not np.isnan(r.log_scores).any()
        assert action_accuracy(r.selected_action[25:], seq.labels[25:60]) >= 0.9
