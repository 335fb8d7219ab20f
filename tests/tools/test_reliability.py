"""Trustworthy under bad input, interruption and concurrency (issue 13), on a tiny studio.

Geometry checked before carving, evidence checked after it, no silent substitution of a
camera, locked and atomic outputs (a second writer is told, a failed run leaves nothing, a
full or read-only disk leaves the old output intact), kill-and-rerun.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hulltrack.motion.procedural import procedural_sequence
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import pipeline
from hulltrack.tools.io.atomic import OutputExistsError, is_temp_name
from hulltrack.tools.io.capture import Capture, CaptureError
from hulltrack.tools.io.hulls import HullSet
from hulltrack.tools.io.lock import LockedError, bank_lock, derived_lock, locked
from hulltrack.tools.recon_settings import ReconSettings
from hulltrack.tools.stages import frames_without_evidence, hull_evidence
from hulltrack.tools.studio.synth import synthesize_capture
from hulltrack.tools.subjects import body_params

REPO = Path(__file__).resolve().parents[2]
SIZE = (64, 48)
COARSE = ReconSettings(voxel=0.05)
CLI = "import sys; from hulltrack.tools.cli import main; sys.exit(main())"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny")
    motion = procedural_sequence([("walk", 6)], fps=30.0, body=body_params("training"), seed=0)
    return synthesize_capture(motion, root / "cap", cameras=ring_rig(4, size=SIZE), size=SIZE,
                              fps=30.0, seed=0, progress=False)


@pytest.fixture(scope="module")
def bank(tiny, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("banks") / "bank"
    pipeline.train({"walk": tiny}, out, recon=COARSE, iters=3, progress=False)
    return out


def _copy(tiny: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "cap"
    shutil.copytree(tiny, dst, ignore=shutil.ignore_patterns("derived"))
    return dst


def _edit(path: Path, fn) -> None:
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _leftovers(root: Path) -> list[Path]:
    """Temp names and derived entries without a result under ``root``."""
    temps = [p for p in root.rglob("*") if is_temp_name(p.name)]
    empty = [d for d in root.rglob("derived/*-*")
             if d.is_dir() and not any(f.suffix == ".npz" for f in d.iterdir())]
    return temps + empty


# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("t, why", [([0.0, 0.0, 1e9], r"\d px across"),
                                    ("behind", "behind it")])
def test_a_camera_that_does_not_see_the_volume_is_refused(tiny, tmp_path, t, why):
    cap_dir = _copy(tiny, tmp_path)

    def move(doc):
        cam = doc["cameras"]["cam1"]
        cam["t"] = t if t != "behind" else [cam["t"][0], cam["t"][1], -cam["t"][2]]
    _edit(cap_dir / "calibration.json", move)
    with pytest.raises(CaptureError, match=rf"calibration\.json: camera\(s\) 'cam1' \({why}"):
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
    assert _leftovers(cap_dir) == []


def test_a_volume_no_camera_sees_and_a_tolerance_of_every_camera_are_refused(tiny, tmp_path):
    cap_dir = _copy(tiny, tmp_path)
    cap = Capture.open(cap_dir)
    with pytest.raises(CaptureError, match="--tolerance 4 with 4 cameras"):
        pipeline.reconstruct(cap, ReconSettings(voxel=0.05, tolerance=4), progress=False)
    pipeline.reconstruct(cap, ReconSettings(voxel=0.05, tolerance=3), progress=False)
    _edit(cap_dir / "capture.json", lambda m: m.update(volume=[[50, 50, 0], [52, 52, 2]]))
    with pytest.raises(CaptureError, match=r"'cam0' .*'cam3' .*do not see the carving volume"):
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)


def test_a_calibration_in_mm_read_as_metres_is_refused(tiny, tmp_path):
    """t in millimetres under "units": "m" puts the ring inside the volume (and vice versa
    for "mm" on a file in metres): refused, not carved."""
    cap_dir = _copy(tiny, tmp_path)
    _edit(cap_dir / "calibration.json", lambda d: d.update(units="mm"))
    with pytest.raises(CaptureError, match=r"\['cam0', 'cam1', 'cam2', 'cam3'\] sit inside"):
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)


def test_a_grid_too_large_is_refused_before_any_work(tiny):
    with pytest.raises(CaptureError, match=r"0\.2 mm voxel .* too large"):
        pipeline.reconstruct(Capture.open(tiny), ReconSettings(voxel=0.0002), progress=False)


# --------------------------------------------------------------------------- evidence
def test_hull_evidence_names_empty_full_and_boundary_frames():
    shape = (4, 5, 6)
    n = int(np.prod(shape))
    inner = np.ravel_multi_index(([1, 2], [2, 2], [0, 3]), shape)  # floor voxel allowed
    side = np.ravel_multi_index(([0], [2], [3]), shape)
    top = np.ravel_multi_index(([2], [2], [5]), shape)
    full = np.arange(n // 2 + 1)
    hs = HullSet(np.zeros(3), 0.1, shape, [inner, np.zeros(0, np.int64), side, top, full],
                 [inner] * 5)
    ev = hull_evidence(hs)
    assert (ev.n_frames, ev.empty, ev.full) == (5, (1,), (4,))
    assert ev.boundary == (2, 3, 4) and not ev.ok
    assert hull_evidence(HullSet(np.zeros(3), 0.1, shape, [inner], [inner])).ok
    feats = np.array([[1.0, 0.0], [0.0, 0.0], [np.nan, 1.0], [0.0, 2.0], [1.0, 1.0]])
    assert frames_without_evidence(hs, feats).tolist() == [1, 2]


def _blank(cap_dir: Path) -> None:
    """Every frame replaced by its background plate: the subject is outside every view."""
    for cam in (cap_dir / "frames").iterdir():
        for f in cam.iterdir():
            shutil.copy(cap_dir / "backgrounds" / f"{cam.name}.png", f)


def test_no_subject_in_view_warns_per_frame_and_track_refuses(tiny, bank, tmp_path, caplog):
    cap_dir = _copy(tiny, tmp_path)
    _blank(cap_dir)
    with caplog.at_level(logging.WARNING, logger="hulltrack.tools.pipeline"):
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
    text = caplog.text
    assert all(f"frame {i}: the hull is empty" in text for i in range(6))
    assert "of 6 hulls, 6 empty" in text
    out = tmp_path / "t.npz"
    with pytest.raises(CaptureError, match="no evidence to (track|describe): all 6"):
        pipeline.track(cap_dir, bank, method="M5", particles=10, out=out, progress=False)
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_a_valid_capture_gives_no_evidence_warning(tiny, caplog):
    with caplog.at_level(logging.WARNING, logger="hulltrack.tools.pipeline"):
        pipeline.reconstruct(Capture.open(tiny), COARSE, progress=False)
    assert caplog.text == ""


def test_a_shape_context_bank_never_uses_another_camera(tiny):
    """Issue 13: the bank's camera missing from the capture used to be replaced by the first
    camera (walk RMS 74 -> 205 mm, nothing said)."""
    cap = Capture.open(tiny)
    sc = SimpleNamespace(feature_type="shape-context", settings={"camera": "studioB_cam7"},
                         codebook={})
    with pytest.raises(CaptureError, match=r"camera 'studioB_cam7', which this capture does not"):
        pipeline.capture_features(cap, sc, COARSE, progress=False)
    with pytest.raises(CaptureError, match="does not say which camera"):
        pipeline.capture_features(cap, SimpleNamespace(feature_type="shape-context",
                                                       settings={}, codebook={}),
                                  COARSE, progress=False)


# --------------------------------------------------------------------------- outputs
def test_train_over_an_existing_bank_needs_add_or_overwrite(tiny, bank, tmp_path):
    out = tmp_path / "b"
    shutil.copytree(bank, out)
    before = (out / "manifest.json").read_bytes()
    with pytest.raises(OutputExistsError, match=r"b: a bank is there already; pass --add"):
        pipeline.train({"walk": tiny}, out, recon=COARSE, iters=3, progress=False)
    assert (out / "manifest.json").read_bytes() == before
    with pytest.raises(ValueError, match="exclude each other"):
        pipeline.train({"walk": tiny}, out, add=True, overwrite=True, progress=False)
    pipeline.train({"walk": tiny}, out, recon=COARSE, iters=3, progress=False, overwrite=True)


def test_synth_over_an_existing_capture_says_so(tiny):
    motion = procedural_sequence([("walk", 2)], fps=30.0)
    with pytest.raises(OutputExistsError, match="cap: exists already; choose another --out"):
        synthesize_capture(motion, tiny, cameras=ring_rig(2, size=SIZE), progress=False)


def test_a_failed_run_leaves_no_entry(tiny, tmp_path):
    cap_dir = _copy(tiny, tmp_path)
    (cap_dir / "frames" / "cam2" / "000004.png").unlink()
    with pytest.raises(CaptureError, match=r"cam2/000004\.png: missing"):
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
    assert _leftovers(cap_dir) == [] and not list(cap_dir.glob("derived/hull-*"))


def test_a_track_and_its_sidecar_belong_together(tiny, bank, tmp_path):
    out = tmp_path / "t.npz"
    pipeline.track(tiny, bank, method="M5", particles=10, seed=0, out=out, progress=False)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["frames_without_evidence"] == [] and len(meta["track_sha256"]) == 64
    assert pipeline.evaluate(out)["frames_without_evidence"] == 0
    # an interrupted pair: the other seed's track under the first one's sidecar
    other = tmp_path / "u.npz"
    pipeline.track(tiny, bank, method="M5", particles=10, seed=1, out=other, progress=False)
    shutil.copy(other, out)
    with pytest.raises(CaptureError, match="do not belong together"):
        pipeline.evaluate(out)


# --------------------------------------------------------------------------- locks
def _hold(lock_call: str, seconds: float, tmp_path: Path) -> subprocess.Popen:
    """A process that holds a lock for ``seconds`` (it prints 'held' once it has it), then
    writes ``released`` just before letting go."""
    code = (f"import time, pathlib; from hulltrack.tools.io.lock import *\n"
            f"with {lock_call}:\n    print('held', flush=True); time.sleep({seconds})\n"
            f"    pathlib.Path({str(tmp_path / 'released')!r}).write_text('x')\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_writer_of_a_bank_is_told(tiny, tmp_path):
    out = tmp_path / "b"
    holder = _hold(f"bank_lock({str(out)!r})", 30, tmp_path)
    try:
        with pytest.raises(LockedError, match=rf"b: pid {holder.pid} is writing it"):
            pipeline.train({"walk": tiny}, out, recon=COARSE, iters=3, progress=False)
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_writer_of_a_bank_being_read_is_told_so(tmp_path):
    """A reader (``track`` holds its bank's lock shared) is not called the writer: the lock
    file still holds the last writer's pid, which the message must not name."""
    out = tmp_path / "b"
    with bank_lock(out):  # this process, the last writer, leaves its pid in the file
        pass
    holder = _hold(f"bank_lock({str(out)!r}, wait=True, shared=True)", 30, tmp_path)
    try:
        with pytest.raises(LockedError, match="b: another process is reading it; try again"), \
                bank_lock(out):
            pass
        with bank_lock(out, wait=True, shared=True):  # readers share it
            pass
    finally:
        holder.kill()
        holder.wait()
    with bank_lock(out):  # and a killed reader leaves no lock behind
        pass


def test_writers_of_one_capture_wait_for_each_other(tiny, tmp_path):
    cap_dir = _copy(tiny, tmp_path)
    holder = _hold(f"derived_lock({str(cap_dir)!r})", 1.0, tmp_path)
    try:
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
        assert (tmp_path / "released").exists()  # it ran only once the holder let go
    finally:
        holder.wait()


def test_locks_are_reentrant_in_one_process(tmp_path):
    # not re-entrant, the inner non-waiting lock would raise LockedError
    with locked(tmp_path / "l", "x"), locked(tmp_path / "l", "x", wait=False), \
            derived_lock(tmp_path), derived_lock(tmp_path, shared=True):
        pass
    with bank_lock(tmp_path / "bank"), bank_lock(tmp_path / "bank"):
        pass


# --------------------------------------------------------------------------- disks
def _mount(where: Path, size: str) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a small tmpfs needs root")
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                       capture_output=True, check=False)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")


