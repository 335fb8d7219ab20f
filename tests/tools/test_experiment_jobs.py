"""The experiment on Dask (issue 15 section 2): one graph per set, and the same seeds give
the same tables with one job (in this process) and with two worker processes."""

from __future__ import annotations

import re
import shutil

import pytest

from hulltrack.tools.experiment import run as experiment_run
from hulltrack.tools.experiment.jobs import Workers
from hulltrack.tools.experiment.sets import SPEC_FILE, load_spec


def _slow_square(x: int, *_: object) -> int:
    return x * x


def test_jobs_wait_for_what_they_are_submitted_after():
    with Workers(2) as w:
        a = w.submit(_slow_square, 3)
        b = w.submit(_slow_square, 4, after=[a])
        assert w.gather([b, a]) == [16, 9]
    ran = []
    with Workers(1) as w:  # no cluster: a job runs when gathered, after what it waits for
        a = w.submit(ran.append, "a")
        b = w.submit(ran.append, "b", after=[a])
        assert not w.parallel and ran == []
        w.gather([b])
        assert ran == ["a", "b"]
        with pytest.raises(ZeroDivisionError):
            w.map(divmod, [(1, 0), (2, 1)])


def _tiny_spec(tmp_path):
    """sets.toml with a tiny quick variant: Set 2, one feature, one clip per action, 20
    frames, 64x48 images, 30 particles, 5 L-BFGS iterations."""
    text = SPEC_FILE.read_text()
    quick = {"train_clips": 1, "train_frames": 20, "t1_frames": 20, "t2_sequences": 1,
             "t2_clips": 2, "t2_frames": 25}
    for key, value in quick.items():
        text, n = re.subn(rf"(?m)^{key} = \d+", f"{key} = {value}", text, count=1)
        assert n == 1, key
    text, n = re.subn(r"(?ms)^\[quick\.settings\].*?(?=^\[)",
                      '[quick.settings]\nsize = [64, 48]\nparticles = 30\niters = 5\n'
                      'track_seeds = 1\n'
                      'features = ["volume"]\n\n', text, count=1)
    assert n == 1
    path = tmp_path / "sets.toml"
    path.write_text(text)
    return load_spec(path)


@pytest.mark.slow
def test_same_tables_whatever_the_number_of_workers(shared_data, tmp_path):
    """The two-worker run reuses the one-job run's rendered and described captures (they
    are cached by their spec; rendering is seeded per capture): what runs on the workers
    is the banks, the tracks and the floors, the steps the graph makes parallel."""
    spec = _tiny_spec(tmp_path)
    results = {}
    for jobs in (1, 2):
        if jobs == 2:
            shutil.copytree(tmp_path / "jobs1" / "captures", tmp_path / "jobs2" / "captures")
        results[jobs] = experiment_run.run_experiment(
            shared_data, tmp_path / f"jobs{jobs}", quick=True, sets=[2], progress=False,
            protocol="paper", jobs=jobs, spec_file=spec.path)
    one, two = results[1], results[2]
    assert one["meta"]["spec"] == str(spec.path)
    assert one["meta"]["jobs"] == 1 and two["meta"]["jobs"] == 2
    for key in ("tables", "selection", "per_sequence", "reference", "budget"):
        assert one.get(key) == two.get(key), key
    assert one["tables"]["volume"]  # something was tracked


def test_jobs_run_on_the_cluster_of_a_scheduler_address():
    # experiment --scheduler: the same Workers, attached through open_client as batch is
    from hulltrack.tools.batch.cluster import open_client

    with open_client(workers=1) as client:
        address = client.scheduler_info()["address"]
        with Workers(1, scheduler=address) as w:
            assert w.parallel
            a = w.submit(_slow_square, 3)
            assert w.gather([w.submit(_slow_square, 4, after=[a]), a]) == [16, 9]
            with pytest.raises(ZeroDivisionError):
                w.map(divmod, [(1, 0)])


def test_experiment_scheduler_option_reaches_the_run(monkeypatch, tmp_path):
    from hulltrack.tools import commands
    from hulltrack.tools.cli import main

    seen = {}
    monkeypatch.setattr(commands, "run_experiment", lambda **kw: seen.update(kw))
    assert main(["experiment", "--quick", "--out", str(tmp_path), "--scheduler",
                 "tcp://head:8786"]) == 0
    assert seen["scheduler"] == "tcp://head:8786" and seen["jobs"] == 2
    assert main(["experiment", "--quick", "--out", str(tmp_path)]) == 0
    assert seen["scheduler"] is None and seen["track_seeds"] is None
    assert main(["experiment", "--quick", "--out", str(tmp_path), "--seeds", "3"]) == 0
    assert seen["track_seeds"] == 3


