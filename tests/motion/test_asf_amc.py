"""ASF/AMC reading: Acclaim conventions in closed form, the CMU files, and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hulltrack.motion.asf_amc import channel_names, read_amc, read_amc_values, read_asf
from hulltrack.motion.mocap import load_mocap
from hulltrack.motion.retarget import source_forward_kinematics

UNIT = 0.0254 / 0.45

ASF = """# test skeleton
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name thigh
     direction 0 -1 0
     length 10
     axis 0 0 90 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name shin
     direction 0 -1 0
     length 8
     axis 0 0 0 XYZ
    dof rx
  end
:hierarchy
  begin
    root thigh
    thigh shin
  end
"""

AMC = """#!OML:ASF test.asf
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
thigh 0 0 0
shin 0
2
shin 45
root 0 0 0 0 90 0
thigh 30 0 0
"""


@pytest.fixture
def small(tmp_path) -> tuple[Path, Path]:
    asf, amc = tmp_path / "t.asf", tmp_path / "t_01.amc"
    asf.write_text(ASF)
    amc.write_text(AMC)
    return asf, amc


def world(v) -> np.ndarray:
    """Y-up ASF axes (x, y, z) to world (z, x, y)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[2], v[0], v[1]])


def test_acclaim_conventions_closed_form(small):
    asf, amc = small
    sk = read_asf(asf)
    assert sk.joints == ("root", "thigh", "shin", "shin_end") and sk.n_columns == 10
    m = read_amc(amc, sk)
    assert len(m) == 2 and list(m.frames) == [0, 1] and m.fps == 120.0
    pos, _ = source_forward_kinematics(m)
    root0 = np.array([1.0, 2.0, 3.0]) * UNIT
    np.testing.assert_allclose(pos[0, 0], world(root0))
    np.testing.assert_allclose(pos[0, 2], world(root0 + [0, -10 * UNIT, 0]))
    np.testing.assert_allclose(pos[0, 3], world(root0 + [0, -18 * UNIT, 0]))
    # frame 2: the thigh's rx acts about its axis C = Rz(90) applied to x, i.e. about +y,
    # so the thigh still points down; the shin's rx 45 then acts after root ry 90 and it
    L = Rotation.from_euler("y", 120, degrees=True) * Rotation.from_euler("x", 45, degrees=True)
    np.testing.assert_allclose(pos[1, 2], world([0, -10 * UNIT, 0]), atol=1e-12)
    np.testing.assert_allclose(pos[1, 3] - pos[1, 2], world(L.apply([0, -8 * UNIT, 0])),
                               atol=1e-12)


def test_extrinsic_xyz_order(tmp_path):
    """dof rx ry rz compose as M = Rz Ry Rx (x first), as CMU's viewer does."""
    asf = tmp_path / "o.asf"
    asf.write_text(ASF.replace("axis 0 0 90 XYZ", "axis 0 0 0 XYZ"))
    amc = tmp_path / "o.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nthigh 20 -35 50\nshin 0\n")
    m = read_amc(amc, read_asf(asf))
    expect = Rotation.from_euler("xyz", [20, -35, 50], degrees=True)
    assert (m.rotations("thigh")[0].inv() * expect).magnitude() < 1e-12


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, message", [
    (("thigh 30 0 0", "knee 30 0 0"),
     r"line 11 \(frame 2\): bone 'knee' is not a bone with dofs in .*t\.asf"),
    (("thigh 30 0 0", "thigh 30 0"), r"line 11 \(frame 2\): bone 'thigh' has 2 values, .* 3"),
    (("shin 45\n", ""), r"frame 2 \(line 8\): bones shin of .*t\.asf missing"),
    (("shin 45\n", "shin 45\nshin 45\n"), r"line 10 \(frame 2\): bone 'shin' twice"),
    (("thigh 30 0 0", "thigh 30 nan 0"), r"line 11 \(frame 2\): non-numeric, NaN"),
    (("thigh 30 0 0", "thigh 30 x 0"), r"line 11 \(frame 2\): non-numeric, NaN"),
    (("2\nshin", "1\nshin"), r"line 8: frame 1 after frame 1"),
])
def test_amc_not_matching_its_asf(small, tmp_path, edit, message):
    asf, _ = small
    bad = _write(tmp_path, "bad.amc", AMC.replace(*edit))
    with pytest.raises(ValueError, match=r"bad\.amc: " + message):
        read_amc(bad, read_asf(asf))


