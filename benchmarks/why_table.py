"""Why attempts fail and why objects are left, per level (issue 17's table), from the
``--json`` summaries that ``benchmarks/deploy_levels.sh`` writes beside each scene's log.

  .venv/bin/python benchmarks/why_table.py runs/deploy/realistic/geometric/analytic

Objects left are counted by reason class (``left`` of ``deploy pick-all --json``: given up
after failed attempts, unplannable with the planner's first reason, attempt budget, never
a target); summaries written before that field existed count their left objects as
"not recorded".
"""

from __future__ import annotations

import argparse
import json
import re
from collections import Counter
from pathlib import Path


def reason_class(text: str) -> str:
    """A left or failure reason without its numbers and object-specific detail."""
    text = re.sub(r"\d+", "N", text)
    return text.split(" (")[0] if text.startswith("failed N attempts") else text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path, help="a policy's folder: <root>/<level>/scene*.json")
    args = ap.parse_args()
    for level_dir in sorted(p for p in args.root.iterdir() if p.is_dir()):
        fails, left = Counter(), Counter()
        scenes = attempts = picked = objects = 0
        for f in sorted(level_dir.glob("scene*.mcap.json")):
            if not Path(str(f)[: -len(".json")] + ".done").is_file():
                continue  # unfinished
            r = json.loads(f.read_text())
            scenes += 1
            attempts += r["attempts"]
            picked += r["objects_picked"]
            objects += r["scene"]["objects"] or 0
            fails.update(a["reason"] for a in r["per_attempt"] if not a["success"])
            if "left" in r:
                left.update(reason_class(v) for v in r["left"].values())
            else:
                left["not recorded"] += len(r["remaining"])
        if not scenes:
            continue
        print(
            f"\n## {level_dir.name}: {scenes} scenes, {attempts} attempts, "
            f"{picked} / {objects} objects picked"
        )
        print("\n| failed attempts: reason | count |\n| --- | ---: |")
        for k, v in fails.most_common():
            print(f"| {k} | {v} |")
        print("\n| objects left: reason | count |\n| --- | ---: |")
        for k, v in left.most_common():
            print(f"| {k} | {v} |")


if __name__ == "__main__":
    main()
