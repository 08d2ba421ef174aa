"""The Flow-Planner: a flow-matching policy over action chunks, conditioned on RGB, motion, text and state.

One module per model: `config` (variants, `PlannerConfig`), `flow` (the flow-matching core),
`encoders` (image tokenisers), `transformer` (the end-to-end head), `state` (the MLP planner on state),
`estimating` (the estimate head: perception, then the state planner); RTC guidance is `dsdyn.models.rtc`.

Prefix tokens: E_rgb tokens of every camera (shared weights, plus a camera embedding), E_motion tokens
of every camera (same architecture over the polar flow image, the direct flow encoding or the frame
`stride` steps back, depending on the variant), instruction tokens and one robot-state token. The
prefix is encoded once per chunk by a transformer; the action expert then denoises a chunk of H
actions, its tokens attending to each other and to the encoded prefix (never the other way round).

Flow matching follows openpi: x_t = t * noise + (1 - t) * actions, the network predicts the velocity
noise - actions, t ~ Beta(1.5, 1) * 0.999 + 0.001, and sampling integrates from t = 1 to t = 0 with
Euler steps. Everything is in normalised units (see `Normalizer`).

Robot state, as the planner sees it: the 7 commanded joint targets and the last gripper command
(`qtarget` and `gripper_cmd`), the state a latency-aware runtime rolls forward by adding the deltas of
the actions still buffered.
"""

from typing import TYPE_CHECKING

from dsdyn.lazy import lazy_names
from dsdyn.models.planner.config import (
    ACTIVATIONS,
    ENCODERS,
    HEADS,
    INPUTS,
    NO_TIME_SHIFT,
    OUTLIER_STD,
    PROPRIO_DIM,
    STATE_VARIANTS,
    VARIANTS,
    PlannerConfig,
    Variant,
)

if TYPE_CHECKING:
    from dsdyn.models.planner.flow import FlowMatching

__getattr__ = lazy_names(
    __name__,
    {  # the networks, imported on first use: the config above needs no torch (a command's --help)
        "ConvTokens": "dsdyn.models.planner.encoders",
        "KeypointTokens": "dsdyn.models.planner.encoders",
        "SpatialSoftmax": "dsdyn.models.planner.encoders",
        "image_encoder": "dsdyn.models.planner.encoders",
        "EstimatingPlanner": "dsdyn.models.planner.estimating",
        "FlowMatching": "dsdyn.models.planner.flow",
        "mlp": "dsdyn.models.planner.flow",
        "sample_time": "dsdyn.models.planner.flow",
        "time_embedding": "dsdyn.models.planner.flow",
        "StatePlanner": "dsdyn.models.planner.state",
        "FlowPlanner": "dsdyn.models.planner.transformer",
        "Guidance": "dsdyn.models.rtc",
        "rtc_weights": "dsdyn.models.rtc",
    },
)


def build_planner(cfg: PlannerConfig) -> "FlowMatching":
    """The planner a config describes (its `inputs` and `head` pick the model)."""
    from dsdyn.models.planner.estimating import EstimatingPlanner
    from dsdyn.models.planner.state import StatePlanner
    from dsdyn.models.planner.transformer import FlowPlanner

    if cfg.inputs == "state":
        return StatePlanner(cfg)
    if cfg.inputs == "images":
        if cfg.head not in HEADS:
            raise ValueError(f"unknown planner head {cfg.head!r}; one of {', '.join(HEADS)}")
        return EstimatingPlanner(cfg) if cfg.head == "estimate" else FlowPlanner(cfg)
    raise ValueError(f"unknown planner inputs {cfg.inputs!r}; one of {', '.join(INPUTS)}")


__all__ = [
    "ACTIVATIONS",
    "ENCODERS",
    "HEADS",
    "INPUTS",
    "NO_TIME_SHIFT",
    "OUTLIER_STD",
    "PROPRIO_DIM",
    "STATE_VARIANTS",
    "VARIANTS",
    "ConvTokens",
    "EstimatingPlanner",
    "FlowMatching",
    "FlowPlanner",
    "Guidance",
    "KeypointTokens",
    "PlannerConfig",
    "SpatialSoftmax",
    "StatePlanner",
    "Variant",
    "build_planner",
    "image_encoder",
    "mlp",
    "rtc_weights",
    "sample_time",
    "time_embedding",
]
