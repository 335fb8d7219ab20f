"""``hulltrack experiment``: the paper's Tables 1 and 2 and Figure 14 on real mocap (Sec. 6).

Every sequence below (training and test) is a window of a real mocap file of ../shared/data
(frames counted at 30 fps, [start, stop)), rendered by the synthetic studio (8 cameras,
``ring_rig``, treadmill placement), reconstructed (15 mm voxels) and described; per set three
banks are trained (independent for M3-M5, unified for M1, topological for M2) with volume
descriptors and again with shape contexts, and every test sequence is tracked by M1-M5.

How the paper's sets are built from the data (data README sections 1-3)
-----------------------------------------------------------------------
The paper has one training subject and four test subjects per set; the data does not: each
action is trained on one subject and take, and tested on other takes or other subjects.

Set 2 (walk, jog). Training: CMU 35 (cmu35WalkJog.mat): walk 35_01, jog 35_17, 35_19, 35_20
(three short clips, each its own GPDM sequence). Test subjects 2, 9 and 7. T1: 02_01 walk,
07_01 walk, 02_03 jog, 09_01 run. T2 (crossfades): subject 2 walk 02_01 -> jog 02_03 ->
walk 02_02 -> jog 02_03; subject 9 walk (09_12, the forward-walking part) -> run 09_01 ->
walk 09_12 -> run 09_03. The data has no real walk <-> run transition (README section 3).

Set 3 (walk, slow walk, fast walk, stride, jog, stop-and-start). Training: walk and jog as in
Set 2 (subject 35); slow walk 08_04 and fast walk 08_08 (subject 8: 1.0 and 1.74 m/s; CMU
calls 08_08 "walk", it is subject 8's fastest); stride 08_07 (subject 8, exaggerated stride);
stop-and-start 131_02 (subject 131, start-walk-stop almost on the spot), its start and its
stop as two GPDM sequences. T1: walk 02_01 and 07_01, slow walk 07_05 (subject 7), fast walk
07_12 (subject 7, "brisk walk", 1.9 m/s), stride 08_05 (another take of subject 8: the only
other stride), jog 02_03 and 09_01, stop-and-start 131_01 (another take of 131, the walking
part). T2: the subject-2 walk/jog crossfade of Set 2; subject 7 walk 07_02 -> slow 07_04 ->
fast 07_12 -> walk 07_03 -> slow 07_05 (crossfades); subject 8 walk 08_01 -> stride 08_05 ->
walk 08_02 (crossfades); and **131_01 whole: real transitions** stand -> start -> walk ->
stop -> stand, all of it the stop-and-start action (the transitions are within that action).

Set 1 (four ways of waving the arms). Bandai Namco dataset-2 (one proportion-aligned
skeleton): wave-both-hands, wave-left-hand, wave-right-hand, raise-up-both-hands. Training:
take 001 of each (arms down -> raised -> waving). T1: take 002 of each, the waving part (the
raise clip whole). T2: take 003 crossfaded wave-both -> wave-left -> wave-right -> raise-up
(the Bandai walks that start from standing are no arm-waving, so no real transition fits).

Decisions
---------
- Crossfades (``motion.crossfade``): 15-frame windows (0.5 s; 10 for subject 9, whose runs
  are 33-37 frames); each next clip starts at the offset (within its first 36 frames, about
  one gait cycle, keeping at least 10 frames outside its windows) whose first frames best
  match the previous clip's last ones (``phase_offset``), so strides are blended in phase.
- Transition frames are labelled with the action entered; the selection accuracy counts a
  frame correct when the selected model is its label.
- Rows T1 / T2: the RMS over all frames of all the set's T1 / T2 sequences (paper: "RMS of all
  joint positions over all frames"), root-relative on each test subject's own skeleton.
- Image size 512x384 (the paper: 1024x768) to fit the time budget; quick 320x240.
- ``--quick``: Set 2 only (or, without 2 in ``sets``, the first set asked for), both
  features, images 320x240, short windows (training <= 45 frames, at most 2 clips per action; one
  T1 sequence per action <= 40 frames; one T2 sequence of 3 clips <= 40 frames), 200
  particles, 50 L-BFGS iterations.
- Caching: a capture whose capture.json exists and whose spec (``<capture>.spec.json`` beside
  it: clips, windows, offsets, size, seed) matches is reused, with its hulls and features (the
  pipeline's caches); banks and tracks are recomputed (they are cheap next to rendering).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import time
import warnings
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

METHODS = ("M1", "M2", "M3", "M4", "M5")
METHOD_KIND = {"M1": "unified", "M2": "topological", "M3": "independent", "M4": "independent",
               "M5": "independent"}
FEATURES = ("volume", "shape-context")
TRANSITION_FRAMES = 15
PHASE_SEARCH = 36
MIN_PURE = 10  # frames of a crossfaded clip kept outside its windows, where it has them
FPS = 30.0

# the paper's Tables 1 and 2 (NOTES.md, Experiments), RMS mm
PAPER = {
    "volume": {
        "Set1 T1": [23, 23, 20, 21, 24], "Set1 T2": [30, 25, 28, 26, 26],
        "Set2 T1": [32, 29, 24, 23, 22], "Set2 T2": [39, 38, 34, 30, 25],
        "Set3 T1": [35, 39, 28, 24, 23], "Set3 T2": [41, 34, 37, 31, 23],
    },
    "shape-context": {
        "Set1 T1": [53, 52, 44, 40, 40], "Set1 T2": [60, 56, 52, 45, 41],
        "Set2 T1": [48, 50, 46, 44, 41], "Set2 T2": [70, 52, 55, 51, 44],
        "Set3 T1": [72, 76, 63, 59, 47], "Set3 T2": [91, 69, 74, 70, 53],
    },
}


@dataclass(frozen=True)
class Settings:
    """The run's settings (full or quick)."""

    size: tuple[int, int] = (512, 384)
    particles: int = 500
    iters: int | None = None  # None: GPDMConfig's default (200)
    features: tuple[str, ...] = FEATURES
    transition_frames: int = TRANSITION_FRAMES
    seed: int = 0

    @classmethod
    def quick(cls) -> Settings:
        return cls(size=(320, 240), particles=200, iters=50)


