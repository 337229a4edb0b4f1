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
"not recorded". The nudges of the runs and the objects knocked off the table are counted
where the summaries have them. Where the summaries have them (twin runs since 2026-12-22): for the
objects left, how many could be sealed as they lay on their exact mesh
(``left_sealable``, :func:`sim.annotate.sealable_spots`) and how many the last frame
showed; for the failed attempts, the medians of the held object's true mass, its weight
moment about the contact (mass x g x lever) and the lift's peak seal strain; and (runs since
2026-12-24) how many attempts of each outcome were on spots down in the pile
(:func:`deploy.pick.buried`), and what the lip met where no seal formed (the twin's seal
model on the true meshes, ``truth.no_seal``).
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
    if text.startswith(("failed N attempts", "seen, no grasp")):
        return text.split(" (")[0]
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path, help="a policy's folder: <root>/<level>/scene*.json")
    args = ap.parse_args()
    for level_dir in sorted(p for p in args.root.iterdir() if p.is_dir()):
        fails, left, sealable, seen = Counter(), Counter(), Counter(), Counter()
        physics: dict[str, list[tuple[float, float, float]]] = {}
        pile: dict[str, Counter] = {}  # attempts by outcome: spot buried or not
        met = Counter()  # no-seal attempts by what the lip met (twin truth)
        times: dict[str, list[float]] = {}
        scenes = attempts = picked = objects = nudges = 0
        off_table = 0  # objects neither picked nor left on the table (twin, since nudges)
        for f in sorted(level_dir.glob("scene*.mcap.json")):
            if not Path(str(f)[: -len(".json")] + ".done").is_file():
                continue  # unfinished
            r = json.loads(f.read_text())
            scenes += 1
            attempts += r["attempts"]
            picked += r["objects_picked"]
            objects += r["scene"]["objects"] or 0
            nudges += len(r.get("nudges", []))
            off_table += len(r.get("knocked_off", []))
            fails.update(a["reason"] for a in r["per_attempt"] if not a["success"])
            for a in r["per_attempt"]:
                if a.get("pile") is not None:  # runs since 2026-12-24
                    key = "ok" if a["success"] else a["reason"]
                    pile.setdefault(key, Counter())[a["pile"]["buried"]] += 1
                truth, lift = a.get("truth") or {}, a.get("lift") or {}
                if truth.get("no_seal"):
                    met[re.sub(r" \(strain .*\)$", "", reason_class(truth["no_seal"]))] += 1
                if "mass" in truth:  # not where no true object was under the grasp
                    key = "ok" if a["success"] else a["reason"]
                    peak = lift.get("peak_strain")
                    physics.setdefault(key, []).append(
                        (
                            truth["mass"],
                            truth["mass"] * 9.81 * truth["lever"],
                            float("nan") if peak is None else peak,
                        )
                    )
                t = a.get("timings", {})
                split = {k: t.get(k, 0.0) for k in STAGES}
                split["thinking"] = sum(split.values())
                split["execute (twin physics)"] = t.get("execute", 0.0)
                split["motion (robot time)"] = sum(v for k, v in t.items() if k.startswith("seg_"))
                for k, v in split.items():
                    times.setdefault(k, []).append(v)
            if "left" in r:
                left.update(reason_class(v) for v in r["left"].values())
                shown = set(r.get("left_seen", []))
                for o, v in r["left"].items():
                    if r.get("left_sealable", {}).get(o, 0) > 0:
                        sealable[reason_class(v)] += 1
                    if int(o) in shown:
                        seen[reason_class(v)] += 1
            else:
                left["not recorded"] += len(r["remaining"])
        if not scenes:
            continue
        print(
            f"\n## {level_dir.name}: {scenes} scenes, {attempts} attempts, "
            f"{picked} / {objects} objects picked, {nudges} nudges, "
            f"{off_table} objects off the table unpicked"
        )
        print("\n| failed attempts: reason | count |\n| --- | ---: |")
        for k, v in fails.most_common():
            print(f"| {k} | {v} |")
        if physics:
            print(
                "\n| attempts (twin truth) | count | median mass kg | median weight moment "
                "N m | median peak strain |\n| --- | ---: | ---: | ---: | ---: |"
            )
            for k, rows in sorted(physics.items(), key=lambda kv: -len(kv[1])):
                m, mo, pk = (statistics.median(x) for x in zip(*rows, strict=True))
                print(f"| {k} | {len(rows)} | {m:.2f} | {mo:.3f} | {pk:.2f} |")
        if met:
            print("\n| no seal: what the lip met (twin truth) | count |\n| --- | ---: |")
            for k, v in met.most_common():
                print(f"| {k} | {v} |")
        if pile:
            print(
                "\n| attempts by spot (`deploy.pick.buried`) | down in the pile | on top |"
                "\n| --- | ---: | ---: |"
            )
            for k, c in sorted(pile.items(), key=lambda kv: -sum(kv[1].values())):
                print(f"| {k} | {c[True]} | {c[False]} |")
        with_oracle = sum(sealable.values()) + sum(seen.values()) > 0
        head = " sealable as it lies | in the last frame |" if with_oracle else ""
        print(
            f"\n| objects left: reason | count |{head}\n| --- | ---: |"
            + (" ---: | ---: |" if with_oracle else "")
        )
        for k, v in left.most_common():
            extra = f" {sealable[k]} | {seen[k]} |" if with_oracle else ""
            print(f"| {k} | {v} |{extra}")
        if with_oracle:
            print(
                f"| all | {sum(left.values())} | {sum(sealable.values())} | {sum(seen.values())} |"
            )
        if times:
            print("\n| per attempt | median s | 90th percentile s |\n| --- | ---: | ---: |")
            for k, v in times.items():
                q90 = statistics.quantiles(v, n=10)[-1] if len(v) > 1 else v[0]
                print(f"| {k} | {statistics.median(v):.2f} | {q90:.2f} |")


if __name__ == "__main__":
    main()
