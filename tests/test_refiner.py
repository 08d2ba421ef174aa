"""The Res-Refiner: networks, RLPD pieces, the replay buffer, train-refiner and eval with a refiner."""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from dsdyn.configs.evaluate import EvalConfig
from dsdyn.configs.train_refiner import REFINER_PRESETS, default_inputs, refiner_config
from dsdyn.dynbench import spec as S
from dsdyn.errors import DsdynError
from dsdyn.io.checkpoints import CheckpointError, load_refiner
from dsdyn.io.replay import ReplayBuffer, sample_mixed
from dsdyn.models.refiner import Refiner, SpatialEmbedding
from dsdyn.models.refiner_config import RLPDConfig
from dsdyn.models.rlpd import Batch, Learner, random_shift, sft_loss
from dsdyn.runtime.agent import residual_shares
from dsdyn.stages import evaluate, train_refiner

DEBUG = REFINER_PRESETS["debug"].model


def _inputs(b: int, cfg=DEBUG, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    s = cfg.image_size
    images = torch.randint(0, 256, (b, len(cfg.cameras), s, s, 3), generator=g, dtype=torch.uint8)
    return images, torch.randn(b, cfg.state_dim, generator=g), torch.randn(b, cfg.action_dim, generator=g)


def test_shapes_of_encoder_actor_and_critics():
    cfg = replace(DEBUG, num_qs=3)
    model = Refiner(cfg)
    images, state, planned = _inputs(5, cfg)
    feats = model.encoder(images, state)
    assert feats.shape == (5, 2 * cfg.feature_dim + cfg.proprio_dim) == (5, model.encoder.out_dim)
    u, log_prob = model.actor.sample(feats, planned)
    assert u.shape == (5, 8) and log_prob.shape == (5,) and torch.all(u.abs() < 1)
    assert model.critic(feats, planned, u).shape == (3, 5)
    assert model.act(images, state, planned)[0].shape == (5, 8)


def test_cameras_have_separate_encoders():
    """The grouped network must not mix cameras: changing the wrist image leaves front features alone."""
    model = Refiner(DEBUG)
    images, state, _ = _inputs(2)
    other = images.clone()
    other[:, 1] = 255 - other[:, 1]
    f, g = model.encoder(images, state), model.encoder(other, state)
    n = DEBUG.feature_dim
    assert torch.allclose(f[:, :n], g[:, :n]) and not torch.allclose(f[:, n : 2 * n], g[:, n : 2 * n])


def test_spatial_embedding_matches_a_hand_computed_case():
    emb = SpatialEmbedding(cams=1, height=2, width=2, channels=1, blocks=2)
    with torch.no_grad():
        emb.kernel.copy_(torch.tensor([[[[1.0, 0.0]], [[2.0, 1.0]]], [[[0.0, -1.0]], [[3.0, 0.5]]]])[None])
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0]]).view(1, 1, 1, 2, 2)
    # block 0: 1*1 + 2*2 + 3*0 + 4*3 = 17; block 1: 1*0 + 2*1 + 3*(-1) + 4*0.5 = 1
    assert emb(x).tolist() == [[[17.0, 1.0]]]


def test_residual_stays_within_its_bound_for_any_input():
    model = Refiner(DEBUG)
    with torch.no_grad():  # push the actor to saturation
        model.actor.mean.weight.mul_(1e4)
    images, state, planned = _inputs(64)
    residual, _ = model.act(images, state * 100, planned * 100)
    bound = DEBUG.bound
    assert torch.all(residual.abs() <= bound + 1e-7)
    assert (residual.abs() > 0.9 * bound).any()  # it did saturate: the bound, not luck, held it
    assert torch.allclose(bound[:7], 0.1 * 2 * torch.tensor(DEBUG.action_high[:7]))
    assert bound[7] == pytest.approx(0.1)


def test_a_new_refiner_starts_near_a_zero_residual():
    model = Refiner(REFINER_PRESETS["cpu"].model)
    images, state, planned = _inputs(32, REFINER_PRESETS["cpu"].model)
    residual, _ = model.act(images, state, planned)
    assert torch.all(residual.abs() < 0.1 * model.cfg.bound)


def test_scratch_mode_covers_the_whole_action_range():
    model = Refiner(replace(DEBUG, mode="scratch"))
    low, high = torch.tensor(DEBUG.action_low), torch.tensor(DEBUG.action_high)
    assert torch.allclose(model.to_action(-torch.ones(8)), low) and torch.allclose(
        model.to_action(torch.ones(8)), high
    )
    assert torch.allclose(
        model.from_action(model.to_action(torch.full((8,), 0.3))), torch.full((8,), 0.3), atol=1e-6
    )


def _batch(b: int, seed: int = 0, u=None, reward=None, discount=None) -> Batch:
    images, state, planned = _inputs(b, seed=seed)
    g = torch.Generator().manual_seed(seed + 1)
    return Batch(
        images=images,
        state=state,
        planned=planned,
        u=torch.rand(b, 8, generator=g) * 2 - 1 if u is None else u,
        reward=torch.zeros(b) if reward is None else reward,
        discount=torch.ones(b) if discount is None else discount,
        next_images=images,
        next_state=state,
        next_planned=planned,
    )


def test_critic_target_takes_the_min_over_the_chosen_subset(monkeypatch):
    model = Refiner(replace(DEBUG, num_qs=4))
    learner = Learner(
        model, RLPDConfig(num_min_qs=2, backup_entropy=False, discount=0.5), torch.device("cpu")
    )
    values = torch.tensor([4.0, 1.0, 3.0, 2.0])
    monkeypatch.setattr(learner.target.critic, "forward", lambda f, p, u: values[:, None].expand(4, len(f)))
    b = _batch(3, reward=torch.tensor([1.0, 0.0, 1.0]), discount=torch.tensor([0.5, 0.5, 0.0]))
    gen = torch.Generator().manual_seed(5)
    y = learner.critic_target(b, gen)
    # Replay the same draws: the actor's sample, then the subset permutation.
    replay = torch.Generator().manual_seed(5)
    model.actor.sample(model.encoder(b.next_images, b.next_state), b.next_planned, replay)
    subset = torch.randperm(4, generator=replay)[:2]
    expected_min = values[subset].min()
    assert torch.allclose(
        y, torch.tensor([1.0, 0.0, 1.0]) + 0.5 * torch.tensor([1.0, 1.0, 0.0]) * expected_min
    )
    assert expected_min != values.min() or set(subset.tolist()) >= {1}  # a subset, not always the global min


def test_rlpd_sampling_is_half_offline_half_online():
    def buffer(value: float, rows: int) -> ReplayBuffer:
        buf = ReplayBuffer(rows + 1, (2, 4, 4, 3), 16, 8)
        buf.start(np.zeros((2, 4, 4, 3), np.uint8), np.full(16, value, np.float32), np.zeros(8, np.float32))
        for _ in range(rows):
            buf.step(
                np.zeros(8), 0.0, False, np.zeros((2, 4, 4, 3), np.uint8), np.full(16, value), np.zeros(8)
            )
        return buf

    offline, online = buffer(0.0, 10), buffer(1.0, 10)
    rng = np.random.default_rng(0)
    batch = sample_mixed(offline, online, rng, 256, 0.5)
    assert (batch["state"][:, 0] == 0).sum() == 128 and (batch["state"][:, 0] == 1).sum() == 128
    empty = ReplayBuffer(4, (2, 4, 4, 3), 16, 8)
    assert (sample_mixed(offline, empty, rng, 32, 0.5)["state"] == 0).all()  # no online data yet
    # next_* come from the following row; the last row of an episode starts no transition
    assert len(offline) == 10 and not offline.valid[10]


