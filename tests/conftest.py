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
        else "needs rclpy (ROS 2): run scripts/setup_ros.sh",
        "hardware": None
        if os.environ.get("SIMSUCTION_HARDWARE") == "1"
        else "needs real hardware; set SIMSUCTION_HARDWARE=1",
    }
    for item in items:
        for marker, reason in reasons.items():
            if reason and marker in item.keywords:
                item.add_marker(pytest.mark.skip(reason=reason))


@pytest.fixture
def readonly_dir():
    """``(folder, run)``: a folder that cannot be written, and ``run(args, **kw)`` that runs
    a command (a console script name or any argv) so that it really cannot write there.

    Permission bits do not bind root (CI runs as root), so as root ``run`` puts the command
    in a private mount namespace where the folder is a read-only bind mount (EROFS, what a
    read-only disk gives); otherwise the folder is simply mode 0555."""
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = Path(tempfile.mkdtemp(prefix="simsuction-ro-"))
    ro = root / "readonly"
    ro.mkdir()
    ro.chmod(0o555)
    wrap: list[str] = []
    if os.geteuid() == 0:
        probe = subprocess.run(
            ["unshare", "-m", "sh", "-c", f"mount --bind -o ro {ro} {ro} && ! touch {ro}/x"],
            capture_output=True,
        )
        if probe.returncode != 0:
            pytest.skip("running as root without mount namespaces: cannot make a read-only folder")
        wrap = ["unshare", "-m", "sh", "-c", f'mount --bind -o ro {ro} {ro} && exec "$@"', "sh"]

    def run(args: list[str], env: dict | None = None, **kw) -> subprocess.CompletedProcess:
        if args and args[0] in ("sim", "policy", "deploy"):
            args = [str(Path(sys.executable).parent / args[0]), *args[1:]]
        return subprocess.run(
            [*wrap, *args],
            env={**os.environ, **(env or {})},
            capture_output=True,
            text=True,
            cwd=root,
            **kw,
        )

    yield ro, run
    ro.chmod(0o755)
    shutil.rmtree(root, ignore_errors=True)
