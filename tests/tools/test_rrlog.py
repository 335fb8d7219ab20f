"""The rerun recordings, read back: what a user opening the .rrd will find."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.motion.procedural import procedural_motion
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import rrlog
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.recordings import log_capture
from hulltrack.tools.studio.synth import synthesize_capture


@pytest.fixture(scope="module")
def tiny_capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("cap") / "walk"
    motion = procedural_motion("walk", 3, fps=30.0, seed=0)
    synthesize_capture(motion, out, cameras=ring_rig(8, size=(160, 120)), size=(160, 120),
                       progress=False)
    return Capture.open(out)


def test_capture_recording_has_one_pinhole_per_camera_and_one_image_per_camera_per_frame(
        tiny_capture, tmp_path):
    rrd = tmp_path / "cap.rrd"
    with rrlog.options(images_every=1):
        log_capture(tiny_capture, rrd, progress=False)
    summary = rrlog.summarize_rrd(rrd)
    names = tiny_capture.camera_names
    assert len(names) == 8
    pinholes = {e for e, s in summary.items() if s.get("Pinhole")}
    assert pinholes == {f"/world/cameras/{n}" for n in names}
    for n in names:
        assert summary[f"/world/cameras/{n}"]["Pinhole"] == 1
        assert summary[f"/world/cameras/{n}"]["static"] >= 1
        img = summary[f"/world/cameras/{n}/image"]
        assert img.get("EncodedImage", 0) + img.get("Image", 0) == tiny_capture.n_frames
        assert summary[f"/world/cameras/{n}/silhouette"]["SegmentationImage"] == tiny_capture.n_frames
    assert summary["/world/skeleton/truth"]["Points3D"] == tiny_capture.n_frames


def test_recording_is_written_atomically_and_not_left_behind_on_error(tmp_path):
    rrd = tmp_path / "x.rrd"
    with pytest.raises(RuntimeError), rrlog.recording(rrd) as rec:
        rrlog.log_scalar(rec, "metrics/x", 1.0)
        raise RuntimeError("boom")
    assert not rrd.exists()
    assert list(tmp_path.iterdir()) == []


def test_descriptor_images_and_scalars_round_trip(tmp_path):
    rrd = tmp_path / "d.rrd"
    with rrlog.recording(rrd) as rec:
        for i in range(4):
            rrlog.set_frame(rec, i, 30.0)
            rrlog.log_volume_descriptor(rec, np.arange(1152, dtype=float))
            rrlog.log_scalar(rec, "metrics/voxels", i)
    s = rrlog.summarize_rrd(rrd)
    assert s["/features/volume/counts"]["Tensor"] == 4
    assert s["/features/volume/distances"]["Tensor"] == 4
    assert s["/metrics/voxels"]["Scalars"] == 4


def test_height_colors_span_the_ramp():
    c = rrlog.height_colors(np.array([0.0, 1.0, 2.0]))
    assert c.dtype == np.uint8 and c.shape == (3, 3)
    assert (c[0] != c[-1]).all()
    np.testing.assert_array_equal(c[0], [40, 60, 200])


def test_images_every_nth_frame_and_none(tiny_capture, tmp_path):
    for every, expect in ((2, 2), (0, 0)):  # 3 frames: 0 and 2, or none
        rrd = tmp_path / f"cap{every}.rrd"
        with rrlog.options(images_every=every):
            log_capture(tiny_capture, rrd, progress=False)
        s = rrlog.summarize_rrd(rrd)
        name = tiny_capture.camera_names[0]
        assert s.get(f"/world/cameras/{name}/image", {}).get("EncodedImage", 0) == expect
        assert s["/world/skeleton/truth"]["Points3D"] == tiny_capture.n_frames
    assert rrlog.current_options() == rrlog.RecordingOptions()  # restored after the block


def test_recording_options_from_the_command_line():
    from hulltrack.tools.cli import build_parser

    parser = build_parser()

    def parse(*flags: str):
        return parser.parse_args(["reconstruct", "cap", *flags])

    assert rrlog.options_from_args(parse()) == rrlog.RecordingOptions()
    o = rrlog.options_from_args(parse("--rrd-images", "1", "--connect"))
    assert (o.images_every, o.live, o.url) == (1, "connect", rrlog.DEFAULT_GRPC)
    o = rrlog.options_from_args(parse("--connect", "rerun+http://h:1/proxy"))
    assert o.url == "rerun+http://h:1/proxy"
    assert rrlog.options_from_args(parse("--spawn")).live == "spawn"
    with pytest.raises(SystemExit):
        parse("--serve", "--spawn")  # one live viewer at a time
    with pytest.raises(SystemExit):
        parse("--rrd-images", "-1")  # refused by the parser, before any work
    with pytest.raises(ValueError, match="rrd-images"):
        rrlog.RecordingOptions(images_every=-1)


def test_live_connect_streams_and_still_writes_the_file(tmp_path):
    import socket

    import rerun as rr

    with socket.socket() as sock:  # a free port for a gRPC server standing in for a viewer
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    viewer = rr.RecordingStream("viewer")
    url = viewer.serve_grpc(grpc_port=port)
    rrd = tmp_path / "live.rrd"
    try:
        with rrlog.options(live="connect", url=url), rrlog.recording(rrd) as rec:
            rrlog.set_frame(rec, 0, 30.0)
            rrlog.log_scalar(rec, "metrics/x", 1.0)
    finally:
        viewer.disconnect()
    assert rrlog.summarize_rrd(rrd)["/metrics/x"]["Scalars"] == 1
