"""``hulltrack batch`` on Dask (issue 15): the batch equals the single commands bit for bit, a
failed capture stops no other and sets the exit code, a rerun recomputes nothing, and a
worker killed in the middle changes nothing but the time.

One module-wide LocalCluster of two workers serves the tests (the CLI test attaches to it
with ``--scheduler``); the captures are tiny (16-frame actions, 4 cameras, 96x72).
"""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from hulltrack.descriptors.volume import DEFAULT_VOLUME_NORM
from hulltrack.motion.procedural import procedural_sequence
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import pipeline
from hulltrack.tools.batch import run_batch
from hulltrack.tools.batch.cluster import open_client
from hulltrack.tools.batch.inputs import resolve_captures
from hulltrack.tools.batch.tasks import resolve_settings
from hulltrack.tools.cli import main
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.features import load_features
from hulltrack.tools.io.hulls import load_hulls
from hulltrack.tools.io.jsonio import read_json
from hulltrack.tools.io.track_file import load_track
from hulltrack.tools.studio.synth import synthesize_capture
from hulltrack.tools.subjects import body_params

SIZE = (96, 72)
PARTICLES = 60
STAGES = ["reconstruct", "describe", "track", "evaluate"]
# coarse voxels: carving costs by the grid's voxels, and 4 cm keeps a test in seconds
RECON = pipeline.ReconSettings(voxel=0.04)


def _synth(out, actions, body, seed):
    motion = procedural_sequence([(a, 16) for a in actions], body=body_params(body), seed=seed)
    synthesize_capture(motion, out, cameras=ring_rig(n=4, size=SIZE), size=SIZE, seed=seed,
                       progress=False)
    return out


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """Two training captures and their bank; three test captures (pristine, no derived/)."""
    root = tmp_path_factory.mktemp("batch")
    walk = _synth(root / "train" / "walk", ["walk"], "training", 0)
    jog = _synth(root / "train" / "jog", ["jog"], "training", 1)
    pipeline.train({"walk": [walk], "jog": [jog]}, root / "bank", iters=8, recon=RECON,
                   progress=False)
    for name, actions, seed in (("a", ["walk", "jog"], 2), ("b", ["jog", "walk"], 3),
                                ("c", ["walk"], 4)):
        _synth(root / "pristine" / name, actions, "test", seed)
    return root


@pytest.fixture(scope="module")
def client():
    with open_client(workers=2) as c:
        yield c


def _copy(studio, dest):
    shutil.copytree(studio / "pristine", dest)
    return sorted(p for p in dest.iterdir())


def _single(caps, bank):
    """What the single commands give: {capture name: (hulls, features, track poses, rms)}."""
    out = {}
    for c in caps:
        cap = Capture.open(c)
        hulls = pipeline.reconstruct(cap, RECON, progress=False)
        fs, _ = pipeline.describe(cap, RECON, progress=False)
        result = pipeline.track(c, bank, particles=PARTICLES, progress=False)
        out[c.name] = (hulls, fs.values, result.poses, pipeline.evaluate(result, c)["rms_mm"])
    return out


@pytest.fixture(scope="module")
def single(studio, tmp_path_factory):
    return _single(_copy(studio, tmp_path_factory.mktemp("single") / "caps"), studio / "bank")


def _batch_results(caps, settings):
    """The same from the files a batch left in the captures' caches."""
    out = {}
    for c in caps:
        cap = Capture.open(c)
        hull = pipeline.hull_entry(cap, settings.recon)
        feat = pipeline.feature_entry(cap, hull, "volume", cap.cameras[0].name, DEFAULT_VOLUME_NORM)
        track = load_track(pipeline.default_track_path(c, settings.bank, "M5",
                                                                PARTICLES, 0))
        out[c.name] = (load_hulls(hull.file("hulls.npz")),
                       load_features(feat.file("features.npz")).values, track.poses)
    return out


def _assert_identical(single, batch, rows):
    assert set(single) == set(batch)
    for name, (hulls, feats, poses, rms) in single.items():
        b_hulls, b_feats, b_poses = batch[name]
        assert len(hulls) == len(b_hulls)
        assert all(np.array_equal(x, y) for x, y in zip(hulls.body, b_hulls.body))
        assert np.array_equal(feats, b_feats)
        assert np.array_equal(poses, b_poses)
        (row,) = [r for r in rows if r["capture"].endswith(f"/{name}")]
        assert row["rms_mm"] == rms


def _stamps(caps):
    return {p: p.stat().st_mtime_ns for c in caps for p in (c / "derived").rglob("*.npz")}


