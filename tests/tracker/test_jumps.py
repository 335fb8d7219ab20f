"""Step 2's evidence jumps (``BankStateSpace.evidence_jumps``, ``TrackerConfig.jump_share``):
Eq. 1 at fixed points equals Eq. 1 at particles there, the jumps land where the frame's
evidence is, keep every model's count, touch only the models they may, and keep the seed's
track."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.tracker import TrackerConfig, track
from hulltrack.tracker.likelihood import ModelLikelihood
from hulltrack.tracker.state_space import BankStateSpace
from tests.tracker.fakes import assert_same_track, fake_bank


@pytest.fixture(scope="module")
def fused(small_gpdm):
    g, feats = small_gpdm
    return ModelLikelihood(g.predictor(dtype=torch.float64), dtype=torch.float64), g, feats


@settings(max_examples=10, deadline=None)
@given(frame=st.integers(0, 39), shift=st.floats(0.0, 0.5), seed=st.integers(0, 99),
       w=st.floats(0.1, 4.0))
def test_fixed_points_score_as_the_particles_would(fused, frame, shift, seed, w):
    """The fused form's precomputed points give Eq. 1's log c, for one frame and for the best
    of candidate frames (a turned hull)."""
    lik, g, feats = fused
    rng = np.random.default_rng(seed)
    x = torch.as_tensor(np.asarray(g.X)[::3] + shift * rng.normal(size=(14, 3)))
    fixed = lik.at_points(x)
    np.testing.assert_allclose(fixed.log_c(feats[frame], w, w), lik.log_c(x, feats[frame], w, w),
                               rtol=1e-10, atol=1e-8)
    cands = feats[[frame, (frame + 7) % 40, (frame + 20) % 40]]
    np.testing.assert_allclose(fixed.log_c(cands, w, w), lik.log_c(x, cands, w, w),
                               rtol=1e-10, atol=1e-8)


def test_fixed_points_without_the_fused_form():
    """A predictor without the fused fields (the fake circle) scores fixed points as
    ``log_c`` does."""
    bank = fake_bank()
    lik = ModelLikelihood(bank.models[0].gpdm.predictor(torch.float64), dtype=torch.float64)
    assert not lik.fused
    x = torch.as_tensor(bank.models[0].gpdm.X[::4] * 1.01)
    f = np.random.default_rng(0).normal(size=12)
    np.testing.assert_allclose(lik.at_points(x).log_c(f), lik.log_c(x, f), rtol=1e-12)
    F = np.random.default_rng(1).normal(size=(3, 12))
    np.testing.assert_allclose(lik.at_points(x).log_c(F), lik.log_c(x, F), rtol=1e-12)


def _particles(ssm: BankStateSpace, n: int, rng: np.random.Generator):
    return ssm.spread(n, rng)


def test_jumps_land_on_the_frames_latent_and_keep_the_counts():
    """With every particle jumping, no diffusion and a sharp Eq. 1 on a frame that is the
    predicted feature at training latent 17 of model 0, model 0's particles all land on it,
    and model 1's on its own training latents (a jump never leaves its model)."""
    bank = fake_bank()
    cfg = TrackerConfig(n_particles=300, dtype="float64", jump_share=1.0, jump_models="all",
                        diffusion=0.0, sharpness=200.0)
    ssm = BankStateSpace(bank, cfg, portals=False)
    rng = np.random.default_rng(0)
    x, mid = _particles(ssm, 300, rng)
    m0 = ssm.models[0]
    f = m0.pred.feature_mean(m0.X[[17]]).numpy()[0]
    x2, jumped = ssm.evidence_jumps(x, mid, f, rng)
    assert jumped.all()
    np.testing.assert_allclose(x2[torch.as_tensor(mid == 0)].numpy(),
                               np.repeat(m0.X_np[[17]], (mid == 0).sum(), 0), atol=1e-12)
    d = torch.cdist(x2[torch.as_tensor(mid == 1)], ssm.models[1].X).min(dim=1).values
    assert float(d.max()) < 1e-12


@settings(max_examples=15, deadline=None)
@given(share=st.floats(0.05, 0.95), seed=st.integers(0, 999))
def test_only_the_selected_models_particles_jump(share, seed):
    """``only=k`` leaves every other model's particles where they were, and about ``share`` of
    model k's jump (binomial bounds)."""
    bank = fake_bank()
    cfg = TrackerConfig(n_particles=400, dtype="float64", jump_share=share)
    ssm = BankStateSpace(bank, cfg, portals=False)
    rng = np.random.default_rng(seed)
    x, mid = _particles(ssm, 400, rng)
    f = rng.normal(size=12)
    x2, jumped = ssm.evidence_jumps(x, mid, f, rng, only=1)
    assert not jumped[mid != 1].any()
    assert torch.equal(x2[torch.as_tensor(mid != 1)], x[torch.as_tensor(mid != 1)])
    n = int((mid == 1).sum())
    assert abs(jumped.sum() - share * n) <= 5 * np.sqrt(n * share * (1 - share)) + 1
    moved = (x2 != x).any(dim=1).numpy()
    assert np.array_equal(moved, jumped)


def test_jumps_change_the_track_and_the_seed_gives_it(fake):
    """The default jumps move the track off the dynamics-only one; with jumps the same seed
    gives the same track, and a jumping filter still names the fake's walk -> jog -> walk."""
    bank, F, labels, _poses = fake
    a = track(bank, F, "M5", TrackerConfig(n_particles=150, dtype="float64", jump_share=0.0),
              seed=4)
    cfg = TrackerConfig(n_particles=150, dtype="float64")
    assert cfg.jump_share > 0
    c, d = track(bank, F, "M5", cfg, seed=4), track(bank, F, "M5", cfg, seed=4)
    assert_same_track(c, d)
    assert not np.array_equal(a.poses, c.poses)
    names = np.asarray(c.model_names)[c.selected]
    assert np.mean(names == np.asarray(labels)) > 0.8


def test_no_jumps_with_a_tracked_heading():
    """With ``heading="track"`` the jumps are off (``tracker.smc``): the track is that of
    jump_share 0, bit for bit."""
    from tests.tracker.fakes import fake_sequence
    from tests.tracker.test_heading import VOLUME_DIM

    bank = fake_bank(F=VOLUME_DIM)
    F, _, _ = fake_sequence(bank, [("walk", 20), ("jog", 20)])
    runs = [track(bank, F, "M5", TrackerConfig(n_particles=100, heading="track", jump_share=j),
                  seed=2) for j in (0.0, 0.5)]
    for k in ("poses", "heading", "selected"):
        np.testing.assert_array_equal(getattr(runs[0], k), getattr(runs[1], k))


@pytest.mark.parametrize("bad", [{"jump_share": -0.1}, {"jump_share": 1.01},
                                 {"jump_share": float("nan")}, {"jump_models": "some"}])
def test_config_rejects_bad_jumps(bad):
    with pytest.raises(ValueError, match="jump_"):
        TrackerConfig(**bad)
