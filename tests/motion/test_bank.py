"""The model bank: L1-L3 structure, portals, files, add_action, M1 / M2 baselines.

Tiny banks of procedural gaits with a cheap stand-in feature (a fixed random linear map of
the root-centred, heading-free joint positions plus noise) and few GPDM iterations.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from hulltrack.motion.bank import (
    FORMAT_VERSION,
    MANIFEST,
    ActionData,
    BankFormatError,
    add_action,
    build_bank,
    load_bank,
)
from hulltrack.motion.gpdm import GPDMConfig
from hulltrack.motion.paths import pose_frame_positions, transition_paths
from hulltrack.motion.procedural import procedural_motion

N_FRAMES = 50
DIM = 24
NAMES = ("walk", "fast_walk", "jog")
CONFIG = GPDMConfig(max_iter=8, num_threads=1)
_PROJ = np.random.default_rng(7).standard_normal((51, DIM))


def _feature(pos: np.ndarray) -> np.ndarray:
    return pos.reshape(len(pos), -1) @ _PROJ


def _action(name: str, seed: int, clips=None) -> ActionData:
    m = procedural_motion(name, N_FRAMES, seed=seed)
    noise = 0.01 * np.random.default_rng(100 + seed).standard_normal((N_FRAMES, DIM))
    return ActionData(name, m, _feature(pose_frame_positions(m)) + noise, clip_lengths=clips)


def path_features(a: ActionData, b: ActionData, path) -> np.ndarray:
    """Stand-in of the voxel interpolation: the same map of the path's joint positions, with
    the end rows the end frames' own features."""
    f = _feature(path.positions)
    f[0], f[-1] = a.features[path.i], b.features[path.j]
    return f


@pytest.fixture(scope="module")
def actions() -> list[ActionData]:
    # walk in two clips: each clip its own GPDM sequence
    return [_action(n, k, clips=(30, 20) if n == "walk" else None) for k, n in enumerate(NAMES)]


@pytest.fixture(scope="module")
def bank3(actions):
    return build_bank(actions, "independent", path_feature_fn=path_features, gpdm_config=CONFIG)


def _end_in(rec: dict, action: str) -> int:
    """Frame of ``action`` at which path record ``rec`` ends."""
    frame = rec["i"] if rec["from"] == action else rec["j"]
    key = "end_in_other" if NAMES[rec["other_model"]] == action else "end_in_model"
    assert rec[key] == frame
    return frame


def test_l1_l3_structure(bank3, actions):
    assert bank3.kind == "independent" and bank3.actions == list(NAMES)
    assert [m.name for m in bank3.models] == list(NAMES)
    assert bank3.models[0].sample_is_synthetic.sum() == 0  # model 1 has no earlier action
    n_paths_total = 0
    for i, (model, act) in enumerate(zip(bank3.models, actions)):
        # L2: the paths to every j < i, both directions, recomputed independently
        expected = [
            (j, p) for j in range(i) for p in transition_paths(act.motion, actions[j].motion)
        ]
        recs = [r for r in bank3.paths if r["model"] == i]
        assert [(r["other_model"], r["n_synth"]) for r in recs] == [
            (j, p.n_synth) for j, p in expected
        ]
        n_paths_total += len(recs)
        t = N_FRAMES
        assert model.n_samples == t + sum(p.n_synth for _, p in expected)
        # own frames first (its clips), then one sequence per path: no dynamics across them
        assert model.gpdm.seq_lengths == tuple(act.clip_lengths) + tuple(
            p.n_synth for _, p in expected
        )
        assert not model.sample_is_synthetic[:t].any() and model.sample_is_synthetic[t:].all()
        np.testing.assert_array_equal(model.sample_frame[:t], np.arange(t))
        assert (model.sample_path[:t] == -1).all() and (model.sample_other_model[:t] == -1).all()
        assert (model.sample_action == act.name).all()
        for pid in np.unique(model.sample_path[t:]):
            rows = np.flatnonzero(model.sample_path == pid)
            rec = bank3.paths[pid]
            assert (
                rec["id"] == pid and rec["model"] == i and rec["samples"] == [rows[0], rows[-1] + 1]
            )
            np.testing.assert_array_equal(
                model.sample_path_index[rows], np.arange(1, rec["n_synth"] + 1)
            )
            assert (model.sample_other_model[rows] == rec["other_model"]).all()
            assert {rec["from"], rec["to"]} == {act.name, NAMES[rec["other_model"]]}
    assert n_paths_total == len(bank3.paths) > 0
    assert any(r["from"] == "walk" for r in bank3.paths) and any(
        r["to"] == "walk" for r in bank3.paths
    )


