"""generate-demos: manifest, refusal to overwrite, --resume after a killed run, workers."""

import json
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest

from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.errors import DsdynError
from dsdyn.io import OutputExists, iter_episodes, sha256_file
from dsdyn.stages import generate_demos

CFG = GenerateDemosConfig(tasks=("conveyor_pick", "dynamic_drop"), episodes=2, seed=3, action_noise=0.3)


def _hashes(root):
    manifest = json.loads((root / "manifest.json").read_text())
    return {e["file"]: e["sha256"] for e in manifest["episodes"]}


def test_dataset_layout_and_manifest(tiny_dataset):
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    config = json.loads((tiny_dataset / "config.json").read_text())
    assert config["tasks"] == ["conveyor_pick", "dynamic_drop"] and config["seed"] == 3
    assert [e["seed"] for e in manifest["episodes"]] == [3, 4, 3, 4]
    assert manifest["versions"]["mujoco"] and manifest["schema"] == "dsdyn.demos/1"
    for entry in manifest["episodes"]:
        path = tiny_dataset / entry["file"]
        assert path.parent.name == entry["task"]
        assert sha256_file(path) == entry["sha256"]
        assert entry["success"] and entry["length"] > 10
    episodes = list(iter_episodes(tiny_dataset))
    assert [len(e) for e in episodes] == [e["length"] for e in manifest["episodes"]]
    assert not [p for p in tiny_dataset.rglob("*.tmp")]


