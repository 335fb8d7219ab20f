"""The track file: a ``TrackResult`` as one uncompressed .npz (format version 1).

Entries: ``format_version`` (1), ``method``, ``seed``, ``model_names``, ``actions``,
``selected_action`` (string arrays), the arrays of ``TrackResult`` by their field names,
``config`` (the TrackerConfig as JSON text) and ``has_particles``; ``particles``,
``particle_model`` and ``particle_logc`` only when kept. This is the format the tracker wrote
before the I/O layer existed, so older tracks load unchanged. The file is written atomically
(``tools.io.atomic``: a unique temp name, removed on failure). The sidecar .json of a
pipeline track (capture, bank) is the pipeline's, not this module's.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from hulltrack.tools.io.atomic import save_npz
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tracker.result import TrackResult

__all__ = ["TRACK_FORMAT_VERSION", "TrackFormatError", "load_track", "save_track"]

TRACK_FORMAT_VERSION = 1

_STRINGS = ("model_names", "actions", "selected_action")
_ARRAYS = ("poses", "latent_mean", "selected", "counts", "log_scores", "score_share",
           "respread", "observed", "switched")
_PARTICLES = ("particles", "particle_model", "particle_logc")


class TrackFormatError(UserError):
    """A file that cannot be read as a hulltrack track."""


def save_track(result: TrackResult, path: str | Path) -> Path:
    """Write ``result`` to ``path`` (.npz) atomically; returns ``path``. The folder must exist."""
    d = result.to_dict()
    arrays = {
        "format_version": np.array(TRACK_FORMAT_VERSION),
        "method": np.array(d["method"]), "seed": np.array(d["seed"]),
        **{k: np.array(d[k], dtype=str) for k in _STRINGS},
        **{k: d[k] for k in _ARRAYS},
        "config": np.array(json.dumps(to_jsonable(d["config"]))),
        "has_particles": np.array(result.has_particles),
    }
    if result.has_particles:
        arrays.update({k: d[k] for k in _PARTICLES})
    return save_npz(path, compressed=False, **arrays)


def load_track(path: str | Path) -> TrackResult:
    """Read a track written by ``save_track`` (or by the tracker before it).

    Raises
    ------
    TrackFormatError
        Unreadable file, missing entries or another format version (the message names the file).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["format_version"])
            if version != TRACK_FORMAT_VERSION:
                raise TrackFormatError(f"{path}: track format version {version}, this hulltrack "
                                       f"reads {TRACK_FORMAT_VERSION}")
            names = ("method", "seed", *_STRINGS, *_ARRAYS)
            if bool(z["has_particles"]):
                names += _PARTICLES
            d = {k: z[k] for k in names}
            d["config"] = json.loads(str(z["config"]))
        return TrackResult.from_dict(d)
    except TrackFormatError:
        raise
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        # json.JSONDecodeError is a ValueError
        raise TrackFormatError(f"{path}: not a hulltrack track file ({exc})") from exc