def test_batch_equals_single_commands_and_reruns_nothing(studio, client, single, tmp_path):
    caps = _copy(studio, tmp_path / "caps")
    settings = resolve_settings(studio / "bank", particles=PARTICLES)
    result = run_batch(caps, STAGES, settings, out=tmp_path / "out", client=client,
                       progress=False)
    assert result.exit_code == 0 and not result.errors
    rows = result.summary["captures"]
    assert [r["frames"] for r in rows] == [32, 32, 16]
    assert all(r["cached"] == [] for r in rows)  # nothing was there before
    _assert_identical(single, _batch_results(caps, settings), rows)
    md = (tmp_path / "out" / "summary.md").read_text()
    assert md.count("| ok |") == 3 and "0 failed" in md
    # the rerun finds every stage done and rewrites no result
    before = _stamps(caps)
    again = run_batch(caps, STAGES, settings, client=client, progress=False)
    assert all(r["cached"] == STAGES for r in again.summary["captures"])
    assert _stamps(caps) == before
    assert [r["rms_mm"] for r in again.summary["captures"]] == [r["rms_mm"] for r in rows]
    assert all(r["budget_rms_mm"] is None for r in rows)
    # --budget: the evaluations again (their key changes), each with the track's budget, whose
    # track figure is the row's RMS (every frame has a model); the tracks are not redone
    with_budget = replace(settings, budget=True)
    third = run_batch(caps, STAGES, with_budget, out=tmp_path / "out_b", client=client,
                      progress=False)
    for r, before_row in zip(third.summary["captures"], rows):
        assert "evaluate" not in r["cached"] and "track" in r["cached"]
        assert r["budget_rms_mm"]["track"] == pytest.approx(before_row["rms_mm"])
        assert r["budget_rms_mm"]["model_floor"] <= r["budget_rms_mm"]["nearest_training_pose"] + 2
    assert "budget: nearest pose / model floor / feature optimum" in \
        (tmp_path / "out_b" / "summary.md").read_text()
    with pytest.raises(ValueError, match="evaluate"):
        run_batch(caps, ["reconstruct"], with_budget, client=client, progress=False)


def test_failed_capture_stops_no_other_and_sets_the_exit_code(studio, client, tmp_path, capsys):
    caps = _copy(studio, tmp_path / "caps")
    broken = caps[1]
    cam = Capture.open(broken).camera_names[2]
    victim = Capture.open(broken).frame_files(cam)[5]
    victim.write_bytes(b"not an image")
    (tmp_path / "list.txt").write_text("# the captures\n" + "\n".join(
        os.path.relpath(c, tmp_path) for c in caps) + "\n")
    code = main(["batch", "--list", str(tmp_path / "list.txt"), "--stages", "reconstruct,describe", "--voxel", "0.04",
                 "--scheduler", client.scheduler_info()["address"], "--out", str(tmp_path / "out")])
    assert code == 1
    err = capsys.readouterr().err
    assert f"{broken}: failed at reconstruct" in err and cam in err
    summary = read_json(tmp_path / "out" / "summary.json")
    status = {r["capture"]: r["status"] for r in summary["captures"]}
    assert summary["settings"]["recon"]["voxel"] == 0.04
    assert status == {str(caps[0]): "ok", str(broken): "failed", str(caps[2]): "ok"}
    assert summary["failed"] == 1
    # the others went through both stages
    for c in (caps[0], caps[2]):
        cap = Capture.open(c)
        assert pipeline.hull_entry(cap, RECON).file("hulls.npz").is_file()


def test_inputs_globs_lists_and_errors(studio, tmp_path):
    caps = resolve_captures([str(studio / "pristine" / "*"), str(studio / "pristine" / "a")])
    assert [c.name for c in caps] == ["a", "b", "c"]  # each once, in order
    with pytest.raises(FileNotFoundError, match="nothing.*matches no capture"):
        resolve_captures([str(tmp_path / "nothing*")])
    with pytest.raises(FileNotFoundError, match="no such file"):
        resolve_captures([], [tmp_path / "missing.txt"])
    with pytest.raises(ValueError, match="feature type is 'volume', not 'shape-context'"):
        resolve_settings(studio / "bank", feature="shape-context")


@pytest.mark.slow
def test_killed_worker_changes_nothing(studio, single, tmp_path):
    caps = _copy(studio, tmp_path / "caps")
    settings = resolve_settings(studio / "bank", particles=PARTICLES)
    killed: list[int] = []
    with open_client(workers=2) as c:
        pids = c.run(os.getpid)

        def kill_one():
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                for addr, keys in c.processing().items():
                    if any(str(k).startswith(("describe", "track")) for k in keys):
                        os.kill(pids[addr], signal.SIGKILL)
                        killed.append(pids[addr])
                        return
                time.sleep(0.05)

        t = threading.Thread(target=kill_one)
        t.start()
        result = run_batch(caps, STAGES, settings, client=c, progress=False)
        t.join()
    assert killed, "no worker was killed: the batch finished first"
    assert result.exit_code == 0, result.errors
    _assert_identical(single, _batch_results(caps, settings), result.summary["captures"])


def _pools():
    """A worker's carver and OpenCV thread counts (run in the worker by ``client.run``)."""
    import cv2

    from hulltrack.recon.hull import Carver, Grid

    grid = Grid.around((-0.2, -0.2, 0.8), (0.2, 0.2, 1.2), 0.1)
    return Carver(ring_rig(n=2, size=SIZE), grid).workers, cv2.getNumThreads()


def test_workers_run_one_carver_and_one_opencv_thread(client):
    # the carver's 2 threads and OpenCV's one per core made a worker use 1.26 cores; the
    # plugin pins both in every worker of every client open_client gives, this process not
    assert set(client.run(_pools).values()) == {(1, 1)}
    assert len(client.nthreads()) == 2
