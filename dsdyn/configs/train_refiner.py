"""Configuration of `dsdyn train-refiner`, and the refiner presets (debug, cpu, paper)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from dsdyn import pretrained
from dsdyn.dynbench import spec as S
from dsdyn.errors import DsdynError
from dsdyn.models.inputs import OBJECT_DIM
from dsdyn.models.refiner_config import (
    ALGORITHMS,
    MODES,
    REFINER_INPUTS,
    SUPERVISED,
    RefinerConfig,
    RLPDConfig,
)
from dsdyn.registry import lookup
from dsdyn.runtime.methods import canonical

REFINER_SEED_BASE = 2_000_000
"""Online training episode i uses seed REFINER_SEED_BASE + seed * 100_000 + i; the periodic evaluation
uses REFINER_SEED_BASE + 90_000_000 + i: apart from demonstration and `dsdyn eval` seeds."""


@dataclass(frozen=True)
class TrainRefinerConfig:
    """How to train a Res-Refiner."""

    planner: Path | None = Path("artifacts/planner/full")
    """The frozen planner (a train-planner output folder); not used in scratch mode."""
    tasks: tuple[str, ...] = ("conveyor_pick",)
    demos: Path = Path("data/demos")
    """Demonstrations for the offline half of each batch (generate-demos output)."""
    max_demos: int = 30
    """Demonstrations per task used at most."""
    planner_estimates: bool = True
    """For a planner with the estimate head: take the demonstrations' estimates from the planner's
    own estimate pass (the `estimates.npz` train-planner keeps beside its checkpoint, where it has
    one) instead of making the flow again and reading every frame through the perception."""
    out: Path = Path("artifacts/refiner/run")
    mode: str = "dagger"
    """dagger (the residual fitted to the scripted expert's labels on the refiner's own episodes), rl
    (RLPD residual, the paper's), sft (supervised on the demonstrations' residual labels) or scratch (RL
    without a planner)."""
    init_from: Path | None = None
    """rl only: a refiner (a train-refiner output on the same planner, same preset) whose weights start
    this run, e.g. an sft refiner, so RL fine-tunes what supervision learnt (None: a new refiner)."""
    method: str = "dsdyn-no-refiner"
    """How the planner is executed while the refiner acts (an eval method without a refiner)."""
    model: RefinerConfig = field(default_factory=RefinerConfig)
    rlpd: RLPDConfig = field(default_factory=RLPDConfig)
    success_labels: bool = False
    """rl, scratch: once an online episode succeeds, the u of each of its steps becomes that step's
    label (filtered BC: with exploration noise held over steps, what worked is pulled towards)."""
    expert_labels: bool = False
    """DAgger's labels (Ross et al., 2011) on the refiner's own states: the task's scripted expert runs
    beside every online training episode, and each online row is labelled with the residual it asks for
    there (its action minus the planned one, clipped to the bound; in scratch mode its action). With
    --mode sft this is DAgger: the refiner drives env_steps of online episodes and is fitted to these
    labels and the demonstrations'; with rl or scratch the actor's anchor (`bc_weight`) pulls towards
    them. The refiner never reads the expert when it acts."""
    shaping: float = 0.0
    """rl, scratch: weight of potential-based reward shaping (Ng et al., 1999) beside the sparse
    success reward: a row's reward gains shaping * (discount^k * potential(s') - potential(s)), the
    task's progress (`Task.potential`: the stage reached and closeness to its goal) from its
    diagnostics. The shaped return telescopes, so the best policy is unchanged; what changes is that
    a residual's effect on the next few steps' progress is seen at once, not through a whole
    episode's bootstrapping (0: the sparse reward alone)."""
    shaping_terms: str = "progress"
    """What the shaping's potential counts: progress (the stage reached plus closeness to its goal) or
    stages (the stage alone, `floor` of progress: a bonus per stage reached, no pull towards the goal)."""
    demo_labels: bool = True
    """rl: the demonstrations' residual labels are targets of rlpd's BC anchor (with bc_weight)."""
    env_steps: int = 5000
    """Online environment steps (rl, scratch)."""
    sft_steps: int = 2000
    """Gradient steps (sft)."""
    delay: int = 2
    """Simulated planner latency during training (control steps)."""
    execute: int = 5
    """Execution horizon K of the planner's chunks."""
    lockstep: int = 1
    """Online (and evaluation) episodes stepped side by side, the planner's perception read in one batch
    for them at each step, as `eval --lockstep` does; each episode's rows join the online buffer when it
    ends, and the update rounds due at a step run once all have acted. 1: one episode at a time (the
    rows then join as they are stepped); DAgger's cpu preset steps 10."""
    batch_size: int = 256
    offline_ratio: float = 0.5
    """Share of each batch drawn from the demonstrations."""
    utd_ratio: int = 1
    """Critic updates per update round (DAgger, sft with expert labels: supervised steps)."""
    update_every: int = 1
    """Environment steps per update round (above 1, fewer updates than steps: on the CPU an
    environment step costs a fraction of an update, and a sparse reward wants many episodes)."""
    learning_starts: int = 200
    """Environment steps collected before the first update."""
    episode_steps: int | None = None
    """Cut training and evaluation episodes at this many steps (None: each task's time limit)."""
    drq_pad: int = 4
    """DrQ random shift, pixels each way (at the refiner's image size)."""
    eval_every: int = 1000
    """Environment steps (or, for sft, gradient steps) between evaluations."""
    eval_episodes: int = 10
    save_every: int = 1000
    seed: int = 0
    device: str = "cpu"
    overwrite: bool = False
    resume: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", canonical(self.method))  # an earlier name, resolved
        object.__setattr__(self, "planner", pretrained.resolve(self.planner, "planner"))  # a shipped name

    @property
    def supervised(self) -> bool:
        """Whether the refiner is fitted to labels (dagger, sft) rather than trained by RL."""
        return self.mode in SUPERVISED

    @property
    def online(self) -> bool:
        """Whether the run acts in the environment while it learns (all but sft without expert labels)."""
        return self.mode != "sft" or self.expert_labels


