"""The experiment's error budget, its no-model rule, the LOSO protocol and the learning times."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.motion.registry import METHODS
from hulltrack.tools.experiment import floors
from hulltrack.tools.experiment.budget import (
    budget_tables,
    check_targets,
    missed_target_notes,
    protocol_comparison,
)
from hulltrack.tools.experiment.plot import plot_budget
from hulltrack.tools.experiment.protocols import group_by_training, loso, make_protocol
from hulltrack.tools.experiment.records import (
    FEATURE_OPTIMUM,
    MODEL_FLOOR,
    NEAREST_POSE,
    ORACLE,
    Record,
    selection_accuracy,
)
from hulltrack.tools.experiment.report import build_results, format_markdown, learning_table
from hulltrack.tools.experiment.sets import (
    Clip,
    ExperimentSet,
    Loso,
    Sequence,
    Settings,
    Targets,
    load_spec,
)
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tracker import budget as tracker_budget


# --------------------------------------------------------------------------- no-model rule
def test_scored_frames_are_those_with_a_model():
    labels = ["walk", "walk", "squat", "jog", "squat"]
    np.testing.assert_array_equal(floors.scored_frames(labels, {"walk": (), "jog": ()}),
                                  [True, True, False, True, False])


def _report(per_frame):
    per_frame = np.asarray(per_frame, dtype=float)
    return {"per_frame_mm": per_frame.tolist(), "rms_mm": float(np.sqrt(np.mean(per_frame ** 2))),
            "frames": len(per_frame), "selection_accuracy": None,
            "selection_accuracy_away": None, "per_action_rms_mm": {"a": 1.0}}


def test_frames_without_model_leave_the_rms_and_the_selection():
    labels = ["a"] * 4 + ["x"] * 3 + ["b"] * 5  # x has no model
    selected = ["a", "a", "b", "a", "a", "a", "a", "b", "b", "a", "b", "b"]
    err = np.arange(1.0, 13.0)
    scored = floors.scored_frames(labels, ["a", "b"])
    r = Record.from_evaluation(4, "q", "T2", "M5", "volume", _report(err), scored=scored,
                               selected=selected, labels=labels)
    keep = np.r_[0:4, 7:12]
    assert r.no_model == 3 and r.frames == 9
    assert np.isnan(r.per_frame_mm[4:7]).all()
    assert r.rms_mm == pytest.approx(np.sqrt(np.mean(err[keep] ** 2)))
    # selection over the 9 frames with a model: 3 of 4 for a, 4 of 5 for b
    assert r.selection_accuracy == pytest.approx(7 / 9)
    # away from transitions (margin 1 here): the frames next to a change of label are out
    # (frames 3, 4, 6, 7 are near a change; 0-2 and 8-11 remain)
    assert selection_accuracy(selected, labels, scored, margin=1) == pytest.approx(5 / 7)
    # all frames with a model: evaluate's figures are kept as they are
    full = Record.from_evaluation(4, "q", "T2", "M5", "volume", _report(err),
                                  scored=np.ones(12, bool))
    assert full.no_model == 0 and full.rms_mm == pytest.approx(np.sqrt(np.mean(err ** 2)))
    with pytest.raises(ValueError, match="selected actions"):
        Record.from_evaluation(4, "q", "T2", "M5", "volume", _report(err), scored=scored)


def test_a_reference_counts_its_nan_frames_as_without_model():
    r = Record.reference(4, "q", "T2", MODEL_FLOOR, [3.0, np.nan, 4.0], feature="volume")
    assert (r.frames, r.no_model) == (2, 1) and r.rms_mm == pytest.approx(np.sqrt(12.5))


class _GPDM:
    def __init__(self, X):
        self.X = X

    def pose_mean(self, x):
        # a pose that says where it was found: the latent in the first of 51 values
        return np.pad(np.asarray(x), ((0, 0), (0, 50)))


class _Model:
    def __init__(self, name):
        # two training latents on a line: the model floor's latent names the nearer one's
        self.name, self.gpdm = name, _GPDM(np.array([[0.0], [1.0]]))


class _Bank:
    def __init__(self):
        self.kind, self.models = "independent", [_Model("a"), _Model("b")]

    def pose_labels(self, k):
        # model a's second sample is a path sample that shows b's pose
        return np.array([["a", "b"], ["b", "b"]][k])


def test_model_floor_is_the_best_model_per_frame(monkeypatch):
    from hulltrack.motion.procedural import procedural_motion

    calls = []

    def fake(gpdm, skeleton, poses):
        calls.append((gpdm.X is not None, len(poses)))
        # model a fits the first four frames best, model b the last three; a's latent for
        # frame 1 lies by its path sample
        better = np.arange(len(poses)) < 4
        x = np.zeros((len(poses), 1))
        if gpdm is bank.models[0].gpdm:
            x[1] = 0.9
            return np.where(better, 1.0, 3.0), x
        return np.where(better, 2.0, 2.0), x

    bank = _Bank()
    monkeypatch.setattr(tracker_budget, "model_floor_mm", fake)
    motion = procedural_motion("walk", 7, seed=0)
    labels = ["a", "a", "x", "b", "b", "b", "a"]
    out, named = floors.model_floor_mm(bank, motion, labels)
    # the best model per frame, whatever the label; NaN where the action has no model
    np.testing.assert_array_equal(out, [1, 1, np.nan, 1, 2, 2, 2])
    assert len(calls) == 2  # one optimization per model
    # the action of the pose found: its model's nearest sample's pose label
    assert list(named) == ["a", "b", "a", "a", "b", "b", "b"]
    with pytest.raises(ValueError, match="labels"):
        floors.model_floor_mm(bank, motion, labels[:3])
    # the bank-level floor also gives each frame's pose, its model's f_O^P at the latent found
    _, _, poses = tracker_budget.bank_model_floor_mm(bank, motion.skeleton, motion.poses)
    np.testing.assert_array_equal(poses[:, 0], [0, 0.9, 0, 0, 0, 0, 0])


def test_a_reference_names_actions_like_a_track():
    """A budget figure's named actions count as a track's selection, over its frames with a
    figure, all / away from transitions."""
    labels = ["a"] * 6 + ["b"] * 6
    named = ["a"] * 5 + ["b"] * 3 + ["a"] + ["b"] * 3
    err = np.r_[np.ones(11), np.nan]
    r = Record.reference(2, "q", "T2", NEAREST_POSE, err, named=named, labels=labels)
    assert r.selection_accuracy == pytest.approx(9 / 11)
    # away: frames 0-5 and 6-11 with SELECTION_MARGIN frames either side of the change are
    # out; with a 12-frame sequence and margin 15 nothing is left
    assert r.selection_accuracy_away is None
    assert Record.reference(2, "q", "T2", NEAREST_POSE, err).selection_accuracy is None
    with pytest.raises(ValueError, match="named actions"):
        Record.reference(2, "q", "T2", NEAREST_POSE, err, named=named[:3], labels=labels)


# --------------------------------------------------------------------------- budget tables
# per-frame errors (mm) of one T1 and one T2 sequence; the T2 one has two frames without model
T1 = np.array([10.0, 20.0, 30.0])
T2 = np.array([8.0, 12.0, np.nan, np.nan, 16.0])
FACTOR = {NEAREST_POSE: 1.0, MODEL_FLOOR: 1.5, FEATURE_OPTIMUM: 1.75, ORACLE: 2.0} | dict(
    zip(METHODS, (5.0, 4.5, 4.0, 3.5, 3.0)))


def _records(protocol="paper", scale=1.0):
    out = []
    for q, t, err in (("q1", "T1", T1), ("q2", "T2", T2)):
        for col, f in FACTOR.items():
            e = err * f * scale
            if col == NEAREST_POSE:
                out.append(Record.reference(2, q, t, col, e, protocol))
            elif col in (MODEL_FLOOR, FEATURE_OPTIMUM):
                out.append(Record.reference(2, q, t, col, e, protocol, "volume"))
            else:
                ok = np.isfinite(e)
                out.append(Record(2, q, t, col, "volume", e, float(np.sqrt(np.mean(e[ok] ** 2))),
                                  int(ok.sum()), 0.5, 0.75, None, None, protocol, "",
                                  int((~ok).sum())))
    return out


def _rms(x):
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2)))


def test_budget_table_pools_each_column_over_frames_with_a_model():
    table = budget_tables(_records())["paper"]["volume"]
    assert list(table) == ["Set2 T1", "Set2 T2"]
    for row, err in (("Set2 T1", T1), ("Set2 T2", T2)):
        for col, f in FACTOR.items():
            assert table[row][col] == pytest.approx(f * _rms(err)), (row, col)
    assert (table["Set2 T2"]["frames"], table["Set2 T2"]["no_model"]) == (3, 2)
    assert table["Set2 T2"]["selection_away"]["M5"] == pytest.approx(0.75)
    assert NEAREST_POSE not in table["Set2 T2"]["selection_away"]
    # the budget's order holds by construction of these records: floor <= model floor <= ...
    cells = table["Set2 T1"]
    assert (cells[NEAREST_POSE] < cells[MODEL_FLOOR] < cells[FEATURE_OPTIMUM] < cells[ORACLE]
            < cells["M5"])


def test_protocols_are_compared_on_the_frames_both_score():
    loso = _records("loso", scale=2.0)
    # LOSO leaves one more frame of q1 without model
    q1 = [r for r in loso if r.sequence == "q1"]
    for r in q1:
        r.per_frame_mm[0] = np.nan
    both = protocol_comparison(_records() + loso)["volume"]
    assert both["Set2 T1"]["frames"] == 2 and both["Set2 T2"]["frames"] == 3
    for p, k in (("paper", 1.0), ("loso", 2.0)):
        assert both["Set2 T1"][p]["M5"] == pytest.approx(3.0 * k * _rms(T1[1:]))
        assert both["Set2 T2"][p][NEAREST_POSE] == pytest.approx(k * _rms(T2))


def _results(records):
    meta = {"date": "d", "machine": {"node": "n"}, "quick": True, "settings": {}, "timing": {}}
    s = ExperimentSet(2, "walk and jog", ("walk", "jog"), {"walk": (Clip("w.bvh", "walk"),)},
                      (Sequence("q1", "T1", (Clip("a.bvh", "walk"),)),
                       Sequence("q2", "T2", (Clip("b.bvh", "walk"), Clip("c.bvh", "jog")))))
    learning = [{"set": 2, "protocol": "paper", "group": "", "feature": "volume", "actions": 2,
                 "frames": 100,
                 "banks": {"independent": {"wall_s": 10.0, "cpu_s": 12.0, "iterations": 80,
                                           "stopped": {"converged": 2}},
                           "unified": {"wall_s": 30.0, "cpu_s": 30.0, "iterations": 50,
                                       "stopped": {"max_iter": 1}}}}]
    return build_results(meta, [s], [], records, Settings(size=(64, 48)),
                         paper={"volume": {"Set2 T2": [9, 9, 9, 9, 25]}}, learning=learning,
                         targets=Targets())


def test_results_carry_the_budget_the_targets_and_the_learning_times(tmp_path):
    r = _results(_records() + _records("loso", 2.0))
    assert set(r["budget"]) == {"paper", "loso"}
    # Table 1 keeps the paper protocol's M1-M5 only, with its no-model count
    assert set(r["tables"]["volume"]["Set2 T2"]) == set(METHODS) | {"frames", "no_model"}
    assert r["tables"]["volume"]["Set2 T2"]["no_model"] == 2
    (t,) = r["targets"]
    assert t["model_floor_mm"] == pytest.approx(1.5 * _rms(T2))
    assert t["M5_over_model_floor"] == pytest.approx(2.0) and t["M5_near_model_floor"] is False
    assert t["M5_over_nearest_pose"] == pytest.approx(3.0) and t["M5_near_floor"] is False
    assert t["M5_below_M3"] is True  # 3.0 <= 0.8 x 4.0
    (note,) = missed_target_notes(r["targets"])
    assert note.startswith("Set2 T2 (volume): missed M5_near_floor, M5_near_model_floor, "
                           "M5_selects")
    assert f"oracle selection {2.0 * _rms(T2):.1f} mm" in note
    assert f"feature optimum {1.75 * _rms(T2):.1f} mm" in note
    assert f"the features {0.25 * _rms(T2):+.1f} mm" in note
    assert any(line.startswith("Set2 T2 (volume): missed") for line in r["limits"])
    (row,) = r["learning"]
    assert row["ratio_unified_over_independent"] == pytest.approx({"wall_s": 3.0,
                                                                   "cpu_s": 2.5})
    md = format_markdown(to_jsonable(r))
    assert "## Where the error comes from (error budget)" in md
    assert ("| | nearest training pose | model floor | feature optimum | oracle selection | M1 | "
            "M2 | M3 | M4 | M5 | frames | M5 selection away (%) |") in md
    assert f"| Set2 T2 | {_rms(T2):.1f} | " in md and "| 3 (+2 no model) | 75 |" in md
    assert "### volume, loso protocol" in md and "| 3.00 (2.50) |" in md
    assert "no model" in r["no_model_rule"]
    assert plot_budget(to_jsonable(r), tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"
    assert plot_budget({"budget": {}}, tmp_path / "none.png") is None


def test_targets_of_a_row_without_a_floor_are_not_judged():
    r = _results([x for x in _records() if x.method in METHODS])
    (t,) = check_targets(r)
    assert t["nearest_pose_mm"] is None and t["M5_near_floor"] is None
    assert t["M5_near_model_floor"] is None


def test_learning_table_without_a_unified_bank_has_no_ratio():
    (row,) = learning_table([{"banks": {"independent": {"wall_s": 1.0, "cpu_s": 1.0}}}])
    assert row["ratio_unified_over_independent"] == {"wall_s": None, "cpu_s": None}


# --------------------------------------------------------------------------- LOSO
SUBJECTS = (2, 7, 8, 9, 35)


def _clip(subject: int, action: str, k: int) -> Clip:
    return Clip(f"mocap/cmu/{subject:03d}/{subject:02d}_{k:02d}.bvh", action)


@st.composite
def _loso_sets(draw):
    actions = draw(st.lists(st.sampled_from(["walk", "jog", "slow", "stride"]), min_size=1,
                            max_size=4, unique=True))
    own = {a: tuple(_clip(draw(st.sampled_from(SUBJECTS)), a, k)
                    for k in range(draw(st.integers(1, 2)))) for a in actions}
    extra = {a: tuple(_clip(draw(st.sampled_from(SUBJECTS)), a, 10 + k)
                      for k in range(draw(st.integers(0, 3)))) for a in actions}
    seqs = tuple(Sequence(f"q{i}", "T1", (_clip(draw(st.sampled_from(SUBJECTS + (131,))),
                                                draw(st.sampled_from(actions)), 50 + i),))
                 for i in range(draw(st.integers(1, 5))))
    s = ExperimentSet(2, "s", tuple(actions), own, seqs)
    return s, Loso((2,), SUBJECTS, ("volume",), extra)


@settings(max_examples=60, deadline=None)
@given(_loso_sets())
def test_loso_never_trains_on_the_tested_subject(case):
    s, data = case
    groups = group_by_training(s, loso(data))
    pool = data.pool(s)
    for training, seqs in groups.items():
        for q in seqs:
            (subject,) = q.cmu_subjects
            assert training.left_out == subject
            clips = [c for cs in training.clips.values() for c in cs]
            assert all(c.cmu_subject != subject for c in clips)
            # and every other subject's clip of each action is used
            for a in s.actions:
                want = [c for c in pool[a] if c.cmu_subject != subject]
                assert list(training.clips.get(a, ())) == want
                assert (a in training.missing) == (not want)
    # a sequence of a subject outside the protocol (131) is in no group
    grouped = {q.name for seqs in groups.values() for q in seqs}
    assert grouped == {q.name for q in s.sequences if q.cmu_subjects <= set(SUBJECTS)}


@pytest.mark.parametrize("quick", [False, True])
def test_loso_of_the_shipped_sets_leaves_the_subject_out(quick):
    spec = load_spec()
    data = spec.loso_for(quick)
    protocol = make_protocol("loso", data)
    sets = spec.sets_for(quick)
    tested = {c.source for s in sets.values() for q in s.sequences for c in q.clips}
    for n in data.sets:
        groups = group_by_training(sets[n], protocol)
        assert groups, n
        for training, seqs in groups.items():
            left_out = {q.cmu_subjects for q in seqs}
            assert left_out == {frozenset({training.left_out})}
            clips = [c for cs in training.clips.values() for c in cs]
            assert all(c.cmu_subject != training.left_out for c in clips)
            assert not {c.source for c in clips} & tested  # never a test file
            # several subjects per action wherever the data has them
            assert len({c.cmu_subject for c in training.clips["walk"]}) >= 2
    assert make_protocol("paper", None)(sets[2], sets[2].sequences[0]).name == ""
    with pytest.raises(ValueError, match="unknown protocol"):
        make_protocol("lopo", data)


def test_the_budget_names_actions_beside_the_methods():
    """The selection half of the budget: the action each figure names, pooled per row like
    the methods' selection, in the targets, the missed-target note and tables.md."""
    records = []
    for r in _records():
        if r.method in (NEAREST_POSE, MODEL_FLOOR, FEATURE_OPTIMUM):
            labels = ["walk"] * len(r.per_frame_mm)
            # the nearest pose names every frame right; the others the first frame wrong
            named = list(labels) if r.method == NEAREST_POSE else ["jog"] + labels[1:]
            r = Record.reference(r.set, r.sequence, r.t, r.method, r.per_frame_mm, r.protocol,
                                 r.feature, named=named, labels=labels)
        records.append(r)
    res = _results(records)
    sel = res["budget"]["paper"]["volume"]["Set2 T2"]["selection_away"]
    # q2 scores frames 0, 1 and 4: the first is wrong for the model floor and the optimum
    assert sel[NEAREST_POSE] == pytest.approx(1.0)
    assert sel[MODEL_FLOOR] == pytest.approx(2 / 3) and sel[FEATURE_OPTIMUM] == pytest.approx(2 / 3)
    assert sel["M5"] == pytest.approx(0.75)
    (t,) = res["targets"]
    assert t["selection_budget_away"] == pytest.approx(
        {NEAREST_POSE: 1.0, MODEL_FLOOR: 2 / 3, FEATURE_OPTIMUM: 2 / 3})
    (note,) = missed_target_notes(res["targets"])
    assert "the nearest training pose names it on 100%, the model floor names it on 67%" in note
    md = format_markdown(to_jsonable(res))
    assert "Naming the action, volume, paper protocol" in md
    assert "| Set2 T2 | 100 | 67 | 67 | 75 | 75 | 75 | 75 | 75 |" in md


def test_a_run_without_paper_values_shows_none():
    """Tables 1 and 2 show the run's own paper values in parentheses; a run of an experiment
    file without [paper] shows none, not the built-in sets.toml's (Set2 T2: 39, 38, ...)."""
    r = to_jsonable(_results(_records()))
    assert "(25)" in format_markdown(r)
    md = format_markdown(r | {"paper": {}})
    assert "(25)" not in md and "(39)" not in md
