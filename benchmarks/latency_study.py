"""The latency study's evaluations and report (run by benchmarks/latency_study.sh, after training).

Every cell is a `dsdyn eval` run (resumable) under WORK/eval/, on the same evaluation seeds for every
method (paired), TRIALS per task over the nine tasks:

- the d-sweep: success against delay d = 0..4 at K = max(d, 1) for every method of the study;
- the K x d table: DSDyn and its two ablations at K = 2, 4, 6, 8 (8: the whole chunk) next to K = max(d, 1);
- the difficulty axis: naive, VLASH and DSDyn at d = 4 with every object speed x 0.5, 1 and 2;
- the refiners' learning curves (residual DAgger and RL against RL from scratch) from their metrics.jsonl.

Writes benchmarks/results/latency_study/: results.json (every number of the report), report.md,
success_vs_delay.png, refiner_vs_scratch.png, success_vs_speed.png, timing.json.

    python benchmarks/latency_study.py WORK [--trials 8] [--extra-trials 4] [--workers 2] [--rows R,...]

The K x d and speed cells run `--extra-trials` per task (the same 12 by default);
`--rows` evaluates only those rows' sweep (to start them while refiners still train) and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

from dsdyn.configs.evaluate import SPLITS, EvalConfig
from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.plots import save_figure
from dsdyn.io.reports import paired_difference, rate
from dsdyn.stages import evaluate

RESULTS = Path(__file__).parent / "results" / "latency_study"
DELAYS = (0, 1, 2, 3, 4)
ROWS = {  # row of the paper's table: (eval method, planner, refiner)
    "Sync (pi0.5)": ("pi05", "base", None),
    "Naive async": ("naive", "base", None),
    "RTC": ("rtc", "base", None),
    # On state VLASH is DSDyn w/o Refiner: the time-shift planner given the rolled-forward state (there
    # is no flow stream to ablate). One eval run serves both rows (the same cell name).
    "VLASH": ("dsdyn-no-refiner", "full", None),
    "DSDyn w/o Future": ("dsdyn-no-future-rl", "base", "dagger_base"),
    "DSDyn w/o Refiner": ("dsdyn-no-refiner", "full", None),
    "DSDyn (SFT refiner)": ("dsdyn-sft", "full", "sft"),
    "DSDyn (RL refiner)": ("dsdyn-rl", "full", "rl"),
    "DSDyn": ("dsdyn", "full", "dagger"),
}
"""DSDyn's refiner, and w/o Future's, is train-refiner's default (DAgger); the paper's RLPD is its own row."""
REFINER_CURVES = {  # the refiners trained in environment steps, and their curves' legends
    "dagger": "residual DAgger (on the full planner; the default)",
    "rl": "residual RL (on the full planner; the paper's)",
    "scratch": "RL from scratch",
    "dagger_base": "residual DAgger (on the base planner)",
}
KXD_ROWS = ("DSDyn", "DSDyn w/o Future", "DSDyn w/o Refiner")
KXD_HORIZONS = (2, 4, 6, 8)
"""Fixed execution horizons of the K x d table beside K = max(d, 1) (the paper: every K up to 8)."""
SPEED_ROWS = ("Naive async", "VLASH", "DSDyn")
SPEEDS = (0.5, 1.0, 2.0)
PAPER = {  # the paper's Kinetix figures as the paper reports them (success at d = 0 and d = 4, points)
    "DSDyn": "about 97 from d = 0 to d = 4",
    "DSDyn w/o Future": "-11.5 at d = 4",
    "DSDyn w/o Refiner": "-10.1 at d = 4",
    "refiner vs scratch": "4.9x faster to converge, +18 points peak",
}


def cell(
    work: Path,
    row: str,
    delays: tuple[int, ...],
    execute: int,
    speed: float,
    trials: int,
    workers: int,
    split: str,
):
    """Run (or resume) one eval run on `split`'s seeds; returns its per-episode rows."""
    method, planner, refiner = ROWS[row]
    name = f"{method}_K{execute or 'auto'}_x{speed:g}"
    out = work / "eval" / name
    if not (out / "results.json").exists():
        # A cell started with more trials finishes with them (eval resumes only its own settings).
        started = (
            json.loads((out / "config.json").read_text())["episodes"] if (out / "config.json").exists() else 0
        )
        cfg = EvalConfig(
            method=method,
            planner=work / f"planner_{planner}",
            refiner=work / f"refiner_{refiner}" if refiner else None,
            tasks=tuple(TASKS),
            episodes=max(trials, started),
            delays=delays,
            execute=execute,
            speed_scale=speed,
            out=out,
            workers=workers,
            split=split,
            resume=out.exists(),
        )
        start = time.perf_counter()
        evaluate.run(cfg)
        print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)
    rows = json.loads((out / "results.json").read_text())["episodes"]
    return [r for r in rows if r["seed"] - SPLITS[split] < trials]  # the first `trials` seeds of each task


