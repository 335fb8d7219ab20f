"""Running the experiment: per set, captures -> features -> banks -> tracks -> records (Sec. 6).

For each set (``sets.toml``) every training clip and test sequence is rendered by the
synthetic studio (``render``), reconstructed and described with every feature type. Each
protocol (``protocols``: the paper's, and leave-one-subject-out on its sets) decides which
training clips serve each test sequence; per group of sequences with the same training, and
per feature type, the three banks are trained (independent for M3-M5, unified for M1,
topological for M2; each bank's wall and CPU time kept for the learning-time table), and
every sequence is tracked by M1-M5 and by the oracle-selection M5, evaluated, and given its
floors (the error budget, issue 11 section 1). Each figure becomes a ``Record``;
``report.build_results`` turns the records into the tables, written after every set so that
a partial run leaves its tables.

The pipeline's stages are called here and only here, in the jobs ``_prepare``, ``_train``,
``_track`` and ``_model_floor``, which ``jobs.Workers`` runs side by side (``--jobs``) as one
Dask graph per set: a bank waits only for its own training captures, a track and a floor
only for their bank and their test capture, so banks train while other captures are still
rendered and tracks run while other banks still train. A phase's wall time is the time from
the end of the phase before it to the end of its own last job.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from hulltrack.motion.crossfade import dominant_labels
from hulltrack.motion.registry import BANK_KINDS, METHOD_BANK_KIND, METHODS
from hulltrack.motion.skeleton import Motion
from hulltrack.motion.threads import single_threaded, torch_threads
from hulltrack.tools import logs
from hulltrack.tools.experiment.floors import (
    feature_optimum_mm,
    model_floor_mm,
    nearest_pose_mm,
    scored_frames,
)
from hulltrack.tools.experiment.jobs import Workers
from hulltrack.tools.experiment.plot import Figure14, plot_budget, plot_figure14
from hulltrack.tools.experiment.protocols import (
    PROTOCOLS,
    Training,
    group_by_training,
    make_protocol,
)
from hulltrack.tools.experiment.provenance import REPO, load_average, machine_info, now
from hulltrack.tools.experiment.records import (
    FEATURE_OPTIMUM,
    MODEL_FLOOR,
    NEAREST_POSE,
    ORACLE,
    Record,
    SequenceInfo,
)
from hulltrack.tools.experiment.render import clip_spec, render, sequence_spec
from hulltrack.tools.experiment.report import build_results, format_markdown, write_results
from hulltrack.tools.experiment.sets import (
    ExperimentSet,
    ExperimentSpec,
    Loso,
    Sequence,
    Settings,
    Studio,
    load_spec,
    set_files,
)
from hulltrack.tools.experiment.sources import MotionSource
from hulltrack.tools.io.bank_file import load_bank
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tools.pipeline import (
    ReconSettings,
    capture_features,
    describe,
    evaluate,
    track,
    tracker_config,
    train,
)

__all__ = ["DEFAULT_DATA", "run_experiment"]

log = logging.getLogger(__name__)

DEFAULT_DATA = REPO.parent / "shared" / "data"
"""The shared data folder beside the repository (../shared/data)."""

TORCH_THREADS = 1
"""The shared 2 cores: one torch thread per process is faster (GPDMConfig's note)."""


@dataclass(frozen=True)
class _Ctx:
    """What a job needs besides its own inputs (picklable: it goes to the workers)."""

    settings: Settings
    recon: ReconSettings
    studio: Studio
    progress: bool


@dataclass
class _Run:
    """What every step of one run needs; ``timing`` accumulates the wall seconds of each
    phase, ``work`` the seconds of the jobs in it (their sum over the workers), and
    ``learning`` gets one row per group of banks trained (``_train_banks``)."""

    spec: ExperimentSpec
    ctx: _Ctx
    source: MotionSource
    out: Path
    protocols: tuple[str, ...]
    loso: Loso | None
    workers: Workers
    timing: dict[str, float] = field(default_factory=lambda: {
        "render+describe": 0.0, "train": 0.0, "track": 0.0, "budget": 0.0})
    work: dict[str, float] = field(default_factory=lambda: {
        "synthesize": 0.0, "reconstruct+describe": 0.0, "train": 0.0, "track": 0.0,
        "budget": 0.0})
    learning: list[dict] = field(default_factory=list)

    @property
    def settings(self) -> Settings:
        return self.ctx.settings

    @property
    def captures(self) -> Path:
        return self.out / "captures"

    def bank_dir(self, n: int, training: Training, feature: str, kind: str) -> Path:
        group = (training.name,) if training.name else ()
        return self.out.joinpath("banks", f"set{n}", *group, feature, kind)

    def track_path(self, n: int, training: Training, feature: str, sequence: str,
                   name: str) -> Path:
        group = (training.name,) if training.name else ()
        return self.out.joinpath("tracks", f"set{n}", *group, feature, sequence, f"{name}.npz")

    def track_seeds(self) -> range:
        """The filter's seeds of every track (``Settings.track_seeds`` of them from the run's
        seed): the tables pool them (``Record.pooled``)."""
        return range(self.settings.seed, self.settings.seed + self.settings.track_seeds)

    def features(self, protocol: str) -> tuple[str, ...]:
        """The feature types a protocol's banks are trained with."""
        if protocol == "loso" and self.loso is not None:
            return tuple(f for f in self.settings.features if f in self.loso.features)
        return self.settings.features


# --------------------------------------------------------------------------- pipeline calls
# Each is a job (``jobs.Workers``): module-level, its inputs and outputs files or small values.
def _prepare(ctx: _Ctx, motion: Motion, path: Path, spec: dict,
             training: bool = False) -> tuple[float, float]:
    """Render a capture (unless cached) and describe it with every feature type; the
    seconds of each. A ``training`` capture's shape contexts are described in every view:
    a shape-context bank chooses its view among them (``tools.view_choice``), and the
    learning-time table times training, not describing."""
    with torch_threads(TORCH_THREADS):
        t0 = time.perf_counter()
        render(motion, path, spec, ctx.settings, ctx.studio, ctx.progress)
        t1 = time.perf_counter()
        cap = Capture.open(path)
        for feature in ctx.settings.features:
            views = cap.camera_names if training and feature == "shape-context" else [None]
            for camera in views:
                describe(cap, ctx.recon, feature=feature, camera=camera, progress=ctx.progress)
        return t1 - t0, time.perf_counter() - t1


def _train(ctx: _Ctx, captures: dict[str, list[Path]], out: Path, kind: str,
           feature: str) -> dict:
    """Train one bank into ``out``; its wall and CPU seconds (this process's: the job's own
    when it runs in a worker), and its models' iterations and stops."""
    with torch_threads(TORCH_THREADS):
        wall, cpu = time.perf_counter(), time.process_time()
        bank = train(captures, out, kind=kind, feature=feature, recon=ctx.recon,
                     iters=ctx.settings.iters, seed=ctx.settings.seed, progress=ctx.progress,
                     overwrite=True, pose_weight=ctx.settings.pose_weight)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    stopped: dict[str, int] = {}
    for m in bank.models:
        why = str(m.report.get("stopped", "?"))
        stopped[why] = stopped.get(why, 0) + 1
    return {"wall_s": wall, "cpu_s": cpu, "models": len(bank.models),
            "samples": int(sum(m.n_samples for m in bank.models)),
            "iterations": int(sum(int(m.report.get("iterations", 0)) for m in bank.models)),
            "stopped": stopped}


def _track(ctx: _Ctx, capture: Path, bank: Path, method: str, out: Path,
           oracle: list[str] | None = None, rrd: Path | None = None,
           compare: tuple[Path, ...] = (), seed: int | None = None
           ) -> tuple[dict, list[str], float]:
    """Track into ``out`` and evaluate it: ``tools.pipeline.evaluate``'s report (with the
    track's path), the track's selected actions and the seconds. ``oracle``: the labels the
    oracle-selection track holds (``oracle_labels``; None: the method's own track).
    ``seed``: the filter's (None: the run's seed)."""
    with torch_threads(TORCH_THREADS):
        t0 = time.perf_counter()
        result = track(capture, bank, method=method, particles=ctx.settings.particles,
                       seed=ctx.settings.seed if seed is None else seed, recon=ctx.recon,
                       out=out, rrd=rrd,
                       progress=ctx.progress, compare=compare, oracle=oracle is not None,
                       oracle_labels=oracle, tracker=dict(ctx.settings.tracker) or None)
        report = evaluate(out) | {"track": str(out)}
        return report, list(result.selected_action), time.perf_counter() - t0


def oracle_labels(info: SequenceInfo) -> list[str]:
    """The labels the oracle-selection track holds: the true action of every frame, and in a
    crossfade's windows the action of the clip whose pose the frame mostly is
    (``motion.crossfade.dominant_labels``). A window frame is labelled with the action
    entered, so held to them the oracle left the previous action's pose at a window's first
    frame for a model with no pose like it (tuning Set 14: 230 mm for the window's first 8
    frames; the track 81 mm against 49 mm held to the larger weight's action)."""
    if info.kind != "crossfade":
        return list(info.labels)
    return dominant_labels(info.labels, info.transition_frames)


def oracle_hold(info: SequenceInfo, training: Training) -> list[str] | None:
    """The labels the sequence's oracle-selection track holds in ``training``'s bank
    (``oracle_labels``), or None when none of them names an action the bank has a model of:
    then every frame is M5's own (the oracle's rule for a frame with no model), so the track
    is M5's (leave-one-subject-out: subject 8's stride 08_05 in the banks without subject 8).
    ``track --oracle`` refuses such labels; the experiment still needs the sequence's track,
    whose frames all count as "no model"."""
    labels = oracle_labels(info)
    known = {a for a, _ in training.actions}
    return labels if known.intersection(labels) else None


def _model_floor(ctx: _Ctx, bank: Path, capture: Path, labels: tuple[str, ...]
                 ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], float]:
    """The sequence's per-frame model floor (``floors.model_floor_mm``), its feature optimum
    (``floors.feature_optimum_mm``, on the features the tracks see), each with the actions
    it names, and the seconds."""
    with torch_threads(TORCH_THREADS):
        t0 = time.perf_counter()
        b, cap = load_bank(bank), Capture.open(capture)
        motion = cap.motion()
        floor = model_floor_mm(b, motion, labels)
        raw, _, _ = capture_features(cap, b, ctx.recon, progress=False)
        optimum = feature_optimum_mm(b, raw, motion, labels,
                                     config=tracker_config(ctx.settings.particles,
                                                           tracker=dict(ctx.settings.tracker)))
        return floor, optimum, time.perf_counter() - t0


