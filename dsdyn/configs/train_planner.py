"""Configuration of `dsdyn train-planner`, and the planner presets (debug, cpu, paper)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from dsdyn.configs.evaluate import EvalConfig
from dsdyn.errors import DsdynError
from dsdyn.models.inputs import OBJECT_DIM
from dsdyn.models.locate import N_SLOTS, PER_TASK
from dsdyn.models.planner import (
    ACTIVATIONS,
    ENCODERS,
    HEADS,
    INPUTS,
    NO_TIME_SHIFT,
    STATE_VARIANTS,
    VARIANTS,
    PlannerConfig,
)
from dsdyn.registry import lookup


@dataclass(frozen=True)
class TrainPlannerConfig:
    """How to train a Flow-Planner."""

    data: tuple[Path, ...] = (Path("data/flow"),)
    """Flow datasets from extract-flow (their source demos are read through them); for a planner on
    state, demonstration datasets from generate-demos."""
    out: Path = Path("artifacts/planner/full")
    model: PlannerConfig = field(default_factory=PlannerConfig)
    steps: int = 3000
    """Optimiser steps of flow matching (after `perception_steps`, for the estimate head)."""
    batch_size: int = 64
    """Global batch (split across processes under torchrun)."""
    perception_steps: int = 0
    """Estimate head: steps of the perception phase first (encoders and estimator regress the object
    state; then they are frozen and the planner trains on their estimates). Other planners: unused."""
    perception_batch: int = 64
    """Estimate head: the perception phase's global batch."""
    position_weight: float = 4.0
    """Estimate head: weight of the tracked bodies' positions in the perception loss (everything else
    weighs 1). Position is what the planner needs (experiments/results/perception_tolerance.md); with
    equal weights the orientation jitter and velocities, which one frame barely shows, took most of
    the loss and the target's position stayed at 6.4 cm after 2000 steps
    (benchmarks/results/planner_recipe/estimate/)."""
    keypoint_weight: float = 0.0
    """Estimate head: weight of the front camera's keypoint supervision in the perception loss (0:
    none): keypoint `dsdyn.models.locate.SLOTS[task][j]` of the front encoder is pulled onto the pixel
    where body j of the task is (its privileged position through the fixed camera), smooth L1 in
    pixels, so the encoder learns where the 2-5 px objects are directly. The estimate presets use 0.1:
    on the base planner it brought the held-out target error from 6.97 to 4.09 cm
    (benchmarks/results/planner_recipe/base_noise0.6_keypoints/)."""
    keypoint_cameras: tuple[str, ...] = ("front",)
    """Estimate head: the cameras whose keypoints `keypoint_weight` supervises (the wrist camera's
    labels come from the hand's pose, by forward kinematics from the measured joints). The estimate
    presets supervise both: 31.3 -> 34.0% on the base planner (paired +2.7, [-1.6, +6.9];
    benchmarks/results/planner_recipe/base_noise0.6_keypoints_wrist/)."""
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    image_shift: int = 4
    """Random-shift augmentation: each camera image (and its motion image, by the same amount) moves
    by up to this many pixels each way, edges replicated (DrQ; 0 for none)."""
    degrade: float = 0.0
    """Share of the image batches' samples whose camera images are degraded (light, contrast, flicker,
    sensor noise, occluders: `dsdyn.models.degrade`, not eval --perturb's conditions), their motion
    stream computed again from the degraded frames; with the estimate head, in the perception phase
    (0: clean images only; the estimate head's cpu and paper presets: 0.5)."""
    degrade_occlude: float = 0.5
    """Share of the degraded samples with one to three ellipses of random colour between camera and
    scene (`dsdyn.models.degrade`; eval's mid-grey box and 70% occlusion held out)."""
    degrade_cover: float = 0.0
    """Share of the degraded samples whose tracked bodies get occluders of their own, moving with them
    (`dsdyn.models.degrade`: part or all of an object hidden, as under eval's target-occlusion, whose
    box shape is held out)."""
    degrade_drop: float = 0.0
    """Chance that a degraded sample's camera image is one flat colour in both frames of its flow, each
    camera drawn alone (`dsdyn.models.degrade`: a view that shows nothing, so that the perception learns
    to read the objects from the other; eval's box over part of the image is held out)."""
    aux_weight: float = 1.0
    """Weight of the auxiliary loss (the target's relative position and velocity regressed from the
    prefix, in normalised units) beside the flow-matching loss; used when the model has an aux head."""
    val_fraction: float = 0.1
    """Share of each task's episodes held out for validation (at least one where a task has two)."""
    eval_every: int = 250
    save_every: int = 500
    val_samples: int = 128
    """Held-out frames whose chunks are sampled to measure the action error."""
    rollout_every: int = 0
    """Every this many steps (and at the end), run the planner alone in closed loop at delay 0 on
    `rollout_episodes` fixed evaluation seeds per task; success and first-stage rate go to
    metrics.jsonl and curves.png (0: never)."""
    rollout_episodes: int = 2
    rollout_execute: int = EvalConfig.execute
    """Execution horizon K of those rollouts (eval's default)."""
    init: Path | None = None
    """Start from the weights (and normaliser) of this planner checkpoint instead of random ones: the
    same model (head, variant, sizes), for example more perception steps on top of a finished run."""
    perception_from: Path | None = None
    """Estimate head: take the perception (encoders, estimator, their buffers, and the normaliser) of this
    planner checkpoint, trained on the same demonstrations, and train the planner alone on its
    estimates (no perception steps): what changes only the planning (time shift, its input) is then
    measured on one perception, in a fraction of the time."""
    estimate_noise: float = 0.0
    """Estimate head: the planner trains on its frozen perception's estimates plus Gaussian noise of
    this many times the per-dimension gap between their held-out and training errors (so they are as
    wrong as on episodes perception never saw); 0: the estimates as they are. 1 (the runs before it was
    a setting) costs the full planner 12.4 points, 61.3% -> 48.9% (docs/experiments.md, DynBench v0)."""
    zero_shift: float | None = None
    """Time-shift variants: the share of planning samples drawn at shift 0 (the rest uniform over
    1..max_shift); None: uniform over 0..max_shift, the paper's augmentation (a fifth at 0 with
    max_shift 4). More at 0 is more data for the synchronous case, less for the others."""
    seed: int = 0
    device: str = "cpu"
    cache_dir: Path = Path("data/cache")
    """Decoded, memory-mapped training arrays, keyed by the datasets' manifest hashes."""
    include_failed: bool = False
    overwrite: bool = False
    resume: bool = False


