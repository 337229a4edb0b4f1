"""``SimFetch``: the SAPIEN twin of the suction Fetch, a :class:`deploy.types.Robot`.

World: a floor, a table whose top is the world's z = 0 (the clutter generator's ground),
the settled clutter (on the table, or in a bin on it), a drop box on the floor beside the
table, and the Fetch with the 1.5 cm bellows cup (:mod:`deploy.robot.fetch_model`) standing on
the floor in front of the table. The head camera renders with the PrimeSense Carmine 1.09
intrinsics from the URDF's optical frame.

Arm and torso follow trajectories through stiff joint drives with gravity compensation, so
contacts push back. The vacuum: when it is on and the cup lip touches an object, the
Sim-Suction seal model decides (on the exact meshes at their current poses) whether a seal
forms; a sealed object hangs on the D6 suction joint with the cup's limits and drops when
they are exceeded (:class:`sim.suction.dynamics.SuctionJoint`, the dataset's physics).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import sapien
import sapien.physx as physx
import sapien.render as srender
import trimesh

from deploy.planning.kinematics import FetchKinematics
from deploy.planning.limits import LimitError, RobotLimits, check_trajectory
from deploy.robot.fetch_model import (
    ARM_JOINTS,
    CAMERA_FRAME,
    CAMERA_MOUNT,
    FETCH,
    HEAD_JOINTS,
    TIP_LINK,
    suction_fetch,
)
from deploy.robot.workspace import Workspace
from deploy.types import (
    STOPPED,
    ExecResult,
    JointTrajectory,
    RobotObservation,
    VacuumEvent,
    empty_trajectory,
)
from sim.camera import CARMINE_109, CameraIntrinsics, Renderer
from sim.clutter import ClutterConfig, ClutterScene, generate_clutter
from sim.depth_model import apply_depth_model, apply_rgb_model, check_depth_model
from sim.errors import ConfigError
from sim.grasp import Grasps
from sim.levels import level_numbers
from sim.objects.library import load_library
from sim.rebuild import place_objects
from sim.suction import seal
from sim.suction.cup import CupSpec, load_cup
from sim.suction.dynamics import OK, SuctionJoint
from sim.suction.dynamics import REASONS as BREAKS
from sim.suction.geometry import SceneGeometry
from sim.suction.reference import REASONS as REFERENCE_REASONS
from sim.suction.reference import reference_seal
from sim.transforms import pose_to_matrix
from sim.world import BinSpec, add_bin, add_picture_plate, new_scene

if TYPE_CHECKING:
    from calibration.result import CameraCalibration

log = logging.getLogger(__name__)

#: the Fetch tuck pose (torso, arm): the arm folded beside the body, out of the camera's view
TUCK = np.array(FETCH.tuck)


@dataclass(frozen=True)
class CalibrationError:
    """How far the robot's belief about its head camera is from the truth.

    The twin renders with the true camera; the observation it hands to the robot stack
    carries the believed pose and intrinsics, as a real robot whose calibration is a few
    millimetres and a few tenths of a degree off (the size the paper blames for its
    testboard failures). The directions are drawn from ``seed``; the sizes are exact, so
    the believed pose is ``translation`` m and ``rotation_deg`` degrees from the truth.
    """

    translation: float = 0.004  #: m, distance between believed and true camera centre
    rotation_deg: float = 0.3  #: deg, angle between believed and true camera rotation
    focal: float = 0.005  #: relative error of fx and fy (same sign for both)
    principal_px: float = 1.0  #: px, distance of the believed principal point from the true
    seed: int = 0

    @classmethod
    def none(cls) -> CalibrationError:
        return cls(0.0, 0.0, 0.0, 0.0)

    def believed(
        self, cam_to_world: np.ndarray, intr: CameraIntrinsics
    ) -> tuple[np.ndarray, CameraIntrinsics]:
        """The believed (cam_to_world, intrinsics) for the true ones."""
        from scipy.spatial.transform import Rotation

        rng = np.random.default_rng([self.seed, 11])
        t_dir = rng.normal(size=3)
        r_dir = rng.normal(size=3)
        pp_dir = rng.normal(size=2)
        t_err = np.eye(4)  # in the camera frame: believed = true @ err
        t_err[:3, :3] = Rotation.from_rotvec(
            np.radians(self.rotation_deg) * r_dir / np.linalg.norm(r_dir)
        ).as_matrix()
        t_err[:3, 3] = self.translation * t_dir / np.linalg.norm(t_dir)
        pose = cam_to_world @ t_err
        # the believed centre is R_true t_err from the true one: exactly `translation` m
        f = 1.0 + self.focal * float(np.sign(rng.normal()) or 1.0)
        dpp = self.principal_px * pp_dir / np.linalg.norm(pp_dir)
        k = replace(intr, fx=intr.fx * f, fy=intr.fy * f, cx=intr.cx + dpp[0], cy=intr.cy + dpp[1])
        return pose, k


@dataclass(frozen=True)
class TwinConfig:
    """A twin scene: the clutter, the table and where the robot stands."""

    seed: int = 0
    num_objects: int = 10
    level: str = "1"  #: object difficulty "1", "2", "3", "mix" or joined levels ("1+2")
    use_bin: bool | None = None  #: None: a bin for all but level 1 (as in the paper)
    objects: str = "procedural"
    workspace_half: float = 0.25  #: m; clutter beyond is removed (the arm's reach)
    table_height: float = 0.72  #: m
    table_half: float = 0.40  #: m, square table top
    base_xy: tuple[float, float] = (-0.58, 0.0)  #: robot base on the floor, facing +x
    drop_xyz: tuple[float, float, float] = (-0.25, -0.58, 0.25)  #: release point over the box
    #: cup tip at rest, out of the camera's view (of the workspace file's home pose, which
    #: seeds its IK). Not out of its projector's light: the forearm's shadow blanks 7 % of
    #: the workspace square (the table's near right corner) in the first head view. A rest
    #: pose clear of it, (-0.5, -0.45, 0.35), was measured on 2026-12-24 and not kept:
    #: level 1 picked 6 more objects, level-2 bins fewer (docs/deploy.md, "The arm out of
    #: the projector's light")
    home_xyz: tuple[float, float, float] = (-0.45, -0.35, 0.35)
    #: cup tip of the arm's pose for looking again (``Workspace.aside``): 10 cm further right
    #: than at rest, out of the projector's light in the first and the left view (the right
    #: one loses about a tenth of the workspace square); None: no such pose
    aside_xyz: tuple[float, float, float] | None = (-0.5, -0.45, 0.35)
    timestep: float = 1.0 / 240.0  #: s per control step (drive targets, monitors, video)
    #: physics steps per control step (PhysX then steps timestep / substeps), to check how
    #: far an outcome depends on the integration step. The clutter is still made at
    #: ``timestep`` (the same piles); what changes is how finely a pick's contacts are
    #: integrated. 2 did not set fewer objects down in level-2 bins (docs/deploy.md, "The
    #: arm out of the projector's light"), so the default stays 1
    substeps: int = 1
    camera: CameraIntrinsics = CARMINE_109
    record_every: int = 4  #: physics steps between recorded joint states (60 Hz)
    #: the head camera's sensor: "carmine" (structured-light depth in whole millimetres,
    #: noisy colour; sim.depth_model) as on a real Fetch, or "ideal" (exact rendering)
    depth_model: str = "carmine"
    #: believed vs true camera pose and intrinsics; CalibrationError.none() for a perfect one
    calibration: CalibrationError = field(default_factory=CalibrationError)
    #: ns since 1970 at which the twin's clock starts (None: the wall clock when it is
    #: built), so that its stamps are dates like a real robot's and a log has one clock
    clock_start_ns: int | None = None
    #: what decides whether the cup seals where it touches: "simsuction" (the dataset's
    #: 960-ray model) or "reference" (sim.suction.reference, the finer lip model that judges
    #: the seal models on the testboard, so a trial's outcome uses neither of them)
    seal_model: str = "simsuction"
    #: rad (m for the torso): an arm joint this far off its trajectory stops the motion,
    #: as a joint trajectory controller's path constraint does ("path tolerance
    #: violated"); None: never. Free moves track within 3 mrad here (a pick of 6 objects,
    #: every physics step); a transit that strikes the pile was 0.35 rad off when the next
    #: segment was refused, with 11 objects swept off the table (level 1, scene 1008)
    path_tolerance: float | None = 0.05
    #: draw the clutter only from object models the cup can pick at all (sim.objects.screen:
    #: sealable alone on a table in at least this share of drops), as the paper's
    #: experimenters chose their real objects; 0: every model of the level
    screen: float = 0.0

    @property
    def bin(self) -> bool:
        return self.level != "1" if self.use_bin is None else self.use_bin


@dataclass
class TwinObject:
    id: int
    name: str
    category: str
    color: str
    level: int
    entity: sapien.Entity
    mesh: trimesh.Trimesh = field(repr=False)


SEAL_MODELS = ("simsuction", "reference")
#: :meth:`SimFetch.seal_verdict` where the vacuum never had the lip within 4 mm of a surface
NEVER_NEAR = "the lip never came within 4 mm of a surface"


class SimFetch:
    """The twin (see the module doc): a :class:`deploy.types.Robot`, and its own
    :class:`deploy.types.TwinOracle` (the true objects, for verification and reports).
    ``joint_names`` are the planned joints."""

    def __init__(
        self,
        cfg: TwinConfig = TwinConfig(),
        cup: CupSpec | None = None,
        calibration: CameraCalibration | None = None,
    ):
        self.cfg, self.cup = cfg, cup or load_cup()
        #: the head camera's calibration the robot believes in place of the URDF's camera
        #: pose and the nominal intrinsics (None: the believed pose of ``cfg.calibration``)
        self.camera_calibration = calibration
        self._pictures: list[tuple[sapien.Entity, np.ndarray]] = []  # carried on the tip
        self.model = suction_fetch(self.cup)
        self.description = FETCH
        self.joint_names = list(ARM_JOINTS)
        self.limits: RobotLimits = FETCH.limits()
        t0 = time.perf_counter()
        #: the object screen's outcome (sim.objects.screen.ScreenResult; None: no screen)
        self.screened = None
        clutter = self._make_clutter()
        if cfg.substeps < 1:
            raise ConfigError(f"substeps {cfg.substeps}: physics steps per control step, >= 1")
        self.sapien_scene = new_scene(cfg.timestep / cfg.substeps, ground_z=-cfg.table_height)
        self._add_table()
        self._add_drop_box()
        if cfg.bin:
            add_bin(self.sapien_scene, clutter.config.bin)
        items = [
            (
                o.id,
                o.spec,
                [*o.quat_wxyz, *o.position],
                dict(mass=o.mass, density=o.density, friction=o.friction),
            )
            for o in clutter.objects
        ]
        built = place_objects(self.sapien_scene, items)
        self.objects = {
            o.id: TwinObject(
                o.id,
                o.spec.name,
                o.spec.category,
                o.spec.color,
                o.spec.level,
                built.bodies[o.id],
                o.spec.mesh,
            )
            for o in clutter.objects
        }
        self.removed = clutter.removed
        self.last_truth: np.ndarray | None = None  #: renderer masks of the last observe()
        self.bin_spec = asdict(clutter.config.bin) if cfg.bin else None
        self._load_robot()
        self.kinematics = FetchKinematics(self.model, self.base_pose, self.limits.bounds)
        self.home = self._home_pose(cfg.home_xyz, "home_xyz")
        aside = None if cfg.aside_xyz is None else self._home_pose(cfg.aside_xyz, "aside_xyz")
        bx, by = cfg.base_xy
        self.workspace = Workspace(
            base_xyz=(bx, by, -cfg.table_height),
            table_half=cfg.table_half,
            drop_xyz=cfg.drop_xyz,
            home=tuple(float(x) for x in self.home),
            aside=() if aside is None else tuple(float(x) for x in aside),
            bin=()
            if self.bin_spec is None
            else (
                0.0,
                0.0,
                self.bin_spec["inner_x"],
                self.bin_spec["inner_y"],
                self.bin_spec["height"],
                self.bin_spec["wall"],
            ),
        )
        #: TwinOracle labels of the scene (the SAPIEN scene is ``sapien_scene``)
        self.level, self.scene = str(cfg.level), f"seed {cfg.seed}"
        q = np.asarray(self.robot.get_qpos()).copy()
        q[self._arm_idx] = self.home
        self.robot.set_qpos(q)
        self._target = q.copy()
        self._apply_targets(q, np.zeros_like(q))
        check_depth_model(cfg.depth_model)
        if cfg.seal_model not in SEAL_MODELS:
            raise ConfigError(
                f"seal_model {cfg.seal_model!r}: choose one of {', '.join(SEAL_MODELS)}"
            )
        #: (object, tip and object pose) of the last no-seal verdict, not judged again
        self._last_judged: tuple[int, np.ndarray] | None = None
        self._seal_why: str | None = None  # :meth:`seal_verdict`
        self.renderer = Renderer(self.sapien_scene, cfg.camera)
        self._frames = 0  #: head-camera frames taken (seeds each frame's sensor noise)
        #: SAPIEN per-scene entity id -> object id (rendered masks, vacuum contacts)
        self._id_map = {o.entity.per_scene_id: oid for oid, o in self.objects.items()}
        self.vacuum_on = False
        self.joint: SuctionJoint | None = None
        self.held: int | None = None
        self.vacuum_log: list[VacuumEvent] = []
        self._stop = threading.Event()
        self.sim_time = 0.0  #: s simulated since the twin was built
        self.clock_start_ns = (
            time.time_ns() if cfg.clock_start_ns is None else int(cfg.clock_start_ns)
        )
        self._steps = 0
        self._video = None
        #: called after every physics step with the twin (safety monitors, tests, UIs)
        self.step_callbacks: list = []
        self.video_marker: tuple[np.ndarray, np.ndarray] | None = None
        for _ in range(round(0.3 / cfg.timestep)):  # let the arm reach its pose, objects rest
            self._step()
        self.start_positions = self.object_positions()
        self.setup_seconds = time.perf_counter() - t0

    # ----------------------------------------------------------------- world building
    def _make_clutter(self):
        """The settled clutter; none for ``num_objects`` 0 (an empty table, e.g. to
        calibrate the camera on)."""
        cfg = self.cfg
        cc = ClutterConfig(
            seed=cfg.seed,
            num_objects=max(1, cfg.num_objects),
            level=cfg.level,
            use_bin=cfg.bin,
            workspace_half=cfg.workspace_half,
            drop_low=(-0.08, -0.08, 0.5),
            drop_high=(0.08, 0.08, 0.8),
            redrop_rounds=4,
            timestep=cfg.timestep,
        )
        if cfg.num_objects == 0:
            return ClutterScene(cc, None, [], [], 0.0, True)
        library = load_library(cfg.objects, seed=0)
        if cfg.screen > 0:
            from sim.objects.screen import ScreenConfig, screen_library

            levels = level_numbers(cfg.level)
            level = [s for s in library if s.level in levels]
            self.screened = screen_library(level, self.cup, ScreenConfig(min_share=cfg.screen))
            if not self.screened.passed:
                raise ConfigError(
                    f"screen {cfg.screen}: none of the {len(level)} level-{cfg.level} object "
                    "models is pickable alone in that share of drops; lower the screen "
                    "(--screen) or use --screen 0 for every model"
                )
            library = self.screened.passed
        return generate_clutter(library, cc)

    def _add_table(self) -> None:
        b = self.sapien_scene.create_actor_builder()
        h = self.cfg.table_half
        mat = physx.PhysxMaterial(0.5, 0.5, 0.0)
        b.add_box_collision(sapien.Pose([0, 0, -0.02]), [h, h, 0.02], material=mat)
        b.add_box_visual(
            sapien.Pose([0, 0, -0.02]),
            [h, h, 0.02],
            material=srender.RenderMaterial(base_color=[0.55, 0.55, 0.5, 1]),
        )
        for sx in (-1, 1):  # legs, clear of the robot's base
            for sy in (-1, 1):
                p = [sx * (h - 0.03), sy * (h - 0.03), -self.cfg.table_height / 2 - 0.02]
                b.add_box_visual(
                    sapien.Pose(p),
                    [0.02, 0.02, self.cfg.table_height / 2 - 0.02],
                    material=srender.RenderMaterial(base_color=[0.3, 0.25, 0.2, 1]),
                )
        b.build_static(name="table")

    def _add_drop_box(self) -> None:
        x, y, _ = self.cfg.drop_xyz
        b = self.sapien_scene.create_actor_builder()
        spec = BinSpec(inner_x=0.3, inner_y=0.3, height=0.25, wall=0.01)
        from sim.world import bin_boxes

        z0 = -self.cfg.table_height
        rmat = srender.RenderMaterial(base_color=[0.2, 0.35, 0.6, 1])
        for c, half in bin_boxes(spec):
            b.add_box_collision(sapien.Pose([c[0] + x, c[1] + y, c[2] + z0]), half)
            b.add_box_visual(sapien.Pose([c[0] + x, c[1] + y, c[2] + z0]), half, material=rmat)
        b.build_static(name="drop_box")

    def _load_robot(self) -> None:
        loader = self.sapien_scene.create_urdf_loader()
        loader.fix_root_link = True
        self.robot = loader.load(str(self.model.urdf))
        bx, by = self.cfg.base_xy
        self.base_pose = pose_to_matrix(
            np.array([1.0, 0, 0, 0]), np.array([bx, by, -self.cfg.table_height])
        )
        self.robot.set_root_pose(sapien.Pose([bx, by, -self.cfg.table_height]))
        for link in self.robot.get_links():  # no self-collision; the world still collides
            for shape in link.get_collision_shapes():
                g = shape.get_collision_groups()
                shape.set_collision_groups([g[0], g[1], g[2] | (1 << 30), g[3]])
        self._joints = {j.name: j for j in self.robot.get_active_joints()}
        self._active = [j.name for j in self.robot.get_active_joints()]
        self._arm_idx = [self._active.index(n) for n in ARM_JOINTS]
        self._head_idx = [self._active.index(n) for n in HEAD_JOINTS]
        for n, j in self._joints.items():
            k = 2e5 if n == "torso_lift_joint" else 5e3
            j.set_drive_properties(k, k / 10, 1e6, "force")
        self._links = {ln.name: ln for ln in self.robot.get_links()}
        self.tip = self._links[TIP_LINK]
        q = np.zeros(len(self._active))
        q[self._arm_idx] = TUCK
        q[self._head_idx] = self._look_at_table(TUCK[0])
        self.robot.set_qpos(q)
        self._target = q.copy()
        self._apply_targets(q, np.zeros_like(q))

    def _home_pose(self, xyz, name: str) -> np.ndarray:
        """The arm with its cup at ``xyz`` pointing down (at rest beside the table, above its
        top and out of the camera's view), IK seeded with the real robot's rest pose."""
        from deploy.planning.planner import arm_spheres, body_collision, self_collision
        from deploy.robot.workspace import load_workspace

        rng = np.random.default_rng(0)
        seeds = np.concatenate(
            [
                np.array(load_workspace().home)[None],  # the real robot's rest pose
                TUCK[None],
                rng.uniform(*self.limits.bounds.T, (64, 8)),
            ]
        )
        seeds[1:, 0] = TUCK[0]
        r = self.kinematics.ik(np.array(xyz), np.array([0.0, 0.0, -1.0]), seeds)
        if r.q is None:
            raise ConfigError(f"{name} {xyz}: out of the arm's reach")
        c, rad = arm_spheres(self.kinematics, r.q[None])
        why = self_collision(c, rad) or body_collision(self.kinematics, r.q[None], c, rad)
        if why is not None:
            raise ConfigError(f"{name} {xyz}: the arm there: {why}")
        return r.q

    def _look_at_table(self, torso: float) -> np.ndarray:
        """Head pan / tilt aiming the camera's optical axis at the workspace centre."""
        best, best_err = np.zeros(2), np.inf
        q = np.zeros(len(self._active))
        q[self._arm_idx] = TUCK
        q[self._active.index("torso_lift_joint")] = torso
        for tilt in np.linspace(0.3, 1.2, 46):
            q[self._head_idx] = [0.0, tilt]
            self.robot.set_qpos(q)
            cam = self._links[CAMERA_FRAME].entity_pose
            m = cam.to_transformation_matrix()
            d = np.array([0.0, 0.0, 0.02]) - m[:3, 3]
            err = np.arccos(np.clip(d @ m[:3, 2] / np.linalg.norm(d), -1, 1))
            if err < best_err:
                best, best_err = np.array([0.0, tilt]), err
        return best

    # ----------------------------------------------------------------- control
    def _apply_targets(self, q: np.ndarray, v: np.ndarray) -> None:
        for i, n in enumerate(self._active):
            self._joints[n].set_drive_target(float(q[i]))
            self._joints[n].set_drive_velocity_target(float(v[i]))

    def _step(self) -> None:
        """One control step: ``cfg.substeps`` physics steps, the seal judged after each."""
        for _ in range(self.cfg.substeps):
            self.robot.set_qf(self.robot.compute_passive_force(True, True))
            self.sapien_scene.step()
            if self.vacuum_on:
                self._update_vacuum()
        self.sim_time += self.cfg.timestep
        self._steps += 1
        if self._video is not None and self._steps % self._video["every"] == 0:
            self._capture()
        for cb in self.step_callbacks:
            cb(self)

    # ----------------------------------------------------------------- video
    def start_video(self, path, fps: int = 15, width: int = 480, height: int = 360) -> None:
        """Record a third-person MP4 (an overview camera, the chosen grasp drawn)."""
        import cv2

        from sim.transforms import CV_TO_SAPIEN, look_at, matrix_to_quat_wxyz

        fovy = np.deg2rad(50.0)
        cam = self.sapien_scene.add_camera("overview", width, height, fovy, 0.05, 5.0)
        c2w = look_at(np.array([0.75, -0.95, 0.75]), np.array([-0.15, -0.15, 0.0]))
        r = c2w[:3, :3] @ CV_TO_SAPIEN.T
        cam.entity.set_pose(sapien.Pose(c2w[:3, 3], matrix_to_quat_wxyz(r)))
        f = height / 2 / np.tan(fovy / 2)
        K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise RuntimeError(f"cannot write a video to {path} (OpenCV mp4v writer failed)")
        every = max(1, round(1.0 / (fps * self.cfg.timestep)))
        self._video = dict(
            cam=cam, writer=writer, K=K, w2c=np.linalg.inv(c2w), every=every, frames=0
        )

    def _capture(self) -> None:
        import cv2

        v = self._video
        self._sync_pictures()
        self.sapien_scene.update_render()
        v["cam"].take_picture()
        rgb = (np.clip(v["cam"].get_picture("Color")[..., :3], 0, 1) * 255).astype(np.uint8)
        img = np.ascontiguousarray(rgb[..., ::-1])
        if self.video_marker is not None:
            p, a = self.video_marker
            pts = np.stack([p, p - 0.06 * a])
            pc = pts @ v["w2c"][:3, :3].T + v["w2c"][:3, 3]
            if np.all(pc[:, 2] > 0):
                uv = (pc[:, :2] / pc[:, 2:3]) * v["K"][0, 0] + v["K"][:2, 2]
                a_, b_ = tuple(int(x) for x in uv[1]), tuple(int(x) for x in uv[0])
                cv2.arrowedLine(img, a_, b_, (40, 220, 40), 2, tipLength=0.3)
                cv2.circle(img, b_, 4, (40, 220, 40), -1)
        label = "sealed" if self.vacuum_sealed() else ("vacuum on" if self.vacuum_on else "")
        cv2.putText(
            img,
            f"t {self.sim_time:5.1f} s  {label}",
            (8, 20),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (255, 255, 255),
            1,
        )
        v["writer"].write(img)
        v["frames"] += 1

    def stop_video(self) -> int:
        """Finish the MP4; returns the number of frames written."""
        if self._video is None:
            return 0
        self._video["writer"].release()
        n = self._video["frames"]
        self._video = None
        return n

    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos())[self._arm_idx].astype(float)

    def execute(self, traj: JointTrajectory, until=None) -> ExecResult:
        """Follow ``traj`` (refused before any motion if it breaks a limit); ``until`` is
        polled after every physics step (:meth:`deploy.types.Robot.execute`)."""
        try:
            check_trajectory(traj, self.limits, start=self.joint_positions())
        except LimitError as e:
            return ExecResult(empty_trajectory(self.joint_names), False, str(e))
        self._stop.clear()
        dt = self.cfg.timestep
        n = int(np.ceil(traj.duration / dt)) + 1
        rec_t, rec_q, rec_v = [], [], []
        t0 = self.sim_time
        completed, reason = True, ""
        # The drive targets at every step, interpolated for all steps at once.
        ts = np.minimum(np.arange(n) * dt, traj.duration)
        q_all = np.stack([np.interp(ts, traj.times, traj.positions[:, i]) for i in range(8)], 1)
        v_all = np.stack([np.interp(ts, traj.times, traj.velocities[:, i]) for i in range(8)], 1)
        arm = [self._joints[self._active[i]] for i in self._arm_idx]
        for k in range(n):
            if self._stop.is_set():
                completed, reason = False, "stopped"
                break
            self._target[self._arm_idx] = q_all[k]
            for j, qk, vk in zip(arm, q_all[k].tolist(), v_all[k].tolist(), strict=True):
                j.set_drive_target(qk)
                j.set_drive_velocity_target(vk)
            self._step()
            if until is not None and until():
                completed, reason = False, STOPPED
            tol = self.cfg.path_tolerance
            if tol is not None:
                off = np.abs(self.joint_positions() - q_all[k])
                if off.max() > tol:
                    j = int(np.argmax(off))
                    completed = False
                    reason = (
                        f"path tolerance violated: {ARM_JOINTS[j]} {off[j]:.3f} off its "
                        f"trajectory (tolerance {tol}); the arm struck something"
                    )
            if k % self.cfg.record_every == 0 or k == n - 1 or not completed:
                rec_t.append(self.sim_time - t0)
                rec_q.append(self.joint_positions())
                rec_v.append(np.asarray(self.robot.get_qvel())[self._arm_idx])
            if not completed:
                break
        if not completed:  # hold where the arm is, at once
            self._target[self._arm_idx] = self.joint_positions()
            self._apply_targets(self._target, np.zeros_like(self._target))
        else:
            for _ in range(round(0.05 / dt)):  # let the drives settle on the final point
                self._step()
        q = np.array(rec_q).reshape(-1, 8)
        v = np.array(rec_v).reshape(-1, 8)
        times = np.array(rec_t)
        acc = np.gradient(v, times, axis=0) if len(times) > 2 else np.zeros_like(v)
        return ExecResult(JointTrajectory(self.joint_names, times, q, v, acc), completed, reason)

    def head_positions(self) -> np.ndarray:
        """(pan, tilt) rad now."""
        return np.asarray(self.robot.get_qpos())[self._head_idx].astype(float)

    def drive_head(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Drive the head (pan, tilt) towards ``q`` at velocity ``v`` from the next physics
        step on; the target is kept when an arm trajectory stops."""
        v = np.zeros(len(self._head_idx)) if v is None else v
        joints = [self._joints[self._active[i]] for i in self._head_idx]
        for j, i, qk, vk in zip(joints, self._head_idx, q, v, strict=True):
            self._target[i] = float(qk)
            j.set_drive_target(float(qk))
            j.set_drive_velocity_target(float(vk))

    def point_head(self, q: np.ndarray) -> ExecResult:
        """Turn the head to (pan, tilt) ``q`` along a jerk-limited trajectory within the
        head's limits (:func:`deploy.views.head_motion`), then let it settle; refused
        (nothing moves) where ``q`` is beyond the joints' range."""
        from deploy.views import head_motion

        lim = self.description.limits(tuple(HEAD_JOINTS))
        q = np.asarray(q, float)
        if q.shape != (2,) or np.any(q < lim.lower) or np.any(q > lim.upper):
            return ExecResult(
                empty_trajectory(HEAD_JOINTS),
                False,
                f"head target {q} outside the pan/tilt range {lim.lower} .. {lim.upper}",
            )
        traj = head_motion(self.head_positions(), q, lim)
        dt = self.cfg.timestep
        ts = np.arange(int(np.ceil(traj.duration / dt)) + 1) * dt
        rec_t, rec_q = [], []
        t0 = self.sim_time
        for k, t in enumerate(np.minimum(ts, traj.duration)):
            qk = [np.interp(t, traj.times, traj.positions[:, i]) for i in range(2)]
            vk = [np.interp(t, traj.times, traj.velocities[:, i]) for i in range(2)]
            self.drive_head(np.array(qk), np.array(vk))
            self._step()
            if k % self.cfg.record_every == 0:
                rec_t.append(self.sim_time - t0)
                rec_q.append(self.head_positions())
        self.drive_head(q)
        for _ in range(round(0.3 / dt)):  # the camera still after the move
            self._step()
        rec_t.append(self.sim_time - t0)
        rec_q.append(self.head_positions())
        z = np.zeros((len(rec_t), 2))
        done = JointTrajectory(list(HEAD_JOINTS), np.array(rec_t), np.array(rec_q), z, z)
        return ExecResult(done, True)

    def wait(self, seconds: float) -> None:
        """Hold the current targets for ``seconds`` of simulated time (e.g. vacuum build-up)."""
        for _ in range(max(1, round(seconds / self.cfg.timestep))):
            self._step()

    def stop(self) -> None:
        """Halt at once: the running :meth:`execute` holds the current position and returns."""
        self._stop.set()

    # ----------------------------------------------------------------- vacuum
    def set_vacuum(self, on: bool) -> None:
        if not on and not self.vacuum_on:
            return  # already off: nothing changes, nothing to log
        self.vacuum_on = bool(on)
        if not on and self.joint is not None:
            self.joint.release()
            self.joint, self.held = None, None
        elif on:
            if self.joint is None:
                self._seal_why = NEVER_NEAR
            self._update_vacuum()
        self.vacuum_log.append(VacuumEvent(self.now(), self.vacuum_on, self.vacuum_sealed()))

    def vacuum_sealed(self) -> bool:
        """A seal holds an object, or a plate carried on the cup (:meth:`carry_picture`)
        while the vacuum is on."""
        held = self.joint is not None and self.joint.attached
        return held or (self.vacuum_on and bool(self._pictures))

    def seal_strain(self) -> float | None:
        """The held seal's strain (:meth:`sim.suction.dynamics.SuctionJoint.strain`), None
        when nothing is held."""
        if self.joint is None or not self.joint.attached:
            return None
        return self.joint.strain()

    def vacuum_events(self, since: float) -> list[VacuumEvent]:
        return [e for e in self.vacuum_log if e.t >= since]

    def now(self) -> float:
        """The twin's clock (s since 1970): its start plus the simulated time."""
        return self.clock_start_ns * 1e-9 + self.sim_time

    def close(self) -> None:
        """Nothing to release (the scene goes with the object); the video is finished."""
        self.stop_video()

    def tip_pose(self) -> np.ndarray:
        return self.tip.entity_pose.to_transformation_matrix()

    def _update_vacuum(self) -> None:
        if self.joint is not None:
            broke = self.joint.check()
            if broke != OK:
                log.info("seal broke on object %s", self.held)
                self._seal_why = f"object {self.held}: sealed, then the {BREAKS[broke]}"
                self.joint, self.held = None, None
                self.vacuum_log.append(VacuumEvent(self.now(), True, False))
            return
        m = self.tip_pose()
        a, p = m[:3, 0], m[:3, 3]
        # from 5 mm behind the lip (inside the bellows, whose collision shape ends 10 mm
        # behind it): a ray starting on the cup's own shape would hit the cup
        back = 0.005
        hit = self.sapien_scene.physx_system.raycast(
            (p - back * a).astype(np.float32), a.astype(np.float32), back + 0.008
        )
        if hit is None or hit.component is None:
            return
        if hit.distance - back > 0.004:  # the lip is not on the surface yet
            return
        oid = self._id_map.get(hit.component.entity.per_scene_id)
        if oid is None:
            self._seal_why = f"the lip on {hit.component.entity.name or 'a fixture'}, no object"
            return
        here = np.concatenate([p, self.objects[oid].entity.pose.p, self.objects[oid].entity.pose.q])
        # the reference model costs ~25 ms a verdict: not judged again where nothing moved
        # (the 960-ray model, 1 ms, judges every step as it always has)
        if self._last_judged is not None and self.cfg.seal_model == "reference":
            last_oid, last_here = self._last_judged
            if last_oid == oid and np.abs(last_here - here).max() < 2e-4:
                return  # judged no seal here already: neither the cup nor the object moved
        contact = np.asarray(hit.position, float)
        g = Grasps([oid], [contact], [m[:3, :3]])
        if self.cfg.seal_model == "reference":
            res = reference_seal(self.geometry(), g, self.cup)
            why = REFERENCE_REASONS[int(res.reason[0])]
        else:
            res = seal.simsuction_seal(self.geometry(), g, self.cup)
            why = f"{seal.REASONS[int(res.reason[0])]} (strain {res.max_strain[0]:.3f})"
        if not res.ok[0]:
            log.debug("no seal on object %d: %s", oid, why)
            self._last_judged = (oid, here)
            self._seal_why = f"object {oid}: {why}"
        if res.ok[0]:
            self._last_judged = None
            self._seal_why = None
            # the joint frame is the lip where it is now (pressed in or not): zero stretch
            self.joint = SuctionJoint(
                self.sapien_scene,
                self.tip.entity,
                self.objects[oid].entity,
                self.tip.entity_pose,
                self.cup,
            )
            self.held = oid
            self.vacuum_log.append(VacuumEvent(self.now(), True, True))

    def add_parts(self, parts, settle_s: float = 0.5) -> list[int]:
        """Put fixtures on the table, e.g. a testboard: ``parts`` are (name, mesh in the
        world frame (m), loose) items; a loose part is a dynamic PLA body (its convex
        hull), the others are static bodies with their exact meshes (taped down). They
        become objects of the twin (ids after the clutter's): rendered masks, vacuum,
        seal and lift work on them as on any object. Returns their ids."""
        from sim.world import add_convex_body, add_fixed_mesh

        ids = []
        next_id = max(self.objects, default=0) + 1
        for k, (name, mesh, loose) in enumerate(parts):
            oid = next_id + k
            if loose:
                ent = add_convex_body(self.sapien_scene, mesh, 1240.0, 0.5, name)
            else:
                ent = add_fixed_mesh(self.sapien_scene, mesh, 0.5, name)
            self.objects[oid] = TwinObject(oid, name, "fixture", "", 0, ent, mesh)
            self._id_map[ent.per_scene_id] = oid
            ids.append(oid)
        for _ in range(round(settle_s / self.cfg.timestep)):
            self._step()
        self.start_positions = self.object_positions()
        return ids

    def geometry(self) -> SceneGeometry:
        """Exact ray-casting geometry of the objects at their current poses."""
        meshes = {}
        for oid, o in self.objects.items():
            t = o.entity.pose.to_transformation_matrix()
            v = o.mesh.vertices @ t[:3, :3].T + t[:3, 3]
            meshes[oid] = trimesh.Trimesh(v, o.mesh.faces, process=False)
        return SceneGeometry(meshes, self.bin_spec)

    # ----------------------------------------------------------------- sensing
    def object_positions(self) -> dict[int, np.ndarray]:
        return {oid: np.asarray(o.entity.pose.p, float) for oid, o in self.objects.items()}

    # ----------------------------------------------------------------- the oracle
    def catalogue(self) -> dict[int, dict]:
        return {
            oid: dict(name=o.name, color=o.color, category=o.category)
            for oid, o in self.objects.items()
        }

    def object_name(self, oid: int) -> str:
        o = self.objects.get(oid)
        return o.name if o else ""

    def object_z(self, oid: int) -> float | None:
        o = self.objects.get(oid)
        return None if o is None else float(o.entity.pose.p[2])

    def truth_masks(self) -> np.ndarray | None:
        return self.last_truth

    def mark_grasp(self, position: np.ndarray, approach: np.ndarray) -> None:
        self.video_marker = (np.asarray(position), np.asarray(approach))

    def seal_verdict(self) -> str | None:
        return self._seal_why

    def weight_at(self, oid: int, contact: np.ndarray) -> tuple[float, float] | None:
        o = self.objects.get(oid)
        if o is None:
            return None
        body = o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        com = (o.entity.pose * body.cmass_local_pose).p
        lever = float(np.linalg.norm(np.asarray(contact, float)[:2] - np.asarray(com)[:2]))
        return float(body.get_mass()), lever

    def on_table(self) -> list[int]:
        """Objects still in the workspace (on the table or in the bin)."""
        h = self.cfg.table_half
        return [
            oid
            for oid, p in self.object_positions().items()
            if abs(p[0]) < h and abs(p[1]) < h and p[2] > -0.05
        ]

    def believed_camera(self) -> tuple[np.ndarray, CameraIntrinsics]:
        """The head camera's pose and intrinsics as the robot believes them (what
        :meth:`observe` and :meth:`tf` report); :meth:`camera_pose` is the truth.

        Uncalibrated, the belief is the URDF's camera off by ``cfg.calibration``. With a
        :attr:`camera_calibration`, its sections replace the belief: the camera is its
        ``parent_T_camera`` on the mount link (whose pose the joints give exactly), and its
        intrinsics are the calibrated ones."""
        pose, intr = self.cfg.calibration.believed(self.camera_pose(), self.cfg.camera)
        cal = self.camera_calibration
        if cal is not None and cal.extrinsics is not None:
            pose = self.link_pose(cal.extrinsics.parent_frame) @ cal.extrinsics.parent_T_camera
        if cal is not None and cal.intrinsics is not None:
            k = cal.intrinsics.K
            intr = replace(intr, fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2])
        return pose, intr

    def link_pose(self, name: str) -> np.ndarray:
        """A link's pose in the table frame (the robot's own forward kinematics: exact)."""
        if name not in self._links:
            raise ConfigError(f"the twin's Fetch has no link {name!r}")
        return self._links[name].entity_pose.to_transformation_matrix()

    # ----------------------------------------------------------------- printed targets
    def carry_picture(self, picture: np.ndarray, extent, tip_T_plate: np.ndarray):
        """Mount a printed plate on the cup (a calibration target held by suction): it
        follows the tip at ``tip_T_plate`` (:func:`sim.world.add_picture_plate` frame)."""
        ent = add_picture_plate(self.sapien_scene, picture, extent, name="carried_plate")
        self._pictures.append((ent, np.asarray(tip_T_plate, float)))
        self._sync_pictures()
        return ent

    def show_picture(self, picture: np.ndarray, extent, world_T_plate: np.ndarray):
        """A printed board at a fixed pose in the table frame (held up by a person)."""
        ent = add_picture_plate(self.sapien_scene, picture, extent, name="board")
        ent.set_pose(sapien.Pose(np.asarray(world_T_plate, float)))
        return ent

    def _sync_pictures(self) -> None:
        if self._pictures:
            tip = self.tip_pose()
            for ent, tip_T_plate in self._pictures:
                ent.set_pose(sapien.Pose(tip @ tip_T_plate))

    def camera_pose(self) -> np.ndarray:
        """The head camera's true pose (twin-only truth; the robot sees
        :meth:`believed_camera`)."""
        return self._links[CAMERA_FRAME].entity_pose.to_transformation_matrix()

    def observe(self) -> RobotObservation:
        """A head-camera frame as the robot gets it: rendered with the true camera, sensed
        through the depth model, and labelled with the believed camera pose and
        intrinsics (:class:`CalibrationError`). ``seg`` is twin-only truth."""
        true_pose = self.camera_pose()
        self._sync_pictures()
        view = self.renderer.render(self.cfg.camera, true_pose, self._id_map)
        rgb, depth, encoding = view.rgb, view.depth, "32FC1"
        if self.cfg.depth_model == "carmine":
            rng = np.random.default_rng([self.cfg.seed, 3, self._frames])
            normals_cam = view.normals @ true_pose[:3, :3]
            depth = apply_depth_model(view.depth, view.K, rng, normals_cam, view.rgb)
            rgb = apply_rgb_model(view.rgb, rng)
            encoding = "16UC1"  # OpenNI's whole millimetres
        self._frames += 1
        self.last_truth = view.seg  # the renderer's masks of this frame (the sim segmenter)
        pose, intr = self.believed_camera()
        return RobotObservation(
            rgb,
            depth,
            intr.K,
            pose,
            list(self.joint_names),
            self.joint_positions(),
            self.clock_start_ns + int(round(self.sim_time * 1e9)),
            seg=view.seg,
            depth_encoding=encoding,
            depth_model=self.cfg.depth_model,
        )

    def tf(self) -> dict[str, np.ndarray]:
        return {
            "base_link": self.base_pose.copy(),
            CAMERA_FRAME: self.believed_camera()[0],
            CAMERA_MOUNT: self.link_pose(CAMERA_MOUNT),
            TIP_LINK: self.tip_pose(),
        }