SHAPING_TERMS = ("progress", "stages")

RUN_OPTIONS = ("overwrite", "resume", "out", "device", "env_steps", "sft_steps")
"""Fields that may differ on --resume (how far and where the run goes, not what it makes)."""
LEGACY = {"planner_estimates": False, "lockstep": 1}
"""What a setting was in effect before it existed, where its default differs now (a run folder made
then did not record it): such a run resumes to the same result only as it began."""

_BOUNDS = {"action_low": tuple(map(float, S.ACTION_LOW)), "action_high": tuple(map(float, S.ACTION_HIGH))}

REFINER_PRESETS: dict[str, TrainRefinerConfig] = {
    "debug": TrainRefinerConfig(
        model=RefinerConfig(
            widths=(4, 4, 8, 8),
            norm_groups=2,
            spatial_blocks=2,
            feature_dim=16,
            proprio_dim=8,
            hidden=32,
            **_BOUNDS,
        ),
        max_demos=2,
        env_steps=60,
        sft_steps=30,
        batch_size=16,
        learning_starts=20,
        episode_steps=40,
        eval_every=30,
        eval_episodes=1,
        save_every=30,
    ),
    "cpu": TrainRefinerConfig(model=RefinerConfig(**_BOUNDS)),
    "paper": TrainRefinerConfig(
        model=RefinerConfig(image_size=128, widths=(64, 128, 256, 512), num_qs=10, **_BOUNDS),
        env_steps=100_000,
        utd_ratio=4,
        max_demos=100,
        eval_every=5000,
        eval_episodes=50,
        save_every=5000,
        device="cuda",
    ),
}


MODE_PRESETS: dict[str, dict[str, dict]] = {
    # the recipe benchmarks/refiner_recipes.sh measured as dagger-all (state and images, d = 4), its
    # episodes stepped ten at a time (experiments/refiner_lockstep.sh: within noise of one at a time)
    "dagger": {"cpu": {"max_demos": 200, "env_steps": 40_000, "utd_ratio": 2, "lockstep": 10}},
}
"""What a mode changes in a preset (the presets' own fields are rl's; a preset not named keeps them)."""


def default_inputs(planner: Path | None) -> str:
    """What a refiner on this planner reads by default: the object state on a state planner, the
    perception's estimate of it on an image planner with the estimate head, else the cameras."""
    from dsdyn.io.checkpoints import planner_config  # torch and safetensors, for a checkpoint only

    if planner is None:
        return "images"
    cfg = planner_config(planner)
    if cfg.inputs == "state":
        return "state"
    return "estimate" if cfg.estimates_objects else "images"


