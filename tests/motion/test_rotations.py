"""The rotation helpers: slerp of many pairs (its endpoints and geodesic), the smoothstep."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation, Slerp

from hulltrack.motion.rotations import slerp_pairs, smoothstep


@st.composite
def rotation_pairs(draw):
    """Two (K,) Rotations and (K,) weights in [0, 1]."""
    k = draw(st.integers(1, 6))
    quat = arrays(np.float64, (k, 4), elements=st.floats(-1.0, 1.0)).filter(
        lambda q: np.linalg.norm(q, axis=1).min() > 0.1)
    w = draw(arrays(np.float64, k, elements=st.floats(0.0, 1.0)))
    return Rotation.from_quat(draw(quat)), Rotation.from_quat(draw(quat)), w


@given(rotation_pairs())
def test_slerp_pairs_endpoints_and_geodesic(pair):
    r0, r1, w = pair
    k = len(w)
    assert ((slerp_pairs(r0, r1, np.zeros(k)).inv() * r0).magnitude() < 1e-9).all()
    assert ((slerp_pairs(r0, r1, np.ones(k)).inv() * r1).magnitude() < 1e-9).all()
    r = slerp_pairs(r0, r1, w)
    d = (r0.inv() * r1).magnitude()
    # on the shortest arc: the distances to both ends add up, in the ratio w : 1 - w
    np.testing.assert_allclose((r0.inv() * r).magnitude(), w * d, atol=1e-9)
    np.testing.assert_allclose((r.inv() * r1).magnitude(), (1 - w) * d, atol=1e-9)


@given(rotation_pairs())
def test_slerp_pairs_is_scipys_slerp(pair):
    r0, r1, w = pair
    r = slerp_pairs(r0, r1, w)
    for k in range(len(w)):  # a handful of pairs, each against scipy's one-pair Slerp
        key = Rotation.concatenate([r0[k], r1[k]])
        want = Slerp([0.0, 1.0], key)([w[k]])
        assert (want.inv() * r[k]).magnitude()[0] < 1e-9


@given(arrays(np.float64, st.integers(1, 20), elements=st.floats(-2.0, 3.0)))
def test_smoothstep_is_a_symmetric_ramp(x):
    s = smoothstep(x)
    assert ((s >= 0) & (s <= 1)).all()
    np.testing.assert_allclose(s + smoothstep(1 - x), 1.0, atol=1e-12)
    inside = (x >= 0) & (x <= 1)
    np.testing.assert_allclose(s[inside], 3 * x[inside] ** 2 - 2 * x[inside] ** 3, atol=1e-12)
    np.testing.assert_array_equal(s[x < 0], 0.0)
    np.testing.assert_array_equal(s[x > 1], 1.0)
    order = np.argsort(x)
    assert (np.diff(s[order]) >= -1e-15).all()  # monotone (up to rounding of close x)
