"""The command line as a user and a script meet it (issues 13 and 14): help for every option,
--version, -q runs whose stderr is empty and whose stdout holds only the results, the one
error boundary (input error: one line, exit 2; bug: traceback, exit 1; Ctrl-C: 130), and
--config with its precedence and its errors.

The capture and bank are tiny (8 frames of 80x60 in 4 views, 5 L-BFGS iterations), made
through the CLI itself with -q, as tests/tools/test_pipeline.py makes its studio.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
from importlib import metadata
from pathlib import Path

import pytest

from hulltrack.tools import commands, progress
from hulltrack.tools.cli import HOUSE, HelpFormatter, build_parser, main, subcommands
from hulltrack.tools.config_file import settable
from hulltrack.tools.io.capture import CaptureError

ONE_ERROR_LINE = re.compile(r"^hulltrack \w+: error: \S.*\n$")


@pytest.fixture(autouse=True)
def _bars_back_on():
    yield
    progress.set_enabled(True)  # -q switches them off for the process


def _run(capsys, argv: list[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def _usage_error(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two one-action captures, made with -q; returns (root, {name: (code, out, err)})."""
    root = tmp_path_factory.mktemp("tiny")
    runs = {}
    for name, motion, seed in (("walk", "walk", 0), ("jog", "jog", 1)):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["synth", "--motion", motion, "--frames-per-action", "8", "--size",
                         "80x60", "--cameras", "4", "--seed", str(seed), "--out",
                         str(root / name), "-q"])
        runs[name] = (code, out.getvalue(), err.getvalue())
    progress.set_enabled(True)
    return root, runs


# --------------------------------------------------------------------------- help
def _options():
    for name, p in subcommands(build_parser()).items():
        for a in p._actions:
            if not isinstance(a, argparse._HelpAction):
                yield name, a


def test_every_option_of_every_subcommand_has_help_and_shows_its_default():
    seen = 0
    for name, a in _options():
        assert a.help and a.help.strip(), f"{name} {a.option_strings or a.dest}: no help"
        shown = HelpFormatter("hulltrack")._get_help_string(a)
        has_default = not any(a.default is v for v in (None, False, argparse.SUPPRESS))
        if has_default and a.option_strings and not isinstance(a, argparse._CountAction):
            assert "%(default)" in shown, f"{name} {a.option_strings}: default not shown"
        seen += 1
    assert seen > 60  # the walk reached every subcommand's options


def test_help_of_every_subcommand_formats(capsys):
    for name in subcommands(build_parser()):
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        text = capsys.readouterr().out
        assert "--quiet" in text and "--config" in text and "--debug" in text


