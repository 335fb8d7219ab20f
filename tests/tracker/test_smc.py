"""The loop (``tracker.smc``): tracking on fake circle models with closed forms, and with
small real GPDMs fitted on procedural walk / jog."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hulltrack.motion.threads import torch_threads
from hulltrack.tracker import TrackerConfig, track
from tests.tracker.fakes import N_FAKE, fake_bank, fake_sequence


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
        if method == "M5":  # MarkovModelMass: a re-spread resets the masses to even ones
            M = r.counts.shape[1]
            np.testing.assert_allclose(r.score_share[[0, 5, 6]], 1.0 / M)
            np.testing.assert_allclose(np.exp(r.particle_logc[5]),
                                       1.0 / (M * r.counts[5][r.particle_model[5]]), rtol=1e-5)
        else:
            # no evidence: uninformative log c = 0, scores = log counts, shares = counts / P
            assert np.all(r.particle_logc[[0, 5, 6]] == 0)
            with np.errstate(divide="ignore"):
                np.testing.assert_allclose(r.log_scores[5], np.log(r.counts[5]))
            np.testing.assert_allclose(r.score_share[5], r.counts[5] / 100)
        # after the gap it tracks again
        assert r.observed[7:].all() and np.isfinite(r.log_scores[7:]).any(axis=1).all()


def test_vanishing_predictions_respread():
    """Non-finite predictions everywhere make every weight vanish: re-spread, flagged, no NaN."""
    bank = fake_bank()
    F, _, _ = fake_sequence(bank, [("walk", 5)])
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


def test_oracle_holds_the_particles_in_the_given_model(fake):
    """The budget's oracle-selection track: every particle in the held model at every frame
    that has one, even against the frame's evidence; a frame without (-1) is M5's own."""
    bank, F, labels, _ = fake
    names = [m.name for m in bank.models]
    hold = np.array([names.index(a) for a in labels])
    hold[50:60] = names.index("walk")  # against the evidence: jog frames held in walk
    hold[100:] = -1
    r = track(bank, F, "M5", TrackerConfig(n_particles=100), seed=3, oracle=hold,
              keep_particles=True)
    assert np.array_equal(r.selected[:100], hold[:100])
    for t in range(100):
        assert np.all(r.particle_model[t] == hold[t]), t
    sel = np.array(r.selected_action)
    assert np.all(sel[50:60] == "walk") and np.mean(sel[105:] == np.array(labels)[105:]) > 0.9
    with pytest.raises(ValueError, match="oracle has"):
        track(bank, F, "M5", TrackerConfig(n_particles=100), oracle=hold[:10])
    with pytest.raises(ValueError, match="oracle model indices"):
        track(bank, F, "M5", TrackerConfig(n_particles=100), oracle=np.full(len(F), 7))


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


def test_unified_action_of_nearest_sample():
    bank = fake_bank("unified")
    F, _, _ = fake_sequence(bank, [("unified", N_FAKE)])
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
        track(fake_bank("unified"), F, "M5")
    with pytest.raises(ValueError, match="method"):
        track(bank, F, "M9")
    with pytest.raises(ValueError, match="trained on 12"):
        track(bank, F[:, :5], "M5")
    # a normalization that gives other values than the models predict is the bank's fault
    odd = type(bank)(**{**vars(bank), "normalize": lambda f: np.asarray(f)[..., :7]})
    with pytest.raises(ValueError, match="after normalization.*predict 12"):
        track(odd, F, "M5")


def test_progress_and_collectors_see_every_frame(fake):
    bank, F, _, _ = fake
    seen, frames = [], []
    extra = SimpleNamespace(collect=lambda t, e: frames.append((t, e.selected)),
                            fields=dict)
    r = track(bank, F[:4], "M5", TrackerConfig(n_particles=20),
              progress=lambda i, n: seen.append((i, n)), collectors=[extra])
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert frames == list(enumerate(r.selected.tolist()))


def test_thread_count_restored(fake):
    bank, F, _, _ = fake
    with torch_threads(2):
        track(bank, F[:3], "M5", TrackerConfig(n_particles=20, num_threads=1))
        assert torch.get_num_threads() == 2


# ------------------------------------------------------------------------------------------
# small real GPDMs: motion.bank.build_bank on procedural walk and jog, 90 frames each, with a
# cheap deterministic stand-in feature (a fixed random projection of the root-relative joint
# positions, 64-D), so that the feature identifies the pose


@pytest.fixture(scope="module")
def one_thread():
    # on the shared 2-core machine two torch threads oversubscribe the cores (bench/track.py)
    with torch_threads(1):
        yield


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


def test_real_refinement_changes_the_estimate_only(real, switching):
    """Step 4's refinement (``TrackerConfig.refine_steps``) moves the reported latent and pose
    and nothing else: particles, model masses, selection and re-spreads are bit-identical with
    and without it (same seed)."""
    from hulltrack.tracker import TrackerConfig

    _, F = switching
    bank = real.banks["independent"]
    a = track(bank, F[:60], "M5", TrackerConfig(), seed=2, keep_particles=True)
    b = track(bank, F[:60], "M5", TrackerConfig(refine_steps=5), seed=2, keep_particles=True)
    for name in ("particles", "particle_model", "selected", "respread", "score_share"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    moved = np.linalg.norm(a.latent_mean - b.latent_mean, axis=1)
    assert (moved > 1e-6).mean() > 0.5
    assert not np.array_equal(a.poses, b.poses)


def test_real_feature_optimum_recovers_training_frames(real):
    """The error budget's feature optimum (``tracker.budget.feature_optimum``): on a training
    clip's own features the latent Eq. 1 likes best is that frame's own region, so its pose is
    near the truth, in the clip's own model; a frame without evidence gets NaN and -1; same
    seed, same answer."""
    from hulltrack.tracker.budget import feature_optimum
    from hulltrack.tracker.metrics import pose_error

    bank = real.banks["independent"]
    for k, a in enumerate(real.acts):
        F = bank.normalize(a.features[:30]).copy()
        F[5] = 0.0
        poses, model, action = feature_optimum(bank, F)
        assert model[5] == -1 and np.isnan(poses[5]).all() and action[5] == ""
        ok = model >= 0
        assert (model[ok] == k).mean() >= 0.9
        assert (action[ok] == a.name).mean() >= 0.9
        assert pose_error(a.motion.skeleton, poses[ok], a.motion.poses[:30][ok]).rms_mm < 25.0
        again, _, _ = feature_optimum(bank, F)
        np.testing.assert_array_equal(np.nan_to_num(poses), np.nan_to_num(again))


def test_bank_training_poses_are_its_real_frames(real):
    """``ModelBank.training_poses``: the heading-free poses every model was trained on,
    exactly (from the pose GP's stored factors), in model order, without the synthesized
    path samples the independent models also hold."""
    from hulltrack.motion.bank.building import heading_free

    want = np.concatenate([heading_free(a.motion.poses) for a in real.acts])
    for kind in ("independent", "unified"):
        bank = real.banks[kind]
        poses, labels = bank.training_poses()
        np.testing.assert_allclose(poses, want, atol=1e-8)
        assert list(labels) == ["walk"] * 90 + ["jog"] * 90
    assert sum(m.n_samples for m in real.banks["independent"].models) > 180  # path samples


def test_track_budget_of_a_perfect_track_on_training_frames(real):
    """``tracker.budget.track_budget`` (``evaluate --budget``): on training frames the nearest
    training pose is the frame itself and the model floor is near it; a track that is the
    truth has no error, so the filter's step is minus the feature optimum; the steps are the
    differences along the chain; a frame without evidence and one whose action has no model
    are left out of every figure; naming counts the frames away from the change of label."""
    from hulltrack.tracker.budget import BUDGET_FIGURES, track_budget

    bank = real.banks["independent"]
    walk, jog = real.acts
    poses = np.concatenate([walk.motion.poses[:30], jog.motion.poses[:30]])
    F = bank.normalize(np.concatenate([walk.features[:30], jog.features[:30]]))
    F[3] = 0.0  # no evidence
    labels = ["walk"] * 30 + ["jog"] * 30
    selected = list(labels)
    labels[50] = "wave"  # an action the bank has no model of
    skel = walk.motion.skeleton
    b = track_budget(bank, skel, poses, F, poses, selected, labels)
    assert (b["frames"], b["frames_left_out"]) == (58, 2)
    for k in BUDGET_FIGURES:
        assert np.isnan(b["per_frame_mm"][k][[3, 50]]).all()
        assert np.isfinite(np.delete(b["per_frame_mm"][k], [3, 50])).all()
    rms = b["rms_mm"]
    assert rms["nearest_training_pose"] < 1e-3 and rms["track"] < 1e-3
    assert rms["model_floor"] < 5.0
    assert rms["model_floor"] < rms["feature_optimum"] < 25.0
    s = b["steps_mm"]
    assert s["model"] == pytest.approx(rms["model_floor"] - rms["nearest_training_pose"])
    assert s["features"] == pytest.approx(rms["feature_optimum"] - rms["model_floor"])
    assert s["filter"] == pytest.approx(rms["track"] - rms["feature_optimum"])
    assert b["naming_away"]["nearest_training_pose"] == 1.0
    assert b["naming_away"]["track"] == 1.0
    assert b["naming_away"]["feature_optimum"] >= 0.9
    # per joint: the RMS over frames and joints is the root of the mean square over joints
    from hulltrack.motion.skeleton import JOINTS

    for k in BUDGET_FIGURES:
        joint = b["per_joint_mm"][k]
        assert list(joint) == list(JOINTS)
        assert np.sqrt(np.mean(np.square(list(joint.values())))) == pytest.approx(
            rms[k], rel=1e-6, abs=1e-3)
    assert max(b["per_joint_mm"]["track"].values()) < 1e-3
    # without labels: every frame with evidence counts, and nothing is said of naming
    unlabelled = track_budget(bank, skel, poses, F, poses, selected)
    assert (unlabelled["frames"], unlabelled["naming_away"]) == (59, None)
    with pytest.raises(ValueError, match="59 features"):
        track_budget(bank, skel, poses, F[1:], poses, selected)
