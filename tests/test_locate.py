"""Front-camera keypoint labels: where the tracked bodies are in the image, and the estimate head
trained to put its keypoints there."""

import json

import mujoco
import numpy as np
import pytest
import torch

from dsdyn.configs.train_planner import planner_config
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.render import make_renderer
from dsdyn.errors import DsdynError
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.augment import shift_images
from dsdyn.models.inputs import observed_objects
from dsdyn.models.locate import N_SLOTS, SLOTS, keypoint_labels
from dsdyn.stages import train_planner
from dsdyn.stages.train_planner import Trainer


def _seen(task: str, seed: int, camera: str = "front", near: float | None = None, size: int = 64):
    """A scene's object features, and per tracked body its mask in `camera`'s image: at reset, or
    (`near`) once the expert has brought the TCP within that distance of the first body."""
    env = DynBenchEnv(task, image_size=size)
    obs, _ = env.reset(seed=seed)
    if near is not None:
        expert = env.expert()
        while np.linalg.norm(obs["privileged"][:3] - obs["ee_pos"]) > near:
            obs, *_ = env.step(env.expert_action(expert))
    renderer = make_renderer(env.model, size, size)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(env.sim.data, camera=camera, scene_option=env._scene_option)
    seg = renderer.render()
    renderer.close()
    masks = []
    for name in env.task.tracked:
        body = env.model.body(name).id
        geoms = np.flatnonzero(env.model.geom_bodyid == body)
        masks.append(np.isin(seg[..., 0], geoms) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)))
    env.close()
    return observed_objects(obs)[None], masks


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean() + 0.5, ys.mean() + 0.5])


def _object_normalizer(seed: int):
    """A normaliser whose object statistics are random (so a test sees them applied)."""
    from dsdyn.models.inputs import OBJECT_DIM
    from dsdyn.models.normalizer import Normalizer

    rng = np.random.default_rng(seed)
    mean, std = rng.normal(size=OBJECT_DIM), rng.uniform(0.5, 2, OBJECT_DIM)
    return Normalizer(
        np.zeros(8), np.ones(8), np.zeros(8), np.ones(8), mean.astype(np.float32), std.astype(np.float32)
    )


def _features_at(model, labels: np.ndarray) -> torch.Tensor:
    """Image features (1, F) whose keypoints of each labelled camera (labels (1, cameras, N_SLOTS, 2))
    sit on the labels; everything else zero."""
    per, k = model.rgb_encoders[0].out_dim, model.cfg.keypoints
    features = torch.zeros(1, len(model.rgb_encoders) * per)
    for c in range(labels.shape[1]):
        features[0, c * per : c * per + N_SLOTS] = torch.from_numpy(labels[0, c, :, 0])
        features[0, c * per + k : c * per + k + N_SLOTS] = torch.from_numpy(labels[0, c, :, 1])
    return features


@pytest.mark.parametrize("task", ["green_ball", "rolling_ball"])
def test_a_ball_is_labelled_where_the_front_camera_draws_it(task):
    objects, masks = _seen(task, seed=3)
    labels, mask = keypoint_labels(objects, [task], 64)
    for j, slot in enumerate(SLOTS[task]):
        assert masks[j].sum() >= 8  # in view
        pixel = (labels[0, 0, slot] + 1) * 32
        assert np.linalg.norm(pixel - _centroid(masks[j])) < 1.0  # a sphere's centre is its centroid
        assert mask[0, 0, slot]
    others = np.setdiff1d(np.arange(N_SLOTS), SLOTS[task])
    assert not mask[0, 0, others].any() and not labels[0, 0, others].any()  # another task's slots stay empty


