"""The estimate head: images -> object-state estimate -> the state planner, trained in two phases."""

import copy
import json
import logging
import shutil
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from dsdyn.configs.train_planner import planner_config
from dsdyn.errors import DsdynError
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.estimates import ESTIMATES
from dsdyn.models.planner import PROPRIO_DIM, EstimatingPlanner, build_planner
from dsdyn.models.policy import PlannerPolicy
from dsdyn.stages import train_planner
from dsdyn.stages.evaluate import demo_seeds
from dsdyn.stages.planner_perception import PerceptionPhase
from dsdyn.stages.train_planner import Trainer


@pytest.fixture(scope="module")
def est_cfg(debug_planner_cfg):
    c = debug_planner_cfg
    return planner_config("debug", head="estimate", data=c.data, cache_dir=c.cache_dir, out=c.out)


def _state(out):
    model, _ = load_planner(out)
    assert isinstance(model, EstimatingPlanner)
    return model.state_dict()


def _brief_run(est_cfg, out, **options):
    """The debug estimate planner with `options`, trained for five steps on the module's data, loaded."""
    cfg = planner_config(
        "debug",
        head="estimate",
        data=est_cfg.data,
        cache_dir=est_cfg.cache_dir,
        out=out,
        steps=5,
        eval_every=100,
        **options,
    )
    return load_planner(train_planner.run(cfg))[0]


def _split(state):
    seen = {k: v for k, v in state.items() if not k.startswith("planner.")}
    return seen, {k: v for k, v in state.items() if k.startswith("planner.")}


def test_perception_trains_first_then_freezes_while_the_planner_trains(est_cfg, tmp_path):
    cfg = replace(est_cfg, perception_steps=10, eval_every=5, save_every=100)
    short = train_planner.run(replace(cfg, steps=5, out=tmp_path / "short"))
    start = time.perf_counter()
    long = train_planner.run(replace(cfg, steps=15, out=tmp_path / "long"))
    wall = time.perf_counter() - start
    (seen_a, plan_a), (seen_b, plan_b) = _split(_state(short)), _split(_state(long))
    assert all(torch.equal(seen_a[k], seen_b[k]) for k in seen_a)  # frozen after step 10
    assert not all(torch.equal(plan_a[k], plan_b[k]) for k in plan_a)  # the planner kept training
    torch.manual_seed(cfg.seed)  # the trainer's initial weights
    init, plan_init = _split(build_planner(load_planner(short)[0].cfg).state_dict())
    assert not torch.equal(init["estimator.0.weight"], seen_a["estimator.0.weight"])  # perception trained
    assert not torch.equal(plan_init["planner.chunk_in.weight"], plan_a["planner.chunk_in.weight"])

    rows = [json.loads(line) for line in (long / "metrics.jsonl").read_text().splitlines()]
    perceiving = [r for r in rows if r["step"] <= 10 and "val_target_pos_err_cm" in r]
    assert perceiving and all("val_loss" not in r for r in perceiving)
    final = json.loads((long / "manifest.json").read_text())["final"]
    # The final metrics hold the planner's validation and the perception report of the freeze.
    wanted = {"val_joint_mae_rad", "val_joint_mae_previous_rad", "perception_val_target_pos_err_cm"}
    assert wanted <= set(final)
    # Where the time went: each phase apart, inside the run's own wall time.
    manifest = json.loads((long / "manifest.json").read_text())
    seconds = manifest["seconds"]
    assert seconds["from_step"] == 0
    parts = {"perception", "estimate_pass", "planning", "validation", "checkpoints"}
    assert parts <= set(seconds) and all(seconds[p] > 0 for p in parts)
    assert sum(seconds[p] for p in parts) <= wall


def test_the_estimate_pass_reads_the_same_at_any_batch_size(est_cfg):
    """The pass that ends perception runs at the perception's batch size: the estimates of every frame
    must not depend on it (the last, short batch included)."""
    cfg = replace(est_cfg, val_fraction=0)
    data = train_planner._open_data(cfg, 0, 1)
    rows = np.arange(min(40, len(data.state)))
    small = Trainer(replace(cfg, perception_batch=7), data, 0, 1).estimate_rows(rows)
    whole = Trainer(replace(cfg, perception_batch=64), data, 0, 1).estimate_rows(rows)
    assert small.shape == (len(rows), cfg.model.object_dim - PROPRIO_DIM)
    np.testing.assert_allclose(small, whole, atol=1e-5)


