"""The bodies of the ``hulltrack`` subcommands (the parser is tools/cli.py, which calls
``COMMANDS[name](args)`` inside its error boundary); each reads its parsed arguments, calls
the pipeline, logs what it did and writes its result to stdout (``logs.result``: the path it
wrote, the evaluation), as tools/cli.py's docstring says."""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from hulltrack.motion.mocap import load_mocap
from hulltrack.motion.procedural import ACTIONS, procedural_sequence
from hulltrack.tools import logs, pipeline
from hulltrack.tools.demo import run_demo
from hulltrack.tools.experiment import run_experiment
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.errors import UserError, reading
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tools.recon_settings import ReconSettings
from hulltrack.tools.recordings import log_capture
from hulltrack.tools.studio.synth import FRAME_STORAGE, synthesize_capture
from hulltrack.tools.subjects import body_params
from hulltrack.tracker.budget import budget_summary

__all__ = ["COMMANDS"]

log = logging.getLogger(__name__)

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
        with reading(args.bvh):
            motion = load_mocap(args.bvh, fps=args.fps)
    elif args.amc is not None:
        if args.asf is None:
            raise UserError("--amc needs --asf (the skeleton file)")
        with reading(args.amc):
            motion = load_mocap(args.amc, asf=args.asf, fps=args.fps)
    else:
        actions = [a.strip() for a in args.motion.split(",") if a.strip()]
        unknown = [a for a in actions if a not in ACTIONS]
        if unknown or not actions:
            raise UserError(f"--motion: unknown procedural action(s) {unknown or actions}; "
                            f"known: {', '.join(ACTIONS)}")
        motion = procedural_sequence([(a, args.frames_per_action) for a in actions],
                                     fps=args.fps, body=body_params(args.body), seed=args.seed)
    if args.frames is not None:
        start, stop, _ = args.frames.indices(len(motion))
        if stop <= start:
            raise UserError(f"--frames selects no frame of the {len(motion)}-frame motion")
        motion = motion.slice(start, stop)
    if getattr(args, "labels", None):
        motion = replace(motion, labels=frame_labels(args.labels, len(motion)))
    return motion


def frame_labels(ranges: list[tuple[str, int, int | None]], n: int) -> list[str]:
    """One action per frame from ``--labels``' ranges [(action, A, B or None: the end)]: they
    must cover the n frames once each, in order."""
    out: list[str] = []
    for name, a, b in ranges:
        b = n if b is None else b
        if a != len(out) or not a < b <= n:
            raise UserError(f"--labels: {name}:{a}-{b if b != n else ''} does not continue the "
                            f"ranges at frame {len(out)} within the {n} frames")
        out += [name] * (b - a)
    if len(out) != n:
        raise UserError(f"--labels: frames {len(out)}-{n} have no action")
    return out


def cmd_synth(args: argparse.Namespace) -> int:
    if args.out.exists():  # refused before rendering, in the CLI's words
        raise UserError(f"{args.out}: exists; synth writes a new capture (remove it or choose "
                        "another --out)")
    motion = _motion_from_args(args)
    out = synthesize_capture(motion, args.out, size=args.size, fps=args.fps, seed=args.seed,
                             placement=args.placement, video=FRAME_STORAGE[args.frames_as],
                             rig=args.rig, n_cameras=args.cameras)
    if args.rrd is not None:
        log_capture(Capture.open(out), args.rrd)
        log.info("wrote %s (open it with: rerun %s)", args.rrd, args.rrd)
    log.info("wrote capture %s: %d frames, %d cameras at %dx%d (rig %s)", out, len(motion),
             args.cameras, *args.size, args.rig)
    logs.result(str(out))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    # issue 12 §1; the steps and the sanity report are logged by tools/studio_import
    from hulltrack.tools.studio_import import import_recording
    from hulltrack.tools.studio_import.board import parse_board
    from hulltrack.tools.studio_import.sources import parse_camera_files
    from hulltrack.tools.studio_import.volume import parse_volume

    report = import_recording(
        args.calibration, parse_camera_files(args.video, "--video"), args.out,
        backgrounds=parse_camera_files(args.background, "--background"), units=args.units,
        up=args.up, volume=parse_volume(args.volume) if args.volume else None, fmt=args.format,
        frames=args.frames, fps=args.fps, codec=args.codec, subject=args.subject,
        overwrite=args.overwrite, scale=args.scale,
        checkerboards=parse_camera_files(args.checkerboard, "--checkerboard"),
        board=parse_board(args.board) if args.board else None)
    failed = [c["check"] for c in report.checks if not c["ok"]]
    log.info("wrote capture %s: %d frames of %d cameras, units %s, up %s, volume %s; sanity: %s",
             args.out, report.frames[1] - report.frames[0], len(report.cameras), report.units,
             report.up, report.volume,
             "all checks passed" if not failed else "check " + ", ".join(failed))
    logs.result(str(args.out))
    return 0