def test_portals(bank3, actions):
    for i, model in enumerate(bank3.models):
        syn = np.flatnonzero(model.sample_is_synthetic)
        # forward: each synthesized sample -> the path's end frame in the other model
        np.testing.assert_array_equal(model.portal_target_model[syn], model.sample_other_model[syn])
        for s in syn:
            rec = bank3.paths[model.sample_path[s]]
            j = rec["other_model"]
            np.testing.assert_array_equal(
                model.portal_target_latent[s], bank3.models[j].latent[_end_in(rec, NAMES[j])]
            )
        real_none = (model.portal_target_model == -1) & ~model.sample_is_synthetic
        assert np.isnan(model.portal_target_latent[real_none]).all()
        if len(syn):  # a particle at a synthesized sample finds it as its nearest sample
            probe = model.latent[[syn[0], 3]] + 1e-7
            np.testing.assert_array_equal(model.nearest_samples(probe), [syn[0], 3])
    # reverse: the earlier model's end frame -> the path sample adjacent to it
    for rec in bank3.paths:
        j, i = rec["other_model"], rec["model"]
        frame = _end_in(rec, NAMES[j])
        portal = [
            p
            for p in bank3.portals
            if p["model"] == j and p["sample"] == frame and p["path"] == rec["id"]
        ]
        assert len(portal) == 1 and portal[0]["target_model"] == i
        start, stop = rec["samples"]
        adjacent = start if rec["from"] == NAMES[j] else stop - 1
        assert portal[0]["target_sample"] == adjacent
        # the adjacent path pose is the one nearest (in joint positions) to the end frame
        path = next(
            p
            for p in transition_paths(actions[i].motion, actions[j].motion)
            if (p.source == rec["from"] and p.i == rec["i"] and p.j == rec["j"])
        )
        dist = np.linalg.norm(
            (path.positions[1:-1] - path.positions[0 if rec["from"] == NAMES[j] else -1]).reshape(
                len(path) - 2, -1
            ),
            axis=1,
        )
        assert rec["samples"][0] + int(np.argmin(dist)) == adjacent
        assert bank3.models[j].portal_target_model[frame] >= 0


def _hashes(folder) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.iterdir())
        if p.name != MANIFEST
    }


def test_save_load_round_trip(bank3, tmp_path):
    bank3.save(tmp_path / "bank")
    assert not [p for p in tmp_path.iterdir() if p.name != "bank"]  # no temp folder left
    loaded = load_bank(tmp_path / "bank", expect_feature_type="volume")
    assert (loaded.kind, loaded.feature_type, loaded.actions) == (
        bank3.kind,
        bank3.feature_type,
        bank3.actions,
    )
    assert loaded.paths == json.loads(json.dumps(bank3.paths)) and loaded.portals == bank3.portals
    x = torch.as_tensor(np.random.default_rng(0).standard_normal((7, 6)))
    for a, b in zip(bank3.models, loaded.models):
        for f in ("dynamics_mean", "variance", "feature_mean", "pose_mean"):
            np.testing.assert_array_equal(
                getattr(a.gpdm, f)(x).numpy(), getattr(b.gpdm, f)(x).numpy()
            )
        for f in (
            "sample_action",
            "sample_frame",
            "sample_is_synthetic",
            "sample_path",
            "sample_path_index",
            "sample_other_model",
            "portal_target_model",
            "portal_target_latent",
        ):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.gpdm.seq_lengths == b.gpdm.seq_lengths
    f_raw = np.random.default_rng(1).standard_normal((3, DIM))
    np.testing.assert_array_equal(bank3.normalize(f_raw), loaded.normalize(f_raw))
    # saving the loaded bank into its own folder rewrites no model file
    before = {
        p.name: p.stat().st_mtime_ns for p in (tmp_path / "bank").iterdir() if p.name != MANIFEST
    }
    loaded.save(tmp_path / "bank")
    assert before == {
        p.name: p.stat().st_mtime_ns for p in (tmp_path / "bank").iterdir() if p.name != MANIFEST
    }