def test_under_torchrun_each_process_reads_its_share_of_the_estimate_pass(est_cfg, monkeypatch):
    """With two processes, each reads a contiguous half of the frames (an odd count: shares of 21 and
    20) and the gathered estimates are every frame's, in order, as one process reads them."""
    from dsdyn.stages import planner_perception

    cfg = replace(est_cfg, val_fraction=0, perception_batch=8)
    data = train_planner._open_data(cfg, 0, 1)
    rows = np.arange(min(41, len(data.state)))
    trainer = Trainer(cfg, data, 0, 1)
    alone = trainer.estimate_rows(rows)
    read = []
    estimate_rows = trainer.estimate_rows
    trainer.estimate_rows = lambda share: read.append(share) or estimate_rows(share)

    def all_gather(parts, mine):  # rank 0's share is `mine`; rank 1 would have read the other
        other = torch.from_numpy(estimate_rows(np.array_split(rows, 2)[1]))
        parts[0].copy_(mine)
        parts[1][: len(other)] = other

    monkeypatch.setattr(planner_perception.dist, "all_gather", all_gather)
    trainer.rank, trainer.world = 0, 2
    shared = trainer.estimate_rows_shared(rows)
    assert [len(r) for r in read] == [21] and read[0][0] == 0  # this process read its half alone
    np.testing.assert_allclose(shared, alone, atol=1e-5)


def test_perception_fits_the_object_state_of_its_frames(est_cfg, tmp_path):
    """150 perception steps on the tiny data's own frames: the estimates' squared error falls well
    below that of always guessing the mean object state."""
    cfg = replace(
        est_cfg,
        perception_steps=150,
        perception_batch=16,
        steps=1,
        lr=2e-3,
        val_fraction=0,
        image_shift=0,
        eval_every=1000,
        out=tmp_path / "p",
    )
    out = train_planner.run(cfg)
    final = json.loads((out / "manifest.json").read_text())["final"]
    model, norm = load_planner(out)
    trainer = Trainer(cfg, train_planner._open_data(cfg, 0, 1), 0, 1)
    true = norm.objects(torch.from_numpy(np.asarray(trainer.data.objects))).numpy()[:, PROPRIO_DIM:]
    mean_guess = float(((true - true.mean(0)) ** 2).mean())
    assert final["perception_train_estimate_mse"] < 0.5 * mean_guess
    assert (
        final["perception_train_target_pos_err_cm"] < 0.7 * final["perception_train_target_pos_err_mean_cm"]
    )


def test_a_kill_in_the_planning_phase_resumes_to_the_same_weights(est_cfg, tmp_path, monkeypatch):
    cfg = replace(est_cfg, perception_steps=6, steps=8, save_every=4, eval_every=7)
    whole = train_planner.run(replace(cfg, out=tmp_path / "whole"))
    real = Trainer.update_step

    def killed(self, step):
        if step == 10:
            raise KeyboardInterrupt
        return real(self, step)

    monkeypatch.setattr(Trainer, "update_step", killed)
    with pytest.raises(KeyboardInterrupt):
        train_planner.run(replace(cfg, out=tmp_path / "killed"))
    monkeypatch.setattr(Trainer, "update_step", real)
    train_planner.run(replace(cfg, out=tmp_path / "killed", resume=True))  # from step 8: estimates redone
    a, b = _state(whole), _state(tmp_path / "killed")
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the estimate pass kept for the refiner: the same after the kill, and a finished run without the
    # file (trained before it was kept) gets it back from --resume, its weights untouched
    saved = tmp_path / "killed" / ESTIMATES
    first = dict(np.load(whole / ESTIMATES))
    assert first["normalised"].shape[0] == first["lengths"].sum() and len(first["sources"][0]) == 64
    assert all(np.array_equal(first[k], v) for k, v in np.load(saved).items())
    saved.unlink()
    train_planner.run(replace(cfg, out=tmp_path / "killed", resume=True))
    assert all(np.array_equal(first[k], v) for k, v in np.load(saved).items())
    assert all(torch.equal(a[k], v) for k, v in _state(tmp_path / "killed").items())


