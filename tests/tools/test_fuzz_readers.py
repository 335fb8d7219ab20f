"""Property-based fuzzing of the readers of user files (issue 13): BVH, ASF/AMC,
calibration.json and capture.json.

Whatever the bytes, a reader returns or raises a ``ValueError`` whose message names the file;
never another exception type (a TypeError, OverflowError, IndexError or a decode error
without a file name was a traceback at the command line). Inputs are valid files mutated by
hypothesis (lines dropped, duplicated or truncated, tokens replaced by numbers, words and
garbage) and, for the JSON files, values of every JSON type put at every key. The profile in
tests/conftest.py bounds this to a few seconds; ``HULLTRACK_FUZZ=long`` runs thousands.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from hulltrack.motion.asf_amc import read_amc, read_asf
from hulltrack.motion.bvh import read_bvh
from hulltrack.recon.camera import ring_rig
from hulltrack.tools.io.calibration import load_calibration, save_calibration
from hulltrack.tools.io.capture import check_meta
from tests.motion.test_asf_amc import AMC, ASF
from tests.motion.test_bvh import CHAIN

BVH = CHAIN.format(root_rot="Zrotation Xrotation Yrotation", knee_ch="Zrotation Xrotation "
                   "Yrotation", n_knee=3, thigh=40.0, foot=10.0, n=2, dt=1 / 30,
                   rows="10 95 -3 0 0 0 0 0 0\n0 90 0 90 0 0 0 30 0")

TOKENS = st.one_of(
    st.sampled_from(["", "0", "-1", "1e308", "-1e309", "nan", "inf", "{", "}", "ROOT", "JOINT",
                     "End", "CHANNELS", "OFFSET", "MOTION", "Frames:", "begin", "end", "length",
                     "dof", "rx", ":bonedata", ":hierarchy", "\x00", "é", "99999999999999999"]),
    st.integers(-10**12, 10**12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=8),
)


@st.composite
def mutated(draw, text: str) -> str:
    """``text`` with a few line- and token-level edits."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        k = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "dup", "cut", "token", "insert"]))
        if op == "drop":
            del lines[k]
        elif op == "dup":
            lines.insert(k, lines[k])
        elif op == "cut":
            lines[k] = lines[k][: draw(st.integers(0, max(len(lines[k]) - 1, 0)))]
        elif op == "token":
            toks = lines[k].split() or [""]
            toks[draw(st.integers(0, len(toks) - 1))] = draw(TOKENS)
            lines[k] = " ".join(toks)
        else:
            lines.insert(k, " ".join(draw(st.lists(TOKENS, max_size=4))))
    if draw(st.booleans()):
        lines = lines[: draw(st.integers(0, len(lines)))]
    return "\n".join(lines) + "\n"


def _named(exc: BaseException, path: Path) -> bool:
    return isinstance(exc, ValueError) and path.name in str(exc)


def _check(read, path: Path) -> None:
    try:
        read(path)
    except ValueError as exc:
        assert _named(exc, path), f"{type(exc).__name__} without the file name: {exc}"


@given(mutated(BVH))
def test_bvh_reader(text):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "f.bvh"
        path.write_text(text, errors="surrogatepass")
        _check(lambda p: read_bvh(p, unit=0.01), path)


@given(mutated(ASF), mutated(AMC))
def test_asf_amc_readers(asf_text, amc_text):
    with tempfile.TemporaryDirectory() as d:
        asf, amc = Path(d) / "t.asf", Path(d) / "t_01.amc"
        asf.write_text(asf_text, errors="surrogatepass")
        amc.write_text(amc_text, errors="surrogatepass")
        try:
            skeleton = read_asf(asf)
        except ValueError as exc:
            assert _named(exc, asf), f"{type(exc).__name__}: {exc}"
            return
        # bone lengths that pass are plausible (issue 13: a negative one was accepted)
        assert all(math.isfinite(v) for v in map(float, _lengths(skeleton)))
        _check(lambda p: read_amc(p, skeleton), amc)


def _lengths(skeleton):
    import numpy as np

    return np.linalg.norm(np.asarray(skeleton.offsets, dtype=float), axis=-1).ravel()


JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
              st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6)),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=8)


def _paths(doc, prefix=()):
    """Every key path of a JSON document."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


def _replace(doc, path, value):
    if not path:
        return value
    doc = json.loads(json.dumps(doc))
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _calibration_doc() -> dict:
    with tempfile.TemporaryDirectory() as d:
        p = save_calibration(ring_rig(2, size=(64, 48)), Path(d) / "calibration.json")
        return json.loads(p.read_text())


CALIBRATION = _calibration_doc()
CAL_PATHS = list(_paths(CALIBRATION))


@given(st.sampled_from(CAL_PATHS), JSON_VALUES)
def test_calibration_reader(path, value):
    doc = _replace(CALIBRATION, path, value)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "calibration.json"
        p.write_text(json.dumps(doc))  # NaN and Infinity as Python's json writes them
        try:
            cams = load_calibration(p)
        except ValueError as exc:
            assert _named(exc, p), f"{type(exc).__name__}: {exc}"
            return
        for c in cams:  # what loads is a valid pinhole camera
            assert c.K[0, 0] > 0 and c.K[1, 1] > 0 and c.K[2, 2] == 1.0
            assert c.width > 0 and c.height > 0
            assert all(math.isfinite(v) for v in [*c.dist, *c.t])


@given(mutated(json.dumps(CALIBRATION, indent=1)))
def test_calibration_reader_on_mangled_text(text):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "calibration.json"
        p.write_text(text, errors="surrogatepass")
        _check(load_calibration, p)


META = {"format_version": 1, "fps": 30.0, "n_frames": 3, "cameras": ["cam0", "cam1"],
        "subject": "s", "labels": ["walk", "walk", "jog"], "frames": "png",
        "volume": [[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]]}
META_PATHS = list(_paths(META))


@given(st.sampled_from(META_PATHS), JSON_VALUES)
def test_capture_json_schema(path, value):
    """check_meta accepts only what Capture.open can use: types, shapes, a real box."""
    doc = _replace(META, path, value)
    where = Path("/cap/capture.json")
    try:
        check_meta(doc, where)
    except ValueError as exc:
        assert str(where) in str(exc)
        return
    assert isinstance(doc["n_frames"], int) and doc["n_frames"] >= 0
    assert math.isfinite(doc["fps"]) and doc["fps"] > 0
    assert all(isinstance(c, str) for c in doc["cameras"])
    labels = doc.get("labels")
    assert labels is None or (isinstance(labels, list) and len(labels) == doc["n_frames"])
    lo, hi = doc["volume"]
    assert all(a < b for a, b in zip(lo, hi))