@pytest.mark.parametrize("edit, message", [
    (("dof rx\n", "dof rx l\n"), r"line 31: unsupported dof 'l'"),
    (("thigh shin", "thigh calf"), r"hierarchy names unknown bone 'calf'"),
    (("    thigh shin\n", ""), r"bones not reached from the root .*: shin"),
    (("     length 8\n", ""), r"line 25: bone without length"),
    (("     length 8\n", "     length -8\n"), r"line \d+: implausible bone length -8"),
])
def test_broken_asf(tmp_path, edit, message):
    bad = _write(tmp_path, "bad.asf", ASF.replace(*edit))
    with pytest.raises(ValueError, match=r"bad\.asf: " + message):
        read_asf(bad)


# ----------------------------------------------------------------------------- real files

README_CHANNELS = [("root", 6), ("lfemur", 3), ("ltibia", 1), ("lfoot", 2), ("ltoes", 1),
                   ("rfemur", 3), ("rtibia", 1), ("rfoot", 2), ("rtoes", 1), ("lowerback", 3),
                   ("upperback", 3), ("thorax", 3), ("lowerneck", 3), ("upperneck", 3),
                   ("head", 3), ("lclavicle", 2), ("lhumerus", 3), ("lradius", 1),
                   ("lwrist", 1), ("lhand", 2), ("lfingers", 1), ("lthumb", 2),
                   ("rclavicle", 2), ("rhumerus", 3), ("rradius", 1), ("rwrist", 1),
                   ("rhand", 2), ("rfingers", 1), ("rthumb", 2)]


@pytest.fixture(scope="module")
def asf35(shared_data):
    return read_asf(shared_data / "mocap/cmu/035/35.asf")


@pytest.fixture(scope="module")
def amc35(shared_data, asf35):
    return read_amc(shared_data / "mocap/cmu/035/35_01.amc", asf35)


def test_35_asf_layout(asf35):
    """30 bones + root, 62 channels in the order the data README gives."""
    bones = [j for j in asf35.joints if not j.endswith("_end")]
    assert len(bones) == 31 and asf35.n_columns == 62
    names = channel_names(asf35)
    got = []
    for n in names:
        bone = n.split(".")[0]
        if got and got[-1][0] == bone:
            got[-1] = (bone, got[-1][1] + 1)
        else:
            got.append((bone, 1))
    assert got == README_CHANNELS
    assert names[:6] == [f"root.{a}{k}" for k in ("position", "rotation") for a in "XYZ"]
    # bone length in metres: lfemur 7.41015 units, offset of ltibia (where lfemur ends)
    np.testing.assert_allclose(np.linalg.norm(asf35.offsets[asf35.index("ltibia")]),
                               7.41015 * UNIT)


def test_35_01_frames_and_values(shared_data, asf35, amc35):
    assert len(amc35) == 358 and amc35.fps == 120.0
    np.testing.assert_allclose(amc35.values[0, :6],
                               [4.40047, 17.8934, -21.0986, -0.943965, -8.37963, -7.42612])
    col = channel_names(asf35).index("lthumb.Xrotation")
    assert amc35.values[0, col] == 1.91219  # "lthumb 1.91219 59.6009" of frame 1


def test_35_01_bone_lengths_constant_and_z_up(asf35, amc35):
    pos, _ = source_forward_kinematics(amc35)
    for j, p in enumerate(asf35.parents):
        if p >= 0:
            np.testing.assert_allclose(np.linalg.norm(pos[:, j] - pos[:, p], axis=-1),
                                       np.linalg.norm(asf35.offsets[j]), atol=1e-9)
    head = pos[:, asf35.index("head_end"), 2]
    feet = pos[:, [asf35.index("lfoot"), asf35.index("rfoot")], 2]
    assert np.all(head > feet.max(axis=1) + 1.2)
    assert 0.0 < feet.min() < 0.15


def test_13_30_with_35_asf_stand_in(shared_data, asf35):
    path = shared_data / "mocap/cmu/013/13_30.amc"
    values, frames = read_amc_values(path, asf35)
    assert values.shape == (2465, 62) and frames[0] == 0 and frames[-1] == 2464
    with pytest.raises(ValueError, match=r"13_30\.amc: no ASF skeleton given and no 13\.asf"):
        load_mocap(path)
    m = load_mocap(path, asf=shared_data / "mocap/cmu/035/35.asf")
    assert len(m) == (2465 - 1) // 4 + 1 and m.skeleton.name == "cmu_35"
    # labelled segments (data README 2b, AMC frames 1-based, +-12): at 30 fps, row = (f-1)/4
    for amc_frame, action in ((100, "jumpjack"), (500, "twist"), (1100, "kneeraise"),
                              (1700, "squat"), (2200, "jog")):
        assert m.labels[(amc_frame - 1) // 4] == action
    pos = m.positions()
    assert np.all(pos[:, 10, 2] > pos[:, [3, 6], 2].max(axis=1) + 0.5)  # squats included
