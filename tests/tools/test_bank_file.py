"""The bank folder (tools/io/bank_file.py): round trip, byte-identical earlier models on
add_action, hashes, versions, refused paths, concurrent writers."""

from __future__ import annotations

import hashlib
import json
import threading

import numpy as np
import pytest
import torch

from hulltrack.motion.bank import add_action, build_bank
from hulltrack.motion.gpdm import GPDMConfig
from hulltrack.tools.io.bank_file import (
    FORMAT_VERSION,
    MANIFEST,
    BankFormatError,
    load_bank,
    save_bank,
)
from tests.motion.tiny_banks import CONFIG, DIM, make_actions, path_features


@pytest.fixture(scope="module")
def actions():
    return make_actions()


@pytest.fixture(scope="module")
def bank3(actions):
    return build_bank(actions, "independent", path_feature_fn=path_features, gpdm_config=CONFIG)


def _hashes(folder) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.iterdir())
        if p.name != MANIFEST
    }


def test_save_load_round_trip(bank3, tmp_path):
    save_bank(bank3, tmp_path / "bank")
    assert [p.name for p in tmp_path.iterdir()] == ["bank"]  # no temp folder left
    loaded = load_bank(tmp_path / "bank", expect_feature_type="volume")
    assert (loaded.kind, loaded.feature_type, loaded.actions) == (
        bank3.kind,
        bank3.feature_type,
        bank3.actions,
    )
    assert loaded.paths == bank3.paths and loaded.portals == bank3.portals
    x = torch.as_tensor(np.random.default_rng(0).standard_normal((7, 6)))
    for a, b in zip(bank3.models, loaded.models):
        for f in ("dynamics_mean", "variance", "feature_mean", "pose_mean"):
            np.testing.assert_array_equal(
                getattr(a.gpdm, f)(x).numpy(), getattr(b.gpdm, f)(x).numpy()
            )
        for f in (
            "sample_action",
            "sample_frame",
            "sample_is_synthetic",
            "sample_path",
            "sample_path_index",
            "sample_other_model",
            "portal_target_model",
            "portal_target_latent",
        ):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.gpdm.seq_lengths == b.gpdm.seq_lengths
    f_raw = np.random.default_rng(1).standard_normal((3, DIM))
    np.testing.assert_array_equal(bank3.normalize(f_raw), loaded.normalize(f_raw))
    # saving the loaded bank into its own folder rewrites no model file
    before = {
        p.name: p.stat().st_mtime_ns for p in (tmp_path / "bank").iterdir() if p.name != MANIFEST
    }
    save_bank(loaded, tmp_path / "bank")
    assert before == {
        p.name: p.stat().st_mtime_ns for p in (tmp_path / "bank").iterdir() if p.name != MANIFEST
    }


def test_add_action_leaves_the_earlier_model_files_byte_identical(actions, tmp_path):
    bank2 = build_bank(
        actions[:2], "independent", path_feature_fn=path_features, gpdm_config=CONFIG
    )
    folder = tmp_path / "bank"
    save_bank(bank2, folder)
    old = _hashes(folder)
    old_portals = json.loads((folder / MANIFEST).read_text())["portals"]

    loaded = load_bank(folder)
    bank = add_action(loaded, actions[2], path_features, previous=actions[:2])
    save_bank(bank, folder)
    new = _hashes(folder)
    assert {k: new[k] for k in old} == old  # L2/L3: the earlier model files are byte-identical
    assert len(new) == len(old) + 2  # the new model's GPDM and sample files

    man = json.loads((folder / MANIFEST).read_text())
    assert man["actions"] == [a.name for a in actions]
    assert man["portals"][: len(old_portals)] == old_portals
    reverse = [p for p in man["portals"][len(old_portals):] if p["model"] < 2]
    assert reverse and all(p["target_model"] == 2 for p in reverse)
    again = load_bank(folder)
    for p in reverse:  # the untouched models gain portals through the manifest
        assert again.models[p["model"]].portal_target_model[p["sample"]] >= 0


def test_a_changed_model_is_rewritten_and_a_dropped_one_removed(actions, bank3, tmp_path):
    folder = tmp_path / "bank"
    save_bank(bank3, folder)
    other = build_bank(actions[:2], "independent", path_feature_fn=path_features,
                       gpdm_config=GPDMConfig(max_iter=3, num_threads=1))
    save_bank(other, folder)
    back = load_bank(folder)
    assert back.actions == [a.name for a in actions[:2]]
    for a, b in zip(other.models, back.models):
        assert torch.equal(a.gpdm.X, b.gpdm.X)
    assert not list(folder.glob("model_02_*"))  # the third model's files are gone


