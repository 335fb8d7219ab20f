"""The one entry point for real mocap: any file of ../shared/data as a canonical Motion.

``load_mocap`` reads (``motion.bvh`` / ``motion.asf_amc``), handles the known defects of the
data (data README section 2), maps the clip onto the canonical 17-joint skeleton
(``motion.retarget``) and resamples it to the capture rate (``motion.resample``).
``load_cmu35_walkjog`` does the same for every clip of ``cmu35WalkJog.mat``.

Defects handled
---------------
- The inserted T-pose frame 0 of the motion-viewer CMU BVH files (MotionBuilder naming,
  subjects 2, 5, 7, 8, 9) is dropped; frame 0 of subject 131 and of Bandai Namco is real.
- All-zero frames (every channel exactly 0: 07_12 frame 1, 09_10 frames 1-4) are dropped with a
  :class:`MocapDefectWarning` naming the file and frames. The remaining rows keep their times,
  so resampling interpolates across the gap.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from hulltrack.motion.asf_amc import read_amc, read_asf
from hulltrack.motion.bvh import read_bvh
from hulltrack.motion.cmu_mat import clip_action, read_cmu35_walkjog
from hulltrack.motion.resample import resample
from hulltrack.motion.retarget import NAMING_BY_NAME, Naming, SourceMotion, detect_naming, retarget
from hulltrack.motion.skeleton import Motion, Skeleton

# action ids of the subject-13 label files (data README section 2b)
CMU13_ACTIONS = {1: "jumpjack", 2: "jog", 3: "squat", 4: "kneeraise", 5: "armcircle",
                 6: "twist", 7: "sidereach", 8: "box", 9: "updown", 10: "toetouch_onehand",
                 11: "sidebend", 12: "toetouch_twohands"}
CMU13_FRAMES_PER_LABEL = 12  # one label per 0.1 s of 120 fps AMC


class MocapDefectWarning(UserWarning):
    """A known defect of a mocap file was repaired (frames dropped)."""


def drop_defects(motion: SourceMotion, naming: Naming, source: str | Path,
                 drop_first: bool | None = None) -> SourceMotion:
    """Drop the inserted T-pose frame 0 (where the naming has one) and all-zero frames.

    Parameters
    ----------
    motion : SourceMotion
    naming : Naming
    source : the file, for the warning
    drop_first : bool, optional
        Override ``naming.drop_first_frame``.
    """
    keep = np.ones(len(motion), dtype=bool)
    first = naming.drop_first_frame if drop_first is None else drop_first
    if first and len(motion) and motion.frames[0] == 0:
        keep[0] = False
    zero = keep & np.all(motion.values == 0.0, axis=1)
    if np.any(zero):
        frames = ", ".join(str(int(f)) for f in motion.frames[zero])
        warnings.warn(f"{source}: dropping all-zero frames {frames}", MocapDefectWarning,
                      stacklevel=3)
        keep &= ~zero
    if not np.any(keep):
        raise ValueError(f"{source}: no frames left after dropping defects")
    return motion.select(keep)


def read_block_labels(path: str | Path, frames: np.ndarray,
                      frames_per_label: int = CMU13_FRAMES_PER_LABEL,
                      names: dict[int, str] = CMU13_ACTIONS) -> list[str]:
    """Per-frame action labels from a file of one action id per block of source frames.

    Parameters
    ----------
    path : the label file (whitespace-separated integer ids)
    frames : (T,) source frame numbers (0-based) to label
    """
    path = Path(path)
    try:
        ids = [int(v) for v in path.read_text().split()]
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a file of integer action ids ({exc})") from exc
    if not ids:
        raise ValueError(f"{path}: no labels")
    unknown = sorted(set(ids) - set(names))
    if unknown:
        raise ValueError(f"{path}: unknown action ids {unknown}")
    idx = np.minimum(np.asarray(frames) // frames_per_label, len(ids) - 1)
    if np.any(np.asarray(frames) // frames_per_label > len(ids)):
        raise ValueError(f"{path}: {len(ids)} labels cover {len(ids) * frames_per_label} "
                         f"frames, the clip has frame {int(np.max(frames))}")
    return [names[ids[i]] for i in idx]


def _subject(path: Path, naming: Naming) -> str:
    if naming.name == "bandai_namco":
        return "bandai_namco"
    return f"cmu_{path.stem.split('_')[0]}"


def _find_asf(amc: Path) -> Path:
    subject = amc.stem.split("_")[0]
    for cand in (amc.with_name(f"{subject}.asf"), amc.parent.parent / f"{subject}.asf"):
        if cand.is_file():
            return cand
    raise ValueError(f"{amc}: no ASF skeleton given and no {subject}.asf beside it; pass "
                     f"asf= (CMU subject 13 has none: 035/35.asf can stand in, data README 2b)")


def _finish(src: SourceMotion, naming: Naming, fps: float | None, skeleton: Skeleton | None,
            skeleton_name: str, labels: list[str] | None = None) -> Motion:
    ret = retarget(src, naming, skeleton=skeleton, skeleton_name=skeleton_name)
    motion = dataclasses.replace(ret.motion, labels=labels)
    target = src.fps if fps is None else fps
    gaps = len(src) > 1 and not np.all(np.diff(src.frames) == 1)
    if target == src.fps and not gaps:
        return motion
    return resample(motion, target, times=ret.times - ret.times[0])


def load_mocap(
    path: str | Path,
    asf: str | Path | None = None,
    fps: float | None = 30.0,
    *,
    clip: str | None = None,
    skeleton: Skeleton | None = None,
    drop_first_frame: bool | None = None,
) -> Motion:
    """Any real mocap file as a canonical Motion (metres, world z up, resampled).

    Parameters
    ----------
    path : a .bvh, an .amc (with its ASF), or cmu35WalkJog.mat (with ``clip``)
    asf : the ASF of an .amc (default ``<subject>.asf`` beside it) or of the .mat
    fps : frame rate of the result, 30 (the capture rate) by default; None keeps the source
        rate (still filling the gaps of dropped frames)
    clip : for the .mat, which clip (e.g. "35_01"); see ``load_cmu35_walkjog`` for all
    skeleton : reuse this canonical Skeleton instead of building one from the file
    drop_first_frame : override the naming's rule for the inserted T-pose frame 0

    Returns
    -------
    Motion
        Named after the file stem; its skeleton is named after the subject ("cmu_02",
        "cmu_35", "bandai_namco"). Subject-13 AMC files get per-frame action labels from the
        ``<stem>_labels_10fps.txt`` beside them.

    Raises
    ------
    ValueError
        Unsupported extension, unknown skeleton naming, and every read error of the readers
        (each names the file and the line or frame).
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".bvh":
        src = read_bvh(path)
        naming = detect_naming(src.skeleton.joints, path)
        src = drop_defects(src, naming, path, drop_first_frame)
        return _finish(src, naming, fps, skeleton, _subject(path, naming))
    if ext == ".amc":
        asf_path = Path(asf) if asf is not None else _find_asf(path)
        src = read_amc(path, read_asf(asf_path))
        naming = NAMING_BY_NAME["cmu_acclaim"]
        detect_naming(src.skeleton.joints, asf_path)  # a clear error for a non-CMU ASF
        src = drop_defects(src, naming, path, drop_first_frame)
        label_file = path.with_name(f"{path.stem}_labels_10fps.txt")
        labels = read_block_labels(label_file, src.frames) if label_file.is_file() else None
        return _finish(src, naming, fps, skeleton, f"cmu_{asf_path.stem}", labels)
    if ext == ".mat":
        names = list(read_cmu35_walkjog(path, asf))
        if clip is None or clip not in names:
            raise ValueError(f"{path}: a .mat holds {len(names)} clips; pass clip= one of "
                             f"{', '.join(names)} (or call load_cmu35_walkjog)")
        return load_cmu35_walkjog(path, asf, fps=fps, clips=[clip])[clip]
    raise ValueError(f"{path}: unsupported mocap file type {ext!r} (.bvh, .amc, .mat)")


