"""The bodies of the ``hulltrack`` subcommands (the parser is tools/cli.py, which calls
``COMMANDS[name](args)``); each reads its parsed arguments, calls the pipeline and prints."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hulltrack.motion.mocap import load_mocap
from hulltrack.motion.procedural import ACTIONS, procedural_sequence
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import pipeline
from hulltrack.tools.demo import run_demo
from hulltrack.tools.experiment import run_experiment
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tools.recon_settings import ReconSettings
from hulltrack.tools.recordings import log_capture
from hulltrack.tools.studio.synth import FRAME_STORAGE, synthesize_capture
from hulltrack.tools.subjects import body_params

__all__ = ["COMMANDS"]

_RECON_OPTIONS = ("voxel", "backend", "tolerance", "use_color")


def _recon_settings(args: argparse.Namespace) -> ReconSettings:
    return ReconSettings(**{k: getattr(args, k) for k in _RECON_OPTIONS})


def _recon_asked(args: argparse.Namespace) -> dict:
    """The reconstruction options given on the command line (those of ``track`` default to
    None: the bank's)."""
    return {k: getattr(args, k) for k in _RECON_OPTIONS if getattr(args, k) is not None}


def _motion_from_args(args: argparse.Namespace):
    """The Motion a ``synth`` call asks for: a mocap file or procedural actions."""
    if args.bvh is not None:
        motion = load_mocap(args.bvh, fps=args.fps)
    elif args.amc is not None:
        if args.asf is None:
            raise ValueError("--amc needs --asf (the skeleton file)")
        motion = load_mocap(args.amc, asf=args.asf, fps=args.fps)
    else:
        actions = [a.strip() for a in args.motion.split(",") if a.strip()]
        unknown = [a for a in actions if a not in ACTIONS]
        if unknown:
            raise ValueError(f"unknown procedural action(s) {unknown}; known: {list(ACTIONS)}")
        motion = procedural_sequence([(a, args.frames_per_action) for a in actions],
                                     fps=args.fps, body=body_params(args.body), seed=args.seed)
    if args.frames is not None:
        start, stop, _ = args.frames.indices(len(motion))
        if stop <= start:
            raise ValueError(f"--frames selects no frame of the {len(motion)}-frame motion")
        motion = motion.slice(start, stop)
    return motion


def cmd_synth(args: argparse.Namespace) -> int:
    motion = _motion_from_args(args)
    cameras = ring_rig(n=args.cameras, size=args.size)
    out = synthesize_capture(motion, args.out, cameras=cameras, size=args.size, fps=args.fps,
                             seed=args.seed, placement=args.placement,
                             video=FRAME_STORAGE[args.frames_as])
    if args.rrd is not None:
        log_capture(Capture.open(out), args.rrd)
        print(f"wrote {args.rrd}")
    print(f"wrote capture {out}: {len(motion)} frames, {len(cameras)} cameras at "
          f"{args.size[0]}x{args.size[1]}")
    return 0


def cmd_reconstruct(args: argparse.Namespace) -> int:
    cap = Capture.open(args.capture)
    hulls = pipeline.reconstruct(cap, _recon_settings(args), rrd=args.rrd,
                                 skip_bad_frames=args.skip_bad_frames, force=args.force)
    counts = np.array([len(b) for b in hulls.body])
    print(f"{len(hulls)} hulls, voxel {hulls.voxel * 1000:.0f} mm, grid {hulls.shape}; "
          f"occupied voxels per frame: median {int(np.median(counts)) if len(counts) else 0}")
    if hulls.bad_frames:
        print(f"skipped {len(hulls.bad_frames)} bad frame(s):")
        for i, msg in sorted(hulls.bad_frames.items()):
            print(f"  frame {i}: {msg}")
    if args.rrd:
        print(f"wrote {args.rrd} (open it with: rerun {args.rrd})")
    return 0


def cmd_describe(args: argparse.Namespace) -> int:
    cap = Capture.open(args.capture)
    fs, _ = pipeline.describe(cap, _recon_settings(args), feature=args.feature,
                              camera=args.camera, rrd=args.rrd, force=args.force,
                              volume_norm=args.volume_norm)
    shape = fs.values.shape if fs.values is not None else fs.contexts.shape
    print(f"{args.feature} features of {cap.n_frames} frames: {shape}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    actions: dict[str, list[Path]] = {}
    for spec in args.action:
        if "=" not in spec:
            raise ValueError(f"--action takes NAME=CAPTURE, got {spec!r}")
        name, path = spec.split("=", 1)
        actions.setdefault(name, []).append(Path(path))  # repeated: one capture per clip
    bank = pipeline.train(actions, args.out, kind=args.kind, feature=args.feature,
                          recon=_recon_settings(args), add=args.add, iters=args.iters,
                          seed=args.seed, rrd=args.rrd, volume_norm=args.volume_norm)
    print(f"wrote bank {args.out}: {bank.kind}, {bank.feature_type}, actions {list(bank.actions)}")
    return 0


def cmd_track(args: argparse.Namespace) -> int:
    out = args.out or pipeline.default_track_path(args.capture, args.bank, args.method,
                                                  args.particles, args.seed)
    result = pipeline.track(args.capture, args.bank, method=args.method,
                            particles=args.particles, seed=args.seed,
                            recon=_recon_asked(args) or None, out=out, rrd=args.rrd)
    note = pipeline.respread_message(result)
    if note:
        print(note)
    print(f"wrote track {out}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    report = pipeline.evaluate(args.track)
    # with --json, stdout holds exactly the one JSON object (for scripts); the summary for a
    # person goes to stderr then
    say = functools.partial(print, file=sys.stderr if args.json else sys.stdout)
    say(f"RMS joint error: {report['rms_mm']:.1f} mm over {report['frames']} frames")
    for action, rms in report.get("per_action_rms_mm", {}).items():
        say(f"  {action:>16}: {rms:.1f} mm")
    if report.get("selection_accuracy") is not None:
        say(f"selected model = true action on {100 * report['selection_accuracy']:.1f}% of frames")
    if args.json:
        print(json.dumps(to_jsonable(report), allow_nan=False))
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    run_experiment(data=args.data, out=args.out, quick=args.quick,
                   sets=None if args.sets is None else [int(s) for s in args.sets.split(",")],
                   protocol=args.protocol, jobs=args.jobs)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    run_demo(out=args.out, rrd=args.rrd, size=args.size, particles=args.particles, seed=args.seed)
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "synth": cmd_synth, "reconstruct": cmd_reconstruct, "describe": cmd_describe,
    "train": cmd_train, "track": cmd_track, "evaluate": cmd_evaluate,
    "experiment": cmd_experiment, "demo": cmd_demo,
}
