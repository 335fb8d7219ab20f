"""The captures of a batch: glob patterns and files listing capture paths, resolved."""

from __future__ import annotations

import glob
from collections.abc import Sequence
from pathlib import Path

__all__ = ["resolve_captures"]


def resolve_captures(patterns: Sequence[str] = (), lists: Sequence[Path] = ()) -> list[Path]:
    """Capture directories named by ``patterns`` (paths or globs; ``**`` recurses) and by the
    files ``lists`` (one path or glob a line; blank lines and ``#`` comments skipped; relative
    paths are relative to the list file), resolved, in order, each once.

    Raises
    ------
    FileNotFoundError
        A list file that does not exist, or a pattern that matches no capture directory
        (one with ``capture.json``), named in the message.
    """
    wanted: list[tuple[str, str]] = [(p, "argument") for p in patterns]
    for lf in lists:
        lf = Path(lf)
        if not lf.is_file():
            raise FileNotFoundError(f"{lf}: no such file of capture paths")
        for n, line in enumerate(lf.read_text().splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if line:
                path = line if Path(line).is_absolute() else str(lf.parent / line)
                wanted.append((path, f"{lf}:{n}"))
    out: dict[Path, None] = {}
    for pattern, where in wanted:
        hits = sorted(glob.glob(pattern, recursive=True)) if glob.has_magic(pattern) else [pattern]
        caps = [Path(h).resolve() for h in hits if (Path(h) / "capture.json").is_file()]
        if not caps:
            raise FileNotFoundError(f"{pattern} ({where}): matches no capture directory "
                                    "(a folder with capture.json)")
        out.update(dict.fromkeys(caps))
    return list(out)
