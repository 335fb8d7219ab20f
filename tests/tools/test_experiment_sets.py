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

[mat_skeletons]
"m.mat" = "m.asf"

[clip_groups]
walks = [{ source = "m.mat", mat_clip = "w1", action = "walk", window = [0, 40] }]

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
sequences = ["T1_b", "T1_a", "T2_ab"]

[sets.2.train]
walk = "walks"
jog = [{ source = "c.bvh", action = "jog" }]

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


def test_small_file_reads_as_written():
    spec = parse_spec(SMALL, "small.toml")
    assert spec.settings.size == (64, 48) and spec.settings.iters is None
    assert spec.quick_settings.particles == 4 and spec.quick_settings.size == (64, 48)
    s1, s2 = spec.sets[1], spec.sets[2]
    assert [q.name for q in s2.sequences] == ["T1_b", "T1_a", "T2_ab"]  # the set's order
    assert s1.sequences[0] is s2.sequences[1]  # one sequence, listed by two sets
    (walk,) = s1.train["walk"]
    assert walk.skeleton == "m.asf" and walk.files == ("m.mat", "m.asf")
    assert (s1.train["jog"][1].start, s1.train["jog"][1].stop) == (5, 50)
    assert s2.of("T2")[0].kind == "crossfade" and s2.of("T1")[0].kind == "single"
    # the run order reads run.first from the file
    assert spec.choose_sets([1, 2], quick=False) == [2, 1]
    assert spec.choose_sets([1], quick=True) == [1]


def test_quick_trim_follows_the_rules():
    spec = parse_spec(SMALL, "small.toml")
    q = spec.sets_for(quick=True)[2]
    assert all(len(cs) <= 1 and all(c.max_frames == 20 for c in cs) for cs in q.train.values())
    assert [s.name for s in q.sequences] == ["T1_b_q", "T1_a_q", "T2_ab_q"]
    assert [c.max_frames for c in q.sequences[2].clips] == [12, 12]  # first 2 clips
    assert Clip("a", "walk", max_frames=9).trimmed(12).max_frames == 9  # never longer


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
