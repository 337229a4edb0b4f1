"""Where the project keeps generated data (never inside the installed package)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir(sub: str = "") -> Path:
    """Cache root: ``$SIMSUCTION_CACHE`` or ``~/.cache/sim-suction``; created on demand."""
    root = Path(os.environ.get("SIMSUCTION_CACHE", Path.home() / ".cache" / "sim-suction"))
    path = root / sub if sub else root
    path.mkdir(parents=True, exist_ok=True)
    return path
