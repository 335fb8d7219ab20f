"""N. Lawrence's ``cmu35WalkJog.mat`` (GPmat): 33 subject-35 clips as one joint-angle matrix.

``Y`` (2644 x 62) holds the training frames and ``Ytest`` (169 x 62) the test frames, every 4th
AMC frame (30 fps), in ASF channel order (``motion.asf_amc``); ``lbls`` (2644 x 31) and
``lblstest`` (169 x 2) say, one-hot, which clip every row comes from. The clip names come from
``cmu35WalkJog_index.csv`` beside the .mat when it is there, else from GPmat's
``lvmLoadData('cmu35WalkJog')`` order (data README section 1).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import scipy.io

from hulltrack.motion.asf_amc import read_asf
from hulltrack.motion.retarget import SourceMotion, SourceSkeleton, decode_channels

MAT_FPS = 30.0
# GPmat datasets/lvmLoadData.m, case 'cmu35WalkJog'
TRAIN_CLIPS = tuple(f"35_{i:02d}" for i in (*range(1, 18), *range(19, 27), 28, *range(30, 35)))
TEST_CLIPS = ("35_18", "35_29")
_JOG = {"35_17", "35_18", *(f"35_{i}" for i in range(19, 27))}


def clip_action(clip: str) -> str:
    """The action of a subject-35 clip of the .mat: "walk" or "jog" (CMU: "run/jog")."""
    return "jog" if clip in _JOG else "walk"


def _clip_names(mat_path: Path, index_csv: str | Path | None) -> dict[str, tuple[str, ...]]:
    path = Path(index_csv) if index_csv is not None else mat_path.with_name(
        mat_path.stem + "_index.csv")
    if not path.is_file():
        if index_csv is not None:
            raise ValueError(f"{path}: clip index not found")
        return {"Y": TRAIN_CLIPS, "Ytest": TEST_CLIPS}
    names: dict[str, dict[int, str]] = {"Y": {}, "Ytest": {}}
    with path.open(newline="") as fh:
        for ln, rec in enumerate(csv.DictReader(fh), start=2):
            try:
                names[rec["matrix"]][int(rec["label_column"])] = rec["clip"]
            except (KeyError, ValueError) as exc:
                raise ValueError(f"{path}: line {ln}: bad clip index row ({exc})") from None
    out = {}
    for key, cols in names.items():
        if sorted(cols) != list(range(len(cols))):
            raise ValueError(f"{path}: label columns of {key} are not 0..{len(cols) - 1}")
        out[key] = tuple(cols[i] for i in range(len(cols)))
    return out


def read_cmu35_walkjog(
    mat_path: str | Path,
    asf_path: str | Path | None = None,
    index_csv: str | Path | None = None,
) -> dict[str, SourceMotion]:
    """The .mat split into its clips, each decoded with the ASF (source level).

    Parameters
    ----------
    mat_path : path of cmu35WalkJog.mat
    asf_path : path of 35.asf; by default ``35.asf`` beside the .mat
    index_csv : path of the clip index; by default ``<mat stem>_index.csv`` beside the .mat

    Returns
    -------
    dict clip name -> SourceMotion at 30 fps (training clips first, then the two test clips);
    ``frames`` count the rows of the clip (0, 1, ...), i.e. every 4th AMC frame.

    Raises
    ------
    ValueError
        Naming the file and the matrix or row: missing matrices, a channel count that is not the
        ASF's, labels that are not one-hot, a clip whose rows are not contiguous.
    """
    mat_path = Path(mat_path)
    src = str(mat_path)
    asf = Path(asf_path) if asf_path is not None else mat_path.with_name("35.asf")
    skel: SourceSkeleton = read_asf(asf)
    try:
        mat = scipy.io.loadmat(mat_path)
    except (OSError, ValueError, NotImplementedError) as exc:
        raise ValueError(f"{src}: cannot load ({exc})") from exc
    names = _clip_names(mat_path, index_csv)
    out: dict[str, SourceMotion] = {}
    for ykey, lkey in (("Y", "lbls"), ("Ytest", "lblstest")):
        if ykey not in mat or lkey not in mat:
            raise ValueError(f"{src}: matrices {ykey!r} and {lkey!r} are required")
        y = np.asarray(mat[ykey], dtype=np.float64)
        lab = np.asarray(mat[lkey])
        if y.ndim != 2 or y.shape[1] != skel.n_columns:
            raise ValueError(f"{src}: {ykey} is {y.shape}; {asf} has {skel.n_columns} channels")
        if lab.shape != (len(y), len(names[ykey])):
            raise ValueError(f"{src}: {lkey} is {lab.shape}, expected "
                             f"({len(y)}, {len(names[ykey])}) for the clip index")
        bad = np.flatnonzero((lab.sum(axis=1) != 1) | ~np.all((lab == 0) | (lab == 1), axis=1))
        if bad.size:
            raise ValueError(f"{src}: {lkey} row {bad[0]} is not one-hot")
        bad = np.flatnonzero(~np.all(np.isfinite(y), axis=1))
        if bad.size:
            raise ValueError(f"{src}: {ykey} row {bad[0]} has NaN or infinite values")
        clip_of = lab.argmax(axis=1)
        whole = decode_channels(skel, y, MAT_FPS, ykey)  # once per matrix, then split
        for c, clip in enumerate(names[ykey]):
            rows = np.flatnonzero(clip_of == c)
            if rows.size == 0:
                raise ValueError(f"{src}: clip {clip} ({lkey} column {c}) has no rows")
            if rows[-1] - rows[0] + 1 != rows.size:
                raise ValueError(f"{src}: rows of clip {clip} in {ykey} are not contiguous "
                                 f"(from row {rows[0]})")
            out[clip] = dataclasses.replace(whole.select(rows), frames=np.arange(rows.size),
                                            name=clip)
    return out
