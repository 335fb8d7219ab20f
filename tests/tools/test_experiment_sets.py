"""The experiment's data file: loading, validation (one-line errors naming the key), trimming."""

from __future__ import annotations

import pytest

from hulltrack.motion.registry import FEATURE_TYPES
from hulltrack.tools.experiment.sets import (
    SPEC_FILE,
    Clip,
    ExperimentSpecError,
    load_spec,
    parse_spec,
)

SMALL = """
[settings]
size = [64, 48]
particles = 10
transition_frames = 5
seed = 3

[quick]
train_clips = 1
train_frames = 20
t1_frames = 15
t2_sequences = 1
t2_clips = 2
t2_frames = 12
suffix = "_q"

sets = [2]

[quick.set.1]
t1_frames = 0

[quick.settings]
particles = 4

[run]
first = 2

[studio]
fps = 30.0
cameras = 4
placement = "treadmill"

[crossfade]
phase_search = 8
min_pure = 2

[skeletons]
"m.mat" = "m.asf"
"mocap/cmu/013/r.amc" = "m.asf"

[clip_groups]
walks = [{ source = "m.mat", mat_clip = "35_01", action = "walk", window = [0, 40] }]

[sequences.T1_a]
t = "T1"
clips = [{ source = "a.bvh", action = "walk", window = [0, 30] }]

[sequences.T1_b]
t = "T1"
clips = [{ source = "b.bvh", action = "jog" }]

[sequences.T2_ab]
t = "T2"
note = "crossfade"
clips = [{ source = "a.bvh", action = "walk", window = [30, 60] }, { source = "b.bvh", action = "jog" },
         { source = "a.bvh", action = "walk", window = [60, 90] }]

[sequences.T2_real]
t = "T2"
clips = [{ source = "mocap/cmu/013/r.amc", labels = "data", window = [0, 200] }]
quick_window = [50, 110]

[sets.1]
title = "one"
actions = ["walk", "jog"]
sequences = ["T1_a", "T1_b"]

[sets.1.train]
walk = "walks"
jog = [{ source = "c.bvh", action = "jog" }, { source = "d.bvh", action = "jog", window = [5, 50] }]

[sets.2]
title = "two"
actions = ["walk", "jog"]
sequences = ["T1_b", "T1_a", "T2_ab", "T2_real"]

[sets.2.train]
walk = "walks"
jog = [{ source = "c.bvh", action = "jog" }]

[loso]
sets = [2]
subjects = [7, 9, 35]
features = ["volume"]

[loso.train]
walk = [{ source = "mocap/cmu/007/07_06.bvh", action = "walk" }]
jog = [{ source = "mocap/cmu/009/09_03.bvh", action = "jog" }]

[targets]
feature = "volume"
below_m3 = 0.8
below_m3_sets = [2]
floor = 1.3
model_floor = 1.15
selection = 0.9

[paper.volume]
"Set1 T1" = [1, 2, 3, 4, 5]
"""


def test_the_shipped_file_loads():
    spec = load_spec()
    assert spec.path == SPEC_FILE.resolve()
    assert spec.settings.features == FEATURE_TYPES  # absent: every registered feature
    # the quick settings override the full ones only where the file says so
    assert spec.quick_settings.seed == spec.settings.seed
    assert spec.quick_settings.particles < spec.settings.particles
    assert spec.settings.track_seeds == 3 and spec.quick_settings.track_seeds == 3


def test_track_seeds_default_to_one_and_are_read():
    assert parse_spec(SMALL, "small.toml").settings.track_seeds == 1
    spec = parse_spec(SMALL.replace("particles = 4", "particles = 4\ntrack_seeds = 3"),
                      "small.toml")
    assert spec.quick_settings.track_seeds == 3 and spec.settings.track_seeds == 1


def test_pose_weight_defaults_to_none_and_is_read():
    assert parse_spec(SMALL, "small.toml").settings.pose_weight == 0.0
    spec = parse_spec(SMALL.replace("particles = 4", "particles = 4\npose_weight = 1"),
                      "small.toml")
    assert spec.quick_settings.pose_weight == 1.0 and spec.settings.pose_weight == 0.0
    with pytest.raises(ValueError, match="pose_weight"):
        parse_spec(SMALL.replace("particles = 4", "particles = 4\npose_weight = -1"),
                   "small.toml")


