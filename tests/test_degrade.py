"""Degraded training images (train-planner --degrade): what a pair of frames gets, that the motion
stream is made again from the degraded frames exactly as the cache made it from the clean ones, and
that eval --perturb's conditions stay outside the training range."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from dsdyn.configs.train_planner import planner_config
from dsdyn.errors import DsdynError
from dsdyn.flow.perturb import DEFAULTS
from dsdyn.io.planner_data import PlannerData, build_cache
from dsdyn.models.degrade import DegradeRange, degrade_pairs
from dsdyn.stages.train_planner import Trainer

IDENTITY = DegradeRange(gain=(1, 1), contrast=(1, 1), flicker=0, noise=(0, 0), occlude=0)


def _trainer(cfg, variant="full", **overrides):
    cfg = replace(cfg, model=replace(cfg.model, variant=variant), image_shift=0, **overrides)
    cache = build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed)
    data = PlannerData.open(cache, aux=True)
    return Trainer(cfg, data, 0, 1), data


def test_a_pair_shares_its_occluders_but_not_its_noise():
    frames = np.full((200, 16, 16, 3), 100, np.uint8)
    spec = replace(IDENTITY, noise=(4, 4), occlude=1.0)
    now, past = degrade_pairs(frames, frames, np.random.default_rng(0), spec)
    same = (now == past).all(-1)
    assert same.any(axis=(1, 2)).all()  # every pair has an occluder, in the same place in both frames
    covered = same.mean(axis=(1, 2))
    assert 0.02 < covered.mean() < 0.5 and covered.max() <= 0.55
    assert (now[~same] != 100).mean() > 0.8  # elsewhere fresh noise in each frame


def test_light_varies_within_its_range_and_a_flicker_lights_the_two_frames_differently():
    frames = np.full((400, 8, 8, 3), 100, np.uint8)
    steady, flicker = replace(IDENTITY, gain=(0.4, 1.7)), replace(IDENTITY, gain=(0.4, 1.7), flicker=1.0)
    now, past = degrade_pairs(frames, frames, np.random.default_rng(1), steady)
    assert np.array_equal(now, past)
    level = now.mean(axis=(1, 2, 3))
    assert 40 <= level.min() < 50 and 160 < level.max() <= 170
    now, past = degrade_pairs(frames, frames, np.random.default_rng(1), flicker)
    assert (np.abs(now.astype(int) - past).mean(axis=(1, 2, 3)) > 5).mean() > 0.6


def test_eval_conditions_are_held_out_of_the_training_range():
    spec = DegradeRange()
    low, high = spec.gain
    for light in ("low-light", "high-light", "blink"):
        assert not low <= DEFAULTS[light] <= high, light
    assert spec.noise[1] < DEFAULTS["noise"]
    assert spec.occluded_area < 0.7  # the table's heaviest occlusion


@pytest.mark.parametrize("variant", ["full", "direct-flow", "frame-stack"])
def test_an_identity_degradation_makes_the_cached_motion_again(debug_planner_cfg, variant):
    """The motion of a degraded sample is computed as extract-flow computed the cache's (the flow
    between frames t - stride and t, zero before the stride; the past frame): with nothing degraded,
    the same images and motion as the clean batch."""
    trainer, data = _trainer(debug_planner_cfg, variant, degrade=1.0)
    trainer.degrade_range = IDENTITY
    rows = np.flatnonzero(data.episode == 0)[:12]  # steps 0..11: before and after the stride
    clean = trainer.batch(rows, np.zeros(len(rows), int))
    again = trainer.batch(rows, np.zeros(len(rows), int), augment=torch.Generator().manual_seed(0))
    assert torch.equal(again.rgb, clean.rgb)
    assert torch.allclose(again.motion, clean.motion, atol=0.02)
    assert clean.motion[data.step[rows] >= 4].abs().sum() > 0  # there was motion to make again


def test_a_share_of_samples_is_degraded_and_their_flow_sees_the_degraded_frames(debug_planner_cfg):
    trainer, data = _trainer(debug_planner_cfg, degrade=0.5)
    trainer.degrade_range = replace(IDENTITY, flicker=1.0, gain=(0.4, 1.7))  # light alone, unlike in pairs
    rows = np.flatnonzero(data.step >= 4)[:64]
    clean = trainer.batch(rows, np.zeros(len(rows), int))
    noisy = trainer.batch(rows, np.zeros(len(rows), int), augment=torch.Generator().manual_seed(0))
    changed = (noisy.rgb != clean.rgb).flatten(1).any(1)
    assert 16 < int(changed.sum()) < 48
    moved = (noisy.motion - clean.motion).abs().flatten(1).amax(1) > 0.05
    assert torch.equal(moved & ~changed, torch.zeros_like(moved))  # clean samples keep their motion
    assert moved[changed].float().mean() > 0.8  # a flicker between the frames is seen as motion


def test_degrade_is_refused_outside_its_range_and_on_state():
    with pytest.raises(DsdynError, match="between 0 and 1"):
        planner_config("cpu", degrade=1.5)
    with pytest.raises(DsdynError, match="image planners"):
        planner_config("cpu", inputs="state", degrade=0.5)


def test_the_default_image_planner_trains_on_degraded_images_and_the_state_planner_does_not():
    assert planner_config("cpu").degrade == 0.5 and planner_config("paper").degrade == 0.5
    assert planner_config("cpu", head="transformer").degrade == 0.0  # not measured there
    assert planner_config("cpu", inputs="state").degrade == 0.0
    assert planner_config("cpu", degrade=0.0).degrade == 0.0  # clean only, on request
