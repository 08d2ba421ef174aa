"""Summarise an eval folder whose run has not finished (from its episodes.jsonl), with eval's own
`summarise`: per task and delay, the finished episodes only. For a run cut short for time.

    python experiments/eval_partial.py EVAL_DIR OUT.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dsdyn.io.reports import summarise
from dsdyn.stages.evaluate import EPISODES, _load_done


def main() -> None:
    folder, out = Path(sys.argv[1]), Path(sys.argv[2])
    rows = list(_load_done(folder / EPISODES).values())
    summary = summarise(rows)
    cells = [c for task in summary.values() for c in task.values()]
    result = {
        "eval": str(folder),
        "finished_episodes": len(rows),
        "success": sum(c["successes"] for c in cells) / max(1, sum(c["trials"] for c in cells)),
        "first_stage": sum(r["milestone"] for r in rows) / max(1, len(rows)),
        "summary": summary,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "summary"}))


if __name__ == "__main__":
    main()
