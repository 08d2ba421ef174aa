"""The DynBench table's summary, from the eval runs of benchmarks/eval_table.sh (nothing typed in by hand):

- per method, success per delay and over the sweep (Wilson), first stage, next to the paper's average;
- paired differences on the same seeds: every method against dsdyn-no-refiner over the sweep, and the
  refiners (dsdyn, dsdyn-rl, dsdyn-sft, dsdyn-no-future-rl, dsdyn-no-flow-refined) against their planner
  alone at each delay;
- the motion stream under degraded images at delay 2: success per condition and its paired difference
  against the clean run (the table's delay-2 cells, the same seeds), and a plot;
- the refiners' residual saturation per dimension on dynamic_stack and mobile_pour;
- wall time per stage (timing.jsonl);
- with AGAINST, the rank correlation of the methods' success with other tables' (their summary.json),
  each on the methods and delays both have: does this run rank the methods as those did?

    python benchmarks/dynbench_table.py OUT RES [AGAINST...]

OUT is eval_table.sh's folder (METHOD/results.json, robust/METHOD/CONDITION/results.json, timing.jsonl);
writes RES/summary.json, RES/summary.md, RES/robustness.png, RES/timing.jsonl and RES/methods/METHOD.json
and RES/methods/robust/METHOD/CONDITION.json (each results.json with its episode rows cut to their paired
key and outcome, and what made it: commit, time, the planner's and refiner's weight hashes). A row that
OUT lacks is read back from RES/methods, so that runs with different variants into one RES make one table
(OUT's rows replace RES's of the same name); a refiner is paired with its planner alone only where both
rows ran on the same planner weights.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dsdyn.io.plots import method_style, pyplot, save_figure
from dsdyn.io.reports import paired_difference, rate
from dsdyn.runtime.methods import ALIASES, METHODS, canonical

PAPER = {  # the paper's DynBench average success (%), per method of ours that stands for its row
    "pi05": 9.7,
    "rtc": 19.4,
    "vlash": 27.1,
    "dsdyn-no-flow-refined": 35.3,  # the paper's w/o Flow keeps the refiner
    "dynamicvla": 34.3,
    "dsdyn-no-refiner": 42.7,
    "dsdyn-no-future-rl": 42.7,  # the paper's w/o Future keeps the refiner
    "dsdyn": 48.4,  # its DSDyn row with our refiner (DAgger) ...
    "dsdyn-rl": 48.4,  # ... and with its own (RLPD)
}
PAPER_ROBUSTNESS = {"clean": 48.5, "blink": 40.5}  # the paper's DSDyn under degraded flow (%)
REFERENCE = "dsdyn-no-refiner"
PLANNER_ALONE = {  # each refiner method, and the same planner without its refiner (paired against it)
    "dsdyn": REFERENCE,
    "dsdyn-rl": REFERENCE,
    "dsdyn-sft": REFERENCE,
    "dsdyn-no-future-rl": "dsdyn-no-future",
    "dsdyn-no-flow-refined": "vlash",
}
CONTRASTS = (  # pairs of rows that differ in one part, reported as "A minus B" over the sweep
    ("dsdyn", "dsdyn-sft"),  # DAgger against SFT on the demonstrations, on the same planner
    ("dsdyn", "dsdyn-rl"),  # DAgger against the paper's RLPD
    ("dsdyn-rl", "dsdyn-sft"),  # the paper's RL against SFT
    ("dsdyn", "dsdyn-no-future-rl"),  # future-state awareness, both with the default refiner
    ("dsdyn", "dsdyn-no-flow-refined"),  # the motion stream, both with the default refiner
)
NO_FLOW = "vlash"  # dsdyn without flow
RANKED_AT_LEAST = 5  # methods shared with the paper before its rank correlation is worth printing
SATURATION_TASKS = ("dynamic_stack", "mobile_pour")
DIMENSIONS = ("j1", "j2", "j3", "j4", "j5", "j6", "j7", "gripper")


def load(folder: Path) -> dict | None:
    """An eval run's results with what made it (`made_by`), or None where it has not finished."""
    path, manifest = folder / "results.json", folder / "manifest.json"
    if not (path.is_file() and manifest.is_file()):
        return None
    m = json.loads(manifest.read_text())
    made_by = {
        "git_revision": m.get("git_revision"),
        "created": m.get("created"),
        "inputs": m.get("inputs", {}),
    }
    return json.loads(path.read_text()) | {"made_by": made_by, "this_run": True}


