"""Evaluation reports: success rates with Wilson intervals, Markdown tables like the paper's, plots."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from dsdyn.io.plots import method_style, pyplot, save_figure


def wilson(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate(rows: list[dict[str, Any]], **where: Any) -> dict:
    """Success over the rows matching `where`, with its Wilson interval and first-stage rate."""
    sel = [r for r in rows if all(r[k] == v for k, v in where.items())]
    wins = sum(r["success"] for r in sel)
    low, high = wilson(wins, len(sel))
    return {
        "success": wins / max(1, len(sel)),
        "trials": len(sel),
        "wilson_95": [low, high],
        "first_stage": sum(r["milestone"] for r in sel) / max(1, len(sel)),
    }


def paired_difference(a: list[dict[str, Any]], b: list[dict[str, Any]], delay: int | None = None) -> dict:
    """Mean of success(a) - success(b) over the (task, seed) both ran, at `delay` if given, with a
    normal 95% interval: the comparison of two methods or planners evaluated on the same seeds."""
    outcome = {(r["task"], r["seed"], r["delay"]): float(r["success"]) for r in b}
    diffs = [
        float(r["success"]) - outcome[key]
        for r in a
        if (delay is None or r["delay"] == delay) and (key := (r["task"], r["seed"], r["delay"])) in outcome
    ]
    if not diffs:
        raise ValueError("the two evaluations share no (task, seed, delay): they are not paired")
    n = len(diffs)
    mean = sum(diffs) / n
    sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / max(1, n - 1))
    half = 1.96 * sd / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "pairs": n}


def paired_points(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> list[float]:
    """`paired_difference(a, b)` as [mean, low, high] in points, to a tenth: how the experiments'
    summaries write it."""
    d = paired_difference(a, b)
    return [round(100 * x, 1) for x in (d["mean"], *d["ci95"])]


def run_episodes(folder: Path) -> list[dict[str, Any]]:
    """The episode rows of a finished eval run (its results.json)."""
    return json.loads((Path(folder) / "results.json").read_text())["episodes"]


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per task and delay: successes, trials, rate, Wilson interval, mean time to success, seeds."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for task in dict.fromkeys(r["task"] for r in rows):
        for delay in sorted({r["delay"] for r in rows if r["task"] == task}):
            cell = [r for r in rows if r["task"] == task and r["delay"] == delay]
            wins = [r for r in cell if r["success"]]
            low, high = wilson(len(wins), len(cell))
            out.setdefault(task, {})[str(delay)] = {
                "successes": len(wins),
                "trials": len(cell),
                "success_rate": len(wins) / len(cell),
                "wilson_95": [low, high],
                "mean_time_to_success_s": (sum(r["time_to_success_s"] for r in wins) / len(wins))
                if wins
                else None,
                "seeds": [r["seed"] for r in cell],
            }
            if all("milestone" in r for r in cell):  # rows written before it was recorded lack it
                out[task][str(delay)]["milestone_rate"] = sum(r["milestone"] for r in cell) / len(cell)
            for key in ("residual_under_80", "residual_under_95", "residual_mean"):  # methods with a refiner
                shares = [r[key] for r in cell if key in r]
                if shares:
                    out[task][str(delay)][key] = sum(shares) / len(shares)
            if saturated := [r["residual_saturated"] for r in cell if "residual_saturated" in r]:
                out[task][str(delay)]["residual_saturated"] = [
                    sum(s) / len(saturated) for s in zip(*saturated)
                ]
    return out


_DISTINGUISHING = ("refiner", "planner", "perturb", "auto_exposure", "speed_scale", "execute", "split")
"""The settings that tell two runs of one method apart in a report, in the order they are tried."""


def row_labels(results: list[dict[str, Any]]) -> list[str]:
    """Each run's row name: its method, and where a method comes more than once, what sets the run
    apart (the first of `_DISTINGUISHING` that differs between them: a path by its folder name, or
    whole where two folders share a name), or its place among them when nothing does."""
    labels = []
    for r in results:
        same = [o for o in results if o["method"] == r["method"]]
        if len(same) == 1:
            labels.append(r["method"])
            continue
        key = next((k for k in _DISTINGUISHING if len({str(o.get(k)) for o in same}) > 1), None)
        if key is None:
            labels.append(f"{r['method']} #{next(i for i, o in enumerate(same, 1) if o is r)}")
            continue
        value = r.get(key)
        if key in ("refiner", "planner") and value:  # by its folder's name, unless two share it
            names = [Path(o[key]).name for o in same if o.get(key)]
            value = Path(value).name if names.count(Path(value).name) == 1 else value
        labels.append(f"{r['method']} ({key} {value})")
    return labels


def write_report(results: list[dict[str, Any]], out: Path) -> None:
    """report.md (per delay: methods as rows, tasks as columns, average) and PNG plots. Rows are named
    by `row_labels`."""
    out = Path(out)
    results = [r | {"label": label} for r, label in zip(results, row_labels(results))]
    tasks = list(dict.fromkeys(t for r in results for t in r["summary"]))
    delays = sorted({int(d) for r in results for cells in r["summary"].values() for d in cells})
    lines = ["# DynBench evaluation", ""]
    for r in results:
        lines.append(
            f"- **{r['label']}**: {r['description']} (planner: {r['planner'] or '-'}, "
            + (f"refiner: {r['refiner']}, " if r.get("refiner") else "")
            + f"K {r.get('execute', r.get('horizon')) or 'max(delay, 1)'}, "
            + f"perturbation {r['perturb'] or 'none'}, "
            + f"DynBench {'/'.join(r.get('dynbench', ['v0']))} {r.get('split', 'dev')} split"
            + (f", object speeds x{r['speed_scale']:g}" if r.get("speed_scale", 1.0) != 1.0 else "")
            + ")"
        )
    for delay in delays:
        lines += [
            "",
            f"## Delay {delay} (control steps at 30 Hz)",
            "",
            "| method | " + " | ".join(tasks) + " | average |",
            "|---" * (len(tasks) + 2) + "|",
        ]
        for r in results:
            rates = [r["summary"].get(t, {}).get(str(delay)) for t in tasks]
            cells = [f"{c['success_rate']:.0%} ({c['successes']}/{c['trials']})" if c else "-" for c in rates]
            known = [c["success_rate"] for c in rates if c]
            avg = f"{sum(known) / len(known):.0%}" if known else "-"
            lines.append(f"| {r['label']} | " + " | ".join(cells) + f" | {avg} |")
    lines += ["", "Success rate (successes/trials); 95% Wilson intervals and seeds are in results.json."]
    lines += _milestone_table(results, tasks, delays)
    lines += _residual_table(results, tasks, delays)
    lines += _saturation_table(results, tasks, delays)
    lines.append("")
    (out / "report.md").write_text("\n".join(lines))
    _plots(results, tasks, delays, out)


def _milestone_table(results: list[dict[str, Any]], tasks: list[str], delays: list[int]) -> list[str]:
    """How often each method got the task's first stage done (`Task.milestone`), per task over all
    delays and per delay over all tasks; methods evaluated before it was recorded are left out."""
    rows = []
    for r in results:
        cells = {(t, d): r["summary"].get(t, {}).get(str(d), {}) for t in tasks for d in delays}
        if not any("milestone_rate" in c for c in cells.values()):
            continue
        per_task = [_mean_rate(cells, [(t, d) for d in delays]) for t in tasks]
        per_delay = [_mean_rate(cells, [(t, d) for t in tasks]) for d in delays]
        rows.append(f"| {r['label']} | " + " | ".join(per_task + per_delay) + " |")
    if not rows:
        return []
    return [
        "",
        "## First stage reached",
        "",
        "Share of episodes in which the task's first stage was done (`Task.milestone`: the moving object",
        "grasped, or, where it starts in hand, carried over the moving target),",
        "per task over all delays, then per delay over all tasks.",
        "",
        "| method | " + " | ".join(tasks + [f"delay {d}" for d in delays]) + " |",
        "|---" * (len(tasks) + len(delays) + 1) + "|",
        *rows,
    ]


def _mean_rate(cells: dict[tuple[str, int], dict[str, Any]], keys: list[tuple[str, int]]) -> str:
    rates = [cells[k]["milestone_rate"] for k in keys if "milestone_rate" in cells[k]]
    return f"{sum(rates) / len(rates):.0%}" if rates else "-"


def _residual_table(results: list[dict[str, Any]], tasks: list[str], delays: list[int]) -> list[str]:
    """Share of steps whose residual stays under 80% / 95% of its bound, for methods with a refiner."""
    rows = []
    for r in results:
        cells = [
            c
            for t in tasks
            for d in delays
            if "residual_under_80" in (c := r["summary"].get(t, {}).get(str(d), {}))
        ]
        if cells:
            u80 = sum(c["residual_under_80"] for c in cells) / len(cells)
            u95 = sum(c["residual_under_95"] for c in cells) / len(cells)
            rows.append(f"| {r['label']} | {u80:.1%} | {u95:.1%} |")
    if not rows:
        return []
    return [
        "",
        "## Residuals",
        "",
        "Share of steps where every dimension of the refiner's residual stays under 80% / 95% of its bound",
        "(mean over tasks and delays).",
        "",
        "| method | < 80% | < 95% |",
        "|---|---|---|",
        *rows,
    ]


def _saturation_table(results: list[dict[str, Any]], tasks: list[str], delays: list[int]) -> list[str]:
    """Per task and residual dimension (7 joints, gripper), the share of steps at 95% of the bound or
    more (mean over delays), for methods with a refiner."""
    rows = []
    for r in results:
        for t in tasks:
            cells = [
                c["residual_saturated"]
                for d in delays
                if "residual_saturated" in (c := r["summary"].get(t, {}).get(str(d), {}))
            ]
            if cells:
                shares = [sum(s) / len(cells) for s in zip(*cells)]
                rows.append(f"| {r['label']} | {t} | " + " | ".join(f"{x:.1%}" for x in shares) + " |")
    if not rows:
        return []
    return [
        "",
        "## Residual saturation per dimension",
        "",
        "Share of steps where the residual reaches 95% of its bound or more, per dimension",
        "(mean over delays).",
        "",
        "| method | task | j1 | j2 | j3 | j4 | j5 | j6 | j7 | gripper |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]


_DUPLICATE_LINES = ("--", ":", "-.")
_DUPLICATE_HATCHES = ("//", "..", "xx")


def _style(r: dict[str, Any], results: list[dict[str, Any]]) -> dict[str, Any]:
    """The method's plot style; runs set apart from others of their method (`row_labels`) keep its
    colour under their own labels, each with its own line style and bar hatch."""
    style = method_style(r["method"]) | {"linestyle": "-", "hatch": None}
    if r["label"] == r["method"]:
        return style
    k = [o["label"] for o in results if o["method"] == r["method"]].index(r["label"])
    line, hatch = _DUPLICATE_LINES[k % 3], _DUPLICATE_HATCHES[k % 3]
    return style | {"label": r["label"], "linestyle": line, "hatch": hatch}


PANEL_SERIES = 8
"""Series per panel of success_vs_delay.png at most; more are faceted by family (the baselines, DSDyn and
its refiners, DSDyn's ablations)."""
ABLATIONS = ("dsdyn-no-future", "dsdyn-no-flow", "dsdyn-direct-flow", "dsdyn-frame-stack")
"""How the names of DSDyn's ablation rows begin (with or without a refiner)."""


def _family(method: str) -> str:
    if not method.startswith("dsdyn"):
        return "baselines"
    return "DSDyn's ablations" if method.startswith(ABLATIONS) else "DSDyn and its refiners"


def panels(results: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """The runs of each panel of success_vs_delay.png: one panel, or one per family beyond PANEL_SERIES."""
    if len(results) <= PANEL_SERIES:
        return [list(results)]
    names = list(dict.fromkeys(_family(r["method"]) for r in results))
    return [[r for r in results if _family(r["method"]) == f] for f in names]


def _plots(results, tasks, delays, out: Path) -> None:
    plt = pyplot()
    families = panels(results)
    fig, axes = plt.subplots(1, len(families), figsize=(7.5 * len(families), 4), sharey=True, squeeze=False)
    for ax, members in zip(axes[0], families):
        for r in members:
            cells = [
                [r["summary"][t][str(d)] for t in r["summary"] if str(d) in r["summary"][t]] for d in delays
            ]
            wins = [sum(c["successes"] for c in cs) for cs in cells]
            trials = [sum(c["trials"] for c in cs) for cs in cells]
            rate_ = [w / n if n else float("nan") for w, n in zip(wins, trials)]
            low, high = zip(*(wilson(w, n) if n else (float("nan"),) * 2 for w, n in zip(wins, trials)))
            style = _style(r, results)
            del style["hatch"]
            (line,) = ax.plot(delays, rate_, style.pop("linestyle"), **style)
            ax.fill_between(delays, low, high, color=line.get_color(), alpha=0.12, linewidth=0)
        ax.set_xticks(delays)  # delays are whole control steps
        ax.set(xlabel="inference delay (control steps)", ylim=(-0.02, 1.02))
        if len(families) > 1:
            ax.set_title(_family(members[0]["method"]), fontsize=9)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the lines, not on them
    axes[0][0].set_ylabel("success rate, all tasks (95% Wilson band)")
    save_figure(fig, out / "success_vs_delay.png")

    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(tasks)), 3.5))
    width = 0.8 / max(1, len(results))
    for k, r in enumerate(results):
        rates = []
        for t in tasks:
            cells = r["summary"].get(t, {})
            rates.append(sum(c["success_rate"] for c in cells.values()) / len(cells) if cells else 0.0)
        style = _style(r, results)
        x = [i + k * width for i in range(len(tasks))]
        ax.bar(x, rates, width, color=style["color"], label=style["label"], hatch=style["hatch"])
    ax.set_xticks(
        [i + 0.4 - width / 2 for i in range(len(tasks))], tasks, rotation=30, ha="right", fontsize=8
    )
    ax.set(ylabel="success rate (mean over delays)", ylim=(0, 1.02))
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, out / "success_per_task.png")


