"""Q_dynamics: lift each candidate's object with a D6 suction joint in SAPIEN.

A kinematic cup (no collision shapes: Q_collision already cleared the tool) is placed at the
contact; if the seal model passed, a D6 drive joins cup and object at the contact frame:
linear drives with the cup's stiffness and damping whose force is capped at the cup's
force limit, and a slerp drive whose stiffness bends the bellows to the bend angle at the
torque limit, where it is capped. The cup then lifts straight up with a trapezoidal
velocity profile and holds.

PhysX D6 drives take ``force_limit`` as an impulse per step, so F newtons are passed as
F * timestep. PhysX has no break force for drives: a capped drive simply stretches, so the
seal is declared broken when the joint stretches beyond what the capped force allows
(``break_stretch`` times force_limit / stiffness) or bends past the bend angle (a moment
above the torque limit: the capped drive gives way); then the drive is removed and the
object falls.

Every trial starts from the same settled state (``PhysxSystem.pack`` / ``unpack``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien

from sim.grasp import Grasps
from sim.suction.cup import CupSpec
from sim.transforms import matrix_to_quat_wxyz

OK, BROKE_FORCE, BROKE_BEND, NOT_LIFTED = 0, 1, 2, 3
REASONS = {
    OK: "ok",
    BROKE_FORCE: "seal broke (force)",
    BROKE_BEND: "seal broke (bend/torque)",
    NOT_LIFTED: "object did not rise",
}


#: PhysX's slerp drive is a spring on the vector part of the relative rotation's
#: quaternion (sin(angle / 2), about half the angle), in constraint rows that see half the
#: angular velocity: a stiffness (and damping) k gives a moment of about k / 4 per radian,
#: and a limit L holds a moment of L / 2 (measured in SAPIEN 3.0.3, a bar held at one end:
#: 0.05-0.5 N m bent it 4.2x further than the moment over k, and 0.29 N m broke a seal
#: specified to hold 0.6). The joint passes 4 k and 2 L, so that the bellows bend as the
#: cup specifies (``tests/sim/test_dynamics.py``). Until 2026-12-24 it passed k and L: the
#: seal gave way at about a third of its torque limit. SAPIEN's ``set_limit_cone`` sets
#: PhysX's swing limit without limiting the swing axes, so a cone limit would do nothing;
#: the bend is held by the drive alone.
SLERP_STIFFNESS_GAIN = 4.0
SLERP_LIMIT_GAIN = 2.0


@dataclass(frozen=True)
class LiftConfig:
    """The lift of the dynamics check."""

    height: float = 0.10  #: m (the paper's code: 10 cm)
    accel: float = 2.0  #: m/s^2, a brisk arm
    speed: float = 0.25  #: m/s, top lift speed
    hold: float = 0.3  #: s held at the top
    break_stretch: float = (
        1.5  #: joint stretch, in units of force_limit / stiffness, that breaks the seal
    )
    bend_margin: float = 0.05  #: rad beyond the bend angle that breaks the seal
    rise_fraction: float = 0.8  #: the object must rise by this fraction of the lift
    #: PhysX (position, velocity) solver iterations of a sealed object, so of the island of
    #: bodies touching it (PhysX solves an island with the largest count among its bodies),
    #: while the seal holds. At the scene's 10 / 1 the solver does not converge in a pile:
    #: pressing, the drive pushed with 9 N of contacts against its 20 N limit, and pulling
    #: it let a 36 g bottle stretch the seal to 0.95 of its break without rising, where 40 /
    #: 8 gives the 20 N and lifts it (benchmarks/lift_probe.py, level-2 scene 1005)
    solver_iterations: tuple[int, int] = (40, 8)
    #: N/m along the approach while the bellows are compressed (the cup pressed further
    #: into the object than where the seal formed). The seal's drive is stiff against
    #: pulling and shearing (CupSpec.stiffness), but bellows give way when pressed: with the
    #: stiff drive both ways, the twin's 4-8 mm press after the seal formed pushed the object
    #: with the drive's full 20 N into the pile, which shifted and turned it, so the seal
    #: was strained before the lift began (median 0.4, up to 0.9 of its break; 10 of 27
    #: lifts of level-2 scene 1006 set down). 250 N/m: 2 N at 8 mm, 5 N over the 20 mm
    #: bellows. None: the stiff drive both ways (datasets made before 2026-12-24)
    press_stiffness: float | None = 250.0


def lift_profile(cfg: LiftConfig, dt: float) -> np.ndarray:
    """Cup heights (m, relative) per step: trapezoidal velocity up to ``height``, then hold."""
    t_acc = cfg.speed / cfg.accel
    d_acc = 0.5 * cfg.accel * t_acc**2
    if 2 * d_acc > cfg.height:  # triangular profile
        t_acc = np.sqrt(cfg.height / cfg.accel)
        d_acc, v_top, t_cruise = cfg.height / 2, cfg.accel * t_acc, 0.0
    else:
        v_top, t_cruise = cfg.speed, (cfg.height - 2 * d_acc) / cfg.speed
    total = 2 * t_acc + t_cruise
    t = np.arange(1, int(np.ceil((total + cfg.hold) / dt)) + 1) * dt

    def z(tt):
        if tt < t_acc:
            return 0.5 * cfg.accel * tt**2
        if tt < t_acc + t_cruise:
            return d_acc + v_top * (tt - t_acc)
        if tt < total:
            r = total - tt
            return cfg.height - 0.5 * cfg.accel * r**2
        return cfg.height

    return np.array([z(tt) for tt in t])


@dataclass
class DynamicsResult:
    ok: np.ndarray  #: bool (M,)
    reason: np.ndarray  #: int8 (M,)
    rise: np.ndarray  #: float32 (M,), how far the object's attachment point rose (m)


class SuctionJoint:
    """A sealed cup: a D6 drive between the cup body and an object at the contact, with the
    cup's stiffness, damping, force and torque limits and bend stiffness, and the seal-break test.
    The dataset's dynamics check and the robot twin share it, so they share the physics."""

    def __init__(
        self,
        scene: sapien.Scene,
        cup_entity: sapien.Entity,
        obj: sapien.Entity,
        contact: sapien.Pose,
        cup: CupSpec,
        lift: LiftConfig = LiftConfig(),
    ):
        self.obj, self.cup_entity, self.cup, self.lift = obj, cup_entity, cup, lift
        dt = scene.get_timestep()
        self.in_obj = obj.pose.inv() * contact
        self.in_cup = cup_entity.pose.inv() * contact
        body = obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        self._iterations = None
        if body is not None:
            body.wake_up()
            self._iterations = (
                body.get_solver_position_iterations(),
                body.get_solver_velocity_iterations(),
            )
            body.set_solver_position_iterations(max(lift.solver_iterations[0], self._iterations[0]))
            body.set_solver_velocity_iterations(max(lift.solver_iterations[1], self._iterations[1]))
            self.drive = scene.create_drive(cup_entity, self.in_cup, obj, self.in_obj)
            self._drive_on = obj
        else:
            # a static object (a fixture taped down) cannot carry a drive: the cup is held
            # to the world at the contact, and pulling away stretches it until it breaks
            self.drive = scene.create_drive(None, obj.pose * self.in_obj, cup_entity, self.in_cup)
            self._drive_on = cup_entity
        f_imp, t_imp = cup.force_limit * dt, cup.torque_limit * dt
        for setter in (
            self.drive.set_drive_property_x,
            self.drive.set_drive_property_y,
            self.drive.set_drive_property_z,
        ):
            setter(cup.stiffness, cup.damping, f_imp)
        # the bellows bend by the moment over this stiffness, reaching the bend angle at the
        # torque limit; past it the capped drive gives way and the bend grows to the break
        k_rot = cup.torque_limit / max(cup.bend_angle, 1e-3)
        self.drive.set_drive_property_slerp(
            SLERP_STIFFNESS_GAIN * k_rot,
            SLERP_STIFFNESS_GAIN * k_rot * 0.05,
            SLERP_LIMIT_GAIN * t_imp,
        )
        self.max_stretch = lift.break_stretch * cup.force_limit / cup.stiffness
        self._f_imp = f_imp
        self._pressed = False  # the drive along the approach is the soft press spring
        self.attached = True

    def attachment(self) -> sapien.Pose:
        """World pose of the contact frame on the object."""
        return self.obj.pose * self.in_obj

    def _along(self) -> tuple[sapien.Pose, sapien.Pose, np.ndarray, float]:
        """(attachment, cup frame, their offset, its part along the approach: > 0 pulled
        apart, < 0 the bellows compressed)."""
        attach = self.attachment()
        cup_frame = self.cup_entity.pose * self.in_cup
        d = np.asarray(attach.p - cup_frame.p, float)
        axis = cup_frame.to_transformation_matrix()[:3, 0]  # the approach, into the object
        return attach, cup_frame, d, float(d @ axis)

    def _comply(self) -> None:
        """The bellows' give under compression (``LiftConfig.press_stiffness``): the drive
        along the approach is the soft press spring while compressed, the seal's stiff one
        otherwise (the two agree where the offset crosses 0)."""
        k = self.lift.press_stiffness
        if k is None:
            return
        pressed = self._along()[3] < 0.0
        if pressed != self._pressed:
            cup = self.cup
            if pressed:
                self.drive.set_drive_property_x(k, k * cup.damping / cup.stiffness, self._f_imp)
            else:
                self.drive.set_drive_property_x(cup.stiffness, cup.damping, self._f_imp)
            self._pressed = pressed

    def _deformation(self) -> tuple[float, float]:
        """(stretch m, bend angle rad) of the seal now."""
        attach, cup_frame, d, along = self._along()
        # pulling apart (along > 0) and shearing stretch the seal; pressing the cup further
        # into the object (along < 0) compresses the bellows and does not break it
        stretch = float(np.sqrt(max(along, 0.0) ** 2 + max(d @ d - along * along, 0.0)))
        rel = cup_frame.inv() * attach
        return stretch, float(2 * np.arccos(np.clip(abs(rel.q[0]), 0, 1)))

    def strain(self) -> float:
        """How close the seal is to breaking: the larger of its stretch and its bend over
        what breaks it (0: unloaded, 1: breaks). What a vacuum sensor reads as the pressure
        rising while the lip deforms and starts to leak. 1 once broken."""
        if not self.attached:
            return 1.0
        stretch, angle = self._deformation()
        return max(
            stretch / self.max_stretch, angle / (self.cup.bend_angle + self.lift.bend_margin)
        )

    def check(self) -> int:
        """Once per physics step while sealed: the bellows' give under compression
        (:meth:`_comply`), then the seal-break test: OK while sealed; BROKE_FORCE /
        BROKE_BEND (and the drive removed) once it breaks."""
        if not self.attached:
            return BROKE_FORCE
        self._comply()
        stretch, angle = self._deformation()
        if stretch > self.max_stretch or angle > self.cup.bend_angle + self.lift.bend_margin:
            self.release()
            return BROKE_FORCE if stretch > self.max_stretch else BROKE_BEND
        return OK

    def release(self) -> None:
        if self.attached:
            self._drive_on.remove_component(self.drive)
            body = self.obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            if body is not None:
                body.wake_up()
                if self._iterations is not None:
                    body.set_solver_position_iterations(self._iterations[0])
                    body.set_solver_velocity_iterations(self._iterations[1])
            self.attached = False