def test_the_wrist_camera_labels_follow_the_hand():
    """Near the grasp the wrist camera sees the ball large: its label, from the hand's pose by forward
    kinematics of the measured joints, is where the wrist camera draws it."""
    objects, masks = _seen("rolling_ball", seed=3, camera="wrist", near=0.12)
    labels, mask = keypoint_labels(objects, ["rolling_ball"], 64, ("front", "wrist"))
    slot = SLOTS["rolling_ball"][0]
    assert masks[0].sum() >= 30 and mask[0, 1, slot]  # seen large by the wrist camera
    pixel = (labels[0, 1, slot] + 1) * 32
    assert np.linalg.norm(pixel - _centroid(masks[0])) < 2.0
    assert np.linalg.norm(labels[0, 1, slot] - labels[0, 0, slot]) > 0.1  # not the front camera's


def test_a_label_moves_with_the_image_shift():
    objects, masks = _seen("green_ball", seed=3)
    offsets = torch.tensor([[3, -2]])  # rows, columns
    image = torch.from_numpy(masks[0][None, None, ..., None].astype(np.float32))  # (1, 1, S, S, 1)
    shifted = shift_images(image, offsets)[0, 0, ..., 0].numpy() > 0.5
    labels, _ = keypoint_labels(objects, ["green_ball"], 64, ("front",), offsets.numpy()[:, None])
    pixel = (labels[0, 0, SLOTS["green_ball"][0]] + 1) * 32
    assert np.linalg.norm(pixel - _centroid(shifted)) < 1.0
    assert np.linalg.norm(pixel - _centroid(masks[0])) > 3.0  # it did move


def test_a_body_out_of_view_is_not_trained():
    objects, _ = _seen("green_ball", seed=3)
    far = objects.copy()
    far[0, 11:14] += np.array([0.0, 3.0, 0.0], np.float32)  # the green ball 3 m to the side
    _, mask = keypoint_labels(far, ["green_ball"], 64)
    green, red = SLOTS["green_ball"]
    assert not mask[0, 0, green] and mask[0, 0, red]


def test_keypoint_supervision_pulls_the_front_keypoints_onto_the_bodies(debug_planner_cfg, tmp_path):
    c = debug_planner_cfg
    cfg = planner_config(
        "debug", head="estimate", data=c.data, cache_dir=c.cache_dir, out=tmp_path / "kp",
        perception_steps=120, perception_batch=16, steps=1, lr=3e-3, val_fraction=0, eval_every=1000,
        keypoint_weight=1.0, keypoint_cameras=("front", "wrist"), geometry="prior-wrist",
    )  # fmt: skip

    def distance(model, trainer) -> float:  # mean pixels from the trained slots' keypoints to their labels
        rows = np.arange(0, len(trainer.data.state), 7)
        b = trainer.batch(rows, np.zeros(len(rows), int))
        with torch.no_grad():
            points = model.keypoints(model.encode_images(b.rgb, b.motion), "front")
        n = min(points.shape[1], N_SLOTS)
        d = ((points[:, :n] - b.keypoints[:, 0, :n]) * 32).norm(dim=-1)
        return float(d[b.keypoint_mask[:, 0, :n]].mean())

    trainer = Trainer(cfg, train_planner._open_data(cfg, 0, 1), 0, 1)
    rows = np.arange(len(trainer.data.state))
    before, target_before = distance(trainer.model, trainer), trainer.keypoint_errors(rows)
    heights = trainer.model.slot_height.clone()  # conveyor_pick's cube, dynamic_drop's cube and container
    assert (heights[:3] != 0).all() and heights[3] == 0  # dynamic_stack is not in the data
    out = train_planner.run(cfg)
    trainer.model, _ = load_planner(out)
    after, target_after = distance(trainer.model, trainer), trainer.keypoint_errors(rows)
    assert after < 0.5 * before, (before, after)
    # The moving target's own keypoint, as train-planner reports it while perceiving.
    assert target_after["target_keypoint_err_px"] < 0.5 * target_before["target_keypoint_err_px"]
    wrist = "target_wrist_keypoint_err_px"
    assert target_after[wrist] < 0.7 * target_before[wrist], (target_before, target_after)
    assert json.loads((out / "config.json").read_text())["keypoint_weight"] == 1.0
    # The geometric slots' camera and heights travel with the checkpoint.
    assert trainer.model.camera_focal.item() > 1 and torch.equal(trainer.model.slot_height, heights)
    # The prior's choice of slot is trained onto each task's own: right on (almost) every frame.
    b = trainer.batch(rows, np.zeros(len(rows), int))
    with torch.no_grad():
        features = trainer.model.encode_images(b.rgb, b.motion)
        chosen = trainer.model.slot_logits(trainer.model.select(features, b.objects[:, :11])).argmax(-1)
    keep = b.slots >= 0
    assert keep.sum() > len(rows) and (chosen[keep] == b.slots[keep]).float().mean() > 0.95
    assert torch.equal(trainer.model.objects_mean, torch.as_tensor(trainer.normalizer.objects_mean))


