"""Ship a trained planner (and its refiner) with dsdyn: pretrained/NAME/{planner,refiner}/, each the run's
`model/` and `config.json` with a manifest (dsdyn.pretrained's SCHEMA: every file's sha256, what made
the run, its final metrics, a planner's demonstration seeds), and the eval results they make beside
them (pretrained/NAME/results/*.json, cut to their summary). Files over 10 MB are refused, as git here
takes no larger; the folder appears whole or not at all.

    python scripts/ship_policy.py NAME --planner RUN [--refiner RUN] [--results EVAL_RUN ...] [--overwrite]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from dsdyn import pretrained
from dsdyn.io.artifacts import sha256_file
from dsdyn.stages.evaluate import demo_seeds

LIMIT = 10 << 20  # bytes a shipped file may hold
RUN_KEYS = ("git_revision", "command", "created", "host", "versions", "seed", "final", "seconds")


def copy_run(run: Path, dest: Path, kind: str, **extra) -> dict:
    """The run's model/ and config.json into `dest`, with its manifest (and `extra` in it); returns the
    manifest."""
    source = json.loads((run / "manifest.json").read_text())
    (dest / "model").mkdir(parents=True)
    for f in sorted((run / "model").iterdir()):
        shutil.copy2(f, dest / "model" / f.name)
    shutil.copy2(run / "config.json", dest / "config.json")
    files = {str(p.relative_to(dest)): p for p in sorted(dest.rglob("*")) if p.is_file()}
    big = [name for name, p in files.items() if p.stat().st_size > LIMIT]
    if big:
        sys.exit(f"{', '.join(big)} over {LIMIT >> 20} MB: too large to ship in git")
    manifest = (
        {
            "schema": pretrained.SCHEMA,
            "kind": kind,
            "source": str(run.resolve()),
            "files": {name: sha256_file(p) for name, p in files.items()},
        }
        | {k: source[k] for k in RUN_KEYS if k in source}
        | extra
    )
    if kind == "planner":
        seeds = demo_seeds(run)
        manifest["demo_seeds"] = {f"{t}@{v}": sorted(s) for (t, v), s in sorted(seeds.items())}
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("name")
    parser.add_argument("--planner", type=Path, required=True, help="A finished train-planner run folder.")
    parser.add_argument("--refiner", type=Path, help="A finished train-refiner run folder on that planner.")
    parser.add_argument(
        "--results", type=Path, nargs="*", default=[], help="Eval run folders of this policy."
    )
    parser.add_argument("--root", type=Path, default=pretrained.ROOT, help="Where shipped policies live.")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    final = args.root / args.name
    if final.exists() and not args.overwrite:
        sys.exit(f"{final} exists; pass --overwrite to replace it")
    tmp = args.root / f".{args.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    planner = copy_run(args.planner, tmp / "planner", "planner", name=args.name)
    weights = {planner["files"]["model/model.safetensors"]}
    if args.refiner:
        trained_on = json.loads((args.refiner / "model" / "config.json").read_text())["trained_with"]
        if trained_on.get("planner_sha256") not in weights:
            shutil.rmtree(tmp)
            sys.exit(f"{args.refiner} was trained on another planner than {args.planner}")
        refiner = copy_run(
            args.refiner,
            tmp / "refiner",
            "refiner",
            name=args.name,
            planner_sha256=trained_on["planner_sha256"],
        )
        weights.add(refiner["files"]["model/model.safetensors"])
    for run in args.results:  # each eval of these weights, its summary without the episode rows
        r = json.loads((run / "results.json").read_text())
        evaluated = json.loads((run / "manifest.json").read_text())["inputs"]  # the weights, by hash
        if not set(evaluated.values()) <= weights or not evaluated:
            shutil.rmtree(tmp)
            sys.exit(f"{run} evaluated other weights than the ones shipped")
        (tmp / "results").mkdir(exist_ok=True)
        kept = {k: v for k, v in r.items() if k != "episodes"} | {"episodes_run": len(r["episodes"])}
        (tmp / "results" / f"{r['method']}.json").write_text(json.dumps(kept, indent=1) + "\n")
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    print(f"shipped {final}: " + ", ".join(sorted(p.name for p in final.iterdir())))


if __name__ == "__main__":
    main()
