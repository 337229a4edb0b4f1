"""A nudge: the recovery of a pile whose visible objects give no plannable grasp.

Most of what a bin run leaves cannot be sealed where it lies (rods and plates seen
edge-on, parts half under others; ``docs/deploy.md``). When an observation yields no
plannable grasp, the loop pushes one of the objects it sees with the cup instead of ending
the run: the cup, pointing down, goes down beside the object, moves along the table
through the object's centre, rises and goes home. A plate on edge topples, a part comes
out from under another, a stack slides apart; then the loop looks again.

Which object: the visible targets without a ranked or plannable grasp, the highest first
(the top of the pile is what covers the rest), skipping any within
:attr:`NudgeConfig.repeat_radius` of an earlier nudge's object (it was pushed already).
Which way: of :attr:`NudgeConfig.directions` directions along the table, those whose
column down to the push height is free of other points (the cup's radius plus
:attr:`NudgeConfig.clear`), the fewest points in the corridor ahead first (the object has
somewhere to go), then across the object where it is narrowest (a plate on edge topples,
a rod rolls), the push's whole stroke inside the workspace. An object that is out of the
arm's reach where it lies (its plans failed on reach, :func:`out_of_reach`) is pushed
toward the workspace's centre instead: only directions within
:attr:`NudgeConfig.reach_cone_deg` of it, the fewest points ahead and then the most
direct first, :attr:`NudgeConfig.reach_beyond` past its centre, and again after an
earlier push while it is still out of reach and away from the centre (in the twin's
level 1, cones lying near the robot were left after one push moved them 3 cm). The planner
(:meth:`deploy.planning.planner.Planner.plan_push`) checks the arm against the scene.

A nudge is not a pick attempt: it is logged (an :class:`deploy.types.AttemptRecord` whose
``details["action"]`` is ``"nudge"``) and kept out of every success rate. Written here:
no library plans pushes for a suction tool among an observed cloud.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.errors import ConfigError

#: ``AttemptRecord.details["action"]`` of a nudge
NUDGE = "nudge"


def is_nudge(details: dict | None) -> bool:
    """Whether a logged record (its ``details``) is a nudge, not a pick attempt."""
    return bool(details) and details.get("action") == NUDGE


@dataclass(frozen=True)
class NudgeConfig:
    """When and how the loop pushes an object (``deploy pick-all --nudges``)."""

    #: nudges in a row without a successful pick between them (0: never; the run then
    #: ends at the first dead end). In the twin's level-2 bins (5 scenes, code 8eb2c0c,
    #: at most 10 a run) the picks grew with every nudge allowed: 49 objects with none, 54
    #: with 3, 67 with 10, so a run keeps pushing while pushes keep freeing objects; over
    #: those runs a limit of 3 in a row would have lost 12 of their 151 picks, 4 only one
    in_a_row: int = 4
    #: the cup's tip pushes at this share of the object's observed height above its lowest
    #: observed point (low enough to topple a plate on edge, high enough to miss what it
    #: lies on)
    height: float = 0.5
    min_height: float = 0.006  #: m above that lowest point at least
    beyond: float = 0.05  #: m the tip travels past the object's centre
    behind: float = 0.01  #: m between the cup's side and the object's back at the start
    clear: float = 0.01  #: m around the cup's column down to the push start, free of points
    directions: int = 8  #: push directions tried around the object
    tries: int = 4  #: pushes planned at most per object (the best directions first)
    ahead_step: int = 25  #: points ahead that make one direction worse than another
    repeat_radius: float = 0.03  #: m: an object this near an earlier nudge's was pushed already
    rise: float = 0.10  #: m above the push's ends where the descent starts and the rise ends
    #: m the tip travels past the centre of an object pushed back into reach (at most to
    #: the workspace's centre, at least ``beyond``)
    reach_beyond: float = 0.10
    #: degrees: the directions an object out of reach is pushed in, around the one to the
    #: workspace's centre
    reach_cone_deg: float = 60.0

    def __post_init__(self):
        if self.in_a_row < 0:
            raise ConfigError(f"--nudges {self.in_a_row}: must be 0 (never) or more")
        if not 0.0 < self.height <= 1.0:
            raise ConfigError(
                f"nudge height {self.height}: a share of the object's height in (0, 1]"
            )
        if self.directions < 1 or self.tries < 1:
            raise ConfigError("nudge directions and tries must be 1 or more")
        if not 0.0 < self.reach_cone_deg <= 180.0 or self.reach_beyond < self.beyond:
            raise ConfigError(
                f"reach_cone_deg {self.reach_cone_deg} must be in (0, 180] and reach_beyond "
                f"{self.reach_beyond} m at least beyond ({self.beyond} m)"
            )


#: plan failures (:class:`deploy.planning.planner.PlanFailure` reasons) that say where an
#: object lies is out of the arm's reach, not that the pile is in the way
REACH_FAILURES = (
    "pre-grasp unreachable",
    "straight approach unreachable",
    "retreat along the approach unreachable",
    "straight lift unreachable",
    "would hit the robot's",  # the arm folded against its own body: too near the robot
)


def out_of_reach(reason: str) -> bool:
    """Whether a plan failure's ``reason`` says the object lies out of the arm's reach. A
    pre-grasp each of whose arm solutions would hit the table, the bin's wall or the robot
    is out of reach where it lies (pushed toward the centre, it comes into reach); one
    whose solutions hit the scene has the pile in the way."""
    from deploy.planning.planner import PREGRASP_CLASH

    if PREGRASP_CLASH in reason:
        return "would hit the scene" not in reason.split(PREGRASP_CLASH, 1)[1]
    return any(r in reason for r in REACH_FAILURES)


@dataclass
class Push:
    """One planned-for push: the tip's straight stroke ``start`` -> ``end`` (table frame)."""

    target: int  #: the fused instance pushed
    start: np.ndarray  #: (3,) m
    end: np.ndarray  #: (3,) m
    direction: np.ndarray  #: (2,) unit, along the table
    ahead: int  #: other points in the corridor ahead of the object
    width: float  #: m, the object's observed extent along the push
    centre: np.ndarray  #: (3,) the object's observed centre (its lowest point's height)

    def describe(self) -> dict:
        return dict(
            instance=int(self.target),
            start=[float(x) for x in self.start],
            end=[float(x) for x in self.end],
            direction=[float(x) for x in self.direction],
            points_ahead=int(self.ahead),
            width=float(self.width),
            centre=[float(x) for x in self.centre],
        )


