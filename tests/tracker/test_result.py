"""``TrackResult.to_dict`` / ``from_dict`` and the collectors: ``track`` is the loop of
``MultiModelFilter.step`` with every frame's estimate collected."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.tracker import MultiModelFilter, TrackerConfig, TrackResult, track
from hulltrack.tracker.likelihood import observation_ok
from tests.tracker.fakes import assert_same_track


def test_track_is_the_collected_steps(fake):
    bank, F, _, _ = fake
    F = F[:12].copy()
    F[4] = 0.0  # a frame without observation
    cfg = TrackerConfig(n_particles=60)
    r = track(bank, F, "M4", cfg, seed=5, keep_particles=True)
    flt = MultiModelFilter(bank, "M4", cfg, seed=5)
    for t, f in enumerate(F):
        e = flt.step(bank.normalize(f) if observation_ok(f) else None)
        np.testing.assert_array_equal(r.poses[t], e.pose)
        np.testing.assert_array_equal(r.particles[t], e.particles)
        np.testing.assert_array_equal(r.particle_model[t], e.particle_model)
        np.testing.assert_array_equal(r.counts[t], e.counts)
        assert (r.selected_action[t], r.observed[t], r.respread[t]) == (
            e.selected_action, e.observed, e.respread)
    assert r.particles.dtype == np.float32 and r.particle_model.dtype == np.int16
    assert r.config == cfg.to_dict() and r.n_frames == 12


@pytest.mark.parametrize("keep", [True, False])
def test_dict_round_trip(fake, keep):
    bank, F, _, _ = fake
    r = track(bank, F[:6], "M5", TrackerConfig(n_particles=30), seed=0, keep_particles=keep)
    assert r.has_particles == keep
    assert_same_track(r, TrackResult.from_dict(r.to_dict()))


def test_from_dict_rejects_bad_entries(fake):
    bank, F, _, _ = fake
    d = track(bank, F[:3], "M5", TrackerConfig(n_particles=20), keep_particles=True).to_dict()
    with pytest.raises(ValueError, match="particle"):
        TrackResult.from_dict({**d, "particle_logc": None})
    with pytest.raises(KeyError, match="poses"):
        TrackResult.from_dict({k: v for k, v in d.items() if k != "poses"})
    with pytest.raises(ValueError, match="extra"):
        TrackResult.from_dict({**d, "extra": 1})
