"""The stages on capture directories: what a command or a Python user calls.

Each function is an edge: it opens what it needs, runs the pure stages (tools/stages.py, the
bank, the filter) through the one cache (tools/cache.py) and the observers (progress bars,
rerun recordings), and returns results, not paths:

- ``reconstruct(cap, settings)`` -> HullSet, cached under ``derived/hull-<hash>/`` (with the
  silhouettes it carved);
- ``describe(cap, settings, feature)`` -> (FeatureSet, HullSet), cached under
  ``derived/features-<hash>/``;
- ``train(actions, out)`` -> the ModelBank (written to ``out``);
- ``track(capture, bank)`` -> the TrackResult (written with its sidecar when ``out`` is given);
- ``evaluate(track)`` -> the errors of a track file, or of a TrackResult and its capture.

A recording (``rrd``) observes and never changes what is computed, nor whether the cache is used.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from hulltrack.descriptors.normalize import FeatureNormalizer
from hulltrack.descriptors.shape_context import Codebook
from hulltrack.descriptors.volume import DEFAULT_VOLUME_NORM, SCALE_RULES, VOLUME_NORMS
from hulltrack.motion import registry
from hulltrack.motion.bank import ModelBank, add_action, build_bank, portal_groups
from hulltrack.motion.gpdm import GPDMConfig
from hulltrack.motion.paths import pose_frame_positions
from hulltrack.recon.hull import Grid, volume_coverage
from hulltrack.tools import cache
from hulltrack.tools.io.atomic import OutputExistsError, atomic_path, sweep_stale
from hulltrack.tools.io.bank_file import MANIFEST, load_bank, save_bank
from hulltrack.tools.io.capture import Capture, CaptureError
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.features import FeatureSet, load_features, save_features
from hulltrack.tools.io.hulls import HullSet, load_hulls, save_hulls
from hulltrack.tools.io.jsonio import read_json, write_json
from hulltrack.tools.io.lock import bank_lock
from hulltrack.tools.io.silhouettes import load_silhouette, save_silhouettes
from hulltrack.tools.io.track_file import WorldTrack, load_track, save_track
from hulltrack.tools.observers import Observer
from hulltrack.tools.progress import ProgressBar, training_bars
from hulltrack.tools.recon_settings import DEFAULT_RECON, ReconSettings
from hulltrack.tools.recordings import (
    DescribeRecording,
    ReconstructRecording,
    log_bank,
    log_budget,
    log_track,
)
from hulltrack.tools.stages import (
    HullEvidence,
    HullFrame,
    carve_frames,
    collect_features,
    collect_hulls,
    frames_without_evidence,
    hull_evidence,
    hull_scale,
    replay_features,
    replay_hulls,
    shape_context_frames,
    volume_frames,
)
from hulltrack.tools.training_data import TrainingAction, action_data, join_clips, path_feature_fn
from hulltrack.tools.view_choice import choose_view, clip_frame_ids
from hulltrack.tools.world_motion import world_track
from hulltrack.tracker import TrackerConfig, TrackResult
from hulltrack.tracker import track as run_filter
from hulltrack.tracker.budget import track_budget
from hulltrack.tracker.metrics import (
    action_accuracy,
    heading_error_deg,
    per_action_rms_mm,
    pose_error,
)

__all__ = ["DEFAULT_RECON", "DEFAULT_VOLUME", "FeatureSet", "HullSet", "ReconSettings",
           "capture_features", "capture_volume", "default_track_path", "describe", "evaluate",
           "feature_entry", "hull_entry", "reconstruct", "respread_message", "track", "train",
           "unjoined_actions"]

# The capture volume of the synthetic studio (subject on a treadmill at the origin); a real
# capture states its own in capture.json ("volume": [[xmin, ymin, zmin], [xmax, ymax, zmax]]).
DEFAULT_VOLUME = ((-1.1, -1.1, 0.0), (1.1, 1.1, 2.2))

# The code format versions of the cached stages: bump one when its stage computes or stores
# something else, and every entry made before is recomputed.
HULL_VERSION = 1
FEATURES_VERSION = 2  # 2: features.npz keeps its subject scale

# A grid beyond this many voxels is refused before any work (the carver's tables would not
# fit in memory, nor its int32 offsets): 10^8 voxels is a 4.7 mm voxel in the studio's 2.2 m
# cube.
MAX_VOXELS = 100_000_000

# Per-frame evidence warnings shown before the summary (a long capture with no subject in
# view would print a line per frame).
_WARN_FRAMES = 10

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- reconstruct
def capture_volume(cap: Capture, settings: ReconSettings) -> tuple:
    """The carving volume: the settings', else the capture's own, else the studio default."""
    if settings.volume is not None:
        return tuple(map(tuple, settings.volume))
    if "volume" in cap.meta:
        return tuple(map(tuple, cap.meta["volume"]))
    return DEFAULT_VOLUME


def capture_grid(cap: Capture, settings: ReconSettings) -> Grid:
    """The voxel grid of the carving volume (refused when larger than ``MAX_VOXELS``)."""
    lo, hi = (np.array(v, dtype=np.float64) for v in capture_volume(cap, settings))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise CaptureError(f"{cap.root}: the carving volume {lo.tolist()}..{hi.tolist()} is "
                           "not a box with min < max")
    n = np.prod(np.ceil((hi - lo) / settings.voxel))
    if n > MAX_VOXELS:
        raise CaptureError(f"{cap.root}: a {settings.voxel * 1000:g} mm voxel gives a grid of "
                           f"{n:.3g} voxels, too large (at most {MAX_VOXELS:.0e}); use a larger "
                           "--voxel")
    return Grid.around(lo, hi, settings.voxel)


def check_geometry(cap: Capture, settings: ReconSettings) -> None:
    """The rig can carve the volume (issue 13): every camera sees the carving volume, and
    the tolerance is below the number of cameras. A camera that sees none of it (behind it,
    too far, wrong units) would silently carve nothing; a tolerance of n cameras keeps every
    voxel."""
    n = len(cap.cameras)
    if settings.tolerance >= n:
        raise CaptureError(f"{cap.root}: --tolerance {settings.tolerance} with {n} cameras keeps "
                           f"every voxel; it must be below the number of cameras")
    lo, hi = capture_volume(cap, settings)
    inside = [c.name for c in cap.cameras if np.all((c.center > lo) & (c.center < hi))]
    if inside:
        # a studio camera looks at the volume from outside; one within it is mis-scaled
        # (t in mm read as m, issue 13) or mis-placed
        raise CaptureError(f"{cap.calibration_path}: camera(s) {inside} sit inside the carving "
                           f"volume {[list(lo), list(hi)]}; check the file's units and t")
    blind = []
    for cam in cap.cameras:
        fraction, extent = volume_coverage(cam, lo, hi)
        if fraction == 0 or extent < 2:
            why = ("behind it or outside its image" if fraction == 0
                   else f"{extent:.0f} px across in its image")
            blind.append(f"{cam.name!r} ({why})")
    if blind:
        raise CaptureError(f"{cap.calibration_path}: camera(s) {', '.join(blind)} do not see the "
                           f"carving volume {[list(lo), list(hi)]}; check their R, t and the "
                           "file's units, or capture.json's 'volume'")


def warn_evidence(cap: Capture, ev: HullEvidence) -> None:
    """A warning per frame whose hull is empty, fills the grid or touches the volume's
    boundary (the first few of each), and a summary."""
    if ev.ok:
        return
    kinds = (("empty", ev.empty, "the hull is empty (no subject in some view?)"),
             ("full", ev.full, "the hull fills most of the grid (the views do not carve it)"),
             ("boundary", ev.boundary,
              "the hull touches the volume's boundary (the subject leaves the volume?)"))
    for _, frames, what in kinds:
        for i in frames[:_WARN_FRAMES]:
            log.warning("%s: frame %d: %s", cap.root, i, what)
    log.warning("%s: of %d hulls, %s", cap.root, ev.n_frames,
                ", ".join(f"{len(f)} {name}" + (f" (frames {list(f[:20])})" if f else "")
                          for name, f, _ in kinds))


def hull_entry(cap: Capture, settings: ReconSettings = DEFAULT_RECON,
               skip_bad_frames: bool = False) -> cache.Entry:
    """The cache entry of the hulls: the settings (volume resolved), ``skip_bad_frames`` and
    the capture's calibration, frames and backgrounds."""
    key = asdict(settings) | {"volume": [list(v) for v in capture_volume(cap, settings)],
                              "skip_bad_frames": bool(skip_bad_frames)}
    return cache.entry(cap, "hull", version=HULL_VERSION, settings=key,
                       inputs=cache.capture_inputs(cap))


