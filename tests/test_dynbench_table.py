"""benchmarks/dynbench_table.py on made-up eval folders: paired differences, robustness, the compact
outcome rows that let a later run pair with a committed one, and a table made by two runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from dsdyn.io.reports import paired_difference


@pytest.fixture(scope="module")
def table(script):
    return script("dynbench_table")


def episodes(successes: dict[tuple[str, int, int], bool]) -> list[dict]:
    return [
        {"task": t, "seed": s, "delay": d, "success": ok, "milestone": ok}
        for (t, s, d), ok in successes.items()
    ]


def write_run(
    folder: Path, rows: list[dict], planner: str = "aaaa", commit: str = "1234567abc", **settings
) -> None:
    """A finished eval run as dsdyn eval leaves it: results.json (with `settings`, e.g. auto_exposure),
    then manifest.json (the planner's hash)."""
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"summary": {}, "episodes": rows} | settings))
    manifest = {
        "git_revision": commit,
        "created": "2026-12-22T09:00:00+00:00",
        "inputs": {"planner": planner},
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))


def test_summary_pairs_methods_and_keeps_outcomes(table, tmp_path, monkeypatch):
    keys = [(t, s, d) for t in ("conveyor_pick", "rolling_can") for s in range(4) for d in (0, 2)]
    ref = {k: k[1] % 2 == 0 for k in keys}  # half succeed
    better = {k: ok or k[2] == 2 for k, ok in ref.items()}  # and every delay-2 episode too
    blink = {k: False for k in keys if k[2] == 2}
    out, res = tmp_path / "out", tmp_path / "res"
    write_run(out / "dsdyn-no-refiner", episodes(ref))
    write_run(out / "dsdyn-no-flow", episodes(better))  # vlash's earlier name: read as vlash
    write_run(out / "robust" / "dsdyn-no-flow" / "blink", episodes(blink), auto_exposure=True)
    write_run(out / "dsdyn-no-future", episodes(ref))
    write_run(out / "dsdyn", episodes(ref))
    write_run(out / "dsdyn-no-future-rl", episodes({k: ok and k[2] == 0 for k, ok in ref.items()}))
    monkeypatch.setattr(sys, "argv", ["dynbench_table.py", str(out), str(res)])
    table.main()

    summary = json.loads((res / "summary.json").read_text())
    assert "dsdyn-no-flow" not in summary["table"]
    paired = summary["table"]["vlash"]["paired_vs_dsdyn-no-refiner"]
    assert paired["pairs"] == len(keys)
    assert paired["mean"] == pytest.approx(4 / 16)  # 4 delay-2 failures of the reference become successes
    assert summary["table"]["dsdyn-no-refiner"]["sweep"]["success"] == pytest.approx(0.5)
    rob = summary["robustness"]["vlash"]
    assert rob["clean"]["success"] == pytest.approx(1.0)
    assert rob["blink"]["paired_vs_clean"]["mean"] == pytest.approx(-1.0)
    gain = summary["refiner_gain"]["dsdyn-no-future-rl"]  # against its own planner alone
    assert gain["against"] == "dsdyn-no-future"
    assert gain["0"]["mean"] == 0 and gain["2"]["mean"] == pytest.approx(-0.5)  # loses d=2's successes
    md = (res / "summary.md").read_text()
    assert "| dsdyn-no-future-rl | dsdyn-no-future |" in md
    assert summary["auto_exposure"] == ["vlash"] and "read with `eval --auto-exposure`: vlash." in md
    # Four of the paper's methods: too few for its rank correlation to mean anything, so none is given
    assert "rank_correlation" not in summary and "Spearman rank correlation" not in md
    future = summary["refiner_gain"]["dsdyn_minus_dsdyn-no-future-rl"]  # both refined: the paper's ablation
    assert future["mean"] == pytest.approx(4 / 16) and "- dsdyn minus dsdyn-no-future-rl: +25.0" in md

    compact = json.loads((res / "methods" / "vlash.json").read_text())
    assert "episodes" not in compact
    cols = compact["outcomes"]["columns"]
    rows = [dict(zip(cols, row)) for row in compact["outcomes"]["rows"]]
    assert paired_difference(rows, episodes(ref)) == paired