# --------------------------------------------------------------------------- one set
def _render_set(run: _Run, s: ExperimentSet, trainings: list[Training]
                ) -> tuple[dict[Training, dict[str, list[Path]]], dict[str, Path],
                           list[SequenceInfo], dict[Path, object]]:
    """Every training clip's and test sequence's capture (submitted to the workers: the
    job that renders and describes each, by path), and the sequences' infos."""
    jobs: dict[Path, tuple] = {}
    train_caps: dict[Training, dict[str, list[Path]]] = {}
    for training in trainings:
        train_caps[training] = {}
        for a, clips in training.actions:
            paths = [run.captures / c.key for c in clips]
            for c, path in zip(clips, paths):
                jobs.setdefault(path, (run.ctx, run.source.clip(c), path, clip_spec(c), True))
            train_caps[training][a] = paths
    test_caps, infos = {}, []
    for q in s.sequences:
        motion, built = run.source.sequence(q, run.settings.transition_frames)
        path = run.captures / (q.clips[0].key if q.kind == "single" else q.name)
        jobs.setdefault(path, (run.ctx, motion, path, sequence_spec(q.clips, built)))
        test_caps[q.name] = path
        infos.append(SequenceInfo(
            s.number, q.name, q.t, q.kind, len(motion), q.note,
            tuple(c.describe() + (f" from +{o}" if o else "")
                  for c, o in zip(q.clips, built["offsets"])),
            tuple(tuple(w) for w in built["windows"]), built["transition_frames"],
            str(path), tuple(motion.labels)))
    prepared = {path: run.workers.submit(_prepare, *call) for path, call in jobs.items()}
    return train_caps, test_caps, infos, prepared


