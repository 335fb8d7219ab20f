"""Probe the command line with bad input, interruption and concurrency (issue 13).

Every case copies a tiny synthetic capture (and bank), breaks something, runs ``hulltrack``
in a subprocess and classifies the outcome:

- ``clear``: a non-zero exit whose last stderr line is a one-line message (no traceback), or
  an exit 0 whose output names the problem (a warning the case expects);
- ``traceback``: a Python traceback (or an exception shown raw);
- ``silent``: exit 0 with wrong output and no word about it;
- ``partial``: output left behind by the failed or interrupted run (temp files, empty
  ``derived/<stage>-*`` folders, a half-written bank), whatever the exit code.

Usage::

    python bench/probe.py [--work DIR] [--only NAME,...]

The CLI is started as ``python -c 'from hulltrack.tools.cli import main; ...'`` with the
environment passed on, so ``PYTHONPATH`` may point at another checkout's packages (the
"before" run of issue 13). The last line printed is one JSON object: the counts per outcome
and each case's outcome.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

CLI = "import sys; from hulltrack.tools.cli import main; sys.exit(main())"
TEMP = re.compile(r"^\..+\.\d+-[0-9a-f]{8}\.tmp(\.[A-Za-z0-9]+)?$")
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
VOX = ["--voxel", "0.05"]
NO_CACHE = shutil.ignore_patterns("derived")


def run(args: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CLI, *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, check=False)


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CLI, *map(str, args)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def leftovers(root: Path) -> list[str]:
    """Temp names, and derived entries or banks that hold no result, under ``root``."""
    out = []
    if not root.exists():
        return out
    for p in root.rglob("*"):
        if TEMP.match(p.name):
            out.append(str(p.relative_to(root)))
    for d in root.rglob("derived/*-*"):
        if d.is_dir() and not any(f.name.endswith(".npz") for f in d.iterdir()):
            out.append(str(d.relative_to(root)) + "/ (no result)")
    for d in root.rglob("*"):
        if d.is_dir() and d.name.startswith("bank") and any(d.iterdir()) \
                and not (d / "manifest.json").is_file():
            out.append(str(d.relative_to(root)) + "/ (bank without manifest)")
    return out


@dataclass
class Outcome:
    kind: str
    detail: str = ""


def classify(p: subprocess.CompletedProcess, marked: str | None = None,
             wrong: Callable[[], str | None] | None = None) -> Outcome:
    err = p.stderr.strip()
    # progress bars end lines with \r; the message is the last real line
    lines = [ln.split("\r")[-1].strip() for ln in err.splitlines() if ln.split("\r")[-1].strip()]
    last = lines[-1] if lines else ""
    if "Traceback (most recent call last)" in err:
        return Outcome("traceback", last[:160])
    if p.returncode != 0:
        if not last:
            return Outcome("traceback", f"exit {p.returncode} with no message")
        return Outcome("clear", last[:160])
    text = p.stdout + p.stderr
    if marked is not None and re.search(marked, text, re.IGNORECASE):
        hit = next((ln for ln in text.splitlines() if re.search(marked, ln, re.IGNORECASE)), "")
        return Outcome("clear", "warned: " + hit.split("\r")[-1].strip()[:150])
    why = wrong() if wrong is not None else "exit 0"
    if why is None:
        return Outcome("clear", "exit 0, output correct")
    return Outcome("silent", why)


@dataclass
class Case:
    name: str
    body: Callable[[Path], Outcome]
    note: str = ""


@dataclass
class Fixture:
    work: Path
    base: Path = field(init=False)
    bank: Path = field(init=False)
    sc_bank: Path = field(init=False)

    def setup(self) -> None:
        self.base = self.work / "base"
        self.bank = self.work / "bank_base"
        self.sc_bank = self.work / "bank_sc"
        if not self.base.exists():
            p = run(["synth", "--motion", "walk", "--frames-per-action", "8", "--cameras", "4",
                     "--size", "96x72", "--out", self.base], self.work)
            if p.returncode:
                raise SystemExit(f"probe setup: synth failed\n{p.stderr}")
        for bank, extra in ((self.bank, []), (self.sc_bank, ["--feature", "shape-context"])):
            if not bank.exists():
                p = run(["train", "--action", f"walk={self.base}", "--out", bank, "--iters",
                         "5", *VOX, *extra], self.work)
                if p.returncode:
                    raise SystemExit(f"probe setup: train failed\n{p.stderr}")
        # the copies must not inherit the base's cache
        shutil.rmtree(self.base / "derived", ignore_errors=True)

    def capture(self, d: Path) -> Path:
        """A copy of the base capture without its cache (cases train on the base)."""
        c = d / "cap"
        shutil.copytree(self.base, c, ignore=NO_CACHE)
        return c


def _edit_json(path: Path, fn: Callable[[dict], None], raw: str | None = None) -> None:
    if raw is not None:
        path.write_text(raw)
        return
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def calib_case(edit: Callable[[dict], None], marked: str | None = None, cmd: str = "reconstruct"):
    def body(d: Path) -> Outcome:
        c = FIX.capture(d)
        _edit_json(c / "calibration.json", edit)
        p = run([cmd, c, *VOX], d)
        o = classify(p, marked)
        return _partial(o, d)
    return body


def meta_case(edit: Callable[[dict], None] | None = None, raw: str | bytes | None = None,
              marked: str | None = None):
    def body(d: Path) -> Outcome:
        c = FIX.capture(d)
        if isinstance(raw, bytes):
            (c / "capture.json").write_bytes(raw)
        else:
            _edit_json(c / "capture.json", edit or (lambda m: None), raw)
        p = run(["reconstruct", c, *VOX], d)
        return _partial(classify(p, marked), d)
    return body


def _partial(o: Outcome, d: Path) -> Outcome:
    left = leftovers(d)
    if left and o.kind != "traceback":
        return Outcome("partial", f"{o.kind}: {o.detail[:80]}; left: {left[:3]}")
    if left:
        o.detail += f"; left: {left[:3]}"
    return o


def cam0(doc: dict) -> dict:
    return doc["cameras"][next(iter(doc["cameras"]))]


def _set(key: str, value) -> Callable[[dict], None]:
    def f(doc: dict) -> None:
        cam0(doc)[key] = value
    return f


def _k(fn) -> Callable[[dict], None]:
    def f(doc: dict) -> None:
        K = cam0(doc)["K"]
        fn(K)
    return f


def _far(doc: dict) -> None:
    cam0(doc)["t"] = [0.0, 0.0, 1e9]


def _behind(doc: dict) -> None:
    c = cam0(doc)
    c["t"] = [c["t"][0], c["t"][1], -c["t"][2]]


def _all(key, value):
    def f(doc):
        for c in doc["cameras"].values():
            c[key] = value
    return f


# ------------------------------------------------------------------------- special cases
def case_volume_unseen(d: Path) -> Outcome:
    c = FIX.capture(d)
    _edit_json(c / "capture.json", lambda m: m.update(volume=[[50, 50, 0], [52, 52, 2]]))
    return _partial(classify(run(["reconstruct", c, *VOX], d), r"volume|no camera|empty"), d)


def case_tolerance(d: Path) -> Outcome:
    c = FIX.capture(d)
    return _partial(classify(run(["reconstruct", c, *VOX, "--tolerance", "4"], d),
                             r"tolerance|fills"), d)


def _blank(c: Path) -> None:
    """Every frame replaced by its background plate: no subject in any view."""
    for cam in (c / "frames").iterdir():
        bg = c / "backgrounds" / f"{cam.name}.png"
        for f in cam.iterdir():
            shutil.copy(bg, f)


def case_empty_hulls(d: Path) -> Outcome:
    c = FIX.capture(d)
    _blank(c)
    return _partial(classify(run(["reconstruct", c, *VOX], d), r"empty"), d)


def case_track_no_evidence(d: Path) -> Outcome:
    c = FIX.capture(d)
    _blank(c)
    p = run(["track", c, "--bank", FIX.bank, "--particles", "20", "--out", d / "t.npz"], d)
    return _partial(classify(p, r"no evidence|without evidence|empty"), d)


def case_evaluate_no_evidence(d: Path) -> Outcome:
    c = FIX.capture(d)
    _blank(c)
    run(["track", c, "--bank", FIX.bank, "--particles", "20", "--out", d / "t.npz"], d)
    if not (d / "t.npz").exists():
        return Outcome("clear", "track refused: nothing to evaluate")
    p = run(["evaluate", d / "t.npz"], d)
    return classify(p, r"no evidence|without evidence")


def case_sc_camera_missing(d: Path) -> Outcome:
    c = FIX.capture(d)
    # rename the bank's camera (cam0) to camX everywhere in the test capture
    meta = json.loads((c / "capture.json").read_text())
    meta["cameras"] = ["camX" if n == "cam0" else n for n in meta["cameras"]]
    (c / "capture.json").write_text(json.dumps(meta))
    cal = json.loads((c / "calibration.json").read_text())
    cal["cameras"] = {("camX" if n == "cam0" else n): v for n, v in cal["cameras"].items()}
    (c / "calibration.json").write_text(json.dumps(cal))
    (c / "frames" / "cam0").rename(c / "frames" / "camX")
    (c / "backgrounds" / "cam0.png").rename(c / "backgrounds" / "camX.png")
    p = run(["track", c, "--bank", FIX.sc_bank, "--particles", "20", "--out", d / "t.npz"], d)
    return _partial(classify(p, r"camera 'cam0'|substitut"), d)


def case_train_over_bank(d: Path) -> Outcome:
    bank = d / "bank"
    shutil.copytree(FIX.bank, bank)
    before = (bank / "manifest.json").read_bytes()
    p = run(["train", "--action", f"walk={FIX.base}", "--out", bank, "--iters", "3", *VOX], d)

    def wrong():
        return "replaced the bank without --add/--overwrite" \
            if (bank / "manifest.json").read_bytes() != before else None
    return _partial(classify(p, None, wrong), d)


def case_synth_over_capture(d: Path) -> Outcome:
    c = FIX.capture(d)
    p = run(["synth", "--motion", "walk", "--frames-per-action", "4", "--cameras", "4",
             "--size", "96x72", "--out", c], d)
    return _partial(classify(p), d)


def case_concurrent_train(d: Path) -> Outcome:
    bank = d / "bank"
    args = ["train", "--action", f"walk={FIX.base}", "--out", bank, "--iters", "10", *VOX]
    procs = [start(args, d) for _ in range(2)]
    res = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    wrote = sum(1 for rc, out, _ in res if rc == 0 and "wrote bank" in out)
    tb = [e for _, _, e in res if "Traceback" in e]
    if tb:
        return Outcome("traceback", tb[0].strip().splitlines()[-1][:160])
    left = leftovers(d)
    if left:
        return Outcome("partial", f"left: {left[:3]}")
    if wrote == 2:
        return Outcome("silent", "both printed 'wrote bank'")
    loser = next((e.strip().splitlines()[-1] for rc, _, e in res if rc != 0), "")
    return Outcome("clear", f"one wrote the bank; the other: {loser[:120]}")


def case_kill_reconstruct(d: Path) -> Outcome:
    c = FIX.capture(d)
    p = start(["reconstruct", c, *VOX], d)
    deadline = time.time() + 120
    while time.time() < deadline and not list(c.glob("derived/hull-*/silhouettes/*/*.png")):
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    q = run(["reconstruct", c, *VOX], d)
    if q.returncode:
        return classify(q)
    # the rerun must give the result of a clean run
    clean = d / "clean"
    shutil.copytree(FIX.base, clean, ignore=NO_CACHE)
    run(["reconstruct", clean, *VOX], d)
    a = sorted(c.glob("derived/hull-*/hulls.npz"))
    b = sorted(clean.glob("derived/hull-*/hulls.npz"))
    if not a or not b:
        return Outcome("partial", "no hulls after the rerun")
    left = leftovers(d)
    if left:
        return Outcome("partial", f"after the rerun, left: {left[:3]}")
    import numpy as np
    with np.load(a[0]) as za, np.load(b[0]) as zb:
        same = za.files == zb.files and all(np.array_equal(za[k], zb[k]) for k in za.files)
    return Outcome("clear" if same else "silent",
                   "rerun after SIGKILL = clean run" if same else "rerun differs")


def case_kill_train(d: Path) -> Outcome:
    bank = d / "bank"
    p = start(["train", "--action", f"walk={FIX.base}", "--out", bank, "--iters", "200", *VOX],
              d)
    time.sleep(9)
    p.send_signal(signal.SIGKILL)
    p.wait()
    if bank.exists() and not (bank / "manifest.json").is_file():
        return Outcome("partial", "half-written bank after SIGKILL")
    q = run(["train", "--action", f"walk={FIX.base}", "--out", bank, "--iters", "5", *VOX], d)
    o = classify(q, None, lambda: None)
    if o.kind != "clear":
        return o
    left = leftovers(d)
    return Outcome("partial", f"left: {left[:3]}") if left else \
        Outcome("clear", "rerun after SIGKILL wrote the bank, nothing left over")


def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, check=False).returncode == 0


def _umount(where: Path) -> None:
    subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)


def case_full_disk(d: Path) -> Outcome:
    m = d / "small"
    if not _mount_tmpfs(m, "1200k"):
        return Outcome("skipped", "needs root and tmpfs")
    try:
        c = m / "cap"
        try:
            shutil.copytree(FIX.base, c, ignore=NO_CACHE)
        except OSError:
            pass
        # fill what is left
        with open(m / "fill", "wb") as f:
            try:
                while True:
                    f.write(b"\0" * 65536)
            except OSError:
                pass
        (m / "fill").unlink()
        with open(m / "fill", "wb") as f:
            f.write(b"\0" * (size_free(m) - 8192))
        p = run(["reconstruct", c, *VOX], d)
        o = classify(p)
        left = leftovers(m)
        if left:
            return Outcome("partial", f"{o.kind}: {o.detail[:60]}; left: {left[:3]}")
        return o
    finally:
        _umount(m)


def size_free(p: Path) -> int:
    st = os.statvfs(p)
    return st.f_bavail * st.f_frsize


def case_read_only(d: Path) -> Outcome:
    m = d / "ro"
    if not _mount_tmpfs(m, "64m"):
        return Outcome("skipped", "needs root and tmpfs")
    try:
        shutil.copytree(FIX.base, m / "cap", ignore=NO_CACHE)
        subprocess.run(["mount", "-o", "remount,ro", str(m)], check=True)
        p = run(["reconstruct", m / "cap", *VOX], d)
        return classify(p)
    finally:
        _umount(m)


def case_skip_then_restore(d: Path) -> Outcome:
    c = FIX.capture(d)
    png = c / "frames" / "cam1" / "000003.png"
    keep = png.read_bytes()
    png.unlink()
    run(["reconstruct", c, *VOX, "--skip-bad-frames"], d)
    png.write_bytes(keep)
    p = run(["reconstruct", c, *VOX, "--skip-bad-frames"], d)

    def wrong():
        return "frame 3 still skipped" if "frame 3" in p.stdout else None
    return classify(p, None, wrong)


def case_stale_k(d: Path) -> Outcome:
    c = FIX.capture(d)
    run(["reconstruct", c, *VOX], d)
    _edit_json(c / "calibration.json", _k(lambda K: K.__setitem__(0, [0.0, 0.0, 0.0])))
    return _partial(classify(run(["reconstruct", c, *VOX], d)), d)


def case_tiny_voxel(d: Path) -> Outcome:
    c = FIX.capture(d)
    return _partial(classify(run(["reconstruct", c, "--voxel", "0.0002"], d, timeout=120),
                             r"too (large|many)"), d)


def _asf_case(edit: tuple[str, str]):
    def body(d: Path) -> Outcome:
        src = SHARED / "mocap" / "cmu" / "035"
        if not (src / "35.asf").is_file():
            return Outcome("skipped", "no shared CMU data")
        asf = d / "35.asf"
        text = (src / "35.asf").read_text()
        asf.write_text(text.replace(*edit, 1))
        p = run(["synth", "--amc", src / "35_01.amc", "--asf", asf, "--frames", "0:3",
                 "--cameras", "4", "--size", "96x72", "--out", d / "out"], d)
        return _partial(classify(p), d)
    return body


def _bvh_case(text: str):
    def body(d: Path) -> Outcome:
        (d / "x.bvh").write_text(text)
        p = run(["synth", "--bvh", d / "x.bvh", "--cameras", "4", "--size", "96x72",
                 "--out", d / "out"], d)
        return _partial(classify(p), d)
    return body


def _manifest_case(edit: Callable[[dict], None]):
    def body(d: Path) -> Outcome:
        bank = d / "bank"
        shutil.copytree(FIX.bank, bank)
        _edit_json(bank / "manifest.json", edit)
        c = FIX.capture(d)
        p = run(["track", c, "--bank", bank, "--particles", "20", "--out", d / "t.npz"], d)
        return _partial(classify(p), d)
    return body


def _missing_frame(d: Path) -> Outcome:
    c = FIX.capture(d)
    (c / "frames" / "cam2" / "000005.png").unlink()
    return _partial(classify(run(["reconstruct", c, *VOX], d)), d)


def _more_frames(d: Path) -> Outcome:
    c = FIX.capture(d)
    _edit_json(c / "capture.json", lambda m: m.update(n_frames=20, labels=None))
    return _partial(classify(run(["reconstruct", c, *VOX], d)), d)


def _units(u):
    return lambda doc: doc.update(units=u)


CASES = [
    Case("calib: K zeroed", calib_case(_k(lambda K: K.__setitem__(0, [0.0, 0.0, 0.0])))),
    Case("calib: fx negative", calib_case(_k(lambda K: K[0].__setitem__(0, -abs(K[0][0]))))),
    Case("calib: K lower triangle", calib_case(_k(lambda K: K[2].__setitem__(0, 0.5)))),
    Case("calib: K[2,2]=2", calib_case(_k(lambda K: K[2].__setitem__(2, 2.0)))),
    Case("calib: NaN distortion", calib_case(_set("distortion", [float("nan"), 0, 0, 0, 0]))),
    Case("calib: reflection R", calib_case(
        lambda doc: cam0(doc).update(R=[[-v for v in row] for row in cam0(doc)["R"]]))),
    Case("calib: width Infinity", calib_case(_set("width", float("inf")))),
    Case("calib: width -96", calib_case(_set("width", -96))),
    Case("calib: width 'wide'", calib_case(_set("width", "wide"))),
    Case("calib: units mm", calib_case(_units("mm"))),
    Case("calib: units furlong", calib_case(_units("furlong"))),
    Case("calib: camera 1e9 m away", calib_case(_far, r"does not see|volume")),
    Case("calib: camera behind the volume", calib_case(_behind, r"does not see|behind")),
    Case("calib: t has 2 values", calib_case(_set("t", [0.0, 1.0]))),
    Case("capture.json: n_frames null", meta_case(lambda m: m.update(n_frames=None))),
    Case("capture.json: n_frames 'abc'", meta_case(lambda m: m.update(n_frames="abc"))),
    Case("capture.json: n_frames 2.5", meta_case(lambda m: m.update(n_frames=2.5))),
    Case("capture.json: fps Infinity", meta_case(lambda m: m.update(fps=float("inf")))),
    Case("capture.json: labels a string", meta_case(lambda m: m.update(labels="w" * 8))),
    Case("capture.json: cameras a string", meta_case(lambda m: m.update(cameras="cam0"))),
    Case("capture.json: volume 'big'", meta_case(lambda m: m.update(volume="big"))),
    Case("capture.json: volume inverted", meta_case(
        lambda m: m.update(volume=[[1, 1, 2], [-1, -1, 0]]))),
    Case("capture.json: a list", meta_case(raw="[1, 2, 3]")),
    Case("capture.json: not UTF-8", meta_case(raw=b"\xff\xfe\x00garbage")),
    Case("capture.json: more frames than files", _more_frames),
    Case("frames: one PNG missing", _missing_frame),
    Case("volume no camera sees", case_volume_unseen),
    Case("--tolerance 4 with 4 cameras", case_tolerance),
    Case("--voxel 0.0002 (huge grid)", case_tiny_voxel),
    Case("subject outside every view: reconstruct", case_empty_hulls),
    Case("subject outside every view: track", case_track_no_evidence),
    Case("subject outside every view: evaluate", case_evaluate_no_evidence),
    Case("shape-context bank, its camera missing", case_sc_camera_missing),
    Case("manifest: models a string", _manifest_case(lambda m: m.update(models="abc"))),
    Case("manifest: actions a string", _manifest_case(lambda m: m.update(actions="walk"))),
    Case("manifest: settings a list", _manifest_case(lambda m: m.update(settings=[1]))),
    Case("manifest: model name a number",
         _manifest_case(lambda m: m["models"][0].update(name=5))),
    Case("manifest: normalizer null", _manifest_case(lambda m: m.update(normalizer=None))),
    Case("stale cache: K zeroed after a run", case_stale_k),
    Case("stale cache: --skip-bad-frames then restore", case_skip_then_restore),
    Case("ASF: negative bone length", _asf_case(("length 2.63917", "length -2.63917"))),
    Case("BVH: garbage", _bvh_case("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")),
    Case("BVH: empty", _bvh_case("")),
    Case("train --out over an existing bank", case_train_over_bank),
    Case("synth --out over an existing capture", case_synth_over_capture),
    Case("two trains on one bank at once", case_concurrent_train),
    Case("SIGKILL reconstruct, rerun", case_kill_reconstruct),
    Case("SIGKILL train, rerun", case_kill_train),
    Case("full disk: reconstruct", case_full_disk),
    Case("read-only capture: reconstruct", case_read_only),
]

FIX: Fixture


def main() -> int:
    global FIX
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="work folder (a temp one)")
    ap.add_argument("--only", default=None, help="comma-separated substrings of case names")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="hulltrack-probe-"))
    work.mkdir(parents=True, exist_ok=True)
    FIX = Fixture(work)
    FIX.setup()
    cases = CASES
    if args.only:
        keys = args.only.split(",")
        cases = [c for c in CASES if any(k in c.name for k in keys)]
    results = {}
    for k, case in enumerate(cases):
        d = work / f"case{k:02d}"
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir()
        t0 = time.time()
        try:
            o = case.body(d)
        except subprocess.TimeoutExpired:
            o = Outcome("traceback", "timed out (hang)")
        results[case.name] = o
        print(f"{o.kind:>9}  {case.name:<45} {time.time() - t0:5.1f}s  {o.detail}", flush=True)
    counts = Counter(o.kind for o in results.values())
    print(json.dumps({"cases": len(results), **{k: counts.get(k, 0) for k in
                      ("clear", "traceback", "silent", "partial", "skipped")},
                      "outcomes": {n: [o.kind, o.detail] for n, o in results.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
