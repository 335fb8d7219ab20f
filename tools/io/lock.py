"""Advisory locks on hulltrack's outputs (``fcntl.flock``), as sqlite locks its database.

Two processes must never write one capture's ``derived/`` or one bank folder at once (issue
13: two ``train --out B`` both printed "wrote bank B" and one bank was lost). The lock is a
small file that is never removed (removing a lock file races with the next locker):

- a capture's derived results: ``<capture>/derived/.lock`` (``derived_lock``); writers wait
  for each other (the second reconstruct then finds the first one's result in the cache);
- a bank: ``.<bank>.lock`` beside the bank folder (``bank_lock``), since the folder itself
  is renamed into place; a second writer does not wait but is told (``LockedError``).

Readers take the lock shared. The locks are re-entrant within one process (a stage that
calls another stage of the same capture holds the lock once). ``flock`` locks go with the
process: a killed writer leaves no lock behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
from collections.abc import Iterator
from pathlib import Path

from hulltrack.tools.io.errors import UserError

__all__ = ["LockedError", "bank_lock", "derived_lock", "locked"]


class LockedError(UserError):
    """Another process holds the lock of an output this one was asked to write."""


# per process: resolved lock file -> [fd, depth, exclusive]
_held: dict[str, list] = {}
_guard = threading.Lock()


def _busy(fd: int, shared: bool) -> str:
    """Who holds the lock a non-waiting locker did not get: a writer, named by the pid it
    wrote into the lock file (or "another process" before it has), or, for a writer, readers
    only (the file then still holds the last writer's pid, which must not be named)."""
    if not shared:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            pass
        else:
            fcntl.flock(fd, fcntl.LOCK_UN)
            return "another process is reading it"
    try:
        text = os.pread(fd, 64, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    who = f"pid {text}" if text.isdigit() else "another process"
    return f"{who} is writing it"


@contextlib.contextmanager
def locked(lockfile: str | Path, what: str, *, wait: bool = True,
           shared: bool = False) -> Iterator[None]:
    """Hold the lock ``lockfile`` (created if missing) for the ``with`` block.

    Parameters
    ----------
    lockfile : the lock file; its folder must exist
    what : what is locked, for the messages (e.g. the bank's path)
    wait : block until the lock is free; otherwise raise ``LockedError`` at once
    shared : a reader's lock (many at once, none while a writer holds it)
    """
    key = str(Path(lockfile).resolve())
    with _guard:
        entry = _held.get(key)
        if entry is not None:
            entry[1] += 1
    if entry is not None:  # re-entered: already held by this process
        try:
            yield
        finally:
            with _guard:
                entry[1] -= 1
        return
    fd = os.open(key, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
        try:
            fcntl.flock(fd, mode | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise LockedError(f"{what}: {_busy(fd, shared)}; try again when it is "
                                  "done") from None
            fcntl.flock(fd, mode)
        if not shared:
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
        with _guard:
            _held[key] = entry = [fd, 1, not shared]
        try:
            yield
        finally:
            with _guard:
                entry[1] -= 1
                if entry[1] == 0:
                    del _held[key]
    finally:
        if key not in _held or _held[key][0] != fd:
            os.close(fd)  # closing the file releases the flock


def derived_lock(capture_root: str | Path, *, shared: bool = False):
    """The lock of a capture's ``derived/`` (waits for another writer)."""
    folder = Path(capture_root) / "derived"
    folder.mkdir(parents=True, exist_ok=True)
    return locked(folder / ".lock", f"{folder}", wait=True, shared=shared)


def bank_lock(bank_dir: str | Path, *, wait: bool = False, shared: bool = False):
    """The lock of a bank folder, ``.<name>.lock`` beside it; a writer that finds it taken
    is told at once (``LockedError``) unless ``wait``."""
    d = Path(bank_dir)
    d.parent.mkdir(parents=True, exist_ok=True)
    return locked(d.parent / f".{d.name}.lock", f"{d}", wait=wait, shared=shared)
