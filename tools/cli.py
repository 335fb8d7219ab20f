"""``hulltrack``: the command line, one subcommand per stage, composing on capture directories.

    hulltrack synth        mocap or procedural motion -> a synthetic studio capture
    hulltrack import       a studio recording (videos, calibration) -> a capture
    hulltrack reconstruct  capture -> silhouettes and voxel visual hulls (cached)
    hulltrack describe     capture -> volume descriptors or shape contexts (cached)
    hulltrack train        captures of actions -> a model bank
    hulltrack track        capture + bank -> poses per frame
    hulltrack evaluate     track -> RMS error (mm), per action, model-selection accuracy,
                           and (--budget) where the error comes from
    hulltrack export       track -> world-frame motion as BVH, CSV or JSON
    hulltrack batch        any of the above stages on many captures (Dask)
    hulltrack experiment   the paper's Tables 1 and 2 on real mocap
    hulltrack demo         everything above on the built-in procedural studio

This module is the parser and the error boundary; the bodies are ``tools/commands.py``
(``COMMANDS[name](args)``). The conventions every subcommand follows, and that a new one
(``import``, ``export``, ``batch``, ...) gets by being added here:

- **Adding a subcommand** takes a block here and a function in commands.py::

      p = _command(sub, "export", "a track -> BVH, CSV or JSON in world coordinates")
      p.add_argument("track", type=Path, help="the track file")
      p.add_argument("--out", type=Path, required=True, metavar="FILE", help="...")

  and ``COMMANDS["export"] = cmd_export``. ``_command`` gives it ``-q/-v``, ``--config``,
  ``--debug``, ``--version`` and the help format; every option needs ``help=``
  (tests/tools/test_cli.py walks the parser), and the default is shown by the formatter
  (do not repeat it in the text).
- **Option names:** ``--out`` is the one thing the command makes (a capture, a bank, a
  track file, a file, or the folder everything goes under: say which with ``metavar``);
  ``--rrd FILE`` a rerun recording; inputs are positional (``capture``, ``track``) or named
  for what they are (``--bank``, ``--calibration``); the reconstruction settings come from
  ``_recon_args``. Validate values in the parser with the types below (``positive_int``,
  ``natural`` for seeds, ``positive_float``, ``int_list``), so that a wrong value is refused
  before any work starts.
- **Output:** results a script needs (the path written, the evaluation, the tables, one JSON
  object) go to stdout through ``hulltrack.tools.logs.result``; everything else is a log
  record (``logging.getLogger(__name__)``) on stderr, in the one format of tools/logs.py.
  ``-q`` leaves warnings only and turns the progress bars off; ``-v`` adds debug records.
  Progress bars come from tools/progress.py only.
- **Errors:** raise ``hulltrack.tools.io.errors.UserError`` (or an I/O error class, all of
  which derive from it) with a one-line message naming the file, camera, frame or key. The
  boundary in ``main`` (``guarded``) turns it, an ``OSError`` or a library's read error
  (``expected_errors``) into ``hulltrack CMD: error: ...`` and exit code 2; Ctrl-C into
  "interrupted" and 130; anything else is a bug: its traceback and exit code 1.
  ``--debug`` shows the traceback of a user error too. A command that goes on after a
  failure (a batch over captures) reports it the same way: ``one_line(exc)`` when
  ``isinstance(exc, expected_errors())``, else the traceback.
- **Config:** ``--config FILE.toml`` sets any option that is not a path, a positional or a
  repeatable option (tools/config_file.py); flags on the command line override it.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

from hulltrack.descriptors.volume import VOLUME_NORMS
from hulltrack.motion import registry
from hulltrack.tools import logs, progress
from hulltrack.tools.config_file import command_defaults, load_config
from hulltrack.tools.io.calibration_formats import FORMATS as CALIBRATION_FORMATS
from hulltrack.tools.recon_settings import BACKENDS, DEFAULT_RECON
from hulltrack.tools.rrd_options import DEFAULT_GRPC, RecordingOptions
from hulltrack.tools.studio_import.frame import UNITS, UPS
from hulltrack.tools.subjects import SUBJECTS

__all__ = ["build_parser", "guarded", "int_list", "main", "natural", "positive_float",
           "positive_int", "subcommands"]

EPILOG = """\
conventions:
  --out        what the command makes: the capture (synth), the bank (train), the track
               file (track), the folder everything goes under (experiment, demo)
  --rrd FILE   a rerun recording (open it with: rerun FILE); demo records into its --out
  --config F   a TOML file of settings kept constant (voxel, particles, feature, ...);
               flags on the command line override it
  output       results on stdout (paths written, evaluations, tables); messages and
               progress on stderr (-q: warnings only, no progress bars; -v: debug)
  exit codes   0 done, 2 a usage or input error (one line naming the file), 130
               interrupted, 1 a bug (with its traceback)
