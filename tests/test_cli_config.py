"""--config and --print-config on every training and eval command: the printed settings read back as
themselves, a run's config.json fed back makes the same run, and what --config cannot take is one line."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from dsdyn.cli import app
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import sha256_file

COMMANDS = {  # each command, with options that change its settings from the defaults
    "generate-demos": ["--preset", "debug", "--task-noise", "mobile_pour=0.3", "--cameras", "front"],
    "extract-flow": ["--method", "farneback", "--stride", "2", "--previews", "all"],
    "train-planner": ["--preset", "debug", "--variant", "no-flow", "--keypoint-cameras", "front"],
    "train-refiner": ["--preset", "debug", "--mode", "rl", "--bc-weight", "0.5", "--delay", "2"],
    "eval": ["--method", "vlash", "--delay", "0,4", "--split", "test", "--tasks", "rolling_can"],
}


def invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert result.exit_code == 0, result.output
    return result.output


@pytest.mark.parametrize("command", COMMANDS)
def test_printed_settings_read_back_as_themselves(command, tmp_path):
    printed = invoke(command, *COMMANDS[command], "--print-config")
    settings = json.loads(printed)
    assert settings != json.loads(invoke(command, "--print-config"))  # the options changed something
    (tmp_path / "config.json").write_text(printed)
    assert invoke(command, "--config", str(tmp_path / "config.json"), "--print-config") == printed
    moved = json.loads(invoke(command, "--config", str(tmp_path), "--out", "elsewhere", "--print-config"))
    assert moved == settings | {"out": "elsewhere"}  # a run folder's config.json; --out beside it


def test_only_the_options_of_how_a_run_goes_may_join_config(tmp_path):
    (tmp_path / "config.json").write_text(invoke("eval", "--print-config"))
    with pytest.raises(DsdynError, match=r"holds every setting: drop --episodes, --split, or change it"):
        invoke("eval", "--config", str(tmp_path), "--episodes", "3", "--split", "test", "--workers", "2")
    assert (
        json.loads(invoke("eval", "--config", str(tmp_path), "--workers", "2", "--print-config"))["workers"]
        == 2
    )
    with pytest.raises(
        DsdynError, match="auto_exposure, delays, episodes, execute and 14 more are not settings"
    ):
        invoke("train-planner", "--config", str(tmp_path), "--print-config")  # eval's settings
    with pytest.raises(DsdynError, match="no such file"):
        invoke("eval", "--config", str(tmp_path / "missing.json"))
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DsdynError, match="not a readable JSON file"):
        invoke("eval", "--config", str(tmp_path / "bad.json"))


def test_a_config_read_back_is_checked_as_options_are(tmp_path):
    settings = json.loads(invoke("train-planner", "--preset", "debug", "--print-config"))
    (tmp_path / "config.json").write_text(json.dumps(settings | {"degrade": 2.0}))
    with pytest.raises(DsdynError, match="--degrade is a share of the samples"):
        invoke("train-planner", "--config", str(tmp_path), "--print-config")


def test_a_runs_config_fed_back_makes_the_same_run(debug_planner, tmp_path):
    """A training run and an eval, each repeated from its config.json: the same settings, the same
    weights bit for bit, the same episodes. (The two trainings run here back to back: the debug planner
    itself was trained at the start of the session, under whatever torch thread count the tests before
    it left, and Adam turns a float-rounding difference into a visible one within a few steps.)"""
    first_run, again = tmp_path / "planner", tmp_path / "planner_again"
    invoke("train-planner", "--config", str(debug_planner), "--out", str(first_run))
    invoke("train-planner", "--config", str(first_run / "config.json"), "--out", str(again))
    settings = [json.loads((f / "config.json").read_text()) for f in (debug_planner, first_run, again)]
    assert settings[0] | {"out": None} == settings[1] | {"out": None} == settings[2] | {"out": None}
    model = "model/model.safetensors"
    assert sha256_file(again / model) == sha256_file(first_run / model)

    first = tmp_path / "eval"
    invoke(
        "eval",
        "--method",
        "dsdyn-no-refiner",
        "--planner",
        str(debug_planner),
        "--tasks",
        "conveyor_pick",
        "--episodes",
        "2",
        "--delay",
        "0,2",
        "--execute",
        "2",
        "--out",
        str(first),
    )
    invoke("eval", "--config", str(first / "config.json"), "--out", str(tmp_path / "again"))
    results = json.loads((first / "results.json").read_text())  # names the weights and the seeds it ran
    assert (
        results["planner_sha256"] == sha256_file(debug_planner / model) and results["refiner_sha256"] is None
    )
    assert results["split"] == "dev"
    rows = [json.loads((f / "results.json").read_text())["episodes"] for f in (first, tmp_path / "again")]
    assert len(rows[0]) == 4
    assert [(e["seed"], e["delay"], e["success"], e["steps"]) for e in rows[0]] == [
        (e["seed"], e["delay"], e["success"], e["steps"]) for e in rows[1]
    ]


def test_set_reaches_the_fields_the_options_leave_out(tmp_path):
    """--set FIELD=VALUE (nested as model.FIELD, the value as JSON) on top of the options or of --config,
    checked as the options are; the options measured no better are fields, not flags."""
    shown = json.loads(
        invoke(
            "train-planner",
            "--set",
            "degrade_cover=0.5",
            "--set",
            "model.keypoint_spread=true",
            "--print-config",
        )
    )
    assert shown["degrade_cover"] == 0.5 and shown["model"]["keypoint_spread"] is True
    (tmp_path / "config.json").write_text(invoke("eval", "--print-config"))
    held = json.loads(
        invoke("eval", "--config", str(tmp_path), "--set", "hold_hidden_target=true", "--print-config")
    )
    assert held["hold_hidden_target"] is True and held["episodes"] == 50
    with pytest.raises(DsdynError, match="degrade_cover is a share of the degraded samples"):
        invoke("train-planner", "--set", "degrade_cover=2", "--print-config")
    with pytest.raises(DsdynError, match="model.keypoint_offsets places the estimate head's keypoints"):
        invoke(
            "train-planner", "--head", "transformer", "--set", "model.keypoint_offsets=true", "--print-config"
        )
    with pytest.raises(DsdynError, match="no setting model.nope"):
        invoke("train-planner", "--set", "model.nope=1", "--print-config")
    with pytest.raises(DsdynError, match="takes FIELD=VALUE"):
        invoke("eval", "--set", "episodes", "--print-config")
    result = CliRunner().invoke(app, ["train-planner", "--degrade-cover", "0.5", "--print-config"])
    assert result.exit_code == 2 and "No such option" in result.output
