"""Acclaim ASF/AMC reader (CMU subject 35, and subject 13's AMC with 35.asf as a stand-in).

The ASF is converted into a BVH-style :class:`~motion.retarget.SourceSkeleton`: one joint at
the *start* of every bone (where that bone's rotation acts), named after the bone, plus an end
joint ``<bone>_end`` at the tip of every leaf bone; the root joint is ``root``. Following the
Acclaim spec (and CMU's own viewer), with all rest frames aligned with the ASF axes:

- a bone's rest vector is ``length * direction`` (ASF axes, direction normalized), scaled by
  ``:units length``
  (``length 0.45`` means 1 unit = 1/0.45 inch = 0.05644 m);
- its local rotation is ``C M C^-1``, where ``C`` is the bone's ``axis`` rotation and ``M``
  the AMC rotation, both composed extrinsically in the listed order (``rx ry rz``: M = Rz Ry Rx);
- AMC/.mat frame rows are in ASF channel order: the root's ``order`` first, then the bones in
  ``:bonedata`` order, each with its ``dof`` list (62 channels for CMU).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hulltrack.motion.retarget import Y_UP_TO_WORLD, SourceMotion, SourceSkeleton, decode_channels

_DOF = {"rx": "Xrotation", "ry": "Yrotation", "rz": "Zrotation",
        "tx": "Xposition", "ty": "Yposition", "tz": "Zposition"}


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from exc


def _floats(tokens: list[str], n: int, src: str, ln: int, what: str) -> list[float]:
    if len(tokens) < n:
        raise ValueError(f"{src}: line {ln}: {what} needs {n} numbers, got {len(tokens)}")
    try:
        vals = [float(t) for t in tokens[:n]]
    except ValueError:
        raise ValueError(f"{src}: line {ln}: {what}: non-numeric value") from None
    if not all(np.isfinite(vals)):
        raise ValueError(f"{src}: line {ln}: {what}: NaN or infinite value")
    return vals


def _axis_order(token: str, src: str, ln: int) -> str:
    """An axis order such as XYZ (three distinct axes), checked where it is read."""
    order = token.upper()
    if len(order) != 3 or set(order) != set("XYZ"):
        raise ValueError(f"{src}: line {ln}: axis order {token!r} is not a permutation of XYZ")
    return order


def read_asf(path: str | Path) -> SourceSkeleton:
    """Read an Acclaim skeleton file into a SourceSkeleton (metres, source Y-up axes).

    Raises
    ------
    ValueError
        Naming the file and line: unknown units, a bone without name/direction/length, an
        unsupported dof, a hierarchy naming unknown bones or not reaching every bone.
    """
    path = Path(path)
    src = str(path)
    lines = _read_lines(path)
    section = None
    length_unit, angle_deg = 1.0, True
    root = {"order": ["TX", "TY", "TZ", "RX", "RY", "RZ"], "axis": "XYZ",
            "position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0]}
    bones: list[dict] = []
    bone: dict | None = None
    children: dict[str, list[str]] = {}
    for i, raw in enumerate(lines):
        ln = i + 1
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.split()
        if tok[0].startswith(":"):
            section = tok[0][1:].lower()
            continue
        key = tok[0].lower()
        if section == "units":
            if key == "length":
                length_unit = _floats(tok[1:], 1, src, ln, "length unit")[0]
                if not length_unit > 0:
                    raise ValueError(f"{src}: line {ln}: length unit must be positive")
            elif key == "angle":
                if len(tok) < 2 or tok[1].lower() not in ("deg", "rad"):
                    raise ValueError(f"{src}: line {ln}: angle unit must be deg or rad")
                angle_deg = tok[1].lower() == "deg"
        elif section == "root":
            if key == "order":
                root["order"] = [t.upper() for t in tok[1:]]
            elif key == "axis":
                root["axis"] = _axis_order(tok[1] if len(tok) > 1 else "XYZ", src, ln)
            elif key in ("position", "orientation"):
                root[key] = _floats(tok[1:], 3, src, ln, key)
        elif section == "bonedata":
            if key == "begin":
                bone = {"line": ln, "dof": [], "axis": [0.0, 0.0, 0.0], "axis_order": "XYZ"}
            elif key == "end":
                if bone is None:
                    raise ValueError(f"{src}: line {ln}: 'end' without 'begin'")
                for need in ("name", "direction", "length"):
                    if need not in bone:
                        raise ValueError(f"{src}: line {bone['line']}: bone without {need}")
                bones.append(bone)
                bone = None
            elif bone is None:
                raise ValueError(f"{src}: line {ln}: {tok[0]!r} outside a bone block")
            elif key == "name":
                if len(tok) < 2:
                    raise ValueError(f"{src}: line {ln}: 'name' without a name")
                bone["name"] = tok[1]
            elif key == "direction":
                d = np.asarray(_floats(tok[1:], 3, src, ln, "direction"))
                if not np.linalg.norm(d) > 0:
                    raise ValueError(f"{src}: line {ln}: zero bone direction")
                bone["direction"] = d / np.linalg.norm(d)  # unit by the spec; 6-digit files
            elif key == "length":
                bone["length"] = _floats(tok[1:], 1, src, ln, "length")[0]
                if not 0 <= bone["length"] < 1e6:
                    raise ValueError(f"{src}: line {ln}: implausible bone length {tok[1]}")
            elif key == "axis":
                bone["axis"] = _floats(tok[1:], 3, src, ln, "axis")
                bone["axis_order"] = _axis_order(tok[4] if len(tok) > 4 else "XYZ", src, ln)
            elif key == "dof":
                for d in tok[1:]:
                    if d.lower() not in _DOF or d.lower().startswith("t"):
                        raise ValueError(f"{src}: line {ln}: unsupported dof {d!r}")
                bone["dof"] = [d.lower() for d in tok[1:]]
        elif section == "hierarchy":
            if key in ("begin", "end"):
                continue
            children.setdefault(tok[0], []).extend(tok[1:])
    if bone is not None:
        raise ValueError(f"{src}: line {bone['line']}: bone block without 'end'")
    by_name = {b["name"]: b for b in bones}
    if len(by_name) != len(bones):
        raise ValueError(f"{src}: duplicate bone names")
    for parent, kids in children.items():
        for name in (parent, *kids):
            if name != "root" and name not in by_name:
                raise ValueError(f"{src}: hierarchy names unknown bone {name!r}")
    for r in root["order"]:
        if r.lower() not in _DOF:
            raise ValueError(f"{src}: root order has unknown channel {r!r}")

    unit = 0.0254 / length_unit
    ang = np.pi / 180.0 if angle_deg else 1.0
    names, parents, offsets, axes, chans = ["root"], [-1], [np.zeros(3)], [], []
    axes.append(Rotation.from_euler(root["axis"].lower(),
                                    np.asarray(root["orientation"]) * ang).as_quat())
    chans.append(tuple(_DOF[r.lower()] for r in root["order"]))
    stack: list[tuple[str, int]] = [(k, 0) for k in reversed(children.get("root", []))]
    while stack:  # depth first, children in the order the hierarchy lists them
        kid, pj = stack.pop()
        if kid in names:
            raise ValueError(f"{src}: bone {kid!r} has two parents in the hierarchy")
        b = by_name[kid]
        names.append(kid)
        parents.append(pj)
        if pj == 0:
            offsets.append(np.zeros(3))
        else:
            pb = by_name[names[pj]]
            offsets.append(np.asarray(pb["direction"]) * pb["length"] * unit)
        axes.append(Rotation.from_euler(b["axis_order"].lower(),
                                        np.asarray(b["axis"]) * ang).as_quat())
        chans.append(tuple(_DOF[d] for d in b["dof"]))
        stack.extend((k, len(names) - 1) for k in reversed(children.get(kid, [])))
    missing = [b["name"] for b in bones if b["name"] not in names]
    if missing:
        raise ValueError(f"{src}: bones not reached from the root by the hierarchy: "
                         f"{', '.join(missing)}")
    for j in range(1, len(names)):
        name = names[j]
        if not children.get(name):
            b = by_name[name]
            names.append(f"{name}_end")
            parents.append(j)
            offsets.append(np.asarray(b["direction"]) * b["length"] * unit)
            axes.append(np.array([0.0, 0.0, 0.0, 1.0]))
            chans.append(())
    # columns: the ASF channel order (root, then bones in :bonedata order)
    col_of: dict[str, tuple[int, ...]] = {}
    c = len(root["order"])
    col_of["root"] = tuple(range(c))
    for b in bones:
        col_of[b["name"]] = tuple(range(c, c + len(b["dof"])))
        c += len(b["dof"])
    columns = tuple(col_of.get(n, ()) for n in names)
    return SourceSkeleton(
        name=src, joints=tuple(names), parents=tuple(parents), offsets=np.asarray(offsets),
        channels=tuple(chans), columns=columns, n_columns=c, unit=unit, angle_scale=ang,
        euler="extrinsic", axes=np.asarray(axes), to_world=Y_UP_TO_WORLD.copy())


def channel_names(skeleton: SourceSkeleton) -> list[str]:
    """Names of the frame-row columns, e.g. ``root.Xposition``, ``lfemur.Xrotation``."""
    out = [""] * skeleton.n_columns
    for j, (chs, cols) in enumerate(zip(skeleton.channels, skeleton.columns)):
        for ch, col in zip(chs, cols):
            out[col] = f"{skeleton.joints[j]}.{ch}"
    return out


def read_amc_values(path: str | Path, skeleton: SourceSkeleton) -> tuple[np.ndarray, np.ndarray]:
    """Read an AMC file into a (T, C) matrix in ASF channel order (file units).

    Returns
    -------
    values : (T, C) array
    frames : (T,) int, the AMC frame numbers minus one (0-based)

    Raises
    ------
    ValueError
        Naming the file, line and frame, when the AMC does not match the ASF (a bone the ASF
        does not have or without dofs, a wrong number of values, a bone missing from a frame,
        a bone twice in a frame), on non-numeric / NaN values and on frames out of order.
    """
    path = Path(path)
    src = str(path)
    asf = skeleton.name
    lines = _read_lines(path)
    cols = {skeleton.joints[j]: list(skeleton.columns[j]) for j in range(len(skeleton.joints))
            if skeleton.columns[j]}
    # angle channels (to rescale for a :RADIANS AMC); CMU ASF bones have rotations only
    is_rot = {skeleton.joints[j]: np.array([ch.endswith("rotation") for ch in
                                            skeleton.channels[j]])
              for j in range(len(skeleton.joints)) if skeleton.columns[j]}
    n = skeleton.n_columns
    to_file_units = 1.0
    rows: list[list[str]] = []
    numbers: list[int] = []
    frame_lines: list[int] = []
    row: list[str] | None = None
    seen: set[str] = set()

    def close() -> None:
        if row is None:
            return
        if len(seen) != len(cols):
            lack = [b for b in cols if b not in seen]
            raise ValueError(f"{src}: frame {numbers[-1]} (line {frame_lines[-1]}): bones "
                             f"{', '.join(lack)} of {asf} missing")
        rows.append(row)

    for i, raw in enumerate(lines):
        tok = raw.split()
        if not tok or tok[0].startswith("#"):
            continue
        if tok[0].startswith(":"):
            if tok[0].upper().startswith(":RADIANS") and skeleton.angle_scale != 1.0:
                to_file_units = 1.0 / skeleton.angle_scale
            continue
        if len(tok) == 1 and tok[0].isdigit():
            close()
            num = int(tok[0])
            if numbers and num <= numbers[-1]:
                raise ValueError(f"{src}: line {i + 1}: frame {num} after frame {numbers[-1]}")
            numbers.append(num)
            frame_lines.append(i + 1)
            row = [""] * n
            seen = set()
            continue
        if row is None:
            raise ValueError(f"{src}: line {i + 1}: {tok[0]!r} before the first frame number")
        bone = tok[0]
        c = cols.get(bone)
        if c is None or bone in seen or len(tok) - 1 != len(c):
            where = f"{src}: line {i + 1} (frame {numbers[-1]})"
            if c is None:
                raise ValueError(f"{where}: bone {bone!r} is not a bone with dofs in {asf}")
            if bone in seen:
                raise ValueError(f"{where}: bone {bone!r} twice in one frame")
            raise ValueError(f"{where}: bone {bone!r} has {len(tok) - 1} values, {asf} "
                             f"gives it {len(c)} dofs")
        for col, v in zip(c, tok[1:]):
            row[col] = v
        seen.add(bone)
    close()
    if not rows:
        raise ValueError(f"{src}: no frames")
    try:
        values = np.array(rows, dtype=np.float64)
        bad_frames = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
    except ValueError:
        values, bad_frames = None, range(len(rows))
    for f in bad_frames:  # find the offending line of the first bad frame
        stop = frame_lines[f + 1] - 1 if f + 1 < len(frame_lines) else len(lines)
        for i in range(frame_lines[f], stop):
            for v in lines[i].split()[1:]:
                try:
                    ok = np.isfinite(float(v))
                except ValueError:
                    ok = False
                if not ok:
                    raise ValueError(f"{src}: line {i + 1} (frame {numbers[f]}): non-numeric, "
                                     f"NaN or infinite value {v!r}")
    if to_file_units != 1.0:
        values[:, np.concatenate([np.asarray(cols[b])[is_rot[b]] for b in cols])] *= \
            to_file_units
    return values, np.asarray(numbers) - 1


def read_amc(path: str | Path, skeleton: SourceSkeleton, fps: float = 120.0) -> SourceMotion:
    """Read an AMC file against its ASF skeleton (CMU records at 120 fps)."""
    values, frames = read_amc_values(path, skeleton)
    return decode_channels(skeleton, values, fps, Path(path).stem, frames)