def _umount(where: Path) -> None:
    subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)


def test_a_full_disk_fails_cleanly_and_keeps_what_was_there(tiny, tmp_path):
    m = tmp_path / "small"
    _mount(m, "2m")
    try:
        cap_dir = _copy(tiny, m)
        pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
        sil = next(cap_dir.glob("derived/hull-*/silhouettes/cam0/000000.png"))
        good = sil.read_bytes()
        with open(m / "fill", "wb") as f:  # fill the disk
            try:
                while True:
                    f.write(b"\0" * 65536)
                    f.flush()
            except OSError:
                pass
        with pytest.raises(OSError):
            pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False, force=True)
        assert sil.read_bytes() == good  # never replaced by a 0-byte PNG
        assert [p for p in _leftovers(cap_dir) if is_temp_name(p.name)] == []
        with pytest.raises(OSError):
            pipeline.reconstruct(Capture.open(cap_dir), ReconSettings(voxel=0.04),
                                 progress=False)
        assert _leftovers(cap_dir) == []
    finally:
        _umount(m)


def test_a_read_only_output_folder_fails_before_writing(tiny, bank, tmp_path):
    m = tmp_path / "ro"
    _mount(m, "16m")
    try:
        cap_dir = _copy(tiny, m)
        subprocess.run(["mount", "-o", "remount,ro", str(m)], check=True)
        with pytest.raises(OSError, match="Read-only"):
            pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
        with pytest.raises(OSError, match="Read-only"):
            pipeline.train({"walk": tiny}, m / "bank", recon=COARSE, iters=3, progress=False)
        assert not (cap_dir / "derived").exists() and not (m / "bank").exists()
    finally:
        _umount(m)


