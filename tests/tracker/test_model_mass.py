"""M5's model masses (``policies.MarkovModelMass``), the per-model resampling it drives
(``BankStateSpace.resample_within`` / ``propagate(counts=...)``), the mixture estimate and the
pose labels of an independent bank's path samples."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.tracker import TrackerConfig
from hulltrack.tracker.likelihood import normalize_log_weights
from hulltrack.tracker.policies import MarkovModelMass
from hulltrack.tracker.smc import MultiModelFilter, track
from hulltrack.tracker.state_space import BankStateSpace
from tests.tracker.fakes import fake_bank


def _logw_with_masses(masses, per_model, rng):
    """Sorted mid and log weights whose per-model sums are ``masses`` (random within)."""
    mid = np.repeat(np.arange(len(masses)), per_model)
    logw = rng.normal(size=len(mid))
    for k, m in enumerate(masses):
        sel = mid == k
        logw[sel] += np.log(m) - normalize_log_weights(logw[sel])[1]
    return logw, mid


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(1e-6, 1.0), min_size=2, max_size=6),
       st.floats(0.01, 0.45), st.floats(0.0, 1.0), st.integers(50, 600))
def test_allocation_counts_floor_and_prediction(masses, rate, share, P):
    M = len(masses)
    mass = MarkovModelMass(M, P, rate, share)
    logw, mid = _logw_with_masses(masses, [7] * M, np.random.default_rng(0))
    counts = mass.allocate(logw, mid)
    assert counts.sum() == P and counts.min() >= mass.floor
    assert mass.floor == min(int(np.ceil(share * P / M)), P // M)
    pi = np.asarray(masses) / np.sum(masses)
    pred = (1 - rate) * pi + rate * (1 - pi) / (M - 1)  # the Markov switching prior
    np.testing.assert_allclose(np.exp(mass.log_pred), pred, rtol=1e-9)
    assert np.exp(mass.log_pred).min() >= rate / (M - 1) * (1 - pi.max()) - 1e-12
    # above the floors the counts follow the masses to within one particle
    free = P - mass.floor * M
    assert np.all(np.abs(counts - mass.floor - free * pi) <= 1.0 + 1e-9)


def test_log_prior_makes_model_sums_the_predicted_masses():
    mass = MarkovModelMass(3, 30, 0.1, 0.2)
    logw, mid = _logw_with_masses([0.7, 0.2, 0.1], [10, 10, 10], np.random.default_rng(1))
    mass.allocate(logw, mid)
    mid2 = np.array([0] * 4 + [1] * 20 + [2] * 6)
    prior = mass.log_prior(mid2)
    # uniform likelihoods: each model's summed weight is its predicted mass, whatever its count
    sums = [np.exp(prior[mid2 == k]).sum() for k in range(3)]
    np.testing.assert_allclose(sums, np.exp(mass.log_pred), rtol=1e-12)
    mass.reset()
    np.testing.assert_allclose(np.exp(mass.log_pred), 1 / 3)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 5), st.integers(2, 12), st.floats(0.0, 1.0))
def test_evidence_weights_sum_to_each_models_unjumped_mean(seed, M, n, share):
    """Closed form: a model's summed weight is n_k times the mean c of its unjumped particles;
    a model whose particles all jumped, or none, keeps its own sum."""
    rng = np.random.default_rng(seed)
    mid = np.repeat(np.arange(M), n)
    logc = rng.normal(scale=3.0, size=len(mid))
    jumped = rng.random(len(mid)) < share
    out = MarkovModelMass.evidence_weights(logc, mid, jumped)
    for k in range(M):
        inm = mid == k
        unj = inm & ~jumped
        got = normalize_log_weights(out[inm])[1]
        if 0 < unj.sum() < inm.sum():
            want = np.log(inm.sum()) + normalize_log_weights(logc[unj])[1] - np.log(unj.sum())
            assert np.isinf(out[inm & jumped]).all()
        else:
            want = normalize_log_weights(logc[inm])[1]
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_evidence_weights_of_a_bank_with_an_empty_model():
    """A model with no particles on the frame (portal moves can empty a floor) is no error."""
    mid = np.array([1, 1, 1, 2, 2])
    jumped = np.array([True, False, False, False, False])
    with np.errstate(all="raise"):
        out = MarkovModelMass.evidence_weights(np.zeros(5), mid, jumped)
    np.testing.assert_allclose(out, [-np.inf, np.log(1.5), np.log(1.5), 0.0, 0.0])


def test_the_masses_come_from_the_unjumped_particles(fake):
    """With ``mass_evidence="unjumped"`` step 4's scores are the models' log masses from the
    particles that did not jump; the track's poses come from all of them, so "all" differs
    only where a jump happened."""
    bank, F, _, _ = fake
    base = {"n_particles": 120, "jump_share": 0.3}
    flt = MultiModelFilter(bank, "M5", TrackerConfig(mass_evidence="unjumped", **base), seed=3)
    seen = 0
    for f in F[:25]:
        est = flt.step(bank.normalize(f))
        jumped = flt._jumped
        if jumped is None or not jumped.any():
            continue
        seen += 1
        logc = est.particle_logc.astype(np.float64)
        want = flt.ssm.model_scores(est.particle_model, MarkovModelMass.evidence_weights(
            logc, est.particle_model, jumped))
        np.testing.assert_allclose(est.log_scores, want, rtol=1e-5, atol=1e-4)
    assert seen > 10
    a = track(bank, F, "M5", TrackerConfig(mass_evidence="unjumped", **base), seed=3)
    b = track(bank, F, "M5", TrackerConfig(mass_evidence="all", **base), seed=3)
    assert not np.allclose(a.log_scores, b.log_scores)
    c = track(bank, F, "M5", TrackerConfig(mass_evidence="unjumped", n_particles=120,
                                           jump_share=0.0), seed=3)
    d = track(bank, F, "M5", TrackerConfig(mass_evidence="all", n_particles=120,
                                           jump_share=0.0), seed=3)
    np.testing.assert_array_equal(c.poses, d.poses)  # no jumps: the same filter


def test_resample_within_keeps_counts_and_models():
    ssm = BankStateSpace(fake_bank(), TrackerConfig(), portals=True)
    rng = np.random.default_rng(2)
    mid = np.array([0] * 6 + [1] * 4)
    logw = np.log([1, 1, 1, 1, 1, 5, 1, 1, 1, 1.0])
    anc, new = ssm.resample_within(logw, mid, np.array([3, 7]), rng)
    assert len(anc) == 10 and not new.any()
    assert np.all(mid[anc[:3]] == 0) and np.all(mid[anc[3:]] == 1)
    # a model whose weights all vanished is reported for a fresh spread
    logw[6:] = -np.inf
    anc, new = ssm.resample_within(logw, mid, np.array([4, 6]), rng)
    assert len(anc) == 4 and new.tolist() == [0, 6]
    x, _ = ssm.spread(10, rng)
    x2, mid2 = ssm.propagate(x, mid, logw, rng, counts=np.array([4, 6]))
    assert np.bincount(mid2, minlength=2).tolist() == [4, 6]
    assert np.all(np.diff(mid2) >= 0) and np.isfinite(x2.numpy()).all()


def test_markov_m5_keeps_every_model_alive_and_selects_by_mass(fake):
    bank, F, labels, _ = fake
    cfg = TrackerConfig(n_particles=200, min_share=0.2)
    r = track(bank, F, "M5", cfg, seed=0)
    # the counts are taken after the portal moves, which may take some of a floor away, but
    # no model is ever emptied (with "global" the jog model is, see below)
    assert r.counts.min() > 0
    assert np.all(r.selected == np.argmax(r.log_scores, axis=1))
    np.testing.assert_allclose(r.score_share.sum(axis=1), 1.0, rtol=1e-9)
    acc = np.mean(np.array(r.selected_action) == np.array(labels))
    assert acc > 0.9


def test_global_mass_is_the_papers_m5(fake):
    """model_mass="global": one resampling over all particles (a model may lose them all)."""
    bank, F, _, _ = fake
    cfg = TrackerConfig(n_particles=200, model_mass="global", estimate="selected")
    flt = MultiModelFilter(bank, "M5", cfg, seed=0)
    assert flt.policies.mass is None
    r = track(bank, F, "M5", cfg, seed=0)
    assert r.counts.min() == 0


def test_mixture_equals_selected_when_one_model_holds_the_mass(fake):
    bank, F, _, _ = fake
    base = {"n_particles": 100, "model_mass": "global"}
    a = track(bank, F[:30], "M5", TrackerConfig(estimate="selected", **base), seed=4)
    b = track(bank, F[:30], "M5", TrackerConfig(estimate="mixture", **base), seed=4)
    one = a.score_share.max(axis=1) > 1 - 1e-9
    assert one.any()
    np.testing.assert_allclose(a.poses[one], b.poses[one], atol=1e-6)
    # and in between it is the share-weighted average of the models' poses
    mixed = ~one & (a.score_share.min(axis=1) > 1e-3)
    if mixed.any():
        assert not np.allclose(a.poses[mixed], b.poses[mixed])


def test_pose_labels_name_path_samples_by_the_nearer_end():
    from types import SimpleNamespace

    from hulltrack.motion.bank.portals import PathRecord
    from hulltrack.motion.bank.records import ModelBank

    rec = PathRecord(id=0, source="walk", target="jog", i=3, j=5, n_synth=4, model=1,
                     other_model=0, samples=(2, 6), end_in_model=5, end_in_other=3)
    m = SimpleNamespace(name="jog", sample_action=np.array(["jog"] * 6),
                        sample_path=np.array([-1, -1, 0, 0, 0, 0]),
                        sample_path_index=np.array([-1, -1, 1, 2, 3, 4]))
    bank = SimpleNamespace(models=[m], paths=[rec])
    labels = ModelBank.pose_labels(bank, 0)  # rows 1..4 of a 6-row path: fractions 0.2..0.8
    assert labels.tolist() == ["jog", "jog", "walk", "walk", "jog", "jog"]


@pytest.mark.parametrize("bad", [{"switch_rate": 0.0}, {"switch_rate": 0.5},
                                 {"min_share": 1.5}, {"model_mass": "x"},
                                 {"estimate": "x"}, {"action_label": "x"},
                                 {"mass_evidence": "x"}])
def test_config_refuses(bad):
    with pytest.raises(ValueError):
        TrackerConfig(**bad)
