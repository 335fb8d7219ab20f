"""``hulltrack experiment``: the paper's Tables 1 and 2 and Figure 14 on real mocap (Sec. 6),
with issue 11's error budget, leave-one-subject-out protocol, Set 4 and learning times.

Every sequence (training and test) is a window of a real mocap file of ../shared/data,
rendered by the synthetic studio (8 cameras, ``ring_rig``, treadmill placement),
reconstructed (15 mm voxels) and described; per set and protocol (the paper's; LOSO on Sets
2 and 3) three banks are trained per group of test sequences (independent for M3-M5,
unified for M1, topological for M2) with volume descriptors and again with shape contexts,
and every test sequence is tracked by M1-M5 and the oracle-selection M5, beside its floors
(nearest training pose, model floor). Frames whose action has no model are tracked but left
out of every figure (``report.NO_MODEL_RULE``).

Modules
-------
- ``sets.toml``: the data: every set's training and test clips, crossfade rules, the quick
  variant's trimming, the settings and the paper's tables; its comments say how the sets
  were built from the data.
- ``sets``: reads and validates ``sets.toml`` into dataclasses (Clip, Sequence,
  ExperimentSet, Settings, ExperimentSpec).
- ``sources``: mocap windows as labelled Motions, and the T2 crossfades of them.
- ``render``: a motion rendered into a capture, cached by its spec.
- ``protocols``: which training clips serve each test sequence (paper, loso).
- ``floors``: the error budget's floors per sequence (nearest training pose, model floor)
  and which frames have a model.
- ``records``: what a run produces, per sequence and estimate (methods and budget figures).
- ``run``: the per-set loop (captures, features, banks and their times, tracks, floors ->
  records).
- ``budget``: the error-budget tables, the two protocols side by side, the section 7
  targets and the budget's numbers of a missed one.
- ``report``: Tables 1 and 2, selection, learning times and markdown from the records;
  tables.json / tables.md.
- ``plot``: Figure 14 and the budget figure (budget.png).
- ``provenance``: the code's version and the machine.
"""

from hulltrack.tools.experiment.run import run_experiment

__all__ = ["run_experiment"]
