from __future__ import annotations

import warnings

import pytest


@pytest.fixture(scope="module")
def twin():
    """A small twin scene (3 level-1 objects on the table)."""
    from deploy.robot.twin import SimFetch, TwinConfig

    warnings.filterwarnings("ignore")
    return SimFetch(TwinConfig(seed=2, num_objects=3, level="1"))