def load_method(out: Path, name: str) -> dict | None:
    """The run of method `name` under OUT, in its own folder or one named by an earlier name of it."""
    for folder in (name, *(old for old, new in ALIASES.items() if new == name)):
        if (r := load(out / folder)) is not None:
            return r
    return None


OUTCOME_COLUMNS = ("task", "seed", "delay", "success", "milestone")


def outcomes(episodes: list[dict]) -> dict:
    """The episodes' paired keys and results, one short row each: what a later run needs to pair with
    this one on the same seeds (dict(zip(columns, row)) is an episode row again)."""
    return {"columns": list(OUTCOME_COLUMNS), "rows": [[e[c] for c in OUTCOME_COLUMNS] for e in episodes]}


def compact(r: dict) -> dict:
    """A run as RES/methods keeps it: everything but the episodes, which become their outcomes."""
    return {k: v for k, v in r.items() if k not in ("episodes", "this_run")} | {
        "outcomes": outcomes(r["episodes"])
    }


def restore(path: Path) -> dict:
    """A run written by compact(), with its episode rows again."""
    r = json.loads(path.read_text())
    columns = r.pop("outcomes")
    return r | {
        "episodes": [dict(zip(columns["columns"], row)) for row in columns["rows"]],
        "this_run": False,
    }


def earlier_rows(res: Path) -> tuple[dict[str, dict], dict[str, dict[str, dict]]]:
    """The rows an earlier run wrote to RES: {method: run} and {method: {condition: run}}."""
    runs = {p.stem: restore(p) for p in sorted((res / "methods").glob("*.json")) if p.stem in METHODS}
    robust: dict[str, dict[str, dict]] = {}
    for p in sorted((res / "methods" / "robust").glob("*/*.json")):
        robust.setdefault(p.parent.name, {})[p.stem] = restore(p)
    return runs, robust


def same_planner(a: dict, b: dict) -> bool:
    """Whether two rows ran on the same planner weights, as pairing them to measure a refiner needs (rows
    that name none are taken at their word)."""
    ha, hb = (r.get("made_by", {}).get("inputs", {}).get("planner") for r in (a, b))
    return ha is None or hb is None or ha == hb


def points(d: dict) -> str:
    return f"{100 * d['mean']:+.1f} [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}]"


def spearman(a: list[float], b: list[float]) -> float:
    """Rank correlation (average ranks for ties)."""

    def ranks(x: list[float]) -> list[float]:
        order = sorted(range(len(x)), key=lambda i: x[i])
        r = [0.0] * len(x)
        i = 0
        while i < len(x):
            j = i
            while j + 1 < len(x) and x[order[j + 1]] == x[order[i]]:
                j += 1
            for k in range(i, j + 1):
                r[order[k]] = (i + j) / 2
            i = j + 1
        return r

    ra, rb = ranks(a), ranks(b)
    ma, mb = sum(ra) / len(ra), sum(rb) / len(rb)
    cov = sum((x - ma) * (y - mb) for x, y in zip(ra, rb))
    var = (sum((x - ma) ** 2 for x in ra) * sum((y - mb) ** 2 for y in rb)) ** 0.5
    return cov / var if var else float("nan")