# --------------------------------------------------------------------------- set definitions
@dataclass(frozen=True)
class Clip:
    """A window [start, stop) (frames at 30 fps) of a mocap file, as one action.

    source : path relative to shared/data; ``mat_clip`` names a clip of cmu35WalkJog.mat
    """

    source: str
    action: str
    start: int = 0
    stop: int | None = None
    mat_clip: str | None = None
    max_frames: int | None = None  # then at most this many frames of the window (--quick)

    @property
    def key(self) -> str:
        stem = self.mat_clip or Path(self.source).stem.replace("dataset-2_", "bandai_")
        stem = stem.replace("_normal_", "_")
        cap = "" if self.max_frames is None else f"_n{self.max_frames}"
        return f"{stem}_{self.start}-{'end' if self.stop is None else self.stop}{cap}"

    def describe(self) -> str:
        src = f"{Path(self.source).name}:{self.mat_clip}" if self.mat_clip else Path(self.source).name
        cap = "" if self.max_frames is None else f" (first {self.max_frames})"
        return f"{self.action} {src} [{self.start}, {'end' if self.stop is None else self.stop}){cap}"


@dataclass(frozen=True)
class Sequence:
    """A test sequence: one clip (T1, or T2 with real transitions) or clips crossfaded (T2)."""

    name: str
    t: str  # "T1" | "T2"
    clips: tuple[Clip, ...]
    note: str = ""
    transition_frames: int | None = None  # None: the run's (15)

    @property
    def kind(self) -> str:
        return "crossfade" if len(self.clips) > 1 else ("real" if self.t == "T2" else "single")


@dataclass(frozen=True)
class ExperimentSet:
    number: int
    title: str
    actions: tuple[str, ...]
    train: dict[str, tuple[Clip, ...]]
    sequences: tuple[Sequence, ...]
    notes: tuple[str, ...] = field(default=())

    def of(self, t: str) -> list[Sequence]:
        return [s for s in self.sequences if s.t == t]


MAT = "mocap/cmu/035/cmu35WalkJog.mat"
ASF = "mocap/cmu/035/35.asf"


def _cmu(take: str) -> str:
    subject = take.split("_")[0]
    return f"mocap/cmu/{int(subject):03d}/{take}.bvh"


def _bandai(action: str, take: int) -> str:
    return f"mocap/bandai_namco/dataset-2/dataset-2_{action}_normal_{take:03d}.bvh"


def _c(take: str, action: str, start: int = 0, stop: int | None = None) -> Clip:
    return Clip(_cmu(take), action, start, stop)


def _m(clip: str, action: str, start: int = 0, stop: int | None = None) -> Clip:
    return Clip(MAT, action, start, stop, mat_clip=clip)


_WALK35 = (_m("35_01", "walk", 0, 90),)
_JOG35 = (_m("35_17", "jog"), _m("35_19", "jog"), _m("35_20", "jog"))

_S2_T2 = Sequence("T2_s02_walk-jog", "T2", (
    _c("02_01", "walk", 0, 70), _c("02_03", "jog"), _c("02_02", "walk"), _c("02_03", "jog"),
    _c("02_01", "walk", 16, 86)),
    "subject 2, crossfades (02_03 is the subject's only jog: used twice)")
_S9_T2 = Sequence("T2_s09_walk-run", "T2", (
    _c("09_12", "walk", 0, 60), _c("09_01", "jog"), _c("09_12", "walk", 60, 130),
    _c("09_02", "jog")),
    "subject 9, crossfades of 10 frames (the runs are 33-37 frames); walk = the forward "
    "walk at the start of 09_12", transition_frames=10)