def test_existing_output_is_refused_without_overwrite(tiny_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    with pytest.raises(OutputExists, match="--overwrite.*--resume"):
        generate_demos.run(replace(CFG, out=out))
    with pytest.raises(DsdynError, match="exclude each other"):
        generate_demos.run(replace(CFG, out=out, overwrite=True, resume=True))


def test_resume_after_a_killed_run_gives_the_same_dataset(tiny_dataset, tmp_path):
    out = tmp_path / "killed"
    shutil.copytree(tiny_dataset, out)
    # What a kill leaves: no manifest, one episode missing, one cut short, a stray temporary file.
    (out / "manifest.json").unlink()
    (out / "dynamic_drop/episode_000001.mcap").unlink()
    cut = out / "conveyor_pick/episode_000000.mcap"
    cut.write_bytes(cut.read_bytes()[:5000])
    (out / "conveyor_pick/.episode_000001.mcap.123.tmp").write_bytes(b"partial")
    generate_demos.run(replace(CFG, out=out, resume=True))
    assert _hashes(out) == _hashes(tiny_dataset)


def test_resume_refuses_other_settings(tiny_dataset, tmp_path):
    out = tmp_path / "other"
    shutil.copytree(tiny_dataset, out)
    with pytest.raises(DsdynError, match="different settings.*image_size"):
        generate_demos.run(replace(CFG, out=out, resume=True, image_size=32))


def test_resume_of_a_folder_older_than_a_setting(tiny_dataset, tmp_path):
    """A folder made before `action_noise` existed was recorded without noise: it resumes at 0, and
    only at 0, though the default is now each task's own."""
    out = tmp_path / "older"
    shutil.copytree(tiny_dataset, out)
    config = json.loads((out / "config.json").read_text())
    del config["action_noise"]
    (out / "config.json").write_text(json.dumps(config))
    assert GenerateDemosConfig().action_noise is None  # the default: each task's own
    with pytest.raises(DsdynError, match="different settings.*action_noise"):
        generate_demos.run(replace(CFG, out=out, resume=True))
    generate_demos.run(replace(CFG, out=out, resume=True, action_noise=0.0))
    assert _hashes(out) == _hashes(tiny_dataset)
    assert json.loads((out / "config.json").read_text())["action_noise"] == 0.0


def test_workers_give_identical_results(tiny_dataset, tmp_path):
    out = tmp_path / "two_workers"
    generate_demos.run(replace(CFG, out=out, workers=2))
    assert _hashes(out) == _hashes(tiny_dataset)


def test_overwrite_replaces(tiny_dataset, tmp_path):
    out = tmp_path / "over"
    shutil.copytree(tiny_dataset, out)
    (out / "stale.txt").write_text("old")
    generate_demos.run(replace(CFG, out=out, overwrite=True, tasks=("conveyor_pick",), episodes=1))
    assert not (out / "stale.txt").exists()
    assert len(_hashes(out)) == 1
    assert os.listdir(out / "conveyor_pick") == ["episode_000000.mcap"]


def test_failed_expert_episodes_are_recorded_marked_and_left_out(tmp_path, monkeypatch):
    from dsdyn.dynbench.tasks.conveyor_pick import ConveyorPick

    monkeypatch.setattr(ConveyorPick, "time_limit", 5)  # too short for the expert to succeed
    out = generate_demos.run(replace(CFG, out=tmp_path / "fail", tasks=("conveyor_pick",), episodes=1))
    entry = json.loads((out / "manifest.json").read_text())["episodes"][0]
    assert entry["success"] is False and entry["length"] == 5
    assert list(iter_episodes(out)) == []
    [episode] = iter_episodes(out, include_failed=True)
    assert episode.summary["ended_by"] == "time_limit" and not episode.success


def test_bad_sizes_and_formats_are_refused_before_any_work(tmp_path):
    with pytest.raises(DsdynError, match="image-size"):
        generate_demos.run(replace(CFG, out=tmp_path / "a", image_size=4))
    with pytest.raises(DsdynError, match="image-format"):
        generate_demos.run(replace(CFG, out=tmp_path / "b", image_format="gif"))
    with pytest.raises(DsdynError, match="at least 1"):
        generate_demos.run(replace(CFG, out=tmp_path / "c", episodes=0))
    assert not any((tmp_path / n).exists() for n in "abc")


def test_noise_injection_records_the_clean_expert_action(tmp_path):
    """With --action-noise the arm executes noisy deltas (the commanded state drifts away from the sum
    of recorded actions) while the recorded labels are the expert's; without it they agree exactly."""
    from dsdyn.dynbench import spec as S
    from dsdyn.io import read_episode

    def drift(noise, name):
        out = generate_demos.run(
            replace(CFG, out=tmp_path / name, tasks=("rolling_ball",), episodes=1, action_noise=noise)
        )
        ep = read_episode(out / "rolling_ball/episode_000000.mcap", images=False)
        integrated = np.clip(
            ep.state["qtarget"][:-1] + np.clip(ep.actions[:-1, :7], S.ACTION_LOW[:7], S.ACTION_HIGH[:7]),
            S.JOINT_LOWER,
            S.JOINT_UPPER,
        )
        return np.abs(ep.state["qtarget"][1:] - integrated).max(), ep

    clean, _ = drift(0.0, "clean")
    noisy, ep = drift(0.3, "noisy")
    assert clean < 1e-6 and noisy > 1e-3
    assert ep.meta["action_noise"] == 0.3 and ep.success
    with pytest.raises(DsdynError, match="action-noise"):
        generate_demos.run(replace(CFG, out=tmp_path / "bad", action_noise=2.0))


def test_each_task_has_its_own_default_noise_and_options_override_it():
    """The headline recipe's demonstrations are generate-demos' defaults: 0.6, and 0.3 on the precise
    placements; --action-noise sets every task, --task-noise one."""
    from dsdyn.dynbench.tasks import TASKS

    plain = GenerateDemosConfig()
    assert {t for t in TASKS if plain.noise_of(t) == 0.3} == {
        "dynamic_stack", "mobile_pour", "conveyor_sort", "moving_insert"
    }  # fmt: skip
    assert {plain.noise_of(t) for t in TASKS} == {0.3, 0.6}
    every = replace(plain, action_noise=0.1, task_noise=(("rolling_can", 0.5),))
    assert every.noise_of("dynamic_stack") == 0.1 and every.noise_of("rolling_can") == 0.5


def test_task_noise_sets_one_task_apart(tiny_dataset, tmp_path):
    """--task-noise gives a task its own DART noise: its episodes are the same as a recording at that
    noise, the others keep --action-noise; a bad pair is refused before any work."""
    tasks = CFG.tasks
    mixed = tmp_path / "mixed"
    generate_demos.run(replace(CFG, out=mixed, task_noise=((tasks[0], 0.0),)))
    plain = generate_demos.run(replace(CFG, out=tmp_path / "plain", tasks=(tasks[0],), action_noise=0.0))
    hashes, reference = _hashes(mixed), _hashes(tiny_dataset)
    ours = {k: v for k, v in hashes.items() if k.startswith(tasks[0])}
    assert ours == _hashes(plain) and ours != {k: v for k, v in reference.items() if k.startswith(tasks[0])}
    assert {k: v for k, v in hashes.items() if not k.startswith(tasks[0])} == {
        k: v for k, v in reference.items() if not k.startswith(tasks[0])
    }
    with pytest.raises(DsdynError, match="unknown task in --task-noise 'nope'"):
        generate_demos.run(replace(CFG, out=tmp_path / "a", task_noise=(("nope", 0.1),)))
    with pytest.raises(DsdynError, match="--task-noise .*in \\[0, 1\\]"):
        generate_demos.run(replace(CFG, out=tmp_path / "b", task_noise=((tasks[0], 1.5),)))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
