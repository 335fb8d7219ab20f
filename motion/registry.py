"""The one registry of feature types, bank kinds and methods (paper Sec. 6).

Everything that offers a choice among them (the CLI, the pipeline, the experiment, the demo,
the bank, the tracker) reads it here, so that a new entry is added in one place. It sits in
``motion`` because the bank is the lowest stage that needs all three names; ``descriptors``
computes the features and needs none of them.
"""

from __future__ import annotations

__all__ = ["BANK_KINDS", "FEATURE_TYPES", "METHODS", "METHOD_BANK_KIND"]

FEATURE_TYPES: tuple[str, ...] = ("volume", "shape-context")
"""Sec. 5.1: the cylindrical volume descriptor of the hull, and shape contexts of one view."""

BANK_KINDS: tuple[str, ...] = ("independent", "unified", "topological")
"""independent: one GPDM per action joined by paths (L1-L3); unified: one GPDM of all actions
(M1); topological: the unified GPDM with the pair prior of Urtasun et al. (M2)."""

METHOD_BANK_KIND: dict[str, str] = {
    "M1": "unified",
    "M2": "topological",
    "M3": "independent",
    "M4": "independent",
    "M5": "independent",
}
"""Each method of Sec. 6 and the kind of bank it tracks with."""

METHODS: tuple[str, ...] = tuple(METHOD_BANK_KIND)
