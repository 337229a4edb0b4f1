"""Q_dynamics with the D6 suction joint: the cup's force limit against known loads."""

from __future__ import annotations

import numpy as np
import pytest
import sapien
import trimesh

from sim.grasp import frame_from_approach
from sim.objects.library import ObjectSpec
from sim.suction.cup import load_cup
from sim.suction.dynamics import BROKE_BEND, BROKE_FORCE, DynamicsTester, LiftConfig, lift_profile
from sim.world import build_object, new_scene


def box_spec(ext, name="box"):
    return ObjectSpec(
        name, "box", 1, "red", (1, 0, 0, 1), trimesh.creation.box(extents=ext), "test"
    )


def stack_scene(masses):
    """Boxes of 8 x 8 x 4 cm stacked at the origin with the given masses (kg), bottom first."""
    scene = new_scene()
    bodies = {}
    spec = box_spec([0.08, 0.08, 0.04])
    for i, m in enumerate(masses):
        density = m / spec.volume
        ent = build_object(
            scene, spec, sapien.Pose([0, 0, 0.02 + 0.0401 * i]), density, 0.8, f"obj_{i + 1}"
        )
        bodies[i + 1] = ent
    for _ in range(120):
        scene.step()
    return scene, bodies


def lift(scene, bodies, oid, z, cup="bellows_15mm"):
    tester = DynamicsTester(scene, bodies, load_cup(cup))
    rot = frame_from_approach(np.array([[0.0, 0.0, -1.0]]))[0]
    return tester.trial(oid, np.array([0.0, 0.0, z]), rot)


def test_light_box_is_lifted_heavy_box_breaks_the_seal():
    ok, reason, rise = lift(*stack_scene([0.5]), 1, 0.04)
    assert ok and rise == pytest.approx(0.10, abs=0.01)
    ok, reason, rise = lift(*stack_scene([3.0]), 1, 0.04)  # 29 N > 20 N
    assert not ok and reason == BROKE_FORCE and rise < 0.05
    ok, _, _ = lift(
        *stack_scene([3.0]), 1, 0.04, cup="bellows_25mm"
    )  # still > 30 N with the lift's acceleration
    assert not ok
    ok, _, _ = lift(
        *stack_scene([2.0]), 1, 0.04, cup="bellows_25mm"
    )  # 19.6 N (+ 4 N accelerating) < 30 N
    assert ok


def test_box_under_another_box_must_carry_the_combined_weight():
    ok, _, _ = lift(*stack_scene([0.5, 0.5]), 1, 0.04)  # the top one rides along: ~10 N
    assert ok
    scene, bodies = stack_scene(
        [0.5, 1.4]
    )  # lifted at 2 m/s^2: 0.5 kg alone 5.9 N, together 22.4 N > 20 N
    ok, reason, _ = lift(scene, bodies, 1, 0.04)
    assert not ok and reason == BROKE_FORCE
    ok, _, _ = lift(scene, bodies, 2, 0.08)  # the top box alone (16.5 N) is fine
    assert ok


def test_trials_start_from_the_same_state():
    scene, bodies = stack_scene([0.5])
    tester = DynamicsTester(scene, bodies, load_cup("bellows_15mm"))
    rot = frame_from_approach(np.array([[0.0, 0.0, -1.0]]))[0]
    a = tester.trial(1, np.array([0.0, 0.0, 0.04]), rot)
    b = tester.trial(1, np.array([0.0, 0.0, 0.04]), rot)
    assert a == b


def test_lift_profile_is_smooth_and_reaches_the_height():
    cfg = LiftConfig()
    z = lift_profile(cfg, 1 / 240)
    assert z[-1] == pytest.approx(cfg.height)
    v = np.diff(z) * 240
    assert v.max() <= cfg.speed + 1e-6 and np.all(v >= -1e-9)
    assert np.abs(np.diff(v) * 240).max() <= cfg.accel * 1.01


def _press_and_lift(iterations, press_stiffness=None, per_step=False):
    """A 36 g plate under the edge of a 0.5 kg slab, between two neighbours: a kinematic
    cup seals on its free end, presses 8 mm in (the stiff drive's spring asks 80 N, capped
    at 20 N), then lifts 3 cm. Returns the contact force on the plate at the press (N, up)
    and the seal's strain at the top. ``per_step``: the joint's per-step update
    (:meth:`SuctionJoint.check`, as the twin and the dataset call it) runs."""
    from sim.suction.dynamics import SuctionJoint

    scene = new_scene()

    def box(half, pos, mass):
        b = scene.create_actor_builder()
        b.add_box_collision(half_size=half)
        b.set_physx_body_type("dynamic")
        e = b.build()
        e.set_pose(sapien.Pose(pos))
        e.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).set_mass(mass)
        return e

    plate = box([0.03, 0.03, 0.01], [0, 0, 0.01], 0.036)
    for x in (-0.0605, 0.0605, -0.121, 0.121):
        box([0.03, 0.03, 0.01], [x, 0, 0.01], 0.3)
    box([0.05, 0.05, 0.005], [0.04, 0, 0.025], 0.5)
    for _ in range(240):
        scene.step()
    ent = sapien.Entity()
    body = sapien.physx.PhysxRigidDynamicComponent()
    body.set_kinematic(True)
    ent.add_component(body)
    down = [0.7071068, 0, 0.7071068, 0]  # the cup frame's x axis (the approach) down
    ent.set_pose(sapien.Pose([-0.015, 0, 0.02], down))
    scene.add_entity(ent)
    joint = SuctionJoint(
        scene,
        ent,
        plate,
        sapien.Pose([-0.015, 0, 0.02], down),
        load_cup("bellows_15mm"),
        LiftConfig(solver_iterations=iterations, press_stiffness=press_stiffness),
    )
    dt = scene.get_timestep()
    for k in range(120):
        body.set_kinematic_target(sapien.Pose([-0.015, 0, 0.02 - min(k / 60, 1) * 0.008], down))
        scene.step()
        if per_step:
            assert joint.check() == 0
    up = 0.0
    for c in scene.get_contacts():
        ents = [b.entity for b in c.bodies]
        if plate in ents:
            sign = 1 if ents.index(plate) == 1 else -1
            up += sign * sum(float(np.asarray(p.impulse)[2]) for p in c.points) / dt
    for k in range(240):
        body.set_kinematic_target(sapien.Pose([-0.015, 0, 0.012 + k / 240 * 0.03], down))
        scene.step()
        if per_step:
            joint.check()
    return -up, joint.strain()


