"""Pick planning: IK for the key poses, straight approach and lift, jerk-limited
time-optimal segments from ruckig, and collision checks of the arm against the observed
cloud and the table.

A pick is six segments, each a ruckig state-to-state trajectory (free ruckig has no
offline intermediate waypoints, so segments are chained at rest):
transit to the pre-grasp (``pregrasp`` m back along the approach, ``pregrasp_near`` where
that is out of reach), straight approach to the contact (pressing ``press`` m in), the
retreat (``retreat`` m straight back along the approach), straight lift (``lift`` m up,
``lift_low`` at the rim of the reach), transit to the drop point with the cup held as at
the lift, and back home after the release. Straight segments are joint-interpolated between
IK solutions seeded one from the other; the tip's deviation from the line is checked and
the segment subdivided where it exceeds ``line_tol``. Every segment moves its joints in
phase (ruckig's phase synchronisation), so it follows the joint line it was checked on; the
approach's last ``touch`` m, where the cup meets the surface, is a short straight segment
of its own, so that the cup moves along its axis there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory
from scipy.spatial import cKDTree

from deploy.planning.kinematics import FetchKinematics
from deploy.planning.limits import RobotLimits
from deploy.robot.description import RobotDescription
from deploy.robot.fetch_model import FETCH
from deploy.robot.workspace import Workspace
from deploy.types import JointTrajectory
from sim.errors import ConfigError
from sim.suction.cup import CupSpec

#: link -> its spheres (x, y, z, radius) in the link's frame (m): the description's arm
#: model for collision checks, fitted to the URDF collision meshes
#: (:mod:`deploy.planning.spheres`)
ARM_SPHERES = FETCH.collision_spheres
#: the link of each arm sphere, in :func:`arm_spheres` order
SPHERE_LINKS = [ln for ln, sph in ARM_SPHERES.items() for _ in sph]
_SPHERE_LOCAL = np.array([s[:3] for sph in ARM_SPHERES.values() for s in sph], float)
_SPHERE_RADIUS = np.array([s[3] for sph in ARM_SPHERES.values() for s in sph], float)


@dataclass(frozen=True)
class PlanConfig:
    pregrasp: float = 0.10  #: m back from the contact along the approach
    pregrasp_near: float = 0.06  #: m, the pre-grasp tried when the first is out of reach
    press: float = 0.004  #: m pressed into the surface to seal
    #: m straight back along the approach after sealing, before the lift rises: the cup
    #: leaves the press as it came (``press`` plus the up to 4 mm before the contact at
    #: which the twin's seal forms). Rising straight up from a tilted approach shears the
    #: pressed bellows by the rise times the tilt's sine before the object even moves: a
    #: 36 g bottle gripped at 26 degrees was set down at strain 0.95 with 2.9 mm of shear
    #: (twin, level-2 scene 1005, attempt 0, PhysX at 10 / 1 iterations). Backing out
    #: further drags the object sideways along the tilt: on the first attempts of level-2
    #: scenes 1000-1008, 8 mm picked 5, 0 and 20 mm 4 each. A free box slides along with
    #: the cup, so there the gain is small (peak strain 0.19 against 0.22 at 15 degrees)
    retreat: float = 0.008
    lift: float = 0.15  #: m straight up after sealing (after the retreat)
    #: m of the lift (and the retreat before it) run at ``pull_speed``: where an object in a
    #: pile is pulled free and the seal strains most. Once the torso stopped moving on
    #: straight segments (``hold_torso``) the lift rose 4x faster and a seal passed from
    #: the slip threshold (0.95) to breaking within a physics step or two, before the
    #: set-down could start (``tests/deploy/test_twin_pick.py``, 6 kg objects)
    pull: float = 0.03
    pull_speed: float = 0.06  #: velocity scale of the pull
    lift_low: float = 0.08  #: m, the lift tried when the first is out of reach (at the rim
    #: of the reach); the pick loop checks a rise of 5 cm
    via_heights: tuple[float, ...] = (0.15, 0.30)  #: m above the pre-grasp, via points tried
    line_tol: float = 0.004  #: m of tip deviation allowed on straight segments
    #: m before the contact where the approach stops and goes on as a straight segment of
    #: its own: the part where the lip meets the surface and presses. A joint line bows
    #: (up to ``line_tol``), so over a 10 cm approach the cup came into the last 6 mm up to
    #: 23 degrees off its own axis and sheared the seal it had just made by 2.3 mm: a 14 g
    #: bowl pressed against the bin wall, set down (twin level-2 scene 1000, attempt 32).
    #: Over 15 mm the bow is a few hundredths of a millimetre. 0: one piece, as before
    touch: float = 0.015
    #: every joint of a segment on the same normalised profile (ruckig's phase
    #: synchronisation), so that it follows the straight joint line between its ends: the
    #: path the straight segments' line check (:meth:`Planner.line_ok`) judges. With time
    #: synchronisation (False, ruckig's default) the joints' profiles differ and the path
    #: curves: the approaches of a level-2 bin left their line by up to 5.7 mm against the
    #: 4 mm checked (twin scene 1000, 2026-12-25)
    phase_sync: bool = True
    slow: float = 0.25  #: velocity scale on the straight segments
    carry: float = 0.4  #: velocity scale while carrying the object to the drop box
    dt: float = 1.0 / 60.0  #: s between trajectory samples
    clearance: float = 0.01  #: m between the arm and cloud points
    #: the arm's meshes decide where its spheres come within reach of the cloud, the table
    #: or the bin (:class:`_Confirm`); False: the spheres alone, as before 2026-12-25
    mesh_check: bool = True
    #: m the arm's spheres (and a carried object) move at most between the samples a
    #: segment is checked at (under the smallest sphere's radius, 2.2 cm)
    check_step: float = 0.015
    carry_raise: tuple[float, ...] = (0.0, 0.15, 0.30)  #: m raised above the lift before
    #: the carry, tried in turn until the carried object clears the scene
    #: rad the cup's axis may turn away from the lift's during the carry (None: any). The
    #: drop pose keeps the lift's axis, but a joint-space move between the two swings it on
    #: the way: in level-2 bins (twin, 10 scenes) a fifth of the carries turned it past 30
    #: degrees and some past 140, and a 0.49 kg mug's seal bent to its break as its weight's
    #: lever grew from 1 to 4 cm. Within the bound, a carry is what the lift has held
    carry_tilt: float | None = 0.35
    carry_step: float = 0.10  #: m between the waypoints of a carry kept at the lift's axis
    ik_seeds: int = 48
    seed: int = 0
    #: straight segments (approach, retreat, lift, raise, push) keep the torso where it is
    #: where the arm alone holds the line. The torso is the slowest joint (0.1 m/s on a
    #: Fetch, a quarter of that on straight segments): letting the IK move it made a 10 cm
    #: approach take 6 s and a lift 7-10 s (twin, level-2 scene 1003)
    hold_torso: bool = True
    #: tip positions (table frame, m; cup pointing down) the arm may pass through where a
    #: direct joint-space move would hit the table, the pile or the robot's own body. From
    #: the rest pose beside the head, direct moves swept the upper arm through the head on
    #: 9 of 48 benchmark targets (``benchmarks/bench_planning.py``)
    hubs: tuple[tuple[float, float, float], ...] = (
        (-0.10, 0.0, 0.40),
        (-0.15, -0.20, 0.45),
        (-0.15, 0.20, 0.45),
    )

    def __post_init__(self):
        if self.carry_tilt is not None and not 0.0 <= self.carry_tilt <= np.pi:
            raise ConfigError(
                f"carry_tilt {self.carry_tilt} rad: must be in [0, pi], or None for any turn"
            )
        if not self.carry_step > 0:
            raise ConfigError(f"carry_step {self.carry_step} m: must be > 0")


class CollisionScene:
    """The observed cloud for arm collision checks: voxelised (``voxel`` m, first point per
    voxel, instance labels kept) into one KD-tree, built once per observation."""

    def __init__(self, points: np.ndarray, instance: np.ndarray | None = None, voxel: float = 0.01):
        pts = np.asarray(points, float)
        inst = np.zeros(len(pts), np.int64) if instance is None else np.asarray(instance)
        keys = np.floor(pts / voxel).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        first = np.sort(first)
        self.points, self.instance = pts[first], inst[first]
        self.tree = cKDTree(self.points) if len(first) else None

    def nearest(
        self,
        centres: np.ndarray,
        bound: float,
        exclude_instance: int | None = None,
        exclude_near: tuple[np.ndarray, float] | None = None,
        k: int = 32,
    ) -> np.ndarray:
        """(M,) m from each of ``centres`` to the nearest cloud point that is not excluded,
        among its ``k`` nearest within ``bound`` (inf where none)."""
        if self.tree is None or len(centres) == 0:
            return np.full(len(centres), np.inf)
        d, idx = self.tree.query(centres, k=k, distance_upper_bound=bound)
        ok = np.isfinite(d)
        safe = np.minimum(idx, len(self.points) - 1)
        if exclude_instance is not None:
            ok &= self.instance[safe] != exclude_instance
        if exclude_near is not None:
            p, r = exclude_near
            ok &= np.linalg.norm(self.points[safe] - p, axis=2) > r
        return np.where(ok, d, np.inf).min(axis=1)

    def hits(
        self,
        centres: np.ndarray,
        radii: np.ndarray,
        exclude_instance: int | None = None,
        exclude_near: tuple[np.ndarray, float] | None = None,
        k: int = 32,
    ) -> np.ndarray:
        """bool (M,): a sphere holds a cloud point that is not excluded."""
        if len(centres) == 0:
            return np.zeros(0, bool)
        near = self.nearest(centres, float(radii.max()), exclude_instance, exclude_near, k)
        return near < radii


def _self_pairs() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Index pairs of the arm's spheres on links two or more apart along the chain (a
    link and its neighbours overlap at their joints by construction), less the link pairs
    the description ignores, and the spheres' link names."""
    links = list(ARM_SPHERES)
    li = np.array([links.index(n) for n in SPHERE_LINKS])
    ok = np.abs(li[:, None] - li[None]) >= 2
    for a, b in FETCH.self_collision_ignore:
        ia, ib = links.index(a), links.index(b)
        ok &= ~(((li[:, None] == ia) & (li[None] == ib)) | ((li[:, None] == ib) & (li[None] == ia)))
    i, j = np.nonzero(np.triu(ok))
    return i, j, SPHERE_LINKS


