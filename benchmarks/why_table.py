"""Why attempts fail and why objects are left, per level (issue 17's table), from the
``--json`` summaries that ``benchmarks/deploy_levels.sh`` writes beside each scene's log.

  .venv/bin/python benchmarks/why_table.py runs/deploy/realistic/geometric/analytic

Each level also gets the wall time per attempt, split by stage (medians): observe, segment,
views (the further head views, when taken), infer, plan; "thinking" is their sum, what a
real robot waits for; execute is the twin's physics of the motion (on a robot: the motion
itself, whose planned duration is "motion (robot time)").

Objects left are counted by reason class (``left`` of ``deploy pick-all --json``: given up
after failed attempts, unplannable with the planner's first reason, attempt budget, never
a target); summaries written before that field existed count their left objects as
"not recorded".
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
from collections import Counter
from pathlib import Path

#: the thinking stages of an attempt's ``timings`` (wall seconds)
STAGES = ("observe", "segment", "views", "infer", "plan")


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
        times: dict[str, list[float]] = {}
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
            for a in r["per_attempt"]:
                t = a.get("timings", {})
                split = {k: t.get(k, 0.0) for k in STAGES}
                split["thinking"] = sum(split.values())
                split["execute (twin physics)"] = t.get("execute", 0.0)
                split["motion (robot time)"] = sum(v for k, v in t.items() if k.startswith("seg_"))
                for k, v in split.items():
                    times.setdefault(k, []).append(v)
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
        if times:
            print("\n| per attempt | median s | 90th percentile s |\n| --- | ---: | ---: |")
            for k, v in times.items():
                q90 = statistics.quantiles(v, n=10)[-1] if len(v) > 1 else v[0]
                print(f"| {k} | {statistics.median(v):.2f} | {q90:.2f} |")


if __name__ == "__main__":
    main()
