"""The experiment's sets and settings, read from ``sets.toml`` into dataclasses (Sec. 6).

``sets.toml`` (beside this module) is the data: every set's training and test clips, the
crossfade rules, the quick variant's trimming and the run's settings; its comments explain
how the paper's sets were built from the shared data. This module only reads and checks it:
``load_spec`` validates every key, and an error is one line naming the file and the key
(``sets.toml: sequences.T1_x.clips[0].window: ...``).
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from hulltrack.motion.registry import FEATURE_TYPES, METHODS
from hulltrack.tools.io.errors import UserError
from hulltrack.tracker.config import TrackerConfig

__all__ = ["SPEC_FILE", "Clip", "Crossfade", "ExperimentSet", "ExperimentSpec",
           "ExperimentSpecError", "Loso", "QuickRules", "Sequence", "Settings", "Studio",
           "Targets", "define_sets", "load_spec", "set_files"]

SPEC_FILE = Path(__file__).with_name("sets.toml")
T_KINDS = ("T1", "T2")


class ExperimentSpecError(UserError):
    """An invalid experiment file; the message names the file and the key."""


# --------------------------------------------------------------------------- the data types
@dataclass(frozen=True)
class Clip:
    """A window [start, stop) (frames at the studio's fps) of a mocap file, as one action.

    source : path relative to the shared data folder; ``mat_clip`` names a clip of a .mat file
        (cmu35WalkJog.mat); ``skeleton``: the skeleton file of a .mat clip, or of an .amc
        without its own ASF (CMU subject 13 reads 35.asf, data README 2b)
    action : the clip's action; None: every frame keeps the data's own label (the subject-13
        label files), so one clip may hold several actions and their real transitions
    max_frames : at most this many frames of the window (the quick variant)
    """

    source: str
    action: str | None
    start: int = 0
    stop: int | None = None
    mat_clip: str | None = None
    max_frames: int | None = None
    skeleton: str | None = field(default=None, compare=False)

    @property
    def key(self) -> str:
        """The clip's name: its capture folder, and the seed of its rendering."""
        stem = self.mat_clip or Path(self.source).stem.replace("dataset-2_", "bandai_")
        stem = stem.replace("_normal_", "_")
        cap = "" if self.max_frames is None else f"_n{self.max_frames}"
        return f"{stem}_{self.start}-{'end' if self.stop is None else self.stop}{cap}"

    @property
    def cmu_subject(self) -> int | None:
        """The CMU subject who performed the clip (35 for cmu35WalkJog.mat, ``n`` for
        ``mocap/cmu/<nnn>/``); None for other data (Bandai Namco)."""
        if self.mat_clip is not None:
            head = self.mat_clip.split("_")[0]
            return int(head) if head.isdigit() else None
        parts = Path(self.source).parts
        if len(parts) > 2 and parts[:2] == ("mocap", "cmu") and parts[2].isdigit():
            return int(parts[2])
        return None

    @property
    def files(self) -> tuple[str, ...]:
        """The data files the clip reads (relative to the data folder)."""
        return (self.source,) + ((self.skeleton,) if self.skeleton else ())

    def spec(self) -> dict[str, Any]:
        """What identifies the clip's frames (the render cache's spec)."""
        return {"source": self.source, "action": self.action, "start": self.start,
                "stop": self.stop, "mat_clip": self.mat_clip, "max_frames": self.max_frames}

    def describe(self) -> str:
        src = (f"{Path(self.source).name}:{self.mat_clip}" if self.mat_clip
               else Path(self.source).name)
        cap = "" if self.max_frames is None else f" (first {self.max_frames})"
        stop = "end" if self.stop is None else self.stop
        return f"{self.action or 'labelled'} {src} [{self.start}, {stop}){cap}"

    def trimmed(self, n: int) -> Clip:
        """At most ``n`` frames (and never more than already allowed)."""
        return replace(self, max_frames=n if self.max_frames is None else min(n, self.max_frames))


@dataclass(frozen=True)
class Sequence:
    """A test sequence: one clip (T1, or T2 with real transitions) or clips crossfaded (T2)."""

    name: str
    t: str  # "T1" | "T2"
    clips: tuple[Clip, ...]
    note: str = ""
    transition_frames: int | None = None  # None: the run's
    quick_window: tuple[int, int] | None = None  # a real T2's window in the quick variant

    @property
    def kind(self) -> str:
        return "crossfade" if len(self.clips) > 1 else ("real" if self.t == "T2" else "single")

    @property
    def cmu_subjects(self) -> frozenset[int]:
        """The CMU subjects of its clips (the leave-one-subject-out protocol's test subject)."""
        return frozenset(c.cmu_subject for c in self.clips if c.cmu_subject is not None)


@dataclass(frozen=True)
class ExperimentSet:
    """One set: its actions, the training clips of each action, and its test sequences."""

    number: int
    title: str
    actions: tuple[str, ...]
    train: dict[str, tuple[Clip, ...]]
    sequences: tuple[Sequence, ...]
    notes: tuple[str, ...] = ()

    def of(self, t: str) -> list[Sequence]:
        return [s for s in self.sequences if s.t == t]

    @property
    def clips(self) -> list[Clip]:
        """Every clip the set reads: training, then test."""
        return ([c for cs in self.train.values() for c in cs]
                + [c for q in self.sequences for c in q.clips])


@dataclass(frozen=True)
class Settings:
    """The run's settings (full or quick)."""

    size: tuple[int, int] = (512, 384)
    particles: int = 500
    iters: int | None = None  # None: GPDMConfig's default (200)
    features: tuple[str, ...] = FEATURE_TYPES
    transition_frames: int = 15
    seed: int = 0
    track_seeds: int = 1  # every sequence is tracked with seeds seed .. seed + track_seeds - 1
    pose_weight: float = 0.0  # the banks' pose block (descriptors.normalize); 0: none
    # every filter's other TrackerConfig fields, as sorted (name, value) pairs; (): defaults
    tracker: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class QuickRules:
    """How ``--quick`` trims a set (``trim``); ``per_set``: a set's own values of the rules."""

    train_clips: int
    train_frames: int
    t1_frames: int  # 0: no T1 sequence
    t2_sequences: int
    t2_clips: int
    t2_frames: int
    suffix: str
    sets: tuple[int, ...] = ()  # the sets the quick variant runs (empty: the run's first)
    per_set: dict[int, dict[str, int]] = field(default_factory=dict)

    def for_set(self, n: int) -> QuickRules:
        """The rules of set ``n`` (its ``per_set`` values over the general ones)."""
        return replace(self, **self.per_set.get(n, {})) if n in self.per_set else self

    def trim(self, s: ExperimentSet) -> ExperimentSet:
        """The set with short windows: the first training clips of each action, the first T1
        sequence of each action, the first crossfaded T2 sequence(s), all trimmed, and each
        real T2 that names a ``quick_window``, cut to it."""
        r = self.for_set(s.number)
        train = {a: tuple(c.trimmed(r.train_frames) for c in clips[:r.train_clips])
                 for a, clips in s.train.items()}
        t1, seen = [], set()
        for seq in s.of("T1") if r.t1_frames else []:
            if seq.clips[0].action not in seen:
                seen.add(seq.clips[0].action)
                t1.append(replace(seq, name=seq.name + r.suffix,
                                  clips=tuple(c.trimmed(r.t1_frames) for c in seq.clips)))
        t2 = [replace(seq, name=seq.name + r.suffix,
                      clips=tuple(c.trimmed(r.t2_frames) for c in seq.clips[:r.t2_clips]))
              for seq in s.of("T2") if len(seq.clips) > 1][:r.t2_sequences]
        t2 += [replace(seq, name=seq.name + r.suffix, quick_window=None,
                       clips=(replace(seq.clips[0], start=seq.quick_window[0],
                                      stop=seq.quick_window[1]),))
               for seq in s.of("T2") if seq.kind == "real" and seq.quick_window is not None]
        return replace(s, train=train, sequences=tuple(t1 + t2))

    def trim_pool(self, clips: tuple[Clip, ...], n: int) -> tuple[Clip, ...]:
        """Training clips of several subjects (LOSO): the first ``train_clips`` of each
        subject, each trimmed like set ``n``'s training clips."""
        r = self.for_set(n)
        count: dict[int | None, int] = {}
        out = []
        for c in clips:
            count[c.cmu_subject] = count.get(c.cmu_subject, 0) + 1
            if count[c.cmu_subject] <= r.train_clips:
                out.append(c.trimmed(r.train_frames))
        return tuple(out)


@dataclass(frozen=True)
class Studio:
    """How a motion is rendered: frame rate, number of ring cameras, subject placement."""

    fps: float
    cameras: int
    placement: str


@dataclass(frozen=True)
class Crossfade:
    """How a T2 sequence's clips are cut before ``motion.crossfade`` joins them."""

    phase_search: int  # frames of the next clip searched for its phase offset
    min_pure: int  # frames of a crossfaded clip kept outside its windows


@dataclass(frozen=True)
class Loso:
    """The leave-one-subject-out protocol's data (``protocols.loso``).

    sets : the sets it runs on
    subjects : the CMU subjects it leaves out in turn (the test sequences of other subjects
        are not part of it)
    features : the feature types its banks are trained with
    train : per action, the training clips of other subjects, beside each set's own
    """

    sets: tuple[int, ...]
    subjects: tuple[int, ...]
    features: tuple[str, ...]
    train: dict[str, tuple[Clip, ...]]

    def pool(self, s: ExperimentSet) -> dict[str, tuple[Clip, ...]]:
        """Per action of ``s`` (in its order): its own training clips, then the protocol's
        (each clip once)."""
        return {a: tuple({c.key: c for c in s.train.get(a, ()) + self.train.get(a, ())}
                         .values()) for a in s.actions}


@dataclass(frozen=True)
class Targets:
    """Issue 11 section 7's targets, checked on every T2 row of ``feature`` (``report``).

    below_m3 : M5 <= below_m3 x M3 on the sets ``below_m3_sets``
    floor, model_floor : M5 <= floor x the nearest training pose, <= model_floor x the model
        floor
    selection : M5's selection away from transitions >= selection
    """

    feature: str = "volume"
    below_m3: float = 0.8
    below_m3_sets: tuple[int, ...] = (2, 3, 4)
    floor: float = 1.3
    model_floor: float = 1.15
    selection: float = 0.9


@dataclass(frozen=True)
class ExperimentSpec:
    """Everything ``sets.toml`` holds."""

    path: Path
    settings: Settings
    quick_settings: Settings
    quick: QuickRules
    first_set: int
    studio: Studio
    crossfade: Crossfade
    sets: dict[int, ExperimentSet]
    paper: dict[str, dict[str, list[float]]]
    loso: Loso | None = None
    targets: Targets = field(default_factory=Targets)

    def sets_for(self, quick: bool) -> dict[int, ExperimentSet]:
        return {n: self.quick.trim(s) for n, s in self.sets.items()} if quick else dict(self.sets)

    def loso_for(self, quick: bool) -> Loso | None:
        """The LOSO protocol's data; ``quick``: its clips trimmed as each set's (the quick
        sets' trimmed sequences then decide which subjects are left out)."""
        if self.loso is None or not quick:
            return self.loso
        first = self.loso.sets[0]
        return replace(self.loso, train={a: self.quick.trim_pool(cs, first)
                                         for a, cs in self.loso.train.items()})

    def settings_for(self, quick: bool) -> Settings:
        return self.quick_settings if quick else self.settings

    def choose_sets(self, sets: list[int] | None, quick: bool) -> list[int]:
        """The sets to run, in run order: ``first_set`` first (Figure 14 comes from the first
        set run), then ascending; ``sets`` None: every set. ``quick``: the quick sets
        (``quick.sets``) among those asked for, else the first asked for."""
        sets = sorted(self.sets) if sets is None else list(sets)
        unknown = sorted(set(sets) - set(self.sets))
        if unknown:
            have = ", ".join(map(str, sorted(self.sets)))
            raise UserError(f"unknown set(s) {unknown}: the experiment has sets {have}")
        if not sets:
            raise UserError("no set to run")
        order = sorted(dict.fromkeys(sets), key=lambda n: (n != self.first_set, n))
        if quick:
            want = self.quick.sets or (self.first_set,)
            return [n for n in order if n in want] or [sets[0]]
        return order


def define_sets(quick: bool = False) -> dict[int, ExperimentSet]:
    """The sets of ``sets.toml``; ``quick`` trims them (``QuickRules.trim``)."""
    return load_spec().sets_for(quick)


def set_files(sets: dict[int, ExperimentSet], data: Path) -> list[Path]:
    """Every data file the sets read (each listed once)."""
    files = [f for s in sets.values() for c in s.clips for f in c.files]
    return [Path(data) / f for f in dict.fromkeys(files)]


# --------------------------------------------------------------------------- reading
class _Reader:
    """Typed access to the parsed TOML; every failure names the file and the dotted key."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, msg: str) -> ExperimentSpecError:
        return ExperimentSpecError(f"{self.path}: {key}: {msg}")

    def table(self, obj: Any, key: str, allowed: tuple[str, ...] | None = None,
              required: tuple[str, ...] = ()) -> dict:
        if not isinstance(obj, dict):
            raise self.fail(key, f"expected a table, got {type(obj).__name__}")
        if allowed is not None:
            extra = [k for k in obj if k not in allowed]
            if extra:
                raise self.fail(f"{key}.{extra[0]}" if key else extra[0],
                                f"unknown key (allowed: {', '.join(allowed)})")
        for k in required:
            if k not in obj:
                raise self.fail(f"{key}.{k}" if key else k, "missing")
        return obj

    def string(self, obj: Any, key: str) -> str:
        if not isinstance(obj, str) or not obj:
            raise self.fail(key, f"expected a non-empty string, got {obj!r}")
        return obj

    def integer(self, obj: Any, key: str, minimum: int = 0) -> int:
        if isinstance(obj, bool) or not isinstance(obj, int) or obj < minimum:
            raise self.fail(key, f"expected an integer >= {minimum}, got {obj!r}")
        return obj

    def number(self, obj: Any, key: str, zero: bool = False) -> float:
        """A number > 0 (>= 0 with ``zero``)."""
        if (isinstance(obj, bool) or not isinstance(obj, (int, float))
                or not (obj >= 0 if zero else obj > 0)):
            raise self.fail(key, f"expected a {'non-negative' if zero else 'positive'} number, "
                                 f"got {obj!r}")
        return float(obj)

    def array(self, obj: Any, key: str, n: int | None = None) -> list:
        if not isinstance(obj, list) or (n is not None and len(obj) != n):
            want = "an array" if n is None else f"an array of {n}"
            raise self.fail(key, f"expected {want}, got {obj!r}")
        return obj

    def strings(self, obj: Any, key: str) -> tuple[str, ...]:
        return tuple(self.string(v, f"{key}[{i}]") for i, v in enumerate(self.array(obj, key)))


_SETTINGS = ("size", "particles", "iters", "features", "transition_frames", "seed", "track_seeds",
             "pose_weight", "tracker")
# TrackerConfig fields a spec may not set: the particles are ``particles``; the experiment's
# subjects face the training captures' way
_TRACKER_OWN = ("n_particles", "heading")
_QUICK = ("train_clips", "train_frames", "t1_frames", "t2_sequences", "t2_clips", "t2_frames",
          "suffix")
_QUICK_EXTRA = ("settings", "sets", "set")
_CLIP = ("source", "action", "labels", "window", "mat_clip")
_SEQUENCE = ("t", "clips", "note", "transition_frames", "quick_window")
_SET = ("title", "actions", "notes", "train", "sequences")
_LOSO = ("sets", "subjects", "features", "train")
_TARGETS = ("feature", "below_m3", "below_m3_sets", "floor", "model_floor", "selection")
_TOP = ("settings", "quick", "run", "studio", "crossfade", "skeletons", "clip_groups",
        "sequences", "sets", "loso", "targets", "paper")


def _features(r: _Reader, obj: Any, key: str) -> tuple[str, ...]:
    features = r.strings(obj, key)
    for i, f in enumerate(features):
        if f not in FEATURE_TYPES:
            raise r.fail(f"{key}[{i}]", f"unknown feature {f!r} (known: {', '.join(FEATURE_TYPES)})")
    return features


def _settings(r: _Reader, t: dict, key: str) -> Settings:
    r.table(t, key, _SETTINGS, required=("size", "particles", "transition_frames", "seed"))
    size = r.array(t["size"], f"{key}.size", 2)
    features = _features(r, t["features"], f"{key}.features") if "features" in t else FEATURE_TYPES
    return Settings(
        size=(r.integer(size[0], f"{key}.size[0]", 1), r.integer(size[1], f"{key}.size[1]", 1)),
        particles=r.integer(t["particles"], f"{key}.particles", 1),
        iters=r.integer(t["iters"], f"{key}.iters", 1) if "iters" in t else None,
        features=features,
        transition_frames=r.integer(t["transition_frames"], f"{key}.transition_frames", 1),
        seed=r.integer(t["seed"], f"{key}.seed"),
        track_seeds=(r.integer(t["track_seeds"], f"{key}.track_seeds", 1) if "track_seeds" in t
                     else 1),
        pose_weight=(r.number(t["pose_weight"], f"{key}.pose_weight", zero=True)
                     if "pose_weight" in t else 0.0),
        tracker=_tracker(r, t["tracker"], f"{key}.tracker") if "tracker" in t else ())


def _tracker(r: _Reader, obj: Any, key: str) -> tuple[tuple[str, Any], ...]:
    """The ``tracker`` setting: ``TrackerConfig`` fields other than its defaults, checked by
    building the config (an unknown field or a bad value names the key)."""
    t = r.table(obj, key, tuple(f.name for f in fields(TrackerConfig)
                                if f.name not in _TRACKER_OWN))
    for k, v in t.items():
        if isinstance(v, (dict, list)):
            raise r.fail(f"{key}.{k}", f"expected a number or a string, got {type(v).__name__}")
    try:
        TrackerConfig(**t)
    except (TypeError, ValueError) as exc:
        raise r.fail(key, str(exc)) from None
    return tuple(sorted(t.items()))


def _window(r: _Reader, obj: Any, key: str) -> tuple[int, int]:
    w = r.array(obj, key, 2)
    start, stop = r.integer(w[0], f"{key}[0]"), r.integer(w[1], f"{key}[1]")
    if stop <= start:
        raise r.fail(key, f"empty window [{start}, {stop})")
    return start, stop


def _clip(r: _Reader, t: Any, key: str, skeletons: dict[str, str]) -> Clip:
    r.table(t, key, _CLIP, required=("source",))
    source = r.string(t["source"], f"{key}.source")
    start, stop = _window(r, t["window"], f"{key}.window") if "window" in t else (0, None)
    mat_clip = r.string(t["mat_clip"], f"{key}.mat_clip") if "mat_clip" in t else None
    if mat_clip is not None and source not in skeletons:
        raise r.fail(f"{key}.source", f"{source!r} has a mat_clip but no entry in skeletons")
    if ("action" in t) == ("labels" in t):
        raise r.fail(f"{key}.action", 'give either action or labels = "data"')
    if "labels" in t and t["labels"] != "data":
        raise r.fail(f"{key}.labels", f'expected "data" (the file\'s own per-frame labels), '
                     f"got {t['labels']!r}")
    action = r.string(t["action"], f"{key}.action") if "action" in t else None
    return Clip(source, action, start, stop, mat_clip, skeleton=skeletons.get(source))


def _clips(r: _Reader, obj: Any, key: str, skeletons: dict[str, str],
           labelled: bool = False) -> tuple[Clip, ...]:
    """Clips; ``labelled``: a clip may keep the data's labels (a real T2's one clip)."""
    clips = tuple(_clip(r, c, f"{key}[{i}]", skeletons)
                  for i, c in enumerate(r.array(obj, key)))
    if not clips:
        raise r.fail(key, "no clips")
    for i, c in enumerate(clips):
        if c.action is None and not (labelled and len(clips) == 1):
            raise r.fail(f"{key}[{i}].labels", 'only the one clip of a real-transition T2 '
                         'sequence keeps the data\'s labels; give its action')
    return clips


def _sequence(r: _Reader, name: str, t: Any, skeletons: dict[str, str]) -> Sequence:
    key = f"sequences.{name}"
    r.table(t, key, _SEQUENCE, required=("t", "clips"))
    kind = t["t"]
    if kind not in T_KINDS:
        raise r.fail(f"{key}.t", f"expected one of {', '.join(T_KINDS)}, got {kind!r}")
    clips = _clips(r, t["clips"], f"{key}.clips", skeletons, labelled=kind == "T2")
    if kind == "T1" and len(clips) != 1:
        raise r.fail(f"{key}.clips", f"a T1 sequence is one clip, got {len(clips)}")
    tf = (r.integer(t["transition_frames"], f"{key}.transition_frames", 1)
          if "transition_frames" in t else None)
    note = r.string(t["note"], f"{key}.note") if "note" in t else ""
    quick = None
    if "quick_window" in t:
        k = f"{key}.quick_window"
        quick = _window(r, t["quick_window"], k)
        c = clips[0]
        if kind != "T2" or len(clips) != 1:
            raise r.fail(k, "only a real-transition T2 sequence (one clip) has a quick window")
        if quick[0] < c.start or (c.stop is not None and quick[1] > c.stop):
            raise r.fail(k, f"{list(quick)} is outside the clip's window "
                         f"[{c.start}, {'end' if c.stop is None else c.stop})")
    return Sequence(name, kind, clips, note, tf, quick)


def _set(r: _Reader, n: str, t: Any, groups: dict[str, tuple[Clip, ...]],
         sequences: dict[str, Sequence], skeletons: dict[str, str]) -> ExperimentSet:
    key = f"sets.{n}"
    if not n.isdigit():
        raise r.fail(key, "a set is named by its number")
    r.table(t, key, _SET, required=("title", "actions", "train", "sequences"))
    actions = r.strings(t["actions"], f"{key}.actions")
    train: dict[str, tuple[Clip, ...]] = {}
    for a, v in r.table(t["train"], f"{key}.train").items():
        k = f"{key}.train.{a}"
        if a not in actions:
            raise r.fail(k, f"not one of the set's actions ({', '.join(actions)})")
        train[a] = _train_clips(r, v, k, groups, skeletons)
        wrong = [c.action for c in train[a] if c.action != a]
        if wrong:
            raise r.fail(k, f"clip of action {wrong[0]!r} trains {a!r}")
    missing = [a for a in actions if a not in train]
    if missing:
        raise r.fail(f"{key}.train.{missing[0]}", "missing: every action needs training clips")
    seqs = []
    for i, name in enumerate(r.strings(t["sequences"], f"{key}.sequences")):
        if name not in sequences:
            raise r.fail(f"{key}.sequences[{i}]", f"unknown sequence {name!r}")
        q = sequences[name]
        other = [c.action for c in q.clips if c.action is not None and c.action not in actions]
        if other:
            raise r.fail(f"{key}.sequences[{i}]",
                         f"{name} has action {other[0]!r}, not one of the set's")
        seqs.append(q)
    if len({q.name for q in seqs}) != len(seqs):
        raise r.fail(f"{key}.sequences", "a sequence is listed twice")
    return ExperimentSet(int(n), r.string(t["title"], f"{key}.title"), actions, train,
                         tuple(seqs), r.strings(t.get("notes", []), f"{key}.notes"))


def _paper(r: _Reader, t: Any) -> dict[str, dict[str, list[float]]]:
    out: dict[str, dict[str, list[float]]] = {}
    for feature, rows in r.table(t, "paper", FEATURE_TYPES).items():
        out[feature] = {}
        for row, vals in r.table(rows, f"paper.{feature}").items():
            k = f"paper.{feature}.{row}"
            vals = r.array(vals, k, len(METHODS))
            for i, v in enumerate(vals):
                r.number(v, f"{k}[{i}]")
            out[feature][row] = list(vals)
    return out


def _train_clips(r: _Reader, v: Any, key: str, groups: dict[str, tuple[Clip, ...]],
                 skeletons: dict[str, str]) -> tuple[Clip, ...]:
    """An action's training clips: a list of clips, or the name of a clip group."""
    if isinstance(v, str):
        if v not in groups:
            raise r.fail(key, f"unknown clip group {v!r}")
        return groups[v]
    return _clips(r, v, key, skeletons)