RUN_OPTIONS = ("overwrite", "resume", "out", "device", "cache_dir", "rollout_every", "rollout_episodes")
"""Fields that may differ on --resume (how the run goes, not what it makes)."""
LEGACY = {
    "image_shift": 0,
    "aux_weight": 0.0,
    "perception_steps": 0,
    "perception_batch": 64,
    "position_weight": 1.0,
    "keypoint_weight": 0.0,
    "keypoint_cameras": ["front"],  # as config.json holds it
    "perception_from": None,
    "zero_shift": None,
    "estimate_noise": 1.0,
    "degrade": 0.0,
    "degrade_occlude": 0.5,
    "degrade_cover": 0.0,
    "degrade_drop": 0.0,
}
"""What settings were before they existed (runs made then lack them): no shift, no auxiliary loss, the
planner's estimates noised."""

_DEBUG_MODEL = PlannerConfig(
    conv_width=8,
    dim=32,
    tokens_side=2,
    keypoints=4,
    prefix_layers=1,
    expert_layers=1,
    heads=2,
    horizon=4,
    flow_steps=4,
    max_shift=2,
)
PLANNER_PRESETS: dict[str, TrainPlannerConfig] = {
    "debug": TrainPlannerConfig(
        model=_DEBUG_MODEL,
        steps=30,
        batch_size=8,
        warmup_steps=5,
        eval_every=10,
        save_every=10,
        val_samples=8,
        lr=1e-3,
    ),
    "cpu": TrainPlannerConfig(steps=3500, lr=1e-3, rollout_every=1000),
    "paper": TrainPlannerConfig(
        model=PlannerConfig(
            conv_width=64,
            dim=512,
            tokens_side=8,
            keypoints=32,
            prefix_layers=6,
            expert_layers=6,
            heads=8,
            mlp_ratio=4,
            horizon=16,
            max_shift=4,
        ),
        steps=30000,
        batch_size=256,
        warmup_steps=1000,
        eval_every=1000,
        save_every=2000,
        rollout_every=2000,
        rollout_episodes=5,
        device="cuda",
    ),
}


def _state_model(**fields) -> PlannerConfig:
    """The planner on state: the paper's Kinetix protocol (an MLP, chunks of H = 8, shifts up to 4)."""
    fields = {"flow_steps": 5, **fields}  # half the Euler steps of the image planner: half its cost
    return PlannerConfig(
        inputs="state", cameras=(), object_dim=OBJECT_DIM, horizon=8, max_shift=4, aux_dim=0, **fields
    )


