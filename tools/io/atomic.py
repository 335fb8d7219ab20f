"""The one way hulltrack writes a file or a folder: atomically, as sqlite does.

Every writer of the project goes through this module, so that every output is either the
old one or the complete new one, never a half-written file:

- a unique temp name in the target's own folder (same file system, so the rename is atomic),
  ``.<name>.<pid>-<8 hex>.tmp<suffix>``; the pid and the random token keep concurrent writers
  apart, the suffix keeps the writers that pick a format by extension (``np.savez``,
  ``cv2.imwrite``) writing the right format;
- the data flushed and fsync'ed before the rename, the folder fsync'ed after it;
- the temp file or folder removed in ``finally`` when anything fails (also on Ctrl-C);
- an ``OSError`` of the write that names no file (a full disk's ENOSPC from ``write()``)
  or only the temp name is given the target's path, so the CLI's one error line
  (``errors.one_line``) says which output could not be written;
- ``sweep_stale`` removes the temp names left by a killed process (SIGKILL skips ``finally``).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hulltrack.tools.io.errors import UserError

__all__ = ["OutputExistsError", "atomic_dir", "atomic_path", "is_temp_name", "save_npz", "sweep_stale", "temp_name",
           "write_bytes", "write_image", "write_text"]

class OutputExistsError(UserError):
    """An output that is there already and that this command was not asked to replace."""


_TEMP = re.compile(r"^\..+\.(\d+)-[0-9a-f]{8}\.tmp(\.[A-Za-z0-9]+)?$")


def temp_name(path: Path) -> Path:
    """A unique temp path beside ``path`` that keeps its suffix."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{path.suffix}")


def is_temp_name(name: str) -> bool:
    """True for a name made by ``temp_name``."""
    return _TEMP.match(name) is not None


def _fsync_dir(folder: Path) -> None:
    # the rename is durable only once the folder's entry is on disk; not every file system
    # lets a folder be opened (or fsync'ed), and that is no reason to fail the write
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _naming(path: Path, tmp: Path) -> Iterator[None]:
    """Within the block, an ``OSError`` of a system call (it has an errno) names ``path``
    where it named no file (``write()`` on a full disk raises ENOSPC without one) or the
    temp ``tmp`` (or a file inside the temp folder: the same name inside ``path``)."""
    try:
        yield
    except OSError as exc:
        if exc.errno is not None:
            name = None if exc.filename is None else os.fspath(exc.filename)
            inside = os.fspath(tmp) + os.sep
            if name is None or name == os.fspath(tmp):
                exc.filename = os.fspath(path)
            elif name.startswith(inside):
                exc.filename = os.path.join(os.fspath(path), name[len(inside):])
            if exc.filename2 is not None and os.fspath(exc.filename2) == exc.filename:
                exc.filename2 = None  # os.replace(tmp, path) would read "path -> path"
        raise


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path, *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temp path to write ``path``'s new content to; commit it on success.

    The caller writes the temp path by any means (``np.savez``, ``cv2.imwrite``, ``open``).
    On a normal exit the temp file is fsync'ed and renamed over ``path``; on an exception it
    is removed and the exception propagates. The parent folder must exist.
    """
    path = Path(path)
    tmp = temp_name(path)
    try:
        with _naming(path, tmp):
            yield tmp
            if not tmp.exists():
                raise OSError(f"{path}: the writer produced no file")
            if fsync:
                _fsync_file(tmp)
            os.replace(tmp, path)
        if fsync:
            _fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    return write_bytes(path, text.encode("utf-8"))


def save_npz(path: str | Path, compressed: bool = True, **arrays: Any) -> Path:
    """``np.savez[_compressed]`` to ``path`` atomically; ``path`` should end in ``.npz``."""
    path = Path(path)
    save = np.savez_compressed if compressed else np.savez
    with atomic_path(path) as tmp:
        save(tmp, **arrays)
    return path


def write_image(path: str | Path, image: np.ndarray, params: list[int] | None = None) -> Path:
    """``cv2.imwrite`` to ``path`` atomically, with its result checked (a full disk makes it
    return False and leave a 0-byte file, which must never replace a good image)."""
    import cv2

    path = Path(path)
    ext = path.suffix or ".png"
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image), params or [])
    if not ok:
        raise OSError(f"{path}: OpenCV could not encode the image as {ext}")
    return write_bytes(path, buf.tobytes())


@contextlib.contextmanager
def atomic_dir(path: str | Path, *, replace: bool = False) -> Iterator[Path]:
    """Yield a temp folder to fill; rename it to ``path`` on success, remove it on failure.

    ``replace``: an existing ``path`` is swapped out (renamed aside, then removed) once the new
    folder is complete; otherwise an existing non-empty ``path`` is an error (raised before
    any work) and an empty one is replaced.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() and any(path.iterdir()) and not replace:
        raise FileExistsError(f"{path}: already exists and is not empty")
    tmp = temp_name(path)
    with _naming(path, tmp):
        tmp.mkdir()
    try:
        with _naming(path, tmp):
            yield tmp
        if path.exists():
            old = temp_name(path)
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale(folder: str | Path, older_than_s: float = 3600.0, recursive: bool = False) -> int:
    """Remove temp files and folders left in ``folder`` by writers that died.

    A temp entry is stale when its writer's process is gone, or when it is older than
    ``older_than_s`` seconds (pids are reused). Returns the number of entries removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    now = time.time()
    removed = 0
    entries = folder.rglob(".*") if recursive else folder.glob(".*")
    for p in list(entries):
        m = _TEMP.match(p.name)
        if m is None:
            continue
        try:
            age = now - p.lstat().st_mtime
        except FileNotFoundError:
            continue
        if _pid_alive(int(m.group(1))) and age < older_than_s:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed += 1
    return removed