# --------------------------------------------------------------------------- kill, rerun
def _cli(args, cwd) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CLI, *map(str, args)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _hulls(cap_dir: Path) -> list[np.ndarray]:
    (path,) = cap_dir.glob("derived/hull-*/hulls.npz")
    with np.load(path) as z:
        return [z[k] for k in sorted(z.files)]


@pytest.mark.slow
def test_kill_reconstruct_then_rerun_gives_the_clean_result(tiny, tmp_path):
    cap_dir = _copy(tiny, tmp_path)
    p = _cli(["reconstruct", cap_dir, "--voxel", "0.05"], tmp_path)
    deadline = time.time() + 120
    while time.time() < deadline and not list(cap_dir.glob("derived/hull-*/silhouettes/*/*")):
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not list(cap_dir.glob("derived/hull-*/hulls.npz"))  # killed mid-run
    pipeline.reconstruct(Capture.open(cap_dir), COARSE, progress=False)
    clean = _copy(tiny, tmp_path / "clean")
    pipeline.reconstruct(Capture.open(clean), COARSE, progress=False)
    assert all(np.array_equal(a, b) for a, b in zip(_hulls(cap_dir), _hulls(clean)))
    assert _leftovers(cap_dir) == []


@pytest.mark.slow
def test_kill_train_then_rerun_and_two_trains_at_once(tiny, bank, tmp_path):
    out = tmp_path / "bank"
    args = ["train", "--action", f"walk={tiny}", "--out", out, "--voxel", "0.05", "--iters"]
    p = _cli([*args, "300"], tmp_path)
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / ".bank.lock").exists():
        time.sleep(0.05)
    time.sleep(2.0)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not out.exists() or (out / "manifest.json").is_file()  # never a half bank
    # two at once, into a new folder (on an idle machine the killed train may have finished
    # its bank before the kill): one writes the bank, the other is told and leaves it alone
    out = tmp_path / "bank2"
    args[args.index(tmp_path / "bank")] = out
    procs = [_cli([*args, "3"], tmp_path) for _ in range(2)]
    res = [(q.wait(timeout=300), *q.communicate()) for q in procs]
    assert sorted(rc for rc, _, _ in res) == [0, 2], res
    loser = next(err for rc, _, err in res if rc)
    # the holder's pid is named once it has written it into the lock file; a loser that
    # comes in between the winner's flock and that write is told "another process"
    assert "Traceback" not in loser and re.search(
        r"bank2: ((pid \d+|another process) is writing it|a bank is there)", loser), loser
    assert [p.name for p in tmp_path.rglob("*") if is_temp_name(p.name)] == []
    ref = tmp_path / "ref"
    pipeline.train({"walk": tiny}, ref, recon=COARSE, iters=3, progress=False)
    # the winner's bank is a whole, proper training: the same samples, and GPDM tensors equal
    # to a last-bit rounding (two processes' BLAS calls under load once differed in one ulp;
    # one process's stages are compared bit for bit in the determinism test below)
    _assert_same_bank(_bank_state(out), _bank_state(ref))


