"""`dsdyn train-planner`: train the Flow-Planner (torchrun-ready)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from dsdyn.configs.train_planner import TrainPlannerConfig, planner_config

D = TrainPlannerConfig()  # every default comes from the config (the preset fills the None ones)


def train_planner(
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
        help="Image planners: estimate (the default: images -> object state estimate -> the state MLP "
        "planner; trained in two phases) or transformer (image tokens -> action expert; the default "
        "with --encoder).",
    ),
    encoder: str | None = typer.Option(
        None, help="Transformer head's image tokeniser: keypoints or pool (default: the preset's)."
    ),
    steps: int | None = typer.Option(None, help="Optimiser steps (default: the preset's)."),
    perception_steps: int | None = typer.Option(
        None, help="Estimate head: steps of the perception phase before --steps (default: the preset's)."
    ),
    position_weight: float | None = typer.Option(
        None, help="Estimate head: weight of the bodies' positions in the perception loss (default: 4)."
    ),
    keypoint_weight: float | None = typer.Option(
        None,
        help="Estimate head: weight of the front keypoints' pixel supervision in the perception loss "
        "(0: none; default: the preset's).",
    ),
    keypoint_cameras: str | None = typer.Option(
        None,
        help="Estimate head: comma-separated cameras whose keypoints are supervised (default: the preset's).",
    ),
    geometry: str | None = typer.Option(
        None,
        help="Estimate head: none; features (the estimator also reads each located front keypoint as a "
        "point on its body's plane, through the fixed camera); prior (those points, chosen per body and "
        "minus the TCP, are the first bodies' positions, the estimator adds a correction); prior-wrist "
        "(the wrist keypoints' points too, the camera placed by forward kinematics). Default: the preset's.",
    ),
    shift_input: bool | None = typer.Option(
        None,
        "--shift-input/--no-shift-input",
        help="Time-shift variants on state or with --head estimate: the planner is also told the shift, "
        "the steps its state was rolled forward through (default: the preset's).",
    ),
    motion_velocity: bool | None = typer.Option(
        None,
        "--motion-velocity/--no-motion-velocity",
        help="Estimate head with a motion stream: E_motion feeds only the bodies' velocities (their own "
        "MLP); positions and the slot choice come from E_rgb alone (default: the preset's).",
    ),
    batch_size: int | None = typer.Option(None, help="Global batch size (default: the preset's)."),
    device: str | None = typer.Option(None, help="cpu or cuda (default: the preset's)."),
    rollout_every: int | None = typer.Option(
        None, help="Closed-loop success check every N steps on eval seeds, 0: none (default: the preset's)."
    ),
    rollout_episodes: int | None = typer.Option(
        None, help="Episodes per task of each check (default: the preset's)."
    ),
    image_shift: int | None = typer.Option(
        None, help="Random-shift augmentation in pixels (default: the preset's)."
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
    estimate_noise: float = typer.Option(
        D.estimate_noise,
        help="Estimate head: noise on the frozen estimates the planner trains on, in units of their "
        "held-out minus training error (0: none).",
    ),
    zero_shift: float | None = typer.Option(
        D.zero_shift,
        help="Time-shift variants: the share of planning samples drawn at shift 0, the rest over "
        "1..max shift (default: uniform over 0..max shift).",
    ),
    seed: int = typer.Option(D.seed),
    cache_dir: Path = typer.Option(D.cache_dir, help="Where decoded training arrays are kept."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint in OUT."),
    print_config: bool = typer.Option(
        False, "--print-config", help="Print the resolved settings (preset and options) as JSON and stop."
    ),
) -> None:
    """Train a Flow-Planner on every task in the data (instruction-conditioned)."""

    cfg = planner_config(
        preset,
        variant,
        encoder,
        inputs,
        head,
        geometry=geometry,
        shift_input=shift_input,
        motion_velocity=motion_velocity,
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
        init=init,
        perception_from=perception_from,
        estimate_noise=estimate_noise,
        zero_shift=zero_shift,
        seed=seed,
        cache_dir=cache_dir,
        overwrite=overwrite,
        resume=resume,
    )
    if print_config:
        from dsdyn.io.artifacts import config_dict

        typer.echo(json.dumps(config_dict(cfg), indent=2))
        return
    from dsdyn.stages import train_planner as stage

    path = stage.run(cfg)
    typer.echo(f"wrote {path}")


def register(app: typer.Typer) -> None:
    app.command("train-planner")(train_planner)