def learning_curve(folder: Path) -> dict:
    """A refiner run's success against environment steps, its peak and the steps to 90% of it."""
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines() if line]
    rows = [r for r in rows if "success_rate" in r]
    steps, success = [r["env_steps"] for r in rows], [r["success_rate"] for r in rows]
    peak = max(success)
    reach = next((s for s, v in zip(steps, success) if v >= 0.9 * peak), None) if peak > 0 else None
    return {
        "env_steps": steps,
        "success": success,
        "peak": peak,
        "steps_to_90pct_of_peak": reach,
        "episodes_per_point": rows[0].get("eval_episodes"),
    }


def extras(work: Path, m: int, w: int, horizons: tuple[int, ...], split: str) -> None:
    """The K x d and speed cells (what `main` runs after the sweep), without the report."""
    for row in KXD_ROWS:
        for k in horizons:
            cell(work, row, tuple(d for d in DELAYS if d <= k), k, 1.0, m, w, split)
    for row in SPEED_ROWS:
        for s in SPEEDS:
            if s != 1.0:
                cell(work, row, (4,), 0, s, m, w, split)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("work", type=Path)
    parser.add_argument("--trials", type=int, default=12, help="Trials per task and cell (x 9 tasks).")
    parser.add_argument("--extra-trials", type=int, default=12, help="Per task, K x d and speed cells.")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rows", default=None, help="Only these rows' d-sweep (comma-separated), no report.")
    parser.add_argument("--extras", action="store_true", help="Only the K x d and speed cells, no report.")
    parser.add_argument(
        "--horizons",
        default=",".join(map(str, KXD_HORIZONS)),
        help="Fixed K of the K x d table (2,4,6,8).",
    )
    parser.add_argument("--results", type=Path, default=RESULTS, help="Where the report goes.")
    parser.add_argument(
        "--split", choices=tuple(SPLITS), default="test", help="The evaluation seeds (eval --split)."
    )
    args = parser.parse_args()
    work, n, m, w, split = args.work, args.trials, args.extra_trials, args.workers, args.split
    given = args.horizons.split(",")
    horizons = tuple(int(k) for k in given if k.isdigit() and 1 <= int(k) <= 8)
    if len(horizons) != len(given):
        parser.error(f"--horizons takes execution horizons 1..8 (H), comma-separated, not {args.horizons!r}")
    res = args.results
    start = time.perf_counter()
    if args.rows:
        for row in args.rows.split(","):
            cell(work, row, DELAYS, 0, 1.0, n, w, split)
        return
    if args.extras:
        extras(work, m, w, horizons, split)
        return

    sweep = {row: cell(work, row, DELAYS, 0, 1.0, n, w, split) for row in ROWS}
    kxd = {
        row: {k: cell(work, row, tuple(d for d in DELAYS if d <= k), k, 1.0, m, w, split) for k in horizons}
        for row in KXD_ROWS
    }
    speed = {
        row: {s: sweep[row] if s == 1.0 else cell(work, row, (4,), 0, s, m, w, split) for s in SPEEDS}
        for row in SPEED_ROWS
    }
    eval_seconds = time.perf_counter() - start

    results = {
        "protocol": {
            "trials_per_task": n,
            "trials_per_task_kxd_and_speed": m,
            "tasks": list(TASKS),
            "delays": list(DELAYS),
            "planner_horizon": 8,
            "execution_horizon": "K = max(d, 1) unless stated",
            "seeds": "the same evaluation seeds for every method",
            "split": split,
            "vlash": "on state VLASH and DSDyn w/o Refiner are one policy (no flow stream): one run",
        },
        "sweep": {row: {str(d): rate(rows, delay=d) for d in DELAYS} for row, rows in sweep.items()},
        "per_task": {
            row: {str(d): {t: rate(rows, delay=d, task=t) for t in TASKS} for d in (0, 2, 4)}
            for row, rows in sweep.items()
        },
        "kxd": {
            row: {
                "auto": {str(d): rate(sweep[row], delay=d) for d in DELAYS},
                **{
                    str(k): {str(d): rate(rows, delay=d) for d in DELAYS if d <= k}
                    for k, rows in by_k.items()
                },
            }
            for row, by_k in kxd.items()
        },
        "speed": {
            row: {f"{s:g}": rate(rows, delay=4) for s, rows in by_s.items()} for row, by_s in speed.items()
        },
        "paired": {
            f"{a} - {b}": {str(d): paired_difference(sweep[a], sweep[b], d) for d in DELAYS}
            for a, b in (
                ("DSDyn", "DSDyn w/o Refiner"),
                ("DSDyn (SFT refiner)", "DSDyn w/o Refiner"),
                ("DSDyn (RL refiner)", "DSDyn w/o Refiner"),
                ("DSDyn", "DSDyn (RL refiner)"),
                ("DSDyn", "DSDyn w/o Future"),
                ("VLASH", "Naive async"),
            )
        },
        "refiners": {
            name: learning_curve(work / f"refiner_{name}")
            for name in REFINER_CURVES  # (sft counts gradient steps, not env steps)
            if (work / f"refiner_{name}" / "metrics.jsonl").exists()
        },
        "paper": PAPER,
    }
    timing = (
        [json.loads(line) for line in (work / "timing.jsonl").read_text().splitlines()]
        if (work / "timing.jsonl").exists()
        else []
    )
    res.mkdir(parents=True, exist_ok=True)
    (res / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    cells = [rows for rows in sweep.values()]
    cells += [rows for by_k in kxd.values() for rows in by_k.values()]
    cells += [rows for row, by_s in speed.items() for s, rows in by_s.items() if s != 1.0]
    episode_seconds = sum(r["seconds"] for rows in cells for r in rows)
    (res / "timing.json").write_text(
        json.dumps(
            {
                "stages": timing,
                "evaluation_s_this_run": round(eval_seconds),
                # from the start of latency_study.sh (this invocation: a resumed run counts from its restart)
                "wall_s_this_run": round(time.time() - float(os.environ.get("STUDY_START", time.time()))),
                "episodes": sum(len(rows) for rows in cells),
                "episode_core_seconds": round(episode_seconds),
            },
            indent=1,
        )
        + "\n"
    )
    for run in (
        "planner_full",
        "planner_base",
        *(f"refiner_{name}" for name in REFINER_CURVES),
        "refiner_sft",
    ):
        for f in ("metrics.jsonl", "curves.png", "curve.png", "manifest.json"):  # what made the numbers
            if (work / run / f).exists():
                (res / "runs" / run).mkdir(parents=True, exist_ok=True)
                shutil.copy(work / run / f, res / "runs" / run / f)
    (res / "report.md").write_text(report(results))
    plots(results, res)
    print((res / "report.md").read_text())


def _head(first: str, columns: list[str]) -> list[str]:
    """A Markdown table's header and rule."""
    return [f"| {first} | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]


def _by_delay(first: str, rows: dict[str, dict], cell) -> list[str]:
    """A Markdown table with a column per delay of DELAYS: a row per entry of `rows` (name -> delay ->
    cell), each cell written by `cell`."""
    body = [
        f"| {name} | " + " | ".join(cell(cells[str(d)]) for d in DELAYS) + " |"
        for name, cells in rows.items()
    ]
    return [*_head(first, [f"d = {d}" for d in DELAYS]), *body]


def _pct(c: dict) -> str:
    lo, hi = c["wilson_95"]
    return f"{100 * c['success']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def report(r: dict) -> str:
    n = r["protocol"]["trials_per_task"]
    lines = [
        "# Latency study on state (the paper's Kinetix protocol, on DynBench)",
        "",
        f"Planners and refiners on object state; {n} trials per task x 9 tasks per cell of the d-sweep "
        f"({r['protocol']['trials_per_task_kxd_and_speed']} per task for fixed K and other speeds), "
        f"the same seeds for every method (the {r['protocol'].get('split', 'dev')} split); success in % with "
        "95% Wilson intervals. Chunks of H = 8; "
        "K = max(d, 1) unless stated. Refiners trained at d = 4, K = 4. On state VLASH and DSDyn w/o "
        "Refiner are one policy (the time-shift planner given the rolled-forward state; no flow stream to "
        "ablate): one run fills both rows.",
        "Written by benchmarks/latency_study.py from the eval runs; nothing here is edited by hand.",
        "",
        "## Success against inference delay d",
        "",
        *_by_delay("method", r["sweep"], _pct),
        "",
        "First stage reached (%):",
        "",
        *_by_delay("method", r["sweep"], lambda c: f"{100 * c['first_stage']:.0f}"),
        "",
        "## Paired differences (same task and seed), points, 95% interval",
        "",
        *_by_delay(
            "difference",
            r["paired"],
            lambda c: f"{100 * c['mean']:+.1f} [{100 * c['ci95'][0]:+.0f}, {100 * c['ci95'][1]:+.0f}]",
        ),
    ]
    lines += ["", "## Execution horizon K against delay d", ""]
    for row, by_k in r["kxd"].items():
        lines += [
            f"**{row}**",
            "",
            *_head("K", [f"d = {d}" for d in DELAYS]),
        ]
        for k, cells in by_k.items():
            label = "max(d, 1)" if k == "auto" else k
            lines.append(
                f"| {label} | "
                + " | ".join(_pct(cells[str(d)]) if str(d) in cells else "-" for d in DELAYS)
                + " |"
            )
        lines.append("")
    lines += ["## Per task (success %)", ""]
    tasks = r["protocol"]["tasks"]
    for d in ("0", "2", "4"):
        lines += [f"d = {d}", "", *_head("method", tasks)]
        for row, by_d in r["per_task"].items():
            lines.append(
                f"| {row} | " + " | ".join(f"{100 * by_d[d][t]['success']:.0f}" for t in tasks) + " |"
            )
        lines.append("")
    speeds = list(next(iter(r["speed"].values())))
    lines += [
        "## Object speed (d = 4, K = 4)",
        "",
        *_head("method", [f"x{s}" for s in speeds]),
    ]
    for row, cells in r["speed"].items():
        lines.append(f"| {row} | " + " | ".join(_pct(cells[s]) for s in speeds) + " |")
    lines += [
        "",
        "## Residual refiners against RL from scratch",
        "",
        "| refiner | peak success | env steps to 90% of peak | episodes per point |",
        "|---|---|---|---|",
    ]
    for name, c in r["refiners"].items():
        lines.append(
            f"| {name} | {100 * c['peak']:.0f}% | {c['steps_to_90pct_of_peak']} | {c['episodes_per_point']} |"
        )
    lines += ["", "The paper (Kinetix): " + "; ".join(f"{k}: {v}" for k, v in r["paper"].items()) + ".", ""]
    return "\n".join(lines)


def plots(r: dict, res: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for row, cells in r["sweep"].items():
        ys = [cells[str(d)]["success"] for d in DELAYS]
        err = [
            [y - cells[str(d)]["wilson_95"][0] for d, y in zip(DELAYS, ys)],
            [cells[str(d)]["wilson_95"][1] - y for d, y in zip(DELAYS, ys)],
        ]
        ax.errorbar(DELAYS, ys, yerr=err, marker="o", capsize=2, label=row)
    ax.set(xlabel="inference delay d (control steps), K = max(d, 1)", ylabel="success", ylim=(-0.02, 1.02))
    ax.legend(fontsize=7)
    save_figure(fig, res / "success_vs_delay.png")

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for name, c in r["refiners"].items():
        ax.plot(c["env_steps"], c["success"], "o-", label=REFINER_CURVES[name])
    ax.set(xlabel="environment steps", ylabel="success (refiner's eval seeds)", ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    save_figure(fig, res / "refiner_vs_scratch.png")

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for row, cells in r["speed"].items():
        xs = [float(s) for s in cells]
        ax.plot(xs, [c["success"] for c in cells.values()], "o-", label=row)
    ax.set(xlabel="object speed (x the benchmark's)", ylabel="success at d = 4", ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    save_figure(fig, res / "success_vs_speed.png")


if __name__ == "__main__":
    main()