def test_tracker_settings_default_to_none_and_are_checked():
    """``tracker``: TrackerConfig fields for every filter of the run, checked when the file is
    read (an unknown field, a bad value, the particles' own key, a nested value: one error
    naming the key)."""
    assert parse_spec(SMALL, "small.toml").settings.tracker == ()
    spec = parse_spec(SMALL.replace(
        "particles = 4", 'particles = 4\ntracker = { jump_share = 0.3, estimate = "selected" }'),
        "small.toml")
    assert spec.quick_settings.tracker == (("estimate", "selected"), ("jump_share", 0.3))
    assert spec.settings.tracker == ()
    for bad, key in (("{ jump_shar = 0.3 }", "settings.tracker.jump_shar"),
                     ("{ jump_share = 2.0 }", "settings.tracker"),
                     ("{ n_particles = 9 }", "settings.tracker.n_particles"),
                     ('{ heading = "track" }', "settings.tracker.heading"),
                     ("{ switch_rate = [0.1] }", "settings.tracker.switch_rate"),
                     ("3", "settings.tracker")):
        with pytest.raises(ExperimentSpecError, match=key.replace(".", r"\.")) as info:
            parse_spec(SMALL.replace("seed = 3", f"seed = 3\ntracker = {bad}"), "small.toml")
        assert "\n" not in str(info.value)


def test_small_file_reads_as_written():
    spec = parse_spec(SMALL, "small.toml")
    assert spec.settings.size == (64, 48) and spec.settings.iters is None
    assert spec.quick_settings.particles == 4 and spec.quick_settings.size == (64, 48)
    s1, s2 = spec.sets[1], spec.sets[2]
    assert [q.name for q in s2.sequences] == ["T1_b", "T1_a", "T2_ab", "T2_real"]  # its order
    assert s1.sequences[0] is s2.sequences[1]  # one sequence, listed by two sets
    (walk,) = s1.train["walk"]
    assert walk.skeleton == "m.asf" and walk.files == ("m.mat", "m.asf")
    assert (s1.train["jog"][1].start, s1.train["jog"][1].stop) == (5, 50)
    assert s2.of("T2")[0].kind == "crossfade" and s2.of("T1")[0].kind == "single"
    # the run order reads run.first from the file, the quick one quick.sets
    assert spec.choose_sets([1, 2], quick=False) == [2, 1]
    assert spec.choose_sets([1], quick=True) == [1]
    assert spec.choose_sets(None, quick=True) == [2]
    # a real T2 keeps the data's labels, an .amc its stand-in skeleton
    (real,) = s2.sequences[3].clips
    assert s2.sequences[3].kind == "real" and real.action is None
    assert real.skeleton == "m.asf" and s2.sequences[3].quick_window == (50, 110)
    assert (real.cmu_subject, walk.cmu_subject, s1.train["jog"][0].cmu_subject) == (13, 35, None)
    # the LOSO data and the targets
    assert spec.loso.sets == (2,) and spec.loso.subjects == (7, 9, 35)
    assert [c.cmu_subject for c in spec.loso.pool(s2)["walk"]] == [35, 7]
    assert spec.targets.below_m3_sets == (2,) and spec.targets.selection == pytest.approx(0.9)


def test_quick_trim_follows_the_rules():
    spec = parse_spec(SMALL, "small.toml")
    q = spec.sets_for(quick=True)[2]
    assert all(len(cs) <= 1 and all(c.max_frames == 20 for c in cs) for cs in q.train.values())
    assert [s.name for s in q.sequences] == ["T1_b_q", "T1_a_q", "T2_ab_q", "T2_real_q"]
    assert [c.max_frames for c in q.sequences[2].clips] == [12, 12]  # first 2 clips
    # a real T2 is cut to its quick window, not trimmed
    (real,) = q.sequences[3].clips
    assert (real.start, real.stop, real.max_frames) == (50, 110, None)
    assert Clip("a", "walk", max_frames=9).trimmed(12).max_frames == 9  # never longer
    # a set's own rules: no T1 in set 1
    assert not spec.sets_for(quick=True)[1].of("T1")
    # the LOSO pool: at most train_clips clips per subject, each trimmed
    pool = spec.loso_for(quick=True).train
    assert all(c.max_frames == 20 for cs in pool.values() for c in cs)
    two = (Clip("mocap/cmu/007/a.bvh", "walk"), Clip("mocap/cmu/007/b.bvh", "walk"),
           Clip("mocap/cmu/008/c.bvh", "walk"))
    assert [c.source[-5:] for c in spec.quick.trim_pool(two, 2)] == ["a.bvh", "c.bvh"]


