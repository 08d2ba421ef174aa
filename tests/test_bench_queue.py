"""benchmarks/lib.sh's stage queue: stages side by side, each once what it reads is finished."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

STAGE = """
stage() {  # stage NAME SECONDS [fail]: log its start and end, then finish its folder (or fail)
  echo "start $1 $(date +%s.%N)" >> "$LOG"
  sleep "$2"
  echo "end $1 $(date +%s.%N)" >> "$LOG"
  [ "${3:-}" != fail ] || return 1
  mkdir -p "$W/$1" && echo '{}' > "$W/$1/manifest.json"
}
"""


def run_queue(tmp_path: Path, stages: str, slots: int = 2) -> tuple[subprocess.CompletedProcess, list]:
    log = tmp_path / "log"
    script = f"source benchmarks/lib.sh\nW={tmp_path}\nLOG={log}\n{STAGE}\n{stages}\nrun_queue {slots}\n"
    proc = subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60)
    events = [line.split() for line in log.read_text().splitlines()] if log.exists() else []
    return proc, [(kind, name, float(t)) for kind, name, t in events]


def times(events: list, kind: str) -> dict[str, float]:
    return {name: t for k, name, t in events if k == kind}


def test_a_stage_starts_once_what_it_needs_is_finished_and_others_run_beside_it(tmp_path):
    proc, events = run_queue(
        tmp_path,
        "queue $W/a -- stage a 0.6\nqueue $W/b $W/a -- stage b 0.1\nqueue $W/c -- stage c 0.3\n"
        "queue $W/d -- stage d 0.1",
    )
    assert proc.returncode == 0, proc.stderr
    start, end = times(events, "start"), times(events, "end")
    assert set(start) == {"a", "b", "c", "d"}
    assert start["b"] >= end["a"]  # b read a's folder
    assert start["c"] < end["a"]  # c needs nothing: it ran beside a, before b, which waited
    assert start["d"] >= min(end["a"], end["c"])  # two slots: d waited for one
    running = max(sum(1 for n in start if start[n] <= t < end[n]) for t in start.values())
    assert running == 2


def test_one_slot_runs_the_stages_one_at_a_time_in_queue_order(tmp_path):
    proc, events = run_queue(tmp_path, "queue $W/a -- stage a 0.1\nqueue $W/c -- stage c 0.1", slots=1)
    assert proc.returncode == 0, proc.stderr
    assert [(k, n) for k, n, _ in events] == [("start", "a"), ("end", "a"), ("start", "c"), ("end", "c")]


def test_a_finished_stage_is_not_run_again(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "manifest.json").write_text("{}")
    proc, events = run_queue(tmp_path, "queue $W/a -- stage a 0.1\nqueue $W/b $W/a -- stage b 0.1")
    assert proc.returncode == 0, proc.stderr
    assert [n for k, n, _ in events if k == "start"] == ["b"]


def test_a_failed_stage_stops_what_needs_it_and_what_is_queued_after_it(tmp_path):
    proc, events = run_queue(
        tmp_path,
        "queue $W/a -- stage a 0.1 fail\nqueue $W/c -- stage c 0.5\nqueue $W/b $W/a -- stage b 0.1\n"
        "queue $W/d -- stage d 0.1",
    )
    assert proc.returncode == 1
    assert sorted(times(events, "end")) == ["a", "c"]  # c was running: it finished; b and d never started
    assert (tmp_path / "c" / "manifest.json").is_file() and not (tmp_path / "b").exists()


def test_a_stage_needing_what_no_stage_makes_is_named(tmp_path):
    proc, events = run_queue(tmp_path, "queue $W/b $W/missing -- stage b 0.1")
    assert proc.returncode == 1
    assert f"{tmp_path}/b needs {tmp_path}/missing, which no queued stage makes" in proc.stderr
    assert events == []
