"""One task per capture and stage: the single commands' stages, through the capture's cache.

Every task is idempotent: it reads the capture's cache first and computes only what is
missing or stale (``tools/cache.py`` for the hulls and the features; for a track and its
evaluation, a stamp ``batch.json`` / ``evaluation.json`` beside the track holding the key of
what it was made from: the capture's fingerprints, the bank's and the filter's settings). A
task killed in the middle leaves only temp files (every writer is atomic) that the next
attempt sweeps, so rerunning a batch after a crash recomputes exactly what was not done.

A capture's stages are chained by the graph (``run``), so one batch never has two writers on
one capture; ``capture_lock`` also serializes two batches (or a zombie worker the scheduler
gave up on) on one capture's ``derived/``.

``STAGES`` is the registration point: a stage is a function ``(capture, BatchSettings) ->
dict`` of its summary fields; ``STAGE_ORDER`` is the order a capture's stages run in.
"""

from __future__ import annotations

import hashlib
import os
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hulltrack.descriptors.volume import DEFAULT_VOLUME_NORM
from hulltrack.motion import registry
from hulltrack.motion.threads import torch_threads
from hulltrack.tools import cache, pipeline
from hulltrack.tools.io.atomic import is_temp_name
from hulltrack.tools.io.bank_file import load_bank
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.jsonio import canonical, read_json, to_jsonable, write_json
from hulltrack.tools.io.lock import derived_lock
from hulltrack.tools.io.track_file import load_track
from hulltrack.tools.recon_settings import DEFAULT_RECON, ReconSettings

__all__ = ["STAGES", "STAGE_ORDER", "TORCH_THREADS", "BatchSettings", "bank_fingerprint",
           "capture_lock", "resolve_settings", "run_task", "track_path"]

TORCH_THREADS = 1
"""Torch threads per task: one worker process per core, one thread each."""

TRACK_STAMP_VERSION = 1
"""Bump when what a batch track stamp keys changes: every stamped track is then redone."""


@dataclass(frozen=True)
class BatchSettings:
    """The settings of every stage of a batch (the single commands' options), resolved.

    With a bank, the reconstruction settings, the feature type, the volume units and the
    shape-context camera are the bank's (``resolve_settings``), so that the reconstruct and
    describe stages make exactly the features the track stage reads.
    """

    recon: ReconSettings = DEFAULT_RECON
    skip_bad_frames: bool = False
    feature: str = "volume"
    camera: str | None = None
    camera_from_bank: bool = False
    volume_norm: str = DEFAULT_VOLUME_NORM
    bank: str | None = None
    bank_fingerprint: str | None = None
    method: str = "M5"
    particles: int = 500
    seed: int = 0
    budget: bool = False  # evaluate: also the track's error budget (``evaluate --budget``)


def bank_fingerprint(bank_dir: Path) -> str:
    """SHA-256 over the bank folder's files (names and contents; temp files left out)."""
    root = Path(bank_dir)
    files = sorted(p for p in root.rglob("*") if p.is_file() and not is_temp_name(p.name))
    listing = [[str(p.relative_to(root)), cache.file_sha256(p)] for p in files]
    return hashlib.sha256(canonical(listing).encode()).hexdigest()


def _agree(name: str, asked: Any, own: Any, bank: Path) -> Any:
    if asked is not None and asked != own:
        raise ValueError(f"{bank}: the bank's {name} is {own!r}, not {asked!r}; a batch with a "
                         "bank describes the captures as the bank was trained")
    return own


def resolve_settings(bank: Path | None = None, recon: dict | None = None,
                     skip_bad_frames: bool = False, feature: str | None = None,
                     camera: str | None = None, volume_norm: str | None = None,
                     method: str = "M5", particles: int = 500, seed: int = 0,
                     budget: bool = False) -> BatchSettings:
    """The batch's settings from the options given (None: not given).

    Without a bank: the single commands' defaults for what is not given. With a bank: its
    own reconstruction settings, feature type, volume units and camera; a value given that
    differs from the bank's is an error (as ``hulltrack track`` does for the reconstruction).
    """
    recon = dict(recon or {})
    if bank is None:
        return BatchSettings(replace(DEFAULT_RECON, **recon), skip_bad_frames,
                             feature or "volume", camera, False, volume_norm or DEFAULT_VOLUME_NORM,
                             method=method, particles=particles, seed=seed, budget=budget)
    if method not in registry.METHODS:
        raise ValueError(f"unknown method {method!r}; one of {list(registry.METHODS)}")
    bank = Path(bank).resolve()
    b = load_bank(bank)
    need = registry.METHOD_BANK_KIND[method]
    if b.kind != need:
        raise ValueError(f"{bank}: method {method} needs a {need!r} bank, this one is "
                         f"{b.kind!r} (hulltrack train --kind {need})")
    own_recon = pipeline._track_recon(b, bank, recon or None)
    feature = _agree("feature type", feature, b.feature_type, bank)
    norm = pipeline.bank_volume_norm(b)
    if feature == "volume":
        volume_norm = _agree("volume normalization", volume_norm, norm, bank)
    cam = _agree("camera", camera, b.settings.get("camera"), bank)
    return BatchSettings(own_recon, skip_bad_frames, feature, cam, True,
                         volume_norm or norm, str(bank), bank_fingerprint(bank), method,
                         particles, seed, budget)


