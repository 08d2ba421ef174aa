"""The Flow-Planner: shapes, flow matching, time-shift indices, training, checkpoints, resume, DDP."""

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dsdyn.configs.train_planner import planner_config
from dsdyn.dynbench.tasks import TASKS
from dsdyn.errors import DsdynError
from dsdyn.io.checkpoints import CheckpointError, load_planner, save_planner
from dsdyn.io.episodes import read_episode
from dsdyn.io.planner_data import PlannerData, build_cache, shift_indices
from dsdyn.models.augment import draw_shifts, shift_images
from dsdyn.models.normalizer import Normalizer
from dsdyn.models.planner import ENCODERS, VARIANTS, FlowPlanner, KeypointTokens, PlannerConfig
from dsdyn.models.policy import PlannerPolicy
from dsdyn.stages import train_planner
from dsdyn.stages.train_planner import Trainer

SMALL = PlannerConfig(
    conv_width=8, dim=32, tokens_side=2, keypoints=4, prefix_layers=1, expert_layers=1, heads=2, horizon=5
)


def _inputs(cfg, b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(b, 2, 3, 64, 64, generator=g)
    motion = torch.rand(b, 2, cfg.motion_channels, 64, 64, generator=g) if cfg.motion_channels else None
    text = torch.randint(1, cfg.vocab_size, (b, cfg.max_text), generator=g)
    mask = torch.arange(cfg.max_text)[None].expand(b, -1) < 5
    return rgb, motion, torch.randn(b, 8, generator=g), text, mask


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_has_the_right_shapes(variant):
    cfg = replace(SMALL, variant=variant)
    model = FlowPlanner(cfg)
    rgb, motion, state, text, mask = _inputs(cfg)
    tokens = model.encode_images(rgb, motion)
    streams = 1 if variant in ("no-flow", "base") else 2
    assert tokens.shape == (3, streams * 2 * 4, 32)
    prefix, pad = model.encode_prefix(tokens, state, text, mask)
    # image tokens, words, the state token and the auxiliary head's token
    assert prefix.shape == (3, tokens.shape[1] + cfg.max_text + 2, 32) and pad.shape == prefix.shape[:2]
    assert pad[:, tokens.shape[1] + 5 : -2].all() and not pad[:, :5].any() and not pad[:, -2:].any()
    assert model.aux(prefix).shape == (3, cfg.aux_dim)
    chunk = model.sample(prefix, pad, torch.randn(3, 5, 8))
    assert chunk.shape == (3, 5, 8) and torch.isfinite(chunk).all()
    assert model.loss(prefix, pad, torch.randn(3, 5, 8)).item() > 0


@pytest.mark.parametrize("encoder", ENCODERS)
def test_both_encoders_give_tokens_of_the_configured_count(encoder):
    cfg = replace(SMALL, encoder=encoder, keypoints=6, tokens_side=3)
    tokens = FlowPlanner(cfg).encode_images(*_inputs(cfg)[:2])
    per_image = 6 if encoder == "keypoints" else 9
    assert tokens.shape == (3, 2 * 2 * per_image, 32)


def test_spatial_softmax_finds_where_a_map_peaks():
    """A keypoint is the expected position of its map: a sharp peak at a known cell gives that
    cell's centre and a peakedness near 1; a flat map gives the image centre and 0."""
    enc = KeypointTokens(3, 8, 16, keypoints=2, stride=4)
    side = 16  # 64 px / 4
    logits = torch.zeros(1, 2, side, side)
    logits[0, 0, 12, 3] = 50.0  # row 12, column 3; map 1 stays flat

    class Fixed(torch.nn.Module):
        def forward(self, x):
            return logits.expand(x.shape[0], -1, -1, -1)

    enc.attend = Fixed()
    points = enc.points(torch.zeros(1, 3, 64, 64))[0, :, :3]  # (K, 3): x, y, peakedness
    centre = lambda i: -1 + (2 * i + 1) / side  # noqa: E731
    assert points[0, 0].item() == pytest.approx(centre(3), abs=1e-4)
    assert points[0, 1].item() == pytest.approx(centre(12), abs=1e-4)
    assert points[0, 2].item() == pytest.approx(1.0, abs=1e-3)
    assert points[1].abs().max().item() < 1e-5


def test_fine_keypoint_maps_are_at_half_resolution_and_add_the_trunks_logits():
    enc = KeypointTokens(3, 8, 16, keypoints=2, stride=2)

    class Fixed(torch.nn.Module):
        def __init__(self, value):
            super().__init__()
            self.value = value

        def forward(self, x):
            return self.value.expand(x.shape[0], -1, -1, -1)

    coarse = torch.zeros(1, 2, 16, 16)
    coarse[0, 0, 6, 6] = 40.0  # the trunk picks a quarter-resolution cell ...
    fine = torch.zeros(1, 2, 32, 32)
    fine[0, 0, 13, 12] = 20.0  # ... the fine branch the half-resolution cell within it
    enc.attend, enc.fine = Fixed(coarse), Fixed(fine)
    points = enc.points(torch.zeros(1, 3, 64, 64))[0, :, :3]
    centre = lambda i: -1 + (2 * i + 1) / 32  # noqa: E731
    assert points[0, 0].item() == pytest.approx(centre(12), abs=1e-4)
    assert points[0, 1].item() == pytest.approx(centre(13), abs=1e-4)


def test_a_pooled_checkpoint_from_before_the_encoder_setting_still_loads(tmp_path):
    cfg = replace(SMALL, encoder="pool")
    torch.manual_seed(0)
    model = FlowPlanner(cfg)
    norm = Normalizer.fit(np.random.rand(20, 8).astype(np.float32), np.random.rand(20, 8).astype(np.float32))
    save_planner(tmp_path / "model", model, norm)
    config = json.loads((tmp_path / "model" / "config.json").read_text())
    del config["encoder"], config["keypoints"]
    (tmp_path / "model" / "config.json").write_text(json.dumps(config))
    loaded, _ = load_planner(tmp_path)
    assert loaded.cfg.encoder == "pool"
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values()))


