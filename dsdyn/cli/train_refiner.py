"""`dsdyn train-refiner`: train the Res-Refiner on top of a frozen planner (DAgger, RLPD, SFT or scratch)."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.cli.settings import config_option, print_option, printed, resolve, set_option
from dsdyn.configs.train_refiner import RUN_OPTIONS, TrainRefinerConfig, check_refiner, refiner_config

D = TrainRefinerConfig()  # every default comes from the config (the preset fills the None ones)


def train_refiner(
    ctx: typer.Context,
    planner: Path | None = typer.Option(None, help="Frozen planner (train-planner output); not for scratch."),
    task: str = typer.Option(
        ",".join(D.tasks), "--task", "--tasks", help="'all' or comma-separated task names."
    ),
    demos: Path = typer.Option(D.demos, "--data", "--demos", help="Demonstrations (generate-demos output)."),
    out: Path = typer.Option(D.out, help="Output folder (checkpoint in OUT/model)."),
    preset: str = typer.Option("cpu", help="debug, cpu or paper."),
    mode: str = typer.Option(
        D.mode,
        help="dagger (the scripted expert labels the refiner's own episodes; the default), rl (RLPD "
        "residual, the paper's), sft (the demonstrations' labels alone) or scratch (RL, no planner).",
    ),
    inputs: str = typer.Option(
        "auto",
        help="auto (from the planner: state on a state planner, estimate on one with --head estimate, "
        "else images), images (cameras), state (object state) or estimate (the image planner's "
        "estimate of the object state, from its perception).",
    ),
    method: str | None = typer.Option(
        None, help="Eval method the planner runs as while the refiner acts (default dsdyn-no-refiner)."
    ),
    init_from: Path | None = typer.Option(
        None, help="rl: start from this refiner's weights (an sft refiner on the same planner)."
    ),
    bc_weight: float | None = typer.Option(
        None, help="rl: weight of a BC anchor on the demonstrations, relative to Q (0: plain RLPD)."
    ),
    freeze_encoder: bool = typer.Option(
        False, "--freeze-encoder", help="rl: keep the encoder as it starts (e.g. the sft refiner's)."
    ),
    algorithm: str | None = typer.Option(
        None, help="rl: sac (Gaussian actor) or td3 (deterministic actor, fixed exploration noise)."
    ),
    n_step: int | None = typer.Option(None, help="rl: steps per TD target (1: one-step TD)."),
    residual_penalty: float | None = typer.Option(
        None, help="rl: pull of the residual towards zero (the planner's action), relative to Q."
    ),
    actor_starts: int | None = typer.Option(
        None, help="rl: updates before the actor's first step (the critic's warm-up)."
    ),
    discount: float | None = typer.Option(None, help="rl: the discount of returns."),
    exploration_noise: float | None = typer.Option(
        None, help="td3: std of the exploration noise on u (u in (-1, 1) spans the residual bound)."
    ),
    exploration_hold: int | None = typer.Option(
        None, help="td3: steps the exploration noise is held before it is drawn anew."
    ),
    success_labels: bool | None = typer.Option(
        None,
        "--success-labels/--no-success-labels",
        help="rl: a successful online episode's steps become BC labels of the u they took (filtered BC).",
    ),
    expert_labels: bool | None = typer.Option(
        None,
        "--expert-labels/--no-expert-labels",
        help="The scripted expert labels every online step with its residual: with --mode sft, DAgger; "
        "with rl, targets of --bc-weight's anchor.",
    ),
    shaping: float | None = typer.Option(
        None,
        help="rl: weight of potential-based shaping by task progress beside the success reward (0: none).",
    ),
    shaping_terms: str | None = typer.Option(
        None, help="rl: the shaping's potential: progress (stage and closeness to its goal) or stages."
    ),
    demo_labels: bool | None = typer.Option(
        None,
        "--demo-labels/--no-demo-labels",
        help="rl: the demonstrations' residual labels are BC targets (with --bc-weight).",
    ),
    act_every: int | None = typer.Option(
        None, help="Control steps each residual is held for (the refiner decides every N steps)."
    ),
    env_steps: int | None = typer.Option(None, help="Online environment steps (default: the preset's)."),
    sft_steps: int | None = typer.Option(None, help="Gradient steps in sft mode (default: the preset's)."),
    delay: int | None = typer.Option(None, help="Simulated planner latency in control steps (default 2)."),
    execute: int | None = typer.Option(None, help="Execution horizon K (default 5)."),
    utd_ratio: int | None = typer.Option(None, help="Critic updates per update round."),
    update_every: int | None = typer.Option(None, help="Environment steps per update round."),
    lockstep: int | None = typer.Option(
        None,
        help="Online and evaluation episodes stepped side by side, the planner's perception read in one "
        "batch (1: one at a time).",
    ),
    batch_size: int | None = typer.Option(None, help="Batch size (half offline, half online)."),
    max_demos: int | None = typer.Option(None, help="Demonstrations per task used at most."),
    planner_estimates: bool | None = typer.Option(
        None,
        "--planner-estimates/--no-planner-estimates",
        help="Read the demonstrations' estimates from the planner's estimate pass (its estimates.npz) "
        "instead of making them again (default on).",
    ),
    eval_every: int | None = typer.Option(
        None, help="Environment (sft: gradient) steps between evaluations."
    ),
    eval_episodes: int | None = typer.Option(None, help="Evaluation episodes per task."),
    episode_steps: int | None = typer.Option(
        None, help="Cut episodes at this many steps (default: each task's time limit)."
    ),
    device: str | None = typer.Option(None, help="cpu or cuda (default: the preset's)."),
    seed: int = typer.Option(D.seed),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint in OUT."),
    config: Path | None = config_option(),
    print_config: bool = print_option(),
    set_: list[str] = set_option(),
) -> None:
    """Train a Res-Refiner: a bounded residual on every planned action, learnt in DynBench."""
    from dsdyn.stages import train_refiner as stage

    cfg = resolve(
        ctx,
        TrainRefinerConfig,
        config,
        RUN_OPTIONS,
        lambda: refiner_config(
            preset,
            mode,
            inputs,
            bc_weight=bc_weight,
            freeze_encoder=freeze_encoder or None,
            act_every=act_every,
            rlpd={
                "algorithm": algorithm,
                "n_step": n_step,
                "residual_penalty": residual_penalty,
                "actor_starts": actor_starts,
                "discount": discount,
                "exploration_noise": exploration_noise,
                "exploration_hold": exploration_hold,
            },
            planner=planner,
            init_from=init_from,
            tasks=tuple(task.split(",")),
            demos=demos,
            out=out,
            method=method,
            env_steps=env_steps,
            sft_steps=sft_steps,
            delay=delay,
            execute=execute,
            utd_ratio=utd_ratio,
            update_every=update_every,
            lockstep=lockstep,
            batch_size=batch_size,
            max_demos=max_demos,
            planner_estimates=planner_estimates,
            success_labels=success_labels,
            expert_labels=expert_labels,
            demo_labels=demo_labels,
            shaping=shaping,
            shaping_terms=shaping_terms,
            eval_every=eval_every,
            eval_episodes=eval_episodes,
            episode_steps=episode_steps,
            device=device,
            seed=seed,
            overwrite=overwrite,
            resume=resume,
        ),
        check=check_refiner,
    )
    if printed(cfg, print_config):
        return
    path = stage.run(cfg)
    typer.echo(f"wrote {path}")


def register(app: typer.Typer) -> None:
    app.command("train-refiner")(train_refiner)