def load_cmu35_walkjog(
    mat_path: str | Path,
    asf_path: str | Path | None = None,
    fps: float | None = 30.0,
    clips: list[str] | None = None,
) -> dict[str, Motion]:
    """Every clip of cmu35WalkJog.mat as a canonical Motion.

    Parameters
    ----------
    mat_path : cmu35WalkJog.mat
    asf_path : 35.asf (default: beside the .mat)
    fps : frame rate of the result (the .mat is 30 fps)
    clips : only these clips (ValueError for a name the .mat does not hold)

    Returns
    -------
    dict clip name ("35_01" ...) -> Motion, the 31 training clips then the 2 test clips
    (35_18, 35_29), all on one skeleton ("cmu_35"), labelled "walk" or "jog" per frame.
    """
    src = read_cmu35_walkjog(mat_path, asf_path)
    if clips is not None:
        unknown = [c for c in clips if c not in src]
        if unknown:
            raise ValueError(f"{mat_path}: no clips {', '.join(unknown)}")
        src = {c: src[c] for c in clips}
    naming = NAMING_BY_NAME["cmu_acclaim"]
    out: dict[str, Motion] = {}
    skeleton = None
    for name, clip in src.items():
        if skeleton is None:
            detect_naming(clip.skeleton.joints, clip.skeleton.name)
        motion = _finish(clip, naming, fps, skeleton, "cmu_35", [clip_action(name)] * len(clip))
        skeleton = motion.skeleton  # one subject: build its skeleton once
        out[name] = motion
    return out
