"""What a rerun recording holds besides its results, and where it streams: the options of
every command with ``--rrd`` (``--rrd-images``, ``--connect`` / ``--serve`` / ``--spawn``).

Kept apart from ``rrlog`` so that the command-line parser (``tools/cli.py``
``_recording_args``, which defines the flags) need not import rerun. The command line sets them once (``set_options``); ``options(...)`` changes
them for a block (tests, the demo).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
from collections.abc import Iterator

__all__ = ["DEFAULT_GRPC", "LIVE_MODES", "RecordingOptions", "current_options", "options",
           "options_from_args", "set_options"]

LIVE_MODES = ("connect", "serve", "spawn")
DEFAULT_GRPC = "rerun+http://127.0.0.1:9876/proxy"


@dataclasses.dataclass(frozen=True)
class RecordingOptions:
    """What a recording holds besides its per-frame results, and where it streams.

    images_every : the camera images, their silhouettes and the solid hull on every n-th
        frame (0: never); the rest of a recording is a third of its size with all of them
        (README, "Recordings").
    jpeg_quality : JPEG quality of the camera images
    live : None (file only), "connect" (to a running viewer at ``url``), "serve" (a gRPC
        server a viewer connects to) or "spawn" (start a viewer and stream to it)
    url : the viewer of "connect" (default ``DEFAULT_GRPC``)
    """

    images_every: int = 10
    jpeg_quality: int = 75
    live: str | None = None
    url: str | None = None

    def __post_init__(self) -> None:
        if self.images_every < 0:
            raise ValueError(f"--rrd-images must be >= 0 (0: no images), got {self.images_every}")
        if self.live is not None and self.live not in LIVE_MODES:
            raise ValueError(f"live viewing must be one of {LIVE_MODES}, got {self.live!r}")

    def images_at(self, frame: int) -> bool:
        """Whether ``frame`` carries the camera images."""
        return self.images_every > 0 and int(frame) % self.images_every == 0


_OPTIONS = RecordingOptions()


def current_options() -> RecordingOptions:
    """The options recordings are made with now."""
    return _OPTIONS


def set_options(opts: RecordingOptions) -> None:
    """Make ``opts`` the options of every recording from now on (the command line's)."""
    global _OPTIONS
    _OPTIONS = opts


@contextlib.contextmanager
def options(**changes) -> Iterator[RecordingOptions]:
    """The recording options with ``changes`` inside the block, restored after it."""
    before = current_options()
    set_options(dataclasses.replace(before, **changes))
    try:
        yield current_options()
    finally:
        set_options(before)


def options_from_args(args: argparse.Namespace) -> RecordingOptions:
    """The ``RecordingOptions`` of the parsed flags of ``tools/cli.py: _recording_args``."""
    live = ("connect" if getattr(args, "connect", None) else
            "serve" if getattr(args, "serve", False) else
            "spawn" if getattr(args, "spawn", False) else None)
    return RecordingOptions(images_every=int(getattr(args, "rrd_images",
                                                     RecordingOptions.images_every)),
                            live=live, url=getattr(args, "connect", None))
