"""The one cache of derived results: ``capture/derived/<stage>-<hash of its key>/``.

A stage's result is reused only when everything it was computed from is unchanged, so a cache
can never go stale (issues 12 and 13). The key of an entry is::

    {"stage": "hull", "version": 2,            the code's format version of that stage
     "settings": {...},                        the stage's settings (and --skip-bad-frames)
     "inputs": {...}}                          fingerprints of what it reads

and the fingerprints of a capture (``capture_inputs``) are the SHA-256 of calibration.json,
size and mtime of every frame file (or of each camera's video file: cheap, and a replaced or
touched file changes them) and the SHA-256 of every background plate. A stage built on another
stage's result names that entry's ``digest`` among its inputs, so a change reaches every stage
downstream. ``settings.json`` in the entry holds the whole key.

``run`` wraps any stage given as a ``Stage``: it computes the per-frame results, passes them to
the observers and collects them, or, on a hit, loads the result and replays its per-frame
results to the observers that want them (a recording of a cached result). Observers never
change what is computed, so ``--rrd`` and the progress bars have nothing to do with caching.
``run`` holds the capture's ``derived/`` lock (tools/io/lock.py) while it looks up, computes
and stores, and removes the entry when the computation fails (no empty entries are left).
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from hulltrack.tools.io.atomic import sweep_stale
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.jsonio import canonical, write_json
from hulltrack.tools.io.lock import derived_lock
from hulltrack.tools.observers import Observer, observe

__all__ = ["Entry", "Stage", "capture_inputs", "discard_incomplete", "entry", "file_sha256",
           "file_stat", "run"]

T = TypeVar("T")
R = TypeVar("R")


# --------------------------------------------------------------------------- fingerprints
def file_stat(path: Path) -> list[int] | None:
    """[size, mtime in ns] of a file, None when it is missing (a later file changes it)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return [int(st.st_size), int(st.st_mtime_ns)]


def file_sha256(path: Path) -> str | None:
    """SHA-256 of a file's content, None when it is missing."""
    try:
        with open(path, "rb") as f:
            return hashlib.file_digest(f, "sha256").hexdigest()
    except FileNotFoundError:
        return None


def _digest(obj: Any) -> str:
    return hashlib.sha256(canonical(obj).encode()).hexdigest()


def capture_inputs(cap: Capture) -> dict[str, Any]:
    """Fingerprints of what a reconstruction of ``cap`` reads (module docstring)."""
    frames = {cam: [file_stat(p) for p in cap.frame_files(cam)] for cam in cap.camera_names}
    return {"calibration": file_sha256(cap.calibration_path),
            "frames": _digest(frames),
            "backgrounds": {cam: file_sha256(cap.background_path(cam))
                            for cam in cap.camera_names}}


# --------------------------------------------------------------------------- entries
@dataclass(frozen=True)
class Entry:
    """One cache entry: its folder, its whole key and the key's digest."""

    folder: Path
    key: dict
    digest: str

    def file(self, name: str) -> Path:
        """A file (or folder) of the entry."""
        return self.folder / name


def entry(cap: Capture, stage: str, *, version: int, settings: Mapping[str, Any],
          inputs: Mapping[str, Any]) -> Entry:
    """The entry of ``stage`` for these settings and inputs (created, temp files left by a
    killed writer swept)."""
    key = {"stage": stage, "version": int(version), "settings": dict(settings),
           "inputs": dict(inputs)}
    folder = cap.derived(stage, key)
    sweep_stale(folder, recursive=True)
    return Entry(folder, key, _digest(key))


# --------------------------------------------------------------------------- running
@dataclass(frozen=True)
class Stage(Generic[T, R]):
    """A stage as the cache sees it.

    Attributes
    ----------
    filename : the result's file in the entry; its presence marks a complete entry
    compute : () -> the per-frame results, computed
    collect : per-frame results -> the result
    replay : result -> its per-frame results again (for observers of a cached result)
    save, load : the result's file format (tools/io)
    """

    filename: str
    compute: Callable[[], Iterator[T]]
    collect: Callable[[Iterable[T]], R]
    replay: Callable[[R], Iterator[T]]
    save: Callable[[Path, R], Any]
    load: Callable[[Path], R]


def run(where: Entry, stage: Stage[T, R], observers: Sequence[Observer] = (),
        total: int | None = None, force: bool = False) -> R:
    """The stage's result from the cache, or computed, collected and stored.

    Every observer sees every per-frame result of a computation; on a hit, only the observers
    that ``replays`` (recordings, not progress bars) see the cached result's frames.
    """
    path = where.file(stage.filename)
    # one writer of a capture's derived results at a time: a second one waits, then finds
    # the result here
    with derived_lock(where.folder.parent.parent):
        if path.is_file() and not force:
            result = stage.load(path)
            replaying = [o for o in observers if o.replays]
            if replaying:
                for _ in observe(stage.replay(result), replaying, total):
                    pass
            return result
        _ensure(where)
        try:
            result = stage.collect(observe(stage.compute(), observers, total))
            stage.save(path, result)
        except BaseException:
            discard_incomplete(where.folder, stage.filename)
            raise
    return result


def _ensure(where: Entry) -> None:
    """The entry's folder and settings.json (a failed run of another process may have
    discarded them since ``entry``)."""
    where.folder.mkdir(parents=True, exist_ok=True)
    if not where.file("settings.json").is_file():
        write_json(where.file("settings.json"), where.key)


def discard_incomplete(folder: Path, result: str) -> None:
    """Remove a cache entry that holds no ``result`` (a failed or interrupted computation):
    failed runs leave no empty ``derived/<stage>-*`` folders behind (issue 13)."""
    if folder.is_dir() and not (folder / result).is_file():
        shutil.rmtree(folder, ignore_errors=True)
