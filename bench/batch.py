"""Throughput, overhead and identity of ``hulltrack batch`` (issue 15, section 3).

Eight small synthetic captures (procedural gaits, ``--frames`` frames, 4 cameras at
``--size``, the default 15 mm voxels) and a bank trained on two more (``--iters`` L-BFGS
iterations) go through reconstruct, describe, track (M5, ``--particles``) and evaluate:

- ``direct``: the single commands' Python API (tools/pipeline.py) called one capture after
  the other in this process (one BLAS, torch, OpenCV and carver thread, as the workers
  have: ``PinThreads``);
- ``batch_1``, ``batch_2``: ``run_batch`` on a LocalCluster of 1 and of 2 worker processes,
  each on its own fresh copy of the captures, the workers warmed up first (reported as
  ``cluster_start_s``, not counted in the throughput): their imports, then one
  reconstruction of a throwaway copy of a capture each, because the first carving in a
  process page-faults its heap in (~200,000 minor faults, ~0.5 CPU-s, once per worker:
  measured; the direct calls run in a process whose heap the training grew already), a
  cost of a worker's start that eight small captures would otherwise count as throughput.

Every variant (direct, 1 and 2 workers, 1 and 2 plain processes) runs once per round,
``--rounds`` (3) rounds interleaved, each on fresh copies, and each figure is the median
over the rounds (the speedups per round are listed too): the shared machine's speed drifts
over tens of seconds, as long as one run.

Reported: captures per minute with 1 and 2 workers and their ratio; ``overhead_pct``: the
1-worker batch's wall time over the direct calls' (both one process computing one stage at
a time), ``overhead_cpu_pct``: the same for the CPU seconds of the stages (the worker's
tasks against the direct calls: steadier on a shared machine) and ``overhead_per_task_ms``:
the batch's wall time minus its tasks' own seconds, per task (scheduling, transfer, the
lock, the cache checks), and ``scheduling_overhead_pct`` the same as a share of the tasks'
own seconds (within one run, so the machine's drift between runs does not enter it); ``identical``: every hull, feature
vector, track pose and RMS of both batches equals the direct calls' bit for bit; the peak
resident memory per worker; the machine's load (the bench shares its cores: the speedup is
depressed by as much as the other processes take).

The machine's ceiling (``pool_1``, ``pool_2``, ``pool_speedup_2_over_1``): the same captures
and stages on 1 and on 2 plain processes (a spawn ``ProcessPoolExecutor``, no Dask; threads
pinned and each process warmed up as a worker is; every n-th capture to each), so that
``speedup_vs_pool`` says how much of what two cores give at that moment the batch keeps.
When both cores compute, each does less per second on this shared machine (its CPU seconds
per capture rise), and that no scheduler can take back.

Where a batch's time goes, per run (Linux ``/proc/<pid>/task/<tid>/schedstat``): the CPU
seconds per capture; each worker's task thread ``on_cpu_s`` (computing),
``runqueue_s`` (ready but waiting for a core: the other processes on the machine) and
``idle_s`` (the rest of the wall time: waiting for a task, for the disk, for a lock); the
worker's other threads' CPU (Dask's event loop) and this process's (the client and the
scheduler). ``speedup_2_over_1_unloaded_est`` takes ``runqueue_s`` out: 1 worker's
on-CPU plus idle seconds over the busiest of 2 workers' (CPU time itself still grows a
little under load; on an idle machine it is close to ``speedup_2_over_1``).
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from hulltrack.descriptors.volume import DEFAULT_VOLUME_NORM
from hulltrack.motion.procedural import procedural_sequence
from hulltrack.motion.threads import torch_threads
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import pipeline
from hulltrack.tools.batch import run_batch
from hulltrack.tools.batch.cluster import open_client
from hulltrack.tools.batch.tasks import resolve_settings
from hulltrack.tools.batch.threads import PinThreads
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.features import load_features
from hulltrack.tools.io.hulls import load_hulls
from hulltrack.tools.io.track_file import load_track
from hulltrack.tools.studio.synth import synthesize_capture
from hulltrack.tools.subjects import body_params

STAGES = ["reconstruct", "describe", "track", "evaluate"]
GAITS = ("walk", "jog")


def _synth(out: Path, action: str, body: str, frames: int, size, seed: int) -> Path:
    motion = procedural_sequence([(action, frames)], body=body_params(body), seed=seed)
    synthesize_capture(motion, out, cameras=ring_rig(n=4, size=size), size=size, seed=seed,
                       progress=False)
    return out


def _warm(capture: str, settings) -> float:
    """Import the stages in a worker (torch, Open3D: seconds, once) and reconstruct a copy of
    ``capture`` of its own (the heap's first growth, once); its resident MB then."""
    import resource

    from hulltrack.tools.batch.tasks import run_task

    scratch = Path(tempfile.mkdtemp(prefix="warm_"))
    try:
        shutil.copytree(capture, scratch / "cap")
        run_task("reconstruct", str(scratch / "cap"), settings)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _sched() -> dict[str, tuple[float, float]] | None:
    """Every thread of this process: (seconds on a CPU, seconds ready waiting for one)."""
    out = {}
    try:
        tids = os.listdir("/proc/self/task")
    except FileNotFoundError:  # not Linux
        return None
    for t in tids:
        try:
            with open(f"/proc/self/task/{t}/schedstat") as f:
                run, wait = f.read().split()[:2]
        except (FileNotFoundError, ValueError):
            continue  # the thread ended
        out[t] = (int(run) / 1e9, int(wait) / 1e9)
    return out


def _where(before: dict, after: dict, wall: float) -> dict | None:
    """Each worker's task thread (the one that computed most) on CPU, in the runqueue, idle,
    and its other threads' CPU, between two ``_sched`` snapshots of every worker."""
    if any(v is None for v in (*before.values(), *after.values())):
        return None
    out = {}
    for addr, a in after.items():
        b = before.get(addr, {})
        d = sorted(((a[t][0] - b.get(t, (0.0, 0.0))[0], a[t][1] - b.get(t, (0.0, 0.0))[1])
                    for t in a), reverse=True)
        (run, wait), rest = d[0], d[1:]
        out[addr] = {"on_cpu_s": run, "runqueue_s": wait, "idle_s": max(0.0, wall - run - wait),
                     "other_threads_cpu_s": sum(r for r, _ in rest)}
    return out


def _results(caps: list[Path], bank: Path, particles: int) -> dict:
    """Every capture's hulls, features, track poses (from its cache) and evaluation RMS."""
    out = {}
    for c in caps:
        cap = Capture.open(c)
        hull = pipeline.hull_entry(cap)
        feat = pipeline.feature_entry(cap, hull, "volume", cap.cameras[0].name, DEFAULT_VOLUME_NORM)
        track = pipeline.default_track_path(c, bank, "M5", particles, 0)
        out[c.name] = (load_hulls(hull.file("hulls.npz")).body,
                       load_features(feat.file("features.npz")).values,
                       load_track(track).poses, pipeline.evaluate(track)["rms_mm"])
    return out


def _direct(caps: list[Path], bank: Path, particles: int) -> dict:
    """The four stages of ``caps`` by the single commands' API, one capture after the other,
    in this process, each stage timed: wall and CPU seconds, in all and per stage."""
    stage_s = {s: 0.0 for s in STAGES}
    stage_cpu = {s: 0.0 for s in STAGES}
    frames = 0

    def timed(stage: str, fn, *a, **k):
        t, ct = time.perf_counter(), time.process_time()
        out = fn(*a, **k)
        stage_s[stage] += time.perf_counter() - t
        stage_cpu[stage] += time.process_time() - ct
        return out

    t0, c0 = time.perf_counter(), time.process_time()
    with torch_threads(1):
        for c in map(Path, caps):
            cap = Capture.open(c)
            frames += len(timed("reconstruct", pipeline.reconstruct, cap, progress=False))
            timed("describe", pipeline.describe, cap, progress=False)
            out = pipeline.default_track_path(c, Path(bank), "M5", particles, 0)
            timed("track", pipeline.track, c, Path(bank), particles=particles, out=out,
                  progress=False)
            timed("evaluate", pipeline.evaluate, out)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "stage_s": stage_s, "stage_cpu": stage_cpu, "frames": frames}


