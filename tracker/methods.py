"""The methods of Sec. 6 (M1-M5) as configurations of one filter.

Each ``MethodSpec`` says which parts of the machinery a method uses; the bank kind it runs on
is read from ``motion.registry.METHOD_BANK_KIND`` (the one registry), never restated here.
``tracker.policies.policies_for`` turns a spec into the policy objects of the loop.
"""

from __future__ import annotations

from dataclasses import dataclass

from hulltrack.motion import registry

__all__ = ["METHODS", "MethodSpec"]


@dataclass(frozen=True)
class MethodSpec:
    """How a method uses the machinery.

    name : "M1" .. "M5" (a key of ``motion.registry.METHOD_BANK_KIND``).
    portals : particles move between models through the paths (Sec. 4.3).
    single_model : all particles in the one selected model at a time (switching).
    respread_switch : M3's switch test by re-spreading.
    """

    name: str
    portals: bool
    single_model: bool
    respread_switch: bool

    @property
    def bank_kind(self) -> str:
        """The bank kind the method runs on (``motion.registry.METHOD_BANK_KIND``)."""
        return registry.METHOD_BANK_KIND[self.name]


_SPECS = (
    MethodSpec("M1", portals=False, single_model=False, respread_switch=False),
    MethodSpec("M2", portals=False, single_model=False, respread_switch=False),
    MethodSpec("M3", portals=False, single_model=True, respread_switch=True),
    MethodSpec("M4", portals=True, single_model=True, respread_switch=False),
    MethodSpec("M5", portals=True, single_model=False, respread_switch=False),
)

METHODS: dict[str, MethodSpec] = {s.name: s for s in _SPECS}
"""The methods by name, in the registry's order."""

