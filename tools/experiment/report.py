"""The experiment's results: tables built from per-sequence records, targets, markdown, files.

``build_results`` pools the records of a run into the results dict (``tables.json``): the
paper's Tables 1 and 2 (RMS over all frames with a model of a set's T1 / T2 sequences, per
method and feature, the paper's protocol), model selection, per-sequence values, the
nearest-training-pose reference, the error budget of every protocol and the two protocols
side by side (``budget``; with several seeds of the filter per track,
``Settings.track_seeds``, each budget row's RMS per seed, ``seed_rms``), the learning times,
the targets and the limits.
``format_markdown`` renders that dict (``tables.md``), so the markdown can be rebuilt from
the JSON alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hulltrack.motion.registry import BANK_KINDS, METHOD_BANK_KIND, METHODS
from hulltrack.tools.experiment.budget import (
    COLUMNS,
    budget_tables,
    check_targets,
    combine,
    missed_target_notes,
    protocol_comparison,
    row_name,
)
from hulltrack.tools.experiment.plot import Figure14
from hulltrack.tools.experiment.records import (
    FEATURE_OPTIMUM,
    FIGURE_NAMES,
    MODEL_FLOOR,
    NAMING,
    NEAREST_POSE,
    ORACLE,
    SELECTION_MARGIN,
    Record,
    SequenceInfo,
)
from hulltrack.tools.experiment.sets import T_KINDS, ExperimentSet, Settings, Targets, load_spec
from hulltrack.tools.io.atomic import write_text
from hulltrack.tools.io.jsonio import JSONFileError, read_json, to_jsonable, write_json

__all__ = ["NO_MODEL_RULE", "build_results", "format_markdown", "learning_table", "limits",
           "load_results", "write_results"]

NO_MODEL_RULE = (
    "A frame whose true action has no model in the banks it is tracked with (an action missing "
    "from the training routine, Set 4; an action that only the left-out subject performs, "
    "LOSO) is tracked like any other, but left out of every RMS, floor and selection figure: a "
    "user tracking an action the bank does not know expects no figure of merit for it. The "
    "'no model' columns count those frames.")
"""How frames without a model are treated (said in tables.md)."""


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
            if r.feature == feature and r.method in METHODS:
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
                "frames": cells[methods[0]]["frames"], "no_model": cells[methods[0]]["no_model"]}
            sel[row_name(n, t)] = {m: [c["selection_accuracy"], c["selection_accuracy_away"]]
                                   for m, c in cells.items()}
        results["per_sequence"].setdefault(feature, {})[str(n)] = {
            q: {m: {"rms_mm": r.rms_mm, "frames": r.frames, "no_model": r.no_model,
                    "selection_accuracy": r.selection_accuracy,
                    "per_action_rms_mm": r.per_action_rms_mm} for m, r in ms.items()}
            for q, ms in by_seq.items()}


def learning_table(learning: list[dict]) -> list[dict]:
    """The learning-time rows (issue 11 section 6): per group of banks, each bank's wall and
    CPU seconds, and the ratio unified (M1) / independent with paths (M5), wall and CPU."""
    unified, independent = METHOD_BANK_KIND["M1"], METHOD_BANK_KIND["M5"]
    out = []
    for row in learning:
        banks = row["banks"]
        u, i = banks.get(unified), banks.get(independent)
        ratio = {k: (u[k] / i[k] if u and i and i[k] > 0 else None) for k in ("wall_s", "cpu_s")}
        out.append(dict(row) | {"ratio_unified_over_independent": ratio})
    return out


def build_results(meta: dict, sets: list[ExperimentSet], infos: list[SequenceInfo],
                  records: list[Record], settings: Settings,
                  figure: Figure14 | None = None, paper: dict | None = None,
                  protocol: str = "paper", learning: list[dict] | None = None,
                  groups: dict | None = None, targets: Targets | None = None) -> dict:
    """The results dict (``tables.json``) of the sets run so far, from their records.

    Parameters
    ----------
    meta : date, machine, settings and timing of the run (``run.run_experiment``)
    sets : the sets run, in run order
    infos, records : the sets' sequences and every estimate of them (every protocol)
    figure : Figure 14's data, once drawn
    paper : the paper's tables (None: ``sets.toml``'s)
    protocol : whose records Tables 1 and 2, the selection and the targets pool
    learning : the banks' training times (``run._train_banks``)
    groups : per set and protocol, its groups of banks (``run._run_set``)
    targets : section 7's targets (None: ``sets.toml``'s)
    """
    spec = load_spec() if paper is None or targets is None else None
    paper = spec.paper if paper is None else paper
    targets = spec.targets if targets is None else targets
    results: dict = {"meta": meta, "sets": {}, "tables": {}, "selection": {},
                     "per_sequence": {}, "targets": [], "reference": {},
                     "reference_per_sequence": {}, "limits": [], "paper": paper,
                     "protocol": protocol, "no_model_rule": NO_MODEL_RULE}
    for s in sets:
        _set_results(results, s, [i for i in infos if i.set == s.number],
                     [r for r in records if r.set == s.number and r.protocol == protocol])
        if groups and str(s.number) in groups:
            results["sets"][str(s.number)]["protocols"] = groups[str(s.number)]
    results["budget"] = budget_tables(records)
    results["budget_per_sequence"] = {
        p: {f"{r.set}/{r.sequence}": {} for r in records if r.protocol == p}
        for p in dict.fromkeys(r.protocol for r in records)}
    for r in records:
        if r.method in COLUMNS:
            cell = results["budget_per_sequence"][r.protocol][f"{r.set}/{r.sequence}"]
            cell.setdefault(r.feature or "any", {})[r.method] = r.rms_mm
    results["protocol_comparison"] = protocol_comparison(records)
    results["learning"] = learning_table(learning or [])
    results["targets"] = check_targets(results, targets, protocol, paper)
    results["limits"] = limits(settings, results["reference"], paper, results["targets"])
    if figure is not None:
        results["figure14"] = figure.to_dict()
    return results


def limits(settings: Settings, reference: dict | None = None,
           paper: dict | None = None, targets: list[dict] | None = None) -> list[str]:
    """What limits the results: the set-up, and the budget's numbers of every missed target
    (``budget.missed_target_notes``)."""
    paper = load_spec().paper if paper is None else paper
    reference = {k: v for k, v in (reference or {}).items() if v is not None and np.isfinite(v)}
    m5 = METHODS.index("M5")
    floor = []
    if reference:
        above = [k for k, v in sorted(reference.items())
                 if v > paper.get("volume", {}).get(k, [np.inf] * len(METHODS))[m5]]
        floor = [("Even the nearest training pose, frame by frame, is "
                  + ", ".join(f"{k} {v:.0f} mm" for k, v in sorted(reference.items()))
                  + " RMS from the test poses (the tables' last column). Across CMU subjects the "
                  "gaits and the skeletons' joint rest frames differ (mean spine pitch +16 deg "
                  "in 35_01, -12 deg in 07_01); between two takes of one subject it is 14-18 mm. "
                  "A GPDM's mean poses interpolate its training poses, so this is close to a "
                  "floor for every method"
                  + (f"; it is above the paper's M5 in {', '.join(above)}." if above else "."))]
    return floor + missed_target_notes(targets or []) + [
        "The tracker, banks and GPDMs are used as they are (no tuning to these tables).",
        ("Paper protocol: one training subject per action instead of the paper's one subject "
         "for all; test subjects of other body proportions (each rendered with its own "
         "skeleton's body). The LOSO protocol trains each action on several subjects."),
        ("Sets 1-3: most T2 transitions are crossfades of clips (slerp over 15 frames at matched "
         "phase), not real transitions; their only real ones (131_01) lie within one action. "
         "Set 4's (CMU 13) are real, between actions."),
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
             f"{_fmt(meta.get('seconds'), 0)} s{' (--quick)' if meta.get('quick') else ''}"
             + (f"; sets of {meta['spec']}" if meta.get("spec") else "") + "."),
            (f"Studio: 8 cameras (ring_rig) at {size[0]}x{size[1]}, 30 fps, 15 mm voxels; "
             f"{s.get('particles', '?')} particles"
             + (f" (each track with {s['track_seeds']} seeds of the filter, pooled)"
                if (s.get("track_seeds") or 1) > 1 else "") + ", GPDM d = 6, "
             f"{s.get('iters') or 200} L-BFGS iterations at most; crossfades of "
             f"{s.get('transition_frames', default_tf)} frames."
             + (f" The banks' pose block: weight {s['pose_weight']:g}."
                if s.get("pose_weight") else "")
             + (" The filter's settings other than the defaults: "
                + ", ".join(f"{k} = {v!r}" for k, v in sorted(s["tracker"].items())) + "."
                if s.get("tracker") else "")), ""]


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
            lines.append(f"| {row} | " + " | ".join(vals) + f" | {_frames(cells)} | "
                         f"{_fmt(ref.get(row))} |")
        lines += ["", ("Nearest training pose: a reference, not a method: the RMS left if every "
                  "frame took the best of the set's training poses (any action)."), ""]
    return lines


def _seed_tables(results: dict) -> list[str]:
    """Each budget row's RMS per seed of the filter, per protocol (when the run tracked with
    several seeds)."""
    lines = []
    for protocol, features in results.get("budget", {}).items():
        for feature, table in features.items():
            # a row has seed_rms only when its tracks were pooled over several seeds
            rows = {row: cells["seed_rms"] for row, cells in table.items() if "seed_rms" in cells}
            if not rows:
                continue
            n = max(len(v) for cells in rows.values() for v in cells.values())
            lines += [(f"### Seed spread, {feature}, {protocol} protocol: RMS (mm) over {n} "
                       "seeds of the filter, mean [lowest - highest]"), "",
                      ("The tables above pool the seeds (the RMS over every seed's frames); the "
                       "lowest mean of each row in bold. A difference between two methods "
                       "smaller than their spread is not an ordering."), "",
                      "| | " + " | ".join(METHODS) + " |", "|---" * (len(METHODS) + 1) + "|"]
            for row, cells in rows.items():
                means = {m: float(np.mean(cells[m])) for m in METHODS if cells.get(m)}
                best = min(means, key=means.get) if means else None
                vals = []
                for m in METHODS:
                    if m not in means:
                        vals.append("-")
                        continue
                    cell = f"{_fmt(means[m])} [{_fmt(min(cells[m]))} - {_fmt(max(cells[m]))}]"
                    vals.append(f"**{cell}**" if m == best else cell)
                lines.append(f"| {row} | " + " | ".join(vals) + " |")
            lines.append("")
    return lines


def _frames(cells: dict) -> str:
    """A row's frames, and those left out for want of a model."""
    k = cells.get("no_model") or 0
    return f"{cells.get('frames', '-')}" + (f" (+{k} no model)" if k else "")