STATE_PRESETS: dict[str, TrainPlannerConfig] = {
    "debug": replace(
        PLANNER_PRESETS["debug"],
        model=_state_model(dim=16, hidden=32, mlp_layers=1, flow_steps=4),
        image_shift=0,
    ),
    "cpu": TrainPlannerConfig(
        model=_state_model(),
        steps=12000,
        batch_size=256,
        lr=1e-3,
        image_shift=0,
        eval_every=1000,
        save_every=2000,
    ),
    "paper": TrainPlannerConfig(
        model=_state_model(hidden=512, mlp_layers=4),
        steps=50000,
        batch_size=512,
        image_shift=0,
        eval_every=5000,
        save_every=5000,
        device="cuda",
    ),
}
"""Presets of `--inputs state` (no images: no shift augmentation, no auxiliary head, no cache)."""


def _estimate_model(**fields) -> PlannerConfig:
    """The estimating image planner: the state track's planner (chunks of H = 8, 5 Euler steps)
    planning from objects estimated by spatial-softmax encoders."""
    fields = {"flow_steps": 5, "conv_width": 16, "keypoints": 16, **fields}
    return PlannerConfig(head="estimate", object_dim=OBJECT_DIM, horizon=8, max_shift=4, aux_dim=0, **fields)


GEOMETRIC_PRIOR = {"geometric_slots": N_SLOTS, "geometric_prior": PER_TASK, "geometric_wrist": True}
"""The estimate presets' geometry prior-wrist. Measured on the base planner (docs/experiments.md):
geometry features 35.3%, prior 46.7% (paired +11.3 points [+6.9, +15.8]), prior-wrist 48.7% and 80%
first stage (+2.0 [-2.7, +6.7] against prior)."""

FUTURE_AND_MOTION = {"shift_input": True, "motion_velocity": True}
"""The estimate presets' --shift-input and --motion-velocity (each where the variant has a time shift /
a motion stream). Measured (docs/experiments.md): on state the shift input recovers 5.3 of the time
shift's 10.4 points at delay 0; on images the full planner with both reaches 39.6% against 27.8% with one
estimator reading both streams and no shift input (paired +11.8 points [+7.1, +16.5],
`benchmarks/results/planner_recipe/full_noise0.6/`)."""

ESTIMATE_PRESETS: dict[str, TrainPlannerConfig] = {
    "debug": replace(
        PLANNER_PRESETS["debug"],
        model=_estimate_model(conv_width=8, keypoints=4, dim=16, hidden=32, mlp_layers=1, flow_steps=4),
        perception_steps=10,
        perception_batch=8,
    ),
    "cpu": TrainPlannerConfig(
        model=_estimate_model(**GEOMETRIC_PRIOR, **FUTURE_AND_MOTION),
        perception_steps=1000,  # level with 3000 over three training seeds (planner_minutes.sh)
        perception_batch=64,
        keypoint_weight=0.1,
        keypoint_cameras=("front", "wrist"),
        steps=12000,
        batch_size=256,
        lr=1e-3,
        image_shift=2,
        eval_every=500,
        save_every=1000,
        rollout_every=0,  # the checks change no weight; --rollout-every 3000 shows them (4 min more)
        rollout_episodes=3,
        degrade=0.5,  # clean success kept, every degraded condition better (robust_perception.sh)
    ),
    "paper": TrainPlannerConfig(
        model=_estimate_model(
            conv_width=32, keypoints=32, hidden=512, mlp_layers=4, **GEOMETRIC_PRIOR, **FUTURE_AND_MOTION
        ),
        perception_steps=20000,
        perception_batch=256,
        keypoint_weight=0.1,
        keypoint_cameras=("front", "wrist"),
        steps=50000,
        batch_size=512,
        warmup_steps=1000,
        eval_every=2000,
        save_every=2000,
        rollout_every=5000,
        rollout_episodes=5,
        degrade=0.5,
        device="cuda",
    ),
}
"""Presets of `--head estimate` (perception first, then the state track's planner on its estimates;
the cpu preset's numbers: perception as experiments/perception_encoders.py measured it, planning as
the state track's cpu preset)."""


GEOMETRIES = ("none", "features", "prior", "prior-wrist")
"""The estimate head's geometry: none; the front keypoints' plane points as the estimator's
features; or as its prior for the first bodies' positions, the MLP adding a correction; or that with the
wrist keypoints' plane points too (the camera placed by forward kinematics)."""