def _read_frames(cap: Capture, skip_bad_frames: bool
                 ) -> Iterator[tuple[int, dict[str, np.ndarray] | None, str | None]]:
    """(index, images, None) per frame; a missing or unreadable view raises, or with
    ``skip_bad_frames`` gives (index, None, its error)."""
    for i in range(cap.n_frames):
        try:
            images = cap.frame(i)
        except (OSError, ValueError) as exc:
            if not skip_bad_frames:
                raise
            yield i, None, str(exc)
            continue
        yield i, images, None


def _saving_silhouettes(frames: Iterator[HullFrame], folder: Path) -> Iterator[HullFrame]:
    """Pass the frames on, writing each one's silhouettes into the cache entry."""
    for f in frames:
        if f.masks is not None:
            save_silhouettes(folder, f.index, f.masks)
        yield f


def reconstruct(cap: Capture, settings: ReconSettings = DEFAULT_RECON, rrd: Path | None = None,
                skip_bad_frames: bool = False, progress: bool = True,
                force: bool = False) -> HullSet:
    """Silhouettes and visual hulls of every frame (issue 3), cached in the capture.

    A frame whose views are missing or unreadable raises an error naming the frame and the
    camera, or is skipped (an empty hull, listed in ``bad_frames``) with ``skip_bad_frames``.
    ``rrd``: record the frames (of the cached result too); ``force``: recompute.
    """
    return _reconstruct(cap, settings, rrd, skip_bad_frames, progress, force)[1]


def _reconstruct(cap: Capture, settings: ReconSettings, rrd: Path | None, skip_bad_frames: bool,
                 progress: bool, force: bool) -> tuple[cache.Entry, HullSet]:
    if cap.n_frames == 0:
        raise CaptureError(f"{cap.root / 'capture.json'}: n_frames is 0, nothing to reconstruct")
    check_geometry(cap, settings)
    grid = capture_grid(cap, settings)
    sweep_stale(cap.root / "derived")
    where = hull_entry(cap, settings, skip_bad_frames)
    silhouettes = where.file("silhouettes")

    def compute() -> Iterator[HullFrame]:
        backgrounds = {c.name: cap.background(c.name) for c in cap.cameras}
        frames = carve_frames(_read_frames(cap, skip_bad_frames), cap.cameras, backgrounds,
                              grid, settings)
        return _saving_silhouettes(frames, silhouettes)

    stage = cache.Stage("hulls.npz", compute, lambda frames: collect_hulls(frames, grid),
                        replay_hulls, save_hulls, load_hulls)
    observers: list[Observer] = [ProgressBar(f"reconstruct {Path(cap.root).name}",
                                             enabled=progress)]
    if rrd is not None:
        observers.append(ReconstructRecording(rrd, cap, grid, silhouettes))
    hulls = cache.run(where, stage, observers, total=cap.n_frames, force=force)
    warn_evidence(cap, hull_evidence(hulls))
    return where, hulls