def test_random_shift_moves_a_camera_and_its_motion_image_together():
    images = torch.arange(2 * 2 * 3 * 8 * 8, dtype=torch.float32).reshape(2, 2, 3, 8, 8)
    offsets = torch.tensor([[1, 0], [0, -2], [0, 0], [3, 3]])
    shifted = shift_images(images, offsets, channels_last=False)
    last = shift_images(images.permute(0, 1, 3, 4, 2), offsets).permute(0, 1, 4, 2, 3)
    assert torch.equal(shifted, last)  # both layouts agree
    assert torch.equal(shifted[0, 0, :, :-1], images[0, 0, :, 1:])  # one row down in the source
    assert torch.equal(shifted[0, 0, :, -1], images[0, 0, :, -1])  # edge replicated
    assert torch.equal(shifted[0, 1, :, :, 2:], images[0, 1, :, :, :-2])
    assert torch.equal(shifted[1, 0], images[1, 0])


def test_training_batches_shift_rgb_and_motion_by_the_same_offsets(debug_planner_cfg):
    cfg = replace(debug_planner_cfg, image_shift=3)
    data = PlannerData.open(
        build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed), aux=True
    )
    trainer = Trainer(cfg, data, 0, 1)
    rows = np.arange(6)
    plain = trainer.batch(rows, np.zeros(6, int))
    moved = trainer.batch(rows, np.zeros(6, int), augment=torch.Generator().manual_seed(0))
    offsets = draw_shifts(6 * 2, 3, torch.Generator().manual_seed(0), "cpu")
    assert torch.equal(moved.rgb, shift_images(plain.rgb, offsets, channels_last=False))
    assert torch.equal(moved.motion, shift_images(plain.motion, offsets, channels_last=False))
    assert not torch.equal(moved.rgb, plain.rgb)


def test_auxiliary_targets_are_the_moving_bodys_offset_from_the_tcp_and_its_velocity(debug_planner_cfg):
    cfg = debug_planner_cfg
    folder = build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed)
    data = PlannerData.open(folder, aux=True)
    for e in data.episodes:
        ep = read_episode(Path(e["file"]), images=False)
        k = TASKS[e["task"]].tracked.index(TASKS[e["task"]].moving)
        rows = slice(e["start"], e["start"] + e["length"])
        want_pos = ep.privileged[:, 10 * k : 10 * k + 3] - ep.state["ee_pos"]
        assert np.allclose(data.aux[rows, :3], want_pos, atol=1e-6)
        assert np.allclose(data.aux[rows, 3:], ep.privileged[:, 10 * k + 7 : 10 * k + 10], atol=1e-6)
    assert np.abs(data.aux[:, :3]).max() > 0.05  # the target is somewhere else than the hand


