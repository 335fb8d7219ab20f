"""FeatureNormalizer: standardization, the nearest-neighbour scale for Eq. 1, storage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hulltrack.descriptors.normalize import VOLUME_GROUPS, FeatureNormalizer, nn_sq_distances


def trajectory(rng, t=300, d=1152):
    """Volume-descriptor-like training frames: a smooth cyclic motion in a few latent
    directions, counts in the tens, distances in metres, some bins never filled."""
    phase = np.linspace(0, 6 * np.pi, t)
    latent = np.column_stack([np.sin(phase), np.cos(phase), np.sin(2 * phase), np.cos(3 * phase)])
    mix = rng.normal(size=(4, d))
    F = latent @ mix + 0.05 * rng.normal(size=(t, d))
    F[:, : d // 2] = 40 + 15 * F[:, : d // 2]
    F[:, d // 2:] = 0.2 + 0.03 * F[:, d // 2:]
    F[:, :10] = 0.0          # bins empty in every training frame
    F[:, d // 2: d // 2 + 10] = 0.0
    return F


def test_round_trip_and_json(rng):
    F = trajectory(rng)
    norm = FeatureNormalizer().fit(F, groups=VOLUME_GROUPS)
    Z = norm.transform(F)
    np.testing.assert_allclose(norm.inverse_transform(Z), F, atol=1e-9)
    state = json.loads(json.dumps(norm.to_dict()))
    again = FeatureNormalizer.from_dict(state, expected_dim=1152)
    np.testing.assert_array_equal(again.transform(F[:5]), norm.transform(F[:5]))


def test_median_nearest_neighbour_distance_is_target(rng):
    F = trajectory(rng)
    for target in (1.0, 4.0):
        norm = FeatureNormalizer(target_nn_sq=target).fit(F, groups=VOLUME_GROUPS)
        nn = nn_sq_distances(norm.transform(F))
        assert np.median(nn) == pytest.approx(target, rel=1e-9)


def test_eq1_neither_underflows_nor_is_flat(rng):
    F = trajectory(rng)
    train, test = F[::2], F[1::2]
    raw = np.exp(-0.5 * ((test[:, None] - train[None]) ** 2).sum(-1))
    assert np.all(raw.max(axis=1) < 1e-100)  # raw features: even the best weight is ~0
    norm = FeatureNormalizer().fit(train, groups=VOLUME_GROUPS)
    Zt, Zs = norm.transform(train), norm.transform(test)
    d2 = ((Zs[:, None] - Zt[None]) ** 2).sum(-1)
    c = np.exp(-0.5 * d2)
    best = c.max(axis=1)
    assert np.all(best > 1e-3)                     # the right neighbour keeps a usable weight
    assert np.median(np.median(c, axis=1) / best) < 1e-3   # a typical frame is much worse
    assert np.all(d2 < 1400)                       # and nothing underflows float64


def test_std_floor_and_constant_dims(rng):
    F = trajectory(rng)
    norm = FeatureNormalizer(floor_frac=0.1).fit(F, groups=VOLUME_GROUPS)
    med_count_std = np.median(F[:, :576].std(0)[F[:, :576].std(0) > 0])
    assert norm.std[0] == pytest.approx(0.1 * med_count_std)
    # a frame with a count in a never-filled bin stays finite and bounded
    x = F[:1].copy()
    x[0, 0] = 3.0
    z = norm.transform(x)
    assert np.all(np.isfinite(z)) and abs(z[0, 0]) < 3.0 / (0.1 * med_count_std) / norm.scale + 1


def test_errors(rng):
    F = trajectory(rng, t=20, d=30)
    norm = FeatureNormalizer().fit(F)
    with pytest.raises(ValueError, match="30"):
        norm.transform(np.zeros((2, 31)))
    with pytest.raises(ValueError, match="expects 1152"):
        FeatureNormalizer.from_dict(norm.to_dict(), expected_dim=1152)
    with pytest.raises(ValueError, match="non-finite"):
        FeatureNormalizer().fit(np.full((3, 4), np.nan))
    with pytest.raises(RuntimeError, match="not fitted"):
        FeatureNormalizer().transform(F)


def test_duplicates_are_not_neighbours():
    F = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]])
    np.testing.assert_allclose(nn_sq_distances(F), [25.0, 25.0, 25.0])


# --------------------------------------------------------------------------- the pose block


def posed_frames(rng, t=240, d=40, k=6):
    """Frames whose first 4 feature dimensions code a pose phase weakly and whose other d - 4
    are large per-frame noise (carving and girth, say), and their (t, k) joint targets."""
    phi = rng.uniform(0, 2 * np.pi, t)
    code = np.column_stack([np.cos(phi), np.sin(phi), np.cos(2 * phi), np.sin(2 * phi)])
    F = np.concatenate([0.3 * code, rng.normal(size=(t, d - 4))], axis=1)
    Y = code @ rng.normal(size=(4, k))
    return F, Y, phi


def test_pose_block_round_trip_and_old_state(rng):
    F, Y, _ = posed_frames(rng)
    norm = FeatureNormalizer(pose_weight=0.5).fit(F, targets=Y)
    assert norm.dim == 40 and norm.out_dim == 46
    Z = norm.transform(F)
    assert Z.shape == (240, 46)
    np.testing.assert_allclose(norm.inverse_transform(Z), F, atol=1e-9)
    again = FeatureNormalizer.from_dict(json.loads(json.dumps(norm.to_dict())), expected_dim=40)
    np.testing.assert_allclose(again.transform(F[:5]), Z[:5], rtol=1e-12, atol=1e-12)
    assert np.median(nn_sq_distances(Z)) == pytest.approx(1.0, rel=1e-9)
    # a state saved before the pose block existed is the plain normalizer
    old = {k: v for k, v in FeatureNormalizer().fit(F).to_dict().items()
           if not k.startswith("pose_")}
    plain = FeatureNormalizer.from_dict(old)
    assert plain.pose_map is None and plain.out_dim == 40
    np.testing.assert_array_equal(plain.transform(F), FeatureNormalizer().fit(F).transform(F))


@pytest.mark.parametrize("alpha", [0.25, 1.0, 4.0])
def test_pose_block_weight_is_its_share_of_the_median_distance(rng, alpha):
    """Over pairs of training frames the block's median squared distance is alpha times the
    plain features' (both in the same global units)."""
    from scipy.spatial.distance import pdist

    F, Y, _ = posed_frames(rng)
    Z = FeatureNormalizer(pose_weight=alpha).fit(F, targets=Y).transform(F)
    ratio = np.median(pdist(Z[:, 40:], "sqeuclidean")) / np.median(pdist(Z[:, :40], "sqeuclidean"))
    assert ratio == pytest.approx(alpha, rel=1e-9)


