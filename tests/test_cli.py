"""The command line, through typer's CliRunner and (once) as a real process."""

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from dsdyn.cli import app

runner = CliRunner()


def test_help_lists_every_command_of_the_design():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    design = [
        "generate-demos",
        "extract-flow",
        "train-planner",
        "train-refiner",
        "eval",
        "profile",
        "deploy",
        "info",
    ]
    for name in design:
        assert name in result.output
    assert "not implemented" not in result.output
    deploy = runner.invoke(app, ["deploy", "--help"])
    assert "serve-planner" in deploy.output and "run" in deploy.output


def test_generate_demos_then_info(tmp_path):
    out = tmp_path / "demos"
    result = runner.invoke(
        app,
        [
            "generate-demos",
            "--task",
            "rolling_ball",
            "--episodes",
            "1",
            "--out",
            str(out),
            "--image-size",
            "32",
            "--action-noise",
            "0.3",  # this seed's expert succeeds at 0.3 (at rolling_ball's own 0.6 it misses)
        ],
    )
    assert result.exit_code == 0, result.output
    assert (out / "rolling_ball" / "episode_000000.mcap").is_file()
    result = runner.invoke(app, ["info", str(out)])
    assert result.exit_code == 0 and "rolling_ball" in result.output and "1/1" in result.output
    result = runner.invoke(app, ["info", str(out / "rolling_ball" / "episode_000000.mcap")])
    assert "/camera/front" in result.output and "success True" in result.output


def test_bad_input_is_one_clear_line_and_exit_1(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dsdyn",
            "generate-demos",
            "--task",
            "conveyer_pick",
            "--out",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1] == (
        "error: unknown task 'conveyer_pick'. Did you mean 'conveyor_pick'? "
        "Valid: conveyor_pick, conveyor_sort, "
        "dynamic_drop, dynamic_stack, green_ball, mobile_pour, moving_insert, rolling_ball, rolling_can"
    )
    assert not (tmp_path / "x").exists()
    proc = subprocess.run(
        [sys.executable, "-m", "dsdyn", "info", str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 1 and "no manifest.json" in proc.stderr


def test_train_planner_bad_options_are_clear(tmp_path):
    result = runner.invoke(app, ["train-planner", "--data", str(tmp_path), "--variant", "no-flo"])
    assert result.exit_code != 0 and "Did you mean 'no-flow'" in str(result.exception)
    result = runner.invoke(app, ["train-planner", "--data", str(tmp_path), "--preset", "tiny"])
    assert "unknown preset 'tiny'" in str(result.exception)
    result = runner.invoke(app, ["train-planner", "--data", str(tmp_path), "--head", "transformr"])
    assert "Did you mean 'transformer'" in str(result.exception)
    result = runner.invoke(app, ["train-planner", "--data", str(tmp_path), "--zero-shift", "0.5"])
    assert result.exit_code == 2 and "No such option" in result.output  # measured, lost, retired
    result = runner.invoke(app, ["train-planner", "--data", str(tmp_path), "--rollout-every", "-1"])
    assert "--rollout-every" in str(result.exception)
    result = runner.invoke(
        app, ["train-planner", "--data", str(tmp_path), "--preset", "debug", "--out", str(tmp_path / "o")]
    )
    assert "no manifest.json" in str(result.exception) and not (tmp_path / "o").exists()


def test_state_track_options_reach_their_stages(tmp_path):
    result = runner.invoke(app, ["train-planner", "--data", str(tmp_path), "--inputs", "stat"])
    assert "Did you mean 'state'" in str(result.exception)
    result = runner.invoke(
        app, ["train-planner", "--data", str(tmp_path), "--inputs", "state", "--variant", "no-flow"]
    )
    assert "no motion stream" in str(result.exception)
    result = runner.invoke(app, ["train-refiner", "--demos", str(tmp_path), "--method", "dsdyn"])
    assert "--method must be a planner method without a refiner" in str(result.exception)
    result = runner.invoke(app, ["generate-demos", "--cameras", "top", "--out", str(tmp_path / "d")])
    assert "--cameras takes some of front, wrist or 'none'" in str(result.exception)
    assert not (tmp_path / "d").exists()
    result = runner.invoke(
        app, ["eval", "--method", "expert", "--speed-scale", "9", "--out", str(tmp_path / "e")]
    )
    assert "--speed-scale" in str(result.exception) and not (tmp_path / "e").exists()


def test_a_delay_list_with_an_empty_item_is_refused(tmp_path):
    result = runner.invoke(
        app, ["eval", "--method", "expert", "--delay", "0,,2", "--out", str(tmp_path / "e")]
    )
    assert "--delay takes comma-separated integers, not '0,,2'" in str(result.exception)
    assert not (tmp_path / "e").exists()


def test_a_malformed_task_noise_is_refused_in_one_line(tmp_path):
    out = tmp_path / "demos"
    result = runner.invoke(app, ["generate-demos", "--out", str(out), "--task-noise", "mobile_pour"])
    assert result.exit_code != 0
    assert "--task-noise takes task=noise pairs separated by commas, not 'mobile_pour'" in str(
        result.exception
    )
    assert not out.exists()


def test_top_level_help_lists_every_command_without_importing_them():
    """`dsdyn --help` answers from dsdyn.cli.COMMANDS (no torch, no MuJoCo); each one-line help is
    the command's own, and the lazy group runs a command as the full app does."""
    import subprocess
    import sys

    from dsdyn.cli import COMMANDS, LazyCommands, load_command

    code = (
        "import sys; from dsdyn.cli import LazyCommands\n"
        "LazyCommands().main(['--help'], standalone_mode=False)\n"
        "print('IMPORTED', sorted(m for m in ('torch', 'mujoco', 'cv2') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "IMPORTED []" in out and all(name in out for name in COMMANDS)
    for name, (_, text) in COMMANDS.items():
        real = load_command(name)
        assert real.get_short_help_str(200) == text, name
    with pytest.raises(SystemExit) as stop:
        LazyCommands().main(["train-plannr"], standalone_mode=True)
    assert stop.value.code == 2


def test_one_spelling_of_the_task_option_everywhere():
    """--task names the tasks of every command that takes several; --tasks is the same option."""
    from dsdyn.cli import load_command

    for name in ("generate-demos", "train-refiner", "eval"):
        params = [p for p in load_command(name).params if "--task" in p.opts]
        assert len(params) == 1 and set(params[0].opts) == {"--task", "--tasks"}, name