def test_add_action_trains_only_the_new_model(actions, bank3, tmp_path):
    bank2 = build_bank(
        actions[:2], "independent", path_feature_fn=path_features, gpdm_config=CONFIG
    )
    folder = tmp_path / "bank"
    bank2.save(folder)
    old = _hashes(folder)
    old_portals = json.loads((folder / MANIFEST).read_text())["portals"]

    loaded = load_bank(folder)
    with pytest.raises(ValueError, match="previous"):
        add_action(loaded, actions[2], path_features)
    bank = add_action(loaded, actions[2], path_features, previous=actions[:2])
    bank.save(folder)
    new = _hashes(folder)
    assert {k: new[k] for k in old} == old  # L2/L3: the earlier model files are byte-identical
    assert len(new) == len(old) + 2  # the new model's GPDM and sample files

    man = json.loads((folder / MANIFEST).read_text())
    assert man["actions"] == list(NAMES) and man["portals"][: len(old_portals)] == old_portals
    reverse = [p for p in man["portals"][len(old_portals) :] if p["model"] < 2]
    assert reverse and all(p["target_model"] == 2 for p in reverse)
    again = load_bank(folder)
    for p in reverse:  # the untouched models gain portals through the manifest
        assert again.models[p["model"]].portal_target_model[p["sample"]] >= 0
    # the new model has the same L2 structure as in the bank built at once
    for f in ("sample_path_index", "sample_other_model", "sample_is_synthetic"):
        np.testing.assert_array_equal(getattr(again.models[2], f), getattr(bank3.models[2], f))
    # in-memory chaining needs no previous data
    assert add_action(bank2, actions[2], path_features).actions == list(NAMES)
    with pytest.raises(ValueError, match="already"):
        add_action(bank, actions[0], path_features)


def test_format_version_and_feature_type_errors(bank3, tmp_path):
    folder = tmp_path / "bank"
    bank3.save(folder)
    with pytest.raises(BankFormatError, match="shape-context"):
        load_bank(folder, expect_feature_type="shape-context")
    man = json.loads((folder / MANIFEST).read_text())
    man["format_version"] = FORMAT_VERSION + 1
    (folder / MANIFEST).write_text(json.dumps(man))
    with pytest.raises(BankFormatError, match="format version") as err:
        load_bank(folder)
    assert str(folder / MANIFEST) in str(err.value)
    man["format_version"] = FORMAT_VERSION
    (folder / MANIFEST).write_text(json.dumps(man))
    victim = folder / man["models"][1]["gpdm"]
    victim.write_bytes(victim.read_bytes() + b"x")
    with pytest.raises(BankFormatError, match="changed") as err:
        load_bank(folder)
    assert str(victim) in str(err.value)
    with pytest.raises(BankFormatError, match="no bank manifest"):
        load_bank(tmp_path / "nowhere")


def test_unified_and_topological(actions):
    cfg = GPDMConfig(max_iter=40, num_threads=1)
    uni = build_bank(actions, "unified", gpdm_config=cfg)
    top = build_bank(actions, "topological", gpdm_config=cfg)
    for b in (uni, top):
        (m,) = b.models
        np.testing.assert_array_equal(m.sample_action, np.repeat(NAMES, N_FRAMES))
        np.testing.assert_array_equal(m.sample_frame, np.tile(np.arange(N_FRAMES), 3))
        assert not m.sample_is_synthetic.any() and (m.portal_target_model == -1).all()
        assert m.gpdm.seq_lengths == (30, 20, N_FRAMES, N_FRAMES)
    pairs = top.models[0].pairs
    assert uni.models[0].pairs is None and len(pairs) > 0
    actions_of = top.models[0].sample_action
    assert (actions_of[pairs[:, 0]] != actions_of[pairs[:, 1]]).all()  # pairs join actions

    def pair_spread(m) -> float:
        x = m.latent
        d_pair = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1).mean()
        d_all = np.linalg.norm(x[:, None] - x[None], axis=2).mean()
        return d_pair / d_all

    assert pair_spread(top.models[0]) < 0.8 * pair_spread(uni.models[0])
    assert top.settings["pair_weight"] == top.models[0].gpdm.settings["pair_weight"] > 1.0


def test_bad_input():
    m = procedural_motion("walk", 20, seed=0)
    with pytest.raises(ValueError, match="features"):
        ActionData("walk", m, np.zeros((19, DIM)))
    with pytest.raises(ValueError, match="clip lengths"):
        ActionData("walk", m, np.zeros((20, DIM)), clip_lengths=(5, 10))
    a = ActionData("walk", m, np.random.default_rng(0).standard_normal((20, DIM)))
    with pytest.raises(ValueError, match="unique"):
        build_bank([a, a], gpdm_config=CONFIG)
    with pytest.raises(ValueError, match="kind"):
        build_bank([a], kind="switching")