def planner_config(
    preset: str,
    variant: str = "full",
    encoder: str | None = None,
    inputs: str = "images",
    head: str | None = None,
    geometry: str | None = None,
    shift_input: bool | None = None,
    motion_velocity: bool | None = None,
    encoder_activation: str | None = None,
    keypoint_spread: bool | None = None,
    keypoint_offsets: bool | None = None,
    object_velocities: bool | None = None,
    horizon: int | None = None,
    **overrides,
) -> TrainPlannerConfig:
    """A preset with a variant applied (no-future and base turn the time shift off), an image encoder
    and overrides (None ignored); `inputs="state"` takes the state track's presets, `head="estimate"`
    the estimating planner's; `shift_input` tells a time-shift planner its shift, `motion_velocity` keeps
    the estimate head's motion stream to the velocities, `encoder_activation` names its encoders'
    nonlinearity, `keypoint_spread` gives its estimator each keypoint's spread and `keypoint_offsets` its
    keypoints a regressed offset from each attended cell (None: the preset's).
    The head defaults to estimate (the headline planner), or transformer where an `encoder` is named
    (its tokeniser)."""
    if head is None:
        head = "transformer" if encoder is not None or inputs == "state" else "estimate"
    if variant not in VARIANTS:
        lookup(dict.fromkeys(VARIANTS), variant, "planner variant")
    if encoder is not None and encoder not in ENCODERS:
        lookup(dict.fromkeys(ENCODERS), encoder, "planner encoder")
    if inputs not in INPUTS:
        lookup(dict.fromkeys(INPUTS), inputs, "planner inputs")
    if inputs == "state" and variant not in STATE_VARIANTS:
        raise DsdynError(
            f"a planner on state has no motion stream: --variant full (time shift) or base (none), "
            f"not {variant}"
        )
    if inputs == "state" and encoder is not None:
        raise DsdynError("encoder (a tokeniser) is for image planners; a planner on state has none")
    if head not in HEADS:
        lookup(dict.fromkeys(HEADS), head, "planner head")
    if head == "estimate" and (inputs == "state" or encoder is not None):
        raise DsdynError(
            "--head estimate is an image planner with its own encoders: no --inputs state, no encoder"
        )
    presets = {"state": STATE_PRESETS, "estimate": ESTIMATE_PRESETS}.get(
        inputs if inputs == "state" else head, PLANNER_PRESETS
    )
    base = lookup(presets, preset, "preset")
    model = replace(
        base.model,
        variant=variant,
        max_shift=0 if variant in NO_TIME_SHIFT else base.model.max_shift,
        encoder=encoder or base.model.encoder,
    )
    if geometry is not None:
        lookup(dict.fromkeys(GEOMETRIES), geometry, "geometry")
        if head != "estimate" and geometry != "none":
            raise DsdynError(
                "geometry reads the estimate head's front keypoints: use it with --head estimate"
            )
        slots = min(N_SLOTS, model.keypoints) if geometry != "none" else 0
        if geometry == "prior-wrist" and "wrist" not in model.cameras:
            raise DsdynError("geometry prior-wrist reads the wrist camera: the planner has none")
        prior = PER_TASK if geometry.startswith("prior") else 0
        model = replace(
            model, geometric_slots=slots, geometric_prior=prior, geometric_wrist=geometry == "prior-wrist"
        )
    # A preset's shift input and motion routing apply where the variant has a time shift / motion
    # stream; asked for explicitly where it has none, they are refused below.
    model = replace(
        model,
        shift_input=model.shift_input and model.max_shift > 0 if shift_input is None else shift_input,
        motion_velocity=(
            model.motion_velocity and VARIANTS[variant].motion != "none"
            if motion_velocity is None
            else motion_velocity
        ),
    )
    if model.shift_input and (model.max_shift == 0 or (inputs == "images" and head != "estimate")):
        raise DsdynError(
            "--shift-input tells a planner trained with time shift its shift: a variant with one "
            f"(not {variant}), on state or with --head estimate"
        )
    if model.motion_velocity and (head != "estimate" or VARIANTS[variant].motion == "none"):
        raise DsdynError(
            "--motion-velocity routes the estimate head's motion stream to the velocities: use it with "
            f"--head estimate and a variant with a motion stream (not {variant})"
        )
    if encoder_activation is not None:
        lookup(dict.fromkeys(ACTIVATIONS), encoder_activation, "encoder activation")
        if head != "estimate":
            raise DsdynError("--encoder-activation sets the estimate head's encoders: use --head estimate")
        model = replace(model, encoder_activation=encoder_activation)
    if horizon is not None:
        if horizon < 1:
            raise DsdynError(f"--horizon is the actions per chunk, 1 or more, not {horizon}")
        model = replace(model, horizon=horizon)
    if object_velocities is not None:
        if inputs != "state":
            raise DsdynError("--no-object-velocities blinds a planner on state: use it with --inputs state")
        model = replace(model, object_velocities=object_velocities)
    if keypoint_spread is not None:
        model = replace(model, keypoint_spread=keypoint_spread)
    if keypoint_offsets is not None:
        model = replace(model, keypoint_offsets=keypoint_offsets)
    return check_training(replace(base, model=model, **{k: v for k, v in overrides.items() if v is not None}))


