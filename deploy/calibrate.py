"""Calibration rigs (:mod:`calibration.rig`) on the suction Fetch: the twin (``sim``) and a
Fetch on a ROS 2 graph (``ros2``), registered for ``calibration --robot NAME``.

Head-camera poses are planned here, on the robot's :class:`deploy.types.Robot` interface,
so the twin and the real robot run the same procedure: the tag plate is held on the cup
(by suction) and the arm (torso included) shows the plate to the camera at poses
drawn in the camera's view (0.35-0.6 m away, tilted 8-30 degrees from facing the camera
so the rotations differ), each reached by IK + ruckig, checked against the table and the
joint limits. The twin also plays the person who holds the intrinsics board up.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationInputError
from calibration.rig import RigFrame, RigTruth
from deploy.planning.planner import PlanConfig, make_planner
from deploy.types import Robot
from sim.suction.cup import load_cup

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlateMotion:
    """Where the arm shows the plate to the head camera."""

    distance: tuple[float, float] = (0.35, 0.60)  #: m, camera to the plate (the arm reaches
    #: poses facing the head only this close; the plate then spans 150-250 px)
    margin_px: float = 110.0  #: the plate's centre stays this far inside the image
    tilt_deg: tuple[float, float] = (8.0, 30.0)  #: plate normal away from the camera ray
    plate_offset: float = 0.003  #: m, the plate's printed face beyond the cup lip
    min_height: float = 0.12  #: m, the tip stays this high above the table
    settle_s: float = 0.6  #: s held still before each image
    tries_per_pose: int = 80  #: targets drawn per pose before the rig gives up


def tip_T_plate_nominal(extent, offset: float) -> np.ndarray:
    """The plate held on the cup: its printed side faces along the tip's +x (away from the
    cup), the picture centred on the cup axis ``offset`` m beyond the lip. Plate axes in the
    tip frame: x_plate = y_tip, y_plate = -z_tip, z_plate (into the sheet) = -x_tip."""
    x0, y0, x1, y1 = extent
    m = np.eye(4)
    m[:3, :3] = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], float)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    m[:3, 3] = np.array([offset, 0, 0]) - m[:3, :3] @ centre
    return m


def _frame(robot: Robot, name: str, obs) -> RigFrame:
    tf = robot.tf()
    fr = robot.description.frames
    base_inv = np.linalg.inv(tf[fr.base])
    return RigFrame(name, obs.rgb, obs.depth, base_inv @ tf[fr.tip], base_inv @ tf[fr.camera_mount])


def plate_poses(
    robot: Robot, n: int, seed: int, motion: PlateMotion = PlateMotion(), cup=None
) -> Iterator[RigFrame]:
    """Move the arm to ``n`` planned poses that show the held plate to the head camera,
    and yield a frame at each; back to the rest pose at the end."""
    planner = make_planner(robot.workspace, cup or load_cup(), PlanConfig(), robot.description)
    # the torso carries the head: it stays where it is, so that the camera the targets are
    # drawn in does not move (IK clips every iterate to these bounds)
    torso = robot.description.arm_joints.index("torso_lift_joint")
    planner.kin.limits[torso] = robot.joint_positions()[torso]
    fr = robot.description.frames
    rng = np.random.default_rng([seed, 41])
    tf = robot.tf()
    cam = tf[fr.camera]  # the believed camera: plenty to aim at the plate
    obs0 = robot.observe()
    K = obs0.K
    h, w = obs0.rgb.shape[:2]
    lo, hi = np.array([motion.margin_px] * 2), np.array([w, h]) - motion.margin_px
    q_rest = robot.joint_positions()
    done = 0
    for i in range(n):
        for _ in range(motion.tries_per_pose):
            uv = rng.uniform(lo, hi)
            ray = np.linalg.solve(K, [uv[0], uv[1], 1.0])
            p_cam = ray / np.linalg.norm(ray) * rng.uniform(*motion.distance)
            centre = cam[:3, :3] @ p_cam + cam[:3, 3]
            if centre[2] < motion.min_height:
                continue
            facing = cam[:3, 3] - centre
            facing /= np.linalg.norm(facing)
            axis = np.cross(facing, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            tilt = np.radians(rng.uniform(*motion.tilt_deg))
            approach = Rotation.from_rotvec(tilt * axis).apply(facing)
            tip = centre - motion.plate_offset * approach
            q = planner.solve(tip, approach, robot.joint_positions())
            if q is None:
                continue
            traj = planner.segment(robot.joint_positions(), q)
            if planner.collides(traj, None) is not None:
                continue
            if planner.kin.fk(traj.positions)[:, 2, 3].min() < motion.min_height - 0.05:
                continue
            res = robot.execute(traj)
            if not res.completed:
                log.warning("pose %d: the arm stopped (%s); trying another", i, res.reason)
                continue
            robot.wait(motion.settle_s)
            yield _frame(robot, f"pose {i:02d}", robot.observe())
            done += 1
            break
        else:
            log.warning(
                "pose %d: no reachable, collision-free target in %d tries", i, motion.tries_per_pose
            )
    back = planner.segment(robot.joint_positions(), q_rest)
    robot.execute(back)
    if done < n:
        log.warning("the arm reached %d of %d planned poses", done, n)


# ----------------------------------------------------------------------------- the twin
@dataclass(frozen=True)
class BoardMotion:
    """How the twin's "person" holds the intrinsics board in front of the head camera."""

    distance: tuple[float, float] = (0.4, 0.9)  #: m
    margin_px: float = 60.0  #: the board's centre stays this far inside the image
    #: board normal away from the optical axis (15-50 deg: fx error 0.13 -> 0.10 % median
    #: over 10 seeds, but cx, cy 0.4 -> 0.7 px and no better board poses; kept at 0-45)
    tilt_deg: tuple[float, float] = (0.0, 45.0)
    roll_deg: float = 30.0  #: +- in-plane rotation