def pushes(
    points: np.ndarray,
    inst: np.ndarray,
    target: int,
    cup_radius: float,
    crop: np.ndarray,
    cfg: NudgeConfig = NudgeConfig(),
    toward: np.ndarray | None = None,
) -> list[Push]:
    """The pushes of ``target`` (an instance id of ``inst``) worth planning, best first
    (see the module doc); [] when every direction's column down is blocked or its stroke
    leaves the workspace. ``toward`` (x, y): push an object out of reach toward it."""
    pts = np.asarray(points, float)
    own = pts[inst == target]
    if len(own) == 0:
        return []
    others = pts[inst != target]
    lo_z, hi_z = float(own[:, 2].min()), float(own[:, 2].max())
    z = lo_z + max(cfg.min_height, cfg.height * (hi_z - lo_z))
    z = min(z, hi_z)  # a flat object: at its top (it slides)
    c = own[:, :2].mean(axis=0)
    rel = own[:, :2] - c
    oth = others[others[:, 2] > z - 0.005]  # what the cup's side can meet at that height
    beyond, goal = cfg.beyond, None
    if toward is not None:
        goal = np.asarray(toward, float)[:2] - c
        beyond = float(np.clip(np.linalg.norm(goal), cfg.beyond, cfg.reach_beyond))
        goal = goal / max(float(np.linalg.norm(goal)), 1e-9)
    out, aim = [], []
    for k in range(cfg.directions):
        ang = 2.0 * np.pi * k / cfg.directions
        d = np.array([np.cos(ang), np.sin(ang)])
        if goal is not None and d @ goal < np.cos(np.radians(cfg.reach_cone_deg)) - 1e-9:
            continue
        back = float(np.max(-(rel @ d)))  # the object's extent behind its centre
        front = float(np.max(rel @ d))
        s_xy = c - (back + cup_radius + cfg.behind) * d
        e_xy = c + beyond * d
        r = cup_radius
        ends = np.array([s_xy, e_xy])
        if np.any(ends - r < crop[0, :2]) or np.any(ends + r > crop[1, :2]):
            continue
        if len(oth):
            # the cup goes down at the start: its column must be free
            if np.any(np.linalg.norm(oth[:, :2] - s_xy, axis=1) < r + cfg.clear):
                continue
            v = oth[:, :2] - c
            along = v @ d
            lateral = np.abs(v[:, 0] * d[1] - v[:, 1] * d[0])
            ahead = int(
                np.sum((along > front) & (along < front + beyond + 0.05) & (lateral < r + 0.02))
            )
        else:
            ahead = 0
        out.append(
            Push(
                int(target),
                np.array([s_xy[0], s_xy[1], z]),
                np.array([e_xy[0], e_xy[1], z]),
                d,
                ahead,
                back + front,
                np.array([c[0], c[1], lo_z]),
            )
        )
        aim.append(0.0 if goal is None else -float(d @ goal))
    # the fewest points ahead first (counted in steps of ``ahead_step``: a few points of
    # depth noise decide nothing), then, for an object out of reach, the most direct way
    # to the centre, else across the object where it is narrowest, which topples a plate
    # on edge or rolls a rod rather than sliding it along its length; ties keep the
    # direction order
    order = sorted(
        range(len(out)),
        key=lambda i: (
            out[i].ahead // cfg.ahead_step,
            aim[i] if goal is not None else out[i].width,
        ),
    )
    return [out[i] for i in order][: cfg.tries]


def nudge_targets(
    points: np.ndarray,
    inst: np.ndarray,
    candidates,
    done: list[np.ndarray],
    cfg: NudgeConfig = NudgeConfig(),
    reach: set[int] = frozenset(),
    centre: np.ndarray | None = None,
) -> list[int]:
    """``candidates`` (instance ids) in the order to nudge them: highest observed top
    first, leaving out those whose centre lies within ``repeat_radius`` (along the table)
    of an earlier nudge's object centre or push end (``done``), unless it is out of reach
    (in ``reach``) and further than ``repeat_radius`` from the workspace's ``centre``."""
    tops = []
    for t in sorted(set(int(i) for i in candidates)):
        own = points[inst == t]
        if len(own) == 0:
            continue
        c = own[:, :2].mean(axis=0)
        again = (
            t in reach
            and centre is not None
            and np.linalg.norm(c - np.asarray(centre)[:2]) > cfg.repeat_radius
        )
        if not again and any(
            np.linalg.norm(c - np.asarray(p)[:2]) < cfg.repeat_radius for p in done
        ):
            continue
        tops.append((-float(own[:, 2].max()), t))
    return [t for _, t in sorted(tops)]
