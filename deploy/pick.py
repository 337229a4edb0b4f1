"""The pick loops: observe, segment, score, filter, rank, plan, execute, verify, place.

``pick_all`` clears every object matching the prompt; ``pick`` takes only the matching
ones and, while none is visible, clears the others to uncover them (the paper's search).
The grasp source is a policy name and the masks come from a segmenter
(:mod:`policy.segmentation`: ``geometric`` by default, from RGB-D alone), so the loop runs
the same on the twin and on a real robot.

A segmenter's instance ids hold for one frame only. What the loop must remember across
frames (where grasps failed, which objects it gave up on) it keeps as points in the world:
a failure is the spot the cup was on, and each new frame's instance under that spot is the
object that failed. Where the robot is the twin, each attempt is also credited to the true
object under the chosen instance (the renderer's masks), for reports only.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from deploy.log.trial_log import as_logged
from deploy.nudge import NUDGE, NudgeConfig, is_nudge, nudge_targets, out_of_reach, pushes
from deploy.planning.planner import CollisionScene, PickPlan, PlanConfig, Planner, make_planner
from deploy.robot.workspace import Workspace
from deploy.types import (
    STOPPED,
    AttemptRecord,
    ExecResult,
    JointTrajectory,
    Robot,
    RobotObservation,
    TwinOracle,
    VacuumEvent,
    ViewFrame,
    empty_trajectory,
)
from deploy.views import InstanceFusion, ViewConfig, instance_points, merge_ranked, relabel
from policy.layer import LayerConfig, predict
from policy.observation import ObservationError, normals_from_depth
from policy.policies import get_policy
from policy.segmentation.base import Instance, Segmenter, SegmenterConfig
from policy.surface import instance_ids
from policy.wrench import GRAVITY
from sim.camera import View
from sim.errors import ConfigError
from sim.suction.cup import CupSpec

if TYPE_CHECKING:
    from deploy.robot.twin import TwinConfig
    from deploy.ros.ros2_fetch import Ros2Config

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PickConfig:
    policy: str = "analytic"
    checkpoint: str | None = None  #: pointnet's network (None: the shipped checkpoint)
    prompt: str = "all objects"
    max_attempts: int | None = None  #: None: 2 x objects + 3; 0: no attempt (nothing moves)
    #: ranked grasps tried for planning before giving up on an observation; None: no cap,
    #: so an observation is given up on only when every visible target has been tried
    #: (``per_object`` grasps each). A cap (the earlier 40) ended bin runs with most objects
    #: never tried: the first eight out of reach used it up.
    top_k: int | None = None
    per_object: int = 5  #: at most this many grasps tried on one object (reach is per object)
    load_points: int = 10  #: an object with this many 5 mm voxels of others on top is loaded
    min_points: int = 60  #: an instance with fewer visible points is not a target
    lift_check: float = 0.05  #: m the held object must have risen
    #: a seal whose strain (:meth:`deploy.types.Robot.seal_strain`) passes this during the
    #: lift is slipping: the object is set down where it was, not dropped from the height
    #: it reached (None: never; a robot without a strain reading never detects a slip).
    #: Lifts out of a bin strain the seal as the object is pulled free, then relax: of 13
    #: lifts that held (twin, mix scenes 1000-1001, detection off, the bend drive before
    #: 2026-12-24), 7 peaked above 0.8 and 3 above 0.95, so 0.8 set down more good lifts
    #: than it caught breaking ones. A seal loaded to its force or torque limit strains
    #: 0.67 or 0.72 (``sim.suction.dynamics``): past that the capped drive gives way
    slip_strain: float | None = 0.95
    #: the approach stops where the vacuum seals, as a gripper with a vacuum sensor's
    #: guarded move does, instead of pressing on to the planned contact (``press`` m past
    #: the observed surface). Off by default: in the twin it picked no more (level 2,
    #: bins 1000-1009: 361 / 409 attempts and 361 / 399 objects, against 369 / 412 and
    #: 369 / 399 pressing on; docs/deploy.md, issue 17, tenth session), though it
    #: rescued the one pressed-in shear it was made for
    seal_stop: bool = False
    layer: LayerConfig = field(default_factory=lambda: LayerConfig(min_score=0.2))
    #: where no grasp of ``layer`` can be planned: more candidates, a tighter safety margin
    fallback_layer: LayerConfig | None = field(
        default_factory=lambda: LayerConfig(per_object=96, margin=0.005, min_score=0.1)
    )
    plan: PlanConfig = field(default_factory=PlanConfig)
    search: bool = False  #: clear non-matching objects while no target is visible
    #: a grasp whose estimated moment of its object's weight about the contact
    #: (:func:`weight_moments`) exceeds this share of the cup's torque limit is tried after
    #: the others, those nearest the object's centre first (None: policy order only). Seals
    #: breaking during the lift were the most common failure in the bins
    moment_fraction: float | None = 0.7
    #: a grasp with another object's observed surface within ``buried_radius`` m of it
    #: (horizontally) more than ``buried_depth`` m above it is down in the pile
    #: (:func:`buried`): such grasps are tried after the others of their group (None: no
    #: such ordering). Of the 425 attempts of the level-2 Table III runs (twin, 10 scenes,
    #: code d769a51), the 116 on such grasps picked 50 % and set 36 % down, slipping as the
    #: neighbours dragged; the other 309 picked 83 % and set 7 % down
    buried_radius: float = 0.08
    buried_depth: float | None = 0.05
    #: how many head views an attempt takes, and where from (deploy.views)
    views: ViewConfig = field(default_factory=ViewConfig)
    #: an object whose grasps failed this many times is given up on (left where it is and
    #: reported), as an operator would rather than hammering an object the cup cannot hold;
    #: None: keep trying until the attempts run out
    give_up_after: int | None = 2
    #: where an observation gives no plannable grasp: push an object it sees and look
    #: again instead of ending the run, up to ``in_a_row`` times between successful picks
    #: (:mod:`deploy.nudge`)
    nudge: NudgeConfig = field(default_factory=NudgeConfig)

    def __post_init__(self):
        if self.max_attempts is not None and self.max_attempts < 0:
            raise ConfigError(f"--max-attempts {self.max_attempts}: must be 0 or more")
        if self.moment_fraction is not None and not self.moment_fraction > 0:
            raise ConfigError(
                f"moment_fraction {self.moment_fraction}: a share of the cup's torque limit "
                "> 0, or None to rank by the policy alone"
            )
        if not self.buried_radius > 0 or not (self.buried_depth is None or self.buried_depth >= 0):
            raise ConfigError(
                f"buried_radius {self.buried_radius} m, buried_depth {self.buried_depth} m: "
                "the radius must be > 0 and the depth >= 0 (None: no ordering by depth)"
            )
        if self.give_up_after is not None and self.give_up_after < 1:
            raise ConfigError(
                f"give_up_after {self.give_up_after}: must be 1 or more, or None for never "
                "(--give-up-after 0)"
            )


@dataclass(frozen=True)
class RunConfig:
    """Everything a ``pick-all`` / ``pick`` run depends on, and the only input of one:
    logged whole in the MCAP metadata (``run``), from which ``deploy replay`` rebuilds it
    (:meth:`from_dict`). The robot and the workspace it stands in are logged beside it."""

    robot: str  #: "sim" (the twin) or "ros2", after ``--robot auto`` chose
    robot_choice: str  #: why that robot ("--robot sim", "auto: ...")
    pick: PickConfig
    segmenter: SegmenterConfig
    cup: str  #: preset name or YAML file
    twin: TwinConfig | None = None  #: the twin's scene; None on a real robot
    ros2: Ros2Config | None = None  #: the ROS 2 interfaces; None on the twin
    #: the head camera's calibration file as it was read (calibration.result's mapping),
    #: and where from; None: uncalibrated (the URDF's camera)
    camera_calibration: dict | None = None
    camera_calibration_file: str | None = None

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "run") -> RunConfig:
        from deploy.robot.twin import TwinConfig
        from deploy.ros.ros2_fetch import Ros2Config
        from sim.dataclass_io import from_dict

        return from_dict(cls, data, where, dict(TwinConfig=TwinConfig, Ros2Config=Ros2Config))


@dataclass
class RunResult:
    attempts: list[AttemptRecord]
    cleared: bool
    remaining: list[int]
    seconds: float
    stopped: str = ""  #: why the run ended before the table was clear (e.g. nothing reachable)
    given_up: list[int] = field(default_factory=list)  #: objects left after repeated failures
    #: each object left (twin: its true id) -> why: given up after failed attempts, no grasp
    #: of it could be planned (the first planner reason), seen in the last frame but no
    #: candidate of it ranked (the layer stage that dropped them), or never a target
    #: (hidden under others, or not segmented as an object)
    left: dict[int, str] = field(default_factory=dict)
    #: twin: each object left -> how many spots of its exact surface a cup could seal and
    #: reach as it lies (:func:`sim.annotate.sealable_spots`; 0: none, whatever the camera
    #: saw), and the objects left that the last frame showed
    left_sealable: dict[int, int] = field(default_factory=dict)
    left_seen: list[int] = field(default_factory=list)
    #: the nudges the run made (:mod:`deploy.nudge`), in order: not pick attempts
    nudges: list[AttemptRecord] = field(default_factory=list)
    #: twin: objects that left the table (struck, pushed or dropped off it) without a pick
    knocked_off: list[int] = field(default_factory=list)

    @property
    def successes(self) -> int:
        return sum(a.success for a in self.attempts)


@dataclass
class Perception:
    """One frame as the loop sees it, from one back-projection of its depth image."""

    arm_free: np.ndarray  #: float32 (H,W) m: the depth with the robot's own arm removed
    workspace: np.ndarray  #: float32 (H,W) m: of that, only the workspace box (0 elsewhere)


def perceive(
    obs: RobotObservation, planner: Planner, crop: np.ndarray, margin: float = 0.02
) -> Perception:
    """The frame's depth without the robot's own arm (pixels whose point lies within the
    arm's collision spheres, plus ``margin``, at the observed joint state get depth 0),
    and that depth within the ``crop`` box, what a segmenter gets."""
    from sim.cloud import backproject

    pts, valid = backproject(obs.depth, obs.K, obs.cam_to_world)
    c, r = planner.sphere_centres(np.asarray(obs.joint_positions, float)[None])
    c, r = c[0], r[0] + margin
    lo, hi = (c - r[:, None]).min(axis=0), (c + r[:, None]).max(axis=0)
    idx = np.nonzero(valid & np.all((pts >= lo) & (pts <= hi), axis=1))[0]
    d2 = ((pts[idx, None, :] - c[None]) ** 2).sum(axis=2)
    arm = np.zeros(len(pts), bool)
    arm[idx[(d2 < (r**2)[None]).any(axis=1)]] = True
    depth = np.asarray(obs.depth, np.float32).reshape(-1)
    arm_free = np.where(arm, 0.0, depth).astype(np.float32)
    inside = valid & ~arm & np.all((pts >= crop[0]) & (pts <= crop[1]), axis=1)
    shape = obs.depth.shape
    return Perception(
        arm_free.reshape(shape), np.where(inside, depth, 0.0).astype(np.float32).reshape(shape)
    )


def to_policy_observation(
    obs: RobotObservation,
    seg: np.ndarray,
    crop: np.ndarray,
    planner: Planner | None = None,
    depth: np.ndarray | None = None,
):
    """The policy's view of an observation: normals from the depth image, the robot's own
    arm filtered out (with ``planner``'s spheres, unless ``depth`` is already filtered),
    cropped to the workspace; ``seg``: the segmenter's instance ids."""
    from policy.observation import SensorModel, observation_from_view

    if depth is None:
        depth = obs.depth if planner is None else perceive(obs, planner, crop).arm_free
    normals = normals_from_depth(depth, obs.K, obs.cam_to_world)
    view = View(obs.rgb, depth, seg, normals, obs.K, obs.cam_to_world)
    return observation_from_view(view, crop=crop, sensor=SensorModel(obs.depth_model))


class NoMatchError(ConfigError):
    """The prompt names nothing the camera sees (and the run does not search)."""


@dataclass
class LoopMemory:
    """What the loop remembers across frames, as world points (instance ids change)."""

    #: (world spot of a failed grasp, the object credited with it) per failure
    failures: list[tuple[np.ndarray, int]] = field(default_factory=list)
    picked_targets: int = 0  #: successful picks of an object the prompt names
    on_target: bool = True  #: the last attempt was on an object the prompt names (not search)
    seen: list[str] = field(default_factory=list)  #: labels of the last frame's instances
    #: world points of each nudge so far: the pushed object's centre and the push's end
    nudged: list[np.ndarray] = field(default_factory=list)
    nudges: int = 0  #: nudges made in the run
    nudges_in_a_row: int = 0  #: nudges since the last successful pick

    def failures_in(self, points: np.ndarray, instance: np.ndarray, radius: float = 0.02):
        """The failures as (this frame's instance id, spot): the instance whose observed
        point is nearest the spot, within ``radius`` m (-1 if none is)."""
        if not self.failures or len(points) == 0:
            return [(-1, p) for p, _ in self.failures]
        from scipy.spatial import cKDTree

        tree = cKDTree(points)
        out = []
        for spot, _ in self.failures:
            d, i = tree.query(spot)
            out.append((int(instance[i]) if d <= radius else -1, spot))
        return out


def pick_all(
    robot: Robot,
    cup: CupSpec,
    cfg: PickConfig = PickConfig(),
    segmenter: Segmenter | None = None,
    on_attempt: Callable[[AttemptRecord], None] | None = None,
    oracle: TwinOracle | None = None,
) -> RunResult:
    """Repeat attempts until no target is visible or the attempts run out.

    ``segmenter`` defaults to ``geometric``. :class:`NoMatchError` when the first frame
    holds nothing the prompt names and ``cfg.search`` is off. ``oracle`` (the twin's
    truth, never used to pick) credits attempts to true objects, checks that a held
    object rose, and says what is left on the table; without one (a real robot) the run
    is cleared when no target is visible any more, and the attempt budget counts the
    first frame's instances."""
    from policy.segmentation import SegmenterConfig, get_segmenter
    from policy.segmentation.prompt import parse_prompt

    t_run = time.perf_counter()
    parse_prompt(cfg.prompt)  # a prompt that names nothing is refused before any motion
    segmenter = segmenter or get_segmenter(SegmenterConfig("geometric"))
    policy = get_policy(cfg.policy, checkpoint=cfg.checkpoint)
    planner = make_planner(robot.workspace, cup, cfg.plan, robot.description)
    crop = robot.workspace.crop
    max_attempts = cfg.max_attempts
    if max_attempts is None and oracle is not None:
        max_attempts = 2 * len(oracle.catalogue()) + 3
    attempts: list[AttemptRecord] = []
    memory = LoopMemory()
    cleared = False
    stopped_reason = ""
    given_up: set[int] = set()
    unplannable: dict[int, str] = {}
    no_grasp: dict[int, str] = {}
    nudges: list[AttemptRecord] = []
    while max_attempts is None or len(attempts) < max_attempts:
        index = len(attempts) + len(nudges)  # the record's place in the log
        rec = attempt(robot, cup, cfg, policy, planner, segmenter, crop, index, memory, oracle)
        if max_attempts is None:  # a real robot: 2 x the instances of the first frame + 3
            max_attempts = 2 * len(memory.seen) + 3
        if rec is None:  # nothing (left) to pick
            if not attempts and not nudges and not memory.picked_targets and not cfg.search:
                raise NoMatchError(no_match_message(cfg.prompt, len(memory.seen)))
            cleared = True
            if given_up:
                stopped_reason = f"gave up on {len(given_up)} object(s) after failed attempts"
            break
        if rec.planned is None:  # nothing moved: not an attempt; no visible target is reachable
            stopped_reason = rec.reason + (
                f"; nudge {rec.details['nudge']}" if "nudge" in rec.details else ""
            )
            log.warning("stopping: %s", stopped_reason)
            unplannable = rec.details.get("unplannable", {})
            no_grasp = rec.details.get("no_grasp", {})
            break
        if is_nudge(rec.details):  # the pile was pushed: not an attempt; look again
            nudges.append(rec)
            if on_attempt:
                on_attempt(rec)
            continue
        attempts.append(rec)
        # the twin says "path tolerance violated ..."; a ROS 2 controller "controller
        # aborted: path tolerance violated (...)"
        held = [
            a.reason.startswith("transit:") and "path tolerance violated" in a.reason
            for a in attempts[-2:]
        ]
        if len(held) == 2 and all(held):
            # the arm cannot leave where it stands: every transit is held back at once
            stopped_reason = (
                "the arm is held back where it stands (2 transits in a row stopped at the "
                "path tolerance): free it, then run again"
            )
            log.warning("stopping: %s", stopped_reason)
            if on_attempt:
                on_attempt(rec)
            break
        if rec.success:
            memory.picked_targets += int(memory.on_target)
            memory.nudges_in_a_row = 0
        elif rec.chosen >= 0:  # remember where it failed: the next attempts try elsewhere
            memory.failures.append((rec.candidate_positions[rec.chosen].copy(), rec.object_id))
            n_failed = sum(1 for _, oid in memory.failures if oid == rec.object_id)
            if cfg.give_up_after is not None and n_failed >= cfg.give_up_after:
                log.info("giving up on object %d after %d failed attempts", rec.object_id, n_failed)
                given_up.add(rec.object_id)
        if on_attempt:
            on_attempt(rec)
    else:
        stopped_reason = f"attempt budget of {max_attempts} used up"
    remaining: list[int] = []
    sealable: dict[int, int] = {}
    seen: list[int] = []
    gone: list[int] = []
    if oracle is not None:
        from sim.annotate import sealable_spots

        targets = _true_targets(oracle, cfg.prompt)
        remaining = [o for o in oracle.on_table() if o in targets]
        cleared = not remaining
        picked = {a.object_id for a in attempts if a.success}
        gone = sorted(o for o in targets if o not in remaining and o not in picked)
        if remaining:
            sealable = sealable_spots(oracle.geometry(), cup, remaining)
            truth = oracle.truth_masks()
            shown = set() if truth is None else set(np.unique(truth[truth > 0]).tolist())
            seen = [o for o in remaining if o in shown]
    if cleared and stopped_reason.startswith("attempt budget"):
        stopped_reason = ""  # the last attempt cleared the table
    return RunResult(
        attempts,
        cleared,
        remaining,
        time.perf_counter() - t_run,
        stopped_reason,
        sorted(given_up),
        left_reasons(remaining, attempts, given_up, unplannable, stopped_reason, no_grasp),
        sealable,
        seen,
        nudges,
        gone,
    )


def left_reasons(
    remaining: list[int],
    attempts: list[AttemptRecord],
    given_up: set[int],
    unplannable: dict[int, str],
    stopped: str,
    no_grasp: dict[int, str] | None = None,
) -> dict[int, str]:
    """Why each object ``remaining`` at the end was left (see :attr:`RunResult.left`);
    ``no_grasp``: the last frame's targets without a ranked grasp, and why."""
    no_grasp = no_grasp or {}
    failed: dict[int, int] = {}
    for a in attempts:
        if not a.success:
            failed[a.object_id] = failed.get(a.object_id, 0) + 1
    out = {}
    for o in remaining:
        if o in given_up:
            out[o] = f"given up after {failed.get(o, 0)} failed attempts"
        elif o in unplannable:
            out[o] = f"unplannable: {unplannable[o]}"
        elif stopped.startswith("attempt budget"):
            out[o] = "attempt budget used up"
        elif o in failed:
            out[o] = f"failed {failed[o]} attempts, then the run ended ({stopped})" + (
                f"; no grasp: {no_grasp[o]}" if o in no_grasp else ""
            )
        elif o in no_grasp:
            out[o] = f"seen, no grasp: {no_grasp[o]}"
        else:
            out[o] = "never a target (hidden under others, or not segmented)"
    return out


def first_look(
    robot: Robot, cup: CupSpec, segmenter: Segmenter, prompt: str, search: bool
) -> list[Instance]:
    """Observe once before a run starts (and before its log is opened): the instances the
    prompt names; :class:`NoMatchError` when there are none and the run would not search."""
    planner = make_planner(robot.workspace, cup, description=robot.description)
    obs = robot.observe()
    depth = perceive(obs, planner, robot.workspace.crop).workspace
    found = segmenter.segment(obs.rgb, depth, obs.K, prompt)
    if not found and not search:
        seen = segmenter.segment(obs.rgb, depth, obs.K, "all objects")
        raise NoMatchError(no_match_message(prompt, len(seen)))
    return found


def no_match_message(prompt: str, n_seen: int) -> str:
    return (
        f"--prompt {prompt!r}: nothing the camera sees matches (it sees {n_seen} object(s)); "
        "describe one of them by colour, shape or size, or use 'deploy pick' to search"
    )


def _true_targets(oracle: TwinOracle, prompt: str) -> set[int]:
    """The twin's objects the prompt names (its catalogue; for reports, never for picking)."""
    from policy.segmentation.prompt import match_catalogue, parse_prompt

    return match_catalogue(parse_prompt(prompt), oracle.catalogue())


def instance_labels(instances: list[Instance], shape) -> np.ndarray:
    """int32 (H, W) ids of ``instances``: an instance's ``object_id`` attribute where the
    segmenter knows it (``sim``), else its rank + 1; the better instance keeps a pixel."""
    out = np.zeros(shape, np.int32)
    for i in reversed(range(len(instances))):
        inst = instances[i]
        out[inst.mask] = int(inst.attributes.get("object_id", i + 1))
    return out


def credited_object(truth: np.ndarray | None, labels: np.ndarray, iid: int) -> int:
    """The true object under instance ``iid`` (the renderer's most frequent id inside its
    mask; twin only), else ``iid`` itself."""
    if truth is None:
        return iid
    under = truth[labels == iid]
    under = under[under > 0]
    if len(under) == 0:
        return -1
    ids, counts = np.unique(under, return_counts=True)
    return int(ids[np.argmax(counts)])


def loads(points: np.ndarray, instance: np.ndarray, voxel: float = 0.005) -> dict[int, int]:
    """Per instance, how many voxels of other instances rest on or in it: inside its
    footprint seen from above (a 1 cm grid of its points, closed, hole-filled since the
    part under a covering object is hidden, and eroded by a cell so that neighbours
    touching its edge do not count) and more than 1 cm above its lowest observed point
    within 2 cm (so an object inside a bowl counts, and one the target lies on does not).
    Objects under others carry their weight and are wedged by them; lifting them first
    breaks the seal, so the pick loop takes them last."""
    from scipy import ndimage

    pts = np.asarray(points, float)
    inst = np.asarray(instance)
    keys = np.floor(pts / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    pts, inst = pts[first], inst[first]
    out: dict[int, int] = {}
    cell = 0.01
    for oid in np.unique(inst):
        if oid <= 0:
            continue
        mine = inst == oid
        p = pts[mine]
        lo = p[:, :2].min(axis=0) - 3 * cell
        ij = np.floor((p[:, :2] - lo) / cell).astype(int)
        shape = tuple(ij.max(axis=0) + 4)
        occ = np.zeros(shape, bool)
        occ[ij[:, 0], ij[:, 1]] = True
        occ = ndimage.binary_erosion(
            ndimage.binary_fill_holes(ndimage.binary_closing(occ, iterations=2))
        )
        zmin = np.full(shape, np.inf)
        np.minimum.at(zmin, (ij[:, 0], ij[:, 1]), p[:, 2])
        zmin = ndimage.minimum_filter(zmin, size=5, mode="constant", cval=np.inf)
        zmin[~np.isfinite(zmin)] = np.percentile(p[:, 2], 10)
        other = pts[(~mine) & (inst > 0)]
        oij = np.floor((other[:, :2] - lo) / cell).astype(int)
        inside = np.all((oij >= 0) & (oij < np.array(shape)), axis=1)
        oz, oij = other[inside, 2], oij[inside]
        on = occ[oij[:, 0], oij[:, 1]] & (oz > zmin[oij[:, 0], oij[:, 1]] + 0.01)
        out[int(oid)] = int(on.sum())
    return out


def weight_moments(grasps, points: dict[int, np.ndarray]) -> np.ndarray:
    """Per grasp, the estimated moment (N m) of its object's weight about the contact: the
    mass the YCB mass law (:data:`sim.objects.mass.YCB_LAW`, its median) gives the
    bounding box of the object's observed points (``points``, world frame, z up), times g,
    times the horizontal distance from the contact to the box's centre (the weight is
    vertical, so only that offset has a moment, whatever the approach). A camera sees the
    top and one side of an object, so the box is the visible part's: the estimate is
    coarse, which is why it only reorders (``PickConfig.moment_fraction``). Grasps on
    objects without points get 0."""
    from sim.objects.mass import YCB_LAW

    out = np.zeros(len(grasps))
    for oid in np.unique(grasps.object_id):
        p = points.get(int(oid))
        if p is None or len(p) < 4:
            continue
        lo, hi = p.min(axis=0), p.max(axis=0)
        vol = float(np.prod(np.maximum(hi - lo, 0.005)))  # a flat view is still 5 mm thick
        mass = math.exp(YCB_LAW.log_k + YCB_LAW.exponent * math.log(vol))
        sel = grasps.object_id == oid
        lever = np.linalg.norm(grasps.position[sel, :2] - 0.5 * (lo + hi)[:2], axis=1)
        out[sel] = mass * float(np.linalg.norm(GRAVITY)) * lever
    return out


def buried(
    grasps, points: np.ndarray, instance: np.ndarray, radius: float, depth: float
) -> np.ndarray:
    """bool per grasp: another object's observed points (``instance`` > 0, not the grasp's
    object) within ``radius`` m of the grasp's spot, horizontally (world frame, z up),
    rise more than ``depth`` m above it: the spot is down in the pile, its object wedged
    among neighbours that the lift drags on."""
    from scipy.spatial import cKDTree

    out = np.zeros(len(grasps), bool)
    pts = np.asarray(points, float)
    inst = np.asarray(instance)
    obj = inst > 0
    if not len(grasps) or not obj.any():
        return out
    pts, inst = pts[obj], inst[obj]
    keys = np.floor(pts / 0.005).astype(np.int64)  # one point per 5 mm voxel
    _, first = np.unique(keys, axis=0, return_index=True)
    pts, inst = pts[first], inst[first]
    tree = cKDTree(pts[:, :2])
    for i, near in enumerate(tree.query_ball_point(grasps.position[:, :2], radius)):
        near = np.asarray(near, np.int64)
        near = near[inst[near] != grasps.object_id[i]]
        out[i] = bool(len(near)) and float(pts[near, 2].max()) > grasps.position[i, 2] + depth
    return out


def order_for_picking(
    grasps,
    scores,
    failures,
    load: dict[int, int] | None = None,
    load_points: int = 10,
    *,
    radius: float,
    moments: np.ndarray | None = None,
    moment_limit: float | None = None,
    deep: np.ndarray | None = None,
    return_index: bool = False,
):
    """The ranked grasps in the order the loop tries them (``return_index``: their indices
    into ``grasps``, in that order). Candidates within ``radius`` (m,
    the cup's lip radius: a grasp that close covers the failed spot) of a spot where a
    grasp on the same object failed are dropped; objects that failed before
    go behind the others (fewest failures first), and objects with others on top of them
    (``load``, see :func:`loads`) behind the free ones; within each of those groups the
    grasps down in the pile (``deep``, bool per grasp, :func:`buried`) go after the others,
    and within those the grasps whose weight moment (``moments``, N m,
    :func:`weight_moments`) exceeds ``moment_limit`` go last, the smallest moment first;
    the policy's ranking is kept for the rest."""
    if len(grasps) == 0:
        return np.zeros(0, int) if return_index else (grasps, scores)
    keep = np.ones(len(grasps), bool)
    fails_per_obj: dict[int, int] = {}
    for oid, p in failures:
        fails_per_obj[oid] = fails_per_obj.get(oid, 0) + 1
        same = grasps.object_id == oid
        keep &= ~(same & (np.linalg.norm(grasps.position - p, axis=1) < radius))
    idx = np.nonzero(keep)[0]
    ids = grasps.object_id[idx]
    n_fail = np.array([fails_per_obj.get(int(o), 0) for o in ids])
    loaded = np.array([(load or {}).get(int(o), 0) >= load_points for o in ids])
    rank = np.arange(len(idx), dtype=float)
    over = np.zeros(len(idx), bool)
    if moments is not None and moment_limit is not None:
        m = np.asarray(moments, float)[idx]
        over = m > moment_limit
        if over.any():  # by moment, after the rest
            rank[over] = len(idx) + m[over] / max(float(m[over].max()), 1e-12)
    down = np.zeros(len(idx), bool) if deep is None else np.asarray(deep, bool)[idx]
    order = idx[np.lexsort((rank, over, down, loaded, n_fail))]
    if return_index:
        return order
    return grasps.subset(order), scores[order]


@dataclass
class Look:
    """One head-camera frame as an attempt uses it."""

    obs: RobotObservation
    head: np.ndarray | None  #: (pan, tilt) rad when it was taken (None: not known)
    labels: np.ndarray  #: int32 (H,W) the segmenter's instances, ids fused over the views
    pobs: object  #: the policy's observation of it (:class:`policy.observation.Observation`)
    inst: np.ndarray  #: (N,) instance id of each of its points


def take_look(
    robot: Robot,
    planner: Planner,
    segmenter: Segmenter,
    crop: np.ndarray,
    prompt: str,
    fusion: InstanceFusion,
    views: ViewConfig,
    timings: dict[str, float],
) -> Look | None:
    """Observe, segment with ``prompt`` and fuse the instances into ``fusion``; None where
    the frame gives the policy nothing (:class:`ObservationError`, logged)."""
    from sim.cloud import backproject

    t = time.perf_counter()
    obs = robot.observe()
    timings["observe"] = timings.get("observe", 0.0) + time.perf_counter() - t
    t = time.perf_counter()
    seen = perceive(obs, planner, crop)  # one back-projection for the arm and the crop
    labels = instance_labels(
        segmenter.segment(obs.rgb, seen.workspace, obs.K, prompt), obs.depth.shape
    )
    pts, valid = backproject(seen.workspace, obs.K, obs.cam_to_world)
    labels = off_support(labels, pts, valid, robot.workspace)
    labels = relabel(labels, fusion.add(instance_points(labels, pts, valid, views.match_stride)))
    timings["segment"] = timings.get("segment", 0.0) + time.perf_counter() - t
    try:  # the policy sees the segmenter's instances, never the renderer's masks
        pobs = to_policy_observation(obs, labels, crop, depth=seen.arm_free)
    except ObservationError as e:
        log.warning("observation unusable: %s", e)
        return None
    return Look(obs, robot.head_positions(), labels, pobs, instance_ids(pobs))


def extra_looks(robot: Robot, take, views: ViewConfig, timings: dict[str, float]) -> list[Look]:
    """The views of ``views.offsets`` from the head pose now, then the head back there."""
    t = time.perf_counter()
    head0 = robot.head_positions()
    out = []
    for off in views.offsets:
        moved = robot.point_head(head0 + np.asarray(off, float))
        if not moved.completed:
            log.info("view %s skipped: %s", off, moved.reason)
            continue
        look = take()
        if look is not None:
            out.append(look)
    robot.point_head(head0)
    timings["views"] = timings.get("views", 0.0) + time.perf_counter() - t
    return out


def aside_looks(
    robot: Robot, planner: Planner, take, views: ViewConfig, timings: dict[str, float]
) -> list[Look]:
    """The arm to the workspace's ``aside`` pose, the first view and the extra ones from
    there, and the arm back where it was. The moves run between two poses beside the table
    (the rest pose and one 10 cm further out in the twin), clear of it; where one stops,
    the looks taken so far are kept and the arm holds."""
    t, spent = time.perf_counter(), timings.get("views", 0.0)
    q0 = robot.joint_positions()
    out: list[Look] = []
    went = robot.execute(planner.segment(q0, np.array(robot.workspace.aside)))
    if went.completed:
        look = take()
        if look is not None:
            out.append(look)
        out += extra_looks(robot, take, views, timings)
        back = robot.execute(planner.segment(robot.joint_positions(), q0))
        if not back.completed:
            log.warning("the arm did not get back from the aside pose: %s", back.reason)
    else:
        log.info("aside pose skipped: %s", went.reason)
    timings["views"] = spent + time.perf_counter() - t  # the extra looks' time within it
    return out


def attempt(
    robot: Robot,
    cup,
    cfg,
    policy,
    planner,
    segmenter,
    crop,
    index,
    memory: LoopMemory | None = None,
    oracle: TwinOracle | None = None,
) -> AttemptRecord | None:
    """One attempt; None when no target instance is visible any more (in any view the
    configuration takes: :class:`deploy.views.ViewConfig`)."""
    memory = memory if memory is not None else LoopMemory()
    timings: dict[str, float] = {}
    views: ViewConfig = cfg.views
    stamp = int(round(robot.now() * 1e9))
    tf = robot.tf()
    fusion = InstanceFusion(views.match_radius, views.min_overlap)
    prompt = cfg.prompt
    memory.on_target = True

    def take(p=None):
        return take_look(robot, planner, segmenter, crop, p or prompt, fusion, views, timings)

    first = take()
    if first is None:
        return None
    if not first.labels.any() and cfg.search and not memory.picked_targets:
        # the paper's search: uncover a hidden target by clearing what hides it
        prompt, memory.on_target = "all objects", False
        fusion = InstanceFusion(views.match_radius, views.min_overlap)
        first = take()
        if first is None:
            return None
    memory.seen = [f"instance {i}" for i in np.unique(first.labels[first.labels > 0])]
    if not first.labels.any() and not index:  # for the error message: what is there at all
        obs = first.obs
        depth = perceive(obs, planner, crop).workspace
        memory.seen = [i.label for i in segmenter.segment(obs.rgb, depth, obs.K, "all objects")]
    looks = [first]
    if views.mode == "always" and views.offsets:
        looks += extra_looks(robot, take, views, timings)
    while True:
        found = rank_and_plan(robot, cup, cfg, policy, planner, looks, memory, timings)
        if found.plan is not None or views.mode != "fallback" or len(looks) > 1:
            break
        if not views.offsets:
            break
        # the first view shows no target or nothing plannable: look from the other views
        # before the attempt (and so perhaps the run) ends
        looks += extra_looks(robot, take, views, timings)
        if len(looks) == 1:
            break
    if (
        found.plan is None
        and views.mode == "fallback"
        and views.aside
        and robot.workspace.aside
        and len(looks) > 1  # every view from the rest pose was taken
    ):
        # nothing plannable in any view from the rest pose: the arm itself may shade part
        # of the table from the depth camera's projector, so look again with it aside
        more = aside_looks(robot, planner, take, views, timings)
        if more:
            looks += more
            found = rank_and_plan(robot, cup, cfg, policy, planner, looks, memory, timings)
    if found.want is None:
        return None
    obs = first.obs
    base = dict(
        index=index,
        stamp_ns=stamp,
        observation=obs,
        cloud_points=found.points,
        cloud_rgb=found.rgb,
        candidate_positions=found.grasps.position,
        candidate_rotations=found.grasps.rotation,
        candidate_scores=found.scores,
        candidate_objects=found.grasps.object_id,
        tf=tf,
        policy=cfg.policy,
        instances=first.labels,
        segmenter=segmenter.name,
        details=dict(views=[view_summary(k, lk, found) for k, lk in enumerate(looks)])
        if len(looks) > 1
        else {},
        views=[ViewFrame(lk.obs, lk.labels, lk.head) for lk in looks[1:]],
    )
    # per target of this frame without a ranked grasp (twin: the true object under it), why
    no_grasp = {_credit(oracle, looks, iid): r for iid, r in found.no_grasp.items()}
    if len(found.grasps) == 0:
        rec = _not_moved("no grasp", timings, base)
        rec.details["no_grasp"] = no_grasp
        return nudge(robot, cup, cfg, planner, found, looks, memory, oracle, rec)
    if found.plan is None:
        why = found.why
        n_obj = len(set(found.grasps.object_id.tolist()))
        first_why = why[0] if why else "no candidates"
        rec = _not_moved(
            f"plan failed ({first_why}; {len(why)} grasps on {n_obj} visible objects tried)",
            timings,
            base,
        )
        # per object of this frame (twin: the true object under it), why none of its
        # grasps could be planned
        rec.details["unplannable"] = {
            _credit(oracle, looks, iid): r for iid, r in found.unplannable.items()
        }
        rec.details["no_grasp"] = no_grasp
        return nudge(robot, cup, cfg, planner, found, looks, memory, oracle, rec)
    plan, chosen, grasps = found.plan, found.chosen, found.grasps
    timings["plan_chosen"] = plan.seconds
    for name, seg in plan.segments.items():  # planned segment durations (replay splits by them)
        timings[f"seg_{name}"] = seg.duration
    iid = int(grasps.object_id[chosen])
    oid = iid
    if oracle is not None:  # credited to the true object under the instance, in its view
        lk = looks[int(found.view[chosen])]
        truth = lk.obs.seg if lk.obs.seg is not None else oracle.truth_masks()
        oid = credited_object(truth, lk.labels, iid)
    truth = {}
    if oracle is not None:
        oracle.mark_grasp(grasps.position[chosen], grasps.rotation[chosen][:, 0])
        w = oracle.weight_at(oid, grasps.position[chosen])
        if w is not None:  # twin-only: what the seal really carries, for analysis
            truth = dict(mass=w[0], lever=w[1])
    t_start = robot.now()
    t = time.perf_counter()
    outcome = execute_pick(
        robot,
        as_logged(plan.segments),  # the plan as the log keeps it: replays move the same
        planner,
        cfg.lift_check,
        oracle,
        oid,
        cfg.slip_strain,
        cfg.seal_stop,
    )
    timings["execute"] = time.perf_counter() - t
    if oracle is not None and outcome.reason == "no seal":  # twin-only: what the lip met
        truth["no_seal"] = oracle.seal_verdict()
    planned = JointTrajectory.concat(list(plan.segments.values()))
    moved = [e for e in outcome.executed if len(e)]
    executed_all = JointTrajectory.concat(moved) if moved else empty_trajectory(robot.joint_names)
    vac = [VacuumEvent(e.t - t_start, e.on, e.sealed) for e in robot.vacuum_events(t_start)]
    return AttemptRecord(
        chosen=chosen,
        planned=planned,
        executed=executed_all,
        vacuum=vac,
        success=outcome.success,
        reason=outcome.reason,
        object_id=oid,
        object_name="" if oracle is None else oracle.object_name(oid),
        level="" if oracle is None else oracle.level,
        scene="" if oracle is None else oracle.scene,
        timings=timings,
        details=dict(
            base.pop("details", {}),
            lift=dict(peak_strain=outcome.peak_strain, late_seal=outcome.late_seal),
            # whether the spot was down in the pile (:func:`buried`), for the why table
            pile=dict(
                buried=bool(
                    buried(
                        grasps.subset([chosen]),
                        found.points,
                        found.inst,
                        cfg.buried_radius,
                        0.05 if cfg.buried_depth is None else cfg.buried_depth,
                    )[0]
                )
            ),
            **(dict(truth=truth) if truth else {}),
        ),
        **base,
    )


def nudge(
    robot: Robot,
    cup: CupSpec,
    cfg: PickConfig,
    planner: Planner,
    found: Ranked,
    looks: list[Look],
    memory: LoopMemory,
    oracle: TwinOracle | None,
    stuck: AttemptRecord,
) -> AttemptRecord:
    """Where attempt ``stuck`` found nothing to plan: push one of the objects it saw
    (:mod:`deploy.nudge`) unless the last ``in_a_row`` records were nudges already (a
    successful pick starts the count again). Returns the nudge's record
    (``details["action"] == "nudge"``), or ``stuck`` with ``details["nudge"]`` saying why
    none was made."""
    ncfg = cfg.nudge
    if ncfg.in_a_row == 0:  # nudges off: the run ends here, as it did before them
        return stuck
    if memory.nudges_in_a_row >= ncfg.in_a_row:
        stuck.details["nudge"] = f"none: {ncfg.in_a_row} nudge(s) in a row freed nothing"
        return stuck
    t = time.perf_counter()
    candidates = set(found.no_grasp) | set(found.unplannable)
    area = robot.workspace.inside  # within the bin, where there is one
    centre = area.mean(axis=0)[:2]  # where objects out of reach are pushed
    reach = {t for t, why in found.unplannable.items() if out_of_reach(why)}
    order = nudge_targets(found.points, found.inst, candidates, memory.nudged, ncfg, reach, centre)
    scene = CollisionScene(found.points, found.inst)
    q_now, home = robot.joint_positions(), np.array(robot.workspace.home)
    plan, push, why = None, None, []
    for target in order:
        toward = centre if target in reach else None
        for p in pushes(found.points, found.inst, target, cup.radius, area, ncfg, toward):
            res = planner.plan_push(q_now, home, p.start, p.end, scene, target, ncfg.rise)
            if isinstance(res, PickPlan):
                plan, push = res, p
                break
            why.append(res.reason)
        if plan is not None:
            break
    timings = dict(stuck.timings)
    timings["nudge_plan"] = time.perf_counter() - t
    if plan is None:
        stuck.timings = timings
        stuck.details["nudge"] = (
            f"none planned: {len(order)} object(s) to push, {len(why)} pushes tried"
            + (f" (first: {why[0]})" if why else "")
        )
        return stuck
    memory.nudges += 1
    memory.nudges_in_a_row += 1
    memory.nudged += [push.centre.copy(), push.end.copy()]
    oid = _credit(oracle, looks, push.target)
    t = time.perf_counter()
    executed, completed, reason = execute_nudge(robot, as_logged(plan.segments), planner)
    timings["execute"] = time.perf_counter() - t
    for name, seg in plan.segments.items():
        timings[f"seg_{name}"] = seg.duration
    moved = [e for e in executed if len(e)]
    pushed = dict(push.describe(), out_of_reach=push.target in reach)
    details = dict(stuck.details, action=NUDGE, push=pushed, stuck=stuck.reason)
    details.pop("nudge", None)
    rec = AttemptRecord(
        chosen=-1,
        planned=JointTrajectory.concat(list(plan.segments.values())),
        executed=JointTrajectory.concat(moved) if moved else empty_trajectory(robot.joint_names),
        vacuum=[],
        success=completed,
        reason=f"nudge: {reason}",
        object_id=oid,
        object_name="" if oracle is None else oracle.object_name(oid),
        level="" if oracle is None else oracle.level,
        scene="" if oracle is None else oracle.scene,
        timings=timings,
        details=details,
        **{
            k: getattr(stuck, k)
            for k in (
                "index",
                "stamp_ns",
                "observation",
                "cloud_points",
                "cloud_rgb",
                "candidate_positions",
                "candidate_rotations",
                "candidate_scores",
                "candidate_objects",
                "tf",
                "policy",
                "instances",
                "segmenter",
                "views",
            )
        },
    )
    log.info("nudge %d: object %d, %s", memory.nudges, oid, rec.reason)
    return rec


#: the segments of a nudge's plan, in order (:meth:`Planner.plan_push`)
NUDGE_SEGMENTS = ("transit", "approach", "push", "lift", "home")


def execute_nudge(
    robot: Robot, segments: dict[str, JointTrajectory], planner: Planner
) -> tuple[list[JointTrajectory], bool, str]:
    """A planned push executed (the loop's and ``deploy replay --execute``'s): transit and
    descent as planned (a stopped transit holds there; a stopped descent backs out:
    :func:`back_out`); the push, which the pile may
    resist (the controller stops an arm held back past its path tolerance); then up from
    wherever the push left the cup to the planned rise's top, and home. Returns (what each
    executed segment measured, whether the push ran to its end, what happened)."""
    executed: list[JointTrajectory] = []

    def go(traj: JointTrajectory) -> ExecResult:
        ex = robot.execute(traj)
        executed.append(ex.executed)
        return ex

    def from_here(q: np.ndarray, scale: float = 1.0) -> ExecResult:
        return go(planner.segment(robot.joint_positions(), np.asarray(q, float), scale))

    home = segments["home"]
    ex = go(segments["transit"])
    if not ex.completed:
        executed.append(retreat_to_start(robot, planner, segments["transit"]))
        return executed, False, f"transit stopped: {ex.reason}"
    ex = go(segments["approach"])
    if not ex.completed:
        executed.extend(back_out(robot, planner, segments))
        return executed, False, f"approach stopped: {ex.reason}"
    push = go(segments["push"])
    # a push held back leaves the arm off its plan: the planned rise would be refused
    from_here(segments["lift"].positions[-1], planner.cfg.slow)
    if np.abs(robot.joint_positions() - home.positions[0]).max() > 0.01:
        from_here(home.positions[0])
    go(home)
    if not push.completed:
        return executed, False, f"push stopped: {push.reason}"
    return executed, True, "pushed"


def _credit(oracle: TwinOracle | None, looks: list[Look], iid: int) -> int:
    """The true object under fused instance ``iid`` (twin: the renderer's masks of the
    first view that shows it), else ``iid``."""
    if oracle is None:
        return iid
    for lk in looks:
        if np.any(lk.labels == iid):
            truth = lk.obs.seg if lk.obs.seg is not None else oracle.truth_masks()
            return credited_object(truth, lk.labels, iid)
    return -1


@dataclass
class Ranked:
    """What :func:`rank_and_plan` found over an attempt's views."""

    want: set[int] | None  #: the targets (fused ids); None: no target in any view
    points: np.ndarray  #: (N,3) every view's policy points, world frame
    rgb: np.ndarray | None
    inst: np.ndarray  #: (N,) their fused instance ids
    grasps: object  #: the candidates in the loop's order (:class:`sim.grasp.Grasps`)
    scores: np.ndarray
    view: np.ndarray  #: (K,) the view each candidate came from
    plan: PickPlan | None = None
    chosen: int = -1
    why: list[str] = field(default_factory=list)
    unplannable: dict[int, str] = field(default_factory=dict)
    #: targets (fused ids) without a ranked grasp -> why (:func:`rank_views`)
    no_grasp: dict[int, str] = field(default_factory=dict)


#: an instance with this share of its points on the support (the bin's walls, the floor) is
#: the support
SUPPORT_SHARE = 0.6


def off_support(
    labels: np.ndarray, pts: np.ndarray, valid: np.ndarray, workspace: Workspace
) -> np.ndarray:
    """The segmenter's ``labels`` (H, W) with what lies on the support cleared: a pixel
    whose point (``pts`` (H*W, 3) in the table frame, ``valid`` (H*W,)) is within the
    support band of the floor (:meth:`Workspace.on_floor`) is nobody's, and an instance with
    ``SUPPORT_SHARE`` of its points on the floor or the bin's walls
    (:meth:`Workspace.on_bin_walls`) is no instance. The segmenter removes large planes but
    leaves the small fragments of a full bin's floor between the objects, and the walls'
    rims; merged into an instance, a floor fragment drew grasps: of the 27 "no seal"
    attempts of the mix bins (twin, 8 scenes, code 545871f), 9 put the lip on the bare
    floor. A pixel without a valid point goes with its instance."""
    lab = np.array(labels, np.int32).reshape(-1)
    idx = np.nonzero(np.asarray(valid, bool) & (lab > 0))[0]
    if not len(idx):
        return lab.reshape(np.shape(labels))
    p = np.asarray(pts, float)[idx]
    floor = workspace.on_floor(p)
    ids = lab[idx]
    on = np.bincount(ids, weights=floor | workspace.on_bin_walls(p))
    share = on / np.maximum(np.bincount(ids), 1)
    lab[idx[floor]] = 0
    lab[np.isin(lab, np.nonzero(share >= SUPPORT_SHARE)[0])] = 0
    return lab.reshape(np.shape(labels))


@dataclass
class Fused:
    """An attempt's views as one scene in the table frame (what the geometry uses)."""

    points: np.ndarray  #: (N,3) every view's policy points
    rgb: np.ndarray | None
    inst: np.ndarray  #: (N,) their fused instance ids
    want: set[int]  #: the targets: visible, not given up on (empty: none)
    failures: list  #: (fused instance id, spot) of each failure so far
    load: dict[int, int]  #: per target, voxels of others on it (:func:`loads`)
    held: dict[int, np.ndarray]  #: per target, its points (carried volume, weight)


def fuse_looks(looks: list[Look], memory: LoopMemory, cfg: PickConfig) -> Fused:
    """The targets and the shared geometry of ``looks`` (the loop's and replay's); their
    labels are already clear of the support (:func:`off_support`)."""
    points = np.concatenate([lk.pobs.points for lk in looks])
    inst = np.concatenate([lk.inst for lk in looks])
    rgbs = [lk.pobs.rgb for lk in looks]
    rgb = None if any(c is None for c in rgbs) else np.concatenate(rgbs)
    ids, counts = np.unique(inst[inst > 0], return_counts=True)
    visible = {int(i) for i, n in zip(ids, counts, strict=True) if n >= cfg.min_points}
    # failures, mapped onto this attempt's instances by where they happened
    failures = memory.failures_in(points, inst)
    n_fail: dict[int, int] = {}
    for iid, _ in failures:
        n_fail[iid] = n_fail.get(iid, 0) + 1
    want = {i for i in visible if cfg.give_up_after is None or n_fail.get(i, 0) < cfg.give_up_after}
    load = loads(points, inst) if want else {}
    held = {int(o): points[inst == o] for o in want}
    return Fused(points, rgb, inst, want, failures, load, held)


def rank_views(looks: list[Look], fused: Fused, policy, cup, cfg: PickConfig, layer):
    """The candidates of every view on the targets, in the order the loop tries them:
    each view scored by the policy on its own, merged best of each object first
    (:func:`deploy.views.merge_ranked`), then regrouped by :func:`order_for_picking`.
    Returns (Grasps, scores, view of each, no_grasp): ``no_grasp`` says for each target
    without a candidate left why (:func:`policy.layer.no_grasp_reason` over its stage
    counts summed over the views, or that every ranked one lies on a spot that failed
    before)."""
    from policy.layer import no_grasp_reason
    from sim.grasp import Grasps

    empty = Grasps.concat([])
    parts = []
    stages: dict[int, dict] = {}
    for lk in looks:
        try:
            pred = predict(lk.pobs, policy, cup, layer)
        except ObservationError as e:
            log.warning("view unusable: %s", e)
            parts.append((empty, np.zeros(0)))
            continue
        sel = np.isin(pred.grasps.object_id, list(fused.want))
        parts.append((pred.grasps.subset(sel), pred.scores[sel]))
        for oid, c in pred.per_object.items():
            if oid in fused.want:
                acc = stages.setdefault(oid, dict.fromkeys(c, 0))
                for k, v in c.items():
                    acc[k] += v
    ranked, scores, view = merge_ranked(parts)
    limit = None if cfg.moment_fraction is None else cfg.moment_fraction * cup.torque_limit
    order = order_for_picking(
        ranked,
        scores,
        fused.failures,
        fused.load,
        cfg.load_points,
        radius=cup.radius,
        moments=weight_moments(ranked, fused.held) if limit is not None else None,
        moment_limit=limit,
        deep=None
        if cfg.buried_depth is None
        else buried(ranked, fused.points, fused.inst, cfg.buried_radius, cfg.buried_depth),
        return_index=True,
    )
    left = set(np.unique(ranked.object_id[order]).tolist())
    no_grasp = {}
    for oid in sorted(fused.want - left):
        c = stages.get(oid)
        if c is None:
            no_grasp[oid] = "no candidate point"
        elif c["ranked"]:
            no_grasp[oid] = f"all {c['ranked']} ranked candidates lie on spots that failed before"
        else:
            no_grasp[oid] = no_grasp_reason(c)
    return ranked.subset(order), scores[order], view[order], no_grasp


def rank_and_plan(robot, cup, cfg, policy, planner, looks: list[Look], memory, timings) -> Ranked:
    """Targets, candidates and the first plannable grasp over ``looks``
    (:func:`fuse_looks`, :func:`rank_views`, :func:`plan_first`); once more with the
    fallback layer where nothing plans."""
    from sim.grasp import Grasps

    fused = fuse_looks(looks, memory, cfg)
    empty = Grasps.concat([])
    out = Ranked(
        fused.want or None,
        fused.points,
        fused.rgb,
        fused.inst,
        empty,
        np.zeros(0),
        np.zeros(0, int),
    )
    if not fused.want:
        return out
    q_now = robot.joint_positions()
    scene = CollisionScene(fused.points, fused.inst)
    layers = [cfg.layer] + ([cfg.fallback_layer] if cfg.fallback_layer is not None else [])
    timings["infer"] = timings["plan"] = 0.0
    for k, layer in enumerate(layers):
        # the policy's ranked grasps, in the loop's order; where none of them can be planned,
        # once more with the relaxed layer (more candidates, a tighter safety margin)
        timings["layer"] = float(k)  # 1: the fallback layer ranked the logged candidates
        t = time.perf_counter()
        out.grasps, out.scores, out.view, out.no_grasp = rank_views(
            looks, fused, policy, cup, cfg, layer
        )
        timings["infer"] += time.perf_counter() - t
        t = time.perf_counter()
        out.unplannable = {}
        out.plan, out.chosen, out.why = plan_first(
            planner,
            q_now,
            np.array(robot.workspace.home),
            out.grasps,
            scene,
            np.array(robot.workspace.drop_xyz),
            cfg.top_k,
            cfg.per_object,
            fused.held,
            out.unplannable,
        )
        timings["plan"] += time.perf_counter() - t
        if out.plan is not None:
            break
    return out


def view_summary(k: int, look: Look, found: Ranked) -> dict:
    """What the log keeps of view ``k`` of a multi-view attempt (JSON-able)."""
    return dict(
        view=k,
        head=None if look.head is None else [float(x) for x in look.head],
        cam_to_world=np.asarray(look.obs.cam_to_world, float).tolist(),
        stamp_ns=int(look.obs.stamp_ns),
        instances=int(len(np.unique(look.labels[look.labels > 0]))),
        points=int(len(look.pobs.points)),
        candidates=int(np.sum(found.view == k)),
    )


@dataclass
class PickOutcome:
    executed: list[JointTrajectory]  #: what each executed segment measured
    success: bool
    reason: str  #: "ok" or why not
    #: the highest seal strain read during the lift (None: not sealed, or a robot without
    #: a strain reading); logged in the attempt's details["lift"]
    peak_strain: float | None = None
    #: the seal formed only as the cup backed out, after the dwell (details["lift"])
    late_seal: bool = False


def execute_pick(
    robot: Robot,
    segments: dict[str, JointTrajectory],
    planner: Planner,
    lift_check: float = 0.05,
    oracle: TwinOracle | None = None,
    object_id: int = -1,
    slip_strain: float | None = None,
    seal_stop: bool = False,
) -> PickOutcome:
    """The one execute sequence of a planned pick (the loop's and ``deploy replay
    --execute``'s): transit, vacuum on, approach, a moment for the vacuum to build up,
    retreat and lift, check the seal (and with ``oracle`` that the object rose
    ``lift_check`` m), carry to the drop point, release, and back home from wherever the
    arm stopped. With ``seal_stop``, the approach stops where the vacuum seals (the guarded
    move of a suction gripper with a vacuum sensor) and the retreat starts there. With
    ``slip_strain``, a seal that strains past it during the retreat or lift stops it: the
    object goes back down to where the seal formed and is released there ("seal
    slipping: set down")."""
    executed: list[JointTrajectory] = []

    def go(traj: JointTrajectory, until=None) -> ExecResult:
        ex = robot.execute(traj, until)
        executed.append(ex.executed)
        return ex

    def run(name: str, until=None) -> ExecResult:
        return go(segments[name], until)

    peak = [None]

    def watch() -> bool:
        """Keep the lift's peak strain; with ``slip_strain``, stop the lift past it."""
        s = robot.seal_strain()
        if s is not None:
            peak[0] = s if peak[0] is None else max(peak[0], s)
        return s is not None and slip_strain is not None and s > slip_strain

    ex = run("transit")
    if not ex.completed:  # struck something on the way (or refused): back where it began
        executed.append(retreat_to_start(robot, planner, segments["transit"]))
        return PickOutcome(executed, False, f"transit: {ex.reason}")
    success, reason = False, "ok"
    robot.set_vacuum(True)
    ex = run("approach", robot.vacuum_sealed if seal_stop else None)
    stopped_on_seal = not ex.completed and ex.reason.startswith(STOPPED) and robot.vacuum_sealed()
    if not ex.completed and not stopped_on_seal:  # refused or stopped: say so, not "no seal"
        robot.set_vacuum(False)
        executed.extend(back_out(robot, planner, segments))  # not left hiding the pile
        return PickOutcome(executed, False, f"approach: {ex.reason}")
    if not robot.vacuum_sealed():
        robot.wait(0.3)  # let the vacuum build up on the surface
    sealed = robot.vacuum_sealed()
    q_seal = robot.joint_positions()  # where the cup sealed, or the approach's end
    # pressing on past the seal pushed the object into its neighbours and sheared the
    # bellows before the lift began (twin level 2, scene 1000, attempt 2: a red mug
    # against the bin wall at a 59 degree approach, 2.2 mm of shear = strain 0.75 after
    # the 6 mm press, set down at 0.95; approached 4 mm less far, it was picked)
    retreat = (
        planner.segment(q_seal, segments["retreat"].positions[-1], planner.cfg.pull_speed)
        if stopped_on_seal
        else segments["retreat"]
    )
    start_z = None if oracle is None else oracle.object_z(object_id)
    # the vacuum stays on as the cup backs out, the lift watched either way: a seal may
    # still form as the pressed bellows relax (4 of level 1's 7 failed attempts at code
    # 4ae9bdf, cones: not sealed after the dwell, sealed on the way up; the lift then ran
    # unwatched and the object was dropped from its top as "no seal")
    lift = go(retreat, watch)
    if lift.completed:
        lift = run("lift", watch)
    late = not sealed and (peak[0] is not None or robot.vacuum_sealed())
    sealed = sealed or late  # a seal held at some point
    if sealed and not lift.completed:
        # back down the way it came, to where the seal formed, and let go there: the
        # slip monitor stopped it, or the arm struck something on the way up (the place
        # move, planned from the lift's top, was then refused where the arm stood and the
        # object let go mid-air: twin level 2, 1 of 363 attempts at code cc648af)
        go(planner.segment(robot.joint_positions(), q_seal))
        robot.set_vacuum(False)
        robot.wait(0.2)
        if lift.reason.startswith(STOPPED):
            if go(retreat).completed:  # the cup, empty, straight back up out of the pile
                run("lift")
            reason = "seal slipping: set down"
        else:  # the way up is blocked: out the way it came in (back_out below)
            reason = f"lift: {lift.reason}; set down"
    elif not sealed:
        reason = "no seal"
    elif not robot.vacuum_sealed():
        reason = "seal broke during the lift"
    elif start_z is not None and oracle.object_z(object_id) - start_z < lift_check:
        reason = "object did not rise"
    else:
        placed = run("place")
        held = robot.vacuum_sealed()
        robot.set_vacuum(False)
        if not placed.completed:  # stopped short of the box: let go where it stands
            reason = f"place: {placed.reason}"
        elif not held:
            reason = "dropped on the way to the box"
        else:
            success = True
    robot.set_vacuum(False)
    home = segments["home"]
    if success and np.abs(robot.joint_positions() - home.positions[0]).max() < 0.05:
        executed.append(robot.execute(home).executed)  # the planned, checked way home
    elif success or reason.startswith(("place", "dropped")):  # somewhere on the carry
        back = planner.segment(robot.joint_positions(), np.array(robot.workspace.home))
        executed.append(robot.execute(back).executed)
    else:
        # still over the pile: a direct move home from there struck the bin and the pile,
        # and the controller then held the arm where every later transit struck again
        # (twin level 2, scenes 1008-1009: 12 and 5 transits in a row stopped)
        executed.extend(back_out(robot, planner, segments))
    return PickOutcome(executed, success, reason, peak[0], late)


def retreat_to_start(robot: Robot, planner: Planner, transit: JointTrajectory) -> JointTrajectory:
    """After a transit stopped (it struck something, or was refused): straight back in
    joint space to where it began, away from what it hit, so that the arm does not stay
    over the pile hiding it from the camera. Returns what the move measured."""
    q = robot.joint_positions()
    if np.abs(q - transit.positions[0]).max() < 1e-3:
        return empty_trajectory(robot.joint_names)  # refused before it moved
    return robot.execute(planner.segment(q, transit.positions[0])).executed


def back_out(
    robot: Robot, planner: Planner, segments: dict[str, JointTrajectory]
) -> list[JointTrajectory]:
    """Out of the pile after an approach (a pick's or a push's descent) stopped, or a lift
    that carried nothing away: back to the approach's start (the pre-grasp), then the
    planned transit retraced, to where the arm began, instead of a direct move home that
    nobody checked (it swept through the pile). Returns what each move measured; where one
    stops, the arm holds."""
    out = []
    back = planner.segment(
        robot.joint_positions(), segments["approach"].positions[0], planner.cfg.slow
    )
    ex = robot.execute(back)
    out.append(ex.executed)
    if ex.completed:
        out.append(robot.execute(segments["transit"].reversed()).executed)
    return out


def _not_moved(reason: str, timings: dict, base: dict) -> AttemptRecord:
    """The record of an attempt that ended before the robot moved."""
    return AttemptRecord(
        chosen=-1,
        planned=None,
        executed=None,
        vacuum=[],
        success=False,
        reason=reason,
        object_id=-1,
        timings=timings,
        **base,
    )


def plan_first(
    planner: Planner,
    q_now,
    home,
    grasps,
    scene,
    drop,
    top_k: int | None,
    per_object: int | None = None,
    held: dict[int, np.ndarray] | None = None,
    reasons: dict[int, str] | None = None,
):
    """The first of the ranked ``grasps`` that can be planned (the paper's next-best order),
    trying ``top_k`` at most (None: all) and ``per_object`` at most on one object (an object
    out of reach would otherwise use up the whole list): (plan, its index, the reasons the
    ones tried before failed); (None, -1, reasons) if none. ``held``: each object's observed
    points, checked against the scene while carried; ``reasons``, when given, gets each
    tried object's first failure reason."""
    why: list[str] = []
    tried: dict[int, int] = {}
    for i in range(len(grasps)):
        if top_k is not None and len(why) >= top_k:
            break
        oid = int(grasps.object_id[i])
        if per_object is not None and tried.get(oid, 0) >= per_object:
            continue
        tried[oid] = tried.get(oid, 0) + 1
        res = planner.plan_pick(
            q_now,
            home,
            grasps.position[i],
            grasps.rotation[i],
            scene,
            oid,
            drop,
            None if held is None else held.get(oid),
        )
        if isinstance(res, PickPlan):
            return res, i, why
        why.append(res.reason)
        if reasons is not None:
            reasons.setdefault(oid, res.reason)
    return None, -1, why
