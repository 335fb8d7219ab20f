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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hulltrack.motion.registry import FEATURE_TYPES, METHODS

__all__ = ["SPEC_FILE", "Clip", "Crossfade", "ExperimentSet", "ExperimentSpec",
           "ExperimentSpecError", "QuickRules", "Sequence", "Settings", "Studio", "define_sets",
           "load_spec", "set_files"]

SPEC_FILE = Path(__file__).with_name("sets.toml")
T_KINDS = ("T1", "T2")


class ExperimentSpecError(ValueError):
    """An invalid experiment file; the message names the file and the key."""


# --------------------------------------------------------------------------- the data types
@dataclass(frozen=True)
class Clip:
    """A window [start, stop) (frames at the studio's fps) of a mocap file, as one action.

    source : path relative to the shared data folder; ``mat_clip`` names a clip of a .mat file
        (cmu35WalkJog.mat), whose skeleton file is ``skeleton``
    max_frames : at most this many frames of the window (the quick variant)
    """

    source: str
    action: str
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
        return f"{self.action} {src} [{self.start}, {stop}){cap}"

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

    @property
    def kind(self) -> str:
        return "crossfade" if len(self.clips) > 1 else ("real" if self.t == "T2" else "single")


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


@dataclass(frozen=True)
class QuickRules:
    """How ``--quick`` trims a set (``trim``)."""

    train_clips: int
    train_frames: int
    t1_frames: int
    t2_sequences: int
    t2_clips: int
    t2_frames: int
    suffix: str

    def trim(self, s: ExperimentSet) -> ExperimentSet:
        """The set with short windows: the first training clips of each action, the first T1
        sequence of each action, and the first crossfaded T2 sequence(s), all trimmed."""
        train = {a: tuple(c.trimmed(self.train_frames) for c in clips[:self.train_clips])
                 for a, clips in s.train.items()}
        t1, seen = [], set()
        for seq in s.of("T1"):
            if seq.clips[0].action not in seen:
                seen.add(seq.clips[0].action)
                t1.append(replace(seq, name=seq.name + self.suffix,
                                  clips=tuple(c.trimmed(self.t1_frames) for c in seq.clips)))
        t2 = [replace(seq, name=seq.name + self.suffix,
                      clips=tuple(c.trimmed(self.t2_frames) for c in seq.clips[:self.t2_clips]))
              for seq in s.of("T2") if len(seq.clips) > 1][:self.t2_sequences]
        return replace(s, train=train, sequences=tuple(t1 + t2))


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

    def sets_for(self, quick: bool) -> dict[int, ExperimentSet]:
        return {n: self.quick.trim(s) for n, s in self.sets.items()} if quick else dict(self.sets)

    def settings_for(self, quick: bool) -> Settings:
        return self.quick_settings if quick else self.settings

    def choose_sets(self, sets: list[int], quick: bool) -> list[int]:
        """The sets to run, in run order: ``first_set`` first (Figure 14 comes from the first
        set run), then ascending; ``quick``: one set, ``first_set`` if asked for, else the
        first asked for."""
        unknown = sorted(set(sets) - set(self.sets))
        if unknown:
            have = ", ".join(map(str, sorted(self.sets)))
            raise ValueError(f"unknown set(s) {unknown}: the experiment has sets {have}")
        if not sets:
            raise ValueError("no set to run")
        if quick:
            return [self.first_set] if self.first_set in sets else [sets[0]]
        return sorted(dict.fromkeys(sets), key=lambda n: (n != self.first_set, n))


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

    def number(self, obj: Any, key: str) -> float:
        if isinstance(obj, bool) or not isinstance(obj, (int, float)) or not obj > 0:
            raise self.fail(key, f"expected a positive number, got {obj!r}")
        return float(obj)

    def array(self, obj: Any, key: str, n: int | None = None) -> list:
        if not isinstance(obj, list) or (n is not None and len(obj) != n):
            want = "an array" if n is None else f"an array of {n}"
            raise self.fail(key, f"expected {want}, got {obj!r}")
        return obj

    def strings(self, obj: Any, key: str) -> tuple[str, ...]:
        return tuple(self.string(v, f"{key}[{i}]") for i, v in enumerate(self.array(obj, key)))


_SETTINGS = ("size", "particles", "iters", "features", "transition_frames", "seed")
_QUICK = ("train_clips", "train_frames", "t1_frames", "t2_sequences", "t2_clips", "t2_frames",
          "suffix")
_CLIP = ("source", "action", "window", "mat_clip")
_SEQUENCE = ("t", "clips", "note", "transition_frames")
_SET = ("title", "actions", "notes", "train", "sequences")
_TOP = ("settings", "quick", "run", "studio", "crossfade", "mat_skeletons", "clip_groups",
        "sequences", "sets", "paper")