def test_a_second_run_adds_its_rows_and_pairs_only_on_the_same_planner(table, tmp_path, monkeypatch):
    keys = [(t, s, d) for t in ("conveyor_pick", "rolling_can") for s in range(4) for d in (0, 2)]
    ref = {k: k[1] % 2 == 0 for k in keys}
    first, second, res = tmp_path / "first", tmp_path / "second", tmp_path / "res"
    write_run(first / "dsdyn-no-refiner", episodes(ref), planner="full1")
    write_run(first / "dsdyn", episodes({k: True for k in keys}), planner="full1")
    write_run(first / "dsdyn-sft", episodes(ref), planner="full1")
    write_run(
        first / "robust" / "dsdyn-no-refiner" / "blink",
        episodes({k: False for k in keys if k[2] == 2}),
        planner="full1",
    )
    (first / "timing.jsonl").write_text('{"stage": "planner_full", "seconds": 60}\n')
    write_run(first / "vlash", episodes(ref), planner="noflow1")
    (first / "vlash" / "manifest.json").unlink()
    monkeypatch.setattr(sys, "argv", ["dynbench_table.py", str(first), str(res)])
    table.main()
    summary = json.loads((res / "summary.json").read_text())
    assert "vlash" not in summary["table"]
    assert summary["refiner_gain"]["dsdyn_minus_dsdyn-sft"]["mean"] == pytest.approx(0.5)

    # the second run: another variant's row, and the refiner re-run on a planner trained again
    write_run(second / "vlash", episodes({k: True for k in keys}), planner="noflow2", commit="89abcdef00")
    write_run(second / "dsdyn", episodes({k: False for k in keys}), planner="full2")
    (second / "timing.jsonl").write_text('{"stage": "planner_no-flow", "seconds": 30, "start": 100}\n')
    monkeypatch.setattr(sys, "argv", ["dynbench_table.py", str(second), str(res)])
    table.main()
    summary = json.loads((res / "summary.json").read_text())
    assert set(summary["table"]) == {"dsdyn", "dsdyn-sft", "dsdyn-no-refiner", "vlash"}
    assert summary["table"]["dsdyn"]["sweep"]["success"] == 0  # the second run's row replaces the first's
    assert summary["table"]["vlash"]["paired_vs_dsdyn-no-refiner"]["mean"] == pytest.approx(0.5)
    # its planner alone and the SFT refiner ran on other weights: not paired with it
    assert "dsdyn" not in summary["refiner_gain"] and "dsdyn_minus_dsdyn-sft" not in summary["refiner_gain"]
    assert summary["robustness"]["dsdyn-no-refiner"]["blink"]["paired_vs_clean"]["mean"] == pytest.approx(
        -0.5
    )
    assert summary["rows"]["vlash"] == {
        "git_revision": "89abcde",
        "created": "2026-12-22T09:00:00+00:00",
        "planner_sha256": "noflow2",
        "this_run": True,
    }
    assert summary["rows"]["dsdyn-no-refiner"]["this_run"] is False
    assert summary["timing"]["stages_s"] == {"planner_full": 60, "planner_no-flow": 30}
    assert (
        summary["timing"]["groups_s"] == {"planners": 90}
        and "- planners: 1.5 min in all" in (res / "summary.md").read_text()
    )
    assert "| dsdyn-no-refiner/blink | 1234567 |" in (res / "summary.md").read_text()
    # RES keeps this run's timing rows as written (the wall time can be made again from them)
    kept = [json.loads(line) for line in (res / "timing.jsonl").read_text().splitlines()]
    assert kept == [
        {"stage": "planner_full", "seconds": 60},
        {"stage": "planner_no-flow", "seconds": 30, "start": 100},
    ]
    assert summary["timing"]["wall_s"] == 30
    assert "took 0.01 h of wall time" in (res / "summary.md").read_text()