BAD = [
    ("window = [0, 30] }]\n\n[sequences.T1_b]", "window = [30, 10] }]\n\n[sequences.T1_b]",
     "sequences.T1_a.clips[0].window"),
    ('{ source = "b.bvh", action = "jog" }]\n\n[sequences.T2_ab]',
     '{ source = "b.bvh", action = "jog", speed = 2 }]\n\n[sequences.T2_ab]',
     "sequences.T1_b.clips[0].speed"),
    ('sequences = ["T1_a", "T1_b"]', 'sequences = ["T1_a", "T1_c"]', "sets.1.sequences[1]"),
    ("seed = 3", 'seed = 3\nfeatures = ["colour"]', "settings.features[0]"),
    ("particles = 10\n", "", "settings.particles"),
    ("particles = 4", "particles = 0", "quick.settings.particles"),
    ("particles = 4", "particles = 4\ntrack_seeds = 0", "quick.settings.track_seeds"),
    ('walk = "walks"\njog = [{ source = "c.bvh", action = "jog" }, ',
     'walk = "runs"\njog = [{ source = "c.bvh", action = "jog" }, ', "sets.1.train.walk"),
    ('"Set1 T1" = [1, 2, 3, 4, 5]', '"Set1 T1" = [1, 2, 3]', "paper.volume.Set1 T1"),
    ('"m.mat" = "m.asf"', '"n.mat" = "m.asf"', "clip_groups.walks[0].source"),
    ("first = 2", "first = 7", "run.first"),
    ('t = "T1"\nclips = [{ source = "b.bvh"', 't = "T3"\nclips = [{ source = "b.bvh"',
     "sequences.T1_b.t"),
    ('[sets.2.train]\nwalk = "walks"\njog = [{ source = "c.bvh", action = "jog" }]',
     '[sets.2.train]\nwalk = "walks"', "sets.2.train.jog"),
    ('jog = [{ source = "c.bvh", action = "jog" }]', 'jog = [{ source = "c.bvh", action = "walk" }]',
     "sets.2.train.jog"),
    # the new entries: data labels, quick windows, LOSO, targets, per-set quick rules
    ('labels = "data"', 'labels = "video"', "sequences.T2_real.clips[0].labels"),
    ('labels = "data"', 'labels = "data", action = "walk"', "sequences.T2_real.clips[0].action"),
    ('action = "walk", window = [0, 30] }]', 'labels = "data" }]',
     "sequences.T1_a.clips[0].labels"),
    ('jog = [{ source = "c.bvh", action = "jog" }]', 'jog = [{ source = "c.bvh", labels = "data" }]',
     "sets.2.train.jog[0].labels"),
    ("quick_window = [50, 110]", "quick_window = [150, 250]", "sequences.T2_real.quick_window"),
    ('t = "T1"\nclips = [{ source = "b.bvh", action = "jog" }]',
     't = "T1"\nquick_window = [0, 5]\nclips = [{ source = "b.bvh", action = "jog" }]',
     "sequences.T1_b.quick_window"),
    ('"mocap/cmu/009/09_03.bvh"', '"b.bvh"', "loso.train.jog[0]"),  # a test file
    ('"mocap/cmu/009/09_03.bvh"', '"mocap/cmu/002/02_09.bvh"', "loso.train.jog[0]"),  # subject
    ('walk = [{ source = "mocap/cmu/007/07_06.bvh", action = "walk" }]',
     'stride = [{ source = "mocap/cmu/007/07_06.bvh", action = "stride" }]', "loso.train.stride"),
    ("sets = [2]\nsubjects", "sets = [5]\nsubjects", "loso.sets[0]"),
    ('features = ["volume"]\n\n[loso.train]', 'features = ["depth"]\n\n[loso.train]',
     "loso.features[0]"),
    ("selection = 0.9", "selection = 90", "targets.selection"),
    ("floor = 1.3", "floor = -1", "targets.floor"),
    ("[quick.set.1]", "[quick.set.6]", "quick.set.6"),
    ("[quick.set.1]\nt1_frames = 0", "[quick.set.1]\nsuffix = 0", "quick.set.1.suffix"),
    ("sets = [2]\n\n[quick.set.1]", "sets = [3]\n\n[quick.set.1]", "quick.sets[0]"),
    ('[skeletons]\n"m.mat"', '[mat_skeletons]\n"m.mat"', "mat_skeletons"),
]