# --------------------------------------------------------------------------- describe
def feature_entry(cap: Capture, hulls: cache.Entry, feature: str,
                  camera: str | None, volume_norm: str = DEFAULT_VOLUME_NORM) -> cache.Entry:
    """The cache entry of the features made from the hull entry ``hulls``."""
    key: dict[str, Any] = {"feature": feature}
    if feature == "shape-context":
        key["camera"] = camera
    else:
        key["volume_norm"] = volume_norm
    return cache.entry(cap, "features", version=FEATURES_VERSION, settings=key,
                       inputs={"hull": hulls.digest})


def describe(cap: Capture, recon: ReconSettings = DEFAULT_RECON, feature: str = "volume",
             camera: str | None = None, rrd: Path | None = None, progress: bool = True,
             force: bool = False, skip_bad_frames: bool = False,
             volume_norm: str = DEFAULT_VOLUME_NORM) -> tuple[FeatureSet, HullSet]:
    """Features of every frame (issue 4), cached beside the hulls; and the hulls.

    ``feature``: one of ``registry.FEATURE_TYPES``; ``camera``: the shape contexts' view
    (the first camera by default); ``force`` recomputes the features, not the hulls.
    ``volume_norm``: the volume descriptor's units, ``descriptors.volume.VOLUME_NORMS``:
    "stature" (default: heights, distances and counts in units of the capture's own subject,
    issue 11 §2, its height from the top of the head), "subject" (its height from the
    hull's extent) or "metric" (the paper's descriptor).
    """
    if volume_norm not in VOLUME_NORMS:
        raise UserError(f"unknown volume normalization {volume_norm!r}; one of {VOLUME_NORMS}")
    if feature not in registry.FEATURE_TYPES:
        raise UserError(f"unknown feature {feature!r}; choose one of {registry.FEATURE_TYPES}")
    camera = camera or cap.cameras[0].name
    if camera not in cap.camera_names:
        raise UserError(f"{cap.root}: no camera {camera!r} (cameras: {cap.camera_names})")
    hull_where, hulls = _reconstruct(cap, recon, None, skip_bad_frames, progress, False)
    if not any(len(b) for b in hulls.body):
        raise CaptureError(f"{cap.root}: no evidence to describe: all {len(hulls)} hulls are "
                           "empty (is the subject in view of the cameras, are the backgrounds "
                           "right?)")
    where = feature_entry(cap, hull_where, feature, camera, volume_norm)

    scale: np.ndarray | None = None  # the subject scale, once, when the features are computed

    def compute():
        nonlocal scale
        if feature == "volume":
            if volume_norm in SCALE_RULES:
                scale = np.asarray(hull_scale(hulls, volume_norm))
            return volume_frames(hulls, volume_norm, scale)
        silhouettes = hull_where.file("silhouettes")
        return shape_context_frames((i, load_silhouette(silhouettes, i, camera))
                                    for i in range(len(hulls)))

    def collect(frames) -> FeatureSet:
        return replace(collect_features(feature, frames, camera), scale=scale)

    stage = cache.Stage("features.npz", compute, collect, replay_features, save_features,
                        load_features)
    observers: list[Observer] = [ProgressBar(f"describe {Path(cap.root).name}",
                                             enabled=progress)]
    if rrd is not None:
        observers.append(DescribeRecording(rrd, cap))
    return cache.run(where, stage, observers, total=len(hulls), force=force), hulls


# --------------------------------------------------------------------------- train
def _training_action(name: str, captures: Sequence[Path], recon: ReconSettings, feature: str,
                     camera: str | None, progress: bool,
                     volume_norm: str = DEFAULT_VOLUME_NORM) -> TrainingAction:
    """An action's training captures (one per clip) joined as one action, features raw."""
    parts = []
    for capture in captures:
        cap = Capture.open(capture)
        motion = cap.motion()
        if motion is None:
            raise UserError(f"{capture}: action {name!r} has no mocap ground truth "
                             "(mocap/motion.npz); a training capture needs it")
        fs, hulls = describe(cap, recon, feature=feature, camera=camera, progress=progress,
                             volume_norm=volume_norm)
        parts.append((cap.cameras, motion, fs, hulls))
    return join_clips(name, parts, [str(c) for c in captures],
                      volume_norm=volume_norm if feature == "volume" else None)


VIEW_CODEBOOK_EVERY = 10
"""Shape contexts per camera's scoring codebook: every 10th (``_choose_view``)."""


def _fit_codebook(loaded: Mapping[str, TrainingAction], seed: int, every: int = 1) -> Codebook:
    """The shape contexts' codebook of a new bank: k-means over every training frame's
    contexts (``every`` > 1: every ``every``-th of them, for a quicker codebook)."""
    contexts = np.concatenate([t.features.contexts.reshape(-1, t.features.contexts.shape[-1])
                               for t in loaded.values()])
    return Codebook.fit(contexts[::every], k=100, seed=seed)


def _choose_view(actions: Mapping[str, Path | Sequence[Path]], load, seed: int
                 ) -> tuple[str, dict[str, float], dict[str, TrainingAction]]:
    """The camera of a new shape-context bank (``tools.view_choice``) and its training
    material: every camera that all training captures have is described and scored on the
    training frames alone, each with a codebook of every ``VIEW_CODEBOOK_EVERY``-th
    context (k-means on all of them, for 8 cameras, would take several times the bank's own
    training); the bank's codebook is then fitted on all of the chosen view's. ``load(name,
    captures, camera)`` is ``_train``'s loader of an action's training material."""
    names = [Capture.open(c).camera_names for caps in actions.values() for c in _paths(caps)]
    cameras = [c for c in names[0] if all(c in other for other in names[1:])]
    if not cameras:
        raise UserError(f"the training captures share no camera (cameras: {names}); shape "
                        "contexts need one view in all of them")
    material, features = {}, {}
    for cam in cameras:
        material[cam] = {n: load(n, caps, cam) for n, caps in actions.items()}
        book = _fit_codebook(material[cam], seed, every=VIEW_CODEBOOK_EVERY)
        features[cam] = np.concatenate([action_data(t, book).features
                                        for t in material[cam].values()])
    # the poses are the same in every view: take them, and the clips, from the first
    taken = list(material[cameras[0]].values())
    skeleton = taken[0].motion.skeleton
    positions = np.concatenate([pose_frame_positions(t.motion, skeleton) for t in taken])
    clips, frames = clip_frame_ids([n for t in taken for n in t.clip_lengths])
    best, scores = choose_view(features, positions, clips, frames)
    log.info("shape contexts of camera %s, the one that tells the training poses apart best "
             "(pose of the feature-nearest training frame, RMS mm: %s)", best,
             ", ".join(f"{c} {v:.1f}" for c, v in scores.items()))
    return best, scores, material[best]