def capture_lock(capture: Path):
    """The capture's ``derived/`` lock (``tools.io.lock.derived_lock``) for a whole task.

    The graph never runs two stages of one capture at once; this lock makes two batches on
    the same capture (or a task re-run while a lost worker still writes) take turns. It is
    re-entrant within the process, so the cache's own use of it inside the task is free.
    """
    return derived_lock(capture)


# --------------------------------------------------------------------------- the stages
def _reconstruct(capture: Path, s: BatchSettings) -> dict:
    cap = Capture.open(capture)
    done = pipeline.hull_entry(cap, s.recon, s.skip_bad_frames).file("hulls.npz").is_file()
    hulls = pipeline.reconstruct(cap, s.recon, skip_bad_frames=s.skip_bad_frames,
                                 progress=False)
    return {"frames": len(hulls), "bad_frames": len(hulls.bad_frames), "cached": done}


def _describe(capture: Path, s: BatchSettings) -> dict:
    cap = Capture.open(capture)
    camera = s.camera
    if s.camera_from_bank and camera not in cap.camera_names:
        camera = None  # as tracking does: the capture's first view
    hull = pipeline.hull_entry(cap, s.recon, s.skip_bad_frames)
    where = pipeline.feature_entry(cap, hull, s.feature, camera or cap.cameras[0].name,
                                   s.volume_norm)
    done = where.file("features.npz").is_file()
    _, hulls = pipeline.describe(cap, s.recon, feature=s.feature, camera=camera,
                                  progress=False, skip_bad_frames=s.skip_bad_frames,
                                  volume_norm=s.volume_norm)
    return {"frames": len(hulls), "feature": s.feature, "cached": done}


def track_path(capture: Path, s: BatchSettings) -> Path:
    """Where the batch's track of a capture lies: where ``hulltrack track`` writes it."""
    if s.bank is None:
        raise ValueError("the track and evaluate stages need a bank (--bank)")
    return pipeline.default_track_path(Path(capture), Path(s.bank), s.method, s.particles,
                                       s.seed)


def _track_key(cap: Capture, s: BatchSettings) -> dict:
    return {"version": TRACK_STAMP_VERSION, "capture": cache.capture_inputs(cap),
            "bank": s.bank_fingerprint, "method": s.method, "particles": s.particles,
            "seed": s.seed}


def _stamp_matches(path: Path, key: dict) -> dict | None:
    """The stamp's content when it exists, reads and holds ``key``; else None."""
    try:
        stamp = read_json(path, "batch stamp")
    except (OSError, ValueError):
        return None
    return stamp if isinstance(stamp, dict) and stamp.get("key") == key else None


def _track(capture: Path, s: BatchSettings) -> dict:
    cap = Capture.open(capture)
    out = track_path(capture, s)
    stamp, key = out.parent / "batch.json", _track_key(cap, s)
    result = None
    if _stamp_matches(stamp, key) is not None:
        try:
            result = load_track(out)
        except (OSError, ValueError):
            result = None
    cached = result is not None
    if result is None:
        result = pipeline.track(capture, Path(s.bank), method=s.method, particles=s.particles,
                                seed=s.seed, out=out, progress=False)
        write_json(stamp, {"key": key})  # last: its presence says the track is complete
    return {"frames": result.n_frames, "respread": int(np.sum(result.respread)),
            "track": str(out), "cached": cached}


def _evaluate(capture: Path, s: BatchSettings) -> dict:
    cap = Capture.open(capture)
    out = track_path(capture, s)
    if not out.is_file():
        raise FileNotFoundError(f"{out}: no track of this capture (add the track stage)")
    if cap.motion() is None:
        return {"rms_mm": None, "note": "no mocap ground truth", "cached": False}
    key = _track_key(cap, s) | {"track": cache.file_sha256(out)}
    if s.budget:  # only then: the evaluations saved without it stay valid
        key["budget"] = True
    saved = out.parent / "evaluation.json"
    stamp = _stamp_matches(saved, key)
    cached = stamp is not None
    report = stamp["report"] if cached else to_jsonable(pipeline.evaluate(out, budget=s.budget))
    if not cached:
        write_json(saved, {"key": key, "report": report})
    budget = report.get("budget")
    return {"frames": report["frames"], "rms_mm": report["rms_mm"],
            "selection_accuracy": report.get("selection_accuracy"), "cached": cached,
            **({} if budget is None else {"budget_rms_mm": budget["rms_mm"]})}


STAGES: dict[str, Callable[[Path, BatchSettings], dict]] = {
    "reconstruct": _reconstruct,
    "describe": _describe,
    "track": _track,
    "evaluate": _evaluate,
    # "export": register `hulltrack export`'s stage here when it lands on main (a function
    # (capture, BatchSettings) -> dict, idempotent like the others) and add it to STAGE_ORDER
}
STAGE_ORDER: tuple[str, ...] = tuple(STAGES)
"""The order a capture's stages run in (each one after the one before it)."""


def run_task(stage: str, capture: str, settings: BatchSettings, *after: Any) -> dict:
    """Run one stage on one capture, in a worker; its summary fields, the wall and CPU
    seconds, the worker's process id and its peak resident memory so far (MB).

    ``after``: the results of the stages this one waits for (the graph's edges; unused).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    with torch_threads(TORCH_THREADS), capture_lock(Path(capture)):
        fields = STAGES[stage](Path(capture), settings)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KB on Linux
    return {"capture": capture, "stage": stage, "seconds": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0, "pid": os.getpid(),
            "peak_rss_mb": peak_kb / 1024.0} | fields