class SimRig:
    """The twin as a calibration rig: its head camera with the Carmine sensor model and a
    seeded calibration error (``error_seed``), an empty table, the plate carried on the cup
    with a seeded mounting error of a few mm and a degree (how it happens to sit)."""

    def __init__(
        self,
        error_seed: int = 0,
        depth_model: str = "carmine",
        calibration_error: bool = True,
        px_per_m: float = 4000.0,
    ):
        from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

        err = CalibrationError(seed=error_seed) if calibration_error else CalibrationError.none()
        self.twin = SimFetch(
            TwinConfig(seed=error_seed, num_objects=0, depth_model=depth_model, calibration=err)
        )
        fr = self.twin.description.frames
        self.robot, self.camera_frame, self.camera_mount = (
            self.twin.description.name,
            fr.camera,
            fr.camera_mount,
        )
        what = (
            f"{err.translation * 1e3:g} mm, {err.rotation_deg:g} deg"
            if calibration_error
            else "none"
        )
        self.source = f"twin (calibration error seed {error_seed}: {what}; depth {depth_model})"
        self.image_size = (self.twin.cfg.camera.width, self.twin.cfg.camera.height)
        self.believed_K = self.twin.believed_camera()[1].K
        self.px_per_m = px_per_m
        self.error_seed = error_seed
        self.tip_T_plate: np.ndarray | None = None  #: how the plate sits (twin truth)

    def truth(self) -> RigTruth:
        t = self.twin
        mount = t.link_pose(self.camera_mount)
        pose, intr = t.cfg.calibration.believed(t.camera_pose(), t.cfg.camera)
        inv = np.linalg.inv(mount)
        return RigTruth(t.cfg.camera.K, inv @ t.camera_pose(), intr.K, inv @ pose)

    def board_views(self, board, n: int, seed: int, motion: BoardMotion = BoardMotion()):
        from calibration.boards import board_extent, board_image

        t = self.twin
        picture = board_image(board, self.px_per_m)
        extent = board_extent(board, px_per_m=self.px_per_m)
        x0, y0, x1, y1 = extent
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        rng = np.random.default_rng([seed, 43])
        K, (w, h) = t.cfg.camera.K, self.image_size
        ent = None
        corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)
        cam = t.camera_pose()
        for i in range(n):
            for _ in range(500):  # the person keeps the whole board in view, above the table
                cam_T_board = self._board_pose(rng, K, centre, motion)
                pc = corners @ cam_T_board[:3, :3].T + cam_T_board[:3, 3]
                uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
                z = (pc @ cam[:3, :3].T + cam[:3, 3])[:, 2]
                if np.all((uv > 5) & (uv < [w - 5, h - 5])) and z.min() > 0.03:
                    break
            world_T_board = cam @ cam_T_board  # where the person holds it
            if ent is None:
                ent = t.show_picture(picture, extent, world_T_board)
            else:
                import sapien

                ent.set_pose(sapien.Pose(world_T_board))
            yield _frame(t, f"view {i:02d}", t.observe())
        if ent is not None:
            ent.remove_from_scene()

    @staticmethod
    def _board_pose(rng, K, centre, motion: BoardMotion) -> np.ndarray:
        w, h = 2 * K[0, 2] + 1, 2 * K[1, 2] + 1
        uv = rng.uniform([motion.margin_px] * 2, [w - motion.margin_px, h - motion.margin_px])
        ray = np.linalg.solve(K, [uv[0], uv[1], 1.0])
        p = ray / ray[2] * rng.uniform(*motion.distance)
        axis = np.array([*rng.normal(size=2), 0.0])
        axis /= np.linalg.norm(axis)
        r = Rotation.from_rotvec(np.radians(rng.uniform(*motion.tilt_deg)) * axis)
        r = r * Rotation.from_rotvec([0, 0, np.radians(rng.uniform(-1, 1) * motion.roll_deg)])
        cam_T_board = np.eye(4)
        cam_T_board[:3, :3] = r.as_matrix()  # board z (into the sheet) ~ the optical axis
        cam_T_board[:3, 3] = p - cam_T_board[:3, :3] @ centre
        return cam_T_board

    def plate_poses(self, plate, n: int, seed: int, motion: PlateMotion = PlateMotion()):
        self.tip_T_plate = carry_plate(self.twin, plate, self.error_seed, self.px_per_m, motion)
        yield from plate_poses(self.twin, n, seed, motion, self.twin.cup)

    def close(self) -> None:
        self.twin.close()