SELF_I, SELF_J, SELF_NAMES = _self_pairs()


def self_collision(c: np.ndarray, r: np.ndarray, slack: float = 0.0) -> str | None:
    """Why the arm hits itself at any of the sampled configurations (sphere centres ``c``
    (N,S,3), radii ``r`` (N,S)), or None: the spheres of links two or more apart along the
    chain, but for the pairs the description ignores (the body is :func:`body_collision`'s).
    The fitted spheres of the forearm and the wrist roll overlapped in 231 of 2,125
    stretches of 50 configurations of logged level-2 plans, though the two meshes stay 16
    mm apart or more over the joint limits (``scripts/fit_arm_spheres.py``)."""
    d = np.linalg.norm(c[:, SELF_I] - c[:, SELF_J], axis=-1)
    hit = d < r[:, SELF_I] + r[:, SELF_J] - slack
    if not hit.any():
        return None
    k = int(np.argwhere(hit)[0][1])
    return f"{SELF_NAMES[SELF_I[k]]} would hit {SELF_NAMES[SELF_J[k]]} (self-collision)"


def arm_spheres(kin, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,S,3) world centres and (N,S) radii of the arm's collision spheres at q (N,8)."""
    poses = kin.link_poses(q)
    m = np.stack([poses[ln] for ln in SPHERE_LINKS], axis=1)  # (N,S,4,4)
    c = np.einsum("nsij,sj->nsi", m[..., :3, :3], _SPHERE_LOCAL) + m[..., :3, 3]
    return c, np.tile(_SPHERE_RADIUS, (len(c), 1))


def body_collision(kin, q: np.ndarray, c: np.ndarray, r: np.ndarray) -> str | None:
    """Why the arm (spheres ``c`` (N,S,3), ``r`` (N,S) at joint positions ``q`` (N,8))
    would hit the robot's own base, torso or head (:mod:`deploy.planning.body`), or None."""
    from deploy.planning.body import robot_body

    body = robot_body(str(kin.urdf), tuple(FETCH.body_links.items()))
    poses = {FETCH.frames.base: kin.base, **kin.link_poses(q)}
    chain = [FETCH.frames.base] + [j.child for j in kin.joints]
    gap, part = body.clearance(poses, c, r, SPHERE_LINKS, chain)
    if not np.any(gap < 0):
        return None
    n, k = np.argwhere(gap < 0)[0]
    return f"{SPHERE_LINKS[k]} would hit the robot's {part[n, k]} (self-collision)"


#: the start of a plan failure's reason where IK reached the pre-grasp but each solution
#: found put the arm into something (named after it in brackets)
PREGRASP_CLASH = "pre-grasp: each arm solution found collides"


def at_rest(q: np.ndarray, names) -> JointTrajectory:
    """The one-sample trajectory of the joints ``names`` held at ``q``: a configuration
    for the trajectory checks."""
    q = np.asarray(q, float)
    return JointTrajectory(list(names), np.zeros(1), q[None], *np.zeros((2, 1, len(q))))


