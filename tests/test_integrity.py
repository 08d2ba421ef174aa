"""What the manifests promise, every reader checks: damaged bytes are named, and --resume redoes them."""

import json
import shutil
from dataclasses import replace

import pytest
import torch
from typer.testing import CliRunner

from dsdyn.cli import app
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import DamagedFile, sha256_file
from dsdyn.io.checkpoints import CheckpointError, load_planner
from dsdyn.io.episodes import EpisodeError, iter_episodes, read_episode
from dsdyn.stages import generate_demos, train_planner


def _flip(path, at=0.5, n=64):
    data = bytearray(path.read_bytes())
    i = int(len(data) * at)
    data[i : i + n] = bytes(b ^ 0xFF for b in data[i : i + n])
    path.write_bytes(bytes(data))


def test_a_damaged_episode_is_named_and_resume_redoes_only_it(tiny_dataset, tmp_path, monkeypatch):
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    victim, other = ds / "conveyor_pick/episode_000001.mcap", ds / "dynamic_drop/episode_000000.mcap"
    _flip(victim)
    with pytest.raises(DamagedFile, match="episode_000001.mcap: damaged.*--resume"):
        list(iter_episodes(ds, images=False))
    result = CliRunner().invoke(app, ["info", str(ds)])
    assert isinstance(result.exception, DsdynError) and "1 damaged (conveyor_pick/episode_000001" in str(
        result.exception
    )
    other_bytes = other.read_bytes()
    cfg = GenerateDemosConfig(
        out=ds, tasks=("conveyor_pick", "dynamic_drop"), episodes=2, seed=3, action_noise=0.3, resume=True
    )

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(generate_demos, "record_episode", crash)  # a first resume dies mid-way
    with pytest.raises(KeyboardInterrupt):
        generate_demos.run(cfg)
    assert not (ds / "manifest.json").exists() and (ds / ".manifest.previous.json").is_file()
    monkeypatch.undo()
    generate_demos.run(cfg)  # the hashes it needs survived the crash
    assert not (ds / ".manifest.previous.json").exists()
    manifest = {e["file"]: e["sha256"] for e in json.loads((ds / "manifest.json").read_text())["episodes"]}
    assert manifest["conveyor_pick/episode_000001.mcap"] == sha256_file(victim)  # redone, and recorded
    assert other.read_bytes() == other_bytes  # the good ones kept as they were
    assert len(list(iter_episodes(ds, images=False))) == 4


def test_a_damaged_compressed_chunk_is_one_clear_error(tiny_dataset, tmp_path):
    path = tmp_path / "e.mcap"
    shutil.copy(tiny_dataset / "conveyor_pick/episode_000000.mcap", path)
    _flip(path, at=0.3, n=256)  # inside the chunks (images, states), away from header and summary
    with pytest.raises(EpisodeError, match="e.mcap"):
        read_episode(path)


def test_damaged_weights_are_named_and_resume_rewrites_them(debug_planner_cfg, tmp_path):
    out = train_planner.run(replace(debug_planner_cfg, out=tmp_path / "p", steps=4, eval_every=4))
    good = {k: v.clone() for k, v in load_planner(out)[0].state_dict().items()}
    _flip(out / "model/model.safetensors", at=0.6)
    with pytest.raises(DamagedFile, match="model.safetensors: damaged.*--resume` rewrites it"):
        load_planner(out)
    result = CliRunner().invoke(app, ["info", str(out)])
    assert isinstance(result.exception, DsdynError) and "model.safetensors damaged" in str(result.exception)
    train_planner.run(replace(debug_planner_cfg, out=out, steps=4, eval_every=4, resume=True))
    rewritten = load_planner(out)[0].state_dict()
    assert all(torch.equal(good[k], rewritten[k]) for k in good)

    bare = tmp_path / "bare"
    shutil.copytree(out / "model", bare)
    weights = bare / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])  # truncated, and no manifest to compare with
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_planner(bare)