def test_format_version_and_feature_type_errors(bank3, tmp_path):
    folder = tmp_path / "bank"
    save_bank(bank3, folder)
    with pytest.raises(BankFormatError, match="shape-context"):
        load_bank(folder, expect_feature_type="shape-context")
    man = json.loads((folder / MANIFEST).read_text())
    man["format_version"] = FORMAT_VERSION + 1
    (folder / MANIFEST).write_text(json.dumps(man))
    with pytest.raises(BankFormatError, match="format version") as err:
        load_bank(folder)
    assert str(folder / MANIFEST) in str(err.value)
    man["format_version"] = FORMAT_VERSION
    (folder / MANIFEST).write_text(json.dumps(man))
    victim = folder / man["models"][1]["gpdm"]
    victim.write_bytes(victim.read_bytes() + b"x")
    with pytest.raises(BankFormatError, match="changed") as err:
        load_bank(folder)
    assert str(victim) in str(err.value)
    with pytest.raises(BankFormatError, match="no bank manifest"):
        load_bank(tmp_path / "nowhere")


def test_model_files_outside_the_bank_are_refused(bank3, tmp_path):
    """A manifest may not point at another bank's model: the hash it checks must be of the
    file it loads, and that file must be in the bank folder."""
    a, b = tmp_path / "a", tmp_path / "b"
    save_bank(bank3, a)
    save_bank(bank3, b)
    man = json.loads((a / MANIFEST).read_text())
    name = man["models"][0]["gpdm"]
    for target in (f"../b/{name}", str(b / name)):
        bad = json.loads(json.dumps(man))
        bad["models"][0]["gpdm"] = target
        bad["models"][0]["sha256"][target] = hashlib.sha256((b / name).read_bytes()).hexdigest()
        (a / MANIFEST).write_text(json.dumps(bad))
        with pytest.raises(BankFormatError, match="not a file of the bank folder"):
            load_bank(a)
    # the hash of another file than the one loaded does not vouch for it
    bad = json.loads(json.dumps(man))
    other = man["models"][1]["gpdm"]
    bad["models"][0]["gpdm"] = other
    bad["models"][0]["sha256"] = {man["models"][0]["samples"]:
                                  man["models"][0]["sha256"][man["models"][0]["samples"]],
                                  name: man["models"][0]["sha256"][name]}
    (a / MANIFEST).write_text(json.dumps(bad))
    with pytest.raises(BankFormatError, match="no sha256"):
        load_bank(a)
    (b / "link.gpdm").symlink_to(tmp_path / "a" / name)
    bad = json.loads((b / MANIFEST).read_text())
    bad["models"][0]["gpdm"] = "link.gpdm"
    bad["models"][0]["sha256"]["link.gpdm"] = man["models"][0]["sha256"][name]
    (b / MANIFEST).write_text(json.dumps(bad))
    with pytest.raises(BankFormatError, match="outside the bank folder"):
        load_bank(b)


def test_refuses_a_foreign_folder_and_leaves_no_temp_files(bank3, tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="holds no manifest.json"):
        save_bank(bank3, tmp_path / "x")
    (tmp_path / "empty").mkdir()
    save_bank(bank3, tmp_path / "empty")  # an empty folder is fine
    assert load_bank(tmp_path / "empty").actions == bank3.actions


def test_concurrent_writers_do_not_collide(bank3, tmp_path):
    """Two writers into one bank folder at once: unique temp names, so neither trips over the
    other's temp file (fixed temp names did) and none is left behind. (Which writer's sample
    file and manifest win is a race: one bank folder has one writer at a time.)"""
    folder = tmp_path / "bank"
    save_bank(bank3, folder)
    loaded = load_bank(folder)
    for m in loaded.models:  # force every model file to be rewritten by both writers
        m.report = {**m.report, "touched": True}
        m.gpdm.report = {**m.gpdm.report, "touched": True}
    errors = []

    def write():
        try:
            save_bank(loaded, folder)
        except Exception as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    threads = [threading.Thread(target=write) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]
    man = json.loads((folder / MANIFEST).read_text())
    assert all((folder / e[k]).is_file() for e in man["models"] for k in ("gpdm", "samples"))
