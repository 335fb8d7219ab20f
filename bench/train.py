"""Learning speed of the model bank (Sec. 4.4): independent models (L1-L3) against one unified
model (M1) on the same frames.

Banks of 2 (walk, jog: the paper's set 2), 4 and 6 (set 3: + slow_walk, fast_walk, stride,
stop_and_start) procedural actions of ``--frames`` frames each. Per bank, in this one process:
the seconds of ``build_bank(kind="independent")`` (path synthesis, path features and one GPDM
per action, L1-L3) and of ``build_bank(kind="unified")`` (one GPDM of all frames), both with the
same cap of ``--iters`` L-BFGS iterations, their ratio unified / independent, and the
objectives reached. Then the time of one ``--frames``-frame action model trained with the
default ``GPDMConfig`` (its own iteration cap, ``--full-iters``), the "300-frame action model"
target.

At convergence (``--converge-frames``, 0 skips it): the same banks, of fewer frames per action
so that the unified model can run to its stop, each GPDM trained until the relative stop rule
(``GPDMConfig.rel_tolerance`` over ``stall_window`` iterations, the same rule for both
routes, ``--rel-tol``) or ``--converge-max-iter``. L-BFGS's own absolute tolerances are
practically never met on a GPDM, so "trained until the stop rule" means this rule.

Per bank: wall and CPU seconds (the process's, one torch thread: CPU time is the robust
figure on a shared machine), the independent route split into GPDM fits and the rest (path
synthesis, path features, normalization), iterations and evaluations, and three ratios:
unified / independent in CPU seconds of the whole build, of the GPDM fits only, and per
objective evaluation (what remains when the iteration counts are taken out). ``--feature-rank``
sets ``GPDMConfig.feature_rank`` for both routes (an approximation, off by default).

Features: to keep the bench self-contained (no rendering, no carving), a STAND-IN of the
volume descriptor's dimension: a fixed random linear map (seed 0) of the 51 root-centred,
heading-free joint coordinates to 1152-D, plus Gaussian noise (1 % of the feature std); path
features are the same map of the synthesized joint positions. The GPDM cost depends on the
feature dimension and the sample count, not on what the features are.

Run:  OMP_NUM_THREADS=1 .venv/bin/python bench/train.py [--frames 300] [--iters 15] [--threads 1]
      [--converge-frames 100] [--rel-tol 1e-3] [--feature-rank R]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Self

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hulltrack.motion.bank import ActionData, build_bank, building
from hulltrack.motion.gpdm import GPDMConfig
from hulltrack.motion.paths import pose_frame_positions
from hulltrack.motion.procedural import procedural_motion
from hulltrack.motion.threads import torch_threads

ORDER = ("walk", "jog", "slow_walk", "fast_walk", "stride", "stop_and_start")
FEATURE_DIM = 1152


class StandInFeatures:
    """Fixed random projection of joint positions to ``dim`` values, plus seeded noise."""

    def __init__(self, dim: int = FEATURE_DIM, noise: float = 0.01, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.proj = rng.standard_normal((51, dim)) / np.sqrt(51)
        self.noise = noise
        self.rng = np.random.default_rng(seed + 1)

    def __call__(self, positions: np.ndarray) -> np.ndarray:
        f = positions.reshape(len(positions), -1) @ self.proj
        return f + self.noise * f.std() * self.rng.standard_normal(f.shape)

    def path_features(self, a: ActionData, b: ActionData, path) -> np.ndarray:
        f = self(path.positions)
        f[0], f[-1] = a.features[path.i], b.features[path.j]
        return f


def make_actions(frames: int, feats: StandInFeatures) -> list[ActionData]:
    out = []
    for k, name in enumerate(ORDER):
        m = procedural_motion(name, frames, seed=k)
        out.append(ActionData(name, m, feats(pose_frame_positions(m))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per action (capped banks)")
    ap.add_argument("--iters", type=int, default=15, help="L-BFGS cap, equal for both kinds")
    ap.add_argument("--sizes", default="2,4,6", help="numbers of actions")
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1: on the shared 2-core machine 2 threads oversubscribe)",
    )
    ap.add_argument(
        "--full-iters",
        type=int,
        default=GPDMConfig().max_iter,
        help="iteration cap of the single full action model (0: skip it)",
    )
    ap.add_argument("--converge-frames", type=int, default=100,
                    help="frames per action of the banks trained to convergence (0: skip)")
    ap.add_argument("--converge-sizes", default="6", help="numbers of actions, at convergence")
    ap.add_argument("--rel-tol", type=float, default=1e-3,
                    help="GPDMConfig.rel_tolerance of the runs to convergence")
    ap.add_argument("--stall-window", type=int, default=50, help="GPDMConfig.stall_window")
    ap.add_argument("--converge-max-iter", type=int, default=5000,
                    help="iteration cap of the runs to convergence (a safety net)")
    ap.add_argument("--feature-rank", type=int, default=None,
                    help="GPDMConfig.feature_rank for both routes (default: every feature)")
    args = ap.parse_args()
    with torch_threads(args.threads):
        result = run(args)
    print(json.dumps(result))


class _FitClock:
    """CPU seconds of each ``fit_gpdm`` call made by ``build_bank``, in call order (the fit
    report keeps wall seconds only: a bank's files hold no timing that would differ between
    two identical runs)."""

    def __init__(self) -> None:
        self.cpu: list[float] = []
        self._fit = building.fit_gpdm

    def __enter__(self) -> Self:
        def timed(*args, **kwargs):
            c0 = time.process_time()
            out = self._fit(*args, **kwargs)
            self.cpu.append(time.process_time() - c0)
            return out

        building.fit_gpdm = timed
        return self

    def __exit__(self, *exc) -> None:
        building.fit_gpdm = self._fit


def _timed(fn):
    """(result, wall seconds, CPU seconds of this process) of fn()."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def compare(actions: list[ActionData], feats: StandInFeatures, cfg: GPDMConfig) -> dict:
    """Both routes on the same actions and config, in this process; their figures and ratios."""
    with _FitClock() as ind_clock:
        ind, t_ind, c_ind = _timed(lambda: build_bank(
            actions, "independent", path_feature_fn=feats.path_features, gpdm_config=cfg))
    with _FitClock() as uni_clock:
        uni, t_uni, c_uni = _timed(lambda: build_bank(actions, "unified", gpdm_config=cfg))
    (um,) = uni.models
    (u_cpu,) = uni_clock.cpu
    gp_cpu = sum(ind_clock.cpu)
    gp_eval = sum(c / m.report["evaluations"] for c, m in zip(ind_clock.cpu, ind.models))
    u_eval = u_cpu / um.report["evaluations"]
    return {
        "actions": len(actions),
        "frames": sum(len(a.motion) for a in actions),
        "independent": {
            "seconds": round(t_ind, 3),
            "cpu_seconds": round(c_ind, 3),
            "gpdm_cpu_seconds": round(gp_cpu, 3),
            "other_cpu_seconds": round(c_ind - gp_cpu, 3),
            "samples_per_model": [m.n_samples for m in ind.models],
            "synthesized_samples": int(sum(m.sample_is_synthetic.sum() for m in ind.models)),
            "paths": len(ind.paths),
            "iterations": [m.report["iterations"] for m in ind.models],
            "evaluations": [m.report["evaluations"] for m in ind.models],
            "stopped": [m.report["stop_rule"] for m in ind.models],
            "objective": [round(m.report["objective"], 2) for m in ind.models],
            "objective_sum": round(sum(m.report["objective"] for m in ind.models), 2),
            "cpu_seconds_per_model": [round(c, 3) for c in ind_clock.cpu],
            "cpu_seconds_per_evaluation_sum": round(gp_eval, 5),
        },
        "unified": {
            "seconds": round(t_uni, 3),
            "cpu_seconds": round(c_uni, 3),
            "samples": um.n_samples,
            "iterations": um.report["iterations"],
            "evaluations": um.report["evaluations"],
            "stopped": um.report["stop_rule"],
            "objective": round(um.report["objective"], 2),
            "cpu_seconds_per_evaluation": round(u_eval, 5),
        },
        "ratio_unified_over_independent": round(c_uni / c_ind, 2),
        "ratio_wall": round(t_uni / t_ind, 2),
        "ratio_gpdm_only": round(u_cpu / gp_cpu, 2),
        "ratio_per_evaluation": round(u_eval / gp_eval, 2),
    }