def test_warming_the_cache_reads_the_named_arrays_once_and_only_when_they_fit(debug_planner_cfg, monkeypatch):
    cfg = debug_planner_cfg
    folder = build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed)
    data = PlannerData.open(folder)
    before = np.array(data.polar)
    assert data.warm(("rgb", "polar")) == data.rgb.nbytes + data.polar.nbytes
    assert np.array_equal(np.array(data.polar), before)  # reading changes nothing
    assert data.warm(("state",)) == data.state.nbytes
    monkeypatch.setattr("dsdyn.io.planner_data.available_memory", lambda: data.rgb.nbytes // 2)
    assert data.warm(("rgb",)) == 0  # larger than the memory there is: left to the disk


def test_motion_stream_is_required_where_the_variant_has_one():
    with pytest.raises(ValueError, match="needs a motion input"):
        FlowPlanner(SMALL).encode_images(torch.rand(1, 2, 3, 64, 64), None)


def test_sampling_with_the_true_velocity_recovers_the_chunk():
    """On straight flow-matching paths the true velocity is (x_t - a) / t, so Euler lands on a."""
    model = FlowPlanner(SMALL)
    target = torch.randn(2, 5, 8)
    model.velocity = lambda x, t, prefix, pad: (x - target) / t[:, None, None]
    out = model.sample(
        torch.zeros(2, 1, 32), torch.zeros(2, 1, dtype=torch.bool), torch.randn(2, 5, 8), steps=10
    )
    assert torch.allclose(out, target, atol=1e-5)


def test_time_shift_indices_on_a_known_episode():
    state_step, chunk, valid = shift_indices(
        np.array([0, 5, 8, 9]), np.array([10, 10, 10, 10]), np.array([2, 3, 2, 0]), 4
    )
    assert state_step.tolist() == [2, 8, 9, 9]
    assert chunk.tolist() == [[2, 3, 4, 5], [8, 9, 9, 9], [9, 9, 9, 9], [9, 9, 9, 9]]
    assert valid.tolist() == [[1, 1, 1, 1], [1, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]]


def test_training_batches_take_state_and_chunk_from_the_shifted_step(debug_planner_cfg):
    cfg = debug_planner_cfg
    folder = build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed)
    data = PlannerData.open(folder, aux=True)
    trainer = Trainer(cfg, data, 0, 1)
    ep = data.episodes[0]
    rows = np.array([ep["start"] + 3, ep["start"] + ep["length"] - 2])
    batch = trainer.batch(rows, np.array([2, 2]))
    assert batch.shift.tolist() == [2, 1]  # what the state is ahead of the images, cut at the end
    want_state = data.state[ep["start"] + 5]
    assert torch.allclose(batch.state[0], trainer.normalizer.state(torch.from_numpy(np.array(want_state))))
    assert np.array_equal(
        batch.raw_actions[0], data.action[ep["start"] + 5 : ep["start"] + 5 + cfg.model.horizon]
    )
    last = ep["start"] + ep["length"] - 1  # shift clipped to the last step; beyond it the arm holds
    assert np.array_equal(batch.raw_actions[1, 0], data.action[last])
    assert (
        not batch.raw_actions[1, 1:, :7].any() and (batch.raw_actions[1, 1:, 7] == data.action[last, 7]).all()
    )
    assert torch.equal(
        batch.rgb[0], torch.from_numpy(np.array(data.rgb[rows[0]])).permute(0, 3, 1, 2).float() / 255
    )