def define_sets(quick: bool = False) -> dict[int, ExperimentSet]:
    """The three sets (module docstring); ``quick`` trims them (``_quick_set``)."""
    set1_actions = ("wave_both", "wave_left", "wave_right", "raise_both")
    bandai = dict(zip(set1_actions, ("wave-both-hands", "wave-left-hand", "wave-right-hand",
                                     "raise-up-both-hands")))
    set1 = ExperimentSet(
        1, "four ways of waving the arms", set1_actions,
        train={a: (Clip(_bandai(b, 1), a, 0, None if a == "raise_both" else 80),)
               for a, b in bandai.items()},
        sequences=tuple(
            Sequence(f"T1_bandai_{a}_002", "T1",
                     (Clip(_bandai(b, 2), a, *((0, None) if a == "raise_both" else (30, 100))),))
            for a, b in bandai.items()) + (
            Sequence("T2_bandai_waves_003", "T2", tuple(
                Clip(_bandai(b, 3), a, *((0, None) if a == "raise_both" else (30, 105)))
                for a, b in bandai.items()), "Bandai Namco take 003, crossfades"),),
        notes=(("Bandai Namco Research dataset-2 (one proportion-aligned skeleton for all "
               "performers): training take 001, T1 take 002, T2 take 003."),
               ("T2 is crossfaded: the data has no real transition between arm-waving actions "
               "(the Bandai walks that start from standing are not arm-waving).")))
    set2 = ExperimentSet(
        2, "walk and jog", ("walk", "jog"),
        train={"walk": _WALK35, "jog": _JOG35},
        sequences=(
            Sequence("T1_02_01_walk", "T1", (_c("02_01", "walk", 0, 75),)),
            Sequence("T1_07_01_walk", "T1", (_c("07_01", "walk", 0, 75),)),
            Sequence("T1_02_03_jog", "T1", (_c("02_03", "jog"),)),
            Sequence("T1_09_01_run", "T1", (_c("09_01", "jog"),)),
            _S2_T2, _S9_T2),
        notes=(("Training subject CMU 35 (cmu35WalkJog.mat, 30 fps): walk 35_01, jog 35_17, "
               "35_19, 35_20 (each jog clip about 40 frames, its own GPDM sequence)."),
               "Test subjects 2, 7 (walk) and 9 (run, labelled jog).",
               ("T2 is crossfaded from test-subject clips: the data has no real walk <-> run "
               "transition (data README section 3).")))
    set3 = ExperimentSet(
        3, "six gaits", ("walk", "slow_walk", "fast_walk", "stride", "jog", "stop_and_start"),
        train={"walk": _WALK35, "slow_walk": (_c("08_04", "slow_walk", 0, 90),),
               "fast_walk": (_c("08_08", "fast_walk"),), "stride": (_c("08_07", "stride"),),
               "jog": _JOG35,
               "stop_and_start": (_c("131_02", "stop_and_start", 0, 60),
                                  _c("131_02", "stop_and_start", 240, 300))},
        sequences=(
            Sequence("T1_02_01_walk", "T1", (_c("02_01", "walk", 0, 75),)),
            Sequence("T1_07_01_walk", "T1", (_c("07_01", "walk", 0, 75),)),
            Sequence("T1_07_05_slow_walk", "T1", (_c("07_05", "slow_walk", 0, 75),)),
            Sequence("T1_07_12_fast_walk", "T1", (_c("07_12", "fast_walk"),)),
            Sequence("T1_08_05_stride", "T1", (_c("08_05", "stride"),)),
            Sequence("T1_02_03_jog", "T1", (_c("02_03", "jog"),)),
            Sequence("T1_09_01_run", "T1", (_c("09_01", "jog"),)),
            Sequence("T1_131_01_stop_and_start", "T1", (_c("131_01", "stop_and_start", 60, 135),)),
            _S2_T2,
            Sequence("T2_s07_gaits", "T2", (
                _c("07_02", "walk", 0, 60), _c("07_04", "slow_walk", 0, 70),
                _c("07_12", "fast_walk"), _c("07_03", "walk", 0, 70),
                _c("07_05", "slow_walk", 55, 130)), "subject 7, crossfades"),
            Sequence("T2_s08_stride", "T2", (
                _c("08_01", "walk"), _c("08_05", "stride"), _c("08_02", "walk")),
                "subject 8, crossfades"),
            Sequence("T2_131_01_real", "T2", (_c("131_01", "stop_and_start"),),
                     "real transitions: stand -> start -> walk -> stop -> stand (131_01 whole)")),
        notes=(("Training: walk and jog from CMU 35 (as Set 2); slow walk 08_04 and fast walk "
               "08_08 (subject 8, 1.0 and 1.74 m/s; CMU calls 08_08 'walk'); stride 08_07 "
               "(subject 8, exaggerated stride); stop-and-start 131_02 (subject 131, almost "
               "on the spot), its start [0, 60) and its stop [240, 300)."),
               ("Tests on other subjects (2, 7, 9) or other takes (08_05 stride, 131_01 "
               "stop-and-start); fast walk is tested on 07_12 'brisk walk' (1.9 m/s)."),
               ("T2: subject-2 walk/jog, subject-7 walk/slow/fast and subject-8 walk/stride "
               "crossfades, and 131_01 whole with its real stand/start/walk/stop transitions "
               "(within the stop-and-start action).")))
    sets = {1: set1, 2: set2, 3: set3}
    return {n: _quick_set(s) for n, s in sets.items()} if quick else sets


def _trim(clip: Clip, n: int) -> Clip:
    return replace(clip, max_frames=n if clip.max_frames is None else min(n, clip.max_frames))


def _quick_set(s: ExperimentSet) -> ExperimentSet:
    """Short windows for ``--quick`` (module docstring)."""
    train = {a: tuple(_trim(c, 45) for c in clips[:2]) for a, clips in s.train.items()}
    t1, seen = [], set()
    for seq in s.of("T1"):
        if seq.clips[0].action not in seen:
            seen.add(seq.clips[0].action)
            t1.append(replace(seq, name=seq.name + "_q",
                              clips=tuple(_trim(c, 40) for c in seq.clips)))
    t2 = [replace(seq, name=seq.name + "_q", clips=tuple(_trim(c, 40) for c in seq.clips[:3]))
          for seq in s.of("T2") if len(seq.clips) > 1][:1]
    return replace(s, train=train, sequences=tuple(t1 + t2))