def main_table(runs: dict[str, dict]) -> dict:
    ref = runs.get(REFERENCE)
    table = {}
    for name, r in runs.items():
        rows = r["episodes"]
        delays = sorted({e["delay"] for e in rows})
        entry = {
            "label": METHODS[name].label,
            "sweep": rate(rows),
            "per_delay": {str(d): rate(rows, delay=d) for d in delays},
            "per_task": {t: rate(rows, task=t) for t in dict.fromkeys(e["task"] for e in rows)},
            "paper_average": PAPER.get(name),
        }
        if ref is not None and name != REFERENCE and name != "expert":
            entry["paired_vs_" + REFERENCE] = paired_difference(rows, ref["episodes"])
        table[name] = entry
    return table


def refiner_gain(runs: dict[str, dict]) -> dict:
    """Each refiner method minus its planner alone (PLANNER_ALONE), per delay and over the sweep
    (paired); and the CONTRASTS between refined rows over the sweep ("A_minus_B")."""
    out = {}
    for name, alone in PLANNER_ALONE.items():
        if name not in runs or alone not in runs or not same_planner(runs[name], runs[alone]):
            continue
        rows, ref = runs[name]["episodes"], runs[alone]["episodes"]
        out[name] = {"against": alone}
        out[name] |= {str(d): paired_difference(rows, ref, d) for d in sorted({e["delay"] for e in rows})}
        out[name]["sweep"] = paired_difference(rows, ref)
    for a, b in CONTRASTS:
        if (
            a in runs
            and b in runs
            and (METHODS[a].variant != METHODS[b].variant or same_planner(runs[a], runs[b]))
        ):
            out[f"{a}_minus_{b}"] = paired_difference(runs[a]["episodes"], runs[b]["episodes"])
    return out


def benchmark(runs: dict[str, dict], robust: dict[str, dict[str, dict]]) -> dict:
    """The DynBench version and split every row ran on (results written before either existed ran v0 on
    what is now the dev split); rows of different ones make no table, so they stop the summary."""
    rows = dict(runs) | {f"{m}/{c}": r for m, conds in robust.items() for c, r in conds.items()}
    seen = {name: ("+".join(r.get("dynbench", ["v0"])), r.get("split", "dev")) for name, r in rows.items()}
    kinds = sorted(set(seen.values()))
    if len(kinds) > 1:
        where = "; ".join(
            f"{v} {s}: {', '.join(n for n, k in seen.items() if k == (v, s))}" for v, s in kinds
        )
        raise SystemExit(f"rows of different DynBench versions or splits ({where}); give each its own RES")
    version, split = kinds[0] if kinds else (None, None)
    return {"dynbench": version, "split": split}


GOALS = {  # what DynBench v1 asks of the table (docs/dynbench.md): name -> (what is measured, how, bound);
    # a bound on a ratio is a number, on a difference of success rates in points
    "pi05_share_of_dsdyn": ("pi05's sweep success over dsdyn's", "at most", 0.5),
    "flow_minus_vlash": ("dsdyn-no-refiner minus vlash over the sweep, paired", "at least", 0.08),
    "dsdyn_minus_no_flow": ("dsdyn minus dsdyn-no-flow-refined over the sweep, paired", "above", 0.0),
    "future_at_d4": ("dsdyn-no-refiner minus dsdyn-no-future at d = 4, paired", "at least", 0.05),
    "dsdyn_above_every_row": ("dsdyn's sweep success minus the best other row's", "above", 0.0),
}
RATIOS = ("pi05_share_of_dsdyn",)