class DynamicsTester:
    """Runs lift trials in a settled SAPIEN scene. ``bodies`` maps object id -> entity."""

    def __init__(
        self,
        scene: sapien.Scene,
        bodies: dict[int, sapien.Entity],
        cup: CupSpec,
        lift: LiftConfig = LiftConfig(),
    ):
        self.scene, self.bodies, self.cup, self.lift = scene, bodies, cup, lift
        self.dt = scene.get_timestep()
        self.profile = lift_profile(lift, self.dt)
        ent = sapien.Entity()
        ent.set_name("suction_cup")
        self._cup_body = sapien.physx.PhysxRigidDynamicComponent()
        self._cup_body.set_kinematic(True)
        ent.add_component(self._cup_body)
        ent.set_pose(sapien.Pose([0, 0, -10]))
        scene.add_entity(ent)
        self._cup = ent
        self.state = scene.physx_system.pack()

    def trial(
        self, object_id: int, position: np.ndarray, rotation: np.ndarray
    ) -> tuple[bool, int, float]:
        """One lift of object ``object_id`` from contact ``position`` with frame ``rotation``."""
        sys_ = self.scene.physx_system
        sys_.unpack(self.state)
        cup, lim = self.cup, self.lift
        # the cup frame: x along the approach, as SAPIEN's suction convention in the paper
        q = matrix_to_quat_wxyz(rotation)
        contact = sapien.Pose(np.asarray(position, float), q)
        self._cup.set_pose(contact)
        self._cup_body.set_kinematic_target(contact)
        obj = self.bodies[object_id]
        joint = SuctionJoint(self.scene, self._cup, obj, contact, cup, lim)
        start = joint.attachment().p.copy()
        reason = OK
        for dz in self.profile:
            target = sapien.Pose(contact.p + np.array([0, 0, dz]), q)
            self._cup_body.set_kinematic_target(target)
            self.scene.step()
            reason = joint.check()
            if reason != OK:
                break
        rise = float(joint.attachment().p[2] - start[2])
        if reason == OK:
            joint.release()
            if rise < lim.rise_fraction * lim.height:
                reason = NOT_LIFTED
        return reason == OK, reason, rise

    def run(self, grasps: Grasps, mask: np.ndarray | None = None) -> DynamicsResult:
        """Trials for the candidates where ``mask`` is True; the others get reason -1."""
        m = len(grasps)
        ok = np.zeros(m, bool)
        reason = np.full(m, -1, np.int8)
        rise = np.full(m, np.nan, np.float32)
        for i in np.nonzero(np.ones(m, bool) if mask is None else mask)[0]:
            ok[i], reason[i], rise[i] = self.trial(
                int(grasps.object_id[i]), grasps.position[i], grasps.rotation[i]
            )
        self.scene.physx_system.unpack(self.state)
        return DynamicsResult(ok, reason, rise)