def test_run_experiment_hands_the_scheduler_to_its_workers(shared_data, tmp_path, monkeypatch):
    made = []

    class Stop(Exception):
        pass

    def workers(jobs, scheduler=None):
        made.append((jobs, scheduler))
        raise Stop

    monkeypatch.setattr(experiment_run, "Workers", workers)
    with pytest.raises(Stop):
        experiment_run.run_experiment(shared_data, tmp_path / "out", quick=True, sets=[2],
                                      progress=False, protocol="paper", jobs=2,
                                      scheduler="tcp://head:8786")
    assert made == [(2, "tcp://head:8786")]


@pytest.mark.slow
def test_several_seeds_pool_and_keep_the_first_seeds_tracks(shared_data, tmp_path):
    """--seeds 2: every track is run with the run's seed and the next; the seed-0 tracks are
    those of a one-seed run (their rows' first spread value is its RMS), the tables pool the
    two, and the second seed's track files sit beside the first's."""
    spec = _tiny_spec(tmp_path)
    kw = {"quick": True, "sets": [2], "progress": False, "protocol": "paper", "jobs": 1,
          "spec_file": spec.path}
    one = experiment_run.run_experiment(shared_data, tmp_path / "one", **kw)
    shutil.copytree(tmp_path / "one" / "captures", tmp_path / "two" / "captures")
    two = experiment_run.run_experiment(shared_data, tmp_path / "two", track_seeds=2, **kw)
    assert two["meta"]["settings"]["track_seeds"] == 2
    assert not any("seed_rms" in c for c in one["budget"]["paper"]["volume"].values())
    spread = {row: c["seed_rms"] for row, c in two["budget"]["paper"]["volume"].items()}
    for row, cells in one["tables"]["volume"].items():
        for m in ("M1", "M2", "M3", "M4", "M5"):
            first, second = spread[row][m]
            assert first == pytest.approx(cells[m], rel=1e-9)
            assert two["tables"]["volume"][row][m] == pytest.approx(
                ((first ** 2 + second ** 2) / 2) ** 0.5, rel=1e-9)
    assert any(a != b for cells in spread.values() for a, b in cells.values())
    m5 = sorted(p.name for p in (tmp_path / "two" / "tracks").rglob("M5*.npz"))
    assert "M5.npz" in m5 and "M5_seed1.npz" in m5
    assert "Seed spread, volume" in (tmp_path / "two" / "tables.md").read_text()


def test_the_runs_tracker_settings_reach_every_track_and_the_feature_optimum(monkeypatch,
                                                                            tmp_path):
    """``[settings] tracker``: the methods' and the oracle's tracks are made with those
    TrackerConfig fields, and the budget's feature optimum with the same Eq. 1."""
    from hulltrack.tools.experiment.sets import Settings
    from hulltrack.tools.pipeline import ReconSettings

    seen = {}

    def fake_track(capture, bank, **kw):
        seen["track"] = kw.get("tracker")
        raise RuntimeError("stop")  # the wiring is all this test needs

    monkeypatch.setattr(experiment_run, "track", fake_track)
    settings = Settings(particles=30, tracker=(("jump_share", 0.3), ("sharpness", 1.0)))
    ctx = experiment_run._Ctx(settings, ReconSettings(), load_spec().studio, False)
    with pytest.raises(RuntimeError, match="stop"):
        experiment_run._track(ctx, tmp_path / "cap", tmp_path / "bank", "M5", tmp_path / "t.npz")
    assert seen["track"] == {"jump_share": 0.3, "sharpness": 1.0}
    default = experiment_run._Ctx(Settings(particles=30), ReconSettings(), load_spec().studio,
                                  False)
    with pytest.raises(RuntimeError, match="stop"):
        experiment_run._track(default, tmp_path / "cap", tmp_path / "bank", "M5",
                              tmp_path / "t.npz")
    assert seen["track"] is None

    def fake_optimum(bank, raw, motion, labels, config=None):
        seen["optimum"] = config
        raise RuntimeError("stop")

    monkeypatch.setattr(experiment_run, "feature_optimum_mm", fake_optimum)
    monkeypatch.setattr(experiment_run, "load_bank", lambda p: None)
    monkeypatch.setattr(experiment_run, "model_floor_mm", lambda b, m, lab: None)
    monkeypatch.setattr(experiment_run, "capture_features", lambda *a, **k: (None, None, None))
    monkeypatch.setattr(experiment_run.Capture, "open",
                        staticmethod(lambda p: type("C", (), {"motion": lambda self: None})()))
    with pytest.raises(RuntimeError, match="stop"):
        experiment_run._model_floor(ctx, tmp_path / "bank", tmp_path / "cap", ("walk",))
    assert seen["optimum"].sharpness == 1.0 and seen["optimum"].jump_share == 0.3
    assert seen["optimum"].eq1_weights == (0.5, 0.5)