def test_a_sealed_object_in_a_pile_gets_the_drive_force_it_is_owed():
    """The solver iterations of a sealed object (``LiftConfig.solver_iterations``): at
    the scene's 10 / 1 PhysX does not converge among the plate's contacts, so the capped
    drive presses with a fraction of its 20 N and, pulling, stretches the seal past its
    break; with the default 40 / 8 it presses with most of it and lifts the plate (and
    the slab's edge) within the seal's strength."""
    pressed, strain = _press_and_lift((40, 8))
    assert pressed > 12.0 and strain < 0.95, (pressed, strain)
    pressed, strain = _press_and_lift((1, 1))  # the body's own 10 / 1 stays
    assert pressed < 8.0 and strain > 1.0, (pressed, strain)


def test_pressed_bellows_give_way_and_still_hold_what_they_held():
    """``LiftConfig.press_stiffness``: pressed 8 mm past where the seal formed, the cup
    pushes the plate with the soft bellows (about 2 N at 250 N/m) instead of the stiff
    drive's 20 N; pulled, the seal is as strong as ever, and strained less, the plate not
    having been shoved into its neighbours."""
    soft, strain_soft = _press_and_lift((40, 8), press_stiffness=250.0, per_step=True)
    stiff, strain_stiff = _press_and_lift((40, 8), press_stiffness=None, per_step=True)
    assert soft < 4.0 and stiff > 12.0, (soft, stiff)
    assert strain_soft < 0.95 and strain_soft <= strain_stiff + 0.05, (strain_soft, strain_stiff)


def _hold_bar(moment: float, along_axis: bool = False, steps: int = 480):
    """A 10 cm bar of 1 kg m^-1 x its length held by a fixed cup at one end, the approach
    horizontal along the bar (its weight bends the bellows: a swing) or across it
    (``along_axis``: the bar sticks out sideways, its weight twists the cup about its
    axis). The bar's mass gives its weight ``moment`` N m about the contact.
    Returns (bend angle at the end in rad or None if the seal broke, reason)."""
    from sim.suction.dynamics import SuctionJoint

    scene = new_scene()
    half = 0.05
    mass = moment / (9.81 * half)
    b = scene.create_actor_builder()
    b.add_box_collision(
        half_size=[half, 0.01, 0.01] if not along_axis else [0.01, half, 0.01],
        density=mass / (8 * half * 1e-4),
    )
    b.set_physx_body_type("dynamic")
    bar = b.build()
    bar.set_pose(sapien.Pose([half, 0, 0.5] if not along_axis else [0, half, 0.5]))
    ent = sapien.Entity()
    body = sapien.physx.PhysxRigidDynamicComponent()
    body.set_kinematic(True)
    ent.add_component(body)
    contact = sapien.Pose([0, 0, 0.5])  # the cup frame's x axis (the approach) along +x
    ent.set_pose(contact)
    scene.add_entity(ent)
    joint = SuctionJoint(scene, ent, bar, contact, load_cup("bellows_15mm"), LiftConfig())
    for _ in range(steps):
        body.set_kinematic_target(contact)
        scene.step()
        reason = joint.check()
        if reason != 0:
            return None, reason
    return joint._deformation()[1], 0


@pytest.mark.parametrize("along_axis", [False, True])
def test_the_bellows_bend_by_the_moment_and_give_way_past_the_torque_limit(along_axis):
    """The cup's bend stiffness is torque_limit / bend_angle (0.6 N m over 0.131 rad): a
    moment bends the held bar by the moment over it, and the seal holds up to the torque
    limit and breaks past it. PhysX's slerp drive given the stiffness as such bent it 4x
    further and gave way at 0.3 N m (``SLERP_STIFFNESS_GAIN``): this test failed then."""
    cup = load_cup("bellows_15mm")
    k = cup.torque_limit / cup.bend_angle
    for moment in (0.05, 0.2, 0.4):
        angle, reason = _hold_bar(moment, along_axis)
        assert reason == 0, (moment, reason)
        assert angle == pytest.approx(moment / k, rel=0.15), (moment, angle, moment / k)
    angle, reason = _hold_bar(0.5, along_axis)  # 83 % of the limit: bent, held
    assert reason == 0 and angle < cup.bend_angle
    angle, reason = _hold_bar(0.75, along_axis)  # 125 %: the drive gives way
    assert angle is None and reason == BROKE_BEND
