"""cmu35WalkJog.mat: split into clips, decoded with 35.asf, checked against 35_01.amc."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from hulltrack.motion.asf_amc import read_amc, read_asf
from hulltrack.motion.cmu_mat import TEST_CLIPS, TRAIN_CLIPS, read_cmu35_walkjog
from hulltrack.motion.mocap import load_cmu35_walkjog, load_mocap

CMU = "mocap/cmu/035"


@pytest.fixture(scope="module")
def source_clips(shared_data):
    return read_cmu35_walkjog(shared_data / CMU / "cmu35WalkJog.mat")


@pytest.fixture(scope="module")
def clips(shared_data):
    return load_cmu35_walkjog(shared_data / CMU / "cmu35WalkJog.mat",
                              shared_data / CMU / "35.asf")


@pytest.fixture(scope="module")
def index(shared_data):
    with (shared_data / CMU / "cmu35WalkJog_index.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_clips_follow_the_index(source_clips, index):
    assert list(source_clips) == [r["clip"] for r in index] == [*TRAIN_CLIPS, *TEST_CLIPS]
    for row in index:
        assert len(source_clips[row["clip"]]) == int(row["frames_30fps"])
        assert source_clips[row["clip"]].fps == 30.0


def test_first_clip_is_35_01_every_4th_frame(shared_data, source_clips, clips):
    amc = read_amc(shared_data / CMU / "35_01.amc", read_asf(shared_data / CMU / "35.asf"))
    np.testing.assert_array_equal(source_clips["35_01"].values, amc.values[0::4])
    m_amc = load_mocap(shared_data / CMU / "35_01.amc")  # 120 fps, slerped down to 30
    m_mat = clips["35_01"]
    assert len(m_mat) == len(m_amc) == 90
    np.testing.assert_array_equal(m_mat.skeleton.offsets, m_amc.skeleton.offsets)
    np.testing.assert_allclose(m_mat.positions(), m_amc.positions(), atol=1e-9)
    np.testing.assert_allclose(m_mat.poses, m_amc.poses, atol=1e-9)


def test_clip_speeds_and_labels(clips, index):
    """Mean root speed per clip as in the index; walk 1.18-1.30 m/s, jog 3.1-3.6 m/s."""
    for row in index:
        m = clips[row["clip"]]
        speed = np.linalg.norm(np.diff(m.root[:, :2], axis=0), axis=1) * m.fps
        assert speed.mean() == pytest.approx(float(row["mean_speed_m_per_s"]), abs=0.011)
        action = "jog" if row["cmu_description"] == "run/jog" else "walk"
        assert m.labels == [action] * len(m)
        lo, hi = (3.0, 3.7) if action == "jog" else (1.0, 1.35)
        assert lo < speed.mean() < hi
    skel = clips["35_01"].skeleton
    assert all(m.skeleton is skel for m in clips.values())  # one subject, one skeleton


def test_load_mocap_on_the_mat(shared_data, clips):
    mat = shared_data / CMU / "cmu35WalkJog.mat"
    np.testing.assert_allclose(load_mocap(mat, clip="35_18").poses, clips["35_18"].poses)
    with pytest.raises(ValueError, match=r"cmu35WalkJog\.mat: a \.mat holds 33 clips.*35_01"):
        load_mocap(mat)


# ----------------------------------------------------------------------------- bad input


def _small_mat(tmp_path: Path, y, lbls, ytest, lblstest) -> tuple[Path, Path]:
    mat = tmp_path / "small.mat"
    scipy.io.savemat(mat, {"Y": y, "lbls": lbls, "Ytest": ytest, "lblstest": lblstest})
    idx = tmp_path / "idx.csv"
    idx.write_text("matrix,label_column,clip\nY,0,35_01\nY,1,35_02\nYtest,0,35_18\n")
    return mat, idx


def _one_hot(cols, n):
    out = np.zeros((len(cols), n), dtype=np.uint8)
    out[np.arange(len(cols)), cols] = 1
    return out


def test_small_mat_decodes(tmp_path, shared_data):
    y = np.zeros((5, 62))
    y[:, 1] = 17.0
    mat, idx = _small_mat(tmp_path, y, _one_hot([0, 0, 1, 1, 1], 2), y[:2], _one_hot([0, 0], 1))
    out = read_cmu35_walkjog(mat, shared_data / CMU / "35.asf", index_csv=idx)
    assert {k: len(v) for k, v in out.items()} == {"35_01": 2, "35_02": 3, "35_18": 2}


@pytest.mark.parametrize("case, message", [
    ("channels", r"small\.mat: Y is \(5, 61\); .*35\.asf has 62 channels"),
    ("two_hot", r"small\.mat: lbls row 3 is not one-hot"),
    ("gap", r"small\.mat: rows of clip 35_01 in Y are not contiguous"),
    ("nan", r"small\.mat: Y row 4 has NaN"),
])
def test_bad_mat(tmp_path, shared_data, case, message):
    y = np.zeros((5, 62))
    lbls = _one_hot([0, 0, 1, 1, 1], 2)
    if case == "channels":
        y = y[:, :61]
    elif case == "two_hot":
        lbls[3] = 1
    elif case == "gap":
        lbls = _one_hot([0, 1, 0, 1, 1], 2)
    elif case == "nan":
        y[4, 7] = np.nan
    mat, idx = _small_mat(tmp_path, y, lbls, np.zeros((2, y.shape[1])), _one_hot([0, 0], 1))
    with pytest.raises(ValueError, match=message):
        read_cmu35_walkjog(mat, shared_data / CMU / "35.asf", index_csv=idx)