def test_eval_compare_pairs_per_task_and_per_delay(tmp_path):
    from typer.testing import CliRunner

    from dsdyn.cli import app
    from dsdyn.io.reports import compare, comparison_table

    keys = [(t, s, d) for t in ("conveyor_pick", "rolling_can") for s in range(4) for d in (0, 2)]
    old = episodes({k: False for k in keys})
    new = episodes({k: k[2] == 2 or k[0] == "rolling_can" for k in keys})  # wins at d=2, and on rolling_can
    result = compare(new, old)
    assert result["per_delay"]["0"]["mean"] == 0.5 and result["per_delay"]["2"]["mean"] == 1.0
    assert result["per_delay"]["2"]["pairs"] == 8 and result["paired"]["mean"] == 0.75
    assert result["per_task"]["rolling_can"]["paired"]["mean"] == 1.0
    assert "d=0 +50.0" in comparison_table(result, ("new", "old"))
    write_run(tmp_path / "new", new)
    write_run(tmp_path / "old", old)
    cli = CliRunner().invoke(
        app,
        ["eval", "compare", str(tmp_path / "new"), str(tmp_path / "old"), "--out", str(tmp_path / "c.json")],
    )
    assert cli.exit_code == 0, cli.output
    assert (
        "| rolling_can |" in cli.output
        and json.loads((tmp_path / "c.json").read_text())["paired"]["mean"] == 0.75
    )
    cli = CliRunner().invoke(app, ["eval", "compare", str(tmp_path / "new"), str(tmp_path / "none")])
    assert "holds no results.json" in str(cli.exception)


def test_ranking_against_another_table_uses_the_delays_both_have(table, tmp_path, monkeypatch):
    keys = [(t, s, d) for t in ("conveyor_pick", "rolling_can") for s in range(4) for d in (0, 2)]
    out, res, other = tmp_path / "out", tmp_path / "res", tmp_path / "other"
    # three methods succeed at delay 0 in 1, 2 and 3 of 8 episodes, at delay 2 in 6, 4 and 2: over the
    # sweep in the reverse order of delay 0's
    for name, k in (("naive", 1), ("vlash", 2), ("dsdyn-no-refiner", 3)):
        wins = {
            key: 2 * key[1] + (key[0] == "rolling_can") < (k if key[2] == 0 else 8 - 2 * k) for key in keys
        }
        write_run(out / name, episodes(wins))
    other.mkdir()
    theirs = {  # the other table ran delays 0, 1 and 2, and ranks the three as this run's delay 0 does
        n: {"per_delay": {d: {"success": s} for d in ("0", "1", "2")}}
        for n, s in (("naive", 0.1), ("vlash", 0.2), ("dsdyn-no-refiner", 0.3), ("rtc", 0.9))
    }
    (other / "summary.json").write_text(json.dumps({"table": theirs}))
    monkeypatch.setattr(sys, "argv", ["dynbench_table.py", str(out), str(res), str(other)])
    table.main()
    summary = json.loads((res / "summary.json").read_text())
    got = summary["against"][str(other)]
    assert got["methods"] == ["naive", "vlash", "dsdyn-no-refiner"] and got["delays"] == ["0", "2"]
    assert got["rho"] == pytest.approx(-1.0)  # rtc, which this run lacks, does not count
    for name in ("naive", "vlash", "dsdyn-no-refiner"):  # keep delay 0 only: the same order as the other
        path = out / name / "results.json"
        rows = [e for e in json.loads(path.read_text())["episodes"] if e["delay"] == 0]
        path.write_text(json.dumps({"summary": {}, "episodes": rows}))
    table.main()
    got = json.loads((res / "summary.json").read_text())["against"][str(other)]
    assert got["delays"] == ["0"] and got["rho"] == pytest.approx(1.0)
    assert f"`{other}`: 1.00 over 3 methods at delays 0" in (res / "summary.md").read_text()
    (other / "summary.json").write_text(json.dumps({"table": {"rtc": theirs["rtc"]}}))  # no method in common
    table.main()
    assert json.loads((res / "summary.json").read_text())["against"][str(other)]["rho"] is None


