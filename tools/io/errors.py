"""The one user-error type of hulltrack, and the failures the CLI reports in one line.

A ``UserError`` is something the user can fix (a bad file, a missing camera, an option that
contradicts a bank): its message names the file, camera, frame or key. Every error class of
the I/O layer (``CaptureError``, ``CalibrationError``, ``BankFormatError``, ...) derives from
it, and so does ``ExperimentSpecError``. It is a ``ValueError`` too, so callers that catch
``ValueError`` keep working.

``expected_errors()`` is what the CLI's error boundary (``tools/cli.py: main``) turns into one
line and exit code 2: user errors, ``OSError`` (missing file, read-only or full disk,
``FileExistsError``) and the read errors of the libraries the formats use (zip/npz, MATLAB
.mat, OpenCV, JSON, UTF-8). Anything else, a bare ``KeyError``, ``TypeError`` or
``ValueError`` included, is a bug and keeps its traceback. ``one_line`` is that line's text;
``reading(path)`` turns a lower layer's ``ValueError`` about a user's file (a mocap reader's,
say: recon, descriptors and motion do not know ``UserError``) into a ``UserError`` naming it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["UserError", "expected_errors", "one_line", "reading"]


class UserError(ValueError):
    """An error the user can fix; the message is one line naming the file, camera, frame or
    key (never "pass x=": the CLI user has no keyword arguments)."""


def expected_errors() -> tuple[type[BaseException], ...]:
    """The exception types that are a user's or the machine's problem, not a bug."""
    import json
    import zipfile

    import cv2
    from scipy.io.matlab import MatReadError

    return (UserError, OSError, zipfile.BadZipFile, MatReadError, cv2.error,
            json.JSONDecodeError, UnicodeDecodeError)


@contextmanager
def reading(path: str | Path) -> Iterator[None]:
    """Within the block, a ``ValueError`` (a lower layer's reader refusing the user's file
    ``path``) becomes a ``UserError`` whose message names ``path``."""
    try:
        yield
    except UserError:
        raise
    except ValueError as exc:
        msg = str(exc)
        raise UserError(msg if str(path) in msg else f"{path}: {msg}") from exc


def _culprit(exc: BaseException) -> str | None:
    """The file a library read error is about: the ``path`` argument of the innermost
    hulltrack function on its traceback (the I/O layer's readers take ``path``)."""
    tb, found = exc.__traceback__, None
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_globals.get("__name__", "").startswith("hulltrack."):
            value = frame.f_locals.get("path")
            if isinstance(value, (str, os.PathLike)):
                found = os.fspath(value)
        tb = tb.tb_next
    return found


def one_line(exc: BaseException) -> str:
    """The text of the CLI's one error line for an expected failure: the message on one
    line, naming the file (an ``OSError``'s own, or the culprit of a library read error)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        names = [os.fspath(exc.filename)]
        if exc.filename2 is not None:
            names.append(os.fspath(exc.filename2))
        msg = f"{' -> '.join(names)}: {exc.strerror}"
    else:
        msg = str(exc).strip() or type(exc).__name__
        if not isinstance(exc, (UserError, OSError)):
            msg = f"{type(exc).__name__}: {msg}"
            culprit = _culprit(exc)
            if culprit is not None and culprit not in msg:
                msg = f"{culprit}: {msg}"
    return " ".join(part.strip() for part in msg.splitlines() if part.strip())
