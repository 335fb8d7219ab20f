"""The error budget's tables (issue 11 sections 1, 3 and 7): where the error comes from.

From a run's records: per protocol, feature and row (``Set<n> <T>``), the RMS over all frames
with a model of the row's sequences of each budget figure (``records.BUDGET``: nearest
training pose, model floor, oracle selection) and of each method (``budget_tables``); the two
protocols side by side on the sequences and frames they share (``protocol_comparison``); and
the section 7 targets on every T2 row, with the budget's numbers for each missed one
(``check_targets``, ``missed_target_notes``). The budget has a selection half too: the
action each figure names per frame (the nearest training pose's action: what the poses
alone tell apart; the model floor's: what the bank can express; the feature optimum's: what
one frame's features tell), beside the methods' selection.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from hulltrack.motion.registry import METHODS
from hulltrack.tools.experiment.records import (
    BUDGET,
    FEATURE_OPTIMUM,
    FIGURE_NAMES,
    MODEL_FLOOR,
    NAMING,
    NEAREST_POSE,
    ORACLE,
    Record,
    finite_rms,
)
from hulltrack.tools.experiment.sets import Targets

__all__ = ["COLUMNS", "budget_tables", "check_targets", "combine", "missed_target_notes",
           "protocol_comparison", "row_name", "seed_rms"]

COLUMNS = BUDGET + METHODS
"""The budget table's columns, in order."""


def row_name(n: int, t: str) -> str:
    return f"Set{n} {t}"


def combine(records: Iterable[Record]) -> dict:
    """RMS over all frames with a model of several sequences' records, the pooled accuracies
    and the frames left out (no model).

    The accuracies are weighted by frames, over the records that have one.
    """
    records = list(records)
    frames = sum(int(np.isfinite(r.per_frame_mm).sum()) for r in records)
    out = {"rms_mm": finite_rms(*(r.per_frame_mm for r in records)), "frames": frames,
           "no_model": sum(r.no_model for r in records)}
    for key in ("selection_accuracy", "selection_accuracy_away"):
        vals = [(getattr(r, key), r.frames) for r in records]
        ok = [(a, n) for a, n in vals if a is not None and np.isfinite(a)]
        out[key] = (float(sum(a * n for a, n in ok) / sum(n for _, n in ok))
                    if ok and sum(n for _, n in ok) else None)
    return out


def seed_rms(records: list[Record]) -> list[float]:
    """A row's RMS per seed of the filter, over the frames with a model of its sequences'
    records (``Record.seed_per_frame_mm``; a record of one seed counts as its own)."""
    per_seed = [r.seed_per_frame_mm or (r.per_frame_mm,) for r in records]
    if len({len(p) for p in per_seed}) != 1:
        raise ValueError("the records of one row were tracked with different numbers of seeds")
    return [finite_rms(*(p[i] for p in per_seed)) for i in range(len(per_seed[0]))]


def _by_sequence(records: list[Record], protocol: str, feature: str
                 ) -> dict[tuple[int, str], dict[str, Record]]:
    """(set, sequence) -> column -> record: the feature's records and the feature-free
    nearest pose, of one protocol."""
    out: dict[tuple[int, str], dict[str, Record]] = {}
    for r in records:
        if r.protocol == protocol and r.method in COLUMNS and r.feature in (feature, None):
            if r.feature is None and r.method != NEAREST_POSE:
                continue
            out.setdefault((r.set, r.sequence), {})[r.method] = r
    return out


