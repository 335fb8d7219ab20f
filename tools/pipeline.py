"""The stages in order, on a capture directory, with caching of derived results.

Each function here is the edge between the pure stages (recon/, descriptors/, motion/,
tracker/) and the files of a capture: it reads what it needs, calls the stage, writes its
result atomically under ``capture/derived/<stage>-<hash of settings>/`` and logs to rerun.
A result is reused when a later command asks for the same settings, and recomputed when they
differ.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from hulltrack.motion.skeleton import Motion, forward_kinematics, heading, remove_heading
from hulltrack.tools.io.capture import Capture
from hulltrack.tools import rrlog

# The capture volume of the synthetic studio (subject on a treadmill at the origin); a real
# capture states its own in capture.json ("volume": [[xmin, ymin, zmin], [xmax, ymax, zmax]]).
DEFAULT_VOLUME = ((-1.1, -1.1, 0.0), (1.1, 1.1, 2.2))


def _atomic_npz(path: Path, **arrays: Any) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def _atomic_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)


# --------------------------------------------------------------------------- reconstruct
@dataclass(frozen=True)
class ReconSettings:
    """Settings of the reconstruction stage; they key its cache.

    Attributes
    ----------
    voxel : voxel edge in metres (15 mm default)
    backend : "fast" (centre-projection hull) or "open3d" (Open3D's carve_silhouette)
    tolerance : a voxel survives when at most this many views see it as background
    volume : ((xmin, ymin, zmin), (xmax, ymax, zmax)) or None for the capture's own / default
    use_color : the colour cue of the silhouette extractor
    """

    voxel: float = 0.015
    backend: str = "fast"
    tolerance: int = 0
    volume: tuple | None = None
    use_color: bool = False


DEFAULT_RECON = ReconSettings()


@dataclass
class HullSet:
    """The hulls of all frames of a capture, stored sparsely as linear voxel indices.

    Attributes
    ----------
    origin, voxel, shape : the grid (origin = min corner of voxel (0, 0, 0), as recon.hull.Grid)
    body, surface : per frame the linear indices of occupied / surface voxels
    bad_frames : frames skipped (``--skip-bad-frames``) with their error messages
    """

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]
    body: list[np.ndarray]
    surface: list[np.ndarray]
    bad_frames: dict[int, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.body)

    def _points(self, idx: np.ndarray) -> np.ndarray:
        ijk = np.column_stack(np.unravel_index(idx, self.shape))
        return self.origin + (ijk + 0.5) * self.voxel

    def body_points(self, i: int) -> np.ndarray:
        """(N, 3) world centres of the occupied voxels of frame i."""
        return self._points(self.body[i])

    def surface_points(self, i: int) -> np.ndarray:
        """(N, 3) world centres of the surface voxels of frame i."""
        return self._points(self.surface[i])

    def save(self, path: Path) -> None:
        def pack(lists):
            offsets = np.cumsum([0] + [len(a) for a in lists])
            flat = np.concatenate(lists) if lists else np.zeros(0, np.int64)
            return flat.astype(np.int64), offsets

        bflat, boff = pack(self.body)
        sflat, soff = pack(self.surface)
        _atomic_npz(path, origin=self.origin, voxel=np.array(self.voxel),
                    shape=np.array(self.shape), body=bflat, body_offsets=boff,
                    surface=sflat, surface_offsets=soff,
                    bad_frames=np.array(json.dumps({str(k): v for k, v in self.bad_frames.items()})))

    @classmethod
    def load(cls, path: Path) -> HullSet:
        with np.load(path) as z:
            def unpack(flat, off):
                return [flat[off[k]:off[k + 1]] for k in range(len(off) - 1)]

            return cls(z["origin"], float(z["voxel"]), tuple(int(s) for s in z["shape"]),
                       unpack(z["body"], z["body_offsets"]),
                       unpack(z["surface"], z["surface_offsets"]),
                       {int(k): v for k, v in json.loads(str(z["bad_frames"])).items()})


def capture_volume(cap: Capture, settings: ReconSettings) -> tuple:
    """The carving volume: the settings', else the capture's own, else the studio default."""
    if settings.volume is not None:
        return tuple(map(tuple, settings.volume))
    meta = json.loads((Path(cap.root) / "capture.json").read_text())
    if "volume" in meta:
        return tuple(map(tuple, meta["volume"]))
    return DEFAULT_VOLUME


def hull_key(cap: Capture, settings: ReconSettings) -> dict:
    """The settings that key the hull cache (and, inside the features' key, theirs)."""
    return asdict(settings) | {"volume": [list(v) for v in capture_volume(cap, settings)]}


def reconstruct(cap: Capture, settings: ReconSettings = DEFAULT_RECON, rrd: Path | None = None,
                skip_bad_frames: bool = False, progress: bool = True,
                force: bool = False) -> HullSet:
    """Silhouettes and visual hulls of every frame (issue 3), cached in the capture.

    A frame whose views are missing or unreadable raises an error naming the frame and the
    camera, or is skipped (an empty hull, listed in ``bad_frames``) with ``skip_bad_frames``.
    """
    from hulltrack.recon.hull import Carver, Grid, carve_open3d, surface_voxels
    from hulltrack.recon.silhouette import SilhouetteConfig, extract_silhouette

    volume = capture_volume(cap, settings)
    folder = cap.derived("hull", hull_key(cap, settings))
    out = folder / "hulls.npz"
    if out.exists() and not force and rrd is None:
        return HullSet.load(out)
    sil_dir = folder / "silhouettes"
    grid = Grid.around(np.array(volume[0]), np.array(volume[1]), settings.voxel)
    carver = Carver(cap.cameras, grid) if settings.backend == "fast" else None
    sil_config = SilhouetteConfig(use_color=settings.use_color)
    backgrounds = {c.name: cap.background(c.name) for c in cap.cameras}
    names = [c.name for c in cap.cameras]
    body, surface, bad = [], [], {}
    motion = cap.motion() if rrd is not None else None
    truth = motion.positions() if motion is not None else None
    blueprint = rrlog.default_blueprint(names, series=("metrics",))
    with rrlog.recording(rrd, blueprint, name=f"reconstruct {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        for i in tqdm(range(cap.n_frames), desc="reconstruct", unit="frame", disable=not progress):
            try:
                images = cap.frame(i)
            except (OSError, ValueError) as exc:
                if not skip_bad_frames:
                    raise
                bad[i] = str(exc)
                body.append(np.zeros(0, np.int64))
                surface.append(np.zeros(0, np.int64))
                continue
            masks = {n: extract_silhouette(images[n], backgrounds[n], sil_config) for n in names}
            if carver is not None:
                occ = carver.carve([masks[n] for n in names], tolerance=settings.tolerance)
            else:
                occ = carve_open3d([masks[n] for n in names], cap.cameras, grid)
            surf = surface_voxels(occ)
            body.append(np.flatnonzero(occ))
            surface.append(np.flatnonzero(surf))
            _save_silhouettes(sil_dir, i, masks)
            if rec is not None:
                rrlog.set_frame(rec, i, cap.fps)
                rrlog.log_images(rec, images)
                rrlog.log_silhouettes(rec, masks)
                hs = HullSet(grid.origin, grid.voxel, grid.shape, [body[-1]], [surface[-1]])
                rrlog.log_hull(rec, hs.body_points(0), hs.surface_points(0), grid.voxel)
                rrlog.log_scalar(rec, "metrics/voxels/body", len(body[-1]))
                rrlog.log_scalar(rec, "metrics/voxels/surface", len(surface[-1]))
                if truth is not None:
                    rrlog.log_skeleton(rec, "truth", truth[i])
    hulls = HullSet(np.asarray(grid.origin, float), float(grid.voxel), tuple(grid.shape), body,
                    surface, bad)
    hulls.save(out)
    return hulls


def _save_silhouettes(folder: Path, frame: int, masks: dict[str, np.ndarray]) -> None:
    import cv2

    for name, mask in masks.items():
        d = folder / name
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{frame:06d}.tmp.png"
        cv2.imwrite(str(tmp), np.asarray(mask, np.uint8) * 255)
        tmp.replace(d / f"{frame:06d}.png")


def load_silhouette(cap: Capture, settings: ReconSettings, frame: int, camera: str,
                    folder: Path | None = None) -> np.ndarray:
    """The extracted silhouette of one view, as reconstructed (bool (H, W)); ``folder``: the
    hull cache folder when the caller has it already (``cap.derived("hull", ...)``)."""
    import cv2

    folder = cap.derived("hull", hull_key(cap, settings)) if folder is None else folder
    path = folder / "silhouettes" / camera / f"{frame:06d}.png"
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(f"{path}: silhouette of frame {frame}, camera {camera} missing; "
                                "run `hulltrack reconstruct` first")
    return img > 127


# --------------------------------------------------------------------------- describe
FEATURES = ("volume", "shape-context")


@dataclass
class FeatureSet:
    """Per-frame features of a capture before any bank-specific step.

    ``volume``: ``values`` (T, 1152) raw cylindrical volume descriptors.
    ``shape-context``: ``contexts`` (T, 200, 60) shape contexts and ``contours`` (T, 200, 2)
    their edge points in ``camera``; the bag-of-features needs the bank's codebook.
    """

    kind: str
    values: np.ndarray | None = None
    contexts: np.ndarray | None = None
    contours: np.ndarray | None = None
    camera: str | None = None

    def save(self, path: Path) -> None:
        arrays = {k: v for k, v in (("values", self.values), ("contexts", self.contexts),
                                    ("contours", self.contours)) if v is not None}
        _atomic_npz(path, kind=np.array(self.kind), camera=np.array(self.camera or ""), **arrays)

    @classmethod
    def load(cls, path: Path) -> FeatureSet:
        with np.load(path) as z:
            get = lambda k: z[k] if k in z.files else None
            return cls(str(z["kind"]), get("values"), get("contexts"), get("contours"),
                       str(z["camera"]) or None)

    def bof(self, codebook) -> np.ndarray:
        """(T, k) bag-of-features histograms of the shape contexts against ``codebook``."""
        return np.stack([codebook.feature(c) for c in self.contexts])


def describe(cap: Capture, recon: ReconSettings = DEFAULT_RECON, feature: str = "volume",
             camera: str | None = None, rrd: Path | None = None, progress: bool = True,
             force: bool = False) -> tuple[FeatureSet, HullSet]:
    """Features of every frame (issue 4), cached beside the hulls."""
    from hulltrack.descriptors.shape_context import contour_points, shape_contexts
    from hulltrack.descriptors.volume import volume_descriptor

    if feature not in FEATURES:
        raise ValueError(f"unknown feature {feature!r}; choose one of {FEATURES}")
    hulls = reconstruct(cap, recon, progress=progress)
    camera = camera or cap.cameras[0].name
    if camera not in [c.name for c in cap.cameras]:
        raise ValueError(f"{cap.root}: no camera {camera!r} (cameras: {cap.camera_names})")
    key = {"recon": hull_key(cap, recon), "feature": feature}
    if feature == "shape-context":
        key["camera"] = camera
    out = cap.derived("features", key) / "features.npz"
    if out.exists() and not force and rrd is None:
        return FeatureSet.load(out), hulls
    names = [c.name for c in cap.cameras]
    with rrlog.recording(rrd, rrlog.default_blueprint(names), name=f"describe {Path(cap.root).name}") as rec:
        if feature == "volume":
            vals = []
            for i in tqdm(range(len(hulls)), desc="describe", unit="frame", disable=not progress):
                vals.append(volume_descriptor(hulls.surface_points(i), hulls.body_points(i)))
                if rec is not None:
                    rrlog.set_frame(rec, i, cap.fps)
                    rrlog.log_volume_descriptor(rec, vals[-1])
            fs = FeatureSet("volume", values=np.stack(vals))
        else:
            ctx, pts = [], []
            hull_folder = cap.derived("hull", hull_key(cap, recon))
            for i in tqdm(range(len(hulls)), desc="describe", unit="frame", disable=not progress):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    p = contour_points(load_silhouette(cap, recon, i, camera, hull_folder))
                pts.append(p)
                ctx.append(shape_contexts(p))
            fs = FeatureSet("shape-context", contexts=np.stack(ctx), contours=np.stack(pts),
                            camera=camera)
    fs.save(out)
    return fs, hulls


# --------------------------------------------------------------------------- train
def world_path_joints(motion_a: Motion, i: int, motion_b: Motion, j: int,
                      path_poses: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
    """(K, 17, 3) world joint positions of a transition path's rows (Sec. 5.2 input).

    The path's poses are heading-free; its heading is interpolated (unwrapped) between the
    two end frames' headings and its root linearly between their roots, both by the path's
    slerp parameter ``u`` (uniform when omitted), so that its first and last rows coincide
    with the end frames in the world where their hulls were carved.
    """
    s = np.linspace(0.0, 1.0, len(path_poses)) if u is None else np.asarray(u, dtype=np.float64)
    ya, yb = heading(motion_a.poses[i]), heading(motion_b.poses[j])
    yb = ya + np.angle(np.exp(1j * (yb - ya)))
    yaw = (1 - s) * ya + s * yb
    root = (1 - s)[:, None] * motion_a.root[i] + s[:, None] * motion_b.root[j]
    posed = remove_heading(path_poses, yaw=-yaw)
    return forward_kinematics(motion_a.skeleton, posed, root)


def log_capture(cap: Capture, rrd: Path, progress: bool = True) -> None:
    """A capture as it is on disk: cameras, images, exact silhouettes (if any), mocap."""
    names = cap.camera_names
    motion = cap.motion()
    positions = motion.positions() if motion is not None else None
    with rrlog.recording(rrd, rrlog.default_blueprint(names), name=f"capture {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        for i in tqdm(range(cap.n_frames), desc="log", unit="frame", disable=not progress):
            rrlog.set_frame(rec, i, cap.fps)
            rrlog.log_images(rec, cap.frame(i))
            truth = {n: cap.true_silhouette(i, n) for n in names}
            rrlog.log_silhouettes(rec, {n: m for n, m in truth.items() if m is not None})
            if positions is not None:
                rrlog.log_skeleton(rec, "truth", positions[i])


def _training_action(name: str, captures: list[Path], recon: ReconSettings, feature: str,
                     camera: str | None, progress: bool):
    """An action's training captures (one per clip) joined as one action, features still raw.

    Returns (first capture, Motion, FeatureSet, HullSet, clip lengths); the clips are
    concatenated in order, and the bank keeps them apart as GPDM sequences.
    """
    parts = []
    for capture in captures:
        cap = Capture.open(capture)
        motion = cap.motion()
        if motion is None:
            raise ValueError(f"{capture}: action {name!r} has no mocap ground truth "
                             "(mocap/motion.npz); a training capture needs it")
        fs, hulls = describe(cap, recon, feature=feature, camera=camera, progress=progress)
        parts.append((cap, motion, fs, hulls))
    if len(parts) == 1:
        cap, motion, fs, hulls = parts[0]
        return cap, motion, fs, hulls, (len(motion),)
    cap0, m0, fs0, h0 = parts[0]
    for cap, *_ in parts[1:]:
        if cap.camera_names != cap0.camera_names:
            raise ValueError(f"{cap.root}: cameras {cap.camera_names} differ from {cap0.root}'s")
    motions = [p[1] for p in parts]
    labels = [lab for m in motions for lab in (m.labels or [name] * len(m))]
    motion = Motion(m0.skeleton, np.concatenate([m.poses for m in motions]),
                    np.concatenate([m.root for m in motions]), m0.fps, name, labels)

    def cat(attr):
        vals = [getattr(p[2], attr) for p in parts]
        return None if vals[0] is None else np.concatenate(vals)

    fs = FeatureSet(fs0.kind, cat("values"), cat("contexts"), cat("contours"), fs0.camera)
    hulls = HullSet(h0.origin, h0.voxel, h0.shape, [b for p in parts for b in p[3].body],
                    [s for p in parts for s in p[3].surface])
    return cap0, motion, fs, hulls, tuple(len(m) for m in motions)


def path_feature_fn(feature: str, voxel: float, codebook=None, collect: list | None = None):
    """The bank's PathFeatureFn for ``feature`` (Sec. 5.2).

    volume: voxel-level interpolation of the two end frames' hulls riding on the path's world
    joints, re-voxelized, then the volume descriptor of each row. shape-context: edge-point
    interpolation in the chosen camera's image, with the joints projected into it, then the
    bag-of-features against the bank's codebook. ``collect``: a list that receives, per
    path, (source, target, i, j, the interpolated surface voxels of each row) for logging.
    """
    from hulltrack.descriptors import path_features as pf

    def volume_fn(a, b, path) -> np.ndarray:
        ha, hb = a.extra["hulls"], b.extra["hulls"]
        joints = world_path_joints(a.motion, path.i, b.motion, path.j, path.poses, path.u)
        ja, jb = a.motion.positions()[path.i], b.motion.positions()[path.j]
        surfaces = [] if collect is not None else None
        out = pf.path_volume_descriptors(ha.body_points(path.i), ja, hb.body_points(path.j), jb,
                                         joints, voxel=voxel, surfaces_out=surfaces)
        if collect is not None:
            collect.append((a.name, b.name, int(path.i), int(path.j), surfaces))
        return out

    def shape_context_fn(a, b, path) -> np.ndarray:
        cam = a.extra["camera"]
        joints = world_path_joints(a.motion, path.i, b.motion, path.j, path.poses, path.u)
        proj = cam.project(joints.reshape(-1, 3))[0].reshape(len(joints), -1, 2)
        ja = cam.project(a.motion.positions()[path.i])[0]
        jb = cam.project(b.motion.positions()[path.j])[0]
        return pf.path_shape_context_features(a.extra["features"].contours[path.i], ja,
                                              b.extra["features"].contours[path.j], jb, proj,
                                              codebook)

    return volume_fn if feature == "volume" else shape_context_fn


def _capture_list(captures) -> list[str]:
    captures = [captures] if isinstance(captures, (str, Path)) else list(captures)
    return [str(Path(c).resolve()) for c in captures]


def _progress_factory(enabled: bool):
    """The bank's progress hook: one tqdm bar of L-BFGS iterations per model trained."""
    if not enabled:
        return None

    def factory(label: str):
        bar = tqdm(desc=f"train {label}", unit="iter", leave=True)

        def callback(iteration: int, max_iter: int, objective: float) -> None:
            bar.total = max_iter
            bar.n = iteration
            bar.set_postfix(objective=f"{objective:.4g}")
            bar.refresh()
            if iteration >= max_iter:
                bar.close()

        return callback

    return factory


def train(actions: dict[str, Path | list[Path]], out: Path, kind: str = "independent", feature: str = "volume",
          recon: ReconSettings = DEFAULT_RECON, add: bool = False, iters: int | None = None,
          seed: int = 0, rrd: Path | None = None, progress: bool = True, camera: str | None = None):
    """Train (or extend, ``add``) a model bank from one training capture per action (Sec. 4.4).

    The bank's settings remember each action's capture, the reconstruction settings and the
    shape-context camera, so that ``--add`` can rebuild the earlier actions' training data
    (their features come from the captures' caches) and tracking uses the same features.
    """
    from hulltrack.descriptors.shape_context import Codebook
    from hulltrack.motion.bank import ActionData, add_action, build_bank, load_bank
    from hulltrack.motion.gpdm import GPDMConfig

    bank = load_bank(out, expect_feature_type=feature) if add else None
    if bank is not None:
        recon = _bank_recon(bank, recon)
        camera = bank.settings.get("camera", camera)
        clash = sorted(set(actions) & set(bank.actions))
        if clash:
            raise ValueError(f"{out}: the bank already has action(s) {clash}")
    codebook = Codebook.from_dict(bank.codebook) if bank is not None and bank.codebook else None

    def load(name: str, captures):
        captures = [captures] if isinstance(captures, (str, Path)) else list(captures)
        return _training_action(name, [Path(c) for c in captures], recon, feature, camera,
                                progress)

    loaded = {n: load(n, p) for n, p in actions.items()}
    previous_loaded = ({n: load(n, p) for n, p in bank.settings["captures"].items()}
                       if bank is not None else {})
    if feature == "shape-context" and codebook is None:
        contexts = np.concatenate([e[2].contexts.reshape(-1, e[2].contexts.shape[-1])
                                   for e in loaded.values()])
        codebook = Codebook.fit(contexts, k=100, seed=seed)

    def action_data(name, entry) -> ActionData:
        cap, motion, fs, hulls, clips = entry
        raw = fs.values if feature == "volume" else fs.bof(codebook)
        cam = {c.name: c for c in cap.cameras}[fs.camera] if fs.camera else cap.cameras[0]
        return ActionData(name=name, motion=motion, features=raw, clip_lengths=clips,
                          extra={"hulls": hulls, "features": fs, "camera": cam})

    data = [action_data(n, e) for n, e in loaded.items()]
    interpolated: list | None = [] if rrd is not None else None
    fn = path_feature_fn(feature, recon.voxel, codebook, collect=interpolated)
    factory = _progress_factory(progress)
    if bank is not None:
        previous = [action_data(n, previous_loaded[n]) for n in bank.actions]
        for d in data:
            bank = add_action(bank, d, fn, previous=previous, progress=factory)
            previous.append(d)
            bank.settings["captures"][d.name] = _capture_list(actions[d.name])
    else:
        config = GPDMConfig(seed=seed) if iters is None else GPDMConfig(seed=seed, max_iter=iters)
        bank = build_bank(data, kind=kind, feature_type=feature, path_feature_fn=fn,
                          gpdm_config=config,
                          codebook=codebook.to_dict() if codebook is not None else None,
                          progress=factory)
        bank.settings["captures"] = {n: _capture_list(p) for n, p in actions.items()}
        bank.settings["recon"] = asdict(recon)
        bank.settings["camera"] = data[0].extra["camera"].name
    bank.save(out)
    if rrd is not None:
        log_bank(bank, rrd, interpolated or [])
    return bank


def log_bank(bank, rrd: Path, interpolated: list = ()) -> None:
    """Each model's latent trajectory, its path samples and its variance; and the
    interpolated surface voxels of every synthesized path frame (timeline ``path_frame``,
    under ``paths/<source>-<target>/<i>-<j>``)."""
    names = [m.name for m in bank.models]
    with rrlog.recording(rrd, rrlog.default_blueprint([], names), name="bank") as rec:
        _log_models(rec, bank)
        for source, target, i, j, surfaces in interpolated:
            for row, pts in enumerate(surfaces):
                rec.set_time("path_frame", sequence=row)
                rrlog.log_points(rec, f"paths/{source}-{target}/{i}-{j}", pts)


def _log_models(rec, bank) -> None:
    """Every model's training latents, path samples and variance (static)."""
    import torch

    for k, m in enumerate(bank.models):
        X = m.gpdm.X.detach().cpu().numpy()
        with torch.no_grad():
            var = np.asarray(m.gpdm.variance(torch.as_tensor(X)))
        rrlog.log_latent(rec, m.name, X, m.sample_is_synthetic, m.gpdm.seq_lengths, k, var)


# --------------------------------------------------------------------------- track
def _bank_recon(bank, fallback: ReconSettings) -> ReconSettings:
    """The reconstruction settings the bank's features were made with (else ``fallback``)."""
    rs = bank.settings.get("recon")
    if not rs:
        return fallback
    rs = dict(rs)
    if rs.get("volume") is not None:
        rs["volume"] = tuple(map(tuple, rs["volume"]))
    return ReconSettings(**rs)


def capture_features(cap: Capture, bank, recon: ReconSettings, progress: bool = True):
    """(T, F) raw features of a capture in the bank's feature type, and its hulls."""
    from hulltrack.descriptors.shape_context import Codebook

    camera = bank.settings.get("camera")
    fs, hulls = describe(cap, recon, feature=bank.feature_type,
                         camera=camera if camera in cap.camera_names else None, progress=progress)
    if bank.feature_type == "volume":
        return fs.values, hulls
    return fs.bof(Codebook.from_dict(bank.codebook)), hulls


def track(capture: Path, bank_dir: Path, method: str = "M5", particles: int = 500, seed: int = 0,
          recon: ReconSettings = DEFAULT_RECON, out: Path | None = None, rrd: Path | None = None,
          progress: bool = True, compare: list[Path] = ()) -> Path:
    """Track a capture with a bank (Sec. 4.1); writes the track and returns its path.

    The features are computed with the bank's own reconstruction settings, so that the
    observed and the learned features agree. ``compare``: other tracks of the same capture
    whose per-frame errors go into the recording too (the demo's Figure 14).
    """
    from hulltrack.motion.bank import load_bank
    from hulltrack.tracker.filter import METHODS, TrackerConfig
    from hulltrack.tracker.filter import track as run_filter

    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; one of {sorted(METHODS)}")
    cap = Capture.open(capture)
    bank = load_bank(bank_dir)
    need = METHODS[method].bank_kind
    if bank.kind != need:
        raise ValueError(f"{bank_dir}: method {method} needs a {need!r} bank, this one is "
                         f"{bank.kind!r} (hulltrack train --kind {need})")
    recon = _bank_recon(bank, recon)
    raw, hulls = capture_features(cap, bank, recon, progress)
    bar = tqdm(total=len(raw), desc=f"track {method}", unit="frame", disable=not progress)

    def tick(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    result = run_filter(bank, raw, method=method, config=TrackerConfig(n_particles=particles),
                        seed=seed, progress=tick, keep_particles=rrd is not None)
    bar.close()
    if out is None:
        out = cap.derived("track", {"bank": str(Path(bank_dir).resolve()), "method": method,
                                    "particles": particles, "seed": seed}) / "track.npz"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    result.save(out)
    _atomic_json(out.with_suffix(".json"), {"capture": str(Path(capture).resolve()),
                                            "bank": str(Path(bank_dir).resolve()),
                                            "method": method, "particles": particles,
                                            "seed": seed})
    if result.respread.any():
        print(f"track {method}: particles re-spread at {int(result.respread.sum())} frame(s): "
              f"{np.flatnonzero(result.respread)[:20].tolist()}")
    if rrd is not None:
        log_track(cap, bank, result, hulls, rrd, compare=[out, *compare])
    return out


def _truth(cap: Capture) -> Motion:
    motion = cap.motion()
    if motion is None:
        raise ValueError(f"{cap.root}: no mocap ground truth (mocap/motion.npz) to evaluate against")
    return motion


def evaluate(track_path: Path) -> dict:
    """RMS joint error (mm, root-relative, test subject's skeleton), per action, and the
    fraction of frames whose selected model is the true action (all frames, and away from
    transitions: 15 frames either side)."""
    from hulltrack.tracker.filter import load_track
    from hulltrack.tracker.metrics import action_accuracy, per_action_rms_mm, pose_error

    track_path = Path(track_path)
    meta_path = track_path.with_suffix(".json")
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path}: the track's sidecar (capture, bank) is missing")
    meta = json.loads(meta_path.read_text())
    result = load_track(track_path)
    cap = Capture.open(meta["capture"])
    truth = _truth(cap)
    err = pose_error(truth.skeleton, result.poses, truth.poses)
    report = {"track": str(track_path), "method": result.method, "frames": result.n_frames,
              "rms_mm": float(err.rms_mm), "per_frame_mm": err.per_frame_mm.tolist(),
              "respread_frames": int(np.sum(result.respread)),
              "selection_accuracy": None, "selection_accuracy_away": None}
    labels = cap.labels or truth.labels
    if labels:
        report["per_action_rms_mm"] = per_action_rms_mm(err, labels)
        known = set(result.actions)
        if set(labels) <= known:
            report["selection_accuracy"] = action_accuracy(result.selected_action, labels)
            report["selection_accuracy_away"] = action_accuracy(result.selected_action, labels,
                                                                margin=15)
    return report


def log_track(cap: Capture, bank, result, hulls: HullSet, rrd: Path,
              compare: list[Path] = ()) -> None:
    """A track in the studio: images, hull, true and estimated skeletons (3D and over the
    images), particles in every model's latent space with the selected model highlighted,
    and the per-frame errors of this and the compared tracks."""
    from hulltrack.tracker.filter import load_track
    from hulltrack.tracker.metrics import pose_error

    truth = _truth(cap)
    names = cap.camera_names
    true_world = truth.positions()
    # the estimate drawn at the truth's root and heading: the error is root-relative and
    # heading-free, and this puts the two skeletons where the reader compares them
    est_world = forward_kinematics(truth.skeleton,
                                   remove_heading(result.poses, yaw=-heading(truth.poses)),
                                   truth.root)
    curves = {}
    for p in compare:
        try:
            r = load_track(p)
        except (OSError, ValueError):
            continue
        curves[r.method] = pose_error(truth.skeleton, r.poses, truth.poses).per_frame_mm
    models = [m.name for m in bank.models]
    blueprint = rrlog.default_blueprint(names, models, series=("metrics",))
    with rrlog.recording(rrd, blueprint, name=f"track {result.method} {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        _log_models(rec, bank)
        for i in tqdm(range(result.n_frames), desc="log", unit="frame"):
            rrlog.set_frame(rec, i, cap.fps)
            rrlog.log_images(rec, cap.frame(i))
            rrlog.log_hull(rec, hulls.body_points(i), hulls.surface_points(i), hulls.voxel)
            rrlog.log_skeleton(rec, "truth", true_world[i])
            rrlog.log_skeleton(rec, "estimate", est_world[i])
            rrlog.log_joints_2d(rec, cap.cameras, true_world[i], est_world[i])
            if result.particles is not None:
                logc = result.particle_logc[i].astype(np.float64)
                finite = np.isfinite(logc)
                # relative likelihoods; 0 for particles without evidence (and never NaN)
                rel = np.zeros_like(logc)
                if finite.any():
                    rel[finite] = np.exp(logc[finite] - logc[finite].max())
                for k, name in enumerate(models):
                    sel = result.particle_model[i] == k
                    rrlog.log_particles(rec, name, result.particles[i][sel], rel[sel],
                                        selected=(k == int(result.selected[i])))
            for method, curve in curves.items():
                rrlog.log_scalar(rec, f"metrics/error_mm/{method}", curve[i])
            rrlog.log_scalar(rec, "metrics/selected_model", int(result.selected[i]))