"""

# the options every subcommand has; never read from a config file
HOUSE = ("quiet", "verbose", "config", "debug", "help", "version")


# --------------------------------------------------------------------------- value types
def _typed(kind: tuple[type, ...]):
    """Mark an argument type with the TOML value types a config file may give it."""
    def mark(fn):
        fn.config_types = kind
        return fn
    return mark


@_typed((int,))
def positive_int(text: str) -> int:
    """An integer > 0."""
    value = _int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


@_typed((int,))
def natural(text: str) -> int:
    """An integer >= 0 (seeds, tolerances)."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


# TrackerConfig fields that have flags of their own (--particles, --heading)
_TRACKER_FLAGS = {"n_particles": "--particles", "heading": "--heading"}


@_typed((int, float))
def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    value = _float(text)
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


@_typed((str,))
def tracker_setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE``: one ``tracker.TrackerConfig`` field, its value read as the field's type
    (the field's validation runs when the track starts, before any work)."""
    import dataclasses

    from hulltrack.tracker import TrackerConfig

    key, eq, raw = text.partition("=")
    key = key.strip().replace("-", "_")
    fields = {f.name: f for f in dataclasses.fields(TrackerConfig)}
    if not eq or key not in fields:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give KEY=VALUE with KEY one of "
            f"{', '.join(k for k in fields if k not in _TRACKER_FLAGS)}")
    if key in _TRACKER_FLAGS:
        raise argparse.ArgumentTypeError(f"{key}: use {_TRACKER_FLAGS[key]}")
    default = getattr(TrackerConfig(), key)
    raw = raw.strip()
    if default is None or isinstance(default, (int, float)) and not isinstance(default, bool):
        if raw.lower() == "none" and key == "num_threads":
            return key, None
        try:
            value: object = (int(raw) if isinstance(default, int) or default is None
                             else float(raw))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{key}: {raw!r} is not a number") from None
    else:
        value = raw
    return key, value


@_typed((int, float))
def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _float(text)
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


@_typed((str,))
def int_list(text: str) -> list[int]:
    """Comma-separated integers >= 0, e.g. ``2,4``."""
    parts = [p.strip() for p in str(text).split(",")]
    bad = [p for p in parts if not p.isdigit()]
    if bad or not parts:
        raise argparse.ArgumentTypeError(f"{bad[0] if bad else text!r} is not a number "
                                         f"(give numbers separated by commas, e.g. 2,4)")
    return [int(p) for p in parts]


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from exc
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return w, h


def _frames(text: str) -> slice:
    try:
        a, b = text.split(":")
        return slice(int(a) if a else None, int(b) if b else None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"frames must be A:B, got {text!r}") from exc


