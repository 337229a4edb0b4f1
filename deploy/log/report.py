"""Success-rate tables (the Sim-Suction paper's Table III) from MCAP trial logs.

One log file is one run. Per clutter level: attempts, failed attempts, success rate
(successes / attempts, every attempt counted, the paper's strict metric) and objects
grasped / total objects (grasped: distinct object ids picked successfully in a run, summed
over runs; total: the runs' ``num_objects`` metadata, summed).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.log.trial_log import TrialLogError, read_trials
from deploy.nudge import is_nudge
from sim.files import atomic_write_bytes

OUT_FILES = ("report.md", "report.csv", "success_rate.png")  #: what ``--out`` receives
UNKNOWN = "unknown"
ALL = "all"
CSV_COLUMNS = [
    "policy",
    "level",
    "runs",
    "attempts",
    "failed",
    "successes",
    "success_rate",
    "objects_grasped",
    "objects_total",
    "nudges",
]


@dataclass
class _Group:
    attempts: int = 0
    successes: int = 0
    grasped: int = 0
    nudges: int = 0  #: pushes of the pile (deploy.nudge), not attempts
    total: int | None = 0
    runs: set[int] = field(default_factory=set)

    def row(self, level: str, policy: str) -> dict[str, Any]:
        return {
            "policy": policy,
            "level": level,
            "runs": len(self.runs),
            "attempts": self.attempts,
            "failed": self.attempts - self.successes,
            "successes": self.successes,
            "success_rate": self.successes / self.attempts if self.attempts else None,
            "objects_grasped": self.grasped,
            "objects_total": self.total,
            "nudges": self.nudges,
        }


def _level_key(level: str) -> tuple:
    if level == UNKNOWN:
        return (3, 0, level)
    try:
        return (0, float(level), level)
    except ValueError:
        # mixed levels ("mix", "1+2") after the single ones
        return (1 if level.lower().startswith("mix") or "+" in level else 2, 0, level)


def _num_objects(meta: dict[str, Any]) -> int | None:
    v = meta.get("num_objects")
    try:
        return None if v is None or isinstance(v, bool) else int(v)
    except (TypeError, ValueError):
        return None


def _table(runs: list[dict[str, Any]], policy: str | None) -> tuple[list[dict], dict, list[str]]:
    """Rows per level and the "all" row over ``runs`` (only ``policy``'s attempts if given)."""
    groups: dict[str, _Group] = defaultdict(_Group)
    overall = _Group()
    notes: list[str] = []
    for r in runs:
        atts = r["attempts"]
        if policy is not None:
            atts = [a for a in atts if a["policy"] == policy]
            if not atts and (r["attempts"] or r["policy"] != policy):
                continue  # nothing of this policy in the run
        levels = sorted({a["level"] for a in atts}) or [r["level"]]
        n_obj = r["num_objects"]
        for level in levels:
            g = groups[level]
            mine = [a for a in atts if a["level"] == level]
            g.runs.add(r["run"])
            g.nudges += r["nudges"] if level == levels[0] else 0
            g.attempts += len(mine)
            g.successes += sum(a["success"] for a in mine)
            g.grasped += len({a["object_id"] for a in mine if a["success"] and a["object_id"] > 0})
            if g.total is not None:
                if n_obj is None or len(levels) > 1:
                    g.total = None
                    why = "has no num_objects" if n_obj is None else "mixes clutter levels"
                    notes.append(f"level {level}: objects total unknown, {r['path']} {why}")
                else:
                    g.total += n_obj
        overall.runs.add(r["run"])
        overall.nudges += r["nudges"]
        overall.attempts += len(atts)
        overall.successes += sum(a["success"] for a in atts)
        overall.grasped += len(
            {a["object_id"] for a in atts if a["success"] and a["object_id"] > 0}
        )
        if overall.total is not None:
            overall.total = None if n_obj is None else overall.total + n_obj
    name = policy if policy is not None else ALL
    rows = [groups[lv].row(lv, name) for lv in sorted(groups, key=_level_key)]
    return rows, overall.row(ALL, name), notes


def _run_key(meta: dict[str, Any]) -> str | None:
    """What identifies a run across copies of its log: the logger's ``run_id``, else (logs
    written before it) the creation time in ns; None where the metadata was lost."""
    if meta.get("run_id"):
        return f"run_id {meta['run_id']}"
    if meta.get("created_ns"):
        return f"created_ns {meta['created_ns']}"
    return None


def trial_report(paths: list[str | Path] | str | Path) -> dict[str, Any]:
    """Table III over one or more trial logs, as a JSON-serialisable dict.

    Keys: ``levels`` (rows per clutter level, all policies together), ``all`` (one row),
    ``policies`` (policy -> {levels, all}, only when the logs hold several policies),
    ``files`` (per log: path, attempts, intact, error), ``errors`` (damaged or unreadable
    logs, which never make this raise; a skipped malformed attempt is named there),
    ``not_trial`` (files that are no trial log, not counted), ``duplicates`` (a log given
    twice, by path or as a copy of the same run, is counted once: the copy with the most
    complete attempts; one line each) and ``notes``. A row has policy, level, runs,
    attempts, failed, successes, success_rate (None without attempts), objects_grasped,
    objects_total (None when a run lacks ``num_objects``) and nudges (pushes of the pile,
    :mod:`deploy.nudge`: logged, never counted as attempts).
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    files: list[dict[str, Any]] = []
    errors: list[dict[str, str]] = []
    not_trial: list[dict[str, str]] = []
    duplicates: list[str] = []
    read: list[tuple[str, Any]] = []  # (path, TrialFile or why unreadable), in given order
    seen_paths: dict[str, str] = {}
    for path in paths:
        real = os.path.realpath(path)
        if real in seen_paths:
            duplicates.append(f"{path}: the same file as {seen_paths[real]}; counted once")
            continue
        seen_paths[real] = str(path)
        try:
            tf = read_trials(path, outcomes_only=True)
        except TrialLogError as e:
            read.append((str(path), str(e)))
            continue
        why_not = tf.not_trial_reason()
        if why_not:
            not_trial.append({"path": str(path), "error": why_not})
            continue
        read.append((str(path), tf))
    # copies of one run (a log copied, or a crash copy next to the finished log): the
    # most complete one counts, the first given on a tie
    best: dict[str, int] = {}
    for i, (_, tf) in enumerate(read):
        key = None if isinstance(tf, str) else _run_key(tf.metadata)
        if key is None:
            continue
        j = best.setdefault(key, i)
        if j != i and len(tf.outcomes) > len(read[j][1].outcomes):
            best[key] = i
    runs: list[dict[str, Any]] = []
    for i, (path, tf) in enumerate(read):
        if isinstance(tf, str):  # unreadable: listed, never raised
            files.append({"path": path, "attempts": 0, "intact": False, "error": tf})
            errors.append({"path": path, "error": tf})
            continue
        key = _run_key(tf.metadata)
        j = i if key is None else best[key]
        if j != i:
            duplicates.append(
                f"{path}: the same run as {read[j][0]} ({key}); counted once, from "
                f"{read[j][0]} ({len(read[j][1].outcomes)} complete attempts, this copy "
                f"{len(tf.outcomes)})"
            )
            continue
        meta = tf.metadata
        run_level = str(meta.get("level", "") or UNKNOWN)
        run_policy = str(meta.get("policy", "") or UNKNOWN)
        files.append(
            {
                "path": path,
                "attempts": sum(not is_nudge(a.get("details")) for a in tf.outcomes),
                "intact": tf.intact,
                "error": tf.error,
            }
        )
        if not tf.intact:
            errors.append({"path": path, "error": tf.error or "file not intact"})
        runs.append(
            {
                "run": len(runs),
                "path": path,
                "level": run_level,
                "policy": run_policy,
                "num_objects": _num_objects(meta),
                # outcomes were checked by read_trials (check_outcome): the types hold
                "attempts": [
                    {
                        "level": str(a.get("level") or run_level),
                        "policy": str(a.get("policy") or run_policy),
                        "success": a["success"],
                        "object_id": a["object_id"],
                    }
                    for a in tf.outcomes
                    if not is_nudge(a.get("details"))  # a push, not a pick attempt
                ],
                "nudges": sum(is_nudge(a.get("details")) for a in tf.outcomes),
            }
        )
    rows, all_row, notes = _table(runs, None)
    policies = {a["policy"] for r in runs for a in r["attempts"]}
    policies |= {r["policy"] for r in runs if not r["attempts"]}
    report: dict[str, Any] = {
        "levels": rows,
        "all": all_row,
        "files": files,
        "errors": errors,
        "not_trial": not_trial,
        "duplicates": duplicates,
        "notes": notes,
        "policies": {},
    }
    if len(policies) > 1:
        for pol in sorted(policies):
            p_rows, p_all, _ = _table(runs, pol)
            report["policies"][pol] = {"levels": p_rows, "all": p_all}
    return report


def _rate(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.2f}%"


def _objects(row: dict[str, Any]) -> str:
    total = row["objects_total"]
    return f"{row['objects_grasped']}/{'n/a' if total is None else total}"


def _rows_for_table(rep: dict[str, Any]) -> list[dict[str, Any]]:
    if rep.get("policies"):
        out = []
        for p in rep["policies"].values():
            out += p["levels"]
        out.sort(key=lambda r: (_level_key(r["level"]), r["policy"]))
        out += [p["all"] for p in rep["policies"].values()]
        return out + [rep["all"]]
    return [*rep["levels"], rep["all"]]


def format_report(rep: dict[str, Any]) -> str:
    """Markdown table like the paper's Table III (a Policy column when several policies)."""
    multi = bool(rep.get("policies"))
    head = ["Level", "Attempts", "Failed", "Success rate", "Objects grasped/total", "Nudges"]
    if multi:
        head.insert(1, "Policy")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in _rows_for_table(rep):
        cells = [
            r["level"],
            str(r["attempts"]),
            str(r["failed"]),
            _rate(r["success_rate"]),
            _objects(r),
            str(r["nudges"]),
        ]
        if multi:
            cells.insert(1, r["policy"])
        lines.append("| " + " | ".join(cells) + " |")
    if rep.get("errors"):
        lines += ["", "Damaged or unreadable logs (their complete attempts are counted):"]
        lines += [f"- `{e['path']}`: {e['error']}" for e in rep["errors"]]
    if rep.get("not_trial"):
        lines += ["", "Not trial logs (not counted):"]
        lines += [f"- `{e['path']}`: {e['error']}" for e in rep["not_trial"]]
    if rep.get("duplicates"):
        lines += ["", "Given more than once (counted once):"]
        lines += [f"- {d}" for d in rep["duplicates"]]
    if rep.get("notes"):
        lines += ["", "Notes:"] + [f"- {n}" for n in rep["notes"]]
    return "\n".join(lines) + "\n"


def _csv_text(rep: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in _rows_for_table(rep):
        w.writerow({k: "" if r[k] is None else r[k] for k in CSV_COLUMNS})
    return buf.getvalue()


def _plot_png(rep: dict[str, Any]) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if rep.get("policies"):
        series = {p: v["levels"] + [v["all"]] for p, v in rep["policies"].items()}
    else:
        series = {"": rep["levels"] + [rep["all"]]}
    levels = sorted({r["level"] for rows in series.values() for r in rows if r["level"] != ALL})
    levels = sorted(levels, key=_level_key) + [ALL]
    fig = Figure(figsize=(max(4.0, 1.2 * len(levels) * max(1, len(series))), 3.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    width = 0.8 / len(series)
    for j, (name, rows) in enumerate(series.items()):
        by = {r["level"]: r for r in rows}
        xs = [i + (j - (len(series) - 1) / 2) * width for i in range(len(levels))]
        ys = [100 * (by[lv]["success_rate"] or 0.0) if lv in by else 0.0 for lv in levels]
        bars = ax.bar(xs, ys, width=width, label=name or None)
        for b, lv in zip(bars, levels, strict=True):
            if lv in by:
                ax.annotate(
                    f"{by[lv]['successes']}/{by[lv]['attempts']}",
                    (b.get_x() + b.get_width() / 2, b.get_height()),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
    labels = [f"level {lv}" if _level_key(lv)[0] == 0 else lv for lv in levels]
    ax.set_xticks(range(len(levels)), labels)
    ax.set_ylim(0, 110)
    ax.set_ylabel("success rate (%)")
    ax.set_title("Suction grasp success per clutter level")
    if len(series) > 1:
        ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    return buf.getvalue()


def write_report_files(rep: dict[str, Any], out_dir: str | Path) -> list[str]:
    """report.md, report.csv and success_rate.png in ``out_dir`` (created), each written
    atomically. Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, csv_name, png = OUT_FILES
    items = [
        (out / md, format_report(rep).encode()),
        (out / csv_name, _csv_text(rep).encode()),
        (out / png, _plot_png(rep)),
    ]
    for path, data in items:
        atomic_write_bytes(path, data)
    return [str(p) for p, _ in items]


def report_json(rep: dict[str, Any]) -> str:
    """The report as JSON text (for ``--json`` commands)."""
    return json.dumps(rep, indent=2, sort_keys=True)