def _paths(captures: Path | str | Sequence[Path | str]) -> list[Path]:
    """An action's training captures as a list: one capture or several."""
    return [Path(captures)] if isinstance(captures, (str, Path)) else [Path(c) for c in captures]


def _capture_list(captures) -> list[str]:
    return [str(c.resolve()) for c in _paths(captures)]


def _bank_recon(bank) -> ReconSettings | None:
    """The reconstruction settings the bank's features were made with (None: not recorded)."""
    rs = bank.settings.get("recon")
    if not rs:
        return None
    rs = dict(rs)
    if rs.get("volume") is not None:
        rs["volume"] = tuple(map(tuple, rs["volume"]))
    return ReconSettings(**rs)


def train(actions: Mapping[str, Path | Sequence[Path]], out: Path, kind: str = "independent",
          feature: str = "volume", recon: ReconSettings = DEFAULT_RECON, add: bool = False,
          iters: int | None = None, seed: int = 0, rrd: Path | None = None,
          progress: bool = True, camera: str | None = None, volume_norm: str = DEFAULT_VOLUME_NORM,
          overwrite: bool = False, pose_weight: float | None = None):
    """Train (or extend, ``add``) a model bank from training captures per action (Sec. 4.4).

    ``out`` is locked for the whole run (``tools.io.lock.bank_lock``): a second writer of the
    same bank is told at once (``LockedError``). A bank already at ``out`` is extended with
    ``add``, replaced with ``overwrite``, and otherwise an ``OutputExistsError`` (before any
    work). Temp files of a killed writer beside and in ``out`` are swept first.
    ``pose_weight``: the pose block of the bank's Eq. 1 normalization
    (``descriptors.normalize``; None: 0 for a new bank, the bank's own with ``add``).
    """
    out = Path(out)
    if kind not in registry.BANK_KINDS:
        raise ValueError(f"unknown bank kind {kind!r}; one of {registry.BANK_KINDS}")
    if add and overwrite:
        raise ValueError("train: --add and --overwrite exclude each other")
    with bank_lock(out):
        sweep_stale(out.parent)
        sweep_stale(out)
        if not (add or overwrite) and out.is_dir() and any(out.iterdir()):
            what = "a bank" if (out / MANIFEST).is_file() else "a non-empty folder"
            raise OutputExistsError(f"{out}: {what} is there already; pass --add to add "
                                    "actions to it or --overwrite to replace it")
        return _train(actions, out, kind, feature, recon, add, iters, seed, rrd, progress,
                      camera, volume_norm, pose_weight)


def _train(actions: Mapping[str, Path | Sequence[Path]], out: Path, kind: str, feature: str,
           recon: ReconSettings, add: bool, iters: int | None, seed: int, rrd: Path | None,
           progress: bool, camera: str | None, volume_norm: str,
           pose_weight: float | None = None):
    """The body of ``train`` (the bank locked).

    The bank's settings remember each action's captures, the reconstruction settings and the
    shape-context camera, so that ``--add`` can rebuild the earlier actions' training data
    (their features come from the captures' caches) and tracking uses the same features.
    Returns the bank, written to ``out``; ``rrd`` records its latents and interpolated paths.
    ``volume_norm``: the volume descriptor's units (``describe``), kept in the bank's
    settings so that tracking describes the test capture the same way; ``--add`` keeps the
    bank's.
    """
    if kind not in registry.BANK_KINDS:
        raise UserError(f"unknown bank kind {kind!r}; one of {registry.BANK_KINDS}")
    bank = load_bank(out, expect_feature_type=feature) if add else None
    if bank is not None:
        own = _bank_recon(bank)
        if own is not None and recon not in (own, DEFAULT_RECON):
            # asked for other settings than the bank's: the new model would learn other features
            raise UserError(f"{out}: --add trains with the bank's reconstruction settings "
                             f"({own}), not {recon}")
        recon = own or recon
        if camera is not None and bank.settings.get("camera", camera) != camera:
            raise UserError(f"{out}: the bank's camera is {bank.settings['camera']!r}, not "
                             f"{camera!r}")
        camera = bank.settings.get("camera", camera)
        if pose_weight is not None and pose_weight != bank.normalizer.pose_weight:
            raise UserError(f"{out}: the bank's pose weight is {bank.normalizer.pose_weight:g}, "
                            f"not {pose_weight:g} (--add keeps the bank's normalization)")
        volume_norm = bank_volume_norm(bank)
        clash = sorted(set(actions) & set(bank.actions))
        if clash:
            raise UserError(f"{out}: the bank already has action(s) {clash}")
    codebook = Codebook.from_dict(bank.codebook) if bank is not None and bank.codebook else None

    def load(name: str, captures, view: str | None = camera) -> TrainingAction:
        return _training_action(name, _paths(captures), recon, feature, view, progress,
                                volume_norm)

    camera_scores = None
    if feature == "shape-context" and bank is None and camera is None:
        camera, camera_scores, loaded = _choose_view(actions, load, seed)
    else:
        loaded = {n: load(n, p) for n, p in actions.items()}
    previous = ({n: load(n, p) for n, p in bank.settings["captures"].items()}
                if bank is not None else {})
    if feature == "shape-context" and codebook is None:
        codebook = _fit_codebook(loaded, seed)
    interpolated: list[tuple] = []
    on_path = (lambda *p: interpolated.append(p)) if rrd is not None else None
    fn = path_feature_fn(feature, recon.voxel, previous | loaded, codebook, on_path)
    data = [action_data(t, codebook) for t in loaded.values()]
    factory = training_bars(progress)
    if bank is not None:
        earlier = [action_data(previous[n], codebook) for n in bank.actions]
        for d in data:
            bank = add_action(bank, d, fn, previous=earlier, progress=factory)
            earlier.append(d)
            bank.settings["captures"][d.name] = _capture_list(actions[d.name])
    else:
        config = GPDMConfig(seed=seed) if iters is None else GPDMConfig(seed=seed, max_iter=iters)
        bank = build_bank(data, kind=kind, feature_type=feature, path_feature_fn=fn,
                          gpdm_config=config,
                          codebook=codebook.to_dict() if codebook is not None else None,
                          progress=factory,
                          normalizer=(None if pose_weight is None
                                      else FeatureNormalizer(pose_weight=pose_weight)))
        bank.settings["captures"] = {n: _capture_list(p) for n, p in actions.items()}
        bank.settings["recon"] = asdict(recon)
        bank.settings["camera"] = next(iter(loaded.values())).camera.name
        if camera_scores is not None:
            bank.settings["camera_scores"] = camera_scores
        if feature == "volume":
            bank.settings["volume_norm"] = volume_norm
    if feature == "volume" and volume_norm in SCALE_RULES:
        bank.settings["subject_scales"] = (dict(bank.settings.get("subject_scales", {}))
                                           | _clip_scales(loaded, actions))
        for msg in odd_training_sizes(bank.settings["subject_scales"]):
            log.warning("%s", msg)
    unjoined = unjoined_actions(bank)
    if unjoined is not None:
        log.warning("%s: %s", out, unjoined)
    save_bank(bank, out)
    if rrd is not None:
        log_bank(bank, rrd, interpolated)
    return bank