def _prepared(run: _Run, prepared: dict[Path, object]) -> None:
    """Wait for every capture of a set; their seconds go to ``run.work``."""
    for synth_s, describe_s in run.workers.gather(list(prepared.values())):
        run.work["synthesize"] += synth_s
        run.work["reconstruct+describe"] += describe_s


def _nearest_poses(n: int, protocol: str, groups: dict[Training, list[Sequence]],
                   train_caps: dict[Training, dict[str, list[Path]]],
                   test_caps: dict[str, Path], info: dict[str, SequenceInfo]) -> list[Record]:
    """The nearest-training-pose record of every test sequence (its group's training)."""
    records = []
    for training, seqs in groups.items():
        motions = [(a, Capture.open(p).motion()) for a, ps in train_caps[training].items()
                   for p in ps]
        poses = np.concatenate([m.poses for _, m in motions])
        actions = [a for a, m in motions for _ in range(len(m))]
        for q in seqs:
            labels = info[q.name].labels
            scored = scored_frames(labels, training.clips)
            ref, named = nearest_pose_mm(poses, actions, Capture.open(test_caps[q.name]).motion(),
                                         scored)
            records.append(Record.reference(n, q.name, q.t, NEAREST_POSE, ref, protocol,
                                            group=training.name, named=named, labels=labels))
    return records


