"""Real images: the Middlebury dinoSparseRing and templeSparseRing (shared data, README 5a).

Silhouettes follow the datasets' README recipe (threshold, dilate 10 px, erode 7 px). The
threshold is 0.19 for the dino (the recipe's); the temple stands before a dark cloth whose
brightest quarter reaches ~0.2, so it takes 0.25.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hulltrack.recon.hull import Carver, Grid, voxel_pixels, voxel_points
from hulltrack.tools.io.calibration import CalibrationError, load_middlebury

# name: folder, prefix, README's tight bounding box, threshold, voxel (m)
DATASETS = {
    "dino": (
        "dinoSparseRing",
        "dinoSR",
        (-0.061897, -0.018874, -0.057845),
        (0.010897, 0.068227, 0.015495),
        0.19,
        0.001,
    ),
    "temple": (
        "templeSparseRing",
        "templeSR",
        (-0.073568, 0.021728, -0.012445),
        (0.028855, 0.181892, 0.062736),
        0.25,
        0.0015,
    ),
}
FOCAL = {"dino": (3310.4, 3325.5), "temple": (1520.4, 1525.9)}  # K of the par files


def _root(shared_data, name):
    return shared_data / "multiview" / "middlebury" / DATASETS[name][0]


def _cameras(shared_data, name):
    prefix = DATASETS[name][1]
    return load_middlebury(_root(shared_data, name) / f"{prefix}_par.txt")


def _corners(name):
    lo, hi = DATASETS[name][2], DATASETS[name][3]
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def _silhouette(path, threshold):
    gray = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2GRAY)
    m = (gray > threshold * 255).astype(np.uint8)
    m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (21, 21)))
    m = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15)))
    return m.astype(bool)


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_calibrations_load(shared_data, name):
    cams = _cameras(shared_data, name)
    assert len(cams) == 16
    prefix = DATASETS[name][1]
    assert [c.name for c in cams] == [f"{prefix}{i:04d}" for i in range(1, 17)]
    for c in cams:
        assert c.size == (640, 480)  # read from the first image
        np.testing.assert_allclose(c.K[[0, 1], [0, 1]], FOCAL[name])
        assert not c.dist.any()
        # the object's centre is about 0.5-0.7 m in front of every camera
        _, depth = c.project(_corners(name).mean(0, keepdims=True))
        assert 0.4 < depth[0] < 0.8


def test_temple_bounding_box_projects_inside_every_image(shared_data):
    for c in _cameras(shared_data, "temple"):
        uv, depth = c.project(_corners("temple"))
        assert np.all(depth > 0)
        assert np.all((uv >= 0) & (uv <= (c.width - 1, c.height - 1))), c.name


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_silhouettes_lie_inside_projected_bounding_box(shared_data, name):
    # The dino's box pokes out of the top of most images (its README: "the object is partially
    # outside the field of view in some images"), so the check that holds for both is the other
    # way round: what is segmented in each image lies inside the projection of the 3D box.
    thr = DATASETS[name][4]
    for c in _cameras(shared_data, name):
        uv, _ = c.project(_corners(name))
        centre, _ = c.project(_corners(name).mean(0, keepdims=True))
        assert 0 <= centre[0, 0] < c.width and 0 <= centre[0, 1] < c.height
        poly = np.zeros((c.height, c.width), np.uint8)
        cv2.fillConvexPoly(poly, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
        poly = cv2.dilate(poly, np.ones((9, 9), np.uint8)).astype(bool)  # the recipe's +3 px
        m = _silhouette(_root(shared_data, name) / f"{c.name}.png", thr)
        assert np.count_nonzero(m & poly) >= 0.98 * m.sum(), c.name


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_hull_reprojection_covers_every_silhouette(shared_data, name):
    _, prefix, lo, hi, thr, voxel = DATASETS[name]
    root = _root(shared_data, name)
    cams = _cameras(shared_data, name)
    good = root / f"{prefix}_good_silhouette_images.txt"
    if good.exists():  # the dino lists the views with usable silhouettes
        names = {line.strip().removesuffix(".png") for line in good.read_text().split()}
        cams = [c for c in cams if c.name in names]
        assert len(cams) == 15
    masks = [_silhouette(root / f"{c.name}.png", thr) for c in cams]
    grid = Grid.around(np.asarray(lo) - 0.005, np.asarray(hi) + 0.005, voxel)
    occ = Carver(cams, grid).carve(masks)
    centres = grid.centers()
    in_box = np.count_nonzero(np.all((centres >= lo) & (centres <= hi), axis=1))
    assert 0.05 * in_box < occ.sum() < 0.8 * in_box  # neither empty nor the whole box
    pts = voxel_points(occ, grid)
    for c, m in zip(cams, masks):
        px, py, vis = voxel_pixels(c, pts)
        r = np.zeros(m.shape, np.uint8)
        r[py[vis], px[vis]] = 1
        # each voxel drawn as a square of its projected size at the nearest depth
        side = int(np.ceil(voxel * c.K[0, 0] / c.to_camera(pts)[:, 2].min()))
        r = cv2.dilate(r, np.ones((side, side), np.uint8)).astype(bool)
        covered = np.count_nonzero(r & m) / m.sum()
        spill = np.count_nonzero(r & ~m) / m.sum()
        assert covered >= 0.95, (c.name, covered)
        assert spill <= 0.08, (c.name, spill)


def test_par_file_errors(tmp_path, shared_data):
    src = (_root(shared_data, "dino") / "dinoSR_par.txt").read_text().splitlines()
    bad = tmp_path / "bad_par.txt"
    bad.write_text("\n".join([src[0], src[1], " ".join(src[2].split()[:-1]), *src[3:]]))
    with pytest.raises(CalibrationError, match=r"bad_par\.txt, line 3: 21 fields"):
        load_middlebury(bad, image_size=(640, 480))
    short = tmp_path / "short_par.txt"
    short.write_text("\n".join(src[:5]))
    with pytest.raises(CalibrationError, match="header says 16 images, found 4"):
        load_middlebury(short, image_size=(640, 480))
    alone = tmp_path / "noimages_par.txt"  # a par file without its images beside it
    alone.write_text("\n".join(src))
    with pytest.raises(CalibrationError, match="pass image_size"):
        load_middlebury(alone)
    assert len(load_middlebury(alone, image_size=(640, 480))) == 16