def test_zero_shift_sets_the_share_of_samples_drawn_unshifted(debug_planner_cfg):
    cfg = debug_planner_cfg
    folder = build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed)
    data = PlannerData.open(folder, aux=True)

    def shifts(**overrides):
        trainer = Trainer(replace(cfg, batch_size=512, **overrides), data, 0, 1)
        return np.concatenate([trainer.draw(step)[1] for step in range(10)])

    top = cfg.model.max_shift
    uniform, half, never = shifts(), shifts(zero_shift=0.5), shifts(zero_shift=0.0)
    assert set(uniform) == set(range(top + 1)) and abs((uniform == 0).mean() - 1 / (top + 1)) < 0.03
    assert abs((half == 0).mean() - 0.5) < 0.03 and set(half[half > 0]) == set(range(1, top + 1))
    assert (never > 0).all() and (shifts(zero_shift=1.0) == 0).all()
    with pytest.raises(DsdynError, match="zero_shift is the share"):
        planner_config("debug", "base", head="transformer", zero_shift=0.5)  # no time shift to weight
    with pytest.raises(DsdynError, match="zero_shift is the share"):
        planner_config("debug", "full", head="transformer", zero_shift=1.5)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    model = FlowPlanner(SMALL)
    norm = Normalizer.fit(np.random.rand(20, 8), np.random.rand(20, 8))
    save_planner(tmp_path / "ckpt", model, norm)
    loaded, norm2 = load_planner(tmp_path / "ckpt")
    assert loaded.cfg == SMALL and np.array_equal(norm2.action_std, norm.action_std)
    rgb, motion, state, text, mask = _inputs(SMALL)
    with torch.no_grad():
        a = model.encode_prefix(model.encode_images(rgb, motion), state, text, mask)[0]
        b = loaded.encode_prefix(loaded.encode_images(rgb, motion), state, text, mask)[0]
    assert torch.equal(a, b)


def test_bad_checkpoints_are_one_line_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no planner checkpoint there; train one"):
        load_planner(tmp_path / "none")
    model = FlowPlanner(SMALL)
    save_planner(tmp_path / "ckpt", model, Normalizer.fit(np.zeros((2, 8)), np.zeros((2, 8))))
    config = json.loads((tmp_path / "ckpt/config.json").read_text())
    (tmp_path / "ckpt/config.json").write_text(json.dumps(config | {"dim": 48}))
    with pytest.raises(CheckpointError, match="does not match its config.json") as err:
        load_planner(tmp_path / "ckpt")
    assert "\n" not in str(err.value)
    (tmp_path / "ckpt/normalizer.json").unlink()
    with pytest.raises(CheckpointError, match="missing normalizer.json"):
        load_planner(tmp_path / "ckpt")


def _weights(out):
    model, _ = load_planner(out)
    return model.state_dict()


def test_training_writes_a_complete_run_and_learns(debug_planner_cfg, tmp_path):
    """After 600 debug steps, sampled chunks are much closer to the expert's than an untrained model's,
    and closer than always predicting the mean action."""
    cfg = replace(
        debug_planner_cfg,
        out=tmp_path / "run",
        steps=600,
        batch_size=16,
        lr=2e-3,
        eval_every=100,
        save_every=1000,
        val_fraction=0,
        image_shift=0,  # measured on the training frames themselves: fitting them, not generalising
    )
    out = train_planner.run(cfg)
    for name in ("config.json", "manifest.json", "metrics.jsonl", "curves.png", "model/model.safetensors"):
        assert (out / name).is_file(), name
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 600 and rows[-1]["train_loss"] < 0.6 * rows[0]["train_loss"]

    model, norm = load_planner(out)
    data = PlannerData.open(
        build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed), aux=True
    )
    trainer = Trainer(replace(cfg, val_fraction=0), data, 0, 1)
    rows = np.random.default_rng(0).choice(len(data.step), 64, replace=False)
    batch = trainer.batch(rows, np.zeros(64, int))

    def chunk_error(m):
        with torch.no_grad():
            prefix, pad = m.encode_prefix(
                m.encode_images(batch.rgb, batch.motion), batch.state, batch.text, batch.text_mask
            )
            pred = norm.unaction(
                m.sample(
                    prefix, pad, torch.randn(batch.actions.shape, generator=torch.Generator().manual_seed(1))
                )
            )
        return float(np.abs(pred.numpy() - batch.raw_actions)[..., :7].mean())

    torch.manual_seed(123)
    untrained = FlowPlanner(model.cfg)
    trained_error = chunk_error(model)
    assert trained_error < 0.5 * chunk_error(untrained)
    assert trained_error < 0.8 * float(np.abs(norm.action_mean[:7] - batch.raw_actions[..., :7]).mean())