def unjoined_actions(bank: ModelBank) -> str | None:
    """The warning for an independent bank whose actions the transition paths do not all join
    (``portal_groups``; None when they do): M4, all of whose particles sit in one model,
    cannot switch between the groups; M3 re-spreads and M5 keeps particles in every model."""
    if bank.kind != "independent" or len(bank.models) < 2:
        return None
    groups = portal_groups(len(bank.models), bank.portals)
    if len(groups) < 2:
        return None
    names = " | ".join(", ".join(bank.actions[m] for m in g) for g in groups)
    return (f"the transition paths join the actions only in groups ({names}): no pair of "
            f"frames of two groups is alike enough for an end point, or no path between them "
            f"passed P2, so M4 cannot switch from one group to another")


def _clip_scales(loaded: Mapping[str, TrainingAction],
                 actions: Mapping[str, Path | Sequence[Path]]) -> dict[str, list[float]]:
    """The subject scale (H, R, N) of every training capture, by its resolved path: what the
    bank's features are in units of, for ``subject_size_warning``."""
    out = {}
    for name, ta in loaded.items():
        starts = np.cumsum((0, *ta.clip_lengths[:-1]))
        for capture, start in zip(_capture_list(actions[name]), starts):
            out[capture] = [float(v) for v in ta.scales[start]]
    return out


SIZE_RANGE = (0.8, 1.25)
"""A subject height within this ratio of the training subjects' (for a training capture: of
their median) needs no warning."""


def odd_training_sizes(scales: Mapping[str, Sequence[float]]) -> list[str]:
    """Messages for the training captures whose subject height lies outside ``SIZE_RANGE``
    times the median over the bank's captures: a subject that never stands up in its
    capture (a floor exercise, a whole clip of bending) gets its features in units of a
    height it does not have."""
    med = float(np.median([v[0] for v in scales.values()]))
    return [f"{c}: the subject's height in this training capture is {v[0]:.2f} m (the top of "
            f"the head over its frames), against a median of {med:.2f} m over the bank's "
            "captures; if the subject never stands up in it, its features are in the wrong "
            "units (train it with a capture that includes standing frames)"
            for c, v in scales.items()
            if not SIZE_RANGE[0] * med <= v[0] <= SIZE_RANGE[1] * med]


def subject_size_warning(bank, scale: Sequence[float] | None,
                         where: str | Path) -> str | None:
    """A message when a capture's subject height (``scale[0]``: its features' subject scale,
    ``FeatureSet.scale``) lies outside ``SIZE_RANGE`` times the bank's training subjects'
    heights, or None. The subject-normalized features are in units of that height: a capture whose
    subject never stands up (a floor exercise) or a subject of another size gives features
    the bank never saw, and the track says nothing of it."""
    norm = bank.settings.get("volume_norm")
    scales = bank.settings.get("subject_scales")
    if bank.feature_type != "volume" or norm not in SCALE_RULES or not scales or scale is None:
        return None
    h = float(scale[0])
    lo, hi = (f(v[0] for v in scales.values()) for f in (min, max))
    if SIZE_RANGE[0] * lo <= h <= SIZE_RANGE[1] * hi:
        return None
    return (f"{where}: the subject's height in this capture is {h:.2f} m (the top of the head "
            f"over its frames), the bank's training subjects' {lo:.2f}-{hi:.2f} m; the features "
            "are in units of it, so a subject that never stands up in the capture, or one of "
            "another size, is tracked on features unlike the bank's")