def goals(runs: dict[str, dict]) -> dict:
    """Each of GOALS the rows measure: its value (a paired difference where there is one), and whether it
    is met (a paired difference by its mean; its interval is beside it)."""
    ep = {name: r["episodes"] for name, r in runs.items()}
    value: dict[str, dict] = {}
    if {"pi05", "dsdyn"} <= ep.keys():
        value["pi05_share_of_dsdyn"] = {"mean": rate(ep["pi05"])["success"] / rate(ep["dsdyn"])["success"]}
    if {"dsdyn-no-refiner", NO_FLOW} <= ep.keys():
        value["flow_minus_vlash"] = paired_difference(ep["dsdyn-no-refiner"], ep[NO_FLOW])
    if {"dsdyn", "dsdyn-no-flow-refined"} <= ep.keys():
        value["dsdyn_minus_no_flow"] = paired_difference(ep["dsdyn"], ep["dsdyn-no-flow-refined"])
    if {"dsdyn-no-refiner", "dsdyn-no-future"} <= ep.keys() and any(
        e["delay"] == 4 for e in ep["dsdyn-no-future"]
    ):
        value["future_at_d4"] = paired_difference(ep["dsdyn-no-refiner"], ep["dsdyn-no-future"], 4)
    others = [rate(e)["success"] for name, e in ep.items() if name not in ("dsdyn", "expert")]
    if "dsdyn" in ep and others:
        value["dsdyn_above_every_row"] = {"mean": rate(ep["dsdyn"])["success"] - max(others)}
    out = {}
    for name, v in value.items():
        what, how, bound = GOALS[name]
        met = {"at most": v["mean"] <= bound, "at least": v["mean"] >= bound, "above": v["mean"] > bound}[how]
        goal = f"{how} {bound:g}" if name in RATIOS else f"{how} {100 * bound:+g} points"
        out[name] = {"measures": what, "goal": goal, "met": met} | v
    return out


def robust_runs(out: Path, earlier: dict[str, dict[str, dict]]) -> dict[str, dict[str, dict]]:
    """{method: {condition: run}} for each method under OUT/robust/, and those an earlier run wrote to RES
    for a method OUT has none of."""
    found: dict[str, dict[str, dict]] = {}
    for folder in sorted((out / "robust").glob("*")) if (out / "robust").is_dir() else []:
        name = canonical(folder.name)
        for cond in sorted(folder.iterdir()):
            if (r := load(cond)) is not None:
                found.setdefault(name, {})[cond.name] = r
    return found | {name: conds for name, conds in earlier.items() if name in METHODS and name not in found}


def robustness(robust: dict[str, dict[str, dict]], runs: dict[str, dict]) -> dict:
    """Per method and condition at delay 2: success, paired against the method's clean cells (the
    table's own delay-2 cells, the same seeds, on the same planner) and against the no-flow planner
    under the same condition."""
    episodes: dict[str, dict[str, list[dict]]] = {}
    for name, conds in robust.items():
        if name in runs and all(same_planner(r, runs[name]) for r in conds.values()):
            episodes[name] = {"clean": [e for e in runs[name]["episodes"] if e["delay"] == 2]}
            episodes[name] |= {cond: r["episodes"] for cond, r in conds.items()}
    result = {}
    for method, conditions in episodes.items():
        result[method] = {}
        for cond, rows in conditions.items():
            cell = rate(rows)
            if cond != "clean":
                cell["paired_vs_clean"] = paired_difference(rows, conditions["clean"])
            if method != NO_FLOW and cond in episodes.get(NO_FLOW, {}):
                cell["paired_vs_" + NO_FLOW] = paired_difference(rows, episodes[NO_FLOW][cond])
            result[method][cond] = cell
    return result


def saturation(runs: dict[str, dict]) -> dict:
    """Per refiner method and task, the share of steps at 95% of the bound or more, per dimension."""
    result = {}
    for name, r in runs.items():
        for task in SATURATION_TASKS:
            cells = [c for c in r["summary"].get(task, {}).values() if "residual_saturated" in c]
            if cells:
                shares = [sum(s) / len(cells) for s in zip(*(c["residual_saturated"] for c in cells))]
                result.setdefault(name, {})[task] = dict(zip(DIMENSIONS, shares))
    return result


