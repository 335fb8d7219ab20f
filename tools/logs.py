"""hulltrack's logging: one format, messages to stderr, results to stdout.

Every module logs through ``logging.getLogger(__name__)``: its records go to the
``hulltrack`` logger, which ``configure`` (called once by the CLI) gives one stderr handler
with one format::

    2026-12-17T12:00:03 INFO hulltrack.tools.commands: wrote capture caps/walk: 90 frames ...

``-q`` shows warnings and errors only, ``-v`` debug records too. A Python user who does not
configure logging sees warnings only (the standard library's default), and can attach their
own handlers to ``hulltrack``. Python warnings are routed through the same handler
(``py.warnings``).

What a command *produces* for a script (the path it wrote, the evaluation, the tables) is not
a log record: it goes to stdout through ``result``, also under ``-q``, so that
``T=$(hulltrack track CAP --bank B -q)`` holds exactly the track's path.
"""

from __future__ import annotations

import logging
import sys
import warnings

__all__ = ["FORMAT", "LOGGER", "configure", "level_of", "result"]

LOGGER = "hulltrack"
FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
DATE_FORMAT = "%Y-%m-%dT%H:%M:%S"


class _StderrHandler(logging.StreamHandler):
    """A handler writing to whatever ``sys.stderr`` is when a record is emitted (so that a
    test's or a caller's redirection of stderr is honoured)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # the base class assigns it; stderr is always current
        pass

    def emit(self, record: logging.LogRecord) -> None:
        if not sys.stderr.isatty():
            super().emit(record)
            return
        # on a terminal, above any tqdm bar rather than through it
        from tqdm import tqdm

        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging's own contract: never raise from emit
            self.handleError(record)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` as one ``py.warnings`` record (without the source line)."""
    logging.getLogger("py.warnings").warning("%s: %s (%s:%s)", category.__name__, message,
                                             filename, lineno)


def level_of(verbosity: int) -> int:
    """The logging level of a verbosity (``-v`` count minus ``-q`` count): < 0 warnings,
    0 info, > 0 debug."""
    if verbosity < 0:
        return logging.WARNING
    return logging.INFO if verbosity == 0 else logging.DEBUG


def configure(verbosity: int = 0) -> logging.Logger:
    """Give the ``hulltrack`` logger its one stderr handler and the level of ``verbosity``
    (``level_of``); idempotent (a second call replaces the handler it made)."""
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter(FORMAT, DATE_FORMAT))
    # Python warnings (a mocap file's defects, say) in the same format, one line each
    warnings.showwarning = _show_warning
    for name in (LOGGER, "py.warnings"):
        logger = logging.getLogger(name)
        for h in list(logger.handlers):
            if isinstance(h, _StderrHandler):
                logger.removeHandler(h)
        logger.addHandler(handler)
        logger.setLevel(level_of(verbosity))
        logger.propagate = False  # one line per record, also when the root logger has handlers
    return logging.getLogger(LOGGER)


def result(text: str = "") -> None:
    """Write a command's result (a path, a table, one JSON object) to stdout."""
    sys.stdout.write(f"{text}\n")
    sys.stdout.flush()
