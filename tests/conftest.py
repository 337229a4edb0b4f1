"""One hook skips what this machine cannot run; markers are registered in pyproject.toml."""

from __future__ import annotations

import importlib.util
import os

import pytest


def _has_cuda() -> bool:
    try:
        import torch

        return bool(torch.cuda.is_available())
    except Exception:
        return False


def pytest_collection_modifyitems(config, items):
    reasons = {
        "gpu": None if _has_cuda() else "needs a CUDA device",
        "ros": None
        if importlib.util.find_spec("rclpy")
        else "needs rclpy (ROS 2); install the ros extra in a ROS 2 environment",
        "hardware": None
        if os.environ.get("SIMSUCTION_HARDWARE") == "1"
        else "needs real hardware; set SIMSUCTION_HARDWARE=1",
    }
    for item in items:
        for marker, reason in reasons.items():
            if reason and marker in item.keywords:
                item.add_marker(pytest.mark.skip(reason=reason))