# --------------------------------------------------------------------------- track
def _track_recon(bank, bank_dir: Path,
                 requested: ReconSettings | Mapping[str, Any] | None) -> ReconSettings:
    """The bank's reconstruction settings; ``requested`` (settings, or some of their fields)
    must agree with them: features made otherwise would not be the ones the bank learned."""
    own = _bank_recon(bank)
    if own is None:
        log.warning("%s: the bank does not record its reconstruction settings; tracking "
                    "assumes %s", bank_dir, "the requested ones" if requested else "the defaults")
    if requested is None:
        return own or DEFAULT_RECON
    asked = asdict(requested) if isinstance(requested, ReconSettings) else dict(requested)
    unknown = sorted(set(asked) - {f.name for f in fields(ReconSettings)})
    if unknown:
        raise UserError(f"unknown reconstruction setting(s) {unknown}")
    if own is None:  # a bank that does not say: the caller's settings are all there is
        return replace(DEFAULT_RECON, **asked)
    differ = {k: v for k, v in asked.items() if v != getattr(own, k)}
    if differ:
        have = ", ".join(f"{k} {getattr(own, k)!r}" for k in differ)
        got = ", ".join(f"{k} {v!r}" for k, v in differ.items())
        raise UserError(f"{bank_dir}: the bank was trained on features made with {have}; "
                         f"track uses the bank's reconstruction settings, not {got}")
    return own


def bank_volume_norm(bank) -> str:
    """The volume descriptor's units a bank was trained with; a bank that does not say is
    older than the subject normalization, so "metric" (said in a warning)."""
    if "volume_norm" not in bank.settings and bank.feature_type == "volume":
        log.warning("the bank does not record its volume normalization: it is older than the "
                    "subject normalization, so 'metric' is assumed")
    return str(bank.settings.get("volume_norm", "metric"))


def capture_features(cap: Capture, bank, recon: ReconSettings, progress: bool = True
                     ) -> tuple[np.ndarray, HullSet, np.ndarray | None]:
    """(T, F) raw features of a capture in the bank's feature type, its hulls, and the
    subject scale (H, R, N) of subject-normalized volume features (else None)."""
    camera = bank.settings.get("camera")
    if bank.feature_type == "shape-context":
        # the bank learned one view's contours: another camera's would be other features
        # (issue 13: a missing camera used to be replaced by the first, without a word)
        if not camera:
            raise CaptureError("the shape-context bank does not say which camera it learned; "
                               "retrain it")
        if camera not in cap.camera_names:
            raise CaptureError(f"{cap.root}: the bank's shape contexts are of camera {camera!r}, "
                               f"which this capture does not have (cameras: "
                               f"{cap.camera_names})")
    else:
        camera = None  # volume features are of all views: the camera plays no part
    fs, hulls = describe(cap, recon, feature=bank.feature_type, camera=camera,
                         progress=progress, volume_norm=bank_volume_norm(bank))
    if bank.feature_type == "volume":
        return fs.values, hulls, fs.scale
    return fs.bof(Codebook.from_dict(bank.codebook)), hulls, None


def default_track_path(capture: Path, bank_dir: Path, method: str, particles: int,
                       seed: int, heading: str = "fixed",
                       tracker: Mapping[str, Any] | None = None, oracle: bool = False) -> Path:
    """Where ``hulltrack track`` writes a track without ``--out``: in the capture, one folder
    per bank, method, particles, seed and filter settings (a tracked heading, ``tracker``
    settings other than the defaults or the oracle-selection track get folders of their
    own)."""
    cap = Capture.open(capture)
    key = {"bank": str(Path(bank_dir).resolve()), "method": method, "particles": particles,
           "seed": seed}
    if heading != "fixed":
        key["heading"] = heading
    if oracle:
        key["oracle"] = True
    if tracker:
        key["tracker"] = dict(sorted(tracker.items()))
    return cap.derived("track", key) / "track.npz"


def tracker_config(particles: int, heading: str = "fixed",
                   tracker: Mapping[str, Any] | None = None) -> TrackerConfig:
    """The filter's settings of a track: ``TrackerConfig`` with the particles, the heading
    and the ``tracker`` fields given (the rest its defaults); an unknown key or a bad value
    is a ``UserError`` naming it."""
    try:
        return TrackerConfig(**({"n_particles": particles, "heading": heading}
                                | dict(tracker or {})))
    except (TypeError, ValueError) as exc:
        raise UserError(f"tracker settings {dict(tracker or {})}: {exc}") from None


def _load_compared(paths: Sequence[Path]) -> list[TrackResult]:
    """The readable ones of other tracks of a capture (a missing one is not an error)."""
    out = []
    for p in paths:
        try:
            out.append(load_track(p))
        except (OSError, ValueError):
            continue
    return out


def _oracle_models(cap: Capture, bank, labels: Sequence[str] | None = None) -> np.ndarray:
    """(T,) the model of each frame's true action (-1 where the bank has no such model), by
    ``labels`` (None: the capture's)."""
    if bank.kind != "independent":
        raise UserError("the oracle-selection track needs an independent bank (one model per "
                         f"action), this one is {bank.kind!r}")
    if labels is None:
        motion = cap.motion()
        labels = cap.labels or (motion.labels if motion is not None else None)
    elif len(labels) != cap.n_frames:
        raise ValueError(f"{cap.root}: {len(labels)} oracle labels for {cap.n_frames} frames")
    if not labels:
        raise UserError(f"{cap.root}: the oracle-selection track needs per-frame action labels "
                         "(capture.json 'labels' or the mocap's)")
    index = {m.name: k for k, m in enumerate(bank.models)}
    hold = np.array([index.get(a, -1) for a in labels], dtype=np.int64)
    if not np.any(hold >= 0):
        raise UserError(f"{cap.root}: the oracle-selection track holds each frame's labelled "
                         f"action, but no label ({', '.join(sorted(set(labels)))}) names a "
                         f"model of the bank ({', '.join(index)})")
    return hold


