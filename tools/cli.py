"""``hulltrack``: the command line, one subcommand per stage, composing on capture directories.

    hulltrack synth        mocap or procedural motion -> a synthetic studio capture
    hulltrack reconstruct  capture -> silhouettes and voxel visual hulls (cached)
    hulltrack describe     capture -> volume descriptors or shape contexts (cached)
    hulltrack train        captures of actions -> a model bank
    hulltrack track        capture + bank -> poses per frame
    hulltrack evaluate     track -> RMS error (mm), per action, model-selection accuracy
    hulltrack experiment   the paper's Tables 1 and 2 on real mocap
    hulltrack demo         everything above on the built-in procedural studio
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hulltrack.descriptors.volume import VOLUME_NORMS
from hulltrack.motion import registry
from hulltrack.tools.recon_settings import BACKENDS, DEFAULT_RECON
from hulltrack.tools.rrd_options import add_recording_args
from hulltrack.tools.subjects import SUBJECTS


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from exc
    return w, h


def _frames(text: str) -> slice:
    try:
        a, b = text.split(":")
        return slice(int(a) if a else None, int(b) if b else None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"frames must be A:B, got {text!r}") from exc


def _recon_args(p: argparse.ArgumentParser, of_bank: bool = False) -> None:
    """The reconstruction settings; ``of_bank``: for a command that uses the bank's own (the
    options then default to None, and a value given must equal the bank's)."""
    d = DEFAULT_RECON
    note = "; default and only allowed value: the bank's" if of_bank else ""

    def default(value):
        return None if of_bank else value

    p.add_argument("--voxel", type=float, default=default(d.voxel),
                   help=f"voxel edge in metres ({d.voxel}{note})")
    p.add_argument("--backend", choices=BACKENDS, default=default(d.backend),
                   help="fast: vectorized centre-projection hull; open3d: "
                        f"VoxelGrid.carve_silhouette ({d.backend}{note})")
    p.add_argument("--tolerance", type=int, default=default(d.tolerance),
                   help=f"a voxel survives when at most k views see it as background "
                        f"({d.tolerance}{note})")
    p.add_argument("--use-color", action="store_true", default=default(d.use_color),
                   help=f"add the colour cue to background subtraction (off{note})")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="hulltrack",
        description="3D human pose tracking in multi-camera studios with visual hulls, "
                    "multi-action GPDMs and a multi-model particle filter.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("synth", help="render a synthetic studio capture of a motion")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--bvh", type=Path, help="a BVH mocap file")
    src.add_argument("--amc", type=Path, help="an AMC mocap file (with --asf)")
    src.add_argument("--motion", help="procedural actions, comma-separated, e.g. walk,jog,walk")
    p.add_argument("--asf", type=Path, help="the ASF skeleton of --amc")
    p.add_argument("--out", type=Path, required=True, help="capture directory to write")
    p.add_argument("--cameras", type=int, default=8, help="cameras on the ring (8)")
    p.add_argument("--size", type=_size, default=(1024, 768), help="image size WxH (1024x768)")
    p.add_argument("--fps", type=float, default=30.0, help="capture frame rate (30)")
    p.add_argument("--frames", type=_frames, help="frame range A:B of the motion")
    p.add_argument("--frames-per-action", type=int, default=90,
                   help="frames of each procedural action (90)")
    p.add_argument("--body", choices=tuple(SUBJECTS), default="training",
                   help="procedural body proportions (training or test subject)")
    p.add_argument("--placement", choices=("treadmill", "world"), default="treadmill",
                   help="treadmill: horizontal translation and mean heading removed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rrd", type=Path, help="write a rerun recording of the capture")
    p.add_argument("--frames-as", choices=("png", "lossless-video", "video"), default="png",
                   help="store the frames as PNG files, one lossless FFV1 video per camera, or "
                        "one lossy MPEG-4 video per camera (README, Storage)")

    p = sub.add_parser("reconstruct", help="silhouettes and voxel visual hulls of a capture")
    p.add_argument("capture", type=Path)
    _recon_args(p)
    p.add_argument("--skip-bad-frames", action="store_true",
                   help="skip frames whose views are missing or unreadable (listed at the end)")
    p.add_argument("--force", action="store_true", help="recompute even when cached")
    p.add_argument("--rrd", type=Path)

    p = sub.add_parser("describe", help="per-frame features of a capture")
    p.add_argument("capture", type=Path)
    p.add_argument("--feature", choices=registry.FEATURE_TYPES, default="volume")
    p.add_argument("--camera", help="view of the shape contexts (first camera)")
    p.add_argument("--volume-norm", choices=VOLUME_NORMS, default=VOLUME_NORMS[0],
                   help="volume descriptor units: subject (heights, radii and counts in units of "
                        "the capture's own subject) or metric (the paper's)")
    _recon_args(p)
    p.add_argument("--force", action="store_true")
    p.add_argument("--rrd", type=Path)

    p = sub.add_parser("train", help="train a model bank from captures of actions")
    p.add_argument("--action", action="append", required=True, metavar="NAME=CAPTURE",
                   help="an action and a training capture of it; repeat for every action (and for "
                        "several clips of one action)")
    p.add_argument("--out", type=Path, required=True, help="bank directory")
    p.add_argument("--kind", choices=registry.BANK_KINDS, default="independent")
    p.add_argument("--feature", choices=registry.FEATURE_TYPES, default="volume")
    p.add_argument("--add", action="store_true",
                   help="add the --action(s) to the existing bank --out (trains only them)")
    p.add_argument("--volume-norm", choices=VOLUME_NORMS, default=VOLUME_NORMS[0],
                   help="volume descriptor units: subject (heights, radii and counts in units of "
                        "the capture's own subject) or metric (the paper's)")
    p.add_argument("--iters", type=int, default=None, help="L-BFGS iterations per model")
    _recon_args(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rrd", type=Path)

    p = sub.add_parser("track", help="track the pose through a capture with a bank")
    p.add_argument("capture", type=Path)
    p.add_argument("--bank", type=Path, required=True)
    p.add_argument("--method", choices=registry.METHODS, default="M5")
    p.add_argument("--particles", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="track file (default: in the capture)")
    _recon_args(p, of_bank=True)
    p.add_argument("--rrd", type=Path)

    p = sub.add_parser("evaluate", help="errors of a track against the capture's mocap")
    p.add_argument("track", type=Path)
    p.add_argument("--json", action="store_true", help="end with one JSON object")

    p = sub.add_parser("experiment", help="the paper's experiment (Tables 1, 2, Fig. 14)")
    p.add_argument("--data", type=Path, default=None, help="shared data (../shared/data)")
    p.add_argument("--out", type=Path, default=Path("experiment_out"))
    p.add_argument("--quick", action="store_true", help="fewer frames and particles")
    p.add_argument("--sets", default=None, help="sets to run, e.g. 2,4 (default: all)")
    p.add_argument("--protocol", choices=("paper", "loso", "both"), default="both",
                   help="training protocol: the paper's, leave-one-subject-out, or both")
    p.add_argument("--jobs", type=int, default=2,
                   help="worker processes (default 2: the 2 cores the time budget assumes)")

    p = sub.add_parser("demo", help="the whole pipeline on the built-in procedural studio")
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--rrd", type=Path, default=Path("demo.rrd"))
    p.add_argument("--size", type=_size, default=(512, 384))
    p.add_argument("--particles", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    # issue 14: every command with --rrd also takes the recording's image level and live viewing
    for p in sub.choices.values():
        if any("--rrd" in a.option_strings for a in p._actions):
            add_recording_args(p)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # imported once the arguments parse: the stages pull in torch, Open3D and rerun (seconds),
    # which ``--help`` and a usage error need not wait for
    from hulltrack.tools import commands
    from hulltrack.tools.rrd_options import options_from_args, set_options

    set_options(options_from_args(args))  # --rrd-images, --connect/--serve/--spawn

    try:
        return int(commands.COMMANDS[args.command](args) or 0)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"hulltrack {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