def set_files(sets: dict[int, ExperimentSet], data: Path) -> list[Path]:
    """Every data file the sets read (each listed once)."""
    files: list[str] = []
    for s in sets.values():
        clips = [c for cs in s.train.values() for c in cs] + [c for q in s.sequences
                                                               for c in q.clips]
        for c in clips:
            files += [c.source] + ([ASF] if c.mat_clip else [])
    return [Path(data) / f for f in dict.fromkeys(files)]


# --------------------------------------------------------------------------- motions
class MotionSource:
    """Loads and caches the mocap files; clips as labelled 30 fps Motions."""

    def __init__(self, data: Path):
        self.data = Path(data)
        self._files: dict[str, object] = {}

    def _full(self, clip: Clip):
        from hulltrack.motion.mocap import MocapDefectWarning, load_cmu35_walkjog, load_mocap

        key = clip.source + (f":{clip.mat_clip}" if clip.mat_clip else "")
        if key not in self._files:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MocapDefectWarning)  # handled by the reader
                if clip.mat_clip:
                    got = load_cmu35_walkjog(self.data / clip.source, self.data / ASF, fps=FPS,
                                             clips=[clip.mat_clip])
                    self._files[key] = got[clip.mat_clip]
                else:
                    self._files[key] = load_mocap(self.data / clip.source, fps=FPS)
        return self._files[key]

    def clip(self, clip: Clip):
        """The window as a Motion labelled with the clip's action, named by ``clip.key``."""
        from hulltrack.motion.skeleton import Motion

        full = self._full(clip)
        stop = len(full) if clip.stop is None else clip.stop
        if not (0 <= clip.start < stop <= len(full)):
            raise ValueError(f"{self.data / clip.source}: window [{clip.start}, {clip.stop}) "
                             f"outside its {len(full)} frames at {FPS:g} fps")
        if clip.max_frames is not None:
            stop = min(stop, clip.start + clip.max_frames)
        m = full.slice(clip.start, stop)
        return Motion(m.skeleton, m.poses, m.root, m.fps, clip.key, [clip.action] * len(m))

    def sequence(self, seq: Sequence, transition_frames: int = TRANSITION_FRAMES):
        """The sequence's Motion and its build info (offsets, windows).

        One clip: the clip. Several: each next clip cut at its best phase offset
        (``phase_offset``, within its first ``PHASE_SEARCH`` frames, keeping enough frames for
        its windows), then ``crossfade``.
        """
        from hulltrack.motion.crossfade import crossfade, phase_offset, transition_windows

        motions = [self.clip(c) for c in seq.clips]
        if len(motions) == 1:
            return motions[0], {"offsets": [0], "windows": [], "transition_frames": 0}
        tf = int(transition_frames if seq.transition_frames is None else seq.transition_frames)
        cut, offsets = [motions[0]], [0]
        for k, m in enumerate(motions[1:], start=1):
            need = tf * (1 + (k < len(motions) - 1))
            search = min(PHASE_SEARCH, len(m) - need - MIN_PURE + 1)
            o = phase_offset(cut[-1], m, tf, search=search) if search > 1 else 0
            offsets.append(o)
            cut.append(m.slice(o, len(m)))
        out = crossfade(cut, tf, labels=[c.action for c in seq.clips])
        out.name = seq.name
        return out, {"offsets": offsets, "transition_frames": tf,
                     "windows": transition_windows([len(m) for m in cut], tf)}


# --------------------------------------------------------------------------- captures
def _seed(name: str, base: int) -> int:
    return (zlib.crc32(name.encode()) + 7919 * base) % (2 ** 31)


def render(motion, path: Path, spec: dict, settings: Settings, progress: bool = True) -> Path:
    """Synthesize ``motion`` into ``path`` unless a capture of the same spec is there."""
    from hulltrack.recon.camera import ring_rig
    from hulltrack.tools.studio.synth import synthesize_capture

    spec = dict(spec, size=list(settings.size), cameras=8, seed=_seed(path.name, settings.seed))
    side = path.with_name(path.name + ".spec.json")
    if (path / "capture.json").exists() and side.exists() and json.loads(side.read_text()) == spec:
        return path
    synthesize_capture(motion, path, cameras=ring_rig(8, size=tuple(settings.size)),
                       size=tuple(settings.size), fps=FPS, seed=spec["seed"], progress=progress,
                       overwrite=path.exists())
    tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(spec, indent=1))
    tmp.replace(side)
    return path


# --------------------------------------------------------------------------- results
def combine(per_seq: list[dict]) -> dict:
    """RMS over all frames of several sequences' evaluations, and the pooled accuracies."""
    frames = sum(len(r["per_frame_mm"]) for r in per_seq)
    sq = sum(float(np.sum(np.square(r["per_frame_mm"]))) for r in per_seq)
    out = {"rms_mm": float(np.sqrt(sq / frames)) if frames else float("nan"), "frames": frames}
    for key in ("selection_accuracy", "selection_accuracy_away"):
        vals = [(r.get(key), len(r["per_frame_mm"])) for r in per_seq]
        ok = [(a, n) for a, n in vals if a is not None and np.isfinite(a)]
        out[key] = (float(sum(a * n for a, n in ok) / sum(n for _, n in ok)) if ok else None)
    return out


