"""The batch's summary table: one row per capture (frames, re-spreads, RMS, time, status,
and with ``--budget`` the track's error budget), written as ``summary.json`` and
``summary.md``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from hulltrack.tools.io.atomic import write_text
from hulltrack.tools.io.jsonio import write_json

__all__ = ["capture_rows", "format_markdown", "write_summary"]


def capture_rows(captures: Sequence[str], stages: Sequence[str],
                 records: Mapping[tuple[str, str], dict],
                 errors: Mapping[tuple[str, str], str]) -> list[dict]:
    """One row per capture from its stages' records and errors (keyed by (capture, stage)).

    A capture failed when one of its stages did; the error is its first failed stage's (the
    stages after it did not run). ``cached``: the stages whose result was already there.
    """
    rows = []
    for c in captures:
        recs = [records[(c, s)] for s in stages if (c, s) in records]
        failed = next((s for s in stages if (c, s) in errors), None)
        row: dict = {"capture": c, "status": "failed" if failed else "ok",
                     "frames": None, "respread": None, "rms_mm": None, "budget_rms_mm": None,
                     "seconds": float(sum(r["seconds"] for r in recs)),
                     "stage_seconds": {r["stage"]: r["seconds"] for r in recs},
                     "peak_rss_mb": max((r["peak_rss_mb"] for r in recs), default=None),
                     "cached": [r["stage"] for r in recs if r.get("cached")],
                     "error": f"{failed}: {errors[(c, failed)]}" if failed else None}
        for r in recs:
            for k in ("frames", "respread", "rms_mm", "budget_rms_mm"):
                if r.get(k) is not None:
                    row[k] = r[k]
        rows.append(row)
    return rows


def _cell(v, fmt: str = "{}") -> str:
    return "" if v is None else fmt.format(v)


def format_markdown(summary: Mapping) -> str:
    """The summary as a markdown table, with the batch's totals above it."""
    rows = summary["captures"]
    failed = sum(r["status"] == "failed" for r in rows)
    budget = any(r.get("budget_rms_mm") for r in rows)  # evaluate --budget's column
    lines = [f"# Batch: {len(rows)} captures, {failed} failed",
             "",
             (f"Stages {', '.join(summary['stages'])}; {summary['workers']} worker(s); "
              f"{summary['seconds']:.1f} s wall; peak memory per worker "
              f"{_cell(summary.get('peak_rss_mb'), '{:.0f}')} MB."),
             "",
             "| capture | status | frames | re-spreads | RMS (mm) | seconds | cached | error |"
             + (" budget: nearest pose / model floor / feature optimum (mm) |" if budget else ""),
             "|---|---|---|---|---|---|---|---|" + ("---|" if budget else "")]
    for r in rows:
        error = (r["error"] or "").replace("|", "\\|").replace("\n", " ")
        line = (f"| {r['capture']} | {r['status']} | {_cell(r['frames'])} | "
                f"{_cell(r['respread'])} | {_cell(r['rms_mm'], '{:.1f}')} | "
                f"{r['seconds']:.2f} | {', '.join(r['cached'])} | {error} |")
        if budget:
            b = r.get("budget_rms_mm") or {}
            line += " " + " / ".join(_cell(b.get(k), "{:.1f}") for k in
                                     ("nearest_training_pose", "model_floor",
                                      "feature_optimum")) + " |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def write_summary(summary: Mapping, out: Path) -> tuple[Path, Path]:
    """``out/summary.json`` and ``out/summary.md`` (atomic)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return (write_json(out / "summary.json", summary),
            write_text(out / "summary.md", format_markdown(summary)))