def budget_tables(records: list[Record]) -> dict:
    """``{protocol: {feature: {row: cells}}}``; cells: each column of ``COLUMNS`` that has
    records (RMS mm), ``frames`` and ``no_model`` (frames with / without a model, pooled over
    the row's sequences), ``sequences``, ``selection_away`` (column -> fraction of frames
    away from transitions whose selected model, or for a budget figure the action it names,
    is the true action), and, for a run with several seeds of the filter, ``seed_rms``
    (column -> the row's RMS per seed, ``seed_rms``; the columns tracked by the filter)."""
    out: dict = {}
    for protocol in dict.fromkeys(r.protocol for r in records):
        features = dict.fromkeys(r.feature for r in records
                                 if r.protocol == protocol and r.feature is not None)
        for feature in features:
            seqs = _by_sequence(records, protocol, feature)
            table = out.setdefault(protocol, {}).setdefault(feature, {})
            for (n, _), cols in sorted(seqs.items()):
                t = next(iter(cols.values())).t
                table.setdefault(row_name(n, t), []).append(cols)
            for row, rows in table.items():
                cells: dict = {"sequences": len(rows)}
                for c in COLUMNS:
                    have = [cols[c] for cols in rows if c in cols]
                    if have:
                        pooled = combine(have)
                        cells[c] = pooled["rms_mm"]
                        if pooled["selection_accuracy_away"] is not None:
                            cells.setdefault("selection_away", {})[c] = (
                                pooled["selection_accuracy_away"])
                        if c == "M5" or "frames" not in cells:
                            cells["frames"], cells["no_model"] = (pooled["frames"],
                                                                  pooled["no_model"])
                        if any(r.seed_per_frame_mm for r in have):
                            cells.setdefault("seed_rms", {})[c] = seed_rms(have)
                table[row] = cells
            out[protocol][feature] = dict(sorted(table.items()))
    return out


def protocol_comparison(records: list[Record], a: str = "paper", b: str = "loso",
                        columns: tuple[str, ...] = (NEAREST_POSE, MODEL_FLOOR, FEATURE_OPTIMUM,
                                                    ORACLE, "M5")
                        ) -> dict:
    """``{feature: {row: {protocol: {column: RMS mm}, "frames", "sequences"}}}``: protocols
    ``a`` and ``b`` pooled over the sequences both ran and the frames both score."""
    out: dict = {}
    features = dict.fromkeys(r.feature for r in records if r.protocol == b and r.feature)
    for feature in features:
        sa, sb = _by_sequence(records, a, feature), _by_sequence(records, b, feature)
        rows: dict = {}
        for key in sorted(set(sa) & set(sb)):
            ca, cb = sa[key], sb[key]
            cols = [c for c in columns if c in ca and c in cb]
            if not cols:
                continue
            keep = np.ones(len(ca[cols[0]].per_frame_mm), dtype=bool)
            for c in cols:
                keep &= np.isfinite(ca[c].per_frame_mm) & np.isfinite(cb[c].per_frame_mm)
            row = rows.setdefault(row_name(key[0], ca[cols[0]].t),
                                  {"frames": 0, "sequences": 0, "sq": {}})
            row["frames"] += int(keep.sum())
            row["sequences"] += 1
            for p, cs in ((a, ca), (b, cb)):
                for c in cols:
                    sq = row["sq"].setdefault(p, {}).setdefault(c, 0.0)
                    row["sq"][p][c] = sq + float(np.sum(np.square(cs[c].per_frame_mm[keep])))
        for row in rows.values():
            sq = row.pop("sq")
            for p, cs in sq.items():
                row[p] = {c: float(np.sqrt(v / row["frames"])) if row["frames"] else None
                          for c, v in cs.items()}
        if rows:
            out[feature] = dict(sorted(rows.items()))
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)) or b <= 0:
        return None
    return float(a / b)