def cmd_reconstruct(args: argparse.Namespace) -> int:
    cap = Capture.open(args.capture)
    hulls = pipeline.reconstruct(cap, _recon_settings(args), rrd=args.rrd,
                                 skip_bad_frames=args.skip_bad_frames, force=args.force)
    counts = np.array([len(b) for b in hulls.body])
    log.info("%d hulls, voxel %.0f mm, grid %s; occupied voxels per frame: median %d",
             len(hulls), hulls.voxel * 1000, hulls.shape,
             int(np.median(counts)) if len(counts) else 0)
    if hulls.bad_frames:
        log.warning("skipped %d bad frame(s):", len(hulls.bad_frames))
        for i, msg in sorted(hulls.bad_frames.items()):
            log.warning("  frame %d: %s", i, msg)
    if args.rrd:
        log.info("wrote %s (open it with: rerun %s)", args.rrd, args.rrd)
    return 0


def cmd_describe(args: argparse.Namespace) -> int:
    cap = Capture.open(args.capture)
    fs, _ = pipeline.describe(cap, _recon_settings(args), feature=args.feature,
                              camera=args.camera, rrd=args.rrd, force=args.force,
                              volume_norm=args.volume_norm)
    shape = fs.values.shape if fs.values is not None else fs.contexts.shape
    log.info("%s features of %d frames: %s", args.feature, cap.n_frames, shape)
    if fs.scale is not None:
        h, r, n = fs.scale
        # the units of every value: a wrong height (a subject that never stands up) shows here
        log.info("in units of the subject (%s): height %.3f m, radius %.3f m, %d surface "
                 "voxels a frame", args.volume_norm, h, r, round(n))
    if args.rrd:
        log.info("wrote %s (open it with: rerun %s)", args.rrd, args.rrd)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    actions: dict[str, list[Path]] = {}
    for spec in args.action:
        name, eq, path = spec.partition("=")
        if not (eq and name and path):
            raise UserError(f"--action takes NAME=CAPTURE, got {spec!r}")
        actions.setdefault(name, []).append(Path(path))  # repeated: one capture per clip
    for paths in actions.values():  # every capture opens before the first one is worked on
        for path in paths:
            Capture.open(path)
    bank = pipeline.train(actions, args.out, kind=args.kind, feature=args.feature,
                          recon=_recon_settings(args), add=args.add, iters=args.iters,
                          seed=args.seed, rrd=args.rrd, volume_norm=args.volume_norm,
                          overwrite=args.overwrite, camera=args.camera,
                          pose_weight=args.pose_weight)
    log.info("wrote bank %s: %s, %s, actions %s", args.out, bank.kind, bank.feature_type,
             list(bank.actions))
    if args.rrd:
        log.info("wrote %s (open it with: rerun %s)", args.rrd, args.rrd)
    logs.result(str(args.out))
    return 0


def cmd_track(args: argparse.Namespace) -> int:
    settings = dict(args.tracker or ())
    pipeline.tracker_config(args.particles, args.heading, settings)  # refused before any work
    out = args.out or pipeline.default_track_path(args.capture, args.bank, args.method,
                                                  args.particles, args.seed,
                                                  heading=args.heading, tracker=settings,
                                                  oracle=args.oracle)
    result = pipeline.track(args.capture, args.bank, method=args.method,
                            particles=args.particles, seed=args.seed,
                            recon=_recon_asked(args) or None, out=out, rrd=args.rrd,
                            height=args.height, heading=args.heading, tracker=settings,
                            oracle=args.oracle)
    note = pipeline.respread_message(result)
    if note:
        log.info(note)
    log.info("wrote track %s", out)
    if args.rrd:
        log.info("wrote %s (open it with: rerun %s)", args.rrd, args.rrd)
    logs.result(str(out))
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    report = pipeline.evaluate(args.track, budget=args.budget, rrd=args.rrd)
    lines = [f"RMS joint error: {report['rms_mm']:.1f} mm over {report['frames']} frames"]
    lines += [f"  {action:>16}: {rms:.1f} mm"
              for action, rms in report.get("per_action_rms_mm", {}).items()]
    if report.get("heading_error_deg") is not None:
        h = report["heading_error_deg"]
        lines.append(f"heading error: median {h['median']:.1f} deg, RMS {h['rms']:.1f} deg")
    if report.get("selection_accuracy") is not None:
        lines.append(f"selected model = true action on "
                     f"{100 * report['selection_accuracy']:.1f}% of frames")
    if report.get("budget") is not None:
        lines += budget_summary(report["budget"])
    if args.json:
        # stdout holds exactly the one JSON object (for scripts); the summary is a message
        for line in lines:
            log.info(line)
        logs.result(json.dumps(to_jsonable(report), allow_nan=False))
    else:
        logs.result("\n".join(lines))
    return 0


