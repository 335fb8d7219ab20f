"""The pictures of issue 14: the demo's errors-and-selection figure and a track's still frame."""

from __future__ import annotations

import cv2
import numpy as np

from hulltrack.recon.camera import ring_rig
from hulltrack.tools.pictures import label_runs, plot_errors_and_selection, plot_still_frame


def _png(path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_label_runs_split_at_every_change():
    assert label_runs(["a", "a", "b", "a"]) == [(0, 2, "a"), (2, 3, "b"), (3, 4, "a")]
    assert label_runs([]) == []


def test_errors_and_selection_figure_is_written(tmp_path):
    labels = ["walk"] * 20 + ["jog"] * 20
    curves = {"M3": np.linspace(0, 50, 40), "M5": np.full(40, 20.0)}
    selected = {"M3": labels, "M5": ["walk"] * 25 + ["jog"] * 15}
    path = plot_errors_and_selection(curves, labels, selected, [(20, 30)], tmp_path / "f.png",
                                     title="t")
    img = _png(path)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert not list(tmp_path.glob(".*"))  # written atomically, no temp file left


def test_still_frame_draws_the_skeleton_where_the_camera_sees_it(tmp_path):
    cam = ring_rig(4, size=(160, 120))[0]
    image = np.full((120, 160, 3), 40, np.uint8)
    # a vertical line of joints on the volume's axis, 0.2 .. 1.8 m high
    joints = np.c_[np.zeros(17), np.zeros(17), np.linspace(0.2, 1.8, 17)]
    path = plot_still_frame(image, cam, np.zeros((0, 3)), {"estimate": joints}, tmp_path / "s.png")
    out = _png(path)
    assert out.shape == image.shape
    uv = np.round(cam.project(joints)[0]).astype(int)
    u, v = uv[8]  # a middle joint: drawn in the estimate's red
    assert out[v, u, 0] > 150 and out[v, u, 1] < 120
    assert np.abs(out[2, 2].astype(int) - 40).max() <= 3  # a corner far from it: the image
