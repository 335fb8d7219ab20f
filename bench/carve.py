"""Carving speed: the `fast` Carver against Open3D's VoxelGrid.carve_silhouette.

8 ring-rig views at 1024x768 of a synthetic subject (a union of capsules about 1.8 m tall);
the silhouettes are ray-cast once (Open3D RaycastingScene). Grids of 64^3, 128^3 and 256^3
voxels over the same 2.2 m cube. Per grid, in this one process, after a warm-up: median ms per
frame of `Carver.carve` (masks in, bool occupancy out) and of Open3D's 8 carve_silhouette calls
(the copy of the dense grid that each frame needs is timed apart as open3d_copy_ms; reading
its voxels back is not timed), the IoU of the two hulls, and the memory of the Carver's tables.
The two are timed in interleaved rounds; CPU times (process_time, all threads) are given too,
since wall times on a shared machine swing with the other jobs.

Run:  OMP_NUM_THREADS=2 .venv/bin/python bench/carve.py [--repeats 15]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import open3d as o3d

from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.recon.hull import (
    Carver,
    Grid,
    open3d_camera,
    open3d_masks,
    open3d_occupancy,
)

# (start, end, radius) of the subject's capsules, metres, standing on the floor at the origin.
CAPSULES = [
    ((0.0, 0.0, 1.00), (0.0, 0.0, 1.42), 0.16),  # torso
    ((0.0, 0.0, 1.62), (0.0, 0.0, 1.69), 0.10),  # head
    ((0.1, 0.0, 0.08), (0.1, 0.02, 0.92), 0.075),  # legs
    ((-0.1, 0.0, 0.08), (-0.12, -0.05, 0.92), 0.075),
    ((0.24, 0.0, 1.45), (0.42, 0.22, 1.05), 0.05),  # arms
    ((-0.24, 0.0, 1.45), (-0.38, -0.05, 0.95), 0.05),
]


def capsule_mesh(a, b, r: float) -> o3d.geometry.TriangleMesh:
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    mesh = o3d.geometry.TriangleMesh()
    if length > 1e-9:
        cyl = o3d.geometry.TriangleMesh.create_cylinder(r, length, resolution=48, split=2)
        z = axis / length
        v = np.cross([0.0, 0.0, 1.0], z)
        s, c = np.linalg.norm(v), z[2]
        if s > 1e-9:
            vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
            Rm = np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)
        else:
            Rm = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        cyl.rotate(Rm, center=np.zeros(3))
        cyl.translate((a + b) / 2)
        mesh += cyl
    for p in (a, b):
        mesh += o3d.geometry.TriangleMesh.create_sphere(r, resolution=24).translate(p)
    return mesh


def silhouettes(cameras: list[Camera]) -> list[np.ndarray]:
    scene = o3d.t.geometry.RaycastingScene()
    for a, b, r in CAPSULES:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(capsule_mesh(a, b, r)))
    out = []
    for cam in cameras:
        u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        d = cam.pixel_rays(np.column_stack([u.ravel(), v.ravel()]))
        o = np.broadcast_to(cam.center, d.shape)
        rays = o3d.core.Tensor(np.hstack([o, d]).astype(np.float32))
        hit = scene.test_occlusions(rays).numpy()
        out.append(hit.reshape(cam.height, cam.width))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--sizes", default="64,128,256")
    args = ap.parse_args()

    cams = ring_rig(8, size=(1024, 768))
    masks = silhouettes(cams)
    o3d_imgs = open3d_masks(masks, cams)
    o3d_cams = [open3d_camera(c) for c in cams]
    side = 2.2
    result = {"views": len(cams), "grids": {}}
    for n in (int(s) for s in args.sizes.split(",")):
        grid = Grid(np.array([-side / 2, -side / 2, 0.0]), side / n, (n, n, n))
        t = time.perf_counter()
        carver = Carver(cams, grid)
        build_s = time.perf_counter() - t
        occ = carver.carve(masks)  # warm-up
        stats = carver.stats

        dense = o3d.geometry.VoxelGrid.create_dense(
            grid.origin, np.zeros(3), grid.voxel, side, side, side
        )

        def o3d_carve(vg):
            for img, p in zip(o3d_imgs, o3d_cams):
                vg.carve_silhouette(img, p, keep_voxels_outside_image=True)
            return vg

        vg = o3d_carve(o3d.geometry.VoxelGrid(dense))  # warm-up
        # Rounds interleave the two carvers, so that both see the same load on a shared
        # machine. Carving is destructive: every Open3D frame starts from a copy of the dense
        # grid; the copy is timed apart, so open3d_ms is carve_silhouette alone (the
        # conservative baseline).
        rounds = 2 if n >= 256 else max(3, args.repeats // 3)
        per_round = max(1, -(-args.repeats // rounds)) * (4 if n >= 256 else 1)
        fast_t, fast_cpu, o3d_t, o3d_cpu, copy_t = [], [], [], [], []
        for _ in range(rounds):
            for _ in range(per_round):
                c0, t0 = time.process_time(), time.perf_counter()
                carver.carve(masks)
                fast_t.append(time.perf_counter() - t0)
                fast_cpu.append(time.process_time() - c0)
            t0 = time.perf_counter()
            fresh = o3d.geometry.VoxelGrid(dense)
            c1, t1 = time.process_time(), time.perf_counter()
            o3d_carve(fresh)
            o3d_t.append(time.perf_counter() - t1)
            o3d_cpu.append(time.process_time() - c1)
            copy_t.append(t1 - t0)
            del fresh
        fast_ms = 1e3 * float(np.median(fast_t))
        o3d_ms = 1e3 * float(np.median(o3d_t))
        fast_cpu_ms = 1e3 * float(np.median(fast_cpu))
        o3d_cpu_ms = 1e3 * float(np.median(o3d_cpu))
        occ_o3d = open3d_occupancy(vg, grid)
        inter = np.count_nonzero(occ & occ_o3d)
        union = np.count_nonzero(occ | occ_o3d)
        row = {
            "fast_ms": round(fast_ms, 2),
            "open3d_ms": round(o3d_ms, 1),
            "open3d_copy_ms": round(1e3 * float(np.median(copy_t)), 1),
            "speedup": round(o3d_ms / fast_ms, 1),
            "fast_cpu_ms": round(fast_cpu_ms, 2),
            "open3d_cpu_ms": round(o3d_cpu_ms, 1),
            "speedup_cpu": round(o3d_cpu_ms / fast_cpu_ms, 1),
            "iou": round(inter / union, 4),
            "table_mb": round(carver.table_bytes / 2**20, 1),
            "build_s": round(build_s, 2),
            "voxels_fast": int(occ.sum()),
            "voxels_open3d": int(occ_o3d.sum()),
            "fast_inside_open3d": bool(inter == occ.sum()),
            "undecided_blocks": stats.blocks_undecided,
            "undecided_cells": stats.cells_undecided,
            "voxel_lookups": stats.voxel_lookups,
        }
        print(f"{n}^3: {row}", flush=True)
        result["grids"][str(n)] = row
        del carver, dense, vg
    print(json.dumps(result))


if __name__ == "__main__":
    main()
