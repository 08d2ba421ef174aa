"""`dsdyn export lerobot`: the LeRobotDataset v3.0 layout, read back with pyarrow and PyAV against the
MCAP episodes it came from (the round trip through the real lerobot is benchmarks/lerobot_roundtrip.py)."""

import json
import shutil

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from dsdyn.cli import app
from dsdyn.configs.export import ExportLerobotConfig
from dsdyn.errors import DsdynError
from dsdyn.io.episodes import iter_episodes
from dsdyn.stages import export


@pytest.fixture(scope="module")
def exported(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    return export.run(ExportLerobotConfig(dataset=tiny_dataset, out=out)), list(iter_episodes(tiny_dataset))


def _frames(path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        return [(f.time, f.to_ndarray(format="rgb24")) for f in container.decode(stream)]


def test_an_export_holds_every_frame_state_and_action_of_its_episodes(exported):
    out, episodes = exported
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert info["total_episodes"] == len(episodes) and info["total_frames"] == sum(len(e) for e in episodes)
    assert {"observation.images.front", "observation.images.wrist", "observation.state", "action"} <= set(
        info["features"]
    )
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    metas = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pydict()
    assert data["index"] == list(range(info["total_frames"]))
    frames = {
        c: _frames(out / f"videos/observation.images.{c}/chunk-000/file-000.mp4") for c in ("front", "wrist")
    }
    assert all(len(f) == info["total_frames"] for f in frames.values())
    for i, (ep, meta) in enumerate(zip(episodes, metas)):
        lo, hi = meta["dataset_from_index"], meta["dataset_to_index"]
        assert meta["episode_index"] == i and meta["length"] == len(ep) == hi - lo
        assert meta["tasks"] == [ep.instruction]
        assert tasks["task"][tasks["task_index"].index(data["task_index"][lo])] == ep.instruction
        state = np.concatenate([ep.state["qtarget"], ep.state["gripper_cmd"]], 1)
        assert np.array_equal(np.array(data["observation.state"][lo:hi], np.float32), state)  # exact
        assert np.array_equal(np.array(data["action"][lo:hi], np.float32), ep.actions)
        assert data["frame_index"][lo:hi] == list(range(len(ep))) and set(data["episode_index"][lo:hi]) == {i}
        for c in ("front", "wrist"):
            start = meta[f"videos/observation.images.{c}/from_timestamp"]
            assert start == pytest.approx(lo / 30) and meta[
                f"videos/observation.images.{c}/to_timestamp"
            ] == (pytest.approx(hi / 30))
            decoded = np.stack([f for _, f in frames[c][lo:hi]]).astype(int)
            assert frames[c][lo][0] == pytest.approx(start, abs=1e-3)  # a frame's time is its timestamp
            err = np.abs(decoded - ep.images[c]).mean()
            # H.264 yuv420p at crf 18: about 2 of the 3 levels are the colour subsampling at 64 px
            assert err < 6.0, f"{c} of episode {i}: mean error {err:.1f} of 255"
    stats = json.loads((out / "meta/stats.json").read_text())
    every = np.concatenate([e.actions for e in episodes])
    assert np.allclose(stats["action"]["mean"], every.mean(0), atol=1e-5)
    assert np.allclose(stats["action"]["std"], every.std(0), atol=1e-5)
    assert np.array(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    described = CliRunner().invoke(app, ["info", str(out)])
    assert described.exit_code == 0 and "LeRobotDataset v3.0" in described.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["sha256"] for e in manifest["episodes"]] == [
        json.loads((ep.path.parents[1] / "manifest.json").read_text())["episodes"][i]["sha256"]
        for i, ep in enumerate(episodes)
    ]


def test_an_export_refuses_to_overwrite_and_names_a_damaged_episode(exported, tiny_dataset, tmp_path):
    out, _ = exported
    result = CliRunner().invoke(app, ["export", "lerobot", str(tiny_dataset), str(out)])
    assert result.exit_code != 0 and "--overwrite" in str(result.exception)
    damaged = tmp_path / "demos"
    shutil.copytree(tiny_dataset, damaged)
    first = json.loads((damaged / "manifest.json").read_text())["episodes"][0]["file"]
    with open(damaged / first, "r+b") as f:
        f.seek(200)
        f.write(b"\0" * 16)
    with pytest.raises(DsdynError, match=first.replace("/", ".")):
        export.run(ExportLerobotConfig(dataset=damaged, out=tmp_path / "x"))
    assert not (tmp_path / "x").exists()  # nothing written before every file checked out
    with pytest.raises(DsdynError, match="--crf takes H.264's quality scale"):
        export.run(ExportLerobotConfig(dataset=tiny_dataset, out=tmp_path / "z", crf=60))
    with pytest.raises(DsdynError, match="no episodes of rolling_can"):
        export.run(ExportLerobotConfig(dataset=tiny_dataset, out=tmp_path / "y", tasks=("rolling_can",)))
