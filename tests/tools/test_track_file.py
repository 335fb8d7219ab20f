"""The track file (``tools.io.track_file``): round trips of any track, the format version 1
as the tracker wrote it before the I/O layer, errors naming the file, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.tools.io.track_file import TrackFormatError, load_track, save_track
from hulltrack.tracker import TrackerConfig, TrackResult
from tests.tracker.fakes import assert_same_track


def _result(T: int, M: int, P: int, d: int, particles: bool, seed: int = 0) -> TrackResult:
    rng = np.random.default_rng(seed)
    names = [f"model{k}" for k in range(M)]
    counts = rng.multinomial(P, np.full(M, 1.0 / M), size=T)
    with np.errstate(divide="ignore"):
        log_scores = np.where(counts > 0, rng.normal(size=(T, M)), -np.inf)
    return TrackResult(
        method="M5", seed=seed, model_names=names, actions=names,
        poses=rng.normal(size=(T, 51)), latent_mean=rng.normal(size=(T, d)),
        selected=rng.integers(0, M, T), selected_action=[names[k] for k in rng.integers(0, M, T)],
        counts=counts, log_scores=log_scores, score_share=counts / P,
        respread=rng.random(T) < 0.2, observed=rng.random(T) < 0.8, switched=rng.random(T) < 0.1,
        config=TrackerConfig(n_particles=P).to_dict(),
        particles=rng.normal(size=(T, P, d)).astype(np.float32) if particles else None,
        particle_model=rng.integers(0, M, (T, P)).astype(np.int16) if particles else None,
        particle_logc=rng.normal(size=(T, P)).astype(np.float32) if particles else None)


@settings(max_examples=25, deadline=None, database=None)
@given(T=st.integers(1, 12), M=st.integers(1, 4), P=st.integers(1, 30), d=st.integers(1, 6),
       particles=st.booleans(), seed=st.integers(0, 1000))
def test_round_trip(tmp_path_factory, T, M, P, d, particles, seed):
    folder = tmp_path_factory.mktemp("track")
    r = _result(T, M, P, d, particles, seed)
    path = save_track(r, folder / "track.npz")
    assert [f.name for f in folder.iterdir()] == ["track.npz"]  # no temp file left
    assert_same_track(r, load_track(path))


def test_reads_version_1_as_the_tracker_wrote_it(tmp_path):
    """Format version 1 as ``TrackResult.save`` wrote it before tools/io existed: np.savez
    with these entries, the strings as str arrays and the config as JSON text."""
    r = _result(5, 2, 8, 3, particles=True)
    np.savez(tmp_path / "old.npz", format_version=np.array(1), method=np.array(r.method),
             seed=np.array(r.seed), model_names=np.array(r.model_names, dtype=str),
             actions=np.array(r.actions, dtype=str), poses=r.poses, latent_mean=r.latent_mean,
             selected=r.selected, selected_action=np.array(r.selected_action, dtype=str),
             counts=r.counts, log_scores=r.log_scores, score_share=r.score_share,
             respread=r.respread, observed=r.observed, switched=r.switched,
             config=np.array(json.dumps(r.config)), has_particles=np.array(True),
             particles=r.particles, particle_model=r.particle_model,
             particle_logc=r.particle_logc)
    assert_same_track(r, load_track(tmp_path / "old.npz"))
    # and what save_track writes is entry for entry that file
    save_track(r, tmp_path / "new.npz")
    with np.load(tmp_path / "old.npz") as old, np.load(tmp_path / "new.npz") as new:
        assert sorted(old.files) == sorted(new.files)
        for k in old.files:
            assert old[k].dtype == new[k].dtype, k
            np.testing.assert_array_equal(old[k], new[k], err_msg=k)


def test_overwrite_without_particles(tmp_path):
    p = tmp_path / "track.npz"
    save_track(_result(4, 2, 6, 2, particles=True), p)
    save_track(_result(4, 2, 6, 2, particles=False), p)
    assert load_track(p).particles is None


def test_errors_name_the_file(tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"not a track")
    with pytest.raises(TrackFormatError, match="bad.npz"):
        load_track(tmp_path / "bad.npz")
    r = _result(3, 1, 4, 2, particles=False)
    save_track(r, tmp_path / "v.npz")
    with np.load(tmp_path / "v.npz") as z:
        arrays = dict(z)
    np.savez(tmp_path / "v3.npz", **{**arrays, "format_version": np.array(3)})
    with pytest.raises(TrackFormatError, match="v3.npz.*version 3"):
        load_track(tmp_path / "v3.npz")
    np.savez(tmp_path / "short.npz", **{k: v for k, v in arrays.items() if k != "poses"})
    with pytest.raises(TrackFormatError, match="short.npz.*poses"):
        load_track(tmp_path / "short.npz")
    with pytest.raises(TrackFormatError, match="missing.npz"):
        load_track(tmp_path / "missing.npz")


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    save_track(_result(3, 1, 4, 2, particles=False), tmp_path / "track.npz")
    before = (tmp_path / "track.npz").read_bytes()

    def broken(file, **arrays):
        with open(file, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        save_track(_result(3, 1, 4, 2, particles=True), tmp_path / "track.npz")
    assert [f.name for f in tmp_path.iterdir()] == ["track.npz"]
    assert (tmp_path / "track.npz").read_bytes() == before