# --------------------------------------------------------------------------- determinism
def _bank_state(d: Path) -> dict:
    """A bank's learned content, bit for bit: the sample files' bytes and every GPDM tensor
    and number (not the file bytes: torch.save writes a random serialization id, and the
    training report a wall time)."""
    import torch

    def plain(x):
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items() if k != "seconds"}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, torch.Tensor):
            return (str(x.dtype), tuple(x.shape), x.numpy().tobytes())
        return x

    state = {f.name: f.read_bytes() for f in d.glob("model_*.samples.npz")}
    state |= {f.name: plain(torch.load(f, weights_only=True)) for f in d.glob("model_*.gpdm")}
    return state


def _assert_same_bank(a, b, where: str = "bank") -> None:
    """``_bank_state`` trees equal, tensors to a relative 1e-9 (float64 last bits)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            _assert_same_bank(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_bank(x, y, f"{where}[{i}]")
    elif isinstance(a, tuple) and len(a) == 3 and isinstance(a[2], bytes):
        assert a[:2] == b[:2], where
        dt = np.dtype(a[0].replace("torch.", ""))
        x, y = np.frombuffer(a[2], dt), np.frombuffer(b[2], dt)
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=0, err_msg=where)
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9), where
    else:
        assert a == b, where


def _arrays(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k].tobytes() + str(z[k].dtype).encode() for k in z.files}


def test_same_inputs_and_seed_give_bit_identical_stages(tiny, tmp_path):
    """reconstruct, describe, train and track twice on one machine: the same bits (the npz
    files' zip timestamps aside, the arrays are compared byte for byte)."""
    cap = Capture.open(tiny)
    pipeline.reconstruct(cap, COARSE, progress=False)
    hull_file = pipeline.hull_entry(cap, COARSE).file("hulls.npz")
    first = _arrays(hull_file)
    pipeline.reconstruct(cap, COARSE, progress=False, force=True)
    assert _arrays(hull_file) == first
    fs1, _ = pipeline.describe(cap, COARSE, progress=False)
    fs2, _ = pipeline.describe(cap, COARSE, progress=False, force=True)
    assert fs1.values.tobytes() == fs2.values.tobytes()
    banks = [tmp_path / f"b{k}" for k in range(2)]
    for b in banks:
        pipeline.train({"walk": tiny}, b, recon=COARSE, iters=3, progress=False)
    assert _bank_state(banks[0]) == _bank_state(banks[1])
    tracks = [tmp_path / f"t{k}.npz" for k in range(2)]
    for b, t in zip(banks, tracks):
        pipeline.track(tiny, b, method="M5", particles=20, seed=3, out=t, progress=False)
    assert _arrays(tracks[0]) == _arrays(tracks[1])

