"""tools/io/hulls.py, features.py, silhouettes.py: the cached results' files round-trip."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.recon.hull import Grid
from hulltrack.tools.io.features import FeatureSet, load_features, save_features
from hulltrack.tools.io.hulls import HullSet, load_hulls, save_hulls
from hulltrack.tools.io.silhouettes import load_silhouette, save_silhouettes

SHAPE = (7, 5, 9)


@st.composite
def hull_sets(draw):
    n = int(np.prod(SHAPE))
    frames = draw(st.integers(0, 5))
    body = [np.array(sorted(draw(st.sets(st.integers(0, n - 1), max_size=40))), np.int64)
            for _ in range(frames)]
    surface = [b[: draw(st.integers(0, len(b)))] for b in body]
    bad = {i: f"frame {i}: missing" for i in range(frames) if len(body[i]) == 0}
    return HullSet(np.array([-0.3, 0.1, 0.0]), 0.05, SHAPE, body, surface, bad)


@settings(max_examples=25, deadline=None)
@given(hull_sets())
def test_hulls_round_trip(tmp_path_factory, hulls):
    path = tmp_path_factory.mktemp("h") / "hulls.npz"
    back = load_hulls(save_hulls(path, hulls))
    assert back.shape == hulls.shape and back.voxel == hulls.voxel
    np.testing.assert_array_equal(back.origin, hulls.origin)
    assert back.bad_frames == hulls.bad_frames
    assert len(back) == len(hulls)
    for i in range(len(hulls)):
        np.testing.assert_array_equal(back.body[i], hulls.body[i])
        np.testing.assert_array_equal(back.surface[i], hulls.surface[i])
    assert [p.name for p in path.parent.iterdir()] == ["hulls.npz"]  # no temp file left


def test_voxel_centres_match_the_grid():
    grid = Grid(np.array([-0.3, 0.1, 0.0]), 0.05, SHAPE)
    hulls = HullSet.empty(grid.origin, grid.voxel, grid.shape)
    idx = np.arange(int(np.prod(SHAPE)))
    np.testing.assert_allclose(hulls.points(idx), grid.centers())


def test_features_round_trip_both_kinds(tmp_path):
    rng = np.random.default_rng(0)
    vol = FeatureSet("volume", values=rng.random((4, 1152)))
    sc = FeatureSet("shape-context", contexts=rng.random((4, 200, 60)),
                    contours=rng.random((4, 200, 2)), camera="cam3")
    for fs in (vol, sc):
        back = load_features(save_features(tmp_path / f"{fs.kind}.npz", fs))
        assert back.kind == fs.kind and back.camera == fs.camera
        for k in ("values", "contexts", "contours"):
            a, b = getattr(fs, k), getattr(back, k)
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a, b)
    joined = FeatureSet.concatenate([sc, sc])
    assert joined.contexts.shape == (8, 200, 60) and joined.camera == "cam3"


def test_silhouettes_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    masks = {"a": rng.random((12, 16)) > 0.5, "b": np.zeros((12, 16), bool)}
    save_silhouettes(tmp_path, 7, masks)
    for name, m in masks.items():
        np.testing.assert_array_equal(load_silhouette(tmp_path, 7, name), m)