def _budget_tables(results: dict) -> list[str]:
    budget = results.get("budget", {})
    if not budget:
        return []
    cols = [c for c in COLUMNS]
    lines = ["## Where the error comes from (error budget)", "",
             ("RMS joint error (mm) over the same frames: the nearest training pose (any "
              "action: the representation floor), the model floor (per frame, the best "
              "pose any model of the independent bank expresses, each at its best latent "
              "point, `tracker.budget.model_floor_mm`), the feature optimum (per frame, the "
              "pose at the latent point of any model that Eq. 1 scores highest on the frame's "
              "own feature, with no dynamics and no particles, `tracker.budget."
              "feature_optimum`), the oracle-selection track (M5's filter with its particles "
              "held in the true action's model), and M1-M5. Model floor to feature optimum: "
              "what the features cannot tell apart; feature optimum to oracle: what the "
              "filter's dynamics add (negative) or lose; oracle to M5: choosing the model. "
              "`budget.png` draws these per set."), "", f"{results.get('no_model_rule', '')}", ""]
    for protocol, by_feature in budget.items():
        for feature, table in by_feature.items():
            lines += [f"### {feature}, {protocol} protocol", "",
                      "| | " + " | ".join(FIGURE_NAMES.get(c, c) for c in cols)
                      + " | frames | M5 selection away (%) |", "|---" * (len(cols) + 3) + "|"]
            for row, cells in table.items():
                sel = (cells.get("selection_away") or {}).get("M5")
                lines.append(f"| {row} | " + " | ".join(_fmt(cells.get(c)) for c in cols)
                             + f" | {_frames(cells)} | "
                             + f"{_fmt(None if sel is None else 100 * sel, 0)} |")
            lines.append("")
            lines += _naming_table(feature, protocol, table)
    return lines


