"""The state track (the latency study's planner and refiner on object state) and the speed axis."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dsdyn.configs.evaluate import EvalConfig
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.configs.train_planner import planner_config
from dsdyn.configs.train_refiner import default_inputs, refiner_config
from dsdyn.dynbench.base import scale_speeds
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import TASKS
from dsdyn.errors import DsdynError
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.inputs import MAX_TRACKED, OBJECT_DIM, object_features, observed_objects
from dsdyn.models.planner import PlannerConfig
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.agent import planner_call
from dsdyn.runtime.methods import METHODS
from dsdyn.stages import evaluate, generate_demos, train_planner, train_refiner

TASKS_USED = ("conveyor_pick", "conveyor_sort")


@pytest.fixture(scope="module")
def state_demos(tmp_path_factory):
    """Two tasks x two episodes recorded without cameras."""
    out = tmp_path_factory.mktemp("state") / "demos"
    generate_demos.run(
        GenerateDemosConfig(out=out, tasks=TASKS_USED, episodes=2, seed=5, cameras=(), action_noise=0.3)
    )
    return out


@pytest.fixture(scope="module")
def state_planner(state_demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("state") / "planner"
    cfg = planner_config("debug", "full", inputs="state", data=(state_demos,), out=out, steps=6, eval_every=6)
    return train_planner.run(cfg)


def test_object_features_are_relative_to_the_tcp_and_padded():
    ee = np.array([0.5, 0.1, 0.3], np.float32)
    body = np.array([0.6, 0.0, 0.05, 1, 0, 0, 0, 0.0, 0.2, 0.0], np.float32)
    f = object_features(
        np.zeros(7, np.float32), np.ones(1, np.float32), ee, body, np.array([-1.0], np.float32)
    )
    assert f.shape == (OBJECT_DIM,)
    np.testing.assert_allclose(f[11:14], body[:3] - ee, atol=1e-6)  # position relative to the TCP
    np.testing.assert_allclose(f[14:21], body[3:])  # quaternion and velocity as they are
    np.testing.assert_array_equal(f[21 : 11 + 10 * MAX_TRACKED], 0.0)  # absent bodies
    assert f[11 + 10 * MAX_TRACKED] == -1.0  # the context after the bodies


def test_conveyor_sort_tells_a_policy_on_state_each_cubes_colour():
    env = DynBenchEnv("conveyor_sort", cameras=())
    obs, _ = env.reset(seed=4)
    expected = [1.0 if c == "red" else -1.0 for c in env.params["colours"]]
    np.testing.assert_array_equal(obs["context"], expected)
    assert DynBenchEnv("conveyor_pick", cameras=()).reset(seed=0)[0]["context"].shape == (0,)


def test_speed_scale_scales_every_speed_and_the_objects_motion():
    params = {"speed": 0.1, "heading": 1.0, "red": {"speed": 0.2}, "velocity": [0.01, -0.1], "start": [1, 2]}
    assert scale_speeds(params, 2.0) == {
        "speed": 0.2,
        "heading": 1.0,
        "red": {"speed": 0.4},
        "velocity": [0.02, -0.2],
        "start": [1, 2],
    }
    for task in ("conveyor_pick", "dynamic_drop", "green_ball"):
        vel = []
        for scale in (1.0, 1.5):
            env = DynBenchEnv(task, cameras=(), speed_scale=scale)
            env.reset(seed=3)
            for _ in range(3):
                obs = env.step(np.r_[np.zeros(7), 1.0])[0]
            k = 10 * TASKS[task].tracked.index(TASKS[task].moving)
            vel.append(obs["privileged"][k + 7 : k + 10])
        np.testing.assert_allclose(vel[1], 1.5 * vel[0], rtol=0.05, atol=2e-3, err_msg=task)
    with pytest.raises(DsdynError, match="speed scale"):
        DynBenchEnv("conveyor_pick", cameras=(), speed_scale=0.0)


def test_experts_stay_successful_at_one_and_a_half_times_the_speed():
    wins = {}
    for task in TASKS:
        env = DynBenchEnv(task, cameras=(), speed_scale=1.5)
        wins[task] = 0
        for seed in range(6):  # benchmarks/expert_success.py --speed-scale 1.5 runs 40
            env.reset(seed=seed)
            expert = env.expert()
            while True:
                _, _, terminated, truncated, _ = env.step(env.expert_action(expert))
                if terminated or truncated:
                    wins[task] += terminated
                    break
    assert sum(wins.values()) >= 0.95 * 6 * len(TASKS), wins
    assert min(wins.values()) >= 5, wins


def test_state_planner_checkpoint_says_what_it_reads(state_planner):
    model, normalizer = load_planner(state_planner)
    assert model.cfg.inputs == "state" and model.cfg.cameras == () and model.cfg.object_dim == OBJECT_DIM
    assert model.cfg.horizon == 8 and model.cfg.max_shift > 0
    assert normalizer.objects_mean.shape == (OBJECT_DIM,)
    assert model.cfg.serves("no-flow") and model.cfg.serves("full") and not model.cfg.serves("base")
    base = replace(model.cfg, variant="base", max_shift=0)
    assert base.serves("no-future") and base.serves("base") and not base.serves("full")
    assert not PlannerConfig(variant="full").serves("no-flow")  # on images each variant is its own


def test_state_planner_acts_on_an_env_observation_and_follows_rtc(state_planner):
    policy = PlannerPolicy(*load_planner(state_planner))
    env = DynBenchEnv("conveyor_sort", cameras=())
    obs, _ = env.reset(seed=0)
    chunk = policy.infer(obs)["actions"]
    assert chunk.shape == (8, 8) and np.all(np.isfinite(chunk))
    previous = np.full((8, 8), 0.01, np.float32)
    guided = policy.infer(obs, previous=previous, delay=2, execute=2)["actions"]
    np.testing.assert_array_equal(guided[:2], previous[:2])  # frozen prefix
    other = dict(obs, context=-obs["context"])  # the colours matter to it
    policy.generator.manual_seed(0)
    a = policy.infer(obs)["actions"]
    policy.generator.manual_seed(0)
    assert not np.allclose(a, policy.infer(other)["actions"])


def test_a_planner_told_its_shift_reads_the_steps_the_runtime_rolled_its_state_through(
    state_demos, state_planner, tmp_path
):
    cfg = planner_config(
        "debug", "full", inputs="state", shift_input=True, data=(state_demos,), out=tmp_path / "p", steps=6
    )
    told = PlannerPolicy(*load_planner(train_planner.run(cfg)))
    assert told.model.cfg.shift_input
    obs, _ = DynBenchEnv("conveyor_pick", cameras=()).reset(seed=0)
    pending = np.full((3, 8), 0.01, np.float32)
    rolled = planner_call(METHODS["dsdyn-no-refiner"], obs, pending, 3, 3)["obs"]
    assert rolled["shift"] == 3 and "shift" not in planner_call(METHODS["pi05"], obs, pending, 3, 3)["obs"]

    def chunk(policy, shift):
        policy.generator.manual_seed(0)
        return policy.infer(dict(rolled, shift=shift))["actions"]

    assert not np.allclose(chunk(told, 0), chunk(told, 3))
    untold = PlannerPolicy(*load_planner(state_planner))  # trained without it: the shift is not read
    np.testing.assert_array_equal(chunk(untold, 0), chunk(untold, 3))
    assert told.check_obs(rolled)["shift"] == 3
    with pytest.raises(ValueError, match="shift must be a whole number"):
        told.check_obs(dict(rolled, shift=-1))
    with pytest.raises(DsdynError, match="--shift-input"):
        planner_config("debug", "base", inputs="state", shift_input=True)
    with pytest.raises(DsdynError, match="--shift-input"):
        planner_config("debug", "full", head="transformer", shift_input=True)


def test_a_state_planner_refuses_image_only_observations_and_the_reverse(state_planner, debug_planner):
    state_policy = PlannerPolicy(*load_planner(state_planner))
    images_only = {k: v for k, v in state_policy.blank_obs().items() if k not in ("privileged", "context")}
    with pytest.raises(ValueError, match="--inputs state"):
        state_policy.check_obs(images_only)
    with pytest.raises(ValueError, match="--inputs state"):
        observed_objects(images_only)
    image_policy = PlannerPolicy(*load_planner(debug_planner))
    state_only = {k: v for k, v in image_policy.blank_obs().items() if k not in ("front", "wrist")}
    with pytest.raises(ValueError, match="camera images"):
        image_policy.check_obs(state_only)


def test_wrong_data_or_variant_for_a_state_planner_is_refused(tiny_flow, tmp_path):
    with pytest.raises(DsdynError, match="flow dataset"):
        train_planner.run(planner_config("debug", inputs="state", data=(tiny_flow,), out=tmp_path / "p"))
    assert not (tmp_path / "p").exists()
    with pytest.raises(DsdynError, match="no motion stream"):
        planner_config("debug", "no-flow", inputs="state")


def test_state_track_end_to_end_eval_and_refiner(state_demos, state_planner, debug_planner, tmp_path):
    cfg = EvalConfig(
        method="vlash",
        planner=state_planner,
        tasks=("conveyor_pick",),
        episodes=1,
        delays=(0, 3),
        execute=0,
        out=tmp_path / "eval",
    )
    results = json.loads((evaluate.run(cfg) / "results.json").read_text())
    rows = {r["delay"]: r for r in results["episodes"]}
    # K = max(d, 1): at delay 0 a chunk per step; at delay 3, one every 3 steps (after the first).
    assert rows[0]["chunks"] == rows[0]["steps"]
    assert abs(rows[3]["chunks"] - rows[3]["steps"] / 3) <= 2
    assert results["execute"] == 0

    out = tmp_path / "refiner"
    rcfg = refiner_config(
        "debug",
        "rl",
        "state",
        planner=state_planner,
        demos=state_demos,
        tasks=("conveyor_pick",),
        out=out,
        method="dsdyn-no-refiner",
        delay=1,
        execute=1,
    )
    train_refiner.run(rcfg)
    assert default_inputs(state_planner) == "state"  # what a refiner on it reads unless told
    saved = json.loads((out / "model" / "config.json").read_text())
    assert saved["inputs"] == "state" and saved["cameras"] == [] and saved["state_dim"] == 16 + OBJECT_DIM
    eval_cfg = replace(cfg, method="dsdyn-rl", refiner=out, delays=(1,), out=tmp_path / "eval_dsdyn")
    row = json.loads((evaluate.run(eval_cfg) / "results.json").read_text())["episodes"][0]
    assert "residual_under_80" in row  # the refiner acted on every step

    with pytest.raises(DsdynError, match="--inputs state"):
        train_refiner.run(replace(rcfg, model=refiner_config("debug").model, out=tmp_path / "r2"))
    with pytest.raises(DsdynError, match="--inputs images"):
        train_refiner.run(replace(rcfg, planner=debug_planner, out=tmp_path / "r3"))
    for folder in ("r2", "r3"):
        assert not (tmp_path / folder).exists()


def test_a_td3_refiner_on_state_runs_labels_only_what_it_is_told_and_holds_decisions(
    state_demos, state_planner, tmp_path
):
    """A td3 run on state: with --no-demo-labels no demonstration row is an anchor target, online rows
    carry no label without --success-labels; two runs of one seed give the same weights; held
    decisions make a row per decision."""
    from dsdyn.io.checkpoints import load_refiner
    from dsdyn.io.replay import ReplayBuffer
    from dsdyn.models.refiner import Refiner

    rcfg = refiner_config(
        "debug",
        "rl",
        "state",
        rlpd={"algorithm": "td3", "n_step": 3, "residual_penalty": 1.0, "bc_weight": 1.0},
        planner=state_planner,
        demos=state_demos,
        tasks=("conveyor_pick",),
        out=tmp_path / "r",
        method="dsdyn-no-refiner",
        delay=1,
        execute=1,
        demo_labels=False,
    )
    out = train_refiner.run(rcfg)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["rlpd"]["algorithm"] == "td3"
    buf = ReplayBuffer(400, (0, 32, 32, 3), 16 + OBJECT_DIM, 8)
    buf.load(out / "resume" / "online.npz")
    assert len(buf) >= rcfg.env_steps and np.isnan(buf.label[: buf.size]).all()
    policy = train_refiner._planner_policy(rcfg)
    demos = train_refiner.offline_buffer(rcfg, Refiner(rcfg.model), policy)
    assert np.isnan(demos.label[: demos.size]).all()  # --no-demo-labels
    with_labels = train_refiner.offline_buffer(replace(rcfg, demo_labels=True), Refiner(rcfg.model), policy)
    rows = with_labels.valid[: with_labels.size]
    assert np.allclose(with_labels.label[: with_labels.size][rows], with_labels.u[: with_labels.size][rows])
    rerun = train_refiner.run(replace(rcfg, out=tmp_path / "again"))
    a, b = load_refiner(out)[0].state_dict(), load_refiner(rerun)[0].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # one seed, one result

    # Held decisions: a row per decision, online and in the demonstrations alike.
    held = replace(rcfg, model=replace(rcfg.model, act_every=3), out=tmp_path / "held")
    every_step = train_refiner.offline_buffer(rcfg, Refiner(rcfg.model), policy)
    per_decision = train_refiner.offline_buffer(held, Refiner(held.model), policy)
    demos = every_step.size - len(every_step)  # each demonstration adds one row beyond its transitions
    steps = len(every_step)
    assert steps / 3 <= len(per_decision) <= steps / 3 + demos
    train_refiner.run(held)
    buf.load(tmp_path / "held" / "resume" / "online.npz")
    taken = json.loads((tmp_path / "held" / "resume" / "state.json").read_text())["env_steps"]
    episodes = buf.size - len(buf)
    assert taken / 3 - episodes <= len(buf) <= taken / 3 + episodes  # one transition per decision


def test_state_refiner_encoder_reads_objects():
    from dsdyn.models.refiner import Refiner

    model = Refiner(refiner_config("debug", "rl", "state").model)
    images = torch.zeros(2, 0, 32, 32, 3, dtype=torch.uint8)
    state = torch.randn(2, 16 + OBJECT_DIM)
    feats = model.encoder(images, state)
    moved = state.clone()
    moved[:, 16 + 11] += 1.0  # the first body's relative x
    assert not torch.allclose(feats, model.encoder(images, moved))


def test_profile_of_a_state_planner_times_no_image_parts(state_planner, tmp_path):
    from dsdyn.configs.profile import ProfileConfig
    from dsdyn.stages import profile

    out = profile.run(ProfileConfig(planner=state_planner, iters=6, warmup=2, out=tmp_path / "prof"))
    modules = json.loads((out / "profile.json").read_text())["modules"]
    assert "planner_total" in modules and "action_decoding" in modules
    assert "rgb_encoder" not in modules and "flow_encoder" not in modules


def test_object_state_perturbations_move_positions_only_and_are_refused_where_unread(
    state_planner, debug_planner
):
    from dsdyn.flow.perturb import parse_perturbation

    obs = {"privileged": np.arange(20, dtype=np.float32), "front": np.zeros((4, 4, 3), np.uint8)}
    noise, bias = parse_perturbation("object-noise=0.05", seed=3), parse_perturbation("object-bias", seed=3)
    a, b = (noise.observe(obs, (), t)["privileged"].reshape(2, 10) for t in (0, 1))
    base = obs["privileged"].reshape(2, 10)
    assert np.all(a[:, 3:] == base[:, 3:]) and not np.allclose(a[:, :3], base[:, :3])  # positions only
    assert not np.allclose(a, b) and np.array_equal(a, noise.observe(obs, (), 0)["privileged"].reshape(2, 10))
    assert np.array_equal(bias.observe(obs, (), 0)["privileged"], bias.observe(obs, (), 9)["privileged"])
    assert 0.005 < np.abs(bias.observe(obs, (), 0)["privileged"] - obs["privileged"]).max() < 0.1
    with pytest.raises(DsdynError, match="standard deviation in metres"):
        parse_perturbation("object-noise=-0.01")
    with pytest.raises(DsdynError, match="does not read .*object state"):
        evaluate.check_method(EvalConfig(method="vlash", planner=state_planner, perturb="blink"))
    with pytest.raises(DsdynError, match="does not read .*camera images"):
        evaluate.check_method(
            EvalConfig(
                method="dsdyn-no-refiner",
                planner=debug_planner,
                execute=3,
                delays=(0,),
                perturb="object-bias",
            )
        )
    with pytest.raises(DsdynError, match="names a camera .* does not read"):
        evaluate.check_method(
            EvalConfig(
                method="dsdyn-no-refiner", planner=debug_planner, execute=3, delays=(0,), perturb="blink@side"
            )
        )
    with pytest.raises(DsdynError, match="--auto-exposure restores the light .* image planner"):
        evaluate.check_method(EvalConfig(method="vlash", planner=state_planner, auto_exposure=True))


def _drift(folder, task="conveyor_pick", index=0):
    """How far an episode's commanded state strays from the sum of its recorded labels, per step:
    zero where the expert's (recorded) action was executed, larger where the policy's was."""
    from dsdyn.dynbench import spec as S
    from dsdyn.io import read_episode

    ep = read_episode(folder / f"{task}/episode_{index:06d}.mcap", images=False)
    labelled = np.clip(
        ep.state["qtarget"][:-1] + np.clip(ep.actions[:-1, :7], S.ACTION_LOW[:7], S.ACTION_HIGH[:7]),
        S.JOINT_LOWER,
        S.JOINT_UPPER,
    )
    return np.abs(ep.state["qtarget"][1:] - labelled).max(1), ep


def test_dagger_records_the_policys_states_with_the_experts_labels(state_demos, state_planner, tmp_path):
    """generate-demos --policy: with beta 1 the expert drives every step (the episode is the plain
    demonstration, step for step); with beta 0 the policy drives, the labels stay the expert's (the
    commanded state no longer follows them), and training reads the episodes even where they failed."""
    from dsdyn.io.planner_data import PlannerData

    base = GenerateDemosConfig(tasks=("conveyor_pick",), episodes=2, seed=5, cameras=(), action_noise=0.0)
    plain = generate_demos.run(replace(base, out=tmp_path / "plain"))
    expert = generate_demos.run(replace(base, out=tmp_path / "b1", policy=state_planner, beta=1.0))
    policy = generate_demos.run(replace(base, out=tmp_path / "b0", policy=state_planner, beta=0.0))

    drift, ep = _drift(expert)
    plain_drift, plain_ep = _drift(plain)
    assert drift.max() < 1e-6 and np.array_equal(ep.actions, plain_ep.actions)
    drift, ep = _drift(policy)
    assert (drift > 1e-3).mean() > 0.5, "the policy's actions were not the ones executed"
    assert ep.meta["driver"] == {"method": "dsdyn-no-refiner", "beta": 0.0}

    manifest = json.loads((policy / "manifest.json").read_text())
    assert all(e["driver"] == "policy" for e in manifest["episodes"])
    [record] = manifest["inputs"]
    assert record["kind"] == "policy" and len(record["model.safetensors_sha256"]) == 64
    assert not all(e["success"] for e in manifest["episodes"]), "a 6-step planner succeeded?"
    data = PlannerData.from_demos((policy,))
    assert len(data.episodes) == 2, "DAgger episodes are training data, failed or not"


def test_dagger_refuses_a_policy_it_cannot_run(state_planner, debug_planner, tmp_path):
    """A planner whose cameras are not recorded, a method that is not its planner alone, a beta that
    is not a probability, an execution horizon past its chunk: refused before anything is written."""
    base = GenerateDemosConfig(tasks=("conveyor_pick",), episodes=1, cameras=())
    with pytest.raises(DsdynError, match="--cameras front,wrist"):
        generate_demos.run(replace(base, out=tmp_path / "a", policy=debug_planner))
    with pytest.raises(DsdynError, match="does not run"):
        generate_demos.run(replace(base, out=tmp_path / "b", policy=state_planner, method="dsdyn"))
    with pytest.raises(DsdynError, match="beta"):
        generate_demos.run(replace(base, out=tmp_path / "c", policy=state_planner, beta=1.5))
    with pytest.raises(DsdynError, match="--execute takes 0..8"):
        generate_demos.run(replace(base, out=tmp_path / "d", policy=state_planner, execute=9))
    assert not any((tmp_path / n).exists() for n in "abcd")


def test_a_velocity_blind_planner_reads_where_objects_are_but_not_how_they_move(
    state_demos, state_planner, tmp_path
):
    """The certificate's blind planner (benchmarks/motion_certificate.sh): the objects' velocities leave
    its chunk unchanged, their positions do not; the planner that reads them answers to both."""
    cfg = planner_config(
        "debug", "full", inputs="state", object_velocities=False, horizon=12,
        data=(state_demos,), out=tmp_path / "blind", steps=6,
    )  # fmt: skip
    blind = PlannerPolicy(*load_planner(train_planner.run(cfg)))
    seeing = PlannerPolicy(*load_planner(state_planner))
    assert not blind.model.cfg.object_velocities and blind.model.cfg.horizon == 12
    obs, _ = DynBenchEnv("rolling_ball", cameras=()).reset(seed=0)
    faster, moved = obs["privileged"].copy(), obs["privileged"].copy()
    faster[7:10] *= 3.0
    moved[:3] += [0.05, 0.05, 0.0]

    def chunk(policy, privileged):
        policy.generator.manual_seed(0)
        return policy.infer(dict(obs, privileged=privileged))["actions"]

    assert chunk(blind, obs["privileged"]).shape == (12, 8)
    np.testing.assert_array_equal(chunk(blind, obs["privileged"]), chunk(blind, faster))
    assert not np.allclose(chunk(blind, obs["privileged"]), chunk(blind, moved))
    assert not np.allclose(chunk(seeing, obs["privileged"]), chunk(seeing, faster))
    with pytest.raises(DsdynError, match="--no-object-velocities"):
        planner_config("debug", "full", object_velocities=False)
    with pytest.raises(DsdynError, match="--horizon"):
        planner_config("debug", "full", inputs="state", horizon=0)
