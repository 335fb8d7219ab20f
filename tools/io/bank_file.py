"""The bank folder: a ``ModelBank`` (motion/bank) on disk.

Files
-----
``manifest.json``: ``format_version``, ``kind``, ``feature_type``, ``actions``, ``normalizer``,
``codebook``, ``settings``, ``paths``, ``portals`` (``ModelBank.to_dict()`` less the models) and
``models``: per model its ``name``, the file names ``gpdm`` and ``samples``, their ``sha256``,
``n_samples`` and the training ``report``. Per model k: ``model_<k>_<name>.gpdm``
(gpdm_file.py) and ``model_<k>_<name>.samples.npz`` (the sample arrays
``records.SAMPLE_FIELDS``, ``pairs`` and ``has_pairs``, uncompressed).

Writing (``save_bank``)
-----------------------
Into a folder that holds a bank: a model whose files there (its own file names, unchanged
since that manifest was written) hold what the model holds is left untouched, byte for
byte (``add_action``'s promise for the earlier models); the others are written, each file
atomically, and the manifest is replaced last; model files the new manifest no longer lists
are removed. Into a new or empty folder: everything is written into a temp folder beside it,
which is renamed into place. All writes go through ``atomic`` (unique temp names, so that
concurrent writers cannot collide) and JSON through ``jsonio``.

Reading (``load_bank``)
-----------------------
Every model file must be a plain file name inside the bank folder, and it is checked against
its sha256 in the manifest before it is read (each file is read once: the bytes that are
hashed are the bytes that are loaded).
"""

from __future__ import annotations

import hashlib
import io
import math
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hulltrack.motion.bank.records import SAMPLE_FIELDS, ModelBank
from hulltrack.motion.gpdm import GPDM
from hulltrack.motion.registry import BANK_KINDS, FEATURE_TYPES
from hulltrack.tools.io.atomic import atomic_dir, write_bytes
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.gpdm_file import file_dict, gpdm_bytes, gpdm_from_bytes
from hulltrack.tools.io.jsonio import JSONFileError, read_json, write_json

__all__ = ["FORMAT_VERSION", "MANIFEST", "BankFormatError", "load_bank", "save_bank"]

FORMAT_VERSION = 1
MANIFEST = "manifest.json"


class BankFormatError(UserError):
    """A bank folder that cannot be read as this version / feature type of bank."""


# --------------------------------------------------------------------------------- writing
def save_bank(bank: ModelBank, directory: str | Path) -> Path:
    """Write ``bank`` to ``directory`` (module docstring); returns the folder.

    Raises
    ------
    ValueError
        ``directory`` is a file, or a non-empty folder that holds no bank manifest.
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise UserError(f"{d}: not a folder")
    manifest = d / MANIFEST
    if d.exists() and any(d.iterdir()) and not manifest.is_file():
        raise UserError(
            f"{d}: folder is not empty and holds no {MANIFEST}; refusing to write a bank there"
        )
    state = bank.to_dict()
    stems = [f"model_{k:02d}_{_safe(m['name'])}" for k, m in enumerate(state["models"])]

    models = list(zip(bank.models, state["models"], stems))
    if manifest.is_file():
        kept = _unchanged_files(d, manifest)
        entries = []
        for model, plain, stem in models:
            files = kept.get(stem)
            if files is None or not _same_model(d, files, model.gpdm, plain):
                files = _write_model_files(d, stem, model.gpdm, plain)
            entries.append(_entry(plain, files))
        write_json(manifest, _manifest(state, entries), indent=1)
        listed = {n for e in entries for n in (e["gpdm"], e["samples"])}
        for p in d.glob("model_*"):
            if p.name not in listed and p.name.endswith((".gpdm", ".samples.npz")):
                p.unlink()
        return d

    with atomic_dir(d) as tmp:
        entries = [_entry(plain, _write_model_files(tmp, stem, model.gpdm, plain))
                   for model, plain, stem in models]
        write_json(tmp / MANIFEST, _manifest(state, entries), indent=1)
    return d


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _sample_arrays(model: dict[str, Any]) -> dict[str, np.ndarray]:
    """The arrays of a model's sample file, in file order."""
    pairs = model["pairs"]
    return {
        **{f: model[f] for f in SAMPLE_FIELDS},
        "pairs": pairs if pairs is not None else np.zeros((0, 2), np.int64),
        "has_pairs": np.array(pairs is not None),
    }