def test_resume_after_a_kill_matches_an_uninterrupted_run(debug_planner_cfg, tmp_path, monkeypatch):
    cfg = replace(debug_planner_cfg, steps=20, save_every=10, eval_every=10)
    whole = train_planner.run(replace(cfg, out=tmp_path / "whole"))

    real = Trainer.update_step

    def killed(self, step):
        if step == 15:
            raise KeyboardInterrupt
        return real(self, step)

    monkeypatch.setattr(Trainer, "update_step", killed)
    with pytest.raises(KeyboardInterrupt):
        train_planner.run(replace(cfg, out=tmp_path / "killed"))
    assert not (tmp_path / "killed/manifest.json").exists()
    monkeypatch.setattr(Trainer, "update_step", real)
    with open(tmp_path / "killed/metrics.jsonl", "a") as f:
        f.write('{"step": 16, "train_lo')  # a line torn by the kill
    train_planner.run(replace(cfg, out=tmp_path / "killed", resume=True))
    a, b = _weights(whole), _weights(tmp_path / "killed")
    assert all(torch.equal(a[k], b[k]) for k in a)
    steps = [
        json.loads(line)["step"] for line in (tmp_path / "killed/metrics.jsonl").read_text().splitlines()
    ]
    assert steps == sorted(set(steps))
    # Resuming the finished run changes nothing and keeps its results.
    final = json.loads((tmp_path / "whole/manifest.json").read_text())["final"]
    train_planner.run(replace(cfg, out=tmp_path / "whole", resume=True))
    again = json.loads((tmp_path / "whole/manifest.json").read_text())["final"]
    assert again["val_loss"] == final["val_loss"] and again["val_joint_mae_rad"] == final["val_joint_mae_rad"]


def test_a_kill_between_the_model_and_resume_writes_resumes_as_one_unit(
    debug_planner_cfg, tmp_path, monkeypatch
):
    """Killed after model/ of step 10 is written but before resume/ is: resume/ still says step 5,
    and continuing from it must not mix step-10 weights with step-5 optimiser state."""
    cfg = replace(debug_planner_cfg, steps=15, save_every=5, eval_every=15)
    whole = train_planner.run(replace(cfg, out=tmp_path / "whole"))
    real = train_planner.save_resume

    def killed(folder, model, optimizer, step):
        if step == 10:
            raise KeyboardInterrupt
        return real(folder, model, optimizer, step)

    monkeypatch.setattr(train_planner, "save_resume", killed)
    with pytest.raises(KeyboardInterrupt):
        train_planner.run(replace(cfg, out=tmp_path / "killed"))
    monkeypatch.setattr(train_planner, "save_resume", real)
    assert json.loads((tmp_path / "killed/resume/state.json").read_text())["step"] == 5
    train_planner.run(replace(cfg, out=tmp_path / "killed", resume=True))
    a, b = _weights(whole), _weights(tmp_path / "killed")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_kill_during_the_model_swap_is_named_and_resume_restores_it(debug_planner_cfg, tmp_path):
    cfg = replace(debug_planner_cfg, steps=10, save_every=5, eval_every=10, out=tmp_path / "p")
    out = train_planner.run(cfg)
    before = _weights(out)
    # Killed between "model/ -> .model.old" and ".model.PID.tmp -> model/", with a torn temp file.
    (out / "model").rename(out / ".model.old")
    (out / ".model.4242.tmp").mkdir()
    (out / ".metrics.jsonl.4242.tmp").write_text("{")
    with pytest.raises(CheckpointError, match="being replaced when the run was killed.*--resume"):
        load_planner(out)
    train_planner.run(replace(cfg, resume=True))
    after = _weights(out)
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert not [p.name for p in out.iterdir() if p.name.endswith((".old", ".tmp"))]