def test_version_comes_from_the_installed_distribution(capsys):
    want = f"hulltrack {metadata.version('hulltrack')}\n"
    for argv in (["--version"], ["track", "--version"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
        assert capsys.readouterr().out == want


# --------------------------------------------------------------------------- -q and stdout
def test_quiet_runs_print_only_their_results(tiny, tmp_path, capsys):
    root, runs = tiny
    for name, (code, out, err) in runs.items():
        assert code == 0
        assert err == ""
        assert out == f"{root / name}\n"  # synth's result: the capture it wrote
    bank = tmp_path / "bank"
    code, out, err = _run(capsys, ["train", "--action", f"walk={root / 'walk'}", "--action",
                                   f"jog={root / 'jog'}", "--out", str(bank), "--iters", "5",
                                   "-q"])
    assert (code, err, out) == (0, "", f"{bank}\n")
    code, out, err = _run(capsys, ["track", str(root / "walk"), "--bank", str(bank),
                                   "--particles", "30", "-q"])
    assert code == 0 and err == ""
    track_file = out.strip()
    assert out.count("\n") == 1 and track_file.endswith(".npz")
    code, out, err = _run(capsys, ["evaluate", track_file, "--json", "-q"])
    assert code == 0 and err == ""
    report = json.loads(out)  # exactly one JSON object, nothing else
    assert report["frames"] == 8
    # without -q the messages come in the one log format, on stderr only
    code, out, err = _run(capsys, ["evaluate", track_file, "--json"])
    assert json.loads(out) == report
    assert err and all(re.match(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d INFO hulltrack\.", line)
                       for line in err.splitlines())
    # and without --json the summary is the result
    code, out, err = _run(capsys, ["evaluate", track_file, "-q"])
    assert out.startswith("RMS joint error:") and err == ""


# --------------------------------------------------------------------------- the boundary
def test_a_missing_track_names_the_npz_not_its_sidecar(tmp_path, capsys):
    missing = tmp_path / "nothing.npz"
    code, out, err = _run(capsys, ["evaluate", str(missing)])
    assert code == 2 and out == ""
    assert ONE_ERROR_LINE.match(err) and f"{missing}: no such track file" in err


def test_arguments_are_refused_before_any_work(capsys):
    err = _usage_error(capsys, ["experiment", "--sets", "2,a"])
    assert len(err.splitlines()) == 1 and "--sets" in err and "'a'" in err
    err = _usage_error(capsys, ["track", "cap", "--bank", "b", "--seed", "-1"])
    assert len(err.splitlines()) == 1 and "--seed" in err and "-1" in err
    err = _usage_error(capsys, ["track", "cap", "--bank", "b", "--particles", "0"])
    assert len(err.splitlines()) == 1 and "--particles" in err
    err = _usage_error(capsys, ["reconstruct", "cap", "--voxel", "nan"])
    assert len(err.splitlines()) == 1 and "--voxel" in err


def _plant(monkeypatch, exc: BaseException) -> None:
    def body(args):
        raise exc
    monkeypatch.setitem(commands.COMMANDS, "evaluate", body)


@pytest.mark.parametrize("exc, names", [
    (CaptureError("caps/x/capture.json: 'n_frames' must be an integer"), "caps/x/capture.json"),
    (PermissionError(13, "Permission denied", "/ro/bank"), "/ro/bank: Permission denied"),
    (FileExistsError(17, "File exists", "/out/cap"), "/out/cap: File exists"),
    (OSError(28, "No space left on device", "/full/hulls.npz"), "/full/hulls.npz"),
    (json.JSONDecodeError("Expecting value", "x", 0), "JSONDecodeError"),
])
def test_expected_failures_are_one_line_and_exit_2(monkeypatch, capsys, exc, names):
    _plant(monkeypatch, exc)
    code, out, err = _run(capsys, ["evaluate", "t.npz"])
    assert code == 2 and out == ""
    assert ONE_ERROR_LINE.match(err) and names in err and "Traceback" not in err


def test_debug_shows_the_traceback_of_an_input_error(monkeypatch, capsys):
    _plant(monkeypatch, CaptureError("caps/x: no capture.json"))
    code, _, err = _run(capsys, ["evaluate", "t.npz", "--debug"])
    assert code == 2 and "Traceback" in err
    assert err.splitlines()[-1] == "hulltrack evaluate: error: caps/x: no capture.json"


@pytest.mark.parametrize("bug", [KeyError("capture"), TypeError("unsupported operand"),
                                 ValueError("operands could not be broadcast"),
                                 ZeroDivisionError("division by zero")])
def test_a_bug_is_a_traceback_and_exit_1_never_an_input_error(monkeypatch, capsys, bug):
    _plant(monkeypatch, bug)
    code, out, err = _run(capsys, ["evaluate", "t.npz"])
    assert code == 1 and out == ""
    assert "Traceback (most recent call last)" in err and type(bug).__name__ in err
    assert ": error:" not in err and "a bug" in err.splitlines()[-1]


def test_ctrl_c_is_interrupted_and_130(monkeypatch, capsys):
    _plant(monkeypatch, KeyboardInterrupt())
    assert _run(capsys, ["evaluate", "t.npz"]) == (130, "", "hulltrack evaluate: interrupted\n")


def test_a_library_read_error_names_the_file(tmp_path):
    from hulltrack.tools.io.errors import expected_errors, one_line
    from hulltrack.tools.io.features import load_features

    bad = tmp_path / "features.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip archive")
    with pytest.raises(expected_errors()) as exc:
        load_features(bad)
    line = one_line(exc.value)
    assert line.startswith(f"{bad}: ") and "\n" not in line


# --------------------------------------------------------------------------- --config
@pytest.fixture
def seen(monkeypatch):
    """The parsed arguments a command would get (the command itself does not run)."""
    got = {}

    def record(args):
        got["args"] = args
        return 0
    for name in commands.COMMANDS:
        monkeypatch.setitem(commands.COMMANDS, name, record)
    return got


def test_config_values_apply_and_the_command_line_wins(tmp_path, seen):
    cfg = tmp_path / "lab.toml"
    cfg.write_text('particles = 40\nvoxel = 0.02\nsize = "64x48"\nuse-color = true\n'
                   '[track]\nseed = 3\nmethod = "M4"\n')
    assert main(["track", "cap", "--bank", "b", "--config", str(cfg)]) == 0
    a = seen["args"]
    assert (a.particles, a.seed, a.method, a.voxel, a.use_color) == (40, 3, "M4", 0.02, True)
    assert main(["track", "cap", "--bank", "b", "--config", str(cfg), "--particles", "50",
                 "--seed", "0", "--no-use-color"]) == 0
    a = seen["args"]
    assert (a.particles, a.seed, a.method, a.use_color) == (50, 0, "M4", False)
    assert main(["demo", "--config", str(cfg)]) == 0  # top-level keys reach every command
    assert (seen["args"].size, seen["args"].seed) == ((64, 48), 0)  # [track] stays there
    assert main(["reconstruct", "cap", "--config", str(cfg)]) == 0
    assert seen["args"].voxel == 0.02


@pytest.mark.parametrize("text, names", [
    ("particels = 40\n", "'particels'"),
    ("volume_norm = 'metric'\n", "did you mean 'volume-norm'"),
    ("particles = 'many'\n", "'particles' must be an integer"),
    ("particles = true\n", "'particles' must be an integer"),
    ("particles = -3\n", "'particles': must be > 0"),
    ("voxel = 'fine'\n", "'voxel' must be an integer or a number"),
    ("method = 'M9'\n", "'method' must be one of"),
    ("[track]\nout = 'x.npz'\n", "unknown key 'out' in [track]"),
    ("[trak]\nseed = 1\n", "unknown table [trak]"),
    ("seed = [1, 2\n", "not valid TOML"),
])
def test_config_errors_are_one_line_naming_the_file_and_key(tmp_path, capsys, seen, text,
                                                            names):
    cfg = tmp_path / "lab.toml"
    cfg.write_text(text)
    code, out, err = _run(capsys, ["track", "cap", "--bank", "b", "--config", str(cfg)])
    assert code == 2 and out == "" and "args" not in seen
    assert ONE_ERROR_LINE.match(err) and str(cfg) in err and names in err


def test_a_missing_config_file_is_named(tmp_path, capsys, seen):
    code, _, err = _run(capsys, ["evaluate", "t.npz", "--config", str(tmp_path / "no.toml")])
    assert code == 2 and ONE_ERROR_LINE.match(err) and "no.toml" in err


def test_paths_and_house_flags_are_not_settable():
    subs = subcommands(build_parser())
    keys = set(settable(subs["track"], HOUSE))
    assert {"particles", "seed", "method", "voxel", "use-color"} <= keys
    assert not keys & {"bank", "out", "rrd", "capture", "config", "quiet", "verbose", "debug"}
    assert not set(settable(subs["train"], HOUSE)) & {"action", "out"}


# --------------------------------------------------------------------------- --out
def test_demo_records_under_its_out_folder(tmp_path, monkeypatch):
    got = {}
    monkeypatch.setattr(commands, "run_demo", lambda **kw: got.update(kw))
    assert main(["demo", "--out", str(tmp_path / "d"), "-q"]) == 0
    assert got["rrd"] == tmp_path / "d" / "demo.rrd"
    assert main(["demo", "--out", str(tmp_path / "d"), "--rrd", str(tmp_path / "x.rrd")]) == 0
    assert got["rrd"] == tmp_path / "x.rrd"


def test_synth_onto_an_existing_capture_is_refused_before_rendering(tiny, capsys):
    root, _ = tiny
    before = sorted(p.name for p in (root / "walk").iterdir())
    code, out, err = _run(capsys, ["synth", "--motion", "walk", "--out", str(root / "walk")])
    assert code == 2 and out == "" and ONE_ERROR_LINE.match(err)
    assert f"{root / 'walk'}: exists" in err and "overwrite=" not in err
    assert sorted(p.name for p in (root / "walk").iterdir()) == before


def test_synth_rig_fit_gives_both_placements_one_rig_that_sees_the_walk(tmp_path, capsys):
    # the last frames of a 1.5 s procedural walk, 1.8 m from the origin at world placement:
    # the fitted ring sees every joint with its margin (and warns of nothing: stderr stays
    # empty under -q), and the treadmill and world captures share the calibration
    from hulltrack.tools.io.capture import Capture
    from hulltrack.tools.studio.rig import VIEW_MARGIN, view_margin

    caps = {}
    for placement in ("treadmill", "world"):
        out = tmp_path / placement
        code, stdout, err = _run(capsys, [
            "synth", "--motion", "walk", "--frames-per-action", "45", "--frames", "42:45",
            "--size", "80x60", "--cameras", "4", "--placement", placement, "--rig", "fit",
            "--out", str(out), "-q"])
        assert code == 0 and stdout == f"{out}\n" and err == ""
        caps[placement] = Capture.open(out)
        assert caps[placement].meta["synthetic"]["rig"] == "fit"
    assert ((tmp_path / "treadmill" / "calibration.json").read_text()
            == (tmp_path / "world" / "calibration.json").read_text())
    world = caps["world"]
    assert len(world.cameras) == 4 and world.cameras[0].size == (80, 60)
    assert view_margin(world.cameras, world.motion().positions()).min() >= VIEW_MARGIN


def test_train_opens_every_capture_before_working_on_any(tiny, tmp_path, capsys):
    root, _ = tiny
    missing = tmp_path / "no_capture"
    code, out, err = _run(capsys, ["train", "--action", f"walk={root / 'walk'}", "--action",
                                   f"jog={missing}", "--out", str(tmp_path / "bank")])
    assert code == 2 and out == "" and ONE_ERROR_LINE.match(err) and str(missing) in err
    assert not (tmp_path / "bank").exists()


def test_tracker_settings_reach_the_track_and_its_sidecar(tiny, tmp_path, capsys):
    """``track --tracker KEY=VALUE``: the track's config has it, the sidecar records what
    differs from the defaults, and the default track folder is not the default settings'."""
    root, _ = tiny
    bank = tmp_path / "bank"
    assert _run(capsys, ["train", "--action", f"walk={root / 'walk'}", "--action",
                         f"jog={root / 'jog'}", "--out", str(bank), "--iters", "5", "-q"])[0] == 0
    base = ["track", str(root / "walk"), "--bank", str(bank), "--particles", "30", "-q"]
    code, plain, _ = _run(capsys, base)
    code2, literal, err = _run(capsys, base + ["--tracker", "sharpness=1", "--tracker",
                                               "model_mass=global"])
    assert (code, code2, err) == (0, 0, "") and plain.strip() != literal.strip()
    side = json.loads(Path(literal.strip()).with_suffix(".json").read_text())
    assert side["tracker"] == {"sharpness": 1.0, "model_mass": "global"}
    from hulltrack.tools.io.track_file import load_track

    cfg = load_track(Path(literal.strip())).config
    assert cfg["sharpness"] == 1.0 and cfg["model_mass"] == "global"
    assert json.loads(Path(plain.strip()).with_suffix(".json").read_text())["tracker"] == {}
    code, out, err = _run(capsys, base + ["--tracker", "model_mass=nope"])
    assert code == 2 and out == "" and "model_mass" in err and err.count("\n") == 1


def test_a_full_disk_names_the_output_being_written(monkeypatch, tmp_path, capsys):
    # write() on a full disk raises ENOSPC naming no file: the error line names the output
    import errno
    import os

    import numpy as np

    from hulltrack.tools.io.atomic import atomic_dir, save_npz
    from hulltrack.tools.io.errors import one_line

    def full(file, **arrays):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez_compressed", full)
    out = tmp_path / "derived" / "hulls.npz"
    out.parent.mkdir()

    def body(args):
        save_npz(out, body=np.zeros(3))
    monkeypatch.setitem(commands.COMMANDS, "evaluate", body)
    code, _, err = _run(capsys, ["evaluate", "t.npz"])
    assert code == 2 and ONE_ERROR_LINE.match(err)
    assert f"error: {out}: No space left on device" in err
    assert list(out.parent.iterdir()) == []
    if os.path.exists("/dev/full"):  # a real ENOSPC: a buffered write, flushed
        with pytest.raises(OSError) as exc, atomic_dir(tmp_path / "bank"), \
                open("/dev/full", "wb") as dev:
            dev.write(b"x")
            dev.flush()
        assert one_line(exc.value) == f"{tmp_path / 'bank'}: No space left on device"
        assert not (tmp_path / "bank").exists()


def test_up_takes_a_value_that_starts_with_a_dash(monkeypatch, capsys):
    # argparse alone reads "-z" as an option and leaves --up without its value
    from hulltrack.tools.cli import join_dash_values

    seen = []
    monkeypatch.setitem(commands.COMMANDS, "import", lambda args: seen.append(args.up) or 0)
    base = ["import", "--calibration", "c.xml", "--video", "cam0=v.avi", "--out", "o"]
    for up in ("-z", "+y", "-y"):
        assert _run(capsys, [*base, "--up", up])[0] == 0
    assert _run(capsys, [*base, "--up=-z"])[0] == 0
    assert seen == ["-z", "+y", "-y", "-z"]
    parser = build_parser()
    assert join_dash_values(parser, ["import", "--up", "-z", "--", "--up", "-z"]) == \
        ["import", "--up=-z", "--", "--up", "-z"]
    assert join_dash_values(parser, ["import", "--up", "-x"]) == ["import", "--up", "-x"]
    err = _usage_error(capsys, [*base, "--up", "-x"])
    assert len(err.splitlines()) == 1 and "--up" in err


def test_synth_choices_are_the_studios_own():
    """``synth --rig`` and ``--placement`` write their choices out (importing the studio would
    pull Open3D into every command's start); they must stay the studio's."""
    from hulltrack.tools.cli import build_parser
    from hulltrack.tools.studio.rig import RIGS
    from hulltrack.tools.studio.synth import PLACEMENTS

    synth = next(a for a in build_parser()._subparsers._group_actions[0].choices.items()
                 if a[0] == "synth")[1]
    choices = {a.dest: tuple(a.choices) for a in synth._actions if a.choices}
    assert choices["rig"] == RIGS and choices["placement"] == PLACEMENTS


def test_synth_labels_every_frame_for_evaluate(tmp_path, capsys):
    """``synth --labels``: one action for every frame, or ranges that cover the rendered
    frames once each; the capture keeps them (evaluate's selection figures read them); a
    gap, an overlap or a range past the end is one line naming the range, and nothing is
    written."""
    from hulltrack.tools.io.capture import Capture

    base = ["synth", "--motion", "walk", "--frames-per-action", "45", "--frames", "40:45",
            "--size", "80x60", "--cameras", "4", "-q"]
    for spec, want in (("jog", ["jog"] * 5), ("walk:0-2,run:2-", ["walk"] * 2 + ["run"] * 3),
                       ("a:0-1,b:1-4,c:4-5", ["a", "b", "b", "b", "c"])):
        out = tmp_path / spec.replace(":", "_").replace(",", "_")
        code, _, err = _run(capsys, [*base, "--labels", spec, "--out", str(out)])
        assert code == 0 and err == ""
        assert Capture.open(out).labels == want
    for spec, where in (("walk:0-2,run:3-", "run:3-"), ("walk:0-3,run:2-", "run:2-"),
                        ("walk:0-9", "walk:0-9"), ("walk:0-2,run:2-4", "frames 4-5")):
        out = tmp_path / "bad"
        code, _, err = _run(capsys, [*base, "--labels", spec, "--out", str(out)])
        assert code == 2 and ONE_ERROR_LINE.match(err) and where in err, (spec, err)
        assert not out.exists()
    err = _usage_error(capsys, [*base, "--labels", "walk:0-2,run", "--out", str(tmp_path / "x")])
    assert "ACTION:A-B" in err
