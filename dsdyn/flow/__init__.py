"""Optical flow: backends behind one interface, the polar mapping, input encodings, perturbations.

The same objects serve recorded episodes (`dsdyn extract-flow`) and live camera streams (the runtime),
so a planner always sees flow computed with the parameters it was trained with.
"""

from dsdyn.flow.backends import FLOW_METHODS, FlowBackend, FlowSpec, make_flow
from dsdyn.flow.encode import direct_encoding, polar_rgb, polar_rgb_uint8

__all__ = [
    "FLOW_METHODS",
    "FlowBackend",
    "FlowSpec",
    "direct_encoding",
    "make_flow",
    "polar_rgb",
    "polar_rgb_uint8",
]