def test_a_run_older_than_a_model_setting_resumes_as_it_was_made(debug_planner_cfg, tmp_path):
    """A run whose config.json predates a model field (here `shift_input`) resumes under that field's
    default, the behaviour it was trained with, and not under another value."""
    from dsdyn.configs.train_planner import LEGACY, RUN_OPTIONS
    from dsdyn.errors import DsdynError
    from dsdyn.io.artifacts import begin_output

    out = tmp_path / "run"

    def begin(cfg):
        begin_output(out, cfg, run_options=RUN_OPTIONS, what="training", legacy=LEGACY)

    begin(replace(debug_planner_cfg, out=out))
    config = json.loads((out / "config.json").read_text())
    del config["model"]["shift_input"]
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(DsdynError, match="different settings .model"):
        begin(
            replace(
                debug_planner_cfg,
                out=out,
                resume=True,
                model=replace(debug_planner_cfg.model, shift_input=True),
            )
        )
    (out / "config.json").write_text(json.dumps(config))
    begin(replace(debug_planner_cfg, out=out, resume=True))
    assert json.loads((out / "config.json").read_text())["model"]["shift_input"] is False


def test_existing_output_is_refused(debug_planner_cfg, tmp_path):
    out = tmp_path / "exists"
    out.mkdir()
    (out / "x").write_text("x")
    with pytest.raises(DsdynError, match="--overwrite"):
        train_planner.run(replace(debug_planner_cfg, out=out))
    with pytest.raises(DsdynError, match="not a flow dataset|no manifest.json"):
        train_planner.run(replace(debug_planner_cfg, out=tmp_path / "new", data=(tmp_path,)))


def test_policy_infer_returns_a_chunk_and_timings(debug_planner_cfg, tmp_path):
    out = train_planner.run(replace(debug_planner_cfg, out=tmp_path / "p", steps=2, eval_every=2))
    policy = PlannerPolicy(*load_planner(out))
    result = policy.infer(policy.blank_obs())
    assert result["actions"].shape == (debug_planner_cfg.model.horizon, 8)
    assert {"rgb_encoder", "flow_encoder", "prefix", "decode", "euler_step_mean", "total"} <= set(
        result["timing_ms"]
    )
    assert policy.cfg.flow_quality == "ultrafast" and policy.cfg.flow_stride == 4  # taken from the data