def nearest_pose_mm(train_poses: np.ndarray, test) -> np.ndarray:
    """(T,) per-frame RMS joint error (mm) of the training pose nearest to each test frame.

    A reference, not a method: the error left if the tracker picked, at every frame, the best
    of the set's training poses (any action), on the test subject's skeleton, root-relative and
    heading-free like ``tracker.metrics.pose_error``. The GPDM's mean poses can interpolate
    between training poses, but far from this the appearance is what misleads the tracker.
    """
    from scipy.spatial.distance import cdist

    from hulltrack.motion.skeleton import N_JOINTS, forward_kinematics, remove_heading

    pt = forward_kinematics(test.skeleton, remove_heading(test.poses)).reshape(len(test), -1)
    pr = forward_kinematics(test.skeleton, remove_heading(np.asarray(train_poses)))
    d2 = cdist(pt, pr.reshape(len(pr), -1), "sqeuclidean").min(axis=1) / N_JOINTS
    return 1000.0 * np.sqrt(d2)


def check_targets(results: dict) -> list[dict]:
    """The issue's targets on Set 2 and Set 3 T2, volume descriptors (paper 25 and 23 mm)."""
    out = []
    table = results.get("tables", {}).get("volume", {})
    for row, paper_m5 in (("Set2 T2", 25.0), ("Set3 T2", 23.0)):
        cells = table.get(row)
        if not cells or any(cells.get(m) is None for m in METHODS):
            continue
        m5, m3 = cells["M5"], cells["M3"]
        best = min(METHODS, key=lambda m: cells[m])
        out.append({"row": row, "M5_mm": m5, "M3_mm": m3, "lowest": best,
                    "M5_lowest": best == "M5",
                    "M5_below_M3_pct": 100.0 * (1.0 - m5 / m3),
                    "M5_at_least_25pct_below_M3": m5 <= 0.75 * m3,
                    "paper_M5_mm": paper_m5, "M5_at_or_below_paper": m5 <= paper_m5})
    return out


def _fmt(v, digits: int = 1) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _pct(pair) -> str:
    a, b = pair if pair else (None, None)
    return (f"{_fmt(None if a is None else 100 * a, 0)} / "
            f"{_fmt(None if b is None else 100 * b, 0)}")


def format_markdown(results: dict) -> str:
    """tables.md: Tables 1 and 2 (ours, the paper's in parentheses), selection, targets, notes."""
    meta = results.get("meta", {})
    lines = ["# The paper's experiment on real mocap (Tables 1, 2 and Figure 14)", ""]
    if meta:
        m = meta.get("machine", {})
        s = meta.get("settings", {})
        lines += [(f"Run {meta.get('date', '?')} on {m.get('node', '?')} ({m.get('cpu', '?')}, "
                  f"{m.get('cores', '?')} cores, load {m.get('load_start', '?')} at the start, "
                  f"{m.get('load_end', '?')} at the end), code {m.get('code', '?')}; "
                  f"{_fmt(meta.get('seconds'), 0)} s{' (--quick)' if meta.get('quick') else ''}."),
                  (f"Studio: 8 cameras (ring_rig) at {s.get('size', ['?', '?'])[0]}x"
                  f"{s.get('size', ['?', '?'])[1]}, 30 fps, 15 mm voxels; "
                  f"{s.get('particles', '?')} particles, GPDM d = 6, "
                  f"{s.get('iters') or 200} L-BFGS iterations at most; crossfades of "
                  f"{s.get('transition_frames', TRANSITION_FRAMES)} frames."), ""]
    names = {"volume": "Table 1: RMS joint error (mm), volume descriptors",
             "shape-context": "Table 2: RMS joint error (mm), shape contexts"}
    for feature, table in results.get("tables", {}).items():
        lines += [f"## {names.get(feature, feature)}", "",
                  "Ours, the paper's value in parentheses; frames per row in the last column.", "",
                  "| | " + " | ".join(METHODS) + " | frames | nearest training pose |",
                  "|---" * (len(METHODS) + 3) + "|"]
        ref = results.get("reference", {})
        for row, cells in sorted(table.items()):
            paper = PAPER.get(feature, {}).get(row, [None] * len(METHODS))
            vals = [f"{_fmt(cells.get(m))} ({p})" if p is not None else _fmt(cells.get(m))
                    for m, p in zip(METHODS, paper)]
            lines.append(f"| {row} | " + " | ".join(vals) + f" | {cells.get('frames', '-')} | "
                         f"{_fmt(ref.get(row))} |")
        lines += ["", ("Nearest training pose: a reference, not a method: the RMS left if every "
                  "frame took the best of the set's training poses (any action)."), ""]
    for feature, table in results.get("selection", {}).items():
        lines += [(f"### Model selection, {feature}: frames whose selected model is the true "
                  "action, all frames / away from transitions (15 frames either side) (%)"), "",
                  "| | " + " | ".join(METHODS) + " |", "|---" * (len(METHODS) + 1) + "|"]
        for row, cells in sorted(table.items()):
            lines.append(f"| {row} | " + " | ".join(_pct(cells.get(m)) for m in METHODS) + " |")
        lines.append("")
    targets = results.get("targets", [])
    if targets:
        lines += ["## Targets (volume descriptors, T2)", ""]
        for t in targets:
            lines.append(
                f"- {t['row']}: M5 {t['M5_mm']:.1f} mm, M3 {t['M3_mm']:.1f} mm. M5 lowest of "
                f"the five: {'yes' if t['M5_lowest'] else 'no (lowest: ' + t['lowest'] + ')'}; "
                f"M5 {t['M5_below_M3_pct']:.0f}% below M3 (target >= 25%: "
                f"{'met' if t['M5_at_least_25pct_below_M3'] else 'missed'}); at or below the "
                f"paper's {t['paper_M5_mm']:.0f} mm: "
                f"{'met' if t['M5_at_or_below_paper'] else 'missed by %.1f mm' % (t['M5_mm'] - t['paper_M5_mm'])}.")
        lines.append("")
    if results.get("limits"):
        lines += ["## What limits the results", ""] + [f"- {x}" for x in results["limits"]] + [""]
    for n, s in sorted(results.get("sets", {}).items()):
        lines += [f"## Set {n}: {s['title']} ({', '.join(s['actions'])})", ""]
        lines += [f"- {x}" for x in s.get("notes", [])]
        lines.append("- Training: " + "; ".join(f"{a}: {', '.join(c)}"
                                                for a, c in s.get("training", {}).items()))
        for name, q in s.get("sequences", {}).items():
            lines.append(f"- {q['t']} `{name}` ({q['kind']}, {q['frames']} frames"
                         + (f", {len(q['transitions'])} transitions" if q.get('transitions') else "")
                         + f"): {' -> '.join(q['clips'])}" + (f". {q['note']}" if q.get('note') else ""))
        lines.append("")
    per = results.get("per_sequence", {})
    if per:
        refs = results.get("reference_per_sequence", {})
        lines += ["## Per sequence (RMS mm)", "", "| feature | set | sequence | frames | "
                  + " | ".join(METHODS) + " | nearest training pose |",
                  "|---" * (len(METHODS) + 5) + "|"]
        for feature, by_set in per.items():
            for n, seqs in sorted(by_set.items()):
                for name, cells in seqs.items():
                    frames = next((c.get("frames") for c in cells.values()), "-")
                    lines.append(f"| {feature} | {n} | {name} | {frames} | "
                                 + " | ".join(_fmt(cells.get(m, {}).get("rms_mm")) for m in METHODS)
                                 + f" | {_fmt(refs.get(n, {}).get(name))} |")
        lines.append("")
    fig = results.get("figure14")
    if fig:
        lines += ["## Figure 14", "",
                  (f"`figure14.png`: per-frame error of M1-M5 over Set {fig['set']} "
                  f"`{fig['sequence']}` ({fig['feature']}), transitions shaded; "
                  "`figure14.rrd`: its rerun recording (`rerun figure14.rrd`)."), ""]
    timing = meta.get("timing") if meta else None
    if timing:
        lines += ["## Time (s)", "", ", ".join(f"{k} {v:.0f}" for k, v in timing.items()), ""]
    return "\n".join(lines)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    return obj


