"""The procedural studio's subjects: the training subject, and a test subject of other build.

The demo trains on one body and tests on the other, so that tracking must generalize across
proportions as it must between the paper's training and test subjects.
"""

from __future__ import annotations

from hulltrack.motion.procedural import BodyParams

__all__ = ["SUBJECTS", "body_params"]

SUBJECTS: dict[str, BodyParams] = {
    "training": BodyParams(),
    "test": BodyParams(height=1.62, leg_ratio=0.50, shoulder_width=0.33, hip_width=0.23,
                       name="test subject"),
}


def body_params(which: str) -> BodyParams:
    """The body proportions of subject ``which`` ("training" or "test")."""
    try:
        return SUBJECTS[which]
    except KeyError:
        raise ValueError(f"unknown subject {which!r}; one of {sorted(SUBJECTS)}") from None