_NAMING = (*NAMING, *METHODS)
"""The naming table's columns: the budget figures that name an action, then M1-M5."""


def _naming_table(feature: str, protocol: str, table: dict) -> list[str]:
    """The selection half of the budget: per row, the share of frames away from transitions
    on which each figure names the true action (its pose's action), beside the methods'."""
    rows = [(row, cells.get("selection_away") or {}) for row, cells in table.items()]
    if not any(any(c in sel for c in NAMING) for _, sel in rows):
        return []
    lines = [(f"Naming the action, {feature}, {protocol} protocol: frames away from "
              f"transitions ({SELECTION_MARGIN} either side) on which each names the true "
              "action (%). The nearest training pose's action is what the poses alone tell "
              "apart; the model floor's, what the bank can express; the feature optimum's, "
              "what one frame's features tell, with no dynamics. A method above the first "
              "two names the action from the motion over time, which no single pose shows."),
             "",
             "| | " + " | ".join(FIGURE_NAMES.get(c, c) for c in _NAMING) + " |",
             "|---" * (len(_NAMING) + 1) + "|"]
    for row, sel in rows:
        lines.append(f"| {row} | " + " | ".join(
            _fmt(None if sel.get(c) is None else 100 * sel[c], 0) for c in _NAMING) + " |")
    return lines + [""]