def write_results(results: dict, out: Path) -> None:
    """tables.json and tables.md in ``out`` (each written to a temp file, then renamed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = _jsonable(results)
    for name, text in (("tables.json", json.dumps(data, indent=1)),
                       ("tables.md", format_markdown(data))):
        tmp = out / f".{name}.{os.getpid()}.tmp"
        tmp.write_text(text)
        tmp.replace(out / name)


def load_results(path: Path) -> dict:
    """tables.json back as the results dict."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not an experiment results file ({exc})") from exc


def plot_figure14(per_frame: dict[str, list[float]], transitions: list[tuple[int, int]],
                  labels: list[str], path: Path, title: str) -> None:
    """Per-frame error of the methods with the transition intervals shaded (Fig. 14)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.4), dpi=120)
    for a, b in transitions:
        ax.axvspan(a - 0.5, b - 0.5, color="0.85", lw=0, zorder=0)
    styles = {"M1": ("tab:gray", ":"), "M2": ("tab:olive", ":"), "M3": ("tab:blue", "--"),
              "M4": ("tab:orange", "--"), "M5": ("tab:red", "-")}
    for m, curve in per_frame.items():
        color, ls = styles.get(m, (None, "-"))
        ax.plot(np.arange(len(curve)), curve, ls, color=color, lw=1.8 if m == "M5" else 1.2,
                label=f"{m} (RMS {np.sqrt(np.mean(np.square(curve))):.0f} mm)")
    top = max(max(c) for c in per_frame.values()) if per_frame else 1.0
    start = 0
    for k in range(1, len(labels) + 1):
        if k == len(labels) or labels[k] != labels[start]:
            ax.text((start + k - 1) / 2, top * 1.04, labels[start].replace("_", " "),
                    ha="center", va="bottom", fontsize=9)
            start = k
    ax.set_ylim(0, top * 1.14)
    ax.set_xlim(-0.5, len(labels) - 0.5)
    ax.set_xlabel("frame (30 fps); grey: transitions")
    ax.set_ylabel("RMS joint error (mm)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=8, ncol=len(per_frame),
              frameon=False)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def _code_version() -> str:
    """The checkout's commit (read-only git), with "+changes" when .py files differ from it."""
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10, check=False).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--", "*.py"],
                               capture_output=True, text=True, timeout=30, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+changes" if dirty else "")


def machine_info() -> dict:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"node": platform.node(), "platform": platform.platform(), "cpu": cpu,
            "code": _code_version(),
            "cores": os.cpu_count(), "python": platform.python_version(),
            "load_start": round(os.getloadavg()[0], 2)}


