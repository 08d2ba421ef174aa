"""Every command-line default is its config's default (one source), for every command."""

from dataclasses import MISSING, fields
from pathlib import Path

import pytest
import typer

from dsdyn.cli import app
from dsdyn.configs.deploy import DeployConfig, ServeConfig
from dsdyn.configs.evaluate import EvalConfig
from dsdyn.configs.extract_flow import ExtractFlowConfig
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.configs.profile import ProfileConfig
from dsdyn.configs.train_planner import TrainPlannerConfig
from dsdyn.configs.train_refiner import TrainRefinerConfig

# command -> (its config, CLI option -> config field where the names differ)
COMMANDS = {
    ("generate-demos",): (GenerateDemosConfig, {"task": "tasks"}),
    ("extract-flow",): (ExtractFlowConfig, {"input": "input"}),
    ("train-planner",): (TrainPlannerConfig, {}),
    ("train-refiner",): (TrainRefinerConfig, {"task": "tasks"}),
    ("eval",): (EvalConfig, {"delay": "delays"}),
    ("profile",): (ProfileConfig, {}),
    ("deploy", "run"): (DeployConfig, {"duration": "duration_s", "keep_going": None}),
    ("deploy", "serve-planner"): (ServeConfig, {}),
}


def _command(path):
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]
    return command


def _as_cli(value):
    """A config default as the command line writes it (tuples comma-separated)."""
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return value


@pytest.mark.parametrize("path", list(COMMANDS), ids=" ".join)
def test_cli_defaults_are_the_configs(path):
    config, renames = COMMANDS[path]
    defaults = {f.name: f.default for f in fields(config) if f.default is not MISSING}
    defaults.update({f.name: f.default_factory() for f in fields(config) if f.default_factory is not MISSING})
    checked, drifted = 0, []
    for param in _command(path).params:
        field = renames.get(param.name, param.name)
        if field is None or field not in defaults or param.default is None or param.required:
            continue  # a flag of its own, or "the preset's" (None): presets are configs too
        cli = param.default
        cli = ",".join(str(v) for v in cli) if isinstance(cli, list | tuple) else cli
        want = _as_cli(defaults[field])
        if isinstance(want, Path) or isinstance(cli, Path):
            cli, want = str(cli), str(want)
        if isinstance(cli, str) and isinstance(want, int):  # a number the option takes as text (or 'all')
            want = str(want)
        if cli != want:
            drifted.append(f"--{param.name}: CLI {cli!r}, config {want!r}")
        checked += 1
    assert not drifted, f"{' '.join(path)}: " + "; ".join(drifted)
    assert checked >= 2  # the comparison found the options, not nothing


def test_plain_train_planner_is_the_headline_recipe():
    """No options: the estimate head with the recipe's settings (geometry prior-wrist, the shift
    input, velocities from the motion stream, keypoints on both cameras), as --print-config shows."""
    import json

    from typer.testing import CliRunner

    from dsdyn.configs.train_planner import planner_config
    from dsdyn.io.artifacts import config_dict

    result = CliRunner().invoke(app, ["train-planner", "--print-config"])
    assert result.exit_code == 0, result.output
    shown = json.loads(result.output)
    model = shown["model"]
    assert model["head"] == "estimate" and model["variant"] == "full" and model["geometric_wrist"]
    assert model["shift_input"] and model["motion_velocity"] and model["geometric_prior"] > 0
    assert shown["keypoint_weight"] == 0.1 and shown["keypoint_cameras"] == ["front", "wrist"]
    assert shown == config_dict(planner_config("cpu", "full", head="estimate", geometry="prior-wrist"))
    assert planner_config("cpu", encoder="pool").model.head == "transformer"  # a tokeniser: its head
