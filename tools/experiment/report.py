"""The experiment's results: tables built from per-sequence records, targets, markdown, files.

``build_results`` pools the records of a run into the results dict (``tables.json``): the
paper's Tables 1 and 2 (RMS over all frames of a set's T1 / T2 sequences, per method and
feature), model selection, per-sequence values, the nearest-training-pose reference, the
targets and the limits. ``format_markdown`` renders that dict (``tables.md``), so the
markdown can be rebuilt from the JSON alone.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from hulltrack.motion.registry import METHODS
from hulltrack.tools.experiment.plot import Figure14
from hulltrack.tools.experiment.records import NEAREST_POSE, Record, SequenceInfo
from hulltrack.tools.experiment.sets import T_KINDS, ExperimentSet, Settings, load_spec
from hulltrack.tools.io.atomic import write_text
from hulltrack.tools.io.jsonio import JSONFileError, read_json, to_jsonable, write_json

__all__ = ["TARGET_ROWS", "build_results", "check_targets", "combine", "format_markdown",
           "limits", "load_results", "write_results"]

TARGET_ROWS = ("Set2 T2", "Set3 T2")
"""The rows whose M5 is checked against the targets (volume descriptors)."""


def row_name(n: int, t: str) -> str:
    return f"Set{n} {t}"


def combine(records: Iterable[Record]) -> dict:
    """RMS over all frames of several sequences' records, and the pooled accuracies.

    The accuracies are weighted by frames, over the records that have one.
    """
    records = list(records)
    frames = sum(len(r.per_frame_mm) for r in records)
    sq = sum(float(np.sum(np.square(r.per_frame_mm))) for r in records)
    out = {"rms_mm": float(np.sqrt(sq / frames)) if frames else float("nan"), "frames": frames}
    for key in ("selection_accuracy", "selection_accuracy_away"):
        vals = [(getattr(r, key), len(r.per_frame_mm)) for r in records]
        ok = [(a, n) for a, n in vals if a is not None and np.isfinite(a)]
        out[key] = (float(sum(a * n for a, n in ok) / sum(n for _, n in ok)) if ok else None)
    return out


def _set_results(results: dict, s: ExperimentSet, infos: list[SequenceInfo],
                 records: list[Record]) -> None:
    """Add one set's rows to ``results``."""
    n = s.number
    results["sets"][str(n)] = {
        "title": s.title, "actions": list(s.actions), "notes": list(s.notes),
        "training": {a: [c.describe() for c in cs] for a, cs in s.train.items()},
        "sequences": {i.name: i.to_dict() for i in infos}}
    refs = [r for r in records if r.method == NEAREST_POSE]
    results["reference_per_sequence"][str(n)] = {r.sequence: r.rms_mm for r in refs}
    for t in T_KINDS:
        rows = [r for r in refs if r.t == t]
        if rows:
            results["reference"][row_name(n, t)] = combine(rows)["rms_mm"]
    for feature in dict.fromkeys(r.feature for r in records if r.feature is not None):
        by_seq: dict[str, dict[str, Record]] = {}
        for r in records:
            if r.feature == feature:
                by_seq.setdefault(r.sequence, {})[r.method] = r
        methods = [m for m in METHODS if any(m in ms for ms in by_seq.values())]
        table = results["tables"].setdefault(feature, {})
        sel = results["selection"].setdefault(feature, {})
        for t in T_KINDS:
            seqs = [ms for ms in by_seq.values() if next(iter(ms.values())).t == t]
            if not seqs:
                continue
            cells = {m: combine(ms[m] for ms in seqs) for m in methods}
            table[row_name(n, t)] = {m: c["rms_mm"] for m, c in cells.items()} | {
                "frames": cells[methods[0]]["frames"]}
            sel[row_name(n, t)] = {m: [c["selection_accuracy"], c["selection_accuracy_away"]]
                                   for m, c in cells.items()}
        results["per_sequence"].setdefault(feature, {})[str(n)] = {
            q: {m: {"rms_mm": r.rms_mm, "frames": r.frames,
                    "selection_accuracy": r.selection_accuracy,
                    "per_action_rms_mm": r.per_action_rms_mm} for m, r in ms.items()}
            for q, ms in by_seq.items()}