def _loso(r: _Reader, t: Any, groups: dict[str, tuple[Clip, ...]], skeletons: dict[str, str],
          sets: dict[int, ExperimentSet]) -> Loso:
    r.table(t, "loso", _LOSO, required=_LOSO)
    on = tuple(r.integer(v, f"loso.sets[{i}]", 1) for i, v in enumerate(r.array(t["sets"],
                                                                                 "loso.sets")))
    for i, n in enumerate(on):
        if n not in sets:
            raise r.fail(f"loso.sets[{i}]", f"no set {n}")
    subjects = tuple(r.integer(v, f"loso.subjects[{i}]", 1)
                     for i, v in enumerate(r.array(t["subjects"], "loso.subjects")))
    actions = {a for n in on for a in sets[n].actions}
    # a LOSO training clip reads no file that any set tests on (whole files, not windows)
    tested = {c.source: q.name for s in sets.values() for q in s.sequences for c in q.clips}
    train = {}
    for a, v in r.table(t["train"], "loso.train").items():
        k = f"loso.train.{a}"
        if a not in actions:
            raise r.fail(k, f"not an action of the sets {list(on)}")
        train[a] = _train_clips(r, v, k, groups, skeletons)
        for i, c in enumerate(train[a]):
            if c.action != a:
                raise r.fail(f"{k}[{i}]", f"clip of action {c.action!r} trains {a!r}")
            if c.cmu_subject not in subjects:
                raise r.fail(f"{k}[{i}]", f"subject {c.cmu_subject} is not one of "
                             f"loso.subjects {list(subjects)}")
            if c.source in tested:
                raise r.fail(f"{k}[{i}]", f"{c.source} is a test file ({tested[c.source]})")
    return Loso(on, subjects, _features(r, t["features"], "loso.features"), train)


