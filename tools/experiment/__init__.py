"""``hulltrack experiment``: the paper's Tables 1 and 2 and Figure 14 on real mocap (Sec. 6).

Every sequence (training and test) is a window of a real mocap file of ../shared/data,
rendered by the synthetic studio (8 cameras, ``ring_rig``, treadmill placement),
reconstructed (15 mm voxels) and described; per set three banks are trained (independent for
M3-M5, unified for M1, topological for M2) with volume descriptors and again with shape
contexts, and every test sequence is tracked by M1-M5.

Modules
-------
- ``sets.toml``: the data: every set's training and test clips, crossfade rules, the quick
  variant's trimming, the settings and the paper's tables; its comments say how the sets
  were built from the data.
- ``sets``: reads and validates ``sets.toml`` into dataclasses (Clip, Sequence,
  ExperimentSet, Settings, ExperimentSpec).
- ``sources``: mocap windows as labelled Motions, and the T2 crossfades of them.
- ``render``: a motion rendered into a capture, cached by its spec.
- ``protocols``: which training clips serve each test sequence.
- ``floors``: the error budget's references (the nearest training pose).
- ``records``: what a run produces, per sequence and estimate.
- ``run``: the per-set loop (captures, features, banks, tracks, evaluations -> records).
- ``report``: tables, targets and markdown from the records; tables.json / tables.md.
- ``plot``: Figure 14.
- ``provenance``: the code's version and the machine.
"""

from hulltrack.tools.experiment.run import run_experiment

__all__ = ["run_experiment"]