def build_results(meta: dict, sets: list[ExperimentSet], infos: list[SequenceInfo],
                  records: list[Record], settings: Settings,
                  figure: Figure14 | None = None, paper: dict | None = None,
                  protocol: str = "paper") -> dict:
    """The results dict (``tables.json``) of the sets run so far, from their records.

    Parameters
    ----------
    meta : date, machine, settings and timing of the run (``run.run_experiment``)
    sets : the sets run, in run order
    infos, records : the sets' sequences and every estimate of them
    figure : Figure 14's data, once drawn
    paper : the paper's tables (None: ``sets.toml``'s)
    protocol : whose records the tables pool
    """
    paper = load_spec().paper if paper is None else paper
    results: dict = {"meta": meta, "sets": {}, "tables": {}, "selection": {},
                     "per_sequence": {}, "targets": [], "reference": {},
                     "reference_per_sequence": {}, "limits": [], "paper": paper}
    for s in sets:
        _set_results(results, s, [i for i in infos if i.set == s.number],
                     [r for r in records if r.set == s.number and r.protocol == protocol])
    results["targets"] = check_targets(results, paper)
    results["limits"] = limits(settings, results["reference"], paper)
    if figure is not None:
        results["figure14"] = figure.to_dict()
    return results


def check_targets(results: dict, paper: dict | None = None) -> list[dict]:
    """The targets on ``TARGET_ROWS``, volume descriptors: M5 the lowest, M5 at least 25%
    below M3, M5 at or below the paper's M5 (Table 1: 25 and 23 mm)."""
    paper = load_spec().paper if paper is None else paper
    out = []
    table = results.get("tables", {}).get("volume", {})
    for row in TARGET_ROWS:
        cells = table.get(row)
        if not cells or any(cells.get(m) is None for m in METHODS):
            continue
        paper_m5 = float(paper["volume"][row][METHODS.index("M5")])
        m5, m3 = cells["M5"], cells["M3"]
        best = min(METHODS, key=lambda m: cells[m])
        out.append({"row": row, "M5_mm": m5, "M3_mm": m3, "lowest": best,
                    "M5_lowest": best == "M5",
                    "M5_below_M3_pct": 100.0 * (1.0 - m5 / m3),
                    "M5_at_least_25pct_below_M3": m5 <= 0.75 * m3,
                    "paper_M5_mm": paper_m5, "M5_at_or_below_paper": m5 <= paper_m5})
    return out


def limits(settings: Settings, reference: dict | None = None,
           paper: dict | None = None) -> list[str]:
    """What limits the results, as far as the set-up goes (the tables' notes)."""
    paper = load_spec().paper if paper is None else paper
    reference = {k: v for k, v in (reference or {}).items() if v is not None and np.isfinite(v)}
    m5 = METHODS.index("M5")
    floor = []
    if reference:
        above = [k for k, v in sorted(reference.items())
                 if v > paper["volume"].get(k, [np.inf] * len(METHODS))[m5]]
        floor = [("Even the nearest training pose, frame by frame, is "
                  + ", ".join(f"{k} {v:.0f} mm" for k, v in sorted(reference.items()))
                  + " RMS from the test poses (the tables' last column). Across CMU subjects the "
                  "gaits and the skeletons' joint rest frames differ (mean spine pitch +16 deg "
                  "in 35_01, -12 deg in 07_01); between two takes of one subject it is 14-18 mm. "
                  "A GPDM's mean poses interpolate its training poses, so this is close to a "
                  "floor for every method"
                  + (f"; it is above the paper's M5 in {', '.join(above)}." if above else "."))]
    return floor + [
        "The tracker, banks and GPDMs are used as they are (no tuning to these tables).",
        ("One training subject per action instead of the paper's one subject for all; test "
         "subjects of other body proportions (each rendered with its own skeleton's body)."),
        ("Most T2 transitions are crossfades of clips (slerp over 15 frames at matched phase), "
         "not real transitions; the only real ones (131_01) lie within one action."),
        ("Short clips: the jog/run clips are 1.1-1.4 s (32-44 frames), so a jog between two "
         "crossfades has only a few pure frames."),
        (f"Images at {settings.size[0]}x{settings.size[1]} instead of 1024x768; the studio is "
         "synthetic (clean backgrounds, soft shadows), so hulls are better than in a real "
         "studio."),
    ]