def test_replay_buffer_saves_and_loads(tmp_path):
    buf = ReplayBuffer(8, (1, 2, 2, 3), 16, 8)
    buf.start(np.full((1, 2, 2, 3), 7, np.uint8), np.ones(16), np.ones(8))
    buf.step(np.full(8, 0.5), 1.0, True, np.full((1, 2, 2, 3), 9, np.uint8), np.zeros(16), np.zeros(8))
    buf.save(tmp_path / "b.npz")
    other = ReplayBuffer(8, (1, 2, 2, 3), 16, 8)
    other.load(tmp_path / "b.npz")
    sample = other.sample(np.random.default_rng(0), 3)
    assert len(other) == 1 and (sample["next_images"] == 9).all() and (sample["reward"] == 1).all()
    (tmp_path / "bad.npz").write_bytes(b"not a buffer")
    with pytest.raises(DsdynError, match="unreadable replay buffer"):
        other.load(tmp_path / "bad.npz")


def test_drq_shift_keeps_shapes_and_is_deterministic_per_seed():
    images = (
        torch.arange(2 * 2 * 8 * 8 * 3, dtype=torch.int64).remainder(251).to(torch.uint8).view(2, 2, 8, 8, 3)
    )
    a = random_shift(images, 4, torch.Generator().manual_seed(0))
    b = random_shift(images, 4, torch.Generator().manual_seed(0))
    c = random_shift(images, 4, torch.Generator().manual_seed(1))
    assert a.shape == images.shape and a.dtype == torch.uint8
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(random_shift(images, 0, torch.Generator()), images)
    # Each output image is its source read at clamped indices (r + dy, c + dx), |dy|, |dx| <= 4.
    grid = torch.arange(8)
    for out, src in zip(a.view(4, 8, 8, 3), images.view(4, 8, 8, 3)):
        assert any(
            torch.equal(out, src[(grid + dy).clamp(0, 7)][:, (grid + dx).clamp(0, 7)])
            for dy in range(-4, 5)
            for dx in range(-4, 5)
        )


