"""Optical flow: backends behind one interface, the polar mapping, input encodings, perturbations.

The same objects serve recorded episodes (`dsdyn extract-flow`) and live camera streams (the runtime),
so a planner always sees flow computed with the parameters it was trained with.
"""

from dsdyn.lazy import lazy_names

# each name and the module that defines it: encode imports torch, which a command's --help, reading
# FlowSpec's defaults through its config, has no use for
__getattr__ = lazy_names(
    __name__,
    {
        "FLOW_METHODS": "dsdyn.flow.backends",
        "FlowBackend": "dsdyn.flow.backends",
        "FlowSpec": "dsdyn.flow.backends",
        "make_flow": "dsdyn.flow.backends",
        "direct_encoding": "dsdyn.flow.encode",
        "polar_rgb": "dsdyn.flow.encode",
        "polar_rgb_uint8": "dsdyn.flow.encode",
    },
)

__all__ = [
    "FLOW_METHODS",
    "FlowBackend",
    "FlowSpec",
    "direct_encoding",
    "make_flow",
    "polar_rgb",
    "polar_rgb_uint8",
]
