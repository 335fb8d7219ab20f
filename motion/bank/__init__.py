"""The model bank: one GPDM per action trained with its transition paths (Sec. 4.4, L1-L3),
and the unified baselines M1 / M2 in the same records.

- ``records``: ``ActionData`` (a training action), ``ActionModel`` (one GPDM and what each of
  its samples is), ``ModelBank``; ``to_dict`` / ``from_dict`` only.
- ``portals``: ``PathRecord`` and ``Portal``, the links between models (Sec. 4.3): which
  samples a path links, and the per-sample portal arrays the tracker reads.
- ``building``: ``build_bank`` and ``add_action`` (L1-L3, the unified / topological builds).

The bank folder (manifest, model files, hashes) is tools/io/bank_file.py.
"""

from hulltrack.motion.bank.building import (
    PAIR_STD,
    add_action,
    build_bank,
    default_pair_weight,
    heading_free,
    linear_path_features,
)
from hulltrack.motion.bank.portals import (
    PathRecord,
    Portal,
    path_portals,
    portal_arrays,
    portal_groups,
)
from hulltrack.motion.bank.records import (
    SAMPLE_FIELDS,
    ActionData,
    ActionModel,
    ModelBank,
    PathFeatureFn,
    ProgressFactory,
)

__all__ = [
    "PAIR_STD",
    "SAMPLE_FIELDS",
    "ActionData",
    "ActionModel",
    "ModelBank",
    "PathFeatureFn",
    "PathRecord",
    "Portal",
    "ProgressFactory",
    "add_action",
    "build_bank",
    "default_pair_weight",
    "heading_free",
    "linear_path_features",
    "path_portals",
    "portal_arrays",
    "portal_groups",
]
