"""Optical flow: backends behind one interface, the polar mapping, input encodings, perturbations.

The same objects serve recorded episodes (`dsdyn extract-flow`) and live camera streams (the runtime),
so a planner always sees flow computed with the parameters it was trained with.
"""

import importlib
from typing import Any

_HOME = {  # each name, and the module that defines it: imported on first use (encode imports torch,
    # which a command's --help, reading FlowSpec's defaults through its config, has no use for)
    "FLOW_METHODS": "backends",
    "FlowBackend": "backends",
    "FlowSpec": "backends",
    "make_flow": "backends",
    "direct_encoding": "encode",
    "polar_rgb": "encode",
    "polar_rgb_uint8": "encode",
}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"dsdyn.flow.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "FLOW_METHODS",
    "FlowBackend",
    "FlowSpec",
    "direct_encoding",
    "make_flow",
    "polar_rgb",
    "polar_rgb_uint8",
]