def run(args: argparse.Namespace) -> dict:
    """The bench of ``main``'s arguments; returns its JSON object."""
    sizes = [int(s) for s in args.sizes.split(",") if s]
    conv_sizes = [int(s) for s in args.converge_sizes.split(",") if s]
    if max(sizes + conv_sizes) > len(ORDER):
        raise SystemExit(f"at most {len(ORDER)} actions")

    feats = StandInFeatures()
    actions = make_actions(args.frames, feats)
    cfg = GPDMConfig(max_iter=args.iters, num_threads=args.threads,
                     feature_rank=args.feature_rank)
    # warm-up: torch's first linear-algebra calls carry seconds of one-off set-up
    build_bank(
        [ActionData("warmup", actions[0].motion.slice(0, 40), actions[0].features[:40])],
        "independent",
        gpdm_config=GPDMConfig(max_iter=3, num_threads=args.threads),
    )
    banks = []
    for n in sizes:
        row = compare(actions[:n], feats, cfg)
        banks.append(row)
        print(f"{n} actions, cap {args.iters}: independent {row['independent']['cpu_seconds']:.1f} "
              f"CPU s, unified {row['unified']['cpu_seconds']:.1f} CPU s, "
              f"ratio {row['ratio_unified_over_independent']:.2f}", flush=True)

    converged = []
    if args.converge_frames > 0:
        c_actions = make_actions(args.converge_frames, feats)
        c_cfg = GPDMConfig(max_iter=args.converge_max_iter, num_threads=args.threads,
                           rel_tolerance=args.rel_tol, stall_window=args.stall_window,
                           feature_rank=args.feature_rank)
        for n in conv_sizes:
            row = compare(c_actions[:n], feats, c_cfg)
            converged.append(row)
            print(f"{n} actions to convergence: independent "
                  f"{row['independent']['cpu_seconds']:.1f} CPU s "
                  f"({row['independent']['iterations']} it.), unified "
                  f"{row['unified']['cpu_seconds']:.1f} CPU s ({row['unified']['iterations']} it.), "
                  f"ratio {row['ratio_unified_over_independent']:.2f}", flush=True)

    full = None
    if args.full_iters > 0:
        cfg_full = GPDMConfig(max_iter=args.full_iters, num_threads=args.threads,
                              feature_rank=args.feature_rank)
        (model,), t_full, c_full = _timed(
            lambda: build_bank(actions[:1], "independent", gpdm_config=cfg_full).models)
        rep = model.report
        full = {
            "frames": args.frames,
            "seconds": round(t_full, 3),
            "cpu_seconds": round(c_full, 3),
            "iterations": rep["iterations"],
            "max_iter": args.full_iters,
            "stopped": rep["stopped"],
            "objective": round(rep["objective"], 2),
            "target_seconds": 30.0,
            "meets_target": bool(c_full < 30.0),
        }
        print(
            f"one {args.frames}-frame model, cap {args.full_iters}: {c_full:.1f} CPU s "
            f"({rep['iterations']} iterations, {rep['stopped']})",
            flush=True,
        )

    six = next((b for b in banks if b["actions"] == 6), None)
    six_c = next((b for b in converged if b["actions"] == 6), None)
    result = {
        "bench": "train",
        "features": f"stand-in: fixed random projection of the 51 joint coordinates to "
        f"{FEATURE_DIM}-D plus 1% noise (not the volume descriptor)",
        "frames_per_action": args.frames,
        "iteration_cap": args.iters,
        "feature_rank": args.feature_rank,
        "threads": args.threads,
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "torch": torch.__version__,
        "python": platform.python_version(),
        "banks": banks,
        "at_convergence": {
            "frames_per_action": args.converge_frames,
            "rel_tolerance": args.rel_tol,
            "stall_window": args.stall_window,
            "max_iter": args.converge_max_iter,
            "banks": converged,
        },
        "action_model": full,
        "target_ratio_6_actions": 10.0,
        "ratio_6_actions": None if six is None else six["ratio_unified_over_independent"],
        "ratio_6_actions_at_convergence": (
            None if six_c is None else six_c["ratio_unified_over_independent"]),
    }
    return result


if __name__ == "__main__":
    main()