def _pool_warm(capture: str, settings) -> None:
    """A pool process warmed up as a worker is (``_warm``), its threads pinned as theirs."""
    PinThreads().setup(None)
    _warm(capture, settings)


def _pool(n: int, caps: list[Path], bank: Path, particles: int, warm: Path, settings) -> dict:
    """The machine's own ceiling: the same captures on ``n`` plain processes (no Dask), each
    warmed up as a worker is, each taking every n-th capture; wall time of the slowest."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(n, mp_context=mp.get_context("spawn")) as pool:
        list(pool.map(_pool_warm, [str(warm)] * n, [settings] * n))
        t = time.perf_counter()
        parts = list(pool.map(_direct, [caps[k::n] for k in range(n)], [bank] * n,
                              [particles] * n))
        wall = time.perf_counter() - t
    return {"wall_s": wall, "captures_per_min": 60.0 * len(caps) / wall,
            "cpu_s_per_capture": sum(p["cpu_s"] for p in parts) / len(caps)}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        len(a[k][0]) == len(b[k][0]) and all(np.array_equal(x, y) for x, y in zip(a[k][0], b[k][0]))
        and np.array_equal(a[k][1], b[k][1]) and np.array_equal(a[k][2], b[k][2])
        and a[k][3] == b[k][3] for k in a)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=8)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--size", type=int, nargs=2, default=(96, 72))
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3,
                    help="runs of every variant, interleaved; figures are their medians")
    ap.add_argument("--keep", type=Path, help="keep the captures here (default: a temp dir)")
    args = ap.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="bench_batch_"))
    load_start = os.getloadavg()
    t = time.perf_counter()
    train = {a: [_synth(root / "train" / a, a, "training", 2 * args.frames, args.size, k)]
             for k, a in enumerate(GAITS)}
    pristine = [_synth(root / "pristine" / f"cap{i}", GAITS[i % 2], "test", args.frames,
                       args.size, 10 + i) for i in range(args.captures)]
    bank = root / "bank"
    pipeline.train(train, bank, iters=args.iters, progress=False)
    setup_s = time.perf_counter() - t

    def copy(name: str) -> list[Path]:
        dest = root / name
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(root / "pristine", dest)
        return [dest / p.name for p in pristine]

    def direct(name: str) -> dict:
        caps = copy(name)
        return _direct(caps, bank, args.particles) | {"caps": caps}

    def batch(n: int, name: str) -> tuple[dict, list[Path]]:
        caps = copy(name)
        t = time.perf_counter()
        with open_client(workers=n) as client:
            imported = client.run(_warm, str(pristine[0]), settings)
            start_s = time.perf_counter() - t
            before, c0 = client.run(_sched), time.process_time()
            result = run_batch(caps, STAGES, settings, client=client, progress=False,
                               say=lambda *_: None)
            client_cpu_s = time.process_time() - c0
            where = _where(before, client.run(_sched), result.summary["seconds"])
        s = result.summary
        task_s = sum(r["seconds"] for r in result.records.values())
        return {"wall_s": s["seconds"], "task_s": task_s,
                "task_cpu_s": sum(r["cpu_s"] for r in result.records.values()),
                "cpu_s_per_capture": sum(r["cpu_s"] for r in result.records.values())
                / len(caps),
                "client_cpu_s": client_cpu_s, "workers": where,
                "cluster_start_s": start_s,
                "rss_after_warm_up_mb": max(imported.values()),
                "captures_per_min": 60.0 * len(caps) / s["seconds"],
                "failed": s["failed"], "peak_rss_mb_per_worker": s["peak_rss_mb_per_worker"],
                "tasks": len(result.records)}, caps

    PinThreads().setup(None)  # the workers' OpenCV and carver threads here too
    settings = resolve_settings(bank, particles=args.particles)
    # The machine's speed drifts over tens of seconds (other machines' load on the host), as
    # long as one run of each: so every variant runs once per round, the rounds interleave
    # them, and each figure is the median over the rounds.
    rounds: list[dict] = []
    identical, reference = True, None
    for r in range(args.rounds):
        d = direct(f"direct{r}")
        if reference is None:
            reference = _results(d["caps"], bank, args.particles)
        got = {"direct": d}
        for n in (1, 2):
            run, caps = batch(n, f"batch{n}_{r}")
            identical = identical and run["failed"] == 0 and _same(
                reference, _results(caps, bank, args.particles))
            got[n] = run
            # the same work on plain processes: what two cores give now, without Dask
            got[f"pool{n}"] = _pool(n, copy(f"pool{n}_{r}"), bank, args.particles,
                                    pristine[0], settings)
        rounds.append(got)

    def med(f) -> float:
        return float(np.median([f(g) for g in rounds]))

    one, two = rounds[-1][1], rounds[-1][2]
    frames = rounds[0]["direct"]["frames"]
    direct_s = med(lambda g: g["direct"]["wall_s"])
    direct_cpu_s = med(lambda g: g["direct"]["cpu_s"])
    unloaded = None
    if all(g[1]["workers"] and g[2]["workers"] for g in rounds):
        def busy(w):
            return w["on_cpu_s"] + w["idle_s"]
        unloaded = med(lambda g: max(busy(w) for w in g[1]["workers"].values())
                       / max(busy(w) for w in g[2]["workers"].values()))
    speedup = med(lambda g: g[2]["captures_per_min"] / g[1]["captures_per_min"])
    pool_speedup = med(lambda g: g["pool2"]["captures_per_min"] / g["pool1"]["captures_per_min"])
    report = {
        "captures": args.captures, "frames_per_capture": args.frames, "size": list(args.size),
        "cameras": 4, "voxel_m": pipeline.DEFAULT_RECON.voxel, "particles": args.particles,
        "stages": STAGES, "rounds": args.rounds,
        "captures_per_min_1": med(lambda g: g[1]["captures_per_min"]),
        "captures_per_min_2": med(lambda g: g[2]["captures_per_min"]),
        "speedup_2_over_1": speedup,
        "speedup_2_over_1_per_round": [g[2]["captures_per_min"] / g[1]["captures_per_min"]
                                       for g in rounds],
        "speedup_2_over_1_unloaded_est": unloaded,
        "pool_speedup_2_over_1": pool_speedup,
        "pool_speedup_2_over_1_per_round": [g["pool2"]["captures_per_min"]
                                            / g["pool1"]["captures_per_min"] for g in rounds],
        "speedup_vs_pool": speedup / pool_speedup,
        "cpu_s_per_capture_1": med(lambda g: g[1]["cpu_s_per_capture"]),
        "cpu_s_per_capture_2": med(lambda g: g[2]["cpu_s_per_capture"]),
        "overhead_pct": med(lambda g: 100.0 * (g[1]["wall_s"] - g["direct"]["wall_s"])
                            / g["direct"]["wall_s"]),
        "overhead_per_task_ms": med(lambda g: 1000.0 * (g[1]["wall_s"] - g[1]["task_s"])
                                    / g[1]["tasks"]),
        "scheduling_overhead_pct": med(lambda g: 100.0 * (g[1]["wall_s"] - g[1]["task_s"])
                                       / g[1]["task_s"]),
        "overhead_cpu_pct": med(lambda g: 100.0 * (g[1]["task_cpu_s"] - g["direct"]["cpu_s"])
                                / g["direct"]["cpu_s"]),
        "identical": bool(identical),
        "direct_s": direct_s, "direct_cpu_s": direct_cpu_s,
        "direct_captures_per_min": 60.0 * args.captures / direct_s,
        "stage_ms_per_frame": {k: 1000.0 * med(lambda g, k=k: g["direct"]["stage_s"][k]) / frames
                               for k in STAGES},
        "stage_cpu_ms_per_frame": {k: 1000.0 * med(lambda g, k=k: g["direct"]["stage_cpu"][k])
                                   / frames for k in STAGES},
        "batch_1": one, "batch_2": two, "pool_1": rounds[-1]["pool1"],
        "pool_2": rounds[-1]["pool2"],
        "peak_rss_mb": max(v for g in rounds for n in (1, 2)
                           for v in g[n]["peak_rss_mb_per_worker"].values()),
        "setup_s": setup_s, "cores": os.cpu_count(),
        "load_start": load_start, "load_end": os.getloadavg(),
    }
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)
    print(f"{args.captures} captures x {len(STAGES)} stages: {report['captures_per_min_1']:.2f} "
          f"captures/min on 1 worker, {report['captures_per_min_2']:.2f} on 2 "
          f"({report['speedup_2_over_1']:.2f}x; plain processes "
          f"{report['pool_speedup_2_over_1']:.2f}x); overhead {report['overhead_pct']:.1f}% "
          f"({report['overhead_per_task_ms']:.0f} ms/task); identical {report['identical']}; "
          f"load {load_start[0]:.1f} -> {report['load_end'][0]:.1f} on {os.cpu_count()} cores")
    print(json.dumps(report))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