def _labels(text: str) -> list[tuple[str, int, int | None]]:
    """``--labels``: "walk" (every frame) or "walk:0-120,run:120-" (frame ranges [A, B) of
    the rendered frames, B empty: to the end) -> [(action, A, B or None)]; the ranges are
    checked against the frame count when the motion is known (``commands.frame_labels``)."""
    out: list[tuple[str, int, int | None]] = []
    for part in text.split(","):
        name, colon, span = part.strip().partition(":")
        if not name:
            raise argparse.ArgumentTypeError(f"labels: an action name is missing in {text!r}")
        if not colon:
            if "," in text:
                raise argparse.ArgumentTypeError(
                    f"labels: {name!r} is not ACTION:A-B (a bare action, alone, labels every "
                    "frame)")
            out.append((name, 0, None))
            continue
        a, dash, b = span.partition("-")
        try:
            out.append((name, int(a), int(b) if b else None))
        except ValueError as exc:
            raise argparse.ArgumentTypeError(
                f"labels: {part.strip()!r} is not ACTION:A-B (frames A to B)") from exc
        if not dash:
            raise argparse.ArgumentTypeError(f"labels: {part.strip()!r} is not ACTION:A-B")
    if len(out) > 1 and any(b is None for _, _, b in out[:-1]):
        raise argparse.ArgumentTypeError(f"labels: only the last range may run to the end "
                                         f"({text!r})")
    return out


# --------------------------------------------------------------------------- the parser
class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The description and epilog as written; "(default: X)" after an option's help when it
    has a default worth showing (not for flags, counts or None)."""

    def __init__(self, prog: str, indent_increment: int = 2, max_help_position: int = 30,
                 width: int | None = None) -> None:
        super().__init__(prog, indent_increment, max_help_position, width)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("%(default)" in text or any(action.default is v for v in (None, False,
                                                                      argparse.SUPPRESS))
                or isinstance(action, (argparse._StoreTrueAction, argparse._CountAction))
                or (not action.option_strings and action.nargs not in ("?", "*"))):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """A usage error is one line, like every other error of the tool."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _version() -> str:
    try:
        return metadata.version("hulltrack")
    except metadata.PackageNotFoundError:  # run from a tree that is not installed
        return "unknown (not installed)"


def _common() -> argparse.ArgumentParser:
    """The options of every subcommand (module docstring)."""
    c = _Parser(add_help=False)
    g = c.add_argument_group("every command")
    g.add_argument("-q", "--quiet", action="count", default=0,
                   help="warnings and errors only on stderr, and no progress bars (results "
                        "still go to stdout)")
    g.add_argument("-v", "--verbose", action="count", default=0, help="debug messages too")
    g.add_argument("--config", type=Path, metavar="FILE.toml",
                   help="settings kept constant (voxel, particles, feature, ...); flags on "
                        "the command line override it")
    g.add_argument("--debug", action="store_true",
                   help="show the traceback of an input error too")
    g.add_argument("--version", action="version", version=f"hulltrack {_version()}",
                   help="print the version and exit")
    return c


def _command(sub, name: str, summary: str) -> argparse.ArgumentParser:
    """A subcommand with the house options (module docstring)."""
    return sub.add_parser(name, help=summary, description=summary, parents=[_common()],
                          formatter_class=HelpFormatter)


def _scheduler_arg(p: argparse.ArgumentParser, local: str) -> None:
    """``--scheduler ADDRESS``: a command's Dask graph on a running cluster instead of an
    embedded LocalCluster of ``local`` worker processes (``tools/batch/cluster.py``)."""
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="attach to a running Dask scheduler (tcp://host:8786) instead of "
                        f"starting a LocalCluster ({local} is then not used; the paths must "
                        "be on storage every worker sees: docs/scale_out.md)")


def _recon_args(p: argparse.ArgumentParser, of_bank: bool = False) -> None:
    """The reconstruction settings; ``of_bank``: for a command that uses the bank's own (the
    options then default to None, and a value given must equal the bank's)."""
    d = DEFAULT_RECON
    note = " (default: the bank's; a value given must equal it)" if of_bank else ""

    def default(value):
        return None if of_bank else value

    def hint(value) -> str:  # the default itself is shown by the formatter
        return note

    g = p.add_argument_group("reconstruction")
    g.add_argument("--voxel", type=positive_float, default=default(d.voxel),
                   help="voxel edge in metres" + hint(d.voxel))
    g.add_argument("--backend", choices=BACKENDS, default=default(d.backend),
                   help="fast: vectorized centre-projection hull; open3d: "
                        "VoxelGrid.carve_silhouette" + hint(d.backend))
    g.add_argument("--tolerance", type=natural, default=default(d.tolerance),
                   help="a voxel survives when at most k views see it as background"
                        + hint(d.tolerance))
    g.add_argument("--use-color", action=argparse.BooleanOptionalAction,
                   default=default(d.use_color),
                   help="the colour cue in background subtraction" + hint(d.use_color))