def _protocols(results: dict) -> list[str]:
    """The LOSO groups and the two protocols side by side."""
    lines = []
    for n, s in sorted(results.get("sets", {}).items()):
        loso = s.get("protocols", {}).get("loso")
        if not loso:
            continue
        if not lines:
            lines = ["## Leave-one-subject-out protocol", "",
                     ("Each action is trained on every subject that performs it except the "
                      "test sequence's (CMU subjects 2, 7, 8, 9 and 35, and the sets' other "
                      "training subjects); one group of banks per left-out subject."), ""]
        for g in loso["groups"]:
            lines.append(f"- Set {n} `{g['group']}` (subject {g['left_out']} left out; "
                         f"sequences {', '.join(g['sequences'])}): "
                         + "; ".join(f"{a}: {', '.join(c)}" for a, c in g["training"].items())
                         + (f"; no model: {', '.join(g['missing'])}" if g["missing"] else ""))
        if loso.get("not_in_protocol"):
            lines.append(f"- Set {n}, not in the protocol (no left-out subject of it): "
                         + ", ".join(loso["not_in_protocol"]))
    if lines:
        lines.append("")
    comparison = results.get("protocol_comparison", {})
    for feature, rows in comparison.items():
        ps = [p for p in ("paper", "loso") if any(p in r for r in rows.values())]
        cols = [c for c in (NEAREST_POSE, MODEL_FLOOR, FEATURE_OPTIMUM, ORACLE, "M5")
                if any(c in r.get(p, {}) for r in rows.values() for p in ps)]
        lines += [(f"### The two protocols side by side, {feature} (RMS mm over the sequences "
                   "and frames both score)"), "",
                  "| | " + " | ".join(f"{FIGURE_NAMES.get(c, c)} ({p})" for p in ps for c in cols)
                  + " | frames | sequences |", "|---" * (len(ps) * len(cols) + 3) + "|"]
        for row, cells in rows.items():
            lines.append(f"| {row} | " + " | ".join(_fmt(cells.get(p, {}).get(c))
                                                    for p in ps for c in cols)
                         + f" | {cells['frames']} | {cells['sequences']} |")
        lines.append("")
    return lines


def _learning(results: dict) -> list[str]:
    rows = results.get("learning", [])
    if not rows:
        return []
    kinds = [k for k in BANK_KINDS if any(k in r["banks"] for r in rows)]
    method = {k: "/".join(m for m in METHODS if METHOD_BANK_KIND[m] == k) for k in kinds}
    lines = ["## Learning time (Sec. 4.4; issue 11 section 6)", "",
             ("Each bank's own training, wall seconds (CPU seconds of the process that trained "
              "it, one torch thread; with several workers, banks train side by side, one per "
              "worker); the independent bank includes its transition paths and their "
              "features. Stopped: the GPDMs' L-BFGS stop (converged / max_iter)."), "",
             "| set | protocol | group | feature | actions | frames | "
             + " | ".join(f"{k} ({method[k]})" for k in kinds)
             + " | unified / independent, wall (CPU) |", "|---" * (len(kinds) + 7) + "|"]
    def cell(b: dict | None) -> str:
        if not b:
            return "-"
        stop = ", ".join(f"{v} {w}" for w, v in sorted(b.get("stopped", {}).items()))
        return f"{b['wall_s']:.1f} ({b['cpu_s']:.1f}); {b['iterations']} it., {stop}"

    for r in rows:
        ratio = r.get("ratio_unified_over_independent", {})
        lines.append(f"| {r['set']} | {r['protocol']} | {r['group'] or '-'} | {r['feature']} | "
                     f"{r['actions']} | {r['frames']} | " + " | ".join(cell(r["banks"].get(k)) for k in kinds)
                     + f" | {_fmt(ratio.get('wall_s'), 2)} ({_fmt(ratio.get('cpu_s'), 2)}) |")
    lines.append("")
    return lines


