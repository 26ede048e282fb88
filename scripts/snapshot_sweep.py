"""Copy a sweep's small files into a results directory and write its progress there, so that a
sweep that runs for days can be committed part by part.

    python scripts/snapshot_sweep.py SWEEP_DIR DEST [--continue-with "advisor-sweep run ..."] [--note TEXT]

Copies ``spec.toml``, ``plan.json``, ``records.jsonl`` and ``trials.csv`` (what ``advisor-sweep
report`` reads; never the run directories) and writes ``DEST/STATUS.md``: trials done of all, and
per routine the draws done and the min / median / max final validation reward. Run
``advisor-sweep report SWEEP_DIR --report-dir DEST`` for the tables and plots once every routine
has the draws it needs.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import shutil
import statistics
from pathlib import Path

FILES = ("spec.toml", "plan.json", "records.jsonl", "trials.csv")


def status_markdown(sweep: Path, continue_with: str | None, note: str | None) -> str:
    plan = json.loads((sweep / "plan.json").read_text())
    total = collections.Counter(t["routine"] for t in plan["trials"])
    records = []
    for line in (sweep / "records.jsonl").read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # the driver's line being written right now
            continue
    done = collections.Counter(r["routine"] for r in records)
    finals = collections.defaultdict(list)
    for r in records:
        if r["curve"]:
            finals[r["routine"]].append(r["curve"][-1]["reward"])
    now = datetime.datetime.now(datetime.timezone.utc)
    complete = {r["trial_id"] for r in records} >= {t["trial_id"] for t in plan["trials"]}
    lines = [f"# {plan['name']}: {'complete' if complete else 'sweep in progress'}", "",
             f"Status on {now:%Y-%m-%d %H:%M} UTC: {len(records)} of {len(plan['trials'])} trials done."]
    if note:
        lines += ["", note]
    if continue_with and not complete:
        lines += ["", "Continue with (from the checkout; finished trials are kept, a killed one resumes):", "",
                  f"    {continue_with}"]
    lines += ["", "| routine | done | final reward: min / median / max |", "|---|---|---|"]
    for routine in total:
        values = sorted(finals.get(routine, []))
        spread = f"{values[0]:.3f} / {statistics.median(values):.3f} / {values[-1]:.3f}" if values else ""
        lines.append(f"| {routine} | {done.get(routine, 0)} / {total[routine]} | {spread} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("dest", type=Path)
    parser.add_argument("--continue-with", help="the command that continues the sweep, for STATUS.md")
    parser.add_argument("--note", help="a paragraph for STATUS.md (what changed while it ran, say)")
    args = parser.parse_args()
    missing = [name for name in FILES if not (args.sweep / name).is_file()]
    if missing:
        raise SystemExit(f"{args.sweep} is not a started sweep: no {', '.join(missing)}")
    args.dest.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        shutil.copy2(args.sweep / name, args.dest / name)
    (args.dest / "STATUS.md").write_text(status_markdown(args.sweep, args.continue_with, args.note))
    print(f"wrote {args.dest / 'STATUS.md'}")


if __name__ == "__main__":
    main()