@dataclass(frozen=True)
class _Group:
    """One group of banks of a set: a protocol's training, with one feature type."""

    protocol: str
    training: Training
    feature: str
    sequences: tuple[Sequence, ...]


def _submit_banks(run: _Run, s: ExperimentSet, groups: list[_Group],
                  train_caps: dict[Training, dict[str, list[Path]]],
                  prepared: dict[Path, object]) -> dict[tuple[_Group, str], object]:
    """The job training each of the three banks of every group, after its captures'."""
    jobs = {}
    for g in groups:
        after = [prepared[p] for ps in train_caps[g.training].values() for p in ps]
        for kind in BANK_KINDS:
            jobs[(g, kind)] = run.workers.submit(
                _train, run.ctx, train_caps[g.training],
                run.bank_dir(s.number, g.training, g.feature, kind), kind, g.feature,
                after=after)
    log.info("set %d: training %d banks (%s)", s.number, len(jobs),
             ", ".join(dict.fromkeys(f"{g.protocol} {g.feature}" for g in groups)))
    return jobs


def _train_banks(run: _Run, s: ExperimentSet, groups: list[_Group],
                 train_caps: dict[Training, dict[str, list[Path]]],
                 jobs: dict[tuple[_Group, str], object]) -> dict[_Group, dict[str, Path]]:
    """The three banks of every group (``_submit_banks``' jobs, waited for); their times go
    to ``run.learning``."""
    times: dict[_Group, dict[str, dict]] = {}
    for (g, kind), t in zip(jobs, run.workers.gather(list(jobs.values()))):
        times.setdefault(g, {})[kind] = t
        run.work["train"] += t["wall_s"]
    for g in groups:
        caps = train_caps[g.training]
        run.learning.append({"set": s.number, "protocol": g.protocol, "group": g.training.name,
                             "feature": g.feature, "actions": len(caps),
                             "frames": sum(len(Capture.open(p).motion()) for ps in caps.values()
                                           for p in ps), "banks": times[g]})
    return {g: {kind: run.bank_dir(s.number, g.training, g.feature, kind)
                for kind in BANK_KINDS} for g in groups}


def _submit_tracks(run: _Run, s: ExperimentSet, groups: list[_Group],
                   bank_jobs: dict[tuple[_Group, str], object], test_caps: dict[str, Path],
                   info: dict[str, SequenceInfo], prepared: dict[Path, object]
                   ) -> tuple[dict[tuple, object], dict[tuple, object]]:
    """The jobs of M1-M5, the oracle track and the model floor of every sequence of every
    group, each after its bank and its test capture."""
    n = s.number
    tracks, floors = {}, {}
    for g in groups:
        for q in g.sequences:
            capture = test_caps[q.name]
            for m in (*METHODS, ORACLE):
                method = "M5" if m == ORACLE else m
                kind = METHOD_BANK_KIND[method]
                for seed in run.track_seeds():
                    name = m if seed == run.settings.seed else f"{m}_seed{seed}"
                    tracks[(g, q, m, seed)] = run.workers.submit(
                        _track, run.ctx, capture, run.bank_dir(n, g.training, g.feature, kind),
                        method, run.track_path(n, g.training, g.feature, q.name, name),
                        oracle_hold(info[q.name], g.training) if m == ORACLE else None, None,
                        (), seed,
                        after=[bank_jobs[(g, kind)], prepared[capture]])
    for g in groups:
        for q in g.sequences:
            capture = test_caps[q.name]
            floors[(g, q)] = run.workers.submit(
                _model_floor, run.ctx, run.bank_dir(n, g.training, g.feature, "independent"), capture,
                info[q.name].labels, after=[bank_jobs[(g, "independent")], prepared[capture]])
    return tracks, floors


