"""The experiment's motions: mocap windows as labelled Motions, and T2 crossfades of them."""

from __future__ import annotations

import warnings
from pathlib import Path

from hulltrack.motion.crossfade import crossfade, phase_offset, transition_windows
from hulltrack.motion.mocap import MocapDefectWarning, load_cmu35_walkjog, load_mocap
from hulltrack.motion.skeleton import Motion
from hulltrack.tools.experiment.sets import Clip, ExperimentSpec, Sequence, load_spec
from hulltrack.tools.io.errors import UserError, reading

__all__ = ["MotionSource"]


class MotionSource:
    """Loads and caches the mocap files; clips as labelled Motions at the studio's fps.

    Parameters
    ----------
    data : the shared data folder the clips' paths are relative to
    spec : the frame rate, crossfade rules and default transition length (None: ``sets.toml``)
    """

    def __init__(self, data: Path, spec: ExperimentSpec | None = None):
        self.data = Path(data)
        self.spec = load_spec() if spec is None else spec
        self._files: dict[str, Motion] = {}

    @property
    def fps(self) -> float:
        return self.spec.studio.fps

    def _full(self, clip: Clip) -> Motion:
        key = clip.source + (f":{clip.mat_clip}" if clip.mat_clip else "")
        if key not in self._files:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MocapDefectWarning)  # handled by the reader
                if clip.mat_clip:
                    if clip.skeleton is None:
                        raise UserError(f"{self.data / clip.source}: clip {clip.mat_clip} "
                                         "has no skeleton file")
                    with reading(self.data / clip.source):
                        got = load_cmu35_walkjog(self.data / clip.source,
                                                 self.data / clip.skeleton, fps=self.fps,
                                                 clips=[clip.mat_clip])
                    self._files[key] = got[clip.mat_clip]
                else:
                    asf = self.data / clip.skeleton if clip.skeleton else None
                    with reading(self.data / clip.source):
                        self._files[key] = load_mocap(self.data / clip.source, asf=asf,
                                                      fps=self.fps)
        return self._files[key]

    def clip(self, clip: Clip) -> Motion:
        """The window as a Motion labelled with the clip's action, named by ``clip.key``.

        A clip without an action keeps the file's own per-frame labels (CMU subject 13); a clip
        with one, of a file that has labels, must lie within frames of that action (so a
        training window cut from a labelled routine holds nothing else).
        """
        full = self._full(clip)
        stop = len(full) if clip.stop is None else clip.stop
        if not (0 <= clip.start < stop <= len(full)):
            raise UserError(f"{self.data / clip.source}: window [{clip.start}, {clip.stop}) "
                             f"outside its {len(full)} frames at {self.fps:g} fps")
        if clip.max_frames is not None:
            stop = min(stop, clip.start + clip.max_frames)
        m = full.slice(clip.start, stop)
        if clip.action is None:
            if m.labels is None:
                raise UserError(f"{self.data / clip.source}: the clip keeps the data's labels, "
                                 "but the file has no per-frame labels")
            return Motion(m.skeleton, m.poses, m.root, m.fps, clip.key, list(m.labels))
        other = sorted(set(m.labels or ()) - {clip.action})
        if other:
            raise UserError(f"{self.data / clip.source}: window [{clip.start}, {stop}) of action "
                             f"{clip.action!r} holds frames labelled {', '.join(other)}")
        return Motion(m.skeleton, m.poses, m.root, m.fps, clip.key, [clip.action] * len(m))

    def sequence(self, seq: Sequence, transition_frames: int | None = None
                 ) -> tuple[Motion, dict]:
        """The sequence's Motion and its build info (offsets, windows, transition frames).

        One clip: the clip. Several: each next clip cut at its best phase offset
        (``phase_offset``, within its first ``crossfade.phase_search`` frames, keeping
        ``crossfade.min_pure`` frames outside its windows), then ``crossfade``.
        ``transition_frames``: the run's window length (None: the spec's), unless the sequence
        sets its own.
        """
        motions = [self.clip(c) for c in seq.clips]
        if len(motions) == 1:
            return motions[0], {"offsets": [0], "windows": [], "transition_frames": 0}
        if seq.transition_frames is not None:
            tf = int(seq.transition_frames)
        else:
            tf = int(self.spec.settings.transition_frames if transition_frames is None
                     else transition_frames)
        rules = self.spec.crossfade
        cut, offsets = [motions[0]], [0]
        for k, m in enumerate(motions[1:], start=1):
            need = tf * (1 + (k < len(motions) - 1))
            search = min(rules.phase_search, len(m) - need - rules.min_pure + 1)
            o = phase_offset(cut[-1], m, tf, search=search) if search > 1 else 0
            offsets.append(o)
            cut.append(m.slice(o, len(m)))
        out = crossfade(cut, tf, labels=[str(c.action) for c in seq.clips])
        out.name = seq.name
        return out, {"offsets": offsets, "transition_frames": tf,
                     "windows": transition_windows([len(m) for m in cut], tf)}