def limits(settings: Settings, reference: dict | None = None) -> list[str]:
    """What limits the results, as far as the set-up goes (the tables' notes)."""
    reference = {k: v for k, v in (reference or {}).items() if v is not None and np.isfinite(v)}
    floor = []
    if reference:
        above = [k for k, v in sorted(reference.items())
                 if v > PAPER["volume"].get(k, [np.inf] * 5)[4]]
        floor = [("Even the nearest training pose, frame by frame, is "
                  + ", ".join(f"{k} {v:.0f} mm" for k, v in sorted(reference.items()))
                  + " RMS from the test poses (the tables' last column). Across CMU subjects the "
                  "gaits and the skeletons' joint rest frames differ (mean spine pitch +16 deg "
                  "in 35_01, -12 deg in 07_01); between two takes of one subject it is 14-18 mm. "
                  "A GPDM's mean poses interpolate its training poses, so this is close to a "
                  "floor for every method"
                  + (f"; it is above the paper's M5 in {', '.join(above)}." if above else "."))]
    return floor + [
        "The tracker, banks and GPDMs are used as they are (no tuning to these tables).",
        ("One training subject per action instead of the paper's one subject for all; test subjects "
        "of other body proportions (each rendered with its own skeleton's body)."),
        ("Most T2 transitions are crossfades of clips (slerp over 15 frames at matched phase), not "
        "real transitions; the only real ones (131_01) lie within one action."),
        ("Short clips: the jog/run clips are 1.1-1.4 s (32-44 frames), so a jog between two "
        "crossfades has only a few pure frames."),
        (f"Images at {settings.size[0]}x{settings.size[1]} instead of 1024x768; the studio is "
        "synthetic (clean backgrounds, soft shadows), so hulls are better than in a real studio."),
    ]


# --------------------------------------------------------------------------- the run
def _choose_sets(sets: list[int], quick: bool) -> list[int]:
    unknown = sorted(set(sets) - {1, 2, 3})
    if unknown:
        raise ValueError(f"unknown set(s) {unknown}: the experiment has sets 1, 2 and 3")
    if not sets:
        raise ValueError("no set to run")
    if quick:
        return [2] if 2 in sets else [sets[0]]
    return sorted(dict.fromkeys(sets), key=lambda n: (n != 2, n))  # Set 2 first (Figure 14)