# --------------------------------------------------------------------------- markdown
def _fmt(v, digits: int = 1) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _pct(pair) -> str:
    a, b = pair if pair else (None, None)
    return (f"{_fmt(None if a is None else 100 * a, 0)} / "
            f"{_fmt(None if b is None else 100 * b, 0)}")


def _header(meta: dict, default_tf: int) -> list[str]:
    m = meta.get("machine", {})
    s = meta.get("settings", {})
    size = s.get("size", ["?", "?"])
    return [(f"Run {meta.get('date', '?')} on {m.get('node', '?')} ({m.get('cpu', '?')}, "
             f"{m.get('cores', '?')} cores, load {m.get('load_start', '?')} at the start, "
             f"{m.get('load_end', '?')} at the end), code {m.get('code', '?')}; "
             f"{_fmt(meta.get('seconds'), 0)} s{' (--quick)' if meta.get('quick') else ''}."),
            (f"Studio: 8 cameras (ring_rig) at {size[0]}x{size[1]}, 30 fps, 15 mm voxels; "
             f"{s.get('particles', '?')} particles, GPDM d = 6, "
             f"{s.get('iters') or 200} L-BFGS iterations at most; crossfades of "
             f"{s.get('transition_frames', default_tf)} frames."), ""]


def _error_tables(results: dict, paper: dict) -> list[str]:
    names = {"volume": "Table 1: RMS joint error (mm), volume descriptors",
             "shape-context": "Table 2: RMS joint error (mm), shape contexts"}
    ref = results.get("reference", {})
    lines = []
    for feature, table in results.get("tables", {}).items():
        lines += [f"## {names.get(feature, feature)}", "",
                  "Ours, the paper's value in parentheses; frames per row in the last column.", "",
                  "| | " + " | ".join(METHODS) + " | frames | nearest training pose |",
                  "|---" * (len(METHODS) + 3) + "|"]
        for row, cells in sorted(table.items()):
            pap = paper.get(feature, {}).get(row, [None] * len(METHODS))
            vals = [f"{_fmt(cells.get(m))} ({p})" if p is not None else _fmt(cells.get(m))
                    for m, p in zip(METHODS, pap)]
            lines.append(f"| {row} | " + " | ".join(vals) + f" | {cells.get('frames', '-')} | "
                         f"{_fmt(ref.get(row))} |")
        lines += ["", ("Nearest training pose: a reference, not a method: the RMS left if every "
                  "frame took the best of the set's training poses (any action)."), ""]
    return lines


def _selection_tables(results: dict) -> list[str]:
    lines = []
    for feature, table in results.get("selection", {}).items():
        lines += [(f"### Model selection, {feature}: frames whose selected model is the true "
                  "action, all frames / away from transitions (15 frames either side) (%)"), "",
                  "| | " + " | ".join(METHODS) + " |", "|---" * (len(METHODS) + 1) + "|"]
        for row, cells in sorted(table.items()):
            lines.append(f"| {row} | " + " | ".join(_pct(cells.get(m)) for m in METHODS) + " |")
        lines.append("")
    return lines


def _targets(results: dict) -> list[str]:
    targets = results.get("targets", [])
    if not targets:
        return []
    lines = ["## Targets (volume descriptors, T2)", ""]
    for t in targets:
        lowest = "yes" if t["M5_lowest"] else f"no (lowest: {t['lowest']})"
        below = "met" if t["M5_at_least_25pct_below_M3"] else "missed"
        paper = ("met" if t["M5_at_or_below_paper"]
                 else f"missed by {t['M5_mm'] - t['paper_M5_mm']:.1f} mm")
        lines.append(
            f"- {t['row']}: M5 {t['M5_mm']:.1f} mm, M3 {t['M3_mm']:.1f} mm. M5 lowest of "
            f"the five: {lowest}; M5 {t['M5_below_M3_pct']:.0f}% below M3 (target >= 25%: "
            f"{below}); at or below the paper's {t['paper_M5_mm']:.0f} mm: {paper}.")
    lines.append("")
    return lines


