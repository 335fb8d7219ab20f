"""The one JSON sanitizer and the JSON file helpers of hulltrack.

``to_jsonable`` turns settings, reports, manifests and tables into plain JSON values: numpy
and torch scalars and arrays, tuples, Paths and dataclasses become Python values, dict keys
become strings, and non-finite floats become ``null`` (JSON has no NaN or Infinity, and a
file with them is unreadable by most other tools).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hulltrack.tools.io.atomic import write_text
from hulltrack.tools.io.errors import UserError

__all__ = ["JSONFileError", "canonical", "read_json", "to_jsonable", "write_json"]


class JSONFileError(UserError):
    """A JSON file that cannot be read; the message names the file."""


def to_jsonable(obj: Any, *, max_array: int | None = None) -> Any:
    """Plain JSON values of ``obj``.

    Parameters
    ----------
    obj : any nesting of dicts, lists, tuples, dataclasses, numpy / torch arrays and scalars,
        Paths, str, int, float, bool and None.
    max_array : arrays with more elements are abbreviated to ``"<array (shape)>"`` (for
        reports that should stay small); None keeps every array whole.

    Raises
    ------
    TypeError
        For a value of any other type: that is a bug of the caller, not something to stringify.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, max_array=max_array) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, max_array=max_array) for v in obj]
    if hasattr(obj, "detach") and hasattr(obj, "cpu"):  # a torch tensor, without importing torch
        obj = obj.detach().cpu().numpy()
    if isinstance(obj, np.ndarray):
        if max_array is not None and obj.size > max_array:
            return f"<array {obj.shape}>"
        return to_jsonable(obj.tolist(), max_array=max_array)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} value {obj!r} has no JSON form")


def canonical(obj: Any) -> str:
    """Canonical JSON text (sorted keys, no spaces): what cache keys hash."""
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))


def write_json(path: str | Path, obj: Any, *, indent: int | None = 2,
               max_array: int | None = None) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (with a final newline)."""
    text = json.dumps(to_jsonable(obj, max_array=max_array), indent=indent, allow_nan=False)
    return write_text(path, text + "\n")


def read_json(path: str | Path, what: str = "JSON file") -> Any:
    """Read a JSON file; every failure is a ``JSONFileError`` naming the file (a missing
    file stays a ``FileNotFoundError``, as callers expect)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise JSONFileError(f"{path}: not a UTF-8 text file ({what})") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise JSONFileError(f"{path}: not valid JSON ({what}): {exc.msg} at line {exc.lineno}, "
                            f"column {exc.colno}") from exc
