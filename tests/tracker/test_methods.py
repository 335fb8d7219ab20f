"""The methods (``tracker.methods``) against the one registry, and ``TrackerConfig``."""

from __future__ import annotations

import pytest
import torch

from hulltrack.motion import registry
from hulltrack.tracker import METHODS, TrackerConfig
from hulltrack.tracker.resampling import SCHEMES


def test_every_registered_method_has_a_spec():
    assert tuple(METHODS) == registry.METHODS
    for name, spec in METHODS.items():
        assert spec.name == name and spec.bank_kind in registry.BANK_KINDS


def test_config_round_trip_and_dtype():
    cfg = TrackerConfig(n_particles=7, dtype="float64", resampling="residual", num_threads=None)
    assert TrackerConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.torch_dtype == torch.float64
    with pytest.raises(ValueError, match="bogus"):
        TrackerConfig.from_dict({**cfg.to_dict(), "bogus": 1})


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_every_registered_scheme_is_a_valid_config(name):
    assert TrackerConfig(resampling=name).resampling == name


@pytest.mark.parametrize("bad", [
    {"n_particles": 0}, {"resampling": "filterpy"}, {"diffusion_scale": "unit"},
    {"dtype": "float16"}, {"w_v": -1.0}, {"diffusion": float("nan")}, {"prune_ratio": 1.0},
    {"num_threads": 0}, {"switch_ratio": 1.0}, {"switch_window": 2},
])
def test_bad_config_rejected(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):  # the message names the field
        TrackerConfig(**bad)
