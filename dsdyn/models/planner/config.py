"""What every Flow-Planner is built from: its variants (which inputs each ablation keeps) and
`PlannerConfig`, the constructor arguments a checkpoint's config.json holds. No torch: a config can be
read, compared and printed without the networks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Variant:
    """One planner variant: its motion stream and whether it trains with the time shift."""

    description: str
    motion: Literal["none", "polar", "direct", "past"]
    """The motion stream E_motion reads: none, the polar flow image (3 channels), the direct 2-channel
    flow encoding, or the frame `flow_stride` steps back (3 channels)."""
    time_shift: bool
    """Trained with the future-state (time-shift) augmentation."""

    @property
    def motion_channels(self) -> int:
        return {"none": 0, "polar": 3, "direct": 2, "past": 3}[self.motion]

    @property
    def uses_flow(self) -> bool:
        return self.motion in ("polar", "direct")


VARIANTS: dict[str, Variant] = {
    "full": Variant("RGB + polar flow + time shift (DSDyn)", "polar", True),
    "no-flow": Variant("RGB + time shift (VLASH)", "none", True),
    "no-future": Variant("RGB + polar flow, no time shift", "polar", False),
    "direct-flow": Variant("the 2-channel flow instead of the polar image", "direct", True),
    "frame-stack": Variant("the past frame instead of flow", "past", True),
    "base": Variant(
        "RGB only, no time shift (the plain VLA the execution-scheme baselines run)", "none", False
    ),
}
NO_TIME_SHIFT = tuple(name for name, v in VARIANTS.items() if not v.time_shift)
INPUTS = ("images", "state")
HEADS = ("transformer", "estimate")
ENCODERS = ("keypoints", "pool")
"""The transformer head's image tokenisers (`PlannerConfig.encoder`)."""
ACTIVATIONS = ("gelu", "relu")
"""The estimate head's encoder nonlinearities (`PlannerConfig.encoder_activation`; their modules:
`encoders.NONLINEARITY`)."""
PROPRIO_DIM = 11
"""The measured robot part at the front of the object features (joints 7, gripper 1, TCP 3): what an
image planner reads as it is; the rest (the objects) it has to estimate from its images."""
STATE_VARIANTS = ("full", "base")
"""On state there is no motion stream: a planner is trained with time shift (full) or without (base)."""
OUTLIER_STD = 10.0
"""Perception targets are clipped to this many standard deviations of the demonstrations: an object
knocked or flung by a policy (DAgger data) otherwise rules the loss (the recipe's DAgger set reaches
525 std, mean square 17 against 0.84 on demonstrations, whose largest is 28)."""