def cheaper(runs: dict[str, dict]) -> dict:
    """Would a cheaper sweep rank the methods the same? Spearman correlation between the methods' sweep
    success and their success on a subset of the same episodes: delays 0, 2, 4 only, or half the seeds."""
    names = [n for n in runs if n != "expert"]
    full = [rate(runs[n]["episodes"])["success"] for n in names]
    subsets = {
        "delays 0, 2, 4": lambda e: e["delay"] in (0, 2, 4),
        "half the seeds": lambda e: e["seed"] % 2 == 0,
    }
    out = {}
    for label, keep in subsets.items():
        part = [rate([e for e in runs[n]["episodes"] if keep(e)])["success"] for n in names]
        share = len([e for e in runs[names[0]]["episodes"] if keep(e)]) / len(runs[names[0]]["episodes"])
        out[label] = {"rho": spearman(full, part), "share_of_episodes": share, "methods": len(names)}
    return out


def against(table: dict, others: list[Path]) -> dict:
    """{other RES: Spearman of the methods' success here and there, on the methods and delays both have
    (the per-delay rates averaged: the same episodes a delay in both)}."""
    out = {}
    for res in others:
        theirs = json.loads((res / "summary.json").read_text())["table"]
        names = [n for n in table if n in theirs and n != "expert"]
        delays = (
            [d for d in table[names[0]]["per_delay"] if all(d in theirs[n]["per_delay"] for n in names)]
            if names
            else []
        )
        if len(names) < 2 or not delays:  # nothing to rank against
            out[str(res)] = {"rho": None, "methods": names, "delays": delays}
            continue
        ours, other = (
            [sum(t[n]["per_delay"][d]["success"] for d in delays) / len(delays) for n in names]
            for t in (table, theirs)
        )
        out[str(res)] = {"rho": spearman(ours, other), "methods": names, "delays": delays}
    return out


def timing_rows(path: Path) -> list[dict]:
    """A timing.jsonl's rows (lib.sh's timed: stage, seconds and, since stages run side by side, start)."""
    return [json.loads(line) for line in path.read_text().splitlines() if line] if path.is_file() else []


def stage_times(path: Path) -> dict[str, int]:
    """{stage: seconds} from a timing.jsonl (a stage run twice, resumed after a kill, adds up)."""
    stages: dict[str, int] = {}
    for row in timing_rows(path):
        stages[row["stage"]] = stages.get(row["stage"], 0) + row["seconds"]
    return stages


def busy_seconds(rows: list[dict]) -> int | None:
    """The seconds in which at least one of the stages ran: the run's wall time without the time it was
    stopped between a kill and its rerun (None when a row lacks its start)."""
    if not rows or any("start" not in r for r in rows):
        return None
    spans = sorted((r["start"], r["start"] + r["seconds"]) for r in rows)
    total, (lo, hi) = 0, spans[0]
    for a, b in spans[1:]:
        if a > hi:
            total, lo = total + hi - lo, a
        hi = max(hi, b)
    return total + hi - lo


def kept_timing(out: Path, res: Path) -> list[dict]:
    """The timing rows RES keeps: this run's as it wrote them (each with its start), and an earlier
    run's for the stages this one lacks."""
    rows = timing_rows(out / "timing.jsonl")
    ran = {r["stage"] for r in rows}
    return [r for r in timing_rows(res / "timing.jsonl") if r["stage"] not in ran] + rows


def timing(out: Path, res: Path) -> dict:
    """The stages' wall times: this run's (OUT), and an earlier run's (RES) for the stages this one lacks;
    this run's own wall time beside their sum (its stages side by side)."""
    stages = stage_times(res / "timing.jsonl") | stage_times(out / "timing.jsonl")
    groups: dict[str, int] = {}
    for name, seconds in stages.items():
        groups[stage_group(name)] = groups.get(stage_group(name), 0) + seconds
    return {
        "stages_s": stages,
        "groups_s": groups,
        "total_s": sum(stages.values()),
        "wall_s": busy_seconds(timing_rows(out / "timing.jsonl")),
    }


def stage_group(stage: str) -> str:
    """What part of the table a stage is: its planners (the first with the demonstrations and flow),
    refiners, sweeps (the expert's among them) or degraded-image runs."""
    for prefix, group in (
        ("demos_flow", "demonstrations and flow"),
        ("planner_", "planners"),
        ("refiner", "refiners"),
        ("eval_robust_", "degraded images"),
    ):
        if stage.startswith(prefix):
            return group
    return "sweeps" if stage.startswith("eval_") else "other"


