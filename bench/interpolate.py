"""Quality of voxel-level interpolation along transition paths (issue 4, Sec. 5.2).

For walk -> jog transition paths of real mocap (CMU subject 35: the walk 35_01 and, by default,
the jog clips 35_17, 35_22 and 35_25 of cmu35WalkJog.mat, up to 4 paths each, found by
motion/paths.py), every synthesized pose of a path is rendered in the 8-camera studio (exact
silhouettes, 1024x768), its visual hull carved on the 128^3 grid of the 2.2 m capture volume,
and its *true* volume descriptor computed. Two estimates from the two end frames' hulls only
are compared with it:

(a) voxel-level interpolation (descriptors/path_features.py ``path_volume_descriptors`` with
    its defaults: Eq. 3-5 on the body voxels, bone ride, ride match, bridge fill);
(b) the naive linear blend of the two end descriptors, (1 - s) f_a + s f_b with s = k / (K-1)
    the fraction of the path's equal-length steps.

The path rows are placed in the end frames' world as the pipeline places them, by the one
implementation in ``hulltrack.motion.paths`` (``world_path_poses`` / ``world_path_joints``:
heading and root interpolated by the path's slerp parameter u).

Error (decision): the squared distance the tracker uses (Eq. 1), ||N(f_est) - N(f_true)||^2,
with N the FeatureNormalizer (defaults) fitted on the true descriptors of every 3rd frame of
the clips (as the model bank fits it), averaged over all synthesized frames (the end rows are
left out: both estimates are exact there). The relative L2 error ||f_est - f_true|| /
||f_true|| of the raw descriptors is given too. The subject is put on a treadmill (root x, y
= 0, heading kept). ``--variants`` also scores other settings (the paper's rules verbatim,
other fills, surface mode).

Last line: {"paths": n, "frames": m, "voxel_interp_err": ..., "linear_blend_err": ...,
"ratio": ...} plus details. Target: ratio <= 0.5.

Usage: python bench/interpolate.py [--source cmu|procedural] [--jog 35_17,35_22] [--max-paths 4]
       [--size 1024x768] [--variants]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np

from hulltrack.descriptors.normalize import VOLUME_GROUPS, FeatureNormalizer
from hulltrack.descriptors.path_features import path_volume_descriptors
from hulltrack.descriptors.volume import volume_descriptor
from hulltrack.motion.paths import transition_paths, world_path_joints, world_path_poses
from hulltrack.motion.skeleton import BONES, Motion
from hulltrack.recon.camera import ring_rig
from hulltrack.recon.hull import Carver, Grid, surface_voxels, voxel_points
from hulltrack.tools.studio.body import BodyModel
from hulltrack.tools.studio.render import StudioRenderer

DATA = Path(os.environ.get("HULLTRACK_SHARED_DATA", REPO.parent / "shared" / "data"))
VOLUME = ((-1.1, -1.1, 0.0), (1.1, 1.1, 2.2))


def load_clips(source: str, jog_clips: list[str]) -> tuple[Motion, list[Motion]]:
    if source == "procedural":
        from hulltrack.motion.procedural import procedural_motion

        return procedural_motion("walk", 90, seed=0), [procedural_motion("jog", 60, seed=1)]
    from hulltrack.motion.mocap import load_cmu35_walkjog

    # all clips from the .mat (its 35_01 is 35_01.amc[0::4]): one skeleton, 30 fps
    clips = load_cmu35_walkjog(DATA / "mocap" / "cmu" / "035" / "cmu35WalkJog.mat")
    return clips["35_01"], [clips[c] for c in jog_clips]


def treadmill(m: Motion, label: str) -> Motion:
    root = m.root.copy()
    root[:, :2] = 0.0
    return Motion(m.skeleton, m.poses, root, m.fps, m.name, [label] * len(m))


class Studio:
    def __init__(self, skeleton, size: tuple[int, int], n_grid: int = 128):
        self.cams = ring_rig(8, size=size)
        self.renderer = StudioRenderer(self.cams)
        self.body = BodyModel(skeleton)
        self.grid = Grid.around(np.array(VOLUME[0]), np.array(VOLUME[1]), 2.2 / n_grid)
        self.carver = Carver(self.cams, self.grid)
        self.n_renders = 0

    def hull(self, pose: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(surface points, body points) of the carved hull of the true body at a pose."""
        rf = self.renderer.render(self.body, pose, root)
        self.n_renders += 1
        occ = self.carver.carve([rf.silhouettes[c.name] for c in self.cams])
        return voxel_points(surface_voxels(occ), self.grid), voxel_points(occ, self.grid)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("cmu", "procedural"), default="cmu")
    ap.add_argument("--jog", default="35_17,35_22,35_25",
                    help="comma-separated jog clips of cmu35WalkJog.mat")
    ap.add_argument("--max-paths", type=int, default=4, help="walk -> jog paths per jog clip")
    ap.add_argument("--size", default="1024x768")
    ap.add_argument("--train-step", type=int, default=3, help="every n-th clip frame fits N")
    ap.add_argument("--both", action="store_true", help="jog -> walk paths too")
    ap.add_argument("--variants", action="store_true", help="also score other interpolation settings")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    t0 = time.perf_counter()

    jog_names = args.jog.split(",")
    walk, jogs = load_clips(args.source, jog_names)
    walk = treadmill(walk, "walk")
    jogs = [treadmill(j, "jog") for j in jogs]
    paths = []  # (jog motion, path)
    for jog in jogs:
        found = [p for p in transition_paths(walk, jog) if args.both or p.source == "walk"]
        paths += [(jog, p) for p in found[: args.max_paths]]
    if not paths:
        raise SystemExit("no walk -> jog transition path found")
    studio = Studio(walk.skeleton, size)

    # the normalizer, fitted on the true descriptors of the clips' frames
    train = []
    for m in [walk, *jogs]:
        for t in range(0, len(m), args.train_step):
            train.append(volume_descriptor(*studio.hull(m.poses[t], m.root[t])))
    norm = FeatureNormalizer().fit(np.array(train), groups=VOLUME_GROUPS)

    variants = {"voxel": {}}  # the defaults of path_volume_descriptors
    if args.variants:
        variants |= {"paper_rules": {"ride": "joint", "match": "nn", "fill": "close"},
                     "paper_ride_bridge": {"ride": "joint", "match": "nn"},
                     "joint_ride": {"ride": "joint", "match": "ride"},
                     "bone_nn_match": {"match": "nn"},
                     "closing_fill": {"fill": "close"},
                     "no_fill": {"fill": "none"},
                     "surface_mode": {"mode": "surface"}}
    errs = {k: [] for k in variants} | {"linear": []}
    rel = {k: [] for k in errs}
    n_synth = []
    for jog, p in paths:
        ma, mb = (walk, jog) if p.source == "walk" else (jog, walk)
        posed, root = world_path_poses(ma, p.i, mb, p.j, p.poses, p.u)
        joints = world_path_joints(ma, p.i, mb, p.j, p.poses, p.u)
        hulls = [studio.hull(posed[k], root[k]) for k in range(len(posed))]
        true = np.array([volume_descriptor(s, b) for s, b in hulls])
        (sa, ba), (sb, bb) = hulls[0], hulls[-1]
        K = len(posed)
        est = {}
        for name, kw in variants.items():
            if kw.get("mode") == "surface":
                est[name] = path_volume_descriptors(sa, joints[0], sb, joints[-1], joints,
                                                    studio.grid.voxel, studio.grid.origin,
                                                    body_a=ba, body_b=bb, bones=BONES, **kw)
            else:
                est[name] = path_volume_descriptors(ba, joints[0], bb, joints[-1], joints,
                                                    studio.grid.voxel, studio.grid.origin,
                                                    bones=BONES, **kw)
        s = np.linspace(0, 1, K)[:, None]
        est["linear"] = (1 - s) * true[0] + s * true[-1]
        inner = slice(1, K - 1)
        for name, f in est.items():
            d2 = ((norm.transform(f[inner]) - norm.transform(true[inner])) ** 2).sum(1)
            errs[name].extend(d2.tolist())
            r = np.linalg.norm(f[inner] - true[inner], axis=1) / np.linalg.norm(true[inner], axis=1)
            rel[name].extend(r.tolist())
        n_synth.append(K - 2)
        print(f"path {p.source}[{p.i}] -> {p.target} {jog.name}[{p.j}]: {K - 2} synthesized frames; "
              + ", ".join(f"{n} {np.mean(errs[n][-(K - 2):]):.2f}" for n in errs), flush=True)

    # reference scale: the normalized distance between consecutive true clip frames
    Z = norm.transform(np.array(train))
    step = float(np.median(((Z[1:] - Z[:-1]) ** 2).sum(1)))
    v, lin = float(np.mean(errs["voxel"])), float(np.mean(errs["linear"]))
    res = {"paths": len(paths), "frames": int(sum(n_synth)),
           "voxel_interp_err": round(v, 4), "linear_blend_err": round(lin, 4),
           "ratio": round(v / lin, 4),
           "voxel_interp_rel_l2": round(float(np.mean(rel["voxel"])), 4),
           "linear_blend_rel_l2": round(float(np.mean(rel["linear"])), 4),
           "ratio_rel_l2": round(float(np.mean(rel["voxel"]) / np.mean(rel["linear"])), 4),
           "median_train_step_err": round(step, 4),
           "source": args.source, "jog_clips": jog_names if args.source == "cmu" else None,
           "image_size": list(size), "grid": list(studio.grid.shape),
           "renders": studio.n_renders, "seconds": round(time.perf_counter() - t0, 1)}
    for name in variants:
        if name != "voxel":
            res[f"{name}_err"] = round(float(np.mean(errs[name])), 4)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
