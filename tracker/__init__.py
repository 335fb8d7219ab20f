"""Tracking with a model bank (Sec. 4.1, 4.3): the multi-model particle filter (M5) with the
baselines M1-M4 as configurations of the same machinery, and the error metrics.

Modules, after N. Chopin's *particles* (the model apart from the loop):

- ``protocols``: what the filter needs of motion/ (bank, models, predictors);
- ``config``: ``TrackerConfig``; ``methods``: ``MethodSpec``, ``METHODS`` (M1-M5);
- ``state_space``: the bank's models as one state-space model (spread, propagate, portal
  moves, log weight, scores, estimate);
- ``policies``: the methods' differences (selection, single-model restriction, M3's switch
  test, pruning);
- ``smc``: the loop, ``MultiModelFilter`` and ``track``; ``collectors``: what a track keeps;
- ``result``: ``FrameEstimate``, ``TrackResult`` (its file: ``tools/io/track_file.py``);
- ``resampling``, ``likelihood`` (Eq. 1), ``metrics``, ``threads``.
"""

from hulltrack.tracker.config import TrackerConfig
from hulltrack.tracker.methods import METHODS, MethodSpec
from hulltrack.tracker.result import FrameEstimate, TrackResult
from hulltrack.tracker.smc import MultiModelFilter, track

__all__ = ["METHODS", "FrameEstimate", "MethodSpec", "MultiModelFilter", "TrackResult",
           "TrackerConfig", "track"]
