"""``hulltrack batch``: the single commands' stages over many captures, as one Dask graph.

Modules
-------
- ``inputs``: the captures of a batch (globs, or a file of paths), resolved and deduplicated.
- ``cluster``: the engine: an embedded ``LocalCluster`` (one single-threaded worker process
  per core, BLAS and torch pinned to one thread) or an existing scheduler's address.
- ``tasks``: one task per capture and stage (``STAGES``: reconstruct, describe, track,
  evaluate), each through the capture's own cache, idempotent, under the capture's lock.
- ``summary``: the per-capture table (frames, re-spreads, RMS, time, error) as JSON and
  markdown.
- ``run``: ``run_batch``: builds the graph (the stages of one capture chained, the captures
  side by side), shows the progress bar, collects failures without stopping the others.
"""

from hulltrack.tools.batch.run import BatchResult, run_batch

__all__ = ["BatchResult", "run_batch"]
