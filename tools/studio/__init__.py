"""The synthetic studio: a body model on the canonical skeleton, an Open3D ray-casting
renderer of the studio and ``synthesize_capture`` (motion -> capture directory)."""

from hulltrack.tools.studio.body import BodyModel, BodyShape
from hulltrack.tools.studio.render import RenderedFrame, StudioConfig, StudioRenderer
from hulltrack.tools.studio.synth import place_motion, synthesize_capture

__all__ = ["BodyModel", "BodyShape", "RenderedFrame", "StudioConfig", "StudioRenderer",
           "place_motion", "synthesize_capture"]