def carry_plate(
    twin, plate, seed: int, px_per_m: float = 4000.0, motion: PlateMotion = PlateMotion()
) -> np.ndarray:
    """Put the printed ``plate`` on the twin's cup, sitting 2 mm and 1.5 deg off its nominal
    mount in directions drawn from ``seed`` (how a plate pressed on by hand sits); returns
    that ``tip_T_plate`` (twin truth)."""
    from calibration.boards import board_extent, board_image

    picture = board_image(plate, px_per_m)
    extent = board_extent(plate, px_per_m=px_per_m)
    rng = np.random.default_rng([seed, 47])
    sit = np.eye(4)
    sit[:3, :3] = Rotation.from_rotvec(np.radians(1.5) * _unit(rng.normal(size=3))).as_matrix()
    sit[:3, 3] = 0.002 * _unit(rng.normal(size=3))
    tip_T_plate = tip_T_plate_nominal(extent, motion.plate_offset) @ sit
    twin.carry_picture(picture, extent, tip_T_plate)
    return tip_T_plate


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def sim_rig(**options) -> SimRig:
    """Entry point ``sim`` of ``sim_suction.calibration_rigs``."""
    return SimRig(**options)


# ----------------------------------------------------------------------------- ROS 2
class Ros2Rig:
    """A Fetch on a ROS 2 graph (:class:`deploy.ros.ros2_fetch.Ros2Fetch`). Intrinsics: a
    person moves the board in front of the head camera; a frame is taken every
    ``interval_s`` in which the board is seen. Head camera: the plate is put on the cup and
    held by the vacuum, then the arm moves itself."""

    def __init__(
        self, ros_config=None, workspace=None, interval_s: float = 1.5, timeout_s: float = 300.0
    ):
        from deploy.robot.workspace import load_workspace
        from deploy.ros.ros2_fetch import Ros2Fetch, load_ros2_config

        cfg = load_ros2_config(ros_config)
        self.fetch = Ros2Fetch(cfg, workspace=load_workspace(workspace))
        fr = self.fetch.description.frames
        self.robot, self.camera_frame, self.camera_mount = (
            self.fetch.description.name,
            fr.camera,
            fr.camera_mount,
        )
        obs = self.fetch.observe()
        self.image_size = (obs.rgb.shape[1], obs.rgb.shape[0])
        self.believed_K = obs.K
        self.source = "ros2"
        self.interval_s, self.timeout_s = interval_s, timeout_s

    def truth(self) -> None:
        return None

    def board_views(self, board, n: int, seed: int):
        from calibration.detect import detect
        from calibration.errors import DetectionError

        deadline = time.monotonic() + self.timeout_s
        got = 0
        log.warning(
            "move the board in front of the head camera: %d views, one every %.1f s",
            n,
            self.interval_s,
        )
        while got < n:
            if time.monotonic() > deadline:
                raise CalibrationInputError(
                    f"saw the board in {got} of {n} views within {self.timeout_s:g} s: hold it "
                    "in the head camera's view, flat and well lit"
                )
            obs = self.fetch.observe()
            try:
                detect(obs.rgb, board)
            except DetectionError:
                time.sleep(0.2)
                continue
            yield _frame(self.fetch, f"view {got:02d}", obs)
            got += 1
            time.sleep(self.interval_s)

    def plate_poses(self, plate, n: int, seed: int, motion: PlateMotion = PlateMotion()):
        log.warning("the tag plate goes on the cup, printed side out: the vacuum holds it")
        self.fetch.set_vacuum(True)
        self.fetch.wait(1.0)
        if not self.fetch.vacuum_sealed():
            raise CalibrationInputError(
                "the vacuum does not report a seal: press the tag plate onto the cup "
                "(printed side out) and run again"
            )
        yield from plate_poses(self.fetch, n, seed, motion)

    def close(self) -> None:
        self.fetch.close()


def ros2_rig(**options) -> Ros2Rig:
    """Entry point ``ros2`` of ``sim_suction.calibration_rigs``."""
    return Ros2Rig(**options)