def test_sft_learns_residual_labels_on_a_tiny_set():
    torch.manual_seed(0)
    model = Refiner(DEBUG)
    b = _batch(16)
    b.u = torch.tanh(b.planned * 0.8)  # labels that depend on the input
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(sft_loss(model, b).detach())
    for _ in range(150):
        loss = sft_loss(model, b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(sft_loss(model, b).detach()) < 0.1 * first


def test_rlpd_finds_the_best_action_of_a_known_bandit():
    """One-step episodes with reward -|u - u*|^2: the critic learns it, the actor moves to u*."""
    torch.manual_seed(0)
    model = Refiner(replace(DEBUG, hidden=64))
    learner = Learner(model, RLPDConfig(lr=3e-3, init_temperature=0.01), torch.device("cpu"))
    best = torch.tensor([0.6, -0.4, 0.2, 0.0, 0.5, -0.6, 0.3, 0.4])
    gen = torch.Generator().manual_seed(0)
    images, state, planned = _inputs(1)

    def start_error() -> float:
        u = model.actor.mode(model.encoder(images, state), planned)
        return float((u - best).abs().max().detach())

    before = start_error()
    for _step in range(300):
        u = torch.rand(64, 8, generator=gen) * 2 - 1
        b = _batch(64, seed=0, u=u, reward=-((u - best) ** 2).sum(1), discount=torch.zeros(64))
        b.images, b.state, b.planned = (x[:1].expand(64, *x.shape[1:]) for x in (images, state, planned))
        learner.update([b], gen)
    assert before > 0.5 and start_error() < 0.25


def test_td3_finds_the_best_action_of_a_known_bandit():
    """The deterministic actor (TD3) on the same bandit: mu(s) moves to u* with no entropy term."""
    torch.manual_seed(0)
    model = Refiner(replace(DEBUG, hidden=64))
    learner = Learner(model, RLPDConfig(lr=3e-3, algorithm="td3"), torch.device("cpu"))
    best = torch.tensor([0.6, -0.4, 0.2, 0.0, 0.5, -0.6, 0.3, 0.4])
    gen = torch.Generator().manual_seed(0)
    images, state, planned = _inputs(1)
    for _step in range(300):
        u = torch.rand(64, 8, generator=gen) * 2 - 1
        b = _batch(64, seed=0, u=u, reward=-((u - best) ** 2).sum(1), discount=torch.zeros(64))
        b.images, b.state, b.planned = (x[:1].expand(64, *x.shape[1:]) for x in (images, state, planned))
        info = learner.update([b], gen)
    assert "alpha" not in info  # no temperature in td3
    mu = model.actor.mode(model.encoder(images, state), planned)
    assert float((mu - best).abs().max().detach()) < 0.25


def test_the_actor_waits_for_actor_starts_then_steps_every_policy_frequency():
    torch.manual_seed(0)
    model = Refiner(DEBUG)
    learner = Learner(model, RLPDConfig(actor_starts=3, policy_frequency=2), torch.device("cpu"))
    gen = torch.Generator().manual_seed(0)
    stepped = []
    for _ in range(8):
        before = [p.detach().clone() for p in model.actor.parameters()]
        info = learner.update([_batch(8, reward=torch.ones(8))], gen)
        moved = any(not torch.equal(a, p) for a, p in zip(before, model.actor.parameters()))
        assert moved == ("actor_loss" in info)
        stepped.append(moved)
    assert stepped == [False, False, False, True, False, True, False, True]  # updates 4, 6, 8


def test_td3_exploration_noise_is_held_for_its_steps_then_drawn_anew():
    from dsdyn.models.policy import RefinerPolicy

    torch.manual_seed(0)
    model = Refiner(refiner_config("debug", "rl", "state").model)
    obs = {"qpos": np.zeros(7), "qtarget": np.zeros(7), "gripper": np.ones(1), "gripper_cmd": np.ones(1)}
    obs.update(ee_pos=np.zeros(3), privileged=np.zeros(10), context=np.zeros(0))
    planned = np.zeros(8, np.float32)
    mode = RefinerPolicy(model)(obs, planned)
    policy = RefinerPolicy(model, generator=torch.Generator().manual_seed(3), noise=0.3, hold=4)
    rows = np.stack([policy(obs, planned) for _ in range(8)])
    assert np.allclose(rows[:4], rows[0]) and np.allclose(rows[4:], rows[4])  # held for 4 steps
    assert not np.allclose(rows[0], rows[4]) and not np.allclose(rows[0], mode)  # then drawn anew
    bound = model.cfg.bound.numpy()
    assert np.all(np.abs(rows) <= bound + 1e-6)  # noise never leaves the residual's bound
    assert np.allclose(RefinerPolicy(model)(obs, planned), mode)  # no generator: the mode, every time


def test_a_successful_episode_labels_its_own_steps_and_nothing_else():
    buf = ReplayBuffer(12, (0, 1, 1, 3), 1, 8)
    img, zero = np.zeros((0, 1, 1, 3), np.uint8), np.zeros(8, np.float32)
    for first, length in ((0, 3), (4, 4)):  # rows 0..3 (3 steps), then rows 4..8 (4 steps)
        buf.start(img, np.zeros(1), zero)
        for t in range(length):
            buf.step(np.full(8, 0.1 * (first + t + 1), np.float32), 0.0, False, img, np.zeros(1), zero)
    buf.label_episode(4)
    assert np.isnan(buf.label[:4]).all() and np.isnan(buf.label[8]).all()  # the first episode, the final row
    assert np.allclose(buf.label[4:8], buf.u[4:8])
    rows = buf.sample(np.random.default_rng(0), 200)
    labelled = ~np.isnan(rows["label"]).any(1)
    assert labelled.any() and (~labelled).any() and np.allclose(rows["label"][labelled], rows["u"][labelled])


def test_a_refiner_holds_each_decision_for_act_every_steps():
    from dsdyn.models.policy import RefinerPolicy

    torch.manual_seed(0)
    model = Refiner(replace(refiner_config("debug", "rl", "state", act_every=3).model))
    obs = {"qpos": np.zeros(7), "qtarget": np.zeros(7), "gripper": np.ones(1), "gripper_cmd": np.ones(1)}
    obs.update(ee_pos=np.zeros(3), privileged=np.zeros(10), context=np.zeros(0))
    policy = RefinerPolicy(model, generator=torch.Generator().manual_seed(0))  # sampling: new u per decision
    out, decided = [], []
    for _ in range(6):
        out.append(policy(obs, np.zeros(8, np.float32)).copy())
        decided.append(policy.decided)
    assert decided == [True, False, False, True, False, False]
    assert np.allclose(out[0], out[2]) and np.allclose(out[3], out[5]) and not np.allclose(out[0], out[3])
    policy.reset()
    policy(obs, np.zeros(8, np.float32))
    assert policy.decided  # an episode starts with a decision
    with pytest.raises(DsdynError, match="--act-every must be at least 1"):
        refiner_config("debug", act_every=0)


def test_n_step_transitions_sum_rewards_and_stop_at_episode_ends():
    """Two episodes in one buffer: one terminates (reward 1 on its last step), one is cut by the time
    limit; an n-step transition never crosses into the next episode."""
    buf = ReplayBuffer(16, (0, 1, 1, 3), 1, 8)
    img, zero = np.zeros((0, 1, 1, 3), np.uint8), np.zeros(8, np.float32)

    def episode(length: int, terminates: bool, first: float) -> None:
        buf.start(img, np.full(1, first, np.float32), zero)
        for t in range(length):
            last = t == length - 1
            reward = 1.0 if (last and terminates) else 0.0
            buf.step(zero, reward, last and terminates, img, np.full(1, first + t + 1, np.float32), zero)

    episode(4, True, 0.0)  # rows 0..4, row 4 the terminal observation
    episode(3, False, 10.0)  # rows 5..8, cut after 3 steps
    rng = np.random.default_rng(0)
    rows = buf.sample(rng, 400, n_step=3, discount=0.5)
    for s0, r, g, s1 in zip(rows["state"][:, 0], rows["reward"], rows["discount"], rows["next_state"][:, 0]):
        if s0 < 10:  # the terminating episode: rows 0..3
            steps = min(3, 4 - int(s0))
            assert s1 == s0 + steps
            reaches_end = s0 + steps == 4
            assert r == pytest.approx(0.5 ** (steps - 1) if reaches_end else 0.0)
            assert g == pytest.approx(0.0 if reaches_end else 0.5**steps)
        else:  # the cut episode: bootstrapped from where the episode was cut
            steps = min(3, 13 - int(s0))
            assert s1 == s0 + steps and r == 0.0 and g == pytest.approx(0.5**steps)
    assert set(rows["state"][:, 0]) == {0, 1, 2, 3, 10, 11, 12}
    one = buf.sample(rng, 50)  # one step, no discount: the plain transitions
    assert np.all(one["next_state"] == one["state"] + 1) and set(one["discount"]) <= {0.0, 1.0}


def test_bc_anchor_pulls_the_actor_to_the_offline_labels_only_with_a_weight(monkeypatch):
    """With a critic that ignores u, only the anchor can move the deterministic action to the labels;
    online rows carry no label and leave it where it is."""

    def fit(bc_weight: float, offline: torch.Tensor) -> float:
        torch.manual_seed(0)
        model = Refiner(replace(DEBUG, hidden=64))
        learner = Learner(
            model, RLPDConfig(lr=3e-3, init_temperature=1e-4, bc_weight=bc_weight), torch.device("cpu")
        )
        monkeypatch.setattr(model.critic, "forward", lambda f, p, u: (0 * u).sum(-1).expand(2, -1) + 2.0)
        b = _batch(16)
        b.u, b.offline = torch.tanh(b.planned), offline
        feats = model.encoder(b.images, b.state).detach()
        for _ in range(150):
            info = learner.update_actor(b, feats, torch.Generator().manual_seed(1))
        assert (info["bc"] > 0) == (bc_weight > 0 and bool(offline.any()))
        error = (model.actor.mode(feats, b.planned) - b.u)[offline | ~offline.any()]
        return float(error.detach().abs().mean())

    everything = torch.ones(16, dtype=torch.bool)
    start = float((torch.tanh(_batch(16).planned)).abs().mean())  # the actor starts at u = 0
    assert fit(0.4, everything) < 0.25 * start
    assert fit(0.0, everything) > 0.8 * start
    assert fit(0.4, torch.zeros(16, dtype=torch.bool)) > 0.8 * start


def test_a_frozen_encoder_stays_as_it_started_while_the_critic_learns():
    torch.manual_seed(0)
    model = Refiner(DEBUG)
    learner = Learner(model, RLPDConfig(freeze_encoder=True), torch.device("cpu"))
    encoder = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    critic = {k: v.clone() for k, v in model.critic.state_dict().items()}
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        learner.update([_batch(8, reward=torch.ones(8))], gen)
    assert all(torch.equal(encoder[k], v) for k, v in model.encoder.state_dict().items())
    assert all(torch.equal(encoder[k], v) for k, v in learner.target.encoder.state_dict().items())
    assert any(not torch.equal(critic[k], v) for k, v in model.critic.state_dict().items())
    same = Refiner(DEBUG)
    same.encoder.load_state_dict(encoder)
    moving = Learner(same, RLPDConfig(), torch.device("cpu"))  # the same start, not frozen: it moves
    moving.update([_batch(8, reward=torch.ones(8))], gen)
    assert any(not torch.equal(encoder[k], v) for k, v in moving.model.encoder.state_dict().items())
    with pytest.raises(DsdynError, match="--freeze-encoder is for rl runs"):
        refiner_config("debug", mode="sft", freeze_encoder=True)


# --- the stage -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def debug_refiner(debug_planner, tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("refiner") / "rl"
    cfg = _debug_config(debug_planner, tiny_dataset, out, mode="rl", env_steps=40)
    return train_refiner.run(cfg), cfg


def _debug_config(planner, demos, out, **overrides):
    """The debug preset's refiner on conveyor_pick at d = 1, K = 3."""
    return refiner_config(
        "debug",
        planner=planner,
        tasks=("conveyor_pick",),
        demos=demos,
        out=out,
        delay=1,
        execute=3,
        **overrides,
    )


def test_train_refiner_writes_a_checkpoint_curve_and_manifest(debug_refiner):
    out, cfg = debug_refiner
    model, trained_with = load_refiner(out)
    assert model.cfg.mode == "rl" and trained_with["delay"] == 1 and len(trained_with["planner_sha256"]) == 64
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["env_steps"] == 0 and rows[-1]["env_steps"] >= 40 and rows[-1]["updates"] > 0
    assert {"success_rate", "residual_under_80", "residual_under_95", "critic_loss"} <= set(rows[-1])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["timing"]["update_ms"] > 0 and manifest["outputs"]["model.safetensors"]
    assert (out / "curve.png").stat().st_size > 1000 and (out / "resume" / "online.npz").is_file()


def test_offline_labels_are_expert_minus_planner_clipped(debug_refiner, tiny_dataset):
    """Rebuild the labels of the first demonstration by hand through the runtime and compare."""
    from dsdyn.io.checkpoints import load_planner
    from dsdyn.io.episodes import iter_episodes
    from dsdyn.models.policy import PlannerPolicy
    from dsdyn.runtime.agent import PlannerAgent
    from dsdyn.runtime.methods import METHODS

    out, cfg = debug_refiner
    model = Refiner(cfg.model)
    policy = PlannerPolicy(*load_planner(cfg.planner), seed=cfg.seed)
    buffer = train_refiner.offline_buffer(cfg, model, policy)
    ep = next(iter_episodes(tiny_dataset, tasks=("conveyor_pick",)))
    agent = PlannerAgent(METHODS["dsdyn-no-refiner"], policy, cfg.delay, cfg.execute)
    agent.reset(ep.meta["seed"])
    bound = cfg.model.bound.numpy()
    for t in range(5):
        planned = agent.act(t, train_refiner.demo_observation(ep, t), float(ep.state["gripper_cmd"][t, 0]))
        label = np.clip(ep.actions[t] - planned, -bound, bound)
        assert np.allclose(buffer.planned[t], planned)
        assert np.allclose(
            model.to_action(torch.as_tensor(buffer.u[t])).numpy(), label, atol=2e-3 * bound.max()
        )
    n = len(ep)
    assert buffer.reward[n - 1] == 1.0 and buffer.done[n - 1] == 1.0 and buffer.reward[: n - 1].sum() == 0


def test_shaping_adds_the_change_of_task_progress_to_each_offline_row(debug_refiner, tiny_dataset):
    """With discount 1 a demonstration's shaped rewards telescope: their sum is the success reward
    plus weight * (last potential - first), and each row's is weight times its step's change."""
    from dsdyn.dynbench.tasks import make_task
    from dsdyn.io.episodes import iter_episodes

    _, cfg = debug_refiner
    cfg = replace(cfg, shaping=0.5, rlpd=replace(cfg.rlpd, discount=1.0))
    buffer = train_refiner.offline_buffer(cfg, Refiner(cfg.model), None)
    ep = next(iter_episodes(tiny_dataset, tasks=("conveyor_pick",), images=False))
    task, n = make_task("conveyor_pick"), len(ep)
    phi = np.array([task.potential(ep.diagnostics_at(t)) for t in range(n)])
    assert np.allclose(buffer.reward[: n - 1], 0.5 * np.diff(phi), atol=1e-6)
    assert buffer.reward[:n].sum() == pytest.approx(1.0 + 0.5 * (phi[-1] - phi[0]), abs=1e-5)
    assert phi[-1] - phi[0] > 0.9  # the expert got somewhere: the test is not of zeros
    stages = train_refiner.offline_buffer(replace(cfg, shaping_terms="stages"), Refiner(cfg.model), None)
    assert np.allclose(stages.reward[: n - 1], 0.5 * np.diff(np.floor(phi)), atol=1e-6)  # a bonus per stage
    assert 0 < np.count_nonzero(stages.reward[: n - 1]) < np.count_nonzero(buffer.reward[: n - 1])
    with pytest.raises(DsdynError, match="unknown shaping terms 'stage'"):
        refiner_config("debug", shaping_terms="stage")


def test_expert_labels_are_the_experts_residual_on_the_refiners_own_states(debug_refiner):
    """Replay a training episode's executed actions in a fresh episode of the same seed with the
    task's expert alongside: each online row's label is what the expert asked for there minus the
    planned action, clipped to the bound, and nothing else is labelled."""
    _, cfg = debug_refiner
    cfg = replace(cfg, expert_labels=True, rlpd=replace(cfg.rlpd, bc_weight=1.0), learning_starts=10**6)
    run_ = train_refiner.RefinerRun(cfg, train_refiner._planner_policy(cfg))
    info = run_.episode("conveyor_pick", 5, train=True)
    buf, model, bound = run_.online, run_.model, cfg.model.bound.numpy()
    rows = int(buf.valid.sum())
    assert rows >= 30 and not np.isnan(buf.label[:rows]).any() and np.isnan(buf.label[rows:]).all()
    assert 0.0 <= info["expert_label_saturated"] <= 1.0
    env = run_.env("conveyor_pick")
    env.reset(seed=5)
    expert = env.expert()
    asked = []
    for i in range(rows):
        residual = model.to_action(torch.as_tensor(buf.u[i])).numpy()
        asked.append(np.clip(env.expert_action(expert) - buf.planned[i], -bound, bound))
        env.step(S.clip_action(buf.planned[i] + residual).astype(np.float32))
    labels = model.to_action(torch.as_tensor(buf.label[:rows])).numpy()
    assert np.allclose(labels, np.stack(asked), atol=2e-3 * bound.max())
    assert np.abs(labels).max() > 0.1 * bound.max()  # the expert asked for something: not a test of zeros


TD3_HELD = {
    "algorithm": "td3",
    "n_step": 3,
    "actor_starts": 5,
    "policy_frequency": 2,
    "residual_penalty": 1.0,
}


@pytest.mark.parametrize(
    "rlpd, act_every, lockstep",
    [({}, 1, 1), (TD3_HELD, 2, 1), ({}, 1, 3)],
    ids=["sac", "td3-held", "lockstep"],
)
def test_resume_continues_with_the_replay_buffer(debug_refiner, tmp_path, rlpd, act_every, lockstep):
    _, cfg = debug_refiner
    cfg = replace(
        cfg,
        eval_episodes=0,
        rlpd=replace(cfg.rlpd, **rlpd),
        model=replace(cfg.model, act_every=act_every),
        lockstep=lockstep,
    )
    first = train_refiner.run(replace(cfg, out=tmp_path / "r", env_steps=20))
    size_before = np.load(first / "resume" / "online.npz")["valid"].shape[0]
    steps_before = json.loads((first / "resume" / "state.json").read_text())["env_steps"]
    resumed = train_refiner.run(replace(cfg, out=tmp_path / "r", env_steps=steps_before + 20, resume=True))
    state = json.loads((resumed / "resume" / "state.json").read_text())
    assert state["env_steps"] >= steps_before + 20 and state["episodes"] >= 2
    assert np.load(resumed / "resume" / "online.npz")["valid"].shape[0] > size_before
    rows = [json.loads(line)["env_steps"] for line in (resumed / "metrics.jsonl").read_text().splitlines()]
    assert rows == sorted(rows) and rows[0] == 0  # the first run's log kept, then continued
    whole = train_refiner.run(replace(cfg, out=tmp_path / "w", env_steps=steps_before + 20))
    a, b = load_refiner(resumed)[0].state_dict(), load_refiner(whole)[0].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # as if never interrupted


def test_sft_and_scratch_modes_run(debug_refiner, tmp_path):
    _, cfg = debug_refiner
    sft = train_refiner.run(
        replace(cfg, mode="sft", model=replace(cfg.model, mode="sft"), out=tmp_path / "s")
    )
    rows = [json.loads(line) for line in (sft / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["updates"] == cfg.sft_steps and rows[-1]["sft_loss"] < 1.0
    scratch = train_refiner.run(
        replace(
            cfg, mode="scratch", model=replace(cfg.model, mode="scratch"), planner=None, out=tmp_path / "x"
        )
    )
    model, trained_with = load_refiner(scratch)
    assert model.cfg.mode == "scratch" and trained_with["planner_sha256"] is None


def test_dagger_fits_the_experts_labels_on_its_own_episodes(debug_refiner, debug_planner, tmp_path):
    """--mode dagger (the default): online episodes the refiner drives, every row labelled by the
    expert, supervised steps on both halves; the run is counted in environment steps, and dsdyn (not
    dsdyn-sft) evaluates it."""
    _, rl = debug_refiner
    same = {k: getattr(rl, k) for k in ("planner", "tasks", "demos", "env_steps", "delay", "execute")}
    cfg = refiner_config("debug", **same, out=tmp_path / "d", eval_episodes=0)
    assert cfg.mode == cfg.model.mode == "dagger" and cfg.expert_labels and cfg.online and cfg.supervised
    out = train_refiner.run(cfg)
    online = np.load(out / "resume" / "online.npz")
    valid = online["valid"].astype(bool)
    assert valid.sum() >= 30 and not np.isnan(online["label"][valid]).any()
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["env_steps"] >= cfg.env_steps and rows[-1]["updates"] > 0 and "sft_loss" in rows[-1]
    assert load_refiner(out)[0].cfg.mode == "dagger"
    with pytest.raises(DsdynError, match=r"is dagger \(evaluate it with --method dsdyn\)"):
        evaluate.run(replace(_one_episode("dsdyn-sft", debug_planner, out), out=tmp_path / "e"))
    # DAgger as it was spelt before --mode dagger is DAgger too
    legacy = refiner_config("debug", "sft", **same, expert_labels=True, out=tmp_path / "l", eval_episodes=0)
    legacy = train_refiner.run(legacy)
    assert load_refiner(legacy)[0].cfg.mode == "sft"
    with pytest.raises(DsdynError, match=r"is dagger \(evaluate it with --method dsdyn\)"):
        evaluate.run(replace(_one_episode("dsdyn-sft", debug_planner, legacy), out=tmp_path / "f"))
    ran = evaluate.run(replace(_one_episode("dsdyn", debug_planner, legacy), out=tmp_path / "g"))
    assert json.loads((ran / "results.json").read_text())["method"] == "dsdyn"
    with pytest.raises(DsdynError, match="leave out --no-expert-labels"):
        refiner_config("debug", expert_labels=False)
    with pytest.raises(DsdynError, match="leave out --no-demo-labels"):
        refiner_config("debug", mode="sft", demo_labels=False)


def test_the_default_refiner_recipe_is_dagger_on_what_the_planner_reads(debug_planner, estimate_planner):
    """train-refiner's defaults: DAgger, with the cpu preset's data and steps (rl keeps the preset's),
    reading estimates on a planner with the estimate head and pixels on one without."""
    cpu = refiner_config("cpu")
    assert (cpu.mode, cpu.expert_labels, cpu.env_steps, cpu.max_demos, cpu.utd_ratio, cpu.lockstep) == (
        "dagger",
        True,
        40_000,
        200,
        2,
        10,
    )
    rl = refiner_config("cpu", "rl")
    assert (rl.expert_labels, rl.env_steps, rl.max_demos, rl.utd_ratio, rl.lockstep) == (
        False,
        5000,
        30,
        1,
        1,
    )
    assert default_inputs(estimate_planner) == "estimate" and default_inputs(debug_planner) == "images"
    on_estimates = refiner_config("debug", planner=estimate_planner)
    assert on_estimates.model.inputs == "estimate" and on_estimates.model.cameras == ()
    assert refiner_config("debug", planner=debug_planner).model.inputs == "images"
    assert refiner_config("debug", "scratch").model.inputs == "images"  # no planner to read


def test_a_refiner_run_older_than_lockstep_resumes_one_episode_at_a_time(tmp_path):
    """A DAgger run folder made before --lockstep (no such field in its config.json) stepped one episode
    at a time: it resumes with --lockstep 1, and not under the preset's 10."""
    from dsdyn.configs.train_refiner import LEGACY, RUN_OPTIONS
    from dsdyn.io.artifacts import begin_output

    out = tmp_path / "run"
    cfg = refiner_config("cpu", out=out)

    def begin(cfg):
        begin_output(out, cfg, run_options=RUN_OPTIONS, what="refiner training", legacy=LEGACY)

    begin(cfg)
    config = json.loads((out / "config.json").read_text())
    del config["lockstep"]
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(DsdynError, match=r"different settings \(lockstep\)"):
        begin(replace(cfg, resume=True))
    begin(replace(cfg, resume=True, lockstep=1))


def test_rl_can_start_from_an_sft_refiner_of_the_same_planner(debug_refiner, tmp_path, script):
    """--init-from, and experiments/refiner_drift.py on what it starts."""
    _, cfg = debug_refiner
    sft = train_refiner.run(
        replace(cfg, mode="sft", model=replace(cfg.model, mode="sft"), out=tmp_path / "s", eval_episodes=0)
    )
    # Updates start after the run: the RL checkpoint holds the sft weights.
    rl = train_refiner.run(
        replace(cfg, init_from=sft, learning_starts=10_000, eval_episodes=0, out=tmp_path / "r")
    )
    a, b = load_refiner(sft)[0].state_dict(), load_refiner(rl)[0].state_dict()
    assert load_refiner(rl)[0].cfg.mode == "rl" and all(torch.equal(a[k], b[k]) for k in a)
    fresh = Refiner(cfg.model).state_dict()
    assert not torch.equal(fresh["actor.mean.weight"], b["actor.mean.weight"])
    drift = script("refiner_drift", "experiments").drift
    same = drift(sft, rl, rows=16)
    assert same["feature_change"] == 0.0 and same["u_change"] == 0.0 and same["rows"] == 16
    other = drift(sft, debug_refiner[0], rows=16)  # a refiner trained from its own start
    assert other["feature_change"] > 0.1 and other["start_actor_on_run_features_error"] > 0.0
    manifest = json.loads((rl / "manifest.json").read_text())
    assert (
        manifest["inputs"]["init_from_sha256"]
        == json.loads((sft / "manifest.json").read_text())["outputs"]["model.safetensors"]
    )
    with pytest.raises(DsdynError, match="not for --mode sft"):
        train_refiner.run(
            replace(cfg, mode="sft", model=replace(cfg.model, mode="sft"), init_from=sft, out=tmp_path / "x")
        )
    other_planner = tmp_path / "other"  # the sft checkpoint as if trained on another planner
    shutil.copytree(sft / "model", other_planner)
    config = json.loads((other_planner / "config.json").read_text())
    config["trained_with"]["planner_sha256"] = "0" * 64
    (other_planner / "config.json").write_text(json.dumps(config))
    with pytest.raises(DsdynError, match="was trained on another planner"):
        train_refiner.run(replace(cfg, init_from=other_planner, out=tmp_path / "z"))
    with pytest.raises(DsdynError, match="differs from this refiner in hidden"):
        train_refiner.run(
            replace(cfg, model=replace(cfg.model, hidden=16), init_from=sft, out=tmp_path / "y")
        )
    with pytest.raises(DsdynError, match="--bc-weight and --residual-penalty must be at least 0"):
        refiner_config("debug", bc_weight=-1.0)
    assert refiner_config("debug", bc_weight=0.4).rlpd.bc_weight == 0.4
    assert not any((tmp_path / name).exists() for name in ("x", "y", "z"))


def test_bad_inputs_are_clear_errors(debug_refiner, tmp_path):
    _, cfg = debug_refiner
    with pytest.raises(DsdynError, match="needs --planner"):
        train_refiner.run(replace(cfg, planner=None, out=tmp_path / "a"))
    with pytest.raises(DsdynError, match="no manifest.json"):
        train_refiner.run(replace(cfg, demos=tmp_path / "nothing", out=tmp_path / "b"))
    with pytest.raises(DsdynError, match="Did you mean 'conveyor_pick'"):
        train_refiner.run(replace(cfg, tasks=("conveyor_pik",), out=tmp_path / "c"))
    with pytest.raises(DsdynError, match="already exists"):
        train_refiner.run(replace(cfg, out=debug_refiner[0]))
    with pytest.raises(DsdynError, match="--episode-steps must be at least 1"):
        train_refiner.run(replace(cfg, episode_steps=0, out=tmp_path / "e"))
    with pytest.raises(DsdynError, match="--lockstep must be at least 1"):
        train_refiner.run(replace(cfg, lockstep=0, out=tmp_path / "f"))
    with pytest.raises(CheckpointError, match="not a dsdyn.refiner/1 checkpoint"):
        load_refiner(cfg.planner)
    assert not any((tmp_path / n).exists() for n in "aef")  # refused before any output


def _one_episode(method: str, planner, refiner) -> EvalConfig:
    """One conveyor_pick episode of a method with a refiner at delay 1, K = 3 (the debug refiner's)."""
    return EvalConfig(
        method=method,
        planner=planner,
        refiner=refiner,
        tasks=("conveyor_pick",),
        episodes=1,
        delays=(1,),
        execute=3,
    )


def test_eval_applies_the_refiner_and_checks_it(debug_refiner, debug_planner, tmp_path):
    out, cfg = debug_refiner
    base = _one_episode("dsdyn-rl", debug_planner, out)
    res = evaluate.run(replace(base, out=tmp_path / "e", record_rerun=1))
    cell = json.loads((res / "results.json").read_text())["summary"]["conveyor_pick"]["1"]
    assert 0.0 <= cell["residual_under_80"] <= cell["residual_under_95"] <= 1.0
    assert len(cell["residual_saturated"]) == 8 and all(0.0 <= x <= 1.0 for x in cell["residual_saturated"])
    report = (res / "report.md").read_text()
    assert "## Residuals" in report and "| dsdyn-rl | conveyor_pick |" in report
    with pytest.raises(DsdynError, match="needs --refiner"):
        evaluate.run(replace(base, refiner=None, out=tmp_path / "f"))
    with pytest.raises(DsdynError, match="runs a sft refiner, but"):
        evaluate.run(replace(base, method="dsdyn-sft", out=tmp_path / "g"))
    with pytest.raises(DsdynError, match="runs no refiner"):
        evaluate.run(replace(base, method="dsdyn-no-refiner", out=tmp_path / "h"))
    with pytest.raises(DsdynError, match=r"is rl \(evaluate it with --method dsdyn-rl\)"):
        evaluate.run(replace(base, method="dsdyn", out=tmp_path / "i"))


def test_residual_shares_count_saturation_per_dimension():
    bound = np.full(8, 0.1, np.float32)
    calm, j3_pinned = np.zeros(8, np.float32), np.zeros(8, np.float32)
    j3_pinned[2] = -0.1  # at its bound, on the negative side
    shares = residual_shares([calm, calm, j3_pinned, np.full(8, 0.085, np.float32)], bound)
    assert shares["residual_saturated"] == [0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert shares["residual_under_95"] == 0.75 and shares["residual_under_80"] == 0.5
    assert shares["residual_mean"] == pytest.approx((1.0 + 8 * 0.85) / 32)  # mean |r| / bound over all


def test_refiner_recipes_pairs_each_seed_with_the_planner_alone(tmp_path, script):
    """benchmarks/refiner_recipes.py on made-up eval folders: per seed the paired difference on the
    shared episodes, per recipe their mean and smallest, split by choosing and reporting seeds."""
    recipes = script("refiner_recipes")

    def write(name: str, wins: list[bool], delay: int = 4) -> None:
        rows = [
            {"task": "t", "seed": i, "delay": delay, "success": w, "milestone": True}
            for i, w in enumerate(wins)
        ]
        (tmp_path / "eval" / name).mkdir(parents=True)
        (tmp_path / "eval" / name / "results.json").write_text(json.dumps({"episodes": rows}))

    base = [True, False, True, False]
    write("planner_choose", base)
    write("a-s0.choose", [True, True, True, False])  # +1 win in 4: +25 points
    write("a-s1.choose", [False, False, True, False])  # -1: -25 points
    write("b-s0.choose", base)
    write("a-s0.report", [True], delay=0)  # no planner_report: the report split is left out
    summary = recipes.summarise(tmp_path)
    assert set(summary["splits"]) == {"choose"}
    a = summary["splits"]["choose"]["recipes"]["a"]
    assert [r["paired"]["mean"] for r in sorted(a["runs"], key=lambda r: r["seed"])] == [0.25, -0.25]
    assert a["mean_paired"] == 0.0 and a["min_paired"] == -0.25
    assert summary["splits"]["choose"]["recipes"]["b"]["mean_paired"] == 0.0
    assert "| **a** | mean of 2 |" in recipes.markdown(summary)


def test_bad_rl_knobs_are_one_line_errors():
    from dsdyn.registry import UnknownName

    with pytest.raises(UnknownName, match="td3"):
        refiner_config("debug", rlpd={"algorithm": "ppo"})
    with pytest.raises(DsdynError, match="--n-step"):
        refiner_config("debug", rlpd={"n_step": 0})
    with pytest.raises(DsdynError, match="--discount must be in"):
        refiner_config("debug", rlpd={"discount": 1.5})
    with pytest.raises(DsdynError, match="--update-every"):
        refiner_config("debug", update_every=0)
    with pytest.raises(DsdynError, match="for rl or scratch, not sft"):
        refiner_config("debug", mode="sft", success_labels=True)
    with pytest.raises(DsdynError, match="give --bc-weight W > 0"):
        refiner_config("debug", mode="rl", expert_labels=True)
    with pytest.raises(DsdynError, match="choose one"):
        refiner_config("debug", mode="rl", expert_labels=True, success_labels=True, bc_weight=1.0)
    for bad in (-1.0, float("nan")):
        with pytest.raises(DsdynError, match="--shaping must be 0 or more"):
            refiner_config("debug", shaping=bad)
    cfg = refiner_config("debug", rlpd={"algorithm": "td3", "n_step": 3, "discount": None})
    assert cfg.rlpd.algorithm == "td3" and cfg.rlpd.n_step == 3 and cfg.rlpd.discount == RLPDConfig().discount


@pytest.fixture(scope="module")
def estimate_planner(debug_planner_cfg, tmp_path_factory):
    """A debug planner with the estimate head (perception, then the state planner on its estimates)."""
    from dsdyn.configs.train_planner import planner_config
    from dsdyn.stages import train_planner

    c = debug_planner_cfg
    out = tmp_path_factory.mktemp("planner") / "estimate"
    cfg = planner_config("debug", head="estimate", data=c.data, cache_dir=c.cache_dir, out=out)
    return train_planner.run(replace(cfg, perception_steps=4, steps=4, eval_every=4))


def test_a_refiner_on_estimates_reads_the_planners_perception(estimate_planner, debug_refiner, tmp_path):
    """--inputs estimate: the state refiner's network on the image planner's estimate of the objects.
    Each offline row's object part is the perception's estimate at that step of the demonstration (its
    measured robot part exact, the rest not the simulator's state), DAgger trains on it, eval runs it
    with the perception at every step, and a planner without the estimate head is refused."""
    from dsdyn.io.checkpoints import load_planner
    from dsdyn.io.episodes import iter_episodes
    from dsdyn.models.inputs import OBJECT_DIM, observed_objects
    from dsdyn.models.planner import PROPRIO_DIM
    from dsdyn.models.policy import PlannerPolicy
    from dsdyn.runtime.agent import PlannerAgent
    from dsdyn.runtime.methods import METHODS

    _, base = debug_refiner
    cfg = _debug_config(
        estimate_planner, base.demos, tmp_path / "r", inputs="estimate", env_steps=30, eval_episodes=0
    )
    assert cfg.model.cameras == () and cfg.model.state_dim == 16 + OBJECT_DIM
    policy = PlannerPolicy(*load_planner(estimate_planner))
    offline = train_refiner.offline_buffer(cfg, Refiner(cfg.model), policy)
    ep = next(iter_episodes(base.demos, tasks=("conveyor_pick",), cameras=policy.cfg.cameras))
    obs = train_refiner.demo_observation(ep, 0)
    zero_flow = {c: np.zeros((*obs[c].shape[:2], 2), np.float32) for c in policy.cfg.cameras}
    estimate = policy.estimate_objects(dict(obs, flow=zero_flow))  # no flow before `flow_stride` frames
    truth = observed_objects(obs)
    assert estimate.shape == (OBJECT_DIM,) and np.allclose(offline.state[0, 16:], estimate, atol=1e-5)
    assert np.allclose(estimate[:PROPRIO_DIM], truth[:PROPRIO_DIM], atol=1e-4)
    assert not np.allclose(estimate[PROPRIO_DIM:], truth[PROPRIO_DIM:], atol=1e-3)
    # The buffer's planner read those batched estimates instead of its images: the same plans as
    # the runtime stepping through the demonstration and reading the images itself.
    agent = PlannerAgent(METHODS["dsdyn-no-refiner"], policy, cfg.delay, cfg.execute)
    agent.reset(ep.meta["seed"])
    for t in range(6):
        demo = train_refiner.demo_observation(ep, t)
        planned = agent.act(t, demo, float(ep.state["gripper_cmd"][t, 0]))
        assert np.allclose(offline.planned[t], planned, atol=1e-4)
    seen = agent.last_obs
    policy.reset(3)
    own = policy.infer(seen)["actions"]
    policy.reset(3)
    given = policy.infer(dict(seen, estimate=policy.estimate_objects(seen)))["actions"]
    assert np.allclose(own, given, atol=1e-4)
    policy.reset(3)
    other = dict(seen, estimate=policy.estimate_objects(seen) + 0.05)  # it is read, not ignored
    assert not np.allclose(policy.infer(other)["actions"], own, atol=1e-4)

    out = train_refiner.run(cfg)
    online = np.load(out / "resume" / "online.npz")
    valid = online["valid"].astype(bool)
    assert valid.sum() >= 20 and not np.isnan(online["label"][valid]).any()
    assert load_refiner(out)[0].cfg.inputs == "estimate"
    res = evaluate.run(replace(_one_episode("dsdyn", estimate_planner, out), out=tmp_path / "e"))
    cell = json.loads((res / "results.json").read_text())["summary"]["conveyor_pick"]["1"]
    assert 0.0 < cell["residual_mean"] <= 1.0  # the refiner acted on every step's estimate
    from dsdyn.configs.deploy import DeployConfig
    from dsdyn.configs.profile import ProfileConfig
    from dsdyn.stages import deploy, profile

    prof = profile.run(
        ProfileConfig(planner=estimate_planner, refiner=out, iters=4, warmup=1, out=tmp_path / "p")
    )
    modules = json.loads((prof / "profile.json").read_text())["modules"]
    # the refiner's step runs the perception: it costs about what the planner's image encoders do
    assert (
        modules["refiner_total"]["n"] == 4
        and modules["refiner_total"]["median"] > modules["rgb_encoder"]["median"]
    )
    with pytest.raises(DsdynError, match="not a server"):
        deploy.run(
            DeployConfig(planner="ws://localhost:1", refiner=out, method="dsdyn", task="conveyor_pick")
        )
    with pytest.raises(DsdynError, match="estimate head"):
        train_refiner.run(replace(cfg, planner=base.planner, out=tmp_path / "x"))
    with pytest.raises(DsdynError, match="scratch mode has no planner"):
        refiner_config("debug", mode="scratch", inputs="estimate")


def test_the_offline_buffer_reads_the_planners_estimate_pass(
    estimate_planner, debug_refiner, tmp_path, monkeypatch
):
    """train-planner keeps its estimate pass beside the checkpoint; the refiner's offline buffer takes
    the demonstrations' estimates from there (the same rows as reading them live, to the recorded
    flow's float16), without the perception; a damaged file, or one of another perception, is refused."""
    from dsdyn.io.artifacts import sha256_file
    from dsdyn.io.checkpoints import load_planner
    from dsdyn.io.episodes import iter_episodes
    from dsdyn.io.estimates import ESTIMATES, load_estimates, perception_digest
    from dsdyn.models.planner import PROPRIO_DIM
    from dsdyn.models.policy import PlannerPolicy

    _, base = debug_refiner
    manifest = json.loads((estimate_planner / "manifest.json").read_text())
    assert manifest["outputs"][ESTIMATES] == sha256_file(estimate_planner / ESTIMATES)
    cfg = _debug_config(estimate_planner, base.demos, tmp_path / "r", inputs="estimate")
    policy = PlannerPolicy(*load_planner(estimate_planner))
    live = train_refiner.offline_buffer(cfg, Refiner(cfg.model), policy)
    saved = load_estimates(estimate_planner, policy.model)
    eps = list(iter_episodes(base.demos, tasks=("conveyor_pick",), images=False))[: cfg.max_demos]
    assert all(saved.of(sha256_file(e.path), len(e)) is not None for e in eps)
    assert saved.of("0" * 64, len(eps[0])) is None and saved.of(sha256_file(eps[0].path), 3) is None
    with monkeypatch.context() as m:  # the perception is not run at all
        m.setattr(PlannerPolicy, "estimate_objects_batch", lambda *a: pytest.fail("perception ran"))
        looked_up = train_refiner.offline_buffer(cfg, Refiner(cfg.model), policy, saved)
    n = live.size
    assert looked_up.size == n > 2 * len(eps)
    estimated = slice(16 + PROPRIO_DIM, None)  # after the refiner's proprioception, the robot part: exact
    robot = slice(None, 16 + PROPRIO_DIM)  # exact but for the live path's normalising and back
    assert np.allclose(looked_up.state[:n, robot], live.state[:n, robot], atol=1e-5)
    assert np.abs(looked_up.state[:n, estimated] - live.state[:n, estimated]).max() < 1e-4
    assert np.abs(looked_up.state[:n, estimated]).max() > 0.1  # not a comparison of zeros
    assert np.allclose(looked_up.planned[:n], live.planned[:n], atol=1e-4)
    assert np.allclose(looked_up.u[:n], live.u[:n], atol=1e-4)
    # the stage loads them by default, and not when told not to
    assert train_refiner.planner_estimates(cfg, policy) is not None
    assert train_refiner.planner_estimates(replace(cfg, planner_estimates=False), policy) is None
    # a refiner run begun before the option existed built its buffer live: it resumes only so
    old = tmp_path / "old"
    shutil.copytree(debug_refiner[0], old)
    settings = json.loads((old / "config.json").read_text())
    del settings["planner_estimates"]
    (old / "config.json").write_text(json.dumps(settings))
    with pytest.raises(DsdynError, match=r"different settings \(planner_estimates\)"):
        train_refiner.run(replace(debug_refiner[1], out=old, resume=True))
    copy = tmp_path / "copy"
    shutil.copytree(estimate_planner, copy)
    other = PlannerPolicy(*load_planner(copy)).model
    next(other.perception()[0].parameters()).data.add_(1e-3)
    assert perception_digest(other) != perception_digest(policy.model)
    with pytest.raises(DsdynError, match="another perception.*--no-planner-estimates"):
        load_estimates(copy, other)
    # a file from before the normalised estimates were kept (only the refiner's units) reads the same
    with np.load(estimate_planner / ESTIMATES) as f:
        legacy = {k: f[k] for k in ("perception", "sources", "starts", "lengths")}
    np.savez(copy / ESTIMATES, **legacy, estimates=saved.values)
    read = load_estimates(copy, policy.model)
    assert read.normalised is None and np.array_equal(read.values, saved.values)
    (copy / ESTIMATES).write_bytes(b"not a zip")
    with pytest.raises(DsdynError, match="unreadable planner estimates"):
        load_estimates(copy, policy.model)
    (copy / ESTIMATES).unlink()
    assert load_estimates(copy, policy.model) is None


def test_the_planner_and_a_refiner_on_estimates_read_the_images_once_a_step(estimate_planner, debug_refiner):
    """Where the refiner decides on the estimate and the planner plans at the same step, the agent reads
    the images once for both: one perception pass a step instead of one more at every chunk, with the
    same actions to float rounding."""
    from dsdyn.io.checkpoints import load_planner
    from dsdyn.io.episodes import iter_episodes
    from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
    from dsdyn.runtime.agent import PlannerAgent
    from dsdyn.runtime.methods import METHODS

    _, base = debug_refiner
    policy = PlannerPolicy(*load_planner(estimate_planner))
    cfg = refiner_config("debug", inputs="estimate", planner=estimate_planner)
    refiner = RefinerPolicy(Refiner(cfg.model), perception=policy.estimate_objects)
    ep = next(iter_episodes(base.demos, tasks=("conveyor_pick",), cameras=policy.cfg.cameras))
    reads = []
    features = policy._image_features
    policy._image_features = lambda observations, timing, spreads=None: (
        reads.append(len(observations)) or features(observations, timing, spreads)
    )
    actions, passes = {}, {}
    for share in (True, False):
        agent = PlannerAgent(METHODS["dsdyn"], policy, 1, 3, refiner=refiner, share_estimate=share)
        assert agent.share_estimate is share
        agent.reset(ep.meta["seed"])
        reads.clear()
        actions[share] = [
            agent.act(t, train_refiner.demo_observation(ep, t), float(ep.state["gripper_cmd"][t, 0]))
            for t in range(9)
        ]
        passes[share] = (sum(reads), agent.executor.chunks)
    assert passes[True] == (9, 3) and passes[False] == (9 + 3, 3)
    assert np.allclose(actions[True], actions[False], atol=1e-4)
    alone = PlannerAgent(METHODS["dsdyn-no-refiner"], policy, 1, 3)
    assert not alone.share_estimate  # nothing to share without a refiner on estimates


def test_episodes_stepped_side_by_side_read_the_perception_in_one_batch_a_step(estimate_planner):
    """play_lockstep: three episodes of dsdyn (a refiner on estimates) read the planner's perception in
    one batch of three a step, each with its own noise and refiner state, and act as each would alone
    to float rounding (over the first half second: see below)."""
    from dsdyn.dynbench.env import DynBenchEnv
    from dsdyn.io.checkpoints import load_planner
    from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
    from dsdyn.runtime.agent import PlannerAgent
    from dsdyn.runtime.closed_loop import Lane, play_episode, play_lockstep
    from dsdyn.runtime.methods import METHODS

    policy = PlannerPolicy(*load_planner(estimate_planner))
    cfg = refiner_config("debug", inputs="estimate", planner=estimate_planner)
    refiner = RefinerPolicy(Refiner(cfg.model), perception=policy.estimate_objects)
    seeds, steps = (11, 12, 13), 30
    reads = []
    features = policy._image_features
    policy._image_features = lambda observations, timing, spreads=None: (
        reads.append(len(observations)) or features(observations, timing, spreads)
    )

    def lane(seed: int, actions: list) -> Lane:
        env = DynBenchEnv("conveyor_pick", cameras=policy.cfg.cameras, time_limit=steps)
        agent = PlannerAgent(
            METHODS["dsdyn"], policy.with_own_noise(), 2, 3, refiner=refiner.with_own_episode()
        )
        agent.reset(seed)
        obs, info = env.reset(seed=seed)
        return Lane(env, agent, obs, info, on_step=lambda o, a: actions.append(a))

    alone = {seed: [] for seed in seeds}
    for seed in seeds:
        one = lane(seed, alone[seed])
        act = lambda o, one=one: one.agent.act(one.env.steps, o, one.env.gripper_cmd)  # noqa: E731
        play_episode(one.env, one.obs, one.info, act, one.on_step)
    assert reads == [1] * 3 * steps  # alone: a pass of one frame a step
    reads.clear()
    together = {seed: [] for seed in seeds}
    outcomes = play_lockstep([lane(seed, together[seed]) for seed in seeds], policy.read_objects_batch)
    assert reads == [3] * steps  # side by side: a pass of three frames a step
    assert outcomes == [(False, False)] * 3  # 30 steps are too few for the task
    for seed in seeds:
        # Rounding differs between a batch of three and one frame; over a closed loop it can compound
        # (past 1e-4 in a whole run of the suite), so the first half second is compared.
        assert len(together[seed]) == steps
        assert np.allclose(together[seed][:15], alone[seed][:15], atol=1e-4)
    assert not np.allclose(alone[11], alone[12], atol=1e-3)  # the episodes differ: nothing was shared


def test_train_refiner_steps_its_episodes_side_by_side(estimate_planner, debug_refiner, tmp_path):
    """--lockstep 3: three DAgger episodes on estimates read the planner's perception in one batch of
    three a step; each episode's rows reach the online buffer whole, in episode order, once it ends
    (the first as that episode alone would write it, to float rounding); the update rounds are those
    the steps made due (past learning_starts), and a wave's last row carries the latest losses."""
    _, base = debug_refiner
    cfg = _debug_config(
        estimate_planner, base.demos, tmp_path / "r", inputs="estimate", episode_steps=12, learning_starts=5
    )
    policy = train_refiner._planner_policy(cfg)
    run_ = train_refiner.RefinerRun(cfg, policy)
    reads = []
    features = policy._image_features
    policy._image_features = lambda observations, timing, spreads=None: (
        reads.append(len(observations)) or features(observations, timing, spreads)
    )
    rows = run_.play([("conveyor_pick", 5), ("conveyor_pick", 6), ("conveyor_pick", 7)], train=True)
    assert reads == [3] * 13  # an action at each of the 12 steps and after the last, all three at once
    assert [r["steps"] for r in rows] == [12] * 3 and run_.env_steps == 36 and run_.episodes == 3
    assert run_.updates == (36 - 4) * cfg.utd_ratio and "sft_loss" in rows[-1]
    buf = run_.online
    assert buf.size == 3 * 13 and len(run_.envs["conveyor_pick"]) == 3
    valid = buf.valid[: buf.size].reshape(3, 13)
    assert valid[:, :12].all() and not valid[:, 12].any()  # each episode's final row starts no transition
    alone = train_refiner.RefinerRun(cfg, policy)
    alone.episode("conveyor_pick", 5, train=True)
    # its first two rows (before any update), as the episode alone wrote them; the three differ
    assert np.allclose(alone.online.state[:2], buf.state[:2], atol=1e-4)
    assert not np.allclose(buf.state[:13], buf.state[13:26], atol=1e-3)


def test_the_hidden_target_hold_is_what_the_planner_plans_from(estimate_planner, debug_planner, tmp_path):
    """hold_hidden_target (eval --set): at each step it plans, the planner alone reads its perception with the
    keypoint spreads, hands the reading to the hold and plans from what the hold makes of it, in eval's
    lockstep as alone; a planner without the estimate head is refused."""
    from dsdyn.dynbench.env import DynBenchEnv
    from dsdyn.io.checkpoints import load_planner
    from dsdyn.models.policy import PlannerPolicy
    from dsdyn.runtime.agent import PlannerAgent
    from dsdyn.runtime.methods import METHODS

    policy = PlannerPolicy(*load_planner(estimate_planner))
    shape = (len(policy.cfg.cameras), policy.cfg.keypoints)

    class Shifted:  # a hold that moves every estimate by 1 and notes where it was asked
        def reset(self):
            self.steps = []

        def __call__(self, obs, step):
            assert obs["keypoint_spread"].shape == shape and (obs["keypoint_spread"] >= 0).all()
            self.steps.append(step)
            return obs["estimate"] + 1.0

    hold = Shifted()
    agent = PlannerAgent(METHODS["dsdyn-no-refiner"], policy, 1, 3, hidden=hold)
    planned_from = []
    infer = policy.infer
    policy.infer = lambda obs, **kw: (
        planned_from.append(obs["estimate"] - policy.estimate_objects(obs)) or infer(obs, **kw)
    )
    env = DynBenchEnv("conveyor_pick", cameras=policy.cfg.cameras, time_limit=12)
    obs, _ = env.reset(seed=3)
    agent.reset(3)
    for _ in range(12):
        obs, *_ = env.step(agent.act(env.steps, obs, env.gripper_cmd))
    env.close()
    assert hold.steps == [0, 3, 6, 9]  # a chunk every K = 3 steps, and nowhere else
    assert len(planned_from) == 4 and np.allclose(planned_from, 1.0, atol=1e-4)

    cfg = replace(_one_episode("dsdyn-no-refiner", estimate_planner, None), hold_hidden_target=True)
    res = evaluate.run(replace(cfg, out=tmp_path / "held"))
    assert json.loads((res / "config.json").read_text())["hold_hidden_target"] is True
    (episode,) = json.loads((res / "results.json").read_text())["episodes"]
    assert 0 <= episode["readings_held"] <= episode["readings"] and episode["readings"] >= episode["chunks"]
    with pytest.raises(DsdynError, match="hold_hidden_target carries"):
        evaluate.run(replace(cfg, planner=debug_planner, out=tmp_path / "x"))