def _volume_norm(p: argparse.ArgumentParser) -> None:
    p.add_argument("--volume-norm", choices=VOLUME_NORMS, default=VOLUME_NORMS[0],
                   help="volume descriptor units: stature (heights, radii and counts in units "
                        "of the capture's own subject, its height from the top of the head), "
                        "subject (its height from the hull's extent) or metric (the paper's)")


def _recording_args(p: argparse.ArgumentParser) -> None:
    """What a ``--rrd`` recording holds besides its results, and live viewing (issue 14;
    tools/rrd_options.py): rerun's ``script_add_args`` flags, without its default of
    spawning a viewer, and streaming besides the file rather than instead of it."""
    g = p.add_argument_group("recording")
    g.add_argument("--rrd-images", type=natural, default=RecordingOptions.images_every,
                   metavar="N",
                   help="with --rrd: camera images, silhouettes and the solid hull on every "
                        "N-th frame (1: all, 0: none); they are most of a recording's size")
    live = g.add_mutually_exclusive_group()
    live.add_argument("--connect", nargs="?", const=DEFAULT_GRPC, default=None, metavar="URL",
                      help="with --rrd: also stream the recording to a running rerun viewer "
                           f"(URL default: {DEFAULT_GRPC})")
    live.add_argument("--serve", action="store_true",
                      help="with --rrd: also serve the recording over gRPC; watch it with "
                           f"`rerun {DEFAULT_GRPC}`")
    live.add_argument("--spawn", action="store_true",
                      help="with --rrd: start a rerun viewer and stream the recording to it")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="hulltrack",
        description="3D human pose tracking in multi-camera studios with visual hulls, "
                    "multi-action GPDMs and a multi-model particle filter.",
        formatter_class=HelpFormatter, epilog=EPILOG)
    ap.add_argument("--version", action="version", version=f"hulltrack {_version()}",
                    help="print the version and exit")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _command(sub, "synth", "render a synthetic studio capture of a motion")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--bvh", type=Path, help="a BVH mocap file")
    src.add_argument("--amc", type=Path, help="an AMC mocap file (with --asf)")
    src.add_argument("--motion", help="procedural actions, comma-separated, e.g. walk,jog,walk")
    p.add_argument("--asf", type=Path, help="the ASF skeleton of --amc")
    p.add_argument("--out", type=Path, required=True, metavar="CAPTURE",
                   help="the capture directory to write")
    p.add_argument("--cameras", type=positive_int, default=8, help="cameras on the ring")
    p.add_argument("--size", type=_size, default="1024x768", metavar="WxH", help="image size")
    p.add_argument("--fps", type=positive_float, default=30.0, help="capture frame rate")
    p.add_argument("--frames", type=_frames, metavar="A:B",
                   help="frame range of the motion (default: all)")
    p.add_argument("--frames-per-action", type=positive_int, default=90,
                   help="frames of each procedural action")
    p.add_argument("--labels", type=_labels, metavar="ACTION[:A-B],...",
                   help="the true action of every frame, for evaluate's selection figures: "
                        "one action (walk) or frame ranges of the rendered frames "
                        "(walk:0-120,run:120-); default: the mocap's own labels (procedural "
                        "motions have them, a BVH has none)")
    p.add_argument("--body", choices=tuple(SUBJECTS), default="training",
                   help="procedural body proportions (the training or the test subject)")
    p.add_argument("--placement", choices=("treadmill", "world"), default="treadmill",
                   help="treadmill: horizontal translation and mean heading removed; world: "
                        "as the mocap moves")
    # tools/studio/rig.py: the standard ring is too small for a clip that walks across the
    # room at world placement; "fit" depends on the clip only, not on --placement, so a clip's
    # treadmill and world captures share their cameras
    p.add_argument("--rig", choices=("ring", "fit"), default="ring",
                   help="ring: the standard ring (radius 4 m around the origin); fit: a ring "
                        "centred on the clip and sized so every camera sees the body on every "
                        "frame at either placement (the same cameras for both)")
    p.add_argument("--seed", type=natural, default=0,
                   help="seed of the procedural motion and the sensor noise")
    p.add_argument("--rrd", type=Path, metavar="FILE", help="a rerun recording of the capture")
    _recording_args(p)
    p.add_argument("--frames-as", choices=("png", "lossless-video", "video"), default="png",
                   help="store the frames as PNG files, one lossless FFV1 video per camera, or "
                        "one lossy MPEG-4 video per camera (README, Storage)")

    # issue 12 §1: a studio recording becomes a capture (tools/studio_import/)
    p = _command(sub, "import", "a studio recording (videos, calibration) -> a capture")
    p.add_argument("--calibration", type=Path, nargs="+", required=True, metavar="FILE",
                   help="calibration file(s): OpenCV XML/YAML (one per camera or one for all), "
                        "EasyMocap intri.yml extri.yml, aniposelib calibration.toml, CMU "
                        "Panoptic calibration_*.json or a capture's calibration.json")
    p.add_argument("--format", choices=CALIBRATION_FORMATS, help="the calibration's format "
                   "(default: detected from the files)")
    p.add_argument("--video", action="append", required=True, metavar="CAM=FILE",
                   help="a camera's video or image folder; repeat for every camera")
    p.add_argument("--background", action="append", metavar="CAM=FILE",
                   help="a camera's background video, image folder or image (the plate is the "
                        "per-pixel median); every camera or none")
    p.add_argument("--units", choices=tuple(UNITS), help="the calibration's length units "
                   "(default: detected from the camera distances)")
    p.add_argument("--up", choices=tuple(UPS), help="the calibration's up axis, e.g. --up -z "
                   "(default: detected from the cameras' mean up vector)")
    p.add_argument("--scale", type=positive_float, default=1.0,
                   help="an extra factor on the calibration's lengths (the board check "
                        "suggests one)")
    p.add_argument("--checkerboard", action="append", metavar="CAM=FILE", help="a video or "
                   "image of the calibration board on the floor: checks the calibration's scale")
    p.add_argument("--board", help="the board: COLSxROWSxSQUARE inner corners and square size "
                   "in the calibration's units (e.g. 8x6x115), or a checkerboard.xml")
    p.add_argument("--volume", help="carving volume xmin,ymin,zmin,xmax,ymax,zmax in metres "
                   "(default: around the silhouettes' triangulated centre, cut to what every "
                   "camera sees)")
    p.add_argument("--frames", type=_frames, metavar="A:B",
                   help="frame range (of those that decode; default: all)")
    p.add_argument("--fps", type=positive_float, help="frame rate (default: the first video's)")
    p.add_argument("--codec", choices=("avi", "mp4", "png"), default="avi",
                   help="how the capture stores frames: avi (lossless FFV1), mp4, png")
    p.add_argument("--subject", default="subject", help="the subject's name")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--out", type=Path, required=True, metavar="CAPTURE",
                   help="the capture directory to write")

    p = _command(sub, "reconstruct", "silhouettes and voxel visual hulls of a capture")
    p.add_argument("capture", type=Path, help="the capture directory")
    _recon_args(p)
    p.add_argument("--skip-bad-frames", action="store_true",
                   help="skip frames whose views are missing or unreadable (listed at the end)")
    p.add_argument("--force", action="store_true", help="recompute even when cached")
    p.add_argument("--rrd", type=Path, metavar="FILE",
                   help="a rerun recording of the images, silhouettes and hulls")
    _recording_args(p)

    p = _command(sub, "describe", "per-frame features of a capture")
    p.add_argument("capture", type=Path, help="the capture directory")
    p.add_argument("--feature", choices=registry.FEATURE_TYPES, default="volume",
                   help="the feature type")
    p.add_argument("--camera", help="the view of the shape contexts (default: the first camera)")
    _volume_norm(p)
    _recon_args(p)
    p.add_argument("--force", action="store_true",
                   help="recompute the features even when cached (not the hulls)")
    p.add_argument("--rrd", type=Path, metavar="FILE",
                   help="a rerun recording of the volume descriptors")
    _recording_args(p)

    p = _command(sub, "train", "train a model bank from captures of actions")
    p.add_argument("--action", action="append", required=True, metavar="NAME=CAPTURE",
                   help="an action and a training capture of it; repeat for every action (and "
                        "for several clips of one action)")
    p.add_argument("--out", type=Path, required=True, metavar="BANK",
                   help="the bank directory to write")
    p.add_argument("--kind", choices=registry.BANK_KINDS, default="independent",
                   help="independent: one GPDM per action joined by paths (M3-M5); unified: "
                        "one GPDM of all (M1); topological (M2)")
    p.add_argument("--feature", choices=registry.FEATURE_TYPES, default="volume",
                   help="the feature type the bank learns")
    p.add_argument("--camera", default=None,
                   help="shape contexts: the view the bank learns (default: the camera whose "
                        "silhouettes tell the training poses apart best; with --add: the "
                        "bank's)")
    p.add_argument("--add", action="store_true",
                   help="add the --action(s) to the existing bank --out (trains only them)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bank --out")
    _volume_norm(p)
    p.add_argument("--pose-weight", type=nonneg_float, default=None, metavar="ALPHA",
                   help="weight of the pose block in Eq. 1's feature distance: the joint "
                        "positions that a ridge regression on the training frames reads off "
                        "the features, at ALPHA times the plain distance's median (default 0, "
                        "none: the paper's plain distance; with --add: the bank's)")
    p.add_argument("--iters", type=positive_int, default=None,
                   help="L-BFGS iterations per model (default: GPDMConfig's)")
    _recon_args(p)
    p.add_argument("--seed", type=natural, default=0, help="seed of the GPDM training")
    p.add_argument("--rrd", type=Path, metavar="FILE",
                   help="a rerun recording of the latent spaces and the interpolated paths")
    _recording_args(p)

    p = _command(sub, "track", "track the pose through a capture with a bank")
    p.add_argument("capture", type=Path, help="the capture directory")
    p.add_argument("--bank", type=Path, required=True, help="the bank directory (train --out)")
    p.add_argument("--method", choices=registry.METHODS, default="M5",
                   help="the tracking method (M1, M2 need a unified / topological bank)")
    p.add_argument("--particles", type=positive_int, default=500, help="particles of the filter")
    p.add_argument("--seed", type=natural, default=0, help="seed of the particle filter")
    p.add_argument("--out", type=Path, metavar="TRACK",
                   help="the track file to write, with its .json sidecar (default: in the "
                        "capture's derived/ folder; the path is printed)")
    p.add_argument("--heading", choices=("fixed", "track"), default="fixed",
                   help="track: follow a subject who faces any way, walks a curve or turns "
                        "(volume banks; the heading goes into the track and the export); "
                        "fixed: the training captures' heading, as on a treadmill (the paper)")
    p.add_argument("--height", type=positive_float,
                   help="the subject's standing height in metres, for the exported skeleton "
                        "(default: the mocap's, else the hull's)")
    p.add_argument("--tracker", type=tracker_setting, action="append",
                   metavar="KEY=VALUE",
                   help="a filter setting (hulltrack.tracker.TrackerConfig), repeatable, e.g. "
                        "sharpness=1 model_mass=global estimate=selected action_label=model "
                        "for the paper's literal Eq. 1 and M5, or refine_steps=5")
    p.add_argument("--oracle", action="store_true",
                   help="the error budget's oracle-selection track: the particles held in the "
                        "model of each frame's labelled action (independent banks; the "
                        "capture's labels), to tell the cost of choosing the model from "
                        "tracking within it")
    _recon_args(p, of_bank=True)
    p.add_argument("--rrd", type=Path, metavar="FILE",
                   help="a rerun recording of the track (error curves when the capture has mocap)")
    _recording_args(p)

    p = _command(sub, "evaluate", "errors of a track against the capture's mocap")
    p.add_argument("track", type=Path, help="the track file (track --out)")
    p.add_argument("--json", action="store_true",
                   help="print the report as one JSON object on stdout (the summary goes to "
                        "stderr)")
    p.add_argument("--budget", action="store_true",
                   help="also the error budget over the same frames: the bank's nearest "
                        "training pose, its model floor, the feature optimum (the pose the "
                        "features alone point to) and the track, and which of them name the "
                        "true action (needs the track's bank; fixed-heading tracks)")
    p.add_argument("--rrd", type=Path, metavar="FILE",
                   help="with --budget: a rerun recording of the budget frame by frame")

    # issue 12 §4: the tracked motion in world coordinates (tools/io/motion_export.py)
    p = _command(sub, "export", "a track's motion in world coordinates: BVH, CSV or JSON")
    p.add_argument("track", type=Path, help="the track file (track --out)")
    p.add_argument("--format", choices=("bvh", "csv", "json"),
                   help="output format (default: from the --out suffix)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="the file to write")

    # ---- batch (issue 15): the stages above on many captures, on Dask
    p = _command(sub, "batch", "reconstruct / describe / track / evaluate many captures on "
                 "Dask (an embedded LocalCluster, or --scheduler)")
    p.add_argument("captures", nargs="*", help="capture directories or globs ('data/**/take*')")
    p.add_argument("--list", type=Path, action="append", default=[], metavar="FILE",
                   help="a file of capture paths or globs, one a line (repeatable)")
    p.add_argument("--stages", default="reconstruct,describe",
                   help="comma-separated, run in the order reconstruct,describe,track,evaluate "
                        "(track and evaluate need --bank)")
    p.add_argument("--bank", type=Path, help="bank of the track stage (its settings then make "
                                             "the hulls and features)")
    p.add_argument("--method", choices=registry.METHODS, default="M5", help="the tracking method")
    p.add_argument("--particles", type=positive_int, default=500, help="particles of the filter")
    p.add_argument("--seed", type=natural, default=0, help="seed of the particle filter")
    p.add_argument("--budget", action="store_true",
                   help="evaluate: also each track's error budget (as evaluate --budget): "
                        "the nearest training pose, model floor and feature optimum")
    p.add_argument("--feature", choices=registry.FEATURE_TYPES, default=None,
                   help="describe's feature (volume; with --bank: the bank's)")
    p.add_argument("--camera", help="view of the shape contexts (first camera; with --bank: "
                                    "the bank's)")
    p.add_argument("--volume-norm", choices=VOLUME_NORMS, default=None,
                   help="volume descriptor units (stature; with --bank: the bank's)")
    _recon_args(p, of_bank=True)
    p.add_argument("--skip-bad-frames", action="store_true",
                   help="reconstruct and describe: skip unreadable frames")
    _scheduler_arg(p, "--workers")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--out", type=Path, default=Path("batch_out"), metavar="DIR",
                   help="the folder of summary.json and summary.md")

    p = _command(sub, "experiment", "the paper's experiment (Tables 1, 2, Fig. 14)")
    p.add_argument("--data", type=Path, default=None,
                   help="the shared data folder (default: ../shared/data beside the repository)")
    p.add_argument("--out", type=Path, default=Path("experiment_out"), metavar="DIR",
                   help="the folder of everything it makes (captures, banks, tracks, tables)")
    p.add_argument("--quick", action="store_true", help="fewer frames and particles")
    p.add_argument("--spec", type=Path, default=None, metavar="FILE",
                   help="an experiment file of the built-in sets.toml's form: its sets, "
                        "settings and targets instead (e.g. tuning sets of training-only "
                        "clips; default: the built-in tools/experiment/sets.toml)")
    p.add_argument("--sets", type=int_list, default=None, metavar="N,N",
                   help="the sets to run, e.g. 2,4 (default: all)")
    p.add_argument("--protocol", choices=("paper", "loso", "both"), default="both",
                   help="training protocol: the paper's, leave-one-subject-out, or both")
    p.add_argument("--jobs", type=positive_int, default=2,
                   help="worker processes (the time budget assumes 2 cores)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="track every sequence with N seeds of the filter (the run's seed and "
                        "the next ones): the tables pool them and show each row's spread "
                        "(default: the file's track_seeds, 1)")
    _scheduler_arg(p, "--jobs")

    p = _command(sub, "demo", "the whole pipeline on the built-in procedural studio")
    p.add_argument("--out", type=Path, default=Path("demo_out"), metavar="DIR",
                   help="the folder of everything it makes (captures, banks, tracks, "
                        "results.json, the recording)")
    p.add_argument("--rrd", type=Path, metavar="FILE",
                   help="the rerun recording of the M5 track (default: DIR/demo.rrd)")
    _recording_args(p)
    p.add_argument("--size", type=_size, default="512x384", metavar="WxH", help="image size")
    p.add_argument("--particles", type=positive_int, default=500, help="particles of the filter")
    p.add_argument("--seed", type=natural, default=0, help="seed of every stage")
    return ap


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommand parsers of ``parser``, by name."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


# --------------------------------------------------------------------------- the boundary
def guarded(command: str, body: Callable[[], int], debug: bool = False) -> int:
    """Run ``body`` inside the error boundary (module docstring); returns the exit code."""
    prefix = f"hulltrack {command}"
    try:
        return int(body() or 0)
    except KeyboardInterrupt:
        sys.stderr.write(f"{prefix}: interrupted\n")
        return 130
    except Exception as exc:  # noqa: BLE001 - the boundary: every error is reported, once
        from hulltrack.tools.io.errors import expected_errors, one_line

        if isinstance(exc, expected_errors()):
            if debug:
                traceback.print_exc()
            sys.stderr.write(f"{prefix}: error: {one_line(exc)}\n")
            return 2
        traceback.print_exc()
        sys.stderr.write(f"{prefix}: internal error ({type(exc).__name__}): this is a bug, "
                         "not a problem with your input; please report it with the traceback "
                         "above\n")
        return 1


def join_dash_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``argv`` with ``--up -z`` written ``--up=-z``.

    argparse reads a word that starts with '-' (and is no negative number) as an option, so
    ``--up -z`` would leave ``--up`` without its value. For every option with a choice that
    starts with '-' (``import --up``: +z, -z, +y, -y), such a choice right after it is joined
    to it; nothing after ``--`` is touched.
    """
    dashed: dict[str, set[str]] = {}
    for p in (parser, *subcommands(parser).values()):
        for a in p._actions:
            values = {c for c in (a.choices or ()) if isinstance(c, str) and c.startswith("-")}
            for option in a.option_strings if values else ():
                dashed.setdefault(option, set()).update(values)
    out, i = [], 0
    while i < len(argv):
        word = argv[i]
        if word == "--":
            return out + argv[i:]
        if word in dashed and i + 1 < len(argv) and argv[i + 1] in dashed[word]:
            out.append(f"{word}={argv[i + 1]}")
            i += 2
        else:
            out.append(word)
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = join_dash_values(parser, sys.argv[1:] if argv is None else list(argv))
    args = parser.parse_args(argv)
    verbosity = args.verbose - args.quiet
    logs.configure(verbosity)
    progress.set_enabled(verbosity >= 0)

    def body() -> int:
        nonlocal args
        if args.config is not None:  # its values become defaults: the command line wins
            subs = subcommands(parser)
            subs[args.command].set_defaults(**command_defaults(
                load_config(args.config), args.config, args.command, subs, exclude=HOUSE))
            args = parser.parse_args(argv)
        # imported once the arguments parse: the stages pull in torch, Open3D and rerun
        # (seconds), which ``--help`` and a usage error need not wait for
        from hulltrack.tools import commands
        from hulltrack.tools.rrd_options import options_from_args, set_options

        set_options(options_from_args(args))  # --rrd-images, --connect/--serve/--spawn
        return commands.COMMANDS[args.command](args)

    return guarded(args.command, body, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
