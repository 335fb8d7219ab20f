"""The model bank: L1-L3 structure, portals, add_action, M1 / M2 baselines, the records.

Tiny banks of procedural gaits (tests/motion/tiny_banks.py); the bank folder format is tested
in tests/tools/test_bank_file.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hulltrack.motion.bank import (
    ActionData,
    ModelBank,
    PathRecord,
    Portal,
    add_action,
    build_bank,
    portal_arrays,
    portal_groups,
)
from hulltrack.motion.gpdm import GPDMConfig
from hulltrack.motion.paths import PathOptions, transition_paths
from hulltrack.motion.procedural import procedural_motion
from tests.motion.tiny_banks import CONFIG, DIM, N_FRAMES, NAMES, make_actions, path_features


@pytest.fixture(scope="module")
def actions() -> list[ActionData]:
    return make_actions()


@pytest.fixture(scope="module")
def bank3(actions):
    return build_bank(actions, "independent", path_feature_fn=path_features, gpdm_config=CONFIG)


def _end_in(rec: PathRecord, action: str) -> int:
    """Frame of ``action`` at which path record ``rec`` ends."""
    frame = rec.i if rec.source == action else rec.j
    end = rec.end_in_other if NAMES[rec.other_model] == action else rec.end_in_model
    assert end == frame
    return frame


def test_l1_l3_structure(bank3, actions):
    assert bank3.kind == "independent" and bank3.actions == list(NAMES)
    assert [m.name for m in bank3.models] == list(NAMES)
    assert bank3.models[0].sample_is_synthetic.sum() == 0  # model 1 has no earlier action
    n_paths_total = 0
    for i, (model, act) in enumerate(zip(bank3.models, actions)):
        # L2: the paths to every j < i, both directions, recomputed independently
        expected = [
            (j, p) for j in range(i) for p in transition_paths(act.motion, actions[j].motion,
                                                     clips_a=act.clip_lengths,
                                                     clips_b=actions[j].clip_lengths)
        ]
        recs = [r for r in bank3.paths if r.model == i]
        assert [(r.other_model, r.n_synth) for r in recs] == [(j, p.n_synth) for j, p in expected]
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
            assert rec.id == pid and rec.model == i and rec.samples == (rows[0], rows[-1] + 1)
            np.testing.assert_array_equal(
                model.sample_path_index[rows], np.arange(1, rec.n_synth + 1)
            )
            assert (model.sample_other_model[rows] == rec.other_model).all()
            assert {rec.source, rec.target} == {act.name, NAMES[rec.other_model]}
    assert n_paths_total == len(bank3.paths) > 0
    assert any(r.source == "walk" for r in bank3.paths)
    assert any(r.target == "walk" for r in bank3.paths)


def test_portals(bank3, actions):
    for model in bank3.models:
        syn = np.flatnonzero(model.sample_is_synthetic)
        # forward: each synthesized sample -> the path's end frame in the other model
        np.testing.assert_array_equal(model.portal_target_model[syn], model.sample_other_model[syn])
        for s in syn:
            rec = bank3.paths[model.sample_path[s]]
            j = rec.other_model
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
        j, i = rec.other_model, rec.model
        frame = _end_in(rec, NAMES[j])
        portal = [p for p in bank3.portals
                  if p.model == j and p.sample == frame and p.path == rec.id]
        assert len(portal) == 1 and portal[0].target_model == i
        start, stop = rec.samples
        adjacent = start if rec.source == NAMES[j] else stop - 1
        assert portal[0].target_sample == adjacent
        # the adjacent path pose is the one nearest (in joint positions) to the end frame
        path = next(
            p
            for p in transition_paths(actions[i].motion, actions[j].motion,
                                   clips_a=actions[i].clip_lengths,
                                   clips_b=actions[j].clip_lengths)
            if (p.source == rec.source and p.i == rec.i and p.j == rec.j)
        )
        dist = np.linalg.norm(
            (path.positions[1:-1] - path.positions[0 if rec.source == NAMES[j] else -1]).reshape(
                len(path) - 2, -1
            ),
            axis=1,
        )
        assert rec.samples[0] + int(np.argmin(dist)) == adjacent
        assert bank3.models[j].portal_target_model[frame] >= 0


def test_portal_arrays_first_portal_wins_and_bad_portals():
    x0, x1 = np.arange(6.0).reshape(3, 2), 10 + np.arange(4.0).reshape(2, 2)
    portals = [Portal(0, 1, 1, 0, 0), Portal(0, 1, 1, 1, 1), Portal(1, 1, 0, 2, 1)]
    (t0, l0), (t1, l1) = portal_arrays([x0, x1], portals)
    np.testing.assert_array_equal(t0, [-1, 1, -1])
    np.testing.assert_array_equal(l0[1], x1[0])  # the first of sample 1's two portals
    assert np.isnan(l0[[0, 2]]).all()
    np.testing.assert_array_equal(t1, [-1, 0])
    np.testing.assert_array_equal(l1[1], x0[2])
    with pytest.raises(ValueError, match="model"):
        portal_arrays([x0], [Portal(0, 0, 1, 0, 0)])
    with pytest.raises(ValueError, match="sample out of range"):
        portal_arrays([x0, x1], [Portal(0, 0, 1, 2, 0)])


def test_portal_groups_are_the_models_a_particle_can_travel_between(bank3):
    # 0 <-> 1 both ways, 1 -> 2 one way only, 3 alone
    portals = [Portal(0, 0, 1, 0, 0), Portal(1, 0, 0, 0, 0), Portal(1, 1, 2, 0, 1)]
    assert portal_groups(4, portals) == [[0, 1], [2], [3]]
    assert portal_groups(4, portals + [Portal(2, 0, 1, 1, 1), Portal(3, 0, 2, 0, 2),
                                       Portal(0, 1, 3, 0, 2)]) == [[0, 1, 2, 3]]
    assert portal_groups(2, []) == [[0], [1]] and portal_groups(0, []) == []
    # the procedural gaits' paths join every model of the bank
    assert portal_groups(len(bank3.models), bank3.portals) == [list(range(len(NAMES)))]


_ints = st.integers(-1, 10_000)


@given(st.builds(PathRecord, id=_ints, source=st.text(min_size=1), target=st.text(min_size=1),
                 i=_ints, j=_ints, n_synth=_ints, model=_ints, other_model=_ints,
                 samples=st.tuples(_ints, _ints), end_in_model=_ints, end_in_other=_ints),
       st.builds(Portal, _ints, _ints, _ints, _ints, _ints))
def test_path_and_portal_records_round_trip(rec, portal):
    assert PathRecord.from_dict(rec.to_dict()) == rec
    assert Portal.from_dict(portal.to_dict()) == portal
    assert {"from", "to", "samples"} <= rec.to_dict().keys()  # the manifest's keys


def test_bank_to_dict_from_dict_round_trip(bank3):
    back = ModelBank.from_dict(bank3.to_dict())
    assert (back.kind, back.feature_type, back.actions, back.settings) == (
        bank3.kind, bank3.feature_type, bank3.actions, bank3.settings)
    assert back.paths == bank3.paths and back.portals == bank3.portals
    for a, b in zip(bank3.models, back.models):
        for f in ("sample_action", "sample_frame", "sample_is_synthetic", "sample_path",
                  "sample_path_index", "sample_other_model", "portal_target_model",
                  "portal_target_latent", "latent"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.report == b.report
    f_raw = np.random.default_rng(1).standard_normal((3, DIM))
    np.testing.assert_array_equal(bank3.normalize(f_raw), back.normalize(f_raw))


def test_add_action_trains_only_the_new_model(actions, bank3):
    bank2 = build_bank(
        actions[:2], "independent", path_feature_fn=path_features, gpdm_config=CONFIG
    )
    before = (list(bank2.paths), list(bank2.portals),
              [m.portal_target_model.copy() for m in bank2.models])
    loaded = ModelBank.from_dict(bank2.to_dict())  # as read from a file: no training data
    with pytest.raises(ValueError, match="previous"):
        add_action(loaded, actions[2], path_features)
    bank = add_action(bank2, actions[2], path_features)  # in memory: no previous needed
    assert bank.actions == list(NAMES)
    # L2 / L3: the earlier models are the very same GPDMs and sample arrays
    for old, new in zip(bank2.models, bank.models):
        assert new.gpdm is old.gpdm and new.sample_path is old.sample_path
    # the new paths and the reverse portals onto the earlier models are appended
    assert bank.portals[: len(bank2.portals)] == bank2.portals
    reverse = [p for p in bank.portals[len(bank2.portals):] if p.model < 2]
    assert reverse and all(p.target_model == 2 for p in reverse)
    for p in reverse:  # the untouched models gain portals
        assert bank.models[p.model].portal_target_model[p.sample] >= 0
    # bank2 itself is not modified
    assert (bank2.paths, bank2.portals) == before[:2]
    for m, t in zip(bank2.models, before[2]):
        np.testing.assert_array_equal(m.portal_target_model, t)
    # the new model has the same L2 structure as in the bank built at once
    for f in ("sample_path_index", "sample_other_model", "sample_is_synthetic"):
        np.testing.assert_array_equal(getattr(bank.models[2], f), getattr(bank3.models[2], f))
    with pytest.raises(ValueError, match="already"):
        add_action(bank, actions[0], path_features)


def test_path_options_are_stored_and_reused(actions):
    options = PathOptions(max_pairs=1)
    bank = build_bank(actions[:2], "independent", path_feature_fn=path_features,
                      gpdm_config=CONFIG, path_options=options)
    expected = transition_paths(actions[1].motion, actions[0].motion, options,
                                clips_a=actions[1].clip_lengths, clips_b=actions[0].clip_lengths)
    assert [r.n_synth for r in bank.paths] == [p.n_synth for p in expected]
    assert PathOptions.from_dict(bank.settings["path_options"]) == options
    bigger = add_action(bank, actions[2], path_features)
    new = [r for r in bigger.paths if r.model == 2]
    assert len(new) == sum(
        len(transition_paths(actions[2].motion, actions[j].motion, options,
                             clips_a=actions[2].clip_lengths, clips_b=actions[j].clip_lengths)) for j in range(2))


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
    with pytest.raises(ValueError, match="spacing"):
        PathOptions(spacing="cubic")
    with pytest.raises(ValueError, match="unknown option"):
        PathOptions.from_dict({"radius": 4, "include_rejected": True})
    model = build_bank([a], gpdm_config=dataclasses.replace(CONFIG, max_iter=1)).models[0]
    with pytest.raises(ValueError, match="latent points"):
        dataclasses.replace(model, sample_frame=model.sample_frame[:-1])


@pytest.mark.parametrize("within", [False, True])
def test_the_pose_block_is_fitted_on_the_actions_frames_and_joint_positions(actions, within):
    """``build_bank(normalizer=)`` fits the pose block on the real frames of the actions, in
    bank order, against their root-relative joint positions (per action with
    ``pose_within``), and every model learns the wider features."""
    from hulltrack.descriptors.normalize import FeatureNormalizer
    from hulltrack.motion.paths import pose_frame_positions

    proto = FeatureNormalizer(pose_weight=1.0, pose_within=within)
    bank = build_bank(actions[:2], "unified", gpdm_config=GPDMConfig(max_iter=3, num_threads=1),
                      normalizer=proto)
    assert proto.pose_map is None  # the prototype is not fitted
    raw = np.concatenate([a.features for a in actions[:2]])
    Y = np.concatenate([pose_frame_positions(a.motion).reshape(len(a.motion), -1)
                        for a in actions[:2]])
    groups = np.repeat([0, 1], [len(a.motion) for a in actions[:2]]) if within else None
    expected = FeatureNormalizer(pose_weight=1.0, pose_within=within).fit(
        raw, targets=Y, target_groups=groups)
    np.testing.assert_allclose(bank.normalizer.pose_map, expected.pose_map, rtol=1e-9,
                               atol=1e-12)
    assert bank.models[0].gpdm.feature_dim == DIM + 51 == bank.normalizer.out_dim
    assert bank.raw_feature_dim == DIM
    assert bank.normalize(raw[:3]).shape == (3, DIM + 51)