def track(capture: Path, bank_dir: Path, method: str = "M5", particles: int = 500, seed: int = 0,
          recon: ReconSettings | Mapping[str, Any] | None = None, out: Path | None = None,
          rrd: Path | None = None, progress: bool = True, compare: Sequence[Path] = (),
          keep_particles: bool | None = None, oracle: bool = False,
          height: float | None = None, heading: str = "fixed",
          tracker: Mapping[str, Any] | None = None,
          oracle_labels: Sequence[str] | None = None) -> TrackResult:
    """Track a capture with a bank (Sec. 4.1); returns the TrackResult.

    The features are computed with the bank's own reconstruction settings, so that the
    observed and the learned features agree; ``recon`` (settings, or some of their fields)
    that differ from the bank's are an error. ``out``: also write the track there with its
    sidecar ``.json`` (capture, bank, method, particles, seed). ``compare``: other tracks of
    the same capture whose per-frame errors go into the recording too (the demo's Figure
    14). ``keep_particles``: keep every frame's particles in the result (default: when
    recording). ``oracle``: the error budget's oracle-selection track (issue 11 §1): the
    particles are held in the model of each frame's true action (``oracle_labels``, None: the
    capture's labels; a frame whose action has no model in the bank is tracked as the method
    does).
    The track file also holds the motion in the world (``tools/world_motion.py``: root
    trajectory from the hulls, heading, the subject's skeleton, fps; ``height``: the
    subject's standing height in metres when the capture has no mocap, else the hull's).
    A capture without mocap tracks and records as one with it, less the truth.
    ``heading``: "track" follows a subject who faces any way or turns (``tracker.heading``,
    volume banks), "fixed" (the paper's) assumes the training captures' heading.
    ``tracker``: further ``TrackerConfig`` fields (``tracker_config``), e.g. the paper's
    literal ``{"sharpness": 1}``.
    """
    if method not in registry.METHODS:
        raise UserError(f"unknown method {method!r}; one of {list(registry.METHODS)}")
    config = tracker_config(particles, heading, tracker)
    try:
        return _track(capture, bank_dir, method, config, seed, recon, out, rrd, progress,
                      compare, keep_particles, oracle, height, oracle_labels)
    except BaseException:
        if out is not None and Path(out).parent.parent.name == "derived":
            # the default track folder made for this run (default_track_path)
            cache.discard_incomplete(Path(out).parent, Path(out).name)
        raise


def _track(capture, bank_dir, method, config, seed, recon, out, rrd, progress, compare,
           keep_particles, oracle, height, oracle_labels=None) -> TrackResult:
    """The body of ``track``."""
    cap = Capture.open(capture)
    with bank_lock(bank_dir, wait=True, shared=True):  # not while a train rewrites it
        bank = load_bank(bank_dir)
    need = registry.METHOD_BANK_KIND[method]
    if bank.kind != need:
        raise UserError(f"{bank_dir}: method {method} needs a {need!r} bank, this one is "
                         f"{bank.kind!r} (hulltrack train --kind {need})")
    recon = _track_recon(bank, Path(bank_dir), recon)
    raw, hulls, scale = capture_features(cap, bank, recon, progress)
    blind = frames_without_evidence(hulls, raw)
    if len(blind) == len(raw):
        raise CaptureError(f"{cap.root}: no evidence to track: all {len(raw)} frames have an "
                           "empty hull or zero features (is the subject in view of the cameras, "
                           "are the backgrounds right?)")
    if len(blind):
        log.warning("%s: %d of %d frames have no evidence (empty hull or zero features): %s; "
                    "the track follows the dynamics alone there", cap.root, len(blind),
                    len(raw), blind[:20].tolist())
    size = subject_size_warning(bank, scale, cap.root)
    if size:
        log.warning("%s", size)
    hold = _oracle_models(cap, bank, oracle_labels) if oracle else None
    bar = ProgressBar(f"track {method}", enabled=progress)
    keep = rrd is not None if keep_particles is None else keep_particles
    try:
        result = run_filter(bank, raw, method=method,
                            config=config, seed=seed,
                            progress=bar.tick, keep_particles=keep, oracle=hold)
    finally:
        bar.finish()
    world = world_track(result, hulls, cap.fps, cap.motion(), height)
    if out is not None:
        save_track_with_sidecar(result, Path(out), {
            "capture": str(Path(capture).resolve()), "bank": str(Path(bank_dir).resolve()),
            "method": method, "particles": config.n_particles, "seed": seed,
            "tracker": _changed_settings(config), **({"oracle": True} if oracle else {}),
            "frames_without_evidence": blind.tolist()}, world)
    if rrd is not None:
        log_track(cap, bank, result, hulls, rrd, compare=_load_compared(compare),
                  progress=progress, world=world, features=raw,
                  silhouettes=hull_entry(cap, recon).file("silhouettes"))
    return result


def _changed_settings(config: TrackerConfig) -> dict:
    """The ``TrackerConfig`` fields that differ from the defaults (the sidecar's record)."""
    default = TrackerConfig().to_dict()
    return {k: v for k, v in config.to_dict().items()
            if k != "n_particles" and v != default[k]}


def save_track_with_sidecar(result: TrackResult, out: Path, meta: dict,
                            world: WorldTrack | None = None) -> None:
    """The track file and its sidecar ``.json``, committed together: the sidecar records the
    track file's sha256 and is renamed into place first, so an interrupted write leaves a
    pair that ``evaluate`` recognizes as not belonging together, never a silent mismatch."""
    out.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(out.parent)
    with atomic_path(out) as tmp:
        save_track(result, tmp, world)
        write_json(out.with_suffix(".json"), {**meta, "track_sha256": cache.file_sha256(tmp)})


def respread_message(result: TrackResult) -> str | None:
    """A line saying at which frames the particles were re-spread, None if at none."""
    if not result.respread.any():
        return None
    return (f"track {result.method}: particles re-spread at {int(result.respread.sum())} "
            f"frame(s): {np.flatnonzero(result.respread)[:20].tolist()}")


