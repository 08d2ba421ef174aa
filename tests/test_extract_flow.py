"""extract-flow: one io call gives images and flow, sources are checked, resume and errors."""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from dsdyn.cli import app
from dsdyn.configs.extract_flow import ExtractFlowConfig
from dsdyn.errors import DsdynError
from dsdyn.flow import FlowSpec, make_flow
from dsdyn.io import EpisodeError, OutputExists, read_episode
from dsdyn.io.flow_episodes import (
    iter_flow_episodes,
    read_flow,
    read_flow_episode,
    read_flow_meta,
    write_flow_episode,
)
from dsdyn.stages import extract_flow


def _hashes(root):
    return {e["file"]: e["sha256"] for e in json.loads((root / "manifest.json").read_text())["episodes"]}


def test_flow_dataset_reads_back_with_images_and_exact_enough_flow(tiny_dataset, tiny_flow):
    manifest = json.loads((tiny_flow / "manifest.json").read_text())
    assert manifest["schema"] == "dsdyn.flowset/1" and len(manifest["episodes"]) == 4
    assert manifest["config"]["flow"] == {
        "method": "dis",
        "quality": "ultrafast",
        "stride": 4,
        "max_speed": 4.0,
    }
    episodes = list(iter_flow_episodes(tiny_flow))
    assert len(episodes) == 4
    ep = episodes[0]
    source = read_episode(tiny_dataset / manifest["episodes"][0]["file"])
    assert np.array_equal(ep.images["front"], source.images["front"])
    assert ep.flow["front"].shape == (len(source), 64, 64, 2)
    assert not ep.flow["wrist"][:4].any()
    expected = make_flow(FlowSpec()).sequence(source.images["wrist"])
    assert np.abs(ep.flow["wrist"] - expected).max() <= 1e-3 * np.abs(expected).max() + 1e-3  # float16
    assert all(e["mean_magnitude"]["front"] > 0.05 for e in manifest["episodes"])
    assert not list(tiny_dataset.rglob("*.tmp")) and not list(tiny_flow.rglob("*.tmp"))


def test_changed_source_is_refused(tiny_dataset, tiny_flow, tmp_path):
    source = tmp_path / "demos"
    shutil.copytree(tiny_dataset, source)
    flow_file = tiny_flow / "conveyor_pick/episode_000000.mcap"
    read_flow_episode(flow_file, source)  # same bytes: fine
    shutil.copy(source / "conveyor_pick/episode_000001.mcap", source / "conveyor_pick/episode_000000.mcap")
    with pytest.raises(EpisodeError, match="changed since the flow was extracted"):
        read_flow_episode(flow_file, source)


def test_resume_after_a_killed_run_gives_the_same_flow(tiny_dataset, tiny_flow, tmp_path):
    out = tmp_path / "killed"
    shutil.copytree(tiny_flow, out)
    (out / "manifest.json").unlink()
    (out / "dynamic_drop/episode_000000.mcap").unlink()
    cut = out / "conveyor_pick/episode_000001.mcap"
    cut.write_bytes(cut.read_bytes()[:3000])
    with pytest.raises(EpisodeError):
        read_flow_meta(cut)
    extract_flow.run(ExtractFlowConfig(input=tiny_dataset, out=out, resume=True))
    assert _hashes(out) == _hashes(tiny_flow)


def test_a_flow_file_missing_a_cameras_flow_is_a_one_line_error(tmp_path):
    """Its meta names two cameras, its messages hold one: refused by name, whichever camera is read."""
    path = tmp_path / "f.mcap"
    flow = np.ones((3, 4, 4, 2), np.float32)
    write_flow_episode(path, {"cameras": ["front", "wrist"]}, {"front": flow}, {}, {"frames": 3})
    assert np.array_equal(read_flow(path, ("front",))["front"], flow)
    with pytest.raises(EpisodeError, match=r"f\.mcap: corrupted flow episode .*/flow/wrist.*--resume"):
        read_flow(path)


