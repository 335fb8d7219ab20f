"""The GPDM file: ``torch.save`` of ``{"format": "hulltrack.gpdm", "version": 1,
**GPDM.to_dict()}`` (tensors, numbers, strings, lists and dicts; read back with
``torch.load(weights_only=True)``, so a file cannot run code). Written atomically.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from hulltrack.motion.gpdm import GPDM
from hulltrack.tools.io.atomic import write_bytes
from hulltrack.tools.io.errors import UserError

__all__ = ["FORMAT", "FORMAT_VERSION", "GPDMFormatError", "file_dict", "gpdm_bytes",
           "gpdm_from_bytes", "load_gpdm", "save_gpdm"]

FORMAT = "hulltrack.gpdm"
FORMAT_VERSION = 1


class GPDMFormatError(UserError):
    """A model file that is not a hulltrack GPDM of the supported format version."""


def file_dict(gpdm: GPDM) -> dict[str, Any]:
    """The dict a GPDM file holds: the format name and version, then ``gpdm.to_dict()``."""
    return {"format": FORMAT, "version": FORMAT_VERSION, **gpdm.to_dict()}


def gpdm_bytes(gpdm: GPDM) -> bytes:
    """The content of ``gpdm``'s file."""
    buf = io.BytesIO()
    torch.save(file_dict(gpdm), buf)
    return buf.getvalue()


def save_gpdm(gpdm: GPDM, path: str | Path) -> Path:
    """Write ``gpdm`` to ``path`` atomically (the folder is created); returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes(path, gpdm_bytes(gpdm))


def gpdm_from_bytes(data: bytes, source: str | Path = "<bytes>") -> GPDM:
    """The GPDM of a file's content; GPDMFormatError naming ``source`` for anything else."""
    try:
        d = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors of a foreign or corrupt file
        raise GPDMFormatError(f"{source}: cannot read a GPDM file ({exc})") from exc
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise GPDMFormatError(f"{source}: not a hulltrack GPDM file")
    if d.get("version") != FORMAT_VERSION:
        raise GPDMFormatError(f"{source}: GPDM format version {d.get('version')!r}, "
                              f"this hulltrack reads version {FORMAT_VERSION}")
    try:
        return GPDM.from_dict(d)
    except (KeyError, ValueError, TypeError) as exc:
        raise GPDMFormatError(f"{source}: GPDM file is malformed ({exc})") from exc


def load_gpdm(path: str | Path) -> GPDM:
    """Read a model written by ``save_gpdm``; GPDMFormatError for another format or version
    (FileNotFoundError when there is no file)."""
    path = Path(path)
    return gpdm_from_bytes(path.read_bytes(), path)
