"""Fake banks for the filter's tests (latent points on the unit circle, one phase step per
frame, with closed forms for the dynamics, features, poses and variances), and a track
comparison."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

N_FAKE = 60


class FakePredictor:
    """f_D rotates by one sample step and pulls the radius to 1; features and poses are smooth
    functions of the phase; the variance grows with the distance to the nearest sample."""

    def __init__(self, X, A, pose_amp, dtype):
        self.X = torch.as_tensor(X, dtype=dtype)
        self.A = torch.as_tensor(A, dtype=dtype)
        self.pose_amp = pose_amp
        self.dtype = dtype
        self.step = 2 * np.pi / len(X)

    def _polar(self, x):
        x = torch.as_tensor(x, dtype=self.dtype)
        return torch.atan2(x[:, 1], x[:, 0]), x.norm(dim=1)

    def dynamics_mean(self, x):
        phi, r = self._polar(x)
        r, phi = 0.5 + 0.5 * r, phi + self.step
        return torch.stack([r * torch.cos(phi), r * torch.sin(phi)], 1)

    def variance(self, x):
        d2 = torch.cdist(torch.as_tensor(x, dtype=self.dtype), self.X).min(dim=1).values ** 2
        return 1.0 - torch.exp(-d2 / 0.002)

    def feature_mean(self, x):
        phi, r = self._polar(x)
        basis = torch.stack([torch.cos(phi), torch.sin(phi), torch.cos(2 * phi),
                             torch.sin(2 * phi), r - 1], 1)
        return basis @ self.A.T

    def pose_mean(self, x):
        phi, r = self._polar(x)
        j = torch.arange(51, dtype=self.dtype)
        return self.pose_amp * r[:, None] * torch.sin(phi[:, None] + 0.3 * j[None])


class FakeGPDM:
    def __init__(self, n, A, pose_amp):
        phi = 2 * np.pi * np.arange(n) / n
        self.X = np.stack([np.cos(phi), np.sin(phi)], 1)
        self.A, self.pose_amp = A, pose_amp

    def predictor(self, dtype=torch.float32):
        return FakePredictor(self.X, self.A, self.pose_amp, dtype)

    def latent_spread(self):
        return self.X.std(0)

    def dynamics_noise(self):
        return 0.01


def fake_bank(kind="independent", portals=True, seed=0, F=12):
    """Two circle models, walk and jog (independent: portals at every 5th sample to the same
    phase of the other); ``kind`` other than independent: one "unified" model whose first
    half of samples is labelled walk, the second jog. ``normalize`` doubles the features."""
    rng = np.random.default_rng(seed)
    names = ["walk", "jog"]
    models = []
    for k, name in enumerate(names):
        g = FakeGPDM(N_FAKE, rng.normal(size=(F, 5)) * 2, 0.2 + 0.2 * k)
        ptm = np.full(N_FAKE, -1)
        ptl = np.full((N_FAKE, 2), np.nan)
        if portals:
            rows = np.arange(0, N_FAKE, 5)  # every 5th sample: a portal to the same phase
            ptm[rows], ptl[rows] = 1 - k, g.X[rows]
        models.append(SimpleNamespace(name=name, gpdm=g, sample_action=np.array([name] * N_FAKE),
                                      portal_target_model=ptm, portal_target_latent=ptl))
    if kind != "independent":
        m = models[0]
        m.name = "unified"
        m.sample_action = np.array(["walk"] * (N_FAKE // 2) + ["jog"] * (N_FAKE // 2))
        m.portal_target_model = np.full(N_FAKE, -1)
        models = [m]
    return SimpleNamespace(kind=kind, actions=names, models=models, raw_feature_dim=F,
                           normalize=lambda f: 2.0 * np.asarray(f))


def fake_sequence(bank, segments):
    """Raw features (normalize halves them back), labels and true poses of a phase sequence."""
    feats, labels, poses, t = [], [], [], 0
    for name, T in segments:
        k = [m.name for m in bank.models].index(name)
        p = bank.models[k].gpdm.predictor(torch.float64)
        phi = 2 * np.pi * np.arange(t, t + T) / N_FAKE
        x = np.stack([np.cos(phi), np.sin(phi)], 1)
        feats.append(p.feature_mean(x).numpy() / 2.0)
        poses.append(p.pose_mean(x).numpy())
        labels += [name] * T
        t += T
    return np.concatenate(feats), labels, np.concatenate(poses)


def assert_same_track(a, b) -> None:
    """Two TrackResults hold the same entries, arrays bit for bit and of the same dtype."""
    for k, v in a.to_dict().items():
        w = getattr(b, k)
        if isinstance(v, np.ndarray):
            assert v.dtype == w.dtype, k
            np.testing.assert_array_equal(v, w, err_msg=k)
        else:
            assert v == w, k
