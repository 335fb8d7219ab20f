"""BVH reading: synthetic files with known answers, every real BVH, defects and bad input."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hulltrack.motion.bvh import read_bvh
from hulltrack.motion.mocap import MocapDefectWarning, load_mocap
from hulltrack.motion.retarget import CMU_UNIT, source_forward_kinematics

CHAIN = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {root_rot}
  JOINT Knee
  {{
    OFFSET 0 -{thigh} 0
    CHANNELS {n_knee} {knee_ch}
    End Site
    {{
      OFFSET 0 0 {foot}
    }}
  }}
}}
MOTION
Frames: {n}
Frame Time: {dt}
{rows}
"""


def chain_bvh(path: Path, rows: list[list[float]], root_rot="Zrotation Xrotation Yrotation",
              knee_ch="Zrotation Xrotation Yrotation", n_knee=3, thigh=40.0, foot=10.0,
              n=None, dt=1 / 30) -> Path:
    text = CHAIN.format(root_rot=root_rot, knee_ch=knee_ch, n_knee=n_knee, thigh=thigh, foot=foot,
                        n=len(rows) if n is None else n, dt=dt,
                        rows="\n".join(" ".join(f"{v:g}" for v in r) for r in rows))
    path.write_text(text)
    return path


def test_synthetic_chain_known_positions(tmp_path):
    """Units, Y-up to z-up, root translation and an intrinsic Z X Y rotation, in closed form."""
    rows = [[10, 95, -3, 0, 0, 0, 0, 0, 0],
            [0, 90, 0, 90, 0, 0, 0, 30, 0]]
    m = read_bvh(chain_bvh(tmp_path / "c.bvh", rows), unit=0.01)
    assert (len(m), m.fps, m.skeleton.joints) == (2, 30.0, ("Hips", "Knee", "Knee_end"))
    pos, _ = source_forward_kinematics(m)
    # frame 0, no rotation: source (x, y, z) -> world (z, x, y), cm -> m
    np.testing.assert_allclose(pos[0, 0], [-0.03, 0.10, 0.95])
    np.testing.assert_allclose(pos[0, 1], [-0.03, 0.10, 0.55])
    np.testing.assert_allclose(pos[0, 2], [0.07, 0.10, 0.55])
    # frame 1: hips 90 deg about source z: the thigh (source -y) turns to source +x = world +y
    np.testing.assert_allclose(pos[1, 1], [0.0, 0.40, 0.90], atol=1e-12)
    # the knee's Xrotation of 30 deg acts inside the hips' frame: R = Rz(90) Rx(30)
    r = Rotation.from_euler("ZXY", [90, 0, 0], degrees=True) * \
        Rotation.from_euler("ZXY", [0, 30, 0], degrees=True)
    foot_src = r.apply([0, 0, 0.10])
    np.testing.assert_allclose(pos[1, 2] - pos[1, 1], [foot_src[2], foot_src[0], foot_src[1]],
                               atol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "ZYX", "YXZ", "ZXY"])
def test_any_channel_order_is_intrinsic_in_listed_order(tmp_path, order):
    angles = {"X": 20.0, "Y": -35.0, "Z": 50.0}
    ch = " ".join(f"{a}rotation" for a in order)
    rows = [[0, 0, 0, 0, 0, 0] + [angles[a] for a in order]]
    m = read_bvh(chain_bvh(tmp_path / "o.bvh", rows, knee_ch=ch, root_rot=ch), unit=1.0)
    expect = Rotation.from_euler(order, [angles[a] for a in order], degrees=True)
    got = m.rotations("Knee")[0]
    assert (got.inv() * expect).magnitude() < 1e-12