def test_the_planner_trains_on_its_estimates_with_the_noise_asked_for(est_cfg):
    def planned_objects(scale):
        cfg = replace(est_cfg, estimate_noise=scale)
        trainer = Trainer(cfg, train_planner._open_data(cfg, 0, 1), 0, 1)
        trainer.freeze_perception()
        rows = np.sort(trainer.train_rows[:16])
        gen = torch.Generator().manual_seed(0)
        objects = trainer.batch(rows, np.zeros(len(rows), int), augment=gen, images=False).objects
        return objects[:, PROPRIO_DIM:].numpy(), trainer.estimates[rows], trainer.estimate_noise

    clean, est, gap = planned_objects(0.0)
    np.testing.assert_array_equal(clean, est)  # the estimates as they are
    noisy, _, _ = planned_objects(2.0)
    spread = (noisy - est).std(0)
    assert gap.max() > 0 and np.allclose(spread[gap > 0] / gap[gap > 0], 2.0, rtol=0.6)
    with pytest.raises(DsdynError, match="estimate_noise must"):
        planner_config("debug", head="estimate", estimate_noise=-1.0)


def test_the_policy_estimates_from_images_and_needs_the_measured_robot_state(est_cfg, tmp_path):
    out = train_planner.run(replace(est_cfg, perception_steps=2, steps=2, eval_every=2, out=tmp_path / "p"))
    policy = PlannerPolicy(*load_planner(out))
    obs = policy.blank_obs()
    chunk = policy.infer(obs)["actions"]
    assert chunk.shape == (8, 8) and np.all(np.isfinite(chunk))
    # The estimate reads the images: another front image gives another chunk (same noise).
    policy.generator.manual_seed(0)
    a = policy.infer(obs)["actions"]
    policy.generator.manual_seed(0)
    b = policy.infer({**obs, "front": np.full_like(obs["front"], 200)})["actions"]
    assert not np.allclose(a, b)
    del obs["ee_pos"]
    with pytest.raises(ValueError, match="measured robot state.*ee_pos"):
        policy.check_obs(obs)


def test_the_estimate_head_refuses_what_it_cannot_be(est_cfg):
    with pytest.raises(DsdynError, match="no --inputs state, no encoder"):
        planner_config("debug", head="estimate", encoder="pool")
    with pytest.raises(DsdynError, match="no --inputs state"):
        planner_config("debug", head="estimate", inputs="state")
    with pytest.raises(DsdynError, match="unknown planner head .mlp.*estimate, transformer"):
        planner_config("debug", head="mlp")
    with pytest.raises(DsdynError, match="--perception-steps"):
        planner_config("debug", head="estimate", perception_steps=0)
    with pytest.raises(DsdynError, match="--position-weight must be positive"):
        planner_config("debug", head="estimate", position_weight=0.0)


def test_init_continues_from_a_checkpoint_and_refuses_another_model(est_cfg, tmp_path):
    """--init: a run starts from another run's weights (one small step away from them, where a fresh
    run starts far off), records that checkpoint in its manifest, and refuses a different model."""
    cfg = replace(est_cfg, perception_steps=10, steps=10, eval_every=100, lr=3e-3)
    first = train_planner.run(replace(cfg, out=tmp_path / "first"))
    cfg = replace(cfg, perception_steps=1, steps=1, lr=1e-5)
    more = train_planner.run(replace(cfg, out=tmp_path / "more", init=first))
    fresh = train_planner.run(replace(cfg, out=tmp_path / "fresh"))
    a, b, c = _state(first), _state(more), _state(fresh)

    def gap(x, y):
        return sum(float((x[k] - y[k]).norm()) for k in x)

    assert gap(a, b) < 0.1 * gap(a, c)
    inputs = json.loads((more / "manifest.json").read_text())["inputs"]
    assert inputs[-1]["path"] == str((first / "model").resolve()) and "model.safetensors_sha256" in inputs[-1]
    assert demo_seeds(more) == demo_seeds(first) and demo_seeds(first)  # eval keeps off their seeds
    other = replace(cfg, model=replace(cfg.model, keypoints=cfg.model.keypoints * 2))
    with pytest.raises(DsdynError, match="another model .keypoints differ"):
        train_planner.run(replace(other, out=tmp_path / "other", init=first))
    assert not (tmp_path / "other").exists()