def run_experiment(data: Path | None, out: Path, quick: bool, sets: list[int],
                   progress: bool = True) -> dict:
    """Run the experiment (module docstring) and write tables.md, tables.json, figure14.*.

    Parameters
    ----------
    data : the shared data folder; None: ../shared/data beside the repository
    out : output folder (captures, banks and tracks go in its subfolders)
    quick : the quick variant (module docstring)
    sets : which of the sets 1, 2, 3 to run

    Returns
    -------
    The results dict written to ``out/tables.json``.
    """
    import torch

    from hulltrack.tools.io.capture import Capture
    from hulltrack.tools.pipeline import ReconSettings, describe, evaluate, track, train

    t_start = time.perf_counter()
    data = Path(__file__).resolve().parents[2] / "shared" / "data" if data is None else Path(data)
    out = Path(out)
    chosen = _choose_sets(list(sets), quick)
    all_sets = define_sets(quick)
    missing = [p for p in set_files({n: all_sets[n] for n in chosen}, data) if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{data}: missing data file(s): {', '.join(map(str, missing))}")
    settings = Settings.quick() if quick else Settings()
    recon = ReconSettings()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the shared 2 cores: one thread each is faster (GPDMConfig note)
    timing = {"synthesize": 0.0, "reconstruct+describe": 0.0, "train": 0.0, "track": 0.0}
    src = MotionSource(data)
    results: dict = {
        "meta": {"date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                 "machine": machine_info(), "quick": bool(quick), "sets": chosen,
                 "settings": asdict(settings) | {"voxel_m": recon.voxel, "cameras": 8,
                                                 "placement": "treadmill"},
                 "timing": timing},
        "sets": {}, "tables": {}, "selection": {}, "per_sequence": {}, "targets": [],
        "reference": {}, "reference_per_sequence": {}, "limits": limits(settings),
        "paper": PAPER,
    }
    print(f"experiment: sets {chosen}{' (quick)' if quick else ''}, features "
          f"{list(settings.features)}, {settings.size[0]}x{settings.size[1]}, "
          f"{settings.particles} particles -> {out}")
    caps_dir = out / "captures"
    try:
        for n in chosen:
            s = all_sets[n]
            info = {"title": s.title, "actions": list(s.actions), "notes": list(s.notes),
                    "training": {a: [c.describe() for c in cs] for a, cs in s.train.items()},
                    "sequences": {}}
            results["sets"][str(n)] = info
            # ---- captures
            t0 = time.perf_counter()
            train_caps: dict[str, list[Path]] = {}
            for a, clips in s.train.items():
                train_caps[a] = [render(src.clip(c), caps_dir / c.key,
                                        {"clips": [asdict(c)], "offsets": [0]}, settings,
                                        progress) for c in clips]
            test_caps, seq_motion = {}, {}
            for q in s.sequences:
                motion, built = src.sequence(q, settings.transition_frames)
                name = q.clips[0].key if q.kind == "single" else q.name
                test_caps[q.name] = render(motion, caps_dir / name,
                                           {"clips": [asdict(c) for c in q.clips],
                                            "offsets": built["offsets"],
                                            "transition_frames": built["transition_frames"]},
                                           settings, progress)
                seq_motion[q.name] = motion
                info["sequences"][q.name] = {
                    "t": q.t, "kind": q.kind, "frames": len(motion), "note": q.note,
                    "clips": [c.describe() + (f" from +{o}" if o else "")
                              for c, o in zip(q.clips, built["offsets"])],
                    "transitions": built["windows"],
                    "transition_frames": built["transition_frames"],
                    "capture": str(test_caps[q.name])}
            timing["synthesize"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            every = [p for ps in train_caps.values() for p in ps] + list(test_caps.values())
            for p in dict.fromkeys(every):
                for feature in settings.features:
                    describe(Capture.open(p), recon, feature=feature, progress=progress)
            timing["reconstruct+describe"] += time.perf_counter() - t0
            train_poses = np.concatenate([Capture.open(p).motion().poses
                                          for ps in train_caps.values() for p in ps])
            ref = {q.name: nearest_pose_mm(train_poses, Capture.open(test_caps[q.name]).motion())
                   for q in s.sequences}
            results["reference_per_sequence"][str(n)] = {
                q: float(np.sqrt(np.mean(np.square(c)))) for q, c in ref.items()}
            for t in ("T1", "T2"):
                if s.of(t):
                    results["reference"][f"Set{n} {t}"] = combine(
                        [{"per_frame_mm": ref[q.name]} for q in s.of(t)])["rms_mm"]
            # ---- banks and tracks
            for feature in settings.features:
                banks = {}
                t0 = time.perf_counter()
                for kind in ("independent", "unified", "topological"):
                    bank_dir = out / "banks" / f"set{n}" / feature / kind
                    print(f"set {n} {feature}: training the {kind} bank")
                    train(train_caps, bank_dir, kind=kind, feature=feature, recon=recon,
                          iters=settings.iters, seed=settings.seed, progress=progress)
                    banks[kind] = bank_dir
                timing["train"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                evals: dict[str, dict[str, dict]] = {}
                for q in s.sequences:
                    evals[q.name] = {}
                    for m in METHODS:
                        tp = out / "tracks" / f"set{n}" / feature / q.name / f"{m}.npz"
                        track(test_caps[q.name], banks[METHOD_KIND[m]], method=m,
                              particles=settings.particles, seed=settings.seed, recon=recon,
                              out=tp, progress=progress)
                        evals[q.name][m] = evaluate(tp) | {"track": str(tp)}
                timing["track"] += time.perf_counter() - t0
                table = results["tables"].setdefault(feature, {})
                sel = results["selection"].setdefault(feature, {})
                for t in ("T1", "T2"):
                    seqs = [q.name for q in s.of(t)]
                    if not seqs:
                        continue
                    cells = {m: combine([evals[q][m] for q in seqs]) for m in METHODS}
                    table[f"Set{n} {t}"] = {m: c["rms_mm"] for m, c in cells.items()} | {
                        "frames": cells["M1"]["frames"]}
                    sel[f"Set{n} {t}"] = {m: [c["selection_accuracy"],
                                              c["selection_accuracy_away"]]
                                          for m, c in cells.items()}
                results["per_sequence"].setdefault(feature, {})[str(n)] = {
                    q: {m: {"rms_mm": e["rms_mm"], "frames": e["frames"],
                            "selection_accuracy": e["selection_accuracy"],
                            "per_action_rms_mm": e.get("per_action_rms_mm")}
                        for m, e in ev.items()} for q, ev in evals.items()}
                # ---- Figure 14: the first T2 crossfade of the first set run (Set 2), volume
                if "figure14" not in results and feature == settings.features[0]:
                    q = next((q for q in s.of("T2") if q.kind == "crossfade"), None)
                    if q is not None:
                        _figure14(results, n, q, feature, evals[q.name], seq_motion[q.name],
                                  info["sequences"][q.name]["transitions"], test_caps[q.name],
                                  banks, settings, recon, out, progress, track)
            results["targets"] = check_targets(results)
            results["limits"] = limits(settings, results["reference"])
            results["meta"]["seconds"] = time.perf_counter() - t_start
            write_results(results, out)  # after every set: a partial run leaves its tables
    finally:
        torch.set_num_threads(threads)
    results["meta"]["seconds"] = time.perf_counter() - t_start
    results["meta"]["machine"]["load_end"] = round(os.getloadavg()[0], 2)
    write_results(results, out)
    print()
    print(format_markdown(_jsonable(results)).split("## Set ")[0])
    print(f"wrote {out / 'tables.md'}, {out / 'tables.json'}"
          + (f", {out / 'figure14.png'}, {out / 'figure14.rrd'}" if "figure14" in results else "")
          + f" in {results['meta']['seconds']:.0f} s")
    return results


def _figure14(results, n, q, feature, evals, motion, windows, capture, banks, settings, recon,
              out, progress, track) -> None:
    """figure14.png from the tracks' per-frame errors, figure14.rrd from an M5 rerun."""
    curves = {m: evals[m]["per_frame_mm"] for m in METHODS}
    plot_figure14(curves, windows, motion.labels, out / "figure14.png",
                  f"Set {n} T2 {q.name} ({feature}): per-frame RMS joint error")
    others = [Path(evals[m]["track"]) for m in METHODS if m != "M5"]
    track(capture, banks["independent"], method="M5", particles=settings.particles,
          seed=settings.seed, recon=recon,
          out=out / "tracks" / f"set{n}" / feature / q.name / "M5_rrd.npz",
          rrd=out / "figure14.rrd", progress=progress, compare=others)
    results["figure14"] = {"set": n, "sequence": q.name, "feature": feature,
                           "transitions": windows, "labels": list(motion.labels),
                           "per_frame_mm": curves}