def refiner_config(
    preset: str,
    mode: str = "dagger",
    inputs: str = "auto",
    bc_weight: float | None = None,
    freeze_encoder: bool | None = None,
    rlpd: dict | None = None,
    act_every: int | None = None,
    **overrides,
) -> TrainRefinerConfig:
    """A preset with the mode and inputs applied (on state or estimates: no cameras, the object
    features after the proprioception, a wider state encoder), RLPD's bc_weight, freeze_encoder and
    other `rlpd` fields, the refiner's act_every, and overrides (None ignored)."""
    if mode not in MODES:
        lookup(dict.fromkeys(MODES), mode, "refiner mode")
    if inputs == "auto":
        inputs = default_inputs(overrides.get("planner") if mode != "scratch" else None)
    if inputs not in REFINER_INPUTS:
        lookup(dict.fromkeys(REFINER_INPUTS), inputs, "refiner inputs")
    base = lookup(REFINER_PRESETS, preset, "preset")
    base = replace(base, **MODE_PRESETS.get(mode, {}).get(preset, {}))
    if mode == "dagger":  # the expert labels the refiner's own episodes: what makes it DAgger
        if overrides.get("expert_labels") is False:
            raise DsdynError("--mode dagger learns from the expert's labels; leave out --no-expert-labels")
        overrides = {**overrides, "expert_labels": True}
    model = replace(base.model, mode=mode)
    batch = base.batch_size
    if inputs != "images":  # half the width and batch of the pixel refiner: an update is ~60 ms at 256
        hidden = min(base.model.hidden, 128)
        model = replace(
            model, inputs=inputs, cameras=(), state_dim=16 + OBJECT_DIM, proprio_dim=hidden, hidden=hidden
        )
        batch = min(batch, 128)
    if act_every is not None:
        if act_every < 1:
            raise DsdynError(f"--act-every must be at least 1, not {act_every}")
        model = replace(model, act_every=act_every)
    cfg = replace(base, mode=mode, model=model, batch_size=batch)
    knobs = {**(rlpd or {}), "bc_weight": bc_weight, "freeze_encoder": freeze_encoder}
    cfg = replace(cfg, rlpd=replace(cfg.rlpd, **{k: v for k, v in knobs.items() if v is not None}))
    return check_refiner(replace(cfg, **{k: v for k, v in overrides.items() if v is not None}))


def check_refiner(cfg: TrainRefinerConfig) -> TrainRefinerConfig:
    """`cfg` if its settings hold together (a DsdynError naming the option otherwise): what
    refiner_config checks of every config it makes, and `--config` of the config it reads."""
    mode, inputs = cfg.mode, cfg.model.inputs
    if mode not in MODES:
        lookup(dict.fromkeys(MODES), mode, "refiner mode")
    if cfg.rlpd.algorithm not in ALGORITHMS:
        lookup(dict.fromkeys(ALGORITHMS), cfg.rlpd.algorithm, "algorithm")
    if (
        min(cfg.rlpd.n_step, cfg.rlpd.policy_frequency, cfg.rlpd.exploration_hold) < 1
        or cfg.rlpd.actor_starts < 0
    ):
        raise DsdynError(
            "--n-step, --exploration-hold and the policy frequency must be at least 1, "
            "--actor-starts at least 0"
        )
    if not 0.0 < cfg.rlpd.discount <= 1.0:
        raise DsdynError(f"--discount must be in (0, 1], not {cfg.rlpd.discount}")
    if cfg.rlpd.freeze_encoder and mode in SUPERVISED:
        raise DsdynError(f"--freeze-encoder is for rl runs ({mode} trains the encoder through its loss)")
    if cfg.env_steps < 1 or cfg.sft_steps < 1 or cfg.batch_size < 2 or cfg.update_every < 1:
        raise DsdynError(
            "--env-steps, --sft-steps and --update-every must be positive, --batch-size at least 2"
        )
    if cfg.rlpd.bc_weight < 0 or cfg.rlpd.residual_penalty < 0:
        raise DsdynError("--bc-weight and --residual-penalty must be at least 0")
    if not cfg.shaping >= 0:
        raise DsdynError(f"--shaping must be 0 or more, not {cfg.shaping}")
    if cfg.shaping_terms not in SHAPING_TERMS:
        lookup(dict.fromkeys(SHAPING_TERMS), cfg.shaping_terms, "shaping terms")
    if inputs == "estimate" and mode == "scratch":
        raise DsdynError("--inputs estimate reads the planner's perception; scratch mode has no planner")
    if cfg.success_labels and mode in SUPERVISED:
        raise DsdynError(f"--success-labels labels online steps: for rl or scratch, not {mode}")
    if cfg.success_labels and cfg.expert_labels:
        raise DsdynError("--success-labels and --expert-labels both label online steps: choose one")
    if cfg.expert_labels and mode not in SUPERVISED and cfg.rlpd.bc_weight == 0:
        raise DsdynError(
            "--expert-labels in rl are targets of the actor's anchor: "
            "give --bc-weight W > 0 (or --mode dagger)"
        )
    if mode in SUPERVISED and not cfg.demo_labels:
        raise DsdynError(f"--mode {mode} fits the demonstrations' labels: leave out --no-demo-labels")
    if not 0.0 <= cfg.offline_ratio <= 1.0:
        raise DsdynError(f"offline_ratio must be in [0, 1], not {cfg.offline_ratio}")
    return cfg