def _samples_bytes(model: dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **_sample_arrays(model))
    return buf.getvalue()


def _write_model_files(folder: Path, stem: str, gpdm: GPDM,
                       model: dict[str, Any]) -> dict[str, Any]:
    """The GPDM and sample files of one model (each atomically); their names and hashes."""
    names = {"gpdm": f"{stem}.gpdm", "samples": f"{stem}.samples.npz"}
    data = {"gpdm": gpdm_bytes(gpdm), "samples": _samples_bytes(model)}
    for key, name in names.items():
        write_bytes(folder / name, data[key])
    return {**names, "sha256": {names[k]: _sha256(data[k]) for k in names}}


def _unchanged_files(d: Path, manifest: Path) -> dict[str, dict[str, Any]]:
    """Per model stem, the file entry of the folder's manifest whose files are there as that
    manifest recorded them (same sha256); the others are rewritten."""
    try:
        old = read_json(manifest, "bank manifest")
        entries = old["models"]
    except (JSONFileError, KeyError, TypeError):
        return {}
    kept = {}
    for e in entries if isinstance(entries, list) else []:
        try:
            names = {"gpdm": e["gpdm"], "samples": e["samples"]}
            digests = {names[k]: e["sha256"][names[k]] for k in names}
        except (KeyError, TypeError):
            continue
        if not (isinstance(names["gpdm"], str) and names["gpdm"].endswith(".gpdm")):
            continue
        stem = names["gpdm"][: -len(".gpdm")]
        if names["samples"] != f"{stem}.samples.npz":
            continue
        if all(_plain_name(n) and (d / n).is_file() and _sha256((d / n).read_bytes()) == h
               for n, h in digests.items()):
            kept[stem] = {**names, "sha256": digests}
    return kept


def _same_model(d: Path, files: dict[str, Any], gpdm: GPDM, model: dict[str, Any]) -> bool:
    """True when the model's files in ``d`` hold exactly this model (its GPDM state and its
    sample arrays)."""
    try:
        on_disk = gpdm_from_bytes((d / files["gpdm"]).read_bytes(), d / files["gpdm"])
        with np.load(d / files["samples"]) as z:
            samples = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile):  # an unreadable file is rewritten
        return False
    if not _same(file_dict(on_disk), file_dict(gpdm)):
        return False
    arrays = _sample_arrays(model)
    return samples.keys() == arrays.keys() and all(
        samples[k].dtype == np.asarray(v).dtype and np.array_equal(samples[k], v)
        for k, v in arrays.items())


