"""A capture's frames stored as video (``synth --frames-as``, issue 14): read back like PNG."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.tools.cli import build_parser, main
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.studio.synth import FRAME_STORAGE


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    for storage in FRAME_STORAGE:
        assert main(["synth", "--motion", "walk", "--frames-per-action", "6", "--cameras", "2",
                     "--size", "96x72", "--out", str(root / storage),
                     "--frames-as", storage]) == 0
    return {s: Capture.open(root / s) for s in FRAME_STORAGE}


def test_the_command_line_offers_every_storage():
    synth = build_parser()._subparsers._group_actions[0].choices["synth"]
    action = next(a for a in synth._actions if "--frames-as" in a.option_strings)
    assert tuple(action.choices) == tuple(FRAME_STORAGE)


def test_video_captures_hold_one_file_per_camera_and_read_back(captures):
    png = captures["png"]
    for storage, suffix in FRAME_STORAGE.items():
        cap = captures[storage]
        assert cap.n_frames == png.n_frames == 6
        for name in cap.camera_names:
            files = cap.frame_files(name)
            assert (len(files) == 6) if suffix is None else \
                (len(files) == 1 and files[0].suffix == suffix)
        for i in (0, 5, 2):  # a jump back: the reader seeks
            a = cap.image(i, cap.camera_names[1]).astype(int)
            b = png.image(i, png.camera_names[1]).astype(int)
            if storage == "video":  # lossy: close, not equal
                assert np.abs(a - b).mean() < 8
            else:
                np.testing.assert_array_equal(a, b)
