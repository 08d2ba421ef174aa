"""`dsdyn train-planner`: train the Flow-Planner (torchrun-ready)."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.cli.settings import config_option, print_option, printed, resolve, set_option
from dsdyn.configs.train_planner import (
    ESTIMATE_PRESETS,
    RUN_OPTIONS,
    STATE_PRESETS,
    TrainPlannerConfig,
    check_training,
    planner_config,
)

D = TrainPlannerConfig()  # every default comes from the config (the preset fills the None ones)
IMAGES, STATE = ESTIMATE_PRESETS["cpu"], STATE_PRESETS["cpu"]


def shown(field: str, state: bool = True) -> str:
    """The cpu preset's value of `field` for --help: the image planner's, and on state where it differs."""

    def value(cfg: TrainPlannerConfig):
        v = getattr(cfg.model, field) if hasattr(cfg.model, field) else getattr(cfg, field)
        return ",".join(v) if isinstance(v, tuple) else v

    image, on_state = value(IMAGES), value(STATE)
    if not state or image == on_state:
        return f"default: {image}"
    return f"default: {image}; on state {on_state}"


def train_planner(
    ctx: typer.Context,
    data: list[Path] = typer.Option(
        list(D.data),
        help="Flow dataset(s) from extract-flow (--inputs state: demos from generate-demos); repeatable.",
    ),
    out: Path = typer.Option(D.out, help="Output folder (checkpoint in OUT/model)."),
    preset: str = typer.Option("cpu", help="debug, cpu or paper."),
    variant: str = typer.Option("full", help="full, no-flow, no-future, direct-flow, frame-stack or base."),
    inputs: str = typer.Option(
        "images", help="images (the Flow-Planner) or state (robot and object state, the MLP planner)."
    ),
    head: str | None = typer.Option(
        None,
        help="Image planners: estimate (default: images -> object state estimate -> the state MLP "
        "planner; trained in two phases) or transformer (image tokens -> action expert, end to end).",
    ),
    steps: int | None = typer.Option(None, help=f"Optimiser steps of the planning phase ({shown('steps')})."),
    perception_steps: int | None = typer.Option(
        None,
        help="Estimate head: steps of the perception phase before --steps "
        f"({shown('perception_steps', False)}).",
    ),
    position_weight: float | None = typer.Option(
        None,
        help="Estimate head: weight of the bodies' positions in the perception loss "
        f"({shown('position_weight', False)}).",
    ),
    keypoint_weight: float | None = typer.Option(
        None,
        help="Estimate head: weight of the keypoints' pixel supervision in the perception loss "
        f"(0: none; {shown('keypoint_weight', False)}).",
    ),
    keypoint_cameras: str | None = typer.Option(
        None,
        help="Estimate head: comma-separated cameras whose keypoints are supervised "
        f"({shown('keypoint_cameras', False)}).",
    ),
    shift_input: bool | None = typer.Option(
        None,
        "--shift-input/--no-shift-input",
        help="Time-shift variants on state or with the estimate head: the planner is also told the shift, "
        "the steps its state was rolled forward through (default: on).",
    ),
    horizon: int | None = typer.Option(
        None,
        help="Actions per chunk H (default: the preset's, 8 on the cpu presets); eval's --execute K <= H.",
    ),
    object_velocities: bool | None = typer.Option(
        None,
        "--object-velocities/--no-object-velocities",
        help="On state: read the objects' velocities (--no-object-velocities: positions at one instant "
        "only, the velocity-blind planner of benchmarks/motion_certificate.sh; default: read).",
    ),
    motion_velocity: bool | None = typer.Option(
        None,
        "--motion-velocity/--no-motion-velocity",
        help="Estimate head with a motion stream: E_motion feeds only the bodies' velocities (their own "
        "MLP); positions and the slot choice come from E_rgb alone (default: on).",
    ),
    encoder_activation: str | None = typer.Option(
        None,
        help="Estimate head: the nonlinearity of the image encoders' conv trunks, gelu or relu "
        f"({shown('encoder_activation', False)}).",
    ),
    batch_size: int | None = typer.Option(None, help=f"Global batch size ({shown('batch_size')})."),
    device: str | None = typer.Option(None, help=f"cpu or cuda ({shown('device')}; the paper preset: cuda)."),
    rollout_every: int | None = typer.Option(
        None,
        help=f"Closed-loop success check every N steps on eval seeds, 0: none ({shown('rollout_every')}).",
    ),
    rollout_episodes: int | None = typer.Option(
        None, help=f"Episodes per task of each check ({shown('rollout_episodes')})."
    ),
    image_shift: int | None = typer.Option(
        None, help=f"Random-shift augmentation in pixels ({shown('image_shift', False)})."
    ),
    degrade: float | None = typer.Option(
        None,
        help="Share of training samples with degraded camera images (light, flicker, noise, occluders; "
        f"their flow from the degraded frames; {shown('degrade', False)}).",
    ),
    init: Path | None = typer.Option(
        D.init,
        help="Start from the weights of this planner checkpoint (same preset, variant and head), e.g. "
        "more perception steps on top of a finished run.",
    ),
    perception_from: Path | None = typer.Option(
        D.perception_from,
        help="Estimate head: plan on the perception of this planner checkpoint (trained on the same data; "
        "its variant may differ in the time shift only) and train the planner alone.",
    ),
    seed: int = typer.Option(D.seed),
    cache_dir: Path = typer.Option(D.cache_dir, help="Where decoded training arrays are kept."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint in OUT."),
    config: Path | None = config_option(),
    print_config: bool = print_option(),
    set_: list[str] = set_option(),
) -> None:
    """Train a Flow-Planner on every task in the data (instruction-conditioned)."""

    cfg = resolve(
        ctx,
        TrainPlannerConfig,
        config,
        RUN_OPTIONS,
        lambda: planner_config(
            preset,
            variant,
            inputs=inputs,
            head=head,
            shift_input=shift_input,
            motion_velocity=motion_velocity,
            encoder_activation=encoder_activation,
            object_velocities=object_velocities,
            horizon=horizon,
            data=tuple(data),
            out=out,
            steps=steps,
            perception_steps=perception_steps,
            position_weight=position_weight,
            keypoint_weight=keypoint_weight,
            keypoint_cameras=None if keypoint_cameras is None else tuple(keypoint_cameras.split(",")),
            batch_size=batch_size,
            device=device,
            rollout_every=rollout_every,
            rollout_episodes=rollout_episodes,
            image_shift=image_shift,
            degrade=degrade,
            init=init,
            perception_from=perception_from,
            seed=seed,
            cache_dir=cache_dir,
            overwrite=overwrite,
            resume=resume,
        ),
        check=check_training,
    )
    if printed(cfg, print_config):
        return
    from dsdyn.stages import train_planner as stage

    path = stage.run(cfg)
    typer.echo(f"wrote {path}")


def register(app: typer.Typer) -> None:
    app.command("train-planner")(train_planner)
