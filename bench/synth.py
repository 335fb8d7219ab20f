"""Synthetic-studio speed: capture frames per second (all 8 views), rendering only and with
writing, at 1024x768 and 512x384; plus the silhouette IoU of the default extractor there.

Baseline in the same process, a straightforward RaycastingScene renderer: every frame the
studio is ray cast and textured again for every pixel of every view (``_static_view``, which
the renderer does once per camera) and every pixel is tested against the body (no culling to
the parts' projected hulls); ``speedup_vs_naive`` is its time per frame over the renderer's.

    .venv/bin/python bench/synth.py [--frames 8] [--sizes 1024x768,512x384]

The machine's load average is printed too: the 2 cores are shared, so wall-clock rates vary;
``cpu_s_per_frame`` (process CPU time, all threads) is the steadier figure. Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import open3d as o3d

from hulltrack.motion.procedural import procedural_motion
from hulltrack.recon.camera import ring_rig
from hulltrack.recon.silhouette import extract_silhouette
from hulltrack.tools.io.capture import CaptureWriter
from hulltrack.tools.studio import BodyModel, StudioRenderer, place_motion
from hulltrack.tools.studio.render import _pixel_dirs


def _full_cast(renderer: StudioRenderer, body: BodyModel, pose, root, dirs) -> int:
    verts, _ = body.pose(pose, root)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)),
                        o3d.core.Tensor(body.triangles.astype(np.uint32)))
    hits = 0
    for cam, d in zip(renderer.cameras, dirs):
        rays = np.concatenate([np.broadcast_to(cam.center.astype(np.float32), d.shape), d], axis=1)
        hits += int(np.isfinite(scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()).sum())
    return hits


def bench_size(size: tuple[int, int], n: int, seed: int = 0) -> dict:
    cams = ring_rig(8, size=size)
    t0, c0 = time.perf_counter(), time.process_time()
    renderer = StudioRenderer(cams, seed=seed)
    init_s, init_cpu = time.perf_counter() - t0, time.process_time() - c0
    motion = place_motion(procedural_motion("walk", n + 1, seed=seed))
    body = BodyModel(motion.skeleton)
    renderer.render(body, motion.poses[0], motion.root[0], 0)  # warm-up

    t0, c0 = time.perf_counter(), time.process_time()
    kept = []
    for f in range(1, n + 1):
        fr = renderer.render(body, motion.poses[f], motion.root[f], f)
        if f % max(1, n // 4) == 0:
            kept.append(fr)
    render_wall, render_cpu = time.perf_counter() - t0, time.process_time() - c0

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with CaptureWriter(Path(tmp) / "cap", cams, 30.0) as w:
            for c in cams:
                w.write_background(c.name, renderer.background(c.name))
            for f in range(1, n + 1):
                fr = renderer.render(body, motion.poses[f], motion.root[f], f)
                w.write_frame(f - 1, fr.images)
                w.write_true_silhouettes(f - 1, fr.silhouettes)
        write_wall = time.perf_counter() - t0

    dirs = [_pixel_dirs(c, np.arange(c.width * c.height)) for c in cams]
    m = min(n, 3)
    t0 = time.perf_counter()
    for f in range(1, m + 1):
        _full_cast(renderer, body, motion.poses[f], motion.root[f], dirs)
    full_wall = (time.perf_counter() - t0) / m
    t0 = time.perf_counter()
    for c in cams:
        renderer._static_view(c)
    naive = time.perf_counter() - t0 + full_wall

    plates = {c.name: renderer.background(c.name) for c in cams}
    ious = {c.name: [] for c in cams}
    for fr in kept:
        for c in cams:
            est = extract_silhouette(fr.images[c.name], plates[c.name])
            true = fr.silhouettes[c.name]
            ious[c.name].append(float((est & true).sum() / (est | true).sum()))
    view_means = [float(np.mean(v)) for v in ious.values()]
    return {
        "frames": n,
        "init_s": round(init_s, 2),
        "init_cpu_s": round(init_cpu, 2),
        "render_fps": round(n / render_wall, 2),
        "render_cpu_s_per_frame": round(render_cpu / n, 4),
        "write_fps": round(n / write_wall, 2),
        "full_cast_s_per_frame": round(full_wall, 3),
        "naive_s_per_frame": round(naive, 3),
        "speedup_vs_naive": round(naive / (render_wall / n), 1),
        "iou_view_mean_min": round(min(view_means), 4),
        "iou_mean": round(float(np.mean(view_means)), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--sizes", default="1024x768,512x384")
    args = ap.parse_args()
    out = {"views": 8, "sizes": {}}
    for spec in args.sizes.split(","):
        w, h = (int(v) for v in spec.lower().split("x"))
        res = bench_size((w, h), args.frames)
        res["load_average_1min"] = round(os.getloadavg()[0], 2)
        out["sizes"][f"{w}x{h}"] = res
        print(f"{w}x{h}: {res}", flush=True)
    out["cores"] = os.cpu_count()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