def spaced(moved: np.ndarray, step: float) -> np.ndarray:
    """Indices of samples no more than about ``step`` apart, given how far each sample moved
    from the one before (``moved[0]`` = 0): the first, the last, and each where the
    distance travelled since the last one kept passes ``step``. Checking every k-th sample
    of a trajectory instead (25 of a transit's 360) left 20 cm between checks at transit
    speed: the arm swept through objects between them."""
    n = len(moved)
    if n <= 2:
        return np.arange(n)
    travelled = np.cumsum(moved)
    bins = np.floor(travelled / step)
    keep = np.r_[True, bins[1:] != bins[:-1]]
    keep[-1] = True
    return np.nonzero(keep)[0]


def bin_walls(bin_: tuple[float, ...]) -> np.ndarray:
    """(4, 2, 3) the lower and upper corners of the bin's four walls (table frame; none
    without a bin) from the workspace's [centre x, centre y, inner x, inner y, height,
    wall]. The arm is checked against them as it is against the table: known geometry,
    where the cloud may have none. The arm's own shadow in the projector's light hides the
    near right corner of the bin from the head camera (docs/deploy.md), and a gripper came
    down onto that corner's rim at 500 N, 3.5 cm from the nearest point of the cloud (twin,
    level-2 bin 1002, attempt 16, code da88542)."""
    if not bin_:
        return np.zeros((0, 2, 3))
    cx, cy, ix, iy, h, w = bin_
    x, y = ix / 2, iy / 2
    lo_hi = [
        ((cx - x - w, cy - y - w), (cx - x, cy + y + w)),  # the near wall (-x)
        ((cx + x, cy - y - w), (cx + x + w, cy + y + w)),  # the far wall (+x)
        ((cx - x, cy - y - w), (cx + x, cy - y)),  # right (-y)
        ((cx - x, cy + y), (cx + x, cy + y + w)),  # left (+y)
    ]
    return np.array([[[*lo, 0.0], [*hi, h]] for lo, hi in lo_hi])


def held_volume(points: np.ndarray, pad: float = 0.01, floor: float | None = 0.0) -> np.ndarray:
    """(2, 3) the lower and upper corners of the box around an object's observed points
    (world axes, padded by ``pad``): what a carried object may occupy. The camera sees one
    side of it: the hidden back is inside the box of the seen silhouette, but the hidden
    underside reaches down to whatever the object rests on, which the seen heights do not
    bound. Where neighbours hide its sides, the box of its seen heights ends centimetres
    above its bottom: a 7.5 cm block seen over its top 4.5 cm was carried into a bottle's
    top by its unseen lower part and knocked off (twin, level-2 scene 1005, 2026-12-25).
    So the box reaches down to ``floor`` (z, m: the table top; None: the seen heights), as
    low as the object can be."""
    p = np.asarray(points, float)
    lo, hi = p.min(axis=0) - pad, p.max(axis=0) + pad
    if floor is not None:
        lo[2] = min(lo[2], floor)
    return np.stack([lo, hi])


def box_corners(box: np.ndarray) -> np.ndarray:
    """(8, 3) the corners of an axis-aligned box given as (2, 3) lower and upper corners."""
    lo, hi = np.asarray(box, float)
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


@dataclass
class PickPlan:
    segments: dict[str, JointTrajectory]  #: transit, approach, retreat, lift, place, home
    key_q: dict[str, np.ndarray]
    seconds: float
    ik_seconds: float = 0.0  #: in IK, raise and straight segments included
    ruckig_seconds: float = 0.0  #: in ruckig


@dataclass
class PlanFailure:
    reason: str
    seconds: float
    details: dict = field(default_factory=dict)


@lru_cache(maxsize=4)
def arm_surfaces(urdf: str, spacing: float = 0.005) -> dict[str, np.ndarray]:
    """Link -> (P, 3) points about ``spacing`` m apart on its URDF collision meshes (in its
    frame), for the arm's links with spheres and meshes: the narrow phase of the arm's
    collision checks (:class:`_Confirm`). Sampled once per file (seeded)."""
    import xml.etree.ElementTree as ET

    from deploy.planning.body import link_surface

    root = ET.parse(urdf).getroot()
    out = {}
    for ln in root.iter("link"):
        if ln.get("name") in ARM_SPHERES:
            pts = link_surface(ln, spacing, seed=0, least=200)
            if pts is not None:
                out[ln.get("name")] = pts
    return out


def _box_gap(p: np.ndarray, boxes: np.ndarray) -> float:
    """m from the nearest of points ``p`` (P,3) to the nearest of ``boxes`` (B,2,3)."""
    closest = np.clip(p[:, None], boxes[:, 0], boxes[:, 1])
    return float(np.linalg.norm(p[:, None] - closest, axis=-1).min())


class _Confirm:
    """The narrow phase of the arm's collision checks. The spheres (broad phase) are
    fitted to the links' meshes within ``tol``: a sphere within its check's margin plus
    ``tol`` of an obstacle flags its link at that sample, and the link's sampled mesh
    surface decides. The spheres reach up to 1.5 cm past the meshes, so judged alone they
    refuse sound paths: on 72 level-2 grasps they planned 56 where the meshes plan
    more (``benchmarks/bench_planning.py``). A link without a mesh (the tool's cylinder)
    is judged by its spheres."""

    def __init__(self, kin, q: np.ndarray, surfaces: dict[str, np.ndarray], tol: float):
        self.kin, self.q, self.surfaces, self.tol = kin, q, surfaces, tol
        self._poses = None

    def first(self, gap: np.ndarray, margin, test) -> int | None:
        """The sphere index of the first hit, or None. ``gap`` (N,S): each sphere's
        distance to the obstacle (m, minus its radius); ``margin``: the sphere check's
        margin (scalar or (S,)); ``test``: world points (P,3) of a link's mesh -> whether
        they hit (the mesh check, with its own margin)."""
        margin = np.broadcast_to(np.asarray(margin, float), gap.shape[1:])
        mesh = np.array([n in self.surfaces for n in SPHERE_LINKS])
        flagged = gap < margin + np.where(mesh, self.tol, 0.0)
        done = set()
        for n, k in np.argwhere(flagged):
            link = SPHERE_LINKS[k]
            if not mesh[k]:
                return int(k)
            if (n, link) in done:
                continue
            done.add((n, link))
            if self._poses is None:
                self._poses = self.kin.link_poses(self.q)
            m = self._poses[link][n]
            if test(self.surfaces[link] @ m[:3, :3].T + m[:3, 3]):
                return int(k)
        return None