def pct(x: float) -> str:
    return f"{100 * x:.1f}"


def headline(s: dict) -> list[str]:
    """The table itself and what v1 asks of it: the part of summary.md that table.md holds alone (what
    the README and docs/results.md include)."""
    lines: list[str] = []
    delays = sorted({d for m in s["table"].values() for d in m["per_delay"]}, key=int)
    lines += [
        "| method | paper avg | ours, sweep [95% Wilson] | first stage | "
        + " | ".join(f"d={d}" for d in delays)
        + f" | paired vs {REFERENCE}, points |",
        "|---|---|---|---|" + "---|" * len(delays) + "---|",
    ]
    for name, m in s["table"].items():
        sweep = m["sweep"]
        paired = m.get("paired_vs_" + REFERENCE)
        lines.append(
            f"| {m['label']} (`{name}`) | {m['paper_average'] if m['paper_average'] is not None else '-'} "
            f"| {pct(sweep['success'])} [{pct(sweep['wilson_95'][0])}, {pct(sweep['wilson_95'][1])}] "
            f"(n={sweep['trials']}) | {pct(sweep['first_stage'])} | "
            + " | ".join(pct(m["per_delay"][d]["success"]) if d in m["per_delay"] else "-" for d in delays)
            + f" | {points(paired) if paired else '-'} |"
        )
    if s.get("goals"):
        lines += ["", "**What DynBench v1 asks of the table**", ""]
        lines += ["| measures | value | goal | met |", "|---|---|---|---|"]
        for name, g in s["goals"].items():
            value = (
                f"{g['mean']:.2f}"
                if name in RATIOS
                else points(g)
                if "ci95" in g
                else f"{100 * g['mean']:+.1f}"
            )
            lines.append(f"| {g['measures']} | {value} | {g['goal']} | {'yes' if g['met'] else 'no'} |")
    return lines


