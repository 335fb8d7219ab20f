"""The GPDM file (tools/io/gpdm_file.py): round trip, format and version checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hulltrack.motion.gpdm import GPDMConfig, fit_gpdm
from hulltrack.tools.io.gpdm_file import (
    FORMAT,
    FORMAT_VERSION,
    GPDMFormatError,
    file_dict,
    gpdm_bytes,
    load_gpdm,
    save_gpdm,
)


@pytest.fixture(scope="module")
def model():
    """A small GPDM with features, in two sequences."""
    rng = np.random.default_rng(1)
    ph = 2 * np.pi * np.arange(40) / 20.0
    z = np.stack([np.cos(ph), np.sin(ph)], 1)
    poses = np.tanh(z @ rng.standard_normal((2, 12))) + 0.01 * rng.standard_normal((40, 12))
    feats = z @ rng.standard_normal((2, 30)) + 0.02 * rng.standard_normal((40, 30))
    gpdm, _ = fit_gpdm([poses[:25], poses[25:]], [feats[:25], feats[25:]],
                       GPDMConfig(max_iter=10))
    return gpdm


def test_save_load_round_trip_gives_identical_predictions(model, tmp_path):
    path = save_gpdm(model, tmp_path / "sub" / "walk.gpdm")
    assert sorted(p.name for p in path.parent.iterdir()) == ["walk.gpdm"]  # no temp file left
    back = load_gpdm(path)
    x = model.X[::3] + 0.05
    for name in ("dynamics_mean", "variance", "feature_mean", "pose_mean"):
        assert torch.equal(getattr(model, name)(x), getattr(back, name)(x)), name
    assert back.seq_lengths == model.seq_lengths and torch.equal(back.X, model.X)
    assert back.dynamics_noise() == model.dynamics_noise()
    assert back.report["iterations"] == model.report["iterations"]
    # the file is torch.save of the format header and GPDM.to_dict(), in that order
    d = torch.load(path, weights_only=True)
    assert list(d) == ["format", "version", *model.to_dict()]
    assert (d["format"], d["version"]) == (FORMAT, FORMAT_VERSION)
    assert path.read_bytes() == gpdm_bytes(model)  # one model, one content


def test_load_refuses_another_version_or_format(model, tmp_path):
    d = file_dict(model)
    d["version"] = 99
    torch.save(d, tmp_path / "future.gpdm")
    with pytest.raises(GPDMFormatError, match="version 99"):
        load_gpdm(tmp_path / "future.gpdm")
    torch.save({"format": "something else"}, tmp_path / "other.gpdm")
    with pytest.raises(GPDMFormatError, match="not a hulltrack GPDM"):
        load_gpdm(tmp_path / "other.gpdm")
    d = file_dict(model)
    del d["pose_chol"]
    torch.save(d, tmp_path / "short.gpdm")
    with pytest.raises(GPDMFormatError, match="pose_chol"):
        load_gpdm(tmp_path / "short.gpdm")
    (tmp_path / "junk.gpdm").write_bytes(b"not a torch file")
    with pytest.raises(GPDMFormatError, match="junk.gpdm"):
        load_gpdm(tmp_path / "junk.gpdm")
    with pytest.raises(FileNotFoundError):
        load_gpdm(tmp_path / "missing.gpdm")