def _same(a: Any, b: Any) -> bool:
    """Equal values: tensors of one dtype and equal entries, lists and tuples alike (a file
    reads tuples back as lists), NaN equal to NaN."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor)
                and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b))
    if isinstance(a, dict) or isinstance(b, dict):
        return (isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys()
                and all(_same(a[k], b[k]) for k in a))
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return (isinstance(a, (list, tuple)) and isinstance(b, (list, tuple))
                and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b)))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _entry(model: dict[str, Any], files: dict[str, Any]) -> dict[str, Any]:
    return {
        "name": model["name"],
        **files,
        "n_samples": len(model["sample_action"]),
        "report": model["report"],
    }


def _manifest(state: dict[str, Any], entries: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "format_version": FORMAT_VERSION,
        **{k: state[k] for k in ("kind", "feature_type", "actions", "normalizer", "codebook",
                                 "settings", "paths", "portals")},
        "models": entries,
    }


# --------------------------------------------------------------------------------- reading
def load_bank(directory: str | Path, expect_feature_type: str | None = None) -> ModelBank:
    """Read a bank written by ``save_bank``.

    Raises
    ------
    BankFormatError
        Missing or unreadable manifest, another format version, another feature type than
        ``expect_feature_type``, a model file outside the bank folder, missing, or changed
        since it was saved (the message names the file).
    """
    d = Path(directory)
    mpath = d / MANIFEST
    try:
        man = read_json(mpath, "bank manifest")
    except FileNotFoundError:
        raise BankFormatError(f"{mpath}: no bank manifest here") from None
    except (OSError, JSONFileError) as exc:
        raise BankFormatError(f"{mpath}: unreadable bank manifest ({exc})") from exc
    if not isinstance(man, dict):
        raise BankFormatError(f"{mpath}: not a bank manifest")
    version = man.get("format_version")
    if version != FORMAT_VERSION:
        raise BankFormatError(
            f"{mpath}: bank format version {version!r}, this hulltrack reads version "
            f"{FORMAT_VERSION}; retrain the bank"
        )
    ftype = man.get("feature_type")
    if expect_feature_type is not None and ftype != expect_feature_type:
        raise BankFormatError(
            f"{mpath}: bank was trained on {ftype!r} features, expected {expect_feature_type!r}"
        )
    kind = man.get("kind")
    if kind not in BANK_KINDS or ftype not in FEATURE_TYPES:
        raise BankFormatError(f"{mpath}: unknown bank kind {kind!r} or feature type {ftype!r}")
    try:
        entries = man["models"]
        models = [_load_model(d, mpath, entry) for entry in entries]
        state = {**man, "models": models}
        return ModelBank.from_dict(state)
    except KeyError as exc:
        raise BankFormatError(f"{mpath}: manifest lacks {exc}") from None
    except (ValueError, TypeError) as exc:
        if isinstance(exc, BankFormatError):
            raise
        raise BankFormatError(f"{mpath}: {exc}") from exc


def _plain_name(name: Any) -> bool:
    """A file name of the bank folder itself: no folder part, no '..', no absolute path."""
    return (isinstance(name, str) and name not in ("", ".", "..")
            and Path(name).name == name and "/" not in name and "\\" not in name)


def _read_verified(d: Path, mpath: Path, entry: dict[str, Any], key: str) -> tuple[Path, bytes]:
    """The bytes of the model file ``entry[key]``, checked against its sha256 entry."""
    name = entry[key]
    if not _plain_name(name):
        raise BankFormatError(
            f"{mpath}: model file {name!r} is not a file of the bank folder; refusing it"
        )
    path = d / name
    if path.resolve().parent != d.resolve():
        raise BankFormatError(f"{path}: leads outside the bank folder; refusing it")
    digest = (entry.get("sha256") or {}).get(name)
    if not isinstance(digest, str):
        raise BankFormatError(f"{mpath}: no sha256 for the model file {name!r}")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise BankFormatError(f"{path}: model file listed in the manifest is missing") from None
    if _sha256(data) != digest:
        raise BankFormatError(f"{path}: file changed since the bank was saved (sha256 mismatch)")
    return path, data


def _load_model(d: Path, mpath: Path, entry: dict[str, Any]) -> dict[str, Any]:
    """One model's ``ActionModel.to_dict()`` from its files."""
    gpath, gdata = _read_verified(d, mpath, entry, "gpdm")
    spath, sdata = _read_verified(d, mpath, entry, "samples")
    gpdm = gpdm_from_bytes(gdata, gpath)
    try:
        with np.load(io.BytesIO(sdata)) as z:
            info = {k: z[k] for k in z.files}
        samples = {f: info[f].astype(dtype) for f, dtype in SAMPLE_FIELDS.items()}
        pairs = info["pairs"].astype(np.int64) if bool(info["has_pairs"]) else None
    except (OSError, ValueError, KeyError) as exc:
        raise BankFormatError(f"{spath}: unreadable sample file ({exc})") from exc
    n = len(samples["sample_action"])
    if gpdm.n_frames != n or any(len(v) != n for v in samples.values()):
        raise BankFormatError(
            f"{spath}: {n} samples but {gpath} has {gpdm.n_frames} latent points"
        )
    return {
        "name": entry["name"],
        "gpdm": gpdm.to_dict(),
        **samples,
        "pairs": pairs,
        "report": dict(entry.get("report") or {}),
    }
