"""The experiment's set definitions, T2 construction and result tables (no full run here)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hulltrack.motion.procedural import transition_intervals
from hulltrack.motion.registry import METHODS
from hulltrack.tools.experiment.budget import check_targets, combine
from hulltrack.tools.experiment.floors import nearest_pose_mm
from hulltrack.tools.experiment.plot import Figure14, plot_figure14
from hulltrack.tools.experiment.records import Record
from hulltrack.tools.experiment.report import format_markdown, load_results, write_results
from hulltrack.tools.experiment.sets import Clip, define_sets, load_spec, set_files
from hulltrack.tools.experiment.sources import MotionSource
from hulltrack.tools.io.jsonio import to_jsonable


@pytest.fixture(scope="module")
def source(shared_data):
    return MotionSource(shared_data)


@pytest.mark.parametrize("quick", [False, True])
def test_sets_resolve_to_existing_files_and_windows(shared_data, source, quick):
    sets = define_sets(quick)
    assert sorted(sets) == [1, 2, 3, 4]
    files = set_files(sets, shared_data)
    assert files and all(p.is_file() for p in files), [p for p in files if not p.is_file()]
    for n, s in sets.items():
        # every action is trained; sets 1-3 test each alone (T1); Set 4's test routine lacks
        # some of the training routine's actions
        assert set(s.train) == set(s.actions), n
        t1 = {q.clips[0].action for q in s.of("T1")}
        assert t1 == set(s.actions) if n < 4 else t1 <= set(s.actions), n
        assert all(len(q.clips) == 1 for q in s.of("T1"))
        assert s.of("T2"), n
        for q in s.sequences:
            assert {c.action for c in q.clips if c.action} <= set(s.actions), q.name
        # no test window is a training window
        train_keys = {c.key for cs in s.train.values() for c in cs}
        assert not train_keys & {c.key for q in s.sequences for c in q.clips}
        for c in [c for cs in s.train.values() for c in cs] + [c for q in s.sequences
                                                               for c in q.clips]:
            m = source.clip(c)  # raises for a window outside the file (or of other labels)
            assert len(m) >= 30
            if c.action is not None:
                assert m.labels == [c.action] * len(m)
            if c.max_frames is not None:
                assert len(m) <= c.max_frames
    # names are unique within each set
    for s in sets.values():
        names = [q.name for q in s.sequences]
        assert len(names) == len(set(names))


def test_window_outside_the_file_is_an_error(source):
    bad = Clip("mocap/cmu/002/02_03.bvh", "jog", 0, 500)
    with pytest.raises(ValueError, match="02_03.bvh.*outside"):
        source.clip(bad)


def test_t2_crossfade_labels_follow_the_clips(source):
    seq = next(q for q in define_sets()[2].of("T2") if q.name == "T2_s02_walk-jog")
    motion, built = source.sequence(seq)
    tf = built["transition_frames"]
    lengths = [len(source.clip(c)) - o for c, o in zip(seq.clips, built["offsets"])]
    assert len(motion) == sum(lengths) - (len(lengths) - 1) * tf
    # the label runs are the clips' actions in order, and they change exactly at the windows
    runs = [motion.labels[0]] + [b for a, b in zip(motion.labels, motion.labels[1:]) if a != b]
    assert runs == [c.action for c in seq.clips]
    assert transition_intervals(motion.labels, tf) == built["windows"]
    assert len(built["windows"]) == len(seq.clips) - 1
    for (a, b), c in zip(built["windows"], seq.clips[1:]):
        assert set(motion.labels[a:b]) == {c.action}  # the action entered
    assert 0 <= min(built["offsets"]) and max(built["offsets"]) < load_spec().crossfade.phase_search


def test_real_transition_sequence_is_one_clip_whole(source):
    seq = next(q for q in define_sets()[3].of("T2") if q.kind == "real")
    motion, built = source.sequence(seq)
    assert built["windows"] == [] and set(motion.labels) == {"stop_and_start"}
    assert len(motion) == 249  # 131_01 at 30 fps


def _fake_results() -> dict:
    tables = {"volume": {"Set2 T1": {"M1": 40.0, "M2": 41.0, "M3": 35.0, "M4": 33.0, "M5": 30.0,
                                     "frames": 231},
                         "Set2 T2": {"M1": 50.0, "M2": 48.0, "M3": 44.0, "M4": 40.0, "M5": 31.5,
                                     "frames": 335}},
              "shape-context": {"Set2 T1": {"M1": 60.0, "M2": 61.0, "M3": 55.0, "M4": 53.0,
                                            "M5": 52.0, "frames": 231}}}
    results = {
        "meta": {"date": "2026-01-01T00:00:00+00:00", "seconds": 12.5, "quick": True,
                 "machine": {"node": "box", "cpu": "cpu", "cores": 2, "load_start": 1.0},
                 "settings": {"size": [320, 240], "particles": 200, "iters": 50,
                              "transition_frames": 15}, "timing": {"track": 1.0}},
        "tables": tables,
        "selection": {"volume": {"Set2 T2": {m: [0.5, np.float64(0.75)] for m in METHODS}}},
        "sets": {"2": {"title": "walk and jog", "actions": ["walk", "jog"], "notes": ["n"],
                       "training": {"walk": ["walk 35_01"]},
                       "sequences": {"T2_x": {"t": "T2", "kind": "crossfade", "frames": 100,
                                              "transitions": [(40, 55)], "clips": ["a", "b"],
                                              "note": ""}}}},
        "per_sequence": {"volume": {"2": {"T2_x": {m: {"rms_mm": 1.0, "frames": 100}
                                                   for m in METHODS}}}},
    }
    results["targets"] = check_targets(results, paper=load_spec().paper)
    return results


def test_targets_are_checked_on_every_t2_row():
    (t,) = _fake_results()["targets"]
    assert t["row"] == "Set2 T2" and t["M5_lowest"] and t["lowest"] == "M5"
    assert t["M5_below_M3_pct"] == pytest.approx(100 * (1 - 31.5 / 44.0))
    assert t["M5_below_M3"] is True  # 28% below, target 20%
    assert t["M5_at_or_below_paper"] is False  # 31.5 > 25
    # no floor and no model floor in the fake results: those targets cannot be judged
    assert t["M5_near_floor"] is None and t["M5_near_model_floor"] is None
    assert t["M5_selects"] is False  # 75% away from transitions, target 90%
    worse = _fake_results()
    worse["tables"]["volume"]["Set2 T2"]["M4"] = 30.0
    worse["reference"] = {"Set2 T2": 30.0}
    worse["budget"] = {"paper": {"volume": {"Set2 T2": {"model_floor": 25.0}}}}
    (t,) = check_targets(worse, paper=load_spec().paper)
    assert not t["M5_lowest"] and t["lowest"] == "M4"
    assert t["M5_over_nearest_pose"] == pytest.approx(1.05) and t["M5_near_floor"] is True
    assert t["M5_over_model_floor"] == pytest.approx(1.26) and t["M5_near_model_floor"] is False
    # a set outside below_m3_sets is not held to the M3 target
    other = _fake_results()
    other["tables"]["volume"] = {"Set1 T2": other["tables"]["volume"]["Set2 T2"]}
    (t,) = check_targets(other)
    assert t["row"] == "Set1 T2" and t["M5_below_M3"] is None


def test_tables_markdown_and_json_round_trip(tmp_path):
    results = _fake_results()
    write_results(results, tmp_path)
    loaded = load_results(tmp_path / "tables.json")
    assert loaded == json.loads(json.dumps(to_jsonable(results)))
    assert loaded["tables"]["volume"]["Set2 T2"]["M5"] == 31.5
    md = (tmp_path / "tables.md").read_text()
    assert md == format_markdown(loaded)
    # shaped like the paper's tables: rows Set x T, columns M1..M5, paper values alongside
    assert "| | M1 | M2 | M3 | M4 | M5 | frames |" in md
    assert "| Set2 T2 | 50.0 (39) | 48.0 (38) | 44.0 (34) | 40.0 (30) | 31.5 (25) | 335 |" in md
    assert "Table 2" in md and "| Set2 T1 | 60.0 (48) |" in md
    assert "| Set2 T2 | 50 / 75 |" in md  # selection: all frames / away from transitions
    assert "missed by 6.5 mm" in md
    assert not list(tmp_path.glob(".*"))  # no temp file left behind
    with pytest.raises(ValueError, match="not an experiment results"):
        (tmp_path / "bad.json").write_text("{")
        load_results(tmp_path / "bad.json")


def _record(per_frame, acc=None, away=None, sequence="q", t="T1", method="M1",
            feature="volume") -> Record:
    per_frame = np.asarray(per_frame, dtype=float)
    return Record(2, sequence, t, method, feature, per_frame,
                  float(np.sqrt(np.mean(np.square(per_frame)))), len(per_frame), acc, away)


def test_combine_pools_frames():
    a = _record([10.0, 20.0], 1.0, None)
    b = _record([30.0, 30.0, 30.0, 30.0], 0.25, 0.5)
    c = combine([a, b])
    assert c["frames"] == 6
    assert c["rms_mm"] == pytest.approx(np.sqrt(np.mean(np.square([10, 20, 30, 30, 30, 30]))))
    assert c["selection_accuracy"] == pytest.approx((2 * 1.0 + 4 * 0.25) / 6)
    assert c["selection_accuracy_away"] == pytest.approx(0.5)


def test_choose_sets():
    spec = load_spec()
    assert spec.choose_sets([1, 2, 3], quick=False) == [2, 1, 3]
    assert spec.choose_sets(None, quick=False) == [2, 1, 3, 4]
    assert spec.choose_sets([1, 2, 3], quick=True) == [2]
    assert spec.choose_sets(None, quick=True) == [2, 4]  # quick.sets
    assert spec.choose_sets([3, 1], quick=True) == [3]
    with pytest.raises(ValueError, match="unknown set"):
        spec.choose_sets([5], quick=False)


def test_figure14_png(tmp_path):
    curves = {m: np.linspace(10, 40, 50) + k for k, m in enumerate(METHODS)}
    labels = ("walk",) * 20 + ("jog",) * 30
    plot_figure14(Figure14(2, "T2_x", "volume", ((20, 35),), labels, curves), tmp_path / "f.png",
                  "test")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_nearest_pose_reference_known_answers():
    from hulltrack.motion.procedural import procedural_motion
    from hulltrack.tracker.metrics import pose_error

    walk = procedural_motion("walk", 40, seed=0)
    jog = procedural_motion("jog", 30, seed=1)
    both = ["jog"] * len(jog) + ["walk"] * len(walk)
    # a test frame that is a training pose costs nothing, whatever else is in the set, and
    # names that pose's action
    mm, named = nearest_pose_mm(np.vstack([jog.poses, walk.poses]), both, walk)
    np.testing.assert_allclose(mm, 0.0, atol=1e-6)
    assert list(named) == ["walk"] * len(walk)
    # one training pose: the error against it, as the tracker's metric computes it
    one, named = nearest_pose_mm(jog.poses[:1], ["jog"], walk)
    ref = pose_error(walk.skeleton, np.repeat(jog.poses[:1], len(walk), 0), walk.poses)
    np.testing.assert_allclose(one, ref.per_frame_mm, rtol=1e-9)
    assert set(named) == {"jog"}
    # more candidates never increase it
    assert np.all(nearest_pose_mm(jog.poses, ["jog"] * len(jog), walk)[0] <= one + 1e-9)
    with pytest.raises(ValueError, match="labels"):
        nearest_pose_mm(jog.poses, ["jog"], walk)


def test_set4_routine_keeps_the_datas_labels(source):
    s = define_sets()[4]
    (real,) = s.of("T2")
    motion, built = source.sequence(real)
    assert real.kind == "real" and built["windows"] == [] and len(motion) == 617
    runs = [motion.labels[0]] + [b for a, b in zip(motion.labels, motion.labels[1:]) if a != b]
    assert runs == ["jumpjack", "twist", "kneeraise", "squat", "jog"]  # data README 2b
    assert "squat" not in s.actions  # 13_31, the training routine, has no squat
    # a training window must hold its action only (13_30's twist starts at frame 54)
    asf = "mocap/cmu/035/35.asf"
    with pytest.raises(ValueError, match="13_30.amc.*labelled jumpjack"):
        source.clip(Clip("mocap/cmu/013/13_30.amc", "twist", 40, 70, skeleton=asf))
    assert set(source.clip(Clip("mocap/cmu/013/13_30.amc", "twist", 60, 70,
                                skeleton=asf)).labels) == {"twist"}


@pytest.mark.parametrize("jobs", [1, 2])
def test_workers_give_the_calls_results_in_order(jobs):
    from hulltrack.tools.experiment.jobs import Workers

    with Workers(jobs) as w:
        assert w.map(divmod, [(7, 2), (9, 4), (1, 5)]) == [(3, 1), (2, 1), (0, 1)]
        with pytest.raises(ZeroDivisionError):
            w.map(divmod, [(1, 1), (1, 0)])
    with pytest.raises(ValueError, match="at least one job"):
        Workers(0)


def test_the_oracle_holds_the_dominant_clips_action_in_a_crossfade_only():
    from hulltrack.motion.crossfade import smoothstep_weights
    from hulltrack.tools.experiment.records import SequenceInfo
    from hulltrack.tools.experiment.run import oracle_labels

    tf = 10
    labels = ("walk",) * 20 + ("jog",) * 30
    lead = int(np.sum(smoothstep_weights(tf) < 0.5))
    cross = SequenceInfo(2, "T2_x", "T2", "crossfade", 50, "", ("walk", "jog"), ((20, 30),),
                         tf, "c/x", labels)
    held = oracle_labels(cross)
    assert lead == 5 and held == ["walk"] * (20 + lead) + ["jog"] * (30 - lead)
    real = SequenceInfo(4, "T2_r", "T2", "real", 50, "", ("13_30",), (), tf, "c/r", labels)
    assert oracle_labels(real) == list(labels)


def test_a_sequence_of_actions_the_banks_lack_is_tracked_by_m5_for_its_oracle():
    # leave-one-subject-out: subject 8's stride has no model in the banks without subject 8;
    # track --oracle refuses such labels, so the experiment tracks M5 (every frame M5's own)
    from hulltrack.tools.experiment.protocols import Training
    from hulltrack.tools.experiment.records import SequenceInfo
    from hulltrack.tools.experiment.run import oracle_hold

    bank = Training("loso_s08", (("walk", ()), ("jog", ())), left_out=8, missing=("stride",))
    stride = SequenceInfo(3, "T1_08_05", "T1", "single", 4, "", ("08_05",), (), 15, "c/s",
                          ("stride",) * 4)
    assert oracle_hold(stride, bank) is None
    mixed = SequenceInfo(3, "T2_s08", "T2", "real", 4, "", ("08_01",), (), 15, "c/m",
                         ("walk", "stride", "stride", "walk"))
    assert oracle_hold(mixed, bank) == ["walk", "stride", "stride", "walk"]
