"""The experiment's report: tables pooled from hand-made per-sequence records."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.motion.registry import METHODS
from hulltrack.tools.experiment.records import NEAREST_POSE, Record, SequenceInfo
from hulltrack.tools.experiment.report import build_results, format_markdown, load_results
from hulltrack.tools.experiment.sets import Clip, ExperimentSet, Sequence, Settings
from hulltrack.tools.io.jsonio import to_jsonable

PAPER = {"volume": {"Set2 T1": [9, 9, 9, 9, 9], "Set2 T2": [9, 9, 9, 9, 25]}}


def _set() -> ExperimentSet:
    walk, jog = Clip("w.bvh", "walk"), Clip("j.bvh", "jog")
    seqs = (Sequence("T1_w", "T1", (walk,)), Sequence("T1_j", "T1", (jog,)),
            Sequence("T2_wj", "T2", (walk, jog)))
    return ExperimentSet(2, "walk and jog", ("walk", "jog"), {"walk": (walk,), "jog": (jog,)},
                         seqs, ("a note",))


def _infos() -> list[SequenceInfo]:
    return [SequenceInfo(2, "T1_w", "T1", "single", 2, "", ("walk w.bvh",), (), 0, "c/w"),
            SequenceInfo(2, "T1_j", "T1", "single", 3, "", ("jog j.bvh",), (), 0, "c/j"),
            SequenceInfo(2, "T2_wj", "T2", "crossfade", 4, "n", ("walk", "jog"), ((1, 3),), 2,
                         "c/wj")]


# per-frame errors (mm) and selection accuracy of each (sequence, method); M5 the best on T2
ERRORS = {"T1_w": [10.0, 20.0], "T1_j": [30.0, 30.0, 30.0], "T2_wj": [5.0, 15.0, 25.0, 35.0]}
SCALE = dict(zip(METHODS, (3.0, 2.5, 2.0, 1.5, 1.0)))
ACC = {"T1_w": 1.0, "T1_j": 0.5, "T2_wj": 0.25}


def _records(protocol: str = "paper") -> list[Record]:
    out = []
    for q, err in ERRORS.items():
        t = "T2" if q.startswith("T2") else "T1"
        out.append(Record.reference(2, q, t, NEAREST_POSE, np.asarray(err) / 4, protocol))
        for m in METHODS:
            e = np.asarray(err) * SCALE[m]
            out.append(Record(2, q, t, m, "volume", e, float(np.sqrt(np.mean(e ** 2))), len(e),
                              ACC[q], None if t == "T1" else 0.5, {"walk": 1.0}, None, protocol))
    return out


def _results(records=None):
    meta = {"date": "d", "machine": {"node": "n"}, "quick": True, "settings": {}, "timing": {}}
    return build_results(meta, [_set()], _infos(), _records() if records is None else records,
                         Settings(size=(64, 48)), paper=PAPER)


def test_rows_pool_all_frames_of_the_sets_sequences():
    table = _results()["tables"]["volume"]
    t1 = np.concatenate([ERRORS["T1_w"], ERRORS["T1_j"]])
    for m in METHODS:
        assert table["Set2 T1"][m] == pytest.approx(SCALE[m] * np.sqrt(np.mean(t1 ** 2)))
        assert table["Set2 T2"][m] == pytest.approx(
            SCALE[m] * np.sqrt(np.mean(np.square(ERRORS["T2_wj"]))))
    assert table["Set2 T1"]["frames"] == 5 and table["Set2 T2"]["frames"] == 4


def test_selection_is_weighted_by_frames():
    sel = _results()["selection"]["volume"]
    assert sel["Set2 T1"]["M3"][0] == pytest.approx((2 * 1.0 + 3 * 0.5) / 5)
    assert sel["Set2 T1"]["M3"][1] is None  # no record has it
    assert sel["Set2 T2"]["M5"] == pytest.approx([0.25, 0.5])


def test_references_per_row_and_per_sequence():
    r = _results()
    t1 = np.concatenate([ERRORS["T1_w"], ERRORS["T1_j"]]) / 4
    assert r["reference"]["Set2 T1"] == pytest.approx(np.sqrt(np.mean(t1 ** 2)))
    assert r["reference_per_sequence"]["2"]["T2_wj"] == pytest.approx(
        np.sqrt(np.mean(np.square(ERRORS["T2_wj"]))) / 4)
    # the references are no method: they add no column and no per-sequence method entry
    assert set(r["per_sequence"]["volume"]["2"]["T1_w"]) == set(METHODS)
    assert "limits" in r and "Set2 T1" in r["limits"][0]


def test_per_sequence_and_targets_follow_the_records():
    r = _results()
    cell = r["per_sequence"]["volume"]["2"]["T1_j"]["M2"]
    assert cell["rms_mm"] == pytest.approx(2.5 * 30.0) and cell["frames"] == 3
    assert cell["selection_accuracy"] == pytest.approx(0.5)
    (target,) = r["targets"]
    assert target["row"] == "Set2 T2" and target["M5_lowest"]
    assert target["M5_below_M3_pct"] == pytest.approx(50.0)
    assert target["paper_M5_mm"] == pytest.approx(25.0)  # from the paper's table given
    assert r["sets"]["2"]["sequences"]["T2_wj"]["transitions"] == [[1, 3]]
    assert r["sets"]["2"]["training"] == {"walk": ["walk w.bvh [0, end)"],
                                          "jog": ["jog j.bvh [0, end)"]}


def test_other_protocols_records_are_not_pooled():
    other = [Record(**{**vars(r), "rms_mm": 1e6, "per_frame_mm": r.per_frame_mm * 100})
             for r in _records("loso")]
    assert _results(_records() + other)["tables"] == _results()["tables"]


def test_a_set_without_t2_has_no_t2_row():
    records = [r for r in _records() if r.t == "T1"]
    r = _results(records)
    assert set(r["tables"]["volume"]) == {"Set2 T1"} and set(r["reference"]) == {"Set2 T1"}
    assert r["targets"] == []


def test_markdown_shows_the_pooled_rows(tmp_path):
    r = to_jsonable(_results())
    md = format_markdown(r)
    row = r["tables"]["volume"]["Set2 T2"]
    assert (f"| Set2 T2 | {row['M1']:.1f} (9) | {row['M2']:.1f} (9) | {row['M3']:.1f} (9) | "
            f"{row['M4']:.1f} (9) | {row['M5']:.1f} (25) | 4 |") in md
    assert "| volume | 2 | T1_j | 3 |" in md
    with pytest.raises(ValueError, match="no 'tables'"):
        (tmp_path / "other.json").write_text("[1]")
        load_results(tmp_path / "other.json")


def _seeded(records: list[Record], factors: tuple[float, ...]) -> list[Record]:
    """Each method's record as pooled over seeds whose errors are the record's times each
    factor (the nearest pose as it is: it has no seed)."""
    out = []
    for r in records:
        if r.method not in METHODS:
            out.append(r)
            continue
        seeds = [Record(**{**vars(r), "per_frame_mm": r.per_frame_mm * f,
                           "rms_mm": r.rms_mm * f}) for f in factors]
        out.append(Record.pooled(seeds))
    return out


def test_pooled_seeds_are_the_rms_over_every_seeds_frames():
    a = Record(2, "T2_wj", "T2", "M5", "volume", np.array([3.0, np.nan, 1.0]), 2.236, 2, 1.0,
               0.5, {"walk": 3.0, "jog": 1.0}, "t.npz", "paper", "", 1)
    b = Record(**{**vars(a), "per_frame_mm": np.array([4.0, np.nan, 7.0]), "rms_mm": 5.7,
                  "selection_accuracy": 0.5, "selection_accuracy_away": None,
                  "per_action_rms_mm": {"walk": 4.0, "jog": 7.0}})
    p = Record.pooled([a, b])
    np.testing.assert_allclose(p.per_frame_mm, [np.sqrt(12.5), np.nan, 5.0])
    assert p.rms_mm == pytest.approx(np.sqrt((9 + 1 + 16 + 49) / 4))
    assert p.frames == 2 and p.no_model == 1 and p.track == "t.npz"
    assert p.selection_accuracy == pytest.approx(0.75) and p.selection_accuracy_away is None
    assert p.per_action_rms_mm == pytest.approx({"walk": np.sqrt(12.5), "jog": 5.0})
    assert len(p.seed_per_frame_mm) == 2
    assert Record.pooled([a]) is a
    with pytest.raises(ValueError, match="one sequence"):
        Record.pooled([a, Record(**{**vars(b), "method": "M4"})])


def test_seed_spread_per_row_and_its_table():
    factors = (1.0, 2.0, 0.5)
    r = _results(_seeded(_records(), factors))
    spread = {row: cells["seed_rms"] for row, cells in r["budget"]["paper"]["volume"].items()}
    t2 = np.sqrt(np.mean(np.square(ERRORS["T2_wj"])))
    for m in METHODS:
        assert spread["Set2 T2"][m] == pytest.approx([SCALE[m] * t2 * f for f in factors])
        # the table pools the seeds: its RMS is the root mean square of the seeds' RMS
        assert r["tables"]["volume"]["Set2 T2"][m] == pytest.approx(
            np.sqrt(np.mean(np.square(spread["Set2 T2"][m]))))
    md = format_markdown(to_jsonable(r))
    assert "### Seed spread, volume, paper protocol: RMS (mm) over 3 seeds" in md
    m5 = spread["Set2 T2"]["M5"]
    assert f"**{np.mean(m5):.1f} [{min(m5):.1f} - {max(m5):.1f}]** |" in md
    # the leave-one-subject-out rows get their own spread and table
    loso = _results(_seeded(_records() + _records("loso"), factors))["budget"]["loso"]["volume"]
    assert loso["Set2 T2"]["seed_rms"]["M5"] == pytest.approx(m5)
    assert "### Seed spread, volume, loso protocol" in format_markdown(to_jsonable(
        _results(_seeded(_records() + _records("loso"), factors))))
    # one seed: no spread table
    assert not any("seed_rms" in cells for cells in _results()["budget"]["paper"]["volume"].values())
    assert "Seed spread" not in format_markdown(to_jsonable(_results()))


def test_header_names_the_runs_filter_settings_and_pose_block():
    """A run with ``tracker`` settings or a pose block says so above its tables; a run with
    the defaults says neither."""
    plain = format_markdown(to_jsonable(_results()))
    assert "filter's settings" not in plain and "pose block: weight" not in plain
    meta = {"date": "d", "machine": {"node": "n"}, "quick": True, "timing": {},
            "settings": {"tracker": {"jump_share": 0.3, "estimate": "selected"},
                         "pose_weight": 1.0}}
    md = format_markdown(to_jsonable(build_results(meta, [_set()], _infos(), _records(),
                                                   Settings(size=(64, 48)), paper=PAPER)))
    assert ("The filter's settings other than the defaults: estimate = 'selected', "
            "jump_share = 0.3.") in md
    assert "The banks' pose block: weight 1." in md
