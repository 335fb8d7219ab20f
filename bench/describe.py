"""Speed of the features (issue 4): the volume descriptor of a 128^3 hull, and shape contexts +
bag-of-features of one silhouette.

A procedural walker is rendered in the 8-camera studio (exact silhouettes), carved on a 128^3
grid over the 2.2 m capture volume (recon/hull.py Carver), and its surface voxels described.
Speeds are ms per frame (best of several repeats, one thread) and, as the ratio to a baseline
run in the same process, scipy.stats.binned_statistic_2d computing the same two histograms.

Last line: one JSON object.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from scipy.stats import binned_statistic_2d

from hulltrack.descriptors.codebook import Codebook
from hulltrack.descriptors.shape_context import contour_points, shape_contexts
from hulltrack.descriptors.volume import volume_descriptor
from hulltrack.motion.procedural import procedural_motion
from hulltrack.recon.camera import ring_rig
from hulltrack.recon.hull import Carver, Grid, surface_voxels, voxel_points
from hulltrack.tools.studio.body import BodyModel
from hulltrack.tools.studio.render import StudioRenderer


def best_ms(fn, repeats: int = 30) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def baseline_descriptor(surf: np.ndarray, body: np.ndarray) -> np.ndarray:
    """The same descriptor with scipy.stats.binned_statistic_2d (the reference): the same
    bin coordinates as volume.py, binned on integer edges so that both agree exactly."""
    cx, cy = np.median(body[:, 0]), np.median(body[:, 1])
    dx, dy = np.round(surf[:, 0] - cx, 9), np.round(surf[:, 1] - cy, 9)
    az = np.mod(np.arctan2(dy, dx), 2 * np.pi) * (36 / (2 * np.pi)) + 1e-7
    h = np.clip(np.round(surf[:, 2] - body[:, 2].min(), 9) * (16 / 2.2) + 1e-7, 0, 16 - 1e-6)
    d = np.hypot(dx, dy)
    bins = [np.arange(17), np.arange(37)]
    c = binned_statistic_2d(h, np.minimum(az, 36 - 1e-6), d, "count", bins=bins).statistic
    m = np.nan_to_num(binned_statistic_2d(h, np.minimum(az, 36 - 1e-6), d, "mean",
                                          bins=bins).statistic)
    return np.concatenate([c.ravel(), m.ravel()])


def main() -> None:
    cams = ring_rig(8)
    motion = procedural_motion("walk", 24, seed=0)
    motion.root[:, :2] = 0.0  # keep the walker in the capture volume
    body = BodyModel(motion.skeleton)
    renderer = StudioRenderer(cams)
    grid = Grid.around([-1.1, -1.1, 0.0], [1.1, 1.1, 2.2], 2.2 / 128)
    carver = Carver(cams, grid)
    frames = [0, 8, 16]
    hulls, sils = [], []
    for f in frames:
        rf = renderer.render(body, motion.poses[f], motion.root[f], frame=f)
        occ = carver.carve([rf.silhouettes[c.name] for c in cams])
        hulls.append((voxel_points(surface_voxels(occ), grid), voxel_points(occ, grid)))
        sils.append([rf.silhouettes[c.name] for c in cams])
    surf, bodyp = hulls[0]

    vol_ms = float(np.mean([best_ms(lambda s=s, b=b: volume_descriptor(s, b)) for s, b in hulls]))
    base_ms = float(np.mean([best_ms(lambda s=s, b=b: baseline_descriptor(s, b), 10)
                             for s, b in hulls]))
    agree = bool(np.allclose(volume_descriptor(surf, bodyp), baseline_descriptor(surf, bodyp),
                             rtol=0, atol=1e-9))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctx = np.concatenate([shape_contexts(contour_points(m)) for fr in sils for m in fr])
    t0 = time.perf_counter()
    cb = Codebook.fit(ctx, k=100, seed=0)
    fit_s = time.perf_counter() - t0
    mask = sils[0][0]
    contour_ms = best_ms(lambda: contour_points(mask))
    pts = contour_points(mask)
    sc_ms = best_ms(lambda: shape_contexts(pts))
    c = shape_contexts(pts)
    bof_ms = best_ms(lambda: cb.feature(c))
    total_sc_ms = best_ms(lambda: cb.feature(shape_contexts(contour_points(mask))))

    res = {
        "grid": list(grid.shape),
        "voxel_m": round(grid.voxel, 5),
        "surface_voxels": len(surf),
        "body_voxels": len(bodyp),
        "volume_ms_per_frame": round(vol_ms, 3),
        "volume_baseline_binned_statistic_ms": round(base_ms, 3),
        "volume_speedup_vs_baseline": round(base_ms / vol_ms, 2),
        "volume_counts_agree_with_baseline": bool(agree),
        "volume_target_ms": 5.0,
        "contour_ms": round(contour_ms, 3),
        "shape_contexts_ms": round(sc_ms, 3),
        "bof_vote_ms": round(bof_ms, 3),
        "shape_context_feature_ms_per_frame": round(total_sc_ms, 3),
        "codebook_fit_s": round(fit_s, 2),
        "codebook_contexts": len(ctx),
    }
    for k, v in res.items():
        print(f"{k:40s} {v}")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
