"""BVH reader: the HIERARCHY into a SourceSkeleton, the MOTION block into a SourceMotion.

Handles every BVH of ../shared/data: CMU cgspeed conversions (MotionBuilder and 3ds Max
namings, 31 joints, 96 channels, ZYX / ZXY orders, 1 unit = 1/0.45 inch, Y up, 120 fps) and
Bandai Namco (22 joints, 6 channels each, ZXY order, cm, Y up, 30 fps). Any channel order per
joint is allowed; rotation channels compose intrinsically in the listed order (R = R1 R2 R3),
and position channels, where a joint has them, replace its OFFSET (Bandai writes the offset
itself into them; the CMU root OFFSET is zero).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hulltrack.motion.retarget import (
    Y_UP_TO_WORLD,
    SourceMotion,
    SourceSkeleton,
    decode_channels,
    detect_naming,
)

_CHANNELS = {f"{a}{k}" for a in "XYZ" for k in ("position", "rotation")}
_UP = {"y": Y_UP_TO_WORLD, "z": np.eye(3)}


def _channel_name(token: str) -> str | None:
    name = token[:1].upper() + token[1:].lower()
    return name if name in _CHANNELS else None


def _parse_hierarchy(lines: list[str], path: str) -> tuple[dict, int]:
    """Parse HIERARCHY; returns the joint tables and the index of the MOTION line."""
    tokens: list[tuple[str, int]] = []
    motion_at = None
    for i, line in enumerate(lines):
        if line.strip().upper() == "MOTION":
            motion_at = i
            break
        for tok in line.replace("{", " { ").replace("}", " } ").split():
            tokens.append((tok, i + 1))
    if motion_at is None:
        raise ValueError(f"{path}: no MOTION block")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    stack: list[int] = []
    pos = 0

    def take(what: str) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(tokens):
            raise ValueError(f"{path}: HIERARCHY ends early, expected {what}")
        pos += 1
        return tokens[pos - 1]

    tok, ln = take("HIERARCHY")
    if tok.upper() != "HIERARCHY":
        raise ValueError(f"{path}: line {ln}: expected HIERARCHY, got {tok!r}")
    pending: tuple[str, int] | None = None  # a joint named, waiting for its "{"
    while pos < len(tokens):
        tok, ln = take("a keyword")
        key = tok.upper()
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and (stack or names):
                raise ValueError(f"{path}: line {ln}: a second ROOT")
            if key == "JOINT" and not stack:
                raise ValueError(f"{path}: line {ln}: JOINT outside the ROOT")
            name, _ = take("a joint name")
            pending = (name, ln)
        elif key == "END":
            site, _ = take("Site")
            if site.upper() != "SITE" or not stack:
                raise ValueError(f"{path}: line {ln}: misplaced End {site}")
            pending = (f"{names[stack[-1]]}_end", ln)
        elif key == "{":
            if pending is None:
                raise ValueError(f"{path}: line {ln}: '{{' without a joint")
            name, jl = pending
            if name in names:
                raise ValueError(f"{path}: line {jl}: duplicate joint name {name!r}")
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append(())
            stack.append(len(names) - 1)
            pending = None
        elif key == "}":
            if not stack:
                raise ValueError(f"{path}: line {ln}: unbalanced '}}'")
            stack.pop()
        elif key == "OFFSET":
            if not stack:
                raise ValueError(f"{path}: line {ln}: OFFSET outside a joint")
            try:
                offsets[stack[-1]] = [float(take("an offset")[0]) for _ in range(3)]
            except ValueError as exc:
                raise ValueError(f"{path}: line {ln}: bad OFFSET ({exc})") from None
        elif key == "CHANNELS":
            if not stack:
                raise ValueError(f"{path}: line {ln}: CHANNELS outside a joint")
            n_tok, _ = take("a channel count")
            try:
                n = int(n_tok)
            except ValueError:
                raise ValueError(f"{path}: line {ln}: bad channel count {n_tok!r}") from None
            chans = []
            while pos < len(tokens) and _channel_name(tokens[pos][0]):
                chans.append(_channel_name(take("a channel")[0]))
            if len(chans) != n:
                raise ValueError(f"{path}: line {ln}: CHANNELS says {n} but lists {len(chans)} "
                                 f"channels")
            if len(set(chans)) != n:
                raise ValueError(f"{path}: line {ln}: repeated channel")
            channels[stack[-1]] = tuple(chans)
        else:
            raise ValueError(f"{path}: line {ln}: unexpected {tok!r} in HIERARCHY")
    if stack or pending is not None:
        raise ValueError(f"{path}: HIERARCHY braces do not balance before MOTION "
                         f"(line {motion_at + 1})")
    if not names:
        raise ValueError(f"{path}: empty HIERARCHY")
    return {"names": names, "parents": parents, "offsets": offsets,
            "channels": channels}, motion_at


def _header_value(line: str, key: str, path: str, ln: int) -> str:
    head, _, value = line.partition(":")
    if head.strip().lower() != key.lower() or not value.strip():
        raise ValueError(f"{path}: line {ln}: expected '{key}: ...', got {line.strip()!r}")
    return value.strip()


def read_bvh(path: str | Path, unit: float | None = None, up: str = "y") -> SourceMotion:
    """Read a BVH file.

    Parameters
    ----------
    path : str or Path
    unit : float, optional
        Metres per file length unit; by default the unit of the detected naming (CMU 1/0.45
        inch, Bandai Namco cm), which fails with a ValueError for an unknown naming.
    up : {"y", "z"}
        The file's up axis (both data sources are Y up).

    Returns
    -------
    SourceMotion
        Every frame of the file (no defect handling here, see ``motion.mocap``); its
        ``skeleton`` is the hierarchy.

    Raises
    ------
    ValueError
        Naming the file and line: broken HIERARCHY, a channel count that does not match,
        a MOTION row with the wrong number of values, fewer rows than ``Frames:`` (truncated),
        non-numeric, NaN or infinite values.
    """
    path = Path(path)
    src = str(path)
    if up not in _UP:
        raise ValueError(f"{src}: up must be 'y' or 'z', got {up!r}")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ValueError(f"{src}: cannot read ({exc})") from exc
    lines = text.splitlines()
    h, m = _parse_hierarchy(lines, src)
    if unit is None:
        unit = detect_naming(h["names"], src).unit
    if m + 2 >= len(lines):
        raise ValueError(f"{src}: line {m + 1}: MOTION block without Frames / Frame Time")
    try:
        n_frames = int(_header_value(lines[m + 1], "Frames", src, m + 2))
        dt = float(_header_value(lines[m + 2], "Frame Time", src, m + 3))
    except ValueError as exc:
        if str(exc).startswith(src):
            raise
        raise ValueError(f"{src}: line {m + 2}: bad Frames / Frame Time ({exc})") from None
    if n_frames < 0 or not dt > 0:
        raise ValueError(f"{src}: line {m + 2}: Frames must be >= 0 and Frame Time > 0")
    fps = 1.0 / dt
    if abs(fps - round(fps)) < 1e-3 * fps:  # "Frame Time: .0083333" means 120 fps
        fps = float(round(fps))

    cols, columns = 0, []
    for chans in h["channels"]:
        columns.append(tuple(range(cols, cols + len(chans))))
        cols += len(chans)
    skel = SourceSkeleton(
        name=src, joints=tuple(h["names"]), parents=tuple(h["parents"]),
        offsets=np.asarray(h["offsets"]) * unit, channels=tuple(h["channels"]),
        columns=tuple(columns), n_columns=cols, unit=float(unit), angle_scale=np.pi / 180.0,
        euler="intrinsic", axes=None, to_world=_UP[up].copy())

    first = m + 3  # index of the first data line
    rows = lines[first:]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) < n_frames:
        raise ValueError(f"{src}: MOTION block truncated: Frames: {n_frames} but only "
                         f"{len(rows)} rows (file ends at line {first + len(rows)})")
    if len(rows) > n_frames:
        raise ValueError(f"{src}: line {first + n_frames + 1}: more MOTION rows than "
                         f"Frames: {n_frames}")
    split = [r.split() for r in rows]
    for i, r in enumerate(split):
        if len(r) != cols:
            raise ValueError(f"{src}: line {first + i + 1} (frame {i}): {len(r)} values, "
                             f"the HIERARCHY declares {cols} channels")
    try:
        values = np.array(split, dtype=np.float64).reshape(n_frames, cols)
    except ValueError:
        for i, r in enumerate(split):
            try:
                [float(v) for v in r]
            except ValueError:
                raise ValueError(f"{src}: line {first + i + 1} (frame {i}): non-numeric "
                                 f"value") from None
        raise
    bad = ~np.all(np.isfinite(values), axis=1)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{src}: line {first + i + 1} (frame {i}): NaN or infinite value")
    return decode_channels(skel, values, fps, path.stem)
