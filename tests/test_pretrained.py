"""Shipped policies (pretrained/NAME/): every one in the repository matches its manifest, loads, and makes
a chunk from a DynBench observation; a name resolves to its folder wherever a planner or refiner path
goes; and scripts/ship_policy.py makes such a folder from a trained run, whole, with its seeds."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import pytest

from dsdyn import pretrained
from dsdyn.configs.evaluate import EvalConfig, split_seeds
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import sha256_file
from dsdyn.io.checkpoints import load_planner, load_refiner
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.live_flow import PlannerInputs
from dsdyn.stages import evaluate


@pytest.mark.parametrize("name", pretrained.names())
def test_a_shipped_policy_matches_its_manifest_loads_and_plans(name):
    planner = pretrained.resolve(name, "planner")
    manifest = pretrained.check(planner)  # every file against its sha256
    assert manifest["name"] == name and all(
        (planner / f).stat().st_size <= 10 << 20 for f in manifest["files"]
    )
    policy = PlannerPolicy(*load_planner(planner))
    env = DynBenchEnv("conveyor_pick", image_size=policy.cfg.image_size)
    inputs = PlannerInputs(policy.cfg)  # the motion stream, as eval's agent computes it
    obs, _ = env.reset(seed=split_seeds("test", 0, 1)[0])
    inputs.observe(obs)
    obs, *_ = env.step(np.r_[np.zeros(7), 1.0].astype(np.float32))
    chunk = policy.infer(inputs.observe(obs))["actions"]
    assert chunk.shape == (policy.cfg.horizon, 8) and np.all(np.isfinite(chunk))
    if (pretrained.ROOT / name / "refiner").is_dir():
        refiner = pretrained.resolve(name, "refiner")
        pretrained.check(refiner)
        _, trained_with = load_refiner(refiner)
        assert trained_with["planner_sha256"] == manifest["files"]["model/model.safetensors"]


def test_shipping_a_run_keeps_its_weights_seeds_and_results(debug_planner, script, tmp_path, monkeypatch):
    """The debug planner shipped under a name: eval takes the name for the folder, scores on what the
    run was, refuses the demonstrations' seeds as for the run itself, and a changed file is one line."""
    ship = script("ship_policy", "scripts")
    first = evaluate.run(
        EvalConfig(
            method="dsdyn-no-refiner",
            planner=debug_planner,
            tasks=("conveyor_pick",),
            episodes=1,
            delays=(0,),
            execute=2,
            out=tmp_path / "eval",
        )
    )
    root = tmp_path / "pretrained"
    argv = [
        "ship_policy.py",
        "tiny",
        "--planner",
        str(debug_planner),
        "--results",
        str(first),
        "--root",
        str(root),
    ]
    monkeypatch.setattr(sys, "argv", argv)
    ship.main()
    monkeypatch.setattr(pretrained, "ROOT", root)
    assert pretrained.names() == ["tiny"]

    cfg = EvalConfig(
        method="dsdyn-no-refiner", planner="tiny", tasks=("conveyor_pick",), episodes=1, delays=(0,)
    )
    assert cfg.planner == root / "tiny" / "planner"
    shipped = root / "tiny" / "planner" / "model" / "model.safetensors"
    assert sha256_file(shipped) == sha256_file(debug_planner / "model" / "model.safetensors")
    assert evaluate.demo_seeds(cfg.planner) == evaluate.demo_seeds(debug_planner)
    again = evaluate.run(replace(cfg, execute=2, out=tmp_path / "again"))
    rows = [json.loads((f / "results.json").read_text())["episodes"] for f in (first, again)]
    assert [(e["seed"], e["success"], e["steps"]) for e in rows[0]] == [
        (e["seed"], e["success"], e["steps"]) for e in rows[1]
    ]
    kept = json.loads((root / "tiny" / "results" / "dsdyn-no-refiner.json").read_text())
    assert kept["episodes_run"] == 1 and "episodes" not in kept

    used = sorted(evaluate.demo_seeds(cfg.planner)[("conveyor_pick", "v1")])  # the tiny demos' seeds
    with pytest.raises(DsdynError, match="were used for demonstrations"):
        evaluate.check_seeds(cfg, [evaluate.Trial("conveyor_pick", 0, 0, used[0], False)])
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match="exists; pass --overwrite"):
        ship.main()
    shipped.write_bytes(shipped.read_bytes()[:-1] + b"\0")
    with pytest.raises(DsdynError, match="does not match its manifest"):
        EvalConfig(planner="tiny")
