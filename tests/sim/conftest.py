from __future__ import annotations

import pytest

from sim.clutter import ClutterConfig
from sim.scene_dir import SceneGenConfig, generate_scene


@pytest.fixture(scope="session")
def small_scene():
    """A settled 8-object scene with 6 rendered views (shared by the camera/cloud tests)."""
    cfg = SceneGenConfig(
        clutter=ClutterConfig(seed=7, num_objects=8, level="mix"), views=6, per_category=2
    )
    return generate_scene(cfg)


@pytest.fixture(scope="session")
def written_scene(small_scene, tmp_path_factory):
    from sim.scene_dir import write_scene

    return write_scene(small_scene, tmp_path_factory.mktemp("scenes"))