def test_keypoint_weight_is_for_the_estimate_head():
    with pytest.raises(DsdynError, match="--keypoint-weight must be 0 or more"):
        planner_config("debug", head="estimate", keypoint_weight=-1.0)
    with pytest.raises(DsdynError, match="--keypoint-cameras side: not a camera of the planner"):
        planner_config("debug", head="estimate", keypoint_weight=0.1, keypoint_cameras=("front", "side"))
    with pytest.raises(DsdynError, match="use it with --head estimate"):
        planner_config("debug", head="transformer", keypoint_weight=1.0)


def test_a_keypoint_on_its_body_and_plane_gives_the_body_back():
    """The geometric slots invert the labels: a front keypoint where the camera draws the body, cut
    with the plane at its height, is the body's world position."""
    from dsdyn.models.inputs import OBJECT_DIM
    from dsdyn.models.locate import fit_geometry
    from dsdyn.models.planner import PlannerConfig, build_planner

    cfg = PlannerConfig(
        head="estimate",
        variant="base",
        object_dim=OBJECT_DIM,
        conv_width=8,
        keypoints=16,
        geometric_slots=N_SLOTS,
        aux_dim=0,
    )
    model = build_planner(cfg)
    objects, _ = _seen("green_ball", seed=3)
    fit_geometry(model, objects, ["green_ball"])  # one frame: its heights are the slots' heights
    labels, _ = keypoint_labels(objects, ["green_ball"], cfg.image_size)
    features = _features_at(model, labels)
    points = model.plane_points(features)[0].numpy()
    for j, slot in enumerate(SLOTS["green_ball"]):
        world = objects[0, 11 + 10 * j : 14 + 10 * j] + objects[0, 8:11]
        assert np.abs(points[slot] - world).max() < 1e-3
    assert model.estimate(features, torch.zeros(1, 11)).shape == (1, OBJECT_DIM)
    # Without geometric slots the weights are what they were before them (older checkpoints load).
    plain = build_planner(PlannerConfig(**{**cfg.__dict__, "geometric_slots": 0})).state_dict()
    assert not any(k.startswith(("camera_", "slot_height")) for k in plain)
    with pytest.raises(DsdynError, match="geometry reads the estimate head"):
        planner_config("debug", head="transformer", geometry="features")
    features = planner_config("debug", head="estimate", geometry="features").model
    assert features.geometric_slots == 4 and features.geometric_prior == 0  # the debug preset's keypoints


