"""eval: methods against checkpoints, results and reports, workers, resume, seed hygiene."""

import copy
import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from dsdyn.cli import app
from dsdyn.configs.evaluate import EvalConfig
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import sha256_file
from dsdyn.io.plots import method_style, pyplot, save_figure
from dsdyn.io.reports import paired_difference, row_labels, wilson, write_report
from dsdyn.io.video import BAR
from dsdyn.runtime.methods import METHODS
from dsdyn.stages import evaluate

runner = CliRunner()


def test_wilson_interval_known_values():
    low, high = wilson(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-3) and high == pytest.approx(0.7634, abs=1e-3)
    assert wilson(0, 20)[0] == 0 and wilson(20, 20)[1] == 1


def test_paired_difference_compares_only_the_episodes_both_evaluations_ran():
    """Same (task, seed, delay) only: an extra episode on one side is left out, a delay filter
    applies, and two evaluations with nothing in common are refused rather than compared."""

    def row(seed, success, delay=0, task="rolling_ball"):
        return {"task": task, "seed": seed, "delay": delay, "success": success}

    new = [row(0, True), row(1, True), row(2, False), row(3, True), row(9, True), row(0, False, delay=2)]
    old = [row(0, False), row(1, True), row(2, False), row(3, False), row(0, True, delay=2)]
    at0 = paired_difference(new, old, delay=0)
    assert at0["pairs"] == 4 and at0["mean"] == pytest.approx(0.5)
    assert at0["ci95"][0] < 0.5 < at0["ci95"][1]
    both = paired_difference(new, old)
    assert both["pairs"] == 5 and both["mean"] == pytest.approx((2 - 1) / 5)
    with pytest.raises(ValueError, match="not paired"):
        paired_difference(new, [row(0, True, task="green_ball")])