def _track_groups(run: _Run, s: ExperimentSet, info: dict[str, SequenceInfo], track_jobs: dict[tuple, object],
                  floor_jobs: dict[tuple, object]
                  ) -> tuple[list[Record], dict[tuple[_Group, str], dict[str, Record]]]:
    """M1-M5, the oracle track and the model floor of every sequence of every group
    (``_submit_tracks``' jobs, waited for)."""
    n = s.number
    where = list(track_jobs)
    t0 = time.perf_counter()
    tracked = run.workers.gather(list(track_jobs.values()))
    run.timing["track"] += time.perf_counter() - t0
    by_track: dict[tuple, list[Record]] = {}
    for (g, q, m, _), (report, selected, seconds) in zip(where, tracked):
        run.work["track"] += seconds
        labels = info[q.name].labels
        by_track.setdefault((g, q, m), []).append(Record.from_evaluation(
            n, q.name, q.t, m, g.feature, report, g.protocol, g.training.name,
            scored_frames(labels, g.training.clips), selected, labels))
    records, done = [], {}
    for (g, q, m), seeds in by_track.items():  # the seeds of a track, in submission order
        r = Record.pooled(seeds)
        records.append(r)
        done.setdefault((g, q.name), {})[m] = r
    floor_at = list(floor_jobs)
    t0 = time.perf_counter()
    floors = run.workers.gather(list(floor_jobs.values()))
    run.timing["budget"] += time.perf_counter() - t0
    for (g, q), (floor, optimum, seconds) in zip(floor_at, floors):
        run.work["budget"] += seconds
        labels = info[q.name].labels
        scored = scored_frames(labels, g.training.clips)
        for name, (per_frame, named) in ((MODEL_FLOOR, floor), (FEATURE_OPTIMUM, optimum)):
            records.append(Record.reference(n, q.name, q.t, name,
                                            np.where(scored, per_frame, np.nan), g.protocol,
                                            g.feature, g.training.name, named, labels))
    return records, done


def _figure14(run: _Run, s: ExperimentSet, banks: dict[_Group, dict[str, Path]],
              done: dict[tuple[_Group, str], dict[str, Record]], test_caps: dict[str, Path],
              info: dict[str, SequenceInfo]) -> Figure14 | None:
    """figure14.png from the first T2 crossfade's per-frame errors (paper protocol, first
    feature), figure14.rrd from an M5 rerun of it (in this process)."""
    feature = run.settings.features[0]
    for g, bank in banks.items():
        if g.protocol != "paper" or g.feature != feature:
            continue
        q = next((q for q in g.sequences if q.t == "T2" and q.kind == "crossfade"), None)
        if q is None:
            continue
        records = done[(g, q.name)]
        figure = Figure14(s.number, q.name, feature, info[q.name].transitions,
                          info[q.name].labels, {m: records[m].per_frame_mm for m in METHODS})
        plot_figure14(figure, run.out / "figure14.png")
        tracks = tuple(run.track_path(s.number, g.training, feature, q.name, m)
                       for m in METHODS if m != "M5")
        _track(run.ctx, test_caps[q.name], bank[METHOD_BANK_KIND["M5"]], "M5",
               run.track_path(s.number, g.training, feature, q.name, "M5_rrd"),
               rrd=run.out / "figure14.rrd", compare=tracks)
        return figure
    return None


