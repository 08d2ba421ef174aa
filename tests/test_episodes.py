"""MCAP episodes: exact round trip, clear errors for missing, truncated and foreign files."""

import json

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.reader import make_reader
from mcap.writer import Writer

from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.io import EpisodeError, EpisodeWriter, episodes, read_episode, read_summary


def _record(path, steps=6, image_format="png"):
    env = DynBenchEnv("rolling_can", image_size=40)
    obs, info = env.reset(seed=4)
    expert = env.expert()
    kept = []
    meta = {
        "task": "rolling_can",
        "seed": 4,
        "instruction": env.instruction,
        "cameras": ["front", "wrist"],
        "image_size": 40,
        "params": env.params,
        "robot": "panda",
    }
    with EpisodeWriter(path, meta, env.cameras, image_format) as writer:
        for _ in range(steps):
            action = env.expert_action(expert)
            writer.add_step(obs, action, info["success"], {"grasped": info["grasped"]})
            kept.append((obs, action))
            obs, _, _, _, info = env.step(action)
        writer.finish({"success": False, "ended_by": "test"})
    return kept


def test_round_trip_is_exact(tmp_path):
    path = tmp_path / "ep.mcap"
    kept = _record(path)
    ep = read_episode(path)
    assert len(ep) == len(kept) and ep.task == "rolling_can" and ep.instruction == kept[0][0]["instruction"]
    for t, (obs, action) in enumerate(kept):
        for cam in ("front", "wrist"):
            assert np.array_equal(ep.images[cam][t], obs[cam])
        for key in ("qpos", "qtarget", "gripper", "gripper_cmd", "ee_pos", "ee_quat"):
            assert np.array_equal(ep.state[key][t], obs[key]), key
        assert np.array_equal(ep.actions[t], action)
        assert np.array_equal(ep.privileged[t], obs["privileged"])
    assert set(ep.diagnostics) == {"grasped"}


def test_jpeg_is_close_but_not_exact(tmp_path):
    kept = _record(tmp_path / "ep.mcap", steps=2, image_format="jpeg")
    ep = read_episode(tmp_path / "ep.mcap", cameras=("front",))
    diff = np.abs(ep.images["front"][0].astype(int) - kept[0][0]["front"].astype(int))
    assert 0 < diff.mean() < 12 and "wrist" not in ep.images
    # the codec's own RGB output is the reversed BGR decoding, pixel for pixel, and contiguous
    with open(tmp_path / "ep.mcap", "rb") as f:
        data = next(make_reader(f).iter_messages(topics=["/camera/front"]))[2].data
    jpeg = np.frombuffer(CompressedImage.FromString(data).data, np.uint8)
    assert np.array_equal(ep.images["front"][0], cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[..., ::-1])
    assert ep.images["front"].flags.c_contiguous


def test_an_episode_is_read_in_one_pass_over_the_file(tmp_path, monkeypatch):
    """The meta, summary, state and frames come from one walk of the file's chunks (an episode is
    about one chunk: a second walk would decompress and parse all of it again)."""
    path = tmp_path / "ep.mcap"
    kept = _record(path, steps=3)
    walks = []
    real = episodes.make_reader

    def counting(f):
        reader = real(f)
        iterate = reader.iter_messages
        reader.iter_messages = lambda *a, **k: walks.append(k.get("topics")) or iterate(*a, **k)
        return reader

    monkeypatch.setattr(episodes, "make_reader", counting)
    ep = read_episode(path)
    frames = episodes.read_frames(path, ("wrist",))
    assert len(walks) == 2 and walks[0] is None and "/camera/wrist" in walks[1]
    assert np.array_equal(frames["wrist"], ep.images["wrist"]) and len(ep) == len(kept)


def test_plain_mcap_reader_sees_foxglove_images(tmp_path):
    _record(tmp_path / "ep.mcap", steps=3)
    with open(tmp_path / "ep.mcap", "rb") as f:
        reader = make_reader(f)
        schemas = {
            ch.topic: reader.get_summary().schemas[ch.schema_id].name
            for ch in reader.get_summary().channels.values()
        }
        meta = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/episode/meta"])]
    assert schemas["/camera/front"] == "foxglove.CompressedImage"
    assert meta[0]["task"] == "rolling_can"


def test_truncated_file_is_a_clear_error(tmp_path):
    path = tmp_path / "ep.mcap"
    _record(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(EpisodeError, match=r"ep\.mcap.*(truncated|corrupted|readable)"):
        read_summary(path)


def test_missing_and_foreign_files_are_clear_errors(tmp_path):
    with pytest.raises(EpisodeError, match="no such episode file"):
        read_episode(tmp_path / "nope.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"definitely not mcap" * 20)
    with pytest.raises(EpisodeError, match="junk.mcap: not a readable MCAP"):
        read_episode(tmp_path / "junk.mcap")
    with open(tmp_path / "other.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="x")
        w.finish()
    with pytest.raises(EpisodeError, match="not a dsdyn episode"):
        read_episode(tmp_path / "other.mcap")


def test_aborted_writer_leaves_nothing(tmp_path):
    path = tmp_path / "ep.mcap"
    with pytest.raises(RuntimeError):
        with EpisodeWriter(path, {"task": "x"}, ("front",)) as writer:
            raise RuntimeError("killed")
    assert writer is not None and not path.exists() and not list(tmp_path.iterdir())