def _settings(r: _Reader, t: dict, key: str) -> Settings:
    r.table(t, key, _SETTINGS, required=("size", "particles", "transition_frames", "seed"))
    size = r.array(t["size"], f"{key}.size", 2)
    features = (r.strings(t["features"], f"{key}.features") if "features" in t
                else FEATURE_TYPES)
    for i, f in enumerate(features):
        if f not in FEATURE_TYPES:
            raise r.fail(f"{key}.features[{i}]",
                         f"unknown feature {f!r} (known: {', '.join(FEATURE_TYPES)})")
    return Settings(
        size=(r.integer(size[0], f"{key}.size[0]", 1), r.integer(size[1], f"{key}.size[1]", 1)),
        particles=r.integer(t["particles"], f"{key}.particles", 1),
        iters=r.integer(t["iters"], f"{key}.iters", 1) if "iters" in t else None,
        features=features,
        transition_frames=r.integer(t["transition_frames"], f"{key}.transition_frames", 1),
        seed=r.integer(t["seed"], f"{key}.seed"))


def _clip(r: _Reader, t: Any, key: str, skeletons: dict[str, str]) -> Clip:
    r.table(t, key, _CLIP, required=("source", "action"))
    source = r.string(t["source"], f"{key}.source")
    start, stop = 0, None
    if "window" in t:
        w = r.array(t["window"], f"{key}.window", 2)
        start = r.integer(w[0], f"{key}.window[0]")
        stop = r.integer(w[1], f"{key}.window[1]")
        if stop <= start:
            raise r.fail(f"{key}.window", f"empty window [{start}, {stop})")
    mat_clip = r.string(t["mat_clip"], f"{key}.mat_clip") if "mat_clip" in t else None
    if mat_clip is not None and source not in skeletons:
        raise r.fail(f"{key}.source", f"{source!r} has a mat_clip but no entry in mat_skeletons")
    return Clip(source, r.string(t["action"], f"{key}.action"), start, stop, mat_clip,
                skeleton=skeletons.get(source) if mat_clip is not None else None)


def _clips(r: _Reader, obj: Any, key: str, skeletons: dict[str, str]) -> tuple[Clip, ...]:
    clips = tuple(_clip(r, c, f"{key}[{i}]", skeletons)
                  for i, c in enumerate(r.array(obj, key)))
    if not clips:
        raise r.fail(key, "no clips")
    return clips


def _sequence(r: _Reader, name: str, t: Any, skeletons: dict[str, str]) -> Sequence:
    key = f"sequences.{name}"
    r.table(t, key, _SEQUENCE, required=("t", "clips"))
    kind = t["t"]
    if kind not in T_KINDS:
        raise r.fail(f"{key}.t", f"expected one of {', '.join(T_KINDS)}, got {kind!r}")
    clips = _clips(r, t["clips"], f"{key}.clips", skeletons)
    if kind == "T1" and len(clips) != 1:
        raise r.fail(f"{key}.clips", f"a T1 sequence is one clip, got {len(clips)}")
    tf = (r.integer(t["transition_frames"], f"{key}.transition_frames", 1)
          if "transition_frames" in t else None)
    note = r.string(t["note"], f"{key}.note") if "note" in t else ""
    return Sequence(name, kind, clips, note, tf)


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
        if isinstance(v, str):
            if v not in groups:
                raise r.fail(k, f"unknown clip group {v!r}")
            train[a] = groups[v]
        else:
            train[a] = _clips(r, v, k, skeletons)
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
        other = [c.action for c in q.clips if c.action not in actions]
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


def parse_spec(text: str, path: Path) -> ExperimentSpec:
    """The experiment spec from the text of a ``sets.toml`` (``path``: for the messages)."""
    r = _Reader(Path(path))
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentSpecError(f"{path}: not valid TOML: {exc}") from exc
    r.table(doc, "", _TOP, required=("settings", "quick", "run", "studio", "crossfade", "sets"))
    settings = _settings(r, doc["settings"], "settings")
    quick_t = r.table(doc["quick"], "quick", _QUICK + ("settings",), required=_QUICK)
    quick = QuickRules(**{k: r.integer(quick_t[k], f"quick.{k}", 1) for k in _QUICK[:-1]},
                       suffix=r.string(quick_t["suffix"], "quick.suffix"))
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
    skeletons = {k: r.string(v, f"mat_skeletons.{k}")
                 for k, v in r.table(doc.get("mat_skeletons", {}), "mat_skeletons").items()}
    groups = {g: _clips(r, v, f"clip_groups.{g}", skeletons)
              for g, v in r.table(doc.get("clip_groups", {}), "clip_groups").items()}
    sequences = {name: _sequence(r, name, t, skeletons)
                 for name, t in r.table(doc.get("sequences", {}), "sequences").items()}
    sets = {int(n): _set(r, n, t, groups, sequences, skeletons)
            for n, t in r.table(doc["sets"], "sets").items()}
    if not sets:
        raise r.fail("sets", "no set")
    run_t = r.table(doc["run"], "run", ("first",), required=("first",))
    first = r.integer(run_t["first"], "run.first", 1)
    if first not in sets:
        raise r.fail("run.first", f"no set {first}")
    return ExperimentSpec(Path(path), settings, quick_settings, quick, first, studio, crossfade,
                          sets, _paper(r, doc.get("paper", {})))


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