def markdown(s: dict) -> str:
    b = s.get("benchmark", {})
    lines = [
        "# DynBench table: summary",
        "",
        "Written by benchmarks/dynbench_table.py from the eval runs"
        + (f": DynBench {b['dynbench']}, {b['split']} split." if b.get("split") else "."),
        "",
    ]
    lines += headline(s)
    if "rank_correlation" in s:
        rc = s["rank_correlation"]
        lines += [
            "",
            f"Spearman rank correlation with the paper's averages over {rc['methods']}: {rc['rho']:.2f}.",
        ]
    contrasts = {f"{a}_minus_{b}": (a, b) for a, b in CONTRASTS}
    gains = {name: g for name, g in s["refiner_gain"].items() if name not in contrasts}
    if gains:
        lines += ["", "## Refiners against their planner alone (paired, points, 95% interval)", ""]
        keys = [k for k in next(iter(gains.values())) if k not in ("against", "sweep")]
        lines += [
            "| refiner | against | " + " | ".join(f"d={k}" for k in keys) + " | sweep |",
            "|---|---|" + "---|" * (len(keys) + 1),
        ]
        for name, g in gains.items():
            lines.append(
                f"| {name} | {g['against']} | "
                + " | ".join(points(g[k]) for k in keys)
                + f" | {points(g['sweep'])} |"
            )
    found = {key: ab for key, ab in contrasts.items() if key in s["refiner_gain"]}
    if found:
        lines += ["", "Over the sweep (paired, points, 95% interval):", ""]
        lines += [f"- {a} minus {b}: {points(s['refiner_gain'][key])}" for key, (a, b) in found.items()]
    if s["robustness"]:
        conds = list(dict.fromkeys(c for m in s["robustness"].values() for c in m))
        lines += ["", "## The motion stream under degraded images, delay 2 (success %; paired vs clean)", ""]
        lines += ["| method | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
        for name, m in s["robustness"].items():
            cells = []
            for c in conds:
                if c not in m:
                    cells.append("-")
                    continue
                extra = (
                    f" ({100 * m[c]['paired_vs_clean']['mean']:+.0f})" if "paired_vs_clean" in m[c] else ""
                )
                cells.append(f"{pct(m[c]['success'])}{extra}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        key = "paired_vs_" + NO_FLOW
        if any(key in cell for m in s["robustness"].values() for cell in m.values()):
            lines += ["", f"Paired against {NO_FLOW} under the same condition (points, 95% interval):", ""]
            lines += ["| method | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
            for name, m in s["robustness"].items():
                if name != NO_FLOW:
                    lines.append(
                        f"| {name} | "
                        + " | ".join(points(m[c][key]) if key in m.get(c, {}) else "-" for c in conds)
                        + " |"
                    )
        if exposed := s.get("auto_exposure"):
            lines += ["", f"Degraded images read with `eval --auto-exposure`: {', '.join(exposed)}."]
        lines += [
            "",
            f"The paper's DSDyn: {PAPER_ROBUSTNESS['clean']}% clean, "
            f"{PAPER_ROBUSTNESS['blink']}% under blinking light.",
        ]
    if s["saturation"]:
        lines += ["", "## Residual saturation (share of steps at 95% of the 10% bound or more)", ""]
        lines += [
            "| method | task | " + " | ".join(DIMENSIONS) + " |",
            "|---|---|" + "---|" * len(DIMENSIONS),
        ]
        for name, tasks in s["saturation"].items():
            for task, dims in tasks.items():
                lines.append(
                    f"| {name} | {task} | " + " | ".join(f"{100 * dims[k]:.1f}%" for k in DIMENSIONS) + " |"
                )
    if s.get("cheaper"):
        lines += ["", "## Cheaper sweeps on the same episodes (rank correlation with the full sweep)", ""]
        lines += [
            f"- {k}: {v['share_of_episodes']:.0%} of the episodes, "
            f"Spearman {v['rho']:.2f} over {v['methods']} methods"
            for k, v in s["cheaper"].items()
        ]
    if s.get("against"):
        lines += ["", "## The same ranking as other tables? (Spearman of the methods' success)", ""]
        lines += [
            f"- `{k}`: {v['rho']:.2f} over {len(v['methods'])} methods at delays {', '.join(v['delays'])}"
            if v["rho"] is not None
            else f"- `{k}`: fewer than two methods at a shared delay, nothing to rank"
            for k, v in s["against"].items()
        ]
    if s.get("rows"):
        lines += ["", "## What made each row", ""]
        lines += ["| row | commit | ran | planner weights (sha256) | |", "|---|---|---|---|---|"]
        for name, r in s["rows"].items():
            where = "this run" if r["this_run"] else "an earlier run into these results"
            lines.append(
                f"| {name} | {r['git_revision']} | {r['created']} | {r['planner_sha256']} | {where} |"
            )
    t = s["timing"]
    lines += ["", f"## Wall time of the stages: {t['total_s'] / 3600:.2f} h", ""]
    if t.get("wall_s") is not None:
        lines += [
            f"This run's stages took {t['wall_s'] / 3600:.2f} h of wall time, side by side "
            "(the stages' sum below counts each stage alone).",
            "",
        ]
    if t.get("groups_s"):
        lines += [
            f"- {k}: {v / 60:.1f} min in all" for k, v in sorted(t["groups_s"].items(), key=lambda kv: -kv[1])
        ]
        lines += [""]
    lines += [f"- {k}: {v / 60:.1f} min" for k, v in sorted(t["stages_s"].items(), key=lambda kv: -kv[1])]
    return "\n".join(lines) + "\n"


def robustness_plot(rob: dict, png: Path) -> None:
    plt = pyplot()
    conds = list(dict.fromkeys(c for m in rob.values() for c in m))
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(conds)), 3.5))
    width = 0.8 / max(1, len(rob))
    for k, (name, m) in enumerate(rob.items()):
        style = method_style(name)
        x = [i + k * width for i, c in enumerate(conds) if c in m]
        ax.bar(
            x, [m[c]["success"] for c in conds if c in m], width, color=style["color"], label=style["label"]
        )
    ax.set_xticks(
        [i + 0.4 - width / 2 for i in range(len(conds))], conds, rotation=30, ha="right", fontsize=8
    )
    ax.set(ylabel="success rate (delay 2, all tasks)", ylim=(0, 1.02))
    ax.legend(fontsize=7)
    save_figure(fig, png)