def test_corrupted_input_episode_is_named(tiny_dataset, tmp_path):
    source = tmp_path / "demos"
    shutil.copytree(tiny_dataset, source)
    bad = source / "dynamic_drop/episode_000001.mcap"
    bad.write_bytes(bad.read_bytes()[:4000])
    out = tmp_path / "flow"
    with pytest.raises(DsdynError, match=r"dynamic_drop/episode_000001\.mcap: damaged"):  # by its sha256
        extract_flow.run(ExtractFlowConfig(input=source, out=out))
    assert not (out / "manifest.json").exists()


def test_refusals(tiny_dataset, tiny_flow, tmp_path):
    with pytest.raises(OutputExists):
        extract_flow.run(ExtractFlowConfig(input=tiny_dataset, out=tiny_flow))
    with pytest.raises(DsdynError, match="must differ"):
        extract_flow.run(ExtractFlowConfig(input=tiny_dataset, out=tiny_dataset, overwrite=True))
    with pytest.raises(DsdynError, match="no camera top"):
        extract_flow.run(ExtractFlowConfig(input=tiny_dataset, out=tmp_path / "x", cameras=("top",)))
    with pytest.raises(DsdynError, match="no manifest.json"):
        extract_flow.run(ExtractFlowConfig(input=tmp_path, out=tmp_path / "y"))
    copy = tmp_path / "copy"
    shutil.copytree(tiny_flow, copy)
    with pytest.raises(DsdynError, match="different settings.*flow"):
        extract_flow.run(
            ExtractFlowConfig(input=tiny_dataset, out=copy, resume=True, flow=replace(FlowSpec(), stride=2))
        )


def test_cli_extract_flow_and_info(tiny_dataset, tmp_path):
    out = tmp_path / "flow"
    runner = CliRunner()
    result = runner.invoke(
        app,
        [
            "extract-flow",
            "--data",
            str(tiny_dataset),
            "--out",
            str(out),
            "--cameras",
            "front",
            "--method",
            "farneback",
            "--stride",
            "2",
        ],
    )
    assert result.exit_code == 0, result.output
    meta, _ = read_flow_meta(out / "conveyor_pick/episode_000000.mcap")
    assert (
        meta["cameras"] == ["front"] and meta["flow"]["method"] == "farneback" and meta["flow"]["stride"] == 2
    )
    result = runner.invoke(app, ["info", str(out)])
    assert (
        "farneback-ultrafast" not in result.output
        and "stride 2" in result.output
        and "dynamic_drop" in result.output
    )


def test_a_flow_dataset_given_as_demos_is_named(tiny_flow, tmp_path):
    with pytest.raises(DsdynError, match="not a demonstration dataset.*dsdyn generate-demos"):
        extract_flow.run(ExtractFlowConfig(input=tiny_flow, out=tmp_path / "z"))


def _topics(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {c.topic for c in make_reader(f).get_summary().channels.values()}


def test_previews_go_to_the_first_episodes_of_each_task_and_change_no_flow(tiny_dataset, tiny_flow, tmp_path):
    out = tmp_path / "flow"
    extract_flow.run(ExtractFlowConfig(input=tiny_dataset, out=out, previews=1))
    for task in ("conveyor_pick", "dynamic_drop"):
        first, second = (f"{task}/episode_00000{i}.mcap" for i in (0, 1))
        assert {"/flow/front/preview", "/flow/wrist/preview"} <= _topics(out / first)
        assert not any(t.endswith("/preview") for t in _topics(out / second))
        assert "/flow/front/preview" in _topics(tiny_flow / second)  # the default: the first 3 a task
        ours = read_flow_episode(out / second, tiny_dataset, images=False)
        theirs = read_flow_episode(tiny_flow / second, tiny_dataset, images=False)
        assert np.array_equal(ours.flow["front"], theirs.flow["front"])
    result = CliRunner().invoke(
        app, ["extract-flow", "--data", str(tiny_dataset), "--out", str(tmp_path / "x"), "--previews", "some"]
    )
    assert result.exit_code != 0 and "--previews takes a number of episodes a task" in str(result.exception)