def test_the_geometric_prior_is_the_chosen_plane_point_relative_to_the_tcp():
    """With the estimator's correction at zero and the slot choice sure, a body's estimated position
    (normalised, relative to the TCP) is its slot's plane point minus the TCP."""
    from dsdyn.models.inputs import OBJECT_DIM
    from dsdyn.models.locate import fit_geometry, slot_targets
    from dsdyn.models.planner import PlannerConfig, build_planner

    cfg = PlannerConfig(
        head="estimate", variant="base", object_dim=OBJECT_DIM, conv_width=8, keypoints=16,
        geometric_slots=N_SLOTS, geometric_prior=2, aux_dim=0,
    )  # fmt: skip
    model = build_planner(cfg)
    objects, _ = _seen("green_ball", seed=3)
    norm = _object_normalizer(seed=0)
    fit_geometry(model, objects, ["green_ball"], norm)
    labels, _ = keypoint_labels(objects, ["green_ball"], cfg.image_size)
    features = _features_at(model, labels)
    slots = slot_targets(["green_ball"], 2, N_SLOTS)[0]
    assert list(slots) == list(SLOTS["green_ball"])
    with torch.no_grad():
        model.estimator[-1].weight.zero_()
        model.estimator[-1].bias.zero_()
        model.selector[-1].weight.zero_()
        model.selector[-1].bias.zero_()
        model.selector[-1].bias.view(2, N_SLOTS)[[0, 1], slots] = 50.0
    proprio = norm.objects(torch.from_numpy(objects))[:, :11]
    est = model.estimate(features, proprio)[0].detach().numpy() * norm.objects_std + norm.objects_mean
    for j in range(2):
        at = slice(11 + 10 * j, 14 + 10 * j)
        assert np.abs(est[at] - objects[0, at]).max() < 1e-3
    # A correction moves the positions; without it (geometric_correction False) they are the prior's.
    with torch.no_grad():
        model.estimator[-1].bias.fill_(1.0)
    moved = model.estimate(features, proprio)[0].detach().numpy() * norm.objects_std + norm.objects_mean
    model.cfg = PlannerConfig(**{**cfg.__dict__, "geometric_correction": False})
    prior = model.estimate(features, proprio)[0].detach().numpy() * norm.objects_std + norm.objects_mean
    assert np.abs(moved[11:14] - objects[0, 11:14]).max() > 0.1
    assert (
        np.abs(prior[11:14] - objects[0, 11:14]).max() < 1e-3
        and np.abs(prior[21:24] - objects[0, 21:24]).max() < 1e-3
    )
    with pytest.raises(ValueError, match="needs geometric_slots"):
        build_planner(PlannerConfig(**{**cfg.__dict__, "geometric_slots": 0}))
    assert planner_config("debug", head="estimate", geometry="prior").model.geometric_prior == 2
    with pytest.raises(DsdynError, match="unknown geometry 'plane'"):
        planner_config("debug", head="estimate", geometry="plane")


def test_a_wrist_keypoint_on_its_body_gives_the_body_back_through_forward_kinematics():
    """Near the grasp: the wrist camera, placed by the planner's own forward kinematics of the
    measured joints, turns a keypoint where MuJoCo draws the body back into the body's position."""
    from dsdyn.models.inputs import OBJECT_DIM
    from dsdyn.models.locate import fit_geometry
    from dsdyn.models.planner import PlannerConfig, build_planner

    cfg = PlannerConfig(
        head="estimate", variant="base", object_dim=OBJECT_DIM, conv_width=8, keypoints=16,
        geometric_slots=N_SLOTS, geometric_prior=2, geometric_wrist=True, aux_dim=0,
    )  # fmt: skip
    model = build_planner(cfg)
    objects, _ = _seen("conveyor_pick", seed=1, near=0.12)
    norm = _object_normalizer(seed=1)
    fit_geometry(model, objects, ["conveyor_pick"], norm)
    labels, seen = keypoint_labels(objects, ["conveyor_pick"], cfg.image_size, ("front", "wrist"))
    slot = SLOTS["conveyor_pick"][0]
    assert seen[0, 1, slot]  # the cube is in the wrist camera's view
    features = _features_at(model, labels)
    proprio = norm.objects(torch.from_numpy(objects))[:, :11]
    points = model.plane_points(features, proprio)[0].detach().numpy()
    world = objects[0, 11:14] + objects[0, 8:11]
    assert points.shape == (2 * N_SLOTS, 3)
    assert np.abs(points[slot] - world).max() < 2e-3  # the front camera's
    assert np.abs(points[N_SLOTS + slot] - world).max() < 2e-3  # the wrist camera's, through FK
    assert model.estimate(features, proprio).shape == (1, OBJECT_DIM)
    with pytest.raises(ValueError, match="needs geometric_slots and a wrist camera"):
        build_planner(PlannerConfig(**{**cfg.__dict__, "cameras": ("front",)}))
    assert planner_config("debug", head="estimate", geometry="prior-wrist").model.geometric_wrist