def _sets(results: dict) -> list[str]:
    lines = []
    for n, s in sorted(results.get("sets", {}).items()):
        lines += [f"## Set {n}: {s['title']} ({', '.join(s['actions'])})", ""]
        lines += [f"- {x}" for x in s.get("notes", [])]
        lines.append("- Training: " + "; ".join(f"{a}: {', '.join(c)}"
                                                for a, c in s.get("training", {}).items()))
        for name, q in s.get("sequences", {}).items():
            lines.append(f"- {q['t']} `{name}` ({q['kind']}, {q['frames']} frames"
                         + (f", {len(q['transitions'])} transitions" if q.get("transitions")
                            else "")
                         + f"): {' -> '.join(q['clips'])}"
                         + (f". {q['note']}" if q.get("note") else ""))
        lines.append("")
    return lines


def _per_sequence(results: dict) -> list[str]:
    per = results.get("per_sequence", {})
    if not per:
        return []
    refs = results.get("reference_per_sequence", {})
    lines = ["## Per sequence (RMS mm)", "", "| feature | set | sequence | frames | "
             + " | ".join(METHODS) + " | nearest training pose |",
             "|---" * (len(METHODS) + 5) + "|"]
    for feature, by_set in per.items():
        for n, seqs in sorted(by_set.items()):
            for name, cells in seqs.items():
                frames = next((c.get("frames") for c in cells.values()), "-")
                lines.append(f"| {feature} | {n} | {name} | {frames} | "
                             + " | ".join(_fmt(cells.get(m, {}).get("rms_mm")) for m in METHODS)
                             + f" | {_fmt(refs.get(n, {}).get(name))} |")
    lines.append("")
    return lines


def format_markdown(results: dict) -> str:
    """tables.md: Tables 1 and 2 (ours, the paper's in parentheses), selection, targets, notes.

    ``results``: the JSON form (``to_jsonable`` of ``build_results``, or ``load_results``);
    the paper's values are its own, or ``sets.toml``'s when it has none.
    """
    spec = load_spec()
    meta = results.get("meta", {})
    paper = results.get("paper") or spec.paper
    lines = ["# The paper's experiment on real mocap (Tables 1, 2 and Figure 14)", ""]
    if meta:
        lines += _header(meta, spec.settings.transition_frames)
    lines += _error_tables(results, paper) + _selection_tables(results) + _targets(results)
    if results.get("limits"):
        lines += ["## What limits the results", ""] + [f"- {x}" for x in results["limits"]] + [""]
    lines += _sets(results) + _per_sequence(results)
    fig = results.get("figure14")
    if fig:
        lines += ["## Figure 14", "",
                  (f"`figure14.png`: per-frame error of M1-M5 over Set {fig['set']} "
                   f"`{fig['sequence']}` ({fig['feature']}), transitions shaded; "
                   "`figure14.rrd`: its rerun recording (`rerun figure14.rrd`)."), ""]
    timing = meta.get("timing") if meta else None
    if timing:
        lines += ["## Time (s)", "", ", ".join(f"{k} {v:.0f}" for k, v in timing.items()), ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- files
def write_results(results: dict, out: Path) -> None:
    """tables.json and tables.md in ``out`` (each written atomically)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = to_jsonable(results)
    write_json(out / "tables.json", data, indent=1)
    write_text(out / "tables.md", format_markdown(data))


def load_results(path: Path) -> dict:
    """tables.json back as the results dict."""
    path = Path(path)
    try:
        results = read_json(path, "experiment results")
    except (OSError, JSONFileError) as exc:
        raise ValueError(f"{path}: not an experiment results file "
                         f"({exc.__cause__ or exc})") from exc
    if not isinstance(results, dict) or "tables" not in results:
        raise ValueError(f"{path}: not an experiment results file (no 'tables')")
    return results