def _selection_tables(results: dict) -> list[str]:
    lines = []
    for feature, table in results.get("selection", {}).items():
        lines += [(f"### Model selection, {feature}: frames whose selected model is the true "
                  "action, all frames / away from transitions "
                  f"({SELECTION_MARGIN} frames either side) (%)"), "",
                  "| | " + " | ".join(METHODS) + " |", "|---" * (len(METHODS) + 1) + "|"]
        for row, cells in sorted(table.items()):
            lines.append(f"| {row} | " + " | ".join(_pct(cells.get(m)) for m in METHODS) + " |")
        lines.append("")
    return lines


def _met(v: bool | None) -> str:
    return "n/a" if v is None else ("met" if v else "missed")


def _targets(results: dict) -> list[str]:
    targets = results.get("targets", [])
    if not targets:
        return []
    lines = [f"## Targets ({targets[0]['feature']}, every T2 row; issue 11 section 7)", ""]
    for t in targets:
        g = t["targets"]
        lowest = "yes" if t["M5_lowest"] else f"no (lowest: {t['lowest']})"
        near, model = t.get("M5_over_nearest_pose"), t.get("M5_over_model_floor")
        sel = t.get("M5_selection_away")
        line = (f"- {t['row']}: M5 {t['M5_mm']:.1f} mm, M3 {t['M3_mm']:.1f} mm. M5 lowest of "
                f"the five: {lowest}; M5 {t['M5_below_M3_pct']:.0f}% below M3 (target >= "
                f"{100 * (1 - g['below_m3']):.0f}%: {_met(t['M5_below_M3'])}); "
                f"{_fmt(near, 2)} x the nearest training pose ({_fmt(t.get('nearest_pose_mm'))} "
                f"mm; target <= {g['floor']}: {_met(t['M5_near_floor'])}); {_fmt(model, 2)} x "
                f"the model floor ({_fmt(t.get('model_floor_mm'))} mm; target <= "
                f"{g['model_floor']}: {_met(t['M5_near_model_floor'])}); selection away from "
                f"transitions {_fmt(None if sel is None else 100 * sel, 0)}% (target >= "
                f"{100 * g['selection']:.0f}%: {_met(t['M5_selects'])})")
        if t.get("paper_M5_mm") is not None:
            line += ("; at or below the paper's "
                     f"{t['paper_M5_mm']:.0f} mm: " + ("met" if t["M5_at_or_below_paper"] else
                                                       f"missed by {t['M5_mm'] - t['paper_M5_mm']:.1f} mm"))
        lines.append(line + ".")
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
            per = q.get("frames_per_action", {})
            mixed = (": " + ", ".join(f"{a} {k}" + ("" if a in s["actions"] else " (no model)")
                                      for a, k in per.items())) if len(per) > 1 else ""
            lines.append(f"- {q['t']} `{name}` ({q['kind']}, {q['frames']} frames{mixed}"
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
    """tables.md: Tables 1 and 2 (ours, the paper's in parentheses), selection, the error
    budget, targets, limits, the LOSO protocol, learning times, the sets, per sequence.

    ``results``: the JSON form (``to_jsonable`` of ``build_results``, or ``load_results``);
    the paper's values are its own, or ``sets.toml``'s when it has none.
    """
    spec = load_spec()
    meta = results.get("meta", {})
    # a run of an experiment file without [paper] has {}: not the built-in sets' values
    paper = results.get("paper", spec.paper)
    lines = ["# The paper's experiment on real mocap (Tables 1, 2 and Figure 14)", ""]
    if meta:
        lines += _header(meta, spec.settings.transition_frames)
    lines += _error_tables(results, paper) + _seed_tables(results) + _selection_tables(results)
    lines += _budget_tables(results) + _targets(results)
    if results.get("limits"):
        lines += ["## What limits the results", ""] + [f"- {x}" for x in results["limits"]] + [""]
    lines += _protocols(results) + _learning(results) + _sets(results) + _per_sequence(results)
    fig = results.get("figure14")
    if fig:
        lines += ["## Figure 14", "",
                  (f"`figure14.png`: per-frame error of M1-M5 over Set {fig['set']} "
                   f"`{fig['sequence']}` ({fig['feature']}), transitions shaded; "
                   "`figure14.rrd`: its rerun recording (`rerun figure14.rrd`)."), ""]
    timing = meta.get("timing") if meta else None
    if timing:
        lines += ["## Time (s)", "", "Wall time per phase: "
                  + ", ".join(f"{k} {v:.0f}" for k, v in timing.items())
                  + f" ({meta.get('jobs', 1)} worker process(es))."]
        if meta.get("work"):
            lines.append("The jobs' own seconds, summed over the workers: "
                         + ", ".join(f"{k} {v:.0f}" for k, v in meta["work"].items()) + ".")
        lines.append("")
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