def _targets(r: _Reader, t: Any) -> Targets:
    r.table(t, "targets", _TARGETS, required=_TARGETS)
    feature = r.string(t["feature"], "targets.feature")
    if feature not in FEATURE_TYPES:
        raise r.fail("targets.feature", f"unknown feature {feature!r}")
    ratios = {k: r.number(t[k], f"targets.{k}")
              for k in ("below_m3", "floor", "model_floor", "selection")}
    if ratios["selection"] > 1:
        raise r.fail("targets.selection", f"a fraction of frames, got {ratios['selection']}")
    below = tuple(r.integer(v, f"targets.below_m3_sets[{i}]", 1)
                  for i, v in enumerate(r.array(t["below_m3_sets"], "targets.below_m3_sets")))
    return Targets(feature=feature, below_m3_sets=below, **ratios)


def _quick(r: _Reader, t: Any, sets: dict[int, ExperimentSet]) -> QuickRules:
    r.table(t, "quick", _QUICK + _QUICK_EXTRA, required=_QUICK)
    ints = _QUICK[:-1]

    def rule(obj: Any, key: str) -> int:
        return r.integer(obj, key, 0 if key.endswith("t1_frames") else 1)

    per_set = {}
    for n, over in r.table(t.get("set", {}), "quick.set").items():
        k = f"quick.set.{n}"
        if not n.isdigit() or int(n) not in sets:
            raise r.fail(k, "not a set of the experiment")
        per_set[int(n)] = {x: rule(v, f"{k}.{x}") for x, v in r.table(over, k, ints).items()}
    run = tuple(r.integer(v, f"quick.sets[{i}]", 1)
                for i, v in enumerate(r.array(t.get("sets", []), "quick.sets")))
    for i, n in enumerate(run):
        if n not in sets:
            raise r.fail(f"quick.sets[{i}]", f"no set {n}")
    return QuickRules(**{k: rule(t[k], f"quick.{k}") for k in ints},
                      suffix=r.string(t["suffix"], "quick.suffix"), sets=run, per_set=per_set)


