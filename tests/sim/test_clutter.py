from __future__ import annotations

import numpy as np
import pytest
import sapien

from sim.clutter import ClutterConfig, generate_clutter
from sim.objects.library import procedural_library
from sim.objects.mass import MODEL_YCB, mass_bounds
from sim.transforms import transform_points


@pytest.fixture(scope="module")
def library():
    return procedural_library(seed=0, per_category=2)


def _poses(cs):
    return np.array([np.r_[o.quat_wxyz, o.position] for o in cs.objects])


def test_same_seed_same_poses_and_other_seed_differs(library):
    cfg = ClutterConfig(seed=11, num_objects=6, level="mix")
    a, b = generate_clutter(library, cfg), generate_clutter(library, cfg)
    assert [o.spec.key for o in a.objects] == [o.spec.key for o in b.objects]
    np.testing.assert_allclose(_poses(a), _poses(b), atol=1e-6)
    c = generate_clutter(library, ClutterConfig(seed=12, num_objects=6, level="mix"))
    assert _poses(c).shape != _poses(a).shape or not np.allclose(_poses(c), _poses(a), atol=1e-3)


@pytest.mark.parametrize("use_bin", [False, True])
def test_objects_at_rest_inside_workspace_and_above_ground(library, use_bin):
    cfg = ClutterConfig(seed=5, num_objects=8, level="1", use_bin=use_bin)
    cs = generate_clutter(library, cfg)
    assert cs.at_rest
    assert len(cs.objects) + len(cs.removed) == 8
    assert [o.id for o in cs.objects] == list(range(1, len(cs.objects) + 1))
    for o in cs.objects:
        body = o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        assert np.linalg.norm(body.linear_velocity) < 0.02
        assert o.spec.level == 1
        verts = transform_points(o.pose_matrix(), o.spec.mesh.vertices)
        assert verts[:, 2].min() > -0.004  # resting on the ground, not sunk into it
        if use_bin:
            half = cfg.bin.inner_x / 2 + 1e-3
            assert np.all(np.abs(o.position[:2]) < half)
        else:
            assert np.all(np.abs(o.position[:2]) <= cfg.workspace_half)
    for r in cs.removed:
        assert r["reason"]


def test_masses_come_from_the_household_model(library):
    cfg = ClutterConfig(seed=2, num_objects=4, level="mix")
    cs = generate_clutter(library, cfg)
    for o in cs.objects:
        # the recorded density is the mass over the mesh volume, what PhysX was given
        assert o.mass == pytest.approx(o.density * o.spec.volume, rel=1e-5)
        assert o.mass_model == MODEL_YCB
        lo, hi = mass_bounds(o.spec.volume, cfg.mass)
        assert lo <= o.mass * (1 + 1e-6) and o.mass <= hi * (1 + 1e-6)
        assert 0.0 <= o.friction <= 1.0


def test_bad_level_is_refused(library):
    for bad in ("4", "1+1", "1+", "mix+1"):
        with pytest.raises(ValueError, match="level must be"):
            generate_clutter(library, ClutterConfig(level=bad))


def test_joined_levels_draw_only_those_levels(library):
    """ "1+2", the paper's mixed bin (its real objects were levels 1 and 2), draws no
    level-3 model; "mix" draws all three; the twin's mix preset is the paper's."""
    from deploy.cli import TWIN_PRESETS
    from deploy.robot.twin import TwinConfig
    from sim.levels import level_numbers

    assert level_numbers("1+2") == (1, 2) and level_numbers("3+1") == (1, 3)
    assert level_numbers("mix") == (1, 2, 3) and level_numbers("2") == (2,)
    assert {s.level for s in library} == {1, 2, 3}
    cs = generate_clutter(library, ClutterConfig(seed=4, num_objects=12, level="1+2"))
    assert cs.objects and {o.spec.level for o in cs.objects} <= {1, 2}
    assert TWIN_PRESETS["mix"] == (60, "1+2")
    assert TwinConfig(level="1+2").bin and not TwinConfig(level="1").bin


def test_redrop_puts_back_what_rolled_out(library):
    # a small workspace: without re-drops objects roll out and are removed; with them the
    # scene keeps more of the objects asked for, all inside the workspace and at rest
    base = dict(seed=3, num_objects=10, level="1", workspace_half=0.12)
    plain = generate_clutter(library, ClutterConfig(**base))
    again = generate_clutter(library, ClutterConfig(**base, redrop_rounds=4))
    assert len(plain.removed) > 0
    assert len(again.objects) > len(plain.objects)
    assert len(again.objects) + len(again.removed) == 10
    assert again.at_rest
    for o in again.objects:
        assert np.all(np.abs(o.position[:2]) <= 0.12)