def compare(new: list[dict], old: list[dict]) -> dict:
    """Two evaluations of the same seeds: each one's success and first stage, overall and per task, and
    their paired difference overall, per task and per delay (`dsdyn eval compare`)."""
    tasks = list(dict.fromkeys(r["task"] for r in new))
    per_task = {}
    for task in tasks:
        a, b = [r for r in new if r["task"] == task], [r for r in old if r["task"] == task]
        per_task[task] = {"new": rate(a), "old": rate(b), "paired": paired_difference(a, b)}
    delays = sorted({r["delay"] for r in new})
    return {
        "new": rate(new),
        "old": rate(old),
        "paired": paired_difference(new, old),
        "per_task": per_task,
        "per_delay": {str(d): paired_difference(new, old, delay=d) for d in delays},
    }


def _pct(x: float) -> str:
    return f"{100 * x:.0f}"


def comparison_table(result: dict, names: tuple[str, str]) -> str:
    """`compare`'s result as a Markdown table per task, and the paired difference per delay."""
    lines = [
        f"| task | {names[0]} success (first stage) | {names[1]} success (first stage) | paired, points |",
        "|---|---|---|---|",
    ]
    rows = list(result["per_task"].items()) + [("all", result)]
    for task, r in rows:
        d = r["paired"]
        lines.append(
            f"| {task} | {_pct(r['new']['success'])} ({_pct(r['new']['first_stage'])}) "
            f"| {_pct(r['old']['success'])} ({_pct(r['old']['first_stage'])}) "
            f"| {100 * d['mean']:+.1f} [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] |"
        )
    per_delay = ", ".join(
        f"d={d} {100 * p['mean']:+.1f} [{100 * p['ci95'][0]:+.1f}, {100 * p['ci95'][1]:+.1f}]"
        for d, p in result["per_delay"].items()
    )
    return "\n".join(lines) + f"\n\npaired by delay: {per_delay}"