def test_every_method_has_its_own_look_and_the_papers_name(tmp_path):
    """The delay plot draws up to 14 methods: no two share a colour and marker, each legend says the
    paper's name, and a figure that fails to save leaves no PNG behind."""
    styles = {m: method_style(m) for m in METHODS}
    assert len({(s["color"], s["marker"]) for s in styles.values()}) == len(METHODS)
    assert len({s["color"] for s in styles.values()}) == len(METHODS)
    assert styles["pi05"]["label"] == "PI0.5 (sync)" and styles["dsdyn-no-refiner"]["label"] == "w/o Refiner"
    assert all(m.label for m in METHODS.values())
    fig, ax = pyplot().subplots()
    ax.plot([0, 1], [0, 1])
    with pytest.raises(ValueError):
        save_figure(fig, tmp_path / "a.png", dpi=-1)
    assert list(tmp_path.iterdir()) == []
    fig, ax = pyplot().subplots()
    save_figure(fig, tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_expert_eval_writes_results_report_and_plots(tmp_path):
    out = evaluate.run(
        EvalConfig(
            method="expert",
            tasks=("rolling_ball", "dynamic_drop"),
            episodes=2,
            delays=(0,),
            out=tmp_path / "e",
        )
    )
    results = json.loads((out / "results.json").read_text())
    cell = results["summary"]["rolling_ball"]["0"]
    assert cell["successes"] == 2 and cell["trials"] == 2 and cell["wilson_95"][1] == 1.0
    assert cell["seeds"] == [1_000_000, 1_000_001]
    report = (out / "report.md").read_text()
    assert "| expert | 100% (2/2) | 100% (2/2) | 100% |" in report
    assert (out / "success_vs_delay.png").stat().st_size > 1000 and (out / "manifest.json").exists()


def test_the_expert_reaches_every_tasks_milestone_and_the_report_counts_it(tmp_path):
    """Each task's first-stage term exists and is reached on the way to success; results written
    before the milestone was recorded are left out of its table."""
    out = evaluate.run(
        EvalConfig(method="expert", tasks=("all",), episodes=1, delays=(0,), out=tmp_path / "m", workers=2)
    )
    results = json.loads((out / "results.json").read_text())
    assert all(r["success"] and r["milestone"] for r in results["episodes"]) and len(results["episodes"]) == 9
    assert all(c["0"]["milestone_rate"] == 1.0 for c in results["summary"].values())
    report = (out / "report.md").read_text()
    assert "## First stage reached" in report and "| expert | " + " | ".join(["100%"] * 10) + " |" in report
    older = copy.deepcopy(results) | {"method": "older"}
    for cells in older["summary"].values():
        del cells["0"]["milestone_rate"]
    write_report([older, results], tmp_path)
    table = (tmp_path / "report.md").read_text().split("## First stage reached")[1]
    assert "| expert |" in table and "| older |" not in table


def test_report_rows_of_one_method_are_named_by_what_sets_them_apart(tmp_path):
    """Two dsdyn runs on one planner with different refiners are rows named by their refiners'
    folders; a method that comes once keeps its name."""
    cell = {"successes": 1, "trials": 2, "success_rate": 0.5, "wilson_95": [0.1, 0.9], "seeds": [0, 1]}
    base = {"description": "d", "planner": "p/planner_full", "perturb": None, "summary": {"t": {"0": cell}}}
    runs = [
        base | {"method": "dsdyn", "refiner": "x/refiner_rl"},
        base | {"method": "dsdyn", "refiner": "x/refiner_sft-rl"},
        base | {"method": "dsdyn-no-refiner", "refiner": None},
    ]
    labels = row_labels(runs)
    assert labels == ["dsdyn (refiner refiner_rl)", "dsdyn (refiner refiner_sft-rl)", "dsdyn-no-refiner"]
    write_report(runs, tmp_path)
    report = (tmp_path / "report.md").read_text()
    assert all(f"| {label} | 50% (1/2) | 50% |" in report for label in labels)
    assert (tmp_path / "success_per_task.png").stat().st_size > 1000
    same_name = [runs[0], runs[1] | {"refiner": "y/refiner_rl"}]
    assert row_labels(same_name) == ["dsdyn (refiner x/refiner_rl)", "dsdyn (refiner y/refiner_rl)"]


def _planner_alone(planner, task: str = "conveyor_pick", **settings) -> EvalConfig:
    """The debug planner alone (dsdyn-no-refiner) on one task at K = 3."""
    return EvalConfig(method="dsdyn-no-refiner", planner=planner, tasks=(task,), execute=3, **settings)


def test_planner_eval_is_identical_for_one_and_two_workers(debug_planner, tmp_path):
    cfg = _planner_alone(debug_planner, episodes=2, delays=(0, 2))
    one = evaluate.run(replace(cfg, out=tmp_path / "one"))
    two = evaluate.run(replace(cfg, out=tmp_path / "two", workers=2))
    # one at a time: the same episodes (each has its own sampling noise; this planner has no
    # perception to batch, so stepping them side by side changes nothing, not even rounding)
    alone = evaluate.run(replace(cfg, out=tmp_path / "alone", lockstep=1))

    def rows(out):
        return [
            (r["key"], r["success"], r["steps"], r["holds"], r["milestone"])
            for r in json.loads((out / "results.json").read_text())["episodes"]
        ]

    assert rows(one) == rows(two) == rows(alone) and len(rows(one)) == 4
    assert [r[3] for r in rows(one)] == [0, 0, 2, 2]  # the delay-2 episodes wait for their first chunk


def test_resume_does_not_redo_finished_episodes(debug_planner, tmp_path, monkeypatch):
    cfg = _planner_alone(
        debug_planner, "rolling_ball", episodes=3, delays=(1,), out=tmp_path / "r", lockstep=1
    )
    real = evaluate.run_trials
    calls = []

    def flaky(args):
        calls.append([t.key for t in args[0]])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(args)

    monkeypatch.setattr(evaluate, "run_trials", flaky)
    with pytest.raises(KeyboardInterrupt):
        evaluate.run(cfg)
    assert not (tmp_path / "r/results.json").exists()
    monkeypatch.setattr(evaluate, "run_trials", real)
    out = evaluate.run(replace(cfg, resume=True))
    whole = evaluate.run(replace(cfg, out=tmp_path / "whole"))
    load = lambda p: json.loads((p / "results.json").read_text())["episodes"]  # noqa: E731
    assert [(r["key"], r["steps"]) for r in load(out)] == [(r["key"], r["steps"]) for r in load(whole)]


def test_eval_steps_the_episodes_of_one_task_and_delay_side_by_side_in_fixed_groups():
    cfg = EvalConfig(tasks=("conveyor_pick", "rolling_ball"), episodes=10, delays=(0, 2))
    trials = evaluate.plan_trials(cfg)
    groups = evaluate.trial_groups(trials, 4)
    assert [len(g) for g in groups] == [4, 3, 3] * 4  # as even as 10 divides
    assert all(len({(t.task, t.delay) for t in g}) == 1 for g in groups)
    assert sorted(t.key for g in groups for t in g) == sorted(t.key for t in trials)
    assert [len(g) for g in evaluate.trial_groups(trials, 10)] == [10] * 4
    assert evaluate.trial_groups(trials, 4) == groups  # by the trial list alone
    with pytest.raises(DsdynError, match="--lockstep"):
        evaluate.run(replace(cfg, lockstep=0))


def test_bad_method_planner_and_seeds_are_clear_errors(debug_planner, tmp_path):
    with pytest.raises(DsdynError, match="Did you mean 'dsdyn'"):
        evaluate.run(EvalConfig(method="dsdin", out=tmp_path / "a"))
    with pytest.raises(DsdynError, match="needs --planner"):
        evaluate.run(EvalConfig(method="dsdyn", out=tmp_path / "b"))
    with pytest.raises(DsdynError, match="needs a base planner.*--variant base"):
        evaluate.run(EvalConfig(method="naive", planner=debug_planner, out=tmp_path / "c"))
    with pytest.raises(DsdynError, match="no planner checkpoint"):
        evaluate.run(EvalConfig(method="dsdyn-no-refiner", planner=tmp_path / "none", out=tmp_path / "d"))
    # No split reaches below its first seed, so a seed range cannot run into the tiny dataset's demos...
    with pytest.raises(DsdynError, match="leaves the dev split"):
        evaluate.run(
            _planner_alone(debug_planner, episodes=2, delays=(0,), seed=-1_000_000 + 3, out=tmp_path / "e")
        )
    # ...and demonstrations recorded on evaluation seeds (3 and 4 here) are refused all the same.
    cfg = _planner_alone(debug_planner, episodes=2, delays=(0,), out=tmp_path / "f")
    trials = [evaluate.Trial("conveyor_pick", 0, i, seed, False) for i, seed in enumerate((3, 9))]
    with pytest.raises(DsdynError, match=r"evaluation seeds \[3\] were used for demonstrations"):
        evaluate.check_seeds(cfg, trials)
    # v0's seed 3 is another episode
    evaluate.check_seeds(cfg, [evaluate.Trial("conveyor_pick-v0", 0, 0, 3, False)])


def test_cli_lists_methods_and_combines_reports(tmp_path):
    result = runner.invoke(app, ["eval", "--list-methods"])
    assert result.exit_code == 0 and "rtc" in result.output and "dsdyn-frame-stack" in result.output
    for name in ("a", "b"):
        result = runner.invoke(
            app,
            [
                "eval",
                "--method",
                "expert",
                "--tasks",
                "rolling_can",
                "--episodes",
                "1",
                "--delay",
                "0,1",
                "--out",
                str(tmp_path / name),
            ],
        )
        assert result.exit_code == 0, result.output
    combine = [
        "eval",
        "report",
        str(tmp_path / "a"),
        str(tmp_path / "b"),
        "--out",
        str(tmp_path / "combined"),
    ]
    result = runner.invoke(app, combine)
    assert result.exit_code == 0, result.output
    report = (tmp_path / "combined/report.md").read_text()
    tables = report.split("## First stage")[0]  # two runs of one method, nothing set apart: by place
    assert tables.count("| expert #1 |") == tables.count("| expert #2 |") == 2 and "## Delay 1" in report
    manifest = json.loads((tmp_path / "combined/manifest.json").read_text())
    assert manifest["schema"] == "dsdyn.eval-report/1" and len(manifest["inputs"]) == 2
    assert manifest["inputs"][str(tmp_path / "a")] == sha256_file(tmp_path / "a/results.json")
    result = runner.invoke(app, combine[:3] + ["--out", str(tmp_path / "combined")])
    assert isinstance(result.exception, DsdynError) and "pass --overwrite" in str(result.exception)
    assert (tmp_path / "combined/report.md").read_text() == report  # refused: the old report is whole
    result = runner.invoke(app, combine[:3] + ["--out", str(tmp_path / "combined"), "--overwrite"])
    assert result.exit_code == 0 and "| expert |" in (tmp_path / "combined/report.md").read_text()  # alone
    assert len(json.loads((tmp_path / "combined/manifest.json").read_text())["inputs"]) == 1


def test_bad_delays_and_perturbations_are_refused(tmp_path):
    with pytest.raises(DsdynError, match="Valid: blink"):
        evaluate.run(EvalConfig(method="expert", perturb="fog", out=tmp_path / "a"))
    with pytest.raises(DsdynError, match="non-negative"):
        evaluate.run(EvalConfig(method="expert", delays=(-1,), out=tmp_path / "b"))
    result = runner.invoke(
        app, ["eval", "--method", "expert", "--delay", "0,x", "--out", str(tmp_path / "c")]
    )
    assert "comma-separated integers" in str(result.exception)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_record_rerun_saves_the_first_episodes(debug_planner, tmp_path):
    out = evaluate.run(
        _planner_alone(
            debug_planner, "rolling_ball", episodes=2, delays=(0,), record_rerun=1, out=tmp_path / "rec"
        )
    )
    files = sorted((out / "rerun").glob("*.rrd"))
    assert [f.name for f in files] == ["rolling_ball_d0_1000000.rrd"] and files[0].stat().st_size > 10_000

    # The 3D scene: every geom under its body once, each body's pose per step, the TCP's planned path.
    import rerun.chunk

    chunks = list(rerun.chunk.RrdReader(files[0]).stream())
    entities = {c.entity_path for c in chunks}
    assert {"/scene/link7", "/scene/hand", "/scene/ball", "/scene/plan"} <= entities
    assert any(e.startswith("/scene/hand/geom_") for e in entities)

    def series(entity: str, column: str) -> dict[int, object]:
        rows = {}
        for batch in (c.to_record_batch() for c in chunks if c.entity_path == entity):
            if column in batch.schema.names and "step" in batch.schema.names:
                rows.update(zip(batch.column("step").to_pylist(), batch.column(column).to_pylist()))
        return rows

    ball = series("/scene/ball", "Transform3D:translation")
    steps = json.loads((out / "results.json").read_text())["episodes"][0]["steps"]
    assert sorted(ball) == list(range(steps))  # a pose per control step
    assert np.linalg.norm(np.subtract(ball[steps - 1][0], ball[0][0])) > 0.05  # the ball rolled
    hand, plan = (
        series("/scene/hand", "Transform3D:translation"),
        series("/scene/plan", "LineStrips3D:strips"),
    )
    step = max(plan)
    strip = np.array(plan[step][0])
    assert len(strip) >= 2 and strip.shape[1] == 3
    assert np.linalg.norm(strip[0] - np.array(hand[step][0])) < 0.2  # the path starts at the hand


def test_a_delay_beyond_the_trained_time_shifts_is_reported(debug_planner, caplog):
    """The debug planner trains shifts 0..2: a sweep to 3 says so in one line; one to 2 says nothing."""
    cfg = EvalConfig(method="dsdyn-no-refiner", planner=debug_planner, delays=(0, 3), execute=3)
    with caplog.at_level("WARNING", logger="dsdyn.stages.evaluate"):
        evaluate.check_method(cfg)
        assert [r.getMessage() for r in caplog.records if "exceeds the time shifts" in r.getMessage()]
        caplog.clear()
        evaluate.check_method(replace(cfg, delays=(0, 2)))
        assert not caplog.records


def test_earlier_method_names_resolve_to_one_name_per_method():
    """dsdyn without flow is VLASH's policy and the SFT-refined method is dsdyn-sft: the earlier names
    still run, as the one method, in every stage's config."""
    from dsdyn.configs.deploy import DeployConfig
    from dsdyn.configs.evaluate import EvalConfig
    from dsdyn.configs.train_refiner import TrainRefinerConfig
    from dsdyn.runtime.methods import ALIASES, METHODS

    assert not set(ALIASES) & set(METHODS) and set(ALIASES.values()) <= set(METHODS)
    assert EvalConfig(method="refiner-sft").method == "dsdyn-sft"
    assert DeployConfig(method="dsdyn-no-flow").method == "vlash"
    assert TrainRefinerConfig(method="dsdyn-no-flow").method == "vlash"
    assert EvalConfig(method="naive").method == "naive"


def test_scheme_runs_the_same_planner_another_way(debug_planner, tmp_path):
    """--scheme sync executes the full planner synchronously: the robot now holds while each chunk is
    planned, the run is named METHOD@SCHEME, and a scheme that does not exist is one line."""
    from dsdyn.errors import DsdynError

    cfg = _planner_alone(debug_planner, episodes=1, delays=(2,))
    own = json.loads((evaluate.run(replace(cfg, out=tmp_path / "own")) / "results.json").read_text())
    sync = json.loads(
        (evaluate.run(replace(cfg, scheme="sync", out=tmp_path / "sync")) / "results.json").read_text()
    )
    assert own["method"] == "dsdyn-no-refiner" and sync["method"] == "dsdyn-no-refiner@sync"
    assert sync["episodes"][0]["holds"] > own["episodes"][0]["holds"]
    assert evaluate.method_of(replace(cfg, scheme="naive")).rollout is False
    with pytest.raises(DsdynError, match="unknown execution scheme 'nave'"):
        evaluate.run(replace(cfg, scheme="nave", out=tmp_path / "bad"))


def test_success_vs_delay_facets_many_methods_by_family():
    """The DynBench table's 14 methods are three panels (baselines, DSDyn and its refiners, its
    ablations), none over eight series; a few methods stay in one."""
    from dsdyn.io.reports import PANEL_SERIES, panels
    from dsdyn.runtime.methods import METHODS

    every = [{"method": m} for m in METHODS]
    split = panels(every)
    assert len(split) == 3 and all(len(p) <= PANEL_SERIES for p in split)
    assert {r["method"] for r in split[1]} == {"dsdyn", "dsdyn-rl", "dsdyn-sft", "dsdyn-no-refiner"}
    assert {r["method"] for r in split[2]} == {m for m in METHODS if m.startswith("dsdyn")} - {
        r["method"] for r in split[1]
    }
    assert panels(every[:3]) == [every[:3]]


def _decoded(path):
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return stream.codec_context.name, [f.to_ndarray(format="rgb24") for f in container.decode(stream)]


def test_video_writes_h264_mp4s_of_the_first_episodes_per_task_at_each_delay(debug_planner, tmp_path):
    cfg = _planner_alone(
        debug_planner, "rolling_ball", episodes=2, delays=(0, 2), video=2, out=tmp_path / "v"
    )
    out = evaluate.run(cfg)
    files = sorted((out / "videos").iterdir())
    assert [f.name for f in files] == ["rolling_ball_d0_1000000.mp4", "rolling_ball_d2_1000000.mp4"]
    episodes = {
        (e["delay"], e["seed"]): e for e in json.loads((out / "results.json").read_text())["episodes"]
    }
    codec, frames = _decoded(files[1])
    assert codec == "h264"
    assert len(frames) == episodes[(2, 1000000)]["steps"] + 30  # a frame a control step, then a second held
    side = 64 * 4  # 64 px panels scaled by 4: front, wrist, then their polar flow, under the caption bar
    assert frames[0].shape == (BAR + side, 4 * side, 3)
    cameras, flow = frames[20][BAR + side // 2 :, : 2 * side], frames[20][BAR + side // 2 :, 2 * side :]
    assert cameras.std() > 5 and not np.allclose(cameras, flow, atol=30)  # images, and not the same ones
    assert np.abs(frames[-1].astype(int) - frames[-2]).max() < 8  # the outcome held still at the end
    same = evaluate.run(replace(cfg, video=0, out=tmp_path / "plain"))  # filming changes no result
    plain = json.loads((same / "results.json").read_text())["episodes"]
    assert [e["success"] for e in plain] == [e["success"] for e in episodes.values()]


def test_a_policy_without_cameras_is_filmed_and_info_names_the_videos(tmp_path):
    cfg = EvalConfig(
        method="expert", tasks=("conveyor_pick",), episodes=1, delays=(0,), video=1, out=tmp_path / "e"
    )
    out = evaluate.run(cfg)
    _, frames = _decoded(out / "videos" / "conveyor_pick_d0_1000000.mp4")
    assert frames[0].shape == (BAR + 256, 512, 3)  # the two cameras, no flow
    result = CliRunner().invoke(app, ["info", str(out)])
    assert result.exit_code == 0 and "videos (mp4): 1 in" in result.output


def test_a_negative_number_of_videos_is_refused(tmp_path):
    with pytest.raises(DsdynError, match="--video and --record-rerun take a number of episodes"):
        evaluate.run(EvalConfig(method="expert", tasks=("conveyor_pick",), video=-1, out=tmp_path / "v"))
    assert not (tmp_path / "v").exists()


def test_a_video_shows_the_images_as_the_policy_saw_them(debug_planner, tmp_path):
    cfg = _planner_alone(debug_planner, "rolling_ball", episodes=1, delays=(0,), video=1)
    clean, dark = (
        _decoded(
            evaluate.run(replace(cfg, perturb=p, out=tmp_path / str(p)))
            / "videos/rolling_ball_d0_1000000.mp4"
        )[1]
        for p in (None, "low-light")
    )
    front = slice(BAR + 40, BAR + 256), slice(0, 256)  # the front camera's panel, below its caption
    ratio = dark[0][front].mean() / clean[0][front].mean()
    assert 0.25 < ratio < 0.5  # low-light scales the image by 0.35


def test_target_occlusion_reaches_what_the_policy_reads(debug_planner, tmp_path):
    """eval --perturb target-occlusion: the worker's env renders the target's pixels for it, and the
    agent's view of a step has them grey where the env's image has the target."""
    cfg = _planner_alone(debug_planner, "rolling_ball", episodes=1, delays=(0,), perturb="target-occlusion=1")
    episode, obs, _ = evaluate._begin(evaluate.Trial("rolling_ball", 0, 0, 5, False), cfg, str(tmp_path), 0)
    assert episode.env.target_masks and set(obs["target_mask"]) == set(episode.env.cameras)
    seen = episode.agent.observe(0, obs)
    cameras = [c for c in episode.agent.policy.cfg.cameras if obs["target_mask"][c].any()]
    assert cameras  # the ball is in some camera's view at the start
    for cam in cameras:
        target = obs["target_mask"][cam]
        assert np.all(seen[cam][target] == 128) and not np.all(obs[cam][target] == 128)
    clean, *_ = evaluate._begin(
        evaluate.Trial("rolling_ball", 0, 0, 5, False), replace(cfg, perturb=None), "", 1
    )
    assert not clean.env.target_masks  # no segmentation pass unless a perturbation reads it