def test_perception_loss_clips_outlying_targets(est_cfg):
    """An object flung far from anything the demonstrations showed (DAgger: a policy's own states)
    counts as OUTLIER_STD standard deviations off, not its hundreds: the loss is the same whether it
    is 10 or 500 std away, and it still grows with the estimate's error below that."""
    from dsdyn.models.planner import OUTLIER_STD
    from dsdyn.stages.train_planner import _open_data

    trainer = Trainer(est_cfg, _open_data(est_cfg, 0, 1), 0, 1)
    b = trainer.batch(np.arange(4), np.zeros(4, np.int64))
    model = trainer.model

    def loss_with(value: float) -> float:
        objects = b.objects.clone()
        objects[0, PROPRIO_DIM] = value
        with torch.no_grad():
            return float(model.perception_loss(replace(b, objects=objects), position_weight=3.0))

    assert loss_with(OUTLIER_STD) == pytest.approx(loss_with(500.0))
    assert loss_with(OUTLIER_STD / 2) < loss_with(OUTLIER_STD)


@pytest.mark.parametrize("geometry", ["none", "prior"])
def test_with_motion_velocity_the_motion_stream_moves_only_the_velocities(est_cfg, geometry):
    """--motion-velocity: another flow image changes the bodies' estimated velocities and nothing
    else, and the velocities train the motion encoders but not E_rgb; without it the flow moves the
    positions too."""
    torch.manual_seed(0)
    base = planner_config("debug", head="estimate", geometry=geometry).model
    mv = build_planner(replace(base, motion_velocity=True))
    rgb = torch.rand(2, len(base.cameras), 3, base.image_size, base.image_size)
    motion = torch.rand(2, len(base.cameras), base.motion_channels, base.image_size, base.image_size)
    proprio = torch.randn(2, PROPRIO_DIM)
    bodies = (base.object_dim - PROPRIO_DIM) // 10

    def estimate(model, flow):
        return model.estimate(model.encode_images(rgb, flow), proprio)[:, PROPRIO_DIM:]

    moved = (estimate(mv, motion) - estimate(mv, 1 - motion)).abs() > 0
    velocity = torch.zeros_like(moved[0])
    velocity[: 10 * bodies].view(bodies, 10)[:, 7:] = True
    assert moved[:, velocity].all() and not moved[:, ~velocity].any()
    plain = build_planner(base)
    positions = ~velocity
    assert ((estimate(plain, motion) - estimate(plain, 1 - motion)).abs() > 0)[:, positions].any()

    estimate(mv, motion)[:, velocity].sum().backward()
    assert all(p.grad is None or not p.grad.any() for p in mv.rgb_encoders.parameters())
    assert any(p.grad is not None and p.grad.any() for p in mv.motion_encoders.parameters())
    with pytest.raises(DsdynError, match="--motion-velocity"):
        planner_config("debug", "no-flow", head="estimate", motion_velocity=True)


