"""Testboard trials: the robots that run them and the logs they leave.

A robot is registered under the entry-point group ``sim_suction.testboard_robots`` (the
deploy package registers ``sim``, the twin, and ``ros2``, a Fetch over ROS 2): a callable
``(config, log_path, overwrite, **options) -> summary``. ``testboard`` never imports the
robot code itself.

The logs are MCAP files in the deploy trial format; this module reads only what Table II
needs, each attempt's ``/attempt/outcome`` JSON (a ``std_msgs/String``), with ``mcap`` and
``rosbags``: ``details.testboard`` holds the cell, the candidate and both models'
verdicts, ``success`` the outcome the robot's vacuum reported.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sim.errors import ConfigError
from testboard.compare import CandidateConfig

ROBOT_GROUP = "sim_suction.testboard_robots"
TOPIC_OUTCOME = "/attempt/outcome"

MODELS = ("simsuction", "dexnet", "pointnet", "both")
LOCATE = ("tags", "nominal", "truth")


@dataclass(frozen=True)
class BoardPlacement:
    """Where the board's centre lies on the table (the table frame: z = 0 its top)."""

    x: float = 0.0  #: m
    y: float = 0.0  #: m
    yaw_deg: float = 0.0  #: about z; 0: the board's x along the table's x

    def world_T_board(self, board) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", self.yaw_deg, degrees=True).as_matrix()
        centre = np.array([board.size[0] / 2, board.size[1] / 2, 0.0])
        T[:3, 3] = np.array([self.x, self.y, 0.0]) - T[:3, :3] @ centre
        return T


@dataclass(frozen=True)
class TrialConfig:
    """One ``testboard trial`` run (logged whole as the run metadata ``testboard_trial``)."""

    cup: str = "bellows_15mm"
    #: whose predicted-sealed candidates run: simsuction | dexnet | pointnet | both (the two
    #: seal models)
    model: str = "simsuction"
    checkpoint: str | None = None  #: pointnet's network (None: the shipped one)
    #: pointnet predicts a seal where its score at the observed point under the candidate is
    #: at least this (its label is the dataset's success, 0 or 1)
    pointnet_threshold: float = 0.5
    cells: tuple[str, ...] | None = None  #: cell labels (None: all)
    candidates: CandidateConfig = field(
        default_factory=lambda: CandidateConfig(spacing=0.4, tilts_deg=(0.0,))
    )
    max_attempts: int = 0  #: 0: every chosen candidate
    locate: str = "tags"  #: tags | nominal | truth (twin only)
    placement: BoardPlacement = field(default_factory=BoardPlacement)
    press: float = 0.003  #: m pressed past first touch
    hold_s: float = 1.0  #: s held (pressed on the base, lifted on a loose part)
    lift: float = 0.03  #: m a loose part is lifted
    pregrasp: float = 0.08  #: m back from the contact along the approach

    def __post_init__(self):
        if self.model not in MODELS:
            raise ConfigError(f"--model {self.model!r}: choose one of {', '.join(MODELS)}")
        if self.checkpoint is not None and self.model != "pointnet":
            raise ConfigError(
                f"--checkpoint is pointnet's network; --model {self.model} has none "
                "(add --model pointnet, or leave --checkpoint out)"
            )
        if not 0.0 <= self.pointnet_threshold <= 1.0:
            raise ConfigError(f"pointnet_threshold {self.pointnet_threshold}: must be in [0, 1]")
        if self.locate not in LOCATE:
            raise ConfigError(f"--locate {self.locate!r}: choose one of {', '.join(LOCATE)}")
        if self.max_attempts < 0:
            raise ConfigError(f"--max-attempts {self.max_attempts}: give 0 (all) or more")


def robot_names() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=ROBOT_GROUP))


def run_on_robot(name: str, config, log_path, overwrite: bool = False, **options) -> dict:
    """Run a trial on the robot registered as ``name``."""
    found = [ep for ep in entry_points(group=ROBOT_GROUP) if ep.name == name]
    if not found:
        known = ", ".join(robot_names()) or "none"
        raise ConfigError(
            f"--robot {name!r}: no such testboard robot (installed: {known}); "
            "`pip install -e .` registers the twin (sim) and ROS 2 (ros2) of deploy"
        )
    return found[0].load()(config, log_path, overwrite, **options)


def read_trial_attempts(path: str | Path) -> list[dict]:
    """The testboard attempts of one trial log: each outcome's ``details.testboard`` with
    ``success`` and ``reason``. A truncated log gives the attempts read before the cut."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--trials {p}: no such file")
    store = get_typestore(Stores.ROS2_JAZZY)
    rows = []
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            try:
                for _, channel, message in reader.iter_messages(topics=[TOPIC_OUTCOME]):
                    del channel
                    text = store.deserialize_cdr(message.data, "std_msgs/msg/String").data
                    out = json.loads(text)
                    tb = (out.get("details") or {}).get("testboard")
                    if tb is None:
                        continue
                    row = {**tb, "success": bool(out["success"]), "reason": out["reason"]}
                    rows.append((int(out.get("index", len(rows))), row))
            except (McapError, EOFError, ValueError) as e:
                if not rows:
                    raise ConfigError(f"--trials {p}: not a readable trial log ({e})") from None
    except OSError as e:
        raise ConfigError(f"--trials {p}: cannot read it ({e})") from None
    if not rows:
        raise ConfigError(
            f"--trials {p}: no testboard attempts in it: pass logs written by "
            "`testboard trial --log FILE.mcap`"
        )
    # in the order they were made: the reader yields them by log time, and the attempts
    # of a trial share one observation's stamp, so that order was by how long each took
    return [row for _, row in sorted(rows, key=lambda r: r[0])]


def trials_table(rows: list[dict]) -> dict:
    """Table II from trial attempts: per model, the executed attempts it predicted sealed
    and how many held; per cell the same."""

    # pointnet's verdicts are in the rows of trials run with it
    models = ("dexnet", "simsuction") + (
        ("pointnet",) if any("pointnet" in r["predicted"] for r in rows) else ()
    )

    def count(sel: list[dict]) -> dict:
        out = {}
        for m in models:
            mine = [r for r in sel if r["predicted"].get(m) and r.get("executed", True)]
            k = sum(1 for r in mine if r["success"])
            rate = 100.0 * k / len(mine) if mine else None
            out[m] = {"predicted": len(mine), "held": k, "rate": rate}
        return out

    cells = sorted({r["cell"] for r in rows})
    return {
        "table": count(rows),
        "cells": [
            {"label": c, "kind": next(r["kind"] for r in rows if r["cell"] == c)}
            | count([r for r in rows if r["cell"] == c])
            for c in cells
        ],
        "attempts": len(rows),
        "not_executed": sum(1 for r in rows if not r.get("executed", True)),
    }