def test_position_channels_replace_the_offset(tmp_path):
    """Bandai Namco writes the bone offset into a joint's position channels."""
    text = CHAIN.replace("CHANNELS {n_knee} {knee_ch}",
                         "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
    path = tmp_path / "p.bvh"
    path.write_text(text.format(root_rot="Zrotation Xrotation Yrotation", thigh=40, foot=10, n=1,
                                dt=1 / 30, rows="0 0 0 0 0 0 5 -20 0 0 0 0"))
    m = read_bvh(path, unit=0.01)
    pos, _ = source_forward_kinematics(m)
    np.testing.assert_allclose(pos[0, 1], [0.0, 0.05, -0.20])


def _bad(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_wrong_channel_count_in_hierarchy(tmp_path):
    path = chain_bvh(tmp_path / "ch.bvh", [[0] * 9], n_knee=4)
    with pytest.raises(ValueError, match=r"ch\.bvh: line 9: CHANNELS says 4 but lists 3"):
        read_bvh(path, unit=1.0)


def test_motion_row_with_wrong_number_of_values(tmp_path):
    path = chain_bvh(tmp_path / "row.bvh", [[0] * 9, [0] * 8, [0] * 9])
    with pytest.raises(ValueError, match=r"row\.bvh: line 20 \(frame 1\): 8 values.* 9 channels"):
        read_bvh(path, unit=1.0)


def test_truncated_motion_block(tmp_path):
    path = chain_bvh(tmp_path / "trunc.bvh", [[0] * 9] * 3, n=5)
    with pytest.raises(ValueError, match=r"trunc\.bvh: MOTION block truncated: Frames: 5 but "
                                         r"only 3 rows"):
        read_bvh(path, unit=1.0)


def test_nan_value(tmp_path):
    path = chain_bvh(tmp_path / "nan.bvh", [[0] * 9, [0] * 9, [0, 0, 0, 0, np.nan, 0, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"nan\.bvh: line 21 \(frame 2\): NaN"):
        read_bvh(path, unit=1.0)


def test_broken_hierarchy(tmp_path):
    text = chain_bvh(tmp_path / "x.bvh", [[0] * 9]).read_text()
    path = _bad(tmp_path, "brace.bvh", text.replace("    End Site\n    {", "    End Site\n"))
    with pytest.raises(ValueError, match=r"brace\.bvh"):
        read_bvh(path, unit=1.0)
    path = _bad(tmp_path, "nomotion.bvh", text.split("MOTION")[0])
    with pytest.raises(ValueError, match=r"nomotion\.bvh: no MOTION"):
        read_bvh(path, unit=1.0)


def test_unknown_naming_names_file_and_missing_joints(tmp_path, shared_data):
    text = (shared_data / "mocap/cmu/002/02_01.bvh").read_text()
    path = _bad(tmp_path, "renamed.bvh", re.sub(r"\bLeftFoot\b", "LeftAnkleBone", text))
    with pytest.raises(ValueError, match=r"renamed\.bvh: unknown skeleton naming.*"
                                         r"cmu_motionbuilder.*LeftFoot"):
        read_bvh(path)
    with pytest.raises(ValueError, match=r"renamed\.bvh: unknown skeleton naming"):
        load_mocap(path)
    m = read_bvh(path, unit=CMU_UNIT)  # an explicit unit reads it; only the mapping fails
    assert "LeftAnkleBone" in m.skeleton.joints


# ----------------------------------------------------------------------------- real files


def readme_table(shared_data: Path) -> dict[str, tuple[int, float, int, int]]:
    """file -> (frames, fps, joints, channels) from the data README's BVH tables."""
    out = {}
    for line in (shared_data / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        jcs = [c for c in cells if re.fullmatch(r"\d+ \(\d+\)", c)]
        if cells[0].startswith("mocap/") and cells[0].endswith(".bvh") and jcs:
            jc = jcs[0]  # the frame-count tables (section 3 has other columns)
            joints, chans = map(int, re.findall(r"\d+", jc))
            k = cells.index(jc)
            out[cells[0]] = (int(cells[k - 2]), float(cells[k - 1]), joints, chans)
    return out


def test_every_real_bvh_matches_the_readme(shared_data):
    table = readme_table(shared_data)
    assert len(table) == 64
    for rel, (frames, fps, joints, chans) in table.items():
        m = read_bvh(shared_data / rel)
        sk = m.skeleton
        with_channels = sum(1 for c in sk.channels if c)
        assert (len(m), m.fps, with_channels, sk.n_columns) == (frames, fps, joints, chans), rel


@pytest.fixture(scope="module")
def bvh_02_01(shared_data):
    return read_bvh(shared_data / "mocap/cmu/002/02_01.bvh")


@pytest.fixture(scope="module")
def bvh_bandai(shared_data):
    return read_bvh(shared_data / "mocap/bandai_namco/dataset-2/dataset-2_walk_normal_001.bvh")


@pytest.mark.parametrize("which", ["bvh_02_01", "bvh_bandai"])
def test_source_bone_lengths_constant_over_time(request, which):
    m = request.getfixturevalue(which)
    pos, _ = source_forward_kinematics(m.select(np.arange(1, len(m))))
    sk = m.skeleton
    for j, p in enumerate(sk.parents):
        if p >= 0 and not any(c.endswith("position") for c in sk.channels[j]):
            d = np.linalg.norm(pos[:, j] - pos[:, p], axis=-1)
            np.testing.assert_allclose(d, np.linalg.norm(sk.offsets[j]), atol=1e-9,
                                       err_msg=sk.joints[j])


def test_units_and_up_axis(bvh_02_01, bvh_bandai):
    """CMU units are 1/0.45 inch, Bandai cm; both stand on z = 0 with the head on top."""
    for m, head, feet in ((bvh_02_01, "Head", ("LeftFoot", "RightFoot")),
                          (bvh_bandai, "Head", ("Foot_L", "Foot_R"))):
        pos, _ = source_forward_kinematics(m.select(np.arange(1, len(m))))
        sk = m.skeleton
        ankles = pos[:, [sk.index(f) for f in feet], 2]
        assert np.all(pos[:, sk.index(head), 2] > ankles.max(axis=1) + 1.0)
        assert 0.0 < ankles.min() < 0.15
    np.testing.assert_allclose(bvh_02_01.skeleton.offsets[bvh_02_01.skeleton.index("LeftLeg")],
                               np.array([2.59720, -7.13576, 0.0]) * 0.0254 / 0.45)


def test_tpose_frame_dropped_only_for_motion_viewer_files(shared_data, bvh_02_01):
    m = load_mocap(shared_data / "mocap/cmu/002/02_01.bvh", fps=None)
    assert len(m) == len(bvh_02_01) - 1
    m30 = load_mocap(shared_data / "mocap/cmu/002/02_01.bvh")
    assert len(m30) == (len(bvh_02_01) - 2) // 4 + 1  # 342 / 120 s at 30 fps
    # the T-pose has zero root rotation and was frame 0: the first kept frame is not it
    assert np.abs(bvh_02_01.values[0, 3:6]).max() == 0.0
    np.testing.assert_allclose(load_mocap(shared_data / "mocap/cmu/002/02_01.bvh", fps=None,
                                          drop_first_frame=False).poses[1], m.poses[0],
                               atol=1e-9)
    m131 = load_mocap(shared_data / "mocap/cmu/131/131_01.bvh", fps=None)
    assert len(m131) == 994


@pytest.mark.parametrize("rel, frames", [("mocap/cmu/007/07_12.bvh", "1"),
                                         ("mocap/cmu/009/09_10.bvh", "1, 2, 3, 4")])
def test_all_zero_frames_dropped_with_a_warning(shared_data, rel, frames):
    src = read_bvh(shared_data / rel)
    with pytest.warns(MocapDefectWarning, match=rf"{re.escape(rel)}: dropping all-zero frames "
                                                rf"{frames}$"):
        m = load_mocap(shared_data / rel, fps=None)
    # the zero frames follow the T-pose frame 0: the clip starts after them
    n_zero = len(frames.split(","))
    assert len(m) == len(src) - 1 - n_zero
    assert np.all(np.isfinite(m.poses)) and np.all(m.root[:, 2] > 0.5)


def test_clean_file_gives_no_warning(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mocap(shared_data / "mocap/cmu/009/09_01.bvh")