def test_perception_from_plans_on_another_runs_frozen_perception(est_cfg, tmp_path):
    """--perception-from: a run with another time shift takes a finished run's perception as it is,
    trains only its own planner (no perception steps), records the checkpoint, and refuses one that
    perceives differently before writing anything."""
    cfg = replace(est_cfg, perception_steps=10, steps=5, eval_every=5)
    first = train_planner.run(replace(cfg, out=tmp_path / "first"))
    other = planner_config(
        "debug", "no-future", head="estimate", data=cfg.data, cache_dir=cfg.cache_dir, steps=5, eval_every=5
    )
    second = train_planner.run(replace(other, out=tmp_path / "second", perception_from=first))
    (seen_a, plan_a), (seen_b, plan_b) = _split(_state(first)), _split(_state(second))
    assert seen_a.keys() == seen_b.keys() and all(torch.equal(seen_a[k], seen_b[k]) for k in seen_a)
    assert not all(torch.equal(plan_a[k], plan_b[k]) for k in plan_a)
    assert load_planner(second)[0].cfg.max_shift == 0
    rows = [json.loads(line) for line in (second / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 5 and all("val_target_pos_err_cm" not in r for r in rows)
    manifest = json.loads((second / "manifest.json").read_text())
    assert "perception_val_target_pos_err_cm" in manifest["final"]
    assert manifest["inputs"][-1]["kind"] == "perception"
    assert demo_seeds(second) == demo_seeds(first) and demo_seeds(first)  # eval keeps off their seeds

    wider = replace(other, model=replace(other.model, keypoints=other.model.keypoints * 2))
    no_flow = planner_config("debug", "no-flow", head="estimate", data=cfg.data, cache_dir=cfg.cache_dir)
    for bad, match in (
        (wider, "perceives differently .keypoints differ"),
        (no_flow, "the motion stream"),
        (replace(other, init=first), "--perception-from and --init"),
    ):
        with pytest.raises(DsdynError, match=match):
            train_planner.run(replace(bad, out=tmp_path / "bad", perception_from=first))
        assert not (tmp_path / "bad").exists()


def test_a_run_on_anothers_perception_reads_its_estimate_pass_and_trains_the_same_weights(
    est_cfg, tmp_path, monkeypatch, caplog
):
    """--perception-from takes the estimate pass kept beside that checkpoint instead of running its own:
    the same weights as a run whose pass ran (on a copy without the file); the refiner's units unchanged."""
    from dsdyn.io.estimates import load_estimates

    cfg = replace(est_cfg, perception_steps=10, steps=5, eval_every=5)
    first = train_planner.run(replace(cfg, out=tmp_path / "first"))
    bare = tmp_path / "bare"  # first's checkpoint without its estimates: the pass runs
    shutil.copytree(first, bare)
    (bare / ESTIMATES).unlink()
    other = planner_config(
        "debug", "no-future", head="estimate", data=cfg.data, cache_dir=cfg.cache_dir, steps=5, eval_every=5
    )
    passed = train_planner.run(replace(other, out=tmp_path / "passed", perception_from=bare))
    with monkeypatch.context() as m:
        m.setattr(PerceptionPhase, "estimate_rows", lambda *a: pytest.fail("the estimate pass ran"))
        read = train_planner.run(replace(other, out=tmp_path / "read", perception_from=first))
    a, b = _state(passed), _state(read)
    assert all(torch.equal(a[k], b[k]) for k in a)
    kept = {k: dict(np.load(run / ESTIMATES)) for k, run in (("first", first), ("read", read))}
    assert all(np.array_equal(kept["first"][k], v) for k, v in kept["read"].items())
    model = load_planner(first)[0]
    units = load_estimates(first, model)
    assert np.array_equal(units.values, units.normalised * units.std + units.mean)
    assert np.abs(units.values - units.normalised).max() > 0.01  # in the refiner's units, not the model's
    # a kept pass over other frames is not taken: the run makes its own
    with np.load(first / ESTIMATES) as f:
        shifted = dict(f) | {"starts": f["starts"] + 1}
    np.savez(first / ESTIMATES, **shifted)
    with monkeypatch.context() as m:
        m.setattr(PerceptionPhase, "estimate_rows", lambda *a: pytest.fail("the estimate pass ran"))
        with pytest.raises(pytest.fail.Exception, match="the estimate pass ran"):
            train_planner.run(replace(other, out=tmp_path / "other_frames", perception_from=first))
    # a damaged one neither, and the log gives train-planner's way on, not the refiner's
    (first / ESTIMATES).write_bytes(b"not a zip")
    with monkeypatch.context() as m, caplog.at_level(logging.WARNING):
        m.setattr(PerceptionPhase, "estimate_rows", lambda *a: pytest.fail("the estimate pass ran"))
        with pytest.raises(pytest.fail.Exception, match="the estimate pass ran"):
            train_planner.run(replace(other, out=tmp_path / "damaged", perception_from=first))
    assert "unreadable planner estimates" in caplog.text and "this run makes its own" in caplog.text
    assert "--no-planner-estimates" not in caplog.text


def test_the_trainer_runs_the_encoders_channels_last_with_the_same_values(est_cfg):
    trainer = Trainer(est_cfg, train_planner._open_data(est_cfg, 0, 1), 0, 1)
    encoder = trainer.model.rgb_encoders[0]
    conv = encoder.trunk[0].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    reference = copy.deepcopy(encoder).to(memory_format=torch.contiguous_format)
    assert reference.trunk[0].weight.is_contiguous()
    x = torch.rand(4, 3, 32, 32, requires_grad=True)
    fast, slow = encoder(x), reference(x)
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-5)
    (grad_fast,) = torch.autograd.grad(fast.square().sum(), x)
    (grad_slow,) = torch.autograd.grad(slow.square().sum(), x)
    torch.testing.assert_close(grad_fast, grad_slow, rtol=1e-4, atol=1e-5)
    # a checkpoint saved from it loads into a model in the default layout with the same values
    loaded = build_planner(trainer.model.cfg)
    loaded.load_state_dict(trainer.model.state_dict())
    assert loaded.rgb_encoders[0].trunk[0].weight.is_contiguous()
    assert torch.equal(loaded.rgb_encoders[0].trunk[0].weight, conv)


def test_relu_encoders_train_in_place_and_load_back_as_relu(est_cfg, tmp_path):
    """--encoder-activation relu: the trunks' ReLUs work in place on the GroupNorm's output, with the
    values and gradients of out-of-place ones, and the checkpoint loads back with them."""
    assert any(isinstance(m, torch.nn.GELU) for m in build_planner(est_cfg.model).rgb_encoders[0].trunk)
    model = _brief_run(est_cfg, tmp_path / "relu", encoder_activation="relu")
    encoder = model.rgb_encoders[0]
    nonlinear = [m for m in encoder.trunk if not isinstance(m, (torch.nn.Conv2d, torch.nn.GroupNorm))]
    assert len(nonlinear) == 3 and all(isinstance(m, torch.nn.ReLU) and m.inplace for m in nonlinear)
    reference = copy.deepcopy(encoder)
    for m in reference.trunk:
        if isinstance(m, torch.nn.ReLU):
            m.inplace = False
    x = torch.rand(4, 3, 32, 32, requires_grad=True)
    fast, slow = encoder(x), reference(x)
    torch.testing.assert_close(fast, slow)
    grads = torch.autograd.grad(fast.square().sum(), [x, *encoder.parameters()])
    expected = torch.autograd.grad(slow.square().sum(), [x, *reference.parameters()])
    assert any(float(g.abs().sum()) > 0 for g in grads[1:])
    for g, e in zip(grads, expected, strict=True):
        torch.testing.assert_close(g, e)
    with pytest.raises(DsdynError, match="unknown encoder activation 'tanh'.*gelu, relu"):
        planner_config("debug", head="estimate", encoder_activation="tanh")
    with pytest.raises(DsdynError, match="--encoder-activation .* --head estimate"):
        planner_config("debug", head="transformer", encoder_activation="relu")


def test_keypoint_spread_joins_the_features_and_loads_back(est_cfg, tmp_path):
    """model.keypoint_spread: each encoder's features end with its keypoints' log attention spread, the
    rest the features without it; the estimator reads them, and the checkpoint loads back with them."""
    from dsdyn.models.planner.encoders import KeypointTokens, SpatialSoftmax, attention_spread

    torch.manual_seed(0)
    plain, spread = SpatialSoftmax(3, 8, 4), SpatialSoftmax(3, 8, 4, spread=True)
    spread.load_state_dict(plain.state_dict())
    x = torch.rand(2, 3, 32, 32)
    out = spread(x)
    assert out.shape == (2, spread.out_dim) and spread.out_dim == plain.out_dim + 4
    torch.testing.assert_close(out[:, : plain.out_dim], plain(x))
    logits = spread.attend(spread.trunk(KeypointTokens.with_coords(x)))
    torch.testing.assert_close(out[:, plain.out_dim :], attention_spread(logits, 32).clamp(min=0.5).log())

    # A keypoint on one cell (no spread) must not send a NaN back through the log: the first
    # version's sqrt had an infinite gradient there, and the clamp turned it into NaN.
    with torch.no_grad():
        spread.attend.weight.zero_()
        spread.attend.bias.zero_()
        spread.attend.weight[0, 0] = 1e4  # keypoint 0: all on the cell where channel 0 peaks
    grads = torch.autograd.grad(spread(x)[:, plain.out_dim :].sum(), list(spread.parameters()))
    assert all(torch.isfinite(g).all() for g in grads)

    model = _brief_run(est_cfg, tmp_path / "spread", keypoint_spread=True)
    assert model.cfg.keypoint_spread and all(e.spread for e in model.rgb_encoders)
    c, size = len(model.cfg.cameras), model.cfg.image_size
    motion = torch.rand(3, c, model.cfg.motion_channels, size, size)
    features = model.encode_images(torch.rand(3, c, 3, size, size), motion)
    k, per = model.cfg.keypoints, model.rgb_encoders[0].out_dim
    proprio = torch.zeros(3, PROPRIO_DIM)
    moved = features.clone()
    moved[:, per - k : per] += 1.0  # the front camera's spreads only
    assert not torch.allclose(model.estimate(features, proprio), model.estimate(moved, proprio))
    with pytest.raises(DsdynError, match="model.keypoint_spread .* --head estimate"):
        planner_config("debug", head="transformer", keypoint_spread=True)


def test_a_step_whose_loss_is_not_finite_stops_the_run_without_changing_a_weight(est_cfg):
    """A NaN in the loss or the gradient is a one-line error naming the step and the phase, before the
    optimiser moves: the weights stay those of the last finite step."""
    data = train_planner._open_data(est_cfg, 0, 1)
    trainer = Trainer(est_cfg, data, 0, 1)
    trainer.update_step(0)
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    finite_loss = trainer.loss
    trainer.loss = lambda *a: finite_loss(*a) * float("nan")
    with pytest.raises(DsdynError, match="perception loss or its gradient is not finite at step 1"):
        trainer.update_step(1)
    after = trainer.model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_keypoint_offsets_start_as_the_plain_keypoints_and_learn_to_move_them(est_cfg, tmp_path):
    """model.keypoint_offsets: at the start the keypoints are the plain attention's expectation (zero offsets)
    and the spread is the attention's own; a step on the keypoint positions moves them through the
    offsets; the run's checkpoint loads back with them."""
    from dsdyn.models.planner.encoders import SpatialSoftmax

    torch.manual_seed(0)
    plain, offsets = SpatialSoftmax(3, 8, 4), SpatialSoftmax(3, 8, 4, offsets=True)
    offsets.load_state_dict(plain.state_dict(), strict=False)
    x = torch.rand(2, 3, 32, 32)
    torch.testing.assert_close(offsets(x), plain(x))
    torch.testing.assert_close(offsets.features_and_spread(x)[1], plain.features_and_spread(x)[1])
    (offsets(x)[:, :8] - 0.5).square().sum().backward()  # pull every keypoint towards (0.5, 0.5)
    assert offsets.offset.weight.grad.abs().sum() > 0
    with torch.no_grad():
        offsets.offset.bias[:4] = 0.25  # every cell points a quarter of the image to its right
    moved = offsets(x)
    torch.testing.assert_close(moved[:, :4], plain(x)[:, :4] + 0.25)
    torch.testing.assert_close(moved[:, 4:], plain(x)[:, 4:])

    model = _brief_run(est_cfg, tmp_path / "offsets", keypoint_offsets=True)
    assert model.cfg.keypoint_offsets and all(e.offset is not None for e in model.rgb_encoders)
    assert any(e.offset.weight.abs().sum() > 0 for e in model.rgb_encoders)  # trained
    with pytest.raises(DsdynError, match="model.keypoint_offsets .* --head estimate"):
        planner_config("debug", head="transformer", keypoint_offsets=True)