# --------------------------------------------------------------------------- evaluate
def evaluate(track: Path | TrackResult, capture: Capture | Path | None = None, *,
             budget: bool = False, bank: Path | None = None, rrd: Path | None = None) -> dict:
    """RMS joint error (mm, root-relative, test subject's skeleton), per action, and the
    fraction of frames whose selected model is the true action (all frames, and away from
    transitions: 15 frames either side).

    ``track``: a track file (its sidecar names the capture and the bank), or a TrackResult
    with its ``capture``. ``budget``: also the track's error budget, ``report["budget"]``
    (``tracker.budget.track_budget``); a TrackResult's needs its ``bank`` folder too.
    ``rrd``: a rerun recording of the budget frame by frame (``recordings.log_budget``; needs
    ``budget``).
    """
    if rrd is not None and not budget:
        raise UserError(f"{rrd}: the recording is of the error budget: add --budget")
    meta: dict = {}
    if isinstance(track, TrackResult):
        if capture is None:
            raise ValueError("evaluate: a TrackResult needs its capture")
        if budget and bank is None:
            raise ValueError("evaluate: the budget of a TrackResult needs its bank")
        result, name, blind = track, None, []
    else:
        path = Path(track)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such track file")
        meta_path = path.with_suffix(".json")
        if not meta_path.exists():
            raise FileNotFoundError(f"{meta_path}: the track's sidecar (capture, bank) is missing")
        meta = read_json(meta_path, "track sidecar")
        if not isinstance(meta, dict) or "capture" not in meta:
            raise CaptureError(f"{meta_path}: not a track sidecar (no 'capture')")
        digest = meta.get("track_sha256")
        if digest is not None and cache.file_sha256(path) != digest:
            raise CaptureError(f"{path}: the track and its sidecar {meta_path.name} do not belong "
                               "together (an interrupted write?); track again")
        blind = meta.get("frames_without_evidence") or []
        result, name = load_track(path), str(path)
        if len(blind) >= result.n_frames:
            raise CaptureError(f"{path}: the track had no evidence (all {result.n_frames} frames "
                               "without features): there is no error to report")
        if blind:
            log.warning("%s: %d of %d frames were tracked without evidence (empty hull or zero "
                        "features)", path, len(blind), result.n_frames)
        if capture is None:
            if not isinstance(meta, dict) or not isinstance(meta.get("capture"), str):
                raise UserError(f"{meta_path}: the track sidecar has no 'capture' path")
            capture = meta["capture"]
    cap = capture if isinstance(capture, Capture) else Capture.open(capture)
    truth = cap.motion()
    if truth is None:
        raise UserError(f"{cap.root}: no mocap ground truth (mocap/motion.npz) to evaluate against")
    err = pose_error(truth.skeleton, result.poses, truth.poses)
    report = {"track": name, "method": result.method, "frames": result.n_frames,
              "rms_mm": float(err.rms_mm), "per_frame_mm": err.per_frame_mm.tolist(),
              "respread_frames": int(np.sum(result.respread)),
              "frames_without_evidence": None if name is None else len(blind),
              "selection_accuracy": None, "selection_accuracy_away": None}
    if result.heading is not None:  # the tracked heading against the mocap's pelvis yaw
        herr = heading_error_deg(result.heading, truth.poses)
        report["heading_error_deg"] = {"median": float(np.nanmedian(herr)),
                                       "rms": float(np.sqrt(np.nanmean(herr ** 2))),
                                       "max": float(np.nanmax(herr))}
    labels = cap.labels or truth.labels
    if labels:
        report["per_action_rms_mm"] = per_action_rms_mm(err, labels)
        if set(labels) <= set(result.actions):
            report["selection_accuracy"] = action_accuracy(result.selected_action, labels)
            report["selection_accuracy_away"] = action_accuracy(result.selected_action, labels,
                                                                margin=15)
    if budget:
        where = name or "the track"
        if bank is None:
            if not isinstance(meta.get("bank"), str):
                raise UserError(f"{Path(track).with_suffix('.json')}: the track sidecar does "
                                "not name its bank, which the budget needs")
            bank = Path(meta["bank"])
        report["budget"] = _budget_of(result, cap, Path(bank), labels or None,
                                      meta.get("tracker") or {}, where)
        if rrd is not None:
            log_budget(report["budget"], Path(rrd), cap.fps,
                       f"{result.method} {Path(cap.root).name}", result.selected_action,
                       labels or None)
    return report


def _budget_of(result: TrackResult, cap: Capture, bank_dir: Path,
               labels: Sequence[str] | None, tracker: Mapping[str, Any], where: str) -> dict:
    """The error budget of a track on its capture (``tracker.budget.track_budget``): the
    track's bank, its features of the capture (the cached ones the track saw) and its
    filter settings (``tracker``, the sidecar's record of those that differ from the
    defaults). A tracked heading is refused: the feature optimum is of the bank's heading."""
    config = tracker_config(TrackerConfig().n_particles, tracker=tracker)
    if config.heading != "fixed" or result.heading is not None:
        raise UserError(f"{where}: the error budget is for tracks at the bank's heading; this "
                        "one tracked the heading")
    if not Path(bank_dir).is_dir():
        raise UserError(f"{where}: its bank {bank_dir} is not there (moved or deleted?); the "
                        "budget needs the bank the track was made with")
    with bank_lock(bank_dir, wait=True, shared=True):
        bank = load_bank(bank_dir)
    if not set(result.actions) <= set(bank.actions):
        raise UserError(f"{where}: its bank {bank_dir} has the actions {bank.actions}, not the "
                        f"track's {list(result.actions)} (retrained since?)")
    raw, _, _ = capture_features(cap, bank, _track_recon(bank, Path(bank_dir), None),
                                 progress=False)
    truth = cap.motion()
    return track_budget(bank, truth.skeleton, truth.poses, bank.normalize(raw), result.poses,
                        result.selected_action, labels, config)

