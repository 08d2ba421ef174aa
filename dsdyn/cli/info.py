"""`dsdyn info`: summarise a dataset folder or one episode file."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from dsdyn.errors import DsdynError


def info(path: Path = typer.Argument(..., help="A dataset folder or one .mcap episode.")) -> None:
    """Print tasks, episodes, lengths, success and channels of a dataset or an episode."""
    from dsdyn.io.episodes import load_dataset_manifest, read_summary, topic_counts

    console = Console()
    if path.is_dir() and _schema(path) == "dsdyn.flowset/1":
        _flow_info(path, console)
        _check_files(path, "dsdyn extract-flow")
        return
    if path.is_dir() and _schema(path) in RUNS:
        _run_info(path, console)
        return
    if path.is_dir():
        manifest = load_dataset_manifest(path)
        entries = manifest["episodes"]
        versions = "/".join(sorted({e.get("dynbench", "v0") for e in entries}))
        table = Table(title=f"{path} ({manifest['schema']}, DynBench {versions}, seed {manifest['seed']})")
        for col in ("task", "episodes", "success", "steps min/mean/max", "MB"):
            table.add_column(col, justify="left" if col == "task" else "right")
        for task in dict.fromkeys(e["task"] for e in entries):
            rows = [e for e in entries if e["task"] == task]
            lengths = [e["length"] for e in rows]
            table.add_row(
                task,
                str(len(rows)),
                f"{sum(e['success'] for e in rows)}/{len(rows)}",
                f"{min(lengths)}/{sum(lengths) / len(lengths):.0f}/{max(lengths)}",
                f"{sum(e['bytes'] for e in rows) / 1e6:.2f}",
            )
        console.print(table)
        if entries:
            first = path / entries[0]["file"]
            console.print(
                f"channels of {first.name}: "
                + ", ".join(f"{t} ({n})" for t, n in topic_counts(first).items())
            )
        _check_files(path, "dsdyn generate-demos")
        return
    if not path.exists():
        raise DsdynError(f"{path}: no such file or folder")
    meta, summary = read_summary(path)
    console.print(f"[bold]{path}[/bold]")
    console.print(
        f"task {meta['task']}  seed {meta['seed']}  robot {meta['robot']}  "
        f"images {meta['image_size']}px  steps {summary['steps']}  success {summary['success']}"
    )
    console.print(f"instruction: {meta['instruction']!r}")
    console.print(f"parameters: {meta['params']}")
    counts = topic_counts(path)
    console.print("channels: " + ", ".join(f"{t} ({n})" for t, n in counts.items()))


RUNS = {
    "dsdyn.planner-run/1": "a planner (train-planner): eval, profile, deploy and train-refiner read it",
    "dsdyn.refiner-run/1": "a refiner (train-refiner): read by eval and deploy --refiner",
    "dsdyn.eval-run/1": "an evaluation (eval): results.json, report.md; `dsdyn eval report` combines runs",
    "dsdyn.eval-report/1": "a combined report (eval report): report.md and plots over several eval runs",
    "dsdyn.profile-run/1": "a latency profile (profile): profile.json, profile.md",
    "dsdyn.lerobot-export/1": "a LeRobotDataset v3.0 (export lerobot): LeRobotDataset(repo_id, root=FOLDER)",
}


def _check_files(root: Path, command: str) -> None:
    """Every episode file of a dataset against the sha256 its manifest recorded: one line naming the
    damaged ones (and exit 1) where any differs."""
    from dsdyn.io.artifacts import damaged as is_damaged

    entries = json.loads((root / "manifest.json").read_text())["episodes"]
    damaged = [e["file"] for e in entries if is_damaged(root / e["file"], e.get("sha256"))]
    missing = [e["file"] for e in entries if not (root / e["file"]).is_file()]
    if damaged or missing:
        parts = [f"{len(damaged)} damaged ({', '.join(damaged[:3])})" if damaged else ""]
        parts += [f"{len(missing)} missing ({', '.join(missing[:3])})" if missing else ""]
        raise DsdynError(
            f"{root}: {' and '.join(p for p in parts if p)} of {len(entries)} episode files; "
            f"redo them with `{command} --out {root} --resume`"
        )


def _run_info(path: Path, console: Console) -> None:
    """A planner, refiner, eval or profile folder: what it is, how it was made, its final numbers,
    and its outputs checked against the manifest."""
    from dsdyn.io.artifacts import damaged

    manifest = json.loads((path / "manifest.json").read_text())
    console.print(f"[bold]{path}[/bold]: {RUNS[manifest['schema']]}")
    console.print(f"made by: {manifest.get('command') or manifest.get('stage')}  ({manifest.get('created')})")
    final = manifest.get("final") or {}
    numbers = {k: v for k, v in final.items() if isinstance(v, int | float) and not isinstance(v, bool)}
    if numbers:
        console.print("final: " + ", ".join(f"{k} {v:.4g}" for k, v in numbers.items()))
    outputs = manifest.get("outputs", {})
    bad = [f for f, sha in outputs.items() if damaged(path / "model" / f, sha)]
    if bad:
        raise DsdynError(
            f"{path}/model: {', '.join(bad)} damaged (not what its manifest recorded); "
            "`--resume` on the same training command rewrites it from the resume state, or retrain"
        )
    if outputs:
        console.print(f"checkpoint {path / 'model'}: {', '.join(outputs)} match the manifest")
    for folder, pattern, what in (
        ("videos", "*.mp4", "videos (mp4)"),
        ("rerun", "*.rrd", "Rerun recordings"),
    ):
        files = sorted((path / folder).glob(pattern))
        if files:
            console.print(
                f"{what}: {len(files)} in {path / folder}: {', '.join(f.name for f in files[:3])}"
                + (", ..." if len(files) > 3 else "")
            )


def _schema(path: Path) -> str | None:
    manifest = path / "manifest.json"
    return json.loads(manifest.read_text()).get("schema") if manifest.is_file() else None


def _flow_info(path: Path, console: Console) -> None:
    from dsdyn.flow.backends import FlowSpec
    from dsdyn.io.flow_episodes import load_flow_manifest

    manifest = load_flow_manifest(path)
    spec = manifest["config"]["flow"]
    cameras = manifest["config"]["cameras"]
    label = FlowSpec(**spec).label
    table = Table(title=f"{path} (flow {label}, stride {spec['stride']}, from {manifest['source']['path']})")
    for col in ("task", "episodes", "frames", *(f"mean |flow| {c}" for c in cameras)):
        table.add_column(col, justify="left" if col == "task" else "right")
    for task in dict.fromkeys(e["task"] for e in manifest["episodes"]):
        rows = [e for e in manifest["episodes"] if e["task"] == task]
        frames = sum(e["frames"] for e in rows)
        mags = [sum(e["mean_magnitude"][c] * e["frames"] for e in rows) / frames for c in cameras]
        table.add_row(task, str(len(rows)), str(frames), *(f"{m:.3f} px" for m in mags))
    console.print(table)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