def test_pose_block_is_the_regression_of_the_pose(rng):
    """Targets that are a linear function of the features come back, up to the block's one
    scale, from the block (a small ridge)."""
    F, _, _ = posed_frames(rng)
    Y = F @ rng.normal(size=(40, 5))
    norm = FeatureNormalizer(pose_weight=1.0, pose_ridge=1e-9).fit(F, targets=Y)
    block = norm.transform(F)[:, 40:]
    Yc = Y - Y.mean(axis=0)
    c = float((block * Yc).sum() / (Yc * Yc).sum())
    np.testing.assert_allclose(block, c * Yc, atol=1e-6 * np.abs(c * Yc).max())


def test_pose_block_finds_the_pose_that_the_plain_distance_misses(rng):
    """Known answer: where the noise dimensions outnumber the pose's, the plain nearest
    training frame is nearly a random pose; with the pose block it is the pose's."""
    F, Y, phi = posed_frames(rng, t=400)
    train, test = slice(0, 300), slice(300, 400)

    def phase_error(norm) -> float:
        Zr, Zt = norm.transform(F[train]), norm.transform(F[test])
        j = ((Zt[:, None] - Zr[None]) ** 2).sum(-1).argmin(1)
        return float(np.mean(np.abs(np.angle(np.exp(1j * (phi[train][j] - phi[test]))))))

    plain = phase_error(FeatureNormalizer().fit(F[train]))
    posed = phase_error(FeatureNormalizer(pose_weight=4.0).fit(F[train], targets=Y[train]))
    assert plain > 0.8           # a random phase is pi / 2 off on average
    assert posed < 0.3 * plain


def test_pose_block_within_groups_ignores_what_tells_groups_apart(rng):
    """A dimension constant within each group (who performs the action) explains the groups'
    different mean poses; fitted within groups, the regression cannot use it."""
    F, Y, _ = posed_frames(rng, d=10)
    group = np.repeat([0, 1], 120)
    F[:, 9] = 5.0 * group
    Y = Y + 2.0 * group[:, None]
    across = FeatureNormalizer(pose_weight=1.0).fit(F, targets=Y)
    within = FeatureNormalizer(pose_weight=1.0).fit(F, targets=Y, target_groups=group)
    assert np.abs(across.pose_map[9]).max() > 0.1 * np.abs(across.pose_map).max()
    np.testing.assert_allclose(within.pose_map[9], 0.0, atol=1e-12)


def test_pose_block_bad_input(rng):
    F, Y, _ = posed_frames(rng, t=30)
    with pytest.raises(ValueError, match="targets"):
        FeatureNormalizer(pose_weight=1.0).fit(F)
    with pytest.raises(ValueError, match=r"targets must be finite \(30, K\)"):
        FeatureNormalizer(pose_weight=1.0).fit(F, targets=Y[:20])
    with pytest.raises(ValueError, match="target_groups"):
        FeatureNormalizer(pose_weight=1.0).fit(F, targets=Y, target_groups=np.zeros(5))
    with pytest.raises(ValueError, match="pose_weight"):
        FeatureNormalizer(pose_weight=-1.0).fit(F, targets=Y)
    state = FeatureNormalizer(pose_weight=1.0).fit(F, targets=Y).to_dict()
    state["pose_map"] = [[0.0]]
    with pytest.raises(ValueError, match="pose_map"):
        FeatureNormalizer.from_dict(state)
    norm = FeatureNormalizer(pose_weight=1.0).fit(F, targets=Y)
    with pytest.raises(ValueError, match="46|normalizer gives"):
        norm.inverse_transform(np.zeros((2, 40)))