def check_training(cfg: TrainPlannerConfig) -> TrainPlannerConfig:
    """`cfg` if its training settings hold together (a DsdynError naming the option otherwise): what
    planner_config checks of every config it makes, and `--config` of the config it reads."""
    inputs, head, variant = cfg.model.inputs, cfg.model.head, cfg.model.variant
    if cfg.model.keypoint_spread and head != "estimate":
        raise DsdynError("model.keypoint_spread feeds the estimate head's estimator: use --head estimate")
    if cfg.model.keypoint_offsets and head != "estimate":
        raise DsdynError("model.keypoint_offsets places the estimate head's keypoints: use --head estimate")
    if inputs == "state" and cfg.image_shift:
        raise DsdynError("--image-shift is for image planners; a planner on state sees no images")
    if inputs == "state" and cfg.degrade:
        raise DsdynError("--degrade is for image planners; a planner on state sees no images")
    if not 0 <= cfg.degrade <= 1:
        raise DsdynError(f"--degrade is a share of the samples, between 0 and 1, not {cfg.degrade}")
    if not 0 <= cfg.degrade_occlude <= 1:
        share = cfg.degrade_occlude
        raise DsdynError(f"degrade_occlude is a share of the degraded samples, between 0 and 1, not {share}")
    if cfg.degrade_occlude != TrainPlannerConfig.degrade_occlude and not cfg.degrade:
        raise DsdynError("degrade_occlude occludes the degraded samples: set --degrade above 0 too")
    if not 0 <= cfg.degrade_cover <= 1:
        raise DsdynError(
            f"degrade_cover is a share of the degraded samples, between 0 and 1, not {cfg.degrade_cover}"
        )
    if not 0 <= cfg.degrade_drop <= 1:
        raise DsdynError(f"degrade_drop is a chance, between 0 and 1, not {cfg.degrade_drop}")
    if cfg.degrade_drop and not cfg.degrade:
        raise DsdynError("degrade_drop blanks cameras of the degraded samples: set --degrade above 0 too")
    if cfg.degrade_cover and not cfg.degrade:
        raise DsdynError("degrade_cover covers objects in the degraded samples: set --degrade above 0 too")
    if cfg.degrade_cover and not cfg.model.estimates_objects:
        raise DsdynError(
            "degrade_cover places occluders from the object state, which only --head estimate reads"
        )
    if cfg.steps < 1 or cfg.batch_size < 1:
        raise DsdynError("--steps and --batch-size must be positive")
    if head == "estimate" and (cfg.perception_steps < 1 or cfg.perception_batch < 1):
        raise DsdynError("--head estimate needs --perception-steps and its batch of 1 or more")
    if not cfg.position_weight > 0:
        raise DsdynError(f"--position-weight must be positive, not {cfg.position_weight}")
    if not cfg.keypoint_weight >= 0:
        raise DsdynError(f"--keypoint-weight must be 0 or more, not {cfg.keypoint_weight}")
    unknown = [c for c in cfg.keypoint_cameras if c not in cfg.model.cameras] if cfg.keypoint_weight else []
    if unknown:
        raise DsdynError(
            f"--keypoint-cameras {','.join(unknown)}: not a camera of the planner "
            f"({', '.join(cfg.model.cameras)})"
        )
    if cfg.keypoint_weight and head != "estimate":
        raise DsdynError(
            "--keypoint-weight trains the estimate head's front keypoints: use it with --head estimate"
        )
    if not cfg.estimate_noise >= 0:
        raise DsdynError(f"estimate_noise must be 0 or more, not {cfg.estimate_noise}")
    if cfg.zero_shift is not None and (cfg.model.max_shift == 0 or not 0 <= cfg.zero_shift <= 1):
        raise DsdynError(
            f"zero_shift is the share of samples drawn at shift 0, between 0 and 1, for a variant with "
            f"a time shift (not {cfg.zero_shift} for {variant})"
        )
    if cfg.rollout_every < 0 or cfg.rollout_episodes < 1 or cfg.image_shift < 0:
        raise DsdynError("--rollout-every and --image-shift must be 0 or more, --rollout-episodes 1 or more")
    return cfg