def _run_set(run: _Run, s: ExperimentSet, want_figure: bool
             ) -> tuple[list[SequenceInfo], list[Record], Figure14 | None, dict]:
    """One set under each protocol: its captures, features, banks, tracks and records, and
    the protocols' groups (``report``'s ``protocols`` entry of the set)."""
    n = s.number
    by_protocol = {p: group_by_training(s, make_protocol(p, run.loso)) for p in run.protocols}
    by_protocol = {p: g for p, g in by_protocol.items() if g}
    if not by_protocol:
        log.info("set %d: no test sequence of it is part of protocol(s) %s", n,
                 list(run.protocols))
        return [], [], None, {}
    trainings = list(dict.fromkeys(t for g in by_protocol.values() for t in g))
    # the whole set's graph first (captures -> banks -> tracks and floors), then its results
    t0 = time.perf_counter()
    train_caps, test_caps, infos, prepared = _render_set(run, s, trainings)
    info = {i.name: i for i in infos}
    groups = [_Group(p, t, f, tuple(seqs)) for p, g in by_protocol.items()
              for f in run.features(p) for t, seqs in g.items()]
    bank_jobs = _submit_banks(run, s, groups, train_caps, prepared)
    track_jobs, floor_jobs = _submit_tracks(run, s, groups, bank_jobs, test_caps, info,
                                            prepared)
    _prepared(run, prepared)
    run.timing["render+describe"] += time.perf_counter() - t0
    records: list[Record] = []
    for protocol, by_training in by_protocol.items():
        records += _nearest_poses(n, protocol, by_training, train_caps, test_caps, info)
    t0 = time.perf_counter()
    banks = _train_banks(run, s, groups, train_caps, bank_jobs)
    run.timing["train"] += time.perf_counter() - t0
    tracked, done = _track_groups(run, s, info, track_jobs, floor_jobs)
    records += tracked
    figure = _figure14(run, s, banks, done, test_caps, info) if want_figure else None
    groups_info = {}
    for p, g in by_protocol.items():
        grouped = {q.name for seqs in g.values() for q in seqs}
        groups_info[p] = {
            "groups": [{"group": t.name, "left_out": t.left_out, "missing": list(t.missing),
                        "training": {a: [c.describe() for c in cs] for a, cs in t.actions},
                        "sequences": [q.name for q in seqs]} for t, seqs in g.items()],
            "not_in_protocol": [q.name for q in s.sequences if q.name not in grouped]}
    return infos, records, figure, groups_info


# --------------------------------------------------------------------------- the run
def protocols_of(name: str) -> tuple[str, ...]:
    """The protocols ``--protocol name`` runs ("both": every one of ``PROTOCOLS``)."""
    if name == "both":
        return PROTOCOLS
    if name not in PROTOCOLS:
        raise UserError(f"unknown protocol {name!r} (known: {', '.join(PROTOCOLS)}, both)")
    return (name,)


