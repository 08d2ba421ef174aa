"""benchmarks/dynbench_table.py on a made-up eval folder: paired differences, robustness, and the compact
outcome rows that let a later run pair with a committed one."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from dsdyn.io.reports import paired_difference

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def table():
    spec = importlib.util.spec_from_file_location("dynbench_table", ROOT / "benchmarks" / "dynbench_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def episodes(successes: dict[tuple[str, int, int], bool]) -> list[dict]:
    return [
        {"task": t, "seed": s, "delay": d, "success": ok, "milestone": ok}
        for (t, s, d), ok in successes.items()
    ]


def write_run(folder: Path, rows: list[dict]) -> None:
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"summary": {}, "episodes": rows}))


def test_summary_pairs_methods_and_keeps_outcomes(table, tmp_path, monkeypatch):
    keys = [(t, s, d) for t in ("conveyor_pick", "rolling_can") for s in range(4) for d in (0, 2)]
    ref = {k: k[1] % 2 == 0 for k in keys}  # half succeed
    better = {k: ok or k[2] == 2 for k, ok in ref.items()}  # and every delay-2 episode too
    blink = {k: False for k in keys if k[2] == 2}
    out, res = tmp_path / "out", tmp_path / "res"
    write_run(out / "dsdyn-no-refiner", episodes(ref))
    write_run(out / "dsdyn-no-flow", episodes(better))  # vlash's earlier name: read as vlash
    write_run(out / "robust" / "dsdyn-no-flow" / "blink", episodes(blink))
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
    future = summary["refiner_gain"]["dsdyn_minus_dsdyn-no-future-rl"]  # both refined: the paper's ablation
    assert future["mean"] == pytest.approx(4 / 16) and "- dsdyn minus dsdyn-no-future-rl: +25.0" in md

    compact = json.loads((res / "methods" / "vlash.json").read_text())
    assert "episodes" not in compact
    cols = compact["outcomes"]["columns"]
    rows = [dict(zip(cols, row)) for row in compact["outcomes"]["rows"]]
    assert paired_difference(rows, episodes(ref)) == paired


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