def test_torchrun_with_two_processes(debug_planner_cfg, tmp_path):
    torchrun = shutil.which("torchrun", path=os.path.dirname(sys.executable))
    assert torchrun, "torchrun comes with torch"
    out = tmp_path / "ddp"
    env = os.environ | {"DSDYN_DDP_BACKEND": "gloo", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            torchrun,
            "--standalone",  # a free port of its own, never one a previous run still holds
            "--nproc-per-node",
            "2",
            "-m",
            "dsdyn",
            "train-planner",
            "--data",
            str(debug_planner_cfg.data[0]),
            "--out",
            str(out),
            "--preset",
            "debug",
            "--steps",
            "6",
            "--cache-dir",
            str(debug_planner_cfg.cache_dir),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["world_size"] == 2 and manifest["config"]["steps"] == 6
    assert (out / "model" / "model.safetensors").is_file()
    # the estimate head: each process reads half of the estimate pass, which every process plans on
    est = tmp_path / "ddp_estimate"
    head = ["--head", "estimate", "--perception-steps", "4", "--steps", "4"]
    args = [a if a != str(out) else str(est) for a in proc.args] + head
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((est / "manifest.json").read_text())["world_size"] == 2
    saved = np.load(est / "estimates.npz")
    frames = int(saved["lengths"].sum())
    assert saved["normalised"].shape[0] == frames and np.isfinite(saved["normalised"]).all()
    halves = np.array_split(saved["normalised"], 2)
    assert all(h.std(0).max() > 0 for h in halves)  # the second process's half came back, not a blank


def test_rtc_mask_worked_values():
    from dsdyn.models.planner import rtc_weights

    assert rtc_weights(8, 2, 3).tolist() == pytest.approx([1, 1, 0.488, 0.189, 0.041, 0, 0, 0], abs=1e-3)
    assert rtc_weights(10, 0, 5)[5:].sum() == 0 and rtc_weights(10, 0, 5)[0] < 1


def test_rtc_guidance_pulls_the_frozen_prefix_to_the_previous_chunk():
    from dsdyn.models.planner import Guidance, rtc_weights

    torch.manual_seed(0)
    model = FlowPlanner(replace(SMALL, horizon=8)).eval()
    rgb, motion, state, text, mask = _inputs(model.cfg, b=4)
    with torch.no_grad():
        prefix, pad = model.encode_prefix(model.encode_images(rgb, motion), state, text, mask)
    previous = torch.randn(4, 8, 8)
    noise = torch.randn(4, 8, 8)
    free = model.sample(prefix, pad, noise)
    guided = model.sample(prefix, pad, noise, guide=Guidance(previous, rtc_weights(8, 2, 3)))
    gap = lambda chunk, idx: (chunk[:, idx] - previous[:, idx]).abs().mean()  # noqa: E731
    assert gap(guided, slice(0, 2)) < 0.3 * gap(free, slice(0, 2))
    assert gap(guided, slice(5, 8)) > 0.5 * gap(free, slice(5, 8))  # unweighted tail stays free


def test_policy_rtc_freezes_the_prefix_and_follows_the_plan():
    torch.manual_seed(0)
    model = FlowPlanner(replace(SMALL, horizon=8))
    norm = Normalizer.fit(
        np.random.default_rng(0).normal(size=(50, 8)), np.random.default_rng(1).normal(size=(50, 8))
    )
    policy = PlannerPolicy(model, norm)
    obs = policy.blank_obs()
    plan = np.random.default_rng(2).normal(size=(6, 8)).astype(np.float32)
    free = policy.infer(obs)["actions"]
    policy.generator.manual_seed(0)
    guided = policy.infer(obs, previous=plan, delay=2, execute=3)["actions"]
    assert np.array_equal(guided[:2], plan[:2])
    assert np.abs(guided[2:4] - plan[2:4]).mean() < np.abs(free[2:4] - plan[2:4]).mean()


def test_the_cache_holds_the_columns_asked_for_and_adds_others_whole(
    debug_planner_cfg, tmp_path, monkeypatch
):
    """build_cache decodes only the columns asked for (a polar planner's cache has no raw flow), in
    worker processes that each write their own rows, the same bytes as one process; a later call that
    asks for another column adds it to the same folder, leaving no partial file behind."""
    from dsdyn.io import planner_data

    cfg = debug_planner_cfg
    monkeypatch.setattr(planner_data, "EPISODES_PER_WORKER", 1)  # the tiny dataset split among workers
    where = (cfg.data, cfg.model.cameras)
    settings = (False, cfg.model.flow_max_speed)
    folder = build_cache(*where, tmp_path / "two", *settings, columns=("polar", "objects"), workers=2)
    assert not (folder / "flow.npy").exists() and PlannerData.open(folder).flow is None
    serial = build_cache(*where, tmp_path / "one", *settings, columns=("flow", "polar", "objects"))
    for column in ("rgb", "polar", "state", "action", "episode", "step", "objects"):
        assert np.array_equal(np.load(folder / f"{column}.npy"), np.load(serial / f"{column}.npy")), column
    assert build_cache(*where, tmp_path / "two", *settings, columns=("flow",), workers=2) == folder
    assert np.array_equal(np.load(folder / "flow.npy"), np.load(serial / "flow.npy"))
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in serial.iterdir())
    assert json.loads((folder / "meta.json").read_text())["episodes"] == PlannerData.open(serial).episodes
    with pytest.raises(ValueError, match="unknown cache columns"):
        build_cache(*where, tmp_path / "two", *settings, columns=("depth",))


def test_a_cache_without_motion_columns_built_first_holds_the_same_images(debug_planner_cfg, tmp_path):
    """The no-flow planner's cache (no motion column) built from nothing reads the episodes' images for
    its rgb column: the same rows as a cache built with the flow, from which it later adds a column."""
    cfg = debug_planner_cfg
    where, settings = (cfg.data, cfg.model.cameras), (False, cfg.model.flow_max_speed)
    still = build_cache(*where, tmp_path / "still", *settings, columns=("objects",))
    moving = build_cache(*where, tmp_path / "moving", *settings, columns=("polar", "objects"))
    for column in ("rgb", "state", "objects"):
        assert np.array_equal(np.load(still / f"{column}.npy"), np.load(moving / f"{column}.npy")), column
    assert np.load(still / "rgb.npy").any()
    assert build_cache(*where, tmp_path / "still", *settings, columns=("polar",)) == still
    assert np.array_equal(np.load(still / "polar.npy"), np.load(moving / "polar.npy"))