def parse_spec(text: str, path: Path) -> ExperimentSpec:
    """The experiment spec from the text of a ``sets.toml`` (``path``: for the messages)."""
    r = _Reader(Path(path))
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentSpecError(f"{path}: not valid TOML: {exc}") from exc
    r.table(doc, "", _TOP, required=("settings", "quick", "run", "studio", "crossfade", "sets"))
    settings = _settings(r, doc["settings"], "settings")
    quick_t = r.table(doc["quick"], "quick")
    quick_over = r.table(quick_t.get("settings", {}), "quick.settings", _SETTINGS)
    quick_settings = _settings(r, doc["settings"] | quick_over, "quick.settings")
    studio_t = r.table(doc["studio"], "studio", ("fps", "cameras", "placement"),
                       required=("fps", "cameras", "placement"))
    studio = Studio(r.number(studio_t["fps"], "studio.fps"),
                    r.integer(studio_t["cameras"], "studio.cameras", 1),
                    r.string(studio_t["placement"], "studio.placement"))
    cf_t = r.table(doc["crossfade"], "crossfade", ("phase_search", "min_pure"),
                   required=("phase_search", "min_pure"))
    crossfade = Crossfade(r.integer(cf_t["phase_search"], "crossfade.phase_search", 1),
                          r.integer(cf_t["min_pure"], "crossfade.min_pure"))
    skeletons = {k: r.string(v, f"skeletons.{k}")
                 for k, v in r.table(doc.get("skeletons", {}), "skeletons").items()}
    groups = {g: _clips(r, v, f"clip_groups.{g}", skeletons)
              for g, v in r.table(doc.get("clip_groups", {}), "clip_groups").items()}
    sequences = {name: _sequence(r, name, t, skeletons)
                 for name, t in r.table(doc.get("sequences", {}), "sequences").items()}
    sets = {int(n): _set(r, n, t, groups, sequences, skeletons)
            for n, t in r.table(doc["sets"], "sets").items()}
    if not sets:
        raise r.fail("sets", "no set")
    quick = _quick(r, quick_t, sets)
    run_t = r.table(doc["run"], "run", ("first",), required=("first",))
    first = r.integer(run_t["first"], "run.first", 1)
    if first not in sets:
        raise r.fail("run.first", f"no set {first}")
    loso = _loso(r, doc["loso"], groups, skeletons, sets) if "loso" in doc else None
    targets = _targets(r, doc["targets"]) if "targets" in doc else Targets()
    return ExperimentSpec(Path(path), settings, quick_settings, quick, first, studio, crossfade,
                          sets, _paper(r, doc.get("paper", {})), loso, targets)


@functools.cache
def _load(path: Path) -> ExperimentSpec:
    return parse_spec(path.read_text(encoding="utf-8"), path)


def load_spec(path: str | Path | None = None) -> ExperimentSpec:
    """The experiment spec of ``path`` (None: the ``sets.toml`` beside this module).

    Raises
    ------
    ExperimentSpecError
        One line naming the file and the key, for any invalid content.
    """
    return _load(Path(SPEC_FILE if path is None else path).resolve())
