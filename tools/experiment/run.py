"""Running the experiment: per set, captures -> features -> banks -> tracks -> records (Sec. 6).

For each set (``sets.toml``) every training clip and test sequence is rendered by the
synthetic studio (``render``), reconstructed and described with every feature type; a
protocol (``protocols``) decides which training clips serve each test sequence, and per group
of sequences with the same training, and per feature type, the three banks are trained
(independent for M3-M5, unified for M1, topological for M2) and every sequence is tracked by
M1-M5 and evaluated. Each estimate becomes a ``Record``; ``report.build_results`` turns the
records into the tables, written after every set so that a partial run leaves its tables.

The pipeline's stages are called here and only here (``_describe``, ``_train``, ``_track``,
``_evaluate``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hulltrack.motion.registry import BANK_KINDS, METHOD_BANK_KIND, METHODS
from hulltrack.motion.threads import torch_threads
from hulltrack.tools.experiment.floors import nearest_pose_mm
from hulltrack.tools.experiment.plot import Figure14, plot_figure14
from hulltrack.tools.experiment.protocols import PROTOCOLS, Training, group_by_training
from hulltrack.tools.experiment.provenance import REPO, load_average, machine_info, now
from hulltrack.tools.experiment.records import NEAREST_POSE, Record, SequenceInfo
from hulltrack.tools.experiment.render import clip_spec, render, sequence_spec
from hulltrack.tools.experiment.report import build_results, format_markdown, write_results
from hulltrack.tools.experiment.sets import (
    ExperimentSet,
    ExperimentSpec,
    Sequence,
    Settings,
    load_spec,
    set_files,
)
from hulltrack.tools.experiment.sources import MotionSource
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tools.pipeline import ReconSettings, describe, evaluate, track, train

__all__ = ["DEFAULT_DATA", "run_experiment"]

DEFAULT_DATA = REPO.parent / "shared" / "data"
"""The shared data folder beside the repository (../shared/data)."""

TORCH_THREADS = 1
"""The shared 2 cores: one torch thread per process is faster (GPDMConfig's note)."""


@dataclass
class _Run:
    """What every step of one run needs; ``timing`` accumulates seconds per step."""

    spec: ExperimentSpec
    settings: Settings
    recon: ReconSettings
    source: MotionSource
    out: Path
    progress: bool
    protocol: str
    timing: dict[str, float] = field(default_factory=lambda: {
        "synthesize": 0.0, "reconstruct+describe": 0.0, "train": 0.0, "track": 0.0})

    @property
    def captures(self) -> Path:
        return self.out / "captures"

    def bank_dir(self, n: int, training: Training, feature: str, kind: str) -> Path:
        group = (training.name,) if training.name else ()
        return self.out.joinpath("banks", f"set{n}", *group, feature, kind)

    def track_path(self, n: int, feature: str, sequence: str, name: str) -> Path:
        return self.out / "tracks" / f"set{n}" / feature / sequence / f"{name}.npz"


# --------------------------------------------------------------------------- pipeline calls
def _describe(run: _Run, capture: Path, feature: str) -> None:
    describe(Capture.open(capture), run.recon, feature=feature, progress=run.progress)


def _train(run: _Run, captures: dict[str, list[Path]], out: Path, kind: str,
           feature: str) -> Path:
    train(captures, out, kind=kind, feature=feature, recon=run.recon, iters=run.settings.iters,
          seed=run.settings.seed, progress=run.progress)
    return out


def _track(run: _Run, capture: Path, bank: Path, method: str, out: Path,
           rrd: Path | None = None, compare: list[Path] = ()) -> Path:
    """Track and write the track to ``out`` (the pipeline returns the result; the
    experiment keeps the file, which evaluation and Figure 14 read)."""
    track(capture, bank, method=method, particles=run.settings.particles,
          seed=run.settings.seed, recon=run.recon, out=out, rrd=rrd,
          progress=run.progress, compare=compare)
    return out


def _evaluate(track_path: Path) -> dict:
    return evaluate(track_path) | {"track": str(track_path)}


# --------------------------------------------------------------------------- one set
def _render_set(run: _Run, s: ExperimentSet, groups: dict[Training, list[Sequence]]
                ) -> tuple[dict[Training, dict[str, list[Path]]], dict[str, Path],
                           list[SequenceInfo]]:
    """Every training clip's and test sequence's capture, and the sequences' infos."""
    train_caps: dict[Training, dict[str, list[Path]]] = {}
    for training in groups:
        train_caps[training] = {
            a: [render(run.source.clip(c), run.captures / c.key, clip_spec(c), run.settings,
                       run.spec.studio, run.progress) for c in clips]
            for a, clips in training.actions}
    test_caps, infos = {}, []
    for q in s.sequences:
        motion, built = run.source.sequence(q, run.settings.transition_frames)
        name = q.clips[0].key if q.kind == "single" else q.name
        test_caps[q.name] = render(motion, run.captures / name, sequence_spec(q.clips, built),
                                   run.settings, run.spec.studio, run.progress)
        infos.append(SequenceInfo(
            s.number, q.name, q.t, q.kind, len(motion), q.note,
            tuple(c.describe() + (f" from +{o}" if o else "")
                  for c, o in zip(q.clips, built["offsets"])),
            tuple(tuple(w) for w in built["windows"]), built["transition_frames"],
            str(test_caps[q.name]), tuple(motion.labels)))
    return train_caps, test_caps, infos


def _references(n: int, groups: dict[Training, list[Sequence]],
                train_caps: dict[Training, dict[str, list[Path]]], test_caps: dict[str, Path],
                protocol: str) -> list[Record]:
    """The nearest-training-pose record of every test sequence (its group's training)."""
    records = []
    for training, seqs in groups.items():
        poses = np.concatenate([Capture.open(p).motion().poses
                                for ps in train_caps[training].values() for p in ps])
        for q in seqs:
            ref = nearest_pose_mm(poses, Capture.open(test_caps[q.name]).motion())
            records.append(Record.reference(n, q.name, q.t, NEAREST_POSE, ref, protocol))
    return records


def _figure14(run: _Run, n: int, q: Sequence, feature: str, info: SequenceInfo,
              tracks: dict[str, Path], records: dict[str, Record], capture: Path,
              bank: Path) -> Figure14:
    """figure14.png from the tracks' per-frame errors, figure14.rrd from an M5 rerun."""
    figure = Figure14(n, q.name, feature, info.transitions, info.labels,
                      {m: records[m].per_frame_mm for m in METHODS})
    plot_figure14(figure, run.out / "figure14.png")
    _track(run, capture, bank, "M5", run.track_path(n, feature, q.name, "M5_rrd"),
           rrd=run.out / "figure14.rrd", compare=[tracks[m] for m in METHODS if m != "M5"])
    return figure


def _run_set(run: _Run, s: ExperimentSet, want_figure: bool
             ) -> tuple[list[SequenceInfo], list[Record], Figure14 | None]:
    """One set: its captures, features, references, banks, tracks and records."""
    n = s.number
    groups = group_by_training(s, PROTOCOLS[run.protocol])
    t0 = time.perf_counter()
    train_caps, test_caps, infos = _render_set(run, s, groups)
    run.timing["synthesize"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    every = [p for caps in train_caps.values() for ps in caps.values() for p in ps]
    for p in dict.fromkeys(every + list(test_caps.values())):
        for feature in run.settings.features:
            _describe(run, p, feature)
    run.timing["reconstruct+describe"] += time.perf_counter() - t0
    records = _references(n, groups, train_caps, test_caps, run.protocol)
    info = {i.name: i for i in infos}
    figure = None
    for feature in run.settings.features:
        for training, seqs in groups.items():
            t0 = time.perf_counter()
            banks = {}
            for kind in BANK_KINDS:
                print(f"set {n} {feature}: training the {kind} bank")
                banks[kind] = _train(run, train_caps[training],
                                     run.bank_dir(n, training, feature, kind), kind, feature)
            run.timing["train"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            tracks: dict[str, dict[str, Path]] = {}
            done: dict[str, dict[str, Record]] = {}
            for q in seqs:
                tracks[q.name], done[q.name] = {}, {}
                for m in METHODS:
                    tp = _track(run, test_caps[q.name], banks[METHOD_BANK_KIND[m]], m,
                                run.track_path(n, feature, q.name, m))
                    tracks[q.name][m] = tp
                    done[q.name][m] = Record.from_evaluation(n, q.name, q.t, m, feature,
                                                             _evaluate(tp), run.protocol)
                    records.append(done[q.name][m])
            run.timing["track"] += time.perf_counter() - t0
            # Figure 14: the first T2 crossfade of the first set run (Set 2), first feature
            if want_figure and figure is None and feature == run.settings.features[0]:
                q = next((q for q in s.of("T2") if q.kind == "crossfade" and q in seqs), None)
                if q is not None:
                    figure = _figure14(run, n, q, feature, info[q.name], tracks[q.name],
                                       done[q.name], test_caps[q.name],
                                       banks[METHOD_BANK_KIND["M5"]])
    return infos, records, figure


# --------------------------------------------------------------------------- the run
def run_experiment(data: Path | None, out: Path, quick: bool, sets: list[int],
                   progress: bool = True, protocol: str = "paper") -> dict:
    """Run the experiment (``sets.toml``) and write tables.md, tables.json, figure14.*.

    Parameters
    ----------
    data : the shared data folder; None: ../shared/data beside the repository
    out : output folder (captures, banks and tracks go in its subfolders)
    quick : the quick variant (``sets.toml``'s ``[quick]``)
    sets : which sets to run
    protocol : which training clips serve each test sequence (``protocols.PROTOCOLS``)

    Returns
    -------
    The results written to ``out/tables.json`` (as JSON values).
    """
    t_start = time.perf_counter()
    spec = load_spec()
    data = DEFAULT_DATA if data is None else Path(data)
    out = Path(out)
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r} (known: {', '.join(PROTOCOLS)})")
    chosen = spec.choose_sets(list(sets), quick)
    all_sets = spec.sets_for(quick)
    missing = [p for p in set_files({n: all_sets[n] for n in chosen}, data) if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{data}: missing data file(s): {', '.join(map(str, missing))}")
    settings = spec.settings_for(quick)
    run = _Run(spec, settings, ReconSettings(), MotionSource(data, spec), out, progress,
               protocol)
    meta = {"date": now(), "machine": machine_info(), "quick": bool(quick),
            "sets": chosen,
            "settings": asdict(settings) | {"voxel_m": run.recon.voxel,
                                            "cameras": spec.studio.cameras,
                                            "placement": spec.studio.placement},
            "timing": run.timing}
    print(f"experiment: sets {chosen}{' (quick)' if quick else ''}, features "
          f"{list(settings.features)}, {settings.size[0]}x{settings.size[1]}, "
          f"{settings.particles} particles -> {out}")
    done: list[ExperimentSet] = []
    infos: list[SequenceInfo] = []
    records: list[Record] = []
    figure = None
    results: dict = {}
    with torch_threads(TORCH_THREADS):
        for n in chosen:
            set_infos, set_records, set_figure = _run_set(run, all_sets[n], figure is None)
            done.append(all_sets[n])
            infos += set_infos
            records += set_records
            figure = figure or set_figure
            meta["seconds"] = time.perf_counter() - t_start
            results = build_results(meta, done, infos, records, settings, figure, spec.paper,
                                    protocol)
            write_results(results, out)  # after every set: a partial run leaves its tables
    meta["seconds"] = time.perf_counter() - t_start
    meta["machine"]["load_end"] = load_average()
    write_results(results, out)
    print()
    print(format_markdown(to_jsonable(results)).split("## Set ")[0])
    print(f"wrote {out / 'tables.md'}, {out / 'tables.json'}"
          + (f", {out / 'figure14.png'}, {out / 'figure14.rrd'}" if figure else "")
          + f" in {meta['seconds']:.0f} s")
    return to_jsonable(results)