def check_targets(results: dict, targets: Targets | None = None, protocol: str = "paper",
                  paper: dict | None = None) -> list[dict]:
    """Section 7's targets on every T2 row of ``targets.feature`` (Tables 1 / 2's protocol):
    M5 the lowest of M1-M5; M5 <= ``below_m3`` x M3 (on ``below_m3_sets``); M5 <= ``floor``
    x the nearest training pose and <= ``model_floor`` x the model floor; M5's selection away
    from transitions >= ``selection``. Each test is True / False, or None where it does not
    apply or a figure is missing; the paper's M5 is given beside (``paper``)."""
    targets = Targets() if targets is None else targets
    f = targets.feature
    budget = results.get("budget", {}).get(protocol, {}).get(f, {})
    out = []
    for row, cells in sorted(results.get("tables", {}).get(f, {}).items()):
        n, t = row.removeprefix("Set").split(" ")
        if t != "T2" or any(cells.get(m) is None for m in METHODS):
            continue
        m5, m3 = cells["M5"], cells["M3"]
        best = min(METHODS, key=lambda m: cells[m])
        near = results.get("reference", {}).get(row)
        model = budget.get(row, {}).get(MODEL_FLOOR)
        sel = results.get("selection", {}).get(f, {}).get(row, {}).get("M5", [None, None])[1]
        over_floor, over_model = _ratio(m5, near), _ratio(m5, model)
        applies = int(n) in targets.below_m3_sets
        paper_m5 = (paper or {}).get(f, {}).get(row)
        out.append({
            "row": row, "feature": f, "M5_mm": m5, "M3_mm": m3, "lowest": best,
            "M5_lowest": best == "M5",
            "M5_below_M3_pct": 100.0 * (1.0 - m5 / m3),
            "M5_below_M3": bool(m5 <= targets.below_m3 * m3) if applies else None,
            "nearest_pose_mm": near, "M5_over_nearest_pose": over_floor,
            "M5_near_floor": None if over_floor is None else bool(over_floor <= targets.floor),
            "model_floor_mm": model, "M5_over_model_floor": over_model,
            "M5_near_model_floor": (None if over_model is None
                                    else bool(over_model <= targets.model_floor)),
            "M5_selection_away": None if sel is None else float(sel),
            "M5_selects": None if sel is None else bool(sel >= targets.selection),
            "selection_budget_away": {c: v for c, v in (budget.get(row, {}).get(
                "selection_away") or {}).items() if c in NAMING},
            "oracle_mm": budget.get(row, {}).get(ORACLE),
            "feature_optimum_mm": budget.get(row, {}).get(FEATURE_OPTIMUM),
            "paper_M5_mm": None if paper_m5 is None else float(paper_m5[METHODS.index("M5")]),
            "M5_at_or_below_paper": (None if paper_m5 is None
                                     else bool(m5 <= float(paper_m5[METHODS.index("M5")]))),
            "targets": {"below_m3": targets.below_m3, "floor": targets.floor,
                        "model_floor": targets.model_floor, "selection": targets.selection}})
    return out


TESTS = ("M5_lowest", "M5_below_M3", "M5_near_floor", "M5_near_model_floor", "M5_selects")
"""The pass / fail entries of a ``check_targets`` row."""


def missed_target_notes(targets: list[dict]) -> list[str]:
    """One line per row with a missed target: the budget's numbers (where the millimetres
    go: model floor over nearest pose, feature optimum over model floor, oracle over feature
    optimum, M5 over oracle)."""
    lines = []
    for t in targets:
        missed = [k for k in TESTS if t.get(k) is False]
        if not missed:
            continue
        near, model, oracle, m5 = (t.get("nearest_pose_mm"), t.get("model_floor_mm"),
                                   t.get("oracle_mm"), t["M5_mm"])
        optimum = t.get("feature_optimum_mm")
        parts = [f"{t['row']} ({t['feature']}): missed {', '.join(missed)}. M5 {m5:.1f} mm"]
        if near is not None:
            parts.append(f"nearest training pose {near:.1f} mm ({m5 / near:.2f}x)")
        if model is not None:
            parts.append(f"model floor {model:.1f} mm ({m5 / model:.2f}x)")
        if optimum is not None:
            parts.append(f"feature optimum {optimum:.1f} mm")
        if oracle is not None:
            parts.append(f"oracle selection {oracle:.1f} mm")
        if t.get("M5_selection_away") is not None:
            parts.append(f"M5 names the true action on {100 * t['M5_selection_away']:.0f}% of "
                         "frames away from transitions")
        named = t.get("selection_budget_away") or {}
        if t.get("M5_selects") is False and named:
            parts.append("of those frames " + ", ".join(
                f"the {FIGURE_NAMES[c]} names it on {100 * v:.0f}%" for c, v in named.items()
                if v is not None))
        steps = []
        if near is not None and model is not None:
            steps.append(f"model {model - near:+.1f} mm (model floor - nearest pose)")
        if model is not None and optimum is not None and oracle is not None:
            steps.append(f"the features {optimum - model:+.1f} mm (feature optimum - model "
                         f"floor), the filter within the true model {oracle - optimum:+.1f} mm "
                         "(oracle - feature optimum)")
        elif model is not None and oracle is not None:
            steps.append(f"tracking within the true model {oracle - model:+.1f} mm (oracle - "
                         "model floor)")
        if oracle is not None:
            steps.append(f"choosing the model {m5 - oracle:+.1f} mm (M5 - oracle)")
        line = "; ".join(parts) + "."
        if steps:
            line += " The steps: " + ", ".join(steps) + "."
        lines.append(line)
    return lines