class Planner:
    """Plans in the workspace's table frame: the support surface is its z = 0 plane,
    ``workspace.table_half`` m square."""

    def __init__(
        self,
        kin: FetchKinematics,
        limits: RobotLimits,
        cfg: PlanConfig = PlanConfig(),
        workspace: Workspace = Workspace(),
    ):
        self.kin, self.limits, self.cfg = kin, limits, cfg
        self.table_half = workspace.table_half
        self.walls = bin_walls(workspace.bin)
        self.otg = Ruckig(8)
        rng = np.random.default_rng(cfg.seed)
        b = limits.bounds
        self._random_seeds = rng.uniform(b[:, 0], b[:, 1], (cfg.ik_seeds, 8))
        self._random_seeds[:, 0] = rng.uniform(0.15, limits.upper[0], cfg.ik_seeds)
        # solutions found earlier in the same plan: good seeds for its next solves. Cleared
        # by each plan (:meth:`fresh`), so that a plan depends on its inputs only and never
        # on what was planned before (a shared planner once planned 37 of 43 targets, a
        # fresh one per target 39)
        self._good: list[np.ndarray] = []
        #: why the last ``free`` solution a solve refused collides (None: none refused)
        self._refused: str | None = None
        self._ik_s = self._ruckig_s = 0.0  # time spent in IK and in ruckig, for PickPlan
        self._home = np.asarray(workspace.home, float) if workspace.home else None
        self._hubs: list[np.ndarray] | None = None  # solved on first use, from the config only
        names = list(limits.names)
        self._torso = names.index("torso_lift_joint") if "torso_lift_joint" in names else None

    # ------------------------------------------------------------------ pieces
    def fresh(self) -> None:
        """Forget the solutions of earlier plans: call at the start of every plan made of
        several :meth:`solve` calls (:meth:`plan_pick` does)."""
        self._good.clear()
        self._refused = None

    def hub_configs(self) -> list[np.ndarray]:
        """Joint positions of the :attr:`PlanConfig.hubs` the arm can reach, free of the
        table and of the robot's body: each solved once per planner, seeded from the
        workspace's rest pose, so they depend on the configuration alone (history-free)."""
        if self._hubs is None:
            self._hubs = []
            down = np.array([0.0, 0.0, -1.0])
            for h in self.cfg.hubs:
                first = [] if self._home is None else [self._home]
                seeds = np.concatenate([np.array(first).reshape(-1, 8), self._random_seeds])
                r = self.kin.ik(np.asarray(h, float), down, seeds)
                if r.q is None:
                    continue
                if self.config_free(r.q):
                    self._hubs.append(r.q)
        return self._hubs

    def routes(self, q0: np.ndarray, q1: np.ndarray) -> list[list[np.ndarray]]:
        """Joint waypoints to try, in turn, for a free move q0 -> q1: direct, then through
        each hub (:meth:`hub_configs`)."""
        return [[q0, q1]] + [[q0, h, q1] for h in self.hub_configs()]

    def seeds(self, *first: np.ndarray) -> np.ndarray:
        s = [np.asarray(f, float) for f in first if f is not None] + self._good[-16:]
        return np.concatenate([np.array(s).reshape(-1, 8), self._random_seeds])

    def solve(
        self,
        position,
        approach,
        *first,
        local: bool = False,
        free: bool = False,
        fixed: dict[int, float] | None = None,
        scene: CollisionScene | None = None,
    ) -> np.ndarray | None:
        """IK from the given seeds first; ``local``: only from them (stay on their branch,
        as a straight segment must). ``free``: the solution must not put the arm into
        itself, the robot's body, the table or the bin's walls (nor into ``scene``, where
        given); where the first one does, the seeds that converged are dropped and the
        rest solved again (up to :attr:`free_tries` times): the solution nearest the rest
        pose holds the upper arm beside the head. ``fixed``: joints held
        (:meth:`FetchKinematics.ik`)."""
        t = time.perf_counter()
        seeds = np.array(first, float).reshape(-1, 8) if local else self.seeds(*first)
        q = None
        for _ in range(self.free_tries if free else 1):
            r = self.kin.ik(position, approach, seeds, fixed=fixed)
            why = None
            if r.q is not None and free:
                why = self.collides(at_rest(r.q, self.limits.names), scene)
            if why is None:
                q = r.q
                break
            self._refused = why
            seeds = np.delete(seeds, list(r.converged), axis=0)
            if not len(seeds):
                break
        self._ik_s += time.perf_counter() - t
        if q is not None:
            self._good.append(q)
        return q

    #: IK attempts of a ``free`` :meth:`solve`
    free_tries = 3

    def config_free(self, q: np.ndarray, scene: CollisionScene | None = None) -> bool:
        """The arm at ``q`` (8,) clears itself, the robot's body, the table and the bin's
        walls, and ``scene`` where given (:meth:`collides` at one configuration). A
        pre-grasp that put the wrist within the clearance of the bin's wall ended three of
        six level-2 bins ("transit: wrist_flex_link would hit the bin's wall", twin,
        2026-12-25) while other branches of the arm reach the same pre-grasp."""
        return self.collides(at_rest(q, self.limits.names), scene) is None

    def segment(self, q0: np.ndarray, q1: np.ndarray, scale: float = 1.0) -> JointTrajectory:
        """Jerk-limited time-optimal rest-to-rest motion q0 -> q1 (ruckig), sampled at dt."""
        t = time.perf_counter()
        try:
            return self._segment(q0, q1, scale)
        finally:
            self._ruckig_s += time.perf_counter() - t

    def _segment(self, q0: np.ndarray, q1: np.ndarray, scale: float) -> JointTrajectory:
        lim = self.limits
        inp = InputParameter(8)
        inp.current_position = list(map(float, q0))
        inp.current_velocity = [0.0] * 8
        inp.current_acceleration = [0.0] * 8
        inp.target_position = list(map(float, q1))
        inp.target_velocity = [0.0] * 8
        inp.target_acceleration = [0.0] * 8
        inp.max_velocity = list(map(float, lim.velocity * scale))
        inp.max_acceleration = list(map(float, lim.acceleration * max(scale, 0.5)))
        inp.max_jerk = list(map(float, lim.jerk))
        if self.cfg.phase_sync:
            inp.synchronization = Synchronization.Phase
        traj = Trajectory(8)
        res = self.otg.calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig could not plan the segment: {res}")
        n = max(2, int(np.ceil(traj.duration / self.cfg.dt)) + 1)
        # a move of no length is a hold of one sample step: times always strictly increase
        ts = np.linspace(0.0, max(traj.duration, self.cfg.dt), n)
        p, v, a = np.zeros((n, 8)), np.zeros((n, 8)), np.zeros((n, 8))
        for i, t in enumerate(ts):
            p[i], v[i], a[i] = traj.at_time(float(t))
        return JointTrajectory(list(lim.names), ts, p, v, a)

    def chain(self, qs, scale: float = 1.0) -> JointTrajectory:
        """Rest-to-rest segments through the joint waypoints ``qs``, as one trajectory."""
        parts = [self.segment(x, y, scale) for x, y in zip(qs[:-1], qs[1:], strict=True)]
        return JointTrajectory.concat(parts)

    def first_clear(self, routes, check, scale: float = 1.0):
        """(the chained motion of the first of ``routes`` (joint waypoint lists) that
        ``check`` passes (returns None), None); (None, the first route's reason) where
        none does: the direct route's reason is the one reported."""
        why = None
        for route in routes:
            traj = self.chain(route, scale)
            w = check(traj)
            if w is None:
                return traj, None
            why = why or w
        return None, why

    def line_ok(self, q0: np.ndarray, q1: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> bool:
        """The tip stays within line_tol of the segment p0 -> p1 when joints interpolate."""
        s = np.linspace(0, 1, 9)[:, None]
        tips = self.kin.fk(q0 + s * (q1 - q0))[:, :3, 3]
        d = p1 - p0
        u = np.clip(((tips - p0) @ d) / max(d @ d, 1e-12), 0, 1)
        dev = np.linalg.norm(tips - (p0 + u[:, None] * d), axis=1)
        return bool(dev.max() <= self.cfg.line_tol)

    def straight(self, q0, p0, p1, approach, depth: int = 2) -> list[np.ndarray] | None:
        """Joint waypoints from q0 (at p0) to p1 keeping the tip on the line: with the
        torso held where it is (:attr:`PlanConfig.hold_torso`) where the arm alone keeps
        the line, else with the torso moving too."""
        k = self._torso
        if self.cfg.hold_torso and k is not None:
            out = self._straight(q0, p0, p1, approach, depth, {k: float(q0[k])})
            if out is not None:
                return out
        return self._straight(q0, p0, p1, approach, depth, None)

    def _straight(self, q0, p0, p1, approach, depth, fixed) -> list[np.ndarray] | None:
        q1 = self.solve(p1, approach, q0, local=True, fixed=fixed)
        if q1 is None:
            return None
        if self.line_ok(q0, q1, p0, p1):
            return [q1]
        if depth == 0:
            return None
        mid = 0.5 * (p0 + p1)
        a = self._straight(q0, p0, mid, approach, depth - 1, fixed)
        if a is None:
            return None
        b = self._straight(a[-1], mid, p1, approach, depth - 1, fixed)
        return None if b is None else a + b

    def axis_turn(self, traj: JointTrajectory, axis: np.ndarray) -> float:
        """rad: the largest angle between the cup's axis along ``traj`` and ``axis``."""
        x = self.kin.fk(traj.positions)[:, :3, 0]
        return float(np.arccos(np.clip(x @ np.asarray(axis, float), -1.0, 1.0)).max())

    def level_carry(self, q0, p0, p1, axis0, axis1) -> list[np.ndarray] | None:
        """Joint waypoints from q0 (at p0) to p1 every :attr:`PlanConfig.carry_step` m
        along the line, each solved on the previous one's branch with the cup's axis turned
        evenly from ``axis0`` to ``axis1`` (the drop pose's, the same where the drop keeps
        the lift's axis), so that the carry turns it no more than the two differ (None: a
        waypoint out of reach)."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        a0, a1 = np.asarray(axis0, float), np.asarray(axis1, float)
        angle = float(np.arccos(np.clip(a0 @ a1, -1.0, 1.0)))
        if angle > np.pi - 1e-3:  # opposite axes: no one way to turn between them
            return None
        n = max(1, int(np.ceil(np.linalg.norm(p1 - p0) / self.cfg.carry_step)))
        out, q = [], q0
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            if angle < 1e-6:
                a = a0
            else:  # slerp
                a = (np.sin((1 - s) * angle) * a0 + np.sin(s * angle) * a1) / np.sin(angle)
            q = self.solve(p0 + s * (p1 - p0), a / np.linalg.norm(a), q, local=True)
            if q is None:
                return None
            out.append(q)
        return out

    def _carry_routes(self, top, q_drop, p_start, drop, a):
        """The carry's joint waypoints to try, in turn (made as asked for: the level carry
        costs a dozen IK solves): direct; with :attr:`PlanConfig.carry_tilt`, along the
        line, the cup turned evenly from the lift's axis ``a`` to the drop pose's, or,
        where that line leaves the reach, to pointing down; then through each hub."""
        routes = self.routes(top, q_drop)
        yield routes[0]
        if self.cfg.carry_tilt is not None:
            a_drop, down = self.kin.fk(q_drop)[:3, 0], np.array([0.0, 0.0, -1.0])
            ends = [a_drop] if a_drop @ down > 1.0 - 1e-6 else [a_drop, down]
            for a_end in ends:
                level = self.level_carry(top, p_start, np.asarray(drop, float), a, a_end)
                if level is not None:
                    yield [top, *level]
                    break
        yield from routes[1:]

    def sphere_centres(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,S,3) world centres and (N,S) radii of the arm's collision spheres at q (N,8)."""
        return arm_spheres(self.kin, q)

    def collides(
        self,
        traj: JointTrajectory,
        scene: CollisionScene | None,
        skip_tool: bool = False,
        exclude_instance: int | None = None,
        exclude_near: tuple[np.ndarray, float] | None = None,
    ) -> str | None:
        """Why the arm along ``traj`` hits the cloud or the table, or None. Checked at
        samples no sphere moves more than :attr:`PlanConfig.check_step` between."""
        c, r = self.sphere_centres(traj.positions)
        moved = np.r_[0.0, np.linalg.norm(np.diff(c, axis=0), axis=-1).max(axis=1)]
        idx = spaced(moved, self.cfg.check_step)
        q, c, r = traj.positions[idx], c[idx], r[idx]
        names = SPHERE_LINKS
        why = self_collision(c, r) or body_collision(self.kin, q, c, r)
        if why is not None:
            return why
        surfaces = arm_surfaces(str(self.kin.urdf)) if self.cfg.mesh_check else {}
        confirm = _Confirm(self.kin, q, surfaces, FETCH.sphere_tol)
        tool = np.array([n == "gripper_link" for n in names])
        if len(self.walls):
            # the tool's spheres hold 2 mm over its radius and reach objects lying against
            # a wall; the arm keeps the cloud's clearance
            margin = np.where(tool, 0.0, self.cfg.clearance)
            closest = np.clip(c[:, :, None], self.walls[:, 0], self.walls[:, 1])  # (N,S,4,3)
            gap = np.linalg.norm(c[:, :, None] - closest, axis=-1).min(axis=2) - r
            k = confirm.first(gap, margin, lambda p: _box_gap(p, self.walls) < self.cfg.clearance)
            if k is not None:
                return f"{names[k]} would hit the bin's wall"
        skip = np.array([skip_tool and n in ("gripper_link", "wrist_roll_link") for n in names])
        # vs the table slab (|x|, |y| < table_half, z in [-0.04, 0]); the spheres may dip
        # 2 mm into it (the tool's reach objects lying on it), the meshes not at all
        h = self.table_half
        slab = np.array([[[-h, -h, -0.04], [h, h, 0.0]]])
        gap = np.linalg.norm(c - np.clip(c, slab[0, 0], slab[0, 1]), axis=-1) - r
        gap[:, skip] = np.inf
        k = confirm.first(gap, -0.002, lambda p: _box_gap(p, slab) <= 0.0)
        if k is not None:
            return f"{names[k]} would hit the table"
        if scene is not None:
            cl = self.cfg.clearance
            bound = float(r.max()) + cl + FETCH.sphere_tol
            near = scene.nearest(c.reshape(-1, 3), bound, exclude_instance, exclude_near)
            gap = near.reshape(r.shape) - r
            gap[:, skip] = np.inf
            k = confirm.first(
                gap,
                cl,
                lambda p: bool(np.any(scene.nearest(p, cl, exclude_instance, exclude_near) < cl)),
            )
            if k is not None:
                return f"{names[k]} would hit the scene"
        return None

    def carried_hits(
        self,
        traj: JointTrajectory,
        held: tuple[np.ndarray, np.ndarray] | None,
        scene: CollisionScene | None,
        target: int | None,
    ) -> str | None:
        """Why the object held on the cup would hit the cloud (other instances) or the
        table along ``traj``, or None. ``held``: its box (:func:`held_volume`, world axes
        at the grasp) and the tip's pose at the contact; the box rides on the tip. Planners
        that check only the arm sweep the carried object through the pile.

        Each cloud point near a sample is taken into the box's frame and tested against
        the box grown by the clearance, rather than filling the box with points for the
        KD-tree: a box reaching down to the table holds hundreds of them, and the fill
        made the whole plan 15x slower (``benchmarks/bench_planning.py``)."""
        if held is None:
            return None
        box, t_c = held
        corners = (box_corners(box) - t_c[:3, 3]) @ t_c[:3, :3]  # in the tip frame
        tips = self.kin.fk(traj.positions)
        # how far the box can move between samples: the tip's travel plus its turn times
        # the box's reach from the tip
        reach = float(np.linalg.norm(corners, axis=1).max())
        d_p = np.linalg.norm(np.diff(tips[:, :3, 3], axis=0), axis=1)
        rel = np.einsum("nji,njk->nik", tips[:-1, :3, :3], tips[1:, :3, :3])
        turn = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
        tips = tips[spaced(np.r_[0.0, d_p + turn * reach], self.cfg.check_step)]
        rot, pos = tips[:, :3, :3], tips[:, :3, 3]
        now = corners @ np.transpose(rot, (0, 2, 1)) + pos[:, None]  # (S, 8, 3)
        h = self.table_half
        # the box is convex and the table top a plane: its lowest point is a corner
        on_table = (np.abs(now[..., 0]) < h) & (np.abs(now[..., 1]) < h)
        if np.any(on_table & (now[..., 2] < -0.005)):
            return "the carried object would hit the table"
        if scene is None or scene.tree is None:
            return None
        # a = rot_k @ R_c^T turns the grasp-time world into the sample's; a point x there
        # sat at (x - p_k) @ a + c_p when the box was placed
        a = rot @ t_c[:3, :3].T
        centre, half = box.mean(axis=0), (box[1] - box[0]) / 2 + self.cfg.clearance
        centres = (centre - t_c[:3, 3]) @ a.transpose(0, 2, 1) + pos
        near = scene.tree.query_ball_point(centres, float(np.linalg.norm(half)))
        counts = np.array([len(n) for n in near])
        if not counts.any():
            return None
        k = np.repeat(np.arange(len(near)), counts)
        idx = np.concatenate([np.asarray(n, np.int64) for n in near if len(n)])
        if target is not None:
            other = scene.instance[idx] != target
            k, idx = k[other], idx[other]
        x = np.einsum("mi,mij->mj", scene.points[idx] - pos[k], a[k]) + t_c[:3, 3]
        if np.any(np.all(np.abs(x - centre) <= half, axis=1)):
            return "the carried object would hit the scene"
        return None

    # ------------------------------------------------------------------ a whole pick
    def plan_pick(
        self,
        q_now: np.ndarray,
        q_home: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        scene: CollisionScene | None,
        target: int | None,
        drop: np.ndarray,
        held: np.ndarray | None = None,
    ) -> PickPlan | PlanFailure:
        """The six segments of one pick, or why it cannot be planned. ``scene``: the observed
        cloud for collision checks; ``target``: the instance id being picked (its points do
        not count against the approach, lift and place); ``held``: the target's observed
        points (world frame, before the pick), carried with the cup and checked against
        the scene on the way to the drop box (raised first where needed)."""
        t0 = time.perf_counter()
        self.fresh()
        ik0, rk0 = self._ik_s, self._ruckig_s
        cfg = self.cfg
        p = np.asarray(position, float)
        a = np.asarray(rotation, float)[:, 0]
        p_contact = p + cfg.press * a
        first_failure = None
        tried: list[np.ndarray] = []
        # the pre-grasp nearest the arm now first; then the one nearest each hub (another
        # branch of the arm: elbow and wrist elsewhere), whose transit through that hub can
        # clear the table where the first one's cannot
        for seed in [None, *self.hub_configs()]:
            q_pre = None
            for back in (cfg.pregrasp, cfg.pregrasp_near):
                p_pre = p - back * a
                if seed is None:
                    q_pre = self.solve(p_pre, a, q_now, q_home, free=True, scene=scene)
                else:
                    q_pre = self.solve(p_pre, a, seed, local=True, free=True, scene=scene)
                if q_pre is not None:
                    break
            if q_pre is None or any(np.abs(q_pre - t).max() < 0.1 for t in tried):
                continue  # none, or the same branch as one tried already
            tried.append(q_pre)
            res = self._plan_from(
                q_now, q_home, p, a, p_contact, p_pre, q_pre, scene, target, drop, held, t0
            )
            if isinstance(res, PickPlan):
                res.ik_seconds, res.ruckig_seconds = self._ik_s - ik0, self._ruckig_s - rk0
                return res
            first_failure = first_failure or res
        if first_failure is None:
            why = (
                "pre-grasp unreachable (no IK solution)"
                if self._refused is None
                else f"{PREGRASP_CLASH} ({self._refused})"
            )
            return PlanFailure(why, time.perf_counter() - t0)
        first_failure.seconds = time.perf_counter() - t0
        return first_failure

    def _approach(self, q_pre, p_pre, p_contact, a) -> list[np.ndarray] | None:
        """Joint waypoints of the straight approach from ``q_pre`` (at ``p_pre``) to the
        contact: its last :attr:`PlanConfig.touch` m on a straight segment of their own
        (None: unreachable)."""
        touch = self.cfg.touch
        if touch <= 0 or touch >= np.linalg.norm(p_contact - p_pre):
            return self.straight(q_pre, p_pre, p_contact, a)
        p_touch = p_contact - touch * a
        near = self.straight(q_pre, p_pre, p_touch, a)
        if near is None:
            return None
        last = self.straight(near[-1], p_touch, p_contact, a)
        return None if last is None else near + last

    def _lift_along_approach(self, q_back, p_back, a):
        """(pull, lift) back out along the approach axis, for a grasp whose straight-up lift
        is out of reach: at the rim of the reach a tilted grasp's vertical line can leave
        the arm's workspace where the approach's own axis, which the approach came down,
        stays in it (twin level 1, 2026-12-24: 3 of the 8 objects left were "straight lift
        unreachable"; on an empty table 2 of 9 such grasps of a grid plan this way). As far
        as a rise of ``lift_low`` needs, the first ``pull`` m at the pull speed; (None,
        None) where that line is out of reach too or the axis is too flat to rise (over 70
        degrees from straight down)."""
        cfg = self.cfg
        rise = float(-a[2])  # m gained per m backed out (a points into the surface)
        if rise < np.cos(np.radians(70.0)):
            return None, None
        p_pull = p_back - min(cfg.pull, cfg.lift_low) / rise * a
        pull = self.straight(q_back, p_back, p_pull, a) if cfg.pull > 0 else []
        if pull is None:
            return None, None
        end = p_back - (cfg.lift_low / rise) * a
        lift = self.straight(pull[-1] if pull else q_back, p_pull, end, a)
        return (pull, lift) if lift is not None else (None, None)

    def _plan_from(
        self, q_now, q_home, p, a, p_contact, p_pre, q_pre, scene, target, drop, held, t0
    ) -> PickPlan | PlanFailure:
        """The rest of :meth:`plan_pick` from one pre-grasp solution ``q_pre``."""
        cfg = self.cfg
        # via points above the pre-grasp keep the transit clear of the table and the pile
        vias = []
        for p_via in (p_pre + np.array([0.0, 0.0, h]) for h in cfg.via_heights):
            # on the pre-grasp's branch first: a via on another branch swung the upper arm
            # and wrist ~4 rad between the via and the pre-grasp (a 5 s leg of an 11 s
            # transit, twin level-2 scene 1003)
            qv = self.solve(p_via, a, q_pre, local=True, free=True)
            if qv is None:
                qv = self.solve(p_via, a, q_pre, free=True)
            if qv is not None:
                vias.append(qv)
        # no via the arm can reach clear of its own body (a tilted grasp near the robot
        # leaning away from it: twin level 1, scene 1004, two objects at x = -0.18 m left
        # "via point above the pre-grasp unreachable"): straight to the pre-grasp, the
        # transit checked against the pile as any
        direct = not vias
        approach = self._approach(q_pre, p_pre, p_contact, a)
        if approach is None:
            return PlanFailure("straight approach unreachable", time.perf_counter() - t0)
        back, p_back = [], p_contact
        if cfg.retreat > 0:
            p_back = p_contact - cfg.retreat * a
            back = self.straight(approach[-1], p_contact, p_back, a)
            if back is None:
                return PlanFailure(
                    "retreat along the approach unreachable", time.perf_counter() - t0
                )
        q_back = back[-1] if back else approach[-1]
        # the pull (the lift's first ``pull`` m, at ``pull_speed``), then the rest
        p_pull = p_back + np.array([0.0, 0.0, cfg.pull])
        pull = self.straight(q_back, p_back, p_pull, a) if cfg.pull > 0 else []
        lift = None
        if pull is not None:
            q_pull = pull[-1] if pull else q_back
            for up in (cfg.lift, cfg.lift_low):
                lift = self.straight(q_pull, p_pull, p_back + np.array([0.0, 0.0, up]), a)
                if lift is not None:
                    break
        if lift is None:
            pull, lift = self._lift_along_approach(q_back, p_back, a)
        if lift is None:
            return PlanFailure("straight lift unreachable", time.perf_counter() - t0)
        # carry the object with the cup as it was at the lift (its weight's moment about the
        # cup then stays the one the lift has held): a drop pose with the grasp's approach
        # axis, or with the cup pointing down if that one is out of reach
        q_drop = self.solve(np.asarray(drop, float), a, lift[-1], local=True, free=True)
        if q_drop is None:
            q_drop = self.solve(np.asarray(drop, float), a, lift[-1], q_home, free=True)
        if q_drop is None:
            q_drop = self.solve(
                np.asarray(drop, float), np.array([0.0, 0.0, -1.0]), lift[-1], q_home, free=True
            )
        if q_drop is None:
            return PlanFailure("drop point unreachable", time.perf_counter() - t0)
        p_top = self.kin.fk(lift[-1])[:3, 3]

        q_c = approach[-1]
        segs = {
            "transit": None,
            "approach": self.chain([q_pre, *approach], cfg.slow),
            # its own segment so that an approach stopped where the seal formed (before
            # the contact) backs out to where the lift starts (deploy.pick.execute_pick)
            "retreat": self.chain([q_c, *back], cfg.pull_speed) if back else self.segment(q_c, q_c),
            "lift": JointTrajectory.concat(
                [
                    self.chain([q_back, *pull], cfg.pull_speed)
                    if pull
                    else self.segment(q_back, q_back),
                    self.chain([(pull or [q_back])[-1], *lift], cfg.slow),
                ]
            ),
            "place": None,
            "home": None,
        }
        held_box = None
        if held is not None and len(held):
            held_box = (held_volume(held), self.kin.fk(approach[-1]))
        # near the contact the cup and tool touch the target by design
        near = (p, 0.03)
        # the first via point whose transit is clear, direct or through a hub
        routes = (
            self.routes(q_now, q_pre)
            if direct
            else (r + [q_pre] for q_via in vias for r in self.routes(q_now, q_via))
        )
        segs["transit"], why = self.first_clear(routes, lambda tr: self.collides(tr, scene))
        if segs["transit"] is None:
            return PlanFailure(f"transit: {why}", time.perf_counter() - t0)
        for name, excl, skip in (
            ("approach", (target, near), True),
            ("retreat", (target, near), True),
            ("lift", (target, near), True),
        ):
            why = self.collides(segs[name], scene, skip, *excl)
            if why:
                return PlanFailure(f"{name}: {why}", time.perf_counter() - t0)
        why = None
        # the lowest raise whose carry clears the scene, the arm and the object and keeps
        # the cup within carry_tilt of the lift's axis; where none keeps it, the clear carry
        # that turns it least
        bound = None
        if cfg.carry_tilt is not None:
            # a drop pose with the cup pointing down (the lift's axis out of reach there)
            # sets the least turn any carry can make
            a_drop = self.kin.fk(q_drop)[:3, 0]
            least_turn = float(np.arccos(np.clip(a @ a_drop, -1.0, 1.0)))
            bound = max(cfg.carry_tilt, least_turn + np.radians(1.0))

        def home_from(q):
            """The way home from the drop point, checked like the rest (it passes the head)."""
            return self.first_clear(self.routes(q, q_home), lambda tr: self.collides(tr, None))

        # (turn, place segment, where it ends, the way home from there where not q_drop)
        least: tuple[float, JointTrajectory, np.ndarray, JointTrajectory | None] | None = None
        for up in cfg.carry_raise:
            r = []
            if up > 0:  # straight up from the top of the lift (planned only where needed)
                r = self.straight(lift[-1], p_top, p_top + np.array([0.0, 0.0, up]), a)
                if r is None:
                    continue
            top = r[-1] if r else lift[-1]
            up_seg = [self.chain([lift[-1], *r], cfg.slow)] if r else []
            p_start = p_top + np.array([0.0, 0.0, up])
            for route in self._carry_routes(top, q_drop, p_start, drop, a):
                carry = self.chain(route, cfg.carry)
                w = self.collides(carry, scene, False, target) or self.carried_hits(
                    carry, held_box, scene, target
                )
                if w is not None:
                    why = why or w  # the lowest raise's direct route is the reason reported
                    continue
                home = None
                if route[-1] is not q_drop:  # a level carry ends on its own branch
                    home, _ = home_from(route[-1])
                    if home is None:
                        continue
                turn = 0.0 if bound is None else self.axis_turn(carry, a)
                if least is None or turn < least[0]:
                    least = (turn, JointTrajectory.concat([*up_seg, carry]), route[-1], home)
                if bound is None or turn <= bound:
                    break
            if least is not None and (bound is None or least[0] <= bound):
                break
        why = why or "no raise above the lift is reachable"
        if least is None:
            return PlanFailure(f"place: {why}", time.perf_counter() - t0)
        segs["place"], q_drop, segs["home"] = least[1], least[2], least[3]
        if segs["home"] is None:
            segs["home"], why = home_from(q_drop)
            if segs["home"] is None:
                return PlanFailure(f"home: {why}", time.perf_counter() - t0)
        key = dict(pre=q_pre, contact=approach[-1], lift=lift[-1], drop=q_drop)
        return PickPlan(segs, key, time.perf_counter() - t0)

    # ------------------------------------------------------------------ a push
    def plan_push(
        self,
        q_now: np.ndarray,
        q_home: np.ndarray,
        start: np.ndarray,
        end: np.ndarray,
        scene: CollisionScene | None,
        target: int | None,
        rise: float = 0.10,
    ) -> PickPlan | PlanFailure:
        """A push with the cup pointing down (:mod:`deploy.nudge`): transit to ``rise`` m
        above ``start``, straight down to it ("approach"), straight along the table to
        ``end`` ("push", the cup's tip at the same height), straight up ``rise`` m ("lift")
        and home. The cup and tool touch the pushed object and what it shoves by design:
        the rest of the arm must clear the scene (``target``'s points excluded) on every
        segment, and the transit clears it whole."""
        t0 = time.perf_counter()
        self.fresh()
        ik0, rk0 = self._ik_s, self._ruckig_s
        cfg = self.cfg
        down = np.array([0.0, 0.0, -1.0])
        p0, p1 = np.asarray(start, float), np.asarray(end, float)
        up = np.array([0.0, 0.0, rise])
        q_pre = self.solve(p0 + up, down, q_now, q_home, free=True)
        if q_pre is None:
            return PlanFailure("above the push start unreachable (no IK solution)", 0.0)
        descend = self.straight(q_pre, p0 + up, p0, down)
        if descend is None:
            return PlanFailure("straight descent to the push start unreachable", 0.0)
        push = self.straight(descend[-1], p0, p1, down, depth=3)
        if push is None:
            return PlanFailure("straight push unreachable", 0.0)
        rise_q = self.straight(push[-1], p1, p1 + up, down)
        if rise_q is None:
            return PlanFailure("straight rise after the push unreachable", 0.0)

        segs: dict[str, JointTrajectory | None] = {}
        routes = self.routes(q_now, q_pre)
        segs["transit"], why = self.first_clear(routes, lambda tr: self.collides(tr, scene))
        if segs["transit"] is None:
            return PlanFailure(f"transit: {why}", time.perf_counter() - t0)
        segs["approach"] = self.chain([q_pre, *descend], cfg.slow)
        segs["push"] = self.chain([descend[-1], *push], cfg.slow)
        segs["lift"] = self.chain([push[-1], *rise_q], cfg.slow)
        for name in ("approach", "push", "lift"):
            w = self.collides(segs[name], scene, True, target)
            if w:
                return PlanFailure(f"{name}: {w}", time.perf_counter() - t0)
        segs["home"], why = self.first_clear(
            self.routes(rise_q[-1], q_home), lambda tr: self.collides(tr, scene, False, target)
        )
        if segs["home"] is None:
            return PlanFailure(f"home: {why}", time.perf_counter() - t0)
        key = dict(pre=q_pre, start=descend[-1], end=push[-1], up=rise_q[-1])
        plan = PickPlan(segs, key, time.perf_counter() - t0)
        plan.ik_seconds, plan.ruckig_seconds = self._ik_s - ik0, self._ruckig_s - rk0
        return plan


def make_planner(
    workspace: Workspace,
    cup: CupSpec,
    cfg: PlanConfig = PlanConfig(),
    description: RobotDescription = FETCH,
) -> Planner:
    """The planner of the suction Fetch with ``cup`` standing where ``workspace`` says."""
    from deploy.robot.fetch_model import suction_fetch

    limits = description.limits()
    kin = FetchKinematics(suction_fetch(cup), workspace.base_pose, limits.bounds)
    return Planner(kin, limits, cfg, workspace)