def run_experiment(data: Path | None, out: Path, quick: bool, sets: list[int] | None = None,
                   progress: bool = True, protocol: str = "both", jobs: int = 1,
                   scheduler: str | None = None, spec_file: Path | None = None,
                   track_seeds: int | None = None) -> dict:
    """Run the experiment (``sets.toml``, or ``spec_file``) and write tables.md, tables.json,
    figure14.*, budget.png.

    Parameters
    ----------
    data : the shared data folder; None: ../shared/data beside the repository
    out : output folder (captures, banks and tracks go in its subfolders)
    quick : the quick variant (``sets.toml``'s ``[quick]``)
    sets : which sets to run (None: every set)
    protocol : which training clips serve each test sequence: "paper", "loso" or "both"
        (``protocols.PROTOCOLS``); Tables 1 and 2 are the paper protocol's when it runs
    jobs : worker processes of the Dask graph of each set's steps (``jobs``; 1: in this process);
        the results do not depend on it; with more than one, no progress bars
    scheduler : the address of a running Dask scheduler (``tcp://host:8786``) whose workers
        run the steps instead (``jobs`` is then not used), as ``hulltrack batch
        --scheduler`` does (``tools/batch/cluster.py: open_client``); ``data`` and ``out``
        must then be on storage every worker sees (docs/scale_out.md)
    spec_file : an experiment file of ``sets.toml``'s form (``sets.load_spec``) whose sets,
        settings and targets are run instead: sets of one's own, e.g. tuning sets of
        training-only clips (None: the built-in ``sets.toml``)
    track_seeds : the filter's seeds per track (None: the file's ``track_seeds``, 1 unless
        it says): every method's and the oracle's track of every sequence is run with seeds
        ``seed`` .. ``seed + track_seeds - 1``; the tables pool them (``Record.pooled``) and
        every budget row holds its RMS per seed (``budget.seed_rms``), for both protocols

    Returns
    -------
    The results written to ``out/tables.json`` (as JSON values).
    """
    t_start = time.perf_counter()
    spec = load_spec(spec_file)
    data = DEFAULT_DATA if data is None else Path(data)
    out = Path(out)
    if scheduler is not None:  # a worker on another machine does not share our cwd
        data, out = data.resolve(), out.resolve()
    protocols = protocols_of(protocol)
    if "loso" in protocols and spec.loso is None:
        if protocol == "loso":
            raise UserError(f"{spec.path}: the loso protocol needs a [loso] table")
        protocols = tuple(p for p in protocols if p != "loso")  # "both" of a file without one
        log.info("%s has no [loso] table: the paper protocol only", spec.path)
    chosen = spec.choose_sets(sets, quick)
    all_sets = spec.sets_for(quick)
    loso = spec.loso_for(quick)
    used = {n: all_sets[n] for n in chosen}
    files = set_files(used, data)
    if loso is not None and "loso" in protocols:
        files += [data / f for cs in loso.train.values() for c in cs for f in c.files]
    missing = [p for p in dict.fromkeys(files) if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{data}: missing data file(s): {', '.join(map(str, missing))}")
    settings = spec.settings_for(quick)
    if track_seeds is not None:
        if track_seeds < 1:
            raise UserError(f"track_seeds must be >= 1, got {track_seeds}")
        settings = replace(settings, track_seeds=track_seeds)
    workers = Workers(jobs, scheduler)
    ctx = _Ctx(settings, ReconSettings(), spec.studio, progress and not workers.parallel)
    run = _Run(spec, ctx, MotionSource(data, spec), out, protocols, loso, workers)
    meta = {"date": now(), "machine": machine_info(), "quick": bool(quick),
            "sets": chosen, "protocols": list(protocols), "jobs": workers.jobs,
            "spec": None if spec_file is None else str(spec.path),
            "scheduler": scheduler,
            "settings": asdict(settings) | {"tracker": dict(settings.tracker),
                                            "voxel_m": ctx.recon.voxel,
                                            "cameras": spec.studio.cameras,
                                            "placement": spec.studio.placement,
                                            "loso_features": list(run.features("loso"))},
            "timing": run.timing, "work": run.work}
    log.info(f"experiment: sets {chosen}{' (quick)' if quick else ''}, protocols "
             f"{list(protocols)}, features {list(settings.features)}, "
             f"{settings.size[0]}x{settings.size[1]}, {settings.particles} particles -> {out}")
    done: list[ExperimentSet] = []
    infos: list[SequenceInfo] = []
    records: list[Record] = []
    groups: dict[str, dict] = {}
    figure = None
    results: dict = {}
    main = "paper" if "paper" in protocols else protocols[0]
    # in this process, the workers' one-thread BLAS too: the same tables whatever --jobs
    pinned = contextlib.nullcontext() if workers.parallel else single_threaded()
    with torch_threads(TORCH_THREADS), pinned, workers:
        for n in chosen:
            set_infos, set_records, set_figure, set_groups = _run_set(run, all_sets[n],
                                                                      figure is None)
            done.append(all_sets[n])
            infos += set_infos
            records += set_records
            groups[str(n)] = set_groups
            figure = figure or set_figure
            meta["seconds"] = time.perf_counter() - t_start
            results = build_results(meta, done, infos, records, settings, figure, spec.paper,
                                    main, learning=run.learning, groups=groups,
                                    targets=spec.targets)
            write_results(results, out)  # after every set: a partial run leaves its tables
            drawn = plot_budget(to_jsonable(results), out / "budget.png")
    meta["seconds"] = time.perf_counter() - t_start
    meta["machine"]["load_end"] = load_average()
    write_results(results, out)
    logs.result(format_markdown(to_jsonable(results)).split("## Set ")[0])
    log.info(f"wrote {out / 'tables.md'}, {out / 'tables.json'}"
             + (f", {out / 'figure14.png'}, {out / 'figure14.rrd'}" if figure else "")
             + (f", {drawn}" if drawn else "") + f" in {meta['seconds']:.0f} s")
    return to_jsonable(results)
