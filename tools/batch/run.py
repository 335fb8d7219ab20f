"""``run_batch``: the stages of many captures as one Dask graph, with one progress bar.

The graph has one task per capture and stage (``tasks.run_task``); a capture's stages are
chained (each waits for the one before it, so no two tasks ever write one capture), and
different captures are independent, so the scheduler runs as many side by side as there are
workers. A task that raises marks its capture failed (the stages after it do not run) and
the other captures go on; a task whose worker dies is rerun elsewhere by the scheduler (up
to ``distributed.scheduler.allowed-failures`` times), which is safe because every task is
idempotent and every write atomic (``tasks``).
"""

from __future__ import annotations

import contextlib
import logging
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hulltrack.tools.batch.cluster import dashboard_link, open_client
from hulltrack.tools.batch.summary import capture_rows, write_summary
from hulltrack.tools.batch.tasks import STAGE_ORDER, STAGES, BatchSettings, run_task
from hulltrack.tools.progress import bar

log = logging.getLogger(__name__)
__all__ = ["BatchResult", "order_stages", "run_batch"]


@dataclass
class BatchResult:
    """What a batch did: the summary (``summary.json``), every task's record and every
    failed task's error, keyed by (capture, stage)."""

    summary: dict
    records: dict[tuple[str, str], dict] = field(default_factory=dict)
    errors: dict[tuple[str, str], str] = field(default_factory=dict)

    @property
    def failed(self) -> list[str]:
        """The captures of which a stage failed."""
        return [r["capture"] for r in self.summary["captures"] if r["status"] == "failed"]

    @property
    def exit_code(self) -> int:
        """0 when every capture went through, 1 when one failed."""
        return 1 if self.failed else 0


def order_stages(stages: Sequence[str]) -> list[str]:
    """The stages asked for, each once, in ``STAGE_ORDER``; an unknown one is an error."""
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise ValueError(f"unknown batch stage(s) {unknown}; known: {list(STAGE_ORDER)}")
    if not stages:
        raise ValueError(f"a batch needs at least one stage of {list(STAGE_ORDER)}")
    return [s for s in STAGE_ORDER if s in stages]


def _error_text(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_batch(captures: Sequence[Path], stages: Sequence[str], settings: BatchSettings,
              out: Path | None = None, scheduler: str | None = None,
              workers: int | None = None, progress: bool = True, client: Any = None,
              say=print) -> BatchResult:
    """Run ``stages`` on every capture; the summary, also written to ``out`` when given.

    Parameters
    ----------
    captures : capture directories (``inputs.resolve_captures``)
    stages : of ``tasks.STAGE_ORDER``; run in that order on each capture
    settings : ``tasks.resolve_settings``
    out : folder for ``summary.json`` and ``summary.md`` (None: not written)
    scheduler : address of a running Dask scheduler; None: an embedded LocalCluster of
        ``workers`` processes (default one per core)
    client : an open ``distributed.Client`` to use instead (tests, benchmarks)
    say : where the dashboard line goes
    """
    stages = order_stages(stages)
    if {"track", "evaluate"} & set(stages) and settings.bank is None:
        raise ValueError("the track and evaluate stages need a bank (--bank)")
    if settings.budget and "evaluate" not in stages:
        raise ValueError("--budget is the evaluate stage's: add evaluate to --stages")
    caps = [str(Path(c).resolve()) for c in dict.fromkeys(captures)]
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if client is None:
            client = stack.enter_context(open_client(scheduler, workers))
        n_workers = len(client.nthreads())
        link = dashboard_link(client)
        say(f"batch: {len(caps)} captures x {len(stages)} stages on {n_workers} worker(s)"
            + (f"; dashboard {link}" if link else ""))
        futures: dict[Any, tuple[str, str]] = {}
        tag = uuid.uuid4().hex[:8]
        for c in caps:
            prev: list = []
            for s in stages:
                f = client.submit(run_task, s, c, settings, *prev, pure=False,
                                  key=f"{s}-{Path(c).name}-{tag}-{len(futures)}")
                futures[f] = (c, s)
                prev = [f]
        from distributed import as_completed

        records: dict[tuple[str, str], dict] = {}
        errors: dict[tuple[str, str], str] = {}
        b = bar("batch", total=len(futures), unit="task", enabled=progress)
        try:
            for f in as_completed(list(futures)):
                where = futures[f]
                if f.status == "finished":
                    records[where] = f.result()
                else:
                    errors[where] = _error_text(f.exception())
                b.update()
                b.set_postfix(failed=len({c for c, _ in errors}))
        finally:
            b.close()
        client.cancel(list(futures))
    seconds = time.perf_counter() - t0
    rows = capture_rows(caps, stages, records, errors)
    per_worker: dict[int, float] = {}
    for r in records.values():
        per_worker[r["pid"]] = max(per_worker.get(r["pid"], 0.0), r["peak_rss_mb"])
    summary = {"stages": stages, "workers": n_workers, "seconds": seconds,
               "captures": rows, "failed": sum(r["status"] == "failed" for r in rows),
               "peak_rss_mb": max(per_worker.values(), default=None),
               "peak_rss_mb_per_worker": {str(k): v for k, v in sorted(per_worker.items())},
               "settings": settings}
    if out is not None:
        write_summary(summary, out)
    for r in rows:
        if r["error"]:
            log.error("batch: %s: failed at %s", r["capture"], r["error"])
    return BatchResult(summary, records, errors)