@pytest.mark.parametrize("old, new, key", BAD, ids=[b[2] for b in BAD])
def test_a_bad_file_is_one_line_naming_the_key(tmp_path, old, new, key):
    assert SMALL.count(old) == 1, old
    path = tmp_path / "sets.toml"
    path.write_text(SMALL.replace(old, new))
    with pytest.raises(ExperimentSpecError) as err:
        load_spec(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path.resolve()}: {key}: "), msg


def test_a_file_that_is_no_toml_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[settings\nsize = 3")
    with pytest.raises(ExperimentSpecError, match=r"broken\.toml: not valid TOML") as err:
        load_spec(path)
    assert "\n" not in str(err.value)
    assert isinstance(err.value, ValueError)  # the CLI prints it as one line


def test_experiment_runs_the_sets_of_its_spec_file(tmp_path, capsys):
    """``hulltrack experiment --spec FILE`` runs FILE's sets, not the built-in ones: with an
    empty data folder, the missing files it names are FILE's (set 1 of SMALL trains on c.bvh
    and d.bvh), in one line, and nothing is written."""
    from hulltrack.tools.cli import main

    spec, data, out = tmp_path / "mine.toml", tmp_path / "data", tmp_path / "out"
    spec.write_text(SMALL)
    data.mkdir()
    assert main(["experiment", "--spec", str(spec), "--data", str(data), "--sets", "1",
                 "--protocol", "paper", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "missing data file(s)" in err
    for name in ("a.bvh", "b.bvh", "c.bvh", "d.bvh"):
        assert str(data / name) in err
    assert "cmu35WalkJog.mat" not in err  # a file of the built-in sets only
    assert not out.exists()
    # a set the file does not have is named with the file's sets
    assert main(["experiment", "--spec", str(spec), "--data", str(data), "--sets", "4",
                 "--protocol", "paper", "--out", str(out)]) == 2
    assert "the experiment has sets 1, 2" in capsys.readouterr().err
    # a file without a [loso] table: "both" (the default) runs the paper protocol, "loso"
    # is refused naming the file
    no_loso = tmp_path / "no_loso.toml"
    no_loso.write_text(SMALL[:SMALL.index("[loso]")] + SMALL[SMALL.index("[targets]"):])
    assert main(["experiment", "--spec", str(no_loso), "--data", str(data), "--sets", "1",
                 "--out", str(out)]) == 2
    assert "missing data file(s)" in capsys.readouterr().err
    assert main(["experiment", "--spec", str(no_loso), "--data", str(data), "--sets", "1",
                 "--protocol", "loso", "--out", str(out)]) == 2
    assert "no_loso.toml: the loso protocol needs a [loso] table" in capsys.readouterr().err
    # a spec file that is not there: one line naming it
    assert main(["experiment", "--spec", str(tmp_path / "nope.toml"), "--out", str(out)]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_the_tuning_sets_read_no_file_of_a_test_sequence():
    """tools/experiment/tuning.toml, the training-only checks every choice was made on: none
    of its clips (tracked or trained on) reads a file that a test sequence of sets.toml
    reads, and it loads with its seven sets (8-10 quick; 11-14 whole)."""
    tuning = load_spec(SPEC_FILE.with_name("tuning.toml"))
    tests = {c.source for s in load_spec().sets_for(False).values() for q in s.sequences
             for c in q.clips}
    sets = tuning.sets_for(False)
    used = ({c.source for s in sets.values() for q in s.sequences for c in q.clips}
            | {c.source for s in sets.values() for cs in s.train.values() for c in cs})
    assert sorted(sets) == [8, 9, 10, 11, 12, 13, 14] and tuning.quick.sets == (8, 9, 10)
    assert len(tests) > 10 and len(used) > 10
    assert not tests & used, sorted(tests & used)