def made_by(runs: dict[str, dict], robust: dict[str, dict[str, dict]]) -> dict:
    """Per row (method, or method/condition): its commit, when it ran, its planner's weights, and
    whether this run made it or an earlier one into RES."""
    rows = dict(runs) | {f"{m}/{c}": r for m, conds in robust.items() for c, r in conds.items()}
    return {
        name: {
            "git_revision": (r.get("made_by", {}).get("git_revision") or "")[:7] or None,
            "created": r.get("made_by", {}).get("created"),
            "planner_sha256": (r.get("made_by", {}).get("inputs", {}).get("planner") or "")[:12] or None,
            "this_run": r.get("this_run", False),
        }
        for name, r in rows.items()
    }


def main() -> None:
    out, res, others = Path(sys.argv[1]), Path(sys.argv[2]), [Path(a) for a in sys.argv[3:]]
    earlier, earlier_robust = earlier_rows(res)
    runs = {name: r for name in METHODS if (r := load_method(out, name) or earlier.get(name)) is not None}
    robust = robust_runs(out, earlier_robust)
    summary = {
        "benchmark": benchmark(runs, robust),
        "table": main_table(runs),
        "goals": goals(runs),
        "refiner_gain": refiner_gain(runs),
        "robustness": robustness(robust, runs),
        "auto_exposure": [m for m, c in robust.items() if any(r.get("auto_exposure") for r in c.values())],
        "saturation": saturation(runs),
        "timing": timing(out, res),
        "rows": made_by(runs, robust),
    }
    if len([n for n in runs if n != "expert"]) >= 3:
        summary["cheaper"] = cheaper(runs)
    if others:
        summary["against"] = against(summary["table"], others)
    ours = [n for n in PAPER if n in runs]
    if len(ours) >= RANKED_AT_LEAST:
        summary["rank_correlation"] = {
            "methods": len(ours),
            "rho": spearman(
                [PAPER[n] for n in ours], [summary["table"][n]["sweep"]["success"] for n in ours]
            ),
        }
    (res / "methods").mkdir(parents=True, exist_ok=True)
    for name, r in runs.items():
        (res / "methods" / f"{name}.json").write_text(json.dumps(compact(r), indent=1) + "\n")
    for name, conds in robust.items():
        (res / "methods" / "robust" / name).mkdir(parents=True, exist_ok=True)
        for cond, r in conds.items():
            (res / "methods" / "robust" / name / f"{cond}.json").write_text(
                json.dumps(compact(r), indent=1) + "\n"
            )
    (res / "timing.jsonl").write_text("".join(json.dumps(t) + "\n" for t in kept_timing(out, res)))
    (res / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (res / "summary.md").write_text(markdown(summary))
    b = summary["benchmark"]
    where = f"DynBench {b['dynbench']}, {b['split']} split" if b["split"] else "DynBench"
    (res / "table.md").write_text(
        f"{where}; success in % (sweep: every delay), paired differences in points with 95% intervals. "
        "Written by benchmarks/dynbench_table.py (summary.md has the rest).\n\n"
        + "\n".join(headline(summary)).lstrip("\n")
        + "\n"
    )
    if summary["robustness"]:
        robustness_plot(summary["robustness"], res / "robustness.png")
    print(markdown(summary))


if __name__ == "__main__":
    main()