def test_stages_are_grouped_by_the_part_of_the_table_they_make(table):
    names = [
        "demos_flow",
        "planner_full",
        "refiner",
        "refiner_no-future",
        "eval_expert",
        "eval_dsdyn",
        "eval_robust_vlash_blink",
    ]
    assert [table.stage_group(n) for n in names] == [
        "demonstrations and flow",
        "planners",
        "refiners",
        "refiners",
        "sweeps",
        "sweeps",
        "degraded images",
    ]


def test_wall_time_counts_stages_side_by_side_once_and_not_the_stop_between_runs(table):
    rows = [  # two stages side by side, a third after them, then a rerun an hour after a kill
        {"stage": "planner_full", "seconds": 100, "start": 0},
        {"stage": "planner_no-flow", "seconds": 60, "start": 10},
        {"stage": "refiner", "seconds": 50, "start": 90},
        {"stage": "eval_dsdyn", "seconds": 20, "start": 3740},
    ]
    assert table.busy_seconds(rows) == 140 + 20
    assert table.busy_seconds(rows[:2]) == 100
    assert table.busy_seconds([{"stage": "refiner", "seconds": 5}]) is None  # a row from before starts
    assert table.busy_seconds([]) is None


def test_goals_are_measured_on_paired_rows_and_rows_of_two_splits_make_no_table(table, tmp_path, monkeypatch):
    """The v1 goals from the rows: pi05's share of dsdyn, the flow planner against VLASH, dsdyn against
    its no-flow ablation with the refiner, future-state awareness at d = 4, dsdyn above every row; and a
    row from another split stops the summary with the split named."""
    keys = [(t, s, d) for t in ("conveyor_pick", "rolling_can") for s in range(5) for d in (0, 4)]
    out, res = tmp_path / "out", tmp_path / "res"
    v1_test = {"dynbench": ["v1"], "split": "test"}
    rows = {
        "dsdyn": {k: k[1] < 4 for k in keys},  # 80%
        "dsdyn-no-refiner": {k: k[1] < 3 for k in keys},  # 60%
        "dsdyn-no-future": {k: k[1] < 3 and k[2] == 0 for k in keys},  # loses every d = 4 success
        "vlash": {k: k[1] < 2 for k in keys},  # 40%
        "dsdyn-no-flow-refined": {k: k[1] < 4 for k in keys},  # as good as dsdyn
        "pi05": {k: k[1] < 2 and k[2] == 0 for k in keys},  # 20%
    }
    for name, successes in rows.items():
        write_run(out / name, episodes(successes), **v1_test)
    monkeypatch.setattr(sys, "argv", ["dynbench_table.py", str(out), str(res)])
    table.main()

    summary = json.loads((res / "summary.json").read_text())
    assert summary["benchmark"] == {"dynbench": "v1", "split": "test"}
    g = summary["goals"]
    assert g["pi05_share_of_dsdyn"]["mean"] == pytest.approx(0.25) and g["pi05_share_of_dsdyn"]["met"]
    assert g["flow_minus_vlash"]["mean"] == pytest.approx(0.2) and g["flow_minus_vlash"]["met"]
    assert g["dsdyn_minus_no_flow"]["mean"] == 0 and not g["dsdyn_minus_no_flow"]["met"]  # not above zero
    assert g["future_at_d4"]["mean"] == pytest.approx(0.6) and g["future_at_d4"]["pairs"] == 10
    assert g["dsdyn_above_every_row"]["mean"] == 0 and not g["dsdyn_above_every_row"]["met"]
    md = (res / "summary.md").read_text()
    assert "DynBench v1, test split." in md
    assert (
        "| dsdyn-no-refiner minus vlash over the sweep, paired | +20.0 [" in md
        and "at least +8 points | yes" in md
    )

    table_md = (res / "table.md").read_text()  # the table and its goals alone, for the docs to include
    assert table_md.startswith("DynBench v1, test split;") and "| DSDyn (`dsdyn`) |" in table_md
    assert "at least +8 points | yes" in table_md and "What made each row" not in table_md

    write_run(out / "naive", episodes(rows["pi05"]), dynbench=["v1"], split="dev")
    with pytest.raises(SystemExit, match="v1 dev: naive; v1 test: pi05, "):
        table.main()