@dataclass(frozen=True)
class PlannerConfig:
    """Everything needed to rebuild a Flow-Planner (saved as the checkpoint's config.json)."""

    variant: str = "full"
    """One of VARIANTS (on state: full or base, with or without time shift)."""
    inputs: str = "images"
    """One of INPUTS: "images" (RGB, motion, text, state: the Flow-Planner) or "state" (the robot
    state, the objects' state and the instruction: the paper's MLP planner of its Kinetix study)."""
    cameras: tuple[str, ...] = ("front", "wrist")
    image_size: int = 64
    """Camera resolution the planner was trained on (set from the data)."""
    conv_width: int = 16
    """Channels of the first conv stage of each image encoder (doubling in the second)."""
    dim: int = 64
    head: str = "transformer"
    """images: how the planner reads its image features, one of HEADS. "transformer": image tokens,
    words and state form a prefix that a transformer action expert attends to (the first design).
    "estimate": perception, then planning: the image features are read into an estimate of the
    objects' state (the state track's object features, learned first from the demonstrations'
    privileged state) and the state track's MLP plans from that estimate (see `EstimatingPlanner`)."""
    encoder: str = "keypoints"
    """transformer head: image tokeniser, one of ENCODERS: "keypoints" (spatial-softmax keypoints, one
    token each) or "pool" (the first design: a feature map average-pooled to a grid; old checkpoints)."""
    tokens_side: int = 3
    """pool: each image becomes tokens_side x tokens_side tokens."""
    keypoints: int = 16
    """keypoints: tokens per image, each the expected image position of one learned feature map."""
    keypoint_stride: int = 4
    """keypoints: pixels per attention-map cell (4: the trunk's quarter-resolution maps; 2: half
    resolution, a fine branch over the image added to the trunk's logits, which measured 1.9x slower
    per training step with no better target error after 500 steps)."""
    prefix_layers: int = 1
    expert_layers: int = 2
    heads: int = 4
    mlp_ratio: int = 2
    horizon: int = 10
    """Actions per chunk (H)."""
    action_dim: int = 8
    state_dim: int = 8
    vocab_size: int = 512
    max_text: int = 12
    flow_steps: int = 10
    """Euler steps from noise to actions at inference."""
    max_shift: int = 4
    """Largest time shift D of the future-state augmentation (0: none)."""
    shift_input: bool = False
    """state, estimate head, trained with time shift: the planner is also told the shift d, the
    actions its state was rolled forward through (training: the sample's shift; at run time: the
    pending actions the scheme rolled through, 0 without roll-forward). Without it a robot at rest
    looks the same at every d while the objects have moved on, so the planner averages over d."""
    aux_dim: int = 6
    """Outputs of the auxiliary head (0: none). While training, a learned prefix token is regressed
    onto the moving target's position relative to the TCP and its velocity (privileged state, known
    in demonstrations), so the image encoders learn where the target is; nothing acts on it."""
    object_dim: int = 0
    """state, estimate head: length of the object features (see `dsdyn.models.inputs.object_features`)."""
    geometric_slots: int = 0
    """estimate head: the first this many front keypoints (trained onto bodies, see
    `dsdyn.models.locate`) are also read through the fixed front camera: each one's ray cut with the
    horizontal plane at its body's typical height gives a world point that the estimator reads beside
    the image features (0: none). Measured (experiments/keypoint_geometry.py): a supervised keypoint
    with the true height locates the target to 0.3-0.6 cm where the estimator's MLP is 2.4-4 cm off."""
    geometric_prior: int = 0
    """estimate head with `geometric_slots`: the first this many tracked bodies' positions are built
    from the plane points instead of being read off them by the MLP: a learned choice of slot (which
    keypoint is body j in this scene, trained onto the task's slot), that point minus the TCP, plus the
    estimator's output as a correction (height off the plane, a body held in the hand). 0: the MLP
    estimates every position (the plane points only as inputs)."""
    geometric_correction: bool = True
    """estimate head with `geometric_prior`: the estimator's output is added to the prior's positions
    (False: the chosen plane points alone, e.g. to measure what the correction adds)."""
    geometric_wrist: bool = False
    """estimate head with `geometric_slots`: the wrist camera's keypoints give plane points too, through
    the camera where forward kinematics of the measured joints puts it (it sees the target near the
    grasp, where the arm hides it from the front camera); the prior chooses among both cameras' points."""
    motion_velocity: bool = False
    """estimate head with a motion stream: E_motion's features feed only the bodies' velocities, through
    their own MLP (beside E_rgb's features, not trained through them); positions, orientations, the
    slot choice and the context come from E_rgb alone. Measured with one estimator reading both
    streams: the front keypoints 1.35 px off on held-out episodes against 1.14 without a motion
    stream, the target 3.6 cm off against 2.6."""
    encoder_activation: str = "gelu"
    """estimate head: the nonlinearity of E_rgb's and E_motion's convolutional trunks, one of
    ACTIVATIONS (gelu, relu). GELU is about a fifth of a perception step's CPU time on
    2 cores (`benchmarks/results/planner_speed_ops.json`), but ReLU measured only 12.9 against 14.0
    minutes a cpu-preset run (`benchmarks/results/planner_minutes/seed0.json`, one training seed)."""
    keypoint_spread: bool = False
    """estimate head: each keypoint's log attention spread joins its features (`SpatialSoftmax`), so
    the estimator and the slot choice read how sure every keypoint is beside where it is: a keypoint
    whose body is hidden spreads over the image (experiments/hidden_target.py), and the prior can then
    take the body from the other camera's keypoint."""
    keypoint_offsets: bool = False
    """estimate head: each E_rgb keypoint's attention cells also regress where the thing they see is
    centred (`SpatialSoftmax`'s `offsets`), and the keypoint is the attention's expectation of those
    centres instead of its own cells': cells on the visible part of a partly hidden body can point at
    its centre, which the expectation over the visible part alone misses (experiments/occluded_reading.py)."""
    object_velocities: bool = True
    """state: the planner reads the objects' velocities (False: they are zeroed, and it sees where
    each object is at one instant only: the velocity-blind planner, DynBench's certificate that motion
    matters, benchmarks/motion_certificate.sh)."""
    hidden: int = 256
    """state, estimate head: width of the MLPs."""
    mlp_layers: int = 3
    """state, estimate head: hidden layers of the velocity MLP."""
    flow_method: str = "dis"
    flow_quality: str = "ultrafast"
    flow_stride: int = 4
    flow_max_speed: float = 4.0

    @property
    def motion_channels(self) -> int:
        return 0 if self.inputs == "state" else VARIANTS[self.variant].motion_channels

    def serves(self, variant: str) -> bool:
        """Whether this planner is what a method needing `variant` runs: that variant itself or, on
        state (no motion stream), any variant trained the same way (with or without time shift)."""
        if self.inputs == "state":
            return VARIANTS[variant].time_shift == VARIANTS[self.variant].time_shift
        return variant == self.variant

    @property
    def uses_flow(self) -> bool:
        """Whether the motion stream is optical flow (so the runtime must compute it)."""
        return self.inputs == "images" and VARIANTS[self.variant].uses_flow

    @property
    def estimates_objects(self) -> bool:
        """Whether the planner reads its images into an estimate of the object state (the estimate
        head), so it also takes the measured robot state (qpos, gripper, ee_pos)."""
        return self.inputs == "images" and self.head == "estimate"

    @property
    def uses_past_frame(self) -> bool:
        """Whether the motion stream is the frame `flow_stride` steps back."""
        return self.inputs == "images" and VARIANTS[self.variant].motion == "past"
