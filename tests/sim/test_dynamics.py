"""Q_dynamics with the D6 suction joint: the cup's force limit against known loads."""

from __future__ import annotations

import numpy as np
import pytest
import sapien
import trimesh

from sim.grasp import frame_from_approach
from sim.objects.library import ObjectSpec
from sim.suction.cup import load_cup
from sim.suction.dynamics import BROKE_FORCE, DynamicsTester, LiftConfig, lift_profile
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