def _track_again(track: Path) -> str:
    """The command that makes ``track`` again with its world motion: from its sidecar (the
    capture, bank, method, particles and seed it was made with) when that reads, else with
    placeholders."""
    import shlex

    from hulltrack.tools.io.jsonio import read_json

    try:
        meta = read_json(track.with_suffix(".json"), "track sidecar")
    except (OSError, ValueError):
        meta = None
    if not isinstance(meta, dict) or not {"capture", "bank"} <= meta.keys():
        return f"hulltrack track CAPTURE --bank BANK --out {shlex.quote(str(track))}"
    words = ["hulltrack", "track", str(meta["capture"]), "--bank", str(meta["bank"])]
    for key in ("method", "particles", "seed"):
        if meta.get(key) is not None:
            words += [f"--{key}", str(meta[key])]
    return shlex.join([*words, "--out", str(track)])


def cmd_export(args: argparse.Namespace) -> int:
    # issue 12 §4: a track's world motion through tools/io/motion_export.py
    from hulltrack.tools.io.motion_export import EXPORT_FORMATS, export_motion
    from hulltrack.tools.io.track_file import load_track, load_world

    fmt = args.format or args.out.suffix.lstrip(".").lower()
    if fmt not in EXPORT_FORMATS:
        raise UserError(f"{args.out}: give --format ({', '.join(EXPORT_FORMATS)}); the "
                         "suffix does not say")
    result, world = load_track(args.track), load_world(args.track)
    if world is None:
        raise UserError(f"{args.track}: a version-1 track, without the world motion (root, "
                         "heading, skeleton) that export needs; make it again: "
                         f"{_track_again(args.track)}")
    export_motion(fmt, args.out, world, result.poses,
                  meta={"track": str(args.track), "method": result.method})
    log.info("wrote %s: %d frames at %g fps, %s, skeleton from the %s", args.out,
             result.n_frames, world.fps, fmt, world.skeleton_source)
    logs.result(str(args.out))
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    """``hulltrack batch`` (issue 15); exit code 1 when a capture failed."""
    from hulltrack.tools.batch import run_batch
    from hulltrack.tools.batch.inputs import resolve_captures
    from hulltrack.tools.batch.tasks import resolve_settings

    captures = resolve_captures(args.captures, args.list)
    if not captures:
        raise UserError("batch: no captures given (paths, globs or --list FILE)")
    settings = resolve_settings(args.bank, _recon_asked(args), args.skip_bad_frames,
                                args.feature, args.camera, args.volume_norm, args.method,
                                args.particles, args.seed, args.budget)
    result = run_batch(captures, [s.strip() for s in args.stages.split(",") if s.strip()],
                       settings, out=args.out, scheduler=args.scheduler, workers=args.workers)
    s = result.summary
    log.info("batch: %d of %d captures done in %.1f s; peak memory per worker %.0f MB",
             len(s["captures"]) - s["failed"], len(s["captures"]), s["seconds"],
             s["peak_rss_mb"] or 0)
    logs.result(str(args.out / "summary.md"))
    return result.exit_code


def cmd_experiment(args: argparse.Namespace) -> int:
    run_experiment(data=args.data, out=args.out, quick=args.quick, sets=args.sets,
                   protocol=args.protocol, jobs=args.jobs, scheduler=args.scheduler,
                   spec_file=args.spec, track_seeds=args.seeds)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    # everything the demo makes goes under --out, the recording too unless --rrd says
    run_demo(out=args.out, rrd=args.rrd if args.rrd is not None else args.out / "demo.rrd",
             size=args.size, particles=args.particles, seed=args.seed)
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "synth": cmd_synth, "import": cmd_import, "reconstruct": cmd_reconstruct,
    "describe": cmd_describe,
    "train": cmd_train, "track": cmd_track, "evaluate": cmd_evaluate,
    "export": cmd_export, "experiment": cmd_experiment, "demo": cmd_demo,
    "batch": cmd_batch,
}
