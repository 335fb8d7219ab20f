"""Speed of the multi-model particle filter alone (issue 6, section 5): features given.

Models: real GPDMs (motion.gpdm.fit_gpdm, d = 6) trained quickly (``--iters`` L-BFGS
iterations) on procedural motions of the six gaits (motion.procedural), ``--frames`` frames
each, with a stand-in feature of the paper's 1152 dimensions: a fixed random projection of the
root-relative joint positions, standardized on the training frames. Portals join every
ordered pair of models at the 6 frames of one nearest (joint positions) to the other, each to
its nearest frame there, as a bank with zero-length paths would (motion/bank.py). The tracked sequence runs through the bank's actions
(procedural_sequence, 60 frames each, another seed), method M5 with 500 particles *per model*
(500, 1000, 3000 for 1, 2, 6 models), float32 predictions, torch on ``--threads`` threads (default 1).

Reported per bank size: frames per second of ``MultiModelFilter.step`` (after 5 warm-up
frames) by the wall clock and per CPU second of this process (steadier on a shared machine),
the selection accuracy on the sequence, and, as baselines run in the same process, the same
filter with float64 predictions (``speedup_vs_float64``) and with the generic Eq. 1 path that
forms the (P, 1152) predicted features (``speedup_vs_generic``; the default fuses them away,
tracker.likelihood.ModelLikelihood). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

# one thread each for BLAS and torch: on the shared 2-core machine more threads
# oversubscribe the cores and run several times slower (measured: 17 vs 486 frames/s)
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from hulltrack.motion.gpdm import GPDMConfig, fit_gpdm
from hulltrack.motion.procedural import GAITS, procedural_motion, procedural_sequence
from hulltrack.motion.skeleton import forward_kinematics
from hulltrack.motion.threads import torch_threads
from hulltrack.tracker import MultiModelFilter, TrackerConfig
from hulltrack.tracker.likelihood import observation_ok


def stand_in_bank(actions, frames: int, iters: int, feature_dim: int, seed: int = 0,
                  portals_per_pair: int = 6):
    """Independent bank of GPDMs with random-projection features and nearest-pose portals."""
    rng = np.random.default_rng(seed)
    proj = rng.normal(size=(51, feature_dim)) / np.sqrt(51)
    mots = [procedural_motion(a, frames, seed=seed + k) for k, a in enumerate(actions)]
    pos = [forward_kinematics(m.skeleton, m.poses).reshape(frames, -1) for m in mots]
    raw = [p @ proj for p in pos]
    allf = np.concatenate(raw)
    mu, sd = allf.mean(0), allf.std(0) + 1e-9

    def normalize(f):
        return (np.asarray(f, dtype=np.float64) - mu) / sd

    models, fit_s = [], []
    for a, m, f in zip(actions, mots, raw):
        t0 = time.perf_counter()
        g, _ = fit_gpdm([m.poses], [normalize(f)], GPDMConfig(max_iter=iters, seed=seed))
        fit_s.append(time.perf_counter() - t0)
        n = g.X.shape[0]
        models.append(SimpleNamespace(name=a, gpdm=g, sample_action=np.array([a] * n),
                                      portal_target_model=np.full(n, -1),
                                      portal_target_latent=np.full((n, g.X.shape[1]), np.nan)))
    # portals, round robin over the target models so that every pair gets some: for each
    # ordered pair (i, j) the ``portals_per_pair`` frames of i nearest to j, each to its
    # nearest frame of j (a sample keeps one portal, as in a bank)
    best = {}
    for i in range(len(models)):
        for j in range(len(models)):
            if i != j:
                D = np.linalg.norm(pos[i][:, None] - pos[j][None], axis=2)
                order = np.argsort(D.min(1))
                best[i, j] = [(int(a), int(D[a].argmin())) for a in order]
    for i, mi in enumerate(models):
        cursor = dict.fromkeys((j for j in range(len(models)) if j != i), 0)
        for _ in range(portals_per_pair):
            for j in cursor:
                while cursor[j] < len(best[i, j]):
                    a, b_ = best[i, j][cursor[j]]
                    cursor[j] += 1
                    if mi.portal_target_model[a] < 0:
                        mi.portal_target_model[a] = j
                        mi.portal_target_latent[a] = models[j].gpdm.X[b_].numpy()
                        break
    bank = SimpleNamespace(kind="independent", actions=list(actions), models=models,
                           normalize=normalize)
    return bank, proj, fit_s


class _Generic:
    """A predictor without the fields ModelLikelihood fuses: the generic Eq. 1 path, which
    forms the (P, F) predicted features (the baseline of ``speedup_vs_generic``)."""

    def __init__(self, pred):
        self.X = pred.X
        self.dynamics_mean, self.variance, self.pose_mean = (pred.dynamics_mean, pred.variance,
                                                             pred.pose_mean)
        self.feature_mean = pred.feature_mean
        self.feature_mean_and_variance = pred.feature_mean_and_variance


def generic_bank(bank):
    """The same bank whose models hand the filter generic predictors."""
    def model(m):
        g = m.gpdm
        gg = SimpleNamespace(X=g.X, latent_spread=g.latent_spread,
                             dynamics_noise=g.dynamics_noise,
                             predictor=lambda dtype=torch.float32, g=g: _Generic(g.predictor(dtype)))
        return SimpleNamespace(**{**vars(m), "gpdm": gg})
    return SimpleNamespace(**{**vars(bank), "models": [model(m) for m in bank.models]})


def fps(bank, feats, labels, n_particles: int, dtype: str, warmup: int = 5) -> dict:
    """Frames per second of ``MultiModelFilter.step`` (wall clock and per CPU second)."""
    flt = MultiModelFilter(bank, "M5", TrackerConfig(n_particles=n_particles, dtype=dtype), 0)
    Fn = bank.normalize(feats)
    ok = [observation_ok(f) for f in feats]
    sel = []
    for t in range(warmup):
        sel.append(flt.step(Fn[t] if ok[t] else None).selected_action)
    t0, c0 = time.perf_counter(), time.process_time()
    counts = []
    for t in range(warmup, len(Fn)):
        e = flt.step(Fn[t] if ok[t] else None)
        counts.append(e.counts)
        sel.append(e.selected_action)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    n = len(Fn) - warmup
    c = np.array(counts)
    return {"fps": n / dt, "fps_per_cpu_second": n / dc,
            "models_with_particles_mean": float((c > 0).sum(1).mean()),
            "selection_accuracy": float(np.mean(np.array(sel) == np.array(labels)))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="training frames per model")
    ap.add_argument("--iters", type=int, default=30, help="L-BFGS iterations per GPDM")
    ap.add_argument("--features", type=int, default=1152)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--per-model", type=int, default=500, help="particles per model")
    args = ap.parse_args()
    with torch_threads(args.threads):
        run(args)


def run(args: argparse.Namespace) -> None:
    """The benchmark with parsed ``args`` (torch's thread count set by the caller)."""
    load0 = round(os.getloadavg()[0], 2)  # the machine is shared: wall-clock figures vary

    actions = list(GAITS)  # the paper's Set 3: six gaits
    t0 = time.perf_counter()
    bank6, proj, fit_s = stand_in_bank(actions, args.frames, args.iters, args.features)
    build_s = time.perf_counter() - t0
    results = {}
    for M in (1, 2, 6):
        # the first M models; their portals into models left out are dropped (on copies)
        models = [SimpleNamespace(**{**vars(m), "portal_target_model": np.where(
            m.portal_target_model < M, m.portal_target_model, -1)}) for m in bank6.models[:M]]
        bank = SimpleNamespace(kind="independent", actions=actions[:M], models=models,
                               normalize=bank6.normalize)
        seq = procedural_sequence([(a, 60) for a in actions[:M]] if M > 1 else [(actions[0], 120)],
                                  seed=99)
        feats = forward_kinematics(seq.skeleton, seq.poses).reshape(len(seq), -1) @ proj
        P = args.per_model * M
        r32 = fps(bank, feats, seq.labels, P, "float32")
        r64 = fps(bank, feats, seq.labels, P, "float64")
        rgen = fps(generic_bank(bank), feats, seq.labels, P, "float32")
        results[f"{M}_models"] = {
            "particles": P, "frames": len(feats), "fps": round(r32["fps"], 1),
            "fps_per_cpu_second": round(r32["fps_per_cpu_second"], 1),
            "fps_float64": round(r64["fps"], 1),
            "speedup_vs_float64": round(r32["fps"] / r64["fps"], 2),
            "fps_generic_likelihood": round(rgen["fps"], 1),
            "speedup_vs_generic": round(r32["fps"] / rgen["fps"], 2),
            "models_with_particles_mean": round(r32["models_with_particles_mean"], 2),
            "selection_accuracy": round(r32["selection_accuracy"], 3)}
        print(f"{M} model(s), {P} particles: {r32['fps']:.1f} frames/s "
              f"({r32['fps_per_cpu_second']:.1f} per CPU second; float64 {r64['fps']:.1f}, "
              f"generic Eq. 1 {rgen['fps']:.1f})",
              flush=True)
    out = {
        "bench": "track",
        "what": ("M5 MultiModelFilter.step, features given; GPDMs (d=6) fitted on procedural "
                 f"gaits, {args.frames} frames each, {args.iters} L-BFGS iterations, stand-in "
                 f"{args.features}-D features (random projection of joint positions), "
                 "6 portals per ordered pair of models at nearest pose pairs"),
        "samples_per_model": args.frames,
        "feature_dim": args.features,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": load0,
        "fit_seconds_per_model": round(float(np.mean(fit_s)), 2),
        "build_seconds": round(build_s, 1),
        **results,
        "target_6x500_fps": 30,
        "meets_target": results["6_models"]["fps"] >= 30,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
