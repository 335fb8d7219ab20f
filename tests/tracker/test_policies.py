"""The methods' policies (``tracker.policies``): selection, the single-model restriction,
pruning (step 5) and M3's switch test, alone and inside the filter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hulltrack.tracker import METHODS, MultiModelFilter, TrackerConfig
from hulltrack.tracker.policies import (
    ArgmaxScore,
    CommitFromFreshSpread,
    Pruning,
    SingleModelRestriction,
    SwitchTest,
    policies_for,
)


def test_prune_and_restrict_next_weights(fake):
    bank, F, _, _ = fake
    for method, mass in (("M5", "global"), ("M4", "global"), ("M5", "markov")):
        cfg = TrackerConfig(n_particles=300, prune_ratio=0.01, model_mass=mass)
        flt = MultiModelFilter(bank, method, cfg, seed=0)
        e = flt.step(bank.normalize(F[0]))
        logc = e.particle_logc.astype(np.float64)
        kept = np.isfinite(flt.logw_next)
        mid = e.particle_model
        if mass == "markov":  # each model pruned relative to its own best particle
            best = np.array([logc[mid == k].max() for k in range(flt.M)])[mid]
            expect = logc >= best + np.log(0.01) - 1e-6
            assert all(kept[mid == k].any() for k in range(flt.M))
        else:
            # M4 resamples only the selected model, and prunes relative to its best particle
            pool = mid == e.selected if method == "M4" else np.ones(300, bool)
            expect = pool & (logc >= logc[pool].max() + np.log(0.01) - 1e-6)
        np.testing.assert_array_equal(kept, expect)
        assert kept.sum() < 300  # the spread has particles far from the observation


def test_pruning_relative_to_best():
    logw = np.array([0.0, np.log(0.2), np.log(0.09), np.log(0.11), -np.inf])
    Pruning(0.1)(logw)
    assert np.isfinite(logw).tolist() == [True, True, False, True, False]


def test_restriction_keeps_the_selected_model():
    logw = np.zeros(5)
    SingleModelRestriction()(logw, np.array([0, 0, 1, 1, 2]), 1)
    assert np.isfinite(logw).tolist() == [False, False, True, True, False]


def test_commit_from_fresh_spread_takes_the_best_particles_model():
    # model 0 has the larger summed score (many mediocre particles), model 1 the best particle
    mid = np.array([0, 0, 0, 0, 1])
    logc = np.log([0.3, 0.3, 0.3, 0.3, 0.5])
    scores = np.log([1.2, 0.5])
    assert ArgmaxScore().select(scores, mid, logc, fresh=True) == 0
    assert CommitFromFreshSpread().select(scores, mid, logc, fresh=True) == 1
    assert CommitFromFreshSpread().select(scores, mid, logc, fresh=False) == 0


@pytest.mark.parametrize("name", sorted(METHODS))
def test_policies_follow_the_spec(name):
    spec = METHODS[name]
    p = policies_for(spec, TrackerConfig())
    assert (p.restriction is not None) == spec.single_model
    assert isinstance(p.selection, CommitFromFreshSpread) == spec.single_model
    assert (p.switch is not None) == spec.respread_switch
    assert policies_for(spec, TrackerConfig(prune_ratio=0.0)).pruning is None


def test_no_evidence_no_pruning():
    p = policies_for(METHODS["M4"], TrackerConfig())
    logc = np.zeros(4)
    assert np.isfinite(p.next_log_weights(logc, np.array([0, 0, 1, 1]), 1, evidence=False)).all()


class _StubSpace:
    """A state space whose fresh spread puts half the particles in each of two models, with
    given log likelihoods; it counts the spreads."""

    def __init__(self, fresh_logc: np.ndarray) -> None:
        self.fresh_logc = fresh_logc
        self.spreads = 0

    def spread(self, n, rng):
        self.spreads += 1
        return torch.ones(n, 1), np.repeat([0, 1], n // 2)

    def log_weight(self, x, mid, f):
        return self.fresh_logc.copy()


def _frame(test: SwitchTest, ssm: _StubSpace, D: float):
    """One frame of 4 particles in model 0 whose best dissimilarity is D."""
    x, mid = torch.zeros(4, 1), np.zeros(4, np.int64)
    logc = np.array([-D, -D - 1, -D - 2, -D - 3])
    return test(ssm, np.random.default_rng(0), x, mid, logc, np.zeros(1))


def test_switch_test_on_degraded_fit():
    better = _StubSpace(np.array([-9.0, -9.0, -0.5, -9.0]))  # model 1 holds the best particle
    t = SwitchTest(ratio=1.5, window=15)
    for _ in range(3):  # the reference: D = 1
        _, mid, _ = _frame(t, better, 1.0)
        assert (mid == 0).all()
    assert better.spreads == 0 and list(t.history) == [1.0, 1.0, 1.0]
    _frame(t, better, 1.4)  # not degraded (1.4 < 1.5 x 1)
    assert better.spreads == 0
    _, mid, logc = _frame(t, better, 2.0)  # degraded: the fresh spread wins
    assert better.spreads == 1 and len(t.history) == 0
    assert np.isfinite(logc).tolist() == [False, False, True, True]  # the winner's model only
    # a failed test on a degraded frame keeps the particles and leaves the reference
    worse = _StubSpace(np.full(4, -50.0))
    t = SwitchTest(ratio=1.5, window=15)
    for _ in range(3):
        _frame(t, worse, 1.0)
    for _ in range(2):
        _, mid, logc = _frame(t, worse, 3.0)
        assert (mid == 0).all() and logc[0] == -3.0
    assert worse.spreads == 2 and list(t.history) == [1.0, 1.0, 1.0]


def test_switch_test_runs_every_window_frames():
    worse = _StubSpace(np.full(4, -50.0))
    t = SwitchTest(ratio=1.5, window=5)
    for _ in range(12):
        _frame(t, worse, 1.0)  # never degraded
    assert worse.spreads == 2  # at frames 5 and 10
    assert len(t.history) == 5  # the routine tests' frames count as normal ones


def test_m3_switch_test_in_the_filter(fake):
    """M3 on walk -> jog: the test re-spreads and the filter moves to jog."""
    bank, F, _, _ = fake
    flt = MultiModelFilter(bank, "M3", TrackerConfig(n_particles=150), seed=2)
    sel = [flt.step(bank.normalize(f)).selected_action for f in F[:80]]
    assert isinstance(flt.policies.switch, SwitchTest)
    assert sel[30] == "walk" and sel[70] == "jog"


def test_reset_gives_fresh_policies(fake):
    bank, F, _, _ = fake
    flt = MultiModelFilter(bank, "M3", TrackerConfig(n_particles=50), seed=0)
    for f in F[:10]:
        flt.step(bank.normalize(f))
    assert len(flt.policies.switch.history) > 0
    flt.reset(0)
    assert len(flt.policies.switch.history) == 0 and flt.policies.switch.since_test == 0

